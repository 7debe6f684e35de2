"""The printable sheets ``patterns/*.svg`` rasterised into one reflectance texture per card.

The sheets are written by the project as filled straight-line polygons (``M x y L ... Z``) in
millimetres, each card a white disc labelled ``robot ID k`` or ``landmark ID k`` below it, the
arrow above it pointing along the robot's forward direction (+x of the marker). The parser here
reads only those files, never the project's marker definitions, so a drawing error in the
sheets shows up as a detection failure instead of being reproduced.
"""

from __future__ import annotations

import functools
import os
import re

import cv2
import numpy as np

#: The folder with the printable sheets.
PATTERNS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "patterns")

#: Texture resolution (texels per mm): 0.05 mm, far below a camera pixel (>= 1 mm here).
TEXELS_PER_MM = 20
_SHIFT = 4  # sub-texel vertex precision of cv2.fillPoly (1/16 texel)

_PATH = re.compile(r'<path d="([^"]*)" fill="#([0-9a-fA-F]{6})"')
_LABEL = re.compile(r'<text x="([-\d.]+)" y="([-\d.]+)"[^>]*>(robot|landmark) ID (\d+)</text>')
_NUMBER = re.compile(r"[-+]?\d*\.?\d+(?:[eE][-+]?\d+)?")


class SheetError(ValueError):
    """A sheet does not have the structure this parser reads."""


def parse_path(d: str) -> np.ndarray:
    """Vertices (K, 2) mm of a path made of M, L and Z commands only."""
    if re.search(r"[^MLZ\d\s.,eE+-]", d):
        raise SheetError(f"path with commands other than M/L/Z: {d[:40]}...")
    values = np.array([float(v) for v in _NUMBER.findall(d)])
    if values.size % 2 or values.size < 6:
        raise SheetError(f"path with {values.size} numbers: {d[:40]}...")
    return values.reshape(-1, 2)


def parse_sheet(text: str) -> tuple[list[tuple[np.ndarray, float]], list[tuple[str, int, float, float]]]:
    """Filled polygons [(vertices (K, 2) mm, grey in [0, 1])] in drawing order and labels
    [(kind, id, x mm, y mm)] of one SVG sheet."""
    polygons = [(parse_path(d), int(colour[0:2], 16) / 255.0) for d, colour in _PATH.findall(text)]
    labels = [(kind, int(i), float(x), float(y)) for x, y, kind, i in _LABEL.findall(text)]
    return polygons, labels


class CardTexture:
    """One card of a sheet: reflectance fraction (0 ink .. 1 paper) over the card's own plane.

    Attributes:
        kind: "robot" or "landmark"; marker_id: its printed ID.
        radius: card radius (m), from the drawn card disc.
        image: (N, N) uint8 texture, 0 = ink, 255 = paper; outside the card it is paper too.
    """

    def __init__(self, kind: str, marker_id: int, centre_mm: np.ndarray, radius_mm: float,
                 polygons: list[tuple[np.ndarray, float]]):
        self.kind, self.marker_id = kind, marker_id
        self.radius = radius_mm * 1e-3
        half = radius_mm + 1.0
        n = int(np.ceil(2 * half * TEXELS_PER_MM))
        self.origin_mm = centre_mm - half  # sheet mm of texel (0, 0)'s outer corner
        image = np.full((n, n), 255, np.uint8)
        scale = TEXELS_PER_MM * (1 << _SHIFT)
        for vertices, grey in polygons:
            # texel (i, j) covers sheet mm origin + [j, j+1) / TEXELS_PER_MM: its centre is j + 0.5
            pts = np.round((vertices - self.origin_mm) * scale - 0.5 * (1 << _SHIFT)).astype(np.int32)
            cv2.fillPoly(image, [pts], int(round(grey * 255)), lineType=cv2.LINE_8, shift=_SHIFT)
        self.image = image
        self.centre_mm = centre_mm

    def texel_coordinates(self, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Texel coordinates (col, row) of points ``local`` (..., 2) m in the marker's own frame
        (x forward along the sheet's arrow, y to the left, seen from above)."""
        # the arrow points up the sheet (-y in SVG); left of forward is -x in SVG
        sx = self.centre_mm[0] - local[..., 1] * 1e3
        sy = self.centre_mm[1] - local[..., 0] * 1e3
        return ((sx - self.origin_mm[0]) * TEXELS_PER_MM - 0.5, (sy - self.origin_mm[1]) * TEXELS_PER_MM - 0.5)

    def sample(self, local: np.ndarray) -> np.ndarray:
        """Reflectance fraction (...,) in [0, 1] at points (..., 2) m, bilinear."""
        col, row = self.texel_coordinates(local)
        shape = col.shape
        n = col.size
        width = 4096  # (cv2.remap takes maps of fewer than 32767 rows and columns)
        rows = max(1, -(-n // width))
        mx = np.full(rows * width, -10.0, np.float32)
        my = np.full(rows * width, -10.0, np.float32)
        mx[:n], my[:n] = col.ravel(), row.ravel()
        out = cv2.remap(self.image, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=255)
        return out.ravel()[:n].reshape(shape).astype(np.float32) / 255.0


def _cards_of_sheet(path: str) -> list[CardTexture]:
    with open(path, encoding="utf-8") as handle:
        polygons, labels = parse_sheet(handle.read())
    # card discs: white polygons whose vertices are all at one distance from their mean
    discs = []
    for k, (v, grey) in enumerate(polygons):
        if grey < 0.99 or len(v) < 48:
            continue
        c = v.mean(axis=0)
        r = np.hypot(*(v - c).T)
        if r.min() > 0.995 * r.max() and r.max() > 20:
            discs.append((k, c, float(r.mean())))
    cards = []
    for kind, marker_id, x, y in labels:
        # the card is the disc just above its label
        above = [(np.hypot(c[0] - x, c[1] - y), k, c, r) for k, c, r in discs if c[1] < y and abs(c[0] - x) < 1.0]
        if not above:
            raise SheetError(f"{os.path.basename(path)}: no card above the label '{kind} ID {marker_id}'")
        _, k0, centre, radius = min(above, key=lambda item: item[0])
        # the polygons of this card: drawn after its disc, inside it
        members = [(v, g) for v, g in polygons[k0:] if np.hypot(*(v.mean(axis=0) - centre)) < radius
                   and np.hypot(*(v - centre).T).max() <= radius * 1.001]
        # the true vertex circle is a polygon inscribed in the circle; use the circumradius
        cards.append(CardTexture(kind, marker_id, centre, radius, members))
    return cards


@functools.lru_cache(maxsize=1)
def all_cards(folder: str = PATTERNS) -> dict[tuple[str, int], CardTexture]:
    """{("robot" | "landmark", id): CardTexture} from every robot-markers-*.svg and landmarks-*.svg."""
    cards: dict[tuple[str, int], CardTexture] = {}
    names = sorted(n for n in os.listdir(folder) if re.match(r"(robot-markers|landmarks)-\d+\.svg$", n))
    if not names:
        raise SheetError(f"no robot-markers-*.svg or landmarks-*.svg sheets in {folder}")
    for name in names:
        for card in _cards_of_sheet(os.path.join(folder, name)):
            cards[(card.kind, card.marker_id)] = card
    return cards


def card(kind: str, marker_id: int) -> CardTexture:
    """The texture of one printed card."""
    try:
        return all_cards()[(kind, int(marker_id))]
    except KeyError:
        raise SheetError(f"no {kind} card with ID {marker_id} on the sheets in {PATTERNS}") from None
