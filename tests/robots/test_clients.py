"""Existing E-puck client software against the emulator over TCP, as those programs talk.

Each client below follows the public protocol code of a program people run on real E-pucks
(written here from how that code talks, not copied): the request bytes it sends, how many
bytes it waits for, how it parses them. Only the transport differs (a TCP socket to
``testbed emulator --tcp`` instead of an rfcomm socket or serial port).

- GCtronic's ROS C++ driver (``epuck_driver_cpp``, default launch: accelerometer, motor speed,
  proximity, motor position, microphone; optionally floor and camera);
- GCtronic's EPuckMonitor (``CommThread``: version by the 11th byte of the ``V`` reply, one
  binary sequence of every sensor, then ``C`` and ``G`` read by exact length);
- pyePuck (``ePuck.py``: ``R`` then ``\\n``-terminated ASCII, one ``-X 0`` request per sensor,
  the camera through ``J``, ``I`` and ``-I``).
"""

from __future__ import annotations

import select
import socket
import struct
import time

import numpy as np
import pytest

from testbed.robots.onboard_camera import decode_rgb565


class Socket:
    """A client's view of the rfcomm socket: write, read with a select time-out."""

    def __init__(self, port):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=2)

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def read_exactly(self, n: int, timeout: float = 2.0) -> bytes:
        data = b""
        end = time.monotonic() + timeout
        while len(data) < n and time.monotonic() < end:
            ready, _, _ = select.select([self.sock], [], [], max(end - time.monotonic(), 0))
            if ready:
                chunk = self.sock.recv(n - len(data))
                if not chunk:
                    break
                data += chunk
        return data

    def recv(self, n: int, timeout: float = 0.5) -> bytes:
        ready, _, _ = select.select([self.sock], [], [], timeout)
        return self.sock.recv(n) if ready else b""

    def read_until_quiet(self, quiet: float) -> bytes:
        data = b""
        while True:
            ready, _, _ = select.select([self.sock], [], [], quiet)
            if not ready:
                return data
            chunk = self.sock.recv(4096)
            if not chunk:
                return data
            data += chunk

    def close(self):
        self.sock.close()


# -- the ROS C++ driver --------------------------------------------------------------------

class RosDriverClient:
    """How epuck_driver_cpp talks: clear with "\\r" and "V\\r" read until quiet, one binary
    sequence of the enabled sensors (sizes summed as the driver sums them), set speed with
    ``-D l r 0``, LEDs as ``-L i state`` x 10 then 0, the camera through ``J`` (3 bytes read)
    and ``-I 0`` (width * height * (mode + 1) + 3 bytes)."""

    SIZES = {"accelerometer": (b"\x9f", 6), "motor_speed": (b"\xbb", 4), "floor": (b"\xb3", 10),
             "proximity": (b"\xb2", 16), "motor_position": (b"\xaf", 4), "microphone": (b"\x8b", 6)}

    def __init__(self, port, sensors, camera=None, quiet=0.1):
        self.io = Socket(port)
        self.io.write(b"\r")
        self.io.read_until_quiet(quiet)
        self.io.write(b"V\r")
        self.version = self.io.read_until_quiet(quiet)
        self.request = b"".join(self.SIZES[s][0] for s in sensors) + b"\x00"
        self.reply_size = sum(self.SIZES[s][1] for s in sensors)
        self.sensors = sensors
        self.camera = camera
        if camera is not None:
            mode, width, height, zoom = camera
            x1, y1 = (640 - width * zoom) // 2, (480 - height * zoom) // 2
            self.io.write(f"J,{mode},{width},{height},{zoom},{x1},{y1}\r".encode())
            self.camera_ok = self.io.read_exactly(3) == b"j\r\n"
            self.image_size = width * height * (mode + 1) + 3

    def update_sensors(self):
        image = None
        if self.camera is not None:
            self.io.write(b"\xb7\x00")
            image = self.io.read_exactly(self.image_size)
        self.io.write(self.request)
        data = self.io.read_exactly(self.reply_size, timeout=0.3)     # the driver's read time-out
        return data, image

    def set_speed(self, left, right):
        self.io.write(b"\xbc" + struct.pack("<hh", left, right) + b"\x00")

    def set_leds(self, states):
        self.io.write(b"".join(bytes((0xB4, i, s)) for i, s in enumerate(states)) + b"\x00")


def test_ros_driver_default_launch_completes_every_cycle(serve):
    emulator, port = serve(flavour="epuck1")
    sensors = ["accelerometer", "motor_speed", "proximity", "motor_position", "microphone"]
    client = RosDriverClient(port, sensors)
    try:
        assert client.version.endswith(b"v,Version 1.2.2 August 2008 GCtronic\r\nHW version: 1110\r\n")
        client.set_speed(200, -200)
        client.set_leds([1, 0] * 5)
        for _ in range(5):
            data, _ = client.update_sensors()
            assert len(data) == client.reply_size == 36
            accel = struct.unpack_from("<3h", data, 0)
            speeds = struct.unpack_from("<2h", data, 6)
            prox = struct.unpack_from("<8H", data, 10)
            assert accel == (2048, 2048, 2698) and speeds == (200, -200) and min(prox) >= 0
            assert struct.unpack_from("<3H", data, 30) == (0, 0, 0)
        fw = emulator.world.firmwares[0]
        assert fw.ring_leds == [1, 0, 1, 0, 1, 0, 1, 0] and fw.body_led == 1 and fw.front_led == 0
    finally:
        client.io.close()


@pytest.mark.parametrize("flavour", ["epuck1", "epuck1-nofloor"])
def test_ros_driver_with_floor_and_camera(serve, flavour):
    emulator, port = serve(flavour=flavour)
    sensors = ["accelerometer", "motor_speed", "floor", "proximity", "motor_position", "microphone"]
    client = RosDriverClient(port, sensors, camera=(1, 40, 30, 4))
    try:
        assert client.camera_ok
        data, image = client.update_sensors()
        assert len(image) == client.image_size == 40 * 30 * 2 + 3 and image[:3] == bytes((1, 40, 30))
        pixels = decode_rgb565(image[3:], 40, 30)
        assert pixels.std() > 0                              # a picture, not a blank buffer
        if flavour == "epuck1":
            assert len(data) == 46
        else:
            # built without floor sensors, -M is 6 bytes: the driver's 46-byte read runs short,
            # exactly as against such a robot
            assert len(data) == 42
    finally:
        client.io.close()


# -- GCtronic's monitor -------------------------------------------------------------------

class MonitorClient:
    """How EPuckMonitor's CommThread talks: "x\\r" to clear, "V\\r", the protocol version from
    the 11th byte of the reply; then per cycle one binary sequence of all sensors read by its
    exact size (58 bytes for version 1, 64 for version 2), "C\\r" read as 5 bytes, "G\\r" as 45."""

    def __init__(self, port, quiet=0.05):
        self.io = Socket(port)
        self.io.write(b"x\r")
        self.io.read_until_quiet(quiet)
        self.io.write(b"V\r")
        version = self.io.read_until_quiet(quiet)
        self.version = version[10] - ord("0")
        if self.version == 1:
            self.request, self.size = b"\xbf\xb2\xb1\x8b\x9e\x99\x00", 58
        else:
            self.request, self.size = b"\xbf\xb2\xb1\xf4\x9e\x99\xf3\xf5\xf2\x00", 64

    def cycle(self):
        self.io.write(self.request)
        binary = self.io.read_exactly(self.size)
        self.io.write(b"C\r")
        selector = self.io.read_exactly(5)
        self.io.write(b"G\r")
        remote = self.io.read_exactly(45)
        return binary, selector, remote

    def image(self, pixels):
        self.io.write(b"\xb7\x00")
        return self.io.read_exactly(pixels + 3)


@pytest.mark.parametrize("flavour, version", [("epuck1", 1), ("epuck1-webots", 1), ("epuck2", 2)])
def test_monitor_sensor_cycle_completes(serve, flavour, version):
    emulator, port = serve(flavour=flavour)
    client = MonitorClient(port)
    try:
        assert client.version == version
        for _ in range(3):
            binary, selector, remote = client.cycle()
            assert len(binary) == client.size
            assert selector == b"c,3\r\n"
            assert remote == b"g IR check : 0x0, address : 0x0, data : 0x0\r\n"
            prox = struct.unpack_from("<8H", binary, 12)
            ambient = struct.unpack_from("<8H", binary, 28)
            assert min(prox) >= 0 and ambient == (3900,) * 8
            if version == 2:
                battery = struct.unpack_from("<H", binary, 52)[0]
                tof = struct.unpack_from("<H", binary, 60)[0]
                assert 3000 < battery < 3500 and 0 < tof <= 2000
            else:
                assert binary[50:52] == b"\x01\x00"        # BATT_LOW: battery ok
        image = client.image(3200)                         # the monitor's default 40 x 40 RGB565
        assert image[:3] == b"\x01\x28\x28" and len(image) == 3203
    finally:
        client.io.close()


# -- pyePuck ------------------------------------------------------------------------------

class PyEpuckClient:
    """How pyePuck's ePuck class talks: ASCII lines ending in "\\n" whose reply is read until it
    holds the expected number of "\\n" (2 for v and R, 3 for k), binary requests one sensor at a
    time as ``-X 0`` read until the expected size, actuators as ``-D l r`` / ``-L n v`` with no
    closing 0 (the next request closes the sequence), the camera by "I" parameters and ``-I``."""

    LINES = {"v": 2, "k": 3, "R": 2}
    BINARY = {"a": ("a", 6, "<HHH"), "n": ("N", 16, "<8H"), "m": ("M", 6, "<HHH"),
              "q": ("Q", 4, "<HH"), "o": ("O", 16, "<8H"), "u": ("u", 6, "<HHH"), "e": ("E", 4, "<HH")}

    def __init__(self, port):
        self.io = Socket(port)
        assert self.send_and_receive("R").startswith("r")    # connect() resets the robot
        # pyePuck reads R's reply as 2 lines: "r" and the first line the rebooted robot prints;
        # the banner's last 2 lines follow (on a robot too). Let them end before the session.
        self.io.read_until_quiet(0.2)

    def send_and_receive(self, message):
        if not message.endswith("\n"):
            message += "\n"
        lines = self.LINES.get(message[0], 1)
        self.io.write(message.encode())
        reply = b""
        end = time.monotonic() + 3
        while reply.count(b"\n") < lines and time.monotonic() < end:
            reply += self.io.recv(4096)
            if message[0] == "R":
                reply = reply.replace(b"z,Command not found\r\n", b"")
        return reply.replace(b"\r\n", b"").decode("latin-1")

    def read(self, sensor):
        letter, size, fmt = self.BINARY[sensor]
        self.io.write(struct.pack(">bb", -ord(letter), 0))
        reply = self.io.read_exactly(size)
        return struct.unpack(fmt, reply)

    def set_motors_speed(self, left, right):
        self.io.write(struct.pack("<bhh", -ord("D"), left, right))

    def set_led(self, led, value):
        self.io.write(struct.pack("<bbb", -ord("L"), led, value))

    def camera(self, mode, width, height, zoom):
        self.send_and_receive(f"J,{mode},{width},{height},{zoom}")
        fields = self.send_and_receive("I").split(",")
        mode, width, height, zoom, size = [int(v) for v in fields[1:6]]
        self.io.write(struct.pack(">bb", -ord("I"), 0))
        return width, height, self.io.read_exactly(size + 3)


def test_pyepuck_session(serve):
    emulator, port = serve(flavour="epuck1-nofloor")       # pyePuck reads -M as 6 bytes
    client = PyEpuckClient(port)
    try:
        assert client.send_and_receive("v").startswith("v,Version 1.2.2 August 2008 GCtronic")
        assert client.send_and_receive("c") == "c,3"
        client.set_motors_speed(150, 150)
        client.set_led(2, 1)
        for sensor in ("a", "n", "m", "q", "o", "u", "e"):
            values = client.read(sensor)
            assert len(values) == struct.calcsize(client.BINARY[sensor][2]) // 2
        assert client.read("e") == (150, 150)
        assert client.read("m") == (0, 0, 0)
        assert emulator.world.firmwares[0].ring_leds[2] == 1
        width, height, image = client.camera(0, 40, 40, 4)
        assert (width, height) == (40, 40) and len(image) == 1603 and image[:3] == bytes((0, 40, 40))
        assert np.frombuffer(image[3:], np.uint8).std() > 0
        assert client.send_and_receive("s") == "s"
    finally:
        client.io.close()
