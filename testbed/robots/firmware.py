"""An emulated E-puck firmware: a bytes-in, bytes-out state machine driving a robot of a World.

It answers the advanced sercom protocol command by command as GCtronic's firmware does:
e-puck1 ``program/DemoGCtronic-complete/Asercom.c`` (``run_asercom``, version 1.2.2, the
Bluetooth path, e-puck 1.1/1.2 hardware) and e-puck2 ``src/epuck1x/Asercom2.c``
(``run_asercom2``, version 2.0, the Bluetooth path through the ESP32). The command table, with
the source of every row, is in :mod:`testbed.robots.protocol_table` and docs/protocol.md.

- the first byte of a command decides the mode: negative (as a signed char) starts a binary
  sequence, positive an ASCII line, a lone 0 is ignored;
- ASCII: leading ``\\r``/``\\n`` skipped, the line ends at the first ``\\r`` or ``\\n``, the first
  letter is upper-cased unless it is ``b`` or ``g``; arguments are read like ``sscanf`` into
  variables that live across commands, so a missing argument keeps the old value; unknown
  commands answer ``z,Command not found``;
- binary: commands up to a 0x00; each takes exactly the argument bytes its ``case`` reads (an
  argument byte is never taken as a command, a 0 among them is an argument), replies are
  collected and sent together after the 0x00, little-endian; unknown codes are ignored;
  e-puck1 ``-U`` sends its 600-byte microphone buffer at once, ahead of the sequence's reply;
- speeds clamped to +-1000 (e-puck1) / +-1100 (e-puck2); the e-puck1 motor runs at
  ``10000 / floor(10000 / |v|)`` steps/s; step counters wrap at 16 bits (e-puck1) or 32 bits
  (e-puck2; binary replies carry the low 16 bits);
- boot banner (twice at power-on on e-puck1, and after ``R``); e-puck2 ignores ``R``;
- the e-puck1 receive buffer holds 64 bytes, and the firmware does not read while it sends a
  reply (it blocks until the reply is on the wire at the baud rate): bytes beyond a full buffer
  are lost.

Time: :meth:`EmulatedFirmware.feed` takes the arrival time of each byte; a command takes
effect at the arrival of its last byte (or when the firmware is free again), which is when the
robot's wheels change speed in the World. Replies come out as ``(start_time, bytes)``; the
link puts them on the wire.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigurationError
from testbed.robots import codec
from testbed.robots.sensors import AMBIENT_VALUE, floor_readings, proximity_readings, tof_distance_mm

BANNER = (b"\x0c\x07WELCOME to the SerCom protocol on e-Puck\r\n"
          b'the EPFL education robot type "H" for help\r\n')
NOT_FOUND = b"z,Command not found\r\n"


def _help(battery_line: str, gyro: bool, floor: bool, temperature: bool) -> bytes:
    """The ``H`` text of the Bluetooth path (``case 'H'`` of run_asercom / run_asercom2)."""
    lines = ['"A"               Accelerometer',
             '"B,#"             Body led 0=off 1=on 2=inverse',
             battery_line,
             '"C"               Selector position',
             '"D,#,#"           Set motor speed left,right',
             '"E"               Get motor speed left,right',
             '"F,#"             Front led 0=off 1=on 2=inverse',
             '"G"               IR receiver']
    if gyro:
        lines.append('"g"               Gyro')
    lines += ['"H"               Help',
              '"I"               Get camera parameter',
              '"J,#,#,#,#,#,#"   Set camera parameter mode,width,heigth,zoom(1,4 or 8),x1,y1',
              '"K"               Calibrate proximity sensors',
              '"L,#,#"           Led number,0=off 1=on 2=inverse']
    if floor:
        lines.append('"M"               Floor sensors')
    lines += ['"N"               Proximity',
              '"O"               Light sensors',
              '"P,#,#"           Set motor position left,right',
              '"Q"               Get motor position left,right',
              '"R"               Reset e-puck',
              '"S"               Stop e-puck and turn off leds',
              '"T,#"             Play sound 1-5 else stop sound']
    if temperature:
        lines.append('"t"               Temperature')
    lines += ['"U"               Get microphone amplitude',
              '"V"               Version of SerCom',
              '"W"               Write I2C (mod,reg,val)',
              '"Y"               Read I2C val=(mod,reg)']
    # the help starts with a bare "\n" (uart1_send_static_text("\n")), then one line per command
    return b"\n" + "".join(line + "\r\n" for line in lines).encode()


@dataclass(frozen=True)
class Flavour:
    """What differs between firmware versions and builds."""

    name: str
    version_line: str
    hw_version: int
    max_speed: int
    counter_bits: int          # inside the firmware; binary replies always carry 16 bits
    int_bits: int              # width of the C ``int`` sscanf writes into
    quantised_steps: bool      # e-puck1 step timer: 10000 / floor(10000 / |v|)
    resets_on_r: bool
    power_on_banners: int
    selector_line: bool
    rx_buffer: int
    epuck2_commands: bool
    floor_sensors: bool        # built with FLOOR_SENSORS (and CLIFF_SENSORS)
    version13: bool            # isEpuckVersion1_3(): gyro, temperature, battery ADC fitted
    image_max: int             # largest camera image J accepts (BUFFER_SIZE / IMAGE_MAX_SIZE)
    description: str = ""

    @property
    def family(self) -> str:
        """``epuck1`` or ``epuck2``: the hardware the firmware runs on. The e-puck1 family's motor
        step timer counts 0.1 ms ticks, so its step rates are quantised (``quantised_steps``)."""
        return "epuck2" if self.epuck2_commands else "epuck1"

    @property
    def help_text(self) -> bytes:
        battery = ('"b"               Battery value' if self.version13
                   else '"b"               Battery state (1=ok, 0=low)')
        return _help(battery, self.version13, self.floor_sensors, self.version13)


_EPUCK1_VERSION = "v,Version 1.2.2 August 2008 GCtronic"
EPUCK1 = Flavour("epuck1", _EPUCK1_VERSION, 0x1110, 1000, 16, 16, True, True, 2, True, 64, False,
                 True, False, 48 * 36 * 2,
                 "e-puck1 factory firmware 1.2.2 (Asercom.c), floor and cliff sensors fitted")
EPUCK1_NO_FLOOR = Flavour("epuck1-nofloor", _EPUCK1_VERSION, 0x1110, 1000, 16, 16, True, True, 2, True,
                          64, False, False, False, 48 * 36 * 2,
                          "e-puck1 firmware 1.2.2 built without FLOOR_SENSORS (no ground module)")
# Webots' e-puck remote control waits for this version line before it talks; the commands are
# those of the factory firmware.
EPUCK1_WEBOTS = Flavour("epuck1-webots", "v,Version 1.5.3 November 2016 (Webots)", 0x1110, 1000, 16, 16,
                        True, True, 2, True, 64, False, True, False, 48 * 36 * 2,
                        "e-puck1 with the Webots remote-control firmware banner")
# The e-puck2's ESP32 and main processor buffer more than the e-puck1 UART; no documented size.
# HW version: its ReadEE() answers 0xFFF7 for the camera word (src/epuck1x/DataEEPROM.c).
EPUCK2 = Flavour("epuck2", "v,Version 2.0 January 2018 GCtronic", 0xFFF7, 1100, 32, 32, False,
                 False, 1, False, 1024, True, True, True, 52 * 39 * 2 + 3 + 80 - 3,
                 "e-puck2 main processor 2.0 (Asercom2.c), Bluetooth through the ESP32")
FLAVOURS = {f.name: f for f in (EPUCK1, EPUCK1_NO_FLOOR, EPUCK1_WEBOTS, EPUCK2)}
_ALIASES = {"webots": "epuck1-webots", "epuck1webots": "epuck1-webots", "epuck1nofloor": "epuck1-nofloor",
            "epuck1factory": "epuck1"}


def flavour_by_name(name) -> Flavour:
    """A :class:`Flavour` by name (``epuck1``, ``epuck1-nofloor``, ``epuck1-webots``, ``epuck2``)."""
    if isinstance(name, Flavour):
        return name
    key = str(name).lower().replace("_", "-").replace("e-puck", "epuck")
    if key in FLAVOURS:
        return FLAVOURS[key]
    key = _ALIASES.get(key.replace("-", ""), key.replace("-", ""))
    for flavour in FLAVOURS.values():
        if key in (flavour.name, flavour.name.replace("-", "")):
            return flavour
    raise ConfigurationError(
        f"unknown firmware flavour {name!r}; choose one of: {', '.join(FLAVOURS)}")


def flavour_by_version(version_line: str) -> Flavour:
    """The flavour whose ``V`` reply starts with ``version_line`` (``v,`` optional); builds that
    share a version line (with and without floor sensors) share their motor clamp, so the first
    one is as good as any for the speed limit. An unknown line is taken as the e-puck1 factory
    firmware, the most common one (and the lowest clamp)."""
    text = version_line.strip()
    if not text.startswith("v,"):
        text = "v," + text
    for flavour in FLAVOURS.values():
        if text.startswith(flavour.version_line):
            return flavour
    if "Webots" in text:
        return EPUCK1_WEBOTS
    if "Version 2." in text:
        return EPUCK2
    return EPUCK1


def quantised_per_robot(flavour, n_robots: int) -> np.ndarray:
    """(N,) bool: which robots run the e-puck1 family's quantised step timer.

    flavour: one name for all robots, a comma-separated name per robot (a scenario's
    ``link.flavour``), or a list of names / :class:`Flavour`.
    """
    if isinstance(flavour, str) and "," in flavour:
        flavour = [name.strip() for name in flavour.split(",")]
    names = [flavour] if isinstance(flavour, (str, Flavour)) else list(flavour)
    flavours = [flavour_by_name(name) for name in names]
    if len(flavours) == 1:
        flavours = flavours * n_robots
    if len(flavours) != n_robots:
        raise ConfigurationError(f"firmware flavour: give one name for all robots or exactly {n_robots} "
                                 f"(one per robot), got {len(flavours)}")
    return np.array([f.family == "epuck1" and f.quantised_steps for f in flavours], dtype=bool)


def quantised_rate(speed: int) -> float:
    """e-puck1 real step rate for a commanded speed: the step timer counts 0.1 ms ticks."""
    if speed == 0:
        return 0.0
    rate = 10000.0 / math.floor(10000.0 / abs(speed))
    return rate if speed > 0 else -rate


# Table over every clamped e-puck1 speed (negative indices wrap to the negative speeds).
_QUANTISED = [quantised_rate(v) for v in range(0, 1001)] + [quantised_rate(v) for v in range(-1000, 0)]


def _wrap(value: int, bits: int) -> int:
    half = 1 << (bits - 1)
    return ((value + half) & ((1 << bits) - 1)) - half


def scan_ints(text: str, count: int) -> list[int]:
    """Arguments after ``X`` like ``sscanf(text, "X,%d,%d...")``: stops at the first mismatch."""
    values = []
    pos = 1
    n = len(text)
    for _ in range(count):
        if pos >= n or text[pos] != ",":
            break
        pos += 1
        while pos < n and text[pos] in " \t\n\v\f\r":
            pos += 1
        start = pos
        if pos < n and text[pos] in "+-":
            pos += 1
        digits = pos
        while pos < n and "0" <= text[pos] <= "9":
            pos += 1
        if pos == digits:
            break
        values.append(int(text[start:pos]))
    return values


_IDLE, _ASCII_SKIP, _ASCII_LINE, _BINARY, _BINARY_ARGS = range(5)
_SET_SPEED_CODE = codec.SET_SPEED
_MAX_LINE = 100
_PAIR = struct.Struct("<hh")
_U16X8 = struct.Struct("<8H")
_CAMERA_DEFAULT = (1, 40, 40, 8)        # RGB_565_MODE, 40 x 40, zoom 8 (run_asercom's defaults)
#: e-puck2 battery: a charged-enough cell at 3.9 V; raw = V * 4096 * 330/(220+330) / 3.0 (ADC).
BATTERY_VOLTS = 3.9
BATTERY_RAW = int(BATTERY_VOLTS * 4096 * (330 / 550) / 3.0)
BATTERY_PERCENT = int((BATTERY_RAW / (4096 * (330 / 550) / 3.0) - 3.4) * 100 / (4.2 - 3.4))
TEMPERATURE = 25                         # deg C, e-puck2 IMU temperature
#: e-puck2 gyro digits per deg/s: int16 over +-250 deg/s (MPU-9250 / ICM-20948 at 250 dps).
GYRO_RAW_PER_DPS = 32768 / 250
#: e-puck1 -U: int e_mic_scan[3][MIC_SAMP_NB=100], raw 12-bit ADC samples; a quiet room holds
#: them at the mid-scale offset (so e_get_micro_volume, highest - lowest, is 0).
MIC_SCAN = struct.pack("<300h", *([2048] * 300))


def _byte(value: int) -> int:
    return value & 0xFF


class EmulatedFirmware:
    """The firmware of one emulated robot (index ``robot`` of ``world``).

    Parameters
    ----------
    world: the :class:`~testbed.robots.world.World` whose robot it drives.
    robot: index of the robot in the world.
    flavour: a name of :data:`FLAVOURS` ("epuck1", "epuck1-nofloor", "epuck1-webots",
        "epuck2") or a :class:`Flavour`.
    byte_time: seconds per byte on the serial line (10 bits at 115200 baud), used for how long
        the firmware is busy sending a reply.
    selector: selector position reported by ``C`` and the e-puck1 banner.
    power_on_time: time of the boot banner(s); ``None`` for no banner (as if booted long ago).
    """

    def __init__(self, world, robot: int, flavour="epuck1", byte_time: float = 10 / 115200,
                 selector: int = 3, power_on_time: float | None = 0.0):
        self.world = world
        self.robot = int(robot)
        if not 0 <= self.robot < world.n_robots:
            raise ConfigurationError(f"robot index {robot} is not in the world (0..{world.n_robots - 1})")
        self.flavour = flavour_by_name(flavour)
        self.byte_time = float(byte_time)
        self.selector = int(selector)
        self.outputs: list[tuple[float, bytes]] = []
        self.dropped_bytes = 0
        self.images_sent = 0
        self._busy_until = -math.inf
        self._tx_free = -math.inf
        self._fifo: list[int] = []
        # Times at which bytes already taken out of the receive buffer (read ahead at the end of
        # a write, so that they need no later call) are really read: until then they still fill
        # the buffer, so that it overflows the same way however the bytes were split in writes.
        self._read_ahead: deque = deque()
        self._binary = self._binary_table()
        self._reset_state()
        self._state = _IDLE
        if power_on_time is not None:
            for _ in range(self.flavour.power_on_banners):
                self._emit(power_on_time, self._banner())

    # -- state -------------------------------------------------------------------------------

    def _reset_state(self) -> None:
        self.speed_left = 0            # last commanded, as sent (what ``E`` reports)
        self.speed_right = 0
        self.ring_leds = [0] * 8
        self.body_led = 0
        self.front_led = 0
        self.rgb_leds = (0,) * 12
        self.obstacle_avoidance = False
        # The variables the firmware's sscanf writes into live across commands (statics of its
        # main loop): a missing argument reuses the last value given, and B, F and L share one
        # LED action variable; W, Y and Z share mod, reg and val.
        self._position = [0, 0]
        self._led_number = 0
        self._led_action = 0
        self._sound = 0
        self._i2c = [0, 0, 0]          # mod, reg, val
        self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom = _CAMERA_DEFAULT
        self.cam_size = self.cam_width * self.cam_height * 2
        self.cam_x1 = self.cam_y1 = -1
        self._state = _IDLE
        self._line = bytearray()
        self._reply = bytearray()
        self._cmd = 0
        self._args = bytearray()
        self._need = 0
        t = max(self.world.time, self._busy_until)
        steps_l, steps_r = self.world.wheel_steps(self.robot, t)
        self._step_offset = [-math.floor(steps_l + 1e-9), -math.floor(steps_r + 1e-9)]

    def _banner(self) -> bytes:
        head = f"Selector pos {self.selector}\r\n".encode() if self.flavour.selector_line else b""
        return head + BANNER

    def step_counters(self, t: float) -> tuple[int, int]:
        """Step counters at ``t`` as the firmware holds them (16 or 32 bits, wrapped)."""
        sl, sr = self.world.wheel_steps(self.robot, t)
        bits = self.flavour.counter_bits
        return (_wrap(math.floor(sl + 1e-9) + self._step_offset[0], bits),
                _wrap(math.floor(sr + 1e-9) + self._step_offset[1], bits))

    def _set_counters(self, t: float, left: int, right: int) -> None:
        sl, sr = self.world.wheel_steps(self.robot, t)
        self._step_offset = [left - math.floor(sl + 1e-9), right - math.floor(sr + 1e-9)]

    def _set_speeds(self, t: float, left: int, right: int) -> None:
        self.speed_left, self.speed_right = left, right
        limit = self.flavour.max_speed
        cl = left if -limit <= left <= limit else (limit if left > 0 else -limit)
        cr = right if -limit <= right <= limit else (limit if right > 0 else -limit)
        if self.flavour.quantised_steps:
            rl, rr = _QUANTISED[cl], _QUANTISED[cr]
        else:
            rl, rr = float(cl), float(cr)
        self.world.set_wheel_rates(self.robot, t, rl, rr)

    def _set_led(self, led: int, state: int) -> None:
        """Binary -'L' numbering: 0-7 ring, 8 body, 9 front, any other: all eight ring LEDs."""
        if led == 8:
            self.body_led = _led_state(self.body_led, state)
        elif led == 9:
            self.front_led = _led_state(self.front_led, state)
        else:
            self._set_ring_led(led, state)

    def _set_ring_led(self, led: int, state: int) -> None:
        """``e_set_led``: LED 0-7, any other number sets all eight."""
        if 0 <= led <= 7:
            self.ring_leds[led] = _led_state(self.ring_leds[led], state)
        else:
            self.ring_leds = [_led_state(s, state) for s in self.ring_leds]

    # -- sensors as the firmware reads them ----------------------------------------------------

    def _accel_raw(self) -> tuple[int, int, int]:
        # Level robot at rest: gravity on z only (e-puck1 raw offsets about 2048).
        return (2048, 2048, 2048 + 650) if not self.flavour.epuck2_commands else (0, 0, 2000)

    def floor_values(self, t: float) -> list[int]:
        """Ground 0-2 and cliff 0-1 values (``get_ground_prox`` / the ground module's registers)."""
        return floor_readings(self.world, self.robot, t)

    def camera_image(self, t: float) -> bytes:
        """The ``cam_size`` bytes of the image the camera settings of ``J`` give, at ``t``."""
        from testbed.robots import onboard_camera

        self.images_sent += 1
        return onboard_camera.image_bytes(
            self.world, self.robot, t, self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom,
            None if self.cam_x1 == -1 else self.cam_x1, None if self.cam_y1 == -1 else self.cam_y1,
            size=max(self.cam_size, 0))

    # -- bytes in ----------------------------------------------------------------------------

    def feed(self, data: bytes, t_first: float, byte_interval: float) -> None:
        """Take ``data`` whose byte k arrives at ``t_first + k * byte_interval``.

        Replies are appended to :attr:`outputs` as ``(start_time, bytes)``.
        """
        fifo = self._fifo
        n = len(data)
        if (n == 6 and data[0] == _SET_SPEED_CODE and data[5] == 0 and not fifo and self._state == _IDLE
                and t_first >= self._busy_until):
            # the loop's command of every control tick, whole and with the firmware free: what the
            # byte-by-byte path below does with it, without the per-byte state changes
            left, right = _PAIR.unpack_from(data, 1)
            self._set_speeds(t_first + 4 * byte_interval, left, right)
            return
        cap = self.flavour.rx_buffer
        read_ahead = self._read_ahead
        i = 0
        while i < n:
            t = t_first + i * byte_interval
            if fifo and t >= self._busy_until:
                self._drain(t)
            if t < self._busy_until:
                while read_ahead and read_ahead[0] <= t:
                    read_ahead.popleft()
                if len(fifo) + len(read_ahead) < cap:
                    fifo.append(data[i])
                else:
                    self.dropped_bytes += 1
                i += 1
                continue
            b = data[i]
            state = self._state
            if b and (state == _BINARY or (state == _IDLE and b >= 0x80)):
                j = self._feed_binary(data, t_first, byte_interval, i)
                if j != i:
                    i = j
                    continue
            self._byte(b, t)
            i += 1
        if fifo:
            self._drain(math.inf)

    def _feed_binary(self, data: bytes, t_first: float, byte_interval: float, start: int) -> int:
        """Whole binary commands from ``data[start]`` on, the firmware being free; returns
        where it stopped (``start`` if the first command is not complete in ``data``).

        The firmware becomes busy when it sends: at the sequence's 0x00, or in a handler that
        sends at once (-U's microphone scan waits for the one before to go out). Up to there no
        byte has to wait in the receive buffer and no byte-by-byte state is needed; after such a
        handler it stops, and the next bytes take the buffered path of :meth:`feed` (the state
        stays binary, the sequence's reply kept).
        """
        table = self._binary
        if self._state == _IDLE:
            self._state = _BINARY
            self._reply = bytearray()
        n = len(data)
        i = start
        while i < n:
            b = data[i]
            if b == 0:
                self._end_sequence(t_first + i * byte_interval)
                return i + 1
            if b == _SET_SPEED_CODE and i + 4 < n:   # the command of every control tick
                left, right = _PAIR.unpack_from(data, i + 1)
                self._set_speeds(t_first + (i + 4) * byte_interval, left, right)
                i += 5
                continue
            entry = table.get(b)
            if entry is None:
                i += 1                                # unknown: ignored ("silently ignored")
                continue
            need, handler = entry
            if need == 0:
                self._reply += handler(self, b"", t_first + i * byte_interval)
                i += 1
            elif i + need < n:
                self._reply += handler(self, data[i + 1:i + 1 + need], t_first + (i + need) * byte_interval)
                i += need + 1
            else:
                return i
            if self._busy_until > t_first + i * byte_interval:
                # (a handler that sends, as -U's second scan waiting for the first to go out:
                # the next bytes wait in the receive buffer, which the byte-by-byte path keeps)
                return i
        return i

    def _end_sequence(self, t: float) -> None:
        self._state = _IDLE
        if self._reply:
            reply = bytes(self._reply)
            self._reply = bytearray()
            self._emit(t, reply)

    def _drain(self, until: float) -> None:
        """Read buffered bytes once the firmware is free again (at its busy-until time)."""
        fifo = self._fifo
        read_ahead = self._read_ahead
        while fifo and self._busy_until <= until:
            b = fifo.pop(0)
            read_ahead.append(self._busy_until)
            self._byte(b, self._busy_until)

    def _emit(self, t: float, data: bytes, blocking: bool = True) -> None:
        """Put ``data`` on the wire from ``t`` (after whatever is still going out).

        ``blocking``: the firmware waits until it is sent (``while (e_uart1_sending())``) and
        reads nothing meanwhile; otherwise it goes on reading (e-puck1 ``-U``'s buffer).
        """
        start = max(t, self._busy_until, self._tx_free)
        self.outputs.append((start, bytes(data)))
        self._tx_free = start + len(data) * self.byte_time
        # e_send_uart1_char itself waits for the previous transmission to end (reading nothing)
        self._busy_until = self._tx_free if blocking else start

    def clear_link_state(self) -> None:
        """A new connection: drop bytes waiting in the receive buffer and any half-read command
        (a Bluetooth connection that drops loses them); the robot's state stays."""
        self._fifo.clear()
        self._read_ahead.clear()
        self._state = _IDLE
        self._line = bytearray()
        self._reply = bytearray()
        self._args = bytearray()
        self.outputs.clear()

    def _byte(self, b: int, t: float) -> None:
        state = self._state
        if state == _BINARY:
            if b == 0:
                self._end_sequence(t)
                return
            entry = self._binary.get(b)
            if entry is None:
                return
            need, handler = entry
            if need:
                self._cmd, self._need, self._args = b, need, bytearray()
                self._state = _BINARY_ARGS
            else:
                self._reply += handler(self, b"", t)
        elif state == _BINARY_ARGS:
            self._args.append(b)
            if len(self._args) == self._need:
                self._state = _BINARY
                self._reply += self._binary[self._cmd][1](self, bytes(self._args), t)
        elif state == _ASCII_LINE:
            if b == 10 or b == 13:
                self._state = _IDLE
                line = bytes(self._line)
                self._line = bytearray()
                self._ascii(line, t)
            elif len(self._line) < _MAX_LINE:
                self._line.append(b)
        elif state == _ASCII_SKIP:
            if b != 10 and b != 13:
                self._line = bytearray((b,))
                self._state = _ASCII_LINE
        else:  # idle: the first byte decides the mode
            if b == 0:
                return
            if b >= 0x80:
                self._state = _BINARY
                self._reply = bytearray()
                self._byte(b, t)
            elif b == 10 or b == 13:
                self._state = _ASCII_SKIP
            else:
                self._line = bytearray((b,))
                self._state = _ASCII_LINE

    # -- binary ------------------------------------------------------------------------------
    # Each handler takes the argument bytes its case reads and returns the bytes it appends to
    # the sequence's reply (b"" for setters).

    def _binary_table(self) -> dict[int, tuple[int, object]]:
        from testbed.robots.protocol_table import binary_table

        return {row.code: (row.args, getattr(EmulatedFirmware, row.handler))
                for row in binary_table(self.flavour)}

    def _b_set_speed(self, args, t):
        self._set_speeds(t, *_PAIR.unpack(args))
        return b""

    def _b_set_steps(self, args, t):
        self._position = list(_PAIR.unpack(args))
        self._set_counters(t, *self._position)
        return b""

    def _b_set_led(self, args, t):
        # c1, c2 are (signed) chars: a byte >= 0x80 is a huge unsigned LED number (all ring LEDs)
        self._set_led(args[0], args[1])
        return b""

    def _b_get_speed(self, args, t):
        return _PAIR.pack(_wrap(self.speed_left, 16), _wrap(self.speed_right, 16))

    def _b_get_steps(self, args, t):
        sl, sr = self.world.wheel_steps(self.robot, t)
        offset = self._step_offset
        # the low 16 bits, as int16, whatever the counter width inside
        return _PAIR.pack(((math.floor(sl + 1e-9) + offset[0] + 0x8000) & 0xFFFF) - 0x8000,
                          ((math.floor(sr + 1e-9) + offset[1] + 0x8000) & 0xFFFF) - 0x8000)

    def _b_proximity(self, args, t):
        return _U16X8.pack(*proximity_readings(self.world, self.robot, t))

    def _b_ambient(self, args, t):
        return _U16X8.pack(*([AMBIENT_VALUE] * 8))

    def _b_accel_raw(self, args, t):
        return struct.pack("<3h", *self._accel_raw())

    def _b_accel(self, args, t):
        return struct.pack("<3f", 0.0, 0.0, 0.0)

    def _b_battery(self, args, t):
        if self.flavour.version13:
            return struct.pack("<H", BATTERY_RAW)
        return b"\x01\x00"                      # BATT_LOW = 1 (battery ok), then a 0

    def gyro_raw(self, t: float) -> tuple[int, int, int]:
        """Gyro x, y, z at ``t`` in the firmware's raw units, offset-calibrated (getAllAxesGyro).

        A level robot turns about z only. e-puck2: +-250 deg/s full scale on int16
        (``GYRO_RAW2DPS = 250 / 32768`` in ``src/sensors/mpu9250.c``, the same 1/131 deg/s per
        digit as ``RAW_TO_DPS`` in ``src/epuck1x/acc_gyro/e_lsm330.c``), z up, so a left
        (counter-clockwise) turn reads positive. e-puck1 before 1.3 has no gyro: zeros.
        """
        if not self.flavour.version13:
            return (0, 0, 0)
        raw = round(math.degrees(self.world.turn_rate(self.robot, t)) * GYRO_RAW_PER_DPS)
        return (0, 0, max(-32768, min(32767, raw)))

    def _b_gyro(self, args, t):
        return struct.pack("<3h", *self.gyro_raw(t))

    def _b_temperature(self, args, t):
        # e-puck1 before 1.3: 0; e-puck2: the source's test is inverted (``gumstix_connected == 0``
        # sends 0), so the binary temperature is 0 there too.
        return b"\x00"

    def _b_floor(self, args, t):
        values = self.floor_values(t)
        if not self.flavour.floor_sensors:
            return bytes(6)
        if self.flavour.epuck2_commands:
            return struct.pack("<4H", *values[:4])   # get_ground_prox(0..3)
        return struct.pack("<5H", *values)           # ground 0-2, then cliff 0-1 (registers 13-16)

    def _b_mic_volume(self, args, t):
        return bytes(6)                         # e_get_micro_volume(0..2) of a quiet room

    def _b_mic_buffer(self, args, t):
        if self.flavour.epuck2_commands:
            return b""                          # run_asercom2: the case's body is commented out
        # e_send_uart1_char(e_mic_scan, 600) goes out at once and the firmware reads on; the
        # last scan index (one byte) joins the sequence's reply.
        self._emit(t, MIC_SCAN, blocking=False)
        return b"\x00"

    def _b_image(self, args, t):
        header = bytes((_byte(self.cam_mode), _byte(self.cam_width), _byte(self.cam_height)))
        return header + self.camera_image(t)

    def _b_i2c_write(self, args, t):
        # while (e_getchar_uart1((char*)&mod) == 0): each byte lands in the low byte of an int
        for k in range(3):
            self._i2c[k] = (self._i2c[k] & ~0xFF) | args[k]
        return b""

    def _b_i2c_read(self, args, t):
        for k in range(2):
            self._i2c[k] = (self._i2c[k] & ~0xFF) | args[k]
        self._i2c[2] = self._i2c_read(self._i2c[0] & 0xFF, self._i2c[1] & 0xFF)
        return bytes((_byte(self._i2c[2]),))

    def _b_rgb_panel(self, args, t):
        return b""                              # the RGB-panel extension is not fitted

    def _b_all_sensors(self, args, t):
        return self.sensor_block(t)

    def _b_all_actuators(self, args, t):
        self.apply_actuators(codec.Actuators.decode(bytes(args)), t)
        return b""

    def _b_rgb_leds(self, args, t):
        self.rgb_leds = tuple(args)
        return b""

    def _b_button(self, args, t):
        return b"\x00"

    def _b_four_mics(self, args, t):
        return bytes(8)

    def _b_tof(self, args, t):
        return struct.pack("<H", tof_distance_mm(self.world, self.robot, t))

    def _b_sd_state(self, args, t):
        return b"\x00"                          # no micro SD card

    def _b_enable(self, args, t):
        return b"\x00"                          # magnetometer / proximity / ToF state: success

    def _b_ignored(self, args, t):
        return b""

    def _i2c_read(self, mod: int, reg: int) -> int:
        """The ground module (0xC0) when fitted: big-endian registers of the five values."""
        if mod == 0xC0 and self.flavour.floor_sensors:
            values = self.floor_values(self.world.time)
            if reg < 6:
                value = values[reg // 2]
            elif 13 <= reg <= 16:
                value = values[3 + (reg - 13) // 2]
            else:
                return 0
            return (value >> 8) & 0xFF if reg % 2 == (0 if reg < 6 else 1) else value & 0xFF
        return 0

    def apply_actuators(self, act: codec.Actuators, t: float) -> None:
        """The e-puck2 actuator block (0xF7 or Wi-Fi)."""
        if act.values_are_steps:
            self._set_counters(t, act.left, act.right)
        else:
            self._set_speeds(t, act.left, act.right)
        self.obstacle_avoidance = act.obstacle_avoidance
        bits = act.leds
        for k, led in enumerate((0, 2, 4, 6)):
            self.ring_leds[led] = (bits >> k) & 1
        self.body_led = (bits >> 4) & 1
        self.front_led = (bits >> 5) & 1
        self.rgb_leds = tuple(act.rgb)

    def sensor_block(self, t: float) -> bytes:
        """The e-puck2 103-byte sensor block at time ``t`` (``case 0x8`` of run_asercom2)."""
        steps = self.step_counters(t)
        floor = self.floor_values(t)
        return codec.Sensors(
            accel_raw=self._accel_raw(), acceleration=0.0, orientation=0.0, inclination=0.0,
            gyro_raw=self.gyro_raw(t), magnetometer=(0.0, 0.0, 0.0), temperature=TEMPERATURE,
            proximity=tuple(proximity_readings(self.world, self.robot, t)),
            ambient=(AMBIENT_VALUE,) * 8, tof_mm=tof_distance_mm(self.world, self.robot, t),
            microphones=(0, 0, 0, 0), steps=steps, battery=BATTERY_RAW, sd_state=0,
            tv_remote=(0, 0, 0), selector=self.selector,
            ground_proximity=tuple(floor[:3]), ground_ambient=(1000, 1000, 1000),
        ).encode()

    # -- ASCII -------------------------------------------------------------------------------

    def _ascii(self, raw: bytes, t: float) -> None:
        raw = raw.split(b"\x00", 1)[0]  # a NUL ends the C string the firmware parses
        if not raw:
            self._emit(t, NOT_FOUND)
            return
        text = raw.decode("latin-1")
        first = text[0]
        if first not in "bg" and "a" <= first <= "z":
            text = first.upper() + text[1:]
        handler = self._ASCII_HANDLERS.get(text[0])
        reply = handler(self, text, t) if handler is not None else NOT_FOUND
        if reply:
            self._emit(t, reply)

    def _int_arg(self, value: int) -> int:
        return _wrap(value, self.flavour.int_bits)

    def _cmd_A(self, text, t):
        x, y, z = self._accel_raw()
        return f"a,{x},{y},{z}\r\n".encode()

    def _cmd_b(self, text, t):
        if self.flavour.version13:
            return f"b,{BATTERY_RAW} ({BATTERY_PERCENT}%)\r\n".encode()
        return b"b,1\r\n"                       # BATT_LOW: 1 = battery ok

    def _cmd_B(self, text, t):
        self.body_led = _led_state(self.body_led, self._led_action_arg(text))
        return b"b\r\n"

    def _cmd_C(self, text, t):
        return f"c,{self.selector}\r\n".encode()

    def _cmd_D(self, text, t):
        args = scan_ints(text, 2)
        left = self._int_arg(args[0]) if len(args) > 0 else self.speed_left
        right = self._int_arg(args[1]) if len(args) > 1 else self.speed_right
        self._set_speeds(t, left, right)
        return b"d\r\n"

    def _cmd_E(self, text, t):
        return f"e,{self.speed_left},{self.speed_right}\r\n".encode()

    def _cmd_F(self, text, t):
        self.front_led = _led_state(self.front_led, self._led_action_arg(text))
        return b"f\r\n"

    def _cmd_G(self, text, t):
        return b"g IR check : 0x0, address : 0x0, data : 0x0\r\n"

    def _cmd_g(self, text, t):
        return b"g,%d,%d,%d\r\n" % self.gyro_raw(t)

    def _cmd_H(self, text, t):
        return self.flavour.help_text

    def _cmd_I(self, text, t):
        return (f"i,{self.cam_mode},{self.cam_width},{self.cam_height},{self.cam_zoom},"
                f"{self.cam_size}\r\n").encode()

    def _cmd_J(self, text, t):
        self.cam_x1 = self.cam_y1 = -1
        values = [self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom, -1, -1]
        for k, value in enumerate(scan_ints(text, 6)):
            values[k] = self._int_arg(value)
        self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom, self.cam_x1, self.cam_y1 = values
        per_pixel = 1 if self.cam_mode == 0 else 2     # GREY_SCALE_MODE = 0
        self.cam_size = self._int_arg(self.cam_width * self.cam_height * per_pixel)
        if self.cam_size > self.flavour.image_max:     # too demanding: the firmware's default
            self.cam_mode, self.cam_width, self.cam_height = _CAMERA_DEFAULT[:3]
            self.cam_size = self.cam_width * self.cam_height * 2
        return b"j\r\n"

    def _cmd_K(self, text, t):
        return (b"k, Starting calibration - Remove any object in sensors range\r\n"
                b"k, Calibration finished\r\n")

    def _cmd_L(self, text, t):
        args = scan_ints(text, 2)
        if len(args) > 0:
            self._led_number = self._int_arg(args[0])
        if len(args) > 1:
            self._led_action = self._int_arg(args[1])
        self._set_ring_led(self._led_number, self._led_action)
        return b"l\r\n"

    def _cmd_M(self, text, t):
        if not self.flavour.floor_sensors:
            return b"m,0,0,0\r\n"
        values = [_wrap(v, 16) for v in self.floor_values(t)]   # printed with %d
        return ("m," + ",".join(str(v) for v in values) + "\r\n").encode()

    def _cmd_N(self, text, t):
        values = proximity_readings(self.world, self.robot, t)
        return ("n," + ",".join(str(v) for v in values) + "\r\n").encode()

    def _cmd_O(self, text, t):
        return ("o," + ",".join([str(AMBIENT_VALUE)] * 8) + "\r\n").encode()

    def _cmd_P(self, text, t):
        args = scan_ints(text, 2)
        position = self._position
        for k, value in enumerate(args):
            position[k] = self._int_arg(value)
        self._set_counters(t, *position)
        return b"p\r\n"

    def _cmd_Q(self, text, t):
        left, right = self.step_counters(t)
        return f"q,{left},{right}\r\n".encode()

    def _cmd_R(self, text, t):
        if not self.flavour.resets_on_r:
            return b""                          # run_asercom2: the reset is commented out
        self._emit(t, b"r\r\n")
        # The reboot stops the motors and clears the counters once "r" is on the wire.
        self._set_speeds(self._busy_until, 0, 0)
        self._reset_state()
        return self._banner()

    def _cmd_S(self, text, t):
        self._set_speeds(t, 0, 0)
        self.ring_leds = [0] * 8                # e_set_led(8, 0): LED 8 is "all ring LEDs"
        return b"s\r\n"

    def _cmd_T(self, text, t):
        args = scan_ints(text, 1)
        if args:
            self._sound = self._int_arg(args[0])
        return b"t\r\n"

    def _cmd_U(self, text, t):
        return b"u,0,0,0\r\n"

    def _cmd_V(self, text, t):
        return f"{self.flavour.version_line}\r\nHW version: {self.flavour.hw_version:X}\r\n".encode()

    def _cmd_W(self, text, t):
        for k, value in enumerate(scan_ints(text, 3)):
            self._i2c[k] = self._int_arg(value)
        return b"w\r\n"

    def _cmd_Y(self, text, t):
        for k, value in enumerate(scan_ints(text, 2)):
            self._i2c[k] = self._int_arg(value)
        mod, reg = self._i2c[0], self._i2c[1]
        self._i2c[2] = self._i2c_read(mod & 0xFF, reg & 0xFF)
        # first the address read back, then the value (two sprintf / send pairs)
        return f"y,{mod},{reg}\r\ny,{self._i2c[2]}\r\n".encode()

    def _cmd_Z(self, text, t):
        # every even address 2..254 whose read answers: the ground module when fitted
        lines = []
        for address in range(2, 255, 2):
            if address == 0xC0 and self.flavour.floor_sensors:
                self._i2c[2] = self._i2c_read(address, 0)
                lines.append(f"{address}: {self._i2c[2]}\r\n")
        return "".join(lines).encode()

    def _led_action_arg(self, text) -> int:
        args = scan_ints(text, 1)
        if args:
            self._led_action = self._int_arg(args[0])
        return self._led_action

    # No "t": the sources' ASCII case 't' (temperature) is unreachable, as toupper() makes the
    # letter 'T' (only b and g keep their case), so "t" plays a sound and answers "t".
    _ASCII_HANDLERS = {
        "A": _cmd_A, "b": _cmd_b, "B": _cmd_B, "C": _cmd_C, "D": _cmd_D, "E": _cmd_E,
        "F": _cmd_F, "G": _cmd_G, "g": _cmd_g, "H": _cmd_H, "I": _cmd_I, "J": _cmd_J,
        "K": _cmd_K, "L": _cmd_L, "M": _cmd_M, "N": _cmd_N, "O": _cmd_O, "P": _cmd_P,
        "Q": _cmd_Q, "R": _cmd_R, "S": _cmd_S, "T": _cmd_T, "U": _cmd_U,
        "V": _cmd_V, "W": _cmd_W, "Y": _cmd_Y, "Z": _cmd_Z,
    }


def _led_state(current: int, state: int) -> int:
    """``e_set_led`` and friends take an unsigned value: 0 off, 1 on, anything else toggles."""
    if state == 0 or state == 1:
        return state
    return 1 - current
