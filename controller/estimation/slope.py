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

The estimator itself (the history, the held-sample and informative-sample tests, the least
squares, the clip and the deadband, with their formulas) is C, one source for both controller
FMUs: ``csrc/force_velocity_slope.c`` / ``.h`` (:mod:`controller.clib`). This module
keeps the settings and their checks, the regressor's equation (:func:`slope_regressor_function`,
CasADi, generated to C and called from the C code) and the binding.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller import clib
from controller.nlp.formulation import MODEL_PARAMETER_NAMES, SCALING_MODEL
from controller.nmpc import FORCE_VELOCITY_SLOPES, NmpcController
from fmu_src import curves, geometry, symbolic
from fmu_src.checks import require_in_range
from fmu_src.compiled import CompiledFunction

#: Largest ``min_samples`` (the C count is a 64-bit integer; far above any run's samples).
MAX_MIN_SAMPLES = 10**15


@functools.cache
def max_span() -> int:
    """The longest ``span`` the C state holds (``FORCE_VELOCITY_SLOPE_MAX_SPAN``) [1]."""
    return int(clib.declare("force_velocity_slope_max_span", ctypes.c_int)())


@dataclass(frozen=True)
class SlopeEstimatorSettings:
    """Tuning of :class:`ForceVelocitySlopeEstimator`.

    Attributes:
        span: samples between the two measurements of one regression point [1], at most
            :func:`max_span` (the force rate is their difference quotient: a longer span lowers
            the noise of the inferred fibre velocity, a shorter one follows the stance more
            closely).
        forgetting_samples: memory of the recursive least squares in informative samples [1]
            (forgetting factor 1 - 1 / forgetting_samples).
        prior_samples: weight of the library slope before any data, in samples of a typical
            regressor (phi = 0.1) [1].
        min_tendon_force: both samples carry at least this tendon force [N] (a slack or lightly
            loaded tendon gives no reliable fibre velocity).
        min_active_force: a f_L at the midpoint at least this [1].
        min_samples: informative samples before the estimate is used [1], at most
            :data:`MAX_MIN_SAMPLES` (until then the NMPC keeps the library slope).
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
        for name, low, high in (("span", 1, max_span()), ("min_samples", 0, MAX_MIN_SAMPLES)):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or not low <= value <= high:
                raise ValueError(f"{name} = {value!r} (allowed: integer in [{low}, {high}])")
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


class _CSettings(ctypes.Structure):
    """``ForceVelocitySlopeSettings`` of ``csrc/force_velocity_slope.h`` (its size is checked
    against the library's)."""

    _fields_ = [("span", ctypes.c_int), ("sample_time", ctypes.c_double),
                ("forgetting_samples", ctypes.c_double), ("prior_samples", ctypes.c_double),
                ("min_tendon_force", ctypes.c_double), ("min_active_force", ctypes.c_double),
                ("min_samples", ctypes.c_longlong), ("min_slope", ctypes.c_double),
                ("max_slope", ctypes.c_double), ("deadband", ctypes.c_double),
                ("library_slope", ctypes.c_double)]


class _Library:
    """The estimator's C functions (``csrc/force_velocity_slope.h``), declared once."""

    def __init__(self) -> None:
        p, d, i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
        d_out = ctypes.POINTER(ctypes.c_double)
        size = clib.declare("force_velocity_slope_settings_size", i)()
        if size != ctypes.sizeof(_CSettings):
            raise clib.EstimationLibraryError(
                f"ForceVelocitySlopeSettings has {size} bytes in the C library, the binding's "
                f"{ctypes.sizeof(_CSettings)} (csrc/force_velocity_slope.h and slope.py differ)")
        self.state_size = clib.declare("force_velocity_slope_state_size", i)()
        self.reset = clib.declare("force_velocity_slope_reset", None, p, p)
        self.state_valid = clib.declare("force_velocity_slope_state_valid", i, p, p)
        self.update = clib.declare("force_velocity_slope_update", i, p, p, p, p, p)
        self.set_fit = clib.declare("force_velocity_slope_set_fit", None, p, d, d)
        self.fit = clib.declare("force_velocity_slope_fit", None, p, d_out, d_out)
        self.slope = clib.declare("force_velocity_slope_slope", d, p)
        self.estimate = clib.declare("force_velocity_slope_estimate", d, p)
        self.samples = clib.declare("force_velocity_slope_samples", ctypes.c_longlong, p)
        self.last_regressor = clib.declare("force_velocity_slope_last_regressor", i, p, d_out,
                                           d_out)


@functools.cache
def _library() -> _Library:
    return _Library()


class ForceVelocitySlopeEstimator:
    """Recursive least-squares estimate of the force-velocity slope s (module docstring; the
    estimator runs in C, ``csrc/force_velocity_slope.c``).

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
        last_regressor: (y, phi) [1] of the pair the last sample added, None if it added none.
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
        self.nominal = controller.model.contraction.force_velocity_slope
        s = self.settings
        self._c = _library()
        self._c_settings = _CSettings(
            s.span, self.sample_time, s.forgetting_samples, s.prior_samples, s.min_tendon_force,
            s.min_active_force, s.min_samples, s.min_slope, s.max_slope, s.deadband, self.nominal)
        self._regressor = clib.c_function(CompiledFunction(slope_regressor_function()))
        self._state = clib.CState(self._c.state_size)
        # the C calls' arguments, as addresses (the buffers stay where they are)
        self._measurement = (ctypes.c_double * 4)()
        self._model = np.zeros(len(MODEL_PARAMETER_NAMES))
        self._addresses = (ctypes.addressof(self._state.buffer), ctypes.addressof(self._c_settings),
                           ctypes.addressof(self._regressor.struct),
                           ctypes.addressof(self._measurement), self._model.ctypes.data)
        self._out = (ctypes.c_double(), ctypes.c_double())
        self.reset()

    def reset(self) -> None:
        """Forget the data: the library slope again."""
        self._c.reset(self._addresses[0], self._addresses[1])

    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (the ctypes mirror; read only): what a native build
        writes into its sources as constants (cosim/export/native/robust_build.py)."""
        return self._c_settings

    @property
    def c_arguments(self) -> tuple[int, int, int]:
        """The addresses of its C settings and state structs and of its regressor's
        EstFunction (``csrc/force_velocity_slope.h``), for C code that runs the mechanism on
        them (the robust composition)."""
        return self._addresses[1], self._addresses[0], self._addresses[2]

    def update(self, measurement: Sequence[float] | np.ndarray,
               model_vector: Sequence[float] | np.ndarray) -> float:
        """New sample [F_T N, L_MT m, V_MT m/s, a 1, e 1]: add the regression point between it and
        the sample ``span`` before (when both are informative) and return the slope to use [1].
        ``model_vector``: the inner model's constants in use (at least those of
        :data:`controller.nlp.formulation.MODEL_PARAMETER_NAMES`, in that order). A non-finite or
        held (unchanged) measurement adds nothing."""
        m = self._measurement
        m[0], m[1], m[2], m[3] = (float(measurement[0]), float(measurement[1]),
                                  float(measurement[2]), float(measurement[3]))
        self._model[:] = model_vector[:len(self._model)]
        state = self._addresses[0]
        status = self._c.update(*self._addresses)
        if status != 0:
            raise RuntimeError(f"force_velocity_slope_regressor returned {status}")
        return self._c.slope(state)

    @property
    def slope(self) -> float:
        return self._c.slope(self._addresses[0])

    @property
    def estimate(self) -> float:
        return self._c.estimate(self._addresses[0])

    @property
    def samples(self) -> int:
        return self._c.samples(self._addresses[0])

    @property
    def last_regressor(self) -> tuple[float, float] | None:
        y, phi = self._out
        if not self._c.last_regressor(self._addresses[0], ctypes.byref(y), ctypes.byref(phi)):
            return None
        return (y.value, phi.value)

    def _fit(self) -> np.ndarray:
        """theta = [slope, intercept] [1] of the C state."""
        slope, intercept = self._out
        self._c.fit(self._addresses[0], ctypes.byref(slope), ctypes.byref(intercept))
        return np.array([slope.value, intercept.value])

    def snapshot(self) -> dict:
        """The C state's bytes (``state``, as uint8: the FMU state format keeps arrays) and the
        fit ``theta`` = [slope, intercept] [1] read from them (see :meth:`restore`)."""
        return {"state": np.frombuffer(self._state.snapshot(), dtype=np.uint8).copy(),
                "theta": self._fit()}

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot` of an estimator with the same settings; its ``theta``
        is written after the bytes (so a caller may start the fit from a chosen one). A state
        these settings cannot continue from (another span, corrupt bytes) is refused."""
        before = self._state.snapshot()
        self._state.restore(np.asarray(state["state"], dtype=np.uint8).tobytes())
        if not self._c.state_valid(self._addresses[0], self._addresses[1]):
            self._state.restore(before)
            raise ValueError(f"state: not a slope estimator's state with span = "
                             f"{self.settings.span} (allowed: a snapshot of one built alike)")
        theta = state["theta"]
        self._c.set_fit(self._addresses[0], float(theta[0]), float(theta[1]))


__all__ = ["ForceVelocitySlopeEstimator", "MAX_MIN_SAMPLES", "SlopeEstimatorSettings", "max_span",
           "slope_regressor_function"]
