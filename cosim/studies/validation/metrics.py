"""Error measures of the study: RMSE normalised by the reference's peak force, with divergence.

A closed-form model that leaves its domain (the undamped baseline near zero activation) produces
NaN or inf. That is a result, not a crash: the comparison records the first time the model's force
stopped being finite (or physically bounded), the nRMSE over the finite part before it, and
reports the full-task nRMSE as inf.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Forces above this multiple of the reference's peak count as diverged (a finite blow-up).
DIVERGENCE_FACTOR = 1e3


@dataclass(frozen=True)
class Comparison:
    """A model's tendon force against a reference.

    Attributes:
        nrmse: RMSE / peak reference force over the whole task [1]; inf if the model diverged.
        nrmse_finite: the same over the samples before divergence [1] (= nrmse if it never
            diverged; NaN if it diverged at the first sample).
        diverged_at: time of the first non-finite or unbounded sample [s], None if none.
        finite_fraction: share of the task's duration before divergence [1].
        peak_reference: the normaliser, max |F_T| of the reference [N].
        rmse: absolute RMSE over the whole task [N] (inf if diverged).
    """

    nrmse: float
    nrmse_finite: float
    diverged_at: float | None
    finite_fraction: float
    peak_reference: float
    rmse: float

    @property
    def diverged(self) -> bool:
        return self.diverged_at is not None

    def as_dict(self) -> dict[str, float | None]:
        return {"nrmse": self.nrmse, "nrmse_finite": self.nrmse_finite,
                "diverged_at_s": self.diverged_at, "finite_fraction": self.finite_fraction,
                "peak_reference_N": self.peak_reference, "rmse_N": self.rmse}


def divergence_index(force: np.ndarray, bound: float) -> int | None:
    """Index of the first sample that is not finite or exceeds ``bound`` in magnitude, or None."""
    bad = ~np.isfinite(force) | (np.abs(np.nan_to_num(force, nan=0.0)) > bound)
    hits = np.flatnonzero(bad)
    return int(hits[0]) if hits.size else None


def compare(time: np.ndarray, model_force: np.ndarray, reference_force: np.ndarray) -> Comparison:
    """Compare tendon forces [N] sampled at ``time`` [s]; see :class:`Comparison`."""
    model_force = np.asarray(model_force, dtype=float)
    reference_force = np.asarray(reference_force, dtype=float)
    if model_force.shape != reference_force.shape or model_force.shape != np.shape(time):
        raise ValueError(f"compare: shapes differ (time {np.shape(time)}, model "
                         f"{model_force.shape}, reference {reference_force.shape})")
    if not np.all(np.isfinite(reference_force)):
        raise ValueError("compare: the reference force is not finite everywhere")
    peak = float(np.max(np.abs(reference_force)))
    if peak <= 0.0:
        raise ValueError("compare: the reference force is zero throughout (nothing to normalise by)")
    stop = divergence_index(model_force, DIVERGENCE_FACTOR * peak)
    n = model_force.size
    finite_part = slice(0, n if stop is None else stop)
    error = model_force[finite_part] - reference_force[finite_part]
    rmse_finite = float(np.sqrt(np.mean(error ** 2))) if error.size else math.nan
    if stop is None:
        return Comparison(rmse_finite / peak, rmse_finite / peak, None, 1.0, peak, rmse_finite)
    fraction = float((time[stop] - time[0]) / (time[-1] - time[0]))
    return Comparison(math.inf, rmse_finite / peak, float(time[stop]), fraction, peak, math.inf)
