"""The compiled kernels against the numpy reference (decomposition.py and the controllers)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from formation_mj.simulation import _kernels as K
from formation_mj.controllers import GroupModel, State, computed_torque, sliding_mode
from formation_mj.maths.decomposition import Decomposition
from formation_mj.model.terms import ModelTerms


def _problem(rng, n, m, mdot):
    A = rng.normal(size=(n, m, m))
    M = A @ A.transpose(0, 2, 1) + m * np.eye(m) * rng.uniform(0.5, 20, size=(n, 1, 1))
    B = rng.normal(size=(n, m, m))
    Mdot = B + B.transpose(0, 2, 1) if mdot else None
    return M, Mdot


@pytest.mark.parametrize("n,m,mdot", [(2, 1, False), (5, 3, True), (40, 2, True), (7, 2, False)])
def test_decomposition_kernels_equal_numpy(n, m, mdot):
    rng = np.random.default_rng(n + m)
    M, Mdot = _problem(rng, n, m, mdot)
    D = Decomposition(M, Mdot)
    phi, Ms_inv = np.empty((n, m, m)), np.empty((m, m))
    K.phi_of(M, phi, Ms_inv)
    np.testing.assert_allclose(phi, D.phi, atol=1e-13)
    v, x, h = rng.normal(size=(3, n, m))
    out, w1, w2, w3 = (np.empty((n, m)) for _ in range(4))
    K.S_mul(phi, v, out)
    np.testing.assert_allclose(out, D.S(v), atol=1e-12)
    K.S_inv_mul(phi, x, out)
    np.testing.assert_allclose(out, D.S_inv(x), atol=1e-12)
    K.S_T_mul(phi, x, out)
    np.testing.assert_allclose(out, D.S_T(x), atol=1e-12)
    K.S_inv_T_mul(phi, v, out)
    np.testing.assert_allclose(out, D.S_inv_T(v), atol=1e-12)
    K.Ma_mul(M, phi, x, out, w1, w2)
    np.testing.assert_allclose(out, D.Ma(x), atol=1e-11 * np.abs(M).max())
    if mdot:
        phidot = np.empty((n, m, m))
        K.phidot_of(M, Mdot, phi, Ms_inv, phidot)
        np.testing.assert_allclose(phidot, D.phidot, atol=1e-12)
        K.Ca_qdot(M, phi, phidot, True, h, v, out, w1)
        np.testing.assert_allclose(out, D.Ca_qdot(h, v), atol=1e-11 * np.abs(M).max())
        K.Madot_mul(M, Mdot, phi, phidot, x, out, w1, w2, w3)
        np.testing.assert_allclose(out, D.Madot(x), atol=1e-11 * np.abs(M).max())


@pytest.mark.parametrize("n,m", [(2, 1), (3, 2), (3, 6), (40, 3)])
def test_the_kernels_scratch_arguments_change_no_bit(n, m):
    """phi_of, phidot_of, inverse and S_inv_mul with the scratch arrays the per-stage callers
    pass (so that numba allocates nothing per call: the compiled callback's ``phiwork`` slot, the
    sensing kernels' ``work``) give the very bits of the forms that allocate their own, whatever
    the scratch held before (NaN, or the last call's values), and leave the inputs untouched.
    Bit-equality is what the runs' bit-identity needs; the forms are checked against numpy above."""
    rng = np.random.default_rng(10 * n + m)
    M, Mdot = _problem(rng, n, m, True)
    M0, Mdot0 = M.copy(), Mdot.copy()
    phi, Ms_inv, phidot = np.empty((n, m, m)), np.empty((m, m)), np.empty((n, m, m))
    K.phi_of(M, phi, Ms_inv)
    K.phidot_of(M, Mdot, phi, Ms_inv, phidot)
    inv = np.empty((m, m))
    K.inverse(M[0], inv)
    x = rng.normal(size=(n, m))
    y = np.empty((n, m))
    K.S_inv_mul(phi, x, y)
    for fill in (np.nan, None):
        work, W, corr = np.full((2, m, m), np.nan), np.full((m, m), np.nan), np.full(m, np.nan)
        if fill is None:  # what an earlier call left there
            work[:], W[:], corr[:] = rng.normal(size=(2, m, m)), Ms_inv, y[0]
        phi2, Ms_inv2, phidot2, inv2, y2 = (np.full_like(a, np.nan) for a in (phi, Ms_inv, phidot, inv, y))
        K.phi_of(M, phi2, Ms_inv2, work)
        K.phidot_of(M, Mdot, phi2, Ms_inv2, phidot2, work)
        K.inverse(M[0], inv2, W)
        K.S_inv_mul(phi2, x, y2, corr)
        for a, b in ((phi, phi2), (Ms_inv, Ms_inv2), (phidot, phidot2), (inv, inv2), (y, y2)):
            assert a.tobytes() == b.tobytes()
        assert np.array_equal(M, M0) and np.array_equal(Mdot, Mdot0)
    np.testing.assert_allclose(inv @ M[0], np.eye(m), atol=1e-12)  # (W is elimination scratch, not the result)


def _stage(law, params, n, m, M, Mdot, rng, switching=0, bl=1.0):
    q, qdot, h = rng.normal(size=(3, n, m))
    act = rng.normal(size=m)
    ref = rng.normal(size=(3, n, m))
    phi, Ms_inv = np.empty((n, m, m)), np.empty((m, m))
    K.phi_of(M, phi, Ms_inv)
    phidot = np.zeros((n, m, m))
    if Mdot is not None:
        K.phidot_of(M, Mdot, phi, Ms_inv, phidot)
    act_dof = np.array([rng.permutation(m) for _ in range(n)])
    act_adr = np.arange(n * m).reshape(n, m)
    gain = rng.uniform(0.5, 3.0, size=(n, m)) * rng.choice([-1, 1], size=(n, m))
    ctrl = np.zeros(n * m + m)
    Ta, T, qa, qa_dot, s = (np.zeros((n, m)) for _ in range(5))
    V = K.law_stage(law, q, qdot, act, np.arange(m), h, np.zeros_like(h), M, phi, phidot,
                Mdot if Mdot is not None else np.zeros((1, 1, 1)), Mdot is not None, False, ref, *params,
                switching, bl, act_adr, act_dof, gain, np.arange(n * m, n * m + m), True, True, True, ctrl,
                Ta, T, qa, qa_dot, s, np.empty((6, n, m)))
    x = dict(q=q, qdot=qdot, act=act, ref=ref, h=h, act_dof=act_dof, gain=gain)
    return V, Ta, T, qa, qa_dot, s, ctrl, x


@pytest.mark.parametrize("n,m,mdot", [(4, 2, False), (3, 3, True)])
def test_computed_torque_stage_equals_the_numpy_law(n, m, mdot):
    rng = np.random.default_rng(11)
    M, Mdot = _problem(rng, n, m, mdot)
    kp, kv = rng.uniform(1, 20, size=(2, n, m))
    zero = np.zeros((n, m))
    V, Ta, T, qa, qa_dot, _, ctrl, x = _stage(K.CT, (kp, kv, zero, zero), n, m, M, Mdot, rng)
    D = Decomposition(M, Mdot)
    qa_ref = np.vstack([x["act"], x["q"][:-1] - x["q"][1:]])
    np.testing.assert_array_equal(qa, qa_ref)
    np.testing.assert_allclose(qa_dot, D.S(x["qdot"]), atol=1e-12)
    out = computed_torque.compute(0.0, State(x["q"], x["qdot"], qa_ref, D.S(x["qdot"])), x["ref"],
                                  GroupModel(D, x["h"], x["qdot"]), computed_torque.Params(kp=kp, kv=kv))
    scale = np.abs(out.Ta).max()
    np.testing.assert_allclose(Ta, out.Ta, atol=1e-12 * scale)
    np.testing.assert_allclose(T, D.S_T(out.Ta), atol=1e-12 * scale)
    assert V == pytest.approx(out.V, rel=1e-12)
    rows = np.arange(n)[:, None]
    np.testing.assert_allclose(ctrl[:n * m].reshape(n, m), T[rows, x["act_dof"]] / x["gain"][rows, x["act_dof"]],
                               rtol=1e-15)
    np.testing.assert_allclose(ctrl[n * m:], qa_dot[0], rtol=0)


@pytest.mark.parametrize("switching", ["sign", "saturation"])
@pytest.mark.parametrize("n,m,mdot", [(4, 2, False), (3, 3, True)])
def test_sliding_mode_stage_equals_the_numpy_law(n, m, mdot, switching):
    rng = np.random.default_rng(12)
    M, Mdot = _problem(rng, n, m, mdot)
    lam, gamma, m1, m2 = rng.uniform(0.5, 5, size=(4, n, m))
    params = sliding_mode.Params(lam=lam, gamma=gamma, m1=m1, m2=m2, switching=switching, phi=0.7)
    code = K.SIGN if switching == "sign" else K.SATURATION
    V, Ta, T, qa, qa_dot, s, _, x = _stage(K.SMC, (lam, gamma, m1, m2), n, m, M, Mdot, rng, code, 0.7)
    D = Decomposition(M, Mdot)
    out = sliding_mode.compute(0.0, State(x["q"], x["qdot"], qa, D.S(x["qdot"])), x["ref"],
                               GroupModel(D, x["h"], x["qdot"]), params)
    scale = np.abs(out.Ta).max()
    np.testing.assert_allclose(s, out.s, atol=1e-12)
    np.testing.assert_allclose(Ta, out.Ta, atol=1e-12 * scale)
    np.testing.assert_allclose(T, D.S_T(out.Ta), atol=1e-12 * scale)
    assert V == pytest.approx(out.V, rel=1e-12)


def test_unhealthy():
    ok = np.ones(3)
    assert not K.unhealthy(ok, ok, ok, 1e8)
    assert K.unhealthy(ok, np.array([np.nan]), ok, 1e8)
    assert K.unhealthy(ok, ok, np.array([2e8]), 1e8)
    assert K.unhealthy(np.array([-np.inf]), ok, ok, 1e8)


def _compiled(result):
    """Asserts that ``result`` ran on the compiled callback, naming the cause when it did not."""
    assert result.control_path == "compiled", f"the run took the Python callback: {result.control_path_reason}"


def test_native_callback_is_available_on_this_mujoco():
    """The native callback locates mjData.time at run time (formation_mj.simulation._native); on the
    MuJoCo installed here it must, or every covered run silently costs 3-5x."""
    import mujoco

    from formation_mj.simulation import _native
    from formation_mj.model.agents import ASSETS_DIR
    from formation_mj.model.builder import build

    model, _, _ = build(ASSETS_DIR / "point_mass.xml", 2)
    ok, reason = _native.available(model, mujoco.MjData(model))
    assert ok, f"mujoco {mujoco.__version__}: {reason}"


@pytest.mark.parametrize("changes", [
    {}, {"sim": {"control": "sampled", "control_period": 0.05}}, {"output": {"log_every": 5}},
    {"controller": {"kind": "sliding_mode", "lambda": 2.0, "gamma": 200.0, "m1": 120.0, "switching": "sign",
                    "_replace": True}},
    {"sim": {"integrator": "Euler"}}, {"sim": {"integrator": "implicitfast"}},
], ids=["ct", "sampled", "log_every", "smc-sign", "euler", "implicitfast"])
def test_native_and_python_callbacks_give_bit_identical_runs(changes):
    import formation_mj
    from conftest import seed
    from formation_mj import controllers
    from formation_mj.simulation.sim import simulate

    sc = formation_mj.scenario_from_dict(seed(duration=4.0, **changes))
    plant = formation_mj.build_plant(sc)
    kw = dict(controller=controllers.get(sc.controller), params=sc.controller_params, reference=sc.reference,
              estimate=None, q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities, duration=sc.duration,
              control=sc.sim.control, control_period=sc.sim.control_period, log_every=sc.output.log_every)
    a = simulate(plant.model, plant.layout, native=True, **kw)
    b = simulate(plant.model, plant.layout, native=False, **kw)
    _compiled(a)
    assert b.control_path == "python"
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)


TENDON_AGENT = """<mujoco model="tendon_agent">
  <worldbody>
    <body name="body" pos="0 0 0.3" gravcomp="0.3">
      <joint name="x" type="slide" axis="1 0 0" damping="{damping}" springref="0.4" stiffness="1.2"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0.2"/>
      <geom name="shell" type="sphere" size="0.3" mass="1"/>
      <site name="s1" pos="0 0 0"/>
    </body>
    <site name="anchor" pos="0.5 0.5 0.3"/>
  </worldbody>
  <tendon>
    <fixed name="t" stiffness="{k_fixed}" damping="0.5" springlength="0.2">
      <joint joint="x" coef="1"/><joint joint="y" coef="-0.5"/>
    </fixed>
    <spatial name="sp" stiffness="{k_spatial}" damping="0.3" springlength="0.1">
      <site site="s1"/><site site="anchor"/>
    </spatial>
  </tendon>
  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
  </actuator>
</mujoco>
"""
SMC_SAT = {"kind": "sliding_mode", "lambda": 2.0, "gamma": 200.0, "m1": 120.0, "switching": "saturation",
           "boundary_layer": 1.0, "_replace": True}


@pytest.mark.parametrize("changes", [
    {"estimate": {"masses": [37, 24, 35, 9]}},
    {"estimate": {"masses": [37, 24, 35, 9]}, "controller": SMC_SAT},
    {"estimate": {"masses": [37, 24, 35, 9]}, "sim": {"control": "sampled", "control_period": 0.05}},
    {"agents": {"model": "damped_geared", "count": 4, "masses": [2.0, 1.0, 3.0, 0.5],
                "initial_positions": [[0, 0], [-2, -1], [-3, 2], [-1, 3]], "_replace": True},
     "estimate": {"masses": [2.5, 0.8, 3.3, 0.4]}, "controller": SMC_SAT},
    {"agents": {"model": "TMP/tendon_agent.xml", "count": 4, "masses": [2.0, 1.0, 3.0, 0.5],
                "initial_positions": [[0, 0], [-2, -1], [-3, 2], [-1, 3]], "_replace": True},
     "estimate": {"model": "TMP/tendon_agent_estimate.xml", "masses": [2.5, 0.8, 3.3, 0.4]}, "controller": SMC_SAT},
], ids=["ct", "smc-sat", "sampled", "damped-geared-smc", "tendons-other-file"])
def test_native_callback_evaluates_an_estimate_model_like_the_python_one(changes, monkeypatch, tmp_path):
    """With a (constant-inertia) estimate model the native callback calls mj_fwdPosition and
    mj_fwdVelocity of the estimate itself, as ModelTerms.evaluate does: the run goes through the
    compiled step loop and is bit-identical to the Python callback's. damped_geared: the
    estimate's passive forces (damping, springs) depend on the stage's state and its actuator
    map is not the identity. tendons: the estimate is another file whose spring forces need
    the tendon lengths of mj_fwdPosition (a fixed and a spatial tendon) and gravity
    compensation; a skipped or stale position pass changes the run."""
    import formation_mj
    from conftest import seed
    from formation_mj.simulation.runner import build_estimate
    from formation_mj.simulation.sim import simulate

    for name, k_fixed, k_spatial, damping in (("tendon_agent", 3.0, 0.8, 0.7), ("tendon_agent_estimate", 4.5, 1.3, 1.1)):
        (tmp_path / f"{name}.xml").write_text(TENDON_AGENT.format(k_fixed=k_fixed, k_spatial=k_spatial, damping=damping))
    changes = copy.deepcopy(changes)  # (seed pops "_replace")
    for section in ("agents", "estimate"):
        if "TMP/" in changes.get(section, {}).get("model", ""):
            changes[section]["model"] = changes[section]["model"].replace("TMP", str(tmp_path))
    changes.setdefault("sim", {})["gravity"] = [0.3, -0.2, -9.81]  # the estimate's bias is m^ g: not zero
    sc = formation_mj.scenario_from_dict(seed(duration=6.0, **changes))
    plant = formation_mj.build_plant(sc)
    kw = _sim_kwargs(sc)
    calls = []
    real = K.step_loop

    def spy(*a):
        calls.append(a[5] - a[4])
        return real(*a)

    monkeypatch.setattr(K, "step_loop", spy)
    a = simulate(plant.model, plant.layout, native=True, **{**kw, "estimate": build_estimate(sc)})
    _compiled(a)
    assert sum(calls) == 599  # every step but the first ran compiled
    calls.clear()
    b = simulate(plant.model, plant.layout, native=False, **{**kw, "estimate": build_estimate(sc)})
    assert sum(calls) == 0
    assert a.diverged is None and np.abs(a.e).max() > 1e-3  # a wrong model: the error is not round-off
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)
    # and the estimate is what the controller used: the exact model gives another run
    c = simulate(plant.model, plant.layout, native=True, **kw)
    assert not np.array_equal(c.T, a.T)


DISTURBANCES = [{"kind": "sinusoid", "agents": [2], "amplitude": [40.0, 25.0], "omega": [0.8, 1.3]},
                {"kind": "random", "sigma": [8.0, 8.0], "bandwidth": 1.0},
                {"kind": "kick", "agents": [0], "impulse": [60.0, -30.0], "time": 1.3},
                {"kind": "constant", "agents": [1, 3], "force": [5.0, -2.0], "start": 2.0, "end": 4.0}]


@pytest.mark.parametrize("belief", ["unknown", 0.5, "known"])
@pytest.mark.parametrize("estimate", [None, {"masses": [37, 24, 35, 9]}], ids=["exact", "estimate"])
@pytest.mark.parametrize("sim", [{}, {"control": "sampled", "control_period": 0.05}], ids=["continuous", "sampled"])
def test_native_callback_applies_disturbances_like_the_python_one(belief, estimate, sim, monkeypatch):
    """Disturbances on the native path: F(t) read from a table sampled in the reference's
    chunks and written to qfrc_applied at every stage, F^ = belief F folded into the law's
    terms exactly as the Python callback folds them (h - (passive + F^) for the exact model,
    (bias^ - passive^) - F^ for an estimate): the runs are bit-identical, through the compiled
    step loop, and a run with a 4-step reference chunk (a table reloaded 150 times) too."""
    import formation_mj
    from conftest import seed
    from formation_mj.simulation import sim as sim_mod
    from formation_mj.simulation.runner import build_estimate
    from formation_mj.simulation.sim import simulate

    extra = {"estimate": {**(estimate or {}), "disturbance": belief}}
    sc = formation_mj.scenario_from_dict(seed(duration=6.0, disturbances=copy.deepcopy(DISTURBANCES),
                                              sim=dict(sim), **copy.deepcopy(extra)))
    plant = formation_mj.build_plant(sc)
    kw = {**_sim_kwargs(sc), "disturbances": sc.disturbances, "disturbance_belief": sc.estimate.disturbance}
    calls = []
    real = K.step_loop
    monkeypatch.setattr(K, "step_loop", lambda *a: calls.append(a[5] - a[4]) or real(*a))
    runs = {}
    for native in (True, False):
        calls.clear()
        runs[native] = simulate(plant.model, plant.layout, native=native, **{**kw, "estimate": build_estimate(sc)})
        if native:
            _compiled(runs[native])
        assert sum(calls) == (599 if native else 0)
    a, b = runs[True], runs[False]
    assert a.diverged is None
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)
    undisturbed = simulate(plant.model, plant.layout, **{**kw, "disturbances": None, "estimate": build_estimate(sc)})
    # the forces reached the plant (known to an exact model, they are cancelled: T changes, q not)
    assert np.abs(undisturbed.q - a.q).max() > 1e-3 or np.abs(undisturbed.T - a.T).max() > 1.0
    # chunk boundaries every 4 steps: the table is reloaded in mid-run on both paths
    real_init = sim_mod._ReferenceTable.__init__
    monkeypatch.setattr(sim_mod._ReferenceTable, "__init__",
                        lambda self, *args, chunk=None: real_init(self, *args, chunk=4))
    c = simulate(plant.model, plant.layout, native=True, **{**kw, "estimate": build_estimate(sc)})
    d = simulate(plant.model, plant.layout, native=False, **{**kw, "estimate": build_estimate(sc)})
    for k, v in c.arrays().items():
        np.testing.assert_array_equal(v, d.arrays()[k], err_msg=k)


@pytest.mark.parametrize("changes", [{}, {"estimate": {"masses": [37, 24, 35, 9]},
                                      "disturbances": [{"kind": "sinusoid", "amplitude": [4.0, 2.5],
                                                        "omega": [0.8, 1.3]}]}], ids=["exact", "estimate-disturbed"])
def test_a_stage_time_missing_from_the_native_tables_redoes_the_run_on_the_python_path(changes, monkeypatch):
    """The native callback finds its reference (and disturbance) rows by the stage's exact
    time; a time that is not in the tables (here one table time shifted by 1e-9 s) sets the
    miss flag, and the run is redone on the Python path: the result is the Python run's."""
    import formation_mj
    from conftest import seed
    from formation_mj.simulation import sim as sim_mod
    from formation_mj.simulation.runner import build_estimate
    from formation_mj.simulation.sim import simulate

    sc = formation_mj.scenario_from_dict(seed(duration=2.0, **copy.deepcopy(changes)))
    plant = formation_mj.build_plant(sc)
    kw = {**_sim_kwargs(sc), "disturbances": sc.disturbances, "disturbance_belief": sc.estimate.disturbance}
    plain = simulate(plant.model, plant.layout, native=False, **{**kw, "estimate": build_estimate(sc)})
    made = []
    real_init = sim_mod._ReferenceTable.__init__

    def init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        made.append(self)
        if len(made) == 1:
            self.times[57] += 1e-9  # the first run's reference table only
    monkeypatch.setattr(sim_mod._ReferenceTable, "__init__", init)
    natives = []
    real_simulate = sim_mod.simulate
    monkeypatch.setattr(sim_mod, "simulate", lambda *a, **k: natives.append(k["native"]) or real_simulate(*a, **k))
    r = real_simulate(plant.model, plant.layout, native=True, **{**kw, "estimate": build_estimate(sc)})
    assert natives == [False]  # redone once, on the Python path
    for k, v in r.arrays().items():
        np.testing.assert_array_equal(v, plain.arrays()[k], err_msg=k)


def test_estimate_models_the_native_callback_cannot_evaluate_use_the_python_one(monkeypatch):
    """An estimate whose forward pass may need varying memory (contacts enabled here) is
    evaluated through the bindings, never from compiled code."""
    import mujoco

    import formation_mj
    from conftest import seed
    from formation_mj.simulation.runner import build_estimate
    from formation_mj.simulation.sim import simulate

    sc = formation_mj.scenario_from_dict(seed(duration=1.0, estimate={"masses": [37, 24, 35, 9]}))
    plant = formation_mj.build_plant(sc)
    est = build_estimate(sc)
    est.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    calls = []
    loop = K.step_loop
    monkeypatch.setattr(K, "step_loop", lambda *a: calls.append(a) or loop(*a))
    evaluations = []
    read = ModelTerms._read  # (evaluate itself is left alone: an overridden one disables the native path)
    monkeypatch.setattr(ModelTerms, "_read", lambda self, *a, **k: evaluations.append(1) or read(self, *a, **k))
    r = simulate(plant.model, plant.layout, native=True, **{**_sim_kwargs(sc), "estimate": est})
    assert r.diverged is None and not calls
    assert len(evaluations) == 1 + 4 * 100 + 1  # q_L(0), every RK4 stage, the last row's forward pass


def test_an_overridden_evaluate_is_always_called():
    """A ModelTerms subclass (or instance) with its own evaluate is the controller's model as
    written: the native callback, which would bypass it, is not used."""
    import formation_mj
    from conftest import seed
    from formation_mj.simulation.runner import build_estimate
    from formation_mj.simulation.sim import simulate

    class Offset(ModelTerms):
        calls = 0

        def evaluate(self, qpos, qvel, act=None):
            Offset.calls += 1
            terms = super().evaluate(qpos, qvel, act)
            terms.h += 5.0
            return terms

    sc = formation_mj.scenario_from_dict(seed(duration=1.0, estimate={"masses": [37, 24, 35, 9]}))
    plant = formation_mj.build_plant(sc)
    plain = build_estimate(sc)
    runs = []
    for native in (True, False):
        Offset.calls = 0
        est = Offset(plain.model, plain.layout)
        runs.append(simulate(plant.model, plant.layout, native=native, **{**_sim_kwargs(sc), "estimate": est}))
        assert Offset.calls == 1 + 4 * 100 + 1
    for k, v in runs[0].arrays().items():
        np.testing.assert_array_equal(v, runs[1].arrays()[k], err_msg=k)
    exact = simulate(plant.model, plant.layout, **{**_sim_kwargs(sc), "estimate": plain})
    assert np.abs(exact.T - runs[0].T).max() > 1.0  # the offset is in the controller's h


def test_diagonal_inertia_pass_equals_the_general_one():
    """The diag flag (point masses) reads only the blocks' diagonals: same T to round-off; the
    identity-map and uniform-gain flags change nothing but what is read and written."""
    rng = np.random.default_rng(5)
    n, m = 6, 2
    M = rng.uniform(1, 40, size=(n, 1, 1)) * np.eye(m)
    phi, Ms_inv = np.empty((n, m, m)), np.empty((m, m))
    K.phi_of(M, phi, Ms_inv)
    q, qdot, h = rng.normal(size=(3, n, m))
    ref = rng.normal(size=(3, n, m))
    kp, kv = rng.uniform(1, 20, size=(2, n, m))
    kp[2:], kv[2:] = kp[1], kv[1]  # E rows share gains (flag 4), L has its own
    zero = np.zeros((n, m))
    outs = []
    work = np.zeros((9, n, m))  # (scratch..., zeros, diag(phi), diag(M)) as sim packs it
    work[7] = np.diagonal(phi, axis1=1, axis2=2)
    work[8] = np.diagonal(M, axis1=1, axis2=2)
    for diag in (0, 1, 3, 7):  # flag bits: 1 diagonal, 2 identity actuator map (ctrl = T), 4 uniform E gains
        ctrl = np.zeros(n * m + m)
        T = np.zeros((n, m))
        K.law_stage(K.CT, q, qdot, rng.normal(size=m) * 0 + 1.0, np.arange(m), h, zero, M, phi, np.zeros((n, m, m)),
                    np.zeros((1, 1, 1)), False, diag, ref, kp, kv, zero, zero, 0, 1.0, np.arange(n * m).reshape(n, m),
                    np.tile(np.arange(m), (n, 1)), np.ones((n, m)), np.arange(n * m, n * m + m), True, True, True,
                    ctrl, np.zeros((n, m)), T, np.zeros((n, m)), np.zeros((n, m)), np.zeros((n, m)), work)
        outs.append(T.copy())
        np.testing.assert_array_equal(ctrl[:n * m], T.ravel())
    np.testing.assert_allclose(outs[1], outs[0], rtol=1e-14, atol=1e-12)
    np.testing.assert_array_equal(outs[2], outs[1])
    np.testing.assert_array_equal(outs[3], outs[1])


# ---- the compiled step loop and the other direct calls into MuJoCo's C API ---------------------
def _sim_kwargs(sc):
    from formation_mj import controllers

    return dict(controller=controllers.get(sc.controller), params=sc.controller_params, reference=sc.reference,
                estimate=None, q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities,
                duration=sc.duration, control=sc.sim.control, control_period=sc.sim.control_period,
                log_every=sc.output.log_every)


def test_compiled_step_loop_is_available_and_used(monkeypatch):
    """The native path steps in compiled code (mj_step called directly): the layout probe finds
    mj_step and the warning / contact counters in this MuJoCo, and a run goes through it."""
    import mujoco

    import formation_mj
    from conftest import seed
    from formation_mj.simulation import _native
    from formation_mj.simulation.sim import simulate

    sc = formation_mj.scenario_from_dict(seed(duration=1.0))
    plant = formation_mj.build_plant(sc)
    d = mujoco.MjData(plant.model)
    lay = _native.loop_layout(d)
    assert lay is not None
    # the probed words are the live counters
    d.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)].number = 41
    d.ncon = 3
    assert lay["ints"][lay["warning"][int(mujoco.mjtWarning.mjWARN_BADQACC)]] == 41
    assert lay["ints"][lay["ncon"]] == 3
    calls = []
    real = K.step_loop

    def spy(*a):
        calls.append((a[4], a[5]))
        return real(*a)

    monkeypatch.setattr(K, "step_loop", spy)
    r = simulate(plant.model, plant.layout, **_sim_kwargs(sc))
    assert r.diverged is None and len(r.t) == 101
    calls = [c for c in calls if c[1] > c[0]]  # (the warm-up call steps nothing)
    assert calls and calls[0][0] == 1 and calls[-1][1] == 100  # step 0 via the bindings, 1..99 compiled


def test_compiled_loop_stops_on_divergence_like_the_python_loop():
    """A run that blows up (huge gains for the timestep): same divergence time and reason, same
    truncated arrays, with the compiled step loop and with the Python one."""
    import formation_mj
    from conftest import seed
    from formation_mj.simulation.sim import simulate

    sc = formation_mj.scenario_from_dict(seed(duration=5.0))
    plant = formation_mj.build_plant(sc)
    kw = _sim_kwargs(sc)
    p = sc.controller_params
    kw["params"] = type(p)(**{**p.__dict__, "kp": p.kp * 1e6, "kv": p.kv * 1e3})  # unstable at dt = 0.01
    a = simulate(plant.model, plant.layout, native=True, **kw)
    b = simulate(plant.model, plant.layout, native=False, **kw)
    assert a.diverged is not None and a.diverged == b.diverged
    assert len(a.t) < 501
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)


def test_compiled_loop_counts_contacts_like_the_python_loop():
    import formation_mj
    from conftest import seed
    from formation_mj.simulation.sim import simulate
    from test_contacts import CROSS

    d = seed(**{k: (dict(v) if isinstance(v, dict) else v) for k, v in CROSS.items()})
    d["sim"]["contacts"] = True
    sc = formation_mj.scenario_from_dict(d)
    plant = formation_mj.build_plant(sc)
    a = simulate(plant.model, plant.layout, native=True, **_sim_kwargs(sc))
    b = simulate(plant.model, plant.layout, native=False, **_sim_kwargs(sc))
    assert a.collisions["steps"] > 0 and a.collisions == b.collisions
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)


def test_compiled_kinematics_pass_equals_mujoco_from_python():
    """recording._kinematics (mj_kinematics called from compiled code) against the bindings."""
    import mujoco

    from formation_mj.sinks import recording
    from formation_mj.model.agents import ASSETS_DIR
    from formation_mj.model.builder import build

    model, layout, _ = build(ASSETS_DIR / "planar_body_offset.xml", 3)
    rng = np.random.default_rng(2)
    q = rng.normal(size=(7, 3, 3))
    rows = np.array([0, 3, 6])
    ids = np.arange(model.ngeom)
    roots = np.array([b[0] for b in layout.body_ids])
    gpos, gmat, rpos = recording._kinematics(model, mujoco.MjData(model), q, rows, ids, roots)
    d = mujoco.MjData(model)
    for f, k in enumerate(rows):
        d.qpos[:] = q[k].ravel()
        mujoco.mj_kinematics(model, d)
        np.testing.assert_array_equal(gpos[f], d.geom_xpos[ids])
        np.testing.assert_array_equal(gmat[f], d.geom_xmat[ids])
        np.testing.assert_array_equal(rpos[f], d.xpos[roots])


def test_min_pair_distance_equals_brute_force():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(30, 9, 2))
    diff = p[:, :, None, :] - p[:, None, :, :]
    dist = np.sqrt((diff ** 2).sum(axis=-1))
    iu = np.triu_indices(9, 1)
    np.testing.assert_allclose(K.min_pair_distance(p), dist[:, iu[0], iu[1]].min(axis=1), rtol=1e-15)


def _subprocess(code: str, cwd):
    """Runs ``code`` in a fresh interpreter with the tests importable, in ``cwd`` (a temporary
    folder: MuJoCo writes MUJOCO_LOG.TXT into the working directory on some warnings)."""
    import subprocess
    import sys
    from pathlib import Path

    tests = Path(__file__).resolve().parent
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd,
                          env={**__import__("os").environ, "PYTHONPATH": str(tests)}, timeout=300)


def test_a_mujoco_error_in_the_native_path_raises_instead_of_ending_the_process(tmp_path):
    """MuJoCo errors (here: the arena too small for the contacts) must come out as
    mujoco.FatalError on every path; a direct C call of mj_step would end the process.

    The arena is sized just below what the whole run needs and above what its first forward
    pass needs, both found by bisection on this MuJoCo (arena use differs between releases: 4.1
    needs less than 4.0), so the error comes while stepping, after the callback is installed."""
    code = """
import mujoco, formation_mj, formation_mj.model.builder as B
from conftest import seed
from test_contacts import CROSS
from test_kernels import _sim_kwargs
from formation_mj.simulation.sim import simulate
d = seed(**{k: (dict(v) if isinstance(v, dict) else v) for k, v in CROSS.items()})
d["sim"]["contacts"] = True
sc = formation_mj.scenario_from_dict(d)
orig = B.compile_spec
def plant_with(memory):
    def small(spec):
        spec.memory = memory
        return orig(spec)
    B.compile_spec = small
    try:
        return formation_mj.build_plant(sc)
    finally:
        B.compile_spec = orig
from formation_mj.errors import ModelError
def forward_fits(memory):
    try:
        plant = plant_with(memory)
        mujoco.mj_forward(plant.model, mujoco.MjData(plant.model))
        return True
    except (mujoco.FatalError, ModelError):
        return False
def run_fits(memory):
    try:
        plant = plant_with(memory)
        simulate(plant.model, plant.layout, native=False, **_sim_kwargs(sc))
        return True
    except (mujoco.FatalError, ModelError):
        return False
def smallest(fits, lo=256, hi=1 << 16):
    while hi - lo > 8:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return hi
first, whole = smallest(forward_fits), smallest(run_fits)
assert first < whole - 8, (first, whole)
plant = plant_with(whole - 8)
try:
    r = simulate(plant.model, plant.layout, native=True, **_sim_kwargs(sc))
    print("NO ERROR", r.control_path)
except mujoco.FatalError as exc:
    print("RAISED", exc)
"""
    p = _subprocess(code, tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "RAISED" in p.stdout, p.stdout


def test_mujoco_auto_reset_is_a_divergence_on_the_native_path_too(tmp_path):
    """A bad qacc makes MuJoCo reset the data (its time goes back to 0, so the native callback
    finds no reference row for the rest of that step and leaves ctrl alone): the run must stop
    as diverged, as on the Python path (same time and kind; MuJoCo's message may name a
    different quantity), not be repeated as a table miss, and not crash."""
    code = """
import formation_mj
from conftest import seed
from test_kernels import _sim_kwargs
from formation_mj.simulation.sim import simulate
d = seed(duration=2.0)
d["agents"]["masses"] = [1e-3] * 4
sc = formation_mj.scenario_from_dict(d)
plant = formation_mj.build_plant(sc)
kw = _sim_kwargs(sc)
p = sc.controller_params
kw["params"] = type(p)(kp=p.kp * 1e10, kv=p.kv * 0)
a = simulate(plant.model, plant.layout, native=True, **kw)
b = simulate(plant.model, plant.layout, native=False, **kw)
same = a.diverged[0] == b.diverged[0] and a.diverged[1].split(":")[0] == b.diverged[1].split(":")[0]
print("DIVERGED", same, a.diverged is not None, len(a.t) == len(b.t))
"""
    p = _subprocess(code, tmp_path)
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    assert "DIVERGED True True True" in p.stdout, p.stdout
