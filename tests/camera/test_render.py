"""Renderer: geometry of the rendered markers against the ground truth, effects, determinism."""

import numpy as np
import pytest

from testbed.camera.effects import Effects
from testbed.camera.model import CameraModel
from testbed.camera.scene import Landmark, RobotBody, Scene
from testbed.camera.synthetic import SyntheticCamera, camera_from_settings
from testbed.vision import markers

FLOOR = 0.62
WHITE = 235.0


def _invisible_body_scene(**kw):
    """Robot bodies with the floor's reflectance, so only the marker differs from the floor."""
    return Scene(body=RobotBody(side_reflectance=FLOOR, top_reflectance=FLOOR), landmarks=(),
                 floor_reflectance=FLOOR, **kw)


def _darkness_centroid(image, centre, half=32):
    x0, y0 = int(round(centre[0])) - half, int(round(centre[1])) - half
    patch = image[y0:y0 + 2 * half, x0:x0 + 2 * half].astype(float)
    background = np.median(np.concatenate([patch[0], patch[-1], patch[:, 0], patch[:, -1]]))
    dark = np.clip(background - patch, 0, None)
    yy, xx = np.mgrid[y0:y0 + 2 * half, x0:x0 + 2 * half]
    return np.array([(dark * xx).sum() / dark.sum(), (dark * yy).sum() / dark.sum()])


@pytest.mark.parametrize("pose", [[0.0, 0.0, 0.0], [0.31, 0.27, 1.0], [-0.42, -0.40, 2.0], [0.41, -0.43, -1.3]])
def test_rendered_marker_centre_matches_truth(pose, disc_shapes):
    """Before noise, the rendered disc's centroid is its true projected centre within 0.1 px."""
    camera = SyntheticCamera(CameraModel.c525(height=1.6), _invisible_body_scene(), Effects.ideal(),
                             shapes=disc_shapes)
    frame, truth = camera.snapshot(np.array([pose]), [0])
    centroid = _darkness_centroid(frame.image, truth.marker_centres_px[0])
    assert np.linalg.norm(centroid - truth.marker_centres_px[0]) < 0.1


def test_rendered_centre_with_tilt_and_distortion_matches_projected_shape(disc_shapes):
    """With tilt and strong distortion the image of the disc is its projected outline (within 0.05 px).

    (Its centroid then differs from the projected centre by the perspective bias, which is real.)
    """
    model = CameraModel.c525(height=1.5, tilt_deg=15.0, distortion=(-0.12, 0.05, 0.001, -0.001, 0.0))
    camera = SyntheticCamera(model, _invisible_body_scene(), Effects.ideal(), shapes=disc_shapes)
    import cv2
    for pose in ([0.35, 0.3, 0.5], [-0.38, -0.35, -2.0]):
        frame, truth = camera.snapshot(np.array([pose]), [0])
        a = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
        outline = np.column_stack([pose[0] + 0.025 * np.cos(a), pose[1] + 0.025 * np.sin(a),
                                   np.full(a.size, markers.ROBOT_MARKER_HEIGHT)])
        m = cv2.moments(model.project(outline).astype(np.float32))
        expected = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
        centroid = _darkness_centroid(frame.image, truth.marker_centres_px[0])
        assert np.linalg.norm(centroid - expected) < 0.05


def test_marker_code_and_heading_are_drawn_where_the_design_says():
    """Sectors of both code rings read back as the design's cells, rotated by the heading."""
    camera = SyntheticCamera(CameraModel.c525(height=1.5), Scene(landmarks=()), Effects.ideal())
    geometry = markers.ROBOT_GEOMETRY
    middles = (0.5 * (geometry.code_inner + geometry.code_split), 0.5 * (geometry.code_split + geometry.code_outer))
    sector = 2 * np.pi / markers.CODE_BITS
    for marker_id, pose in [(3, [0.1, -0.2, 0.7]), (11, [-0.3, 0.25, -2.2]), (150, [0.2, 0.1, 2.0])]:
        frame, _ = camera.snapshot(np.array([pose]), [marker_id])
        angles = pose[2] + (np.arange(markers.CODE_BITS) + 0.5) * sector
        for ring, mid in enumerate(middles):
            pts = np.column_stack([pose[0] + mid * np.cos(angles), pose[1] + mid * np.sin(angles),
                                   np.full(angles.size, markers.ROBOT_MARKER_HEIGHT)])
            px = np.round(camera.model.project(pts)).astype(int)
            values = frame.image[px[:, 1], px[:, 0]]
            bits = values > 0.5 * WHITE * (markers.WHITE + markers.BLACK)
            np.testing.assert_array_equal(bits, markers.robot_marker_code(marker_id)[ring])


def test_marker_sits_at_its_height_parallax():
    camera = camera_from_settings({"effects": "ideal"})
    pose = np.array([[0.4, 0.35, 0.0]])
    _, truth = camera.snapshot(pose, [0])
    floor_px = camera.model.project(np.array([[0.4, 0.35, 0.0]]))[0]
    top_px = camera.model.project(np.array([[0.4, 0.35, markers.ROBOT_MARKER_HEIGHT]]))[0]
    np.testing.assert_allclose(truth.marker_centres_px[0], top_px)
    # 5.3 cm up at ~0.5 m off-axis seen from 1.5 m: ~13 px outwards at 720p.
    assert np.linalg.norm(top_px - floor_px) > 10


def test_body_hides_the_floor_and_landmarks():
    scene = Scene(landmarks=(Landmark(2, 0.0, 0.0),))
    camera = SyntheticCamera(CameraModel.c525(), scene, Effects.ideal())
    empty = camera.renderer.background
    frame, truth = camera.snapshot(np.array([[0.0, 0.0, 0.0]]), [0])
    # The landmark's dark outer ring is 34-36 mm from its centre: covered by the 35 mm body.
    ring = camera.model.project(np.array([[0.0, 0.0335, 0.0]]))[0]
    r, c = int(round(ring[1])), int(round(ring[0]))
    assert empty[r, c] < 40
    assert frame.image[r, c] > 50
    # Away from the robot the background is untouched.
    assert np.array_equal(frame.image[:100, :100], empty[:100, :100])


def test_robot_outside_the_image_is_clipped_not_an_error():
    camera = camera_from_settings({"effects": "ideal"})
    frame, truth = camera.snapshot(np.array([[0.98, 0.0, 0.0], [3.0, 3.0, 0.0]]), [0, 1])
    assert frame.image.shape == (720, 1280)
    assert truth.in_view.tolist() == [True, False] or truth.in_view.tolist() == [False, False]


def test_touching_robots_are_both_drawn():
    camera = SyntheticCamera(CameraModel.c525(), Scene(landmarks=()), Effects())
    poses = np.array([[0.0, 0.0, 0.0], [0.070, 0.0, 1.0], [0.035, 0.0606, 2.0]])
    frame, truth = camera.snapshot(poses, [0, 1, 2])
    for c in truth.marker_centres_px:  # the white centres of all three markers
        assert frame.image[int(round(c[1])), int(round(c[0]))] > 150


def test_same_seed_same_frame_other_seed_other_noise():
    poses = np.array([[0.1, 0.1, 0.3], [-0.2, 0.05, 2.0]])
    end = poses + [0.002, 0.001, 0.05]
    a = camera_from_settings({"seed": 5})
    b = camera_from_settings({"seed": 5})
    c = camera_from_settings({"seed": 6})
    ea, eb, ec = a.next_exposure(), b.next_exposure(), c.next_exposure()
    fa, _ = a.capture(ea, poses, end, [0, 1])
    fb, _ = b.capture(eb, poses, end, [0, 1])
    fc, _ = c.capture(ec, poses, end, [0, 1])
    assert np.array_equal(fa.image, fb.image)
    assert fa.t_ready == fb.t_ready
    assert not np.array_equal(fa.image, fc.image)
    # The next frame has new noise even with the robots in the same place.
    f2, _ = a.capture(a.next_exposure(), poses, end, [0, 1])
    assert not np.array_equal(fa.image, f2.image)


def test_noise_grows_with_the_signal():
    effects = Effects(illumination_gradient=(0, 0), vignetting=0.0, fixed_pattern=0.0, psf_sigma=0.0,
                      read_noise=1.0, shot_noise=4.0)
    # 40 prepared backgrounds: 40 independent noise draws on the bare floor.
    camera = SyntheticCamera(CameraModel.c525(), Scene(landmarks=(), floor_reflectance=0.8,
                                                        surround_reflectance=0.1), effects, seed=3,
                             background_pool=40)
    frames = np.stack([camera.renderer.render(np.zeros((0, 3)), np.zeros((0, 3)), [], k) for k in range(40)])
    # the regions in floating point (not the whole 40 frames: 300 MB of float64 to fill)
    bright = frames[:, 300:420, 560:720].astype(float)  # arena floor
    dark = frames[:, 300:420, 0:120].astype(float)  # surround
    for region, reflectance in ((bright, 0.8), (dark, 0.1)):
        level = reflectance * 235.0
        measured = region.std(axis=0).mean() / np.sqrt(39.0 / 40.0)
        assert measured == pytest.approx(float(effects.noise_sigma(level)), rel=0.08)
        assert region.mean() == pytest.approx(level, abs=0.6)


def test_motion_blur_smears_along_the_motion_and_keeps_the_centre(disc_shapes):
    effects = Effects.ideal()
    blurred = Effects(**{**effects.__dict__, "motion_blur": True})
    model = CameraModel.c525(height=1.6)
    static = SyntheticCamera(model, _invisible_body_scene(), effects, shapes=disc_shapes)
    moving = SyntheticCamera(model, _invisible_body_scene(), blurred, shapes=disc_shapes)
    start = np.array([[0.0, 0.0, 0.0]])
    end = np.array([[0.012, 0.0, 0.0]])  # 12 mm during the exposure: ~9 px
    exposure = moving.next_exposure()
    frame, truth = moving.capture(exposure, start, end, [0])
    sharp, _ = static.capture(exposure, start, end, [0])
    c = truth.marker_centres_px[0]
    centroid = _darkness_centroid(frame.image, c, half=40)
    assert np.linalg.norm(centroid - c) < 0.15
    u, v = int(round(c[0])), int(round(c[1]))
    row = frame.image[v, u - 40:u + 40].astype(float)
    col = frame.image[v - 40:v + 40, u].astype(float)
    sharp_row = sharp.image[v, u - 40:u + 40].astype(float)
    # Transition widths (pixels strictly between dark and floor) along x grow; along y do not.
    def transition(profile):
        lo, hi = profile.min(), np.median(profile)
        return int(np.sum((profile > lo + 0.1 * (hi - lo)) & (profile < hi - 0.1 * (hi - lo))))
    assert transition(row) >= transition(sharp_row) + 6
    assert transition(col) <= transition(sharp_row) + 2


def test_illumination_and_vignetting_darken_the_corners():
    camera = camera_from_settings({"noise": 0.0, "illumination_gradient": [0.0, 0.0], "vignetting": 0.3,
                                   "fixed_pattern": 0.0})
    bg = camera.renderer.background.astype(float)
    assert bg[360, 640] > bg[20, 640]
    camera = camera_from_settings({"noise": 0.0, "illumination_gradient": [0.3, 0.0], "vignetting": 0.0,
                                   "fixed_pattern": 0.0})
    tilted = camera.renderer.background.astype(float)
    # Brighter towards +x (image right) by 30 % per metre of floor.
    x = camera.model.pixel_to_plane(np.array([[900.0, 360.0], [380.0, 360.0]]))[:, 0]
    expected = (1 + 0.3 * x[0]) / (1 + 0.3 * x[1])
    assert tilted[360, 900] / tilted[360, 380] == pytest.approx(expected, rel=0.01)


def test_colour_and_jpeg():
    poses = np.array([[0.1, 0.1, 0.3]])
    grey = camera_from_settings({"seed": 1, "noise": 0.0})
    colour = camera_from_settings({"seed": 1, "noise": 0.0, "colour": True})
    jpeg = camera_from_settings({"seed": 1, "noise": 0.0, "jpeg_quality": 80})
    g, _ = grey.snapshot(poses, [0])
    c, _ = colour.snapshot(poses, [0])
    j, _ = jpeg.snapshot(poses, [0])
    assert g.image.shape == (720, 1280) and c.image.shape == (720, 1280, 3) and c.image.dtype == np.uint8
    # The marker is printed grey: all channels agree on it.
    centre = _.marker_centres_px[0].round().astype(int)
    assert np.ptp(c.image[centre[1], centre[0]].astype(int)) <= 2
    diff = np.abs(j.image.astype(int) - g.image.astype(int))
    assert 0 < diff.mean() < 2.0


def test_ground_truth_is_not_in_the_frame():
    import dataclasses
    from testbed.camera.frame import Frame
    assert {f.name for f in dataclasses.fields(Frame)} == {"image", "t_exposure", "t_ready", "index", "exposure"}


def test_bad_robot_input_is_named():
    from testbed.errors import ConfigurationError
    camera = camera_from_settings({})
    with pytest.raises(ConfigurationError, match="marker ID"):
        camera.snapshot(np.zeros((1, 3)), [999])
    with pytest.raises(ConfigurationError, match="same robots"):
        camera.snapshot(np.zeros((2, 3)), [0])
    with pytest.raises(ConfigurationError, match="repeat"):
        camera.snapshot(np.array([[0, 0, 0], [0.2, 0, 0]]), [1, 1])


def test_noise_level_map_is_restored_after_touching_robots():
    """Frames after a frame with overlapping robot patches have the same noise as before it."""
    camera = camera_from_settings({"seed": 8})
    empty = np.zeros((0, 3))
    before = camera.renderer.render(empty, empty, [], frame_index=3)
    close = np.array([[0.0, 0.0, 0.0], [0.072, 0.0, 1.0], [0.036, 0.062, 2.0]])
    camera.renderer.render(close, close, [0, 1, 2], frame_index=4)
    after = camera.renderer.render(empty, empty, [], frame_index=3)
    assert np.array_equal(before, after)


@pytest.mark.parametrize("marker_id, pose", [(0, [0.0, 0.0, 0.0]), (5, [0.33, -0.28, 2.5]), (17, [-0.41, 0.39, -0.8])])
def test_real_marker_white_centre_is_at_the_true_centre(marker_id, pose):
    """The design's white centre disc, rendered through the C525 model, is centred on the truth."""
    camera = camera_from_settings({"effects": "ideal"})
    frame, truth = camera.snapshot(np.array([pose]), [marker_id])
    c = truth.marker_centres_px[0]
    g = markers.ROBOT_GEOMETRY
    radius_px = 0.5 * (g.centre + g.code_inner) / camera.model.ground_sampling_distance(markers.ROBOT_MARKER_HEIGHT)
    x0, y0 = int(c[0]) - 12, int(c[1]) - 12
    patch = frame.image[y0:y0 + 25, x0:x0 + 25].astype(float)
    yy, xx = np.mgrid[y0:y0 + 25, x0:x0 + 25]
    inside = np.hypot(xx - c[0], yy - c[1]) < radius_px
    weight = np.clip(patch - markers.BLACK * WHITE, 0, None) * inside
    centroid = np.array([(weight * xx).sum(), (weight * yy).sum()]) / weight.sum()
    assert np.linalg.norm(centroid - c) < 0.1


def test_robot_patches_hold_the_whole_blurred_robot():
    """Drawing with generous patch margins changes nothing: the default patch misses no pixel."""
    poses = np.array([[0.2, 0.1, 0.4], [-0.3, -0.25, 2.0], [0.44, -0.44, 1.0]])
    end = poses + [0.006, -0.004, 0.3]
    tight = camera_from_settings({"noise": 0.0, "psf_sigma": 1.2})
    loose = camera_from_settings({"noise": 0.0, "psf_sigma": 1.2})
    loose.renderer._margin = 12
    a = tight.renderer.render(poses, end, [0, 1, 2])
    b = loose.renderer.render(poses, end, [0, 1, 2])
    assert np.array_equal(a, b)


def _touching_pair_outwards(camera, near_xy, gap=0.0):
    """Poses (2,3) of a near robot and a far one touching it (``gap`` m apart) straight out from the camera's foot."""
    foot = camera.model.centre[:2]
    near = np.asarray(near_xy, dtype=float)
    out = (near - foot) / np.linalg.norm(near - foot)
    far = near + (2 * camera.scene.body.radius + gap) * out
    return np.array([[*near, 0.4], [*far, 1.3]])


def _card_pixels(camera, pose, radius=0.0275):
    """Rows and columns of the pixels the card of a robot at ``pose`` covers (its image, sampled densely)."""
    r, a = np.meshgrid(np.linspace(0.0, radius, 60), np.linspace(0.0, 2 * np.pi, 360, endpoint=False))
    pts = np.column_stack([pose[0] + (r * np.cos(a)).ravel(), pose[1] + (r * np.sin(a)).ravel(),
                           np.full(r.size, markers.ROBOT_MARKER_HEIGHT)])
    px = np.unique(np.round(camera.model.project(pts)).astype(int), axis=0)
    return px[:, 1], px[:, 0]


@pytest.mark.parametrize("settings, near_xy", [
    ({"noise": 0.0}, [0.33, 0.30]),  # overhead, lens blur and shading on
    ({"effects": "ideal", "tilt_deg": 15.0, "height_above_floor": 1.7}, [0.30, 0.30]),
    ({"noise": 0.0, "yaw_deg": 90.0}, [-0.36, -0.28]),
])
def test_far_robot_does_not_paint_over_the_near_marker(settings, near_xy):
    """A touching robot farther from the camera hides none of the near robot's card, in either list order.

    The far robot's side leans towards the image centre by perspective and covers part of the near
    robot's top in the image; the near top is nearer the camera, so it must stay on top.
    """
    camera = camera_from_settings(settings)
    renderer = camera.renderer
    poses = _touching_pair_outwards(camera, near_xy)
    near, far = poses[:1], poses[1:]
    rows, cols = _card_pixels(camera, poses[0])
    alone = renderer.render(near, near, [0]).astype(int)[rows, cols]
    # The setup is the reported one: the far robot alone darkens much of the near card's image.
    far_alone = renderer.render(far, far, [1]).astype(int)[rows, cols]
    background = renderer.background.astype(int)[rows, cols]
    assert np.sum(np.abs(far_alone - background) > 20) > 50
    for order in ([0, 1], [1, 0]):
        image = renderer.render(poses[order], poses[order], np.array([0, 1])[order]).astype(int)
        np.testing.assert_array_equal(image[rows, cols], alone)


def test_image_does_not_depend_on_the_order_robots_are_listed():
    """A cluster of touching, moving robots gives the same frame (noise included) for any list order."""
    camera = camera_from_settings({"seed": 2})
    ring = np.linspace(0.0, 2 * np.pi, 6, endpoint=False)
    centre = np.array([0.30, -0.28])
    xy = np.vstack([centre, centre + 0.0705 * np.column_stack([np.cos(ring), np.sin(ring)])])
    poses = np.column_stack([xy, np.linspace(0.0, 3.0, len(xy))])
    end = poses + [0.002, -0.001, 0.08]
    ids = np.arange(len(poses))
    reference = camera.renderer.render(poses, end, ids, 5).copy()
    rng = np.random.default_rng(0)
    for _ in range(4):
        p = rng.permutation(len(poses))
        assert np.array_equal(camera.renderer.render(poses[p], end[p], ids[p], 5), reference)


def test_painter_order_lays_far_before_near_where_patches_overlap_and_keeps_list_order_elsewhere():
    from testbed.camera.render import painter_order
    centre = np.array([0.0, -0.4, 1.6])
    robots_xy = np.array([[0.0, 0.0], [0.3, 0.3], [0.0, -0.8], [0.0, 0.3], [0.3, 0.1]])
    # Horizontal distances from the foot (0, -0.4): 0.4, 0.76, 0.4, 0.7, 0.58.
    lo = np.zeros((5, 2), dtype=int)
    hi = np.full((5, 2), 100)
    assert painter_order(centre, robots_xy, lo, hi) == [1, 3, 4, 0, 2]  # all overlap: ties in list order
    assert painter_order(centre[:2], robots_xy[::-1], lo, hi) == [3, 1, 0, 2, 4]
    # Patches side by side in a row: robots 0-1 overlap, 2 stands alone, 3-4 overlap through their edges.
    lo = np.array([[0, 0], [90, 0], [300, 0], [500, 0], [590, 0]])
    hi = lo + 100
    assert painter_order(centre, robots_xy, lo, hi) == [1, 0, 2, 3, 4]
    # Robot 4 moved onto 0 and 1: it goes before 0 (nearer), 1 before it (farther); 2 and 3 keep their places.
    lo[4] = [50, 50]
    hi[4] = [150, 150]
    assert painter_order(centre, robots_xy, lo, hi) == [1, 4, 0, 2, 3]
    # Far robots already listed before the near ones they overlap: the list order stands.
    lo = np.zeros((5, 2), dtype=int)
    hi = np.full((5, 2), 100)
    assert painter_order(centre, robots_xy[[1, 3, 4, 0, 2]], lo, hi) == [0, 1, 2, 3, 4]


def test_painter_order_on_random_layouts():
    """A permutation in which every robot comes after all farther robots whose patches overlap it."""
    from testbed.camera.render import painter_order
    rng = np.random.default_rng(7)
    for n in (2, 5, 30, 100):
        xy = rng.uniform(-0.5, 0.5, (n, 2))
        lo = rng.integers(0, 1000, (n, 2))
        hi = lo + rng.integers(0, 120, (n, 2))  # some empty
        order = painter_order(np.array([0.05, -0.1, 1.5]), xy, lo, hi)
        assert sorted(order) == list(range(n))
        place = np.empty(n, dtype=int)
        place[order] = np.arange(n)
        d2 = np.sum((xy - [0.05, -0.1]) ** 2, axis=1)
        for i in range(n):
            for j in range(n):
                if i != j and np.all(lo[i] < hi[j]) and np.all(lo[j] < hi[i]) and d2[i] > d2[j]:
                    assert place[i] < place[j]


def test_capture_without_truth_gives_the_same_frame_and_no_truth():
    poses = np.array([[0.1, 0.1, 0.3], [-0.2, 0.05, 2.0]])
    end = poses + [0.002, 0.001, 0.04]
    a, b = camera_from_settings({}, seed=2), camera_from_settings({}, seed=2)
    exposure_a, exposure_b = a.next_exposure(), b.next_exposure()
    frame, truth = a.capture(exposure_a, poses, end, [3, 4])
    bare, none = b.capture(exposure_b, poses, end, [3, 4], truth=False)
    assert none is None and truth is not None
    assert np.array_equal(frame.image, bare.image) and frame.image.any()
    assert (frame.t_exposure, frame.t_ready, frame.index) == (bare.t_exposure, bare.t_ready, bare.index)
