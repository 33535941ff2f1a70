"""Mutual synchronization (Rodriguez-Angeles & Nijmeijer, (2.10)-(2.12) / (4.2)-(4.3)) on the
report's fig. 2.1/2.2 example, scenarios/sync_fig2_1.toml: two 1-DOF systems M = 5 kg,
C = 3 N s/m (joint damping), K_p = 10, K_d = 5, K_12 = K_21 = 1,
q_d = sin t + 1/2 sin(5t - 5 pi/2), q_1(0) = -3, q_2(0) = 3, at rest.

The closed loop (2.13)/(4.5) is M s'' + (C + K_d) s' + K_p s = 0, i.e. s'' + 1.6 s' + 2 s = 0
(sigma = 0.8 1/s, omega_d = sqrt(2 - 0.64) = 1.166 rad/s), and s = (I + L) e with a constant
matrix: e_11 = (2 s_1 + s_2) / 3, e_22 = (s_1 + 2 s_2) / 3, e_12 = (s_1 - s_2) / 3 all obey the
same equation. So the three errors converge together, at one rate: the report's "q_1 and q_2
simultaneously converge to each other and to q_d".
"""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, analytic_error, assert_scenario_error

FILE = ROOT / "scenarios" / "sync_fig2_1.toml"
SIGMA, OMEGA_D = 0.8, np.sqrt(2.0 - 0.64)


def _doc():
    return tomllib.loads(FILE.read_text())


def _run(**controller):
    d = _doc()
    d["controller"].update(controller)
    return formation_mj.run(formation_mj.scenario_from_dict(d, base_dir=FILE.parent))


def _errors(r):
    t = r.t
    qd = np.sin(t) + 0.5 * np.sin(5 * t - 5 * np.pi / 2)
    qd_dot = np.cos(t) + 2.5 * np.cos(5 * t - 5 * np.pi / 2)
    q1, q2 = r.q[:, 0, 0], r.q[:, 1, 0]
    v1, v2 = r.qvel[:, 0, 0], r.qvel[:, 1, 0]
    return {"e12": (q1 - q2, v1 - v2), "e11": (q1 - qd, v1 - qd_dot), "e22": (q2 - qd, v2 - qd_dot)}


@pytest.fixture(scope="module")
def fig():
    return formation_mj.run(formation_mj.load_scenario(FILE))


def test_fig2_1_errors_follow_4_5_and_go_to_zero(fig):
    """Each of e_12, e_11, e_22 is the solution of s'' + 1.6 s' + 2 s = 0 from its own initial
    value (measured deviation 4.9e-9: RK4 at h |lambda| = 0.014, plus its stage defect on the
    sinusoidal q_d; bound 1e-7), so it stays inside the envelope
    A e^{-0.8 t}, A = sqrt(e0^2 + ((e0' + 0.8 e0) / 1.166)^2) (A = 7.3 for e_12, 3.6 for e_11,
    3.8 for e_22) up to that deviation, and at the end of the 15 s run every error is below
    1e-4 m (envelopes 4.5e-5, 2.2e-5, 2.3e-5 m); the velocities synchronize too (fig. 2.2)."""
    r = fig
    t = r.t
    for name, (e, ed) in _errors(r).items():
        x0 = np.array([e[0], ed[0]])
        dev = np.abs(e - analytic_error(2.0, 1.6, t, x0)[:, 0]).max()
        assert dev <= 1e-7, (name, dev)
        A = np.hypot(x0[0], (x0[1] + SIGMA * x0[0]) / OMEGA_D)
        assert np.all(np.abs(e) <= A * np.exp(-SIGMA * t) + 1e-7), name
        assert abs(e[-1]) < 1e-4 and abs(ed[-1]) < 1e-4, name
    assert abs(_errors(r)["e12"][0][0]) == 6.0  # starts 6 m apart


def test_fig2_1_the_three_errors_converge_simultaneously(fig):
    """The report: q_1 and q_2 converge "simultaneously" to each other and to q_d. All three
    errors share the decay rate sigma = (C + K_d) / (2M) = 0.8 1/s: the ratio of each error's
    peak over [8, 10] s to its peak over [3, 5] s is e^{-0.8 * 5} = 0.018 for all three (to
    within the sampling of the oscillation's peaks: 0.6x to 1.6x). Neither e_12 nor e_11/e_22
    is faster: with the accelerations of (2.12) resolved exactly the coupling does not alter
    the error dynamics of identical agents."""
    r = fig
    t = r.t
    early, late = (t >= 3) & (t <= 5), (t >= 8) & (t <= 10)
    for name, (e, _) in _errors(r).items():
        ratio = np.abs(e[late]).max() / np.abs(e[early]).max()
        assert 0.6 * np.exp(-4.0) < ratio < 1.6 * np.exp(-4.0), (name, ratio)


def test_coupling_does_not_change_identical_exact_agents(fig):
    """s = (I + L) e with a constant I + L that commutes with the identical per-agent dynamics:
    the uncoupled run (K = 0) is the same trajectory to round-off (bound 1e-9 m)."""
    uncoupled = _run(coupling=[[0, 0], [0, 0]])
    assert np.abs(uncoupled.q - fig.q).max() < 1e-9


def test_desired_acceleration_variant_synchronizes_faster():
    """acceleration = "desired" (qdd_ri = qdd_d, no measured accelerations) closes
    M e'' + (C + K_d)(I + L) e' + K_p (I + L) e = 0: the mean mode e_11 + e_22 keeps
    s'' + 1.6 s' + 2 s = 0, the synchronization mode e_12 gets (1 + 2K) = 3 times the damping
    and stiffness, e'' + 4.8 e' + 6 e = 0 (rate 2.4 instead of 0.8). Both are checked against
    exp(At) x0 (bound 1e-7, as above); from 8 s on e_12 is below 1 % of e_11 (measured:
    at 10 s 1e-9 against 2e-4)."""
    r = _run(acceleration="desired")
    t = r.t
    err = _errors(r)
    e12, e12d = err["e12"]
    esum, esumd = err["e11"][0] + err["e22"][0], err["e11"][1] + err["e22"][1]
    assert np.abs(e12 - analytic_error(6.0, 4.8, t, np.array([e12[0], e12d[0]]))[:, 0]).max() <= 1e-7
    assert np.abs(esum - analytic_error(2.0, 1.6, t, np.array([esum[0], esumd[0]]))[:, 0]).max() <= 1e-7
    late = t >= 8
    assert np.abs(e12[late]).max() < 0.01 * np.abs(err["e11"][0][late]).max()


def test_coupling_reduces_the_synchronization_error_under_model_error():
    """What the coupling is for: agent 1's controller believes 4 kg (true 5 kg), so agent 1
    cannot track the sinusoidal q_d exactly. Steady state (20-30 s), measured max abs(e_12):
    uncoupled 0.208 m; "desired" K = 1: 0.110 m, K = 3: 0.055 m (the other agent follows the
    disturbed one: e_22 grows from 2.6e-7 to 0.067 m). With "closed_loop" the coupling leaves
    e_12 about where it is (0.219 m at K = 1): its model-based acceleration resolution spreads
    agent 1's error without synchronizing on it. Asserted: desired K = 1 at most 0.6 of the
    uncoupled e_12, K = 3 at most 0.3; closed-loop within 20 % of uncoupled."""
    def steady_e12(**c):
        d = _doc()
        d["controller"].update(c)
        d["estimate"] = {"masses": [4.0, 5.0]}
        d["duration"] = 30.0
        r = formation_mj.run(formation_mj.scenario_from_dict(d, base_dir=FILE.parent))
        e12 = r.q[:, 0, 0] - r.q[:, 1, 0]
        return np.abs(e12[r.t >= 20]).max()

    base = steady_e12(coupling=[[0, 0], [0, 0]])
    assert base > 0.1
    assert steady_e12(acceleration="desired") < 0.6 * base
    assert steady_e12(acceleration="desired", coupling=3.0) < 0.3 * base
    assert abs(steady_e12() / base - 1) < 0.2


def test_neighbour_graph_equals_the_matrix():
    """coupling = 1 with neighbours [[0, 1]] is K_12 = K_21 = 1."""
    d = _doc()
    a = formation_mj.scenario_from_dict(d, base_dir=FILE.parent).controller_params
    d["controller"]["coupling"] = 1.0
    d["controller"]["neighbours"] = [[0, 1]]
    b = formation_mj.scenario_from_dict(d, base_dir=FILE.parent).controller_params
    np.testing.assert_array_equal(a.K, b.K)
    np.testing.assert_array_equal(a.L, [[[1.0, -1.0], [-1.0, 1.0]]])


def test_three_agents_on_a_line_graph_synchronize():
    """Three sliders, coupling only 0-1 and 1-2 (a line graph), desired variant; all converge
    to q_d (final max abs(e) < 1e-4 m after 15 s, as for fig. 2.1: the slowest mode still
    decays at 0.8 1/s)."""
    d = _doc()
    d["agents"]["count"] = 3
    d["agents"]["initial_positions"] = [[-3], [3], [1]]
    d["agents"]["initial_velocities"] = [[0], [0], [0]]
    d["formation"]["initial"] = [[0], [0]]
    d["controller"].update(coupling=1.0, neighbours=[[0, 1], [1, 2]], acceleration="desired")
    r = formation_mj.run(formation_mj.scenario_from_dict(d, base_dir=FILE.parent))
    qd = np.sin(r.t[-1]) + 0.5 * np.sin(5 * r.t[-1] - 5 * np.pi / 2)
    assert np.abs(r.q[-1, :, 0] - qd).max() < 1e-4


@pytest.mark.parametrize("change,key,fragment", [
    ({"coupling": [[1, 1], [1, 0]]}, "controller.coupling", "diagonal must be 0"),
    ({"coupling": [[0, -1], [1, 0]]}, "controller.coupling", "must not be negative"),
    ({"coupling": [[0, 1, 1], [1, 0, 1]]}, "controller.coupling", "expected a number, a 2 x 2"),
    ({"coupling": 1.0, "neighbours": [[0, 0]]}, "controller.neighbours", "not its own neighbour"),
    ({"coupling": 1.0, "neighbours": [[0, 2]]}, "controller.neighbours", "integers 0..1"),
    ({"coupling": [[0, 1], [1, 0]], "neighbours": [[0, 1]]}, "controller.neighbours", "must then be a number"),
    ({"coupling": [[0, 1], [2, 0]], "acceleration": "desired"}, "controller.coupling", "symmetric"),
    ({"kp": [[10], [5]], "acceleration": "desired"}, "controller.kp", "same value for every agent"),
    ({"kp": 0.0}, "controller.kp", "must be positive"),
    ({"kd": [[5, 5]]}, "controller.kd", "one row per agent"),
    ({"acceleration": "measured"}, "controller.acceleration", "not one of"),
])
def test_validation_names_the_key(change, key, fragment):
    d = _doc()
    d["controller"].update(copy.deepcopy(change))
    assert_scenario_error(d, key, fragment, source="sync.toml", base_dir=FILE.parent)


def test_configuration_dependent_agents_lyapunov_2_14_decreases():
    """planar_body_offset (M depends on theta, Coriolis forces): the law uses C^ = 1/2 Mdot^ for
    the velocity term of (4.5), for which Mdot - 2C = 0 is skew, so (2.14)-(2.15) hold:
    V = sum 1/2 sdot^T M sdot + 1/2 s^T K_p s has V' = -sum sdot^T K_d sdot < 0. The recorded V
    falls at every step (measured largest step change -1.8e-8, from 1.7e3 to 2.2e-4 in 15 s)
    while the bodies rotate by up to 1.4 rad."""
    d = {
        "name": "sync_planar", "duration": 15.0, "sim": {"gravity": [0, 0, 0]},
        "agents": {"model": "planar_body_offset", "count": 3, "masses": [3.0, 5.0, 2.0],
                   "initial_positions": [[1, 2, 0.3], [-4, 0, -0.2], [3, -5, 0.4]]},
        "average": {"kind": "sinusoids", "amplitude": [[1.0], [1.0], [1.0]], "omega": [[0.5], [0.5], [1.0]],
                    "phase": [[0.0], [1.57], [0.0]]},
        "formation": {"initial": [[0, 0, 0], [0, 0, 0]]},
        "controller": {"kind": "synchronization", "kp": 10.0, "kd": 5.0, "coupling": 0.5},
    }
    r = formation_mj.run(formation_mj.scenario_from_dict(d))
    assert np.abs(r.q[:, :, 2]).max() > 1.0
    assert np.diff(r.V).max() < 0
    assert r.V[-1] < 1e-6 * r.V[0]
