"""Robots behind protocol bytes: emulated E-pucks in this process, or real ones over serial ports.

Both go through the same driver (:class:`testbed.robots.driver.EPuck`) and :class:`Fleet`: each
command is a binary -'D' (set speeds) plus -'Q' (read step counters) sequence, sent one robot
after another, each waiting for its robot's reply, so the send times stagger by the link's round
trip as on the paper's testbed. On the virtual clock the waits are jumps in time.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from testbed.loop.scenario import Scenario
from testbed.robot_sections import robot_section


def fleet_available() -> bool:
    try:
        import testbed.robots.emulation  # noqa: F401
        import testbed.robots.fleet  # noqa: F401
    except ImportError:
        return False
    return True


#: The fleet's and driver's event words -> the run log's event names.
FLEET_EVENT_NAMES = {"lost": "robot_unreachable", "back": "robot_back", "resync": "robot_resync",
                     "restart": "robot_restarted", "stop_unacknowledged": "stop_unacknowledged"}


class FleetRobots:
    """The loop's robot interface over a :class:`testbed.robots.fleet.Fleet`.

    ``send_all(steps (N, 2))`` -> (sent (N,), applied (N,)) times; applied stays NaN unless the
    emulation's hook fills it in when each firmware takes the command (the link keeps order).
    ``new_events()`` -> the fleet's fault events since the last call, as
    ``(t on the run's clock, robot 1..N, event name, detail)``.
    """

    name = "serial"
    knows_apply_times = False

    def __init__(self, fleet, clock, read_back: bool = False) -> None:
        self.fleet = fleet
        self.read_back = read_back
        self.clock = clock
        self.n = fleet.n_robots
        self._awaiting = [deque() for _ in range(self.n)]
        self.events_seen = 0
        self.t0 = 0.0
        #: Robots that acknowledged the last stop (-1 before any).
        self.stops_acknowledged = -1

    def set_time_origin(self, t0: float) -> None:
        """Report times on the run's clock (the clock's time minus ``t0``)."""
        self.t0 = float(t0)

    def send_all(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Times (sent (N,), applied (N,)); ``applied`` is filled in later, as commands arrive."""
        applied = np.full(self.n, np.nan)
        self._expect(steps, applied)
        reply = self.fleet.command(steps) if self.read_back else self.fleet.set_speeds(steps)
        return reply.sent_at - self.t0, applied

    def _expect(self, steps, applied) -> None:
        for i in range(self.n):
            self._awaiting[i].append(applied)

    def stop_all(self, t: float) -> None:
        acknowledged = self.fleet.stop()
        self.stops_acknowledged = len(acknowledged) if acknowledged is not None else -1

    def read_back_counts(self) -> list[dict]:
        """Per robot: read-backs sent with send-only commands, answered, and resynchronisations."""
        return [{"read_backs": getattr(r, "confirmations", 0), "answered": getattr(r, "confirmed", 0),
                 "resyncs": getattr(r, "resyncs", 0)} for r in self.fleet.robots]

    def new_events(self) -> list:
        events = self.fleet.events[self.events_seen:]
        self.events_seen = len(self.fleet.events)
        return [(e.time - self.t0, e.robot + 1, FLEET_EVENT_NAMES.get(e.what, "robot_" + e.what), e.detail)
                for e in events]

    def close(self) -> None:
        self.fleet.close()


class EmulatedRobots(FleetRobots):
    """N emulated E-pucks (World + firmware + link each) driven through ``emu://`` ports.

    Each command's apply time is the moment its firmware set exactly those wheel rates: commands
    the link lost or corrupted are passed over and keep a NaN apply time (a lost command).
    """

    name = "emulated"
    knows_apply_times = True

    def __init__(self, scenario: Scenario, clock, initial: np.ndarray, rng: np.random.Generator) -> None:
        from testbed.robots.emulation import make_emulated_fleet, release_ports
        from testbed.robots.fleet import Fleet
        from testbed.robots.kinematics import RobotGeometry
        from testbed.robots.world import Arena
        from testbed.loop.faults import link_settings_for

        link = scenario.link
        settings = link_settings_for(scenario)
        geometry = RobotGeometry(body_radius=scenario.robots.body_radius)
        arena = Arena(scenario.arena.width, scenario.arena.height)
        seed = int(rng.integers(0, 2**31 - 1))
        from testbed.robots.contact_physics import ContactParameters

        contact = ContactParameters() if scenario.robots.contacts == "rigid" else None
        self.world, self.urls = make_emulated_fleet(scenario.n_robots, initial, clock, settings,
                                                    flavour=link.flavour, seed=seed, geometry=geometry, arena=arena,
                                                    contact=contact)
        self._release = release_ports
        try:
            slowest = max(s.latency for s in settings)
            fleet = Fleet.connect(self.urls, clock=clock, timeout=max(0.05, 4 * (slowest + 3 * link.jitter)))
        except BaseException:
            release_ports(self.urls)
            raise
        super().__init__(fleet, clock, read_back=link.exchange == "send-and-read")
        # per robot: a scenario may give each robot its own firmware
        self._rates = [_rate_table(fw.flavour) for fw in self.world.firmwares]
        self._rate_memo: list[dict] = [{} for _ in self._rates]
        self._hook_apply_times()
        self._contacts_seen: set = set()
        self._contacts_taken = 0
        self.collisions = 0
        self.t_end = None

    def new_contacts(self) -> list[tuple[float, int, int]]:
        """Robot-robot contacts begun since the last call: (t on the run's clock, robot a, robot b),
        robots numbered 1..N, a < b."""
        contacts = self.world.contacts[self._contacts_taken:]
        self._contacts_taken = len(self.world.contacts)
        return [(c.time - self.t0, c.robot + 1, c.other + 1) for c in contacts if c.kind == "robot"]

    def set_time_origin(self, t0: float) -> None:
        super().set_time_origin(t0)
        for link in self.world.links:
            link.set_fault_origin(t0)

    def _expect(self, steps, applied) -> None:
        awaiting = self._awaiting
        for i, (left, right) in enumerate(np.asarray(steps).tolist()):
            # each robot's rates by commanded speed, kept as they are met (a few hundred
            # distinct speeds in a run; the table's call costs more than the look-up)
            known = self._rate_memo[i]
            left, right = int(round(left)), int(round(right))
            rate_l = known.get(left)
            if rate_l is None:
                rate_l = known[left] = self._rates[i](left)
            rate_r = known.get(right)
            if rate_r is None:
                rate_r = known[right] = self._rates[i](right)
            awaiting[i].append((applied, rate_l, rate_r))

    def _hook_apply_times(self) -> None:
        # The firmware sets the wheels through World.set_wheel_rates at the time the bytes arrive;
        # recording that time gives each command's true apply time (the loop delay's end).
        world = self.world
        original = world.set_wheel_rates
        self._fleet_installed_at = None

        def recording(robot: int, t: float, left: float, right: float) -> float:
            used = original(robot, t, left, right)
            waiting = self._awaiting[robot]
            if waiting:
                # the first command waiting with exactly these rates; the ones before it were lost
                for k, (_, l, r) in enumerate(waiting):
                    if l == left and r == right:
                        for _ in range(k):
                            waiting.popleft()
                        waiting.popleft()[0][robot] = used - self.t0
                        break
            return used

        world.set_wheel_rates = recording

    def poses_at(self, t: float) -> np.ndarray:
        with robot_section:  # the World's advance runs whole, whatever signal comes
            return self._poses_at(t + self.t0)

    def _poses_at(self, t: float) -> np.ndarray:
        self.world.advance_to(t)
        active = self.world.active_contacts()
        if active or self._contacts_seen:
            contacts = {c for c in active if c[0] == "robot"}
            self.collisions += len(contacts - self._contacts_seen)
            self._contacts_seen = contacts
        return self.world.poses_at(t)

    def stop_all(self, t: float) -> None:
        try:
            super().stop_all(t)
        finally:
            for waiting in self._awaiting:
                waiting.clear()
            # let the stop commands reach the robots before the run ends
            with robot_section:
                self.world.advance_to(max(self.world.time, self.clock.now()) + 0.2)

    def moving(self) -> int:
        """How many robots have a wheel turning now (the emulation's ground truth)."""
        t = max(self.world.time, self.clock.now())
        with robot_section:
            self.world.advance_to(t)
        return int(np.count_nonzero(np.any(self.world.wheel_rates(t) != 0, axis=1)))

    def close(self) -> None:
        try:
            self.fleet.close()
        finally:
            self._release(self.urls)


def _rate_table(flavour):
    """Steps/s command -> the motor rate the firmware sets (clamped; e-puck1 quantised).

    flavour: a :class:`~testbed.robots.firmware.Flavour` or its name (one robot's).
    """
    from testbed.robots.firmware import flavour_by_name, quantised_rate

    f = flavour_by_name(flavour)
    limit = f.max_speed

    def rate(v: int) -> float:
        v = max(-limit, min(limit, v))
        return quantised_rate(v) if f.quantised_steps else float(v)

    return rate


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

