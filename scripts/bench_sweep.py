"""Speed and footprint of ``testbed sweep`` on Dask, against the serial loop.

Parts (``--part``, default all):

- ``reproduction``: the 40 runs of the reproduction's main groups (paper-static and
  paper-rotating for 45 s, seeds 1..20, full vision: rendering and the localiser, emulated
  E-pucks), first one after another in this process as ``scripts/reproduce_experiments.py``
  did (after one warm-up run; frames rendered on a thread of their own, as ``testbed emulate``
  does), then as a sweep on a local cluster of ``--workers`` processes,
  cluster start and kernel warm-up included. Target: sweep wall <= 0.6 x serial wall. Also
  checks that both give the same settling time for every run (the emulation is deterministic
  for a seed).
- ``overhead``: ``--tasks`` short points (ideal vision, 0.2 s emulated) on one worker; the
  per-task overhead is (streaming wall - sum of the points' wall on the worker) / tasks.
  Target <= 0.2 s.
- ``accounting``: where a worker's run goes: ``--seeds`` seeds of each of the reproduction's
  two experiments run as a worker runs them (:func:`testbed.sweep.execute.run_point`: frames
  rendered inline), in this process after one warm-up run, with an empty disk cache of the renderer's
  static images (each seed's are drawn, as in a sweep of more seeds than it keeps); processor time of the point's
  thread split into set-up (scenario, robots, camera and its static images, localiser), frames
  rendered, frames localised, the rest of the loop (robots, controller, log) and the end (report).
  Not part of ``all``.
- ``thousand``: 1000 points with ``--vision ideal`` (``--duration`` s each) through the command
  line in its own process group; Ctrl-C (SIGINT to the group) after ``--interrupt-after`` s, then
  the same command again. Checks that the second run skips every point the first kept, that
  the table ends with 1000 rows and no point twice, and samples the client process's resident
  memory (target < 300 MB). ``--cell-seeds 100 --interrupt-after 0 --duration 0.2`` makes it
  10 000 short points in one run, for the client's memory over a long sweep.

Prints the load average before and after each part (the machine may be shared). The numba
kernels go to a cache folder of the benchmark's own (``--kernel-cache``), compiled by the first
run there and loaded by every later process, so that no other checkout can evict them mid-run.

    python scripts/bench_sweep.py [--part reproduction|overhead|thousand] [--seeds 20] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import load_average  # noqa: E402

HERE = Path(__file__).resolve().parent.parent


def reproduction(seeds: int, workers: int, tmp: Path) -> dict:
    from testbed.loop.scenario import load_scenario
    from testbed.loop.session import emulate
    from testbed.sweep.execute import run_sweep
    from testbed.sweep.study import make_study
    from testbed.sweep.table import read_results

    groups = (("paper-static", {}), ("paper-rotating", {"duration": 45.0}))
    load0 = load_average()
    emulate(load_scenario("paper-static").with_overrides({"duration": 1.0}), None, vision="localiser",
            robots="emulated", figures=False)  # kernels loaded, as the sweep's warm-up does
    serial = {}
    t0, cpu0 = time.perf_counter(), time.process_time()
    for name, extra in groups:
        for seed in range(1, seeds + 1):
            report = emulate(load_scenario(name).with_overrides({**extra, "seed": seed}), None, vision="localiser",
                             robots="emulated", figures=False).report
            serial[(name, seed)] = report["settling_time_s"]
    serial_s, serial_cpu_s = time.perf_counter() - t0, time.process_time() - cpu0
    load1 = load_average()
    studies = [make_study(name, name=name, vision="localiser", robots="emulated", fixed=extra,
                          seeds=tuple(range(1, seeds + 1))) for name, extra in groups]
    outcome = run_sweep(studies, tmp / "reproduction", workers=workers, progress=False, say=lambda text: None)
    rows = read_results(tmp / "reproduction").to_pylist()
    swept = {(r["scenario"], r["seed"]): r["settling_time_s"] for r in rows}
    sweep_cpu_s = sum(r["point_cpu_s"] for r in rows)
    same = sum(1 for k, v in serial.items() if k in swept and (v == swept[k] or (v != v and swept[k] != swept[k])))
    return {"runs": len(serial), "serial_s": serial_s, "sweep_s": outcome.wall_s, "ratio": outcome.wall_s / serial_s,
            "sweep_startup_s": outcome.startup_s, "sweep_worker_s": outcome.worker_s, "failed": outcome.failed,
            "serial_cpu_per_run_s": serial_cpu_s / len(serial), "serial_wall_per_run_s": serial_s / len(serial),
            "sweep_cpu_per_run_s": sweep_cpu_s / len(rows), "sweep_wall_per_run_on_worker_s": outcome.worker_s / len(rows),
            "same_settling_time": same, "workers": workers, "load": [load0, load1, load_average()]}


def overhead(tasks: int, tmp: Path) -> dict:
    from testbed.sweep.axes import parse_grid
    from testbed.sweep.execute import run_point, run_sweep, tasks_of
    from testbed.sweep.study import base_scenarios, make_study

    study = make_study("paper-static", vision="ideal", fixed={"duration": 0.2}, seeds=tuple(range(1, tasks + 1)),
                       grid=[parse_grid("controller.h", "0.5")])
    load0 = load_average()
    first = next(tasks_of(study, tmp, base_scenarios(study), set()))
    run_point(first)  # kernels loaded in this process, as the sweep's warm-up does on the worker
    serial = run_sweep(study, tmp / "overhead-serial", workers=0, progress=False, say=lambda text: None)
    dask = run_sweep(study, tmp / "overhead-dask", workers=1, progress=False, say=lambda text: None)
    stream_s = dask.wall_s - dask.startup_s
    return {"tasks": tasks, "serial_wall_per_task_s": serial.wall_s / tasks,
            "dask_stream_per_task_s": stream_s / tasks, "worker_per_task_s": dask.worker_s / tasks,
            "overhead_per_task_s": (stream_s - dask.worker_s) / tasks, "dask_startup_s": dask.startup_s,
            "load": [load0, load_average()]}


def accounting(seeds: int, first_seed: int = 1000) -> dict:
    """Processor time of a worker-style run by part (see the module docstring); per run, seconds."""
    from testbed.loop import rendered, runner
    from testbed.sweep.execute import run_point, tasks_of
    from testbed.sweep.study import base_scenarios, make_study

    spent: dict = {}
    patched = []

    def timed(owner, name, part):
        original = getattr(owner, name)

        def wrapper(*args, **kwargs):
            t = time.thread_time()
            try:
                return original(*args, **kwargs)
            finally:
                spent[part] = spent.get(part, 0.0) + time.thread_time() - t

        patched.append((owner, name, original))
        setattr(owner, name, wrapper)

    # A disk cache of the renderer's static images of its own, empty: every run draws its seed's
    # images, as in a sweep of more seeds than that cache keeps (static_cache.KEEP_FILES).
    from testbed.camera import static_cache

    images = Path(tempfile.mkdtemp(prefix="bench-sweep-images-"))
    patched.append((static_cache, "folder", static_cache.folder))
    static_cache.folder = lambda: images
    timed(rendered.RenderedVision, "render", "render")
    timed(rendered.RenderedVision, "locate", "locate")
    timed(runner.ClosedLoop, "run", "loop")
    out = {"load": [load_average()]}
    try:
        for index, (name, extra) in enumerate((("paper-static", {}), ("paper-rotating", {"duration": 45.0}))):
            first = first_seed + 500 * index  # seeds of their own: the two share a camera
            study = make_study(name, name=name, vision="localiser", robots="emulated", fixed=extra,
                               seeds=tuple(range(first, first + seeds + 1)))
            tasks = list(tasks_of(study, Path(tempfile.gettempdir()), base_scenarios(study), set()))
            run_point({**tasks[0], "overrides": {**tasks[0]["overrides"], "duration": 1.0}})  # kernels loaded
            totals: dict = {}
            for task in tasks[1:]:
                spent.clear()
                t = time.thread_time()
                result = run_point(task)
                thread = time.thread_time() - t
                loop = spent.get("loop", 0.0)
                parts = {"thread_cpu": thread, "process_cpu": result["point_cpu_s"], "wall": result["point_wall_s"],
                         "render": spent.get("render", 0.0), "locate": spent.get("locate", 0.0),
                         "loop_rest": loop - spent.get("render", 0.0) - spent.get("locate", 0.0),
                         "setup_and_end": thread - loop}
                for key, value in parts.items():
                    totals[key] = totals.get(key, 0.0) + value
            out[name] = {key: value / seeds for key, value in totals.items()}
    finally:
        for owner, name, original in patched:
            setattr(owner, name, original)
        import shutil

        shutil.rmtree(images, ignore_errors=True)
    out["load"].append(load_average())
    return out


def _watch(process: subprocess.Popen, samples: list, stop_after: float | None) -> int:
    import psutil

    me = psutil.Process(process.pid)
    t0 = time.perf_counter()
    sent = False
    while process.poll() is None:
        try:
            samples.append((time.perf_counter() - t0, me.memory_info().rss / 2**20))
        except psutil.Error:
            pass
        if stop_after is not None and not sent and time.perf_counter() - t0 > stop_after:
            os.killpg(process.pid, signal.SIGINT)  # Ctrl-C at a terminal reaches the whole group
            sent = True
        time.sleep(0.5)
    return process.returncode


def thousand(duration: float, interrupt_after: float, workers: int, tmp: Path, seeds: int = 10) -> dict:
    from testbed.sweep.table import read_results

    folder = tmp / "thousand"
    command = [sys.executable, "-m", "testbed", "sweep", "paper-static", "--vision", "ideal", "--duration",
               str(duration), "--grid", "controller.h=0.3:0.7:10", "--grid", "delays.added=0.2:0.8:10", "--seeds", str(seeds),
               "--workers", str(workers), "--out", str(folder), "--no-progress", "--no-summary"]
    # A copy of the package: an edit of the working tree meanwhile would change the source hash
    # between the two runs, and the second would (rightly) run every point again.
    import shutil

    # Kept at one place (files copied with their times) so numba's cache, which follows the
    # kernels' paths and times, is reused from one benchmark to the next.
    src = Path(tempfile.gettempdir()) / "bench-sweep-src"
    shutil.rmtree(src, ignore_errors=True)
    shutil.copytree(HERE / "testbed", src / "testbed", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PYTHONPATH": str(src)}
    out = {"command": " ".join(command[1:]), "load": [load_average()]}
    runs = []
    for stop in ((interrupt_after, None) if interrupt_after > 0 else (None,)):
        samples: list = []
        t0 = time.perf_counter()
        process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                   start_new_session=True)
        code = _watch(process, samples, stop)
        text = process.stdout.read()
        kept = read_results(folder).num_rows if (folder / "results.parquet").is_file() else 0
        rss = [m for _, m in samples if m > 0]  # 0 while the process exits
        runs.append({"exit": code, "wall_s": time.perf_counter() - t0, "rows_after": kept,
                     "rss_peak_mb": max(rss) if rss else None,
                     "rss_mb_at_quarter_half_end": [rss[len(rss) // 4], rss[len(rss) // 2], rss[-1]] if rss else None,
                     "last_lines": text.strip().splitlines()[-3:]})
        out["load"].append(load_average())
    table = read_results(folder, dedupe=False)
    ids = table.column("point_id").to_pylist()
    out.update(runs=runs, rows=len(ids), distinct_points=len(set(ids)),
               ok=table.column("status").to_pylist().count("ok"))
    return out


def private_kernel_cache(root: Path) -> str:
    """Point numba at a cache folder of this benchmark's own, so that other checkouts sharing
    ~/.cache cannot evict the kernels mid-run; worker processes inherit the setting. Not keyed by
    the package's sources (numba's own check of each kernel's file still applies): for timing a
    tree whose kernels do not change, not for development."""
    folder = root
    folder.mkdir(parents=True, exist_ok=True)
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    config = sys.modules.get("numba.core.config")
    if config is not None:
        config.CACHE_DIR = str(folder)
    return str(folder)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--part", choices=("all", "reproduction", "overhead", "thousand", "accounting"), default="all")
    parser.add_argument("--seeds", type=int, default=20,
                        help="seeds per experiment in 'reproduction' (and in 'accounting', default 5 there)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--tasks", type=int, default=40, help="points in 'overhead'")
    parser.add_argument("--duration", type=float, default=5.0, help="emulated seconds per point in 'thousand'")
    parser.add_argument("--interrupt-after", type=float, default=40.0,
                        help="Ctrl-C after this many s in 'thousand' (0: no interruption, one run)")
    parser.add_argument("--cell-seeds", type=int, default=10,
                        help="seeds per cell of the 10 x 10 grid in 'thousand' (100 for 10 000 points)")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--kernel-cache", type=Path, default=Path(tempfile.gettempdir()) / "bench-sweep-numba",
                        help="numba cache folder of the benchmark (kept between runs)")
    args = parser.parse_args()
    print(f"kernel cache {private_kernel_cache(args.kernel_cache)}; load {load_average()}", flush=True)
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        tmp = Path(tmp)
        if args.part in ("all", "overhead"):
            results["overhead"] = r = overhead(args.tasks, tmp)
            print(f"overhead: {r['tasks']} points of 0.2 s (ideal) on 1 worker: {r['dask_stream_per_task_s']:.3f} s "
                  f"per point streamed, {r['worker_per_task_s']:.3f} s of it on the worker -> overhead "
                  f"{r['overhead_per_task_s']:.3f} s per task (target <= 0.2 s); in-process "
                  f"{r['serial_wall_per_task_s']:.3f} s per point; cluster start + warm-up {r['dask_startup_s']:.1f} s; "
                  f"load {' -> '.join(r['load'])}", flush=True)
        if args.part in ("all", "reproduction"):
            results["reproduction"] = r = reproduction(args.seeds, args.workers, tmp)
            print(f"reproduction: {r['runs']} runs (full vision) serial {r['serial_s']:.1f} s, sweep on {r['workers']} "
                  f"workers {r['sweep_s']:.1f} s (start + warm-up {r['sweep_startup_s']:.1f} s) -> ratio "
                  f"{r['ratio']:.2f} (target <= 0.6); same settling time in {r['same_settling_time']}/{r['runs']}; "
                  f"failed {r['failed']}; per run: serial {r['serial_wall_per_run_s']:.2f} s wall, "
                  f"{r['serial_cpu_per_run_s']:.2f} s CPU; on a worker {r['sweep_wall_per_run_on_worker_s']:.2f} s wall, "
                  f"{r['sweep_cpu_per_run_s']:.2f} s CPU; load {' -> '.join(r['load'])}", flush=True)
        if args.part == "accounting":
            seeds = 5 if "--seeds" not in sys.argv else args.seeds
            results["accounting"] = r = accounting(seeds)
            for name in ("paper-static", "paper-rotating"):
                a = r[name]
                print(f"accounting {name} ({seeds} runs, frames rendered inline): thread CPU {a['thread_cpu']:.3f} s "
                      f"(process {a['process_cpu']:.3f} s, wall {a['wall']:.3f} s) = set-up and end "
                      f"{a['setup_and_end']:.3f} + render {a['render']:.3f} + localise {a['locate']:.3f} + rest of "
                      f"the loop {a['loop_rest']:.3f} s per run", flush=True)
            print(f"accounting: load {' -> '.join(r['load'])}", flush=True)
        if args.part in ("all", "thousand"):
            results["thousand"] = r = thousand(args.duration, args.interrupt_after, args.workers, tmp, args.cell_seeds)
            for i, run in enumerate(r["runs"]):
                print(f"thousand run {i + 1}: exit {run['exit']}, {run['wall_s']:.0f} s, {run['rows_after']} rows after, "
                      f"client RSS peak {run['rss_peak_mb']:.0f} MB (quarter/half/end "
                      f"{', '.join(f'{m:.0f}' for m in run['rss_mb_at_quarter_half_end'])}); {run['last_lines'][-1]}")
            print(f"thousand: {r['rows']} rows, {r['distinct_points']} distinct points, {r['ok']} ok; "
                  f"load {' -> '.join(r['load'])}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
