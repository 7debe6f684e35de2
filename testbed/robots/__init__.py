"""E-puck robots: kinematics, serial protocol codec, emulated firmware, link, transports and driver.

The names most programs need are available from here (imported on first use, so that
``import testbed.robots`` stays cheap): ``EPuck``, ``Fleet``, ``World``, ``Arena``,
``RobotGeometry``, ``LinkSettings``, ``make_emulated_fleet``. See docs/protocol.md.
"""

_EXPORTS = {
    "EPuck": "testbed.robots.driver",
    "EPuckError": "testbed.robots.driver",
    "EPuckTimeout": "testbed.robots.driver",
    "EPuckProtocolError": "testbed.robots.driver",
    "EPuckDisconnected": "testbed.robots.driver",
    "Fleet": "testbed.robots.fleet",
    "World": "testbed.robots.world",
    "Arena": "testbed.robots.world",
    "WheelNoise": "testbed.robots.world",
    "RobotGeometry": "testbed.robots.kinematics",
    "LinkSettings": "testbed.robots.link",
    "EmulatedFirmware": "testbed.robots.firmware",
    "make_emulated_fleet": "testbed.robots.emulation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'testbed.robots' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)
