"""A run's ``metrics.csv``: one row per iteration, every column any row has, written so that a kill leaves the
file whole (the columns: ``docs/metrics.md``)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

__all__ = ["MetricsFile", "write_metrics"]


def _csv_value(key: str, value):
    """A metric as written to metrics.csv: floats to 7 significant digits (what float32 training numbers carry),
    wall-clock seconds (``*_s``) to 4; ints and text as they are."""
    if isinstance(value, float) and not isinstance(value, bool):
        return format(value, ".4g" if key.endswith("_s") else ".7g")
    return value


def write_metrics(path: Path, rows: list[dict]) -> None:
    """Rewrites metrics.csv with every column any row has (rows are few; the file stays whole)."""
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        w.writerows({k: _csv_value(k, v) for k, v in row.items()} for row in rows)
    os.replace(tmp, path)


class MetricsFile:
    """metrics.csv during a run: appended to while the rows keep its columns, rewritten whole
    (:func:`write_metrics`) when a row brings a new one, or when the rows are not those already written plus
    new ones (the same file as a whole rewrite after every row, without its cost growing with the run)."""

    def __init__(self, path: Path):
        self.path = path
        self._columns: list[str] | None = None
        self._written: list[dict] = []

    def write(self, rows: list[dict]) -> None:
        k = len(self._written)
        new = rows[k:]
        if (
            self._columns is None
            or len(rows) < k
            or any(a is not b for a, b in zip(rows, self._written))
            or any(key not in self._columns for row in new for key in row)
        ):
            write_metrics(self.path, rows)
            self._columns = []
            for row in rows:
                self._columns += [c for c in row if c not in self._columns]
        elif new:
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, fieldnames=self._columns, restval="").writerows(
                    {c: _csv_value(c, v) for c, v in row.items()} for row in new
                )
        self._written = list(rows)
