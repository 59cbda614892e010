"""PythonFMU slave of the plant FMU ``MtuLegPlant``: the hopping MTU-leg with an actuator input.

The script is imported as the top-level module ``mtu_leg_plant`` inside the FMU (a unique name:
PythonFMU FMUs share one ``sys.modules``). Its module body runs once per ``fmi2Instantiate``,
so it holds only imports; the CasADi Functions are built at ``fmi2ExitInitializationMode``
and shared between instances with equal parameters (a module-level cache).

Integration: :func:`fmu_src.leg.rk4_step_function` with ``ceil(h / 0.1 ms)`` RK4 sub-steps per
communication step ``h`` (10 at 1 ms, as :func:`fmu_src.hopping.simulate_rk4`); the actuator
force and the excitation are held over the step at their values at its start (zero-order hold).
"""

from __future__ import annotations

import functools
import math
from dataclasses import fields

from pythonfmu import Boolean, DefaultExperiment, String

from fmu_src.fmi.slave import SafeSlave, require_finite, shadowed_package_differences

try:  # the FMU must load (and report) even if the host Python lacks numpy/scipy/casadi
    import casadi as ca

    import fmu_src
    from fmu_src import leg
    from fmu_src.activation import ActivationParameters, PulseTrain
    from fmu_src.compiled import CompiledFunction
    from fmu_src.contraction import ContractionParameters
    from fmu_src.leg import CONTRACTION_MODELS, HoppingParameters
    _IMPORT_ERROR: str | None = None
except ImportError as _exc:  # pragma: no cover - depends on the host interpreter
    _IMPORT_ERROR = (f"{type(_exc).__name__}: {_exc} (the FMU needs numpy, scipy and casadi in "
                     "the host Python; see resources/requirements.txt)")

#: Longest RK4 sub-step [s]: 0.1 ms keeps the fastest time constant (about 2.7 ms) well resolved.
MAX_SUBSTEP = 1e-4

#: Step sizes are cached by this resolution [s] (masters compute h as a float difference).
_STEP_KEY_RESOLUTION = 1e-12


@functools.lru_cache(maxsize=32)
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


@functools.lru_cache(maxsize=32)
def _fast_step(params: HoppingParameters, step: float, substeps: int):
    """(x, u, e) -> list of 5 floats from :func:`_step_function` compiled to C and called
    through ctypes (bit-identical to the CasADi virtual machine, 5-25x less time per step).
    Falls back to the CasADi Function when no C compiler is available; the second value says
    why (None when compiled)."""
    function = _step_function(params, step, substeps)
    try:
        compiled = CompiledFunction(function)
    except (RuntimeError, OSError) as exc:
        return (lambda x, u, e: function(x, u, e).nonzeros()), str(exc)
    return (lambda x, u, e: compiled(x, u, e)[0].tolist()), None


@functools.lru_cache(maxsize=8)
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

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        if _IMPORT_ERROR is not None:
            self.fmi_failure = _IMPORT_ERROR
            self.version = None
            return
        self.version = fmu_src.__version__
        defaults = HoppingParameters()
        pulses = PulseTrain()
        muscle, contraction, activation = defaults.muscle, defaults.contraction, defaults.activation

        # parameters: defaults are the library's dataclass defaults
        self.contraction_model = defaults.contraction_model
        self.body_weight = defaults.body_weight
        self.gravity = defaults.gravity
        self.hop_frequency = pulses.frequency
        self.duty_cycle = pulses.duty_cycle
        self.excitation_amplitude = pulses.amplitude
        self.excitation_onset = pulses.onset
        self.use_external_excitation = False
        self.max_isometric_force = muscle.max_isometric_force
        self.optimal_fiber_length = muscle.optimal_fiber_length
        self.tendon_slack_length = muscle.tendon_slack_length
        self.pennation_angle = muscle.pennation_angle
        self.max_contraction_velocity = muscle.max_contraction_velocity
        self.damping = contraction.damping
        self.activation_time_constant = activation.activation_time_constant
        self.deactivation_time_constant = activation.deactivation_time_constant
        # inputs
        self.actuator_force = 0.0
        self.excitation_input = 0.0
        # outputs (set from the standing state at exitInitializationMode)
        self.tendon_force = 0.0
        self.mtu_length = 0.0
        self.mtu_velocity = 0.0
        self.activation = 0.0
        self.excitation = 0.0
        self.fiber_length = 0.0
        # hidden state
        self._state = [0.0, 0.0, 0.0, 0.0]   # [l_M, L_MT, dL_MT/dt, a] as floats
        self._time = 0.0                     # [s] end of the last step
        self._start_time = 0.0
        self._params = None
        self._pulses = None
        self._outputs = None
        self._steppers: dict[int, object] = {}   # rounded step size -> step Function

        self.input("actuator_force", "Exoskeleton actuator force in parallel to the MTU", "N")
        self.input("excitation_input", "Muscle excitation used instead of the internal pulse "
                   "train when use_external_excitation is true", "1")
        self.output("tendon_force", "Achilles tendon force F_T", "N")
        self.output("mtu_length", "Muscle-tendon unit length L_MT", "m")
        self.output("mtu_velocity", "Muscle-tendon unit lengthening velocity dL_MT/dt", "m/s")
        self.output("activation", "Muscle activation a", "1")
        self.output("excitation", "Muscle excitation applied over the next step (pulse train at "
                    "the current time, or the last excitation_input)", "1")
        self.output("fiber_length", "Muscle fibre length l_M", "m")
        self.parameter("contraction_model", "Contraction dynamics: "
                       + ", ".join(CONTRACTION_MODELS), kind=String)
        self.parameter("body_weight", "Body weight W carried by the MTU in stance", "N")
        self.parameter("gravity", "Gravitational acceleration g", "m/s2")
        self.parameter("hop_frequency", "Excitation pulse frequency", "Hz")
        self.parameter("duty_cycle", "Fraction of each period with the excitation on", "1")
        self.parameter("excitation_amplitude", "Excitation while a pulse is on", "1")
        self.parameter("excitation_onset", "Time of the first excitation pulse", "s")
        self.parameter("use_external_excitation", "Use the excitation_input instead of the "
                       "internal pulse train", kind=Boolean)
        self.parameter("max_isometric_force", "Maximum isometric force F0", "N")
        self.parameter("optimal_fiber_length", "Optimal fibre length l_opt", "m")
        self.parameter("tendon_slack_length", "Tendon slack length l_Ts", "m")
        self.parameter("pennation_angle", "Pennation angle at optimal fibre length", "rad")
        self.parameter("max_contraction_velocity", "Maximum contraction velocity in optimal "
                       "fibre lengths per second", "1/s")
        self.parameter("damping", "Parallel fibre damping beta (normalised)", "1")
        self.parameter("activation_time_constant", "Activation time constant tau_a", "s")
        self.parameter("deactivation_time_constant", "Deactivation time constant tau_d", "s")

    # ------------------------------------------------------------------------------------------

    def _configure(self) -> None:
        """Build the library parameter objects from the parameter variables (validates them)."""
        defaults = HoppingParameters()
        muscle = defaults.muscle.with_(
            max_isometric_force=float(self.max_isometric_force),
            optimal_fiber_length=float(self.optimal_fiber_length),
            tendon_slack_length=float(self.tendon_slack_length),
            pennation_angle=float(self.pennation_angle),
            max_contraction_velocity=float(self.max_contraction_velocity))
        contraction_fields = {f.name: getattr(defaults.contraction, f.name)
                              for f in fields(ContractionParameters)}
        contraction_fields["damping"] = float(self.damping)
        if self.contraction_model == "regression" and not contraction_fields[
                "regression_coefficients"]:
            from fmu_src.regression import default_regression_coefficients

            contraction_fields["regression_coefficients"] = tuple(
                float(p) for p in default_regression_coefficients())
        activation = ActivationParameters(
            activation_time_constant=float(self.activation_time_constant),
            deactivation_time_constant=float(self.deactivation_time_constant),
            smoothing=defaults.activation.smoothing)
        self._params = HoppingParameters(
            muscle=muscle, contraction=ContractionParameters(**contraction_fields),
            activation=activation, body_weight=float(self.body_weight),
            gravity=float(self.gravity), contraction_model=str(self.contraction_model))
        self._pulses = PulseTrain(frequency=float(self.hop_frequency),
                                  duty_cycle=float(self.duty_cycle),
                                  amplitude=float(self.excitation_amplitude),
                                  onset=float(self.excitation_onset))
        self._outputs = _outputs_function(self._params)
        self._steppers = {}

    def validate_parameters(self) -> None:
        if self.contraction_model not in CONTRACTION_MODELS:
            raise ValueError(f"contraction_model = {self.contraction_model!r} is unknown "
                             f"(allowed: {', '.join(CONTRACTION_MODELS)})")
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
        step = self.default_step
        self._stepper(step)   # build the usual one now
        x = self._state
        self._set_outputs(x, float(self._outputs(x)[0]), self._time)

    def on_state_restored(self) -> None:
        self._configure()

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
        actuator_force = require_finite("actuator_force", self.actuator_force, "N")
        excitation = self._excitation_at(current_time)    # zero-order hold from the step start
        if not 0.0 <= excitation <= 1.0:
            raise ValueError(f"excitation_input = {excitation!r} is out of range "
                             "(allowed: [0, 1])")
        result = self._stepper(step_size)(self._state, actuator_force, excitation)
        if not all(math.isfinite(v) for v in result):
            raise FloatingPointError(
                f"the {self.contraction_model} model's state became non-finite "
                f"({', '.join(f'{v:.6g}' for v in result[:4])}) at activation "
                f"{self._state[3]:.3g}; the undamped model is singular near zero activation")
        self._state = result[:4]   # commit only a good step
        self._time = current_time + step_size
        self._set_outputs(self._state, result[4], self._time)


#: First step size seen per rounded key (module level: shared like the Function cache).
_STEP_SIZES: dict[int, float] = {}
