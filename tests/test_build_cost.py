"""What a build does once, and the cheaper forms of the agent checks and the layout.

A build reads and parses the agent file once (the inspection's spec, copied before it is
compiled, is the one attached); a file that names no other file is parsed from the text read
for the checks. The option, finite-number, M-block and agent-element helpers are checked
against the plain forms they replace (the forms of the earlier code, written out here), on
models nobody here wrote as well as the bundled agents.
"""

from __future__ import annotations

import random
import shutil

import mujoco
import numpy as np
import pytest

from formation_mj.errors import ModelError
from formation_mj.model import agents, builder
from formation_mj.model.agents import ASSETS_DIR, inspect_agent
from formation_mj.model.builder import World, build

BUNDLED = sorted(ASSETS_DIR.glob("*.xml"))


def test_a_build_reads_and_parses_the_agent_file_once(monkeypatch):
    import formation_mj.inputs as inputs

    reads, parses = [], []
    real_read, real_parse = inputs.read_regular, agents._parse
    monkeypatch.setattr(inputs, "read_regular", lambda *a, **k: reads.append(a[0]) or real_read(*a, **k))
    monkeypatch.setattr(agents, "_parse", lambda *a, **k: parses.append(a[0]) or real_parse(*a, **k))
    model, layout, info = build(ASSETS_DIR / "point_mass.xml", 4, masses=[42, 20, 32, 12],
                                world=World(gravity=(0, 0, 0)))
    assert len(reads) == 1 and len(parses) == 1
    assert model.nbody == 5 and np.allclose(model.body_mass[1:], [42, 20, 32, 12])


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_the_spec_parsed_from_the_text_is_the_one_from_file(path, tmp_path, monkeypatch):
    text = path.read_text()
    assert not agents._check_referenced_files(path, text)  # (names no file: parsed from the text)
    monkeypatch.chdir(tmp_path)
    shutil.copy(path, tmp_path / path.name)
    for p in (path, type(path)(path.name)):  # absolute, and relative to the working directory
        ours, theirs = agents._spec_of_text(p, text, []), mujoco.MjSpec.from_file(str(p))
        assert ours.modelfiledir == theirs.modelfiledir
        assert ours.to_xml() == theirs.to_xml()


def test_a_file_that_includes_another_is_parsed_from_its_folder(tmp_path, monkeypatch):
    folder = tmp_path / "agent"
    folder.mkdir()
    text = (ASSETS_DIR / "point_mass.xml").read_text()
    body = text[text.index("<worldbody>"):text.index("</actuator>") + len("</actuator>")]
    (folder / "parts.xml").write_text(f"<mujoco>{body}</mujoco>")
    (folder / "agent.xml").write_text('<mujoco model="included">\n  <include file="parts.xml"/>\n</mujoco>\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the include is found beside the file, not in the working directory
    assert agents._check_referenced_files(folder / "agent.xml", (folder / "agent.xml").read_text())
    info = inspect_agent(folder / "agent.xml")
    assert info.dof == 2 and info.joint_names == ("x", "y")


def test_a_parse_error_keeps_mujocos_message(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></worldbody></mujoco>")
    with pytest.raises(ModelError, match=r"not valid MJCF: XML parse error at line 1: mismatched element") as err:
        inspect_agent(bad)
    assert "\n" not in str(err.value)


def _option_settings_by_dir(spec) -> tuple:
    """The earlier form: every non-callable attribute of a default spec's option, np.array_equal."""
    default = mujoco.MjSpec().option
    names = [k for k in dir(default) if not k.startswith("_") and not callable(getattr(default, k))]
    return tuple(k for k in sorted(names)
                 if not np.array_equal(np.asarray(getattr(spec.option, k)), np.asarray(getattr(default, k))))


def test_option_settings_agree_with_every_field_compared():
    rng = random.Random(0)
    names = [k for k in dir(mujoco.MjSpec().option) if not k.startswith("_")]
    seen = 0
    for _ in range(400):
        spec = mujoco.MjSpec()
        for k in rng.sample(names, rng.randint(0, 4)):
            v = getattr(spec.option, k)
            if isinstance(v, np.ndarray):
                w = v.copy()
                w[rng.randrange(w.size)] = rng.choice([np.nan, 0.0, -0.0, 1.0, np.inf])
                setattr(spec.option, k, w)
            elif isinstance(v, float):
                setattr(spec.option, k, rng.choice([np.nan, 0.0, -0.0, v, 2 * v, np.inf]))
            else:
                setattr(spec.option, k, rng.choice([v, 0, 1, v + 1]))
        ours = agents.option_settings(spec)
        assert ours == _option_settings_by_dir(spec)
        seen += bool(ours)
    assert seen > 100  # (the draws set options, not only defaults)
    assert agents.option_settings(mujoco.MjSpec.from_file(str(ASSETS_DIR / "point_mass.xml"))) == ()


@pytest.mark.parametrize("field,value", [("body_mass", np.nan), ("jnt_axis", np.inf), ("geom_quat", -np.inf),
                                         ("actuator_ctrlrange", np.nan), ("qpos0", np.nan)])
def test_the_finite_check_names_the_field_and_the_value(field, value):
    model = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / "arm_2link.xml"))
    getattr(model, field).flat[-1] = value
    with pytest.raises(ModelError, match=rf"{field.replace('_', ' ', 1)} holds a value that is not a finite number "
                                         rf"\({value:g}\)"):
        agents._check_finite(model, ASSETS_DIR / "arm_2link.xml")


def test_the_finite_check_accepts_unlimited_ranges_and_reports_the_first_field():
    model = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / "point_mass.xml"))
    model.actuator_ctrlrange[:] = [-np.inf, np.inf]
    model.actuator_forcerange[:] = [-np.inf, np.inf]
    agents._check_finite(model, None)  # (unlimited ranges may be +-inf)
    model.geom_size[0, 0] = np.inf
    model.body_pos[1, 0] = np.nan  # listed before geom_size: named first
    with pytest.raises(ModelError, match="body pos holds a value"):
        agents._check_finite(model, None)


def test_unlimited_rows_are_np_tiles():
    for m in (0, 1, 7):
        ours, tile = agents._unlimited(m), np.tile([-np.inf, np.inf], (m, 1))
        assert ours.dtype == tile.dtype and ours.shape == tile.shape and np.array_equal(ours, tile)


def _m_index_per_entry(model, dof_adr):
    """The earlier form: one (a, b) entry of every agent's block at a time."""
    n, m = dof_adr.shape
    M_index, M_present = np.zeros((n, m, m), dtype=int), np.zeros((n, m, m), dtype=bool)
    offsets = np.arange(int(model.M_rownnz.max(initial=0)))
    for a in range(m):
        for b in range(m):
            r, c = np.maximum(dof_adr[:, a], dof_adr[:, b]), np.minimum(dof_adr[:, a], dof_adr[:, b])
            start = model.M_rowadr[r].astype(int)
            inside = offsets[None, :] < model.M_rownnz[r][:, None]
            cols = model.M_colind[np.minimum(start[:, None] + offsets[None, :], model.M_colind.size - 1)]
            hit = (cols == c[:, None]) & inside
            present = hit.any(axis=1)
            M_index[present, a, b] = start[present] + hit[present].argmax(axis=1)
            M_present[:, a, b] = present
    return M_index, M_present


def _agent_elements_by_search(model, roots):
    """The earlier form: flatnonzero, argsort of the owned elements, np.split."""
    n = roots.size
    agent_of = np.full(model.nbody, -1, dtype=int)
    agent_of[roots] = np.arange(n)
    owner = agent_of[model.body_rootid]
    bodies = np.flatnonzero(owner >= 0)
    bodies = bodies[np.argsort(owner[bodies], kind="stable")]
    per_agent = np.bincount(owner[owner >= 0], minlength=n)
    geom_owner = owner[model.geom_bodyid]
    geoms = np.flatnonzero(geom_owner >= 0)
    geoms = geoms[np.argsort(geom_owner[geoms], kind="stable")]
    splits = np.cumsum(np.bincount(geom_owner[geoms], minlength=n))[:-1]
    return bodies.reshape(n, per_agent[0]).astype(int), tuple(np.split(geoms.astype(int), splits))


@pytest.mark.parametrize("agent,n", [("point_mass", 4), ("arm_2link", 3), ("arm_6dof", 2), ("planar_body_offset", 40),
                                     ("diff_drive", 3)])
def test_layout_indices_match_the_per_entry_forms(agent, n):
    from formation_mj.maths.obstacles import Obstacle

    world = World(obstacles=(Obstacle(type="sphere", pos=(5.0, 5.0, 0.5), size=(1.0,)),))  # (world geoms are nobody's)
    model, layout, info = build(ASSETS_DIR / f"{agent}.xml", n, world=world, underactuated=True)
    M_index, M_present = _m_index_per_entry(model, layout.dof_adr)
    assert np.array_equal(layout.M_index, M_index) and np.array_equal(layout.M_present, M_present)
    assert layout.M_index.dtype == M_index.dtype
    roots = model.body_rootid[layout.body_ids[:, 0]]
    bodies, geoms = _agent_elements_by_search(model, roots)
    assert np.array_equal(layout.body_ids, bodies) and layout.body_ids.dtype == bodies.dtype
    assert len(layout.geom_ids) == len(geoms) == n
    assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(layout.geom_ids, geoms))


def test_layout_ids_name_a_missing_element():
    model = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / "point_mass.xml"))
    assert builder._ids(model, mujoco.mjtObj.mjOBJ_JOINT, ["y", "x"]).tolist() == [1, 0]
    with pytest.raises(ModelError, match="internal: the composed model has no 'z'"):
        builder._ids(model, mujoco.mjtObj.mjOBJ_JOINT, ["x", "z"])
