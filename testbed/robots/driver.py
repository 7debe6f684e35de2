"""The E-puck driver: one class for emulated and real robots, since a robot is just a port URL.

``EPuck("/dev/rfcomm0")``, ``EPuck("COM5")``, ``EPuck("socket://127.0.0.1:5000")`` and
``EPuck("emu://fleet1-0", clock=clock)`` behave the same. The driver connects the way the real
drivers do (throw-away bytes that end any pending command, drain until quiet, ``V``, firmware
flavour from the version line, stop), sends wheel speeds and reads step counters in binary,
unwraps the 16-bit counters, and retries with a resynchronisation on time-outs. Every error
names the robot and its port. Used as a context manager it stops the motors on every way out.

Speeds are in steps/s here (the protocol boundary): 1000 steps/s is about 12.9 cm/s.
"""

from __future__ import annotations

import collections
import logging
import math
import struct

import numpy as np
import serial

from testbed.clock import WallClock
from testbed.errors import TestbedError
from testbed.robots import codec
from testbed.robots.firmware import flavour_by_version
from testbed.robots.protocol_table import longest_binary_args
from testbed.robots.urlhandler import register_url_handlers

register_url_handlers()
log = logging.getLogger(__name__)

#: Bytes that end whatever the firmware was in the middle of: enough zeros to complete the
#: longest binary argument of any flavour (e-puck2 ``-'w'``, 35 bytes, cut short right after
#: its code) and one more to close the sequence, then one ASCII terminator.
RESYNC = b"\x00" * (longest_binary_args() + 1) + codec.TERMINATOR
#: A stop that works whatever the firmware was in the middle of (a binary argument cut short by
#: an interrupted write, an open sequence, half an ASCII line): RESYNC ends it, then ``S``.
STOP_FROM_ANY_STATE = RESYNC + b"S" + codec.TERMINATOR
_PAIR = struct.Struct("<hh")
_SET_SPEED = codec.SET_SPEED
_GET_STEPS_END = bytes((codec.GET_STEPS, 0))
_SET = struct.Struct("<BhhB")
_SET_AND_GET = struct.Struct("<BhhBB")
_SET_AND_GET_SPEED = _SET_AND_GET
#: Default read-back interval of :meth:`EPuck.set_speeds` (s): a deaf robot is noticed within
#: this plus one time-out, and the read-back costs 5 bytes (1 out, 4 back) per interval.
CONFIRM_INTERVAL = 0.25
#: The read-back waits this many times a robust upper quantile (the 90th percentile) of the
#: round times of the robot's recent answers (or the latest round time, if longer), never less than the driver's ``timeout`` and never
#: more than ``READBACK_LIMIT``: a link that has become slow (a latency spike) is waited for, not
#: taken for a deaf robot, while on a quick link a lost byte is still caught within
#: ``CONFIRM_INTERVAL + timeout``.
READBACK_FACTOR = 1.5
#: Upper bound of the read-back wait (s): a robot that has not answered within this long is deaf
#: whatever the link did before (with ``CONFIRM_INTERVAL`` it bounds the detection of a lost byte).
READBACK_LIMIT = 1.0
#: How many of a robot's latest round times the read-back wait is taken from (about 4 s of them).
READBACK_SAMPLES = 16



def quantile_linear(samples, q: float) -> float:
    """``float(np.quantile(samples, q))`` (the default, linear method) of a few finite floats,
    computed as NumPy does it, step for step, so the value is the same to the last bit; without
    NumPy's per-call set-up (about 70 microseconds, at nearly every command of every robot).
    Samples with a NaN, or q outside [0, 1], go to NumPy."""
    values = sorted(float(x) for x in samples)
    n = len(values)
    if n == 0 or not 0.0 <= q <= 1.0 or any(x != x for x in values):
        return float(np.quantile(np.array(samples, dtype=float), q))
    virtual = (n - 1) * q
    if virtual >= n - 1:
        return values[-1]
    previous = math.floor(virtual)
    a, b = values[previous], values[previous + 1]
    gamma = virtual - previous
    diff = b - a
    # numpy's _lerp: from below under one half, from above at or over it
    return b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma

class EPuckError(TestbedError):
    """A robot did not do what was asked; the message names the robot and its port."""


class EPuckTimeout(EPuckError):
    """No (complete) answer within the time-out, after the retries."""


class EPuckProtocolError(EPuckError):
    """The robot answered something that is not the expected reply."""


class EPuckDisconnected(EPuckError):
    """The port failed or closed (robot out of reach, switched off, unpaired)."""


def open_failure_advice(url: str, error: Exception) -> str:
    """What to do when ``url`` does not open, from the kind of URL and the error."""
    text = str(error)
    scheme = url.split("://", 1)[0].lower() if "://" in url else ""
    if scheme == "emu":
        return ("emu:// robots exist only inside the Python process that made them "
                "(make_emulated_fleet); from the command line use 'emulated', or run "
                "`testbed emulator --pty` and give the device path it prints.")
    if scheme == "socket":
        return ("Nothing answers at that address: start `testbed emulator --tcp HOST:PORT` first "
                "(robot k listens on PORT+k-1), or check the host and port.")
    if scheme and "protocol" in text and "not known" in text:
        return ("Give a port (/dev/rfcomm0, /dev/cu.e-puck2_04214-UART, COM5), socket://HOST:PORT "
                "or 'emulated'.")
    if "Permission denied" in text:
        return ("Your user may not open serial ports: on Linux add it to the dialout group "
                "(sudo usermod -aG dialout $USER, then log in again).")
    if "Is a directory" in text or "Inappropriate ioctl" in text:
        return "That is not a serial port; `testbed ports` lists the ports there are."
    if "No such file" in text and url.startswith("/dev/pts/"):
        return ("No such pseudo-terminal: a `testbed emulator --pty` serves its robots on new paths at each "
                "start; give the paths it prints now (is it still running?).")
    if "No such file" in text:
        number = url[len("/dev/rfcomm"):] if url.startswith("/dev/rfcomm") else "0"
        number = number if number.isdigit() else "0"
        return (f"No such port: pair the robot and bind it (Linux: sudo rfcomm bind {number} <MAC> 1 "
                f"gives /dev/rfcomm{number}); `testbed ports` lists the ports there are.")
    if "busy" in text.lower():
        return "Another program has the port open: close it (only one client at a time)."
    return ("Check the robot is on with the selector at 3, paired and bound (Linux: rfcomm bind), "
            "and that no other program has the port open.")


class EPuck:
    """One E-puck behind a serial port URL.

    Parameters
    ----------
    url: a port (``/dev/rfcomm0``, ``/dev/cu.e-puck2_04214-UART``, ``COM5``) or any pyserial URL
        (``socket://127.0.0.1:PORT``, ``emu://NAME``).
    clock: the run's clock (time stamps of sends, quiet periods). Must be the clock the port
        waits on: the emulated ports' clock, or a :class:`~testbed.clock.WallClock` (default)
        for real ports and emulators in another process.
    name: how errors and logs call the robot (default: the URL).
    timeout: seconds to wait for each reply.
    retries: extra attempts after a time-out (each preceded by a resynchronisation).
    quiet_time: a drain ends after this long without bytes.
    connect: open and resynchronise now (else call :meth:`connect`).
    confirm_interval: in the send-only mode (:meth:`set_speeds`) one command in this many seconds
        also reads the speeds back (binary -'E'), without waiting for the reply: a robot whose
        reply is missing or differs by the next command after :meth:`readback_wait` (``timeout``
        on a quick link, longer on a slow one) has not heard (a lost
        byte leaves the firmware in its ASCII line mode, deaf to every later binary command), and
        is resynchronised at once with the speeds sent again in ASCII. ``None``: never.
    max_unconfirmed: resynchronisations in a row without an answer before :meth:`set_speeds`
        raises :class:`EPuckTimeout` (the fleet then marks the robot unreachable; each later call
        checks the answer to the previous one, resynchronises again, and raises until it answers).

    ``events``: ``(time, what, detail)`` of each resynchronisation ("resync") and restart
    ("restart"), for the fleet to collect; ``confirmations``, ``confirmed``, ``resyncs`` count them.
    """

    def __init__(self, url: str, clock=None, *, name: str | None = None, timeout: float = 0.5,
                 retries: int = 2, quiet_time: float = 0.3, connect: bool = True,
                 confirm_interval: float | None | str = "default", max_unconfirmed: int = 3):
        self.url = str(url)
        self.clock = clock if clock is not None else WallClock()
        self.name = name or self.url
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.quiet_time = float(quiet_time)
        self.version: str | None = None
        self.hardware: str | None = None
        self.flavour: str | None = None
        self.max_speed = 1000
        self.last_sent_at = math.nan
        #: How many times the robot was seen restarting (boot banner) since the driver started.
        self.restarts = 0
        if confirm_interval == "default":
            confirm_interval = CONFIRM_INTERVAL
        self.confirm_interval = None if confirm_interval is None else float(confirm_interval)
        self.max_unconfirmed = int(max_unconfirmed)
        self.events: list[tuple[float, str, str]] = []
        self.confirmations = 0      # read-backs sent (with a send-only command, or after a resync)
        self.confirmed = 0          # ... and answered with the speeds sent
        self.resyncs = 0            # resynchronisations after a robot did not hear
        self._pending = None        # (kind "binary"/"ascii", expected bytes, deadline)
        self._inbox = bytearray()
        self._next_confirm = None   # time of the next read-back (None: one interval after the next command)
        self._unconfirmed = 0       # resyncs in a row without an answer
        self._rounds = collections.deque(maxlen=READBACK_SAMPLES)  # round times of answered read-backs (s)
        # (expected bytes, sent at) of the latest read-backs given up on: if one still comes in,
        # the link was slow, not the robot deaf
        self._late = collections.deque(maxlen=4)
        self._unwrap = codec.StepUnwrapper()
        self._port = None
        if connect:
            self.connect()

    # -- connection --------------------------------------------------------------------------

    def __repr__(self) -> str:
        return f"EPuck({self.url!r}, flavour={self.flavour!r})"

    def _where(self) -> str:
        return f"robot {self.name}" if self.name == self.url else f"robot {self.name} on {self.url}"

    def connect(self) -> None:
        """Open the port, resynchronise, read the version and stop the motors."""
        self._close_port()
        try:
            self._port = serial.serial_for_url(self.url, baudrate=115200, timeout=self.timeout,
                                               write_timeout=max(self.timeout, 1.0))
        except (serial.SerialException, OSError, ValueError) as error:
            raise EPuckDisconnected(
                f"{self._where()}: cannot open the port ({error}). {open_failure_advice(self.url, error)}"
            ) from None
        self._pending = None
        self._inbox.clear()
        self._unconfirmed = 0
        self._next_confirm = None
        try:
            self._resync()
            self._unwrap.reset()
            self.stop()  # acknowledged: the robot hears; the first read-back comes an interval
                         # after the first command
        except BaseException:  # KeyboardInterrupt too: never leave the port open behind
            self._close_port()
            raise

    def reconnect(self) -> None:
        """Close and reopen the port, then resynchronise as :meth:`connect` does."""
        self.connect()

    @property
    def is_open(self) -> bool:
        return self._port is not None and self._port.is_open

    @property
    def give_up_after(self) -> float:
        """Longest a command waits on a robot that has stopped answering before it raises
        :class:`EPuckTimeout` (s): the first reply time-out, then per retry one resynchronisation
        (a quiet period and a ``V`` time-out) and the retried reply's time-out. Byte times on the
        wire come on top (about 2 ms per retry at 115200 baud)."""
        return self.timeout + self.retries * (self.quiet_time + 2 * self.timeout)

    def close(self, stop: bool = True) -> None:
        """Stop the motors (best effort, whatever the robot was in the middle of) and close
        the port. A stop that is not acknowledged within ``timeout`` is logged as a warning.
        ``stop=False`` only closes the port (for a caller that has stopped the robot itself)."""
        if self._port is None:
            return
        try:
            if stop:
                self.stop_from_any_state()
        except EPuckError as error:
            log.warning("%s: could not stop the motors before closing: %s", self._where(), error)
        finally:
            self._close_port()

    def stop_from_any_state(self) -> None:
        """Stop the motors even if an interrupted write left a command half sent
        (:meth:`send_stop`), and wait up to ``timeout`` for the acknowledgement (no retries)."""
        self.send_stop()
        self.await_stop_acknowledgement()

    def send_stop(self) -> None:
        """Send a stop that works whatever the firmware was in the middle of: :data:`RESYNC`
        (36 zero bytes and a terminator) ends it (a set-speed cut short would eat a binary stop
        as its arguments), then ``S``. Does not wait: see :meth:`await_stop_acknowledgement`."""
        self._pending = None  # the stop supersedes any read-back still awaited
        self._write(STOP_FROM_ANY_STATE)

    def await_stop_acknowledgement(self) -> None:
        """Wait up to ``timeout`` for the ``s`` that acknowledges :meth:`send_stop`."""
        port = self._require_port()
        deadline = self.clock.now() + self.timeout
        try:
            while True:
                raw = self._read_line(deadline)
                if raw is None:
                    raise EPuckTimeout(f"{self._where()}: the stop was sent but not acknowledged "
                                       f"within {self.timeout} s")
                # Late binary replies have no line end and may sit in front of the "s"; a text
                # line that merely ends in "s" (help text: "... sensors") is not the answer.
                line = raw.rstrip(b"\r\n")
                if line.endswith(b"s") and not line[-2:-1].isalpha():
                    return
        finally:
            if self._port is not None:
                self._set_timeout(port, self.timeout)

    def _close_port(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except Exception:  # noqa: BLE001 - a port that fails while closing is closed for us
                pass
            self._port = None

    def reopen_port(self) -> None:
        """Open the port again without the connect sequence (for a last stop to a robot whose
        port had failed); raises :class:`EPuckDisconnected` if it does not open."""
        self._close_port()
        try:
            self._port = serial.serial_for_url(self.url, baudrate=115200, timeout=self.timeout,
                                               write_timeout=max(self.timeout, 1.0))
        except (serial.SerialException, OSError, ValueError) as error:
            raise EPuckDisconnected(f"{self._where()}: cannot reopen the port ({error})") from None
        self._pending = None
        self._inbox.clear()

    def __enter__(self) -> "EPuck":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- bytes -------------------------------------------------------------------------------

    def _require_port(self):
        if self._port is None:
            raise EPuckDisconnected(f"{self._where()}: not connected; call connect() or reconnect()")
        return self._port

    def _write(self, data: bytes) -> None:
        port = self._require_port()
        self.last_sent_at = self.clock.now()
        try:
            port.write(data)
        except (serial.SerialException, OSError) as error:
            self._close_port()
            raise EPuckDisconnected(f"{self._where()}: write failed, robot disconnected? ({error})") from None

    def _read(self, size: int) -> bytes:
        port = self._require_port()
        try:
            return port.read(size)
        except (serial.SerialException, OSError) as error:
            self._close_port()
            raise EPuckDisconnected(f"{self._where()}: read failed, robot disconnected? ({error})") from None

    def _drain(self) -> bytes:
        """Read until the robot has been quiet for ``quiet_time``; returns what was read."""
        port = self._require_port()
        self._set_timeout(port, self.quiet_time)
        got = []
        try:
            start = self.clock.now()
            while True:
                chunk = self._read(4096)
                if not chunk:
                    break
                got.append(chunk)
                if self.clock.now() - start > 10 * max(self.quiet_time, 0.1) + 2.0:
                    raise EPuckProtocolError(
                        f"{self._where()}: the robot does not stop sending; is another program "
                        "talking to it, or is it not running the sercom protocol (selector 3)?"
                    )
        finally:
            if self._port is not None:
                self._set_timeout(self._port, self.timeout)
        return b"".join(got)

    def _read_line(self, deadline: float) -> bytes | None:
        """One line up to ``\\n``; None if the deadline passes first."""
        port = self._require_port()
        line = bytearray()
        remaining = deadline - self.clock.now()
        if remaining <= 0:
            return None
        self._set_timeout(port, remaining)  # once per line: on real ports each change reconfigures the tty
        while True:
            if self.clock.now() > deadline:
                return None
            b = self._read(1)
            if not b:
                return None
            line += b
            if b == b"\n":
                return bytes(line)

    def resync(self) -> None:
        """Bring the robot back to a known state after garbage or a time-out: end any pending
        command, drain until quiet, re-read the version (the motors keep their speeds)."""
        self._resync()

    def _resync(self, attempts: int | None = None) -> None:
        """Throw-away bytes, drain until quiet, ``V``, flavour; ``retries + 1`` attempts unless
        told otherwise."""
        last = None
        for _ in range(self.retries + 1 if attempts is None else attempts):
            self._write(RESYNC)
            self._drain()
            try:
                lines = self._ascii_exchange(b"V", "v", lines=2)
            except EPuckTimeout as error:
                last = error
                continue
            self._set_version(lines)
            return
        raise EPuckTimeout(
            f"{self._where()}: no answer to 'V' ({last}). Is the robot on with the selector at 3 "
            "(e-puck2: 3 Bluetooth, 8 USB) and in range?"
        )

    def _set_version(self, lines: list[str]) -> None:
        self.version = lines[0][2:].strip()
        self.hardware = lines[1].strip() if len(lines) > 1 else ""
        # the clamp is the firmware's own (the Webots remote-control build clamps at 1000 too)
        flavour = flavour_by_version(lines[0])
        self.flavour, self.max_speed = flavour.name, flavour.max_speed

    def _ascii_exchange(self, command: bytes, letter: str, lines: int = 1) -> list[str]:
        """Send an ASCII command; return its reply line(s) (the first matched by letter)."""
        port = self._require_port()
        if self._pending is not None:
            self._settle()
        self._write(command + codec.TERMINATOR)
        deadline = self.clock.now() + self.timeout
        out: list[str] = []
        try:
            while len(out) < lines:
                raw = self._read_line(deadline)
                if raw is None:
                    raise EPuckTimeout(
                        f"{self._where()}: no reply to {command.decode(errors='replace')!r} "
                        f"within {self.timeout} s"
                    )
                text = raw.decode("latin-1").strip("\r\n\x0c\x07")
                if not out:
                    if text.startswith("z,"):
                        raise EPuckProtocolError(
                            f"{self._where()}: the robot does not know {command.decode(errors='replace')!r} ({text})"
                        )
                    if not text.startswith(letter):
                        continue  # banner or a late reply: skip, as the real drivers do
                out.append(text)
        finally:
            if self._port is not None:
                self._set_timeout(port, self.timeout)
        return out

    def _binary(self, message: bytes, reply_size: int) -> bytes:
        """Send a binary sequence; read its reply by exact length, resync and retry if short."""
        port = self._port
        if port is None:
            self._require_port()
        if self._pending is not None:
            self._settle()
        try:
            if port.in_waiting:
                self._discard_unsolicited(port)
            self.last_sent_at = self.clock.now()
            port.write(message)
            if reply_size == 0:
                return b""
            data = port.read(reply_size)
        except (serial.SerialException, OSError) as error:
            self._close_port()
            raise EPuckDisconnected(f"{self._where()}: port failed, robot disconnected? ({error})") from None
        if len(data) == reply_size:
            return data
        for attempt in range(self.retries):
            log.info("%s: short binary reply (%d of %d bytes), resynchronising", self._where(),
                     len(data), reply_size)
            self._recover()
            self._write(message)
            data = self._read(reply_size)
            if len(data) == reply_size:
                return data
        raise EPuckTimeout(
            f"{self._where()}: got {len(data)} of {reply_size} reply bytes within {self.timeout} s "
            f"after {self.retries} retries; the robot stopped answering (out of range, battery, reset?)"
        )

    def _discard_unsolicited(self, port) -> None:
        """Bytes nobody asked for (a late reply, or the banner of a robot that restarted) would
        shift every following binary reply: throw them away, and say so if it was a restart."""
        stray = port.read(port.in_waiting)
        if b"WELCOME" in stray:
            self.restarts += 1
            self.events.append((self.clock.now(), "restart", "the robot restarted (boot banner received)"))
            log.warning("%s: the robot restarted (boot banner received); its motors stopped and "
                        "its step counters restarted from 0", self._where())
        else:
            log.info("%s: discarded %d unexpected bytes", self._where(), len(stray))

    def _recover(self) -> None:
        """One resynchronisation attempt before a retry (not ``retries`` of them, which would
        multiply the time a silent robot holds up the caller: see :attr:`give_up_after`)."""
        self._note("resync", "short or missing reply; resynchronising")
        try:
            self._resync(attempts=1)
        except EPuckTimeout:
            pass  # the retry that follows reports the failure

    # -- commands ----------------------------------------------------------------------------

    def _speeds(self, left, right) -> tuple[int, int]:
        try:
            l, r = round(float(left)), round(float(right))
        except (TypeError, ValueError, OverflowError):
            raise EPuckError(f"{self._where()}: wheel speeds must be numbers in steps/s, got {left!r}, {right!r}") from None
        if not (-32768 <= l <= 32767 and -32768 <= r <= 32767):
            raise EPuckError(
                f"{self._where()}: wheel speeds {left}, {right} steps/s do not fit the protocol's "
                f"int16; the firmware clamps at +-{self.max_speed} anyway"
            )
        return l, r

    def set_speeds(self, left, right) -> None:
        """Wheel speeds in steps/s (binary -'D'); returns once the bytes have left the host.

        Does not wait for the robot. Every ``confirm_interval`` the command also asks for the
        speeds back; the answer is looked for at the following calls (see the class docstring):
        a robot that did not hear is resynchronised and sent the speeds again, and after
        ``max_unconfirmed`` resynchronisations without an answer this raises EPuckTimeout.
        """
        l, r = self._speeds(left, right)
        port = self._require_port()
        try:
            self._set_speeds_unconfirmed(port, l, r)
        finally:
            try:
                if self._port is not None:
                    self._port.flush()  # returns once the bytes have left the host
            except (serial.SerialException, OSError, AttributeError):
                pass

    def _set_speeds_unconfirmed(self, port, l: int, r: int) -> None:
        now = self.clock.now()
        if self._unconfirmed >= self.max_unconfirmed:
            # A robot given up on (the fleet calls it once a retry interval): did it answer the
            # last attempt? Never wait here, or every other robot would wait with it.
            if self._pending is not None and self._check_confirmation(port, now):
                self._write(_SET.pack(_SET_SPEED, l, r, 0))
                return
            self._resync_and_set(l, r, wait=False)
            raise EPuckTimeout(f"{self._where()}: still no answer after {self._unconfirmed} resynchronisations; "
                               "the robot does not hear (out of range, muted, switched off?)")
        if self._pending is not None and not self._check_confirmation(port, now):
            # The wait is taken anew: a late answer to an earlier read-back that has come in
            # meanwhile (the link slowed down) lengthens it for this one too.
            wait = max(self._pending[2] - self._pending[3], self.readback_wait())
            if now <= self._pending[3] + wait:
                self._write(_SET.pack(_SET_SPEED, l, r, 0))  # answer not due yet
                return
            self._late.append((self._pending[1], self._pending[3]))
            self._pending = None
            self._unconfirmed += 1
            self._note("resync", f"no read-back within {wait:.2g} s: the robot did not hear "
                                 f"(lost or corrupted bytes); resynchronising")
            if self._unconfirmed >= self.max_unconfirmed:
                raise EPuckTimeout(f"{self._where()}: {self._unconfirmed} resynchronisations in a row without "
                                   "an answer; the robot does not hear (out of range, muted, switched off?)")
            self._resync_and_set(l, r, wait=False)
            return
        if self._next_confirm is None:
            self._next_confirm = now + (self.confirm_interval or 0.0)
        if self.confirm_interval is not None and now >= self._next_confirm:
            self._inbox.clear()
            self._take_waiting(port)
            self._inbox.clear()
            self._write(_SET_AND_GET_SPEED.pack(_SET_SPEED, l, r, codec.GET_SPEED, 0))
            self._pending = ("binary", _PAIR.pack(l, r), self.last_sent_at + self.readback_wait(),
                             self.last_sent_at)
            self._next_confirm = now + self.confirm_interval
            self.confirmations += 1
        else:
            self._write(_SET.pack(_SET_SPEED, l, r, 0))

    def readback_wait(self) -> float:
        """How long a read-back is waited for before the robot counts as not having heard (s):
        ``READBACK_FACTOR`` times the 90th percentile of the robot's latest answered round times
        (or the latest one, if longer), bounded below by ``timeout`` and above by ``max(timeout, READBACK_LIMIT)``."""
        if len(self._rounds) < 2:
            return self.timeout
        # Asked at nearly every command, while the samples change only with an answered
        # read-back: the quantile is kept for the samples it was taken of.
        samples = tuple(self._rounds)
        memo = getattr(self, "_readback_memo", None)
        if memo is not None and memo[0] == samples and memo[1] == self.timeout:
            return memo[2]
        # The latest round counts on its own too: the first slow answer of a spike lengthens the
        # next wait at once instead of after the spike has filled a tenth of the samples.
        upper = READBACK_FACTOR * max(quantile_linear(samples, 0.9), samples[-1])
        wait = min(max(upper, self.timeout), max(self.timeout, READBACK_LIMIT))
        self._readback_memo = (samples, self.timeout, wait)
        return wait

    def heard_again(self) -> bool:
        """Whether a robot given up on has answered the last resynchronisation (no waiting):
        lets the fleet take it back at once instead of at its next retry."""
        if self._pending is None or self._port is None:
            return False
        try:
            return self._check_confirmation(self._port, self.clock.now())
        except EPuckError:
            return False

    def _note(self, what: str, detail: str) -> None:
        if what == "resync":
            self.resyncs += 1
        self.events.append((self.clock.now(), what, detail))
        log.info("%s: %s", self._where(), detail)

    def _take_waiting(self, port) -> None:
        """Move the bytes that have arrived into the inbox (no waiting)."""
        try:
            waiting = port.in_waiting
            if waiting:
                self._inbox += port.read(waiting)
        except (serial.SerialException, OSError) as error:
            self._close_port()
            raise EPuckDisconnected(f"{self._where()}: read failed, robot disconnected? ({error})") from None
        if self._late:
            now = self.clock.now()
            for late in list(self._late):
                expected, sent_at = late
                if expected in self._inbox:
                    # A read-back given up on has come in after all: the robot heard, the link
                    # was slow. Its round time lengthens the next waits; it is not deafness.
                    self._late.remove(late)
                    self._rounds.append(now - sent_at)
                    self._unconfirmed = 0
                    break
                if now - sent_at > 2 * max(self.timeout, READBACK_LIMIT):
                    self._late.remove(late)
        if b"WELCOME" in self._inbox:
            self.restarts += 1
            self._note("restart", "the robot restarted (boot banner received); its motors stopped")
            self._inbox.clear()

    def _check_confirmation(self, port, now: float) -> bool:
        """Whether the pending read-back has come in (then it is cleared)."""
        self._take_waiting(port)
        kind, expected, _, sent_at = self._pending
        box = bytes(self._inbox)
        if kind == "binary":
            ok = expected in box
        else:  # the ASCII "d" after a resynchronisation; a garbage line's reply ends in "\r\n" first
            ok = box.startswith(expected) or (b"\n" + expected) in box
        if ok:
            self._rounds.append(now - sent_at)
            self._pending = None
            self._inbox.clear()
            self._unconfirmed = 0
            self.confirmed += 1
        return ok

    def _settle(self) -> None:
        """Before a blocking exchange: wait (up to its deadline) for a pending read-back, so its
        bytes do not pass for the exchange's reply."""
        if self._pending is None or self._port is None:
            return
        port = self._port
        while not self._check_confirmation(port, self.clock.now()):
            remaining = self._pending[2] - self.clock.now()
            if remaining <= 0:
                self._pending = None
                break
            self._set_timeout(port, remaining)
            chunk = self._read(1)
            self._inbox += chunk
        self._inbox.clear()
        if self._port is not None:
            self._set_timeout(self._port, self.timeout)

    def _resync_and_set(self, l: int, r: int, wait: bool) -> None:
        """End whatever the firmware was in (its ASCII line mode after a lost byte), then set the
        speeds in ASCII (``D,l,r``), which also leaves it ready for binary commands again."""
        self._inbox.clear()
        self._take_waiting(self._require_port())
        self._inbox.clear()
        self._write(RESYNC + b"D,%d,%d" % (l, r) + codec.TERMINATOR)
        self._pending = ("ascii", b"d\r\n", self.last_sent_at + self.readback_wait(), self.last_sent_at)
        self.confirmations += 1
        self._next_confirm = self.clock.now() + (self.confirm_interval or 0.0)
        if wait:
            self._settle_ascii()

    def _settle_ascii(self) -> None:
        port = self._require_port()
        while self._pending is not None and not self._check_confirmation(port, self.clock.now()):
            remaining = self._pending[2] - self.clock.now()
            if remaining <= 0:
                self._pending = None
                raise EPuckTimeout(f"{self._where()}: no answer to a resynchronised 'D' within {self.timeout} s")
            self._set_timeout(port, remaining)
            self._inbox += self._read(1)
        self._set_timeout(port, self.timeout)

    def _set_timeout(self, port, value: float) -> None:
        """Set the port's read time-out; a port that fails doing so has gone (EPuckDisconnected)."""
        try:
            port.timeout = value
        except (serial.SerialException, OSError, ValueError) as error:
            self._close_port()
            raise EPuckDisconnected(f"{self._where()}: port failed, robot disconnected? ({error})") from None

    def read_steps(self) -> tuple[int, int]:
        """Step counters (left, right), unwrapped across the 16-bit wrap (binary -'Q')."""
        return self._unwrap(*_PAIR.unpack(self._binary(_GET_STEPS_END, 4)))

    def set_speeds_and_read_steps(self, left, right) -> tuple[int, int]:
        """Set wheel speeds and read the step counters in one binary sequence (one round trip).

        The counters are read just after the new speeds took effect.
        """
        l, r = self._speeds(left, right)
        return self._unwrap(*_PAIR.unpack(self._binary(_SET_AND_GET.pack(_SET_SPEED, l, r, codec.GET_STEPS, 0), 4)))

    def read_speeds(self) -> tuple[int, int]:
        """Last commanded speeds as the firmware holds them (binary -'E')."""
        return _PAIR.unpack(self._binary(bytes((codec.GET_SPEED, 0)), 4))

    def set_step_counters(self, left: int = 0, right: int = 0) -> None:
        """Set the step counters (binary -'P'); does not move the robot."""
        self._binary(codec.sequence(codec.set_steps(left, right)), 0)
        self._unwrap.reset()

    def stop(self) -> None:
        """Motors to 0 and ring LEDs off (ASCII ``S``, acknowledged; retried after a resync)."""
        for attempt in range(self.retries + 1):
            try:
                self._ascii_exchange(b"S", "s")
                return
            except EPuckTimeout:
                if attempt == self.retries:
                    raise
                self._recover()

    def set_led(self, led: int, state: int) -> None:
        """LED 0-7 ring, 8 body, 9 front; state 0 off, 1 on, 2 toggle (binary -'L')."""
        self._binary(codec.sequence(codec.set_led(led, state)), 0)

    def proximity(self) -> np.ndarray:
        """Eight calibrated proximity readings (8,), sensor 0 front right, clockwise."""
        return np.array(codec.decode_uint16s(self._binary(bytes((codec.GET_PROXIMITY, 0)), 16)))

    def sensors(self) -> codec.Sensors:
        """The e-puck2 sensor block (0xF8); e-puck1 robots do not have it."""
        if self.flavour != "epuck2":
            raise EPuckError(f"{self._where()}: the all-sensors block (0xF8) needs an e-puck2, this is {self.flavour}")
        return codec.Sensors.decode(self._binary(bytes((codec.GET_ALL_SENSORS, 0)), codec.SENSOR_BLOCK_SIZE))

    def ascii(self, command: str, lines: int = 1) -> list[str]:
        """Any ASCII command (e.g. ``"C"``); returns its reply line(s) without terminators
        (``"H"``: every help line, however many the firmware prints)."""
        text = command.strip()
        if not text:
            raise EPuckError(f"{self._where()}: empty ASCII command")
        letter = text[0].lower() if text[0] not in "bg" else text[0]
        if letter == "h":
            # The help text has no reply letter and no end marker: it is over when the robot
            # has been quiet for ``quiet_time``.
            self._write(text.encode("latin-1") + codec.TERMINATOR)
            got = self._drain().decode("latin-1").replace("\r", "").split("\n")
            return [line for line in got if line.strip()]
        return self._ascii_exchange(text.encode("latin-1"), letter, lines)
