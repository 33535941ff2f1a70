"""Cooperative search for a target by a UAV swarm, after Vincent & Rubin (report [24], §2.2).

The report: "a framework for multiple systems searching for a target in a specific area. An
algorithm is defined which consists of parameters as draw distance, velocity and turning radius
of an UAV. This algorithm is then analyzed for the tradeoff between search time and number of
UAVs deployed." Implemented here (docs/reproduction.md says which paper and where it differs):

**The sweep.** The n UAVs fly abreast, a line formation across the search ``area`` (x0, y0,
x1, y1), in parallel lanes along y: the formation is the line the UAVs start in
(``agents.initial_positions``: one y at or south of the area's south edge, x from west to
east, gaps at most 2 ``sensor_radius`` so that the sensor swaths touch). The formation sweeps
a strip of the area north, shifts east by its own width D = span + mean gap and sweeps the next
strip south (a boustrophedon, "lawnmower" pattern), until the eastmost swath reaches x1 (the
last shift is shortened to end there). Every UAV flies the same path translated by its offset in
the line, so the formation keeps its shape through the turns and no two UAVs come closer than
their gap. A turn that shifts by D >= 2 rho is two quarter circles of radius rho with a straight
leg between; a narrower one (D < 2 rho) is the three-arc "bulb" turn (away by phi, back by
pi + 2 phi, away by phi; phi = atan2(h, D/2 + rho), h = sqrt(4 rho^2 - (D/2 + rho)^2)), the
shortest Dubins path between the two anti-parallel lanes. Turns lie outside the area. The plan
radius is rho = ``turn_radius`` (1 + ``turn_margin``): the margin is lateral acceleration the
inner loop keeps for correcting errors in a turn. After the last strip the UAVs fly on straight.

**The target** is at ``target`` or, by default, drawn uniformly in the area from the scenario's
``seed`` (``numpy.random.default_rng(seed)``: the randomness is the scenario's, never global).
It is **detected** at the first recorded time a UAV is within ``sensor_radius`` of it (the draw
distance: a disc sensor with certain detection inside it). The law does not react to the
detection: it is the search's result (the time to detection, the swarm's "search time").

**The inner loop** (a UAV's autopilot; each UAV a point mass, q = (x, y)): the reference is the
planned path flown at ``speed``, p_i^d(t) = path(speed t) + offset_i, with its velocity and
acceleration; u = a^d + k_p (p^d - q) + k_d (v^d - q'), T = M^ u + h^. The **turning radius**
is enforced on u itself: its part normal to the velocity q' is clipped to |q'|^2 / turn_radius
(equivalently the heading rate, a_normal / |q'|, is bounded by |q'| / turn_radius), so the flown
path's curvature |q' x q''| / |q'|^3 never exceeds 1 / turn_radius whatever the errors are. The
part along q' changes the speed, which is held in [``min_speed``, ``max_speed``] (default 0.5 and
1.5 x ``speed``: a fixed-wing UAV neither stalls nor races to catch up): at a bound, acceleration
beyond it is dropped. At rest (|q'| = 0) only acceleration along the plan's heading is allowed: a
UAV launched from rest starts straight (and may speed up through min_speed).

Metrics (:func:`extra_metrics`): ``detection_time`` (s; None: not found in the run) and the
``detected_by`` UAV, the ``target``, ``fleet_time`` = n x detection_time (UAV-seconds: the cost
side of the trade-off), the planned ``sweep_time`` (when the whole area has been swept, the
worst case), the coverage over time (fraction of ``cell`` centres within ``sensor_radius`` of a
UAV at some recorded time) and the smallest radius of curvature of the flown paths. The
recording shows the searched area as an image over time (``/field/searched``: 0 not yet seen,
1 seen, 2 the target's cell, 3 once detected) and the target as a point.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .base import GroupModel, Output, State
from ._common import check_oscillator, feedback_linearize, planar_area

NAME = "cooperative_search"
KEYS = ("kind", "area", "sensor_radius", "speed", "min_speed", "max_speed", "turn_radius", "turn_margin", "target",
        "k_p", "k_d", "cell")
FORMATION = False  # no [formation]: the line the UAVs start in is the search formation
REFERENCE = False  # follows no [average]/[formation] trajectory: the run reports no errors against it
FIELDS = ("searched",)
LINE, ARC = 0, 1
MAX_STRIPS = 10000


@dataclasses.dataclass(frozen=True)
class Plan:
    """The sweep path of the first UAV as S segments, by arc length (the others: translated).

    kind (S,) LINE or ARC; s0 (S,) arc length where each starts; length (S,) (the last, a line,
    is infinite); point (S, 2) a line's start or an arc's centre; direction (S, 2) a line's unit
    direction; radius (S,); theta0 (S,) an arc's start angle; turn (S,) +1 counter-clockwise,
    -1 clockwise; sweep_length: the arc length at which the last strip ends."""

    kind: np.ndarray
    s0: np.ndarray
    length: np.ndarray
    point: np.ndarray
    direction: np.ndarray
    radius: np.ndarray
    theta0: np.ndarray
    turn: np.ndarray
    sweep_length: float


@dataclasses.dataclass(frozen=True)
class Params:
    """area (x0, y0, x1, y1); offsets (n, 2) of each UAV from the first; target (2,)."""

    area: np.ndarray
    sensor_radius: float
    speed: float
    min_speed: float
    max_speed: float
    turn_radius: float
    plan_radius: float
    target: np.ndarray
    target_drawn: bool
    k_p: float
    k_d: float
    cell: float
    nx: int
    ny: int
    offsets: np.ndarray
    shifts: tuple
    plan: Plan

    @property
    def sweep_time(self) -> float:
        return self.plan.sweep_length / self.speed


# ----------------------------------------------------------------------------- parameters
def parse_params(table: dict, n: int, m: int, check, ctx=None) -> Params:
    area = planar_area(check, table, m, ctx, NAME)
    r = check.positive(table, "sensor_radius", required=True)
    speed = check.positive(table, "speed", required=True)
    v_min = check.number(table, "min_speed", default=0.5 * speed, nonneg=True)
    v_max = check.positive(table, "max_speed", default=1.5 * speed)
    if not v_min <= speed <= v_max:
        check.fail("min_speed" if v_min > speed else "max_speed",
                   f"the speed band [{v_min:g}, {v_max:g}] m/s must contain speed ({speed:g} m/s)")
    R = check.positive(table, "turn_radius", required=True)
    margin = check.number(table, "turn_margin", default=0.25, nonneg=True)
    k_p = check.positive(table, "k_p", default=1.0)
    k_d = check.positive(table, "k_d", default=2.0)
    check_oscillator(check, "k_p", ctx, k_p, k_d, "the inner loop p'' + k_d p' + k_p p = 0")
    cell = check.positive(table, "cell", default=min(r, (area[2] - area[0]) / 3, (area[3] - area[1]) / 3))
    nx, ny = int(round((area[2] - area[0]) / cell)), int(round((area[3] - area[1]) / cell))
    if abs(nx * cell - (area[2] - area[0])) > 1e-9 * cell or abs(ny * cell - (area[3] - area[1])) > 1e-9 * cell:
        how = "" if "cell" in table else " (the default: min(sensor_radius, a third of each side)); set it"
        check.fail("cell", f"{cell:g} m does not divide the area into whole cells{how}")
    if nx < 3 or ny < 3 or nx * ny > 250000:
        check.fail("cell", f"gives {nx} x {ny} cells (at least 3 x 3, at most 250000)")
    if "target" in table:
        target = check.array(table, "target", (2,), what="x, y of the target")
        if not (area[0] <= target[0] <= area[2] and area[1] <= target[1] <= area[3]):
            check.fail("target", f"{target.tolist()} lies outside the area")
        drawn = False
    else:
        seed = int(ctx.extra.get("seed", 0)) if ctx is not None else 0
        target = draw_target(area, np.random.default_rng(seed))
        drawn = True
    extra = ctx.extra if ctx is not None else {}
    q0 = np.asarray(extra.get("initial_positions", _default_line(area, r, n)), dtype=float)
    agents = type(check)(check.source, "agents")
    xs, y_start = _check_line(agents, q0, area, r)
    offsets = np.stack([xs - xs[0], np.zeros(n)], axis=1)
    span = xs[-1] - xs[0]
    gap = span / (n - 1)
    strips = 1 + int(np.ceil(max(0.0, area[2] - r - xs[-1]) / (span + gap)))
    if strips > MAX_STRIPS:
        check.fail("sensor_radius", f"a formation {span + gap:g} m wide needs {strips} strips to sweep the area "
                                    f"(at most {MAX_STRIPS})")
    shifts = strip_shifts(xs[0], span, gap, area, r)
    rho = np.float64(R) * (1.0 + margin)
    if not np.isfinite(rho):
        check.fail("turn_margin", f"{margin:g}: turn_radius x (1 + turn_margin) overflows")
    with np.errstate(over="ignore", invalid="ignore"):  # (absurd radii: caught as a plan that is not finite)
        plan = sweep_plan(np.array([xs[0], y_start]), area, shifts, rho)
    finite = [plan.point, plan.radius, plan.theta0, plan.s0, plan.length[:-1], np.array([plan.sweep_length / speed])]
    if not all(np.all(np.isfinite(a)) for a in finite):
        check.fail("turn_radius", f"{R:g} m (x (1 + turn_margin) = {rho:g} m) gives a sweep plan that is not finite")
    return Params(area=area, sensor_radius=r, speed=speed, min_speed=v_min, max_speed=v_max, turn_radius=R, plan_radius=float(rho), target=target,
                  target_drawn=drawn, k_p=k_p, k_d=k_d, cell=cell, nx=nx, ny=ny, offsets=offsets,
                  shifts=tuple(shifts), plan=plan)


def draw_target(area: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(2,) a point uniform in the area."""
    return np.array([rng.uniform(area[0], area[2]), rng.uniform(area[1], area[3])])


def _default_line(area, r, n):
    """(n, 2) a line abreast on the south edge, gaps 2 r from x0 + r (no scenario to read)."""
    return np.stack([area[0] + r + 2 * r * np.arange(n), np.full(n, area[1])], axis=1)


def _check_line(check, q0: np.ndarray, area: np.ndarray, r: float):
    """The UAVs' x (n,) and common y: one line abreast, west to east, gaps <= 2 r, inside x0..x1,
    at or south of y0, the westmost within r of x0 (else the west edge goes unseen)."""
    ys, xs = q0[:, 1], q0[:, 0]
    tol = 1e-9 * max(1.0, float(np.abs(area).max()))
    bad = np.flatnonzero(np.abs(ys - ys[0]) > tol)
    if bad.size:
        check.fail(f"initial_positions[{bad[0]}]", f"y = {ys[bad[0]]:g}: the UAVs start in one line abreast "
                                                   f"(every y equal to the first's, {ys[0]:g})")
    if ys[0] > area[1] + tol:
        check.fail("initial_positions", f"y = {ys[0]:g} is north of the area's south edge y0 = {area[1]:g} "
                                        "(the sweep starts there, northwards)")
    gaps = np.diff(xs)
    if np.any(gaps <= 0):
        i = int(np.flatnonzero(gaps <= 0)[0]) + 1
        check.fail(f"initial_positions[{i}]", f"x = {xs[i]:g} is not east of the UAV before it ({xs[i - 1]:g}): "
                                              "list the UAVs from west to east")
    if np.any(gaps > 2 * r + tol):
        i = int(np.flatnonzero(gaps > 2 * r + tol)[0]) + 1
        check.fail(f"initial_positions[{i}]", f"the gap {gaps[i - 1]:g} m to the UAV before it exceeds "
                                              f"2 x controller.sensor_radius ({2 * r:g} m): the swaths leave a strip "
                                              "unseen")
    out = np.flatnonzero((xs < area[0] - tol) | (xs > area[2] + tol))
    if out.size:
        check.fail(f"initial_positions[{out[0]}]", f"x = {xs[out[0]]:g} is outside the area's x0..x1 "
                                                   f"({area[0]:g}..{area[2]:g})")
    if xs[0] - r > area[0] + tol:
        check.fail("initial_positions[0]", f"x = {xs[0]:g}: the westmost UAV must start within "
                                           f"controller.sensor_radius ({r:g} m) of x0 = {area[0]:g}, or the west "
                                           "edge goes unseen")
    return xs.copy(), float(ys[0])


def strip_shifts(x_first: float, span: float, gap: float, area: np.ndarray, r: float) -> list:
    """The eastward shift before each strip after the first: the formation's width D = span + gap,
    the last shortened so that the eastmost swath ends at x1 ([] if one strip covers the area)."""
    D = span + gap
    excess = area[2] - r - (x_first + span)  # what the first strip's eastmost swath leaves
    shifts = []
    while excess > 1e-9 * max(1.0, D):
        step = min(D, excess)
        shifts.append(step)
        excess -= step
    return shifts


# ----------------------------------------------------------------------------- the plan
class _Builder:
    def __init__(self):
        self.rows = []

    def line(self, p, u, length):
        self.rows.append((LINE, length, p, u, 0.0, 0.0, 0.0))
        return p + length * np.asarray(u) if np.isfinite(length) else None

    def arc(self, p, centre, rho, sweep):
        """From p on the circle about centre, turning by sweep (rad, + counter-clockwise)."""
        d = p - centre
        th0 = np.arctan2(d[1], d[0])
        self.rows.append((ARC, rho * abs(sweep), centre, (0.0, 0.0), rho, th0, np.sign(sweep)))
        th = th0 + sweep
        return centre + rho * np.array([np.cos(th), np.sin(th)])


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def u_turn(b: _Builder, p: np.ndarray, f: np.ndarray, lat: np.ndarray, D: float, rho: float) -> np.ndarray:
    """The reversal from heading f at p to heading -f at p + D lat (lat perpendicular to f), with
    radius rho: two quarter circles and a straight leg (D >= 2 rho) or the bulb turn."""
    sigma = np.sign(_cross(f, lat))  # turning toward lat: +1 counter-clockwise
    if D >= 2 * rho:
        q = b.arc(p, p + rho * lat, rho, sigma * np.pi / 2)
        q = b.line(q, lat, D - 2 * rho)
        return b.arc(q, p + (D - rho) * lat, rho, sigma * np.pi / 2)
    h = np.sqrt(4 * rho ** 2 - (D / 2 + rho) ** 2)
    phi = np.arctan2(h, D / 2 + rho)
    q = b.arc(p, p - rho * lat, rho, -sigma * phi)
    q = b.arc(q, p + (D / 2) * lat + h * f, rho, sigma * (np.pi + 2 * phi))
    return b.arc(q, p + (D + rho) * lat, rho, -sigma * phi)


def sweep_plan(start: np.ndarray, area: np.ndarray, shifts, rho: float) -> Plan:
    """The first UAV's boustrophedon from ``start`` (heading north) over the strips."""
    b = _Builder()
    north, east = np.array([0.0, 1.0]), np.array([1.0, 0.0])
    p = b.line(start, north, area[3] - start[1])
    heading = north
    for D in shifts:
        p = u_turn(b, p, heading, east, D, rho)
        heading = -heading
        p[1] = area[3] if heading[1] < 0 else area[1]  # (the turn ends on the edge it began at, to rounding)
        p = b.line(p, heading, area[3] - area[1])
    sweep_length = float(sum(row[1] for row in b.rows))
    b.line(p, heading, np.inf)  # then straight on
    kind, length, point, direction, radius, theta0, turn = (np.array(c, dtype=float) for c in zip(*b.rows))
    s0 = np.concatenate([[0.0], np.cumsum(length[:-1])])
    return Plan(kind=kind.astype(int), s0=s0, length=length, point=point, direction=direction, radius=radius,
                theta0=theta0, turn=turn, sweep_length=sweep_length)


def plan_point(plan: Plan, s: float):
    """Position (2,), unit tangent (2,) and curvature vector (2,) (acceleration / speed^2) of the
    plan at arc length s (before 0: its start)."""
    s = max(float(s), 0.0)
    k = int(np.searchsorted(plan.s0, s, side="right")) - 1
    ds = s - plan.s0[k]
    if plan.kind[k] == LINE:
        return plan.point[k] + ds * plan.direction[k], plan.direction[k].copy(), np.zeros(2)
    rho, sg = plan.radius[k], plan.turn[k]
    th = plan.theta0[k] + sg * ds / rho
    radial = np.array([np.cos(th), np.sin(th)])
    return plan.point[k] + rho * radial, sg * np.array([-radial[1], radial[0]]), -radial / rho


def plan_path(plan: Plan, s: np.ndarray) -> np.ndarray:
    """(k, 2) positions at arc lengths s (k,)."""
    return np.array([plan_point(plan, x)[0] for x in np.atleast_1d(s)])


def reference(t: float, params: Params):
    """Every UAV's planned position, velocity and acceleration at time t, each (n, 2)."""
    p, tangent, kappa = plan_point(params.plan, params.speed * t)
    n = len(params.offsets)
    return (p + params.offsets, np.broadcast_to(params.speed * tangent, (n, 2)).copy(),
            np.broadcast_to(params.speed ** 2 * kappa, (n, 2)).copy())


# ----------------------------------------------------------------------------- the law
def limit_turn(u: np.ndarray, qdot: np.ndarray, heading: np.ndarray, turn_radius: float,
               speed_band=(0.0, np.inf)) -> np.ndarray:
    """u (n, 2) with its part normal to the velocity qdot (n, 2) clipped to |qdot|^2 / turn_radius
    and its part along qdot dropped where it would take the speed out of ``speed_band`` (lo, hi)
    from its edge; at rest only the part along ``heading`` (2,) (the plan's) is kept."""
    sp = np.linalg.norm(qdot, axis=1)
    moving = sp > 0.0
    t_hat = np.where(moving[:, None], qdot / np.where(moving, sp, 1.0)[:, None], heading[None, :])
    along = np.einsum("ia,ia->i", u, t_hat)
    normal = u - along[:, None] * t_hat
    along = np.where(((sp >= speed_band[1]) & (along > 0)) | ((sp <= speed_band[0]) & (along < 0) & moving), 0.0, along)
    size = np.linalg.norm(normal, axis=1)
    limit = sp ** 2 / turn_radius
    scale = np.where(size > limit, limit / np.where(size > 0, size, 1.0), 1.0)
    return along[:, None] * t_hat + scale[:, None] * normal


def compute(t: float, x: State, ref: np.ndarray, model: GroupModel, params: Params) -> Output:
    """The sweep's tracking loop with the turning-radius limit. Arrays (n, 2); ``ref`` unused."""
    p_d, v_d, a_d = reference(t, params)
    e, edot = p_d - x.q, v_d - x.qdot
    u = a_d + params.k_p * e + params.k_d * edot
    heading = v_d[0] / params.speed
    u = limit_turn(u, x.qdot, heading, params.turn_radius, (params.min_speed, params.max_speed))
    T = feedback_linearize(model, u)
    V = 0.5 * float(np.sum(params.k_p * e ** 2 + edot ** 2))  # of the unlimited loop
    return Output(Ta=None, V=V, T=T)


# ----------------------------------------------------------------------------- measures
def detection(p: np.ndarray, t: np.ndarray, target: np.ndarray, r: float):
    """First time (or None) and UAV (or None) with a UAV within r of target; the closest
    distance per row (N,). p (N, n, 2) recorded positions, t (N,)."""
    d = np.linalg.norm(p - target[None, None, :], axis=-1)  # (N, n)
    near = d.min(axis=1)
    hit = np.flatnonzero(near <= r)
    if not hit.size:
        return None, None, near
    k = int(hit[0])
    return float(t[k]), int(np.argmin(d[k])), near


def planned_detection_times(params: Params, targets: np.ndarray, dt: float = 0.05) -> np.ndarray:
    """(k,) when the *plan* (the UAVs exactly on their paths) first brings a UAV within
    sensor_radius of each target (k, 2), sampled every dt (inf: never, within the sweep)."""
    t = np.arange(0.0, params.sweep_time + dt, dt)
    path = plan_path(params.plan, params.speed * t)  # (N, 2)
    out = np.full(len(targets), np.inf)
    r2 = params.sensor_radius ** 2
    for off in params.offsets:  # O(N k) memory per UAV
        diff = (path + off)[:, None, :] - targets[None]
        hit = np.einsum("nka,nka->nk", diff, diff) <= r2  # (N, k)
        first = np.where(hit.any(axis=0), t[np.argmax(hit, axis=0)], np.inf)
        out = np.minimum(out, first)
    return out


def cell_centres(params: Params) -> np.ndarray:
    """(ny, nx, 2) the coverage cells' centres (row 0 at y0)."""
    xs = params.area[0] + (np.arange(params.nx) + 0.5) * params.cell
    ys = params.area[1] + (np.arange(params.ny) + 0.5) * params.cell
    return np.stack(np.meshgrid(xs, ys), axis=-1)


def first_seen(p: np.ndarray, t: np.ndarray, params: Params) -> np.ndarray:
    """(ny, nx) the first recorded time each cell centre was within sensor_radius of a UAV (inf:
    never). p (N, n, 2)."""
    c = cell_centres(params).reshape(-1, 2)
    out = np.full(len(c), np.inf)
    r2 = params.sensor_radius ** 2
    for k in range(len(t)):  # O(N n cells) time, O(n cells) memory
        diff = c[:, None, :] - p[k][None]
        seen = (np.einsum("cia,cia->ci", diff, diff) <= r2).any(axis=1)
        out[seen & ~np.isfinite(out)] = t[k]
    return out.reshape(params.ny, params.nx)


def curvature(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """|p' x p''| / |p'|^3 of a path p (N, ..., 2) sampled at uniform t, by central differences
    at the inner rows (N - 2, ...). On a circle of radius rho flown at speed v with sample step dt
    it reads (1 / rho) 2 / (1 + cos(v dt / rho)) = (1 / rho)(1 + (v dt / rho)^2 / 4 + ...)."""
    dt = t[1] - t[0]
    v = (p[2:] - p[:-2]) / (2 * dt)
    a = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt ** 2
    cross = np.abs(v[..., 0] * a[..., 1] - v[..., 1] * a[..., 0])
    sp = np.linalg.norm(v, axis=-1)
    return cross / np.maximum(sp, 1e-300) ** 3


def search_figures(result, params: Params) -> dict:
    """Detection (time, UAV, closest distance per row), the first-seen time of every cell and the
    coverage over time (N,)."""
    p = result.q[:, :, :2]
    when, who, near = detection(p, result.t, params.target, params.sensor_radius)
    seen = first_seen(p, result.t, params)
    flat = np.sort(seen.ravel())
    coverage = np.searchsorted(flat, result.t, side="right") / flat.size
    return {"detection_time": when, "detected_by": who, "target_distance": near, "first_seen": seen,
            "coverage": coverage}


def extra_metrics(result, params: Params) -> dict:
    """Time to detection (s, None: not found), the detecting UAV, fleet time (UAV s), the target,
    the planned sweep time, coverage at the end and the flown paths' smallest radius (m)."""
    s = search_figures(result, params)
    n = result.q.shape[1]
    when = s["detection_time"]
    out = {"detection_time": when, "detected_by": s["detected_by"], "fleet_time": None if when is None else n * when,
           "target": params.target.tolist(), "target_distance_min": float(s["target_distance"].min()),
           "sweep_time": params.sweep_time, "coverage_final": float(s["coverage"][-1])}
    if len(result.t) >= 3:
        kappa = curvature(result.q[:, :, :2], result.t)
        out["min_turn_radius_flown"] = float(1.0 / kappa.max()) if kappa.max() > 0 else float("inf")
    return out


def own_error(result, params: Params):
    """The error this law drives to zero: each UAV's distance from its planned position, (N, n)."""
    plan = plan_path(params.plan, params.speed * result.t)  # (N, 2)
    p_d = plan[:, None, :] + params.offsets[None]
    return "p_i - p_i^d (sweep plan)", np.linalg.norm(result.q[:, :, :2] - p_d, axis=-1)


def recorded_fields(result, params: Params) -> dict:
    """name -> (N, ny, nx) images for the recording (row 0 is y0): 0 not yet seen, 1 seen, 2 the
    target's cell, 3 once detected."""
    s = search_figures(result, params)
    img = (s["first_seen"][None] <= result.t[:, None, None]).astype(np.float32)
    ix = min(int((params.target[0] - params.area[0]) / params.cell), params.nx - 1)
    iy = min(int((params.target[1] - params.area[1]) / params.cell), params.ny - 1)
    found = np.zeros(len(result.t), dtype=bool) if s["detection_time"] is None else result.t >= s["detection_time"]
    img[:, iy, ix] = np.where(found, 3.0, 2.0)
    return {"searched": img}


def recorded_points(result, params: Params) -> dict:
    """name -> (k, 3) world points to draw (static): the target, on the ground."""
    return {"target": np.array([[params.target[0], params.target[1], 0.0]])}
