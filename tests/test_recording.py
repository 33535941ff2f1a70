"""The Rerun recording: valid file, values read back with rerun's own query API, blueprint, bodies.

The recording is read back with rerun-sdk[catalog] 0.41: a local ``rr.server.Server`` holding
the files as datasets, queried through its ``CatalogClient`` (``dataset.reader(index=...)`` is a
DataFusion DataFrame); the blueprint store is read with ``rr.chunk.RrdReader``.
"""

from __future__ import annotations

import importlib.util
import subprocess
from pathlib import Path

import mujoco
import numpy as np
import pytest

import formation_mj
from conftest import read_recording, recording_contents
from formation_mj.sinks import recording as R
from formation_mj.sinks.viewer import rerun_executable

rr = pytest.importorskip("rerun")
pytest.importorskip("datafusion")

ROOT = Path(__file__).resolve().parent.parent
SEED = ROOT / "scenarios" / "seed_ch6_ct.toml"

SLIDING_CONTROLLER = """[controller]
kind = "sliding_mode"
lambda = 2.0
gamma = 200.0
m1 = 120.0
m2 = 0.0
switching = "saturation"
boundary_layer = 1.0

[estimate]
masses = [37, 24, 35, 9]
"""

# A constant-inertia-free agent (hinge with an offset centre of mass: M depends on theta) with
# box and sphere geoms, to exercise Boxes3D and the per-frame S^-1 of the desired positions.
OFFSET_BODY = """name = "offset_body"
duration = 1.0
[sim]
timestep = 0.01
gravity = [0, 0, 0]
[agents]
model = "planar_body_offset"
count = 3
masses = [2, 3, 4]
initial_positions = [[0, 0, 0], [-1, -1, 0.5], [1, -2, -0.5]]
[average]
kind = "polynomial"
coefficients = [[0, 0.3], [0, 0.2], [0, 0.5]]
[formation]
initial = [[0, 2, 0], [2, 0, 0]]
[controller]
kind = "computed_torque"
kp = 10.0
kv = 5.0
"""


def _sliding_toml(tmp: Path) -> Path:
    text = SEED.read_text()
    text = text[:text.index("[controller]")] + SLIDING_CONTROLLER
    path = tmp / "seed_smc.toml"
    path.write_text(text)
    return path


def _make(path: Path, scenario_path: Path, overrides=()):
    scenario = formation_mj.load_scenario(scenario_path, overrides=list(overrides))
    plant = formation_mj.build_plant(scenario)
    result = formation_mj.run(scenario, plant=plant)
    assert result.diverged is None
    R.write_recording(path, scenario, plant, result)
    return {"path": path, "scenario": scenario, "plant": plant, "result": result}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recording")
    offset_toml = tmp / "offset.toml"
    offset_toml.write_text(OFFSET_BODY)
    return {
        "ct": _make(tmp / "ct.rrd", SEED, ["duration=2"]),
        "smc": _make(tmp / "smc.rrd", _sliding_toml(tmp), ["duration=2"]),
        "offset": _make(tmp / "offset.rrd", offset_toml),
    }


@pytest.fixture(scope="module")
def server(runs):
    with rr.server.Server(host="127.0.0.1", datasets={k: [v["path"]] for k, v in runs.items()}) as srv:
        yield srv.client()


def _read(client, name: str, contents, index: str | None = "sim_time"):
    """The dataset's rows (sorted by time) as a dict of columns."""
    df = client.get_dataset(name).filter_contents(contents).reader(index=index)
    table = df.to_arrow_table()
    if index is not None:
        table = table.sort_by(index)
    return table


def _scalar_column(table, path: str) -> np.ndarray:
    """A series entity's values, (N, K): one column per component (instance)."""
    col = table.column(f"{path}:Scalars:scalars").to_pylist()
    assert all(c is not None for c in col), path
    return np.array(col, dtype=np.float64)


def _ns(table) -> np.ndarray:
    return table.column("sim_time").cast("int64").to_numpy()


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["ct", "smc", "offset"])
def test_rrd_verify(runs, name):
    proc = subprocess.run([rerun_executable(), "rrd", "verify", str(runs[name]["path"])],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


def test_one_timeline_only(server):
    for name in ("ct", "smc"):
        schema = server.get_dataset(name).schema()
        assert [c.name for c in schema.index_columns()] == ["sim_time"]


def test_error_series_equal_result(runs, server):
    r = runs["ct"]["result"]
    n, m = r.e.shape[1:]
    names = runs["ct"]["scenario"].agents.info.joint_names
    assert names == ("x", "y")
    table = _read(server, "ct", ["/errors/**"])
    # Every step is there, at t rounded to the nearest ns.
    assert len(table) == len(r.t) == 201
    np.testing.assert_array_equal(_ns(table), np.rint(r.t * 1e9).astype(np.int64))
    # rerun's Scalar is float64: the values are the result's, bit for bit; one entity per group,
    # one instance per component, in the order of the labels.
    np.testing.assert_array_equal(_scalar_column(table, "/errors/e_L"), r.e[:, 0])
    eE = _scalar_column(table, "/errors/e_E")
    assert eE.shape == (len(r.t), (n - 1) * m)
    np.testing.assert_array_equal(eE.reshape(-1, n - 1, m), r.e[:, 1:])
    layout = {p: labels for p, _, labels in R.series_layout(r, names)}
    assert layout["/errors/e_E"][(2 - 1) * m + 1] == "e_E[2].y"
    np.testing.assert_array_equal(eE[:, layout["/errors/e_E"].index("e_E[2].y")], r.e[:, 2, 1])


def test_sliding_inputs_and_V_equal_result(runs, server):
    r = runs["smc"]["result"]
    assert r.s is not None
    n, m = r.s.shape[1:]
    table = _read(server, "smc", ["/sliding/**", "/inputs/**", "/physical/**", "/lyapunov/**"])
    assert len(table) == len(r.t)
    for path, values, labels in R.series_layout(r, ("x", "y")):
        got = _scalar_column(table, path) if not path.startswith("/errors") else None
        if got is not None:
            np.testing.assert_array_equal(got, values, err_msg=path)
    np.testing.assert_array_equal(_scalar_column(table, "/sliding/s_E").reshape(-1, n - 1, m), r.s[:, 1:])
    np.testing.assert_array_equal(_scalar_column(table, "/inputs/T_a/T_L"), r.ua[:, 0])
    np.testing.assert_array_equal(_scalar_column(table, "/inputs/T").reshape(-1, n, m), r.T)
    np.testing.assert_array_equal(_scalar_column(table, "/lyapunov/V")[:, 0], r.V)


def test_physical_error_read_back_equals_q_minus_q_des(runs, server):
    """The recording's /physical/e_q and edot_q (read back with rerun's own API) are the result's, bit
    for bit, on the configuration-dependent planar body too, and e_q is q - q_des there."""
    for name in ("ct", "offset"):
        r = runs[name]["result"]
        n, m = r.q.shape[1:]
        table = _read(server, name, ["/physical/**"])
        got = _scalar_column(table, "/physical/e_q").reshape(-1, n, m)
        np.testing.assert_array_equal(got, r.e_q)
        np.testing.assert_array_equal(_scalar_column(table, "/physical/edot_q").reshape(-1, n, m), r.edot_q)
        np.testing.assert_array_equal(r.e_q, r.q - r.q_des)


def test_no_sliding_entities_without_s(server):
    paths = server.get_dataset("ct").schema().entity_paths()
    assert not [p for p in paths if p.startswith("/sliding")]
    assert "/lyapunov/V" in paths and "/inputs/T" in paths


def test_entities(runs, server):
    for name in ("ct", "offset"):
        paths = set(server.get_dataset(name).schema().entity_paths())
        expected = {"/world", "/xyt", "/world/trails", "/world/desired_trails", "/world/desired",
                    "/xyt/trajectories", "/xyt/desired", "/xyt/now", "/lyapunov/V"}
        assert expected <= paths, expected - paths
        bodies = {p for p in paths if p.startswith("/world/bodies/")}
        assert bodies == ({R.BODY_ENTITIES["ellipsoids"]} if name == "ct" else
                          {R.BODY_ENTITIES["ellipsoids"], R.BODY_ENTITIES["boxes"]})
    # One entity per geom kind, not per agent: n instances of the sphere in one entity.
    schema = server.get_dataset("ct").schema()
    assert not schema.column_for(R.BODY_ENTITIES["ellipsoids"], "Ellipsoids3D:centers").is_static
    assert schema.column_for(R.BODY_ENTITIES["ellipsoids"], "Ellipsoids3D:half_sizes").is_static
    static = _read(server, "ct", ["/world/trails"], index=None)
    strips = static.column("/world/trails:LineStrips3D:strips").to_pylist()[0]
    rows = R.visual_rows(runs["ct"]["result"].t)
    assert len(strips) == 4 and all(len(s) == len(rows) for s in strips)


def test_series_styling_is_static(server):
    table = _read(server, "smc", ["/errors/e_E"], index=None)
    labels = table.column("/errors/e_E:SeriesLines:names").to_pylist()[0]
    assert labels[:3] == ["e_E[1].x", "e_E[1].y", "e_E[2].x"]
    schema = server.get_dataset("smc").schema()
    col = schema.column_for("/sliding/s_L", "SeriesLines:names")
    assert col is not None and col.is_static


def _blueprint_values(path: Path) -> dict:
    """Component name -> list of values over the blueprint store's chunks."""
    reader = rr.chunk.RrdReader(path)
    stores = reader.blueprints()
    assert len(stores) == 1, "one blueprint, sent once"
    out: dict = {}
    for chunk in reader.stream(store=stores[0]).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            out.setdefault(name, []).extend(batch.column(name).to_pylist())
    return out


def _flat(values) -> list:
    flat = []
    for v in values:
        flat.extend(v if isinstance(v, list) else [v])
    return flat


@pytest.mark.parametrize("name", ["ct", "smc"])
def test_blueprint(runs, name):
    values = _blueprint_values(runs[name]["path"])
    views = set(_flat(values["ViewBlueprint:display_name"]))
    # legends are in the titles (rerun's own would cover data): names start with the panel's name
    expected = ["Agents (following the group)", "Formation: q_i - q_L", "Errors e_L", "Errors e_E", "Inputs T_a",
                "Inputs T_i", "Lyapunov V", "Fig. 6.4: x-y-t", "log10 max|e|: blue e_L, orange e_E, black threshold"]
    for prefix in expected:
        assert any(v.startswith(prefix) for v in views), (prefix, views)
    assert "Errors e_L: blue e_L.x, orange e_L.y" in views
    assert any(v.startswith("Sliding variable s") for v in views) == (name == "smc")
    origins = set(_flat(values["ViewBlueprint:space_origin"]))
    assert {"/formation", "/world/group", "/xyt", "/errors", "/log_errors", "/inputs/T_a", "/inputs",
            "/lyapunov"} <= origins
    assert set(_flat(values["PlotLegend:visible"])) == {False}
    assert set(_flat(values["TimePanelBlueprint:timeline"])) == {"sim_time"}


def _poses(server, name, entity, centre_component):
    table = _read(server, name, [entity])
    cols = table.column_names
    return (table, _ns(table), table.column(f"{entity}:{centre_component}").to_pylist(),
            table.column(f"{entity}:{centre_component.split(':')[0]}:quaternions").to_pylist(), cols)


@pytest.mark.parametrize("name,entity,kind", [("ct", R.BODY_ENTITIES["ellipsoids"], "ellipsoids"),
                                              ("offset", R.BODY_ENTITIES["boxes"], "boxes"),
                                              ("offset", R.BODY_ENTITIES["ellipsoids"], "ellipsoids")])
def test_body_poses_decimated_and_correct(runs, server, name, entity, kind):
    run = runs[name]
    r, plant = run["result"], run["plant"]
    model = plant.model
    archetype = {"ellipsoids": "Ellipsoids3D", "boxes": "Boxes3D"}[kind]
    table, ns, centres, quats, _ = _poses(server, name, entity, f"{archetype}:centers")
    rows = R.visual_rows(r.t)
    # Decimated to <= 30 Hz of sim time (every 4th row at dt = 0.01 s, plus the last), not per step.
    assert len(rows) == len(table) < len(r.t) / 3
    assert len(table) == len(np.arange(0, len(r.t), 4)) + (0 if (len(r.t) - 1) % 4 == 0 else 1)
    np.testing.assert_array_equal(ns, np.rint(r.t[rows] * 1e9).astype(np.int64))
    assert np.diff(r.t[rows]).min() >= 1 / 30 - 1e-9
    # The poses are the plant's geom poses at those rows (float32 in rerun's Vec3D/Quaternion).
    gtype = {"ellipsoids": (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID),
             "boxes": (mujoco.mjtGeom.mjGEOM_BOX,)}[kind]
    gtype = {int(x) for x in gtype}
    gids = [int(g) for gs in plant.layout.geom_ids for g in gs if int(model.geom_type[g]) in gtype]
    d = mujoco.MjData(model)
    for f in (0, len(rows) // 2, len(rows) - 1):
        d.qpos[:] = r.q[rows[f]].ravel()
        mujoco.mj_kinematics(model, d)
        c = np.array(centres[f])
        q = np.array(quats[f])
        assert c.shape == (len(gids), 3)
        np.testing.assert_allclose(c, d.geom_xpos[gids], rtol=0, atol=1e-5 * (1 + np.abs(d.geom_xpos[gids]).max()))
        for j, g in enumerate(gids):
            wxyz = np.zeros(4)
            mujoco.mju_mat2Quat(wxyz, d.geom_xmat[g])
            ref = np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])
            assert min(np.abs(q[j] - ref).max(), np.abs(q[j] + ref).max()) < 1e-6
    # Sizes and colours are static, logged once.
    static = _read(server, name, [entity], index=None)
    sizes = np.array(static.column(f"{entity}:{archetype}:half_sizes").to_pylist()[0])
    assert sizes.shape == (len(gids), 3)


def test_desired_markers(runs, server):
    for name in ("ct", "smc", "offset"):
        r, plant = runs[name]["result"], runs[name]["plant"]
        table = _read(server, name, ["/world/desired"])
        rows = R.visual_rows(r.t)
        assert len(table) == len(rows)
        pos = np.array([np.array(p) for p in table.column("/world/desired:Points3D:positions").to_pylist()])
        assert pos.shape == (len(rows), plant.layout.n, 3)
        # Consecutive differences are the desired formation coordinates q_E^d (x, y).
        diff = pos[:, :-1, :2] - pos[:, 1:, :2]
        np.testing.assert_allclose(diff, r.qa_des[rows, 1:, :2], atol=1e-4 * (1 + np.abs(pos).max()))


def test_desired_q_inverts_the_decomposition(runs):
    # For constant inertia q_des = S^-1 q_a^d with the agents' true masses (the inverse of
    # (3.3) with (3.2)), whatever the controller believes; the law's own target, with the
    # believed masses, is q - S_est^-1 e (S is linear and constant).
    run = runs["smc"]
    r = run["result"]
    true = formation_mj.maths.decomposition.Decomposition(
        np.einsum("i,ab->iab", np.array(run["scenario"].agents.masses, dtype=float), np.eye(2)))
    believed = formation_mj.maths.decomposition.Decomposition(
        np.einsum("i,ab->iab", np.array([37.0, 24, 35, 9]), np.eye(2)))
    for k in R.visual_rows(r.t):
        np.testing.assert_allclose(r.q_des[k], true.S_inv(r.qa_des[k]), atol=1e-12)
        np.testing.assert_allclose(believed.S_inv(r.qa_des[k]), r.q[k] - believed.S_inv(r.e[k]), atol=1e-9)


def test_mat_to_quat_matches_mujoco():
    rng = np.random.default_rng(1)
    qs = rng.normal(size=(500, 4))
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    mats = np.zeros((500, 9))
    for q, mat in zip(qs, mats):
        mujoco.mju_quat2Mat(mat, q)
    out = R.mat_to_quat_xyzw(mats.reshape(500, 3, 3))
    ref = qs[:, [1, 2, 3, 0]]
    err = np.minimum(np.abs(out - ref).max(axis=1), np.abs(out + ref).max(axis=1))
    assert err.max() < 1e-12


def test_visual_rows():
    t = np.arange(201) * 0.01
    rows = R.visual_rows(t)
    assert rows[0] == 0 and rows[-1] == 200 and np.all(np.diff(rows) == 4)
    t = np.arange(11) * 0.1  # slower than 30 Hz: every row
    np.testing.assert_array_equal(R.visual_rows(t), np.arange(11))
    np.testing.assert_array_equal(R.visual_rows(np.arange(202) * 0.01)[-2:], [200, 201])


def test_large_groups_log_summaries_not_one_series_per_coordinate(tmp_path):
    """Above MAX_SERIES_AGENTS agents the E rows and inputs go to the viewer as max-abs / RMS
    series (the npz keeps every coordinate): 40 agents give a handful of series, not 240."""
    n = R.MAX_SERIES_AGENTS + 8
    d = {"name": "big", "duration": 0.5, "sim": {"gravity": [0, 0, 0]},
         "agents": {"model": "point_mass", "count": n, "initial_positions": [[2.0 * i, 0.0] for i in range(n)]},
         "average": {"kind": "polynomial", "coefficients": [[0, 1.0], [0, 0]]},
         "formation": {"initial": [[-2.0, 0.5]] * (n - 1)},
         "controller": {"kind": "computed_torque", "kp": 10.0, "kv": 5.0}}
    sc = formation_mj.scenario_from_dict(d)
    plant = formation_mj.build_plant(sc)
    result = formation_mj.run(sc, plant=plant)
    path = tmp_path / "big.rrd"
    R.write_recording(path, sc, plant, result)
    with rr.server.Server(host="127.0.0.1", datasets={"big": [path]}) as srv:
        client = srv.client()
        paths = [p for p in client.get_dataset("big").schema().entity_paths() if p.startswith(("/errors", "/inputs"))]
        assert len(paths) < 10, paths
        table = _read(client, "big", ["/errors/e_E_summary"])
        got = _scalar_column(table, "/errors/e_E_summary")
        assert got.shape[1] == 4  # max abs and RMS for x and y, not 2 x 39 lines
        np.testing.assert_array_equal(got[:, 0], np.abs(result.e[:, 1:, 0]).max(axis=1))
        # the formation view still holds every agent, without labels over them; log errors stay 3 lines
        rows = R.visual_rows(result.t)
        table = _read(client, "big", ["/formation/agents"])
        assert _frames(table, "/formation/agents:Points3D:positions").shape == (len(rows), n, 3)
        static = _read(client, "big", ["/formation/agents", "/world/agents"], index=None)
        assert static.column("/formation/agents:Points3D:show_labels").to_pylist()[0] == [False]
        assert static.column("/world/agents:Points3D:show_labels").to_pylist()[0] == [False]
        assert _scalar_column(_read(client, "big", ["/log_errors/e"]), "/log_errors/e").shape[1] == 3


# -- the formation view, agents' labels, log errors ---------------------------------------------------
def _frames(table, path: str) -> np.ndarray:
    return np.array([np.array(p) for p in table.column(path).to_pylist()])


@pytest.mark.parametrize("name", ["ct", "smc", "offset"])
def test_formation_view_is_the_group_frame(runs, server, name):
    """formation/agents holds q_i - q_L and formation/desired q_i^d - q_L^d at the visual rows;
    the desired slots' neighbour differences are the reference q_E^d (the shape asked for)."""
    r, sc, plant = runs[name]["result"], runs[name]["scenario"], runs[name]["plant"]
    rows = R.visual_rows(r.t)
    n, m = r.q.shape[1:]
    table = _read(server, name, ["/formation/**"])
    assert len(table) == len(rows)
    np.testing.assert_array_equal(_ns(table), np.rint(r.t[rows] * 1e9).astype(np.int64))
    agents = _frames(table, "/formation/agents:Points3D:positions")
    desired = _frames(table, "/formation/desired:Points3D:positions")
    assert agents.shape == desired.shape == (len(rows), n, 3)
    k = min(m, 3)
    scale = 1 + np.abs(r.q).max()
    # float32 in rerun's Vec3D: relative 1e-7 of the positions' scale
    np.testing.assert_allclose(agents[..., :k], (r.q[rows] - r.qa[rows, :1])[..., :k], atol=1e-6 * scale)
    np.testing.assert_allclose(desired[:, :-1, :k] - desired[:, 1:, :k], r.qa_des[rows, 1:, :k], atol=1e-6 * scale)
    qd = R._desired_q(sc, plant, r, rows)
    np.testing.assert_allclose(desired[..., :k], (qd - r.qa_des[rows, :1])[..., :k], atol=1e-6 * scale)
    # links: one strip per frame, the neighbour chain through the agents (and the slots)
    links = table.column("/formation/links:LineStrips3D:strips").to_pylist()
    assert all(len(f) == 1 for f in links)
    np.testing.assert_array_equal(np.array([f[0] for f in links]), agents)
    dlinks = table.column("/formation/desired_links:LineStrips3D:strips").to_pylist()
    np.testing.assert_array_equal(np.array([f[0] for f in dlinks]), desired)


def test_seed_formation_slots_are_the_line(runs, server):
    """Until 10 s the seed's desired formation is the line of the report's fig. 6.4: slots 10 m
    apart in y (q_E^d = (0, 10)), whatever the group's path."""
    table = _read(server, "ct", ["/formation/desired"])
    slots = _frames(table, "/formation/desired:Points3D:positions")[-1]
    np.testing.assert_allclose(np.diff(slots[:, 1]), -10.0, atol=1e-4)
    np.testing.assert_allclose(np.diff(slots[:, 0]), 0.0, atol=1e-4)


def test_agents_are_labelled_on_their_bodies(runs, server):
    r = runs["ct"]["result"]
    rows = R.visual_rows(r.t)
    static = _read(server, "ct", ["/world/agents", "/world/trails"], index=None)
    assert static.column("/world/agents:Points3D:labels").to_pylist()[0] == ["agent0", "agent1", "agent2", "agent3"]
    assert static.column("/world/agents:Points3D:show_labels").to_pylist()[0] == [True]
    # the trails keep their names for hovering but do not draw them (they sat mid-trail)
    assert static.column("/world/trails:LineStrips3D:show_labels").to_pylist()[0] == [False]
    table = _read(server, "ct", ["/world/agents", "/world/group"])
    pos = _frames(table, "/world/agents:Points3D:positions")
    np.testing.assert_allclose(pos[..., :2], r.q[rows], atol=1e-5 * (1 + np.abs(r.q).max()))
    # the 3-D view's frame follows the group: its translation is the agents' centroid
    centre = _frames(table, "/world/group:Transform3D:translation")
    np.testing.assert_allclose(centre.reshape(-1, 3), pos.mean(axis=1), atol=1e-5 * (1 + np.abs(pos).max()))


@pytest.mark.parametrize("name", ["ct", "smc"])
def test_log_errors_span_the_whole_range(runs, server, name):
    r, sc = runs[name]["result"], runs[name]["scenario"]
    table = _read(server, name, ["/log_errors/**"])
    got = _scalar_column(table, "/log_errors/e")
    assert got.shape == (len(r.t), 3)
    a = np.abs(r.e)
    with np.errstate(divide="ignore"):
        np.testing.assert_array_equal(got[:, 0], np.maximum(np.log10(a[:, 0].max(axis=1)), -16.0))
        np.testing.assert_array_equal(got[:, 1], np.maximum(np.log10(a[:, 1:].max(axis=(1, 2))), -16.0))
    assert np.all(got[:, 2] == np.log10(sc.metrics.threshold))
    # metres at the start (the seed starts 9-13 m off its line); computed torque: a decade lower after 2 s
    assert got[0, :2].max() > 0.9
    if name == "ct":
        assert got[-1, :2].max() < got[0, :2].max() - 0.9
    names = _read(server, name, ["/log_errors/e"], index=None).column("/log_errors/e:SeriesLines:names").to_pylist()[0]
    assert names == ["log10 max|e_L|", "log10 max|e_E|", f"settling threshold {sc.metrics.threshold:g}"]


def test_row_max_and_bounds_equal_numpy_reductions():
    """shape.row_max / shape.bounds (reductions over contiguous transposes) give numpy's own
    axis reductions exactly, NaN and infinities included."""
    from formation_mj.maths import shape

    rng = np.random.default_rng(3)
    a = rng.normal(size=(501, 4, 2))
    a[7, 2, 1], a[9, 0, 0], a[11, 3, 1] = np.nan, np.inf, -np.inf
    np.testing.assert_array_equal(shape.row_max(a), a.max(axis=(1, 2)))
    np.testing.assert_array_equal(shape.row_max(a[:, 1:]), a[:, 1:].max(axis=(1, 2)))
    np.testing.assert_array_equal(shape.row_max(a[:, 0]), a[:, 0].max(axis=1))
    assert shape.row_max(np.zeros((0, 3, 2))).shape == (0,)
    p = rng.normal(size=(300, 4, 3)).astype(np.float32)
    lo, hi = shape.bounds(p)
    np.testing.assert_array_equal(lo, p.reshape(-1, 3).min(axis=0))
    np.testing.assert_array_equal(hi, p.reshape(-1, 3).max(axis=0))


def test_series_styling_read_back(runs, server):
    """The time series' static styling as read back: one colour per line (the palette in order,
    the settling threshold black), widths 1.5 (threshold 1.0), a one-line series dark grey."""
    def packed(rgb):
        r, g, b = (int(c) for c in rgb)
        return (r << 24) | (g << 16) | (b << 8) | 255

    for path, k_lines, threshold in (("/errors/e_E", 6, False), ("/log_errors/e", 3, True),
                                     ("/lyapunov/V", 1, False)):
        table = _read(server, "ct", [path], index=None)
        colors = table.column(f"{path}:SeriesLines:colors").to_pylist()[0]
        widths = table.column(f"{path}:SeriesLines:widths").to_pylist()[0]
        if k_lines == 1:
            assert colors == [packed((20, 20, 20))] and widths == [1.5]
            continue
        expected = [packed(R.PALETTE[k % len(R.PALETTE)]) for k in range(k_lines)]
        wexp = [1.5] * k_lines
        if threshold:
            expected[-1], wexp[-1] = packed((0, 0, 0)), 1.0
        assert colors == expected, path
        assert widths == wexp, path


def test_log_error_lines_are_generic_over_error_series():
    from formation_mj.maths import shape

    err = np.zeros((3, 4, 2))
    err[0] = 1.0
    err[1, 2, 1] = -1e-9
    vals, labels = shape.log_error_lines("e", err, per_row_limit=32)
    assert labels[:2] == ["log10 max|e_L|", "log10 max|e_E|"] and labels[2:] == [
        "log10 max|e_E[1]|", "log10 max|e_E[2]|", "log10 max|e_E[3]|"]
    np.testing.assert_array_equal(vals[0], 0.0)
    assert vals[1, 1] == pytest.approx(-9) and vals[1, 3] == pytest.approx(-9)
    assert vals[2].tolist() == [-16.0] * 5  # exact zeros at the floor, not -inf
    # a physical error per agent (e_q = q - q_des): lines over all agents and per agent
    vals, labels = shape.log_error_lines("e_q", err, rows="agents", per_row_limit=32)
    assert labels == ["log10 max|e_q|"] + [f"log10 max|e_q[{i}]|" for i in range(4)]
    assert vals[1, 0] == pytest.approx(-9) and vals[1, 3] == pytest.approx(-9) and vals[1, 1] == -16.0

    class WithPhysical:  # a run that carries e_q gets a second series, drawn by the viewer and figure
        e = err
        e_q = err

    assert [(nm, kind) for nm, _, kind in shape.error_series(WithPhysical)] == [("e", "decomposed"),
                                                                                ("e_q", "agents")]


# -- the stored content against the writer before its speed-up ---------------------------------
#: The commit whose recording.py is the reference: the rrd write was made faster after it
#: (arrow-built component arrays, the order of the sends), with the stored content unchanged.
#: A change that means to alter what a recording stores moves this to its own parent commit.
REFERENCE_COMMIT = "7247ca5"


@pytest.fixture(scope="module")
def reference_writer(tmp_path_factory):
    """formation_mj/sinks/recording.py as of REFERENCE_COMMIT, imported from git as a module of the
    package (so its relative imports resolve to today's helpers)."""
    proc = subprocess.run(["git", "show", f"{REFERENCE_COMMIT}:formation_mj/sinks/recording.py"], cwd=ROOT,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"no git history with {REFERENCE_COMMIT} here: {proc.stderr.strip()}")
    path = tmp_path_factory.mktemp("reference") / "recording_reference.py"
    path.write_text(proc.stdout)
    spec = importlib.util.spec_from_file_location("formation_mj.sinks._recording_reference", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def more_runs(tmp_path_factory):
    """Runs with what the fixture ``runs`` lacks: arm geoms (capsules, cylinders, meshes as boxes)
    and a law's recorded fields (tensors) and points."""
    tmp = tmp_path_factory.mktemp("recording_more")
    return {"arms": _make(tmp / "arms.rrd", ROOT / "scenarios" / "arms_6dof_formation.toml", ["duration=0.3"]),
            "pheromones": _make(tmp / "pheromones.rrd", ROOT / "scenarios" / "pheromones_uav.toml", ["duration=2"])}


def _assert_same_tables(got, want, what):
    clock = ("rerun_segment_id", "log_time")  # the recording's id and the wall clock of the write
    names = sorted(c for c in got.column_names if c not in clock)
    assert names == sorted(c for c in want.column_names if c not in clock), what
    assert got.num_rows == want.num_rows, what
    for name in names:
        assert got.column(name).equals(want.column(name)), (what, name)


@pytest.mark.parametrize("name", ["ct", "smc", "offset", "arms", "pheromones"])
def test_content_equals_the_reference_writer(runs, more_runs, reference_writer, tmp_path, name):
    """The recording stores what REFERENCE_COMMIT's writer stored for the same run: every temporal
    and static column as rerun's dataframe API reads it, and every chunk row of the recording and
    blueprint stores, bit for bit (values, arrow types, component types, archetypes)."""
    run = {**runs, **more_runs}[name]
    ref = tmp_path / "reference.rrd"
    reference_writer.write_recording(ref, run["scenario"], run["plant"], run["result"])
    for index in ("sim_time", None):
        _assert_same_tables(read_recording(run["path"], ["/**"], index=index),
                            read_recording(ref, ["/**"], index=index), (name, index))
    for store in ("recording", "blueprint"):
        got, want = recording_contents(run["path"], store=store), recording_contents(ref, store=store)
        assert sorted(got) == sorted(want), (name, store)
        for entity in want:  # compared as repr: bit for bit (-0.0 is not 0.0, and nan is nan)
            assert ({repr(k): repr(rows) for k, rows in got[entity].items()}
                    == {repr(k): repr(rows) for k, rows in want[entity].items()}), (name, store, entity)


def test_prefixed_run_equals_the_reference_writer(runs, reference_writer, tmp_path):
    """``log_run`` under a prefix (what ``formation-mj compare`` writes, one run per prefix)
    stores what REFERENCE_COMMIT's ``log_run`` stored, bit for bit."""
    run = runs["smc"]
    paths = {}
    for name, module in (("new", R), ("reference", reference_writer)):
        paths[name] = tmp_path / f"{name}.rrd"
        rec = rr.RecordingStream(R.APPLICATION_ID)
        rec.save(str(paths[name]))
        module.log_run(rec, run["scenario"], run["plant"], run["result"], prefix="/smc")
        rec.flush()
        rec.disconnect()
    got, want = (recording_contents(paths[k]) for k in ("new", "reference"))
    assert "/smc/errors/e_L" in got and sorted(got) == sorted(want)
    for entity in want:
        assert ({repr(k): repr(rows) for k, rows in got[entity].items()}
                == {repr(k): repr(rows) for k, rows in want[entity].items()}), entity


def test_style_stores_what_the_archetype_stores():
    """The static styling rows are logged as arrow arrays under the archetypes' descriptors
    (``R._style``) instead of through the archetypes' constructors: for every archetype and
    field the writer uses, the descriptors (component, component type, archetype), the arrow
    types and the values are the constructor's (without needing git history, as the reference
    comparison above does)."""
    def batches(arch):
        return sorted((str(b.component_descriptor()), b.component_descriptor().component_type,
                       b.component_descriptor().archetype, str(b.as_arrow_array().type),
                       b.as_arrow_array().to_pylist()) for b in arch.as_component_batches())

    rgb = np.array([(31, 119, 180), (255, 127, 14)], dtype=np.uint8)
    rgba = np.array([(10, 20, 30, 255), (40, 50, 60, 128)], dtype=np.uint8)
    strips = R._strips(np.arange(12, dtype=np.float32).reshape(2, 2, 3))
    size = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], dtype=np.float32)
    cases = [
        (rr.SeriesLines(names=["a", "b"], colors=rgb, widths=[1.5, 1.0]),
         R._style(rr.SeriesLines, names=R._texts(["a", "b"], rr.components.Name), colors=R._colors(rgb),
                  widths=R._floats([1.5, 1.0], rr.components.StrokeWidth))),
        (rr.LineStrips3D(strips, colors=rgb, radii=rr.Radius.ui_points(1.5), labels=["x", "y"], show_labels=False),
         R._style(rr.LineStrips3D, strips=strips, colors=R._colors(rgb), radii=R._radius(1.5),
                  labels=R._texts(["x", "y"]), show_labels=R._flag(False))),
        (rr.Points3D.from_fields(colors=rgb, radii=rr.Radius.ui_points(6.0), labels=["x", "y"], show_labels=True),
         R._style(rr.Points3D, colors=R._colors(rgb), radii=R._radius(6.0), labels=R._texts(["x", "y"]),
                  show_labels=R._flag(True))),
        (rr.Points3D([[0.0, 0.0, 0.0]], radii=rr.Radius.ui_points(2.0), colors=[(90, 90, 90)]),
         R._style(rr.Points3D, positions=R._vec3(np.zeros((1, 3))), radii=R._radius(2.0),
                  colors=R._colors([(90, 90, 90)]))),
        (rr.Ellipsoids3D.from_fields(half_sizes=size, fill_mode=rr.components.FillMode.Solid, colors=rgba,
                                     labels=["g0", "g1"], show_labels=False),
         R._style(rr.Ellipsoids3D, half_sizes=R._vec3(size, rr.components.HalfSize3D), fill_mode=R._FILL_SOLID,
                  colors=R._rgba(rgba), labels=R._texts(["g0", "g1"]), show_labels=R._flag(False))),
        (rr.Capsules3D.from_fields(lengths=size[:, 0], radii=size[:, 1], colors=rgba, labels=["g0", "g1"]),
         R._style(rr.Capsules3D, lengths=R._floats(size[:, 0], rr.components.Length),
                  radii=R._floats(size[:, 1], rr.components.Radius), colors=R._rgba(rgba),
                  labels=R._texts(["g0", "g1"]))),
    ]
    for archetype, styled in cases:
        assert batches(styled) == batches(archetype), type(archetype).__name__


def test_the_readme_s_marker_colours_are_the_recorded_ones(runs, server):
    """The README's Agents view: trails, desired-position dots and agent points in each agent's
    palette colour (agent0 blue, agent1 orange, agent2 green), the desired paths lighter; read
    back from the recording, so a change of either the code or the text fails here."""
    from conftest import ROOT

    def packed(rgb):
        r, g, b = (int(c) for c in rgb)
        return (r << 24) | (g << 16) | (b << 8) | 255

    n = runs["ct"]["plant"].layout.n
    palette = [packed(R.PALETTE[i % len(R.PALETTE)]) for i in range(n)]
    for entity, archetype in (("/world/desired", "Points3D"), ("/world/agents", "Points3D"),
                              ("/world/trails", "LineStrips3D")):
        static = _read(server, "ct", [entity], index=None)
        assert static.column(f"{entity}:{archetype}:colors").to_pylist()[0] == palette, entity
    light = _read(server, "ct", ["/world/desired_trails"], index=None).column(
        "/world/desired_trails:LineStrips3D:colors").to_pylist()[0]
    for c, base in zip(light, R.PALETTE):
        rgb = [(c >> s) & 255 for s in (24, 16, 8)]
        assert all(x >= y for x, y in zip(rgb, base)) and sum(rgb) > sum(int(y) for y in base)  # lighter
    text = " ".join((ROOT / "README.md").read_text().split())
    assert "agent0 blue, agent1 orange, agent2 green" in text
    assert R.COLOR_NAMES[:3] == ("blue", "orange", "green")
    assert "desired positions (`world/desired`: a large dot in the agent's colour)" in text


def test_no_applied_inputs_where_they_equal_the_commanded_ones(runs, server):
    """An unsaturated run (point masses, no limits: T_applied == T) records no applied series and
    no panel for them: its recording is what it was before T_applied existed."""
    for name in ("ct", "smc", "offset"):
        paths = server.get_dataset(name).schema().entity_paths()
        assert not [p for p in paths if p.startswith("/inputs/T_applied")]
        views = _flat(_blueprint_values(runs[name]["path"])["ViewBlueprint:display_name"])
        assert not [v for v in views if "applied" in v]


def test_saturated_run_records_the_applied_inputs_next_to_the_commanded_ones(tmp_path):
    """actuator_limits (150 N per DOF) saturates at the formation change at 10 s: the recording has
    /inputs/T_applied, the result's T_applied bit for bit, in its own panel beside the law's T_i
    (whose panel holds /inputs/T only), with the same labels per agent and DOF."""
    scenario = formation_mj.load_scenario(ROOT / "scenarios" / "actuator_limits.toml", overrides=["duration=12"])
    plant = formation_mj.build_plant(scenario)
    r = formation_mj.run(scenario, plant=plant)
    path = tmp_path / "limits.rrd"
    R.write_recording(path, scenario, plant, r)
    N, n, m = r.T.shape
    table = read_recording(path, ["/inputs/**"])
    applied = _scalar_column(table, "/inputs/T_applied").reshape(N, n, m)
    np.testing.assert_array_equal(applied, r.T_applied)
    assert np.abs(applied).max() == 150.0 and np.abs(_scalar_column(table, "/inputs/T")).max() > 1000.0
    np.testing.assert_array_equal(_scalar_column(table, "/inputs/T").reshape(N, n, m), r.T)
    static = read_recording(path, ["/inputs/T", "/inputs/T_applied"], index=None)
    commanded = static.column("/inputs/T:SeriesLines:names").to_pylist()[0]
    assert static.column("/inputs/T_applied:SeriesLines:names").to_pylist()[0] == [f"applied {c}" for c in commanded]
    values = _blueprint_values(path)
    views = _flat(values["ViewBlueprint:display_name"])
    assert [v for v in views if v.startswith("Inputs T_i applied by the actuators (after their limits)")]
    queries = values["ViewContents:query"]
    assert ["+ /inputs/T_applied"] in queries and ["+ /inputs/T"] in queries


def test_write_series_holds_the_recordings_series_alone(runs, server, tmp_path):
    """The benchmark's floor of a recording (sinks.recording.write_series) writes the series of
    the full recording, the same values, and nothing else (no frames, bodies or blueprint)."""
    r = runs["ct"]
    path = tmp_path / "series.rrd"
    R.write_series(path, r["scenario"], r["plant"], r["result"])
    assert 0 < path.stat().st_size < r["path"].stat().st_size
    full = set(server.get_dataset("ct").schema().entity_paths())
    with rr.server.Server(host="127.0.0.1", datasets={"series": [path]}) as srv:
        client = srv.client()
        paths = set(client.get_dataset("series").schema().entity_paths())
        assert paths and paths <= full
        assert {p.split("/")[1] for p in paths} <= {"errors", "inputs", "physical", "lyapunov", "log_errors",
                                                     "sliding", "controller"}, paths
        assert {"/errors/e_L", "/errors/e_E", "/inputs/T", "/physical/e_q", "/lyapunov/V"} <= paths
        for p in ("/errors/e_E", "/inputs/T", "/physical/e_q"):
            np.testing.assert_array_equal(_scalar_column(_read(client, "series", [p]), p),
                                          _scalar_column(_read(server, "ct", [p]), p))
    assert len(rr.chunk.RrdReader(path).blueprints()) == 0
