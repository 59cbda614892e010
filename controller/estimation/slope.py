"""Online estimation of the inner model's force-velocity slope from what an exoskeleton measures.

The NMPC's inner model (the paper's linearised contraction model) says how the contractile force
depends on the fibre velocity,

    F_T / (F0 cos alpha) - f_PE(l_M) = a f_L(l_M) (1 + s v) + beta v,     v = v_M / (v_max l_opt),

with the slope s = df_V/dv a library constant (2.45, the De Groote curve's at v = 0). The slope
decides how much the actuator can change the tendon force: the actuator changes the MTU's
velocity, and the force follows only as far as the fibre resists a velocity change (a muscle
with a small slope is nearly a force source: the fibre takes up the change and the tendon force
stays). A person's muscle is not the inner model: the regression plant of the paper's eq. 4
resists with dF_CE/dv about 0.4 at the force peak of a hop where the inner model has 2.0, and a
plant whose fibres are faster (v_max) has a smaller slope in the inner model's normalised
velocity. An offset on dF_T/dt (:class:`controller.estimation.offset.ForceRateOffsetEstimator`) corrects
the prediction's bias but not this sensitivity, so an NMPC that trusts the library slope pushes
too little and too late on such a muscle.

Every quantity in the relation above follows from the measurement and the inner model (its
calibrated tendon slack length included): the tendon length l_T and stiffness k_T from the
measured force through the tendon curve, the fibre length from L_MT - l_T, and the fibre
velocity from the tendon's own rate equation (paper eq. 2), dF_T/dt = k_T (dL_MT/dt -
v_M / cos alpha), with the measured force rate over ``span`` samples. On the midpoint of each
pair of samples ``span`` apart,

    y   = F_T / (F0 cos alpha) - f_PE - a f_L - beta v      (what the slope has to explain)
    phi = a f_L v                                           (its regressor)

and :class:`ForceVelocitySlopeEstimator` fits y = s phi + c by recursive least squares with
exponential forgetting over the samples where the muscle is active and the tendon loaded (a f_L
and F_T above thresholds: in flight and while standing the relation carries no information on s).
The intercept c takes up the curve's offset from a line through the origin, so s is the local
slope of the plant's force-velocity relation over the recent stance phases (the one that matters
to a prediction from the measured state), not its secant. On the inner model itself the fit is
exact up to the finite difference (2.452 against 2.451 on the default hop); the NMPC gets the
estimate through the NLP parameter ``force_velocity_slope``
(``FormulationSettings(force_velocity_slope_parameter=True)``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller.estimation.offset import compiled_or_none
from controller.nlp.formulation import MODEL_PARAMETER_NAMES, SCALING_MODEL
from controller.nmpc import FORCE_VELOCITY_SLOPES, NmpcController
from fmu_src import curves, geometry, symbolic
from fmu_src.checks import require_in_range


@dataclass(frozen=True)
class SlopeEstimatorSettings:
    """Tuning of :class:`ForceVelocitySlopeEstimator`.

    Attributes:
        span: samples between the two measurements of one regression point [1] (the force rate
            is their difference quotient: a longer span lowers the noise of the inferred fibre
            velocity, a shorter one follows the stance more closely).
        forgetting_samples: memory of the recursive least squares in informative samples [1]
            (forgetting factor 1 - 1 / forgetting_samples).
        prior_samples: weight of the library slope before any data, in samples of a typical
            regressor (phi = 0.1) [1].
        min_tendon_force: both samples carry at least this tendon force [N] (a slack or lightly
            loaded tendon gives no reliable fibre velocity).
        min_active_force: a f_L at the midpoint at least this [1].
        min_samples: informative samples before the estimate is used [1] (until then the NMPC
            keeps the library slope).
        min_slope, max_slope: the estimate is clipped to this range [1].
        deadband: the NMPC keeps the library slope while the estimate is within this fraction
            of it [1] (and, once it has left, returns to it when the estimate is back within
            half of it): on its own model the NMPC stays the paper's (the nominal 1500.0 N), a
            finite-difference estimate of 2.48 against 2.45 changes nothing but the last digit.
    """

    span: int = 5
    forgetting_samples: float = 200.0
    prior_samples: float = 10.0
    min_tendon_force: float = 300.0
    min_active_force: float = 0.1
    min_samples: int = 20
    min_slope: float = 0.05
    max_slope: float = 10.0
    deadband: float = 0.2

    def __post_init__(self) -> None:
        for name, low in (("span", 1), ("min_samples", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < low:
                raise ValueError(f"{name} = {value!r} (allowed: integer >= {low})")
        require_in_range("forgetting_samples", self.forgetting_samples, 1.0, 1e9, low_inclusive=True)
        require_in_range("prior_samples", self.prior_samples, 0.0, 1e9)
        require_in_range("min_tendon_force", self.min_tendon_force, 0.0, 1e6, "N", low_inclusive=True)
        require_in_range("min_active_force", self.min_active_force, 0.0, 1.0, low_inclusive=True)
        require_in_range("deadband", self.deadband, 0.0, 1.0, low_inclusive=True)
        FORCE_VELOCITY_SLOPES.check("min_slope", self.min_slope)
        FORCE_VELOCITY_SLOPES.check("max_slope", self.max_slope)
        if self.min_slope > self.max_slope:
            raise ValueError(f"min_slope = {self.min_slope!r} > max_slope = {self.max_slope!r} "
                             "(allowed: min_slope <= max_slope)")


def slope_regressor_function() -> ca.Function:
    """(F_T,0, F_T,1 [N], L_MT,0, L_MT,1 [m], V_MT,0, V_MT,1 [m/s], a_0, a_1 [1], h [s], model
    constants) -> (y, phi, a f_L, v) on the midpoint of two measurements h apart (module
    docstring), the model constants those of :data:`controller.nlp.formulation.MODEL_PARAMETER_NAMES`
    (the inner model's, the other constants the library's)."""
    names = "F0 F1 L0 L1 V0 V1 a0 a1 h".split()
    f0, f1, l0, l1, v0, v1, a0, a1, h = (ca.SX.sym(n) for n in names)
    m = ca.SX.sym("model", len(MODEL_PARAMETER_NAMES))
    p = symbolic.symbolic_parameters(m, "linearised", SCALING_MODEL)
    muscle, c = p.muscle, p.contraction
    force = ca.fmax(0.5 * (f0 + f1), 1.0)   # the inverse tendon curve is singular at 0 N
    rate = (f1 - f0) / h
    l_t = geometry.tendon_length_from_force(force, muscle, c.tendon_strain_at_one_norm_force,
                                            c.tendon_sharpness)
    k_t = geometry.tendon_stiffness(l_t, muscle, c.tendon_strain_at_one_norm_force,
                                    c.tendon_sharpness)
    l_m = geometry.fiber_length(0.5 * (l0 + l1), l_t, muscle)
    cos_a = geometry.cos_pennation(l_m, muscle)
    v = cos_a * (0.5 * (v0 + v1) - rate / k_t) / (muscle.max_contraction_velocity
                                                  * muscle.optimal_fiber_length)
    norm_length = l_m / muscle.optimal_fiber_length
    active = 0.5 * (a0 + a1) * curves.active_force_length(norm_length)
    y = (force / (muscle.max_isometric_force * cos_a) - curves.passive_force_length(norm_length)
         - active - c.damping * v)
    return ca.Function("force_velocity_slope_regressor", [f0, f1, l0, l1, v0, v1, a0, a1, h, m],
                       [y, active * v, active, v])


class ForceVelocitySlopeEstimator:
    """Recursive least-squares estimate of the force-velocity slope s (module docstring).

    Args:
        controller: the NMPC it estimates for (its structure must have the slope parameter and
            the linearised inner model; its inner model's slope is the library slope).
        settings: the tuning.

    Per sample, :meth:`update` with the measurement and the inner model's constants in use
    (:attr:`controller.nmpc.NmpcController.model_vector`: the calibrated model, as it changes);
    the caller gives the NMPC the slope it returns.

    Attributes:
        slope: the slope in use [1] (the library slope until ``min_samples`` informative
            samples have been seen, and while the estimate is within the deadband).
        estimate: the least-squares estimate itself [1].
        samples: informative samples so far.
    """

    def __init__(self, controller: NmpcController, settings: SlopeEstimatorSettings | None = None) -> None:
        if not controller.settings.force_velocity_slope_parameter:
            raise ValueError("force_velocity_slope_parameter = False in the controller's settings "
                             "(allowed: True: the NLP needs the slope parameter)")
        if controller.settings.inner_model != "linearised":
            raise ValueError(f"inner_model = {controller.settings.inner_model!r} with the slope "
                             "estimate (allowed: 'linearised': the estimate is the linearised "
                             "model's slope)")
        self.settings = settings or SlopeEstimatorSettings()
        self.sample_time = controller.settings.sample_time
        self._function = slope_regressor_function()
        self._compiled = compiled_or_none(self._function)
        self._n_model = len(MODEL_PARAMETER_NAMES)
        self.nominal = controller.model.contraction.force_velocity_slope
        self.reset()

    def reset(self) -> None:
        """Forget the data: the library slope again."""
        s = self.settings
        self._history: deque[tuple[float, float, float, float] | None] = deque(maxlen=s.span)
        self._theta = np.array([self.nominal, 0.0])
        # prior information: prior_samples regressors of phi = 0.1 on s, a weak one on c
        self._p = np.diag([1.0 / (s.prior_samples * 0.01), 1.0 / max(s.prior_samples, 1e-9)])
        self.samples = 0
        self.slope = self.nominal
        self.estimate = self.nominal
        self.last_regressor: tuple[float, float] | None = None

    def update(self, measurement: Sequence[float] | np.ndarray,
               model_vector: Sequence[float] | np.ndarray) -> float:
        """New sample [F_T N, L_MT m, V_MT m/s, a 1, e 1]: add the regression point between it and
        the sample ``span`` before (when both are informative) and return the slope to use [1].
        ``model_vector``: the inner model's constants in use (at least those of
        :data:`controller.nlp.formulation.MODEL_PARAMETER_NAMES`, in that order). A non-finite or
        held (unchanged) measurement adds nothing."""
        s = self.settings
        values = tuple(float(v) for v in measurement[:4])
        sample = values if all(math.isfinite(v) for v in values) else None
        if sample is not None and self._history and self._history[-1] == sample:
            sample = None   # a held (stale) measurement: its force rate is no force rate
        old = self._history[0] if len(self._history) == s.span else None
        self._history.append(sample)
        self.last_regressor = None
        if (old is not None and sample is not None and min(old[0], sample[0]) >= s.min_tendon_force):
            model = model_vector[:self._n_model]
            args = (old[0], sample[0], old[1], sample[1], old[2], sample[2], old[3], sample[3],
                    s.span * self.sample_time)
            y, phi, active, _ = self._evaluate(args, model)
            if active >= s.min_active_force and math.isfinite(y) and math.isfinite(phi):
                self._add(y, phi)
                self.last_regressor = (y, phi)
        slope = self.nominal
        if self.samples >= s.min_samples:
            estimate = min(max(float(self._theta[0]), s.min_slope), s.max_slope)
            band = s.deadband * self.nominal * (0.5 if self.slope != self.nominal else 1.0)
            if abs(estimate - self.nominal) > band:
                slope = estimate
        self.estimate = float(self._theta[0])
        self.slope = slope
        return slope

    def _evaluate(self, args: tuple[float, ...], model: np.ndarray) -> tuple[float, ...]:
        compiled = self._compiled
        if compiled is None:
            return tuple(float(v) for v in self._function(*args, model))
        buffers = compiled.inputs
        for buffer, value in zip(buffers[:9], args, strict=True):
            buffer[0] = value
        buffers[9][:] = model
        return tuple(float(v[0]) for v in compiled.evaluate())

    def _add(self, y: float, phi: float) -> None:
        """One RLS step on y = [phi 1] theta with forgetting."""
        lam = 1.0 - 1.0 / self.settings.forgetting_samples
        h = np.array([phi, 1.0])
        ph = self._p @ h
        gain = ph / (lam + h @ ph)
        self._theta = self._theta + gain * (y - h @ self._theta)
        self._p = (self._p - np.outer(gain, ph)) / lam
        self.samples += 1

    def snapshot(self) -> dict:
        return {"history": list(self._history), "theta": self._theta.copy(), "p": self._p.copy(),
                "samples": self.samples, "slope": self.slope, "estimate": self.estimate}

    def restore(self, state: dict) -> None:
        self._history = deque(state["history"], maxlen=self.settings.span)
        self._theta = np.array(state["theta"], dtype=float)
        self._p = np.array(state["p"], dtype=float)
        self.samples = int(state["samples"])
        self.slope = float(state["slope"])
        self.estimate = float(state["estimate"])


__all__ = ["ForceVelocitySlopeEstimator", "SlopeEstimatorSettings", "slope_regressor_function"]
