"""Compiled inner loops of the DMP model (numba).

Eqs. (3)-(4) are written here once, as a scalar function of one crane's state, and every
batch operation (derivative, RK4 simulation) loops over it in compiled code, in parallel
over the batch. Why not plain numpy: at a batch of 500 particles each numpy call costs
more in dispatch than in arithmetic, and one RK4 step needs ~250 calls, so numpy tops
out near a tenth of what the ERL solve needs (bench/erl_solve.py measures both).

Coefficient layout per batch column (see ``COEFFS``) is built by ``DmpModel``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from gateway.physics.coefficients import COEFFS

A11, C11, A12, C12, A21, C21, M22, B1, K1, R_LH, LH, G_LH, RG_LH = range(len(COEFFS))


@nb.njit(cache=True, fastmath=False, inline="always")
def dmp_rates(th1, th2, w1, w2, accel, c):
    """theta1'', theta2'' of eqs. (3)-(4) for one crane (coefficients ``c``)."""
    s1 = math.sin(th1)
    c1 = math.cos(th1)
    s2 = math.sin(th2)
    c2 = math.cos(th2)
    s12 = s1 * c2 + c1 * s2
    c12 = c1 * c2 - s1 * s2
    m11 = c[A11] + c[C11] * c2
    m12 = c[A12] + c[C12] * c2
    m21 = c[A21] + c[C21] * c2
    m22 = c[M22]
    rhs1 = (
        (c[B1] * c1 + c[R_LH] * c12) * accel
        + c[C12] * s2 * w2 * (w2 + 2.0 * w1)
        - c[K1] * s1
        - c[RG_LH] * s12
    )
    rhs2 = c[LH] * c12 * accel - c[C21] * s2 * w1 * w1 - c[G_LH] * s12
    det = m11 * m22 - m12 * m21
    return (m22 * rhs1 - m12 * rhs2) / det, (m11 * rhs2 - m21 * rhs1) / det


@nb.njit(cache=True, inline="always")
def rk4_advance(t1, t2, w1, w2, a_start, a_mid, a_end, c, h):
    """One RK4 step of one crane; the acceleration is sampled at the step's start, middle
    (twice) and end, as the stages need it (integrate.py explains the linear input)."""
    half = 0.5 * h
    d1a, d1b = dmp_rates(t1, t2, w1, w2, a_start, c)
    w1b, w2b = w1 + half * d1a, w2 + half * d1b
    d2a, d2b = dmp_rates(t1 + half * w1, t2 + half * w2, w1b, w2b, a_mid, c)
    w1c, w2c = w1 + half * d2a, w2 + half * d2b
    d3a, d3b = dmp_rates(t1 + half * w1b, t2 + half * w2b, w1c, w2c, a_mid, c)
    w1d, w2d = w1 + h * d3a, w2 + h * d3b
    d4a, d4b = dmp_rates(t1 + h * w1c, t2 + h * w2c, w1d, w2d, a_end, c)
    sixth = h / 6.0
    return (
        t1 + sixth * (w1 + 2.0 * (w1b + w1c) + w1d),
        t2 + sixth * (w2 + 2.0 * (w2b + w2c) + w2d),
        w1 + sixth * (d1a + 2.0 * (d2a + d3a) + d4a),
        w2 + sixth * (d1b + 2.0 * (d2b + d3b) + d4b),
    )


@nb.njit(cache=True, parallel=True)
def batch_rates(q, w, accel, coeffs):
    """Angular accelerations (2, N) for angles q, rates w (2, N) and accelerations (N,)."""
    n = q.shape[1]
    out = np.empty((2, n))
    for j in nb.prange(n):
        out[0, j], out[1, j] = dmp_rates(q[0, j], q[1, j], w[0, j], w[1, j], accel[j], coeffs[j])
    return out


@nb.njit(cache=True, parallel=True)
def rk4_batch(coeffs, mid, spread, h, state, theta1, theta2):
    """RK4 through n steps for every column; accelerations per step (n, N); writes angles.

    ``mid`` is the acceleration at each step's mid-point and ``spread`` its change over half
    a step (linear acceleration within the step, see integrate.py). ``state`` (4, N) is
    updated in place to the final state; theta1/theta2 (n + 1, N) receive the history.
    """
    n_steps = mid.shape[0]
    for j in nb.prange(state.shape[1]):
        c = coeffs[j]
        t1, t2, w1, w2 = state[0, j], state[1, j], state[2, j], state[3, j]
        theta1[0, j] = t1
        theta2[0, j] = t2
        for k in range(n_steps):
            am = mid[k, j]
            t1, t2, w1, w2 = rk4_advance(
                t1, t2, w1, w2, am - spread[k, j], am, am + spread[k, j], c, h
            )
            theta1[k + 1, j] = t1
            theta2[k + 1, j] = t2
        state[0, j], state[1, j], state[2, j], state[3, j] = t1, t2, w1, w2


@nb.njit(cache=True, inline="always")
def _ramp(t, start, width):
    """clip(t - start, 0, width) and its integral over time."""
    r = min(max(t - start, 0.0), width)
    return r, 0.5 * r * r + width * max(t - start - width, 0.0)


FITNESS_KINDS = ("itae", "iae", "ise", "itse")


@nb.njit(cache=True, parallel=True)
def pulse_pair_fitness(coeffs, starts, widths, gain, tail, h, n_steps, kind):
    """Fitness of theta1 + theta2 for each column driven by its own pulse profile.

    The PSO's hot loop, fused: the trolley motion of the column's rectangles (block b on
    [starts[j, b], starts[j, b] + widths[j, b]] at acceleration gain[j]; width 0 = unused;
    ``two_pulse.pair_blocks`` builds them) is evaluated analytically per step, the step's
    linear acceleration matched to it as in integrate.py, RK4 advanced, and the
    trapezoid-rule fitness (``FITNESS_KINDS[kind]``) accumulated, without materialising
    any (time x batch) array.

    Once the last block has ended the trolley runs at constant speed and what swings is
    the transition's leftover, free: from that step on it is propagated exactly on the
    linear modes (``tail`` (N, 8): omega1, omega2, each mode's DMP reading, the inverse
    mode shapes' rows; ``erl_solve.free_swing_tail``), two rotations per step instead of
    an RK4 step. The nonlinear model differs from that by the square of the leftover's
    amplitude (relative), which is what the swarm drives to nothing; the transition itself,
    where the angles are degrees, stays nonlinear. Tests check it against simulate() +
    fitness.py.
    """
    n = coeffs.shape[0]
    n_blocks = starts.shape[1]
    out = np.empty(n)
    for j in nb.prange(n):
        c = coeffs[j]
        g_ = gain[j]
        end = 0.0
        for b in range(n_blocks):
            if widths[j, b] > 0.0:
                end = max(end, starts[j, b] + widths[j, b])
        steps = end / h - 1e-9  # the first step boundary at or after the end
        k_end = int(steps)
        if k_end < steps:
            k_end += 1
        k_end = min(n_steps, max(k_end, 0))
        t1 = t2 = w1 = w2 = 0.0
        v0 = 0.0
        x0 = 0.0
        total = 0.0
        for k in range(k_end):
            t_next = (k + 1) * h
            rise = 0.0
            area = 0.0
            for b in range(n_blocks):
                if widths[j, b] > 0.0:
                    r, x = _ramp(t_next, starts[j, b], widths[j, b])
                    rise += r
                    area += x
            v1 = g_ * rise
            x1 = g_ * area
            am = (v1 - v0) / h
            sp = 6.0 * (h * 0.5 * (v0 + v1) - (x1 - x0)) / (h * h)
            v0, x0 = v1, x1
            t1, t2, w1, w2 = rk4_advance(t1, t2, w1, w2, am - sp, am, am + sp, c, h)
            total += (0.5 if k == n_steps - 1 else 1.0) * _fitness_term(t_next, t1 + t2, kind)
        om1, om2 = tail[j, 0], tail[j, 1]
        q1 = tail[j, 4] * t1 + tail[j, 5] * t2
        q2 = tail[j, 6] * t1 + tail[j, 7] * t2
        p1 = (tail[j, 4] * w1 + tail[j, 5] * w2) / om1
        p2 = (tail[j, 6] * w1 + tail[j, 7] * w2) / om2
        c1, s1 = math.cos(om1 * h), math.sin(om1 * h)
        c2, s2 = math.cos(om2 * h), math.sin(om2 * h)
        for k in range(k_end, n_steps):
            q1, p1 = q1 * c1 + p1 * s1, p1 * c1 - q1 * s1
            q2, p2 = q2 * c2 + p2 * s2, p2 * c2 - q2 * s2
            e = tail[j, 2] * q1 + tail[j, 3] * q2
            total += (0.5 if k == n_steps - 1 else 1.0) * _fitness_term((k + 1) * h, e, kind)
        out[j] = total * h
    return out


@nb.njit(cache=True, inline="always")
def _fitness_term(t, e, kind):
    if kind == 0:
        return t * abs(e)
    if kind == 1:
        return abs(e)
    if kind == 2:
        return e * e
    return t * e * e
