"""PythonFMU slave of the controller FMU ``TendonForceNmpc``: the tendon-force NMPC.

The script is imported as the top-level module ``tendon_force_nmpc`` inside the FMU (a unique
name: PythonFMU FMUs share one ``sys.modules``). Its module body holds only imports; the NLP and
the solver are built at ``fmi2ExitInitializationMode`` (the compiled ``rti`` solver comes from
the user cache, see :mod:`controller.solvers`; the first use compiles it, about 10 s). The inner
model's parameters (body weight, gravity, muscle, damping, activation time constants) are NLP
parameters: every value uses the same compiled solver, only the structural parameters (horizon,
sample time, activation prediction, solver options) select another.

Each ``fmi2DoStep(t, h)`` is one controller sample: the inputs at t (the plant's outputs) give
the actuator force held over [t, t + h). ``h`` must equal ``sample_time``: the NMPC plans on that
grid (the FMU is built with canHandleVariableCommunicationStepSize = false).
"""

from __future__ import annotations

import math
from dataclasses import replace

from pythonfmu import DefaultExperiment, Integer, String

from fmu_src.fmi_support import SafeSlave, shadowed_package_differences

try:  # the FMU must load (and report) even if the host Python lacks numpy/scipy/casadi
    import controller
    import fmu_src
    from controller.formulation import ACTIVATION_PREDICTIONS, FormulationSettings, RuntimeParameters
    from controller.nmpc import NmpcController, StepStatus
    from controller.solvers import BACKENDS, QP_SOLVERS
    from fmu_src.activation import ActivationParameters
    from fmu_src.leg import HoppingParameters
    _IMPORT_ERROR: str | None = None
except ImportError as _exc:  # pragma: no cover - depends on the host interpreter
    _IMPORT_ERROR = (f"{type(_exc).__name__}: {_exc} (the FMU needs numpy, scipy and casadi in "
                     "the host Python; see resources/requirements.txt)")

#: Relative tolerance of the communication step against sample_time.
STEP_TOLERANCE = 1e-6

_INPUTS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")


class TendonForceNmpc(SafeSlave):
    """NMPC of peak Achilles tendon force: commands the parallel actuator so that the predicted
    tendon force stays under the threshold (paper eq. 8 cost, soft bound, 0 <= u <= u_max)."""

    author = "tendon-force-nmpc"
    description = ("Nonlinear model predictive controller of peak Achilles tendon force: actuator "
                   "force from the measured muscle-tendon state, 15 x 1 ms horizon")
    license = "Apache-2.0"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=4.0, step_size=0.001)
    # the solver holds ctypes handles: rebuilt from the parameters after a state is restored,
    # its numeric state travels in _controller_state
    fmu_state_exclude = frozenset({"_controller"})

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._controller = None
        self._controller_state = None
        self._invalid_input_run = False   # the previous sample's input was invalid
        if _IMPORT_ERROR is not None:
            self.fmi_failure = _IMPORT_ERROR
            self.version = None
            return
        self.version = controller.__version__
        runtime = RuntimeParameters()
        settings = FormulationSettings()
        model = runtime.model
        muscle, activation = model.muscle, model.activation
        # inputs (the plant's outputs of the same names)
        self.tendon_force = 0.0
        self.mtu_length = 0.0
        self.mtu_velocity = 0.0
        self.activation = 0.0
        self.excitation = 0.0
        # outputs
        self.actuator_force = 0.0
        self.solve_time = 0.0
        self.solver_status = 0.0
        self.predicted_peak_tendon_force = 0.0
        self.deadline_misses = 0.0
        self.solver_failures = 0.0
        self.invalid_inputs = 0.0
        # parameters
        self.force_threshold = runtime.force_threshold
        self.actuator_force_max = runtime.actuator_force_max
        self.horizon_steps = settings.horizon_steps
        self.sample_time = settings.sample_time
        self.weight_u = runtime.weight_u
        self.weight_du = runtime.weight_du
        self.weight_force = runtime.weight_force
        self.slack_weight_linear = runtime.slack_weight_linear
        self.slack_weight_quadratic = runtime.slack_weight_quadratic
        self.solver = "rti"
        self.sqp_iterations = 1
        self.qp_solver = QP_SOLVERS[0]
        self.solve_deadline = 1e-3
        self.input_delay_steps = 0
        self.activation_prediction = settings.activation_prediction
        self.body_weight = model.body_weight
        self.gravity = model.gravity
        self.max_isometric_force = muscle.max_isometric_force
        self.optimal_fiber_length = muscle.optimal_fiber_length
        self.tendon_slack_length = muscle.tendon_slack_length
        self.pennation_angle = muscle.pennation_angle
        self.max_contraction_velocity = muscle.max_contraction_velocity
        self.damping = model.contraction.damping
        self.activation_time_constant = activation.activation_time_constant
        self.deactivation_time_constant = activation.deactivation_time_constant

        self.input("tendon_force", "Measured Achilles tendon force F_T", "N")
        self.input("mtu_length", "Measured muscle-tendon unit length L_MT", "m")
        self.input("mtu_velocity", "Measured muscle-tendon unit lengthening velocity dL_MT/dt", "m/s")
        self.input("activation", "Measured (estimated) muscle activation a", "1")
        self.input("excitation", "Measured muscle excitation (EMG envelope)", "1")
        self.output("actuator_force", "Commanded actuator force, held over the next sample, "
                    "always finite and within [0, actuator_force_max]", "N")
        self.output("solve_time", "Wall time of this sample's NMPC solve", "s")
        # counters and status as integer-valued Reals: masters that wire outputs by name read
        # Reals (the project's master reads every output with fmi2GetReal)
        self.output("solver_status", "0 ok; fallback to the previous plan: 1 solver failure, "
                    "2 deadline miss, 3 non-finite input (integer-valued)", "1")
        self.output("predicted_peak_tendon_force", "Largest tendon force predicted over the "
                    "horizon of the plan in use", "N")
        self.output("deadline_misses", "Solves slower than solve_deadline so far (integer-valued)",
                    "1")
        self.output("solver_failures", "Failed solves so far (integer-valued)", "1")
        self.output("invalid_inputs", "Samples with a non-finite input so far (integer-valued)",
                    "1")
        self.parameter("force_threshold", "Tendon force bound (soft constraint)", "N")
        self.parameter("actuator_force_max", "Actuator force limit u_max (0 <= u <= u_max)", "N")
        self.parameter("horizon_steps", "Prediction and control horizon N in samples", kind=Integer)
        self.parameter("sample_time", "Controller sample time T_s (must equal the communication "
                       "step)", "s")
        self.parameter("weight_u", "Cost weight w1 of (u / 1000 N)^2", "1")
        self.parameter("weight_du", "Cost weight w2 of (du / 100 N)^2", "1")
        self.parameter("weight_force", "Cost weight w3 of (F_T / 1500 N)^2", "1")
        self.parameter("slack_weight_linear", "Exact-penalty weight of the force bound's slack, "
                       "per newton of violation (unit 1/N)")
        self.parameter("slack_weight_quadratic", "Quadratic penalty weight of the force bound's "
                       "slack, per squared newton (unit 1/N2)")
        self.parameter("solver", "NLP solver: rti (code-generated SQP with qrqp, real-time) or "
                       "ipopt (interior point, the paper's reference, not real-time)", kind=String)
        self.parameter("sqp_iterations", "SQP iterations per sample of the rti solver (1: real-time "
                       "iteration)", kind=Integer)
        self.parameter("qp_solver", "QP solver of the rti solver: daqp (states condensed out, dense "
                       "active-set QP in the inputs and slacks, the fast default) or qrqp (CasADi's "
                       "sparse QP on the multiple-shooting QP, the baseline)", kind=String)
        self.parameter("solve_deadline", "Solve-time budget of the rti solver; a slower solve "
                       "applies the previous plan (0: no deadline)", "s")
        self.parameter("input_delay_steps", "Samples before a command acts on the plant: 0 for a "
                       "Gauss-Seidel master, 1 for Jacobi masters (libcosim, ecos, fmpy.ssp); the "
                       "state is predicted over the delay", kind=Integer)
        self.parameter("activation_prediction", "Activation over the horizon: excitation (activation "
                       "dynamics driven by the measured excitation) or held (measured activation "
                       "constant, the paper's)", kind=String)
        self.parameter("body_weight", "Inner model: body weight W carried by the MTU in stance", "N")
        self.parameter("gravity", "Inner model: gravitational acceleration g", "m/s2")
        self.parameter("max_isometric_force", "Inner model: maximum isometric force F0", "N")
        self.parameter("optimal_fiber_length", "Inner model: optimal fibre length l_opt", "m")
        self.parameter("tendon_slack_length", "Inner model: tendon slack length l_Ts", "m")
        self.parameter("pennation_angle", "Inner model: pennation angle at optimal fibre length",
                       "rad")
        self.parameter("max_contraction_velocity", "Inner model: maximum contraction velocity in "
                       "optimal fibre lengths per second", "1/s")
        self.parameter("damping", "Inner model: parallel fibre damping beta (normalised)", "1")
        self.parameter("activation_time_constant", "Inner model: activation time constant tau_a",
                       "s")
        self.parameter("deactivation_time_constant", "Inner model: deactivation time constant "
                       "tau_d", "s")

    # ------------------------------------------------------------------------------------------
    def _configuration(self) -> tuple[FormulationSettings, RuntimeParameters]:
        """The library settings from the parameter variables (the dataclasses validate them)."""
        defaults = HoppingParameters()
        muscle = defaults.muscle.with_(
            max_isometric_force=float(self.max_isometric_force),
            optimal_fiber_length=float(self.optimal_fiber_length),
            tendon_slack_length=float(self.tendon_slack_length),
            pennation_angle=float(self.pennation_angle),
            max_contraction_velocity=float(self.max_contraction_velocity))
        model = HoppingParameters(
            muscle=muscle,
            contraction=replace(defaults.contraction, damping=float(self.damping)),
            activation=ActivationParameters(
                activation_time_constant=float(self.activation_time_constant),
                deactivation_time_constant=float(self.deactivation_time_constant),
                smoothing=defaults.activation.smoothing),
            body_weight=float(self.body_weight), gravity=float(self.gravity))
        settings = FormulationSettings(horizon_steps=int(self.horizon_steps),
                                       sample_time=float(self.sample_time),
                                       activation_prediction=str(self.activation_prediction))
        # the inner model's constants are NLP parameters: one compiled solver serves every value
        runtime = RuntimeParameters(
            model=model,
            force_threshold=float(self.force_threshold),
            actuator_force_max=float(self.actuator_force_max),
            weight_u=float(self.weight_u), weight_du=float(self.weight_du),
            weight_force=float(self.weight_force),
            slack_weight_linear=float(self.slack_weight_linear),
            slack_weight_quadratic=float(self.slack_weight_quadratic))
        return settings, runtime

    def validate_parameters(self) -> None:
        if self.solver not in BACKENDS:
            raise ValueError(f"solver = {self.solver!r} is unknown (allowed: {', '.join(BACKENDS)})")
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver = {self.qp_solver!r} is unknown "
                             f"(allowed: {', '.join(QP_SOLVERS)})")
        if self.activation_prediction not in ACTIVATION_PREDICTIONS:
            raise ValueError(f"activation_prediction = {self.activation_prediction!r} is unknown "
                             f"(allowed: {', '.join(ACTIVATION_PREDICTIONS)})")
        if not 1 <= int(self.sqp_iterations) <= 100:
            raise ValueError(f"sqp_iterations = {self.sqp_iterations!r} is out of range "
                             "(allowed: [1, 100])")
        if not 0 <= int(self.input_delay_steps) <= 10:
            raise ValueError(f"input_delay_steps = {self.input_delay_steps!r} is out of range "
                             "(allowed: [0, 10])")
        deadline = float(self.solve_deadline)
        if not (math.isfinite(deadline) and 0.0 <= deadline <= 10.0):
            raise ValueError(f"solve_deadline = {self.solve_deadline!r} s is out of range "
                             "(allowed: [0, 10] s, 0 = none)")
        self._configuration()

    def _make_controller(self) -> NmpcController:
        settings, runtime = self._configuration()
        options = ({"max_iterations": int(self.sqp_iterations), "qp": str(self.qp_solver)}
                   if self.solver == "rti" else {})
        deadline = float(self.solve_deadline) or None
        # no per-solve time log: an FMU may run for hours; the outputs carry the times
        return NmpcController(settings, runtime, solver=str(self.solver), solver_options=options,
                              deadline=deadline, record_solve_times=False,
                              input_delay_steps=int(self.input_delay_steps))

    def on_exit_initialization(self) -> None:
        for package in (fmu_src, controller):
            stale = shadowed_package_differences(self.resources, package)
            if stale:
                self.log_warning(f"{package.__name__} was imported before this FMU from "
                                 f"{package.__file__} and differs from the bundled copy in "
                                 f"{', '.join(stale)}; that earlier copy is used")
        self._controller = self._make_controller()
        self.actuator_force = 0.0
        self.predicted_peak_tendon_force = 0.0

    def _get_fmu_state(self):
        if self._controller is not None:
            self._controller_state = self._controller.snapshot()
        return super()._get_fmu_state()

    def on_state_restored(self) -> None:
        if self._controller is None:
            self._controller = self._make_controller()
        if self._controller_state is not None:
            self._controller.restore(self._controller_state)

    def step(self, current_time: float, step_size: float) -> None:
        sample = float(self.sample_time)
        if not (math.isfinite(step_size) and abs(step_size - sample) <= STEP_TOLERANCE * sample):
            raise ValueError(f"communication step {step_size!r} s != sample_time {sample!r} s "
                             "(the NMPC runs on its sample grid; set the master's step to "
                             "sample_time)")
        measurement = [_as_float(getattr(self, name)) for name in _INPUTS]
        result = self._controller.step(measurement)
        invalid = result.status == StepStatus.INVALID_INPUT
        if invalid and not self._invalid_input_run:
            # once per run of invalid samples (a 1 kHz loop must not flood the log)
            values = ", ".join(f"{n} = {v!r}" for n, v in zip(_INPUTS, measurement, strict=True)
                               if not math.isfinite(v))
            self.log_warning(f"non-finite input at t = {current_time:.6g} s ({values}): the "
                             "previous plan is applied (solver_status 3); further invalid "
                             "samples of this run are counted in invalid_inputs")
        self._invalid_input_run = invalid
        stats = self._controller.stats
        self.actuator_force = result.actuator_force
        self.solve_time = result.solve_time
        self.solver_status = float(result.status)
        self.predicted_peak_tendon_force = result.predicted_peak_tendon_force
        self.deadline_misses = float(stats.deadline_misses)
        self.solver_failures = float(stats.failures)
        self.invalid_inputs = float(stats.invalid_inputs)


def _as_float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


__all__ = ["TendonForceNmpc"]
