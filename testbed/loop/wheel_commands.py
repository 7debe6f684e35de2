"""Compiled kernel of one control step's drive mapping: desired control-point velocities to
whole wheel steps/s and back to what the robots will execute, every robot in one call.

It computes exactly what :mod:`testbed.loop.drive`'s NumPy functions compute one after another
(``h_mapping`` (Sec. V-B), ``saturate``, ``wheel_steps`` with the e-puck1 timer choice,
``steps_to_vw`` and ``inverse_h_mapping`` (eq. 13)); those stay as the readable reference the
tests pin this kernel against. For 4 robots NumPy spends ~1-5 us of call overhead on each of its
~60 small-array operations; the kernel does the same arithmetic in one compiled loop.

Arrays: u (N, 2) m/s (non-finite values taken as ``np.nan_to_num`` takes them); headings (N,)
rad; previous_vw (N, 2) [v m/s, w rad/s], updated in place; stopped (N,) bool; outputs steps
(N, 2) int64, vw (N, 2), u_applied (N, 2), saturated (N,) bool.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: The e-puck1 step timer counts 0.1 ms ticks (see :func:`testbed.loop.drive.epuck1_rates`).
TICKS_PER_SECOND = 10000.0


@njit(cache=True, nogil=True)
def _epuck1_rate(command: float) -> float:
    magnitude = abs(command)
    if magnitude <= 0.0:
        return 0.0
    period = math.floor(TICKS_PER_SECOND / max(magnitude, 1.0))
    return math.copysign(TICKS_PER_SECOND / period, command)


@njit(cache=True, nogil=True)
def _finite(value: float) -> float:
    """``np.nan_to_num`` of one value: NaN -> 0, +-inf -> the largest finite float."""
    if math.isnan(value):
        return 0.0
    if math.isinf(value):
        return math.copysign(1.7976931348623157e308, value)
    return value


@njit(cache=True, nogil=True)
def _clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


@njit(cache=True, nogil=True)
def _whole_command(wanted: float, max_steps: float, quantised: bool) -> float:
    """The whole command for a wanted rate (steps/s): rounded, or for an e-puck1 the one of
    rounded and fastest-of-the-nearest-tick-period whose real rate is closer."""
    plain = _clip(np.rint(wanted), -max_steps, max_steps)
    if not quantised:
        return plain
    period = max(np.rint(TICKS_PER_SECOND / max(abs(wanted), 1e-9)), 1.0)
    timed = _clip(np.sign(wanted) * math.floor(TICKS_PER_SECOND / period), -max_steps, max_steps)
    if abs(_epuck1_rate(timed) - wanted) < abs(_epuck1_rate(plain) - wanted):
        return timed
    return plain


@njit(cache=True, nogil=True)
def map_wheel_commands(u, headings, previous_vw, stopped, dt, limits, geometry, quantised,
                       steps, vw_out, u_applied, saturated):
    """One drive step for every robot (see the module docstring); writes the four outputs.

    limits (5,): max_speed, max_angular_speed, max_acceleration, max_angular_acceleration,
    max_wheel_steps; geometry (3,): control point r, axle length, metres per step; quantised
    (N,) bool: the robot runs the e-puck1 step timer.
    ``previous_vw`` becomes this step's continuous (limited, unrounded) command.
    """
    max_v, max_w, acc_v, acc_w, max_steps = limits[0], limits[1], limits[2], limits[3], limits[4]
    r, axle, metres_per_step = geometry[0], geometry[1], geometry[2]
    span = max(dt, 0.0)
    step_v, step_w = acc_v * span, acc_w * span
    v_per_step, w_per_step = metres_per_step / 2.0, metres_per_step / axle
    for i in range(u.shape[0]):
        th = headings[i] if math.isfinite(headings[i]) else 0.0  # a robot never seen yet: 0 rad
        c, s = math.cos(th), math.sin(th)
        ux, uy = _finite(u[i, 0]), _finite(u[i, 1])
        v = c * ux + s * uy                       # [v, w] = H(th) u, Sec. V-B
        w = (c * uy - s * ux) / r
        ratio = max(abs(v) / max_v, abs(w) / max_w)
        limited = ratio > 1.0 + 1e-9
        scale = max(ratio, 1.0)
        v, w = v / scale, w / scale               # speed limit keeps the turning radius
        dv, dw = v - previous_vw[i, 0], w - previous_vw[i, 1]
        if abs(dv) > step_v + 1e-12 or abs(dw) > step_w + 1e-12:
            limited = True
        v = previous_vw[i, 0] + _clip(dv, -step_v, step_v)
        w = previous_vw[i, 1] + _clip(dw, -step_w, step_w)
        if stopped[i]:
            v, w, limited = 0.0, 0.0, False
        previous_vw[i, 0], previous_vw[i, 1] = v, w
        saturated[i] = limited
        half_turn = (axle / 2.0) * w
        left = (v - half_turn) / metres_per_step
        right = (v + half_turn) / metres_per_step
        peak = max(abs(left), abs(right))
        fit = min(1.0, max_steps / max(peak, 1e-12))   # both wheels scaled: radius kept
        left, right = left * fit, right * fit
        left = _whole_command(left, max_steps, quantised[i])
        right = _whole_command(right, max_steps, quantised[i])
        steps[i, 0], steps[i, 1] = np.int64(left), np.int64(right)
        if quantised[i]:
            left, right = _epuck1_rate(left), _epuck1_rate(right)
        v_real = left * v_per_step + right * v_per_step
        w_real = right * w_per_step - left * w_per_step
        vw_out[i, 0], vw_out[i, 1] = v_real, w_real
        rw = r * w_real                            # u = H(th)^-1 [v, w], eq. 13
        u_applied[i, 0] = c * v_real - s * rw
        u_applied[i, 1] = s * v_real + c * rw


@njit(cache=True, nogil=True)
def control_point_poses(poses, r, out):
    """Control points p^ = p + r [cos th, sin th] (Sec. V-B) with their headings: poses (N, 3)
    [x, y, heading] -> out (N, 3) [x^, y^, heading]; rows with NaN become 0 (robots never
    seen, which are stopped anyway)."""
    for i in range(poses.shape[0]):
        x, y, th = poses[i, 0], poses[i, 1], poses[i, 2]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            x = x if math.isfinite(x) else 0.0
            y = y if math.isfinite(y) else 0.0
            th = th if math.isfinite(th) else 0.0
        out[i, 0] = x + r * math.cos(th)
        out[i, 1] = y + r * math.sin(th)
        out[i, 2] = th
