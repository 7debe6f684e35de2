"""The render worker: calls run one at a time in submission order, on the worker or, when their
result is asked for before the worker has begun them, on the asking thread."""

import threading

import pytest

from testbed.loop.feeds import RenderWorker


def _recording_call(log, lock):
    def call(k):
        with lock:
            log.append(("start", k, threading.current_thread().name))
        with lock:
            log.append(("end", k))
        return k * 10
    return call


def _assert_in_order_and_never_overlapping(log, n):
    starts = [entry[1] for entry in log if entry[0] == "start"]
    assert starts == list(range(n))
    for i in range(0, len(log), 2):  # every start is followed by its own end
        assert log[i][0] == "start" and log[i + 1] == ("end", log[i][1])


def test_a_call_the_worker_has_not_begun_runs_on_the_asking_thread_in_order():
    log, lock = [], threading.Lock()
    worker = RenderWorker("test-render")
    hold = threading.Event()
    try:
        blocker = worker.submit(hold.wait, 5.0)  # keeps the worker busy: the next calls wait in the queue
        jobs = [worker.submit(_recording_call(log, lock), k) for k in range(3)]
        hold.set()
        assert blocker.result() is True
        assert [job.result() for job in jobs] == [0, 10, 20]
    finally:
        worker.shutdown()
    _assert_in_order_and_never_overlapping(log, 3)


class _StarvedWorker(RenderWorker):
    """A worker thread that stays asleep until ``wake`` is set (one without a processor)."""

    def __init__(self, *args):
        self.wake = threading.Event()
        super().__init__(*args)

    def _work(self):
        self.wake.wait(10.0)
        super()._work()


def test_the_asking_thread_takes_back_the_calls_a_sleeping_worker_has_not_begun():
    log, lock = [], threading.Lock()
    worker = _StarvedWorker("test-render")
    try:
        jobs = [worker.submit(_recording_call(log, lock), k) for k in range(3)]
        assert jobs[1].result() == 10  # job 0 first, then 1: both taken back
        assert [job.result() for job in jobs] == [0, 10, 20]
        assert worker.taken_back == 3
        later = worker.submit(_recording_call(log, lock), 3)
        worker.wake.set()  # the worker begins what is queued once it runs
        assert later.result() == 30
    finally:
        worker.wake.set()
        worker.shutdown()
    _assert_in_order_and_never_overlapping(log, 4)
    here = threading.current_thread().name
    assert [entry[2] for entry in log if entry[0] == "start"][:3] == [here] * 3


def test_an_error_reaches_whoever_collects_and_shutdown_drops_calls_not_begun():
    worker = RenderWorker("test-render")
    hold = threading.Event()

    def broken():
        raise ValueError("bad frame")

    failing = worker.submit(broken)
    with pytest.raises(ValueError, match="bad frame"):
        failing.result()
    busy = worker.submit(hold.wait, 5.0)
    while not (busy.done() or worker._running is busy):
        threading.Event().wait(0.001)
    dropped = worker.submit(lambda: 1)
    closer = threading.Thread(target=worker.shutdown)
    closer.start()
    hold.set()
    closer.join(5.0)
    assert not closer.is_alive() and not worker._thread.is_alive()
    assert busy.result() is True  # the running call finishes
    with pytest.raises(RuntimeError, match="shut down"):
        dropped.result()
    with pytest.raises(RuntimeError, match="shut down"):
        worker.submit(lambda: 1)


def test_a_signal_while_the_asking_thread_renders_an_earlier_frame_ends_the_run_at_once():
    # frames of two cameras are collected out of submission order: asking for the second makes
    # this thread render the first, and a signal's exception raised there must not wait in that
    # frame's result, which the ending run may never collect
    worker = _StarvedWorker("test-render")

    def interrupted():
        raise KeyboardInterrupt()

    try:
        first = worker.submit(interrupted)
        second = worker.submit(lambda: 2)
        with pytest.raises(KeyboardInterrupt):
            second.result()
        with pytest.raises(RuntimeError, match="cut short by a signal"):
            first.result()  # raised once only: a later collection does not end the run again
        assert not second.done()  # the run ended before the frame asked for was drawn
    finally:
        worker.wake.set()
        worker.shutdown()
