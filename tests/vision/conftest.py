import numpy as np
import pytest

from testbed.vision import benchset


@pytest.fixture(scope="session")
def bench_camera():
    return benchset.bench_camera(seed=7)


@pytest.fixture(scope="session")
def bench_calibration(bench_camera):
    return benchset.calibrate_bench_camera(bench_camera)


@pytest.fixture(scope="session")
def bench_frames(bench_camera):
    return list(benchset.generate(12, seed=11, camera=bench_camera))


def true_calibration(model, marker_height=0.053):
    """Calibration straight from a camera model (no fitting): the reference geometry."""
    from testbed.vision.calibration import Calibration

    r = model.rotation
    floor_to_px = model.camera_matrix @ np.column_stack([r[:, 0], r[:, 1], model.tvec])
    return Calibration(model.width, model.height, model.camera_matrix, model.distortion,
                       np.linalg.inv(floor_to_px), marker_height)
