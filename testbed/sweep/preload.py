"""What the local cluster's fork server does before it forks the first worker.

The fork server (``multiprocessing``'s ``forkserver`` start method) imports this module once;
every worker process is then a fork of it, so each starts with what it holds:

* the modules a point imports (:data:`testbed.sweep.execute.POINT_MODULES`);
* when :data:`ENV` (``testbed.sweep.execute.PRELOAD_TASK_ENV``) names a file, one short point
  run from it (the sweep's first point, cut to
  :data:`~testbed.sweep.execute.WARM_UP_DURATION_S`, no folder, frames rendered inline): that
  loads the numba kernels a point calls from the kernel cache, and leaves in this process's
  memo (:func:`testbed.camera.static_cache.memo`) the seed-free static images of the sweep's
  camera and scene (the rasterised floor, the robots' textures). Without it every worker
  loaded the kernels and drew those images during its first point, all workers at once (about
  0.45 s of processor time each on two cores). The client asks for it only when the kernel
  cache already holds the point's kernels: compiling them here would hold back the workers'
  start past the nannies' patience.

The point's run starts no thread and leaves no signal handler behind (no folder: no log
flusher; ``render_thread=False``), so the fork server stays a single-threaded process that can
be forked safely. Nothing here may raise: the fork server only forgives an ``ImportError``, and
any other exception would stop it and with it the cluster's start; a failed run is recorded in
:data:`warm_status` and the workers load what they need themselves, as before.
"""

from __future__ import annotations

import importlib
import os
import pickle

from testbed.sweep.execute import PRELOAD_TASK_ENV as ENV  # the pickled warm-up task's file

#: "ok" after a warm-up point ran here, the error if it failed, "" if none was asked for.
warm_status = ""


def _preload() -> str:
    from testbed.sweep import execute

    for name in execute.POINT_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:  # an optional library (e.g. pyserial) that the point may not need
            pass
    path = os.environ.pop(ENV, None)
    if not path:
        return ""
    try:
        with open(path, "rb") as handle:
            task = pickle.load(handle)
        result = execute.run_point(task)
    except Exception as error:  # noqa: BLE001 - see the module docstring: never raise here
        return f"{type(error).__name__}: {error}"
    return "ok" if result.get("status") == "ok" else result.get("error", "failed")


warm_status = _preload()
