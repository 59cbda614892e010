"""The one figures module of the studies (cosim.studies.figures): each definition on a known
record whose hops are irregular (the hop period varies from hop to hop)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.studies import figures
from cosim.studies.figures import GOAL_TOLERANCE, RunRecord, run_figures

#: Pulse onsets [samples of 1 ms]: periods 370, 430, 350 ms.
ONSETS = (50, 420, 850, 1200)
PEAKS = (1700.0, 1520.0, 1540.0)      # hop 0 (from standing) is the highest


def _record(applied: float = 100.0, commanded: float = 100.0, limit: float | None = None,
            peaks: tuple[float, ...] = PEAKS) -> RunRecord:
    """600 N with a 21-sample triangle of the given height 100 ms into each hop, a constant
    applied force, MTU velocity -0.1 m/s (10 W into the body at 100 N)."""
    n = ONSETS[-1] + 1
    excitation = np.zeros(n)
    force = np.full(n, 600.0)
    for start in ONSETS:
        excitation[start:start + 40] = 1.0
    for start, peak in zip(ONSETS, peaks, strict=False):
        for j in range(-10, 11):
            force[start + 100 + j] = peak - (peak - 600.0) * abs(j) / 10
    t = np.arange(n) * 1e-3
    return RunRecord(t, force, excitation, np.full(n, commanded), np.full(n, applied),
                     np.full(n, -0.1), threshold=1500.0, actuator_force_max=1000.0,
                     actuator_limit=limit, solve_time=np.full(n, 2e-4))


def test_hops_follow_the_pulse_onsets():
    record = _record()
    assert [(int(w[0]), int(w[-1]) + 1) for w in figures.hops(record)] == list(
        zip(ONSETS[:-1], ONSETS[1:], strict=True))
    peaks, index = figures.hop_peaks(record)
    assert peaks.tolist() == list(PEAKS) and index.tolist() == [s + 100 for s in ONSETS[:-1]]


def test_figures_of_a_known_record():
    f = run_figures(_record(), 1530.0)
    assert f.worst_hop == 2 and f.worst_peak == 1540.0 and f.worst_index == ONSETS[2] + 100
    assert f.worst_peak_ratio == pytest.approx(1540.0 / 1500.0)
    assert f.goal_holds and 1540.0 <= GOAL_TOLERANCE * 1500.0
    assert f.harm is True and f.unassisted_worst_peak == 1530.0
    assert run_figures(_record(), 1540.0).harm is False            # equal is no harm
    # per hop 1..: the applied force over each hop's own length (430 and 350 ms)
    assert f.impulse_per_hop == pytest.approx((100.0 * 0.430, 100.0 * 0.350))
    assert f.positive_work_per_hop == pytest.approx((10.0 * 0.430, 10.0 * 0.350))
    assert f.negative_work_per_hop == (0.0, 0.0)
    over = sum(1 for peak in PEAKS[1:] for j in range(-10, 11)
               if peak - (peak - 600.0) * abs(j) / 10 > 1500.0)
    assert f.time_over_threshold == pytest.approx(over * 1e-3)     # hop 0's excess left out
    assert f.solve_time_us["median"] == pytest.approx(200.0)
    assert f.commanded_within_bounds and not f.saturated and f.verdict == "holds"


def test_saturation_is_the_applied_force_at_the_real_limit():
    assert not run_figures(_record(applied=100.0, commanded=1000.0)).saturated   # only commanded
    assert run_figures(_record(applied=980.0)).saturated                         # 0.98 u_max
    assert not run_figures(_record(applied=970.0)).saturated
    assert run_figures(_record(applied=294.0, limit=300.0)).saturated           # a weaker actuator
    f = run_figures(_record(applied=990.0, peaks=(1700.0, 1600.0, 1560.0)))
    assert not f.goal_holds and f.verdict.startswith("cannot hold")


def test_a_run_without_two_hops_has_no_figures():
    record = _record()
    record.excitation[ONSETS[2]:] = 0.0                # onsets 50 and 420 only: one hop
    with pytest.raises(ValueError, match="complete hop"):
        run_figures(record)
    assert np.isnan(figures.peak_after_first_hop(record))
