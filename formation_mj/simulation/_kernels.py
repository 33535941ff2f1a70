"""Compiled (numba) kernels of the per-stage control path.

:mod:`formation_mj.maths.decomposition` and the controller modules are the reference: plain numpy,
vectorised, what the tests and users call. This module is the same math written as loops over
agents and compiled with numba, so that one integrator stage costs one call instead of a few
dozen small numpy operations (each ~1 us, which dominates for small groups). It is an
optimisation only: ``tests/test_kernels.py`` checks every kernel against the numpy reference
on random data, and the runner uses it only for the laws it knows (computed torque and sliding
mode); any other controller runs through the numpy path.

Conventions as in :mod:`formation_mj.maths.decomposition`: per-agent and decomposed arrays are
(n, m); decomposed row 0 is L, rows 1..n-1 are E_j = q_{j-1} - q_j (0-based agents).
"""

from __future__ import annotations

import ctypes
import types as pytypes

import numpy as np
import llvmlite.binding as _llvm
from llvmlite import ir
from numba import carray, cfunc, njit, types
from numba.extending import intrinsic

CT, SMC = 0, 1
SIGN, SATURATION = 0, 1


@njit(cache=True)
def inverse(A, out, W=None):
    """out = A^-1 for a small square A, Gauss-Jordan with partial pivoting (``W``: an (m, m)
    array other than A to eliminate in, else a copy of A is made: numba allocates it per call)."""
    m = A.shape[0]
    if W is None:
        W = A.copy()
    else:
        for i in range(m):
            for j in range(m):
                W[i, j] = A[i, j]
    for i in range(m):
        for j in range(m):
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(m):
        p = c
        best = abs(W[c, c])
        for r in range(c + 1, m):
            if abs(W[r, c]) > best:
                best = abs(W[r, c])
                p = r
        if p != c:
            for j in range(m):
                W[c, j], W[p, j] = W[p, j], W[c, j]
                out[c, j], out[p, j] = out[p, j], out[c, j]
        inv = 1.0 / W[c, c]
        for j in range(m):
            W[c, j] *= inv
            out[c, j] *= inv
        for r in range(m):
            if r != c:
                f = W[r, c]
                if f != 0.0:
                    for j in range(m):
                        W[r, j] -= f * W[c, j]
                        out[r, j] -= f * out[c, j]


@njit(cache=True)
def phi_of(M, phi, Ms_inv, work=None):
    """phi_i = (sum M)^-1 M_i; fills ``phi`` (n, m, m) and ``Ms_inv`` (m, m). ``work``: (2, m, m)
    scratch for sum M and its elimination (the per-stage callers pass one: no allocation per
    call), else both are made."""
    n, m = M.shape[0], M.shape[1]
    if work is None:
        Ms = np.zeros((m, m))
        W = np.empty((m, m))
    else:
        Ms, W = work[0], work[1]
        for a in range(m):
            for b in range(m):
                Ms[a, b] = 0.0
    for i in range(n):
        for a in range(m):
            for b in range(m):
                Ms[a, b] += M[i, a, b]
    inverse(Ms, Ms_inv, W)
    for i in range(n):
        for a in range(m):
            for b in range(m):
                acc = 0.0
                for c in range(m):
                    acc += Ms_inv[a, c] * M[i, c, b]
                phi[i, a, b] = acc


@njit(cache=True)
def phidot_of(M, Mdot, phi, Ms_inv, phidot, work=None):
    """phidot_i = Ms^-1 (Mdot_i - Msdot phi_i). ``work``: (2, m, m) scratch for Msdot and a
    temporary (as :func:`phi_of`'s), else both are made."""
    n, m = M.shape[0], M.shape[1]
    if work is None:
        Msdot = np.zeros((m, m))
        tmp = np.empty((m, m))
    else:
        Msdot, tmp = work[0], work[1]
        for a in range(m):
            for b in range(m):
                Msdot[a, b] = 0.0
    for i in range(n):
        for a in range(m):
            for b in range(m):
                Msdot[a, b] += Mdot[i, a, b]
    for i in range(n):
        for a in range(m):
            for b in range(m):
                acc = Mdot[i, a, b]
                for c in range(m):
                    acc -= Msdot[a, c] * phi[i, c, b]
                tmp[a, b] = acc
        for a in range(m):
            for b in range(m):
                acc = 0.0
                for c in range(m):
                    acc += Ms_inv[a, c] * tmp[c, b]
                phidot[i, a, b] = acc


@njit(cache=True)
def S_mul(phi, v, out):
    """out = S v."""
    n, m = v.shape
    for a in range(m):
        acc = 0.0
        for i in range(n):
            for b in range(m):
                acc += phi[i, a, b] * v[i, b]
        out[0, a] = acc
    for j in range(1, n):
        for a in range(m):
            out[j, a] = v[j - 1, a] - v[j, a]


@njit(cache=True)
def tail_sums(phi, xa, R, diag=False, corr=None):
    """The two sums behind S^-1: R_i = sum_{j > i} x_E_j (rows of xa below i) into R, and
    returns corr = sum_i phi_i R_i, so that (S^-1 x_a)_i = R_i + x_L - corr (``diag``: phi_i
    diagonal, only its diagonal is read; ``corr``: an (m,) array to use, else one is made)."""
    n, m = xa.shape
    if corr is None:
        corr = np.zeros(m)
    else:
        corr[:] = 0.0
    for a in range(m):
        R[n - 1, a] = 0.0
    for i in range(n - 2, -1, -1):
        for a in range(m):
            R[i, a] = R[i + 1, a] + xa[i + 1, a]
    for i in range(n):
        for a in range(m):
            if diag:
                corr[a] += phi[i, a, a] * R[i, a]
            else:
                acc = 0.0
                for b in range(m):
                    acc += phi[i, a, b] * R[i, b]
                corr[a] += acc
    return corr


@njit(cache=True)
def S_inv_mul(phi, xa, out, corr=None):
    """out = S^-1 x_a (``corr``: (m,) scratch, else :func:`tail_sums` makes one)."""
    n, m = xa.shape
    corr = tail_sums(phi, xa, out, False, corr)
    for i in range(n):
        for a in range(m):
            out[i, a] += xa[0, a] - corr[a]


@njit(cache=True)
def S_T_mul(phi, Ta, out):
    """out = S^T T_a."""
    n, m = Ta.shape
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for b in range(m):
                acc += phi[i, b, a] * Ta[0, b]
            if i < n - 1:
                acc += Ta[i + 1, a]
            if i >= 1:
                acc -= Ta[i, a]
            out[i, a] = acc


@njit(cache=True)
def S_inv_T_mul(phi, T, out):
    """out = S^-T T."""
    n, m = T.shape
    for a in range(m):
        acc = 0.0
        for i in range(n):
            acc += T[i, a]
        out[0, a] = acc
    for i in range(n - 1):  # the running sum is the row above (no (m,) array allocated per call)
        for a in range(m):
            acc = T[i, a]
            for b in range(m):
                acc -= phi[i, b, a] * out[0, b]
            out[i + 1, a] = (out[i, a] if i > 0 else 0.0) + acc


@njit(cache=True)
def block_mul(M, y, out):
    """out_i = M_i y_i."""
    n, m = y.shape
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for b in range(m):
                acc += M[i, a, b] * y[i, b]
            out[i, a] = acc


@njit(cache=True)
def Ma_mul(M, phi, xa, out, w1, w2):
    """out = M_a x_a = S^-T M S^-1 x_a (w1, w2: (n, m) work)."""
    S_inv_mul(phi, xa, w1)
    block_mul(M, w1, w2)
    S_inv_T_mul(phi, w2, out)


@njit(cache=True)
def Ca_qdot(M, phi, phidot, has_mdot, h, qdot, out, w1):
    """out = C_a qdot_a = S^-T (h - M (Sdot qdot)_L)."""
    n, m = h.shape
    if not has_mdot:
        S_inv_T_mul(phi, h, out)
        return
    b = out[0]  # scratch until S_inv_T_mul fills out (no allocation per call)
    b[:] = 0.0
    for i in range(n):
        for a in range(m):
            for c in range(m):
                b[a] += phidot[i, a, c] * qdot[i, c]
    for i in range(n):
        for a in range(m):
            acc = h[i, a]
            for c in range(m):
                acc -= M[i, a, c] * b[c]
            w1[i, a] = acc
    S_inv_T_mul(phi, w1, out)


@njit(cache=True)
def Madot_mul(M, Mdot, phi, phidot, xa, out, w1, w2, w3):
    """out = dM_a/dt x_a (see Decomposition.Madot)."""
    n, m = xa.shape
    S_inv_mul(phi, xa, w1, w3[0])  # y (w3[0]: S_inv_mul's scratch, then b's)
    b = w3[0]  # scratch until block_mul fills w3 (no allocation per call)
    b[:] = 0.0
    for i in range(n):
        for a in range(m):
            for c in range(m):
                b[a] += phidot[i, a, c] * w1[i, c]
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for c in range(m):
                acc += Mdot[i, a, c] * w1[i, c] - M[i, a, c] * b[c]
            w2[i, a] = acc  # z
    block_mul(M, w1, w3)
    S_inv_T_mul(phi, w3, out)  # M_a x_a, temporarily in out
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for c in range(m):
                acc += phidot[i, c, a] * out[0, c]
            w2[i, a] -= acc
    S_inv_T_mul(phi, w2, out)


@njit(cache=True, inline="always")
def stage(law, switching, has_mdot, apply, need_ta, row, t, bl, q, qdot, act, d_ctrl, h_or_bias, minus, M,
          Mdot, ref, P, IX, JX, PH, OUT, REC, RS):
    """One integrator stage of the sim's compiled path: unpacks the packed arrays and calls
    :func:`law_stage`; with ``row`` >= 0 (a recorded step boundary) it also records that row.

    h = h_or_bias - minus when ``minus`` is given (the plant's qfrc_bias and qfrc_passive), else
    h_or_bias. ``switching`` + 10 flags diagonal inertia blocks (a cheaper pass over phi and M). P = (p1, p2, p3, p4, ctrl_gain), IX = (act_adr, act_dof), JX = (ql_act,
    ql_actuators), PH = (phi, phidot), OUT = (Ta, T, qa, qa_dot, s, work[6], zeros, diag(phi), diag(M))
    (the two diagonals are read by the diagonal-inertia path only).

    Recording (``row`` >= 0): REC (K, N, n, m) receives q, qdot and T in slots 0-2, T_a in slot
    3 when K leaves room for it (K = 4, or 5 with sliding mode: an inertia that changes along
    the run, so that T_a cannot be recovered from T afterwards) and s in the last slot (sliding
    mode); RS (2 + 2m, N) receives t, V, q_L (m rows) and qdot_L (m rows). Everything else a
    run reports is a function of these (:class:`formation_mj.simulation.sim._Derivation`).
    """
    n, m = q.shape
    if minus is None:
        minus = OUT[11]  # zeros: h is given whole
    boundary = row >= 0
    ta = need_ta or boundary
    # the caller's flags (bits of switching // 10): 1 every M block (and so phi) is diagonal,
    # 2 actuator k of agent i drives its DOF k with unit gain, 4 every E row has row 1's gains
    diag = switching // 10
    sw = switching % 10
    V = law_stage(law, q, qdot, act, JX[0], h_or_bias, minus, M, PH[0], PH[1], Mdot, has_mdot, diag, ref, P[0],
                  P[1], P[2], P[3], sw, bl, IX[0], IX[1], P[4], JX[1], apply, ta, boundary, d_ctrl,
                  OUT[0], OUT[1], OUT[2], OUT[3], OUT[4], OUT[5:14])
    if boundary:
        record_row(law, row, t, V, q, qdot, OUT, REC, RS)


@njit(cache=True, inline="always")
def record_row(law, row, t, V, q, qdot, OUT, REC, RS):
    """Row ``row`` of the recorder's blocks REC and RS at a step boundary (see :func:`stage`)."""
    n, m = q.shape
    RS[0, row] = t
    RS[1, row] = V
    for a in range(m):
        RS[2 + a, row] = OUT[2, 0, a]
        RS[2 + m + a, row] = OUT[3, 0, a]
    K = REC.shape[0]
    s_slot = K - 1 if law == SMC else -1
    ua_slot = 3 if K - (1 if law == SMC else 0) == 4 else -1
    for i in range(n):
        for a in range(m):
            REC[0, row, i, a] = q[i, a]
            REC[1, row, i, a] = qdot[i, a]
            REC[2, row, i, a] = OUT[1, i, a]
            if ua_slot >= 0:
                REC[ua_slot, row, i, a] = OUT[0, i, a]
            if s_slot >= 0:
                REC[s_slot, row, i, a] = OUT[4, i, a]


#: Slots of a run's step sums (:func:`step_sums`; float64, the law stage owns the array).
SUMS_EFFORT, SUMS_TV, SUMS_TVA, SUMS_T0, SUMS_T1, SUMS_Y, SUMS_COUNT = range(7)
SUMS_BEFORE = 8  # 8-11: effort, TV(T), TV(T_a) and the last time before the last boundary was added
SUMS_SIZE = 12


@njit(cache=True, inline="always")
def step_sums(S, P, t, T, Ta):
    """Adds the step boundary at time ``t`` with forces T, T_a (n, m) to the run's sums S
    (SUMS_SIZE,): the trapezoid integral of y = sum_ij T_ij^2 over the boundary times, the
    sums of |T - T_prev| and |T_a - T_a,prev| over every element (P (2, n, m): the previous
    boundary's T and T_a, replaced here), the first and last time, the last y and the
    boundaries counted; S[SUMS_BEFORE:] keeps the three sums and the last time as they were
    before this boundary (a run cut one boundary earlier, see ``sim._step_sums``). Called at
    every step boundary (not at the RK4 stages), with the T and T_a that row would record."""
    n, m = T.shape
    y = 0.0
    dT = 0.0
    dA = 0.0
    for i in range(n):
        for a in range(m):
            x = T[i, a]
            xa = Ta[i, a]
            y += x * x
            dT += abs(x - P[0, i, a])
            dA += abs(xa - P[1, i, a])
            P[0, i, a] = x
            P[1, i, a] = xa
    S[SUMS_BEFORE] = S[SUMS_EFFORT]
    S[SUMS_BEFORE + 1] = S[SUMS_TV]
    S[SUMS_BEFORE + 2] = S[SUMS_TVA]
    S[SUMS_BEFORE + 3] = S[SUMS_T1]
    if S[SUMS_COUNT] == 0.0:
        S[SUMS_T0] = t
    else:
        S[SUMS_EFFORT] += 0.5 * (y + S[SUMS_Y]) * (t - S[SUMS_T1])
        S[SUMS_TV] += dT
        S[SUMS_TVA] += dA
    S[SUMS_T1] = t
    S[SUMS_Y] = y
    S[SUMS_COUNT] += 1.0


@njit(cache=True)
def S_inv_T_rows(phi, T, out):
    """out[r] = S^-T T[r] for every row r of T (N, n, m), one constant phi."""
    for r in range(T.shape[0]):
        S_inv_T_mul(phi, T[r], out[r])


@njit(cache=True)
def law_stage(law, q, qdot, act, ql_act, h, minus, M, phi, phidot, Mdot, has_mdot, diag, ref, p1, p2, p3, p4,
              switching, bl, act_adr, act_dof, ctrl_gain, ql_actuators, apply, need_ta, need_v, d_ctrl, Ta, T, qa,
              qa_dot, s, work):
    """Computed torque (law = CT) or sliding mode (law = SMC) at one state.

    Reads q, qdot (n, m) and the carried q_L from ``act[ql_act]``, h - minus as the model's
    C qdot + g - passive forces (minus: zeros when h is whole); writes qdot_L to the q_L
    integrators' ctrl (``d_ctrl[ql_actuators]``) and fills s (SMC). When ``apply`` it
    computes the per-agent forces T and writes the agents' ctrl,
    ``d_ctrl[act_adr[i, k]] = T[i, act_dof[i, k]] / ctrl_gain[i, act_dof[i, k]]``, and with
    ``need_ta`` also Ta = S^-T T. With ``need_v`` it also fills qa, qa_dot and returns the
    Lyapunov function V (else 0). p1..p4 are the law's (n, m) parameters: CT (kp, kv, -, -),
    SMC (lambda, gamma, m1, m2). ``work`` is (9, n, m): six scratch rows, zeros, and the
    diagonals of phi and M (read by the diagonal path only). ``diag`` holds flag bits: 1 every
    M_i (and so phi_i) is diagonal, so only the diagonals are read; 2 the actuator map is the
    identity with unit gains; 4 every E row has row 1's gains (the last two are used by the
    computed-torque diagonal path, :func:`_ct_diag`).

    T is formed without going through T_a: with T_a = M_a w + C_a qdot_a (+ SMC terms t_a),
    S^T T_a = M (S^-1 w - b) + h (+ S^T t_a), b = (Sdot qdot)_L, because S^T S^-T = I and
    S^-1 (b, 0) = b for every agent. The passes are fused: one over the agents for qdot_L and
    b, one for the decomposed errors and w, one backwards for S^-1's cumulative sums, one for
    T and the ctrl (SMC adds one for S^T t_a): O(n m^2) with few sweeps over memory.
    """
    n, m = q.shape
    flags = diag
    diag = (flags & 1) == 1
    if law == CT and diag and not has_mdot:
        return _ct_diag(q, qdot, act, ql_act, h, minus, work[8], work[7], phi, ref, p1, p2, act_adr, act_dof,
                        ctrl_gain, ql_actuators, apply, need_ta, need_v, d_ctrl, Ta, T, qa, qa_dot, work,
                        (flags & 2) == 2, (flags & 4) == 4)
    # pass 1: qdot_L = sum phi_i qdot_i and b = sum phidot_i qdot_i
    # (m,) scratch in rows of ``work`` that are free until they are needed below (no allocation
    # per stage): qdot_L in work[1], b (used up in pass 4) in work[5], corr (pass 3-4) in work[4]
    qLd, b = work[1][0], work[5][0]
    qLd[:] = 0.0
    b[:] = 0.0
    for i in range(n):
        if diag:
            for a in range(m):
                qLd[a] += phi[i, a, a] * qdot[i, a]
        else:
            for a in range(m):
                acc = 0.0
                for c in range(m):
                    acc += phi[i, a, c] * qdot[i, c]
                qLd[a] += acc
        if has_mdot:
            for a in range(m):
                for c in range(m):
                    b[a] += phidot[i, a, c] * qdot[i, c]
    for a in range(m):
        d_ctrl[ql_actuators[a]] = qLd[a]
    # pass 2: errors, s and w, row by row (row 0: L, row j: E_j = q_{j-1} - q_j)
    w = work[2]
    V = 0.0
    for j in range(n):
        for a in range(m):
            if j == 0:
                x = act[ql_act[a]]
                xd = qLd[a]
            else:
                x = q[j - 1, a] - q[j, a]
                xd = qdot[j - 1, a] - qdot[j, a]
            e = x - ref[0, j, a]
            ed = xd - ref[1, j, a]
            if need_v:
                qa[j, a] = x
                qa_dot[j, a] = xd
            if law == CT:
                w[j, a] = ref[2, j, a] - p2[j, a] * ed - p1[j, a] * e
                if need_v:
                    V += 0.5 * ed * ed + 0.5 * p1[j, a] * e * e
            else:
                s[j, a] = ed + p1[j, a] * e
                w[j, a] = ref[2, j, a] - p1[j, a] * ed
    if need_v and law == SMC:  # 1/2 s^T M_a s = 1/2 y^T M y with y = S^-1 s
        y = work[3]
        S_inv_mul(phi, s, y, work[4][0])  # (work[4]: scratch until pass 3)
        for i in range(n):
            for a in range(m):
                for c in range(m):
                    V += 0.5 * y[i, a] * M[i, a, c] * y[i, c]
    if not apply:
        return V
    # pass 3 (backwards): the sums of S^-1 w
    R = work[3]
    corr = tail_sums(phi, w, R, diag, work[4][0])
    # pass 4: T_i = M_i (y_i - b) + h_i with y_i = R_i + w_L - corr
    for i in range(n):
        for a in range(m):
            acc = h[i, a] - minus[i, a]
            if diag:
                acc += M[i, a, a] * (R[i, a] + w[0, a] - corr[a] - b[a])
            else:
                for c in range(m):
                    acc += M[i, a, c] * (R[i, c] + w[0, c] - corr[c] - b[c])
            T[i, a] = acc
    if law == SMC:
        ta = work[4]
        if has_mdot:
            Madot_mul(M, Mdot, phi, phidot, s, ta, work[3], work[5], work[0])
            for j in range(n):
                for a in range(m):
                    ta[j, a] *= -0.5
        else:
            for j in range(n):
                for a in range(m):
                    ta[j, a] = 0.0
        for j in range(n):
            for a in range(m):
                sj = s[j, a]
                k = p3[j, a] + 0.5 * p4[j, a] * abs(sj) + p2[j, a]
                if switching == SIGN:
                    sw = 1.0 if sj > 0 else (-1.0 if sj < 0 else 0.0)
                else:
                    sw = min(1.0, max(-1.0, sj / bl))
                ta[j, a] -= k * sw
        S_T_mul(phi, ta, work[5])
        for i in range(n):
            for a in range(m):
                T[i, a] += work[5, i, a]
    for i in range(n):
        for k in range(m):
            d = act_dof[i, k]
            d_ctrl[act_adr[i, k]] = T[i, d] / ctrl_gain[i, d]
    if need_ta:
        S_inv_T_mul(phi, T, Ta)
    return V


@njit(cache=True, inline="always")
def _ct_diag(q, qdot, act, ql_act, h, minus, Md, phid, phi, ref, kp, kv, act_adr, act_dof, ctrl_gain, ql_actuators,
             apply, need_ta, need_v, d_ctrl, Ta, T, qa, qa_dot, work, identity, uniform):
    """:func:`law_stage` for computed torque with diagonal, constant inertia blocks (point
    masses), on the compact diagonals ``Md``, ``phid`` (n, m) of M and phi, in two passes over
    the agents: a backward one that forms qdot_L, every E row's w, S^-1's tail sums R and
    their phi-weighted sum together, and a forward one for T. ``identity``: actuator k of
    agent i drives DOF k with unit gain, so ctrl is T itself (T / 1 is T exactly); T is then
    stored only when it is reported (``need_v``, ``need_ta``). ``uniform``: every E row has
    the gains of row 1. Less memory per stage is what makes it faster: the stage runs between
    MuJoCo's passes over a large model, with a cold cache."""
    n, m = q.shape
    qLd, corr, w0 = work[0][0], work[1][0], work[2][0]  # (m,) scratch: no allocation per stage
    R, VT = work[3], work[4]
    V = 0.0
    # The backward pass DOF by DOF: each DOF's sums (R, corr, qdot_L) are chains of their own,
    # kept in registers; the same operations in the same order per DOF as agent by agent.
    for a in range(m):
        r = 0.0
        R[n - 1, a] = r
        c = 0.0
        ld = phid[n - 1, a] * qdot[n - 1, a]
        for j in range(n - 1, 0, -1):
            g = 1 if uniform else j
            x = q[j - 1, a] - q[j, a]
            xd = qdot[j - 1, a] - qdot[j, a]
            e = x - ref[0, j, a]
            ed = xd - ref[1, j, a]
            if need_v:
                qa[j, a] = x
                qa_dot[j, a] = xd
                VT[j, a] = 0.5 * ed * ed + 0.5 * kp[g, a] * e * e
            c += phid[j, a] * r
            r = r + (ref[2, j, a] - kv[g, a] * ed - kp[g, a] * e)
            R[j - 1, a] = r
            ld += phid[j - 1, a] * qdot[j - 1, a]
        corr[a] = c
        qLd[a] = ld
    if need_v:  # V summed in the agents' order (rows n-1 .. 1, then the L row below)
        for j in range(n - 1, 0, -1):
            for a in range(m):
                V += VT[j, a]
    for a in range(m):
        corr[a] += phid[0, a] * R[0, a]
        d_ctrl[ql_actuators[a]] = qLd[a]
        x = act[ql_act[a]]
        xd = qLd[a]
        e = x - ref[0, 0, a]
        ed = xd - ref[1, 0, a]
        if need_v:
            qa[0, a] = x
            qa_dot[0, a] = xd
            V += 0.5 * ed * ed + 0.5 * kp[0, a] * e * e
        w0[a] = ref[2, 0, a] - kv[0, a] * ed - kp[0, a] * e
    if not apply:
        return V
    if identity and not (need_v or need_ta):
        for i in range(n):
            for a in range(m):
                d_ctrl[i * m + a] = h[i, a] - minus[i, a] + Md[i, a] * (R[i, a] + w0[a] - corr[a])
    else:
        for i in range(n):
            for a in range(m):
                T[i, a] = h[i, a] - minus[i, a] + Md[i, a] * (R[i, a] + w0[a] - corr[a])
        if identity:
            for i in range(n):
                for a in range(m):
                    d_ctrl[i * m + a] = T[i, a]
        else:
            for i in range(n):
                for k in range(m):
                    dd = act_dof[i, k]
                    d_ctrl[act_adr[i, k]] = T[i, dd] / ctrl_gain[i, dd]
    if need_ta:
        S_inv_T_mul(phi, T, Ta)
    return V


@njit(cache=True)
def unhealthy(qpos, qvel, act, limit):
    """True when any state value is non-finite or larger in magnitude than ``limit``."""
    for x in (qpos, qvel, act):
        for v in x:
            if not (abs(v) <= limit):
                return True
    return False


_WARM = [False, False]  # warm_up, warm_up_stage


def warm_up() -> float:
    """Compiles (or loads from numba's on-disk cache) the kernels every kernel run uses for the
    argument types the runner uses, so the first simulated stage is not charged with it (the
    Python callback's :func:`stage`: :func:`warm_up_stage`; the compiled callback:
    :func:`formation_mj.simulation._native.callback`). Returns the seconds it took (0 after the first call in a process)."""
    if _WARM[0]:
        return 0.0
    import time

    start = time.perf_counter()
    n, m = 2, 1
    M = np.ones((n, m, m))
    phi, Ms_inv = np.empty((n, m, m)), np.empty((m, m))
    phi_of(M, phi, Ms_inv, np.zeros((2, m, m)))  # (the form with scratch, as the runner calls it)
    unhealthy(np.zeros(2), np.zeros(2), np.zeros(1), 1e8)
    # what the results, the metrics and the recording call afterwards (no frames: no C call)
    S_inv_T_rows(phi, np.zeros((1, n, m)), np.zeros((1, n, m)))
    step_sums(np.zeros(SUMS_SIZE), np.zeros((2, n, m)), 0.0, np.zeros((n, m)), np.zeros((n, m)))  # (every law stage)
    min_pair_distance(np.zeros((1, 2, 2)))
    none = np.zeros(0, dtype=np.int64)
    kinematics_frames(0, 0, 0, np.zeros(2), np.zeros((1, 2)), none, np.zeros((1, 3)), np.zeros((1, 9)),
                      np.zeros((1, 3)), none, none, np.zeros((0, 0, 3)), np.zeros((0, 0, 9)), np.zeros((0, 0, 3)))
    _WARM[0] = True
    return time.perf_counter() - start


def warm_up_stage() -> None:
    """Compiles (or loads from numba's cache) :func:`stage` and :func:`phidot_of` for the
    argument types of the kernel's Python callback
    (:class:`formation_mj.simulation.law_stage.KernelStage`), where a run takes it."""
    if _WARM[1]:
        return
    n, m = 2, 1
    f2 = np.zeros((n, m))
    M = np.ones((n, m, m))
    phi, Ms_inv = np.empty((n, m, m)), np.empty((m, m))
    phi_work = np.zeros((2, m, m))
    phi_of(M, phi, Ms_inv, phi_work)
    phidot_of(M, M, phi, Ms_inv, np.empty((n, m, m)), phi_work)  # (that callback's terms of an evaluated model)
    P = np.ones((5, n, m))
    IX = np.zeros((2, n, m), dtype=np.int64)
    JX = np.zeros((2, m), dtype=np.int64)
    PH = np.zeros((2, n, m, m))
    OUT = np.zeros((14, n, m))
    REC = np.zeros((3, 1, n, m))
    RS = np.zeros((2 + 2 * m, 1))
    ref = np.zeros((3, n, m))
    ctrl = np.zeros(4)
    for minus in (f2, None):
        stage(CT, SIGN, False, True, False, 0, 0.0, 1.0, f2, f2, np.zeros(1), ctrl, f2, minus, M, M, ref, P, IX,
              JX, PH, OUT, REC, RS)
    _WARM[1] = True


# ---- the native control callback (see formation_mj.simulation._native) ----------------------------------
# It lives in this file because numba's on-disk cache is invalidated per source file: a cached
# callback in another file would keep calling an old compiled copy of ``stage``.
#
# The callback finds its run's context through one process-global int64, the C symbol
# CONTEXT_SYMBOL: the compiled code refers to it by name and the JIT linker resolves that name,
# when the code is compiled or loaded from numba's cache, to the address registered here with
# llvmlite's public ``add_symbol``. So nothing about MuJoCo's struct layouts is compiled in
# (mjData changes between minor releases): the context itself carries the address of the mjData
# it belongs to and the word offset of ``mjData.time``, which formation_mj.simulation._native locates at run
# time. mjcb_control is process-global too, so one slot is all a process needs.
CONTEXT_SYMBOL = "formation_mj_native_context"
CONTEXT_SLOT = ctypes.c_int64(0)
try:
    _llvm.add_symbol(CONTEXT_SYMBOL, ctypes.addressof(CONTEXT_SLOT))
    CONTEXT_ERROR = None
except Exception as exc:  # noqa: BLE001 - reported as the reason the compiled path is off
    CONTEXT_ERROR = f"llvmlite could not register the context symbol ({type(exc).__name__}: {exc})"

SLOTS = ("n", "m", "law", "switching", "hold", "step", "boundary", "row", "base", "chunk", "miss",
         "K", "N", "qpos", "qvel", "act", "ctrl", "bias", "passive", "M", "nomdot", "T0", "TH", "R0", "RH",
         "P", "IX", "JX", "PH", "OUT", "REC", "RS", "F", "efp", "efv", "em", "ed", "eqpos", "eqvel",
         "D0", "DH", "applied", "mbuf", "hbuf", "data", "wtime",
         "inertia", "msrc", "nmsrc", "midx", "mdot", "mdbuf", "cbuf", "rbuf", "rne", "comvel", "holo", "msinv",
         "phiwork", "sums", "sumsprev")
# The slots' indices, as names (numba freezes these module constants into the compiled code).
(_N, _M, _LAW, _SWITCHING, _HOLD, _STEP, _BOUNDARY, _ROW, _BASE, _CHUNK, _MISS, _K, _NROWS, _QPOS, _QVEL,
 _ACT, _CTRL, _BIAS, _PASSIVE, _MM, _NOMDOT, _T0, _TH, _R0, _RH, _P, _IX, _JX, _PH, _OUT, _REC, _RS, _F,
 _EFP, _EFV, _EM, _ED, _EQPOS, _EQVEL, _D0, _DH, _APPLIED, _MBUF, _HBUF, _DATA, _WTIME,
 _INERTIA, _MSRC, _NMSRC, _MIDX, _MDOT, _MDBUF, _CBUF, _RBUF, _RNE, _COMVEL, _HOLO, _MSINV,
 _PHIWORK, _SUMS, _SUMSPREV) = range(len(SLOTS))
# Values of the "inertia" slot: constant blocks (the "M" slot), or M_i(q) read at every stage from
# the sparse M of the data that holds this stage's position pass: the plant's own (exact model, no
# Mdot needed) or the evaluated model's (an estimate, or the plant model in its own data).
INERTIA_CONSTANT, INERTIA_PLANT, INERTIA_EVALUATED = 0, 1, 2


@intrinsic
def _context_address(typingctx):
    """The value of the process-global int64 CONTEXT_SYMBOL (an external global of the code)."""
    sig = types.int64()

    def codegen(context, builder, signature, args):
        module = builder.module
        slot = module.globals.get(CONTEXT_SYMBOL)
        if slot is None:
            slot = ir.GlobalVariable(module, ir.IntType(64), CONTEXT_SYMBOL)
            slot.linkage = "external"
        return builder.load(slot)

    return sig, codegen


@intrinsic
def _ptr(typingctx, addr):
    """An int64 address as a ``void *``."""
    sig = types.voidptr(types.int64)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.voidptr))

    return sig, codegen


@intrinsic
def _address_of(typingctx, ptr):
    """A ``void *`` as an int64 address."""
    sig = types.int64(types.voidptr)

    def codegen(context, builder, signature, args):
        return builder.ptrtoint(args[0], ir.IntType(64))

    return sig, codegen


@intrinsic
def _call_mj(typingctx, fn, m_addr, d_addr):
    """Calls the C function ``void fn(const mjModel*, mjData*)`` at address ``fn``."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        vp = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], vp), builder.inttoptr(args[2], vp)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _call_rne(typingctx, fn, m_addr, d_addr, flg, out):
    """Calls ``void mj_rne(const mjModel*, mjData*, int flg_acc, mjtNum* result)`` at ``fn``."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        vp = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp, ir.IntType(32), vp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], vp), builder.inttoptr(args[2], vp),
                         builder.trunc(args[3], ir.IntType(32)), builder.inttoptr(args[4], vp)])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True)
def _rne_at(rne, comvel, m_addr, d_addr, qvel, v, out):
    """MuJoCo's bias c(q, v) into ``out``: qvel = v, ``mj_comVel``, ``mj_rne`` without the
    acceleration term (as :meth:`formation_mj.model.terms.ModelTerms._rne`)."""
    for i in range(qvel.shape[0]):
        qvel[i] = v[i]
    _call_mj(comvel, m_addr, d_addr)
    _call_rne(rne, m_addr, d_addr, 0, out.ctypes.data)


@njit(cache=True)
def rne_mdot(rne, comvel, m_addr, d_addr, qvel, m, W, Cb, out):
    """Mdot (n, m, m) into ``out`` by RNE polarisation, the operations of
    :meth:`formation_mj.model.terms.ModelTerms._mdot` in its order (so bit for bit the same): with
    s = max(1, max |qvel|), column k of every agent's C is ((c(qvel + s e_k) - c(qvel)) - c(s e_k)
    + c(0)) / 2s, e_k the k-th DOF of every agent (agents are contiguous in qvel), and
    Mdot = C + C^T; qvel and the velocity pass are restored afterwards. ``qvel`` is the data's
    own (nv,) array; W (8, nv) and Cb (n, m, m) are scratch. ``rne``, ``comvel``: the
    addresses of ``mj_rne`` and ``mj_comVel``."""
    nv = qvel.shape[0]
    n = nv // m
    qv, zero, g, c0, w, v, c1, c2 = W[0], W[1], W[2], W[3], W[4], W[5], W[6], W[7]
    top = 0.0
    nan = False
    for i in range(nv):
        qv[i] = qvel[i]
        zero[i] = 0.0
        x = abs(qv[i])
        if x != x:
            nan = True
        elif x > top:
            top = x
    scale = 1.0 if (nan or not top > 1.0) else top  # Python's max(1.0, nan) is 1.0
    _rne_at(rne, comvel, m_addr, d_addr, qvel, zero, g)
    _rne_at(rne, comvel, m_addr, d_addr, qvel, qv, c0)
    for k in range(m):
        for i in range(nv):
            w[i] = 0.0
        for i in range(n):
            w[i * m + k] = scale
        for i in range(nv):
            v[i] = qv[i] + w[i]
        _rne_at(rne, comvel, m_addr, d_addr, qvel, v, c1)
        _rne_at(rne, comvel, m_addr, d_addr, qvel, w, c2)
        for i in range(n):
            for a in range(m):
                x = c1[i * m + a]
                x -= c0[i * m + a]
                x -= c2[i * m + a]
                x += g[i * m + a]
                Cb[i, a, k] = x / (2.0 * scale)
    for i in range(n):
        for a in range(m):
            for b in range(m):
                out[i, a, b] = Cb[i, a, b] + Cb[i, b, a]
    for i in range(nv):
        qvel[i] = qv[i]
    _call_mj(comvel, m_addr, d_addr)


@njit(cache=True)
def gather_blocks(src, index, out):
    """out[i, a, b] = src[index[i, a, b]], 0 where the index is negative (an entry outside
    MuJoCo's sparsity pattern): :meth:`formation_mj.model.builder.Layout.M_blocks` on a flat index."""
    n, m = out.shape[0], out.shape[1]
    for i in range(n):
        for a in range(m):
            for b in range(m):
                k = index[i, a, b]
                out[i, a, b] = src[k] if k >= 0 else 0.0


@njit(cache=True)
def average_of(phi, q, out):
    """out = q_L = sum_i phi_i q_i (m,) for constant weights phi (n, m, m) (the holonomic
    decomposition's average position)."""
    n, m = q.shape
    for a in range(m):
        acc = 0.0
        for i in range(n):
            for b in range(m):
                acc += phi[i, a, b] * q[i, b]
        out[a] = acc


@njit(cache=True)
def inertia_stage(C, n, m, q, act, M, Mdot, PH):
    """The inertia terms of one stage for configuration-dependent agents, as the Python
    callback forms them: M_i(q) gathered from the sparse M of the data that holds the stage's
    position pass, Mdot by RNE polarisation (when the law needs it: ``mdot`` slot), then the
    holonomic q_L = sum phi_i q_i into ``act`` (constant phi in PH[0]) or the report's phi(q)
    and phidot (their scratch: the (2, m, m) ``phiwork`` slot, so that a stage allocates nothing)."""
    gather_blocks(carray(_ptr(C[_MSRC]), (C[_NMSRC],), np.float64),
                  carray(_ptr(C[_MIDX]), (n, m, m), np.int64), M)
    if C[_MDOT] != 0:
        nv = n * m
        rne_mdot(C[_RNE], C[_COMVEL], C[_EM], C[_ED], carray(_ptr(C[_EQVEL]), (nv,), np.float64), m,
                 carray(_ptr(C[_RBUF]), (8, nv), np.float64), carray(_ptr(C[_CBUF]), (n, m, m), np.float64), Mdot)
    if C[_HOLO] != 0:
        average_of(PH[0], q, act)
    else:
        Ms_inv = carray(_ptr(C[_MSINV]), (m, m), np.float64)
        work = carray(_ptr(C[_PHIWORK]), (2, m, m), np.float64)
        phi_of(M, PH[0], Ms_inv, work)
        if C[_MDOT] != 0:
            phidot_of(M, Mdot, PH[0], Ms_inv, PH[1], work)


@njit(cache=True, inline="always")
def _ct_diag_stage(C, n, m, q, act, h, minus, phi, ref, apply, need_ta, row, t):
    """:func:`stage` for computed torque with diagonal, constant inertia blocks, written into
    the callback (inlined, as :func:`_ct_diag` and :func:`record_row` are): the same
    operations on the same arrays, without the two calls of ``stage`` and ``law_stage``, whose
    thirty-odd array arguments cost more than the law itself for a small group."""
    OUT = carray(_ptr(C[_OUT]), (14, n, m), np.float64)
    work = OUT[5:14]
    flags = C[_SWITCHING] // 10
    qdot = carray(_ptr(C[_QVEL]), (n, m), np.float64)
    P = carray(_ptr(C[_P]), (5, n, m), np.float64)
    IX = carray(_ptr(C[_IX]), (2, n, m), np.int64)
    JX = carray(_ptr(C[_JX]), (2, m), np.int64)
    ctrl = carray(_ptr(C[_CTRL]), (n * m + m,), np.float64)
    boundary = row >= 0
    # (T_a when the held control needs it and at every boundary, for the step sums: constant inertia records T,
    # and the rows' T_a is derived from it)
    V = _ct_diag(q, qdot, act, JX[0], h, minus, work[8], work[7], phi, ref, P[0], P[1], IX[0], IX[1], P[4], JX[1],
                 apply, need_ta, boundary, ctrl, OUT[0], OUT[1], OUT[2], OUT[3], work, (flags & 2) == 2,
                 (flags & 4) == 4)
    if boundary:
        record_row(CT, row, t, V, q, qdot, OUT, carray(_ptr(C[_REC]), (C[_K], C[_NROWS], n, m), np.float64),
                   carray(_ptr(C[_RS]), (2 + 2 * m, C[_NROWS]), np.float64))


@njit(cache=True, inline="always")
def _rate_stage(C, n, m, phi):
    """The stage of the SENSED_STAGES callback: qdot_L = sum_i phi_i qdot_i (n, m, m) into the
    q_L integrators' ctrl, in the order of the first pass of :func:`law_stage` (no diagonal
    flags, no Mdot), which is all that pass writes with the law not applied and no row
    recorded (the general callback on a sensed run's context)."""
    qdot = carray(_ptr(C[_QVEL]), (n, m), np.float64)
    d_ctrl = carray(_ptr(C[_CTRL]), (n * m + m,), np.float64)
    ql_actuators = carray(_ptr(C[_JX]), (2, m), np.int64)[1]
    qLd = carray(_ptr(C[_OUT]), (14, n, m), np.float64)[6][0]  # law_stage's scratch row for it
    qLd[:] = 0.0
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for c in range(m):
                acc += phi[i, a, c] * qdot[i, c]
            qLd[a] += acc
    for a in range(m):
        d_ctrl[ql_actuators[a]] = qLd[a]


# The callback is one cfunc per law family, compiled (or loaded from numba's cache) when a run
# first needs it, so that a run compiles only the paths its context takes. ``_control`` is the
# general one; the point-mass computed-torque one is the same function compiled with _FAMILY =
# POINT_MASS_CT, a constant on which numba prunes the branches the point-mass test excludes
# (inertia_stage, stage / law_stage: sliding mode, Mdot, the general passes): the same source,
# so a point-mass run does the same operations on either. The third, SENSED_STAGES, is the
# callback of a sensed run's integrator stages (formation_mj.simulation.sensed_path: the law
# never applied, no row recorded), which writes the q_L integrators' qdot_L alone
# (:func:`_rate_stage`); the sensed path asks for it by name.
POINT_MASS_CT, GENERAL, SENSED_STAGES = 0, 1, 2
FAMILIES = ("point-mass computed torque", "general", "sensed integrator stages")
_FAMILY = GENERAL


def family_of(C) -> int:
    """The callback family for the context ``C``: POINT_MASS_CT where the callback takes the
    point-mass computed-torque path (:func:`_ct_diag_stage`: computed torque, diagonal
    constant inertia blocks, no Mdot, no inertia stage), else GENERAL."""
    if C[_LAW] == CT and ((C[_SWITCHING] // 10) & 1) == 1 and C[_MDOT] == 0 and C[_INERTIA] == 0:
        return POINT_MASS_CT
    return GENERAL


def _control(m_ptr, d_ptr):
    ctx = _context_address()
    if ctx == 0:  # no run installed a context
        return
    C = carray(_ptr(ctx), (len(SLOTS),), np.int64)
    if C[_DATA] != _address_of(d_ptr):  # another mjData is being stepped: not this run's
        return
    wt = C[_WTIME]
    t = carray(d_ptr, (wt + 1,), np.float64)[wt]
    n, m = C[_N], C[_M]
    nv = n * m
    chunk = C[_CHUNK]
    k = C[_STEP] - C[_BASE]
    T0 = carray(_ptr(C[_T0]), (chunk + 1,), np.float64)
    TH = carray(_ptr(C[_TH]), (chunk,), np.float64)
    if t == T0[k]:
        half, j = False, k
    elif k < chunk and t == TH[k]:
        half, j = True, k
    elif t == T0[k + 1]:
        half, j = False, k + 1
    else:
        C[_MISS] = 1
        return
    if half:
        ref = carray(_ptr(C[_RH]), (chunk, 3, n, m), np.float64)[j]
    else:
        ref = carray(_ptr(C[_R0]), (chunk + 1, 3, n, m), np.float64)[j]
    boundary = C[_BOUNDARY] == 1
    row = -1
    if boundary:
        C[_BOUNDARY] = 0
        row = C[_ROW]
    hold = C[_HOLD]
    step = C[_STEP]
    apply = hold == 0 or (boundary and step % hold == 0)  # hold 0: continuous control
    need_ta = (apply and hold > 0) or boundary  # (and T stored, T_a formed at every boundary: the step sums)
    F = carray(_ptr(C[_F]), (2,), np.float64)  # (boundary layer, disturbance belief)
    if C[_ED] != 0:  # an estimate model: its terms at this stage's state, as ModelTerms.evaluate
        # (no contacts or equality constraints, limits within the arena: step_loop.bounded_memory)
        src_q, src_v = carray(_ptr(C[_QPOS]), (nv,), np.float64), carray(_ptr(C[_QVEL]), (nv,), np.float64)
        dst_q, dst_v = carray(_ptr(C[_EQPOS]), (nv,), np.float64), carray(_ptr(C[_EQVEL]), (nv,), np.float64)
        for i in range(nv):
            dst_q[i] = src_q[i]
            dst_v[i] = src_v[i]
        _call_mj(C[_EFP], C[_EM], C[_ED])  # mj_fwdPosition(estimate model, estimate data)
        _call_mj(C[_EFV], C[_EM], C[_ED])  # mj_fwdVelocity (C[_BIAS], C[_PASSIVE]: the estimate's)
    h_or_bias = carray(_ptr(C[_BIAS]), (n, m), np.float64)
    minus = carray(_ptr(C[_PASSIVE]), (n, m), np.float64)
    if C[_APPLIED] != 0:  # disturbances: F(t) from the table into qfrc_applied, as sim's disturb()
        if half:
            Fd = carray(_ptr(C[_DH]), (chunk, n, m), np.float64)[j]
        else:
            Fd = carray(_ptr(C[_D0]), (chunk + 1, n, m), np.float64)[j]
        applied = carray(_ptr(C[_APPLIED]), (n, m), np.float64)
        for i in range(n):
            for a in range(m):
                applied[i, a] = Fd[i, a]
        belief = F[1]
        if belief != 0.0:  # the law subtracts F^ = belief F: folded into "minus"
            mbuf = carray(_ptr(C[_MBUF]), (n, m), np.float64)
            if C[_ED] != 0:  # estimate: h = bias - passive whole (as ModelTerms), minus = F^
                hbuf = carray(_ptr(C[_HBUF]), (n, m), np.float64)
                for i in range(n):
                    for a in range(m):
                        hbuf[i, a] = h_or_bias[i, a] - minus[i, a]
                        mbuf[i, a] = Fd[i, a] * belief
                h_or_bias = hbuf
            else:  # exact model: minus = passive + F^
                for i in range(n):
                    for a in range(m):
                        mbuf[i, a] = minus[i, a] + Fd[i, a] * belief
            minus = mbuf
    has_mdot = C[_MDOT] != 0  # a runtime value, so the kernel is the same specialisation as in Python
    q = carray(_ptr(C[_QPOS]), (n, m), np.float64)
    act = carray(_ptr(C[_ACT]), (m,), np.float64)  # (holonomic: q_L = sum phi_i q_i, filled below)
    M = carray(_ptr(C[_MM]), (n, m, m), np.float64)
    if has_mdot:
        Mdot = carray(_ptr(C[_MDBUF]), (n, m, m), np.float64)
    else:
        Mdot = carray(_ptr(C[_NOMDOT]), (1, 1, 1), np.float64)
    PH = carray(_ptr(C[_PH]), (2, n, m, m), np.float64)
    if _FAMILY != POINT_MASS_CT and C[_INERTIA] != 0:  # (a point-mass context has constant inertia)
        inertia_stage(C, n, m, q, act, M, Mdot, PH)
    if _FAMILY == SENSED_STAGES:
        if apply or boundary or has_mdot:  # not a sensed run's integrator stage
            C[_MISS] = 1
            return
        _rate_stage(C, n, m, PH[0])
        return
    if C[_LAW] == CT and ((C[_SWITCHING] // 10) & 1) == 1 and not has_mdot:  # point masses: see _ct_diag_stage
        _ct_diag_stage(C, n, m, q, act, h_or_bias, minus, PH[0], ref, apply, need_ta, row, t)
        if boundary and C[_SUMS] != 0:
            _boundary_sums(C, n, m, t)
        return
    if _FAMILY == POINT_MASS_CT:  # not a point-mass context (family_of picks by the test above)
        C[_MISS] = 1
        return
    stage(C[_LAW], C[_SWITCHING], has_mdot, apply, need_ta, row, t, F[0],
          q, carray(_ptr(C[_QVEL]), (n, m), np.float64),
          act, carray(_ptr(C[_CTRL]), (nv + m,), np.float64),
          h_or_bias, minus, M, Mdot,
          ref, carray(_ptr(C[_P]), (5, n, m), np.float64), carray(_ptr(C[_IX]), (2, n, m), np.int64),
          carray(_ptr(C[_JX]), (2, m), np.int64), PH,
          carray(_ptr(C[_OUT]), (14, n, m), np.float64),
          carray(_ptr(C[_REC]), (C[_K], C[_NROWS], n, m), np.float64),
          carray(_ptr(C[_RS]), (2 + 2 * m, C[_NROWS]), np.float64))
    if boundary and C[_SUMS] != 0:
        _boundary_sums(C, n, m, t)


@njit(cache=True, inline="always")
def _boundary_sums(C, n, m, t):
    """:func:`step_sums` of the boundary the callback just took: T = OUT[1], T_a = OUT[0]
    (formed at every boundary: ``need_ta``), into the ``sums`` and ``sumsprev`` slots' arrays."""
    OUT = carray(_ptr(C[_OUT]), (14, n, m), np.float64)
    step_sums(carray(_ptr(C[_SUMS]), (SUMS_SIZE,), np.float64), carray(_ptr(C[_SUMSPREV]), (2, n, m), np.float64),
              t, OUT[1], OUT[0])


def _family_function(family: int):
    """``_control`` for ``family``: the general one itself, else a copy of it whose globals say
    ``_FAMILY = family`` (its own name, so numba's cache keeps it apart)."""
    if family == GENERAL:
        return _control
    fn = pytypes.FunctionType(_control.__code__, {**globals(), "_FAMILY": family}, f"_control_{family}")
    fn.__qualname__ = fn.__name__
    return fn


_CONTROLS: dict = {}


def _compile_control(family: int = GENERAL):
    """The compiled callback of ``family`` (numba ``cfunc``, cached on disk; compiled or loaded
    at the first call in a process), or None with the reason."""
    if CONTEXT_ERROR is not None:
        return None, CONTEXT_ERROR
    if family not in _CONTROLS:
        try:
            fn = cfunc(types.void(types.voidptr, types.voidptr), cache=True)(_family_function(family))
            _CONTROLS[family] = fn, None
        except Exception as exc:  # noqa: BLE001 - reported as the reason the compiled path is off
            _CONTROLS[family] = None, (f"numba could not compile the control callback ({FAMILIES[family]}: "
                                       f"{type(exc).__name__}: {exc})")
    return _CONTROLS[family]


# ---- the compiled step loop (see formation_mj.simulation._native) ------------------------------------------
@njit(cache=True)
def step_loop(fn, m_addr, d_addr, C, k0, k1, log_every, qpos, qvel, act, limit, ints, warn_at, warn0, ncon_at):
    """Steps k0 .. k1-1 of a run with the native control callback: for each, the bookkeeping
    the callback reads (step index, boundary flag, record row) into the context ``C``, then
    ``mj_step`` (``fn``, its address) on the model and data at ``m_addr``, ``d_addr``.

    Stops early after a step with an event the Python loop handles: a state value non-finite
    or above ``limit`` (:func:`unhealthy`), a change of the sum of the warning counters at
    ``ints[warn_at]`` (``ints``: the mjData struct as int32 words; the caller passes the
    instability warnings' counters and their sum ``warn0`` at the start), any contact
    (``ints[ncon_at]`` > 0, when ``ncon_at`` >= 0), or a callback miss. Returns the step after
    which it stopped, or k1 when every step ran without an event.
    """
    for k in range(k0, k1):
        C[_STEP] = k
        C[_BOUNDARY] = 1
        C[_ROW] = k // log_every if k % log_every == 0 else -1
        _call_mj(fn, m_addr, d_addr)
        total = 0
        for w in warn_at:
            total += ints[w]
        if total != warn0 or C[_MISS] != 0 or (ncon_at >= 0 and ints[ncon_at] > 0):
            return k
        if unhealthy(qpos, qvel, act, limit):
            return k
    return k1


@njit(cache=True)
def kinematics_frames(fn, m_addr, d_addr, qpos, q, rows, geom_xpos, geom_xmat, xpos, ids, roots, out_pos, out_mat,
                      out_root):
    """For each frame f: ``qpos = q[rows[f]]``, MuJoCo's ``mj_kinematics`` (``fn``, its
    address), then the world positions (F, K, 3) and rotation matrices (F, K, 9) of the geoms
    ``ids`` into ``out_pos`` / ``out_mat`` and the positions of the bodies ``roots`` into
    ``out_root`` (F, R, 3). ``qpos``, ``geom_xpos``, ``geom_xmat`` and ``xpos`` are the data's
    own arrays; ``q`` is (N, nq). (The copy into qpos is a loop: numpy's broadcasting assignment
    compiles its shape-error messages, seconds of the first compile.)"""
    nq = qpos.shape[0]
    if q.shape[1] != nq:
        raise ValueError("kinematics_frames: q must be (N, nq)")
    for f in range(rows.shape[0]):
        r = rows[f]
        for c in range(nq):
            qpos[c] = q[r, c]
        _call_mj(fn, m_addr, d_addr)
        for k in range(ids.shape[0]):
            g = ids[k]
            for c in range(3):
                out_pos[f, k, c] = geom_xpos[g, c]
            for c in range(9):
                out_mat[f, k, c] = geom_xmat[g, c]
        for r in range(roots.shape[0]):
            b = roots[r]
            for c in range(3):
                out_root[f, r, c] = xpos[b, c]


@njit(cache=True)
def min_pair_distance(p):
    """(N,) the smallest Euclidean distance between two of the n points of each row of p (N, n, k)."""
    N, n, k = p.shape
    out = np.empty(N)
    for r in range(N):
        best = np.inf
        for i in range(n):
            for j in range(i + 1, n):
                acc = 0.0
                for c in range(k):
                    dd = p[r, i, c] - p[r, j, c]
                    acc += dd * dd
                if acc < best:
                    best = acc
        out[r] = np.sqrt(best)
    return out
