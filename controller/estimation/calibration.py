"""Standing calibration of the inner model's tendon slack length from what an exoskeleton
measures (tendon force, MTU length and velocity, activation/EMG).

The inner model turns the measured tendon force into a tendon length (l_Ts (1 + strain(F_T /
F0))) and the MTU length into the fibre length that the force-velocity, force-length and
passive curves see, so an error in the tendon slack length moves the inferred fibre by the same
amount (3 cm, 0.55 l_opt, for +10 %), and every predicted force rate is wrong (the NMPC then
pushes with all it has while the real force is low: over-assistance). While the person stands
still and relaxed (activation and excitation ~0, MTU at rest, the tendon loaded), the inner
model's passive equilibrium must hold: f_PE(l_M / l_opt) = F_T / (F0 cos(alpha)) with l_M from
L_MT - l_T(F_T; l_Ts); :func:`standing_tendon_slack_length` solves that for l_Ts (one equation,
one unknown, monotone), and :class:`StandingCalibration` does it online from the first
``samples`` standing samples, once, before the controller has anything to do. With noisy
measurements the standing test widens by the noise the window itself shows
(:func:`controller.estimation.noise.noise_sigma` of the last ``samples`` samples of V_MT, a and
e): every sample within its bound plus :attr:`CalibrationSettings.sample_sigmas` sigma, the
window's mean within its bound plus :attr:`CalibrationSettings.mean_sigmas` sigma / sqrt(n)
(exact measurements, or a window of fewer than :data:`MIN_NOISE_DIFFERENCES` + 2 samples:
sigma = 0, the fixed bounds); the calibration then reports the noise of every channel in that
window (:attr:`StandingCalibration.noise`, :func:`controller.estimation.noise.still_noise_sigma`)
for the estimators that need it. Where the plant
differs from the inner model in other ways (F0, other curves), the calibrated l_Ts is the value
that makes the inner model's standing state the measured one.

:class:`controller.configurations.robust.EstimatingNmpc` runs it before the NMPC's first solve.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from controller.estimation.noise import noise_sigma, still_noise_sigma
from fmu_src import contraction, geometry
from fmu_src.checks import require_in_range
from fmu_src.leg import HoppingParameters


def _standing_residual(model: HoppingParameters, slack_length: float, tendon_force: float,
                       mtu_length: float) -> float:
    """The inner model's passive fibre velocity times its damping [1] at a = 0 for a measured
    standing state and a trial l_Ts: F_T / (F0 cos) - f_PE (zero at the equilibrium, increasing
    in l_Ts)."""
    muscle = model.muscle.with_(tendon_slack_length=slack_length)
    c = model.contraction
    l_t = float(geometry.tendon_length_from_force(tendon_force, muscle,
                                                  c.tendon_strain_at_one_norm_force,
                                                  c.tendon_sharpness))
    l_m = float(geometry.fiber_length(mtu_length, l_t, muscle))
    cos_a = float(geometry.cos_pennation(l_m, muscle))
    norm_force = tendon_force / (muscle.max_isometric_force * cos_a)
    # the same condition as fmu_src.leg.standing_state: the linearised velocity at a = 0
    return c.damping * float(contraction.linearised_norm_fiber_velocity(
        0.0, l_m / muscle.optimal_fiber_length, norm_force, c))


def standing_tendon_slack_length(model: HoppingParameters, tendon_force: float,
                                 mtu_length: float, max_change: float = 0.3) -> float:
    """Tendon slack length [m] at which a measured passive standing state (a = 0, at rest, tendon
    force F_T [N], MTU length L_MT [m]) is the inner model's equilibrium (module docstring).

    Raises ValueError when there is none within ``max_change`` (fraction) of ``model``'s l_Ts.
    """
    from scipy.optimize import brentq

    require_in_range("tendon_force", tendon_force, 0.0, 1e6, "N")
    require_in_range("mtu_length", mtu_length, 0.0, 10.0, "m")
    nominal = model.muscle.tendon_slack_length
    strain = float(geometry.tendon_length_from_force(
        tendon_force, model.muscle, model.contraction.tendon_strain_at_one_norm_force,
        model.contraction.tendon_sharpness)) / nominal
    # longer tendons leave no fibre along the MTU: the residual grows without bound there
    low = (1.0 - max_change) * nominal
    high = min((1.0 + max_change) * nominal, (1.0 - 1e-9) * mtu_length / strain)
    r_low = _standing_residual(model, low, tendon_force, mtu_length) if low < high else math.nan
    r_high = _standing_residual(model, high, tendon_force, mtu_length) if low < high else math.nan
    if not (math.isfinite(r_low) and math.isfinite(r_high) and r_low <= 0.0 <= r_high):
        raise ValueError(f"tendon_force = {tendon_force!r} N and mtu_length = {mtu_length!r} m are "
                         f"no passive standing state of the inner model for any "
                         f"tendon_slack_length in [{low:.4g}, {high:.4g}] m (allowed: a relaxed "
                         "standing measurement)")
    return brentq(lambda x: _standing_residual(model, x, tendon_force, mtu_length), low, high,
                  xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=500)


#: Second differences the noise estimate needs [1]: one moving sample touches three of them, and
#: the median of ten ignores up to three such samples (shorter windows: the fixed bounds).
MIN_NOISE_DIFFERENCES = 10


@dataclass(frozen=True)
class CalibrationSettings:
    """When a sample counts as standing, and how many are averaged.

    Attributes:
        samples: consecutive standing samples averaged before calibrating [1].
        max_activation: activation and excitation at most this [1].
        max_mtu_velocity: |dL_MT/dt| at most this [m/s].
        min_tendon_force: the tendon carries at least this [N].
        max_change: the calibrated l_Ts stays within this fraction of the nominal one [1].
        max_wait: samples the controller holds 0 N while waiting for the calibration; after them
            it assists with the uncalibrated model [1] (an uncalibrated NMPC may push while the
            person stands, and a moving body is no standing state: it would never calibrate).
        sample_sigmas: each sample of V_MT, a and e may exceed its bound by this many noise
            standard deviations [1] (module docstring; 4: a standing window of 20 samples is
            refused for noise with probability about 0.4 %).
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
        require_in_range("max_activation", self.max_activation, 0.0, 1.0, low_inclusive=True)
        require_in_range("max_mtu_velocity", self.max_mtu_velocity, 0.0, 10.0, "m/s",
                         low_inclusive=True)
        require_in_range("min_tendon_force", self.min_tendon_force, 0.0, 1e6, "N")
        require_in_range("max_change", self.max_change, 0.0, 0.9)
        require_in_range("sample_sigmas", self.sample_sigmas, 0.0, 100.0, low_inclusive=True)
        require_in_range("mean_sigmas", self.mean_sigmas, 0.0, 100.0, low_inclusive=True)
        require_in_range("body_weight_tolerance", self.body_weight_tolerance, 0.0, 10.0,
                         low_inclusive=True)


class StandingCalibration:
    """Online :func:`standing_tendon_slack_length`: the first window of ``samples`` consecutive
    samples that is a standing state (see :class:`CalibrationSettings` and the module
    docstring) is averaged and calibrates the model once.

    Attributes:
        calibrated: the calibrated inner model (None until then).
        tendon_slack_length: its l_Ts [m] (None until then).
        error: why a calibration was refused (the measurement was no standing state), else None.
        noise: the noise standard deviation of each measured channel [F_T N, L_MT m, V_MT m/s,
            a 1, e 1] in the standing window that calibrated (None until then).
        body_weight: the mean standing tendon force of that window [N], the weight the MTU
            carries (None until then; the calibrated model takes it beyond
            :attr:`CalibrationSettings.body_weight_tolerance`).
    """

    def __init__(self, settings: CalibrationSettings | None = None) -> None:
        self.settings = settings or CalibrationSettings()
        self.reset()

    def reset(self) -> None:
        self._window: list[tuple[float, ...]] = []
        self.waited = 0
        self.calibrated: HoppingParameters | None = None
        self.tendon_slack_length: float | None = None
        self.error: str | None = None
        self.noise: tuple[float, ...] | None = None
        self.body_weight: float | None = None

    def snapshot(self) -> dict:
        """Its progress (plain data, copies), for :meth:`restore`."""
        return {"window": [list(sample) for sample in self._window], "waited": self.waited,
                "calibrated": self.calibrated, "tendon_slack_length": self.tendon_slack_length,
                "error": self.error, "noise": None if self.noise is None else list(self.noise),
                "body_weight": self.body_weight}

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot`."""
        self._window = [tuple(float(v) for v in sample) for sample in state["window"]]
        self.waited = int(state["waited"])
        self.calibrated = state["calibrated"]
        self.tendon_slack_length = state["tendon_slack_length"]
        self.error = state["error"]
        self.noise = None if state["noise"] is None else tuple(state["noise"])
        self.body_weight = state["body_weight"]

    @property
    def done(self) -> bool:
        """Calibrated, refused, or waited longer than ``max_wait`` samples."""
        return (self.calibrated is not None or self.error is not None
                or self.waited >= self.settings.max_wait)

    def _standing(self, window: np.ndarray) -> tuple[bool, np.ndarray]:
        """Whether ``window`` (rows [F_T, L_MT, V_MT, a, e]) is a standing state, and the noise
        of each channel in it."""
        s = self.settings
        sigma = (noise_sigma(window) if len(window) - 2 >= MIN_NOISE_DIFFERENCES
                 else np.zeros(window.shape[1]))
        values = np.column_stack((np.abs(window[:, 2]), window[:, 3], window[:, 4]))
        bounds = np.array([s.max_mtu_velocity, s.max_activation, s.max_activation])
        spread = sigma[2:5]
        mean = np.abs(values.mean(axis=0)) if len(window) else np.zeros(3)
        standing = bool(np.all(values <= bounds + s.sample_sigmas * spread)
                        and np.all(mean <= bounds + s.mean_sigmas * spread
                                   / math.sqrt(len(window)))
                        and np.all(window[:, 0] >= s.min_tendon_force))
        return standing, sigma

    def update(self, measurement: Sequence[float] | np.ndarray,
               model: HoppingParameters) -> HoppingParameters | None:
        """A new sample [F_T, L_MT, V_MT, a, e]; returns the calibrated model on the sample that
        completes the calibration, else None."""
        if self.done:
            return None
        self.waited += 1
        s = self.settings
        sample = tuple(float(v) for v in measurement[:5])
        if not all(math.isfinite(v) for v in sample):
            self._window.clear()
            return None
        self._window = [*self._window[-(s.samples - 1):], sample] if s.samples > 1 else [sample]
        if len(self._window) < s.samples:
            return None
        window = np.array(self._window)
        standing, sigma = self._standing(window)
        if not standing:
            return None
        force, length = (float(x) for x in window[:, :2].mean(axis=0))
        try:
            slack = standing_tendon_slack_length(model, force, length, s.max_change)
        except ValueError as exc:
            self.error = str(exc)
            return None
        self.tendon_slack_length = slack
        self.body_weight = force
        weight = (force if abs(force - model.body_weight) > s.body_weight_tolerance
                  * model.body_weight else model.body_weight)
        # a standing window: the efficient estimate (zero where the robust one was zero)
        still = still_noise_sigma(window) if len(window) >= 3 else sigma
        self.noise = tuple(float(x) if r > 0.0 else 0.0 for x, r in zip(still, sigma, strict=True))
        self.calibrated = replace(model, body_weight=weight,
                                  muscle=model.muscle.with_(tendon_slack_length=slack))
        return self.calibrated


__all__ = ["MIN_NOISE_DIFFERENCES", "CalibrationSettings", "StandingCalibration",
           "standing_tendon_slack_length"]
