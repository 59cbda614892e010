"""docs/impulse_study.py: the NMPC against the predictive PD on actuator impulse."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "docs" / "impulse_study.py"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("impulse_study", _PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_push_unloads_the_peak_most_some_20_ms_before_it(study):
    """Why the robust NMPC's cost is linear in the force: a newton second unloads the peak by
    its lead time's worth (the body's velocity change integrates into the MTU's stretch) until
    the stance's own dynamics turn it, so where it acts decides what it buys."""
    drops = dict(study.response())
    best = max(drops, key=drops.get)
    assert 15 <= best <= 30
    assert drops[2] < 0.2 * drops[best] and drops[5] < 0.5 * drops[best]
    assert drops[100] < 0.0          # a push in the previous flight raises the landing


def test_summary_counts_against_the_pd(study):
    def run(ratio, impulse):
        return {"worst_peak_ratio": ratio, "impulse_per_hop_Ns": impulse}

    where = {"plant": "p", "amplitude": 1.0, "frequency_Hz": 2.5}
    rows = [{**where, "predictive_pd": run(1.02, 10.0),
             "told_nominal": {"threshold": run(1.0, 11.0), "pd_peak": run(1.02, 9.0)}},
            {**where, "predictive_pd": run(0.99, 10.0),
             "told_nominal": {"threshold": run(1.0, 8.0), "pd_peak": run(1.0, 8.0)},
             "told_plant": {"threshold": run(1.0, 7.0), "pd_peak": run(1.0, 7.0)}},
            {**where, "predictive_pd": run(1.2, 10.0)}]
    totals = study.summary(rows)
    assert (totals["cases"], totals["pd_holds"]) == (3, 2)
    assert totals["told_nominal/threshold"]["more_impulse_than_pd"] == 1
    assert totals["told_nominal/threshold"]["impulse_over_pd_max"] == pytest.approx(1.1)
    assert totals["told_nominal/pd_peak"]["more_impulse_than_pd"] == 0
    assert totals["told_plant/threshold"]["cases"] == 1
    assert "| told_nominal/threshold | 2 | 2 | 1 | 0.95 | 1.10 |" in study.markdown(rows, totals)
