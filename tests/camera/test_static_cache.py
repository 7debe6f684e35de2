"""The renderer's static images read back from disk are the ones it would draw."""

import dataclasses

import numpy as np
import pytest

from testbed.camera import static_cache
from testbed.camera.effects import Effects, NoiseSource
from testbed.camera.model import CameraModel
from testbed.camera.render import Renderer
from testbed.camera.scene import Landmark, Scene


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(static_cache, "folder", lambda: tmp_path / "images")
    monkeypatch.delenv(static_cache.ENV, raising=False)
    return tmp_path / "images"


def small_camera() -> CameraModel:
    return CameraModel.c525(height=1.4, width=320, image_height=180)


def renderer(cache: bool, seed: int = 3, scene: Scene | None = None, effects: Effects | None = None) -> Renderer:
    return Renderer(small_camera(), scene or Scene(), effects or Effects(), seed=seed, static_cache=cache)


def same_static(a: Renderer, b: Renderer) -> bool:
    return (np.array_equal(a._gain, b._gain) and np.array_equal(a._background, b._background)
            and np.array_equal(a._background16, b._background16)
            and np.array_equal(a._noise.unit_buffer, b._noise.unit_buffer))


def test_read_back_images_and_frames_equal_drawn_ones(cache_dir):
    drawn = renderer(cache=False)
    first = renderer(cache=True)  # draws and files
    assert len(list(cache_dir.glob("*.npy"))) == 1
    again = renderer(cache=True)  # reads back
    assert same_static(drawn, first) and same_static(drawn, again)
    poses = np.array([[0.1, 0.1, 0.3], [-0.2, 0.1, 1.0]])
    for k in (0, 5):
        end = poses + 0.004
        assert np.array_equal(drawn.render(poses, end, [0, 1], k), again.render(poses, end, [0, 1], k))


def test_another_scene_seed_or_effect_is_filed_apart(cache_dir):
    base = renderer(cache=True)
    moved = Scene(landmarks=(Landmark(0, 0.4, 0.4), Landmark(1, -0.4, 0.4), Landmark(2, -0.4, -0.4),
                             Landmark(3, 0.35, -0.4)))
    others = [renderer(cache=True, seed=4), renderer(cache=True, scene=moved),
              renderer(cache=True, effects=dataclasses.replace(Effects(), vignetting=0.3))]
    assert len(list(cache_dir.glob("*.npy"))) == 4
    for other in others:
        assert not np.array_equal(other._background16, base._background16) or \
            not np.array_equal(other._noise.unit_buffer, base._noise.unit_buffer)
    assert same_static(renderer(cache=False, scene=moved), renderer(cache=True, scene=moved))


def test_a_damaged_file_is_drawn_again(cache_dir):
    drawn = renderer(cache=True)
    (path,) = cache_dir.glob("*.npy")
    path.write_bytes(path.read_bytes()[:1000])
    assert same_static(drawn, renderer(cache=True))


def test_switched_off_draws_and_files_nothing(cache_dir, monkeypatch):
    monkeypatch.setenv(static_cache.ENV, "0")
    renderer(cache=True)
    assert not cache_dir.exists()


def test_files_are_pruned_to_the_most_recent(cache_dir):
    for seed in range(3):
        renderer(cache=True, seed=seed)
    files = sorted(cache_dir.glob("*.npy"), key=lambda p: p.stat().st_mtime)
    assert len(files) == 3
    static_cache._prune(cache_dir, keep=2)
    assert sorted(cache_dir.glob("*.npy")) == sorted(files[1:])


def test_unit_samples_are_the_rounded_scaled_normals():
    rng = np.random.default_rng(np.random.SeedSequence([9, 0x5E55]))
    expected = np.clip(np.round(rng.standard_normal(2 * 5000, dtype=np.float32) * 256), -32767, 32767).astype(np.int16)
    assert np.array_equal(NoiseSource.unit_samples(5000, 9), expected)
    with pytest.raises(ValueError, match="does not fit"):
        NoiseSource((10, 10), Effects(), 1, buffer=np.zeros(10, dtype=np.int16))
