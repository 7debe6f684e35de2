"""Small markers under blur (640x480, black disc 16-21 px across, lens blur 1.5 px) that the
localiser once missed with the frame's true calibration, each found now.

The data are 120 x 120 px crops of independent frames (imagegen; made by
scripts/crop_independent_markers.py, the crop's corner on the radius map's 40 px grid), with the
frame's true camera shifted to the crop and the frame's paper white. The localiser must report that
robot with its own ID within 1 mm, and any other detection (a neighbour at the crop's edge) must
be another robot of the frame, with its ID, within 20 mm (no wrong ID, no false detection).

Five causes:

* The blur-aware reading (marker_measurement.read_blurred) read the right code with a
  correlation of 0.98-0.99 and a lead of 6-18 (the test asks 3), but was never tried: the
  reading's tests of the white centre and the thin black rings, made for a sharp marker, failed
  first (contrast 9-15 grey levels of a least 19-30, or 17-19 of a black ring's 28 samples
  below the middle grey, of the 20 asked). It now has its own looser tests
  (BLUR_CONTRAST_FRACTION, BLUR_RING_SHARE).
* The edge fit: the card's white margin (a pixel wide) washed out, so the white centre's edge
  alone places the marker, and it held 24-27 of 32 points, under the 28 asked of a marker
  placed so (INNER_ONLY_SHARE); below INNER_ONLY_RADIUS it is now held to the share of any
  marker (INNER_SHARE).
* The start: with the white centre's edge a step on only part of its rays, the edge fit of a
  small marker stays near where it starts, and every start of the white-centre search (the
  peak pixel 0.5-0.9 px, the bright centroid 0.4-1.2 px) was too far off for the code to read. Small
  markers are now first tried from the centre of the rings' template (detector.ring_centres).
* From that start the edge fit, on a faint inner edge, still moved the centre off: what it
  does not place is read at the template's centre itself
  (marker_measurement.read_robots_at).
* The sector phase: under 1.5 px of blur the code ring's steps spread over most of a sector,
  and their 14-fold sum fell under the 0.5 asked of any reading (robot 17, whose code has the
  fewest steps); the blur-aware reading now asks BLUR_LEAST_PHASE_STRENGTH.
"""

import dataclasses
import os

import numpy as np
import pytest

from imagegen import render
from testbed.vision import detector, geometry
from testbed.vision.calibration import Calibration
from testbed.vision.detector import DetectorSettings
from testbed.vision.localiser import Localiser, radius_settings

DATA = os.path.join(os.path.dirname(__file__), "data", "small_blurred_markers.npz")

# (the crops' sources, condition:seed:robot index, in the file's order, with the cause)
CASES = [
    ("vga-hard:10:2", "inner black ring 19 of 28 samples dark"),
    ("vga-hard:25:8", "contrast 9 of a least 19"),
    ("vga-blur1.5:28:4", "outer black ring 17 of 28 samples dark"),
    ("vga-blur1.5:13:6", "contrast 15 of a least 30"),
    ("vga-hard:11:0", "placed by the inner edge, 26 of 32 points"),
    ("vga-hard:14:4", "placed by the inner edge, 26 of 32 points"),
    ("vga-blur1.5:4:7", "placed by the inner edge, 27 of 32 points"),
    ("vga-blur1.5:5:0", "placed by the inner edge, 26 of 32 points"),
    ("vga-hard:10:0", "peak and centroid 0.4-1.2 px off the centre"),
    ("vga-hard:34:3", "peak and centroid 0.4-1.2 px off the centre"),
    ("vga-blur1.5:8:1", "peak and centroid 0.4-1.2 px off the centre"),
    ("vga-blur1.5:17:1", "peak and centroid 0.4-1.2 px off the centre"),
    ("vga-hard:25:9", "the edge fit moved the template's centre"),
    ("vga-hard:31:3", "the edge fit moved the template's centre"),
    ("vga-hard:32:4", "the edge fit moved the template's centre"),
    ("vga-hard:11:7", "sector phase strength under 0.5"),
    ("vga-blur1.5:25:3", "sector phase strength under 0.5"),
    ("vga-blur1.5:39:4", "sector phase strength under 0.5"),
]


def _crop(i):
    with np.load(DATA) as data:
        return {key[: -len(f"_{i}")]: data[key] for key in data.files if key.endswith(f"_{i}")}


def _calibration(c) -> Calibration:
    """The crop's true camera: as imagegen.evaluate.true_calibration, the principal point moved."""
    r_wc = c["rotation"].T
    m = np.column_stack([r_wc[:, 0], r_wc[:, 1], -r_wc @ c["centre"]])
    image_to_floor = np.linalg.inv(m) @ np.linalg.inv(c["camera_matrix"])
    h, w = c["image"].shape
    return Calibration(w, h, c["camera_matrix"], c["distortion"], image_to_floor / image_to_floor[2, 2], 0.053,
                       "given", note="true camera of a crop of a generated frame", gamma=render.Sensor.gamma)


def assert_every_marker_is_right(detections, c) -> None:
    """Each detected marker is the stored case's nearest true marker (its ID, within 2 cm), the
    case's robot within 1 mm."""
    for marker_id, pose in zip(detections.ids, detections.poses):
        d = np.hypot(*(c["poses"][:, :2] - pose[:2]).T)
        nearest = int(np.argmin(d))
        assert d[nearest] < 0.02 and int(c["ids"][nearest]) == int(marker_id)
        if marker_id == c["robot_id"]:
            assert d[nearest] < 1e-3


@pytest.mark.parametrize("i", range(len(CASES)), ids=[c[0] for c in CASES])
def test_once_missed_small_blurred_marker_is_found(i):
    c = _crop(i)
    assert str(c["source"]) == CASES[i][0]
    calib = _calibration(c)
    # the thresholds of the whole frame's light, kept (the crop's own white is another)
    settings = dataclasses.replace(detector.for_light(DetectorSettings(**radius_settings(calib)), float(c["white"])),
                                   light_reference=0.0)
    detections = Localiser(calib, settings, tracking=False).locate(c["image"])
    assert int(c["robot_id"]) in detections.ids.tolist(), CASES[i][1]
    assert_every_marker_is_right(detections, c)


def _supersampled_offsets(centre, size, k):
    """(dx, dy) (H k, W k) of each of k x k sub-pixels of an image of ``size`` (H, W) from
    ``centre`` (x, y) px."""
    h, w = size
    yy, xx = np.mgrid[:h * k, :w * k]
    return (xx + 0.5) / k - 0.5 - centre[0], (yy + 0.5) / k - 0.5 - centre[1]


def _blurred_marker(centre, radius, size=(60, 70), sigma=1.5):
    """A robot marker of ``radius`` px on white paper with its code ring white on the right half
    and black on the left (the most lopsided code), 4x super-sampled, then blurred: uint8 (H, W)."""
    import cv2

    k = 4
    dx, dy = _supersampled_offsets(centre, size, k)
    rho = np.hypot(dx, dy) / radius
    img = np.full(rho.shape, 200.0)
    img[rho < 1.0] = 40.0
    img[(rho < detector.CODE_OUTER_RHO) & (dx > 0)] = 200.0
    img[rho < detector.INNER_RING_RHO] = 40.0
    img[rho < detector.CENTRE_RHO] = 200.0
    img = img.reshape(size[0], k, size[1], k).mean(axis=(1, 3))
    return np.clip(cv2.GaussianBlur(img, (0, 0), sigma), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("offset", [(1.0, -0.6), (-1.2, 0.4), (0.3, 0.3)])
def test_ring_centre_of_a_small_blurred_marker_ignores_its_code(offset):
    # a 9 px disc under 1.5 px of blur, started up to 1.3 px off (as the bright peak is): the
    # rings' template lands on the centre, where the white centroid is pulled towards the white
    # half of the code ring
    centre = np.array([35.3, 29.6])
    gray = _blurred_marker(centre, 9.0)
    start = centre + np.array(offset)
    found = detector.ring_centres(gray, start[None], np.array([9.0]))[0]
    assert np.linalg.norm(found - centre) < 0.15
    assert np.linalg.norm(detector.bright_centroids(gray, start[None], np.array([9.0]))[0] - centre) > 1.0
    # (a radius under 2 px, or none, leaves the start as it is)
    assert np.allclose(detector.ring_centres(gray, start[None], np.array([np.nan])), start[None])


def test_ring_centre_of_a_large_disc_fits_its_template_in_memory():
    # the template's points grow with the square of the radius (about 6000 at 30 px): the buffers
    # must hold them, and a large disc's template still lands on its centre
    for radius in (30.0, 55.0):
        centre = np.array([70.4, 66.7])
        gray = _blurred_marker(centre, radius, size=(140, 150), sigma=1.0)
        found = detector.ring_centres(gray, (centre + [0.8, -0.5])[None], np.array([radius]))[0]
        assert np.linalg.norm(found - centre) < 0.3, radius


def test_reading_without_an_edge_fit_finds_nothing_off_the_markers():
    # read_robots_at trusts the reading alone: about every crop's robot, at 25 points 1.5-4
    # disc radii off its centre (its robot's body and the floor, the card's edge, a neighbour's
    # rim), no robot is read; at the robot's true centre its own ID is
    from testbed.vision import marker_measurement as mm

    rng = np.random.default_rng(3)
    read = 0
    for i in range(len(CASES)):
        c = _crop(i)
        calib = _calibration(c)
        settings = detector.for_light(DetectorSettings(**radius_settings(calib)), float(c["white"]))
        z = calib.marker_height
        measurer = mm.PlaneMeasurer(calib.camera_matrix, calib.distortion, calib.normalised_to_plane(z),
                                    calib.plane_to_normalised(z), calib.normalised_to_plane(0.0),
                                    calib.metres_per_pixel(z))
        centre = calib.distort(geometry.apply_homography(calib.plane_to_normalised(z), c["pose"][None, :2]))[0]
        radius = settings.expected_radius(*centre)
        a = rng.uniform(0, 2 * np.pi, 25)
        off = centre + rng.uniform(1.5, 4.0, 25)[:, None] * radius * np.column_stack([np.cos(a), np.sin(a)])
        use = measurer.read_robots_at(c["image"], off, settings)[0]
        assert not use.any()
        use, _, ids, poses, _, _, _ = measurer.read_robots_at(c["image"], centre[None], settings)
        if use[0]:  # (some read only from the template's centre, a fraction of a pixel away)
            assert ids[0] == c["robot_id"] and np.hypot(*(poses[0, :2] - c["pose"][:2])) < 1e-3
            read += 1
    assert read >= len(CASES) // 2


def test_heading_of_small_blurred_markers_comes_from_the_fitted_code():
    """Over the crops' markers the heading error is at most 0.45 deg RMS and 0.25 deg in median
    (0.35 and 0.16 measured).

    The heading comes from marker_measurement.fit_code_pose, the least-squares fit of the
    decoded code's blurred profile with the centre's offset. The signed steps at the sector
    edges (refine_rotation), read about the edge fit's centre, gave 0.80 deg RMS and 0.42 deg
    in median on these crops: at a 10 px disc 0.5 mm of centre error moves an edge of the code
    ring by about 2 deg, and the few colour changes of one code do not cancel it.
    """
    heading = []
    for i in range(len(CASES)):
        c = _crop(i)
        calib = _calibration(c)
        settings = dataclasses.replace(detector.for_light(DetectorSettings(**radius_settings(calib)),
                                                          float(c["white"])), light_reference=0.0)
        detections = Localiser(calib, settings, tracking=False).locate(c["image"])
        k = int(np.flatnonzero(c["ids"] == c["robot_id"])[0])
        pose = detections.poses[detections.ids.tolist().index(int(c["robot_id"]))]
        heading.append(np.degrees(np.angle(np.exp(1j * (pose[2] - c["poses"][k, 2])))))
    assert np.sqrt(np.mean(np.square(heading))) <= 0.45, heading
    assert np.median(np.abs(heading)) <= 0.25, heading


def _coded_marker(centre, radius, cells, rotation, size=(48, 48), sigma=1.5, noise=2.0, seed=0):
    """A robot marker of ``radius`` px with the code cells (CODE_RINGS, CODE_BITS) +-1 (+1
    white), sector b of each ring from rotation + b 2 pi / CODE_BITS (rad, counter-clockwise in
    (x, y) pixels), 4x super-sampled, blurred and with noise: float (H, W)."""
    import cv2

    k = 4
    dx, dy = _supersampled_offsets(centre, size, k)
    rho = np.hypot(dx, dy) / radius
    n_bits = cells.shape[1]
    sector = (np.floor((np.arctan2(dy, dx) - rotation) / (2 * np.pi / n_bits)) % n_bits).astype(int)
    img = np.full(rho.shape, 200.0)
    img[rho < 1.0] = 40.0
    for ring, (lo, hi) in enumerate([(detector.INNER_RING_RHO, detector.SPLIT_RHO),
                                     (detector.SPLIT_RHO, detector.CODE_OUTER_RHO)]):
        band = (rho >= lo) & (rho < hi)
        img[band] = np.where(cells[ring][sector[band]] > 0, 200.0, 40.0)
    img[rho < detector.CENTRE_RHO] = 200.0
    img = cv2.GaussianBlur(img.reshape(size[0], k, size[1], k).mean(axis=(1, 3)), (0, 0), sigma)
    return img + np.random.default_rng(seed).normal(0.0, noise, img.shape)


@pytest.mark.parametrize("robot_id, offset", [(17, (0.2, 0.5)), (0, (0.5, -0.3)), (0, (0.2, 0.5)), (4, (0.2, 0.5))])
def test_fitted_code_gives_rotation_and_centre_of_a_small_blurred_marker(robot_id, offset):
    # a 10 px disc (640x480) under 1.5 px of blur with noise, read about a centre 0.5-0.6 px off
    # (the edge fit's error there): the fit of the blurred code finds the offset within 0.1 px
    # and the rotation within 0.45 deg (0.0-0.37 measured), where the signed steps at the
    # sector edges, read about that centre, are 0.9-1.8 deg off (robot 17 has the fewest
    # colour changes)
    from testbed.vision import marker_measurement as mm

    t = mm.tables()
    row = int(np.flatnonzero((t.kinds == detector.ROBOT) & (t.ids == robot_id))[0])
    n_bits = t.sector_centres.shape[0]
    cells = t.rotated_t[:, row * n_bits].reshape(-1, n_bits)
    radius, rotation, centre = 10.0, 0.7, np.array([23.4, 24.1])
    gray = _coded_marker(centre, radius, cells, rotation)
    start = centre + np.array(offset)
    values = mm.sample_points(gray, start + t.local * radius)
    stepped = mm.refine_rotation(values, t.n_rings, t.ring_len, t.n_code_rhos, t.edge_cos, t.edge_sin,
                                 t.sector_centres, t.rotated_t, row, rotation + 0.01)
    q = np.empty((t.rotated_t.shape[0] // n_bits, t.edge_cos.shape[0] // mm.CODE_FIT_STRIDE))
    ok, fitted, dx, dy = mm.fitted_pose(values, t.n_rings, t.ring_len, t.n_code_rhos, t.rotated_t, row, stepped, q,
                                        mm.CODE_FIT_CENTRE_PRIOR)
    assert ok
    assert abs(np.degrees(fitted - rotation)) < 0.45
    assert np.hypot(dx * radius - offset[0], dy * radius - offset[1]) < 0.1  # px
    assert abs(np.degrees(stepped - rotation)) > 0.8


def test_peaks_on_a_found_markers_card_are_not_retried(monkeypatch):
    # the peaks of the white-centre search within detector.BRIGHT_RETRY_TAKEN expected radii of
    # a marker it found (that marker's card margin and code sectors) are not tried again from
    # the rings' template; each crop's robot is still found
    calls = {"bright": [], "peaks": [], "ring": []}
    measure, ring_centres, bright = Localiser._measure, detector.ring_centres, detector.find_bright_centres

    def recording_measure(self, gray, centres, shapes, from_centre=None, *args, **kwargs):
        found = measure(self, gray, centres, shapes, from_centre, *args, **kwargs)
        if from_centre is not None and len(from_centre) and np.all(from_centre):
            calls["bright"].append(found.pixels)
        return found

    def recording_peaks(*args, **kwargs):
        centres, shapes = bright(*args, **kwargs)
        calls["peaks"].append(centres)
        return centres, shapes

    def recording_ring(gray, starts, radii):
        calls["ring"].append((np.array(starts), np.array(radii)))
        return ring_centres(gray, starts, radii)

    monkeypatch.setattr(Localiser, "_measure", recording_measure)
    monkeypatch.setattr(detector, "find_bright_centres", recording_peaks)
    monkeypatch.setattr(detector, "ring_centres", recording_ring)
    near_peaks = 0
    for i in range(len(CASES)):
        for key in calls:
            calls[key].clear()
        c = _crop(i)
        calib = _calibration(c)
        settings = dataclasses.replace(detector.for_light(DetectorSettings(**radius_settings(calib)), float(c["white"])),
                                       light_reference=0.0)
        detections = Localiser(calib, settings, tracking=False).locate(c["image"])
        assert int(c["robot_id"]) in detections.ids.tolist()
        if not calls["bright"] or not len(calls["bright"][0]):
            continue
        found = calls["bright"][0]
        radius = settings.expected_radii(found[:, 0], found[:, 1])
        peaks = calls["peaks"][0]
        d = np.linalg.norm(peaks[:, None, :] - found[None, :, :], axis=2)
        near_peaks += int(((d > 0.5 * radius[None, :]) & (d < detector.BRIGHT_RETRY_TAKEN * radius[None, :])).sum())
        for starts, radii in calls["ring"]:
            d = np.linalg.norm(starts[:, None, :] - found[None, :, :], axis=2)
            assert (d >= detector.BRIGHT_RETRY_TAKEN * radii[:, None]).all()
    assert near_peaks > 0  # (the crops have such peaks)
