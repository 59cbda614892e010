"""Robustness study of the tendon-force NMPC: model mismatch, scenario range, sensor and actuator
faults (``python -m cosim robustness [--out DIR] [--quick] [--configuration NAME]``).

Every case is a closed loop of the plant library (1 ms steps of 10 RK4 sub-steps, exactly the
plant FMU's integrator) and the NMPC of a configuration
(:func:`controller.configurations.variants.make_nmpc`, the controller FMU's objects; default the
library's, :data:`controller.configurations.variants.DEFAULT_CONFIGURATION`, robust, with its
estimators), told the scenario (inner model, threshold, limit, hop frequency) and nothing of the
faults, on the one Python closed loop (:func:`controller.nmpc.simulate_closed_loop`),
Gauss-Seidel as the master steps them. Between them sit two fault layers, hooks of that loop
(:class:`FaultLayers`):

- :class:`MeasurementChannel` between the plant outputs and the controller inputs: measurement
  delay, stale (held) measurements, Gaussian noise, NaN bursts;
- :class:`Actuator` between the controller output and the plant input: a saturation below the
  limit the NMPC assumes, and a first-order lag.

The same two layers can sit between the FMUs as master hooks (:class:`FaultLayers` on a
:class:`cosim.master.CoSimulation` with start values per FMU, so that the plant can differ from
the NMPC's inner model); the study cross-checks a few cases through the FMUs.

The NMPC always keeps the linearised inner model with the nominal muscle parameters; the plant
gets the perturbed muscle or another contraction model. In the scenario cases the NMPC is told the
scenario (body weight, threshold): those are settings, not mismatch. The solve-time deadline is
disabled in the study (``deadline=None``, FMU ``solve_deadline = 0``): with it, results depend on
machine load (a late solve applies the previous plan), which would make the study
non-reproducible; solve times are reported instead.

Per case the report gives the peak tendon force of each hop after the first (the first starts
from standing), its excess over the threshold, the actuator range (commanded and applied), and
the controller's failures, invalid inputs and fallbacks. Where the threshold cannot be held
because the actuator is saturated at the worst peak (too weak for the load), the verdict says
so; the actuator force stays within [0, u_max] in every case regardless.

The package, one job per module: :mod:`.faults` (the fault layers and their hooks),
:mod:`.cases` (the case list and its calibration), :mod:`.loop` (a case on the Python closed
loop), :mod:`.fmu` (a case through the FMUs), :mod:`.evaluation` (its figures), :mod:`.study`
(every case, the FMU cross-check), :mod:`.report` (markdown, JSON), :mod:`.command` (the CLI).
"""

# what the command line, the tests and the docs' scripts read from the package; the rest is
# imported from its module
from cosim.studies.figures import GOAL_TOLERANCE
from cosim.studies.robustness.cases import Calibration, Case, calibrate, perturbed, study_cases
from cosim.studies.robustness.command import add_parser
from cosim.studies.robustness.evaluation import evaluate
from cosim.studies.robustness.faults import (
    Actuator,
    ActuatorFaults,
    FaultLayers,
    MeasurementChannel,
    SensorFaults,
)
from cosim.studies.robustness.fmu import faulty_cosimulation, fmu_start_values, run_fmu_case
from cosim.studies.robustness.loop import make_controller, run_case, run_loop, unassisted_peaks

__all__ = ["GOAL_TOLERANCE", "Actuator", "ActuatorFaults", "Calibration", "Case", "FaultLayers",
           "MeasurementChannel", "SensorFaults", "add_parser", "calibrate", "evaluate",
           "faulty_cosimulation", "fmu_start_values", "make_controller", "perturbed", "run_case",
           "run_fmu_case", "run_loop", "study_cases", "unassisted_peaks"]
