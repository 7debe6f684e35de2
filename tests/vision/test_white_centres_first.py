"""The full search from the white centres first, the local threshold's candidates only when
they can add something (Localiser._search_from_white_centres)."""

import cv2
import numpy as np
import pytest

from imagegen import conditions, evaluate
from testbed.vision import detector
from testbed.vision.localiser import Localiser


@pytest.fixture(scope="module", params=[("vga-20", 1), ("720p-nominal", 0)], ids=["640x480", "720p"])
def sample(request):
    return conditions.draw(*request.param)


def _count_calls(monkeypatch, name: str) -> list:
    """The number of calls of ``detector.<name>`` from now on, as a one-element list."""
    calls = [0]
    real = getattr(detector, name)

    def counting(*args, **kwargs):
        calls[0] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(detector, name, counting)
    return calls


@pytest.fixture
def counted(monkeypatch):
    """The number of calls of detector.find_candidates, as a one-element list."""
    return _count_calls(monkeypatch, "find_candidates")


def _found(det, sample):
    found, pos, _, wrong, false = evaluate._score(det, sample)
    assert wrong == 0 and false == 0
    return found, pos


def test_markers_are_searched_from_their_white_centres(sample, counted):
    loc = Localiser(evaluate.true_calibration(sample), tracking=False)
    assert loc._white_centres_first()
    first = loc.locate(sample.image)
    # the first frame reads the landmarks: both searches run
    assert counted[0] == 1 and len(first.landmark_ids) >= 4
    found, pos = _found(first, sample)
    assert found.all()
    # the next frames find every robot again from the white centres alone, and report the
    # landmarks read on the first
    for _ in range(3):
        again = loc.locate(sample.image)
        assert counted[0] == 1
        f, p = _found(again, sample)
        assert f.all() and np.abs(p - pos).max() < 1e-9
        assert sorted(again.landmark_ids.tolist()) == sorted(first.landmark_ids.tolist())
    # the landmarks are read again every landmark_interval full searches
    loc.landmark_interval = 1
    loc.locate(sample.image)
    assert counted[0] == 2


def test_a_robot_the_white_centres_miss_is_looked_for_by_the_local_threshold(sample, counted):
    loc = Localiser(evaluate.true_calibration(sample), tracking=False)
    loc.locate(sample.image)
    assert counted[0] == 1
    # one robot's white centre painted black: the white-centre search cannot find it, so the
    # robot of the last frame is missing and the local threshold's search runs
    k = 0
    u, v = sample.project(np.array([[*sample.poses[k, :2], conditions.MARKER_HEIGHT]]))[0]
    r = float(sample.disc_radius_px[k])
    image = sample.image.copy()
    yy, xx = np.mgrid[:image.shape[0], :image.shape[1]]
    image[np.hypot(xx - u, yy - v) < 0.45 * r] = 20
    det = loc.locate(image)
    assert counted[0] == 2
    found, _ = _found(det, sample)
    assert found[1:].all() and not found[0]
    # the arena's IDs: a robot of the arena not found also calls for it
    arena = Localiser(evaluate.true_calibration(sample), tracking=False, robot_ids=[int(i) for i in sample.ids])
    arena.locate(sample.image)
    before = counted[0]
    arena.locate(sample.image)
    assert counted[0] == before
    arena.locate(image)
    assert counted[0] == before + 1


def test_without_the_white_centre_search_the_local_threshold_searches_every_frame(sample, counted):
    loc = Localiser(evaluate.true_calibration(sample), tracking=False, bias_correction=False)
    assert not loc._white_centres_first()
    for _ in range(2):
        loc.locate(sample.image)
    assert counted[0] == 2


def test_a_hundred_robots_are_all_found_from_their_white_centres(counted):
    # 100 robots at 1920x1080: more than the white-centre search's usual 64 peaks, so it takes
    # three times the robots of the last frame, and the local threshold's search is not needed again
    from testbed.vision import benchset

    camera, calibration, poses = benchset.hundred_robot_scene()
    frame, _ = camera.snapshot(poses, np.arange(100), index=0)
    loc = Localiser(calibration, tracking=False)
    before = counted[0]  # (the calibration's own searches)
    first = loc.locate(frame)
    assert len(first.ids) == 100 and counted[0] == before + 1
    again = loc.locate(frame)
    assert counted[0] == before + 1
    assert sorted(again.ids.tolist()) == list(range(100))
    d = np.hypot(*(again.poses[:, :2] - poses[again.ids, :2]).T)
    assert d.max() < 0.5e-3


def _hide_from_white_centres(monkeypatch, pixel, radius):
    """Make the white-centre search miss the marker at ``pixel`` (its peaks dropped)."""
    real = detector.find_bright_centres

    def missing(*args, **kwargs):
        centres, shapes = real(*args, **kwargs)
        keep = np.hypot(*(centres - pixel).T) > radius
        return centres[keep], shapes[keep]

    monkeypatch.setattr(detector, "find_bright_centres", missing)


def test_a_robot_only_the_threshold_finds_is_found_soon_after_it_comes_into_view(monkeypatch):
    s = conditions.draw("720p-nominal", 0)
    k = 0
    pixel = s.project(np.array([[*s.poses[k, :2], conditions.MARKER_HEIGHT]]))[0]
    r = float(s.disc_radius_px[k])
    hidden = s.image.copy()
    yy, xx = np.mgrid[:hidden.shape[0], :hidden.shape[1]]
    hidden[np.hypot(xx - pixel[0], yy - pixel[1]) < 1.6 * r] = int(np.median(s.image))
    _hide_from_white_centres(monkeypatch, pixel, r)
    for interval in (4, 7):
        loc = Localiser(evaluate.true_calibration(s), tracking=False, threshold_interval=interval)
        assert not _found(loc.locate(hidden), s)[0][k]  # out of view
        seen = [bool(_found(loc.locate(s.image), s)[0][k]) for _ in range(interval)]
        # (frame 0 read the landmarks with the threshold's search; the next is due at frame `interval`)
        assert seen == [False] * (interval - 1) + [True]
    # asked for, a full search runs the threshold's search at once
    loc = Localiser(evaluate.true_calibration(s), tracking=False)
    loc.locate(hidden)
    assert not _found(loc.locate(s.image), s)[0][k]
    loc.request_full_search()
    assert _found(loc.locate(s.image), s)[0][k]


def test_fewer_robots_than_in_the_last_frame_call_for_the_threshold(sample, counted):
    # (with repeated IDs, unique_ids=False, a copy missed leaves the set of IDs whole)
    loc = Localiser(evaluate.true_calibration(sample), tracking=False)
    loc.locate(sample.image)
    loc.locate(sample.image)
    before = counted[0]
    loc._robots_seen += 1
    loc.locate(sample.image)
    assert counted[0] == before + 1


def _with_a_ringed_spot(sample, radius):
    """The sample's frame with a white spot in a dark disc (a white centre's peak that a dark ring
    surrounds, and no marker) on the floor, at least five disc radii from every robot and landmark."""
    robots = sample.project(np.column_stack([sample.poses[:, :2], np.full(len(sample.poses), 0.053)]))
    layout = np.array(list(sample.layout.values())).reshape(-1, 2)
    marks = np.concatenate([robots, sample.project(np.column_stack([layout, np.zeros(len(layout))]))])
    h, w = sample.image.shape
    rng = np.random.default_rng(0)
    while True:
        spot = rng.uniform([0.2 * w, 0.2 * h], [0.8 * w, 0.8 * h])
        if np.hypot(*(marks - spot).T).min() > 5 * radius:
            break
    image = sample.image.copy()
    at = (int(spot[0]), int(spot[1]))
    cv2.circle(image, at, int(round(0.9 * radius)), 20, -1)
    cv2.circle(image, at, int(round(0.3 * radius)), 230, -1)
    return image


def test_with_the_arena_all_found_the_white_centres_retries_are_not_run(sample, monkeypatch):
    """Given the arena's robot IDs, a full search whose first white-centre pass finds all of them
    skips the retries of the peaks that gave nothing (from their centroids and the rings'
    template, Localiser._try_bright_centres): they could only add a robot outside the arena.
    The robots found are the same."""
    calibration = evaluate.true_calibration(sample)
    open_set = Localiser(calibration, tracking=False)
    radius = float(np.median(open_set.settings.expected_radii(*sample.project(
        np.column_stack([sample.poses[:, :2], np.full(len(sample.poses), 0.053)])).T)))
    image = _with_a_ringed_spot(sample, radius)
    open_set.locate(image)  # (the landmarks read)
    arena = Localiser(calibration, tracking=False, robot_ids=sample.ids.tolist())
    arena.locate(image)
    calls = _count_calls(monkeypatch, "bright_centroids")
    seen = open_set.locate(image)
    assert calls[0] == 2  # (the peaks' ring test, then the retry of the spot from its centroid)
    calls[0] = 0
    known = arena.locate(image)
    assert calls[0] == 1  # (the ring test only)
    assert set(known.ids.tolist()) == set(seen.ids.tolist()) == set(sample.ids.tolist())
    assert np.abs(known.poses - seen.poses).max() == 0.0


@pytest.fixture(scope="module")
def hard_small():
    """Three 640x480 frames of the hard condition (small blurred markers: disc radius 8-10 px)."""
    return [conditions.draw("vga-hard", seed) for seed in (2, 17, 56)]


def _starts_measured(monkeypatch) -> list:
    """The starts (M, 2) px of each Localiser._measure call from now on."""
    starts = []
    real = Localiser._measure

    def spying(self, gray, centres, *args, **kwargs):
        starts.append(np.array(centres, float).reshape(-1, 2))
        return real(self, gray, centres, *args, **kwargs)

    monkeypatch.setattr(Localiser, "_measure", spying)
    return starts


def test_the_first_edge_fit_starts_from_each_small_markers_strongest_peak_only(hard_small, monkeypatch):
    # a small marker's other white peaks (its code cells, its card's margin) are left to the
    # retries: fewer edge fits, the same robots found as when every peak is measured first
    from testbed.vision import localiser as localiser_module

    def run(sample):
        starts = _starts_measured(monkeypatch)
        det = Localiser(evaluate.true_calibration(sample), tracking=False).locate(sample.image)
        monkeypatch.undo()
        return det, starts

    fewer = 0
    for sample in hard_small:
        peaks = []
        real_peaks = detector.find_bright_centres
        monkeypatch.setattr(detector, "find_bright_centres",
                            lambda *a, **k: peaks.append(real_peaks(*a, **k)) or peaks[-1])
        det, starts = run(sample)
        centres = peaks[0][0]
        first = next(s for s in starts if len(s) and np.isin(s[:, 0], centres[:, 0]).all())
        calibration = evaluate.true_calibration(sample)
        settings = Localiser(calibration)._settings
        radius = settings.expected_radii(first[:, 0], first[:, 1])
        small = radius < detector.HALF_SCALE_MIN_RADIUS_PX
        d = np.hypot(*(first[:, None, :] - first[None, :, :]).transpose(2, 0, 1))
        close = (d < detector.BRIGHT_RETRY_TAKEN * radius[:, None]) & small[:, None] & small[None, :]
        np.fill_diagonal(close, False)
        assert not close.any()  # (no two small peaks of one marker among the first starts)
        assert len(first) <= len(centres)
        monkeypatch.setattr(localiser_module, "_first_pass_peaks", lambda small, near: np.ones(len(small), bool))
        every, every_starts = run(sample)
        found, _ = _found(det, sample)
        found_every, _ = _found(every, sample)
        assert (found == found_every).all()
        fewer += sum(map(len, starts)) < sum(map(len, every_starts))
    assert fewer >= 2
