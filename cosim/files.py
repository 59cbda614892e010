"""The files every command writes: the output folder, checked before the work, and strict JSON.

- :func:`output_folder` creates a command's ``--out`` folder and proves that a file can be made
  in it, so that a read-only or unusable folder is one ``error:`` line *before* minutes of work,
  not a traceback after it.
- :func:`json_text` is :func:`json.dumps` for the project's JSON files: a number that is not
  finite (a solve time of a controller without one, a rate of zero points) is written as
  ``null``, so every file is valid JSON (RFC 8259 has no NaN or Infinity).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from cosim.errors import UserError


class OutputFolderError(UserError):
    """The output folder cannot be created or written."""


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def output_folder(path: Path | str, what: str = "output folder") -> Path:
    """``path`` created if needed and shown to be writable (a file is made in it and removed);
    an :class:`OutputFolderError` naming the folder and the reason otherwise."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise OutputFolderError(f"{what} {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputFolderError(f"cannot create {what} {folder}: {_reason(exc)}") from None
    try:
        handle, probe = tempfile.mkstemp(prefix=".write-check-", dir=folder)
    except OSError as exc:
        raise OutputFolderError(f"{what} {folder} is not writable: {_reason(exc)}") from None
    os.close(handle)
    os.unlink(probe)
    return folder


def output_file_folder(path: Path | str, what: str = "output file") -> Path:
    """:func:`output_folder` of the folder that will hold the file ``path``; returns ``path``."""
    file = Path(path)
    if file.is_dir():
        raise OutputFolderError(f"{what} {file} is a folder")
    output_folder(file.parent if str(file.parent) else Path("."), f"the folder of the {what}")
    return file


def finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float (at any depth of dicts, lists, tuples) as None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: finite_or_none(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(item) for item in value]
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", None) == 0:
        return finite_or_none(value.item())   # a numpy scalar
    return value


def json_text(data: Any, indent: int | None = 2) -> str:
    """Strict JSON of ``data`` (non-finite numbers as ``null``), with a final newline."""
    return json.dumps(finite_or_none(data), indent=indent, allow_nan=False) + "\n"


def write_json(path: Path | str, data: Any, indent: int | None = 2) -> Path:
    """Write :func:`json_text` of ``data`` to ``path`` (UTF-8); returns the path."""
    path = Path(path)
    path.write_text(json_text(data, indent), encoding="utf-8")
    return path


__all__ = ["OutputFolderError", "finite_or_none", "json_text", "output_file_folder",
           "output_folder", "write_json"]
