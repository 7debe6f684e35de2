"""Compiled update of the localiser's track table (one row per tracked robot marker).

The same numbers as the array code of ``testbed.vision.localiser._Tracks.updated`` (its
reference, tested against it) in one loop: with a handful of robots, the dozen array
operations of that code cost more than the tracking windows' own bookkeeping should.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def updated_tracks(old_ids, old_centres, old_velocities, ids, centres, shapes):
    """The track table of the robots seen now, IDs ascending.

    old_ids (N,) ascending, old_centres (N, 2), old_velocities (N, 2) px per frame; the robots
    seen now: ids (K,) distinct, centres (K, 2), shapes (K, 3). A robot tracked before gets
    velocity 0.5 (its displacement) + 0.5 (its old velocity), a new one zero. Returns ids (K,),
    centres (K, 2), shapes (K, 3), velocities (K, 2).
    """
    order = np.argsort(ids, kind="mergesort")
    k = ids.shape[0]
    out_ids = np.empty(k, np.int64)
    out_c = np.empty((k, 2))
    out_s = np.empty((k, 3))
    out_v = np.zeros((k, 2))
    n_old = old_ids.shape[0]
    row = 0
    for r in range(k):
        i = order[r]
        out_ids[r] = ids[i]
        out_c[r, 0], out_c[r, 1] = centres[i, 0], centres[i, 1]
        out_s[r, 0], out_s[r, 1], out_s[r, 2] = shapes[i, 0], shapes[i, 1], shapes[i, 2]
        while row < n_old and old_ids[row] < ids[i]:
            row += 1
        if row < n_old and old_ids[row] == ids[i]:
            for a in range(2):
                out_v[r, a] = 0.5 * (centres[i, a] - old_centres[row, a]) + 0.5 * old_velocities[row, a]
    return out_ids, out_c, out_s, out_v


@njit(cache=True, nogil=True, error_model="numpy")
def window_checks(ids, pixels, shapes, confidence, track_ids, centres, track_shapes, track_confidence, drop):
    """Two (K,) bool arrays over the readings of tracking windows (ids (K,), pixel centres (K, 2),
    outer ellipses (K, 3), confidence (K,)), each of the track of its ID (track_ids (N,)
    ascending, predicted centres (N, 2), shapes (N, 3), last frame's track_confidence (N,), or
    empty): whether the reading is exactly the window it started from (its edge fit unmoved), and
    whether its confidence is below ``drop`` times the track's (see
    ``testbed.vision.localiser.Localiser._window_checks``)."""
    k = ids.shape[0]
    stuck = np.zeros(k, np.bool_)
    doubtful = np.zeros(k, np.bool_)
    known = track_confidence.shape[0] == track_ids.shape[0]
    for i in range(k):
        j = np.searchsorted(track_ids, ids[i])
        if j < track_ids.shape[0] and track_ids[j] == ids[i]:
            stuck[i] = (pixels[i, 0] == centres[j, 0] and pixels[i, 1] == centres[j, 1]
                        and shapes[i, 0] == track_shapes[j, 0] and shapes[i, 1] == track_shapes[j, 1]
                        and shapes[i, 2] == track_shapes[j, 2])
            doubtful[i] = known and confidence[i] < drop * track_confidence[j]
    return stuck, doubtful


@njit(cache=True, nogil=True, error_model="numpy")
def in_id_order(ids, values):
    """``values`` (K,) of robots ``ids`` (K,, distinct), in ascending order of ID (as the tracks)."""
    return values[np.argsort(ids, kind="mergesort")]
