"""Where numba keeps the compiled kernels: a folder named after the kernels' sources.

numba's own cache is keyed by the file of each compiled function, but not by the files of the
kernels it calls from other modules: after an update that changes only a called kernel, the
caller would load stale machine code. So, unless ``NUMBA_CACHE_DIR`` is set, the cache goes to
``$XDG_CACHE_HOME/epuck-formation-testbed/numba/<hash>`` (``~/.cache/...``), the hash taken
over every module of the package that uses numba: any change to any kernel compiles them all
afresh (about a minute on 2 cores), and an unchanged tree loads them at once.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent


def kernel_sources_digest(root: Path = PACKAGE_ROOT) -> str:
    """Hash (16 hex digits) of the path and text of every module under ``root`` that uses numba."""
    digest = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"numba" in text:
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(text)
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
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba imported before the package: its settings are already read
        config.CACHE_DIR = str(folder)
    return str(folder)
