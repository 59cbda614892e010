"""An NMPC as the robust composition's C code sees it: the ops table of
``controller/clib/csrc/robust_composition.h`` (``RobustNmpcOps``), filled with ctypes callbacks
into one :class:`controller.nmpc.NmpcController`.

The composition (the order of a sample and the rules that join the mechanisms) is C, written
once for both controller FMUs; the native FMU fills the same table with the C functions of its
own NMPC. Here every op calls the NmpcController's public API. No Python exception crosses into
C: an op that raises keeps the exception (:attr:`Sample.error`) and returns 1, and the C code
then commands 0 N for the sample (``ROBUST_FAILED``).

The callbacks and the structs they fill are kept alive by their :class:`NmpcOps`.
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import math
import weakref
from dataclasses import replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

from controller import clib
from fmu_src.actuator import ActuatorParameters

if TYPE_CHECKING:
    from controller.nmpc import NmpcController, StepResult
    from fmu_src.leg import HoppingParameters


class StandingModelSource(Protocol):
    """What the ops need of the standing calibration
    (:class:`controller.estimation.calibration.StandingCalibration`, a layer above)."""

    calibrated: HoppingParameters | None

    def c_model(self, model: HoppingParameters) -> tuple[int, int]: ...

#: The run-time cost weights the cost switch sets, in the order of the C array
#: (``ROBUST_N_COST_WEIGHTS``).
COST_WEIGHT_NAMES = ("weight_u", "weight_du", "weight_force", "weight_impulse")
#: The longest measurement the composition takes (``ROBUST_MAX_MEASUREMENT``).
MAX_MEASUREMENT = 8

_d, _i, _p = ctypes.c_double, ctypes.c_int, ctypes.c_void_p
_dp = ctypes.POINTER(ctypes.c_double)
_ip = ctypes.POINTER(ctypes.c_int)


class Reading(ctypes.Structure):
    """``RobustNmpcReading``."""

    _fields_ = [("acting_force", _d), ("applied_at_sample_start", _d), ("previous_force", _d),
                ("estimated_slope", _d), ("positive_work_weight", _d), ("force_threshold", _d),
                ("actuator_force_max", _d), ("actuator_time_constant", _d),
                ("actuator_delay", _d), ("model_vector", _p), ("impulse_cost", _i),
                ("reserved", _i)]


SOLVE = ctypes.CFUNCTYPE(_i, _p, _p, _i, _d, _i, _dp, _ip, _dp)
SEND = ctypes.CFUNCTYPE(_i, _p, _d, _d, _dp, _ip, _dp)
OF_DOUBLE = ctypes.CFUNCTYPE(_i, _p, _d)
CALIBRATE = ctypes.CFUNCTYPE(_i, _p, _d, _d)
STANDING_MODEL = ctypes.CFUNCTYPE(_i, _p, ctypes.POINTER(_p), ctypes.POINTER(_p))
OF_POINTER = ctypes.CFUNCTYPE(_i, _p, _p)
CONTINUE_FROM = ctypes.CFUNCTYPE(_i, _p, _dp, _i, _d)
TAKE_ACTUATOR = ctypes.CFUNCTYPE(_i, _p, _d, _d, _p)


class Ops(ctypes.Structure):
    """``RobustNmpcOps``."""

    _fields_ = [("context", _p), ("solve", SOLVE), ("send", SEND),
                ("observe_excitation", OF_DOUBLE), ("calibrate", CALIBRATE),
                ("standing_model", STANDING_MODEL), ("set_slope", OF_DOUBLE),
                ("set_offset", OF_DOUBLE), ("set_work_weight", OF_DOUBLE),
                ("set_cost_weights", OF_POINTER), ("read", OF_POINTER),
                ("continue_from", CONTINUE_FROM), ("take_actuator", TAKE_ACTUATOR),
                ("set_threshold", OF_DOUBLE)]


@functools.cache
def check_layout() -> None:
    """The ctypes mirrors here have the C sizes (else the header changed)."""
    for name, ours in (("robust_nmpc_ops", Ops), ("robust_nmpc_reading", Reading)):
        clib.check_mirror(f"{name}_size", ours)


class Sample:
    """What the ops of one composition share over a sample: the measurement as the caller gave
    it (the NMPC gets that object unless the composition filtered its force), the address of
    the C copy of it, the result of the NMPC's solve or send, and the exception of an op that
    failed."""

    def __init__(self) -> None:
        self.buffer = (ctypes.c_double * MAX_MEASUREMENT)()
        self.address = ctypes.addressof(self.buffer)
        self.measurement: object = None
        self.result: StepResult | None = None
        self.error: BaseException | None = None


_REGISTRY: weakref.WeakValueDictionary[int, NmpcOps] = weakref.WeakValueDictionary()
_IDS = itertools.count(1)


class NmpcOps:
    """The ops table of ``controller`` (module docstring).

    Args:
        controller: the NMPC.
        sample: the sample shared with the composition's other NMPC (None: a new one).

    Attributes:
        calibration: the standing calibration whose view of the model the ``standing_model``
            op gives, and whose ``calibrated`` the ``calibrate`` op sets (None: none).
    """

    def __init__(self, controller: NmpcController, sample: Sample | None = None) -> None:
        check_layout()
        self.controller = controller
        self.sample = sample or Sample()
        self.calibration: StandingModelSource | None = None
        self.context = next(_IDS)
        _REGISTRY[self.context] = self
        self._reading = Reading()
        self._reading_address = ctypes.addressof(self._reading)
        self._model_vector: np.ndarray | None = None   # the array the reading points into
        self._model_source: object = None
        self._runtime_source: object = None   # the run-time values the reading holds
        self._reading_size = ctypes.sizeof(Reading)
        self.struct = Ops(self.context, SOLVE(self._solve), SEND(self._send),
                          OF_DOUBLE(self._observe_excitation), CALIBRATE(self._calibrate),
                          STANDING_MODEL(self._standing_model), OF_DOUBLE(self._set_slope),
                          OF_DOUBLE(self._set_offset), OF_DOUBLE(self._set_work_weight),
                          OF_POINTER(self._set_cost_weights), OF_POINTER(self._read),
                          CONTINUE_FROM(self._continue_from), TAKE_ACTUATOR(self._take_actuator),
                          OF_DOUBLE(self._set_threshold))
        self.address = ctypes.addressof(self.struct)

    def _failed(self, exc: BaseException) -> int:
        self.sample.error = exc
        return 1

    # -- the ops ------------------------------------------------------------------------------
    def _measurement(self, address: int, n: int) -> object:
        sample = self.sample
        if address == sample.address:
            return sample.measurement
        return np.array((ctypes.c_double * n).from_address(address), dtype=float)

    def _solve(self, _context, measurement, n, applied_force, with_applied, command, status,
               peak) -> int:
        try:
            result = self.controller.step(self._measurement(measurement, n),
                                          applied_force if with_applied else None)
            self.sample.result = result
            command[0] = result.actuator_force
            status[0] = int(result.status)
            peak[0] = result.predicted_peak_tendon_force
            return 0
        except Exception as exc:   # noqa: BLE001 (no exception may cross into C)
            return self._failed(exc)

    def _send(self, _context, force, measured_force, sent, status, peak) -> int:
        try:
            result = self.controller.send(force, measured_force)
            self.sample.result = result
            sent[0] = result.actuator_force
            status[0] = int(result.status)
            peak[0] = result.predicted_peak_tendon_force
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _observe_excitation(self, _context, excitation) -> int:
        try:
            self.controller.observe_excitation(excitation)
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _calibrate(self, _context, tendon_slack_length, body_weight) -> int:
        try:
            model = self.controller.model
            calibrated = replace(model, body_weight=body_weight, muscle=model.muscle.with_(
                tendon_slack_length=tendon_slack_length))
            self.controller.update_runtime(model=calibrated)
            if self.calibration is not None:
                self.calibration.calibrated = calibrated
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _standing_model(self, _context, model, residual) -> int:
        try:
            if self.calibration is None:
                raise RuntimeError("standing_model: no standing calibration given to the ops")
            model[0], residual[0] = self.calibration.c_model(self.controller.model)
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _set_slope(self, _context, slope) -> int:
        try:
            self.controller.force_velocity_slope = None if math.isnan(slope) else slope
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _set_offset(self, _context, offset) -> int:
        try:
            self.controller.force_rate_offset = offset
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _set_work_weight(self, _context, weight) -> int:
        try:
            self.controller.update_runtime(positive_work_weight=weight)
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _set_cost_weights(self, _context, weights) -> int:
        try:
            values = (ctypes.c_double * len(COST_WEIGHT_NAMES)).from_address(weights)
            self.controller.update_runtime(**dict(zip(COST_WEIGHT_NAMES, values, strict=True)))
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _set_threshold(self, _context, force_threshold) -> int:
        try:
            if force_threshold != self.controller.runtime.force_threshold:
                self.controller.update_runtime(force_threshold=force_threshold)
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _read(self, _context, reading) -> int:
        try:
            c, r = self.controller, self._reading
            runtime = c.runtime
            if runtime is not self._runtime_source:   # replaced, never changed in place
                actuator = runtime.model.actuator
                r.positive_work_weight = runtime.positive_work_weight
                r.force_threshold = runtime.force_threshold
                r.actuator_force_max = runtime.actuator_force_max
                r.actuator_time_constant = actuator.time_constant
                r.actuator_delay = actuator.delay
                r.impulse_cost = 1 if c.settings.impulse_cost else 0
                self._runtime_source = runtime
            slope = c.estimated_force_velocity_slope
            vector = c.model_vector
            if vector is not self._model_source:   # replaced, never changed in place
                self._model_vector = np.ascontiguousarray(vector, dtype=float)
                self._model_source = vector
                r.model_vector = self._model_vector.ctypes.data
            r.acting_force = c.acting_force
            r.applied_at_sample_start = c.applied_at_sample_start
            r.previous_force = c.previous_force
            r.estimated_slope = math.nan if slope is None else slope
            ctypes.memmove(reading, self._reading_address, self._reading_size)
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _continue_from(self, _context, sent, n, applied_force) -> int:
        try:
            self.controller.continue_from([sent[i] for i in range(n)], applied_force)
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)

    def _take_actuator(self, _context, time_constant, delay, base_context) -> int:
        try:
            base = _REGISTRY[base_context].controller
            c = self.controller
            model = replace(base.model, actuator=ActuatorParameters(time_constant, delay))
            c.set_runtime(replace(c.runtime, model=model))
            return 0
        except Exception as exc:   # noqa: BLE001
            return self._failed(exc)


__all__ = ["COST_WEIGHT_NAMES", "MAX_MEASUREMENT", "NmpcOps", "Ops", "Reading", "Sample",
           "StandingModelSource", "check_layout"]
