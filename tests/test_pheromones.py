"""Parunak et al.'s digital pheromones (scenarios/pheromones_uav.toml).

Six point-mass UAVs search a 40 m x 40 m area (20 x 20 cells) for two targets and keep away
from a threat by climbing f = T - 3 H - G (target, threat and visited fields). What is asserted:

* the field equations, without MuJoCo: the Laplacian conserves mass (zero flux through the
  edges: its sum is 0 to rounding), a splat deposits exactly its amount, and the total obeys
  d/dt sum F = -rho sum F + deposits (RK4 at dt 0.05 on the linear ODE: relative error
  (rho dt)^5/120 per step, far below the 1e-9 asserted);
* targets attract and threats repel: the flight direction points to a lone target's source and
  away from a lone threat's;
* the run: both targets reached (measured at 19.2 and 20.2 s; asserted < 40 s), no UAV comes
  within 5 m of the threat (measured 9.9 m), coverage only grows and ends above 40 % (58 %),
  the UAVs cruise at the commanded speed through the inner loop (2 m/s: median deviation
  below 2 %; a turn slows a UAV briefly);
* the fields are in the recording, read back with rerun's own API, equal to the run's states.
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, read_recording, tensor_frames
from formation_mj.sinks import metrics
from formation_mj.controllers import pheromones as ph
from formation_mj.errors import ScenarioError

FILE = ROOT / "scenarios" / "pheromones_uav.toml"


@pytest.fixture(scope="module")
def run():
    sc = formation_mj.load_scenario(FILE)
    return sc, formation_mj.run(sc)


def _params(**kw):
    sc = formation_mj.load_scenario(FILE, [f"controller.{k}={v}" for k, v in kw.items()])
    return sc.controller_params


def test_field_equations_conserve_and_evaporate():
    p = _params()
    rng = np.random.default_rng(3)
    F = rng.random((3, p.ny, p.nx))
    assert abs(ph.laplacian(F, p.cell).sum()) < 1e-10 * F.sum()
    pts = rng.uniform(1, 39, (5, 2))
    assert ph.splat(pts, 2.5, p).sum() == pytest.approx(5 * 2.5, rel=1e-12)
    uav = np.array([[10.0, 10.0], [30.0, 5.0]])
    rate = ph.field_rates(F, uav, p)
    want = -p.evaporation * F.sum(axis=(1, 2)) + np.array(
        [p.deposit[0] * len(p.targets), p.deposit[1] * len(p.threats), p.deposit[2] * len(uav)])
    np.testing.assert_allclose(rate.sum(axis=(1, 2)), want, rtol=1e-10)


def test_bilinear_sample_is_exact_on_linear_fields():
    p = _params()
    xs = p.area[0] + (np.arange(p.nx) + 0.5) * p.cell
    ys = p.area[1] + (np.arange(p.ny) + 0.5) * p.cell
    X, Y = np.meshgrid(xs, ys)
    G = 2.0 * X - 0.5 * Y + 1.0
    pts = np.array([[3.3, 7.1], [20.0, 20.0], [35.9, 2.2]])
    np.testing.assert_allclose(ph.sample(G, pts, p), 2.0 * pts[:, 0] - 0.5 * pts[:, 1] + 1.0, atol=1e-12)


def _steady(p, which):
    """A field grown for 200 s from one source only (explicit Euler at 0.05 s, stable)."""
    F = np.zeros((3, p.ny, p.nx))
    for _ in range(4000):
        r = -p.evaporation * F + p.diffusion * ph.laplacian(F, p.cell)
        r[which] += p.sources[which]
        F += 0.05 * r
    return F


def test_targets_attract_and_threats_repel():
    p = _params()
    target, threat = p.targets[0], p.threats[0]
    q = np.array([target + [-6.0, -4.0], threat + [3.0, 5.0]])
    d_t = ph.directions(_steady(p, 0), q[:1], p)[0]
    d_h = ph.directions(_steady(p, 1), q[1:], p)[0]
    to_target = (target - q[0]) / np.linalg.norm(target - q[0])
    from_threat = (q[1] - threat) / np.linalg.norm(q[1] - threat)
    assert d_t @ to_target > 0.95  # (grid gradient: not exactly radial)
    assert d_h @ from_threat > 0.95


def test_search_reaches_targets_avoids_threat_and_covers(run, record_property):
    sc, r = run
    p = sc.controller_params
    assert r.diverged is None
    m = metrics.compute(r, scenario=sc)
    s = ph.search_figures(r, p)
    record_property("target_times", m["target_times"])
    record_property("coverage_final", m["coverage_final"])
    record_property("min_threat_distance", m["min_threat_distance"])
    assert all(t is not None and t < 40.0 for t in m["target_times"])
    assert m["all_targets_time"] == max(m["target_times"])
    assert m["min_threat_distance"] > 5.0
    assert np.all(np.diff(s["coverage"]) >= 0) and s["coverage"][-1] > 0.4
    assert m["coverage_final"] == s["coverage"][-1]
    # the inner loop: cruising at the commanded speed (before anyone reaches a target; turns,
    # e.g. back from the area's edge, slow a UAV for a second: the median is asserted)
    speed = np.linalg.norm(r.qvel, axis=-1)
    w = (r.t > 3.0) & (r.t < 15.0)
    assert np.median(np.abs(speed[w] - p.speed)) < 0.02 * p.speed
    # the fields grew from empty: the target field is largest at the targets
    F = ph.fields_of(r.z[-1], p)
    peak = np.unravel_index(np.argmax(F[0]), F[0].shape)
    cell_centre = p.area[:2] + (np.array(peak[::-1]) + 0.5) * p.cell
    assert np.linalg.norm(p.targets - cell_centre, axis=1).min() < 1.5 * p.cell
    table = metrics.table(m, "ph")
    assert "targets reached" in table
    # The law follows no [average]/[formation]: its errors against them (tens of metres, "never
    # settles") are not what the run achieved, so the summary leaves them out and says so.
    assert m["tracks_reference"] is False and m["max_abs_e_L"] > 1.0
    assert "follows no [average]/[formation]" in table
    for row in ("max |e_L|", "max |e_E|", "max |e_q|", "settling time", "steady-state band", "RMS e"):
        assert row not in table, row


def test_fields_in_the_recording_and_runs_are_deterministic(tmp_path):
    from formation_mj.sinks import recording as R

    sc = formation_mj.load_scenario(FILE, ["duration=3"])
    plant = formation_mj.build_plant(sc)
    r = formation_mj.run(sc, plant=plant)
    again = formation_mj.run(sc)
    assert np.array_equal(r.z, again.z) and np.array_equal(r.q, again.q)
    path = tmp_path / "ph.rrd"
    R.write_recording(path, sc, plant, r)
    cells = tensor_frames(read_recording(path, ["/field/**"]), "/field/target:Tensor:data")
    assert all(list(c["shape"]) == [sc.controller_params.ny, sc.controller_params.nx] for c in cells)
    got = np.array([np.asarray(c["buffer"], dtype=np.float32) for c in cells])
    rows = R.visual_rows(r.t)
    want = ph.recorded_fields(r, sc.controller_params)["target"][rows][:, ::-1].astype(np.float32)
    assert got.size == want.size
    np.testing.assert_array_equal(got.reshape(want.shape), want)


@pytest.mark.parametrize("key, value, match", [
    ("area", [0, 0, -1, 4], r"controller\.area: needs x1 > x0 and y1 > y0"),
    ("cell", 3.0, r"controller\.cell: 3 m does not divide the area into whole cells"),
    ("targets", [[50.0, 1.0]], r"controller\.targets: point \[50.0, 1.0\] lies outside the area"),
    ("diffusion", 50.0, r"controller\.diffusion: the fields' fastest mode"),
    ("speed", 0.0, r"controller\.speed: 0 must be positive"),
    ("headings", [0.0], r"controller\.headings: expected shape 6"),
])
def test_bad_values_name_the_key(key, value, match):
    import tomllib

    data = tomllib.loads(FILE.read_text())
    data["controller"][key] = value
    with pytest.raises(ScenarioError, match=match):
        formation_mj.scenario_from_dict(data, base_dir=FILE.parent)
