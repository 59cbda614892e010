"""Hopping leg: free fall when slack, periodic cycle at the excitation frequency, momentum
balance, reference models, eq. 2 force vs fibre state."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from fmu_src import hopping, leg
from fmu_src.activation import ActivationParameters, PulseTrain
from fmu_src.leg import HoppingParameters
from tests import hand_written_model as hw
from tests.hand_written_model import HandWrittenLeg

PERIOD = PulseTrain().period
ONSET = PulseTrain().onset


@pytest.fixture(scope="module")
def default_run():
    return hopping.simulate_rk4(HoppingParameters(), 4.0)


@pytest.mark.parametrize("model", ["linearised", "ceinms", "degroote"])
def test_free_fall_when_tendon_slack(model):
    params = HoppingParameters(contraction_model=model)
    rhs = leg.rhs_function(params)
    x = leg.standing_state(params)
    slack = x.copy()
    slack[1] -= 0.03  # MTU 3 cm shorter: the tendon is well below slack
    slack[2] = -0.5
    xdot = np.asarray(rhs(slack, 0.0, 0.0)).ravel()
    assert xdot[2] == pytest.approx(params.gravity, abs=1e-3)
    assert xdot[1] == -0.5
    # the actuator alone still acts: d2L/dt2 = -(g/W)(F_ac - W)
    xdot = np.asarray(rhs(slack, 350.0, 0.0)).ravel()
    assert xdot[2] == pytest.approx(params.gravity / 2, abs=1e-3)


def test_periodic_cycle_at_excitation_frequency(default_run):
    tr = default_run
    steps = int(round(PERIOD / 1e-3))
    last, previous = tr.tendon_force[-steps:], tr.tendon_force[-2 * steps:-steps]
    peak = last.max()
    assert np.max(np.abs(last - previous)) < 1e-3 * peak   # period T ...
    half = tr.tendon_force[-steps - steps // 2:-steps // 2]
    assert np.max(np.abs(last - half)) > 0.3 * peak         # ... and not T/2
    peaks = hopping.hop_peaks(tr.tendon_force, tr.excitation)
    assert 1700.0 < peaks[-1] < 2300.0
    assert peaks[-1] == pytest.approx(1885.0, abs=5.0)      # scenario-calibration.md
    assert np.all(tr.tendon_force >= 0.0)


def test_cycle_average_tendon_force_is_body_weight(default_run):
    tr = default_run
    steps = int(round(PERIOD / 1e-3))
    cycles = 5
    window = tr.tendon_force[-cycles * steps - 1:-1]
    assert np.mean(window) == pytest.approx(HoppingParameters().body_weight, rel=0.01)


@pytest.mark.parametrize(("model", "low", "high"), [("ceinms", 1200.0, 1600.0),
                                                     ("degroote", 2800.0, 4000.0)])
def test_reference_models_hop_stably(model, low, high):
    tr = hopping.simulate_rk4(HoppingParameters(contraction_model=model), 4.0)
    assert np.all(np.isfinite(tr.states))
    peaks = hopping.hop_peaks(tr.tendon_force, tr.excitation)
    assert np.all((peaks[2:] > low) & (peaks[2:] < high))
    assert np.all(tr.tendon_force >= 0.0)
    assert np.mean(tr.tendon_force[-5 * 400 - 1:-1]) == pytest.approx(700.0, rel=0.02)


def test_force_state_matches_fibre_state_hopping(default_run):
    params = HoppingParameters()
    x, u, e = ca.SX.sym("x", 4), ca.SX.sym("u"), ca.SX.sym("e")
    rhs = ca.Function("f", [x, u, e], [ca.vertcat(*leg.force_state_derivative(x, u, e, params))])
    h, sub = 1e-3, 10
    xk = x
    for _ in range(sub):
        k1 = rhs(xk, u, e)
        k2 = rhs(xk + 0.5 * h / sub * k1, u, e)
        k3 = rhs(xk + 0.5 * h / sub * k2, u, e)
        k4 = rhs(xk + h / sub * k3, u, e)
        xk = xk + h / sub / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [x, u, e], [xk])
    pulses = PulseTrain()
    n = 1500
    state = leg.fiber_state_to_force_state(default_run.states[0], params)
    forces = [state[0]]
    for k in range(n):
        state = np.asarray(step(state, 0.0, pulses(k * h))).ravel()
        forces.append(state[0])
    assert np.max(np.abs(np.array(forces) - default_run.tendon_force[:n + 1])) < 0.05  # [N]


@pytest.mark.parametrize("model", ["linearised", "ceinms", "degroote"])
def test_plant_rk4_matches_tight_solve_ivp(model):
    """Every plant model's 1 ms RK4 against solve_ivp at rtol 1e-9 over the 4 s default run (was
    slow; 2-5 s each on one core, so in the default suite)."""
    params = HoppingParameters(contraction_model=model)
    rk4 = hopping.simulate_rk4(params, 4.0)
    exact = hopping.simulate_reference(params, 4.0, rtol=1e-9, atol=1e-11)
    assert np.max(np.abs(rk4.tendon_force - exact.tendon_force)) < 0.5  # [N], measured <= 0.05


def test_hops_are_cut_at_the_pulse_onsets_whatever_the_period():
    """Irregular hopping: the hop windows follow the excitation's rising edges, not a period."""
    onsets = [50, 420, 850, 1200, 1640]               # periods 370, 430, 350, 440 ms
    excitation = np.zeros(1800)
    for start in onsets:
        excitation[start:start + 40] = 0.8 if start != 850 else 0.5   # any pulse height
    assert hopping.pulse_onsets(excitation).tolist() == onsets
    windows = hopping.hop_windows(excitation)
    assert [(int(w[0]), int(w[-1]) + 1) for w in windows] == list(zip(onsets[:-1], onsets[1:],
                                                                       strict=True))
    force = np.zeros(1800)
    for k, start in enumerate(onsets):
        force[start + 100] = 1000.0 + k               # one peak 100 ms into each hop
    np.testing.assert_array_equal(hopping.hop_peaks(force, excitation), [1000.0, 1001.0, 1002.0,
                                                                          1003.0])
    assert hopping.peak_after_first_hop(force, excitation) == 1003.0
    # a run that starts inside a pulse has an onset at sample 0; a constant one has none
    assert hopping.pulse_onsets(np.r_[np.ones(5), np.zeros(5), np.ones(5)]).tolist() == [0, 10]
    assert hopping.pulse_onsets(np.full(10, 0.3)).size == 0


# The leg's equations against the plant written out again in numpy (tests/hand_written_model.py;
# written to kill the mutants that survived: docs/testing.md).

_LEG_STATES = [  # (fibre-length offset [m], MTU-length offset [m], dL_MT/dt [m/s], a, e, F_ac [N])
    (0.000, 0.000, 0.0, 0.0, 0.0, 0.0), (0.004, 0.010, -0.3, 0.4, 1.0, 250.0),
    (-0.006, 0.018, 0.5, 0.9, 0.0, 800.0), (0.010, 0.004, 0.1, 0.2, 1.0, 0.0)]


@pytest.mark.parametrize(("dl_m", "dl_mt", "v_mt", "a", "e", "u"), _LEG_STATES)
def test_the_leg_rhs_is_the_hand_written_model(dl_m, dl_mt, v_mt, a, e, u):
    """dx/dt of the fibre-length state (fibre velocity, eq. 6, activation) and the tendon force,
    both to 1e-12 relative."""
    params = HoppingParameters()
    hand = HandWrittenLeg(params)
    standing = hand.standing_state()
    x = standing + np.array([dl_m, dl_mt, v_mt, a])
    expected = hand.derivative(x, e, u)
    got = np.asarray(leg.rhs_function(params)(x, u, e)).ravel()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    force = float(leg.tendon_force_of_state(x, params))
    assert force == pytest.approx(hand.tendon_force(x[0], x[1]), rel=1e-12)
    np.testing.assert_allclose(leg.fiber_state_to_force_state(x, params), [force, *x[1:]], rtol=0)
    # the outputs: F_T, the fibre velocity and l_T = L_MT - l_M cos(alpha)
    height = params.muscle.optimal_fiber_length * np.sin(params.muscle.pennation_angle)
    outputs = [float(v) for v in leg.outputs_function(params)(x)]
    np.testing.assert_allclose(outputs, [hand.tendon_force(x[0], x[1]), expected[0],
                                         x[1] - np.sqrt(x[0] ** 2 - height ** 2)], rtol=1e-12)


def test_the_standing_state_is_the_hand_written_one():
    """a = 0, at rest, F_T = W, the passive force carrying W (to 1e-12 relative), and the force
    form's standing tendon length the same; its fibre velocity at a = 0 is zero there."""
    params = HoppingParameters()
    hand = HandWrittenLeg(params).standing_state()
    np.testing.assert_allclose(leg.standing_state(params), hand, rtol=1e-12, atol=0)
    height = params.muscle.optimal_fiber_length * np.sin(params.muscle.pennation_angle)
    assert leg.standing_tendon_length(params) == pytest.approx(
        hand[1] - np.sqrt(hand[0] ** 2 - height ** 2), rel=1e-12)
    assert abs(leg.standing_fiber_velocity(params, hand[0])) < 1e-12
    assert leg.standing_fiber_velocity(params, 1.05 * hand[0]) < 0.0 < leg.standing_fiber_velocity(
        params, 0.95 * hand[0])


@pytest.mark.parametrize("model", ["degroote", "ceinms", "full_range"])
def test_other_models_stand_at_their_own_roots(model):
    """The models with their own standing root: F_T = W on the model's tendon curve, at rest,
    a = 0, and their fibre velocity zero there."""
    params = HoppingParameters(contraction_model=model)
    x = leg.standing_state(params)
    assert x[2] == 0.0 and x[3] == 0.0
    assert float(leg.tendon_force_of_state(x, params)) == pytest.approx(params.body_weight, rel=1e-9)
    assert abs(leg.standing_fiber_velocity(params, x[0])) < 1e-9
    derivative = np.asarray(leg.rhs_function(params)(x, 0.0, 0.0)).ravel()
    np.testing.assert_allclose(derivative, 0.0, atol=1e-6)


def test_the_force_state_rhs_is_eq_2_of_the_fibre_state():
    """The force form's dF_T/dt equals the time derivative of F_T(l_M, L_MT) along the fibre
    state's motion (chain rule by central differences), and its other rows are the same."""
    params = HoppingParameters()
    hand = HandWrittenLeg(params)
    x = hand.standing_state() + np.array([0.004, 0.010, -0.3, 0.4])
    e, u = 1.0, 250.0
    dx = hand.derivative(x, e, u)
    step = 1e-7
    ahead, behind = x[:2] + step * dx[:2], x[:2] - step * dx[:2]
    rate = (hand.tendon_force(*ahead) - hand.tendon_force(*behind)) / (2 * step)
    force_state = leg.fiber_state_to_force_state(x, params)
    got = [float(v) for v in leg.force_state_derivative(force_state, u, e, params)]
    assert got[0] == pytest.approx(rate, rel=1e-6)
    np.testing.assert_allclose(got[1:], dx[1:], rtol=1e-12)
    held = [float(v) for v in leg.force_state_derivative(force_state, u, e, params, "held")]
    assert held[3] == 0.0 and held[0] == pytest.approx(got[0], rel=1e-12)
    standing = leg.fiber_state_to_force_state(hand.standing_state(), params)    # a = 0
    assert float(leg.force_state_derivative(standing, 0.0, 1.0, params, "held")[3]) == 0.0


def test_the_force_state_rhs_refuses_an_unknown_activation_model_by_name():
    x = leg.fiber_state_to_force_state(leg.standing_state(HoppingParameters()), HoppingParameters())
    with pytest.raises(ValueError, match="activation_model = 'frozen'"):
        leg.force_state_derivative(x, 0.0, 0.0, HoppingParameters(), "frozen")


@pytest.mark.parametrize("model", ["linearised", "ceinms"])
def test_the_standing_tendon_carries_the_body_weight_at_other_tendon_parameters(model):
    """The standing tendon length carries W on the model's own tendon curve (the De Groote
    curve at a non-default strain and sharpness; CEINMS's spline) to 1e-12 relative."""
    from fmu_src import curves, geometry
    from fmu_src.contraction import ContractionParameters

    params = replace(HoppingParameters(contraction_model=model), body_weight=900.0,
                     contraction=ContractionParameters(tendon_strain_at_one_norm_force=0.06,
                                                       tendon_sharpness=20.0))
    muscle, c = params.muscle, params.contraction
    l_t = leg.standing_tendon_length(params)
    if model == "ceinms":
        strain = l_t / muscle.tendon_slack_length - 1.0
        force = muscle.max_isometric_force * float(curves.ceinms_one_sided_tendon_force_strain(strain))
    else:
        force = float(geometry.tendon_force(l_t, muscle, c.tendon_strain_at_one_norm_force,
                                            c.tendon_sharpness))
    assert force == pytest.approx(900.0, rel=1e-12)


def test_a_weight_no_fibre_can_carry_standing_is_refused_by_name():
    with pytest.raises(ValueError, match="body_weight = 90000.0 N has no passive standing"):
        leg.standing_state(HoppingParameters(contraction_model="degroote", body_weight=9e4))


def test_one_rk4_substep_is_the_classical_step_of_the_hand_written_leg():
    """substeps = 1 is allowed and is one classical RK4 step of the leg's equations, here
    written out again in numpy (tests/hand_written_model.py), from a standing state with the
    muscle excited and the actuator pushing."""
    hand = HandWrittenLeg()
    x0 = hand.standing_state() + np.array([0.0, 0.0, -0.05, 0.02])    # moving down, a > 0
    h, excitation, force = 2e-3, 0.6, 200.0

    def f(x):
        return hand.derivative(x, excitation, force)

    k1 = f(x0)
    k2 = f(x0 + 0.5 * h * k1)
    k3 = f(x0 + 0.5 * h * k2)
    k4 = f(x0 + h * k3)
    expected = x0 + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    step = leg.rk4_step_function(HoppingParameters(), h, 1)
    got = np.asarray(step(x0, force, excitation)).ravel()
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, x0 + h * k1, rtol=1e-9, atol=1e-12)    # not an Euler step


@pytest.mark.parametrize("step, substeps, message", [
    (0.0, 1, "step = 0.0 is out of range (allowed: (0, 10] s)"),
    (10.5, 1, "step = 10.5 is out of range (allowed: (0, 10] s)"),
    (1e-3, 0, "substeps = 0 (allowed: integer >= 1)"),
    (1e-3, 2.5, "substeps = 2.5 (allowed: integer >= 1)"),
])
def test_a_step_or_substeps_outside_their_range_is_refused_by_name(step, substeps, message):
    with pytest.raises(ValueError) as refused:
        leg.rk4_step_function(HoppingParameters(), step, substeps)
    assert str(refused.value) == message


@pytest.mark.parametrize("sharpness", [10.0, 200.0])
def test_the_tendon_force_of_a_state_uses_the_models_softplus_sharpness(sharpness):
    """A one-sided tendon of another sharpness than the default 50, written out in numpy:
    F0 softplus_k(c1 exp(kT (l_T/l_Ts - c2)) - c3), near slack where k matters."""
    params = HoppingParameters()
    params = replace(params, contraction=replace(params.contraction, tendon_sharpness=sharpness))
    hand = HandWrittenLeg(params)
    fiber = hand.l_opt
    for norm_tendon in (0.99, 1.0, 1.003, 1.02):      # slack, at l_Ts, just and well stretched
        mtu = norm_tendon * hand.l_ts + np.sqrt(fiber ** 2 - hand.height ** 2)
        raw = hw.TENDON_C1 * np.exp(hw.TENDON_KT * (norm_tendon - hw.TENDON_C2)) - hw.TENDON_C3
        expected = hand.f0 * np.logaddexp(0.0, sharpness * raw) / sharpness
        got = float(leg.tendon_force_of_state([fiber, mtu, 0.0, 0.0], params))
        assert got == pytest.approx(expected, rel=1e-12), norm_tendon


def test_the_leg_activates_with_its_own_time_constants():
    """da/dt of the leg's state derivative is De Groote's eq. 1-2 with the model's own tau_a,
    tau_d and b (written out here), not the defaults'."""
    own = ActivationParameters(activation_time_constant=0.02, deactivation_time_constant=0.09,
                               smoothing=0.5)
    params = replace(HoppingParameters(), activation=own)
    x = HandWrittenLeg().standing_state()
    for a, e in ((0.1, 0.8), (0.7, 0.05), (0.3, 0.3)):
        x[3] = a
        switch = 0.5 * np.tanh(0.5 * (e - a))
        z = 0.5 + 1.5 * a
        expected = ((switch + 0.5) / (0.02 * z) + (0.5 - switch) * z / 0.09) * (e - a)
        got = float(leg.state_derivative(list(x), 0.0, e, params)[3])
        assert got == pytest.approx(expected, rel=1e-14, abs=1e-14), (a, e)


def test_the_linearised_standing_state_at_another_tendon_sharpness_is_the_hand_written_one():
    """At a = 0 the linearised fibre rests where f_PE(l_M / l_opt) = W / (F0 cos alpha), and the
    tendon carries W on the one-sided De Groote curve of the model's own sharpness (20, not the
    default 50), both written out in numpy."""
    base = HoppingParameters()
    params = replace(base, body_weight=900.0,
                     contraction=replace(base.contraction, tendon_sharpness=20.0))
    hand = HandWrittenLeg(params)
    l_m, l_mt, velocity, activation = leg.standing_state(params)
    assert (velocity, activation) == (0.0, 0.0)
    along = np.sqrt(l_m ** 2 - hand.height ** 2)
    norm_tendon = (l_mt - along) / hand.l_ts
    raw = hw.TENDON_C1 * np.exp(hw.TENDON_KT * (norm_tendon - hw.TENDON_C2)) - hw.TENDON_C3
    assert hand.f0 * np.logaddexp(0.0, 20.0 * raw) / 20.0 == pytest.approx(900.0, rel=1e-12)
    assert hw.passive_force_length(l_m / hand.l_opt) == pytest.approx(
        900.0 / (hand.f0 * along / l_m), rel=1e-10)
