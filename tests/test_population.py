"""``python -m cosim population``: a tiny population end to end through the command, the
summary's schema, bad input, the distributions' ranges and resuming after a Ctrl-C."""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from controller.nmpc import simulate_closed_loop
from cosim import cli
from cosim.studies import figures
from cosim.studies.figures import RunRecord
from cosim.studies.population import command, subjects
from cosim.studies.population.run import COLUMNS, PopulationOptions, duration_of, pulses_of, subject_rows
from cosim.studies.population.subjects import draw_subject, draw_subjects

#: The issue's schema of summary.json, per controller.
CONTROLLER_KEYS = {"held", "harm", "held_share", "worst_ratio", "impulse_per_hop_Ns"}


def _rows(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Two subjects through the command, in a child process as a user runs it."""
    out = tmp_path_factory.mktemp("population")
    done = subprocess.run([sys.executable, "-m", "cosim", "population", "--quick", "--subjects",
                           "2", "--out", str(out)], capture_output=True, text=True, timeout=600)
    return out, done


def test_a_tiny_population_runs_end_to_end(tiny):
    out, done = tiny
    assert done.returncode == 0, done.stderr
    for name in ("subjects.csv", "summary.json", "report.md", "worst_ratio.png",
                 "held_share.png", "impulse.png"):
        assert (out / name).is_file(), name
    rows = _rows(out / "subjects.csv")
    assert list(rows[0]) == COLUMNS
    assert sorted((int(r["subject"]), r["controller"]) for r in rows) == sorted(
        (i, c) for i in range(2) for c in ("robust", "predictive_pd", "yardstick"))
    for r in rows:
        assert r["status"] == "ok", r["error"]
        assert r["commanded_within_bounds"] == "true"
        # the threshold is the fraction of the subject's own unassisted peak
        assert float(r["threshold_N"]) == pytest.approx(
            0.85 * float(r["unassisted_worst_peak_N"]), abs=0.05)
        assert float(r["worst_ratio"]) == pytest.approx(
            float(r["worst_peak_N"]) / float(r["threshold_N"]))
        assert (r["held"] == "true") == (float(r["worst_ratio"]) <= 1.03)
        assert (r["harm"] == "true") == (float(r["worst_peak_N"])
                                         > float(r["unassisted_worst_peak_N"]))
    taus = {float(r["yardstick_tau_s"]) for r in rows if r["controller"] == "yardstick"}
    assert taus <= {0.01, 0.02, 0.05}
    assert "robust" in (out / "report.md").read_text(encoding="utf-8")


def test_the_summary_has_the_issues_schema(tiny):
    out, _ = tiny
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["subjects"] == 2 and summary["threshold_fraction"] == 0.85
    assert set(summary["controllers"]) == {"robust", "predictive_pd", "yardstick"}
    rows = _rows(out / "subjects.csv")
    for name, c in summary["controllers"].items():
        assert CONTROLLER_KEYS <= set(c)
        assert set(c["worst_ratio"]) >= {"median", "p95", "max"}
        assert "median" in c["impulse_per_hop_Ns"]
        mine = [r for r in rows if r["controller"] == name]
        assert c["held"] == sum(r["held"] == "true" for r in mine)
        assert c["harm"] == sum(r["harm"] == "true" for r in mine)
        assert c["held_share"] == c["held"] / 2
        assert c["worst_ratio"]["max"] == pytest.approx(max(float(r["worst_ratio"]) for r in mine))


@pytest.mark.parametrize("arguments, message", [
    (["--subjects", "0"], "--subjects"),
    (["--sensor-noise", "-0.01"], "--sensor-noise"),
    (["--actuator-lag-max", "-1"], "--actuator-lag-max"),
    (["--threshold-fraction", "0"], "--threshold-fraction"),
    (["--no-such-option"], "unrecognized"),
    (["--subjects", "2", "--oracle", "3"], "--oracle 3"),
    (["--hops", "2"], "--hops"),
    (["--hops", "101"], "--hops"),
])
def test_bad_input_is_one_line_before_anything_runs(tmp_path, capsys, arguments, message):
    out = tmp_path / "never"
    try:
        code = cli.main(["population", *arguments, "--out", str(out)])
    except SystemExit as exc:          # argparse's one-line error
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1 and message in err, err
    assert not out.exists()


def test_the_distributions_stay_in_their_ranges():
    drawn = draw_subjects(400, seed=7, actuator_lag_max=0.03)
    mass = np.array([s.body_mass for s in drawn])
    force = np.array([s.max_isometric_force for s in drawn])
    assert mass.min() >= 50.0 and mass.max() <= 110.0
    assert 72.0 < mass.mean() < 84.0                     # N(78, 14) truncated
    low, high = subjects.TENDON_STRAIN
    for s in drawn:
        assert subjects.HEIGHT[2] <= s.height <= subjects.HEIGHT[3]
        assert subjects.PENNATION[2] <= s.pennation_angle <= subjects.PENNATION[3]
        assert low <= s.tendon_strain <= high
        assert math.exp(-0.4) <= s.optimal_fiber_length / 0.0543 <= math.exp(0.4) + 1e-3
        assert s.max_contraction_velocity == subjects.FIBER_TYPES[s.fiber_type]
        assert 2.0 <= s.hop_frequency <= 3.0 and 0.7 <= s.excitation_amplitude <= 1.0
        assert 0.0 <= s.actuator_lag <= 0.03
        assert s.tendon_slack_length == pytest.approx(0.303 * s.height / 1.68, rel=1e-3)
        assert s.body_weight == pytest.approx(9.81 * s.body_mass)
        volume = subjects.total_muscle_volume(s.body_mass, s.height) / \
            subjects.total_muscle_volume(75.337, 1.68)
        assert math.exp(-0.22) <= s.max_isometric_force / (5790.0 * volume) <= math.exp(0.22) + 1e-3
    # F0 is coupled to body mass, not drawn on its own
    assert np.corrcoef(mass, force)[0, 1] > 0.5
    assert {s.fiber_type for s in drawn} == set(subjects.FIBER_TYPES)
    # a subject is the same whatever the population's size
    assert draw_subjects(3, seed=7, actuator_lag_max=0.03)[2] == drawn[2]
    assert draw_subject(8, 2, 0.03) != drawn[2]


def test_field_conditions_reach_the_plant_and_the_oracle_skips_a_lag():
    options = PopulationOptions(subjects=1, hop_variability=True, sensor_noise=0.005,
                                actuator_lag_max=0.03, oracle=1, hops=3)
    subject = draw_subject(options.seed, 0, options.actuator_lag_max)
    assert subject.plant.actuator.time_constant == subject.actuator_lag > 0.0
    assert subject.told_model.actuator.time_constant == 0.0          # not told
    assert subject.told_model.muscle == subjects.NOMINAL
    pulses = pulses_of(subject, options)
    periods = {round(pulses.hop_onset(i + 1) - pulses.hop_onset(i), 6) for i in range(4)}
    assert len(periods) > 1                                           # irregular hops
    duration = duration_of(pulses, 3)
    assert duration > pulses.hop_onset(3)
    # the figures cut the hops where the pulse train starts them, irregular ones too
    record = RunRecord.of_trajectory(simulate_closed_loop(None, duration, subject.plant, pulses))
    starts = [record.time[w[0]] for w in figures.hops(record)]
    onsets = pulses.onsets(duration)
    assert len(starts) == 3 and len(onsets) == 4
    assert starts == pytest.approx([math.ceil(t / 1e-3 - 1e-9) * 1e-3 for t in onsets[:3]])
    rows = subject_rows(subject, options, ["predictive_pd", "oracle"])
    assert rows[0]["status"] == "ok" and rows[0]["noise_seed"] != ""
    assert rows[1]["status"] == "skipped" and "ideal actuator" in rows[1]["error"]


def test_a_ctrl_c_keeps_the_finished_subjects_and_the_same_command_resumes(tmp_path, capsys,
                                                                             monkeypatch):
    out = tmp_path / "resume"
    argv = ["population", "--quick", "--subjects", "2", "--out", str(out)]
    real = command.subject_rows
    calls = []

    def interrupted_at_the_second(subject, options, controllers):
        calls.append(subject.index)
        if subject.index == 1:
            raise KeyboardInterrupt
        return real(subject, options, controllers)

    monkeypatch.setattr(command, "subject_rows", interrupted_at_the_second)
    assert cli.main(argv) == 130
    assert "run the same command again to resume" in capsys.readouterr().err
    first = _rows(out / "subjects.csv")
    assert {r["subject"] for r in first} == {"0"} and len(first) == 3
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["complete"] is False and summary["subjects"] == 1

    def counted(subject, options, controllers):
        calls.append(subject.index)
        return real(subject, options, controllers)

    calls.clear()
    monkeypatch.setattr(command, "subject_rows", counted)
    assert cli.main(argv) == 0
    assert calls == [1]                                  # subject 0 is not run again
    rows = _rows(out / "subjects.csv")
    assert len(rows) == 6 and len({r["point_id"] for r in rows}) == 6
    assert rows[:3] == first
    # another population in the same folder is refused
    assert cli.main([*argv[:-2], "--seed", "1", "--out", str(out)]) == 1
    assert "another population" in capsys.readouterr().err


def test_hops_sets_the_hops_of_every_subject():
    parser = argparse.ArgumentParser()
    command.add_parser(parser.add_subparsers())
    default = command.options_of(parser.parse_args(["population"]))
    longer = command.options_of(parser.parse_args(["population", "--hops", "12"]))
    quick = command.options_of(parser.parse_args(["population", "--quick", "--hops", "9"]))
    assert (default.hops, longer.hops, quick.hops) == (6, 12, 9)
    assert quick.subjects == 24
    assert longer.digest != default.digest       # other rows: the same folder does not mix them
