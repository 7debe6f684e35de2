"""``testbed emulate --realtime``: the emulation on the wall clock, as a run on real robots goes.

With ``--ports inprocess`` the emulated robots sit behind in-process serial ports; the whole
loop (rendering, localisation, control, protocol bytes) then has to keep up with real time.
"""

from __future__ import annotations

import sys

from testbed.errors import TestbedError


def emulate_realtime(scenario, args) -> int:
    if args.ports == "pty":
        raise TestbedError("--ports pty is not available yet: run 'testbed emulator' (pseudo-terminals) "
                           "and drive it with 'testbed run ... --robot 1=/dev/pts/N', or use --ports inprocess")
    from testbed.clock import WallClock
    from testbed.loop.session import default_run_folder, emulate, print_summary

    folder = args.out or default_run_folder(scenario)
    result = emulate(scenario, folder, vision=args.vision, robots=args.robots, figures=not args.no_figures,
                     video=args.video, progress=not args.no_progress and sys.stderr.isatty(), clock=WallClock())
    print_summary(result)
    return 0
