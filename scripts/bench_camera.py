"""Speed and memory of the synthetic camera.

Targets: a 1280x720 frame with 4 moving robots and every effect but JPEG in <= 0.4 ms (median;
issue 6's loop budget); 100 robots at 1920x1080 in <= 20 ms; memory flat over 10 000 frames.

    .venv/bin/python scripts/bench_camera.py            # all cases
    .venv/bin/python scripts/bench_camera.py --frames 200 --memory-frames 2000
    git show REV:testbed/camera/render.py > /tmp/render_rev.py
    .venv/bin/python scripts/bench_camera.py --baseline /tmp/render_rev.py   # + that renderer, same run

    .venv/bin/python scripts/bench_camera.py --frames 0 --memory-frames 0 --touching-pairs 60 \
        --baseline /tmp/render_rev.py   # localiser on touching robots, this renderer and that one

Each case renders frames of robots driving circles (5 cm/s, 1 rad/s: about 0.5 px of motion
during the 8 ms exposure at 720p, so motion blur is on) and prints median, min and max per
frame of ``SyntheticCamera.capture`` (wall clock; the poses are computed outside the timed
call), and the median CPU time of the process per frame, which other programs on a shared
machine disturb less. Compiled kernels, textures and the pool of noisy backgrounds are
warmed up before timing. Cases run interleaved in rounds, so a busy machine slows them
all alike and the ratios between them are fair.
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import numpy as np

from benchutil import load_average

import testbed.camera.synthetic as synthetic
from testbed.camera.synthetic import camera_from_settings


def _rss_mb() -> float:
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _grid_poses(n: int, spacing: float) -> np.ndarray:
    side = int(np.ceil(np.sqrt(n)))
    xs = (np.arange(side) - (side - 1) / 2) * spacing
    xx, yy = np.meshgrid(xs, xs)
    poses = np.column_stack([xx.ravel(), yy.ravel(), np.linspace(0, 2 * np.pi, side * side)])[:n]
    return poses


class Motion:
    """Robots moving at speed v along their heading while turning at omega."""

    def __init__(self, poses: np.ndarray, speed: float = 0.05, omega: float = 1.0) -> None:
        self.start = poses.copy()
        self.speed = speed
        self.omega = omega

    def at(self, t: float) -> np.ndarray:
        p = self.start.copy()
        if self.omega == 0.0:
            p[:, :2] += self.speed * t * np.column_stack([np.cos(p[:, 2]), np.sin(p[:, 2])])
            return p
        theta = p[:, 2] + self.omega * t
        # Exact arc from the start pose (circles of radius v / omega).
        r = self.speed / self.omega
        p[:, 0] += r * (np.sin(theta) - np.sin(p[:, 2]))
        p[:, 1] -= r * (np.cos(theta) - np.cos(p[:, 2]))
        p[:, 2] = theta
        return p


def make_case(name: str, settings: dict, n_robots: int, spacing: float, speed: float = 0.05):
    camera = camera_from_settings(settings, seed=1)
    ids = np.array([i % 20 for i in range(n_robots)])
    if n_robots > 20:
        # More robots than marker IDs: the renderer does not care, IDs repeat only in this benchmark.
        camera._check_robots = lambda a, b, i: (np.asarray(a, float), np.asarray(b, float), np.asarray(i, int))
    motion = Motion(_grid_poses(n_robots, spacing), speed=speed, omega=1.0 if speed else 0.0)

    def frame() -> tuple[float, float]:
        """Render the next frame; return the wall and CPU seconds of ``camera.capture`` alone."""
        exposure = camera.next_exposure()
        # Stay inside the arena: restart the motion every 10 s.
        t0 = exposure.t_start % 10.0
        start, end = motion.at(t0), motion.at(t0 + exposure.duration)
        t, c = time.perf_counter(), time.process_time()
        camera.capture(exposure, start, end, ids)
        return time.perf_counter() - t, time.process_time() - c

    # Warm-up: compiled kernels, textures of every ID, the pool of prepared noisy backgrounds.
    for _ in range(getattr(camera.renderer, "background_pool_size", 1) + 1):
        frame()
    return name, frame


def bench(cases, frames: int) -> tuple[dict, dict]:
    """Wall-clock and CPU seconds per frame of each case, interleaved in rounds."""
    wall = {name: [] for name, _ in cases}
    cpu = {name: [] for name, _ in cases}
    rounds = 10
    per_round = max(1, frames // rounds)
    for _ in range(rounds):
        for name, frame in cases:
            for _ in range(per_round):
                w, c = frame()
                wall[name].append(w)
                cpu[name].append(c)
    return wall, cpu


def memory(frames: int) -> None:
    _, frame = make_case("720p", {}, 4, 0.2)
    samples = []
    checkpoints = set(np.linspace(0, frames, 11).astype(int)[1:])
    frame()
    start = _rss_mb()
    for k in range(1, frames + 1):
        frame()
        if k in checkpoints:
            samples.append((k, _rss_mb()))
    print(f"memory over {frames} frames (1280x720, 4 robots): RSS at start {start:.1f} MB")
    print("  " + ", ".join(f"{k}: {mb:.1f}" for k, mb in samples))
    print(f"  growth from frame {samples[0][0]} to {samples[-1][0]}: {samples[-1][1] - samples[0][1]:+.2f} MB")


def _touching_pairs(count: int, seed: int = 5) -> np.ndarray:
    """Poses (count, 2, 3) of touching robot pairs (gap 0-1 cm), the near one 0.40-0.58 m off-centre
    and listed first, the far one straight out from it, both inside the arena."""
    rng = np.random.default_rng(seed)
    pairs = []
    while len(pairs) < count:
        r, a, gap = rng.uniform(0.40, 0.58), rng.uniform(0.0, 2 * np.pi), rng.uniform(0.0, 0.01)
        out = np.array([np.cos(a), np.sin(a)])
        near, far = r * out, (r + 0.070 + gap) * out
        if max(np.abs(near).max(), np.abs(far).max()) < 0.46:
            pairs.append([[*near, rng.uniform(-3, 3)], [*far, rng.uniform(-3, 3)]])
    return np.array(pairs)


def touching(renderers: dict, count: int) -> None:
    """Localiser on touching pairs: the near marker's centre error and confidence, per renderer.

    The far robot's side leans over the near robot's top in the image; a renderer that lays
    layers in the wrong order paints it over the near marker.
    """
    from testbed.vision.calibration import Calibration
    from testbed.vision.localiser import Localiser

    pairs = _touching_pairs(count)
    ids = np.random.default_rng(6).permuted(np.tile(np.arange(20), (count, 1)), axis=1)[:, :2]
    print(f"localiser on {count} touching pairs (gap 0-1 cm, near robot 0.40-0.58 m off-centre and listed "
          "first, webcam effects, camera 1.55 m up):")
    for name, renderer_class in renderers.items():
        current = synthetic.Renderer
        synthetic.Renderer = renderer_class
        try:
            camera = camera_from_settings({"height_above_floor": 1.55}, seed=3)
        finally:
            synthetic.Renderer = current
        m = camera.model
        floor_to_px = m.camera_matrix @ np.column_stack([m.rotation[:, 0], m.rotation[:, 1], m.tvec])
        calibration = Calibration(m.width, m.height, m.camera_matrix, m.distortion, np.linalg.inv(floor_to_px),
                                  camera.renderer.marker_height, gamma=camera.effects.gamma)
        localiser = Localiser(calibration, tracking=False)
        errors, confidence, missed = [], [], 0
        for poses, pair_ids in zip(pairs, ids):
            frame, truth = camera.snapshot(poses, pair_ids)
            found = localiser.locate(frame)
            hit = np.flatnonzero(found.ids == pair_ids[0])
            if not len(hit):
                missed += 1
                continue
            errors.append(np.linalg.norm(found.pixels[hit[0]] - truth.marker_centres_px[0]))
            confidence.append(found.confidence[hit[0]])
        e = np.array(errors)
        print(f"  {name:12s} near marker missed {missed}/{count}; centre error median {np.median(e):.3f} px, "
              f"max {e.max():.3f} px; confidence min {min(confidence):.2f}, median {np.median(confidence):.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames per case (default 300)")
    parser.add_argument("--memory-frames", type=int, default=10000, help="frames of the memory run (0: skip)")
    parser.add_argument("--touching-pairs", type=int, default=0,
                        help="also run the localiser on this many touching robot pairs (default 0: skip)")
    parser.add_argument("--baseline", metavar="RENDER_PY", default=None,
                        help="another version of testbed/camera/render.py: its 1080p and 720p cases run "
                             "interleaved with these, for before/after figures from one run")
    args = parser.parse_args()

    cases = [
        make_case("720p 4 robots, all effects but JPEG (target <= 0.4 ms)", {}, 4, 0.2),
        make_case("1080p 100 robots, all effects but JPEG (target <= 20 ms)", {"width": 1920, "height": 1080}, 100,
                  0.088),
        make_case("720p 4 robots, colour", {"colour": True}, 4, 0.2),
        make_case("720p 4 robots, all effects + JPEG q=85", {"jpeg_quality": 85}, 4, 0.2),
        make_case("720p 4 robots, ideal (no effects)", {"effects": "ideal"}, 4, 0.2),
        make_case("720p 4 robots standing still (a reached formation)", {}, 4, 0.2, speed=0.0),
    ]
    renderers = {"this": synthetic.Renderer}
    if args.baseline:
        spec = importlib.util.spec_from_file_location("baseline_render", args.baseline)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        renderers["baseline"] = module.Renderer
        current = synthetic.Renderer
        synthetic.Renderer = module.Renderer
        try:
            cases += [make_case("baseline: 720p 4 robots, all effects but JPEG", {}, 4, 0.2),
                      make_case("baseline: 1080p 100 robots, all effects but JPEG",
                                {"width": 1920, "height": 1080}, 100, 0.088)]
        finally:
            synthetic.Renderer = current
    if args.touching_pairs:
        touching(renderers, args.touching_pairs)
    if args.frames <= 0:
        if args.memory_frames:
            memory(args.memory_frames)
        return
    load_before = load_average()
    wall, cpu = bench(cases, args.frames)
    print(f"load average (1, 5, 15 min) before: {load_before}, after: {load_average()} (2 cores); CPU time is "
          "the process's own, so less sensitive to other programs than wall time")
    base = np.median(wall[cases[0][0]])
    print(f"{'case':58s} {'median':>8s} {'min':>8s} {'max':>8s} {'CPU med':>8s}  ratio")
    for name in wall:
        v = np.array(wall[name]) * 1e3
        c = np.array(cpu[name]) * 1e3
        print(f"{name:58s} {np.median(v):6.2f}ms {v.min():6.2f}ms {v.max():6.2f}ms {np.median(c):6.2f}ms  "
              f"{np.median(v) / base / 1e3:5.2f}")
    if args.memory_frames:
        memory(args.memory_frames)


if __name__ == "__main__":
    main()
