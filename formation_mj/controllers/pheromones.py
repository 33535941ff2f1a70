"""Digital pheromones for coordinating UAVs, after Parunak, Purcell & O'Connell (report [21], §2.2).

A grid over the search area holds three pheromone fields, each obeying

    F' = -rho F + delta lap(F) + deposit_F                                             (field)

(evaporation rate ``evaporation``, diffusion coefficient ``diffusion`` on the 5-point Laplacian
with no flux through the area's edges, and the deposits): ``targets`` deposit the attractive
field T, ``threats`` the repulsive field H, and every UAV deposits a "visited" field G where it
flies, which repels the others (it spreads the fleet: coverage). Deposits are bilinear splats of
``deposit_*`` per second onto the four cells around the point. The fields are the law's own
states (``STATES``): they are integrated by the plant's integrator with the UAVs, and recorded.

Each UAV (a point mass, q = (x, y)) senses the gradient of

    f = T - ``threat_weight`` H - ``visit_weight`` G

at its position (bilinear interpolation of the grid gradient) and flies up it at ``speed``,
through an inner velocity loop: u = k_v (speed g/|g| - q'), T_i = M^ u + h^ (a UAV's
autopilot). Where the field is flat (|g| < ``min_gradient``) it keeps its heading
(``headings``, one per UAV, default spread evenly). Outside the area it turns back to its
centre.

Parunak et al.'s update is discrete (per time step, propagation to the 8 neighbours); here it
is the continuous diffusion equation above, which the discrete scheme approximates.

Metrics (:func:`extra_metrics`): the time at which each target is first reached (a UAV within
``reach_radius``), the coverage (fraction of cells whose centre was within ``sensor_radius`` of
a UAV at some recorded time) and the closest approach to a threat.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .base import GroupModel, Output, State
from ._common import feedback_linearize, planar_area

NAME = "pheromones"
REFERENCE = False  # follows no [average]/[formation] trajectory: the run reports no errors against it
KEYS = ("kind", "area", "cell", "targets", "threats", "deposit_target", "deposit_threat", "deposit_visit",
        "evaporation", "diffusion", "threat_weight", "visit_weight", "speed", "k_v", "min_gradient", "headings",
        "reach_radius", "sensor_radius")
FIELDS = ("target", "threat", "visit")


@dataclasses.dataclass(frozen=True)
class Params:
    """area (x0, y0, x1, y1); nx, ny cells of size cell; targets (k, 2), threats (h, 2)."""

    area: np.ndarray
    cell: float
    nx: int
    ny: int
    targets: np.ndarray
    threats: np.ndarray
    deposit: np.ndarray  # (3,) per field, per second
    evaporation: float
    diffusion: float
    threat_weight: float
    visit_weight: float
    speed: float
    k_v: float
    min_gradient: float
    headings: np.ndarray  # (n,) rad
    reach_radius: float
    sensor_radius: float
    sources: np.ndarray | None = None  # (2, ny, nx) the targets' and threats' constant deposits


def STATES(params: Params) -> int:  # noqa: N802  (the registry's name for the state count)
    """3 fields x ny x nx."""
    return 3 * params.ny * params.nx


def parse_params(table: dict, n: int, m: int, check, ctx=None) -> Params:
    area = planar_area(check, table, m, ctx, NAME)
    cell = check.positive(table, "cell", default=1.0)
    nx, ny = int(round((area[2] - area[0]) / cell)), int(round((area[3] - area[1]) / cell))
    if abs(nx * cell - (area[2] - area[0])) > 1e-9 * cell or abs(ny * cell - (area[3] - area[1])) > 1e-9 * cell:
        check.fail("cell", f"{cell:g} m does not divide the area into whole cells")
    if nx < 3 or ny < 3 or nx * ny > 40000:
        check.fail("cell", f"gives {nx} x {ny} cells (at least 3 x 3, at most 40000)")
    targets = check.array(table, "targets", (None, 2), required=True, what="one x, y per target")
    threats = check.array(table, "threats", (None, 2), default=np.zeros((0, 2)), what="one x, y per threat")
    for key, pts in (("targets", targets), ("threats", threats)):
        inside = ((pts[:, 0] >= area[0]) & (pts[:, 0] <= area[2]) & (pts[:, 1] >= area[1]) & (pts[:, 1] <= area[3]))
        if not inside.all():
            check.fail(key, f"point {pts[~inside][0].tolist()} lies outside the area")
    if len(targets) == 0:
        check.fail("targets", "at least one target")
    deposit = np.array([check.number(table, "deposit_target", default=1.0, nonneg=True),
                        check.number(table, "deposit_threat", default=1.0, nonneg=True),
                        check.number(table, "deposit_visit", default=0.5, nonneg=True)])
    evaporation = check.positive(table, "evaporation", default=0.1)
    diffusion = check.number(table, "diffusion", default=0.5, nonneg=True)
    h = ctx.timestep if ctx is not None else 0.01
    lam = evaporation + 8.0 * diffusion / cell ** 2  # the fastest field mode
    if lam * h > 2.5:  # RK4's real-axis stability limit is 2.78
        check.fail("diffusion", f"the fields' fastest mode ({lam:.3g} 1/s) is unstable with sim.timestep {h:g} "
                                f"(rate x timestep {lam * h:.3g} > 2.5); lower diffusion or enlarge cell")
    headings = check.array(table, "headings", (n,), default=np.linspace(0, 2 * np.pi, n, endpoint=False),
                           what="one heading per UAV (rad)")
    p = Params(area=area, cell=cell, nx=nx, ny=ny, targets=targets, threats=threats, deposit=deposit,
                  evaporation=evaporation, diffusion=diffusion,
                  threat_weight=check.number(table, "threat_weight", default=2.0, nonneg=True),
                  visit_weight=check.number(table, "visit_weight", default=0.5, nonneg=True),
                  speed=check.positive(table, "speed", required=True), k_v=check.positive(table, "k_v", default=2.0),
                  min_gradient=check.positive(table, "min_gradient", default=1e-6), headings=headings,
                  reach_radius=check.positive(table, "reach_radius", default=1.0),
                  sensor_radius=check.positive(table, "sensor_radius", default=2.0))
    return dataclasses.replace(p, sources=np.stack([splat(targets, deposit[0], p), splat(threats, deposit[1], p)]))


def initial_states(params: Params, q0: np.ndarray) -> np.ndarray:
    """All fields start empty."""
    return np.zeros(STATES(params))


# ----------------------------------------------------------------------------- the field
def fields_of(z: np.ndarray, params: Params) -> np.ndarray:
    """(3, ny, nx) view of the flat states (..., 3 ny nx) -> (..., 3, ny, nx)."""
    return z.reshape(z.shape[:-1] + (3, params.ny, params.nx))


def laplacian(F: np.ndarray, cell: float) -> np.ndarray:
    """5-point Laplacian of (..., ny, nx) with zero flux through the edges (mirrored cells)."""
    P = np.pad(F, [(0, 0)] * (F.ndim - 2) + [(1, 1), (1, 1)], mode="edge")
    return (P[..., :-2, 1:-1] + P[..., 2:, 1:-1] + P[..., 1:-1, :-2] + P[..., 1:-1, 2:] - 4.0 * F) / cell ** 2


def _cell_coords(p: np.ndarray, params: Params):
    """Fractional cell indices (ix, iy) of points (k, 2); cell centres at integers."""
    ix = (p[:, 0] - params.area[0]) / params.cell - 0.5
    iy = (p[:, 1] - params.area[1]) / params.cell - 0.5
    return np.clip(ix, 0, params.nx - 1), np.clip(iy, 0, params.ny - 1)


def splat(p: np.ndarray, amount, params: Params) -> np.ndarray:
    """(ny, nx): ``amount`` (scalar or (k,)) at points p (k, 2), bilinear onto 4 cells."""
    out = np.zeros((params.ny, params.nx))
    if len(p) == 0:
        return out
    ix, iy = _cell_coords(p, params)
    x0 = np.minimum(np.floor(ix).astype(int), params.nx - 2)
    y0 = np.minimum(np.floor(iy).astype(int), params.ny - 2)
    fx, fy = ix - x0, iy - y0
    a = np.broadcast_to(np.asarray(amount, dtype=float), (len(p),))
    for dy, dx, w in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)), (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(out, (y0 + dy, x0 + dx), a * w)
    return out


def sample(G: np.ndarray, p: np.ndarray, params: Params) -> np.ndarray:
    """Bilinear samples (k, ...) of grids G (..., ny, nx) at points p (k, 2)."""
    ix, iy = _cell_coords(p, params)
    x0 = np.minimum(np.floor(ix).astype(int), params.nx - 2)
    y0 = np.minimum(np.floor(iy).astype(int), params.ny - 2)
    fx, fy = ix - x0, iy - y0
    g = lambda dy, dx: np.moveaxis(G[..., y0 + dy, x0 + dx], -1, 0)  # noqa: E731
    w = lambda a: a.reshape(a.shape + (1,) * (G.ndim - 2))  # noqa: E731
    return (g(0, 0) * w((1 - fx) * (1 - fy)) + g(0, 1) * w(fx * (1 - fy)) + g(1, 0) * w((1 - fx) * fy)
            + g(1, 1) * w(fx * fy))


def field_rates(F: np.ndarray, uav: np.ndarray, params: Params) -> np.ndarray:
    """F' (3, ny, nx) of (field) for fields F (3, ny, nx) and UAV positions (n, 2)."""
    out = -params.evaporation * F + params.diffusion * laplacian(F, params.cell)
    if params.sources is not None:
        out[:2] += params.sources
    else:
        out[0] += splat(params.targets, params.deposit[0], params)
        out[1] += splat(params.threats, params.deposit[1], params)
    out[2] += splat(uav, params.deposit[2], params)
    return out


def potential(F: np.ndarray, params: Params) -> np.ndarray:
    """f = T - w_h H - w_g G, (..., ny, nx)."""
    return F[..., 0, :, :] - params.threat_weight * F[..., 1, :, :] - params.visit_weight * F[..., 2, :, :]


def directions(F: np.ndarray, q: np.ndarray, params: Params) -> np.ndarray:
    """(n, 2) unit flight directions: up the gradient of f, the UAV's heading where f is flat,
    back to the area's centre from outside it."""
    f = potential(F, params)
    gy, gx = np.gradient(f, params.cell)
    g = sample(np.stack([gx, gy]), q, params)  # (n, 2)
    norm = np.linalg.norm(g, axis=1)
    head = np.stack([np.cos(params.headings), np.sin(params.headings)], axis=1)
    d = np.where(norm[:, None] > params.min_gradient, g / np.maximum(norm, 1e-300)[:, None], head)
    a = params.area
    outside = (q[:, 0] < a[0]) | (q[:, 0] > a[2]) | (q[:, 1] < a[1]) | (q[:, 1] > a[3])
    if outside.any():
        c = np.array([(a[0] + a[2]) / 2, (a[1] + a[3]) / 2]) - q[outside]
        d[outside] = c / np.linalg.norm(c, axis=1, keepdims=True)
    return d


def compute(t: float, x: State, ref: np.ndarray, model: GroupModel, params: Params) -> Output:
    """Field dynamics and the UAVs' gradient climb with the inner velocity loop. Arrays (n, 2)."""
    F = fields_of(x.z, params)
    zdot = field_rates(F, x.q, params).ravel()
    v_cmd = params.speed * directions(F, x.q, params)
    u = params.k_v * (v_cmd - x.qdot)
    T = feedback_linearize(model, u)
    V = 0.5 * float(np.sum((v_cmd - x.qdot) ** 2))  # the inner loop's velocity error energy
    return Output(Ta=None, V=V, T=T, zdot=zdot)


# ----------------------------------------------------------------------------- metrics
def search_figures(result, params: Params) -> dict:
    """Per target the first time a UAV is within reach_radius (None: never); the coverage over
    time (N,); the closest approach to a threat per row (N,) (inf without threats)."""
    p = result.q[:, :, :2]
    d = np.linalg.norm(p[:, :, None, :] - params.targets[None, None], axis=-1).min(axis=1)  # (N, k)
    reached = [float(result.t[np.argmax(col <= params.reach_radius)]) if np.any(col <= params.reach_radius)
               else None for col in d.T]
    xs = params.area[0] + (np.arange(params.nx) + 0.5) * params.cell
    ys = params.area[1] + (np.arange(params.ny) + 0.5) * params.cell
    centres = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    seen = np.zeros(len(centres), dtype=bool)
    coverage = np.empty(len(result.t))
    r2 = params.sensor_radius ** 2
    for k in range(len(result.t)):
        diff = centres[:, None, :] - p[k][None]
        seen |= (np.einsum("cia,cia->ci", diff, diff) <= r2).any(axis=1)
        coverage[k] = seen.mean()
    if len(params.threats):
        threat = np.linalg.norm(p[:, :, None, :] - params.threats[None, None], axis=-1).min(axis=(1, 2))
    else:
        threat = np.full(len(result.t), np.inf)
    return {"reached": reached, "coverage": coverage, "threat_distance": threat}


def extra_metrics(result, params: Params) -> dict:
    """Time to reach each target (s, None: never), time until all are reached, final coverage
    (fraction of the area) and the closest approach to a threat (m)."""
    s = search_figures(result, params)
    done = None if any(r is None for r in s["reached"]) else max(s["reached"])
    out = {"target_times": s["reached"], "all_targets_time": done, "coverage_final": float(s["coverage"][-1])}
    if len(params.threats):
        out["min_threat_distance"] = float(s["threat_distance"].min())
    return out


def recorded_fields(result, params: Params) -> dict:
    """name -> (N, ny, nx) field images for the recording (row 0 is y0)."""
    F = fields_of(result.z, params)
    return {name: F[:, k] for k, name in enumerate(FIELDS)}
