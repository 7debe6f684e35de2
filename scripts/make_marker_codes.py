"""Search the two-ring marker codes and write testbed/vision/code_table.py (the table is committed,
so printed markers keep their IDs; this script reproduces it exactly, and refuses to write a table
that would change or reorder a committed code).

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
  connected black region, as with the one-ring codes) and the two rings differ somewhere;
* under a Gaussian blur of each of the widths the localiser's blur-aware reading models (BLUR:
  0.05-0.21 disc radii), its two rings' profile correlates with every code's, under every
  rotation, by at most what the two most alike codes of the first version (IDs 0-199, landmarks
  0-23) reach at that blur: a new code is no easier to take for another under blur than the
  old ones were.

The random words come from one seeded generator, a million at a time. The first million gave the
first version of the table: robot IDs 20-199 (its first 180 codes), then landmark IDs 12-23 (the
next 12). The greedy search then goes on over further millions of the same stream, with every
code chosen so far taken, and its codes are robot IDs 200 and up (then landmarks 24 and up, if
asked). The first version stopped at the 192 codes it asked for, not because the words ran out:
with every filter above the same million words hold 290 codes, two millions 335, three 359
(the greedy search is order-dependent, not exhaustive).

Usage: PYTHONPATH=$PWD python3 scripts/make_marker_codes.py [--robots 320] [--landmarks 24] [--check]
"""

from __future__ import annotations

import argparse
import ast
import functools
import sys
from pathlib import Path

import numpy as np

from testbed.vision import markers

SECTORS = 14
NEW_SECTOR_DISTANCE, NEW_CELL_DISTANCE = 4, 6
#: Cells from every one-ring code: more, since a damaged one-ring reading (a cable across it)
#: must not come near a two-ring code.
LEGACY_CELL_DISTANCE = 8
OWN_SECTOR_DISTANCE, OWN_CELL_DISTANCE = 4, 8
SEED = 15
#: Random words per draw from the generator (the first draw is the first version's whole pool).
POOL_WORDS = 1_000_000
#: Words per call of the generator (POOL_WORDS is a multiple).
DRAW_WORDS = 50_000
#: Draws before the search gives up.
MAX_POOLS = 10
#: The first version's table: (kind, count) blocks of the greedy order; later codes follow.
FIRST_BLOCKS = (("robot", 180), ("landmark", 12))
#: (blur sigma in disc radii, the most that a code's blurred ring profile may correlate with
#: another's under any rotation): the blurs of marker_measurement.BLUR_SIGMAS, each with the
#: first version's largest correlation (0.7206, 0.7714, 0.8441, 0.9044, 0.9436) rounded up.
BLUR = ((0.05, 0.721), (0.09, 0.772), (0.13, 0.845), (0.17, 0.905), (0.21, 0.944))
#: Samples per sector of the blurred ring profiles.
PROFILE_SAMPLES = 8
#: Words compared against the taken table at once (memory: CHUNK x taken rows int64).
CHUNK = 512

TABLE = Path(__file__).resolve().parents[1] / "testbed" / "vision" / "code_table.py"
_RING_MASK = (1 << SECTORS) - 1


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


def words(codes: np.ndarray) -> np.ndarray:
    """(...,) int64 28-bit words of codes (..., 2, 14): inner ring bits 0-13, outer 14-27."""
    weights = 1 << np.arange(2 * SECTORS, dtype=np.int64)
    return codes.reshape(*codes.shape[:-2], 2 * SECTORS).astype(np.int64) @ weights


#: Bits set in every 14-bit number (np.bitwise_count needs NumPy 2; the project allows 1.24).
_POPCOUNT14 = np.array([bin(v).count("1") for v in range(1 << SECTORS)], dtype=np.int64)


def _bits_set(d: np.ndarray) -> np.ndarray:
    """Bits set in each 28-bit word of d (...)."""
    return _POPCOUNT14[d & _RING_MASK] + _POPCOUNT14[(d >> SECTORS) & _RING_MASK]


def distances(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cells, sectors) differing between words a (...) and b (...) (broadcast), int."""
    d = a ^ b
    return _bits_set(d), _POPCOUNT14[(d | (d >> SECTORS)) & _RING_MASK]


def blur_profiles(codes: np.ndarray, sigma: float) -> np.ndarray:
    """(C, 2 S) unit vectors: each code (C, 2, 14) bool printed (white +1, black -1), blurred by a
    Gaussian of ``sigma`` disc radii (the black disc's outer radius) and sampled at the middle of
    each ring at S = 14 PROFILE_SAMPLES angles, each ring less its mean.

    A cell (ring h, sector b) adds at radius rho and angle t the product of
    Phi((r1 - rho) / sigma) - Phi((r0 - rho) / sigma) (its ring's edges r0, r1) and
    Phi(d / s) - Phi((d - w) / s), d the angle from the cell's start, w its width, s = sigma / rho:
    the model of the localiser's blur-aware reading (marker_measurement.blur_models), frozen
    here so that the table does not follow the reader's tuning."""
    p = np.einsum("ci,ip->cp", np.where(codes, 1.0, -1.0).reshape(len(codes), -1), _blur_basis(sigma))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


@functools.lru_cache(maxsize=None)
def _blur_basis(sigma: float) -> np.ndarray:
    """(2 x 14 cells, 2 S): what each cell, white, adds to each sample of :func:`blur_profiles`."""
    from scipy.special import ndtr

    g = markers.ROBOT_GEOMETRY
    edges = np.array([g.code_inner, g.code_split, g.code_outer]) / g.black_outer
    middles = 0.5 * (edges[:-1] + edges[1:])
    samples = SECTORS * PROFILE_SAMPLES
    angle = (np.arange(samples) + 0.5) * 2 * np.pi / samples
    start = np.arange(SECTORS) * 2 * np.pi / SECTORS
    w = np.zeros((2, samples, 2, SECTORS))
    for ring, rho in enumerate(middles):
        d = (angle[:, None] - start[None, :] + np.pi) % (2 * np.pi) - np.pi
        along = ndtr(d / (sigma / rho)) - ndtr((d - 2 * np.pi / SECTORS) / (sigma / rho))
        for h in range(2):
            w[ring, :, h] = (ndtr((edges[h + 1] - rho) / sigma) - ndtr((edges[h] - rho) / sigma)) * along
    w -= w.mean(axis=1, keepdims=True)
    return np.ascontiguousarray(w.reshape(2 * samples, -1).T)


def candidates(rng: np.random.Generator) -> np.ndarray:
    """(P, 2, 14) bool: one draw of POOL_WORDS random words, those that pass the filters that do
    not depend on the other codes, in draw order."""
    # drawn and filtered in slices to keep the memory small: the same stream as one draw
    return np.concatenate([_own_filters(rng.random((DRAW_WORDS, 2, SECTORS)) < 0.5)
                           for _ in range(POOL_WORDS // DRAW_WORDS)])


def _own_filters(pool: np.ndarray) -> np.ndarray:
    """The codes of pool (P, 2, 14) bool that pass the filters on a code alone, in pool order."""
    # No isolated cell (blur), and >= 4 black/white edges in each ring (the sector phase).
    ring_edges = (pool != np.roll(pool, 1, axis=2)).sum(axis=2).min(axis=1)
    pool = pool[(isolated_cells(pool) == 0) & (ring_edges >= 4)]
    spoke = (~pool[:, 0] & ~pool[:, 1]).any(axis=1)
    two_ring = (pool[:, 0] != pool[:, 1]).any(axis=1)
    pool = pool[spoke & two_ring]
    w = words(pool)
    turned = words(np.stack([np.roll(pool, k, axis=2) for k in range(1, SECTORS)], axis=1))  # (P, 13)
    cells, sectors = distances(turned, w[:, None])
    return pool[(cells.min(axis=1) >= OWN_CELL_DISTANCE) & (sectors.min(axis=1) >= OWN_SECTOR_DISTANCE)]


def greedy(need: int, seed: int = SEED) -> list[np.ndarray]:
    """The first ``need`` codes (2, 14) bool of the greedy search, in the order it finds them.

    Same result as testing each word in turn against every code taken before it; the words of a
    chunk are first tested together against the codes taken before the chunk, and the few that
    pass are then tested in turn against the codes taken within the chunk."""
    legacy = [np.array([c == "1" for c in s]) for s in markers._LEGACY_ROBOT_CODES + markers._LEGACY_LANDMARK_CODES]
    legacy_turns = np.concatenate([rotations(np.stack([a, a])) for a in legacy])
    taken = words(legacy_turns)
    # per blur, (taken codes, 2 S), unrotated: a candidate's rotations are compared with them
    legacy_codes = np.stack([np.stack([a, a]) for a in legacy])
    profiles = [blur_profiles(legacy_codes, sigma) for sigma, _ in BLUR]
    n_legacy_rows = len(taken)
    rng = np.random.default_rng(seed)
    chosen: list[np.ndarray] = []
    for _ in range(MAX_POOLS):
        pool = candidates(rng)
        pool_words = words(pool)
        for lo in range(0, len(pool), CHUNK):
            w = pool_words[lo:lo + CHUNK]
            cells, sectors = distances(w[:, None], taken[None, :])
            ok = ((cells.min(axis=1) >= NEW_CELL_DISTANCE) & (sectors.min(axis=1) >= NEW_SECTOR_DISTANCE)
                  & (cells[:, :n_legacy_rows].min(axis=1) >= LEGACY_CELL_DISTANCE))
            fresh = np.empty(0, np.int64)  # rotations of the codes taken within this chunk
            for i in np.flatnonzero(ok):
                if len(fresh):
                    c, s = distances(w[i], fresh)
                    if c.min() < NEW_CELL_DISTANCE or s.min() < NEW_SECTOR_DISTANCE:
                        continue
                code = pool[lo + i]
                turns = rotations(code)
                # (einsum: a BLAS product's threads cost more than these small products on a busy machine)
                if any(np.einsum("rp,cp->rc", blur_profiles(turns, sigma), p).max() > most
                       for p, (sigma, most) in zip(profiles, BLUR)):
                    continue
                chosen.append(code)
                if len(chosen) == need:
                    return chosen
                fresh = np.concatenate([fresh, words(turns)])
                profiles = [np.vstack([p, blur_profiles(code[None], sigma)]) for p, (sigma, _) in zip(profiles, BLUR)]
            taken = np.concatenate([taken, fresh])
    raise SystemExit(f"found only {len(chosen)} of {need} codes in {MAX_POOLS} x {POOL_WORDS} words; raise MAX_POOLS")


def search(robots: int, landmarks: int, seed: int = SEED) -> tuple[list[str], list[str]]:
    """Two-ring robot and landmark codes (``inner:outer`` text) after the one-ring ones, so that
    there are ``robots`` robot and ``landmarks`` landmark IDs in all."""
    first_robots = len(markers._LEGACY_ROBOT_CODES) + FIRST_BLOCKS[0][1]
    first_landmarks = len(markers._LEGACY_LANDMARK_CODES) + FIRST_BLOCKS[1][1]
    if robots < first_robots or landmarks < first_landmarks:
        raise SystemExit(f"--robots must be >= {first_robots} and --landmarks >= {first_landmarks}: "
                         "the committed codes are never removed")
    blocks = list(FIRST_BLOCKS) + [("robot", robots - first_robots), ("landmark", landmarks - first_landmarks)]
    chosen = greedy(sum(n for _, n in blocks), seed)
    text = ["".join("1" if b else "0" for b in c[0]) + ":" + "".join("1" if b else "0" for b in c[1]) for c in chosen]
    out: dict[str, list[str]] = {"robot": [], "landmark": []}
    at = 0
    for kind, n in blocks:
        out[kind] += text[at:at + n]
        at += n
    return out["robot"], out["landmark"]


def render(robot: list[str], landmark: list[str]) -> str:
    """The text of code_table.py."""
    lines = ['"""Two-ring marker codes beyond the one-ring family, written by scripts/make_marker_codes.py.',
             "",
             "Each entry is ``inner:outer``, 14 cells per ring, bit k of a ring covering the angles",
             "[k, k + 1) x 360/14 deg counter-clockwise from the marker's x axis, white = 1. Never edit or",
             "reorder: a printed marker's ID is its row here (after the one-ring codes of markers.py).",
             '"""', "", "ROBOT_CODES = ("]
    lines += [f'    "{c}",' for c in robot] + [")", "", "LANDMARK_CODES = ("]
    lines += [f'    "{c}",' for c in landmark] + [")", ""]
    return "\n".join(lines)


def committed() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(robot, landmark) codes of the committed code_table.py, read as text (no import)."""
    found = {}
    for node in ast.parse(TABLE.read_text()).body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            found[node.targets[0].id] = ast.literal_eval(node.value)
    return found["ROBOT_CODES"], found["LANDMARK_CODES"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=320, help="robot IDs in all (default 320)")
    parser.add_argument("--landmarks", type=int, default=24, help="landmark IDs in all (default 24)")
    parser.add_argument("--check", action="store_true",
                        help="only compare the search with the committed table (exit 1 if they differ)")
    args = parser.parse_args()
    robot, landmark = search(args.robots, args.landmarks)
    text = render(robot, landmark)
    if args.check:
        same = TABLE.read_text() == text
        print(f"{TABLE}: {'reproduced byte for byte' if same else 'DIFFERS from the search'}")
        sys.exit(0 if same else 1)
    old_robot, old_landmark = committed()
    if tuple(robot[:len(old_robot)]) != old_robot or tuple(landmark[:len(old_landmark)]) != old_landmark:
        raise SystemExit(f"the search does not start with the committed codes of {TABLE}; refusing to "
                         "change printed IDs (the table is never edited or reordered)")
    TABLE.write_text(text)
    print(f"wrote {TABLE}: {len(robot)} robot and {len(landmark)} landmark codes")


if __name__ == "__main__":
    main()
