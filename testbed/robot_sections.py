"""Sections of code that a signal's exception must not cut in two: the emulated robots' own work.

An emulated E-puck runs in the host's process, but it stands for a robot with its own processor
and its own radio: a Ctrl-C or a SIGTERM on the host cannot stop a real robot halfway through
taking a byte, nor leave half a message in the air. The run's signal handlers
(:mod:`testbed.loop.shutdown`) raise their exception in the main thread at whatever line it is
on; a link left with a message queued but its arrival time not yet set is deaf from then on, and
the stop that follows never reaches the robot. So every call from the host side into an emulated
robot (a port's read and write, the World's advance) runs inside :data:`robot_section`; a signal
arriving inside one is held (:func:`raise_or_hold`) and raised when the outermost section ends,
at the port call's boundary, as a real port raises it from its system call.
The run log's flush runs in one too: a write of rows cut off before they are counted as
written would be written again by the close that follows.

Only the main thread's sections hold signals (handlers run there); other threads' sections count
nothing.
"""

from __future__ import annotations

import threading

_main = threading.main_thread()
#: Compared with ``threading.get_ident()`` (a C call) rather than ``current_thread()`` (a Python
#: function and a dict lookup): sections open and close a dozen times per frame.
_main_ident = _main.ident
_get_ident = threading.get_ident


class _State:
    __slots__ = ("depth", "held")

    def __init__(self) -> None:
        self.depth = 0       # the main thread's open sections
        self.held = None     # the exception of a signal that arrived inside one


_state = _State()


class _RobotSection:
    """``with robot_section:`` - re-entrant; costs two attribute updates when no signal comes."""

    __slots__ = ()

    def __enter__(self) -> None:
        if _get_ident() == _main_ident:
            _state.depth += 1

    def __exit__(self, kind, value, traceback) -> bool:
        if _get_ident() != _main_ident:
            return False
        _state.depth -= 1
        if _state.depth == 0 and _state.held is not None:
            held, _state.held = _state.held, None
            raise held  # replaces an error of the port call itself: the run is ending either way
        return False


#: The section every host-side call into an emulated robot runs in.
robot_section = _RobotSection()


def raise_or_hold(error: BaseException) -> None:
    """For a signal handler: raise ``error`` now, or, inside a :data:`robot_section` of the main
    thread, keep it for that section's end."""
    if _state.depth > 0 and _get_ident() == _main_ident:
        if _state.held is None:
            _state.held = error
        return
    raise error


def held() -> BaseException | None:
    """The signal exception waiting for the current section to end (None if none)."""
    return _state.held
