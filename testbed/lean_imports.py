"""Start-up without SciPy's linear algebra package, which numba imports without need.

When numba's NumPy support is first loaded (the first kernel a process calls or loads from the
cache), ``numba.np.arraymath`` checks that BLAS is there by importing
``scipy.linalg.cython_blas``, and that import runs all of ``scipy/linalg/__init__.py`` first:
about 0.4 s on the reference machine, a quarter of the start-up of ``testbed emulate``, for a
package no command of the testbed uses (no kernel calls ``np.dot`` or ``np.linalg``).

So :func:`install` puts a hook on the import system that, when ``numba.np.linalg`` (which holds
that check) is about to be imported, loads the compiled ``cython_blas`` extension by itself, from
SciPy's folder, under its full name: numba's check then finds it in ``sys.modules``; the BLAS
functions are the same (numba takes their addresses from the module's ``__pyx_capi__``, as it
would). Loading it costs about 40 ms. If ``scipy.linalg`` is imported later, the extension is
bound to it as its own attribute, as a normal import would have done. The hook does nothing if
``scipy.linalg`` is already imported, and any failure leaves the normal import to happen.

Three more optional packages numba imports at start-up are left out the same way, while the
numba module that tries them runs (each ``import`` then fails as if the package were not
installed, which numba handles; a later import of any of them by anyone else works as usual):

* ``yaml`` (about 15 ms), tried by ``numba.core.config`` to read a ``.numba_config.yaml`` in the
  current folder: skipped only when there is no such file;
* ``cffi`` with its C parser (about 25 ms), tried by ``numba.core.typing.cffi_utils`` so that
  kernels can call CFFI functions: no kernel of the testbed takes a CFFI object;
* ``scipy`` itself (15-20 ms: its ``__init__`` imports its test utilities, ``subprocess`` and
  ``sysconfig``), imported by ``numba``'s own ``__init__`` only to refuse a SciPy older than 1.0
  (the testbed's dependencies need a newer one); a BLAS check that needs it later imports it
  as usual. ``testbed emulate`` then never imports SciPy.
"""

from __future__ import annotations

import sys

BLAS = "scipy.linalg.cython_blas"
#: numba's module whose import checks for BLAS (numba.np.arraymath imports it first).
TRIGGER = "numba.np.linalg"


def preload_cython_blas() -> bool:
    """Load ``scipy.linalg.cython_blas`` without its package; True if it is in ``sys.modules`` after."""
    if BLAS in sys.modules:
        return True
    if "scipy.linalg" in sys.modules:
        return False  # the package is there already: nothing to save
    import importlib.machinery
    import importlib.util
    from pathlib import Path

    try:
        scipy = importlib.util.find_spec("scipy")
        folders = list(scipy.submodule_search_locations or []) if scipy is not None else []
        candidates = [Path(folder) / "linalg" / f"cython_blas{suffix}" for folder in folders
                      for suffix in importlib.machinery.EXTENSION_SUFFIXES]
        path = next((c for c in candidates if c.is_file()), None)
        if path is None:
            return False
        spec = importlib.util.spec_from_file_location(BLAS, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[BLAS] = module
        spec.loader.exec_module(module)
    except Exception:  # noqa: BLE001 - numba's own import then happens as ever
        sys.modules.pop(BLAS, None)
        return False
    return True


def spec_running_after(name: str, path, after):
    """The import system's own spec of module ``name``, whose loader calls ``after(module)`` once
    the module has run (for a meta-path hook that must act right after an import, whoever
    imports it)."""
    import importlib.machinery

    spec = importlib.machinery.PathFinder.find_spec(name, path)
    if spec is None or spec.loader is None:
        return spec
    original = spec.loader.exec_module

    def exec_module(module):
        original(module)
        after(module)

    spec.loader.exec_module = exec_module
    return spec


#: numba's modules that try an optional package the testbed does not need -> that package, and
#: when to leave it out (see the module docstring).
OPTIONAL = {"numba.core.config": "yaml", "numba.core.typing.cffi_utils": "cffi", "numba": "scipy"}


def _skip_optional(module_name: str) -> bool:
    if module_name == "numba.core.config":
        import os

        return not os.path.exists(".numba_config.yaml")
    return True


def spec_without(name: str, path, missing: str):
    """The import system's own spec of module ``name``, run while ``import missing`` fails (as if
    the package were not installed); afterwards ``missing`` imports as usual."""
    import importlib.machinery

    spec = importlib.machinery.PathFinder.find_spec(name, path)
    if spec is None or spec.loader is None:
        return spec
    original = spec.loader.exec_module

    def exec_module(module):
        blocker = None
        if missing not in sys.modules:
            # (only this thread's ``import missing`` fails: another thread importing it meanwhile
            # gets the package, and this one then finds it in sys.modules)
            blocker = _Missing(missing)
            sys.meta_path.insert(0, blocker)
        try:
            original(module)
        finally:
            if blocker is not None:
                try:
                    sys.meta_path.remove(blocker)
                except ValueError:
                    pass

    spec.loader.exec_module = exec_module
    return spec


class _Missing:
    """A meta-path finder for which package ``name`` is not installed, in the thread that made it."""

    def __init__(self, name: str):
        import _thread

        self.name = name
        self.thread = _thread.get_ident()

    def find_spec(self, fullname, path=None, target=None):
        import _thread

        if (fullname == self.name or fullname.startswith(self.name + ".")) and _thread.get_ident() == self.thread:
            raise ModuleNotFoundError(f"No module named {fullname!r}", name=fullname)
        return None


class _Hook:
    """A meta-path finder that acts on a few imports and otherwise finds nothing."""

    def find_spec(self, name, path=None, target=None):
        if name == TRIGGER:
            preload_cython_blas()
        elif name == "scipy.linalg" and BLAS in sys.modules:
            return self._binding_spec(name, path)
        elif name in OPTIONAL and OPTIONAL[name] not in sys.modules and _skip_optional(name):
            try:
                return spec_without(name, path, OPTIONAL[name])
            except Exception:  # noqa: BLE001 - the normal import then happens
                return None
        return None

    def _binding_spec(self, name, path):
        """The normal spec of ``scipy.linalg``, whose module gets the preloaded extension as its
        ``cython_blas`` attribute once it has run."""
        try:
            sys.meta_path.remove(self)  # its last job
        except ValueError:
            pass

        def bind(module):
            if BLAS in sys.modules and not hasattr(module, "cython_blas"):
                module.cython_blas = sys.modules[BLAS]

        return spec_running_after(name, path, bind)


_HOOK = _Hook()


def install() -> None:
    """Put the hook in place (once; before numba's NumPy support is loaded for it to matter)."""
    if "scipy.linalg" in sys.modules or any(isinstance(h, _Hook) for h in sys.meta_path):
        return
    sys.meta_path.insert(0, _HOOK)
