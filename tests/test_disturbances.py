"""Disturbances (qfrc_applied, what the controller knows) and actuator force limits."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import formation_mj
from formation_mj.sinks import metrics
from formation_mj.errors import ScenarioError
from conftest import seed, assert_scenario_error

MASSES = np.array([42.0, 20.0, 32.0, 12.0])
CONST = {"kind": "constant", "force": [30.0, -12.0]}


def _run(d):
    sc = formation_mj.scenario_from_dict(d)
    plant = formation_mj.build_plant(sc)
    return sc, plant, formation_mj.run(sc, plant=plant)


def test_constant_unknown_force_gives_the_analytic_offset():
    """F^ = 0: M_a (e'' + kv e' + kp e) = F_a, so e_L settles at sum F_i / (M_L kp) = 4 F / (106 kp)."""
    sc, _, r = _run(seed(duration=30.0, disturbances=[CONST]))
    np.testing.assert_array_equal(r.F[5], np.tile(CONST["force"], (4, 1)))  # what qfrc_applied got
    expected = 4 * np.array(CONST["force"]) / (MASSES.sum() * 10.0)
    np.testing.assert_allclose(r.e[-1, 0], expected, rtol=0, atol=1e-9)  # e^{-2.5 t} decay at 30 s


def test_known_force_is_cancelled_and_a_wrong_estimate_halves_the_offset():
    _, _, clean = _run(seed(duration=10.0))
    _, _, known = _run(seed(duration=10.0, disturbances=[CONST], estimate={"disturbance": "known"}))
    # F applied and F^ = F subtracted at the same stages: the same run up to round-off (6e-17)
    np.testing.assert_allclose(known.e, clean.e, rtol=0, atol=1e-12)
    _, _, unknown = _run(seed(duration=30.0, disturbances=[CONST]))
    _, _, half = _run(seed(duration=30.0, disturbances=[CONST], estimate={"disturbance": 0.5}))
    # the offsets are linear in the believed fraction; the transient has decayed to ~1e-10 by 30 s
    np.testing.assert_allclose(half.e[-1], 0.5 * unknown.e[-1], rtol=1e-8, atol=1e-12)


def test_random_force_is_seeded_band_limited_and_has_the_stated_sigma():
    dist = {"kind": "random", "sigma": [5.0, 2.0], "bandwidth": 0.5, "agents": [1, 3]}
    a = _run(seed(duration=200.0, disturbances=[dist], output={"log_every": 10}))[2]
    b = _run(seed(duration=200.0, disturbances=[dist], output={"log_every": 10}))[2]
    c = _run(seed(duration=200.0, disturbances=[dist], output={"log_every": 10}, seed=7))[2]
    np.testing.assert_array_equal(a.F, b.F)
    assert not np.array_equal(a.F, c.F)
    assert not a.F[:, [0, 2]].any()  # only agents 1 and 3
    std = a.F[:, [1, 3]].std(axis=0)
    # 32 random tones over 200 s: the sample std is within ~15 % of sigma
    np.testing.assert_allclose(std, np.array([[5.0, 2.0]] * 2), rtol=0.15)
    spectrum = np.abs(np.fft.rfft(a.F[:, 1, 0]))
    freqs = np.fft.rfftfreq(len(a.t), d=a.t[1] - a.t[0])
    assert spectrum[freqs > 0.6].max() < 0.05 * spectrum.max()  # nothing above the band


def test_kick_delivers_its_impulse():
    """With negligible feedback (kp = kv = 1e-9, constant reference) a 10 N s kick on agent 0
    changes its velocity by J / m_0: the raised-cosine pulse over 5 steps is integrated by RK4
    exactly (a whole period of a cosine on an even grid), so the match is to ~1e-9."""
    q0 = [[0, 30], [0, 20], [0, 10], [0, 0]]
    d = seed(duration=3.0, agents={"initial_positions": q0}, controller={"kp": 1e-9, "kv": 1e-9},
             average={"coefficients": [[0.0], [float((MASSES * [30, 20, 10, 0]).sum() / MASSES.sum())]]},
             disturbances=[{"kind": "kick", "impulse": [10.0, -4.0], "time": 1.0, "duration": 0.05, "agents": [0]}])
    _, _, r = _run(d)
    k0, k1 = 100, 106
    np.testing.assert_allclose(r.qvel[k1, 0] - r.qvel[k0, 0], np.array([10.0, -4.0]) / MASSES[0], rtol=1e-6)
    assert np.abs(r.qvel[k1, 1:]).max() < 1e-9  # the others are not kicked


def test_kick_rejection_figures():
    q0 = [[0, 30], [0, 20], [0, 10], [0, 0]]
    d = seed(duration=8.0, agents={"initial_positions": q0},
             average={"coefficients": [[0.0], [float((MASSES * [30, 20, 10, 0]).sum() / MASSES.sum())]]},
             disturbances=[{"kind": "kick", "impulse": [10.0, 0.0], "time": 2.0, "agents": [0]}])
    sc, _, r = _run(d)
    assert np.abs(r.e[:200]).max() < 1e-9  # at rest in formation before the kick
    m = metrics.compute(r, threshold=1e-3, scenario=sc)
    (kick,) = m["disturbance"]["kicks"]
    assert kick["peak_error"] > 0.01
    assert 0 < kick["recovery_time"] < 6.0
    # in the agents' own coordinates: the kicked agent's largest excursion from its slot
    k = r.t >= 2.0
    assert kick["peak_error_q"] == np.abs(r.e_q[k]).max() > 0.01
    np.testing.assert_allclose(r.e_q, r.q - r.q_des, rtol=0, atol=1e-12)
    assert 0 < kick["recovery_time_q"] < 6.0


def test_a_kick_on_agents_already_off_target_gives_the_recovery_to_their_pre_kick_level():
    """With wrong believed masses the agents rest off target (a common offset from where the true
    mass-weighted centre puts them) before the kick, so they never come back below the threshold:
    the recovery to the pre-kick level (+ threshold) is the figure that says when the kick is over."""
    q0 = [[0, 30], [0, 20], [0, 10], [0, 0]]
    centre = float((MASSES * [30, 20, 10, 0]).sum() / MASSES.sum())
    # The kick at 6 s, when the start's transient is over, and no formation change: the offset of
    # the wrong masses, a common translation Sum (phi_j - phi^_j) R_j, moves when the formation
    # does, so the second before the kick is the rest level only without transitions. The kick
    # along y, where the offset is (max |e_q| is over coordinates: one along x hides under it).
    base = dict(duration=12.0, agents={"initial_positions": q0}, average={"coefficients": [[0.0], [centre]]},
                formation={"transitions": []},
                disturbances=[{"kind": "kick", "impulse": [0.0, 60.0], "time": 6.0, "agents": [0]}])
    sc, _, r = _run(seed(**base, estimate={"masses": [37.0, 24.0, 35.0, 9.0]}))
    m = metrics.compute(r, threshold=1e-3, scenario=sc)
    (kick,) = m["disturbance"]["kicks"]
    before = (r.t < 6.0) & (r.t >= 5.0)
    level = np.abs(r.e_q[before]).max()
    assert kick["level_before_q"] == level > 0.01  # the wrong masses' offset
    assert kick["recovery_time_q"] is None  # never below 1e-3: the offset stays
    assert 0 < kick["recovery_time_q_to_level"] < 6.0
    assert kick["peak_error_q"] > level + 0.01  # (the kick does push them further off)
    back = np.flatnonzero(r.t >= 6.0 + kick["recovery_time_q_to_level"])
    assert np.abs(r.e_q[back]).max() < level + 1e-3
    assert "to its pre-kick level" in metrics.table(m, "x")
    # the exact model rests on target: the two recoveries agree
    sc, _, r = _run(seed(**base))
    (kick,) = metrics.compute(r, threshold=1e-3, scenario=sc)["disturbance"]["kicks"]
    assert kick["level_before_q"] < 1e-9
    assert abs(kick["recovery_time_q_to_level"] - kick["recovery_time_q"]) <= 0.011  # (at most a row apart)
    assert "to its pre-kick level" not in metrics.table(metrics.compute(r, threshold=1e-3, scenario=sc), "x")


def test_force_limits_clamp_the_actuators_and_are_reported():
    sc, plant, r = _run(seed(duration=10.0, agents={"force_limits": [200.0, 150.0]}))
    rng = plant.ctrl_range()
    np.testing.assert_allclose(rng[:, :, 1], np.tile([200.0, 150.0], (4, 1)))
    m = metrics.compute(r, scenario=sc, ctrl_range=rng)
    assert 0 < m["saturated_fraction_any"] < 1
    assert len(m["saturated_fraction"]) == 4
    # the applied actuator force never exceeds the limit (replayed through MuJoCo)
    d = mujoco.MjData(plant.model)
    worst = 0.0
    for k in range(0, len(r.t), 7):
        d.qpos[:] = r.q[k].ravel()
        d.qvel[:] = r.qvel[k].ravel()
        d.ctrl[plant.layout.act_adr.ravel()] = r.u[k].ravel()
        mujoco.mj_forward(plant.model, d)
        worst = max(worst, np.abs(d.qfrc_actuator.reshape(4, 2) / [200.0, 150.0]).max())
    assert worst <= 1.0 + 1e-12
    # and the saturated run converges more slowly than the unlimited one
    _, _, free = _run(seed(duration=10.0))
    assert np.abs(r.e[200]).max() > np.abs(free.e[200]).max()


@pytest.mark.parametrize("entry,key,fragment", [
    ({"kind": "constant", "force": [1.0, 2.0], "agents": [4]}, "disturbances[0].agents", "out of range"),
    ({"kind": "random", "sigma": [1.0, 1.0], "bandwidth": 80.0}, "disturbances[0].bandwidth", "Nyquist"),
    ({"kind": "kick", "impulse": [1.0, 0.0]}, "disturbances[0].time", "missing"),
    ({"kind": "constant", "force": [1.0, 2.0], "omega": [1.0, 1.0]}, "disturbances[0].omega", "does not apply"),
    ({"kind": "gust", "force": [1.0, 2.0]}, "disturbances[0].kind", "is not one of"),
])
def test_disturbance_validation(entry, key, fragment):
    assert_scenario_error(seed(disturbances=[entry]), key, fragment)


def test_belief_and_limit_validation():
    with pytest.raises(ScenarioError, match="estimate.disturbance: expected"):
        formation_mj.scenario_from_dict(seed(estimate={"disturbance": "sometimes"}), source="x.toml")
    with pytest.raises(ScenarioError, match="agents.force_limits: limits must be positive"):
        formation_mj.scenario_from_dict(seed(agents={"force_limits": [0.0, 1.0]}), source="x.toml")


@pytest.mark.parametrize("sim", [{"control": "sampled", "control_period": 0.05}, {}], ids=["sampled", "continuous"])
def test_the_general_python_path_applies_disturbances_at_every_stage(sim):
    """A law without a compiled kernel (here computed torque behind a wrapper, so the general
    callback runs it) with held control: F(t) still acts at every RK4 stage, so the run is the
    compiled law's to round-off and does not depend on how often rows are recorded (F used to
    be updated only where the control was recomputed or a row recorded: 1.4e-3 m apart)."""
    import types

    from formation_mj import controllers
    from formation_mj.controllers import computed_torque
    from formation_mj.simulation.sim import simulate

    wrapped = types.SimpleNamespace(NAME=computed_torque.NAME, compute=computed_torque.compute)
    dist = {"kind": "sinusoid", "amplitude": [40.0, 25.0], "omega": [20 / 13, 1.3]}
    runs = {}
    for log_every in (1, 5):
        sc = formation_mj.scenario_from_dict(seed(duration=3.0, disturbances=[dist], sim=dict(sim),
                                                  output={"log_every": log_every}))
        plant = formation_mj.build_plant(sc)
        kw = dict(params=sc.controller_params, reference=sc.reference, estimate=None,
                  q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities, duration=sc.duration,
                  control=sc.sim.control, control_period=sc.sim.control_period, log_every=log_every,
                  disturbances=sc.disturbances)
        runs[log_every] = (simulate(plant.model, plant.layout, controller=wrapped, **kw),
                           simulate(plant.model, plant.layout, controller=controllers.get(sc.controller), **kw))
    general, compiled = runs[1]
    scale = np.abs(compiled.q).max()
    # the two laws' different summation orders only: measured 1.8e-15 m (sampled) and 2.2e-16 m
    # (continuous) at |q| up to 18.7 m, i.e. 1e-16 of the scale; bound at ten times that
    np.testing.assert_allclose(general.q, compiled.q, rtol=0, atol=1e-15 * scale)
    np.testing.assert_array_equal(runs[5][0].q, general.q[::5])  # recording every 5th row changes nothing
