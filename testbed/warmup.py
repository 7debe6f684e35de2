"""Compile a run's kernels in parallel processes before it starts, when the kernel cache is empty.

The first run on a machine (or the first after a change to a kernel) must compile the numba
kernels: in one process the renderer's, then the localiser's, then the controller's, one after
the other, because each is compiled when first called and the localiser needs a rendered frame.
Compiling holds the interpreter, so on two cores half the machine idles. Here each group is
compiled in a process of its own, at the same time, into the shared cache
(:mod:`testbed.kernel_cache`); the run then starts and loads them all, so it is the same run
(same results, same stage times) as any later one:

* ``render``: the synthetic camera renders two frames of the scenario (robots still, then moving),
  and a third through the render server (:mod:`testbed.camera.render_server`);
* ``localiser``: the localiser finds the markers, in full and then tracked, in a frame shipped
  with the package (``testbed/data/warmup-frame.jpg``, the default scenario's first frame),
  so it does not wait for the renderer;
* ``control``: a half-second run with ideal vision (controller, robots, protocol, log).

Run as ``python -m testbed.warmup PART SCENARIO.toml`` (one part); :func:`precompile` starts the
parts a command needs and says what it is doing.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PARTS = ("localiser", "render", "control")
#: Where each part's kernels live (a part counts as compiled once its subpackage has any).
SUBPACKAGE = {"localiser": "vision", "render": "camera", "control": "loop"}
WARMUP_FRAME = Path(__file__).resolve().parent / "data" / "warmup-frame.jpg"


def _render(scenario) -> None:
    import numpy as np

    from testbed.loop.build import initial_poses
    from testbed.loop.rendered import RenderedVision

    vision = RenderedVision(scenario, np.random.default_rng(0))
    start = initial_poses(scenario)
    moved = start + np.array([0.01, 0.005, 0.05])
    kept = [k for k in range(60) if not vision.timing.frame(k)[3]][:3]  # frames not dropped
    for k, end in zip(kept, (start, moved)):
        vision.render(vision.take_exposure(k), start, end)
    from testbed.camera.render_server import RenderServer

    # the compiled loop that renders a run's frames (its measurements' arguments stand-ins of the
    # same kinds: the localiser's part compiles the kernel they are for)
    server = RenderServer.for_vision(vision, measure=False)
    if server is not None and len(kept) == 3:
        try:
            server.submit(vision.render, vision.take_exposure(kept[2]), start, moved).result()
        finally:
            server.shutdown()


def _localiser(scenario) -> None:
    import cv2
    import numpy as np

    from testbed.camera.frame import Frame
    from testbed.loop.rendered import RenderedVision

    vision = RenderedVision(scenario, np.random.default_rng(0))
    image = cv2.imread(str(WARMUP_FRAME), cv2.IMREAD_GRAYSCALE)
    if image is None:
        return
    size = (vision.model.width, vision.model.height)
    if (image.shape[1], image.shape[0]) != size:
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    image = np.ascontiguousarray(image)
    for k in range(3):  # a full search, then tracked frames
        vision.locate(Frame(image=image, t_exposure=k / 30.0, t_ready=k / 30.0 + 0.05, index=k))


def _control(scenario) -> None:
    from testbed.loop.session import emulate

    emulate(scenario.with_overrides({"duration": min(0.5, scenario.duration)}), None, vision="ideal",
            figures=False)


def _run_part(part: str, scenario_path: str) -> None:
    from testbed.loop.scenario import load_scenario

    scenario = load_scenario(scenario_path)
    with CompileRecorder():
        {"render": _render, "localiser": _localiser, "control": _control}[part](scenario)


def precompile(scenario, parts=PARTS, stream=None) -> dict | None:
    """Compile the kernels of ``parts`` in parallel processes if the kernel cache is empty.

    Returns None when nothing needed compiling, else {"seconds": wall time, "parts": {part:
    seconds}, "failed": [parts whose process failed]}. A failed part is not an error: the run
    then compiles what is missing itself, as it would without this."""
    from testbed import kernel_cache

    parts = [part for part in parts if kernel_cache.cache_is_empty(SUBPACKAGE[part])]
    if len(parts) < 2:  # one process compiles as fast as the run would
        return None
    stream = stream if stream is not None else sys.stderr
    stream.write("compiling the numba kernels for this machine (the first run, or the first after a change to "
                 f"them; cached afterwards): {', '.join(parts)}, in {len(parts)} processes at once ...\n")
    stream.flush()
    start = time.perf_counter()
    env = dict(os.environ)
    package_parent = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = package_parent + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    times, failed = {}, []
    with tempfile.TemporaryDirectory(prefix="testbed-warmup-") as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(scenario.to_toml())
        running = {part: subprocess.Popen([sys.executable, "-m", "testbed.warmup", part, str(path)], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                   for part in parts}
        try:
            for part, process in running.items():
                _, err = process.communicate()
                times[part] = time.perf_counter() - start
                if process.returncode != 0:
                    failed.append(part)
                    last = err.strip().splitlines()[-1:] if err else []
                    stream.write(f"  {part}: not compiled ahead ({last[0] if last else process.returncode}); "
                                 "the run compiles it\n")
                else:
                    stream.write(f"  {part}: done after {times[part]:.0f} s\n")
                stream.flush()
        finally:
            for process in running.values():
                if process.poll() is None:
                    process.kill()
    seconds = time.perf_counter() - start
    stream.write(f"kernels compiled in {seconds:.0f} s; starting the run\n")
    return {"seconds": seconds, "parts": times, "failed": failed}


class CompileRecorder:
    """Counts the kernels numba compiles (not those it loads from the cache) while active, and
    the time spent, outermost compilations only (a kernel compiles the kernels it calls)."""

    def __init__(self) -> None:
        self.count = 0
        self.seconds = 0.0
        self._depth = 0
        self._start = 0.0
        self._listener = None
        self.names: list[str] = []  # what was compiled, for a look with TESTBED_SHOW_COMPILED=1

    def __enter__(self):
        try:
            from numba.core import event
        except ImportError:
            return self
        recorder = self

        class _Listener(event.Listener):
            def on_start(self, ev):
                if recorder._depth == 0:
                    recorder._start = time.perf_counter()
                recorder._depth += 1

            def on_end(self, ev):
                recorder._depth -= 1
                recorder.count += 1
                dispatcher = (ev.data or {}).get("dispatcher")
                name = getattr(getattr(dispatcher, "py_func", None), "__qualname__", "?")
                recorder.names.append(f"{name}{(ev.data or {}).get('args', '')}")
                if recorder._depth == 0:
                    recorder.seconds += time.perf_counter() - recorder._start

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc) -> None:
        if self._listener is not None:
            from numba.core import event

            event.unregister("numba:compile", self._listener)
            self._listener = None
        if os.environ.get("TESTBED_SHOW_COMPILED") and self.names:
            sys.stderr.write("compiled: " + "\n  ".join(self.names) + "\n")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or argv[0] not in PARTS:
        sys.stderr.write(f"usage: python -m testbed.warmup {{{','.join(PARTS)}}} SCENARIO.toml\n")
        return 2
    _run_part(*argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
