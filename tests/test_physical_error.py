"""The physical error e_q = q - q^d on configuration-dependent agents (issue 12).

Under the default (holonomic) decomposition S is constant, so q_a = S q is linear and computed
torque with the exact model makes e_q follow e'' + Kv e' + Kp e = 0 itself. Under the report's
integrated decomposition e follows it too, but e_q does not: the integrated q_L drifts.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

import formation_mj
from formation_mj.sinks import metrics
from formation_mj.maths.decomposition import (Decomposition, average_position, block_diag, dense_S,
                                        desired_configuration, weights_phi)
from formation_mj.model.scenario import read_toml, scenario_from_dict
from conftest import ROOT

KP, KV = 16.0, 10.0  # poles -2 and -8

ARMS = {
    "name": "arms_ct", "duration": 8.0,
    "sim": {"timestep": 0.005, "integrator": "RK4", "gravity": [0, 0, -9.81]},
    "agents": {"model": "arm_2link", "count": 3, "masses": [3.0, 3.6, 2.4],
               "base_positions": [[0, 0, 0], [1.4, 0, 0], [2.8, 0, 0]],
               "initial_positions": [[-0.3, 0.9], [-1.0, 0.2], [0.2, 1.4]]},
    # q_L^d linear in t and q_E^d constant: then RK4 on the plant is RK4 on e (see below).
    "average": {"kind": "polynomial", "coefficients": [[-0.6, 0.1], [0.8, -0.05]]},
    "formation": {"initial": [[0.1, -0.2], [0.0, 0.3]]},
    "controller": {"kind": "computed_torque", "kp": KP, "kv": KV},
}
BODIES = {
    "name": "bodies_ct", "duration": 8.0,
    "sim": {"timestep": 0.005, "integrator": "RK4", "gravity": [0, 0, 0]},
    "agents": {"model": "planar_body_offset", "count": 3, "masses": [2.0, 3.0, 4.0],
               "initial_positions": [[0, 0, 0], [-1, -1, 0.5], [1, -2, -0.5]]},
    "average": {"kind": "polynomial", "coefficients": [[0, 0.3], [0, 0.2], [0, 0.5]]},
    "formation": {"initial": [[0, 2, 0], [2, 0, 0]]},
    "controller": {"kind": "computed_torque", "kp": KP, "kv": KV},
}


def _run(data, **changes):
    d = copy.deepcopy(data)
    for k, v in changes.items():
        d[k] = v
    return formation_mj.run(scenario_from_dict(d, base_dir=ROOT / "scenarios"))


def _continuous(t, x0, v0):
    """e(t) of e'' + KV e' + KP e = 0 with distinct real roots, (N, ...) from e(0), e'(0)."""
    r1, r2 = np.roots([1.0, KV, KP])
    c1 = (v0 - r2 * x0) / (r1 - r2)
    c2 = x0 - c1
    tt = t.reshape((-1,) + (1,) * x0.ndim)
    return c1 * np.exp(r1 * tt) + c2 * np.exp(r2 * tt)


def _rk4_discrete(N, h, x0, v0):
    """The same ODE propagated by RK4 steps of h: x_{k+1} = R(hA) x_k, R the 4th-order Taylor
    polynomial of exp; (N, ...) positions."""
    A = np.array([[0.0, 1.0], [-KP, -KV]]) * h
    R = np.eye(2) + A + A @ A / 2 + A @ A @ A / 6 + A @ A @ A @ A / 24
    x = np.stack([x0.ravel(), v0.ravel()])
    out = np.empty((N, x0.size))
    for k in range(N):
        out[k] = x[0]
        x = R @ x
    return out.reshape((N,) + x0.shape)


# -- the math, without MuJoCo -----------------------------------------------------------------
def _random_blocks(rng, n, m):
    A = rng.normal(size=(n, m, m))
    return A @ A.transpose(0, 2, 1) + m * np.eye(m)


def test_holonomic_S_is_constant_and_its_Ma_Madot_and_skew_property_hold():
    """With phi from constant weights: S is the dense S of W, M_a = S^-T M S^-1 (no longer block
    diagonal), dM_a/dt = S^-T Mdot S^-1, C_a qdot_a = S^-T C qdot (Sdot = 0), and with
    Mdot = C + C^T (so Mdot - 2C is skew) x^T (Mdot_a - 2 C_a) x = 0 for every x."""
    rng = np.random.default_rng(12)
    n, m = 5, 3
    W, M = _random_blocks(rng, n, m), _random_blocks(rng, n, m)
    C = rng.normal(size=(n, m, m))
    Mdot = C + C.transpose(0, 2, 1)
    D = Decomposition(M, Mdot, weights_phi(W))
    S = dense_S(W)
    Si = np.linalg.inv(S)
    Ma = Si.T @ block_diag(M) @ Si
    Madot = Si.T @ block_diag(Mdot) @ Si
    Ca = Si.T @ block_diag(C) @ Si
    x, v = rng.normal(size=(n, m)), rng.normal(size=(n, m))
    np.testing.assert_allclose(D.S(v).ravel(), S @ v.ravel(), atol=1e-12)
    assert not np.allclose(Ma[:m, m:], 0.0)  # L and E are coupled
    np.testing.assert_allclose(D.Ma(x).ravel(), Ma @ x.ravel(), atol=1e-11)
    np.testing.assert_allclose(D.Madot(x).ravel(), Madot @ x.ravel(), atol=1e-11)
    np.testing.assert_array_equal(D.Sdot(v), 0.0)
    h = np.einsum("iab,ib->ia", C, v)
    np.testing.assert_allclose(D.Ca_qdot(h, v).ravel(), Ca @ (S @ v.ravel()), atol=1e-11)
    xa = x.ravel()
    skew = xa @ (D.Madot(x).ravel() - 2 * Ca @ xa)
    assert abs(skew) < 1e-10 * (1 + np.abs(Madot).max() * xa @ xa), skew


def test_desired_configuration_inverts_S_and_for_point_masses_is_the_inverse_of_3_3():
    rng = np.random.default_rng(3)
    n, m = 6, 2
    W = _random_blocks(rng, n, m)
    phi = weights_phi(W)
    xa = rng.normal(size=(4, n, m))
    q = desired_configuration(phi, xa)
    D = Decomposition(W)
    for k in range(4):
        np.testing.assert_allclose(D.S(q[k]), xa[k], atol=1e-12)
    masses = np.array([42.0, 20, 32, 12, 7, 3])
    Mp = np.einsum("i,ab->iab", masses, np.eye(m))
    qd = desired_configuration(weights_phi(Mp), xa[0])
    np.testing.assert_allclose(average_position(Mp, qd), xa[0, 0], atol=1e-12)  # (3.3)
    np.testing.assert_allclose(qd[:-1] - qd[1:], xa[0, 1:], atol=1e-12)  # (3.2)


# -- closed loop on configuration-dependent agents ------------------------------------------------
@pytest.fixture(scope="module", params=["arms", "bodies"])
def ct_run(request):
    data = ARMS if request.param == "arms" else BODIES
    return request.param, _run(data)


def test_computed_torque_physical_error_follows_the_linear_error_dynamics(ct_run):
    """Exact model, default decomposition. S is constant, so e = S e_q and, gains being equal
    on every row, e_q itself obeys e'' + Kv e' + Kp e = 0.

    Continuous solution: bound 1e-6 (RK4's global error for poles -2, -8 at h = 0.005 is
    about t |lambda|^5 h^4 / 120 ~ 1e-7 of e(0) ~ 1 rad). RK4-discrete propagation: the plant
    is stepped by RK4 with the law evaluated at every stage, and e = S q - q_a^d is affine in
    the state with q_a^d linear in t, so the run *is* RK4 on the e-ODE: equality up to
    round-off accumulated over 1600 steps (measured ~1e-14); bound 1e-8."""
    name, r = ct_run
    assert r.diverged is None
    np.testing.assert_array_equal(r.e_q, r.q - r.q_des)
    x0, v0 = r.e_q[0], r.edot_q[0]
    assert np.abs(x0).max() > 0.1  # a real transient
    cont = _continuous(r.t - r.t[0], x0, v0)
    disc = _rk4_discrete(len(r.t), float(r.t[1] - r.t[0]), x0, v0)
    err_c, err_d = np.abs(r.e_q - cont).max(), np.abs(r.e_q - disc).max()
    print(f"{name}: |e_q - continuous| {err_c:.3g}, |e_q - RK4 discrete| {err_d:.3g}")
    assert err_c < 1e-6, (name, err_c)
    assert err_d < 1e-8, (name, err_d)
    # and e = S_W e_q (the decomposed error is a fixed linear image of the physical one)
    m = metrics.compute(r, threshold=1e-3)
    assert m["max_abs_e_q_after"] is not None and m["settling_time_e_q"] is not None
    assert m["e_q_final"] < 1e-5


def test_the_integrated_decomposition_reports_zero_while_the_arms_are_off_target():
    """The report's velocity form on the same arms: e converges as fast, but the integrated q_L
    has drifted during the transient, so the arms settle at a constant offset from q^d (the
    defect of issue 12, which the recorded e_q and its metrics now show)."""
    r = _run(ARMS, decomposition={"kind": "integrated"})
    m = metrics.compute(r, threshold=1e-3)
    assert np.abs(r.e[-1]).max() < 1e-5  # e has converged (e^-16 of the transient)
    assert m["settling_time"] is not None
    assert m["e_q_final"] > 1e-2, m["e_q_final"]
    assert m["settling_time_e_q"] is None  # never within 1e-3 of q^d


def test_integrated_is_refused_for_a_law_that_never_uses_q_L():
    data = copy.deepcopy(ARMS)
    data["controller"] = {"kind": "synchronization", "kp": 25.0, "kd": 10.0, "coupling": 1.0}
    data["decomposition"] = {"kind": "integrated"}
    with pytest.raises(formation_mj.ScenarioError, match="decomposition.kind"):
        scenario_from_dict(data, base_dir=ROOT / "scenarios")


def test_synchronisation_on_the_arms_reports_its_own_steady_error():
    """arms_sync: the arms are on q^d to ~1e-9 rad at the end; the run's headline error is the
    law's own (q_i - q_i^d and q_i - q_j), so the steady band is <= 1e-6, and so is e_q's."""
    path = ROOT / "scenarios" / "arms_sync.toml"
    data = read_toml(path)
    data.pop("compare")
    data["duration"] = 14.0
    sc = scenario_from_dict(data, base_dir=path.parent)
    r = formation_mj.run(sc)
    m = metrics.compute(r, threshold=sc.metrics.threshold, after=10.0, scenario=sc)
    assert m["error"].startswith("q_i - q_i^d")
    assert m["steady_state_band"] <= 1e-6, m["steady_state_band"]
    assert m["max_abs_e_q_after"] <= 1e-6
    assert m["sync_error_final"] <= 1e-6
    assert "q_i - q_i^d" in metrics.table(m, "arms")


def _inf_norm_S_inv(phi):
    """||S^-1||_inf (max row sum of |S^-1|), from S^-1 applied to unit vectors."""
    n, m = phi.shape[:2]
    cols = desired_configuration(phi, np.eye(n * m).reshape(n * m, n, m)).reshape(n * m, n * m)
    return float(np.abs(cols.T).sum(axis=1).max())


def test_sliding_mode_with_wrong_masses_keeps_the_physical_error_within_its_band():
    """Arms with +-10 % mass errors (gravity on), saturated sliding mode (boundary layer
    Phi = 1, lambda = 2; gamma = m1 = 1 keeps the layer's linear gain k / (Phi M_a) inside RK4's
    stability region at h = 0.005, which gamma = 20 does not): once |s| <= Phi, every
    decomposed e_k is within Phi / lambda plus a transient decaying as exp(-lambda t), and
    S^-1 e (the distance from where the controller steers the agents, q - S_W^-1 q_a^d with its
    believed weights) within ||S^-1||_inf Phi / lambda (measured: |s| 0.38, 0.243). The reported
    e_q is against the true target (the plant's weights): that distance plus the offset of the
    believed target from the true one (measured: |e_q| 0.245)."""
    data = copy.deepcopy(ARMS)
    data["duration"] = 10.0
    data["average"] = {"kind": "sinusoids", "offset": [-0.6, 0.8], "amplitude": [[0.5], [0.4]],
                       "omega": [[0.8], [1.3]], "phase": [[0.0], [1.0]]}
    data["controller"] = {"kind": "sliding_mode", "lambda": 2.0, "gamma": 1.0, "m1": 1.0,
                          "switching": "saturation", "boundary_layer": 1.0}
    data["estimate"] = {"masses": [3.3, 3.2, 2.7]}
    sc = scenario_from_dict(data, base_dir=ROOT / "scenarios")
    r = formation_mj.run(sc)
    assert r.diverged is None
    late = r.t > 6.0
    phi_layer, lam = 1.0, 2.0
    assert np.abs(r.s[late]).max() <= phi_layer
    est = formation_mj.simulation.runner.build_estimate(sc)
    import mujoco

    d = mujoco.MjData(est.model)
    d.qpos[:] = sc.agents.initial_positions.ravel()
    mujoco.mj_fwdPosition(est.model, d)
    phi = weights_phi(est.layout.M_blocks(d).copy())
    band = _inf_norm_S_inv(phi) * phi_layer / lam
    believed = desired_configuration(phi, r.qa_des)
    eq = np.abs(r.q - believed)[late].max()
    assert eq <= band, (eq, band)
    # and the model error is felt: the error is not at the exact-model level
    assert eq > 1e-6
    np.testing.assert_allclose(r.e_q, (r.q - believed) + (believed - r.q_des), rtol=0, atol=1e-12)
    assert np.abs(believed - r.q_des).max() > 1e-3  # (the believed target is not the true one)


def test_constant_inertia_runs_do_not_depend_on_the_decomposition_option():
    """Point masses (the report's chapter 6): one decomposition, so both kinds give the same
    run bit for bit (docs/reproduction_numbers.json is checked by test_reproduction), and
    q_des is the inverse of (3.3) with (3.2) under the agents' (true) masses."""
    from conftest import seed

    data = seed(duration=3.0)
    a = _run(data, decomposition={"kind": "holonomic"})
    b = _run(data, decomposition={"kind": "integrated"})
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)
    M = np.einsum("i,ab->iab", np.array(data["agents"]["masses"], dtype=float), np.eye(2))
    for k in (0, len(a.t) // 2, len(a.t) - 1):
        np.testing.assert_allclose(average_position(M, a.q_des[k]), a.qa_des[k, 0], atol=1e-12)
        np.testing.assert_allclose(a.q_des[k, :-1] - a.q_des[k, 1:], a.qa_des[k, 1:], atol=1e-12)


def test_qvel_des_reuses_the_reference_sample_and_equals_a_fresh_one():
    """qvel_des takes the velocity half of the reference sample q_a^d already took (the compiled
    path re-samples the reference once, not twice); the values are those of an independent
    re-sample through S_W^-1, bit for bit, whichever array is asked for first."""
    from conftest import seed
    from formation_mj.maths.decomposition import desired_configuration
    from formation_mj.simulation.recorder import Derivation, sample_rows

    sc = scenario_from_dict(seed(duration=2.0), base_dir=ROOT / "scenarios")
    plant = formation_mj.build_plant(sc)
    for first in ("qvel_des", "qa_des"):
        r = formation_mj.run(sc, plant=plant)
        phys = r._derive
        assert isinstance(phys.inner, Derivation), "the seed runs the compiled law"
        getattr(r, first)
        pos, vel = sample_rows(phys.reference, phys.times, phys.chunk, phys.log_every, len(r.t))
        np.testing.assert_array_equal(r.qa_des, pos)
        np.testing.assert_array_equal(r.qvel_des, desired_configuration(phys.phi, vel))
        np.testing.assert_array_equal(r.edot_q, r.qvel - desired_configuration(phys.phi, vel))


@pytest.mark.parametrize("log_every, duration", [(1, 2.0), (3, 60.0), (7, 70.0)])
def test_the_reference_rows_kept_by_the_run_are_a_fresh_sample_of_them(log_every, duration, monkeypatch):
    """A small run's table keeps q_a^d and qdot_a^d of each recorded step as it samples its
    chunks, and qa_des / qvel_des are read from there: the values of sampling the reference
    again chunk by chunk, bit for bit, also with rows every 3rd or 7th step across chunk ends
    (4096 steps a chunk here, not a multiple of either), and those of a run that keeps nothing."""
    from conftest import seed
    from formation_mj.simulation.recorder import sample_rows
    from formation_mj.simulation.sources import ReferenceTable

    sc = scenario_from_dict(seed(duration=duration, output={"log_every": log_every}), base_dir=ROOT / "scenarios")
    plant = formation_mj.build_plant(sc)
    r = formation_mj.run(sc, plant=plant)
    phys = r._derive
    assert phys.inner.kept is not None and (log_every == 1 or len(r.t) * log_every > phys.chunk == 4096)
    pos, vel = sample_rows(phys.reference, phys.times, phys.chunk, phys.log_every, len(r.t))
    np.testing.assert_array_equal(r.qa_des, pos)
    np.testing.assert_array_equal(phys.inner.velocity(len(r.t)), vel)
    monkeypatch.setattr(ReferenceTable, "KEPT_BYTES", 0)  # a large run keeps nothing and samples again
    again = formation_mj.run(sc, plant=plant)
    assert again._derive.inner.kept is None
    for k in ("qa_des", "e", "edot", "q_des", "qvel_des", "e_q", "edot_q"):
        np.testing.assert_array_equal(getattr(again, k), getattr(r, k), err_msg=k)


def test_the_distance_figures_are_the_farthest_agents_euclidean_distance_from_its_target():
    """For point masses (slide joints: positions) the metrics report how far the farthest agent
    is from where it should be, max_i ||q_i - q^d_i||, beside the largest coordinate error: the
    seed starts its agents off target in x and y at once, so the distance exceeds the largest
    coordinate error there. An arm (hinge joints) gets no distance figures (its coordinates are
    angles)."""
    from conftest import seed

    sc = scenario_from_dict(seed(duration=6.0))
    r = formation_mj.run(sc)
    m = metrics.compute(r, threshold=sc.metrics.threshold, after=sc.metrics.after, duration=sc.duration, scenario=sc)
    dist = np.sqrt(((r.q - r.q_des) ** 2).sum(axis=2)).max(axis=1)
    w = r.t >= m["steady_window_start"]
    assert m["max_distance_e_q"] == dist.max() and m["distance_e_q_final"] == dist[-1]
    assert m["max_distance_e_q_after"] == dist[w].max()
    assert m["max_abs_e_q"] < m["max_distance_e_q"] <= np.sqrt(2) * m["max_abs_e_q"]
    assert "max distance to q^d" in metrics.table(m, "x")

    arm = read_toml(ROOT / "scenarios" / "arms_sync.toml")
    arm["duration"] = 0.2
    sa = scenario_from_dict(arm, base_dir=ROOT / "scenarios")
    ma = metrics.compute(formation_mj.run(sa), threshold=sa.metrics.threshold, after=sa.metrics.after,
                         duration=sa.duration, scenario=sa)
    assert "max_abs_e_q" in ma and "max_distance_e_q" not in ma
