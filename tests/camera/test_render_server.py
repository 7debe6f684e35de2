"""The render server (compiled loop on its own thread) draws the renderer's frames bit for bit."""

import threading

import numpy as np
import pytest

from testbed.camera import render_server
from testbed.camera.render import painter_order
from testbed.camera.render_server import RenderServer, painter_order_of
from testbed.loop.build import initial_poses
from testbed.loop.rendered import RenderedVision
from testbed.loop.scenario import load_scenario


def test_the_compiled_painter_order_is_the_renderers():
    rng = np.random.default_rng(7)
    overlapping = 0
    for case in range(400):
        n = int(rng.integers(2, 12))
        centre = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 1.5])
        xy = rng.uniform(-0.15, 0.15, size=(n, 2))
        if case % 4 == 0:  # equal distances from the camera's foot: the ties must break alike
            xy[1] = 2 * centre[:2] - xy[0]
            if n > 3:
                xy[3] = xy[2]
        lo = np.round(xy * 400 + 600).astype(np.int64)
        size = rng.integers(20, 70, size=(n, 1))
        hi = lo + size
        expected = painter_order(centre, xy, lo, hi)
        got = painter_order_of(centre, xy, lo, hi).tolist()
        assert got == expected, (case, xy, lo, hi)
        overlapping += expected != list(range(n))
    assert overlapping > 100  # most cases reorder, not only the list order


def _vision(seed=0):
    scenario = load_scenario("paper-static")
    return scenario, RenderedVision(scenario, np.random.default_rng(seed))


def _frames_kept(vision, count):
    return [k for k in range(3 * count) if not vision.timing.frame(k)[3]][:count]


def _poses(scenario, count):
    """(start, end) per frame: robots 1 and 2 meet (their patches overlap), robot 3 stands still
    (its layer reused), robot 4 turns and at frame 12 moves fast (a patch stretched by motion blur,
    a larger layer store than the server was given)."""
    base = initial_poses(scenario)
    out = []
    meet = 0.5 * (base[0, :2] + base[1, :2])
    for k in range(count):
        start = base.copy()
        f = min(k / 10, 1.0)
        start[0, :2] = base[0, :2] + f * (meet - base[0, :2]) + np.array([-0.045, 0.0]) * f
        start[1, :2] = base[1, :2] + f * (meet - base[1, :2]) + np.array([0.045, 0.0]) * f
        start[3, 2] = base[3, 2] + 0.1 * k
        end = start.copy()
        end[0, 0] += 0.002
        end[3, 2] += 0.05
        if k == 12:
            end[3, :2] += np.array([0.25, 0.2])
        out.append((start, end))
    return out


def _patches_overlap(renderer, start, end):
    from testbed.camera.render import BLUR_STEP_PX, MAX_SUBPOSES
    from testbed.camera.robot_geometry import frame_geometry

    r = renderer
    half = np.full(len(start), (r._texture_stack.shape[2] - 5) / 2.0)
    return frame_geometry(start, end, half, *r.camera_arrays, r._body_circle, r.marker_height, r.top_height,
                          r._texel, r._margin, r.camera.width, r.camera.height, r.effects.motion_blur,
                          r.scene.body.radius / r._texel, BLUR_STEP_PX, MAX_SUBPOSES, r._no_rects)[7]


def _served_and_inline(count):
    """Two visions of the same scenario (one for the server, one drawing in line), the frames
    kept in both and the poses of :func:`_poses`."""
    scenario, served = _vision()
    _, inline = _vision()
    kept = _frames_kept(served, count)
    assert kept == _frames_kept(inline, count)
    return served, inline, kept, _poses(scenario, count)


def test_server_frames_are_the_renderers_own_path_bit_for_bit():
    count = 24
    served, inline, kept, poses = _served_and_inline(count)
    server = RenderServer.for_vision(served)
    assert server is not None
    renderer = served.camera.renderer
    wholes = []
    output_frame = renderer._output_frame

    def recorded(slot):
        out = output_frame(slot)
        wholes.append(out[1])
        return out

    renderer._output_frame = recorded
    try:
        jobs = []
        for k, (start, end) in zip(kept, poses):
            jobs.append(server.submit(served.render, served.take_exposure(k), start, end))
            if len(jobs) > 2:  # three frames in flight, as the loop has them
                frame, seconds = jobs.pop(0).result()
                expected, _ = inline.render(inline.take_exposure(frame.index), *poses[kept.index(frame.index)])
                np.testing.assert_array_equal(frame.image, expected.image)
                assert frame.t_exposure == expected.t_exposure and frame.t_ready == expected.t_ready
                assert seconds > 0
        for job in jobs:
            frame, _ = job.result()
            expected, _ = inline.render(inline.take_exposure(frame.index), *poses[kept.index(frame.index)])
            np.testing.assert_array_equal(frame.image, expected.image)
    finally:
        server.shutdown()
    assert sum(_patches_overlap(served.camera.renderer, start, end) for start, end in poses) >= 5
    # frames are drawn again once collected and let go: only their robots' patches copied back
    assert wholes.count(False) >= count // 2
    # the fast frame needed a larger layer store: drawn by the renderer's own path, then the
    # server started again with the new store
    assert server.taken_back >= 1
    assert server.taken_back < count // 2


def test_shutdown_drops_frames_not_collected_and_ends_the_thread():
    scenario, vision = _vision()
    kept = _frames_kept(vision, 3)
    server = RenderServer.for_vision(vision)
    start = initial_poses(scenario)
    jobs = [server.submit(vision.render, vision.take_exposure(k), start, start) for k in kept]
    server.shutdown()
    assert not [t for t in threading.enumerate() if t.name == "render-server"]
    for job in jobs:
        with pytest.raises(RuntimeError, match="dropped"):
            job.result()
    with pytest.raises(RuntimeError, match="shut down"):
        server.submit(vision.render, None, start, start)


def test_a_failed_server_raises_at_collection_instead_of_waiting(monkeypatch):
    def broken(*args):
        raise ValueError("compiled loop broke")

    monkeypatch.setattr(render_server, "serve", broken)
    scenario, vision = _vision()
    server = RenderServer.for_vision(vision)
    start = initial_poses(scenario)
    job = server.submit(vision.render, vision.take_exposure(_frames_kept(vision, 1)[0]), start, start)
    with pytest.raises(render_server.ServerError, match="compiled loop broke"):
        job.result()
    server.shutdown()


def test_no_server_for_frames_it_cannot_draw():
    import dataclasses
    from types import SimpleNamespace

    _, vision = _vision()
    assert RenderServer.for_vision(vision) is not None
    renderer = vision.camera.renderer
    renderer.effects = dataclasses.replace(renderer.effects, jpeg_quality=80)
    assert RenderServer.for_vision(vision) is None  # JPEG is encoded by OpenCV, in Python
    renderer.effects = dataclasses.replace(renderer.effects, jpeg_quality=0)
    crowded = SimpleNamespace(camera=vision.camera, marker_ids=list(range(1, render_server.PARALLEL_MIN_ROBOTS + 1)))
    assert RenderServer.for_vision(crowded) is None  # crowded frames draw their layers on two threads
    renderer.recycle_frames = False
    assert RenderServer.for_vision(vision) is None  # callers that may write into their frames


def test_a_sleeping_server_wakes_for_the_next_frame():
    import time

    scenario, vision = _vision()
    kept = _frames_kept(vision, 2)
    server = RenderServer.for_vision(vision)
    start = initial_poses(scenario)
    try:
        server.submit(vision.render, vision.take_exposure(kept[0]), start, start).result()
        deadline = time.monotonic() + 5.0
        while not render_server.load_at(server._control, render_server.SLEEPING):
            assert time.monotonic() < deadline, "the server never went to sleep between frames"
            time.sleep(0.005)
        job = server.submit(vision.render, vision.take_exposure(kept[1]), start, start)
        while not job.done():  # the post alone must wake it: nothing else writes to its pipe
            assert time.monotonic() < deadline + 5.0, "the server slept through a posted frame"
            time.sleep(0.001)
        frame, _ = job.result()
        assert frame.index == kept[1]
    finally:
        server.shutdown()


def test_poses_that_are_not_finite_get_the_renderers_own_error():
    from testbed.errors import ConfigurationError

    scenario, vision = _vision()
    kept = _frames_kept(vision, 3)
    server = RenderServer.for_vision(vision)
    start = initial_poses(scenario)
    bad = start.copy()
    bad[2, 1] = np.nan
    try:
        server.submit(vision.render, vision.take_exposure(kept[0]), start, start).result()
        job = server.submit(vision.render, vision.take_exposure(kept[1]), start, bad)
        with pytest.raises(ConfigurationError, match="NaN or infinity"):
            job.result()
        frame, _ = server.submit(vision.render, vision.take_exposure(kept[2]), start, start).result()
        assert frame.index == kept[2]  # the server takes frames again after it
    finally:
        server.shutdown()


def _same_detections(got, expected):
    for name in ("ids", "poses", "confidence", "pixels", "landmark_ids", "landmark_positions"):
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
    assert got.full_search == expected.full_search


def test_server_measurements_are_the_localisers_own_bit_for_bit():
    # The loop's order: three frames in flight; once a frame is located, the server measures the
    # next one for the localiser's tracking request. Frame 12's fast robot needs a larger layer
    # store: that frame (and those drawn with it) are drawn on this thread, and not measured there.
    count = 24
    served, inline, kept, poses = _served_and_inline(count)
    server = RenderServer.for_vision(served)
    posted = not_measured = all_found = 0
    tracked_here = []  # frames whose tracking windows the localiser measured itself
    own_measure = served.localiser._measure

    def measure_here(gray, centres, shapes, from_centre=None, wide=False, expected_ids=None, **kwargs):
        tracks = served.localiser._tracks
        # (the windows of the tracks; a track it lost is then also read in other ways, and a robot
        # lost earlier where it was last seen)
        if expected_ids is not None and np.array_equal(expected_ids, tracks.ids) \
                and np.array_equal(centres, tracks.centres + tracks.velocities):
            tracked_here.append(1)
        return own_measure(gray, centres, shapes, from_centre, wide, expected_ids, **kwargs)

    served.localiser._measure = measure_here
    try:
        jobs = [server.submit(served.render, served.take_exposure(k), *poses[i]) for i, k in enumerate(kept[:3])]
        following = 3
        while jobs:
            job = jobs.pop(0)
            frame, _ = job.result()
            measured = server.measured(job)
            not_measured += measured is None
            got = served.localiser.locate(frame, measured)
            i = kept.index(frame.index)
            expected = inline.localiser.locate(inline.render(inline.take_exposure(frame.index), *poses[i])[0])
            _same_detections(got, expected)
            all_found += len(got.ids) == 4
            if following < count:
                jobs.append(server.submit(served.render, served.take_exposure(kept[following]), *poses[following]))
                following += 1
            request = served.localiser.tracking_request()
            if request is not None and jobs:
                posted += server.measure(jobs[0], request)
    finally:
        server.shutdown()
    assert server.taken_back >= 1
    # every frame but the first (a full search), the last, and those the server left to this
    # thread after the fast one (it is not asked to measure frames it does not draw)
    assert posted >= count - 2 - server.taken_back
    assert server.measured_here >= count // 2
    assert not_measured >= 2 and server.measured_here + not_measured - 1 >= posted
    assert all_found >= count - 3  # (the fast robot's blurred marker is missed in a frame or two)
    # the server's measurements were used: the localiser measured only the other tracked frames
    assert len(tracked_here) <= count - server.measured_here


class _Measured:
    def __init__(self, request, arrays):
        self.request, self.arrays = request, arrays


def _shifted_measurement(localiser, frame):
    """A measurement of ``frame`` for the localiser's request, its x moved by 0.25 m (no
    measurement of the frame gives that: seen in the detections if it is used)."""
    request = localiser.tracking_request()
    own = localiser.tracking_measurer()(frame.image, request.centres, request.shapes, np.zeros(len(request.centres), bool),
                                     True, request.expected_ids, request.settings)
    moved = tuple(a.copy() for a in own)
    moved[3][:, 0] += 0.25
    return _Measured(request, moved), own


def test_a_measurement_is_used_only_for_the_request_it_answers():
    import dataclasses

    from testbed.vision.localiser import TrackingRequest

    scenario, vision = _vision()
    kept = _frames_kept(vision, 8)
    start = initial_poses(scenario)
    frames = [vision.render(vision.take_exposure(k), start, start)[0] for k in kept]
    localiser = vision.localiser
    first = localiser.locate(frames[0])
    assert first.full_search and len(first.ids) == 4
    request = localiser.tracking_request()
    assert isinstance(request, TrackingRequest) and len(request.centres) == 4
    np.testing.assert_array_equal(request.expected_ids, first.ids)
    assert request.measurer is localiser.tracking_measurer()
    measured, own = _shifted_measurement(localiser, frames[1])
    used = localiser.locate(frames[1], measured)
    assert not used.full_search
    np.testing.assert_array_equal(used.poses[:, 0], own[3][np.argsort(own[2]), 0] + 0.25)
    # the tracks have moved on since that request: the frame is measured here
    stale = localiser.locate(frames[2], measured)
    assert np.abs(stale.poses[:, 0] - used.poses[:, 0]).max() > 0.2
    # a full search asked for after the request: the measurement is not used
    measured, _ = _shifted_measurement(localiser, frames[3])
    localiser.request_full_search()
    assert localiser.tracking_request() is None
    searched = localiser.locate(frames[3], measured)
    assert searched.full_search and np.abs(searched.poses[:, 0] - stale.poses[:, 0]).max() < 0.01
    # the light's settings changed in place after the request: not used
    measured, _ = _shifted_measurement(localiser, frames[4])
    localiser._settings.min_code_margin *= 1.01
    changed = localiser.locate(frames[4], measured)
    assert not changed.full_search and np.abs(changed.poses[:, 0] - stale.poses[:, 0]).max() < 0.01
    # another marker height (another measurer) after the request: not used
    measured, _ = _shifted_measurement(localiser, frames[5])
    localiser.marker_height += 0.001
    higher = localiser.locate(frames[5], measured)
    assert localiser.tracking_measurer() is not measured.request.measurer
    assert not higher.full_search and np.abs(higher.poses[:, 0] - stale.poses[:, 0]).max() < 0.01
    # and a current one is used again
    measured, own = _shifted_measurement(localiser, frames[6])
    again = localiser.locate(frames[6], measured)
    np.testing.assert_array_equal(again.poses[:, 0], own[3][np.argsort(own[2]), 0] + 0.25)
    assert dataclasses.is_dataclass(request)


def test_a_sleeping_server_wakes_for_a_measurement():
    import time

    scenario, vision = _vision()
    kept = _frames_kept(vision, 2)
    server = RenderServer.for_vision(vision)
    start = initial_poses(scenario)
    localiser = vision.localiser
    try:
        localiser.locate(server.submit(vision.render, vision.take_exposure(kept[0]), start, start).result()[0])
        job = server.submit(vision.render, vision.take_exposure(kept[1]), start, start)
        deadline = time.monotonic() + 5.0
        while not (job.done() and render_server.load_at(server._control, render_server.SLEEPING)):
            assert time.monotonic() < deadline, "the server never went to sleep after the frame"
            time.sleep(0.005)
        assert server.measure(job, localiser.tracking_request())
        while render_server.load_at(server._control, render_server.MEASURE_DONE) != 1:
            assert time.monotonic() < deadline + 5.0, "the server slept through a posted measurement"
            time.sleep(0.001)
        frame, _ = job.result()
        measured = server.measured(job)
        assert measured is not None and server.measured_here == 1 and measured.seconds > 0
        assert server.measured(job) is None  # taken once
        located = localiser.locate(frame, measured)
        assert not located.full_search and len(located.ids) == 4
    finally:
        server.shutdown()


def test_measurement_arguments_of_another_kind_are_refused():
    _, vision = _vision()
    measurer = vision.localiser.plane_measurer()
    fixed = measurer._fixed_arguments()
    served = render_server.served_arguments(fixed)
    assert served is not None and all(not a.flags.writeable for part in served for a in part
                                       if isinstance(a, np.ndarray))
    calibration = list(fixed[0])
    calibration[1] = calibration[1].astype(np.float32)
    assert render_server.served_arguments((tuple(calibration),) + fixed[1:]) is None
    assert render_server.served_arguments((fixed[0][:4],) + fixed[1:]) is None
    # a kernel not compiled for the measurer's arguments yet: no address (the loop's thread measures)
    other = render_server.served_arguments(fixed)
    tables = list(fixed[1])
    tables[0] = np.asfortranarray(np.tile(tables[0], (1, 3)))[:, :2]  # not C-contiguous: another kernel

    class Other:
        def _fixed_arguments(self):
            return (fixed[0], tuple(tables), fixed[2])

    assert render_server.measure_address(Other(), other) == -1
