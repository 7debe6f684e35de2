"""Property tests: arbitrary bytes, any split into writes, any connect/disconnect pattern.

The firmware never crashes or hangs, answers the same whatever the write boundaries, and a
well-formed client that connects afterwards gets correct answers at once.
"""

from __future__ import annotations

import socket
import struct
import threading

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from testbed.robots import codec
from testbed.robots.firmware import EmulatedFirmware
from testbed.robots.link import LinkSettings
from testbed.robots.server import RealTimeEmulator
from testbed.robots.world import World

BT = 10 / 115200
FLAVOURS = st.sampled_from(["epuck1", "epuck1-nofloor", "epuck1-webots", "epuck2"])
# bytes biased towards the protocol's own: command codes, digits, separators, terminators
PROTOCOL_BYTES = st.one_of(
    st.binary(max_size=200),
    st.lists(st.sampled_from(list(b"\x00\r\n,-0123456789DEHIJMNQSVbgtuU")
                             + [0xBC, 0xBB, 0xAF, 0xB3, 0xB7, 0xAB, 0xA9, 0x89, 0xF7, 0xF6, 0xF8, 0xF0]),
             max_size=200).map(bytes))


def make(flavour):
    world = World(np.array([[0.0, 0.0, 0.0]]))
    return EmulatedFirmware(world, 0, flavour, byte_time=BT, power_on_time=None)


def outputs(fw):
    return [(round(t, 9), d) for t, d in fw.outputs]


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(flavour=FLAVOURS, data=st.one_of(PROTOCOL_BYTES, st.binary(min_size=60, max_size=300)),
       cuts=st.lists(st.integers(0, 300), max_size=8), busy=st.booleans())
def test_any_split_into_writes_gives_the_same_answers_and_losses(flavour, data, cuts, busy):
    whole, split = make(flavour), make(flavour)
    for fw in (whole, split):
        if busy:                                   # a long reply going out: bytes must wait
            fw.feed(b"H\r", 0.0, BT)
    t0 = 0.001
    whole.feed(data, t0, BT)
    bounds = sorted({0, len(data), *[c for c in cuts if c < len(data)]})
    for a, b in zip(bounds, bounds[1:]):
        split.feed(data[a:b], t0 + a * BT, BT)
    assert outputs(split) == outputs(whole)
    assert split.dropped_bytes == whole.dropped_bytes


def test_the_64_byte_buffer_overflows_the_same_in_one_write_or_many():
    # while the help text goes out (~90 ms) 200 bytes arrive: 64 wait, 136 are lost, in any split
    data = b"E\r" * 100
    whole, split = make("epuck1"), make("epuck1")
    for fw in (whole, split):
        fw.feed(b"H\r", 0.0, BT)
    whole.feed(data, 0.001, BT)
    for k in range(0, 200, 50):
        split.feed(data[k:k + 50], 0.001 + k * BT, BT)
    assert whole.dropped_bytes == split.dropped_bytes == 200 - 64
    assert outputs(split) == outputs(whole)


@settings(max_examples=120, deadline=None)
@given(flavour=FLAVOURS, junk=PROTOCOL_BYTES)
def test_after_any_bytes_a_new_connection_gets_correct_answers_at_once(flavour, junk):
    fw = make(flavour)
    fw.feed(junk, 0.0, BT)
    fw.clear_link_state()                          # a new client connects
    t = max(1.0, fw._busy_until)
    fw.feed(b"V\r", t, BT)
    version = f"{fw.flavour.version_line}\r\nHW version: {fw.flavour.hw_version:X}\r\n".encode()
    assert b"".join(d for _, d in fw.outputs) == version
    fw.outputs.clear()
    fw.feed(codec.sequence(codec.set_speed(123, -45), codec.query(codec.GET_SPEED)), t + 1.0, BT)
    assert b"".join(d for _, d in fw.outputs) == struct.pack("<hh", 123, -45)


_PORTS = {}


def _emulator():
    """One TCP emulator for every example (starting a server per example would be slow)."""
    if "server" not in _PORTS:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        emulator = RealTimeEmulator(1, "tcp", port=port, link=LinkSettings(latency=0.0005, jitter=0.0))
        emulator.open()
        threading.Thread(target=emulator.run, daemon=True).start()
        _PORTS["server"] = (emulator, port)
    return _PORTS["server"]


def _read(sock, n):
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(clients=st.lists(st.tuples(st.binary(max_size=300), st.booleans()), max_size=4))
def test_any_connect_and_disconnect_pattern_leaves_the_robot_answering(clients):
    emulator, port = _emulator()
    for junk, read_some in clients:                # each earlier client: bytes, maybe a read, gone
        sock = socket.create_connection(("127.0.0.1", port), timeout=2)
        sock.sendall(junk)
        if read_some:
            sock.settimeout(0.02)
            try:
                sock.recv(64)
            except OSError:
                pass
        sock.close()
    good = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        good.sendall(b"V\r")
        expected = b"v,Version 1.2.2 August 2008 GCtronic\r\nHW version: 1110\r\n"
        assert _read(good, len(expected)) == expected
        good.sendall(codec.sequence(codec.set_speed(77, 78), codec.query(codec.GET_SPEED)))
        assert _read(good, 4) == struct.pack("<hh", 77, 78)
    finally:
        good.close()


def test_bytes_after_a_sending_binary_command_wait_in_the_receive_buffer():
    # Two -U (microphone buffer) commands: the second waits for the first scan to go out
    # (~52 ms), reading nothing, so the 65 zeros sent right behind them queue in the 64-byte
    # receive buffer and one is lost, whether they come in the same write or in a later one.
    data = b"\x00" * 44 + bytes([0xAB, 0xAB]) + b"\x00" * 65
    for cut in (None, 45, 46, 47):
        fw = make("epuck1")
        parts = [(0, len(data))] if cut is None else [(0, cut), (cut, len(data))]
        for a, b in parts:
            fw.feed(data[a:b], 0.001 + a * BT, BT)
        assert fw.dropped_bytes == 1, cut
        assert [len(d) for _, d in fw.outputs] == [600, 600, 2]
