"""Compiled kernels of the host's dead reckoning (:class:`testbed.loop.estimator.PoseEstimator`):
the heading each robot will have when a command reaches it, and how much command history is
still needed. For 4 robots and ~20 commands NumPy's per-call overhead was most of the cost.

Arrays: times (K, N) expected apply times of the commands in force one after another (rows
``start:end`` of the estimator's buffers); vw (K, N, 2) their [v m/s, w rad/s]; headings,
seen_at (N,).
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, nogil=True)
def predict_headings(headings, seen_at, times, vw, start, end, targets, out):
    """``out[n]`` = heading last seen plus the turns commanded between the sighting and
    ``targets[n]`` (each command acts from its apply time until the next one's)."""
    for n in range(headings.shape[0]):
        target = targets[n]
        since = seen_at[n] if math.isfinite(seen_at[n]) else target
        turned = 0.0
        for k in range(start, end):
            until = times[k + 1, n] if k + 1 < end else math.inf
            lo = min(max(times[k, n], since), target)
            hi = min(max(until, since), target)
            turned += vw[k, n, 1] * (hi - lo)
        out[n] = headings[n] + turned


@njit(cache=True, nogil=True)
def first_needed_command(times, start, end, seen_at, horizon):
    """Index of the oldest command still needed: one that may be in force at some robot's last
    sighting (robots never seen need none), and none older than ``horizon`` s before the newest
    command's latest apply time; at least two commands are kept."""
    newest_apply = -math.inf
    for n in range(times.shape[1]):
        newest_apply = max(newest_apply, times[end - 1, n])
    oldest = math.inf
    for n in range(seen_at.shape[0]):
        if math.isfinite(seen_at[n]) and seen_at[n] < oldest:
            oldest = seen_at[n]
    oldest = max(oldest, newest_apply - horizon)
    while end - start > 2:
        for n in range(times.shape[1]):
            if times[start + 1, n] > oldest:
                return start
        start += 1
    return start


@njit(cache=True, nogil=True)
def predict_poses(poses, seen_at, times, vw, start, end, rows, t, out):
    """``out[n]`` for each robot n in ``rows``: its last seen pose advanced along the exact arcs
    (:func:`testbed.robots.kinematics.integrate_arcs`) of the commands in force between its
    sighting and ``t``; poses, out (N, 3)."""
    for n in rows:
        since = seen_at[n] if math.isfinite(seen_at[n]) else t
        x, y, th = poses[n, 0], poses[n, 1], poses[n, 2]
        for k in range(start, end):
            until = times[k + 1, n] if k + 1 < end else math.inf
            duration = min(max(until, since), t) - min(max(times[k, n], since), t)
            if duration > 0.0:
                v, w = vw[k, n, 0], vw[k, n, 1]
                half = 0.5 * w * duration
                sinc = math.sin(half) / half if half != 0.0 else 1.0
                chord = v * duration * sinc
                mid = th + half
                x += chord * math.cos(mid)
                y += chord * math.sin(mid)
                th += w * duration
        out[n, 0], out[n, 1], out[n, 2] = x, y, th
