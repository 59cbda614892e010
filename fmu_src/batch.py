"""Batched evaluation of the closed-form models over a trajectory of frames.

A frame is one evaluation of the paper's combined equations (eq. 6/7 with activation): the
force-state leg right-hand side dx/dt for x = [F_T, L_MT, dL_MT/dt, a], actuator force and
excitation (the "time per frame" of the paper, 6 us). :func:`batched_function` maps the SX frame
over N columns with CasADi ``Function.map`` so a whole trajectory is one call; with
``compiled=True`` the mapped function is turned into C by CasADi code generation, compiled once
with the system compiler into the user cache (:mod:`fmu_src.compiled`; never in the repository)
and loaded back.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from fmu_src import contraction, leg
from fmu_src.checks import require_choice
from fmu_src.compiled import CompiledFunction, compile_library
from fmu_src.fmi.lifetime import process_cache
from fmu_src.leg import HoppingParameters


def frame_function(params: HoppingParameters) -> ca.Function:
    """SX Function (x[4], actuator_force [N], excitation [1]) -> dx/dt[4] of the force state."""
    require_choice("contraction_model (batched)", params.contraction_model,
                   contraction.CLOSED_FORM_MODELS)
    x, u, e = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("e")
    return ca.Function("frame", [x, u, e], [ca.vertcat(*leg.force_state_derivative(x, u, e, params))],
                       ["x", "actuator_force", "excitation"], ["xdot"])


def compile_function(function: ca.Function, directory: Path | None = None) -> ca.Function:
    """C code generation + ``gcc -O2`` of a CasADi Function, cached by the hash of its source,
    loaded back as a CasADi Function (:func:`fmu_src.compiled.compile_library`)."""
    return ca.external(function.name(), str(compile_library(function, directory)))


def batched_function(n_frames: int, params: HoppingParameters | None = None,
                     compiled: bool = False) -> ca.Function:
    """Function (X[4 x N], actuator_force[1 x N], excitation[1 x N]) -> dX/dt[4 x N]."""
    if int(n_frames) != n_frames or n_frames < 1:
        raise ValueError(f"n_frames = {n_frames!r} (allowed: integer >= 1)")
    params = params or HoppingParameters()
    mapped = frame_function(params).map(f"frames_{params.contraction_model}_{int(n_frames)}",
                                        "serial", int(n_frames), [], [], {})
    return compile_function(mapped) if compiled else mapped


@process_cache(maxsize=16)
def batched_evaluator(n_frames: int, params: HoppingParameters | None = None) -> CompiledFunction:
    """The compiled map of :func:`batched_function` called through ctypes on numpy buffers:
    ``evaluator(states.ravel(), actuator_force, excitation)[0].reshape(N, 4)`` (no DM conversion;
    the output buffer is reused by the next call)."""
    return CompiledFunction(batched_function(n_frames, params or HoppingParameters(), False))


def evaluate_batched(states: np.ndarray, actuator_force: np.ndarray, excitation: np.ndarray,
                     params: HoppingParameters | None = None, compiled: bool = False) -> np.ndarray:
    """dx/dt for N frames: states (N, 4) [F_T N, L_MT m, dL_MT/dt m/s, a], inputs (N,) -> (N, 4).

    ``compiled`` evaluates generated C through ctypes (built once per N and parameters)."""
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] != 4:
        raise ValueError(f"states has shape {states.shape} (allowed: (N, 4))")
    n = states.shape[0]
    if compiled:
        # (N, 4) row-major is frame by frame: the column-major layout of the 4 x N input
        out = batched_evaluator(n, params)(states.ravel(), np.broadcast_to(actuator_force, (n,)),
                                           np.broadcast_to(excitation, (n,)))[0]
        return out.reshape(n, 4).copy()
    fn = batched_function(n, params, compiled)
    out = fn(states.T, np.broadcast_to(actuator_force, (n,))[None, :],
             np.broadcast_to(excitation, (n,))[None, :])
    return np.asarray(out).T
