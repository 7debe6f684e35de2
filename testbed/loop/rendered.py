"""The full vision stage in emulation: the synthetic camera renders each frame from the robots'
true poses at exposure start and end, and the localiser finds the markers in the image.

The localiser is given the calibration of the synthetic camera's own model (intrinsics,
distortion and the exact floor homography), as a perfect landmark calibration would give it.
"""

from __future__ import annotations

import time

import numpy as np

from testbed.loop.observations import rows_from_detections
from testbed.loop.scenario import Scenario
from testbed.loop.standins import CameraTiming


def vision_available() -> bool:
    try:
        import testbed.camera.synthetic  # noqa: F401
        import testbed.vision.localiser  # noqa: F401
    except ImportError:
        return False
    return True


def camera_settings(scenario: Scenario) -> dict:
    c = scenario.camera
    return {"width": c.width, "height": c.height, "height_above_floor": c.height_above_floor, "fps": c.fps,
            "exposure": c.exposure, "latency": c.latency, "latency_jitter": c.latency_jitter,
            "drop_rate": c.drop_rate, "noise": c.noise, "arena_width": scenario.arena.width,
            "arena_depth": scenario.arena.height}


def calibration_of(model, marker_height: float | None = None):
    """A :class:`testbed.vision.calibration.Calibration` of a known camera model: the floor
    homography is ``inv(K [r1 r2 t])`` on undistorted pixels."""
    from testbed.vision.calibration import Calibration

    rotation = model.rotation
    floor_to_pixels = model.camera_matrix @ np.column_stack((rotation[:, 0], rotation[:, 1], model.tvec))
    kwargs = {} if marker_height is None else {"marker_height": marker_height}
    return Calibration(image_width=model.width, image_height=model.height, camera_matrix=model.camera_matrix,
                       distortion=np.asarray(model.distortion, dtype=float),
                       image_to_floor=np.linalg.inv(floor_to_pixels), intrinsics_source="given",
                       note="from the synthetic camera's model", **kwargs)


class RenderedVision:
    """``observe(k, t_start, poses_start, poses_end, timer)`` -> Observation from a rendered image."""

    name = "localiser"

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        from testbed.camera.synthetic import camera_from_settings
        from testbed.vision.localiser import Localiser

        self.marker_ids = scenario.marker_ids
        self.camera = camera_from_settings(camera_settings(scenario), seed=int(rng.integers(0, 2**31 - 1)))
        self.model = self.camera.model
        self.calibration = calibration_of(self.model)
        self.localiser = Localiser(self.calibration)
        self.timing = CameraTiming(self.camera.next_exposure, keep=True)
        self.marker_height = self.localiser.marker_height

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        points = np.column_stack((xy, np.full(len(xy), self.marker_height)))
        return self.model.project(points)

    def observe(self, k: int, t_exposure: float, poses_start: np.ndarray, poses_end: np.ndarray, timer=None):
        exposure = self.timing.exposures.pop(k)
        tick = time.perf_counter()
        frame, _truth = self.camera.capture(exposure, poses_start, poses_end, self.marker_ids)
        tock = time.perf_counter()
        detections = self.localiser.locate(frame)
        done = time.perf_counter()
        if timer is not None:
            timer.add("render", tock - tick)
            timer.add("locate", done - tock)
        return rows_from_detections(detections, self.marker_ids, image=frame.image)
