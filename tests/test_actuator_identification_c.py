"""The actuator identification bank and the probe in C (controller/clib/csrc/
actuator_identification.c, actuator_probe.c) through their binding: a snapshot is the whole
state (a fresh instance continues from it bit for bit), the C sizes are refused by name, a
forged state is refused, non-finite inputs keep the outputs finite, and the lag's per-sample
blends are fmu_src.actuator's lag response and its exact sample mean."""

from __future__ import annotations

import ctypes
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import quad

from controller.estimation.actuator_identification import (
    RELATIVE_LAG_CHANGE,
    ActuatorAdaptation,
    ActuatorIdentifier,
    ActuatorProbe,
    IdentifiedActuator,
    IdentifierSettings,
    ProbeSettings,
    limits,
)
from fmu_src import hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters, lag_decay, lag_response
from fmu_src.leg import HoppingParameters
from tests.c_sanitized import run_sanitized
from tests.settings_ranges import check_range_case, range_cases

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


def header_reconstruction(forces: np.ndarray, velocities: np.ndarray, end: int, window: int,
                          weight: float, gravity: float) -> float:
    """The header's mean F_ac = W - mean F_T - (W / g) (V_k - V_k-M) / (M T_s) over samples
    end - M .. end [N], the mean of F_T the trapezoidal rule at unit spacing, halves at the ends
    (written out: numpy < 2 has no ``trapezoid``, and ``pyproject.toml`` allows numpy 1.26)."""
    f = forces[end - window:end + 1]
    mean_force = (f.sum() - 0.5 * (f[0] + f[-1])) / window
    rate = (velocities[end] - velocities[end - window]) / (window * STEP)
    return weight - mean_force - weight / gravity * rate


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
        expected = header_reconstruction(forces, velocities, k, window, weight, gravity)
        assert identifier.reconstructed == pytest.approx(expected, rel=1e-12, abs=1e-9), k


def test_the_c_bank_runs_clean_under_the_sanitizers_through_a_gap_in_the_measurements(
        tmp_path):
    """A non-finite and a held measurement each break the window (no reconstruction across
    them), with the window at max_window (6 of 6; 8 of 8 after the noise lengthened it: the
    means fill the state's tail to its last byte) and below it (3 of 8), in a state malloc'd to
    exactly actuator_identification_state_size, under AddressSanitizer/UBSan (a write one past
    the means lands past the allocation and shows nowhere else). The reconstructions are the
    header's window mean over the driver's closed-form samples (numpy here), the one M samples
    after the gap still the last before it; the ideal candidates predict the mean of their last
    M (2-sample-delayed) commands."""
    done = run_sanitized("actuator_identification", ["actuator_identification.c"], tmp_path)
    # (the report's head: the kind of error and the stack of the access)
    assert done.returncode == 0 and done.stderr == "", (
        f"exit code {done.returncode}:\n{done.stderr[:3000]}")
    k = np.arange(40)
    force, velocity = 800.0 + 13.0 * (k % 7) + 0.5 * k, 0.01 * (k % 5) - 0.002 * k
    command = 10.0 * (k % 9)   # (the driver's closed forms; samples 15 and 28 are the gaps)
    weight, gravity, gap = 700.0, 9.81, 15

    def reconstruction(end: int, window: int) -> float:
        return header_reconstruction(force, velocity, end, window, weight, gravity)

    lines = done.stdout.split("\n")[:-1]
    assert [int(line.split()[0]) for line in lines] == [6, 3, 8], done.stdout
    for line in lines:
        window, *numbers = line.split()
        m = int(window)
        before, held, after, final, ideal, delayed = map(float, numbers)
        assert before == pytest.approx(reconstruction(14, m), rel=1e-12), line
        assert held == before, line          # samples 16 .. 15 + M: no full window yet
        assert after == pytest.approx(reconstruction(gap + m + 1, m), rel=1e-12), line
        assert final == pytest.approx(reconstruction(39, m), rel=1e-12), line
        assert ideal == pytest.approx(command[40 - m:].mean(), rel=1e-14), line
        assert delayed == pytest.approx(command[38 - m:38].mean(), rel=1e-14), line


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


# -- the settings' ranges, written out by hand ---------------------------------------------------

#: (field, low, high, low inclusive, the refusal's allowed text): IdentifierSettings' ranges
#: of real numbers (the windows are counts: below).
_IDENTIFIER_RANGES = [
    ("memory", 0.0, 100.0, False, "(0, 100]"),
    ("min_squared_error", 0.0, 1e12, False, "(0, 1e+12]"),
    ("evidence_ratio", 0.0, 1.0, False, "(0, 1]"),
    ("reconstruction_noise", 0.0, 1e6, False, "(0, 1e+06] N"),
    ("significance", 0.0, 1e6, True, "[0, 1e+06]"),
]


@pytest.mark.parametrize("field, value, refusal", [
    ("window", 1, None), ("window", 1000, None),         # [1, the C bank's 1000] (AI_BAD_WINDOW)
    ("window", 0, "window = 0 is out of range (allowed: integer in [1, 1000])"),
    ("window", 1001, "window = 1001 is out of range (allowed: integer in [1, 1000])"),
    ("window", 2.5, "window = 2.5 is not an integer (allowed: integer in [1, 1000])"),
    ("window", True, "window = True is not a number (allowed: integer in [1, 1000])"),
    ("window", math.nan, "window = nan is out of range (allowed: integer in [1, 1000])"),
    ("max_window", 5, None), ("max_window", 1000, None),  # [window (5), 1000]
    ("max_window", 4, "max_window = 4 is out of range (allowed: integer in [5, 1000])"),
    ("max_window", 1001, "max_window = 1001 is out of range (allowed: integer in [5, 1000])"),
    ("max_window", 7.5, "max_window = 7.5 is not an integer (allowed: integer in [5, 1000])"),
])
def test_the_windows_are_whole_numbers_of_samples_the_c_bank_holds(field, value, refusal):
    """window in [1, 1000] and max_window in [window, 1000], counts (not a bool, not a
    fraction: ctypes would refuse those later with a TypeError), whole messages compared."""
    if refusal is None:
        settings = _identifier_settings(**{field: value})
        assert getattr(settings, field) == value
        ActuatorIdentifier(STEP, 700.0, 9.81, 0.0, settings)     # and the C bank takes them
        return
    with pytest.raises(ValueError) as refused:
        _identifier_settings(**{field: value})
    assert str(refused.value) == refusal


def _identifier_settings(**fields) -> IdentifierSettings:
    """IdentifierSettings, with room for the longest window when the window is at issue."""
    return IdentifierSettings(**({"max_window": 1000} if "window" in fields else {}), **fields)


@pytest.mark.parametrize("field, value, allowed", list(range_cases(_IDENTIFIER_RANGES)))
def test_the_identifier_settings_keep_their_ranges_and_name_what_they_refuse(field, value,
                                                                             allowed):
    """Each IdentifierSettings number at both ends of its range and just past each: accepted,
    or refused with the whole message (name, value, the allowed range and its unit)."""
    check_range_case(_identifier_settings, field, value, allowed)


_GRID_TEXT = "(allowed: a non-empty tuple of values in [0, 1] s)"
_DELAY_TEXT = "(allowed: a non-empty tuple of whole numbers of samples in [0, 100])"


@pytest.mark.parametrize("grids, refusal", [
    ({"time_constants": (0.0, 1.0)}, None),
    ({"time_constants": (1e-9,)}, None),
    ({"time_constants": ()}, f"time_constants = () {_GRID_TEXT}"),
    ({"time_constants": (0.0, math.nextafter(1.0, 2.0))},
     f"time_constants = (0.0, 1.0000000000000002) {_GRID_TEXT}"),
    ({"time_constants": (-1e-9, 0.01)}, f"time_constants = (-1e-09, 0.01) {_GRID_TEXT}"),
    ({"time_constants": (0.0, math.nan)}, f"time_constants = (0.0, nan) {_GRID_TEXT}"),
    ({"time_constants": (0.0, -math.inf)}, f"time_constants = (0.0, -inf) {_GRID_TEXT}"),
    ({"delays": (0, 100)}, None),
    ({"delays": (0.0, 3.0)}, None),
    ({"delays": ()}, f"delays = () {_DELAY_TEXT}"),
    ({"delays": (0, 101)}, f"delays = (0, 101) {_DELAY_TEXT}"),
    ({"delays": (-1, 0)}, f"delays = (-1, 0) {_DELAY_TEXT}"),
    ({"delays": (0, 1.5)}, f"delays = (0, 1.5) {_DELAY_TEXT}"),
    # 1024 = the C bank's candidates: 128 lags x 8 delays (a repeated value counts once)
    ({"time_constants": (*(i / 1000 for i in range(128)), 0.0), "delays": (*range(8), 7)}, None),
    ({"time_constants": tuple(i / 1000 for i in range(129)), "delays": tuple(range(8))},
     "time_constants x delays = 1032 candidates (allowed: at most 1024, the told lag included)"),
])
def test_the_identifier_settings_grids_are_refused_with_their_whole_message(grids, refusal):
    """The candidate grids: lags in [0, 1] s, whole delays in [0, the C bank's 100], at most
    the C bank's 1024 distinct lag x delay pairs; refused with the whole message."""
    if refusal is None:
        settings = IdentifierSettings(**grids)
        assert all(getattr(settings, name) == value for name, value in grids.items())
        return
    with pytest.raises(ValueError) as refused:
        IdentifierSettings(**grids)
    assert str(refused.value) == refusal


#: ProbeSettings' numbers (as above).
_PROBE_RANGES = [
    ("force", 0.0, 1e5, True, "[0, 100000] N"),
    ("noise_ratio", 0.0, 1e3, True, "[0, 1000]"),
    ("max_force", 0.0, 1e5, True, "[0, 100000] N"),
]


@pytest.mark.parametrize("field, value, allowed", list(range_cases(_PROBE_RANGES)))
def test_the_probe_settings_keep_their_ranges_and_name_what_they_refuse(field, value, allowed):
    check_range_case(ProbeSettings, field, value, allowed)


@pytest.mark.parametrize("samples, refusal", [
    (0, None), (1, None), (2 ** 31 - 1, None), (7.0, None),
    (True, "samples = True is not a number (allowed: integer in [0, 2147483647])"),
    (2.5, "samples = 2.5 is not an integer (allowed: integer in [0, 2147483647])"),
    (-1, "samples = -1 is out of range (allowed: integer in [0, 2147483647])"),
    (2 ** 31, "samples = 2147483648 is out of range (allowed: integer in [0, 2147483647])"),
    (math.nan, "samples = nan is out of range (allowed: integer in [0, 2147483647])"),
    (math.inf, "samples = inf is out of range (allowed: integer in [0, 2147483647])"),
])
def test_the_probe_length_is_a_whole_number_of_samples_a_c_int_holds(samples, refusal):
    """ProbeSettings.samples: a whole number >= 0 (not a bool), at most the C int's 2^31 - 1."""
    if refusal is None:
        assert ProbeSettings(samples=samples).samples == samples
        return
    with pytest.raises(ValueError) as refused:
        ProbeSettings(samples=samples)
    assert str(refused.value) == refusal


class _Arguments:
    """An identifier's constructor arguments read back (for check_range_case)."""

    def __init__(self, sample_time=STEP, body_weight=700.0, gravity=9.81,
                 told_time_constant=0.0) -> None:
        identifier = ActuatorIdentifier(sample_time, body_weight, gravity, told_time_constant)
        self.sample_time, self.body_weight = identifier.sample_time, identifier.body_weight
        self.gravity = identifier.gravity
        self.told_time_constant = identifier.told.time_constant


@pytest.mark.parametrize("field, value, allowed", list(range_cases([
    ("sample_time", 0.0, 1.0, False, "(0, 1]"),
    ("body_weight", 0.0, 1e5, False, "(0, 100000]"),
    ("gravity", 0.0, 100.0, False, "(0, 100]"),
    ("told_time_constant", 0.0, 1.0, True, "[0, 1] s"),
])))
def test_the_identifier_keeps_its_arguments_ranges_and_names_what_it_refuses(field, value,
                                                                             allowed):
    """T_s, W, g and the told lag, kept (read back from the C settings and state) or refused
    with the whole message."""
    check_range_case(_Arguments, field, value, allowed)


class _Weighed:
    """An identifier after set_body_weight, its W read back."""

    def __init__(self, body_weight: float) -> None:
        identifier = ActuatorIdentifier(STEP, 700.0, 9.81)
        identifier.set_body_weight(body_weight)
        self.body_weight = identifier.body_weight


class _Noisy:
    """An identifier after set_measurement_noise (the other sigma 0), its sigmas as given."""

    def __init__(self, force_sigma: float = 0.0, velocity_sigma: float = 0.0) -> None:
        ActuatorIdentifier(STEP, 700.0, 9.81).set_measurement_noise(force_sigma, velocity_sigma)
        self.force_sigma, self.velocity_sigma = force_sigma, velocity_sigma


@pytest.mark.parametrize("field, value, allowed", list(range_cases([
    ("body_weight", 0.0, 1e5, False, "(0, 100000] N")])))
def test_a_carried_load_keeps_the_body_weight_range(field, value, allowed):
    check_range_case(_Weighed, field, value, allowed)


@pytest.mark.parametrize("field, value, allowed", list(range_cases([
    ("force_sigma", 0.0, 1e5, True, "[0, 100000] N"),
    ("velocity_sigma", 0.0, 100.0, True, "[0, 100] m/s"),
])))
def test_the_measurement_noise_keeps_its_ranges(field, value, allowed):
    check_range_case(_Noisy, field, value, allowed)


@pytest.mark.parametrize("window", [True, 0, -2, 2.5])
def test_the_reconstruction_variance_wants_a_whole_window(window):
    with pytest.raises(ValueError) as refused:
        ActuatorIdentifier(STEP, 700.0, 9.81).reconstruction_variance(window, 1.0, 0.0)
    assert str(refused.value) == (f"window = {window!r} (allowed: a whole number of samples "
                                  ">= 1)")


# -- what the binding hands to C, read back -----------------------------------------------------
def test_the_c_settings_are_the_arguments_and_the_settings_with_the_headers_derived_fields():
    """Every field of ActuatorIdentificationSettings from the arguments and IdentifierSettings
    (each a value of its own), and the derived ones by the header: f = exp(-T_s / memory),
    commands_kept = the longest delay + 1, each candidate's exp(-T_s / tau) and
    (tau / T_s)(1 - exp(-T_s / tau)) (0 and 0 for tau = 0)."""
    s = IdentifierSettings(time_constants=(0.0, 0.01, 0.03), delays=(0, 2, 7), window=6,
                           memory=0.7, min_squared_error=3.1e4, evidence_ratio=0.3,
                           max_window=40, reconstruction_noise=27.0, significance=4.5)
    sample_time, weight, gravity, told = 2e-3, 712.0, 9.7, 0.02
    c = ActuatorIdentifier(sample_time, weight, gravity, told, s).c_settings
    assert (c.window, c.max_window, c.sample_time, c.gravity, c.told_body_weight) == (
        6, 40, sample_time, gravity, weight)
    assert (c.memory, c.min_squared_error, c.evidence_ratio, c.reconstruction_noise,
            c.significance) == (0.7, 3.1e4, 0.3, 27.0, 4.5)
    assert c.n_candidates == 12 and c.commands_kept == 8
    assert c.forget == pytest.approx(math.exp(-sample_time / 0.7), rel=1e-15)
    lags = (0.0, 0.01, 0.02, 0.03)
    assert [(c.time_constant[i], c.delay_steps[i]) for i in range(12)] == [
        (tau, d) for d in (0, 2, 7) for tau in lags]
    for i in range(12):
        tau = c.time_constant[i]
        decay = math.exp(-sample_time / tau) if tau else 0.0
        fraction = tau / sample_time * (1.0 - decay) if tau else 0.0
        assert c.decay[i] == pytest.approx(decay, rel=1e-14, abs=0.0)
        assert c.mean_fraction[i] == pytest.approx(fraction, rel=1e-13, abs=0.0)


def test_the_probe_c_settings_are_the_probe_settings():
    c = ActuatorProbe(ProbeSettings(force=120.0, samples=7, noise_ratio=9.5,
                                    max_force=333.0)).c_settings
    assert (c.force, c.samples, c.noise_ratio, c.max_force, c.reserved) == (
        120.0, 7, 9.5, 333.0, 0)


@pytest.mark.parametrize("force_max, sigma", [(1000.0, 0.0), (100.0, 0.0), (1000.0, 5.0),
                                              (1000.0, 20.0), (1000.0, 60.0), (250.0, 60.0)])
def test_the_probe_sends_the_headers_force_for_its_samples_once_calibrated(force_max, sigma):
    """F_probe = min(max(force, min(noise_ratio sigma_r, max_force)), F_max) (sigma_r > 0),
    min(force, F_max) (sigma_r = 0), for ``samples`` samples from the first calibrated one,
    then nothing; nothing before the calibration."""
    s = ProbeSettings(force=150.0, samples=3, noise_ratio=12.0, max_force=400.0)
    probe = ActuatorProbe(s)
    assert [probe.command(False, force_max, sigma) for _ in range(2)] == [None, None]
    expected = (min(max(150.0, min(12.0 * sigma, 400.0)), force_max) if sigma
                else min(150.0, force_max))
    commands = [probe.command(True, force_max, sigma) for _ in range(5)]
    assert commands == [expected] * 3 + [None, None]
    probe.reset()
    assert probe.command(True, force_max, sigma) == expected


def _reconstruction_variance(window, force_sigma, velocity_sigma, weight=700.0, gravity=9.81,
                             sample_time=STEP):
    """sigma_r^2(M) = sigma_F^2 (M - 1/2) / M^2 + 2 (W / g)^2 sigma_V^2 / (M T_s)^2 (the
    header)."""
    return (force_sigma ** 2 * (window - 0.5) / window ** 2
            + 2.0 * (weight / gravity) ** 2 * velocity_sigma ** 2 / (window * sample_time) ** 2)


@pytest.mark.parametrize("window, force_sigma, velocity_sigma", [
    (1, 3.0, 0.0), (5, 3.0, 0.0), (5, 0.0, 2e-4), (17, 4.0, 1e-4)])
def test_the_reconstruction_variance_is_the_headers(window, force_sigma, velocity_sigma):
    identifier = ActuatorIdentifier(2e-3, 650.0, 9.7)
    assert identifier.reconstruction_variance(window, force_sigma, velocity_sigma) == (
        pytest.approx(_reconstruction_variance(window, force_sigma, velocity_sigma, 650.0, 9.7,
                                               2e-3), rel=1e-13))


@pytest.mark.parametrize("force_sigma, velocity_sigma", [(0.0, 0.0), (20.0, 0.0), (60.0, 0.0),
                                                         (30.0, 4e-4), (500.0, 0.0)])
def test_the_noise_window_is_the_shortest_whose_noise_is_within_reconstruction_noise(
        force_sigma, velocity_sigma):
    """The window: the shortest M from window to max_window with sigma_r(M) <=
    reconstruction_noise (max_window if none), sigma_r^2 the noise variance (the header);
    the settings' other fields stay."""
    s = replace(IdentifierSettings(), window=4, max_window=30, reconstruction_noise=10.0)
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81, 0.0, s)
    identifier.set_measurement_noise(force_sigma, velocity_sigma)
    fits = [m for m in range(4, 31)
            if _reconstruction_variance(m, force_sigma, velocity_sigma) <= 10.0 ** 2]
    window = fits[0] if fits else 30
    assert identifier.settings == replace(s, window=window)
    assert identifier.noise_variance == pytest.approx(
        _reconstruction_variance(window, force_sigma, velocity_sigma), rel=1e-13, abs=0.0)


def test_the_applied_force_defaults_to_the_identified_actuators():
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81, 0.0)
    _run(identifier, _stream(0.12))
    assert identifier.identified != identifier.told
    forces = {identifier.applied_force(c) for c in identifier.candidates}
    assert len(forces) > 2
    assert identifier.applied_force() == identifier.applied_force(identifier.identified)
    assert identifier.applied_force(identifier.told) != identifier.applied_force()


# -- the refusals' whole messages ---------------------------------------------------------------
def test_the_c_grids_refusals_name_what_it_refused():
    told_first = "time_constants x delays with told_time_constant = "
    rest = "allowed: at most 1024 candidates, delay 0 among the delays)"
    with pytest.raises(ValueError) as refused:
        ActuatorIdentifier(STEP, 700.0, 9.81, 0.0, replace(IdentifierSettings(), delays=(1, 2)))
    assert str(refused.value) == f"{told_first}0.0 s: the C bank refused them (told; {rest}"
    full = IdentifierSettings(time_constants=tuple(i / 1000 for i in range(128)),
                              delays=tuple(range(8)))
    with pytest.raises(ValueError) as refused:
        ActuatorIdentifier(STEP, 700.0, 9.81, 0.5, full)
    assert str(refused.value) == (f"{told_first}0.5 s: the C bank refused them (n_candidates; "
                                  f"{rest}")


@pytest.mark.parametrize("field, bad, name", [("memory", 0.0, "a number"), ("window", 0, "window"),
                                              ("window", 60, "window")])
def test_the_c_banks_refusal_of_its_settings_names_them(field, bad, name):
    """Settings the binding's checks did not see (set past them) are the C bank's to refuse:
    EstimationLibraryError naming the C's reason."""
    from controller.clib import EstimationLibraryError
    settings = IdentifierSettings()
    object.__setattr__(settings, field, bad)
    with pytest.raises(EstimationLibraryError) as refused:
        ActuatorIdentifier(STEP, 700.0, 9.81, 0.0, settings)
    assert str(refused.value) == ("actuator identification: the C bank refused its settings "
                                  f"({name})")


@pytest.mark.parametrize("offset, value, name", [
    (32, np.int32(10 ** 6), "window"), (36, np.int32(10 ** 6), "identified"),
    (44, np.int32(-3), "the ring heads and counts"),
    (0, np.float64(-1.0), "body_weight, noise_variance or weight")])
def test_a_forged_identifier_state_is_refused_by_the_field_the_c_check_names(offset, value, name):
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81)
    _run(identifier, _stream(0.03))
    before = identifier.snapshot()
    forged = before.copy()
    raw = np.frombuffer(value.tobytes(), dtype=np.uint8)
    forged[offset:offset + raw.size] = raw
    with pytest.raises(ValueError) as refused:
        identifier.restore(forged)
    assert str(refused.value) == (f"identifier state: {name} out of range (allowed: a snapshot "
                                  "of an identifier built alike)")
    assert identifier.snapshot().tobytes() == before.tobytes()


def test_a_forged_probe_state_is_refused_with_the_probes_length():
    probe = ActuatorProbe(ProbeSettings(samples=6))
    assert probe.command(True, 1000.0) == 150.0
    before = probe.snapshot()
    with pytest.raises(ValueError) as refused:
        probe.restore(np.frombuffer(np.int32([7, 0]).tobytes(), dtype=np.uint8))
    assert str(refused.value) == ("probe state: samples left out of range (allowed: -1 to 6, "
                                  "a snapshot of a probe built alike)")
    assert probe.snapshot().tobytes() == before.tobytes()
    probe.restore(np.frombuffer(np.int32([6, 0]).tobytes(), dtype=np.uint8))
    assert [probe.command(True, 1000.0) for _ in range(7)] == [150.0] * 6 + [None]


def test_the_defaults_are_an_ideal_told_actuator_and_exact_measurements():
    """Without a told lag the told actuator is the ideal one (tau 0, no extra delay); without a
    noise the probe sends its force even where noise_ratio x 1 N would exceed it."""
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81)
    assert identifier.told == IdentifiedActuator(0.0, 0) == identifier.identified
    assert len(identifier.candidates) == 19 * 6       # the default grids, 0 among the lags
    assert identifier.settings == IdentifierSettings()
    assert ActuatorProbe(ProbeSettings(force=5.0)).command(True, 1000.0) == 5.0
    assert ActuatorProbe(ProbeSettings(force=5.0)).command(True, 1000.0, 1.0) == 12.0


# -- the adaptation's C settings, with stand-ins for the NMPCs -----------------------------------
class _StandInNmpc:
    """What ActuatorAdaptation reads of an NMPC (its actuator model, sample time, slope
    parameter, told delay and run-time values) and the two calls reset_controllers makes."""

    def __init__(self, actuator_model: str = "lag", slope: bool = True,
                 delay: float = 0.004, sample_time: float = 2e-3) -> None:
        self.settings = SimpleNamespace(actuator_model=actuator_model, sample_time=sample_time,
                                        force_velocity_slope_parameter=slope)
        self.model = SimpleNamespace(actuator=SimpleNamespace(delay=delay))
        self.runtime = object()
        self.calls: list[tuple] = []

    def set_runtime(self, runtime) -> None:
        self.calls.append(("set_runtime", runtime))

    def reset(self, **options) -> None:
        self.calls.append(("reset", options))


def _adaptation(delays=(0, 1, 2, 3, 4, 5), told_delay_steps=3, lag_offset=None, probe=None,
                same=False, slope=True):
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81, 0.0,
                                    replace(IdentifierSettings(), delays=delays))
    lag = _StandInNmpc(slope=slope)
    start = lag if same else _StandInNmpc("ideal")
    adaptation = ActuatorAdaptation(identifier, start, lag, lag_offset, told_delay_steps, probe)
    return adaptation, identifier, start, lag


@pytest.mark.parametrize("slope", [True, False])
def test_the_adaptations_c_settings_are_its_parts_and_the_lag_nmpcs_numbers(slope):
    """RobustAdaptationSettings: the identifier's, the probe's and the lag offset estimator's
    addresses, the two NMPCs' ops (sharing one sample), the lag NMPC's told delay and T_s,
    the representable lag and delay (fmu_src.actuator: 1 s, 0.1 s), the relative lag change
    (0.2), the told delay steps, n_sent = told steps + the longest candidate delay + 1, and
    whether the lag NMPC takes the slope."""
    probe = ActuatorProbe(ProbeSettings(force=90.0))
    offset = SimpleNamespace(c_arguments=(4096, 8192))   # only kept: the reset leaves it
    adaptation, identifier, start, lag = _adaptation(told_delay_steps=3, lag_offset=offset,
                                                     probe=probe, slope=slope)
    assert (adaptation.identifier, adaptation.probe, adaptation.controller,
            adaptation.lag_controller, adaptation.lag_offset) == (identifier, probe, start, lag,
                                                                  offset)
    assert adaptation.start_ops.controller is start and adaptation.lag_ops.controller is lag
    assert adaptation.lag_ops.sample is adaptation.start_ops.sample
    c = adaptation.c_settings
    assert (c.identifier_settings, c.identifier) == identifier.c_arguments
    assert (c.probe_settings, c.probe) == probe.c_arguments
    assert (c.start, c.lag) == (adaptation.start_ops.address, adaptation.lag_ops.address)
    assert c.start != c.lag
    assert (c.lag_offset_settings, c.lag_offset) == (4096, 8192)
    assert (c.told_delay, c.sample_time, c.max_time_constant, c.max_delay) == (
        0.004, 2e-3, 1.0, 0.1)
    assert c.relative_lag_change == RELATIVE_LAG_CHANGE == 0.2
    assert (c.told_delay_steps, c.n_sent, c.lag_has_slope, c.reserved) == (
        3, 9, 1 if slope else 0, 0)
    assert adaptation.told_delay_steps == 3 and adaptation.sent == [0.0] * 9
    assert adaptation.c_arguments[0] == ctypes.addressof(c)
    assert adaptation.switched_at is None and adaptation.running is start
    adaptation.reset_controllers()   # the lag NMPC back to its run-time values, its plan gone
    assert lag.calls == [("set_runtime", lag.runtime), ("reset", {"keep_warm_start": True})]


def test_an_adaptation_without_a_lag_offset_or_a_probe_gets_none_and_a_default_probe():
    adaptation = _adaptation()[0]
    assert adaptation.lag_offset is None
    assert (adaptation.c_settings.lag_offset_settings, adaptation.c_settings.lag_offset) == (
        None, None)
    assert adaptation.probe.settings == ProbeSettings()
    assert (adaptation.c_settings.probe_settings, adaptation.c_settings.probe) == (
        adaptation.probe.c_arguments)


def test_an_adaptation_whose_lag_nmpc_is_the_start_one_shares_its_ops_and_runs_it_at_once():
    adaptation, _, start, lag = _adaptation(same=True)
    assert start is lag and adaptation.lag_ops is adaptation.start_ops
    assert adaptation.c_settings.lag == adaptation.c_settings.start
    assert adaptation.switched_at == 0 and adaptation.running is lag
    adaptation.reset_controllers()
    assert lag.calls == [("set_runtime", lag.runtime)]


@pytest.mark.parametrize("delays, told_delay_steps, n_sent", [
    ((0,), 0, 1), ((0,), 127, 128), ((0, 5), 122, 128), ((0, 2), 0, 3)])
def test_the_adaptation_keeps_from_one_to_the_c_states_128_commands(delays, told_delay_steps,
                                                                    n_sent):
    adaptation = _adaptation(delays=delays, told_delay_steps=told_delay_steps)[0]
    assert adaptation.c_settings.n_sent == n_sent == len(adaptation.sent)


@pytest.mark.parametrize("delays, told_delay_steps, most", [
    ((0,), 128, 127), ((0, 5), 123, 122), ((0,), -1, 127), ((0, 3), -5, 124)])
def test_the_adaptation_refuses_more_commands_in_flight_than_the_c_state_holds(
        delays, told_delay_steps, most):
    with pytest.raises(ValueError) as refused:
        _adaptation(delays=delays, told_delay_steps=told_delay_steps)
    assert str(refused.value) == (f"told_delay_steps = {told_delay_steps!r} (allowed: at most "
                                  f"{most} samples with these candidate delays)")


def test_the_adaptation_wants_a_lag_nmpc_to_hand_over_to():
    identifier = ActuatorIdentifier(STEP, 700.0, 9.81)
    for model in ("ideal", "LAG"):
        with pytest.raises(ValueError) as refused:
            ActuatorAdaptation(identifier, _StandInNmpc("ideal"), _StandInNmpc(model), None, 0)
        assert str(refused.value) == (f"lag_controller: actuator_model = {model!r} (allowed: "
                                      "'lag')")
