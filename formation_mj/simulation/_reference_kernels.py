"""Compiled fills of a reference table: q_a^d (N, 3, n, m) at a chunk's times, for the
references whose definition is multiplications and additions alone, element by element: a
polynomial average (:class:`formation_mj.maths.references.Polynomial`, Horner's rule) and the
formation (:class:`formation_mj.maths.references.Formation`, the third-order profile).

Each kernel does, for each time, the operations the numpy definition in
:mod:`formation_mj.maths.references` does for that element, in the same order (numba compiles
without fast-math, so no operation is fused or reordered): the table equals
``reference.sample(times)`` bit for bit (tests/test_reference_kernels.py), without numpy's
per-call and per-array costs, which were most of a small group's sampling time.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..maths.references import REF3_AQ, REF3_J, REF3_PQ, REF3_Q, REF3_VQ, Formation, Polynomial, Reference


@njit(cache=True, inline="always")
def _horner(c, a, t):
    K = c.shape[1]
    acc = c[a, K - 1] + t * 0.0
    for k in range(K - 2, -1, -1):
        acc = c[a, k] + acc * t
    return acc


@njit(cache=True, inline="always", error_model="numpy")
def _profile(tau):
    """:func:`formation_mj.maths.references.ref3_profile` at one tau: (p, v, a)."""
    if tau < 0.0:
        tau = 0.0
    elif tau > 1.0:
        tau = 1.0
    x = tau if tau <= 0.5 else 1.0 - tau
    if x <= REF3_Q:
        x2 = x * x
        p = REF3_J * (x2 * x) / 6.0
        v = REF3_J * x2 / 2.0
        a = REF3_J * x
    else:
        y = x - REF3_Q
        y2 = y * y
        p = REF3_PQ + REF3_VQ * y + REF3_AQ * y2 / 2.0 - REF3_J * (y2 * y) / 6.0
        v = REF3_VQ + REF3_AQ * y - REF3_J * y2 / 2.0
        a = REF3_AQ - REF3_J * y
    if tau > 0.5:
        return 1.0 - p, v, -a
    return p, v, a


@njit(cache=True, error_model="numpy")  # (x / 0 is inf as in numpy: no exception branch)
def fill(poly, c0, c1, c2, initial, starts, ends, T, T2, tos, times, R):
    """The table R (N, 3, n, m) at times (N,), a time (a row of R) at a time, in one pass:

    - with ``poly``, R[k, 0:3, 0, :] = the average, the polynomial with coefficients c0, and
      its velocity and acceleration (c1, c2: (m, K) each, :meth:`Polynomial.derivatives`);
      else that row is left as it is (the caller filled it);
    - R[k, 0:3, 1:, :] = q_E^d, its velocity and acceleration, for the formation ``initial``
      (r, m) and its transitions (starts, ends, T, T2 (k,), tos (k, r, m):
      :meth:`Formation.arrays`): each time takes the value of the last transition it is in
      or after (the overwriting definition of :meth:`Formation.sample`), else the initial one.
    """
    r, m = initial.shape
    for k in range(times.shape[0]):
        t = times[k]
        if poly:
            for a in range(m):
                R[k, 0, 0, a] = _horner(c0, a, t)
                R[k, 1, 0, a] = _horner(c1, a, t)
                R[k, 2, 0, a] = _horner(c2, a, t)
        sel, moving = -1, False
        for i in range(starts.shape[0]):
            if t > starts[i] and t < ends[i]:
                sel, moving = i, True
            elif t >= ends[i]:
                sel, moving = i, False
        if not moving:  # (indices, not array views: a view costs reference counting)
            for j in range(r):
                for a in range(m):
                    R[k, 0, 1 + j, a] = initial[j, a] if sel < 0 else tos[sel, j, a]
                    R[k, 1, 1 + j, a] = 0.0
                    R[k, 2, 1 + j, a] = 0.0
            continue
        p, v, a_ = _profile((t - starts[sel]) / T[sel])
        vs, as_ = v / T[sel], a_ / T2[sel]
        for j in range(r):
            for a in range(m):
                prev = initial[j, a] if sel == 0 else tos[sel - 1, j, a]
                delta = tos[sel, j, a] - prev
                R[k, 0, 1 + j, a] = prev + delta * p
                R[k, 1, 1 + j, a] = delta * vs
                R[k, 2, 1 + j, a] = delta * as_


class TableFill:
    """``fill(times, R)``: ``reference.sample(times, out=R)``, with the compiled kernels for
    the parts they cover (a :class:`Polynomial` average, the :class:`Formation`) and numpy's
    :meth:`sample` for any other average. :meth:`of` gives None for a reference that is not a
    :class:`Reference`, or for a large group (:data:`LARGE`): then the table calls its ``sample``."""

    def __init__(self, reference: Reference):
        self.reference = reference
        avg = reference.average
        self.poly = isinstance(avg, Polynomial)
        none = np.zeros((1, 1))
        self.args = (self.poly,) + (avg.derivatives() if self.poly else (none, none, none)) + \
            reference.formation.arrays()

    #: Formation values per time (rows x DOFs) from which numpy's vectorised sample, a few
    #: calls over long rows, is the faster: measured 0.18 ms against the kernel's 0.33 ms for a
    #: chunk of 1000 point masses (32 steps), while the kernel takes a quarter of numpy's time
    #: for the seed's 4 (4096 steps).
    LARGE = 256

    @classmethod
    def of(cls, reference) -> "TableFill | None":
        if isinstance(reference, Reference) and isinstance(reference.formation, Formation) and \
                np.asarray(reference.formation.initial).size < cls.LARGE:
            return cls(reference)
        return None

    def __call__(self, times: np.ndarray, R: np.ndarray) -> np.ndarray:
        if not self.poly:
            pL, vL, aL = self.reference.average.sample(times)
            R[:, 0, 0], R[:, 1, 0], R[:, 2, 0] = pL, vL, aL
        fill(*self.args, times, R)
        return R


def warm_up() -> None:
    """Compiles (or loads from numba's cache) :func:`fill` for the argument types a run's
    table passes, so that the first run is not charged with it."""
    z1, z2 = np.zeros(1), np.zeros((1, 1))
    fill(True, z2, z2, z2, z2, z1, z1, z1, z1, np.zeros((1, 1, 1)), z1, np.zeros((1, 3, 2, 1)))
