"""Where numba keeps the compiled kernels: a folder named after the kernels' sources.

numba's own cache is keyed by the file of each compiled function, but not by the files of the
kernels it calls from other modules: after an update that changes only a called kernel, the
caller would load stale machine code; nor does it follow module constants that a kernel reads
(numba freezes globals at compile time), such as the marker radii of ``testbed.vision.markers``.
So, unless ``NUMBA_CACHE_DIR`` is set, the cache goes to
``$XDG_CACHE_HOME/epuck-formation-testbed/numba/<hash>`` (``~/.cache/...``), the hash taken over
every module of the package: any change to the package compiles the kernels afresh (about a
minute on 2 cores, only the kernels a run uses), and an unchanged tree loads them at once.
The folders of all but the four most recent other trees are removed.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent
#: Cache folders of other source trees kept (about 10 MB each).
KEEP_OTHER_TREES = 4


def kernel_sources_digest(root: Path = PACKAGE_ROOT) -> str:
    """Hash (16 hex digits) of the path and text of every module under ``root``."""
    digest = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def default_cache_dir(digest: str) -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "epuck-formation-testbed" / "numba" / digest


def use_source_keyed_cache() -> str | None:
    """Point numba's cache at :func:`default_cache_dir` unless ``NUMBA_CACHE_DIR`` is set.

    Returns the folder used, or None when the user's setting is kept or the folder cannot be
    made (numba then keeps its own default, next to the sources)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    try:
        folder = default_cache_dir(kernel_sources_digest())
        if not folder.is_dir():
            folder.mkdir(parents=True, exist_ok=True)
            _remove_other_trees(folder)
    except OSError:
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba imported before the package: its settings are already read
        config.CACHE_DIR = str(folder)
    return str(folder)


def _remove_other_trees(keep: Path, spare: int = KEEP_OTHER_TREES) -> None:
    """Delete the cache folders of earlier source trees beside ``keep``, but the ``spare`` most
    recently written (another checkout or version in use keeps its kernels). Best effort: a
    folder may be in use or not ours to delete."""
    import shutil

    others = [p for p in keep.parent.iterdir() if p != keep and p.is_dir() and len(p.name) == len(keep.name)]
    others.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    for other in others[spare:]:
        shutil.rmtree(other, ignore_errors=True)
