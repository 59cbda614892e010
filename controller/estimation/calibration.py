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
``samples`` standing samples, once, before the controller has anything to do. Where the plant
differs from the inner model in other ways (F0, other curves), the calibrated l_Ts is the value
that makes the inner model's standing state the measured one.

:class:`controller.configurations.robust.EstimatingNmpc` runs it before the NMPC's first solve.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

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
    """

    samples: int = 20
    max_activation: float = 1e-3
    max_mtu_velocity: float = 1e-3
    min_tendon_force: float = 100.0
    max_change: float = 0.3
    max_wait: int = 200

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


class StandingCalibration:
    """Online :func:`standing_tendon_slack_length`: the first ``samples`` consecutive standing
    samples (see :class:`CalibrationSettings`) are averaged and calibrate the model once.

    Attributes:
        calibrated: the calibrated inner model (None until then).
        tendon_slack_length: its l_Ts [m] (None until then).
        error: why a calibration was refused (the measurement was no standing state), else None.
    """

    def __init__(self, settings: CalibrationSettings | None = None) -> None:
        self.settings = settings or CalibrationSettings()
        self.reset()

    def reset(self) -> None:
        self._window: list[tuple[float, float]] = []
        self.waited = 0
        self.calibrated: HoppingParameters | None = None
        self.tendon_slack_length: float | None = None
        self.error: str | None = None

    def snapshot(self) -> dict:
        """Its progress (plain data, copies), for :meth:`restore`."""
        return {"window": [list(sample) for sample in self._window], "waited": self.waited,
                "calibrated": self.calibrated, "tendon_slack_length": self.tendon_slack_length,
                "error": self.error}

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot`."""
        self._window = [(float(f), float(length)) for f, length in state["window"]]
        self.waited = int(state["waited"])
        self.calibrated = state["calibrated"]
        self.tendon_slack_length = state["tendon_slack_length"]
        self.error = state["error"]

    @property
    def done(self) -> bool:
        """Calibrated, refused, or waited longer than ``max_wait`` samples."""
        return (self.calibrated is not None or self.error is not None
                or self.waited >= self.settings.max_wait)

    def update(self, measurement: Sequence[float] | np.ndarray,
               model: HoppingParameters) -> HoppingParameters | None:
        """A new sample [F_T, L_MT, V_MT, a, e]; returns the calibrated model on the sample that
        completes the calibration, else None."""
        if self.done:
            return None
        self.waited += 1
        s = self.settings
        f_t, l_mt, v_mt, a, e = (float(v) for v in measurement)
        standing = (all(math.isfinite(v) for v in (f_t, l_mt, v_mt, a, e))
                    and abs(v_mt) <= s.max_mtu_velocity and a <= s.max_activation
                    and e <= s.max_activation and f_t >= s.min_tendon_force)
        if not standing:
            self._window.clear()
            return None
        self._window.append((f_t, l_mt))
        if len(self._window) < s.samples:
            return None
        force, length = (float(np.mean(x)) for x in zip(*self._window, strict=True))
        try:
            slack = standing_tendon_slack_length(model, force, length, s.max_change)
        except ValueError as exc:
            self.error = str(exc)
            return None
        self.tendon_slack_length = slack
        self.calibrated = replace(model, muscle=model.muscle.with_(tendon_slack_length=slack))
        return self.calibrated


__all__ = ["CalibrationSettings", "StandingCalibration", "standing_tendon_slack_length"]
