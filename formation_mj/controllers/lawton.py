"""Decentralised formation keeping of Lawton et al.: (2.1)-(2.8), on wheeled (unicycle) robots.

The robot (2.1) is x' = v cos(theta), y' = v sin(theta), theta' = omega, v' = F/m,
omega' = tau/J. Its hand point, a distance L ahead of the wheel axle's centre,

    r = (x_h, y_h) = (x + L cos(theta), y + L sin(theta))                                   (2.2)

obeys r'' = R(theta) (F/m - L omega^2, tau L/J + v omega)                                  (2.3)

so the input-output linearisation

    (F/m, tau L/J) = (L omega^2, -v omega) + R(-theta) u                                    (2.4)

makes every hand point a double integrator r_i'' = u_i (2.5), and (2.8)

    u_i = -k_F (r~_i - r~_{i+1}) - k_F (r~_i - r~_{i-1}) - k_G r~_i - d_F r_i'

with r~_i = r_i - r_i^d, r_i^d = goal + goal_offsets_i, neighbours i +- 1 on a ring (indices
mod n), drives E = k_F E_F + k_G E_G of (2.6)-(2.7) to zero. The logged V is
1/2 E + 1/2 sum |r_i'|^2 (the Lyapunov function of the closed loop (2.5)+(2.8)).

Realisation on the MuJoCo robot (``assets/diff_drive.xml``: q = (x, y, z, yaw, left, right),
wheel radius ``wheel_radius`` = r_w, axle half-width ``half_track`` = b, left wheel at +y).
(2.4) gives the wanted (v', omega') = (F/m, tau/J); the chassis' measured v = x' cos + y' sin
and omega = yaw'. The wheel torques are found from the estimate model's full 6-DOF dynamics
M q'' + h = B tau_w restricted to rolling without slipping, q' = G(q) nu with nu = (v, omega),

    G = [[cos, 0], [sin, 0], [0, 0], [0, 1], [1/r_w, -b/r_w], [1/r_w, b/r_w]],

projected on G (G^T eliminates the contact forces of a non-slipping wheel and the floor's
normal force on z):

    G^T B tau_w = G^T M G nu' + G^T (M G' nu + h),   G' nu = v omega (-sin, cos, 0, 0, 0, 0),
    G^T B tau_w = ((tau_l + tau_r) / r_w, b (tau_r - tau_l) / r_w) =: (F, tau)

so F and tau of (2.4) are the generalised force and torque of the reduced (v, omega) system
with m, J its effective inertia (robot mass plus wheel inertia 2 I_w / r_w^2, etc.), and
tau_r = r_w/2 (F + tau/b), tau_l = r_w/2 (F - tau/b). Nothing else acts on the robot: the
no-slip constraint is the wheel-floor friction of the physics, not an idealisation, and the
hand point follows (2.5) only as closely as the tyres grip (the tests measure it).

Recorded arrays: the decomposed qa, e, ... are computed from the full q (the [average] and
[formation] tables are not used by this law); the meaningful errors are the hand-point ones,
:func:`hand_errors`. The law needs the floor (``sim.floor = true``, ``sim.contacts = true``) and
gravity (checked).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .base import GroupModel, Output, State
from ._common import check_oscillator

NAME = "lawton"
REFERENCE = False  # follows no [average]/[formation] trajectory: the run reports no errors against it
UNDERACTUATED = True  # the robot has 6 DOFs and 2 wheel motors: see formation_mj.model.agents
KEYS = ("kind", "goal", "goal_offsets", "k_F", "k_G", "d_F", "hand_distance", "wheel_radius", "half_track")
DOFS = ("x", "y", "z", "yaw", "left", "right")
LEFT, RIGHT = 4, 5


@dataclasses.dataclass(frozen=True)
class Params:
    goals: np.ndarray  # (n, 2) r_i^d, hand-point goals
    k_F: float
    k_G: float
    d_F: float
    L: float
    r_w: float
    b: float


def parse_params(table: dict, n: int, m: int, check, ctx=None) -> Params:
    names = tuple(ctx.joint_names) if ctx is not None else ()
    if m != 6 or (names and names != DOFS):
        check.fail("kind", f"{NAME} drives a differential-drive robot with joints {', '.join(DOFS)} "
                           f"(assets/diff_drive.xml); this agent has {m} DOFs {list(names)}")
    extra = ctx.extra if ctx is not None else {}
    if not (extra.get("floor", True) and extra.get("contacts", True)):
        check.fail("kind", f"{NAME} drives wheeled robots on the floor: set sim.floor = true and sim.contacts = true")
    if extra.get("gravity", (0, 0, -9.81))[2] >= 0:
        check.fail("kind", f"{NAME}: the wheels grip only under gravity (sim.gravity z must be negative)")
    goal = check.array(table, "goal", (2,), required=True, what="the formation's centre, world x and y")
    offsets = check.array(table, "goal_offsets", (n, 2), default=np.zeros((n, 2)), what="count rows x 2 (x, y)")
    k_F = check.number(table, "k_F", default=0.0, nonneg=True)
    k_G = check.positive(table, "k_G", required=True)
    d_F = check.positive(table, "d_F", required=True)
    L = check.positive(table, "hand_distance", default=0.3)
    r_w = check.positive(table, "wheel_radius", default=0.1)
    b = check.positive(table, "half_track", default=0.2)
    check_oscillator(check, "d_F", ctx, k_G + 4.0 * k_F, d_F, "the hand points' closed loop (2.5)+(2.8)")
    return Params(goals=goal[None, :] + offsets, k_F=k_F, k_G=k_G, d_F=d_F, L=L, r_w=r_w, b=b)


def hand_points(q: np.ndarray, L: float) -> np.ndarray:
    """(..., 2) hand points (2.2) from joint positions (..., 6)."""
    th = q[..., 3]
    return np.stack([q[..., 0] + L * np.cos(th), q[..., 1] + L * np.sin(th)], axis=-1)


def hand_velocities(q: np.ndarray, qdot: np.ndarray, L: float) -> np.ndarray:
    """(..., 2) hand-point velocities from the chassis' measured velocities."""
    th, w = q[..., 3], qdot[..., 3]
    return np.stack([qdot[..., 0] - L * w * np.sin(th), qdot[..., 1] + L * w * np.cos(th)], axis=-1)


def hand_errors(q: np.ndarray, params: Params) -> np.ndarray:
    """(..., n, 2) r~_i = r_i - r_i^d."""
    return hand_points(q, params.L) - params.goals


def hand_inputs(q: np.ndarray, qdot: np.ndarray, params: Params):
    """u (n, 2) of (2.8) and V, from the chassis states (n, 6)."""
    e = hand_errors(q, params)
    rdot = hand_velocities(q, qdot, params.L)
    nxt, prv = np.roll(e, -1, axis=0), np.roll(e, 1, axis=0)
    u = -params.k_F * (e - nxt) - params.k_F * (e - prv) - params.k_G * e - params.d_F * rdot
    E = params.k_F * float(np.sum((e - nxt) ** 2)) + params.k_G * float(np.sum(e ** 2))
    return u, 0.5 * E + 0.5 * float(np.sum(rdot ** 2))


def wheel_torques(q: np.ndarray, qdot: np.ndarray, u: np.ndarray, M: np.ndarray, h: np.ndarray, params: Params):
    """Joint forces T (n, 6), non-zero on the wheels only, that realise (2.4) for u (n, 2)."""
    n = q.shape[0]
    th = q[:, 3]
    c, s = np.cos(th), np.sin(th)
    v = c * qdot[:, 0] + s * qdot[:, 1]
    w = qdot[:, 3]
    L = params.L
    ub = np.stack([c * u[:, 0] + s * u[:, 1], -s * u[:, 0] + c * u[:, 1]], axis=1)  # R(-theta) u
    acc = np.stack([L * w ** 2 + ub[:, 0], (-v * w + ub[:, 1]) / L], axis=1)  # (v', omega') of (2.4)
    G = np.zeros((n, 6, 2))
    G[:, 0, 0], G[:, 1, 0] = c, s
    G[:, LEFT, 0] = G[:, RIGHT, 0] = 1.0 / params.r_w
    G[:, 3, 1] = 1.0
    G[:, LEFT, 1], G[:, RIGHT, 1] = -params.b / params.r_w, params.b / params.r_w
    Gdnu = np.zeros((n, 6))
    Gdnu[:, 0], Gdnu[:, 1] = -s * v * w, c * v * w
    rhs = np.einsum("iab,ib->ia", M, np.einsum("iab,ib->ia", G, acc) + Gdnu) + h
    Ft = np.einsum("iab,ia->ib", G, rhs)  # (F, tau)
    T = np.zeros((n, 6))
    T[:, RIGHT] = 0.5 * params.r_w * (Ft[:, 0] + Ft[:, 1] / params.b)
    T[:, LEFT] = 0.5 * params.r_w * (Ft[:, 0] - Ft[:, 1] / params.b)
    return T


def own_error(result, params: Params):
    """The error this law drives to zero: the hand points' r~_i = r_i - r_i^d, (N, 2 n)."""
    e = hand_errors(result.q, params)
    return "hand point r_i - r_i^d", e.reshape(len(e), -1)


def extra_metrics(result, params: Params) -> dict:
    """The hand-point figures for the run's metrics (m): max_i |r~_i| and max_i |r~_i - r~_{i+1}|
    at the end and their maxima over the run."""
    e = hand_errors(result.q, params)
    err = np.linalg.norm(e, axis=-1).max(axis=1)
    form = np.linalg.norm(e - np.roll(e, -1, axis=1), axis=-1).max(axis=1)
    return {"hand_error_final": float(err[-1]), "hand_error_max": float(err.max()),
            "hand_formation_error_final": float(form[-1]), "hand_formation_error_max": float(form.max())}


def compute(t: float, x: State, ref: np.ndarray, model: GroupModel, params: Params) -> Output:
    """(2.8) on the hand points, realised by (2.4) through the wheel torques. Arrays (n, 6)."""
    u, V = hand_inputs(x.q, x.qdot, params)
    T = wheel_torques(x.q, x.qdot, u, model.decomposition.M, model.h, params)
    return Output(Ta=None, V=V, T=T)
