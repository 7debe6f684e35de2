"""Encoders and decoders of the E-puck advanced sercom protocol (ASCII, binary, e-puck2, Wi-Fi).

Byte layouts follow docs/protocol.md (from the robot's own firmware): binary command bytes are
the command letter negated as a signed char, a binary sequence ends with 0x00, and every
multi-byte value is little-endian. Nothing here does I/O.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from testbed.errors import ConfigurationError

#: ASCII line terminator a driver should send (one only: see docs/protocol.md).
TERMINATOR = b"\r"
#: End of a binary sequence.
END = b"\x00"


def binary_code(letter: str) -> int:
    """Binary command byte of an ASCII command letter: the letter negated as a signed char."""
    return (-ord(letter)) & 0xFF


SET_SPEED = binary_code("D")        # 0xBC + int16 left, int16 right
GET_SPEED = binary_code("E")        # 0xBB -> int16 left, int16 right
SET_STEPS = binary_code("P")        # 0xB0 + int16 left, int16 right
GET_STEPS = binary_code("Q")        # 0xAF -> int16 left, int16 right
GET_PROXIMITY = binary_code("N")    # 0xB2 -> 8 x uint16
GET_AMBIENT = binary_code("O")      # 0xB1 -> 8 x uint16
SET_LED = binary_code("L")          # 0xB4 + led, state
GET_ACCEL = binary_code("A")        # 0xBF -> 3 x float32 (acceleration, orientation, inclination)
GET_ACCEL_RAW = binary_code("a")    # 0x9F -> 3 x int16 (raw axes, as the ASCII ``A`` reply)
GET_FLOOR = binary_code("M")        # 0xB3 -> e-puck1: 5 x uint16 (ground 0-2, cliff 0-1); e-puck2: 4
GET_BATTERY = binary_code("b")      # 0x9E -> 2 bytes
GET_GYRO = binary_code("g")         # 0x99 -> 3 x int16
GET_TEMPERATURE = binary_code("t")  # 0x8C -> 1 byte
GET_MIC_VOLUME = binary_code("u")   # 0x8B -> 3 x uint16
GET_MIC_BUFFER = binary_code("U")   # 0xAB -> e-puck1: 600 bytes at once + 1 byte; e-puck2: none
GET_IMAGE = binary_code("I")        # 0xB7 -> mode, width, height, then the image J set
I2C_WRITE = binary_code("W")        # 0xA9 + module, register, value
I2C_READ = binary_code("Y")         # 0xA7 + module, register -> value (e-puck2)
RGB_PANEL = binary_code("w")        # 0x89 + 35 bytes (RGB-panel extension)
SET_ALL_ACTUATORS = 0xF7            # e-puck2: + 19 bytes, no reply
GET_ALL_SENSORS = 0xF8              # e-puck2: -> 103 bytes
SET_RGB_LEDS = 0xF6                 # e-puck2: + 12 bytes
GET_BUTTON = 0xF5                   # e-puck2: -> 1 byte
GET_FOUR_MICS = 0xF4                # e-puck2: -> 4 x uint16
GET_TOF = 0xF3                      # e-puck2: -> uint16 mm
GET_SD_STATE = 0xF2                 # e-puck2: -> 1 byte
SET_MAGNETOMETER = 0xF1             # e-puck2: + 1 byte -> 1 byte
SET_PROXIMITY_STATE = 0xF0          # e-puck2: + 1 byte -> 1 byte
SET_TOF_STATE = 0xEF                # e-puck2: + 1 byte -> 1 byte

#: Bytes of argument each binary command takes, and bytes of reply it produces (e-puck1 factory
#: firmware where the flavours differ; per flavour: :mod:`testbed.robots.protocol_table`).
BINARY_ARGUMENTS = {SET_SPEED: 4, SET_STEPS: 4, SET_LED: 2, SET_ALL_ACTUATORS: 19, I2C_WRITE: 3,
                    RGB_PANEL: 35, I2C_READ: 2, SET_RGB_LEDS: 12, SET_MAGNETOMETER: 1,
                    SET_PROXIMITY_STATE: 1, SET_TOF_STATE: 1}
BINARY_REPLY_SIZES = {GET_SPEED: 4, GET_STEPS: 4, GET_PROXIMITY: 16, GET_AMBIENT: 16,
                      GET_ACCEL_RAW: 6, GET_ACCEL: 12, GET_FLOOR: 10, GET_ALL_SENSORS: 103,
                      GET_BATTERY: 2, GET_GYRO: 6, GET_TEMPERATURE: 1, GET_MIC_VOLUME: 6,
                      GET_BUTTON: 1, GET_FOUR_MICS: 8, GET_TOF: 2, GET_SD_STATE: 1}

ACTUATOR_BLOCK_SIZE = 19
SENSOR_BLOCK_SIZE = 103
WIFI_PACKET_SIZE = 21
WIFI_COMMAND = 0x80
WIFI_IMAGE_REPLY = 0x01
WIFI_SENSORS_REPLY = 0x02
WIFI_EMPTY_REPLY = 0x03
WIFI_IMAGE_SIZE = 160 * 120 * 2     # RGB565
WIFI_SENSOR_SIZE = 104              # the 103-byte block with the button at [102], spare [103]
WIFI_DEFAULT_PORT = 1000

_INT16 = struct.Struct("<hh")
_PROX = struct.Struct("<8H")


class CodecError(ConfigurationError):
    """A value that cannot be encoded, or bytes that do not decode (says which and why)."""


def _int16(value, what: str) -> int:
    v = int(value)
    if not -32768 <= v <= 32767:
        raise CodecError(f"{what} = {value!r} does not fit the protocol's int16 (-32768..32767)")
    return v


# -- binary ---------------------------------------------------------------------------------

def set_speed(left: int, right: int) -> bytes:
    """-'D' with wheel speeds in steps/s (int16, little-endian). No reply."""
    return bytes((SET_SPEED,)) + _INT16.pack(_int16(left, "left speed"), _int16(right, "right speed"))


def set_steps(left: int, right: int) -> bytes:
    """-'P': set the step counters. No reply."""
    return bytes((SET_STEPS,)) + _INT16.pack(_int16(left, "left steps"), _int16(right, "right steps"))


def set_led(led: int, state: int) -> bytes:
    """-'L': LED 0-7 ring, 8 body, 9 front; state 0 off, 1 on, 2 toggle. No reply."""
    if not (0 <= int(led) <= 255 and 0 <= int(state) <= 255):
        raise CodecError(f"LED {led!r} / state {state!r} must be bytes (0-255)")
    return bytes((SET_LED, int(led), int(state)))


def query(code: int) -> bytes:
    """A binary request without argument (GET_STEPS, GET_PROXIMITY, ...)."""
    if code not in BINARY_REPLY_SIZES:
        raise CodecError(f"0x{code:02X} is not a binary request; known: "
                         + ", ".join(f"0x{c:02X}" for c in sorted(BINARY_REPLY_SIZES)))
    return bytes((code,))


def sequence(*commands: bytes) -> bytes:
    """Join binary commands into one sequence closed by 0x00."""
    return b"".join(commands) + END


def reply_size(message: bytes) -> int:
    """Bytes a well-formed binary message (one or more sequences) will get back."""
    size = 0
    i = 0
    n = len(message)
    while i < n:
        c = message[i]
        i += 1
        if c in BINARY_ARGUMENTS:
            i += BINARY_ARGUMENTS[c]
        else:
            size += BINARY_REPLY_SIZES.get(c, 0)
    return size


def decode_pair(data: bytes) -> tuple[int, int]:
    """4 bytes -> (left, right) int16 (speeds or step counters)."""
    if len(data) != 4:
        raise CodecError(f"expected 4 bytes for a left/right pair, got {len(data)}")
    return _INT16.unpack(data)


def decode_uint16s(data: bytes) -> tuple[int, ...]:
    """2k bytes -> k uint16 values (proximity, ambient, floor sensors)."""
    if len(data) % 2:
        raise CodecError(f"expected an even number of bytes for uint16 values, got {len(data)}")
    return struct.unpack(f"<{len(data) // 2}H", data)


# -- e-puck2 actuator and sensor blocks ------------------------------------------------------

@dataclass
class Actuators:
    """The e-puck2 19-byte actuator block (0xF7 and Wi-Fi)."""

    left: int = 0
    right: int = 0
    calibrate_proximity: bool = False
    obstacle_avoidance: bool = False
    values_are_steps: bool = False
    leds: int = 0                      # bits: LED1, LED3, LED5, LED7, body, front
    rgb: tuple[int, ...] = (0,) * 12   # RGB LEDs 2/4/6/8, r, g, b each 0..100
    sound: int = 0

    def encode(self) -> bytes:
        flags = (int(self.calibrate_proximity) | int(self.obstacle_avoidance) << 1
                 | int(self.values_are_steps) << 2)
        if len(self.rgb) != 12 or not all(0 <= c <= 255 for c in self.rgb):
            raise CodecError("rgb must be 12 byte values (r, g, b for RGB LEDs 2, 4, 6, 8)")
        return (bytes((flags,)) + _INT16.pack(_int16(self.left, "left"), _int16(self.right, "right"))
                + bytes((self.leds & 0xFF,)) + bytes(self.rgb) + bytes((self.sound & 0xFF,)))

    @classmethod
    def decode(cls, block: bytes) -> "Actuators":
        if len(block) != ACTUATOR_BLOCK_SIZE:
            raise CodecError(f"actuator block is {ACTUATOR_BLOCK_SIZE} bytes, got {len(block)}")
        flags = block[0]
        left, right = _INT16.unpack_from(block, 1)
        return cls(left, right, bool(flags & 1), bool(flags & 2), bool(flags & 4), block[5],
                   tuple(block[6:18]), block[18])


def set_all_actuators(actuators: Actuators) -> bytes:
    """0xF7 + 19 bytes (e-puck2). No reply."""
    return bytes((SET_ALL_ACTUATORS,)) + actuators.encode()


_SENSORS = struct.Struct("<3h3f3h3fB8H8HH4HhhHB3BB3H3HB")
assert _SENSORS.size == SENSOR_BLOCK_SIZE


@dataclass
class Sensors:
    """The e-puck2 103-byte sensor block (0xF8; Wi-Fi adds the button and a spare byte)."""

    accel_raw: tuple[int, int, int] = (0, 0, 0)
    acceleration: float = 0.0
    orientation: float = 0.0
    inclination: float = 0.0
    gyro_raw: tuple[int, int, int] = (0, 0, 0)
    magnetometer: tuple[float, float, float] = (0.0, 0.0, 0.0)
    temperature: int = 25
    proximity: tuple[int, ...] = (0,) * 8
    ambient: tuple[int, ...] = (0,) * 8
    tof_mm: int = 0
    microphones: tuple[int, int, int, int] = (0, 0, 0, 0)
    steps: tuple[int, int] = (0, 0)
    battery: int = 0
    sd_state: int = 0
    tv_remote: tuple[int, int, int] = (0, 0, 0)
    selector: int = 0
    ground_proximity: tuple[int, int, int] = (0, 0, 0)
    ground_ambient: tuple[int, int, int] = (0, 0, 0)
    button: int = 0

    def encode(self) -> bytes:
        """The 103-byte block (steps are the low 16 bits)."""
        steps = [((s + 0x8000) & 0xFFFF) - 0x8000 for s in self.steps]
        return _SENSORS.pack(*self.accel_raw, self.acceleration, self.orientation, self.inclination,
                             *self.gyro_raw, *self.magnetometer, self.temperature & 0xFF,
                             *[min(max(int(v), 0), 0xFFFF) for v in self.proximity],
                             *[min(max(int(v), 0), 0xFFFF) for v in self.ambient],
                             self.tof_mm & 0xFFFF, *self.microphones, *steps, self.battery & 0xFFFF,
                             self.sd_state & 0xFF, *self.tv_remote, self.selector & 0xFF,
                             *self.ground_proximity, *self.ground_ambient, 0)

    @classmethod
    def decode(cls, block: bytes) -> "Sensors":
        if len(block) not in (SENSOR_BLOCK_SIZE, WIFI_SENSOR_SIZE):
            raise CodecError(f"sensor block is {SENSOR_BLOCK_SIZE} bytes ({WIFI_SENSOR_SIZE} over "
                             f"Wi-Fi), got {len(block)}")
        v = _SENSORS.unpack(block[:SENSOR_BLOCK_SIZE])
        button = block[102] if len(block) == WIFI_SENSOR_SIZE else 0
        return cls(v[0:3], v[3], v[4], v[5], v[6:9], v[9:12], v[12], v[13:21], v[21:29], v[29],
                   v[30:34], v[34:36], v[36], v[37], v[38:41], v[41], v[42:45], v[45:48], button)


def wifi_packet(actuators: Actuators, image: bool = False, sensors: bool = True) -> bytes:
    """The 21-byte Wi-Fi command: 0x80, request bits (bit0 image, bit1 sensors), actuators."""
    return bytes((WIFI_COMMAND, int(image) | int(sensors) << 1)) + actuators.encode()


# -- ASCII ----------------------------------------------------------------------------------

def ascii_command(letter: str, *args: int) -> bytes:
    """``letter[,arg...]`` with one ``\\r`` terminator, e.g. ``ascii_command("D", 100, -100)``."""
    if len(letter) != 1 or not letter.isalpha():
        raise CodecError(f"an ASCII command is one letter, got {letter!r}")
    text = ",".join([letter] + [str(int(a)) for a in args])
    return text.encode("ascii") + TERMINATOR


@dataclass
class AsciiReply:
    """One reply line: its first letter and the comma-separated fields after it."""

    letter: str
    fields: list[str] = field(default_factory=list)
    line: str = ""

    def ints(self) -> list[int]:
        try:
            return [int(f) for f in self.fields]
        except ValueError as error:
            raise CodecError(f"reply {self.line!r} has a non-integer field: {error}") from None


def parse_ascii_reply(line: bytes | str) -> AsciiReply:
    """Split ``q,12,-7`` into letter ``q`` and fields ``["12", "-7"]`` (terminators stripped)."""
    text = line.decode("latin-1") if isinstance(line, (bytes, bytearray)) else line
    text = text.strip("\r\n")
    if not text:
        raise CodecError("empty reply line")
    parts = text.split(",")
    return AsciiReply(parts[0][:1], [p.strip() for p in parts[1:]], text)


# -- step counters --------------------------------------------------------------------------

class StepUnwrapper:
    """Unwraps the 16-bit step counters into continuous counts (jumps > 30000 are wraps)."""

    def __init__(self, threshold: int = 30000):
        self.threshold = threshold
        self._last: tuple[int, int] | None = None
        self._offset = [0, 0]

    def reset(self) -> None:
        self._last = None
        self._offset = [0, 0]

    def __call__(self, left: int, right: int) -> tuple[int, int]:
        last = self._last
        offset = self._offset
        if last is not None:
            threshold = self.threshold
            jump = left - last[0]
            if jump > threshold:
                offset[0] -= 65536
            elif jump < -threshold:
                offset[0] += 65536
            jump = right - last[1]
            if jump > threshold:
                offset[1] -= 65536
            elif jump < -threshold:
                offset[1] += 65536
        self._last = (left, right)
        return left + offset[0], right + offset[1]
