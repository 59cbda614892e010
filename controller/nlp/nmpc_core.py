"""Python binding of the NMPC's per-sample logic ``controller/nlp/csrc/nmpc_core.c``.

The sample (the measurement check and sanitising, the prediction over the commands in flight
with the generated one-interval step, the contact gate, the measured part of p, the warm start
by the shift maps or the cold start by the generated rollout, the solve through the nlpsol ABI,
the plan read-out, the deadline) and the rules that turn its outcome into the command sent (the
fallback to the previous plan, the rate-limit clamp, [0, u_max], the contact ceiling, the
commands in flight of a delay, the "lag" actuator model's applied force, the counters) are
written once, in C: the native controller FMU compiles ``nmpc_core.c``,
:class:`controller.nmpc.NmpcController` calls it through this binding (:class:`CoreProblem`
hands it the back-end's buffers and compiled solver, or a call back into the ipopt reference).
:func:`library` compiles it into the solver cache (:func:`fmu_src.cache.cache_root`, keyed by
the source digest, the compiler and the flags) on first use; :class:`NmpcCore` holds the C
settings and state structs (a snapshot is the state's bytes as a uint8 array, what the FMU
state format carries; a restored one is checked by ``nmpc_core_state_check`` before it is
used).
"""

from __future__ import annotations

import ctypes
import functools
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller import clib
from fmu_src.cache import CompileError
from fmu_src.compiled import CompiledFunction

CSRC_DIR = Path(__file__).resolve().parent / "csrc"
SOURCE_C = CSRC_DIR / "nmpc_core.c"
SOURCE_H = CSRC_DIR / "nmpc_core.h"
#: -ffp-contract=off: no fused multiply-adds, so the C rounds as Python does.
#: the state struct's sizes (NMPC_CORE_MAX_HORIZON, NMPC_CORE_MAX_DELAY of nmpc_core.h)
MAX_HORIZON = 200
MAX_DELAY = 128


class NmpcCoreError(clib.CLibraryError):
    """The core's C library cannot be built (no C compiler, or it fails)."""


def source_files() -> list[Path]:
    """The C files of the core (what the native FMU copies into its sources too)."""
    return [SOURCE_C, SOURCE_H]


def source_digest() -> str:
    return clib.files_digest(source_files())


def build_library(compiler: str = "gcc") -> Path:
    """The compiled core (built into the cache on first use)."""
    try:
        return clib.compiled_library("nmpc_core", source_files(), "the NMPC core", compiler)
    except CompileError as exc:
        raise NmpcCoreError(str(exc)) from None


class Settings(ctypes.Structure):
    """``NmpcCoreSettings`` of nmpc_core.h."""

    _fields_ = [("actuator_force_max", ctypes.c_double), ("max_command_change", ctypes.c_double),
                ("lag_decay", ctypes.c_double), ("contact_force", ctypes.c_double),
                ("horizon", ctypes.c_int), ("delay", ctypes.c_int), ("lag", ctypes.c_int),
                ("padding", ctypes.c_int)]


class State(ctypes.Structure):
    """``NmpcCoreState`` of nmpc_core.h."""

    _fields_ = [("plan", ctypes.c_double * MAX_HORIZON),
                ("plan_force", ctypes.c_double * MAX_HORIZON),
                ("pending", ctypes.c_double * MAX_DELAY),
                ("previous_force", ctypes.c_double), ("applied", ctypes.c_double),
                ("acting_force", ctypes.c_double), ("applied_at_sample_start", ctypes.c_double),
                ("contact_limit", ctypes.c_double), ("peak", ctypes.c_double),
                ("steps", ctypes.c_longlong), ("solves", ctypes.c_longlong),
                ("failures", ctypes.c_longlong), ("deadline_misses", ctypes.c_longlong),
                ("invalid_inputs", ctypes.c_longlong), ("fallbacks", ctypes.c_longlong),
                ("plan_age", ctypes.c_int), ("n_pending", ctypes.c_int)]


class Function(ctypes.Structure):
    """``NmpcCoreFunction`` of nmpc_core.h: a generated function, its pointer tables and work."""

    _fields_ = [("eval", ctypes.c_void_p), ("arg", ctypes.c_void_p), ("res", ctypes.c_void_p),
                ("iw", ctypes.c_void_p), ("w", ctypes.c_void_p), ("mem", ctypes.c_int)]


class Problem(ctypes.Structure):
    """``NmpcCoreProblem`` of nmpc_core.h: the NLP's arrays (the host's) and layout."""

    _fields_ = [*[(name, ctypes.c_int) for name in ("n_w", "n_g", "n_state", "n_decided",
                                                    "n_intervals")],
                *[(name, ctypes.c_void_p) for name in (
                    "x0", "p", "lbx", "ubx", "lbg", "ubg", "lam_x0", "lam_g0", "x", "f", "g",
                    "lam_x", "lam_g", "shift_w", "shift_g", "state_index", "control_index",
                    "slack_index", "decided", "state_scale", "state_offset")],
                *[(name, ctypes.c_double) for name in (
                    "actuator_force_scale", "variable_force_scale", "min_tendon_force",
                    "sample_time")],
                *[(name, ctypes.c_int) for name in ("p_model", "n_model", "p_forecast",
                                                    "p_applied", "p_offset", "p_slope")],
                ("solver", Function), ("rollout", Function), ("step", Function)]


class Sample(ctypes.Structure):
    """``NmpcCoreSample`` of nmpc_core.h: one sample's inputs and outputs."""

    _fields_ = [("measurement", ctypes.c_void_p), ("forecast", ctypes.c_void_p),
                ("force_rate_offset", ctypes.c_double),
                ("force_velocity_slope", ctypes.c_double), ("deadline", ctypes.c_double),
                ("has_solution", ctypes.c_int), ("status", ctypes.c_int),
                ("solve_time", ctypes.c_double)]


_P = ctypes.c_void_p
_D = ctypes.c_double
_SIGNATURES = {
    "nmpc_core_settings_size": (ctypes.c_int,),
    "nmpc_core_state_size": (ctypes.c_int,),
    "nmpc_core_settings_check": (ctypes.c_int, _P),
    "nmpc_core_state_check": (ctypes.c_int, _P, _P),
    "nmpc_core_reset": (None, _P, _P),
    "nmpc_core_settings_changed": (ctypes.c_int, _P, _P),
    "nmpc_core_continue_from": (ctypes.c_int, _P, _P, _P, ctypes.c_int, _D),
    "nmpc_core_command_ceiling": (_D, _P, _P),
    "nmpc_core_contact_gate": (_D, _P, _P, _D),
    "nmpc_core_finish": (_D, _P, _P, _D, _D),
    "nmpc_core_fallback": (_D, _P, _P, _D),
    "nmpc_core_send": (_D, _P, _P, _D, _D),
    "nmpc_core_invalid_input": (_D, _P, _P),
    "nmpc_core_solve_failed": (_D, _P, _P, _D),
    "nmpc_core_solved": (_D, _P, _P, _P, _P, _D, _D, ctypes.c_int, _D),
    "nmpc_core_problem_check": (ctypes.c_int, _P),
    "nmpc_core_step": (_D, _P, _P, _P, _P),
    "nmpc_core_cold_start": (None, _P),
    "nmpc_core_warm_start": (None, _P),
}
#: what the C calls back for a solve without a compiled entry point (the ipopt reference):
#: the nlpsol ABI
SOLVE_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, _P, _P, _P, _P, ctypes.c_int)


@functools.cache
def library() -> ctypes.CDLL:
    """The loaded core (one per process), its functions declared; the struct mirrors checked."""
    lib = ctypes.CDLL(str(build_library()))
    for name, (restype, *argtypes) in _SIGNATURES.items():
        function = getattr(lib, name)
        function.restype = restype
        function.argtypes = argtypes
    for name, mirror in (("settings", Settings), ("state", State)):
        size = getattr(lib, f"nmpc_core_{name}_size")()
        if size != ctypes.sizeof(mirror):
            raise NmpcCoreError(f"NmpcCore{name.title()} has {size} bytes in C and "
                                f"{ctypes.sizeof(mirror)} in controller/nlp/nmpc_core.py: "
                                "update the mirror")
    return lib


class NmpcCore:
    """The C settings and state of one NMPC, and the calls on them.

    Args:
        horizon: N, the plan's length [1, :data:`MAX_HORIZON`].

    The settings (:meth:`configure`) follow the run-time values; the state is reset to no plan,
    no previous command and no commands in flight.
    """

    def __init__(self, horizon: int) -> None:
        if not 1 <= horizon <= MAX_HORIZON:
            raise ValueError(f"horizon_steps = {horizon!r} (allowed: [1, {MAX_HORIZON}], the "
                             "NMPC core's plan size)")
        lib = self.lib = library()
        self.settings = Settings(horizon=horizon, lag_decay=0.0)
        self.state = State()
        s, st = ctypes.addressof(self.settings), ctypes.addressof(self.state)
        self._s, self._st = s, st
        self.horizon = horizon
        self.plan = np.ctypeslib.as_array(self.state.plan)[:horizon]
        self.plan_force = np.ctypeslib.as_array(self.state.plan_force)[:horizon]
        self._pending = np.ctypeslib.as_array(self.state.pending)
        # staging arrays of a new plan (fixed addresses for the C call)
        self._new_plan, self._new_forces = np.zeros(horizon), np.zeros(horizon)
        self._new_plan_address = self._new_plan.ctypes.data
        self._new_forces_address = self._new_forces.ctypes.data
        # the calls with the struct addresses bound (one ctypes call each)
        self._finish = functools.partial(lib.nmpc_core_finish, s, st)
        self._fallback = functools.partial(lib.nmpc_core_fallback, s, st)
        self._send = functools.partial(lib.nmpc_core_send, s, st)
        self._invalid = functools.partial(lib.nmpc_core_invalid_input, s, st)
        self._failed = functools.partial(lib.nmpc_core_solve_failed, s, st)
        self._solved = functools.partial(lib.nmpc_core_solved, s, st)
        self._gate = functools.partial(lib.nmpc_core_contact_gate, s, st)
        lib.nmpc_core_reset(s, st)

    # ---------------------------------------------------------------------------------------------
    def configure(self, actuator_force_max: float, max_command_change: float, lag_decay: float,
                  contact_force: float, delay: int, lag: bool) -> None:
        """New run-time values: u_max [N], the largest command change [N] (inf: none), the lag
        model's decay over a sample [1], the contact gate's force [N] (0: none), the commands in
        flight (another number restarts the queue with zeros) and whether the lag model runs."""
        if not 0 <= delay <= MAX_DELAY:
            raise ValueError(f"the NMPC's delay is {delay} samples (input_delay_steps plus "
                             f"actuator_delay in samples; allowed: [0, {MAX_DELAY}])")
        previous = bytes(self.settings)
        s = self.settings
        s.actuator_force_max, s.max_command_change = actuator_force_max, max_command_change
        s.lag_decay, s.contact_force, s.delay, s.lag = lag_decay, contact_force, delay, int(lag)
        if self.lib.nmpc_core_settings_changed(self._s, self._st) != 0:
            ctypes.memmove(self._s, previous, len(previous))
            raise ValueError(f"actuator_force_max = {actuator_force_max!r} N, max command change "
                             f"{max_command_change!r} N, lag decay {lag_decay!r}, contact_force = "
                             f"{contact_force!r} N (allowed: finite u_max >= 0, change >= 0, "
                             "decay in [0, 1], finite contact_force >= 0)")

    def reset(self) -> None:
        self.lib.nmpc_core_reset(self._s, self._st)

    def continue_from(self, sent: Sequence[float], applied_force: float) -> None:
        """See :meth:`controller.nmpc.NmpcController.continue_from`."""
        commands = np.ascontiguousarray(sent, dtype=np.float64)
        n = self.state.n_pending
        if commands.size < max(n, 1):
            raise ValueError(f"sent has {commands.size} commands (allowed: at least "
                             f"{max(n, 1)}: the delay's and the previous one)")
        self.lib.nmpc_core_continue_from(self._s, self._st, commands.ctypes.data,
                                         int(commands.size), float(applied_force))

    @property
    def pending(self) -> np.ndarray:
        """The commands in flight, oldest first [N] (a view of the C state: read only)."""
        return self._pending[:self.state.n_pending]

    def command_ceiling(self) -> float:
        return self.lib.nmpc_core_command_ceiling(self._s, self._st)

    def contact_gate(self, tendon_force: float) -> float:
        """The bound of u_0 [N] at a sample with this tendon force (the contact limit stored)."""
        return self._gate(tendon_force)

    def finish(self, force: float, peak: float) -> float:
        return self._finish(force, peak)

    def fallback(self, measured_force: float) -> float:
        return self._fallback(measured_force)

    def send(self, force: float, peak: float) -> float:
        return self._send(force, peak)

    def invalid_input(self) -> float:
        return self._invalid()

    def solve_failed(self, measured_force: float) -> float:
        return self._failed(measured_force)

    def solved(self, plan: np.ndarray, forces: np.ndarray, u0: float, peak: float, late: bool,
               measured_force: float) -> float:
        """The command after a successful solve with ``plan`` and ``forces`` (N entries each)."""
        self._new_plan[:] = plan
        self._new_forces[:] = forces
        return self._solved(self._new_plan_address, self._new_forces_address, u0, peak,
                            int(late), measured_force)

    def step_call(self) -> Any:
        """``nmpc_core_step`` with this core's settings and state bound: call it with the
        address of a problem (:class:`CoreProblem`) and of a :class:`Sample` to run one sample;
        it returns the command [N]."""
        return functools.partial(self.lib.nmpc_core_step, self._s, self._st)

    # ---------------------------------------------------------------------------------------------
    def snapshot(self) -> np.ndarray:
        """The state's bytes (uint8)."""
        return np.frombuffer(bytes(self.state), dtype=np.uint8).copy()

    def restore(self, state: np.ndarray) -> None:
        """Back to a :meth:`snapshot`; a state of another size or one the C check refuses
        leaves the current one in place (ValueError)."""
        if not isinstance(state, np.ndarray) or state.dtype != np.uint8:
            raise ValueError(f"state is {type(state).__name__} "
                             f"{getattr(state, 'dtype', '')} (allowed: a uint8 array, a snapshot "
                             "of the NMPC core)")
        data = state.tobytes()
        if len(data) != ctypes.sizeof(self.state):
            raise ValueError(f"state has {len(data)} bytes (allowed: {ctypes.sizeof(self.state)}, "
                             "a snapshot of the NMPC core)")
        previous = bytes(self.state)
        ctypes.memmove(self._st, data, len(data))
        problem = self.lib.nmpc_core_state_check(self._s, self._st)
        if problem != 0:
            ctypes.memmove(self._st, previous, len(previous))
            raise ValueError(f"state: check {problem} of nmpc_core_state_check failed (a count, "
                             "an index or a force outside its limits; allowed: a snapshot of "
                             "this NMPC's core)")


def c_function(compiled: CompiledFunction) -> tuple[Function, tuple]:
    """``compiled`` as an NmpcCoreFunction with pointer tables of its own (the C writes them)
    and its work arrays, and what must stay alive while the C may call it."""
    n_arg, n_res = compiled.pointer_counts
    arg, res = (ctypes.c_void_p * n_arg)(), (ctypes.c_void_p * n_res)()
    iw, w = compiled.work_arrays
    function = Function(ctypes.cast(compiled.entry_point, ctypes.c_void_p).value,
                        ctypes.addressof(arg), ctypes.addressof(res), iw.ctypes.data,
                        w.ctypes.data, 0)
    return function, (arg, res, compiled)


def _address(array: np.ndarray) -> int:
    if not (array.flags.c_contiguous and array.dtype == np.float64):
        raise NmpcCoreError("the solver's buffers must be contiguous float64 arrays")
    return array.ctypes.data


def parameter_positions(formulation: Any) -> dict[str, int]:
    """Where the core writes p's entries that change from sample to sample (NmpcCoreProblem's
    p_model, n_model, p_forecast, p_applied, p_offset, p_slope; -1: the NLP has none), from a
    :class:`controller.nlp.formulation.Formulation`: the Python host's and the native one's."""
    f, s = formulation, formulation.settings
    index = f.parameter_index
    return {"p_model": f.model_slice.start, "n_model": f.model_slice.stop - f.model_slice.start,
            "p_forecast": index("excitation_forecast_0") if f.periodic else -1,
            "p_applied": index("applied_actuator_force") if f.lag else -1,
            "p_offset": index("tendon_force_rate_offset") if s.force_rate_offset else -1,
            # the slope is the last model constant
            "p_slope": f.model_slice.stop - 1 if s.force_velocity_slope_parameter else -1}


class CoreProblem:
    """The NLP of a solver back-end as the core's ``NmpcCoreProblem`` (the back-end's
    :attr:`~controller.nlp.solvers.Backend.core_problem`): its buffers, the
    layout, scaling and parameter positions of ``formulation``, the compiled ``rollout`` (the
    cold start) and one-interval ``step`` (the prediction over a delay), and the solve: the
    back-end's compiled entry point (:meth:`Backend.c_solver`), or a call back into
    :meth:`Backend.solve` (the ipopt reference, and any back-end with a ``solve_hook``)."""

    def __init__(self, formulation: Any, backend: Any, rollout: CompiledFunction,
                 step: CompiledFunction) -> None:
        f, s, lay = formulation, formulation.settings, formulation.layout
        shift_w, shift_g = f.shift_indices()
        ints = {name: np.ascontiguousarray(np.ravel(value), dtype=np.int32) for name, value in (
            ("shift_w", shift_w), ("shift_g", shift_g), ("state_index", lay.state),
            ("control_index", lay.control), ("slack_index", lay.slack),
            ("decided", f.decided))}
        reals = {"state_scale": f.state_scale, "state_offset": f.state_offset}
        pr = self.direct = Problem(
            n_w=lay.n_w, n_g=lay.n_g, n_state=f.n_state, n_decided=len(f.decided),
            n_intervals=s.interval_count,
            **{name: _address(getattr(backend, name)) for name in (
                "x0", "p", "lbx", "ubx", "lbg", "ubg", "lam_x0", "lam_g0", "x", "f", "g",
                "lam_x", "lam_g")},
            **{name: a.ctypes.data for name, a in ints.items()},
            **{name: a.ctypes.data for name, a in reals.items()},
            actuator_force_scale=s.actuator_force_scale,
            variable_force_scale=s.variable_force_scale, min_tendon_force=s.min_tendon_force,
            sample_time=s.sample_time, **parameter_positions(f))
        pr.rollout, rollout_alive = c_function(rollout)
        pr.step, step_alive = c_function(step)
        #: the solve's exception in a call back (raised by :meth:`raise_error`)
        self.error: BaseException | None = None
        owner = weakref.ref(backend)   # the back-end keeps its problem: no reference cycle

        def call_back(_arg: int, _res: int, _iw: int, _w: int, _mem: int) -> int:
            try:
                return 0 if owner().solve() else 1
            except BaseException as exc:  # noqa: BLE001 - re-raised after the C returns
                self.error = exc
                return 1

        self._call_back = SOLVE_CALLBACK(call_back)
        tables = ((ctypes.c_void_p * 8)(), (ctypes.c_void_p * 6)())
        self.calling_back = Problem.from_buffer_copy(pr)
        self.calling_back.solver = Function(
            ctypes.cast(self._call_back, ctypes.c_void_p).value, ctypes.addressof(tables[0]),
            ctypes.addressof(tables[1]), None, None, 0)
        solver = backend.c_solver()
        if solver is None:
            self.direct = self.calling_back
        else:
            entry, arg, res, iw, w, mem = solver
            pr.solver = Function(entry, arg, res, iw, w, mem)
        self._alive = (ints, reals, rollout_alive, step_alive, tables)
        problem = library().nmpc_core_problem_check(ctypes.addressof(self.direct))
        if problem != 0:
            raise ValueError(f"the NLP does not fit the NMPC core (check {problem} of "
                             "nmpc_core_problem_check: at most 8 state components and 256 "
                             "intervals)")
        self.direct_address = ctypes.addressof(self.direct)
        self.calling_back_address = ctypes.addressof(self.calling_back)

    def cold_start(self) -> None:
        """The back-end's x0 and multipliers from the model rollout of its p
        (``nmpc_core_cold_start``)."""
        library().nmpc_core_cold_start(self.direct_address)

    def warm_start(self) -> None:
        """The back-end's x0 and multipliers: its last solution shifted by one interval
        (``nmpc_core_warm_start``)."""
        library().nmpc_core_warm_start(self.direct_address)

    def raise_error(self) -> None:
        """Raise the exception a call back caught (and forget it)."""
        if self.error is not None:
            error, self.error = self.error, None
            raise error


__all__ = ["MAX_DELAY", "MAX_HORIZON", "SOLVE_CALLBACK", "CoreProblem", "Function",
           "NmpcCore", "NmpcCoreError", "Problem", "Sample", "Settings", "State", "c_function",
           "build_library", "library", "parameter_positions", "source_digest", "source_files"]
