"""De Groote fibre damping vs OpenSim 4.6's ``DeGrooteFregly2016Muscle`` with ``fiber_damping``.

The trajectory check (tests/test_validation.py) runs OpenSim in its explicit tendon-compliance
mode, which ignores fibre damping, so there only damping 1e-6 is compared. Here OpenSim is in its
implicit mode, where the damping force d v F0 enters the fibre force: for De Groote's state
(activation, normalised tendon force, MTU length and velocity) our model gives the tendon force
rate, and OpenSim's ``calcEquilibriumResidual`` (normalised tendon force minus fibre force along
the tendon / F0, with the fibre velocity that this rate implies) must then be zero.
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from fmu_src import geometry, reference
from fmu_src.contraction import ContractionParameters
from fmu_src.muscles import muscle

# OpenSim 4.6 bundles its own libcasadi 3.7, which clashes with casadi 3.8 in one process, so the
# oracle runs in a subprocess that imports only opensim.
_OPENSIM_SCRIPT = r"""
import json, sys
import opensim
opensim.Logger.setLevelString("error")
x = json.load(sys.stdin)
f0, l_opt, l_ts, alpha0, v_max, strain = x["muscle"]
residuals = {}
for damping in x["damping"]:
    m = opensim.DeGrooteFregly2016Muscle()
    m.set_max_isometric_force(f0)
    m.set_optimal_fiber_length(l_opt)
    m.set_tendon_slack_length(l_ts)
    m.set_pennation_angle_at_optimal(alpha0)
    m.set_max_contraction_velocity(v_max)
    m.set_tendon_strain_at_one_norm_force(strain)
    m.set_fiber_damping(damping)
    m.set_ignore_tendon_compliance(False)
    m.set_tendon_compliance_dynamics_mode("implicit")
    m.finalizeFromProperties()
    # (L_MT [m], V_MT [m/s], activation, F_T/F0, d(F_T/F0)/dt [1/s]) -> normalised residual
    residuals[repr(damping)] = [m.calcEquilibriumResidual(*s) for s in x["states"]]
json.dump({"version": opensim.__version__, "residual": residuals}, sys.stdout)
"""

MUSCLE = muscle("SOL")
DAMPINGS = (0.01, 0.1)
#: Our one-sided tendon is a softplus of OpenSim's curve; at 2000 and F_T/F0 >= 0.3 they differ
#: by ln(1 + e^-600) / 2000, nothing, so the damping term is what the residual measures.
SHARPNESS = 2000.0
ACTIVATIONS = (0.05, 0.5, 1.0)
NORM_TENDON_FORCES = (0.3, 0.9, 1.6)
NORM_FIBER_LENGTHS = (0.7, 1.0, 1.3)
MTU_VELOCITIES = (-0.3, 0.0, 0.25)   # m/s
#: |residual| [1] allowed: both are exact solves of the same equation (measured: at most 1.2e-11,
#: rounding at the fastest states, |d(F_T/F0)/dt| up to 3e4 1/s).
TOLERANCE = 1e-9


def _params(damping: float) -> ContractionParameters:
    return ContractionParameters(degroote_damping=damping, tendon_sharpness=SHARPNESS)


def _mtu_length(norm_tendon_force: float, norm_fiber_length: float,
                params: ContractionParameters) -> float:
    """MTU length [m] whose fibre has the given normalised length at the given tendon force."""
    tendon = float(geometry.tendon_length_from_force(
        norm_tendon_force * MUSCLE.max_isometric_force, MUSCLE,
        params.tendon_strain_at_one_norm_force, params.tendon_sharpness))
    thickness = MUSCLE.optimal_fiber_length * math.sin(MUSCLE.pennation_angle)
    fiber = norm_fiber_length * MUSCLE.optimal_fiber_length
    return tendon + math.sqrt(fiber * fiber - thickness * thickness)


def _states(damping: float) -> list[list[float]]:
    """De Groote states with our model's tendon force rate at each (OpenSim's argument order)."""
    params = _params(damping)
    states = []
    for a, force, length, velocity in itertools.product(ACTIVATIONS, NORM_TENDON_FORCES,
                                                        NORM_FIBER_LENGTHS, MTU_VELOCITIES):
        mtu_length = _mtu_length(force, length, params)
        rate = float(reference.degroote_norm_tendon_force_rate(a, force, mtu_length, velocity,
                                                                MUSCLE, params))
        states.append([mtu_length, velocity, a, force, rate])
    return states


def _opensim_residuals(states: list[list[float]], dampings: tuple[float, ...]) -> dict:
    if importlib.util.find_spec("opensim") is None:
        pytest.skip("opensim is not installed (pip install .[test])")
    inputs = {"muscle": [MUSCLE.max_isometric_force, MUSCLE.optimal_fiber_length,
                         MUSCLE.tendon_slack_length, MUSCLE.pennation_angle,
                         MUSCLE.max_contraction_velocity,
                         _params(dampings[0]).tendon_strain_at_one_norm_force],
              "damping": list(dampings), "states": states}
    run = subprocess.run([sys.executable, "-c", _OPENSIM_SCRIPT], check=True, capture_output=True,
                         text=True, input=json.dumps(inputs), timeout=120)
    out = json.loads(run.stdout)
    assert out["version"].startswith("4.6")
    return {float(k): np.asarray(v) for k, v in out["residual"].items()}


@pytest.mark.parametrize("damping", DAMPINGS)
def test_degroote_damping_equals_opensim_implicit_fiber_damping(damping):
    states = _states(damping)
    residuals = _opensim_residuals(states, (damping, 0.0))
    # the damping force carries weight at these states: without it OpenSim's residual is far off
    # (measured median 0.10 at d = 0.01, 0.21 at d = 0.1)
    assert np.median(np.abs(residuals[0.0])) > 1e-2
    assert np.max(np.abs(residuals[damping])) < TOLERANCE
