"""Several cameras over one arena: the [[camera]] list, the coverage check, merging views, and
robots crossing from one camera's view into the other's."""

import numpy as np
import pytest

from testbed.errors import ConfigurationError
from testbed.loop.multicamera import MultiCameraVision, merge_observations
from testbed.loop.observations import Observation
from testbed.loop.scenario import ScenarioError, load_scenario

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
