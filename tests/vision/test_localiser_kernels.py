"""The localiser's compiled bookkeeping against its NumPy reference, and tracking state."""

import numpy as np

from testbed.vision import detection_merging
from testbed.vision.localiser import Localiser, _Found, _merge_overlapping


def test_overlap_merging_keeps_the_same_rows_as_the_reference():
    rng = np.random.default_rng(4)
    merged = 0
    for trial in range(300):
        m = int(rng.integers(0, 12))
        pixels = rng.uniform(0, 120, (m, 2))
        a, b = rng.uniform(5, 20, m), rng.uniform(5, 20, m)
        shapes = np.column_stack([a, rng.uniform(-2, 2, m), b])
        confidence = rng.choice([0.3, 0.6, 0.9], m) if trial % 2 else rng.uniform(0, 1, m)  # with ties
        found = _Found(np.zeros(m, int), np.arange(m), np.zeros((m, 3)), confidence, pixels, shapes)
        ref = _merge_overlapping(found)
        keep = detection_merging.most_confident_apart(pixels, shapes, confidence)
        assert np.array_equal(np.flatnonzero(keep), ref.ids)
        merged += m - len(ref.ids)
    assert merged > 50


def test_tracking_follows_moving_robots_without_full_searches(bench_camera, bench_calibration):
    from testbed.vision import benchset

    frames = list(benchset.generate(6, seed=21, robots=(5, 5), camera=bench_camera))
    loc = Localiser(bench_calibration, tracking=True, full_search_interval=10 ** 6)
    first = loc.locate(frames[0][0])
    assert first.full_search and len(first.ids) == 5
    # the same robots seen again: tracking windows only, same IDs, the same poses as a full search
    again = loc.locate(frames[0][0])
    assert not again.full_search and np.array_equal(again.ids, first.ids)
    assert np.abs(again.poses[:, :2] - first.poses[:, :2]).max() < 1e-4
    assert np.array_equal(loc._tracks.ids, first.ids)
    # px per frame: nothing moved (the tracking windows refit the ellipse the full search found
    # from the white centre, a tenth of a pixel apart at most)
    assert np.abs(loc._tracks.velocities).max() < 0.2
    # a new scene: tracks are lost, the frame is searched in full and the tracks replaced
    other = loc.locate(frames[1][0])
    assert other.full_search
    assert np.array_equal(loc._tracks.ids, other.ids)


def test_compiled_track_update_matches_the_array_code():
    from testbed.vision.localiser import _Tracks

    rng = np.random.default_rng(8)
    carried = 0
    tracks = _Tracks()
    for _ in range(200):
        k = int(rng.integers(0, 9))
        ids = rng.choice(20, k, replace=False).astype(np.int64)
        centres = rng.uniform(0, 1280, (k, 2))
        shapes = rng.uniform(5, 30, (k, 3))
        ref = tracks.updated_reference(ids, centres, shapes)
        got = tracks.updated(ids, centres, shapes)
        assert np.array_equal(got.ids, ref.ids)
        for name in ("centres", "shapes", "velocities"):
            assert np.allclose(getattr(got, name), getattr(ref, name), rtol=0, atol=1e-12)
        carried += int(np.isin(ids, tracks.ids).sum())
        tracks = got
    assert carried > 100


def test_requested_full_search_keeps_the_tracks(bench_camera, bench_calibration):
    from testbed.vision import benchset

    frame = next(iter(benchset.generate(1, seed=23, robots=(4, 4), camera=bench_camera)))[0]
    loc = Localiser(bench_calibration, tracking=True, full_search_interval=10 ** 6)
    first = loc.locate(frame)
    assert first.full_search and len(first.ids) == 4
    assert not loc.locate(frame).full_search
    loc.request_full_search()
    searched = loc.locate(frame)
    assert searched.full_search and np.array_equal(searched.ids, first.ids)
    assert np.array_equal(loc._tracks.ids, first.ids)
    # the request is for one frame only
    assert not loc.locate(frame).full_search
