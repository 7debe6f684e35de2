"""A signal that arrives while the host is inside an emulated robot (a port call, the World's
advance) does not cut the robot's work in two: it is raised when the call returns, and the stop
that follows reaches every robot.

The signals are real (``os.kill`` of this process under the run's handlers); where they land is
chosen with a line tracer, at lines where an exception would have left the emulation broken.
"""

from __future__ import annotations

import json
import os
import signal
import sys

import pytest

from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate
from testbed.loop.shutdown import RunTerminated, signals_end_the_run
from testbed.robot_sections import held, robot_section
from testbed.robots import firmware as firmware_module
from testbed.robots import link as link_module
from testbed.robots import world as world_module


def test_a_signal_inside_a_robot_section_is_raised_at_its_end_and_outside_at_once():
    reached = []
    with signals_end_the_run():
        with pytest.raises(RunTerminated):
            with robot_section:
                with robot_section:  # nested: held until the outermost ends
                    os.kill(os.getpid(), signal.SIGTERM)
                    reached.append("inner")
                assert isinstance(held(), RunTerminated)
                reached.append("outer")
        assert reached == ["inner", "outer"] and held() is None
    with signals_end_the_run():  # a new run: the first block's signal has ended its own
        with pytest.raises(RunTerminated):
            os.kill(os.getpid(), signal.SIGTERM)
            reached.append("outside")  # not reached: raised at once
    assert reached == ["inner", "outer"]


def _line_of(function, text: str, after: bool = False) -> int:
    """The number of the line of ``function`` that contains ``text`` (or of the line after it)."""
    import inspect

    lines, first = inspect.getsourcelines(function)
    k = next(i for i, source in enumerate(lines) if text in source)
    if after:
        k += next(j for j, source in enumerate(lines[k + 1:], 1) if source.strip() and not source.strip().startswith("#"))
    return first + k


def _signal_at(function, line: int, after: float, clock_of, started):
    """A tracer that sends SIGTERM to this process the first time ``line`` of ``function`` runs
    once the run has ``started()`` and its virtual clock has passed ``after`` s since."""
    code = function.__code__
    fired = []
    start = []

    def local(frame, event, arg):
        if event != "line" or frame.f_lineno != line or fired:
            return local
        if not start and started():
            start.append(clock_of())
        if start and clock_of() > start[0] + after:
            fired.append(line)
            sys.settrace(None)
            os.kill(os.getpid(), signal.SIGTERM)
        return local

    def tracer(frame, event, arg):
        return local if frame.f_code is code and not fired else None

    return tracer, fired


# Lines inside the link's and the firmware's byte handling and the World's advance: before the
# robot sections, a signal on one of them could leave a link deaf (a message queued with no
# arrival time set) or a firmware with half a command.
TARGETS = [
    (link_module.Link.host_write, "queue.append(", True),       # a message queued, its arrival not yet set
    (link_module.Link.process_next_event, "self.firmware.feed(", False),  # taken off the air, not yet fed
    (firmware_module.EmulatedFirmware._set_speeds, "self.world.set_wheel_rates(", False),
    (world_module.World.advance_to, "self.time = t", False),
]


@pytest.mark.parametrize("function, text, after", TARGETS, ids=[t[0].__qualname__ for t in TARGETS])
def test_a_signal_on_a_line_inside_the_robots_still_stops_every_robot(tmp_path, function, text, after):
    from testbed.clock import VirtualClock

    clock = VirtualClock()
    line = _line_of(function, text, after)
    events = tmp_path / "run" / "events.csv"
    tracer, fired = _signal_at(function, line, after=0.5, clock_of=clock.now, started=events.is_file)
    scenario = load_scenario("paper-static").replace(duration=30.0)
    sys.settrace(tracer)
    try:
        with pytest.raises(RunTerminated):
            emulate(scenario, tmp_path / "run", vision="ideal", figures=False, progress=False, clock=clock)
    finally:
        sys.settrace(None)
    assert fired == [line]
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["ended"] == "terminated by SIGTERM"
    assert report["stops_acknowledged"] == scenario.n_robots
    assert report["robots_moving_after_stop"] == 0


def test_a_signal_that_compiled_code_reports_as_a_system_error_ends_the_run_as_that_signal(tmp_path):
    # what CPython makes of a handler's exception raised while a C function (a numba kernel's
    # dispatcher) runs: "SystemError: ... returned a result with an exception set", its cause the
    # handler's exception
    def interrupted_inside_a_kernel(t, poses):
        if t > 1.0:
            raise SystemError("<CPUDispatcher> returned a result with an exception set") from \
                RunTerminated("SIGTERM", signal.SIGTERM)
        return [[0.03, 0.0]] * len(poses)

    scenario = load_scenario("paper-static").replace(duration=30.0)
    with pytest.raises(RunTerminated):
        emulate(scenario, tmp_path / "run", vision="ideal", figures=False, progress=False,
                controller=interrupted_inside_a_kernel)
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["ended"] == "terminated by SIGTERM"
    assert report["robots_moving_after_stop"] == 0 and report["stops_acknowledged"] == scenario.n_robots
    assert "run_terminated" in (tmp_path / "run" / "events.csv").read_text()


def _with_func(parser, func):
    """``parser`` whose ``emulate`` sub-command calls ``func(args)``."""
    for action in parser._subparsers._group_actions:
        action.choices["emulate"].set_defaults(func=func)
    return parser


def test_the_command_line_ends_such_a_run_with_the_signal_s_status_and_one_line(monkeypatch, capsys):
    from testbed import cli

    build = cli.build_parser

    def interrupted_in_a_kernel(args):
        raise SystemError("<CPUDispatcher> returned a result with an exception set") from KeyboardInterrupt()

    monkeypatch.setattr(cli, "build_parser", lambda: _with_func(build(), interrupted_in_a_kernel))
    assert cli.main(["emulate", "--vision", "ideal"]) == 130
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err and "SystemError" not in err

    def broken(args):
        raise SystemError("bad internal call")

    monkeypatch.setattr(cli, "build_parser", lambda: _with_func(build(), broken))
    with pytest.raises(SystemError):  # a SystemError of its own is not taken for a signal
        cli.main(["emulate"])
