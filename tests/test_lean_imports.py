"""numba's NumPy support loads without SciPy's linear algebra package, and BLAS still works."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r'''
import sys
import testbed  # installs the hook
import numba
import numpy as np
from numba.np import arraymath
assert arraymath._HAVE_BLAS, "numba found no BLAS"
assert "scipy.linalg" not in sys.modules, "scipy.linalg was imported"
assert "scipy.linalg.cython_blas" in sys.modules

@numba.njit(cache=False)
def product(a, b):
    return np.dot(a, b)

a = np.arange(12.0).reshape(3, 4)
b = np.arange(8.0).reshape(4, 2) - 3.0
assert np.array_equal(product(a, b), a @ b)   # BLAS through the preloaded extension

import scipy.linalg  # a later import of the package binds the same extension and works
assert scipy.linalg.cython_blas is sys.modules["scipy.linalg.cython_blas"]
assert np.allclose(scipy.linalg.solve(np.eye(2) * 2.0, np.ones(2)), 0.5)
print("ok")
'''


def test_numba_loads_without_scipy_linalg_and_blas_still_works():
    done = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ok"


def test_nothing_is_preloaded_once_scipy_linalg_is_there():
    script = ("import scipy.linalg, sys; from testbed import lean_imports; "
              "assert lean_imports.preload_cython_blas() == ('scipy.linalg.cython_blas' in sys.modules); "
              "before = sys.modules['scipy.linalg.cython_blas']; import numba.np.arraymath; "
              "assert sys.modules['scipy.linalg.cython_blas'] is before; print('ok')")
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ok"


OPTIONAL_SCRIPT = r'''
import os, sys
import testbed  # installs the hook
import numba
import numpy as np
assert "scipy" not in sys.modules  # numba's version check of SciPy was left out (a compile's BLAS check imports it)

@numba.njit(cache=False)
def twice(a):
    return 2.0 * a

assert twice(np.ones(3)).sum() == 6.0
from numba.core import config
from numba.core.typing import cffi_utils
has_file = os.path.exists(".numba_config.yaml")
assert ("yaml" in sys.modules) == has_file and config._HAVE_YAML == has_file
assert "cffi" not in sys.modules and not cffi_utils.SUPPORTED
if has_file:
    assert int(config.OPT) == 1, config.OPT   # the file was read
import yaml, cffi, scipy.special  # later imports by anyone else work
assert yaml.safe_load("a: 1") == {"a": 1} and cffi.FFI() is not None and scipy.special.erf(0.0) == 0.0
print("ok")
'''


def test_numba_starts_without_yaml_and_cffi_unless_a_config_file_asks(tmp_path):
    for with_file in (False, True):
        folder = tmp_path / ("with" if with_file else "without")
        folder.mkdir()
        if with_file:
            (folder / ".numba_config.yaml").write_text("opt: '1'\n")
        done = subprocess.run([sys.executable, "-c", OPTIONAL_SCRIPT], cwd=folder, capture_output=True, text=True,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        assert done.stdout.strip() == "ok"


RACE = r'''
import sys, threading, time
import testbed  # installs the hook
errors = []

def other():
    # imports SciPy while the main thread's numba start leaves it out
    while "numba" not in sys.modules:
        time.sleep(0.0001)
    try:
        import scipy.special  # noqa: F401
    except Exception as e:  # noqa: BLE001
        errors.append(repr(e))

thread = threading.Thread(target=other)
thread.start()
import numba  # noqa: F401,E402
thread.join()
assert not errors, errors
assert "scipy.special" in sys.modules
print("ok")
'''


def test_scipy_left_out_of_numbas_start_only_in_the_importing_thread():
    done = subprocess.run([sys.executable, "-c", RACE], cwd=ROOT, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ok"
