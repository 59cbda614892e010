"""``python -m cosim compare [--quick | --medium] [--out DIR] [--dask]``: the paper's NMPC, the
default NMPC, the actuator-aware NMPC and the predictive PD, through the FMUs, over excitation
amplitude x hop frequency x actuator lag x transport delay, with the actuator known to the
controller or not (issue 16).

Every case is the plant FMU (``MtuLegPlant.fmu`` with ``actuator_time_constant`` and
``actuator_delay``: the actuator is in the plant) and a controller FMU (``TendonForceNmpc.fmu``
with ``configuration`` = paper / default / actuator_aware, or ``TendonForcePd.fmu`` with its
tuned default gains), stepped by our master at 1 ms (:mod:`cosim.studies.cases`). "Known": the
actuator-aware NMPC gets the plant's ``actuator_time_constant`` and ``actuator_delay``; unknown,
it is told 0 (an ideal actuator). The paper's and the default NMPC are never told the actuator
(their configurations model none) and the PD models none: for them a known and an unknown case
are the same closed loop, run once. The threshold is the task's 1500 N, the actuator limit 1000 N.
"""

from __future__ import annotations

import argparse
from itertools import product
from typing import Any

from cosim.arguments import DefaultsHelpFormatter, number
from cosim.defaults import CONTROLLER_FMU, PD_FMU
from cosim.studies.cases import command
from cosim.studies.cases.runner import ControllerSpec, Scenario, with_actuator
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

#: The grid of each size: amplitudes, frequencies [Hz], (lag [s], delay [s]) pairs, hops.
GRIDS = {
    "quick": ((1.0,), (2.5,), ((0.0, 0.0), (0.020, 0.0), (0.020, 0.003)), 4),
    "medium": ((0.5, 1.0), (2.0, 2.5, 3.0),
               tuple(product((0.0, 0.010, 0.020, 0.030), (0.0, 0.003))), 4),
    "full": ((0.5, 0.75, 1.0), (2.0, 2.5, 3.0),
             tuple(product((0.0, 0.010, 0.020, 0.030), (0.0, 0.003))), 4),
}
THRESHOLD = 1500.0
ACTUATOR_FORCE_MAX = 1000.0


def controllers(_size: str = "full") -> list[ControllerSpec]:
    """The four controllers of issue 16 and the robust NMPC (told the actuator where known)."""
    return [ControllerSpec("paper", CONTROLLER_FMU, (("configuration", "paper"),)),
            ControllerSpec("default", CONTROLLER_FMU, (("configuration", "default"),)),
            ControllerSpec("actuator_aware", CONTROLLER_FMU, (("configuration", "actuator_aware"),),
                           actuator_aware=True),
            ControllerSpec("robust", CONTROLLER_FMU, (("configuration", "robust"),),
                           actuator_aware=True),
            ControllerSpec("predictive_pd", PD_FMU, (), nmpc=False)]


def groups(size: str = "full", threshold_fraction: float | None = None) -> list[list[Scenario]]:
    """One group per (amplitude, frequency, lag, delay): the actuator known and, unless ideal,
    unknown. ``threshold_fraction``: thresholds relative to each plant's unassisted worst peak
    after hop 1 (else the task's 1500 N)."""
    amplitudes, frequencies, actuators, hops = GRIDS[size]
    result = []
    for (lag, delay), a, f in product(actuators, amplitudes, frequencies):
        plant = with_actuator(HoppingParameters(), lag, delay)
        group = []
        for known in ((True,) if lag == 0.0 and delay == 0.0 else (True, False)):
            act = f"lag {lag * 1e3:g} ms, delay {delay * 1e3:g} ms" + (
                "" if lag == 0.0 and delay == 0.0 else ", known" if known else ", unknown")
            column = f"A {a:g}, {f:g} Hz"
            group.append(Scenario(
                f"amplitude {a:g}, {f:g} Hz, {act}", plant, PulseTrain(frequency=f, amplitude=a),
                hops=hops, threshold=THRESHOLD, threshold_fraction=threshold_fraction,
                actuator_force_max=ACTUATOR_FORCE_MAX,
                actuator_known=known, row=act, column=column,
                axes=(("excitation_amplitude", a), ("hop_frequency", f),
                      ("actuator_time_constant_s", lag), ("actuator_delay_s", delay),
                      ("known", known))))
        result.append(group)
    return result


def notes(result: dict[str, Any]) -> list[str]:
    fraction = result.get("options", {}).get("threshold_fraction")
    threshold = (f"Threshold {fraction:g} x each case's unassisted worst peak after hop 1"
                 if fraction else "Threshold 1500 N")
    return [
        "Issue 16's comparison, through the FMUs: the plant FMU with the case's actuator lag and "
        "transport delay (`actuator_time_constant`, `actuator_delay`) and the controller FMU "
        "(`TendonForceNmpc.fmu` with `configuration` = paper / default / actuator_aware, or "
        "`TendonForcePd.fmu` with its default gains), our master (`cosim.master.CoSimulation`) "
        "at 1 ms, Gauss-Seidel, the NMPC's solve deadline off (`solve_deadline = 0`: results "
        "independent of the machine's load). " + threshold + ", actuator limit 1000 N. *Known*: the "
        "actuator-aware NMPC is told the plant's lag and delay; *unknown*: it is told 0. The "
        "paper's and default NMPCs and the PD model no actuator (known = unknown, run once).",
        "",
        "Per run: worst tendon-force peak after hop 1 (hop 0 starts from standing) / threshold "
        "(holds: <= 1.03), harm = that peak above the unassisted plant's worst peak after hop 1 "
        "(assistance made it worse), impulse per hop of the force the actuator applied (the "
        "plant's `applied_actuator_force`), solve times of the controller FMU (`solve_time`; "
        "the PD computes in about a microsecond). The oracle (issue 17) models an ideal actuator "
        "and is not part of this study.",
    ]


STUDY = command.Study("compare", "Controller comparison through the FMUs (issue 16)", groups,
                      controllers, notes,
                      lambda args: {"threshold_fraction": args.threshold_fraction})


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "compare", formatter_class=DefaultsHelpFormatter,
        help="NMPC configurations vs the predictive PD over excitation x actuator lag/delay, through "
             "the FMUs",
        description="The paper's NMPC, the default NMPC, the actuator-aware NMPC and the "
                    "predictive PD over excitation amplitude x hop frequency x actuator lag x "
                    "delay (known / unknown to the controller), through the FMUs; writes "
                    "DIR/compare.json, DIR/report.md, DIR/heatmaps.png.")
    command.add_options(parser, "results/compare")
    parser.add_argument("--threshold-fraction", type=number(0.0, 2.0),
                        default=None, metavar="F",
                        help="threshold = F x each case's unassisted worst peak after hop 1, so "
                             "that the task means the same at every amplitude and frequency "
                             "(default: off, the task's 1500 N)")
    parser.set_defaults(execute=execute)


def execute(args: argparse.Namespace) -> int:
    return command.execute(STUDY, args)


__all__ = ["GRIDS", "STUDY", "add_parser", "controllers", "execute", "groups"]
