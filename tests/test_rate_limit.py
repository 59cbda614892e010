"""A told actuator force rate limit (issue 26, item 2, the controllers' side): the NLP bounds every
command change |u_k - u_{k-1}| <= R T (the first against the last command sent) with every
back-end, the NMPC keeps it on every path (solve, fallback, the robust configuration's probe and
hand-over), the predictive PD clamps its change the same way, so that a plant with the same limit
never reaches its limiter; bad values are refused by name; the FMUs take the parameter."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from controller.baselines.predictive_pd import PdSettings, PredictivePdController
from controller.configurations import variants
from controller.nlp.formulation import Formulation, FormulationSettings, RuntimeParameters
from controller.nmpc import NmpcController, simulate_closed_loop
from cosim.defaults import CONTROLLER_FMU, PD_FMU
from fmu_src import hopping
from fmu_src.activation import PulseTrain
from fmu_src.leg import HoppingParameters
from tests.fmu_stepping import SteppedFmu

RATE_LIMIT = 20_000.0          # N/s: a series-elastic actuator's slew (20 N per 1 ms sample)
SAMPLE_TIME = 1e-3
LIMIT = RATE_LIMIT * SAMPLE_TIME
THRESHOLD = 1500.0


class RateLimitedActuator:
    """``to_plant`` hook: the plant's applied force follows the command at most R T_s per
    sample; records how far the command ever was from what the plant applied (0: the limiter
    never acted)."""

    def __init__(self, rate_limit: float, step: float = SAMPLE_TIME) -> None:
        self.change = rate_limit * step
        self.force = 0.0
        self.clipped = 0.0

    def to_plant(self, _k: int, _t: float, values) -> None:
        command = values[0]
        self.force = min(max(command, self.force - self.change), self.force + self.change)
        self.clipped = max(self.clipped, abs(command - self.force))
        values[0] = self.force


def _changes(commands) -> np.ndarray:
    """|u_k - u_{k-1}| of a command sequence that starts from 0 N [N]."""
    return np.abs(np.diff(np.concatenate([[0.0], np.asarray(commands, float)])))


def _rising_state() -> np.ndarray:
    """The unassisted plant's measurement on the second hop's rise at 1450 N: the NMPC without
    a rate limit plans a steep push there."""
    pulses = PulseTrain()
    trajectory = hopping.simulate_rk4(HoppingParameters(), pulses.onset + 2 * pulses.period,
                                      excitation=pulses)
    second = hopping.hop_windows(trajectory.excitation)[1]
    force = trajectory.tendon_force[second]
    k = second[int(np.argmax((force > 1450.0) & (np.diff(force, prepend=force[0]) > 0)))]
    return np.array([trajectory.tendon_force[k], trajectory.mtu_length[k],
                     trajectory.mtu_velocity[k], trajectory.activation[k],
                     trajectory.excitation[k]])


# ------------------------------------------------------------------------------------ the NLP
def test_the_default_nlp_has_no_rate_rows():
    assert Formulation().layout.rate.size == 0
    assert FormulationSettings().key() == FormulationSettings(actuator_rate_limit=False).key()
    assert Formulation(FormulationSettings(actuator_rate_limit=True)).layout.rate.size == 15


@pytest.mark.parametrize(("solver", "options"), [
    ("ipopt", {}),
    ("rti", {"qp": "condensed"}),
    ("rti", {"qp": "qrqp"}),
])
def test_the_nlp_bounds_every_command_change(solver, options):
    settings = FormulationSettings(actuator_rate_limit=True)
    nmpc = NmpcController(settings, RuntimeParameters(actuator_force_rate_limit=RATE_LIMIT),
                          solver=solver, solver_options=options, deadline=None, warm_up=False)
    f, backend = nmpc.formulation, nmpc.backend
    rising = _rising_state()
    try:
        for _ in range(3):   # the rti back-end iterates over samples from its warm start
            nmpc.reset(keep_warm_start=True)
            nmpc.step(rising)
        plan = f.controls(backend.x)
        steps = np.abs(np.diff(np.concatenate([[0.0], plan])))
        # within the solver's accuracy (IPOPT's is 1e-8 in kN; the command sent is exact)
        assert steps.max() <= LIMIT + 1e-4
        assert steps.max() >= LIMIT - 1e-3          # the bound is what shapes the plan
        assert nmpc.previous_force <= LIMIT
        # the constraint rows are the command changes, the first against the last command sent
        np.testing.assert_allclose(backend.g[f.layout.rate] * settings.actuator_force_scale,
                                   np.diff(np.concatenate([[0.0], plan])), atol=1e-6)
        np.testing.assert_allclose(backend.ubg[f.layout.rate] * settings.actuator_force_scale,
                                   LIMIT)
        # without the limit the same state asks for a steeper push
        nmpc.update_runtime(actuator_force_rate_limit=0.0)
        for _ in range(3):
            nmpc.reset(keep_warm_start=True)
            nmpc.step(rising)
        assert np.abs(np.diff(np.concatenate([[0.0], f.controls(backend.x)]))).max() > 2 * LIMIT
        # the first command against the last one sent: from 600 N, standing, it can only ramp
        nmpc.update_runtime(actuator_force_rate_limit=RATE_LIMIT)
        nmpc.continue_from([600.0], 600.0)
        standing = np.array([700.0, 0.3743, 0.0, 0.0, 0.0])
        result = nmpc.step(standing)
        assert result.actuator_force == pytest.approx(600.0 - LIMIT, abs=1e-4)
        assert result.actuator_force >= 600.0 - LIMIT
    finally:
        nmpc.close()


def test_fallbacks_keep_the_limit():
    """A non-finite measurement: the plan in use, shifted, then ramping to 0 N, never a step."""
    nmpc = NmpcController(FormulationSettings(actuator_rate_limit=True),
                          RuntimeParameters(actuator_force_rate_limit=RATE_LIMIT), deadline=None,
                          warm_up=False)
    try:
        nmpc.continue_from([400.0], 400.0)
        commands = [nmpc.step(np.full(5, np.nan)).actuator_force for _ in range(30)]
    finally:
        nmpc.close()
    assert np.abs(np.diff([400.0, *commands])).max() <= LIMIT + 1e-9
    assert commands[0] == pytest.approx(400.0 - LIMIT) and commands[-1] == 0.0


@pytest.mark.parametrize(("kwargs", "named"), [
    ({"actuator_force_rate_limit": -1.0}, "actuator_force_rate_limit"),
    ({"actuator_force_rate_limit": math.nan}, "actuator_force_rate_limit"),
    ({"actuator_force_rate_limit": math.inf}, "actuator_force_rate_limit"),
])
def test_bad_limits_are_refused_by_name(kwargs, named):
    with pytest.raises(ValueError, match=named):
        RuntimeParameters(**kwargs)
    with pytest.raises(ValueError, match=named):
        PdSettings(**kwargs)


def test_a_limit_the_nlp_has_no_rows_for_is_refused_by_name():
    with pytest.raises(ValueError, match="actuator_force_rate_limit = 20000.0 N/s needs"):
        NmpcController(FormulationSettings(),
                       RuntimeParameters(actuator_force_rate_limit=RATE_LIMIT), warm_up=False)


# ------------------------------------------------------------------------- the closed loops
def _closed_loop(controller, duration: float, plant: HoppingParameters | None = None):
    actuator = RateLimitedActuator(RATE_LIMIT)
    results = []
    trajectory = simulate_closed_loop(controller, duration, plant or HoppingParameters(),
                                      PulseTrain(), hooks=[actuator], step_results=results)
    return trajectory, np.array([r.actuator_force for r in results]), actuator


def test_the_actuator_aware_nmpc_holds_the_threshold_within_the_limit():
    """Told the plant's 20 kN/s: no command change above R T_s, the plant's limiter never acts,
    the peak after hop 1 held (1497 N measured; 1885 N unassisted)."""
    nmpc = variants.make_nmpc("actuator_aware", hop_frequency=2.5, deadline=None,
                              actuator_force_rate_limit=RATE_LIMIT)
    try:
        trajectory, commands, actuator = _closed_loop(nmpc, 1.3)
    finally:
        nmpc.close()
    assert _changes(commands).max() <= LIMIT + 1e-9
    assert actuator.clipped <= 1e-9
    assert np.all((commands >= 0.0) & (commands <= 1000.0))
    peaks = hopping.hop_peaks(trajectory.tendon_force, trajectory.excitation)
    assert peaks[1:].max() <= 1.03 * THRESHOLD


def test_the_robust_nmpcs_probe_and_hand_over_keep_the_limit():
    """Robust, told the limit, on a plant with an unmodelled 20 ms lag: the probe (150 N at
    once without the limit) ramps, the hand-over NMPC is built with the limit, and no command
    changes by more than R T_s anywhere."""
    plant = HoppingParameters()
    plant = replace(plant, actuator=replace(plant.actuator, time_constant=0.02))
    robust = variants.make_nmpc("robust", hop_frequency=2.5, deadline=None,
                                actuator_force_rate_limit=RATE_LIMIT)
    try:
        _, commands, actuator = _closed_loop(robust, 0.9, plant)
        lag = robust.adaptation.lag_controller
        assert robust.adaptation.switched
        assert lag.settings.actuator_rate_limit
        assert lag.runtime.actuator_force_rate_limit == RATE_LIMIT
    finally:
        robust.close()
    assert _changes(commands).max() <= LIMIT + 1e-9
    assert actuator.clipped <= 1e-9
    assert commands.max() > LIMIT     # it did push


def test_the_pd_clamps_its_change():
    pd = PredictivePdController(settings=PdSettings(actuator_force_rate_limit=RATE_LIMIT))
    trajectory, commands, actuator = _closed_loop(pd, 1.3)
    assert _changes(commands).max() <= LIMIT + 1e-9 and actuator.clipped <= 1e-9
    assert commands.max() > 100.0
    unlimited = PredictivePdController()
    _, free, _ = _closed_loop(unlimited, 1.3)
    assert _changes(free).max() > 2 * LIMIT   # the PD's own law steps more than the limit
    # a non-finite input: the command ramps down from the last one sent, and the state says so
    state = pd.snapshot()
    last = commands[-1]
    pd.restore(state)
    assert pd.step([math.nan]).actuator_force == pytest.approx(max(last - LIMIT, 0.0))


# ------------------------------------------------------------------------------- the FMUs
@pytest.mark.parametrize("fmu", [CONTROLLER_FMU, PD_FMU])
def test_both_controller_fmus_declare_the_limit_with_its_range(fmu_dir, fmu):
    md = read_model_description(str(fmu_dir / fmu))
    row = next(v for v in md.modelVariables if v.name == "actuator_force_rate_limit")
    assert (row.causality, row.unit, float(row.start)) == ("parameter", "N/s", 0.0)
    assert (float(row.min), float(row.max)) == (0.0, 1e9)


@pytest.mark.parametrize("fmu", [CONTROLLER_FMU, PD_FMU])
def test_a_negative_limit_is_refused_by_name(fmu_dir, fmu):
    c = SteppedFmu(fmu_dir / fmu, "rate").setup().enter_initialisation()
    try:
        with pytest.raises(FMICallException):
            c.set(actuator_force_rate_limit=-1.0)
            c.exit_initialisation()
        assert any("actuator_force_rate_limit" in m for m in c.messages), c.messages
    finally:
        c.free()


def _run(fmu_dir: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", "run", "--quiet", "--deadline", "0",
                           "--fmu-dir", str(fmu_dir), "--out", str(out), *args], cwd=out.parent,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("controller", ["actuator_aware", "pd"])
def test_cosim_run_takes_the_limit(fmu_dir, tmp_path, controller):
    out = tmp_path / controller
    which = (["--configuration", "actuator_aware"] if controller == "actuator_aware"
             else ["--controller", str(fmu_dir / PD_FMU)])
    done = _run(fmu_dir, out, "--duration", "1.2", *which, "--set",
                f"actuator_force_rate_limit={RATE_LIMIT:g}")
    assert done.returncode == 0, done.stderr
    data = np.genfromtxt(out / "result.csv", delimiter=",", names=True)
    assert _changes(data["actuator_force"][:-1]).max() <= LIMIT + 1e-9
    assert data["actuator_force"].max() > 100.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["changed_parameters"]["controller"]["actuator_force_rate_limit"]["value"] == (
        RATE_LIMIT)


def test_cosim_run_refuses_a_negative_limit_in_one_line(fmu_dir, tmp_path):
    done = _run(fmu_dir, tmp_path / "bad", "--duration", "0.1", "--set",
                "actuator_force_rate_limit=-5")
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "actuator_force_rate_limit" in lines[0], done.stderr
