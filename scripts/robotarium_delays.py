"""What the loop's delays do to a Robotarium script, beside the paper's controller.

    python scripts/robotarium_delays.py                       # docs/figures/robotarium_consensus_delays.png
    python scripts/robotarium_delays.py --vision ideal --steps 300

The Robotarium's consensus example (12 robots, a cycle graph, u_i = sum_j (x_j - x_i) through its
single-integrator barrier certificates), unmodified, is run

* in the Robotarium's own simulator (instant inputs, exact poses: no delay at all),
* on the testbed's emulated E-pucks with full vision and the loop's inherent delays (camera
  exposure and latency, processing, the sequential radio: 0.13-0.33 s from exposure to a
  robot applying the input), and with 0.25 s and 0.5 s more held back on purpose
  (``--set delays.added=...``, the paper's h = 0.5 s),

and beside it the paper's predictor-based fixed-time protocol (eq. 11, ``paper-static``) and the
same protocol without the predictor (``paper-static-baseline``, [25]) with the paper's 0.5 s
added. Prints a table and draws the figure: the spread of the robots (RMS distance to their
centroid, Robotarium metres), the least distance between two robots against the Robotarium's
collision distance, and the paper's worst pairwise formation error.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import runpy
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SCRIPT = ROOT / "tests" / "robotarium" / "examples" / "consensus" / "consensus.py"


def simulator_run(script: Path, steps: int, seed: int) -> np.ndarray:
    """The script in the Robotarium's own simulator (figure off): poses (steps, 3, N) per step."""
    import rps.robotarium as rps_robotarium

    from testbed.robotarium.session import numpy_compatibility

    recorded = []

    class Recording(rps_robotarium.Robotarium):
        def __init__(self, number_of_robots=-1, show_figure=True, sim_in_real_time=True,
                     initial_conditions=np.array([])):
            super().__init__(number_of_robots, False, False, initial_conditions)

        def step(self):
            recorded.append(self.poses.copy())
            if len(recorded) >= steps:
                raise StopIteration
            super().step()

    original = rps_robotarium.Robotarium
    rps_robotarium.Robotarium = Recording
    np.random.seed(seed)
    try:
        with numpy_compatibility(), contextlib.redirect_stdout(io.StringIO()):
            runpy.run_path(str(script), run_name="__main__")
    except StopIteration:
        pass
    finally:
        rps_robotarium.Robotarium = original
    return np.stack(recorded)


def testbed_run(script: Path, steps: int, added: float, vision: str, seed: int, folder: Path):
    from testbed.robotarium.session import run_script

    with contextlib.redirect_stdout(io.StringIO()):
        run = run_script(script, vision=vision, pace="virtual", max_steps=steps, out=folder, overwrite=True,
                         figures=False, seed=seed, overrides={"delays.added": added})
    truth = run.result.log.table("truth")
    t = truth[:, 0]
    poses = truth[:, 1:].reshape(len(t), -1, 3).transpose(0, 2, 1) / 1.0  # (T, 3, N), testbed metres
    poses[:, :2] /= run.report["robotarium"]["scale"]
    return t, poses, run.report


def spread(poses: np.ndarray) -> np.ndarray:
    """RMS distance to the centroid (T,) of poses (T, 3, N)."""
    xy = poses[:, :2, :]
    return np.sqrt(((xy - xy.mean(axis=2, keepdims=True)) ** 2).sum(axis=1).mean(axis=1))


def closest(poses: np.ndarray) -> np.ndarray:
    """Least distance between two robots (T,) of poses (T, 3, N)."""
    xy = poses[:, :2, :]
    d = np.linalg.norm(xy[:, :, :, None] - xy[:, :, None, :], axis=1)
    n = d.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return d.reshape(len(d), -1).min(axis=1)


def paper_run(name: str, vision: str, folder: Path):
    from testbed.loop.build import formation_of
    from testbed.loop.report import formation_errors
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate

    s = load_scenario(name)
    result = emulate(s, folder, vision=vision, figures=False)
    errors = formation_errors(result.log.table("truth"), formation_of(s), s.controller.control_point)
    return errors["t"], errors["worst_pair"], result.report


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=600, help="step() calls per run (default 600: 20 s)")
    parser.add_argument("--vision", choices=("localiser", "ideal"), default="localiser")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures" / "robotarium_consensus_delays.png"))
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.robotarium import geometry as g

    dt = g.TIME_STEP
    sim = simulator_run(SCRIPT, args.steps, args.seed)
    curves = [("Robotarium simulator (no delay)", np.arange(len(sim)) * dt, sim, None)]
    with tempfile.TemporaryDirectory() as tmp:
        for added in (0.0, 0.25, 0.5):
            t, poses, report = testbed_run(SCRIPT, args.steps, added, args.vision, args.seed, Path(tmp) / f"r{added}")
            lo, hi = report["robotarium"]["command_delay_range_s"]
            label = f"testbed, {lo:.2f}-{hi:.2f} s" + (f" ({added:g} s added)" if added else " (inherent)")
            curves.append((label, t, poses, report))
        paper = [paper_run(name, args.vision, Path(tmp) / name) for name in ("paper-static", "paper-static-baseline")]

    print(f"consensus.py, {args.steps} steps, vision {args.vision}")
    print("| run | spread at 0 / 10 / end (m) | least distance (m) | collisions (Robotarium's check) | "
          "E-puck contacts | saturated |")
    print("|---|---|---|---|---|---|")
    for label, t, poses, report in curves:
        s, c = spread(poses), closest(poses)
        k10 = min(int(np.searchsorted(t, 10.0)), len(t) - 1)
        if report is None:
            checks = g.ChecksCount()
            for p in sim:
                checks.add(p, None)
            collided, contacts, saturated = checks.collision, "-", "-"
        else:
            collided = report["robotarium"]["checks_true"]["collision"]
            contacts = report["collisions"]
            saturated = f"{100 * report['robotarium']['saturated_fraction']:.0f} %"
        print(f"| {label} | {s[0]:.2f} / {s[k10]:.2f} / {s[-1]:.2f} | {c.min():.3f} | {collided} | {contacts} | "
              f"{saturated} |")
    for name, (t, worst, report) in zip(("paper-static (predictor)", "paper-static-baseline"), paper):
        settle = report["settling_time_s"]
        print(f"| {name}, 0.5 s added | worst pairwise error at end {worst[-1] * 1000:.1f} mm | settled: "
              f"{'%.1f s' % settle if np.isfinite(settle) else 'no'} | | {report['collisions']} | "
              f"{100 * report['saturated_fraction']:.0f} % |")

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    colours = ["k", "tab:blue", "tab:orange", "tab:red"]
    for (label, t, poses, _), colour in zip(curves, colours):
        axes[0].plot(t, spread(poses), color=colour, label=label, lw=1.2)
        axes[1].plot(t, closest(poses), color=colour, label=label, lw=1.0)
    axes[0].set(xlabel="t (s)", ylabel="RMS distance to centroid (m, Robotarium)",
                title="Robotarium consensus.py (12 robots)")
    axes[0].legend(fontsize=7)
    axes[1].axhline(g.ROBOT_DIAMETER, color="grey", ls="--", lw=0.8)
    axes[1].text(20.0, g.ROBOT_DIAMETER - 0.012, "collision: robot diameter 0.11 m", fontsize=7, color="grey",
                 ha="right")
    axes[1].axhline(0.17, color="grey", ls=":", lw=0.8)
    axes[1].text(20.0, 0.262, "barrier certificates' safety radius 0.17 m (dotted)", fontsize=7, color="grey",
                 ha="right")
    axes[1].set(xlabel="t (s)", ylabel="least distance between two robots (m)", title="its barrier certificates",
                ylim=(0, 0.28))
    for (name, (t, worst, _)), colour in zip((("predictor (eq. 11)", paper[0]), ("no predictor [25]", paper[1])),
                                             ("tab:green", "tab:purple")):
        axes[2].semilogy(t, np.maximum(worst, 1e-4), color=colour, label=name, lw=1.2)
    axes[2].axhline(0.01, color="grey", ls="--", lw=0.8)
    axes[2].set(xlabel="t (s)", ylabel="worst pairwise formation error (m)",
                title="the paper's protocol, 0.5 s added (paper-static)")
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"figure: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
