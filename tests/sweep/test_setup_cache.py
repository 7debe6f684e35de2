"""Per-process caches of a run's set-up: what every seed of a camera shares is drawn once per
process, and a renderer that used them draws the same images as one that drew everything."""

import dataclasses

import numpy as np
import pytest

from testbed.camera import static_cache
from testbed.camera.effects import Effects
from testbed.camera.model import CameraModel
from testbed.camera.render import Renderer
from testbed.camera.scene import Landmark, Scene


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """An empty disk cache and an empty memo (restored afterwards)."""
    monkeypatch.setattr(static_cache, "folder", lambda: tmp_path / "images")
    monkeypatch.delenv(static_cache.ENV, raising=False)
    monkeypatch.setattr(static_cache, "_memo", {})
    return static_cache._memo


def small_camera(**kw) -> CameraModel:
    return CameraModel.c525(height=1.4, width=320, image_height=180, **kw)


def renderer(cache: bool, seed: int, scene: Scene | None = None, effects: Effects | None = None,
             camera: CameraModel | None = None) -> Renderer:
    return Renderer(camera or small_camera(), scene or Scene(), effects or Effects(), seed=seed, static_cache=cache)


def same_images(a: Renderer, b: Renderer, ids=(0, 1)) -> bool:
    poses = np.array([[0.1, 0.1, 0.3], [-0.2, 0.1, 1.0]])
    static = (np.array_equal(a._gain, b._gain) and np.array_equal(a._background, b._background)
              and np.array_equal(a._noise.unit_buffer, b._noise.unit_buffer))
    frames = all(np.array_equal(a.render(poses, poses + 0.004, list(ids), k), b.render(poses, poses + 0.004, list(ids), k))
                 for k in (0, 3))
    textures = all(np.array_equal(a.marker_texture(i)[0], b.marker_texture(i)[0]) for i in ids)
    return static and frames and textures


def test_another_seed_reuses_the_floor_and_textures_and_draws_the_same(fresh):
    first = renderer(cache=True, seed=1)
    first.render(np.zeros((2, 3)), np.zeros((2, 3)), [0, 1])
    kept = dict(fresh)
    assert {k[0] for k in kept} == {"floor", "gain", "texture"} and len(kept) == 4
    second = renderer(cache=True, seed=2)  # a new seed: not on disk, its floor from the memo
    assert second._background is not first._background
    assert same_images(second, renderer(cache=False, seed=2))
    # the same entries served it: nothing new was drawn for the same camera and scene
    assert set(fresh) == set(kept) and all(fresh[k] is kept[k] for k in kept)
    floor = next(v for k, v in fresh.items() if k[0] == "floor")
    assert not floor.flags.writeable


@pytest.mark.parametrize("change", ["scene", "effects", "camera"])
def test_a_changed_camera_scene_or_effect_is_kept_apart(fresh, change):
    renderer(cache=True, seed=1)
    other = {"scene": {"scene": Scene(landmarks=(Landmark(0, 0.4, 0.4), Landmark(1, -0.4, 0.4),
                                                 Landmark(2, -0.4, -0.4), Landmark(3, 0.35, -0.4)))},
             "effects": {"effects": dataclasses.replace(Effects(), psf_sigma=1.3)},
             "camera": {"camera": CameraModel.c525(height=1.3, width=320, image_height=180)}}[change]
    changed = renderer(cache=True, seed=2, **other)
    assert len([k for k in fresh if k[0] == "floor"]) == 2
    assert same_images(changed, renderer(cache=False, seed=2, **other))


def test_switched_off_keeps_nothing(fresh, monkeypatch):
    monkeypatch.setenv(static_cache.ENV, "0")
    renderer(cache=True, seed=1).marker_texture(0)
    assert not fresh


def test_the_memo_lets_the_oldest_go(fresh, monkeypatch):
    monkeypatch.setattr(static_cache, "MEMO_ENTRIES", 2)
    for key in ("a", "b", "c"):
        static_cache.memo((key,), lambda: np.zeros(3))
    static_cache.memo(("b",), lambda: pytest.fail("b was kept"))  # a hit refreshes b
    static_cache.memo(("d",), lambda: np.zeros(3))
    assert list(fresh) == [("b",), ("d",)]


def test_code_version_reads_the_source_hash_the_kernel_cache_keeps(tmp_path, monkeypatch):
    from testbed import kernel_cache
    from testbed.sweep.execute import code_version

    monkeypatch.setenv(kernel_cache.CACHE_ENV, str(tmp_path))
    full = kernel_cache.kernel_sources_digest()  # every kernel module hashed afresh
    memo = kernel_cache._memo_path()
    assert code_version.__wrapped__()["source_hash"] == full and memo.is_file()  # hashed, and kept
    memo.write_text(memo.read_text().replace(full, "0" * 16))
    assert code_version.__wrapped__()["source_hash"] == "0" * 16  # read back, not hashed again
    memo.write_text('{"key": "stale", "digest": "' + "0" * 16 + '"}')
    assert code_version.__wrapped__()["source_hash"] == full  # a memo of other sources is not used
