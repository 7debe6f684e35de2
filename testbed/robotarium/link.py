"""The exchange between a Robotarium script and the testbed's loop, one control period at a time.

The script runs on a thread of its own; the loop calls :class:`ScriptController` once per
processed frame, which hands the script that frame's poses and waits for the inputs of its next
``step()``. The two strictly alternate, so the loop's timing (virtual or wall clock) and its log
are exactly those of any other controller: the script's ``step()`` *is* the loop's control step.

Messages, script -> loop: ``("setup", RobotariumSetup)`` once (the ``Robotarium`` constructor),
``("command", dxu 2xN)`` per ``step()``, ``("end", None)`` when the script returns,
``("error", exception)`` when it raises. Loop -> script: ``("poses", poses 3xN, t_exposure)``
per control step, ``("stop", reason)`` when the run has ended.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass

import numpy as np

from testbed.errors import TestbedError
from testbed.loop.controllers import EndRun
from testbed.robotarium.geometry import ArenaMap


class RunEnded(BaseException):
    """Raised in the script's thread when the testbed's run has ended (step limit, duration, a
    stop); a BaseException so that a script's ``except Exception`` does not swallow it."""


class ScriptFailed(TestbedError):
    """The Robotarium script raised an exception; the message names it."""


@dataclass(frozen=True)
class RobotariumSetup:
    """What the script's ``Robotarium(...)`` asked for (Robotarium coordinates)."""

    number_of_robots: int
    initial_conditions: np.ndarray   # 3xN
    sim_in_real_time: bool
    show_figure: bool
    initial_given: bool              # the script gave initial_conditions (else they were drawn)


class ScriptLink:
    """Two queues and the state of the exchange."""

    def __init__(self) -> None:
        self.to_loop: queue.Queue = queue.Queue()
        self.to_script: queue.Queue = queue.Queue()
        self.stopped = threading.Event()
        self.stop_reason = ""
        self.setup: RobotariumSetup | None = None

    # -- the script's side ------------------------------------------------------------------

    def announce(self, setup: RobotariumSetup) -> None:
        if self.setup is not None:
            raise TestbedError("the script created a second Robotarium: the testbed runs one per script")
        self.setup = setup
        self.to_loop.put(("setup", setup))

    def next_poses(self):
        """Block until the loop's next control step: (poses 3xN, t_exposure of their frame)."""
        if self.stopped.is_set():
            raise RunEnded(self.stop_reason)
        kind, *payload = self.to_script.get()
        if kind == "stop":
            raise RunEnded(payload[0])
        return payload

    def command(self, dxu: np.ndarray) -> None:
        if self.stopped.is_set():
            raise RunEnded(self.stop_reason)
        self.to_loop.put(("command", dxu))

    def script_returned(self) -> None:
        self.to_loop.put(("end", None))

    def script_raised(self, error: BaseException) -> None:
        self.to_loop.put(("error", error))

    # -- the loop's side --------------------------------------------------------------------

    def stop(self, reason: str) -> None:
        """The run has ended: the script's next (or current) wait raises :class:`RunEnded`."""
        if not self.stopped.is_set():
            self.stop_reason = reason
            self.stopped.set()
            self.to_script.put(("stop", reason))


def describe_error(error: BaseException) -> str:
    """``ZeroDivisionError: division by zero (script.py line 12)`` for a script's exception: the
    line is the deepest one in the script itself (``__main__``) if the error came from a call in it."""
    import traceback

    where = ""
    frames = traceback.extract_tb(error.__traceback__)
    if frames:
        main_file = getattr(error, "_script_file", None)
        own = [f for f in frames if main_file and f.filename == main_file]
        last = (own or frames)[-1]
        where = f" ({last.filename.rsplit('/', 1)[-1]} line {last.lineno})"
    return f"{type(error).__name__}: {error}{where}"


class ScriptController:
    """The loop's controller whose commands come from the script (``outputs_unicycle``: it gives
    [v, w] of each axle, which the loop sends exactly, within the E-puck's limits).

    Called as ``f(t, poses)`` with poses (N, 3) control points and headings (the loop's
    calling convention, :mod:`testbed.loop.controllers`); returns vw (N, 2) in testbed units.
    ``max_steps``: end the run after that many ``step()`` calls (None: no limit).
    Keeps per step: the exposure time, the poses the script got (3xN, Robotarium) and the inputs
    it set (2xN), for the report's checks.
    """

    outputs_unicycle = True
    formation_targets = False  # the scenario's formation is not the script's: none drawn on the pictures

    def __init__(self, link: ScriptLink, arena: ArenaMap, control_point: float, max_steps: int | None = None) -> None:
        self.link = link
        self.arena = arena
        self.r = control_point
        self.max_steps = max_steps
        self.steps = 0
        self.ended = ""               # why the run ended from here ("" if it did not)
        self.t_exposure: list[float] = []
        self.poses: list[np.ndarray] = []
        self.inputs: list[np.ndarray] = []

    def __call__(self, t: float, poses: np.ndarray) -> np.ndarray:
        if self.max_steps is not None and self.steps >= self.max_steps:
            self.ended = f"step limit ({self.max_steps} steps) reached"
            raise EndRun(self.ended)
        axle = np.array(poses, dtype=float)
        axle[:, 0] -= self.r * np.cos(axle[:, 2])
        axle[:, 1] -= self.r * np.sin(axle[:, 2])
        seen = self.arena.poses_to_robotarium(axle)
        self.link.to_script.put(("poses", seen.copy(), t))
        kind, payload = self._wait()
        if kind == "end":
            self.ended = "the script ended"
            raise EndRun(self.ended)
        if kind == "error":
            self.ended = "the script raised " + describe_error(payload)
            raise ScriptFailed(self.ended) from payload
        if kind != "command":
            raise TestbedError(f"unexpected message {kind!r} from the script")
        dxu = np.asarray(payload, dtype=float)
        self.steps += 1
        self.t_exposure.append(t)
        self.poses.append(seen)
        self.inputs.append(dxu)
        return self.arena.inputs_to_testbed(dxu)

    def _wait(self):
        # A blocking get with a time-out is interrupted by Ctrl-C and SIGTERM (the loop's thread
        # is the main one), so a script that hangs never keeps the robots from being stopped.
        while True:
            try:
                return self.link.to_loop.get(timeout=0.5)
            except queue.Empty:
                continue
