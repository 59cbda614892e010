"""A robustness case through the FMUs and the master, the same fault layers as master hooks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.configurations import variants
from controller.fmu.parameters import CONTROLLER as CONTROLLER_TABLE
from controller.nlp.formulation import MEASUREMENT_NAMES
from cosim.master import CONTROLLER, PLANT, CoSimulation, describe_system
from cosim.studies.figures import RunRecord
from cosim.studies.robustness.cases import Case
from cosim.studies.robustness.faults import SAMPLE_TIME, Actuator, FaultLayers
from fmu_src.fmi.parameters import PLANT as PLANT_TABLE


def faulty_cosimulation(case: Case, plant_fmu: Path, controller_fmu: Path,
                        deadline: float = 0.0,
                        configuration: str = variants.DEFAULT_CONFIGURATION
                        ) -> tuple[CoSimulation, FaultLayers]:
    """A :class:`cosim.master.CoSimulation` of ``case`` through the FMUs and its fault layers.

    Start values are set per FMU (the plant gets the case's plant, the controller its nominal
    inner model), so nothing is copied from plant to controller (``copy_shared=False``).
    ``deadline``: the controller's ``solve_deadline`` (0: none, reproducible).
    """
    plant_values, controller_values = fmu_start_values(case, deadline, configuration)
    system = describe_system(plant_fmu, controller_fmu, step=SAMPLE_TIME, copy_shared=False,
                             component_parameters={PLANT: plant_values,
                                                   CONTROLLER: controller_values})
    cosim = CoSimulation(system)
    return cosim, FaultLayers(case.sensor, case.actuator, case.pulses, system.to_controller,
                              system.to_plant)


def fmu_start_values(case: Case, deadline: float = 0.0,
                     configuration: str = variants.DEFAULT_CONFIGURATION
                     ) -> tuple[dict[str, object], dict[str, object]]:
    """(plant start values, controller start values) of ``case``: every parameter that the
    case's plant holds; for the controller what :func:`~cosim.studies.robustness.loop.make_controller`
    tells the NMPC (its inner model, threshold, limit and hop frequency) and nothing more: a value
    set overrides the configuration's (a cost weight set, robust's switch to the impulse cost)."""
    plant = PLANT_TABLE.values_of(model=case.plant, pulses=case.pulses)
    controller = {**CONTROLLER_TABLE.values_of(model=case.controller_model),
                  "force_threshold": case.runtime.force_threshold,
                  "actuator_force_max": case.runtime.actuator_force_max,
                  "hop_frequency": case.pulses.frequency,
                  "solve_deadline": deadline, "configuration": configuration}
    return plant, controller


def run_fmu_case(case: Case, plant_fmu: Path, controller_fmu: Path,
                 configuration: str = variants.DEFAULT_CONFIGURATION) -> RunRecord:
    """``case`` through the FMUs and the master (deadline off); the record as :func:`run_case`'s
    (the applied force is the plant's input: the command through the actuator layer)."""
    cosim, faults = faulty_cosimulation(case, plant_fmu, controller_fmu,
                                        configuration=configuration)
    with cosim:
        cols = cosim.run(case.duration, hooks=[faults]).columns
    commanded = cols["actuator_force"].copy()
    commanded[-1] = 0.0
    # the applied force is a deterministic function of the commands: replay the actuator layer
    replay = Actuator(case.actuator)
    applied_trace = [replay(u) for u in commanded[:-1]] + [0.0]
    status = cols["solver_status"].astype(int)
    status[-1] = -1
    measured = np.column_stack([cols[n] for n in MEASUREMENT_NAMES])
    stats = {"steps": len(commanded) - 1,
             "failures": int(cols["solver_failures"][-1]),
             "deadline_misses": int(cols["deadline_misses"][-1]),
             "invalid_inputs": int(cols["invalid_inputs"][-1]),
             "fallbacks": int(np.count_nonzero(status[:-1] > 0))}
    return RunRecord(cols["time"], cols["tendon_force"], cols["excitation"], commanded,
                     np.asarray(applied_trace), cols["mtu_velocity"], case.runtime.force_threshold,
                     case.runtime.actuator_force_max, case.actuator_limit, status=status,
                     solve_time=cols["solve_time"], measured=measured, stats=stats)


__all__ = ["faulty_cosimulation", "fmu_start_values", "run_fmu_case"]
