"""Bad input everywhere: every parameter and input of both PythonFMU FMUs at NaN, inf, -inf,
negative, zero and huge values, wrong step sizes, calls out of the FMI sequence, and every option
of ``python -m cosim run`` with a bad value.

FMU probes run in one subprocess per group, so that a crash shows as a signal exit code instead
of taking pytest down. Each probe records whether the FMU refused (an FMI error status) and the
log lines it wrote. The rule checked: a bad value is refused with a non-OK status *and* a log line
naming it, or, where the value is legal (a zero damping, a negative actuator force), accepted
with finite outputs; the process never crashes, and the FMU goes on working afterwards.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.fmu_stepping import SteppedFmu

ROOT = Path(__file__).resolve().parents[1]
BAD_REALS = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "negative": -1.0, "zero": 0.0,
             "huge": 1e300}
BAD_INTEGERS = {"negative": -1, "zero": 0, "huge": 2**31 - 1}
BAD_STRINGS = {"empty": "", "unknown": "no-such-choice", "non-ascii": "\u00e9\u00e8"}
STEP_SIZES = {"zero": 0.0, "negative": -1e-3, "nan": math.nan, "inf": math.inf, "huge": 1e300}
#: Parameters whose value 0 / negative / huge is legal and used (accepted, then must step finely).
#: Everything else must refuse every bad value.
PLANT_LEGAL = {("excitation_amplitude", "zero"), ("excitation_onset", "zero"),
               ("pennation_angle", "zero"), ("actuator_time_constant", "zero"),
               ("actuator_delay", "zero")}   # 0 s: an ideal actuator
CONTROLLER_LEGAL = {("weight_u", "zero"), ("weight_du", "zero"), ("weight_force", "zero"),
                    ("slack_weight_linear", "zero"),
                    ("actuator_force_max", "zero"), ("solve_deadline", "zero"),
                    ("input_delay_steps", "zero"), ("pennation_angle", "zero"),
                    ("actuator_time_constant", "zero"), ("actuator_delay", "zero"),
                    ("actuator_force_rate_limit", "zero")}   # 0 N/s: no rate limit
#: Known validation gaps of the model library, found by these probes and listed here so that a
#: fix shows up: refused, but the log line names no variable (KNOWN_UNNAMED), or accepted
#: (KNOWN_ACCEPTED). Both are empty since the muscle parameters got upper bounds and the damping
#: a strictly positive lower bound (damping = 0 divided by zero in the standing state).
KNOWN_UNNAMED: set[tuple[str, str]] = set()
KNOWN_ACCEPTED: set[tuple[str, str]] = set()
#: Inputs whose bad finite values are physically meaningful (accepted, outputs finite).
PLANT_INPUT_LEGAL = {("actuator_force", "negative"), ("actuator_force", "zero"),
                     ("excitation_input", "zero")}
#: Known gap: the plant accepts any finite actuator force; 1e300 N moves the body by about
#: 1e294 m in one step (finite outputs; the next step is refused as non-finite).
KNOWN_INPUT_ACCEPTED = {("actuator_force", "huge")}


# ------------------------------------------------------------------------------------------------
# The child process: runs one group of probes and prints one JSON document
# ------------------------------------------------------------------------------------------------

_PROBES = itertools.count(1)


def _new(fmu_path: str) -> SteppedFmu:
    """A fresh instance of the FMU (one extraction per process), logging on."""
    return SteppedFmu(fmu_path, f"probe{next(_PROBES)}")


def _outputs(fmu: SteppedFmu) -> list[float]:
    return fmu.get(*[v.name for v in fmu.model_description.modelVariables
                     if v.causality == "output"])


def _attempt(fmu: SteppedFmu, action) -> dict[str, Any]:
    """Run ``action``; the outcome, the FMI status if refused, and the log lines it produced."""
    from fmpy.fmi1 import FMICallException

    first = len(fmu.log)
    outcome: dict[str, Any] = {"refused": False}
    try:
        value = action()
        if value is not None:
            outcome["value"] = value
    except FMICallException as exc:
        outcome.update(refused=True, status=int(exc.status), error=str(exc))
    outcome["log"] = fmu.messages[first:]
    return outcome


def _init_and_step(fmu: SteppedFmu, steps: int, inputs: dict[str, float] | None = None):
    def run() -> list[list[float]]:
        fmu.exit_initialisation()
        rows = []
        for k in range(steps):
            fmu.set_values(inputs or {})
            fmu.step(k * 1e-3, 1e-3)
            rows.append(_outputs(fmu))
        return rows
    return run


def _parameter_probes(fmu_path: str, variables: dict[str, Any], names: list[str],
                      steps: int) -> list[dict[str, Any]]:
    results = []
    for name in names:
        kind = variables[name].type
        values = {"Real": BAD_REALS, "Integer": BAD_INTEGERS, "String": BAD_STRINGS}.get(kind, {})
        for label, value in values.items():
            with _new(fmu_path).setup().enter_initialisation() as fmu:
                set_result = _attempt(fmu, lambda fmu=fmu, v=value, n=name: fmu.set(**{n: v}))
                result = _attempt(fmu, _init_and_step(fmu, steps))
            result["log"] = set_result["log"] + result["log"]
            result.update(name=name, label=label, set_refused=set_result["refused"])
            results.append(result)
    return results


def _input_probes(fmu_path: str, names: list[str], extra: dict[str, Any]) -> list[dict[str, Any]]:
    results = []
    for name in names:
        for label, value in BAD_REALS.items():
            with _new(fmu_path).setup().enter_initialisation() as fmu:
                for key, v in extra.items():
                    fmu.set(**{key: v})
                fmu.exit_initialisation()
                for k in range(3):      # a few good steps first
                    fmu.step(k * 1e-3, 1e-3)

                def bad_step(fmu=fmu, v=value, name=name) -> list[float]:
                    fmu.set(**{name: v})
                    fmu.step(3e-3, 1e-3)
                    return _outputs(fmu)
                result = _attempt(fmu, bad_step)
                result["after"] = _outputs(fmu)
            result.update(name=name, label=label)
            results.append(result)
    return results


def _step_size_probes(fmu_path: str, extra: dict[str, Any]) -> list[dict[str, Any]]:
    results = []
    for label, h in STEP_SIZES.items():
        with _new(fmu_path).setup().enter_initialisation() as fmu:
            for key, v in extra.items():
                fmu.set(**{key: v})
            fmu.exit_initialisation()
            before = _outputs(fmu)

            def step(fmu=fmu, h=h) -> None:
                fmu.step(0.0, h)
            result = _attempt(fmu, step)
            result.update(name="communicationStepSize", label=label, before=before,
                          after=_outputs(fmu))
        results.append(result)
    return results


def _sequence_probes(fmu_path: str, fixed_parameter: str, value: float) -> list[dict[str, Any]]:
    """Calls out of the FMI 2.0 sequence, each on a fresh instance (the raw fmpy calls: the
    sequence is what is probed)."""
    from fmpy import read_model_description

    variables = {v.name: v for v in read_model_description(fmu_path).modelVariables}
    results = []

    def probe(label: str, prepare, call) -> None:
        with _new(fmu_path) as stepped:
            fmu = stepped.fmu
            prepare(fmu)
            result = _attempt(stepped, lambda: call(fmu))
        result.update(name="sequence", label=label)
        results.append(result)

    def nothing(fmu) -> None:
        pass

    def setup(fmu) -> None:
        fmu.setupExperiment(startTime=0.0)

    def initialised(fmu) -> None:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()

    def terminated(fmu) -> None:
        initialised(fmu)
        fmu.terminate()

    def step(fmu) -> None:
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)

    probe("doStep before initialisation", nothing, step)
    probe("doStep after setupExperiment only", setup, step)
    probe("doStep in initialisation mode",
          lambda f: (f.setupExperiment(startTime=0.0), f.enterInitializationMode()), step)
    probe("setReal of a fixed parameter after initialisation", initialised,
          lambda f: f.setReal([variables[fixed_parameter].valueReference], [float(value)]))
    probe("doStep after terminate", terminated, step)
    probe("exitInitializationMode without enterInitializationMode", setup,
          lambda f: f.exitInitializationMode())
    probe("enterInitializationMode twice",
          lambda f: (f.setupExperiment(startTime=0.0), f.enterInitializationMode()),
          lambda f: f.enterInitializationMode())
    probe("setupExperiment after initialisation", initialised,
          lambda f: f.setupExperiment(startTime=1.0))
    probe("setupExperiment with a NaN start time", nothing,
          lambda f: f.setupExperiment(startTime=math.nan))
    probe("doStep at a NaN communication point", initialised,
          lambda f: f.doStep(currentCommunicationPoint=math.nan, communicationStepSize=1e-3))
    probe("getReal of an unknown value reference", initialised, lambda f: f.getReal([99999]))
    probe("setReal of an unknown value reference", initialised,
          lambda f: f.setReal([99999], [1.0]))
    string_vr = next(v.valueReference for v in variables.values() if v.type == "String")
    probe("setReal of a String variable", nothing, lambda f: f.setReal([string_vr], [1.0]))
    return results


def child(group: str, fmu_path: str) -> None:
    """Entry point of the subprocess: run ``group`` on the FMU, print the JSON results."""
    from fmpy import read_model_description

    from cosim.master import exit_guard

    exit_guard.install()
    md = read_model_description(fmu_path)
    variables = {v.name: v for v in md.modelVariables}
    parameters = [v.name for v in md.modelVariables if v.causality == "parameter"]
    plant = md.coSimulation.modelIdentifier == "MtuLegPlant"
    if group == "parameters":
        names = [n for n in parameters if variables[n].type != "Boolean"]
        if not plant:   # the inner-model parameters alone; the rest is the "runtime" group
            names = [n for n in names if n in _CONTROLLER_MODEL_PARAMETERS]
        results = _parameter_probes(fmu_path, variables, names, steps=5)
    elif group == "runtime":
        names = [n for n in parameters if n not in _CONTROLLER_MODEL_PARAMETERS]
        results = _parameter_probes(fmu_path, variables, names, steps=5)
    elif group == "inputs":
        if plant:
            results = _input_probes(fmu_path, ["actuator_force"], {})
            results += _input_probes(fmu_path, ["excitation_input"],
                                     {"use_external_excitation": True})
        else:
            from fmu_src import leg
            from fmu_src.leg import HoppingParameters

            params = HoppingParameters()
            standing = leg.fiber_state_to_force_state(leg.standing_state(params), params)
            baseline = dict(zip(("tendon_force", "mtu_length", "mtu_velocity", "activation"),
                                (float(v) for v in standing), strict=True))
            results = _input_probes(fmu_path, [v.name for v in md.modelVariables
                                               if v.causality == "input"], baseline)
    elif group == "steps":
        results = _step_size_probes(fmu_path, {})
    elif group == "sequence":
        results = _sequence_probes(fmu_path, "body_weight", 650.0)
    else:
        raise SystemExit(f"unknown group {group}")
    # the FMU still works in this process after all of that
    with _new(fmu_path).setup().enter_initialisation() as fmu:
        healthy = _attempt(fmu, _init_and_step(fmu, 5))
    print("RESULTS " + json.dumps({"results": results, "healthy": healthy}))


_CONTROLLER_MODEL_PARAMETERS = (
    "body_weight", "gravity", "max_isometric_force", "optimal_fiber_length",
    "tendon_slack_length", "pennation_angle", "max_contraction_velocity", "damping",
    "activation_time_constant", "deactivation_time_constant")


# ------------------------------------------------------------------------------------------------
# The tests
# ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fmus(plant_fmu, controller_fmu, pd_fmu) -> dict[str, Path]:
    """The run's PythonFMU FMUs by name (tests/conftest.py)."""
    return {p.stem: p for p in (plant_fmu, controller_fmu, pd_fmu)}


def run_group(fmu: Path, group: str, timeout: float = 600) -> dict[str, Any]:
    done = subprocess.run(
        [sys.executable, "-c", f"from tests.test_bad_input import child; child({group!r}, "
                               f"{str(fmu)!r})"],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout,
        env={**os.environ, "PYTHONMALLOC": "debug"})
    # a negative return code is a signal (segfault, abort): a crash
    assert done.returncode == 0, (done.returncode, done.stderr[-3000:])
    line = next(x for x in done.stdout.splitlines() if x.startswith("RESULTS "))
    payload = json.loads(line.removeprefix("RESULTS "))
    assert not payload["healthy"]["refused"], payload["healthy"]
    return payload


def _finite(rows) -> bool:
    flat = rows if rows and not isinstance(rows[0], list) else [v for r in rows for v in r]
    return all(math.isfinite(v) for v in flat)


def _names_it(result: dict[str, Any]) -> bool:
    """The refusal message (before any traceback) names the variable."""
    return any(result["name"] in line.split("Traceback")[0] for line in result["log"])


def check_parameter_results(results: list[dict[str, Any]], legal: set[tuple[str, str]],
                            force_limit: float | None = None) -> set[tuple[str, str]]:
    """Assert the rule for every probe; returns the keys that hit a known gap."""
    gaps = set()
    for r in results:
        key = (r["name"], r["label"])
        if r["refused"]:
            assert r["status"] >= 2, key                       # discard, error or fatal
            assert r["log"], f"{key}: refused without a log line"
            assert key not in legal, f"{key}: a legal value was refused: {r['log'][-1:]}"
            if not _names_it(r):
                assert key in KNOWN_UNNAMED, (key, r["log"][-1][:500])
                gaps.add(key)
        else:
            assert key in legal or key in KNOWN_ACCEPTED, f"{key}: the bad value was accepted"
            if key in KNOWN_ACCEPTED:
                gaps.add(key)
            assert _finite(r["value"]), f"{key}: accepted but non-finite outputs"
            if force_limit is not None:
                assert all(0.0 <= row[0] <= force_limit for row in r["value"]), key
    return gaps


def test_plant_parameters(fmus):
    payload = run_group(fmus["MtuLegPlant"], "parameters")
    results = payload["results"]
    names = {r["name"] for r in results}
    assert names >= {"contraction_model", "body_weight", "gravity", "hop_frequency", "duty_cycle",
                     "excitation_amplitude", "excitation_onset", *_CONTROLLER_MODEL_PARAMETERS}
    assert len(results) == 6 * (len(names) - 1) + len(BAD_STRINGS)
    gaps = check_parameter_results(results, PLANT_LEGAL)
    assert gaps == KNOWN_UNNAMED | KNOWN_ACCEPTED


def test_controller_model_parameters(fmus):
    payload = run_group(fmus["TendonForceNmpc"], "parameters")
    assert len(payload["results"]) == len(_CONTROLLER_MODEL_PARAMETERS) * 6
    gaps = check_parameter_results(payload["results"], CONTROLLER_LEGAL, force_limit=1000.0)
    assert gaps == KNOWN_UNNAMED | KNOWN_ACCEPTED


def test_controller_runtime_parameters(fmus):
    payload = run_group(fmus["TendonForceNmpc"], "runtime")
    results = payload["results"]
    names = {r["name"] for r in results}
    assert {"force_threshold", "actuator_force_max", "horizon_steps", "solver",
            "activation_prediction", "solve_deadline"} <= names
    check_parameter_results(results, CONTROLLER_LEGAL, force_limit=1000.0)
    for r in results:
        if not r["refused"] and r["name"] == "actuator_force_max":
            assert all(row[0] == 0.0 for row in r["value"])   # u_max = 0: no force at all


def test_plant_inputs(fmus):
    results = run_group(fmus["MtuLegPlant"], "inputs")["results"]
    assert len(results) == 2 * 6
    for r in results:
        key = (r["name"], r["label"])
        assert _finite(r["after"]), key               # a refused step leaves the state intact
        if r["refused"]:
            assert r["log"] and any(r["name"] in line or "non-finite" in line
                                    for line in r["log"]), (key, r["log"])
            assert key not in PLANT_INPUT_LEGAL, key
        else:
            assert key in PLANT_INPUT_LEGAL | KNOWN_INPUT_ACCEPTED, f"{key}: accepted"
            assert _finite(r["value"])


def test_controller_inputs_give_a_bounded_force_and_count_invalid_samples(fmus):
    results = run_group(fmus["TendonForceNmpc"], "inputs")["results"]
    assert len(results) == 6 * 6
    for r in results:
        key = (r["name"], r["label"])
        # the controller never refuses a measurement: it falls back and says so in its status
        assert not r["refused"], (key, r)
        force, _solve_time, status = r["value"][0], r["value"][1], r["value"][2]
        assert math.isfinite(force) and 0.0 <= force <= 1000.0, key
        if r["name"] == "applied_actuator_force":
            # the optional force sensor: a non-finite reading is "not measured" (the default
            # configuration predicts none); the solve goes on
            assert status == 0.0, key
        elif r["label"] in ("nan", "inf", "-inf"):
            assert status == 3.0, key                  # INVALID_INPUT
            # a warning names the input (once per run of invalid samples)
            assert any(f"{r['name']} = " in line for line in r["log"]), (key, r["log"])
        assert _finite(r["value"]), key


@pytest.mark.parametrize("fmu_name", ["MtuLegPlant", "TendonForceNmpc"])
def test_wrong_step_sizes_are_refused_with_a_log_line(fmus, fmu_name):
    results = run_group(fmus[fmu_name], "steps")["results"]
    assert {r["label"] for r in results} == set(STEP_SIZES)
    for r in results:
        assert r["refused"], r
        assert r["log"] and any("step" in line for line in r["log"]), r
        assert r["before"] == r["after"]               # nothing changed


@pytest.mark.parametrize("fmu_name", ["MtuLegPlant", "TendonForceNmpc"])
def test_calls_out_of_sequence_are_refused_with_a_log_line(fmus, fmu_name):
    results = run_group(fmus[fmu_name], "sequence")["results"]
    assert len(results) == 13
    for r in results:
        assert r["refused"], r
        assert r["log"], r


# ------------------------------------------------------------------------------------------------
# The run command's options
# ------------------------------------------------------------------------------------------------

BAD_OPTIONS = [
    ["--duration", "nan"], ["--duration", "inf"], ["--duration", "0"], ["--duration", "1e9"],
    ["--duration", ""],
    ["--step", "nan"], ["--step", "-0.001"], ["--step", "0"], ["--step", "2"], ["--step", "0.0013"],
    ["--threshold", "-inf"], ["--threshold", "0"], ["--threshold", "abc"],
    ["--actuator-limit", "-1"], ["--actuator-limit", "nan"], ["--actuator-limit", "1e300"],
    ["--hop-frequency", "0"], ["--hop-frequency", "inf"], ["--hop-frequency", "-2"],
    ["--duty-cycle", "0"], ["--duty-cycle", "1"], ["--duty-cycle", "nan"],
    ["--body-weight", "0"], ["--body-weight", "-700"], ["--body-weight", "1e300"],
    ["--solver", ""], ["--solver", "none"],
    ["--activation-prediction", "sometimes"],
    ["--contraction-model", ""],
    ["--order", ""],
    ["--plant", "/no/such/plant.fmu"], ["--controller", "/no/such/controller.fmu"],
    ["--plant", str(ROOT / "pyproject.toml")], ["--controller", str(ROOT / "pyproject.toml")],
    ["--quiet=yes"],
    ["--fmu-dir", "/proc/no-such-dir"],
    ["--out", "/proc/robustness-out"],
    ["--no-such-option"],
]


@pytest.mark.parametrize("args", BAD_OPTIONS, ids=[" ".join(a) or "empty" for a in BAD_OPTIONS])
def test_every_run_option_with_a_bad_value_gives_one_line(fmus, tmp_path, args):
    fmu_dir = next(iter(fmus.values())).parent
    base = ["--duration", "0.01"] if args[0] != "--duration" else []
    extra = [] if args[0] == "--fmu-dir" else ["--fmu-dir", str(fmu_dir)]
    out = [] if args[0] == "--out" else ["--out", str(tmp_path / "out")]
    done = subprocess.run([sys.executable, "-m", "cosim", "run", *base, *extra, *out, *args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode > 0, (args, done.returncode, done.stdout[-500:])
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, (args, done.stderr[-3000:])
    assert lines[0].startswith("error:"), lines
    assert "Traceback" not in done.stderr
