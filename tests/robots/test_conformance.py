"""Conformance of the emulated firmware to GCtronic's sources, command by command, per flavour.

Every row is bytes in -> bytes out, written from the firmware's own code: e-puck1
``program/DemoGCtronic-complete/Asercom.c`` (run_asercom, Bluetooth path, e-puck 1.1/1.2
hardware) and e-puck2 ``src/epuck1x/Asercom2.c`` (run_asercom2, Bluetooth path). The ``source``
column names the ``case`` each row comes from. Sensor values in replies are those of the
emulated robot (a robot at rest in the middle of the arena): the rows pin how they are laid out.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from testbed.robots import protocol_table
from testbed.robots.firmware import (BANNER, BATTERY_PERCENT, BATTERY_RAW, FLAVOURS, NOT_FOUND,
                                     EmulatedFirmware)
from testbed.robots.sensors import AMBIENT_VALUE, FLOOR_VALUE, proximity_readings, tof_distance_mm
from testbed.robots.world import World

BT = 10 / 115200
E1, E1N, E1W, E2 = "epuck1", "epuck1-nofloor", "epuck1-webots", "epuck2"
EPUCK1S = (E1, E1N, E1W)


def make(flavour):
    world = World(np.array([[0.0, 0.0, 0.0]]))
    return world, EmulatedFirmware(world, 0, flavour, byte_time=BT, power_on_time=None)


def send(fw, data: bytes, t: float = 0.0) -> bytes:
    fw.outputs.clear()
    fw.feed(data, t, BT)
    return b"".join(d for _, d in fw.outputs)


def seq(*parts: bytes) -> bytes:
    return b"".join(parts) + b"\x00"


def prox(world):
    return struct.pack("<8H", *proximity_readings(world, 0, 0.0))


A_RAW = {E1: struct.pack("<3h", 2048, 2048, 2698), E2: struct.pack("<3h", 0, 0, 2000)}
FLOAT0 = struct.pack("<3f", 0, 0, 0)
E_300 = struct.pack("<hh", 300, -200)
F = FLOOR_VALUE

# (flavours, name, bytes in, expected reply (bytes or a function of the world), source case)
BINARY = [
    (EPUCK1S, "-a", seq(b"\x9f"), A_RAW[E1], "run_asercom case 'a': accx, accy, accz low byte first"),
    ((E2,), "-a", seq(b"\x9f"), A_RAW[E2], "run_asercom2 case 'a'"),
    (EPUCK1S + (E2,), "-A", seq(b"\xbf"), FLOAT0, "case 'A': 3 floats byte by byte (little-endian)"),
    (EPUCK1S, "-b", seq(b"\x9e"), b"\x01\x00", "run_asercom case 'b': BATT_LOW, then 0"),
    ((E2,), "-b", seq(b"\x9e"), struct.pack("<H", BATTERY_RAW), "run_asercom2 case 'b': getBatteryValueRaw()"),
    (EPUCK1S + (E2,), "-D -E", seq(b"\xbc" + E_300, b"\xbb"), E_300, "case 'D' reads 4 bytes; case 'E' speedl, speedr"),
    (EPUCK1S + (E2,), "-g", seq(b"\x99"), bytes(6), "case 'g': 6 bytes (zeros at rest / before e-puck 1.3)"),
    (EPUCK1S + (E2,), "-L", seq(b"\xb4\x03\x01", b"\xbb"), bytes(4), "case 'L' reads c1, c2, no reply"),
    ((E1, E1W), "-M", seq(b"\xb3"), struct.pack("<5H", F, F, F, F, F),
     "run_asercom case 'M' with CLIFF_SENSORS: 6 ground + 4 cliff register bytes"),
    ((E1N,), "-M", seq(b"\xb3"), bytes(6), "run_asercom case 'M' without FLOOR_SENSORS: 6 zeros"),
    ((E2,), "-M", seq(b"\xb3"), struct.pack("<4H", F, F, F, F), "run_asercom2 case 'M': get_ground_prox(0..3)"),
    (EPUCK1S + (E2,), "-N", seq(b"\xb2"), prox, "case 'N': 8 x e_get_calibrated_prox"),
    (EPUCK1S + (E2,), "-O", seq(b"\xb1"), struct.pack("<8H", *[AMBIENT_VALUE] * 8), "case 'O': 8 x e_get_ambient_light"),
    (EPUCK1S + (E2,), "-P -Q", seq(b"\xb0" + struct.pack("<hh", -7, 1234), b"\xaf"), struct.pack("<hh", -7, 1234),
     "case 'P' reads 4 bytes; case 'Q' steps left, right"),
    (EPUCK1S + (E2,), "-t", seq(b"\x8c"), b"\x00", "case 't': 1 byte (0: before 1.3 / the e-puck2 test inverted)"),
    (EPUCK1S + (E2,), "-u", seq(b"\x8b"), bytes(6), "case 'u': 3 x e_get_micro_volume"),
    (EPUCK1S, "-U", seq(b"\xab"), struct.pack("<300h", *[2048] * 300) + b"\x00",
     "run_asercom case 'U': e_send_uart1_char(e_mic_scan, 600), then e_last_mic_scan_id"),
    ((E2,), "-U", seq(b"\xab", b"\xbb"), bytes(4), "run_asercom2 case 'U': body commented out"),
    (EPUCK1S + (E2,), "-W", seq(b"\xa9\x00\x00\x00", b"\xbb"), bytes(4), "case 'W' reads mod, reg, val (zeros are arguments)"),
    (EPUCK1S + (E2,), "-w", seq(b"\x89" + bytes(35), b"\xbb"), bytes(4), "case 'w' reads 24 + 3 + 8 bytes"),
    ((E2,), "-Y", seq(b"\xa7\x00\x00", b"\xbb"), b"\x00" + bytes(4), "run_asercom2 case 'Y' reads mod, reg; val"),
    (EPUCK1S, "-Y", seq(b"\xa7", b"\xbb"), bytes(4), "run_asercom has no binary 'Y': ignored"),
    ((E2,), "0xF8", seq(b"\xf8"), lambda w, fw: fw.sensor_block(0.0), "run_asercom2 case 0x8: 103 bytes"),
    (EPUCK1S, "0xF8", seq(b"\xf8", b"\xbb"), bytes(4), "run_asercom: no such case, ignored"),
    ((E2,), "0xF7", seq(b"\xf7" + bytes(19), b"\xbb"), bytes(4), "run_asercom2 case 0x9 reads 19 bytes"),
    ((E2,), "0xF6", seq(b"\xf6" + bytes(12), b"\xbb"), bytes(4), "run_asercom2 case 0xA reads 12 RGB bytes"),
    ((E2,), "0xF5", seq(b"\xf5"), b"\x00", "run_asercom2 case 0xB: button_get_state()"),
    ((E2,), "0xF4", seq(b"\xf4"), bytes(8), "run_asercom2 case 0xC: 4 microphone volumes"),
    ((E2,), "0xF3", seq(b"\xf3"), lambda w, fw: struct.pack("<H", tof_distance_mm(w, 0, 0.0)),
     "run_asercom2 case 0xD: VL53L0X_get_dist_mm()"),
    ((E2,), "0xF2", seq(b"\xf2"), b"\x00", "run_asercom2 case 0xE: SD state (no card)"),
    ((E2,), "0xF1", seq(b"\xf1\x00", b"\xbb"), b"\x00" + bytes(4), "run_asercom2 case 0xF reads 1 byte, success 0"),
    ((E2,), "0xF0", seq(b"\xf0\x00", b"\xbb"), b"\x00" + bytes(4), "run_asercom2 case 0x10 reads 1 byte, success 0"),
    ((E2,), "0xEF", seq(b"\xef\x00", b"\xbb"), b"\x00" + bytes(4), "run_asercom2 case 0x11 reads 1 byte, success 0"),
    (EPUCK1S + (E2,), "unknown", seq(b"\x90\xee\x56", b"\xbb"), bytes(4), "default: silently ignored"),
]


def _expand(rows):
    for flavours, name, data, expected, source in rows:
        for flavour in flavours:
            yield pytest.param(flavour, data, expected, source, id=f"{flavour}:{name}")


@pytest.mark.parametrize("flavour, data, expected, source", list(_expand(BINARY)))
def test_binary_command(flavour, data, expected, source):
    world, fw = make(flavour)
    if expected is prox:
        want = prox(world)
    elif callable(expected):
        want = expected(world, fw)
    else:
        want = expected
    assert send(fw, data) == want, source


def test_binary_image_has_header_and_the_size_j_set():
    for flavour in (E1, E2):
        _, fw = make(flavour)
        out = send(fw, seq(b"\xb7"))                      # case 'I': mode, width, height, image
        assert out[:3] == b"\x01\x28\x28" and len(out) == 3 + 40 * 40 * 2
        assert send(fw, b"J,0,30,20,4\r") == b"j\r\n"
        assert send(fw, b"I\r") == b"i,0,30,20,4,600\r\n"
        out = send(fw, seq(b"\xb7"))
        assert out[:3] == bytes((0, 30, 20)) and len(out) == 3 + 600


def test_binary_led_and_rgb_arguments_take_effect():
    _, fw = make(E2)
    send(fw, seq(b"\xf6" + bytes(range(1, 13))))
    assert fw.rgb_leds == tuple(range(1, 13))
    send(fw, seq(b"\xb4\x08\x01", b"\xb4\x09\x01"))
    assert fw.body_led == 1 and fw.front_led == 1


def test_no_argument_byte_is_ever_a_command():
    # every argument byte set to a command code that has a reply (-'E'): nothing extra comes back
    for flavour in (E1, E2):
        _, fw = make(flavour)
        for row in protocol_table.binary_table(fw.flavour):
            if row.args and row.handler not in ("_b_set_speed", "_b_set_steps", "_b_set_led",
                                                "_b_all_actuators"):
                out = send(fw, seq(bytes((row.code,)) + b"\xbb" * row.args, b"\xbb"))
                expect = protocol_table.reply_size(row, fw.flavour) + 4
                assert len(out) == expect, f"{flavour} {row.name}"


ASCII = [
    (EPUCK1S, "A", b"A\r", b"a,2048,2048,2698\r\n", "run_asercom case 'A'"),
    ((E2,), "A", b"A\r", b"a,0,0,2000\r\n", "run_asercom2 case 'A'"),
    (EPUCK1S, "b", b"b\r", b"b,1\r\n", "run_asercom case 'b': b,%d of BATT_LOW"),
    ((E2,), "b", b"b\r", f"b,{BATTERY_RAW} ({BATTERY_PERCENT}%)\r\n".encode(), "run_asercom2 case 'b': b,%d (%d%%)"),
    (EPUCK1S + (E2,), "B", b"B,1\r", b"b\r\n", "case 'B'"),
    (EPUCK1S + (E2,), "C", b"C\r", b"c,3\r\n", "case 'C'"),
    (EPUCK1S + (E2,), "D", b"D,10,-20\r", b"d\r\n", "case 'D'"),
    (EPUCK1S + (E2,), "E", b"E\r", b"e,0,0\r\n", "case 'E'"),
    (EPUCK1S + (E2,), "F", b"F,1\r", b"f\r\n", "case 'F'"),
    (EPUCK1S + (E2,), "G", b"G\r", b"g IR check : 0x0, address : 0x0, data : 0x0\r\n", "case 'G' (IR_RECEIVER)"),
    (EPUCK1S + (E2,), "g", b"g\r", b"g,0,0,0\r\n", "case 'g'"),
    (EPUCK1S + (E2,), "I", b"I\r", b"i,1,40,40,8,3200\r\n", "case 'I' with the default camera"),
    (EPUCK1S + (E2,), "J", b"J,1,40,40,8\r", b"j\r\n", "case 'J'"),
    (EPUCK1S + (E2,), "K", b"K\r", b"k, Starting calibration - Remove any object in sensors range\r\n"
                                   b"k, Calibration finished\r\n", "case 'K'"),
    (EPUCK1S + (E2,), "L", b"L,1,1\r", b"l\r\n", "case 'L'"),
    ((E1, E1W, E2), "M", b"M\r", f"m,{F},{F},{F},{F},{F}\r\n".encode(), "case 'M' with CLIFF_SENSORS"),
    ((E1N,), "M", b"M\r", b"m,0,0,0\r\n", "case 'M' without FLOOR_SENSORS"),
    (EPUCK1S + (E2,), "O", b"O\r", ("o," + ",".join([str(AMBIENT_VALUE)] * 8) + "\r\n").encode(), "case 'O'"),
    (EPUCK1S + (E2,), "P", b"P,5,6\r", b"p\r\n", "case 'P'"),
    (EPUCK1S + (E2,), "Q", b"Q\r", b"q,0,0\r\n", "case 'Q'"),
    (EPUCK1S, "R", b"R\r", b"r\r\nSelector pos 3\r\n" + BANNER, "run_asercom case 'R': r, RESET()"),
    ((E2,), "R", b"R\r", b"", "run_asercom2 case 'R': commented out"),
    (EPUCK1S + (E2,), "S", b"S\r", b"s\r\n", "case 'S'"),
    (EPUCK1S + (E2,), "T", b"T,2\r", b"t\r\n", "case 'T'"),
    (EPUCK1S + (E2,), "t", b"t\r", b"t\r\n", "toupper('t') is 'T': case 't' is unreachable, case 'T' answers"),
    (EPUCK1S + (E2,), "U", b"U\r", b"u,0,0,0\r\n", "case 'U'"),
    ((E1, E1N), "V", b"V\r", b"v,Version 1.2.2 August 2008 GCtronic\r\nHW version: 1110\r\n", "run_asercom case 'V'"),
    ((E1W,), "V", b"V\r", b"v,Version 1.5.3 November 2016 (Webots)\r\nHW version: 1110\r\n", "Webots remote-control banner"),
    ((E2,), "V", b"V\r", b"v,Version 2.0 January 2018 GCtronic\r\nHW version: FFF7\r\n", "run_asercom2 case 'V'"),
    (EPUCK1S + (E2,), "W", b"W,1,2,3\r", b"w\r\n", "case 'W'"),
    (EPUCK1S + (E2,), "Y", b"Y,4,5\r", b"y,4,5\r\ny,0\r\n", "case 'Y': y,mod,reg then y,val"),
    ((E1, E1W), "Z", b"Z\r", f"192: {F >> 8}\r\n".encode(), "case 'Z': the ground module answers"),
    (EPUCK1S + (E2,), "unknown", b"X\r", NOT_FOUND, "default"),
    (EPUCK1S + (E2,), "lower case", b"e\r", b"e,0,0\r\n", "toupper() unless b or g"),
]


@pytest.mark.parametrize("flavour, data, expected, source", list(_expand(ASCII)))
def test_ascii_command(flavour, data, expected, source):
    _, fw = make(flavour)
    assert send(fw, data) == expected, source


@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_ascii_n_and_h(flavour):
    world, fw = make(flavour)
    values = proximity_readings(world, 0, 0.0)
    assert send(fw, b"N\r") == ("n," + ",".join(map(str, values)) + "\r\n").encode()
    text = send(fw, b"H\r")
    # case 'H': a bare "\n" first, then one line per command; 1.3-class robots (e-puck2) add
    # b "Battery value", g and t; without FLOOR_SENSORS there is no M line
    assert text.startswith(b"\n\"A\"               Accelerometer\r\n")
    lines = text[1:].split(b"\r\n")[:-1]
    f = fw.flavour
    assert (b'"M"               Floor sensors' in lines) == f.floor_sensors
    assert (b'"g"               Gyro' in lines) == f.version13
    assert lines[-1] == b'"Y"               Read I2C val=(mod,reg)'
    expected_count = 25 + (2 if f.version13 else 0) - (0 if f.floor_sensors else 1)
    assert len(lines) == expected_count


def test_j_too_large_falls_back_to_the_default_and_keeps_the_zoom():
    _, fw = make(E1)
    send(fw, b"J,1,60,60,2\r")                    # 7200 > BUFFER_SIZE 3456
    assert send(fw, b"I\r") == b"i,1,40,40,2,3200\r\n"
    _, fw2 = make(E2)
    send(fw2, b"J,1,45,45,2\r")                   # 4050 <= IMAGE_MAX_SIZE 4136
    assert send(fw2, b"I\r") == b"i,1,45,45,2,4050\r\n"


# -- many requests in one sequence (how the ROS drivers and the monitor poll) ----------------

@pytest.mark.parametrize("flavour", [E1, E2])
@pytest.mark.parametrize("codes", [b"\x9f\xbb\xb2\xb3\x8b", b"\xbf\xbb\xb2\xb3\x9e\x8b",
                                   b"\xbf\xb2\xb1\xaf\xb3\x9e\x8b\x99\x8c\xbb"])
def test_a_sequence_is_answered_with_the_concatenated_replies(flavour, codes):
    _, fw = make(flavour)
    single = b"".join(send(fw, bytes((c, 0))) for c in codes)
    together = send(fw, codes + b"\x00")
    assert together == single and len(together) == sum(
        protocol_table.reply_size(next(r for r in protocol_table.binary_table(fw.flavour) if r.code == c),
                                  fw.flavour) for c in codes)


@pytest.mark.parametrize("flavour", EPUCK1S + (E2,))
def test_gyro_z_reads_the_turn_rate_in_raw_digits(flavour):
    # case 'g' (binary and ASCII) and case 0x8 (gyro at offset 18): getAllAxesGyro() of the
    # calibrated IMU; e-puck2 full scale +-250 deg/s on int16 (mpu9250.c GYRO_RAW2DPS), so
    # 32768 / 250 digits per deg/s. e-puck1 before 1.3 has no gyro: zeros whatever it does.
    from testbed.robots.kinematics import RobotGeometry

    world, fw = make(flavour)
    g = RobotGeometry()
    send(fw, seq(b"\xbc" + struct.pack("<hh", -300, 300)))          # spin left on the spot
    turn = 600 * g.metres_per_step / g.axle_length                    # rad/s, counter-clockwise
    z = round(np.degrees(turn) * 32768 / 250) if fw.flavour.version13 else 0
    assert send(fw, seq(b"\x99"), t=1.0) == struct.pack("<3h", 0, 0, z)
    assert send(fw, b"g\r", t=1.1) == b"g,0,0,%d\r\n" % z
    if fw.flavour.epuck2_commands:
        block = send(fw, seq(b"\xf8"), t=1.2)
        assert struct.unpack_from("<3h", block, 18) == (0, 0, z)
    send(fw, seq(b"\xbc" + struct.pack("<hh", 300, -300)), t=1.3)     # the other way: negative
    assert send(fw, seq(b"\x99"), t=2.0) == struct.pack("<3h", 0, 0, -z)
    if fw.flavour.version13:
        assert 10000 < z < 12000      # about 84 deg/s: within the sensor's range
