"""Section ``nmpc``: NMPC solve time per back-end over a closed loop (plant library, no FMUs).

Each run is :func:`controller.nmpc.simulate_closed_loop` of a fresh :class:`NmpcController`
(its constructor's three warm-up solves are not counted). Runs:

- ``ipopt``: the interior-point reference (CasADi + IPOPT, exact Hessian, the paper's solver);
- ``rti``: the real-time iteration (one SQP step per sample), QP condensed and solved by the
  dense QP solver (``controller/nlp/csrc/dense_qp.c``);
- ``rti-qrqp``: the same with the baseline QP solver (code-generated sqpmethod + qrqp);
- ``sqp``, ``sqp-qrqp``: the same solvers iterated to convergence (20 iterations at most);
- ``rti_aware`` / ``rti_aware_delay``: the actuator-aware NMPC (:mod:`controller.configurations.variants`:
  lag state, 8 x 1 + 6 x 5 ms horizon, periodic excitation forecast, positive-work penalty)
  told a 20 ms lag (a 30 ms lag and a 3 ms delay), the plant lagging the same, rti back-end:
  its goals are the rti goals, measured in the same run as ``rti``.

The deadline fallback is disabled (``deadline=None``): a late solve is only counted, never
replaced by the previous plan, so timing cannot change the trajectory and every back-end solves
the same sequence of problems. A solve is the controller's timed region (parameter packing, warm
start, solve, read-out); a step is the whole ``NmpcController.step`` call around it.
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.timing import Figure, Goal, Scalar, figure, quiet_collector
from controller.nlp.formulation import FormulationSettings
from controller.nmpc import NmpcController, simulate_closed_loop
from cosim.master import interrupts
from fmu_src import hopping
from fmu_src.activation import PulseTrain

#: name -> (back-end, solver options)
RUNS: dict[str, tuple[str, dict]] = {"rti": ("rti", {"max_iterations": 1, "qp": "condensed"}),
                                     "rti-qrqp": ("rti", {"max_iterations": 1, "qp": "qrqp"}),
                                     "sqp": ("rti", {"max_iterations": 20, "qp": "condensed"}),
                                     "sqp-qrqp": ("rti", {"max_iterations": 20, "qp": "qrqp"}),
                                     "ipopt": ("ipopt", {}),
                                     "rti_aware": ("rti", {"max_iterations": 1}),
                                     "rti_aware_delay": ("rti", {"max_iterations": 1})}
#: The actuator-aware runs: (lag time constant [s], delay [s]) told to the NMPC and in the plant.
AWARE_ACTUATORS = {"rti_aware": (0.020, 0.0), "rti_aware_delay": (0.030, 0.003)}
DEADLINE_S = 1e-3
GOAL_MEDIAN_US = 150.0
GOAL_P99_US = 500.0
GOAL_MAX_US = 1000.0
GOAL_SPEEDUP = 20.0


def closed_loop(name: str, duration: float, settings: FormulationSettings) -> dict:
    """One closed loop with back-end ``name``: solve and step times [s], counters, trajectory."""
    solver, options = RUNS[name]
    start = time.perf_counter()
    if name in AWARE_ACTUATORS:   # the plant (simulate_closed_loop) lags as the inner model
        from controller.configurations import variants
        from fmu_src.actuator import ActuatorParameters
        from fmu_src.leg import HoppingParameters

        model = HoppingParameters(actuator=ActuatorParameters(*AWARE_ACTUATORS[name]))
        controller = variants.make_nmpc("actuator_aware", model, hop_frequency=PulseTrain().frequency,
                                        solver=solver, solver_options=options, deadline=None)
    else:
        controller = NmpcController(settings, solver=solver, solver_options=options, deadline=None)
    build_s = time.perf_counter() - start
    n = int(round(duration / settings.sample_time)) + 1
    step_ns = np.zeros(n, dtype=np.int64)
    count = [0]
    inner = controller.step
    clock = time.perf_counter_ns

    def timed_step(measurement):
        t0 = clock()
        result = inner(measurement)
        step_ns[count[0]] = clock() - t0
        count[0] += 1
        return result

    controller.step = timed_step  # type: ignore[method-assign]
    try:
        with quiet_collector():
            start = time.perf_counter()
            trajectory = simulate_closed_loop(controller, duration)
            wall = time.perf_counter() - start
    finally:
        controller.close()
    stats = controller.stats
    return {"solve_s": np.asarray(stats.solve_times), "step_ns": step_ns[:count[0]],
            "trajectory": trajectory, "wall_s": wall, "build_s": build_s,
            "counts": {"steps": stats.steps, "solves": stats.solves,
                       "solves_over_1ms": int(np.sum(np.asarray(stats.solve_times) > DEADLINE_S)),
                       "deadline_misses_counted_by_controller": stats.deadline_misses,
                       "fallbacks": stats.fallbacks, "failures": stats.failures}}


def run(duration: float, solvers: tuple[str, ...] = ("ipopt", "rti", "sqp"),
        activation_prediction: str = "excitation") -> dict:
    """Closed loops for ``solvers``; figures in us, the ipopt/rti ratios and the goals."""
    settings = FormulationSettings(activation_prediction=activation_prediction)
    figures: list[Figure] = []
    scalars: list[Scalar] = []
    goals: list[Goal] = []
    runs: dict[str, dict] = {}
    trajectories = {}
    for name in solvers:
        interrupts.check()   # a Ctrl-C that CasADi's wrappers swallowed stops here
        r = closed_loop(name, duration, settings)
        interrupts.check()
        baseline = "nmpc.ipopt.solve" if name != "ipopt" and "ipopt" in solvers else None
        label = f"{name}: solve ({settings.horizon_steps} steps, {duration:g} s loop)"
        if name in AWARE_ACTUATORS:
            baseline = "nmpc.rti.solve" if "rti" in solvers else None
            lag, delay = AWARE_ACTUATORS[name]
            label = (f"{name}: solve (actuator-aware, lag {lag * 1e3:g} ms, delay {delay * 1e3:g} ms"
                     f", {duration:g} s loop)")
        figures.append(figure(f"nmpc.{name}.solve", label, r["solve_s"], "us", warm_up=3,
                              baseline=baseline, scale=1e6))
        figures.append(figure(f"nmpc.{name}.step", f"{name}: NmpcController.step", r["step_ns"],
                              "us", warm_up=3, scale=1e-3))
        trajectory = r["trajectory"]
        trajectories[name] = trajectory
        peaks = hopping.hop_peaks(trajectory.tendon_force, trajectory.excitation)
        runs[name] = {**r["counts"], "wall_time_s": r["wall_s"], "construction_s": r["build_s"],
                      "peak_tendon_force_N": float(np.max(trajectory.tendon_force)),
                      "hop_peaks_N": [round(float(p), 2) for p in peaks],
                      "actuator_force_range_N": [float(trajectory.actuator_force.min()),
                                                 float(trajectory.actuator_force.max())]}
    med = {f.id: f for f in figures}
    if "ipopt" in solvers:
        for name in solvers:
            if name == "ipopt":
                continue
            fast, ref = med[f"nmpc.{name}.solve"], med["nmpc.ipopt.solve"]
            scalars.append(Scalar(f"nmpc.speedup_{name}_median", f"ipopt / {name} solve (median)",
                                  ref.median / fast.median, "x"))
            scalars.append(Scalar(f"nmpc.speedup_{name}_p99", f"ipopt / {name} solve (p99)",
                                  ref.p99 / fast.p99, "x"))
            if name not in AWARE_ACTUATORS:   # the same plant and NLP as the ipopt run
                runs[name]["max_abs_tendon_force_difference_to_ipopt_N"] = float(np.max(np.abs(
                    trajectories[name].tendon_force - trajectories["ipopt"].tendon_force)))
    for name in [n for n in ("rti", *AWARE_ACTUATORS) if n in solvers]:
        rti = med[f"nmpc.{name}.solve"]
        goals += [Goal(f"nmpc.{name}.median", f"{name} median <= {GOAL_MEDIAN_US:g} us", rti.id,
                       rti.median, GOAL_MEDIAN_US, "<="),
                  Goal(f"nmpc.{name}.p99", f"{name} p99 <= {GOAL_P99_US:g} us", rti.id, rti.p99,
                       GOAL_P99_US, "<="),
                  Goal(f"nmpc.{name}.max", f"{name}: no solve over {GOAL_MAX_US:g} us in the loop",
                       rti.id, rti.max, GOAL_MAX_US, "<=")]
        if name != "rti" and "rti" in solvers:
            scalars.append(Scalar(f"nmpc.{name}_over_rti_median", f"{name} / rti solve (median, "
                                  "same run)", rti.median / med["nmpc.rti.solve"].median, "x"))
            scalars.append(Scalar(f"nmpc.{name}_over_rti_p99", f"{name} / rti solve (p99, same run)",
                                  rti.p99 / med["nmpc.rti.solve"].p99, "x"))
    if "rti" in solvers:
        rti = med["nmpc.rti.solve"]
        if "ipopt" in solvers:
            goals.append(Goal("nmpc.rti.speedup", f"rti >= {GOAL_SPEEDUP:g}x faster than ipopt "
                              "(median)", "nmpc.speedup_rti_median",
                              med["nmpc.ipopt.solve"].median / rti.median, GOAL_SPEEDUP, ">="))
    return {"config": {"duration_s": duration, "solvers": list(solvers),
                       "horizon_steps": settings.horizon_steps,
                       "activation_prediction": activation_prediction,
                       "deadline": None, "deadline_note": "fallback disabled for the measurement "
                       "(deadline=None); solves over 1 ms are counted from the solve times",
                       "options": {n: RUNS[n][1] for n in solvers}},
            "figures": figures, "scalars": scalars, "goals": goals, "runs": runs}
