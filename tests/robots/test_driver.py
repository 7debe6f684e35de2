"""The driver and the fleet against emulated firmware through the in-process emu:// scheme."""

import math

import numpy as np
import pytest
import serial
from hypothesis import HealthCheck, example, given, settings, strategies as st

from testbed.clock import VirtualClock
from testbed.robots import codec
from testbed.robots.driver import EPuck, EPuckDisconnected, EPuckError, EPuckProtocolError, EPuckTimeout
from testbed.robots.emulation import emulated_port, make_emulated_fleet, release_ports
from testbed.robots.fleet import Fleet
from testbed.robots.link import LinkSettings

from .conftest import BT


@pytest.mark.parametrize("flavour, version, limit", [
    ("epuck1", "Version 1.2.2 August 2008 GCtronic", 1000),
    ("epuck2", "Version 2.0 January 2018 GCtronic", 1100),
])
def test_connect_detects_flavour_and_stops(emulated, flavour, version, limit):
    clock, world, (url,) = emulated(1, flavour)
    world.firmwares[0]._set_speeds(0.0, 300, 300)   # a robot left running
    robot = EPuck(url, clock=clock)
    assert (robot.version, robot.flavour, robot.max_speed) == (version, flavour, limit)
    assert tuple(world.wheel_rates(clock.now())[0]) == (0, 0)
    assert robot.hardware.startswith("HW version")


def test_speeds_steps_proximity_leds(emulated):
    clock, world, (url,) = emulated(1, "epuck2")
    robot = EPuck(url, clock=clock)
    robot.set_step_counters(0, 0)
    robot.set_speeds(400, -200)
    clock.sleep(0.02)
    world.advance_to(clock.now())
    assert tuple(world.wheel_rates()[0]) == (400, -200)
    assert robot.read_speeds() == (400, -200)
    t0 = clock.now()
    clock.sleep(1.0)
    left, right = robot.read_steps()
    fw = world.firmwares[0]
    # read when the -'Q' arrived, one byte before the 0x00 that sends the 4-byte reply
    assert (left, right) == fw.step_counters(clock.now() - 5 * BT - 0.01)
    assert left == pytest.approx(400 * (clock.now() - t0), abs=10)
    robot.set_led(3, 1)
    robot.set_led(8, 1)
    clock.sleep(0.02)
    world.advance_to(clock.now())
    assert fw.ring_leds[3] == 1 and fw.body_led == 1
    prox = robot.proximity()
    assert prox.shape == (8,) and np.all(prox >= 0)
    assert robot.sensors().selector == 3
    assert robot.ascii("C") == ["c,3"]
    help_lines = robot.ascii("H")
    # run_asercom2 on an e-puck 1.3-class robot: 24 commands plus the b, g and t lines
    assert len(help_lines) == 27 and help_lines[0].startswith('"A"') and help_lines[-1].startswith('"Y"')
    assert robot.ascii("C") == ["c,3"]                     # and in step afterwards
    with pytest.raises(EPuckProtocolError, match="does not know"):
        robot.ascii("X")


def test_blocking_read_advances_virtual_clock_to_reply_arrival(emulated):
    clock, world, (url,) = emulated(1, link=LinkSettings(latency=0.01, jitter=0.0))
    robot = EPuck(url, clock=clock)
    t0 = clock.now()
    robot.set_speeds_and_read_steps(100, 100)
    # 7 bytes out, 4 back, one latency each way
    assert clock.now() - t0 == pytest.approx(11 * BT + 0.02, abs=1e-9)
    assert robot.last_sent_at == t0
    # the speed took effect when the command's last argument byte reached the robot
    assert world._starts[0][-1] == pytest.approx(t0 + 5 * BT + 0.01, abs=1e-9)


def test_counters_are_unwrapped_across_16_bit_wrap(emulated):
    clock, world, (url,) = emulated(1, "epuck1", arena=None)
    robot = EPuck(url, clock=clock)
    robot.set_step_counters(0, 0)
    robot.set_speeds(1000, -1000)
    readings = []
    for _ in range(80):
        clock.sleep(1.0)
        readings.append(robot.read_steps())
    left = np.array([r[0] for r in readings])
    right = np.array([r[1] for r in readings])
    assert left[-1] > 70000 and right[-1] < -70000       # past two 16-bit wraps
    assert np.all(np.diff(left) > 900) and np.all(np.diff(right) < -900)


def test_disconnect_mid_run_raises_within_the_timeout(emulated):
    clock, world, (url,) = emulated(1)
    robot = EPuck(url, clock=clock, timeout=0.3)
    robot.set_speeds_and_read_steps(200, 200)
    world.links[0].disconnect(clock.now() + 0.005)
    t0 = clock.now()
    with pytest.raises(EPuckDisconnected, match="disconnected") as info:
        robot.set_speeds_and_read_steps(200, 200)
    assert url in str(info.value)
    assert clock.now() - t0 <= 0.3
    with pytest.raises(EPuckDisconnected, match="not connected"):
        robot.read_steps()
    with pytest.raises(EPuckDisconnected, match="cannot open"):
        robot.reconnect()
    world.links[0].disconnect(world.links[0].disconnect_at, until=clock.now() + 1.0)
    clock.sleep(1.0)
    robot.reconnect()
    assert robot.read_speeds() == (0, 0)


@pytest.mark.parametrize("retries", [0, 1, 2])
def test_robot_that_stops_answering_raises_within_give_up_after(emulated, retries):
    clock, world, (url,) = emulated(1)
    robot = EPuck(url, clock=clock, timeout=0.2, retries=retries, quiet_time=0.1, name="left-bot")
    robot.set_speeds_and_read_steps(100, 100)
    world.links[0].mute(clock.now())
    t0 = clock.now()
    with pytest.raises(EPuckTimeout) as info:
        robot.set_speeds_and_read_steps(100, 100)
    elapsed = clock.now() - t0
    assert "left-bot" in str(info.value) and url in str(info.value)
    assert robot.give_up_after == pytest.approx(0.2 + retries * (0.1 + 2 * 0.2))
    # every retry really waited (drain, V, reply), and no longer than documented
    assert robot.give_up_after <= elapsed <= robot.give_up_after + retries * 0.005


def test_context_manager_stops_motors_on_error(emulated):
    clock, world, (url,) = emulated(1)
    with pytest.raises(ZeroDivisionError):
        with EPuck(url, clock=clock) as robot:
            robot.set_speeds(500, 500)
            clock.sleep(0.02)
            world.advance_to(clock.now())
            assert tuple(world.wheel_rates()[0]) == (500, 500)
            1 / 0
    world.advance_to(clock.now() + 1.0)
    assert tuple(world.wheel_rates()[0]) == (0, 0)
    assert not robot.is_open


def test_context_manager_stops_motors_on_keyboard_interrupt_mid_write(emulated):
    # Ctrl-C while a set-speed is half written leaves the firmware waiting for argument bytes;
    # the stop on the way out must not be eaten as those arguments.
    clock, world, (url,) = emulated(1)
    with pytest.raises(KeyboardInterrupt):
        with EPuck(url, clock=clock) as robot:
            robot.set_speeds(500, 500)
            port = robot._port
            real_write = port.write

            def interrupted(data):
                port.write = real_write
                real_write(data[:2])
                raise KeyboardInterrupt

            port.write = interrupted
            robot.set_speeds(-200, 300)
    world.advance_to(clock.now() + 1.0)
    assert tuple(world.wheel_rates()[0]) == (0, 0)
    assert not robot.is_open


@pytest.mark.parametrize("left_behind", [
    b"\xbc\x10",            # half a binary set-speed
    b"\xbc\x10\x01\x10\x01", # a whole one, its sequence still open
    b"D,300",              # half an ASCII line
    b"\r",                 # a terminator: the firmware is skipping line ends
    bytes(((-ord("w")) & 0xFF,)),   # the RGB-panel command, 35 argument bytes still to come
])
def test_close_stops_the_robot_whatever_it_was_in_the_middle_of(emulated, left_behind):
    clock, world, (url,) = emulated(1)
    robot = EPuck(url, clock=clock)
    robot.set_speeds(500, 500)
    emulated_port(url).link.host_write(left_behind, clock.now())
    robot.close()
    world.advance_to(clock.now() + 1.0)
    assert tuple(world.wheel_rates()[0]) == (0, 0)


def test_close_of_a_silent_robot_warns_and_closes_within_the_timeout(emulated, caplog):
    clock, world, (url,) = emulated(1)
    robot = EPuck(url, clock=clock, timeout=0.2)
    world.links[0].mute(clock.now())
    t0 = clock.now()
    robot.close()
    assert clock.now() - t0 <= 0.2 + 0.005
    assert not robot.is_open
    assert "could not stop the motors" in caplog.text and "not acknowledged" in caplog.text


def test_bad_port_and_bad_speeds_have_clear_errors(emulated):
    with pytest.raises(EPuckDisconnected, match="rfcomm bind"):
        EPuck("/dev/does-not-exist-epuck", timeout=0.1)
    with pytest.raises(EPuckDisconnected, match="no emulated robot"):
        EPuck("emu://nobody-here", clock=VirtualClock())
    clock, world, (url,) = emulated(1)
    robot = EPuck(url, clock=clock)
    with pytest.raises(EPuckError, match="int16"):
        robot.set_speeds(40000, 0)
    with pytest.raises(EPuckError, match="numbers"):
        robot.set_speeds("fast", 0)


def test_fleet_sends_one_after_another_and_records_send_times(emulated):
    link = [LinkSettings(latency=0.005 * (i + 1), jitter=0.0) for i in range(4)]
    clock, world, urls = emulated(4, link=link)
    fleet = Fleet.connect(urls, clock)
    reply = fleet.command(np.full((4, 2), 300.0))
    gaps = np.diff(reply.sent_at)
    # each robot's command leaves once the previous robot's reply is back: 11 bytes + 2 latencies
    assert gaps == pytest.approx([11 * BT + 2 * 0.005 * (i + 1) for i in range(3)], abs=1e-9)
    assert reply.answered.all() and reply.steps.shape == (4, 2)
    np.testing.assert_allclose(world.wheel_rates(clock.now()), quantised := np.full((4, 2), 10000 / 33))
    with pytest.raises(Exception, match=r"\(N, 2\)"):
        fleet.command(np.zeros((3, 2)))


def test_fleet_keeps_the_other_robots_going(emulated):
    clock, world, urls = emulated(4)
    fleet = Fleet.connect(urls, clock, retry_interval=1.0, timeout=0.1, retries=0)
    world.links[1].mute(clock.now(), until=clock.now() + 3.0)
    calls = []
    robot1 = fleet.robots[1]
    real_call = robot1.set_speeds_and_read_steps
    robot1.set_speeds_and_read_steps = lambda *a: (calls.append(clock.now()), real_call(*a))[1]
    answered = []
    for k in range(60):
        speeds = np.full((4, 2), 100.0 + k)
        answered.append(fleet.command(speeds).answered.copy())
        clock.sleep(0.05)
    answered = np.array(answered)
    assert answered[:, [0, 2, 3]].all()                  # the others never missed a round
    assert not answered[0, 1] and answered[-1, 1]        # robot 1 lost, then back
    kinds = [(e.robot, e.what) for e in fleet.events]
    assert kinds == [(1, "lost"), (1, "back")]
    assert "driving the other 3" in fleet.events[0].detail
    # while lost it was tried once per retry interval (about 3 times in 3 s), not every round
    lost_rounds = int((~answered[:, 1]).sum())
    failed_calls = len(calls) - int(answered[:, 1].sum())
    assert lost_rounds > 15 and 3 <= failed_calls <= 4
    assert np.all(np.diff(calls[:failed_calls]) >= 1.0)
    rates = world.wheel_rates(clock.now())
    assert rates[0, 0] == pytest.approx(10000 / math.floor(10000 / 159))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(junk=st.binary(max_size=120))
def test_driver_recovers_after_arbitrary_bytes(emulated, junk):
    clock, world, (url,) = emulated(1, "epuck2")
    robot = EPuck(url, clock=clock, timeout=0.2, quiet_time=0.1)
    emulated_port(url).link.host_write(junk, clock.now())   # garbage on the line
    try:
        robot.read_steps()                                   # may fail or read garbage
    except EPuckError:
        pass
    robot.resync()
    robot.set_speeds(123, -45)
    assert robot.read_speeds() == (123, -45)
    steps = robot.set_speeds_and_read_steps(0, 0)
    fw = world.firmwares[0]
    assert tuple(np.array(steps) & 0xFFFF) == tuple(np.array(fw.step_counters(clock.now())) & 0xFFFF)


def test_driver_survives_a_lossy_corrupting_link(emulated):
    clock, world, (url,) = emulated(1, link=LinkSettings(latency=0.01, jitter=0.002, loss=0.02,
                                                         corruption=0.02), seed=5)
    robot = EPuck(url, clock=clock, timeout=0.1, quiet_time=0.05, connect=False)
    ok = failures = misreads = 0
    last = None
    for _ in range(200):
        try:
            if not robot.is_open:
                robot.connect()
            steps = robot.set_speeds_and_read_steps(100, 100)
            ok += 1
            # A corrupted byte can be a real command with a long reply (-'Q' -> -'U' is one bit:
            # 601 bytes), after which replies are stale or shifted: steps that jump far more than
            # 100 steps/s allows are faults the client sees too.
            if last is not None and max(abs(steps[0] - last[0]), abs(steps[1] - last[1])) > 200:
                misreads += 1
            last = steps
        except EPuckError:
            failures += 1
            last = None
    assert ok > 100 and failures + misreads > 0
    link = world.links[0]
    link._faulty = False
    robot.resync()
    robot.set_speeds(77, 78)
    assert robot.read_speeds() == (77, 78)


def test_urls_open_with_plain_pyserial(emulated):
    clock, world, (url,) = emulated(1)
    port = serial.serial_for_url(url, timeout=0.5)
    port.read(1000)
    port.write(codec.ascii_command("V"))
    assert port.readline().startswith(b"v,Version")
    assert port.in_waiting == 0          # the second line is still on the wire
    clock.sleep(0.01)
    assert port.in_waiting == len(b"HW version: 1110\r\n")
    port.reset_input_buffer()
    assert port.in_waiting == 0
    port.close()
    with pytest.raises(serial.SerialException, match="emu://NAME"):
        serial.serial_for_url("emu://", timeout=0.1)


def test_factory_validates_its_arguments():
    clock = VirtualClock()
    with pytest.raises(Exception, match="one pose per robot"):
        make_emulated_fleet(3, np.zeros((2, 3)), clock)
    with pytest.raises(Exception, match="exactly 2"):
        make_emulated_fleet(2, np.zeros((2, 3)), clock, link=[LinkSettings()] * 3)
    with pytest.raises(Exception, match="flavour"):
        make_emulated_fleet(1, np.zeros((1, 3)), clock, flavour="epuck9")
    with pytest.raises(Exception, match="latency"):
        LinkSettings(latency=-1)
    world, urls = make_emulated_fleet(2, np.zeros((2, 3)) + [[0.1, 0, 0], [-0.1, 0, 0]], clock, name="named")
    assert urls == ["emu://named-0", "emu://named-1"]
    release_ports(urls)


def test_fleet_refuses_bad_speed_arrays(emulated):
    clock, world, urls = emulated(2)
    fleet = Fleet.connect(urls, clock)
    with pytest.raises(Exception, match="NaN"):
        fleet.command([[1.0, float("nan")], [0.0, 0.0]])
    sent = fleet.set_speeds([[100, 100], [200, 200]]).sent_at
    assert sent[1] > sent[0]                      # one after another: 6 bytes of pacing
    assert sent[1] - sent[0] == pytest.approx(6 * BT, abs=1e-9)
    fleet.close()
    assert not any(r.is_open for r in fleet.robots)


def test_driver_notices_a_robot_restart_and_stays_in_step(emulated):
    clock, world, (url,) = emulated(1, "epuck1")
    robot = EPuck(url, clock=clock)
    robot.set_speeds(300, 300)
    clock.sleep(1.0)
    assert robot.read_steps()[0] > 250
    # the robot reboots (as on a low battery): banner bytes arrive unasked
    emulated_port(url).link.host_write(b"R\r", clock.now())
    clock.sleep(0.1)
    steps = robot.read_steps()
    assert robot.restarts == 1
    assert steps == world.firmwares[0].step_counters(clock.now()) == (0, 0)
    assert robot.read_speeds() == (0, 0)


def test_fleet_stop_reaches_every_robot_without_waiting_for_the_others(emulated):
    clock, world, urls = emulated(4, link=LinkSettings(latency=0.01, jitter=0.0))
    fleet = Fleet.connect(urls, clock)
    fleet.set_speeds(np.full((4, 2), 400.0))
    emulated_port(urls[2]).link.host_write(b"\xbc\x10", clock.now())   # robot 2 left mid-command
    applied = {}
    world.wheel_listeners.append(lambda i, t, left, right: applied.setdefault(i, t) if left == right == 0 else None)
    fleet.close()
    world.advance_to(clock.now() + 1.0)
    assert np.all(world.wheel_rates() == 0)
    assert sorted(applied) == [0, 1, 2, 3]
    times = np.array([applied[i] for i in range(4)])
    # all stops left together: they land within a few byte times, not one round trip apart
    assert times.max() - times.min() < 0.002
    assert not any(r.is_open for r in fleet.robots)


def test_stop_acknowledgement_is_not_fooled_by_text_ending_in_s(emulated):
    clock, world, (url,) = emulated(1)
    robot = EPuck(url, clock=clock)
    robot.set_speeds(300, 300)
    emulated_port(url).link.host_write(b"H\r", clock.now())      # ~900 bytes of help first
    t0 = clock.now()
    robot.stop_from_any_state()
    # returned on the real "s", after the help text ('"O" ... Light sensors') was on the wire
    assert clock.now() - t0 > 800 * BT
    assert tuple(world.wheel_rates(clock.now())[0]) == (0, 0)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(junk=st.binary(max_size=120), flavour=st.sampled_from(["epuck1", "epuck2"]))
@example(junk=b"\xb7\xb7", flavour="epuck1")
@example(junk=b"H\rH\rH\r\xb7", flavour="epuck2")
def test_driver_gets_back_in_step_by_itself_after_garbage(emulated, junk, flavour):
    # No explicit resync: the driver's own retries and its discarding of unasked bytes must
    # bring a control loop (one command per 50 ms tick) back to correct answers within a few ticks.
    # The robot answers the junk first, as a real one does: a -'I' in it with a header and an
    # image (6410 bytes on an e-puck1, 0.56 s on the wire) once the driver's next command ends
    # the binary sequence with its 0, a text command with a line or a help page. A twin robot given
    # the junk and that 0, read as it replies, says when those replies are in; the driver then
    # has 12 ticks.
    twin_clock, twin_world, (twin_url,) = emulated(1, flavour)
    twin_link = emulated_port(twin_url).link
    t_junk = t = last = twin_clock.now()
    twin_link.host_write(junk + b"\x00", t_junk)
    while t - last < 0.5:
        t += 0.01
        twin_world.advance_to(t)
        if twin_link.take_arrived(t):
            last = t
    replies_s = last - t_junk
    clock, world, (url,) = emulated(1, flavour)
    robot = EPuck(url, clock=clock, timeout=0.2, quiet_time=0.1)
    emulated_port(url).link.host_write(junk, clock.now())
    fw = world.firmwares[0]
    correct_in_a_row = 0
    for k in range(12 + math.ceil(replies_s / 0.05)):
        clock.sleep(0.05)
        try:
            steps = robot.set_speeds_and_read_steps(100 + k, -50)
        except EPuckError:
            correct_in_a_row = 0
            continue
        # the counters are read when the -'Q' byte arrives, one byte before the closing 0x00 that
        # sends the reply: back from the reply's last byte by its latency, its 4 bytes and that one
        queried_at = clock.now() - 0.01 - 5 * BT
        right = (tuple(np.array(steps) & 0xFFFF) == tuple(np.array(fw.step_counters(queried_at)) & 0xFFFF)
                 and (fw.speed_left, fw.speed_right) == (100 + k, -50))
        correct_in_a_row = correct_in_a_row + 1 if right else 0
    assert correct_in_a_row >= 2


def _long_commands():
    from testbed.robots.firmware import FLAVOURS
    from testbed.robots.protocol_table import binary_table

    for name in ("epuck1", "epuck2"):
        for row in binary_table(FLAVOURS[name]):
            if row.args >= 2:
                for given_args in (0, row.args - 1):
                    yield pytest.param(name, row.code, given_args, id=f"{name}-{row.name}-{given_args}")


@pytest.mark.parametrize("flavour, code, given_args", list(_long_commands()))
def test_one_resync_completes_any_binary_command_left_half_sent(emulated, flavour, code, given_args):
    # retries=0: one resync must do it (a second round of zeros would hide a short one)
    clock, world, (url,) = emulated(1, flavour)
    robot = EPuck(url, clock=clock, timeout=0.2, quiet_time=0.1, retries=0)
    emulated_port(url).link.host_write(bytes([code]) + b"\x07" * given_args, clock.now())
    robot.resync()
    robot.set_speeds(321, -123)
    assert robot.read_speeds() == (321, -123)
    world.advance_to(clock.now() + 0.1)
    rates = world.wheel_rates(clock.now())[0]
    assert rates[0] > 0 > rates[1]


def test_resync_is_longer_than_the_longest_binary_argument_list():
    from testbed.robots.driver import RESYNC
    from testbed.robots.protocol_table import BINARY_ROWS

    assert RESYNC.count(0) >= max(row.args for row in BINARY_ROWS) + 1 == 36


@pytest.mark.parametrize("flavour", ["epuck1", "epuck1-nofloor", "epuck1-webots", "epuck2"])
def test_driver_takes_the_speed_clamp_from_the_flavour_table(emulated, flavour):
    from testbed.robots.firmware import flavour_by_name

    clock, world, (url,) = emulated(1, flavour)
    robot = EPuck(url, clock=clock)
    expected = flavour_by_name(flavour)
    assert robot.max_speed == expected.max_speed
    assert robot.flavour == ("epuck1" if flavour == "epuck1-nofloor" else flavour)
    robot.set_speeds(5000, -5000)      # the firmware runs its clamp: what the driver says it is
    assert robot.read_speeds() == (5000, -5000)    # E: as sent
    assert tuple(world.wheel_rates(clock.now())[0]) == (robot.max_speed, -robot.max_speed)


def test_webots_firmware_clamps_at_1000_and_the_driver_knows_it(emulated):
    clock, world, (url,) = emulated(1, "epuck1-webots")
    robot = EPuck(url, clock=clock)
    assert robot.max_speed == 1000 == world.firmwares[0].flavour.max_speed


def test_readback_quantile_is_numpys_to_the_last_bit():
    import random

    import numpy as np

    from testbed.robots.driver import quantile_linear

    rng = random.Random(7)
    for _ in range(3000):
        samples = [rng.choice((rng.random() * 0.1, rng.expovariate(20.0), round(rng.random(), 2)))
                   for _ in range(rng.randint(1, 30))]
        for q in (0.0, 0.1, 0.5, 0.9, 1.0, rng.random()):
            assert quantile_linear(samples, q) == float(np.quantile(np.array(samples), q))
    assert np.isnan(quantile_linear([0.1, float("nan")], 0.9))
