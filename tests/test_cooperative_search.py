"""Vincent & Rubin's cooperative search (scenarios/cooperative_search.toml, the fleet sweep
scenarios/sweeps/search_fleet_size.toml).

Four point-mass UAVs (sensor range 2.5 m, 2 m/s, turning radius 2 m) sweep a 60 m x 40 m area
abreast for a target placed from the seed. What is asserted:

* the plan, without MuJoCo: continuous in position and heading through every U and bulb turn,
  never curving tighter than its radius, and sweeping every point of the area (a grid of targets
  all found by the planned paths);
* the authors' trade-off, on the plan with 400 targets shared by every fleet size (common random
  numbers): the mean search time falls as the fleet grows, with diminishing returns (the time
  saved per added UAV shrinks), and the planned sweep time is the worst case;
* the flown search agrees with its plan: the run's detection time is the plan's to within the
  recording step (0.1 s) plus the plan's sampling step (0.05 s) - the tracking loop stays within
  9 mm of the plan (measured 8.8 mm, asserted 2 cm);
* detection happens iff a UAV is within the sensor distance: exactly at the first recorded
  row where the closest UAV is within sensor_radius (never before), and a target the run does
  not reach is reported as not found;
* the turning radius is never violated by the flown path, measured as the curvature of the
  recorded trajectory, also when the limit binds (UAVs launched heading east, turn_margin 0);
* the same scenario and seed give bit-identical arrays, the target comes from the seed and
  from nothing global;
* the searched area and the target are in the recording, read back with rerun's own API;
* bad inputs give one-line errors naming the key.
"""

from __future__ import annotations

import re
import tomllib

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, assert_scenario_error, cli, read_recording, tensor_frames
from formation_mj.sinks import metrics
from formation_mj.controllers import cooperative_search as cs

FILE = ROOT / "scenarios" / "cooperative_search.toml"
SWEEP = ROOT / "scenarios" / "sweeps" / "search_fleet_size.toml"
FLEETS = (2, 3, 4, 6, 12)


def _fleet(n: int) -> list[str]:
    """Overrides for n UAVs abreast on the south edge, gaps 2 sensor_radius (as the sweep spec)."""
    xs = [2.5 + 5.0 * k for k in range(n)]
    return [f"agents.count={n}", f"agents.initial_positions={[[x, 0.0] for x in xs]}",
            f"agents.initial_velocities={[[0.0, 2.0]] * n}"]


def _params(overrides=()):
    return formation_mj.load_scenario(FILE, list(overrides)).controller_params


@pytest.fixture(scope="module")
def run():
    sc = formation_mj.load_scenario(FILE)
    return sc, formation_mj.run(sc)


# ----------------------------------------------------------------------------- the plan
@pytest.mark.parametrize("turn_radius", [2.0, 10.0])  # U turns (D = 20 >= 2 rho = 5) and bulb turns (rho 12.5)
def test_plan_is_continuous_and_within_its_radius(turn_radius):
    p = _params([f"controller.turn_radius={turn_radius}"])
    pl = p.plan
    assert (pl.kind == cs.ARC).sum() == (2 if turn_radius == 2.0 else 3) * len(p.shifts)
    for k in range(len(pl.kind) - 1):
        end = pl.s0[k] + pl.length[k]
        a, ta, _ = cs.plan_point(pl, end - 1e-9)
        b, tb, _ = cs.plan_point(pl, end)
        assert np.linalg.norm(a - b) < 1e-6 and np.linalg.norm(ta - tb) < 1e-6, k
    s = np.linspace(0, pl.sweep_length, 20001)
    kappa = np.array([np.linalg.norm(cs.plan_point(pl, x)[2]) for x in s])
    assert kappa.max() == pytest.approx(1 / p.plan_radius, rel=1e-12)
    # every strip's lanes end on the area's edges; the last strip's eastmost lane is x1 - r
    assert p.offsets[-1, 0] + p.plan.point[-1, 0] == pytest.approx(p.area[2] - p.sensor_radius)


def test_plan_sweeps_every_point_of_the_area():
    for n in FLEETS:
        p = _params(_fleet(n))
        # every 1 m and 1 cm from the edges and corners; points *on* the edge of a swath are at
        # exactly the sensor distance (touching swaths), which a sampled plan may miss by rounding
        xs = np.concatenate([[0.01], np.arange(0.5, 60.0, 1.0) + 0.13, [59.99]])
        ys = np.linspace(0.01, 39.99, 41)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        t = cs.planned_detection_times(p, grid, dt=0.05)
        assert np.isfinite(t).all(), (n, grid[~np.isfinite(t)][:3])
        assert t.max() <= p.sweep_time + 0.05


def test_search_time_falls_with_fleet_size_with_diminishing_returns(record_property):
    rng = np.random.default_rng(2004)
    targets = np.column_stack([rng.uniform(0, 60, 400), rng.uniform(0, 40, 400)])
    mean, worst = [], []
    for n in FLEETS:
        p = _params(_fleet(n))
        t = cs.planned_detection_times(p, targets)
        assert np.isfinite(t).all()
        mean.append(t.mean())
        worst.append(p.sweep_time)
    record_property("mean_search_time", dict(zip(FLEETS, np.round(mean, 2))))
    record_property("sweep_time", dict(zip(FLEETS, np.round(worst, 2))))
    assert np.all(np.diff(mean) < 0) and np.all(np.diff(worst) < 0)
    gain_per_uav = -np.diff(mean) / np.diff(FLEETS)  # seconds saved per added UAV
    assert np.all(np.diff(gain_per_uav) < 0), gain_per_uav
    # the mean is about half the sweep (a uniform target), never more than it
    assert all(0.3 * w < m < 0.7 * w for m, w in zip(mean, worst))


# ----------------------------------------------------------------------------- the run
def test_run_detects_the_target_when_its_plan_says(run, record_property):
    sc, r = run
    p = sc.controller_params
    assert r.diverged is None and p.target_drawn
    m = metrics.compute(r, threshold=sc.metrics.threshold, scenario=sc)
    record_property("detection_time", m["detection_time"])
    planned = cs.planned_detection_times(p, p.target[None], dt=0.05)[0]
    assert m["detection_time"] is not None
    assert abs(m["detection_time"] - planned) <= 0.1 + 0.05 + 1e-9
    assert m["fleet_time"] == pytest.approx(4 * m["detection_time"])
    assert m["sweep_time"] == pytest.approx(p.sweep_time) and m["coverage_final"] == 1.0
    _, e = cs.own_error(r, p)
    assert e.max() < 0.02  # the tracking loop: within 2 cm of the plan (measured 8.8 mm, at the turns' ends)
    speed = np.linalg.norm(r.qvel, axis=-1)
    assert np.abs(speed - p.speed).max() < 0.01 * p.speed
    table = metrics.table(m, "cs")
    assert "target detected [s]" in table and "planned sweep time" in table
    # Its own error (the plan) is reported; the unused [average]'s are not.
    assert "settling time [s]" in table and "p_i - p_i^d" in table
    assert "max |e_L|" not in table and "max |e_q|" not in table and m["tracks_reference"] is False


def test_detection_iff_within_the_sensor_distance(run):
    sc, r = run
    p = sc.controller_params
    when, who, near = cs.detection(r.q[:, :, :2], r.t, p.target, p.sensor_radius)
    k = int(np.flatnonzero(r.t == when)[0])
    assert near[k] <= p.sensor_radius and np.all(near[:k] > p.sensor_radius)
    assert np.linalg.norm(r.q[k, who, :2] - p.target) == near[k]
    # the pure function, on a straight pass at distances just inside and just outside r
    t = np.linspace(0, 10, 101)
    for offset, found in ((p.sensor_radius - 1e-6, True), (p.sensor_radius + 1e-6, False)):
        path = np.stack([np.full_like(t, 5.0 + offset), 2.0 * t - 5.0], axis=-1)[:, None, :]
        got = cs.detection(path, t, np.array([5.0, 5.0]), p.sensor_radius)[0]
        assert (got is not None) == found and (not found or got == pytest.approx(5.0))
    # a target the UAVs do not reach in time is not found (the east strip, 20 s into the run)
    short = formation_mj.load_scenario(FILE, ["duration=20", "controller.target=[55.0, 20.0]"])
    m = metrics.compute(formation_mj.run(short), scenario=short)
    assert m["detection_time"] is None and m["fleet_time"] is None and m["target_distance_min"] > p.sensor_radius
    assert re.search(r"target detected \[s\] +never", metrics.table(m, "cs"))


def _max_curvature_ratio(r, p):
    """max over the flown paths of curvature x turn_radius, and the finite-difference allowance."""
    kappa = cs.curvature(r.q[:, :, :2], r.t)
    x = p.speed * 1.01 * (r.t[1] - r.t[0]) / p.turn_radius
    return float(kappa.max() * p.turn_radius), 2.0 / (1.0 + np.cos(x))


@pytest.mark.parametrize("overrides", [
    [],
    # launched heading east, planned turns at exactly the limit: the limit binds
    ["agents.initial_velocities=[[2.0, 0.0], [2.0, 0.0], [2.0, 0.0], [2.0, 0.0]]", "controller.turn_margin=0"],
])
def test_flown_path_never_turns_tighter_than_the_turning_radius(overrides, record_property):
    """Curvature |q' x q''| / |q'|^3 from central differences of the positions recorded every
    0.05 s. On a circle flown at speed v the differences read (1/R) 2 / (1 + cos(v dt / R)):
    1.0006 / R here. Where the acceleration jumps (the speed band or the turn limit switching in
    or out) the three-point stencil straddles the jump and reads high: measured up to 0.47 % at
    dt 0.05 (0.01 % at 0.025, 0.12 % at 0.0125: a stencil artefact, not a trend with dt), so 1 %
    is allowed there. The law's own command obeys the limit exactly: its lateral acceleration
    (T / m, the bundled point mass is 1 kg with nothing else acting) is at most |q'|^2 / R to
    rounding at every recorded step."""
    sc = formation_mj.load_scenario(FILE, ["duration=40", "output.log_every=1", *overrides])
    r = formation_mj.run(sc)
    p = sc.controller_params
    ratio, allowance = _max_curvature_ratio(r, p)
    record_property("max_curvature_x_R", ratio)
    assert ratio <= allowance + 0.01
    v, a = r.qvel[:, :, :2], r.T[:, :, :2] / 1.0
    sp = np.linalg.norm(v, axis=-1)
    lateral = np.abs(v[..., 0] * a[..., 1] - v[..., 1] * a[..., 0]) / sp
    assert np.all(lateral <= sp ** 2 / p.turn_radius * (1 + 1e-12) + 1e-12)
    if overrides:
        assert ratio > 0.99  # the limit did bind: the test is not vacuous
        assert np.any(lateral >= sp ** 2 / p.turn_radius * (1 - 1e-9))
        # slowed by the catch-up, held in the band [1, 3] m/s: the bound acts where the law is
        # evaluated, so the speed may pass it by one step's braking (measured 0.991 m/s)
        assert sp.min() >= 1.0 - 0.05 and sp.max() <= 3.0 + 0.05 and sp.min() < 1.5


def test_limit_turn_keeps_the_along_part_and_clips_the_normal_part():
    u = np.array([[1.0, 5.0], [0.3, -0.2], [2.0, 3.0]])
    qdot = np.array([[2.0, 0.0], [2.0, 0.0], [0.0, 0.0]])
    out = cs.limit_turn(u, qdot, np.array([0.0, 1.0]), turn_radius=2.0)
    np.testing.assert_allclose(out[0], [1.0, 2.0])  # normal part 5 clipped to v^2 / R = 2
    np.testing.assert_allclose(out[1], u[1])  # within the limit: unchanged
    np.testing.assert_allclose(out[2], [0.0, 3.0])  # at rest: along the plan's heading only
    band = cs.limit_turn(u, qdot, np.array([0.0, 1.0]), 2.0, speed_band=(1.0, 2.0))
    np.testing.assert_allclose(band[0], [0.0, 2.0])  # at the top speed: no more acceleration along
    np.testing.assert_allclose(band[1], [0.0, -0.2])
    slow = cs.limit_turn(-u, 0.5 * qdot, np.array([0.0, 1.0]), 2.0, speed_band=(1.0, 2.0))
    np.testing.assert_allclose(slow[1], [0.0, 0.2])  # below the bottom: no braking


def test_deterministic_with_a_seed_and_no_global_randomness():
    sc = formation_mj.load_scenario(FILE, ["duration=5"])
    np.random.seed(123)
    state = np.random.get_state()[1].copy()
    a, b = formation_mj.run(sc), formation_mj.run(formation_mj.load_scenario(FILE, ["duration=5"]))
    assert np.array_equal(np.random.get_state()[1], state)
    for name in ("q", "qvel", "T", "V"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    targets = {s: tuple(_params([f"seed={s}"]).target) for s in (1, 2, 1)}
    assert len(targets) == 2 and targets[1] == tuple(_params(["seed=1"]).target)
    assert all(0 <= x <= 60 and 0 <= y <= 40 for x, y in targets.values())
    assert tuple(_params(["controller.target=[10.0, 10.0]"]).target) == (10.0, 10.0)


def test_searched_area_and_target_in_the_recording(tmp_path):
    from formation_mj.sinks import recording as R

    sc = formation_mj.load_scenario(FILE, ["duration=40", "controller.target=[22.0, 37.0]"])
    plant = formation_mj.build_plant(sc)
    r = formation_mj.run(sc, plant=plant)
    path = tmp_path / "cs.rrd"
    R.write_recording(path, sc, plant, r)
    table = read_recording(path, ["/field/**"])
    ptable = read_recording(path, ["/world/target"], index=None)
    p = sc.controller_params
    cells = tensor_frames(table, "/field/searched:Tensor:data")
    got = np.array([np.asarray(c["buffer"], dtype=np.float32) for c in cells]).reshape(-1, p.ny, p.nx)
    want = cs.recorded_fields(r, p)["searched"][R.visual_rows(r.t)][:, ::-1]
    np.testing.assert_array_equal(got, want)
    assert got[0].max() == 2.0 and got[-1].max() == 3.0  # the target's cell: found during the run
    assert (got[-1] >= 1).mean() > (got[0] >= 1).mean()  # the searched area grows
    pos = [c for c in ptable.column("/world/target:Points3D:positions").to_pylist() if c is not None]
    np.testing.assert_allclose(np.asarray(pos[0]).reshape(-1, 3)[0], [22.0, 37.0, 0.0], atol=1e-6)


def test_fleet_sweep_spec_validates_and_plots(tmp_path):
    """The bundled sweep: every run validated; two fleet sizes of it run (6 and 12 UAVs, 60 s,
    one seed) write the summary figure and detection time against agents.count."""
    import dataclasses

    from formation_mj.commands import sweep

    spec = sweep.load_spec(SWEEP)
    jobs = sweep.jobs(spec)
    assert len(jobs) == 6 * len(FLEETS) and spec.summary["x"] == "agents.count"
    assert sorted({sweep.get_path(j.data, "agents.count") for j in jobs}) == list(FLEETS)
    axes = tuple(dataclasses.replace(a, values=(a.values[0],) if a.key == "seed" else a.values[-2:])
                 for a in spec.axes)
    small = dataclasses.replace(spec, axes=axes, base_data=sweep.set_values(spec.base_data, {"duration": 60.0}))
    doc = sweep.run_sweep(small, tmp_path, workers=1)
    pts = doc["summary"]["metrics"]["detection_time"]
    assert [p["x"] for p in pts] == [6, 12] and all(p["n"] == 1 for p in pts)
    assert pts[1]["mean"] < pts[0]["mean"]
    assert (tmp_path / f"{spec.name}.sweep.png").stat().st_size > 10000


def test_cli_validate_and_bad_sweep_summary(tmp_path):
    out = cli("validate", FILE)
    assert out.returncode == 0, out.stderr
    bad = tmp_path / "bad.sweep.toml"
    bad.write_text(SWEEP.read_text().replace('base = "../cooperative_search.toml"', f'base = "{FILE}"')
                   .replace('x = "agents.count"', 'x = "agents.cuont"'))
    out = cli("sweep", bad, "--out", tmp_path)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "summary.x: agents.cuont is not set in axis agents's value 0" in out.stderr
    assert "Traceback" not in out.stderr


def _data():
    return tomllib.loads(FILE.read_text())


@pytest.mark.parametrize("where, key, value, path, match", [
    ("controller", "area", [0, 0, -1, 4], "controller.area", "needs x1 > x0 and y1 > y0"),
    ("controller", "sensor_radius", 0.0, "controller.sensor_radius", "must be positive"),
    ("controller", "speed", -2.0, "controller.speed", "must be positive"),
    ("controller", "turn_radius", 0.0, "controller.turn_radius", "must be positive"),
    ("controller", "turn_margin", -0.1, "controller.turn_margin", "must not be negative"),
    ("controller", "min_speed", 2.5, "controller.min_speed", "must contain speed"),
    ("controller", "max_speed", 1.5, "controller.max_speed", "must contain speed"),
    ("controller", "target", [70.0, 3.0], "controller.target", "lies outside the area"),
    ("controller", "cell", 7.0, "controller.cell", "does not divide the area"),
    ("controller", "k_p", 5000.0, "controller.k_p", "is unstable"),
    ("controller", "bogus", 1.0, "controller.bogus", "unknown key"),
    ("agents", "initial_positions", [[2.5, 0], [7.5, 1], [12.5, 0], [17.5, 0]], "agents.initial_positions[1]",
     "one line abreast"),
    ("agents", "initial_positions", [[2.5, 0], [7.5, 0], [14.0, 0], [17.5, 0]], "agents.initial_positions[2]",
     "exceeds 2 x controller.sensor_radius"),
    ("agents", "initial_positions", [[7.5, 0], [2.5, 0], [12.5, 0], [17.5, 0]], "agents.initial_positions[1]",
     "west to east"),
    ("agents", "initial_positions", [[4.0, 0], [8, 0], [12, 0], [16, 0]], "agents.initial_positions[0]",
     "west edge goes unseen"),
    ("agents", "initial_positions", [[2.5, 3], [7.5, 3], [12.5, 3], [17.5, 3]], "agents.initial_positions",
     "north of the area's south edge"),
    ("agents", "model", "arm_2link", "controller.kind", "flies planar point masses"),
])
def test_bad_values_name_the_key(where, key, value, path, match):
    data = _data()
    data[where][key] = value
    assert_scenario_error(data, path, match, base_dir=FILE.parent)


def test_formation_table_is_optional_only_for_laws_without_one():
    data = _data()
    assert "formation" not in data
    formation_mj.scenario_from_dict(data, base_dir=FILE.parent)  # valid as bundled
    pher = tomllib.loads((ROOT / "scenarios" / "pheromones_uav.toml").read_text())
    del pher["formation"]
    assert_scenario_error(pher, "formation", "missing", base_dir=FILE.parent)
