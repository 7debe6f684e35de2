"""The ``testbed`` command.

Each concern registers its own sub-commands from a ``commands`` module of its subpackage
(``testbed/<part>/commands.py`` with a ``register(subparsers)`` function), so the parts of the
testbed stay independent and the command line lists whatever is installed.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import signal
import sys
import threading

from testbed import __version__
from testbed.errors import TestbedError
from testbed.loop.shutdown import (forget_start_up_signals, raise_swallowed_start_up_signal, signal_behind,
                                    start_up_signal_handler, start_up_unraisable_hook)

#: Modules that contribute sub-commands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "testbed.loop.commands",      # emulate, run, measure-delay
    "testbed.control.commands",   # simulate
    "testbed.vision.commands",    # calibrate, locate
    "testbed.camera.commands",    # snapshot, patterns
    "testbed.robots.commands",    # emulator, ports, drive
    "testbed.sweep.commands",     # sweep
    "testbed.robotarium.commands",  # robotarium
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="testbed",
        description=(
            "Testbed for fixed-time formation control of E-puck robots with input delays: "
            "closed-loop emulation with a synthetic camera and emulated robots, and the same "
            "loop on real robots with a webcam."
        ),
    )
    parser.add_argument("--version", action="version", version=f"testbed {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(subparsers)
    return parser


def _signals_end_the_start_up() -> dict:
    """From the first moment: SIGTERM and SIGHUP raise :class:`RunTerminated` (SIGINT, as ever,
    KeyboardInterrupt), so a signal while the commands import (about 1 s) ends the process with
    one line and 128 + the signal instead of killing it outright. An exception that Python
    drops because it came while a finaliser ran (:func:`testbed.loop.shutdown.start_up_unraisable_hook`)
    is raised again once the parser is built, or when a run installs its own handlers
    (:mod:`testbed.loop.shutdown`) over these; they are put back when the run ends. Returns the
    handlers replaced, for :func:`main` to put back (the unraisable hook under ``"hook"``)."""
    replaced = {}
    if threading.current_thread() is not threading.main_thread():
        return replaced  # main() called from a thread: handlers can only be set in the main one
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        number = getattr(signal, name, None)  # no SIGHUP on Windows
        if number is None:
            continue
        current = signal.getsignal(number)
        # not if ignored (nohup) or the embedding program has its own
        if current is (signal.default_int_handler if name == "SIGINT" else signal.SIG_DFL):
            replaced[number] = signal.signal(number, start_up_signal_handler)
    if replaced:
        replaced["hook"] = sys.unraisablehook
        sys.unraisablehook = start_up_unraisable_hook(sys.unraisablehook)
    return replaced


def one_line(message: str) -> str:
    """``message`` on one line: control characters (a newline in a file name the user typed)
    shown as escapes, so an error stays the single line that scripts and logs expect."""
    if message.isprintable():
        return message
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)


#: Commands whose process ends without the interpreter's teardown once they have returned (see
#: :func:`finish_process`): they close every file they write before returning.
FAST_EXIT_COMMANDS = frozenset({"emulate"})
_last_command: list[str] = []


def entry() -> None:
    """The ``testbed`` program (``python -m testbed`` and the console script): :func:`main`, then
    :func:`finish_process`. The garbage collector is paused while the command starts (see
    :mod:`testbed.startup_gc`)."""
    from testbed import startup_gc

    startup_gc.pause()
    code = main()
    finish_process(code, fast=bool(_last_command) and _last_command[-1] in FAST_EXIT_COMMANDS)


def finish_process(code: int, fast: bool = True) -> None:
    """End the process with ``code``. With ``fast``, once the command is done: the interpreter's
    teardown (freeing every module and object one by one, numba's compiled code and LLVM's
    included) takes 0.2-0.35 s after ``testbed emulate``, a tenth of a one-minute run, and does
    nothing a finished command needs. So the threads that would be waited for are checked
    (any still running: the normal exit, which waits for them), the ``atexit`` handlers run
    (log handlers, child processes, temporary folders), the standard streams are flushed, and
    the process exits at once. ``TESTBED_FULL_EXIT=1`` keeps the normal exit."""
    if not fast or os.environ.get("TESTBED_FULL_EXIT") == "1" or any(
            t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.current_thread()):
        raise SystemExit(code)
    import atexit

    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed, or a reader that has gone (a pipe into `head`)
            pass
    os._exit(code)


def main(argv: list[str] | None = None) -> int:
    replaced = _signals_end_the_start_up()
    try:
        return _main(argv)
    finally:
        from testbed import startup_gc

        startup_gc.resume()  # however the command ended (main may be called again in this process)
        forget_start_up_signals()
        for number, handler in replaced.items():
            if number == "hook":
                sys.unraisablehook = handler
            else:
                signal.signal(number, handler)


#: Commands whose run's loop turns the garbage collector back on (see :mod:`testbed.startup_gc`);
#: for every other command it is turned on just before the command runs.
LOOP_RESUMES_GC = frozenset({"emulate", "run"})


def _main(argv: list[str] | None) -> int:
    from testbed import startup_gc

    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        raise_swallowed_start_up_signal()
    except KeyboardInterrupt as stop:
        print(f"testbed: {str(stop) or 'interrupted'} while starting, before any run began", file=sys.stderr)
        return getattr(stop, "exit_code", 130)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    _last_command.append(getattr(args, "command", ""))
    if getattr(args, "command", "") not in LOOP_RESUMES_GC:
        startup_gc.resume()
    try:
        result = args.func(args)
        # a signal dropped while the command ran outside a run's own handlers (a command
        # without a run, or the figures after one) ends it now, not with success
        raise_swallowed_start_up_signal()
    except TestbedError as error:
        print(f"testbed {args.command}: error: {one_line(str(error))}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` or similar, which has stopped reading
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141
    except (KeyboardInterrupt, SystemError) as error:  # Ctrl-C, or SIGTERM/SIGHUP during a run
        stop = signal_behind(error)
        if not isinstance(stop, KeyboardInterrupt):
            raise  # a real SystemError
        print(f"testbed {args.command}: {str(stop) or 'interrupted'}", file=sys.stderr)
        return getattr(stop, "exit_code", 130)  # 128 + the signal
    return int(result or 0)


if __name__ == "__main__":
    entry()
