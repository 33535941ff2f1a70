"""Skjetne et al.'s formation reference point (scenarios/frp_vessels.toml, assets/vessel_3dof.xml).

Three CyberShip II-sized vessels (M = diag(29.8, 29.8, 4.03), joint damping + MuJoCo fluid
drag) keep slots around an FRP that moves along a line at u_d = 0.2 m/s; vessel 1 is held back
by an unknown 6 N force from 25 to 45 s. What is asserted, and why the tolerances:

* the slots: the backstepping loop per DOF is z1' = -K1 z1 + z2, M z2' = -z1 - K2 z2 (rates
  about 0.5 and 1.3 1/s for x, y): the slot errors fall from 1.3 m to < 1e-3 m by 20 s
  (measured 2e-5 m) and to < 1e-4 m at the end (6e-6 m, 20 s after the disturbance ends);
* the FRP's speed along the path s' = u_d - mu V^s is u_d to 1e-6 m/s once the vessels sit in
  their slots, and the realised formation point moves along the path at u_d (finite difference
  of recorded positions, 0.1 s apart: tolerance 1e-4 m/s, far above RK4's error at dt 0.02);
* V (the design's Lyapunov function) never increases while nothing disturbs the fleet
  (relative slack 1e-9: floating-point rounding of V near 1e-12);
* the slowed vessel: the steady state under a constant force F on one vessel is the closed form
  of the linear loop, (1 + K1 K2) z_i + K2 mu sum_j z_j = F_i along the path, so
  s' - u_d = mu F / (1 + K1 K2 + 3 K2 mu), and with mu = 0 z = F / (1 + K1 K2) for the slowed
  vessel only. The run reaches it to 1e-4 m after 18 s (the slowest mode, exp(-0.54 t), has
  decayed from 0.29 m to 2e-5 m).
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, read_recording
from formation_mj.sinks import metrics
from formation_mj.model.builder import World, build
from formation_mj.controllers import formation_reference_point as frp
from formation_mj.errors import ScenarioError

FILE = ROOT / "scenarios" / "frp_vessels.toml"
D_START, D_END, F = 25.0, 45.0, -6.0


def _run(*overrides):
    sc = formation_mj.load_scenario(FILE, list(overrides))
    return sc, formation_mj.run(sc)


@pytest.fixture(scope="module")
def waits():
    return _run()


@pytest.fixture(scope="module")
def clock():
    return _run("controller.mu=0")


def _params(**kw):
    base = dict(path="line", origin=np.zeros(2), angle=0.3, radius=np.inf, sigma=1.0, speed=0.2,
                slots=np.array([[1.5, 0.0], [-1.0, 2.0], [-1.0, -2.0]]), k1=np.full(3, 0.5),
                k2=np.array([40.0, 40.0, 10.0]), mu=1.0, s0=0.0)
    base.update(kw)
    return frp.Params(**base)


@pytest.mark.parametrize("kw", [{}, dict(path="circle", origin=np.array([1.0, -2.0]), angle=0.4, radius=7.0),
                                dict(path="circle", origin=np.array([0.0, 0.0]), angle=2.0, radius=3.0, sigma=-1.0)])
def test_slot_derivatives_match_finite_differences(kw):
    p = _params(**kw)
    for s in (0.0, 1.3, 7.7):
        eta, eta_s, eta_ss = frp.slot_targets(p, s)
        h = 1e-4
        ep, _, _ = frp.slot_targets(p, s + h)
        em, _, _ = frp.slot_targets(p, s - h)
        # central differences: O(h^2) ~ 1e-8 truncation, rounding ~1e-16 / h^2 for the second
        np.testing.assert_allclose(eta_s, (ep - em) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(eta_ss, (ep - 2 * eta + em) / h ** 2, atol=1e-5)
        pt, psi0, t, _ = frp.path_frame(p, s)
        np.testing.assert_allclose(np.linalg.norm(t), 1.0)  # arc length: unit speed along the path
        np.testing.assert_allclose(eta[:, 2], psi0)
        assert frp.path_distance(pt, p) < 1e-12


def test_closed_loop_lyapunov_without_mujoco():
    """The design's claim V' = -sum z1 K1 z1 - z2 K2 z2 - mu (V^s)^2, on the model the law
    believes (M eta'' = tau - h, h a damping law), integrated with RK4 at dt = 1e-3."""
    p = _params(path="circle", origin=np.array([0.0, 0.0]), angle=0.0, radius=5.0)
    M = np.broadcast_to(np.diag([29.8, 29.8, 4.03]), (3, 3, 3)).copy()

    def h_of(v):
        return 0.8 * v + 20.0 * np.abs(v) * v

    def f(x):
        q, v, s = x[0], x[1], x[2, 0, 0]
        tau, sdot, _ = frp.law(q, v, s, M, h_of(v), p)
        a = np.linalg.solve(M, (tau - h_of(v))[..., None])[..., 0]
        out = np.zeros_like(x)
        out[0], out[1], out[2] = v, a, sdot
        return out

    x = np.zeros((3, 3, 3))
    x[0] = [[6.0, 1.0, 2.0], [3.0, 2.5, 1.0], [4.0, -1.0, 1.2]]
    dt = 1e-3
    Vs = []
    for _ in range(4000):
        _, sdot, V = frp.law(x[0], x[1], x[2, 0, 0], M, h_of(x[1]), p)
        Vs.append(V)
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    Vs = np.array(Vs)
    assert Vs[0] > 1.0 and Vs[-1] < 0.05 * Vs[0]
    assert np.all(np.diff(Vs) <= 1e-12 * Vs[0])


def test_vessel_damping_and_added_mass_are_mujocos():
    """The vessel's hydrodynamics as the plant applies them: linear joint damping plus the
    inertia-box fluid drag per body axis (the numbers in assets/vessel_3dof.xml), and the
    armature added mass in the joint-space inertia."""
    model, layout, _ = build(ROOT / "assets" / "vessel_3dof.xml", 1, world=World(gravity=(0, 0, 0),
                                                                                  fluid_density=1000.0))
    import mujoco

    d = mujoco.MjData(model)
    M = np.zeros((model.nv, model.nv))
    for psi in (0.0, 0.7, -2.0):
        for v in ([0.3, 0, 0], [0, 0.3, 0], [0.2, -0.1, 0.4]):
            d.qpos[:3] = [1.0, 2.0, psi]
            d.qvel[:3] = v
            mujoco.mj_forward(model, d)
            R = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
            vb = R.T @ np.array(v[:2])
            fb = -0.8 * vb - np.array([15.0, 60.0]) * np.abs(vb) * vb
            yaw = -1.0 * v[2] - 1000 / 64 * 0.1 * (1.2 ** 4 + 0.3 ** 4) * abs(v[2]) * v[2]
            np.testing.assert_allclose(d.qfrc_passive[:3], np.r_[R @ fb, yaw], atol=1e-12)
    mujoco.mj_fullM(model, d, M)
    np.testing.assert_allclose(M[:3, :3], np.diag([29.8, 29.8, 23.8 * (1.2 ** 2 + 0.3 ** 2) / 12 + 1.0]))
    assert model.opt.density == 1000.0


def test_vessels_converge_to_their_slots(waits, record_property):
    sc, r = waits
    p = sc.controller_params
    assert r.diverged is None
    e = frp.run_errors(r, p)
    slot = e["slot"].max(axis=1)
    before = r.t < D_START
    k20 = np.searchsorted(r.t, 20.0)
    record_property("slot_error_at_20s_m", float(slot[k20]))
    record_property("slot_error_final_m", float(slot[-1]))
    assert slot[0] > 1.0
    assert slot[k20] < 1e-3 and e["heading"][k20].max() < 1e-3
    assert slot[-1] < 1e-4 and e["heading"][-1].max() < 1e-4
    V = r.V[before]
    assert np.all(np.diff(V) <= 1e-9 * V[:-1] + 1e-15), "V increased while undisturbed"
    m = metrics.compute(r, scenario=sc)
    assert m["slot_error_final"] == pytest.approx(slot[-1])
    table = metrics.table(m, "frp")
    assert "slot/FRP rows" in table
    assert "max |e_L|" not in table and "settling time" not in table  # against the unused [average]/[formation]


def test_frp_moves_along_the_path_at_the_assigned_speed(waits, record_property):
    sc, r = waits
    p = sc.controller_params
    e = frp.run_errors(r, p)
    w = (r.t > 15.0) & (r.t < D_START)
    assert np.abs(e["sdot"][w] - p.speed).max() < 1e-6
    assert e["path"][w].max() < 1e-3
    # the formation's realised reference point, from the vessels' recorded positions
    _, psi0, _, _ = frp.path_frame(p, e["s"])
    Rl = np.einsum("kab,ib->kia", np.stack([np.stack([np.cos(psi0), -np.sin(psi0)], -1),
                                              np.stack([np.sin(psi0), np.cos(psi0)], -1)], -2), p.slots)
    point = (r.q[:, :, :2] - Rl).mean(axis=1)
    speed = np.linalg.norm(np.diff(point, axis=0), axis=1) / np.diff(r.t)
    ws = w[1:] & w[:-1]
    record_property("frp_speed_error_max", float(np.abs(speed[ws] - p.speed).max()))
    assert np.abs(speed[ws] - p.speed).max() < 1e-4
    assert abs(e["sdot"][-1] - p.speed) < 1e-6  # back at speed after the disturbance


def _steady(r, p, t0, t1):
    e = frp.run_errors(r, p)
    w = (r.t > t0) & (r.t < t1)
    z1 = np.array([frp.slot_errors(q, s, p)[0] for q, s in zip(r.q[w], e["s"][w])])
    return z1[..., 0], e["sdot"][w]  # along-path (x) slot errors (K, n), s'


def test_a_slowed_vessel_the_frp_waits(waits, clock, record_property):
    """mu > 0: the FRP slows down by mu F / (1 + K1 K2 + 3 K2 mu) and every vessel shares the
    error; mu = 0: the FRP keeps the clock and the slowed vessel alone falls back by
    F / (1 + K1 K2). In both the slowed vessel's offset from the others is F / (1 + K1 K2): the
    update law moves the whole formation back, it does not hold the shape tighter."""
    (sc, r), (sc0, r0) = waits, clock
    p = sc.controller_params
    a = 1 + p.k1[0] * p.k2[0]
    b = p.k2[0] * p.mu
    z, sdot = _steady(r, p, D_START + 18, D_END)
    z0, sdot0 = _steady(r0, sc0.controller_params, D_START + 18, D_END)
    sum_z = F / (a + 3 * b)
    want = np.array([-b * sum_z, F - b * sum_z, -b * sum_z]) / a
    record_property("frp_speed_while_slowed", float(sdot.mean()))
    record_property("slowed_vessel_lag_mu1_m", float(-z[:, 1].mean()))
    record_property("slowed_vessel_lag_mu0_m", float(-z0[:, 1].mean()))
    np.testing.assert_allclose(sdot, p.speed + p.mu * sum_z, atol=1e-4)
    np.testing.assert_allclose(z, np.broadcast_to(want, z.shape), atol=1e-4)
    np.testing.assert_allclose(sdot0, p.speed, atol=1e-12)
    np.testing.assert_allclose(z0, np.broadcast_to([0.0, F / a, 0.0], z0.shape), atol=1e-4)
    np.testing.assert_allclose(z[:, 1] - z[:, 0], F / a, atol=2e-4)  # same shape error
    # afterwards both recover; the waiting FRP is then behind the clock for good
    e, e0 = frp.run_errors(r, p), frp.run_errors(r0, sc0.controller_params)
    assert e["slot"][-1].max() < 1e-4 and e0["slot"][-1].max() < 1e-4
    assert e["lag"][-1] - e["lag"][np.searchsorted(r.t, D_START)] == pytest.approx(-(D_END - D_START) * p.mu * sum_z,
                                                                                    rel=0.05)


def test_circle_path_slots_follow_the_turning_frp():
    """On a circle the slots turn with the path (eta^ss != 0): the vessels still converge."""
    import tomllib

    data = tomllib.loads(FILE.read_text())
    data["duration"] = 30.0
    data.pop("disturbances")
    c = data["controller"]
    for k in ("start", "heading"):
        c.pop(k)
    c.update(path="circle", center=[0.0, 8.0], radius=8.0, start_angle=-np.pi / 2)
    sc = formation_mj.scenario_from_dict(data, base_dir=FILE.parent)
    r = formation_mj.run(sc)
    p = sc.controller_params
    e = frp.run_errors(r, p)
    assert r.diverged is None
    assert e["slot"][-1].max() < 1e-3
    assert abs(e["sdot"][-1] - p.speed) < 1e-5
    turned = frp.path_frame(p, e["s"][-1])[1] - frp.path_frame(p, e["s"][0])[1]
    assert turned > 0.5  # rad: a real turn (about 5 m of arc at 8 m radius)


def _bad(text_edit, match):
    import tomllib

    data = tomllib.loads(FILE.read_text())
    text_edit(data)
    with pytest.raises(ScenarioError, match=match):
        formation_mj.scenario_from_dict(data, base_dir=FILE.parent)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["controller"].update(path="spiral"), r"controller\.path: 'spiral' is not one of line, circle"),
    (lambda d: d["controller"].update(slots=[[0, 0]]), r"controller\.slots: expected shape 3 x 2"),
    (lambda d: d["controller"].update(k1=-1.0), r"controller\.k1: -1 must be positive"),
    (lambda d: d["controller"].update(mu=-0.5), r"controller\.mu: -0.5 must not be negative"),
    (lambda d: d["controller"].update(radius=3.0), r"controller\.radius: only applies to path = \"circle\""),
    (lambda d: d["controller"].pop("speed"), r"controller\.speed: missing"),
    (lambda d: d["sim"].update(fluid_density=-1.0), r"sim\.fluid_density: -1 must not be negative"),
    (lambda d: d["agents"].update(model="planar_body"),
     r"controller\.kind: formation_reference_point drives 3-DOF surface vessels"),
])
def test_bad_values_name_the_key(edit, match):
    _bad(edit, match)


def test_path_variable_is_recorded(tmp_path):
    """s is in the npz arrays (Result.z) and in the rerun recording (/controller/z), read back
    with rerun's own API."""
    from formation_mj.sinks import recording as R

    sc = formation_mj.load_scenario(FILE, ["duration=2"])
    plant = formation_mj.build_plant(sc)
    r = formation_mj.run(sc, plant=plant)
    assert r.z.shape == (len(r.t), 1) and "z" in r.arrays()
    assert r.z[0, 0] == sc.controller_params.s0 and r.z[-1, 0] != r.z[0, 0]
    path = tmp_path / "frp.rrd"
    R.write_recording(path, sc, plant, r)
    table = read_recording(path, ["/controller/**"])
    z = np.array(table.column("/controller/z:Scalars:scalars").to_pylist(), dtype=float)
    np.testing.assert_array_equal(z, r.z)
