"""Simulating the hopping leg: fixed-step RK4 (the plant's integrator) and a tight solve_ivp
reference that restarts at every excitation switch."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fmu_src import leg
from fmu_src.activation import PulseTrain
from fmu_src.actuator import TransportDelay
from fmu_src.leg import HoppingParameters

#: RK4 sub-steps per 1 ms: the linearised model's fastest time constant at a = 0 is about
#: 2.7 ms (damper against tendon stiffness), so 0.1 ms keeps RK4 accurate to well below 0.1 N.
DEFAULT_SUBSTEPS_PER_MS = 10


@dataclass
class Trajectory:
    """Sampled solution: time [s] and each state and output as arrays of equal length."""

    time: np.ndarray
    states: np.ndarray          # (n, 4) fibre-length state
    tendon_force: np.ndarray    # [N]
    excitation: np.ndarray      # [1]
    actuator_force: np.ndarray  # [N] commanded
    #: [N] the force the actuator applied at each sample (after its delay and lag,
    #: :mod:`fmu_src.actuator`); None: the command (an ideal actuator)
    applied_force: np.ndarray | None = None

    @property
    def applied_actuator_force(self) -> np.ndarray:
        return self.actuator_force if self.applied_force is None else self.applied_force

    @property
    def fiber_length(self) -> np.ndarray:
        return self.states[:, 0]

    @property
    def mtu_length(self) -> np.ndarray:
        return self.states[:, 1]

    @property
    def mtu_velocity(self) -> np.ndarray:
        return self.states[:, 2]

    @property
    def activation(self) -> np.ndarray:
        return self.states[:, 3]


def simulate_rk4(params: HoppingParameters, duration: float, step: float = 1e-3,
                 substeps: int = DEFAULT_SUBSTEPS_PER_MS,
                 excitation: Callable[[float], float] | None = None,
                 actuator: Callable[..., float] | None = None,
                 x0: np.ndarray | None = None, sense_applied_force: bool = False) -> Trajectory:
    """March the plant with fixed RK4 steps; excitation and actuator command are sampled at the
    start of each step and held (zero-order hold), as a co-simulation master does.

    ``actuator(t, x)`` returns the command [N] from the time [s] and the fibre-length state; with
    ``sense_applied_force`` it is called as ``actuator(t, x, applied_force)`` with the force the
    actuator applies at t [N] (a force sensor). ``params.actuator`` delays and lags the command
    (:mod:`fmu_src.actuator`) and limits its rate (``force_rate_limit``); the ideal default keeps
    the plain RK4 step. A :class:`fmu_src.activation.PulseTrain` with variability gives
    irregular hops."""
    excitation = excitation or PulseTrain()
    n = int(round(duration / step))
    lag = params.actuator.has_state
    delay = TransportDelay(params.actuator.delay_steps(step))
    # the ideal actuator keeps the plain 4-state RK4 step; a lag or a rate limit makes F_ac a
    # fifth state
    step_fn = (leg.actuated_rk4_step_function if lag else leg.rk4_step_function)(params, step,
                                                                                  substeps)
    force_fn = leg.outputs_function(params)
    x = np.array(leg.standing_state(params) if x0 is None else x0, dtype=float)
    applied_now = 0.0                          # F_ac at the sample start [N]
    states = np.empty((n + 1, 4))
    forces = np.empty(n + 1)
    exc = np.empty(n + 1)
    act = np.zeros(n + 1)
    applied = np.zeros(n + 1)
    for k in range(n + 1):
        t = k * step
        states[k] = x
        forces[k] = float(force_fn(x)[0])
        exc[k] = excitation(t)
        if actuator is None:
            act[k] = 0.0
        elif sense_applied_force:
            act[k] = actuator(t, x, applied_now)
        else:
            act[k] = actuator(t, x)
        if k == n:
            applied[k] = applied_now
            break
        acting = delay.push(act[k])           # the command itself without a transport delay
        if lag:
            applied[k] = applied_now
            x5 = np.asarray(step_fn(np.append(x, applied_now), acting, exc[k])).ravel()
            x, applied_now = x5[:4], float(x5[4])
        else:
            applied[k] = acting
            x = np.asarray(step_fn(x, acting, exc[k])).ravel()
            applied_now = acting
    return Trajectory(np.arange(n + 1) * step, states, forces, exc, act, applied)


def simulate_reference(params: HoppingParameters, duration: float, sample_step: float = 1e-3,
                       pulses: PulseTrain | None = None, rtol: float = 1e-10,
                       atol: float = 1e-12, x0: np.ndarray | None = None) -> Trajectory:
    """Integrate the unassisted leg with scipy ``solve_ivp`` (DOP853) at tight tolerances,
    restarting at each excitation switch so the integrator never steps over a jump."""
    from scipy.integrate import solve_ivp

    pulses = pulses or PulseTrain()
    rhs = leg.rhs_function(params)
    force_fn = leg.outputs_function(params)
    n = int(round(duration / sample_step))
    t_eval = np.arange(n + 1) * sample_step
    bounds = [0.0, *pulses.switch_times(duration), duration]
    x = np.array(leg.standing_state(params) if x0 is None else x0, dtype=float)
    states = np.empty((n + 1, 4))
    exc = np.empty(n + 1)
    for t0, t1 in zip(bounds[:-1], bounds[1:], strict=True):
        e = pulses(0.5 * (t0 + t1))
        last = np.isclose(t1, duration)
        inside = (t_eval >= t0 - 1e-12) & ((t_eval < t1 - 1e-12) | last)
        samples = np.clip(t_eval[inside], t0, t1)
        # the segment end is always evaluated: it starts the next segment
        wanted = samples if last else np.append(samples, t1)
        sol = solve_ivp(lambda _t, y, e=e: np.asarray(rhs(y, 0.0, e)).ravel(), (t0, t1), x,
                        method="DOP853", rtol=rtol, atol=atol, t_eval=wanted)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on [{t0}, {t1}]: {sol.message}")
        states[inside] = sol.y[:, :samples.size].T
        exc[inside] = e
        x = sol.y[:, -1]
    forces = np.array([float(force_fn(s)[0]) for s in states])
    return Trajectory(t_eval, states, forces, exc, np.zeros(n + 1))


def pulse_onsets(excitation: np.ndarray) -> np.ndarray:
    """Sample indices where an excitation pulse starts: the rising edges of the sampled
    ``excitation`` [1] (a sample above the run's baseline, its minimum, whose predecessor is not;
    a run that starts inside a pulse has an onset at sample 0; pulses of any amplitude count).
    A hop starts with its pulse, so these are the hop starts, whatever the period from one hop
    to the next; a constant excitation has none."""
    e = np.asarray(excitation, dtype=float)
    if e.size == 0 or not np.all(np.isfinite(e)):
        return np.array([], dtype=int)
    low, high = float(e.min()), float(e.max())
    if high <= low:
        return np.array([], dtype=int)
    on = e > low + 1e-3 * (high - low)      # above the baseline (a pulse of any height)
    rising = on & ~np.concatenate(([False], on[:-1]))
    return np.flatnonzero(rising)


def hop_windows(excitation: np.ndarray) -> list[np.ndarray]:
    """Sample indices of each complete hop: from one pulse onset (:func:`pulse_onsets`) up to,
    not including, the next one (hop 0 first).

    A hop starts with its excitation pulse, so each window holds that hop's stance peak; the
    samples after the last onset are a hop the run cut short (its peak may be missing) and are
    left out. The windows follow the onsets, so an irregular hop period is segmented as a
    regular one.
    """
    onsets = pulse_onsets(excitation)
    return [np.arange(start, stop) for start, stop in zip(onsets[:-1], onsets[1:], strict=True)]


def hop_peak_indices(force: np.ndarray, excitation: np.ndarray) -> np.ndarray:
    """Index of the largest ``force`` sample in each complete hop (:func:`hop_windows`)."""
    force = np.asarray(force, dtype=float)
    return np.array([w[np.argmax(force[w])] for w in hop_windows(excitation)], dtype=int)


def hop_peaks(force: np.ndarray, excitation: np.ndarray) -> np.ndarray:
    """Peak of ``force`` in each complete hop (:func:`hop_windows`) [same unit as force]."""
    return np.asarray(force, dtype=float)[hop_peak_indices(force, excitation)]


def peak_after_first_hop(force: np.ndarray, excitation: np.ndarray) -> float:
    """The largest per-hop peak of ``force`` after hop 0 (which starts from standing) over the
    complete hops (:func:`hop_peaks`); NaN without a second complete hop."""
    peaks = hop_peaks(force, excitation)
    return float(peaks[1:].max()) if peaks.size > 1 else math.nan
