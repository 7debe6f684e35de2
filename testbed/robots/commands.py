"""Sub-commands ``testbed emulator``, ``testbed ports`` and ``testbed drive``.

Imports of the robot stack happen inside the handlers so that ``testbed --help`` stays fast.
"""

from __future__ import annotations

import argparse
import math

from testbed.errors import ConfigurationError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "emulator",
        help="run emulated E-pucks in real time on pseudo-terminals or TCP ports",
        description=(
            "Run N emulated E-pucks in real time. Each speaks the robot's serial protocol byte "
            "for byte, with Bluetooth-like latency and 115200-baud pacing, and moves in a shared "
            "1 m x 1 m arena. Connect a driver to the printed device path or URL exactly as to "
            "/dev/rfcommN. Serves on loopback only unless --allow-remote."
        ),
        epilog=(
            "examples:\n"
            "  testbed emulator --robots 4 --pty              # robot k (1..4): /dev/pts/N\n"
            "  testbed emulator --robots 4 --tcp 127.0.0.1:5000  # robot k: socket://127.0.0.1:5000+k-1\n"
            "  testbed emulator --robots 2 --wifi 127.0.0.1:11000  # e-puck2 Wi-Fi, ports 11000, 11001\n"
            "then, in another terminal or program:\n"
            "  testbed drive /dev/pts/N --speed 300,300       # or EPuck('/dev/pts/N') in Python\n"
            "Ctrl-C (or SIGTERM) stops the emulator and prints the bytes each robot exchanged."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="one pseudo-terminal per robot (prints its path)")
    where.add_argument("--tcp", metavar="HOST:PORT", help="robot k (1..N) on TCP port PORT+k-1 (pyserial socket://)")
    where.add_argument("--wifi", metavar="HOST:PORT", nargs="?", const="127.0.0.1:1000",
                       help="e-puck2 Wi-Fi framing over TCP (default 127.0.0.1:1000: robot k on "
                            "address 127.0.0.k, port 1000; with another port, robot k on PORT+k-1)")
    p.add_argument("--robots", type=int, default=1, metavar="N", help="number of robots (default 1)")
    p.add_argument("--flavour", default=None, metavar="NAME[,NAME...]",
                   help="firmware: epuck1 (GCtronic 1.2.2 with floor sensors, default), epuck1-nofloor, "
                        "epuck1-webots (the Webots remote-control banner) or epuck2 (2.0; implied by "
                        "--wifi); a comma-separated list gives one per robot")
    p.add_argument("--latency", type=float, default=0.008, metavar="S",
                   help="mean one-way link latency in seconds (default 0.008)")
    p.add_argument("--jitter", type=float, default=0.002, metavar="S",
                   help="standard deviation of the latency in seconds (default 0.002)")
    p.add_argument("--seed", type=int, default=0, help="seed of latency jitter (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a non-loopback listening address (exposes the robots on the network)")
    p.add_argument("--allow-takeover", action="store_true",
                   help="a new TCP client takes a robot from the one holding it (default: refused "
                        "with a message naming the holder, as an open rfcomm port)")
    p.set_defaults(func=_emulator)

    p = subparsers.add_parser(
        "ports",
        help="list serial ports (Bluetooth rfcomm included) where robots may be",
        description="List the serial ports of this computer, Bluetooth RFCOMM ports included, "
                    "and mark the ones that look like E-pucks (rfcomm, e-puck in the name).",
        epilog="A robot that is paired but not listed needs binding first (Linux: "
               "sudo rfcomm bind 0 <MAC> 1 gives /dev/rfcomm0; macOS: /dev/cu.e-puck2_NNNNN-UART "
               "appears after pairing; Windows: the outgoing COM port of the pairing).",
    )
    p.add_argument("--all", action="store_true", help="also list ports without a known device behind them")
    p.set_defaults(func=_ports)

    p = subparsers.add_parser(
        "drive",
        help="smoke-test one robot: version, step counters, drive, stop",
        description=(
            "Connect to one robot, print its firmware version and step counters, drive the "
            "wheels at the given speeds for a while, print the counters again and stop. "
            "URL is a port (/dev/rfcomm0, COM5, /dev/cu.e-puck2_04214-UART), a pyserial URL "
            "(socket://127.0.0.1:5000 from `testbed emulator --tcp`) or 'emulated' for a robot "
            "emulated inside this command on a virtual clock."
        ),
        epilog=(
            "examples:\n"
            "  testbed drive /dev/rfcomm0 --speed 300,300 --duration 2\n"
            "  testbed drive socket://127.0.0.1:5000          # a robot of `testbed emulator --tcp`\n"
            "  testbed drive emulated --speed 500,-500        # no hardware needed\n"
            "The robot is stopped at the end, on errors and on Ctrl-C."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("url", help="the robot's port or URL")
    p.add_argument("--speed", default="200,200", metavar="L,R",
                   help="wheel speeds in steps/s (1000 steps/s ~ 12.9 cm/s; default 200,200)")
    p.add_argument("--duration", type=float, default=1.0, metavar="S", help="seconds to drive (default 1)")
    p.add_argument("--timeout", type=float, default=1.0, metavar="S", help="reply time-out in seconds (default 1)")
    p.set_defaults(func=_drive)


def parse_flavours(text: str | None, n_robots: int) -> list[str]:
    """``--flavour``: one firmware name for every robot, or a comma-separated name per robot."""
    from testbed.robots.firmware import flavour_by_name

    names = [flavour_by_name(name.strip()).name for name in (text or "epuck1").split(",")]
    if len(names) == 1:
        return names * n_robots
    if len(names) != n_robots:
        raise ConfigurationError(f"--flavour: give one name for all robots or exactly {n_robots} "
                                 f"(one per robot), got {len(names)}")
    return names
#: Longest ``testbed drive`` run (s): a smoke test, not a way to leave a robot driving.
MAX_DRIVE = 600.0


def parse_host_port(text: str, option: str) -> tuple[str, int]:
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigurationError(f"{option} expects HOST:PORT such as 127.0.0.1:5000, got {text!r}")
    return host, int(port)


def parse_speeds(text: str) -> tuple[int, int]:
    try:
        left, right = (int(v) for v in str(text).split(","))
    except ValueError:
        raise ConfigurationError(f"--speed expects two integers L,R in steps/s such as 300,300, got {text!r}") from None
    return left, right


def _emulator(args) -> int:
    from testbed.robots.link import LinkSettings
    from testbed.robots.server import RealTimeEmulator

    if args.robots < 1:
        raise ConfigurationError(f"--robots must be at least 1, got {args.robots}")
    if args.duration is not None and not 0 < args.duration < math.inf:
        raise ConfigurationError(f"--duration must be a positive, finite number of seconds, got {args.duration}; "
                                 "leave it out to run until Ctrl-C")
    link = LinkSettings(latency=args.latency, jitter=args.jitter)
    options = dict(link=link, seed=args.seed, allow_remote=args.allow_remote,
                   allow_takeover=args.allow_takeover)
    flavour = parse_flavours(args.flavour, args.robots)
    if args.pty:
        emulator = RealTimeEmulator(args.robots, "pty", flavour=flavour, **options)
    elif args.tcp:
        host, port = parse_host_port(args.tcp, "--tcp")
        if port + args.robots - 1 > 65535:
            raise ConfigurationError(f"--tcp {args.tcp}: robot k listens on PORT+k-1, so {args.robots} robots need "
                                     f"ports up to {port + args.robots - 1}, above 65535; give a lower PORT")
        emulator = RealTimeEmulator(args.robots, "tcp", host=host, port=port, flavour=flavour, **options)
    else:
        if args.flavour is not None and set(flavour) != {"epuck2"}:
            raise ConfigurationError("--wifi serves the e-puck2 Wi-Fi framing; drop --flavour or give epuck2")
        host, port = parse_host_port(args.wifi, "--wifi")
        emulator = RealTimeEmulator(args.robots, "wifi", host=host, port=port, flavour="epuck2",
                                    per_address=(port == 1000), **options)
    import signal

    # SIGTERM (a service manager, a test harness, `kill`) ends the run as Ctrl-C does: cleanly,
    # with the summary, instead of killing the process with the ports still open.
    signal.signal(signal.SIGTERM, lambda *_: emulator.stop())
    with emulator:
        for i, endpoint in enumerate(robot.endpoint for robot in emulator.robots):
            print(f"robot {i + 1}: {endpoint}", flush=True)  # robots are numbered 1..N everywhere
        print("emulated robots running in real time; Ctrl-C to stop", flush=True)
        try:
            emulator.run(args.duration)
        except KeyboardInterrupt:
            pass
        for robot in emulator.robots:
            refused = f", {robot.refused} connections refused" if robot.refused else ""
            print(f"robot {robot.index + 1}: {robot.bytes_in} bytes received, {robot.bytes_out} bytes sent{refused}")
    return 0


def _ports(args) -> int:
    from serial.tools import list_ports

    ports = sorted(list_ports.comports(include_links=True), key=lambda p: p.device)
    shown = 0
    for port in ports:
        description = port.description or ""
        likely = ("rfcomm" in port.device or "e-puck" in port.device.lower()
                  or "e-puck" in description.lower())
        if not args.all and description in ("", "n/a") and not likely:
            continue
        mark = "  <- Bluetooth serial: possibly an E-puck" if likely else ""
        print(f"{port.device}\t{description}\t{port.hwid}{mark}")
        shown += 1
    if not shown:
        print("no serial ports found. A paired E-puck appears after `sudo rfcomm bind 0 <MAC> 1` "
              "(Linux) as /dev/rfcomm0; on macOS as /dev/cu.e-puck2_NNNNN-UART; on Windows as COMn."
              + ("" if args.all else " (--all lists ports without a device description too)"))
    return 0


def _drive(args) -> int:
    from testbed.robots.driver import EPuck

    left, right = parse_speeds(args.speed)
    if not 0 < args.duration <= MAX_DRIVE:
        raise ConfigurationError(f"--duration must be a number of seconds in (0, {MAX_DRIVE:g}], got {args.duration}; "
                                 "a smoke test needs a second or two")
    if not 0 < args.timeout <= 60:
        raise ConfigurationError(f"--timeout must be seconds in (0, 60], got {args.timeout}")
    if args.url == "emulated":
        from testbed.clock import VirtualClock
        from testbed.robots.emulation import make_emulated_fleet

        clock = VirtualClock()
        _, (url,) = make_emulated_fleet(1, [[0.0, 0.0, 0.0]], clock)
    else:
        from testbed.clock import WallClock

        clock, url = WallClock(), args.url
    with EPuck(url, clock=clock, timeout=args.timeout) as robot:
        print(f"{url}: {robot.version} ({robot.hardware}), flavour {robot.flavour}")
        if max(abs(left), abs(right)) > robot.max_speed:
            print(f"note: the firmware clamps speeds to +-{robot.max_speed} steps/s")
        before = robot.read_steps()
        print(f"step counters before: left {before[0]}, right {before[1]}")
        robot.set_speeds(left, right)
        clock.sleep(args.duration)
        after = robot.set_speeds_and_read_steps(0, 0)
        robot.stop()
        dl, dr = after[0] - before[0], after[1] - before[1]
        print(f"step counters after:  left {after[0]}, right {after[1]} "
              f"(moved {dl}, {dr} steps in {args.duration:g} s: {dl / args.duration:.0f}, "
              f"{dr / args.duration:.0f} steps/s)")
        print("stopped")
    return 0


