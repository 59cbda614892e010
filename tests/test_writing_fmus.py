"""The user's own FMU of docs/writing-fmus.md (issue 15, item 16), taken from the page itself:
the example controller builds with the documented script, passes ``fmpy validate`` (a plain
PythonFMU slave does not: empty InitialUnknowns) and runs through
``python -m cosim run --controller`` as the page says."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy.validation import validate_fmu

from tests.fmu_factory import PROPORTIONAL_CONTROLLER, build_fmu

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "writing-fmus.md"
README = ROOT / "README.md"


def documented_block(first_line: str, text: str | None = None) -> str:
    """The fenced code block of the page whose first line is ``first_line``."""
    text = PAGE.read_text(encoding="utf-8") if text is None else text
    blocks = re.findall(r"```\w*\n(.*?)```", text, re.S)
    chosen = [b for b in blocks if b.splitlines()[0].startswith(first_line)]
    assert len(chosen) == 1, f"one block starting with {first_line!r} in {PAGE.name}"
    return chosen[0]


def run(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory) -> Path:
    """A folder with the page's two files, after the page's ``python build.py``."""
    folder = tmp_path_factory.mktemp("mine")
    (folder / "my_controller.py").write_text(documented_block("# my_controller.py"))
    (folder / "build.py").write_text(documented_block("# build.py"))
    done = run("build.py", cwd=folder)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().endswith("MyController.fmu")
    return folder


def test_the_documented_controller_validates(user_dir):
    fmu = user_dir / "build" / "fmus" / "MyController.fmu"
    assert validate_fmu(str(fmu)) == []
    done = run("-m", "fmpy", "validate", str(fmu), cwd=user_dir)
    assert done.returncode == 0 and "No problems found" in done.stdout, done.stdout + done.stderr


def test_a_plain_pythonfmu_slave_does_not(tmp_path):
    """Why the page needs the base class at all."""
    fmu = build_fmu(PROPORTIONAL_CONTROLLER, "PlainSlaveForValidation", tmp_path, gain=1.0,
                    setpoint=1400.0, limit=1000.0)
    problems = validate_fmu(str(fmu))
    assert problems and any("InitialUnknowns" in p for p in problems), problems


def test_the_documented_controller_runs_through_cosim_run(user_dir, fmu_dir):
    command = documented_block("python build.py")
    assert "python -m cosim run --controller build/fmus/MyController.fmu --out results/mine" in command
    done = run("-m", "cosim", "run", "--controller", "build/fmus/MyController.fmu", "--out",
               "results/mine", "--duration", "1.2", "--fmu-dir", str(fmu_dir), cwd=user_dir)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "note:" not in done.stderr, done.stderr      # nothing the user did not ask for
    summary = json.loads((user_dir / "results" / "mine" / "summary.json").read_text())
    assisted, unassisted = summary["assisted"], summary["unassisted"]
    assert assisted["peak_tendon_force_N"] < unassisted["peak_tendon_force_N"] - 100.0
    assert 0.0 <= assisted["min_actuator_force_N"] <= assisted["max_actuator_force_N"] <= 1000.0


def test_run_options_reach_the_parameters_of_our_names(user_dir, fmu_dir):
    """``--actuator-limit`` sets the controller's ``actuator_force_max``; an option no FMU has
    (``--solver``) is said in one note, because the user gave it."""
    done = run("-m", "cosim", "run", "--controller", "build/fmus/MyController.fmu", "--out",
               "results/limited", "--duration", "1.2", "--fmu-dir", str(fmu_dir),
               "--actuator-limit", "50", "--solver", "ipopt", cwd=user_dir)
    assert done.returncode == 0, done.stderr[-3000:]
    notes = [line for line in done.stderr.splitlines() if line.startswith("note:")]
    assert notes == ["note: no FMU has a parameter solver; the FMU's own value is used"], notes
    summary = json.loads((user_dir / "results" / "limited" / "summary.json").read_text())
    assert summary["assisted"]["max_actuator_force_N"] == pytest.approx(50.0)


def test_the_readme_leads_to_what_a_controller_needs():
    """The README sends a reader to this page, whose contract says what a controller needs."""
    assert "(docs/writing-fmus.md)" in README.read_text(encoding="utf-8")
    assert "only `actuator_force`" in PAGE.read_text(encoding="utf-8")
