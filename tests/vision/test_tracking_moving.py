"""Tracking on the independent generator's frames with the robots moving between frames
(imagegen.tags.draw_next_frame: every robot 3.4 mm on and 2.6 deg turned at mid-exposure, 1-2 px
at 640x480, with motion blur): the windows' misses read again without a full search, a window
that read without moving read again from the white centre, and a robot lost for a frame looked
for where it was last seen."""

import numpy as np
import pytest

from imagegen import evaluate, tags
from testbed.vision import localiser as localiser_module
from testbed.vision.localiser import Localiser


@pytest.fixture(scope="module")
def moving():
    """{(condition, seed): (first frame, its truth, next frame, its truth)}."""
    out = {}
    for key in (("vga-blur1.5", 0), ("vga-blur1.5", 3)):
        images, truth = tags.draw_families(*key, families=("ours",))
        later, later_truth = tags.draw_next_frame(*key)
        out[key] = (images["ours"], truth, later, later_truth)
    return out


def _tracker(truth):
    return Localiser(evaluate.true_calibration(truth), tracking=True, full_search_interval=10 ** 9,
                     landmark_interval=10 ** 9)


def _errors_mm(detections, truth) -> dict:
    out = {}
    for marker_id, pose in zip(detections.ids, detections.poses):
        k = np.flatnonzero(truth.ids == marker_id)
        assert len(k), f"ID {marker_id} is not in the scene"
        out[int(marker_id)] = 1e3 * float(np.hypot(*(pose[:2] - truth.poses[k[0], :2])))
    return out


def test_the_windows_misses_are_read_again_without_a_full_search(moving, monkeypatch):
    first, truth, later, later_truth = moving[("vga-blur1.5", 0)]
    tracker = _tracker(truth)
    seen = tracker.locate(first)
    assert len(seen.ids) == 8
    tracks = tracker._tracks
    windows = tracker._measure(later, tracks.centres + tracks.velocities, tracks.shapes, None, True, tracks.ids)
    assert len(windows.ids) <= 5  # (the windows alone lose three or more of the eight)
    tracked = tracker.locate(later)
    assert not tracked.full_search
    errors = _errors_mm(tracked, later_truth)
    assert sorted(errors) == sorted(seen.ids.tolist())
    assert max(errors.values()) < 0.5
    # without the second readings the frame falls back to a full search
    before = _tracker(truth)
    before.locate(first)
    monkeypatch.setattr(Localiser, "_recovered_tracks", lambda self, gray, found, centres, tracks:
                        localiser_module._Found.empty())
    assert before.locate(later).full_search


def test_a_window_that_read_without_moving_is_read_again(moving):
    first, truth, later, later_truth = moving[("vga-blur1.5", 3)]
    tracker = _tracker(truth)
    tracker.locate(first)
    tracks = tracker._tracks
    centres = tracks.centres + tracks.velocities
    windows = tracker._measure(later, centres, tracks.shapes, None, True, tracks.ids)
    stuck, _ = tracker._window_checks(windows, tracks, centres)
    assert stuck is not None
    window_errors = _errors_mm(windows, later_truth)
    off = [i for i in windows.ids[stuck].tolist() if window_errors[i] > 1.5]
    assert off  # (a window read a pixel from where the marker now is)
    tracked = tracker.locate(later)
    assert not tracked.full_search
    errors = _errors_mm(tracked, later_truth)
    for marker_id in off:
        assert errors[marker_id] < 0.5, (marker_id, window_errors[marker_id], errors[marker_id])
    # the other windows' readings stand as they were
    for marker_id in windows.ids[~stuck].tolist():
        assert errors[marker_id] == pytest.approx(window_errors[marker_id], abs=1e-9)


def _covered(image, centre, radius):
    """``image`` with the disc of ``radius`` px about ``centre`` painted the grey around it."""
    out = image.copy()
    v, u = np.mgrid[:image.shape[0], :image.shape[1]]
    d = np.hypot(u - centre[0], v - centre[1])
    out[d < radius] = np.median(image[(d > 1.1 * radius) & (d < 1.4 * radius)])
    return out


def test_a_robot_lost_for_a_frame_is_looked_for_where_it_was(moving, monkeypatch):
    first, truth, _, _ = moving[("vga-blur1.5", 0)]
    gone = int(truth.ids[2])

    def run(frames_covered):
        tracker = _tracker(truth)
        seen = tracker.locate(first)
        k = int(np.argmax(seen.ids == gone))
        radius = 2.0 * float(tracker._settings.expected_radii(seen.pixels[k:k + 1, 0], seen.pixels[k:k + 1, 1])[0])
        covered = _covered(first, seen.pixels[k], radius)
        for _ in range(frames_covered):
            hidden = tracker.locate(covered)
            assert gone not in hidden.ids.tolist()
        return tracker, tracker.locate(first)

    tracker, back = run(1)
    assert not back.full_search
    assert gone in back.ids.tolist() and len(back.ids) == 8
    assert not len(tracker._coasting)
    # a robot that stays gone is looked for in the COAST_FRAMES frames after the one that lost it
    tracker, back = run(localiser_module.COAST_FRAMES)
    assert not back.full_search and gone in back.ids.tolist()
    tracker, back = run(localiser_module.COAST_FRAMES + 1)
    assert not back.full_search and gone not in back.ids.tolist()
    # and without coasting it is not looked for at all until the next full search
    monkeypatch.setattr(localiser_module, "COAST_FRAMES", 0)
    tracker, back = run(1)
    assert not back.full_search and gone not in back.ids.tolist()


def test_window_checks_kernel_matches_its_array_form():
    from testbed.vision import track_update

    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        track_ids = np.sort(rng.choice(100, n, replace=False)).astype(np.int64)
        centres, shapes = rng.uniform(0, 640, (n, 2)), rng.uniform(5, 15, (n, 3))
        track_confidence = rng.uniform(0.1, 1.0, n) if rng.uniform() < 0.8 else np.zeros(0)
        rows = rng.choice(n, int(rng.integers(0, n + 1)), replace=False)
        pixels, found_shapes = centres[rows].copy(), shapes[rows].copy()
        moved = rng.uniform(size=len(rows)) < 0.5
        pixels[moved, int(rng.integers(2))] += rng.choice([1e-9, 0.3])
        found_shapes[rng.uniform(size=len(rows)) < 0.2, 2] += 1e-6
        confidence = rng.uniform(0.05, 1.0, len(rows))
        ids = track_ids[rows]
        stuck, doubtful = track_update.window_checks(ids, pixels, found_shapes, confidence, track_ids, centres,
                                                     shapes, track_confidence, 0.7)
        k = np.searchsorted(track_ids, ids)
        np.testing.assert_array_equal(stuck, np.all(pixels == centres[k], axis=1)
                                      & np.all(found_shapes == shapes[k], axis=1))
        expected = (confidence < 0.7 * track_confidence[k] if len(track_confidence)
                    else np.zeros(len(rows), bool))
        np.testing.assert_array_equal(doubtful, expected)
        order = track_update.in_id_order(ids, confidence)
        np.testing.assert_array_equal(order, confidence[np.argsort(ids)])


def test_the_next_frames_move_every_robot_by_the_step_and_turn(moving):
    _, truth, _, later = moving[("vga-blur1.5", 0)]
    mid = 1.0 - 0.5 * tags.NEXT_FRAME_EXPOSURE  # (the truth is at mid-exposure)
    moved = np.hypot(*(later.poses[:, :2] - truth.poses[:, :2]).T)
    np.testing.assert_allclose(moved, tags.NEXT_FRAME_STEP * mid, rtol=1e-3)
    turned = np.abs(np.angle(np.exp(1j * (later.poses[:, 2] - truth.poses[:, 2]))))
    np.testing.assert_allclose(turned, tags.NEXT_FRAME_TURN * mid, rtol=1e-9)
    _, two = tags.draw_next_frame("vga-blur1.5", 0, frames=2)
    turned = np.abs(np.angle(np.exp(1j * (two.poses[:, 2] - truth.poses[:, 2]))))
    np.testing.assert_allclose(turned, tags.NEXT_FRAME_TURN * (1 + mid), rtol=1e-9)
    # (each robot keeps its direction: the second frame's step continues the first's)
    onward = np.hypot(*(two.poses[:, :2] - truth.poses[:, :2]).T)
    assert np.all(onward > moved + 0.9 * tags.NEXT_FRAME_STEP)
    with pytest.raises(ValueError, match="at least 1"):
        tags.draw_next_frame("vga-blur1.5", 0, frames=0)
