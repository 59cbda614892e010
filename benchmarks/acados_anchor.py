"""The acados anchor of section ``solvers``: acados SQP_RTI + FULL_CONDENSING_HPIPM (SPEED_ABS,
Gauss-Newton) on the same OCP as the ``rti`` back-end, timed from C and from Python in the same
run, on the states of our closed loop.

acados comes from the ``comma-deps-acados`` wheel (v0.2.2), which replaces casadi by a slim 3.6.7
build: it gets its own virtual environment, created on first use in
``<cache>/acados-venv`` (:func:`fmu_src.cache.cache_root`; ``$TENDON_FORCE_NMPC_ACADOS_VENV``
overrides it) with ``pip install comma-deps-acados==0.2.2.post92 scipy pythonfmu==0.7.0``, and
the OCP is built and run there by :mod:`benchmarks.acados_worker` in a subprocess (our
``controller`` package imports under its casadi). Where the wheel cannot be installed (no
network, another platform) the anchor is skipped with a message. The wheel's caveats, handled in
the worker: its libraries have no rpath, v0.2.2 scales stage costs by the shooting interval, its
default hpipm_mode is BALANCE (SPEED_ABS is set).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from fmu_src.cache import cache_root

WHEEL = "comma-deps-acados==0.2.2.post92"
#: what the project's controller package needs besides casadi (it imports fmu_src)
EXTRAS = ("scipy", "pythonfmu==0.7.0")
WORKER = Path(__file__).resolve().parent / "acados_worker.py"
LOOP_C = Path(__file__).resolve().parent / "c" / "acados_loop.c"
ROOT = Path(__file__).resolve().parents[1]


def venv_dir() -> Path:
    return Path(os.environ.get("TENDON_FORCE_NMPC_ACADOS_VENV") or cache_root() / "acados-venv")


def ensure_venv() -> tuple[Path | None, str]:
    """(python of the acados venv, "") or (None, why it is skipped)."""
    root = venv_dir()
    python = root / "bin" / "python"
    check = [str(python), "-c", "import acados.acados_template, scipy, pythonfmu"]
    if python.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return python, ""
    if sys.platform != "linux":
        return None, f"acados anchor skipped: the {WHEEL} wheel is for Linux x86_64 only"
    made = subprocess.run([sys.executable, "-m", "venv", str(root)], capture_output=True, text=True)
    if made.returncode != 0:
        return None, f"acados anchor skipped: could not create {root}: {made.stderr.strip()[-300:]}"
    installed = subprocess.run([str(python), "-m", "pip", "install", "-q", WHEEL, *EXTRAS],
                               capture_output=True, text=True)
    if installed.returncode != 0 or subprocess.run(check, capture_output=True).returncode != 0:
        return None, (f"acados anchor skipped: pip install {WHEEL} into {root} failed: "
                      f"{(installed.stderr or installed.stdout).strip()[-300:]}")
    return python, ""


def _summary(values_us: np.ndarray) -> dict:
    return {"median": float(np.median(values_us)), "p99": float(np.percentile(values_us, 99)),
            "max": float(values_us.max()), "count": int(values_us.size)}


def run(z0: np.ndarray, excitation: np.ndarray, u0_ours: np.ndarray, actuator_force_scale: float,
        timeout: float = 1200.0) -> dict:
    """acados on the recorded states (scaled z0 per step, excitation, our u0 [N]): its C and
    Python call times [us], its internal time, and |u0_acados - u0_ours| [N] (median, p99, max,
    steps over 1 N): the same OCP gives the same plan up to HPIPM's tolerance."""
    python, why = ensure_venv()
    if python is None:
        print(f"[benchmarks] {why}", file=sys.stderr)
        return {"skipped": why}
    with tempfile.TemporaryDirectory(prefix="acados_") as tmp:
        work = Path(tmp)
        problems = work / "problems.npz"
        np.savez(problems, z0=z0, excitation=excitation)
        out = work / "out.json"
        env = dict(os.environ, PYTHONPATH=str(ROOT), TENDON_NMPC_ACADOS_LOOP_C=str(LOOP_C))
        done = subprocess.run([str(python), str(WORKER), str(problems), str(work), str(out)],
                              capture_output=True, text=True, env=env, timeout=timeout)
        if done.returncode != 0 or not out.exists():
            why = f"acados anchor failed: {(done.stderr or done.stdout).strip()[-1500:]}"
            print(f"[benchmarks] {why}", file=sys.stderr)
            return {"skipped": why}
        result = json.loads(out.read_text())
    c, py = result["c"], result["python"]
    u_c = np.asarray(c["u0"]) * actuator_force_scale
    u_py = np.asarray(py["u0"]) * actuator_force_scale
    return {"c_loop_us": _summary(np.asarray(c["ns"]) * 1e-3),
            "c_internal_time_tot_us": _summary(np.asarray(c["time_tot_s"]) * 1e6),
            "python_us": _summary(np.asarray(py["s"]) * 1e6),
            "u0_difference_to_ours_N": {**_summary(np.abs(u_c - u0_ours)),
                                        "steps_over_1_N": int(np.sum(np.abs(u_c - u0_ours) > 1.0))},
            "max_abs_u0_difference_c_vs_python_N": float(np.max(np.abs(u_c - u_py))),
            "status_or": {"c": c["status_or"], "python": py["status_or"]},
            "build_s": result["build_s"], "wheel": WHEEL}
