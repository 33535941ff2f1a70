"""Agents that passed through each other: with MuJoCo's contacts off (``sim.contacts = false``,
the default) nothing stops two agents' bodies from overlapping, and the run's "min agent
distance" alone does not say whether they did (0.769 m between the seed's spheres of radius
0.5 m is an overlap of 0.231 m). This module asks MuJoCo's own collision detection, on a copy
of the model with contacts on, at the recorded row where two agents came closest."""

from __future__ import annotations

import copy

import mujoco
import numpy as np


def _check_rows(q: np.ndarray, dmin: np.ndarray) -> None:
    if q.ndim != 3 or dmin.shape != q.shape[:1]:
        raise ValueError(f"dmin must have shape ({q.shape[0]},) (one distance per recorded row), got {dmin.shape}")


def geom_agents(model: mujoco.MjModel, geom_ids) -> np.ndarray:
    """(ngeom,) the agent each geom belongs to, -1 for the world's (floor, obstacles).

    geom_ids: the plant layout's per-agent arrays of geom indices."""
    owner = np.full(model.ngeom, -1, dtype=np.int64)
    for i, ids in enumerate(geom_ids):
        owner[np.asarray(ids, dtype=np.int64)] = i
    return owner


def deepest_agent_contact(model: mujoco.MjModel, data: mujoco.MjData, owner: np.ndarray):
    """(depth, i, j) of the deepest penetration between geoms of two different agents among
    ``data``'s contacts (depth > 0), or None when no two agents' geoms interpenetrate."""
    best = None
    for c in data.contact[: data.ncon]:
        a, b = owner[c.geom[0]], owner[c.geom[1]]
        if a < 0 or b < 0 or a == b or c.dist >= 0:
            continue
        if best is None or -c.dist > best[0]:
            best = (float(-c.dist), int(min(a, b)), int(max(a, b)))
    return best


def agent_overlap(plant, result, dmin: np.ndarray) -> dict | None:
    """The overlap of two agents at the recorded row where two came closest, or None.

    plant: the run's plant (its model is not changed: the check runs on a copy with MuJoCo's
        contact flag on); result: the run's Result (q, (N, n, m); t, (N,)); dmin: (N,) the
        smallest distance between two agents per row (:func:`metrics.min_agent_distance`).
    Returns {"time", "agents": [i, j], "depth" (m, MuJoCo's penetration depth), "distance"
    (the x-y distance of the closest two at that row)}.

    Only that row is checked: for agents whose shape in the x-y plane does not turn (spheres,
    upright cylinders, the slides-only point masses) the closest approach is the deepest."""
    q = np.asarray(result.q)
    _check_rows(q, np.asarray(dmin))
    if not np.isfinite(dmin).all() or len(dmin) == 0:
        return None
    row = int(np.argmin(dmin))
    model = copy.copy(plant.model)  # (a deep copy: the run's model keeps its flags)
    model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    data = mujoco.MjData(model)
    data.qpos[plant.layout.qpos_adr.ravel()] = q[row].ravel()
    mujoco.mj_fwdPosition(model, data)  # kinematics and collision detection, nothing else
    hit = deepest_agent_contact(model, data, geom_agents(model, plant.layout.geom_ids))
    if hit is None:
        return None
    depth, i, j = hit
    return {"time": float(result.t[row]), "agents": [i, j], "depth": depth, "distance": float(dmin[row])}


def overlap_line(overlap: dict) -> str:
    """The console's one line for :func:`agent_overlap`'s result."""
    i, j = overlap["agents"]
    return (f"  {'agents overlapped':<24} agent{i} and agent{j} by {overlap['depth']:.3g} m at t = "
            f"{overlap['time']:.4g} s (closest approach; sim.contacts is off, so agents pass through "
            "each other: sim.contacts = true makes them collide)")
