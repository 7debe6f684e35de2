"""Compiled kernel of the fixed-time feedback of eqs. 5 / 11 for every robot and coordinate:

    u = -alpha sig(zeta)^{2-m/n} - beta sig(zeta)^{m/n} - gamma sgn(zeta)

(``sgn`` optionally replaced by a boundary-layer ramp). It computes what
:meth:`testbed.control.protocols.FixedTimeProtocol.control_reference` computes with NumPy, in
one call instead of about ten small-array operations (the control step runs at the camera rate).

Arrays: zeta (N, d) in; out (N, d).
"""

from __future__ import annotations

import math

from numba import njit

#: ``boundary`` codes of :func:`fixed_time_feedback`.
SGN, SAT, TANH = 0, 1, 2


@njit(cache=True, nogil=True)
def fixed_time_feedback(zeta, high_power, low_power, alpha, beta, gamma, boundary, width, out):
    """``out = -(alpha |z|^high + beta |z|^low + gamma s(|z|)) sign(z)`` element-wise, where
    s is 1 for z != 0 (``boundary`` SGN), ``min(|z|/width, 1)`` (SAT) or ``tanh(|z|/width)`` (TANH)."""
    for i in range(zeta.shape[0]):
        for j in range(zeta.shape[1]):
            z = zeta[i, j]
            magnitude = abs(z)
            u = -alpha * magnitude ** high_power + -beta * magnitude ** low_power
            if gamma != 0.0:
                if boundary == SGN:
                    switch = 1.0 if z != 0.0 else 0.0
                elif boundary == SAT:
                    switch = min(magnitude / width, 1.0)
                else:
                    switch = math.tanh(magnitude / width)
                u -= gamma * switch
            if z > 0.0:
                out[i, j] = u
            elif z < 0.0:
                out[i, j] = -u
            else:
                out[i, j] = 0.0 * u
