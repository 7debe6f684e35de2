"""Compiled kernel of one whole run of the delayed single-integrator network (paper Section IV).

Steps, in one loop, everything :func:`testbed.control.simulation.simulate` does with NumPy each
control step: the predictor's integral term (eq. 3: Zhong's chain, the exact sampled sum or the
naive quadrature), the neighbourhood signal ``L y`` (eqs. 5 / 11), the fixed-time feedback, the
formation feed-forward, the plant of eq. 1 with per-robot delays, recording and the divergence
check. The per-step work of a 6-robot run is a few hundred floating-point operations, so NumPy's
per-call overhead (about 15 calls a step) dominated; here it is gone.

The arithmetic follows the NumPy path operation for operation (same running sums, same order of
terms in the integrals); only the order of terms inside the matrix products may differ, which
changes results at the rounding level (tests pin the two paths against each other).

Arrays: lap (N, N) dense; x (N, d) state, updated in place; gather (steps, N) flat index
``row * N + robot`` into the plant's input history of ``history_length + 1`` rows (the last one
stays zero: inputs from before the start); offsets, feed_forward (steps, N, d) formation
``F(t + lead)`` and ``dF/dt(t + lead)`` per step (ignored unless ``has_formation``);
zhong_matrix (S+1, S+1) with zhong_last (S+1,) the last non-zero column of each row's state part;
naive_lags (K,) int, naive_weights (K,); t_rec (R,), x_rec, u_rec (R, N, d) outputs;
diverged_at (d,) NaN-filled, updated in place.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from testbed.control.fixed_time_feedback import fixed_time_feedback

#: ``integral_kind`` codes of :func:`run_delayed_network`.
NO_INTEGRAL, EXACT, ZHONG, NAIVE = 0, 1, 2, 3


@njit(cache=True, nogil=True)
def chain_step(matrix, last, w, u, w_next, integral):
    """One zero-order-hold step of Zhong's chain: ``[w_next; integral] = matrix @ [w; u]``.

    matrix (S+1, S+1); last (S+1,) the last non-zero column of each row's state part (exact zeros
    beyond it are skipped); w, w_next (S, W); u, integral (W,). Each entry sums its terms in
    column order; four rows go together so that four independent sums are in flight at once (a
    single sum is bound by the latency of its additions).
    """
    sections = matrix.shape[0] - 1
    width = u.shape[0]
    row = 0
    while row + 3 <= sections:
        common = min(last[row], last[row + 1], last[row + 2], last[row + 3])
        for f in range(width):
            a0 = a1 = a2 = a3 = 0.0
            for j in range(common + 1):
                wj = w[j, f]
                a0 += matrix[row, j] * wj
                a1 += matrix[row + 1, j] * wj
                a2 += matrix[row + 2, j] * wj
                a3 += matrix[row + 3, j] * wj
            for j in range(common + 1, last[row] + 1):
                a0 += matrix[row, j] * w[j, f]
            for j in range(common + 1, last[row + 1] + 1):
                a1 += matrix[row + 1, j] * w[j, f]
            for j in range(common + 1, last[row + 2] + 1):
                a2 += matrix[row + 2, j] * w[j, f]
            for j in range(common + 1, last[row + 3] + 1):
                a3 += matrix[row + 3, j] * w[j, f]
            uf = u[f]
            a0 += matrix[row, sections] * uf
            a1 += matrix[row + 1, sections] * uf
            a2 += matrix[row + 2, sections] * uf
            a3 += matrix[row + 3, sections] * uf
            for q, value in ((0, a0), (1, a1), (2, a2), (3, a3)):
                if row + q < sections:
                    w_next[row + q, f] = value
                else:
                    integral[f] = value
        row += 4
    while row <= sections:
        for f in range(width):
            total = 0.0
            for j in range(last[row] + 1):
                total += matrix[row, j] * w[j, f]
            total += matrix[row, sections] * u[f]
            if row < sections:
                w_next[row, f] = total
            else:
                integral[f] = total
        row += 1


@njit(cache=True, nogil=True)
def run_delayed_network(lap, x, gather, history_length, dt, steps,
                        integral_kind, zhong_matrix, zhong_last,
                        exact_whole, exact_fraction, exact_resum_every,
                        naive_lags, naive_weights,
                        high_power, low_power, alpha, beta, gamma, boundary, width,
                        has_formation, offsets, feed_forward,
                        record_every, divergence_limit, independent_columns,
                        t_rec, x_rec, u_rec, diverged_at):
    """Run ``steps`` control steps; returns ``(recorded_rows, diverged)``.

    The state ``x`` ends as the NumPy path leaves ``plant.x``; rows ``[0, recorded_rows)`` of the
    records are filled (the final row at ``steps * dt`` included when the run completes).
    """
    n_robots, dims = x.shape
    history = np.zeros(((history_length + 1) * n_robots, dims))  # dt * u, flat (row, robot)
    y = np.empty((n_robots, dims))
    zeta = np.empty((n_robots, dims))
    u = np.empty((n_robots, dims))
    term = np.zeros((n_robots, dims))

    # Zhong's chain: states w (S, N*d) in two buffers; the integral is the last row of the product.
    sections = zhong_matrix.shape[0] - 1
    width_flat = n_robots * dims
    chain_now = np.zeros((max(sections, 1), width_flat))
    chain_next = np.zeros((max(sections, 1), width_flat))
    chain_integral = np.zeros(width_flat)

    # Exact sum and naive quadrature: ring buffer of the held inputs (as predictor._InputHistory).
    if integral_kind == EXACT:
        ring_length = max(1, exact_whole + 1)
    elif integral_kind == NAIVE:
        ring_length = max(1, int(naive_lags.max()))
    else:
        ring_length = 1
    ring = np.zeros((ring_length, n_robots, dims))
    head = 0
    running = np.zeros((n_robots, dims))
    pushes = 0

    recorded = 0
    diverged = False
    completed = True
    for k in range(steps):
        t = k * dt
        # y = x - F(t + h) + integral (eq. 3)
        for i in range(n_robots):
            for c in range(dims):
                y[i, c] = x[i, c] - offsets[k, i, c] if has_formation else x[i, c]
        if integral_kind != NO_INTEGRAL:
            if integral_kind == ZHONG:
                for i in range(n_robots):
                    for c in range(dims):
                        term[i, c] = chain_integral[i * dims + c]
            elif integral_kind == EXACT:
                oldest = ring[(head - (exact_whole + 1)) % ring_length]
                for i in range(n_robots):
                    for c in range(dims):
                        value = running[i, c] * dt
                        if exact_fraction != 0.0:
                            value = value + exact_fraction * dt * oldest[i, c]
                        term[i, c] = value
            else:
                term[:, :] = 0.0
                for q in range(naive_lags.shape[0]):
                    weight = naive_weights[q]
                    if weight != 0.0:
                        held = ring[(head - naive_lags[q]) % ring_length]
                        for i in range(n_robots):
                            for c in range(dims):
                                term[i, c] += weight * held[i, c]
            for i in range(n_robots):
                for c in range(dims):
                    y[i, c] = y[i, c] + term[i, c]

        # zeta = L y; u = fixed-time feedback (+ feed-forward)
        for i in range(n_robots):
            for c in range(dims):
                total = 0.0
                for j in range(n_robots):
                    total += lap[i, j] * y[j, c]
                zeta[i, c] = total
        fixed_time_feedback(zeta, high_power, low_power, alpha, beta, gamma, boundary, width, u)
        if has_formation:
            for i in range(n_robots):
                for c in range(dims):
                    u[i, c] += feed_forward[k, i, c]

        # push u into the integral term
        if integral_kind == ZHONG:
            chain_step(zhong_matrix, zhong_last, chain_now, u.reshape(width_flat), chain_next, chain_integral)
            chain_now, chain_next = chain_next, chain_now
        elif integral_kind == EXACT or integral_kind == NAIVE:
            ring[head] = u
            head = (head + 1) % ring_length
            if integral_kind == EXACT:
                leaving = ring[(head - (exact_whole + 1)) % ring_length]
                for i in range(n_robots):
                    for c in range(dims):
                        running[i, c] += u[i, c] - leaving[i, c]
                pushes += 1
                if pushes % exact_resum_every == 0:
                    running[:, :] = 0.0
                    for back in range(1, exact_whole + 1):
                        held = ring[(head - back) % ring_length]
                        for i in range(n_robots):
                            for c in range(dims):
                                running[i, c] = running[i, c] + held[i, c]

        if k % record_every == 0:
            t_rec[recorded] = t
            x_rec[recorded] = x
            u_rec[recorded] = u
            recorded += 1

        if k % 64 == 0:
            if independent_columns:
                any_bad = False
                for c in range(dims):
                    if not math.isnan(diverged_at[c]):
                        continue
                    within = True
                    for i in range(n_robots):
                        if not (abs(x[i, c]) <= divergence_limit):
                            within = False
                    if not within:
                        any_bad = True
                        diverged_at[c] = t
                        for i in range(n_robots):
                            x[i, c] = np.nan
                if any_bad:
                    all_gone = True
                    for c in range(dims):
                        if math.isnan(diverged_at[c]):
                            all_gone = False
                    if all_gone:
                        diverged = True
                        completed = False
                        break
            else:
                within = True
                for i in range(n_robots):
                    for c in range(dims):
                        if not (abs(x[i, c]) <= divergence_limit):
                            within = False
                if not within:
                    diverged = True
                    completed = False
                    break

        # plant of eq. 1: store dt * u, apply the input each robot receives now
        row_start = (k % history_length) * n_robots
        for i in range(n_robots):
            for c in range(dims):
                history[row_start + i, c] = u[i, c] * dt
        for i in range(n_robots):
            source = gather[k, i]
            for c in range(dims):
                x[i, c] += history[source, c]

    if completed:
        t_rec[recorded] = steps * dt
        x_rec[recorded] = x
        if recorded:
            u_rec[recorded] = u_rec[recorded - 1]
        else:
            u_rec[recorded] = 0.0
        recorded += 1
    return recorded, diverged
