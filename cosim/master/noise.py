"""Sensor noise as a hook: white Gaussian noise on every measurement the controller receives.

:class:`MeasurementNoise` is a ``to_controller`` hook of both closed loops, the master's
(:meth:`cosim.master.CoSimulation.run`, values in ``system.to_controller`` order) and the Python
loop's (:func:`controller.nmpc.simulate_closed_loop`, values in
:data:`controller.nlp.formulation.MEASUREMENT_NAMES` order). The order the hook receives is given
by name (``names``); the noise itself does not depend on it: each call draws one standard normal
per signal of the scale table, in the table's order, so the same seed gives the same noise on a
signal in both hosts, whichever other signals a host passes.

sigma of a signal = ``fraction`` x its scale (:data:`SIGNAL_SCALES` by default).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, MutableSequence, Sequence

import numpy as np

from controller.nlp.formulation import MEASUREMENT_NAMES

#: The scale of each signal a controller can receive, in the order the noise is drawn: the range
#: (max - min) of the signal over the default scenario unassisted (the plant's defaults, hops 1
#: and 2 after the first onset: tendon force 1785 N, MTU length 0.0285 m, MTU velocity 0.722 m/s,
#: activation 0.794, excitation 1), rounded to two significant figures; the applied actuator force
#: (the force sensor's signal) by its default range [0, actuator_force_max] = 1000 N.
#: Units: N, m, m/s, 1, 1, N. At a fraction of 0.01 this is 18 N on the tendon force and 10 N on
#: the actuator force (field figures of exoskeleton force sensing are 5-40 N RMS).
SIGNAL_SCALES: Mapping[str, float] = {
    "tendon_force": 1800.0,
    "mtu_length": 0.029,
    "mtu_velocity": 0.72,
    "activation": 0.79,
    "excitation": 1.0,
    "applied_actuator_force": 1000.0,
}


def derived_seed(seed: int, key: str) -> int:
    """A seed for one case of a study, from the study's seed and the case's name: the same pair
    gives the same seed in every process (a Dask worker too), different cases different noise."""
    return zlib.crc32(f"{int(seed)}:{key}".encode())


class MeasurementNoise:
    """White Gaussian noise, sigma = ``fraction`` x the signal's scale, added to every value a
    ``to_controller`` hook receives (one draw per call: the hosts call once per sample).

    Args:
        fraction: sigma as a fraction of each signal's scale [1], finite and >= 0 (0: no noise).
        seed: seed of the noise generator (>= 0): the same seed gives the same noise.
        names: the signal of each position of the values list the hook receives
            (default :data:`MEASUREMENT_NAMES`, the Python loop; the master's is
            ``system.to_controller``). Every name needs a scale.
        scales: scale of each signal [its unit], in the order the noise is drawn (default
            :data:`SIGNAL_SCALES`).

    Raises:
        ValueError: a fraction or seed out of range, or a name without a scale (named).
    """

    def __init__(self, fraction: float, seed: int = 0, *, names: Sequence[str] = MEASUREMENT_NAMES,
                 scales: Mapping[str, float] = SIGNAL_SCALES) -> None:
        if not (isinstance(fraction, int | float) and math.isfinite(fraction) and fraction >= 0.0):
            raise ValueError(f"sensor noise fraction = {fraction!r} (allowed: finite, >= 0)")
        if int(seed) != seed or seed < 0:
            raise ValueError(f"noise seed = {seed!r} (allowed: a whole number >= 0)")
        for name, scale in scales.items():
            if not (math.isfinite(scale) and scale >= 0.0):
                raise ValueError(f"noise scale of {name} = {scale!r} (allowed: finite, >= 0)")
        missing = [n for n in names if n not in scales]
        if missing:
            raise ValueError(f"no noise scale for {', '.join(missing)} (known: "
                             f"{', '.join(scales)})")
        self.fraction = float(fraction)
        self.seed = int(seed)
        self.names = tuple(names)
        self.scales = dict(scales)
        self._sigma = self.fraction * np.array(list(self.scales.values()), dtype=float)
        drawn = list(self.scales)
        # (position in the values list, position in the draw) of every noisy value
        self._slots = [(i, drawn.index(n)) for i, n in enumerate(self.names)]
        self.reset()

    def reset(self) -> None:
        """Start the noise again from the seed (a new run with the same noise)."""
        self._rng = np.random.default_rng(self.seed)

    @property
    def sigma(self) -> dict[str, float]:
        """sigma of each signal the hook receives [its unit]."""
        return {n: float(self._sigma[j]) for n, (_, j) in zip(self.names, self._slots, strict=True)}

    def to_controller(self, _k: int, _t: float, values: MutableSequence[float]) -> None:
        """Add this sample's noise to ``values`` in place (a list or a numpy array, in
        ``names`` order)."""
        if self.fraction == 0.0:
            return
        draw = self._rng.normal(0.0, 1.0, len(self._sigma))
        sigma = self._sigma
        for i, j in self._slots:
            values[i] = float(values[i] + draw[j] * sigma[j])

    def summary(self) -> dict[str, object]:
        """What the noise was, for a run's summary: fraction, seed and sigma per signal."""
        return {"fraction": self.fraction, "seed": self.seed, "sigma": self.sigma}


__all__ = ["SIGNAL_SCALES", "MeasurementNoise", "derived_seed"]
