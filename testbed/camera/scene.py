"""What the camera looks at: the arena floor, its landmarks and the robots' bodies.

The marker and landmark drawings come only from ``testbed.vision.markers`` (the shapes interface:
filled polygons with a reflectance, in the marker's own plane), so a change of the design shows up
in the renderer and the printed sheets alike. :class:`MarkerShapes` wraps that interface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from testbed.errors import ConfigurationError
from testbed.vision import markers

Shapes = list  # list[tuple[np.ndarray (K, 2) metres, float reflectance]]


class MarkerShapes:
    """Robot-marker and landmark drawings, sizes and IDs from the marker design module."""

    def __init__(self) -> None:
        self.robot_marker_diameter = float(markers.ROBOT_MARKER_DIAMETER)
        self.landmark_diameter = float(markers.LANDMARK_DIAMETER)
        self.robot_marker_height = float(markers.ROBOT_MARKER_HEIGHT)
        self.robot_ids = tuple(int(i) for i in markers.ROBOT_IDS)
        self.landmark_ids = tuple(int(i) for i in markers.LANDMARK_IDS)
        self._cache: dict[tuple[str, int], Shapes] = {}

    def robot(self, marker_id: int) -> Shapes:
        """Polygons of robot marker ``marker_id`` (list of ((K,2) m, reflectance))."""
        return self._shapes(markers.robot_marker_shapes, "robot", marker_id)

    def landmark(self, landmark_id: int) -> Shapes:
        """Polygons of landmark ``landmark_id``."""
        return self._shapes(markers.landmark_shapes, "landmark", landmark_id)

    def _shapes(self, draw, kind: str, marker_id: int) -> Shapes:
        key = (kind, int(marker_id))
        if key not in self._cache:
            self._cache[key] = draw(int(marker_id))
        return self._cache[key]


@dataclass(frozen=True)
class Landmark:
    """A landmark printed on the floor: ID and pose (x, y m; heading rad) in the arena frame."""

    landmark_id: int
    x: float
    y: float
    heading: float = 0.0


def default_landmarks(arena_width: float = 1.0, arena_depth: float = 1.0,
                      inset: float = 0.05) -> tuple[Landmark, ...]:
    """Landmarks 0-3 in the arena's corners, centres ``inset`` m in from both walls.

    Counter-clockwise from the (+x, +y) corner: 0 at (+, +), 1 at (-, +), 2 at (-, -), 3 at (+, -).
    """
    hx = arena_width / 2 - inset
    hy = arena_depth / 2 - inset
    return (Landmark(0, hx, hy), Landmark(1, -hx, hy), Landmark(2, -hx, -hy), Landmark(3, hx, -hy))


@dataclass(frozen=True)
class RobotBody:
    """An E-puck as the camera sees it: a cylinder with the marker card on its top.

    Attributes:
        radius: body radius (m); the E-puck is 70 mm across.
        top_height: height of the top (m); the marker plane (``ROBOT_MARKER_HEIGHT``) is used
            when None.
        side_reflectance / top_reflectance: grey level of the body's side and top around the card.
        side_colour / top_colour: BGR reflectances used in colour images.
    """

    radius: float = 0.035
    top_height: float | None = None
    side_reflectance: float = 0.22
    top_reflectance: float = 0.30
    side_colour: tuple[float, float, float] = (0.20, 0.30, 0.18)
    top_colour: tuple[float, float, float] = (0.28, 0.32, 0.30)


@dataclass(frozen=True)
class Scene:
    """The static scene: arena, floor and landmarks, and how robots look.

    Attributes:
        arena_width, arena_depth: arena size along x and y (m), centred on the origin.
        floor_reflectance: grey level of the arena floor; ``surround_reflectance`` outside it.
        floor_colour, surround_colour: BGR reflectances for colour images.
        landmarks: the floor landmarks (their IDs must be landmark IDs of the design).
        body: robot body appearance.
    """

    arena_width: float = 1.0
    arena_depth: float = 1.0
    floor_reflectance: float = 0.62
    surround_reflectance: float = 0.45
    floor_colour: tuple[float, float, float] = (0.60, 0.62, 0.64)
    surround_colour: tuple[float, float, float] = (0.35, 0.42, 0.48)
    landmarks: tuple[Landmark, ...] = field(default_factory=default_landmarks)
    body: RobotBody = field(default_factory=RobotBody)

    def check(self, shapes: MarkerShapes) -> None:
        if not (self.arena_width > 0 and self.arena_depth > 0):
            raise ConfigurationError(
                f"arena size must be > 0 m, got {self.arena_width} x {self.arena_depth}")
        seen = set()
        for lm in self.landmarks:
            if lm.landmark_id not in shapes.landmark_ids:
                raise ConfigurationError(
                    f"landmark ID {lm.landmark_id} does not exist; use IDs "
                    f"{shapes.landmark_ids[0]}-{shapes.landmark_ids[-1]}")
            if lm.landmark_id in seen:
                raise ConfigurationError(f"landmark ID {lm.landmark_id} is placed twice; IDs must be unique")
            seen.add(lm.landmark_id)
        if not self.body.radius > 0:
            raise ConfigurationError(f"robot body radius must be > 0 m, got {self.body.radius}")

    def arena_outline(self, z: float = 0.0, step: float = 0.01) -> np.ndarray:
        """Points (M,3) along the arena's boundary at height z, about ``step`` m apart."""
        hx, hy = self.arena_width / 2, self.arena_depth / 2
        nx = max(2, int(math.ceil(self.arena_width / step)) + 1)
        ny = max(2, int(math.ceil(self.arena_depth / step)) + 1)
        xs = np.linspace(-hx, hx, nx)
        ys = np.linspace(-hy, hy, ny)
        pts = np.vstack([
            np.column_stack([xs, np.full(nx, -hy)]), np.column_stack([xs, np.full(nx, hy)]),
            np.column_stack([np.full(ny, -hx), ys]), np.column_stack([np.full(ny, hx), ys]),
        ])
        return np.column_stack([pts, np.full(len(pts), z)])


def place(polygon: np.ndarray, x: float, y: float, heading: float, z: float) -> np.ndarray:
    """World points (K,3) of a polygon (K,2) given in a marker's own plane at pose (x, y, heading)."""
    c, s = math.cos(heading), math.sin(heading)
    px = x + c * polygon[:, 0] - s * polygon[:, 1]
    py = y + s * polygon[:, 0] + c * polygon[:, 1]
    return np.column_stack([px, py, np.full(len(polygon), z)])
