"""The FMUs' variable tables: one range per parameter for the library check, the FMU refusal and
the XML min/max; starts and library objects from the table; no parameter silently ignored."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace

import pytest

from controller.fmu.parameters import CONTROLLER
from controller.fmu.pd_parameters import PD
from controller.fmu.tendon_force_nmpc import TendonForceNmpc
from controller.fmu.tendon_force_pd import TendonForcePd
from controller.nlp.formulation import MEASUREMENT_NAMES, FormulationSettings, RuntimeParameters
from cosim.studies import robustness
from fmu_src import symbolic
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.checks import RANGE, Range, bounded, check_fields
from fmu_src.fmi.parameters import MODEL, PLANT
from fmu_src.fmi.table import Table, TableError, get_path, parameter
from fmu_src.leg import HoppingParameters
from fmu_src.mtu_leg_plant import MtuLegPlant

TABLES = {"plant": (PLANT, MtuLegPlant), "controller": (CONTROLLER, TendonForceNmpc),
          "pd": (PD, TendonForcePd)}
#: Values a row's whole range needs of the other rows (a lag needs a configuration with one).
_CONTEXT = {("controller", "actuator_time_constant"): {"configuration": "actuator_aware"}}


def _numeric(table: Table, causality: str = "parameter"):
    return [v for v in table if v.causality == causality and v.numeric]


def _outside(row) -> tuple[float, float]:
    """The numbers just below the XML min and just above the XML max."""
    low, high = row.range.inclusive_bounds()
    if row.fmi_type == "Integer":
        return low - 1, high + 1
    return math.nextafter(low, -math.inf), math.nextafter(high, math.inf)


@pytest.mark.parametrize("which", TABLES)
def test_sourced_rows_use_the_dataclass_fields_range_object(which):
    table, _ = TABLES[which]
    sourced = [v for v in table.parameters() if v.source and v.numeric]
    assert sourced
    for row in sourced:
        owner = get_path(table.defaults[row.root], row.path.rpartition(".")[0]) \
            if "." in row.path else table.defaults[row.root]
        field = owner.__dataclass_fields__[row.path.rpartition(".")[2]]
        assert row.range is field.metadata[RANGE], row.name       # one object, not a copy
        assert row.start == get_path(table.defaults[row.root], row.path)


@pytest.mark.parametrize("which", TABLES)
def test_xml_min_max_are_the_table_bounds_for_every_numeric_parameter_and_input(which):
    table, slave_class = TABLES[which]
    root = slave_class(instance_name="xml").to_xml()
    seen = set()
    for element in root.find("ModelVariables"):
        row = table[element.get("name")]
        kind = next(iter(element))
        if row.causality == "output" or not row.numeric or row.optional:
            # an optional input's start is NaN, which no range holds: it has none in the XML
            assert "min" not in kind.attrib and "max" not in kind.attrib, row.name
            assert not row.optional or kind.get("start") == "NaN", row.name   # xs:double's NaN
            continue
        assert (kind.get("min"), kind.get("max")) == row.fmi_bounds(), row.name
        low, high = float(kind.get("min")), float(kind.get("max"))
        assert low <= float(kind.get("start")) <= high, row.name
        seen.add(row.name)
    assert seen == ({v.name for v in _numeric(table)}
                    | {v.name for v in _numeric(table, "input") if not v.optional})
    assert [e.get("name") for e in root.find("ModelVariables")] == list(table.names())


@pytest.mark.parametrize("which", TABLES)
def test_the_xml_range_is_exactly_what_the_fmu_accepts(which):
    """At the XML min and max the FMU's parameter check passes; one step outside it refuses with
    the variable, the value and the range as the table (and so the XML) states it."""
    table, slave_class = TABLES[which]
    for row in _numeric(table):
        low, high = row.range.inclusive_bounds()
        context = _CONTEXT.get((which, row.name), {})
        for value in (low, high):
            slave = slave_class(instance_name="edge")
            for name, other in context.items():
                setattr(slave, name, other)
            setattr(slave, row.name, value)
            slave.validate_parameters()
        for value in _outside(row):
            slave = slave_class(instance_name="outside")
            for name, other in context.items():
                setattr(slave, name, other)
            setattr(slave, row.name, value)
            with pytest.raises(ValueError) as refused:
                slave.validate_parameters()
            message = str(refused.value)
            assert message.startswith(f"{row.name} = {value!r} "), message
            assert message.endswith(f"(allowed: {row.range.describe()})"), message


def test_plant_inputs_are_refused_outside_their_xml_range():
    """The plant's step refuses a non-finite actuator force and an external excitation outside
    [0, 1], naming the range its XML states, and steps at the XML bounds."""
    plant = MtuLegPlant(instance_name="inputs")
    plant.setup_experiment(0.0, None, None)
    plant.enter_initialization_mode()
    plant.use_external_excitation = True
    plant.exit_initialization_mode()
    time = 0.0
    accepted = {"actuator_force": (-1e3, 1e3),    # any finite force (DBL_MAX ends the run)
                "excitation_input": PLANT["excitation_input"].range.inclusive_bounds()}
    refused = {"actuator_force": ((math.nan, "is not finite"), (math.inf, "is not finite")),
               "excitation_input": ((1.5, "is out of range"), (-1e-9, "is out of range"))}
    for name, values in accepted.items():
        for value in values:
            setattr(plant, name, value)
            assert plant.do_step(time, 1e-3), plant.log_queue[-1:]
            time += 1e-3
            setattr(plant, name, 0.0)
    for name, cases in refused.items():
        for bad, problem in cases:
            setattr(plant, name, bad)
            assert not plant.do_step(time, 1e-3)
            first_line = plant.log_queue[-1].msg.splitlines()[0]
            expected = f"{name} = {bad!r} {problem} (allowed: {PLANT[name].range.describe()})"
            assert first_line.endswith(expected), first_line
            setattr(plant, name, 0.0)
    # the controller's inputs are the measurement, any finite value (it falls back on others)
    assert PLANT["actuator_force"].range.unbounded
    assert CONTROLLER.names("input") == (*MEASUREMENT_NAMES, "applied_actuator_force")
    assert all(CONTROLLER[n].range.unbounded for n in CONTROLLER.names("input"))
    assert [n for n in CONTROLLER.names("input") if CONTROLLER[n].optional] == [
        "applied_actuator_force"]


def test_range_bounds_are_exact_at_both_ends():
    for table in (PLANT, CONTROLLER):
        for row in _numeric(table) + _numeric(table, "input"):
            low, high = row.range.inclusive_bounds()
            assert row.range.contains(low) and row.range.contains(high), row.name
            for value in _outside(row):
                if math.isfinite(value):
                    assert not row.range.contains(value), (row.name, value)


def test_model_rows_are_shared_and_are_the_generated_codes_parameter_vector():
    assert symbolic.MODEL_PARAMETERS == tuple(MODEL)
    for name, row in MODEL.items():
        assert PLANT[name].source == CONTROLLER[name].source == row.source
        assert PLANT[name].range is CONTROLLER[name].range
        assert CONTROLLER[name].description.startswith("Inner model: ")
    params = replace(HoppingParameters(), body_weight=812.5,
                     muscle=HoppingParameters().muscle.with_(tendon_slack_length=0.31))
    values = symbolic.model_values(params)
    assert values["body_weight"] == 812.5 and values["tendon_slack_length"] == 0.31
    assert values == {k: v for k, v in PLANT.values_of(model=params).items() if k in MODEL}


def test_the_fmus_build_their_library_objects_from_the_table():
    plant = MtuLegPlant(instance_name="build")
    plant.contraction_model = "degroote"
    plant.degroote_damping = 0.02
    plant.damping = 0.3
    plant.max_isometric_force = 6000.0
    plant.hop_frequency = 2.0
    plant.validate_parameters()
    assert plant.plant_model == HoppingParameters(
        muscle=HoppingParameters().muscle.with_(max_isometric_force=6000.0),
        contraction=replace(HoppingParameters().contraction, damping=0.3, degroote_damping=0.02),
        contraction_model="degroote")
    assert plant.excitation_pulses == PulseTrain(frequency=2.0)

    nmpc = TendonForceNmpc(instance_name="build")
    # as a host sets them (a configured row only counts when set: controller.fmu.configuration)
    for name, value in {"body_weight": 800.0, "weight_du": 2.0, "horizon_steps": 12,
                        "actuator_delay": 0.003, "configuration": "default"}.items():
        nmpc.preset(name, value)
    configuration = nmpc.resolved_configuration()
    assert configuration.settings == FormulationSettings(horizon_steps=12)
    assert configuration.runtime == RuntimeParameters(weight_du=2.0, model=HoppingParameters(
        body_weight=800.0, actuator=ActuatorParameters(delay=0.003)))


def test_start_values_of_a_study_case_come_from_the_tables():
    case = robustness.Case("x", "model mismatch", "", plant=replace(
        HoppingParameters(contraction_model="degroote"),
        contraction=replace(HoppingParameters().contraction, degroote_damping=0.02)),
        pulses=PulseTrain(duty_cycle=0.15))
    plant, controller = robustness.fmu_start_values(case, deadline=0.0)
    assert set(plant) == {v.name for v in PLANT.parameters() if v.source}
    assert plant["degroote_damping"] == 0.02 and plant["contraction_model"] == "degroote"
    assert plant["duty_cycle"] == 0.15
    # what the library NMPC is told, no cost weight (a weight set overrides the configuration)
    assert set(controller) == ({v.name for v in CONTROLLER.parameters("model")}
                               | {"force_threshold", "actuator_force_max", "hop_frequency",
                                  "solve_deadline", "configuration"})
    assert controller["hop_frequency"] == 2.5
    assert controller["configuration"] == "robust"   # the study's NMPC, the library default


def test_no_plant_parameter_is_silently_ignored():
    """The damping parameters change dx/dt of exactly the models their descriptions name; the
    parameters that a setting makes irrelevant say so."""
    from fmu_src import leg

    x0 = leg.standing_state(HoppingParameters())
    x = [x0[0] * 0.98, x0[1], 0.01, 0.3]     # activated and stretched: every term is active

    def rate(params: HoppingParameters) -> list[float]:
        return leg.rhs_function(params)(x, 50.0, 0.5).nonzeros()

    models = {m: HoppingParameters(contraction_model=m)
              for m in ("linearised", "undamped", "ceinms", "degroote")}
    try:
        from fmu_src.regression import default_regression_coefficients
    except ImportError:
        pass
    else:
        models["regression"] = HoppingParameters(contraction_model="regression", contraction=replace(
            HoppingParameters().contraction,
            regression_coefficients=tuple(default_regression_coefficients())))
    expected = {"damping": {"linearised", "ceinms"}, "degroote_damping": {"degroote"}}
    for name, users in expected.items():
        row = PLANT[name]
        changed = {m for m, p in models.items() if rate(PLANT.build(
            "model", {**PLANT.values_of(model=p), name: 2.0 * row.start}, p)) != rate(p)}
        assert changed == users, name
        assert all(m in row.description for m in users), row.description
    assert all(m in PLANT["damping"].description for m in models)   # users and non-users
    for name in ("hop_frequency", "duty_cycle", "excitation_amplitude", "excitation_onset"):
        assert "unused when use_external_excitation" in PLANT[name].description
    for name in ("sqp_iterations", "solve_deadline"):
        assert "unused by ipopt" in CONTROLLER[name].description
    for name in ("excitation", "activation_time_constant", "deactivation_time_constant"):
        assert "unused when activation_prediction is held" in CONTROLLER[name].description


# ------------------------------------------------------------------------------------------------
# The machinery
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Thing:
    size: float = bounded(1.0, low=0.0, high=2.0, unit="m")
    count: int = bounded(3, low=0, high=10, low_inclusive=True, integer=True, name="thing_count")
    label: str = "a"

    def __post_init__(self) -> None:
        check_fields(self)


def test_a_new_parameter_is_one_row():
    table = Table([parameter("size", "A size", "m", source="thing.size"),
                   parameter("thing_count", "A count", fmi_type="Integer", source="thing.count")],
                  defaults={"thing": _Thing()})
    assert table["size"].start == 1.0 and table["size"].fmi_bounds() == ("5e-324", "2.0")
    assert table["thing_count"].fmi_bounds() == ("0", "10")
    assert table.build("thing", {"size": 1.5, "thing_count": 7}) == _Thing(1.5, 7)
    with pytest.raises(ValueError, match=r"^thing_count = 11 is out of range \(allowed: integer "
                                         r"in \[0, 10\]\)$"):
        table.build("thing", {"size": 1.5, "thing_count": 11})


@pytest.mark.parametrize(("rows", "needle"), [
    ([parameter("size", "twice", source="thing.size", range=Range(0.0, 1.0))], "declare it once"),
    ([parameter("count", "renamed", fmi_type="Integer", source="thing.count")],
     "refused as 'thing_count'"),
    ([parameter("label", "no such field", source="thing.nothing")], "no field 'nothing'"),
    ([parameter("free", "no range", start=1.0)], "needs a range"),
    ([parameter("size", "a", source="thing.size"), parameter("size", "b", source="thing.size")],
     "declared twice"),
    ([parameter("out", "start outside", start=5.0, range=Range(0.0, 1.0))], "out of range"),
])
def test_inconsistent_rows_are_refused(rows, needle):
    with pytest.raises(ValueError, match=needle):
        Table(rows, defaults={"thing": _Thing()})
    assert issubclass(TableError, ValueError)


def test_xml_bounds_survive_a_round_trip():
    root = MtuLegPlant(instance_name="xml").to_xml()
    text = ET.tostring(root, encoding="unicode")
    again = ET.fromstring(text)
    for element in again.find("ModelVariables"):
        kind = next(iter(element))
        if kind.get("min") is not None:
            row = PLANT[element.get("name")]
            assert (float(kind.get("min")), float(kind.get("max"))) == \
                row.range.inclusive_bounds()
