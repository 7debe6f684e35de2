"""``testbed emulate --realtime``: the emulation on the wall clock, as a run on real robots goes.

With ``--ports inprocess`` the emulated robots sit behind in-process serial ports; with
``--ports pty`` they run in another process behind pseudo-terminals, so the operating system's
serial path is used as with real robots. The whole loop (rendering, localisation, control,
protocol bytes) then has to keep up with real time.
"""

from __future__ import annotations

import sys

from testbed.errors import TestbedError


def emulate_realtime(scenario, args) -> int:
    robots = args.robots
    if args.ports == "pty":
        if robots == "kinematic":
            raise TestbedError("--ports pty serves emulated robots; it cannot be combined with --robots kinematic")
        robots = "pty"
    from testbed.clock import WallClock
    from testbed.loop.session import default_run_folder, emulate, print_summary

    from testbed.live.options import live_view_from_args

    folder = args.out or default_run_folder(scenario)
    with live_view_from_args(args) as live:
        result = emulate(scenario, folder, vision=args.vision, robots=robots, figures=not args.no_figures,
                         video=args.video, progress=not args.no_progress and sys.stderr.isatty(), clock=WallClock(),
                         render_thread=not getattr(args, "render_inline", False),
                         overwrite=getattr(args, "overwrite", False), live=live)
    print_summary(result)
    return 1 if result.report.get("failed") else 0
