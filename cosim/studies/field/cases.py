"""The field-conditions cases (issue 26 item 4), one list per seed set.

Classes: hop period CV up to 10 % and amplitude CV up to 20 % with an ideal actuator, a lag the
controller is told and an unmodelled lag up to 30 ms; sensor noise up to 1 % (sigma as a fraction
of each signal's scale, :class:`cosim.master.noise.MeasurementNoise`, the hook of
``python -m cosim run --sensor-noise``) alone and with an unmodelled lag; an actuator force rate
limit down to 10 kN/s, told and not told; a body weight +20 % the controller is not told;
combinations. Every case is drawn from its seed: the hops are the plant's own
(:class:`fmu_src.activation.PulseTrain` with ``period_variability``, ``amplitude_variability`` and
``seed``, the plant FMUs' ``hop_period_variability``, ``excitation_amplitude_variability`` and
``variability_seed``), the noise the master's hook; the rate limit and the lag are the plant's
actuator (:class:`fmu_src.actuator.ActuatorParameters`). The TUNE seeds are what the controller
was tuned on, the REPORT seeds are held out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from cosim.studies.robustness.faults import SAMPLE_TIME
from fmu_src.activation import PulseTrain
from fmu_src.actuator import ActuatorParameters
from fmu_src.leg import HoppingParameters

#: Seeds looked at while changing the controller.
TUNE_SEEDS = (11, 12, 13)
#: Held-out seeds, measured at the end only.
REPORT_SEEDS = (101, 102, 103)
SEED_SETS = {"tune": TUNE_SEEDS, "report": REPORT_SEEDS}
THRESHOLD = 1500.0          #: [N]
ACTUATOR_FORCE_MAX = 1000.0  #: [N]
#: A run ends this long after the onset that closes its last hop [s] (that onset's sample is
#: recorded, so the last hop's window is complete).
RUN_END_MARGIN = 0.010


@dataclass(frozen=True)
class FieldConditions:
    """What differs from the default scenario.

    Attributes:
        period_variability: CV of each hop's period [1].
        amplitude_variability: CV of each pulse's amplitude [1].
        lag: the plant actuator's first-order lag [s].
        lag_told: the controller is told ``lag`` (else it models an ideal actuator).
        noise: sensor noise sigma as a fraction of each measured signal's range [1].
        rate_limit: the plant actuator's force rate limit [N/s] (0: none), after its lag.
        rate_limit_told: the controller is told ``rate_limit`` (its NLP bounds each change).
        body_weight_factor: the plant's body weight over the one the controller is told [1].
    """

    period_variability: float = 0.0
    amplitude_variability: float = 0.0
    lag: float = 0.0
    lag_told: bool = False
    noise: float = 0.0
    rate_limit: float = 0.0
    rate_limit_told: bool = False
    body_weight_factor: float = 1.0


@dataclass(frozen=True)
class FieldCase:
    """One closed loop: ``conditions`` drawn with ``seed``, ``hops`` hops of ``pulses`` (the
    nominal train; :attr:`excitation` has the case's variability)."""

    name: str
    group: str
    conditions: FieldConditions
    seed: int
    hops: int = 10
    pulses: PulseTrain = field(default_factory=PulseTrain)

    @property
    def excitation(self) -> PulseTrain:
        """The plant's pulse train with the case's hop-to-hop variability, drawn from ``seed``."""
        c = self.conditions
        return replace(self.pulses, period_variability=c.period_variability,
                       amplitude_variability=c.amplitude_variability, seed=self.seed)

    @property
    def duration(self) -> float:
        """:data:`RUN_END_MARGIN` after the onset of hop ``hops`` (the end of the last hop),
        on the 1 ms grid [s]."""
        end = self.excitation.hop_onset(self.hops) + RUN_END_MARGIN
        return math.ceil(end / SAMPLE_TIME - 1e-9) * SAMPLE_TIME

    @property
    def plant(self) -> HoppingParameters:
        """The leg the case runs: the body weight, the actuator's lag and rate limit."""
        nominal = HoppingParameters()
        c = self.conditions
        return replace(nominal, body_weight=nominal.body_weight * c.body_weight_factor,
                       actuator=ActuatorParameters(time_constant=c.lag,
                                                   force_rate_limit=c.rate_limit))

    @property
    def controller_model(self) -> HoppingParameters:
        """What the controller is told: the nominal leg, the lag if told."""
        c = self.conditions
        return replace(HoppingParameters(), actuator=ActuatorParameters(
            time_constant=c.lag if c.lag_told else 0.0))


def _groups(quick: bool) -> list[tuple[str, str, FieldConditions]]:
    """(name, group, conditions) of every case."""
    hops = FieldConditions(period_variability=0.10, amplitude_variability=0.20)
    mild = FieldConditions(period_variability=0.05, amplitude_variability=0.10)
    cases = [
        ("hops 10/20 %", "hop variability", hops),
        ("hops 10/20 %, told lag 20 ms", "hop variability", replace(hops, lag=0.020,
                                                                   lag_told=True)),
        ("hops 10/20 %, lag 30 ms not told", "hop variability", replace(hops, lag=0.030)),
        ("hops 5/10 %, lag 20 ms not told", "hop variability", replace(mild, lag=0.020)),
        ("noise 1 %", "sensor noise", FieldConditions(noise=0.01)),
        ("noise 0.5 %", "sensor noise", FieldConditions(noise=0.005)),
        ("noise 1 %, lag 20 ms not told", "sensor noise", FieldConditions(noise=0.01,
                                                                          lag=0.020)),
        ("rate 10 kN/s not told", "rate limit", FieldConditions(rate_limit=1e4)),
        ("rate 20 kN/s not told", "rate limit", FieldConditions(rate_limit=2e4)),
        ("rate 10 kN/s told", "rate limit", FieldConditions(rate_limit=1e4, rate_limit_told=True)),
        ("rate 20 kN/s told", "rate limit", FieldConditions(rate_limit=2e4, rate_limit_told=True)),
        ("W +20 % not told", "body weight", FieldConditions(body_weight_factor=1.2)),
        ("hops 5/10 %, noise 0.5 %, lag 20 ms, W +20 %", "combination",
         replace(mild, noise=0.005, lag=0.020, body_weight_factor=1.2)),
        ("hops 10/20 %, noise 1 %, rate 20 kN/s", "combination",
         replace(hops, noise=0.01, rate_limit=2e4)),
        ("rate 10 kN/s, lag 20 ms, neither told", "combination",
         FieldConditions(rate_limit=1e4, lag=0.020)),
    ]
    if quick:
        cases = [cases[i] for i in (0, 2, 4, 6, 7, 9, 11, 12)]
    return cases


def field_cases(seeds: tuple[int, ...], quick: bool = False) -> list[FieldCase]:
    """Every case for every seed (``quick``: a subset of the classes, 6 hops, the first seed)."""
    hops = 6 if quick else 10
    seeds = seeds[:1] if quick else seeds
    return [FieldCase(name, group, conditions, seed, hops)
            for seed in seeds for name, group, conditions in _groups(quick)]


__all__ = ["ACTUATOR_FORCE_MAX", "REPORT_SEEDS", "RUN_END_MARGIN", "SEED_SETS", "THRESHOLD",
           "TUNE_SEEDS",
           "FieldCase", "FieldConditions", "field_cases"]
