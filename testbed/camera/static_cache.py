"""The renderer's static images, kept on disk per scene so a run does not draw them again.

A :class:`~testbed.camera.render.Renderer` starts by drawing what no frame changes: the gain map
(illumination, vignetting, fixed-pattern noise), the noise-free background (floor, surround and
landmarks rasterised four times over per axis, gain applied, lens-blurred) and the buffer of
unit noise samples. That is about a third of a second, at every run of the same scenario. They
are pure functions of the camera model, the scene, the effects, the seed, the marker drawings
and the code that draws them, so they are filed under a hash of all of these and read back
(a few milliseconds) by any later run that would draw exactly the same arrays:

* the key hashes every number the drawing reads (camera matrix, distortion, pose and size; the
  scene's arena, reflectances, colours and landmarks with their polygons; every effect; the
  seed), the text of every module of ``testbed.camera`` (the code that draws them) and the
  NumPy and OpenCV versions (their random streams and filters);
* the folder is ``images/`` beside the compiled kernels (:func:`testbed.kernel_cache.cache_base`),
  at most :data:`KEEP_FILES` files (the least recently used go), written whole or not at all;
* anything unreadable, or a file whose arrays do not have the expected shapes, is drawn afresh.

Only the loop's synthetic camera uses it (``Renderer(..., static_cache=True)``); the arrays are
the same either way (``tests/camera/test_static_cache.py``).

A study runs the same camera over many seeds, and every seed has static images of its own (the
fixed-pattern noise and the noise samples depend on it), so each run of a new seed draws them.
Most of that drawing is the same for every seed: the rasterised floor (about 0.1 s at 1280x720)
and the robots' textures. Those are kept in the process (:func:`memo`, at most
:data:`MEMO_ENTRIES`) under :func:`scene_key`, the key above without the seed, and an
uncached renderer draws the same arrays (``tests/sweep/test_setup_cache.py``).
"""

from __future__ import annotations

import hashlib
import os
import threading
from pathlib import Path

import numpy as np

#: Files kept (about 8 MB each at 1280x720 grey, 27 MB at 1920x1080 colour): the scenes of the last few runs.
KEEP_FILES = 8
#: Bump when what is stored changes.
FORMAT = b"renderer-static-1"
#: Environment variable that turns the cache off when set to 0 (benchmarks of the drawing).
ENV = "TESTBED_IMAGE_CACHE"

_code_digest: list[str] = []


def enabled() -> bool:
    return os.environ.get(ENV, "1") != "0"


def folder() -> Path:
    from testbed.kernel_cache import cache_base

    return cache_base() / "images"


def code_digest() -> str:
    """Hash of the text of every module of ``testbed.camera`` (once per process)."""
    if not _code_digest:
        digest = hashlib.sha1()
        for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
        _code_digest.append(digest.hexdigest())
    return _code_digest[0]


def _feed(digest, value) -> None:
    """Add ``value`` (numbers, strings, arrays, tuples, lists, dataclasses) to ``digest`` unambiguously."""
    if value is None or isinstance(value, (bool, int, float, str)):
        digest.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        digest.update(f"array:{array.dtype.str}:{array.shape};".encode())
        digest.update(array.tobytes())
    elif isinstance(value, (tuple, list)):
        digest.update(f"seq:{len(value)}(".encode())
        for item in value:
            _feed(digest, item)
        digest.update(b")")
    elif hasattr(value, "__dataclass_fields__"):
        digest.update(f"{type(value).__qualname__}(".encode())
        for name in value.__dataclass_fields__:
            digest.update(name.encode())
            _feed(digest, getattr(value, name))
        digest.update(b")")
    elif isinstance(value, np.generic):
        _feed(digest, value.item())
    else:
        raise TypeError(f"cannot key {type(value).__name__}")


def key(camera, scene, effects, seed: int, shapes, extra=()) -> str:
    """The file name stem of a renderer's static images (see the module docstring)."""
    import cv2

    digest = hashlib.sha1(FORMAT)
    _feed(digest, (code_digest(), np.__version__, cv2.__version__))
    _feed(digest, (camera.camera_matrix, camera.distortion, camera.rvec, camera.tvec, camera.width, camera.height))
    _feed(digest, scene)
    _feed(digest, effects)
    _feed(digest, int(seed))
    landmarks = [[(np.asarray(polygon, dtype=float), float(reflectance)) for polygon, reflectance in
                  shapes.landmark(lm.landmark_id)] for lm in scene.landmarks]
    _feed(digest, landmarks)
    _feed(digest, tuple(extra))
    return digest.hexdigest()[:24]


def scene_key(camera, scene, effects, shapes, extra=()) -> str:
    """:func:`key` without the seed (and with the robot markers' height): what every seed of a
    camera over a scene shares."""
    digest = hashlib.sha1(FORMAT + b":seedless")
    _feed(digest, (camera.camera_matrix, camera.distortion, camera.rvec, camera.tvec, camera.width, camera.height))
    _feed(digest, scene)
    _feed(digest, effects)
    _feed(digest, float(shapes.robot_marker_height))
    landmarks = [[(np.asarray(polygon, dtype=float), float(reflectance)) for polygon, reflectance in
                  shapes.landmark(lm.landmark_id)] for lm in scene.landmarks]
    _feed(digest, landmarks)
    _feed(digest, tuple(extra))
    return digest.hexdigest()[:24]


def digest_of(shapes) -> str:
    """Hash of a marker drawing (list of ((K, 2) m polygon, reflectance))."""
    digest = hashlib.sha1()
    _feed(digest, [(np.asarray(polygon, dtype=float), float(reflectance)) for polygon, reflectance in shapes])
    return digest.hexdigest()[:24]


#: Seed-free static parts kept in the process (:func:`memo`): a few cameras' worth (a rasterised
#: 1280x720 grey floor is 3.7 MB, a 1920x1080 colour one 25 MB; a texture a few kB).
MEMO_ENTRIES = 64
MEMO_BYTES = 64 * 2**20
_memo: dict = {}
_memo_lock = threading.Lock()


def memo(key: tuple, draw):
    """``draw()``, kept under ``key`` (a tuple naming the part and its :func:`scene_key`) for the
    next renderer of this process with the same key; the oldest go beyond :data:`MEMO_ENTRIES`
    entries or :data:`MEMO_BYTES`. The arrays kept are shared: read-only for every caller."""
    with _memo_lock:  # (cameras' renderers may be built on several threads at once)
        if key in _memo:
            value = _memo.pop(key)
            _memo[key] = value  # most recently used last
            return value
    value = draw()  # (outside the lock: two threads drawing one key keep the same images)
    for array in _arrays(value):
        array.flags.writeable = False
    with _memo_lock:
        _memo[key] = value
        while len(_memo) > MEMO_ENTRIES or (len(_memo) > 1 and sum(a.nbytes for v in _memo.values()
                                                                   for a in _arrays(v)) > MEMO_BYTES):
            _memo.pop(next(iter(_memo)))
    return value


def _arrays(value) -> list:
    return [value] if isinstance(value, np.ndarray) else [v for v in value if isinstance(v, np.ndarray)]


def clear_memo() -> None:
    """Forget the parts kept by :func:`memo`."""
    _memo.clear()


def load(stem: str, shapes: dict[str, tuple[tuple[int, ...], str]]) -> dict[str, np.ndarray] | None:
    """The arrays filed under ``stem``, or None when absent, unreadable or not of ``shapes``
    ({name: (shape, dtype str)})."""
    path = folder() / f"{stem}.npy"
    try:
        with open(path, "rb") as f:
            arrays = {name: np.load(f, allow_pickle=False) for name in shapes}
        os.utime(path)  # recently used: kept by the pruning
    except (OSError, ValueError, EOFError):
        return None
    for name, (shape, dtype) in shapes.items():
        if arrays[name].shape != tuple(shape) or arrays[name].dtype.str != dtype:
            return None
    return arrays


def save(stem: str, arrays: dict[str, np.ndarray]) -> None:
    """File ``arrays`` (in their order) under ``stem``; best effort (a read-only disk just misses)."""
    where = folder()
    try:
        where.mkdir(parents=True, exist_ok=True)
        partial = where / f"{stem}.npy.{os.getpid()}"
        with open(partial, "wb") as f:
            for array in arrays.values():
                np.save(f, np.ascontiguousarray(array), allow_pickle=False)
        partial.replace(where / f"{stem}.npy")  # whole or not at all, with other runs at once
        _prune(where)
    except OSError:
        pass


def _prune(where: Path, keep: int = KEEP_FILES) -> None:
    files = sorted(where.glob("*.npy"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in files[keep:]:
        try:
            old.unlink()
        except OSError:
            pass
