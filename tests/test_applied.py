"""Result.T_applied: the joint forces MuJoCo's actuators applied, against the law's commanded T.

Each run's T_applied is checked bit for bit against an independent replay: the recorded row's
state and ctrl set in a fresh MjData and ``mj_forward`` (MuJoCo's own ``qfrc_actuator``).
Bit-equal means equal bytes (``tobytes``), signed zeros included: the numpy path repeats
MuJoCo's floating-point operations in MuJoCo's order (formation_mj.maths.actuation), it does
not approximate them.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco
import numpy as np
import pytest

import formation_mj
from formation_mj.maths.actuation import MJ_MAXVAL, applied_forces, differing, joint_force_limits, uniform_limit
from formation_mj.model.builder import build
from formation_mj.mujoco_warnings import captured
from formation_mj.simulation import applied
from conftest import ROOT, seed


def _suite() -> Path:
    """dm_control's suite folder, found without importing dm_control (its MJCF files only)."""
    spec = importlib.util.find_spec("dm_control")
    if spec is None:
        pytest.fail("dm-control is not installed: it is in the test extra (pip install -e '.[test]')")
    return Path(spec.submodule_search_locations[0]) / "suite"


def _run(d):
    sc = d if isinstance(d, formation_mj.Scenario) else formation_mj.scenario_from_dict(d)
    plant = formation_mj.build_plant(sc)
    return sc, plant, formation_mj.run(sc, plant=plant)


def _forward(model, layout, q, qvel, u) -> np.ndarray:
    """qfrc_actuator of the agents' DOFs after mj_forward of each row (N, n, m), in a fresh MjData."""
    d = mujoco.MjData(model)
    out = np.empty(q.shape)
    with captured():
        for k in range(len(q)):
            d.qpos[layout.qpos_adr.ravel()] = q[k].ravel()
            d.qvel[layout.dof_adr.ravel()] = qvel[k].ravel()
            d.ctrl[layout.act_adr.ravel()] = u[k].ravel()
            mujoco.mj_forward(model, d)
            out[k] = d.qfrc_actuator[layout.dof_adr.ravel()].reshape(q.shape[1:])
    return out


def _assert_bits(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype == np.float64
    if a.tobytes() != b.tobytes():
        where = np.argwhere(a.view(np.int64) != b.view(np.int64))
        raise AssertionError(f"{len(where)} elements differ, first at {where[0]}: {a[tuple(where[0])]!r} "
                             f"vs {b[tuple(where[0])]!r}")


def _replayed(plant, r) -> np.ndarray:
    return _forward(plant.model, plant.layout, r.q, r.qvel, r.u)


# ----------------------------------------------------------------------------- saturating runs
def test_actuator_limits_scenario_applies_at_most_the_limit_bit_for_bit_as_mujoco():
    sc, plant, r = _run(formation_mj.load_scenario(ROOT / "scenarios" / "actuator_limits.toml"))
    assert r._derive.applied.how == "numpy" and r.control_path == "compiled"
    Ta = r.T_applied
    _assert_bits(Ta, _replayed(plant, r))
    assert np.abs(r.T).max() > 1000.0  # the law asks for kN at the formation changes ...
    assert np.abs(Ta).max() == 150.0  # ... and each DOF gets 150 N at most: force_limits
    diff = differing(r.T, Ta)
    assert 0.05 < diff["fraction"] < 1 and diff["max_abs"] > 1000.0
    # the rows that do not saturate get the commanded force exactly (unit gain and gear)
    inside = (np.abs(r.T) < 150.0).all(axis=(1, 2))
    assert inside.any()
    _assert_bits(Ta[inside], r.T[inside])


def _pendulums(**controller) -> dict:
    return {"name": "pendulums", "duration": 5.0,
            "sim": {"timestep": 0.01, "integrator": "RK4", "control": "continuous", "gravity": [0, 0, -9.81]},
            "agents": {"model": str(_suite() / "pendulum.xml"), "count": 3,
                       "initial_positions": [[0.0], [0.3], [-0.4]]},
            "average": {"kind": "polynomial", "coefficients": [[1.0, 0.05]]},
            "formation": {"initial": [[0.5], [-0.5]]},
            "controller": controller or {"kind": "computed_torque", "kp": 20.0, "kv": 8.0}}


@pytest.mark.parametrize("native", [True, False])
def test_dm_control_pendulums_saturate_and_get_plus_minus_one_newton_metre(native, monkeypatch):
    """dm_control's pendulum: a motor with ctrlrange +-1, gear 1. Held at q_L = 1 rad against
    gravity (1 kg at 0.5 m: 4.1 N m), the law asks for up to 35 N m at every row; MuJoCo applies
    +-1. Both control paths (compiled and Python) record ctrl the same way."""
    if not native:
        from formation_mj.simulation import runner, sim

        monkeypatch.setattr(runner, "simulate", lambda *a, **k: sim.simulate(*a, **{**k, "native": False}))
    sc, plant, r = _run(_pendulums())
    assert r.control_path == ("compiled" if native else "python")
    Ta = r.T_applied
    _assert_bits(Ta, _replayed(plant, r))
    assert np.abs(Ta).max() == 1.0 and np.abs(r.T).max() > 30.0
    assert differing(r.T, Ta)["fraction"] == 1.0


def test_sliding_mode_sign_law_saturates_on_the_pendulums_too():
    sc, plant, r = _run(_pendulums(kind="sliding_mode", **{"lambda": 2.0, "gamma": 5.0, "m1": 3.0, "switching": "sign"}))
    _assert_bits(r.T_applied, _replayed(plant, r))
    assert np.abs(r.T_applied).max() == 1.0


# ----------------------------------------------------------------------------- unlimited runs
def test_unlimited_unit_gain_run_applies_exactly_the_commanded_forces():
    """Point masses, gain 1, gear 1, no limits: ctrl = T and MuJoCo applies 1 * (1 * T) + 0.0,
    which is T itself (no rounding happens), so T_applied == T exactly."""
    _, plant, r = _run(seed(duration=5.0))
    _assert_bits(r.T_applied, _replayed(plant, r))
    np.testing.assert_array_equal(r.T_applied, r.T)
    assert differing(r.T, r.T_applied) == {"rows": 0, "fraction": 0.0, "max_abs": 0.0}


def test_unlimited_geared_run_applies_the_commanded_forces_to_round_off():
    """damped_geared: gears -2.5 and 4. The law writes ctrl = T / gear (one rounding, at most half
    an ulp) and MuJoCo applies gear * ctrl (another half ulp): |T_applied - T| <= eps |T| (eps =
    2.2e-16, the two half-ulp roundings), and that is all. Measured: 4.6 % of the elements differ
    from T, by at most 0.8 eps relative; the report does not call that a difference
    (formation_mj.maths.actuation.ROUNDOFF, 1e-12 relative)."""
    _, plant, r = _run(seed(duration=5.0, agents={"model": "damped_geared"}))
    Ta = r.T_applied
    _assert_bits(Ta, _replayed(plant, r))
    eps = np.finfo(float).eps
    assert (np.abs(Ta - r.T) <= eps * np.abs(r.T)).all()
    assert (Ta != r.T).any()  # (the round-off is real: T_applied is not T's copy)
    assert differing(r.T, Ta)["rows"] == 0


# ----------------------------------------------------------------------------- force limits
FORCE_LIMITED = """<mujoco model="force_limited">
  <worldbody>
    <body name="body">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0" actuatorfrcrange="-20 20"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom type="sphere" size="0.2" mass="2"/>
    </body>
  </worldbody>
  <actuator>
    <general name="fx" joint="x" gainprm="1.7" gear="2.5" forcerange="-30 30" forcelimited="true"/>
    <motor name="fy" joint="y" gear="0.8" ctrlrange="-40 40"/>
    <general name="fz" joint="z" gainprm="0.3" gear="-3" ctrlrange="-50 50" forcerange="-12 9"/>
  </actuator>
</mujoco>
"""


def _force_limited(tmp_path) -> Path:
    p = tmp_path / "force_limited.xml"
    p.write_text(FORCE_LIMITED)
    return p


def test_forcerange_and_actuatorfrcrange_limits_bit_for_bit(tmp_path):
    """ctrlrange, forcerange (asymmetric, with a negative gear) and a joint's actuatorfrcrange,
    gains and gears other than one: a run of three agents against mj_forward."""
    path = _force_limited(tmp_path)
    d = seed(duration=4.0, agents={"model": str(path), "count": 3, "masses": [2.0, 3.0, 4.0],
                                   "initial_positions": [[0, 0, 0], [-2, -1, 1], [-3, 2, -1]]},
             average={"kind": "polynomial", "coefficients": [[0, 0, 0.05], [0, 0, 0.05], [0, 0.1, 0]]},
             formation={"_replace": True, "initial": [[0, 10, 1], [5, 0, -2]]})
    sc, plant, r = _run(d)
    assert r._derive.applied.how == "numpy"
    Ta = r.T_applied
    _assert_bits(Ta, _replayed(plant, r))
    assert Ta[..., 0].min() >= -30 * 2.5 and Ta[..., 0].max() <= 30 * 2.5  # forcerange x gear
    assert np.abs(Ta[..., 1]).max() == 20.0  # the joint's actuatorfrcrange, tighter than 40 * 0.8
    assert Ta[..., 2].min() >= -27.0 and Ta[..., 2].max() <= 36.0  # gear -3 turns [-12, 9] round
    assert differing(r.T, Ta)["fraction"] > 0.2


def test_random_ctrl_at_the_limits_huge_and_nan_bit_for_bit(tmp_path):
    """The numpy path against mj_forward on ctrl a run would rarely give: at the bounds, just
    outside, signed zeros, beyond MuJoCo's 1e10 (a "bad" ctrl zeroes every ctrl of the step) and
    NaN."""
    model, layout, _ = build(_force_limited(tmp_path), 4)
    rng = np.random.default_rng(7)
    special = np.array([0.0, -0.0, 40.0, -40.0, 50.0, 40.000000000000007, 1e10, -1e10, 1.0000000000000002e10,
                        np.nan, 17.6470588235294, -17.6470588235294, 1e-320, -1e-320])
    u = np.where(rng.random((400, 4, 3)) < 0.3, rng.choice(special, (400, 4, 3)), rng.normal(0, 60, (400, 4, 3)))
    u[:5] = rng.normal(0, 60, (5, 4, 3))  # (some rows without bad values at all)
    q = rng.normal(0, 1, u.shape)
    qvel = rng.normal(0, 1, u.shape)
    assert applied.simple_gap(model, layout) is None
    mine = applied_forces(u, **applied.tables(model, layout))
    _assert_bits(mine, _forward(model, layout, q, qvel, u))
    bad = ~(np.abs(np.clip(u, -50, 50)) <= MJ_MAXVAL)
    assert bad.any(axis=(1, 2)).sum() > 10 and (mine[bad.any(axis=(1, 2))] == 0).all()


def test_joint_force_limits_are_the_forces_the_largest_ctrl_gives(tmp_path):
    """The reachable joint forces of FORCE_LIMITED (forcerange x gear; the joint's
    actuatorfrcrange tighter than ctrlrange x gear; a negative gear turning [-12, 9] round) are
    what applied_forces gives for ctrl of +-1e9 (inside mjMAXVAL, beyond every ctrlrange), and
    random ctrl never leaves them."""
    model, layout, _ = build(_force_limited(tmp_path), 2)
    kw = applied.tables(model, layout)
    limits = joint_force_limits(**kw)
    np.testing.assert_array_equal(limits, [[[-75.0, 75.0], [-20.0, 20.0], [-27.0, 36.0]]] * 2)
    ends = applied_forces(np.array([np.full((2, 3), 1e9), np.full((2, 3), -1e9)]), **kw)
    np.testing.assert_array_equal(ends.min(axis=0), limits[..., 0])
    np.testing.assert_array_equal(ends.max(axis=0), limits[..., 1])
    forces = applied_forces(np.random.default_rng(3).normal(0, 80, (500, 2, 3)), **kw)
    assert (forces >= limits[..., 0]).all() and (forces <= limits[..., 1]).all()
    assert uniform_limit(limits) is None  # (three different ranges: no one pair of lines)
    assert uniform_limit(limits[:, 1:2]) == (-20.0, 20.0)


def test_joint_force_limits_by_hand_and_unlimited_or_undriven_dofs():
    inf = np.inf
    kw = dict(act_dof=np.array([[1, 0], [1, 0]]), gain=np.array([[2.0, 1.0], [2.0, 0.0]]),
              gear=np.array([[1.0, -3.0], [1.0, -3.0]]),
              ctrl_range=np.array([[[-1, 1], [-inf, inf]], [[-1, 1], [-inf, inf]]], dtype=float),
              force_range=np.array([[[-inf, inf], [-5, 4]], [[-inf, inf], [-inf, inf]]], dtype=float),
              joint_range=np.array([[[-inf, inf], [-inf, inf]], [[-10, 10], [-1.5, 1.5]]], dtype=float), m=2)
    # agent 0: DOF 1 = 1 * 2 * [-1, 1]; DOF 0 = -3 * clip(1 * [-inf, inf], -5, 4) = [-12, 15]
    # agent 1: DOF 1 = clip(2 * [-1, 1], -1.5, 1.5); DOF 0: a zero gain applies nothing (0, not 0 * inf)
    np.testing.assert_array_equal(joint_force_limits(**kw), [[[-12, 15], [-2, 2]], [[0, 0], [-1.5, 1.5]]])
    free = {**kw, "force_range": np.full((2, 2, 2), [-inf, inf]), "gain": np.ones((2, 2))}
    free["joint_range"] = np.full((2, 2, 2), [-inf, inf])
    assert np.isinf(joint_force_limits(**free)[:, 0]).all()  # an unlimited ctrl: an unlimited force
    assert uniform_limit(joint_force_limits(**free)) is None
    three = {**kw, "m": 3, "joint_range": np.full((2, 3, 2), [-inf, inf])}
    assert (joint_force_limits(**three)[:, 2] == 0).all()  # a DOF no actuator drives


# ----------------------------------------------------------------------------- the replay path
BIASED = """<mujoco model="biased">
  <worldbody>
    <body name="body">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom type="sphere" size="0.2" mass="1"/>
    </body>
  </worldbody>
  <actuator>
    <general name="fx" joint="x" ctrlrange="-100 100" biastype="affine" biasprm="0 0 0"/>
    <motor name="fy" joint="y" gear="2" ctrlrange="-30 30"/>
  </actuator>
</mujoco>
"""


def test_an_actuator_with_a_bias_type_is_replayed_through_mujoco(tmp_path):
    """An affine bias (zero here, which agents accept) is not the simple kind: T_applied comes
    from MuJoCo's own forward stages, and equals mj_forward's qfrc_actuator bit for bit."""
    p = tmp_path / "biased.xml"
    p.write_text(BIASED)
    sc, plant, r = _run(seed(duration=3.0, agents={"model": str(p)}))
    assert r._derive.applied.how == "replay: an agent actuator has a bias"
    Ta = r.T_applied
    _assert_bits(Ta, _replayed(plant, r))
    assert np.abs(Ta[..., 0]).max() == 100.0 and np.abs(Ta[..., 1]).max() == 60.0


# ----------------------------------------------------------------------------- numpy alone
def test_applied_forces_by_hand():
    """Two agents, two DOFs, actuators in the reverse DOF order; no MuJoCo."""
    inf = np.inf
    kw = dict(act_dof=np.array([[1, 0], [1, 0]]), gain=np.array([[2.0, 1.0], [2.0, 1.0]]),
              gear=np.array([[1.0, -3.0], [1.0, -3.0]]),
              ctrl_range=np.array([[[-1, 1], [-inf, inf]], [[-1, 1], [-inf, inf]]], dtype=float),
              force_range=np.array([[[-inf, inf], [-5, 4]], [[-inf, inf], [-5, 4]]], dtype=float),
              joint_range=np.array([[[-inf, inf], [-inf, inf]], [[-10, 10], [-1.5, 1.5]]], dtype=float), m=2)
    u = np.array([[[0.5, 2.0], [3.0, -7.0]]])
    out = applied_forces(u, **kw)
    # agent 0: DOF 1 = 1 * (2 * 0.5) = 1; DOF 0 = -3 * clip(1 * 2, -5, 4) = -6
    # agent 1: DOF 1 = clip(1 * 2 * clip(3, -1, 1), -1.5, 1.5) = 1.5; DOF 0 = -3 * clip(-7, -5, 4) = 15 -> 10
    np.testing.assert_array_equal(out, [[[-6.0, 1.0], [10.0, 1.5]]])
    nan = applied_forces(np.array([[[0.5, np.nan], [3.0, -7.0]]]), **kw)
    assert (nan == 0).all() and not np.signbit(nan).any()  # a bad ctrl zeroes the whole step, +0.0
    with pytest.raises(ValueError, match="gear must be"):
        applied_forces(u, **{**kw, "gear": np.ones(2)})


# ----------------------------------------------------------------------------- what the run says
def test_metrics_and_console_say_when_the_applied_forces_differed():
    from formation_mj.sinks.metrics import table

    sc, plant, r = _run(formation_mj.load_scenario(ROOT / "scenarios" / "actuator_limits.toml"))
    m = formation_mj.metrics_of(r, sc, plant=plant)
    a = m["applied_forces"]
    rows = (np.abs(r.T_applied - r.T) > 0).any(axis=(1, 2))
    assert a["rows_differing"] == rows.sum() and a["rows_differing_fraction"] == rows.mean()
    assert a["max_abs_difference"] == np.abs(r.T_applied - r.T).max() > 1000.0
    lines = [ln for ln in table(m, "x").splitlines() if "applied != commanded" in ln]
    assert lines == [f"  applied != commanded     in {rows.mean():.1%} of the rows, by up to "
                     f"{a['max_abs_difference']:.4g}: T, T_a, u, effort and TV are the law's commands; "
                     "T_applied (npz) is what the agents got"]
    # the effort the agents got (trapezoid over the rows, as the commanded one at log_every 1),
    # which the limits cap at (n m) 150^2 N^2 over the run
    trapz = float(np.sum(0.5 * np.diff(r.t) * ((r.T_applied[1:] ** 2).sum(axis=(1, 2))
                                                + (r.T_applied[:-1] ** 2).sum(axis=(1, 2)))))
    assert a["control_effort_applied"] == pytest.approx(trapz, rel=1e-12)
    n_m = r.T.shape[1] * r.T.shape[2]
    assert a["control_effort_applied"] <= n_m * 150.0 ** 2 * sc.duration < m["control_effort"]
    assert f"  effort applied           {a['control_effort_applied']:.4g}" in table(m, "x").splitlines()
    # an unlimited run: the figures say 0 and the console says nothing
    sc, plant, r = _run(seed(duration=1.0))
    m = formation_mj.metrics_of(r, sc, plant=plant)
    assert m["applied_forces"]["rows_differing"] == 0 and m["applied_forces"]["max_abs_difference"] == 0.0
    assert "control_effort_applied" not in m["applied_forces"] and "applied" not in table(m, "x")


def test_may_differ_is_false_only_without_any_limit():
    """The recording skips deriving T_applied where nothing can saturate: no ctrl, force or joint
    actuator-force limit on the agents (the seed's point masses); any one of them makes it True."""
    from formation_mj.simulation.applied import may_differ

    seed_plant = formation_mj.build_plant(formation_mj.load_scenario(ROOT / "scenarios" / "seed_ch6_ct.toml"))
    assert not may_differ(seed_plant.model, seed_plant.layout)
    limits = formation_mj.build_plant(formation_mj.load_scenario(ROOT / "scenarios" / "actuator_limits.toml"))
    assert may_differ(limits.model, limits.layout)


@pytest.mark.parametrize("limit", ['<motor joint="x" ctrlrange="-5 5"/>',
                                   '<motor joint="x" forcerange="-5 5"/>',
                                   '<motor joint="x"/>'])
def test_may_differ_sees_each_kind_of_limit_alone(tmp_path, limit):
    from formation_mj.simulation.applied import may_differ

    jlim = ' actuatorfrcrange="-5 5"' if limit == '<motor joint="x"/>' else ""
    agent = tmp_path / "one_limit.xml"
    agent.write_text(f'<mujoco><worldbody><body><joint name="x" type="slide" axis="1 0 0"{jlim}/>'
                     '<joint name="y" type="slide" axis="0 1 0"/><geom size=".2" mass="1"/></body></worldbody>'
                     f'<actuator>{limit}<motor joint="y"/></actuator></mujoco>')
    plant = formation_mj.build_plant(formation_mj.scenario_from_dict(seed(agents={"model": str(agent)})))
    assert may_differ(plant.model, plant.layout)


def test_a_forcerange_limit_alone_counts_as_saturation(tmp_path):
    """A motor with a forcerange and no ctrlrange: its ctrl is never 'at its limit', yet the force
    is clipped. The saturation fractions count the rows whose applied forces differed (before,
    such a run had no saturation figure at all); the unclipped agent file gives none."""
    agent = tmp_path / "force_only.xml"
    agent.write_text('<mujoco><worldbody><body><joint name="x" type="slide" axis="1 0 0"/>'
                     '<joint name="y" type="slide" axis="0 1 0"/><geom size=".2" mass="1"/></body></worldbody>'
                     '<actuator><motor joint="x" forcerange="-40 40"/><motor joint="y"/></actuator></mujoco>')
    sc, plant, r = _run(seed(duration=3.0, agents={"model": str(agent)}))
    assert not np.isfinite(plant.ctrl_range()).any()  # (no ctrl limit: ctrl alone would say nothing)
    m = formation_mj.metrics_of(r, sc, plant=plant)
    clipped = (np.abs(r.T_applied - r.T) > 1e-12 * np.abs(r.T)).any(axis=2)  # (N, n)
    assert clipped.any() and np.abs(r.T_applied[..., 0]).max() == 40.0
    assert m["saturated_fraction"] == [float(x) for x in clipped.mean(axis=0)]
    assert m["saturated_fraction_any"] == float(clipped.any(axis=1).mean()) > 0
    sc, plant, r = _run(seed(duration=1.0))
    assert "saturated_fraction" not in formation_mj.metrics_of(r, sc, plant=plant)
