"""Connections to the real-time emulator behave like the robot's radio link.

A port serves one client at a time (a second is refused with a message naming the holder, as
an open rfcomm port refuses), and every new client starts from a clean link: whatever an
earlier client left queued or half-sent is dropped, as a dropped Bluetooth connection drops it.
"""

from __future__ import annotations

import select
import socket
import time


from testbed.robots import codec
from testbed.robots.link import LinkSettings
from testbed.robots.server import RealTimeEmulator

from .conftest import free_port


def connect(port):
    return socket.create_connection(("127.0.0.1", port), timeout=5)


def read_exactly(sock, n, timeout=5.0):
    data = b""
    while len(data) < n:
        ready, _, _ = select.select([sock], [], [], timeout)
        if not ready:
            break
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


def read_until_closed(sock, timeout=5.0):
    data = b""
    while True:
        ready, _, _ = select.select([sock], [], [], timeout)
        if not ready:
            return data
        chunk = sock.recv(4096)
        if not chunk:
            return data
        data += chunk


VERSION = b"v,Version 1.2.2 August 2008 GCtronic\r\nHW version: 1110\r\n"


def ask_version(sock):
    sock.sendall(b"V\r")
    return read_exactly(sock, len(VERSION))


def test_a_second_client_is_refused_with_who_holds_the_robot(serve):
    emulator, port = serve()
    first = connect(port)
    try:
        assert ask_version(first) == VERSION
        holder = "127.0.0.1:%d" % first.getsockname()[1]
        second = connect(port)
        message = read_until_closed(second)
        second.close()
        assert message.startswith(b"robot 1 is in use by " + holder.encode())
        assert b"--allow-takeover" in message
        assert ask_version(first) == VERSION          # the holder keeps the robot
        assert emulator.robots[0].refused == 1
    finally:
        first.close()


def test_allow_takeover_lets_the_new_client_evict_the_old(serve):
    emulator, port = serve(allow_takeover=True)
    first = connect(port)
    second = None
    try:
        assert ask_version(first) == VERSION
        second = connect(port)
        assert ask_version(second) == VERSION
        assert read_until_closed(first, timeout=2) == b""  # evicted: closed without more bytes
    finally:
        first.close()
        if second is not None:
            second.close()


def test_a_new_client_starts_from_a_clean_link(serve):
    emulator, port = serve()
    first = connect(port)
    # 200 kB take 17 s at 115200 baud: queued in the link when the client goes away
    first.sendall(b"\x00" * 200_000)
    first.close()
    second = connect(port)
    try:
        second.settimeout(5)
        assert ask_version(second) == VERSION         # answered at once, not after the burst
    finally:
        second.close()


def test_a_half_sent_command_does_not_swallow_the_next_clients_bytes(serve):
    emulator, port = serve()
    first = connect(port)
    first.sendall(bytes((codec.SET_SPEED, 0xE8)))    # -'D' and one of its four argument bytes
    read_until_closed(first, timeout=0.2)
    first.close()
    second = connect(port)
    try:
        assert ask_version(second) == VERSION
    finally:
        second.close()


def test_wifi_half_packet_of_an_old_client_is_dropped_and_byte_counts_are_real(serve):
    emulator, port = serve("wifi", flavour="epuck2")
    full_speed = codec.wifi_packet(codec.Actuators(left=1000, right=1000), image=False, sensors=False)
    first = connect(port)
    first.sendall(full_speed[:11])                   # half a packet, then the client goes away
    read_until_closed(first, timeout=0.2)
    first.close()
    second = connect(port)
    try:
        second.sendall(codec.wifi_packet(codec.Actuators(left=0, right=0), image=False, sensors=True))
        reply = read_exactly(second, 1 + codec.WIFI_SENSOR_SIZE)
        assert reply[0] == codec.WIFI_SENSORS_REPLY and len(reply) == 1 + codec.WIFI_SENSOR_SIZE
        fw = emulator.world.firmwares[0]
        assert (fw.speed_left, fw.speed_right) == (0, 0)  # the stop is a stop
    finally:
        second.close()
    robot = emulator.robots[0]
    deadline = time.monotonic() + 2.0  # the server thread counts a send once sendall has returned
    while robot.bytes_out < 1 + codec.WIFI_SENSOR_SIZE and time.monotonic() < deadline:
        time.sleep(0.01)
    assert robot.bytes_in == 11 + codec.WIFI_PACKET_SIZE and robot.bytes_out == 1 + codec.WIFI_SENSOR_SIZE


def test_a_connect_storm_gets_every_client_an_answer_or_a_refusal(serve):
    emulator, port = serve()
    holder = connect(port)
    try:
        assert ask_version(holder) == VERSION
        storm = [connect(port) for _ in range(100)]
        answers = [read_until_closed(s) for s in storm]
        for s in storm:
            s.close()
        assert all(a.startswith(b"robot 1 is in use by") for a in answers)
        assert ask_version(holder) == VERSION
    finally:
        holder.close()


def test_allow_remote_warns_that_the_robots_are_reachable(capsys):
    # constructed only (not opened): nothing listens beyond loopback
    emulator = RealTimeEmulator(1, "tcp", host="192.0.2.1", port=free_port(), allow_remote=True)
    emulator.close()
    assert "reachable from the network" in capsys.readouterr().err


def test_link_reset_drops_what_is_in_flight_and_keeps_the_robots_state():
    from testbed.robots.firmware import EmulatedFirmware
    from testbed.robots.link import Link
    from testbed.robots.world import World

    world = World([[0.0, 0.0, 0.0]])
    firmware = EmulatedFirmware(world, 0, "epuck1", power_on_time=None)
    link = Link(firmware, LinkSettings(latency=0.01, jitter=0.0))
    link.host_write(codec.sequence(codec.set_speed(300, -300)), 0.0)
    link.host_write(b"E\r", 0.02)
    link.host_write(bytes((codec.SET_SPEED, 0x10)), 0.03)    # half a command, read by the robot
    world.process_events_until(0.09)
    assert link.host_available(0.09) == len(b"e,300,-300\r\n")   # a reply nobody read
    link.host_write(b"D,0,0\r", 0.09)                        # reaches the robot after 0.1 s
    link.reset(0.095)
    assert link.host_available(10.0) == 0 and link.next_event_time() == float("inf")
    world.process_events_until(10.0)
    assert (firmware.speed_left, firmware.speed_right) == (300, -300)   # the D,0,0 never arrived
    # the half command was forgotten: E is a command again, answered as the first bytes
    link.host_write(b"E\r", 10.0)
    world.process_events_until(11.0)
    assert link.host_read(64, 11.0, 11.0)[0] == b"e,300,-300\r\n"
