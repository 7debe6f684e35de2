"""The neighbour table of code reading is kept on disk and read back unchanged."""

import numpy as np

from testbed import kernel_cache
from testbed.vision import detector, markers
from testbed.vision import marker_measurement as mm


def _inputs():
    t = mm.tables()
    own = np.flatnonzero(t.kinds == detector.ROBOT) * markers.CODE_BITS
    return t.words(), np.ascontiguousarray(own, dtype=np.int64)


def test_stored_table_is_read_back_equal(tmp_path, monkeypatch):
    monkeypatch.setitem(kernel_cache._state, "folder", str(tmp_path))
    words, own = _inputs()
    want = mm._neighbour_table(words, own)
    first = mm.stored_neighbour_table(words, own)
    files = list((tmp_path / "tables").glob("neighbours-*.int64"))
    assert len(files) == 1
    second = mm.stored_neighbour_table(words, own)
    for got in (first, second):
        for a, b in zip(got, want):
            assert a.dtype == np.int64 and a.flags.c_contiguous and a.flags.writeable and a.flags.aligned
            assert np.array_equal(a, b)
    # other inputs are filed apart
    mm.stored_neighbour_table(words, own[:3])
    assert len(list((tmp_path / "tables").glob("neighbours-*.int64"))) == 2


def test_a_cut_file_is_not_used(tmp_path, monkeypatch):
    monkeypatch.setitem(kernel_cache._state, "folder", str(tmp_path))
    words, own = _inputs()
    mm.stored_neighbour_table(words, own)
    path = next((tmp_path / "tables").glob("neighbours-*.int64"))
    path.write_bytes(path.read_bytes()[:1000])
    masks, sizes = mm.stored_neighbour_table(words, own)
    want_masks, want_sizes = mm._neighbour_table(words, own)
    assert np.array_equal(masks, want_masks) and np.array_equal(sizes, want_sizes)
    assert path.stat().st_size == 16 * masks.size  # written again, whole


def test_without_a_cache_folder_it_is_computed(monkeypatch):
    monkeypatch.setitem(kernel_cache._state, "folder", None)
    words, own = _inputs()
    got = mm.stored_neighbour_table(words, own[:5])
    want = mm._neighbour_table(words, own[:5])
    assert all(np.array_equal(a, b) for a, b in zip(got, want))
