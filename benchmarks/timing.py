"""Timing primitives shared by every benchmark section: statistics, real-time hygiene, the machine.

Every figure is a :class:`Figure`: median / p99 / max of many timed repetitions (after warm-up) in
one unit, with the id of the baseline it is compared against (measured in the same run). Timed
loops run inside :func:`quiet_collector` (``gc.collect()`` then ``gc.disable()``), with the
process pinned to one core by :func:`pin_to_one_core` and time taken with
``time.perf_counter_ns`` into preallocated arrays (``docs/background.md`` section 4).
"""

from __future__ import annotations

import gc
import importlib.metadata
import os
import platform
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Figure:
    """One measured distribution.

    Attributes:
        id: unique dotted name, e.g. ``model.linearised.compiled``.
        label: what was timed (one line, for the table).
        unit: unit of median / p99 / max (``us``, ``us/frame``, ...).
        median, p99, max: statistics over ``repetitions`` samples.
        repetitions: timed samples after warm-up.
        warm_up: untimed (or discarded) repetitions before them.
        baseline: id of the figure this one is compared with (same run), or None.
        load_average: 1-minute load average when the figure was taken.
    """

    id: str
    label: str
    unit: str
    median: float
    p99: float
    max: float
    repetitions: int
    warm_up: int
    baseline: str | None = None
    load_average: float = field(default_factory=lambda: os.getloadavg()[0])

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class Scalar:
    """One derived number (a ratio, a real-time factor): ``value`` in ``unit``."""

    id: str
    label: str
    value: float
    unit: str

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class Goal:
    """A goal of issue 7: ``value`` (of figure/scalar ``source``) compared with ``limit``."""

    id: str
    text: str
    source: str
    value: float
    limit: float
    comparison: str   # "<=" or ">="

    @property
    def met(self) -> bool:
        return self.value <= self.limit if self.comparison == "<=" else self.value >= self.limit

    def as_dict(self) -> dict:
        return {**asdict(self), "met": bool(self.met)}


def figure(id_: str, label: str, samples: np.ndarray | Sequence[float], unit: str, warm_up: int,
           baseline: str | None = None, scale: float = 1.0) -> Figure:
    """A :class:`Figure` from raw samples multiplied by ``scale`` (e.g. ns -> us: 1e-3)."""
    values = np.asarray(samples, dtype=float) * scale
    if values.size == 0:
        raise ValueError(f"{id_}: no samples")
    return Figure(id_, label, unit, float(np.median(values)), float(np.percentile(values, 99)),
                  float(values.max()), int(values.size), int(warm_up), baseline)


def time_calls(call: Callable[[int], object], repetitions: int, warm_up: int) -> np.ndarray:
    """Nanoseconds of ``call(i)`` for i = 0 .. repetitions-1, after ``warm_up`` untimed calls
    (``call(i % repetitions)``), in a preallocated array with the collector off."""
    samples = np.empty(repetitions, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(warm_up):
        call(i % repetitions)
    with quiet_collector():
        for i in range(repetitions):
            start = clock()
            call(i)
            samples[i] = clock() - start
    return samples


@contextmanager
def quiet_collector() -> Iterator[None]:
    """Collect once, then keep the cyclic garbage collector off inside the block."""
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def pin_to_one_core() -> int | None:
    """Pin this process (and the threads it starts later) to the last allowed core; returns the
    core, or None if the platform does not allow it."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    try:
        core = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {core})
        return core
    except OSError:
        return None


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def _command_output(args: list[str], cwd: Path | None = None) -> str | None:
    if shutil.which(args[0]) is None:
        return None
    try:
        proc = subprocess.run(args, capture_output=True, text=True, timeout=10, cwd=cwd)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return proc.stdout.strip().splitlines()[0] if proc.returncode == 0 and proc.stdout else None


def cpu_model() -> str | None:
    """``model name`` of the first CPU in /proc/cpuinfo (None elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        return None
    return None


def machine_info() -> dict:
    """Who measured on what: CPU, core counts, load, versions, commit (load at the start)."""
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "cpu_model": cpu_model(),
        "nproc": os.cpu_count(),
        "allowed_cores": affinity,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "versions": {name: _version(name) for name in ("numpy", "scipy", "casadi", "fmpy",
                                                       "pythonfmu")},
        "gcc": _command_output(["gcc", "--version"]),
        "git_commit": _command_output(["git", "rev-parse", "HEAD"], cwd=ROOT),
        "git_dirty": bool(_command_output(["git", "status", "--porcelain"], cwd=ROOT)),
        "load_average_start": list(os.getloadavg()),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
