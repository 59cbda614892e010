"""PythonFMU slave of the controller FMU ``TendonForcePd``: the predictive PD baseline.

The script is imported as the top-level module ``tendon_force_pd`` inside the FMU (a unique
name: PythonFMU FMUs share one ``sys.modules``). The control law is
:class:`controller.baselines.predictive_pd.PredictivePdController` (the module docstring there has the
equations and the tuning); the variables are the table :data:`controller.fmu.pd_parameters.PD`,
with the NMPC's contract (the plant's outputs as inputs, ``actuator_force`` out, threshold and
actuator limit of the NMPC's names), so ``python -m cosim run --controller
build/fmus/TendonForcePd.fmu`` runs it in the NMPC's place.

Each ``fmi2DoStep(t, h)`` is one sample, on the grid of ``sample_time`` as for the NMPC
(:mod:`controller.fmu.sample_grid`: a host's rounding is accepted and logged once, any other step
refused). The controller holds no CasADi objects: its whole state is in the FMU state.
"""

from __future__ import annotations

from pythonfmu import DefaultExperiment

from controller.fmu.sample_grid import SampleGrid, StepKind
from fmu_src.fmi.repeated import RepeatedEvent, flush_all
from fmu_src.fmi.slave import SafeSlave, real_input

try:  # the FMU must load (and report) even if the host Python lacks numpy
    import controller
    from controller.baselines.predictive_pd import PredictivePdController
    from controller.fmu.pd_parameters import PD
    from controller.nmpc import StepStatus
    _IMPORT_ERROR: str | None = None
except ImportError as _exc:  # pragma: no cover - depends on the host interpreter
    _IMPORT_ERROR = (f"{type(_exc).__name__}: {_exc} (the FMU needs numpy, scipy and casadi in "
                     "the host Python; see resources/requirements.txt)")


class TendonForcePd(SafeSlave):
    """Predictive PD of peak Achilles tendon force: proportional-derivative action on the
    tendon force's predicted excess over the threshold, clipped to [0, u_max]."""

    author = "tendon-force-nmpc"
    description = ("Predictive proportional-derivative controller of peak Achilles tendon force: "
                   "actuator force from the measured tendon force and its rate")
    license = "Apache-2.0"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=4.0, step_size=0.001)
    # the event log only bounds the log's rate: no model state
    fmu_state_exclude = frozenset({"_events"})
    fmu_state_classes = ("controller.baselines.predictive_pd:PredictivePdController",)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._controller = None
        self._events = {"invalid": RepeatedEvent("samples with a non-finite tendon force")}
        self._time = 0.0
        self._grid: SampleGrid | None = None
        if _IMPORT_ERROR is not None:
            self.fmi_failure = _IMPORT_ERROR
            self.version = None
            return
        self.version = controller.__version__
        PD.declare(self)

    def validate_parameters(self) -> None:
        values = PD.values(self)
        PD.build("settings", values)
        PD.build("gains", values)

    def on_exit_initialization(self) -> None:
        values = PD.values(self)
        self._controller = PredictivePdController(PD.build("gains", values),
                                                  PD.build("settings", values),
                                                  record_solve_times=False)
        self._events["invalid"].reset()
        self._grid = SampleGrid(float(self.sample_time))
        self.actuator_force = 0.0
        self.predicted_tendon_force = 0.0

    def step(self, current_time: float, step_size: float) -> None:
        # GridMismatch: the step is refused
        kind = self._grid.step(current_time, step_size, self.log_warning)
        if kind == StepKind.REMAINDER:
            return   # no sample: the outputs and the controller keep the last sample's values
        force = real_input(self.tendon_force)
        result = self._controller.step([force])
        self._time = current_time
        if result.status == StepStatus.INVALID_INPUT:
            self._events["invalid"].occurred(current_time, lambda: (
                f"non-finite input at t = {current_time:.6g} s (tendon_force = {force!r}): 0 N "
                "is commanded and the rate estimate restarts (solver_status 3, counted in "
                "invalid_inputs)"), self.log_warning)
        self.actuator_force = result.actuator_force
        self.solve_time = result.solve_time
        self.solver_status = float(result.status)
        self.predicted_tendon_force = result.predicted_peak_tendon_force
        self.invalid_inputs = float(self._controller.stats.invalid_inputs)

    def terminate(self) -> None:
        flush_all(self._events.values(), self._time, self.log_warning)
        super().terminate()


__all__ = ["TendonForcePd"]
