"""The whole suite: on a fresh machine (empty kernel cache) the renderer's, localiser's and
controller's kernels are compiled first, in parallel processes (testbed.warmup), instead of one
after the other by the first tests that call them; with pytest-xdist (``-n 2`` in the pytest
config) that is done once, by the controlling process, before its workers start. And fixtures
the real-robot path's tests share (a recorded arena video with its calibration, robots behind
pseudo-terminals).

Property tests draw new examples on every run; with ``HYPOTHESIS_PROFILE=ci`` (set by
``.ci/run``) they draw the same ones every time, so a CI result depends only on the code."""

import os

# One BLAS thread per process: the suite's two workers already take both cores, and OpenBLAS's
# threads spinning for a core that another process holds made a NumPy simulation of 100 starts
# take 11.5 s instead of 2 s. Set before NumPy loads OpenBLAS, which reads it once; the workers
# and the commands the tests start inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402 (after the BLAS setting)
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


#: Environment variable naming the folder of the workers' lock files (set by the controlling process).
LOCKS_ENV = "TESTBED_TEST_LOCKS"


def pytest_configure(config):
    # The controlling process of an xdist run makes the lock folder; its workers, started after
    # this, inherit the variable. A run without workers needs no locks.
    if not hasattr(config, "workerinput") and config.getoption("numprocesses", None) and not os.environ.get(LOCKS_ENV):
        import tempfile

        os.environ[LOCKS_ENV] = config._testbed_locks = tempfile.mkdtemp(prefix="testbed-test-locks-")


def pytest_unconfigure(config):
    folder = getattr(config, "_testbed_locks", None)  # only the folder this process made
    if folder:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
        os.environ.pop(LOCKS_ENV, None)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """A test marked ``wall_clock`` (its assertions need a run on the wall clock to keep up, with
    small margins) runs while the other xdist worker waits between two tests: it then shares the
    machine as it would in a run without workers. Every other test holds a shared lock for its
    whole protocol, a ``wall_clock`` test the exclusive one; the turnstile lets no new shared
    holder in while an exclusive one waits. The protocol includes the set-up and tear-down of
    the module fixtures that the first and last test of a module make (an emulated run, a
    recording), so those are covered too. Without xdist this does nothing."""
    folder = os.environ.get(LOCKS_ENV)
    if not folder or not hasattr(item.config, "workerinput"):
        yield
        return
    import fcntl

    alone = item.get_closest_marker("wall_clock") is not None
    with open(os.path.join(folder, "turnstile"), "a") as turnstile, open(os.path.join(folder, "tests"), "a") as tests:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        fcntl.flock(tests, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        if not alone:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(tests, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(turnstile, fcntl.LOCK_UN)


def pytest_sessionstart(session):
    if session.config.getoption("collectonly", False) or hasattr(session.config, "workerinput"):
        return  # an xdist worker: the controlling process has compiled them
    from testbed import kernel_cache
    from testbed.loop.scenario import DEFAULT_SCENARIO, load_scenario
    from testbed.warmup import precompile

    if kernel_cache.cache_is_empty():
        precompile(load_scenario(DEFAULT_SCENARIO))



@pytest.fixture
def recorded_arena(tmp_path):
    """``record(scenario, poses (N, 3), frames)`` -> (video, calibration file): a video of the
    robots standing at ``poses``, seen by the scenario's synthetic camera at 30 fps, and that
    camera's calibration, for the real-robot path (`--camera VIDEO --calib FILE`)."""
    import numpy as np

    from testbed.camera.sources import VideoRecorder
    from testbed.loop.rendered import RenderedVision, calibration_of
    from testbed.vision.calibration import save_calibration

    def record(scenario, poses, frames: int):
        vision = RenderedVision(scenario, np.random.default_rng(0))
        video = tmp_path / "arena.avi"
        recorder = VideoRecorder(video, scenario.camera.width, scenario.camera.height, fps=30.0)
        for k in range(frames):
            frame, _ = vision.camera.snapshot(poses, scenario.marker_ids, t=k / 30.0, index=k)
            recorder.write(frame)
        recorder.close()
        calib = tmp_path / "calib.json"
        save_calibration(calibration_of(vision.model, gamma=vision.camera.effects.gamma), str(calib))
        return video, calib

    return record


@pytest.fixture
def emulators_in_threads():
    """``start(n, transport, **options)`` -> (emulator, endpoints): a
    :class:`testbed.robots.server.RealTimeEmulator` of n robots, opened and run on a thread of its
    own; every one started is stopped, joined and closed when the test ends."""
    import threading

    from testbed.robots.server import RealTimeEmulator

    started = []

    def start(n: int, transport: str, **options):
        emulator = RealTimeEmulator(n, transport, **options)
        endpoints = emulator.open()
        thread = threading.Thread(target=emulator.run, daemon=True)
        thread.start()
        started.append((emulator, thread))
        return emulator, endpoints

    yield start
    for emulator, thread in started:
        emulator.stop()
        thread.join(timeout=5)
        emulator.close()


@pytest.fixture
def pty_robots(emulators_in_threads):
    """``start(n, poses (n, 3))`` -> (ports, emulator): n emulated robots served behind
    pseudo-terminals on the wall clock, stopped and closed when the test ends."""

    def start(n: int, poses):
        emulator, ports = emulators_in_threads(n, "pty", initial_poses=poses)
        return ports, emulator

    return start
