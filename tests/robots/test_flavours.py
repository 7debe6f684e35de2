"""Firmware variants: chosen per robot in a fleet and with ``testbed emulator --flavour``."""

import numpy as np
import pytest

from testbed.clock import VirtualClock
from testbed.errors import ConfigurationError
from testbed.robots.commands import parse_flavours
from testbed.robots.driver import EPuck
from testbed.robots.emulation import make_emulated_fleet, release_ports
from testbed.robots.firmware import flavour_by_name
from testbed.robots.link import LinkSettings


def test_names_and_aliases():
    assert flavour_by_name("e-puck1").name == "epuck1"
    assert flavour_by_name("webots").name == "epuck1-webots"
    assert flavour_by_name("EPUCK1_NOFLOOR").name == "epuck1-nofloor"
    with pytest.raises(ConfigurationError, match="choose one of"):
        flavour_by_name("epuck3")


def test_cli_flavour_list_is_per_robot():
    assert parse_flavours(None, 2) == ["epuck1", "epuck1"]
    assert parse_flavours("webots,epuck2,epuck1-nofloor", 3) == ["epuck1-webots", "epuck2", "epuck1-nofloor"]
    with pytest.raises(ConfigurationError, match="one per robot"):
        parse_flavours("epuck1,epuck2", 3)


def test_a_fleet_mixes_flavours_and_the_driver_reads_each_version():
    clock = VirtualClock()
    poses = np.array([[-0.2, 0, 0], [0, 0, 0], [0.2, 0, 0], [0, 0.2, 0]])
    world, urls = make_emulated_fleet(4, poses, clock, LinkSettings(latency=0.005, jitter=0.0),
                                      ["epuck1", "epuck1-nofloor", "epuck1-webots", "epuck2"])
    try:
        versions = [EPuck(url, clock=clock).version for url in urls]
        assert versions == ["Version 1.2.2 August 2008 GCtronic", "Version 1.2.2 August 2008 GCtronic",
                            "Version 1.5.3 November 2016 (Webots)", "Version 2.0 January 2018 GCtronic"]
        assert [fw.flavour.floor_sensors for fw in world.firmwares] == [True, False, True, True]
    finally:
        release_ports(urls)


def test_a_scenario_picks_the_flavour_per_robot():
    from testbed.loop.scenario import ScenarioError, load_scenario, scenario_from_dict, scenario_to_dict

    base = scenario_to_dict(load_scenario())
    n = load_scenario().robots.count
    names = ",".join(["epuck1", "epuck2"] * (n // 2) + ["epuck1-webots"] * (n % 2))
    base.setdefault("link", {})["flavour"] = names
    scenario = scenario_from_dict(base, "test")
    assert scenario.link.flavour == names
    clock = VirtualClock()
    world, urls = make_emulated_fleet(n, np.column_stack([np.linspace(-0.3, 0.3, n), np.zeros(n), np.zeros(n)]),
                                      clock, flavour=scenario.link.flavour)
    release_ports(urls)
    assert [fw.flavour.name for fw in world.firmwares] == names.split(",")
    base["link"]["flavour"] = "epuck1,epuck9"
    with pytest.raises(ScenarioError, match="link.flavour"):
        scenario_from_dict(base, "test")
