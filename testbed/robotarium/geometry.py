"""The Robotarium's arena and robots mapped onto the testbed's arena and E-pucks.

A Robotarium script keeps its own coordinates: a 3.2 m x 2 m arena centred on the origin
(``boundaries = [-1.6, -1, 3.2, 2]``), x to the right, y up, headings from the x axis, the same
conventions as the testbed's arena frame. The testbed's arena (width W, depth D, also centred on
the origin) holds it scaled by ``scale = min(W / 3.2, D / 2)``: a position p becomes
``scale * p``, a linear speed v becomes ``scale * v``, headings and angular speeds are kept.

Arrays: Robotarium poses are 3xN (its convention), testbed poses (N, 3); Robotarium inputs
``dxu`` 2xN [v m/s, w rad/s], testbed inputs vw (N, 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigurationError

#: The Robotarium's arena: lower-left corner x, y, width, height (m).
BOUNDARIES = (-1.6, -1.0, 3.2, 2.0)
#: The Robotarium's robot and its limits (its simulator's constants).
TIME_STEP = 0.033
ROBOT_DIAMETER = 0.11
WHEEL_RADIUS = 0.016
BASE_LENGTH = 0.105
MAX_LINEAR_VELOCITY = 0.2
MAX_ANGULAR_VELOCITY = 2 * (WHEEL_RADIUS / ROBOT_DIAMETER) * (MAX_LINEAR_VELOCITY / WHEEL_RADIUS)
MAX_WHEEL_VELOCITY = MAX_LINEAR_VELOCITY / WHEEL_RADIUS


@dataclass(frozen=True)
class ArenaMap:
    """Robotarium coordinates <-> the testbed's arena of ``width`` x ``height`` metres."""

    width: float
    height: float

    def __post_init__(self) -> None:
        if not (self.width > 0 and self.height > 0):
            raise ConfigurationError(f"arena {self.width} x {self.height} m: give a positive width and depth, "
                                     "e.g. --arena 1.6x1.0")

    @property
    def scale(self) -> float:
        """Testbed metres per Robotarium metre (the whole Robotarium arena fits, centred)."""
        return min(self.width / BOUNDARIES[2], self.height / BOUNDARIES[3])

    def poses_to_testbed(self, poses: np.ndarray) -> np.ndarray:
        """Robotarium poses 3xN -> testbed poses (N, 3)."""
        p = np.array(poses, dtype=float).T.copy()
        p[:, :2] *= self.scale
        return p

    def poses_to_robotarium(self, poses: np.ndarray) -> np.ndarray:
        """Testbed poses (N, 3) -> Robotarium poses 3xN (headings wrapped to (-pi, pi])."""
        p = np.array(poses, dtype=float).T.copy()
        p[:2] /= self.scale
        p[2] = np.arctan2(np.sin(p[2]), np.cos(p[2]))
        return p

    def inputs_to_testbed(self, dxu: np.ndarray) -> np.ndarray:
        """Robotarium inputs 2xN [v, w] -> testbed vw (N, 2): v scaled, w kept."""
        vw = np.array(dxu, dtype=float).T.copy()
        vw[:, 0] *= self.scale
        return vw

    def inputs_to_robotarium(self, vw: np.ndarray) -> np.ndarray:
        """Testbed vw (N, 2) -> Robotarium inputs 2xN."""
        dxu = np.array(vw, dtype=float).T.copy()
        dxu[0] /= self.scale
        return dxu


def parse_arena(text: str) -> tuple[float, float]:
    """``"1.6x1.0"`` -> (1.6, 1.0) metres."""
    try:
        w, h = (float(part) for part in text.lower().split("x"))
    except ValueError:
        raise ConfigurationError(f"--arena {text!r}: write WIDTHxDEPTH in metres, e.g. --arena 1.6x1.0") from None
    return w, h


def uni_to_wheels(dxu: np.ndarray) -> np.ndarray:
    """The Robotarium robot's wheel speeds 2xN (rad/s, left and right) for inputs 2xN [v, w],
    computed in the order of operations of its simulator, so a check at the limit counts alike."""
    dxu = np.asarray(dxu, dtype=float)
    scale = 1 / (2 * WHEEL_RADIUS)
    return np.vstack((scale * (2 * dxu[0] - BASE_LENGTH * dxu[1]), scale * (2 * dxu[0] + BASE_LENGTH * dxu[1])))


@dataclass
class ChecksCount:
    """The Robotarium's end-of-script checks, counted the way its simulator counts them at every
    ``step()``: one per robot outside the boundaries, one per pair of robots closer than the
    robot diameter, one per step in which some wheel speed exceeds the limit."""

    boundary: int = 0
    collision: int = 0
    actuator: int = 0
    iterations: int = 0

    def add(self, poses: np.ndarray, dxu: np.ndarray | None) -> None:
        """One step: poses 3xN and the inputs 2xN set for it (Robotarium coordinates)."""
        self.iterations += 1
        x, y = poses[0], poses[1]
        b = BOUNDARIES
        self.boundary += int(np.count_nonzero((x < b[0]) | (x > b[0] + b[2]) | (y < b[1]) | (y > b[1] + b[3])))
        n = len(x)
        if n > 1:
            dx = x[:, None] - x
            dy = y[:, None] - y
            # pairs j < k within the diameter (the diagonal, every robot with itself, is taken out)
            self.collision += (int(np.count_nonzero(np.hypot(dx, dy) <= ROBOT_DIAMETER)) - n) // 2
        if dxu is not None:
            v, w = dxu[0], dxu[1]
            scale = 1 / (2 * WHEEL_RADIUS)
            if (np.abs(scale * (2 * v - BASE_LENGTH * w)) > MAX_WHEEL_VELOCITY).any() or \
                    (np.abs(scale * (2 * v + BASE_LENGTH * w)) > MAX_WHEEL_VELOCITY).any():
                self.actuator += 1

    def lines(self) -> list[str]:
        """The checks in the words of the Robotarium's ``call_at_scripts_end``."""
        out = []
        if self.boundary:
            out.append(f"Simulation had {self.boundary} iteration(s) robots were outside the boundaries.")
        if self.collision:
            out.append(f"Simulation had {self.collision} iteration(s) where robots collided.")
        if self.actuator:
            out.append(f"Simulation had {self.actuator} iteration(s) where the actuator limits were exceeded.")
        return out or ["No errors in your simulation! Acceptance of your experiment is likely!"]

    def as_dict(self) -> dict:
        return {"boundary": self.boundary, "collision": self.collision, "actuator": self.actuator,
                "iterations": self.iterations}
