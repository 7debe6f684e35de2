"""A command's start-up without the cyclic garbage collector.

Importing NumPy, numba, OpenCV and the testbed creates about 100 000 objects that live as long as
the process; while they are created the collector runs some 170 times, a full collection once,
and each of its passes goes through every object allocated so far: about 60 ms of a start-up of
0.6 s, for about 450 objects of garbage. So the command line (:mod:`testbed.cli`) pauses the
collector (:func:`pause`) while a command starts, and the run's loop
(:meth:`testbed.loop.runner.ClosedLoop.run`) or, for any other command, the command line just
before the command runs, turns it back on (:func:`resume`): the objects made so far are frozen
(``gc.freeze``: never scanned again, the little garbage among them kept), and the collector then
runs as usual. Nothing changes for code that imports the package and calls it (the collector is
then never paused).
"""

from __future__ import annotations

import gc

#: Allocations while paused beyond which :func:`resume` collects instead of freezing: a start-up
#: that compiled kernels in this process (a cold cache) makes garbage worth collecting.
FREEZE_LIMIT = 1_000_000

_paused = False


def pause() -> None:
    """Turn the collector off for a start-up (nothing if it is already off)."""
    global _paused
    if gc.isenabled():
        gc.disable()
        _paused = True


def resume() -> None:
    """Turn the collector back on if :func:`pause` turned it off; the objects made meanwhile
    are frozen (or collected, after a start-up that made very many)."""
    global _paused
    if not _paused:
        return
    _paused = False
    if gc.get_count()[0] > FREEZE_LIMIT:
        gc.collect()
    gc.freeze()
    gc.enable()
