"""Formation reference point (FRP) manoeuvring of a fleet of vessels, after Skjetne, Moi & Fossen
(report [20], section 2.3): a backstepping design in the manoeuvring framework of Skjetne,
Fossen & Kokotovic.

The two schemes of the report:

* the FRP moves along a desired path p(s) (arc length s) with a specified speed u_d: it is a
  virtual point whose path variable s is the law's own state (``STATES = 1``), with the
  speed assignment s' = u_d plus the gradient update of the manoeuvring design,

      s' = u_d - mu V^s,   V^s = sum_i dV_1i/ds = -sum_i z_1i . eta_i^s(s)            (update)

  (mu = 0: the FRP runs on the clock, s = s0 + u_d t; mu > 0: it slows down when the vessels
  lag behind their slots, and speeds up when they are ahead);
* each vessel i converges to its slot relative to the FRP: eta_i^d(s) = (p(s) + R(psi_0(s)) l_i,
  psi_0(s)), l_i its body-frame offset (x forward, y to port) and psi_0 the path's heading.

No vessel knows another's position: vessel i's law uses its own state, s and s' (broadcast by
the FRP); the FRP receives one number per vessel, z_1i . eta_i^s.

Backstepping for each vessel, in the joint (earth-fixed) coordinates eta = q = (x, y, psi) of
``assets/vessel_3dof.xml``, M eta'' + h(eta, eta') = tau, h = C eta' + D(eta') eta' from the
estimate model (MuJoCo's bias minus passive forces: joint damping and fluid drag):

    z_1 = eta - eta^d(s)                    (psi component wrapped to (-pi, pi])
    alpha = -K_1 z_1 + eta^s u_d             (virtual control for eta')
    z_2 = eta' - alpha
    tau = M alpha' + h - z_1 - K_2 z_2,     alpha' = -K_1 (eta' - eta^s s') + eta^ss s' u_d

Then z_1' = -K_1 z_1 + z_2 - eta^s (s' - u_d), M z_2' = -z_1 - K_2 z_2 (exact model, constant
M), and V = sum_i 1/2 |z_1i|^2 + 1/2 z_2i^T M z_2i has

    V' = -sum_i (z_1i^T K_1 z_1i + z_2i^T K_2 z_2i) - mu (V^s)^2 <= 0,

the logged V. Skjetne et al. write z_1 in the body frame, R(psi)^T (eta - eta^d); with an
isotropic inertia (the vessel file's M is diag(m + a, m + a, I + a_psi)) the earth-fixed form
is the same design (|R^T z| = |z|).

Paths (arc-length parametrised, constant curvature kappa): ``line`` from ``start`` with
``heading``; ``circle`` about ``center`` of ``radius``, starting at polar angle
``start_angle``, ``direction`` "ccw" or "cw". eta^s = (t + kappa S R l, kappa),
eta^ss = (kappa S t - kappa^2 R l, 0), S the rotation by +90 degrees.

Metrics (:func:`extra_metrics`): the slot errors |p_i - p_i^d(s)| and heading errors, the
FRP's speed along the path s' against u_d, the formation's realised reference point
(mean_i p_i - R(psi_0) l_i) against the path, and the FRP's lag behind the clock.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .base import GroupModel, Output, State

NAME = "formation_reference_point"
REFERENCE = False  # follows no [average]/[formation] trajectory: the run reports no errors against it
STATES = 1  # s, the FRP's path variable (arc length, m)
KEYS = ("kind", "path", "start", "heading", "center", "radius", "start_angle", "direction", "speed", "slots",
        "k1", "k2", "mu", "s0")
PATHS = ("line", "circle")
DOFS = ("x", "y", "psi")
_LINE_KEYS = ("start", "heading")
_CIRCLE_KEYS = ("center", "radius", "start_angle", "direction")


@dataclasses.dataclass(frozen=True)
class Params:
    """path 'line' (origin = start, angle = heading) or 'circle' (origin = center, angle =
    start_angle, radius, sigma = +1 ccw / -1 cw); slots (n, 2); k1, k2 (3,) per DOF."""

    path: str
    origin: np.ndarray
    angle: float
    radius: float
    sigma: float
    speed: float
    slots: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    mu: float
    s0: float


def parse_params(table: dict, n: int, m: int, check, ctx=None) -> Params:
    names = tuple(ctx.joint_names) if ctx is not None else ()
    if m != 3 or (names and names != DOFS):
        check.fail("kind", f"{NAME} drives 3-DOF surface vessels with joints {', '.join(DOFS)} "
                           f"(assets/vessel_3dof.xml); this agent has {m} DOFs {list(names)}")
    path = check.choice(table, "path", PATHS, required=True)
    other = _CIRCLE_KEYS if path == "line" else _LINE_KEYS
    for k in other:
        if k in table:
            check.fail(k, f"only applies to path = \"{'circle' if path == 'line' else 'line'}\"")
    if path == "line":
        origin = check.array(table, "start", (2,), default=np.zeros(2), what="world x, y of the path's start")
        angle = check.number(table, "heading", default=0.0)
        radius, sigma = np.inf, 1.0
    else:
        origin = check.array(table, "center", (2,), required=True, what="world x, y of the circle's centre")
        radius = check.positive(table, "radius", required=True)
        angle = check.number(table, "start_angle", default=0.0)
        sigma = 1.0 if check.choice(table, "direction", ("ccw", "cw"), default="ccw") == "ccw" else -1.0
    speed = check.positive(table, "speed", required=True)
    slots = check.array(table, "slots", (n, 2), required=True,
                        what="count rows x 2: each vessel's offset from the FRP, forward and to port (m)")
    k1 = _per_dof(check, table, "k1")
    k2 = _per_dof(check, table, "k2")
    mu = check.number(table, "mu", default=0.0, nonneg=True)
    s0 = check.number(table, "s0", default=0.0)
    return Params(path=path, origin=np.asarray(origin, dtype=float), angle=float(angle), radius=float(radius),
                  sigma=sigma, speed=speed, slots=slots, k1=k1, k2=k2, mu=mu, s0=s0)


def _per_dof(check, table, name) -> np.ndarray:
    v = check.gain(table, name, 1, 3, required=True)
    return np.broadcast_to(np.asarray(v, dtype=float), (3,)).copy()


def initial_states(params: Params, q0: np.ndarray) -> np.ndarray:
    """(1,) s(0) = s0."""
    return np.array([params.s0])


# ----------------------------------------------------------------------------- path geometry
def path_frame(params: Params, s):
    """p (..., 2), heading psi_0 (...), tangent t (..., 2) and curvature kappa (scalar) at s (...)."""
    s = np.asarray(s, dtype=float)
    if params.path == "line":
        t = np.array([np.cos(params.angle), np.sin(params.angle)])
        p = params.origin + s[..., None] * t
        return p, np.full(s.shape, params.angle), np.broadcast_to(t, p.shape), 0.0
    phi = params.angle + params.sigma * s / params.radius
    p = params.origin + params.radius * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    t = params.sigma * np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    return p, phi + params.sigma * np.pi / 2, t, params.sigma / params.radius


def _rot(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def slot_targets(params: Params, s: float):
    """eta^d, eta^s, eta^ss: (n, 3) each, the slots and their first and second s-derivatives."""
    if params.path == "line":
        psi0, kappa = params.angle, 0.0
        t = np.array([math.cos(psi0), math.sin(psi0)])
        p = params.origin + s * t
    else:
        phi = params.angle + params.sigma * s / params.radius
        c, si = math.cos(phi), math.sin(phi)
        p = params.origin + params.radius * np.array([c, si])
        t = params.sigma * np.array([-si, c])
        psi0, kappa = phi + params.sigma * math.pi / 2, params.sigma / params.radius
    c, si = math.cos(psi0), math.sin(psi0)
    lx, ly = params.slots[:, 0], params.slots[:, 1]
    Rl = np.empty((lx.size, 2))
    Rl[:, 0] = c * lx - si * ly  # R(psi_0) l_i
    Rl[:, 1] = si * lx + c * ly
    eta = np.empty((lx.size, 3))
    eta[:, :2] = p + Rl
    eta[:, 2] = psi0
    eta_s = np.empty_like(eta)
    eta_s[:, 0] = t[0] - kappa * Rl[:, 1]  # t + kappa S R l
    eta_s[:, 1] = t[1] + kappa * Rl[:, 0]
    eta_s[:, 2] = kappa
    eta_ss = np.zeros_like(eta)
    if kappa:
        eta_ss[:, 0] = -kappa * t[1] - kappa ** 2 * Rl[:, 0]  # kappa S t - kappa^2 R l
        eta_ss[:, 1] = kappa * t[0] - kappa ** 2 * Rl[:, 1]
    return eta, eta_s, eta_ss


def wrap(a):
    """Angles to (-pi, pi]."""
    return -np.remainder(np.pi - np.asarray(a), 2 * np.pi) + np.pi


def slot_errors(q: np.ndarray, s: float, params: Params):
    """z_1 (n, 3) = eta - eta^d(s) (heading wrapped), and eta^s, eta^ss."""
    eta, eta_s, eta_ss = slot_targets(params, s)
    z1 = q - eta
    z1[:, 2] = wrap(z1[:, 2])
    return z1, eta_s, eta_ss


def frp_speed(q: np.ndarray, s: float, params: Params) -> float:
    """s' = u_d - mu V^s with V^s = -sum_i z_1i . eta_i^s (the update law); q (n, 3)."""
    z1, eta_s, _ = slot_errors(q, s, params)
    return params.speed + params.mu * float(np.sum(z1 * eta_s))


def law(q, qdot, s, M, h, params: Params):
    """(tau (n, 3), s', V) of the backstepping design; M (n, 3, 3), h (n, 3) the model terms."""
    z1, eta_s, eta_ss = slot_errors(q, s, params)
    sdot = params.speed + params.mu * float(np.sum(z1 * eta_s))
    alpha = -params.k1 * z1 + eta_s * params.speed
    z2 = qdot - alpha
    alpha_dot = -params.k1 * (qdot - eta_s * sdot) + eta_ss * (sdot * params.speed)
    Mz = np.matmul(M, np.stack([alpha_dot, z2], axis=-1))  # (n, 3, 2): M alpha', M z_2
    tau = Mz[..., 0] + h - z1 - params.k2 * z2
    V = 0.5 * float(np.sum(z1 * z1)) + 0.5 * float(np.sum(z2 * Mz[..., 1]))
    return tau, sdot, V


def compute(t: float, x: State, ref: np.ndarray, model: GroupModel, params: Params) -> Output:
    """The FRP manoeuvring law; see the module docstring. Arrays (n, 3); x.z = (s,)."""
    tau, sdot, V = law(x.q, x.qdot, float(x.z[0]), model.decomposition.M, model.h, params)
    if model.F_hat is not None:
        tau = tau - model.F_hat
    return Output(Ta=None, V=V, T=tau, zdot=np.array([sdot]))


# ----------------------------------------------------------------------------- metrics
def run_errors(result, params: Params) -> dict:
    """Per recorded row: slot position errors (N, n), heading errors (N, n), s (N,), s' (N,),
    the realised FRP's distance from the path (N,) and the FRP's lag behind the clock (N,)."""
    s = result.z[:, 0]
    pos = np.empty(result.q.shape[:2])
    head = np.empty_like(pos)
    sdot = np.empty(len(s))
    for k in range(len(s)):
        z1, _, _ = slot_errors(result.q[k], s[k], params)
        pos[k] = np.linalg.norm(z1[:, :2], axis=1)
        head[k] = np.abs(z1[:, 2])
        sdot[k] = frp_speed(result.q[k], s[k], params)
    _, psi0, _, _ = path_frame(params, s)
    Rl = np.einsum("kab,ib->kia", _rot(psi0), params.slots)  # (N, n, 2)
    realised = (result.q[:, :, :2] - Rl).mean(axis=1)
    return {"slot": pos, "heading": head, "s": s, "sdot": sdot,
            "path": path_distance(realised, params), "lag": params.s0 + params.speed * (result.t - result.t[0]) - s}


def path_distance(p: np.ndarray, params: Params) -> np.ndarray:
    """(...,) the distance of points p (..., 2) from the (whole) path."""
    d = p - params.origin
    if params.path == "line":
        return np.abs(-np.sin(params.angle) * d[..., 0] + np.cos(params.angle) * d[..., 1])
    return np.abs(np.linalg.norm(d, axis=-1) - params.radius)


def extra_metrics(result, params: Params) -> dict:
    """The errors this law drives to zero (m, rad, m/s): final values and maxima over the run."""
    e = run_errors(result, params)
    slot = e["slot"].max(axis=1)
    speed_err = np.abs(e["sdot"] - params.speed)
    return {"slot_error_final": float(slot[-1]), "slot_error_max": float(slot.max()),
            "heading_error_final": float(e["heading"][-1].max()),
            "frp_path_error_final": float(e["path"][-1]),
            "frp_speed_final": float(e["sdot"][-1]), "frp_speed_error_final": float(speed_err[-1]),
            "frp_lag_final": float(e["lag"][-1]), "frp_s_final": float(e["s"][-1])}
