"""Compiled kernels that lay out one control step's log rows (the columns of
:data:`testbed.loop.runlog.COMMAND_COLUMNS` and :func:`testbed.loop.runlog.detection_columns`)
in one call each, instead of a dozen small-array assignments per frame.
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


@njit(cache=True, nogil=True)
def fill_detection_row(row, frame, t_exposure, t_ready, t_control, seen, poses):
    """row (4 + 4N,): frame, t_exposure, t_ready, t_control, then per robot seen, x, y, heading."""
    row[0], row[1], row[2], row[3] = frame, t_exposure, t_ready, t_control
    for i in range(seen.shape[0]):
        row[4 + 4 * i] = 1.0 if seen[i] else 0.0
        row[5 + 4 * i], row[6 + 4 * i], row[7 + 4 * i] = poses[i, 0], poses[i, 1], poses[i, 2]
