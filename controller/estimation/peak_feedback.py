"""Hop-to-hop peak feedback: a margin taken off the NMPC's force threshold, learned from each
hop's measured peak (run-to-run control).

The rule is C (``csrc/hop_peak_feedback.h`` has it whole), run by the robust composition
(``csrc/robust_composition.h``) in both controller FMUs; this module is its binding: the
settings, the ctypes mirror of its C struct and the state a snapshot carries.

Why: whatever the inner model gets wrong the same way every hop (a faster muscle than the
nominal one, a lag too small to identify under sensor noise, the lag of the force filter with a
noisy sensor) leaves each hop's peak above the threshold by about the same excess. The NMPC
keeps its predicted peak at the threshold it is given, so taking a margin off that threshold
moves the next hop's peak down by about the margin. With a noisy sensor the margin starts
above 0 (a multiple of the force noise the standing calibration measured, capped): the
estimators that correct the model are slowed by the noise, and the first assisted hops would
otherwise peak above the threshold before any hop has taught the margin. ``docs/population.md``
has the measurements (tuned on population seed 7, reported on seed 2026).
"""

from __future__ import annotations

import ctypes
import functools
from dataclasses import dataclass

import numpy as np

from controller import clib
from fmu_src.checks import require_in_range

#: HOP_PEAK_MAX_WINDOW of csrc/hop_peak_feedback.h.
MAX_WINDOW = 16


class CSettings(ctypes.Structure):
    """``HopPeakFeedbackSettings``, the ctypes mirror (its C ranges: the header)."""

    _fields_ = [("rise_gain", ctypes.c_double), ("fall_gain", ctypes.c_double),
                ("max_margin", ctypes.c_double), ("dead_band", ctypes.c_double),
                ("noise_sigmas", ctypes.c_double), ("onset_excitation", ctypes.c_double),
                ("rest_excitation", ctypes.c_double), ("assisted_impulse", ctypes.c_double),
                ("sample_time", ctypes.c_double), ("noise_margin", ctypes.c_double),
                ("max_noise_margin", ctypes.c_double), ("window", ctypes.c_int),
                ("ignored_hops", ctypes.c_int)]


class CStateFields(ctypes.Structure):
    """``HopPeakFeedbackState``, the ctypes mirror: a snapshot's fields
    (``CStateFields.from_buffer_copy(bytes(snapshot))``)."""

    _fields_ = [("recent", ctypes.c_double * MAX_WINDOW), ("peak", ctypes.c_double),
                ("impulse", ctypes.c_double), ("margin", ctypes.c_double),
                ("force_noise", ctypes.c_double), ("count", ctypes.c_int),
                ("next", ctypes.c_int), ("in_pulse", ctypes.c_int), ("hops", ctypes.c_int)]


@functools.cache
def c_functions() -> dict:
    """The C functions by name (``check_settings``, ``reset``, ``check_state``,
    ``calibrate``, ``update``, ``record``: ``hop_peak_feedback_<name>``), the mirrors'
    sizes checked against the C ones."""
    clib.check_mirror("hop_peak_feedback_settings_size", CSettings)
    clib.check_mirror("hop_peak_feedback_state_size", CStateFields)
    c_int, c_double, voidp = ctypes.c_int, ctypes.c_double, ctypes.c_void_p

    def declare(name, restype, *argtypes):
        return clib.declare(f"hop_peak_feedback_{name}", restype, *argtypes)

    return {"check_settings": declare("check_settings", c_int, voidp),
            "reset": declare("reset", None, voidp),
            "check_state": declare("check_state", c_int, voidp, voidp, c_double),
            "calibrate": declare("calibrate", c_int, voidp, voidp, c_double, c_double),
            "update": declare("update", c_int, voidp, voidp, c_double, c_double, c_double),
            "record": declare("record", None, voidp, voidp, c_double)}


@dataclass(frozen=True)
class PeakFeedbackSettings:
    """Tuning of :class:`HopPeakFeedback` (the rule: ``csrc/hop_peak_feedback.h``).

    Tuned on population seed 7 (200 subjects with hop variability, 0.5 % sensor noise and
    unmodelled lags up to 30 ms; ``docs/population.md``).

    Attributes:
        rise_gain: share of a hop's excess above the threshold (beyond the dead band) added
            to the margin [1], in (0, 1].
        fall_gain: share of an assisted hop's shortfall (beyond the dead band) taken off the
            margin [1], in [0, 1]: smaller than ``rise_gain`` (a peak above the threshold is
            what the controller is for; a margin a little too large costs some impulse).
        max_margin: the largest margin, a fraction of the threshold [1].
        dead_band: the dead band's fraction of the threshold [1].
        noise_sigmas: the dead band's multiple of the averaged force noise [1].
        window: the moving average of the measured force [samples].
        onset_excitation: a hop starts when the excitation rises above this [1].
        rest_excitation: the onset re-arms when it falls below this [1].
        assisted_impulse: a hop with at least this commanded impulse was assisted [N s].
        ignored_hops: the first hops that teach nothing (the first starts from standing: its
            peak is not what the later hops repeat, and the goal leaves it out too).
        noise_margin: the margin's start, a multiple of the force noise the standing
            calibration measured [1] (0: no margin before a hop has taught one).
        max_noise_margin: the margin's start at most, a fraction of the threshold [1], in
            [0, ``max_margin``]: with 1 % noise on a muscle the model knows, a start of
            ``noise_margin`` sigma_F would over-assist for several hops.
    """

    rise_gain: float = 1.0
    fall_gain: float = 0.3
    max_margin: float = 0.2
    dead_band: float = 0.005
    noise_sigmas: float = 3.0
    window: int = 5
    onset_excitation: float = 0.2
    rest_excitation: float = 0.05
    assisted_impulse: float = 0.5
    ignored_hops: int = 1
    noise_margin: float = 12.0
    max_noise_margin: float = 0.05

    def __post_init__(self) -> None:
        require_in_range("rise_gain", self.rise_gain, 0.0, 1.0)
        require_in_range("fall_gain", self.fall_gain, 0.0, 1.0, low_inclusive=True)
        require_in_range("max_margin", self.max_margin, 0.0, 0.5, low_inclusive=True)
        require_in_range("dead_band", self.dead_band, 0.0, 0.5, low_inclusive=True)
        require_in_range("noise_sigmas", self.noise_sigmas, 0.0, 100.0, low_inclusive=True)
        require_in_range("noise_margin", self.noise_margin, 0.0, 100.0, low_inclusive=True)
        require_in_range("max_noise_margin", self.max_noise_margin, 0.0, self.max_margin,
                         low_inclusive=True)
        require_in_range("onset_excitation", self.onset_excitation, 0.0, 1.0)
        require_in_range("rest_excitation", self.rest_excitation, 0.0, self.onset_excitation,
                         low_inclusive=True)
        require_in_range("assisted_impulse", self.assisted_impulse, 0.0, 1e6, "N s",
                         low_inclusive=True)
        if (isinstance(self.window, bool) or int(self.window) != self.window
                or not 1 <= self.window <= MAX_WINDOW):
            raise ValueError(f"window = {self.window!r} (allowed: an integer in 1..{MAX_WINDOW})")
        if (isinstance(self.ignored_hops, bool) or int(self.ignored_hops) != self.ignored_hops
                or not 0 <= self.ignored_hops <= 1000):
            raise ValueError(f"ignored_hops = {self.ignored_hops!r} (allowed: an integer in "
                             "0..1000)")


class HopPeakFeedback:
    """The margin [N] the robust composition takes off the NMPCs' threshold (module docstring).

    Args:
        sample_time: T_s [s].
        settings: its tuning.
    """

    def __init__(self, sample_time: float, settings: PeakFeedbackSettings | None = None) -> None:
        self.settings = s = settings or PeakFeedbackSettings()
        self._c = c = c_functions()
        self._config = CSettings(rise_gain=s.rise_gain, fall_gain=s.fall_gain,
                                 max_margin=s.max_margin, dead_band=s.dead_band,
                                 noise_sigmas=s.noise_sigmas,
                                 onset_excitation=s.onset_excitation,
                                 rest_excitation=s.rest_excitation,
                                 assisted_impulse=s.assisted_impulse,
                                 sample_time=float(sample_time), noise_margin=s.noise_margin,
                                 max_noise_margin=s.max_noise_margin, window=int(s.window),
                                 ignored_hops=int(s.ignored_hops))
        if c["check_settings"](ctypes.addressof(self._config)):
            raise ValueError(f"sample_time = {sample_time!r} s (allowed: [1e-6, 1] s)")
        self._state = clib.CState(ctypes.sizeof(CStateFields))
        self._fields = CStateFields.from_buffer(self._state.buffer)
        self._pointers = (ctypes.addressof(self._config), ctypes.addressof(self._state.buffer))
        self.reset()

    def reset(self) -> None:
        """No hop seen, no margin, exact measurements."""
        self._c["reset"](self._pointers[1])

    @property
    def c_settings(self) -> ctypes.Structure:
        """Its C settings struct (read only): a native build writes it into its sources."""
        return self._config

    @property
    def c_arguments(self) -> tuple[int, int]:
        """The addresses of its C settings and state."""
        return self._pointers

    @property
    def margin(self) -> float:
        """The margin taken off the threshold now [N]."""
        return float(self._fields.margin)

    def calibrate(self, force_threshold: float, force_noise: float) -> None:
        """The standing calibration's force noise sigma_F [N], with the threshold [N]: the
        dead band's noise from now on, and the margin raised to its start if it is below
        (ValueError, nothing changed, if either is negative or not finite)."""
        if self._c["calibrate"](*self._pointers, float(force_threshold), float(force_noise)):
            raise ValueError(f"force_noise = {force_noise!r} N, force_threshold = "
                             f"{force_threshold!r} N (allowed: each in [0, 1e9] N)")

    def update(self, force_threshold: float, tendon_force: float, excitation: float) -> bool:
        """One sample's measured tendon force [N] and excitation [1] against the threshold
        [N]: True when a hop ended and the margin changed."""
        return bool(self._c["update"](*self._pointers, float(force_threshold),
                                      float(tendon_force), float(excitation)))

    def record(self, command: float) -> None:
        """The command sent this sample [N]."""
        self._c["record"](*self._pointers, float(command))

    def snapshot(self) -> np.ndarray:
        """The C state's bytes, as a uint8 array."""
        return self._state.snapshot()

    def restore(self, state: bytes | np.ndarray, force_threshold: float) -> None:
        """Return to a :meth:`snapshot` taken with the threshold ``force_threshold`` [N]
        (ValueError, the state as it was, if it is none)."""
        data = clib.snapshot_bytes(state)
        before = self._state.snapshot()
        self._state.restore(data)
        if self._c["check_state"](*self._pointers, float(force_threshold)):
            self._state.restore(before)
            raise ValueError("peak feedback state: a count, an index or the margin is outside "
                             "its limits (allowed: a snapshot of this mechanism)")


__all__ = ["CSettings", "CStateFields", "HopPeakFeedback", "MAX_WINDOW",
           "PeakFeedbackSettings", "c_functions"]
