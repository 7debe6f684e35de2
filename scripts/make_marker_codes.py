"""Search the two-ring marker codes and write testbed/vision/code_table.py (run once; the table is
committed, so printed markers keep their IDs whatever a later search would give).

A code is 14 angular sectors x 2 radial rings (inner, outer) of cells, white = 1. Today's
one-ring codes (testbed.vision.markers._LEGACY_*) are the codes whose two rings are equal, so a
printed one-ring marker reads as the same ID. New codes are added greedily, in a seeded
random order, when, under every rotation of the two rings together:

* they differ from every code already chosen in >= 4 sectors (a sector differs when either of its
  cells does) and >= 6 cells, and from every one-ring code in >= 8 cells;
* they differ from each of their own non-trivial rotations in >= 4 sectors and >= 8 cells;
* no cell has the other colour on its two angular sides and in the other ring (blur would wash
  it out first), and each ring has >= 4 black/white edges (they give the sector phase);
* one sector at least is black in both rings (a spoke: the inner and outer black rings stay one
  connected black region, as with the one-ring codes) and the two rings differ somewhere.

Usage: PYTHONPATH=$PWD python3 scripts/make_marker_codes.py [--robots 300] [--landmarks 24]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from testbed.vision import markers

SECTORS = 14
NEW_SECTOR_DISTANCE, NEW_CELL_DISTANCE = 4, 6
#: Cells from every one-ring code: more, since a damaged one-ring reading (a cable across it)
#: must not come near a two-ring code.
LEGACY_CELL_DISTANCE = 8
OWN_SECTOR_DISTANCE, OWN_CELL_DISTANCE = 4, 8


def rotations(code: np.ndarray) -> np.ndarray:
    """(14, 2, 14) bool: the code (2, 14) turned by 0..13 sectors."""
    return np.stack([np.roll(code, k, axis=1) for k in range(SECTORS)])


def isolated_cells(pool: np.ndarray) -> np.ndarray:
    """(P,) cells of each code (P, 2, 14) whose two angular neighbours and whose neighbour in the
    other ring all have the other colour: the cells a blur washes out first."""
    left = pool != np.roll(pool, 1, axis=2)
    right = pool != np.roll(pool, -1, axis=2)
    across = pool != pool[:, ::-1]
    return (left & right & across).sum(axis=(1, 2))


def search(robots: int, landmarks: int, seed: int = 15) -> tuple[list[str], list[str]]:
    legacy = [np.array([c == "1" for c in s]) for s in markers._LEGACY_ROBOT_CODES + markers._LEGACY_LANDMARK_CODES]
    taken = np.concatenate([rotations(np.stack([a, a])) for a in legacy])
    n_legacy_rows = len(taken)
    rng = np.random.default_rng(seed)
    pool = rng.random((1_000_000, 2, SECTORS)) < 0.5
    # No isolated cell (blur), and >= 4 black/white edges in each ring (the sector phase).
    ring_edges = (pool != np.roll(pool, 1, axis=2)).sum(axis=2).min(axis=1)
    pool = pool[(isolated_cells(pool) == 0) & (ring_edges >= 4)]
    need = robots - len(markers._LEGACY_ROBOT_CODES) + landmarks - len(markers._LEGACY_LANDMARK_CODES)
    chosen: list[np.ndarray] = []
    for code in pool:
        if len(chosen) == need:
            break
        if not (~code[0] & ~code[1]).any() or (code[0] == code[1]).all():
            continue
        rot = rotations(code)
        own = rot[1:] != code[None]
        if own.sum(axis=(1, 2)).min() < OWN_CELL_DISTANCE or own.any(axis=1).sum(axis=1).min() < OWN_SECTOR_DISTANCE:
            continue
        d = taken != code[None]
        cells = d.sum(axis=(1, 2))
        if cells.min() < NEW_CELL_DISTANCE or d.any(axis=1).sum(axis=1).min() < NEW_SECTOR_DISTANCE:
            continue
        if cells[:n_legacy_rows].min() < LEGACY_CELL_DISTANCE:
            continue
        chosen.append(code)
        taken = np.concatenate([taken, rot])
    if len(chosen) < need:
        raise SystemExit(f"found only {len(chosen)} of {need} codes; enlarge the pool")
    text = ["".join("1" if b else "0" for b in c[0]) + ":" + "".join("1" if b else "0" for b in c[1]) for c in chosen]
    n_robot = robots - len(markers._LEGACY_ROBOT_CODES)
    return text[:n_robot], text[n_robot:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=200)
    parser.add_argument("--landmarks", type=int, default=24)
    args = parser.parse_args()
    robot, landmark = search(args.robots, args.landmarks)
    out = Path(__file__).resolve().parents[1] / "testbed" / "vision" / "code_table.py"
    lines = ['"""Two-ring marker codes beyond the one-ring family, written by scripts/make_marker_codes.py.',
             "",
             "Each entry is ``inner:outer``, 14 cells per ring, bit k of a ring covering the angles",
             "[k, k + 1) x 360/14 deg counter-clockwise from the marker's x axis, white = 1. Never edit or",
             "reorder: a printed marker's ID is its row here (after the one-ring codes of markers.py).",
             '"""', "", "ROBOT_CODES = ("]
    lines += [f'    "{c}",' for c in robot] + [")", "", "LANDMARK_CODES = ("]
    lines += [f'    "{c}",' for c in landmark] + [")", ""]
    out.write_text("\n".join(lines))
    print(f"wrote {out}: {len(robot)} robot and {len(landmark)} landmark codes")


if __name__ == "__main__":
    main()
