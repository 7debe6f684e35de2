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
  cache already holds the point's kernels (compiling them here would hold back the workers'
  start past the nannies' patience) and the point names nothing of the user's
  (:func:`~testbed.sweep.execute.names_user_code`: a user's law that ends its process would
  end the fork server). The task's file is removed as it is read.

The point's run starts no thread of its own and leaves no signal handler behind (no folder: no
log flusher; ``render_thread=False``); OpenCV's thread pool, which the localiser's filters
start, is ended after it (``cv2.setNumThreads(1)``), so the fork server forks its workers as a
single-threaded process (with the workers' thread limits, which keep OpenBLAS to one thread).
Nothing here may raise: the fork server only forgives an ``ImportError``, and any other
exception would stop it and with it the cluster's start; a failed run (a Ctrl-C included) is
recorded in :data:`warm_status` and the workers load what they need themselves, as before.
"""

from __future__ import annotations

import signal

# The fork server shares the terminal's process group: a Ctrl-C at the sweep's start reaches it
# too, and would print a KeyboardInterrupt traceback from the middle of these imports or of the
# point (the client stops it anyway). The handler is put back at the end, so the workers forked
# later get the one they had (the fork server's own loop ignores SIGINT by itself).
_sigint = signal.signal(signal.SIGINT, signal.SIG_IGN)

import importlib  # noqa: E402
import os  # noqa: E402
import pickle  # noqa: E402

from testbed.sweep.execute import PRELOAD_TASK_ENV as ENV  # noqa: E402 - the pickled warm-up task's file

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
        try:
            with open(path, "rb") as handle:
                task = pickle.load(handle)
        finally:
            try:  # read once: gone at once, even if the client is stopped before it could remove it
                os.unlink(path)
            except OSError:
                pass
        result = execute.run_point(task)
    except (Exception, KeyboardInterrupt) as error:  # noqa: BLE001 - see the module docstring: never raise
        # (the point's run has a SIGINT handler of its own while it runs: a Ctrl-C then stops it)
        return f"{type(error).__name__}: {error}"
    finally:
        _one_opencv_thread()
    return "ok" if result.get("status") == "ok" else result.get("error", "failed")


def _one_opencv_thread() -> None:
    """End the thread pool OpenCV started for the point (the localiser's filters): a fork copies
    only the forking thread, so a worker would start with a pool OpenCV believes it has. Each
    worker runs one point per core, so it needs none; the point's results are the same either
    way (only its timings differ)."""
    import sys

    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        try:
            cv2.setNumThreads(1)
        except Exception:  # noqa: BLE001 - never raise here
            pass


try:
    warm_status = _preload()
finally:
    signal.signal(signal.SIGINT, _sigint)
