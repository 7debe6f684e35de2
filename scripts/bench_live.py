"""What the live view costs the loop (issue 17: under 10 % of the loop's time).

    PYTHONPATH=$PWD python3 scripts/bench_live.py                 # virtual and wall clock
    PYTHONPATH=$PWD python3 scripts/bench_live.py --rounds 3 --duration 20 --realtime 0   # shorter

Cases, each with the full vision stage (rendered frames, localiser) and emulated robots, on the
shipped ``paper-static`` scenario:

* virtual clock: the same run without ``live`` and with a started :class:`LiveView` watched by
  a page (a separate process that reads the event stream and fetches every JPEG it announces,
  as the browser does), in interleaved rounds so that a busy machine slows both alike. Printed:
  wall time of the run (median, min, max), the ratio, the time the loop's thread spent in the
  view's callbacks per frame, and the view's worker thread's processor time.
* wall clock (``--realtime S``): the run keeps real time either way, so the cost is the
  process's processor time per second of run, without and with the view (and its page), and
  the loop delay's mean.

The log of the watched virtual-clock run is compared with the unwatched one's (it must be the
same, table for table).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from benchutil import load_average

from testbed.clock import WallClock
from testbed.live.view import LiveView
from testbed.loop.scenario import load_scenario
from testbed.loop.session import emulate

PAGE = r"""
import http.client, json, sys
port = int(sys.argv[1])
c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
c.request("GET", "/events")
r = c.getresponse()
event = None
frames = 0
while True:
    line = r.fp.readline().decode()
    if not line:
        break
    if line.startswith("event: "):
        event = line[7:].strip()
    elif line.startswith("data: ") and event == "frame":
        data = json.loads(line[6:])
        if data.get("jpeg"):
            f = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
            f.request("GET", "/frame.jpg?i=%d" % data["index"])
            f.getresponse().read()
            f.close()
            frames += 1
print(frames)
"""


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class Timed:
    """Wraps the view's loop-side callbacks to add up the time the loop's thread spends in them."""

    def __init__(self, view: LiveView) -> None:
        self.view = view
        self.seconds = 0.0
        self.calls = 0
        frame, commands = view.frame, view.commands

        def timed_frame(*args):
            tick = time.perf_counter()
            frame(*args)
            self.seconds += time.perf_counter() - tick
            self.calls += 1

        def timed_commands(rows):
            tick = time.perf_counter()
            commands(rows)
            self.seconds += time.perf_counter() - tick

        view.frame, view.commands = timed_frame, timed_commands


def _watched(scenario, clock=None):
    """One run with a started view and a page in another process; -> (result, view, timed, frames
    fetched, wall time of the ``emulate`` call alone)."""
    view = LiveView("127.0.0.1", 0, stream=open("/dev/null", "w"))
    view.start()
    page = subprocess.Popen([sys.executable, "-c", PAGE, str(view.server.port)], stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 10
    while not view.clients and time.monotonic() < deadline:
        time.sleep(0.01)
    timed = Timed(view)
    try:
        tick = time.perf_counter()
        result = emulate(scenario, None, vision="localiser", figures=False, clock=clock, live=view)
        seconds = time.perf_counter() - tick
    finally:
        view.close(linger=0.3)
    fetched = int(page.communicate(timeout=10)[0].strip() or 0)
    return result, view, timed, fetched, seconds


#: Stages timed on the loop's thread (``vision_total`` holds the wait for the render thread and
#: the localiser; ``log`` holds the ``on_frame`` callbacks, the view's among them).
LOOP_STAGES = ("robots", "vision_total", "control", "log", "send")


def _busy_ms(result) -> float:
    """The loop's thread's busy time per frame (ms), from the run's stage times."""
    return sum(result.summary.stages_ms.get(stage, 0.0) for stage in LOOP_STAGES)


def _same_log(a, b) -> bool:
    return all(np.array_equal(a.log.table(name), b.log.table(name), equal_nan=True)
               for name in ("truth", "detections", "commands", "events"))


def _stats(values) -> str:
    return f"median {statistics.median(values):.3f} (min {min(values):.3f}, max {max(values):.3f})"


def virtual(duration: float, rounds: int) -> None:
    scenario = load_scenario("paper-static").with_overrides({"duration": duration})
    emulate(scenario.with_overrides({"duration": 1.0}), None, vision="localiser", figures=False)  # warm up
    plain_s, live_s, plain_loop, live_loop, in_loop_ms, worker_frac, encoded, fetched_all = ([] for _ in range(8))
    plain_busy, live_busy, plain_cpu, live_cpu, plain_main, live_main = [], [], [], [], [], []
    same = True
    for _ in range(rounds):
        tick, cpu0, main0 = time.perf_counter(), _cpu(), time.thread_time()
        plain = emulate(scenario, None, vision="localiser", figures=False)
        plain_s.append(time.perf_counter() - tick)
        plain_cpu.append(_cpu() - cpu0)
        plain_main.append(time.thread_time() - main0)
        cpu0, main0 = _cpu(), time.thread_time()
        plain_loop.append(plain.summary.wall_time)
        watched, view, timed, fetched, seconds = _watched(scenario)
        live_cpu.append(_cpu() - cpu0)  # the view's start and close included (the page is another process)
        live_main.append(time.thread_time() - main0)
        live_s.append(seconds)
        live_loop.append(watched.summary.wall_time)
        plain_busy.append(_busy_ms(plain))
        live_busy.append(_busy_ms(watched))
        same &= _same_log(plain, watched)
        in_loop_ms.append(1000 * timed.seconds / max(timed.calls, 1))
        worker_frac.append(view.worker_seconds / watched.summary.wall_time)
        encoded.append(view.encoded)
        fetched_all.append(fetched)
    frames = plain.summary.control_steps
    ratio = [b / a for a, b in zip(plain_s, live_s)]
    loop_ratio = [b / a for a, b in zip(plain_loop, live_loop)]
    loop_ms = [1000 * s / frames for s in plain_loop]
    print(f"virtual clock, paper-static, localiser vision, {duration:g} s ({frames} frames), {rounds} rounds "
          f"interleaved; load average {load_average()}")
    print(f"  emulate() without the view (s): {_stats(plain_s)}; with the view and a page: {_stats(live_s)}")
    print(f"    with / without: {_stats(ratio)}")
    print(f"  the loop alone (ClosedLoop.run, s): without {_stats(plain_loop)} ({_stats(loop_ms)} ms per frame); "
          f"with {_stats(live_loop)}")
    print(f"    with / without: {_stats(loop_ratio)}")
    print(f"  the loop's thread busy per frame (ms, stage times): without {_stats(plain_busy)}; with {_stats(live_busy)}")
    print(f"    with / without: {_stats([b / a for a, b in zip(plain_busy, live_busy)])}")
    print(f"  processor time of the process (s): without {_stats(plain_cpu)}; with {_stats(live_cpu)}")
    print(f"    with / without: {_stats([b / a for a, b in zip(plain_cpu, live_cpu)])}")
    print(f"  processor time of the loop's (main) thread (s): without {_stats(plain_main)}; with {_stats(live_main)}")
    print(f"    with / without: {_stats([b / a for a, b in zip(plain_main, live_main)])}")
    print(f"  loop's thread in the view's callbacks: {_stats(in_loop_ms)} ms per frame "
          f"= {100 * statistics.median(in_loop_ms) / statistics.median(loop_ms):.2f} % of the loop's time per frame")
    print(f"  view's worker thread, processor time / run's wall time: {_stats([100 * f for f in worker_frac])} %")
    print(f"  JPEG frames encoded per run {encoded}, fetched by the page {fetched_all}")
    print(f"  logs identical with and without the view: {same}")


def realtime(duration: float, rounds: int) -> None:
    scenario = load_scenario("paper-static").with_overrides({"duration": duration})
    cpu_plain, cpu_live, busy_plain, busy_live, in_loop, worker, delay_plain, delay_live = ([] for _ in range(8))
    dropped, jpegs = [], []
    for _ in range(rounds):
        cpu0 = _cpu()
        plain = emulate(scenario, None, vision="localiser", figures=False, clock=WallClock())
        cpu_plain.append((_cpu() - cpu0) / duration)
        cpu0 = _cpu()
        watched, view, timed, fetched, _ = _watched(scenario, clock=WallClock())
        cpu_live.append((_cpu() - cpu0) / duration)
        busy_plain.append(_busy_ms(plain))
        busy_live.append(_busy_ms(watched))
        in_loop.append(1000 * timed.seconds / max(timed.calls, 1))
        worker.append(100 * view.worker_seconds / duration)
        delay_plain.append(plain.report["loop_delay_s"]["mean"])
        delay_live.append(watched.report["loop_delay_s"]["mean"])
        dropped.append((plain.report["frames_dropped"], watched.report["frames_dropped"]))
        jpegs.append((view.encoded, fetched))
    print(f"wall clock, paper-static, localiser vision, {duration:g} s, {rounds} rounds interleaved; "
          f"load average {load_average()}")
    print(f"  processor time per run second (s): without the view {_stats(cpu_plain)}; with the view and a page "
          f"{_stats(cpu_live)}")
    print(f"    with / without: {_stats([b / a for a, b in zip(cpu_plain, cpu_live)])}")
    print(f"  the loop's thread busy per frame (ms, stage times): without {_stats(busy_plain)}; with {_stats(busy_live)}")
    print(f"    with / without: {_stats([b / a for a, b in zip(busy_plain, busy_live)])}")
    print(f"  loop's thread in the view's callbacks: {_stats(in_loop)} ms per frame; view's worker thread "
          f"{_stats(worker)} % of one core; JPEGs encoded, fetched: {jpegs}")
    print(f"  loop delay mean (s): without {_stats(delay_plain)}, with {_stats(delay_live)}; frames dropped "
          f"(without, with): {dropped}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="virtual-clock run length (s)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--realtime", type=float, default=20.0, help="wall-clock run length (s); 0 skips it")
    parser.add_argument("--realtime-rounds", type=int, default=3)
    args = parser.parse_args()
    virtual(args.duration, args.rounds)
    if args.realtime > 0:
        realtime(args.realtime, args.realtime_rounds)


if __name__ == "__main__":
    main()
