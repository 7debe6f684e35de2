"""Where numba keeps the compiled kernels: a folder named after the kernels' sources.

numba's own cache checks the text of the file of each compiled function, but not of the kernels
it calls from other modules: after an update that changes only a called kernel, the caller would
load stale machine code; nor does it follow module constants that a kernel reads (numba freezes
globals at compile time), such as the marker radii of ``testbed.vision.markers``. And it files
kernels under a hash of their folder's absolute path, so a second checkout or a reinstall of the
same sources compiles everything again.

So the kernels of this package go to ``<base>/<digest>/<package folder>``: ``<base>`` is
``NUMBA_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/epuck-formation-testbed/numba``
(``~/.cache/...``); ``<digest>`` hashes the kernel modules (those that import numba) and every
package module they import at module level, transitively (the callees and constants a kernel can
freeze). An edit elsewhere (the command line, figures, reports) keeps the compiled kernels; any
checkout or reinstall of the same kernel sources loads them at once; a change to a kernel or to
what it reads compiles afresh (only the kernels a command calls, when it first calls them).
The folders of all but the four most recent other digests are removed.

The folder is chosen by a numba cache locator registered when numba's caching module is first
imported (a hook on the import system), so ``import testbed`` stays free of numba's import time.

Loading a kernel of this package from that folder skips numba's compiler set-up: before every
load numba refreshes its target context, and the first refresh imports and registers every
typing and lowering rule it has (NumPy, random numbers, typed containers, jitclass, ...): about
0.16 s, half the kernel loading of a run, spent on rules that only compiling needs; a cached
kernel is finished machine code that needs only numba's runtime (the allocator functions its
code calls). So such a load initialises the runtime alone (:func:`_lean_load_overload`); the
first kernel that must be compiled (a cache miss), or any load that fails this way, goes
through numba's own path, refresh included, as always. Such a load also rebuilds the
environments of numba's own functions in a kernel without importing numba's lowering modules
(see :func:`_lean_rebuild_env`), and takes the names a kernel defines from a small file instead
of parsing its LLVM bitcode (see :func:`_lean_unserialize`).
"""

from __future__ import annotations

import ast
import hashlib
import os
import sys
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent
PACKAGE = PACKAGE_ROOT.name
#: Cache folders of other kernel sources kept (about 10 MB each).
KEEP_OTHER_TREES = 4
#: Environment variable numba reads; when the user sets it, the digest folders go beneath it.
CACHE_ENV = "NUMBA_CACHE_DIR"

_state: dict = {"folder": None, "lean_unserialize": False}


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([root.name, *parts]) if parts else root.name


def _top_level_imports(tree: ast.Module, module: str, is_package: bool) -> tuple[set[str], bool]:
    """Package modules imported at module level (where a kernel's globals come from), and whether
    the module imports numba."""
    found, uses_numba = set(), False
    package = module if is_package else module.rpartition(".")[0]

    def visit(body):
        nonlocal uses_numba
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                continue
            if isinstance(node, ast.Import):
                for alias in node.names:
                    uses_numba |= alias.name.split(".")[0] == "numba"
                    found.add(alias.name)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                    uses_numba |= target.split(".")[0] == "numba"
                found.add(target)
                found.update(f"{target}.{alias.name}" for alias in node.names)  # submodules
            for field in ("body", "orelse", "finalbody", "handlers"):
                inner = getattr(node, field, None)
                if isinstance(inner, list):
                    visit(inner)

    visit(tree.body)
    return found, uses_numba


def kernel_modules(root: Path = PACKAGE_ROOT) -> dict[str, Path]:
    """The modules under ``root`` a compiled kernel can depend on: those importing numba and,
    transitively, the package modules they import at module level. {module name: path}."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        modules[_module_name(root, path)] = path
    imports, kernels = {}, []
    for name, path in modules.items():
        try:
            tree = ast.parse(path.read_bytes())
        except SyntaxError:  # hashed as a kernel module: its text decides
            imports[name], uses_numba = set(), True
        else:
            imports[name], uses_numba = _top_level_imports(tree, name, path.name == "__init__.py")
        if uses_numba:
            kernels.append(name)
    needed, todo = set(), list(kernels)
    while todo:
        name = todo.pop()
        if name in needed:
            continue
        needed.add(name)
        todo.extend(m for m in imports[name] if m in modules and m not in needed)
    return {name: modules[name] for name in sorted(needed)}


def kernel_sources_digest(root: Path = PACKAGE_ROOT, memo: Path | None = None) -> str:
    """Hash (16 hex digits) of the path and text of every module :func:`kernel_modules` names.

    Reading the imports of every module takes a fifth of a second, at every start; so the result
    is kept in ``memo`` (a small JSON file in the cache base), under a key made of every module's
    path, size and modification time, and read back while none of them changed."""
    import json

    stamp = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        info = path.stat()
        stamp.update(f"{path.relative_to(root).as_posix()}:{info.st_size}:{info.st_mtime_ns};".encode())
    key = stamp.hexdigest()
    if memo is not None:
        try:
            known = json.loads(memo.read_text())
            if known.get("key") == key and isinstance(known.get("digest"), str):
                return known["digest"]
        except (OSError, ValueError, AttributeError):
            pass
    digest = hashlib.sha1()
    for path in kernel_modules(root).values():
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    result = digest.hexdigest()[:16]
    if memo is not None:
        try:
            memo.parent.mkdir(parents=True, exist_ok=True)
            partial = memo.with_name(f"{memo.name}.{os.getpid()}")
            partial.write_text(json.dumps({"key": key, "digest": result, "root": str(root)}))
            partial.replace(memo)  # whole or not at all, with other processes starting at once
        except OSError:
            pass
    return result


def _memo_path(root: Path = PACKAGE_ROOT) -> Path:
    """Where the digest of the sources under ``root`` is remembered (one file per checkout)."""
    return cache_base() / f"digest-{hashlib.sha1(str(root).encode()).hexdigest()[:12]}.json"


def cache_base() -> Path:
    """Where the digest folders live: ``NUMBA_CACHE_DIR`` if set, else the user's cache folder."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "epuck-formation-testbed" / "numba"


def default_cache_dir(digest: str) -> Path:
    return cache_base() / digest


def use_source_keyed_cache() -> str | None:
    """File this package's kernels under ``cache_base()/<digest>``; returns that folder, or None
    when it cannot be made (numba then keeps its own default, next to the sources)."""
    try:
        folder = default_cache_dir(kernel_sources_digest(PACKAGE_ROOT, _memo_path()))
        fresh = not folder.is_dir()
        folder.mkdir(parents=True, exist_ok=True)
        if fresh and not os.environ.get(CACHE_ENV):  # never prune in a folder the user chose
            _remove_other_trees(folder)
    except OSError:
        return None
    # Only this package's kernels are filed there (by the locator); numba's own settings, and so
    # the cache of any other package, are left as the user has them, and processes started from
    # here (the parallel compilation) find the same folder by the same rule.
    _state["folder"] = str(folder)
    _install_locator()
    return str(folder)


def cache_is_empty(subpackage: str | None = None) -> bool:
    """True when no kernel of this package (or of ``subpackage``, e.g. "camera") has been
    compiled into the current folder yet (the first run on this machine, or after a change to
    the kernels): a run then compiles them as it goes."""
    folder = _state["folder"]
    if folder is None:
        return False
    where = Path(folder) / PACKAGE / subpackage if subpackage else Path(folder)
    try:
        return not where.is_dir() or not any(where.rglob("*.nbi"))
    except OSError:
        return False


# --- the numba cache locator --------------------------------------------------------------------

def _make_locator_class():
    from numba.core import caching

    class PackageCacheLocator(caching.UserProvidedCacheLocator):
        """Files a kernel of this package under the digest folder by its path inside the package,
        so any checkout of the same sources finds it (numba's own stamp, a hash of the file's
        text, still guards each file)."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            relative = Path(py_file).resolve().parent.relative_to(PACKAGE_ROOT)
            self._cache_path = os.path.join(_state["folder"], PACKAGE, *relative.parts)

        #: Folders found writable in this process: numba checks each kernel's by creating and
        #: deleting a temporary file in it, a hundred times at a start for a handful of folders.
        _writable: set = set()

        def ensure_cache_path(self):
            path = self.get_cache_path()
            if path not in self._writable:
                super().ensure_cache_path()
                self._writable.add(path)

        @classmethod
        def from_function(cls, py_func, py_file):
            if _state["folder"] is None:
                return None
            try:
                Path(py_file).resolve().relative_to(PACKAGE_ROOT)
            except (ValueError, OSError):
                return None
            locator = cls(py_func, py_file)
            try:
                locator.ensure_cache_path()
            except OSError:  # not writable: numba's other locators are tried
                return None
            return locator

    return PackageCacheLocator


def _register_locator(caching_module) -> None:
    impl = getattr(caching_module, "CacheImpl", None) or getattr(caching_module, "_CacheImpl", None)
    if impl is None or not isinstance(getattr(impl, "_locator_classes", None), list):
        return  # a numba without locator classes: its own cache folders are used
    if any(getattr(c, "__name__", "") == "PackageCacheLocator" for c in impl._locator_classes):
        return
    locator = _make_locator_class()
    impl._locator_classes.insert(0, locator)
    _install_lean_loading(caching_module, locator)


def _install_lean_loading(caching_module, locator_class) -> None:
    """Make ``Cache.load_overload`` load this package's kernels without the compiler set-up
    (see the module docstring); other packages' kernels load as numba loads them."""
    cache_class = getattr(caching_module, "Cache", None)
    original = getattr(cache_class, "load_overload", None)
    if original is None or getattr(original, "lean", False) or not hasattr(cache_class, "_load_overload"):
        return

    def load_overload(self, sig, target_context):
        if not isinstance(getattr(getattr(self, "_impl", None), "locator", None), locator_class):
            return original(self, sig, target_context)
        try:
            return _lean_load_overload(self, sig, target_context)
        except Exception:  # noqa: BLE001 - numba's own path: the full refresh, then the load again
            return original(self, sig, target_context)

    load_overload.lean = True
    cache_class.load_overload = load_overload


def _lean_load_overload(cache, sig, target_context):
    """numba's ``Cache.load_overload`` with only the runtime initialised in place of the target
    context's refresh (which numba repeats before each load and a compile does anyway), and the
    kernel's machine code made ready without reading its LLVM module (:func:`_lean_unserialize`)."""
    if not getattr(target_context, "_runtime_ready", False):
        from numba.core.runtime import rtsys

        rtsys.initialize(target_context)  # the allocator a kernel's code calls (idempotent)
        target_context._runtime_ready = True
    _install_lean_unserialize(target_context.codegen())
    previous, _state["lean_unserialize"] = _state["lean_unserialize"], True  # under numba's compiler lock
    environment, numbas_rebuild = _lean_environments()
    try:
        with cache._guard_against_spurious_io_errors():
            return cache._load_overload(sig, target_context)
    finally:
        _state["lean_unserialize"] = previous
        if environment is not None:
            environment._rebuild_env = numbas_rebuild
    return None  # the guard swallowed an I/O error: numba then compiles, as it would


# --- a cached kernel's machine code without its LLVM module ------------------------------------
#
# A cached kernel is its object code (machine code, linked by LLVM's JIT at load) and the bitcode
# of its LLVM module. numba parses that bitcode at every load for two things only: the names the
# library defines (a set its JIT engine checks before it hands out a function's address), and a
# module to link into another kernel that calls this one and must itself be compiled (a cache
# miss). Parsing it, and listing its symbols one foreign call at a time, is half the time of
# loading a kernel: about 0.1 s of a start-up that loads twenty. So a load of this package's
# kernels takes the names from a small file written beside the cache the first time that bitcode
# was parsed (named by two checksums of the bitcode and its length: the same bitcode, the same
# names), and parses the bitcode only when a compile asks for the module to link.

#: Folder, inside the cache folder, of the symbol lists (one JSON file per bitcode).
SYMBOLS_FOLDER = "defined-symbols-2"  # (the format's version: a new format never reads an old file)


def _install_lean_unserialize(codegen) -> None:
    """Give ``codegen`` (numba's CPU code generator) an ``unserialize_library`` that, during a
    lean load (:func:`_lean_load_overload`) of a library cached as object code, uses
    :func:`_lean_unserialize`; any other library, or a failure, goes numba's own way."""
    original = codegen.unserialize_library
    if getattr(original, "lean", False):
        return

    def unserialize_library(serialized):
        if _state.get("lean_unserialize"):
            try:
                return _lean_unserialize(codegen, serialized)
            except Exception:  # noqa: BLE001 - numba's own path: parse the bitcode, as ever
                pass
        return original(serialized)

    unserialize_library.lean = True
    codegen.unserialize_library = unserialize_library
    host_cpu_name = getattr(codegen, "_get_host_cpu_name", None)
    if host_cpu_name is not None:
        # Asked for the cache index key of every kernel loaded (a call into LLVM each time);
        # the host's processor does not change while the process runs.
        known = []

        def get_host_cpu_name():
            if not known:
                known.append(host_cpu_name())
            return known[0]

        codegen._get_host_cpu_name = get_host_cpu_name


def _bitcode_digest(bitcode: bytes) -> str:
    import hashlib

    # (a kernel's bitcode is 7-24 KB: its SHA-1 costs microseconds)
    return f"{hashlib.sha1(bitcode).hexdigest()}-{len(bitcode)}"


def _symbols_file(digest: str) -> Path | None:
    folder = _state["folder"]
    if folder is None:
        return None
    return Path(folder) / SYMBOLS_FOLDER / f"{digest}.json"


def _read_symbols(path: Path, digest: str) -> set[str] | None:
    """The names kept in ``path`` for the bitcode of ``digest``, or None unless the file is whole
    and names that bitcode: a wrong list would hand out a null function address (a crash), so
    anything else is parsed again."""
    import json

    try:
        kept = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(kept, dict) or kept.get("bitcode") != digest:
        return None
    names = kept.get("names")
    if not isinstance(names, list) or not names or not all(isinstance(name, str) and name for name in names):
        return None
    return set(names)


def defined_symbols(bitcode: bytes) -> set[str]:
    """The names of the functions and global variables that the LLVM module ``bitcode`` defines
    (what numba's ``JitEngine._load_defined_symbols`` collects), from the file of a previous
    parse if there is one; else by parsing it, and the file is written for the next time."""
    import json

    digest = _bitcode_digest(bitcode)
    path = _symbols_file(digest)
    if path is not None:
        names = _read_symbols(path, digest)
        if names is not None:
            return names
    from llvmlite import binding as ll

    module = ll.parse_bitcode(bitcode)
    names = {value.name for values in (module.functions, module.global_variables) for value in values
             if not value.is_declaration}
    if path is not None and names:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            partial = path.with_name(f"{path.name}.{os.getpid()}")
            partial.write_text(json.dumps({"bitcode": digest, "names": sorted(names)}))
            partial.replace(path)  # whole or not at all, with other processes loading at once
        except OSError:
            pass
    return names


def _lean_unserialize(codegen, serialized):
    """numba's ``CPUCodeLibrary._unserialize`` of a library cached as object code, with the
    library's defined names from :func:`defined_symbols` and its module for linking parsed only
    when a compile asks for it."""
    name, kind, data = serialized
    if kind != "object":
        raise ValueError(kind)  # numba's own path
    object_code, shared_bitcode = data
    names = defined_symbols(shared_bitcode)
    engine = codegen._engine
    if not isinstance(getattr(engine, "_defined_symbols", None), set):
        raise TypeError("numba's JIT engine keeps no set of defined symbols")
    library = codegen.create_library(name)
    if not hasattr(library, "_shared_module"):
        raise TypeError("numba's code library keeps no module for linking")
    library.enable_object_caching()
    library._set_compiled_object(object_code)
    library._finalize_final_module()
    engine._defined_symbols |= names
    linking_module = type(library)._get_module_for_linking

    def module_for_linking():
        if library._shared_module is None:
            from llvmlite import binding as ll

            library._shared_module = ll.parse_bitcode(shared_bitcode)
        return linking_module(library)

    library._get_module_for_linking = module_for_linking
    return library


# --- a cached kernel's environments without importing numba's lowering modules ---------------
#
# A cached library carries the "environments" of its functions: a module's globals and a list of
# constants, rebuilt at load by importing the module the function came from. For the functions
# numba itself supplies (array allocation, array maths, number conversions) that module is one of
# numba's lowering modules (numba.np.arrayobj, numba.np.arraymath, numba.np.npyimpl, ...), which
# register every implementation of their kind as they are imported: about a third of the time of
# loading a run's kernels, for globals that only object-mode code reads (nopython code reads the
# constants alone; pylowering is the one reader of an environment's globals). So, during a lean
# load, an environment of a numba module not imported yet gets a dictionary of its own (the
# module's name only) and the constants; the dictionary is filled with the module's globals if
# that module is imported later (a compile imports them all), so that nothing differs then.

#: numba module name -> the environments' globals waiting for that module's import.
_deferred_globals: dict[str, list] = {}


def _lean_environments():
    """Put :func:`_lean_rebuild_env` in the place of numba's ``_rebuild_env`` for one lean load;
    returns (numba's environment module, its own function) to put back after it, or (None, None).

    Only for the load: the unpickler finds the function by its module and name, while a kernel
    compiled and saved later must name numba's own (a cache file names what ``__reduce__`` finds
    at saving time)."""
    try:
        from numba.core import environment

        original = environment._rebuild_env
    except (ImportError, AttributeError):
        return None, None
    if original is _lean_rebuild_env:
        return None, None  # (a load inside a load: the outer one puts it back)
    _numba_rebuild[0] = original
    environment._rebuild_env = _lean_rebuild_env
    return environment, original


#: numba's own ``_rebuild_env`` while :func:`_lean_rebuild_env` stands in for it.
_numba_rebuild: list = [None]


def _lean_rebuild_env(modname, consts, env_name):
    """numba's ``_rebuild_env``, but for an environment of a numba module not imported yet: its
    globals are a dictionary of their own, filled when that module is imported."""
    from numba.core import environment

    if not (isinstance(modname, str) and modname.startswith("numba.") and modname not in sys.modules):
        own = _numba_rebuild[0]
        if own is None:  # (outside any lean load: numba's own, which is in its place then)
            own = environment._rebuild_env
            if own is _lean_rebuild_env:
                raise RuntimeError("numba's _rebuild_env is not known")
        return own(modname, consts, env_name)
    env = environment.lookup_environment(env_name)
    if env is not None:
        return env
    globals_ = {"__name__": modname}
    env = environment.Environment(globals_)
    env.consts[:] = consts
    env.env_name = env_name
    environment.Environment._memo[env_name] = env
    waiting = _deferred_globals.setdefault(modname, [])
    waiting.append(globals_)
    if len(waiting) == 1 and _ENVIRONMENT_HOOK not in sys.meta_path:
        sys.meta_path.insert(0, _ENVIRONMENT_HOOK)
    return env


# A kernel compiled and saved while it stands in (a compile during a load) names numba's own:
# the pickler names a function by these, and the unpickler finds whichever is in place then.
_lean_rebuild_env.__module__ = "numba.core.environment"
_lean_rebuild_env.__qualname__ = _lean_rebuild_env.__name__ = "_rebuild_env"


class _DeferredGlobalsHook:
    """Fills the environments' globals of a numba module once that module is imported."""

    def find_spec(self, name, path=None, target=None):
        if name not in _deferred_globals:
            return None
        from testbed.lean_imports import spec_running_after

        def fill(module):
            for globals_ in _deferred_globals.pop(name, []):
                globals_.update(module.__dict__)
            if not _deferred_globals:
                try:
                    sys.meta_path.remove(_ENVIRONMENT_HOOK)
                except ValueError:
                    pass

        return spec_running_after(name, path, fill)


_ENVIRONMENT_HOOK = _DeferredGlobalsHook()


class _CachingImportHook:
    """Registers the locator right after ``numba.core.caching`` is imported, whoever imports it."""

    target = "numba.core.caching"

    def find_spec(self, name, path=None, target=None):
        if name != self.target:
            return None
        from testbed.lean_imports import spec_running_after

        def register(module):
            _register_locator(module)
            try:
                sys.meta_path.remove(_HOOK)
            except ValueError:
                pass

        return spec_running_after(name, path, register)


_HOOK = _CachingImportHook()


def _install_locator() -> None:
    caching = sys.modules.get("numba.core.caching")
    if caching is not None:
        _register_locator(caching)
    elif _HOOK not in sys.meta_path:
        sys.meta_path.insert(0, _HOOK)


def _remove_other_trees(keep: Path, spare: int = KEEP_OTHER_TREES) -> None:
    """Delete the cache folders of earlier kernel sources beside ``keep``, but the ``spare`` most
    recently written (another checkout or version in use keeps its kernels). Best effort: a
    folder may be in use or not ours to delete."""
    import shutil

    others = [p for p in keep.parent.iterdir() if p != keep and p.is_dir() and len(p.name) == len(keep.name)]
    others.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    for other in others[spare:]:
        shutil.rmtree(other, ignore_errors=True)
