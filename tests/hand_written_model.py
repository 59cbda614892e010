"""The default plant written out again in numpy, for references independent of the project's code.

Nothing here imports an equation from ``fmu_src``: the curves, the geometry, the contraction, the
activation, the excitation and the leg are the published formulas, typed in again, so that a
test comparing the project with them compares two independent implementations. Only the data
(the lumped triceps surae's F0, l_opt, alpha_opt, l_Ts, v_max) is read from the project, since
it is a table of numbers, not an equation.

- Curves: De Groote et al. 2016 as in OpenSim 4.6 DeGrooteFregly2016Muscle (the paper's
  b11..b34 with b11 raised so that f_L(1) = 1; f_PE zero at l~M = 0.2, one at 1 + e0; the tendon
  c1 exp(kT (l~T - c2)) - c3 made one-sided by a softplus of sharpness 50).
- Geometry: constant fibre thickness, l_M sin(alpha) = l_opt sin(alpha_opt); l_MT = l_T + l_M
  cos(alpha).
- Contraction (the ``linearised`` model, docs/background.md): F~ = a f_L (1 + s v~) + f_PE +
  beta v~ solved for v~, with s = df_V/dv~ at 0 of De Groote's force-velocity curve.
- Activation: De Groote 2016 eq. 1-2, tau_a 15 ms, tau_d 60 ms, tanh switch b = 0.1.
- Excitation: 1 for 10 % of each 0.4 s period from t = 0.05 s, else 0.
- Leg (paper eq. 6): d2L_MT/dt2 = -(g / W) (F_T + F_ac - W), W 700 N, g 9.81 m/s^2.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fmu_src.leg import HoppingParameters

# De Groote et al. 2016 curves (OpenSim 4.6 DeGrooteFregly2016Muscle constants)
ACTIVE_FL_B = ((0.8150671134243542, 1.055033428970575, 0.162384573599574, 0.063303448465465),
               (0.433004984392647, 0.716775413397760, -0.029947116970696, 0.200356847296188),
               (0.1, 1.0, 0.5 / np.sqrt(2.0), 0.0))
PASSIVE_EXPONENT, PASSIVE_STRAIN_AT_ONE, PASSIVE_ZERO_LENGTH = 4.0, 0.6, 0.2
TENDON_C1, TENDON_C2, TENDON_C3, TENDON_STRAIN_AT_ONE = 0.2, 1.0, 0.2, 0.049
TENDON_KT = np.log((1.0 + TENDON_C3) / TENDON_C1) / (1.0 + TENDON_STRAIN_AT_ONE - TENDON_C2)
TENDON_SHARPNESS = 50.0
FORCE_VELOCITY_D = (-0.3211346127989808, -8.149, -0.374, 0.8825327733249912)

# the linearised contraction, the activation, the excitation and the leg (defaults)
DAMPING = 0.1
ACTIVATION_TIME_CONSTANT, DEACTIVATION_TIME_CONSTANT, ACTIVATION_SMOOTHING = 0.015, 0.060, 0.1
PULSE_ONSET, PULSE_PERIOD, PULSE_ON = 0.05, 0.4, 0.04
BODY_WEIGHT, GRAVITY = 700.0, 9.81


def active_force_length(norm_length: float) -> float:
    """f_L(l~M) [1]: sum of b1 exp(-0.5 (l~M - b2)^2 / (b3 + b4 l~M)^2)."""
    return sum(b1 * np.exp(-0.5 * (norm_length - b2) ** 2 / (b3 + b4 * norm_length) ** 2)
               for b1, b2, b3, b4 in ACTIVE_FL_B)


def passive_force_length(norm_length: float) -> float:
    """f_PE(l~M) [1], zero at l~M = 0.2 and one at 1 + e0."""
    offset = np.exp(PASSIVE_EXPONENT * (PASSIVE_ZERO_LENGTH - 1.0) / PASSIVE_STRAIN_AT_ONE)
    return ((np.exp(PASSIVE_EXPONENT * (norm_length - 1.0) / PASSIVE_STRAIN_AT_ONE) - offset)
            / (np.exp(PASSIVE_EXPONENT) - offset))


def tendon_force_length(norm_length: float) -> float:
    """One-sided f_T(l~T) [1]: softplus of c1 exp(kT (l~T - c2)) - c3."""
    raw = TENDON_SHARPNESS * (TENDON_C1 * np.exp(TENDON_KT * (norm_length - TENDON_C2)) - TENDON_C3)
    return float(np.logaddexp(0.0, raw)) / TENDON_SHARPNESS


def force_velocity_slope_at_zero() -> float:
    """df_V/dv~ at v~ = 0 [1] of f_V = d1 ln(d2 v~ + d3 + sqrt((d2 v~ + d3)^2 + 1)) + d4."""
    d1, d2, d3, _ = FORCE_VELOCITY_D
    return d1 * d2 / np.sqrt(d3 * d3 + 1.0)


class HandWrittenLeg:
    """The default hopping leg, state [l_M, L_MT, dL_MT/dt, a] (SI units)."""

    def __init__(self, params: HoppingParameters | None = None) -> None:
        muscle = (params or HoppingParameters()).muscle
        self.f0 = muscle.max_isometric_force
        self.l_opt = muscle.optimal_fiber_length
        self.l_ts = muscle.tendon_slack_length
        self.v_max = muscle.max_contraction_velocity
        self.height = self.l_opt * np.sin(muscle.pennation_angle)   # constant fibre thickness
        self.slope = force_velocity_slope_at_zero()

    def tendon_force(self, fiber_length: float, mtu_length: float) -> float:
        """F_T [N] of the tendon between the MTU ends and the fibre's projection."""
        tendon_length = mtu_length - np.sqrt(fiber_length ** 2 - self.height ** 2)
        return self.f0 * tendon_force_length(tendon_length / self.l_ts)

    def derivative(self, x: np.ndarray, excitation: float, actuator_force: float = 0.0) -> np.ndarray:
        """dx/dt of the state x at an excitation [1] and an actuator force [N]."""
        l_m, l_mt, v_mt, a = x
        cos_a = np.sqrt(l_m ** 2 - self.height ** 2) / l_m
        force = self.tendon_force(l_m, l_mt)
        active = a * active_force_length(l_m / self.l_opt)
        passive = passive_force_length(l_m / self.l_opt)
        v_norm = (force / (self.f0 * cos_a) - passive - active) / (self.slope * active + DAMPING)
        f = 0.5 * np.tanh(ACTIVATION_SMOOTHING * (excitation - a))
        z = 0.5 + 1.5 * a
        rate = (f + 0.5) / (ACTIVATION_TIME_CONSTANT * z) + (0.5 - f) * z / DEACTIVATION_TIME_CONSTANT
        return np.array([v_norm * self.v_max * self.l_opt, v_mt,
                         -(GRAVITY / BODY_WEIGHT) * (force + actuator_force - BODY_WEIGHT),
                         rate * (excitation - a)])

    def standing_state(self) -> np.ndarray:
        """a = 0, at rest, F_T = W: the tendon length on the tendon curve, the fibre length where
        the passive force carries W (the linearised fibre velocity's root at a = 0)."""
        tendon_length = self.l_ts * brentq(
            lambda n: self.f0 * tendon_force_length(n) - BODY_WEIGHT, 0.9, 1.2, xtol=1e-16,
            rtol=4 * np.finfo(float).eps)

        def imbalance(l_m: float) -> float:
            cos_a = np.sqrt(l_m ** 2 - self.height ** 2) / l_m
            return self.f0 * passive_force_length(l_m / self.l_opt) * cos_a - BODY_WEIGHT

        l_m = brentq(imbalance, max(1.0001 * self.height, 0.3 * self.l_opt), 2.0 * self.l_opt,
                     xtol=1e-16, rtol=4 * np.finfo(float).eps)
        return np.array([l_m, tendon_length + np.sqrt(l_m ** 2 - self.height ** 2), 0.0, 0.0])

    def simulate(self, duration: float, sample_step: float = 1e-3, rtol: float = 1e-10,
                 atol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
        """(sample times [s], tendon force [N]) of solve_ivp (DOP853) from standing, restarted
        at every excitation switch so that no step crosses a jump."""
        n = int(round(duration / sample_step))
        times = np.arange(n + 1) * sample_step
        switches = sorted(t for k in range(int(duration / PULSE_PERIOD) + 2)
                          for t in (PULSE_ONSET + k * PULSE_PERIOD,
                                    PULSE_ONSET + k * PULSE_PERIOD + PULSE_ON)
                          if 0.0 < t < duration)
        bounds = [0.0, *switches, duration]
        x = self.standing_state()
        force = np.empty(n + 1)
        for t0, t1 in zip(bounds[:-1], bounds[1:], strict=True):
            middle = 0.5 * (t0 + t1) - PULSE_ONSET
            excitation = 1.0 if middle >= 0.0 and middle % PULSE_PERIOD < PULSE_ON else 0.0
            last = t1 == duration
            inside = (times >= t0 - 1e-12) & ((times < t1 - 1e-12) | last)
            wanted = np.clip(times[inside], t0, t1)
            solution = solve_ivp(lambda _t, y, e=excitation: self.derivative(y, e), (t0, t1), x,
                                 method="DOP853", rtol=rtol, atol=atol, dense_output=True)
            if not solution.success:
                raise RuntimeError(f"solve_ivp failed on [{t0}, {t1}]: {solution.message}")
            force[inside] = [self.tendon_force(*solution.sol(t)[:2]) for t in wanted]
            x = solution.y[:, -1]
        return times, force


__all__ = ["HandWrittenLeg", "active_force_length", "force_velocity_slope_at_zero",
           "passive_force_length", "tendon_force_length"]
