"""Exoskeleton actuator dynamics: a transport delay, then a first-order lag.

A real actuator (motor + cable or series-elastic transmission) applies the commanded force late:

    command F_cmd --(transport delay d)--> F_del(t) = F_cmd(t - d) --(lag tau)--> applied F_ac

    dF_ac/dt = (F_del - F_ac) / tau                  (tau > 0)
    F_ac = F_del                                     (tau = 0, an ideal lag-free actuator)

Commands are sampled and held (zero-order hold over each sample period T_s, as a co-simulation
master passes them), so the delay is a whole number of samples, ``d = n T_s``: the command sent at
sample k acts from sample k + n on, and the commands in between are a first-in first-out queue
(:class:`TransportDelay`). Over one sample the delayed command c is constant and the lag has the
closed-form solution

    F_ac(t0 + s) = c + (F_ac(t0) - c) exp(-s / tau),

which :func:`lag_response` gives (exact for any tau, no step-size limit; tau = 0 gives c).

A rate limit R > 0 [N/s] (a motor's slew, a series-elastic transmission) then bounds the
applied force's rate, after the delay and the lag:

    dF_ac/dt = clip((F_del - F_ac) / tau, -R, R)      (tau > 0)
    dF_ac/dt = R sign(F_del - F_ac) until F_ac = F_del (tau = 0)

Over one sample with c held and e0 = c - F_ac(t0), the rate saturates while |c - F_ac| > R tau
and, once inside that band, the lag takes over and |c - F_ac| only shrinks. So the exact
response is piecewise: linear at the limit for t1 = max(|e0| - R tau, 0) / R, then the
exponential lag from the band's edge,

    F_ac(t0 + s) = F_ac(t0) + sign(e0) R s                                (s < t1)
    F_ac(t0 + s) = c - sign(e0) min(|e0|, R tau) exp(-(s - t1) / tau)     (s >= t1),

which :func:`rate_limited_response` gives (tau = 0: the ramp, then c). R = 0 means no limit
(:func:`lag_response`, unchanged; :func:`limited_response` picks). The plant's RK4 step
evaluates the leg at each RK4 stage with this applied force, and carries F_ac as a fifth state
(:func:`fmu_src.leg.actuated_rk4_step_function`); the NMPC's inner model does the same for the
lag (``controller.nlp.formulation``). Every function here accepts floats and CasADi expressions.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import casadi as ca

from fmu_src.checks import bounded, check_fields, require_in_range

#: Longest lag time constant accepted [s].
MAX_TIME_CONSTANT = 1.0
#: Longest transport delay accepted [s] (100 samples of 1 ms).
MAX_DELAY = 0.1
#: Largest force rate limit accepted [N/s] (1000 N in 0.1 ms).
MAX_FORCE_RATE_LIMIT = 1e7
#: Relative tolerance of "a whole number of steps" for the delay.
_STEP_TOLERANCE = 1e-6


@dataclass(frozen=True)
class ActuatorParameters:
    """How the applied actuator force follows the command.

    Attributes:
        time_constant: first-order lag tau of the applied force behind the (delayed) command [s];
            0 = no lag (the default). FMU parameter ``actuator_time_constant``.
        delay: transport delay d between the command and the start of its action [s]; 0 = none
            (the default). It must be a whole number of sample periods of the loop that uses it
            (:meth:`delay_steps`). FMU parameter ``actuator_delay``.
        force_rate_limit: largest rate of the applied force R [N/s], after the delay and the
            lag; 0 = none (the default). FMU parameter ``actuator_force_rate_limit``.
    """

    time_constant: float = bounded(0.0, low=0.0, high=MAX_TIME_CONSTANT, unit="s",
                                   low_inclusive=True, name="actuator_time_constant")
    delay: float = bounded(0.0, low=0.0, high=MAX_DELAY, unit="s", low_inclusive=True,
                           name="actuator_delay")
    force_rate_limit: float = bounded(0.0, low=0.0, high=MAX_FORCE_RATE_LIMIT, unit="N/s",
                                      low_inclusive=True, name="actuator_force_rate_limit")

    def __post_init__(self) -> None:
        check_fields(self)   # the ranges the FMUs' tables and XML min/max read too

    @property
    def ideal(self) -> bool:
        """True if the applied force is the command (no lag, no delay, no rate limit)."""
        return self.time_constant == 0.0 and self.delay == 0.0 and self.force_rate_limit == 0.0

    @property
    def has_lag(self) -> bool:
        """True if the applied force is a state (tau > 0)."""
        return self.time_constant > 0.0

    @property
    def rate_limited(self) -> bool:
        """True if the applied force's rate is limited (R > 0)."""
        return self.force_rate_limit > 0.0

    @property
    def has_state(self) -> bool:
        """True if the applied force is a state of the plant's step (a lag or a rate limit:
        it then differs from the delayed command within a sample)."""
        return self.has_lag or self.rate_limited

    def delay_steps(self, step: float) -> int:
        """The delay in samples of ``step`` [s]; a ValueError naming ``actuator_delay`` if it is
        not a whole number of them."""
        return delay_steps(self.delay, step)


def delay_steps(delay: float, step: float) -> int:
    """``delay`` [s] as a whole number of samples of ``step`` [s] (ValueError otherwise)."""
    require_in_range("actuator_delay", delay, 0.0, MAX_DELAY, "s", low_inclusive=True)
    require_in_range("step", step, 0.0, 10.0, "s")
    n = round(delay / step)
    if abs(n * step - delay) > _STEP_TOLERANCE * step:
        raise ValueError(f"actuator_delay = {delay!r} s is not a whole number of {step:g} s steps "
                         f"(allowed: 0, {step:g}, {2 * step:g}, ... up to {MAX_DELAY:g} s)")
    return int(n)


def applied_force_rate(command, applied, time_constant):
    """dF_ac/dt [N/s] of the lag (tau > 0): (command - applied) / tau."""
    return (command - applied) / time_constant


def lag_decay(time_constant, elapsed):
    """exp(-elapsed / tau) [1], the fraction of a step change not yet applied after ``elapsed``
    [s]; 0 for tau = 0 and elapsed > 0 (numbers), tau clamped at 1e-9 s for CasADi symbols (a
    symbolic tau may be 0 at run time: the expression then stays finite and equals 0)."""
    if isinstance(time_constant, (ca.SX, ca.MX, ca.DM)):
        return ca.exp(-elapsed / ca.fmax(time_constant, 1e-9))
    if time_constant == 0.0:
        return 0.0 if elapsed > 0.0 else 1.0
    return math.exp(-elapsed / time_constant)


def lag_response(applied, command, time_constant, elapsed, decay=None):
    """Applied force [N] ``elapsed`` [s] after a sample start at which it was ``applied`` [N], the
    (delayed) command [N] held: c + (F_ac - c) exp(-elapsed / tau). ``decay`` passes a
    precomputed :func:`lag_decay` (symbolic graphs share it between stages)."""
    d = lag_decay(time_constant, elapsed) if decay is None else decay
    return command + (applied - command) * d


def rate_limited_response(applied, command, time_constant, rate_limit, elapsed):
    """Applied force [N] ``elapsed`` [s] after a sample start at which it was ``applied`` [N],
    the (delayed) command [N] held, with the rate limited to ``rate_limit`` R > 0 [N/s] after a
    lag of ``time_constant`` tau >= 0 [s]: the piecewise solution of the module docstring
    (linear at the limit, then the lag). Works on floats and CasADi expressions (a symbolic R
    must be > 0 where used; R = 0 is :func:`lag_response`, :func:`limited_response` picks)."""
    error = command - applied
    direction = ca.sign(error)
    band = rate_limit * time_constant              # |c - F_ac| below which the lag is slower
    ramp_time = ca.fmax(ca.fabs(error) - band, 0.0) / rate_limit
    # tau = 0: the band is 0, so the lag's term vanishes whatever the clamped decay is
    tau = ca.fmax(time_constant, 1e-12)
    decay = ca.exp(-ca.fmax(elapsed - ramp_time, 0.0) / tau)
    return ca.if_else(elapsed < ramp_time, applied + direction * rate_limit * elapsed,
                      command - direction * ca.fmin(ca.fabs(error), band) * decay)


def limited_response(applied, command, time_constant, rate_limit, elapsed, decay=None):
    """The applied force [N] ``elapsed`` [s] into a sample (:func:`lag_response` without a rate
    limit, :func:`rate_limited_response` with one). ``rate_limit`` [N/s] may be a float (0 =
    none: the lag's expression, bit for bit) or a CasADi symbol (both branches, chosen at run
    time by R > 0: the native plant's generated step)."""
    unlimited = lag_response(applied, command, time_constant, elapsed, decay)
    if isinstance(rate_limit, (ca.SX, ca.MX)):
        limited = rate_limited_response(applied, command, time_constant,
                                        ca.fmax(rate_limit, 1e-300), elapsed)
        return ca.if_else(rate_limit > 0.0, limited, unlimited)
    if rate_limit == 0.0:
        return unlimited
    return rate_limited_response(applied, command, time_constant, rate_limit, elapsed)


class TransportDelay:
    """The commands sent but not yet acting: a FIFO of ``steps`` samples.

    ``push(command)`` returns the command that acts over the coming sample: the one pushed
    ``steps`` calls earlier (``initial`` [N] before that). With ``steps = 0`` it returns
    ``command``.
    """

    def __init__(self, steps: int, initial: float = 0.0) -> None:
        if isinstance(steps, bool) or int(steps) != steps or steps < 0:
            raise ValueError(f"delay steps = {steps!r} (allowed: integer >= 0)")
        self.steps = int(steps)
        self._queue: deque[float] = deque([float(initial)] * self.steps)

    def push(self, command: float) -> float:
        if not self.steps:
            return float(command)
        self._queue.append(float(command))
        return self._queue.popleft()

    @property
    def pending(self) -> list[float]:
        """The queued commands, oldest (next to act) first [N]."""
        return list(self._queue)

    def set_pending(self, commands: Iterable[float]) -> None:
        """Restore the queue (FMU set state): exactly ``steps`` commands, oldest first [N]."""
        values = [float(c) for c in commands]
        if len(values) != self.steps:
            raise ValueError(f"pending commands: {len(values)} given (allowed: {self.steps})")
        self._queue = deque(values)


__all__ = ["MAX_DELAY", "MAX_FORCE_RATE_LIMIT", "MAX_TIME_CONSTANT", "ActuatorParameters",
           "TransportDelay", "applied_force_rate", "delay_steps", "lag_decay", "lag_response",
           "limited_response", "rate_limited_response"]
