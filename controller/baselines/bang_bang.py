"""The bang-bang yardstick: a plant-agnostic rule that knows nothing but the threshold and the
actuator limit (issue 26), run on the same plant as the NMPC to say how hard a case is.

Each sample it extrapolates the measured tendon force ``prediction_time`` (tau) ahead and pushes
with everything it has while that forecast is above the threshold:

    F_f,k = F_f,k-1 + a_F (F_T,k - F_f,k-1)            a_F = 1 - exp(-T_s / force_filter_time)
    r_k   = r_k-1 + a_r ((F_f,k - F_f,k-1)/T_s - r_k-1) a_r = 1 - exp(-T_s / rate_filter_time)
    u_k   = u_max  if F_f,k + tau r_k > F_threshold  else 0

The force is low-passed (first order, 3 ms) and its rate too (5 ms). The filters are always on:
with exact measurements they only delay the rule by a few samples; they matter with sensor noise,
where the raw finite difference of a force with 1 % noise is a rate of tens of kN/s every sample.
They are the issue's yardstick definition and are not tuned.

:func:`best_prediction_time` runs the rule with each tau of :data:`PREDICTION_TIMES` and keeps the
best (the lowest worst peak after hop 1; ties defined there): the yardstick of a case is the best
of the three, so it is the easiest bar an NMPC must reach, not a tuned competitor.

The controller has the NMPC's contract (:class:`controller.nmpc.NmpcController`): ``step`` takes
the measurement [F_T, L_MT, V_MT, a, e] (only F_T is used) and returns a
:class:`controller.nmpc.StepResult`; the force is always 0 or u_max (finite, within [0, u_max]).
A non-finite measurement gives 0 N and restarts the filters at the next valid sample.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from controller.baselines.predictive_pd import measured_tendon_force
from controller.nmpc import ControllerStats, StepResult, StepStatus
from fmu_src.checks import bounded, check_fields
from fmu_src.leg import HoppingParameters

#: The taus the yardstick tries [s] (issue 26): 10, 20 and 50 ms.
PREDICTION_TIMES = (0.010, 0.020, 0.050)
#: Worst peaks closer than this [N] count as a tie in :func:`best_prediction_time`.
TIE_TOLERANCE = 0.01


@dataclass(frozen=True)
class BangBangSettings:
    """Everything the yardstick uses.

    Attributes:
        force_threshold: F_threshold [N].
        actuator_force_max: u_max [N], the force it pushes with.
        sample_time: T_s [s].
        prediction_time: tau, how far ahead the filtered force is extrapolated [s].
        force_filter_time: time constant of the first-order filter on the force [s].
        rate_filter_time: time constant of the first-order filter on the force rate [s].
    """

    force_threshold: float = bounded(1500.0, low=0.0, high=1e6, unit="N")
    actuator_force_max: float = bounded(1000.0, low=0.0, high=1e5, unit="N", low_inclusive=True)
    sample_time: float = bounded(1e-3, low=0.0, high=1.0, unit="s")
    prediction_time: float = bounded(0.020, low=0.0, high=0.2, unit="s", low_inclusive=True)
    force_filter_time: float = bounded(0.003, low=0.0, high=1.0, unit="s")
    rate_filter_time: float = bounded(0.005, low=0.0, high=1.0, unit="s")

    def __post_init__(self) -> None:
        check_fields(self)


class BangBangController:
    """The bang-bang yardstick (see the module docstring).

    Args:
        settings: threshold, actuator limit, sample time, tau, filter times.
        model: the plant :func:`controller.nmpc.simulate_closed_loop` runs when it is given
            none (the rule itself uses no model; default: the nominal leg).
        record_solve_times: keep the time of every step in :attr:`stats`.
    """

    def __init__(self, settings: BangBangSettings | None = None,
                 model: HoppingParameters | None = None,
                 record_solve_times: bool = True) -> None:
        self.settings = settings or BangBangSettings()
        self.model = model or HoppingParameters()
        self.record_solve_times = record_solve_times
        self.reset()

    def reset(self) -> None:
        """Forget the filters' state and the statistics."""
        self._filtered: float | None = None
        self._rate = 0.0
        self.stats = ControllerStats()

    def close(self) -> None:
        """Nothing to release (the NMPC's interface)."""

    def step(self, measurement: Sequence[float] | np.ndarray,
             applied_force: float | None = None) -> StepResult:
        """One sample: measurement [F_T N, L_MT m, V_MT m/s, a 1, e 1] -> actuator force [N],
        0 or u_max (``applied_force`` is accepted for the NMPC's interface and not used)."""
        start = time.perf_counter()
        self.stats.steps += 1
        force = measured_tendon_force(measurement)
        if not math.isfinite(force):
            self.stats.invalid_inputs += 1
            self.stats.fallbacks += 1
            self._filtered = None
            self._rate = 0.0
            return StepResult(0.0, 0.0, StepStatus.INVALID_INPUT, 0.0)
        s = self.settings
        h = s.sample_time
        if self._filtered is None:
            # the first sample starts the force filter at the measurement, at rest
            self._filtered = force
            self._rate = 0.0
        else:
            previous = self._filtered
            self._filtered += (1.0 - math.exp(-h / s.force_filter_time)) * (force - previous)
            raw_rate = (self._filtered - previous) / h
            self._rate += (1.0 - math.exp(-h / s.rate_filter_time)) * (raw_rate - self._rate)
        predicted = self._filtered + s.prediction_time * self._rate
        # a forecast that overflowed is not above the threshold: push nothing
        command = s.actuator_force_max if (math.isfinite(predicted)
                                           and predicted > s.force_threshold) else 0.0
        elapsed = time.perf_counter() - start
        self.stats.solves += 1
        if self.record_solve_times:
            self.stats.solve_times.append(elapsed)
        return StepResult(command, elapsed, StepStatus.OK,
                          predicted if math.isfinite(predicted) else 0.0)

    def snapshot(self) -> dict:
        """Copies of the evolving state; see :meth:`restore`."""
        return {"filtered": self._filtered, "rate": self._rate,
                "stats": replace(self.stats, solve_times=list(self.stats.solve_times))}

    def restore(self, state: dict) -> None:
        self._filtered = state["filtered"]
        self._rate = float(state["rate"])
        s = state["stats"]
        self.stats = replace(s, solve_times=list(s.solve_times))


@dataclass(frozen=True)
class YardstickChoice:
    """Outcome of :func:`best_prediction_time`.

    Attributes:
        prediction_time: the chosen tau [s].
        worst_peak: its worst per-hop peak after hop 1 [N].
        impulse_per_hop: its mean actuator impulse per hop [N s].
        result: what ``simulate`` returned for it (e.g. the run's record).
        table: (tau [s], worst peak [N], impulse per hop [N s]) of every candidate, in order.
    """

    prediction_time: float
    worst_peak: float
    impulse_per_hop: float
    result: Any
    table: list[tuple[float, float, float]] = field(default_factory=list)


def best_prediction_time(simulate: Callable[[BangBangController], tuple[float, float, Any]],
                         settings: BangBangSettings | None = None,
                         prediction_times: Sequence[float] = PREDICTION_TIMES,
                         model: HoppingParameters | None = None) -> YardstickChoice:
    """The yardstick of one case: the rule with each tau of ``prediction_times``, the best kept.

    ``simulate(controller) -> (worst peak after hop 1 [N], mean impulse per hop [N s], result)``
    runs one closed loop (``result`` is anything the caller wants back for the chosen tau).
    Best: the lowest worst peak (NaN counts as the worst); peaks within :data:`TIE_TOLERANCE`
    of the lowest are a tie, which the lower impulse per hop breaks, then the earlier tau in
    ``prediction_times`` (the shorter one by default).
    """
    settings = settings or BangBangSettings()
    runs = []
    for tau in prediction_times:
        worst, impulse, result = simulate(
            BangBangController(replace(settings, prediction_time=float(tau)), model))
        runs.append((float(tau), float(worst), float(impulse), result))
    peaks = [w if math.isfinite(w) else math.inf for _, w, _, _ in runs]
    lowest = min(peaks)
    tied = [i for i, p in enumerate(peaks) if p <= lowest + TIE_TOLERANCE]
    chosen = min(tied, key=lambda i: (runs[i][2], i))
    tau, worst, impulse, result = runs[chosen]
    return YardstickChoice(tau, worst, impulse, result,
                           [(t, w, i) for t, w, i, _ in runs])


__all__ = ["PREDICTION_TIMES", "TIE_TOLERANCE", "BangBangController", "BangBangSettings",
           "YardstickChoice", "best_prediction_time"]
