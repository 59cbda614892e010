"""PythonFMU slave of the plant FMU ``MtuLegPlant``: the hopping MTU-leg with an actuator input.

The script is imported as the top-level module ``mtu_leg_plant`` inside the FMU (a unique name:
PythonFMU FMUs share one ``sys.modules``). Its module body runs once per ``fmi2Instantiate``,
so it holds only imports; the CasADi Functions are built at ``fmi2ExitInitializationMode``
and shared between instances with equal parameters (a module-level cache, cleared when the
last instance of the process goes: :mod:`fmu_src.fmi.lifetime`).

Integration: :func:`fmu_src.leg.rk4_step_function` with ``ceil(h / 0.1 ms)`` RK4 sub-steps per
communication step ``h`` (10 at 1 ms, as :func:`fmu_src.hopping.simulate_rk4`); the actuator
force and the excitation are held over the step at their values at its start (zero-order hold).

The actuator (:mod:`fmu_src.actuator`, as :func:`fmu_src.hopping.simulate_rk4` applies it): the
command passes a transport delay of ``actuator_delay`` (a FIFO of whole communication steps,
:class:`fmu_src.actuator.TransportDelay`, fixed at the first step), then a first-order lag of
``actuator_time_constant``, whose applied force is a fifth state of the step
(:func:`fmu_src.leg.actuated_rk4_step_function`). The ideal default (both 0) takes the plain step
above. ``applied_actuator_force`` is the applied force at the end of the step (without a lag the
delayed command that acted over it). FMU states carry the applied force and the pending commands.
"""

from __future__ import annotations

import math
from dataclasses import replace

from pythonfmu import DefaultExperiment

from fmu_src.fmi.lifetime import process_cache
from fmu_src.fmi.slave import SafeSlave, shadowed_package_differences

try:  # the FMU must load (and report) even if the host Python lacks numpy/scipy/casadi
    import casadi as ca

    import fmu_src
    from fmu_src import leg
    from fmu_src.activation import PulseTrain
    from fmu_src.actuator import TransportDelay
    from fmu_src.compiled import CompiledFunction
    from fmu_src.fmi.parameters import PLANT
    from fmu_src.leg import HoppingParameters
    _IMPORT_ERROR: str | None = None
except ImportError as _exc:  # pragma: no cover - depends on the host interpreter
    _IMPORT_ERROR = (f"{type(_exc).__name__}: {_exc} (the FMU needs numpy, scipy and casadi in "
                     "the host Python; see resources/requirements.txt)")

#: Longest RK4 sub-step [s]: 0.1 ms keeps the fastest time constant (about 2.7 ms) well resolved.
MAX_SUBSTEP = 1e-4

#: Step sizes are cached by this resolution [s] (masters compute h as a float difference).
_STEP_KEY_RESOLUTION = 1e-12


@process_cache(maxsize=32)
def _step_function(params: HoppingParameters, step: float, substeps: int):
    """(x, actuator_force, excitation) -> [x_next (4), tendon_force(x_next)]: the library's RK4
    step and the tendon force in one CasADi call (half the per-step call overhead). Shared by
    every instance with the same parameters and step."""
    rk4 = leg.rk4_step_function(params, step, substeps)
    outputs = _outputs_function(params)
    sym = ca.MX.sym if params.needs_mx else ca.SX.sym
    x, u, e = sym("x", 4), sym("actuator_force"), sym("excitation")
    x_next = rk4(x, u, e)
    return ca.Function("mtu_leg_plant_step", [x, u, e], [ca.vertcat(x_next, outputs(x_next)[0])],
                       ["x", "actuator_force", "excitation"], ["x_next_and_tendon_force"])


@process_cache(maxsize=32)
def _actuated_step_function(params: HoppingParameters, step: float, substeps: int):
    """(x5, command, excitation) -> [x5_next (5), tendon_force(x_next)] for an actuator with a
    lag: the library's actuated RK4 step (x5 = [l_M, L_MT, V_MT, a, F_ac]) and the tendon force."""
    rk4 = leg.actuated_rk4_step_function(params, step, substeps)
    outputs = _outputs_function(params)
    sym = ca.MX.sym if params.needs_mx else ca.SX.sym
    x, c, e = sym("x", 5), sym("command"), sym("excitation")
    x_next = rk4(x, c, e)
    return ca.Function("mtu_leg_plant_actuated_step", [x, c, e],
                       [ca.vertcat(x_next, outputs(x_next[0:4])[0])],
                       ["x", "command", "excitation"], ["x_next_and_tendon_force"])


@process_cache(maxsize=32)
def _fast_step(params: HoppingParameters, step: float, substeps: int):
    """(x, u, e) -> list of 5 floats (6 with a lag: the applied force before the tendon force)
    from :func:`_step_function` (:func:`_actuated_step_function` with a lag) compiled to C and
    called through ctypes (bit-identical to the CasADi virtual machine, 5-25x less time per step).
    Falls back to the CasADi Function when no C compiler is available; the second value says
    why (None when compiled)."""
    build = _actuated_step_function if params.actuator.has_state else _step_function
    function = build(params, step, substeps)
    try:
        compiled = CompiledFunction(function)
    except (RuntimeError, OSError) as exc:
        return (lambda x, u, e: function(x, u, e).nonzeros()), str(exc)
    return (lambda x, u, e: compiled(x, u, e)[0].tolist()), None


@process_cache(maxsize=8)
def _outputs_function(params: HoppingParameters):
    return leg.outputs_function(params)


def substeps_for(step_size: float) -> int:
    """RK4 sub-steps for a communication step [s]: sub-steps of at most 0.1 ms."""
    return max(1, math.ceil(step_size / MAX_SUBSTEP - 1e-9))


class MtuLegPlant(SafeSlave):
    """Hopping ankle: lumped triceps surae MTU (Hill-type, pennated, elastic one-sided tendon)
    carrying body weight, driven by a periodic excitation, with a parallel actuator force input."""

    author = "tendon-force-nmpc"
    description = ("Hopping ankle: lumped triceps-surae muscle-tendon unit carrying body weight, "
                   "periodic excitation, parallel exoskeleton actuator force input")
    license = "Apache-2.0"
    #: DefaultExperiment communication step [s]; its RK4 Function is built at initialisation.
    default_step = 0.001
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=4.0, step_size=default_step)
    # derived from the parameters, rebuilt in on_state_restored
    fmu_state_exclude = frozenset({"_params", "_pulses", "_outputs", "_steppers"})
    fmu_state_classes = ("fmu_src.actuator:TransportDelay",)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        if _IMPORT_ERROR is not None:
            self.fmi_failure = _IMPORT_ERROR
            self.version = None
            return
        self.version = fmu_src.__version__
        # inputs, outputs and parameters (defaults: the library's), from the variable table
        PLANT.declare(self)
        # hidden state
        self._state = [0.0, 0.0, 0.0, 0.0]   # [l_M, L_MT, dL_MT/dt, a] as floats
        self._applied = 0.0                  # [N] applied actuator force (the lag's state)
        self._delay: TransportDelay | None = None   # pending commands, from the first step
        self._delay_key: int | None = None   # rounded communication step the delay counts in
        self._time = 0.0                     # [s] end of the last step
        self._start_time = 0.0
        self._params = None
        self._pulses = None
        self._outputs = None
        self._steppers: dict[int, object] = {}   # rounded step size -> step Function

    # ------------------------------------------------------------------------------------------

    def _configure(self) -> None:
        """Build the library parameter objects from the parameter variables (validates them)."""
        values = PLANT.values(self)
        base = HoppingParameters()
        if values["contraction_model"] == "regression" and not base.contraction.regression_coefficients:
            from fmu_src.regression import default_regression_coefficients

            base = replace(base, contraction=replace(base.contraction, regression_coefficients=tuple(
                float(p) for p in default_regression_coefficients())))
        self._params = PLANT.build("model", values, base)
        self._pulses = PLANT.build("pulses", values)
        self._outputs = _outputs_function(self._params)
        self._steppers = {}

    def validate_parameters(self) -> None:
        # the model choice first (its refusal lists the models), then every range
        PLANT.check(PLANT.values(self), ["contraction_model"])
        self._configure()   # the dataclasses raise ValueError naming variable, value and range

    def setup_experiment(self, start_time: float, stop_time: float | None,
                         tolerance: float | None) -> None:
        super().setup_experiment(start_time, stop_time, tolerance)
        self._start_time = float(start_time)

    def on_exit_initialization(self) -> None:
        stale = shadowed_package_differences(self.resources, fmu_src)
        if stale:
            self.log_warning(f"fmu_src was imported before this FMU from {fmu_src.__file__} "
                             f"(by the host or another FMU) and differs from the bundled copy in "
                             f"{', '.join(stale)}; that earlier copy is used")
        self._state = [float(v) for v in leg.standing_state(self._params)]
        self._time = self._start_time
        self._applied = 0.0
        self._delay = None
        self._delay_key = None
        step = self.default_step
        self._stepper(step)   # build the usual one now
        x = self._state
        self._set_outputs(x, float(self._outputs(x)[0]), self._time)

    def on_state_restored(self) -> None:
        self._configure()

    def release_numerics(self) -> None:
        self._outputs = None
        self._steppers = {}

    @property
    def plant_model(self) -> HoppingParameters | None:
        """The plant's model built from the parameter values (None before they are validated)."""
        return self._params

    @property
    def excitation_pulses(self) -> PulseTrain | None:
        """The excitation's pulse train from the parameter values (None before they are
        validated)."""
        return self._pulses

    @property
    def holds_numerics(self) -> bool:
        """Whether the instance holds compiled functions (not after fmi2Terminate)."""
        return self._outputs is not None or bool(self._steppers)

    def initial_dependencies(self, name: str) -> list[str]:
        # initial outputs: the standing state of the parameters; the excitation may be the input
        knowns = super().initial_dependencies(name)
        return knowns + ["excitation_input"] if name == "excitation" else knowns

    def _excitation_at(self, time: float) -> float:
        if self.use_external_excitation:
            return float(self.excitation_input)
        return self._pulses(time)

    def _set_outputs(self, x: list[float], tendon_force: float, time: float) -> None:
        self.fiber_length, self.mtu_length, self.mtu_velocity, self.activation = x
        self.tendon_force = tendon_force
        self.excitation = self._excitation_at(time)
        self.applied_actuator_force = self._applied

    def _delay_line(self, step_size: float) -> TransportDelay:
        """The transport delay in samples of ``step_size`` [s], made at the first step; a
        ValueError naming ``actuator_delay`` if the delay is no whole number of them, or if the
        step changes while commands are pending (they were counted in the first step)."""
        key = round(step_size / _STEP_KEY_RESOLUTION)
        if self._delay is None:
            self._delay = TransportDelay(self._params.actuator.delay_steps(step_size))
            self._delay_key = key
        elif key != self._delay_key and self._delay.steps:
            first = self._delay_key * _STEP_KEY_RESOLUTION
            raise ValueError(f"actuator_delay = {self.actuator_delay!r} s counts whole "
                             f"communication steps of the first step, {first:.9g} s; this step is "
                             f"{step_size:.9g} s (allowed with a delay: a constant step)")
        return self._delay

    def _stepper(self, step_size: float):
        """Step Function for ``step_size`` [s], cached by a rounded key (masters compute h as a
        float difference); built with the first h seen for that key in this process."""
        key = round(step_size / _STEP_KEY_RESOLUTION)
        stepper = self._steppers.get(key)
        if stepper is None:
            step = _STEP_SIZES.setdefault(key, step_size)
            stepper, not_compiled = _fast_step(self._params, step, substeps_for(step))
            if not_compiled:
                self.log_warning(f"the plant step runs in CasADi's virtual machine (same numbers, "
                                 f"slower): it could not be compiled ({not_compiled})")
            self._steppers[key] = stepper
        return stepper

    def step(self, current_time: float, step_size: float) -> None:
        if not (step_size > 0.0 and math.isfinite(step_size)):
            raise ValueError(f"step_size = {step_size!r} s (allowed: a finite number > 0)")
        actuator_force = PLANT["actuator_force"].check(self.actuator_force)
        excitation = self._excitation_at(current_time)    # zero-order hold from the step start
        if self.use_external_excitation:
            PLANT["excitation_input"].check(excitation)
        delay = self._delay_line(step_size)
        acting = delay.pending[0] if delay.steps else actuator_force   # the delayed command
        lag = self._params.actuator.has_state
        if lag:
            result = self._stepper(step_size)([*self._state, self._applied], acting, excitation)
            applied, tendon_force = result[4], result[5]
        else:
            result = self._stepper(step_size)(self._state, acting, excitation)
            applied, tendon_force = acting, result[4]
        if not all(math.isfinite(v) for v in result):
            # only the undamped model has a known singularity (near a = 0, the paper's Fig. 3)
            known = ("; the undamped model is singular near zero activation"
                     if self.contraction_model == "undamped" else "")
            raise FloatingPointError(
                f"the {self.contraction_model} model's state became non-finite "
                f"({', '.join(f'{v:.6g}' for v in result[:4])}) in the step from t = "
                f"{current_time:.6g} s at activation {self._state[3]:.3g}, actuator force "
                f"{actuator_force:.6g} N, excitation {excitation:.3g}{known}")
        self._state = result[:4]   # commit only a good step
        self._applied = applied
        if delay.steps:
            delay.push(actuator_force)
        self._time = current_time + step_size
        self._set_outputs(self._state, tendon_force, self._time)


#: First step size seen per rounded key (module level: shared like the Function cache).
_STEP_SIZES: dict[int, float] = {}
