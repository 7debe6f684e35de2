"""The radio link between the host and one emulated robot: latency, byte pacing and faults.

Bytes leave the host no faster than the serial rate (10 bits per byte at 115200 baud, about
87 us each), cross the link with a per-message latency (mean plus Gaussian jitter, never
reordering bytes: RFCOMM is an ordered stream), and arrive at the firmware; replies come back
the same way. For fault tests bytes can be lost or corrupted, the robot can stop answering
(``mute``: bytes vanish, the host sees time-outs) and the connection can drop (``disconnect``:
the host's port raises).

Nothing here reads a clock: every call gets the time from its caller, and deliveries happen
when the World processes events in time order (the link is a World event source).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, replace

from testbed.errors import ConfigurationError


class LinkDown(Exception):
    """The connection is down at ``time`` (raised to the transport, which reports it)."""

    def __init__(self, time: float):
        super().__init__(f"link down at t={time:.6f} s")
        self.time = time


@dataclass(frozen=True)
class LinkSettings:
    """One robot's link. Times in s, probabilities per byte.

    latency: mean one-way latency of a message (a write, or a reply).
    jitter: standard deviation of the latency (the latency never goes below ``min_latency``).
    baudrate, bits_per_byte: serial pacing (8N1 = 10 bits).
    loss, corruption: probability that a byte is lost / has one bit flipped (both directions).
    mute_at, unmute_at: interval during which the robot receives nothing (it stops answering).
    disconnect_at, reconnect_at: interval during which the port itself fails.
    faults: windows ``(kind, start, end, value)`` on the fault clock (see :meth:`Link.set_fault_origin`):
        kind "mute" or "disconnect" (value unused), "loss" or "corruption" (value: probability
        per byte, added to the constant one), "latency" or "jitter" (value: extra seconds).
    """

    latency: float = 0.008
    jitter: float = 0.002
    min_latency: float = 0.0
    baudrate: int = 115200
    bits_per_byte: int = 10
    loss: float = 0.0
    corruption: float = 0.0
    mute_at: float | None = None
    unmute_at: float | None = None
    disconnect_at: float | None = None
    reconnect_at: float | None = None
    faults: tuple = ()

    def __post_init__(self) -> None:
        for name in ("latency", "jitter", "min_latency"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"link {name} must be a finite number >= 0 s, got {value!r}")
        if not (isinstance(self.baudrate, int) and self.baudrate > 0):
            raise ConfigurationError(f"link baudrate must be a positive integer, got {self.baudrate!r}")
        for name in ("loss", "corruption"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ConfigurationError(f"link {name} is a probability per byte in [0, 1], got {value!r}")
        for window in self.faults:
            if len(window) != 4 or window[0] not in FAULT_KINDS or not window[1] < window[2]:
                raise ConfigurationError(f"link fault window {window!r}: give (kind, start, end, value) with kind "
                                         f"one of {', '.join(FAULT_KINDS)} and start < end")

    @property
    def byte_time(self) -> float:
        return self.bits_per_byte / self.baudrate

    def with_(self, **changes) -> "LinkSettings":
        return replace(self, **changes)


FAULT_KINDS = ("mute", "disconnect", "loss", "corruption", "latency", "jitter")


def _in(t: float, start: float | None, end: float | None) -> bool:
    return start is not None and t >= start and (end is None or t < end)


class Link:
    """Bytes between a host port and one :class:`~testbed.robots.firmware.EmulatedFirmware`."""

    def __init__(self, firmware, settings: LinkSettings | None = None, seed: int | str = 0,
                 register: bool = True):
        self.firmware = firmware
        self.world = firmware.world
        self.settings = settings or LinkSettings()
        self.byte_time = self.settings.byte_time
        self._rng = random.Random(f"link-{seed}")
        self._to_robot: deque = deque()     # [first_arrival, interval, bytes]
        self._to_host: deque = deque()      # [first_arrival, interval, bytes, position]
        self.host_tx_free = -math.inf       # when the host's last byte has left
        self._robot_last = -math.inf        # arrival of the last byte queued to the robot
        self._host_last = -math.inf         # arrival of the last byte queued to the host
        self.bytes_to_robot = 0
        #: Arrival at the firmware of the next bytes in flight (the World reads it; inf if none).
        self.next_time = math.inf
        self.bytes_to_host = 0
        self.mute_at = self.settings.mute_at
        self.unmute_at = self.settings.unmute_at
        self.disconnect_at = self.settings.disconnect_at
        self.reconnect_at = self.settings.reconnect_at
        self._windows = tuple(self.settings.faults)
        #: Fault windows count from here; until :meth:`set_fault_origin` is called they are
        #: closed (connecting to the robots comes before the run's clock starts).
        self.fault_origin = math.inf
        self._faulty = (self.settings.loss > 0 or self.settings.corruption > 0
                        or any(w[0] in ("loss", "corruption") for w in self._windows))
        self._timed = any(w[0] in ("latency", "jitter") for w in self._windows)
        self._blocking = any(w[0] in ("mute", "disconnect") for w in self._windows)
        s = self.settings
        self._mean_latency, self._jitter, self._min_latency = s.latency, s.jitter, s.min_latency
        self._fixed_latency = max(s.min_latency, s.latency)
        self._gauss = self._rng.gauss
        firmware.byte_time = self.byte_time
        if register:
            self.world.add_event_source(self)
        self._collect()

    def reset(self, t: float) -> None:
        """A new connection at ``t``, as a new Bluetooth connection starts: bytes in flight either
        way (sent by an earlier client and not yet at the robot, replies not yet read) are dropped,
        the next bytes either way start from ``t``, and the firmware forgets a half-read command
        (:meth:`EmulatedFirmware.clear_link_state`); the robot keeps its speeds, counters, LEDs
        and camera settings. Call it after the World has processed the events up to ``t``."""
        self._to_robot.clear()
        self._to_host.clear()
        self.next_time = math.inf
        self.host_tx_free = self._robot_last = self._host_last = t
        self.firmware.clear_link_state()

    # -- faults, at run time -----------------------------------------------------------------

    def disconnect(self, t: float, until: float | None = None) -> None:
        """Drop the connection from ``t`` (until ``until``, or for good)."""
        self.disconnect_at, self.reconnect_at = t, until

    def mute(self, t: float, until: float | None = None) -> None:
        """Make the robot stop answering from ``t`` (until ``until``, or for good)."""
        self.mute_at, self.unmute_at = t, until

    def set_fault_origin(self, t0: float) -> None:
        """The settings' fault windows count from ``t0`` on the link's clock (the run's start)."""
        self.fault_origin = float(t0)

    def _extra(self, kind: str, t: float) -> float:
        """Sum of the values of the ``kind`` windows open at ``t`` (0 if none)."""
        t = t - self.fault_origin
        return sum(w[3] for w in self._windows if w[0] == kind and w[1] <= t < w[2])

    def _window_open(self, kind: str, t: float) -> bool:
        t = t - self.fault_origin
        return any(w[0] == kind and w[1] <= t < w[2] for w in self._windows)

    def _window_starts(self, kind: str, t0: float, t1: float) -> float | None:
        """The first start of a ``kind`` window within [t0, t1] (clock time), else None."""
        o = self.fault_origin
        if o == math.inf:
            return None
        starts = [w[1] + o for w in self._windows if w[0] == kind and t0 <= w[1] + o <= t1]
        return min(starts) if starts else None

    def is_down(self, t: float) -> bool:
        return _in(t, self.disconnect_at, self.reconnect_at) or (self._blocking and self._window_open("disconnect", t))

    def is_muted(self, t: float) -> bool:
        return _in(t, self.mute_at, self.unmute_at) or (self._blocking and self._window_open("mute", t))

    def _latency(self, t: float = 0.0) -> float:
        if self._timed:
            mean = self._mean_latency + self._extra("latency", t)
            jitter = self._jitter + self._extra("jitter", t)
            latency = self._gauss(mean, jitter) if jitter > 0 else mean
            return latency if latency > self._min_latency else self._min_latency
        if self._jitter > 0:
            latency = self._gauss(self._mean_latency, self._jitter)
            return latency if latency > self._min_latency else self._min_latency
        return self._fixed_latency

    def _damage(self, data: bytes, t: float = 0.0) -> bytes:
        rng = self._rng
        loss, corruption = self.settings.loss, self.settings.corruption
        if self._windows:
            loss = min(0.99, loss + self._extra("loss", t))
            corruption = min(0.99, corruption + self._extra("corruption", t))
            if not (loss or corruption):
                return data
        out = bytearray()
        for b in data:
            if loss and rng.random() < loss:
                continue
            if corruption and rng.random() < corruption:
                b ^= 1 << rng.randrange(8)
            out.append(b)
        return bytes(out)

    # -- host -> robot -----------------------------------------------------------------------

    def host_write(self, data: bytes, t: float) -> float:
        """Queue ``data`` written by the host at ``t``; returns when its last byte has left."""
        if (self.disconnect_at is not None or self._blocking) and self.is_down(t):
            raise LinkDown(t)
        n = len(data)
        if n == 0:
            return max(t, self.host_tx_free)
        bt = self.byte_time
        start = t if t > self.host_tx_free else self.host_tx_free
        self.host_tx_free = start + n * bt
        first = start + bt + self._latency(start)
        if first < self._robot_last + bt:
            first = self._robot_last + bt
        self._robot_last = first + (n - 1) * bt
        if ((self.mute_at is not None and _in(first, self.mute_at, self.unmute_at))
                or (self.disconnect_at is not None and _in(first, self.disconnect_at, self.reconnect_at))
                or (self._blocking and (self.is_muted(first) or self.is_down(first)))):
            return self.host_tx_free  # lost in the air
        if self._faulty:
            data = self._damage(data, first)
        queue = self._to_robot
        queue.append((first, bt, data if type(data) is bytes else bytes(data)))
        # from the queue's head, not only when this message is alone in it: an arrival time left
        # unset would make the robot deaf to every later message
        self.next_time = queue[0][0]
        self.bytes_to_robot += len(data)
        return self.host_tx_free

    def next_event_time(self) -> float:
        """When the next bytes reach the firmware (inf if none are in flight)."""
        return self.next_time

    def process_next_event(self) -> None:
        queue = self._to_robot
        first, bt, data = queue.popleft()
        self.next_time = queue[0][0] if queue else math.inf
        self.firmware.feed(data, first, bt)
        self._collect()

    # -- robot -> host -----------------------------------------------------------------------

    def _collect(self) -> None:
        outputs = self.firmware.outputs
        if not outputs:
            return
        bt = self.byte_time
        for start, data in outputs:
            first = start + bt + self._latency(start)
            if first < self._host_last + bt:
                first = self._host_last + bt
            self._host_last = first + (len(data) - 1) * bt
            if self.disconnect_at is not None and _in(first, self.disconnect_at, self.reconnect_at):
                continue
            if self._blocking and self.is_down(first):
                continue
            if self._faulty:
                data = self._damage(data, first)
            if data:
                self._to_host.append([first, bt, data, 0])
                self.bytes_to_host += len(data)
        outputs.clear()

    def _arrival_of(self, count: int) -> float:
        """Arrival time of the ``count``-th queued byte for the host (inf if not queued yet)."""
        for first, bt, data, pos in self._to_host:
            left = len(data) - pos
            if count <= left:
                return first + (pos + count - 1) * bt
            count -= left
        return math.inf

    def next_host_arrival(self) -> float:
        """When the next byte not yet read by the host arrives (inf if none is on its way)."""
        if not self._to_host:
            return math.inf
        first, bt, _, pos = self._to_host[0]
        return first + pos * bt

    def take_arrived(self, t: float) -> bytes:
        """Remove and return every byte that has reached the host by ``t`` (events not processed)."""
        return self._take(1 << 30, t)

    def host_available(self, t: float) -> int:
        """Bytes that have reached the host by ``t`` (events up to ``t`` processed first)."""
        if not self._to_host and self.next_time > t:
            # nothing on its way back and no byte reaches this firmware by t, so no reply can
            # have arrived (the world still processes the other robots' events, later, in order)
            return 0
        self.world.process_events_until(t)
        if not self._to_host:
            return 0
        n = 0
        for first, bt, data, pos in self._to_host:
            if first + pos * bt > t:
                break
            arrived = len(data) if t - first >= (len(data) - 1) * bt else int((t - first) / bt + 1e-9) + 1
            n += arrived - pos
            if arrived < len(data):
                break
        return n

    def _take(self, size: int, t: float) -> bytes:
        """Remove and return up to ``size`` bytes that have arrived by ``t``."""
        queue = self._to_host
        if queue:
            first, bt, data, pos = queue[0]
            n = len(data)
            if pos == 0 and size == n and first + (n - 1) * bt <= t:
                queue.popleft()  # the usual case: exactly one whole reply
                return data
        out = []
        while size > 0 and queue:
            chunk = queue[0]
            first, bt, data, pos = chunk
            if first + pos * bt > t:
                break
            arrived = len(data) if t - first >= (len(data) - 1) * bt else int((t - first) / bt + 1e-9) + 1
            k = min(arrived, pos + size)
            out.append(data[pos:k])
            size -= k - pos
            if k == len(data):
                queue.popleft()
            else:
                chunk[3] = k
                break
        return b"".join(out)

    def host_read(self, size: int, now: float, deadline: float) -> tuple[bytes, float]:
        """Read up to ``size`` bytes: returns them and the time the read returns.

        That time is the arrival of the ``size``-th byte if it comes by ``deadline``, else the
        deadline. Raises :class:`LinkDown` (with the time it happened) if the connection is or
        goes down before the bytes arrive.
        """
        if (self.disconnect_at is not None or self._blocking) and self.is_down(now):
            raise LinkDown(now)
        world = self.world
        while True:
            t_n = self._arrival_of(size)
            if t_n <= deadline:
                break
            if not world.process_next_event(deadline):
                break
        t_end = t_n if t_n <= deadline else deadline
        if self.disconnect_at is not None and now <= self.disconnect_at <= t_end:
            raise LinkDown(self.disconnect_at)
        if self._blocking:
            down = self._window_starts("disconnect", now, t_end)
            if down is not None:
                raise LinkDown(down)
        return self._take(size, t_end), t_end

    def discard_host_input(self, t: float) -> int:
        """Throw away what has reached the host by ``t``; returns how many bytes."""
        return len(self._take(1 << 30, t)) if self.host_available(t) else 0
