"""``--sensor-noise FRACTION [--noise-seed N]`` on ``python -m cosim run``, ``compare`` and
``mismatch`` (issue 26, item 3): the noise reaches the controller FMU through the master's hook,
the same seed gives the same run, the summary and the study JSON record it, and a bad value is
one line before anything runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.defaults import CONTROLLER_FMU
from cosim.master.noise import SIGNAL_SCALES
from cosim.studies.cases.command import with_sensor_noise
from cosim.studies.cases.runner import ControllerSpec, Loops, Scenario, run_group
from fmu_src.activation import PulseTrain


def cosim(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *args], cwd=cwd, text=True,
                          capture_output=True, timeout=600)


@pytest.mark.parametrize("command", ["run", "compare", "mismatch"])
@pytest.mark.parametrize(("args", "message"), [
    (["--sensor-noise", "-0.01"], "--sensor-noise: -0.01 is out of range"),
    (["--sensor-noise", "nan"], "--sensor-noise: nan is out of range"),
    (["--sensor-noise", "inf"], "--sensor-noise: inf is out of range"),
    (["--noise-seed", "-1"], "--noise-seed: -1 is out of range"),
    (["--sensor-noise", "0.01", "--noise-sed", "2"], "unrecognized arguments: --noise-sed"),
])
def test_bad_noise_is_one_line_before_anything_runs(tmp_path, command, args, message):
    out = tmp_path / "out"
    done = cosim(command, "--out", str(out), *args, cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert not out.exists()


def test_run_without_a_controller_refuses_noise(tmp_path):
    done = cosim("run", "--controller", "none", "--sensor-noise", "0.01", "--out",
                 str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == 1 and "there is no controller" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def _run(fmu_dir: Path, out: Path, *args: str) -> tuple[dict, dict[str, np.ndarray]]:
    done = cosim("run", "--quiet", "--duration", "1", "--deadline", "0", "--fmu-dir",
                 str(fmu_dir), "--out", str(out), *args, cwd=out.parent)
    assert done.returncode == 0, done.stderr
    data = np.genfromtxt(out / "result.csv", delimiter=",", names=True)
    return json.loads((out / "summary.json").read_text()), data


def test_run_applies_and_records_the_noise(fmu_dir, tmp_path):
    _, clean = _run(fmu_dir, tmp_path / "clean")
    summary, noisy = _run(fmu_dir, tmp_path / "noisy", "--sensor-noise", "0.01",
                          "--noise-seed", "4")
    _, again = _run(fmu_dir, tmp_path / "again", "--sensor-noise", "0.01", "--noise-seed", "4")
    _, other = _run(fmu_dir, tmp_path / "other", "--sensor-noise", "0.01", "--noise-seed", "5")
    noise = summary["sensor_noise"]
    assert noise["fraction"] == 0.01 and noise["seed"] == 4
    # every controller input is noisy, the force sensor too
    assert noise["sigma"] == pytest.approx({n: 0.01 * s for n, s in SIGNAL_SCALES.items()})
    # the controller saw other inputs: its commands differ; the plant's outputs are the truth
    assert not np.array_equal(clean["actuator_force"], noisy["actuator_force"])
    np.testing.assert_array_equal(noisy["actuator_force"], again["actuator_force"])
    assert not np.array_equal(noisy["actuator_force"], other["actuator_force"])
    assert 0.0 <= noisy["actuator_force"].min() and noisy["actuator_force"].max() <= 1000.0
    assert summary["assisted"]["peak_tendon_force_N"] <= 1.03 * 1500.0


def test_a_case_gets_the_noise_and_records_it(fmu_dir):
    robust = ControllerSpec("robust", CONTROLLER_FMU, (("configuration", "robust"),),
                            actuator_aware=True)
    clean = Scenario("case", pulses=PulseTrain(), hops=2)
    [noisy] = with_sensor_noise([[clean]], 0.01, 7)[0]
    assert noisy.sensor_noise == 0.01 and noisy.noise_seed not in (0, 7)
    loops = Loops(fmu_dir)
    try:
        a, b, c = (run_group([s], [robust], loops)[0] for s in (clean, noisy, noisy))
    finally:
        loops.close()
    assert b["sensor_noise"] == {"fraction": 0.01, "seed": noisy.noise_seed}
    assert a["sensor_noise"]["fraction"] == 0.0
    peaks = [e["controllers"]["robust"]["hop_peaks_N"] for e in (a, b, c)]
    assert peaks[0] != peaks[1] and peaks[1] == peaks[2]


def test_a_groups_cases_share_the_seed_and_groups_differ():
    groups = [[Scenario("a, known"), Scenario("a, unknown")], [Scenario("b")]]
    noisy = with_sensor_noise(groups, 0.005, 1)
    assert noisy[0][0].noise_seed == noisy[0][1].noise_seed != noisy[1][0].noise_seed
    assert with_sensor_noise(groups, 0.0, 1) is groups
    with pytest.raises(ValueError, match="fraction"):
        Scenario("bad", sensor_noise=-0.1)
