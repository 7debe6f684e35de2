"""The e-puck2 Wi-Fi framing (TCP, port 1000 on the robot) in front of an emulated e-puck2.

The host sends 21-byte packets: ``0x80``, a request byte (bit0 image, bit1 sensors) and the
19-byte actuator block of the 0xF7 command. The robot answers ``0x01`` + a 160x120 RGB565
image (38400 bytes) if asked, ``0x02`` + 104 sensor bytes (the 103-byte block with the button
at [102] and a spare byte at [103]) if asked, or ``0x03`` when nothing was requested.
"""

from __future__ import annotations

from testbed.robots import codec

#: Mid-grey RGB565 (0x8410), little-endian, for the emulated camera image.
GREY_IMAGE = b"\x10\x84" * (codec.WIFI_IMAGE_SIZE // 2)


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

    def _packet(self, packet: bytes, t: float) -> list[bytes]:
        request = packet[1]
        self.firmware.apply_actuators(codec.Actuators.decode(packet[2:]), t)
        out = []
        if request & 1:
            out.append(bytes((codec.WIFI_IMAGE_REPLY,)) + GREY_IMAGE)
        if request & 2:
            block = self.firmware.sensor_block(t)
            out.append(bytes((codec.WIFI_SENSORS_REPLY,)) + block[:102] + bytes((self.button & 0xFF, 0)))
        if not request & 3:
            out.append(bytes((codec.WIFI_EMPTY_REPLY,)))
        return out
