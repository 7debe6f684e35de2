"""Run log: tables streamed to CSV as the run goes (a crash keeps what was logged), and the same
tables as one compact NPZ file when the run ends (also on Ctrl-C and on errors).

Tables (one row per frame or per command; times in s, lengths in m, angles in rad):

* ``truth``: true robot poses at each exposure start (``t, x_1, y_1, heading_1, ...``).
* ``detections``: what the localiser reported (``frame, t_exposure, t_ready, t_control,
  seen_i, x_i, y_i, heading_i``; NaN when not seen).
* ``commands``: one row per robot and control step: desired and applied control-point velocity,
  unicycle inputs, wheel steps/s, whether a limit was active or the robot was stopped, and the
  send and apply times with the resulting loop delay ``t_apply - t_exposure``.
* ``events``: marker lost/found, robots stopped, unreachable and back, resynchronised, commands
  lost, how the run started and ended (``t, robot, code``, robot 0 for the whole fleet; in
  ``events.csv`` a fourth column ``event`` names each code, see :data:`EVENT_CODES`).

CSV rows are flushed by time as well as by count (at least every :data:`FLUSH_WALL` s of wall
time), so a process killed outright (``kill -9``) leaves at most about a quarter of a second
(wall) of rows unwritten; events are written at once. A thread writes
the rows that are due by wall time even while the loop adds none (a loop held up for seconds
by a slow frame or a kernel compiling still has its rows on disk within :data:`FLUSH_WALL`).

:func:`read_log` reads a run folder back (NPZ if present, else the CSV files).
"""

from __future__ import annotations

import io
import os
import threading
import time
import zipfile
from pathlib import Path

import numpy as np

from testbed.robot_sections import robot_section

#: Event name -> code. ``events.csv`` carries both (columns ``t, robot, code, event``); the
#: in-memory table and ``log.npz`` keep the numbers (``log.npz`` also holds this legend).
EVENT_CODES = {
    "frame_dropped": 1,          # a camera frame never arrived (robot 0)
    "marker_lost": 2,            # robot's marker not found in a frame after being seen
    "marker_found": 3,           # ... found again
    "robot_stopped": 4,          # robot stopped: marker unseen for delays.lost_timeout (or never seen)
    "localisation_stale": 5,     # every robot stopped: no localisation for delays.stale_limit (robot 0)
    "command_lost": 6,           # first of a streak of commands the robot's firmware never applied
    "all_stopped": 7,            # the end of the run: every robot sent a stop (robot 0)
    "run_started": 8,            # the run's clock starts (robot 0)
    "run_terminated": 9,         # ended by SIGTERM or SIGHUP (robot 0)
    "run_interrupted": 10,       # ended by Ctrl-C (robot 0)
    "run_failed": 11,            # ended by an error (robot 0)
    "robot_unreachable": 12,     # the robot stopped answering (port failed or time-outs); retried
    "robot_back": 13,            # ... answers again
    "robot_resync": 14,          # the driver found the robot had not heard and resynchronised it
    "robot_restarted": 15,       # the robot's boot banner arrived (it reset; motors stopped)
    "stop_unacknowledged": 16,   # a stop to the robot was not acknowledged
    "stop_failed": 17,           # stopping the robots raised an error (robot 0)
    "command_applied_again": 18, # the first command applied after a streak of lost ones
    "robot_contact": 19,         # the robot's body touches another's (one row for each of the two)
    "camera_ended": 20,          # one of several cameras delivers no more frames (its source ended); robot column: the camera, 1..C
    "camera_stalled": 21,        # one of several cameras delivered no frame for delays.stale_limit; robot column: the camera
}
EVENT_NAMES = {code: name for name, code in EVENT_CODES.items()}

COMMAND_COLUMNS = ("frame", "robot", "t_exposure", "u_x", "u_y", "u_applied_x", "u_applied_y", "v", "w",
                   "left", "right", "saturated", "stopped", "t_send", "t_apply", "delay")


def truth_columns(n: int) -> tuple[str, ...]:
    return ("t",) + tuple(f"{c}_{i}" for i in range(1, n + 1) for c in ("x", "y", "heading"))


def detection_columns(n: int) -> tuple[str, ...]:
    return ("frame", "t_exposure", "t_ready", "t_control") + tuple(
        f"{c}_{i}" for i in range(1, n + 1) for c in ("seen", "x", "y", "heading"))


#: CSV rows reach the disk at least this often in wall time (s): a process killed outright loses
#: at most this much of its log. (Only wall time counts: in an emulation run time goes 30-40 times
#: faster, and a write every 0.5 s of it was 340 writes in a 60 s run, 5 % of the loop's time.)
FLUSH_WALL = 0.25


class Table:
    """Rows of floats, appended in memory and flushed to ``<name>.csv`` every ``flush_rows``, or
    when the oldest unwritten row is :data:`FLUSH_WALL` s (wall) old. ``legend``: a text column
    written after the numbers, naming the code in column ``legend[0]`` through the dict
    ``legend[1]`` (events)."""

    def __init__(self, folder: Path | None, name: str, columns: tuple[str, ...], flush_rows: int = 256,
                 legend: tuple | None = None) -> None:
        self.name = name
        self.columns = columns
        self.rows: list[np.ndarray] = []
        self._flushed = 0
        self.flush_rows = flush_rows
        self.legend = legend
        self._file = None
        self._wall_due = 0.0
        self._lock = threading.RLock()  # the loop adds, the flushing thread writes
        if folder is not None:
            self._file = open(folder / f"{name}.csv", "w", newline="")
            header = columns + ((legend[2],) if legend else ())
            self._file.write(",".join(header) + "\n")
            self._file.flush()

    def add(self, row) -> None:
        block = np.asarray(row, dtype=float).reshape(-1, len(self.columns))
        if self._file is None:
            self.rows.append(block)
            return
        with self._lock:
            self.rows.append(block)
            pending = len(self.rows) - self._flushed
            if pending == 1:  # the first unwritten row: its deadline
                self._wall_due = time.monotonic() + FLUSH_WALL
            if pending >= self.flush_rows or time.monotonic() >= self._wall_due:
                self.flush()

    def flush_if_due(self) -> None:
        """Write the unwritten rows if the oldest is :data:`FLUSH_WALL` s (wall) old."""
        with self._lock:
            if self._flushed < len(self.rows) and time.monotonic() >= self._wall_due:
                self.flush()

    def flush(self) -> None:
        # a signal's exception raised between the write and the count of rows written would
        # make the close that follows write those rows again: it waits for the section's end
        with self._lock, robot_section:
            self._flush()

    def _flush(self) -> None:
        if self._file is None or self._file.closed or self._flushed == len(self.rows):
            return
        block = np.vstack(self.rows[self._flushed:])
        buffer = io.StringIO()
        if self.legend:
            column, names = self.legend[0], self.legend[1]
            for row in block:
                buffer.write(",".join(f"{v:.9g}" for v in row) + "," + names.get(int(row[column]), "unknown") + "\n")
        elif block.size:
            # the text np.savetxt(fmt="%.9g", delimiter=",") writes, formatted in one operation
            # for the whole block instead of row by row (1000 robots: a third of the loop's time)
            row = ",".join(["%.9g"] * block.shape[1]) + "\n"
            buffer.write((row * len(block)) % tuple(block.ravel().tolist()))
        self._file.write(buffer.getvalue())
        self._file.flush()
        self._flushed = len(self.rows)

    def array(self) -> np.ndarray:
        return np.vstack(self.rows) if self.rows else np.empty((0, len(self.columns)))

    def close(self) -> None:
        with self._lock, robot_section:
            self._flush()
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
        # events are rare and what a crash investigation needs first: written at once
        self.events = Table(self.folder, "events", ("t", "robot", "code"), flush_rows=1,
                            legend=(2, EVENT_NAMES, "event"))
        self.closed = False
        self._stop = threading.Event()
        self._flusher = None
        if self.folder is not None:
            self._flusher = threading.Thread(target=self._flush_when_due, name="runlog-flush", daemon=True)
            self._flusher.start()

    def _flush_when_due(self) -> None:
        while not self._stop.wait(FLUSH_WALL / 2):
            for table in self.tables:
                try:
                    table.flush_if_due()
                except (OSError, ValueError):  # disk full, or closed under it: the loop's own
                    return                      # writes and close() report it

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
        # whole: a signal held until a table's close ended would skip the others and log.npz,
        # and a second close() would then do nothing
        with robot_section:
            self._close()

    def _close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=2.0)
        for table in self.tables:
            table.close()
        if self.folder is not None:
            payload = {}
            for table in self.tables:
                payload[table.name] = table.array()
                payload[f"{table.name}_columns"] = np.array(table.columns)
            payload["event_legend"] = np.array([f"{code}={name}" for name, code in EVENT_CODES.items()])
            # written beside and renamed: a process killed while writing leaves no half file
            partial = self.folder / "log.npz.partial"
            with open(partial, "wb") as handle:
                write_npz(handle, payload)
            os.replace(partial, self.folder / "log.npz")


#: zlib level of ``log.npz``: the fastest. NumPy's ``savez_compressed`` takes the default (6),
#: which costs about 4 times as long (30-40 ms at the end of a 60 s run) for a file about 1.2 times
#: smaller.
NPZ_LEVEL = 1


def write_npz(handle, arrays: dict[str, np.ndarray]) -> None:
    """``arrays`` as a compressed ``.npz`` (what ``np.savez_compressed`` writes, read back by
    ``np.load`` the same) at zlib level :data:`NPZ_LEVEL`."""
    with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=NPZ_LEVEL,
                         allowZip64=True) as archive:
        for name, array in arrays.items():
            with archive.open(name + ".npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)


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
        try:
            with np.load(npz) as data:
                return LogData({n: data[n] for n in names},
                               {n: tuple(str(c) for c in data[f"{n}_columns"]) for n in names})
        except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError):
            pass  # damaged (a run killed while writing it, by an older version): the CSV files hold the rows
    arrays, columns = {}, {}
    for name in names:
        path = folder / f"{name}.csv"
        with open(path) as handle:
            header = handle.readline().strip().split(",")
            body = handle.read()
        if header[-1] == "event":  # the text column naming each code: the numbers are what is read
            header = header[:-1]
            body = "\n".join(line.rsplit(",", 1)[0] for line in body.splitlines() if line.count(",") == len(header))
        rows = [line for line in body.splitlines() if line.count(",") == len(header) - 1]
        block = np.loadtxt(io.StringIO("\n".join(rows)), delimiter=",", ndmin=2) if rows else np.empty((0, len(header)))
        arrays[name] = block.reshape(-1, len(header))
        columns[name] = tuple(header)
    return LogData(arrays, columns)
