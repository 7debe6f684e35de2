"""The compiled kernels' cache folder follows every kernel source, not only the caller's file."""

import os

import pytest

from testbed import kernel_cache


def _tree(root, kernel_text):
    (root / "sub").mkdir(parents=True, exist_ok=True)
    (root / "plain.py").write_text("x = 1\n")
    (root / "unrelated.py").write_text("y = 1\n")
    (root / "sub" / "__init__.py").write_text("")
    (root / "sub" / "called.py").write_text(kernel_text)
    (root / "sub" / "caller.py").write_text("from numba import njit\nfrom .called import f\nfrom .. import plain\n")


def test_digest_changes_with_a_called_kernel_and_with_a_module_of_constants(tmp_path):
    _tree(tmp_path, "from numba import njit\n@njit\ndef f():\n    return 1\n")
    first = kernel_cache.kernel_sources_digest(tmp_path)
    assert kernel_cache.kernel_sources_digest(tmp_path) == first
    (tmp_path / "sub" / "called.py").write_text("from numba import njit\n@njit\ndef f():\n    return 2\n")
    second = kernel_cache.kernel_sources_digest(tmp_path)
    assert second != first
    (tmp_path / "plain.py").write_text("x = 2\n")  # constants a kernel may have frozen in
    third = kernel_cache.kernel_sources_digest(tmp_path)
    assert third not in (first, second)
    # a module no kernel module imports (the command line, figures) keeps the compiled kernels
    (tmp_path / "unrelated.py").write_text("y = 2\n")
    assert kernel_cache.kernel_sources_digest(tmp_path) == third


def test_the_package_kernels_depend_on_their_imports_not_on_the_command_line():
    names = set(kernel_cache.kernel_modules())
    assert {"testbed.vision.marker_measurement", "testbed.vision.markers", "testbed.camera.compositing"} <= names
    assert not names & {"testbed.cli", "testbed.loop.figures", "testbed.loop.report", "testbed.kernel_cache"}


def test_kernels_are_filed_by_their_path_inside_the_package(tmp_path, monkeypatch):
    """Any checkout of the same sources finds the kernels another compiled."""
    from numba.core import caching

    from testbed.vision import search_mask

    monkeypatch.setitem(kernel_cache._state, "folder", str(tmp_path / "digest"))
    kernel_cache._install_locator()
    locator_class = caching.CacheImpl._locator_classes[0]
    py_func = search_mask.block_minimum.py_func
    locator = locator_class.from_function(py_func, search_mask.__file__)
    assert locator.get_cache_path() == str(tmp_path / "digest" / "testbed" / "vision")
    # a function outside the package is left to numba's own locators
    assert locator_class.from_function(_tree, __file__) is None


def test_cache_folder_is_the_users_base_and_the_digest(tmp_path, monkeypatch):
    from numba.core import config

    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)  # restored after the test
    monkeypatch.setitem(kernel_cache._state, "folder", kernel_cache._state["folder"])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    digest = kernel_cache.kernel_sources_digest()  # read from the sources (no memo): half a second, once
    folder = kernel_cache.use_source_keyed_cache()
    assert folder is not None and folder.startswith(str(tmp_path))
    assert folder.endswith(digest) and os.path.isdir(folder)
    # numba's own settings stay the user's: only this package's kernels are filed there
    assert "NUMBA_CACHE_DIR" not in os.environ
    # a folder the user chose holds the digest folders
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    mine = kernel_cache.use_source_keyed_cache()
    assert mine == str(tmp_path / "mine" / digest)
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")


def test_the_digest_is_remembered_until_a_source_changes(tmp_path):
    _tree(tmp_path / "pkg", "from numba import njit\n@njit\ndef f():\n    return 1\n")
    memo = tmp_path / "memo.json"
    first = kernel_cache.kernel_sources_digest(tmp_path / "pkg", memo)
    assert memo.is_file() and kernel_cache.kernel_sources_digest(tmp_path / "pkg", memo) == first
    (tmp_path / "pkg" / "sub" / "called.py").write_text("from numba import njit\n@njit\ndef f():\n    return 22\n")
    assert kernel_cache.kernel_sources_digest(tmp_path / "pkg", memo) != first


def test_a_new_tree_removes_all_but_the_newest_cache_folders_of_other_trees(tmp_path, monkeypatch):
    from numba.core import config

    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)
    monkeypatch.setitem(kernel_cache._state, "folder", kernel_cache._state["folder"])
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


LEAN_SCRIPT = r'''
import sys
from pathlib import Path
import numpy as np
import testbed
from testbed import kernel_cache

mode = sys.argv[1]
if mode == "failing":
    def broken(*args):
        raise RuntimeError("lean load failed")

    kernel_cache._lean_load_overload = broken
from testbed.camera.compositing import texture_reach

plane = np.zeros((9, 9), dtype=np.float32)
plane[4, 7] = 1.0
assert texture_reach(plane) == 3.0 + 1.5
rules = "numba.np.polynomial.polynomial_functions" in sys.modules  # imported by numba's full set-up
if mode in ("compile", "failing"):
    assert rules  # a first compile, or a load that failed the lean way, sets numba up in full
else:
    assert not rules, "a cached kernel was loaded with numba's compiler set-up"
    library = texture_reach.overloads[texture_reach.signatures[0]].library
    assert library._shared_module is None  # loaded from its machine code, its LLVM module not read
    symbols = list((Path(kernel_cache._state["folder"]) / kernel_cache.SYMBOLS_FOLDER).glob("*.json"))
    assert symbols, "no list of a kernel's defined names was kept beside the cache"
    assert texture_reach(plane.astype(np.float64)) == 4.5  # a cache miss compiles, set-up and all

    from numba import njit

    @njit
    def twice(p):  # compiled here, so it links in the loaded kernel's LLVM module, read on demand
        return 2.0 * texture_reach(p)

    assert twice(plane) == 9.0
    assert library._shared_module is not None
    assert "numba.np.polynomial.polynomial_functions" in sys.modules
print("ok")
'''


def test_cached_kernels_load_without_numbas_compiler_set_up_and_a_miss_still_compiles(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root), NUMBA_CACHE_DIR=str(tmp_path))
    for mode in ("compile", "load", "failing"):
        done = subprocess.run([sys.executable, "-c", LEAN_SCRIPT, mode], cwd=root, capture_output=True, text=True,
                              env=env, timeout=600)
        assert done.returncode == 0, (mode, done.stderr[-2000:])
        assert done.stdout.strip() == "ok"


def test_the_kept_list_of_a_kernels_defined_names_is_what_parsing_its_bitcode_gives(tmp_path, monkeypatch):
    import numpy as np
    from llvmlite import binding as ll

    from testbed.camera.compositing import texture_reach

    texture_reach(np.zeros((3, 3), dtype=np.float32))
    monkeypatch.setitem(kernel_cache._state, "folder", str(tmp_path))  # where the list is kept
    library = texture_reach.overloads[texture_reach.signatures[0]].library
    bitcode = library._get_module_for_linking().as_bitcode()
    module = ll.parse_bitcode(bitcode)
    parsed = {v.name for vs in (module.functions, module.global_variables) for v in vs if not v.is_declaration}
    assert parsed and kernel_cache.defined_symbols(bitcode) == parsed  # parsed, and kept
    assert list((tmp_path / kernel_cache.SYMBOLS_FOLDER).glob("*.json"))
    monkeypatch.setattr(ll, "parse_bitcode", None)  # a second call must not parse
    assert kernel_cache.defined_symbols(bitcode) == parsed


@pytest.mark.parametrize("kept", ["[]", '{"bitcode": "other-1", "names": ["a"]}', "{\"names\": [\"a\"]",
                                  "WRONG_DIGEST_EMPTY"])
def test_a_kept_list_that_is_not_whole_or_names_other_bitcode_is_parsed_again(tmp_path, monkeypatch, kept):
    # a wrong list of names would hand out a null function address: it must never be believed
    import json

    import numpy as np
    from llvmlite import binding as ll

    from testbed.camera.compositing import texture_reach

    texture_reach(np.zeros((3, 3), dtype=np.float32))
    monkeypatch.setitem(kernel_cache._state, "folder", str(tmp_path))
    bitcode = texture_reach.overloads[texture_reach.signatures[0]].library._get_module_for_linking().as_bitcode()
    parsed = kernel_cache.defined_symbols(bitcode)
    (path,) = (tmp_path / kernel_cache.SYMBOLS_FOLDER).glob("*.json")
    if kept == "WRONG_DIGEST_EMPTY":
        kept = json.dumps({"bitcode": json.loads(path.read_text())["bitcode"], "names": []})
    path.write_text(kept)
    calls = []
    real_parse = ll.parse_bitcode
    monkeypatch.setattr(ll, "parse_bitcode", lambda code: calls.append(1) or real_parse(code))
    assert kernel_cache.defined_symbols(bitcode) == parsed
    assert calls == [1]
    assert json.loads(path.read_text())["names"] == sorted(parsed)  # written whole again


_LEAN_ENVIRONMENTS = r"""
import sys
import numpy as np
from testbed import kernel_cache
kernel_cache.use_source_keyed_cache()
from testbed.vision import track_update
ids = np.array([3, 1], np.int64)
centres = np.array([[1.0, 2.0], [3.0, 4.0]])
out = track_update.updated_tracks(ids, centres, np.zeros((2, 2)), ids, centres + 1.0, np.ones((2, 3)))
assert out[0].tolist() == [1, 3], out
if sys.argv[1] == "check":
    from numba.core import environment
    # a cached load: the argsort's environment without importing numba's array lowering
    assert "numba.np.arrayobj" not in sys.modules
    waiting = kernel_cache._deferred_globals.get("numba.np.arrayobj")
    assert waiting and all(g == {"__name__": "numba.np.arrayobj"} for g in waiting)
    # a compile imports it: the environments then hold the module's globals, as numba's own load gives
    track_update.updated_tracks(ids, centres.astype(np.float32), np.zeros((2, 2)), ids, centres, np.ones((2, 3)))
    import numba.np.arrayobj as arrayobj
    assert not kernel_cache._deferred_globals
    assert all(g["make_array"] is arrayobj.make_array and len(g) > 100 for g in waiting)
    assert any(e.globals is g for e in environment.Environment._memo.values() for g in waiting)
    # and what that compile saved names numba's own function, never the stand-in of a load
    from pathlib import Path
    saved = [p.read_bytes() for p in Path(kernel_cache._state["folder"]).rglob("track_update*.nbc")]
    assert saved and not any(b"_lean_rebuild_env" in b or b"kernel_cache" in b for b in saved)
print("ok")
"""


def test_cached_kernels_load_without_numbas_lowering_modules_and_get_their_globals_on_import(tmp_path):
    import subprocess
    import sys

    # a cache of its own: the check's float32 call must compile (a shared cache may hold it)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    for step in ("fill", "check"):  # the first compiles; the second loads from the cache
        done = subprocess.run([sys.executable, "-c", _LEAN_ENVIRONMENTS, step], env=env, capture_output=True,
                              text=True, timeout=300)
        assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-3000:]
