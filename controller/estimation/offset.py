"""Offset-free MPC for the NMPC from what an exoskeleton measures: an integrating disturbance
on the inner model's force dynamics.

The NMPC's inner model is not the person: its tendon-force rate dF_T/dt is wrong by an amount
that depends on the state (the force-velocity curve, the tendon and passive curves, the damping,
the muscle parameters). Offset-free MPC lumps that error into a disturbance d [N/s] on dF_T/dt,

    F_T,k+1 = Phi_F(x_k, u_k, e_k) + d_k T_s,        d_k+1 = d_k + w_k,

with Phi_F the inner model's one-interval prediction (the NLP's own step,
:attr:`controller.nlp.formulation.Formulation.step_function`), estimates d from the prediction error
of the measured force, and lets the NMPC predict with the estimate held over its horizon
(``FormulationSettings(force_rate_offset=True)``, :attr:`controller.nmpc.NmpcController.force_rate_offset`).
The other states (MTU length and velocity, activation) are measured and their dynamics (eq. 6,
the activation dynamics) carry no muscle model, so one disturbance suffices.

The estimator is a scalar Kalman filter of that random walk with the measured one-step error
y_k = F_T,k - Phi_F(x_k-1, u_k-1, e_k-1) = d T_s + v_k (process noise q [(N/s)^2 per step],
measurement noise r [N^2]); its steady-state gain makes it a first-order filter of the error rate
y / T_s with the time constant :attr:`ForceRateOffsetEstimator.time_constant`. Two rules keep it
from doing harm: the estimate is clipped to +-``max_offset`` and it decays to zero while the
tendon is unloaded (F_T below ``active_force``: flight, where there is no stance to predict and
the force rates are those of a slack tendon).

With a noisy force measurement (white, sigma_F [N]: :meth:`ForceRateOffsetEstimator.set_measurement_noise`,
from the standing calibration) the measured force is filtered too: with the one-step
prediction's own error variance q_F (:attr:`EstimatorSettings.prediction_noise`), the steady-state
scalar Kalman filter of F_T has the prior variance P = (q_F + sqrt(q_F^2 + 4 q_F sigma_F^2)) / 2
and the gain G = P / (P + sigma_F^2), and the NMPC starts from

    F_hat_k = F_pred,k + G (F_T,k - F_pred,k)

(:attr:`ForceRateOffsetEstimator.filtered_force`); the offset's measurement noise becomes
r_y = r + P + sigma_F^2 (the innovation's variance), so its gain falls with the noise, and the
noise still left in the estimate, sigma_d = sqrt(w / (2 - w) r_y) / T_s (w = K T_s, the
estimate an exponential average of y / T_s), is not handed to the NMPC: it gets the estimate
shrunk towards 0 by :attr:`EstimatorSettings.noise_sigmas` sigma_d (with the one-sided clip,
noise alone otherwise makes a positive offset of about 0.4 sigma_d, and the NMPC over-assists).
Without noise G = 1, sigma_d = 0: the measured force, the gains and the estimate above. Plain
arithmetic on scalars.

:class:`controller.configurations.robust.EstimatingNmpc` runs it beside the NMPC, in the robust
configuration's order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller.nmpc import NmpcController
from fmu_src.checks import require_in_range


@dataclass(frozen=True)
class EstimatorSettings:
    """Tuning of :class:`ForceRateOffsetEstimator`.

    Attributes:
        process_noise: q, variance of the disturbance's random walk per sample [(N/s)^2].
        measurement_noise: r, variance of the force measurement's one-step error [N^2].
        max_offset: d is clipped to [min_offset, max_offset] [N/s].
        min_offset: the lower clip [N/s] (None: -max_offset). The default 0 lets the estimate
            only raise the predicted force: measured on the mismatch cases, a negative offset
            (the model over-predicting the rise) held over the horizon lowers the forecast just
            before the landing peaks of the De Groote plant (worst peak 1.008 -> 1.031 x the
            threshold), and the one-sided estimate was as good or better on every case.
        active_force: below this measured tendon force [N] the estimate decays (flight).
        decay: factor per sample of that decay [1].
        prediction_noise: q_F, the variance of the inner model's one-step force prediction
            beyond the offset [N^2], for the force filter with a noisy measurement.
        noise_sigmas: the offset handed to the NMPC is the estimate shrunk towards 0 by this
            many standard deviations of its noise [1] (module docstring).
    """

    process_noise: float = 1e8
    measurement_noise: float = 1.0
    max_offset: float = 5e4
    min_offset: float | None = 0.0
    active_force: float = 50.0
    decay: float = 0.9
    prediction_noise: float = 25.0
    noise_sigmas: float = 2.0

    def __post_init__(self) -> None:
        require_in_range("process_noise", self.process_noise, 0.0, 1e20)
        require_in_range("measurement_noise", self.measurement_noise, 0.0, 1e12)
        require_in_range("max_offset", self.max_offset, 0.0, 1e9, "N/s", low_inclusive=True)
        if self.min_offset is not None:
            require_in_range("min_offset", self.min_offset, -self.max_offset, self.max_offset,
                             "N/s", low_inclusive=True)
        require_in_range("active_force", self.active_force, 0.0, 1e6, "N", low_inclusive=True)
        require_in_range("decay", self.decay, 0.0, 1.0, low_inclusive=True)
        require_in_range("prediction_noise", self.prediction_noise, 0.0, 1e12, "N^2")
        require_in_range("noise_sigmas", self.noise_sigmas, 0.0, 100.0, low_inclusive=True)
def steady_state_gain(process_noise: float, measurement_noise: float, sample_time: float) -> float:
    """Steady-state Kalman gain K of d_k+1 = d_k + w (var q), y = T_s d + v (var r): the update
    is d <- d + K (y - T_s d); K T_s in (0, 1] is the filter's weight of the newest error rate."""
    h, q, r = sample_time, process_noise, measurement_noise
    # Riccati: P = P^- (1 - K h), P^- = P + q, K = P^- h / (h^2 P^- + r)  ->  quadratic in P^-
    # h^2 P^-^2 - q h^2 P^- - q r = 0
    p_prior = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r / (h * h)))
    return p_prior * h / (h * h * p_prior + r)


class ForceRateOffsetEstimator:
    """Kalman estimate of the offset d [N/s] on the inner model's dF_T/dt (module docstring).

    Args:
        controller: the NMPC whose inner model predicts (its formulation's one-interval step,
            compiled to C once for the real-time path) and whose model constants are used.
        settings: the filter's tuning.
    """

    def __init__(self, controller: NmpcController, settings: EstimatorSettings | None = None) -> None:
        self.settings = settings or EstimatorSettings()
        f = controller.formulation
        s = f.settings
        self.sample_time = s.sample_time
        self._exact_gain = steady_state_gain(self.settings.process_noise,
                                             self.settings.measurement_noise, self.sample_time)
        self.set_measurement_noise(0.0)
        # the NLP's own one-interval step, only its force, compiled: a few us per sample (its
        # state z has the applied force as a sixth entry with the "lag" actuator model)
        self._lag = f.lag
        n = f.n_state
        z, u, e = ca.SX.sym("z", n), ca.SX.sym("u"), ca.SX.sym("e")
        m = ca.SX.sym("model", f.step_function.size1_in(3))
        self._function = ca.Function("next_tendon_force", [z, u, e, m],
                                     [f.step_function(z, u, e, m)[0] * s.variable_force_scale])
        self._offset_scale = [(float(o), float(c)) for o, c in
                              zip(f.unscale_state(np.zeros(n)),
                                  f.unscale_state(np.ones(n)) - f.unscale_state(np.zeros(n)),
                                  strict=True)]
        self._force_scale = s.actuator_force_scale
        self._min_force = s.min_tendon_force
        self._compiled = compiled_or_none(self._function)
        self._model: np.ndarray | None = None
        self.reset()

    @property
    def time_constant(self) -> float:
        """Time constant [s] of the equivalent first-order filter of the error rate."""
        weight = min(self.gain * self.sample_time, 1.0)
        return math.inf if weight <= 0.0 else (
            -self.sample_time / math.log(1.0 - weight) if weight < 1.0 else 0.0)

    def set_measurement_noise(self, force_sigma: float) -> None:
        """The force measurement's white noise [N] (module docstring): the force filter's gain
        :attr:`force_gain` and the offset's :attr:`gain` from it (0: exact, G = 1)."""
        require_in_range("force_sigma", force_sigma, 0.0, 1e5, "N", low_inclusive=True)
        variance = float(force_sigma) ** 2
        #: the measurement noise sigma_F [N] the filters are set for
        self.force_sigma = float(force_sigma)
        if variance == 0.0:
            self.force_gain = 1.0
            self.gain = self._exact_gain
            #: sigma_d, the noise left in the estimate [N/s] (module docstring)
            self.offset_noise = 0.0
            return
        q = self.settings.prediction_noise
        prior = 0.5 * (q + math.sqrt(q * q + 4.0 * q * variance))
        #: G, the weight of the measured force in :attr:`filtered_force` [1]
        self.force_gain = prior / (prior + variance)
        innovation = self.settings.measurement_noise + prior + variance
        self.gain = steady_state_gain(self.settings.process_noise, innovation, self.sample_time)
        weight = min(self.gain * self.sample_time, 1.0)
        self.offset_noise = math.sqrt(weight / (2.0 - weight) * innovation) / self.sample_time

    def reset(self) -> None:
        """Forget the estimate and the last sample (the noise it is set for stays)."""
        self.offset = 0.0
        self._prediction = math.nan
        self.last_error = 0.0
        #: the filtered tendon force of the last update [N] (module docstring)
        self.filtered_force = math.nan

    def snapshot(self) -> dict:
        """The estimate, the pending prediction and the last error (plain data), for
        :meth:`restore`."""
        return {"offset": self.offset, "prediction": self._prediction,
                "last_error": self.last_error, "filtered_force": self.filtered_force,
                "force_sigma": self.force_sigma}

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot`."""
        self.offset = float(state["offset"])
        self._prediction = float(state["prediction"])
        self.last_error = float(state["last_error"])
        self.filtered_force = float(state["filtered_force"])
        if float(state["force_sigma"]) != self.force_sigma:
            self.set_measurement_noise(float(state["force_sigma"]))

    def update(self, measurement: Sequence[float] | np.ndarray) -> float:
        """New sample [F_T N, L_MT m, V_MT m/s, a 1, e 1]: correct d with the error of the last
        prediction (see :meth:`predict`) and return it [N/s]."""
        s = self.settings
        force = float(measurement[0])
        self.filtered_force = force
        if not math.isfinite(force):
            self._prediction = math.nan
            return self.nmpc_offset
        if math.isfinite(self._prediction) and self.force_gain < 1.0:
            self.filtered_force = self._prediction + self.force_gain * (force - self._prediction)
        if force < s.active_force:
            self.offset *= s.decay
        elif math.isfinite(self._prediction):
            error = force - self._prediction
            self.last_error = error
            self.offset += self.gain * error   # error = y - T_s d: the innovation
            low = -s.max_offset if s.min_offset is None else s.min_offset
            self.offset = min(max(self.offset, low), s.max_offset)
        self._prediction = math.nan
        return self.nmpc_offset

    @property
    def nmpc_offset(self) -> float:
        """The offset handed to the NMPC [N/s]: the estimate shrunk towards 0 by
        ``noise_sigmas`` x :attr:`offset_noise` (the estimate itself without noise)."""
        allowance = self.settings.noise_sigmas * self.offset_noise
        if allowance == 0.0:
            return self.offset
        return math.copysign(max(abs(self.offset) - allowance, 0.0), self.offset)

    def predict(self, measurement: Sequence[float] | np.ndarray, actuator_force: float,
                model_vector: np.ndarray, applied_force: float = 0.0) -> None:
        """Store the prediction of the next measured force: the inner model over one interval
        from ``measurement`` with ``actuator_force`` [N] acting on the plant (the command of
        this sample, or the delayed one), plus d T_s; ``applied_force`` [N] is the applied force
        at the sample start (the "lag" actuator model's state; unused otherwise)."""
        values = [float(v) for v in measurement[:5]]
        if not (all(math.isfinite(v) for v in values) and math.isfinite(actuator_force)
                and math.isfinite(applied_force)):
            self._prediction = math.nan
            return
        physical = (max(values[0], self._min_force), values[1], values[2],
                    min(max(values[3], 0.0), 1.0), actuator_force)
        if self._lag:
            physical = (*physical, applied_force)
        excitation = min(max(values[4], 0.0), 1.0)
        compiled = self._compiled
        if compiled is None:
            z = [(x - o) / c for x, (o, c) in zip(physical, self._offset_scale, strict=True)]
            force = float(self._function(z, actuator_force / self._force_scale, excitation,
                                         model_vector))
        else:
            z_buffer, u_buffer, e_buffer, m_buffer = compiled.inputs
            for i, (x, (o, c)) in enumerate(zip(physical, self._offset_scale, strict=True)):
                z_buffer[i] = (x - o) / c
            u_buffer[0] = actuator_force / self._force_scale
            e_buffer[0] = excitation
            if model_vector is not self._model:      # the model rarely changes
                m_buffer[:] = model_vector
                self._model = model_vector
            force = float(compiled.evaluate()[0][0])
        self._prediction = force + self.offset * self.sample_time


def compiled_or_none(function: ca.Function):
    """``function`` compiled to C and called through ctypes (:class:`fmu_src.compiled.CompiledFunction`),
    or None when no C compiler is available (the CasADi Function is called then)."""
    from fmu_src.compiled import CompiledFunction

    try:
        return CompiledFunction(function)
    except (RuntimeError, OSError):
        return None


__all__ = ["EstimatorSettings", "ForceRateOffsetEstimator", "compiled_or_none",
           "steady_state_gain"]
