"""The driver against the real-time emulator: a real pseudo-terminal, TCP, the Wi-Fi framing, the CLI."""

import re
import socket
import subprocess
import sys
import time

import pytest

from testbed.cli import main
from testbed.robots import codec
from testbed.robots.driver import EPuck
from testbed.robots.link import LinkSettings

FAST = LinkSettings(latency=0.001, jitter=0.0)


def wait_for(condition, timeout=5.0):
    """Poll ``condition`` (the emulator runs in another thread) until true or ``timeout``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def free_port(count=1):
    """A loopback port P with P .. P+count-1 all free just now (robot i listens on P+i)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + count > 65535:
            continue
        held = []
        try:
            for port in range(base, base + count):
                probe = socket.socket()
                held.append(probe)
                probe.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            for probe in held:
                probe.close()
        return base
    raise RuntimeError("no block of free loopback ports")


@pytest.fixture
def serve(emulators_in_threads):
    """``serve(n, transport, **options)`` -> (emulator, endpoints) on the fast test link."""

    def start(n, transport, **kw):
        return emulators_in_threads(n, transport, link=FAST, **kw)

    return start


@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_driver_over_real_transport(serve, transport):
    kw = {"port": free_port(2)} if transport == "tcp" else {}
    emulator, endpoints = serve(2, transport, **kw)
    assert len(endpoints) == 2
    if transport == "pty":
        assert endpoints[0].startswith("/dev/")
    else:
        assert endpoints[1] == f"socket://127.0.0.1:{kw['port'] + 1}"
    with EPuck(endpoints[1], quiet_time=0.05, timeout=0.5) as robot:
        assert robot.flavour == "epuck1"
        robot.set_step_counters(0, 0)
        t0 = time.monotonic()
        start = robot.set_speeds_and_read_steps(500, 500)
        time.sleep(0.3)
        end = robot.read_steps()
        elapsed = time.monotonic() - t0
        assert 0.9 * 500 * 0.3 < end[0] - start[0] < 500 * elapsed + 5   # steps follow wall time
        assert robot.ascii("E") == ["e,500,500"]
    assert wait_for(lambda: tuple(emulator.world.wheel_rates(emulator.clock.now())[1]) == (0, 0))  # stopped on exit


def test_wifi_framing_over_tcp(serve):
    port = free_port()
    emulator, endpoints = serve(1, "wifi", port=port, flavour="epuck2")
    assert endpoints == [f"tcp://127.0.0.1:{port}"]
    with socket.create_connection(("127.0.0.1", port), timeout=2) as sock:
        sock.sendall(codec.wifi_packet(codec.Actuators(left=300, right=-300), image=False, sensors=True))
        data = b""
        while len(data) < 1 + codec.WIFI_SENSOR_SIZE:
            data += sock.recv(4096)
        assert data[0] == codec.WIFI_SENSORS_REPLY
        sensors = codec.Sensors.decode(data[1:1 + codec.WIFI_SENSOR_SIZE])
        assert sensors.selector == 3 and len(sensors.proximity) == 8
        sock.sendall(codec.wifi_packet(codec.Actuators(), image=False, sensors=False))
        assert sock.recv(1) == bytes([codec.WIFI_EMPTY_REPLY])
        sock.sendall(codec.wifi_packet(codec.Actuators(), image=True, sensors=False))
        image = b""
        while len(image) < 1 + codec.WIFI_IMAGE_SIZE:
            image += sock.recv(65536)
        assert image[0] == codec.WIFI_IMAGE_REPLY and len(image) == 1 + codec.WIFI_IMAGE_SIZE
    assert emulator.world.firmwares[0].speed_left == 0


def test_emulator_command_prints_paths_serves_and_ends_cleanly_on_sigterm():
    proc = subprocess.Popen([sys.executable, "-m", "testbed", "emulator", "--robots", "2", "--pty",
                             "--latency", "0.001", "--jitter", "0"],
                            stdout=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        second = proc.stdout.readline()
        assert first.startswith("robot 1: /dev/") and second.startswith("robot 2: /dev/")  # numbered 1..N
        path = second.split(": ", 1)[1].strip()
        with EPuck(path, quiet_time=0.05) as robot:
            assert robot.version.startswith("Version 1.2.2")
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0                          # SIGTERM ends it as Ctrl-C does
    assert re.search(r"robot 2: [1-9]\d* bytes received", out)


@pytest.mark.parametrize("url, advice", [
    ("/dev/rfcomm7", "sudo rfcomm bind 7 <MAC> 1"),
    ("/dev/pts/90", "testbed emulator --pty"),
    ("/tmp", "not a serial port"),
    ("bogus://x", "socket://HOST:PORT or 'emulated'"),
    ("emu://elsewhere", "testbed emulator --pty"),
])
def test_drive_open_errors_are_one_line_saying_what_to_do(capsys, url, advice):
    assert main(["drive", url, "--timeout", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and url in err and advice in err


def test_drive_refused_tcp_says_to_start_the_emulator(capsys):
    url = f"socket://127.0.0.1:{free_port()}"
    assert main(["drive", url, "--timeout", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "testbed emulator --tcp" in err


def test_cli_errors_are_clear(capsys):
    assert main(["emulator", "--tcp", "10.1.2.3:5000"]) == 2
    assert "--allow-remote" in capsys.readouterr().err
    assert main(["emulator", "--tcp", "nonsense"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err
    assert main(["emulator", "--wifi", "--flavour", "epuck1"]) == 2
    assert "e-puck2" in capsys.readouterr().err
    assert main(["drive", "emulated", "--speed", "fast"]) == 2
    assert "L,R" in capsys.readouterr().err


def test_drive_command_on_an_emulated_robot(capsys):
    assert main(["drive", "emulated", "--speed", "500,-500", "--duration", "2"]) == 0
    out = capsys.readouterr().out
    assert "Version 1.2.2" in out and "stopped" in out
    moved = re.search(r"moved (-?\d+), (-?\d+) steps", out)
    assert abs(int(moved.group(1)) - 1000) < 10 and abs(int(moved.group(2)) + 1000) < 10


def test_ports_command_marks_epucks_and_hides_bare_ports(capsys, monkeypatch):
    from types import SimpleNamespace

    from serial.tools import list_ports

    fake = [SimpleNamespace(device="/dev/ttyS0", description="n/a", hwid="n/a"),
            SimpleNamespace(device="/dev/rfcomm0", description="n/a", hwid="n/a"),
            SimpleNamespace(device="/dev/ttyUSB0", description="FT232R USB UART", hwid="USB VID:PID=0403:6001")]
    monkeypatch.setattr(list_ports, "comports", lambda include_links=False: fake)
    assert main(["ports"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split("\t")[0] for line in lines] == ["/dev/rfcomm0", "/dev/ttyUSB0"]
    assert "possibly an E-puck" in lines[0] and "E-puck" not in lines[1]
    assert main(["ports", "--all"]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 3
    monkeypatch.setattr(list_ports, "comports", lambda include_links=False: [])
    assert main(["ports"]) == 0
    assert "rfcomm bind" in capsys.readouterr().out


def test_wifi_client_drives_an_emulated_epuck2(serve):
    from testbed.robots.wifi import WifiClient

    port = free_port()
    emulator, _ = serve(1, "wifi", port=port, flavour="epuck2")
    with WifiClient("127.0.0.1", port) as client:
        _, first = client.exchange(codec.Actuators(left=500, right=500))
        time.sleep(0.3)
        image, later = client.exchange(codec.Actuators(left=0, right=0), image=True)
        assert len(image) == codec.WIFI_IMAGE_SIZE
        assert later.steps[0] - first.steps[0] > 100      # ~150 steps in 0.3 s
        assert client.exchange(codec.Actuators(), sensors=False) == (None, None)


def test_wifi_one_loopback_address_per_robot(serve):
    from testbed.robots.wifi import WifiClient

    port = free_port()
    emulator, endpoints = serve(2, "wifi", port=port, per_address=True, flavour="epuck2")
    assert endpoints == [f"tcp://127.0.0.1:{port}", f"tcp://127.0.0.2:{port}"]
    with WifiClient("127.0.0.2", port) as client:
        client.exchange(codec.Actuators(left=-250, right=250), sensors=False)
    assert wait_for(lambda: emulator.world.firmwares[1].speed_left == -250)
    assert emulator.world.firmwares[0].speed_left == 0


def test_emulator_on_a_busy_port_says_what_to_do(capsys):
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen(1)
        port = holder.getsockname()[1]
        assert main(["emulator", "--tcp", f"127.0.0.1:{port}", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"127.0.0.1:{port}" in err and "pass another PORT" in err
