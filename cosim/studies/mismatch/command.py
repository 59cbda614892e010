"""``python -m cosim mismatch [--quick | --medium] [--out DIR] [--dask]``: the controllers on
plants that are not their inner model, through the FMUs (issue 17).

Plants: the contraction models at the nominal muscle (linearised = the NMPC's own, linearised
with damping 0.01, regression, ceinms with a 900 N body, degroote at its own damping 0.01 and at
0.1) and the linearised plant with other muscle-tendon parameters (F0 and l_Ts +-10 / 20 %, vmax
4..15 l_opt/s from type I to type IIx fibres, CEINMS's stiffer tendon: 3.2 % strain at F0, the
plant FMU's ``tendon_strain_at_one_norm_force``), x excitation amplitude x hop frequency. The
threshold of every case is 0.8 x that plant's own unassisted worst peak after hop 1 (the task
means the same on every plant), the actuator limit 1000 N, the actuator ideal.

Controllers: the controller FMU ``TendonForceNmpc.fmu`` as the paper's NMPC (``configuration =
paper``), the default NMPC, the default with estimation (``standing_calibration`` and
``offset_estimation``), the full-range inner model (``inner_model = full_range``) without and
with estimation, and ``TendonForcePd.fmu``; every NMPC is told the nominal muscle and the
scenario's body weight (FMU start values per FMU, nothing copied from the plant). The oracle
(:class:`controller.baselines.oracle.OracleController`, the plant's own model in the NLP, IPOPT, 60 ms
horizon, the true future excitation) is the yardstick: library level, not an FMU, and slow
(minutes per run on the implicit plants), so a grid runs it on the cases it names.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from itertools import product
from typing import Any

from cosim.arguments import DefaultsHelpFormatter
from cosim.defaults import CONTROLLER_FMU, PD_FMU
from cosim.studies.cases import command
from cosim.studies.cases.runner import ControllerSpec, Scenario
from cosim.studies.mismatch.library import regression_plant, scaled_muscle, vmax_plant
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

THRESHOLD_FRACTION = 0.8
ACTUATOR_FORCE_MAX = 1000.0
#: The implicit reference plants: the oracle needs minutes per run on them.
IMPLICIT = ("ceinms", "degroote")


def plants() -> dict[str, tuple[HoppingParameters, HoppingParameters]]:
    """Every plant of the study: name -> (plant, what the controllers are told)."""
    d = HoppingParameters()
    heavy = HoppingParameters(body_weight=900.0)
    with_damping = lambda p, b: replace(p, contraction=replace(p.contraction, damping=b))  # noqa: E731
    result = {
        "linearised (inner model)": (d, d),
        "linearised, damping 0.01": (with_damping(d, 0.01), d),
        "regression": (regression_plant(), d),
        "ceinms, W 900 N": (replace(heavy, contraction_model="ceinms"), heavy),
        "degroote (damping 0.01)": (HoppingParameters(contraction_model="degroote"), d),
        "degroote, damping 0.1": (replace(d, contraction_model="degroote", contraction=replace(
            d.contraction, degroote_damping=0.1)), d),
    }
    for label, name in (("F0", "max_isometric_force"), ("l_Ts", "tendon_slack_length")):
        for factor in (0.8, 0.9, 1.1, 1.2):
            result[f"{label} {'+' if factor > 1 else '-'}{abs(factor - 1) * 100:.0f} %"] = (
                scaled_muscle(d, **{name: factor}), d)
    for vmax in (4.0, 6.0, 8.0, 13.0, 15.0):
        result[f"vmax {vmax:g}/s"] = (vmax_plant(vmax), d)
    # CEINMS's stiffer tendon (3.2 % strain at F0 against 4.9 %) on the inner model's muscle
    result["tendon strain 3.2 %"] = (replace(d, contraction=replace(
        d.contraction, tendon_strain_at_one_norm_force=0.032)), d)
    return result


#: Plants, amplitudes, frequencies [Hz], hops, and where the oracle runs (None: everywhere; a
#: set of (plant, amplitude, frequency)).
QUICK_PLANTS = ("linearised (inner model)", "degroote (damping 0.01)", "l_Ts +10 %")


def _grid(size: str):
    names = list(plants())
    if size == "quick":
        return QUICK_PLANTS, (1.0,), (2.5,), 3, lambda p, a, f: p == "l_Ts +10 %"
    if size == "medium":
        # every plant at the paper's hopping and at a weaker, faster one; the oracle on the
        # paper's hopping of the explicit plants
        return (names, (0.75, 1.0), (2.5, 3.0), 4,
                lambda p, a, f: (a, f) == (1.0, 2.5)
                and plants()[p][0].contraction_model not in IMPLICIT)
    return names, (0.5, 0.75, 1.0), (2.0, 2.5, 3.0), 4, lambda p, a, f: True


def controllers(size: str = "full") -> list[ControllerSpec]:
    estimation = (("standing_calibration", True), ("offset_estimation", True))
    full = (("inner_model", "full_range"),)
    return [ControllerSpec("paper", CONTROLLER_FMU, (("configuration", "paper"),)),
            ControllerSpec("default", CONTROLLER_FMU, (("configuration", "default"),)),
            ControllerSpec("default_estimation", CONTROLLER_FMU,
                           (("configuration", "default"), *estimation)),
            ControllerSpec("full_range", CONTROLLER_FMU, (("configuration", "default"), *full)),
            ControllerSpec("full_range_estimation", CONTROLLER_FMU,
                           (("configuration", "default"), *full, *estimation)),
            ControllerSpec("robust", CONTROLLER_FMU, (("configuration", "robust"),)),
            ControllerSpec("predictive_pd", PD_FMU, (), nmpc=False),
            ControllerSpec("oracle", None, nmpc=False)]


def groups(size: str = "full") -> list[list[Scenario]]:
    names, amplitudes, frequencies, hops, oracle_on = _grid(size)
    catalogue = plants()
    result = []
    for name, a, f in product(names, amplitudes, frequencies):
        plant, told = catalogue[name]
        result.append([Scenario(
            f"{name}, amplitude {a:g}, {f:g} Hz", plant, PulseTrain(frequency=f, amplitude=a),
            hops=hops, threshold_fraction=THRESHOLD_FRACTION,
            actuator_force_max=ACTUATOR_FORCE_MAX, told_model=told,
            oracle=bool(oracle_on(name, a, f)), row=name, column=f"A {a:g}, {f:g} Hz",
            axes=(("plant", name), ("contraction_model", plant.contraction_model),
                  ("excitation_amplitude", a), ("hop_frequency", f)))])
    return result


def notes(result: dict[str, Any]) -> list[str]:
    oracle_runs = sum("worst_peak_ratio" in s["controllers"].get("oracle", {})
                      for s in result["scenarios"])
    return [
        "Issue 17's mismatch study, through the FMUs: the plant FMU (`MtuLegPlant.fmu`) with the "
        "case's contraction model and muscle-tendon parameters, the controller FMU "
        "(`TendonForceNmpc.fmu`: `configuration`, `inner_model`, `standing_calibration`, "
        "`offset_estimation`; or `TendonForcePd.fmu`), our master at 1 ms, Gauss-Seidel, "
        "solve deadline off. Every NMPC is told the nominal muscle and the scenario's body weight "
        "(start values per FMU: nothing is copied from the plant). Threshold = 0.8 x the "
        "plant's own unassisted worst peak after hop 1, actuator limit 1000 N, ideal actuator.",
        "",
        "**The oracle is not an FMU**: `controller.baselines.oracle.OracleController` (the plant's own "
        "model in the NLP, the implicit references' exact equations, IPOPT, 60 x 1 ms, the true "
        "future excitation) in the same case runner at library level "
        "(`controller.nmpc.simulate_closed_loop` with the plant's state: the plant library's RK4, "
        "1 ms Gauss-Seidel, the same figures). It is the yardstick: can any controller with "
        f"this actuator hold this threshold on this plant? It ran on {oracle_runs} of "
        f"{len(result['scenarios'])} scenarios (minutes per run on the implicit plants); "
        "impulses are given as x the oracle's where it ran.",
        "",
        "CEINMS's stiffer tendon on the linearised plant is the plant \"tendon strain 3.2 %\" "
        "(the plant FMU's `tendon_strain_at_one_norm_force` = 0.032: the De Groote curve's "
        "stiffness at CEINMS's strain at F0, not CEINMS's spline shape).",
    ]


STUDY = command.Study("mismatch", "Model mismatch through the FMUs (issue 17)", groups,
                      controllers, notes)


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "mismatch", formatter_class=DefaultsHelpFormatter,
        help="the controllers on plants that are not their inner model, through the FMUs",
        description="The NMPC configurations (paper, default, robust; default with a "
                    "full-range inner model, with and without estimation), the predictive PD "
                    "and the oracle on other contraction models and muscle-tendon parameters "
                    "x excitation amplitude x hop "
                    "frequency, threshold 0.8 x each plant's unassisted peak, through the FMUs "
                    "(the oracle at library level); writes DIR/mismatch.json, DIR/report.md, "
                    "DIR/heatmaps.png.")
    command.add_options(parser, "results/mismatch")
    parser.set_defaults(execute=execute)


def execute(args: argparse.Namespace) -> int:
    return command.execute(STUDY, args)


__all__ = ["STUDY", "add_parser", "controllers", "execute", "groups", "plants"]
