import socket

import numpy as np
import pytest

from testbed.clock import VirtualClock
from testbed.robots.emulation import make_emulated_fleet, release_ports
from testbed.robots.link import LinkSettings

BT = 10 / 115200


def free_port() -> int:
    """A TCP port on the loopback nobody listens on (for an emulator of a test's own)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def serve(emulators_in_threads):
    """Start real-time emulators of one robot on a free loopback port, in a thread each, for the
    test; ``serve(transport="tcp", **options)`` -> (emulator, port). All are stopped and closed after."""

    def start(transport="tcp", **kw):
        port = free_port()
        emulator, _ = emulators_in_threads(1, transport, port=port, link=LinkSettings(latency=0.001, jitter=0.0),
                                           **kw)
        return emulator, port

    return start


def square_poses(n):
    angles = 2 * np.pi * np.arange(n) / n
    return np.column_stack([0.25 * np.cos(angles), 0.25 * np.sin(angles), angles])


@pytest.fixture
def emulated():
    """Factory: (clock, world, urls) for N emulated robots on a fresh virtual clock."""
    made = []

    def make(n=1, flavour="epuck1", link=None, **kw):
        clock = VirtualClock()
        world, urls = make_emulated_fleet(n, square_poses(n), clock,
                                          link or LinkSettings(latency=0.01, jitter=0.0),
                                          flavour, seed=kw.pop("seed", 0), **kw)
        made.append(urls)
        return clock, world, urls

    yield make
    for urls in made:
        release_ports(urls)
