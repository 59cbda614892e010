"""Online identification of the exoskeleton actuator's lag and transport delay from what the
controller measures, without a force sensor.

Why: an NMPC that believes its actuator ideal while the real one lags 20-30 ms saturates its
command, and the force it asked for arrives after the peak, while the MTU shortens: it pumps
energy into the bounce and raises the next peak above the unassisted one (docs/actuator.md).
An NMPC that knows the lag plans through it (the actuator-aware structure holds the threshold
with every lag it is told). So the robust NMPC finds out.

The measurement carries the applied force: the hopping leg's equation of motion (paper eq. 6,
:func:`fmu_src.leg.mtu_acceleration`) involves no muscle model, so the mean applied force over a
window of samples follows from the measured tendon force and MTU velocity alone, for every
contraction model and muscle parameter of the plant. :class:`ActuatorIdentifier` runs a bank
of candidate actuators, each a first-order lag behind the commands that acted on the plant,
delayed by some more samples (the grids :attr:`IdentifierSettings.time_constants` x
:attr:`IdentifierSettings.delays`), each predicting that windowed mean with the lag's exact
sample mean; the squared differences are summed with exponential forgetting, and a candidate
replaces the told actuator only on evidence (and, with noisy measurements, a longer window and
a noise allowance: :meth:`ActuatorIdentifier.set_measurement_noise`). :class:`ActuatorProbe` is
the push while standing that gives it that evidence before the first hop.

Both mechanisms are written once, in C: ``controller/clib/csrc/actuator_identification.h``
(the reconstruction, the bank, the evidence, the decision rules and the noise window, with their
formulas) and ``csrc/actuator_probe.h`` (the probe's rule); both controller FMUs run that source
(:mod:`controller.clib`). What stays here: the settings and their checks, the
candidate grid, the CasADi Function of the lag's sample coefficients the C code calls
(:func:`lag_sample_function`, from :func:`fmu_src.actuator.lag_decay`: the model equation), and
the binding.

:class:`ActuatorAdaptation` is what the robust NMPC does with it
(:class:`controller.configurations.robust.EstimatingNmpc`): it keeps the actuator-aware NMPC (lag state,
38 ms horizon, periodic excitation forecast) compiled beside the one it starts with, feeds its
forecast, and hands over to it, with the identified lag and delay as its inner model's actuator,
the commands in flight, the applied force the identified actuator has now and the estimates, as
soon as the identifier concludes. Later conclusions update that actuator while no command is
out (a new inner model is a cold start of the solver: not in the middle of a push).
"""

from __future__ import annotations

import ctypes
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from controller import clib
from controller.estimation.nmpc_ops import NmpcOps
from fmu_src.actuator import MAX_DELAY, MAX_TIME_CONSTANT, lag_decay
from fmu_src.checks import Range, require_in_range
from fmu_src.compiled import CompiledFunction
from fmu_src.fmi.lifetime import process_cache

if TYPE_CHECKING:   # the adaptation's collaborators (no import at run time: no cycle)
    from controller.estimation.offset import ForceRateOffsetEstimator
    from controller.nmpc import NmpcController


# -- the C library's side -----------------------------------------------------------------------

@functools.cache
def limits() -> dict[str, int]:
    """The C bank's fixed maximum sizes (``csrc/actuator_identification.h``): ``candidates``
    (lag x delay, the told lag included), ``window`` [samples], ``delay`` [samples]."""
    library = clib.library()
    return {name: ctypes.c_int.in_dll(library, f"actuator_identification_max_{name}").value
            for name in ("candidates", "window", "delay")}


@process_cache(maxsize=1)
def lag_sample_function() -> ca.Function:
    """(tau [s], T_s [s]) -> (exp(-T_s / tau), (tau / T_s)(1 - exp(-T_s / tau))) [1, 1]: the
    lag's applied force at the end of a held sample and its exact mean over the sample are
    c + (x - c) times these (:func:`fmu_src.actuator.lag_response`, its integral over the sample
    / T_s); 0 and 0 for an ideal actuator (tau = 0: the command at once)."""
    tau = ca.SX.sym("time_constant")
    step = ca.SX.sym("sample_time")
    decay = ca.if_else(tau > 0.0, lag_decay(tau, step), 0.0)
    mean_fraction = ca.if_else(tau > 0.0, tau / step * (1.0 - decay), 0.0)
    return ca.Function("actuator_lag_sample", [tau, step], [decay, mean_fraction],
                       ["time_constant", "sample_time"], ["decay", "mean_fraction"])


@process_cache(maxsize=1)
def _compiled_lag_sample() -> clib.CFunction:
    return clib.c_function(CompiledFunction(lag_sample_function()))


#: What actuator_identification_configure / _check_state refuse (csrc/actuator_identification.h).
_C_ERRORS = {1: "n_candidates", 2: "told", 3: "delay_steps", 4: "window", 5: "a number",
             6: "the lag's Function", 10: "window", 11: "the ring heads and counts",
             12: "identified", 13: "body_weight, noise_variance or weight"}


@functools.cache
def _identification_c():
    """The bank's C functions and the ctypes mirror of its settings struct (checked against
    the C sizeof)."""
    n = limits()["candidates"]
    c_int, c_double, voidp = ctypes.c_int, ctypes.c_double, ctypes.c_void_p

    class Settings(ctypes.Structure):
        """``ActuatorIdentificationSettings`` (csrc/actuator_identification.h)."""

        _fields_ = [("n_candidates", c_int), ("told", c_int), ("window", c_int),
                    ("max_window", c_int), ("sample_time", c_double), ("gravity", c_double),
                    ("told_body_weight", c_double), ("memory", c_double),
                    ("min_squared_error", c_double), ("evidence_ratio", c_double),
                    ("reconstruction_noise", c_double), ("significance", c_double),
                    ("time_constant", c_double * n), ("delay_steps", c_int * n),
                    ("commands_kept", c_int), ("forget", c_double), ("decay", c_double * n),
                    ("mean_fraction", c_double * n)]

    def declare(name, restype, *argtypes):
        return clib.declare(f"actuator_identification_{name}", restype, *argtypes)

    clib.check_mirror("actuator_identification_settings_size", Settings)
    return {"Settings": Settings,
            "configure": declare("configure", c_int, voidp, ctypes.POINTER(clib.EstFunction)),
            "grid": declare("grid", c_int, voidp, voidp, c_int, voidp, c_int, c_double),
            "state_size": declare("state_size", ctypes.c_long, voidp),
            "reset": declare("reset", None, voidp, voidp),
            "check_state": declare("check_state", c_int, voidp, voidp),
            "update": declare("update", c_int, voidp, voidp, c_double, c_double),
            "record": declare("record", None, voidp, voidp, c_double),
            "reconstruction_variance": declare("reconstruction_variance", c_double, voidp, voidp,
                                               c_int, c_double, c_double),
            "set_measurement_noise": declare("set_measurement_noise", None, voidp, voidp,
                                             c_double, c_double),
            "set_body_weight": declare("set_body_weight", None, voidp, c_double),
            "identified": declare("identified", c_int, voidp),
            "window": declare("window", c_int, voidp),
            "noise_variance": declare("noise_variance", c_double, voidp),
            "reconstructed": declare("reconstructed", c_double, voidp),
            "body_weight": declare("body_weight", c_double, voidp),
            "applied_force": declare("applied_force", c_double, voidp, voidp, c_int),
            "predicted": declare("predicted", None, voidp, voidp, voidp),
            "rms_errors": declare("rms_errors", None, voidp, voidp, voidp)}


# -- the identifier -----------------------------------------------------------------------------

@dataclass(frozen=True)
class IdentifierSettings:
    """Tuning of :class:`ActuatorIdentifier` (``csrc/actuator_identification.h``).

    Attributes:
        time_constants: the candidate lags [s] (0 = ideal).
        delays: the candidate transport delays beyond the told one [samples].
        window: samples over which the applied force is reconstructed.
        memory: time constant of the forgetting of the squared errors [s].
        min_squared_error: the told actuator's squared-error sum [N^2] below which nothing is
            concluded (the default: 30 N of error over 50 samples).
        evidence_ratio: the largest ratio of a candidate's squared-error sum to the told
            actuator's for it to be taken.
        max_window: the longest window noisy measurements may need [samples].
        reconstruction_noise: the reconstruction's noise the window is lengthened to [N].
        significance: with noise, the told actuator's squared-error sum must exceed a
            candidate's by this many times M sigma_r^2 [1] (the header).

    The C bank's sizes bound them (:func:`limits`): the delays at ``delay``, the windows at
    ``window``, the candidates (lags x delays, with the told lag) at ``candidates``.
    """

    time_constants: tuple[float, ...] = (0.0, 0.0025, 0.005, 0.0075, 0.01, 0.0125, 0.015, 0.0175,
                                         0.02, 0.0225, 0.025, 0.0275, 0.03, 0.035, 0.04, 0.05,
                                         0.06, 0.08, 0.1)
    delays: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    window: int = 5
    memory: float = 0.5
    min_squared_error: float = 4.5e4
    evidence_ratio: float = 0.25
    max_window: int = 50
    reconstruction_noise: float = 30.0
    significance: float = 5.0

    def __post_init__(self) -> None:
        size = limits()
        if not self.time_constants or any(not (math.isfinite(t) and 0.0 <= t <= 1.0)
                                          for t in self.time_constants):
            raise ValueError(f"time_constants = {self.time_constants!r} (allowed: a non-empty "
                             "tuple of values in [0, 1] s)")
        if not self.delays or any(int(d) != d or not 0 <= d <= size["delay"] for d in self.delays):
            raise ValueError(f"delays = {self.delays!r} (allowed: a non-empty tuple of whole "
                             f"numbers of samples in [0, {size['delay']}])")
        candidates = len(set(self.time_constants)) * len(set(self.delays))
        if candidates > size["candidates"]:
            raise ValueError(f"time_constants x delays = {candidates} candidates (allowed: at "
                             f"most {size['candidates']}, the told lag included)")
        Range(1, size["window"], low_inclusive=True, integer=True).check("window", self.window)
        require_in_range("memory", self.memory, 0.0, 100.0, low_inclusive=False)
        require_in_range("min_squared_error", self.min_squared_error, 0.0, 1e12)
        require_in_range("evidence_ratio", self.evidence_ratio, 0.0, 1.0, low_inclusive=False)
        # (inclusive: the noise may lengthen the window to max_window, and these settings with it)
        Range(self.window, size["window"], low_inclusive=True, integer=True).check(
            "max_window", self.max_window)
        require_in_range("reconstruction_noise", self.reconstruction_noise, 0.0, 1e6, "N")
        require_in_range("significance", self.significance, 0.0, 1e6, low_inclusive=True)


@dataclass(frozen=True)
class IdentifiedActuator:
    """An actuator of the bank: its lag [s] and its delay beyond the told one [samples]."""

    time_constant: float
    delay_steps: int


class ActuatorIdentifier:
    """The actuator's lag and delay, identified from the measured tendon force and MTU velocity
    (module docstring; the C bank, ``csrc/actuator_identification.h``, does the arithmetic).

    Args:
        sample_time: T_s [s], the controller's sample time.
        body_weight: W [N] of the inner model.
        gravity: g [m/s^2] of the inner model.
        told_time_constant: the lag the controller is told [s] (the prior: kept until the
            evidence says otherwise; it joins the candidates if it is not one).
        settings: the tuning.

    Per sample, :meth:`update` with the new measurement, then :meth:`record` with the command
    that acts on the plant over the coming sample (after the controller's own known delays).
    """

    def __init__(self, sample_time: float, body_weight: float, gravity: float,
                 told_time_constant: float = 0.0,
                 settings: IdentifierSettings | None = None) -> None:
        s = settings or IdentifierSettings()
        require_in_range("sample_time", sample_time, 0.0, 1.0, low_inclusive=False)
        require_in_range("body_weight", body_weight, 0.0, 1e5, low_inclusive=False)
        require_in_range("gravity", gravity, 0.0, 100.0, low_inclusive=False)
        require_in_range("told_time_constant", told_time_constant, 0.0, 1.0, "s",
                         low_inclusive=True)
        self._c = c = _identification_c()
        config = c["Settings"](
            window=s.window, max_window=s.max_window,
            sample_time=float(sample_time), gravity=float(gravity),
            told_body_weight=float(body_weight), memory=float(s.memory),
            min_squared_error=float(s.min_squared_error), evidence_ratio=float(s.evidence_ratio),
            reconstruction_noise=float(s.reconstruction_noise),
            significance=float(s.significance))
        # the candidates: the lags (with the told one) x the delays, the C bank's rule
        lags = (ctypes.c_double * len(s.time_constants))(*map(float, s.time_constants))
        delays = (ctypes.c_int * len(s.delays))(*map(int, s.delays))
        code = c["grid"](ctypes.byref(config), lags, len(lags), delays, len(delays),
                         float(told_time_constant))
        if code:
            raise ValueError(f"time_constants x delays with told_time_constant = "
                             f"{told_time_constant!r} s: the C bank refused them "
                             f"({_C_ERRORS[code]}; allowed: at most {limits()['candidates']} "
                             "candidates, delay 0 among the delays)")
        self.candidates = tuple(IdentifiedActuator(config.time_constant[i],
                                                   int(config.delay_steps[i]))
                                for i in range(config.n_candidates))
        self._told = int(config.told)
        self._base_settings = s
        self._windowed = {s.window: s}   # the settings of each window used (the noise's)
        code = c["configure"](ctypes.byref(config), _compiled_lag_sample().pointer)
        if code:
            raise clib.EstimationLibraryError(
                f"actuator identification: the C bank refused its settings ({_C_ERRORS[code]})")
        self._config = config
        self._state = clib.CState(c["state_size"](ctypes.byref(config)))
        self._pointers = (ctypes.addressof(config), ctypes.addressof(self._state.buffer))
        self._update = c["update"]
        self._record = c["record"]
        self.reset()

    # -- readings of the C settings and state --------------------------------------------------
    @property
    def sample_time(self) -> float:
        """T_s [s]."""
        return self._config.sample_time

    @property
    def gravity(self) -> float:
        """g [m/s^2]."""
        return self._config.gravity

    @property
    def body_weight(self) -> float:
        """W [N] of the reconstruction (the told one, or the standing calibration's)."""
        return self._c["body_weight"](self._pointers[1])

    @property
    def noise_variance(self) -> float:
        """The reconstruction's noise variance sigma_r^2 [N^2] (0: exact measurements)."""
        return self._c["noise_variance"](self._pointers[1])

    @property
    def reconstructed(self) -> float:
        """The reconstructed mean applied force of the last full window [N] (nan: none yet)."""
        return self._c["reconstructed"](self._pointers[1])

    @property
    def settings(self) -> IdentifierSettings:
        """The tuning, with the window the measurement noise asks for."""
        window = self._c["window"](self._pointers[1])
        settings = self._windowed.get(window)
        if settings is None:
            settings = self._windowed[window] = replace(self._base_settings, window=window)
        return settings

    @property
    def identified(self) -> IdentifiedActuator:
        """The candidate the evidence points at (the told actuator until it says otherwise)."""
        return self.candidates[self._c["identified"](self._pointers[1])]

    @property
    def told(self) -> IdentifiedActuator:
        return self.candidates[self._told]

    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (the ctypes mirror; read only): what a native build
        writes into its sources as constants (cosim/export/native/robust_build.py)."""
        return self._config

    @property
    def c_arguments(self) -> tuple[int, int]:
        """The addresses of its C settings and state (``csrc/actuator_identification.h``), for
        C code that runs the bank on them (the robust composition)."""
        return self._pointers

    # -- the per-sample calls -----------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything: the told actuator again, the told body weight, exact
        measurements."""
        self._c["reset"](*self._pointers)

    def reconstruction_variance(self, window: int, force_sigma: float,
                                velocity_sigma: float) -> float:
        """sigma_r^2 [N^2] of the reconstruction over ``window`` samples with white noise of
        ``force_sigma`` [N] on F_T and ``velocity_sigma`` [m/s] on V_MT (the header)."""
        if isinstance(window, bool) or int(window) != window or window < 1:
            raise ValueError(f"window = {window!r} (allowed: a whole number of samples >= 1)")
        return self._c["reconstruction_variance"](*self._pointers, int(window),
                                                  float(force_sigma), float(velocity_sigma))

    def set_body_weight(self, body_weight: float) -> None:
        """The weight the MTU carries [N] (the standing calibration's, when it differs from the
        told one: a carried load): the reconstruction's W from now on."""
        weight = require_in_range("body_weight", body_weight, 0.0, 1e5, "N")
        self._c["set_body_weight"](self._pointers[1], weight)

    def set_measurement_noise(self, force_sigma: float, velocity_sigma: float) -> None:
        """The measurement noise [N, m/s] (e.g. from the standing calibration): the window and
        the decision's noise allowance from it (the header); with a new window the evidence so
        far (noise with the former window) is dropped, the identified actuator and the
        candidates' states stay."""
        force_sigma = require_in_range("force_sigma", force_sigma, 0.0, 1e5, "N",
                                       low_inclusive=True)
        velocity_sigma = require_in_range("velocity_sigma", velocity_sigma, 0.0, 100.0, "m/s",
                                          low_inclusive=True)
        self._c["set_measurement_noise"](*self._pointers, force_sigma, velocity_sigma)

    def rms_errors(self) -> np.ndarray:
        """Each candidate's forgetting-weighted RMS error [N] (zeros before any window)."""
        rms = np.empty(len(self.candidates))
        self._c["rms_errors"](*self._pointers, rms.ctypes.data)
        return rms

    def predicted_forces(self) -> np.ndarray:
        """Each candidate's predicted mean applied force over the window [N] (nan until a
        window of commands was recorded)."""
        predicted = np.empty(len(self.candidates))
        self._c["predicted"](*self._pointers, predicted.ctypes.data)
        return predicted

    def applied_force(self, actuator: IdentifiedActuator | None = None) -> float:
        """A candidate's applied force at the coming sample's start [N] (default: the identified)."""
        index = self.candidates.index(actuator or self.identified)
        return self._c["applied_force"](*self._pointers, index)

    def update(self, measurement: Sequence[float] | np.ndarray) -> IdentifiedActuator:
        """New sample [F_T N, L_MT m, V_MT m/s, ...]: compare the reconstruction of the last
        window with every candidate and return the identified actuator. A non-finite or held
        (unchanged) measurement breaks the window (no reconstruction across it)."""
        index = self._update(*self._pointers, float(measurement[0]), float(measurement[2]))
        return self.candidates[index]

    def record(self, acting_force: float) -> None:
        """The command [N] that acts on the plant over the coming sample (as far as the
        controller knows: after its input and told transport delays; non-finite: 0 N): advance
        every candidate over that sample."""
        self._record(*self._pointers, float(acting_force))

    # -- state --------------------------------------------------------------------------------
    def snapshot(self) -> np.ndarray:
        """The C state's bytes, as a uint8 array (plain data for the FMU state format)."""
        return np.frombuffer(self._state.snapshot(), dtype=np.uint8).copy()

    def restore(self, state: bytes | np.ndarray) -> None:
        """Return to a :meth:`snapshot` of an identifier built alike (ValueError, the state as
        it was, if it is none: its size, or the field out of range)."""
        data = clib.snapshot_bytes(state)
        before = self._state.snapshot()
        self._state.restore(data)
        code = self._c["check_state"](*self._pointers)
        if code:
            self._state.restore(before)
            raise ValueError(f"identifier state: {_C_ERRORS[code]} out of range (allowed: a "
                             "snapshot of an identifier built alike)")


#: Relative change of the identified lag below which the adaptation keeps the inner model's.
RELATIVE_LAG_CHANGE = 0.2


# -- the probe ----------------------------------------------------------------------------------

@functools.cache
def _probe_c():
    """The probe's C functions and the ctypes mirror of its settings struct."""
    c_int, c_double, voidp = ctypes.c_int, ctypes.c_double, ctypes.c_void_p

    class Settings(ctypes.Structure):
        """``ActuatorProbeSettings`` (csrc/actuator_probe.h)."""

        _fields_ = [("force", c_double), ("noise_ratio", c_double), ("max_force", c_double),
                    ("samples", c_int), ("reserved", c_int)]

    def declare(name, restype, *argtypes):
        return clib.declare(f"actuator_probe_{name}", restype, *argtypes)

    clib.check_mirror("actuator_probe_settings_size", Settings)
    return {"Settings": Settings, "state_size": declare("state_size", ctypes.c_long),
            "reset": declare("reset", None, voidp),
            "check_state": declare("check_state", c_int, voidp, voidp),
            "command": declare("command", c_int, voidp, voidp, c_int, c_double, c_double,
                               voidp)}


@dataclass(frozen=True)
class ProbeSettings:
    """The actuator probe: one short push while the person stands, right after the standing
    calibration, so that the actuator is identified before the first hop needs it (else the
    first push the NMPC makes is the first evidence, and that hop is planned with the told
    actuator). 150 N for 20 ms: a fifth of the standing tendon force of the default leg, long
    enough for lags up to about 30 ms to show (the squared-error sum of the ideal model is
    about 2e5 N^2 for a 20 ms lag, 4 x :attr:`IdentifierSettings.min_squared_error`), and the
    decay after it shows the rest.

    With noisy measurements the push must stand out of the reconstruction's noise sigma_r
    (:meth:`ActuatorIdentifier.set_measurement_noise`): it is at least ``noise_ratio`` x sigma_r,
    at most ``max_force`` (tuned on the field study's TUNE seeds, docs/field-conditions.md: with 1 %
    sensor noise, sigma_r about 29 N, a 150 N or 250 N probe left a 20 ms lag unidentified
    until the first hop's push in some draws (that hop 1664-1722 N), 350 N identified it in
    every one). The rule in C: ``csrc/actuator_probe.h``.

    Attributes:
        force: the probe's command [N] (0: no probe), at most the actuator limit.
        samples: its length [samples].
        noise_ratio: the probe is at least this x sigma_r [1].
        max_force: ... and at most this [N] (half the default leg's standing tendon force).
    """

    force: float = 150.0
    samples: int = 20
    noise_ratio: float = 12.0
    max_force: float = 400.0

    def __post_init__(self) -> None:
        require_in_range("force", self.force, 0.0, 1e5, "N", low_inclusive=True)
        require_in_range("noise_ratio", self.noise_ratio, 0.0, 1e3, low_inclusive=True)
        require_in_range("max_force", self.max_force, 0.0, 1e5, "N", low_inclusive=True)
        Range(0, 2 ** 31 - 1, low_inclusive=True, integer=True).check("samples", self.samples)


class ActuatorProbe:
    """The push while standing (:class:`ProbeSettings`): it starts on the first sample on which
    the standing calibration has succeeded (never without one: standing is what makes a push
    harmless and its response clear) and runs once, until :meth:`reset`."""

    def __init__(self, settings: ProbeSettings | None = None) -> None:
        self.settings = s = settings or ProbeSettings()
        self._c = c = _probe_c()
        self._config = c["Settings"](force=float(s.force), noise_ratio=float(s.noise_ratio),
                                     max_force=float(s.max_force), samples=int(s.samples))
        self._state = clib.CState(c["state_size"]())
        self._pointers = (ctypes.addressof(self._config), ctypes.addressof(self._state.buffer))
        self._force = ctypes.c_double()   # the command's result (its address: a cheaper call)
        self._command = functools.partial(c["command"], *self._pointers)
        self._force_address = ctypes.addressof(self._force)
        self.reset()

    def reset(self) -> None:
        """Not sent yet."""
        self._c["reset"](self._pointers[1])

    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (the ctypes mirror; read only): what a native build
        writes into its sources as constants (cosim/export/native/robust_build.py)."""
        return self._config

    @property
    def c_arguments(self) -> tuple[int, int]:
        """The addresses of its C settings and state (``csrc/actuator_probe.h``)."""
        return self._pointers

    def command(self, calibrated: bool, actuator_force_max: float,
                noise: float = 0.0) -> float | None:
        """The probe's command for this sample [N] (None: no probe now). ``calibrated``: the
        standing calibration has succeeded; ``actuator_force_max``: the actuator limit [N];
        ``noise``: the identifier's reconstruction noise sigma_r [N] (0: exact)."""
        if self._command(1 if calibrated else 0, float(actuator_force_max), float(noise),
                         self._force_address):
            return self._force.value
        return None

    def snapshot(self) -> np.ndarray:
        """The C state's bytes, as a uint8 array."""
        return np.frombuffer(self._state.snapshot(), dtype=np.uint8).copy()

    def restore(self, state: bytes | np.ndarray) -> None:
        """Return to a :meth:`snapshot` (ValueError, the state as it was, if it is none)."""
        data = clib.snapshot_bytes(state)
        before = self._state.snapshot()
        self._state.restore(data)
        if self._c["check_state"](*self._pointers):
            self._state.restore(before)
            raise ValueError(f"probe state: samples left out of range (allowed: -1 to "
                             f"{self.settings.samples}, a snapshot of a probe built alike)")


class _AdaptationSettings(ctypes.Structure):
    """``RobustAdaptationSettings`` (csrc/robust_composition.h)."""

    _fields_ = [("identifier_settings", ctypes.c_void_p), ("identifier", ctypes.c_void_p),
                ("probe_settings", ctypes.c_void_p), ("probe", ctypes.c_void_p),
                ("start", ctypes.c_void_p), ("lag", ctypes.c_void_p),
                ("lag_offset_settings", ctypes.c_void_p), ("lag_offset", ctypes.c_void_p),
                ("told_delay", ctypes.c_double), ("sample_time", ctypes.c_double),
                ("max_time_constant", ctypes.c_double), ("max_delay", ctypes.c_double),
                ("relative_lag_change", ctypes.c_double), ("told_delay_steps", ctypes.c_int),
                ("n_sent", ctypes.c_int), ("lag_has_slope", ctypes.c_int),
                ("reserved", ctypes.c_int)]


_MAX_SENT = 128   # ROBUST_MAX_SENT


class _AdaptationState(ctypes.Structure):
    """``RobustAdaptationState``: a view of the C state's bytes."""

    _fields_ = [("sent", ctypes.c_double * _MAX_SENT), ("samples", ctypes.c_longlong),
                ("switched_at", ctypes.c_longlong)]


@functools.cache
def _adaptation_c() -> dict:
    """The adaptation's C functions (csrc/robust_composition.h), its structs' sizes checked."""
    voidp = ctypes.c_void_p

    def declare(name, restype, *argtypes):
        return clib.declare(f"robust_adaptation_{name}", restype, *argtypes)

    for name, ours in (("settings", _AdaptationSettings), ("state", _AdaptationState)):
        clib.check_mirror(f"robust_adaptation_{name}_size", ours)
    return {"reset": declare("reset", None, voidp, voidp),
            "check": declare("state_check", ctypes.c_int, voidp, voidp),
            "update": declare("update", ctypes.c_int, voidp, voidp, voidp, ctypes.c_int),
            "probe_command": declare("probe_command", ctypes.c_int, voidp, voidp, ctypes.c_int,
                                     ctypes.c_double, voidp),
            "record": declare("record", None, voidp, voidp, ctypes.c_double)}


class ActuatorAdaptation:
    """The hand-over from the NMPC a robust controller starts with to the actuator-aware NMPC
    once the actuator is identified (module docstring), and the updates of that NMPC's
    actuator afterwards. It decides and prepares; :class:`controller.configurations.robust.EstimatingNmpc`
    runs :attr:`running` (and its offset estimator, :meth:`offset_estimator`).

    The rules are C (``csrc/robust_composition.h``: ``robust_adaptation_*``, which the robust
    composition calls on its sample); this is their binding: the settings, the C state (the
    commands sent, the samples, the sample of the hand-over) and the two NMPCs' ops tables
    (:class:`controller.estimation.nmpc_ops.NmpcOps`).

    Args:
        identifier: the bank (its told lag is the inner model's).
        controller: the NMPC the robust controller starts with.
        lag_controller: the NMPC with the "lag" actuator model that takes over (it may be
            ``controller`` itself: then only the updates happen).
        lag_offset: the offset estimator of ``lag_controller`` (None: no offset-free MPC).
        told_delay_steps: the samples between a command sent and its action that the
            controller knows of (its input delay plus the told transport delay).
        probe: the push while standing (:class:`ActuatorProbe`; it needs a standing
            calibration, and happens once it has succeeded).
    """

    def __init__(self, identifier: ActuatorIdentifier, controller: NmpcController,
                 lag_controller: NmpcController, lag_offset: ForceRateOffsetEstimator | None,
                 told_delay_steps: int, probe: ActuatorProbe | None = None) -> None:
        if lag_controller.settings.actuator_model != "lag":
            raise ValueError("lag_controller: actuator_model = "
                             f"{lag_controller.settings.actuator_model!r} (allowed: 'lag')")
        self.identifier = identifier
        self.probe = probe or ActuatorProbe()
        self.controller = controller
        self.lag_controller = lag_controller
        self.lag_offset = lag_offset
        self.told_delay_steps = int(told_delay_steps)
        n_sent = self.told_delay_steps + max(identifier.settings.delays) + 1
        if not 1 <= n_sent <= _MAX_SENT:
            raise ValueError(f"told_delay_steps = {told_delay_steps!r} (allowed: at most "
                             f"{_MAX_SENT - 1 - max(identifier.settings.delays)}"
                             " samples with these candidate delays)")
        self._told_delay = lag_controller.model.actuator.delay
        self._lag_runtime = lag_controller.runtime
        self.start_ops = NmpcOps(controller)
        self.lag_ops = (self.start_ops if lag_controller is controller
                        else NmpcOps(lag_controller, self.start_ops.sample))
        offset_settings, offset_state = lag_offset.c_arguments if lag_offset else (None, None)
        self._c = _adaptation_c()
        self._config = _AdaptationSettings(
            *identifier.c_arguments, *self.probe.c_arguments, self.start_ops.address,
            self.lag_ops.address, offset_settings, offset_state, self._told_delay,
            lag_controller.settings.sample_time, MAX_TIME_CONSTANT, MAX_DELAY,
            RELATIVE_LAG_CHANGE, self.told_delay_steps, n_sent,
            1 if lag_controller.settings.force_velocity_slope_parameter else 0, 0)
        self._state = clib.CState(ctypes.sizeof(_AdaptationState))
        self._view = _AdaptationState.from_buffer(self._state.buffer)
        self._pointers = (ctypes.addressof(self._config), ctypes.addressof(self._state.buffer))
        self._c["reset"](*self._pointers)

    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (the ctypes mirror; read only): what a native build
        writes into its sources as constants (cosim/export/native/robust_build.py)."""
        return self._config

    @property
    def c_arguments(self) -> tuple[int, int]:
        """The addresses of its C settings and state (``RobustAdaptationSettings``/``State``)."""
        return self._pointers

    @property
    def switched_at(self) -> int | None:
        """The sample count at which the lag controller took over (None: it has not; 0: it ran
        from the start)."""
        at = self._view.switched_at
        return None if at < 0 else int(at)

    @property
    def switched(self) -> bool:
        return self._view.switched_at >= 0

    @property
    def sent(self) -> list[float]:
        """The commands sent, oldest first [N] (as many as the hand-over needs)."""
        return list(self._view.sent[:self._config.n_sent])

    @property
    def running(self) -> NmpcController:
        """The NMPC that runs now: ``lag_controller`` once it has taken over, else
        ``controller``."""
        return self.lag_controller if self.switched else self.controller

    def offset_estimator(self, start: ForceRateOffsetEstimator | None
                         ) -> ForceRateOffsetEstimator | None:
        """The offset estimator of :attr:`running`: ``start`` (the one of ``controller``) or,
        once switched, :attr:`lag_offset`."""
        return self.lag_offset if self.switched else start

    def _raise_failed(self) -> None:
        sample = self.start_ops.sample
        error, sample.error = sample.error, None
        raise RuntimeError("an NMPC op of the actuator adaptation failed") from error

    def update(self, measurement: Sequence[float] | np.ndarray) -> None:
        """The new measurement: identify, and hand over or update the actuator if it says so
        (``robust_adaptation_update``)."""
        sample = self.start_ops.sample
        n = min(len(measurement), len(sample.buffer))
        for i in range(n):
            sample.buffer[i] = float(measurement[i])
        sample.measurement = measurement
        if self._c["update"](*self._pointers, sample.address, n):
            self._raise_failed()

    def probe_command(self, calibrated: bool) -> float | None:
        """The probe's command for this sample [N] (None: no probe now), within the running
        NMPC's actuator limit (:class:`ActuatorProbe`)."""
        force = ctypes.c_double()
        if self._c["probe_command"](*self._pointers, 1 if calibrated else 0,
                                    float(self.running.runtime.actuator_force_max),
                                    ctypes.addressof(force)):
            return force.value
        return None

    def record(self, sent_force: float) -> None:
        """The command sent this sample [N]: the identifier gets the one that acts on the plant
        over the coming sample as far as the controller knows (after its told delays)."""
        self._c["record"](*self._pointers, float(sent_force))

    def reset_controllers(self) -> None:
        """The NMPCs' part of :meth:`reset`: the lag NMPC back to its run-time values (the told
        actuator) and, if it is not ``controller``, its plan forgotten."""
        self.lag_controller.set_runtime(self._lag_runtime)
        if self.controller is not self.lag_controller:
            self.lag_controller.reset(keep_warm_start=True)

    def reset(self) -> None:
        """Back to ``controller``, the told actuator, nothing identified, no probe sent."""
        self._c["reset"](*self._pointers)
        self.reset_controllers()

    def snapshot(self) -> dict:
        return {"identifier": self.identifier.snapshot(), "state": self._state.snapshot(),
                "probe": self.probe.snapshot()}

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot` (before the running NMPC restores its own state;
        ValueError, and reset, for a state the C check refuses)."""
        self.reset()
        self.identifier.restore(state["identifier"])
        self.probe.restore(state["probe"])
        before = self._state.snapshot()
        self._state.restore(state["state"])
        if self._c["check"](*self._pointers):
            self._state.restore(before)
            raise ValueError("adaptation state: samples or switched_at out of range (allowed: "
                             "a snapshot of an adaptation built alike)")


__all__ = ["ActuatorAdaptation", "ActuatorIdentifier", "ActuatorProbe", "IdentifiedActuator",
           "IdentifierSettings", "ProbeSettings", "RELATIVE_LAG_CHANGE"]
