"""A renderer thread that runs without the interpreter: frames of a few robots drawn by one
compiled loop that never takes the GIL.

A render worker thread of Python (:class:`testbed.loop.feeds.RenderWorker`) takes the GIL at
least twice per frame: to pick up its job and to call the compiled frame, and again to box the
result. While the loop's thread runs Python, each of those hand-overs puts one thread to sleep
and wakes the other, and on a virtual machine a wake-up across processors costs 30-60 us of
processor time on each side (measured on the 2-core reference machine: 60 us per round trip of
two pipe wake-ups). At four of them per frame, rendering on a second thread saved nothing over
rendering inline: the loop's thread spent the render's time in hand-overs.

Here the worker thread enters :func:`serve` once and stays there. The loop's thread prepares a
frame's arguments as the renderer would (pool frame, landmark cards, the recycled output frame,
the noise offset), writes them into a job row and raises the count of frames posted (an atomic
store, :func:`publish`); the compiled loop, which yields its processor between frames and
sleeps on a pipe only after :data:`SPIN_NS` without one, draws the frame with
:func:`~testbed.camera.compositing.render_frame`, writes its result row and marks the row done
(an atomic store the loop's thread reads with :func:`load_at`). Neither side makes a system
call per frame while frames keep coming.

The frames are those of :meth:`Renderer.render_with_markers`, bit for bit: the same compiled
frame with the same arguments, and overlapping patches in the same painter's order. A frame
the compiled loop does not draw (its layers need a larger store), and the frames after it
until the server is idle, are drawn by the loop's thread through the renderer's own path, which
is why a frame's pixels depend only on its poses and index (:class:`~testbed.loop.feeds.RenderWorker`
relies on the same).

The server also measures a frame's tracked markers, when the loop's thread asks for it ahead
(:meth:`RenderServer.measure`): the localiser's compiled per-marker kernel
(:func:`testbed.vision.marker_measurement.measure_markers`) on the frame it drew, with the
tracking windows the localiser will use for it. It calls the very kernel the loop's thread
would call, through its address (:func:`_measure_at`), so its results are those of the
localiser's own call bit for bit, and nothing of it is compiled a second time into the server.
The loop's thread asks as soon as the frame before it has been located (the frames are drawn
about the camera latency earlier), and the localiser uses the result only if nothing it
depends on has changed since (:meth:`~testbed.vision.localiser.Localiser.locate`).

The server runs on Linux only (it calls the C library's ``read``, ``clock_gettime`` and
``sched_yield`` by name); elsewhere :meth:`RenderServer.for_vision` gives None and the frames go
to the Python worker thread.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import weakref

import numpy as np
from llvmlite import ir
from numba import carray, njit, types
from numba.core import cgutils
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic

from testbed.camera.compositing import SUBROWS, draw_frame, largest_patch, render_frame, standing_still
from testbed.camera.frame import Frame
from testbed.camera.render import BLUR_STEP_PX, MAX_SUBPOSES, PARALLEL_MIN_ROBOTS

#: Job rows: frames handed over and not yet collected (the loop holds two or three).
JOB_ROWS = 8
#: Restore rectangles a job row holds (a frame's patches: one per robot).
MAX_RECTS = PARALLEL_MIN_ROBOTS
#: How long (ns) the server waits for the next frame without sleeping: frames come every
#: 0.5-1 ms of a run, and a wake-up across processors costs tens of microseconds on each side.
#: It yields the processor meanwhile to any other thread ready to run.
SPIN_NS = 2_000_000
# The control words (int64): frames posted by the loop's thread, whether the server sleeps (on
# the wake pipe), whether it must stop, measurements posted and measurements done.
POSTED, SLEEPING, STOP, MEASURE_POSTED, MEASURE_DONE = range(5)
_CONTROL_WORDS = 5

# Job row (int64): what the loop's thread fills before it hands a frame over.
_J_OUT, _J_POOL, _J_CARDS, _J_WHOLE, _J_VALID, _J_RESUME, _J_OFFSET, _J_RESTORES = range(8)
_J_FIELDS = 8
# Result row (int64).
_R_STATUS, _R_RECTS, _R_T0, _R_T1 = range(4)
_R_FIELDS = 4
#: Result statuses: drawn; not drawn (the renderer's own path must draw it); skipped (not looked
#: at, as every frame after one not drawn until a job marked resume).
DRAWN, NOT_DRAWN, SKIPPED = 1, 2, 3

#: Tracked markers one measurement holds at most (a frame's robots, and a few more).
MAX_MEASURED = 32
# The measurement's integers (int64): the kernel's address, the job row and count of the frame
# it measures, its markers, the edge fit's rays, the code's bit errors allowed, the wide first
# windows, its status, its start and end (ns).
_M_ADDRESS, _M_ROW, _M_SEQUENCE, _M_COUNT, _M_RAYS, _M_BITS, _M_WIDE, _M_STATUS, _M_T0, _M_T1 = range(10)
_M_FIELDS = 10
# Its floats: the edge fit's least step, the least contrast, the least code margin.
_MF_STEP, _MF_CONTRAST, _MF_MARGIN = range(3)
#: Measurement statuses: measured; not measured (its frame was not drawn here).
MEASURED, NOT_MEASURED = 1, 2

_F8 = np.float64
_I8 = np.int64
_U1 = np.uint8
_B1 = np.bool_
#: The kinds (dtype, dimensions; 0 for a number) of the unchanging arguments of
#: :func:`~testbed.vision.marker_measurement.measure_markers`, as
#: :meth:`~testbed.vision.marker_measurement.PlaneMeasurer._fixed_arguments` gives them: the
#: calibration's, the pattern tables', and those after the least code margin. The server is
#: compiled for these (its arrays typed read-only), whatever arrays a run has; a run whose
#: arguments differ in kind measures on the loop's thread.
MEASURE_CALIBRATION = ((_F8, 2), (_F8, 1), (_F8, 2), (_F8, 2), (_F8, 2))
MEASURE_TABLES = ((_F8, 2), (_I8, 0), (_I8, 0), (_I8, 0), (_F8, 1), (_F8, 1), (_F8, 1), (_F8, 2), (_U1, 2),
                  (_I8, 1), (_I8, 1))
MEASURE_TAIL = ((_F8, 1), (_F8, 1), (_F8, 0), (_I8, 2), (_I8, 2), (_I8, 2), (_F8, 4), (_F8, 2), (_I8, 1),
                (_U1, 2), (_F8, 2), (_F8, 1), (_B1, 0))
#: What :func:`~testbed.vision.marker_measurement.measure_markers` returns.
MEASURE_RESULT = types.Tuple((types.Array(types.boolean, 1, "C"), types.Array(types.int64, 1, "C"),
                              types.Array(types.int64, 1, "C"), types.Array(types.float64, 2, "C"),
                              types.Array(types.float64, 1, "C"), types.Array(types.float64, 2, "C"),
                              types.Array(types.float64, 2, "C")))


def _syscall_codegen(name):
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [ir.IntType(32), ir.IntType(8).as_pointer(), ir.IntType(64)])
        fn = cgutils.get_or_insert_function(builder.module, fnty, name)
        return builder.call(fn, [builder.trunc(args[0], ir.IntType(32)),
                                 builder.inttoptr(args[1], ir.IntType(8).as_pointer()), args[2]])
    return codegen


@intrinsic
def _read(typingctx, fd, address, count):
    """``read(fd, address, count)``, by the C library's name (resolved when a kernel is loaded,
    so a cached kernel holds no address of this process)."""
    return types.int64(types.int64, types.int64, types.int64), _syscall_codegen("read")


@intrinsic
def _write(typingctx, fd, address, count):
    """``write(fd, address, count)``, as :func:`_read`."""
    return types.int64(types.int64, types.int64, types.int64), _syscall_codegen("write")


@intrinsic
def _clock(typingctx, clock_id, address):
    """``clock_gettime(clock_id, address)`` (a struct timespec: two int64)."""
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), ir.IntType(8).as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        result = builder.call(fn, [builder.trunc(args[0], ir.IntType(32)),
                                   builder.inttoptr(args[1], ir.IntType(8).as_pointer())])
        return builder.sext(result, ir.IntType(64))
    return types.int64(types.int64, types.int64), codegen


@intrinsic
def _atomic_load(typingctx, address):
    """The int64 at ``address``, loaded sequentially consistent (an atomic load)."""
    def codegen(context, builder, signature, args):
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        return builder.load_atomic(ptr, "seq_cst", 8)
    return types.int64(types.int64), codegen


@intrinsic
def _atomic_store(typingctx, address, value):
    """Store the int64 ``value`` at ``address``, sequentially consistent (an atomic store)."""
    def codegen(context, builder, signature, args):
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        builder.store_atomic(args[1], ptr, "seq_cst", 8)
        return context.get_dummy_value()
    return types.none(types.int64, types.int64), codegen


@intrinsic
def _sched_yield(typingctx):
    """``sched_yield()``: the processor to any other thread that is ready to run."""
    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(32), []), "sched_yield")
        return builder.sext(builder.call(fn, []), ir.IntType(64))
    return types.int64(), codegen


@njit(cache=True)
def publish(control, index, posted):
    """``control[index] = posted`` (a count of jobs posted) and then whether the server sleeps
    (``control[SLEEPING]``), both sequentially consistent: a server that is going to sleep either
    sees the new job or is seen sleeping (and is woken)."""
    _atomic_store(control.ctypes.data + 8 * index, posted)
    return _atomic_load(control.ctypes.data + 8 * SLEEPING)


@intrinsic
def _measure_at(typingctx, address, arguments):
    """The compiled :func:`~testbed.vision.marker_measurement.measure_markers` at ``address``
    called with the tuple ``arguments`` (:data:`MEASURE_RESULT`). The address is given when the
    server runs, so a cached server holds none, and the kernel is not compiled again into it. The
    arguments' kinds must be those the kernel at the address was compiled for (read-only arrays
    pass as the same structure as writable ones): :func:`measure_address` checks them."""
    def codegen(context, builder, signature, args):
        argument_types = signature.args[1].types
        function_type = context.call_conv.get_function_type(MEASURE_RESULT, argument_types)
        function = builder.inttoptr(args[0], function_type.as_pointer())
        values = [builder.extract_value(args[1], i) for i in range(len(argument_types))]
        status, result = context.call_conv.call_function(builder, function, MEASURE_RESULT, argument_types, values)
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return result
    return MEASURE_RESULT(address, arguments), codegen


@njit(cache=True)
def load_at(values, index):
    """``values[index]`` (int64), loaded sequentially consistent (what the server stored before
    it is visible after)."""
    return _atomic_load(values.ctypes.data + 8 * index)


@njit(cache=True)
def store_at(values, index, value):
    """``values[index] = value`` (int64), stored sequentially consistent."""
    _atomic_store(values.ctypes.data + 8 * index, value)


@intrinsic
def _bytes_at(typingctx, address):
    """The uint8 pointer at an address (for ``numba.carray``)."""
    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.uint8)))
    return types.CPointer(types.uint8)(types.int64), codegen


@intrinsic
def _int64s_at(typingctx, address):
    """The int64 pointer at an address (for ``numba.carray``)."""
    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.int64)))
    return types.CPointer(types.int64)(types.int64), codegen


@intrinsic
def _read_only(typingctx, array):
    """``array`` typed read-only: the renderer's pool frames are read-only arrays, and a kernel
    called with the types it was compiled for is not compiled again."""
    def codegen(context, builder, signature, args):
        return impl_ret_borrowed(context, builder, signature.return_type, args[0])
    return array.copy(readonly=True)(array), codegen


@njit(cache=True, nogil=True)
def _monotonic_ns(timespec):
    _clock(1, timespec.ctypes.data)  # CLOCK_MONOTONIC, the clock of time.perf_counter on Linux
    return timespec[0] * 1_000_000_000 + timespec[1]


@njit(cache=True, nogil=True)
def painter_order_of(camera_centre, robots_xy, lo, hi):
    """:func:`testbed.camera.render.painter_order` compiled (the same permutation, (N,) int64),
    for the server's frames whose patches overlap. The ties are broken the same way: depth rank
    by distance, the later in the list nearer at equal distance; overlapping pairs in row-major
    order, taken by the depth of their far robot, stably; the final order by place, then farther
    first."""
    n = robots_xy.shape[0]
    order = np.arange(n)
    pairs_far = np.empty(n * n, dtype=np.int64)
    pairs_near = np.empty(n * n, dtype=np.int64)
    d2 = np.empty(n)
    for i in range(n):
        dx = robots_xy[i, 0] - camera_centre[0]
        dy = robots_xy[i, 1] - camera_centre[1]
        d2[i] = dx * dx + dy * dy
    count = 0
    farther = False
    for i in range(n):
        for j in range(i + 1, n):
            if (lo[i, 0] < hi[j, 0] and lo[j, 0] < hi[i, 0] and lo[i, 1] < hi[j, 1] and lo[j, 1] < hi[i, 1]):
                if d2[j] > d2[i]:
                    pairs_far[count], pairs_near[count] = j, i
                    farther = True
                else:
                    pairs_far[count], pairs_near[count] = i, j
                count += 1
    if count == 0 or not farther:
        return order
    # Depth rank: 0 for the nearest; at equal distance the later in the list is nearer.
    by_distance = np.arange(n)
    for a in range(1, n):  # insertion sort by (d2, -index): stable and exact
        b = by_distance[a]
        c = a - 1
        while c >= 0 and (d2[by_distance[c]] > d2[b] or (d2[by_distance[c]] == d2[b] and by_distance[c] < b)):
            by_distance[c + 1] = by_distance[c]
            c -= 1
        by_distance[c + 1] = b
    rank = np.empty(n, dtype=np.int64)
    for k in range(n):
        rank[by_distance[k]] = k
    # Pairs by the depth of their far robot, stably (near before far).
    by_depth = np.arange(count)
    for a in range(1, count):
        b = by_depth[a]
        c = a - 1
        while c >= 0 and rank[pairs_far[by_depth[c]]] > rank[pairs_far[b]]:
            by_depth[c + 1] = by_depth[c]
            c -= 1
        by_depth[c + 1] = b
    place = np.arange(n)
    for k in range(count):
        f = pairs_far[by_depth[k]]
        m = pairs_near[by_depth[k]]
        if place[m] < place[f]:
            place[f] = place[m]
    # By place, then farther (higher rank) first.
    for a in range(1, n):
        b = order[a]
        c = a - 1
        while c >= 0 and (place[order[c]] > place[b] or (place[order[c]] == place[b] and rank[order[c]] < rank[b])):
            order[c + 1] = order[c]
            c -= 1
        order[c + 1] = b
    return order


@njit(cache=True, nogil=True)
def _measure(gray, ints, floats, inputs, outputs, calibration, tables, tail):
    """One measurement: :func:`~testbed.vision.marker_measurement.measure_markers` at
    ``ints[_M_ADDRESS]`` on ``gray`` for the ``ints[_M_COUNT]`` windows of ``inputs`` (centres
    (K, 2), shapes (K, 3), from_centre (K,), expected IDs (K,)), its results into ``outputs``
    (use, kind, ids, poses, confidence, pixels, shapes; K rows each)."""
    count = ints[_M_COUNT]
    centres_in, shapes_in, from_in, expected_in = inputs
    centres = np.empty((count, 2))
    shapes = np.empty((count, 3))
    from_centre = np.empty(count, dtype=np.bool_)
    expected = np.empty(count, dtype=np.int64)
    for i in range(count):
        centres[i, 0], centres[i, 1] = centres_in[i, 0], centres_in[i, 1]
        shapes[i, 0], shapes[i, 1], shapes[i, 2] = shapes_in[i, 0], shapes_in[i, 1], shapes_in[i, 2]
        from_centre[i] = from_in[i]
        expected[i] = expected_in[i]
    head = (gray, centres, shapes, from_centre, ints[_M_WIDE] != 0, expected, ints[_M_RAYS], floats[_MF_STEP])
    settings = (floats[_MF_CONTRAST], ints[_M_BITS], floats[_MF_MARGIN])
    use, kind, ids, found_poses, confidence, pixels, found_shapes = _measure_at(
        ints[_M_ADDRESS], head + calibration + tables + settings + tail)
    use_out, kind_out, ids_out, poses_out, confidence_out, pixels_out, shapes_out = outputs
    for i in range(count):
        use_out[i] = use[i]
        kind_out[i] = kind[i]
        ids_out[i] = ids[i]
        confidence_out[i] = confidence[i]
        for q in range(3):
            poses_out[i, q] = found_poses[i, q]
            shapes_out[i, q] = found_shapes[i, q]
        pixels_out[i, 0], pixels_out[i, 1] = pixels[i, 0], pixels[i, 1]


@njit(cache=True, nogil=True)
def serve(wake_fd, control, queue, done, jobs, restores, poses, results, result_rects, n, height, row_length,
          card_bytes, card_rects, card_offsets, work, background, side, gain_white, textures, reaches, slots,
          list_order, ids, half_sizes, camera_matrix, distortion, rotation, tvec, circle, marker_height, top_height,
          texel, margin, width, height_px, motion_blur, radius_px, taps, last_start, last_end, last_ids, capacity,
          alpha_store, colour_store, unit, variance_read, variance_shot, output_lut, max_subposes, subrows,
          camera_centre, spin_ns, measure_calibration, measure_tables, measure_tail, measure_ints, measure_floats,
          measure_inputs, measure_outputs):
    """Serve frames until ``control[STOP]`` (returns the number of frames drawn) or a closed
    wake pipe (-1).

    The q-th frame posted (``control[POSTED]`` > q) is job j = ``queue[q % J]``: its row of
    ``jobs`` (J, K) int64, its restore rectangles ``restores[j]`` (MAX_RECTS, 4) and its poses
    ``poses[j]`` (2, n, 3) float64 (start, end). The frame is drawn by
    :func:`~testbed.camera.compositing.render_frame` into the output frame at the row's address
    ((``height``, ``row_length``) uint8) over its pool frame, with its landmark cards
    (``card_bytes`` uint8); its row of ``results`` (J, 4) int64 and the rectangles drawn
    ``result_rects[j]`` (MAX_RECTS, 4) are written, then ``done[j] = q + 1``. The other
    arguments are the renderer's, as :meth:`~testbed.camera.render.Renderer.render_with_markers`
    passes them (``max_subposes`` and ``subrows`` as arguments, not constants: with the types of
    that call, the frame's kernels are the ones compiled for it).

    Between frames the server yields the processor for up to ``spin_ns``, then sleeps on a read
    of ``wake_fd`` with ``control[SLEEPING]`` set (the loop's thread writes a byte when it posts
    a frame and sees it set).

    A frame whose patches overlap is drawn as the renderer's own path draws it: its robots in
    painter's order (:func:`painter_order_of`, about ``camera_centre`` (3,)), the layers of robots
    standing where they stood reused. Once a frame is not drawn (its patches need a larger layer
    store than ``capacity``), every later frame is skipped until a job marked resume: the
    renderer's own path draws them, on the loop's thread, while this waits.

    The m-th measurement posted (``control[MEASURE_POSTED]`` >= m) is taken before the next
    frame once its frame (the ``measure_ints[_M_SEQUENCE]``-th posted) is drawn: :func:`_measure`
    with the unchanging arguments ``measure_calibration``, ``measure_tables`` and
    ``measure_tail``; then ``measure_ints[_M_STATUS]`` and ``control[MEASURE_DONE] = m``. A
    frame not drawn here is not measured (:data:`NOT_MEASURED`).
    """
    buffer = np.zeros(64, dtype=np.uint8)
    timespec = np.zeros(2, dtype=np.int64)
    words = control.ctypes.data
    valid = False
    stopped = False
    drawn_count = 0
    taken = 0
    rows = queue.shape[0]
    measured = 0
    idle_since = _monotonic_ns(timespec)
    while True:
        if _atomic_load(words + 8 * MEASURE_POSTED) > measured and taken >= measure_ints[_M_SEQUENCE]:
            measured += 1
            measure_ints[_M_T0] = _monotonic_ns(timespec)
            row = measure_ints[_M_ROW]
            if results[row, _R_STATUS] == DRAWN and done[row] == measure_ints[_M_SEQUENCE]:
                gray = carray(_bytes_at(jobs[row, _J_OUT]), (height, row_length))
                _measure(gray, measure_ints, measure_floats, measure_inputs, measure_outputs, measure_calibration,
                         measure_tables, measure_tail)
                measure_ints[_M_STATUS] = MEASURED
            else:
                measure_ints[_M_STATUS] = NOT_MEASURED
            idle_since = _monotonic_ns(timespec)
            measure_ints[_M_T1] = idle_since
            _atomic_store(words + 8 * MEASURE_DONE, measured)
            continue
        if _atomic_load(words + 8 * POSTED) <= taken:
            if _atomic_load(words + 8 * STOP) != 0:
                return drawn_count
            if _monotonic_ns(timespec) - idle_since < spin_ns:
                _sched_yield()
                continue
            _atomic_store(words + 8 * SLEEPING, 1)
            if (_atomic_load(words + 8 * POSTED) <= taken and _atomic_load(words + 8 * MEASURE_POSTED) <= measured
                    and _atomic_load(words + 8 * STOP) == 0):
                if _read(wake_fd, buffer.ctypes.data, 64) <= 0:
                    return -1
            _atomic_store(words + 8 * SLEEPING, 0)
            idle_since = _monotonic_ns(timespec)
            continue
        j = queue[taken % rows]
        taken += 1
        job = jobs[j]
        result = results[j]
        result[_R_T0] = _monotonic_ns(timespec)
        if job[_J_RESUME] != 0:
            stopped = False
            valid = job[_J_VALID] != 0
        finite = True
        for i in range(n):
            for q in range(3):
                finite = finite and math.isfinite(poses[j, 0, i, q]) and math.isfinite(poses[j, 1, i, q])
        if stopped:
            result[_R_STATUS] = SKIPPED
            result[_R_RECTS] = 0
        elif not finite:  # the renderer's own path says what is wrong with the poses
            result[_R_STATUS] = NOT_DRAWN
            result[_R_RECTS] = 0
            stopped = True
        else:
            out = carray(_bytes_at(job[_J_OUT]), (height, row_length))
            pool = _read_only(carray(_bytes_at(job[_J_POOL]), (height, row_length)))
            cards = carray(_bytes_at(job[_J_CARDS]), (card_bytes,))
            restore = carray(_int64s_at(restores.ctypes.data + 8 * 4 * MAX_RECTS * j), (job[_J_RESTORES], 4))
            rendered = render_frame(
                out, pool, job[_J_WHOLE] != 0, restore, cards, card_rects, card_offsets, work, background, side,
                gain_white, textures, reaches, slots, list_order, poses[j, 0], poses[j, 1], ids, half_sizes,
                camera_matrix, distortion, rotation, tvec, circle, marker_height, top_height, texel, margin, width,
                height_px, motion_blur, radius_px, BLUR_STEP_PX, max_subposes, taps, subrows, last_start, last_end,
                last_ids, valid, capacity, alpha_store, colour_store, unit, job[_J_OFFSET], variance_read,
                variance_shot, output_lut)
            if rendered[0]:
                rects = rendered[8]
                m = min(rects.shape[0], MAX_RECTS)
                for r in range(m):
                    for q in range(4):
                        result_rects[j, r, q] = rects[r, q]
                result[_R_RECTS] = m if rects.shape[0] <= MAX_RECTS else -1
                result[_R_STATUS] = DRAWN
                valid = True
                drawn_count += 1
            else:
                counts, lo, hi, hulls, hull_sizes, maps, rects = rendered[2:9]
                if rendered[1] and largest_patch(lo, hi) <= capacity and n * capacity <= alpha_store.shape[0] \
                        and rects.shape[0] <= MAX_RECTS:
                    start, end = poses[j, 0], poses[j, 1]
                    mid = np.empty((n, 2))
                    for i in range(n):
                        for q in range(2):
                            mid[i, q] = start[i, q] + 0.5 * (end[i, q] - start[i, q])
                    order = painter_order_of(camera_centre, mid, lo, hi)
                    reuse = standing_still(ids, start, end, last_ids, last_start, last_end, valid)
                    draw_frame(out, pool, job[_J_WHOLE] != 0, restore, cards, card_rects, card_offsets, work,
                               background, side, gain_white, textures, reaches, slots, order, counts, lo, hi, hulls,
                               hull_sizes, maps, taps, subrows, reuse, capacity, alpha_store, colour_store, rects,
                               unit, job[_J_OFFSET], variance_read, variance_shot, output_lut)
                    for r in range(rects.shape[0]):
                        for q in range(4):
                            result_rects[j, r, q] = rects[r, q]
                    result[_R_RECTS] = rects.shape[0]
                    result[_R_STATUS] = DRAWN
                    valid = True
                    drawn_count += 1
                else:
                    result[_R_STATUS] = NOT_DRAWN
                    result[_R_RECTS] = 0
                    stopped = True
        idle_since = _monotonic_ns(timespec)
        result[_R_T1] = idle_since
        _atomic_store(done.ctypes.data + 8 * j, taken)


def _keep_as_it_was(kept, whole: bool, slot: int, restore) -> None:
    """Give a recycled frame back the state :meth:`Renderer._output_frame` found it in (it was
    not drawn into): its pool slot and the patches it differs from that pool frame by."""
    if kept is not None and not whole:
        kept[1], kept[2] = slot, restore


class ServerError(RuntimeError):
    """The render server's compiled loop raised: the frames it had are lost."""


class Measurement:
    """A frame's tracked markers measured by the server: ``request`` (the
    :class:`~testbed.vision.localiser.TrackingRequest` it answers), ``arrays`` (what
    :func:`~testbed.vision.marker_measurement.measure_markers` returned, K rows each) and
    ``seconds`` (how long the server took, wall time on its thread)."""

    __slots__ = ("request", "arrays", "seconds")

    def __init__(self, request, arrays: tuple, seconds: float) -> None:
        self.request, self.arrays, self.seconds = request, arrays, seconds


def _stand_in(kind):
    dtype, ndim = kind
    if ndim == 0:
        return dtype(0).item()
    array = np.zeros((0,) * ndim, dtype=dtype)
    array.flags.writeable = False
    return array


def served_arguments(fixed: tuple) -> tuple | None:
    """A measurer's unchanging arguments (calibration, tables, tail) as the server is compiled for
    them: arrays as read-only views, numbers as Python numbers; None if any is not of its kind."""
    served = []
    for values, spec in zip(fixed, (MEASURE_CALIBRATION, MEASURE_TABLES, MEASURE_TAIL)):
        if len(values) != len(spec):
            return None
        part = []
        for value, (dtype, ndim) in zip(values, spec):
            if ndim == 0:
                if isinstance(value, np.ndarray) or not np.isscalar(value):
                    return None
                part.append(int(value) if dtype is _I8 else bool(value) if dtype is _B1 else float(value))
                continue
            if (not isinstance(value, np.ndarray) or value.dtype != dtype or value.ndim != ndim
                    or not value.flags.c_contiguous):
                return None
            view = value.view()
            view.flags.writeable = False
            part.append(view)
        served.append(tuple(part))
    return tuple(served)


def measure_address(measurer, served: tuple) -> int:
    """The address of the compiled :func:`~testbed.vision.marker_measurement.measure_markers` that
    ``measurer`` calls when tracking (arguments of the kinds it passes), or -1 if it has not been
    compiled or loaded yet or takes arguments that the server's call would not pass as it does."""
    from numba import typeof

    from testbed.vision.marker_measurement import measure_markers

    calibration, tables_arguments, tail = measurer._fixed_arguments()
    head = (typeof(np.zeros((1, 1), np.uint8)), typeof(np.zeros((1, 2))), typeof(np.zeros((1, 3))),
            typeof(np.zeros(1, np.bool_)), types.boolean, typeof(np.zeros(1, np.int64)), types.int64,
            types.float64)
    settings = (types.float64, types.int64, types.float64)
    own = (head + tuple(typeof(v) for v in calibration) + tuple(typeof(v) for v in tables_arguments) + settings
           + tuple(typeof(v) for v in tail))
    served_types = (head + tuple(typeof(v) for v in served[0]) + tuple(typeof(v) for v in served[1]) + settings
                    + tuple(typeof(v) for v in served[2]))
    compiled = measure_markers.overloads.get(own)
    if compiled is None or compiled.signature.return_type != MEASURE_RESULT or len(own) != len(served_types):
        return -1
    for a, b in zip(own, served_types):
        same = (a.dtype == b.dtype and a.ndim == b.ndim and a.layout == b.layout if isinstance(a, types.Array)
                and isinstance(b, types.Array) else a == b)
        if not same:
            return -1
    address = int(compiled.library.get_pointer_to_function(compiled.fndesc.llvm_func_name) or 0)
    return address if address > 0 else -1


class _Job:
    """A frame handed to a :class:`RenderServer`; ``result()`` gives ``(Frame, seconds)``."""

    __slots__ = ("server", "call", "exposure", "poses_start", "poses_end", "row", "sequence", "out", "kept", "slot",
                 "restore", "keep", "value", "error", "collected", "measure_request")

    def __init__(self, server, call, exposure, poses_start, poses_end) -> None:
        self.server = server
        self.call = call
        self.exposure = exposure
        self.poses_start = poses_start
        self.poses_end = poses_end
        self.row = -1  # the job row, or -1: drawn by the asking thread when collected
        self.sequence = 0  # the server's count of frames taken once it has taken this one
        self.out = self.kept = self.keep = self.restore = None
        self.slot = -1
        self.value = None
        self.error: BaseException | None = None
        self.collected = False
        self.measure_request = None

    def done(self) -> bool:
        return self.collected or self.row < 0 or self.server._is_finished(self)

    def result(self):
        if not self.collected:
            self.collected = True
            try:
                self.value = self.server._collect(self)
            except BaseException as error:  # noqa: BLE001 - kept for a second call, as a future does
                self.error = error
        if self.error is not None:
            raise self.error
        return self.value


class RenderServer:
    """Renders a :class:`~testbed.loop.rendered.RenderedVision`'s frames on a thread that runs
    compiled code only (see the module's docstring).

    The interface is :class:`~testbed.loop.feeds.RenderWorker`'s: ``submit(call, exposure,
    poses_start, poses_end)`` -> a job with ``result()`` -> ``(Frame, seconds)`` and ``done()``;
    ``shutdown()``. ``call`` is the vision's ``render``: the asking thread runs it at collection
    for a frame the server could not take (no free job row, a frame the compiled path did not
    draw, the renderer's arrays replaced), once the server is idle.

    Use :meth:`for_vision`, which gives None where the server cannot draw the frames (JPEG
    output, crowded frames, a renderer without the compiled frame).
    """

    def __init__(self, vision, measure: bool = True) -> None:
        self.vision = vision
        self.renderer = vision.camera.renderer
        self.ids = np.asarray(vision.marker_ids, dtype=np.int64).reshape(-1)
        self._ids_key = self.ids.tobytes()  # (the renderer's key of its texture slots for these robots)
        self.n = len(self.ids)
        r = self.renderer
        self._shape = ((r.camera.height, r.camera.width) if r.channels == 1
                       else (r.camera.height, r.camera.width, r.channels))
        self._control = np.zeros(_CONTROL_WORDS, dtype=np.int64)
        self._queue = np.zeros(JOB_ROWS, dtype=np.int64)
        self._done = np.zeros(JOB_ROWS, dtype=np.int64)
        self._jobs = np.zeros((JOB_ROWS, _J_FIELDS), dtype=np.int64)
        self._restores = np.zeros((JOB_ROWS, MAX_RECTS, 4), dtype=np.int64)
        self._poses = np.zeros((JOB_ROWS, 2, self.n, 3))
        self._results = np.zeros((JOB_ROWS, _R_FIELDS), dtype=np.int64)
        self._result_rects = np.zeros((JOB_ROWS, MAX_RECTS, 4), dtype=np.int64)
        self._posted = 0
        self._free = list(range(JOB_ROWS - 1, -1, -1))
        self._outstanding: dict[int, _Job] = {}
        self._addresses: dict[int, tuple] = {}  # id(array) -> (array, address) of the pool frames and cards
        self._frame_addresses: dict[int, tuple] = {}  # id(frame) -> (weak reference, address)
        self._stopped = False  # a frame came back not drawn or skipped: no new jobs until idle
        self._renderer_used = True  # the renderer's own path ran (or nothing yet): check its arrays
        self._resume = True
        self._thread: threading.Thread | None = None
        self._arrays: tuple | None = None  # the renderer's arrays the running server was given
        self._wake: tuple[int, int] | None = None  # the wake pipe (read end, write end)
        self._failure: BaseException | None = None
        self._closed = False
        #: Frames drawn by the asking thread (the server could not take them).
        self.taken_back = 0
        # The measurements (see measure()): the localiser whose tracked markers are measured,
        # its measurer and the kernel's address (None: not looked up yet, -1: none for it), the
        # buffers the server reads and writes, and the job whose frame is being measured.
        self._localiser = getattr(vision, "localiser", None) if measure else None
        self._measurer = None
        self._measure_address: int | None = None
        self._measure_fixed: tuple | None = None
        self._measure_ints = np.zeros(_M_FIELDS, dtype=np.int64)
        self._measure_floats = np.zeros(3)
        self._measure_inputs = (np.zeros((MAX_MEASURED, 2)), np.zeros((MAX_MEASURED, 3)),
                                np.zeros(MAX_MEASURED, dtype=np.bool_), np.zeros(MAX_MEASURED, dtype=np.int64))
        self._measure_outputs = (np.zeros(MAX_MEASURED, dtype=np.bool_), np.zeros(MAX_MEASURED, dtype=np.int64),
                                 np.zeros(MAX_MEASURED, dtype=np.int64), np.zeros((MAX_MEASURED, 3)),
                                 np.zeros(MAX_MEASURED), np.zeros((MAX_MEASURED, 2)), np.zeros((MAX_MEASURED, 3)))
        self._measures_posted = 0
        self._measuring: _Job | None = None
        #: Measurements the server made (:meth:`measure`).
        self.measured_here = 0

    @classmethod
    def for_vision(cls, vision, measure: bool = True) -> "RenderServer | None":
        camera = getattr(vision, "camera", None)
        renderer = getattr(camera, "renderer", None)
        ids = getattr(vision, "marker_ids", None)
        if not sys.platform.startswith("linux"):
            return None
        if renderer is None or ids is None or not hasattr(renderer, "render_with_markers"):
            return None
        n = len(ids)
        if not (0 < n < PARALLEL_MIN_ROBOTS) or renderer.effects.jpeg_quality > 0 or not renderer.recycle_frames:
            return None
        return cls(vision, measure)

    # -- the loop's side ----------------------------------------------------------------------

    def submit(self, call, exposure, poses_start, poses_end) -> _Job:
        if self._closed:
            raise RuntimeError("the render server has been shut down")
        job = _Job(self, call, exposure, poses_start, poses_end)
        if self._failure is None:
            self._hand_over(job)
        return job

    def _renderer_arrays(self) -> tuple:
        """The renderer's arrays that its own path may replace (new robots' textures, a larger
        layer store, the last poses' arrays): the server holds those it started with."""
        r = self.renderer
        return (r._texture_stack, r._texture_reach, r._last_start, r._last_end, r._last_ids_array,
                r._layer_alpha, r._layer_colour, r._layer_capacity, r._last_slots)

    def _frame_address(self, frame: np.ndarray) -> int:
        """An output frame's address, kept beside a weak reference: a reference held here would
        keep the renderer from drawing into the frame again (it counts references)."""
        addresses = self._frame_addresses
        kept = addresses.get(id(frame))
        if kept is None or kept[0]() is not frame:
            if len(addresses) >= 64:  # (frames held elsewhere make new ones: forget those gone)
                for key in [key for key, (ref, _) in addresses.items() if ref() is None]:
                    del addresses[key]
            kept = (weakref.ref(frame), frame.ctypes.data)
            addresses[id(frame)] = kept
        return kept[1]

    def _address(self, array: np.ndarray) -> int:
        kept = self._addresses.get(id(array))
        if kept is None or kept[0] is not array:
            kept = (array, array.ctypes.data)
            self._addresses[id(array)] = kept
        return kept[1]

    def _hand_over(self, job: _Job) -> None:
        """Give ``job`` a job row and post it, or leave it to be drawn at collection."""
        if self._stopped:
            if self._outstanding:
                return
            self._stopped = False
            self._resume = True
        if not self._free:
            return
        r = self.renderer
        n = self.n
        start = np.asarray(job.poses_start, dtype=float)
        end = np.asarray(job.poses_end, dtype=float)
        if start.shape != (n, 3) or end.shape != (n, 3):
            return  # (the renderer's own path checks the poses and says what is wrong; the server
            #          leaves it poses that are not finite)
        k = job.exposure.index
        if self._renderer_used:  # only the renderer's own path changes its arrays
            if r._last_slots is None or r._last_ids != self._ids_key or r._last_start.shape != start.shape:
                if self._outstanding:
                    return
                self._prepare_renderer()
            arrays = self._renderer_arrays()
            if self._arrays is None or any(a is not b for a, b in zip(arrays, self._arrays)):
                if self._outstanding:
                    return
                self._restart(arrays)
            self._renderer_used = False
        pool = r.noisy_background(k)
        cards = r._landmark_cards(k)
        slot = int(k) % r.background_pool_size
        out, whole, restore, kept = r._output_frame(slot)
        if len(restore) > MAX_RECTS:
            _keep_as_it_was(kept, whole, slot, restore)
            return
        row = self._free.pop()
        values = self._jobs[row]
        values[_J_OUT] = self._frame_address(out)
        values[_J_POOL] = self._address(pool)
        values[_J_CARDS] = self._address(cards)
        values[_J_WHOLE] = whole
        values[_J_VALID] = r._last_valid
        values[_J_RESUME] = self._resume
        values[_J_OFFSET] = r._noise.offset(k) if r._noise is not None else 0
        values[_J_RESTORES] = len(restore)
        if len(restore):
            self._restores[row, :len(restore)] = restore
        self._poses[row, 0] = start
        self._poses[row, 1] = end
        self._resume = False
        job.row, job.out, job.kept, job.slot, job.keep = row, out, kept, slot, (pool, cards)
        job.restore = restore if not whole else None
        job.sequence = self._posted + 1
        self._outstanding[row] = job  # (before the post: the job holds the frames the server draws into)
        self._queue[self._posted % JOB_ROWS] = row
        self._posted += 1
        if publish(self._control, POSTED, self._posted):
            self._wake_up()

    # -- measurements -------------------------------------------------------------------------

    def measure(self, job: _Job, request) -> bool:
        """Have the server measure ``job``'s frame for ``request`` (a
        :class:`~testbed.vision.localiser.TrackingRequest`) once it has drawn it; the result is
        taken with :meth:`measured`. One measurement at a time. Returns whether it was posted:
        not when the server does not hold the frame, measures for another calibration, or the
        kernel for these arguments is not compiled yet (the localiser then measures itself)."""
        if (self._measuring is not None or job.row < 0 or job.collected or self._failure is not None
                or self._closed or self._stopped or self._thread is None or request.measurer is not self._measurer
                or load_at(self._control, POSTED) < job.sequence):  # (a hand-over cut short)
            return False
        count = len(request.centres)
        if not 0 < count <= MAX_MEASURED:
            return False
        if self._measure_address is None:
            self._measure_address = measure_address(self._measurer, self._measure_fixed)
        if self._measure_address <= 0:
            return False
        ints, floats = self._measure_ints, self._measure_floats
        centres, shapes, from_centre, expected = self._measure_inputs
        centres[:count] = request.centres
        shapes[:count] = request.shapes
        from_centre[:count] = False
        expected[:count] = request.expected_ids
        rays, min_contrast, max_bit_errors, min_code_margin = request.measured_with
        ints[_M_ADDRESS] = self._measure_address
        ints[_M_ROW], ints[_M_SEQUENCE], ints[_M_COUNT] = job.row, job.sequence, count
        ints[_M_RAYS], ints[_M_BITS], ints[_M_WIDE] = rays, max_bit_errors, 1
        ints[_M_STATUS] = 0
        floats[_MF_STEP] = 0.5 * min_contrast
        floats[_MF_CONTRAST] = min_contrast
        floats[_MF_MARGIN] = min_code_margin
        self._measuring = job
        job.measure_request = request
        self._measures_posted += 1
        if publish(self._control, MEASURE_POSTED, self._measures_posted):
            self._wake_up()
        return True

    def measured(self, job: _Job):
        """The measurement of ``job``'s frame (a :class:`Measurement`), or None if none was
        posted for it or its frame was not drawn by the server."""
        if self._measuring is not job:
            return None
        self._wait_measured()
        self._measuring = None  # (only now: the server has read the inputs)
        request, job.measure_request = job.measure_request, None
        ints = self._measure_ints
        if ints[_M_STATUS] != MEASURED:
            return None
        count = int(ints[_M_COUNT])
        self.measured_here += 1
        return Measurement(request, tuple(a[:count].copy() for a in self._measure_outputs),
                           (ints[_M_T1] - ints[_M_T0]) * 1e-9)

    def _wait_measured(self) -> None:
        while load_at(self._control, MEASURE_DONE) != self._measures_posted:
            if self._failure is not None or self._thread is None or not self._thread.is_alive():
                raise ServerError(f"the render server stopped before its measurement: {self._failure!r}") \
                    from self._failure
            os.sched_yield()

    def _measure_arguments(self) -> tuple:
        """The unchanging arguments the server is started with: the localiser's measurer's, typed
        as :data:`MEASURE_CALIBRATION`, :data:`MEASURE_TABLES` and :data:`MEASURE_TAIL` (read-only
        arrays), or stand-ins of those kinds when it has none (no measurements then)."""
        self._measurer = None
        self._measure_address = -1
        # (the windows' measurer: tracking_measurer where the localiser has one)
        plane_measurer = getattr(self._localiser, "tracking_measurer", None) or getattr(self._localiser,
                                                                                          "plane_measurer", None)
        # (a frame of one channel is the image the localiser reads: its own array)
        gray = self.renderer.channels == 1 and self.renderer._out_shape[1] == self.renderer.camera.width
        measurer = plane_measurer() if plane_measurer is not None and gray else None
        fixed = None if measurer is None else served_arguments(measurer._fixed_arguments())
        if fixed is None:
            return tuple(tuple(_stand_in(kind) for kind in spec)
                         for spec in (MEASURE_CALIBRATION, MEASURE_TABLES, MEASURE_TAIL))
        self._measurer, self._measure_fixed, self._measure_address = measurer, fixed, None
        return fixed

    def _prepare_renderer(self) -> None:
        """What :meth:`Renderer.render_with_markers` sets up before the first compiled frame."""
        r = self.renderer
        r._robot_slots(self.ids)
        if r._last_start.shape != (self.n, 3):
            r._last_start, r._last_end = np.empty((self.n, 3)), np.empty((self.n, 3))
            r._last_ids_array, r._last_valid = np.empty(self.n, dtype=int), False
        r.reserve_layer_store(self.n)

    def _restart(self, arrays: tuple) -> None:
        """(Re)start the server thread with the renderer's current arrays (nothing outstanding)."""
        self._stop_thread()
        r = self.renderer
        if self._wake is None:
            self._wake = os.pipe()
            os.set_blocking(self._wake[1], False)  # a full pipe wakes the server as well as one more byte
        store_at(self._control, STOP, 0)
        slots, half, list_order = r._last_slots
        k_mat, dist, rot, tvec = r._camera_arrays
        unit, _, variance_read, variance_shot = r._noise_arguments(0)
        height, row_length = r._out_shape
        args = (self._wake[0], self._control, self._queue, self._done, self._jobs, self._restores, self._poses,
                self._results, self._result_rects, self.n, height, row_length, int(r._card_offsets[-1]),
                r._landmark_rects, r._card_offsets, r._work16, r._background16, r._side, r._gain_white2d,
                r._texture_stack, r._texture_reach, slots, list_order, self.ids, half, k_mat, dist, rot, tvec,
                r._body_circle, r.marker_height, r.top_height, r._texel, r._margin, r.camera.width, r.camera.height,
                r.effects.motion_blur, r.scene.body.radius / r._texel, r._blur_taps, r._last_start, r._last_end,
                r._last_ids_array, r._layer_capacity, r._layer_alpha, r._layer_colour, unit, variance_read,
                variance_shot, r._output_lut, MAX_SUBPOSES, SUBROWS,
                np.asarray(r._camera_centre, dtype=float).reshape(-1), SPIN_NS, *self._measure_arguments(),
                self._measure_ints, self._measure_floats, self._measure_inputs, self._measure_outputs)
        # The server counts the frames it takes, and its measurements, from zero.
        self._posted = 0
        store_at(self._control, POSTED, 0)
        self._done[:] = 0
        self._measures_posted = 0
        store_at(self._control, MEASURE_POSTED, 0)
        store_at(self._control, MEASURE_DONE, 0)
        self._measuring = None
        self._arrays = arrays
        self._resume = True
        self._thread = threading.Thread(target=self._serve, args=args, name="render-server", daemon=True)
        self._thread.start()

    def _wake_up(self) -> None:
        try:
            os.write(self._wake[1], b"\0")
        except BlockingIOError:
            pass

    def _serve(self, *args) -> None:
        # Signals are for the main thread: one delivered here would cut the server's sleep short.
        signal.pthread_sigmask(signal.SIG_BLOCK, signal.valid_signals())
        try:
            if serve(*args) < 0:
                self._failure = ServerError("the render server's wake pipe was closed")
        except BaseException as error:  # noqa: BLE001 - reported to the loop's thread, which raises it
            self._failure = error

    def _is_finished(self, job: _Job) -> bool:
        return load_at(self._done, job.row) == job.sequence

    def _wait_for(self, job: _Job) -> None:
        """Wait until the server has drawn ``job`` (yielding the processor meanwhile)."""
        done, row, sequence = self._done, job.row, job.sequence
        if load_at(self._control, POSTED) < sequence:
            raise ServerError(f"frame {job.exposure.index} was never handed to the render server "
                              "(its hand-over was interrupted)")
        while load_at(done, row) != sequence:
            if self._failure is not None or self._thread is None or not self._thread.is_alive():
                raise ServerError(f"the render server stopped before drawing frame {job.exposure.index}: "
                                  f"{self._failure!r}") from self._failure
            os.sched_yield()

    def _wait_idle(self) -> None:
        for job in list(self._outstanding.values()):
            self._wait_for(job)
        if self._thread is not None:
            self._wait_measured()

    def _collect(self, job: _Job):
        if job.row < 0:
            return self._draw_here(job)
        row = job.row
        self._wait_for(job)
        if self._measuring is job:  # (the server reads the frame's row and pixels until it is done)
            self._wait_measured()
        del self._outstanding[row]
        self._free.append(row)
        values = self._results[row]
        status = int(values[_R_STATUS])
        out, kept, slot, restore = job.out, job.kept, job.slot, job.restore
        job.out = job.kept = job.keep = job.restore = None
        if status != DRAWN or values[_R_RECTS] < 0:
            if status != DRAWN:  # the server did not touch the frame: it can be drawn into again
                _keep_as_it_was(kept, restore is None, slot, restore)
            del out
            self._stopped = True
            return self._draw_here(job)
        m = int(values[_R_RECTS])
        rects = self._result_rects[row, :m].copy()
        if kept is not None:
            kept[1], kept[2] = slot, rects
        self.renderer._last_valid = True
        exposure = job.exposure
        frame = Frame(out.reshape(self._shape), exposure.t_exposure, exposure.t_ready, exposure.index,
                      exposure.duration)
        return frame, (values[_R_T1] - values[_R_T0]) * 1e-9

    def _draw_here(self, job: _Job):
        """Draw ``job`` on this thread by the renderer's own path, once the server is idle."""
        self._wait_idle()
        self.taken_back += 1
        self._renderer_used = True
        call, job.call = job.call, None
        return call(job.exposure, job.poses_start, job.poses_end)

    def _stop_thread(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None and thread.is_alive():
            store_at(self._control, STOP, 1)
            self._wake_up()
            thread.join()

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        """Stop the server once the frame it is drawing is done; frames not collected are
        dropped (their ``result()`` raises). ``wait`` and ``cancel_futures`` are accepted for
        the executor's interface."""
        if self._closed:
            return
        self._closed = True
        self._stop_thread()
        for job in self._outstanding.values():
            if not job.collected:
                job.collected = True
                job.error = RuntimeError("the render was dropped: the render server was shut down")
            job.out = job.kept = job.keep = None
        self._outstanding.clear()
        if self._wake is not None:
            for fd in self._wake:
                os.close(fd)
            self._wake = None
