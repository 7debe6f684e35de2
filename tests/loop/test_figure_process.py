"""The figures of a run drawn by a process forked when the run starts."""

import os
import threading

import pytest

from testbed.loop.figure_process import FigureProcess
from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this system")


def test_a_run_gets_its_figures_from_the_forked_process(tmp_path, monkeypatch):
    from testbed.loop import session

    used = []

    class Spy(FigureProcess):
        def draw(self, *args):
            drawn = super().draw(*args)
            used.append(drawn)
            return drawn

    monkeypatch.setattr(session, "FigureProcess", Spy)
    scenario = load_scenario("paper-static").with_overrides({"duration": 1.0})
    result = emulate(scenario, tmp_path / "run", vision="ideal", figures=True)
    assert used and used[0] == result.report["figures"]  # drawn by the child, not in-process
    names = set(result.report["figures"])
    assert {"trajectories", "states", "error", "commands", "delays"} <= names
    for relative in result.report["figures"].values():
        assert (tmp_path / "run" / relative).stat().st_size > 1000


def test_a_child_that_cannot_draw_leaves_the_figures_to_the_caller(tmp_path):
    painter = FigureProcess()
    assert painter.running
    pid = painter.pid
    assert painter.draw(None, tmp_path, None, None, {}, []) is None  # no scenario: the child fails
    assert not painter.running
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # already reaped: nothing left behind


def test_closing_without_drawing_ends_the_child():
    painter = FigureProcess()
    pid = painter.pid
    painter.close()
    assert not painter.running
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)


def test_no_fork_while_another_thread_runs():
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        assert not FigureProcess().running
    finally:
        release.set()
        other.join()
