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


@dataclasses.dataclass(frozen=True)
class Polynomial:
    """q(t) = sum_k c[d, k] t^k per DOF d; ``coefficients`` (m, K), ascending powers (6.3)."""

    coefficients: np.ndarray

    def __call__(self, t: float):
        c = np.asarray(self.coefficients, dtype=float)
        K = c.shape[1]
        powers = np.array([t ** k for k in range(K)])
        dpow = np.array([k * t ** (k - 1) if k >= 1 else 0.0 for k in range(K)])
        ddpow = np.array([k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0 for k in range(K)])
        return c @ powers, c @ dpow, c @ ddpow


@dataclasses.dataclass(frozen=True)
class Sinusoids:
    """q_d(t) = offset_d + sum_k a[d,k] sin(w[d,k] t + p[d,k]); arrays (m, K), w in rad/s."""

    offset: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray

    def __call__(self, t: float):
        a, w, p = (np.asarray(x, dtype=float) for x in (self.amplitude, self.omega, self.phase))
        arg = w * t + p
        s, c = np.sin(arg), np.cos(arg)
        return (np.asarray(self.offset, dtype=float) + (a * s).sum(axis=1),
                (a * w * c).sum(axis=1), -(a * w * w * s).sum(axis=1))


def ref3_profile(tau: np.ndarray | float):
    """The unit rest-to-rest third-order profile on tau in [0, 1].

    Returns (p, dp/dtau, d2p/dtau2) with p(0) = 0, p(1) = 1 and zero first and second
    derivatives at both ends; the third derivative is +-32 (jerk J = D / (2 (T/4)^3)).
    """
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    j = 32.0
    x = np.where(tau <= 0.5, tau, 1.0 - tau)  # use the odd symmetry about tau = 1/2
    q = 0.25
    first = x <= q
    y = x - q
    p_half = np.where(first, j * x ** 3 / 6.0, j * q ** 3 / 6.0 + j * q ** 2 / 2.0 * y + j * q * y ** 2 / 2.0 - j * y ** 3 / 6.0)
    v_half = np.where(first, j * x ** 2 / 2.0, j * q ** 2 / 2.0 + j * q * y - j * y ** 2 / 2.0)
    a_half = np.where(first, j * x, j * q - j * y)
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

    def __call__(self, t: float):
        pos = np.array(self.initial, dtype=float)
        vel = np.zeros_like(pos)
        acc = np.zeros_like(pos)
        for tr in self.transitions:
            if t <= tr.start:
                break
            to = np.asarray(tr.to, dtype=float)
            T = tr.end - tr.start
            p, v, a = ref3_profile((t - tr.start) / T)
            delta = to - pos
            if t >= tr.end:
                pos = to.copy()
                continue
            pos = pos + p * delta
            vel = v / T * delta
            acc = a / T ** 2 * delta
            break
        return pos, vel, acc


@dataclasses.dataclass(frozen=True)
class Reference:
    """q_a^d(t) = (q_L^d(t), q_E^d(t)) as (n, m) arrays: position, velocity, acceleration."""

    average: object
    formation: Formation

    def __call__(self, t: float, out: np.ndarray | None = None):
        pL, vL, aL = self.average(t)
        pE, vE, aE = self.formation(t)
        if out is None:
            out = np.empty((3, pE.shape[0] + 1, pE.shape[1]))
        out[0, 0], out[1, 0], out[2, 0] = pL, vL, aL
        out[0, 1:], out[1, 1:], out[2, 1:] = pE, vE, aE
        return out
