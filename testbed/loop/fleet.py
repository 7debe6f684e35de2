"""Robots behind protocol bytes: emulated E-pucks in this process, or real ones over serial ports.

Both go through the same driver (:class:`testbed.robots.driver.EPuck`) and :class:`Fleet`: each
command is a binary -'D' (set speeds) plus -'Q' (read step counters) sequence, sent one robot
after another, each waiting for its robot's reply, so the send times stagger by the link's round
trip as on the paper's testbed. On the virtual clock the waits are jumps in time.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from testbed.loop.scenario import Scenario, link_latencies


def fleet_available() -> bool:
    try:
        import testbed.robots.emulation  # noqa: F401
        import testbed.robots.fleet  # noqa: F401
    except ImportError:
        return False
    return True


class FleetRobots:
    """The loop's robot interface over a :class:`testbed.robots.fleet.Fleet`.

    ``send_all(steps (N, 2))`` -> (sent (N,), applied (N,)) times; applied stays NaN unless the
    emulation's hook fills it in when each firmware takes the command (the link keeps order).
    """

    name = "serial"

    def __init__(self, fleet, clock, read_back: bool = False) -> None:
        self.fleet = fleet
        self.read_back = read_back
        self.clock = clock
        self.n = fleet.n_robots
        self._awaiting = [deque() for _ in range(self.n)]
        self.events_seen = 0
        self.t0 = 0.0

    def set_time_origin(self, t0: float) -> None:
        """Report times on the run's clock (the clock's time minus ``t0``)."""
        self.t0 = float(t0)

    def send_all(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Times (sent (N,), applied (N,)); ``applied`` is filled in later, as commands arrive."""
        applied = np.full(self.n, np.nan)
        for i in range(self.n):
            self._awaiting[i].append(applied)
        reply = self.fleet.command(steps) if self.read_back else self.fleet.set_speeds(steps)
        return reply.sent_at - self.t0, applied

    def stop_all(self, t: float) -> None:
        self.fleet.stop()

    def new_events(self) -> list:
        events = self.fleet.events[self.events_seen:]
        self.events_seen = len(self.fleet.events)
        return events

    def close(self) -> None:
        self.fleet.close()


class EmulatedRobots(FleetRobots):
    """N emulated E-pucks (World + firmware + link each) driven through ``emu://`` ports."""

    name = "emulated"

    def __init__(self, scenario: Scenario, clock, initial: np.ndarray, rng: np.random.Generator) -> None:
        from testbed.robots.emulation import make_emulated_fleet, release_ports
        from testbed.robots.fleet import Fleet
        from testbed.robots.kinematics import RobotGeometry
        from testbed.robots.link import LinkSettings
        from testbed.robots.world import Arena

        link = scenario.link
        settings = [LinkSettings(latency=latency, jitter=link.jitter, loss=link.loss)
                    for latency in link_latencies(link, scenario.n_robots)]
        geometry = RobotGeometry(body_radius=scenario.robots.body_radius)
        arena = Arena(scenario.arena.width, scenario.arena.height)
        seed = int(rng.integers(0, 2**31 - 1))
        self.world, self.urls = make_emulated_fleet(scenario.n_robots, initial, clock, settings,
                                                    flavour=link.flavour, seed=seed, geometry=geometry, arena=arena)
        self._release = release_ports
        slowest = max(link_latencies(link, scenario.n_robots))
        fleet = Fleet.connect(self.urls, clock=clock, timeout=max(0.05, 4 * (slowest + 3 * link.jitter)))
        super().__init__(fleet, clock, read_back=link.exchange == "send-and-read")
        self._hook_apply_times()
        self._contacts_seen: set = set()
        self.collisions = 0

    def _hook_apply_times(self) -> None:
        # The firmware sets the wheels through World.set_wheel_rates at the time the bytes arrive;
        # recording that time gives each command's true apply time (the loop delay's end).
        world = self.world
        original = world.set_wheel_rates

        def recording(robot: int, t: float, left: float, right: float) -> float:
            used = original(robot, t, left, right)
            if self._awaiting[robot]:
                self._awaiting[robot].popleft()[robot] = used - self.t0
            return used

        world.set_wheel_rates = recording

    def poses_at(self, t: float) -> np.ndarray:
        t = t + self.t0
        self.world.advance_to(t)
        active = self.world.active_contacts()
        if active or self._contacts_seen:
            contacts = {c for c in active if c[0] == "robot"}
            self.collisions += len(contacts - self._contacts_seen)
            self._contacts_seen = contacts
        return self.world.poses_at(t)

    def stop_all(self, t: float) -> None:
        self.fleet.stop()
        for waiting in self._awaiting:
            waiting.clear()
        # let the stop commands reach the robots before the run ends
        self.world.advance_to(self.world.time + 0.2)

    def close(self) -> None:
        try:
            self.fleet.close()
        finally:
            self._release(self.urls)


def parse_robot_ports(items: list[str], n_robots: int) -> list[str]:
    """``["1=/dev/rfcomm0", "2=/dev/rfcomm1"]`` -> ports in robot order; every robot needs one."""
    from testbed.errors import ConfigurationError

    ports: dict[int, str] = {}
    for item in items:
        number, sep, port = item.partition("=")
        if not sep or not number.strip().isdigit() or not port.strip():
            raise ConfigurationError(f"--robot {item!r}: write NUMBER=PORT, e.g. --robot 1=/dev/rfcomm0")
        k = int(number)
        if not 1 <= k <= n_robots:
            raise ConfigurationError(f"--robot {item!r}: robot numbers run from 1 to {n_robots} (robots.count)")
        if k in ports:
            raise ConfigurationError(f"--robot {k} is given twice ({ports[k]} and {port})")
        ports[k] = port.strip()
    missing = [k for k in range(1, n_robots + 1) if k not in ports]
    if missing:
        raise ConfigurationError(f"the scenario has {n_robots} robots; give a port for robot(s) "
                                 + ", ".join(map(str, missing)) + " with --robot N=PORT")
    return [ports[k] for k in range(1, n_robots + 1)]

