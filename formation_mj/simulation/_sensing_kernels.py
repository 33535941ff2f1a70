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

Configuration-dependent agents (IS[I_CD]) take the model terms at each sample as
``ModelTerms.evaluate`` forms them at the estimates: M(q^) gathered from the estimate data's
sparse M (MS, through the index MX (n, m, m), as ``Layout.M_blocks``), h from its qfrc_bias and
qfrc_passive, and, where the law reads it (IS[I_MDOT]: sliding mode's Mdot_a, the integrated
decomposition's phidot), Mdot(q^, qdot^) by RNE polarisation into MD[0] (MD[1] scratch, RB
(8, nv) scratch; EF[4], EF[5] the addresses of ``mj_rne`` and ``mj_comVel``), with the kernels
of the compiled callback (:func:`formation_mj.simulation._kernels.gather_blocks`,
:func:`~formation_mj.simulation._kernels.rne_mdot`). Under the holonomic decomposition S keeps
the constant phi_W of PH[0]; under the integrated one (IS[I_INTEG]) the law's S is that of the
estimates, phi(q^) and phidot(q^, qdot^) into PH, and the q_L integrators' qdot_L at a stage is
(S(q) qdot)_L of the true state, phi(q) into MD[3] from the estimate model evaluated there
(:func:`stage_phi`, as the compiled callback evaluates it; MD[2] its M). Constant-inertia runs
pass one-element placeholders for MS, MX, MD, RB.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from numba import njit

from . import _kernels
from ._kernels import _call_mj

# numba's on-disk cache is invalidated by a change of the cached function's own file only: a
# kernel here that calls into _kernels.py would keep a cached copy of an older law kernel after
# _kernels.py changed. So the kernels that call into it are cached only while _kernels.py is
# the file whose hash is recorded here (then a change of this line invalidates them); else they
# are compiled afresh in each process (correct, but ~25 s more at the first sensed run of a
# process). tests/test_sensed_kernels.py fails, with the new value, until it is updated.
KERNELS_SHA = "a6e61aa277005bfd"
KERNELS_CURRENT = hashlib.sha256(Path(_kernels.__file__).read_bytes()).hexdigest()[:16] == KERNELS_SHA
calls_kernels = njit(cache=KERNELS_CURRENT)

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


# integer state IS and float scalars FS of :func:`boundary`
I_EST, I_COUNT, I_WNEXT, I_CHUNK, I_HOLD, I_LAW, I_SW, I_DIAG, I_HASF, I_SMC = range(10)
# configuration-dependent agents (M(q^) at each sample); Mdot(q^, qdot^) too; the integrated decomposition
I_CD, I_MDOT, I_INTEG = 11, 12, 13
F_TS, F_ALPHA, F_Q00, F_Q01, F_Q11, F_BL, F_BELIEF, F_V = range(8)
# rows of the (16, n, m) estimator block E (E_QL: row 0 the recorded q_L of the true state)
E_Y, E_YPREV, E_VD, E_ACC, E_QH, E_VH, E_X, E_P, E_R, E_MBUF, E_FH, E_MD, E_QL = (0, 1, 2, 3, 4, 5, 6, 8, 11, 12, 13,
                                                                                14, 15)


@calls_kernels
def model_terms(IS, EF, eqvel, MS, MX, MD, RB, M, Minv, PH, work):
    """M(q^) into M (n, m, m) and its inverse blocks into Minv, Mdot(q^, qdot^) into MD[0]
    with IS[I_MDOT], from the estimate data whose position and velocity passes just ran, and
    with IS[I_INTEG] the law's phi(q^), phidot into PH (the module docstring); nothing for
    constant inertia. ``work`` (4, m, m): scratch (rows 1-3: Ms^-1 and the inversions' scratch)."""
    if IS[I_CD] == 0:
        return
    m = M.shape[1]
    _kernels.gather_blocks(MS, MX, M)
    if IS[I_MDOT] != 0:
        _kernels.rne_mdot(EF[4], EF[5], EF[2], EF[3], eqvel, m, RB, MD[1], MD[0])
    for i in range(M.shape[0]):
        _kernels.inverse(M[i], Minv[i], work[2])
    if IS[I_INTEG] != 0:
        Ms_inv = work[1]
        _kernels.phi_of(M, PH[0], Ms_inv, work[2:])
        _kernels.phidot_of(M, MD[0], PH[0], Ms_inv, PH[1], work[2:])


@njit(cache=True, inline="always")
def forward_at(EF, q, qdot, eqpos, eqvel):
    """The estimate model's position and velocity passes at (q, qdot) (n, m): the state into
    its data's ``eqpos``, ``eqvel``, then mj_fwdPosition and mj_fwdVelocity (EF = (their
    addresses, model, data)), as ``ModelTerms.evaluate`` calls them."""
    n, m = q.shape
    for i in range(n):
        for a in range(m):
            eqpos[i * m + a] = q[i, a]
            eqvel[i * m + a] = qdot[i, a]
    _call_mj(EF[0], EF[2], EF[3])
    _call_mj(EF[1], EF[2], EF[3])


@calls_kernels
def stage_phi(EF, q, qdot, eqpos, eqvel, MS, MX, MD, work):
    """The integrated decomposition's phi(q) = Ms(q)^-1 M_i(q) at the true state (q, qdot)
    (n, m) into MD[3]: the estimate model's position and velocity passes there (into its data's
    ``eqpos``, ``eqvel``), M gathered into MD[2], as the compiled callback forms them at a stage
    (``work`` (4, m, m): scratch, rows 1-3, as :func:`model_terms`'s)."""
    forward_at(EF, q, qdot, eqpos, eqvel)
    _kernels.gather_blocks(MS, MX, MD[2])
    _kernels.phi_of(MD[2], MD[3], work[1], work[2:])


@calls_kernels
def sample(IS, FS, q, qdot, H, W, NZ, E, EF, eqpos, eqvel, bias, passive, ref, PL, IX, JX, PH, OUT, M, Minv,
           MS, MX, MD, RB, qLh, uctrl, ctrl, work):
    """One sensor sample: measure (noise row W[IS[I_WNEXT]]; NZ = (noise, resolution) (2, m)),
    estimate, the estimate model's terms at (q^, qdot^) (EF = (mj_fwdPosition, mj_fwdVelocity,
    model, data) addresses: the calls ``ModelTerms.evaluate`` makes, into that data's ``eqpos``,
    ``eqvel``; ``bias``, ``passive`` (n, m) its qfrc_bias, qfrc_passive; M(q^), Mdot by
    :func:`model_terms` for configuration-dependent agents), q^_L = sum phi_i q^_i
    by (3.3) with the phi of PH[0] (constant, or phi(q^)), the law kernel on the estimates (T_a, T, s in
    OUT[0], OUT[1], OUT[4]; its ctrl into the scratch ``uctrl``, the agents' actuators then
    copied to ``ctrl``: the q_L integrators keep the true qdot_L), and the acceleration the law
    expects into E[E_ACC]. F^ is E[E_FH] when IS[I_HASF]. Sets FS[F_V] (the law's V). ``work``
    (4, m, m): the kernels' scratch (row 0 :func:`expect`'s, rows 1-3 :func:`model_terms`')."""
    est, first = IS[I_EST], IS[I_COUNT] == 0
    if est != EXACT:
        measure(H, IS[I_COUNT], q, W[IS[I_WNEXT]], NZ[0], NZ[1], E[E_Y])
        IS[I_WNEXT] += 1
    IS[I_COUNT] += 1
    qh, vh = E[E_QH], E[E_VH]
    estimate(est, q, qdot, E[E_Y], first, E[E_YPREV], E[E_VD], E[E_X:E_X + 2], E[E_P:E_P + 3], E[E_R], E[E_ACC],
             FS[F_TS], FS[F_ALPHA], FS[F_Q00], FS[F_Q01], FS[F_Q11], qh, vh)
    n, m = q.shape
    forward_at(EF, qh, vh, eqpos, eqvel)
    model_terms(IS, EF, eqvel, MS, MX, MD, RB, M, Minv, PH, work)
    _kernels.average_of(PH[0], qh, qLh)
    has_f = IS[I_HASF] != 0
    Fh, mbuf = E[E_FH], E[E_MBUF]
    for i in range(n):
        for a in range(m):
            mbuf[i, a] = passive[i, a] + Fh[i, a] if has_f else passive[i, a]
    FS[F_V] = _kernels.law_stage(IS[I_LAW], qh, vh, qLh, JX[0], bias, mbuf, M, PH[0], PH[1], MD[0], IS[I_MDOT] != 0,
                                 0, ref,
                                 PL[0], PL[1], PL[2], PL[3], IS[I_SW], FS[F_BL], IX[0], IX[1], PL[4], JX[1], True,
                                 True, True, uctrl, OUT[0], OUT[1], OUT[2], OUT[3], OUT[4], OUT[5:14])
    for i in range(n):
        for k in range(m):
            ctrl[IX[0, i, k]] = uctrl[IX[0, i, k]]
    expect(OUT[1], bias, passive, Fh, has_f, E[E_MD], Minv, IS[I_DIAG] != 0, work[0, 0], E[E_ACC])


@njit(cache=True)
def record(row, t, IS, FS, q, qdot, act, ctrl, ref, IX, JX, PH, OUT, E, qLd, REC, RS, HAT):
    """Row ``row`` of the Python recorder's blocks (:class:`formation_mj.simulation.recorder.Recorder`):
    REC (K, N, n, m) q, qvel, qa, qa_des, e, edot, ua, T, u (+ s), RS (2, N) t, V and HAT
    (2, N, n, m) q^, qdot^; qa, qa_dot the true ones (q_L the integrated act[JX[2]], or for
    holonomic configuration-dependent agents the sum phi_i q_i of PH[0]; qdot_L ``qLd``), T_a,
    T, s, V the held law's."""
    n, m = q.shape
    qL = E[E_QL, 0]
    if IS[I_CD] != 0 and IS[I_INTEG] == 0:
        rate_L(PH[0], q, qL)  # (the same weighted sum, of positions)
    else:
        for a in range(m):
            qL[a] = act[JX[2, a]]
    RS[0, row] = t
    RS[1, row] = FS[F_V]
    smc = IS[I_SMC] != 0
    for j in range(n):
        for a in range(m):
            if j == 0:
                x, xd = qL[a], qLd[a]
            else:
                x, xd = q[j - 1, a] - q[j, a], qdot[j - 1, a] - qdot[j, a]
            REC[0, row, j, a] = q[j, a]
            REC[1, row, j, a] = qdot[j, a]
            REC[2, row, j, a] = x
            REC[3, row, j, a] = ref[0, j, a]
            REC[4, row, j, a] = x - ref[0, j, a]
            REC[5, row, j, a] = xd - ref[1, j, a]
            REC[6, row, j, a] = OUT[0, j, a]
            REC[7, row, j, a] = OUT[1, j, a]
            REC[8, row, j, a] = ctrl[IX[0, j, a]]
            if smc:
                REC[9, row, j, a] = OUT[4, j, a]
            HAT[0, row, j, a] = E[E_QH, j, a]
            HAT[1, row, j, a] = E[E_VH, j, a]


@calls_kernels
def boundary(k, row, t, IS, FS, q, qdot, act, ctrl, H, W, NZ, E, EF, eqpos, eqvel, bias, passive, ref, PL, IX, JX,
             PH, OUT, M, Minv, MS, MX, MD, RB, qLd, qLh, uctrl, work, REC, RS, HAT):
    """A step boundary of a sensed run on kernels, on the state the step starts from: qdot_L
    into ``qLd`` (and the q_L integrators' ctrl), the sample at every IS[I_HOLD]-th step
    (:func:`sample`; the noise chunk W must have a row left: IS[I_WNEXT] < IS[I_CHUNK]) and
    row ``row`` (>= 0) of the recorder (:func:`record`)."""
    phi = PH[0]
    if IS[I_INTEG] != 0:  # S(q) of the true state (the estimate model evaluated there, then at q^)
        stage_phi(EF, q, qdot, eqpos, eqvel, MS, MX, MD, work)
        phi = MD[3]
    rate_L(phi, qdot, qLd)
    for a in range(qLd.shape[0]):
        ctrl[JX[1, a]] = qLd[a]
    if k % IS[I_HOLD] == 0:
        sample(IS, FS, q, qdot, H, W, NZ, E, EF, eqpos, eqvel, bias, passive, ref, PL, IX, JX, PH, OUT, M, Minv,
               MS, MX, MD, RB, qLh, uctrl, ctrl, work)
    if row >= 0:
        record(row, t, IS, FS, q, qdot, act, ctrl, ref, IX, JX, PH, OUT, E, qLd, REC, RS, HAT)


I_REFILL = 10  # set by :func:`steps` when it stopped before a sample for want of noise (IS has 14 slots)


@calls_kernels
def steps(fn, m_addr, d_addr, C, k0, k1, log_every, qpos, qvel, act, limit, ints, warn_at, warn0, ncon_at, base,
          T0, R0, D0, IS, FS, q, qdot, ctrl, H, W, NZ, E, EF, eqpos, eqvel, bias, passive, PL, IX, JX, PH, OUT, M,
          Minv, MS, MX, MD, RB, qLd, qLh, uctrl, work, REC, RS, HAT, SUMS, SUMSPREV):
    """Steps k0 .. k1-1 of a sensed run in compiled code (the step loop of
    :func:`formation_mj.simulation._kernels.step_loop`, with each step's boundary, :func:`boundary`,
    taken here before ``mj_step``; the integrator stages are the compiled callback's, with a
    context whose law is never applied). The reference and disturbance rows are those of the
    loaded chunk (``base``: its first step; T0, R0, D0 its boundary tables, D0 unused without
    F^). Every boundary is added to the run's step sums SUMS, SUMSPREV
    (:func:`formation_mj.simulation._kernels.step_sums`: the held law's T, T_a in OUT[1], OUT[0]).
    Returns the step after which an event stopped it (as ``step_loop``), k1, or the step
    before which it stopped for a noise refill (IS[I_REFILL] = 1, that step not taken)."""
    hold = IS[I_HOLD]
    for k in range(k0, k1):
        sample_now = k % hold == 0
        if sample_now and IS[I_EST] != EXACT and IS[I_WNEXT] >= IS[I_CHUNK]:
            IS[I_REFILL] = 1
            return k
        row = k // log_every if k % log_every == 0 else -1
        if row >= 0 or sample_now:
            j = k - base
            if IS[I_HASF] != 0:
                Fh, Fd, belief = E[E_FH], D0[j], FS[F_BELIEF]
                for i in range(Fh.shape[0]):
                    for a in range(Fh.shape[1]):
                        Fh[i, a] = Fd[i, a] * belief
            boundary(k, row, T0[j], IS, FS, q, qdot, act, ctrl, H, W, NZ, E, EF, eqpos, eqvel, bias, passive, R0[j],
                     PL, IX, JX, PH, OUT, M, Minv, MS, MX, MD, RB, qLd, qLh, uctrl, work, REC, RS, HAT)
        _kernels.step_sums(SUMS, SUMSPREV, T0[k - base], OUT[1], OUT[0])
        C[_kernels._STEP] = k
        C[_kernels._BOUNDARY] = 0
        C[_kernels._ROW] = -1
        _call_mj(fn, m_addr, d_addr)
        total = 0
        for w in warn_at:
            total += ints[w]
        if total != warn0 or C[_kernels._MISS] != 0 or (ncon_at >= 0 and ints[ncon_at] > 0):
            return k
        if _kernels.unhealthy(qpos, qvel, act, limit):
            return k
    return k1
