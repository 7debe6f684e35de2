import numpy as np
import pytest

from testbed.clock import VirtualClock
from testbed.robots.emulation import make_emulated_fleet, release_ports
from testbed.robots.link import LinkSettings

BT = 10 / 115200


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
