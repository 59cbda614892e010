"""Section ``model``: closed-form model evaluation per frame (the paper's "6 us per frame").

A frame is one evaluation of the leg's right-hand side for one sample: the tendon-force state
derivative of :func:`fmu_src.batch.frame_function` for the closed-form models (linearised,
regression, undamped, full_range: its 6 Newton steps unrolled) and the fibre-length state
derivative of :func:`fmu_src.leg.state_derivative` for the implicit reference models (De Groote,
CEINMS; their safeguarded Newton solves unrolled in SX). The 0.3 us/frame goal (issue 7) was set
for the paper's closed-form models; full_range is measured against it too.

Inputs are the frames of an unassisted hopping trajectory (:func:`fmu_src.hopping.simulate_rk4`,
one frame per 1 ms sample) with the activation kept >= ``MIN_ACTIVATION`` (the undamped model
divides by the activation). Three ways, all timed here:

- ``scalar``: the CasADi Function called from Python with floats, one frame per call (the
  baseline of the other two, and what a plain Python loop pays);
- ``map``: ``Function.map`` over the whole trajectory in one call (CasADi's SX virtual machine);
- ``compiled``: the same map generated as C and compiled with gcc (:func:`fmu_src.batch.compile_function`).

The undamped model leaves its force-velocity curve's range on part of a hop (its known
instability, paper Fig. 3): those frames evaluate to NaN; they are timed like the others and
counted in ``checks``.

Batched figures are the wall time of one call divided by the frame count, twice: with the inputs
already CasADi DMs (the evaluation itself), and with numpy arrays in and out (what a caller of
:func:`fmu_src.batch.evaluate_batched` pays on top: CasADi's numpy <-> DM conversion, which costs
about as much as the evaluation here). Only the DM figure excludes that conversion.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from benchmarks.timing import Figure, Goal, Scalar, figure, time_calls
from cosim.master import interrupts
from fmu_src import batch, contraction, hopping, leg, reference
from fmu_src.activation import PulseTrain
from fmu_src.compiled import CompiledFunction
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import HoppingParameters

PAPER_US_PER_FRAME = 6.0
GOAL_US_PER_FRAME = 0.3
MIN_ACTIVATION = 0.05
MODELS = contraction.CLOSED_FORM_MODELS + reference.REFERENCE_MODELS


def model_parameters(model: str) -> HoppingParameters:
    """Default leg with ``model``; the regression model gets the plant's default fit (eq. 5)."""
    if model == "regression":
        from fmu_src.regression import default_regression_coefficients

        coefficients = tuple(float(p) for p in default_regression_coefficients())
        return HoppingParameters(contraction=ContractionParameters(
            regression_coefficients=coefficients), contraction_model=model)
    return HoppingParameters(contraction_model=model)


def trajectory_frames(n_frames: int) -> dict[str, np.ndarray]:
    """``n_frames`` samples of an unassisted hop: fibre-length states (n, 4), tendon-force states
    (n, 4), actuator force (n,) and excitation (n,)."""
    params = HoppingParameters()
    pulses = PulseTrain()
    trajectory = hopping.simulate_rk4(params, (n_frames - 1) * 1e-3, excitation=pulses)
    fibre = np.array(trajectory.states[:n_frames], dtype=float)
    fibre[:, 3] = np.maximum(fibre[:, 3], MIN_ACTIVATION)
    force = fibre.copy()
    force[:, 0] = trajectory.tendon_force[:n_frames]
    return {"fibre_states": fibre, "force_states": force,
            "actuator_force": np.zeros(n_frames), "excitation": trajectory.excitation[:n_frames]}


def frame_function(model: str, params: HoppingParameters) -> ca.Function:
    """SX Function (x[4], actuator_force, excitation) -> dx/dt[4] of one frame."""
    if model in contraction.CLOSED_FORM_MODELS:
        return batch.frame_function(params)
    x, u, e = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("e")
    return ca.Function(f"frame_{model}", [x, u, e], [ca.vertcat(*leg.state_derivative(x, u, e, params))],
                       ["x", "actuator_force", "excitation"], ["xdot"])


def batched(model: str, params: HoppingParameters, n_frames: int, compiled: bool) -> ca.Function:
    """The frame mapped over ``n_frames`` columns (closed-form models: :func:`batch.batched_function`)."""
    if model in contraction.CLOSED_FORM_MODELS:
        return batch.batched_function(n_frames, params, compiled)
    mapped = frame_function(model, params).map(f"frames_{model}_{n_frames}", "serial", n_frames,
                                                [], [], {})
    return batch.compile_function(mapped) if compiled else mapped


def run(n_frames: int, scalar_repetitions: int, batched_repetitions: int,
        models: tuple[str, ...] = MODELS) -> dict:
    """Time every model three ways; figures in us per frame."""
    frames = trajectory_frames(n_frames)
    figures: list[Figure] = []
    scalars: list[Scalar] = []
    goals: list[Goal] = []
    checks: dict[str, dict] = {}
    u_row = frames["actuator_force"][None, :]
    e_row = frames["excitation"][None, :]
    for model in models:
        interrupts.check()   # a Ctrl-C that CasADi's wrappers swallowed stops here
        params = model_parameters(model)
        states = frames["force_states" if model in contraction.CLOSED_FORM_MODELS else "fibre_states"]
        rows = [list(map(float, row)) for row in states]
        us = [float(v) for v in frames["actuator_force"]]
        es = [float(v) for v in frames["excitation"]]
        single = frame_function(model, params)
        reps = min(scalar_repetitions, n_frames)
        samples = time_calls(lambda i, f=single, x=rows, u=us, e=es: f(x[i], u[i], e[i]), reps,
                             warm_up=max(10, reps // 10))
        base = f"model.{model}.scalar"
        figures.append(figure(base, f"{model}: scalar call, floats", samples, "us/frame",
                              max(10, reps // 10), scale=1e-3))
        x_matrix = np.asfortranarray(states.T)   # column-major, as a DM stores it
        dm_args = (ca.DM(x_matrix), ca.DM(u_row), ca.DM(e_row))
        outputs = {}
        warm = max(2, batched_repetitions // 10)
        for kind, compiled in (("map", False), ("compiled", True)):
            fn = batched(model, params, n_frames, compiled)
            title = "CasADi map" if kind == "map" else "map compiled (gcc)"
            # DM in: the evaluation itself; numpy in/out: plus CasADi's numpy <-> DM conversion
            for way, call, what in (
                    (kind, lambda _i, f=fn, a=dm_args: f(*a), "DM in"),
                    (f"{kind}_numpy", lambda _i, f=fn, x=x_matrix: np.asarray(f(x, u_row, e_row)),
                     "numpy in/out")):
                samples = time_calls(call, batched_repetitions, warm_up=warm)
                figures.append(figure(f"model.{model}.{way}", f"{model}: {title}, {what}, "
                                      f"{n_frames} frames/call", samples, "us/frame", warm,
                                      baseline=base, scale=1e-3 / n_frames))
            outputs[kind] = np.asarray(fn(*dm_args))
        # the compiled map through ctypes on numpy buffers (fmu_src.compiled): no DM conversion
        evaluator = CompiledFunction(batched(model, params, n_frames, False))
        flat = np.ascontiguousarray(states).ravel()   # frame by frame = the 4 x N column-major
        samples = time_calls(lambda _i, c=evaluator, x=flat: c(x, u_row, e_row)[0].copy(),
                             batched_repetitions, warm_up=warm)
        figures.append(figure(f"model.{model}.compiled_ctypes", f"{model}: map compiled (gcc), "
                              f"ctypes, numpy in/out, {n_frames} frames/call", samples, "us/frame",
                              warm, baseline=base, scale=1e-3 / n_frames))
        outputs["compiled_ctypes"] = evaluator(flat, u_row, e_row)[0].reshape(n_frames, 4).T.copy()
        finite = np.isfinite(outputs["map"])
        good = np.flatnonzero(np.all(finite, axis=0))
        k = int(good[0]) if good.size else 0   # first frame with a finite derivative
        scalar_out = np.asarray(single(rows[k], us[k], es[k])).ravel()
        checks[model] = {
            "nonfinite_frames": int(np.sum(~np.all(finite, axis=0))),
            "compiled_vs_map_max_rel_diff": float(np.max(
                np.abs(outputs["compiled"][finite] - outputs["map"][finite])
                / (1.0 + np.abs(outputs["map"][finite])))) if finite.any() else float("nan"),
            "ctypes_vs_map_max_rel_diff": float(np.max(
                np.abs(outputs["compiled_ctypes"][finite] - outputs["map"][finite])
                / (1.0 + np.abs(outputs["map"][finite])))) if finite.any() else float("nan"),
            "scalar_vs_map_max_abs_diff_first_finite_frame": float(np.max(np.abs(
                scalar_out - outputs["map"][:, k]))),
        }
        med = {f.id: f.median for f in figures}
        for way in ("map", "compiled", "compiled_numpy", "compiled_ctypes"):
            scalars.append(Scalar(f"model.{model}.speedup_{way}",
                                  f"{model}: scalar / {way.replace('_', ' ')} (median)",
                                  med[base] / med[f"model.{model}.{way}"], "x"))
        scalars.append(Scalar(f"model.{model}.vs_paper", f"{model}: paper 6 us / compiled (median)",
                              PAPER_US_PER_FRAME / med[f"model.{model}.compiled"], "x"))
        if model in contraction.CLOSED_FORM_MODELS:
            for way, what in (("compiled", "DM in"), ("compiled_ctypes", "numpy in/out (ctypes)")):
                goals.append(Goal(f"model.{model}.batched" + ("" if way == "compiled" else "_numpy"),
                                  f"{model}: batched compiled, {what} <= {GOAL_US_PER_FRAME} "
                                  "us/frame (median)", f"model.{model}.{way}",
                                  med[f"model.{model}.{way}"], GOAL_US_PER_FRAME, "<="))
    return {"config": {"frames": n_frames, "scalar_repetitions": min(scalar_repetitions, n_frames),
                       "batched_repetitions": batched_repetitions, "models": list(models),
                       "min_activation": MIN_ACTIVATION,
                       "paper_us_per_frame": PAPER_US_PER_FRAME},
            "figures": figures, "scalars": scalars, "goals": goals, "checks": checks}
