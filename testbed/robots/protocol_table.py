"""The advanced sercom command table of both firmware sources, row by row.

Each binary row says which ``case`` of the firmware's binary ``switch`` it is, how many argument
bytes that case reads (``e_getchar_uart1`` / ``chSequentialStreamRead`` calls) and how many
bytes it appends to the reply buffer, per flavour. The emulated firmware takes its argument
counts and handlers from here, docs/protocol.md shows it, and the conformance tests check every
row against bytes written from the sources.

Sources: e-puck1 ``gctronic/e-puck-library`` ``program/DemoGCtronic-complete/Asercom.c``
(``run_asercom``); e-puck2 ``e-puck2/e-puck2_main-processor`` ``src/epuck1x/Asercom2.c``
(``run_asercom2``). Both are read on their Bluetooth path (``use_bt``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BinaryRow:
    """One binary command.

    code: the command byte (the letter negated as a signed char, or ``-n`` for e-puck2's
        numbered cases).
    name: ``-X`` or ``-0xN`` as the source's ``case`` label reads.
    args: argument bytes read after the code.
    epuck1, epuck2: reply bytes appended (``None``: the flavour's switch has no such case,
        the byte is "silently ignored" and reads no argument).
    handler: the :class:`~testbed.robots.firmware.EmulatedFirmware` method.
    what: what it does / replies.
    """

    code: int
    name: str
    args: int
    epuck1: int | str | None
    epuck2: int | str | None
    handler: str
    what: str


def _code(letter_or_number) -> int:
    value = ord(letter_or_number) if isinstance(letter_or_number, str) else letter_or_number
    return (-value) & 0xFF


def _row(key, args, e1, e2, handler, what):
    name = f"-'{key}'" if isinstance(key, str) else f"-0x{key:02X}"
    return BinaryRow(_code(key), name, args, e1, e2, handler, what)


#: Every case of both binary switches. Reply sizes: e-puck1 with floor sensors (without: 6 for
#: -M); "3+size" is the image header (mode, width, height) and the J-set image.
BINARY_ROWS: tuple[BinaryRow, ...] = (
    _row("a", 0, 6, 6, "_b_accel_raw", "raw accelerometer x, y, z: 3 x int16"),
    _row("A", 0, 12, 12, "_b_accel", "acceleration, orientation, inclination: 3 x float32"),
    _row("b", 0, 2, 2, "_b_battery", "e-puck1: BATT_LOW then 0; e-puck2: battery ADC uint16"),
    _row("D", 4, 0, 0, "_b_set_speed", "set speeds: int16 left, int16 right"),
    _row("E", 0, 4, 4, "_b_get_speed", "speeds as set: 2 x int16"),
    _row("g", 0, 6, 6, "_b_gyro", "gyro x, y, z: 3 x int16, z the turn rate (e-puck1 before 1.3: zeros)"),
    _row("I", 0, "3+size", "3+size", "_b_image", "mode, width, height (bytes), then the image"),
    _row("L", 2, 0, 0, "_b_set_led", "LED number (8 body, 9 front, other >7 all), state"),
    _row("M", 0, 10, 8, "_b_floor", "floor: e-puck1 ground 0-2 + cliff 0-1; e-puck2 get_ground_prox(0..3)"),
    _row("N", 0, 16, 16, "_b_proximity", "8 calibrated proximity values, uint16"),
    _row("O", 0, 16, 16, "_b_ambient", "8 ambient light values, uint16"),
    _row("P", 4, 0, 0, "_b_set_steps", "set step counters: int16 left, int16 right"),
    _row("Q", 0, 4, 4, "_b_get_steps", "step counters: 2 x int16 (low 16 bits)"),
    _row("t", 0, 1, 1, "_b_temperature", "temperature, 1 byte (0 on both: see the source)"),
    _row("u", 0, 6, 6, "_b_mic_volume", "microphone volumes 0-2: 3 x uint16"),
    _row("U", 0, "600+1", 0, "_b_mic_buffer", "e-puck1: 600-byte mic buffer sent at once, then the scan id; e-puck2: nothing"),
    _row("W", 3, 0, 0, "_b_i2c_write", "I2C write: module, register, value"),
    _row("w", 35, 0, 0, "_b_rgb_panel", "RGB-panel extension: 24 + 3 + 8 bytes"),
    _row("Y", 2, None, 1, "_b_i2c_read", "e-puck2: I2C read module, register -> value"),
    _row(0x08, 0, None, 103, "_b_all_sensors", "e-puck2 all sensors block"),
    _row(0x09, 19, None, 0, "_b_all_actuators", "e-puck2 all actuators block"),
    _row(0x0A, 12, None, 0, "_b_rgb_leds", "e-puck2 RGB LEDs 2, 4, 6, 8: r, g, b each"),
    _row(0x0B, 0, None, 1, "_b_button", "e-puck2 button state"),
    _row(0x0C, 0, None, 8, "_b_four_mics", "e-puck2 4 microphone volumes, uint16"),
    _row(0x0D, 0, None, 2, "_b_tof", "e-puck2 time-of-flight distance, mm, uint16"),
    _row(0x0E, 0, None, 1, "_b_sd_state", "e-puck2 micro SD state"),
    _row(0x0F, 1, None, 1, "_b_enable", "e-puck2 magnetometer on/off -> 0 (success)"),
    _row(0x10, 1, None, 1, "_b_enable", "e-puck2 proximity sampling state -> 0 (success)"),
    _row(0x11, 1, None, 1, "_b_enable", "e-puck2 time of flight on/off -> 0 (success)"),
)


def longest_binary_args() -> int:
    """The most argument bytes any binary command of any flavour reads (e-puck2 ``-'w'``: 35)."""
    return max(row.args for row in BINARY_ROWS)


def binary_table(flavour) -> list[BinaryRow]:
    """The rows the flavour's switch has (e-puck1 rows have an ``epuck1`` size)."""
    column = "epuck2" if flavour.epuck2_commands else "epuck1"
    return [row for row in BINARY_ROWS if getattr(row, column) is not None]


def reply_size(row: BinaryRow, flavour, cam_size: int = 3200) -> int:
    """Bytes ``row`` appends to the sequence's reply on ``flavour`` (camera set to ``cam_size``)."""
    size = row.epuck2 if flavour.epuck2_commands else row.epuck1
    if size is None:
        return 0
    if row.handler == "_b_floor" and not flavour.floor_sensors:
        return 6
    if size == "3+size":
        return 3 + cam_size
    if size == "600+1":
        return 601
    return int(size)


@dataclass(frozen=True)
class AsciiRow:
    command: str
    epuck1: str
    epuck2: str


#: ASCII replies (Bluetooth path). ``%d`` fields are the emulated robot's values.
ASCII_ROWS: tuple[AsciiRow, ...] = (
    AsciiRow("A", "a,x,y,z", "a,x,y,z"),
    AsciiRow("b", "b,1 (BATT_LOW: 1 ok)", "b,raw (pct%)"),
    AsciiRow("B,s", "b", "b"),
    AsciiRow("C", "c,selector", "c,selector"),
    AsciiRow("D,l,r", "d", "d"),
    AsciiRow("E", "e,l,r", "e,l,r"),
    AsciiRow("F,s", "f", "f"),
    AsciiRow("G", "g IR check : 0x%x, address : 0x%x, data : 0x%x", "same"),
    AsciiRow("g", "g,0,0,0 (before 1.3)", "g,x,y,z"),
    AsciiRow("H", "\\n + 25 lines (no M line without floor sensors)", "\\n + 27 lines (b, g, t lines of 1.3)"),
    AsciiRow("I", "i,mode,width,height,zoom,size", "same"),
    AsciiRow("J,m,w,h,z[,x1,y1]", "j (size > 3456: back to 1,40,40)", "j (size > 4136: back to 1,40,40)"),
    AsciiRow("K", "k, Starting calibration ... / k, Calibration finished", "same"),
    AsciiRow("L,n,s", "l", "l"),
    AsciiRow("M", "m,5 values (without floor sensors: m,0,0,0)", "m,5 values"),
    AsciiRow("N", "n,8 values", "n,8 values"),
    AsciiRow("O", "o,8 values", "o,8 values"),
    AsciiRow("P,l,r", "p", "p"),
    AsciiRow("Q", "q,l,r", "q,l,r"),
    AsciiRow("R", "r, then the boot banner", "nothing (reset commented out)"),
    AsciiRow("S", "s", "s"),
    AsciiRow("T,n", "t", "t"),
    AsciiRow("t", "t (toupper: case 'T'; case 't' unreachable)", "same"),
    AsciiRow("U", "u,v0,v1,v2", "u,v0,v1,v2"),
    AsciiRow("V", "v,Version 1.2.2 August 2008 GCtronic / HW version: %X", "v,Version 2.0 January 2018 GCtronic / HW version: FFF7"),
    AsciiRow("W,m,r,v", "w", "w"),
    AsciiRow("Y,m,r", "y,m,r then y,val", "same"),
    AsciiRow("Z", "one 'addr: val' line per answering I2C address", "same"),
    AsciiRow("other", "z,Command not found", "z,Command not found"),
)
