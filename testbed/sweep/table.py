"""The results table of a sweep: one row per point, written as points finish.

Rows are kept in memory only until the next flush (every ``flush_rows`` rows or ``flush_s``
seconds), which appends them to the folder as a small Parquet part (``parts/part-*.parquet``);
an interrupted sweep loses at most the rows of one flush. At the end (and on Ctrl-C)
:meth:`ResultsTable.consolidate` merges everything into ``results.parquet`` and writes
``results.csv`` beside it for spreadsheets. Columns may differ between rows (a failed point has
no report; scenarios report different entries), so tables are merged on the union of the
columns, a column whose types disagree becoming float (numbers) or text.

A row holds the point's parameters (its axis keys), the seed, ``status`` (``ok`` or ``error``
with ``error``), every scalar of the run's ``report.json`` (nested entries under dotted names,
e.g. ``loop_delay_s.p95``, ``robots.2.inherent_delay_s.max``), the point's wall time on the
worker, the worker, and the package version and source hash. A point is done for
:meth:`ResultsTable.done` when a row of it with status ``ok`` and the current source hash exists:
a rerun skips it, and runs again what failed or came from other sources.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any, Iterable

RESULTS = "results.parquet"
CSV = "results.csv"
PARTS = "parts"


def flatten_report(report: dict, prefix: str = "") -> dict:
    """Every scalar of a report, nested ones under dotted names; lists of scalars are left out
    (they are not scalars), lists of tables are numbered from 1 (``robots.1.saturated_fraction``)."""
    out: dict[str, Any] = {}
    for key, value in report.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_report(value, name + "."))
        elif isinstance(value, (list, tuple)):
            if value and all(isinstance(v, dict) for v in value):
                for i, item in enumerate(value, start=1):
                    out.update(flatten_report(item, f"{name}.{i}."))
        elif value is None or isinstance(value, (bool, int, float, str)):
            out[name] = value
        elif hasattr(value, "item"):  # a numpy scalar
            out[name] = value.item()
    return out


def _column(values: list):
    import pyarrow as pa

    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
        if all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values):
            return pa.array([None if v is None else float(v) for v in values], pa.float64())
        return pa.array([None if v is None else str(v) for v in values], pa.string())


def rows_to_table(rows: list[dict]):
    """A pyarrow table over the union of the rows' keys (missing entries null)."""
    import pyarrow as pa

    names = list(dict.fromkeys(k for row in rows for k in row))
    return pa.table({name: _column([row.get(name) for row in rows]) for name in names})


def merge_tables(tables: list):
    """Concatenate tables with different columns: union of the columns, types reconciled."""
    import pyarrow as pa

    tables = [t for t in tables if t.num_rows]
    if not tables:
        return pa.table({})
    names = list(dict.fromkeys(n for t in tables for n in t.column_names))
    target = {}
    for name in names:
        kinds = {t.schema.field(name).type for t in tables if name in t.column_names} - {pa.null()}
        if len(kinds) <= 1:
            target[name] = kinds.pop() if kinds else pa.null()
        elif all(pa.types.is_integer(k) or pa.types.is_floating(k) or pa.types.is_boolean(k) for k in kinds):
            target[name] = pa.float64()
        else:
            target[name] = pa.string()
    out = []
    for t in tables:
        columns = {}
        for name in names:
            if name in t.column_names:
                column = t.column(name)
                columns[name] = column if column.type == target[name] else column.cast(target[name])
            else:
                columns[name] = pa.nulls(t.num_rows, target[name])
        out.append(pa.table(columns))
    return pa.concat_tables(out)


def read_results(folder: str | Path, dedupe: bool = True):
    """The whole table of a sweep folder (consolidated file and parts); with ``dedupe`` the last
    row of each point only (a point that failed and later succeeded keeps its success)."""
    import pyarrow.parquet as pq

    folder = Path(folder)
    files = ([folder / RESULTS] if (folder / RESULTS).is_file() else []) + sorted((folder / PARTS).glob("part-*.parquet"))
    table = merge_tables([pq.read_table(f) for f in files])
    if dedupe and table.num_rows and "point_id" in table.column_names:
        ids = table.column("point_id").to_pylist()
        last = {pid: i for i, pid in enumerate(ids)}
        keep = sorted(last.values())
        if len(keep) < len(ids):
            table = table.take(keep)
    return table


class ResultsTable:
    """Append rows as points finish; ``done(source_hash)`` lists the points a rerun skips."""

    def __init__(self, folder: str | Path, flush_rows: int = 200, flush_s: float = 5.0) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / PARTS).mkdir(exist_ok=True)
        self.flush_rows = flush_rows
        self.flush_s = flush_s
        self._pending: list[dict] = []
        self._last_flush = time.monotonic()
        self._written = 0

    def done(self, source_hash: str) -> set[str]:
        """Ids of points with a successful row from the same sources."""
        table = read_results(self.folder, dedupe=False)
        if not table.num_rows or "point_id" not in table.column_names:
            return set()
        ids = table.column("point_id").to_pylist()
        status = table.column("status").to_pylist()
        hashes = table.column("source_hash").to_pylist() if "source_hash" in table.column_names else [None] * len(ids)
        return {p for p, s, h in zip(ids, status, hashes) if s == "ok" and h == source_hash}

    def add(self, row: dict) -> None:
        self._pending.append(row)
        if len(self._pending) >= self.flush_rows or time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Write the pending rows as one Parquet part (atomically: a part is whole or absent)."""
        import pyarrow.parquet as pq

        self._last_flush = time.monotonic()
        if not self._pending:
            return
        path = self.folder / PARTS / f"part-{time.time_ns():020d}-{os.getpid()}.parquet"
        tmp = path.with_suffix(".tmp")
        pq.write_table(rows_to_table(self._pending), tmp)
        os.replace(tmp, path)
        self._written += len(self._pending)
        self._pending = []

    def consolidate(self) -> int:
        """Merge everything into results.parquet, write results.csv; returns the number of rows."""
        import pyarrow.parquet as pq

        self.flush()
        parts = sorted((self.folder / PARTS).glob("part-*.parquet"))
        table = read_results(self.folder, dedupe=True)
        if not table.num_rows:
            return 0
        tmp = self.folder / (RESULTS + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.folder / RESULTS)
        for part in parts:  # after the merged file is in place: a crash here leaves duplicates, which dedupe drops
            part.unlink(missing_ok=True)
        write_csv(table, self.folder / CSV)
        return table.num_rows


def write_csv(table, path: Path) -> None:
    import pyarrow.csv as pacsv

    tmp = path.with_suffix(".csv.tmp")
    pacsv.write_csv(table, tmp)
    os.replace(tmp, path)


def finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def rows(table, columns: Iterable[str] | None = None) -> list[dict]:
    """The table as a list of dicts (for the summary; a few thousand rows)."""
    data = table.to_pydict() if columns is None else {c: table.column(c).to_pylist() for c in columns
                                                       if c in table.column_names}
    names = list(data)
    return [dict(zip(names, values)) for values in zip(*(data[n] for n in names))]
