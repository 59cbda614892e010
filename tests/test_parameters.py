"""Bad parameters raise a ValueError naming the parameter, the value and the allowed range."""

from __future__ import annotations

import re

import pytest

from fmu_src import contraction, muscles, prescribed, reference
from fmu_src.activation import ActivationParameters, PulseTrain
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import HoppingParameters

SOL = muscles.muscle("SOL")


def _check(excinfo, name: str, value: str, allowed: str) -> None:
    message = str(excinfo.value)
    assert name in message
    assert value in message
    assert "allowed" in message and allowed in message


@pytest.mark.parametrize(("field", "value", "allowed"), [
    ("max_isometric_force", -100.0, "(0, 100000] N"),
    ("optimal_fiber_length", -0.05, "(0, 1] m"),
    ("tendon_slack_length", 0.0, "(0, 2] m"),
    ("pennation_angle", -0.1, "[0, 1.2] rad"),
    ("max_isometric_force", 1e300, "(0, 100000] N"),
    ("tendon_slack_length", 1e300, "(0, 2] m"),
    ("max_contraction_velocity", 1e300, "(0, 100] 1/s"),
])
def test_negative_muscle_parameters(field, value, allowed):
    with pytest.raises(ValueError) as excinfo:
        SOL.with_(**{field: value})
    _check(excinfo, field, repr(value), allowed)


@pytest.mark.parametrize("duty", [0.0, 1.0, 1.5, -0.2])
def test_duty_cycle_outside_unit_interval(duty):
    with pytest.raises(ValueError) as excinfo:
        PulseTrain(duty_cycle=duty)
    _check(excinfo, "duty_cycle", repr(duty), "(0, 1)")


@pytest.mark.parametrize(("build", "name", "value"), [
    (lambda: HoppingParameters(body_weight=-700.0), "body_weight", "-700.0"),
    (lambda: ActivationParameters(activation_time_constant=-0.01), "activation_time_constant",
     "-0.01"),
    (lambda: ContractionParameters(damping=-0.1), "damping", "-0.1"),
    (lambda: ContractionParameters(damping=0.0), "damping", "0.0"),
    (lambda: ContractionParameters(degroote_damping=0.0), "degroote_damping", "0.0"),
    (lambda: PulseTrain(amplitude=1.5), "excitation_amplitude", "1.5"),
])
def test_negative_or_out_of_range_values(build, name, value):
    with pytest.raises(ValueError) as excinfo:
        build()
    message = str(excinfo.value)
    assert re.search(rf"\b{name} = {re.escape(value)}\b", message), message
    assert "allowed" in message


@pytest.mark.parametrize(("call", "allowed"), [
    (lambda: HoppingParameters(contraction_model="hill"),
     "linearised, regression, undamped, full_range, ceinms"),
    (lambda: contraction.norm_fiber_velocity("hill", 0.5, 1.0, 0.5, ContractionParameters()),
     "linearised, regression, undamped, full_range"),
    (lambda: reference.fiber_velocity("hill", 0.5, 0.05, 0.3, SOL, ContractionParameters()),
     "ceinms, degroote"),
    (lambda: prescribed.simulate_prescribed("hill", SOL, [0.0, 1.0], [0.3, 0.3], [0.1, 0.1]),
     "linearised, regression, undamped, full_range, ceinms, degroote"),
])
def test_unknown_model_name(call, allowed):
    with pytest.raises(ValueError) as excinfo:
        call()
    _check(excinfo, "contraction_model", "'hill'", allowed)


def test_force_form_rejects_ceinms_and_zero_damping():
    with pytest.raises(ValueError) as excinfo:
        prescribed.simulate_prescribed("ceinms", SOL, [0.0, 1.0], [0.3, 0.3], [0.1, 0.1],
                                       form="force")
    _check(excinfo, "contraction_model (force form)", "'ceinms'", "degroote")
    with pytest.raises(ValueError) as excinfo:
        reference.ceinms_norm_fiber_velocity(0.5, 1.0, 0.5, damping=0.0)
    _check(excinfo, "damping", "0.0", "(0, 10]")


def test_reference_tendon_force_names_an_unknown_model():
    """The whole message, from its first character (a substring test would pass a name with
    anything around it)."""
    with pytest.raises(ValueError) as excinfo:
        reference.tendon_force("hill", 0.05, 0.3, SOL, ContractionParameters())
    assert str(excinfo.value) == "contraction_model = 'hill' is unknown (allowed: ceinms, degroote)"


def test_degroote_solve_refuses_zero_damping():
    with pytest.raises(ValueError) as excinfo:
        reference.degroote_norm_fiber_velocity(0.5, 1.0, 0.5, damping=0.0)
    _check(excinfo, "degroote_damping", "0.0", "(0, 10]")


def test_isometric_fiber_length_refuses_an_mtu_no_longer_than_its_search_bound():
    """l_MT = 0.98 l_Ts exactly: no fibre length is left to search (the longest fibre has its
    tendon 2 % below slack), refused by name instead of a root finder's NaN."""
    l_mt = 0.98 * SOL.tendon_slack_length
    with pytest.raises(ValueError) as excinfo:
        reference.isometric_fiber_length("degroote", 0.5, l_mt, SOL, ContractionParameters())
    _check(excinfo, "mtu_length", repr(l_mt), "allowed")
