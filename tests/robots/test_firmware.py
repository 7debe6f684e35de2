"""Every command of docs/protocol.md against the emulated firmware, both flavours."""

import math
import struct

import pytest
from hypothesis import given, settings, strategies as st

from testbed.robots import codec
from testbed.robots.firmware import BANNER, EmulatedFirmware, quantised_rate
from testbed.robots.world import World

BT = 10 / 115200
FLAVOURS = ("epuck1", "epuck2")


def make(flavour, pose=(0.0, 0.0, 0.0), **kw):
    world = World([pose])
    fw = EmulatedFirmware(world, 0, flavour, power_on_time=None, **kw)
    return world, fw


def send(fw, data, t=0.0):
    fw.outputs.clear()
    fw.feed(data, t, BT)
    return b"".join(d for _, d in fw.outputs)


def test_boot_banner_epuck1_twice_with_selector_epuck2_once():
    w1 = World([[0, 0, 0]])
    fw1 = EmulatedFirmware(w1, 0, "epuck1", selector=3)
    out1 = b"".join(d for _, d in fw1.outputs)
    assert out1 == (b"Selector pos 3\r\n" + BANNER) * 2
    assert BANNER.startswith(b"\x0c\x07WELCOME to the SerCom protocol on e-Puck\r\n")
    fw2 = EmulatedFirmware(World([[0, 0, 0]]), 0, "epuck2")
    assert b"".join(d for _, d in fw2.outputs) == BANNER


@pytest.mark.parametrize("flavour, version", [
    ("epuck1", b"v,Version 1.2.2 August 2008 GCtronic\r\nHW version: 1110\r\n"),
    ("epuck2", b"v,Version 2.0 January 2018 GCtronic\r\nHW version: FFF7\r\n"),   # ReadEE() of e-puck2 DataEEPROM.c
])
def test_version_two_lines(flavour, version):
    _, fw = make(flavour)
    assert send(fw, b"V\r") == version
    assert send(fw, b"v\n") == version          # both terminators, not case sensitive
    assert send(fw, b"\r\n\r\nV\r") == version   # leading terminators skipped


@pytest.mark.parametrize("flavour, limit", [("epuck1", 1000), ("epuck2", 1100)])
def test_set_speed_clamps_and_e_reports_as_sent(flavour, limit):
    world, fw = make(flavour)
    assert send(fw, b"D,1500,-2000\r") == b"d\r\n"
    assert tuple(world.wheel_rates(1.0)[0]) == (limit, -limit)
    assert send(fw, b"E\r") == b"e,1500,-2000\r\n"


def test_epuck1_quantises_step_rate_epuck2_does_not():
    w1, fw1 = make("epuck1")
    send(fw1, b"D,700,-333\r")
    assert w1.wheel_rates(1.0)[0] == pytest.approx([10000 / 14, -10000 / 30])
    assert quantised_rate(700) == pytest.approx(714.2857, abs=1e-4)
    w2, fw2 = make("epuck2")
    send(fw2, b"D,700,-333\r")
    assert tuple(w2.wheel_rates(1.0)[0]) == (700, -333)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_sscanf_semantics_keep_old_values_and_acknowledge(flavour):
    world, fw = make(flavour)
    send(fw, b"D,100,200\r")
    assert send(fw, b"D,300\r") == b"d\r\n"
    assert send(fw, b"E\r") == b"e,300,200\r\n"
    assert send(fw, b"D,abc,5\r") == b"d\r\n"
    assert send(fw, b"E\r") == b"e,300,200\r\n"
    assert send(fw, b"D\r") == b"d\r\n"
    assert send(fw, b"d, -50 ,+60\r") == b"d\r\n"   # %d skips spaces, takes a sign
    assert send(fw, b"E\r") == b"e,-50,200\r\n"     # the space after -50 stops the scan


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_sscanf_reuses_the_last_value_given_not_the_current_state(flavour):
    # The firmware's sscanf targets are statics of its main loop: a missing argument of P is
    # the last P value, even after the wheels have moved the counters on.
    _, fw = make(flavour)
    send(fw, b"P,5,6\r")
    send(fw, b"D,500,500\r")
    send(fw, b"S\r", t=1.0)
    assert fw.step_counters(1.1)[1] > 400
    assert send(fw, b"P,10\r", t=1.1) == b"p\r\n"
    assert fw.step_counters(1.2) == (10, 6)
    send(fw, codec.sequence(codec.set_steps(-7, 8)), t=2.0)
    send(fw, b"P,,\r", t=2.1)                            # malformed: both last values (binary P's)
    assert fw.step_counters(2.2) == (-7, 8)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_b_f_and_l_share_one_led_action_variable(flavour):
    _, fw = make(flavour)
    send(fw, b"L,2,1\r")
    assert send(fw, b"B\r") == b"b\r\n" and fw.body_led == 1     # action 1 from L
    send(fw, b"F,2\r")                                           # action 2: toggle
    assert fw.front_led == 1
    send(fw, b"B\r")
    assert fw.body_led == 0                                      # toggled with action 2
    send(fw, b"L,5\r")                                           # LED 5, action still 2
    assert fw.ring_leds[5] == 1
    send(fw, b"L\r")                                             # LED 5 again, toggled back
    assert fw.ring_leds[5] == 0


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_led_values_above_one_toggle_and_binary_led_beyond_nine_sets_all(flavour):
    _, fw = make(flavour)
    send(fw, b"L,0,3\r")                                         # unsigned value > 1: toggle
    assert fw.ring_leds[0] == 1
    send(fw, b"B,-1\r")
    assert fw.body_led == 1
    send(fw, codec.sequence(codec.set_led(12, 1)))               # e_set_led default: all eight
    assert fw.ring_leds == [1] * 8
    send(fw, codec.sequence(codec.set_led(255, 0)))
    assert fw.ring_leds == [0] * 8 and fw.body_led == 1 and fw.front_led == 0


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_binary_accelerometer_a_is_raw_and_capital_a_is_floats(flavour):
    # -'a' (0x9F): the raw axes as three int16, the values ASCII "A" prints;
    # -'A' (0xBF): acceleration, orientation, inclination as three float32.
    _, fw = make(flavour)
    raw = codec.parse_ascii_reply(send(fw, b"A\r")).ints()
    reply = send(fw, bytes([0x9F, 0]))
    assert len(reply) == 6 and list(struct.unpack("<3h", reply)) == raw
    spheric = send(fw, bytes([0xBF, 0]))
    assert len(spheric) == 12
    assert all(math.isfinite(v) for v in struct.unpack("<3f", spheric))
    assert codec.GET_ACCEL_RAW == 0x9F and codec.GET_ACCEL == 0xBF


def test_epuck1_int_is_16_bits_in_sscanf():
    _, fw = make("epuck1")
    send(fw, b"D,65636,0\r")
    assert send(fw, b"E\r") == b"e,100,0\r\n"


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_unknown_command_and_case_rule(flavour):
    _, fw = make(flavour)
    assert send(fw, b"X\r") == b"z,Command not found\r\n"
    assert send(fw, b"\x01\r") == b"z,Command not found\r\n"
    assert send(fw, b"B,1\r") == b"b\r\n" and fw.body_led == 1
    assert send(fw, b"b\r").startswith(b"b,")     # lower-case b: battery, not body LED
    assert fw.body_led == 1
    # both sources have a lower-case ``g`` (gyro): run_asercom answers g,0,0,0 before e-puck 1.3
    assert send(fw, b"g\r") == b"g,0,0,0\r\n"
    assert send(fw, b"G\r").startswith(b"g IR check")


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_step_counters_set_and_read(flavour):
    world, fw = make(flavour)
    assert send(fw, b"P,100,-100\r") == b"p\r\n"
    assert send(fw, b"Q\r") == b"q,100,-100\r\n"
    send(fw, b"D,500,-250\r", t=1.0)
    assert send(fw, b"Q\r", t=3.0).startswith(b"q,")
    left, right = fw.step_counters(3.0)
    # D applied when its last byte arrived, Q read at 3.0 s (+ its own bytes)
    applied = 1.0 + 10 * BT
    assert left == 100 + math.floor(500 * (3.0 - applied) + 1e-9)
    assert right == -100 + math.floor(-250 * (3.0 - applied) + 1e-9)
    # P does not move the robot
    pose_before = world.poses_at(3.0)[0].copy()
    send(fw, b"S\r", t=3.0)
    send(fw, b"P,0,0\r", t=3.1)
    assert world.poses_at(4.0)[0] == pytest.approx(world.poses_at(3.1)[0])
    assert world.poses_at(3.0)[0] == pytest.approx(pose_before)


def test_epuck1_counter_wraps_at_16_bits():
    _, fw = make("epuck1")
    send(fw, b"P,32760,-32760\r")
    send(fw, b"D,1000,-1000\r")
    t = 10 * BT + 0.02   # 20 steps later
    reply = send(fw, codec.sequence(codec.query(codec.GET_STEPS)), t=t - BT)
    left, right = struct.unpack("<hh", reply)
    assert left < -32000 and right > 32000
    assert send(fw, b"Q\r", t=t).startswith(b"q,-327")


def test_epuck2_counter_is_32_bits_but_binary_carries_low_16():
    _, fw = make("epuck2")
    send(fw, b"P,40000,-40000\r")
    assert send(fw, b"Q\r") == b"q,40000,-40000\r\n"
    reply = send(fw, codec.sequence(codec.query(codec.GET_STEPS)))
    assert struct.unpack("<hh", reply) == (40000 - 65536, -40000 + 65536)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_stop_clears_speeds_and_ring_leds(flavour):
    world, fw = make(flavour)
    send(fw, b"D,300,300\r")
    send(fw, b"L,3,1\r")
    assert fw.ring_leds[3] == 1
    assert send(fw, b"S\r", t=1.0) == b"s\r\n"
    assert fw.ring_leds == [0] * 8
    assert tuple(world.wheel_rates(2.0)[0]) == (0, 0)
    assert send(fw, b"E\r", t=2.0) == b"e,0,0\r\n"


def test_reset_epuck1_reboots_epuck2_ignores():
    world, fw = make("epuck1")
    send(fw, b"D,300,300\r")
    send(fw, b"P,7,7\r")
    out = send(fw, b"R\r", t=1.0)
    assert out == b"r\r\nSelector pos 3\r\n" + BANNER
    assert tuple(world.wheel_rates(2.0)[0]) == (0, 0)
    assert send(fw, b"Q\r", t=2.0) == b"q,0,0\r\n"
    world2, fw2 = make("epuck2")
    send(fw2, b"D,300,300\r")
    assert send(fw2, b"R\r", t=1.0) == b""
    assert tuple(world2.wheel_rates(2.0)[0]) == (300, 300)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_leds_ascii_and_binary_numbering(flavour):
    _, fw = make(flavour)
    assert send(fw, b"L,2,1\r") == b"l\r\n"
    assert fw.ring_leds == [0, 0, 1, 0, 0, 0, 0, 0]
    send(fw, b"L,8,2\r")                       # any other n: all eight, toggled
    assert fw.ring_leds == [1, 1, 0, 1, 1, 1, 1, 1]
    assert send(fw, b"F,1\r") == b"f\r\n" and fw.front_led == 1
    assert send(fw, codec.sequence(codec.set_led(8, 1), codec.set_led(9, 2), codec.set_led(0, 0))) == b""
    assert (fw.body_led, fw.front_led, fw.ring_leds[0]) == (1, 0, 0)


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_proximity_sees_the_wall_in_front(flavour):
    # 2 cm from the +x wall, facing it
    _, fw = make(flavour, pose=(0.5 - 0.037 - 0.02, 0.0, 0.0))
    line = send(fw, b"N\r")
    values = codec.parse_ascii_reply(line).ints()
    assert line.startswith(b"n,") and len(values) == 8
    assert values[0] > 100 and values[7] > 100          # front sensors see it
    assert values[3] < 20 and values[4] < 20            # back sensors do not
    binary = struct.unpack("<8H", send(fw, codec.sequence(codec.query(codec.GET_PROXIMITY))))
    assert list(binary) == values


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_other_ascii_commands_answer_plausibly(flavour):
    _, fw = make(flavour, selector=3)
    assert send(fw, b"C\r") == b"c,3\r\n"
    assert len(codec.parse_ascii_reply(send(fw, b"O\r")).ints()) == 8
    assert len(send(fw, b"H\r").split(b"\r\n")) >= 21
    assert send(fw, b"K\r") == (b"k, Starting calibration - Remove any object in sensors range\r\n"
                                b"k, Calibration finished\r\n")
    for cmd, letter, n in ((b"A", b"a", 3), (b"M", b"m", 5), (b"U", b"u", 3), (b"I", b"i", 5)):
        reply = codec.parse_ascii_reply(send(fw, cmd + b"\r"))
        assert reply.letter == letter.decode() and len(reply.ints()) == n
    for cmd, ack in ((b"J,1,40,40,8", b"j"), (b"T,1", b"t"), (b"W,1,2,3", b"w")):
        assert send(fw, cmd + b"\r") == ack + b"\r\n"
    assert send(fw, b"Y,1,2\r").startswith(b"y,")


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_binary_sequence_replies_together_after_zero_little_endian(flavour):
    world, fw = make(flavour)
    send(fw, b"P,258,-2\r")
    body = codec.set_speed(-300, 513) + codec.query(codec.GET_SPEED) + codec.query(codec.GET_STEPS)
    assert send(fw, body) == b""               # nothing until the 0x00
    out = send(fw, b"\x00")
    assert out == bytes([0xD4, 0xFE, 0x01, 0x02, 0x02, 0x01, 0xFE, 0xFF])
    assert tuple(world.wheel_rates(1.0)[0]) == (
        (quantised_rate(-300), quantised_rate(513)) if flavour == "epuck1" else (-300, 513))
    # setters reply nothing, unknown codes are ignored, ASCII letters inside are codes too
    assert send(fw, codec.sequence(codec.set_steps(0, 0), b"\x90\xEE", b"V")) == b""
    assert send(fw, b"\x00\x00") == b""       # a 0 outside a sequence is ignored
    assert send(fw, b"V\r").startswith(b"v,")


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_other_binary_queries_have_documented_sizes(flavour):
    _, fw = make(flavour)
    # floor sensors: e-puck1 factory 5 values (ground + cliff), e-puck2 4 (get_ground_prox(0..3))
    sizes = {codec.GET_AMBIENT: 16, codec.GET_ACCEL_RAW: 6, codec.GET_ACCEL: 12,
             codec.GET_FLOOR: 8 if flavour == "epuck2" else 10}
    for code, size in sizes.items():
        assert len(send(fw, codec.sequence(codec.query(code)))) == size


def test_epuck2_set_all_actuators_and_get_all_sensors():
    world, fw = make("epuck2")
    act = codec.Actuators(left=-400, right=1200, leds=0b110001, rgb=tuple(range(12)))
    assert send(fw, codec.set_all_actuators(act) + b"\x00") == b""
    assert tuple(world.wheel_rates(1.0)[0]) == (-400, 1100)
    assert fw.ring_leds[0] == 1 and fw.body_led == 1 and fw.front_led == 1 and fw.rgb_leds == tuple(range(12))
    block = send(fw, bytes([codec.GET_ALL_SENSORS, 0]), t=1.0)
    assert len(block) == 103
    sensors = codec.Sensors.decode(block)
    applied = 20 * BT
    assert sensors.steps == fw.step_counters(1.0 + BT)
    assert sensors.steps[0] == math.floor(-400 * (1.0 + BT - applied) + 1e-9)
    assert sensors.selector == 3 and len(sensors.proximity) == 8
    # the flag "values are step counters" sets the counters instead
    send(fw, codec.sequence(codec.set_speed(0, 0)), t=1.5)
    send(fw, codec.set_all_actuators(codec.Actuators(left=5, right=6, values_are_steps=True)) + b"\x00", t=2.0)
    assert fw.step_counters(3.0) == (5, 6)


def test_epuck1_ignores_epuck2_codes():
    _, fw = make("epuck1")
    assert send(fw, bytes([codec.GET_ALL_SENSORS, 0])) == b""


def test_stray_newline_swallows_a_following_binary_command():
    world, fw = make("epuck1")
    out = send(fw, b"V\r\n" + codec.sequence(codec.set_speed(500, 500)))
    assert out.startswith(b"v,")
    assert tuple(world.wheel_rates(1.0)[0]) == (0, 0)   # the D went into an ASCII line
    send(fw, b"\r", t=0.5)                               # which a terminator ends: z
    assert fw.outputs[-1][1] == b"z,Command not found\r\n"


def test_command_applies_when_its_last_byte_arrives():
    world, fw = make("epuck2")
    send(fw, codec.sequence(codec.set_speed(1000, 1000)), t=2.0)
    assert world._starts[0][-1] == pytest.approx(2.0 + 4 * BT)


def test_receive_buffer_overflows_while_replying():
    _, fw = make("epuck1")
    fw.outputs.clear()
    # H answers ~900 bytes: the firmware is busy ~80 ms sending; 200 more bytes arrive meanwhile
    fw.feed(b"H\r" + b"E\r" * 100, 0.0, BT)
    assert fw.dropped_bytes == 200 - 64
    replies = b"".join(d for _, d in fw.outputs)
    assert replies.count(b"e,0,0\r\n") == 32          # the 64 kept bytes are 32 commands
    # replies start when the previous one is on the wire
    (t0, help_text), (t1, _) = fw.outputs[0], fw.outputs[1]
    assert t1 == pytest.approx(t0 + len(help_text) * BT)


# Zeros enough to complete the longest binary argument list (-'w', 35 bytes) and end the sequence.
RESYNC = b"\x00" * 36 + b"\r"


@pytest.mark.parametrize("flavour", FLAVOURS)
@settings(max_examples=150, deadline=None)
@given(junk=st.binary(max_size=300))
def test_arbitrary_bytes_never_crash_and_resync_recovers(flavour, junk):
    world, fw = make(flavour)
    fw.feed(junk, 0.0, BT)
    fw.feed(RESYNC, 1.0, BT)
    fw.outputs.clear()
    fw.feed(b"V\r", 2.0, BT)
    assert b"".join(d for _, d in fw.outputs) == (
        f"{fw.flavour.version_line}\r\nHW version: {fw.flavour.hw_version:X}\r\n".encode())
    fw.outputs.clear()
    fw.feed(codec.sequence(codec.set_speed(123, -45), codec.query(codec.GET_SPEED)), 3.0, BT)
    assert b"".join(d for _, d in fw.outputs) == struct.pack("<hh", 123, -45)


def test_epuck2_time_of_flight_measures_the_free_distance_ahead():
    _, fw = make("epuck2", pose=(0.2, 0.0, 0.0))
    sensors = codec.Sensors.decode(send(fw, bytes([codec.GET_ALL_SENSORS, 0])))
    assert abs(sensors.tof_mm - (0.5 - 0.2 - 0.037) * 1000) <= 1


def test_epuck2_blocks_have_the_reference_byte_offsets():
    # Offsets from the reference, read with struct directly (not through the codec's own layout).
    sensors = codec.Sensors(
        accel_raw=(1, -2, 3), acceleration=1.5, orientation=-2.5, inclination=3.25,
        gyro_raw=(-4, 5, -6), magnetometer=(0.5, 0.25, -0.125), temperature=27,
        proximity=tuple(range(100, 108)), ambient=tuple(range(200, 208)), tof_mm=1234,
        microphones=(11, 12, 13, 14), steps=(-300, 40000), battery=3750, sd_state=1,
        tv_remote=(7, 8, 9), selector=5, ground_proximity=(301, 302, 303),
        ground_ambient=(401, 402, 403))
    block = sensors.encode()
    assert len(block) == 103
    assert struct.unpack_from("<3h", block, 0) == (1, -2, 3)
    assert [struct.unpack_from("<f", block, k)[0] for k in (6, 10, 14)] == [1.5, -2.5, 3.25]
    assert struct.unpack_from("<3h", block, 18) == (-4, 5, -6)
    assert struct.unpack_from("<3f", block, 24) == (0.5, 0.25, -0.125)
    assert block[36] == 27
    assert struct.unpack_from("<8H", block, 37) == tuple(range(100, 108))
    assert struct.unpack_from("<8H", block, 53) == tuple(range(200, 208))
    assert struct.unpack_from("<H", block, 69) == (1234,)
    assert struct.unpack_from("<4H", block, 71) == (11, 12, 13, 14)
    assert struct.unpack_from("<hh", block, 79) == (-300, 40000 - 65536)   # low 16 bits
    assert struct.unpack_from("<H", block, 83) == (3750,)
    assert (block[85], tuple(block[86:89]), block[89]) == (1, (7, 8, 9), 5)
    assert struct.unpack_from("<3H", block, 90) == (301, 302, 303)
    assert struct.unpack_from("<3H", block, 96) == (401, 402, 403)

    actuators = codec.Actuators(left=-2, right=513, calibrate_proximity=True, values_are_steps=True,
                                leds=0b100101, rgb=tuple(range(20, 32)), sound=0x20).encode()
    assert len(actuators) == 19
    assert actuators[0] == 0b101                                   # bit0 calibrate, bit2 steps
    assert struct.unpack_from("<hh", actuators, 1) == (-2, 513)
    assert (actuators[5], tuple(actuators[6:18]), actuators[18]) == (0b100101, tuple(range(20, 32)), 0x20)
    packet = codec.wifi_packet(codec.Actuators(left=7), image=True, sensors=True)
    assert len(packet) == 21 and packet[:2] == bytes([0x80, 0b11]) and packet[2:] == codec.Actuators(left=7).encode()


def test_wifi_sensor_reply_is_104_bytes_with_the_button_at_102():
    from testbed.robots.wifi import WifiFirmware

    world, fw = make("epuck2", pose=(0.1, 0.0, 0.0))
    send(fw, b"P,-5,70000\r")
    wifi = WifiFirmware(fw, button=1)
    (reply,) = wifi.feed(b"\x55" + codec.wifi_packet(codec.Actuators(), sensors=True), 1.0)
    assert reply[0] == codec.WIFI_SENSORS_REPLY and len(reply) == 1 + 104
    body = reply[1:]
    assert (body[102], body[103]) == (1, 0)
    assert struct.unpack_from("<hh", body, 79) == (-5, 70000 - 65536)
    assert body[89] == 3
    assert wifi.skipped_bytes == 1                                 # the stray byte before 0x80
    assert codec.Sensors.decode(body).button == 1


@pytest.mark.parametrize("flavour", FLAVOURS)
@settings(max_examples=40, deadline=None)
@given(left=st.integers(-1200, 1200), right=st.integers(-1200, 1200), busy=st.booleans(), after_ascii=st.booleans())
def test_whole_set_speed_command_has_the_same_effect_as_byte_by_byte(flavour, left, right, busy, after_ascii):
    # the loop's 6-byte -'D' is taken in one step when the firmware is free; fed in pieces it goes
    # through the byte-by-byte state machine: same speeds, same time, same state afterwards
    message = struct.pack("<bhhb", -ord("D"), left, right, 0)
    runs = []
    for pieces in ((message,), (message[:2], message[2:])):
        world, fw = make(flavour)
        if busy:
            send(fw, b"H\r", 0.0)  # a long reply keeps the firmware busy, so bytes wait in its buffer
        if after_ascii:
            send(fw, b"E", 0.001)  # an unterminated ASCII line is pending
        t = 0.01
        for piece in pieces:
            fw.feed(piece, t, BT)
            t += len(piece) * BT
        world.advance_to(1.0)
        runs.append((fw.speed_left, fw.speed_right, tuple(world.wheel_rates(1.0)[0]), fw._state,
                     b"".join(d for _, d in fw.outputs), world._starts[0][-1]))
    assert runs[0][:-1] == runs[1][:-1]
    assert runs[0][-1] == pytest.approx(runs[1][-1], abs=1e-12)  # the apply time (pieces add rounding)
