"""Several cameras over one arena: the [[camera]] list, the coverage check, merging views, and
robots crossing from one camera's view into the other's."""

import numpy as np
import pytest

from testbed.errors import ConfigurationError
from testbed.loop.multicamera import MultiCameraVision, merge_observations
from testbed.loop.observations import Observation
from testbed.loop.runlog import EVENT_CODES
from testbed.loop.scenario import ScenarioError, load_scenario, scenario_to_dict

#: Two 720p cameras over a 2 m x 1 m floor, the long image side along x, each over its half,
#: 1.55 m up (about 1.4 mm per pixel); the views overlap for |x| < 0.39 m.
TWO_CAMERAS = """
extends = "paper-static"
[arena]
width = 2.0
height = 1.0
landmarks = [[0, 0.95, 0.45], [1, -0.95, 0.45], [2, -0.95, -0.45], [3, 0.95, -0.45], [4, 0.0, 0.45], [5, 0.0, -0.45]]
[robots]
count = 3
[link]
latency_per_robot = []
[formation]
radius = 0.2
[graph]
topology = "ring"
[[camera]]
x = -0.5
height_above_floor = 1.55
[[camera]]
x = 0.5
height_above_floor = 1.55
latency = 0.13
drop_rate = 0.1
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_camera_list_is_read_checked_and_written_back(tmp_path):
    s = load_scenario(write(tmp_path, TWO_CAMERAS))
    assert len(s.cameras) == 2 and s.camera.x == -0.5 and s.cameras[1].x == 0.5
    assert s.cameras[1].latency == 0.13 and s.camera.latency != 0.13
    again = load_scenario(write(tmp_path, s.to_toml(), "again.toml"))
    assert again.cameras == s.cameras and again.arena.landmarks == s.arena.landmarks
    # an override of a camera key applies to every camera
    noisy = s.with_overrides({"camera.noise": 5.0})
    assert [c.noise for c in noisy.cameras] == [5.0, 5.0]
    # cameras may have their own fps, exposure and phase; what cannot be is refused in one line
    own = load_scenario(write(tmp_path, TWO_CAMERAS.replace("latency = 0.13", "fps = 15.0\nphase = 0.01"), "own.toml"))
    assert (own.cameras[1].fps, own.cameras[1].phase, own.camera.fps) == (15.0, 0.01, 30.0)
    assert load_scenario(write(tmp_path, own.to_toml(), "own-again.toml")).cameras == own.cameras
    for bad, match in ((("x = -0.5", "x = -0.5\nphase = 0.01"), r"camera\[0\].phase.*first camera"),
                       (("latency = 0.13", "phase = 0.04"), r"camera\[1\].phase.*within one frame period"),
                       (("latency = 0.13", "exposure = 0.05"), r"camera\[1\].exposure.*longer than the frame")):
        with pytest.raises(ScenarioError, match=match):
            load_scenario(write(tmp_path, TWO_CAMERAS.replace(*bad), "bad.toml"))
    with pytest.raises(ScenarioError, match="landmark id"):
        load_scenario(write(tmp_path, TWO_CAMERAS.replace("[5, 0.0, -0.45]", "[500, 0.0, -0.45]"), "bad2.toml"))


def test_cameras_that_leave_part_of_the_arena_unseen_are_refused(tmp_path):
    s = load_scenario(write(tmp_path, TWO_CAMERAS.replace("x = 0.5", "x = 1.6")))
    with pytest.raises(ConfigurationError, match="in no camera's view"):
        MultiCameraVision(s, np.random.default_rng(0))


def test_merge_keeps_each_robot_from_its_most_confident_view():
    nan = np.nan
    a = Observation(1.0, np.array([[0.1, 0.0, 0.0], [nan, nan, nan], [0.3, 0.0, 0.0]]),
                    np.array([True, False, True]), confidence=np.array([0.9, 0.0, 0.4]))
    b = Observation(1.0, np.array([[0.11, 0.0, 0.0], [0.2, 0.0, 0.0], [0.31, 0.0, 0.0]]),
                    np.array([True, True, True]), confidence=np.array([0.5, 0.7, 0.8]))
    c = Observation(1.0, np.full((3, 3), nan), np.zeros(3, bool), confidence=np.zeros(3))
    m = merge_observations([a, b, c])
    np.testing.assert_array_equal(m.seen, [True, True, True])
    np.testing.assert_allclose(m.poses[:, 0], [0.1, 0.2, 0.31])
    none = merge_observations([c, c])
    assert not none.seen.any()


def test_robots_are_followed_across_the_overlap_of_two_views(tmp_path):
    """Robot 1 drives from the left camera's view into the right one's, robot 2 stands in the
    overlap, robot 3 in the right view only: every slot gives each robot one pose, within 2 mm."""
    s = load_scenario(write(tmp_path, TWO_CAMERAS))
    vision = MultiCameraVision(s, np.random.default_rng(1))
    frames = 45
    seen_by = np.zeros((frames, 2), int)
    for k in range(frames):
        start, end, ready, dropped = vision.timing.frame(k)
        x = -0.8 + 1.6 * k / (frames - 1)  # from the left view only to the right view only
        poses = np.array([[x, 0.1, 0.3], [0.0, -0.2, 2.0], [0.8, 0.25, -1.0]])
        if dropped:
            continue
        exposures = vision.take_exposure(k)
        frames_ = vision.render(exposures, poses, poses)[0]
        obs = vision.locate(frames_)
        delivered = [f is not None for f in frames_]
        # in a delivered view (the views' borders are at x = +-0.39 m; not asserted near them)
        sure = (delivered[0] & (poses[:, 0] < 0.33)) | (delivered[1] & (poses[:, 0] > -0.33))
        unsure = np.abs(np.abs(poses[:, 0]) - 0.39) < 0.06
        assert (obs.seen[sure]).all() and not (obs.seen[~sure & ~unsure]).any(), (k, obs.seen, delivered)
        np.testing.assert_allclose(obs.poses[obs.seen, :2], poses[obs.seen, :2], atol=0.002)
        heading_error = np.angle(np.exp(1j * (obs.poses[obs.seen, 2] - poses[obs.seen, 2])))
        assert np.abs(heading_error).max() < np.radians(1.0)
        seen_by[k] = delivered
        if all(delivered):
            assert obs.seen.all()  # robot 1 handed over without a gap
    assert 0 < seen_by[:, 1].sum() < frames  # the second camera drops frames of its own


# -- cameras with their own timing ----------------------------------------------------------------

#: TWO_CAMERAS with a 25 fps second camera, 7 ms out of phase and with its own exposure, the
#: robots given: robot 1 in the left view only, robot 2 in the overlap, robot 3 in the right only.
OWN_TIMING = TWO_CAMERAS.replace("latency = 0.13\ndrop_rate = 0.1", "latency = 0.09\nfps = 25.0\nphase = 0.007\n"
                                 "exposure = 0.012\ndrop_rate = 0.1").replace(
    "[robots]\ncount = 3", "[robots]\ncount = 3\nplacement = \"given\"\n"
    "poses = [[-0.6, 0.1, 0.3], [0.0, -0.2, 2.0], [0.6, 0.25, -1.0]]")


def _own_timing(tmp_path, duration=1.0):
    return load_scenario(write(tmp_path, OWN_TIMING, "own.toml")).with_overrides({"duration": duration})


def test_shared_rate_cameras_keep_the_slot_path_and_others_get_their_own_timing(tmp_path):
    from testbed.loop.multicamera import MultiRateVision, cameras_expose_together
    from testbed.loop.session import make_vision

    shared, own = load_scenario(write(tmp_path, TWO_CAMERAS)), _own_timing(tmp_path)
    assert cameras_expose_together(shared) and not cameras_expose_together(own)
    assert type(make_vision(shared, "localiser", np.random.default_rng(0))[0]) is MultiCameraVision
    assert type(make_vision(own, "localiser", np.random.default_rng(0))[0]) is MultiRateVision
    # a camera in sync writes no phase: run folders of today's scenarios keep their scenario.toml
    assert all("phase" not in c for c in scenario_to_dict(shared)["camera"])
    assert [c.get("phase") for c in scenario_to_dict(own)["camera"]] == [None, 0.007]


def test_newest_merge_of_frames_of_one_exposure_time_is_the_slot_merge():
    """The merge of cameras with their own timing reduces to the slot merge where frames share one
    exposure time (random views: who sees whom, confidences)."""
    from testbed.loop.multicamera import merge_newest

    rng = np.random.default_rng(5)
    for _ in range(200):
        cameras, n = rng.integers(1, 4), rng.integers(1, 7)
        views = []
        for _ in range(cameras):
            seen = rng.random(n) < 0.6
            poses = np.where(seen[:, None], rng.normal(size=(n, 3)), np.nan)
            views.append(Observation(2.5, poses, seen, confidence=np.where(seen, rng.random(n), 0.0)))
        slot, newest = merge_observations(views), merge_newest(views)
        np.testing.assert_array_equal(newest.seen, slot.seen)
        np.testing.assert_array_equal(newest.poses[slot.seen], slot.poses[slot.seen])
        np.testing.assert_array_equal(newest.t_seen[slot.seen], 2.5)
        assert np.isnan(newest.t_seen[~slot.seen]).all()


def test_newest_merge_gives_each_robot_one_pose_from_the_newest_frame_that_saw_it():
    from testbed.loop.multicamera import merge_newest

    nan = np.nan
    older = Observation(1.00, np.array([[0.1, 0, 0], [0.2, 0, 0], [nan, nan, nan]]), np.array([True, True, False]),
                        confidence=np.array([0.9, 0.9, 0.0]))
    newer = Observation(1.02, np.array([[nan, nan, nan], [0.21, 0, 0], [0.3, 0, 0]]), np.array([False, True, True]),
                        confidence=np.array([0.0, 0.1, 0.5]))
    m = merge_newest([older, newer])
    assert m.t_exposure == 1.02
    np.testing.assert_allclose(m.poses[:, 0], [0.1, 0.21, 0.3])  # the overlap robot: the newer view, not the surer
    np.testing.assert_allclose(m.t_seen, [1.00, 1.02, 1.02])


def test_cameras_at_their_own_rates_expose_at_their_own_times_and_each_pose_reaches_the_loop_with_its_own_age(
        tmp_path, monkeypatch):
    """A 30 fps and a 25 fps camera out of phase: each frame is exposed at its camera's own times
    and localised at its ready time plus processing; every control step (one per delivered frame
    of the first camera) has, per robot, the newest detection of any camera with that frame's
    exposure time, and the loop's estimator holds it with that time."""
    from testbed.loop.multicamera import CameraViews
    from testbed.loop.runner import ClosedLoop
    from testbed.loop.session import emulate

    s = _own_timing(tmp_path)
    processed, steps = [], []  # (camera, index, t_exposure, t_ready, clock time, observation)
    add, handle = CameraViews.add, ClosedLoop.handle_observation
    clock = {}

    def spy_add(self, c, frame, timer=None):
        obs = add(self, c, frame, timer)
        processed.append((c, frame.index, frame.t_exposure, frame.t_ready, clock["loop"].clock.now(), obs))
        return obs

    def spy_handle(self, obs, true_poses=None):
        clock["loop"] = self
        handle(self, obs, true_poses)
        steps.append((obs, self.estimator.seen_at.copy(), list(processed)))

    monkeypatch.setattr(CameraViews, "add", spy_add)
    monkeypatch.setattr(ClosedLoop, "handle_observation", spy_handle)
    original_start = ClosedLoop.run

    def run(self):
        clock["loop"] = self
        return original_start(self)

    monkeypatch.setattr(ClosedLoop, "run", run)
    result = emulate(s, None, vision="localiser", robots="kinematic", figures=False)
    for c, rate, phase, exposure in ((0, 30.0, 0.0, 0.008), (1, 25.0, 0.007, 0.012)):
        mine = [p for p in processed if p[0] == c]
        assert len(mine) > 0.6 * rate * s.duration  # minus drops and the frames still in flight at the end
        for _, k, t_exposure, t_ready, now, _ in mine:
            assert abs(t_exposure - (phase + k / rate + exposure / 2)) < 1e-9
            assert abs(now - (t_ready + s.delays.processing)) < 1e-9
    assert len({p[1] for p in processed if p[0] == 1}) < len({p[1] for p in processed if p[0] == 0})
    # steps start at the first camera's first frame after the second camera's first frame
    first = next(k for k, p in enumerate(processed) if p[0] == 1)
    assert len(steps) == result.summary.control_steps == sum(p[0] == 0 for p in processed[first:])
    assert steps[0][0].seen.all()  # robot 3, in the second camera's view only, is not taken for lost
    assert EVENT_CODES["robot_stopped"] not in result.log.table("events")[:, 2]
    both = 0
    for obs, seen_at, so_far in steps:
        newest = {}
        for c, _, t_exposure, _, _, view in so_far:
            newest[c] = (t_exposure, view)
        for robot in range(3):
            times = [t for t, view in newest.values() if view.seen[robot]]
            if not times:
                continue
            assert obs.seen[robot] and obs.t_seen[robot] == max(times)
            assert seen_at[robot] == obs.t_seen[robot]  # the estimator holds it with its own exposure time
        both += obs.seen.all() and len(set(obs.t_seen)) > 1
    assert both > 5  # steps that used each camera's own, differently timed, frame
    assert steps[-1][0].seen.all()  # the overlap robot (and every other) has one pose


def test_a_shared_rate_run_gives_the_same_commands_with_the_newest_merge_as_with_the_slot_merge(tmp_path,
                                                                                              monkeypatch):
    """Cameras that expose together stay on the slot path; putting the merge of cameras with
    their own timing in the slot merge's place changes no command, no detection."""
    from testbed.loop import multicamera
    from testbed.loop.session import emulate

    s = load_scenario(write(tmp_path, TWO_CAMERAS)).with_overrides({"duration": 1.0})
    slot = emulate(s, None, vision="localiser", robots="kinematic", figures=False).log

    def newest(observations):
        merged = multicamera.merge_newest(observations)
        merged.t_seen = None  # one exposure time: the loop takes it as one frame, as before
        return merged

    monkeypatch.setattr(multicamera, "merge_observations", newest)
    again = emulate(s, None, vision="localiser", robots="kinematic", figures=False).log
    assert len(slot.table("commands")) > 20 and len(slot.table("detections")) > 20
    for table in ("commands", "detections", "truth", "events"):
        np.testing.assert_array_equal(again.table(table), slot.table(table))


def test_record_of_cameras_that_expose_together_is_refused_in_one_line(tmp_path):
    from testbed.loop.session import emulate

    s = load_scenario(write(tmp_path, TWO_CAMERAS)).with_overrides({"duration": 0.2})
    with pytest.raises(ConfigurationError, match="expose together.*phase") as info:
        emulate(s, tmp_path / "run", robots="kinematic", figures=False, record=True)
    assert "\n" not in str(info.value)


def test_the_loops_calibrations_hold_the_landmarks_each_camera_sees(tmp_path):
    # as a faultless calibration from them would: the localiser's white-centre search leaves
    # them out (Localiser._calibration_landmarks)
    from testbed.loop.rendered import RenderedVision

    single = RenderedVision(load_scenario("paper-static"), np.random.default_rng(0))
    multi = MultiCameraVision(load_scenario(write(tmp_path, TWO_CAMERAS)), np.random.default_rng(1))
    views = [(single.camera, single.calibration, single.localiser)]
    views += list(zip(multi.cameras, multi.calibrations, multi.localisers))
    held = []
    for camera, calibration, localiser in views:
        model, ids = camera.model, []
        for lm in camera.scene.landmarks:
            u, v = model.project(np.array([[lm.x, lm.y, 0.0]]))[0]
            if 0 <= u < model.width and 0 <= v < model.height:
                ids.append(lm.landmark_id)
                mine = [r for r in calibration.landmarks if r.landmark_id == lm.landmark_id]
                assert len(mine) == 1 and np.hypot(mine[0].u - u, mine[0].v - v) < 1e-9
                assert (mine[0].x, mine[0].y, mine[0].error_mm) == (lm.x, lm.y, 0.0)
        assert sorted(r.landmark_id for r in calibration.landmarks) == sorted(ids) and ids
        assert np.array_equal(localiser._calibration_landmarks(),
                              np.array([(r.u, r.v) for r in calibration.landmarks]))
        held.append(len(ids))
    assert held[0] == len(single.camera.scene.landmarks)  # one camera sees every landmark
