"""Predictive proportional-derivative (PD) controller of the peak tendon force: the baseline the
NMPC is compared with (Nabipour, Sawicki, Sartori 2025 compare an NMPC with such a controller).

Each sample it predicts the tendon force ``prediction_time`` ahead from the measured force and its
rate, and acts on the predicted excess over the threshold:

    r_k   = (F_T,k - F_T,k-1) / T_s                 (measured force rate [N/s], first-order
                                                      filtered with ``rate_filter_time``)
    e_k   = max(F_T,k + T_p r_k - F_threshold, 0)    (predicted excess [N], 0 below)
    u_k   = clip(K_p e_k + K_d (e_k - e_k-1) / T_s, 0, u_max)

With an actuator force rate limit R (:attr:`PdSettings.actuator_force_rate_limit`, 0: none) the
command's change from the previous one is clipped to +-R T_s first (every sample, a non-finite
input's 0 N too: the device cannot step), then to [0, u_max].

The excess is taken where it is positive: below the threshold the controller is idle, so a jump
of the force rate far below the threshold (a pulse onset) kicks no derivative action.

The controller has the NMPC's contract (:class:`controller.nmpc.NmpcController`): ``step``
takes the measurement [F_T, L_MT, V_MT, a, e] (only F_T is used) and returns a
:class:`controller.nmpc.StepResult`; the force is always finite and within [0, u_max]. A
non-finite measurement gives 0 N and restarts the rate estimate at the next valid sample.

The gains are tuned on the default scenario by :func:`tune_gains` (a documented, deterministic
search; :data:`DEFAULT_GAINS` are its result, and a test re-derives them).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from controller.nmpc import ControllerStats, StepResult, StepStatus
from fmu_src.checks import bounded, check_fields


def measured_tendon_force(measurement: Sequence[float] | np.ndarray) -> float:
    """The tendon force [N] of a measurement [F_T N, ...]; NaN where there is none to read (a
    short, non-numeric or non-finite measurement: the caller's invalid input)."""
    try:
        return float(measurement[0])
    except (TypeError, ValueError, IndexError):
        return math.nan


@dataclass(frozen=True)
class PdGains:
    """Gains of the predictive PD.

    Attributes:
        proportional_gain: K_p [N of actuator force per N of predicted excess].
        derivative_gain: K_d [N s/N].
        prediction_time: T_p, how far ahead the force is extrapolated [s].
        rate_filter_time: time constant of the first-order filter on the force rate [s]
            (0: the raw finite difference).
    """

    proportional_gain: float = bounded(1.0, low=0.0, high=1e3, low_inclusive=True)
    derivative_gain: float = bounded(0.0, low=0.0, high=10.0, unit="s", low_inclusive=True)
    prediction_time: float = bounded(0.01, low=0.0, high=0.2, unit="s", low_inclusive=True)
    rate_filter_time: float = bounded(0.0, low=0.0, high=1.0, unit="s", low_inclusive=True)

    def __post_init__(self) -> None:
        check_fields(self)   # the ranges the PD FMU's table and XML min/max read too


@dataclass(frozen=True)
class PdSettings:
    """Everything the PD needs besides its gains.

    Attributes:
        force_threshold: F_threshold [N].
        actuator_force_max: u_max [N].
        sample_time: T_s [s].
        actuator_force_rate_limit: R [N/s]: each command differs from the one before by at
            most R T_s (0: no limit).
    """

    force_threshold: float = bounded(1500.0, low=0.0, high=1e6, unit="N")
    actuator_force_max: float = bounded(1000.0, low=0.0, high=1e5, unit="N", low_inclusive=True)
    sample_time: float = bounded(1e-3, low=0.0, high=1.0, unit="s")
    actuator_force_rate_limit: float = bounded(0.0, low=0.0, high=1e9, unit="N/s",
                                               low_inclusive=True)

    def __post_init__(self) -> None:
        check_fields(self)


class PredictivePdController:
    """The predictive PD (see the module docstring).

    Args:
        gains: K_p, K_d, T_p, rate filter (default :data:`DEFAULT_GAINS`).
        settings: threshold, actuator limit, sample time.
        record_solve_times: keep the time of every step in :attr:`stats`.
    """

    def __init__(self, gains: PdGains | None = None, settings: PdSettings | None = None,
                 record_solve_times: bool = True) -> None:
        self.gains = gains or DEFAULT_GAINS
        self.settings = settings or PdSettings()
        self.record_solve_times = record_solve_times
        self.reset()

    def reset(self) -> None:
        """Forget the force history and the statistics."""
        self._last_force: float | None = None
        self._rate = 0.0
        self._last_excess: float | None = None
        self._last_command = 0.0   # the rate limit's reference [N]
        self.stats = ControllerStats()

    def close(self) -> None:
        """Nothing to release (the NMPC's interface)."""

    def update(self, gains: PdGains | None = None, settings: PdSettings | None = None) -> None:
        """New gains or settings from the next step on (the history is kept)."""
        if gains is not None:
            self.gains = gains
        if settings is not None:
            self.settings = settings

    def step(self, measurement: Sequence[float] | np.ndarray,
             applied_force: float | None = None) -> StepResult:
        """One sample: measurement [F_T N, L_MT m, V_MT m/s, a 1, e 1] -> actuator force [N]
        (``applied_force`` is accepted for the NMPC's interface and not used)."""
        start = time.perf_counter()
        self.stats.steps += 1
        force = measured_tendon_force(measurement)
        if not math.isfinite(force):
            self.stats.invalid_inputs += 1
            self.stats.fallbacks += 1
            self._last_force = None
            self._last_excess = None
            return StepResult(self._send(0.0), 0.0, StepStatus.INVALID_INPUT, 0.0)
        g, s = self.gains, self.settings
        h = s.sample_time
        if self._last_force is not None:
            raw = (force - self._last_force) / h
            if g.rate_filter_time > 0.0:
                alpha = 1.0 - math.exp(-h / g.rate_filter_time)
                self._rate += alpha * (raw - self._rate)
            else:
                self._rate = raw
        else:
            self._rate = 0.0
        self._last_force = force
        predicted = force + g.prediction_time * self._rate
        excess = max(predicted - s.force_threshold, 0.0)
        derivative = 0.0 if self._last_excess is None else (excess - self._last_excess) / h
        self._last_excess = excess
        command = g.proportional_gain * excess + g.derivative_gain * derivative
        if not math.isfinite(command):   # a huge finite measurement can overflow
            command = 0.0
        command = self._send(command)
        elapsed = time.perf_counter() - start
        self.stats.solves += 1
        if self.record_solve_times:
            self.stats.solve_times.append(elapsed)
        return StepResult(command, elapsed, StepStatus.OK,
                          predicted if math.isfinite(predicted) else 0.0)

    def _send(self, command: float) -> float:
        """``command`` [N] within the rate limit of the last one sent, then [0, u_max] (which
        wins: only a lowered u_max can make the two disagree); remembered as the last sent."""
        s = self.settings
        if s.actuator_force_rate_limit > 0.0:
            change = s.actuator_force_rate_limit * s.sample_time
            command = min(max(command, self._last_command - change), self._last_command + change)
        command = min(max(command, 0.0), s.actuator_force_max)
        self._last_command = command
        return command

    def snapshot(self) -> dict:
        """Copies of the evolving state (FMU get/set state); see :meth:`restore`."""
        return {"last_force": self._last_force, "rate": self._rate,
                "last_excess": self._last_excess, "last_command": self._last_command,
                "stats": replace(self.stats, solve_times=list(self.stats.solve_times))}

    def restore(self, state: dict) -> None:
        self._last_force = state["last_force"]
        self._rate = float(state["rate"])
        self._last_excess = state["last_excess"]
        self._last_command = float(state["last_command"])
        s = state["stats"]
        self.stats = replace(s, solve_times=list(s.solve_times))


# -------------------------------------------------------------------------------------------------
# Tuning
# -------------------------------------------------------------------------------------------------

#: The search of :func:`tune_gains`: every combination is simulated on the default scenario.
TUNING_GRID = {
    "prediction_time": (0.0, 0.005, 0.010, 0.015, 0.020, 0.030),
    "proportional_gain": (0.25, 0.5, 1.0, 2.0, 4.0),
    "derivative_gain": (0.0, 0.01, 0.02, 0.04, 0.08, 0.16),
}


@dataclass(frozen=True)
class TuningResult:
    """Outcome of :func:`tune_gains`.

    Attributes:
        gains: the chosen gains.
        worst_peak: its worst per-hop peak after the first hop [N].
        impulse_per_hop: its mean actuator impulse per hop [N s].
        table: (gains, worst peak [N], impulse per hop [N s]) of every candidate.
    """

    gains: PdGains
    worst_peak: float
    impulse_per_hop: float
    table: list[tuple[PdGains, float, float]] = field(default_factory=list)


def tuning_objective(worst_peak: float, impulse_per_hop: float, threshold: float,
                     tolerance: float = 1.0) -> tuple[float, float]:
    """Sort key of a candidate: first the excess of the worst peak over the threshold beyond
    ``tolerance`` [N] (the control goal), then the actuator impulse per hop [N s] (the effort):
    of all gains that hold the threshold, the one that does it with the least force."""
    return (max(worst_peak - threshold - tolerance, 0.0), impulse_per_hop)


def tune_gains(simulate: Callable[[PredictivePdController], tuple[float, float]] | None = None,
               grid: dict[str, tuple[float, ...]] | None = None,
               settings: PdSettings | None = None) -> TuningResult:
    """Re-derive the gains: simulate every combination of :data:`TUNING_GRID` (rate filter
    off) on the default scenario and keep the best by :func:`tuning_objective`.

    ``simulate(controller) -> (worst peak after the first hop [N], impulse per hop [N s])``
    runs one closed loop (default: :func:`default_scenario_figures`, the library plant, ideal
    actuator, 5 hops). Deterministic: a fixed grid, no randomness; ties go to the earlier
    candidate in grid order.
    """
    grid = grid or TUNING_GRID
    settings = settings or PdSettings()
    simulate = simulate or default_scenario_figures
    table = []
    best = None
    for t_p in grid["prediction_time"]:
        for k_p in grid["proportional_gain"]:
            for k_d in grid["derivative_gain"]:
                gains = PdGains(k_p, k_d, t_p)
                worst, impulse = simulate(PredictivePdController(gains, settings))
                table.append((gains, worst, impulse))
                key = tuning_objective(worst, impulse, settings.force_threshold)
                if best is None or key < best[0]:
                    best = (key, gains, worst, impulse)
    assert best is not None
    return TuningResult(best[1], best[2], best[3], table)


def default_scenario_figures(controller: PredictivePdController, hops: int = 5) -> tuple[float, float]:
    """(worst per-hop peak after the first [N], mean actuator impulse per hop [N s]) of
    ``controller`` on the default scenario (library plant, ideal actuator, Gauss-Seidel 1 ms)."""
    from controller.nmpc import simulate_closed_loop
    from fmu_src import hopping
    from fmu_src.activation import PulseTrain
    from fmu_src.leg import HoppingParameters

    pulses = PulseTrain()
    duration = round((pulses.onset + hops * pulses.period) / 1e-3) * 1e-3
    trajectory = simulate_closed_loop(controller, duration, HoppingParameters(), pulses, step=1e-3)
    peaks = hopping.hop_peaks(trajectory.tendon_force, trajectory.excitation)
    applied = trajectory.applied_actuator_force
    # hops 1..: hop 0 starts from standing
    impulses = [float(np.sum(applied[w])) * 1e-3 for w in hopping.hop_windows(trajectory.excitation)[1:]]
    return float(peaks[1:].max()), float(np.mean(impulses))


#: The gains :func:`tune_gains` selects on the default scenario (re-derived by a test).
DEFAULT_GAINS = PdGains(proportional_gain=0.5, derivative_gain=0.04, prediction_time=0.015)


__all__ = ["DEFAULT_GAINS", "TUNING_GRID", "PdGains", "PdSettings", "PredictivePdController",
           "TuningResult", "default_scenario_figures", "measured_tendon_force", "tune_gains",
           "tuning_objective"]
