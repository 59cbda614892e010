"""Sensor noise as a hook (cosim.master.noise.MeasurementNoise): sigma per signal, the same noise
in either host's order, the documented scales, bad input refused by name, and the robustness
study's noise from the same source with the same numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.nlp.formulation import MEASUREMENT_NAMES
from cosim.master.noise import SIGNAL_SCALES, MeasurementNoise, derived_seed
from cosim.studies.robustness import MeasurementChannel, SensorFaults, calibrate
from fmu_src.activation import PulseTrain

TRUE = {"tendon_force": 1500.0, "mtu_length": 0.3, "mtu_velocity": 0.0, "activation": 0.5,
        "excitation": 0.5, "applied_actuator_force": 200.0}


def _noisy(noise: MeasurementNoise, samples: int = 4000) -> np.ndarray:
    rows = []
    for k in range(samples):
        values = [TRUE[n] for n in noise.names]
        noise.to_controller(k, k * 1e-3, values)
        rows.append(values)
    return np.array(rows)


def test_sigma_is_the_fraction_of_each_signals_scale_and_reproducible():
    names = tuple(SIGNAL_SCALES)
    noise = MeasurementNoise(0.01, seed=3, names=names)
    a = _noisy(noise)
    noise.reset()
    np.testing.assert_array_equal(a, _noisy(noise))
    error = a - np.array([TRUE[n] for n in names])
    scale = 0.01 * np.array([SIGNAL_SCALES[n] for n in names])
    np.testing.assert_allclose(error.std(axis=0), scale, rtol=0.05)
    assert np.abs(error.mean(axis=0) / scale).max() < 0.1
    assert noise.sigma == {n: 0.01 * SIGNAL_SCALES[n] for n in names}
    other = _noisy(MeasurementNoise(0.01, seed=4, names=names))
    assert not np.allclose(a, other)


def test_the_noise_on_a_signal_does_not_depend_on_the_hosts_order():
    """The Python loop's MEASUREMENT_NAMES order and a master's connection order (shuffled, with
    the force sensor) get the same noise on the same signal."""
    master_order = ("applied_actuator_force", *reversed(MEASUREMENT_NAMES))
    library = _noisy(MeasurementNoise(0.01, seed=5), 50)
    master = _noisy(MeasurementNoise(0.01, seed=5, names=master_order), 50)
    for j, name in enumerate(MEASUREMENT_NAMES):
        np.testing.assert_array_equal(library[:, j], master[:, master_order.index(name)])


def test_zero_fraction_changes_nothing():
    values = np.array([TRUE[n] for n in MEASUREMENT_NAMES])
    before = values.copy()
    MeasurementNoise(0.0).to_controller(0, 0.0, values)
    np.testing.assert_array_equal(values, before)


def test_the_scales_are_the_unassisted_ranges_the_docstring_states():
    ranges = dict(zip(MEASUREMENT_NAMES, calibrate().ranges, strict=True))
    for name, measured in ranges.items():
        assert SIGNAL_SCALES[name] == float(f"{measured:.2g}"), name
    assert SIGNAL_SCALES["applied_actuator_force"] == 1000.0   # actuator_force_max's default


@pytest.mark.parametrize(("kwargs", "named"), [
    ({"fraction": -0.01}, "fraction"), ({"fraction": math.nan}, "fraction"),
    ({"fraction": math.inf}, "fraction"), ({"fraction": 0.01, "seed": -1}, "seed"),
    ({"fraction": 0.01, "names": ("tendon_force", "hip_angle")}, "hip_angle")])
def test_bad_input_is_refused_by_name(kwargs, named):
    with pytest.raises(ValueError, match=named):
        MeasurementNoise(**kwargs)


def test_the_robustness_channel_draws_the_noise_it_drew_before():
    """faults.MeasurementChannel's noise is MeasurementNoise with the study's ranges as scales;
    its samples equal the formula the study used before (one normal vector per sample from
    default_rng(seed), times noise_fraction x range), so its figures do not move."""
    ranges = (1785.1, 0.0285, 0.722, 0.794, 1.0)
    faults = SensorFaults(noise_fraction=0.01, channel_ranges=ranges, seed=2026)
    channel = MeasurementChannel(faults, PulseTrain())
    rng = np.random.default_rng(2026)
    true = np.array([TRUE[n] for n in MEASUREMENT_NAMES])
    for k in range(200):
        expected = true + rng.normal(0.0, 1.0, 5) * (0.01 * np.asarray(ranges))
        np.testing.assert_array_equal(channel(k * 1e-3, true), expected)


def test_derived_seeds_differ_between_cases_and_repeat():
    assert derived_seed(1, "case a") == derived_seed(1, "case a")
    assert len({derived_seed(s, c) for s in (0, 1) for c in ("a", "b")}) == 4
