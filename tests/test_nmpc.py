"""The NMPC (controller/): formulation accuracy, closed loops in Python (plant library +
controller, no FMUs), back-end parity, safety fallbacks and a property test.

The default hopping scenario: W = 700 N, 2.5 Hz, 10 % duty, threshold 1500 N, actuator 0..1000 N,
horizon 15 x 1 ms. The ipopt closed loop costs about 12 ms per solve, so its 4 s version is
marked slow; a 1.2 s version (two hops) runs in CI.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace
from functools import cache, lru_cache
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.nlp.formulation import Formulation, FormulationSettings, RuntimeParameters
from controller.nlp.solvers import IpoptBackend, make_backend
from controller.nmpc import NmpcController, StepStatus, simulate_closed_loop
from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters

THRESHOLD = 1500.0
U_MAX = 1000.0
PERIOD = PulseTrain().period
ONSET = PulseTrain().onset
ROOT = Path(__file__).resolve().parents[1]


def peaks(trajectory: hopping.Trajectory) -> np.ndarray:
    """Peak tendon force of each hop [N]."""
    return hopping.hop_peaks(trajectory.tendon_force, trajectory.excitation)


@cache
def closed_loop(solver: str, mode: str, duration: float, iterations: int = 1):
    """(trajectory, stats) of a default-scenario closed loop (cached: several tests read it)."""
    options = {"max_iterations": iterations} if solver == "rti" else {}
    controller = NmpcController(FormulationSettings(activation_prediction=mode), solver=solver,
                                solver_options=options)
    trajectory = simulate_closed_loop(controller, duration)
    controller.close()
    return trajectory, controller.stats


@cache
def unassisted(duration: float) -> hopping.Trajectory:
    return simulate_closed_loop(None, duration)


def report(label: str, trajectory, stats) -> None:
    times = stats.solve_time_summary_us()
    print(f"\n{label}: hop peaks {np.round(peaks(trajectory), 1).tolist()} N, actuator "
          f"{trajectory.actuator_force.min():.1f}..{trajectory.actuator_force.max():.1f} N, solve "
          f"median {times['median']:.0f} us p99 {times['p99']:.0f} us max {times['max']:.0f} us, "
          f"{int(np.sum(np.asarray(stats.solve_times) > 1e-3))} solves > 1 ms, "
          f"fallbacks {stats.fallbacks}")


# ------------------------------------------------------------------------------------------------
# Formulation
# ------------------------------------------------------------------------------------------------

def test_prediction_matches_fine_integration():
    """RK4 with one step per 1 ms interval predicts 15 ms of the force-state model within 1 N of
    50 RK4 steps per ms, from states along the unassisted hop (stable and accurate)."""
    formulation = Formulation()
    model = RuntimeParameters().model
    x, u, e = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("e")
    rhs = ca.Function("rhs", [x, u, e], [ca.vertcat(*leg.force_state_derivative(x, u, e, model))])
    h = 1e-3 / 50
    xk = x
    for _ in range(50):
        k1 = rhs(xk, u, e)
        k2 = rhs(xk + 0.5 * h * k1, u, e)
        k3 = rhs(xk + 0.5 * h * k2, u, e)
        k4 = rhs(xk + h * k3, u, e)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    fine = ca.Function("fine", [x, u, e], [xk])
    trajectory = unassisted(1.2)
    worst = 0.0
    for k in range(0, 1200, 23):
        force_state = leg.fiber_state_to_force_state(trajectory.states[k], model)
        z = formulation.scale_state(np.append(force_state, 0.0))
        reference = force_state.copy()
        for j in range(15):
            actuator = 500.0 * (j % 2)   # exercise the actuator input too
            e_j = trajectory.excitation[k]
            z = np.asarray(formulation.step_function(z, actuator / 1000.0, e_j,
                                                              formulation.model_vector(model))).ravel()
            reference = np.asarray(fine(reference, actuator, e_j)).ravel()
            worst = max(worst, abs(formulation.unscale_state(z)[0] - reference[0]))
    assert worst < 1.0, f"15-step prediction error {worst:.3f} N"


def test_shift_maps_stage_k_plus_one_to_stage_k():
    formulation = Formulation()
    lay = formulation.layout
    shift_w, shift_g = formulation.shift_indices()
    w = np.arange(lay.n_w, dtype=float)
    shifted = w[shift_w]
    np.testing.assert_array_equal(shifted[lay.state[3]], w[lay.state[4]])
    np.testing.assert_array_equal(shifted[lay.state[-1]], w[lay.state[-1]])
    assert shifted[lay.control[0]] == w[lay.control[1]]
    assert shifted[lay.control[-1]] == w[lay.control[-1]]
    assert shifted[lay.slack[2]] == w[lay.slack[3]]
    g = np.arange(lay.n_g, dtype=float)[shift_g]
    np.testing.assert_array_equal(g[lay.initial], lay.gap[0])


def test_structural_settings_are_validated():
    with pytest.raises(ValueError, match="activation_prediction"):
        FormulationSettings(activation_prediction="future")
    with pytest.raises(ValueError, match="horizon_steps"):
        FormulationSettings(horizon_steps=0)
    with pytest.raises(ValueError, match="force_threshold"):
        RuntimeParameters(force_threshold=math.nan)
    with pytest.raises(ValueError, match="solver"):
        NmpcController(configuration="default", solver="simplex")


# ------------------------------------------------------------------------------------------------
# Closed loops
# ------------------------------------------------------------------------------------------------

def test_closed_loop_keeps_the_peak_at_the_threshold():
    """Must show: 4 s default scenario, real-time back-end, excitation prediction. Both sides:
    the plant is the inner model, so every hop after the first is held at the threshold itself
    (1500.0 N, within 0.05 N), not under it (an NLP that holds 0.9 x gives 1350 N)."""
    free = unassisted(4.0)
    trajectory, stats = closed_loop("rti", "excitation", 4.0)
    report("rti, excitation", trajectory, stats)
    free_peaks, assisted = peaks(free), peaks(trajectory)
    print(f"unassisted peaks {np.round(free_peaks, 1).tolist()} N")
    assert free_peaks.max() > 1650.0
    assert len(assisted) == 9
    np.testing.assert_allclose(assisted[1:], THRESHOLD, rtol=0, atol=0.05)
    assert trajectory.actuator_force.min() >= 0.0
    assert trajectory.actuator_force.max() <= U_MAX
    assert trajectory.actuator_force.max() > 100.0     # it did have to act
    assert stats.failures == 0 and stats.invalid_inputs == 0
    assert stats.solves == 4001


def test_held_activation_mode_is_reported_beside():
    """The paper's held-activation prediction: the actuator saturates and the peak overshoots by
    a few per cent (docs/background.md section 1: about 3 %)."""
    trajectory, stats = closed_loop("rti", "held", 4.0)
    excitation_mode, _ = closed_loop("rti", "excitation", 4.0)
    report("rti, held", trajectory, stats)
    held, predicted = peaks(trajectory)[1:], peaks(excitation_mode)[1:]
    print(f"steady peak: held {held[-1]:.1f} N vs excitation {predicted[-1]:.1f} N")
    assert np.all(held < peaks(unassisted(4.0))[1:] - 200.0)   # it still assists a lot
    assert held.max() > predicted.max()                        # and is the worse prediction
    assert trajectory.actuator_force.max() <= U_MAX


def _compare_backends(duration: float) -> None:
    rti, rti_stats = closed_loop("rti", "excitation", duration)
    ipopt, ipopt_stats = closed_loop("ipopt", "excitation", duration)
    report("rti", rti, rti_stats)
    report("ipopt", ipopt, ipopt_stats)
    rti_peaks, ipopt_peaks = peaks(rti), peaks(ipopt)
    np.testing.assert_allclose(rti_peaks, ipopt_peaks, rtol=0.005)
    assert ipopt_stats.failures == 0 and ipopt_stats.fallbacks == 0
    ratio = ipopt_stats.solve_time_summary_us()["median"] / rti_stats.solve_time_summary_us()["median"]
    print(f"median solve time ratio ipopt / rti: {ratio:.0f}")


def test_backends_give_the_same_closed_loop_short():
    """1.2 s (the first two hops, the second already limited)."""
    _compare_backends(1.2)


@pytest.mark.slow
def test_backends_give_the_same_closed_loop_4s():
    _compare_backends(4.0)


@pytest.mark.slow
def test_held_mode_with_ipopt_4s():
    ipopt, ipopt_stats = closed_loop("ipopt", "held", 4.0)
    rti, rti_stats = closed_loop("rti", "held", 4.0)
    report("ipopt, held", ipopt, ipopt_stats)
    np.testing.assert_allclose(peaks(ipopt), peaks(rti), rtol=0.005)


@pytest.mark.slow
def test_converged_sqp_closed_loop_4s():
    """Converged SQP (not the default): the same peaks as the real-time iteration."""
    sqp, sqp_stats = closed_loop("rti", "excitation", 4.0, iterations=20)
    rti, _ = closed_loop("rti", "excitation", 4.0)
    report("rti converged SQP", sqp, sqp_stats)
    np.testing.assert_allclose(peaks(sqp), peaks(rti), rtol=0.005)


# ------------------------------------------------------------------------------------------------
# Parity at convergence
# ------------------------------------------------------------------------------------------------

def test_backends_agree_at_convergence_on_100_states():
    """IPOPT (tol 1e-10) and the code-generated SQP run to convergence, both cold-started, give
    the same plan: max |du| < 1 N over 100 states sampled from an assisted loop."""
    trajectory, _ = closed_loop("rti", "excitation", 1.2)
    formulation = Formulation()
    model = RuntimeParameters().model
    ipopt = IpoptBackend(formulation, tolerance=1e-10)
    sqp = make_backend("rti", formulation, max_iterations=50, tolerance=1e-9)
    runtime = RuntimeParameters()
    for backend in (ipopt, sqp):
        backend.set_actuator_force_max(runtime.actuator_force_max)
    rng = np.random.default_rng(4)
    steps = np.arange(1, trajectory.time.size - 1)
    acting = trajectory.actuator_force[steps] > 50.0
    # half where the actuator works (bound active), half anywhere else
    indices = np.concatenate([rng.choice(steps[acting], size=50, replace=False),
                              rng.choice(steps[~acting], size=50, replace=False)])
    worst = 0.0
    active = 0
    for k in indices:
        measurement = np.append(leg.fiber_state_to_force_state(trajectory.states[k], model),
                                trajectory.excitation[k])
        previous = trajectory.actuator_force[k - 1]
        plans = []
        for backend in (ipopt, sqp):
            formulation.parameter_vector(measurement, previous, runtime, out=backend.p)
            backend.forget()
            backend.cold_start()
            assert backend.solve(), f"{backend.name} failed at t = {trajectory.time[k]:.3f} s"
            plans.append(formulation.controls(backend.x))
        worst = max(worst, float(np.max(np.abs(plans[0] - plans[1]))))
        active += plans[0].max() > 50.0
    sqp.close()
    print(f"\nmax |u_ipopt - u_sqp| over 100 states: {worst:.2e} N ({active} with u > 50 N)")
    assert active >= 25      # the sample includes states where the actuator works
    assert worst < 1.0


# ------------------------------------------------------------------------------------------------
# Safety
# ------------------------------------------------------------------------------------------------

@lru_cache(maxsize=1)
def _standing_measurement() -> tuple[float, ...]:
    model = RuntimeParameters().model
    return tuple(np.append(leg.fiber_state_to_force_state(leg.standing_state(model), model), 0.0))


def _loaded_measurements(n: int) -> list[np.ndarray]:
    """Measurements of the assisted loop near its force peak (the plan is non-zero there)."""
    trajectory, _ = closed_loop("rti", "excitation", 1.2)
    model = RuntimeParameters().model
    k0 = int(np.argmax(trajectory.actuator_force)) - 5
    return [np.append(leg.fiber_state_to_force_state(trajectory.states[k], model),
                      trajectory.excitation[k]) for k in range(k0, k0 + n)]


def test_non_finite_input_applies_the_shifted_plan_then_zero():
    controller = NmpcController(configuration="default", deadline=None)   # a cold first solve may be slow
    measurements = _loaded_measurements(3)
    for m in measurements:
        result = controller.step(m)
    assert result.status == StepStatus.OK
    plan, _ = controller.plan()
    assert plan[1] > 1.0
    bad = measurements[-1].copy()
    bad[2] = math.nan
    fallback = controller.step(bad)
    assert fallback.status == StepStatus.INVALID_INPUT
    assert fallback.actuator_force == pytest.approx(plan[1])
    assert fallback.solve_time == 0.0
    for _ in range(controller.settings.horizon_steps + 2):
        last = controller.step([math.inf, 0.3, 0.0, 0.5, 0.5])
    assert last.actuator_force == 0.0
    assert controller.stats.invalid_inputs == controller.settings.horizon_steps + 3
    assert controller.stats.fallbacks == controller.stats.invalid_inputs
    # a good measurement recovers at once
    assert controller.step(measurements[-1]).status == StepStatus.OK
    controller.close()


def test_deadline_miss_applies_the_previous_plan():
    controller = NmpcController(configuration="default", deadline=1e-9)   # every solve is late
    first = controller.step(_loaded_measurements(1)[0])
    assert first.status == StepStatus.DEADLINE_MISS and first.actuator_force == 0.0
    plan, _ = controller.plan()   # the late plan is kept for the following fallbacks
    second = controller.step(_loaded_measurements(2)[1])
    assert second.status == StepStatus.DEADLINE_MISS
    assert second.actuator_force == pytest.approx(min(max(plan[1], 0.0), U_MAX))
    assert controller.stats.deadline_misses == 2 and controller.stats.fallbacks == 2
    controller.close()


def test_ipopt_reference_is_never_cut_off_by_the_deadline():
    controller = NmpcController(configuration="default", solver="ipopt", deadline=1e-9)
    result = controller.step(_standing_measurement())
    assert result.status == StepStatus.OK and controller.stats.deadline_misses == 0


def test_solver_failure_applies_the_previous_plan(monkeypatch):
    controller = NmpcController(configuration="default", deadline=None)
    for m in _loaded_measurements(3):
        controller.step(m)
    plan, _ = controller.plan()
    monkeypatch.setattr(controller.backend, "_solve", lambda: False)
    result = controller.step(_loaded_measurements(4)[3])
    assert result.status == StepStatus.SOLVER_FAILURE
    assert result.actuator_force == pytest.approx(plan[1])
    assert controller.stats.failures == 1
    controller.close()


_CONTROLLER: list[NmpcController] = []


def _shared_controller() -> NmpcController:
    if not _CONTROLLER:
        # no deadline: statuses must not depend on load
        _CONTROLLER.append(NmpcController(configuration="default", deadline=None))
    return _CONTROLLER[0]


_ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                       st.floats(-1e4, 1e4), st.sampled_from([0.0, -0.0, 1e-300, 1e300]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(offsets=st.lists(_ANY_FLOAT, min_size=5, max_size=5),
       relative=st.lists(st.floats(-0.5, 0.5), min_size=5, max_size=5),
       use_relative=st.booleans(),
       threshold=st.floats(200.0, 3000.0), u_max=st.floats(0.0, 2000.0))
def test_property_output_finite_and_within_bounds(offsets, relative, use_relative, threshold, u_max):
    """Random finite and non-finite measurements and run-time parameters: the force is finite and
    within [0, u_max], and every step reports a status."""
    controller = _shared_controller()
    controller.update_runtime(force_threshold=threshold, actuator_force_max=u_max)
    base = np.array(_standing_measurement())
    if use_relative:   # plausible states around standing
        measurement = base * (1.0 + np.array(relative)) + np.array([0, 0, relative[2], 0, 0])
    else:              # anything at all
        measurement = np.array(offsets)
    result = controller.step(measurement)
    assert math.isfinite(result.actuator_force)
    assert 0.0 <= result.actuator_force <= u_max
    assert math.isfinite(result.solve_time) and math.isfinite(result.predicted_peak_tendon_force)
    assert result.status in tuple(StepStatus)


def test_malformed_measurement_is_an_invalid_input():
    controller = _shared_controller()
    assert controller.step([1.0, 2.0]).status == StepStatus.INVALID_INPUT
    assert controller.step("abc").status == StepStatus.INVALID_INPUT


# ------------------------------------------------------------------------------------------------
# Build cache
# ------------------------------------------------------------------------------------------------

_BUILD_SCRIPT = """
import sys
from controller.nlp.formulation import Formulation, FormulationSettings
from controller.nlp.solvers import build_compiled_solver
path = build_compiled_solver(Formulation(FormulationSettings(horizon_steps=5)))
print(path)
"""


@pytest.mark.slow
def test_two_processes_build_the_same_solver_at_once(tmp_path):
    """Concurrent first use: both processes end with the same loadable library, no temp files."""
    env = {**os.environ, "TENDON_FORCE_NMPC_CACHE": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", _BUILD_SCRIPT], env=env, cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outputs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), outputs
    paths = {out.strip() for out, _ in outputs}
    assert len(paths) == 1
    assert [p.name for p in tmp_path.iterdir()] == [Path(paths.pop()).name]
    env_check = subprocess.run([sys.executable, "-c", _BUILD_SCRIPT], env=env, cwd=ROOT,
                               capture_output=True, text=True, timeout=600)
    assert env_check.returncode == 0


@pytest.mark.parametrize("tendon_force", [0.0, 1e-9, 0.5, -20.0])
def test_near_zero_tendon_force_is_guarded(tendon_force):
    """The inverse tendon curve is singular at 0 N: the measured force is clamped to
    min_tendon_force, so the solve still succeeds (a slack tendon, e.g. in flight)."""
    controller = _shared_controller()
    controller.update_runtime(force_threshold=THRESHOLD, actuator_force_max=U_MAX)
    measurement = np.array(_standing_measurement())
    measurement[0] = tendon_force
    measurement[2] = -0.2      # falling onto the slack tendon
    result = controller.step(measurement)
    assert result.status == StepStatus.OK
    assert math.isfinite(result.predicted_peak_tendon_force)
    assert 0.0 <= result.actuator_force <= U_MAX


# ------------------------------------------------------------------------------------------------
# Input delay compensation (Jacobi masters apply each command one step late)
# ------------------------------------------------------------------------------------------------

def _delayed_loop(controller: NmpcController, duration: float) -> np.ndarray:
    """The library plant with each command applied one sample late, as in a Jacobi master."""
    params = controller.model
    excitation = PulseTrain()
    measurement = np.zeros(5)
    sent = [0.0]

    def actuator(t: float, x: np.ndarray) -> float:
        measurement[0:4] = leg.fiber_state_to_force_state(x, params)
        measurement[4] = excitation(t)
        acting = sent[0]
        sent[0] = controller.step(measurement).actuator_force
        return acting

    return hopping.simulate_rk4(params, duration, excitation=excitation, actuator=actuator).tendon_force


def test_input_delay_compensation_holds_the_threshold_with_a_delayed_actuator():
    peaks = {}
    for delay in (0, 1):
        controller = NmpcController(configuration="default", deadline=None, input_delay_steps=delay)
        try:
            force = _delayed_loop(controller, 1.2)
        finally:
            controller.close()
        peaks[delay] = float(np.max(force[400:]))  # hops after the first
    # uncompensated the NMPC acts a step late and so earlier than needed: below the threshold;
    # compensated it plans for the delay and the peak comes back to the threshold
    assert peaks[0] < peaks[1]
    assert abs(peaks[1] - 1500.0) <= 0.002 * 1500.0


@pytest.mark.parametrize("delay", [-1, 0.5, 11])
def test_input_delay_steps_is_checked(delay):
    with pytest.raises(ValueError, match="input_delay_steps"):
        NmpcController(configuration="default", input_delay_steps=delay, warm_up=False)


# ------------------------------------------------------------------------------------------------
# Inner-model constants are NLP parameters (one compiled solver for every value)
# ------------------------------------------------------------------------------------------------

#: Closed loops simulate_closed_loop(NmpcController(deadline=None), 1 s) of the default
#: configuration's NMPC (qrqp), for the default model ("nominal_*") and for body_weight = 800 N
#: ("w800_*"). First recorded before the model constants became NLP parameters (commit 667d2b5,
#: when each model had its own compiled solver); recorded again when the warm-up stopped
#: keeping its standing iterate (issue 27: the first solve is a cold start, as in the native
#: FMU). The warm-started loops of 667d2b5 differ from these by up to 4.3e-5 N (nominal) and
#: by 3.7e-6 N after 50 samples: the slow convergence of the one-iteration RTI from two starts.
RECORDED = ROOT / "tests" / "data" / "nmpc_closed_loop_recorded.npz"


def _relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("qp", ["qrqp", "condensed"])
def test_model_constants_share_one_compiled_solver(tmp_path, monkeypatch, qp):
    """Body weight and F0 are NLP parameters: controllers for other values load the solver file
    of the first without compiling again, and the closed loops reproduce the ones recorded with
    per-model solvers (to 1e-9 relative). The recordings are the qrqp back-end's: its 800 N loop
    contains 4 steps whose QP solution is inexact (KKT residual up to 3.0), which the condensed
    loop, exact at every step (tests/test_condensed_rti.py), does not reproduce: for the
    condensed QP only the nominal loop is compared with the recording."""
    from fmu_src import cache

    monkeypatch.setenv("TENDON_FORCE_NMPC_CACHE", str(tmp_path))
    compiles = []
    real_run = cache.subprocess.run

    def counting_run(cmd, *args, **kwargs):
        if any("nmpc_solver" in str(part) for part in cmd):   # not the plant's compiled step
            compiles.append(cmd)
        return real_run(cmd, *args, **kwargs)

    monkeypatch.setattr(cache.subprocess, "run", counting_run)
    recorded = np.load(RECORDED)
    d = HoppingParameters()
    models = {"nominal": d, "w800": HoppingParameters(body_weight=800.0),
              "f0": HoppingParameters(muscle=d.muscle.with_(max_isometric_force=5000.0))}
    paths, loops = {}, {}
    for name, model in models.items():
        controller = NmpcController(configuration="default",
                                    runtime=RuntimeParameters(model=model), deadline=None,
                                    solver_options={"qp": qp})
        try:
            paths[name] = controller.backend.path
            loops[name] = simulate_closed_loop(controller, 1.0)
        finally:
            controller.close()
    assert len(compiles) == 1 and len(set(paths.values())) == 1
    # (the NMPC core's own library may be compiled there too, when this process has not yet)
    assert [p.name for p in tmp_path.glob("nmpc_solver*.so")] == [paths["nominal"].name]
    for name in ("nominal", "w800") if qp == "qrqp" else ("nominal",):
        np.testing.assert_array_equal(loops[name].time, recorded["time"])
        assert _relative_error(loops[name].actuator_force, recorded[f"{name}_actuator_force"]) < 1e-9
        assert _relative_error(loops[name].tendon_force, recorded[f"{name}_tendon_force"]) < 1e-9
    # the constants do act: another F0 or body weight gives another closed loop
    for name in ("w800", "f0"):
        assert np.max(np.abs(loops[name].actuator_force - loops["nominal"].actuator_force)) > 10.0


def test_set_runtime_changes_the_model_without_rebuild():
    controller = _shared_controller()
    backend, path = controller.backend, controller.backend.path
    default = controller.runtime
    heavy = HoppingParameters(body_weight=850.0)
    try:
        measurement = np.append(leg.fiber_state_to_force_state(leg.standing_state(heavy), heavy),
                                0.0)
        controller.update_runtime(model=heavy)
        controller.reset()
        assert controller.backend is backend and controller.backend.path == path
        assert controller.model == heavy
        fresh = NmpcController(configuration="default", runtime=RuntimeParameters(model=heavy), deadline=None,
                               warm_up=False)
        assert fresh.backend.path == path
        for _ in range(5):
            result, expected = controller.step(measurement), fresh.step(measurement)
            assert result == replace(expected, solve_time=result.solve_time)
        fresh.close()
        assert result.status == StepStatus.OK
        # standing in the heavy model's equilibrium: F_T stays at W = 850 N
        assert result.predicted_peak_tendon_force == pytest.approx(850.0, abs=1.0)
    finally:
        controller.set_runtime(default)
        controller.reset()


@pytest.mark.parametrize(("model", "message"), [
    (lambda d: HoppingParameters(body_weight=-5.0), "body_weight = -5.0"),
    (lambda d: d.muscle.with_(max_isometric_force=0.0), "max_isometric_force = 0.0"),
    (lambda d: HoppingParameters(contraction_model="regression"), "contraction_model = 'regression'"),
    (lambda d: HoppingParameters(contraction=replace(d.contraction, tendon_sharpness=20.0)),
     "tendon_sharpness = 20.0"),
    (lambda d: "heavy", "model = 'heavy'"),
])
def test_runtime_model_is_validated_by_name(model, message):
    with pytest.raises(ValueError, match=message):
        RuntimeParameters(model=model(HoppingParameters()))
