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
