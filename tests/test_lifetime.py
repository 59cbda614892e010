"""fmu_src.fmi.lifetime: the project's FMUs leave no CasADi object alive once a host has
terminated or freed their instances (a C host finalises the interpreter after CasADi's static
destructors, where destroying one segfaults), and instances still work after a full free.

The C hosts themselves are in tests/test_fmucheck.py and tests/test_other_masters.py.
"""

from __future__ import annotations

import gc
import json
import math
import subprocess
import sys
import textwrap
import weakref
from collections.abc import Iterator
from pathlib import Path

import pytest
from pythonfmu import Real

from controller.fmu.parameters import CONTROLLER
from controller.fmu.tendon_force_nmpc import TendonForceNmpc
from fmu_src.fmi import lifetime
from fmu_src.fmi.slave import FmiCallbackError
from fmu_src.leg import HoppingParameters, fiber_state_to_force_state, standing_state
from fmu_src.mtu_leg_plant import MtuLegPlant


@pytest.fixture
def no_automatic_gc() -> Iterator[None]:
    """What a reference cycle would leave behind stays visible: no collection runs by itself."""
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def _run(slave, steps: int = 3) -> None:
    """A host's calls: set up, initialise, step, read outputs, save and restore the state."""
    slave.setup_experiment(0.0, None, None)
    slave.enter_initialization_mode()
    if isinstance(slave, TendonForceNmpc):
        slave.solve_deadline = 0.0
    slave.exit_initialization_mode()
    reals = {v.name: vr for vr, v in slave.vars.items() if isinstance(v, Real)}
    if isinstance(slave, TendonForceNmpc):   # the standing plant as the measurement
        params = HoppingParameters()
        measured = fiber_state_to_force_state(standing_state(params), params)
        names = ["tendon_force", "mtu_length", "mtu_velocity", "activation"]
        slave.set_real([reals[n] for n in names], [float(v) for v in measured])
    for k in range(steps):
        assert slave.do_step(k * 1e-3, 1e-3)
    # an optional input (start NaN, "not measured": the NMPC's force sensor) left unset stays NaN
    optional = ({n for n in CONTROLLER.names("input") if CONTROLLER[n].optional}
                if isinstance(slave, TendonForceNmpc) else set())
    assert all(math.isnan(v) for v in slave.get_real([reals[n] for n in optional]))
    assert all(math.isfinite(v) for v in slave.get_real([vr for n, vr in reals.items()
                                                         if n not in optional]))
    slave._set_fmu_state(slave._get_fmu_state())


@pytest.mark.parametrize("terminate", [True, False], ids=["terminated", "freed-unterminated"])
@pytest.mark.parametrize("slave_class", [MtuLegPlant, TendonForceNmpc])
def test_dropping_an_instance_frees_it_at_once(no_automatic_gc, slave_class, terminate):
    """fmi2FreeInstance drops PythonFMU's one reference: that must free the instance, with its
    CasADi objects, then and there (PythonFMU's own accessor closures made a reference cycle,
    which left it to the interpreter's final collection)."""
    slave = slave_class(instance_name="cycle-check")
    _run(slave)
    if terminate:
        slave.terminate()
    probe = weakref.ref(slave)
    del slave
    assert probe() is None, "the instance is in a reference cycle: " + ", ".join(
        type(r).__name__ for r in gc.get_referrers(probe()))


def test_every_exception_out_of_a_callback_is_balanced(monkeypatch):
    """PythonFMU drops one reference to the instance on any exception out of a callback, and
    an instance in no cycle has no reference to spare: each exception must come with exactly
    one extra reference (else the host's next call uses a freed instance)."""
    plant = MtuLegPlant(instance_name="balance")
    _run(plant)
    refusals = [
        (FmiCallbackError, lambda: plant.set_real([99999], [1.0])),    # unknown value reference
        (FmiCallbackError, lambda: plant.get_real([99999])),
        (FmiCallbackError, lambda: plant._set_fmu_state("not a state")),
        (FmiCallbackError, lambda: plant.setup_experiment(0.0, None, None)),   # out of sequence
    ]
    monkeypatch.setattr(plant, "step", lambda t, h: (_ for _ in ()).throw(KeyboardInterrupt()))
    refusals.append((KeyboardInterrupt, lambda: plant.do_step(3e-3, 1e-3)))  # goes on, balanced
    for kind, call in refusals:
        before = sys.getrefcount(plant)
        with pytest.raises(kind) as raised:
            call()
        raised.traceback = None       # the traceback's frames hold the instance too
        del raised
        assert sys.getrefcount(plant) == before + 1, kind


def test_terminate_releases_the_numerics_and_retires_the_instance():
    before = lifetime.live_instances()
    plant, nmpc = MtuLegPlant(instance_name="plant"), TendonForceNmpc(instance_name="nmpc")
    assert lifetime.live_instances() == before + 2
    for slave in (plant, nmpc):
        _run(slave)
    plant.terminate()
    nmpc.terminate()
    assert not plant.holds_numerics
    assert not nmpc.holds_numerics and nmpc.keeps_controller_state   # state kept
    assert lifetime.live_instances() == before
    # outputs stay readable after fmi2Terminate, a step is refused
    assert plant.get_real([0]) == [float(plant.actuator_force)]
    assert not plant.do_step(3e-3, 1e-3)


def test_a_refused_initialisation_retires_the_instance():
    """After fmi2Fatal a host must not call the instance again, not even fmi2FreeInstance."""
    before = lifetime.live_instances()
    plant = MtuLegPlant(instance_name="bad")
    assert lifetime.live_instances() == before + 1
    plant.setup_experiment(0.0, None, None)
    plant.enter_initialization_mode()
    plant.body_weight = -1.0
    with pytest.raises(RuntimeError, match="body_weight = -1.0 is out of range"):
        plant.exit_initialization_mode()
    assert lifetime.live_instances() == before


def test_a_process_cache_is_registered_weakly_and_cleared():
    calls = []

    @lifetime.process_cache(maxsize=4)
    def square(x: float) -> float:
        calls.append(x)
        return x * x

    assert square(3.0) == 9.0 and square(3.0) == 9.0 and calls == [3.0]
    assert square in lifetime.registered_caches()
    assert lifetime.clear_process_caches() >= 1
    assert square(3.0) == 9.0 and calls == [3.0, 3.0]
    # PythonFMU runs a slave module's body again at every fmi2Instantiate: the caches that
    # body defines again are garbage at once and must not pile up in the registry
    count = len(lifetime.registered_caches())
    for _ in range(50):
        lifetime.process_cache()(lambda x: x)
    gc.collect()
    assert len(lifetime.registered_caches()) == count


# --------------------------------------------------------------------------------------- the host
HOST = textwrap.dedent("""
    import gc, json, sys
    from cosim.master import CoSimulation, MasterError

    def casadi_alive():
        # every CasADi object the collector knows, seen without fmu_src's own helpers
        return sorted(type(o).__name__ for o in gc.get_objects()
                      if type(o).__module__ == "casadi.casadi")

    plant, controller = sys.argv[1], sys.argv[2]
    cases = [(f"plant {m}", None, {"contraction_model": m})
             for m in ("linearised", "regression", "ceinms", "degroote", "undamped")]
    cases += [("rti", controller, {"solve_deadline": 0.0}), ("ipopt", controller, {"solver": "ipopt"}),
              ("refused", controller, {"body_weight": -1.0})]
    report = {"alive": {}, "runs": {}}
    for key, ctrl, parameters in cases:
        try:
            with CoSimulation.from_fmus(plant, ctrl, parameters) as loop:
                report["runs"][key] = loop.run(0.02).columns["tendon_force"].tolist()
        except MasterError as exc:
            report["runs"][key] = str(exc)
        report["alive"][key] = casadi_alive()
    # instances work again after a full free (the caches are rebuilt)
    with CoSimulation.from_fmus(plant, controller, {"solve_deadline": 0.0}) as loop:
        report["runs"]["rti again"] = loop.run(0.02).columns["tendon_force"].tolist()
    report["alive"]["rti again"] = casadi_alive()
    print(json.dumps(report))
""")


@pytest.fixture(scope="module")
def host_report(plant_fmu, controller_fmu) -> dict:
    plant, controller = plant_fmu, controller_fmu
    assert (Path(plant).stem, Path(controller).stem) == ("MtuLegPlant", "TendonForceNmpc")
    done = subprocess.run([sys.executable, "-c", HOST, str(plant), str(controller)],
                          capture_output=True, text=True, timeout=900, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_python_host_that_freed_every_instance_holds_no_casadi_object(host_report):
    """Each loop (every plant model, both NMPC back-ends, a failing step, a refused
    initialisation) closed by our master: nothing of CasADi is left in the process."""
    assert host_report["alive"] == {key: [] for key in host_report["alive"]}
    assert "returned fmi2DoStep failed with status 2 (discard)" in host_report["runs"]["plant undamped"]
    assert "body_weight = -1.0 is out of range" in host_report["runs"]["refused"]


def test_instances_made_after_a_full_free_run_the_same(host_report):
    runs = host_report["runs"]
    assert runs["rti again"] == runs["rti"]
