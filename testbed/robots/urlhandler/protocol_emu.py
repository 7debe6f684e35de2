"""``emu://NAME``: a serial port connected in-process to an emulated robot on a given clock.

The port belongs to a :class:`~testbed.robots.link.Link` registered under NAME by
:func:`testbed.robots.emulation.make_emulated_fleet`. Writes go onto the link at the clock's
time, paced at the link's baud rate; a read waits on that clock for the reply's arrival (or for
the timeout): on a :class:`~testbed.clock.VirtualClock` the wait is a jump in virtual time, so
a driver that sends to one robot after another sees its commands leave at staggered times.
What the robot's side does in a call runs in a :data:`~testbed.robot_sections.robot_section`:
a Ctrl-C or SIGTERM raises at the call's end, never halfway through the link's or firmware's work.
"""

from __future__ import annotations

import math
import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from testbed.robot_sections import robot_section
from testbed.robots.link import LinkDown

SCHEME = "emu"


class Serial(SerialBase):
    """pyserial port object for ``emu://NAME`` (options are not used; the link holds them)."""

    def open(self) -> None:
        from testbed.robots.emulation import lookup_port

        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        parts = urllib.parse.urlsplit(self._port)
        if parts.scheme != SCHEME or not parts.netloc:
            raise SerialException(
                f"expected a URL of the form 'emu://NAME' (NAME from make_emulated_fleet), got {self._port!r}"
            )
        entry = lookup_port(parts.netloc + parts.path)
        self._link = entry.link
        self._clock = entry.clock
        now = self._clock.now()
        if self._link.is_down(now):
            raise SerialException(f"could not open port {self._port}: the emulated robot is out of reach")
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def _reconfigure_port(self, *args, **kwargs) -> None:
        pass  # Bluetooth serial ignores line settings; the link has its own rate

    def _down(self, error: LinkDown):
        self._clock.sleep_until(error.time)
        return SerialException(
            f"device reports readiness to read but returned no data (device disconnected?): {self._port}"
        )

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        with robot_section:
            return self._link.host_available(self._clock.now())

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        if size <= 0:
            return b""
        clock = self._clock
        now = clock.now()
        timeout = self._timeout
        deadline = math.inf if timeout is None else now + timeout
        try:
            with robot_section:  # the robots' side runs whole; the wait below stays interruptible
                data, t_end = self._link.host_read(size, now, deadline)
        except LinkDown as error:
            raise self._down(error) from None
        if t_end == math.inf:
            raise SerialException(
                f"read from {self._port} without timeout would wait forever: the emulated robot "
                "sends nothing more; set a timeout"
            )
        clock.sleep_until(t_end)
        return data

    def write(self, data) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        if type(data) is not bytes:
            data = bytes(data)
        try:
            with robot_section:
                self._link.host_write(data, self._clock.now())
        except LinkDown as error:
            raise self._down(error) from None
        return len(data)

    def flush(self) -> None:
        """Wait until the written bytes have left the host (like tcdrain)."""
        if not self.is_open:
            raise PortNotOpenError()
        self._clock.sleep_until(self._link.host_tx_free)

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        with robot_section:
            self._link.discard_host_input(self._clock.now())

    def reset_output_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()

    @property
    def out_waiting(self) -> int:
        return 0
