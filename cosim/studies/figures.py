"""The figures of one closed-loop run, one definition each, for every study.

Every study (``compare``, ``mismatch``, ``robustness``, ``sweep``, the library studies of
:mod:`cosim.studies.compare.library` and :mod:`cosim.studies.mismatch.library`, the docs
scripts) turns its run into a :class:`RunRecord` and reads the figures of :func:`run_figures`;
each study then writes them under its own JSON / CSV keys.

The definitions:

- **hops**: from one excitation pulse onset to the next (:func:`fmu_src.hopping.hop_windows`,
  the rising edges of the recorded excitation, not a fixed period); hop 0 starts from standing
  and is left out of every per-hop figure.
- **peak after hop 1**: the largest per-hop tendon-force peak of hops 1.. [N].
- **goal held**: that peak <= :data:`GOAL_TOLERANCE` x threshold.
- **saturated**: the force the actuator applied came within :data:`SATURATION_FRACTION` of the
  force it can really apply (``actuator_limit``) in the :data:`SATURATION_WINDOW` before the
  worst peak, over the samples with a controller step: it gave all it could.
- **harm**: the assisted peak after hop 1 above the unassisted one (assistance made it worse).
- **impulse per hop**: the integral of the applied force over each hop 1.. [N s].
- **time over threshold**: the samples of hops 1.. with the tendon force above the threshold,
  times the sample time [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fmu_src import hopping
from fmu_src.statistics import median_p99_max

#: The control goal: worst peak after hop 1 <= GOAL_TOLERANCE x threshold ("held").
GOAL_TOLERANCE = 1.03
#: The actuator counts as saturated at a peak if the applied force came within this fraction
#: of the force it can apply in the SATURATION_WINDOW [s] before the peak.
SATURATION_FRACTION = 0.98
SATURATION_WINDOW = 0.03


@dataclass
class RunRecord:
    """A sampled closed loop (or the plant alone), one row per sample; the last row has no
    command (no step follows it).

    Attributes:
        time: [s], equally spaced.
        tendon_force: [N].
        excitation: the plant's excitation [1] (its pulse onsets cut the hops).
        commanded_force: the controller's output [N] (0 where none).
        applied_force: the force the actuator applied on the MTU at each sample [N].
        mtu_velocity: [m/s] (the actuator's power into the body is ``-applied x velocity``).
        threshold: the tendon-force threshold [N].
        actuator_force_max: the limit the controller is given, u_max [N].
        actuator_limit: the force the actuator can really apply [N] (None: u_max).
        stepped: samples with a controller step (None: where ``status`` >= 0, else every
            sample but the last).
        solve_time: solve time per sample [s] (0 where none; None: no solve times).
        status: the controller's StepStatus per sample (-1: no step; None: not recorded).
        measured: what the controller received, (samples, 5) in the order of
            ``controller.nlp.formulation.MEASUREMENT_NAMES`` (None: the plant's outputs).
        stats: the controller's counters.
        wall_time: wall time of the run [s].
    """

    time: np.ndarray
    tendon_force: np.ndarray
    excitation: np.ndarray
    commanded_force: np.ndarray
    applied_force: np.ndarray
    mtu_velocity: np.ndarray
    threshold: float = math.nan
    actuator_force_max: float = math.nan
    actuator_limit: float | None = None
    stepped: np.ndarray | None = None
    solve_time: np.ndarray | None = None
    status: np.ndarray | None = None
    measured: np.ndarray | None = None
    stats: dict[str, int] = field(default_factory=dict)
    wall_time: float = 0.0

    def __post_init__(self) -> None:
        if self.stepped is None and self.status is not None:
            self.stepped = np.asarray(self.status) >= 0
        elif self.stepped is None:
            self.stepped = np.ones(np.asarray(self.time).size, dtype=bool)
            self.stepped[-1:] = False

    @property
    def sample_time(self) -> float:
        """[s]"""
        return float(self.time[1] - self.time[0]) if len(self.time) > 1 else math.nan

    @property
    def real_limit(self) -> float:
        """The force the actuator can really apply [N]."""
        return self.actuator_force_max if self.actuator_limit is None else self.actuator_limit

    @classmethod
    def of_trajectory(cls, trajectory: hopping.Trajectory, **task) -> RunRecord:
        """The record of a plant-library run (:func:`fmu_src.hopping.simulate_rk4`)."""
        return cls(trajectory.time, trajectory.tendon_force, trajectory.excitation,
                   trajectory.actuator_force, trajectory.applied_actuator_force,
                   trajectory.mtu_velocity, **task)


def hops(record: RunRecord) -> list[np.ndarray]:
    """Sample indices of each complete hop (hop 0 first, :func:`fmu_src.hopping.hop_windows`)."""
    return hopping.hop_windows(record.excitation)


def hop_peaks(record: RunRecord) -> tuple[np.ndarray, np.ndarray]:
    """(peak tendon force of each complete hop [N], the sample index of each peak)."""
    index = hopping.hop_peak_indices(record.tendon_force, record.excitation)
    return np.asarray(record.tendon_force, dtype=float)[index], index


def peak_after_first_hop(record: RunRecord) -> float:
    """The largest per-hop peak of hops 1.. [N]; NaN without a second complete hop."""
    return hopping.peak_after_first_hop(record.tendon_force, record.excitation)


def goal_holds(worst_peak: float, threshold: float) -> bool:
    """The control goal: ``worst_peak`` <= :data:`GOAL_TOLERANCE` x ``threshold``."""
    return bool(worst_peak <= GOAL_TOLERANCE * threshold)


def harm(assisted_worst_peak: float, unassisted_worst_peak: float) -> bool:
    """Assistance made it worse: the assisted peak after hop 1 above the unassisted one."""
    return bool(assisted_worst_peak > unassisted_worst_peak)


def saturated_before(record: RunRecord, peak_index: int) -> bool:
    """The applied force came within :data:`SATURATION_FRACTION` of the actuator's real limit
    in the :data:`SATURATION_WINDOW` before the sample ``peak_index`` (controller steps only); a
    limit of 0 is always saturated."""
    limit = record.real_limit
    if not limit > 0:
        return True
    t = record.time
    window = (t >= t[peak_index] - SATURATION_WINDOW) & (t <= t[peak_index]) & record.stepped
    return bool(np.any(record.applied_force[window] >= SATURATION_FRACTION * limit))


def impulse_per_hop(record: RunRecord) -> list[float]:
    """The integral of the applied force over each hop 1.. [N s]."""
    dt = record.sample_time
    return [float(record.applied_force[w].sum() * dt) for w in hops(record)[1:]]


def time_over_threshold(record: RunRecord) -> float:
    """Time the tendon force spent above the threshold in hops 1.. [s]."""
    later = hops(record)[1:]
    if not later:
        return 0.0
    after = np.concatenate(later)
    return float(np.count_nonzero(record.tendon_force[after] > record.threshold)
                 * record.sample_time)


def work_per_hop(record: RunRecord) -> tuple[list[float], list[float]]:
    """(positive, negative) work of the applied force on the body in each hop 1.. [J]: the
    power ``-applied x MTU velocity`` integrated where it is positive and where negative."""
    dt = record.sample_time
    power = -record.applied_force * record.mtu_velocity
    later = hops(record)[1:]
    return ([float(np.clip(power[w], 0.0, None).sum() * dt) for w in later],
            [float(np.clip(power[w], None, 0.0).sum() * dt) for w in later])


def solve_time_us(record: RunRecord) -> dict[str, float]:
    """Median, p99 and max of the solve times of the steps that solved [us] (NaN without)."""
    if record.solve_time is None:
        return median_p99_max([])
    seconds = np.asarray(record.solve_time)
    return median_p99_max(seconds[record.stepped & (seconds > 0)], 1e6)


@dataclass(frozen=True)
class RunFigures:
    """The figures of one run (see the module's definitions; forces [N], times [s], impulse
    [N s], work [J]).

    Attributes:
        hop_peaks: peak of each complete hop (hop 0 first).
        worst_hop: the hop (1..) of the worst peak after hop 1; worst_peak: that peak;
            worst_index: its sample.
        worst_peak_ratio: worst_peak / threshold.
        goal_holds, saturated, harm (None without an unassisted reference).
        unassisted_worst_peak: the reference's peak after hop 1 (NaN without).
        time_over_threshold, impulse_per_hop, positive_work_per_hop, negative_work_per_hop:
            per hop 1.. .
        commanded_min, commanded_max: over the controller steps (0 without any);
            commanded_within_bounds: every command finite and in [0, u_max].
        applied_min, applied_max: over the controller steps; applied_max_after_first_hop: over
            hops 1.. .
        impulse: the integral of the applied force over the controller steps.
        solve_time_us: median / p99 / max of the solve times.
    """

    hop_peaks: tuple[float, ...]
    worst_hop: int
    worst_peak: float
    worst_index: int
    worst_peak_ratio: float
    goal_holds: bool
    saturated: bool
    harm: bool | None
    unassisted_worst_peak: float
    time_over_threshold: float
    impulse_per_hop: tuple[float, ...]
    positive_work_per_hop: tuple[float, ...]
    negative_work_per_hop: tuple[float, ...]
    commanded_min: float
    commanded_max: float
    commanded_within_bounds: bool
    applied_min: float
    applied_max: float
    applied_max_after_first_hop: float
    impulse: float
    solve_time_us: dict[str, float]

    @property
    def verdict(self) -> str:
        """"holds", or why not: the actuator saturated before the peak, or not."""
        if self.goal_holds:
            return "holds"
        return ("cannot hold: actuator saturated before the peak" if self.saturated
                else "missed (actuator not saturated)")

    def entry(self, record: RunRecord) -> dict[str, Any]:
        """The figures every study writes for a run (its JSON keys, units in the names), with
        the run's controller statistics and wall time; a study adds its own keys."""
        return {
            "hop_peaks_N": [round(p, 3) for p in self.hop_peaks],
            "worst_peak_N": self.worst_peak,
            "worst_peak_ratio": self.worst_peak_ratio,
            "time_over_threshold_s": self.time_over_threshold,
            "commanded_force_max_N": self.commanded_max,
            "applied_force_max_N": self.applied_max_after_first_hop,
            "impulse_per_hop_Ns": float(np.mean(self.impulse_per_hop)),
            "impulse_per_hop_max_Ns": float(np.max(self.impulse_per_hop)),
            "positive_work_per_hop_J": float(np.mean(self.positive_work_per_hop)),
            "negative_work_per_hop_J": float(np.mean(self.negative_work_per_hop)),
            "saturated_before_worst_peak": self.saturated,
            "commanded_within_bounds": self.commanded_within_bounds,
            "goal_holds": self.goal_holds,
            "verdict": self.verdict,
            "solve_time_us": self.solve_time_us,
            "controller_stats": record.stats,
            "wall_time_s": record.wall_time,
        }


def run_figures(record: RunRecord, unassisted: RunRecord | float | None = None) -> RunFigures:
    """The figures of ``record``; ``unassisted``: the plant alone (its record, or its peak
    after hop 1 [N]) for the harm. Needs two complete hops (a ValueError otherwise)."""
    peaks, index = hop_peaks(record)
    if peaks.size < 2:
        raise ValueError(f"the run has {peaks.size} complete hop(s): the figures need 2 "
                         "(hop 0 starts from standing)")
    worst_hop = 1 + int(np.argmax(peaks[1:]))
    worst = float(peaks[worst_hop])
    if isinstance(unassisted, RunRecord):
        unassisted = peak_after_first_hop(unassisted)
    reference = math.nan if unassisted is None else float(unassisted)
    steps = record.stepped
    commanded, applied = record.commanded_force[steps], record.applied_force[steps]
    u_max = record.actuator_force_max
    within = bool(commanded.size == 0 or (np.all(np.isfinite(commanded))
                                          and commanded.min() >= 0.0 and commanded.max() <= u_max))
    later = hops(record)[1:]
    positive, negative = work_per_hop(record)
    return RunFigures(
        hop_peaks=tuple(float(p) for p in peaks),
        worst_hop=worst_hop, worst_peak=worst, worst_index=int(index[worst_hop]),
        worst_peak_ratio=worst / record.threshold,
        goal_holds=goal_holds(worst, record.threshold),
        saturated=saturated_before(record, int(index[worst_hop])),
        harm=None if unassisted is None else harm(worst, reference),
        unassisted_worst_peak=reference,
        time_over_threshold=time_over_threshold(record),
        impulse_per_hop=tuple(impulse_per_hop(record)),
        positive_work_per_hop=tuple(positive), negative_work_per_hop=tuple(negative),
        commanded_min=float(commanded.min()) if commanded.size else 0.0,
        commanded_max=float(commanded.max()) if commanded.size else 0.0,
        commanded_within_bounds=within,
        applied_min=float(applied.min()) if applied.size else 0.0,
        applied_max=float(applied.max()) if applied.size else 0.0,
        applied_max_after_first_hop=float(record.applied_force[np.concatenate(later)].max()),
        impulse=float(applied.sum() * record.sample_time),
        solve_time_us=solve_time_us(record))


def controller_summary(name: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One controller's row of a study's summary over its run entries
    (:meth:`RunFigures.entry`): runs, goal held, saturated and other misses, harm, worst and
    median ratio, mean impulse per hop, median and worst p99 of the solve-time medians (NaN
    where no run has one)."""
    ratios = [r["worst_peak_ratio"] for r in runs]
    medians = [r["solve_time_us"]["median"] for r in runs
               if math.isfinite(r["solve_time_us"]["median"])]
    p99 = [r["solve_time_us"]["p99"] for r in runs if math.isfinite(r["solve_time_us"]["p99"])]
    return {
        "controller": name, "cases": len(runs),
        "holds": sum(r["goal_holds"] for r in runs),
        "saturated": sum((not r["goal_holds"]) and r["saturated_before_worst_peak"] for r in runs),
        "missed": sum((not r["goal_holds"]) and not r["saturated_before_worst_peak"] for r in runs),
        "harm": sum(bool(r.get("harm")) for r in runs),
        "worst_ratio": max(ratios, default=math.nan),
        "median_ratio": float(np.median(ratios)) if ratios else math.nan,
        "impulse_per_hop_Ns": (float(np.mean([r["impulse_per_hop_Ns"] for r in runs]))
                               if runs else math.nan),
        "solve_median_us": float(np.median(medians)) if medians else math.nan,
        "solve_p99_us": float(np.max(p99)) if p99 else math.nan}


__all__ = ["GOAL_TOLERANCE", "SATURATION_FRACTION", "SATURATION_WINDOW", "RunFigures", "RunRecord",
           "controller_summary", "goal_holds", "harm", "hop_peaks", "hops", "impulse_per_hop",
           "peak_after_first_hop", "run_figures", "saturated_before", "solve_time_us",
           "time_over_threshold", "work_per_hop"]
