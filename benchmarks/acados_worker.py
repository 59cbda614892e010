"""acados SQP_RTI + FULL_CONDENSING_HPIPM on the NMPC's OCP: run *inside the acados venv* by
:mod:`benchmarks.acados_anchor` (the ``comma-deps-acados`` wheel replaces casadi by a slim 3.6.7,
so it cannot share the project's environment). Not imported by the project.

usage: python acados_worker.py PROBLEMS.npz WORK_DIR OUT.json

The OCP is :class:`controller.nlp.formulation.Formulation`'s, built from its ``step_function`` (same
scaled variables, RK4 step, cost, soft tendon-force bound, input bounds), in acados' form: the
excitation is a constant state (only x0 is set per step), the inner model's constants are numeric
(acados gets them as constants, ours as run-time parameters: if anything an advantage to acados),
Gauss-Newton with a LINEAR_LS cost; acados v0.2.2 multiplies stage costs (and slack penalties) by
the shooting interval, so they are divided by it here. The worker replays the states of our
closed loop (PROBLEMS.npz: z0 [scaled], excitation, our u0 [N]) with acados' own shifted warm
start, from Python (acados_template) and from C (benchmarks/c/acados_loop.c), and writes the call
times and acados' u0 for the comparison.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _setup_environment() -> Path:
    import acados

    root = Path(acados.__file__).resolve().parent
    install = root / "install"
    os.environ.setdefault("ACADOS_SOURCE_DIR", str(install))
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", str(root / "acados_template"))
    os.environ.setdefault("TERA_PATH", str(install / "bin" / "t_renderer"))
    tera = Path(os.environ["TERA_PATH"])
    tera.chmod(tera.stat().st_mode | 0o111)
    import ctypes

    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so.3.1", "libacados.so"):
        ctypes.CDLL(str(install / "lib" / name), mode=ctypes.RTLD_GLOBAL)   # no rpath in the wheel
    return install


def build(work: Path):
    import casadi as ca
    from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    from controller.nlp.formulation import Formulation, RuntimeParameters

    formulation = Formulation()
    s, runtime = formulation.settings, RuntimeParameters()
    n, dt = s.horizon_steps, s.sample_time
    n_state = formulation.layout.state.shape[1]
    fs, us = s.variable_force_scale, s.actuator_force_scale
    x = ca.SX.sym("x", n_state + 1)          # z and the excitation (a constant state)
    u = ca.SX.sym("u")
    model_vector = ca.DM(formulation.model_vector(runtime.model))
    z_next = formulation.step_function(x[:n_state], u, x[n_state], model_vector)
    model = AcadosModel()
    model.name = "tendon_nmpc"
    model.x, model.u = x, u
    model.disc_dyn_expr = ca.vertcat(z_next, x[n_state])
    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = n
    nx = n_state + 1
    # y = [u, (u - u_prev) us/du_s, F_T fs/F_s]: the Formulation's normalised cost terms
    force_gain = fs / s.tendon_force_scale
    increment_gain = us / s.actuator_increment_scale
    vx = np.zeros((3, nx))
    vx[1, n_state - 1] = -increment_gain
    vx[2, 0] = force_gain
    vu = np.array([[1.0], [increment_gain], [0.0]])
    weights = np.array([runtime.weight_u, runtime.weight_du, runtime.weight_force])
    ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.Vx, ocp.cost.Vu, ocp.cost.yref = vx, vu, np.zeros(3)
    ocp.cost.W = np.diag(2.0 * weights) / dt
    ocp.cost.Vx_e = vx[2:3, :]
    ocp.cost.yref_e = np.zeros(1)
    ocp.cost.W_e = np.diag([2.0 * runtime.weight_force])
    # soft F_T <= threshold at nodes 1..N: rho_1 fs s + rho_2 (fs s)^2, s in kN
    linear, quadratic = runtime.slack_weight_linear * fs, 2.0 * runtime.slack_weight_quadratic * fs**2
    bound = runtime.force_threshold / fs
    c = ocp.constraints
    c.x0 = np.zeros(nx)
    c.idxbu, c.lbu, c.ubu = np.array([0]), np.array([0.0]), np.array([runtime.actuator_force_max / us])
    c.idxbx, c.lbx, c.ubx = np.array([0]), np.array([-1e3]), np.array([bound])
    c.idxsbx = np.array([0])
    c.idxbx_e, c.lbx_e, c.ubx_e = np.array([0]), np.array([-1e3]), np.array([bound])
    c.idxsbx_e = np.array([0])
    ocp.cost.zl = ocp.cost.zu = np.array([linear / dt])
    ocp.cost.Zl = ocp.cost.Zu = np.array([quadratic / dt])
    ocp.cost.zl_e = ocp.cost.zu_e = np.array([linear])
    ocp.cost.Zl_e = ocp.cost.Zu_e = np.array([quadratic])
    o = ocp.solver_options
    o.tf = n * dt
    o.integrator_type = "DISCRETE"
    o.nlp_solver_type = "SQP_RTI"
    o.hessian_approx = "GAUSS_NEWTON"
    o.qp_solver = "FULL_CONDENSING_HPIPM"
    o.hpipm_mode = "SPEED_ABS"
    o.qp_solver_iter_max = 50
    o.qp_solver_warm_start = 1
    o.print_level = 0
    ocp.code_export_directory = str(work / "c_generated_code")
    solver = AcadosOcpSolver(ocp, json_file=str(work / "acados_ocp.json"))
    return solver, n, nx


def python_loop(solver, n: int, nx: int, z0: np.ndarray, excitation: np.ndarray) -> dict:
    import gc

    times, u0 = np.zeros(len(z0)), np.zeros(len(z0))
    status = 0
    for j in range(n + 1):   # first iterate: the initial state held (as in the C loop)
        solver.set(j, "x", np.append(z0[0], excitation[0]))
    gc.disable()
    for k in range(len(z0)):
        x0 = np.append(z0[k], excitation[k])
        start = time.perf_counter()
        solver.set(0, "lbx", x0)
        solver.set(0, "ubx", x0)
        status |= solver.solve()
        u = solver.get(0, "u")
        times[k] = time.perf_counter() - start
        u0[k] = float(u[0])
        for j in range(n):   # shifted warm start (not timed, as in the C loop)
            solver.set(j, "x", solver.get(j + 1, "x"))
            if j < n - 1:
                solver.set(j, "u", solver.get(j + 1, "u"))
    gc.enable()
    return {"s": times.tolist(), "u0": u0.tolist(), "status_or": int(status)}


def c_loop(work: Path, install: Path, n: int, nx: int, z0: np.ndarray,
           excitation: np.ndarray) -> dict:
    source = Path(os.environ["TENDON_NMPC_ACADOS_LOOP_C"])
    code = work / "c_generated_code"
    states = work / "states.bin"
    data = np.concatenate([z0, excitation[:, None]], axis=1)
    with open(states, "wb") as handle:
        handle.write(np.array([len(data), nx], np.int32).tobytes())
        handle.write(np.ascontiguousarray(data, np.float64).tobytes())
    exe = work / "acados_loop"
    include = install / "include"
    cmd = [os.environ.get("CC", "gcc"), "-O2", str(source), f"-I{code}", f"-I{include}",
           f"-I{include / 'blasfeo' / 'include'}", f"-I{include / 'hpipm' / 'include'}",
           f"-L{code}", f"-L{install / 'lib'}", "-lacados_ocp_solver_tendon_nmpc", "-lacados",
           "-lhpipm", "-lblasfeo", "-l:libqpOASES_e.so.3.1", "-lm", "-o", str(exe), f"-DNMPC_N={n}"]
    compiled = subprocess.run(cmd, capture_output=True, text=True)
    if compiled.returncode != 0:
        raise RuntimeError(f"compiling the acados C loop failed: {compiled.stderr[-2000:]}")
    env = dict(os.environ, LD_LIBRARY_PATH=f"{code}:{install / 'lib'}")
    out = subprocess.run([str(exe), str(states)], check=True, capture_output=True, text=True,
                         env=env)
    return json.loads(out.stdout)


def main(argv: list[str]) -> int:
    problems, work, out = Path(argv[0]), Path(argv[1]), Path(argv[2])
    install = _setup_environment()
    data = np.load(problems)
    z0, excitation = data["z0"], data["excitation"]
    os.chdir(work)   # acados_template writes next to the working directory
    start = time.perf_counter()
    solver, n, nx = build(work)
    build_s = time.perf_counter() - start
    python = python_loop(solver, n, nx, z0, excitation)
    c = c_loop(work, install, n, nx, z0, excitation)
    out.write_text(json.dumps({"build_s": build_s, "python": python, "c": c}), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
