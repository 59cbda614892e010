"""The points of a sweep: every combination of the grid, its id and its table columns."""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from cosim.studies.sweep.grid import ALIASES, STANDARD_INPUTS, Axis, Parameter
from fmu_src.fmi.slave import read_build_info

if TYPE_CHECKING:  # the worker module imports dask and fmpy: not needed to plan a grid
    from cosim.studies.sweep.worker import SweepPoint


def fmu_digest(plant: Path, controller: Path | None) -> str:
    """A short digest of the FMUs' sources (their build digest, else the files' bytes)."""
    parts = []
    for path in (plant, controller):
        if path is None:
            parts.append("none")
            continue
        info = read_build_info(path) or {}
        parts.append(str(info.get("digest") or hashlib.sha256(path.read_bytes()).hexdigest()))
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def input_columns(axes: list[Axis]) -> list[str]:
    return [*STANDARD_INPUTS, *(a.column for a in axes if a.column not in STANDARD_INPUTS)]


def table_columns(axes: list[Axis]) -> list[str]:
    from cosim.studies.sweep.worker import FIGURE_COLUMNS, RUN_COLUMNS

    return ["point_id", *input_columns(axes), "duration_s", "step_s", "order", "fmu_digest",
            "status", "error", *FIGURE_COLUMNS, *RUN_COLUMNS]


def point_id(inputs: dict[str, object], duration: float, step: float, order: str,
             digest: str) -> str:
    record = {"inputs": inputs, "duration": duration, "step": step, "order": order,
              "fmus": digest}
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class PlannedPoint:
    """A grid point: its table inputs and the task that computes it."""

    inputs: dict[str, object]
    task: SweepPoint


def plan_points(axes: list[Axis], parameters: dict[str, Parameter], duration: float,
                step: float, order: str, digest: str) -> list[PlannedPoint]:
    """Every combination of the axes (first axis slowest), with the standard inputs filled in."""
    from cosim.studies.sweep.worker import SweepPoint

    defaults = {}
    for column in input_columns(axes):
        parameter = parameters.get(ALIASES.get(column, column))
        defaults[column] = parameter.default if parameter is not None else ""
    points = []
    for values in itertools.product(*(a.values for a in axes)):
        inputs = dict(defaults)
        start_values = {}
        for axis, value in zip(axes, values, strict=True):
            inputs[axis.column] = value
            start_values[axis.variable] = value
        key = point_id(inputs, duration, step, order, digest)
        points.append(PlannedPoint(inputs, SweepPoint(key, start_values, duration, step, order)))
    return points


__all__ = ["PlannedPoint", "fmu_digest", "input_columns", "plan_points", "point_id",
           "table_columns"]
