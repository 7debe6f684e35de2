"""pyserial URL handlers of the testbed: ``emu://NAME`` is a robot emulated in this process.

pyserial finds a handler for ``scheme://`` in the packages listed in
``serial.protocol_handler_packages`` as module ``protocol_<scheme>``; importing
:mod:`testbed.robots.driver` or :mod:`testbed.robots.emulation` adds this package there.
"""

import serial

PACKAGE = __name__


def register_url_handlers() -> None:
    """Let ``serial.serial_for_url`` open ``emu://`` URLs (idempotent)."""
    if PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(PACKAGE)
