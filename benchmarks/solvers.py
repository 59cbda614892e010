"""Section ``solvers``: the ``rti`` back-end's QP solvers side by side, in one run.

- ``qrqp``: the baseline, CasADi ``sqpmethod`` + ``qrqp`` on the multiple-shooting QP (generated C);
- ``condensed``: the condensed iteration (controller/nlp/condensing.py: generated condensing, the
  driver ``controller/nlp/csrc/nmpc_rti_condensed.c`` and the project's dense QP solver
  ``controller/nlp/csrc/dense_qp.c``).

Both libraries have the nlpsol ABI, so one C harness (``benchmarks/c/solver_replay.c``, no
Python) times them on the same kinds of problems, interleaved call by call:

1. the 4 s default closed loop: each back-end's own sequence of problems (its own shifted warm
   starts), recorded from :func:`controller.nmpc.simulate_closed_loop`;
2. 1000 random states (tendon force, MTU length and velocity, activation, excitation, previous
   force drawn over the loop's range), cold-started (model rollout, zero multipliers), the same
   problems for both.

Also: the Python controller's solve time (``NmpcController`` timed region, ctypes) over the same
closed loops, the callgrind instruction count per solve (load-independent), the function profile
of a condensed solve, and, where it can be installed (:mod:`benchmarks.acados_anchor`), acados SQP_RTI
+ FULL_CONDENSING_HPIPM on the same OCP, C loop and Python, in the same run.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.timing import Figure, Goal, Scalar, figure, quiet_collector
from controller.nlp.formulation import PARAMETER_NAMES, Formulation, RuntimeParameters
from controller.nlp.solvers import QP_SOLVERS, CompiledSqpBackend
from controller.nmpc import NmpcController, simulate_closed_loop
from fmu_src import hopping, leg

HARNESS_C = Path(__file__).resolve().parent / "c" / "solver_replay.c"
GOAL_NATIVE_MEDIAN_US = 40.0
GOAL_NATIVE_P99_US = 100.0
GOAL_PYTHON_MEDIAN_US = 100.0


def _record(backend: CompiledSqpBackend) -> np.ndarray:
    """The solver's inputs as one record (x0 p lbx ubx lbg ubg lam_x0 lam_g0)."""
    return np.concatenate([backend.x0, backend.p, backend.lbx, backend.ubx, backend.lbg,
                           backend.ubg, backend.lam_x0, backend.lam_g0])


def closed_loop(qp: str, duration: float) -> dict:
    """The default closed loop with the ``rti`` back-end and QP solver ``qp``: the recorded
    problems, the Python solve times [s], the trajectory and the library path."""
    controller = NmpcController(configuration="default",
                                solver="rti", solver_options={"qp": qp}, deadline=None)
    backend = controller.backend
    records: list[np.ndarray] = []

    def recording_solve(inner) -> bool:
        records.append(_record(backend))
        return inner()

    backend.solve_hook = recording_solve
    try:
        with quiet_collector():
            trajectory = simulate_closed_loop(controller, duration)
    finally:
        controller.close()
    return {"records": np.array(records), "solve_s": np.asarray(controller.stats.solve_times),
            "trajectory": trajectory, "library": str(backend.path),
            "failures": controller.stats.failures, "formulation": controller.formulation}


def random_problems(formulation: Formulation, count: int, seed: int = 18) -> np.ndarray:
    """``count`` cold-started problems at random states over the closed loop's range."""
    rng = np.random.default_rng(seed)
    runtime = RuntimeParameters()
    standing = leg.fiber_state_to_force_state(leg.standing_state(runtime.model), runtime.model)
    backend_like = type("Inputs", (), {})()
    lbx, ubx, lbg, ubg = formulation.bounds(runtime.actuator_force_max)
    records = []
    for _ in range(count):
        measurement = np.append(standing, 0.0)
        measurement[0] = rng.uniform(300.0, 2000.0)
        measurement[1] += rng.uniform(-0.005, 0.005)
        measurement[2] = rng.uniform(-0.4, 0.4)
        measurement[3] = rng.uniform(0.0, 1.0)
        measurement[4] = float(np.clip(measurement[3] + rng.uniform(-0.2, 0.2), 0.0, 1.0))
        p = formulation.parameter_vector(measurement, rng.uniform(0.0, 1000.0), runtime)
        backend_like.x0 = formulation.initial_guess(p)
        backend_like.p, backend_like.lbx, backend_like.ubx = p.copy(), lbx, ubx
        backend_like.lbg, backend_like.ubg = lbg, ubg
        backend_like.lam_x0 = np.zeros(lbx.size)
        backend_like.lam_g0 = np.zeros(lbg.size)
        records.append(_record(backend_like))
    return np.array(records)


def write_records(path: Path, formulation: Formulation, records: np.ndarray) -> Path:
    lay = formulation.layout
    header = np.array([lay.n_w, lay.n_g, formulation.nlp["p"].numel(), len(records)], np.int32)
    with open(path, "wb") as handle:
        handle.write(header.tobytes())
        handle.write(np.ascontiguousarray(records, np.float64).tobytes())
    return path


def compile_harness(directory: Path) -> Path:
    exe = directory / "solver_replay"
    subprocess.run([os.environ.get("CC", "gcc"), "-O2", "-std=c99", str(HARNESS_C), "-o", str(exe),
                    "-ldl"], check=True, capture_output=True, text=True)
    return exe


def replay(exe: Path, pairs: list[tuple[str, Path]], passes: int) -> list[dict]:
    """Run the harness on (library, data) pairs; per library its call times [ns] and failures."""
    args = [str(exe), str(passes)]
    for library, data in pairs:
        args += [library, str(data)]
    out = subprocess.run(args, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)["libraries"]


def callgrind(exe: Path, library: str, data: Path, directory: Path, tag: str) -> dict:
    """Instructions per solve (inside nmpc_solver, callees included) and the top functions."""
    if shutil.which("valgrind") is None:
        return {"skipped": "valgrind not found"}
    out = directory / f"callgrind.{tag}.out"
    subprocess.run(["valgrind", "--tool=callgrind", "--toggle-collect=nmpc_solver",
                    f"--callgrind-out-file={out}", str(exe), "1", library, str(data)],
                   check=True, capture_output=True, text=True)
    text = out.read_text(errors="replace")
    totals = re.search(r"^(?:summary|totals):\s+(\d+)", text, re.M)
    count = int(np.frombuffer(data.read_bytes()[:16], np.int32)[3])
    result = {"instructions_per_solve": int(totals.group(1)) / count if totals else None,
              "solves": count}
    if shutil.which("callgrind_annotate"):
        annotated = subprocess.run(["callgrind_annotate", "--inclusive=no", str(out)],
                                   capture_output=True, text=True).stdout
        top = []
        for line in annotated.splitlines():
            match = re.match(r"\s*([\d,]+)\s+\(\s*([\d.]+)%\)\s+(\S.*)$", line)
            if match and "PROGRAM TOTALS" not in line:
                top.append({"share_percent": float(match.group(2)),
                            "function": match.group(3).split(":")[-1].split(" [")[0].strip()})
        result["top_functions"] = top[:12]
    return result


QP_HARNESS_C = Path(__file__).resolve().parent / "c" / "dense_qp_replay.c"


def write_condensed_qps(path: Path, formulation: Formulation, records: np.ndarray) -> Path:
    """The condensed QPs of recorded solver calls, as the driver forms them at the first SQP
    iteration (condensing at x0, bounds relative to it, the multiplier guess from lam_x0 and
    lam_g0), for ``benchmarks/c/dense_qp_replay.c``."""
    import casadi as ca

    from controller.nlp import condensing

    function, layout = condensing.condensed_qp_function(formulation)
    lay = formulation.layout
    sizes = (lay.n_w, formulation.nlp["p"].numel(), lay.n_w, lay.n_w, lay.n_g, lay.n_g, lay.n_w,
             lay.n_g)
    rows = []
    for record in records:
        x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0 = np.split(record, np.cumsum(sizes)[:-1])
        H, f, at, c, _t_matrix, _t_vector = (np.array(ca.DM(v)) for v in function(x0, p))
        y = x0[layout.free]
        c = c.ravel()
        rows.append(np.concatenate([H.ravel(order="F"), f.ravel(), at.ravel(order="F"),
                                    lbx[layout.free] - y, ubx[layout.free] - y,
                                    lbg[layout.inequality] - c, ubg[layout.inequality] - c,
                                    lam_x0[layout.free], lam_g0[layout.inequality]]))
    header = np.array([layout.n_free, layout.n_inequality, len(rows)], np.int32)
    with open(path, "wb") as handle:
        handle.write(header.tobytes())
        handle.write(np.ascontiguousarray(rows, np.float64).tobytes())
    return path


def qp_alone(directory: Path, data: Path, passes: int, callgrind_count: int) -> dict:
    """dense_qp_solve alone on the condensed QPs of a closed loop, warm (the shifted multipliers)
    and cold: wall times [ns] and, under callgrind, instructions per solve."""
    from controller.nlp import condensing

    exe = directory / "dense_qp_replay"
    subprocess.run([os.environ.get("CC", "gcc"), "-O3", "-std=c99", f"-I{condensing.CSRC_DIR}",
                    str(QP_HARNESS_C), str(condensing.CSRC_DIR / condensing.QP_C), "-o", str(exe),
                    "-lm"], check=True, capture_output=True, text=True)
    result = {}
    count = int(np.frombuffer(data.read_bytes()[:12], np.int32)[2])
    for mode in ("warm", "cold"):
        out = subprocess.run([str(exe), str(passes), str(data), mode], check=True,
                             capture_output=True, text=True)
        result[mode] = json.loads(out.stdout)
        result[mode]["iterations_per_solve"] = result[mode]["iterations"] / (count * passes)
        if callgrind_count > 0 and shutil.which("valgrind"):
            trace = directory / f"callgrind.qp.{mode}.out"
            subprocess.run(["valgrind", "--tool=callgrind", "--toggle-collect=dense_qp_solve",
                            f"--callgrind-out-file={trace}", str(exe), "1", str(data), mode],
                           check=True, capture_output=True, text=True)
            totals = re.search(r"^(?:summary|totals):\s+(\d+)", trace.read_text(errors="replace"),
                               re.M)
            result[mode]["instructions_per_solve"] = int(totals.group(1)) / count if totals else None
    return result


def _truncated(path: Path, formulation: Formulation, records: np.ndarray, count: int) -> Path:
    return write_records(path, formulation, records[:count])


def native_loops(duration: float, rounds: int = 2) -> dict:
    """The native NMPC FMU built with each QP solver, with the native plant in the C host
    (benchmarks/c/c_host_loop.c, no Python), alternating ``rounds`` times; per solver the
    controller fmi2DoStep and its solve_time output [us] (median/p99/max of each round)."""
    from benchmarks.c_host import c_host_loop
    from cosim.defaults import FMU_DIR
    from cosim.export.native import build_native_plant_fmu, nmpc_fmu
    from cosim.export.native.build import build_native_fmu

    dest = FMU_DIR.resolve().parent / "native-qp"
    plant = build_native_plant_fmu(dest / "plant")
    fmus = {qp: build_native_fmu(nmpc_fmu.spec({"qp_solver": qp}), dest / qp)
            for qp in QP_SOLVERS}
    result: dict[str, list] = {qp: [] for qp in QP_SOLVERS}
    for _ in range(rounds):
        for qp in QP_SOLVERS:
            result[qp].append(c_host_loop(plant, fmus[qp], duration))
    return result


def run(duration: float, random_count: int, passes: int, callgrind_count: int,
        acados: bool = True, native: bool = True) -> dict:
    figures: list[Figure] = []
    scalars: list[Scalar] = []
    goals: list[Goal] = []
    runs: dict[str, dict] = {}
    loops = {qp: closed_loop(qp, duration) for qp in QP_SOLVERS}
    formulation = loops[QP_SOLVERS[0]]["formulation"]
    work = Path(tempfile.mkdtemp(prefix="solvers_"))
    try:
        exe = compile_harness(work)
        random = write_records(work / "random.bin", formulation,
                               random_problems(formulation, random_count))
        loop_data = {qp: write_records(work / f"loop.{qp}.bin", formulation, r["records"])
                     for qp, r in loops.items()}
        results_loop = replay(exe, [(loops[qp]["library"], loop_data[qp]) for qp in QP_SOLVERS],
                              passes)
        results_random = replay(exe, [(loops[qp]["library"], random) for qp in QP_SOLVERS], passes)
        for qp, loop_c, random_c in zip(QP_SOLVERS, results_loop, results_random, strict=True):
            baseline = "solvers.qrqp" if qp != "qrqp" else None
            figures.append(figure(f"solvers.{qp}.c_loop", f"{qp}: solve from C, {duration:g} s "
                                  f"closed loop ({passes} passes)", loop_c["ns"], "us", warm_up=0,
                                  baseline=f"{baseline}.c_loop" if baseline else None, scale=1e-3))
            figures.append(figure(f"solvers.{qp}.c_random", f"{qp}: solve from C, {random_count} "
                                  "random cold-started states", random_c["ns"], "us", warm_up=0,
                                  baseline=f"{baseline}.c_random" if baseline else None,
                                  scale=1e-3))
            figures.append(figure(f"solvers.{qp}.python", f"{qp}: NmpcController solve from "
                                  "Python (ctypes)", loops[qp]["solve_s"], "us", warm_up=0,
                                  baseline=f"{baseline}.python" if baseline else None, scale=1e6))
            trajectory = loops[qp]["trajectory"]
            runs[qp] = {"failures_c_loop": loop_c["failures"],
                        "failures_c_random": random_c["failures"],
                        "failures_python": loops[qp]["failures"],
                        "hop_peaks_N": [round(float(p), 3) for p in hopping.hop_peaks(
                            trajectory.tendon_force, trajectory.excitation)],
                        "library": loops[qp]["library"]}
            if callgrind_count <= 0:
                continue
            short = work / f"short.{qp}.bin"
            runs[qp]["callgrind_loop"] = callgrind(
                exe, loops[qp]["library"], _truncated(short, formulation, loops[qp]["records"],
                                                      callgrind_count), work, f"{qp}.loop")
            short_random = work / f"short_random.{qp}.bin"
            runs[qp]["callgrind_random"] = callgrind(
                exe, loops[qp]["library"], _truncated(
                    short_random, formulation, np.fromfile(random, np.float64, offset=16).reshape(
                        random_count, -1), callgrind_count), work, f"{qp}.random")
        qps = write_condensed_qps(work / "qps.bin", formulation, loops["condensed"]["records"])
        alone = qp_alone(work, qps, passes, callgrind_count)
        runs["condensed"]["qp_alone"] = {mode: {k: v for k, v in r.items() if k != "ns"}
                                         for mode, r in alone.items()}
        for mode, what in (("warm", "warm-started from the shifted multipliers"),
                           ("cold", "cold (empty working set)")):
            figures.append(figure(f"solvers.condensed.qp_{mode}", "condensed: dense_qp_solve "
                                  f"alone from C on the closed loop's QPs, {what}",
                                  alone[mode]["ns"], "us", warm_up=0, scale=1e-3))
            if alone[mode].get("instructions_per_solve"):
                scalars.append(Scalar(f"solvers.condensed.qp_{mode}_instructions",
                                      f"dense_qp_solve instructions per solve ({mode})",
                                      float(alone[mode]["instructions_per_solve"]), "instr"))
        base, fast = loops["qrqp"]["trajectory"], loops["condensed"]["trajectory"]
        difference = float(np.max(np.abs(fast.tendon_force - base.tendon_force)))
        runs["comparison"] = {"max_abs_tendon_force_difference_N": difference,
                              "same_hop_peaks_within_0.1_N": bool(np.allclose(
                                  runs["condensed"]["hop_peaks_N"], runs["qrqp"]["hop_peaks_N"],
                                  atol=0.1))}
        by_id = {f.id: f for f in figures}
        for kind in ("c_loop", "c_random", "python"):
            scalars.append(Scalar(f"solvers.speedup_{kind}", f"qrqp / condensed median ({kind})",
                                  by_id[f"solvers.qrqp.{kind}"].median
                                  / by_id[f"solvers.condensed.{kind}"].median, "x"))
        ir = {qp: runs[qp].get("callgrind_loop", {}).get("instructions_per_solve")
              for qp in QP_SOLVERS}
        if all(ir.values()):
            for qp in QP_SOLVERS:
                scalars.append(Scalar(f"solvers.{qp}.instructions", f"{qp}: instructions per "
                                      "closed-loop solve (callgrind)", float(ir[qp]), "instr"))
            scalars.append(Scalar("solvers.speedup_instructions", "qrqp / condensed instructions per "
                                  "solve (callgrind)", ir["qrqp"] / ir["condensed"], "x"))
        condensed_loop = by_id["solvers.condensed.c_loop"]
        goals += [Goal("solvers.condensed.c_median", f"condensed solve from C median <= "
                       f"{GOAL_NATIVE_MEDIAN_US:g} us", condensed_loop.id, condensed_loop.median,
                       GOAL_NATIVE_MEDIAN_US, "<="),
                  Goal("solvers.condensed.c_p99", f"condensed solve from C p99 <= {GOAL_NATIVE_P99_US:g} us",
                       condensed_loop.id, condensed_loop.p99, GOAL_NATIVE_P99_US, "<="),
                  ]
        if acados:
            from benchmarks import acados_anchor

            lay = formulation.layout
            records = loops["condensed"]["records"]
            z0 = records[:, lay.state[0]]
            n_w = lay.n_w
            excitation = records[:, n_w + PARAMETER_NAMES.index("excitation")]
            u0 = loops["condensed"]["trajectory"].actuator_force[:len(records)]
            runs["acados"] = acados_anchor.run(z0, excitation, u0,
                                               formulation.settings.actuator_force_scale)
            if "c_loop_us" in runs["acados"]:
                a = runs["acados"]
                figures.append(Figure("solvers.acados.c_loop", "acados SQP_RTI + "
                                      "FULL_CONDENSING_HPIPM: solve from C, closed loop", "us",
                                      a["c_loop_us"]["median"], a["c_loop_us"]["p99"],
                                      a["c_loop_us"]["max"], a["c_loop_us"]["count"], 0))
                figures.append(Figure("solvers.acados.python", "acados: solve from Python "
                                      "(acados_template)", "us", a["python_us"]["median"],
                                      a["python_us"]["p99"], a["python_us"]["max"],
                                      a["python_us"]["count"], 0))
                goals.append(Goal("solvers.condensed.below_acados", "condensed C median below acados' C "
                                  "median (same OCP, same run)", condensed_loop.id, condensed_loop.median,
                                  a["c_loop_us"]["median"], "<="))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if native:
        hosts = native_loops(duration)
        runs["native_c_host"] = hosts
        for qp in QP_SOLVERS:
            steps = [h["controller_step_us"] for h in hosts[qp]]
            best = min(steps, key=lambda x: x["median"])
            figures.append(Figure(f"solvers.{qp}.native_step", f"{qp}: native NMPC FMU "
                                  "fmi2DoStep in the C host (best of "
                                  f"{len(steps)} alternating runs)", "us", best["median"],
                                  best["p99"], best["max"], int(hosts[qp][0]["steps"]), 0))
        native_step = {f.id: f for f in figures}["solvers.condensed.native_step"]
        goals += [Goal("solvers.condensed.native_median", f"native NMPC step median <= "
                       f"{GOAL_NATIVE_MEDIAN_US:g} us", native_step.id, native_step.median,
                       GOAL_NATIVE_MEDIAN_US, "<="),
                  Goal("solvers.condensed.native_p99", f"native NMPC step p99 <= "
                       f"{GOAL_NATIVE_P99_US:g} us", native_step.id, native_step.p99,
                       GOAL_NATIVE_P99_US, "<=")]
        if "c_loop_us" in runs.get("acados", {}):
            goals.append(Goal("solvers.condensed.native_below_acados", "native NMPC step median below "
                              "acados' C-loop median (same run)", native_step.id,
                              native_step.median, runs["acados"]["c_loop_us"]["median"], "<="))
    python = by_id["solvers.condensed.python"]
    goals.append(Goal("solvers.condensed.python_median", f"condensed solve from Python median <= "
                      f"{GOAL_PYTHON_MEDIAN_US:g} us", python.id, python.median,
                      GOAL_PYTHON_MEDIAN_US, "<="))
    return {"config": {"duration_s": duration, "random_states": random_count, "passes": passes,
                       "callgrind_solves": callgrind_count, "qp_solvers": list(QP_SOLVERS)},
            "figures": figures, "scalars": scalars, "goals": goals, "runs": runs}
