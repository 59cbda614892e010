"""fmu_src.fmi.slave on small in-process slaves (no FMU build): XML, guards, state."""

from __future__ import annotations

import math
import pickle

import pytest
from pythonfmu import Integer, String
from pythonfmu.enums import Fmi2Status

from fmu_src.checks import require_in_range
from fmu_src.fmi import state_format
from fmu_src.fmi.slave import UNITS, FmiCallbackError, SafeSlave, real_input


class Counter(SafeSlave):
    """Integrates rate [1/s] into level; a hidden list records every step."""

    description = "test slave"
    fmu_state_exclude = frozenset({"_cache"})

    def __init__(self, fail: bool = False, **kwargs) -> None:
        super().__init__(**kwargs)
        self.rate = 2.0
        self.mode = "up"
        self.steps = 0
        self.level = 0.0
        self.history: list[float] = []
        self._cache = object()          # not copyable state: excluded
        self.parameter("rate", "Rate of change", "1/s")
        self.parameter("mode", "up or down", kind=String)
        self.output("level", "Integrated level", "1")
        self.output("steps", "Steps taken", kind=Integer)
        if fail:
            raise RuntimeError("broken constructor")

    def validate_parameters(self) -> None:
        require_in_range("rate", self.rate, 0.0, 10.0, "1/s")
        if self.mode not in ("up", "down"):
            raise ValueError(f"mode = {self.mode!r} is unknown (allowed: up, down)")

    def step(self, current_time: float, step_size: float) -> None:
        if step_size > 1.0:
            raise ValueError("step too long")
        sign = 1.0 if self.mode == "up" else -1.0
        self.level += sign * self.rate * step_size
        self.steps += 1
        self.history.append(self.level)


def _ready(**parameters) -> Counter:
    slave = Counter(instance_name="test")
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    for name, value in parameters.items():
        setattr(slave, name, value)
    slave.exit_initialization_mode()
    return slave


def test_xml_units_structure_and_order():
    root = Counter(instance_name="dummyInstance").to_xml()
    tags = [child.tag for child in root]
    assert tags.index("CoSimulation") + 1 == tags.index("UnitDefinitions")
    assert tags.index("UnitDefinitions") < tags.index("ModelVariables")
    units = {u.get("name"): u for u in root.find("UnitDefinitions")}
    assert set(units) == {"1", "1/s"}
    assert units["1/s"].find("BaseUnit").attrib == {"s": "-1"}
    reals = {v.get("name"): v.find("Real") for v in root.find("ModelVariables")
             if v.find("Real") is not None}
    assert reals["rate"].get("unit") == "1/s" and reals["level"].get("unit") == "1"
    structure = root.find("ModelStructure")
    assert [u.get("dependencies") for u in structure.find("Outputs")] == ["", ""]
    initial = structure.find("InitialUnknowns")
    assert [u.get("index") for u in initial] == ["3", "4"]
    assert all(u.get("dependencies") == "1 2" for u in initial)   # the two parameters


def test_units_have_si_exponents():
    assert UNITS["N"] == {"kg": 1, "m": 1, "s": -2}
    assert UNITS["N/s"] == {"kg": 1, "m": 1, "s": -3}
    assert UNITS["Hz"] == UNITS["1/s"] == {"s": -1}


def test_bad_parameter_is_refused_with_a_readable_message():
    slave = Counter(instance_name="test")
    slave.enter_initialization_mode()
    slave.rate = math.nan
    with pytest.raises(FmiCallbackError) as failure:
        slave.exit_initialization_mode()
    text = repr(failure.value)           # what PythonFMU logs
    assert "fmi2ExitInitializationMode refused: invalid parameter: rate = nan" in text
    assert "allowed: (0, 10] 1/s" in text and "Traceback" not in text
    assert slave.log_queue == []         # PythonFMU must find the queue empty on this path
    assert not slave.do_step(0.0, 0.1)   # and the instance does not run
    assert "refused" in slave.log_queue[-1].msg


def test_step_exception_is_logged_and_refused():
    slave = _ready()
    assert slave.do_step(0.0, 0.5)
    assert not slave.do_step(0.5, 2.0)
    message = slave.log_queue[-1]
    assert message.status == Fmi2Status.error
    assert "ValueError: step too long" in message.msg and "Traceback" in message.msg
    assert slave.level == 1.0            # nothing of the refused step was committed


def test_fixed_parameter_cannot_change_after_initialisation():
    slave = _ready()
    with pytest.raises(FmiCallbackError, match="rate is a fixed parameter"):
        slave.set_real([0], [3.0])
    assert slave.rate == 2.0


def test_state_includes_hidden_attributes_and_survives_bytes():
    slave = _ready(mode="down")
    slave.do_step(0.0, 0.25)
    state = slave._get_fmu_state()
    _, _, attributes = state_format.decode(state.data)
    assert "_cache" not in attributes and "vars" not in attributes
    slave.do_step(0.25, 0.25)
    after = (slave.level, slave.steps, list(slave.history))
    blob = Counter._fmu_state_to_bytes(state)
    slave._set_fmu_state(Counter._fmu_state_from_bytes(blob))
    assert (slave.level, slave.steps, slave.history) == (-0.5, 1, [-0.5])
    slave.do_step(0.25, 0.25)
    assert (slave.level, slave.steps, slave.history) == after
    slave._set_fmu_state(state)          # the same state twice: it was not aliased
    assert slave.history == [-0.5]


def test_unreadable_state_is_refused():
    slave = _ready()
    with pytest.raises(FmiCallbackError, match="size: 7 bytes is too short"):
        slave._set_fmu_state(Counter._fmu_state_from_bytes(b"garbage"))
    with pytest.raises(FmiCallbackError, match="magic: the bytes are not a serialised state"):
        slave._set_fmu_state(Counter._fmu_state_from_bytes(pickle.dumps({"x": 1, "y": "z" * 64})))
    assert slave.level == 0.0 and slave.steps == 0   # refused: nothing was set


def test_failing_constructor_is_reported_at_initialisation():
    slave = Counter(fail=True, instance_name="test")   # must not raise (fmi2Instantiate/Reset)
    with pytest.raises(FmiCallbackError, match="instantiation failed: RuntimeError: broken"):
        slave.exit_initialization_mode()
    with pytest.raises(RuntimeError, match="cannot describe"):
        slave.to_xml()                   # a build would fail loudly


def test_real_input_is_a_float_or_nan():
    assert real_input(1) == 1.0 and real_input("2.5") == 2.5
    for bad in (None, "x", object()):
        assert math.isnan(real_input(bad))
