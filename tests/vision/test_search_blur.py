"""The candidate search under lens blur and at small marker sizes (independent frames, imagegen).

Each case names a frame (condition, seed, IDs drawn) and a robot (its index in the sample) that
the localiser once missed with the frame's true calibration: the white-centre search
(detector.find_bright_centres) put a peak on the marker, but the edge fit started from a
white-centre-sized circle there did not settle on the marker's edges (a 2-3 px centre under
blur 1.5 px; at 720p a half-resolution peak 2-4 px off the centre), while the same marker, given
its true ellipse, reads. The localiser now retries such a peak as a black disc of the expected
radius from the bright centre's centroid (Localiser._try_bright_centres,
detector.bright_centroids); it must report that robot with its own ID within 1 mm, and nothing
wrong or false in the frame."""

import cv2
import numpy as np
import pytest

from imagegen import conditions, evaluate
from testbed.vision import detector, marker_measurement
from testbed.vision.localiser import Localiser

TWO_RING_IDS = tuple(range(20, 100))

CASES = [
    # 640x480, blur 1.5 px: black discs 19-21 px across, searched at full resolution
    ("vga-blur1.5", 19, 1, None),
    ("vga-blur1.5", 22, 0, None),
    ("vga-blur1.5", 24, 6, None),
    # 1280x720, blur 1.5 px, two-ring codes: discs 28-30 px across, half-resolution search,
    # the disc merged with a dark robot top (reflectance 0.10 and 0.12): only the white centre
    # is a way in
    ("720p-blur1.5", 7, 0, TWO_RING_IDS),
    ("720p-blur1.5", 8, 1, TWO_RING_IDS),
]


@pytest.mark.parametrize("name, seed, robot, ids", CASES)
def test_once_missed_blurred_marker_is_found(name, seed, robot, ids):
    sample = conditions.draw(name, seed) if ids is None else conditions.draw(name, seed, ids=ids)
    detections = Localiser(evaluate.true_calibration(sample), tracking=False).locate(sample.image)
    found, position_mm, _, wrong, false = evaluate._score(detections, sample)
    assert wrong == 0 and false == 0
    assert found[robot], f"robot ID {sample.ids[robot]} not found"
    assert position_mm[robot] < 1.0


def _blurred_marker(centre, radius, size=(80, 100), sigma=1.5):
    """A robot marker's rings (white centre, inner black ring, grey code ring, outer black
    ring) on white paper, 4x super-sampled then blurred: a uint8 image (H, W)."""
    k = 4
    h, w = size
    yy, xx = np.mgrid[:h * k, :w * k]
    rho = np.hypot((xx + 0.5) / k - 0.5 - centre[0], (yy + 0.5) / k - 0.5 - centre[1]) / radius
    img = np.full(rho.shape, 210.0)
    img[rho < 1.0] = 30.0
    img[rho < detector.CODE_OUTER_RHO] = 120.0
    img[rho < detector.INNER_RING_RHO] = 30.0
    img[rho < detector.CENTRE_RHO] = 210.0
    img = img.reshape(h, k, w, k).mean(axis=(1, 3))
    return np.clip(cv2.GaussianBlur(img, (0, 0), sigma), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("radius", [9.0, 14.0])
def test_bright_centroid_moves_an_offset_peak_onto_the_centre(radius):
    centre = np.array([50.3, 40.6])
    gray = _blurred_marker(centre, radius)
    # a peak a tenth of the radius off, as the box filter's peak pixel can be
    start = np.array([[centre[0] + 0.1 * radius, centre[1] - 0.07 * radius]])
    compiled = detector.bright_centroids(gray, start, np.array([radius]))
    reference = detector.bright_centroids(gray, start, np.array([radius]), compiled=False)
    assert np.linalg.norm(compiled[0] - centre) < 0.15
    assert np.linalg.norm(reference[0] - centre) < 0.15
    assert np.linalg.norm(compiled[0] - start[0]) > 0.5


def test_bright_centroid_keeps_a_point_on_a_flat_image():
    gray = np.full((40, 40), 128, np.uint8)
    start = np.array([[20.25, 19.5]])
    assert np.allclose(detector.bright_centroids(gray, start, np.array([9.0])), start)


def _centroids_point_by_point(gray, centres, radii, rounds=3):
    """bright_centroids as its docstring says, one bilinear sample at a time."""
    out = []
    for (qx, qy), r in zip(centres, radii):
        for _ in range(rounds):
            xs = qx + r * detector._CENTROID_GRID[:, 0]
            ys = qy + r * detector._CENTROID_GRID[:, 1]
            v = np.array([marker_measurement.bilinear(gray, x, y) for x, y in zip(xs, ys)])
            med = 0.0
            for value in v:
                med += value
            w = v - med / len(v)
            total = sx = sy = 0.0
            for wj, x, y in zip(w, xs, ys):
                if wj > 0.0:
                    total += wj
                    sx += wj * x
                    sy += wj * y
            if total > 0.0:
                qx, qy = sx / total, sy / total
        out.append((qx, qy))
    return np.array(out)


def test_bright_centroids_kernel_samples_as_bilinear_does_inside_and_at_the_border():
    """The kernel places the grid's columns and rows once a round: it must give the very values
    of a sample-by-sample centroid, within the image and where the grid crosses its border."""
    rng = np.random.default_rng(7)
    gray = cv2.GaussianBlur(rng.integers(0, 256, (90, 120), dtype=np.uint8), (0, 0), 1.5)
    centres = np.column_stack([rng.uniform(-3, 123, 60), rng.uniform(-3, 93, 60)])
    centres[:30] = np.column_stack([rng.uniform(15, 105, 30), rng.uniform(15, 75, 30)])
    radii = rng.uniform(2.0, 25.0, 60)
    compiled = detector.bright_centroids(gray, centres, radii)
    assert np.array_equal(compiled, _centroids_point_by_point(gray, centres, radii))
    assert (np.linalg.norm(compiled - centres, axis=1) > 0.1).sum() > 30
