"""What the controller gets from one frame: every robot's detected pose, in robot order."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Observation:
    """One frame's detections in robot order.

    poses (N, 3) [x, y, heading] in arena metres/rad (NaN rows for robots not seen);
    seen (N,) bool; t_exposure (s); image the frame (for snapshots and video), or None.
    """

    t_exposure: float
    poses: np.ndarray
    seen: np.ndarray
    image: np.ndarray | None = None
    confidence: np.ndarray | None = None
    t_ready: float = float("nan")
    frame_index: int = -1


def rows_from_detections(detections, marker_ids: list[int], image=None) -> Observation:
    """Order a localiser's Detections (ids (M,), poses (M, 3), t_exposure) by the robots' marker ids.

    Markers of other ids are ignored; if an id is reported twice the more confident one is kept.
    """
    n = len(marker_ids)
    poses = np.full((n, 3), np.nan)
    seen = np.zeros(n, dtype=bool)
    confidence = np.zeros(n)
    index = {marker: row for row, marker in enumerate(marker_ids)}
    ids = np.asarray(getattr(detections, "ids", []), dtype=int).reshape(-1)
    found = np.asarray(getattr(detections, "poses", np.empty((0, 3))), dtype=float).reshape(-1, 3)
    conf = getattr(detections, "confidence", None)
    conf = np.ones(len(ids)) if conf is None else np.asarray(conf, dtype=float).reshape(-1)
    for k, marker in enumerate(ids):
        row = index.get(int(marker))
        if row is None or not np.all(np.isfinite(found[k])):
            continue
        if not seen[row] or conf[k] > confidence[row]:
            poses[row] = found[k]
            seen[row] = True
            confidence[row] = conf[k]
    return Observation(t_exposure=float(detections.t_exposure), poses=poses, seen=seen, image=image,
                       confidence=confidence)
