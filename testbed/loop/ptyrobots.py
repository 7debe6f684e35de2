"""Emulated robots in another process behind pseudo-terminals (``emulate --realtime --ports pty``).

The child process serves the robots with :class:`testbed.robots.server.RealTimeEmulator` and
publishes their true poses to shared memory every few milliseconds; this process drives them
through the pseudo-terminals with the ordinary driver, exactly as it would drive
``/dev/rfcommN``, and renders the camera from the published poses.
"""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np

from testbed.errors import TestbedError
from testbed.loop.fleet import FleetRobots
from testbed.loop.scenario import Scenario, link_latencies

PUBLISH_EVERY = 0.003  # s


def _serve(n: int, poses: list, latencies: list, jitter: float, flavour: str, seed: int,
           conn, shared, stop) -> None:
    from testbed.robots.link import LinkSettings
    from testbed.robots.server import RealTimeEmulator

    links = [LinkSettings(latency=latency, jitter=jitter) for latency in latencies]
    emulator = RealTimeEmulator(n, "pty", link=links, initial_poses=np.array(poses), seed=seed, flavour=flavour)
    try:
        conn.send(emulator.open())
        view = np.frombuffer(shared.get_obj(), dtype=np.float64)
        while not stop.is_set():
            emulator.run(duration=PUBLISH_EVERY)
            now = emulator.clock.now()
            current = emulator.world.poses_at(now)
            with shared.get_lock():
                view[0] = time.monotonic()
                view[1:] = current.reshape(-1)
    except BaseException as error:  # the parent waits for the endpoints: tell it what went wrong
        try:
            conn.send(error)
        except Exception:
            pass
    finally:
        emulator.close()


class PtyRobots(FleetRobots):
    """The loop's robot interface to robots served by another process over pseudo-terminals.

    Apply times are not known here (as on hardware): the log's per-robot delay is then NaN.
    """

    name = "pty"

    def __init__(self, scenario: Scenario, clock, initial: np.ndarray, rng: np.random.Generator) -> None:
        from testbed.robots.fleet import Fleet

        n = scenario.n_robots
        context = mp.get_context("spawn")
        self._shared = context.Array("d", 1 + 3 * n)
        self._stop = context.Event()
        parent, child = context.Pipe()
        self._process = context.Process(
            target=_serve, daemon=True,
            args=(n, initial.tolist(), link_latencies(scenario.link, n), scenario.link.jitter,
                  scenario.link.flavour, int(rng.integers(0, 2**31 - 1)), child, self._shared, self._stop))
        self._process.start()
        if not parent.poll(20.0):
            self.close_process()
            raise TestbedError("the robot emulator process did not start within 20 s")
        endpoints = parent.recv()
        if isinstance(endpoints, BaseException):
            self.close_process()
            raise TestbedError(f"the robot emulator process failed: {endpoints}")
        self.endpoints = endpoints
        self._view = np.frombuffer(self._shared.get_obj(), dtype=np.float64)
        self._initial = np.array(initial, dtype=float)
        try:
            fleet = Fleet.connect(endpoints, clock=clock)
        except BaseException:
            self.close_process()
            raise
        super().__init__(fleet, clock, read_back=scenario.link.exchange == "send-and-read")
        self.collisions = 0

    def poses_at(self, t: float) -> np.ndarray:
        """The newest published poses (a few ms old at most): on the wall clock ``t`` is now."""
        with self._shared.get_lock():
            stamp = self._view[0]
            poses = self._view[1:].reshape(-1, 3).copy()
        return poses if stamp > 0 else self._initial.copy()

    def close_process(self) -> None:
        self._stop.set()
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=2.0)

    def close(self) -> None:
        try:
            self.fleet.stop()
            self.fleet.close()
        finally:
            self.close_process()
