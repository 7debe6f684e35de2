"""Emulated robots in real time on pseudo-terminals or TCP, for programs in other processes.

``testbed emulator`` runs this: each robot is an :class:`~testbed.robots.firmware.EmulatedFirmware`
behind a :class:`~testbed.robots.link.Link` on the wall clock, reachable as

- a pseudo-terminal (``--pty``): a device path such as ``/dev/pts/7``, opened like ``/dev/rfcomm0``;
- a TCP port (``--tcp``): ``socket://127.0.0.1:PORT`` for pyserial, one port per robot;
- the e-puck2 Wi-Fi framing (``--wifi``): TCP, one loopback address (port 1000 as on the robot)
  or one port per robot.

One thread, one ``select`` loop: bytes read from a client go onto the link at the time they
were read; the link's latency and byte pacing decide when the firmware sees them and when
the reply bytes are written back.
"""

from __future__ import annotations

import errno
import ipaddress
import math
import os
import selectors
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np

from testbed.clock import WallClock
from testbed.errors import ConfigurationError, TestbedError
from testbed.robots.firmware import flavour_by_name
from testbed.robots.emulation import make_emulated_fleet, release_ports
from testbed.robots.link import LinkSettings
from testbed.robots.wifi import WifiFirmware

TRANSPORTS = ("pty", "tcp", "wifi")


def default_poses(n_robots: int, radius: float = 0.3) -> np.ndarray:
    """(N, 3) poses on a circle of ``radius`` m around the arena centre, facing it."""
    angles = 2 * np.pi * np.arange(n_robots) / n_robots
    return np.column_stack([radius * np.cos(angles), radius * np.sin(angles), angles + np.pi])


def check_loopback(host: str, allow_remote: bool) -> bool:
    """Whether ``host`` is a loopback address; raises unless it is or ``allow_remote``."""
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback and not allow_remote:
        raise ConfigurationError(
            f"address {host} is not a loopback address; the emulator serves 127.0.0.1 only "
            "unless you pass --allow-remote"
        )
    return loopback


@dataclass
class _Robot:
    index: int
    link: object
    endpoint: str
    fd: int | None = None            # pty master
    slave_fd: int | None = None
    listener: socket.socket | None = None
    client: socket.socket | None = None
    wifi: WifiFirmware | None = None
    pending: list | None = None      # Wi-Fi replies: [time, bytes]
    peer: str = ""                   # who holds the robot (the client's address)
    since: float = 0.0               # wall time the client connected
    bytes_in: int = 0                # bytes received from clients / sent to them
    bytes_out: int = 0
    refused: int = 0                 # connections refused while another client held the robot


class RealTimeEmulator:
    """N emulated robots served in real time. Use :meth:`open`, then :meth:`run`, then :meth:`close`.

    transport: "pty", "tcp" or "wifi".
    host, port: where TCP/Wi-Fi listen; robot k (1..N, list index k - 1) gets ``port + k - 1``
        (or, with ``per_address=True``, address ``host + k - 1`` on ``port``: 127.0.0.k).
    link: :class:`LinkSettings` (or one per robot) for latency, jitter and pacing.
    """

    def __init__(self, n_robots: int, transport: str = "pty", *, host: str = "127.0.0.1",
                 port: int | None = None, per_address: bool = False, flavour: str = "epuck1",
                 link: LinkSettings | None = None, seed: int = 0, initial_poses=None,
                 allow_remote: bool = False, allow_takeover: bool = False):
        if transport not in TRANSPORTS:
            raise ConfigurationError(f"transport must be one of {', '.join(TRANSPORTS)}, got {transport!r}")
        names = [flavour] if isinstance(flavour, str) else list(flavour)
        if transport == "wifi" and any(flavour_by_name(name).name != "epuck2" for name in names):
            raise ConfigurationError("the Wi-Fi framing exists only on the e-puck2: use --flavour epuck2")
        if transport != "pty":
            if not check_loopback(host, allow_remote):
                print(f"warning: the emulated robots listen on {host}, reachable from the network: "
                      "anyone who can reach this computer can drive them", file=sys.stderr, flush=True)
        self.allow_takeover = bool(allow_takeover)
        self.transport = transport
        self.host = host
        self.port = port if port is not None else (1000 if transport == "wifi" else 5000)
        self.per_address = per_address
        self.clock = WallClock()
        poses = default_poses(n_robots) if initial_poses is None else initial_poses
        self.world, self._urls = make_emulated_fleet(
            n_robots, poses, self.clock, link, flavour, seed,
            boot_banner=transport != "wifi")
        self._selector = selectors.DefaultSelector()
        self.robots: list[_Robot] = []
        self._stop = False

    # -- setup -------------------------------------------------------------------------------

    def open(self) -> list[str]:
        """Create the endpoints; returns one per robot (a device path or a URL)."""
        try:
            for i, link in enumerate(self.world.links):
                if self.transport == "pty":
                    self.robots.append(self._open_pty(i, link))
                else:
                    self.robots.append(self._open_tcp(i, link))
        except BaseException:
            self.close()
            raise
        return [r.endpoint for r in self.robots]

    def _open_pty(self, i: int, link) -> _Robot:
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)           # no echo, no CR/LF translation: bytes as on a serial line
        os.set_blocking(master, False)
        robot = _Robot(i, link, os.ttyname(slave), fd=master, slave_fd=slave)
        self._selector.register(master, selectors.EVENT_READ, ("pty", robot))
        return robot

    def _open_tcp(self, i: int, link) -> _Robot:
        if self.per_address:
            host = str(ipaddress.ip_address(self.host) + i)
            port = self.port
        else:
            host, port = self.host, self.port + i
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((host, port))
        except OSError as error:
            listener.close()
            if error.errno == errno.EACCES:
                hint = " (ports below 1024 need root: pass another port, e.g. --wifi 127.0.0.1:11000)"
            elif error.errno == errno.EADDRINUSE:
                hint = ("; another program (an emulator already running?) holds it: stop it or "
                        "pass another PORT (robot k listens on PORT+k-1)")
            elif error.errno == errno.EADDRNOTAVAIL:
                hint = "; that address is not on this computer: use 127.0.0.1"
            else:
                hint = ""
            raise TestbedError(f"cannot listen on {host}:{port} for robot {i + 1}: {error.strerror}{hint}") from None
        # a deep backlog: a burst of connections is answered (or refused) at once instead of
        # waiting in the kernel for SYN retries
        listener.listen(128)
        listener.setblocking(False)
        scheme = "socket://" if self.transport == "tcp" else "tcp://"
        robot = _Robot(i, link, f"{scheme}{host}:{port}", listener=listener)
        if self.transport == "wifi":
            robot.wifi = WifiFirmware(link.firmware)
            robot.pending = []
        self._selector.register(listener, selectors.EVENT_READ, ("listen", robot))
        return robot

    # -- running -----------------------------------------------------------------------------

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from another thread or a signal handler)."""
        self._stop = True

    def run(self, duration: float | None = None) -> None:
        """Serve until :meth:`stop` or for ``duration`` seconds."""
        clock = self.clock
        end = math.inf if duration is None else clock.now() + duration
        world = self.world
        while not self._stop:
            now = clock.now()
            if now >= end:
                break
            world.process_events_until(now)
            wake = end
            for robot in self.robots:
                if robot.wifi is None:
                    data = robot.link.take_arrived(now)
                    if data:
                        self._send(robot, data)
                    wake = min(wake, robot.link.next_host_arrival(), robot.link.next_event_time())
                else:
                    while robot.pending and robot.pending[0][0] <= now:
                        self._send(robot, robot.pending.pop(0)[1])
                    if robot.pending:
                        wake = min(wake, robot.pending[0][0])
            timeout = min(max(wake - clock.now(), 0.0), 0.05)
            for key, _ in self._selector.select(timeout):
                kind, robot = key.data
                if kind == "listen":
                    self._accept(robot)
                else:
                    self._receive(robot, kind)

    def _accept(self, robot: _Robot) -> None:
        while True:
            try:
                client, address = robot.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            peer = f"{address[0]}:{address[1]}"
            if robot.client is not None and not self.allow_takeover:
                self._read_holder(robot)             # it may have gone, its EOF not yet read
            if robot.client is not None and not self.allow_takeover:
                # one client at a time, as an open rfcomm port: say who holds the robot
                held = time.monotonic() - robot.since
                message = (f"robot {robot.index + 1} is in use by {robot.peer} (connected {held:.0f} s ago); "
                           "close that client, or start the emulator with --allow-takeover\r\n")
                try:
                    client.setblocking(False)
                    client.send(message.encode())
                except OSError:
                    pass
                client.close()
                robot.refused += 1
                continue
            if robot.client is not None:        # --allow-takeover: the new client evicts the old
                self._drop_client(robot)
            client.settimeout(2.0)  # select says when to read; sends may wait for the reader
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            robot.client = client
            robot.peer = peer
            robot.since = time.monotonic()
            self._fresh_link(robot)
            self._selector.register(client, selectors.EVENT_READ, ("client", robot))

    def _read_holder(self, robot: _Robot) -> None:
        """Take in what the holding client has sent, to see whether it has closed."""
        import select

        while robot.client is not None:
            if not select.select([robot.client], [], [], 0)[0]:
                return
            try:
                data = robot.client.recv(65536)
            except (BlockingIOError, InterruptedError, TimeoutError):
                return
            except OSError:
                data = b""
            if not data:
                self._drop_client(robot)
                return
            robot.bytes_in += len(data)
            if robot.wifi is None:
                robot.link.host_write(data, self.clock.now())
            else:
                robot.wifi.feed(data, self.clock.now())

    def _fresh_link(self, robot: _Robot) -> None:
        """A new connection starts from a clean link, as a new Bluetooth connection does: bytes
        an earlier client sent that have not reached the robot, replies it has not read and a
        half-parsed command or Wi-Fi packet are dropped (the robot keeps its state: speeds,
        counters, LEDs, camera settings)."""
        now = self.clock.now()
        link = robot.link
        self.world.process_events_until(now)     # what has arrived by now was delivered
        link.reset(now)
        if robot.wifi is not None:
            robot.wifi = WifiFirmware(link.firmware, robot.wifi.button)
            robot.pending = []

    def _drop_client(self, robot: _Robot) -> None:
        try:
            self._selector.unregister(robot.client)
        except (KeyError, ValueError):
            pass
        robot.client.close()
        robot.client = None

    def _receive(self, robot: _Robot, kind: str) -> None:
        now = self.clock.now()
        try:
            data = os.read(robot.fd, 4096) if kind == "pty" else robot.client.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            if kind == "client":
                self._drop_client(robot)
            return
        robot.bytes_in += len(data)
        if robot.wifi is None:
            robot.link.host_write(data, now)
        else:
            latency = robot.link._latency()
            for reply in robot.wifi.feed(data, now + latency):
                robot.pending.append([now + 2 * latency, reply])

    def _send(self, robot: _Robot, data: bytes) -> None:
        try:
            if robot.fd is not None:
                robot.bytes_out += os.write(robot.fd, data)
            elif robot.client is not None:
                robot.client.sendall(data)
                robot.bytes_out += len(data)
        except (BlockingIOError, BrokenPipeError, ConnectionError, OSError):
            if robot.client is not None:
                self._drop_client(robot)

    def close(self) -> None:
        for robot in self.robots:
            for fd in (robot.fd, robot.slave_fd):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            if robot.client is not None:
                robot.client.close()
            if robot.listener is not None:
                robot.listener.close()
        self.robots = []
        self._selector.close()
        release_ports(self._urls)

    def __enter__(self) -> "RealTimeEmulator":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
