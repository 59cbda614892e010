"""A robustness case in Python: the plant library and a fresh NMPC on the one Python closed loop
(:func:`controller.nmpc.simulate_closed_loop`, Gauss-Seidel at 1 ms as the master steps the
FMUs) with the case's fault layers as its hooks."""

from __future__ import annotations

import numpy as np

from controller.configurations import variants
from controller.configurations.robust import EstimatingNmpc
from controller.nmpc import NmpcController, StepResult, simulate_closed_loop
from cosim.studies import figures
from cosim.studies.figures import RunRecord
from cosim.studies.robustness.cases import Case
from cosim.studies.robustness.faults import SAMPLE_TIME, FaultLayers
from fmu_src import hopping


def make_controller(case: Case, deadline: float | None = None,
                    configuration: str = variants.DEFAULT_CONFIGURATION
                    ) -> NmpcController | EstimatingNmpc:
    """The NMPC of ``configuration`` for ``case``: the linearised nominal inner model, the case's
    threshold and actuator limit, its hop frequency as the forecast's prior (rti back-end)."""
    r = case.runtime
    return variants.make_nmpc(configuration, case.controller_model, r.force_threshold,
                              r.actuator_force_max, case.pulses.frequency, solver="rti",
                              deadline=deadline)


def run_case(case: Case, deadline: float | None = None,
             configuration: str = variants.DEFAULT_CONFIGURATION,
             force_sensor: bool = False) -> RunRecord:
    """Simulate ``case`` in Python (plant library + a fresh NMPC of ``configuration`` + fault
    layers), Gauss-Seidel at 1 ms, as the master steps the FMUs. ``deadline``: the NMPC's solve
    budget (None: off); ``force_sensor``: the NMPC also gets the applied force, as the
    controller FMU does from the plant FMU (used by the lag model after a hand-over)."""
    nmpc = make_controller(case, deadline, configuration)
    try:
        return run_loop(case, nmpc, force_sensor)
    finally:
        nmpc.close()


class _Received:
    """Hook after the fault layers: what the controller received at each sample."""

    def __init__(self, samples: int) -> None:
        self.values = np.full((samples, 5), np.nan)

    def to_controller(self, k: int, _t: float, values) -> None:
        self.values[k] = values


def run_loop(case: Case, controller, force_sensor: bool = False) -> RunRecord:
    """``case`` with ``controller`` (any object with the NMPC's ``step``) on the Python closed
    loop, the case's fault layers as its hooks (``force_sensor``: the controller also gets the
    applied force); the record of :func:`cosim.studies.figures`."""
    n = int(round(case.duration / SAMPLE_TIME))
    faults = FaultLayers(case.sensor, case.actuator, case.pulses)
    received = _Received(n + 1)
    results: list[StepResult] = []
    try:
        trajectory = simulate_closed_loop(controller, case.duration, params=case.plant,
                                          excitation=case.pulses, hooks=[faults, received],
                                          force_sensor=force_sensor,
                                          step=SAMPLE_TIME, final_step=False,
                                          step_results=results)
    except FloatingPointError as exc:
        raise FloatingPointError(f"{case.name}: {exc}") from None
    commanded = np.zeros(n + 1)
    status = np.full(n + 1, -1, dtype=int)
    solve_time = np.zeros(n + 1)
    commanded[:n] = [r.actuator_force for r in results]
    status[:n] = [int(r.status) for r in results]
    solve_time[:n] = [r.solve_time for r in results]
    applied = np.zeros(n + 1)
    applied[:n] = trajectory.actuator_force[:n]      # the plant's input: the command through the faults
    s = controller.stats
    stats = {"steps": s.steps, "solves": s.solves, "failures": s.failures,
             "deadline_misses": s.deadline_misses, "invalid_inputs": s.invalid_inputs,
             "fallbacks": s.fallbacks, "held_samples": faults.channel.held_samples,
             "nan_samples": faults.channel.nan_samples}
    return RunRecord(trajectory.time, trajectory.tendon_force, trajectory.excitation, commanded,
                     applied, trajectory.mtu_velocity, case.runtime.force_threshold,
                     case.runtime.actuator_force_max, case.actuator_limit, status=status,
                     solve_time=solve_time, measured=received.values, stats=stats)


def unassisted_peaks(case: Case) -> np.ndarray:
    """Per-hop peaks of the case's plant without assistance [N]."""
    trajectory = hopping.simulate_rk4(case.plant, case.duration, step=SAMPLE_TIME,
                                      excitation=case.pulses)
    return figures.hop_peaks(RunRecord.of_trajectory(trajectory))[0]


__all__ = ["make_controller", "run_case", "run_loop", "unassisted_peaks"]
