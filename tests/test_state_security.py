"""A serialised FMU state is data, never code (issue 29).

A saved state is a file users keep and share, so ``fmi2DeSerializeFMUstate`` gets untrusted
bytes. The PythonFMU FMUs read them with :mod:`fmu_src.fmi.state_format` (JSON and raw arrays,
no pickle) and check them in ``fmi2SetFMUstate`` before anything is set; the native FMUs check
size, tag, version, byte order, checksum, GUID and fields in ``fmi2DeSerializeFMUstate``
(``cosim/export/native/c/fmi2_cs.c``). Checked here in the codec, through fmpy and through a C
host (``tests/state_c_host.c``): a crafted pickle runs no code; truncated, extended,
bit-flipped, random and forged states are refused without a crash and name the check that
failed; a valid state still restores bit for bit in another instance.

PythonFMU 0.7.0 has no fmi2Error path for Python code: a refused state is fmi2Fatal there (the
instance is left as it was, but FMI 2.0 allows no further call to it); the native FMUs return
fmi2Error and stay usable.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import pickle
import random
import struct
import subprocess
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from controller.fmu.tendon_force_nmpc import TendonForceNmpc
from controller.fmu.tendon_force_pd import TendonForcePd
from cosim.export.native import CONTROLLER_ID, PLANT_ID
from fmu_src.actuator import TransportDelay
from fmu_src.fmi import state_format
from fmu_src.fmi.state_format import StateFormatError
from fmu_src.leg import HoppingParameters
from fmu_src.mtu_leg_plant import MtuLegPlant
from tests.c_hosts import c_host_environment, compile_c_host
from tests.fmu_stepping import SteppedFmu, extracted, model_description

#: The project's PythonFMU FMUs (model identifier -> slave class) and all its FMUs.
SLAVES = {"MtuLegPlant": MtuLegPlant, "TendonForceNmpc": TendonForceNmpc,
          "TendonForcePd": TendonForcePd}
PYTHONFMU = set(SLAVES)
FMUS = [*SLAVES, PLANT_ID, CONTROLLER_ID]
C_HOST_SOURCE = Path(__file__).with_name("state_c_host.c")
STEPS = 120   # steps before a state is taken (the first pulse starts at 10 ms), and after


# ---------------------------------------------------------------------------------------- codec

def _framed(text: bytes) -> bytes:
    """``text`` as the body of a state of this format, with a correct header and checksum."""
    head = struct.pack("<8sIQ", state_format.MAGIC, state_format.FORMAT_VERSION, len(text)) + text
    return head + hashlib.sha256(head).digest()


def _forged(body: object) -> bytes:
    """A state of this format with a correct checksum around any body: what a writer who means
    harm can make (the checksum detects corruption, not intent)."""
    return _framed(json.dumps(body).encode("utf-8"))


def _body(attributes: dict) -> dict:
    return {"model": "M", "guid": None, "attributes": attributes}


@dataclass
class _Local:      # a test class: not of the project's state packages
    x: float = 1.0


def test_values_round_trip_bit_for_bit():
    delay = TransportDelay(3, initial=1.5)
    delay.push(2.5)
    values = {
        "floats": [0.1, -0.0, math.inf, -math.inf, 5e-324, 1.7976931348623157e308],
        "nan": math.nan, "ints": [0, -1, 2**70], "flags": (True, False, None),
        "text": "Achilles ∂", "set": {"a", "b"}, "frozen": frozenset({1, 2}),
        "window": deque([1.0, 2.5], maxlen=4),
        "dict": {1: "one", (2, 3): [4.0], "k": {"nested": np.float64(0.3)}},
        "array": np.arange(12, dtype=float).reshape(3, 4) / 7.0,
        "fortran": np.asfortranarray(np.eye(3)), "ints32": np.array([1, -2], dtype=np.int32),
        "bools": np.array([True, False]), "empty": np.zeros((0, 3)),
        "big_endian": np.array([1.5, 2.5], dtype=">f8"),
        "params": HoppingParameters(), "delay": delay,
    }
    data = state_format.encode("M", "{guid}", values, ("fmu_src.actuator:TransportDelay",))
    model, guid, back = state_format.decode(data, ("fmu_src.actuator:TransportDelay",))
    assert (model, guid) == ("M", "{guid}") and set(back) == set(values)
    for name in ("floats", "ints", "flags", "text", "set", "frozen", "params"):
        assert back[name] == values[name] and type(back[name]) is type(values[name]), name
    assert [struct.pack("<d", v) for v in back["floats"]] == [struct.pack("<d", v)
                                                              for v in values["floats"]]
    assert math.isnan(back["nan"])
    assert back["window"] == values["window"] and back["window"].maxlen == 4
    assert back["dict"][(2, 3)] == [4.0] and type(back["dict"]["k"]["nested"]) is np.float64
    for name in ("array", "fortran", "ints32", "bools", "empty", "big_endian"):
        assert back[name].shape == values[name].shape
        assert back[name].dtype == values[name].dtype.newbyteorder("=")
        assert back[name].tobytes() == values[name].astype(back[name].dtype).tobytes()
        assert back[name].flags.writeable
    assert state_format.encode("M", "{guid}", back, ("fmu_src.actuator:TransportDelay",)) == data
    assert type(back["delay"]) is TransportDelay and back["delay"].__dict__ == delay.__dict__
    assert back["delay"].pending == [1.5, 1.5, 2.5] and back["delay"].push(4.0) == 1.5


@pytest.mark.parametrize("value, message", [
    (lambda: 0, "function cannot be serialised"),
    (print, "builtin_function_or_method cannot be serialised"),
    (_Local(), "_Local cannot be serialised"),
    (TransportDelay.__new__(TransportDelay), "must be named in the FMU's fmu_state_classes"),
    (np.array([object()]), "dtype object cannot be serialised"),
    (Path("."), "cannot be serialised"),
])
def test_what_is_not_data_is_not_serialised(value, message):
    with pytest.raises(TypeError, match=message):
        state_format.encode("M", None, {"x": {"y": [value]}})


def test_shared_and_cyclic_objects_are_not_serialised():
    shared = [1.0]
    with pytest.raises(TypeError, match=r"x\[1\]: a list reachable twice"):
        state_format.encode("M", None, {"x": [shared, shared]})
    cycle: list = []
    cycle.append(cycle)
    with pytest.raises(TypeError, match="reachable twice"):
        state_format.encode("M", None, {"x": cycle})
    frozen = HoppingParameters()   # immutable: two copies behave as one
    state_format.encode("M", None, {"x": [frozen, frozen]})


def _valid() -> bytes:
    return state_format.encode("M", None, {"level": 1.5, "history": [1.0, 2.0],
                                           "params": HoppingParameters()})


@pytest.mark.parametrize("mutate, check", [
    (lambda b: b[:-1], "length"),
    (lambda b: b[:20], "size"),
    (lambda b: b + b"\0", "length"),
    (lambda b: b"XX" + b[2:], "magic"),
    (lambda b: b[:8] + struct.pack("<I", 2) + b[12:], "version"),
    (lambda b: bytes(random.Random(1).randrange(256) for _ in b), "magic"),
    (lambda b: pickle.dumps({"tag": "tendon-force-nmpc/fmu-state/1", "x": "y" * 40}), "magic"),
])
def test_malformed_bytes_are_refused_naming_the_check(mutate, check):
    with pytest.raises(StateFormatError, match=f"^{check}: "):
        state_format.decode(mutate(_valid()))


def test_every_flipped_bit_is_refused():
    data = _valid()
    for position in range(len(data)):
        for bit in (0, 5):
            flipped = bytearray(data)
            flipped[position] ^= 1 << bit
            with pytest.raises(StateFormatError):
                state_format.decode(bytes(flipped))


@pytest.mark.parametrize("attributes, message", [
    ({"x": {"$object": "os:system", "attributes": {}}}, "not of the project's state packages"),
    ({"x": {"$object": "builtins:eval", "attributes": {}}}, "not of the project's state packages"),
    ({"x": {"$object": "subprocess:Popen", "attributes": {}}}, "not of the project's state"),
    ({"x": {"$object": "fmu_src.actuator:TransportDelay", "attributes": {}}},
     "not a state class of this FMU"),
    ({"x": {"$object": "fmu_src.fmi.slave:SafeSlave", "attributes": {}}},
     "not a state class of this FMU"),
    ({"x": {"$object": "fmu_src.leg:HoppingParameters", "attributes": {"mass": 1.0}}},
     "needs the fields"),
    ({"x": {"$object": "fmu_src.leg:HoppingParameters.__init__.__globals__", "attributes": {}}},
     "is not a class name"),
    ({"x": {"$object": "fmu_src.not_a_module:Thing", "attributes": {}}}, "is not loaded"),
    ({"x": {"$object": "fmu_src.leg:standing_state", "attributes": {}}},
     "is not a class defined there"),
    ({"x": {"$enum": "fmu_src.leg:HoppingParameters", "name": "x"}}, "is not a member"),
    ({"x": {"$exec": "import os"}}, "unknown tag"),
    ({"x": {"$ndarray": "|O", "shape": [1], "data": ""}}, "needs a dtype"),
    ({"x": {"$ndarray": "<f8", "shape": [2], "data": base64.b64encode(b"\0" * 8).decode()}},
     "needs 16 bytes"),
    ({"x": {"$float": "1e400"}}, "must be one of"),
    ({"x": {"$set": [[1]], "frozen": False}}, "unhashable"),
    ({"x": {"$tuple": [], "extra": 1}}, "needs the keys"),
    ({"x": {}}, "unexpected JSON dict"),
])
def test_forged_structures_are_refused(attributes, message):
    with pytest.raises(StateFormatError, match=message):
        state_format.decode(_forged(_body(attributes)))


def test_a_plain_class_cannot_get_a_property_set():
    """Setting a data descriptor would run the class's code: only plain attributes are set
    (``TransportDelay.pending`` is a property)."""
    attributes = {"x": {"$object": "fmu_src.actuator:TransportDelay",
                        "attributes": {"steps": 1, "pending": [1.0]}}}
    with pytest.raises(StateFormatError, match="TransportDelay.pending is not a plain attribute"):
        state_format.decode(_forged(_body(attributes)), ("fmu_src.actuator:TransportDelay",))


def test_deep_nesting_and_non_finite_literals_are_refused():
    deep: object = 1.0
    for _ in range(200):
        deep = [deep]
    with pytest.raises(StateFormatError, match="nested more than"):
        state_format.decode(_forged(_body({"x": deep})))
    with pytest.raises(StateFormatError, match="JSON: .*NaN is not allowed"):
        state_format.decode(_framed(b'{"model": "M", "guid": null, "attributes": {"x": NaN}}'))


# ------------------------------------------------------------------------------- through fmpy

@pytest.fixture(scope="module")
def fmus(fmu_dir, native_fmus) -> dict[str, Path]:
    """This run's FMUs (tests/conftest.py) by model identifier."""
    built = {**{path.stem: path for path in fmu_dir.glob("*.fmu")}, **native_fmus}
    if CONTROLLER_ID not in built:
        pytest.skip("the controller package does not provide the native NMPC's sources")
    return built


def _instance(fmus, name: str, instance: str = "state") -> SteppedFmu:
    return SteppedFmu(fmus[name], instance)


def _initialised(fmus, name: str, instance: str) -> SteppedFmu:
    fmu = _instance(fmus, name, instance)
    # no solve deadline: deterministic on a loaded machine
    return fmu.start(**({"solve_deadline": 0.0} if "solve_deadline" in fmu.vr else {}))


def _run(fmu: SteppedFmu, inputs: list[dict[str, float]], k0: int) -> list[list[float]]:
    """Steps from k0 with the given inputs (those the FMU has), every Real output after each
    but solve_time (wall time)."""
    names = [v.name for v in fmu.model_description.modelVariables
             if v.causality == "output" and v.type == "Real" and v.name != "solve_time"]
    wanted = [v.name for v in fmu.model_description.modelVariables if v.causality == "input"]
    rows = []
    for k, values in enumerate(inputs, start=k0):
        fmu.set(**{n: values[n] for n in wanted if n in values})
        fmu.step(k * 1e-3, 1e-3)
        rows.append(fmu.get(*names))
    return rows


@pytest.fixture(scope="module")
def plant_inputs(fmus) -> list[dict[str, float]]:
    """What a controller measures: the plant's outputs over 2 x STEPS unassisted steps."""
    with _initialised(fmus, "MtuLegPlant", "recorder") as plant:
        names = [v.name for v in plant.model_description.modelVariables
                 if v.causality == "output" and v.type == "Real"]
        rows = []
        for k in range(2 * STEPS):
            plant.step(k * 1e-3, 1e-3)
            rows.append(dict(zip(names, plant.get(*names), strict=True)))
    return [{**row, "actuator_force": 100.0 * (k % 7)} for k, row in enumerate(rows)]


@pytest.fixture(scope="module")
def saved_states(fmus, plant_inputs) -> dict[str, bytes]:
    """A serialised state of each FMU after STEPS steps."""
    states = {}
    for name in FMUS:
        with _initialised(fmus, name, "saver") as fmu:
            _run(fmu, plant_inputs[:STEPS], 0)
            state = fmu.get_state()
            states[name] = bytes(fmu.serialise_state(state))
            fmu.free_state(state)
    return states


def _payload(marker: Path) -> bytes:
    """A pickle whose loading runs a shell command that creates ``marker``."""

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    return pickle.dumps(Payload())


def _variants(valid: bytes, marker: Path) -> dict[str, bytes]:
    flipped = bytearray(valid)
    flipped[len(valid) // 2] ^= 0x10
    return {"pickle": _payload(marker), "truncated": valid[:-1], "extended": valid + b"\0",
            "bit-flipped": bytes(flipped),
            "random": bytes(random.Random(29).randrange(256) for _ in valid)}


def test_the_payload_runs_code_when_unpickled(tmp_path):
    """The crafted pickle is live: loading it with pickle creates the marker file."""
    marker = tmp_path / "unpickled"
    pickle.loads(_payload(marker))
    assert marker.exists()


@pytest.mark.parametrize("name", FMUS)
def test_no_malformed_state_is_restored_and_none_runs_code(name, fmus, saved_states, tmp_path):
    marker = tmp_path / "ran"
    for variant, data in _variants(saved_states[name], marker).items():
        with _instance(fmus, name, variant) as fmu:
            with pytest.raises(FMICallException) as refusal:
                state = fmu.deserialise_state(data)      # native: refused here
                fmu.set_state(state)                     # PythonFMU: refused here (fatal)
            assert not marker.exists(), f"{name}: the {variant} state ran code"
            text = "\n".join(fmu.messages)
            assert "refused" in text, (variant, text)
            if name in PYTHONFMU:
                assert fmu.state == "fatal"              # PythonFMU 0.7.0: no fmi2Error path
                continue                                 # after fmi2Fatal: no further call
            assert "fmi2DeSerializeFMUstate" in str(refusal.value)
            fmu.setup()                                  # fmi2Error: the instance goes on
            fmu.enter_initialisation()
            fmu.exit_initialisation()


def _classes(name: str) -> tuple[str, ...]:
    """The plain classes the FMU's state may hold (its slave's ``fmu_state_classes``)."""
    return SLAVES[name].fmu_state_classes


@pytest.mark.parametrize("name", sorted(PYTHONFMU))
def test_a_state_of_another_fmu_or_build_is_refused_by_name(name, fmus, saved_states):
    other = "TendonForcePd" if name != "TendonForcePd" else "MtuLegPlant"
    with _instance(fmus, name, "foreign") as fmu:
        with pytest.raises(FMICallException):
            fmu.set_state(fmu.deserialise_state(saved_states[other]))
        assert any(f"model: the state is of {other}, this FMU is {name}" in m
                   for m in fmu.messages), fmu.messages
    model, _, attributes = state_format.decode(saved_states[name], _classes(name))
    rebuilt = state_format.encode(model, "{another-build}", attributes, _classes(name))
    with _instance(fmus, name, "another-build") as fmu:
        with pytest.raises(FMICallException):
            fmu.set_state(fmu.deserialise_state(rebuilt))
        assert any("GUID: the state is of the FMU build {another-build}" in m
                   for m in fmu.messages)


@pytest.mark.parametrize("name", sorted(PYTHONFMU))
def test_a_parameter_out_of_its_range_in_a_state_is_refused(name, fmus, saved_states):
    with _instance(fmus, name, "range") as fmu:
        parameter = next(v for v in fmu.model_description.modelVariables
                         if v.causality == "parameter" and v.type == "Real" and v.max is not None)
        model, guid, attributes = state_format.decode(saved_states[name], _classes(name))
        attributes[parameter.name] = float(parameter.max) * 2 + 1
        forged = state_format.encode(model, guid, attributes, _classes(name))
        with pytest.raises(FMICallException):
            fmu.set_state(fmu.deserialise_state(forged))
        assert any(f"variable {parameter.name} = " in m and "is outside" in m
                   for m in fmu.messages), fmu.messages


@pytest.mark.parametrize("initialised", [True, False], ids=["into-initialised", "into-instantiated"])
@pytest.mark.parametrize("name", FMUS)
def test_a_valid_state_restores_bit_for_bit_in_another_instance(name, initialised, fmus,
                                                                saved_states, plant_inputs):
    """The continuation from a deserialised state equals the uninterrupted run, restored into
    an initialised instance or into one just instantiated (a saved operating point)."""
    with _initialised(fmus, name, "uninterrupted") as uninterrupted:
        expected = _run(uninterrupted, plant_inputs, 0)[STEPS:]
    with (_initialised(fmus, name, "restored") if initialised
          else _instance(fmus, name, "restored")) as restored:
        restored.set_state(restored.deserialise_state(saved_states[name]))
        assert _run(restored, plant_inputs[STEPS:], STEPS) == expected


# ---------------------------------------------------------------------------------- a C host

@pytest.fixture(scope="module")
def state_c_host(tmp_path_factory) -> Path:
    return compile_c_host(C_HOST_SOURCE, tmp_path_factory.mktemp("state_c_host"), "-Wextra")


def _c_host_run(state_c_host, fmus, name, files, steps=0, output="tendon_force"):
    md = model_description(fmus[name])
    vr = {v.name: v.valueReference for v in md.modelVariables}
    environment = c_host_environment() if name in PYTHONFMU else dict(os.environ)
    return subprocess.run([str(state_c_host), str(extracted(fmus[name])),
                           md.coSimulation.modelIdentifier, md.guid, str(steps),
                           str(vr.get(output, 0)), *map(str, files)],
                          capture_output=True, text=True, env=environment, timeout=300)


@pytest.mark.parametrize("name", FMUS)
def test_a_c_host_gets_every_malformed_state_refused_without_a_crash(name, fmus, saved_states,
                                                                     state_c_host, tmp_path):
    marker = tmp_path / "ran"
    files = []
    for variant, data in _variants(saved_states[name], marker).items():
        files.append(tmp_path / f"{variant}.state")
        files[-1].write_bytes(data)
    # PythonFMU refuses with fmi2Fatal, after which a host calls nothing: a process per state
    batches = [[f] for f in files] if name in PYTHONFMU else [files]
    for batch in batches:
        done = _c_host_run(state_c_host, fmus, name, batch)
        assert done.returncode == 0, (done.returncode, done.stdout, done.stderr[-3000:])
        lines = done.stdout.splitlines()
        assert len(lines) == len(batch), done.stdout
        for line, path in zip(lines, batch, strict=True):
            status = dict(part.split("=") for part in line.split()[1:])
            refused_at = "set" if name in PYTHONFMU else "deserialize"
            assert int(status[refused_at]) in (3, 4), line      # fmi2Error or fmi2Fatal
            assert path.name in line
        assert "refused" in done.stderr
    assert not marker.exists()


@pytest.mark.parametrize("name", ["MtuLegPlant", "MtuLegPlantNative"])
def test_a_c_host_restores_a_serialised_state_bit_for_bit(name, fmus, state_c_host, tmp_path):
    done = _c_host_run(state_c_host, fmus, name, [], steps=STEPS)
    assert done.returncode == 0, (done.stdout, done.stderr[-3000:])
    assert done.stdout.strip() == f"round-trip equal=1 steps={STEPS}"
