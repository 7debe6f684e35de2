"""``testbed locate --camera SOURCE``: the camera and what the localiser finds in it, frame after
frame, without robots (to check the camera's view and the calibration before a run)."""

from __future__ import annotations

import sys
import time

import numpy as np


def preview(scenario, source: str, calib: str, *, live=None, duration: float | None = None, stream=None) -> dict:
    """Localise every frame of ``source`` until it ends, ``duration`` (s) passes, Ctrl-C or the
    live view's stop button. Without ``live`` one line per second shows what is found.
    Returns counts: ``{"frames", "seen" (per robot), "ended"}``."""
    from testbed.clock import WallClock
    from testbed.loop.build import formation_of
    from testbed.loop.hardware import open_camera
    from testbed.loop.observations import rows_from_detections
    from testbed.loop.runner import RunClock
    from testbed.loop.shutdown import ending_of, run_guard
    from testbed.vision.calibration import load_calibration
    from testbed.vision.localiser import Localiser

    stream = stream if stream is not None else sys.stdout
    calibration = load_calibration(calib)
    n = scenario.n_robots
    counts = {"frames": 0, "seen": [0] * n, "ended": "completed"}
    with run_guard():
        clock = RunClock(WallClock())
        camera = open_camera(source, clock, scenario)
        try:
            calibration.check_image((camera.height, camera.width))
            localiser = Localiser(calibration, robot_ids=scenario.marker_ids)
            if live is not None:
                live.setup(scenario, formation_of(scenario), calibration=calibration,
                           landmarks=[(lm.landmark_id, lm.x, lm.y) for lm in calibration.landmarks],
                           mode="camera preview, no robots", title=f"camera {source}")
            shown = -1.0
            while duration is None or clock.now() < duration:
                frame = camera.read()
                if frame is None:
                    break
                detections = localiser.locate(frame)
                obs = rows_from_detections(detections, scenario.marker_ids, image=frame.image)
                obs.t_ready, obs.frame_index = frame.t_ready, frame.index
                counts["frames"] += 1
                for i in np.flatnonzero(obs.seen):
                    counts["seen"][i] += 1
                now = clock.now()
                if live is not None:
                    live.frame(now, obs, None)
                elif now - shown >= 1.0:
                    shown = now
                    found = ", ".join(f"{scenario.marker_ids[i]}:({p[0]:+.3f},{p[1]:+.3f},{np.degrees(p[2]):+.0f}deg)"
                                      if s else f"{scenario.marker_ids[i]}:-" for i, (p, s) in
                                      enumerate(zip(obs.poses, obs.seen)))
                    print(f"t={now:6.2f} s  frame {frame.index}: {found}; landmarks "
                          f"{sorted(int(v) for v in detections.landmark_ids)}", file=stream, flush=True)
        except KeyboardInterrupt as stop:
            counts["ended"] = ending_of(stop)
            if live is not None:
                live.finish(counts["ended"])
            raise
        finally:
            closer = getattr(camera, "close", None) or getattr(camera, "release", None)
            if closer is not None:
                closer()
            time.sleep(0)  # let the view's thread take the last frame
    if live is not None:
        live.finish(counts["ended"])
    return counts
