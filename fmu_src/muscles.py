"""Muscle-tendon parameter sets with their sources.

gait2392: Delp 1990 / Anderson & Pandy values as in OpenSim ``gait2392_thelen2003muscle.osim``
(opensim-models), right side. Rajagopal 2016: ``Rajagopal2016.osim`` (Millard2012EquilibriumMuscle).
The lumped triceps surae for hopping sums F0 of SOL+MG+LG and takes F0-weighted means of the
lengths and the pennation angle (``docs/background.md`` section 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from fmu_src.checks import bounded, check_fields


@dataclass(frozen=True)
class MuscleParameters:
    """Hill-type muscle-tendon unit parameters.

    Attributes:
        name: muscle name.
        max_isometric_force: F0 [N].
        optimal_fiber_length: l_opt [m].
        tendon_slack_length: l_Ts [m].
        pennation_angle: pennation at optimal fibre length alpha_0 [rad].
        max_contraction_velocity: v_max [optimal fibre lengths per second].
        source: where the numbers come from.
    """

    # upper bounds far above any human muscle (a lumped triceps surae is about 6-11 kN,
    # fibres 0.03-0.1 m, tendons 0.1-0.4 m), but low enough to refuse nonsense by name
    name: str
    max_isometric_force: float = bounded(low=0.0, high=1e5, unit="N")
    optimal_fiber_length: float = bounded(low=0.0, high=1.0, unit="m")
    tendon_slack_length: float = bounded(low=0.0, high=2.0, unit="m")
    pennation_angle: float = bounded(low=0.0, high=1.2, unit="rad", low_inclusive=True)
    max_contraction_velocity: float = bounded(10.0, low=0.0, high=100.0, unit="1/s")
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def fiber_width(self) -> float:
        """Constant fibre thickness w = l_opt sin(alpha_0) [m] (constant-thickness pennation)."""
        return self.optimal_fiber_length * math.sin(self.pennation_angle)

    def with_(self, **changes) -> MuscleParameters:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


_GAIT2392 = "OpenSim gait2392_thelen2003muscle.osim (Delp 1990; Anderson & Pandy 1999), right side"
_RAJAGOPAL = "OpenSim Rajagopal2016.osim (Rajagopal et al. 2016), right side"

#: gait2392 muscles: F0 [N], l_opt [m], l_Ts [m], alpha_0 [rad].
GAIT2392: dict[str, MuscleParameters] = {
    p.name: p for p in (
        MuscleParameters("SOL", 3549.0, 0.050, 0.250, 0.43633, 10.0, _GAIT2392),
        MuscleParameters("MG", 1558.0, 0.060, 0.390, 0.29671, 10.0, _GAIT2392),
        MuscleParameters("LG", 683.0, 0.064, 0.380, 0.13963, 10.0, _GAIT2392),
        MuscleParameters("TA", 905.0, 0.098, 0.223, 0.08727, 10.0, _GAIT2392),
        MuscleParameters("PB", 435.0, 0.050, 0.161, 0.08727, 10.0, _GAIT2392),
        MuscleParameters("PL", 943.0, 0.049, 0.345, 0.17453, 10.0, _GAIT2392),
        MuscleParameters("PT", 180.0, 0.079, 0.100, 0.22689, 10.0, _GAIT2392),
    )
}

#: Rajagopal 2016 muscles (no peroneus tertius in that model).
RAJAGOPAL2016: dict[str, MuscleParameters] = {
    p.name: p for p in (
        MuscleParameters("SOL", 6194.84, 0.0440, 0.27676, 0.38143, 10.0, _RAJAGOPAL),
        MuscleParameters("MG", 3115.51, 0.0510, 0.39872, 0.16568, 10.0, _RAJAGOPAL),
        MuscleParameters("LG", 1575.06, 0.0588, 0.37607, 0.21023, 10.0, _RAJAGOPAL),
        MuscleParameters("TA", 1227.45, 0.0683, 0.24046, 0.19518, 10.0, _RAJAGOPAL),
        MuscleParameters("PB", 521.20, 0.0454, 0.14753, 0.20524, 10.0, _RAJAGOPAL),
        MuscleParameters("PL", 1115.37, 0.0508, 0.33222, 0.24795, 10.0, _RAJAGOPAL),
    )
}

#: OpenSim names of the gait2392 muscles (for reading data and geometry).
OPENSIM_NAMES = {"SOL": "soleus_r", "MG": "med_gas_r", "LG": "lat_gas_r", "TA": "tib_ant_r",
                 "PB": "per_brev_r", "PL": "per_long_r", "PT": "per_tert_r"}

PARAMETER_SETS: dict[str, dict[str, MuscleParameters]] = {
    "gait2392": GAIT2392, "rajagopal2016": RAJAGOPAL2016,
}


def lumped(muscles: list[MuscleParameters], name: str = "triceps_surae") -> MuscleParameters:
    """One MTU standing for several in parallel: summed F0, F0-weighted lengths and pennation."""
    if not muscles:
        raise ValueError("lumped: muscles must not be empty (allowed: one or more MuscleParameters)")
    total = sum(m.max_isometric_force for m in muscles)

    def weighted(attr: str) -> float:
        return sum(m.max_isometric_force * getattr(m, attr) for m in muscles) / total

    return MuscleParameters(
        name, total, weighted("optimal_fiber_length"), weighted("tendon_slack_length"),
        weighted("pennation_angle"), weighted("max_contraction_velocity"),
        "F0-weighted lump of " + ", ".join(m.name for m in muscles) + " from "
        + (muscles[0].source or "the given sets"),
    )


def triceps_surae(parameter_set: str = "gait2392") -> MuscleParameters:
    """The lumped triceps surae (SOL + MG + LG) of a parameter set; gait2392 gives about
    5790 N, 0.0543 m, 0.303 m, 0.364 rad (the hopping default)."""
    if parameter_set not in PARAMETER_SETS:
        raise ValueError(f"parameter_set = {parameter_set!r} is unknown "
                         f"(allowed: {', '.join(PARAMETER_SETS)})")
    muscles = PARAMETER_SETS[parameter_set]
    return lumped([muscles["SOL"], muscles["MG"], muscles["LG"]])


def muscle(name: str, parameter_set: str = "gait2392") -> MuscleParameters:
    """One muscle by its short name (SOL, MG, LG, TA, PB, PL, PT) from a parameter set."""
    if parameter_set not in PARAMETER_SETS:
        raise ValueError(f"parameter_set = {parameter_set!r} is unknown "
                         f"(allowed: {', '.join(PARAMETER_SETS)})")
    muscles = PARAMETER_SETS[parameter_set]
    if name not in muscles:
        raise ValueError(f"muscle = {name!r} is not in {parameter_set} "
                         f"(allowed: {', '.join(muscles)})")
    return muscles[name]
