"""The project's marker design: robot markers and floor landmarks.

Both are circle patterns of the WhyCon family (a black disc with a white centre on a white card)
with a band of ``CODE_BITS`` angular sectors between the centre and the outer black ring, split
into ``CODE_RINGS`` = 2 code rings (inner, outer): each cell white (bit 1) or black (bit 0). A
one-ring code (IDs 0-19 of robots, 0-11 of landmarks: the markers printed before the split) has
both rings equal. See docs/markers.md for the drawings and the reasoning behind the sizes.

Layout of a robot marker, radii in metres (a landmark is the same drawing scaled by
``LANDMARK_DIAMETER / ROBOT_MARKER_DIAMETER`` with a black dot in its white centre)::

    0      .. 0.008   white centre            (landmark: black dot up to 0.00375 scaled)
    0.008  .. 0.013   inner black ring
    0.013  .. 0.01775 inner code ring: 14 cells of 360/14 deg, white = 1, black = 0
    0.01775.. 0.0225  outer code ring: 14 cells
    0.0225 .. 0.027   outer black ring
    0.027  .. 0.030   white margin (the card)

Code properties (checked exhaustively by tests/vision/test_markers.py), under every rotation of
the two rings together (a sector differs when either of its cells does):

* every code differs from each of its own non-trivial rotations in >= 4 sectors and >= 8 cells,
  so the rotation that matches best -- the heading -- is unambiguous even with a wrong sector;
* any two codes differ in >= 3 sectors and >= 6 cells (two-ring codes: >= 4 sectors from every
  code, >= 8 cells from every one-ring code): one misread sector still decodes to the right ID
  and two cannot produce another valid ID;
* every rotation of a code is the same ID (the table stores one representative per necklace);
* robot and landmark codes come from one table with these distances, and a landmark also has a
  black dot where a robot marker must be white, so the two can never be confused.

Bit ``k`` of a code (``k = 0`` is the first character of the string in the table) covers the
angles ``[k, k + 1) * 2 pi / CODE_BITS`` measured counter-clockwise from the marker's x axis,
which is the robot's heading; y is to the robot's left.

Shapes are returned as ``list[tuple[polygon (K, 2) float metres, reflectance float]]`` drawn in
list order (later shapes on top). Circles are dense polygons so a renderer only needs filled
polygons.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigurationError
from testbed.vision import code_table

#: Number of angular code sectors.
CODE_BITS = 14
#: Number of radial code rings (inner, outer); a one-ring code has both rings equal.
CODE_RINGS = 2

#: Printed diameter of a robot marker (outer edge of the white card), m. Fits a 70 mm E-puck.
ROBOT_MARKER_DIAMETER = 0.060
#: Printed diameter of a floor landmark (outer edge of its white card), m.
LANDMARK_DIAMETER = 0.080
#: Height of the robot-marker plane above the floor, m (top of an E-puck with its cap).
ROBOT_MARKER_HEIGHT = 0.053

#: Reflectance of the printed black and white.
BLACK = 0.05
WHITE = 0.92

# Radii as fractions of the card radius; identical for robot markers and landmarks.
CENTRE_FRACTION = 0.008 / 0.030
INNER_RING_FRACTION = 0.013 / 0.030
CODE_OUTER_FRACTION = 0.0225 / 0.030
#: Border between the inner and the outer code ring (the middle of the code band).
CODE_SPLIT_FRACTION = 0.01775 / 0.030
BLACK_OUTER_FRACTION = 0.027 / 0.030
#: Radius of the landmark's black centre dot, as a fraction of the card radius.
DOT_FRACTION = 0.00375 / 0.030

# The one-ring codes (both rings equal), never to change: 14-bit necklace representatives, min
# rotational Hamming distance 3 between codes and >= 4 between a code and its own rotations;
# sorted by number of black/white edges (more edges give a finer heading).
_LEGACY_ROBOT_CODES = (
    "00101010100111", "01010111011011", "00010110010101", "00100101001101",
    "01011010110111", "00000100110101", "00000101011001", "00000110101101",
    "00010001101101", "00011010111001", "00101001011111", "00101011110011",
    "00101100111101", "00000101010111", "00001011011011", "00001100101001",
    "00010010100011", "00010100110011", "00010111101011", "00100101111011",
)
_LEGACY_LANDMARK_CODES = (
    "00100110110111", "00101111101011", "00000101100011", "00000110111011",
    "00001000010111", "00001001111101", "00011110010011", "00000111000101",
    "00001101001111", "00001110100011", "00010001110111", "00011011100111",
)

#: Two-ring codes after the one-ring ones (testbed/vision/code_table.py): IDs 20.. and 12..
_ROBOT_CODES = _LEGACY_ROBOT_CODES + code_table.ROBOT_CODES
_LANDMARK_CODES = _LEGACY_LANDMARK_CODES + code_table.LANDMARK_CODES

#: Valid robot marker IDs.
ROBOT_IDS = tuple(range(len(_ROBOT_CODES)))
#: Valid landmark IDs (a separate numbering from the robots).
LANDMARK_IDS = tuple(range(len(_LANDMARK_CODES)))
#: Robot and landmark IDs printed before the second ring (their two rings are equal).
LEGACY_ROBOT_IDS = tuple(range(len(_LEGACY_ROBOT_CODES)))
LEGACY_LANDMARK_IDS = tuple(range(len(_LEGACY_LANDMARK_CODES)))

#: Shortest polygon edge, as vertices per full circle (contract: >= 96).
_VERTICES_PER_CIRCLE = 192


@dataclass(frozen=True)
class MarkerGeometry:
    """Radii (m) of one marker kind; ``dot`` is 0 for robot markers."""

    card: float
    black_outer: float
    code_outer: float
    code_split: float
    code_inner: float
    centre: float
    dot: float

    @classmethod
    def for_diameter(cls, diameter: float, with_dot: bool) -> "MarkerGeometry":
        r = diameter / 2.0
        return cls(
            card=r,
            black_outer=r * BLACK_OUTER_FRACTION,
            code_outer=r * CODE_OUTER_FRACTION,
            code_split=r * CODE_SPLIT_FRACTION,
            code_inner=r * INNER_RING_FRACTION,
            centre=r * CENTRE_FRACTION,
            dot=r * DOT_FRACTION if with_dot else 0.0,
        )


ROBOT_GEOMETRY = MarkerGeometry.for_diameter(ROBOT_MARKER_DIAMETER, with_dot=False)
LANDMARK_GEOMETRY = MarkerGeometry.for_diameter(LANDMARK_DIAMETER, with_dot=True)


def _bits(code: str) -> np.ndarray:
    """(CODE_RINGS, CODE_BITS) bool of a table entry: "inner:outer", or one ring for both."""
    inner, _, outer = code.partition(":")
    return np.array([[c == "1" for c in inner], [c == "1" for c in (outer or inner)]], dtype=bool)


def robot_marker_code(marker_id: int) -> np.ndarray:
    """Code cells (CODE_RINGS, CODE_BITS) bool of a robot marker: row 0 the inner ring, row 1 the
    outer; bit k covers [k, k+1) * 2 pi / CODE_BITS."""
    _check_id(marker_id, ROBOT_IDS, "robot marker")
    return _bits(_ROBOT_CODES[marker_id])


def landmark_code(landmark_id: int) -> np.ndarray:
    """Code cells (CODE_RINGS, CODE_BITS) bool of a landmark."""
    _check_id(landmark_id, LANDMARK_IDS, "landmark")
    return _bits(_LANDMARK_CODES[landmark_id])


def robot_code_table() -> np.ndarray:
    """All robot codes, (len(ROBOT_IDS), CODE_RINGS, CODE_BITS) bool; row i is robot ID i."""
    return np.array([_bits(c) for c in _ROBOT_CODES])


def landmark_code_table() -> np.ndarray:
    """All landmark codes, (len(LANDMARK_IDS), CODE_RINGS, CODE_BITS) bool; row i is landmark ID i."""
    return np.array([_bits(c) for c in _LANDMARK_CODES])


def _check_id(marker_id, valid: tuple, kind: str) -> None:
    if isinstance(marker_id, bool) or not isinstance(marker_id, (int, np.integer)) or int(marker_id) not in valid:
        raise ConfigurationError(
            f"{kind} ID {marker_id!r} does not exist; use an integer from {valid[0]} to {valid[-1]}"
        )


def _circle(radius: float) -> np.ndarray:
    angles = np.linspace(0.0, 2.0 * np.pi, _VERTICES_PER_CIRCLE, endpoint=False)
    return np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])


def _annular_sector(r_inner: float, r_outer: float, a_start: float, a_end: float) -> np.ndarray:
    """Simple polygon of an annulus piece between two angles (counter-clockwise)."""
    count = max(4, int(np.ceil(_VERTICES_PER_CIRCLE * (a_end - a_start) / (2.0 * np.pi))) + 1)
    angles = np.linspace(a_start, a_end, count)
    outer = np.column_stack([r_outer * np.cos(angles), r_outer * np.sin(angles)])
    inner = np.column_stack([r_inner * np.cos(angles[::-1]), r_inner * np.sin(angles[::-1])])
    return np.vstack([outer, inner])


def _white_runs(bits: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive 1 bits as (first, length), merged across the wrap-around."""
    n = len(bits)
    if bits.all():
        return [(0, n)]
    start = int(np.argmin(bits))  # a 0 bit: runs never wrap past it
    runs = []
    k = 0
    while k < n:
        idx = (start + k) % n
        if bits[idx]:
            length = 0
            while k < n and bits[(start + k) % n]:
                length += 1
                k += 1
            runs.append((idx, length))
        else:
            k += 1
    return runs


def _shapes(geometry: MarkerGeometry, cells: np.ndarray) -> list[tuple[np.ndarray, float]]:
    sector = 2.0 * np.pi / CODE_BITS
    shapes = [(_circle(geometry.card), WHITE), (_circle(geometry.black_outer), BLACK)]
    inner, outer = cells
    # Adjacent white cells are one polygon, so an anti-aliasing renderer leaves no seam: each
    # ring's white runs, then the runs white in both rings across the whole band, which covers
    # the border between the rings (a one-ring code is drawn as the whole band alone, exactly as
    # the markers printed before the second ring).
    bands = [] if (inner == outer).all() else [(inner, geometry.code_inner, geometry.code_split),
                                                (outer, geometry.code_split, geometry.code_outer)]
    bands.append((inner & outer, geometry.code_inner, geometry.code_outer))
    for bits, r_in, r_out in bands:
        for first, length in _white_runs(bits):
            shapes.append((_annular_sector(r_in, r_out, first * sector, (first + length) * sector), WHITE))
    shapes.append((_circle(geometry.centre), WHITE))
    if geometry.dot > 0:
        shapes.append((_circle(geometry.dot), BLACK))
    return shapes


def robot_marker_shapes(marker_id: int) -> list[tuple[np.ndarray, float]]:
    """Filled polygons of robot marker ``marker_id``, drawn in list order.

    Returns a list of ``(polygon (K, 2) float metres, reflectance in [0, 1])`` in the marker's
    own plane: origin at the marker centre, x along the robot's heading, y to its left.
    """
    return _shapes(ROBOT_GEOMETRY, robot_marker_code(marker_id))


def landmark_shapes(landmark_id: int) -> list[tuple[np.ndarray, float]]:
    """Filled polygons of floor landmark ``landmark_id`` (same format as robot_marker_shapes)."""
    return _shapes(LANDMARK_GEOMETRY, landmark_code(landmark_id))


def _turned(a: np.ndarray) -> np.ndarray:
    """(CODE_BITS, CODE_RINGS, CODE_BITS) code ``a`` (CODE_RINGS, CODE_BITS) turned by 0..CODE_BITS-1 sectors."""
    return np.stack([np.roll(a, k, axis=-1) for k in range(a.shape[-1])])


def rotational_distance(a: np.ndarray, b: np.ndarray) -> int:
    """Fewest differing cells between code ``a`` under any rotation and code ``b`` (both (CODE_RINGS, CODE_BITS))."""
    return int((_turned(a) != b[None]).sum(axis=(1, 2)).min())


def rotational_sector_distance(a: np.ndarray, b: np.ndarray) -> int:
    """Fewest differing sectors (either ring) between code ``a`` under any rotation and code ``b``."""
    return int((_turned(a) != b[None]).any(axis=1).sum(axis=1).min())
