"""Cost per frame against robot count, with ideal vision and kinematic robots, and where it goes.

For each robot count (default 4, 16, 30, 100, 300, 1000) a scenario like ``random-static-100``
is scaled up: an arena of side 0.3 m x sqrt(N), a square grid 15 cm apart, a random connected
graph with about a dozen neighbours per robot, random start, rigid contacts. Each run is a fresh
process that first runs 1 s of the same scenario (kernels compiled or loaded, imports done),
then the timed run; counts are run alternately, one repeat of each in turn, so a change in the
machine's load hits them alike. Printed per count (median over repeats, with min and max):

- ms per frame of the event loop, and the loop's speed against real time;
- where a frame's time goes: robots (arcs and commands), contacts (the rigid-body engine and the
  checks of which robots it must take), vision (ideal detections), controller (protocol and
  drive mapping), predictor (eq. 3: formation offset and the integral), send, log;
- the whole process (``testbed emulate ... --no-figures``: start-up, building, the loop, the
  report and the log files) against real time, with ``--process``.

    python scripts/bench_swarm.py [--counts 4,16,30,100,300,1000] [--duration 20] [--repeats 3]
    python scripts/bench_swarm.py --process --counts 1000 --duration 60   # the issue's 1x line
    python scripts/bench_swarm.py --world --repeats 3                     # the emulated world's step

``--world`` measures the emulated firmware path instead (protocol bytes, ``World``) for 4 and 30
robots, with rigid contacts and with robots passing through each other, on the paper's static
formation: the world's cost per frame and what contact physics adds to it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import load_average  # noqa: E402

HERE = Path(__file__).resolve().parent.parent


def swarm_overrides(n: int, duration: float) -> dict:
    """Scenario entries that scale random-static-100 to ``n`` robots."""
    side = max(0.6, round(math.sqrt(n) * 0.3, 2))
    return {"robots.count": n, "arena.width": side, "arena.height": side,
            "graph.edge_probability": min(1.0, 10.0 / n), "duration": duration}


def run_once(n: int, duration: float) -> dict:
    """One warmed-up timed run in this process: loop time per frame and its stages."""
    from testbed.control.controller import FormationController
    from testbed.loop import standins
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    base = load_scenario("random-static-100")
    emulate(base.with_overrides(swarm_overrides(n, 1.0)), None, vision="ideal", robots="kinematic", figures=False)

    spent = {"predictor": 0.0, "contacts": 0.0}

    def timed(cls, name, bucket):
        original = getattr(cls, name)

        def wrapper(self, *args, **kwargs):
            tick = time.perf_counter()
            try:
                return original(self, *args, **kwargs)
            finally:
                spent[bucket] += time.perf_counter() - tick

        setattr(cls, name, wrapper)
        return original

    originals = [(FormationController, "predict", timed(FormationController, "predict", "predictor")),
                 (FormationController, "record_applied", timed(FormationController, "record_applied", "predictor")),
                 (standins.KinematicRobots, "_physics_step",
                  timed(standins.KinematicRobots, "_physics_step", "contacts")),
                 (standins.KinematicRobots, "_check", timed(standins.KinematicRobots, "_check", "contacts"))]
    try:
        s = base.with_overrides(swarm_overrides(n, duration))
        tick = time.perf_counter()
        result = emulate(s, None, vision="ideal", robots="kinematic", figures=False)
        total = time.perf_counter() - tick
    finally:
        for cls, name, original in originals:
            setattr(cls, name, original)
    r = result.report
    frames = max(int(r["frames"]), 1)
    stages = dict(r["stage_ms_per_frame"])
    per_frame = {k: 1000.0 * v / frames for k, v in spent.items()}
    loop_ms = 1000.0 * r["wall_time_s"] / frames
    return {"n": n, "frames": frames, "loop_ms": loop_ms, "speed": r["speed_vs_realtime"],
            "emulate_s": total, "collisions": int(r["collisions"]),
            "stages": {"robots": stages.get("robots", 0.0) - per_frame["contacts"],
                       "contacts": per_frame["contacts"], "vision": stages.get("vision_total", 0.0),
                       "controller": stages.get("control", 0.0) - per_frame["predictor"],
                       "predictor": per_frame["predictor"], "send": stages.get("send", 0.0),
                       "log": stages.get("log", 0.0)}}


def run_world_once(n: int, contacts: str, duration: float) -> dict:
    """The emulated firmware path (World behind protocol bytes): the robots stage per frame."""
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    base = load_scenario("paper-static")
    if n != 4:
        base = base.with_overrides({"robots.count": n, "graph.topology": "ring", "link.latency_per_robot": [],
                                    "arena.width": 2.0, "arena.height": 2.0, "formation.radius": 0.6})
    s = base.with_overrides({"robots.contacts": contacts})
    emulate(s.with_overrides({"duration": 1.0}), None, vision="ideal", robots="emulated", figures=False)
    r = emulate(s.with_overrides({"duration": duration}), None, vision="ideal", robots="emulated",
                figures=False).report
    return {"n": n, "contacts": contacts, "robots_ms": r["stage_ms_per_frame"].get("robots", 0.0),
            "send_ms": r["stage_ms_per_frame"].get("send", 0.0), "collisions": int(r["collisions"])}


def run_process_once(n: int, duration: float) -> dict:
    """The whole ``testbed emulate`` process for ``n`` robots, timed from outside."""
    from testbed.loop.scenario import dict_to_toml

    overrides = swarm_overrides(n, duration)
    with tempfile.TemporaryDirectory() as tmp:
        sections: dict = {"name": f"swarm-{n}", "extends": "random-static-100", "duration": duration}
        for key, value in overrides.items():
            if "." in key:
                section, name = key.split(".")
                sections.setdefault(section, {})[name] = value
        path = Path(tmp) / f"swarm-{n}.toml"
        path.write_text(dict_to_toml(sections))
        env = {**os.environ, "PYTHONPATH": str(HERE)}
        cmd = [sys.executable, "-m", "testbed", "emulate", str(path), "--vision", "ideal", "--robots", "kinematic",
               "--no-figures", "--no-progress", "--out", str(Path(tmp) / "run")]
        subprocess.run(cmd[:-2] + ["--duration", "1", "--out", str(Path(tmp) / "warm")], env=env, check=True,
                       capture_output=True)
        tick = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, capture_output=True)
        wall = time.perf_counter() - tick
    return {"n": n, "process_s": wall, "speed": duration / wall}


def _child(args) -> None:
    if args.child_world:
        n, contacts = args.child_world.split(":")
        out = run_world_once(int(n), contacts, args.duration)
    else:
        out = run_once(args.child, args.duration)
    print("RESULT " + json.dumps(out))


def _spawn(extra: list[str]) -> dict:
    env = {**os.environ, "PYTHONPATH": str(HERE)}
    done = subprocess.run([sys.executable, __file__, *extra], env=env, capture_output=True, text=True, check=True)
    line = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def _fmt(values: list[float], digits: int = 2) -> str:
    return f"{statistics.median(values):.{digits}f} ({min(values):.{digits}f}-{max(values):.{digits}f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", default="4,16,30,100,300,1000", help="robot counts, comma-separated")
    parser.add_argument("--duration", type=float, default=20.0, help="emulated seconds per timed run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--process", action="store_true", help="time the whole testbed emulate process instead")
    parser.add_argument("--world", action="store_true", help="the emulated world's step for 4 and 30 robots")
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--child-world", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None or args.child_world:
        _child(args)
        return
    print(f"load average before: {load_average()}")
    if args.world:
        runs: dict = {}
        for _ in range(args.repeats):
            for n in (4, 30):
                for contacts in ("rigid", "none"):
                    out = _spawn(["--child-world", f"{n}:{contacts}", "--duration", str(args.duration)])
                    runs.setdefault((n, contacts), []).append(out)
        print(f"emulated world (firmware, protocol bytes), ideal vision, {args.duration:.0f} s runs, "
              f"{args.repeats} repeats: robots stage ms per frame, median (min-max)")
        for (n, contacts), outs in runs.items():
            print(f"  N={n:4d} contacts={contacts:5s}  robots {_fmt([o['robots_ms'] for o in outs], 3)} ms  "
                  f"send {_fmt([o['send_ms'] for o in outs], 3)} ms  collisions {outs[0]['collisions']}")
        print(f"load average after: {load_average()}")
        return
    counts = [int(c) for c in args.counts.split(",")]
    results: dict = {n: [] for n in counts}
    for _ in range(args.repeats):
        for n in counts:
            if args.process:
                results[n].append(run_process_once(n, args.duration))
            else:
                results[n].append(_spawn(["--child", str(n), "--duration", str(args.duration)]))
    if args.process:
        print(f"whole process, testbed emulate --vision ideal --robots kinematic --no-figures, "
              f"{args.duration:.0f} s emulated, {args.repeats} repeats, median (min-max)")
        for n, outs in results.items():
            print(f"  N={n:5d}  {_fmt([o['process_s'] for o in outs])} s  = {_fmt([o['speed'] for o in outs])}x real time")
    else:
        names = ["robots", "contacts", "vision", "controller", "predictor", "send", "log"]
        print(f"event loop, ideal vision, kinematic robots, rigid contacts, {args.duration:.0f} s emulated "
              f"({args.repeats} repeats): ms per frame, median (min-max)")
        for n, outs in results.items():
            print(f"  N={n:5d}  loop {_fmt([o['loop_ms'] for o in outs], 3)} ms/frame  "
                  f"= {_fmt([o['speed'] for o in outs], 1)}x real time  collisions {outs[0]['collisions']}")
            print("          " + "  ".join(f"{k} {_fmt([o['stages'][k] for o in outs], 3)}" for k in names))
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
