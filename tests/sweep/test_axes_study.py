"""Axes, sampling, points and sweep files (no Dask needed)."""

import pytest

from testbed.errors import ConfigurationError
from testbed.sweep.axes import Axes, parse_grid, parse_random, unit_samples
from testbed.sweep.study import is_sweep_file, make_study, read_sweep_file


def test_grid_lists_and_ranges():
    assert parse_grid("controller.h", "0.3,0.5,0.7").values == (0.3, 0.5, 0.7)
    assert parse_grid("controller.integral", "zhong,exact").values == ("zhong", "exact")
    assert parse_grid("delays.added", "0:0.6:7").values == (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    counts = parse_grid("robots.count", "4:8:3").values
    assert counts == (4, 6, 8) and all(isinstance(v, int) for v in counts)
    with pytest.raises(ConfigurationError, match="lo:hi:n"):
        parse_grid("delays.added", "0:x:3")


def test_random_ranges():
    axis = parse_random("camera.noise", "0.5..3")
    assert (axis.low, axis.high, axis.integer) == (0.5, 3.0, False)
    assert axis.value(0.0) == 0.5 and axis.value(0.999) < 3.0
    whole = parse_random("robots.count", "3..6")
    assert whole.integer and {whole.value(u / 100) for u in range(100)} == {3, 4, 5, 6}
    with pytest.raises(ConfigurationError, match="lo..hi"):
        parse_random("camera.noise", "0.5-3")


def test_latin_hypercube_hits_every_stratum_once():
    draws = unit_samples(2, 10, lhs=True, seed=3)
    for dim in range(2):
        assert sorted(int(d[dim] * 10) for d in draws) == list(range(10))
    assert unit_samples(2, 10, lhs=True, seed=3) == draws  # same seed, same points (resume needs it)


def test_points_are_the_product_of_grid_samples_and_seeds():
    axes = Axes(grid=(parse_grid("controller.h", "0.3,0.5"), parse_grid("scenario", "a,b")),
                random=(parse_random("camera.noise", "1.0..2.0"),), samples=3, seeds=(1, 2))
    points = list(axes.points("base"))
    assert len(points) == len(axes) == 2 * 2 * 3 * 2
    assert {p.scenario for p in points} == {"a", "b"}
    assert all("scenario" not in p.overrides for p in points)
    assert [p.seed for p in points[:4]] == [1, 2, 1, 2]
    assert points[0].overrides["camera.noise"] == points[1].overrides["camera.noise"]
    assert len({(p.scenario, p.overrides["controller.h"], p.overrides["camera.noise"], p.seed) for p in points}) == 24


def test_bad_axes_are_one_error_each():
    with pytest.raises(ConfigurationError, match="more than once"):
        Axes(grid=(parse_grid("controller.h", "1,2"), parse_grid("controller.h", "3")))
    with pytest.raises(ConfigurationError, match="--samples"):
        Axes(random=(parse_random("camera.noise", "1..2"),))
    with pytest.raises(ConfigurationError, match="not a scenario entry"):
        make_study("paper-static", grid=[parse_grid("controller.hh", "1,2")])
    with pytest.raises(ConfigurationError, match="--seeds"):
        make_study("paper-static", grid=[parse_grid("seed", "1,2")])


def test_sweep_file(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text('scenario = "paper-static"\nvision = "ideal"\nseeds = 3\nsamples = 4\nsampling = "lhs"\n'
                    '[set]\nduration = 5.0\n[grid]\ncontroller.h = [0.3, 0.5]\ndelays.added = "0:0.4:3"\n'
                    '[random]\ncamera.noise = [0.5, 3.0]\n')
    assert is_sweep_file(str(path))
    spec = read_sweep_file(path)
    study = make_study(spec.pop("scenario"), **spec)
    assert study.fixed == {"duration": 5.0}
    assert [a.key for a in study.axes.grid] == ["controller.h", "delays.added"]
    assert study.axes.grid[1].values == (0.0, 0.2, 0.4)
    assert study.axes.random[0].key == "camera.noise" and study.axes.lhs
    # the entry's type decides: a float entry draws floats from whole-number ends, an int entry ints
    drawn = make_study("paper-static", random=[parse_random("camera.noise", "1..3"),
                                               parse_random("robots.count", "3.0..5.0")], samples=5)
    assert [a.integer for a in drawn.axes.random] == [False, True]
    assert len(study.axes) == 2 * 3 * 4 * 3
    assert study.default_folder().name == "study"
    path.write_text('scenario = "paper-static"\ngrids = 1\n')
    with pytest.raises(ConfigurationError, match="unknown key grids"):
        read_sweep_file(path)
    scenario_file = tmp_path / "plain.toml"
    scenario_file.write_text('extends = "paper-static"\n')
    assert not is_sweep_file(str(scenario_file))
