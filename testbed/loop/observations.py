"""What the controller gets from one frame: every robot's detected pose, in robot order."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class Observation:
    """One frame's detections in robot order.

    poses (N, 3) [x, y, heading] in arena metres/rad (NaN rows for robots not seen);
    seen (N,) bool; t_exposure (s); image the frame (for snapshots and video), or None.
    t_seen (N,) s, or None: each row's own exposure time where the rows come from frames of
    cameras with their own timing (:func:`testbed.loop.multicamera.merge_newest`); ``t_exposure``
    is then the newest of them. None: every row was exposed at ``t_exposure``.
    """

    t_exposure: float
    poses: np.ndarray
    seen: np.ndarray
    image: np.ndarray | None = None
    confidence: np.ndarray | None = None
    t_ready: float = float("nan")
    frame_index: int = -1
    t_seen: np.ndarray | None = None


def rows_from_detections(detections, marker_ids: list[int], image=None) -> Observation:
    """Order a localiser's Detections (ids (M,), poses (M, 3), t_exposure) by the robots' marker ids.

    Markers of other ids are ignored; if an id is reported twice the more confident one is kept.
    """
    n = len(marker_ids)
    t_exposure = float(detections.t_exposure)
    ids = np.asarray(getattr(detections, "ids", []), dtype=int).reshape(-1)
    if not len(ids):
        return Observation(t_exposure=t_exposure, poses=np.full((n, 3), np.nan), seen=np.zeros(n, dtype=bool),
                           image=image, confidence=np.zeros(n))
    # plain Python over a handful of markers: NumPy's fancy indexing costs more than the work
    found = np.asarray(getattr(detections, "poses", np.empty((0, 3))), dtype=float).reshape(-1, 3).tolist()
    conf = getattr(detections, "confidence", None)
    conf = [1.0] * len(ids) if conf is None else np.asarray(conf, dtype=float).reshape(-1).tolist()
    index = {marker: row for row, marker in enumerate(marker_ids)}
    missing = [math.nan] * 3
    poses, seen, confidence = [missing] * n, [False] * n, [0.0] * n
    isfinite = math.isfinite
    for k, marker in enumerate(ids.tolist()):
        row = index.get(marker)
        if row is None:
            continue
        x, y, heading = found[k]
        if not (isfinite(x) and isfinite(y) and isfinite(heading)):
            continue
        if not seen[row] or conf[k] > confidence[row]:
            poses[row], seen[row], confidence[row] = found[k], True, conf[k]
    return Observation(t_exposure=t_exposure, poses=np.array(poses, dtype=float), seen=np.array(seen, dtype=bool),
                       image=image, confidence=np.array(confidence, dtype=float))
