"""The actuator identification bank and the probe in C (controller/clib/csrc/
actuator_identification.c, actuator_probe.c) through their binding: a snapshot is the whole
state (a fresh instance continues from it bit for bit), the C sizes are refused by name, a
forged state is refused, non-finite inputs keep the outputs finite, and the lag's per-sample
blends are fmu_src.actuator's lag response and its exact sample mean."""

from __future__ import annotations

import ctypes
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

from controller.estimation.actuator_identification import (
    ActuatorIdentifier,
    ActuatorProbe,
    IdentifierSettings,
    ProbeSettings,
    limits,
)
from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters, lag_decay, lag_response
from fmu_src.leg import HoppingParameters

STEP = 1e-3   # s


def _stream(duration: float = 0.4, noise: float = 0.0) -> list[tuple[np.ndarray, float]]:
    """(measurement, acting command) of an open-loop run of a plant with a 20 ms lag and two
    pushes, the inputs an identifier sees; ``noise``: sigma of F_T [N] (and of V_MT, / 1e5 m/s)."""
    plant = HoppingParameters(actuator=ActuatorParameters(0.02))
    rng = np.random.default_rng(7)
    samples: list[tuple[np.ndarray, float]] = []

    def actuator(t: float, x: np.ndarray) -> float:
        m = np.zeros(5)
        m[0:4] = leg.fiber_state_to_force_state(x, plant)
        if noise:
            m[0] += rng.normal(0.0, noise)
            m[2] += rng.normal(0.0, noise * 1e-5)
        u = 300.0 if 0.05 <= t < 0.08 or 0.25 <= t < 0.27 else 0.0
        samples.append((m, u))
        return u

    hopping.simulate_rk4(plant, duration, excitation=PulseTrain(), actuator=actuator)
    return samples


def _outputs(identifier: ActuatorIdentifier) -> tuple:
    """Everything the identifier gives, as exact values."""
    return (identifier.identified, identifier.reconstructed, identifier.noise_variance,
            identifier.settings.window, identifier.body_weight,
            identifier.rms_errors().tobytes(), identifier.predicted_forces().tobytes(),
            tuple(identifier.applied_force(c) for c in identifier.candidates))


def _run(identifier: ActuatorIdentifier, samples) -> list[tuple]:
    outputs = []
    for m, u in samples:
        identifier.update(m)
        identifier.record(u)
        outputs.append(_outputs(identifier))
    return outputs


@pytest.mark.parametrize("noisy", [False, True])
def test_a_snapshot_restored_into_a_fresh_identifier_continues_bit_for_bit(noisy):
    samples = _stream(noise=5.0 if noisy else 0.0)
    first = ActuatorIdentifier(STEP, 700.0, 9.81)
    first.set_body_weight(710.0)            # a carried load: it travels with the snapshot
    if noisy:
        first.set_measurement_noise(5.0, 5e-5)   # a longer window
    _run(first, samples[:70])               # in the middle of the first push
    saved = first.snapshot()
    expected = _run(first, samples[70:])
    assert first.identified.time_constant == pytest.approx(0.02, abs=0.0051)

    fresh = ActuatorIdentifier(STEP, 700.0, 9.81)
    fresh.restore(saved)
    assert fresh.body_weight == 710.0 and fresh.settings.window == first.settings.window
    assert _run(fresh, samples[70:]) == expected
    assert fresh.snapshot().tobytes() == first.snapshot().tobytes()


def test_a_reset_identifier_is_a_fresh_one():
    samples = _stream(0.1)
    used = ActuatorIdentifier(STEP, 700.0, 9.81)
    used.set_body_weight(720.0)
    used.set_measurement_noise(5.0, 5e-5)
    _run(used, samples)
    used.reset()
    assert used.snapshot().tobytes() == ActuatorIdentifier(STEP, 700.0, 9.81).snapshot().tobytes()


def test_a_probe_snapshot_continues_in_a_fresh_probe():
    probe = ActuatorProbe(ProbeSettings(force=150.0, samples=5))
    assert probe.command(True, 1000.0) == 150.0
    fresh = ActuatorProbe(ProbeSettings(force=150.0, samples=5))
    fresh.restore(probe.snapshot())
    commands = [fresh.command(True, 1000.0, 40.0) for _ in range(5)]
    assert commands == [400.0, 400.0, 400.0, 400.0, None]   # 12 x 40 N, at most 400 N


def test_the_c_sizes_are_refused_by_name():
    size = limits()
    with pytest.raises(ValueError, match=rf"delays .*\[0, {size['delay']}\]"):
        IdentifierSettings(delays=(0, size["delay"] + 1))
    IdentifierSettings(delays=(0, size["delay"]))
    with pytest.raises(ValueError, match=r"max_window"):
        IdentifierSettings(max_window=size["window"] + 1)
    with pytest.raises(ValueError, match=r"^window"):
        IdentifierSettings(window=size["window"] + 1, max_window=size["window"] + 1)
    lags = tuple(0.001 * i for i in range(size["candidates"] // 8))   # lags x 8 delays = the most
    delays = tuple(range(8))
    with pytest.raises(ValueError, match=r"time_constants x delays"):
        IdentifierSettings(time_constants=(*lags, 0.9), delays=delays)
    settings = IdentifierSettings(time_constants=lags, delays=delays)
    assert len(ActuatorIdentifier(STEP, 700.0, 9.81, 0.0, settings).candidates) == size["candidates"]
    with pytest.raises(ValueError, match=r"time_constants x delays .*told_time_constant"):
        ActuatorIdentifier(STEP, 700.0, 9.81, 0.0105, settings)   # the told lag would join


def test_a_forged_state_is_refused_and_the_state_stays():
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81)
    _run(identifier, _stream(0.03))
    before = identifier.snapshot()
    with pytest.raises(ValueError, match="bytes"):
        identifier.restore(before[:-8])
    forged = before.copy()
    forged[4 * 8 + 4:4 * 8 + 8] = np.frombuffer(np.int32(10 ** 6).tobytes(), dtype=np.uint8)
    with pytest.raises(ValueError, match="identified"):   # (the int after the window)
        identifier.restore(forged)
    forged = before.copy()
    forged[4 * 8 + 12:4 * 8 + 16] = np.frombuffer(np.int32(-3).tobytes(), dtype=np.uint8)
    with pytest.raises(ValueError, match="ring heads"):    # mean_head
        identifier.restore(forged)
    assert identifier.snapshot().tobytes() == before.tobytes()
    probe = ActuatorProbe()
    with pytest.raises(ValueError, match="samples left"):
        probe.restore(np.frombuffer(np.int32([99, 0]).tobytes(), dtype=np.uint8))


def test_non_finite_inputs_keep_every_output_finite():
    samples = _stream(0.2)
    plain = ActuatorIdentifier(STEP, 700.0, 9.81)
    faulty = ActuatorIdentifier(STEP, 700.0, 9.81)
    for k, (m, u) in enumerate(samples):
        plain.update(m)
        plain.record(u if k % 17 else 0.0)
        bad = m.copy()
        if k % 23 == 5:
            bad[0] = math.nan
        elif k % 23 == 11:
            bad[2] = math.inf
        faulty.update(bad)
        faulty.record(u if k % 17 else (math.nan, math.inf, -math.inf)[k % 3])
        assert np.all(np.isfinite(faulty.rms_errors()))
        assert all(math.isfinite(faulty.applied_force(c)) for c in faulty.candidates)
    # a non-finite command acts as 0 N: the candidates' forces are the plain run's
    assert [faulty.applied_force(c) for c in faulty.candidates] == [
        plain.applied_force(c) for c in plain.candidates]
    assert math.isfinite(faulty.reconstructed)   # the last full window's
    probe = ActuatorProbe()
    assert probe.command(True, math.inf, math.nan) == 150.0


def test_the_candidates_blends_are_the_lag_response_and_its_sample_mean():
    """Each candidate's applied force after a held sample is fmu_src.actuator.lag_response
    with its decay (bit for bit), and its predicted window mean the lag response integrated
    over the samples (to rounding)."""
    settings = IdentifierSettings(delays=(0,), window=2, max_window=2)
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81, 0.0, settings)
    commands = (420.0, -35.0)
    applied = {c: 0.0 for c in identifier.candidates}
    integral = dict.fromkeys(identifier.candidates, 0.0)
    for command in commands:
        identifier.record(command)
        for c in identifier.candidates:
            start, tau = applied[c], c.time_constant
            integral[c] += quad(lambda s, x, u, t: lag_response(x, u, t, s), 0.0, STEP,
                                args=(start, command, tau), epsabs=0.0,
                                epsrel=1e-13)[0] if tau else command * STEP
            applied[c] = lag_response(start, command, tau, STEP, lag_decay(tau, STEP))
            assert identifier.applied_force(c) == applied[c]
    predicted = identifier.predicted_forces()
    for i, c in enumerate(identifier.candidates):
        assert predicted[i] == pytest.approx(integral[c] / (2 * STEP), rel=1e-12, abs=1e-9)


def test_the_bank_keeps_its_window_with_exact_measurements_and_refuses_noise_out_of_range():
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81,
                                    settings=replace(IdentifierSettings(), max_window=8))
    identifier.set_measurement_noise(1e3, 0.0)     # more than 8 samples could average
    assert identifier.settings.window == 8
    assert identifier.noise_variance == identifier.reconstruction_variance(8, 1e3, 0.0)
    with pytest.raises(ValueError, match="force_sigma"):
        identifier.set_measurement_noise(math.nan, 0.0)


# -- the C bank's own checks and the header's reconstruction, worked by hand --------------------
def test_the_c_bank_refuses_a_sample_time_or_gravity_that_is_not_positive():
    """actuator_identification_configure checks its numbers itself (the native FMU calls it
    without the binding's checks): AI_BAD_NUMBER (5) for T_s or g <= 0."""
    from controller.estimation.actuator_identification import (
        _compiled_lag_sample,
        _identification_c,
    )
    c = _identification_c()
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81)
    good = c["Settings"].from_address(identifier.c_arguments[0])
    for name, bad in (("sample_time", 0.0), ("sample_time", -0.5), ("gravity", 0.0),
                      ("gravity", -0.5), ("memory", 0.0), ("told_body_weight", -1.0)):
        config = type(good).from_buffer_copy(bytes(good))
        setattr(config, name, bad)
        assert c["configure"](ctypes.byref(config), _compiled_lag_sample().pointer) == 5, name
    config = type(good).from_buffer_copy(bytes(good))
    assert c["configure"](ctypes.byref(config), _compiled_lag_sample().pointer) == 0


def test_a_fresh_identifiers_snapshot_restores_and_continues_alike():
    """The reset state is one the state check accepts (every ring head within its ring)."""
    samples = _stream(0.1)
    first, second = ActuatorIdentifier(STEP, 700.0, 9.81), ActuatorIdentifier(STEP, 700.0, 9.81)
    _run(second, samples[:30])
    second.restore(first.snapshot())
    assert math.isnan(second.reconstructed)
    _run(second, samples)
    _run(first, samples)
    assert second.snapshot().tobytes() == first.snapshot().tobytes()
    assert second.reconstructed == first.reconstructed and math.isfinite(first.reconstructed)


def test_the_reconstruction_is_the_headers_window_mean():
    """mean F_ac = W - mean F_T - (W / g) (V_k - V_k-M) / (M T_s), the mean of F_T the
    trapezoidal rule over the M + 1 samples (numpy here), NaN until a window is full."""
    weight, gravity = 700.0, 9.81
    identifier = ActuatorIdentifier(STEP, weight, gravity)
    window = identifier.settings.window
    rng = np.random.default_rng(21)
    forces = rng.uniform(400.0, 1600.0, 3 * window)
    velocities = rng.uniform(-0.3, 0.3, 3 * window)
    for k, (force, velocity) in enumerate(zip(forces, velocities, strict=True)):
        identifier.update(np.array([force, 0.0, velocity, 0.0, 0.0]))
        identifier.record(100.0)
        if k < window:
            assert math.isnan(identifier.reconstructed), k
            continue
        f = forces[k - window:k + 1]
        mean_force = np.trapezoid(f, dx=1.0) / window
        rate = (velocities[k] - velocities[k - window]) / (window * STEP)
        expected = weight - mean_force - weight / gravity * rate
        assert identifier.reconstructed == pytest.approx(expected, rel=1e-12, abs=1e-9), k


@pytest.mark.parametrize("told", [0.0, 0.02, 0.033, 1.0])
def test_the_c_grid_is_every_lag_with_the_told_one_times_every_delay(told):
    """actuator_identification_grid: the lags (the told one joining them once), each once and
    sorted, times the delays, delay by delay; the told candidate is the told lag with no extra
    delay (the rule written out here with Python's sets, independently of the C)."""
    s = replace(IdentifierSettings(), time_constants=(0.04, 0.0, 0.02, 0.01), delays=(3, 0, 1))
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81, told, s)
    lags = sorted({0.04, 0.0, 0.02, 0.01, told})
    expected = [(tau, d) for d in (0, 1, 3) for tau in lags]
    assert [(c.time_constant, c.delay_steps) for c in identifier.candidates] == expected
    told_candidate = identifier.candidates[identifier.c_settings.told]
    assert (told_candidate.time_constant, told_candidate.delay_steps) == (told, 0)


def test_the_c_grid_needs_the_told_actuator_among_the_candidates():
    with pytest.raises(ValueError, match="told"):
        ActuatorIdentifier(STEP, 700.0, 9.81, 0.0, replace(IdentifierSettings(), delays=(1, 2)))
