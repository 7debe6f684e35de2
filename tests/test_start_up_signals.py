"""A signal while a command starts ends it even when Python drops the signal's exception: one
raised while a finaliser or a weak reference's callback runs (the import system runs some) is
printed as "Exception ignored" and the program goes on, and the command then ran to its end."""

import os
import signal
import sys

import pytest

from testbed import cli
from testbed.loop import shutdown


class _SignalledWhileFinalised:
    """An object whose finaliser receives ``number``: its handler's exception cannot propagate."""

    def __init__(self, number: int) -> None:
        self.number = number

    def __del__(self):
        os.kill(os.getpid(), self.number)
        for _ in range(1000):  # the handler runs between these instructions, inside the finaliser
            pass


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_dropped_inside_a_finaliser_still_ends_the_start_with_one_line(monkeypatch, capsys, tmp_path, sig,
                                                                                 code):
    real_build_parser = cli.build_parser

    def build_parser_then_signal():
        parser = real_build_parser()
        _SignalledWhileFinalised(sig)  # made and dropped at once: its finaliser runs here
        return parser

    monkeypatch.setattr(cli, "build_parser", build_parser_then_signal)
    hook_before = sys.unraisablehook
    handlers_before = {n: signal.getsignal(n) for n in (signal.SIGINT, signal.SIGTERM)}
    result = cli.main(["emulate", "paper-static", "--duration", "0.05", "--no-figures", "--out", str(tmp_path / "run")])
    assert not (tmp_path / "run").exists()  # no run began
    err = capsys.readouterr().err
    assert result == code
    assert "while starting, before any run began" in err and len(err.strip().splitlines()) == 1, err
    assert "Exception ignored" not in err and "Traceback" not in err
    # the start-up's handlers and hook are put back
    assert sys.unraisablehook is hook_before
    assert {n: signal.getsignal(n) for n in handlers_before} == handlers_before


def test_the_start_up_hook_passes_every_other_dropped_exception_on():
    seen = []
    hook = shutdown.start_up_unraisable_hook(seen.append)

    class Info:
        exc_value = ValueError("a finaliser's own error")

    hook(Info)
    assert seen == [Info]
    shutdown.raise_swallowed_start_up_signal()  # nothing kept: nothing raised


def test_a_signal_dropped_while_a_command_without_a_run_works_ends_it_and_is_then_forgotten(monkeypatch, capsys):
    def command(args):
        _SignalledWhileFinalised(signal.SIGTERM)  # dropped while the command works
        return 0

    real_build_parser = cli.build_parser

    def build_parser_with_command():
        parser = real_build_parser()
        sub = next(a for a in parser._actions if a.dest == "command")
        sub.add_parser("dropped-signal-test").set_defaults(func=command)
        return parser

    monkeypatch.setattr(cli, "build_parser", build_parser_with_command)
    assert cli.main(["dropped-signal-test"]) == 143
    err = capsys.readouterr().err
    assert "testbed dropped-signal-test: " in err and "Exception ignored" not in err
    # nothing of it is left for the next command of this process
    assert shutdown._StartUp.raised is None and not shutdown._StartUp.swallowed
    shutdown.raise_swallowed_start_up_signal()
