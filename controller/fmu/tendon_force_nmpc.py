"""PythonFMU slave of the controller FMU ``TendonForceNmpc``: the tendon-force NMPC.

The script is imported as the top-level module ``tendon_force_nmpc`` inside the FMU (a unique
name: PythonFMU FMUs share one ``sys.modules``). Its module body holds only imports; the NLP and
the solver are built at ``fmi2ExitInitializationMode`` (the compiled ``rti`` solver comes from
the user cache, see :mod:`controller.nlp.solvers`; the first use compiles it, about 10 s). The inner
model's parameters (body weight, gravity, muscle, damping, activation time constants) are NLP
parameters: every value uses the same compiled solver, only the structural parameters (horizon,
sample time, activation prediction, solver options) select another.

Each ``fmi2DoStep(t, h)`` is one controller sample: the inputs at t (the plant's outputs) give
the actuator force held over [t, t + h). ``h`` must equal ``sample_time``: the NMPC plans on that
grid (the FMU is built with canHandleVariableCommunicationStepSize = false). A host's rounding of
the grid is accepted (:mod:`controller.fmu.sample_grid`): a step that ends within rounding of the
next grid point is a sample, one that ends within rounding of the grid point already reached (the
3e-13 s last step of a host that accumulates ``t += h``) is no sample and holds the outputs; each
case is logged once; any other step is refused.
"""

from __future__ import annotations

import math

from pythonfmu import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from controller.fmu.sample_grid import SampleGrid, StepKind
from fmu_src.fmi.repeated import RepeatedEvent, flush_all
from fmu_src.fmi.slave import (
    InitialisationRefused,
    SafeSlave,
    real_input,
    shadowed_package_differences,
)

try:  # the FMU must load (and report) even if the host Python lacks numpy/scipy/casadi
    import controller
    import fmu_src
    from controller import clib
    from controller.configurations.robust import EstimatingNmpc
    from controller.fmu.configuration import Configuration, configure, make_controller
    from controller.fmu.parameters import CONTROLLER, FMU_PARAMETERS
    from controller.nlp.condensing import convexity_problem
    from controller.nlp.formulation import (
        MEASUREMENT_NAMES,
        implausible_inputs,
        plausible_ranges,
    )
    from controller.nlp.solvers import SolverError
    from controller.nmpc import StepStatus
    from fmu_src.cache import CacheError
    _IMPORT_ERROR: str | None = None
except ImportError as _exc:  # pragma: no cover - depends on the host interpreter
    _IMPORT_ERROR = (f"{type(_exc).__name__}: {_exc} (the FMU needs numpy, scipy and casadi in "
                     "the host Python; see resources/requirements.txt)")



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
    # (the event logs only bound the log's rate: they are no model state)
    fmu_state_exclude = frozenset({"_controller", "_events"})

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._controller = None
        self._controller_state = None
        self._calibration_reported = False   # every state attribute exists from here on
        # first occurrence in full, then counts at a bounded rate (a 1 kHz loop must not flood
        # the log, and must not be silent either)
        self._events = {kind: RepeatedEvent(what) for kind, what in (
            ("invalid", "samples with a non-finite input"),
            ("implausible", "samples with implausible inputs"),
            ("failure", "failed solves"))}
        self._plausible = None   # the inputs' plausible ranges, from the inner model
        self._time = 0.0         # the last sample's time [s]
        self._grid: SampleGrid | None = None   # the sample grid, from fmi2ExitInitializationMode
        if _IMPORT_ERROR is not None:
            self.fmi_failure = _IMPORT_ERROR
            self.version = None
            return
        self.version = controller.__version__
        # inputs (the plant's outputs of the same names), outputs and parameters, from the table
        CONTROLLER.declare(self)

    # ------------------------------------------------------------------------------------------
    def resolved_configuration(self) -> Configuration:
        """The library objects from the parameter variables (:mod:`controller.fmu.configuration`:
        the named configuration, the overrides the host set, the inner model; the dataclasses
        validate them). The inner model's constants are NLP parameters: one compiled solver
        serves every value."""
        return configure(CONTROLLER.values(self), chosen=self.host_set)

    def validate_parameters(self) -> None:
        values = CONTROLLER.values(self)
        CONTROLLER.check(values, FMU_PARAMETERS)
        # every value in range, also one a configuration replaces (it was not set by the host)
        CONTROLLER.check(values, CONTROLLER.names("parameter"))
        runtime = self.resolved_configuration().runtime
        if self.solver == "rti" and self.qp_solver == "condensed":
            problem = convexity_problem(runtime.weight_u, runtime.weight_du,
                                        runtime.slack_weight_quadratic)
            if problem:
                raise ValueError(problem)

    def _make_controller(self, configuration: Configuration):
        options = ({"max_iterations": int(self.sqp_iterations), "qp": str(self.qp_solver)}
                   if self.solver == "rti" else {})
        deadline = float(self.solve_deadline) or None
        # no per-solve time log: an FMU may run for hours; the outputs carry the times
        return make_controller(configuration, solver=str(self.solver),
                               solver_options=options, deadline=deadline,
                               record_solve_times=False,
                               input_delay_steps=int(self.input_delay_steps))

    def on_exit_initialization(self) -> None:
        configuration = self.resolved_configuration()
        for warning in configuration.warnings:
            self.log_warning(warning)
        for package in (fmu_src, controller):
            stale = shadowed_package_differences(self.resources, package)
            if stale:
                self.log_warning(f"{package.__name__} was imported before this FMU from "
                                 f"{package.__file__} and differs from the bundled copy in "
                                 f"{', '.join(stale)}; that earlier copy is used")
        try:
            self._controller = self._make_controller(configuration)
        except (SolverError, CacheError) as exc:
            # the host's environment (no compiler on its PATH, no writable cache): say what to
            # change, not where in the code it was noticed
            raise InitialisationRefused(f"solver = {self.solver!r} cannot be set up: {exc}") from None
        except clib.CLibraryError as exc:   # the NMPC core, the mechanisms: every solver
            raise InitialisationRefused(f"the controller's C code cannot be built: {exc}") from None
        self._plausible = plausible_ranges(self._controller.model)
        for event in self._events.values():
            event.reset()
        self._grid = SampleGrid(float(self.sample_time))
        self._calibration_reported = False
        self.actuator_force = 0.0
        self.predicted_peak_tendon_force = 0.0
        self.tendon_force_rate_offset = 0.0
        self.calibrated_tendon_slack_length = self._controller.model.muscle.tendon_slack_length

    def before_state_saved(self) -> None:
        if self._controller is not None:
            self._controller_state = self._controller.snapshot()

    def release_numerics(self) -> None:
        if self._controller is not None:
            self._controller_state = self._controller.snapshot()   # getFMUstate stays valid
            self._controller.close()
            self._controller = None

    @property
    def holds_numerics(self) -> bool:
        """Whether the instance holds its NMPC and solver (not after fmi2Terminate)."""
        return self._controller is not None

    @property
    def keeps_controller_state(self) -> bool:
        """Whether the NMPC's last state is kept (a state saved after fmi2Terminate restores it)."""
        return self._controller_state is not None

    def on_state_restored(self) -> None:
        if self._controller is None:   # the restored parameters' configuration
            self._controller = self._make_controller(self.resolved_configuration())
        if self._controller_state is not None:
            self._controller.restore(self._controller_state)

    def step(self, current_time: float, step_size: float) -> None:
        # GridMismatch: the step is refused
        kind = self._grid.step(current_time, step_size, self.log_warning)
        if kind == StepKind.REMAINDER:
            return   # no sample: the outputs and the controller keep the last sample's values
        measurement = [real_input(getattr(self, name)) for name in MEASUREMENT_NAMES]
        # the optional force sensor: NaN (not measured) leaves the prediction in charge
        result = self._controller.step(measurement, real_input(self.applied_actuator_force))
        self._time = current_time
        self._log_events(current_time, measurement, result)
        stats = self._controller.stats
        self._estimation_outputs(current_time)
        self.actuator_force = result.actuator_force
        self.solve_time = result.solve_time
        self.solver_status = float(result.status)
        self.predicted_peak_tendon_force = result.predicted_peak_tendon_force
        self.deadline_misses = float(stats.deadline_misses)
        self.solver_failures = float(stats.failures)
        self.invalid_inputs = float(stats.invalid_inputs)

    def _estimation_outputs(self, time: float) -> None:
        """The estimates as outputs; the calibration's outcome logged once."""
        controller = self._controller
        self.tendon_force_rate_offset = float(controller.force_rate_offset)
        self.calibrated_tendon_slack_length = float(controller.model.muscle.tendon_slack_length)
        calibration = controller.calibration if isinstance(controller, EstimatingNmpc) else None
        if calibration is None or self._calibration_reported or not calibration.done:
            return
        self._calibration_reported = True
        if calibration.calibrated is not None:
            self.log(f"{self.modelName} '{self.instance_name}': standing calibration at t = "
                     f"{time:.6g} s: tendon_slack_length {self.tendon_slack_length:.6g} m -> "
                     f"{calibration.tendon_slack_length:.6g} m in the inner model", Fmi2Status.ok)
        else:
            reason = calibration.error or (f"no {calibration.settings.samples} consecutive relaxed "
                                           f"standing samples in the first "
                                           f"{calibration.settings.max_wait}")
            self.log_warning(f"standing calibration gave up at t = {time:.6g} s ({reason}): the "
                             "inner model keeps tendon_slack_length")

    def _log_events(self, time: float, measurement: list[float], result) -> None:
        """Log invalid and implausible inputs and failed solves (first in full, then counts)."""
        events = self._events
        if result.status == StepStatus.INVALID_INPUT:
            values = ", ".join(f"{n} = {v!r}" for n, v in zip(MEASUREMENT_NAMES, measurement,
                                                               strict=True)
                               if not math.isfinite(v))
            events["invalid"].occurred(time, lambda: (
                f"non-finite input at t = {time:.6g} s ({values}): the previous plan is applied "
                "(solver_status 3, counted in invalid_inputs)"), self.log_warning)
            return
        implausible = implausible_inputs(measurement, self._plausible)
        if implausible:
            events["implausible"].occurred(time, lambda: (
                f"implausible input at t = {time:.6g} s: {'; '.join(implausible)}; is the "
                "input connected, and in SI units?"), self.log_warning)
        if result.status == StepStatus.SOLVER_FAILURE:
            state = ", ".join(f"{n} = {v:.6g}" for n, v in zip(MEASUREMENT_NAMES, measurement,
                                                                strict=True))
            events["failure"].occurred(time, lambda: (
                f"the {self.solver} solve failed at t = {time:.6g} s (inputs {state}): the "
                "previous plan is applied (solver_status 1, counted in solver_failures)"),
                self.log_warning)

    def terminate(self) -> None:
        flush_all(self._events.values(), self._time, self.log_warning)
        super().terminate()


__all__ = ["TendonForceNmpc"]
