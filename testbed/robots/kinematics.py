"""Differential-drive kinematics of the E-puck, integrated exactly for constant wheel speeds.

A wheel command on the E-puck holds until the next one (the firmware has no acceleration ramp),
so between two commands the wheel speeds are constant and the robot moves on a circular arc.
Integrating that arc in closed form, rather than by Euler steps, makes the emulated robot's pose
independent of how often anyone looks at it.

With wheel ground speeds ``v_l, v_r`` (m/s) and axle length ``b`` (m)::

    v = (v_r + v_l) / 2,   w = (v_r - v_l) / b
    x(t)  = x0 + v t cos(th0 + w t / 2) sinc(w t / 2)
    y(t)  = y0 + v t sin(th0 + w t / 2) sinc(w t / 2)
    th(t) = th0 + w t

with ``sinc(a) = sin(a) / a``; this chord form is exact and stays accurate as ``w -> 0``.
The robot's control point ahead of the axle (the paper's ``r = 2.5 cm``) is the controller's
business; poses here are of the wheel-axis centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigurationError


@dataclass(frozen=True)
class RobotGeometry:
    """Physical constants of an E-puck (SI units; steps only for the motor's own resolution).

    steps_per_revolution: motor steps per wheel turn (20-step motor, 50:1 gear: 1000).
    wheel_diameter: m (e-puck.org: 41 mm).
    axle_length: distance between the wheel contact points, m (53 mm).
    body_radius: radius of the round body, m, used for walls, contacts and proximity (37 mm).
    """

    steps_per_revolution: int = 1000
    wheel_diameter: float = 0.041
    axle_length: float = 0.053
    body_radius: float = 0.037

    def __post_init__(self) -> None:
        for name in ("steps_per_revolution", "wheel_diameter", "axle_length", "body_radius"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigurationError(
                    f"robot geometry: {name} must be a positive number, got {value!r}"
                )

    @property
    def metres_per_step(self) -> float:
        """Ground distance of one motor step (about 0.129 mm for the E-puck)."""
        return math.pi * self.wheel_diameter / self.steps_per_revolution

    def steps_to_metres(self, steps_per_second):
        """Wheel rates in steps/s -> wheel ground speeds in m/s (any array shape)."""
        return np.asarray(steps_per_second, dtype=float) * self.metres_per_step

    def metres_to_steps(self, metres_per_second):
        """Wheel ground speeds in m/s -> wheel rates in steps/s (float, not rounded)."""
        return np.asarray(metres_per_second, dtype=float) / self.metres_per_step

    def body_velocity(self, v_left: float, v_right: float) -> tuple[float, float]:
        """Wheel ground speeds (m/s) -> (forward speed m/s, turn rate rad/s, counter-clockwise)."""
        return 0.5 * (v_right + v_left), (v_right - v_left) / self.axle_length

    def wheel_speeds(self, v: float, w: float) -> tuple[float, float]:
        """(forward speed m/s, turn rate rad/s) -> wheel ground speeds (v_left, v_right) in m/s."""
        half = 0.5 * w * self.axle_length
        return v - half, v + half


def _sinc(a: float) -> float:
    if abs(a) < 1e-4:
        # Taylor series: sin(a)/a = 1 - a^2/6 + a^4/120; exact to double precision here.
        a2 = a * a
        return 1.0 - a2 / 6.0 + a2 * a2 / 120.0
    return math.sin(a) / a


def integrate_arc(x: float, y: float, heading: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
    """Pose after ``dt`` seconds at constant forward speed ``v`` (m/s) and turn rate ``w`` (rad/s).

    Exact for any ``dt`` (the arc in closed form, see the module docstring). Heading is not
    wrapped, so that it stays continuous across many turns.
    """
    half = 0.5 * w * dt
    # _sinc(half) written out: the world's hottest line, called for every robot at every time
    # asked (the same operations in the same order, so the same bits)
    if abs(half) < 1e-4:
        a2 = half * half
        chord = v * dt * (1.0 - a2 / 6.0 + a2 * a2 / 120.0)
    else:
        chord = v * dt * (math.sin(half) / half)
    mid = heading + half
    return x + chord * math.cos(mid), y + chord * math.sin(mid), heading + w * dt


def integrate_arcs(poses, v, w, dt):
    """Vectorised :func:`integrate_arc` over all robots.

    poses: (N, 3) [x, y, heading]; v, w: (N,) forward speeds (m/s) and turn rates (rad/s);
    dt: scalar or (N,) durations (s). Returns the new poses, (N, 3).
    """
    poses = np.asarray(poses, dtype=float)
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    half = 0.5 * w * dt
    chord = v * dt * np.sinc(half / np.pi)  # numpy's sinc is sin(pi x)/(pi x)
    mid = poses[:, 2] + half
    out = np.empty_like(poses)
    out[:, 0] = poses[:, 0] + chord * np.cos(mid)
    out[:, 1] = poses[:, 1] + chord * np.sin(mid)
    out[:, 2] = poses[:, 2] + w * dt
    return out


def wrap_angle(angle):
    """Wrap angles (scalar or array) to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def arc_bounding_box(x: float, y: float, heading: float, v: float, w: float, dt: float) -> tuple[float, float, float, float]:
    """Smallest axis-aligned box (x_min, x_max, y_min, y_max) holding the whole arc of ``dt`` s.

    Used to decide in closed form whether a segment can touch an arena wall.
    """
    x1, y1, _ = integrate_arc(x, y, heading, v, w, dt)
    xs = [x, x1]
    ys = [y, y1]
    sweep = w * dt
    if abs(sweep) > 1e-9 and v != 0.0:
        radius = v / w
        cx = x - radius * math.sin(heading)
        cy = y + radius * math.cos(heading)
        lo, hi = (heading, heading + sweep) if sweep > 0 else (heading + sweep, heading)
        if hi - lo >= 2.0 * math.pi:
            r = abs(radius)
            return cx - r, cx + r, cy - r, cy + r
        # Extremes of x = cx + R sin(th), y = cy - R cos(th) lie at multiples of pi/2.
        k = math.ceil(lo / (0.5 * math.pi))
        while k * 0.5 * math.pi <= hi:
            th = k * 0.5 * math.pi
            xs.append(cx + radius * math.sin(th))
            ys.append(cy - radius * math.cos(th))
            k += 1
    return min(xs), max(xs), min(ys), max(ys)
