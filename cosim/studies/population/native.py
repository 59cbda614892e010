"""The population's native column: the native controller FMU stepped in the population's Python
closed loop, beside the library controller it is the twin of.

The population runs its controllers at library level (:func:`controller.nmpc.
simulate_closed_loop`, the plant library's RK4). Its native column "robust_native" runs the
native controller FMU (``TendonForceNmpcNative.fmu``) in that same loop, as a controller object
(:class:`FmuController`: each step sets the five measurements, ``fmi2DoStep`` over the sample,
reads the command), with the start values the population's robust NMPC is built from
(:func:`start_values`) and ``configuration`` the first of
:data:`cosim.studies.cases.native.NATIVE_CONFIGURATIONS`. The plant and the noise are the
same, so the two runs differ only by the controller FMU. A start value the FMU refuses at
initialisation raises :class:`NotServed` with the line it logged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.fmu.parameters import CONTROLLER as CONTROLLER_TABLE
from controller.nlp.formulation import MEASUREMENT_NAMES
from controller.nmpc import StepResult, StepStatus
from cosim.master import CONTROLLER, MasterError
from cosim.master.fmu import FmuComponent, LogRecord, RealPort
from cosim.master.system import read_component, typed_value
from cosim.studies.population.subjects import Subject

#: The FMU's outputs a step reads (the command first).
_OUTPUTS = ("actuator_force", "solve_time", "solver_status", "predicted_peak_tendon_force",
            "solver_failures", "invalid_inputs")


class NotServed(MasterError):
    """The native controller FMU refused its start values at initialisation (the message ends
    with its log line: the variable, its value, the allowed range)."""


def start_values(subject: Subject, threshold: float, actuator_force_max: float,
                 configuration: str) -> dict[str, Any]:
    """The controller FMU's start values of the population's robust NMPC on ``subject``
    (:func:`cosim.studies.population.run.robust_controller` builds from the same ones: the told
    model, threshold [N], limit [N], the hop frequency [Hz], no solve deadline) and its
    ``configuration``."""
    return {**CONTROLLER_TABLE.values_of(model=subject.told_model),
            "force_threshold": threshold, "actuator_force_max": actuator_force_max,
            "hop_frequency": subject.hop_frequency, "solve_deadline": 0.0,
            "configuration": configuration}


@dataclass
class FmuStats:
    """The counters :func:`cosim.studies.population.run.closed_loop` reads of a controller."""

    steps: int = 0
    solves: int = 0
    failures: int = 0
    invalid_inputs: int = 0
    fallbacks: int = 0


class FmuController:
    """A controller FMU as a library controller: ``step(measurement) -> StepResult`` at the
    sample time ``step`` [s] (Gauss-Seidel as the master: the measurement of t_k in, doStep over
    [t_k, t_k + step], the command out). The optional input ``applied_actuator_force`` stays
    unconnected, as the library controller gets no force sensor in this loop."""

    def __init__(self, fmu: Path, values: Mapping[str, Any], step: float) -> None:
        component, _ = read_component(fmu, CONTROLLER)
        declared = component.variables
        component.start_values = {name: typed_value(declared[name].type, value, name)
                                  for name, value in values.items() if name in declared}
        self.step_time = float(step)
        self.log: list[LogRecord] = []
        self.fmu = FmuComponent(component, self.log)
        try:
            self.fmu.initialise(component.start_values)
            self.fmu.enter_initialisation()
            self.fmu.exit_initialisation()
        except MasterError as exc:
            self.close()
            raise NotServed(str(exc)) from None
        except BaseException:
            self.close()
            raise
        self.inputs = RealPort(self.fmu, list(MEASUREMENT_NAMES))
        self.outputs = RealPort(self.fmu, list(_OUTPUTS))
        self.stats = FmuStats()

    def step(self, measurement: np.ndarray) -> StepResult:
        """One sample: ``measurement`` in :data:`MEASUREMENT_NAMES` order -> the command [N]."""
        self.inputs.values[:] = [float(v) for v in measurement]
        k = self.stats.steps
        self.fmu.call("setReal", self.inputs.put)
        self.fmu.call("doStep", self.inputs.do_step, k * self.step_time, self.step_time)
        force, solve_time, status, peak, failures, invalid = self.fmu.call("getReal",
                                                                           self.outputs.get)
        s = self.stats
        s.steps += 1
        s.solves += solve_time > 0.0
        s.fallbacks += status > 0
        s.failures, s.invalid_inputs = int(failures), int(invalid)
        return StepResult(float(force), float(solve_time), StepStatus(int(status)), float(peak))

    def close(self) -> None:
        """Free the FMU instance."""
        self.fmu.free()


__all__ = ["FmuController", "FmuStats", "NotServed", "start_values"]
