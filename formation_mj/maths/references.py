"""Desired trajectories: the average q_L^d(t) and the formation q_E^d(t).

Every reference returns position, velocity and acceleration in closed form (computed torque
feeds the acceleration forward, so no finite differences).

Formation transitions use the third-order (jerk-limited) rest-to-rest profile that the seed's
Ref3 tool produces when only the jerk bound is active: jerk +J, -J, -J, +J on four equal
quarters of the transition, which gives a continuous, piecewise-linear acceleration and zero
velocity and acceleration at both ends. We use this closed form rather than ruckig: the
duration is prescribed (ruckig solves for time-optimal motion under given limits), the closed
form is exact to round-off, and it vectorises over all formation rows.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def derivative(c: np.ndarray) -> np.ndarray:
    """The coefficients (m, K-1) of d/dt sum_k c[d, k] t^k (``c`` (m, K), ascending powers), as
    numpy.polynomial.polynomial.polyder computes them: j c_j; a constant's derivative is c_0 0."""
    K = c.shape[1]
    if K <= 1:
        return c[:, :1] * 0.0
    return c[:, 1:] * np.arange(1, K, dtype=float)


def horner(c: np.ndarray, t: np.ndarray) -> np.ndarray:
    """sum_k c[d, k] t^k by Horner's rule, (len(t), m) for ``c`` (m, K) and ``t`` (N, 1): the
    operations of numpy.polynomial.polynomial.polyval (c_{K-1} + 0 t, then c_k + acc t)."""
    K = c.shape[1]
    acc = c[:, K - 1] + t * 0.0
    for k in range(K - 2, -1, -1):
        acc = c[:, k] + acc * t
    return acc


@dataclasses.dataclass(frozen=True)
class Polynomial:
    """q(t) = sum_k c[d, k] t^k per DOF d; ``coefficients`` (m, K), ascending powers (6.3)."""

    coefficients: np.ndarray

    def sample(self, times: np.ndarray):
        """(position, velocity, acceleration), each (len(times), m): Horner's rule on the
        coefficients and on their first and second derivatives, element by element (the
        values numpy.polynomial.polynomial.polyval gives with polyder's coefficients), so each
        time's value is the same whatever times it is sampled with, on any machine: only IEEE
        multiplications and additions (no pow, no BLAS)."""
        t = np.asarray(times, dtype=float)[:, None]
        return tuple(horner(c, t) for c in self.derivatives())

    def derivatives(self) -> tuple:
        """The (m, K) coefficients of q, qdot and qddot (polyder's: j c_j, applied twice)."""
        c = np.asarray(self.coefficients, dtype=float)
        if c.shape[1] == 0:  # (no terms: the zero polynomial)
            c = np.zeros((c.shape[0], 1))
        c1 = derivative(c)
        return c, c1, derivative(c1)

    def __call__(self, t: float):
        p, v, a = self.sample(np.array([t]))
        return p[0], v[0], a[0]


@dataclasses.dataclass(frozen=True)
class Sinusoids:
    """q_d(t) = offset_d + sum_k a[d,k] sin(w[d,k] t + p[d,k]); arrays (m, K), w in rad/s."""

    offset: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    def sample(self, times: np.ndarray):
        """(position, velocity, acceleration), each (len(times), m)."""
        a, w, p = (np.asarray(x, dtype=float) for x in (self.amplitude, self.omega, self.phase))
        arg = w * np.asarray(times, dtype=float)[:, None, None] + p
        s, c = np.sin(arg), np.cos(arg)
        return (np.asarray(self.offset, dtype=float) + (a * s).sum(axis=2),
                (a * w * c).sum(axis=2), -(a * w * w * s).sum(axis=2))

    def __call__(self, t: float):
        p, v, a = self.sample(np.array([t]))
        return p[0], v[0], a[0]


#: The unit profile's jerk and quarter, and its position, velocity and acceleration at the
#: first quarter's end (Python floats: the compiled table fill uses the same constants).
REF3_J, REF3_Q = 32.0, 0.25
REF3_PQ, REF3_VQ, REF3_AQ = REF3_J * REF3_Q ** 3 / 6.0, REF3_J * REF3_Q ** 2 / 2.0, REF3_J * REF3_Q


def ref3_profile(tau: np.ndarray | float):
    """The unit rest-to-rest third-order profile on tau in [0, 1].

    Returns (p, dp/dtau, d2p/dtau2) with p(0) = 0, p(1) = 1 and zero first and second
    derivatives at both ends; the third derivative is +-32 (jerk J = D / (2 (T/4)^3)).
    Each element is computed by its own quarter's formula only, with multiplications and
    additions alone (powers as products: no pow, whose last bit depends on the machine's
    vector library), so the compiled table fill repeats it bit for bit.
    """
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    j, q = REF3_J, REF3_Q
    x = np.where(tau <= 0.5, tau, 1.0 - tau)  # use the odd symmetry about tau = 1/2
    first = x <= q
    p_half, v_half, a_half = np.empty_like(x), np.empty_like(x), np.empty_like(x)
    xf = x[first]
    x2 = xf * xf
    p_half[first] = j * (x2 * xf) / 6.0
    v_half[first] = j * x2 / 2.0
    a_half[first] = j * xf
    rest = ~first
    y = x[rest] - q
    y2 = y * y
    p_half[rest] = REF3_PQ + REF3_VQ * y + REF3_AQ * y2 / 2.0 - j * (y2 * y) / 6.0
    v_half[rest] = REF3_VQ + REF3_AQ * y - j * y2 / 2.0
    a_half[rest] = REF3_AQ - j * y
    upper = tau > 0.5
    p = np.where(upper, 1.0 - p_half, p_half)
    v = v_half
    a = np.where(upper, -a_half, a_half)
    return p, v, a


@dataclasses.dataclass(frozen=True)
class Transition:
    """Move the formation to ``to`` ((n-1, m)) between ``start`` and ``end`` (s)."""

    start: float
    end: float
    to: np.ndarray


@dataclasses.dataclass(frozen=True)
class Formation:
    """q_E^d(t): ``initial`` ((n-1, m)) held until the first transition, then transitions."""

    initial: np.ndarray
    transitions: tuple[Transition, ...] = ()

    def sample(self, times: np.ndarray, out=None):
        """(position, velocity, acceleration), each (len(times), n-1, m); written into the
        three arrays of ``out`` when given."""
        t = np.asarray(times, dtype=float)
        prev = np.asarray(self.initial, dtype=float)
        if out is None:
            out = tuple(np.empty((len(t),) + prev.shape) for _ in range(3))
        ordered = t.ndim == 1 and bool((t[1:] >= t[:-1]).all())  # (a table's times; False with a NaN)
        if ordered and all(a.end <= b.start for a, b in zip(self.transitions, self.transitions[1:])):
            return self._sample_spans(t, prev, out)
        pos, vel, acc = out
        pos[...] = prev
        vel[...] = 0.0
        acc[...] = 0.0
        for tr in self.transitions:  # later ones overwrite later times
            to = np.asarray(tr.to, dtype=float)
            during, after = (t > tr.start) & (t < tr.end), t >= tr.end
            if t[during].size:
                self._moving(t[during], tr, prev, to, out, during)
            pos[after] = to
            prev = to
        return out

    def _sample_spans(self, t: np.ndarray, prev: np.ndarray, out):
        """:meth:`sample` at non-decreasing times, for transitions in order: each time is
        written once, in the hold before a transition, during it (found by bisection), or in
        the hold after the last one (the values the overwriting loop gives, with less work)."""
        pos, vel, acc = out
        h = 0  # where the current hold starts
        for tr in self.transitions:
            to = np.asarray(tr.to, dtype=float)
            i0 = int(np.searchsorted(t, tr.start, side="right"))
            i1 = max(i0, int(np.searchsorted(t, tr.end, side="left")))
            pos[h:i0], vel[h:i0], acc[h:i0] = prev, 0.0, 0.0
            if i1 > i0:
                self._moving(t[i0:i1], tr, prev, to, out, slice(i0, i1))
            prev, h = to, i1
        pos[h:], vel[h:], acc[h:] = prev, 0.0, 0.0
        return out

    @staticmethod
    def _moving(t: np.ndarray, tr: Transition, prev: np.ndarray, to: np.ndarray, out, where) -> None:
        """The transition ``tr`` from ``prev`` to ``to`` at times ``t`` (inside it), into ``out[where]``."""
        T = tr.end - tr.start
        T2 = T * T  # (a product, not T ** 2: pow's last bit is the library's)
        p, v, a = ref3_profile((t - tr.start) / T)
        # (rows x DOFs, times) products: long inner loops; then one transposing copy each
        delta = (to - prev).reshape(-1, 1)
        shape = (len(t),) + prev.shape
        out[0][where] = (prev.reshape(-1, 1) + delta * p).T.reshape(shape)
        out[1][where] = (delta * (v / T)).T.reshape(shape)
        out[2][where] = (delta * (a / T2)).T.reshape(shape)

    def arrays(self) -> tuple:
        """The formation as arrays, for the compiled table fill: initial (r, m), the
        transitions' starts, ends, durations T and T * T (k,), and their targets (k, r, m)."""
        initial = np.asarray(self.initial, dtype=float)
        k = len(self.transitions)
        starts, ends, T, T2 = (np.empty(k) for _ in range(4))
        tos = np.empty((k,) + initial.shape)
        for i, tr in enumerate(self.transitions):
            starts[i], ends[i] = tr.start, tr.end
            T[i] = tr.end - tr.start
            T2[i] = T[i] * T[i]
            tos[i] = np.asarray(tr.to, dtype=float)
        return initial, starts, ends, T, T2, tos

    def __call__(self, t: float):
        p, v, a = self.sample(np.array([t]))
        return p[0], v[0], a[0]


@dataclasses.dataclass(frozen=True)
class Reference:
    """q_a^d(t) = (q_L^d(t), q_E^d(t)) as (n, m) arrays: position, velocity, acceleration."""

    average: object
    formation: Formation

    def sample(self, times: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """q_a^d at many times: (len(times), 3, n, m)."""
        pL, vL, aL = self.average.sample(times)
        if out is None:
            initial = np.asarray(self.formation.initial)
            out = np.empty((len(pL), 3, initial.shape[0] + 1, initial.shape[1]))
        out[:, 0, 0], out[:, 1, 0], out[:, 2, 0] = pL, vL, aL
        self.formation.sample(times, out=(out[:, 0, 1:], out[:, 1, 1:], out[:, 2, 1:]))
        return out

    def __call__(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """q_a^d at one time: (3, n, m)."""
        res = self.sample(np.array([t]))[0]
        if out is not None:
            out[...] = res
            return out
        return res
