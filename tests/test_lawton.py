"""Lawton et al. (2.8) on under-actuated differential-drive robots (scenarios/lawton_formation.toml).

Four ``diff_drive`` robots (6 DOFs, 2 wheel motors) move only through wheel-floor friction. The
hand points r_i (2.2) are driven by (2.8) through the linearisation (2.4), realised as wheel
torques. What is measured (the run: 20 s, dt 0.002, RK4, recorded every 0.01 s):

* convergence: the final hand-point errors r~_i = r_i - r_i^d and formation errors
  r~_i - r~_{i+1}. The ideal closed loop (2.5)+(2.8), integrated from the measured initial hand
  state, itself leaves 4.0e-4 m after 20 s (its slowest mode, exp(-0.5 t), from ~5 m); the
  physical run leaves 4.05e-4 m. The tolerance 1e-3 m is 2.5x the ideal residual: the law's own
  convergence rate, not the physics, sets the final error. Along the run the physical hand points
  stay within 1.0 cm of the ideal trajectory (asserted < 2 cm);
* the wheels drive the motion: no joint force on the chassis DOFs, wheel speeds up to ~16 rad/s,
  the chassis travel metres, and rolling without slip holds to the physics' contact softness:
  |v - r_w (phi_l' + phi_r')/2| <= 6.0e-3 m/s and |omega - r_w (phi_r' - phi_l')/(2b)| <= 1.1e-2
  rad/s after the first 0.2 s (the robots settle on their contacts then: 2.3e-2 m/s, 5.3e-2 rad/s)
  for speeds up to 1.6 m/s;
* the physical robot against the ideal linearised dynamics (2.5): RMS |r'' - u| = 6.6e-3 m/s^2
  over the run (RMS |u| = 0.24 m/s^2; the largest part in the first 0.2 s of settling on the
  contacts), 8.8e-4 m/s^2 from 2 s on.
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_mj
from conftest import ROOT
from formation_mj.model.builder import World, build
from formation_mj.controllers import lawton
from formation_mj.errors import ModelError, ScenarioError

FILE = ROOT / "scenarios" / "lawton_formation.toml"


@pytest.fixture(scope="module")
def run():
    sc = formation_mj.load_scenario(FILE)
    return sc, formation_mj.run(sc)


def _ideal(params, r0, rd0, t):
    """The ideal closed loop (2.5)+(2.8) from hand errors r0 and velocities rd0 (n, 2), RK4 at
    dt/10 of the recorded times (n, 2) per row."""
    def f(x):
        e, v = x
        u = (-params.k_F * (2 * e - np.roll(e, -1, 0) - np.roll(e, 1, 0)) - params.k_G * e - params.d_F * v)
        return np.stack([v, u])

    x = np.stack([r0, rd0])
    out = [x[0].copy()]
    for k in range(1, len(t)):
        h = (t[k] - t[k - 1]) / 10
        for _ in range(10):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x[0].copy())
    return np.array(out)


def test_hand_points_converge_to_the_formation_at_the_goal(run, record_property):
    sc, r = run
    p = sc.controller_params
    assert r.diverged is None
    e = lawton.hand_errors(r.q, p)  # (N, n, 2)
    final = np.linalg.norm(e[-1], axis=-1)
    formation = np.linalg.norm(e[-1] - np.roll(e[-1], -1, axis=0), axis=-1)
    ideal = _ideal(p, e[0], lawton.hand_velocities(r.q[0], r.qvel[0], p.L), r.t)
    ideal_final = np.linalg.norm(ideal[-1], axis=-1)
    gap = np.linalg.norm(e - ideal, axis=-1).max()
    record_property("final_hand_error_m", float(final.max()))
    record_property("ideal_final_hand_error_m", float(ideal_final.max()))
    record_property("max_gap_to_ideal_m", float(gap))
    assert np.linalg.norm(e[0], axis=-1).min() > 3.0  # a real move: 3.8 to 5.2 m
    assert final.max() < 1e-3, final
    assert formation.max() < 1e-3, formation
    assert ideal_final.max() < 5e-4  # the ideal loop's residual slow mode, for scale
    assert gap < 0.02, gap
    assert r.V[-1] < 1e-5 * r.V[0]


def test_wheel_torques_drive_the_robots_without_slip(run, record_property):
    sc, r = run
    p = sc.controller_params
    assert r.u.shape == (len(r.t), 4, 2)  # two wheel motors per robot
    assert np.all(r.T[..., :4] == 0)  # nothing acts on the chassis DOFs directly
    assert np.array_equal(r.u, r.T[..., 4:])  # gear 1: ctrl = wheel torque
    wheel_speed = np.abs(r.qvel[..., 4:]).max()
    assert wheel_speed > 5.0
    travel = np.linalg.norm(r.q[-1, :, :2] - r.q[0, :, :2], axis=-1)
    assert travel.min() > 3.0
    assert np.abs(r.q[..., 2]).max() < 1e-3  # resting on the floor (contact penetration only)
    th = r.q[..., 3]
    v = np.cos(th) * r.qvel[..., 0] + np.sin(th) * r.qvel[..., 1]
    w = r.qvel[..., 3]
    wl, wr = p.r_w * r.qvel[..., 4], p.r_w * r.qvel[..., 5]
    slip_v = np.abs(v - 0.5 * (wl + wr))
    slip_w = np.abs(w - (wr - wl) / (2 * p.b))
    lateral = np.abs(-np.sin(th) * r.qvel[..., 0] + np.cos(th) * r.qvel[..., 1])
    later = r.t >= 0.2
    record_property("slip_v_max_after_0.2s", float(slip_v[later].max()))
    record_property("slip_w_max_after_0.2s", float(slip_w[later].max()))
    assert np.abs(v).max() > 1.0
    assert slip_v[later].max() < 0.01 and slip_w[later].max() < 0.02
    assert slip_v.max() < 0.05 and slip_w.max() < 0.1  # including the settling on the contacts
    assert lateral[later].max() < 0.02


def test_hand_points_follow_the_linearised_dynamics(run, record_property):
    sc, r = run
    p = sc.controller_params
    rd = lawton.hand_velocities(r.q, r.qvel, p.L)
    acc = np.gradient(rd, r.t, axis=0)
    u = np.array([lawton.hand_inputs(q, v, p)[0] for q, v in zip(r.q, r.qvel)])
    rms = float(np.sqrt(np.mean((acc - u) ** 2)))
    rms_u = float(np.sqrt(np.mean(u ** 2)))
    late = r.t >= 2.0
    rms_late = float(np.sqrt(np.mean((acc[late] - u[late]) ** 2)))
    record_property("rms_accel_deviation", rms)
    record_property("rms_accel_deviation_after_2s", rms_late)
    print(f"lawton: RMS |r'' - u| = {rms:.3g} m/s^2 (RMS |u| {rms_u:.3g}); from 2 s: {rms_late:.3g}")
    assert rms < 0.05 * rms_u
    assert rms_late < 5e-3


def test_underactuated_agents_only_for_controllers_that_declare_it(tmp_path):
    asset = ROOT / "assets" / "diff_drive.xml"
    with pytest.raises(ModelError, match="not fully actuated: 6 DOFs but 2 actuators"):
        build(asset, 2)
    model, layout, info = build(asset, 2, world=World(contacts=True, floor=True), underactuated=True)
    assert layout.n_act == 2 and layout.act_adr.tolist() == [[0, 1], [2, 3]]
    assert layout.act_dof.tolist() == [[4, 5], [4, 5]]
    assert model.nu == 2 * 2 + 6
    text = FILE.read_text()
    ct = text.replace('kind = "lawton"', 'kind = "computed_torque"\nkp = 1\nkv = 2\n#')
    with pytest.raises(ScenarioError, match="does not handle under-actuated agents"):
        formation_mj.scenario_from_dict(_toml(ct), base_dir=FILE.parent)
    with pytest.raises(ScenarioError, match="set sim.floor = true"):
        formation_mj.scenario_from_dict(_toml(text.replace("floor = true", "floor = false")), base_dir=FILE.parent)
    with pytest.raises(ScenarioError, match="needs sim.contacts = true"):
        formation_mj.scenario_from_dict(_toml(text.replace("contacts = true", "contacts = false")),
                                        base_dir=FILE.parent)


def _toml(text):
    import tomllib

    data = tomllib.loads(text)
    if data["controller"]["kind"] == "computed_torque":
        data["controller"] = {"kind": "computed_torque", "kp": 1.0, "kv": 2.0}
    return data


def test_metrics_report_the_hand_point_errors(run):
    from formation_mj.sinks import metrics

    sc, r = run
    m = metrics.compute(r, scenario=sc)
    assert m["hand_error_final"] < 1e-3 and m["hand_formation_error_final"] < 1e-3
    assert m["hand_error_max"] > 3.0
    table = metrics.table(m, "x")
    assert "hand-point |r~| final" in table
    assert "read the hand-point rows" in table  # its e and settling time are of q_L, q_E it does not control
    assert "max |e_L|" not in table and "max |e_E|" not in table  # (REFERENCE = False: it follows no [average])
    assert "hand-point" not in metrics.table({"max_abs_e_L": 1.0}, "x")
