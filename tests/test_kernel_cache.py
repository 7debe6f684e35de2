"""The compiled kernels' cache folder follows every kernel source, not only the caller's file."""

import os

from testbed import kernel_cache


def _tree(root, kernel_text):
    (root / "sub").mkdir(parents=True, exist_ok=True)
    (root / "plain.py").write_text("x = 1\n")
    (root / "sub" / "called.py").write_text(kernel_text)
    (root / "sub" / "caller.py").write_text("from numba import njit\nfrom .called import f\n")


def test_digest_changes_with_a_called_kernel_and_with_a_module_of_constants(tmp_path):
    _tree(tmp_path, "from numba import njit\n@njit\ndef f():\n    return 1\n")
    first = kernel_cache.kernel_sources_digest(tmp_path)
    assert kernel_cache.kernel_sources_digest(tmp_path) == first
    (tmp_path / "sub" / "called.py").write_text("from numba import njit\n@njit\ndef f():\n    return 2\n")
    second = kernel_cache.kernel_sources_digest(tmp_path)
    assert second != first
    (tmp_path / "plain.py").write_text("x = 2\n")  # constants a kernel may have frozen in
    assert kernel_cache.kernel_sources_digest(tmp_path) not in (first, second)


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


def test_a_new_tree_removes_all_but_the_newest_cache_folders_of_other_trees(tmp_path, monkeypatch):
    from numba.core import config

    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    olds = [kernel_cache.default_cache_dir(f"{k:016d}") for k in range(kernel_cache.KEEP_OTHER_TREES + 2)]
    for age, old in enumerate(olds):
        old.mkdir(parents=True)
        os.utime(old, (1e9 + age, 1e9 + age))  # olds[-1] newest
    folder = kernel_cache.use_source_keyed_cache()
    assert os.path.isdir(folder)
    kept = [old.exists() for old in olds]
    assert kept == [False] * 2 + [True] * kernel_cache.KEEP_OTHER_TREES
