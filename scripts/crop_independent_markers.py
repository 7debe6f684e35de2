"""Save crops of independent frames (imagegen) around chosen robots, as test data.

Each crop is 120 x 120 px, its corner on the 40 px grid of the localiser's radius map (so that
the expected radii in the crop are the frame's), with the frame's true camera shifted to the
crop, the frame's paper white (the crop's own would set other thresholds), the robot's ID and
true pose, and every robot's of the frame (a crop can show a neighbour's marker). tests/vision/test_small_blurred_markers.py reads them.

       python scripts/crop_independent_markers.py OUT.npz CONDITION:SEED:ROBOT ... [--cache DIR]
"""

from __future__ import annotations

import argparse

import numpy as np

from imagegen import conditions as cond, evaluate
from testbed.vision import detector

SIZE = 120
GRID = 40


def crop(sample: cond.Sample, robot: int) -> dict:
    """The crop of ``sample`` about robot index ``robot`` and what a test needs to locate it."""
    u, v = sample.project(np.array([*sample.poses[robot, :2], cond.MARKER_HEIGHT]))
    h, w = sample.image.shape[:2]
    x0 = int(np.clip(GRID * round((u - SIZE / 2) / GRID), 0, w - SIZE))
    y0 = int(np.clip(GRID * round((v - SIZE / 2) / GRID), 0, h - SIZE))
    k = sample.camera_matrix.copy()
    k[0, 2] -= x0
    k[1, 2] -= y0
    gray = detector.to_gray(np.asarray(sample.image))
    return dict(image=gray[y0:y0 + SIZE, x0:x0 + SIZE].copy(), camera_matrix=k, distortion=sample.distortion,
                rotation=sample.rotation, centre=sample.centre, white=detector.white_level(gray),
                robot_id=int(sample.ids[robot]), pose=sample.poses[robot].copy(), ids=sample.ids.copy(),
                poses=sample.poses.copy(), origin=np.array([x0, y0]),
                source=f"{sample.condition}:{sample.seed}:{robot}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out")
    parser.add_argument("cases", nargs="+", help="CONDITION:SEED:ROBOT")
    parser.add_argument("--cache", help="folder of cached frames (scripts/bench_localiser.py --cache)")
    args = parser.parse_args(argv)
    crops = []
    for case in args.cases:
        name, seed, robot = case.split(":")
        crops.append(crop(evaluate.cached_draw(name, int(seed), args.cache), int(robot)))
    np.savez_compressed(args.out, **{f"{key}_{i}": np.asarray(c[key]) for i, c in enumerate(crops) for key in c})
    print(f"{len(crops)} crops in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
