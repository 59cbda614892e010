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
(its steady-state gain: a first-order filter of the error rate with the time constant
:attr:`ForceRateOffsetEstimator.time_constant`); two rules keep it from doing harm: the estimate
is clipped to [``min_offset``, ``max_offset``] and it decays to zero while the tendon is unloaded.
With a noisy force measurement (:meth:`ForceRateOffsetEstimator.set_measurement_noise`, from the
standing calibration) the measured force is filtered too (:attr:`ForceRateOffsetEstimator.filtered_force`)
and the offset handed to the NMPC is the estimate shrunk by ``noise_sigmas`` times the noise
left in it (:attr:`ForceRateOffsetEstimator.nmpc_offset`).

The estimator's arithmetic is written once, in C (``controller/clib/csrc/force_rate_offset.c``,
its header has the formulas), and run from that source by both controller FMUs; this module
checks the settings, builds the CasADi Function of the inner model's one-interval force that
the C code calls, and holds the C state (:mod:`controller.clib`).

:class:`controller.configurations.robust.EstimatingNmpc` runs it beside the NMPC, in the robust
configuration's order.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from controller import clib
from controller.nmpc import NmpcController
from fmu_src.checks import require_in_range
from fmu_src.compiled import CompiledFunction

#: FORCE_RATE_OFFSET_MAX_STATE of csrc/force_rate_offset.h: the inner model's largest state
#: (F_T, L_MT, V_MT, a, the command, the applied force of the "lag" actuator model)
_MAX_STATE = 6
#: FORCE_RATE_OFFSET_N_MEASUREMENT: F_T, L_MT, V_MT, a, e
N_MEASUREMENT = 5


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


class _CSettings(ctypes.Structure):
    """``ForceRateOffsetSettings`` of ``csrc/force_rate_offset.h`` (the header has the units)."""

    _fields_ = [("sample_time", ctypes.c_double), ("process_noise", ctypes.c_double),
                ("measurement_noise", ctypes.c_double), ("min_offset", ctypes.c_double),
                ("max_offset", ctypes.c_double), ("active_force", ctypes.c_double),
                ("decay", ctypes.c_double), ("prediction_noise", ctypes.c_double),
                ("noise_sigmas", ctypes.c_double),
                ("state_offset", ctypes.c_double * _MAX_STATE),
                ("state_scale", ctypes.c_double * _MAX_STATE),
                ("actuator_force_scale", ctypes.c_double), ("min_tendon_force", ctypes.c_double),
                ("n_state", ctypes.c_int)]


class _CState(ctypes.Structure):
    """``ForceRateOffsetState`` of ``csrc/force_rate_offset.h``: a view of the C state's bytes."""

    _fields_ = [("offset", ctypes.c_double), ("prediction", ctypes.c_double),
                ("last_error", ctypes.c_double), ("filtered_force", ctypes.c_double),
                ("force_sigma", ctypes.c_double), ("force_gain", ctypes.c_double),
                ("gain", ctypes.c_double), ("offset_noise", ctypes.c_double)]


@functools.cache
def _library() -> SimpleNamespace:
    """The C functions of the estimator, declared once (the library is built on first use)."""
    p, d, i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
    c = SimpleNamespace(
        settings_size=clib.declare("force_rate_offset_settings_size", i),
        state_size=clib.declare("force_rate_offset_state_size", i),
        max_state=clib.declare("force_rate_offset_max_state", i),
        steady_state_gain=clib.declare("force_rate_offset_steady_state_gain", d, d, d, d),
        set_measurement_noise=clib.declare("force_rate_offset_set_measurement_noise", i, p, p, d),
        reset=clib.declare("force_rate_offset_reset", None, p),
        update=clib.declare("force_rate_offset_update", d, p, p, d),
        nmpc_offset=clib.declare("force_rate_offset_nmpc_offset", d, p, p),
        predict=clib.declare("force_rate_offset_predict", i, p, p, p, p, d, p, d),
        time_constant=clib.declare("force_rate_offset_time_constant", d, p, p))
    # the structs above are this module's copy of the header's layout: it must be the compiler's
    for name, ours, theirs in (("ForceRateOffsetSettings", _CSettings, c.settings_size()),
                               ("ForceRateOffsetState", _CState, c.state_size())):
        if ctypes.sizeof(ours) != theirs:
            raise clib.EstimationLibraryError(
                f"{name} has {theirs} bytes in C, {ctypes.sizeof(ours)} in "
                "controller/estimation/offset.py (allowed: equal; the header changed)")
    if c.max_state() != _MAX_STATE:
        raise clib.EstimationLibraryError(
            f"FORCE_RATE_OFFSET_MAX_STATE = {c.max_state()} in C (allowed: {_MAX_STATE}, "
            "controller/estimation/offset.py's)")
    return c


def steady_state_gain(process_noise: float, measurement_noise: float, sample_time: float) -> float:
    """Steady-state Kalman gain K [1/s] of d_k+1 = d_k + w (var q), y = T_s d + v (var r): the
    update is d <- d + K (y - T_s d); K T_s in (0, 1] is the filter's weight of the newest
    error rate (``force_rate_offset_steady_state_gain`` in ``csrc/force_rate_offset.c``)."""
    return _library().steady_state_gain(float(process_noise), float(measurement_noise),
                                        float(sample_time))


class ForceRateOffsetEstimator:
    """Kalman estimate of the offset d [N/s] on the inner model's dF_T/dt (module docstring;
    the arithmetic is ``csrc/force_rate_offset.c``'s, the state a C struct).

    Args:
        controller: the NMPC whose inner model predicts (its formulation's one-interval step,
            compiled to C once and called by the estimator's C code) and whose model constants
            are used.
        settings: the filter's tuning.

    Raises:
        ValueError: an inner model with more states than the C code holds (``n_state``).
        clib.EstimationLibraryError: no C compiler (the estimator is C).
    """

    def __init__(self, controller: NmpcController, settings: EstimatorSettings | None = None) -> None:
        self.settings = settings or EstimatorSettings()
        f = controller.formulation
        s = f.settings
        n = f.n_state
        require_in_range("n_state", n, 1, _MAX_STATE, low_inclusive=True)
        self._c = _library()
        #: T_s [s]
        self.sample_time = s.sample_time
        # the NLP's own one-interval step, only its force (its state z has the applied force as
        # a sixth entry with the "lag" actuator model): the model equation stays CasADi's,
        # generated to C and called from the estimator's C code
        self._function = f.next_tendon_force_function()
        self._model_size = int(f.step_function.size1_in(3))
        self._next_tendon_force = clib.c_function(CompiledFunction(self._function))
        self._next_tendon_force_address = ctypes.addressof(self._next_tendon_force.struct)
        offset = np.asarray(f.unscale_state(np.zeros(n)), dtype=float)
        scale = np.asarray(f.unscale_state(np.ones(n)), dtype=float) - offset
        t = self.settings
        self._settings = _CSettings(
            sample_time=self.sample_time, process_noise=t.process_noise,
            measurement_noise=t.measurement_noise,
            min_offset=-t.max_offset if t.min_offset is None else t.min_offset,
            max_offset=t.max_offset, active_force=t.active_force, decay=t.decay,
            prediction_noise=t.prediction_noise, noise_sigmas=t.noise_sigmas,
            state_offset=(ctypes.c_double * _MAX_STATE)(*offset),
            state_scale=(ctypes.c_double * _MAX_STATE)(*scale),
            actuator_force_scale=s.actuator_force_scale, min_tendon_force=s.min_tendon_force,
            n_state=n)
        self._settings_address = ctypes.addressof(self._settings)
        self._state = clib.CState(self._c.state_size())
        self._state_address = ctypes.addressof(self._state.buffer)
        self._view = _CState.from_buffer(self._state.buffer)
        self._measurement = np.zeros(N_MEASUREMENT)   # F_T, L_MT, V_MT, a, e for the C call
        self._measurement_address = self._measurement.ctypes.data
        self._model_source: object = None
        self._model = np.zeros(self._model_size)
        self._model_address = self._model.ctypes.data
        self.set_measurement_noise(0.0)
        self.reset()

    # -- the C state's values -----------------------------------------------------------------
    @property
    def offset(self) -> float:
        """d, the estimate [N/s]."""
        return self._view.offset

    @property
    def prediction(self) -> float:
        """The pending prediction of the next measured force [N] (NaN: none)."""
        return self._view.prediction

    @property
    def last_error(self) -> float:
        """The last one-step error F_T - F_pred the estimate was corrected with [N]."""
        return self._view.last_error

    @property
    def filtered_force(self) -> float:
        """The filtered tendon force of the last update [N] (module docstring)."""
        return self._view.filtered_force

    @property
    def force_sigma(self) -> float:
        """The measurement noise sigma_F [N] the filters are set for."""
        return self._view.force_sigma

    @property
    def force_gain(self) -> float:
        """G, the weight of the measured force in :attr:`filtered_force` [1]."""
        return self._view.force_gain

    @property
    def gain(self) -> float:
        """K, the offset's steady-state Kalman gain [1/s]."""
        return self._view.gain

    @property
    def offset_noise(self) -> float:
        """sigma_d, the noise left in the estimate [N/s] (module docstring)."""
        return self._view.offset_noise

    @property
    def time_constant(self) -> float:
        """Time constant [s] of the equivalent first-order filter of the error rate."""
        return self._c.time_constant(self._settings_address, self._state_address)

    @property
    def nmpc_offset(self) -> float:
        """The offset handed to the NMPC [N/s]: the estimate shrunk towards 0 by
        ``noise_sigmas`` x :attr:`offset_noise` (the estimate itself without noise)."""
        return self._c.nmpc_offset(self._settings_address, self._state_address)

    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (the ctypes mirror; read only): what a native build
        writes into its sources as constants (cosim/export/native/robust_build.py)."""
        return self._settings

    @property
    def c_arguments(self) -> tuple[int, int]:
        """The addresses of its C settings and state structs (``csrc/force_rate_offset.h``), for C
        code that runs the mechanism on them (the composition, a test of the C entry points)."""
        return self._settings_address, self._state_address

    @property
    def c_next_tendon_force(self) -> int:
        """The address of the EstFunction of its inner model's next tendon force (the
        ``next_tendon_force`` that ``force_rate_offset_predict`` takes)."""
        return self._next_tendon_force_address

    # -- the mechanism ------------------------------------------------------------------------
    def set_measurement_noise(self, force_sigma: float) -> None:
        """The force measurement's white noise [N] (module docstring): the force filter's gain
        :attr:`force_gain` and the offset's :attr:`gain` from it (0: exact, G = 1)."""
        sigma = require_in_range("force_sigma", force_sigma, 0.0, 1e5, "N", low_inclusive=True)
        if self._c.set_measurement_noise(self._settings_address, self._state_address, sigma) != 0:
            raise ValueError(f"force_sigma = {sigma!r} N (allowed: [0, 1e5] N)")

    def reset(self) -> None:
        """Forget the estimate and the last sample (the noise it is set for stays)."""
        self._c.reset(self._state_address)

    def snapshot(self) -> np.ndarray:
        """The C state's bytes (the estimate, the pending prediction, the last error, the noise
        and the gains it is set for) as a uint8 array (plain data the FMU state format holds),
        for :meth:`restore`."""
        return self._state.snapshot()

    def restore(self, state: np.ndarray | bytes) -> None:
        """Return to a :meth:`snapshot` (of an estimator built alike; its bytes too)."""
        self._state.restore(state)

    def update(self, measurement: Sequence[float] | np.ndarray) -> float:
        """New sample [F_T N, L_MT m, V_MT m/s, a 1, e 1]: correct d with the error of the last
        prediction (see :meth:`predict`) and return :attr:`nmpc_offset` [N/s]."""
        return self._c.update(self._settings_address, self._state_address, float(measurement[0]))

    def predict(self, measurement: Sequence[float] | np.ndarray, actuator_force: float,
                model_vector: np.ndarray, applied_force: float = 0.0) -> None:
        """Store the prediction of the next measured force: the inner model over one interval
        from ``measurement`` with ``actuator_force`` [N] acting on the plant (the command of
        this sample, or the delayed one), plus d T_s; ``applied_force`` [N] is the applied force
        at the sample start (the "lag" actuator model's state; unused otherwise)."""
        self._measurement[:] = measurement[:N_MEASUREMENT]
        if model_vector is not self._model_source:      # the model rarely changes
            model = np.ascontiguousarray(model_vector, dtype=float)
            if model.shape != (self._model_size,):
                raise ValueError(f"model_vector has shape {model.shape} (allowed: "
                                 f"({self._model_size},), the formulation's model vector)")
            self._model, self._model_source = model, model_vector
            self._model_address = model.ctypes.data
        status = self._c.predict(self._settings_address, self._state_address,
                                 self._next_tendon_force_address, self._measurement_address,
                                 float(actuator_force), self._model_address,
                                 float(applied_force))
        if status != 0:
            raise RuntimeError(f"next_tendon_force returned an error ({status})")


__all__ = ["EstimatorSettings", "ForceRateOffsetEstimator", "steady_state_gain"]
