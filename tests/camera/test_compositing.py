"""Compiled per-frame kernels of the renderer against their references (OpenCV, NumPy, the noise model)."""

import cv2
import numpy as np
import pytest

from testbed.camera import compositing, robot_geometry
from testbed.camera.compositing import (SUBROWS, TEXTURE_PAD, composite, finish_patches, outline_coverage,
                                        pad_texture, separable_blur, warp_texture)
from testbed.camera.effects import NoiseSource
from testbed.camera.robot_geometry import project_points, robot_patches, subpose_counts, texture_homography
from testbed.camera.synthetic import camera_from_settings


def _camera_arrays(camera):
    return camera.renderer._camera_arrays


@pytest.fixture
def fresh_renderer(tmp_path, monkeypatch):
    """``fresh_renderer(settings, seed=None)`` -> a new camera's renderer, to draw a reference frame
    with no state of earlier frames. Its static images (gain, background, noise buffer: pure
    functions of the settings, the same arrays drawn or read back, tests/camera/test_static_cache.py)
    are drawn by the first one and read back from this test's own folder by the others, so a test
    that wants a fresh renderer per frame does not draw the same background a dozen times."""
    from testbed.camera import static_cache

    monkeypatch.setattr(static_cache, "folder", lambda: tmp_path / "images")
    monkeypatch.setenv(static_cache.ENV, "1")
    return lambda settings, seed=None: camera_from_settings(settings, seed=seed, static_cache=True).renderer


@pytest.mark.parametrize("settings", [{}, {"tilt_deg": 15.0, "height_above_floor": 1.7, "yaw_deg": 30.0, "check_view": False}])
def test_project_points_matches_opencv(settings):
    camera = camera_from_settings(settings)
    m = camera.model
    pts = np.random.default_rng(0).uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 0.06], (200, 3))
    expected, _ = cv2.projectPoints(pts, m.rvec, m.tvec, m.camera_matrix, m.distortion)
    np.testing.assert_allclose(project_points(pts, *_camera_arrays(camera)), expected[:, 0], atol=1e-9)


def test_subpose_counts_follow_the_image_motion():
    camera = camera_from_settings({})
    r = camera.renderer
    start = np.array([[0.0, 0.0, 0.0], [0.2, 0.1, 1.0], [0.1, -0.3, 3.1], [0.0, 0.2, 0.0]])
    end = start + [[0.0, 0.0, 0.0], [0.004, 0.0, 0.0], [0.0, 0.0, -6.2], [0.1, 0.0, 0.0]]
    radius_px = r.scene.body.radius / r._texel
    counts = subpose_counts(start, end, *_camera_arrays(camera), r.marker_height, radius_px, 1.0, 16)
    c0, c1 = r.marker_centres(start), r.marker_centres(end)
    turn = np.abs((end[:, 2] - start[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    expected = np.clip(np.ceil(np.linalg.norm(c1 - c0, axis=1) + turn * radius_px), 1, 16)
    np.testing.assert_array_equal(counts, expected)
    assert counts.tolist()[0] == 1 and counts.tolist()[3] == 16


@pytest.mark.parametrize("settings", [{}, {"tilt_deg": 15.0, "height_above_floor": 1.7}])
def test_robot_patches_outline_is_the_hull_of_the_projected_body_and_maps_hit_the_marker(settings):
    camera = camera_from_settings(settings)
    r = camera.renderer
    start = np.array([[0.3, -0.25, 0.4], [-0.1, 0.2, 2.0]])
    end = start + [[0.01, 0.004, 0.2], [0.0, 0.0, 0.0]]
    counts = np.array([3, 1])
    half = np.array([30.0, 30.0])
    arrays = _camera_arrays(camera)
    lo, hi, hulls, sizes, maps = robot_patches(start, end, counts, half, *arrays, r._body_circle, r.marker_height,
                                               r.top_height, r._texel, r._margin, camera.width, camera.height)
    for i in range(2):
        for j in range(counts[i]):
            f = (j + 0.5) / counts[i]
            pose = start[i] + f * (end[i] - start[i])
            circle = r._body_circle + pose[:2]
            pts = np.vstack([np.column_stack([circle, np.zeros(len(circle))]),
                             np.column_stack([circle, np.full(len(circle), r.top_height)])])
            px = camera.model.project(pts) - lo[i]
            hull = cv2.convexHull(px.astype(np.float32))[:, 0]
            mine = hulls[i, j, :sizes[i, j]]
            assert sizes[i, j] == len(hull)
            assert cv2.contourArea(mine.astype(np.float32)) == pytest.approx(cv2.contourArea(hull), rel=1e-6)
            assert np.all(px.min(axis=0) > r._margin) and np.all(px.max(axis=0) < hi[i] - lo[i] - r._margin - 1)
            # The map takes the marker centre's pixel to the texture centre, and marker points to theirs.
            a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
            rho = np.array([0.0] + [0.02] * 12)
            ang = np.concatenate([[0.0], a]) + pose[2]
            marker = np.column_stack([pose[0] + rho * np.cos(ang), pose[1] + rho * np.sin(ang),
                                      np.full(13, r.marker_height)])
            pix = camera.model.project(marker) - lo[i]
            tex = np.column_stack([pix, np.ones(13)]) @ maps[i, j].T
            tex = tex[:, :2] / tex[:, 2:]
            expected = half[i] + np.column_stack([rho * np.cos(ang - pose[2]), rho * np.sin(ang - pose[2])]) / r._texel
            np.testing.assert_allclose(tex[0], expected[0], atol=1e-9)
            np.testing.assert_allclose(tex, expected, atol=0.05)


def _clipped_area(polygon, x0, y0):
    """Exact area of a convex polygon inside the unit square [x0, x0+1] x [y0, y0+1] (Sutherland-Hodgman)."""
    pts = [tuple(p) for p in polygon]
    for axis, bound, keep_above in ((0, x0, True), (0, x0 + 1, False), (1, y0, True), (1, y0 + 1, False)):
        out = []
        for k in range(len(pts)):
            a, b = pts[k], pts[(k + 1) % len(pts)]
            ina = (a[axis] >= bound) if keep_above else (a[axis] <= bound)
            inb = (b[axis] >= bound) if keep_above else (b[axis] <= bound)
            if ina:
                out.append(a)
            if ina != inb:
                t = (bound - a[axis]) / (b[axis] - a[axis])
                out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
        pts = out
        if not pts:
            return 0.0
    p = np.array(pts)
    return 0.5 * abs(np.dot(p[:, 0], np.roll(p[:, 1], 1)) - np.dot(p[:, 1], np.roll(p[:, 0], 1)))


def test_outline_coverage_is_the_exact_area():
    """Per pixel within 1 % of the exact area of the polygon in the pixel's square (a vertex inside a
    sub-scanline's slab is where it errs most); in total within 1e-4; clipped at the patch."""
    a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ellipse = np.column_stack([14.3 + 11.2 * np.cos(a) + 2.0 * np.sin(a), 12.8 + 7.7 * np.sin(a)])
    shifted = ellipse + [-6.0, 0.0]  # leaves the patch on the left
    for polygon in (ellipse, shifted):
        cov = outline_coverage(polygon[None], np.array([len(polygon)]), 1, 26, 30, SUBROWS)
        exact = np.array([[_clipped_area(polygon, j - 0.5, i - 0.5) for j in range(30)] for i in range(26)])
        assert np.abs(cov - exact).max() < 0.01
        assert cov.sum() == pytest.approx(exact.sum(), rel=1e-4)
    # Two sub-poses average their coverages.
    both = outline_coverage(np.stack([ellipse, shifted]), np.array([40, 40]), 2, 26, 30, SUBROWS)
    one = outline_coverage(ellipse[None], np.array([40]), 1, 26, 30, SUBROWS)
    other = outline_coverage(shifted[None], np.array([40]), 1, 26, 30, SUBROWS)
    np.testing.assert_allclose(both, 0.5 * (one + other), atol=1e-6)


def test_separable_blur_matches_opencv():
    image = np.random.default_rng(1).random((23, 31)).astype(np.float32)
    taps = np.array([0.05, 0.25, 0.4, 0.25, 0.05], dtype=np.float32)
    expected = cv2.sepFilter2D(image, cv2.CV_32F, taps, taps, borderType=cv2.BORDER_CONSTANT)
    np.testing.assert_allclose(separable_blur(image, taps), expected, atol=1e-6)


@pytest.mark.parametrize("perspective", [0.0, 2e-4])
def test_warp_texture_matches_opencv(perspective):
    rng = np.random.default_rng(2)
    texture = cv2.GaussianBlur(rng.random((41, 41)).astype(np.float32), (0, 0), 1.0)
    texture[:2] = texture[-2:] = 0
    texture[:, :2] = texture[:, -2:] = 0
    forward = np.array([[0.9, 0.3, 4.2], [-0.25, 0.95, 6.7], [perspective, -perspective, 1.0]])
    inverse = np.linalg.inv(forward)
    maps = inverse[None]
    mine = warp_texture(pad_texture(texture[None])[0], maps, 1, 52, 55)
    expected = cv2.warpPerspective(texture, inverse, (55, 52), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    # OpenCV interpolates at positions rounded to 1/32 px; these are exact.
    assert np.abs(mine - expected).max() < 0.02 * texture.max()
    assert np.abs(mine - expected).mean() < 1e-3
    # Two maps average.
    shifted = inverse @ np.array([[1.0, 0, -1.5], [0, 1, 0.5], [0, 0, 1]])
    two = warp_texture(pad_texture(texture[None])[0], np.stack([inverse, shifted]), 2, 52, 55)
    other = warp_texture(pad_texture(texture[None])[0], shifted[None], 1, 52, 55)
    np.testing.assert_allclose(two, 0.5 * (mine + other), atol=1e-6)


def test_composite_is_the_layer_formula():
    rng = np.random.default_rng(3)
    work = rng.integers(0, 256, (40, 50)).astype(np.int16)
    side = np.float32(0.37)
    gain = rng.uniform(100, 240, (40, 50)).astype(np.float32)
    colour = rng.uniform(-0.5, 0.5, (12, 15)).astype(np.float32)
    alpha = rng.uniform(0, 1, (12, 15)).astype(np.float32)
    lo, hi = np.array([20, 9]), np.array([35, 21])
    expected = work.astype(np.float64)
    t = expected[9:21, 20:35]
    expected[9:21, 20:35] = t + np.floor((side * gain[9:21, 20:35] - t) * alpha + colour * gain[9:21, 20:35] + 0.5)
    composite(work, lo, hi, colour, alpha, side, gain)
    assert np.abs(work - expected).max() <= 1  # float32 arithmetic in the kernel
    assert np.mean(work != expected) < 0.01


def test_finish_patches_noise_is_the_model_and_matches_the_noise_source():
    """Noise in patches: the model's exact sigma; within one grey level of NoiseSource.apply (table sigma)."""
    camera = camera_from_settings({"seed": 4})
    effects = camera.effects
    shape = (60, 70)
    rng = np.random.default_rng(5)
    clean = rng.integers(0, 256, shape).astype(np.int16)
    source = NoiseSource(shape, effects, seed=4)
    out = np.zeros(shape, dtype=np.uint8)
    work = clean[None].copy()
    background = np.full((1,) + shape, 7, dtype=np.int16)
    rects = np.array([[0, 60, 0, 70]])
    finish_patches(out, work, background, rects, source.unit_buffer, source.offset(9), effects.read_noise ** 2,
                   effects.shot_noise ** 2 / 255.0, np.zeros(0, np.uint8))
    assert np.all(work == 7)  # reset to the background
    o = source.offset(9)
    unit = source.unit_buffer[o:o + clean.size].reshape(shape) / 256.0
    exact = np.clip(np.floor(clean + unit * effects.noise_sigma(clean) + 0.5), 0, 255)
    assert np.abs(out - exact).max() <= 1 and np.mean(out != exact) < 0.01
    reference = source.apply(clean.copy(), 9, source.sigma_map(clean.astype(np.uint8)))
    assert np.abs(out.astype(int) - reference).max() <= 1


def test_kernels_release_the_gil():
    """Every compiled kernel is nogil, so a second thread runs while a frame is drawn."""
    kernels = [getattr(module, name) for module in (compositing, robot_geometry) for name in dir(module)
               if hasattr(getattr(module, name), "targetoptions")]
    assert len(kernels) >= 10
    assert all(k.targetoptions.get("nogil") for k in kernels)


def _noise_free_twin(settings):
    return camera_from_settings({**settings, "noise": 0.0})


def test_noise_statistics_in_robot_patches_and_background_follow_the_model():
    """Over frames of a still scene: mean = noise-free frame, s.d. = the model's, where a robot is and elsewhere."""
    settings = {"seed": 11}
    camera = camera_from_settings({**settings, "background_pool": 32})  # 32 independent backgrounds
    effects = camera.effects
    clean_camera = _noise_free_twin(settings)
    pose = np.array([[0.1, -0.05, 0.7]])
    clean = clean_camera.renderer.render(pose, pose, [3], 0).astype(float)
    frames = np.stack([camera.renderer.render(pose, pose, [3], k) for k in range(32)])  # float per region below
    c = camera.renderer.marker_centres(pose)[0].round().astype(int)
    robot = (slice(c[1] - 20, c[1] + 20), slice(c[0] - 20, c[0] + 20))
    floor = (slice(300, 420), slice(200, 320))
    for region in (robot, floor):
        diff = frames[(slice(None),) + region].astype(float) - clean[region]
        # The model's variance plus that of rounding to whole grey levels (1/12).
        variance = effects.noise_sigma(clean[region]) ** 2 + 1.0 / 12.0
        assert abs(diff.mean()) < 0.05
        assert np.sqrt(np.mean(diff ** 2)) == pytest.approx(np.sqrt(np.mean(variance)), rel=0.03)
        assert np.std(diff / np.sqrt(variance)) == pytest.approx(1.0, rel=0.03)


def test_still_scene_frames_differ_where_a_robot_is_and_the_background_repeats_with_the_pool():
    """Fresh noise in a robot's patch every frame; the background and the landmark cards repeat with their pools."""
    camera = camera_from_settings({"seed": 12})
    r = camera.renderer
    pool = r.background_pool_size
    pose = np.array([[0.0, 0.1, 0.2]])
    a = r.render(pose, pose, [1], 5)
    b = r.render(pose, pose, [1], 6)
    c = r.render(pose, pose, [1], 5 + pool)
    centre = r.marker_centres(pose)[0].round().astype(int)
    patch = (slice(centre[1] - 15, centre[1] + 15), slice(centre[0] - 15, centre[0] + 15))
    assert np.mean(a[patch] != b[patch]) > 0.5 and np.mean(a[patch] != c[patch]) > 0.5  # fresh noise
    assert np.mean(a[:200] != b[:200]) > 0.5  # neighbouring frames: other pool frames
    far = (slice(150, 250), slice(500, 700))  # bare floor away from the robot and the landmarks
    assert np.array_equal(a[far], c[far])  # the same pool frame: the background's noise repeats
    # The landmark cards have a pool of their own, 61 versions: other noise 16 frames on, the same 61 on.
    from testbed.camera.render import LANDMARK_POOL_FRAMES
    r0, r1, c0, c1 = r._landmark_rects[0]
    assert np.mean(a[r0:r1, c0:c1] != c[r0:r1, c0:c1]) > 0.5
    d = r.render(pose, pose, [1], 5 + LANDMARK_POOL_FRAMES)
    assert np.array_equal(a[r0:r1, c0:c1], d[r0:r1, c0:c1])
    assert not np.array_equal(a[far], d[far])


def test_crowded_frames_drawn_on_two_threads_equal_one_thread(monkeypatch):
    """Robot layers drawn on a second thread composite into exactly the single-thread image."""
    import testbed.camera.render as render
    camera = camera_from_settings({}, seed=4)
    xs = np.linspace(-0.4, 0.4, 5)
    poses = np.array([[x, y, x + 3 * y] for x in xs for y in xs[:4]])  # 20 robots, some touching
    poses[1, :2] = poses[0, :2] + [0.05, 0.02]
    # A far robot listed after the near one it touches (it leans over the near top in the image).
    poses[6, :2] = poses[5, :2] * (1 + 0.071 / np.linalg.norm(poses[5, :2]))
    ids = np.arange(len(poses))
    end = poses + [0.003, -0.002, 0.1]
    monkeypatch.setattr(render, "PARALLEL_MIN_ROBOTS", 2)
    threaded = camera.renderer.render(poses, end, ids, 3)
    # the same robots listed in reverse order (copied: the loop's pose arrays are contiguous, and a
    # reversed view would compile second specialisations of the geometry kernels for this test alone)
    reverse = slice(None, None, -1)
    threaded_reversed = camera.renderer.render(*(np.ascontiguousarray(a[reverse]) for a in (poses, end, ids)), 3)
    monkeypatch.setattr(render, "PARALLEL_MIN_ROBOTS", 10 ** 6)
    single = camera.renderer.render(poses, end, ids, 3)
    assert np.array_equal(threaded, single)
    assert np.array_equal(threaded_reversed, single)
    assert (threaded != camera.renderer.render(poses[:0], end[:0], ids[:0], 3)).any()



def test_crowded_frames_reuse_the_layers_of_robots_standing_still_with_the_same_image(monkeypatch, fresh_renderer):
    """Robots whose poses repeat get their last layer again; every frame equals one drawn afresh."""
    import testbed.camera.render as render

    drawn = []
    original = render.robot_layers
    monkeypatch.setattr(render, "robot_layers", lambda robots, *rest: (drawn.append(len(robots)),
                                                                        original(robots, *rest)))
    camera = camera_from_settings({}, seed=6)
    xs = np.linspace(-0.4, 0.4, 5)
    start = np.array([[x, y, x - 2 * y] for x in xs for y in xs[:4]])  # 20 robots: the crowded path
    ids = np.arange(len(start))
    moving = np.zeros(len(start), dtype=bool)
    moving[::3] = True
    poses = start.copy()
    for k in range(4):
        step = np.where(moving[:, None], [0.002 * (k + 1), -0.001, 0.03], 0.0)
        end = poses + step
        if k == 2:
            ids = ids.copy()
            ids[4] = 25  # another marker at the same pose: drawn afresh
        drawn.clear()
        kept = camera.renderer.render(poses, end, ids, k)
        # drawn afresh: the still robots from the second frame on, and robot 4 with its new marker
        assert sum(drawn) == (20 if k == 0 else 7 + (k == 2)), (k, drawn)
        fresh = fresh_renderer({}, seed=6).render(poses, end, ids, k)
        assert np.array_equal(kept, fresh), k
        poses = end
    last = camera.renderer._crowd_last
    assert last is not None and np.array_equal(last[0], ids)


def test_background_pool_setting():
    from testbed.errors import ConfigurationError
    assert camera_from_settings({}).renderer.background_pool_size == 4  # 720p grey: 4 frames in 4 MB
    assert camera_from_settings({"noise": 0.0}).renderer.background_pool_size == 1  # nothing to vary
    camera = camera_from_settings({"background_pool": 7})
    r = camera.renderer
    assert r.background_pool_size == 7
    empty = np.zeros((0, 3))
    floor = (slice(150, 250), slice(500, 700))
    assert np.array_equal(r.render(empty, empty, [], 2)[floor], r.render(empty, empty, [], 9)[floor])
    assert not np.array_equal(r.render(empty, empty, [], 2)[floor], r.render(empty, empty, [], 6)[floor])
    for bad in (0, 300, 2.5, "many"):
        with pytest.raises(ConfigurationError, match="background_pool"):
            camera_from_settings({"background_pool": bad})


def test_robots_standing_still_are_laid_again_from_their_kept_layers(fresh_renderer):
    """Layers reused for robots whose poses did not change give the frame a fresh renderer draws."""
    poses = np.array([[0.1, 0.1, 0.3], [-0.2, 0.05, 2.0], [0.3, -0.3, -1.0], [0.0, 0.0, 0.0]])
    end = poses + [0.002, -0.001, 0.05]
    ids = np.array([2, 5, 8, 11])
    camera = camera_from_settings({"seed": 9})
    r = camera.renderer
    r.render(poses, end, ids, 0)
    moved, moved_end = poses.copy(), end.copy()
    moved[1, 0] += 0.01
    moved_end[1, 0] += 0.01
    frames = [(poses, end, ids, 1), (moved, moved_end, ids, 2), (moved, moved_end, ids[::-1].copy(), 3),
              (moved[:3], moved_end[:3], ids[:3], 4), (moved, moved_end, ids, 5)]
    for p, e, i, k in frames:
        image = r.render(p, e, i, k)
        fresh = fresh_renderer({"seed": 9}).render(p, e, i, k)
        assert np.array_equal(image, fresh)
    # The still robots were not drawn again in the second frame: their kept layers were used.
    r.render(poses, end, ids, 6)
    reuse, _ = r._reusable_layers(poses, end, ids, np.zeros((4, 2), int), np.ones((4, 2), int))
    assert reuse.all()
    reuse, _ = r._reusable_layers(moved, moved_end, ids, np.zeros((4, 2), int), np.ones((4, 2), int))
    assert reuse.tolist() == [True, False, True, True]


def test_recycled_frames_equal_fresh_ones_and_a_held_frame_is_never_drawn_into(monkeypatch, fresh_renderer):
    """With ``recycle_frames`` a frame is drawn into an earlier one that nothing holds, copying back
    only its robots' patches: every image equals a fresh renderer's (moving, overlapping,
    vanishing and crowded robots, both pool slots), and a frame still held is left as it was."""
    import testbed.camera.render as render

    settings = {"seed": 5, "colour": True}
    camera = camera_from_settings(settings)
    r = camera.renderer
    r.recycle_frames = True
    assert r.background_pool_size >= 2
    copied_whole = []
    output_frame = r._output_frame
    monkeypatch.setattr(r, "_output_frame", lambda slot: (lambda got: (copied_whole.append(got[1]), got)[1])(
        output_frame(slot)))
    poses = np.array([[0.1, 0.1, 0.3], [-0.2, 0.05, 2.0], [0.3, -0.3, -1.0], [0.0, 0.0, 0.0]])
    ids = np.array([2, 5, 8, 11])
    touching = poses.copy()
    touching[1, :2] = touching[0, :2] + [0.06, 0.01]  # overlapping patches: the painter's-order path
    held = []
    for k in range(12):
        if k == 7:
            monkeypatch.setattr(render, "PARALLEL_MIN_ROBOTS", 2)  # the crowded path from here on
        p = (touching if k in (3, 4) else poses) + [0.01 * k, -0.004 * k, 0.2 * k]
        e = p + [0.003, 0.001, 0.05]
        n = 0 if k == 5 else 3 if k == 6 else 4
        image = r.render(p[:n], e[:n], ids[:n], k)
        fresh = fresh_renderer(settings).render(p[:n], e[:n], ids[:n], k)
        assert np.array_equal(image, fresh), k
        if k in (1, 8):
            held.append((image, image.copy()))  # kept by the caller: never drawn into again
        del image
    assert len(r._frames) <= render.RECYCLED_FRAMES
    assert copied_whole.count(False) >= 6  # frames were drawn into again, on each path
    for image, copy in held:
        assert np.array_equal(image, copy)


def test_recycled_frames_are_drawn_again_with_a_pool_of_many_backgrounds(monkeypatch, fresh_renderer):
    """A small grey camera keeps many noisy backgrounds (one per pool slot); a frame is drawn
    again only for its own slot, so enough frames are kept for every slot to come round."""
    settings = {"seed": 5, "width": 640, "height": 480}
    camera = camera_from_settings(settings)
    r = camera.renderer
    r.recycle_frames = True
    assert r.background_pool_size > 6
    copied_whole = []
    output_frame = r._output_frame
    monkeypatch.setattr(r, "_output_frame", lambda slot: (lambda got: (copied_whole.append(got[1]), got)[1])(
        output_frame(slot)))
    poses = np.array([[0.1, 0.1, 0.3], [-0.2, 0.05, 2.0]])
    ids = np.array([2, 5])
    rounds = 3
    for k in range(rounds * r.background_pool_size):
        p = poses + [0.01 * k, -0.004 * k, 0.2 * k]
        image = r.render(p, p + [0.003, 0.001, 0.05], ids, k)
        if k % 7 == 0:
            fresh = fresh_renderer(settings).render(p, p + [0.003, 0.001, 0.05], ids, k)
            assert np.array_equal(image, fresh), k
        del image
    # after the first round every frame is drawn into the one of its slot
    assert copied_whole.count(False) >= (rounds - 1) * r.background_pool_size
