import subprocess
import sys

from testbed.cli import main


def test_help_lists_usage(capsys):
    assert main([]) == 2
    assert "usage: testbed" in capsys.readouterr().out


def test_python_dash_m_runs():
    result = subprocess.run([sys.executable, "-m", "testbed", "--version"], capture_output=True, text=True)
    assert result.returncode == 0
    assert result.stdout.startswith("testbed ")


FINISH_SCRIPT = r'''
import atexit, runpy, sys, threading, time
from pathlib import Path
out = Path(sys.argv[1])
atexit.register(lambda: (out / "atexit-ran").write_text("yes"))
if sys.argv[2] == "thread":  # a thread still working when the command returns: waited for
    def late():
        time.sleep(0.5)
        (out / "thread-done").write_text("yes")
    threading.Thread(target=late).start()
sys.argv = ["testbed", "emulate", "--duration", "1.5", "--no-figures", "--no-progress", "--out", str(out / "run")]
runpy.run_module("testbed", run_name="__main__")
'''


def test_emulate_ends_its_process_at_once_with_every_file_and_handler_done(tmp_path):
    import os
    from pathlib import Path

    import numpy as np

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    env.pop("TESTBED_FULL_EXIT", None)
    for mode in ("plain", "thread"):
        out = tmp_path / mode
        out.mkdir()
        done = subprocess.run([sys.executable, "-c", FINISH_SCRIPT, str(out), mode], capture_output=True, text=True,
                              env=env, cwd=root, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        assert "run folder:" in done.stdout  # the summary reached the pipe
        assert (out / "atexit-ran").read_text() == "yes"
        if mode == "thread":
            assert (out / "thread-done").read_text() == "yes"
        with np.load(out / "run" / "log.npz") as log:
            commands = log["commands"]
        lines = (out / "run" / "commands.csv").read_text().splitlines()
        assert len(commands) > 0 and len(lines) == len(commands) + 1  # every row written, header first
        assert "Processor time per frame" in (out / "run" / "report.md").read_text()


def test_finish_process_without_fast_exit_raises_system_exit():
    import pytest

    from testbed.cli import finish_process

    with pytest.raises(SystemExit) as raised:
        finish_process(3, fast=False)
    assert raised.value.code == 3
