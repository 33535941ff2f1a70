"""Where the agents should be (q^d of e_q = q - q^d) is the scenario's, not the controller's belief.

q^d = S_W^-1 q_a^d is formed with the plant's true inertia blocks at the initial state, whatever
``[estimate]`` says; the law keeps its own (estimate) weights for its decomposition. A wrong
mass estimate moves where the controller steers the agents, so e_q then reads the offset.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

import formation_mj
from formation_mj.maths.decomposition import average_position, desired_configuration, weights_phi
from formation_mj.model.scenario import scenario_from_dict
from formation_mj.simulation.runner import build_estimate, build_plant
from formation_mj.sinks import metrics
from conftest import ROOT, seed
from test_physical_error import ARMS

WRONG = [37.0, 24.0, 35.0, 9.0]  # the seed's true masses are 42, 20, 32, 12
OTHER = [30.0, 30.0, 30.0, 16.0]


def _run(data):
    return formation_mj.run(scenario_from_dict(copy.deepcopy(data), base_dir=ROOT / "scenarios"))


def _M0(sc, terms=None):
    """(n, m, m) inertia blocks at the scenario's initial positions, from a fresh MjData of the
    plant (or of the estimate ``terms``' model): not the run's own arrays."""
    model, layout = (build_plant(sc).model, build_plant(sc).layout) if terms is None else (terms.model, terms.layout)
    d = mujoco.MjData(model)
    d.qpos[layout.qpos_adr.ravel()] = sc.agents.initial_positions.ravel()
    mujoco.mj_fwdPosition(model, d)
    return layout.M_blocks(d).copy()


@pytest.fixture(scope="module")
def seed_runs():
    data = seed(duration=8.0)
    exact = _run(data)
    wrong = _run(seed(duration=8.0, estimate={"masses": WRONG}))
    other = _run(seed(duration=8.0, estimate={"masses": OTHER}))
    return data, exact, wrong, other


def test_a_wrong_estimate_does_not_move_the_desired_configuration(seed_runs):
    """Same reference, same true masses: q^d and q̇^d are the exact-model run's bit for bit, for
    either estimate, so e_q(0) (the same initial state) is the same for all three runs, as is
    max |e_q| at t = 0 in a sweep over the estimate."""
    _, exact, wrong, other = seed_runs
    assert exact.control_path == wrong.control_path == "compiled"
    for r in (wrong, other):
        np.testing.assert_array_equal(r.q_des, exact.q_des)
        np.testing.assert_array_equal(r.qvel_des, exact.qvel_des)
        np.testing.assert_array_equal(r.e_q[0], exact.e_q[0])
        np.testing.assert_array_equal(r.edot_q[0], exact.edot_q[0])
        assert not np.array_equal(r.q, exact.q)  # (the estimate does change the run)


def test_the_true_mass_weighted_centre_of_q_des_is_the_desired_average(seed_runs):
    """An independent check against the scenario's masses: sum_i m_i q_i^d / sum_i m_i = q_L^d
    and q_i^d - q_{i+1}^d = q_E_i^d (to rounding: ~1e-14 on coordinates of order 10), also
    with a wrong estimate; the estimate's centre of the same q^d is not q_L^d."""
    data, exact, wrong, _ = seed_runs
    m = np.array(data["agents"]["masses"], dtype=float)
    for r in (exact, wrong):
        centre = np.einsum("i,kia->ka", m, r.q_des) / m.sum()
        np.testing.assert_allclose(centre, r.qa_des[:, 0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.q_des[:, :-1] - r.q_des[:, 1:], r.qa_des[:, 1:], rtol=0, atol=1e-12)
    believed = np.einsum("i,kia->ka", np.array(WRONG), wrong.q_des) / sum(WRONG)
    assert np.abs(believed - wrong.qa_des[:, 0]).max() > 0.05


def test_a_wrong_estimate_is_seen_in_e_q_and_its_metrics(seed_runs):
    """The controller steers the agents to its believed centre: e_q and its metrics read how far
    they are from the true target (the distance to the exact run's q^d), not ~0."""
    _, exact, wrong, _ = seed_runs
    m = metrics.compute(wrong, threshold=1e-3, after=None)
    off = np.abs(wrong.q - exact.q_des).max(axis=(1, 2))
    assert m["e_q_final"] == off[-1] and m["max_abs_e_q"] == off.max()
    assert m["e_q_final"] > 0.05  # measured 0.135 (the believed centre is ~0.1 m off)
    assert metrics.compute(exact, threshold=1e-3)["e_q_final"] < 1e-6


def test_the_law_keeps_its_own_estimate_weights(seed_runs):
    """The law's decomposition is the estimate's: its e_L is the believed centre's error,
    sum_i phi_i q_i - q_L^d with phi from the believed masses (to rounding)."""
    _, _, wrong, _ = seed_runs
    phi = np.array(WRONG) / sum(WRONG)
    np.testing.assert_allclose(wrong.e[:, 0], np.einsum("i,kia->ka", phi, wrong.q) - wrong.qa_des[:, 0],
                               rtol=0, atol=1e-9)


def test_configuration_dependent_agents_use_the_plants_inertia_at_the_initial_state():
    """Arms (M_i(q_i)): with wrong link masses q^d is the exact run's bit for bit, and
    sum_i W_i q_i^d = W_s q_L^d with W the plant's M(q0) from a fresh MjData (not the
    estimate's, whose weights give another centre)."""
    data = copy.deepcopy(ARMS) | {"duration": 2.0}
    exact = _run(data)
    wrong = _run(data | {"estimate": {"masses": [3.6, 3.0, 2.9]}})
    np.testing.assert_array_equal(wrong.q_des, exact.q_des)
    np.testing.assert_array_equal(wrong.qvel_des, exact.qvel_des)
    sc = scenario_from_dict(copy.deepcopy(data) | {"estimate": {"masses": [3.6, 3.0, 2.9]}},
                            base_dir=ROOT / "scenarios")
    W = _M0(sc)
    for k in (0, len(wrong.t) // 2, len(wrong.t) - 1):
        np.testing.assert_allclose(average_position(W, wrong.q_des[k]), wrong.qa_des[k, 0], rtol=0, atol=1e-12)
    W_est = _M0(sc, build_estimate(sc))
    believed = desired_configuration(weights_phi(W_est), wrong.qa_des)
    assert np.abs(believed - wrong.q_des).max() > 1e-3


def test_a_sensed_run_with_a_wrong_estimate_has_the_exact_runs_target():
    """Position sensing (the law on estimated states): the same target as the exact sensed run."""
    sensing = {"rate": 50.0, "position_noise": [0.001, 0.001], "velocity": "differentiation"}
    exact = _run(seed(duration=2.0, seed=3, sensing=sensing))
    wrong = _run(seed(duration=2.0, seed=3, sensing=sensing, estimate={"masses": WRONG}))
    np.testing.assert_array_equal(wrong.q_des, exact.q_des)
    np.testing.assert_array_equal(wrong.e_q[0], exact.e_q[0])
    phi = np.array(WRONG) / sum(WRONG)  # and the law still decomposes with its belief (e: of the true q)
    np.testing.assert_allclose(wrong.e[:, 0], np.einsum("i,kia->ka", phi, wrong.q) - wrong.qa_des[:, 0],
                               rtol=0, atol=1e-9)
