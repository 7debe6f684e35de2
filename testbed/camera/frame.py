"""What a camera delivers (:class:`Frame`) and, apart from it, what was really there (:class:`FrameTruth`).

A controller or localiser only ever receives a :class:`Frame`. The synthetic camera returns the
matching :class:`FrameTruth` separately, for evaluation, so no code path can read ground truth
out of an image it was handed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One image and its timestamps (s, on the run's clock).

    Attributes:
        image: (H, W) grey or (H, W, 3) BGR, uint8.
        t_exposure: middle of the exposure: the instant the image shows (s).
        t_ready: when the frame became available to the program (s); >= t_exposure.
        index: frame number from the camera's start (gaps mean dropped frames).
        exposure: exposure duration (s); it began at ``t_exposure - exposure / 2``.
    """

    image: np.ndarray
    t_exposure: float
    t_ready: float
    index: int
    exposure: float = 0.0

    @property
    def latency(self) -> float:
        """Time from the middle of the exposure to delivery (s)."""
        return self.t_ready - self.t_exposure


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one synthetic frame (for evaluation only).

    Attributes:
        index: the frame's index.
        t_exposure: middle of the exposure (s).
        ids: robot marker IDs (N,) int.
        poses: true poses at mid-exposure (N,3) [x m, y m, heading rad], arena frame.
        poses_start, poses_end: poses at the start and end of the exposure (N,3).
        marker_centres_px: true projection of each marker's centre, at the marker's height and
            mid-exposure pose, distortion included (N,2) px.
        in_view: (N,) bool, whether each marker centre lies inside the image.
        landmark_ids: (L,) int; landmark_poses (L,3); landmark_centres_px (L,2).
    """

    index: int
    t_exposure: float
    ids: np.ndarray
    poses: np.ndarray
    poses_start: np.ndarray
    poses_end: np.ndarray
    marker_centres_px: np.ndarray
    in_view: np.ndarray
    landmark_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    landmark_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    landmark_centres_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def to_dict(self) -> dict:
        """JSON-ready dictionary (lists of floats)."""
        return {
            "index": int(self.index),
            "t_exposure": float(self.t_exposure),
            "robots": [
                {"id": int(i), "pose": [float(v) for v in p], "pose_start": [float(v) for v in ps],
                 "pose_end": [float(v) for v in pe], "marker_centre_px": [float(v) for v in c],
                 "in_view": bool(iv)}
                for i, p, ps, pe, c, iv in zip(self.ids, self.poses, self.poses_start, self.poses_end,
                                               self.marker_centres_px, self.in_view)
            ],
            "landmarks": [
                {"id": int(i), "pose": [float(v) for v in p], "centre_px": [float(v) for v in c]}
                for i, p, c in zip(self.landmark_ids, self.landmark_poses, self.landmark_centres_px)
            ],
        }
