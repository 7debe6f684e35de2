"""Running a study's points on Dask distributed, and the task each worker runs.

:func:`run_point` is the task: it rebuilds the point's scenario from the base scenario (sent as
a plain dict, so a worker on another machine needs the package but not the scenario file),
applies the point's overrides and seed, runs :func:`testbed.loop.session.emulate`, and returns
the report's scalars, or the error if anything raised. It never raises itself, so a bad
parameter combination is a result, not a crash.

:func:`run_sweep` is the client: it starts a ``LocalCluster`` of worker processes (one thread
each; the emulation holds the GIL; forked from a fork server that has run the first point once,
:mod:`testbed.sweep.preload`) or connects to a scheduler, warms the numba kernel cache on
one worker per host whose cache lacks the kernels (a warm host is only asked), then keeps a bounded number of points in flight (twice the worker threads)
and takes results as they finish (``as_completed``), so the client's memory does not grow with
the number of points. A point that failed (an exception in the task, or a worker that died:
``KilledWorker``) is submitted once more; if it fails again its row records the error. Rows go
to the :class:`~testbed.sweep.table.ResultsTable` at once; on Ctrl-C the table is consolidated
and the cluster closed before the interruption propagates.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import logging
import os
import signal
import socket
import sys
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterator

from testbed.errors import ConfigurationError
from testbed.sweep.progress import SweepProgress
from testbed.sweep.study import Study, base_scenarios
from testbed.sweep.table import ResultsTable, flatten_report

#: How long a worker's thread holds the GIL before others may take it (Python's default: 5 ms).
GIL_SWITCH_INTERVAL_S = 0.05
#: Emulated length of the warm-up run that loads (or compiles once) the numba kernels.
WARM_UP_DURATION_S = 0.3


@functools.lru_cache(maxsize=1)
def code_version() -> dict:
    """Package version and hash of the package's sources (the kernel cache's key). The hash is
    read back from the kernel cache's memo while no module changed (hashing the sources again
    takes about 0.3 s, which every worker paid on its first point, after its timing)."""
    from testbed import __version__
    from testbed.kernel_cache import PACKAGE_ROOT, _memo_path, kernel_sources_digest

    try:
        memo = _memo_path()
    except (OSError, RuntimeError):  # no home folder to keep it in: hash the sources
        memo = None
    return {"version": __version__, "source_hash": kernel_sources_digest(PACKAGE_ROOT, memo)}


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def run_point(task: dict) -> dict:
    """Run one point (on a worker); returns ``status``, ``report`` or ``error``, and where and how
    long it ran (``point_cpu_s``: processor time of the worker process meanwhile, all its
    threads). ``task``: base (scenario dict), source, overrides, seed, vision, robots, folder,
    figures, and ``render_thread`` (default False)."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    # The worker's own threads (event loop, heartbeats) wait for the point's thread to give up the
    # GIL; every 50 ms is often enough for them and spares the point most hand-offs.
    sys.setswitchinterval(max(sys.getswitchinterval(), GIL_SWITCH_INTERVAL_S))
    out = {"status": "ok", "report": {}, "error": ""}
    try:
        from testbed.loop.scenario import scenario_from_dict
        from testbed.loop.session import emulate

        scenario = scenario_from_dict(task["base"], source=task.get("source", "")).with_overrides(
            {**task["overrides"], "seed": task["seed"]})
        # Frames rendered on the point's own thread: the other cores are busy with other points,
        # and a render thread per worker would only add hand-offs (same results either way).
        result = emulate(scenario, task.get("folder"), vision=task["vision"], robots=task["robots"],
                         figures=bool(task.get("figures")) and task.get("folder") is not None,
                         render_thread=bool(task.get("render_thread", False)))
        out["report"] = flatten_report(result.report)
    except Exception as error:  # every failure is a result: the sweep goes on
        out["status"] = "error"
        out["error"] = f"{type(error).__name__}: {error}"
        out["traceback"] = "".join(traceback.format_exception(error)[-3:])[-2000:]
    out.update(point_wall_s=time.perf_counter() - t0, point_cpu_s=time.process_time() - cpu0,
               worker=_worker_name(), **code_version(),
               finished_at=datetime.now(timezone.utc).isoformat(timespec="seconds"))
    return out


def point_identity(base: dict, overrides: dict, seed: int, study: Study) -> str:
    """A point's id (16 hex digits): a hash of the scenario it runs (the base with the overrides
    written in, so an override equal to the base's value names the same point), its seed, and
    the vision and robot stages. Unvalidated: a bad combination still gets an id (and a row)."""
    import copy

    data = copy.deepcopy(base)
    for dotted, value in overrides.items():
        target = data
        *parents, last = dotted.split(".")
        for part in parents:
            target = target.setdefault(part, {}) if isinstance(target, dict) else {}
        target[last] = value
    data["seed"] = seed
    text = json.dumps({"scenario": data, "vision": study.vision, "robots": study.robots, "figures": study.figures},
                      sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _cell(value):
    """A parameter as a table cell: scalars as they are, anything else as JSON text."""
    return value if value is None or isinstance(value, (bool, int, float, str)) else json.dumps(value)


def make_row(task: dict, result: dict, attempts: int, axis_keys: list[str]) -> dict:
    """A table row: meta, parameters, every report scalar, wall time, worker, version."""
    row = {"point_id": task["point_id"], "status": result["status"], "error": result.get("error", ""),
           "attempts": attempts, "study": task["study"], "scenario": task["scenario"], "seed": task["seed"],
           "vision": task["vision"]}
    for key in axis_keys:
        if key != "scenario":
            row[key] = _cell(task["overrides"].get(key))
    for key, value in result.get("report", {}).items():
        if key in row:
            if row[key] == value:
                continue
            key = f"report.{key}"
        row[key] = value
    for key in ("point_wall_s", "point_cpu_s", "worker", "version", "source_hash", "finished_at"):
        row[key] = result.get(key)
    return row


def default_workers() -> int:
    """One worker process per core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def tasks_of(study: Study, folder: Path, bases: dict, skip: set[str], only: set[str] | None = None) -> Iterator[dict]:
    """The study's points as tasks, lazily, leaving out the ids in ``skip`` (or keeping only
    those in ``only``)."""
    for point in study.axes.points(study.scenario):
        point_id = point_identity(bases[point.scenario], point.overrides, point.seed, study)
        if point_id in skip or (only is not None and point_id not in only):
            continue
        yield {"point_id": point_id, "study": study.name, "scenario": point.scenario, "base": bases[point.scenario],
               "source": study.scenario_path(point.scenario), "overrides": point.overrides, "seed": point.seed,
               "vision": study.vision, "robots": study.robots, "figures": study.figures,
               "folder": str(folder / "runs" / point_id) if study.figures else None}


@dataclass
class SweepOutcome:
    folder: Path
    total: int
    skipped: int
    done: int
    failed: int
    wall_s: float
    interrupted: bool = False
    startup_s: float = 0.0  # cluster start and kernel warm-up
    worker_s: float = 0.0   # sum of the points' wall times on the workers


def _bokeh_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


#: What a point imports (the emulation's parts and their libraries): the local cluster's fork
#: server imports them once, and each worker starts with them instead of importing them again.
POINT_MODULES = ("numpy", "scipy", "cv2", "numba", "serial", "distributed", "testbed.sweep.execute",
                 "testbed.loop.session", "testbed.loop.build", "testbed.loop.rendered", "testbed.loop.fleet",
                 "testbed.loop.runner", "testbed.loop.report", "testbed.robots.emulation",
                 "testbed.vision.localiser", "testbed.camera.synthetic", "testbed.control.controller")


def _worker_start_method() -> str:
    """How the local cluster starts its workers: from a fork server that has imported
    :data:`POINT_MODULES` (Linux, macOS), instead of fresh interpreters that import them each
    (about 0.4 s of processor time per worker, and as much again for its nanny, all at the
    sweep's start). A method the user configured (``distributed.worker.multiprocessing-method``)
    is kept. Read before ``distributed`` is imported (its defaults are not registered yet, so an
    unset key reads as its default, ``spawn``)."""
    import multiprocessing

    import dask

    configured = dask.config.get("distributed.worker.multiprocessing-method", default="spawn")
    if configured != "spawn" or "forkserver" not in multiprocessing.get_all_start_methods():
        return configured
    return "forkserver"


def _pre_spawn_environ() -> dict[str, str]:
    """The environment a worker process must start with (``distributed.nanny.pre-spawn-environ``:
    the thread limits of NumPy's BLAS and OpenMP, read when they load), without
    ``MALLOC_TRIM_THRESHOLD_``: that one turns off glibc's adaptive mmap threshold, so every
    frame-sized array would be mapped and unmapped afresh (page faults each frame); with
    ``PYTHONHASHSEED`` as the nanny sets it.

    Distributed's defaults are read from its configuration file, so this works before
    ``distributed`` is imported (it registers them on import); what the user configured wins,
    as it does there."""
    import importlib.util

    import dask

    key = "distributed.nanny.pre-spawn-environ"
    defaults: dict = {}
    spec = importlib.util.find_spec("distributed")
    if spec is not None and spec.origin:
        import yaml

        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # the compiled parser: 20 ms less
        try:
            with open(Path(spec.origin).parent / "distributed.yaml") as handle:
                defaults = yaml.load(handle, Loader=loader)["distributed"]["nanny"]["pre-spawn-environ"] or {}
        except (OSError, KeyError, TypeError, yaml.YAMLError):
            defaults = {}
    merged = {**defaults, **(dask.config.get(key, default=None) or {})}
    # As distributed's nanny builds it (nanny._get_env_variables): a value of None unsets the
    # entry, and a variable of this process's environment wins over the configuration.
    environ = {k: os.environ.get(k, str(v)) for k, v in merged.items()
               if v is not None and k != "MALLOC_TRIM_THRESHOLD_"}
    # Python's hash seed is read when the interpreter starts: the nanny fixes it (6640 when unset
    # or 0, so every worker hashes alike) but its setting no longer reaches a worker forked from
    # a fork server that is already running, so the fork server starts with it.
    if environ.get("PYTHONHASHSEED") in (None, "0"):
        environ["PYTHONHASHSEED"] = "6640"
    return environ


#: The module the fork server imports before it forks a worker (:mod:`testbed.sweep.preload`;
#: never imported by the client: its import runs the preload).
PRELOAD_MODULE = "testbed.sweep.preload"
#: Environment variable naming the pickled warm-up task the fork server runs (set only for its start).
PRELOAD_TASK_ENV = "TESTBED_SWEEP_PRELOAD_TASK"


def start_fork_server(environ: dict[str, str], warm_task: dict | None = None) -> bool:
    """Start the fork server the local cluster's workers are forked from, now (before
    ``distributed`` is imported and the scheduler and its dashboard start, about 1 s that the
    fork server's imports and warm-up then overlap). It starts with ``environ`` (the workers'
    pre-spawn environment: a worker forked from it takes the fork server's environment, and its
    NumPy's BLAS as the fork server loaded it; what the nanny sets in its own environment just
    before the fork never reaches the worker) and imports :mod:`testbed.sweep.preload`, which runs ``warm_task`` (a task
    of :func:`run_point`) once if given. Returns False when a fork server was already running
    in this process (it is kept as it is: an earlier cluster's)."""
    import multiprocessing
    import tempfile
    from multiprocessing import forkserver

    server = forkserver._forkserver
    pid = getattr(server, "_forkserver_pid", None)
    if pid is not None and _forget_dead_fork_server(server, pid):
        pid = None
    if pid is not None:
        return False  # (the one this module starts is stopped with its cluster: someone else's)
    multiprocessing.get_context("forkserver").set_forkserver_preload([PRELOAD_MODULE])
    extra = dict(environ)
    path = None
    if warm_task is not None:
        import pickle

        handle, path = tempfile.mkstemp(prefix="testbed-sweep-preload-", suffix=".pickle")
        with os.fdopen(handle, "wb") as out:
            pickle.dump(warm_task, out)
        extra[PRELOAD_TASK_ENV] = path
    saved = {k: os.environ.get(k) for k in extra}
    try:
        os.environ.update(extra)
        forkserver.ensure_running()  # the new process takes this environment; it is put back below
    except BaseException:  # (Ctrl-C included) no fork server to read the file
        if path is not None:
            os.unlink(path)
        raise
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    # The fork server removes the file as it reads it, once it has imported the point's modules
    # (about a second from now); if it never gets there, stop_fork_server removes it.
    _started_fork_server.append((getattr(forkserver._forkserver, "_forkserver_pid", None), path))
    return True


_started_fork_server: list[tuple] = []


def _forget_dead_fork_server(server, pid: int, killed: bool = False) -> bool:
    """True (and ``server``'s record of it cleared, as ``ensure_running`` would) when the fork
    server ``pid`` is no longer running: it died during a sweep, or was killed (``killed``: it is
    waited for) and not reaped."""
    try:
        done, _ = os.waitpid(pid, 0 if killed else os.WNOHANG)
    except ChildProcessError:  # reaped already
        done = pid
    except OSError:
        return False
    if not done:
        return False
    try:
        if getattr(server, "_forkserver_alive_fd", None) is not None:
            os.close(server._forkserver_alive_fd)
    except OSError:
        pass
    address = getattr(server, "_forkserver_address", None)
    if address:
        try:
            os.unlink(address)
        except (OSError, TypeError):
            pass
    server._forkserver_alive_fd = server._forkserver_address = server._forkserver_pid = None
    return True


def stop_fork_server() -> None:
    """Stop the fork server :func:`start_fork_server` started (its cluster is closed), so that
    the next local cluster of this process gets one that has run its own first point, and
    remove its warm-up task's file."""
    from multiprocessing import forkserver

    while _started_fork_server:
        pid, path = _started_fork_server.pop()
        if path is not None:
            try:
                os.unlink(path)
            except OSError:
                pass
        server = forkserver._forkserver
        if pid is not None and getattr(server, "_forkserver_pid", None) == pid:
            try:
                # It holds nothing to save (its workers are gone with the cluster), and its
                # interpreter's orderly exit (numba, LLVM, the point's modules) takes 0.3-0.8 s
                # that the sweep would wait for: it is killed, then reaped and forgotten.
                os.kill(pid, signal.SIGKILL)
                server._stop()  # closes its "alive" pipe, reaps it, removes its socket
            except (AttributeError, OSError):  # another Python's internals: it exits with this process
                pass
            if getattr(server, "_forkserver_pid", None) == pid:  # _stop failed part-way: not to be reused
                _forget_dead_fork_server(server, pid, killed=True)


def warm_up_task(task: dict) -> dict:
    """``task`` cut to the warm-up's length, without folder or figures, frames rendered inline."""
    return {**task, "overrides": {**task["overrides"], "duration": WARM_UP_DURATION_S}, "folder": None,
            "figures": False, "render_thread": False}


def worker_start_state() -> dict:
    """What this process holds before it runs a point (run on a worker: what it started with):
    ``blas_threads`` (the thread count of NumPy's OpenBLAS, None if it cannot be asked),
    ``preload`` (:data:`testbed.sweep.preload.warm_status`, None if not imported), ``kernels``
    (numba kernels of this package loaded or compiled in this process) and ``static_images``
    (entries of the renderer's seed-free memo)."""
    import sys

    preload = sys.modules.get(PRELOAD_MODULE)
    kernels = 0
    dispatcher_type = getattr(sys.modules.get("numba.core.registry"), "CPUDispatcher", None)
    if dispatcher_type is not None:
        for name, module in list(sys.modules.items()):
            if name.startswith("testbed.") and module is not None:
                kernels += sum(1 for value in list(vars(module).values())
                               if isinstance(value, dispatcher_type) and value.overloads)
    memo = getattr(sys.modules.get("testbed.camera.static_cache"), "_memo", {})
    return {"blas_threads": blas_threads(), "preload": None if preload is None else preload.warm_status,
            "kernels": kernels, "static_images": len(memo), "pid": os.getpid()}


def blas_threads() -> int | None:
    """Threads NumPy's OpenBLAS runs with in this process (None when it cannot be asked)."""
    import ctypes
    import glob

    import numpy

    root = Path(numpy.__file__).resolve().parent
    names = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads", "openblas_get_num_threads64_",
             "openblas_get_num_threads")
    for path in sorted(glob.glob(str(root.parent / "numpy.libs" / "*openblas*"))) + \
            sorted(glob.glob(str(root / ".dylibs" / "*openblas*"))):
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for name in names:
            function = getattr(library, name, None)
            if function is not None:
                function.restype = ctypes.c_int
                return int(function())
    return None


@contextmanager
def dask_client(workers: int | None, scheduler: str | None, say: Callable[[str], None],
                warm_task: dict | None = None):
    """A Client on a new LocalCluster (closed at the end) or on the scheduler at ``scheduler``.
    A local cluster's workers are forked from a fork server started first
    (:func:`start_fork_server`), which runs ``warm_task`` (see :func:`warm_up_task`) once before
    the first fork when given."""
    try:
        import dask
    except ImportError:
        dask = None
    start_method = None
    if dask is not None and not scheduler:
        start_method = _worker_start_method()
        if start_method == "forkserver":
            start_fork_server(_pre_spawn_environ(), warm_task)
    # Everything after the fork server's start is in this try: an interruption (Ctrl-C, or
    # SIGTERM raised as RunTerminated) during the imports or the cluster's start still stops it.
    try:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ConfigurationError("testbed sweep needs Dask: pip install -e '.[sweep]' "
                                     "(dask[distributed] and pyarrow)") from None
        if scheduler:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as error:
                raise ConfigurationError(f"--scheduler {scheduler}: no Dask scheduler answers there ({error}); "
                                         "start one with 'dask scheduler' and workers with "
                                         "'dask worker ADDRESS'") from None
            say(f"scheduler {scheduler}: {len(client.scheduler_info()['workers'])} workers; "
                f"dashboard {client.dashboard_link}")
            try:
                yield client
            finally:
                client.close()
            return
        n = workers or default_workers()
        # A task that kills its worker is reported at once (KilledWorker) and retried by the client
        # once, instead of the scheduler handing it to worker after worker. The workers' statistical
        # profiler would take the GIL from the emulation every 10 ms; the dashboard does without it.
        environ = _pre_spawn_environ()
        # The workers' periodic callbacks (event-loop tick, system and memory monitors) each take
        # the GIL from the point being emulated; on a loaded machine every hand-off waits for a
        # time slice.
        with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                              "distributed.worker.profile.enabled": False,
                              "distributed.admin.system-monitor.gil.enabled": False,
                              "distributed.admin.tick.interval": "500ms",
                              "distributed.admin.system-monitor.interval": "2s",
                              "distributed.worker.memory.monitor-interval": "1s",
                              "distributed.nanny.pre-spawn-environ": environ,
                              "distributed.worker.multiprocessing-method": start_method}):
            def start() -> "LocalCluster":
                return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                    dashboard_address="127.0.0.1:0" if _bokeh_available() else None,
                                    silence_logs=logging.ERROR)

            try:
                cluster = start()
            except Exception:
                if warm_task is None or start_method != "forkserver" or not _started_fork_server:
                    raise
                # The warm-up point took the fork server down (or held it past the nannies'
                # patience): the workers are forked from a fork server without it instead, and
                # the point fails on a worker like any other.
                stop_fork_server()
                start_fork_server(environ, None)
                cluster = start()
            client = Client(cluster)
            try:
                dash = client.dashboard_link if _bokeh_available() else "none (pip install bokeh for one)"
                say(f"local cluster: {n} worker processes; dashboard {dash}")
                yield client
            finally:
                client.close()
                cluster.close()
    finally:
        stop_fork_server()


#: The controller laws the package ships (any other ``controller.law`` names a user's file or module).
BUILT_IN_LAWS = ("fixed-time", "baseline")


def names_user_code(task: dict) -> bool:
    """True when the point runs anything of the user's: a controller law other than the built-in
    ones (``path/file.py:name`` or ``package.module:name``), or a scenario file that is not one
    the package ships. Such a point may end or hang its process."""
    base = task.get("base") or {}
    law = task.get("overrides", {}).get("controller.law", (base.get("controller") or {}).get("law", "fixed-time"))
    if law not in BUILT_IN_LAWS:
        return True
    source = str(task.get("source") or "")
    if not source:
        return False
    from importlib import resources

    from testbed.loop.scenario import resolve_scenario_path

    try:
        path = resolve_scenario_path(source).resolve()
    except Exception:  # noqa: BLE001 - a scenario that cannot be found is not the package's
        return True
    shipped = Path(str(resources.files("testbed.scenarios"))).resolve()
    return shipped not in path.parents


def kernel_parts(task: dict) -> tuple[str, ...]:
    """The subpackages whose numba kernels a point needs (as :mod:`testbed.warmup` names them):
    the controller's always, the renderer's and the localiser's with rendered vision."""
    vision = task.get("vision", "auto")
    if vision == "auto":
        vision = (task.get("base") or {}).get("vision", {}).get("mode", "localiser")
    return ("loop",) if vision == "ideal" else ("loop", "camera", "vision")


def kernels_cached(parts: tuple[str, ...]) -> bool:
    """True when this machine's kernel cache holds compiled kernels of every subpackage in
    ``parts`` (run on a worker: its host's cache); False when there is no kernel cache folder
    (numba's own cache, next to the sources, cannot be told warm: the kernels may all need
    compiling)."""
    from testbed import kernel_cache

    if kernel_cache._state["folder"] is None:
        return False
    return not any(kernel_cache.cache_is_empty(part) for part in parts)


def warm_up(client, task: dict) -> int:
    """Run one short point on one worker per host whose kernel cache lacks the point's kernels,
    before the others start, so the numba kernels are compiled once per machine into the shared,
    source-keyed cache rather than by every worker at once (testbed.kernel_cache). A host whose
    cache is already warm is only asked (a few milliseconds), not made to run a point. Returns the
    number of hosts warmed up."""
    short = warm_up_task(task)
    hosts = {}
    for address, info in client.scheduler_info()["workers"].items():
        hosts.setdefault(info.get("host", address), address)
    parts = kernel_parts(task)
    checks = [client.submit(kernels_cached, parts, workers=[a], allow_other_workers=True, pure=False,
                            key=f"sweep-cache-check-{i}") for i, a in enumerate(hosts.values())]
    cold = []
    for address, check in zip(hosts.values(), checks):
        try:
            warm = bool(check.result())
        except Exception:  # noqa: BLE001 - a worker that cannot tell is warmed up
            warm = False
        if not warm:
            cold.append(address)
    futures = [client.submit(run_point, short, workers=[a], allow_other_workers=True, pure=False,
                             key=f"sweep-warm-up-{i}") for i, a in enumerate(cold)]
    client.gather(futures, errors="skip")
    return len(cold)


def run_sweep(studies: Study | list[Study], folder: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, retries: int = 1, in_flight_per_thread: int = 2, progress: bool = True,
              on_row: Callable[[dict], None] | None = None, say: Callable[[str], None] = print,
              flush_s: float = 5.0) -> SweepOutcome:
    """Run the points of one study (or of several, one after another on the same cluster, into
    one table; the studies with the longest emulated runs first) not yet in the table of
    ``folder``; ``workers=0`` runs them one after another in this process (no Dask), for
    comparison and debugging.

    ``on_row(row)`` is called with each row as it is written (a KeyboardInterrupt raised there is
    handled like Ctrl-C)."""
    studies = [studies] if isinstance(studies, Study) else list(studies)
    folder = Path(folder)
    bases = [base_scenarios(study) for study in studies]
    version = code_version()
    table = ResultsTable(folder, flush_s=flush_s)
    described = studies[0].to_dict() if len(studies) == 1 else {"studies": [s.to_dict() for s in studies]}
    (folder / "sweep.json").write_text(json.dumps({**described, **version}, indent=1, default=str) + "\n")
    skip = table.done(version["source_hash"])
    # The studies with the longest runs go first: the last points then are short ones, and a
    # worker that has no point left waits for the others less at the sweep's end.
    # (The summary lists the studies in the order given, whatever order they ran in.)
    longest_first = sorted(zip(studies, bases), key=lambda pair: -emulated_length(pair[1], pair[0]))
    tasks = itertools.chain.from_iterable(tasks_of(s, folder, b, skip) for s, b in longest_first)
    total = sum(len(s.axes) for s in studies)
    skipped = sum(1 for s, b in zip(studies, bases) for _ in tasks_of(s, folder, b, set(), only=skip)) if skip else 0
    bar = SweepProgress(total, skipped, enabled=progress)
    counts = {"done": 0, "failed": 0, "worker_s": 0.0}
    axis_keys = list(dict.fromkeys(k for s in studies for k in s.axes.keys))
    t0 = time.perf_counter()
    started = [t0]

    def record(task: dict, result: dict, attempts: int) -> None:
        row = make_row(task, result, attempts, axis_keys)
        table.add(row)
        counts["done" if result["status"] == "ok" else "failed"] += 1
        counts["worker_s"] += result.get("point_wall_s") or 0.0
        if on_row is not None:
            on_row(row)

    interrupted = False
    try:
        if workers == 0:
            for task in tasks:
                bar.update(running=1)
                errors = []
                for attempt in range(1, retries + 2):
                    result = run_point(task)
                    if result["status"] == "ok":
                        break
                    errors.append(result["error"])
                if len(errors) > 1:
                    result["error"] = _all_errors(errors)
                record(task, result, attempt)
                bar.update(done=counts["done"], failed=counts["failed"], running=0)
        else:
            first = next(tasks, None)
            # The local cluster's fork server runs the first point once, shortened, before it forks
            # the workers, when this machine's kernel cache holds that point's kernels (see
            # testbed.sweep.preload); with a cold cache the warm-up below compiles them on a worker.
            # Only a point made of the package's own parts is run there: a user's law (a file or
            # a module) that ends its process or hangs would take the fork server down with it.
            warm = warm_up_task(first) if (first is not None and not names_user_code(first)
                                           and kernels_cached(kernel_parts(first))) else None
            with dask_client(workers, scheduler, say, warm_task=warm) as client:
                if first is not None:
                    warm_up(client, first)
                    started[0] = time.perf_counter()
                    _stream(client, first, tasks, record, bar, counts, retries, in_flight_per_thread)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        table.consolidate()
        bar.update(done=counts["done"], failed=counts["failed"], running=0)
        bar.close()
        outcome = SweepOutcome(folder, total, skipped, counts["done"], counts["failed"],
                               time.perf_counter() - t0, interrupted, started[0] - t0, counts["worker_s"])
        if interrupted:
            say(f"interrupted: {counts['done'] + counts['failed']} points of this run kept in {folder}; "
                "run the same command again to go on")
    return outcome


def emulated_length(bases: dict, study: Study | None = None) -> float:
    """The longest emulated duration (s) of a study's points: of its base scenarios
    (``{name: dict}``, as :func:`~testbed.sweep.study.base_scenarios` gives them; 0 where a
    scenario names none), or, when ``duration`` is one of the ``study``'s axes, of that axis's
    values (a grid's largest, a random axis's upper end)."""
    def seconds(value) -> float:
        try:
            return float(value)
        except (TypeError, ValueError):
            return 0.0

    if study is not None:
        for axis in study.axes.grid:
            if axis.key == "duration":
                return max((seconds(v) for v in axis.values), default=0.0)
        for axis in study.axes.random:
            if axis.key == "duration":
                return seconds(axis.high)
    return max((seconds(base.get("duration", 0.0)) for base in bases.values()), default=0.0)


def _all_errors(errors) -> str:
    """One error text for the attempts of a point: the error once if they agree, else each."""
    if len(set(errors)) == 1:
        return errors[0]
    return "; ".join(f"attempt {i}: {e}" for i, e in enumerate(errors, start=1))


def _stream(client, first: dict, tasks: Iterator[dict], record, bar: SweepProgress, counts: dict, retries: int,
            per_thread: int) -> None:
    """The sweep's points through :func:`completed`, each recorded as it finishes."""
    in_flight = [0]
    for task, result, attempts in completed(client, run_point, itertools.chain([first], tasks), retries=retries,
                                            per_thread=per_thread, key=lambda t: t["point_id"], in_flight=in_flight):
        record(task, result, attempts)
        bar.update(done=counts["done"], failed=counts["failed"], running=in_flight[0])


def completed(client, fn: Callable, items, *, retries: int = 1, per_thread: int = 2, key=None,
              in_flight: list | None = None) -> Iterator[tuple]:
    """``fn(item)`` for every item on the cluster, as they finish: yields ``(item, result,
    attempts)``. At most ``per_thread`` tasks per worker thread are in flight (the thread count
    is read again as results come, so a cluster that grows gets more). A task that raised or
    whose worker died, or whose result is a dict with ``status`` other than ``ok``, is submitted
    again up to ``retries`` times; then its result is ``{"status": "error", "error": ...}`` (for
    a dict result: that dict, its ``error`` naming each attempt's when they differ).
    ``in_flight[0]`` is kept at the number of tasks in flight."""
    from dask.distributed import as_completed

    items = iter(items)
    pending: dict = {}
    queue = as_completed([], with_results=False)
    counter = itertools.count()

    def submit(item, attempt: int, errors: tuple = ()) -> None:
        name = key(item) if key is not None else next(counter)
        future = client.submit(fn, item, pure=False, key=f"sweep-{getattr(fn, '__name__', 'task')}-{name}-{attempt}")
        pending[future] = (item, attempt, errors)
        queue.add(future)

    def fill() -> None:
        cap = max(2, per_thread * sum(client.nthreads().values()))
        while len(pending) < cap:
            item = next(items, None)
            if item is None:
                return
            submit(item, 1)

    fill()
    try:
        for future in queue:
            item, attempt, errors = pending.pop(future)
            try:
                result = future.result()
            except Exception as error:  # the task raised, its worker died (KilledWorker), or it was lost
                result = {"status": "error", "report": {}, "error": f"{type(error).__name__}: {error}",
                          "worker": "", "point_wall_s": None, **code_version(),
                          "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
            future.release()
            failed = isinstance(result, dict) and result.get("status", "ok") != "ok"
            if failed and attempt <= retries:
                submit(item, attempt + 1, (*errors, result.get("error", "")))
            else:
                if failed and errors:
                    result["error"] = _all_errors((*errors, result.get("error", "")))
                if in_flight is not None:
                    in_flight[0] = len(pending)
                yield item, result, attempt
                fill()
            if in_flight is not None:
                in_flight[0] = len(pending)
    finally:
        if pending:
            client.cancel(list(pending))


@contextmanager
def cluster_map(fn: Callable, items, *, workers: int | None = None, scheduler: str | None = None, retries: int = 1,
                say: Callable[[str], None] = print):
    """:func:`completed` on a cluster started (or joined) for the purpose:
    ``with cluster_map(fn, items, workers=2) as results: for item, result, attempts in results: ...``.
    ``workers=0`` maps in this process (no Dask), with the same retries."""
    if workers == 0:
        def serial():
            for item in items:
                errors = []
                for attempt in range(1, retries + 2):
                    try:
                        result = fn(item)
                    except Exception as error:
                        result = {"status": "error", "error": f"{type(error).__name__}: {error}"}
                    if not (isinstance(result, dict) and result.get("status", "ok") != "ok"):
                        break
                    errors.append(result.get("error", ""))
                if len(errors) > 1:
                    result["error"] = _all_errors(errors)
                yield item, result, attempt
        yield serial()
        return
    with dask_client(workers, scheduler, say) as client:
        yield completed(client, fn, items, retries=retries)
