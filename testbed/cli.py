"""The ``testbed`` command.

Each concern registers its own sub-commands from a ``commands`` module of its subpackage
(``testbed/<part>/commands.py`` with a ``register(subparsers)`` function), so the parts of the
testbed stay independent and the command line lists whatever is installed.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from testbed import __version__
from testbed.errors import TestbedError

#: Modules that contribute sub-commands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "testbed.loop.commands",      # emulate, run, measure-delay
    "testbed.control.commands",   # simulate
    "testbed.vision.commands",    # calibrate, locate
    "testbed.camera.commands",    # snapshot, patterns
    "testbed.robots.commands",    # emulator, ports, drive
    "testbed.sweep.commands",     # sweep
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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        result = args.func(args)
    except TestbedError as error:
        print(f"testbed {args.command}: error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` or similar, which has stopped reading
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141
    except KeyboardInterrupt as stop:  # Ctrl-C, or SIGTERM/SIGHUP during a run (exit_code 128 + signal)
        print(f"testbed {args.command}: {str(stop) or 'interrupted'}", file=sys.stderr)
        return getattr(stop, "exit_code", 130)
    return int(result or 0)


if __name__ == "__main__":
    raise SystemExit(main())
