"""A process, forked when a run starts, that draws the run's figures when it ends.

Importing matplotlib takes about 0.7 s and drawing the figures 1.5-3 s, after the loop, while the
user waits. Forked before the run builds its parts, the process imports matplotlib while the
loop runs (on another core), then waits; when the run has ended, the log, the report and the
snapshots are handed to it through a pipe and it draws the figures
(:func:`testbed.loop.figures.write_run_figures`, itself in two processes). The run process never
imports matplotlib.

Only forked where it is safe and useful: a system with ``fork``, no other thread running in the
process (a fork copies none of them, and locks they hold would stay held in the child), and
``TESTBED_SERIAL_FIGURES`` not set to 1. Otherwise, or if anything fails on the way (the child
died, the data could not be pickled), :meth:`FigureProcess.draw` returns None and the caller
draws the figures itself: a failure here costs only time. The child ends when the parent closes
its end of the pipe (also when the parent dies) and on the terminal's Ctrl-C or a SIGTERM, with
the operating system's default action (it holds nothing that needs cleaning up); a run that
ends without figures sends it a SIGTERM.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import threading

#: Exit status of the child when it drew every figure (anything else: the parent draws them).
_DRAWN = 0
#: Signals that end a run (testbed.loop.shutdown); the child takes their default action.
ENDING_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


def _read_all(fd: int) -> bytes:
    chunks = []
    while True:
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


class FigureProcess:
    """``draw(scenario, folder, data, formation, report, snapshots)`` -> {name: path} or None."""

    def __init__(self) -> None:
        self.pid: int | None = None
        self._to_child = self._from_child = None
        if not hasattr(os, "fork") or os.environ.get("TESTBED_SERIAL_FIGURES") == "1":
            return
        if threading.active_count() > 1:
            return
        jobs_r, jobs_w = os.pipe()
        result_r, result_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        # The ending signals are held back over the fork: the child must never run the parent's
        # handlers (they raise into the run's code); it takes the default action before they are let in.
        held = {getattr(signal, name) for name in ENDING_SIGNALS if hasattr(signal, name)}
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
        try:
            pid = os.fork()
        except OSError:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)
            for fd in (jobs_r, jobs_w, result_r, result_w):
                os.close(fd)
            return
        if pid == 0:
            try:
                for number in held:
                    signal.signal(number, signal.SIG_DFL)
                signal.pthread_sigmask(signal.SIG_SETMASK, previous)
                os.close(jobs_w)
                os.close(result_r)
                _child(jobs_r, result_w)  # never returns
            finally:
                os._exit(1)
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        os.close(jobs_r)
        os.close(result_w)
        self.pid, self._to_child, self._from_child = pid, jobs_w, result_r

    @property
    def running(self) -> bool:
        return self.pid is not None

    def draw(self, scenario, folder, data, formation, report: dict, snapshots: list) -> dict | None:
        """The figures drawn by the child; None if it could not draw them (then draw them here)."""
        if self.pid is None:
            return None
        try:
            payload = pickle.dumps((scenario, str(folder), data, formation, report, snapshots),
                                   protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:  # noqa: BLE001 - something in the run that does not pickle: draw in-process
            self.close()
            return None
        try:
            _write_all(self._to_child, payload)
        except OSError:  # the child has gone
            self.close()
            return None
        os.close(self._to_child)
        self._to_child = None
        answer = _read_all(self._from_child)
        status = self._wait()
        if status != _DRAWN or not answer:
            return None
        try:
            return pickle.loads(answer)
        except Exception:  # noqa: BLE001
            return None

    def _wait(self) -> int:
        for fd in (self._to_child, self._from_child):
            if fd is not None:
                os.close(fd)
        self._to_child = self._from_child = None
        pid, self.pid = self.pid, None
        if pid is None:
            return -1
        try:
            _, status = os.waitpid(pid, 0)
        except ChildProcessError:
            return -1
        return os.waitstatus_to_exitcode(status)

    def close(self) -> None:
        """End the child without drawing (an interrupted or failed run): at once, even while it
        is still importing matplotlib."""
        if self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGTERM)  # the child has the default action: it ends
            except OSError:
                pass
            self._wait()


def _child(jobs_r: int, result_w: int) -> None:
    """The forked process: import matplotlib, wait for the run's data, draw, answer, exit."""
    code = 1
    try:
        from testbed.loop import figures

        figures._plt()  # the import this process exists to take off the run's end
        payload = _read_all(jobs_r)
        if not payload:  # the parent closed the pipe without work: no figures
            code = 2
        else:
            scenario, folder, data, formation, report, snapshots = pickle.loads(payload)
            drawn = figures.write_run_figures(scenario, folder, data, formation, report, snapshots)
            _write_all(result_w, pickle.dumps(drawn))
            code = _DRAWN
    except BaseException:  # noqa: BLE001 - the parent draws what this could not
        code = 1
    finally:
        os._exit(code)
