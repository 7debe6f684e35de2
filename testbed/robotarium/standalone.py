"""A Robotarium created outside ``testbed robotarium`` (a script that imports
``from testbed.robotarium import Robotarium`` and is run with plain ``python``): the testbed's
loop then runs on a thread of its own, the script staying on the main thread, with the defaults
of ``testbed robotarium`` (emulated E-pucks, full vision, the script's ``sim_in_real_time``)
or what these environment variables say:

    TESTBED_ROBOTARIUM_OUT        run folder (default runs/robotarium-<script>-<date>-<time>)
    TESTBED_ROBOTARIUM_VISION     localiser | ideal
    TESTBED_ROBOTARIUM_ROBOTS     emulated | kinematic
    TESTBED_ROBOTARIUM_PACE       script | wall | virtual
    TESTBED_ROBOTARIUM_MAX_STEPS  end the run after that many step() calls

When the script ends (its last line, an exception, Ctrl-C) the run ends: every robot is
stopped and the report written before the interpreter exits. Signals are the main thread's,
hence the script's: a Ctrl-C ends the script, which ends the run.
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
from pathlib import Path

from testbed.errors import ConfigurationError
from testbed.robotarium import geometry as g
from testbed.robotarium.link import ScriptLink


def _options() -> dict:
    env = os.environ.get
    steps = env("TESTBED_ROBOTARIUM_MAX_STEPS")
    try:
        max_steps = int(steps) if steps else None
    except ValueError:
        raise ConfigurationError(f"TESTBED_ROBOTARIUM_MAX_STEPS={steps!r}: give a whole number of steps") from None
    return {"out": env("TESTBED_ROBOTARIUM_OUT"), "vision": env("TESTBED_ROBOTARIUM_VISION", "localiser"),
            "robots": env("TESTBED_ROBOTARIUM_ROBOTS", "emulated"), "pace": env("TESTBED_ROBOTARIUM_PACE", "script"),
            "max_steps": max_steps}


def start_standalone(setup) -> ScriptLink:
    """Start the loop for ``setup`` on a thread; returns the script's link to it."""
    from testbed.robotarium.session import DEFAULT_ARENA, DEFAULT_DURATION, LoopRunner

    opts = _options()
    main = sys.modules.get("__main__")
    stem = Path(getattr(main, "__file__", "") or "script").stem
    link = ScriptLink()
    link.announce(setup)
    link.to_loop.get()  # the setup message: the runner is handed it directly
    runner = LoopRunner(link, "robotarium-" + stem, robots=opts["robots"], vision=opts["vision"], pace=opts["pace"],
                        max_steps=opts["max_steps"], duration=DEFAULT_DURATION, out=opts["out"], overwrite=False,
                        figures=True, video=False, seed=1, arena=g.ArenaMap(*DEFAULT_ARENA), camera=None,
                        calib=None, ports=None, progress=False)
    failure = []

    def run() -> None:
        try:
            runner.run(setup)
            report = runner.finish()
            print(f"testbed: run folder {runner.result.folder} ({report['robotarium']['steps']} steps; "
                  f"{report['robotarium']['ended']})", file=sys.stderr)
        except BaseException as error:  # noqa: BLE001 - reported when the script ends
            failure.append(error)
            link.stop(f"the run failed: {error}")

    thread = threading.Thread(target=run, name="testbed-loop", daemon=True)

    def at_exit() -> None:
        link.script_returned()  # the script is over: the loop ends at its next control step
        thread.join()
        if failure:
            print(f"testbed: the run failed: {failure[0]}", file=sys.stderr)

    atexit.register(at_exit)
    thread.start()
    return link
