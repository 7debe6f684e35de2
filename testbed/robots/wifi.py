"""The e-puck2 Wi-Fi framing (TCP, port 1000 on the robot) in front of an emulated e-puck2.

The host sends 21-byte packets: ``0x80``, a request byte (bit0 image, bit1 sensors) and the
19-byte actuator block of the 0xF7 command. The robot answers ``0x01`` + a 160x120 RGB565
image (38400 bytes) if asked (rendered by :mod:`testbed.robots.onboard_camera` only then: the
selector-15 mode sets the camera to the whole 640 x 480 array sub-sampled by 4, RGB565, in
``src/main.c``, ``cam_advanced_config(FORMAT_COLOR, 0, 0, 640, 480, SUBSAMPLING_X4,
SUBSAMPLING_X4)``, the bytes in the camera's order, high byte first), ``0x02`` + 104 sensor bytes (the 103-byte block with the button
at [102] and a spare byte at [103]) if asked, or ``0x03`` when nothing was requested.
"""

from __future__ import annotations

from testbed.robots import codec

#: The Wi-Fi mode's camera window: width, height, sub-sampling, origin (array pixels).
WIFI_IMAGE_WIDTH, WIFI_IMAGE_HEIGHT, WIFI_IMAGE_ZOOM, WIFI_IMAGE_ORIGIN = 160, 120, 4, (0, 0)


class WifiFirmware:
    """Parses Wi-Fi packets for one e-puck2 :class:`~testbed.robots.firmware.EmulatedFirmware`."""

    def __init__(self, firmware, button: int = 0):
        if not firmware.flavour.epuck2_commands:
            raise ValueError("the Wi-Fi framing exists only on the e-puck2; use flavour 'epuck2'")
        self.firmware = firmware
        self.button = button
        self._buffer = bytearray()
        self.skipped_bytes = 0

    def feed(self, data: bytes, t: float) -> list[bytes]:
        """Bytes received at ``t`` -> the replies to every complete packet among them."""
        buf = self._buffer
        buf += data
        replies = []
        while True:
            start = buf.find(codec.WIFI_COMMAND)
            if start < 0:
                self.skipped_bytes += len(buf)
                buf.clear()
                break
            if start:
                self.skipped_bytes += start
                del buf[:start]
            if len(buf) < codec.WIFI_PACKET_SIZE:
                break
            packet = bytes(buf[:codec.WIFI_PACKET_SIZE])
            del buf[:codec.WIFI_PACKET_SIZE]
            replies.extend(self._packet(packet, t))
        return replies

    def image(self, t: float) -> bytes:
        """The 38400-byte RGB565 image the robot's camera takes at ``t`` (160 x 120)."""
        from testbed.robots import onboard_camera

        self.firmware.images_sent += 1
        x1, y1 = WIFI_IMAGE_ORIGIN
        return onboard_camera.image_bytes(
            self.firmware.world, self.firmware.robot, t, onboard_camera.RGB_565_MODE,
            WIFI_IMAGE_WIDTH, WIFI_IMAGE_HEIGHT, WIFI_IMAGE_ZOOM, x1, y1, size=codec.WIFI_IMAGE_SIZE)

    def _packet(self, packet: bytes, t: float) -> list[bytes]:
        request = packet[1]
        self.firmware.apply_actuators(codec.Actuators.decode(packet[2:]), t)
        out = []
        if request & 1:
            out.append(bytes((codec.WIFI_IMAGE_REPLY,)) + self.image(t))
        if request & 2:
            block = self.firmware.sensor_block(t)
            out.append(bytes((codec.WIFI_SENSORS_REPLY,)) + block[:102] + bytes((self.button & 0xFF, 0)))
        if not request & 3:
            out.append(bytes((codec.WIFI_EMPTY_REPLY,)))
        return out


class WifiClient:
    """Host side of the Wi-Fi framing: one TCP connection to an e-puck2 (port 1000).

    ``exchange(actuators, image=False, sensors=True)`` sends one packet and returns
    ``(image bytes or None, Sensors or None)``. Errors are ``TestbedError`` naming the address.
    """

    def __init__(self, host: str, port: int = codec.WIFI_DEFAULT_PORT, timeout: float = 1.0):
        import socket

        from testbed.errors import TestbedError

        self.address = f"{host}:{port}"
        self._error = TestbedError
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as error:
            raise TestbedError(f"e-puck2 at {self.address}: cannot connect ({error}); is it on, "
                               "selector 15, on this network?") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _read_exact(self, size: int) -> bytes:
        data = bytearray()
        while len(data) < size:
            try:
                chunk = self._sock.recv(size - len(data))
            except OSError as error:
                raise self._error(f"e-puck2 at {self.address}: {error} after {len(data)} of {size} bytes") from None
            if not chunk:
                raise self._error(f"e-puck2 at {self.address}: connection closed after {len(data)} of {size} bytes")
            data += chunk
        return bytes(data)

    def exchange(self, actuators: codec.Actuators, image: bool = False, sensors: bool = True):
        self._sock.sendall(codec.wifi_packet(actuators, image=image, sensors=sensors))
        got_image = got_sensors = None
        expected = int(image) + int(sensors) or 1
        for _ in range(expected):
            kind = self._read_exact(1)[0]
            if kind == codec.WIFI_IMAGE_REPLY:
                got_image = self._read_exact(codec.WIFI_IMAGE_SIZE)
            elif kind == codec.WIFI_SENSORS_REPLY:
                got_sensors = codec.Sensors.decode(self._read_exact(codec.WIFI_SENSOR_SIZE))
            elif kind != codec.WIFI_EMPTY_REPLY:
                raise self._error(f"e-puck2 at {self.address}: unexpected reply type 0x{kind:02X}")
        return got_image, got_sensors

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> "WifiClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
