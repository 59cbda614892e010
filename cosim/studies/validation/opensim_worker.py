"""OpenSim jobs of the validation study, run as a separate process.

Why a process: the ``opensim`` 4.6 wheel ships its own ``libcasadi.so.3.7`` (for Moco), with the
same soname as, but different symbols from, the ``casadi`` wheel the project uses, so whichever is
imported second fails to load. This file therefore imports nothing from the project (only numpy and
opensim) and is started by file path: ``python opensim_worker.py JOB IN.npz OUT.npz``.

Jobs:
- ``lengths``: MTU lengths [m] of named muscles of an .osim model over frames of coordinate values
  (model units: rad, m).
- ``degroote``: OpenSim's ``DeGrooteFregly2016Muscle`` on a prescribed MTU length and activation:
  a one-muscle model whose path runs from the ground to a massless-in-effect block on a slider whose
  coordinate is prescribed by a natural cubic spline (``SimmSpline``) through the L_MT samples; the
  activation is the control (``ignore_activation_dynamics``) from a piecewise-linear function.
  Returns the tendon force [N] at the sample times.
"""

from __future__ import annotations

import sys

import numpy as np


def _osim():
    import opensim

    opensim.Logger.setLevelString("error")  # the gait model's display meshes are absent on purpose
    return opensim


def lengths_job(inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    osim = _osim()
    model = osim.Model(str(inputs["model_path"]))
    state = model.initSystem()
    coordinate_set = model.getCoordinateSet()
    names = [str(n) for n in inputs["coordinate_names"]]
    values = np.asarray(inputs["coordinate_values"], dtype=float)   # (coordinates, frames)
    missing = [n for n in names if not coordinate_set.contains(n)]
    muscles = [str(n) for n in inputs["muscle_names"]]
    missing_muscles = [n for n in muscles if not model.getMuscles().contains(n)]
    if missing or missing_muscles:
        return {"error": np.array(f"not in the model: coordinates {missing}, muscles "
                                  f"{missing_muscles}")}
    coordinates = [coordinate_set.get(n) for n in names]
    handles = [model.getMuscles().get(n) for n in muscles]
    out = np.empty((len(muscles), values.shape[1]))
    for k in range(values.shape[1]):
        for j, coordinate in enumerate(coordinates):
            # gait2392 has no constraints: the knee's coupled translations are joint functions
            coordinate.setValue(state, float(values[j, k]), False)
        model.realizePosition(state)
        for i, muscle in enumerate(handles):
            out[i, k] = muscle.getLength(state)
    rotational = np.array([c.getMotionType() == osim.Coordinate.Rotational for c in coordinates])
    return {"lengths": out, "rotational": rotational}


def motion_types_job(inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    osim = _osim()
    model = osim.Model(str(inputs["model_path"]))
    model.initSystem()
    coordinate_set = model.getCoordinateSet()
    names = [coordinate_set.get(i).getName() for i in range(coordinate_set.getSize())]
    rotational = [coordinate_set.get(i).getMotionType() == osim.Coordinate.Rotational
                  for i in range(coordinate_set.getSize())]
    return {"names": np.array(names), "rotational": np.array(rotational)}


def degroote_job(inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    osim = _osim()
    time = np.asarray(inputs["time"], dtype=float)
    mtu_length = np.asarray(inputs["mtu_length"], dtype=float)
    activation = np.asarray(inputs["activation"], dtype=float)
    f0, l_opt, l_ts, alpha0, v_max, strain = (float(x) for x in inputs["muscle"])
    accuracy = float(inputs["accuracy"])

    model = osim.Model()
    model.setName("one_degroote_muscle")
    model.setGravity(osim.Vec3(0.0, 0.0, 0.0))
    block = osim.Body("block", 1.0, osim.Vec3(0.0), osim.Inertia(1e-3, 1e-3, 1e-3))
    model.addBody(block)
    slider = osim.SliderJoint("slider", model.getGround(), block)
    coordinate = slider.updCoordinate()
    coordinate.setName("mtu_length")
    spline = osim.SimmSpline()
    for t, length in zip(time, mtu_length, strict=True):
        spline.addPoint(float(t), float(length))
    coordinate.setPrescribedFunction(spline)
    coordinate.setDefaultIsPrescribed(True)
    coordinate.setDefaultValue(float(mtu_length[0]))
    model.addJoint(slider)

    muscle = osim.DeGrooteFregly2016Muscle()
    muscle.setName("muscle")
    muscle.set_max_isometric_force(f0)
    muscle.set_optimal_fiber_length(l_opt)
    muscle.set_tendon_slack_length(l_ts)
    muscle.set_pennation_angle_at_optimal(alpha0)
    muscle.set_max_contraction_velocity(v_max)
    muscle.set_tendon_strain_at_one_norm_force(strain)
    muscle.set_fiber_damping(0.0)
    muscle.set_ignore_tendon_compliance(False)
    muscle.set_tendon_compliance_dynamics_mode("explicit")
    muscle.set_ignore_activation_dynamics(True)
    muscle.addNewPathPoint("origin", model.getGround(), osim.Vec3(0.0, 0.0, 0.0))
    muscle.addNewPathPoint("insertion", block, osim.Vec3(0.0, 0.0, 0.0))
    model.addForce(muscle)

    controller = osim.PrescribedController()
    controller.setName("activation")
    controller.addActuator(muscle)
    control = osim.PiecewiseLinearFunction()
    for t, a in zip(time, activation, strict=True):
        control.addPoint(float(t), float(a))
    controller.prescribeControlForActuator("muscle", control)
    model.addController(controller)

    state = model.initSystem()
    model.equilibrateMuscles(state)
    manager = osim.Manager(model)
    manager.setIntegratorAccuracy(accuracy)
    state.setTime(float(time[0]))
    manager.initialize(state)
    force = np.empty(time.size)
    norm_fiber_length = np.empty(time.size)
    for k, t in enumerate(time):
        current = manager.getState() if k == 0 else manager.integrate(float(t))
        model.realizeDynamics(current)
        force[k] = muscle.getTendonForce(current)
        norm_fiber_length[k] = muscle.getNormalizedFiberLength(current)
    return {"tendon_force": force, "norm_fiber_length": norm_fiber_length,
            "initial_tendon_force": np.array(force[0])}


JOBS = {"lengths": lengths_job, "motion_types": motion_types_job, "degroote": degroote_job}


def main(argv: list[str]) -> int:
    job, source, target = argv
    with np.load(source, allow_pickle=False) as data:
        inputs = {k: data[k] for k in data.files}
    try:
        outputs = JOBS[job](inputs)
    except Exception as exc:  # noqa: BLE001 - report any OpenSim failure to the parent as data
        outputs = {"error": np.array(f"{type(exc).__name__}: {exc}")}
    np.savez(target, **outputs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
