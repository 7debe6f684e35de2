"""Run log: tables streamed to CSV as the run goes (a crash keeps what was logged), and the same
tables as one compact NPZ file when the run ends (also on Ctrl-C and on errors).

Tables (one row per frame or per command; times in s, lengths in m, angles in rad):

* ``truth``: true robot poses at each exposure start (``t, x_1, y_1, heading_1, ...``).
* ``detections``: what the localiser reported (``frame, t_exposure, t_ready, t_control,
  seen_i, x_i, y_i, heading_i``; NaN when not seen).
* ``commands``: one row per robot and control step: desired and applied control-point velocity,
  unicycle inputs, wheel steps/s, whether a limit was active or the robot was stopped, and the
  send and apply times with the resulting loop delay ``t_apply - t_exposure``.
* ``events``: marker lost/found, robot stopped, frame dropped (``t, robot, code``; codes in
  :data:`EVENT_CODES`).

:func:`read_log` reads a run folder back (NPZ if present, else the CSV files).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

EVENT_CODES = {"frame_dropped": 1, "marker_lost": 2, "marker_found": 3, "robot_stopped": 4,
               "localisation_stale": 5, "command_lost": 6, "all_stopped": 7}

COMMAND_COLUMNS = ("frame", "robot", "t_exposure", "u_x", "u_y", "u_applied_x", "u_applied_y", "v", "w",
                   "left", "right", "saturated", "stopped", "t_send", "t_apply", "delay")


def truth_columns(n: int) -> tuple[str, ...]:
    return ("t",) + tuple(f"{c}_{i}" for i in range(1, n + 1) for c in ("x", "y", "heading"))


def detection_columns(n: int) -> tuple[str, ...]:
    return ("frame", "t_exposure", "t_ready", "t_control") + tuple(
        f"{c}_{i}" for i in range(1, n + 1) for c in ("seen", "x", "y", "heading"))


class Table:
    """Rows of floats, appended in memory and flushed to ``<name>.csv`` every ``flush_rows``."""

    def __init__(self, folder: Path | None, name: str, columns: tuple[str, ...], flush_rows: int = 256) -> None:
        self.name = name
        self.columns = columns
        self.rows: list[np.ndarray] = []
        self._flushed = 0
        self.flush_rows = flush_rows
        self._file = None
        if folder is not None:
            self._file = open(folder / f"{name}.csv", "w", newline="")
            self._file.write(",".join(columns) + "\n")
            self._file.flush()

    def add(self, row) -> None:
        self.rows.append(np.asarray(row, dtype=float).reshape(-1, len(self.columns)))
        if self._file is not None and len(self.rows) - self._flushed >= self.flush_rows:
            self.flush()

    def flush(self) -> None:
        if self._file is None or self._flushed == len(self.rows):
            return
        block = np.vstack(self.rows[self._flushed:])
        buffer = io.StringIO()
        np.savetxt(buffer, block, delimiter=",", fmt="%.9g")
        self._file.write(buffer.getvalue())
        self._file.flush()
        self._flushed = len(self.rows)

    def array(self) -> np.ndarray:
        return np.vstack(self.rows) if self.rows else np.empty((0, len(self.columns)))

    def close(self) -> None:
        self.flush()
        if self._file is not None:
            self._file.close()
            self._file = None


class RunLog:
    """The four tables of a run; ``folder`` None keeps them in memory only."""

    def __init__(self, folder: Path | None, n_robots: int) -> None:
        self.folder = Path(folder) if folder is not None else None
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
        self.n = n_robots
        self.truth = Table(self.folder, "truth", truth_columns(n_robots))
        self.detections = Table(self.folder, "detections", detection_columns(n_robots))
        self.commands = Table(self.folder, "commands", COMMAND_COLUMNS, flush_rows=1024)
        self.events = Table(self.folder, "events", ("t", "robot", "code"), flush_rows=16)
        self.closed = False

    @property
    def tables(self) -> tuple[Table, ...]:
        return self.truth, self.detections, self.commands, self.events

    def event(self, t: float, robot: int, name: str) -> None:
        self.events.add((t, robot, EVENT_CODES[name]))

    def flush(self) -> None:
        for table in self.tables:
            table.flush()

    def arrays(self) -> dict[str, np.ndarray]:
        return {table.name: table.array() for table in self.tables}

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for table in self.tables:
            table.close()
        if self.folder is not None:
            payload = {}
            for table in self.tables:
                payload[table.name] = table.array()
                payload[f"{table.name}_columns"] = np.array(table.columns)
            np.savez_compressed(self.folder / "log.npz", **payload)


class LogData:
    """A read-back log: ``table(name)`` -> (rows, columns) array and ``column(name, col)``."""

    def __init__(self, arrays: dict[str, np.ndarray], columns: dict[str, tuple[str, ...]]) -> None:
        self.arrays = arrays
        self.columns = columns

    def table(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def column(self, name: str, column: str) -> np.ndarray:
        return self.arrays[name][:, self.columns[name].index(column)]

    @property
    def n_robots(self) -> int:
        return (len(self.columns["truth"]) - 1) // 3


def read_log(folder: str | Path) -> LogData:
    """Read a run folder's log (``log.npz``, or the CSV files a crashed run left)."""
    folder = Path(folder)
    npz = folder / "log.npz"
    names = ("truth", "detections", "commands", "events")
    if npz.is_file():
        with np.load(npz) as data:
            return LogData({n: data[n] for n in names}, {n: tuple(str(c) for c in data[f"{n}_columns"]) for n in names})
    arrays, columns = {}, {}
    for name in names:
        path = folder / f"{name}.csv"
        with open(path) as handle:
            header = handle.readline().strip().split(",")
            body = handle.read()
        rows = [line for line in body.splitlines() if line.count(",") == len(header) - 1]
        block = np.loadtxt(io.StringIO("\n".join(rows)), delimiter=",", ndmin=2) if rows else np.empty((0, len(header)))
        arrays[name] = block.reshape(-1, len(header))
        columns[name] = tuple(header)
    return LogData(arrays, columns)
