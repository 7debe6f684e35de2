"""Compiled kernel that lays out one control step's command-log rows (columns of
:data:`testbed.loop.runlog.COMMAND_COLUMNS`), one row per robot, in one call instead of a dozen
small-array assignments per frame.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True)
def fill_command_rows(rows, frame, t_exposure, u, u_applied, vw, steps, saturated, stopped, sent):
    """rows (N, 16): frame, robot (1-based), t_exposure, u (2), u_applied (2), v, w, left, right,
    saturated, stopped, t_send; t_apply and delay are filled in when known (NaN until then)."""
    for i in range(rows.shape[0]):
        rows[i, 0] = frame
        rows[i, 1] = i + 1
        rows[i, 2] = t_exposure
        rows[i, 3], rows[i, 4] = u[i, 0], u[i, 1]
        rows[i, 5], rows[i, 6] = u_applied[i, 0], u_applied[i, 1]
        rows[i, 7], rows[i, 8] = vw[i, 0], vw[i, 1]
        rows[i, 9], rows[i, 10] = steps[i, 0], steps[i, 1]
        rows[i, 11] = 1.0 if saturated[i] else 0.0
        rows[i, 12] = 1.0 if stopped[i] else 0.0
        rows[i, 13] = sent[i]
        rows[i, 14] = rows[i, 15] = 0.0
