"""``python -m cosim sweep`` refuses what ``run`` refuses and what nobody meant: grid values
outside the FMUs' declared min/max and grids of more points than ``--max-points``, before any
point runs; ``sweep.json`` describes every grid whose rows are in the table; the one-parameter
summary plot shows its whole title."""

from __future__ import annotations

import json
import subprocess
import sys

import matplotlib
import pytest

from cosim.cli import main as cli_main

matplotlib.use("Agg")


def main(argv: list[str]) -> int:
    try:
        return cli_main(["sweep", *argv])
    except SystemExit as exc:
        return int(exc.code)


@pytest.fixture(scope="module")
def fmus(plant_fmu, controller_fmu) -> list[str]:
    """The options that name the run's plant and NMPC (tests/conftest.py)."""
    return ["--plant", str(plant_fmu), "--controller", str(controller_fmu)]


@pytest.mark.parametrize(("spec", "name", "allowed"), [
    ("threshold=-5", "force_threshold = -5.0", "the min/max of TendonForceNmpc.fmu"),
    ("threshold=1500,-5", "force_threshold = -5.0", "TendonForceNmpc.fmu"),
    ("duty_cycle=0:0.5:3", "duty_cycle = 0.0", "the min/max of MtuLegPlant.fmu"),
    ("body_weight=700,-1", "body_weight = -1.0", "MtuLegPlant.fmu"),
    ("horizon_steps=0,15", "horizon_steps = 0", "TendonForceNmpc.fmu")])
def test_grid_values_outside_the_fmus_declared_range_are_refused_before_starting(
        fmus, tmp_path, capsys, spec, name, allowed):
    code = main(["--grid", spec, *fmus, "--duration", "0.2", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: --grid "), err
    assert f"{name} is out of range (allowed: [" in err and allowed in err, err
    assert not (tmp_path / "sweep.csv").exists()     # no point ran


def test_a_grid_larger_than_the_limit_says_how_many_and_starts_nothing(fmus, tmp_path):
    # in a subprocess with a timeout: a sweep that starts 100,000 points must not hang the suite
    done = subprocess.run([sys.executable, "-m", "cosim", "sweep", "--grid",
                           "threshold=1200:1800:100000", *fmus, "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr[-2000:]
    assert done.stderr.strip() == (
        "error: the grid has 100000 points, 100000 of them to run: more than --max-points 2000; "
        "give --max-points 100000 to run them")
    assert not (tmp_path / "sweep.csv").exists()


def test_the_limit_counts_the_points_still_to_run(fmus, tmp_path, capsys):
    assert main(["--grid", "threshold=1200:1800:3", "--max-points", "2", *fmus,
                 "--out", str(tmp_path)]) == 2
    assert "the grid has 3 points, 3 of them to run: more than --max-points 2" in \
        capsys.readouterr().err


def test_sweep_json_describes_every_grid_in_the_table(fmus, tmp_path, capsys):
    common = [*fmus, "--duration", "0.2", "--workers", "1", "--out", str(tmp_path), "--quiet"]
    assert main(["--grid", "threshold=1400,1500", *common]) == 0
    assert main(["--grid", "threshold=1600", *common]) == 0
    meta = json.loads((tmp_path / "sweep.json").read_text())
    assert [run["grid"][0] for run in meta["runs"]] == ["threshold=1400,1500", "threshold=1600"]
    assert [run["points"] for run in meta["runs"]] == [2, 1]
    assert meta["grid"][0] == "threshold=1600" and meta["table_rows"] == 3
    assert all(run["interrupted"] is False for run in meta["runs"])
    assert (tmp_path / "sweep.csv").read_text().count("\n") == 4
    # the same grid again runs nothing: its rates do not exist, and sweep.json stays JSON
    assert main(["--grid", "threshold=1600", *common]) == 0

    def refuse(constant: str):
        raise ValueError(f"sweep.json holds {constant}")
    meta = json.loads((tmp_path / "sweep.json").read_text(), parse_constant=refuse)
    assert meta["skipped"] == 1 and meta["runs_per_minute"] is None and len(meta["runs"]) == 3


def _beyond_the_edges(fig) -> list[float]:
    """How far [inches] what the figure draws (titles, labels, axes) reaches beyond each of its
    edges (left, bottom, right, top): all <= 0 when nothing is cut off."""
    fig.canvas.draw()
    drawn = fig.get_tightbbox(fig.canvas.get_renderer())    # inches, drawn artists only
    width, height = fig.get_size_inches()
    return [-drawn.x0, -drawn.y0, drawn.x1 - width, drawn.y1 - height]


@pytest.mark.parametrize("columns", [["threshold"], ["tendon_slack_length"],
                                     ["threshold", "hop_frequency"]])
def test_the_summary_plot_shows_every_title_whole(tmp_path, monkeypatch, columns):
    from matplotlib.figure import Figure

    from cosim.studies.sweep.grid import Axis
    from cosim.studies.sweep.plot import plot_summary

    axes = [Axis(c, c, (1.0, 2.0, 3.0), f"{c}=1:3:3") for c in columns]
    rows = []
    for i, value in enumerate((1.0, 2.0, 3.0)):
        row = {"status": "ok", "threshold": "1500.0", "unassisted_peak_tendon_force_N": "1880",
               "assisted_peak_tendon_force_N": str(1500 - i), "actuator_positive_work_J": "2.0",
               "actuator_negative_work_J": "-1.0"}
        row.update({c: repr(value) for c in columns})
        rows.append(row)
    beyond: list[list[float]] = []
    save = Figure.savefig

    def checked(fig, *args, **kwargs):
        beyond.append(_beyond_the_edges(fig))
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", checked)
    assert plot_summary(rows, axes, tmp_path / "summary.png")
    assert len(beyond) == 1 and max(beyond[0]) <= 0.01, beyond
