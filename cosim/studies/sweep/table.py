"""``sweep.csv``: rows appended and flushed as points finish, resumable."""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from cosim.errors import UserError
from cosim.studies.sweep.plan import PlannedPoint

TABLE_FILE = "sweep.csv"


def _cell(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return "" if value is None else str(value)


class Table:
    """``sweep.csv``: the header is fixed when the file is made; rows are appended and flushed."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path = path
        self.columns = columns
        self.rows: list[dict[str, str]] = []
        if path.exists():
            with open(path, newline="", encoding="utf-8") as handle:
                reader = csv.DictReader(handle)
                if reader.fieldnames != columns:
                    raise UserError(f"{path} has other columns (a sweep over other parameters or "
                                    f"by another version); choose another --out")
                rows = list(reader)
            # a sweep killed while writing leaves a cut last line: drop it (the point runs again)
            complete = [row for row in rows if None not in row and None not in row.values()]
            if rows and not path.read_bytes().endswith(b"\n"):
                complete = [row for row in complete if row is not rows[-1]]
            self.rows = rows
            if len(complete) != len(rows):
                self._rewrite(complete)

    def done(self, retry_failed: bool) -> set[str]:
        return {row["point_id"] for row in self.rows
                if row["status"] == "ok" or not retry_failed}

    def drop_failed(self, ids: set[str]) -> None:
        """Remove the failed rows of these points (they are run again)."""
        kept = [row for row in self.rows if not (row["status"] != "ok" and row["point_id"] in ids)]
        if len(kept) != len(self.rows):
            self._rewrite(kept)

    def _rewrite(self, rows: list[dict[str, str]]) -> None:
        self.rows = rows
        temporary = self.path.with_suffix(".csv.tmp")
        with open(temporary, "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, self.columns)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(temporary, self.path)

    @contextmanager
    def appender(self) -> Iterator[Callable[[dict[str, object]], None]]:
        """Yields ``append(row)``, which writes and flushes one row (header first if new)."""
        new = not self.path.exists()
        with open(self.path, "a", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, self.columns, extrasaction="ignore")
            if new:
                writer.writeheader()
                handle.flush()

            def append(row: dict[str, object]) -> None:
                cells = {name: _cell(row.get(name)) for name in self.columns}
                writer.writerow(cells)
                handle.flush()
                self.rows.append(cells)

            yield append


def table_row(point: PlannedPoint, result: dict[str, object], digest: str) -> dict[str, object]:
    task = point.task
    return {**result, **point.inputs, "point_id": task.point_id, "duration_s": task.duration,
            "step_s": task.step, "order": task.order, "fmu_digest": digest}


__all__ = ["TABLE_FILE", "Table", "table_row"]
