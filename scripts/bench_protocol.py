"""Speed of the E-puck protocol stack.

1. In-process ``emu://`` robots on the virtual clock: 4 robots, each round sends every robot
   set-speed + read-steps as one binary sequence (2 protocol commands), through the EPuck
   driver, through the Fleet, and as two separate messages. Target: >= 100 000 commands per
   CPU second through EPuck, so the protocol never limits the emulation.
2. The cost of a closed-loop-sized run: 4 robots x 30 Hz x 60 s of Fleet rounds.
3. Round-trip time of one set-speed + read-steps through a real pseudo-terminal in real
   time (emulator thread, zero link latency, so it is transport + 115200-baud pacing), and
   with the default Bluetooth-like latency.
4. A connect storm: while one client holds a TCP robot, 100 clients connect at once; time
   until the last has its answer (the refusal naming the holder). Target: < 1 s.

Prints median, min and max over repeats. Usage:  python scripts/bench_protocol.py [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import numpy as np

from testbed.clock import VirtualClock
from testbed.robots.driver import EPuck
from testbed.robots.emulation import make_emulated_fleet, release_ports
from testbed.robots.fleet import Fleet
from testbed.robots.link import LinkSettings
from testbed.robots.server import RealTimeEmulator, default_poses

N_ROBOTS = 4


def summary(values, unit, fmt="{:,.0f}"):
    return (f"median {fmt.format(statistics.median(values))} {unit}, "
            f"min {fmt.format(min(values))}, max {fmt.format(max(values))} (n={len(values)})")


def emulated_robots(clock):
    world, urls = make_emulated_fleet(N_ROBOTS, default_poses(N_ROBOTS), clock,
                                      LinkSettings(latency=0.008, jitter=0.002), "epuck1", seed=1)
    return world, urls


def _rates(commands, t0, c0, urls):
    """(commands per wall second, commands per CPU second of this process)."""
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    release_ports(urls)
    return commands / wall, commands / cpu


def _bench_exchange(rounds: int, exchange) -> tuple[float, float]:
    """Rates of ``exchange(robot, speed)`` (one set-speed and one read-steps) over every robot."""
    clock = VirtualClock()
    world, urls = emulated_robots(clock)
    robots = [EPuck(u, clock=clock) for u in urls]
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(rounds):
        speed = 100 + (k % 200)
        for robot in robots:
            exchange(robot, speed)
    return _rates(2 * N_ROBOTS * rounds, t0, c0, urls)


def bench_driver(rounds: int) -> tuple[float, float]:
    """Set-speed and read-steps in one binary sequence."""
    return _bench_exchange(rounds, lambda robot, speed: robot.set_speeds_and_read_steps(speed, -speed))


def bench_separate(rounds: int) -> tuple[float, float]:
    """Set-speed and read-steps as two messages."""
    def exchange(robot, speed):
        robot.set_speeds(speed, -speed)
        robot.read_steps()
    return _bench_exchange(rounds, exchange)


def bench_fleet(rounds: int) -> float:
    clock = VirtualClock()
    world, urls = emulated_robots(clock)
    fleet = Fleet.connect(urls, clock)
    speeds = np.full((N_ROBOTS, 2), 300.0)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(rounds):
        speeds[:, 0] = 100 + (k % 200)   # turning on the spot: no walls in the way
        speeds[:, 1] = -speeds[:, 0]
        fleet.command(speeds)
    return _rates(2 * N_ROBOTS * rounds, t0, c0, urls)


def bench_closed_loop_sized(read_back: bool) -> tuple[float, float]:
    """4 robots x 30 Hz x 60 s of ticks: wall seconds, and virtual seconds covered.

    Each tick advances the World to the tick, reads the true poses and sends every robot its
    speeds, one after another. Send-only keeps 30 Hz (6 bytes per robot); with read-back each
    robot's round trip (about 17 ms with the default link) makes a round of 4 longer than a
    tick, so the run covers more virtual time.
    """
    clock = VirtualClock()
    world, urls = emulated_robots(clock)
    fleet = Fleet.connect(urls, clock)
    speeds = np.array([[200.0, -200.0]] * N_ROBOTS)
    t_start = clock.now()
    t0 = time.perf_counter()
    for k in range(30 * 60):
        clock.sleep_until(t_start + k / 30)
        world.advance_to(clock.now())
        world.poses()
        speeds[:, 0] = 100 + (k % 200)
        speeds[:, 1] = -speeds[:, 0]
        if read_back:
            fleet.command(speeds)
        else:
            fleet.set_speeds(speeds)
    elapsed = time.perf_counter() - t0
    release_ports(urls)
    return elapsed, clock.now() - t_start


def bench_pty(commands: int, link: LinkSettings) -> list[float]:
    emulator = RealTimeEmulator(1, "pty", link=link)
    (path,) = emulator.open()
    thread = threading.Thread(target=emulator.run, daemon=True)
    thread.start()
    rtts = []
    try:
        with EPuck(path, quiet_time=0.05, timeout=1.0) as robot:
            for k in range(commands):
                t0 = time.perf_counter()
                robot.set_speeds_and_read_steps(100, 100)
                rtts.append(time.perf_counter() - t0)
    finally:
        emulator.stop()
        thread.join(5)
        emulator.close()
    return rtts


def bench_connect_storm(clients: int = 100) -> float:
    """Seconds from the first of ``clients`` connections until the last has been refused."""
    import select
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    emulator = RealTimeEmulator(1, "tcp", port=port, link=LinkSettings(latency=0.001, jitter=0.0))
    emulator.open()
    thread = threading.Thread(target=emulator.run, daemon=True)
    thread.start()
    try:
        holder = socket.create_connection(("127.0.0.1", port), timeout=5)
        time.sleep(0.05)
        t0 = time.perf_counter()
        storm = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(clients)]
        pending = set(storm)
        while pending:
            ready, _, _ = select.select(list(pending), [], [], 5)
            if not ready:
                raise RuntimeError(f"{len(pending)} of {clients} clients got no answer within 5 s")
            for sock in ready:
                if not sock.recv(4096):
                    pending.discard(sock)
        elapsed = time.perf_counter() - t0
        for sock in storm + [holder]:
            sock.close()
        return elapsed
    finally:
        emulator.stop()
        thread.join(5)
        emulator.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    repeats = 3 if args.quick else args.repeats
    rounds = 2000 if args.quick else 5000

    print(f"in-process emu:// on the virtual clock, {N_ROBOTS} robots, {rounds} rounds per repeat "
          "(2 commands per robot per round)")
    # interleave the variants so that machine noise hits them alike
    driver, fleet, separate = [], [], []
    for _ in range(repeats):
        driver.append(bench_driver(rounds))
        fleet.append(bench_fleet(rounds))
        separate.append(bench_separate(rounds))
    for label, values in (("EPuck.set_speeds_and_read_steps ", driver), ("Fleet.command                   ", fleet),
                          ("set_speeds + read_steps (2 msgs)", separate)):
        print(f"  {label}  wall: {summary([v[0] for v in values], 'commands/s')}")
        print(f"  {' ' * len(label)}  CPU:  {summary([v[1] for v in values], 'commands/s')}")
    ratio = [f[1] / d[1] for f, d in zip(fleet, driver)]
    print(f"  Fleet / driver, CPU, same run      {summary(ratio, '', '{:.2f}')}")
    print("  (CPU: commands per second of this process's CPU time; wall time also counts other "
          "load on the machine)")

    print("closed-loop-sized run, 4 robots x 30 Hz x 60 s of ticks (World.poses + Fleet each tick)")
    for read_back, label in ((False, "Fleet.set_speeds (send only)   "), (True, "Fleet.command (send and read)  ")):
        runs = [bench_closed_loop_sized(read_back) for _ in range(max(1, repeats // 2))]
        print(f"  {label} wall time {summary([r[0] for r in runs], 's', '{:.3f}')}, "
              f"covering {runs[0][1]:.1f} virtual s")

    n = 100 if args.quick else 300
    for label, link in (("zero link latency", LinkSettings(latency=0.0, jitter=0.0)),
                        ("default link 8 ms +- 2 ms", LinkSettings())):
        rtts = [1e3 * r for r in bench_pty(n, link)]
        print(f"pty round trip, set-speed + read-steps, {label} (expected pacing alone "
              f"{11 * 10 / 115200 * 1e3:.2f} ms)")
        print(f"  {summary(rtts, 'ms', '{:.3f}')}")

    storms = [bench_connect_storm() for _ in range(repeats)]
    print("connect storm, 100 clients while one holds the robot: every one refused within "
          f"{summary(storms, 's', '{:.3f}')} (target < 1 s)")


if __name__ == "__main__":
    main()
