"""Shared helpers: scenario dictionaries built in code (the same validation as TOML files)."""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

# Tests send Ctrl-C (SIGINT) to the processes they start, as a user's terminal does. A suite
# started as a background job of a non-interactive shell (`cmd &` in a script) inherits SIGINT
# ignored, and every process it starts would ignore it too (exec keeps an ignored signal
# ignored): the Ctrl-C tests then fail though the program is right (seen in a fresh-clone run).
# With a handler here, the processes the tests start begin with SIGINT at its default again.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

SEED = {
    "name": "seed_test",
    "duration": 20.0,
    "sim": {"timestep": 0.01, "integrator": "RK4", "control": "continuous", "gravity": [0, 0, 0]},
    "agents": {
        "model": "point_mass", "count": 4, "masses": [42, 20, 32, 12],
        "initial_positions": [[0, 0], [-2, -1], [-3, 2], [-1, 3]],
    },
    "average": {"kind": "polynomial", "coefficients": [[0, 0, 0.05], [0, 0, 0.05]]},
    "formation": {
        "initial": [[0, 10], [0, 10], [0, 10]],
        "transitions": [
            {"start": 10.0, "end": 21.0, "to": [[0, 10], [-10, -10], [0, 10]]},
            {"start": 31.0, "end": 45.0, "to": [[0, 10], [-20, -10], [0, 10]]},
        ],
    },
    "controller": {"kind": "computed_torque", "kp": 10.0, "kv": 5.0},
}

SMC = {"kind": "sliding_mode", "lambda": 2.0, "gamma": 200.0, "m1": 120.0, "m2": 0.0,
       "switching": "saturation", "boundary_layer": 1.0}


def seed(**changes) -> dict:
    """A copy of the seed ch. 6 scenario with top-level keys / sections replaced or updated."""
    d = copy.deepcopy(SEED)
    for k, v in changes.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict) and not v.pop("_replace", False):
            d[k].update(v)
        else:
            d[k] = v
    return d


def rk4_amplification(kp: float, kv: float, h: float) -> np.ndarray:
    """R(hA) for the error dynamics e'' + kv e' + kp e = 0, A = [[0, 1], [-kp, -kv]]."""
    A = np.array([[0.0, 1.0], [-kp, -kv]]) * h
    I = np.eye(2)
    return I + A + A @ A / 2 + A @ A @ A / 6 + A @ A @ A @ A / 24


def analytic_error(kp: float, kv: float, t: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """exp(A t) x0 for each t (x0 = (e0, edot0)); returns (len(t), 2)."""
    A = np.array([[0.0, 1.0], [-kp, -kv]])
    return _expm2(A, np.asarray(t, dtype=float)) @ x0


def cli(*args, env=None, timeout=300):
    """``python -m formation_mj ARGS`` in a subprocess (exit codes, stderr, no tracebacks)."""
    return subprocess.run([sys.executable, "-m", "formation_mj", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=timeout)


def assert_scenario_error(data: dict, key: str, fragment: str, *, source="x.toml", base_dir=None) -> str:
    """Validating ``data`` fails with one line ``SOURCE: KEY: ...`` containing ``fragment``."""
    import formation_mj
    from formation_mj.errors import ScenarioError

    with pytest.raises(ScenarioError) as exc:
        formation_mj.scenario_from_dict(data, source=source, base_dir=base_dir)
    text = str(exc.value)
    assert text.startswith(f"{source}: {key}:"), text
    assert fragment in text, text
    assert "\n" not in text
    return text


@pytest.fixture
def seed_dict():
    return seed()


def _expm2(A: np.ndarray, t: np.ndarray) -> np.ndarray:
    """exp(A t) for a 2 x 2 A and each t, by Putzer's formula (handles a double eigenvalue)."""
    tr, det = np.trace(A), np.linalg.det(A)
    disc = np.sqrt(complex(tr * tr / 4 - det))
    l1, l2 = tr / 2 + disc, tr / 2 - disc
    e1 = np.exp(l1 * t)
    if abs(l1 - l2) > 1e-9 * max(1.0, abs(l1)):
        f = (e1 - np.exp(l2 * t)) / (l1 - l2)
    else:
        f = t * e1
    I = np.eye(2)
    return np.real(e1[:, None, None] * I + f[:, None, None] * (A - l1 * I))


def read_recording(path, contents, *, index: str | None = "sim_time"):
    """The columns of ``contents`` (entity path patterns) of a written .rrd, read back with
    rerun's own API (rerun-sdk[catalog]: a local server bound to 127.0.0.1), as one arrow table,
    sorted by ``index`` (None: the static columns)."""
    import rerun as rr

    with rr.server.Server(host="127.0.0.1", datasets={"run": [path]}) as srv:
        client = srv.client()  # (kept alive while the reader's frame is collected)
        table = client.get_dataset("run").filter_contents(list(contents)).reader(index=index).to_arrow_table()
    return table.sort_by(index) if index else table


def tensor_frames(table, column: str) -> list[dict]:
    """The tensors logged in ``column`` of a table from :func:`read_recording`, one per logged
    frame (rows where the entity was not logged are left out): dicts with "shape" and "buffer"."""
    return [x[0] if isinstance(x, list) else x for x in table.column(column).to_pylist() if x is not None]


def recording_contents(path, *, store: str = "recording") -> dict:
    """Every value a written .rrd stores, read with rerun's own chunk reader (``rr.chunk.RrdReader``):
    entity -> (component, arrow type, component type, archetype) -> the rows over all chunks of
    ``store`` ("recording" or "blueprint"), each (index values, or None when static; value), sorted.
    It does not depend on how rerun cut the data into chunks. Left out: the write's wall-clock
    stamps (``log_time``, ``RecordingInfo:start_time``). In the blueprint store the views' and
    containers' ids (random UUIDs) are renamed by a walk of the container tree from the viewport."""
    import rerun as rr

    reader = rr.chunk.RrdReader(path)
    stores = reader.recordings() if store == "recording" else reader.blueprints()
    assert len(stores) == 1, stores
    out: dict = {}
    for chunk in reader.stream(store=stores[0]).to_chunks():
        batch = chunk.to_record_batch()
        kinds = {f.name: (f.metadata or {}).get(b"rerun:kind") for f in batch.schema}
        times = [batch.column(name).cast("int64").to_pylist() for name, kind in kinds.items()
                 if kind == b"index" and name != "log_time"]
        entity = out.setdefault(batch.schema.metadata[b"rerun:entity_path"].decode(), {})
        for name, kind in kinds.items():
            if kind != b"data" or name == "RecordingInfo:start_time":
                continue
            field = batch.schema.field(name)
            meta = field.metadata or {}
            key = (name, str(field.type), meta.get(b"rerun:component_type"), meta.get(b"rerun:archetype"))
            values = batch.column(name).to_pylist()
            entity.setdefault(key, []).extend((tuple(t[r] for t in times) if times else None, v)
                                              for r, v in enumerate(values) if v is not None)
    for components in out.values():
        for rows in components.values():
            rows.sort(key=lambda row: (row[0] is not None, row[0] or (), repr(row[1])))
    return _renamed_blueprint_ids(out) if store == "blueprint" else out


def _renamed_blueprint_ids(contents: dict) -> dict:
    import re
    import uuid

    pattern = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")

    def values(entity, component):
        return [v for key, rows in contents.get(entity, {}).items() if key[0] == component for _, v in rows]

    names: dict = {}
    queue = [str(uuid.UUID(bytes=bytes(v[0] if isinstance(v[0], list) else v)))
             for v in values("/viewport", "ViewportBlueprint:root_container")]
    while queue:
        u = queue.pop(0)
        if u not in names:
            names[u] = f"id{len(names)}"
            queue += [pattern.search(item).group(0) for v in values(f"/container/{u}", "ContainerBlueprint:contents")
                      for item in v]
    assert set(pattern.findall(repr(contents))) <= set(names), "an id outside the container tree"

    def rename(v):
        if isinstance(v, str):
            return pattern.sub(lambda m: names[m.group(0)], v)
        if isinstance(v, (list, tuple)):
            if len(v) == 16 and all(isinstance(x, int) and 0 <= x < 256 for x in v):  # an id as 16 bytes
                u = str(uuid.UUID(bytes=bytes(v)))
                if u in names:
                    return names[u]
            return type(v)(rename(x) for x in v)
        return v

    return {rename(e): {k: rename(rows) for k, rows in comps.items()} for e, comps in contents.items()}


#: A two-slide agent MuJoCo's compiler warns of: settotalmass, deprecated (it rescales the masses
#: to 3 kg; dm_control's cheetah uses it). The compile-note tests of run, validate, info, tune,
#: compare and identify write it.
SETTOTALMASS = """<mujoco>
  <compiler settotalmass="3"/>
  <worldbody><body><joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>
    <geom size=".1" mass="1"/></body></worldbody>
  <actuator><motor joint="x"/><motor joint="y"/></actuator>
</mujoco>
"""


@pytest.fixture(scope="session", autouse=True)
def no_mujoco_log_in_the_working_directory():
    """MuJoCo appends a warning no handler took to MUJOCO_LOG.TXT in the working directory: the
    package's calls all run inside ``mujoco_warnings.captured``, and the tests' own MuJoCo calls
    must too (a test's model that warned left one in the repository's root). Checked once, at
    the end of the session: the file is not created or grown by the tests."""
    log = Path.cwd() / "MUJOCO_LOG.TXT"
    before = log.stat().st_size if log.exists() else None
    yield
    after = log.stat().st_size if log.exists() else None
    assert after == before, f"MuJoCo wrote {log} during the tests: a MuJoCo call outside mujoco_warnings.captured"
