"""Emulated robots in this process: a World, a firmware and a link per robot, one URL each.

:func:`make_emulated_fleet` is the one call a closed loop needs::

    clock = VirtualClock()
    world, urls = make_emulated_fleet(4, initial_poses, clock, LinkSettings(latency=0.01),
                                      flavour="epuck1", seed=1)
    fleet = Fleet([EPuck(url, clock=clock) for url in urls], clock=clock)
    ...
    world.advance_to(t); poses = world.poses()    # (N, 3) true poses in the arena frame

The URLs are ``emu://NAME`` (see :mod:`testbed.robots.urlhandler.protocol_emu`) and open with
``serial.serial_for_url`` like any port.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

from testbed.errors import ConfigurationError
from testbed.robots.firmware import EmulatedFirmware, Flavour, flavour_by_name
from testbed.robots.kinematics import RobotGeometry
from testbed.robots.link import Link, LinkSettings
from testbed.robots.urlhandler import register_url_handlers
from testbed.robots.contact_physics import ContactParameters
from testbed.robots.world import Arena, WheelNoise, World

register_url_handlers()


@dataclass
class EmulatedPort:
    """What an ``emu://NAME`` URL is bound to."""

    name: str
    link: Link
    clock: object

    @property
    def firmware(self) -> EmulatedFirmware:
        return self.link.firmware

    @property
    def url(self) -> str:
        return f"emu://{self.name}"


_PORTS: dict[str, EmulatedPort] = {}
_COUNTER = itertools.count(1)


def register_port(name: str, link: Link, clock) -> str:
    """Bind ``emu://name`` to ``link`` on ``clock``; returns the URL."""
    if not name or "/" in name or ":" in name or "?" in name:
        raise ConfigurationError(f"emulated port name {name!r} must be non-empty without '/', ':' or '?'")
    _PORTS[name] = EmulatedPort(name, link, clock)
    return f"emu://{name}"


def lookup_port(name: str) -> EmulatedPort:
    """The port behind ``emu://name``; raises a SerialException naming the known ones."""
    from serial import SerialException

    try:
        return _PORTS[name]
    except KeyError:
        known = ", ".join(sorted(_PORTS)[:8]) or "none"
        raise SerialException(
            f"no emulated robot named {name!r} in this process (known: {known}); "
            "create robots with testbed.robots.emulation.make_emulated_fleet"
        ) from None


def release_ports(urls) -> None:
    """Forget the given ``emu://`` URLs (their robots can then be garbage-collected)."""
    for url in urls:
        _PORTS.pop(str(url).split("://", 1)[-1], None)


def emulated_port(url: str) -> EmulatedPort:
    """The port object behind an ``emu://`` URL (to reach its link and firmware, e.g. for faults)."""
    return lookup_port(str(url).split("://", 1)[-1])


def make_emulated_fleet(n_robots: int, initial_poses, clock, link: LinkSettings | Sequence[LinkSettings] | None = None,
                        flavour: str = "epuck1", seed: int = 0, *, geometry: RobotGeometry | None = None,
                        arena: Arena | None = Arena(), noise: WheelNoise | None = None,
                        name: str | None = None, boot_banner: bool = True,
                        contact: ContactParameters | None = ContactParameters()) -> tuple[World, list[str]]:
    """N emulated robots sharing one World; returns ``(world, urls)``.

    n_robots: N.
    initial_poses: (N, 3) [x, y, heading] in the arena frame (m, rad).
    clock: the clock the ports wait on (VirtualClock for fast runs, WallClock for real time).
    link: one :class:`LinkSettings` for every robot, or a sequence of N (per-robot latency).
    flavour: a firmware flavour ("epuck1", "epuck1-nofloor", "epuck1-webots", "epuck2"), or a
        sequence of N (one per robot), or a comma-separated string of N names.
    seed: seeds wheel noise and link jitter/faults; a run is reproducible for a seed.
    name: prefix of the URLs (default: a fresh ``fleetK``); URLs are ``emu://<name>-<i>``.
    boot_banner: whether the robots print their boot banner at the clock's current time.
    contact: the rigid-body contacts' :class:`ContactParameters`; ``None``: robots pass through
        each other.

    The world's ``firmwares`` and ``links`` lists hold robot i's firmware and link at index i.
    """
    if not isinstance(n_robots, int) or n_robots < 1:
        raise ConfigurationError(f"n_robots must be a positive integer, got {n_robots!r}")
    links = _per_robot(link if link is not None else LinkSettings(), n_robots, "link", LinkSettings)
    if isinstance(flavour, str) and "," in flavour:      # a scenario's per-robot list
        flavour = [name.strip() for name in flavour.split(",")]
    flavours = [flavour_by_name(f) for f in _per_robot(flavour, n_robots, "flavour", (str, Flavour))]
    start = clock.now()
    world = World(initial_poses, geometry=geometry, arena=arena, noise=noise, seed=seed, start_time=start,
                  contact=contact)
    if world.n_robots != n_robots:
        raise ConfigurationError(
            f"initial_poses has {world.n_robots} rows but n_robots is {n_robots}; give one pose per robot"
        )
    prefix = name or f"fleet{next(_COUNTER)}"
    urls = []
    for i in range(n_robots):
        firmware = EmulatedFirmware(world, i, flavours[i], byte_time=links[i].byte_time,
                                    power_on_time=start if boot_banner else None)
        robot_link = Link(firmware, links[i], seed=f"{seed}-{i}")
        world.firmwares.append(firmware)
        world.links.append(robot_link)
        urls.append(register_port(f"{prefix}-{i}", robot_link, clock))
    return world, urls


def _per_robot(value, n, what, kind):
    if isinstance(value, kind):
        return [value] * n
    values = list(value)
    if len(values) != n:
        raise ConfigurationError(f"{what}: give one value for all robots or exactly {n}, got {len(values)}")
    return values
