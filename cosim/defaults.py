"""Constants every command and study shares: where the FMUs are, their names, the exit codes.

A module of plain values with no project imports, so that any layer may use it.
"""

from __future__ import annotations

from pathlib import Path

#: Where ``python -m cosim build`` puts the FMUs (relative to the working directory).
FMU_DIR = Path("build/fmus")
PLANT_FMU = "MtuLegPlant.fmu"
CONTROLLER_FMU = "TendonForceNmpc.fmu"
#: The predictive PD controller FMU (the NMPC's contract: ``--controller build/fmus/TendonForcePd.fmu``).
PD_FMU = "TendonForcePd.fmu"
#: The master's communication step and the NMPC's sample time [s].
STEP = 1e-3
#: Where ``python -m cosim run`` writes its files.
RESULTS_DIR = Path("results")

#: Exit codes of every command.
EXIT_OK = 0
EXIT_FAILURE = 1        # a user error (one ``error:`` line) or a failed run
EXIT_USAGE = 2          # bad command-line syntax
EXIT_UNAVAILABLE = 3    # an optional tool or library is not installed
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT), what a shell reports for an interrupted program
