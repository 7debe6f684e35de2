"""How a run ends when the operating system asks it to: signals become exceptions, cleanup is shielded.

A process manager sends SIGTERM, a closed terminal SIGHUP, Ctrl-C SIGINT (to the whole process
group). Python's default for SIGTERM and SIGHUP is to die on the spot: no stop reaches the
robots and no log is finished. Inside :func:`signals_end_the_run` each of them raises
:class:`RunTerminated` (SIGINT: :class:`KeyboardInterrupt`, as usual) in the main thread, so the
loop's ``finally`` blocks run: every robot is stopped, the log is flushed and closed, the report
says how the run ended. A second signal while that cleanup runs is remembered but does not cut
the cleanup short (a half-sent stop would leave a robot driving); the cleanup itself is bounded
by the drivers' time-outs. A signal that arrives while the host is inside an emulated robot (a
port call, the World's advance) is raised when that call returns (:mod:`testbed.robot_sections`):
a real robot cannot be cut off halfway through taking a byte either.

``kill -9`` cannot be caught: for that the log is flushed by time (see :mod:`testbed.loop.runlog`)
and the robot process behind ``--ports pty`` watches its parent (:mod:`testbed.loop.ptyrobots`).
"""

from __future__ import annotations

import contextlib
import signal
import threading

from testbed.robot_sections import raise_or_hold

#: Signals that end a run, with the exit status a shell reports for them (128 + number).
HANDLED = ("SIGINT", "SIGTERM", "SIGHUP")


class RunTerminated(KeyboardInterrupt):
    """The run was ended by a signal (SIGTERM, SIGHUP); ``exit_code`` is 128 + its number.

    A subclass of :class:`KeyboardInterrupt` so that every ``except Exception`` on the way lets it
    through (as it does Ctrl-C) while every ``finally`` still runs.
    """

    def __init__(self, signal_name: str, number: int) -> None:
        super().__init__(f"terminated by {signal_name}")
        self.signal_name = signal_name
        self.exit_code = 128 + number


class StopRequested(KeyboardInterrupt):
    """The run was stopped on request (the live view's stop button): Ctrl-C's exception, raised
    by the loop's thread between two frames, or by the run's SIGINT handler after
    :func:`request_stop`; ``reason`` says who asked and becomes the run's ending."""

    exit_code = 130

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def signal_behind(error: BaseException) -> BaseException:
    """The signal's exception (a :class:`KeyboardInterrupt` or :class:`RunTerminated`) behind
    ``error``, else ``error`` itself. A signal whose handler raises while compiled code runs (a
    numba kernel's dispatcher) comes out as a ``SystemError: ... returned a result with an
    exception set`` whose cause is the handler's exception: that run was interrupted, not broken."""
    seen = error
    for _ in range(8):  # a short chain; never loop on a cyclic one
        if not isinstance(seen, SystemError) or seen.__cause__ is None:
            break
        seen = seen.__cause__
        if isinstance(seen, KeyboardInterrupt):
            return seen
    return error


def ending_of(error: BaseException | None) -> str:
    """How a run ended, in words: 'terminated by SIGTERM', 'interrupted (Ctrl-C)', ..."""
    if error is None:
        return "completed"
    if isinstance(error, StopRequested):
        return error.reason
    if isinstance(error, RunTerminated):
        return f"terminated by {error.signal_name}"
    if isinstance(error, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    return f"stopped by an error: {error!r}"


class _Guard:
    """State of one :func:`signals_end_the_run` block."""

    def __init__(self) -> None:
        self.received: list[str] = []
        self.shielded = False
        self.stop_reason = ""  # set by request_stop just before it sends SIGINT

    def handler(self, number, frame) -> None:
        name = signal.Signals(number).name
        self.received.append(name)
        if self.shielded or len(self.received) > 1:
            return  # already ending: let the stops and the log finish
        if number == signal.SIGINT:
            raise_or_hold(StopRequested(self.stop_reason) if self.stop_reason else KeyboardInterrupt())
        else:
            raise_or_hold(RunTerminated(name, number))

    @contextlib.contextmanager
    def shield(self):
        """Signals arriving inside this block are remembered, not raised (cleanup runs whole)."""
        before = self.shielded
        self.shielded = True
        try:
            yield
        finally:
            self.shielded = before


class _NoGuard:
    received: list = []
    stop_reason = ""

    @contextlib.contextmanager
    def shield(self):
        yield


@contextlib.contextmanager
def signals_end_the_run():
    """Turn SIGTERM and SIGHUP into :class:`RunTerminated` and SIGINT into KeyboardInterrupt for
    the block (main thread only; elsewhere, and if nested, a no-op). Yields an object whose
    ``shield()`` protects cleanup from further signals and whose ``received`` lists them. A
    signal of the command's start that was swallowed (:func:`raise_swallowed_start_up_signal`)
    is raised here, before the run begins."""
    if threading.current_thread() is not threading.main_thread():
        yield _NoGuard()
        return
    raise_swallowed_start_up_signal()
    guard = _Guard()
    previous = {}
    try:
        for name in HANDLED:
            number = getattr(signal, name, None)
            if number is None:
                continue  # SIGHUP does not exist on Windows
            previous[number] = signal.signal(number, guard.handler)
        yield guard
    finally:
        for number, old in previous.items():
            try:
                signal.signal(number, old)
            except (ValueError, TypeError):
                pass


class _StartUp:
    """What the start-up handlers raised, and which of it Python dropped."""

    raised: BaseException | None = None
    swallowed: list = []


def start_up_signal_handler(number, frame) -> None:
    """The handler of SIGINT, SIGTERM and SIGHUP while a command starts (testbed.cli): it raises
    KeyboardInterrupt, as Python's own SIGINT handler does, or :class:`RunTerminated`, and
    remembers what it raised for :func:`start_up_unraisable_hook`."""
    if number == signal.SIGINT:
        error: BaseException = KeyboardInterrupt()
    else:
        error = RunTerminated(signal.Signals(number).name, number)
    _StartUp.raised = error
    raise error


def start_up_unraisable_hook(previous):
    """A ``sys.unraisablehook`` for a command's start: an exception raised while the main thread
    runs a finaliser or a weak reference's callback (the import system runs some) cannot
    propagate; Python prints "Exception ignored" and goes on, and the command would run as if
    no signal had come. The start-up signal's exception is kept instead, for
    :func:`raise_swallowed_start_up_signal`, and not printed; any other goes to ``previous``."""
    def hook(info) -> None:
        if _StartUp.raised is not None and info.exc_value is _StartUp.raised:
            _StartUp.swallowed.append(info.exc_value)
            return
        previous(info)
    return hook


def raise_swallowed_start_up_signal() -> None:
    """Raise the start-up signal's exception that Python dropped, if there is one."""
    if _StartUp.swallowed:
        error = _StartUp.swallowed.pop()
        forget_start_up_signals()
        raise error


def forget_start_up_signals() -> None:
    """Forget what the start-up handlers raised (a command has ended: the next starts afresh)."""
    _StartUp.raised = None
    _StartUp.swallowed.clear()


_current: list = []


@contextlib.contextmanager
def run_guard():
    """:func:`signals_end_the_run`, shared by nested users (the outermost installs the handlers)."""
    if _current:
        yield _current[-1]
        return
    with signals_end_the_run() as guard:
        _current.append(guard)
        try:
            yield guard
        finally:
            _current.pop()


def shielded():
    """A block in which signals do not interrupt (cleanup of the current run); no-op outside a run."""
    return _current[-1].shield() if _current else contextlib.nullcontext()


def request_stop(reason: str) -> bool:
    """End the current run as Ctrl-C does, from any thread: SIGINT is sent to the main thread,
    whose handler raises :class:`StopRequested` (``reason`` then names the ending in the log and
    the report). Returns False when no run is guarded (nothing to stop) or when the run is
    already ending; a second request while the first is handled is ignored like a second Ctrl-C.
    """
    if not _current:
        return False
    guard = _current[-1]
    if isinstance(guard, _NoGuard) or guard.received or guard.stop_reason:
        return False
    guard.stop_reason = reason
    if hasattr(signal, "pthread_kill"):
        # to the main thread (not os.kill to the process) so that a wait the main thread is
        # blocked in is interrupted, as a Ctrl-C in the terminal interrupts it
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
    else:  # Windows: the handler runs at the main thread's next bytecode
        import _thread

        _thread.interrupt_main(signal.SIGINT)
    return True
