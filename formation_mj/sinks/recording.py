"""A run as a Rerun recording (``.rrd``): bodies, paths, desired positions and time series.

:func:`write_recording` writes one ``.rrd`` file (rerun-sdk 0.41) holding

* one timeline, ``sim_time``: a *duration* timeline (nanoseconds; the result's float seconds
  are rounded to the nearest ns, ``rint(t * 1e9)``; rerun's own float conversion truncates,
  which would turn 0.29 s into 289999999 ns);
* a default blueprint, sent once: the formation view (``/formation``), a 3-D view of the agents
  that follows the group (origin ``/world/group``), a 3-D view of the report's fig. 6.4
  (``/xyt``: each agent's path as (x, y, t * scale), time on z) and time-series panels for
  log10 |e|, e_L, e_E, s (sliding mode only), T_a, the per-agent T_i, V and the smallest agent
  distance; rerun's legends (drawn over the plots) are off, the titles name the lines' colours;
* the agents' bodies drawn from their MuJoCo geoms, one entity per geom *kind* holding every
  instance of every agent (``world/bodies/ellipsoids`` for spheres and ellipsoids,
  ``.../boxes`` (mesh geoms as their bounding box), ``.../capsules``, ``.../cylinders``).
  Sizes, colours (``geom_rgba``, or the material's) and labels are static; poses (centres and
  quaternions) are computed with ``mj_kinematics`` on the plant's spare MjData
  (``Plant.scratch``) and sent as whole columns with ``send_columns``, one row per visual
  frame, partitioned per frame. Planes, height fields,
  SDFs, geoms of group >= 3 and invisible (alpha 0) geoms are not drawn;
* the formation view's entities (``formation/agents`` at q_i - q_L, ``formation/desired`` at
  q_i^d - q_L^d, ``formation/links`` and ``formation/desired_links``: the neighbour chain; see
  :mod:`formation_mj.maths.shape`), a labelled point on each agent (``world/agents``) and the group's
  centroid as a transform (``world/group``, the origin of the 3-D view, so it follows the group),
  all one row per visual frame;
* log10 error series (``log_errors/e``: max |e_L|, max |e_E| and the settling threshold; one
  entity per entry of :func:`formation_mj.maths.shape.error_series`);
* trails (static line strips of each agent's root-body path and of its desired path),
  the desired positions as markers (``world/desired``, one row per visual frame) and, in the
  fig. 6.4 view, the trajectories, the desired trajectories and the current points;
* the time series as ``Scalars``, every step of every entity (see :func:`series_layout`), sent
  as record batches on the ``sim_time`` index: ``errors/e_L/x``, ``errors/e_E[j]/x`` (E rows
  1-based, components named by the DOF joint names), ``sliding/s_L/x``, ``sliding/s_E[j]/x``,
  ``inputs/T_a/T_L/x``, ``inputs/T_a/T_E[j]/x``, ``inputs/T/agent{i}/x`` (agent prefixes of the
  composed model, 0-based; the law's commands), ``inputs/T_applied`` (the joint forces MuJoCo's
  actuators applied, ``Result.T_applied``, only where they differ from T: a limit saturated; in a
  panel of its own next to T_i's) and ``lyapunov/V``. Their ``SeriesLines`` styling (name, colour) is
  static. Rerun's ``Scalar`` component is float64, so the stored values are the result's
  arrays bit for bit.

Visual decimation. Body poses, desired markers, current points and trails are sampled at
most at :data:`VISUAL_RATE_HZ` (30 Hz) of simulation time: every ``ceil(1 / (30 dt))``-th
row (25 Hz for dt = 0.01 s), plus the last row. That is smooth at normal playback speed and
keeps a 1000-agent, 5000-step recording to ~1250 pose rows per geom kind. The time series are
not decimated: every step is stored.

Desired positions. The result holds the decomposed reference q_a^d = (q_L^d, q_E^d) and the
error e = q_a - q_a^d. Since S^-1 (see :mod:`formation_mj.maths.decomposition`) is linear,
q^d = S^-1 q_a^d = q - S^-1 e, with S built from the *controller's* inertia blocks (the
estimate's when the scenario has one): q^d_i - q^d_{i+1} = q_E^d_i exactly, and the weighted
average of q^d is q_L^d. For constant-inertia agents S is built once; otherwise at each visual
frame from M(q_k). The markers are the root-body positions of the plant at q^d (``mj_kinematics``),
so only the positional DOFs matter (x, y for the planar bodies, whose hinge only turns them).

Write order and speed. rerun compresses and writes the file on its own thread; the series (most
of the bytes) are sent first, the blueprint (~45 chunks of Python-built archetypes) last, so that
the two overlap. Line strips, colours, positions and scalars are built as arrow arrays of
rerun's own component types (``Component.arrow_type()``), which rerun takes as they are; the
static styling rows are logged as those arrays under the archetypes' own descriptors
(:func:`_style`, rerun's ``AsComponents`` interface), without an archetype's converters; the
per-frame columns of several entities on one index go in one ``send_record_batch`` (one chunk
per entity, as ``send_columns`` makes). tests/test_recording.py compares the stored content, bit
for bit, with the writer before these changes.

Memory. Only numpy arrays proportional to (visual frames x agents x geoms) are built, in
blocks of frames for the body poses; no per-step or per-agent Python objects.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from ..simulation import _kernels, _native
from ..simulation.applied import may_differ
from ..maths import shape
from ..maths.actuation import differing

TIMELINE = "sim_time"
VISUAL_RATE_HZ = 30.0
APPLICATION_ID = "formation_mj"

#: Body entities, one per geom kind.
BODY_ENTITIES = {
    "ellipsoids": "/world/bodies/ellipsoids",
    "boxes": "/world/bodies/boxes",
    "capsules": "/world/bodies/capsules",
    "cylinders": "/world/bodies/cylinders",
}

# A categorical palette (Tableau 10) for agents and series.
PALETTE = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
], dtype=np.uint8)

_MAX_POSE_VALUES = 200_000  # instances x frames per body-pose block


def entity_path(*parts: str) -> str:
    """An entity path from unescaped parts, e.g. ``entity_path("errors", "e_E[1]", "x")``
    -> ``/errors/e_E\\[1\\]/x`` (rerun's stored form)."""
    return "/" + "/".join(rr.escape_entity_path_part(str(p)) for p in parts)


def visual_rows(t: np.ndarray, rate_hz: float = VISUAL_RATE_HZ) -> np.ndarray:
    """The rows drawn as visual frames: every ``ceil(1 / (rate dt))``-th row and the last."""
    N = len(t)
    if N <= 1:
        return np.arange(N)
    dt = float(np.median(np.diff(t)))
    stride = max(1, math.ceil((1.0 / rate_hz) / dt - 1e-9)) if dt > 0 else 1
    rows = np.arange(0, N, stride)
    if rows[-1] != N - 1:
        rows = np.append(rows, N - 1)
    return rows


def time_ns(t: np.ndarray) -> np.ndarray:
    """Seconds -> the ``sim_time`` values, nearest nanosecond (timedelta64[ns])."""
    return np.rint(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64).astype("timedelta64[ns]")


# -- component arrays built in arrow --------------------------------------------------------------
# rerun's archetypes take a pyarrow array of a component's own arrow type as it is (the
# ComponentBatchLike interface; the types are asked of rerun, ``Component.arrow_type()``); its
# generic converters would walk line strips one by one and repack colours in Python. The values
# are the ones rerun's converters produce (float32 points, 0xRRGGBBAA colours, alpha 255).
def _colors(rgb) -> pa.Array:
    """(K, 3) RGB (0-255) -> K packed colours (rerun's ``Color``: 0xRRGGBBAA, alpha 255)."""
    c = np.asarray(rgb, dtype=np.uint32).reshape(-1, 3)
    return pa.array((c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | 0xFF, type=rr.components.Color.arrow_type())


def _strips(pts: np.ndarray) -> pa.Array:
    """(S, L, 3) points -> S line strips of L points each (rerun's ``LineStrip3D``, float32)."""
    S, L = pts.shape[:2]
    kind = rr.components.LineStrip3D.arrow_type()
    flat = pa.array(np.ascontiguousarray(pts, dtype=np.float32).reshape(-1))
    points = pa.FixedSizeListArray.from_arrays(flat, type=kind.value_type)
    return pa.ListArray.from_arrays(pa.array(np.arange(0, S * L + 1, L, dtype=np.int32)), points, type=kind)


def _vec3(xyz: np.ndarray, component=rr.components.Position3D) -> pa.Array:
    """(..., 3) -> rerun's 3-vector component ``component`` (Position3D, Translation3D; float32)."""
    flat = pa.array(np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, type=component.arrow_type())


class _ArrowBatch:
    """An arrow array as a ``rr.ComponentBatchLike`` (the array as it is)."""

    __slots__ = ("_values",)

    def __init__(self, values: pa.Array):
        self._values = values

    def as_arrow_array(self) -> pa.Array:
        return self._values


class _Components:
    """Component arrays logged as they are through rerun's ``AsComponents`` interface:
    ``rec.log(path, _style(rr.Points3D, colors=..., radii=...))`` stores what
    ``rec.log(path, rr.Points3D.from_fields(colors=..., radii=...))`` stores for the same arrays,
    without the archetype's per-field converters and attrs checks (~50 us a log)."""

    __slots__ = ("_batches",)

    def __init__(self, pairs):
        self._batches = [rr.DescribedComponentBatch(_ArrowBatch(values), descriptor) for descriptor, values in pairs]

    def as_component_batches(self) -> list:
        return self._batches


_DESCRIPTORS: dict = {}


def _style(archetype, **arrays) -> _Components:
    """The components ``arrays`` (name -> arrow array of the component's type; None: left out)
    under ``archetype``'s own descriptors (``archetype.descriptor_<name>()``)."""
    pairs = []
    for name, values in arrays.items():
        if values is None:
            continue
        key = (archetype, name)
        if key not in _DESCRIPTORS:
            _DESCRIPTORS[key] = getattr(archetype, f"descriptor_{name}")()
        pairs.append((_DESCRIPTORS[key], values))
    return _Components(pairs)


def _texts(labels, component=rr.components.Text) -> pa.Array:
    """Strings -> rerun's ``Text`` (or ``component``: ``Name``), utf8."""
    return pa.array(list(labels), type=component.arrow_type())


def _rgba(rgba) -> pa.Array:
    """(K, 4) RGBA (0-255) -> K packed colours (rerun's ``Color``: 0xRRGGBBAA)."""
    c = np.asarray(rgba, dtype=np.uint32).reshape(-1, 4)
    return pa.array((c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | c[:, 3], type=rr.components.Color.arrow_type())


def _floats(values, component) -> pa.Array:
    """Numbers -> a float32 component (``StrokeWidth``, ``Radius``)."""
    return pa.array(np.asarray(values, dtype=np.float32).reshape(-1), type=component.arrow_type())


def _radius(ui_points: float) -> pa.Array:
    """One radius in UI points (rerun's ``Radius.ui_points``: stored negative)."""
    return _floats([rr.Radius.ui_points(ui_points)], rr.components.Radius)


def _flag(value: bool) -> pa.Array:
    """One ``ShowLabels``."""
    return pa.array([bool(value)], type=rr.components.ShowLabels.arrow_type())


class _Batch:
    """Component columns of several entities on one time index, sent with one
    ``rr.send_record_batch``: rerun makes one chunk per entity from each column's ``rerun:*``
    metadata (entity path, component, archetype, component type), as ``send_columns`` would for
    each entity, without a call per entity (~60 us each). ``times`` (timedelta64[ns]): the
    ``sim_time`` of each row."""

    def __init__(self, times):
        self._times = pa.array(times, pa.duration("ns"))
        self._columns = []  # (entity path, descriptor, list array: the instances of each row)

    def add_rows(self, path: str, descriptor, values: pa.Array, per_row: int) -> None:
        """``values`` (rows x per_row instances, flat) as rows of ``per_row`` instances each."""
        offsets = pa.array(np.arange(0, len(values) + 1, per_row, dtype=np.int32))
        self._columns.append((path, descriptor, pa.ListArray.from_arrays(offsets, values)))

    def send(self, rec) -> None:
        if not self._columns:
            return
        prefix = ""
        if isinstance(rec, _Prefixed):  # (the entity paths are in the columns' metadata)
            rec, prefix = rec._rec, rec._prefix
        fields = [pa.field(TIMELINE, pa.duration("ns"), nullable=False)]
        for path, d, column in self._columns:
            meta = {b"rerun:kind": b"data", b"rerun:entity_path": (prefix + path).encode(),
                    b"rerun:component": d.component.encode()}
            meta.update({key: value.encode() for key, value in ((b"rerun:archetype", d.archetype),
                                                                (b"rerun:component_type", d.component_type)) if value})
            fields.append(pa.field(f"{prefix}{path}:{d.component}", column.type, metadata=meta))
        batch = pa.RecordBatch.from_arrays([self._times] + [c for _, _, c in self._columns], schema=pa.schema(fields))
        rec.send_record_batch(batch, index=TIMELINE)


def write_recording(path, scenario, plant, result) -> None:
    """Writes the run as a Rerun recording at ``path`` (overwritten).

    Args:
        path: the ``.rrd`` file to write.
        scenario: the :class:`~formation_mj.model.scenario.Scenario` that was run.
        plant: its :class:`~formation_mj.simulation.runner.Plant` (the model the result came from).
        result: the :class:`~formation_mj.simulation.sim.Result`.
    """
    path = Path(path)
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.save(str(path))
    try:
        _write(rec, scenario, plant, result)
    finally:
        rec.flush()
        rec.disconnect()


def write_series(path, scenario, plant, result) -> None:
    """Writes only the run's time series as :func:`write_recording` sends them (the same
    entities, values and static styling, in the same record batch) to a recording at ``path``:
    no visual frames, bodies or blueprint. The part of a recording whose size grows with the
    steps, and the floor of its cost in rerun (encoding, file, footer): the benchmark times it
    (``formation_mj.commands.bench``, the seed's ``recording_floor_s``)."""
    names = tuple(plant.info.joint_names)
    series = series_layout(result, names, applied=may_differ(plant.model, plant.layout))
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.save(str(Path(path)))
    try:
        _log_scalar_groups(rec, series + _log_error_layout(result, float(scenario.metrics.threshold)),
                           time_ns(np.asarray(result.t, dtype=np.float64)))
    finally:
        rec.flush()
        rec.disconnect()


def log_run(rec: rr.RecordingStream, scenario, plant, result, *, prefix: str = "") -> None:
    """Logs one run into an open recording, every entity under ``prefix`` (e.g. ``"/ct"``).

    For writing several runs side by side into one recording (``formation-mj compare``): no
    recording name and no blueprint are sent (the caller sends its own); the entity layout
    under the prefix is the one :func:`write_recording` writes at the root.
    """
    _write(_Prefixed(rec, prefix) if prefix else rec, scenario, plant, result, standalone=False)


class _Prefixed:
    """A RecordingStream whose ``log`` / ``send_columns`` paths are put under a prefix."""

    def __init__(self, rec: rr.RecordingStream, prefix: str):
        self._rec = rec
        self._prefix = "/" + prefix.strip("/")

    def log(self, path, *args, **kwargs):
        return self._rec.log(self._prefix + path, *args, **kwargs)

    def send_columns(self, path, *args, **kwargs):
        return self._rec.send_columns(self._prefix + path, *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._rec, name)


# ---------------------------------------------------------------------------------------------
def _write(rec: rr.RecordingStream, scenario, plant, result, standalone: bool = True) -> None:
    model, layout = plant.model, plant.layout
    n, m = layout.n, layout.m
    names = tuple(plant.info.joint_names)
    t = np.asarray(result.t, dtype=np.float64)
    ns = time_ns(t)
    rows = visual_rows(t)
    vns = ns[rows]

    if standalone:
        rec.send_recording_name(scenario.name)

    # The time series first: they are most of the file's bytes, and rerun encodes and writes
    # them on its own threads while the visual frames below are computed. The blueprint goes
    # last, for the same reason (building it is Python work that overlaps the encoding).
    threshold = float(scenario.metrics.threshold)
    series = series_layout(result, names, applied=may_differ(plant.model, plant.layout))
    log_series = _log_error_layout(result, threshold)
    from .metrics import min_agent_distance, planar_positions

    distances = n > 1 and planar_positions(scenario)
    dmin = min_agent_distance(result.q) if distances else None
    contacts = []  # (the smallest agent distance goes in the series' batch, with its own styling)
    if dmin is not None and np.isfinite(dmin).all():
        contacts = [(entity_path("contacts", "min_distance"), dmin.reshape(-1, 1))]
    _log_scalar_groups(rec, series + log_series, ns, unstyled=contacts)
    for path, _ in contacts:
        rec.log(path, _style(rr.SeriesLines, names=_texts(["min agent distance"], rr.components.Name),
                             colors=_colors([(200, 40, 40)]), widths=_floats([1.5], rr.components.StrokeWidth)),
                static=True, strict=True)

    # Positions of the agents' root bodies at the visual frames, actual and desired.
    roots = np.array([b[0] for b in layout.body_ids], dtype=int)
    qd = _desired_q(scenario, plant, result, rows)
    pos = np.empty((len(rows), len(roots), 3), dtype=np.float32)
    with plant.scratch() as d:  # (the plant's kept MjData: making one costs ~1.5 ms in the bindings)
        poses = _body_poses(model, layout, d, result.q, rows, roots, pos)  # fills pos in the same pass
        pos_des = _root_positions(model, d, roots, qd)

    rel, rel_des = shape.group_frame(result, qd, rows)
    _, scale = _xyt_scale(pos, pos_des, float(t[-1] - t[0]) if len(t) > 1 else 0.0)
    for origin in ("/world", "/xyt", "/formation"):
        rec.log(origin, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, strict=True)

    _log_bodies(rec, model, layout, poses, vns)
    frames = _Batch(vns)  # the per-frame columns of the entities below, sent in one call
    _log_paths(rec, frames, n, pos, pos_des, t[rows], scale)
    _log_agents(rec, frames, n, pos)
    _log_formation(rec, frames, n, rel, rel_des)
    frames.send(rec)
    _log_fields(rec, scenario, result, rows, vns)
    rec.flush(timeout_sec=0.0)  # (starts the batcher on the static rows above, without waiting for it)
    if standalone:
        from .. import controllers

        z = getattr(result, "z", None)
        law = controllers.get(scenario.controller)
        fields = tuple(law.FIELDS) if hasattr(law, "recorded_fields") else ()
        rec.send_blueprint(_blueprint(result.s is not None, pos, pos_des, t, scale,
                                      distances=distances, rel=rel, rel_des=rel_des,
                                      series=series + log_series, m=m,
                                      states=z is not None and z.shape[1] <= MAX_STATE_SERIES, fields=fields),
                           make_active=True, make_default=True)


# -- desired positions ------------------------------------------------------------------------
_desired_q = shape.desired_q


def _root_positions(model, d, roots: np.ndarray, q: np.ndarray) -> np.ndarray:
    """World positions of the agents' root bodies at configurations q (F, n, m) -> (F, n, 3)."""
    return _kinematics(model, d, q, np.arange(len(q)), np.zeros(0, dtype=np.int64), roots)[2].astype(np.float32)


def _kinematics(model, d, q, rows, ids, roots):
    """``mj_kinematics`` at the configurations ``q[rows]`` (q: (N, n, m)): the world positions
    (F, K, 3) and rotation matrices (F, K, 9) of the geoms ``ids``, and the positions of the
    bodies ``roots`` (F, R, 3). The loop runs in compiled code when MuJoCo's C function can be
    called directly (:mod:`formation_mj.simulation._native`), else in Python; the values are the same."""
    F, K, R = len(rows), len(ids), len(roots)
    gpos, gmat, rpos = np.empty((F, K, 3)), np.empty((F, K, 9)), np.empty((F, R, 3))
    qflat = np.ascontiguousarray(q.reshape(len(q), -1), dtype=np.float64)
    ids = np.asarray(ids, dtype=np.int64)
    roots = np.asarray(roots, dtype=np.int64)
    fn = _native.function_address("mj_kinematics")
    if fn is not None:
        _kernels.kinematics_frames(fn, model._address, d._address, d.qpos, qflat, np.asarray(rows, dtype=np.int64),
                                   d.geom_xpos, d.geom_xmat, d.xpos, ids, roots, gpos, gmat, rpos)
        return gpos, gmat, rpos
    for f, k in enumerate(rows):
        d.qpos[:] = qflat[k]
        mujoco.mj_kinematics(model, d)
        gpos[f] = d.geom_xpos[ids]
        gmat[f] = d.geom_xmat[ids]
        rpos[f] = d.xpos[roots]
    return gpos, gmat, rpos


# -- bodies -----------------------------------------------------------------------------------
def _geom_table(model, layout):
    """The drawn geoms grouped by entity: ids, local centre offsets, static sizes, colours, labels."""
    G = mujoco.mjtGeom
    groups = {k: {"ids": [], "offset": [], "size": [], "color": [], "label": []} for k in BODY_ENTITIES}
    for i, gids in enumerate(layout.geom_ids):
        for g in gids:
            g = int(g)
            gtype = model.geom_type[g]
            if model.geom_group[g] >= 3:
                continue
            rgba = model.geom_rgba[g].copy()
            mat = model.geom_matid[g]
            if mat >= 0 and np.allclose(rgba, (0.5, 0.5, 0.5, 1.0)):
                rgba = model.mat_rgba[mat].copy()
            if rgba[3] <= 0:
                continue
            size = model.geom_size[g]
            offset = np.zeros(3)
            if gtype == G.mjGEOM_SPHERE:
                kind, s = "ellipsoids", (size[0], size[0], size[0])
            elif gtype == G.mjGEOM_ELLIPSOID:
                kind, s = "ellipsoids", tuple(size)
            elif gtype == G.mjGEOM_BOX:
                kind, s = "boxes", tuple(size)
            elif gtype == G.mjGEOM_MESH:
                kind, s = "boxes", tuple(model.geom_aabb[g, 3:])
                offset = model.geom_aabb[g, :3].copy()
            elif gtype == G.mjGEOM_CAPSULE:
                # rerun's capsule runs from its origin along +z for `length`.
                kind, s = "capsules", (2.0 * size[1], size[0])
                offset = np.array([0.0, 0.0, -size[1]])
            elif gtype == G.mjGEOM_CYLINDER:
                kind, s = "cylinders", (2.0 * size[1], size[0])
            else:  # plane, hfield, sdf
                continue
            name = model.geom(g).name or f"geom{g}"
            grp = groups[kind]
            grp["ids"].append(g)
            grp["offset"].append(offset)
            grp["size"].append(s)
            grp["color"].append(np.clip(np.rint(rgba * 255), 0, 255).astype(np.uint8))
            grp["label"].append(name)
    return {k: {key: np.array(v) if key != "label" else v for key, v in grp.items()}
            for k, grp in groups.items() if grp["ids"]}


def _body_poses(model, layout, d, q, rows, roots, root_pos):
    """One kinematics pass over the visual frames: the drawn geoms' world poses (xpos (F, K, 3),
    xmat (F, K, 3, 3)) in the order of ``_geom_table``, and the root bodies' positions written
    into ``root_pos`` (F, n, 3)."""
    table = _geom_table(model, layout)
    ids = np.concatenate([g["ids"] for g in table.values()]) if table else np.zeros(0, dtype=int)
    xpos, xmat, rpos = _kinematics(model, d, q, rows, ids, roots)
    root_pos[:] = rpos
    return table, xpos, xmat.reshape(len(rows), len(ids), 3, 3)


_BODY_ARCHETYPES = {"ellipsoids": rr.Ellipsoids3D, "boxes": rr.Boxes3D, "capsules": rr.Capsules3D,
                    "cylinders": rr.Cylinders3D}
_FILL_SOLID = rr.components.FillModeBatch(rr.components.FillMode.Solid).as_arrow_array()


def _log_bodies(rec, model, layout, poses, vns) -> None:
    table, xpos_all, xmat_all = poses
    if not table:
        return
    F, K = xpos_all.shape[:2]
    block = max(1, _MAX_POSE_VALUES // max(K, 1))
    for kind, g in table.items():
        size = g["size"].astype(np.float32)
        common = dict(colors=_rgba(g["color"]), labels=_texts(g["label"]), show_labels=_flag(False))
        if kind in ("ellipsoids", "boxes"):
            static = _style(_BODY_ARCHETYPES[kind], half_sizes=_vec3(size, rr.components.HalfSize3D),
                            fill_mode=_FILL_SOLID, **common)
        else:
            static = _style(_BODY_ARCHETYPES[kind], lengths=_floats(size[:, 0], rr.components.Length),
                            radii=_floats(size[:, 1], rr.components.Radius), **common)
        rec.log(BODY_ENTITIES[kind], static, static=True, strict=True)

    for start in range(0, F, block):
        xpos = xpos_all[start:start + block]
        xmat = xmat_all[start:start + block]
        B = len(xpos)
        index = [rr.TimeColumn(TIMELINE, duration=vns[start:start + B])]
        c0 = 0
        for kind, g in table.items():
            k1 = c0 + len(g["ids"])
            R = xmat[:, c0:k1]
            # (zero offsets, as on spheres and boxes: einsum's sum is +0 there, so x + 0.0 is the same)
            centres = xpos[:, c0:k1] + (np.einsum("fkab,kb->fka", R, g["offset"]) if g["offset"].any() else 0.0)
            quats = mat_to_quat_xyzw(R)
            kk = k1 - c0
            centres = centres.reshape(-1, 3).astype(np.float32)
            quats = quats.reshape(-1, 4).astype(np.float32)
            # (the archetype's columns, built as arrow arrays: Archetype.columns would convert them)
            cols = _style(_BODY_ARCHETYPES[kind], quaternions=_vec3(quats, rr.components.RotationQuat),
                          **{"translations" if kind == "capsules" else "centers":
                             _vec3(centres, rr.components.Translation3D)})
            lengths = np.full(B, kk)
            rec.send_columns(BODY_ENTITIES[kind], indexes=index,
                             columns=[batch.partition(lengths) for batch in cols.as_component_batches()], strict=True)
            c0 = k1


def mat_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) in rerun's (x, y, z, w) order.

    Shepperd's method: from the largest of 4 w², 4 x², 4 y², 4 z², each matrix's quaternion
    computed only in the branch it takes (the same operations as evaluating all four and picking)."""
    shape = R.shape[:-2]
    M = R.reshape(-1, 3, 3)
    m00, m11, m22 = M[:, 0, 0], M[:, 1, 1], M[:, 2, 2]
    sq = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22])
    best = np.argmax(sq, axis=0)
    r = 0.5 * np.sqrt(np.maximum(np.take_along_axis(sq, best[None], 0)[0], 1e-300))
    f = 0.25 / r
    q = np.empty((len(M), 4))
    for branch in range(4):
        rows = best == branch
        if not rows.any():
            continue
        if rows.all():
            rows = slice(None)
        q[rows] = _quat_branch(branch, M[rows], f[rows], r[rows])
    return (q / np.linalg.norm(q, axis=-1, keepdims=True)).reshape(*shape, 4)


def _quat_branch(branch: int, M: np.ndarray, f: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The (x, y, z, w) of matrices M (K, 3, 3) whose largest square is ``branch`` (0: w, 1: x,
    2: y, 3: z), r = the largest component, f = 1 / (4 r)."""
    m01, m02, m10 = M[:, 0, 1], M[:, 0, 2], M[:, 1, 0]
    m12, m20, m21 = M[:, 1, 2], M[:, 2, 0], M[:, 2, 1]
    if branch == 0:
        return np.stack([(m21 - m12) * f, (m02 - m20) * f, (m10 - m01) * f, r], -1)
    if branch == 1:
        return np.stack([r, (m01 + m10) * f, (m02 + m20) * f, (m21 - m12) * f], -1)
    if branch == 2:
        return np.stack([(m01 + m10) * f, r, (m12 + m21) * f, (m02 - m20) * f], -1)
    return np.stack([(m02 + m20) * f, (m12 + m21) * f, r, (m10 - m01) * f], -1)


# -- trails, desired markers and the fig. 6.4 view ----------------------------------------------
def _agent_colors(n: int) -> np.ndarray:
    return PALETTE[np.arange(n) % len(PALETTE)]


def _xyt_scale(pos, pos_des, duration: float):
    pts = np.concatenate([pos.reshape(-1, 3), pos_des.reshape(-1, 3)])
    extent = float(max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]), 1.0))
    scale = extent / duration if duration > 0 else 1.0
    return extent, scale


def _log_paths(rec, frames: _Batch, n, pos, pos_des, tv, scale) -> None:
    rgb = _agent_colors(n)
    style = dict(colors=_colors(rgb), light=_colors((rgb.astype(np.float32) * 0.5 + 127.5).astype(np.uint8)),
                 labels=_texts(_agent_labels(n)))
    F = len(tv)
    _log_view_paths(rec, frames, n, "/world", ("trails", "desired_trails", "desired"), pos, pos_des,
                    widths=(1.5, 6.0), show=False, markers_at=pos_des, **style)
    z = (tv * scale).astype(np.float32)
    xyt = np.concatenate([pos[..., :2], np.broadcast_to(z[:, None, None], (F, n, 1))], axis=2)
    xyt_des = np.concatenate([pos_des[..., :2], np.broadcast_to(z[:, None, None], (F, n, 1))], axis=2)
    _log_view_paths(rec, frames, n, "/xyt", ("trajectories", "desired", "now"), xyt, xyt_des,
                    widths=(2.0, 5.0), show=n <= MAX_LABELLED_AGENTS, markers_at=xyt, **style)


def _log_view_paths(rec, frames: _Batch, n, origin, names, actual, desired, *, widths, show, markers_at, colors,
                    light, labels) -> None:
    """One view's paths: ``origin/names[0]`` the actual ones (F, n, 3) as strips of radius
    ``widths[0]``, ``origin/names[1]`` the desired ones, thinner and lighter, and
    ``origin/names[2]`` a point per agent (radius ``widths[1]``) at ``markers_at`` per frame."""
    trail, desired_trail, marker = (f"{origin}/{name}" for name in names)
    rec.log(trail, _style(rr.LineStrips3D, strips=_strips(actual.transpose(1, 0, 2)), colors=colors,
                          radii=_radius(widths[0]), labels=labels, show_labels=_flag(False)), static=True, strict=True)
    rec.log(desired_trail, _style(rr.LineStrips3D, strips=_strips(desired.transpose(1, 0, 2)), colors=light,
                                  radii=_radius(1.0)), static=True, strict=True)
    rec.log(marker, _style(rr.Points3D, colors=colors, radii=_radius(widths[1]), labels=labels,
                           show_labels=_flag(show)), static=True, strict=True)
    frames.add_rows(marker, rr.Points3D.descriptor_positions(), _vec3(markers_at), n)


# -- agents' labels, the tracked group, the formation view -------------------------------------
MAX_LABELLED_AGENTS = 16  # above this, labels would hide the agents they name


def _agent_labels(n: int) -> list[str]:
    return [f"agent{i}" for i in range(n)]


def _log_agents(rec, frames: _Batch, n, pos) -> None:
    """``world/agents``: a labelled point on each agent's root body (labels sit on the agents,
    not on the middle of their trails); ``world/group``: the group's centroid as a transform
    (with a point at its origin) that the 3-D view's eye tracks."""
    colors = _colors(_agent_colors(n))
    rec.log("/world/agents", _style(rr.Points3D, colors=colors, radii=_radius(4.0), labels=_texts(_agent_labels(n)),
                                    show_labels=_flag(n <= MAX_LABELLED_AGENTS)),
            static=True, strict=True)
    frames.add_rows("/world/agents", rr.Points3D.descriptor_positions(), _vec3(pos), n)
    centroid = pos.astype(np.float64).mean(axis=1).astype(np.float32)
    rec.log("/world/group/centre", _style(rr.Points3D, positions=_vec3(np.zeros((1, 3))), radii=_radius(2.0),
                                          colors=_colors([(90, 90, 90)])), static=True, strict=True)
    frames.add_rows("/world/group", rr.Transform3D.descriptor_translation(),
                    _vec3(centroid, rr.components.Translation3D), 1)


def _log_formation(rec, frames: _Batch, n, rel, rel_des) -> None:
    """The formation view (``formation/``): each agent at q_i - q_L (``formation/agents``), its
    desired slot q_i^d - q_L^d (``formation/desired``), and the links joining neighbours, actual
    (``formation/links``) and desired (``formation/desired_links``); one row per visual frame."""
    rgb = _agent_colors(n)
    colors = _colors(rgb)
    light = _colors((rgb.astype(np.float32) * 0.45 + 140).astype(np.uint8))
    labels = _agent_labels(n)
    show = n <= MAX_LABELLED_AGENTS
    r = 7.0 if show else 4.0  # many agents: smaller dots, so neighbours stay apart
    rec.log("/formation/agents", _style(rr.Points3D, colors=colors, radii=_radius(r), labels=_texts(labels),
                                        show_labels=_flag(show)), static=True, strict=True)
    rec.log("/formation/desired", _style(rr.Points3D, colors=light, radii=_radius(1.6 * r),
                                         labels=_texts(f"{x} desired" for x in labels), show_labels=_flag(False)),
            static=True, strict=True)
    positions = rr.Points3D.descriptor_positions()
    frames.add_rows("/formation/agents", positions, _vec3(rel), n)
    frames.add_rows("/formation/desired", positions, _vec3(rel_des), n)
    if n < 2:
        return
    descriptor = rr.LineStrips3D.descriptor_strips()
    for ent, pts, color, width in (("/formation/links", rel, (60, 60, 60), 1.5),
                                   ("/formation/desired_links", rel_des, (170, 170, 170), 1.0)):
        rec.log(ent, _style(rr.LineStrips3D, colors=_colors([color]), radii=_radius(width)), static=True, strict=True)
        frames.add_rows(ent, descriptor, _strips(pts), 1)  # one strip per frame, the chain 0-1-...-(n-1)


def _log_error_layout(result, threshold: float):
    """The log10 error entities: ``log_errors/{name}`` per error series of
    :func:`formation_mj.maths.shape.error_series`, each with a last line at log10 of the settling
    threshold (the level the settling time is measured against)."""
    out = []
    for name, err, kind in shape.error_series(result):
        values, labels = shape.log_error_lines(name, err, rows=kind, per_row_limit=0)
        level = np.full((len(values), 1), np.log10(threshold))
        out.append((entity_path("log_errors", name), np.concatenate([values, level], axis=1),
                    labels + [f"settling threshold {threshold:g}"]))
    return out


def _log_scalar_groups(rec, groups, ns, unstyled=()) -> None:
    """The time series: every entity's ``Scalars`` (all N steps) in one record batch on the one
    ``sim_time`` index (one call instead of one ``send_columns`` per entity), sent before their
    static ``SeriesLines`` are logged so that rerun starts encoding the bulk of the file sooner.
    ``unstyled``: (path, values (N, K)) sent in the same batch, styled by the caller."""
    columns = _Batch(ns)
    descriptor = rr.Scalars.descriptor_scalars()
    for path, values, K in [(p, v, len(labels)) for p, v, labels in groups] + [(p, v, v.shape[1]) for p, v in unstyled]:
        # (N, K) values: N rows of K scalars, float64 (rerun's Scalar), as one flat arrow array
        columns.add_rows(path, descriptor, pa.array(np.ascontiguousarray(values, dtype=np.float64).reshape(-1)), K)
    columns.send(rec)
    for path, values, labels in groups:
        K = len(labels)
        colors = PALETTE[np.arange(K) % len(PALETTE)] if K > 1 else np.array([(20, 20, 20)], dtype=np.uint8)
        widths = np.full(K, 1.5, dtype=np.float32)
        if labels[-1].startswith("settling threshold"):
            colors[-1], widths[-1] = (0, 0, 0), 1.0
        rec.log(path, _style(rr.SeriesLines, names=_texts(labels, rr.components.Name), colors=_colors(colors),
                             widths=_floats(widths, rr.components.StrokeWidth)), static=True, strict=True)


# -- time series ------------------------------------------------------------------------------
def decomposed_labels(prefix: str, n: int):
    """(row, part name) of the decomposed rows: (0, 'e_L'), (1, 'e_E[1]'), ..."""
    return [(0, f"{prefix}_L")] + [(j, f"{prefix}_E[{j}]") for j in range(1, n)]


def series_layout(result, names, *, summaries: bool | None = None, applied: bool = True):
    """The time-series entities of a run: a list of (path, values (N, K), labels (K,)).

    One entity per group, each row holding all its components (rerun draws one line per
    instance, named by ``SeriesLines``): ``errors/e_L`` (e_L.x, ...), ``errors/e_E`` (e_E[1].x,
    ..., 1-based rows), ``sliding/s_L`` and ``sliding/s_E`` (sliding mode), ``inputs/T_a/T_L``,
    ``inputs/T_a/T_E``, ``inputs/T`` (agent0.x, ...; ``inputs/T_applied``, applied agent0.x, ...,
    where the applied joint forces differ from T), ``physical/e_q`` and ``physical/edot_q``
    (agent0.x, ...: the physical errors q - q^d, qvel - qvel^d), ``lyapunov/V`` and, for a law with a
    few states of its own, ``controller/z``. With ``summaries``
    (default: more than :data:`MAX_SERIES_AGENTS` agents) the E rows and the agents' inputs are
    max abs and RMS per DOF instead (``errors/e_E_summary`` ...): thousands of lines make the
    viewer slow and unreadable, and the npz keeps every coordinate. ``applied=False`` (the
    plant's actuators cannot saturate: :func:`formation_mj.simulation.applied.may_differ`) skips
    deriving T_applied to find it equal to T.
    """
    N, n, m = result.e.shape
    if summaries is None:
        summaries = n > MAX_SERIES_AGENTS

    def rows_block(sym, arr, first, last):
        labels = [f"{part}.{names[k]}" for row, part in decomposed_labels(sym, n)[first:last] for k in range(m)]
        return arr[:, first:last].reshape(N, -1), labels

    def summary(label, arr):
        with np.errstate(over="ignore"):  # (a diverged run's T ~ 1e160: its RMS is inf, not a warning)
            vals = np.concatenate([np.abs(arr).max(axis=1), np.sqrt(np.mean(arr ** 2, axis=1))], axis=1)
        return vals, [f"max |{label}.{k}|" for k in names] + [f"rms {label}.{k}" for k in names]

    out = []
    groups = [("errors", "e", result.e)] + ([("sliding", "s", result.s)] if result.s is not None else [])
    groups.append((("inputs", "T_a"), "T", result.ua))
    for root, sym, arr in groups:
        root = root if isinstance(root, tuple) else (root,)
        out.append((entity_path(*root, f"{sym}_L"), *rows_block(sym, arr, 0, 1)))
        if n > 1:
            if summaries:
                out.append((entity_path(*root, f"{sym}_E_summary"), *summary(f"{sym}_E", arr[:, 1:])))
            else:
                out.append((entity_path(*root, f"{sym}_E"), *rows_block(sym, arr, 1, n)))
    for sym in ("e_q", "edot_q"):
        arr = getattr(result, sym)
        if summaries:
            out.append((entity_path("physical", f"{sym}_summary"), *summary(sym, arr)))
        else:
            out.append((entity_path("physical", sym), arr.reshape(N, -1),
                        [f"agent{i}.{names[k]}" for i in range(n) for k in range(m)]))
    if summaries:
        out.append((entity_path("inputs", "T_summary"), *summary("T_i", result.T)))
    else:
        out.append((entity_path("inputs", "T"), result.T.reshape(N, -1),
                    [f"agent{i}.{names[k]}" for i in range(n) for k in range(m)]))
    if applied or result.diverged is not None:  # (a diverged run's last row may hold a ctrl MuJoCo zeroed)
        out += _applied_layout(result, names, summaries, summary)
    out.append((entity_path("lyapunov", "V"), result.V.reshape(N, 1), ["V"]))
    z = getattr(result, "z", None)
    if z is not None and z.shape[1] <= MAX_STATE_SERIES:  # a law's few own states (the FRP's s: z[0])
        out.append((entity_path("controller", "z"), z, [f"z[{j}]" for j in range(z.shape[1])]))
    return out


def _applied_layout(result, names, summaries: bool, summary) -> list:
    """``inputs/T_applied`` (applied agent0.x, ...; ``inputs/T_applied_summary`` with
    ``summaries``): the joint forces MuJoCo's actuators applied, where they differ from the
    commanded T beyond round-off (a limit saturated); none otherwise, so an unsaturated run's
    recording is what it was."""
    applied = getattr(result, "T_applied", None)
    if applied is None or not differing(result.T, applied)["rows"]:
        return []
    N, n, m = applied.shape
    if summaries:
        return [(entity_path("inputs", "T_applied_summary"), *summary("T_applied", applied))]
    return [(entity_path("inputs", "T_applied"), applied.reshape(N, -1),
             [f"applied agent{i}.{names[k]}" for i in range(n) for k in range(m)])]


MAX_SERIES_AGENTS = 32
MAX_STATE_SERIES = 16  # more controller states (e.g. pheromone grids) are not drawn as series


def _log_fields(rec, scenario, result, rows, vns) -> tuple:
    """A law's grid fields (``recorded_fields(result, params)`` -> name -> (N, ny, nx)) as
    tensors ``/field/NAME`` at the visual frames; returns the names."""
    from .. import controllers

    law = controllers.get(scenario.controller)
    points = getattr(law, "recorded_points", None)
    if points is not None:  # (static) world points the law draws: e.g. a search's target
        for name, xyz in points(result, scenario.controller_params).items():
            rec.log(entity_path("world", name), rr.Points3D(np.asarray(xyz, dtype=np.float32), colors=[(220, 30, 30)],
                                                           radii=rr.Radius.ui_points(8.0), labels=[name] * len(xyz)),
                    static=True, strict=True)
    fields = getattr(law, "recorded_fields", None)
    if fields is None:
        return ()
    grids = fields(result, scenario.controller_params)
    for name, arr in grids.items():
        path = entity_path("field", name)
        for k, row in enumerate(rows):
            rec.set_time(TIMELINE, duration=vns[k])
            rec.log(path, rr.Tensor(np.ascontiguousarray(arr[row][::-1], dtype=np.float32),
                                    dim_names=("y", "x")), strict=True)  # (row 0 at the top: north up)
    rec.reset_time()
    return tuple(grids)


# -- blueprint --------------------------------------------------------------------------------
#: Names of the PALETTE's colours, for legends written into panel titles.
COLOR_NAMES = ("blue", "orange", "green", "red", "purple", "brown", "pink", "grey", "olive", "cyan")
MAX_TITLE_LEGEND = 4  # up to this many lines, the title names them; above, hovering a line does


def title_legend(labels) -> str:
    """A legend for a panel's title: ``blue e_L.x, orange e_L.y`` (the lines' colours as
    :func:`_log_scalar_groups` assigns them), or a pointer to hovering
    when there are more than :data:`MAX_TITLE_LEGEND` lines. Rerun draws its own legend over
    the plot, where it hides data in a panel of this size, so it is switched off."""
    labels = list(labels)
    if len(labels) == 1:
        return ""
    if len(labels) > MAX_TITLE_LEGEND:
        return f" ({len(labels)} lines: hover one for its name)"
    names = []
    for k, lab in enumerate(labels):
        threshold = lab.startswith("settling threshold")
        colour = "black" if threshold else COLOR_NAMES[k % len(COLOR_NAMES)]
        names.append(f"{colour} {lab.removeprefix('log10 ').removeprefix('settling ')}")
    return ": " + ", ".join(names)


def legend_corner(values: np.ndarray, box: float = 0.4, samples: int = 400):
    """The plot corner where a legend covers the least data: the corner box (``box`` of the
    width and height) holding the fewest of the series' points, with time and value normalised
    to the panel. values: (N, K); non-finite values are ignored."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    N = len(v)
    if N == 0:
        return rrb.Corner2D.RightTop
    rows = np.unique(np.linspace(0, N - 1, min(samples, N)).astype(int))
    v = v[rows]
    x = np.broadcast_to((rows / max(N - 1, 1))[:, None], v.shape)
    ok = np.isfinite(v)
    if not ok.any():
        return rrb.Corner2D.RightTop
    lo, hi = v[ok].min(), v[ok].max()
    y = (v - lo) / (hi - lo) if hi > lo else np.full_like(v, 0.5)
    x, y = x[ok], y[ok]
    counts = {
        rrb.Corner2D.RightTop: np.sum((x >= 1 - box) & (y >= 1 - box)),
        rrb.Corner2D.LeftTop: np.sum((x <= box) & (y >= 1 - box)),
        rrb.Corner2D.RightBottom: np.sum((x >= 1 - box) & (y <= box)),
        rrb.Corner2D.LeftBottom: np.sum((x <= box) & (y <= box)),
    }
    return min(counts, key=lambda c: counts[c])  # ties: the order above


MAX_LEGEND_ENTRIES = 10  # more entries would fill the panel: hover names the line instead


def _legend(entries):
    """A PlotLegend for the (path, values, labels) entries of one panel."""
    K = sum(len(labels) for _, _, labels in entries)
    if K > MAX_LEGEND_ENTRIES or not entries:
        return rrb.PlotLegend(visible=False)
    values = np.concatenate([np.asarray(v, dtype=np.float64).reshape(len(v), -1) for _, v, _ in entries], axis=1)
    return rrb.PlotLegend(legend_corner(values), visible=True)


def _eye(center, extent, direction, *, up=(0, 0, 1), tracking=None):
    direction = np.asarray(direction, dtype=float)
    direction = direction / np.linalg.norm(direction)
    return rrb.EyeControls3D(position=center + 1.6 * extent * direction, look_target=center, eye_up=up,
                             tracking_entity=tracking)


_NO_LEGEND = rrb.PlotLegend(visible=False)  # (one archetype shared by the panels: the same stored value)


def _panel(name, origin, contents, series):
    """A time-series panel of the entities ``contents`` (absolute paths), its legend in the title."""
    labels = [lab for path, _, labs in series if path in contents for lab in labs]
    include = [f"+ {p}" for p in contents]
    return rrb.TimeSeriesView(origin=origin, contents=include, name=name + title_legend(labels),
                              plot_legend=_NO_LEGEND)


def _blueprint(sliding: bool, pos, pos_des, t, scale, distances: bool = False, *, rel=None, rel_des=None,
               series=(), m: int = 2, states: bool = False, fields: tuple = ()) -> rrb.Blueprint:
    pts = np.concatenate([pos.reshape(-1, 3), pos_des.reshape(-1, 3)]).astype(np.float64)
    lo, hi = shape.bounds(pts)
    centre = (lo + hi) / 2
    ext = float(max(hi[0] - lo[0], hi[1] - lo[1], 2.0))
    z_hi = float(t[-1] * scale) if len(t) else 1.0
    xyt_centre = np.array([centre[0], centre[1], z_hi / 2])
    xyt_ext = max(ext, z_hi)

    # The group, tracked: framed by its own spread about its centroid, not by the whole path.
    pos64 = pos.astype(np.float64)
    spread = pos64 - pos64.mean(axis=1, keepdims=True)
    group_ext = max(2.0 * shape.frame_extent(spread, 0.5), 1.0)
    # The view's origin is the group's frame (/world/group, translated to the centroid at every
    # frame), so an eye fixed in it moves with the group.
    agents = rrb.Spatial3DView(origin="/world/group", contents=["/world/**"], name="Agents (following the group)",
                               eye_controls=_eye(np.zeros(3), group_ext, (0.0, -0.8, 1.0)))
    views = [agents,
             rrb.Spatial3DView(origin="/xyt", name=f"Fig. 6.4: x-y-t (z = {scale:.3g} * t)",
                               eye_controls=_eye(xyt_centre, xyt_ext, (1.0, -1.4, 0.6)))]
    if rel is not None:
        fpts = np.concatenate([rel.reshape(-1, 3), rel_des.reshape(-1, 3)])
        fc = sum(shape.bounds(fpts)) / 2
        fext = 1.25 * shape.frame_extent(fpts, 0.5)
        top = m <= 2  # planar coordinates: from straight above, +y up the screen
        formation = rrb.Spatial3DView(
            origin="/formation", name="Formation: q_i - q_L (dots), desired slots (light)",
            eye_controls=_eye(fc, fext * (1.6 if top else 1.2), (0.0, -1e-3, 1.0) if top else (0.6, -1.0, 0.7),
                              up=(0, 1, 0) if top else (0, 0, 1)))
        left = rrb.Vertical(formation, rrb.Tabs(*views), row_shares=[1, 1])
    else:
        left = rrb.Vertical(*views)

    paths = [p for p, _, _ in series]
    log_paths = [p for p in paths if p.startswith("/log_errors/")]
    e_E = [p for p in paths if p.startswith("/errors/") and p != "/errors/e_L"]
    panels = []
    for p in log_paths:  # one panel per error series (e; e_q where the run has it)
        labels = next(labs for path, _, labs in series if path == p)
        key = ", ".join(f"{COLOR_NAMES[k % len(COLOR_NAMES)]} {lab.removeprefix('log10 max|').rstrip('|')}"
                        for k, lab in enumerate(labels[:-1]))
        name = f"log10 max|{p.rsplit('/', 1)[-1]}|: {key}, black threshold {labels[-1].rsplit(' ', 1)[-1]}"
        panels.append(rrb.TimeSeriesView(origin="/log_errors", contents=[f"+ {p}"], name=name,
                                         plot_legend=_NO_LEGEND))
    panels += [_panel("Errors e_L", "/errors", ["/errors/e_L"], series),
               _panel("Errors e_E", "/errors", e_E, series)]
    if sliding:
        panels.append(_panel("Sliding variable s", "/sliding", [p for p in paths if p.startswith("/sliding/")],
                             series))
    panels += [_panel("Inputs T_a", "/inputs/T_a", [p for p in paths if p.startswith("/inputs/T_a/")], series),
               _panel("Inputs T_i", "/inputs", [p for p in paths if p.startswith("/inputs/T")
                                                  and not p.startswith(("/inputs/T_a", "/inputs/T_applied"))],
                      series)]
    applied = [p for p in paths if p.startswith("/inputs/T_applied")]
    if applied:  # (next to the commanded T_i, same colours per agent and DOF)
        panels.append(_panel("Inputs T_i applied by the actuators (after their limits)", "/inputs", applied,
                             series))
    panels.append(_panel("Lyapunov V", "/lyapunov", ["/lyapunov/V"], series))
    panels.append(_panel("Physical error e_q = q - q^d", "/physical",
                         [p for p in paths if p.startswith("/physical/e_q")], series))
    if distances:
        panels.append(rrb.TimeSeriesView(origin="/contacts", name="Min agent distance",
                                         plot_legend=_NO_LEGEND))
    if states:
        panels.append(rrb.TimeSeriesView(origin="/controller", name="Controller states z"))
    for name in fields:
        panels.append(rrb.TensorView(origin=f"/field/{name}", name=f"Field: {name}"))
    return rrb.Blueprint(
        rrb.Horizontal(left, rrb.Grid(*panels, grid_columns=2), column_shares=[2, 3]),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
