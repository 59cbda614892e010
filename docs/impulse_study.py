"""The robust NMPC against the predictive PD on actuator impulse, where the PD holds the
threshold (issue 17: "where the PD holds, the NMPC holds too, with no more impulse"), in Python
closed loops of the plant library (the same loops as ``python -m cosim.studies.mismatch.library``; the FMU
study ``python -m cosim mismatch`` gives the same figures through the master).

"Holds" allows 3 % over the threshold (``cosim.studies.figures.GOAL_TOLERANCE``), and the PD uses
it: in many cases it rides 1-3 % over the threshold, where the NMPC holds at or under it, and a
lower peak costs more impulse. So per case where the PD holds, the NMPC runs four times:

- ``told nominal, threshold``: as in the study (the nominal muscle, the case's threshold);
- ``told nominal, PD's peak``: its threshold set to the peak the PD reached (max of it and the
  threshold): the impulse each controller needs for the same peak;
- ``told the plant``: the inner model given the plant's own muscle-tendon constants (the
  plants with other F0, l_Ts or vmax): what is left when the model is right, at the threshold
  and at the PD's peak. Not the damping 0.01 plant: the NLP's integration is built for the
  library's damping 0.1, and told 0.01 the NMPC misses or over-assists (measured: 0.77-1.10 x
  the threshold with 23-40 N s per hop); nor the 3.2 % tendon, a constant the NLP is built with.

Per case: worst peak after hop 1 / threshold and the actuator impulse per hop after hop 1 [N s].

    python docs/impulse_study.py [--quick] [--workers N] [--out DIR]

writes DIR/impulse.json and DIR/impulse.md (default results/impulse).
``python docs/impulse_study.py --response`` prints why a cost on the impulse pushes earlier than
eq. 8's: the drop of the nominal plant's third peak per newton second of a 1 ms, 1000 N push,
against how long before the unassisted peak it acts.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from controller.configurations import variants
from controller.nmpc import simulate_closed_loop
from cosim.studies import figures
from cosim.studies.figures import GOAL_TOLERANCE, RunRecord
from cosim.studies.mismatch.command import plants
from cosim.studies.mismatch.library import (
    PREDICTIVE_PD,
    MismatchCase,
    StudyController,
    evaluate,
    make_controller,
    unassisted,
)
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

AMPLITUDES = (0.75, 1.0)
FREQUENCIES = (2.5, 3.0)
QUICK = (("linearised (inner model)", 0.75, 2.5), ("vmax 6/s", 0.75, 3.0))


def _figures(case: MismatchCase, controller, reference: dict[str, Any]) -> dict[str, float]:
    trajectory = simulate_closed_loop(controller, case.duration, params=case.plant,
                                      excitation=case.pulses)
    controller.close()
    figures = evaluate(case, trajectory, reference, controller.stats, 0.0)
    return {name: figures[name] for name in ("worst_peak_ratio", "impulse_per_hop_Ns")}


def _robust(case: MismatchCase, threshold: float, told_plant: bool):
    model = case.plant if told_plant else case.nmpc_model
    return variants.make_nmpc("robust", model, threshold, 1000.0, case.pulses.frequency,
                              solver="rti", deadline=None)


def run_case(key: tuple[str, float, float]) -> dict[str, Any]:
    """One plant, amplitude and frequency: the PD, and where it holds the NMPC's four runs."""
    name, amplitude, frequency = key
    plant, told = plants()[name]
    case = MismatchCase(name, plant, told, PulseTrain(frequency=frequency, amplitude=amplitude))
    reference = unassisted(case)
    threshold = reference["threshold_N"]
    pd = _figures(case, make_controller(case, StudyController("pd", configuration=PREDICTIVE_PD),
                                      threshold),
                  reference)
    row: dict[str, Any] = {"plant": name, "amplitude": amplitude, "frequency_Hz": frequency,
                           "threshold_N": threshold, "predictive_pd": pd}
    if pd["worst_peak_ratio"] > GOAL_TOLERANCE:
        return row
    pd_peak = max(1.0, pd["worst_peak_ratio"]) * threshold
    runs = [("told_nominal", False)]
    if plant.contraction_model == "linearised" and (
            plant.contraction.damping == told.contraction.damping):
        runs.append(("told_plant", True))
    for label, told_plant in runs:
        try:
            controllers = [_robust(case, t, told_plant) for t in (threshold, pd_peak)]
        except ValueError:   # a constant the NLP is built with (the tendon curve's strain)
            continue
        row[label] = {target: _figures(case, c, reference)
                      for target, c in zip(("threshold", "pd_peak"), controllers, strict=True)}
    return row


LEADS_MS = (2, 5, 10, 15, 20, 30, 40, 50, 60, 80, 100)


def response() -> list[tuple[int, float]]:
    """(lead [ms], peak drop per N s [N / N s]) of a 1 ms, 1000 N push on the nominal plant
    (default scenario) acting ``lead`` before the unassisted peak of hop 2 (the third)."""
    case = MismatchCase("nominal", HoppingParameters(), hops=3)
    free = hopping.simulate_rk4(case.plant, case.duration, excitation=case.pulses)
    peaks, index = figures.hop_peaks(RunRecord.of_trajectory(free))
    times = free.time[index]
    result = []
    for lead in LEADS_MS:
        start = times[2] - lead * 1e-3
        pushed = hopping.simulate_rk4(
            case.plant, case.duration, excitation=case.pulses,
            actuator=lambda t, x, start=start: 1000.0 if start <= t < start + 1e-3 - 1e-9 else 0.0)
        result.append((lead, float(peaks[2] - figures.hop_peaks(RunRecord.of_trajectory(pushed))[0][2])))
    return result


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    held = [r for r in rows if "told_nominal" in r]
    result: dict[str, Any] = {"cases": len(rows), "pd_holds": len(held)}
    for label in ("told_nominal", "told_plant"):
        for target in ("threshold", "pd_peak"):
            mine = [r for r in held if label in r]
            if not mine:
                continue
            ratios = [r[label][target]["impulse_per_hop_Ns"] / r["predictive_pd"]["impulse_per_hop_Ns"]
                      for r in mine]
            result[f"{label}/{target}"] = {
                "cases": len(mine),
                "holds": sum(r[label][target]["worst_peak_ratio"] <= GOAL_TOLERANCE for r in mine),
                "more_impulse_than_pd": sum(x > 1.0 for x in ratios),
                "impulse_over_pd_median": statistics.median(ratios),
                "impulse_over_pd_max": max(ratios)}
    return result


def markdown(rows: list[dict[str, Any]], totals: dict[str, Any]) -> str:
    lines = [f"Cases where the PD holds (<= {GOAL_TOLERANCE:g} x threshold): {totals['pd_holds']} "
             f"of {totals['cases']}.", "",
             "| NMPC run | cases | holds | more impulse than the PD | impulse / PD's median | max |",
             "|---|---|---|---|---|---|"]
    for key, value in totals.items():
        if isinstance(value, dict):
            lines.append(f"| {key} | {value['cases']} | {value['holds']} | "
                         f"{value['more_impulse_than_pd']} | {value['impulse_over_pd_median']:.2f} "
                         f"| {value['impulse_over_pd_max']:.2f} |")
    lines += ["", "Per case: worst peak / threshold and impulse per hop [N s].", "",
              "| plant | A | Hz | PD | told nominal | at PD's peak | told the plant | at PD's peak |",
              "|---|---|---|---|---|---|---|---|"]
    cell = lambda f: f"{f['worst_peak_ratio']:.3f} / {f['impulse_per_hop_Ns']:.1f}"  # noqa: E731
    for r in rows:
        if "told_nominal" not in r:
            continue
        told = r.get("told_plant")
        lines.append(f"| {r['plant']} | {r['amplitude']:g} | {r['frequency_Hz']:g} | "
                     f"{cell(r['predictive_pd'])} | {cell(r['told_nominal']['threshold'])} | "
                     f"{cell(r['told_nominal']['pd_peak'])} | "
                     f"{cell(told['threshold']) if told else 'n/a'} | "
                     f"{cell(told['pd_peak']) if told else 'n/a'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python docs/impulse_study.py",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="two cases")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--out", type=Path, default=Path("results/impulse"))
    parser.add_argument("--response", action="store_true",
                        help="print the peak drop per N s against the push's lead, and stop")
    args = parser.parse_args(argv)
    if args.response:
        print("| lead before the peak ms | peak drop per N s |\n|---|---|")
        for lead, drop in response():
            print(f"| {lead} | {drop:.1f} N |")
        return 0
    keys = (list(QUICK) if args.quick else
            [(n, a, f) for n in plants() for a in AMPLITUDES for f in FREQUENCIES])
    # the first run compiles the NMPC (cached) before the workers start
    run_case(keys[0])
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        rows = list(pool.map(run_case, keys))
    totals = summary(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "impulse.json").write_text(json.dumps({"summary": totals, "cases": rows},
                                                      indent=1) + "\n", encoding="utf-8")
    text = markdown(rows, totals)
    (args.out / "impulse.md").write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
