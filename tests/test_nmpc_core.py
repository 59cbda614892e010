"""The NMPC's per-sample logic in C (controller/nlp/csrc/nmpc_core.c, controller.nlp.nmpc_core):
what the core must do beyond the NMPC tests that run it: a restored state continues bit for
bit, a corrupt one is refused by its check, the clamp order (rate limit, then [0, u_max], then
the contact ceiling) is pinned, a watched or reference solve is called back into Python alike,
and the delay is predicted with the one-interval step."""

from __future__ import annotations

import ctypes
import math
import struct

import numpy as np
import pytest

from controller.configurations.variants import make_nmpc
from controller.nlp import nmpc_core
from controller.nlp.nmpc_core import NmpcCore
from controller.nlp.solvers import SolverError
from controller.nmpc import NmpcController, StepStatus, simulate_closed_loop
from fmu_src.actuator import ActuatorParameters
from fmu_src.compiled import CompiledFunction
from fmu_src.leg import HoppingParameters
from tests.slope_state import SlopeState

U_MAX = 1000.0


def core(change: float = math.inf, contact: float = 0.0, delay: int = 0, lag: bool = False,
         decay: float = 0.0, horizon: int = 5, u_max: float = U_MAX) -> NmpcCore:
    c = NmpcCore(horizon)
    c.configure(u_max, change, decay, contact, delay, lag)
    return c


def test_the_rate_limit_comes_before_the_force_range():
    """A lowered u_max below what the rate limit allows wins: 600 N from 950 N with 10 N per
    sample is 940 N by the rate limit, then 500 N by u_max (the other order would send 940 N)."""
    c = core(change=10.0, u_max=500.0)
    c.state.previous_force = 950.0
    assert c.finish(600.0, 0.0) == 500.0
    c.state.previous_force = 950.0
    assert c.finish(-100.0, 0.0) == 500.0     # below the rate limit's floor: u_max again


def test_a_non_finite_force_is_zero_then_rate_limited():
    c = core(change=100.0)
    c.state.previous_force = 500.0
    assert c.finish(math.nan, 0.0) == 400.0
    assert c.finish(math.inf, 0.0) == 300.0
    assert c.finish(-math.inf, math.nan) == 200.0 and c.state.peak == 0.0


def test_the_contact_ceiling_comes_last_and_waits_for_the_rate_limit():
    """The contact gate caps the command after [0, u_max], but never below what the rate limit
    lets the command fall to: from 800 N with 100 N per sample the ceiling is 700 N even with
    no contact."""
    c = core(change=100.0, contact=100.0)
    c.state.previous_force = 800.0
    bound = c.contact_gate(0.0)                   # no tendon force: contact limit 0 N
    assert c.state.contact_limit == 0.0 and bound == 700.0
    assert c.finish(1000.0, 0.0) == 700.0         # rate limit 900 N, u_max 1000 N, ceiling 700 N
    c.contact_gate(50.0)                          # half contact: 500 N
    assert c.finish(1000.0, 0.0) == 600.0         # the ceiling still follows the rate limit
    c = core(contact=100.0)                       # no rate limit: the ceiling itself
    c.contact_gate(25.0)
    assert c.finish(900.0, 0.0) == 250.0
    c.contact_gate(400.0)                         # full contact: u_max
    assert c.finish(2000.0, 0.0) == U_MAX


def test_the_queue_and_the_lag_model():
    """With 2 commands in flight the oldest acts; the lag model decays toward the acting one."""
    decay = math.exp(-1e-3 / 0.02)
    c = core(delay=2, lag=True, decay=decay)
    sent = [100.0, 200.0, 300.0, 400.0]
    acting, applied = [], []
    for u in sent:
        c.finish(u, 0.0)
        acting.append(c.state.acting_force)
        applied.append(c.state.applied)
    assert acting == [0.0, 0.0, 100.0, 200.0]
    expected, a = [], 0.0
    for u in acting:
        a = u + (a - u) * decay
        expected.append(a)
    assert applied == expected
    assert list(c.pending) == [300.0, 400.0]


def test_continue_from_needs_the_delay_and_the_previous_command():
    c = core(delay=2)
    with pytest.raises(ValueError, match="at least 2"):
        c.continue_from([1.0], 0.0)
    c.continue_from([1.0, 2.0, 3.0], 5.0)
    assert list(c.pending) == [2.0, 3.0]
    assert c.state.previous_force == 3.0 and c.state.applied == 5.0


def _scripted(c: NmpcCore, rng: np.random.Generator, samples: int) -> list[float]:
    """A run of every outcome (solves, late solves, failures, invalid inputs, probes)."""
    out = []
    for _ in range(samples):
        kind = rng.integers(5)
        if kind == 0:
            plan, forces = rng.uniform(-50, 1100, c.horizon), rng.uniform(0, 2000, c.horizon)
            out.append(c.solved(plan, forces, plan[0], float(forces.max()), bool(rng.integers(2)),
                                float(rng.uniform(0, 2000))))
        elif kind == 1:
            out.append(c.solve_failed(float(rng.uniform(0, 2000))))
        elif kind == 2:
            out.append(c.invalid_input())
        elif kind == 3:
            out.append(c.send(float(rng.uniform(-100, 1100)), 1.0))
        else:
            c.contact_gate(float(rng.uniform(0, 400)))
            out.append(c.finish(float(rng.uniform(-100, 1100)), 2.0))
        out.append(c.state.peak)
    return out


def test_a_restored_core_continues_bit_for_bit():
    settings = {"change": 30.0, "contact": 300.0, "delay": 3, "lag": True, "decay": 0.9}
    first = core(**settings)
    rng = np.random.default_rng(7)
    _scripted(first, rng, 40)
    snapshot = first.snapshot()
    rng_state = rng.bit_generator.state
    expected = _scripted(first, rng, 60)
    fresh = core(**settings)
    fresh.restore(snapshot)
    rng.bit_generator.state = rng_state
    assert _scripted(fresh, rng, 60) == expected
    assert fresh.snapshot().tobytes() == first.snapshot().tobytes()


@pytest.mark.parametrize("field, value", [
    ("plan_age", 6), ("plan_age", -1), ("n_pending", 3), ("n_pending", 200), ("fallbacks", -1),
    ("previous_force", math.nan), ("applied", math.inf), ("contact_limit", -math.inf),
])
def test_a_corrupt_state_is_refused_and_the_old_one_stays(field, value):
    c = core(delay=2)
    c.finish(123.0, 0.0)
    good = c.snapshot()
    forged = core(delay=2)
    setattr(forged.state, field, value)
    with pytest.raises(ValueError, match="nmpc_core_state_check"):
        c.restore(forged.snapshot())
    assert c.snapshot().tobytes() == good.tobytes()
    with pytest.raises(ValueError, match="bytes"):
        c.restore(good[:-1])
    with pytest.raises(ValueError, match="uint8"):
        c.restore(good.astype(np.float64))


def test_the_plan_in_the_state_is_refused_when_not_finite():
    c = core()
    forged = core()
    forged.state.plan[2] = math.nan
    with pytest.raises(ValueError):
        c.restore(forged.snapshot())


def test_settings_out_of_range_are_refused_by_name():
    c = core()
    with pytest.raises(ValueError, match="delay is 129 samples"):
        c.configure(U_MAX, math.inf, 0.0, 0.0, nmpc_core.MAX_DELAY + 1, False)
    with pytest.raises(ValueError, match="actuator_force_max = nan"):
        c.configure(math.nan, math.inf, 0.0, 0.0, 0, False)
    with pytest.raises(ValueError, match="horizon_steps = 201"):
        NmpcCore(nmpc_core.MAX_HORIZON + 1)


def test_a_restored_controller_continues_bit_for_bit():
    """NmpcController's snapshot carries the core's state: a fresh controller restored from it
    sends what the first one sends (a told lag and delay: the queue and the applied force)."""
    model = HoppingParameters(actuator=ActuatorParameters(time_constant=0.02, delay=0.002))

    def build():
        return make_nmpc("actuator_aware", model, deadline=None)

    first = build()
    simulate_closed_loop(first, 0.45, model)   # into the first hop: a plan and commands in flight
    snapshot = first.snapshot()
    assert any(snapshot["pending"]) and snapshot["applied"] > 0.0
    measurement = np.array([900.0, 0.36, -0.2, 0.5, 1.0])
    expected = [first.step(measurement + 10.0 * k).actuator_force for k in range(20)]
    fresh = build()
    fresh.restore(snapshot)
    assert [fresh.step(measurement + 10.0 * k).actuator_force for k in range(20)] == expected
    assert fresh.stats.steps == first.stats.steps and fresh.stats.solves == first.stats.solves


# ------------------------------------------------------------------- the whole sample in C

def _loaded(k: int) -> np.ndarray:
    """A measurement of a loaded tendon (the k-th of a short ramp)."""
    return np.array([1200.0 + 40.0 * k, 0.36, -0.1, 0.6, 1.0])


def test_a_watched_solve_runs_through_the_call_back_alike():
    """With a solve_hook the core calls the solve back into Python: the same commands as the
    compiled entry point called from C."""
    direct = NmpcController(configuration="default", deadline=None)
    watched = NmpcController(configuration="default", deadline=None)
    calls = []
    watched.backend.solve_hook = lambda solve: calls.append(1) or solve()
    for k in range(12):
        a, b = watched.step(_loaded(k)), direct.step(_loaded(k))
        assert (a.actuator_force, a.status, a.predicted_peak_tendon_force) == (
            b.actuator_force, b.status, b.predicted_peak_tendon_force)
    assert len(calls) == 12
    direct.close()
    watched.close()


def test_an_error_in_a_called_back_solve_is_raised():
    controller = NmpcController(configuration="default", deadline=None)

    def failing(_solve):
        raise RuntimeError("the watched solve failed")

    controller.backend.solve_hook = failing
    with pytest.raises(RuntimeError, match="the watched solve failed"):
        controller.step(_loaded(0))
    controller.backend.solve_hook = None
    assert controller.step(_loaded(1)).status == StepStatus.OK   # and it goes on
    controller.close()
    with pytest.raises(SolverError, match="closed"):
        controller.step(_loaded(2))


def test_the_delay_is_predicted_with_the_one_interval_step():
    """Over 2 commands in flight the core advances the scaled state with the formulation's
    one-interval step twice (what the native FMU can do for any delay), then sanitises."""
    model = HoppingParameters(actuator=ActuatorParameters(delay=0.002))
    controller = make_nmpc("default", model, deadline=None)
    for k in range(3):
        controller.step(_loaded(k))
    f = controller.formulation
    pending = controller.snapshot()["pending"]
    assert len(pending) == 2 and any(pending)
    measurement = _loaded(3)
    step = CompiledFunction(f.step_function)
    z = f.scale_state(np.append(measurement[:4], pending[0]))
    for u in pending:
        z = step(z, u / f.settings.actuator_force_scale, measurement[4],
                 controller.model_vector)[0].copy()
    expected = f.unscale_state(z)[:4]
    expected[0] = max(expected[0], f.settings.min_tendon_force)
    expected[3] = min(max(expected[3], 0.0), 1.0)
    controller.step(measurement)
    assert controller.backend.p[:4].tolist() == expected.tolist()
    controller.close()


# ------------------------------------------------------------------------ the native FMU

def _fnv1a64(data: bytes) -> int:
    """The checksum of the native FMUs' serialised state (cosim/export/native/c/adapter.c)."""
    value = 0xcbf29ce484222325
    for byte in data:
        value = ((value ^ byte) * 0x100000001b3) & 0xFFFFFFFFFFFFFFFF
    return value


#: A loaded standing sample [N, m, m/s, 1, 1]: the inputs of the forged-state tests.
_LOADED = {"tendon_force": 900.0, "mtu_length": 0.36, "mtu_velocity": -0.1, "activation": 0.5,
           "excitation": 1.0}


def _serialised_after(fmu_path, steps: int) -> bytearray:
    """The native FMU's serialised state after ``steps`` samples of :data:`_LOADED`."""
    from tests.fmu_stepping import SteppedFmu

    with SteppedFmu(fmu_path, "saver").start(solve_deadline=0.0) as fmu:
        for k in range(steps):
            fmu.set(**_LOADED)
            fmu.step(k * 1e-3, 1e-3)
        state = fmu.get_state()
        data = bytearray(fmu.serialise_state(state))
        fmu.free_state(state)
    return data


def _step_restored(fmu_path, data: bytes, steps: int) -> tuple[bool, list[str]]:
    """Restore ``data`` (its checksum written anew, as a forger would) into a fresh instance
    and step sample ``steps`` on :data:`_LOADED`: whether the step failed, and the messages."""
    from fmpy.fmi1 import FMICallException

    from tests.fmu_stepping import SteppedFmu

    data = bytearray(data)
    data[-8:] = struct.pack("<Q", _fnv1a64(bytes(data[:-8])))
    with SteppedFmu(fmu_path, "restored").start(solve_deadline=0.0) as fmu:
        fmu.set_state(fmu.deserialise_state(bytes(data)))
        fmu.set(**_LOADED)
        try:
            fmu.step(steps * 1e-3, 1e-3)
        except FMICallException:
            return True, list(fmu.messages)
        return False, list(fmu.messages)


def test_the_native_fmu_steps_no_forged_core_state(native_default_nmpc_fmu):
    """A well-formed serialised state (right size, tag, checksum) whose NMPC core holds a plan
    age far outside its plan is restored, but the next doStep refuses it by the core's state
    check (fmi2Error) instead of reading beyond the plan. (The native build of configuration
    default: every sample solves, so the counters are known; robust's standing samples do not.)"""
    steps = 30
    data = _serialised_after(native_default_nmpc_fmu, steps)
    # the core's counters (steps, solves, no failure, miss, invalid input or fallback), then
    # plan_age 0 and no command in flight: found once in the model memory
    pattern = struct.pack("<qq", steps, steps) + bytes(32) + struct.pack("<ii", 0, 0)
    at = data.find(pattern)
    assert at >= 0 and data.find(pattern, at + 1) < 0
    data[at + 48:at + 52] = struct.pack("<i", 10 ** 6)
    failed, messages = _step_restored(native_default_nmpc_fmu, data, steps)
    assert failed and any("nmpc_core_state_check" in m for m in messages), messages


def _reset_slope_state_at(data: bytes) -> int:
    """Where a reset slope estimator's state sits in a native robust FMU's serialised state
    (force_velocity_slope_reset: all zero but theta = (s_lib, 0), a diagonal covariance and
    slope = estimate = s_lib): the one place with that pattern."""
    found = []
    size, theta_at = ctypes.sizeof(SlopeState), SlopeState.theta.offset
    for start in range(0, len(data) - size, 8):
        if struct.unpack_from("<d", data, start + theta_at)[0] == 0.0:   # (the cheap test first)
            continue
        s = SlopeState.from_buffer_copy(data, start)
        (p00, p01), (p10, p11) = s.covariance
        if (s.theta[0] == s.slope == s.estimate and s.theta[1] == p01 == p10 == 0.0
                and p00 > 0.0 and p11 > 0.0 and s.samples == 0
                and data[start:start + theta_at] == bytes(theta_at)):
            found.append(start)
    assert len(found) == 1, found
    return found[0]


@pytest.mark.parametrize(("field", "at", "value"), [
    ("next", SlopeState.next.offset, 5), ("next", SlopeState.next.offset, 10 ** 6),
    ("next", SlopeState.next.offset, -1), ("length", SlopeState.length.offset, 6),
    ("usable[0]", SlopeState.usable.offset, 2),
    ("has_regressor", SlopeState.has_regressor.offset, -1)])
def test_the_native_robust_fmu_steps_no_forged_slope_state(native_nmpc_fmu, field, at, value):
    """A well-formed serialised state of the robust native FMU whose force-velocity slope
    estimator has its ring's index or length outside the span (5), or a flag neither 0 nor 1,
    is restored, but the next doStep refuses it by the slope's state check (fmi2Error, the
    check named) instead of indexing the ring with it once the controller assists (after the
    standing calibration). The same bytes unforged step on. (The check once ran only in the
    Python binding's restore.)"""
    steps = 40
    data = _serialised_after(native_nmpc_fmu, steps)
    start = _reset_slope_state_at(bytes(data))
    reset = SlopeState.from_buffer_copy(data, start)
    assert (reset.next, reset.length, reset.has_regressor) == (0, 0, 0)
    assert _step_restored(native_nmpc_fmu, data, steps)[0] is False   # unforged: it steps on
    data[start + at:start + at + 4] = struct.pack("<i", value)
    failed, messages = _step_restored(native_nmpc_fmu, data, steps)
    assert failed and any("force_velocity_slope_state_valid" in m for m in messages), (
        field, messages)
