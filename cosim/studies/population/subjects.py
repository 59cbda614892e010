"""The virtual subjects: each one's muscle, tendon, body and hopping, drawn from the
distributions that ``docs/population.md`` sources range by range.

Every subject has its own random generator, ``numpy.random.default_rng([seed, index])``, and
draws its values in a fixed order: subject ``i`` of a seed is the same whatever the population's
size, so a population can grow and a study resume subject by subject.

The distributions (sources and which choices are derived: ``docs/population.md``):

- body mass m ~ N(78, 14) kg truncated to [50, 110] kg; W = m g.
- height h ~ N(1.72, 0.09) m truncated to [1.55, 1.95] m (an assumption: the notes give no
  height distribution; it enters only through the two scalings below).
- F0 = 5790 N x (47 m h + 1285) / (47 x 1.68 x 75.337 + 1285) x exp(N(0, 0.11)), the residual
  truncated to +-2 sigma: the lumped triceps surae scaled with the Handsfield total muscle volume,
  coupled to body mass and height.
- l_opt = 0.0543 m x exp(N(0, 0.2)), truncated to +-2 sigma.
- l_Ts = 0.303 m x h / 1.68 m (the tendon scaled with height).
- alpha_0 ~ N(0.364, 0.1) rad truncated to [0.15, 0.7] rad.
- tendon strain at F0 log-uniform in [3 %, 10 %] (the secant stiffness F0 / (strain l_Ts)
  follows).
- fibre type I, IIa or IIx with equal probability: v_max 4.9, 10 or 12 l_opt/s.
- hop frequency uniform in [2.0, 3.0] Hz; excitation amplitude uniform in [0.7, 1.0] (an
  assumption: no source gives a population range of the excitation).
- an unmodelled actuator lag uniform in [0, actuator_lag_max] s (the plant's, not told).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.contraction import ContractionParameters
from fmu_src.leg import GRAVITY, HoppingParameters
from fmu_src.muscles import triceps_surae

#: Body mass [kg]: mean, SD, truncation.
BODY_MASS = (78.0, 14.0, 50.0, 110.0)
#: Height [m]: mean, SD, truncation (assumed).
HEIGHT = (1.72, 0.09, 1.55, 1.95)
#: The reference subject of the volume scaling (Rajagopal 2016 as coded): height [m], mass [kg].
REFERENCE_HEIGHT = 1.68
REFERENCE_MASS = 75.337
#: Handsfield 2014 total unilateral muscle volume V = a m h + b [cm^3; m kg, h m].
VOLUME_SLOPE = 47.0
VOLUME_INTERCEPT = 1285.0
#: The model's lumped triceps surae (gait2392): F0 [N], l_opt [m], l_Ts [m], alpha_0 [rad].
NOMINAL = triceps_surae()
#: Lognormal residual sigma of F0 (SEE of volume from anthropometry, Rothwell 2019) [1].
FORCE_RESIDUAL_SIGMA = 0.11
#: Lognormal sigma of l_opt (cadaver fibre-length CV 16-22 %, Ward 2009) [1].
FIBER_LENGTH_SIGMA = 0.2
#: Lognormal draws are truncated to this many sigma (keeps the leg in its model's domain).
LOGNORMAL_TRUNCATION = 2.0
#: Pennation alpha_0 [rad]: mean, SD, truncation.
PENNATION = (NOMINAL.pennation_angle, 0.1, 0.15, 0.7)
#: Tendon strain at F0 [1]: log-uniform between these.
TENDON_STRAIN = (0.03, 0.10)
#: Fibre types and their v_max [l_opt/s] (Umberger 2003's slow and fast, OpenSim's default).
FIBER_TYPES = {"I": 4.9, "IIa": 10.0, "IIx": 12.0}
#: Hop frequency [Hz] and excitation amplitude [1]: uniform between these.
HOP_FREQUENCY = (2.0, 3.0)
EXCITATION_AMPLITUDE = (0.7, 1.0)


@dataclass(frozen=True)
class Subject:
    """One virtual subject.

    Attributes:
        index: its number in the population (0 first).
        body_mass: m [kg]; height: h [m].
        max_isometric_force: F0 [N]; optimal_fiber_length: l_opt [m];
        tendon_slack_length: l_Ts [m]; pennation_angle: alpha_0 [rad].
        tendon_strain: tendon strain at F0 [1].
        fiber_type: "I", "IIa" or "IIx"; max_contraction_velocity: v_max [l_opt/s].
        hop_frequency: [Hz]; excitation_amplitude: [1].
        actuator_lag: the plant actuator's first-order lag, not told to the controllers [s].
    """

    index: int
    body_mass: float
    height: float
    max_isometric_force: float
    optimal_fiber_length: float
    tendon_slack_length: float
    pennation_angle: float
    tendon_strain: float
    fiber_type: str
    max_contraction_velocity: float
    hop_frequency: float
    excitation_amplitude: float
    actuator_lag: float

    @property
    def body_weight(self) -> float:
        """W = m g [N]."""
        return self.body_mass * GRAVITY

    @property
    def tendon_stiffness(self) -> float:
        """Secant stiffness of the tendon at F0, F0 / (strain l_Ts) [N/m]."""
        return self.max_isometric_force / (self.tendon_strain * self.tendon_slack_length)

    @property
    def plant(self) -> HoppingParameters:
        """The subject's leg, with its unmodelled actuator lag."""
        muscle = NOMINAL.with_(max_isometric_force=self.max_isometric_force,
                               optimal_fiber_length=self.optimal_fiber_length,
                               tendon_slack_length=self.tendon_slack_length,
                               pennation_angle=self.pennation_angle,
                               max_contraction_velocity=self.max_contraction_velocity)
        contraction = replace(ContractionParameters(),
                              tendon_strain_at_one_norm_force=self.tendon_strain)
        return HoppingParameters(muscle=muscle, contraction=contraction,
                                 body_weight=self.body_weight,
                                 actuator=ActuatorParameters(time_constant=self.actuator_lag))

    @property
    def told_model(self) -> HoppingParameters:
        """What the controllers are told: the nominal muscle, this subject's body weight, the
        actuator as configured (ideal: the lag is not told)."""
        return HoppingParameters(body_weight=self.body_weight)

    def pulses(self, period_variability: float = 0.0, amplitude_variability: float = 0.0,
               seed: int = 0) -> PulseTrain:
        """The subject's excitation; with variability, each hop's period and amplitude drawn
        (coefficients of variation [1]) from ``seed``."""
        if period_variability == 0.0 and amplitude_variability == 0.0:
            return PulseTrain(frequency=self.hop_frequency, amplitude=self.excitation_amplitude)
        return PulseTrain(frequency=self.hop_frequency, amplitude=self.excitation_amplitude,
                          period_variability=period_variability,
                          amplitude_variability=amplitude_variability, seed=seed)

    def row(self) -> dict[str, float | int | str]:
        """The subject's columns of ``subjects.csv`` (units in the names)."""
        values = asdict(self)
        return {"subject": values["index"], "body_mass_kg": self.body_mass,
                "height_m": self.height, "body_weight_N": self.body_weight,
                "max_isometric_force_N": self.max_isometric_force,
                "optimal_fiber_length_m": self.optimal_fiber_length,
                "tendon_slack_length_m": self.tendon_slack_length,
                "pennation_angle_rad": self.pennation_angle,
                "tendon_strain_at_F0": self.tendon_strain,
                "tendon_stiffness_N_per_mm": self.tendon_stiffness * 1e-3,
                "fiber_type": self.fiber_type,
                "max_contraction_velocity_lopt_per_s": self.max_contraction_velocity,
                "hop_frequency_Hz": self.hop_frequency,
                "excitation_amplitude": self.excitation_amplitude,
                "actuator_lag_s": self.actuator_lag}


def _truncated_normal(rng: np.random.Generator, mean: float, sd: float, low: float,
                      high: float) -> float:
    """A normal draw redrawn until it lies in [low, high]."""
    while True:
        value = float(rng.normal(mean, sd))
        if low <= value <= high:
            return value


def _truncated_lognormal_factor(rng: np.random.Generator, sigma: float) -> float:
    """exp(N(0, sigma)) with the normal redrawn until within +-LOGNORMAL_TRUNCATION sigma."""
    return math.exp(_truncated_normal(rng, 0.0, sigma, -LOGNORMAL_TRUNCATION * sigma,
                                      LOGNORMAL_TRUNCATION * sigma))


def total_muscle_volume(body_mass: float, height: float) -> float:
    """Handsfield 2014's unilateral lower-limb muscle volume [cm^3] of mass [kg] and height [m]."""
    return VOLUME_SLOPE * body_mass * height + VOLUME_INTERCEPT


def draw_subject(seed: int, index: int, actuator_lag_max: float = 0.0) -> Subject:
    """Subject ``index`` of the population of ``seed`` (the lag uniform in [0, max] [s])."""
    rng = np.random.default_rng([int(seed), int(index)])
    mass = _truncated_normal(rng, *BODY_MASS)
    height = _truncated_normal(rng, *HEIGHT)
    scale = (total_muscle_volume(mass, height)
             / total_muscle_volume(REFERENCE_MASS, REFERENCE_HEIGHT))
    force = NOMINAL.max_isometric_force * scale * _truncated_lognormal_factor(
        rng, FORCE_RESIDUAL_SIGMA)
    fiber = NOMINAL.optimal_fiber_length * _truncated_lognormal_factor(rng, FIBER_LENGTH_SIGMA)
    pennation = _truncated_normal(rng, *PENNATION)
    low, high = TENDON_STRAIN
    strain = math.exp(rng.uniform(math.log(low), math.log(high)))
    fiber_type = list(FIBER_TYPES)[int(rng.integers(len(FIBER_TYPES)))]
    frequency = float(rng.uniform(*HOP_FREQUENCY))
    amplitude = float(rng.uniform(*EXCITATION_AMPLITUDE))
    lag = float(rng.uniform(0.0, actuator_lag_max)) if actuator_lag_max > 0.0 else 0.0
    return Subject(index, mass, height, force, fiber,
                   NOMINAL.tendon_slack_length * height / REFERENCE_HEIGHT, pennation, strain,
                   fiber_type, FIBER_TYPES[fiber_type], frequency, amplitude, lag)


def draw_subjects(count: int, seed: int, actuator_lag_max: float = 0.0) -> list[Subject]:
    """Subjects 0 .. count - 1 of the population of ``seed``."""
    return [draw_subject(seed, i, actuator_lag_max) for i in range(count)]


__all__ = ["BODY_MASS", "EXCITATION_AMPLITUDE", "FIBER_TYPES", "HEIGHT", "HOP_FREQUENCY",
           "PENNATION", "TENDON_STRAIN", "Subject", "draw_subject", "draw_subjects",
           "total_muscle_volume"]
