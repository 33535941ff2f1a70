"""Compiled kernels of a sensed run (numba, cached on disk): the sensor, the three estimators,
the estimate average by (3.3) and the observer's expected acceleration, and :func:`sample`,
which runs them with the law kernel of :mod:`formation_mj.simulation._kernels` at one sensor sample.

Both paths of a sensed run call these very functions (:mod:`formation_mj.simulation.sensed_stage`):
the Python callback (the reference) and the compiled one, so their numbers are the same bit
for bit. They are written as explicit scalar loops (no ``@``, no LAPACK) so that their
floating-point order is fixed by this file, not by a BLAS.

Shapes: n agents, m DOFs; the sensor's ring buffer H (delay + 1, n, m); the pre-drawn noise
W (K, n, m) (standard normal, from the run's seeded Generator, refilled from Python every K
samples); the Kalman state X (2, n, m) (q, qdot) and covariance P (3, n, m) (p00, p01, p11).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import _kernels
from ._kernels import _call_mj

# estimators (the ``est`` argument)
EXACT, DIFFERENTIATION, KALMAN = 0, 1, 2


@njit(cache=True)
def measure(H, count, q, w, noise, res, y):
    """y = quantise(q(t_k - delay) + w * noise): q (n, m) pushed into the ring buffer H
    (D + 1, n, m) as sample ``count`` (samples taken before it), the oldest kept sample read
    back (the first one until D samples have passed); res > 0 rounds to a multiple of res
    (half to even, as numpy's ``round``)."""
    D1 = H.shape[0]
    n, m = q.shape
    slot = count % D1
    for i in range(n):
        for a in range(m):
            H[slot, i, a] = q[i, a]
    kept = min(count + 1, D1)
    old = (count + 1 - kept) % D1
    for i in range(n):
        for a in range(m):
            v = H[old, i, a] + w[i, a] * noise[a]
            r = res[a]
            y[i, a] = np.rint(v / r) * r if r > 0 else v


@njit(cache=True)
def differentiate(y, Y, V, first, alpha, Ts):
    """q^ = y, qdot^ += alpha ((y - y_prev) / Ts - qdot^) (not at the first sample); Y holds y_prev."""
    n, m = y.shape
    for i in range(n):
        for a in range(m):
            if not first:
                V[i, a] += alpha * ((y[i, a] - Y[i, a]) / Ts - V[i, a])
            Y[i, a] = y[i, a]


@njit(cache=True)
def kalman(y, acc, X, P, R, first, Ts, q00, q01, q11):
    """One Kalman step per agent and DOF on the double integrator: predict with the expected
    acceleration ``acc`` (x+ = F x + B a, P+ = F P F^T + Q, F = [[1, Ts], [0, 1]],
    B = (Ts^2 / 2, Ts)), skipped at the first sample (x = (y, 0)), then the update with y.
    P is symmetric: (p00, p01, p11) in P[0..2]."""
    n, m = y.shape
    hb = 0.5 * Ts * Ts
    for i in range(n):
        for a in range(m):
            p00, p01, p11 = P[0, i, a], P[1, i, a], P[2, i, a]
            if first:
                x0, x1 = y[i, a], 0.0
            else:
                u = acc[i, a]
                x0 = X[0, i, a] + Ts * X[1, i, a] + hb * u
                x1 = X[1, i, a] + Ts * u
                p00 = p00 + 2.0 * Ts * p01 + Ts * Ts * p11 + q00
                p01 = p01 + Ts * p11 + q01
                p11 = p11 + q11
            s = p00 + R[i, a]
            k0 = p00 / s
            k1 = p01 / s
            innov = y[i, a] - x0
            X[0, i, a] = x0 + k0 * innov
            X[1, i, a] = x1 + k1 * innov
            P[0, i, a] = p00 - k0 * p00
            P[1, i, a] = p01 - k0 * p01
            P[2, i, a] = p11 - k1 * p01


@njit(cache=True)
def rate_L(phi, qdot, out):
    """out (m,) = qdot_L = sum_i phi_i qdot_i, summed in the order of the law kernel's first
    pass (:func:`formation_mj.simulation._kernels.law_stage`), which the compiled callback runs."""
    n, m = qdot.shape
    for a in range(m):
        out[a] = 0.0
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for c in range(m):
                acc += phi[i, a, c] * qdot[i, c]
            out[a] += acc


@njit(cache=True)
def expect(T, bias, passive, Fh, has_f, Md, Minv, diag, work, out):
    """The acceleration the law expects, a = M^-1 (T - h + F^), h = bias - passive, for
    constant blocks: elementwise with ``diag`` (Md (n, m) the diagonals), else with the
    precomputed inverse blocks Minv (n, m, m); ``work`` (m,) scratch."""
    n, m = T.shape
    for i in range(n):
        for a in range(m):
            r = T[i, a] - (bias[i, a] - passive[i, a])
            if has_f:
                r += Fh[i, a]
            out[i, a] = r
    if diag:
        for i in range(n):
            for a in range(m):
                out[i, a] = out[i, a] / Md[i, a]
        return
    for i in range(n):
        for a in range(m):
            work[a] = out[i, a]
        for a in range(m):
            acc = 0.0
            for c in range(m):
                acc += Minv[i, a, c] * work[c]
            out[i, a] = acc


@njit(cache=True)
def estimate(est, q, qdot, y, first, Y, V, X, P, R, acc, Ts, alpha, q00, q01, q11, qh, vh):
    """(q^, qdot^) into qh, vh (n, m) from the measurement y (``est``: EXACT reads the true
    q, qdot; DIFFERENTIATION keeps Y, V; KALMAN keeps X, P)."""
    n, m = q.shape
    if est == EXACT:
        src_q, src_v = q, qdot
    elif est == DIFFERENTIATION:
        differentiate(y, Y, V, first, alpha, Ts)
        src_q, src_v = Y, V
    else:
        kalman(y, acc, X, P, R, first, Ts, q00, q01, q11)
        src_q, src_v = X[0], X[1]
    for i in range(n):
        for a in range(m):
            qh[i, a] = src_q[i, a]
            vh[i, a] = src_v[i, a]


@njit(cache=True)
def sample(est, first, q, qdot, H, count, w, NZ, y, Y, V, X, P, R, acc, EF, qh, vh, eqpos, eqvel, bias, passive,
           law, bl, ref, PL, IX, JX, PH, OUT, M, Md, Minv, diag, qLh, uctrl, ctrl, Fh, has_f, mbuf, work):
    """One sensor sample of a sensed run: measure (NZ = (noise, resolution) (2, m)), estimate,
    the estimate model's terms at (q^, qdot^) (EF = (mj_fwdPosition, mj_fwdVelocity, model,
    data) addresses: the calls ``ModelTerms.evaluate`` makes, into that data's ``eqpos``,
    ``eqvel``; ``bias``, ``passive`` (n, m) its qfrc_bias, qfrc_passive), q^_L = sum phi_i q^_i
    by (3.3) with the constant phi of PH[0], the law kernel on the estimates (T_a, T, s in
    OUT[0], OUT[1], OUT[4]; its ctrl written to the scratch ``uctrl`` and the agents' entries
    ``IX``'s actuators copied to ``ctrl``: the q_L integrators keep the true qdot_L), and the
    acceleration the law expects into ``acc``. Estimator scalars in R's companion ``Ts``
    arrays: EF[4:] unused. Returns the law's V at the estimates."""
    Ts, alpha, q00, q01, q11 = work[0], work[1], work[2], work[3], work[4]
    if est != EXACT:
        measure(H, count, q, w, NZ[0], NZ[1], y)
    estimate(est, q, qdot, y, first, Y, V, X, P, R, acc, Ts, alpha, q00, q01, q11, qh, vh)
    n, m = q.shape
    for i in range(n):
        for a in range(m):
            eqpos[i * m + a] = qh[i, a]
            eqvel[i * m + a] = vh[i, a]
    _call_mj(EF[0], EF[2], EF[3])
    _call_mj(EF[1], EF[2], EF[3])
    _kernels.average_of(PH[0], qh, qLh)
    for i in range(n):
        for a in range(m):
            mbuf[i, a] = passive[i, a] + Fh[i, a] if has_f else passive[i, a]
    V = _kernels.law_stage(law, qh, vh, qLh, JX[0], bias, mbuf, M, PH[0], PH[1], M, False, 0, ref, PL[0], PL[1],
                           PL[2], PL[3], int(work[5]), bl, IX[0], IX[1], PL[4], JX[1], True, True, True, uctrl,
                           OUT[0], OUT[1], OUT[2], OUT[3], OUT[4], OUT[5:14])
    for i in range(n):
        for k in range(m):
            ctrl[IX[0, i, k]] = uctrl[IX[0, i, k]]
    expect(OUT[1], bias, passive, Fh, has_f, Md, Minv, diag, work[6:], acc)
    return V
