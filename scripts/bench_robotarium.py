"""Speed of Robotarium scripts on the testbed against real time.

    python scripts/bench_robotarium.py                    # the examples, full vision, 3 repeats
    python scripts/bench_robotarium.py --repeats 1 --steps 300 --vision ideal

Each run is a fresh process: ``testbed robotarium EXAMPLE --pace virtual --max-steps STEPS
--no-figures`` on emulated E-pucks (protocol bytes through the emulated firmware), the
Robotarium's example scripts from tests/robotarium/examples, unmodified. Printed per script,
median (min-max) over the repeats, run one after another in turn:

* loop: run time over the loop's wall time (``speed_vs_realtime`` of the report): how much
  faster than real time the script runs with vision and delays in the loop;
* process: the whole command, start-up included (imports of the script's utilities and cvxopt,
  the compiled kernels loaded, the synthetic camera built, the report and folder written);
* script ms/step: processor time per control step charged to control, i.e. the script's own
  computation between get_poses() and step() plus the exchange with its thread;
* vision ms/frame: processor time of rendering (on the render worker thread, overlapped) and
  localisation per frame.

A minimal script (``straight``: constant inputs, no computation) gives the cost of the
exchange between the loop and the script's thread alone.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from benchutil import load_average  # noqa: E402

EXAMPLES = ROOT / "tests" / "robotarium" / "examples"
SCRIPTS = {
    "straight (4 robots, no computation)": None,
    "leader_follower (4)": EXAMPLES / "leader_follower_static" / "leader_follower.py",
    "formation_control (6, barrier certificates)": EXAMPLES / "formation_control" / "formation_control.py",
    "consensus (12, barrier certificates)": EXAMPLES / "consensus" / "consensus.py",
}
STRAIGHT = textwrap.dedent("""
    import numpy as np
    import rps.robotarium as robotarium
    N = 4
    r = robotarium.Robotarium(number_of_robots=N, show_figure=False, sim_in_real_time=False,
                              initial_conditions=np.array([[-1.0, -0.5, 0.0, 0.5], [0.5, -0.5, 0.5, -0.5], [0, 0, 0, 0.0]]))
    dxu = np.array([[0.05] * N, [0.1] * N])
    for k in range(100000):
        x = r.get_poses()
        r.set_velocities(np.arange(N), dxu)
        r.step()
""")


def run_once(script: Path, steps: int, vision: str, out: Path) -> dict:
    argv = [sys.executable, "-m", "testbed", "robotarium", str(script), "--pace", "virtual", "--max-steps", str(steps),
            "--vision", vision, "--no-figures", "--out", str(out), "--overwrite"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    start = time.perf_counter()
    done = subprocess.run(argv, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    report = json.loads((out / "report.json").read_text())
    stages = report["stage_ms_per_frame"]
    return {"loop": report["speed_vs_realtime"], "process": wall, "run_s": report["sim_time_s"],
            "loop_wall": report["wall_time_s"], "script_ms": stages.get("control", float("nan")),
            # rendering (on its worker thread) and localisation; the ideal stand-in has neither
            "vision_ms": (stages.get("render", 0.0) + stages.get("locate", 0.0)) if vision == "localiser" else None,
            "steps": report["robotarium"]["steps"]}


def fmt(values: list[float], unit: str = "", digits: int = 2) -> str:
    med, lo, hi = statistics.median(values), min(values), max(values)
    return f"{med:.{digits}f}{unit} ({lo:.{digits}f}-{hi:.{digits}f})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=600, help="step() calls per run (default 600: 20 s)")
    parser.add_argument("--vision", choices=("localiser", "ideal"), default="localiser")
    args = parser.parse_args()
    print(f"load average at start: {load_average()}; {args.steps} steps, vision {args.vision}, "
          f"{args.repeats} repeats", flush=True)
    results: dict[str, list[dict]] = {name: [] for name in SCRIPTS}
    with tempfile.TemporaryDirectory() as tmp:
        straight = Path(tmp) / "straight.py"
        straight.write_text(STRAIGHT)
        for _ in range(args.repeats):
            for name, script in SCRIPTS.items():
                results[name].append(run_once(script or straight, args.steps, args.vision, Path(tmp) / "run"))
    print("| script | run time | loop: x real time | whole process (s) | script ms/step | vision ms/frame |")
    print("|---|---|---|---|---|---|")
    for name, runs in results.items():
        print(f"| {name} | {runs[0]['run_s']:.1f} s | {fmt([r['loop'] for r in runs], 'x', 1)} | "
              f"{fmt([r['process'] for r in runs])} | {fmt([r['script_ms'] for r in runs])} | "
              f"{fmt([r['vision_ms'] for r in runs]) if runs[0]['vision_ms'] is not None else '-'} |")
    print(f"load average at end: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
