"""The dF_T/dt offset estimator's C port (controller/clib/csrc/force_rate_offset.c through
controller/estimation/offset.py): a snapshot continues bit for bit in a fresh instance, sizes
the C code does not hold are refused by name, and non-finite inputs leave the outputs finite."""

from __future__ import annotations

import ctypes
import math
from types import SimpleNamespace

import numpy as np
import pytest

from controller import clib
from controller.configurations.variants import make_nmpc
from controller.estimation.offset import EstimatorSettings, ForceRateOffsetEstimator
from fmu_src import leg
from fmu_src.fmi import state_format
from fmu_src.leg import HoppingParameters
from tests.settings_ranges import check_range_case, range_cases


@pytest.fixture(scope="module")
def robust():
    """The robust configuration: its ideal-actuator NMPC (5 states) and the actuator-aware
    one it hands over to (the "lag" model: 6 states)."""
    controller = make_nmpc("robust", deadline=None)
    yield controller
    controller.close()


def _nmpcs(robust) -> dict:
    return {"ideal": robust.nmpc, "lag": robust.adaptation.lag_controller}


def _samples(count: int, seed: int) -> list[tuple[np.ndarray, float, float]]:
    """Measurements near standing (F_T 0.5-2 kN, some flight samples below active_force), a
    command and the applied force [N]."""
    plant = HoppingParameters()
    x = leg.standing_state(plant)
    standing = np.append(leg.fiber_state_to_force_state(x, plant), 0.0)
    rng = np.random.default_rng(seed)
    samples = []
    for k in range(count):
        m = standing.copy()
        m[0] = 10.0 if k % 17 == 16 else rng.uniform(500.0, 2000.0)
        m[1] += rng.normal(0.0, 0.005)
        m[2] = rng.normal(0.0, 0.2)
        m[3], m[4] = rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)
        samples.append((m, float(rng.uniform(0.0, 800.0)), float(rng.uniform(0.0, 800.0))))
    return samples


def _run(estimator: ForceRateOffsetEstimator, model: np.ndarray,
         samples: list[tuple[np.ndarray, float, float]]) -> list[tuple[float, ...]]:
    out = []
    for m, command, applied in samples:
        offset = estimator.update(m)
        estimator.predict(m, command, model, applied)
        out.append((offset, estimator.offset, estimator.prediction, estimator.filtered_force,
                    estimator.last_error))
    return out


@pytest.mark.parametrize("variant", ["ideal", "lag"])
@pytest.mark.parametrize("force_sigma", [0.0, 15.0])
def test_a_snapshot_continues_bit_for_bit_in_a_fresh_instance(robust, variant, force_sigma):
    nmpc = _nmpcs(robust)[variant]
    settings = EstimatorSettings(min_offset=None, process_noise=1e6)
    first = ForceRateOffsetEstimator(nmpc, settings)
    first.set_measurement_noise(force_sigma)
    samples = _samples(120, seed=4)
    _run(first, nmpc.model_vector, samples[:60])
    assert math.isfinite(first.prediction)   # one pending
    # through the FMU state format (fmi2SerializeFMUstate: plain data only)
    _, _, decoded = state_format.decode(state_format.encode("offset", None,
                                                            {"s": first.snapshot()}))
    fresh = ForceRateOffsetEstimator(nmpc, settings)   # its noise: 0 until restored
    fresh.restore(decoded["s"])
    assert fresh.force_sigma == force_sigma and fresh.gain == first.gain
    assert _run(fresh, nmpc.model_vector, samples[60:]) == _run(first, nmpc.model_vector,
                                                                samples[60:])
    assert first.offset != 0.0


def test_the_lag_models_prediction_uses_the_applied_force(robust):
    """The sixth state entry reaches the generated function of the "lag" model only."""
    m, command, _ = _samples(1, seed=2)[0]
    predictions = {}
    for variant, nmpc in _nmpcs(robust).items():
        estimator = ForceRateOffsetEstimator(nmpc)
        for applied in (0.0, 600.0):
            estimator.predict(m, command, nmpc.model_vector, applied)
            predictions[variant, applied] = estimator.prediction
    assert predictions["ideal", 0.0] == predictions["ideal", 600.0]
    assert predictions["lag", 0.0] != predictions["lag", 600.0]
    lag = ForceRateOffsetEstimator(_nmpcs(robust)["lag"])
    lag.predict(m, command, _nmpcs(robust)["lag"].model_vector)    # no applied force given: 0 N
    assert lag.prediction == predictions["lag", 0.0]


def test_a_fresh_estimator_takes_the_measurements_as_exact(robust):
    """Until set_measurement_noise is called (the standing calibration measures the noise),
    sigma_F = 0: the filtered force is the measured one (G = 1) and nothing is shrunk."""
    estimator = ForceRateOffsetEstimator(robust.nmpc)
    assert (estimator.force_sigma, estimator.force_gain, estimator.offset_noise) == (0.0, 1.0, 0.0)


def test_sizes_the_c_code_does_not_hold_are_refused_by_name(robust):
    seven = SimpleNamespace(formulation=SimpleNamespace(n_state=7, settings=None))
    with pytest.raises(ValueError) as refused:
        ForceRateOffsetEstimator(seven)   # type: ignore[arg-type]
    assert str(refused.value) == "n_state = 7 is out of range (allowed: [1, 6])"
    none = SimpleNamespace(formulation=SimpleNamespace(n_state=0, settings=None))
    with pytest.raises(ValueError) as refused:
        ForceRateOffsetEstimator(none)   # type: ignore[arg-type]
    assert str(refused.value) == "n_state = 0 is out of range (allowed: [1, 6])"
    estimator = ForceRateOffsetEstimator(robust.nmpc)
    m, command, applied = _samples(1, seed=1)[0]
    short = robust.nmpc.model_vector[:-1]
    with pytest.raises(ValueError, match="model_vector has shape"):
        estimator.predict(m, command, short, applied)
    with pytest.raises(ValueError, match=r"^force_sigma = 200000.0 is out of range \(allowed: "
                                         r"\[0, 100000\] N\)$"):
        estimator.set_measurement_noise(2e5)
    with pytest.raises(ValueError, match=r"^force_sigma = 100000.00000000001 is out of range"):
        estimator.set_measurement_noise(math.nextafter(1e5, math.inf))
    estimator.set_measurement_noise(1e5)
    estimator.set_measurement_noise(0.0)
    with pytest.raises(ValueError, match="state has 3 bytes"):
        estimator.restore(b"abc")
    with pytest.raises(ValueError, match="state has dtype float64"):
        estimator.restore(np.zeros(8))


def test_the_c_code_refuses_a_bad_noise_itself(robust):
    """The C entry point (what the native FMU calls) checks sigma_F too: -1, state unchanged."""
    estimator = ForceRateOffsetEstimator(robust.nmpc)
    estimator.set_measurement_noise(15.0)
    before = estimator.snapshot()
    set_noise = clib.declare("force_rate_offset_set_measurement_noise", ctypes.c_int,
                             ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double)
    for bad in (math.nan, -1.0, math.inf, 1e6):
        assert set_noise(*estimator.c_arguments, bad) == -1
    assert np.array_equal(estimator.snapshot(), before)


def test_non_finite_inputs_leave_the_outputs_finite(robust):
    for variant, nmpc in _nmpcs(robust).items():
        estimator = ForceRateOffsetEstimator(nmpc)
        estimator.set_measurement_noise(15.0)
        model = nmpc.model_vector
        good = _samples(30, seed=3)
        _run(estimator, model, good)
        offset = estimator.offset
        m, command, applied = good[0]
        for bad in (math.nan, math.inf, -math.inf):
            for entry in range(5):
                broken = m.copy()
                broken[entry] = bad
                estimator.predict(broken, command, model, applied)
                assert math.isnan(estimator.prediction), (variant, entry, bad)
                assert estimator.update(m) == estimator.nmpc_offset
                assert estimator.offset == offset   # no prediction: no correction
            for acting, at_start in ((bad, applied), (command, bad)):
                estimator.predict(m, acting, model, at_start)
                assert math.isnan(estimator.prediction), (variant, acting, at_start)
            estimator.predict(m, command, model, applied)
            assert math.isfinite(estimator.update(np.full(5, bad)))   # a lost force sample
            assert math.isnan(estimator.prediction) and estimator.offset == offset
        huge = m.copy()
        huge[0] = 1e308
        estimator.predict(huge, 1e308, model, 1e308)
        assert math.isfinite(estimator.update(m)) and math.isfinite(estimator.offset)
        assert math.isfinite(estimator.time_constant) and math.isfinite(estimator.nmpc_offset)


# -- the header's formulas, worked by hand (csrc/force_rate_offset.h) ---------------------------
def _state_doubles(estimator: ForceRateOffsetEstimator) -> np.ndarray:
    """The C state's eight doubles (offset, prediction, last_error, filtered_force,
    force_sigma, force_gain, gain, offset_noise), a copy."""
    return estimator.snapshot().view(np.float64).copy()


def _with_offset(estimator: ForceRateOffsetEstimator, offset: float) -> None:
    """Set d [N/s] in the C state (the struct's first double)."""
    doubles = _state_doubles(estimator)
    doubles[0] = offset
    estimator.restore(doubles.view(np.uint8))


@pytest.mark.parametrize("force_sigma", [3.0, 15.0, 60.0])
def test_the_noisy_force_filter_has_the_headers_steady_state_gains(robust, force_sigma):
    """G = P / (P + sigma_F^2) with P = (q_F + sqrt(q_F^2 + 4 q_F sigma_F^2)) / 2, and
    sigma_d = sqrt(w / (2 - w) r_y) / T_s with r_y = r + P + sigma_F^2, w = K T_s; K the limit of
    the scalar Riccati recursion iterated here in numpy."""
    settings = EstimatorSettings()
    estimator = ForceRateOffsetEstimator(robust.nmpc, settings)
    estimator.set_measurement_noise(force_sigma)
    q_f, variance, h = settings.prediction_noise, force_sigma ** 2, estimator.sample_time
    prior = 0.5 * (q_f + np.sqrt(q_f ** 2 + 4.0 * q_f * variance))
    assert estimator.force_gain == pytest.approx(prior / (prior + variance), rel=1e-12, abs=0)
    assert 0.0 < estimator.force_gain < 1.0
    r_y = settings.measurement_noise + prior + variance
    p = 0.0
    for _ in range(2000):   # Riccati of d_k+1 = d_k + w, y = h d + v: the gain's limit
        p_prior = p + settings.process_noise
        k = p_prior * h / (h * h * p_prior + r_y)
        p = p_prior * (1.0 - k * h)
    assert estimator.gain == pytest.approx(k, rel=1e-9, abs=0)
    w = min(k * h, 1.0)
    assert estimator.offset_noise == pytest.approx(np.sqrt(w / (2.0 - w) * r_y) / h, rel=1e-9,
                                                   abs=0)


def test_the_nmpc_offset_is_the_estimate_shrunk_towards_zero(robust):
    """noise_sigmas sigma_d is taken off |d|; a d inside that allowance gives exactly 0."""
    settings = EstimatorSettings(min_offset=None)
    estimator = ForceRateOffsetEstimator(robust.nmpc, settings)
    estimator.set_measurement_noise(15.0)
    allowance = settings.noise_sigmas * estimator.offset_noise
    assert allowance > 0.0
    for offset in (0.5 * allowance, -0.5 * allowance, 0.999 * allowance):
        _with_offset(estimator, offset)
        assert estimator.nmpc_offset == 0.0, offset
    for offset in (allowance + 40.0, -(allowance + 40.0)):
        _with_offset(estimator, offset)
        assert estimator.nmpc_offset == pytest.approx(math.copysign(40.0, offset), rel=1e-9)


def test_a_force_without_a_prediction_is_taken_as_measured(robust):
    """With noise (G < 1) but no pending prediction (the first sample, one after a lost one)
    there is nothing to blend with: F_hat is the measured F_T, not NaN."""
    estimator = ForceRateOffsetEstimator(robust.nmpc)
    estimator.set_measurement_noise(15.0)
    assert estimator.force_gain < 1.0 and math.isnan(estimator.prediction)
    estimator.update(np.array([1234.5, 0.0, 0.0, 0.5, 0.5]))
    assert estimator.filtered_force == 1234.5


@pytest.mark.parametrize("measured", [60.1, 10.3])
def test_an_exact_measurement_is_the_filtered_force_bit_for_bit(robust, measured):
    """sigma_F = 0 (set back after a noisy one): G = 1 and F_hat = F_T itself, not the blend
    F_pred + 1 (F_T - F_pred), which rounds away from F_T when the two are more than a factor 2
    apart (closer, F_T - F_pred is exact); measured forces above and below active_force (50 N),
    after a real prediction of ~1.9 kN."""
    estimator = ForceRateOffsetEstimator(robust.nmpc)
    estimator.set_measurement_noise(15.0)
    estimator.set_measurement_noise(0.0)
    assert (estimator.force_sigma, estimator.force_gain) == (0.0, 1.0)
    m, command, applied = _samples(1, seed=4)[0]
    estimator.predict(m, command, robust.nmpc.model_vector, applied)
    prediction = estimator.prediction
    # the pair shows the rounding: a blend with G = 1 would not be the measured force
    assert prediction + (measured - prediction) != measured, prediction
    estimator.update(np.array([measured, m[1], m[2], m[3], m[4]]))
    assert estimator.filtered_force == measured


@pytest.mark.parametrize("variant", ["ideal", "lag"])
def test_the_prediction_is_the_inner_models_step_from_the_measured_state(robust, variant):
    """F_pred = Phi_F(z, u, e, model) + d T_s with z the NLP's scaled state [F_T, L_MT, V_MT, a,
    command (, applied)], evaluated here by CasADi's own virtual machine (not the C)."""
    nmpc = _nmpcs(robust)[variant]
    f = nmpc.formulation
    estimator = ForceRateOffsetEstimator(nmpc, EstimatorSettings(min_offset=None))
    _with_offset(estimator, 250.0)
    for m, command, applied in _samples(6, seed=7):
        estimator.predict(m, command, nmpc.model_vector, applied)
        physical = np.array([max(m[0], f.settings.min_tendon_force), m[1], m[2],
                             min(max(m[3], 0.0), 1.0), command, applied])[:f.n_state]
        z = np.asarray(f.scale_state(physical), dtype=float).ravel()
        u = command / f.settings.actuator_force_scale
        e = min(max(m[4], 0.0), 1.0)
        # the formulation's own one-interval step, evaluated by CasADi (not the compiled code)
        force = float(f.step_function(z, u, e, nmpc.model_vector)[0]) * f.settings.variable_force_scale
        assert estimator.prediction == pytest.approx(force + 250.0 * estimator.sample_time,
                                                     rel=1e-12, abs=1e-9)


def test_an_error_of_the_generated_code_is_returned(robust):
    """force_rate_offset_predict hands the generated function's non-zero status back (the
    binding raises on it) and leaves no prediction."""
    estimator = ForceRateOffsetEstimator(robust.nmpc)
    real = clib.EstFunction.from_address(estimator.c_next_tendon_force)
    eval_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                 ctypes.c_void_p, ctypes.c_int)
    failing_eval = eval_type(lambda arg, res, iw, w, mem: 3)
    failing = clib.EstFunction(ctypes.cast(failing_eval, ctypes.c_void_p).value, real.arg,
                               real.res, real.iw, real.w)
    predict = clib.declare("force_rate_offset_predict", ctypes.c_int, ctypes.c_void_p,
                           ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double,
                           ctypes.c_void_p, ctypes.c_double)
    m, command, applied = _samples(1, seed=5)[0]
    measurement = np.ascontiguousarray(m, dtype=float)
    model = np.ascontiguousarray(robust.nmpc.model_vector, dtype=float)
    status = predict(*estimator.c_arguments, ctypes.addressof(failing), measurement.ctypes.data,
                     command, model.ctypes.data, applied)
    assert status == 3
    assert math.isnan(estimator.prediction)


# -- the settings' ranges, written out by hand ---------------------------------------------------

#: (field, low, high, low inclusive, the refusal's allowed text): EstimatorSettings' ranges.
_RANGES = [
    ("process_noise", 0.0, 1e20, False, "(0, 1e+20]"),
    ("measurement_noise", 0.0, 1e12, False, "(0, 1e+12]"),
    ("max_offset", 0.0, 1e9, True, "[0, 1e+09] N/s"),
    ("active_force", 0.0, 1e6, True, "[0, 1e+06] N"),
    ("decay", 0.0, 1.0, True, "[0, 1]"),
    ("prediction_noise", 0.0, 1e12, False, "(0, 1e+12] N^2"),
    ("noise_sigmas", 0.0, 100.0, True, "[0, 100]"),
    ("min_offset", -5e4, 5e4, True, "[-50000, 50000] N/s"),     # [-max_offset, max_offset]
]


@pytest.mark.parametrize("field, value, allowed", list(range_cases(_RANGES)))
def test_the_settings_keep_their_ranges_and_name_what_they_refuse(field, value, allowed):
    """Each EstimatorSettings field at both ends of its range and just past each: accepted, or
    refused with the whole message (name, value, the allowed range and its unit)."""
    check_range_case(EstimatorSettings, field, value, allowed)


def test_min_offset_may_be_none_and_its_range_follows_max_offset():
    assert EstimatorSettings(min_offset=None).min_offset is None
    assert EstimatorSettings(max_offset=10.0, min_offset=-10.0).min_offset == -10.0
    with pytest.raises(ValueError) as refused:
        EstimatorSettings(max_offset=10.0, min_offset=-10.5)
    assert str(refused.value) == ("min_offset = -10.5 is out of range (allowed: [-10, 10] N/s)")


@pytest.mark.parametrize("variant", ["ideal", "lag"])
def test_the_c_settings_carry_every_setting(robust, variant):
    """The C struct (what C runs and what a native build writes as constants) holds each
    setting under its own name, min_offset given or -max_offset when None, and the inner
    model's sizes, scales and sample time: every value differs from its default and from the
    others, so a field left out (C keeps 0) or two swapped show."""
    nmpc = _nmpcs(robust)[variant]
    f = nmpc.formulation
    n = f.n_state
    assert n == {"ideal": 5, "lag": 6}[variant]
    chosen = dict(process_noise=3.0e6, measurement_noise=7.0, max_offset=4.0e4,
                  active_force=321.0, decay=0.25, prediction_noise=11.0, noise_sigmas=2.5)
    for min_offset, expected_min in ((None, -4.0e4), (-123.0, -123.0)):
        c = ForceRateOffsetEstimator(nmpc, EstimatorSettings(min_offset=min_offset, **chosen)).c_settings
        read = {name: getattr(c, name) for name, _ in c._fields_
                if name not in ("state_offset", "state_scale")}
        assert read == {**chosen, "min_offset": expected_min, "sample_time": 0.001,
                        "actuator_force_scale": f.settings.actuator_force_scale,
                        "min_tendon_force": f.settings.min_tendon_force, "n_state": n}
        # z = offset + scale * (scaled z), per state: the formulation's own scaling, read at 0 and 1
        offset = np.asarray(f.unscale_state(np.zeros(n)))
        np.testing.assert_array_equal(c.state_offset[:n], offset)
        np.testing.assert_array_equal(c.state_scale[:n], np.asarray(f.unscale_state(np.ones(n))) - offset)
    assert f.settings.actuator_force_scale > 0.0 and f.settings.min_tendon_force > 0.0
