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
from testbed.loop.faults import link_settings_for
from testbed.loop.scenario import Scenario

PUBLISH_EVERY = 0.003  # s
#: After a signal meant for the whole process group (Ctrl-C in a terminal, SIGTERM or SIGHUP to the
#: group) the robot process keeps serving this long, so the loop's stops reach the robots.
GRACE = 3.0  # s


def _keep_serving_on_signals(grace: float) -> list:
    """Signals to the robot process start a bounded grace period instead of killing it at once:
    the loop in the parent stops the robots through the ports first. Returns a one-item list
    holding the monotonic deadline (inf until a signal comes)."""
    import signal

    deadline = [float("inf")]

    def later(number, frame):
        deadline[0] = min(deadline[0], time.monotonic() + grace)

    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        number = getattr(signal, name, None)
        if number is not None:
            signal.signal(number, later)
    return deadline


def _serve(n: int, poses: list, links: list, flavour: str, seed: int,
           conn, shared, applied, stop, final=None, parent_pid: int | None = None, origin=None) -> None:
    """The robot process: ``links`` one LinkSettings per robot (the scenario's latencies, loss,
    corruption and fault windows); ``origin`` a shared value the parent sets to the
    ``time.monotonic()`` of the run's start, from which the fault windows count."""
    import os

    from testbed.robots.server import RealTimeEmulator

    deadline = _keep_serving_on_signals(GRACE)
    emulator = RealTimeEmulator(n, "pty", link=links, initial_poses=np.array(poses), seed=seed, flavour=flavour)
    # every wheel change the firmware makes: [count, time.monotonic() of the latest] per robot
    changes = np.frombuffer(applied.get_obj(), dtype=np.float64).reshape(n, 2)
    world = emulator.world
    set_rates = world.set_wheel_rates
    offset = time.monotonic() - emulator.clock.now()

    def recording(robot, t, left, right):
        used = set_rates(robot, t, left, right)
        with applied.get_lock():
            changes[robot, 0] += 1
            changes[robot, 1] = used + offset
        return used

    world.set_wheel_rates = recording
    try:
        conn.send(emulator.open())
        view = np.frombuffer(shared.get_obj(), dtype=np.float64)
        checked = time.monotonic()
        origin_set = False
        while not stop.is_set() and time.monotonic() < deadline[0]:
            if not origin_set and origin is not None and origin.value > 0:
                origin_set = True  # the run has started: its fault windows count from here
                for link in world.links:
                    link.set_fault_origin(origin.value - offset)
            emulator.run(duration=PUBLISH_EVERY)
            now = emulator.clock.now()
            current = emulator.world.poses_at(now)
            with shared.get_lock():
                view[0] = time.monotonic()
                view[1:] = current.reshape(-1)
            if parent_pid is not None and time.monotonic() - checked > 0.05:
                checked = time.monotonic()
                if os.getppid() != parent_pid:
                    # the parent died (kill -9): nobody will stop the robots or close the ports
                    deadline[0] = min(deadline[0], time.monotonic())
    except BaseException as error:  # the parent waits for the endpoints: tell it what went wrong
        try:
            conn.send(error)
        except Exception:
            pass
    finally:
        if final is not None:
            try:  # what the robots do as the process ends: the parent's check that all stopped
                rates = emulator.world.wheel_rates(emulator.clock.now())
                with final.get_lock():
                    final[1:] = rates.reshape(-1).tolist()
                    final[0] = 1.0
            except Exception:
                pass
        emulator.close()


class PtyRobots(FleetRobots):
    """The loop's robot interface to robots served by another process over pseudo-terminals.

    The other process reports each firmware wheel change (count and time); they are matched to
    the commands in send order, as the link keeps order. When two changes of one robot come
    between two looks, both commands get the later time.
    """

    name = "pty"

    def __init__(self, scenario: Scenario, clock, initial: np.ndarray, rng: np.random.Generator) -> None:
        from testbed.robots.fleet import Fleet

        n = scenario.n_robots
        context = mp.get_context("spawn")
        self._shared = context.Array("d", 1 + 3 * n)
        self._applied = context.Array("d", 2 * n)
        self._stop = context.Event()
        self._final = context.Array("d", 1 + 2 * n)
        self._origin = context.Value("d", 0.0)  # time.monotonic() of the run's start, once known
        parent, child = context.Pipe()
        import os

        self._process = context.Process(
            target=_serve, daemon=True,
            args=(n, initial.tolist(), link_settings_for(scenario), scenario.link.flavour,
                  int(rng.integers(0, 2**31 - 1)), child, self._shared, self._applied,
                  self._stop, self._final, os.getpid(), self._origin))
        self._start_ignoring_group_signals()
        if not parent.poll(20.0):
            self.close_process()
            raise TestbedError("the robot emulator process did not start within 20 s")
        endpoints = parent.recv()
        if isinstance(endpoints, BaseException):
            self.close_process()
            raise TestbedError(f"the robot emulator process failed: {endpoints}")
        self.endpoints = endpoints
        self._view = np.frombuffer(self._shared.get_obj(), dtype=np.float64)
        self._changes = np.frombuffer(self._applied.get_obj(), dtype=np.float64).reshape(n, 2)
        self._counted = np.zeros(n)
        self._clock = clock
        self._initial = np.array(initial, dtype=float)
        try:
            fleet = Fleet.connect(endpoints, clock=clock)
        except BaseException:
            self.close_process()
            raise
        super().__init__(fleet, clock, read_back=scenario.link.exchange == "send-and-read")
        with self._applied.get_lock():
            self._counted = self._changes[:, 0].copy()  # the stops sent while connecting
        self.collisions = 0

    def set_time_origin(self, t0: float) -> None:
        """Also tells the robot process when the run started, so that the scenario's fault
        windows open on its links at the same run times as on the in-process ones."""
        super().set_time_origin(t0)
        self._origin.value = time.monotonic() - self._clock.now() + self.t0

    def send_all(self, steps):
        result = super().send_all(steps)
        self._collect_apply_times()
        return result

    def _collect_apply_times(self) -> None:
        with self._applied.get_lock():
            counts = self._changes[:, 0].copy()
            times = self._changes[:, 1].copy()
        # run time of a monotonic stamp: the wall clock counts monotonic time from its start
        to_run = time.monotonic() - self._clock.now() + self.t0
        for i in range(self.n):
            for _ in range(int(counts[i] - self._counted[i])):
                if self._awaiting[i]:
                    self._awaiting[i].popleft()[i] = times[i] - to_run
            self._counted[i] = counts[i]

    def poses_at(self, t: float) -> np.ndarray:
        """The newest published poses (a few ms old at most): on the wall clock ``t`` is now."""
        self._collect_apply_times()
        with self._shared.get_lock():
            stamp = self._view[0]
            poses = self._view[1:].reshape(-1, 3).copy()
        return poses if stamp > 0 else self._initial.copy()

    def _start_ignoring_group_signals(self) -> None:
        """Start the robot process with SIGINT and SIGHUP ignored (an ignored signal stays ignored
        across exec), so a Ctrl-C to the process group while it is still importing cannot kill
        it; once serving it installs its own bounded grace period (:func:`_keep_serving_on_signals`)."""
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            self._process.start()
            return
        names = [n for n in ("SIGINT", "SIGHUP") if hasattr(signal, n)]
        saved = {n: signal.signal(getattr(signal, n), signal.SIG_IGN) for n in names}
        try:
            self._process.start()
        finally:
            for n, handler in saved.items():
                signal.signal(getattr(signal, n), handler)

    def moving(self) -> int:
        """Robots whose wheels turned as the robot process ended (-1 if it did not say)."""
        with self._final.get_lock():
            if self._final[0] != 1.0:
                return -1
            rates = np.array(self._final[1:]).reshape(-1, 2)
        return int(np.count_nonzero(np.any(rates != 0, axis=1)))

    def close_process(self) -> None:
        self._stop.set()
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=2.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=2.0)

    def stop_all(self, t: float) -> None:
        super().stop_all(t)
        for waiting in self._awaiting:
            waiting.clear()

    def close(self) -> None:
        try:
            self.fleet.close()  # stops every robot first
        finally:
            self.close_process()
