"""Muscle-tendon unit lengths from the gait2392 OpenSim model (``opensim`` wheel).

The model is loaded without its display geometry; per frame the joint coordinates are set, the
state realised to position and ``Muscle.getLength`` read. This runs in a child process
(:mod:`cosim.studies.validation.opensim_worker`, see there why). 6000 frames of four muscles take about a
second, so no surrogate polynomial is needed; results are cached in memory per (model file,
coordinates), because every model of the study reuses the same lengths.
"""

from __future__ import annotations

import hashlib
import importlib.util
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from cosim.defaults import EXIT_UNAVAILABLE
from cosim.master import interrupts
from cosim.studies.validation.errors import ValidationInputError
from cosim.studies.validation.storage import Storage
from fmu_src.muscles import OPENSIM_NAMES

WORKER = Path(__file__).with_name("opensim_worker.py")
#: A generous bound for one OpenSim job [s]; a hung child must not hang the study.
WORKER_TIMEOUT = 600.0

_CACHE: dict[str, dict[str, np.ndarray]] = {}


class OpenSimError(ValidationInputError):
    """OpenSim is missing or failed on the given model or data."""


class OpenSimUnavailable(OpenSimError):
    """The ``opensim`` package is not installed (a dependency only where its wheels exist)."""

    exit_code = EXIT_UNAVAILABLE


def require_opensim() -> None:
    """Raise :class:`OpenSimUnavailable` if this Python cannot import ``opensim`` (looked up,
    not imported: its bundled CasADi clashes with the project's)."""
    if importlib.util.find_spec("opensim") is None:
        raise OpenSimUnavailable(
            "the validation study needs the opensim package, which is not installed: its 4.6 "
            "wheels exist for Python 3.11-3.13 on Linux x86_64 and Windows (pip install "
            "opensim==4.6)")


def run_opensim_job(job: str, inputs: Mapping[str, object], timeout: float = WORKER_TIMEOUT
                    ) -> dict[str, np.ndarray]:
    """Run one job of :mod:`cosim.studies.validation.opensim_worker` in a child Python and return its
    arrays; failures raise :class:`OpenSimError` with the child's message."""
    require_opensim()
    with tempfile.TemporaryDirectory(prefix="tfnmpc-opensim-") as tmp:
        source, target = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(source, **{k: np.asarray(v) for k, v in inputs.items()})
        try:
            # the child never gets a Ctrl-C (sent to the whole process group): it finishes its
            # job, and this process is interrupted after it, so no process ends by the signal
            with interrupts.deferred(), interrupts.kept_from_new_processes():
                done = subprocess.run([sys.executable, str(WORKER), job, str(source), str(target)],
                                      capture_output=True, text=True, timeout=timeout, check=False)
        except subprocess.TimeoutExpired:
            raise OpenSimError(f"OpenSim job {job!r} took longer than {timeout:g} s") from None
        if done.returncode != 0 or not target.is_file():
            last = (done.stderr.strip().splitlines() or ["no output"])[-1]
            raise OpenSimError(f"OpenSim job {job!r} failed: {last}")
        with np.load(target, allow_pickle=False) as data:
            outputs = {k: data[k] for k in data.files}
    if "error" in outputs:
        raise OpenSimError(f"OpenSim job {job!r} failed: {outputs['error']}")
    return outputs


def _key(model_path: Path, names: Sequence[str], coordinates: Mapping[str, np.ndarray]) -> str:
    digest = hashlib.sha1()
    digest.update(str(model_path.resolve()).encode())
    digest.update(str(model_path.stat().st_mtime_ns).encode())
    for name in names:
        digest.update(name.encode())
    for name in sorted(coordinates):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(coordinates[name], dtype=float).tobytes())
    return digest.hexdigest()


def mtu_lengths(model_path: str | Path, coordinates: Mapping[str, np.ndarray],
                muscles: Sequence[str] = ("SOL", "MG", "LG", "TA")) -> dict[str, np.ndarray]:
    """MTU lengths [m] per frame for short muscle names (``fmu_src.muscles.OPENSIM_NAMES``).

    ``coordinates`` maps model coordinate names to per-frame values in model units (rotational
    [rad], translational [m]), all of the same length; coordinates not given keep their defaults.
    """
    model_path = Path(model_path)
    if not model_path.is_file():
        raise ValidationInputError(f"OpenSim model not found: {model_path}")
    frames = {len(v) for v in coordinates.values()}
    if len(frames) != 1:
        raise ValueError(f"coordinate series have different lengths: {sorted(frames)}")
    unknown = [m for m in muscles if m not in OPENSIM_NAMES]
    if unknown:
        raise ValidationInputError(f"unknown muscle(s) {unknown} (allowed: {', '.join(OPENSIM_NAMES)})")
    key = _key(model_path, muscles, coordinates)
    if key not in _CACHE:
        names = list(coordinates)
        out = run_opensim_job("lengths", {
            "model_path": str(model_path), "coordinate_names": np.array(names),
            "coordinate_values": np.vstack([np.asarray(coordinates[n], dtype=float) for n in names]),
            "muscle_names": np.array([OPENSIM_NAMES[m] for m in muscles])})
        _CACHE[key] = {m: out["lengths"][i] for i, m in enumerate(muscles)}
    return {m: v.copy() for m, v in _CACHE[key].items()}


def rotational_coordinates(model_path: str | Path) -> dict[str, bool]:
    """Coordinate name -> True if rotational (rad), False if translational (m)."""
    out = run_opensim_job("motion_types", {"model_path": str(model_path)})
    return {str(n): bool(r) for n, r in zip(out["names"], out["rotational"], strict=True)}


def coordinates_from_storage(model_path: str | Path, table: Storage,
                             names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Coordinate series in model units from an IK table: degrees to radians for rotational
    coordinates when the table says ``inDegrees=yes``; translations stay in metres.

    ``names`` selects coordinates (default: every table column that the model has).
    """
    kinds = rotational_coordinates(model_path)
    chosen = list(names) if names is not None else [c for c in table.labels[1:] if c in kinds]
    missing = [c for c in chosen if c not in kinds]
    if missing:
        raise ValidationInputError(f"coordinate(s) {missing} are not in {Path(model_path).name}")
    result = {}
    for name in chosen:
        values = table.column(name).astype(float)
        result[name] = np.radians(values) if (kinds[name] and table.in_degrees) else values
    return result
