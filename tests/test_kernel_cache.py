"""The compiled kernels' cache folder follows every kernel source, not only the caller's file."""

import os

from testbed import kernel_cache


def _tree(root, kernel_text):
    (root / "sub").mkdir(parents=True, exist_ok=True)
    (root / "plain.py").write_text("x = 1\n")
    (root / "sub" / "called.py").write_text(kernel_text)
    (root / "sub" / "caller.py").write_text("from numba import njit\nfrom .called import f\n")


def test_digest_changes_with_a_called_kernel_and_not_with_other_modules(tmp_path):
    _tree(tmp_path, "from numba import njit\n@njit\ndef f():\n    return 1\n")
    first = kernel_cache.kernel_sources_digest(tmp_path)
    (tmp_path / "plain.py").write_text("x = 2\n")  # no kernels in it: the compiled code stays valid
    assert kernel_cache.kernel_sources_digest(tmp_path) == first
    (tmp_path / "sub" / "called.py").write_text("from numba import njit\n@njit\ndef f():\n    return 2\n")
    assert kernel_cache.kernel_sources_digest(tmp_path) != first


def test_cache_folder_is_set_unless_the_user_chose_one(tmp_path, monkeypatch):
    from numba.core import config

    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)  # restored after the test
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    folder = kernel_cache.use_source_keyed_cache()
    assert folder is not None and os.environ["NUMBA_CACHE_DIR"] == folder
    assert folder.startswith(str(tmp_path)) and folder.endswith(kernel_cache.kernel_sources_digest())
    assert os.path.isdir(folder) and config.CACHE_DIR == folder
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert kernel_cache.use_source_keyed_cache() is None
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")
