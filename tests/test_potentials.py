"""Leonard & Fiorelli's artificial potentials and virtual leaders, (2.20).

The bundled scenario (scenarios/potentials_tetrahedron.toml): 4 point masses in 3-D, one virtual
leader moving at constant velocity (0.3, 0.1, 0) m/s, d0 = 4 m, h0 = d0 sqrt(6)/4 = 2.449 m. The
potential's global minimum V = 0 is the regular tetrahedron of edge d0 with the leader at its
centroid (every V_I and V_h term vanishes only there; see controllers/potentials.py), and since
the damping acts on the velocity relative to the leader's (constant) velocity, the leader frame
is an autonomous gradient system with dissipation: V is nonincreasing and the state goes to the
critical points of V.

Linearization at that minimum (alpha_I = alpha_h = 16): Hessian eigenvalues 0 (x3, the rigid
rotations about the leader, which do not change any distance), 0.42 (x3), 1.0 (x2), 4.25 (x3)
and 6.67 1/s^2; with damping 1.3 = 2 sqrt(0.42) every distance mode decays at least as
e^{-0.65 t} (the slowest one near-critically, with a t e^{-0.65 t} factor).
"""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, assert_scenario_error

FILE = ROOT / "scenarios" / "potentials_tetrahedron.toml"


def _distances(q, leader):
    n = q.shape[0]
    pairs = np.array([np.linalg.norm(q[i] - q[j]) for i, j in itertools.combinations(range(n), 2)])
    return pairs, np.linalg.norm(q - leader, axis=1)


@pytest.fixture(scope="module")
def tetra():
    sc = formation_mj.load_scenario(FILE)
    return sc, formation_mj.run(sc)


def test_tetrahedron_settles_at_d0_and_h0_around_the_moving_leader(tetra):
    """Final (40 s) pairwise distances within 1e-7 m of d0 and leader distances within 1e-7 m of
    h0. Measured errors (pairs / leader): 9.7e-5 / 5.1e-5 at 20 s, 2.9e-7 / 1.6e-7 at 30 s
    (rate 0.58 1/s, the 0.65 of the linearization less the t factor), 8.5e-10 / 4.7e-10 at
    40 s: the bound has a 100x margin over the measurement and is still 1e-7 of d0.
    The leader has moved 12.6 m by then; the group's (equal-mass) centroid q_L sits on it."""
    sc, r = tetra
    p = sc.controller_params
    leader = r.qa_des[:, 0]
    pairs0, lead0 = _distances(r.q[0], leader[0])
    assert np.abs(pairs0 - p.d0).max() > 1.0 and np.abs(lead0 - p.h0).max() > 0.5  # starts far from it
    pairs, lead = _distances(r.q[-1], leader[-1])
    assert np.abs(pairs - p.d0).max() < 1e-7, pairs - p.d0
    assert np.abs(lead - p.h0).max() < 1e-7, lead - p.h0
    assert np.linalg.norm(leader[-1] - leader[0]) > 12.0
    assert np.abs(r.e[-1, 0]).max() < 1e-7  # centroid = leader
    assert np.abs(r.qvel[-1] - np.array([0.3, 0.1, 0.0])).max() < 1e-7  # moving with the leader


def test_tetrahedron_lyapunov_function_never_increases(tetra):
    """V = sum V_I + sum V_h + 1/2 sum |qdot_i - pdot|^2 with exact model and constant leader
    velocity: V' = -damping sum |qdot_i - pdot|^2 <= 0. Per step RK4 can only add its
    truncation error, so the recorded V may rise by round-off at most (bound 1e-9 per step;
    measured largest rise 1.2e-14); it falls from 2.5 to 1.1e-18."""
    _, r = tetra
    assert r.V[0] > 1.0
    assert np.diff(r.V).max() <= 1e-9
    assert r.V[-1] < 1e-12


TRIANGLE = {
    "name": "triangle", "duration": 25.0, "sim": {"gravity": [0, 0, 0]},
    "agents": {"model": "point_mass", "count": 3, "initial_positions": [[1.0, 3.5], [-1.5, 4.0], [0.2, 1.0]]},
    # the leader circles: p(t) = 3 (sin 0.2t, cos 0.2t), accelerating (0.12 m/s^2 centripetal)
    "average": {"kind": "sinusoids", "amplitude": [[3.0], [3.0]], "omega": [[0.2], [0.2]],
                "phase": [[0.0], [1.5707963267948966]]},
    "formation": {"initial": [[0, 0], [0, 0]]},
    "controller": {"kind": "potentials", "d0": 3.0, "h0": 3.0 / np.sqrt(3), "d1": 10.0, "h1": 10.0,
                   "alpha_I": 18.0, "alpha_h": 9.0, "damping": 1.9, "leader_feedforward": True},
}


def test_three_planar_agents_form_the_equilateral_triangle_around_a_circling_leader():
    """2-D, 3 agents, 1 leader at the centroid: the minimum is the equilateral triangle of side
    d0 = 3 m with h0 = d0 / sqrt(3). Hessian there: 0 (the rotation), 0.88 (x2), 5.1 (x2), 9;
    damping 1.9 = 2 sqrt(0.88). The leader accelerates, so ``leader_feedforward`` keeps the
    leader frame autonomous: at 25 s the distances are within 1e-6 m (measured 1.5e-9 m).
    Without the feedforward the group lags on the circle and the shape is off by centimetres
    (measured 0.061 m; asserted > 1e-2)."""
    sc = formation_mj.scenario_from_dict(copy.deepcopy(TRIANGLE))
    r = formation_mj.run(sc)
    pairs, lead = _distances(r.q[-1], r.qa_des[-1, 0])
    assert np.abs(pairs - 3.0).max() < 1e-6
    assert np.abs(lead - 3.0 / np.sqrt(3)).max() < 1e-6
    d = copy.deepcopy(TRIANGLE)
    d["controller"]["leader_feedforward"] = False
    r2 = formation_mj.run(formation_mj.scenario_from_dict(d))
    pairs2, lead2 = _distances(r2.q[-1], r2.qa_des[-1, 0])
    assert max(np.abs(pairs2 - 3.0).max(), np.abs(lead2 - np.sqrt(3.0)).max()) > 1e-2


def test_four_planar_agents_around_one_leader_cannot_all_be_at_d0():
    """4 agents in the plane cannot be pairwise d0 apart: the equilibrium is a compromise. With
    h0 = d0 / sqrt(2) (the circumradius of the square of side d0) and a resting leader the group
    settles (speeds < 1e-6 m/s) in a square whose sides are shorter than d0 and diagonals longer
    (measured 2.78 m and 3.93 m for d0 = 3 m), at 1.97 m instead of 2.12 m from the leader."""
    d = copy.deepcopy(TRIANGLE)
    d["agents"] = {"model": "point_mass", "count": 4, "initial_positions": [[1, 0.5], [-1.5, 1], [0.2, -2], [2, -1.5]]}
    d["formation"] = {"initial": [[0, 0]] * 3}
    d["average"] = {"kind": "polynomial", "coefficients": [[0.0], [0.0]]}
    d["controller"]["h0"] = 3.0 / np.sqrt(2)
    r = formation_mj.run(formation_mj.scenario_from_dict(d))
    assert np.abs(r.qvel[-1]).max() < 1e-6
    pairs, lead = _distances(r.q[-1], np.zeros(2))
    pairs = np.sort(pairs)
    assert np.allclose(pairs[:4], pairs[0], atol=1e-4) and np.allclose(pairs[4:], pairs[0] * np.sqrt(2), atol=1e-4)
    assert pairs[0] < 3.0 - 0.1 and pairs[-1] > 3.0 + 0.5
    assert np.abs(lead - 3.0 / np.sqrt(2)).min() > 0.1


@pytest.mark.parametrize("change,key,fragment", [
    ({"d1": 3.0}, "controller.d1", "must be larger than d0"),
    ({"h1": 1.0}, "controller.h1", "must be larger than h0"),
    ({"d0": 0.0}, "controller.d0", "must be positive"),
    ({"leader_offsets": [[0, 0]]}, "controller.leader_offsets", "expected shape any x 3"),
    ({"alpha_I": 1e6}, "controller.damping", "unstable with RK4 at sim.timestep 0.01"),
    ({"damping": -1.0}, "controller.damping", "must be positive"),
    ({"leader_feedforward": 1}, "controller.leader_feedforward", "expected true or false"),
])
def test_validation_names_the_key(change, key, fragment):
    import tomllib

    d = tomllib.loads(FILE.read_text())
    d["controller"].update(change)
    assert_scenario_error(d, key, fragment, source="pot.toml", base_dir=FILE.parent)
