"""Our De Groote 2016 reference against OpenSim 4.6's ``DeGrooteFregly2016Muscle``.

Both get the same MTU length and activation samples. OpenSim runs a one-muscle model in a child
process (:func:`cosim.studies.validation.opensim_worker.degroote_job`: prescribed path length through a
natural cubic spline, activation as the control, explicit tendon-compliance mode, fibre damping
0, integrator accuracy 1e-9). Our model runs through :func:`fmu_src.prescribed.simulate_prescribed`
in De Groote's tendon-force form.

Two of our settings differ from OpenSim's on purpose, so the check is made twice:

- ``matched``: fibre damping 1e-6 (OpenSim's explicit mode ignores damping; our implicit solve
  needs d > 0) and a tendon softplus sharpness of 2000 (OpenSim's tendon curve is two-sided;
  ours is one-sided, smoothed by a softplus whose offset at zero force is ln 2 / sharpness F0).
  This isolates curves, pennation, the implicit solve and integration. (The damping term itself
  is pinned to OpenSim's implicit tendon-compliance mode, where OpenSim uses it, in
  tests/test_degroote_damping.py.)
- ``study``: the settings the validation study uses (damping 0.01, sharpness 50).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cosim.studies.validation.metrics import compare
from cosim.studies.validation.mtu_geometry import run_opensim_job
from fmu_src import prescribed
from fmu_src.contraction import ContractionParameters
from fmu_src.muscles import MuscleParameters

MATCHED_DAMPING = 1e-6
MATCHED_SHARPNESS = 2000.0
OPENSIM_ACCURACY = 1e-9
#: RK4 substeps per 10 ms sample for our model (converged to < 1e-8 F0, see the study's check).
SUBSTEPS = 16


@dataclass(frozen=True)
class OpenSimCheck:
    """Tendon forces [N] of OpenSim and of our model (two settings), and their nRMSE [1]."""

    time: np.ndarray
    opensim: np.ndarray
    matched: np.ndarray
    study: np.ndarray
    nrmse_matched: float
    nrmse_study: float


def opensim_degroote_force(muscle: MuscleParameters, time: np.ndarray, mtu_length: np.ndarray,
                           activation: np.ndarray, params: ContractionParameters,
                           accuracy: float = OPENSIM_ACCURACY) -> tuple[np.ndarray, float]:
    """OpenSim ``DeGrooteFregly2016Muscle`` tendon force [N] at ``time`` [s], and its initial
    fibre length [m] (OpenSim's equilibrium includes the initial MTU velocity; ours is static)."""
    out = run_opensim_job("degroote", {
        "time": time, "mtu_length": mtu_length, "activation": activation,
        "muscle": np.array([muscle.max_isometric_force, muscle.optimal_fiber_length,
                            muscle.tendon_slack_length, muscle.pennation_angle,
                            muscle.max_contraction_velocity,
                            params.tendon_strain_at_one_norm_force]),
        "accuracy": accuracy})
    return out["tendon_force"], float(out["norm_fiber_length"][0]) * muscle.optimal_fiber_length


def check_against_opensim(muscle: MuscleParameters, time: np.ndarray, mtu_length: np.ndarray,
                          activation: np.ndarray,
                          params: ContractionParameters | None = None) -> OpenSimCheck:
    """Run both from OpenSim's initial fibre length and compare (nRMSE normalised by OpenSim's
    peak force)."""
    params = params or ContractionParameters()
    opensim, fiber_length0 = opensim_degroote_force(muscle, time, mtu_length, activation, params)
    matched_params = replace(params, degroote_damping=MATCHED_DAMPING,
                             tendon_sharpness=MATCHED_SHARPNESS)
    forces = []
    for p in (matched_params, params):
        try:
            result = prescribed.simulate_prescribed("degroote", muscle, time, mtu_length,
                                                    activation, p, form="force",
                                                    substeps=SUBSTEPS,
                                                    initial_fiber_length=fiber_length0)
        except RuntimeError:
            # the matched settings (almost no damping, a sharp tendon) are stiff at low
            # activation: where the fixed-step RK4 leaves the physical range, the adaptive one
            result = prescribed.simulate_prescribed("degroote", muscle, time, mtu_length,
                                                    activation, p, form="force", method="ivp",
                                                    initial_fiber_length=fiber_length0)
        forces.append(result.tendon_force)
    return OpenSimCheck(time, opensim, forces[0], forces[1],
                        compare(time, forces[0], opensim).nrmse,
                        compare(time, forces[1], opensim).nrmse)
