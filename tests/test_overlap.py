"""Agents passing through each other with MuJoCo's contacts off: the run says so, from MuJoCo's
own collision detection at the closest approach (formation_mj.sinks.overlap)."""

from __future__ import annotations

import types

import mujoco
import numpy as np

import formation_mj
from formation_mj.sinks import metrics as metrics_mod
from formation_mj.sinks.overlap import agent_overlap

from conftest import seed

R = 0.5  # assets/point_mass.xml: a sphere of radius 0.5 m


def _plant(**changes):
    sc = formation_mj.scenario_from_dict(seed(**{"duration": 0.5, **changes}))
    return sc, formation_mj.build_plant(sc)


def _rows(*positions):
    """A Result-like object of one row per given (n, 2) array of x-y positions."""
    q = np.array(positions, dtype=float)
    return types.SimpleNamespace(q=q, t=np.arange(len(q)) * 0.1)


def test_the_overlap_is_mujocos_penetration_at_the_closest_row():
    """Spheres of radius R: MuJoCo's sphere-sphere depth is 2R - |p_i - p_j| (the centres share
    their height), equal to round-off (one subtraction of numbers near 1: 1e-15 absolute)."""
    _, plant = _plant()
    flags = plant.model.opt.disableflags
    far = [[0, 0], [5, 0], [10, 0], [15, 0]]
    near = [[0, 0], [5, 0], [5.7, 0.1], [15, 0]]  # agents 1 and 2 at 0.707 m
    nearer = [[0, 0], [4.0, 0], [4.0, 0.6], [15, 0]]  # ... at 0.6 m: the deepest row
    res = _rows(far, near, nearer, far)
    dmin = metrics_mod.min_agent_distance(res.q)
    hit = agent_overlap(plant, res, dmin)
    assert hit["agents"] == [1, 2] and hit["time"] == res.t[2]
    assert hit["distance"] == dmin[2] and abs(hit["distance"] - 0.6) < 1e-15
    assert abs(hit["depth"] - (2 * R - 0.6)) < 1e-15, hit
    assert plant.model.opt.disableflags == flags  # the run's model keeps contacts off
    assert plant.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT


def test_no_overlap_when_the_closest_agents_are_apart():
    _, plant = _plant()
    res = _rows([[0, 0], [1.001, 0], [3, 0], [5, 0]])  # 1 mm apart at the closest
    assert agent_overlap(plant, res, metrics_mod.min_agent_distance(res.q)) is None


def test_the_seed_run_reports_its_overlap_and_a_colliding_run_does_not():
    """The seed's spheres come within 0.77 m of each other (their slots are 1 m apart and more,
    the transient is not): with contacts off that is an overlap the JSON and the console name;
    with contacts on MuJoCo keeps them apart and the collisions metric speaks instead."""
    sc, plant = _plant(duration=1.0)
    result = formation_mj.run(sc, plant=plant)
    m = metrics_mod.metrics_of(result, sc, plant=plant)
    ov = m["agent_overlap"]
    assert ov["depth"] > 0.1 and abs(ov["depth"] + ov["distance"] - 2 * R) < 1e-12, ov
    assert ov["distance"] == m["min_agent_distance"]
    line = [ln for ln in metrics_mod.table(m, "t").splitlines() if "overlapped" in ln]
    i, j = ov["agents"]
    assert len(line) == 1 and f"agent{i} and agent{j} by {ov['depth']:.3g} m" in line[0], line
    sc_on = formation_mj.scenario_from_dict(seed(duration=1.0, sim={"contacts": True}))
    m_on = metrics_mod.metrics_of(formation_mj.run(sc_on), sc_on)
    assert "agent_overlap" not in m_on and "collisions" in m_on
