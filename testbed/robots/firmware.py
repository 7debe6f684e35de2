"""An emulated E-puck firmware: a bytes-in, bytes-out state machine driving a robot of a World.

It follows the advanced sercom protocol as the GCtronic firmware implements it (e-puck1
``Asercom.c`` 1.2.2 and e-puck2 ``Asercom2.c`` 2.0; see docs/protocol.md):

- the first byte of a command decides the mode: negative (as a signed char) starts a binary
  sequence, positive an ASCII line, a lone 0 is ignored;
- ASCII: leading ``\\r``/``\\n`` skipped, the line ends at the first ``\\r`` or ``\\n``, the first
  letter is upper-cased unless it is ``b`` or ``g``; arguments are read like ``sscanf``, so a
  missing or malformed argument keeps the old value and the command is still acknowledged;
  unknown commands answer ``z,Command not found``;
- binary: command bytes up to a 0x00, all replies of the sequence sent together after the 0x00,
  little-endian, no header; setters reply nothing; unknown codes are ignored;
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
from dataclasses import dataclass

from testbed.errors import ConfigurationError
from testbed.robots import codec
from testbed.robots.sensors import AMBIENT_VALUE, proximity_readings, tof_distance_mm

BANNER = (b"\x0c\x07WELCOME to the SerCom protocol on e-Puck\r\n"
          b'the EPFL education robot type "H" for help\r\n')
NOT_FOUND = b"z,Command not found\r\n"

HELP_LINES = (
    '"A"         Accelerometer',
    '"B,#"       Body led 0=off 1=on 2=inverse',
    '"C"         Selector position',
    '"D,#,#"     Set motor speed left,right',
    '"E"         Get motor speed left,right',
    '"F,#"       Front led 0=off 1=on 2=inverse',
    '"G"         IR receiver',
    '"H"         Help',
    '"I"         Get camera parameter',
    '"J,#,#,#,#" Set camera parameter mode,width,heigth,zoom(1,4 or 8)',
    '"K"         Calibrate proximity sensors',
    '"L,#,#"     Led number,0=off 1=on 2=inverse',
    '"M"         Floor sensors',
    '"N"         Proximity',
    '"O"         Light sensors',
    '"P,#,#"     Set motor position left,right',
    '"Q"         Get motor position left,right',
    '"R"         Reset e-puck',
    '"S"         Stop e-puck and turn off leds',
    '"T,#"       Play sound 1-5 else stop sound',
    '"U"         Get microphone amplitude',
    '"V"         Version of SerCom',
    '"W"         Write I2C (mod,reg,val)',
    '"Y"         Read I2C val=(mod,reg)',
)


@dataclass(frozen=True)
class Flavour:
    """What differs between firmware versions."""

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


EPUCK1 = Flavour("epuck1", "v,Version 1.2.2 August 2008 GCtronic", 0x1110, 1000, 16, 16, True,
                 True, 2, True, 64, False)
# The e-puck2's ESP32 and main processor buffer more than the e-puck1 UART; no documented size.
EPUCK2 = Flavour("epuck2", "v,Version 2.0 January 2018 GCtronic", 0x2000, 1100, 32, 32, False,
                 False, 1, False, 1024, True)
FLAVOURS = {"epuck1": EPUCK1, "epuck2": EPUCK2}


def flavour_by_name(name: str) -> Flavour:
    try:
        return FLAVOURS[str(name).lower().replace("-", "")]
    except KeyError:
        raise ConfigurationError(
            f"unknown firmware flavour {name!r}; choose one of: {', '.join(FLAVOURS)}"
        ) from None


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


class EmulatedFirmware:
    """The firmware of one emulated robot (index ``robot`` of ``world``).

    Parameters
    ----------
    world: the :class:`~testbed.robots.world.World` whose robot it drives.
    robot: index of the robot in the world.
    flavour: "epuck1" (GCtronic 1.2.2) or "epuck2" (2.0), or a :class:`Flavour`.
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
        self.flavour = flavour if isinstance(flavour, Flavour) else flavour_by_name(flavour)
        self.byte_time = float(byte_time)
        self.selector = int(selector)
        self.outputs: list[tuple[float, bytes]] = []
        self.dropped_bytes = 0
        self._busy_until = -math.inf
        self._fifo: list[int] = []
        self._arguments = dict(codec.BINARY_ARGUMENTS)
        if not self.flavour.epuck2_commands:
            del self._arguments[codec.SET_ALL_ACTUATORS]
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
        # LED action variable.
        self._position = [0, 0]
        self._led_number = 0
        self._led_action = 0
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
        i = 0
        while i < n:
            t = t_first + i * byte_interval
            if fifo and t >= self._busy_until:
                self._drain(t)
            if t < self._busy_until:
                if len(fifo) < cap:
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

        The firmware only becomes busy when it sends, at the sequence's 0x00, so up to there
        no byte has to wait in the receive buffer and no byte-by-byte state is needed.
        """
        arguments = self._arguments
        if self._state == _IDLE:
            self._state = _BINARY
            self._reply = bytearray()
        n = len(data)
        i = start
        while i < n:
            b = data[i]
            if b == 0:
                self._state = _IDLE
                if self._reply:
                    reply = bytes(self._reply)
                    self._reply = bytearray()
                    self._emit(t_first + i * byte_interval, reply)
                return i + 1
            if b == _SET_SPEED_CODE and i + 4 < n:   # the command of every control tick
                left, right = _PAIR.unpack_from(data, i + 1)
                self._set_speeds(t_first + (i + 4) * byte_interval, left, right)
                i += 5
                continue
            need = arguments.get(b)
            if need is None:
                self._binary_query(b, t_first + i * byte_interval)
                i += 1
            elif i + need < n:
                self._binary_setter(b, data[i + 1:i + 1 + need], t_first + (i + need) * byte_interval)
                i += need + 1
            else:
                return i
        return i

    def _drain(self, until: float) -> None:
        """Read buffered bytes once the firmware is free again (at its busy-until time)."""
        fifo = self._fifo
        while fifo and self._busy_until <= until:
            b = fifo.pop(0)
            self._byte(b, self._busy_until)

    def _emit(self, t: float, data: bytes) -> None:
        start = t if t > self._busy_until else self._busy_until
        self.outputs.append((start, bytes(data)))
        self._busy_until = start + len(data) * self.byte_time

    def _byte(self, b: int, t: float) -> None:
        state = self._state
        if state == _BINARY:
            if b == 0:
                self._state = _IDLE
                if self._reply:
                    reply = bytes(self._reply)
                    self._reply = bytearray()
                    self._emit(t, reply)
                return
            need = self._binary_arguments(b)
            if need:
                self._cmd, self._need, self._args = b, need, bytearray()
                self._state = _BINARY_ARGS
            else:
                self._binary_query(b, t)
        elif state == _BINARY_ARGS:
            self._args.append(b)
            if len(self._args) == self._need:
                self._state = _BINARY
                self._binary_setter(self._cmd, bytes(self._args), t)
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

    def _binary_arguments(self, code: int) -> int:
        return self._arguments.get(code) or 0

    def _binary_setter(self, code: int, args: bytes, t: float) -> None:
        if code == codec.SET_SPEED:
            self._set_speeds(t, *_PAIR.unpack(args))
        elif code == codec.SET_STEPS:
            self._position = list(_PAIR.unpack(args))
            self._set_counters(t, *self._position)
        elif code == codec.SET_LED:
            self._set_led(args[0], args[1])
        elif code == codec.SET_ALL_ACTUATORS:
            self.apply_actuators(codec.Actuators.decode(args), t)

    def _binary_query(self, code: int, t: float) -> None:
        reply = self._reply
        if code == codec.GET_STEPS:
            sl, sr = self.world.wheel_steps(self.robot, t)
            offset = self._step_offset
            # the low 16 bits, as int16, whatever the counter width inside
            reply += _PAIR.pack(((math.floor(sl + 1e-9) + offset[0] + 0x8000) & 0xFFFF) - 0x8000,
                                ((math.floor(sr + 1e-9) + offset[1] + 0x8000) & 0xFFFF) - 0x8000)
        elif code == codec.GET_SPEED:
            reply += _PAIR.pack(_wrap(self.speed_left, 16), _wrap(self.speed_right, 16))
        elif code == codec.GET_PROXIMITY:
            reply += _U16X8.pack(*proximity_readings(self.world, self.robot, t))
        elif code == codec.GET_AMBIENT:
            reply += _U16X8.pack(*([AMBIENT_VALUE] * 8))
        elif code == codec.GET_ACCEL_RAW:
            reply += struct.pack("<3h", *self._accel_raw())
        elif code == codec.GET_ACCEL:
            reply += struct.pack("<3f", 0.0, 0.0, 0.0)
        elif code == codec.GET_FLOOR:
            reply += struct.pack("<3H", 700, 700, 700)
        elif code == codec.GET_ALL_SENSORS and self.flavour.epuck2_commands:
            reply += self.sensor_block(t)
        # anything else: ignored, as the firmware does

    def _accel_raw(self) -> tuple[int, int, int]:
        # Level robot at rest: gravity on z only (e-puck1 raw offsets about 2048).
        return (2048, 2048, 2048 + 650) if self.flavour.name == "epuck1" else (0, 0, 2000)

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
        """The e-puck2 103-byte sensor block at time ``t``."""
        steps = self.step_counters(t)
        return codec.Sensors(
            accel_raw=self._accel_raw(), acceleration=0.0, orientation=0.0, inclination=0.0,
            gyro_raw=(0, 0, 0), magnetometer=(0.0, 0.0, 0.0), temperature=25,
            proximity=tuple(proximity_readings(self.world, self.robot, t)),
            ambient=(AMBIENT_VALUE,) * 8, tof_mm=tof_distance_mm(self.world, self.robot, t), microphones=(0, 0, 0, 0), steps=steps,
            battery=3700, sd_state=0, tv_remote=(0, 0, 0), selector=self.selector,
            ground_proximity=(700, 700, 700), ground_ambient=(1000, 1000, 1000),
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
        letter = text[0]
        handler = self._ASCII_HANDLERS.get(letter)
        if handler is not None:
            reply = handler(self, text, t)
        elif letter == "g" and not self.flavour.epuck2_commands:
            reply = NOT_FOUND
        else:
            reply = self._CONSTANT_REPLIES.get(letter, NOT_FOUND)
        if reply:
            self._emit(t, reply)

    def _int_arg(self, value: int) -> int:
        return _wrap(value, self.flavour.int_bits)

    def _cmd_D(self, text, t):
        args = scan_ints(text, 2)
        left = self._int_arg(args[0]) if len(args) > 0 else self.speed_left
        right = self._int_arg(args[1]) if len(args) > 1 else self.speed_right
        self._set_speeds(t, left, right)
        return b"d\r\n"

    def _cmd_E(self, text, t):
        return f"e,{self.speed_left},{self.speed_right}\r\n".encode()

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

    def _cmd_S(self, text, t):
        self._set_speeds(t, 0, 0)
        self.ring_leds = [0] * 8
        return b"s\r\n"

    def _cmd_R(self, text, t):
        if not self.flavour.resets_on_r:
            return b""
        self._emit(t, b"r\r\n")
        # The reboot stops the motors and clears the counters once "r" is on the wire.
        self._set_speeds(self._busy_until, 0, 0)
        self._reset_state()
        return self._banner()

    def _cmd_V(self, text, t):
        return f"{self.flavour.version_line}\r\nHW version: {self.flavour.hw_version:X}\r\n".encode()

    def _cmd_L(self, text, t):
        args = scan_ints(text, 2)
        if len(args) > 0:
            self._led_number = self._int_arg(args[0])
        if len(args) > 1:
            self._led_action = self._int_arg(args[1])
        self._set_ring_led(self._led_number, self._led_action)
        return b"l\r\n"

    def _led_action_arg(self, text) -> int:
        args = scan_ints(text, 1)
        if args:
            self._led_action = self._int_arg(args[0])
        return self._led_action

    def _cmd_B(self, text, t):
        self.body_led = _led_state(self.body_led, self._led_action_arg(text))
        return b"b\r\n"

    def _cmd_F(self, text, t):
        self.front_led = _led_state(self.front_led, self._led_action_arg(text))
        return b"f\r\n"

    def _cmd_N(self, text, t):
        values = proximity_readings(self.world, self.robot, t)
        return ("n," + ",".join(str(v) for v in values) + "\r\n").encode()

    def _cmd_O(self, text, t):
        return ("o," + ",".join([str(AMBIENT_VALUE)] * 8) + "\r\n").encode()

    def _cmd_C(self, text, t):
        return f"c,{self.selector}\r\n".encode()

    def _cmd_H(self, text, t):
        return ("\r\n".join(HELP_LINES) + "\r\n").encode()

    def _cmd_A(self, text, t):
        x, y, z = self._accel_raw()
        return f"a,{x},{y},{z}\r\n".encode()

    _ASCII_HANDLERS = {
        "A": _cmd_A, "B": _cmd_B, "C": _cmd_C, "D": _cmd_D, "E": _cmd_E, "F": _cmd_F,
        "H": _cmd_H, "L": _cmd_L, "N": _cmd_N, "O": _cmd_O, "P": _cmd_P, "Q": _cmd_Q,
        "R": _cmd_R, "S": _cmd_S, "V": _cmd_V,
    }

    #: Commands whose emulated reply does not depend on the robot's state (sensors of a robot
    #: at rest, acknowledgements of camera, sound and I2C settings the emulator has not got).
    _CONSTANT_REPLIES = {
        "G": b"g IR check : 0x0, address : 0x0, data : 0x0\r\n",
        "I": b"i,1,40,40,8,3200\r\n",
        "J": b"j\r\n",
        "K": (b"k, Starting calibration - Remove any object in sensors range\r\n"
              b"k, Calibration finished\r\n"),
        "M": b"m,700,700,700\r\n",
        "T": b"t\r\n",
        "U": b"u,0,0,0\r\n",
        "W": b"w\r\n",
        "Y": b"y,0\r\n",
        "b": b"b,3700\r\n",
        "g": b"g,0,0,0\r\n",
    }


def _led_state(current: int, state: int) -> int:
    """``e_set_led`` and friends take an unsigned value: 0 off, 1 on, anything else toggles."""
    if state == 0 or state == 1:
        return state
    return 1 - current
