"""The figures of a run drawn by a process forked when the run starts."""

import os
import subprocess
import sys
import textwrap
import threading

import pytest

from testbed.loop.figure_process import FigureProcess

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this system")


def _in_a_fresh_interpreter(body: str, tmp_path) -> None:
    """Run ``body`` in a new Python: the process forks only when no other thread runs, and the
    test process keeps library threads from earlier tests (Dask's offload thread, say)."""
    script = tmp_path / "body.py"
    script.write_text("import os\nimport pytest\nfrom testbed.loop.figure_process import FigureProcess\n"
                      + textwrap.dedent(body))
    done = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr


def test_a_run_gets_its_figures_from_the_forked_process(tmp_path):
    _in_a_fresh_interpreter("""
        import pathlib
        import sys

        from testbed.loop import session
        from testbed.loop.scenario import load_scenario

        used = []

        class Spy(FigureProcess):
            def draw(self, *args):
                drawn = super().draw(*args)
                used.append(drawn)
                return drawn

        session.FigureProcess = Spy
        folder = pathlib.Path(sys.argv[1]) / "run"
        scenario = load_scenario("paper-static").with_overrides({"duration": 1.0})
        result = session.emulate(scenario, folder, vision="ideal", figures=True)
        assert used and used[0] == result.report["figures"], used  # drawn by the child, not in-process
        names = set(result.report["figures"])
        assert {"trajectories", "states", "error", "commands", "delays"} <= names, names
        for relative in result.report["figures"].values():
            assert (folder / relative).stat().st_size > 1000, relative
    """, tmp_path)


def test_a_child_that_cannot_draw_leaves_the_figures_to_the_caller(tmp_path):
    _in_a_fresh_interpreter("""
        import sys
        painter = FigureProcess()
        assert painter.running
        pid = painter.pid
        assert painter.draw(None, sys.argv[1], None, None, {}, []) is None  # no scenario: the child fails
        assert not painter.running
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)  # already reaped: nothing left behind
    """, tmp_path)


def test_closing_without_drawing_ends_the_child(tmp_path):
    _in_a_fresh_interpreter("""
        painter = FigureProcess()
        assert painter.running
        pid = painter.pid
        painter.close()
        assert not painter.running
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
    """, tmp_path)


def test_no_fork_while_another_thread_runs():
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        assert not FigureProcess().running
    finally:
        release.set()
        other.join()
