"""Reader for OpenSim storage files (``.sto``, ``.mot``).

Layout: free header lines (the first is usually the file's name), ``key=value`` lines such as
``nRows``, ``nColumns``, ``inDegrees``, ``version``, ending with a line ``endheader``; then one line
of column labels (the first is ``time``) and one line of numbers per row, separated by tabs or
spaces. Older SIMM ``.mot`` files say ``datarows N`` / ``datacolumns N`` instead of ``nRows=N`` /
``nColumns=N``; both are read. Any inconsistency (missing ``endheader``, a row of the wrong width, a
non-number, row count or column count different from the header, time not increasing) raises
:class:`StorageFormatError` with the file and line number, because a silently mis-parsed angle or
envelope would corrupt every number of the study downstream.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.studies.validation.errors import ValidationInputError


class StorageFormatError(ValidationInputError, ValueError):
    """A storage file that does not follow the format (message names the file and the line)."""


@dataclass(frozen=True)
class Storage:
    """One storage table.

    Attributes:
        name: the first header line (e.g. ``Coordinates``), or ``""``.
        header: ``key=value`` header entries, keys as written (e.g. ``nRows``, ``inDegrees``).
        labels: column labels, the first is the time column.
        data: (rows, columns) array of floats; column 0 is time [s].
        path: the file it was read from (``None`` for text).
    """

    name: str
    header: dict[str, str]
    labels: tuple[str, ...]
    data: np.ndarray
    path: Path | None = field(default=None, compare=False)

    @property
    def in_degrees(self) -> bool:
        """True if rotational values are in degrees (``inDegrees=yes``); OpenSim's default is no."""
        return self.header.get("inDegrees", "no").strip().lower() in ("yes", "true", "1")

    @property
    def time(self) -> np.ndarray:
        """The time column [s]."""
        return self.data[:, 0]

    @property
    def sample_rate(self) -> float:
        """Mean sampling rate [Hz]."""
        t = self.time
        return (t.size - 1) / (t[-1] - t[0])

    def has(self, label: str) -> bool:
        return label in self.labels

    def column(self, label: str) -> np.ndarray:
        """The column named ``label`` (as stored: degrees stay degrees)."""
        try:
            index = self.labels.index(label)
        except ValueError:
            where = f" in {self.path}" if self.path else ""
            raise ValidationInputError(
                f"column {label!r} not found{where} (columns: {', '.join(self.labels[1:])})"
            ) from None
        return self.data[:, index]

    def window(self, start: float, stop: float) -> Storage:
        """Rows with start <= time <= stop [s]."""
        keep = (self.time >= start - 1e-9) & (self.time <= stop + 1e-9)
        return Storage(self.name, dict(self.header), self.labels, self.data[keep], self.path)


def _header_count(header: dict[str, str], keys: tuple[str, ...], source: str) -> int | None:
    for key in keys:
        if key in header:
            try:
                return int(header[key])
            except ValueError:
                raise StorageFormatError(f"{source}: header {key}={header[key]!r} is not an "
                                         "integer") from None
    return None


def parse_storage(text: str, source: str = "<text>", path: Path | None = None) -> Storage:
    """Parse the text of a storage file; ``source`` names it in error messages."""
    lines = text.splitlines()
    header: dict[str, str] = {}
    name = ""
    end = None
    for number, raw in enumerate(lines):
        line = raw.strip()
        if line.lower() == "endheader":
            end = number
            break
        if number == 0 and "=" not in line:
            name = line
            continue
        if "=" in line:
            key, _, value = line.partition("=")
            header[key.strip()] = value.strip()
        else:
            # SIMM .mot: "datarows 100", "datacolumns 5"
            parts = line.split()
            if len(parts) == 2 and parts[0].lower() in ("datarows", "datacolumns"):
                header[parts[0].lower()] = parts[1]
    if end is None:
        raise StorageFormatError(f"{source}: no 'endheader' line (not an OpenSim storage file)")

    body = [(n, ln) for n, ln in enumerate(lines[end + 1:], start=end + 2) if ln.strip()]
    if not body:
        raise StorageFormatError(f"{source}: no column labels after 'endheader'")
    label_line, label_text = body[0]
    # labels are tab separated (they may contain spaces in old files); fall back to whitespace
    labels = [s.strip() for s in label_text.split("\t") if s.strip()] if "\t" in label_text \
        else label_text.split()
    if not labels or labels[0].lower() != "time":
        raise StorageFormatError(f"{source}:{label_line}: first column label is "
                                 f"{labels[0] if labels else '(none)'!r}, expected 'time'")
    if len(set(labels)) != len(labels):
        duplicates = sorted({s for s in labels if labels.count(s) > 1})
        raise StorageFormatError(f"{source}:{label_line}: duplicate column labels {duplicates}")

    n_columns = _header_count(header, ("nColumns", "datacolumns"), source)
    if n_columns is not None and n_columns != len(labels):
        raise StorageFormatError(f"{source}:{label_line}: header says {n_columns} columns, the "
                                 f"label line has {len(labels)}")

    rows = np.empty((len(body) - 1, len(labels)))
    for i, (line_number, row_text) in enumerate(body[1:]):
        fields = row_text.split()
        if len(fields) != len(labels):
            raise StorageFormatError(f"{source}:{line_number}: {len(fields)} values, expected "
                                     f"{len(labels)}")
        try:
            rows[i] = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise StorageFormatError(f"{source}:{line_number}: {bad!r} is not a number") from None

    n_rows = _header_count(header, ("nRows", "datarows"), source)
    if n_rows is not None and n_rows != rows.shape[0]:
        raise StorageFormatError(f"{source}: header says {n_rows} rows, the file has "
                                 f"{rows.shape[0]}")
    if rows.shape[0] == 0:
        raise StorageFormatError(f"{source}: no data rows")
    if not np.all(np.isfinite(rows[:, 0])) or np.any(np.diff(rows[:, 0]) <= 0):
        raise StorageFormatError(f"{source}: the time column is not strictly increasing")
    return Storage(name, header, tuple(labels), rows, path)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_storage(path: str | Path) -> Storage:
    """Read an OpenSim ``.sto``/``.mot`` file; missing or malformed files raise
    :class:`ValidationInputError` / :class:`StorageFormatError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise ValidationInputError(f"storage file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValidationInputError(f"cannot read storage file {path}: {exc}") from None
    return parse_storage(text, str(path), path)
