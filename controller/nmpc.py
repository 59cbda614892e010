"""The NMPC controller object used by the controller FMU and by Python closed loops.

``NmpcController.step(measurement)`` maps one sample of the measured state
[tendon_force N, mtu_length m, mtu_velocity m/s, activation 1, excitation 1] to the actuator force
[N] for the next sample period, with the solve time, a status and the predicted peak tendon force.

Safety: the returned force is always finite and within [0, u_max]. If the measurement is not
finite, the solver fails, or a real-time solve overruns the deadline, the controller applies the
previous plan shifted by one step (0 N once it is used up or if there is none) and counts the event.
"""

from __future__ import annotations

import ctypes
import gc
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import Any

import numpy as np

from controller import named_configurations
from controller.excitation import ForecastSettings, PeriodicExcitationForecast
from controller.nlp.formulation import (
    Formulation,
    FormulationSettings,
    RuntimeParameters,
)
from controller.nlp.nmpc_core import MAX_DELAY, NmpcCore, Sample
from controller.nlp.solvers import Backend, make_backend
from fmu_src import actuator, hopping, leg
from fmu_src.activation import PulseTrain
from fmu_src.checks import Range
from fmu_src.hopping import Trajectory
from fmu_src.leg import HoppingParameters
from fmu_src.statistics import median_p99_max

#: Largest input delay the controller predicts over [samples].
MAX_INPUT_DELAY_STEPS = 10
#: Samples between a measurement and the moment its command acts on the plant.
INPUT_DELAY_STEPS = Range(0, MAX_INPUT_DELAY_STEPS, low_inclusive=True, integer=True)
#: Force-velocity slopes the NMPC accepts for its inner model [1] (finite, > 0: the linearised
#: model divides by s a f_L + beta).
FORCE_VELOCITY_SLOPES = Range(0.0, 100.0)


class StepStatus(IntEnum):
    """Outcome of one controller step (the FMU's ``solver_status``)."""

    OK = 0              #: a fresh solution was applied
    SOLVER_FAILURE = 1  #: the solver failed or returned non-finite values: previous plan applied
    DEADLINE_MISS = 2   #: the solve took longer than the deadline: previous plan applied
    INVALID_INPUT = 3   #: the measurement was not finite: previous plan applied, no solve


@dataclass(frozen=True)
class StepResult:
    """What one step produced.

    Attributes:
        actuator_force: force to apply over the next sample period [N], finite, in [0, u_max].
        solve_time: wall time of parameter packing, solve and read-out [s] (0 without a solve).
        status: see :class:`StepStatus`.
        predicted_peak_tendon_force: max predicted F_T over the horizon of the plan in use [N].
    """

    actuator_force: float
    solve_time: float
    status: StepStatus
    predicted_peak_tendon_force: float


@dataclass
class ControllerStats:
    """Counters since construction or :meth:`NmpcController.reset`.

    Attributes:
        steps: calls of ``step``.
        solves: solver calls.
        failures: solver failures (non-success or non-finite result).
        deadline_misses: solves slower than the deadline (real-time back-ends only).
        invalid_inputs: steps with a non-finite measurement.
        fallbacks: steps that applied the previous plan (failures + misses + invalid inputs).
        solve_times: wall time of every solve [s].
    """

    steps: int = 0
    solves: int = 0
    failures: int = 0
    deadline_misses: int = 0
    invalid_inputs: int = 0
    fallbacks: int = 0
    solve_times: list[float] = field(default_factory=list)

    def solve_time_summary_us(self) -> dict[str, float]:
        """{"median", "p99", "max"} of the solve times [us] (NaN if there were none)."""
        return median_p99_max(self.solve_times, 1e6)


class NmpcController:
    """Tendon-force NMPC: one formulation, one solver back-end, a plan and its fallback.

    Args:
        settings: structural settings of the NLP (horizon, sample time, integrator steps,
            activation prediction); rebuilding is needed to change them. None: those of
            ``configuration``.
        runtime: threshold, actuator limit, weights, penalties and the inner model's constants
            (:attr:`RuntimeParameters.model`), all NLP parameters or bounds: changeable with
            :meth:`set_runtime`, one compiled solver serves every value. None: those of
            ``configuration`` if ``settings`` is None too, else :class:`RuntimeParameters`'
            defaults (eq. 8's weights).
        solver: back-end name, ``"rti"`` (default) or ``"ipopt"``.
        solver_options: keyword options of the back-end (see :mod:`controller.nlp.solvers`).
        deadline: solve-time budget [s] (default 1 ms); None disables it. It is enforced on
            real-time back-ends only: the ``ipopt`` reference is never cut off, its times are
            only reported.
        record_solve_times: keep every solve time in :attr:`stats` (off for long FMU runs).
        warm_up: run three throw-away solves at construction, so that the first real solve
            does not pay for page faults and cold caches (its numbers are those without).
        configuration: the named configuration
            (:data:`controller.configurations.variants.CONFIGURATIONS`) whose NLP (and run-time
            values) the NMPC takes when ``settings`` is None; default the library's,
            :data:`controller.configurations.variants.DEFAULT_CONFIGURATION` (robust). Why it is
            only the NMPC of ``robust``: its estimators and its switch to the impulse cost wrap
            the NMPC (:func:`controller.configurations.variants.make_nmpc` builds the whole
            configuration), so
            this NMPC is robust's with the estimates at their priors (no offset, the library's
            force-velocity slope) and eq. 8's weights throughout.
        input_delay_steps: samples between the measurement and the moment the command acts on
            the plant. 0 for a Gauss-Seidel master (the command acts at once); 1 for Jacobi
            masters (libcosim, ecos, fmpy.ssp), where the plant applies the previous command
            for one more step. The measured state is then predicted over the delay with the
            inner model and the commands already sent, and the NLP starts from there. The
            inner model's transport delay (``runtime.model.actuator.delay``, whole samples) adds
            to it: the first decision is the first command that can still change the force.

    With the "lag" actuator model (:attr:`FormulationSettings.actuator_model`) the applied force
    is a state: measured if :meth:`step` gets it (an actuator with a force sensor), else predicted
    from the commands sent through the inner model's lag.
    """

    def __init__(self, settings: FormulationSettings | None = None,
                 runtime: RuntimeParameters | None = None, solver: str = "rti",
                 solver_options: dict | None = None, deadline: float | None = 1e-3,
                 record_solve_times: bool = True, warm_up: bool = True,
                 input_delay_steps: int = 0, configuration: str | None = None) -> None:
        if settings is None:
            settings, runtime = _configuration_nlp(configuration, runtime)
        elif configuration is not None:
            raise ValueError(f"configuration = {configuration!r} with settings: give one of the "
                             "two (the settings are the NLP's structure)")
        self.input_delay_steps = int(INPUT_DELAY_STEPS.check("input_delay_steps",
                                                             input_delay_steps))
        #: the keyword options it was built with (solver, solver_options, deadline, ...): a
        #: controller that takes over from it (the robust NMPC's hand-over) is built with them
        self.options: dict[str, Any] = {
            "solver": solver, "solver_options": dict(solver_options or {}), "deadline": deadline,
            "record_solve_times": record_solve_times, "warm_up": warm_up,
            "input_delay_steps": self.input_delay_steps}
        self.formulation = Formulation(settings)
        self.settings = self.formulation.settings
        # the command rules and what they keep (plan, previous command, commands in flight, the
        # lag model's applied force, contact limit, counters): the C core both FMUs run
        self._core = NmpcCore(self.settings.horizon_steps)
        self._solve_times: list[float] = []
        self._slope: float | None = None   # the estimated force-velocity slope (None: the model's)
        s = self.formulation.settings
        self._forecast: PeriodicExcitationForecast | None = None   # "periodic" (set_runtime)
        self._forecast_period = 0.0
        self._forecast_means = np.zeros(0)   # the last forecast the C step read [1]
        self._forecast_settings = ForecastSettings()   # the metronome forecast until told
        # samples per shooting interval (coarse ones in whole samples, for the forecast)
        self._interval_samples = [max(1, round(h / s.sample_time)) for h in s.interval_lengths]
        self.runtime = RuntimeParameters()
        self.formulation.check_model(self.runtime.model if runtime is None else runtime.model)
        self.backend: Backend = make_backend(solver, self.formulation, **(solver_options or {}))
        self.deadline = deadline
        self._measurement = np.zeros(5)
        try:
            # the sample's logic in C: the cold start's rollout and the delay's one-interval
            # step compiled, the solve the back-end's entry point (or a call back into it)
            self._problem = self.backend.core_problem
            self.set_runtime(runtime or self.runtime)
        except ValueError:
            self.backend.close()   # weights the back-end refuses: nothing stays checked out
            raise
        self._sample = Sample(measurement=self._measurement.ctypes.data)
        self._core_step = self._core.step_call()
        self._sample_address = ctypes.addressof(self._sample)
        self.record_solve_times = record_solve_times
        #: offset d [N/s] on the inner model's dF_T/dt for the next solves (an estimator's output,
        #: :mod:`controller.estimation`); used where ``settings.force_rate_offset`` is on
        self.force_rate_offset = 0.0
        if warm_up:
            self._warm_up()

    @property
    def model(self) -> HoppingParameters:
        """The inner model in use (``runtime.model``)."""
        return self.runtime.model

    @property
    def force_velocity_slope(self) -> float:
        """The inner model's force-velocity slope s = df_V/dv [1] the next solves use: the model's,
        or an estimate set here (structures with ``force_velocity_slope_parameter`` only)."""
        return self.model.contraction.force_velocity_slope if self._slope is None else self._slope

    @force_velocity_slope.setter
    def force_velocity_slope(self, value: float | None) -> None:
        if not self.settings.force_velocity_slope_parameter:
            raise ValueError("force_velocity_slope_parameter = False in the NMPC's settings "
                             "(allowed: True, the slope is then an NLP parameter)")
        if value is not None:
            value = float(FORCE_VELOCITY_SLOPES.check("force_velocity_slope", value))
        self._slope = value
        self._model_vector = self._with_slope(self._base_model_vector)

    @property
    def estimated_force_velocity_slope(self) -> float | None:
        """The force-velocity slope [1] set by an estimator (None: the inner model's own)."""
        return self._slope

    @property
    def model_vector(self) -> np.ndarray:
        """The inner model's constants as the NLP takes them (the estimated slope included):
        the array in use, replaced (never changed in place) when the model or the slope changes,
        so that a caller may cache by identity. Read only."""
        return self._model_vector

    @property
    def stats(self) -> ControllerStats:
        """The counters since construction or :meth:`reset` (the C core's, read now) and the
        solve times (the list itself: it grows with later solves)."""
        st = self._core.state
        return ControllerStats(st.steps, st.solves, st.failures, st.deadline_misses,
                               st.invalid_inputs, st.fallbacks, self._solve_times)

    @property
    def previous_force(self) -> float:
        """The last command sent [N] (0 after :meth:`reset`)."""
        return self._core.state.previous_force

    @property
    def acting_force(self) -> float:
        """The command that acts on the plant over the sample of the last step [N] (the command
        itself, or with a delay the one sent that many samples earlier)."""
        return self._core.state.acting_force

    @property
    def applied_at_sample_start(self) -> float:
        """The applied force at the start of the last step's sample [N] (measured or predicted;
        the "lag" actuator model's state, else 0)."""
        return self._core.state.applied_at_sample_start

    @property
    def predicted_applied_force(self) -> float:
        """The applied force expected at the next sample's start [N]: the "lag" actuator
        model's prediction from the commands that acted (or the force sensor's last value);
        0 without the lag model."""
        return self._core.state.applied

    def continue_from(self, sent: Sequence[float], applied_force: float) -> None:
        """Take over from another controller of the same plant: ``sent`` are the commands sent
        so far, oldest first [N] (at least :attr:`delay_steps` of them and one), and
        ``applied_force`` the force the actuator applies now [N]. The newest ``delay_steps``
        become the commands in flight, the newest the previous command (the increment cost's
        reference), ``applied_force`` the lag model's state."""
        self._core.continue_from([float(f) for f in sent], applied_force)

    def _with_slope(self, vector: np.ndarray) -> np.ndarray:
        """The model vector with the estimated slope (a new array: users cache by identity)."""
        if self._slope is not None:
            vector = vector.copy()
            vector[-1] = self._slope
        return vector

    def _warm_up(self) -> None:
        """Solve at the run-time model's passive standing state, then forget it all: the pages
        and caches are warm, the numbers untouched (the first real solve is a cold start, as
        in the native controller FMU, which has no such warm-up: a warm start from this iterate
        would make the two FMUs' commands differ from the first sample on)."""
        standing = leg.standing_state(self.model)
        measurement = np.append(leg.fiber_state_to_force_state(standing, self.model), 0.0)
        for _ in range(3):
            self.step(measurement)
        self.reset()

    # ---------------------------------------------------------------------------------------------
    def set_runtime(self, runtime: RuntimeParameters) -> None:
        """Change threshold, actuator limit, weights, penalties or the inner model (no rebuild).
        A new model makes the next solve a cold start (the last iterate belongs to the old one).
        Raises ValueError for weights the back-end refuses (the condensed QP solver needs a
        strictly convex QP, :func:`controller.nlp.condensing.convexity_problem`)."""
        if not isinstance(runtime, RuntimeParameters):
            raise ValueError(f"runtime = {runtime!r} (allowed: a RuntimeParameters)")
        self.formulation.check_model(runtime.model)
        # the condensed QP solver needs a strictly convex QP: it refuses weights that are not
        self.backend.check_runtime(runtime.weight_u, runtime.weight_du,
                                   runtime.slack_weight_quadratic)
        delay = self.input_delay_steps + runtime.model.actuator.delay_steps(self.settings.sample_time)
        if delay > MAX_DELAY:
            raise ValueError(f"input_delay_steps + actuator_delay = {delay} samples (allowed: at "
                             f"most {MAX_DELAY} samples of {self.settings.sample_time} s)")
        if runtime.model != self.runtime.model:
            self.backend.forget()
        self.runtime = runtime
        self._base_model_vector = self.formulation.model_vector(runtime.model)
        self._model_vector = self._with_slope(self._base_model_vector)
        decay = actuator.lag_decay(runtime.model.actuator.time_constant,
                                   self.settings.sample_time)
        self.backend.set_actuator_force_max(runtime.actuator_force_max)
        # refuses a limit the structure has no rows for, by name
        self.backend.set_actuator_force_rate_limit(runtime.actuator_force_rate_limit)
        # the largest change from one command to the next [N] (inf: no rate limit)
        max_command_change = (runtime.actuator_force_rate_limit * self.settings.sample_time
                              if runtime.actuator_force_rate_limit > 0.0 else math.inf)
        # no contact gate: no contact limit; another delay: the queue restarts with zeros
        self._core.configure(runtime.actuator_force_max, max_command_change, decay,
                             runtime.contact_force, delay, self.formulation.lag)
        # p's entries that change only with the run-time values (the C packs the others)
        self.formulation.parameter_vector(np.zeros(5), 0.0, runtime, out=self.backend.p)
        if self.formulation.periodic and (self._forecast is None or runtime.expected_excitation_period
                                          != self._forecast_period):
            self._new_forecast(runtime.expected_excitation_period)

    def _new_forecast(self, expected_period: float) -> None:
        self._forecast = PeriodicExcitationForecast(
            self.settings.sample_time, expected_period=expected_period,
            settings=self._forecast_settings)
        self._forecast_period = expected_period

    @property
    def excitation_forecast_settings(self) -> ForecastSettings:
        """How the "periodic" prediction's forecast treats hop-to-hop variability
        (:class:`controller.excitation.ForecastSettings`; default the metronome forecast)."""
        return self._forecast_settings

    @excitation_forecast_settings.setter
    def excitation_forecast_settings(self, settings: ForecastSettings) -> None:
        """A new forecast with ``settings`` (its history starts empty: set it before a run)."""
        if not isinstance(settings, ForecastSettings):
            raise ValueError(f"excitation_forecast_settings = {settings!r} (allowed: a "
                             "ForecastSettings)")
        self._forecast_settings = settings
        if self._forecast is not None:
            self._new_forecast(self._forecast_period)

    @property
    def delay_steps(self) -> int:
        """Samples between a command and its action: input_delay_steps plus the inner model's
        actuator delay."""
        return self._core.state.n_pending

    def update_runtime(self, **changes: float) -> None:
        """:meth:`set_runtime` with some fields of the current values changed (validated)."""
        self.set_runtime(replace(self.runtime, **changes))

    def reset(self, keep_warm_start: bool = False) -> None:
        """Forget the plan, the previous force, the statistics and (unless ``keep_warm_start``)
        the solver's last iterate."""
        if not keep_warm_start:
            self.backend.forget()
        self._core.reset()
        if self._forecast is not None:
            self._forecast.reset()
        self._solve_times = []

    def close(self) -> None:
        """Release the solver."""
        self.backend.close()

    def step(self, measurement: Sequence[float] | np.ndarray,
             applied_force: float | None = None) -> StepResult:
        """One sample: measurement [F_T N, L_MT m, V_MT m/s, a 1, e 1] -> actuator force [N].

        ``applied_force``: the force the actuator applies now [N], from a force sensor (used by
        the "lag" actuator model; a non-finite value is ignored: the prediction stands in)."""
        core = self._core
        st = core.state
        st.steps += 1
        if (applied_force is not None and self.formulation.lag and isinstance(applied_force, float | int)
                and math.isfinite(applied_force)):
            st.applied = float(applied_force)
        m = self._measurement
        try:
            m[:] = measurement
        except (TypeError, ValueError):
            m[:] = np.nan
        self.observe_excitation(m[4])
        backend = self.backend
        sample = self._sample
        if self._forecast is not None:   # the delay's samples, then the shooting intervals
            # kept referenced here: the C reads it through the pointer
            self._forecast_means = self._forecast.interval_means(
                0, [1] * st.n_pending + self._interval_samples)
            sample.forecast = self._forecast_means.ctypes.data
        sample.force_rate_offset = self.force_rate_offset
        sample.force_velocity_slope = self.force_velocity_slope
        deadline = self.deadline
        sample.deadline = deadline if deadline is not None and backend.real_time else math.inf
        sample.has_solution = backend.has_solution
        # the back-end's compiled solve, or a call back into it (ipopt, a watched solve)
        problem = (self._problem.direct_address if backend.direct_solve()
                   else self._problem.calling_back_address)
        gc_enabled = gc.isenabled()
        gc.disable()   # no collector pause inside the timed region (cheap flag, restored below)
        try:
            force = self._core_step(problem, self._sample_address)
        finally:
            if gc_enabled:
                gc.enable()
        backend.has_solution = bool(sample.has_solution)
        self._problem.raise_error()
        status = StepStatus(sample.status)
        solve_time = sample.solve_time
        if status != StepStatus.INVALID_INPUT and self.record_solve_times:
            self._solve_times.append(solve_time)
        return StepResult(force, solve_time, status, st.peak)

    def send(self, force: float, peak: float = 0.0) -> StepResult:
        """A sample whose command [N] was decided elsewhere (the robust NMPC's actuator probe
        while standing, :mod:`controller.estimation.actuator_identification`): no solve, but the same
        clipping and bookkeeping as a step (previous force, commands in flight, the applied
        force), so that the next solve knows what was sent. ``peak``: the predicted peak to
        report [N]."""
        force = self._core.send(float(force), float(peak))
        return StepResult(force, 0.0, StepStatus.OK, self._core.state.peak)

    def observe_excitation(self, excitation: float) -> None:
        """Record a measured excitation [1] in the periodic forecast (if the structure has one)
        without solving: :meth:`step` does it, and a controller kept in reserve (the robust
        NMPC's actuator-aware one, :mod:`controller.estimation.actuator_identification`) is fed so, so that
        its forecast knows the hop pattern when it takes over."""
        if self._forecast is not None:
            e = float(excitation)
            self._forecast.record(min(max(e, 0.0), 1.0) if math.isfinite(e) else e)

    def snapshot(self) -> dict:
        """Copies of everything that evolves from step to step (the C core's state: plan,
        commands in flight, applied force, counters; the warm start, the forecast), for FMU
        get/set state; see :meth:`restore`. ``pending`` and ``applied`` repeat the core's
        commands in flight and applied force for readers (restore takes the core's)."""
        b = self.backend
        core = self._core
        return {"core": core.snapshot(), "pending": [float(u) for u in core.pending],
                "applied": core.state.applied, "slope": self._slope,
                "forecast": None if self._forecast is None else self._forecast.snapshot(),
                "x": b.x.copy(), "lam_x": b.lam_x.copy(), "lam_g": b.lam_g.copy(),
                "has_solution": b.has_solution, "runtime": self.runtime,
                "solve_times": list(self._solve_times)}

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot` of a controller with the same settings."""
        b = self.backend
        self.set_runtime(state["runtime"])   # first: a model change would drop the warm start
        self._core.restore(state["core"])    # checked in C; refused: the current one stays
        if state.get("slope") is not None or self._slope is not None:
            self.force_velocity_slope = state.get("slope")
        if self._forecast is not None and state.get("forecast") is not None:
            self._forecast.restore(state["forecast"])
        b.x[:] = state["x"]      # in place: the compiled solver points at these buffers
        b.lam_x[:] = state["lam_x"]
        b.lam_g[:] = state["lam_g"]
        b.has_solution = bool(state["has_solution"])
        self._solve_times = list(state["solve_times"])

    def plan(self) -> tuple[np.ndarray, np.ndarray]:
        """(planned actuator forces [N], predicted tendon forces at nodes 1..N [N]) of the plan in
        use, both shifted to the current step (copies)."""
        core = self._core
        age = min(core.state.plan_age, self.settings.horizon_steps)
        return core.plan[age:].copy(), core.plan_force[age:].copy()


def _configuration_nlp(configuration: str | None, runtime: RuntimeParameters | None
                       ) -> tuple[FormulationSettings, RuntimeParameters]:
    """The NLP settings of ``configuration`` (None: the library's default) for the inner model
    of ``runtime``, and ``runtime`` (None: the configuration's run-time values)."""
    configuration = configuration or named_configurations.DEFAULT_CONFIGURATION
    model = runtime.model if runtime is not None else HoppingParameters()
    settings = named_configurations.settings_for(configuration, model)
    return settings, runtime or named_configurations.runtime_for(configuration, model)


def simulate_closed_loop(controller: Any, duration: float,
                         params: HoppingParameters | None = None,
                         excitation: PulseTrain | None = None, *, hooks: Sequence[Any] = (),
                         force_sensor: bool = False, state_feedback: bool = False,
                         step: float | None = None, final_step: bool = True,
                         step_results: list[StepResult] | None = None) -> Trajectory:
    """The Python closed loop of every library-level study: the plant library's hopping leg
    (:func:`fmu_src.hopping.simulate_rk4`, 1 ms steps) with ``controller`` commanding the
    actuator (None: unassisted), no FMUs, Gauss-Seidel as the master steps the FMUs.

    At each step start the plant state is turned into the measurement (tendon force from the
    fibre-length state, MTU length and velocity, activation, the excitation applied over the
    step, in :data:`controller.nlp.formulation.MEASUREMENT_NAMES` order); the controller's force is
    applied over the step.

    Args:
        controller: ``step(measurement[, applied_force]) -> StepResult`` (the NMPC, its
            estimating wrapper, the predictive PD), or with ``state_feedback``
            ``step_state(state, t) -> StepResult`` (the oracle: the plant's own state).
        params: the plant (default: the controller's inner model).
        hooks: objects with any of the master's hook methods (:meth:`cosim.master.
            CoSimulation.run`): ``to_controller(k, t, values)`` edits the measurement list in
            place before the controller sees it (sensor faults), ``to_plant(k, t, values)`` the
            list ``[actuator_force]`` the plant receives (actuator faults).
        force_sensor: the controller also gets the force the actuator applied at the sample [N].
        step: the sample time [s] (default: the controller's ``settings.sample_time``).
        final_step: the controller also steps at the last sample (its command is recorded, never
            applied); False: the last command is held there without a step (hooks included),
            as in the master's last row.
        step_results: if given, every step's :class:`StepResult` is appended (the controller's
            own command, before the ``to_plant`` hooks).

    Returns the trajectory; its ``actuator_force`` is what the plant received.
    """
    params = params or (controller.model if controller else HoppingParameters())
    excitation = excitation or PulseTrain()
    if controller is None:
        return hopping.simulate_rk4(params, duration, excitation=excitation)
    step = controller.settings.sample_time if step is None else step
    last = int(round(duration / step))
    to_controller = [h for h in hooks if hasattr(h, "to_controller")]
    to_plant = [h for h in hooks if hasattr(h, "to_plant")]
    command = [0.0]                       # the plant's input
    sample = [0]

    def actuator(t: float, x: np.ndarray, applied: float) -> float:
        k = sample[0]
        sample[0] += 1
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"the plant state became non-finite at t = {t:.3f} s")
        if k == last and not final_step:
            return command[0]
        values = [*leg.fiber_state_to_force_state(x, params), excitation(t)]
        for hook in to_controller:
            hook.to_controller(k, t, values)
        if state_feedback:
            result = controller.step_state(x, t)
        elif force_sensor:
            result = controller.step(np.asarray(values, dtype=float), applied)
        else:
            result = controller.step(np.asarray(values, dtype=float))
        if step_results is not None:
            step_results.append(result)
        command[0] = result.actuator_force
        for hook in to_plant:
            hook.to_plant(k, t, command)
        return command[0]

    return hopping.simulate_rk4(params, duration, step=step, excitation=excitation,
                                actuator=actuator, sense_applied_force=True)
