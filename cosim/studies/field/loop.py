"""One field case on the Python closed loop: the plant library's leg with the case's hops, a
controller (the robust NMPC, the bang-bang yardstick) behind the sensor-noise hook
(:class:`cosim.master.noise.MeasurementNoise`, seeded by the case), and the rate limit on the
applied force."""

from __future__ import annotations

import numpy as np

from controller.baselines.bang_bang import BangBangSettings, best_prediction_time
from controller.configurations import variants
from controller.nmpc import StepResult, simulate_closed_loop
from cosim.master.noise import MeasurementNoise
from cosim.studies import figures
from cosim.studies.field.cases import ACTUATOR_FORCE_MAX, THRESHOLD, FieldCase
from cosim.studies.field.hops import VariableHops
from cosim.studies.figures import RunRecord
from cosim.studies.robustness.faults import SAMPLE_TIME
from fmu_src import hopping


class ForceRateLimit:
    """A ``to_plant`` hook: the force the plant receives changes by at most ``rate_limit`` [N/s]
    per sample from the last one (the plant's actuator here is ideal, so it limits the applied
    force's rate)."""

    def __init__(self, rate_limit: float, step: float = SAMPLE_TIME) -> None:
        self.max_change = float(rate_limit) * step
        self.force = 0.0

    def to_plant(self, _k: int, _t: float, values) -> None:
        self.force = min(max(values[0], self.force - self.max_change),
                         self.force + self.max_change)
        values[0] = self.force


def excitation(case: FieldCase) -> VariableHops:
    c = case.conditions
    return VariableHops(case.pulses, case.hops, c.period_variability, c.amplitude_variability,
                        case.seed)


def hooks(case: FieldCase) -> list:
    """The case's sensor noise (seeded by the case: every controller of the case gets the same
    noise) and rate limit, as closed-loop hooks (fresh ones for each run)."""
    c = case.conditions
    result: list = []
    if c.noise > 0.0:
        result.append(MeasurementNoise(c.noise, case.seed))
    if c.rate_limit > 0.0:
        if c.lag > 0.0:
            raise ValueError(f"{case.name}: a rate limit with a lag (allowed: one of them, "
                             "until the plant limits the rate after its lag)")
        result.append(ForceRateLimit(c.rate_limit))
    return result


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
    pulses = excitation(case)
    n = int(round(pulses.duration / SAMPLE_TIME))
    results: list[StepResult] = []
    trajectory = simulate_closed_loop(controller, pulses.duration, params=case.plant,
                                      excitation=pulses, hooks=hooks(case),
                                      step=SAMPLE_TIME, final_step=False, step_results=results)
    commanded = np.zeros(n + 1)
    commanded[:n] = [r.actuator_force for r in results]
    status = np.full(n + 1, -1, dtype=int)
    status[:n] = [int(r.status) for r in results]
    return RunRecord(trajectory.time, trajectory.tendon_force, trajectory.excitation, commanded,
                     trajectory.applied_actuator_force, trajectory.mtu_velocity, THRESHOLD,
                     ACTUATOR_FORCE_MAX, ACTUATOR_FORCE_MAX, status=status)


def run_unassisted(case: FieldCase) -> RunRecord:
    pulses = excitation(case)
    trajectory = hopping.simulate_rk4(case.plant, pulses.duration, step=SAMPLE_TIME,
                                      excitation=pulses)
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


__all__ = ["ForceRateLimit", "excitation", "hooks", "make_robust", "run_controlled",
           "run_unassisted", "run_yardstick"]
