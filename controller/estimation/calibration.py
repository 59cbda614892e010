"""Standing calibration of the inner model's tendon slack length from what an exoskeleton
measures (tendon force, MTU length and velocity, activation/EMG).

An error in the inner model's tendon slack length moves the fibre length it infers from the
measured MTU length by the same amount (3 cm, 0.55 l_opt, for +10 %), and every predicted force
rate is wrong (the NMPC then pushes with all it has while the real force is low:
over-assistance). While the person stands still and relaxed the inner model's passive
equilibrium must hold; :func:`standing_tendon_slack_length` solves it for l_Ts (one equation,
one unknown, monotone), and :class:`StandingCalibration` does it online from the first
``samples`` standing samples, once, before the controller has anything to do, widening its
standing test by the noise the window itself shows and reporting the noise of every channel
(:attr:`StandingCalibration.noise`) for the estimators that need it. Where the plant differs
from the inner model in other ways (F0, other curves), the calibrated l_Ts is the value that
makes the inner model's standing state the measured one.

The mechanism is written once, in C: ``csrc/standing_calibration.c`` (the equilibrium, the
window, the standing test, the root finder and the body-weight rule are described in
``csrc/standing_calibration.h``), run by both controller FMUs; this module is its binding: the
settings and their checks, the equilibrium's residual as a CasADi Function of fmu_src's
expressions (:func:`standing_residual_function`, generated to C and called from the C code) and
the ctypes glue.

:class:`controller.configurations.robust.EstimatingNmpc` runs it before the NMPC's first solve.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from types import SimpleNamespace

import casadi as ca
import numpy as np

from controller import clib
from controller.nlp.formulation import MODEL_PARAMETER_NAMES
from fmu_src import contraction, geometry, symbolic
from fmu_src.checks import require_in_range
from fmu_src.compiled import CompiledFunction
from fmu_src.fmi.lifetime import process_cache
from fmu_src.leg import HoppingParameters

_CHANNELS = 5   # [F_T N, L_MT m, V_MT m/s, a 1, e 1], STANDING_CALIBRATION_CHANNELS
_CALIBRATED, _REFUSED = 1, 2   # standing_calibration.h's outcomes
_MODEL_FAILED, _NOT_CONVERGED = -1, -2


# -- the C library's side ---------------------------------------------------------------------
class _Settings(ctypes.Structure):
    """``StandingCalibrationSettings`` of ``csrc/standing_calibration.h``."""

    _fields_ = [("samples", ctypes.c_int), ("max_wait", ctypes.c_int),
                ("max_activation", ctypes.c_double), ("max_mtu_velocity", ctypes.c_double),
                ("min_tendon_force", ctypes.c_double), ("max_change", ctypes.c_double),
                ("sample_sigmas", ctypes.c_double), ("mean_sigmas", ctypes.c_double),
                ("body_weight_tolerance", ctypes.c_double), ("body_weight_index", ctypes.c_int),
                ("tendon_slack_length_index", ctypes.c_int)]


class _Outputs(ctypes.Structure):
    """``StandingCalibrationOutputs`` (the first member of the C state)."""

    _fields_ = [("outcome", ctypes.c_int), ("waited", ctypes.c_int), ("done", ctypes.c_int),
                ("tendon_slack_length", ctypes.c_double), ("body_weight", ctypes.c_double),
                ("calibrated_body_weight", ctypes.c_double),
                ("noise", ctypes.c_double * _CHANNELS),
                ("refused_tendon_force", ctypes.c_double), ("refused_mtu_length", ctypes.c_double),
                ("refused_low", ctypes.c_double), ("refused_high", ctypes.c_double)]


@functools.cache
def _c() -> dict[str, Callable[..., object]]:
    """The C functions, declared once (checks that the structs above match the header)."""
    vp, c_int, c_double = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    pd, est = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(clib.EstFunction)
    functions = {
        "state_size": clib.declare("standing_calibration_state_size", c_int),
        "settings_size": clib.declare("standing_calibration_settings_size", c_int),
        "outputs_size": clib.declare("standing_calibration_outputs_size", c_int),
        "max_samples": clib.declare("standing_calibration_max_samples", c_int),
        "state_check": clib.declare("standing_calibration_state_check", c_int, vp),
        "reset": clib.declare("standing_calibration_reset", None, ctypes.POINTER(_Settings), vp),
        "update": clib.declare("standing_calibration_update", c_int, ctypes.POINTER(_Settings),
                               vp, pd, pd, est),
        "slack": clib.declare("standing_tendon_slack_length", c_int, est, pd, c_int, c_double,
                              c_double, c_double, pd, pd, pd),
    }
    for name, struct in (("settings", _Settings), ("outputs", _Outputs)):
        if functions[f"{name}_size"]() != ctypes.sizeof(struct):
            raise clib.EstimationLibraryError(f"the {name} struct of standing_calibration.h and "
                                              f"{struct.__name__} of {__name__} differ")
    return functions


# -- the model equation the C code calls --------------------------------------------------------
def standing_residual_function(tendon_strain_at_one_norm_force: float, tendon_sharpness: float,
                               force_velocity_slope: float) -> ca.Function:
    """(l_Ts [m], F_T [N], L_MT [m], model constants of
    :data:`controller.nlp.formulation.MODEL_PARAMETER_NAMES`) -> (the inner model's passive fibre
    velocity times its damping at a = 0 [1]: F_T / (F0 cos) - f_PE, zero at the standing
    equilibrium and increasing in l_Ts; the tendon length l_T(F_T; l_Ts) [m]), from fmu_src's
    expressions (the constants outside the vector as given)."""
    slack, force, length = ca.MX.sym("l_Ts"), ca.MX.sym("F_T"), ca.MX.sym("L_MT")
    m = ca.MX.sym("model", len(MODEL_PARAMETER_NAMES))
    base = HoppingParameters()
    defaults = replace(base, contraction=replace(
        base.contraction, tendon_strain_at_one_norm_force=tendon_strain_at_one_norm_force,
        tendon_sharpness=tendon_sharpness, force_velocity_slope=force_velocity_slope))
    p = symbolic.symbolic_parameters(m, "linearised", defaults)
    muscle, c = p.muscle, p.contraction
    muscle.tendon_slack_length = slack   # the trial l_Ts, not the vector's
    l_t = geometry.tendon_length_from_force(force, muscle, c.tendon_strain_at_one_norm_force,
                                            c.tendon_sharpness)
    l_m = _fiber_length_function()(length, l_t, muscle.fiber_width)
    cos_a = geometry.cos_pennation(l_m, muscle)
    norm_force = force / (muscle.max_isometric_force * cos_a)
    # the same condition as fmu_src.leg.standing_state: the linearised velocity at a = 0
    velocity = _passive_velocity_function(force_velocity_slope)(
        l_m / muscle.optimal_fiber_length, norm_force, c.damping)
    residual = c.damping * velocity
    return ca.Function("standing_residual", [slack, force, length, m], [residual, l_t],
                       ["l_Ts", "F_T", "L_MT", "model"], ["residual", "tendon_length"])


# The residual calls these two as Functions of their own (MX call nodes): inlined, CasADi would
# simplify across them (cos_pennation's sqrt(l_M^2 - w^2) of l_M = sqrt(w^2 + x^2) to |x|, and
# beta (y / beta) to y), which rounds otherwise than fmu_src's float evaluation and
# fmu_src.leg.standing_state: the l_Ts calibrated on an exact standing state would move by an ulp.
@process_cache(maxsize=1)
def _fiber_length_function() -> ca.Function:
    """(L_MT [m], l_T [m], fibre width [m]) -> l_M [m] (:func:`fmu_src.geometry.fiber_length`)."""
    mtu_length, tendon_length, width = (ca.SX.sym(n) for n in ("L_MT", "l_T", "w"))
    fiber = geometry.fiber_length(mtu_length, tendon_length, SimpleNamespace(fiber_width=width))
    return ca.Function("standing_fiber_length", [mtu_length, tendon_length, width], [fiber])


@process_cache(maxsize=8)
def _passive_velocity_function(force_velocity_slope: float) -> ca.Function:
    """(l_M / l_opt [1], F_T / (F0 cos) [1], damping beta [1]) -> the linearised normalised fibre
    velocity at a = 0 [1] (:func:`fmu_src.contraction.linearised_norm_fiber_velocity`)."""
    norm_length, norm_force, damping = (ca.SX.sym(n) for n in ("l_M_norm", "F_M_norm", "beta"))
    constants = SimpleNamespace(force_velocity_slope=force_velocity_slope, damping=damping)
    velocity = contraction.linearised_norm_fiber_velocity(0.0, norm_length, norm_force, constants)
    return ca.Function("standing_passive_velocity", [norm_length, norm_force, damping], [velocity])


@process_cache(maxsize=8)
def _residual(fixed: tuple[float, float, float]) -> clib.CFunction:
    """The compiled residual for the constants outside the vector (tendon strain at F0,
    softplus sharpness, force-velocity slope), as an EstFunction."""
    return clib.c_function(CompiledFunction(standing_residual_function(*fixed)))


class _Model:
    """A model's constants vector and residual for the C calls (kept per model object)."""

    def __init__(self, model: HoppingParameters) -> None:
        self.model = model
        self.vector = np.ascontiguousarray(symbolic.parameter_vector(model), dtype=float)
        self.vector_pointer = self.vector.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        c = model.contraction
        self.residual = _residual((float(c.tendon_strain_at_one_norm_force),
                                   float(c.tendon_sharpness), float(c.force_velocity_slope)))
        self.residual_pointer = self.residual.pointer


_INDEX = {"body_weight": MODEL_PARAMETER_NAMES.index("body_weight"),
          "tendon_slack_length": MODEL_PARAMETER_NAMES.index("tendon_slack_length")}


def _no_standing_state(tendon_force: float, mtu_length: float, low: float, high: float) -> str:
    return (f"tendon_force = {tendon_force!r} N and mtu_length = {mtu_length!r} m are no passive "
            f"standing state of the inner model for any tendon_slack_length in [{low:.4g}, "
            f"{high:.4g}] m (allowed: a relaxed standing measurement)")


def _raise_failure(status: int) -> None:
    if status == _NOT_CONVERGED:
        raise RuntimeError("the standing calibration's root finder did not converge in "
                           "STANDING_CALIBRATION_MAX_ITERATIONS iterations")
    raise RuntimeError(f"the standing residual's generated code failed (status {status})")


def standing_tendon_slack_length(model: HoppingParameters, tendon_force: float,
                                 mtu_length: float, max_change: float = 0.3) -> float:
    """Tendon slack length [m] at which a measured passive standing state (a = 0, at rest, tendon
    force F_T [N], MTU length L_MT [m]) is the inner model's equilibrium
    (``csrc/standing_calibration.h``), to 1e-14 m.

    Raises ValueError when there is none within ``max_change`` (fraction) of ``model``'s l_Ts.
    """
    require_in_range("tendon_force", tendon_force, 0.0, 1e6, "N")
    require_in_range("mtu_length", mtu_length, 0.0, 10.0, "m")
    inner = _Model(model)
    slack, low, high = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
    status = _c()["slack"](inner.residual_pointer, inner.vector_pointer,
                           _INDEX["tendon_slack_length"], float(tendon_force), float(mtu_length),
                           float(max_change), ctypes.byref(slack), ctypes.byref(low),
                           ctypes.byref(high))
    if status == _REFUSED:
        raise ValueError(_no_standing_state(tendon_force, mtu_length, low.value, high.value))
    if status != _CALIBRATED:
        _raise_failure(status)
    return slack.value


@dataclass(frozen=True)
class CalibrationSettings:
    """When a sample counts as standing, and how many are averaged.

    Attributes:
        samples: consecutive standing samples averaged before calibrating [1], at most the C
            window's size (``STANDING_CALIBRATION_MAX_SAMPLES`` of
            ``csrc/standing_calibration.h``).
        max_activation: activation and excitation at most this [1].
        max_mtu_velocity: |dL_MT/dt| at most this [m/s].
        min_tendon_force: the tendon carries at least this [N].
        max_change: the calibrated l_Ts stays within this fraction of the nominal one [1].
        max_wait: samples the controller holds 0 N while waiting for the calibration; after them
            it assists with the uncalibrated model [1] (an uncalibrated NMPC may push while the
            person stands, and a moving body is no standing state: it would never calibrate).
        sample_sigmas: each sample of V_MT, a and e may exceed its bound by this many noise
            standard deviations [1] (``csrc/standing_calibration.h``; 4: a standing window of
            20 samples is refused for noise with probability about 0.4 %).
        mean_sigmas: the window's mean may exceed its bound by this many standard errors [1].
        body_weight_tolerance: the standing tendon force is the weight the MTU carries (eq. 6
            at rest, F_ac = 0: F_T = W, whatever the muscle); when it differs from the inner
            model's body weight by more than this fraction (a carried load, a wrong weight), the
            calibrated model takes it [1].
    """

    samples: int = 20
    max_activation: float = 1e-3
    max_mtu_velocity: float = 1e-3
    min_tendon_force: float = 100.0
    max_change: float = 0.3
    max_wait: int = 200
    sample_sigmas: float = 4.0
    mean_sigmas: float = 3.0
    body_weight_tolerance: float = 0.02

    def __post_init__(self) -> None:
        for name, low in (("samples", 1), ("max_wait", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < low:
                raise ValueError(f"{name} = {value!r} (allowed: integer >= {low})")
        largest = _c()["max_samples"]()
        if self.samples > largest:
            raise ValueError(f"samples = {self.samples!r} (allowed: integer in [1, {largest}], "
                             "the C window's size)")
        if self.max_wait > 2 ** 31 - 1:
            raise ValueError(f"max_wait = {self.max_wait!r} (allowed: integer in [0, "
                             f"{2 ** 31 - 1}])")
        require_in_range("max_activation", self.max_activation, 0.0, 1.0, low_inclusive=True)
        require_in_range("max_mtu_velocity", self.max_mtu_velocity, 0.0, 10.0, "m/s",
                         low_inclusive=True)
        require_in_range("min_tendon_force", self.min_tendon_force, 0.0, 1e6, "N")
        require_in_range("max_change", self.max_change, 0.0, 0.9)
        require_in_range("sample_sigmas", self.sample_sigmas, 0.0, 100.0, low_inclusive=True)
        require_in_range("mean_sigmas", self.mean_sigmas, 0.0, 100.0, low_inclusive=True)
        require_in_range("body_weight_tolerance", self.body_weight_tolerance, 0.0, 10.0,
                         low_inclusive=True)

    def c_struct(self) -> _Settings:
        """The C settings struct (the model vector's indices of W and l_Ts included)."""
        return _Settings(int(self.samples), int(self.max_wait), float(self.max_activation),
                         float(self.max_mtu_velocity), float(self.min_tendon_force),
                         float(self.max_change), float(self.sample_sigmas),
                         float(self.mean_sigmas), float(self.body_weight_tolerance),
                         _INDEX["body_weight"], _INDEX["tendon_slack_length"])


class StandingCalibration:
    """Online :func:`standing_tendon_slack_length`: the first window of ``samples`` consecutive
    samples that is a standing state (see :class:`CalibrationSettings` and
    ``csrc/standing_calibration.h``) is averaged and calibrates the model once.

    Attributes (read from the C state but ``calibrated``, the model given to :meth:`update`
    with the calibrated l_Ts and body weight the C code reported):
        calibrated: the calibrated inner model (None until then).
        tendon_slack_length: its l_Ts [m] (None until then).
        error: why a calibration was refused (the measurement was no standing state), else None.
        noise: the noise standard deviation of each measured channel [F_T N, L_MT m, V_MT m/s,
            a 1, e 1] in the standing window that calibrated (None until then).
        body_weight: the mean standing tendon force of that window [N], the weight the MTU
            carries (None until then; the calibrated model takes it beyond
            :attr:`CalibrationSettings.body_weight_tolerance`).
        waited: samples seen while not done.
    """

    def __init__(self, settings: CalibrationSettings | None = None) -> None:
        self.settings = settings or CalibrationSettings()
        c = _c()
        self._update = c["update"]
        self._settings = self.settings.c_struct()
        self._settings_pointer = ctypes.pointer(self._settings)
        self._state = clib.CState(c["state_size"](), check=c["state_check"])
        self._outputs = _Outputs.from_buffer(self._state.buffer)
        self._sample = (ctypes.c_double * _CHANNELS)()
        self._model: _Model | None = None
        self.reset()

    def reset(self) -> None:
        _c()["reset"](self._settings_pointer, self._state.pointer)
        self.calibrated: HoppingParameters | None = None

    def snapshot(self) -> dict:
        """Its progress (the C state's bytes as a uint8 array and the calibrated model: plain
        data for the FMU state format), for :meth:`restore`."""
        return {"state": self._state.snapshot(), "calibrated": self.calibrated}

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot` (ValueError for one of another size, or whose window or
        outcome the C check refuses: the state stays as it was)."""
        self._state.restore(state["state"])
        self.calibrated = state["calibrated"]

    @property
    def waited(self) -> int:
        return int(self._outputs.waited)

    @property
    def done(self) -> bool:
        """Calibrated, refused, or waited longer than ``max_wait`` samples."""
        return bool(self._outputs.done)

    @property
    def tendon_slack_length(self) -> float | None:
        out = self._outputs
        return out.tendon_slack_length if out.outcome == _CALIBRATED else None

    @property
    def body_weight(self) -> float | None:
        out = self._outputs
        return out.body_weight if out.outcome == _CALIBRATED else None

    @property
    def noise(self) -> tuple[float, ...] | None:
        out = self._outputs
        return tuple(out.noise) if out.outcome == _CALIBRATED else None

    @property
    def error(self) -> str | None:
        out = self._outputs
        if out.outcome != _REFUSED:
            return None
        return _no_standing_state(out.refused_tendon_force, out.refused_mtu_length,
                                  out.refused_low, out.refused_high)

    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (the ctypes mirror; read only): what a native build
        writes into its sources as constants (cosim/export/native/robust_build.py)."""
        return self._settings

    @property
    def c_arguments(self) -> tuple[int, int]:
        """The addresses of its C settings and state structs (``csrc/standing_calibration.h``),
        for C code that runs the mechanism on them (the robust composition)."""
        return ctypes.addressof(self._settings), ctypes.addressof(self._state.buffer)

    def c_model(self, model: HoppingParameters) -> tuple[int, int]:
        """The addresses of ``model``'s constants vector and of its residual's EstFunction, as
        :meth:`update` passes them to the C code (kept while ``model`` is the one in use)."""
        inner = self._model
        if inner is None or inner.model is not model:
            inner = self._model = _Model(model)
        return (ctypes.cast(inner.vector_pointer, ctypes.c_void_p).value,
                ctypes.addressof(inner.residual.struct))

    def update(self, measurement: Sequence[float] | np.ndarray,
               model: HoppingParameters) -> HoppingParameters | None:
        """A new sample [F_T, L_MT, V_MT, a, e]; returns the calibrated model on the sample that
        completes the calibration, else None."""
        inner = self._model
        if inner is None or inner.model is not model:
            inner = self._model = _Model(model)
        sample = self._sample
        for i in range(_CHANNELS):
            sample[i] = float(measurement[i])
        status = self._update(self._settings_pointer, self._state.pointer, sample,
                              inner.vector_pointer, inner.residual_pointer)
        if status == _CALIBRATED:
            out = self._outputs
            self.calibrated = replace(
                model, body_weight=out.calibrated_body_weight,
                muscle=model.muscle.with_(tendon_slack_length=out.tendon_slack_length))
            return self.calibrated
        if status < 0:
            _raise_failure(status)
        return None


__all__ = ["CalibrationSettings", "StandingCalibration", "standing_residual_function",
           "standing_tendon_slack_length"]
