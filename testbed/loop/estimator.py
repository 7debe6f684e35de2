"""Host-side pose estimate of every robot from its last detection and the commands sent since.

Used for two things the camera cannot give: the heading a robot will have when a new command
reaches it (the H mapping of Sec. V-B needs it, and the loop delay is ~0.2-0.7 s), and the pose
of a robot whose marker is not seen in a frame. Commands are assumed to act from their expected
apply time (send time plus the nominal link latency) until the next one.

Arrays: poses (N, 3) [x, y, heading]; vw (N, 2) [v m/s, w rad/s].
"""

from __future__ import annotations

import numpy as np

from testbed.loop.dead_reckoning import first_needed_command, predict_headings, predict_poses
from testbed.robots.kinematics import integrate_arcs


class PoseEstimator:
    """Last seen pose per robot, advanced through the commands sent since.

    ``observe(t, poses, seen)`` takes a frame's detections (rows of unseen robots ignored);
    ``command(t_apply (N,), vw (N, 2))`` records a command; ``predict(t)`` -> (N, 3);
    ``age(t)`` -> (N,) seconds since each robot was last seen (inf if never).
    """

    def __init__(self, n_robots: int) -> None:
        self.n = n_robots
        self.pose = np.full((n_robots, 3), np.nan)
        self.seen_at = np.full(n_robots, -np.inf)
        # commands as rows [start, end) of growing arrays: expected apply times (K, N), vw (K, N, 2)
        self._t = np.empty((64, n_robots))
        self._vw = np.empty((64, n_robots, 2))
        self._start = 0
        self._end = 0

    def observe(self, t: float, poses: np.ndarray, seen: np.ndarray) -> None:
        if seen.all():
            self.pose[:] = poses
            self.seen_at.fill(t)
        else:
            self.pose[seen] = poses[seen]
            self.seen_at[seen] = t

    def observe_each(self, t_seen: np.ndarray, poses: np.ndarray, seen: np.ndarray) -> None:
        """Detections exposed at their own times ``t_seen`` (N,) (cameras with their own timing):
        a seen row replaces the estimate unless the estimate is from a later exposure."""
        take = seen & (t_seen >= self.seen_at)
        self.pose[take] = poses[take]
        self.seen_at[take] = t_seen[take]

    def command(self, t_apply: np.ndarray, vw: np.ndarray) -> None:
        if self._end == len(self._t):
            kept = self._end - self._start
            if kept > len(self._t) // 2:
                self._t = np.concatenate((self._t, np.empty_like(self._t)))
                self._vw = np.concatenate((self._vw, np.empty_like(self._vw)))
            self._t[:kept] = self._t[self._start:self._end]
            self._vw[:kept] = self._vw[self._start:self._end]
            self._start, self._end = 0, kept
        self._t[self._end] = t_apply
        self._vw[self._end] = vw
        self._end += 1
        # a command is needed while it may still be in force at some robot's last sighting
        # robots never seen need nothing; one unseen for long is predicted over 10 s at most
        self._start = first_needed_command(self._t, self._start, self._end, self.seen_at, 10.0)

    def age(self, t: float) -> np.ndarray:
        return t - self.seen_at

    def _history(self) -> tuple[np.ndarray, np.ndarray]:
        return self._t[self._start:self._end], self._vw[self._start:self._end]

    def predict(self, t: float, robots: np.ndarray | None = None) -> np.ndarray:
        """Poses (N, 3) at time t (rows of never-seen robots stay NaN); only ``robots`` if given."""
        pose = self.pose.copy()
        if self._end == self._start:
            return pose
        rows = np.arange(self.n) if robots is None else np.flatnonzero(robots)
        predict_poses(self.pose, self.seen_at, self._t, self._vw, self._start, self._end, rows, float(t), pose)
        return pose

    def predict_reference(self, t: float, robots: np.ndarray | None = None) -> np.ndarray:
        """:meth:`predict` in NumPy (the kernel's reference)."""
        pose = self.pose.copy()
        times_all, vw_all = self._history()
        if len(times_all) == 0:
            return pose
        rows = np.arange(self.n) if robots is None else np.flatnonzero(robots)
        if rows.size == 0:
            return pose
        start = np.where(np.isfinite(self.seen_at[rows]), self.seen_at[rows], t)
        times = times_all[:, rows]                          # (K, n)
        vw = vw_all[:, rows]                                # (K, n, 2)
        ends = np.vstack((times[1:], np.full((1, rows.size), np.inf)))
        seg_start = np.clip(times, start, t)
        seg_end = np.clip(ends, start, t)
        current = pose[rows]
        for k in range(len(times)):
            duration = seg_end[k] - seg_start[k]
            moving = duration > 0
            if np.any(moving):
                current = np.where(moving[:, None], integrate_arcs(current, vw[k][:, 0], vw[k][:, 1], duration), current)
        pose[rows] = current
        return pose

    def predict_heading(self, t) -> np.ndarray:
        """Headings (N,) at time(s) t (scalar or (N,)): the last seen heading plus the turns
        commanded since."""
        heading = self.pose[:, 2].copy()
        if self._end == self._start:
            return heading
        targets = t if type(t) is np.ndarray and t.shape == (self.n,) else np.full(self.n, t, dtype=float)
        predict_headings(heading, self.seen_at, self._t, self._vw, self._start, self._end,
                         targets.astype(float, copy=False), heading)
        return heading

    def predict_heading_reference(self, t) -> np.ndarray:
        """:meth:`predict_heading` in NumPy (the kernel's reference)."""
        heading = self.pose[:, 2].copy()
        times, vw = self._history()
        if len(times) == 0:
            return heading
        start = np.where(np.isfinite(self.seen_at), self.seen_at, t)
        ends = np.empty_like(times)
        ends[:-1] = times[1:]
        ends[-1] = np.inf
        overlap = np.minimum(np.maximum(ends, start), t) - np.minimum(np.maximum(times, start), t)
        return heading + np.einsum("kn,kn->n", vw[:, :, 1], overlap)
