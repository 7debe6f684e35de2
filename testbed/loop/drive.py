"""From desired control-point velocities to whole wheel steps/s, all robots at once.

The paper (Section V-B) controls the point p^ = p + r [cos th, sin th] a distance r ahead of the
wheel axle, whose velocity u is reached exactly by the unicycle inputs

    [v, w]^T = H(th) u,    H(th) = [[cos th, sin th], [-sin th / r, cos th / r]]   (Sec. V-B)

Real robots also limit speed and acceleration (5 cm/s and 2.5 cm/s^2 in the paper) and take
whole steps/s within the firmware limit. :class:`DriveMapper` applies all of it and returns the
control-point velocity the robots will really execute, which is what the predictor must
integrate (eq. 3).

Arrays: poses (N, 3) [x, y, heading]; u (N, 2) [ux, uy] m/s; vw (N, 2) [v m/s, w rad/s];
steps (N, 2) int [left, right] steps/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.errors import ConfigurationError
from testbed.loop.scenario import LimitsSpec
from testbed.loop.wheel_commands import map_wheel_commands
from testbed.robots.kinematics import RobotGeometry


def control_points(poses: np.ndarray, r: float) -> np.ndarray:
    """Control points p^ = p + r [cos th, sin th] (Sec. V-B) of poses (N, 3) -> (N, 2)."""
    poses = np.asarray(poses, dtype=float)
    return poses[:, :2] + r * np.column_stack((np.cos(poses[:, 2]), np.sin(poses[:, 2])))


def h_mapping(u: np.ndarray, headings: np.ndarray, r: float) -> np.ndarray:
    """[v, w] = H(th) u (Sec. V-B): u (N, 2) control-point velocities -> vw (N, 2)."""
    c, s = np.cos(headings), np.sin(headings)
    out = np.empty_like(u, dtype=float)
    out[:, 0] = c * u[:, 0] + s * u[:, 1]
    out[:, 1] = (c * u[:, 1] - s * u[:, 0]) / r
    return out


def inverse_h_mapping(vw: np.ndarray, headings: np.ndarray, r: float) -> np.ndarray:
    """u = H(th)^-1 [v, w] (eq. 13): vw (N, 2) -> control-point velocities (N, 2)."""
    c, s = np.cos(headings), np.sin(headings)
    v, rw = vw[:, 0], r * vw[:, 1]
    out = np.empty_like(vw, dtype=float)
    out[:, 0] = c * v - s * rw
    out[:, 1] = s * v + c * rw
    return out


def saturate(vw: np.ndarray, previous_vw: np.ndarray, dt: float, limits: LimitsSpec) -> tuple[np.ndarray, np.ndarray]:
    """Clip speed and acceleration: returns (vw (N, 2), saturated (N,) bool).

    The acceleration limit is applied to the change from the previous command over ``dt``.
    Speed limits scale v and w together, so the turning radius, and hence the direction of the
    control point's velocity, is kept.
    """
    speed_limits = np.array([limits.max_speed, limits.max_angular_speed])
    ratio = np.max(np.abs(vw) / speed_limits, axis=1)
    speed_limited = ratio > 1.0 + 1e-9
    vw = vw / np.maximum(ratio, 1.0)[:, None]
    max_step = np.array([limits.max_acceleration, limits.max_angular_acceleration]) * max(dt, 0.0)
    step = vw - previous_vw
    accel_limited = np.any(np.abs(step) > max_step + 1e-12, axis=1)
    return previous_vw + np.clip(step, -max_step, max_step), speed_limited | accel_limited


def wheel_steps(vw: np.ndarray, geometry: RobotGeometry, max_steps: int,
                quantised: bool | np.ndarray = False) -> np.ndarray:
    """Whole wheel speeds (N, 2) int [left, right] steps/s for vw (N, 2), within +-max_steps.

    When a wheel would exceed the limit both wheels are scaled, keeping the turning radius.
    ``quantised`` (bool, or (N,) bool per robot): pick the commands an e-puck1 runs closest to
    the wanted rates.
    """
    half_turn = (geometry.axle_length / 2.0) * vw[:, 1:2]
    wheels = (vw[:, 0:1] + np.array([-1.0, 1.0]) * half_turn) / geometry.metres_per_step
    peak = np.max(np.abs(wheels), axis=1, keepdims=True)
    wheels *= np.minimum(1.0, max_steps / np.maximum(peak, 1e-12))
    plain = np.clip(np.rint(wheels), -max_steps, max_steps).astype(np.int64)
    quantised = np.asarray(quantised, dtype=bool)
    if not quantised.any():
        return plain
    return np.where(quantised.reshape(-1, 1), epuck1_commands(wheels, max_steps), plain)


def epuck1_rates(steps: np.ndarray) -> np.ndarray:
    """Step rates (steps/s) an e-puck1 really runs for whole commands: its step timer counts
    0.1 ms ticks, so a command v runs at 10000 / floor(10000 / |v|) (700 runs at 714.3)."""
    steps = np.asarray(steps, dtype=float)
    magnitude = np.abs(steps)
    periods = np.floor(10000.0 / np.maximum(magnitude, 1.0))
    return np.where(magnitude > 0, np.sign(steps) * 10000.0 / periods, 0.0)


def epuck1_commands(wanted: np.ndarray, max_steps: int) -> np.ndarray:
    """Whole commands (N, 2) whose e-puck1 rates come closest to the wanted rates (steps/s)."""
    plain = np.clip(np.rint(wanted), -max_steps, max_steps)
    # the fastest command of the tick period nearest the wanted rate
    periods = np.maximum(np.rint(10000.0 / np.maximum(np.abs(wanted), 1e-9)), 1.0)
    timed = np.clip(np.sign(wanted) * np.floor(10000.0 / periods), -max_steps, max_steps)
    better = np.abs(epuck1_rates(timed) - wanted) < np.abs(epuck1_rates(plain) - wanted)
    return np.where(better, timed, plain).astype(np.int64)


def steps_to_vw(steps: np.ndarray, geometry: RobotGeometry) -> np.ndarray:
    """Unicycle inputs vw (N, 2) that whole wheel speeds (N, 2) steps/s really produce."""
    m = geometry.metres_per_step
    return steps @ np.array([[m / 2.0, -m / geometry.axle_length], [m / 2.0, m / geometry.axle_length]])


@dataclass
class DriveCommand:
    """One control step's output for all robots."""

    steps: np.ndarray        # (N, 2) int, left/right steps/s to send
    vw: np.ndarray           # (N, 2) unicycle inputs the steps produce
    u_applied: np.ndarray    # (N, 2) control-point velocity the robots will execute
    saturated: np.ndarray    # (N,) bool: a speed or acceleration limit was active


class DriveMapper:
    """H mapping, saturation and steps conversion with the previous command kept for the
    acceleration limit (one instance per run). ``quantised``: bool for every robot or (N,) bool
    per robot (see :func:`testbed.robots.firmware.quantised_per_robot`): the robot is of the
    e-puck1 family, whose step timer runs a command at a slightly different rate; commands are
    chosen for it and the applied velocity is the rate they really run.

    ``map(u, headings, dt, stopped)`` -> :class:`DriveCommand`; ``stopped`` (N,) bool robots get 0
    at once (a stop is never rate limited: it is the safe command).
    """

    def __init__(self, n_robots: int, limits: LimitsSpec, control_point: float,
                 geometry: RobotGeometry | None = None, quantised: bool | np.ndarray = False) -> None:
        quantised = np.asarray(quantised, dtype=bool)
        if quantised.ndim == 0:
            quantised = np.full(n_robots, bool(quantised))
        if quantised.shape != (n_robots,):
            raise ConfigurationError(f"quantised: give one flag or one per robot ({n_robots}), got shape "
                                     f"{quantised.shape}")
        self.quantised = quantised
        self.limits = limits
        self.r = control_point
        self.geometry = geometry or RobotGeometry()
        self.previous_vw = np.zeros((n_robots, 2))
        self._limits = np.array([limits.max_speed, limits.max_angular_speed, limits.max_acceleration,
                                 limits.max_angular_acceleration, float(limits.max_wheel_steps)])
        self._geometry = np.array([control_point, self.geometry.axle_length, self.geometry.metres_per_step])
        self._no_stops = np.zeros(n_robots, dtype=bool)

    def map(self, u: np.ndarray, headings: np.ndarray, dt: float, stopped: np.ndarray | None = None) -> DriveCommand:
        u = np.asarray(u, dtype=float)  # non-finite entries are taken as np.nan_to_num takes them
        n = len(u)
        steps = np.empty((n, 2), dtype=np.int64)
        vw = np.empty((n, 2))
        u_applied = np.empty((n, 2))
        saturated = np.empty(n, dtype=bool)
        # The acceleration limit follows the continuous command (the kernel keeps it in
        # previous_vw): measured from the rounded one it could never climb over a rounding step
        # larger than one period's allowed change.
        map_wheel_commands(u, np.asarray(headings, dtype=float), self.previous_vw,
                           self._no_stops if stopped is None else np.asarray(stopped, dtype=bool), float(dt),
                           self._limits,
                           self._geometry, self.quantised, steps, vw, u_applied, saturated)
        return DriveCommand(steps=steps, vw=vw, u_applied=u_applied, saturated=saturated)

    def map_reference(self, u: np.ndarray, headings: np.ndarray, dt: float,
                      stopped: np.ndarray | None = None) -> DriveCommand:
        """:meth:`map` written with the NumPy functions of this module (the kernel's reference)."""
        u = np.asarray(u, dtype=float)
        if not np.all(np.isfinite(u)):
            u = np.nan_to_num(u)
        vw, saturated = saturate(h_mapping(u, headings, self.r), self.previous_vw, dt, self.limits)
        if stopped is not None and stopped.any():
            vw[stopped] = 0.0
            saturated = saturated & ~stopped
        steps = wheel_steps(vw, self.geometry, self.limits.max_wheel_steps, self.quantised)
        vw_real = steps_to_vw(np.where(self.quantised[:, None], epuck1_rates(steps), steps), self.geometry)
        self.previous_vw = vw
        return DriveCommand(steps=steps, vw=vw_real, u_applied=inverse_h_mapping(vw_real, headings, self.r),
                            saturated=saturated)

    def reset(self) -> None:
        self.previous_vw[:] = 0.0
