import numpy as np
import pytest

from testbed.camera.scene import MarkerShapes


class DiscShapes(MarkerShapes):
    """Robot markers replaced by one black disc of 25 mm radius (a symmetric target for centroids)."""

    def robot(self, marker_id):
        a = np.linspace(0.0, 2.0 * np.pi, 192, endpoint=False)
        return [(0.025 * np.column_stack([np.cos(a), np.sin(a)]), 0.0)]


@pytest.fixture
def disc_shapes():
    return DiscShapes()
