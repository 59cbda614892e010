"""Several NLPs in one native library (cosim/export/native/nmpc.py ``generate_nlps``).

The robust NMPC's two NLPs (the one it starts with and the actuator-aware one it hands over to)
and the mechanisms' extra functions are generated into one folder and compiled, with the NMPC
core, the dense QP solver and the harness ``c_drivers/native_nlp_harness.c``, into ONE shared
library as controller/clib compiles (gcc -std=c99 -O2 -ffp-contract=off). Shown: it links with
each NLP's symbols once; each descriptor (c/native_nlp.h) holds its Formulation's layout; and a
translation check: the harness builds the NMPC core's problem from the descriptor alone and its
commands, peaks and plans equal NmpcController.step's on the same inputs.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller import named_configurations
from controller.clib import FLAGS
from controller.estimation.calibration import standing_residual_function
from controller.estimation.slope import slope_regressor_function
from controller.excitation import PeriodicExcitationForecast
from controller.nlp.formulation import MEASUREMENT_NAMES, Formulation
from controller.nlp.nmpc_core import CSRC_DIR
from controller.nmpc import NmpcController, simulate_closed_loop
from cosim.export.native import nmpc, nmpc_fmu
from cosim.export.native.build import C_DIR
from fmu_src import actuator, leg
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

HARNESS = Path(__file__).resolve().parent / "c_drivers" / "native_nlp_harness.c"
START, HAND_OVER = "robust_start", "robust_hand_over"
SETTINGS = {START: named_configurations.ROBUST_SETTINGS,
            HAND_OVER: named_configurations.hand_over_settings(named_configurations.ROBUST_SETTINGS)}
#: the told lag of the hand-over NLP [s] (what the identification hands over with)
TOLD_TIME_CONSTANT = 0.02


def _fixed_constants() -> tuple[float, float, float]:
    c = HoppingParameters().contraction
    return (c.tendon_strain_at_one_norm_force, c.tendon_sharpness, c.force_velocity_slope)


EXTRA_FUNCTIONS = {"standing_residual": standing_residual_function(*_fixed_constants()),
                   "slope_regressor": slope_regressor_function()}


def _value_references() -> dict[str, int]:
    """The native controller FMU's parameters by name (what p_vrs points at)."""
    return {v.name: v.value_reference for v in nmpc_fmu.table() if v.causality == "parameter"}


def _compile(folder: Path, files: list[str]) -> Path:
    sources = [folder / name for name in files if name.endswith(".c")]
    sources += [CSRC_DIR / "nmpc_core.c", CSRC_DIR / "dense_qp.c", HARNESS]
    output = folder / "native_nlps.so"
    command = ["gcc", *FLAGS, f"-I{folder}", f"-I{C_DIR}", f"-I{CSRC_DIR}",
               *map(str, sources), "-o", str(output), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-4000:]
    return output


class NativeFunction(ctypes.Structure):
    _fields_ = [("eval", ctypes.c_void_p), *[(n, ctypes.c_int) for n in (
        "sz_arg", "sz_res", "sz_iw", "sz_w")]]


class NativeNlpParameters(ctypes.Structure):
    _fields_ = [(n, ctypes.c_int) for n in nmpc.NLP_PARAMETERS]


_IP, _DP = ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double)


class NativeNlp(ctypes.Structure):
    """c/native_nlp.h's NativeNlp (its size is checked against the compiler's)."""

    _fields_ = [("name", ctypes.c_char_p),
                *[(n, ctypes.c_int) for n in ("horizon", "n_w", "n_g", "n_p", "n_state",
                                              "n_decided", "n_intervals")],
                *[(n, _IP) for n in ("state_index", "control_index", "slack_index", "decided",
                                     "shift_w", "shift_g")],
                *[(n, _DP) for n in ("state_scale", "state_offset", "lbx", "ubx", "lbg", "ubg")],
                ("n_rate_rows", ctypes.c_int), ("rate_rows", _IP), ("command_spacing", _DP),
                *[(n, ctypes.c_double) for n in ("actuator_force_scale", "variable_force_scale",
                                                 "min_tendon_force", "sample_time")],
                *[(n, ctypes.c_int) for n in ("p_model", "n_model", "p_forecast", "p_applied",
                                              "p_offset", "p_slope")],
                ("p_index", NativeNlpParameters), ("p_vrs", _IP), ("interval_samples", _IP),
                *[(n, ctypes.c_int) for n in ("lag", "periodic", "impulse_cost",
                                              "positive_work_penalty", "force_rate_offset",
                                              "force_velocity_slope_parameter", "condensed")],
                ("solver_checkout", ctypes.c_void_p), ("solver_release", ctypes.c_void_p),
                *[(n, NativeFunction) for n in ("solver", "rollout", "step",
                                                "next_tendon_force")]]


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> tuple[Path, list[str], ctypes.CDLL]:
    folder = tmp_path_factory.mktemp("native_nlps")
    files = nmpc.generate_nlps(folder, {prefix: (settings, nmpc.SolverOptions())
                                        for prefix, settings in SETTINGS.items()},
                               _value_references(), functions=EXTRA_FUNCTIONS)
    return folder, files, _declare_harness(ctypes.CDLL(str(_compile(folder, files))))


def _descriptor(lib: ctypes.CDLL, prefix: str) -> NativeNlp:
    return NativeNlp.in_dll(lib, f"{prefix}_nlp")


def _symbol(lib: ctypes.CDLL, name: str) -> int:
    return ctypes.cast(getattr(lib, name), ctypes.c_void_p).value


def _work(lib: ctypes.CDLL, name: str) -> tuple[int, int, int, int]:
    """What the generated ``<name>_work`` reports (sz_arg, sz_res, sz_iw, sz_w)."""
    sizes = [ctypes.c_longlong() for _ in range(4)]
    assert getattr(lib, f"{name}_work")(*[ctypes.byref(s) for s in sizes]) == 0
    return tuple(s.value for s in sizes)


def _assert_covers(sizes: tuple[int, ...], work: tuple[int, ...], what: str) -> None:
    """A descriptor's work sizes (the CasADi Function's, read in Python: at least the generated
    code's own, which may need less) cover what the generated ``<name>_work`` reports."""
    assert all(s >= w for s, w in zip(sizes, work, strict=True)), (what, sizes, work)


def _array(pointer, n: int) -> np.ndarray:
    return np.array(pointer[:n])


def test_files_written(build) -> None:
    folder, files, _ = build
    expected = []
    for prefix in SETTINGS:
        expected += [f"{prefix}_casadi.c", f"{prefix}_casadi.h", f"{prefix}_rti_constants.h",
                     f"{prefix}_rti.c", f"{prefix}_nlp.c"]
    expected += ["native_functions.c", "native_functions.h", "native_nlps.h"]
    assert files == expected
    assert sorted(p.name for p in folder.iterdir() if p.suffix in (".c", ".h")) == sorted(expected)
    for name in files:
        if name.endswith("_casadi.c") or name == "native_functions.c":
            assert (folder / name).read_text().startswith("#define CASADI_MAX_NUM_THREADS 64\n")


def test_one_library_defines_each_symbol_once(build) -> None:
    """Two NLPs and the extra functions link into one library: each NLP's solver and the
    driver's entry points under its own prefix, none of the driver's unprefixed names."""
    folder, _, _ = build
    listing = subprocess.run(["nm", "-D", "--defined-only", str(folder / "native_nlps.so")],
                             capture_output=True, text=True, check=True).stdout
    symbols = [line.split()[-1] for line in listing.splitlines() if line.strip()]
    assert len(symbols) == len(set(symbols))
    for prefix in SETTINGS:
        for name in ("solver", "solver_checkout", "solver_release", "solver_work", "condense",
                     "rollout", "step", "next_tendon_force", "nlp"):
            assert symbols.count(f"{prefix}_{name}") == 1, f"{prefix}_{name}"
    for name in nmpc.driver_symbols():
        assert name not in symbols
    for name in EXTRA_FUNCTIONS:
        assert symbols.count(name) == 1 and symbols.count(f"{name}_function") == 1


@pytest.mark.parametrize("prefix", list(SETTINGS))
def test_descriptor_is_the_formulation(build, prefix: str) -> None:
    _, _, lib = build
    assert lib.harness_descriptor_size() == ctypes.sizeof(NativeNlp)
    assert lib.harness_function_size() == ctypes.sizeof(NativeFunction)
    d = _descriptor(lib, prefix)
    f = Formulation(SETTINGS[prefix])
    s, lay = f.settings, f.layout
    assert d.name.decode() == prefix
    assert (d.horizon, d.n_w, d.n_g, d.n_p, d.n_state, d.n_decided, d.n_intervals) == (
        s.horizon_steps, lay.n_w, lay.n_g, len(f.parameter_names), f.n_state, len(f.decided),
        s.interval_count)
    n, nd = s.interval_count, len(f.decided)
    np.testing.assert_array_equal(_array(d.state_index, (n + 1) * nd), np.ravel(lay.state))
    np.testing.assert_array_equal(_array(d.control_index, n), lay.control)
    np.testing.assert_array_equal(_array(d.slack_index, n), lay.slack)
    np.testing.assert_array_equal(_array(d.decided, nd), f.decided)
    assert d.n_rate_rows == len(lay.rate)   # robust's NLPs: none (a told rate limit is its build's)
    shift_w, shift_g = f.shift_indices()
    np.testing.assert_array_equal(_array(d.shift_w, lay.n_w), shift_w)
    np.testing.assert_array_equal(_array(d.shift_g, lay.n_g), shift_g)
    np.testing.assert_array_equal(_array(d.state_scale, f.n_state), f.state_scale)
    np.testing.assert_array_equal(_array(d.state_offset, f.n_state), f.state_offset)
    lbx, ubx, lbg, ubg = f.bounds(1.0)
    for name, values, size in (("lbx", lbx, lay.n_w), ("ubx", ubx, lay.n_w),
                               ("lbg", lbg, lay.n_g), ("ubg", ubg, lay.n_g)):
        np.testing.assert_array_equal(_array(getattr(d, name), size), values, err_msg=name)
    assert (d.actuator_force_scale, d.variable_force_scale, d.min_tendon_force,
            d.sample_time) == (s.actuator_force_scale, s.variable_force_scale,
                               s.min_tendon_force, s.sample_time)
    # p's positions as the Python host's core problem has them
    problem = NmpcController(SETTINGS[prefix], deadline=None, warm_up=False,
                             runtime=_runtime(prefix)).backend.core_problem.direct
    for name in ("p_model", "n_model", "p_forecast", "p_applied", "p_offset", "p_slope"):
        assert getattr(d, name) == getattr(problem, name), name
    names = f.parameter_names
    for name in nmpc.NLP_PARAMETERS:
        assert getattr(d.p_index, name) == (names.index(name) if name in names else -1), name
    vrs = _value_references()
    own = set(nmpc.NLP_PARAMETERS) | set(MEASUREMENT_NAMES) | {
        "previous_actuator_force", "applied_actuator_force", "tendon_force_rate_offset",
        "force_velocity_slope"}
    expected_vrs = [-1 if name in own or name.startswith("excitation_forecast_") else vrs[name]
                    for name in names]
    assert _array(d.p_vrs, len(names)).tolist() == expected_vrs
    assert any(v >= 0 for v in expected_vrs)   # the model constants, the slack weights
    samples = [1] * s.horizon_steps + [round(s.coarse_sample_time / s.sample_time)] * s.coarse_steps
    assert _array(d.interval_samples, n).tolist() == samples
    assert (d.lag, d.periodic, d.impulse_cost, d.positive_work_penalty, d.force_rate_offset,
            d.force_velocity_slope_parameter, d.condensed) == (
        int(f.lag), int(f.periodic), int(s.impulse_cost), int(s.positive_work_penalty),
        int(s.force_rate_offset), int(s.force_velocity_slope_parameter), 1)
    assert d.solver_checkout == _symbol(lib, f"{prefix}_solver_checkout")
    assert d.solver_release == _symbol(lib, f"{prefix}_solver_release")
    for part in ("solver", "rollout", "step", "next_tendon_force"):
        function = getattr(d, part)
        assert function.eval == _symbol(lib, f"{prefix}_{part}"), part
        sizes = (function.sz_arg, function.sz_res, function.sz_iw, function.sz_w)
        _assert_covers(sizes, _work(lib, f"{prefix}_{part}"), part)


def test_header_maxima(build) -> None:
    _, _, lib = build
    out = (ctypes.c_int * 10)()
    assert lib.harness_sizes(out, 10) == 0
    formulations = [Formulation(s) for s in SETTINGS.values()]
    functions = [getattr(_descriptor(lib, prefix), part) for prefix in SETTINGS
                 for part in ("solver", "rollout", "step", "next_tendon_force")]
    functions += [NativeFunction.in_dll(lib, f"{name}_function") for name in EXTRA_FUNCTIONS]
    works = [(f.sz_arg, f.sz_res, f.sz_iw, f.sz_w) for f in functions]
    assert list(out) == [
        max(f.layout.n_w for f in formulations), max(f.layout.n_g for f in formulations),
        max(len(f.parameter_names) for f in formulations), max(f.n_state for f in formulations),
        max(f.settings.interval_count for f in formulations),
        max(f.settings.horizon_steps for f in formulations),
        max(8, *(w[0] for w in works)), max(6, *(w[1] for w in works)),
        max(1, *(w[2] for w in works)), max(1, *(w[3] for w in works))]


def _pointers(arrays: list[np.ndarray]):
    return (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])


def _call(lib: ctypes.CDLL, function: NativeFunction, inputs: list[np.ndarray],
          outputs: list[np.ndarray]) -> None:
    ins = [np.ascontiguousarray(v, dtype=float) for v in inputs]
    assert lib.harness_call(ctypes.byref(function), len(ins), _pointers(ins), len(outputs),
                            _pointers(outputs)) == 0


def test_extra_functions_are_the_casadi_ones(build) -> None:
    """standing_residual_function and slope_regressor through their NativeFunctions equal the
    CasADi Functions they were generated from."""
    _, _, lib = build
    model = np.array(Formulation().model_vector(HoppingParameters()))[:12]
    rng = np.random.default_rng(3)
    for name, function in EXTRA_FUNCTIONS.items():
        descriptor = NativeFunction.in_dll(lib, f"{name}_function")
        assert descriptor.eval == _symbol(lib, name)
        _assert_covers((descriptor.sz_arg, descriptor.sz_res, descriptor.sz_iw, descriptor.sz_w),
                       _work(lib, name), name)
        if name == "standing_residual":
            inputs = [0.24, 900.0, 0.37, model[:function.size1_in(3)]]
        else:
            inputs = [*rng.uniform([800, 810, 0.36, 0.361, -0.1, -0.09, 0.2, 0.21, 1e-3],
                                   [801, 811, 0.361, 0.362, -0.09, -0.08, 0.21, 0.22, 1e-3]),
                      model[:function.size1_in(9)]]
        outputs = [np.zeros(function.size1_out(k)) for k in range(function.n_out())]
        _call(lib, descriptor, inputs, outputs)
        expected = function(*inputs)
        expected = expected if isinstance(expected, tuple) else (expected,)
        for got, want in zip(outputs, expected, strict=True):
            np.testing.assert_allclose(got, np.ravel(np.array(want)), rtol=1e-13, atol=1e-12)


def _runtime(prefix: str):
    """The run-time values of each NLP in the robust NMPC: the robust ones (a non-zero impulse
    weight, so its p entry is exercised); the hand-over's with a told lag."""
    runtime = named_configurations.runtime_for("robust", hop_frequency=2.5)
    if prefix == START:
        return replace(runtime, weight_impulse=0.25)
    model = replace(HoppingParameters(),
                    actuator=ActuatorParameters(time_constant=TOLD_TIME_CONSTANT))
    return replace(named_configurations.runtime_for("robust", model, hop_frequency=2.5),
                   positive_work_weight=named_configurations.AWARE_POSITIVE_WORK_WEIGHT)


def _measurements() -> tuple[np.ndarray, list[np.ndarray]]:
    """The excitation of an unassisted run before the hop below (the forecast's history [1]),
    then three standing samples and the samples around that hop's first above the threshold
    (1500 N: it binds in the prediction)."""
    model = HoppingParameters()
    standing = np.append(leg.fiber_state_to_force_state(leg.standing_state(model), model), 0.0)
    run = simulate_closed_loop(None, 1.5, model)
    start = int(0.8 / run.time[1])   # two hops of history
    above = start + int(np.argmax(run.tendon_force[start:] > 1500.0))
    assert run.tendon_force[above] > 1500.0
    samples = [standing] * 3
    for k in range(above - 25, above + 15):
        samples.append(np.append(leg.fiber_state_to_force_state(run.states[k], model),
                                 run.excitation[k]))
    return run.excitation[:above - 25], samples


@pytest.mark.parametrize("prefix", list(SETTINGS))
def test_translation_descriptor_on_the_core_equals_nmpc_controller(build, prefix: str) -> None:
    """Translation check: the harness builds the NMPC core's problem from the descriptor alone
    (buffers of the NATIVE_MAX_* sizes, p packed through p_vrs and p_index) and its command,
    predicted peak and plan equal NmpcController.step's at every sample, with the same run-time
    values, offset, slope, excitation forecast and applied force."""
    _check_translation(build[2], prefix)


def _declare_harness(lib: ctypes.CDLL) -> ctypes.CDLL:
    d, p, i = ctypes.c_double, ctypes.c_void_p, ctypes.c_int
    for name, restype, argtypes in (
            ("harness_sizes", i, [p, i]),
            ("harness_setup", i, [p, p, i, p, d, d, d, i]),
            ("harness_step", d, [p, p, d, d, d, p]),
            ("harness_plan", i, [p, p]),
            ("harness_call", i, [p, i, p, i, p]),
            ("harness_descriptor_size", i, []), ("harness_function_size", i, [])):
        getattr(lib, name).restype = restype
        getattr(lib, name).argtypes = argtypes
    return lib


def _check_translation(lib: ctypes.CDLL, prefix: str, qp: str = "condensed") -> None:
    """The harness on ``prefix``'s descriptor against NmpcController (QP solver ``qp``) at every
    sample of :func:`_measurements` (see the test above)."""
    settings, runtime = SETTINGS[prefix], _runtime(prefix)
    controller = NmpcController(settings, runtime, deadline=None, warm_up=False,
                                record_solve_times=False, solver_options={"qp": qp})
    f = controller.formulation
    controller.force_rate_offset = 120.0
    controller.force_velocity_slope = 0.8 * controller.force_velocity_slope
    # the FMU variables by value reference, valued as the controller's p
    p = f.parameter_vector(np.zeros(5), 0.0, runtime)
    vrs = _value_references()
    values = np.zeros(max(vrs.values()) + 1)
    for name, vr in vrs.items():
        if name in f.parameter_names:
            values[vr] = p[f.parameter_index(name)]
    named = np.array([p[f.parameter_index(n)] if n in f.parameter_names else math.nan
                      for n in nmpc.NLP_PARAMETERS])
    descriptor = _descriptor(lib, prefix)
    decay = actuator.lag_decay(runtime.model.actuator.time_constant, settings.sample_time)
    assert lib.harness_setup(ctypes.byref(descriptor), values.ctypes.data, values.size,
                             named.ctypes.data, runtime.actuator_force_max, decay,
                             runtime.contact_force, controller.delay_steps) == 0
    forecast = (PeriodicExcitationForecast(settings.sample_time,
                                           expected_period=runtime.expected_excitation_period,
                                           settings=controller.excitation_forecast_settings)
                if f.periodic else None)
    samples = _array(descriptor.interval_samples, descriptor.n_intervals).tolist()
    out = np.zeros(2)
    plan, plan_force = np.zeros(settings.horizon_steps), np.zeros(settings.horizon_steps)
    commands = []
    history, measurements = _measurements()
    if forecast is not None:   # both forecasts know the hop pattern (their means then vary)
        for e in history:
            controller.observe_excitation(e)
            forecast.record(min(max(float(e), 0.0), 1.0))
    for k, measurement in enumerate(measurements):
        applied = 3.0 * k if f.lag else math.nan
        result = controller.step(measurement, applied if f.lag else None)
        means = None
        if forecast is not None:   # NmpcController's forecast, fed as its own
            forecast.record(min(max(float(measurement[4]), 0.0), 1.0))
            means = forecast.interval_means(0, [1] * controller.delay_steps + samples)
        m = np.ascontiguousarray(measurement, dtype=float)
        force = lib.harness_step(m.ctypes.data, None if means is None else means.ctypes.data,
                                 controller.force_rate_offset, controller.force_velocity_slope,
                                 applied, out.ctypes.data)
        assert int(out[0]) == int(result.status) == 0, k
        assert force == pytest.approx(result.actuator_force, abs=1e-9), k
        assert out[1] == pytest.approx(result.predicted_peak_tendon_force, abs=1e-9), k
        count = lib.harness_plan(plan.ctypes.data, plan_force.ctypes.data)
        expected_plan, expected_force = controller.plan()
        assert count == expected_plan.size
        np.testing.assert_allclose(plan[:count], expected_plan, rtol=0, atol=1e-9)
        np.testing.assert_allclose(plan_force[:count], expected_force, rtol=0, atol=1e-9)
        commands.append(force)
    # the sequence reaches the threshold: the solutions are not all the trivial one
    assert max(commands) > 1.0
    # the next tendon force is the formulation's
    z = f.scale_state(np.append(leg.fiber_state_to_force_state(
        leg.standing_state(HoppingParameters()), HoppingParameters()), [200.0] * (f.n_state - 4)))
    model = controller.model_vector
    force = np.zeros(1)
    _call(lib, descriptor.next_tendon_force, [z, [0.2], [0.3], model], [force])
    expected = float(f.next_tendon_force_function()(z, 0.2, 0.3, model))
    assert force[0] == pytest.approx(expected, rel=1e-13)
    controller.close()


def test_qrqp_build_generates_compiles_and_translates(tmp_path: Path) -> None:
    """qp "qrqp": the generated sqpmethod as <prefix>_solver, its own checkout/release; the
    translation check against NmpcController with the qrqp back-end holds too."""
    files = nmpc.generate_nlps(tmp_path, {START: (SETTINGS[START], nmpc.SolverOptions(qp="qrqp"))},
                               _value_references())
    assert files == [f"{START}_casadi.c", f"{START}_casadi.h", f"{START}_nlp.c", "native_nlps.h"]
    lib = _declare_harness(ctypes.CDLL(str(_compile(tmp_path, files))))
    d = _descriptor(lib, START)
    assert d.condensed == 0
    assert d.solver.eval == _symbol(lib, f"{START}_solver")
    _assert_covers((d.solver.sz_arg, d.solver.sz_res, d.solver.sz_iw, d.solver.sz_w),
                   _work(lib, f"{START}_solver"), "solver")
    assert d.solver_checkout == _symbol(lib, f"{START}_solver_checkout")
    _check_translation(lib, START, qp="qrqp")


def test_refused_names(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="prefix = '1x'"):
        nmpc.generate_nlp(tmp_path, "1x", SETTINGS[START])
    with pytest.raises(ValueError, match="clashing"):
        nmpc.generate_nlps(tmp_path, {"a": (SETTINGS[START], None), "a_b": (SETTINGS[START], None)})
    with pytest.raises(ValueError, match="'dense_qp_x' and 'dense_qp'"):
        nmpc.generate_nlps(tmp_path, {"dense_qp_x": (SETTINGS[START], None)})
    with pytest.raises(ValueError, match="slack_weight_linear.*no FMU variable"):
        nmpc.generate_nlp(tmp_path, "a", SETTINGS[START], value_references={})
