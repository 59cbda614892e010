"""One field case on the Python closed loop: the plant library's leg with the case's hops and
actuator (lag, rate limit: :attr:`FieldCase.plant`), a controller (the robust NMPC, the bang-bang
yardstick) behind the sensor-noise hook (:class:`cosim.master.noise.MeasurementNoise`, seeded by
the case)."""

from __future__ import annotations

import numpy as np

from controller.baselines.bang_bang import BangBangSettings, best_prediction_time
from controller.configurations import variants
from controller.nmpc import StepResult, simulate_closed_loop
from cosim.master.noise import MeasurementNoise
from cosim.studies import figures
from cosim.studies.field.cases import ACTUATOR_FORCE_MAX, THRESHOLD, FieldCase
from cosim.studies.figures import RunRecord
from cosim.studies.robustness.faults import SAMPLE_TIME
from fmu_src import hopping


def hooks(case: FieldCase) -> list:
    """The case's sensor noise (seeded by the case: every controller of the case gets the same
    noise) as a closed-loop hook (a fresh one for each run)."""
    c = case.conditions
    return [MeasurementNoise(c.noise, case.seed)] if c.noise > 0.0 else []


def make_robust(case: FieldCase):
    """The robust NMPC as a user configures it: the nominal leg (the lag if told), the task's
    threshold and actuator limit, the nominal hop frequency."""
    c = case.conditions
    return variants.make_nmpc("robust", case.controller_model, THRESHOLD, ACTUATOR_FORCE_MAX,
                              case.pulses.frequency,
                              c.rate_limit if c.rate_limit_told else 0.0,
                              solver="rti", deadline=None, record_solve_times=False)


def run_controlled(case: FieldCase, controller) -> RunRecord:
    """``case`` with ``controller`` (the NMPC's ``step``) on the closed loop."""
    n = int(round(case.duration / SAMPLE_TIME))
    results: list[StepResult] = []
    trajectory = simulate_closed_loop(controller, case.duration, params=case.plant,
                                      excitation=case.excitation, hooks=hooks(case),
                                      step=SAMPLE_TIME, final_step=False, step_results=results)
    commanded = np.zeros(n + 1)
    commanded[:n] = [r.actuator_force for r in results]
    status = np.full(n + 1, -1, dtype=int)
    status[:n] = [int(r.status) for r in results]
    return RunRecord(trajectory.time, trajectory.tendon_force, trajectory.excitation, commanded,
                     trajectory.applied_actuator_force, trajectory.mtu_velocity, THRESHOLD,
                     ACTUATOR_FORCE_MAX, ACTUATOR_FORCE_MAX, status=status)


def run_unassisted(case: FieldCase) -> RunRecord:
    trajectory = hopping.simulate_rk4(case.plant, case.duration, step=SAMPLE_TIME,
                                      excitation=case.excitation)
    return RunRecord.of_trajectory(trajectory, threshold=THRESHOLD,
                                   actuator_force_max=ACTUATOR_FORCE_MAX,
                                   actuator_limit=ACTUATOR_FORCE_MAX)


def run_yardstick(case: FieldCase) -> tuple[float, float, float]:
    """The bang-bang yardstick on ``case`` (:func:`controller.baselines.bang_bang.
    best_prediction_time`, the same noise): (its worst peak after hop 1 [N], impulse per hop
    [N s], the tau chosen [s])."""
    def simulate(controller):
        record = run_controlled(case, controller)
        impulse = figures.impulse_per_hop(record)
        return figures.peak_after_first_hop(record), sum(impulse) / len(impulse), None

    choice = best_prediction_time(simulate, BangBangSettings(THRESHOLD, ACTUATOR_FORCE_MAX),
                                  model=case.controller_model)
    return choice.worst_peak, choice.impulse_per_hop, choice.prediction_time


__all__ = ["hooks", "make_robust", "run_controlled", "run_unassisted", "run_yardstick"]
