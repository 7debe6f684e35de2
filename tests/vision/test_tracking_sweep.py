"""Tracking that finds what it does not track, and windows judged by the open set of codes, on the
independent generator's frames (imagegen.tags): the sweep of one band of the frame a tracked
frame (Localiser ``sweep``), the white-centre peaks of a band (detector.find_bright_centres
``rows``), and a window that only the arena's codes read giving way to a white-centre reading."""

import numpy as np
import pytest

from imagegen import evaluate, tags
from testbed.vision import detector
from testbed.vision.localiser import Localiser
from tests.vision.test_tracking_moving import _covered, _errors_mm


@pytest.mark.parametrize("condition, seed", [("vga-hard", 0), ("720p-nominal", 2), ("1080p-20", 0)])
def test_the_bands_peaks_are_the_whole_frames(condition, seed):
    images, truth = tags.draw_families(condition, seed, families=("ours",))
    gray = detector.to_gray(images["ours"])
    settings = detector.for_light(Localiser(evaluate.true_calibration(truth)).settings, detector.white_level(gray))
    whole, _ = detector.find_bright_centres(gray, settings, limit=10 ** 4, ringed_only=True)
    assert len(whole) >= len(truth.ids)

    def key(points):
        return sorted(map(tuple, np.round(points, 9)))

    h = gray.shape[0]
    for bands in (2, 3, 7):
        parts = [detector.find_bright_centres(gray, settings, limit=10 ** 4, ringed_only=True,
                                              rows=(k * h // bands, (k + 1) * h // bands))[0] for k in range(bands)]
        assert key(np.concatenate(parts)) == key(whole), bands
        for k, part in enumerate(parts):
            assert ((part[:, 1] >= k * h // bands - 1) & (part[:, 1] < (k + 1) * h // bands + 1)).all()


def _sweep_run(robot_ids, sweep, frames=2):
    """A sharp 640x480 scene whose first frame has one marker covered: the IDs each next frame
    (moving) reports, whether any was searched in full, the covered robot's ID and image row."""
    condition, seed = "vga-4", 0
    images, truth = tags.draw_families(condition, seed, families=("ours",))
    calibration = evaluate.true_calibration(truth)
    searcher = Localiser(calibration, tracking=False)
    seen = searcher.locate(images["ours"])
    k = int(np.argmax(seen.pixels[:, 1]))  # (the lowest in the image: the second band of two)
    radius = float(searcher.settings.expected_radii(seen.pixels[k:k + 1, 0], seen.pixels[k:k + 1, 1])[0])
    first = _covered(images["ours"], seen.pixels[k], 1.6 * radius)
    tracker = Localiser(calibration, tracking=True, full_search_interval=10 ** 9, landmark_interval=10 ** 9,
                        robot_ids=truth.ids if robot_ids else None, sweep=sweep)
    assert seen.ids[k] not in tracker.locate(first).ids
    out = []
    for n in range(1, frames + 1):
        image, later = tags.draw_next_frame(condition, seed, frames=n)
        found = tracker.locate(image)
        assert max(_errors_mm(found, later).values()) < 0.5
        out.append((set(found.ids.tolist()), found.full_search))
    return out, int(seen.ids[k]), float(seen.pixels[k, 1])


def test_the_sweep_finds_a_robot_the_first_search_missed_in_its_band():
    frames, hidden, row = _sweep_run(robot_ids=True, sweep="missing")
    assert row >= 240  # (the second band of two)
    assert not any(full for _, full in frames)
    assert hidden not in frames[0][0] and hidden in frames[1][0]
    # in every tracked frame (no IDs given), the same
    frames, _, _ = _sweep_run(robot_ids=False, sweep="always")
    assert hidden not in frames[0][0] and hidden in frames[1][0]


@pytest.mark.parametrize("robot_ids, sweep", [(True, "off"), (False, "missing")])
def test_without_the_sweep_tracking_waits_for_a_full_search(robot_ids, sweep):
    frames, hidden, _ = _sweep_run(robot_ids, sweep)
    assert not any(full for _, full in frames)
    assert all(hidden not in ids and len(ids) == 3 for ids, _ in frames)


def test_the_sweep_arguments_are_checked():
    with pytest.raises(ValueError, match="sweep must be one of"):
        Localiser(sweep="sometimes")
    with pytest.raises(ValueError, match="sweep_bands must be at least 1"):
        Localiser(sweep_bands=0)


def _tracking_with_ids(condition, seed, robot):
    """A tracker given the scene's IDs after its first frame (which finds ``robot``), the scene's
    truth, and its next frame with that frame's truth."""
    images, truth = tags.draw_families(condition, seed, families=("ours",))
    later, later_truth = tags.draw_next_frame(condition, seed)
    tracker = Localiser(evaluate.true_calibration(truth), tracking=True, full_search_interval=10 ** 9,
                        landmark_interval=10 ** 9, robot_ids=truth.ids)
    assert robot in tracker.locate(images["ours"]).ids
    return tracker, truth, later, later_truth


def test_a_window_only_the_arenas_codes_read_gives_way_to_its_white_centre():
    condition, seed, robot = "vga-blur1.5", 8, 19
    tracker, truth, later, later_truth = _tracking_with_ids(condition, seed, robot)
    assert tracker.tracking_measurer() is not tracker.plane_measurer()
    tracks = tracker._tracks
    centres = tracks.centres + tracks.velocities
    by_open = tracker._measure(later, centres, tracks.shapes, None, True, tracks.ids, arena=False)
    by_arena = tracker._measure(later, centres, tracks.shapes, None, True, tracks.ids)
    assert robot not in by_open.ids and robot in by_arena.ids
    assert _errors_mm(by_arena, later_truth)[robot] > 1.5  # (the arena's codes pass a reading 1.8 mm off)
    tracked = tracker.locate(later)
    assert not tracked.full_search
    errors = _errors_mm(tracked, later_truth)
    assert robot in errors and errors[robot] < 0.7
    # the other windows' readings stand as the open set read them
    open_errors = _errors_mm(by_open, later_truth)
    for marker_id, error in open_errors.items():
        assert errors[marker_id] == pytest.approx(error, abs=1e-9)
    # without the IDs, the open set is the windows' only measurer
    assert Localiser(evaluate.true_calibration(truth)).tracking_measurer() is not None
    plain = Localiser(evaluate.true_calibration(truth))
    assert plain.tracking_measurer() is plain.plane_measurer()


def test_a_track_read_again_is_judged_by_the_open_set_first():
    """640x480 hard, scene 9: its robot 9, lost by its window in the next frame, was read again
    2.0 mm off when every start was judged by the arena's codes at once."""
    condition, seed, robot = "vga-hard", 9, 9
    tracker, truth, later, later_truth = _tracking_with_ids(condition, seed, robot)
    tracked = tracker.locate(later)
    assert not tracked.full_search
    errors = _errors_mm(tracked, later_truth)
    assert robot in errors and errors[robot] < 0.7, errors


def _code_ring_blacked(image, centre, radius):
    """``image`` with the code ring of the marker of disc ``radius`` px about ``centre`` painted
    black: its white centre and inner ring stay, its code cannot be read."""
    out = image.copy()
    v, u = np.mgrid[:image.shape[0], :image.shape[1]]
    d = np.hypot(u - centre[0], v - centre[1])
    out[(d > detector.INNER_RING_RHO * radius) & (d < detector.CODE_OUTER_RHO * radius)] = 0
    return out


def _unread_run(sweep, frames=3, blacked=True):
    """A sharp 640x480 scene tracked without the IDs from a first frame in which one robot's code
    ring is black (``blacked``): the IDs each next frame (moving) reports, the tracker and the
    blacked robot's ID."""
    condition, seed = "vga-4", 0
    images, truth = tags.draw_families(condition, seed, families=("ours",))
    calibration = evaluate.true_calibration(truth)
    seen = Localiser(calibration, tracking=False).locate(images["ours"])
    k = int(np.argmin(seen.pixels[:, 1]))
    tracker = Localiser(calibration, tracking=True, full_search_interval=10 ** 9, landmark_interval=10 ** 9,
                        sweep=sweep)
    first = images["ours"]
    if blacked:
        radius = float(tracker.settings.expected_radii(seen.pixels[k:k + 1, 0], seen.pixels[k:k + 1, 1])[0])
        first = _code_ring_blacked(first, seen.pixels[k], radius)
    assert (seen.ids[k] in tracker.locate(first).ids) != blacked
    out = []
    for n in range(1, frames + 1):
        image, later = tags.draw_next_frame(condition, seed, frames=n)
        found = tracker.locate(image)
        assert not found.full_search
        assert max(_errors_mm(found, later).values()) < 0.5
        out.append(set(found.ids.tolist()))
    return out, tracker, int(seen.ids[k])


def test_without_the_ids_the_sweep_reads_a_white_centre_the_search_left_unread():
    frames, tracker, blacked = _unread_run("missing")
    assert blacked in frames[0] and all(len(ids) == 4 for ids in frames)
    # one band swept, the one that held the unread centre; none once it was read
    assert tracker.frames_swept == 1
    frames, tracker, _ = _unread_run("off")
    assert all(blacked not in ids and len(ids) == 3 for ids in frames)
    assert tracker.frames_swept == 0


def test_without_the_ids_a_frame_left_nothing_unread_is_not_swept():
    frames, tracker, _ = _unread_run("missing", blacked=False)
    assert all(len(ids) == 4 for ids in frames)
    assert tracker.frames_swept == 0
    assert not len(tracker._unread)


def test_white_centres_left_unread_beyond_the_arena_start_no_sweep(monkeypatch):
    """720p hard, scene 6: the clutter at the frame's edges, beyond the landmarks, leaves ringed
    white centres that no search reads; they are not kept, and tracking does not sweep."""
    from testbed.vision import localiser

    condition, seed = "720p-hard", 6
    images, truth = tags.draw_families(condition, seed, families=("ours",))
    calibration = evaluate.true_calibration(truth)

    def run():
        tracker = Localiser(calibration, tracking=True, full_search_interval=10 ** 9, landmark_interval=10 ** 9)
        assert set(tracker.locate(images["ours"]).ids.tolist()) == set(truth.ids.tolist())
        left = len(tracker._unread)
        for n in (1, 2):
            image, later = tags.draw_next_frame(condition, seed, frames=n)
            assert set(tracker.locate(image).ids.tolist()) == set(later.ids.tolist())
        return left, tracker.frames_swept

    assert run() == (0, 0)
    monkeypatch.setattr(localiser, "ARENA_REACH", 10.0)  # (the whole frame)
    left, swept = run()
    assert left >= 5 and swept == 2


def test_the_arena_reaches_a_little_beyond_the_calibrations_landmarks():
    images, truth = tags.draw_families("vga-4", 0, families=("ours",))
    calibration = evaluate.true_calibration(truth)
    tracker = Localiser(calibration)
    corners = tracker._calibration_landmarks()
    assert len(corners) >= 3
    centre = corners.mean(axis=0)
    points = np.array([centre, centre + 1.2 * (corners[0] - centre), centre + 1.3 * (corners[0] - centre),
                       (0.0, 0.0)])
    inside = tracker._in_arena(points)
    assert len(inside) == 2 and np.allclose(inside, points[:2])
    # without landmarks (a calibration from intrinsics and a homography alone), no arena is known
    calibration.landmarks = []
    assert len(Localiser(calibration)._in_arena(points)) == len(points)
