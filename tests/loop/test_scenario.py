import math

import numpy as np
import pytest

from testbed.loop.build import initial_poses
from testbed.loop.scenario import ScenarioError, load_scenario, shipped_scenarios


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_every_shipped_scenario_loads_and_the_paper_numbers_are_in_them():
    names = shipped_scenarios()
    assert {"paper-static", "paper-rotating", "paper-static-baseline", "paper-static-undirected",
            "paper-rotating-undirected", "paper-rotating-baseline"} <= set(names)
    for name in names:
        load_scenario(name)
    static = load_scenario("paper-static")
    c = static.controller
    assert (c.alpha, c.beta, c.m, c.n, c.h) == (0.5, 0.5, 19, 21, 0.5)
    assert static.formation.radius == 0.30 and math.isclose(static.formation.phase, math.pi / 4)
    rotating = load_scenario("paper-rotating")
    assert rotating.formation.shape == "rotating" and rotating.formation.period == 50.2655
    assert rotating.formation.phase == 0.0 and rotating.controller.alpha == rotating.controller.beta == 1.0
    assert load_scenario("paper-static-baseline").controller.law == "baseline"
    assert load_scenario("paper-static-undirected").graph.undirected


def test_unknown_key_names_file_key_and_allowed_keys(tmp_path):
    path = write(tmp_path, "[controller]\nalpah = 0.5\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message and "controller.alpah" in message and "alpha" in message


def test_wrong_type_and_out_of_range(tmp_path):
    with pytest.raises(ScenarioError, match="controller.alpha.*number"):
        load_scenario(write(tmp_path, '[controller]\nalpha = "big"\n'))
    with pytest.raises(ScenarioError, match="limits.max_speed.*greater than 0"):
        load_scenario(write(tmp_path, "[limits]\nmax_speed = 0.0\n"))
    with pytest.raises(ScenarioError, match="robots.count.*integer"):
        load_scenario(write(tmp_path, "[robots]\ncount = 4.5\n"))
    with pytest.raises(ScenarioError, match="controller.integral.*'zhong'"):
        load_scenario(write(tmp_path, '[controller]\nintegral = "simpson"\n'))


def test_gains_that_break_m_less_than_n(tmp_path):
    with pytest.raises(ScenarioError, match="controller.m.*less than controller.n"):
        load_scenario(write(tmp_path, "[controller]\nm = 23\nn = 21\n"))
    with pytest.raises(ScenarioError, match="controller.n.*odd"):
        load_scenario(write(tmp_path, "[controller]\nm = 19\nn = 22\n"))


def test_disconnected_graph_and_formation_outside_arena(tmp_path):
    text = ('[graph]\ntopology = "custom"\nadjacency = [[0,1,0,0],[1,0,0,0],[0,0,0,1],[0,0,1,0]]\n')
    with pytest.raises(ScenarioError, match="graph.*not connected"):
        load_scenario(write(tmp_path, text))
    with pytest.raises(ScenarioError, match="formation.radius.*does not fit"):
        load_scenario(write(tmp_path, "[formation]\nradius = 0.48\n"))
    with pytest.raises(ScenarioError, match="paper-fig9.*4-robot"):
        load_scenario(write(tmp_path, "[robots]\ncount = 5\n"))


def test_extends_overrides_only_what_differs(tmp_path):
    path = write(tmp_path, 'extends = "paper-static"\nduration = 3.0\n[controller]\nh = 0.2\n')
    s = load_scenario(path)
    assert s.duration == 3.0 and s.controller.h == 0.2 and s.controller.m == 19
    assert s.name == "s"


def test_written_scenario_reads_back_the_same(tmp_path):
    s = load_scenario("paper-rotating").with_overrides({"controller.integral": "exact", "seed": 7})
    again = load_scenario(write(tmp_path, s.to_toml(), "again.toml"))
    assert again.replace(source="", name=s.name) == s.replace(source="")


def test_random_placements_are_seeded_and_do_not_overlap():
    s = load_scenario("paper-static")
    a = initial_poses(s.replace(seed=3))
    b = initial_poses(s.replace(seed=3))
    c = initial_poses(s.replace(seed=4))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    for seed in range(20):
        p = initial_poses(s.replace(seed=seed))
        d = np.hypot(*(p[:, None, :2] - p[None, :, :2]).transpose(2, 0, 1))
        assert np.min(d[~np.eye(4, dtype=bool)]) >= s.robots.min_separation
        assert np.all(np.abs(p[:, :2]) <= 0.5 - s.robots.wall_margin)


def test_a_camera_preset_sets_the_loops_camera_and_what_is_given_with_it_overrides_it(tmp_path):
    from testbed.camera.synthetic import PRESETS, camera_from_settings
    from testbed.loop.rendered import camera_settings

    preset = PRESETS["webcam-vga"]
    own = load_scenario(write(tmp_path, '[camera]\npreset = "webcam-vga"\nnoise = 1.0\n'))
    assert (own.camera.width, own.camera.height, own.camera.noise) == (640, 480, 1.0)
    camera = camera_from_settings(camera_settings(own))
    assert (camera.model.width, camera.model.height) == (640, 480)
    assert camera.effects.psf_sigma == preset["psf_sigma"] and camera.scene.body.top_reflectance == 0.4
    # paper-static gives width and height itself: a preset named over it, by a file that extends
    # it or by an override, replaces them; what is given with the preset overrides it
    extending = load_scenario(write(tmp_path, 'extends = "paper-static"\n[camera]\npreset = "webcam-vga"\n', "e.toml"))
    overridden = load_scenario("paper-static").with_overrides({"camera.preset": "webcam-vga"})
    for s in (extending, overridden):
        assert (s.camera.width, s.camera.height, s.camera.fps) == (640, 480, 30.0)
    wide = load_scenario("paper-static").with_overrides({"camera.preset": "webcam-vga", "camera.width": 800})
    assert (wide.camera.width, wide.camera.height) == (800, 480)
    # the preset is written with the run's scenario and read back; no preset, nothing written
    again = load_scenario(write(tmp_path, overridden.to_toml(), "again.toml"))
    assert again.replace(source="", name=overridden.name) == overridden.replace(source="")
    assert "preset" not in load_scenario("paper-static").to_toml()
    with pytest.raises(ScenarioError, match="camera.preset.*one of '', 'webcam-vga', 'webcam-720p-hard'"):
        load_scenario(write(tmp_path, '[camera]\npreset = "webcam-4k"\n', "bad.toml"))
    # an override naming no preset, or a bad one, leaves the camera's other keys alone
    fast = load_scenario("paper-static").with_overrides({"camera.fps": 60.0, "camera.latency": 0.05})
    plain = fast.with_overrides({"camera.preset": ""})
    assert plain.camera == fast.camera
    for bad in ("webcam-4k", 1):
        with pytest.raises(ScenarioError, match="camera.preset"):
            fast.with_overrides({"camera.preset": bad})
