"""Compiled kernel of the ``--vision ideal`` stand-in's detections: true poses at mid-exposure
plus noise, every robot in one call (:class:`testbed.loop.standins.IdealVision`).

Arrays: poses_start, poses_end, out (N, 3) [x, y, heading]; noise (3N,) standard normal draws,
the first 2N for positions (robot-major, x then y), the last N for headings; seen (N,) bool.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, nogil=True)
def ideal_detections(poses_start, poses_end, noise, position_noise, heading_noise, seen, out):
    """Mid-exposure poses (the heading halfway along the shorter turn) plus ``noise`` scaled by
    the standard deviations; rows of robots not ``seen`` are NaN."""
    n = poses_start.shape[0]
    for i in range(n):
        if not seen[i]:
            out[i, 0] = out[i, 1] = out[i, 2] = math.nan
            continue
        turn = poses_end[i, 2] - poses_start[i, 2]
        turn = math.atan2(math.sin(turn), math.cos(turn))
        out[i, 0] = (poses_start[i, 0] + poses_end[i, 0]) / 2 + position_noise * noise[2 * i]
        out[i, 1] = (poses_start[i, 1] + poses_end[i, 1]) / 2 + position_noise * noise[2 * i + 1]
        out[i, 2] = poses_start[i, 2] + turn / 2 + heading_noise * noise[2 * n + i]
