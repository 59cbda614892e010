"""The controller FMU's configuration (issues 16 and 17): ``configuration``, ``inner_model``,
the told actuator (``actuator_time_constant``, ``actuator_delay``), the estimation switches,
the optional input ``applied_actuator_force``, and their refusals by name; a value the host sets
overrides the configuration even when it equals the start value, and a parameter that the
configuration does not use is refused by name or says so in the XML (issue 25, item 6).

:func:`controller.fmu.configuration.configure` is checked against
:mod:`controller.configurations.variants`; the FMU TendonForceNmpc.fmu (the session's, stepped
by hand with tests/fmu_stepping.py) against the library controller built the same way from
the same values, sample by sample, on measurements of a plant that is not the controller's
model (so that the estimators have something to estimate).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from controller.configurations import variants
from controller.configurations.robust import EstimatingNmpc
from controller.estimation.calibration import StandingCalibration
from controller.estimation.offset import ForceRateOffsetEstimator
from controller.fmu.configuration import Configuration, configure, make_controller
from controller.fmu.parameters import (
    CONFIGURED_ROOTS,
    CONTROLLER,
    FMU_DEFAULT_CONFIGURATION,
    USED_BY,
    WARNED_WHEN_UNUSED,
)
from controller.nlp.formulation import FormulationSettings
from controller.nmpc import NmpcController
from fmu_src import hopping, leg
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters
from tests.fmu_stepping import SteppedFmu

INPUTS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")
SAMPLES = 420   # standing, the first pulse and the first (limited) peak


def _values(**changes) -> dict:
    """Every controller parameter at its start value, with ``changes``."""
    values = {row.name: row.start for row in CONTROLLER.parameters()}
    values.update(changes)
    return values


def _configure(**chosen) -> Configuration:
    """The configuration of the start values with the parameters ``chosen`` set by a user."""
    return configure(_values(**chosen), chosen=chosen)


# ------------------------------------------------------------------------- configure (library)
def test_start_values_are_the_robust_configuration():
    c = _configure()
    assert c.variant == "robust" == FMU_DEFAULT_CONFIGURATION == variants.DEFAULT_CONFIGURATION
    assert c.settings == variants.ROBUST_SETTINGS
    assert c.runtime == variants.runtime_for("robust", c.model, hop_frequency=2.5)
    controller = make_controller(c, deadline=None)
    try:   # its estimators and the actuator identification with the aware NMPC in reserve
        assert isinstance(controller, EstimatingNmpc)
        assert controller.adaptation is not None and not controller.adaptation.switched
        assert controller.adaptation.lag_controller.settings.actuator_model == "lag"
    finally:
        controller.close()


def test_configuration_default_is_the_papers_nlp_with_predicted_activation():
    c = _configure(configuration="default")
    assert c.variant == "default"
    assert c.settings == variants.DEFAULT_SETTINGS == FormulationSettings()
    assert c.runtime == variants.runtime_for("default", c.model, hop_frequency=2.5)
    assert not (c.standing_calibration or c.offset_estimation)
    assert isinstance(make_controller(c, deadline=None), NmpcController)


def test_robust_wraps_the_nmpc_with_its_three_estimators():
    c = _configure(configuration="robust")
    assert c.variant == variants.DEFAULT_CONFIGURATION
    assert c.settings == variants.settings_for("robust", c.model)
    assert c.runtime == variants.runtime_for("robust", c.model, hop_frequency=2.5)
    controller = make_controller(c, deadline=None)
    assert isinstance(controller, EstimatingNmpc) and not controller.record_offsets
    assert controller.offset is not None and controller.calibration is not None
    assert controller.slope is not None and controller.work_weight is not None


def test_each_configuration_takes_its_variants_settings():
    assert _configure(configuration="paper").settings == variants.PAPER_SETTINGS
    aware = _configure(configuration="actuator_aware")
    assert aware.settings == variants.settings_for("actuator_aware")
    assert aware.runtime.positive_work_weight == variants.AWARE_POSITIVE_WORK_WEIGHT
    assert aware.runtime.contact_force == pytest.approx(variants.AWARE_CONTACT_FRACTION * 700.0)
    assert aware.runtime.expected_excitation_period == pytest.approx(1 / 2.5)
    told = _configure(configuration="actuator_aware", actuator_time_constant=0.02,
                             actuator_delay=0.003)
    assert told.settings.actuator_model == "lag"
    assert told.model.actuator == ActuatorParameters(time_constant=0.02, delay=0.003)


def test_a_value_other_than_the_start_overrides_the_configuration():
    c = _configure(configuration="actuator_aware", horizon_steps=10,
                          inner_model="full_range", weight_du=3.0)
    assert c.settings.horizon_steps == 10 and c.settings.coarse_steps == 6
    assert c.settings.inner_model == "full_range"
    assert c.runtime.weight_du == 3.0
    assert c.runtime.positive_work_weight == variants.AWARE_POSITIVE_WORK_WEIGHT
    assert _configure(configuration="paper", activation_prediction="periodic"
                      ).settings.activation_prediction == "periodic"
    assert _configure(hop_frequency=2.0, configuration="actuator_aware"
                      ).runtime.expected_excitation_period == pytest.approx(0.5)


@pytest.mark.parametrize(("changes", "needle"), [
    ({"actuator_time_constant": 0.02, "configuration": "default"}, "actuator_time_constant = 0.02"),
    ({"actuator_time_constant": 0.02, "configuration": "paper"}, "actuator_time_constant = 0.02"),
    ({"actuator_delay": 0.0025}, "actuator_delay"),
    ({"configuration": "fastest"}, "configuration"),
    ({"inner_model": "hill"}, "inner_model"),
    ({"hop_frequency": -1.0}, "hop_frequency"),
])
def test_values_the_controller_cannot_serve_are_refused_by_name(changes, needle):
    with pytest.raises(ValueError, match=needle):
        _configure(**changes)


def test_estimation_switches_wrap_the_nmpc():
    c = _configure(configuration="default", offset_estimation=True,
                          standing_calibration=True)
    assert c.settings.force_rate_offset
    controller = make_controller(c, deadline=None)
    assert isinstance(controller, EstimatingNmpc)
    assert controller.offset is not None and controller.calibration is not None
    assert not controller.record_offsets
    calibrating = _configure(configuration="default", standing_calibration=True)
    only = make_controller(calibrating, deadline=None)
    assert only.offset is None and only.calibration is not None
    assert not calibrating.settings.force_rate_offset


def test_robust_with_a_told_lag_takes_the_aware_structure():
    told = _configure(configuration="robust", actuator_time_constant=0.02)
    assert told.variant == "robust" and told.settings.actuator_model == "lag"


def test_a_value_set_equal_to_the_start_value_overrides_the_configuration():
    """Set, activation_prediction = excitation (its start value) gives paper the excitation;
    unset, paper keeps its held activation although the value is the same."""
    values = _values(configuration="paper")
    assert configure(values, chosen={"configuration"}).settings.activation_prediction == "held"
    chosen = configure(values, chosen={"configuration", "activation_prediction"})
    assert chosen.settings.activation_prediction == "excitation"
    aware = _configure(configuration="actuator_aware", horizon_steps=15)
    assert aware.settings.horizon_steps == 15 != variants.AWARE_SETTINGS.horizon_steps


def test_a_value_not_set_takes_the_configuration_whatever_it_is():
    """What decides is whether the user set it, not its value."""
    c = configure(_values(configuration="actuator_aware", horizon_steps=10),
                  chosen={"configuration"})
    assert c.settings.horizon_steps == variants.AWARE_SETTINGS.horizon_steps


def test_robust_keeps_its_impulse_cost_unless_a_weight_is_set():
    """Unset, robust's weights switch to the impulse cost once a plan binds the threshold; a
    weight set, even eq. 8's own, holds throughout."""
    unset = make_controller(_configure(configuration="robust"), deadline=None)
    chosen = make_controller(_configure(configuration="robust", weight_u=1.0), deadline=None)
    try:
        assert unset.cost_switch.bound_cost == variants.ROBUST_COST_WEIGHTS
        assert chosen.cost_switch is None
        assert chosen.nmpc.runtime.weight_u == unset.nmpc.runtime.weight_u == 1.0
    finally:
        unset.close()
        chosen.close()


@pytest.mark.parametrize("name", WARNED_WHEN_UNUSED)
@pytest.mark.parametrize("value", [True, False])
def test_robust_ignores_with_a_warning_an_estimation_switch_it_does_not_use(name, value):
    """Set with robust, a switch changes nothing (robust always runs that estimator) and is
    named in a warning; with a configuration that uses it, True switches the estimator on."""
    c = _configure(configuration="robust", **{name: value})
    assert not getattr(c, name)
    assert c.settings == _configure(configuration="robust").settings
    assert len(c.warnings) == 1
    assert f"{name} = {value!r} is ignored" in c.warnings[0] and "'robust'" in c.warnings[0]
    assert "paper, default, actuator_aware" in c.warnings[0]   # the configurations that use it
    assert _configure(configuration="robust").warnings == ()
    for configuration in USED_BY[name]:   # used there: accepted, and it switches the estimator on
        c = _configure(configuration=configuration, **{name: True})
        assert getattr(c, name) and c.warnings == ()


# ------------------------------------------------------------------------------- the FMU itself
@pytest.fixture(scope="module")
def controller_dir(controller_fmu) -> Path:
    """The session's TendonForceNmpc.fmu (tests/conftest.py)."""
    return controller_fmu


def _configured(controller_fmu: Path, **parameters) -> SteppedFmu:
    """One TendonForceNmpc instance in initialisation mode with ``parameters`` (no deadline
    unless given); ``messages`` has its log."""
    return SteppedFmu(controller_fmu, "configured").setup().enter_initialisation(
        **{"solve_deadline": 0.0, **parameters})


def _step(fmu: SteppedFmu, k: int, measurement, applied: float | None = None) -> float:
    """Sample ``k``: the measurement (and the sensed actuator force if given), one step; the
    command [N]."""
    fmu.set(**dict(zip(INPUTS, measurement, strict=True)))
    if applied is not None:
        fmu.set(applied_actuator_force=applied)
    fmu.step(k * 1e-3, 1e-3)
    return fmu.value("actuator_force")


@pytest.fixture(scope="module")
def measurements() -> np.ndarray:
    """A plant whose tendon is 3 % longer than the inner model's, unassisted: [F_T, L_MT, V_MT,
    a, e] per sample (a mismatch for the offset and the calibration to find)."""
    model = HoppingParameters()
    plant = replace(model, muscle=replace(model.muscle,
                                          tendon_slack_length=1.03 * model.muscle.tendon_slack_length))
    trajectory = hopping.simulate_rk4(plant, SAMPLES * 1e-3)   # from its own standing state
    return np.array([np.append(leg.fiber_state_to_force_state(trajectory.states[k], plant),
                               trajectory.excitation[k]) for k in range(SAMPLES)])


#: A force sensor's reading that is not what the controller predicts (so using it shows).
def _sensor(k: int) -> float:
    return 150.0 + 100.0 * math.sin(0.05 * k)


def _compare(controller_dir, measurements, parameters: dict, library, sensed: bool = False,
             outputs: tuple[str, ...] = ()) -> dict[str, list[float]]:
    """Step the FMU and ``library`` with the same measurements; the FMU's command equals the
    library's to 1e-9 N at every sample. Returns the FMU's command and ``outputs`` per sample."""
    fmu = _configured(controller_dir, **parameters).exit_initialisation()
    seen: dict[str, list[float]] = {"actuator_force": [], **{n: [] for n in outputs}}
    try:
        for k, m in enumerate(measurements):
            applied = _sensor(k) if sensed else None
            force = _step(fmu, k, m, applied)
            expected = library.step(m) if applied is None else library.step(m, applied)
            assert force == pytest.approx(expected.actuator_force, abs=1e-9), k
            assert 0.0 <= force <= 1000.0
            seen["actuator_force"].append(force)
            for name in outputs:
                seen[name].append(fmu.value(name))
    finally:
        fmu.free()
    return seen


def _aware(model: HoppingParameters) -> NmpcController:
    return variants.make_nmpc("actuator_aware", model, hop_frequency=2.5, deadline=None)


def test_fmu_runs_the_actuator_aware_nmpc_told_of_lag_and_delay(controller_dir, measurements):
    model = replace(HoppingParameters(), actuator=ActuatorParameters(time_constant=0.02,
                                                                     delay=0.003))
    parameters = {"configuration": "actuator_aware", "actuator_time_constant": 0.02,
                  "actuator_delay": 0.003}
    predicted = _compare(controller_dir, measurements, parameters, _aware(model))
    assert max(predicted["actuator_force"]) > 100.0
    # with the sensor connected the controller uses it, not its prediction
    sensed = _compare(controller_dir, measurements, parameters, _aware(model), sensed=True)
    assert max(abs(a - b) for a, b in zip(predicted["actuator_force"],
                                          sensed["actuator_force"], strict=True)) > 1.0


def test_fmu_runs_the_robust_configuration_as_the_library(controller_dir, measurements):
    """configuration = robust is the library's robust NMPC with its estimators."""
    library = variants.make_nmpc("robust", HoppingParameters(), hop_frequency=2.5, deadline=None)
    seen = _compare(controller_dir, measurements, {"configuration": "robust"}, library,
                    outputs=("calibrated_tendon_slack_length",))
    assert max(seen["actuator_force"]) > 10.0
    assert seen["calibrated_tendon_slack_length"][-1] == pytest.approx(
        library.nmpc.model.muscle.tendon_slack_length, rel=1e-12)


def test_fmu_told_of_a_delay_predicts_through_it(controller_dir, measurements):
    model = replace(HoppingParameters(), actuator=ActuatorParameters(delay=0.003))
    library = NmpcController(configuration="default",
                             runtime=variants.runtime_for("default", model, hop_frequency=2.5),
                             deadline=None)
    delayed = _compare(controller_dir, measurements,
                       {"configuration": "default", "actuator_delay": 0.003}, library)
    ideal = _compare(controller_dir, measurements, {"configuration": "default"},
                     NmpcController(configuration="default", deadline=None))
    assert max(abs(a - b) for a, b in zip(delayed["actuator_force"], ideal["actuator_force"],
                                          strict=True)) > 1.0


@pytest.mark.parametrize("configuration", ["paper", "default"])
def test_fmu_runs_the_named_configuration_and_inner_model(controller_dir, measurements,
                                                           configuration):
    model = HoppingParameters()
    settings = replace(variants.settings_for(configuration), inner_model="full_range")
    library = NmpcController(settings, variants.runtime_for(configuration, model), deadline=None)
    _compare(controller_dir, measurements[:300],
             {"configuration": configuration, "inner_model": "full_range"}, library)


def test_fmu_estimates_as_the_library(controller_dir, measurements):
    c = _configure(configuration="default", offset_estimation=True,
                          standing_calibration=True)
    nmpc = NmpcController(c.settings, c.runtime, deadline=None)
    library = EstimatingNmpc(nmpc, ForceRateOffsetEstimator(nmpc), StandingCalibration())
    seen = _compare(controller_dir, measurements,
                    {"configuration": "default", "offset_estimation": True,
                     "standing_calibration": True}, library,
                    outputs=("tendon_force_rate_offset", "calibrated_tendon_slack_length"))
    assert seen["tendon_force_rate_offset"][-1] == pytest.approx(nmpc.force_rate_offset, abs=1e-9)
    assert abs(seen["tendon_force_rate_offset"][-1]) > 0.0
    slack = seen["calibrated_tendon_slack_length"]
    nominal = HoppingParameters().muscle.tendon_slack_length
    assert slack[0] == nominal   # before the 20 standing samples
    assert slack[-1] == pytest.approx(library.calibration.tendon_slack_length, rel=1e-12)
    assert slack[-1] > 1.01 * nominal   # it found the longer tendon


def test_fmu_without_estimation_reports_none(controller_dir, measurements):
    seen = _compare(controller_dir, measurements[:120], {"configuration": "default"},
                    NmpcController(configuration="default", deadline=None),
                    outputs=("tendon_force_rate_offset", "calibrated_tendon_slack_length"))
    assert set(seen["tendon_force_rate_offset"]) == {0.0}
    assert set(seen["calibrated_tendon_slack_length"]) == {
        HoppingParameters().muscle.tendon_slack_length}


@pytest.mark.parametrize(("parameters", "needle"), [
    ({"configuration": "default", "actuator_time_constant": 0.02}, "actuator_time_constant = 0.02"),
    ({"actuator_delay": 0.0025}, "actuator_delay"),
    ({"configuration": "actuator_aware", "actuator_delay": 0.0005}, "actuator_delay"),
])
def test_fmu_refuses_what_it_cannot_serve_by_name(controller_dir, parameters, needle):
    fmu = _configured(controller_dir, **parameters)
    try:
        with pytest.raises(FMICallException):
            fmu.exit_initialisation()
        assert any(needle in m for m in fmu.messages), fmu.messages
    finally:
        fmu.free()


def test_an_unknown_configuration_is_refused_by_name(controller_dir):
    fmu = _configured(controller_dir, configuration="fastest")
    try:
        with pytest.raises(FMICallException):
            fmu.exit_initialisation()
        assert any("configuration" in m and "fastest" in m and "actuator_aware" in m
                   for m in fmu.messages), fmu.messages
    finally:
        fmu.free()


@pytest.mark.parametrize("name", WARNED_WHEN_UNUSED)
@pytest.mark.parametrize("value", [True, False])
def test_fmu_ignores_with_a_warning_an_estimation_switch_robust_does_not_use(controller_dir, name,
                                                                           value):
    """Set through fmi2SetBoolean (False is the start value, as a Modelica tool or Simulink sets
    every parameter): the FMU initialises, and its log names the parameter, its value, the
    configuration and the configurations that use it."""
    fmu = _configured(controller_dir, configuration="robust", **{name: value})
    try:
        fmu.exit_initialisation()
        assert any(f"{name} = {value!r} is ignored" in m and "'robust'" in m
                   and "paper, default, actuator_aware" in m for m in fmu.messages), fmu.messages
    finally:
        fmu.free()


def test_fmu_left_alone_runs_robust_with_its_estimators(controller_dir):
    """Nothing set: robust with the switches at their start values initialises."""
    fmu = _configured(controller_dir).exit_initialisation()
    fmu.free()


def test_fmu_value_set_equal_to_the_start_value_overrides_the_configuration(controller_dir,
                                                                          measurements):
    """paper with activation_prediction = excitation set (its start value) runs the default
    configuration's NLP, sample by sample; left unset, paper holds the activation."""
    chosen = _compare(controller_dir, measurements[:300],
                      {"configuration": "paper", "activation_prediction": "excitation"},
                      NmpcController(variants.DEFAULT_SETTINGS, deadline=None))
    held = _compare(controller_dir, measurements[:300], {"configuration": "paper"},
                    NmpcController(variants.PAPER_SETTINGS, deadline=None))
    assert max(abs(a - b) for a, b in zip(chosen["actuator_force"], held["actuator_force"],
                                          strict=True)) > 1.0


def test_fmu_xml_says_which_configurations_use_each_parameter(controller_dir):
    """Every parameter that not every configuration uses names the ones that do and the ones
    that do not; every row a configuration sets says that a value set overrides it."""
    md = read_model_description(str(controller_dir))
    described = {v.name: v.description for v in md.modelVariables}
    for name, users in USED_BY.items():
        others = [c for c in variants.CONFIGURATIONS if c not in users]
        assert f"used by {', '.join(users)}; unused by {', '.join(others)}" in described[name]
        assert ("ignores it set, with a warning (at initialisation)" in described[name]) == (
            name in WARNED_WHEN_UNUSED)
    for root in CONFIGURED_ROOTS:
        for row in CONTROLLER.parameters(root):
            if row.name not in ("force_threshold", "actuator_force_max"):
                assert "set, even to the start value, it overrides" in described[row.name]
    assert "(the paper configuration's)" in described["activation_time_constant"]


def test_the_master_sets_nothing_a_configuration_refuses(controller_dir, controller_fmu,
                                                          tmp_path_factory):
    """The default run's start values (cosim.master.system: the plant's values of the shared
    names, the step as sample_time, the scenario's threshold and limit) initialise every
    configuration (with the plant's 0 s actuator lag)."""
    from cosim.export.pythonfmu import build_plant_fmu
    from cosim.master.system import describe_system

    plant = build_plant_fmu(tmp_path_factory.mktemp("plant_fmus"))
    system = describe_system(plant, controller_fmu, {"force_threshold": 1500.0,
                                                 "actuator_force_max": 1000.0})
    given = system.controller.start_values
    assert not set(given) & set(WARNED_WHEN_UNUSED)
    for configuration in variants.CONFIGURATIONS:
        fmu = _configured(controller_dir, **{**given, "configuration": configuration})
        fmu.exit_initialisation()
        fmu.free()


def test_a_host_that_sets_every_parameter_to_its_start_value_initialises_every_configuration(
        controller_dir):
    """What a Modelica tool's or Simulink's FMU import does: every parameter set, at its start
    value. Every configuration initialises (robust warns that it ignores the two switches and
    keeps the set weights)."""
    md = read_model_description(str(controller_dir))
    convert = {"Real": float, "Integer": int, "Boolean": lambda text: text in ("true", "1"),
               "String": str}
    every = {v.name: convert[v.type](v.start) for v in md.modelVariables
             if v.causality == "parameter" and v.start is not None}
    assert {"standing_calibration", "offset_estimation", "weight_u"} <= set(every)
    for configuration in variants.CONFIGURATIONS:
        fmu = _configured(controller_dir, **{**every, "configuration": configuration})
        try:
            fmu.exit_initialisation()
            warned = [m for m in fmu.messages if "is ignored: configuration" in m
                      or "keeps the set cost weights" in m]
            assert len(warned) == (3 if configuration == "robust" else 0), fmu.messages
        finally:
            fmu.free()
