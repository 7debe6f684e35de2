"""Stress the run's safety: every signal at several moments on every clock, every link fault at
several rates. Prints two tables (Markdown) whose numbers go into docs/loop.md.

Signals: ``python -m testbed emulate`` is started in its own process group and sent SIGINT,
SIGINT to the whole group (a terminal's Ctrl-C), SIGTERM, SIGHUP or SIGKILL, before the run's
clock starts (while connecting) and at two moments into the run, on the virtual clock,
``--realtime`` (in-process ports) and ``--realtime --ports pty``. For each case:

* robots moving: robots whose wheels still turned after the final stop (the emulation's ground
  truth, from the report; the pty robot process reports its own); must be 0. "-" where the
  process was killed outright (the emulated robots die with it);
* rows lost: CSV rows missing against ``log.npz`` for catchable endings (must be 0); after
  SIGKILL on the wall clock, seconds of run time between the kill and the newest row on disk,
  less the time before the kill in which the loop made no row at all (behind the wall clock
  under load: shown apart as "+X s the loop had not made yet", from the age of the newest write,
  since the log writes every row it is given within 1.5 x FLUSH_WALL);
* processes left: processes of the run's group alive 5 s after it ended (must be 0);
* report: whether report.json says how the run ended ("terminated by SIGTERM at 2.1 s").

Faults: in-process emulation (virtual clock, ideal vision) of paper-static with each fault kind
at several rates; robots moving after the stop, commands lost, resynchronisations, the longest
time a robot did not obey outside mute/disconnect windows (the driver's recovery time), whether
the verdict names the fault, and whether the formation still settled. ``--baseline`` adds the
same runs with the driver's read-back switched off (how it was before).

    PYTHONPATH=$PWD python3 scripts/stress_safety.py            # everything (~6 min on 2 cores)
    PYTHONPATH=$PWD python3 scripts/stress_safety.py --quick    # fewer cases
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SIGNALS = {"SIGINT": (signal.SIGINT, False), "SIGINT to group": (signal.SIGINT, True),
           "SIGTERM": (signal.SIGTERM, False), "SIGHUP": (signal.SIGHUP, False),
           "SIGKILL": (signal.SIGKILL, False)}
MODES = {"virtual": [], "realtime": ["--realtime"], "pty": ["--realtime", "--ports", "pty"]}


def _group_alive(pgid: int) -> list[str]:
    out = subprocess.run(["pgrep", "-g", str(pgid)], capture_output=True, text=True).stdout.split()
    return out


def signal_case(mode: str, signame: str, moment: float | None, folder: Path) -> dict:
    """One run sent one signal ``moment`` s after its clock started (None: while it is still starting
    up, 1.2 s after launch: importing, compiling, connecting to the robots)."""
    number, to_group = SIGNALS[signame]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    duration = "3000" if mode == "virtual" else "60"
    args = [sys.executable, "-m", "testbed", "emulate", "paper-static", "--vision", "ideal", "--duration", duration,
            "--no-figures", "--out", str(folder), *MODES[mode]]
    process = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    events = folder / "events.csv"
    started = None
    launched = time.monotonic()
    deadline = launched + 90
    while time.monotonic() < deadline and process.poll() is None:
        if moment is None and time.monotonic() - launched > 1.2:
            break  # still starting up (pty: the robot process is being started and connected)
        if events.is_file() and "run_started" in events.read_text():
            started = time.monotonic()
            break
        time.sleep(0.01)
    if started is not None and moment is not None:
        time.sleep(moment)
    t_signal = time.monotonic()
    t_signal_wall = time.time()
    if to_group:
        os.killpg(process.pid, number)
    else:
        process.send_signal(number)
    try:
        _, err = process.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        _, err = process.communicate()
    # processes of the run (robot process, resource tracker) must go too
    left = _group_alive(process.pid)
    wait_until = time.monotonic() + 5.0
    while left and time.monotonic() < wait_until:
        time.sleep(0.1)
        left = _group_alive(process.pid)
    if left:
        os.killpg(process.pid, signal.SIGKILL)
    row = {"mode": mode, "signal": signame, "moment": "starting up" if moment is None else f"{moment:g} s",
           "exit": process.returncode, "processes_left": len(left), "traceback": b"Traceback" in err,
           "stderr": err.decode(errors="replace")[-3000:]}
    report_file = folder / "report.json"
    if report_file.is_file():
        report = json.loads(report_file.read_text())
        row["moving"] = report.get("robots_moving_after_stop", -1)
        row["ending"] = report.get("ending", "")
        row["report_names_ending"] = signame.split()[0] in report.get("ending", "") or (
            signame.startswith("SIGINT") and "Ctrl-C" in report.get("ending", ""))
    else:
        row["moving"] = None
        row["ending"] = "(no report)"
        row["report_names_ending"] = False
    row["rows_lost"] = rows_lost(folder, number, started, t_signal, mode, t_signal_wall)
    return row


def rows_lost(folder: Path, number: int, started, t_signal: float, mode: str, t_signal_wall: float):
    if not (folder / "truth.csv").is_file():
        return None
    from testbed.loop.runlog import read_log

    npz = folder / "log.npz"
    if npz.is_file():
        csv_counts = {name: len((folder / f"{name}.csv").read_text().splitlines()) - 1
                      for name in ("truth", "detections", "commands", "events")}
        with np.load(npz) as data:
            return sum(abs(len(data[name]) - csv_counts[name]) for name in csv_counts)
    if number == signal.SIGKILL and started is not None and mode != "virtual":
        from testbed.loop.runlog import FLUSH_WALL

        truth = read_log(folder).table("truth")
        newest = truth[-1, 0] if len(truth) else 0.0
        gap = max(0.0, (t_signal - started) - newest)  # run time at the kill (wall) - newest row on disk
        # The log's thread writes every row within 1.5 FLUSH_WALL of its making, stalled loop or
        # not: a newest write older than that means the loop made no row since, i.e. it was
        # behind the wall clock. Those rows were never made, not lost: say so.
        idle = (t_signal_wall - (folder / "truth.csv").stat().st_mtime) - 1.5 * FLUSH_WALL
        if idle > 0.05:
            return f"{max(0.0, gap - idle):.2f} s (+{idle:.2f} s the loop had not made yet)"
        return f"{gap:.2f} s"
    if number == signal.SIGKILL and started is not None:
        # the virtual clock runs ~50x real time: say how old (wall) the newest write was instead
        age = t_signal_wall - (folder / "truth.csv").stat().st_mtime
        return f"newest write {max(age, 0.0):.2f} s (wall) before"
    if number == signal.SIGKILL:
        return "n/a (before the run)"
    return "no log.npz"


def fault_case(kind: str, rate: float, read_back: bool = True, duration: float = 30.0) -> dict:
    import testbed.robots.driver as driver
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    if kind in ("loss", "corruption"):
        overrides = {f"link.{kind}": rate}
        windows = []
    elif kind in ("mute", "disconnect"):
        windows = [(5.0, 5.0 + rate)]
        overrides = {"link.faults": [{"kind": kind, "robot": 2, "start": 5.0, "end": 5.0 + rate}]}
    else:  # latency, jitter
        windows = []
        overrides = {"link.faults": [{"kind": kind, "robot": 0, "start": 5.0, "end": 8.0, "value": rate}]}
    s = load_scenario("paper-static").with_overrides({"duration": duration, "vision.mode": "ideal", **overrides})
    saved = driver.CONFIRM_INTERVAL
    driver.CONFIRM_INTERVAL = saved if read_back else None
    try:
        result = emulate(s, None, robots="emulated")
    finally:
        driver.CONFIRM_INTERVAL = saved
    r = result.report
    c = result.log
    robot, t_send, t_apply = (c.column("commands", k) for k in ("robot", "t_send", "t_apply"))
    worst = 0.0
    for i in range(1, s.n_robots + 1):
        mine = robot == i
        ts, ta = t_send[mine], t_apply[mine]
        lost_since = None
        for a, b in zip(ts, ta):
            if not np.isfinite(a):
                continue
            inside = any(w0 - 1.0 <= a <= w1 + 1.5 for w0, w1 in windows)
            if not np.isfinite(b):
                if lost_since is None and not inside:
                    lost_since = a
            elif lost_since is not None:
                worst = max(worst, b - lost_since)
                lost_since = None
        if lost_since is not None:
            worst = max(worst, ts[np.isfinite(ts)][-1] - lost_since)
    sent = sum(f["commands_sent"] for f in r["robot_faults"])
    lost = sum(f["commands_lost"] or 0 for f in r["robot_faults"])
    return {"kind": kind, "rate": rate, "read_back": read_back, "moving": r["robots_moving_after_stop"],
            "lost_pct": 100.0 * lost / max(sent, 1), "resyncs": sum(f["resyncs"] for f in r["robot_faults"]),
            "worst_recovery_s": worst, "reached": r["reached"],
            # the injected fault is listed, and so is every effect it had (lost commands, resyncs, ...)
            "named": bool(r["injected_faults"]) and (bool(r["faults"]) or (lost == 0 and not any(
                f["resyncs"] or f["unreachable"] for f in r["robot_faults"]))),
            "settle": r["settling_time_s"], "failed": r["failed"]}


def read_back_cost(duration: float = 20.0) -> dict:
    """Bytes on every link with and without the read-back (no faults)."""
    import testbed.robots.driver as driver
    from testbed.loop import fleet as loop_fleet
    from testbed.loop.scenario import load_scenario

    counts = {}
    original = loop_fleet.EmulatedRobots.close
    for read_back in (False, True):
        seen = {}

        def close(self, _seen=seen):
            _seen["to_robot"] = sum(link.bytes_to_robot for link in self.world.links)
            _seen["to_host"] = sum(link.bytes_to_host for link in self.world.links)
            original(self)

        loop_fleet.EmulatedRobots.close = close
        saved = driver.CONFIRM_INTERVAL
        driver.CONFIRM_INTERVAL = saved if read_back else None
        try:
            from testbed.loop.session import emulate

            s = load_scenario("paper-static").with_overrides({"duration": duration, "vision.mode": "ideal"})
            emulate(s, None, robots="emulated")
        finally:
            driver.CONFIRM_INTERVAL = saved
            loop_fleet.EmulatedRobots.close = original
        counts[read_back] = dict(seen)
    extra = (counts[True]["to_robot"] + counts[True]["to_host"]) - (counts[False]["to_robot"] + counts[False]["to_host"])
    capacity = 11520 * duration * 4 * 2  # 115200 baud, 10 bits a byte, both directions of 4 links
    commands = counts[False]["to_robot"]
    return {"extra_bytes": extra, "of_link_capacity_pct": 100.0 * extra / capacity,
            "of_command_bytes_pct": 100.0 * (counts[True]["to_robot"] - counts[False]["to_robot"]) / commands,
            "replies_per_s_per_robot": (counts[True]["to_host"] - counts[False]["to_host"]) / 4 / 4 / duration}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one moment per signal, fewer fault rates")
    parser.add_argument("--no-signals", action="store_true")
    parser.add_argument("--no-faults", action="store_true")
    parser.add_argument("--baseline", action="store_true", help="also run the faults without the read-back")
    parser.add_argument("--modes", default=",".join(MODES), help="clocks for the signal cases (default: all)")
    args = parser.parse_args()
    bad = 0
    if not args.no_signals:
        moments = [None, 0.3, 2.0] if not args.quick else [1.0]
        print("| clock | signal | when | exit | robots moving | rows lost | processes left | report says |")
        print("|---|---|---|---|---|---|---|---|")
        with tempfile.TemporaryDirectory() as tmp:
            k = 0
            for mode in args.modes.split(","):
                for signame in SIGNALS:
                    for moment in moments:
                        k += 1
                        row = signal_case(mode, signame, moment, Path(tmp) / f"case{k}")
                        moving = "-" if row["moving"] is None else row["moving"]
                        lost = "-" if row["rows_lost"] is None else row["rows_lost"]
                        print(f"| {mode} | {signame} | {row['moment']} | {row['exit']} | {moving} | {lost} | "
                              f"{row['processes_left']} | {row['ending']}"
                              + (" (TRACEBACK)" if row["traceback"] else "") + " |", flush=True)
                        if row["traceback"] or row["exit"] == -9 and signame != "SIGKILL":
                            print(row["stderr"], file=sys.stderr)
                        bad += int(row["processes_left"] > 0 or (row["moving"] or 0) > 0 or row["traceback"]
                                   or (isinstance(row["rows_lost"], int) and row["rows_lost"] > 0))
        print()
    if not args.no_faults:
        cases = [("loss", r) for r in ((0.001, 0.003, 0.01, 0.03) if not args.quick else (0.01,))]
        cases += [("corruption", r) for r in ((0.001, 0.01, 0.03) if not args.quick else (0.01,))]
        cases += [("mute", 3.0), ("disconnect", 3.0), ("latency", 0.1), ("latency", 0.3), ("jitter", 0.02)]
        print("| fault | rate / size | read-back | robots moving | commands lost | resyncs | longest not obeying "
              "(s) | report names it | formation settled |")
        print("|---|---|---|---|---|---|---|---|---|")
        for kind, rate in cases:
            for read_back in ((True, False) if args.baseline and kind in ("loss", "corruption") else (True,)):
                row = fault_case(kind, rate, read_back)
                unit = {"loss": "/byte", "corruption": "/byte", "mute": " s", "disconnect": " s"}.get(kind, " s extra")
                print(f"| {kind} | {rate:g}{unit} | {'on' if read_back else 'off'} | {row['moving']} | "
                      f"{row['lost_pct']:.1f} % | {row['resyncs']} | {row['worst_recovery_s']:.2f} | "
                      f"{'yes' if row['named'] else 'no'} | "
                      + (f"{row['settle']:.1f} s" if row["reached"] else "no") + " |", flush=True)
                bad += int(row["moving"] > 0)
        cost = read_back_cost()
        print()
        print(f"read-back cost (no faults, 20 s, 4 robots): {cost['extra_bytes']} extra bytes = "
              f"{cost['of_link_capacity_pct']:.2f} % of the links' capacity, "
              f"{cost['of_command_bytes_pct']:.1f} % more bytes to the robots than the commands alone; "
              f"{cost['replies_per_s_per_robot']:.1f} read-backs a second per robot")
    print(f"\n{bad} case(s) broke a rule (robots moving, rows lost, processes left, traceback)")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
