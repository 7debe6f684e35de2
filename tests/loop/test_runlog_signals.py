"""A signal's exception that arrives while the run log writes its CSV rows does not make the
close that follows write them again (the CSV files must hold the rows of ``log.npz``, once)."""

import numpy as np

from testbed.loop.runlog import RunLog
from testbed.robot_sections import raise_or_hold


class _InterruptedWrite:
    """A file whose next write is followed by a signal's exception, as a handler raises it."""

    def __init__(self, handle) -> None:
        self._handle = handle
        self.armed = False

    def write(self, text):
        written = self._handle.write(text)
        if self.armed:
            self.armed = False
            raise_or_hold(KeyboardInterrupt())
        return written

    def __getattr__(self, name):
        return getattr(self._handle, name)


def test_a_signal_during_a_flush_leaves_each_row_once_in_the_csv(tmp_path):
    log = RunLog(tmp_path, n_robots=2)
    commands = log.commands
    commands._file = _InterruptedWrite(commands._file)
    rows = np.arange(5 * len(commands.columns), dtype=float).reshape(5, -1)
    for row in rows[:3]:
        commands.add(row)
    commands._file.armed = True
    interrupted = False
    try:
        commands.flush()
    except KeyboardInterrupt:
        interrupted = True
    for row in rows[3:]:
        commands.add(row)
    log.close()
    assert interrupted  # the signal still ends the run, once the rows are counted
    text = (tmp_path / "commands.csv").read_text().splitlines()
    written = np.array([[float(v) for v in line.split(",")] for line in text[1:]])
    with np.load(tmp_path / "log.npz") as npz:
        assert len(npz["commands"]) == 5
    np.testing.assert_array_equal(written, rows)
