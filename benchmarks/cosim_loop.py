"""Section ``cosim``: the closed loop through the two FMUs with the fmpy master.

:class:`cosim.master.CoSimulation` (Gauss-Seidel, 1 ms steps) runs unchanged with a timing hook
(:class:`LoopTimes`, the master's ``step_times`` hook): the master measures the start of every
macro step and each FMU's ``fmi2DoStep``, so the time between two step starts is one whole loop
step (master bookkeeping, get/set, both doSteps).

The split per step: plant doStep, controller doStep (of which the NMPC solve is the FMU's own
``solve_time`` output), and the rest (master + get/set exchange) = step - both doSteps. Baselines
in the same run:

- a loop of two trivial PythonFMU FMUs with the same variables and an empty ``do_step``, built
  here: the FMU call overhead of PythonFMU + fmpy + the master with no model work;
- getReal / setReal of the exchanged variables timed alone on the live FMUs (preallocated ctypes
  buffers, as the master's loop).

If :mod:`cosim.export.native` builds, the all-native loop (C FMUs) is measured the same way. The NMPC's
deadline fallback is disabled (``solve_deadline = 0``), as in section ``nmpc``. A short warm-up
co-simulation of the same FMUs runs (and is discarded) before each measured one.
"""

from __future__ import annotations

import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from benchmarks.timing import Figure, Goal, Scalar, figure, quiet_collector, time_calls
from controller.fmu.parameters import CONTROLLER
from cosim.master import CoSimulation, interrupts
from fmu_src.fmi.parameters import PLANT

STEP = 1e-3
GOAL_RTF = 4.0
#: Issue 27's goals for the FMU default configuration (robust) through the PythonFMU pair: the
#: closed loop's real-time factor and the controller's doStep median [us].
GOAL_ROBUST_RTF = 8.0
GOAL_ROBUST_DO_STEP_US = 60.0
#: And through the native pair (the native controller's default build, robust): its NMPC solve
#: median [us], its ratio to the native default configuration's in the same run, the RTF.
GOAL_NATIVE_ROBUST_SOLVE_US = 30.0
GOAL_NATIVE_ROBUST_SOLVE_RATIO = 1.5
GOAL_NATIVE_ROBUST_RTF = 20.0
PLANT_OUTPUTS = PLANT.names("output")
CONTROLLER_INPUTS = CONTROLLER.names("input")
CONTROLLER_OUTPUTS = CONTROLLER.names("output")

_NULL_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {class_name}(Fmi2Slave):
    """Benchmark baseline: the variables of the project's {what} FMU, an empty do_step."""

    author = "benchmarks"
    description = "trivial FMU for the FMU call overhead baseline"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in {inputs!r}:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in {outputs!r}:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''


def build_null_fmus(dest: Path) -> tuple[Path, Path]:
    """Two trivial PythonFMU FMUs with the plant's and the controller's variables."""
    from cosim.export.pythonfmu import build_fmu

    paths = []
    for class_name, what, inputs, outputs in (
            ("BenchNullPlant", "plant", ("actuator_force",), PLANT_OUTPUTS),
            ("BenchNullController", "controller", CONTROLLER_INPUTS, CONTROLLER_OUTPUTS)):
        script = dest / "scripts" / f"{class_name.lower()}_slave.py"
        script.parent.mkdir(parents=True, exist_ok=True)
        script.write_text(textwrap.dedent(_NULL_SLAVE.format(
            class_name=class_name, what=what, inputs=inputs, outputs=outputs)), encoding="utf-8")
        paths.append(build_fmu(script, dest, model_identifier=class_name))
    return paths[0], paths[1]


class LoopTimes:
    """Master hook: the per-step times the master measures (``perf_counter_ns`` at each step's
    start, each doStep's duration), kept in preallocated arrays."""

    def __init__(self, capacity: int) -> None:
        self.start = np.zeros(capacity, dtype=np.int64)
        self.controller = np.zeros(capacity, dtype=np.int64)
        self.plant = np.zeros(capacity, dtype=np.int64)
        self.count = 0

    def step_times(self, _k: int, start_ns: int, controller_ns: int, plant_ns: int) -> None:
        i = self.count
        self.start[i] = start_ns
        self.controller[i] = controller_ns
        self.plant[i] = plant_ns
        self.count = i + 1

    def step_durations(self) -> np.ndarray:
        """Wall time of each whole step [ns] (between consecutive step starts)."""
        return np.diff(self.start[:self.count])


def timing_overhead(repetitions: int) -> Figure:
    """The timing hook's own cost per step: the master's clock reads around a no-op doStep and
    the hook call (it is inside the loop-step figures below)."""
    times = LoopTimes(repetitions + repetitions // 10 + 1)
    clock = time.perf_counter_ns

    def one(_i: int) -> None:
        start = clock()
        c0 = clock()
        controller = clock() - c0
        p0 = clock()
        times.step_times(0, start, controller, clock() - p0)

    samples = time_calls(one, repetitions, repetitions // 10)
    return figure("cosim.timing_wrapper", "step timing hook around a no-op (included in the "
                  "figures below)", samples, "us", repetitions // 10, scale=1e-3)


def _exchange_calls(sim) -> dict:
    """getReal / setReal of the exchanged variables on the live FMUs, with the master's
    preallocated ports."""
    from cosim.master.fmu import RealPort

    system = sim.system
    plant_out = RealPort(sim.plant, sim.plant.component.names("output", ("Real",)))
    controller_in = RealPort(sim.controller, system.to_controller)
    controller_out = RealPort(sim.controller, sim.controller.component.names("output", ("Real",)))
    command_in = RealPort(sim.plant, system.to_plant)
    plant_out.get()                                     # current values
    controller_out.get()
    for j, name in enumerate(system.to_controller):
        controller_in.values[j] = plant_out.values[plant_out.names.index(name)]
    for j, name in enumerate(system.to_plant):
        command_in.values[j] = controller_out.values[controller_out.names.index(name)]
    return {"plant_getReal": lambda _i: plant_out.get(),
            "controller_setReal": lambda _i: controller_in.put(),
            "controller_getReal": lambda _i: controller_out.get(),
            "plant_setReal": lambda _i: command_in.put()}


def measure_loop(plant: Path, controller: Path, parameters: dict, duration: float,
                 warm_up_duration: float, exchange_repetitions: int) -> dict:
    """One timed co-simulation (after a discarded warm-up one) with the timing hook."""
    with CoSimulation.from_fmus(plant, controller, dict(parameters), step=STEP) as sim:
        sim.run(warm_up_duration)
    n = int(round(duration / STEP))
    with CoSimulation.from_fmus(plant, controller, dict(parameters), step=STEP) as sim:
        times = LoopTimes(n + 1)
        with quiet_collector():
            result = sim.run(duration, hooks=[times])
        step_ns = times.step_durations()           # n - 1 intervals: steps 0..n-2
        plant_ns = times.plant[:times.count]
        controller_ns = times.controller[:times.count]
        with interrupts.deferred():   # the calls run FMU code: a Ctrl-C waits until they end
            exchange_ns = {k: time_calls(call, exchange_repetitions, exchange_repetitions // 10)
                           for k, call in _exchange_calls(sim).items()}
    columns = result.columns
    return {"step_ns": step_ns, "plant_ns": plant_ns, "controller_ns": controller_ns,
            "rest_ns": step_ns - plant_ns[:len(step_ns)] - controller_ns[:len(step_ns)],
            "exchange_ns": exchange_ns, "wall_time_s": result.wall_time,
            "real_time_factor": result.real_time_factor, "steps": n, "columns": columns}


def _loop_figures(prefix: str, title: str, r: dict, warm_up: int,
                  baseline: str | None) -> list[Figure]:
    out = [figure(f"{prefix}.step", f"{title}: loop step (1 ms)", r["step_ns"], "us", warm_up,
                  baseline=f"{baseline}.step" if baseline else None, scale=1e-3),
           figure(f"{prefix}.plant_doStep", f"{title}: plant doStep", r["plant_ns"], "us", warm_up,
                  baseline=f"{baseline}.plant_doStep" if baseline else None, scale=1e-3),
           figure(f"{prefix}.controller_doStep", f"{title}: controller doStep", r["controller_ns"],
                  "us", warm_up, baseline=f"{baseline}.controller_doStep" if baseline else None,
                  scale=1e-3),
           figure(f"{prefix}.master_and_exchange", f"{title}: master + get/set (step - doSteps)",
                  r["rest_ns"], "us", warm_up,
                  baseline=f"{baseline}.master_and_exchange" if baseline else None, scale=1e-3)]
    if baseline is not None:   # a real NMPC (the trivial controller's solve_time stays 0)
        # row k holds the controller outputs after its doStep at t_k (k < n)
        solve = np.asarray(r["columns"]["solve_time"][:r["steps"]])
        out.append(figure(f"{prefix}.nmpc_solve", f"{title}: NMPC solve inside controller doStep "
                          "(FMU's solve_time)", solve, "us", warm_up, scale=1e6))
    for name, samples in r["exchange_ns"].items():
        out.append(figure(f"{prefix}.{name}", f"{title}: {name} alone", samples, "us",
                          len(samples) // 10, scale=1e-3))
    return out


def _native_goals(figures: list[Figure], scalars: list[Scalar]) -> list[Goal]:
    """Issue 27's goals for the native robust pair: its solve median, that median over the
    native default configuration's (the same run), its real-time factor."""
    solve = {f.id: f.median for f in figures}
    robust, default = solve["cosim.native_robust.nmpc_solve"], solve["cosim.native.nmpc_solve"]
    rtf = next(s.value for s in scalars if s.id == "cosim.native_robust.real_time_factor")
    return [Goal("cosim.native_robust.nmpc_solve", "native NMPC solve with robust: median <= "
                 f"{GOAL_NATIVE_ROBUST_SOLVE_US:g} us", "cosim.native_robust.nmpc_solve", robust,
                 GOAL_NATIVE_ROBUST_SOLVE_US, "<="),
            Goal("cosim.native_robust.solve_ratio", "native NMPC solve median, robust / default "
                 f"(the same run): <= {GOAL_NATIVE_ROBUST_SOLVE_RATIO:g}",
                 "cosim.native_robust.nmpc_solve / cosim.native.nmpc_solve", robust / default,
                 GOAL_NATIVE_ROBUST_SOLVE_RATIO, "<="),
            Goal("cosim.native_robust.rtf", "closed loop through the native FMUs, robust: "
                 f"real-time factor >= {GOAL_NATIVE_ROBUST_RTF:g}",
                 "cosim.native_robust.real_time_factor", rtf, GOAL_NATIVE_ROBUST_RTF, ">=")]


def run(duration: float, warm_up_duration: float, exchange_repetitions: int,
        native: bool = True) -> dict:
    """The PythonFMU loop, the trivial-FMU baseline and (if it builds) the all-native loop."""
    from cosim.export.pythonfmu import build_all

    figures: list[Figure] = []
    scalars: list[Scalar] = []
    goals: list[Goal] = []
    loops: dict[str, dict] = {}
    # the headline: the controller FMU's own default configuration, robust (its estimators and
    # the impulse cost around the NMPC), in the PythonFMU pair and in the native pair (the native
    # controller's default build); beside each the default configuration
    robust = {"solve_deadline": 0.0, "configuration": "robust"}
    parameters = {"solve_deadline": 0.0, "configuration": "default"}
    warm = int(round(warm_up_duration / STEP))
    with tempfile.TemporaryDirectory(prefix="bench_fmus_") as tmp:
        dest = Path(tmp)
        plant, controller = build_all(dest)[:2]
        null_plant, null_controller = build_null_fmus(dest / "null")
        configurations = [("trivial", "trivial FMUs", null_plant, null_controller, {}, None),
                          ("python_robust", "PythonFMU plant + NMPC, robust (the FMU default)",
                           plant, controller, robust, "cosim.trivial"),
                          ("python", "PythonFMU plant + NMPC, default configuration", plant,
                           controller, parameters, "cosim.trivial")]
        if native:
            try:
                from cosim.export.native import build_native_fmus, nmpc_fmu
                from cosim.export.native.build import build_native_fmu

                native_plant, native_controller = build_native_fmus(dest / "native")[:2]
                native_default = build_native_fmu(nmpc_fmu.spec({"configuration": "default"}),
                                                  dest / "native_default")
                configurations += [
                    ("native_robust", "native C plant + NMPC, robust (the FMU default)",
                     native_plant, native_controller, robust, "cosim.trivial"),
                    ("native", "native C plant + NMPC, default configuration", native_plant,
                     native_default, parameters, "cosim.trivial")]
            except Exception as exc:  # noqa: BLE001 - another engineer's part; report, go on
                loops["native"] = {"skipped": f"native FMUs did not build: "
                                              f"{type(exc).__name__}: {exc}"[:500]}
        else:
            loops["native"] = {"skipped": "disabled (--no-native)"}
        figures.append(timing_overhead(exchange_repetitions))
        for key, title, p, c, params, baseline in configurations:
            r = measure_loop(p, c, params, duration, warm_up_duration, exchange_repetitions)
            figures += _loop_figures(f"cosim.{key}", title, r, warm, baseline)
            rtf = r["real_time_factor"]
            scalars.append(Scalar(f"cosim.{key}.real_time_factor", f"{title}: real-time factor "
                                  "(simulated / wall)", rtf, "x"))
            info = {"fmus": [p.name, c.name], "steps": r["steps"], "wall_time_s": r["wall_time_s"],
                    "real_time_factor": rtf, "parameters": params}
            cols = r["columns"]
            if baseline is not None:   # the real NMPC
                info["solves_over_1ms"] = int(np.sum(np.asarray(cols["solve_time"]) > 1e-3))
                info["peak_tendon_force_N"] = float(np.max(cols["tendon_force"]))
                info["solver_failures"] = int(cols["solver_failures"][-1])
            loops[key] = info
    rtf = next(s.value for s in scalars if s.id == "cosim.python.real_time_factor")
    goals.append(Goal("cosim.python.rtf", f"closed loop through the PythonFMU FMUs: real-time "
                      f"factor >= {GOAL_RTF:g}", "cosim.python.real_time_factor", rtf, GOAL_RTF, ">="))
    robust_rtf = next(s.value for s in scalars if s.id == "cosim.python_robust.real_time_factor")
    goals.append(Goal("cosim.python_robust.rtf", "closed loop through the PythonFMU FMUs, robust: "
                      f"real-time factor >= {GOAL_ROBUST_RTF:g}",
                      "cosim.python_robust.real_time_factor", robust_rtf, GOAL_ROBUST_RTF, ">="))
    do_step = next(f.median for f in figures if f.id == "cosim.python_robust.controller_doStep")
    goals.append(Goal("cosim.python_robust.controller_doStep", "PythonFMU controller doStep with "
                      f"robust: median <= {GOAL_ROBUST_DO_STEP_US:g} us",
                      "cosim.python_robust.controller_doStep", do_step, GOAL_ROBUST_DO_STEP_US, "<="))
    if "native_robust" in loops:
        goals += _native_goals(figures, scalars)
    return {"config": {"duration_s": duration, "warm_up_duration_s": warm_up_duration,
                       "step_s": STEP, "order": "gauss-seidel",
                       "exchange_repetitions": exchange_repetitions,
                       "deadline_note": "solve_deadline = 0: fallback disabled for the measurement"},
            "figures": figures, "scalars": scalars, "goals": goals, "loops": loops}
