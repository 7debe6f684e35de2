"""Host-side pose estimate of every robot from its last detection and the commands sent since.

Used for two things the camera cannot give: the heading a robot will have when a new command
reaches it (the H mapping of Sec. V-B needs it, and the loop delay is ~0.2-0.7 s), and the pose
of a robot whose marker is not seen in a frame. Commands are assumed to act from their expected
apply time (send time plus the nominal link latency) until the next one.

Arrays: poses (N, 3) [x, y, heading]; vw (N, 2) [v m/s, w rad/s].
"""

from __future__ import annotations

import numpy as np


def unicycle_advance(poses: np.ndarray, vw: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """Exact arc motion of poses (N, 3) under constant vw (N, 2) for durations (N,) -> (N, 3)."""
    x, y, th = poses[:, 0], poses[:, 1], poses[:, 2]
    v, w = vw[:, 0], vw[:, 1]
    dth = w * durations
    straight = np.abs(dth) < 1e-9
    safe_w = np.where(straight, 1.0, w)
    dx = np.where(straight, v * durations * np.cos(th + dth / 2), v / safe_w * (np.sin(th + dth) - np.sin(th)))
    dy = np.where(straight, v * durations * np.sin(th + dth / 2), -v / safe_w * (np.cos(th + dth) - np.cos(th)))
    return np.column_stack((x + dx, y + dy, th + dth))


class PoseEstimator:
    """Last seen pose per robot, advanced through the commands sent since.

    ``observe(t, poses, seen)`` takes a frame's detections (rows of unseen robots ignored);
    ``command(t_apply (N,), vw (N, 2))`` records a command; ``predict(t)`` -> (N, 3);
    ``age(t)`` -> (N,) seconds since each robot was last seen (inf if never).
    """

    def __init__(self, n_robots: int, horizon: float = 3.0) -> None:
        self.n = n_robots
        self.horizon = horizon
        self.pose = np.full((n_robots, 3), np.nan)
        self.seen_at = np.full(n_robots, -np.inf)
        self._times: list[np.ndarray] = []   # each (N,): expected apply times
        self._vw: list[np.ndarray] = []      # each (N, 2)

    def observe(self, t: float, poses: np.ndarray, seen: np.ndarray) -> None:
        self.pose[seen] = poses[seen]
        self.seen_at[seen] = t

    def command(self, t_apply: np.ndarray, vw: np.ndarray) -> None:
        self._times.append(np.asarray(t_apply, dtype=float))
        self._vw.append(np.asarray(vw, dtype=float))
        oldest_needed = np.min(self.seen_at[np.isfinite(self.seen_at)], initial=np.inf) - self.horizon
        while len(self._times) > 2 and np.all(self._times[1] <= oldest_needed):
            del self._times[0], self._vw[0]

    def age(self, t: float) -> np.ndarray:
        return t - self.seen_at

    def predict(self, t: float, robots: np.ndarray | None = None) -> np.ndarray:
        """Poses (N, 3) at time t (rows of never-seen robots stay NaN); only ``robots`` if given."""
        pose = self.pose.copy()
        if not self._times:
            return pose
        rows = np.arange(self.n) if robots is None else np.flatnonzero(robots)
        if rows.size == 0:
            return pose
        start = np.where(np.isfinite(self.seen_at[rows]), self.seen_at[rows], t)
        times = np.stack(self._times)[:, rows]             # (K, n)
        vw = np.stack(self._vw)[:, rows]                    # (K, n, 2)
        ends = np.vstack((times[1:], np.full((1, rows.size), np.inf)))
        seg_start = np.clip(times, start, t)
        seg_end = np.clip(ends, start, t)
        current = pose[rows]
        for k in range(len(times)):
            duration = seg_end[k] - seg_start[k]
            moving = duration > 0
            if np.any(moving):
                current = np.where(moving[:, None], unicycle_advance(current, vw[k], duration), current)
        pose[rows] = current
        return pose

    def predict_heading(self, t: float) -> np.ndarray:
        """Headings (N,) at time t: the last seen heading plus the turns commanded since."""
        heading = self.pose[:, 2].copy()
        if not self._times:
            return heading
        start = np.where(np.isfinite(self.seen_at), self.seen_at, t)
        times = np.stack(self._times)
        w = np.stack(self._vw)[:, :, 1]
        ends = np.vstack((times[1:], np.full((1, self.n), np.inf)))
        overlap = np.clip(ends, start, t) - np.clip(times, start, t)
        return heading + np.sum(w * overlap, axis=0)
