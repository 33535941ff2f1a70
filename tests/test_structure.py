"""Model builder: composition, prefixes, layouts, mass scaling and rejection of unusable agents."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from formation_mj.model.agents import ASSETS_DIR, inspect_agent
from formation_mj.model.builder import World, agent_prefix, build
from formation_mj.errors import ModelError


@pytest.mark.parametrize("n", [1, 2, 5])
@pytest.mark.parametrize("agent,m", [("point_mass", 2), ("planar_body_offset", 3), ("point_mass_3d", 3)])
def test_composition_sizes_prefixes_and_slices(n, agent, m):
    model, layout, info = build(ASSETS_DIR / f"{agent}.xml", n)
    assert info.dof == m
    assert model.nv == model.nq == n * m
    assert model.nu == n * m + m  # one actuator per DOF plus m zero-force q_L integrators
    assert model.na == m
    for i in range(n):
        for k, jn in enumerate(info.joint_names):
            jid = model.joint(agent_prefix(i) + jn).id
            assert model.jnt_dofadr[jid] == layout.dof_adr[i, k] == i * m + k
        # agent i's actuators drive agent i's DOFs only
        for a in layout.act_adr[i]:
            dof = model.jnt_dofadr[model.actuator_trnid[a, 0]]
            assert i * m <= dof < (i + 1) * m
        assert all(model.body(b).name.startswith(agent_prefix(i)) for b in layout.body_ids[i])
    for k in range(m):
        act = model.actuator(f"formation/qL{k}")
        assert act.gainprm[0] == 0  # bookkeeping only: no force on the plant
        assert model.actuator_dyntype[act.id] == mujoco.mjtDyn.mjDYN_INTEGRATOR


def test_mass_scaling_sets_total_mass_and_scales_inertia():
    masses = [42.0, 20.0, 32.0]
    model, layout, _ = build(ASSETS_DIR / "planar_body_offset.xml", 3, masses=masses)
    base, _, _ = build(ASSETS_DIR / "planar_body_offset.xml", 1)
    for i, mass in enumerate(masses):
        bodies = layout.body_ids[i]
        assert model.body_mass[bodies].sum() == pytest.approx(mass, rel=1e-14)
        np.testing.assert_allclose(model.body_inertia[bodies[0]], base.body_inertia[1] * mass, rtol=1e-14)
        np.testing.assert_array_equal(model.body_ipos[bodies[0]], base.body_ipos[1])


def test_world_options_are_applied():
    model, _, _ = build(ASSETS_DIR / "point_mass.xml", 2,
                        world=World(timestep=0.002, integrator="implicitfast", gravity=(0, 0, -1.5)))
    assert model.opt.timestep == 0.002
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    np.testing.assert_array_equal(model.opt.gravity, [0, 0, -1.5])
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT


def test_an_agent_files_options_give_way_to_the_scenario_quietly(tmp_path, monkeypatch, capfd):
    """<option> in an agent file: the composed model keeps the scenario's options, MuJoCo is not
    left to warn about the conflict at each attach (which also wrote MUJOCO_LOG.TXT into the
    working directory), and `info` names what the file sets."""
    import warnings

    agent = tmp_path / "opt.xml"
    agent.write_text((ASSETS_DIR / "point_mass.xml").read_text().replace(
        "<worldbody>", '<option timestep="0.001" gravity="0 0 -1" density="1.2"><flag energy="enable" '
                       'contact="disable"/></option>\n  <worldbody>', 1))
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model, _, _ = build(agent, 3, world=World(timestep=0.01, gravity=(0, 0, 0)))
    assert model.opt.timestep == 0.01 and not model.opt.gravity.any() and model.opt.density == 0
    assert model.opt.enableflags == 0
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert "Attach conflict" not in capfd.readouterr().err
    info = inspect_agent(agent)
    assert info.ignored_options == ("density", "disableflags", "enableflags", "gravity", "timestep")
    assert "<option> in the file: density, disableflags, enableflags, gravity, timestep (ignored" in info.describe()
    assert inspect_agent(ASSETS_DIR / "point_mass.xml").ignored_options == ()


@pytest.mark.parametrize("agent, n, extra", [
    ("point_mass", 70, {"masses": np.linspace(1.0, 50.0, 70), "base_positions": np.arange(210.0).reshape(70, 3)}),
    ("arm_2link", 33, {"force_limits": np.full((33, 2), 7.5)}),
    ("planar_body_offset", 64, {"world": "obstacles"}),
    ("keyframed", 33, {}),
])
def test_large_groups_attached_in_sub_specs_give_the_same_model_bit_for_bit(agent, n, extra, monkeypatch,
                                                                           tmp_path):
    """Groups of more than GROUP agents are attached GROUP at a time into a sub-spec (attach
    time grows with the parent's size): the compiled model is byte for byte the one of
    attaching every agent straight into the world (MJB files compared), the layout is the
    same, and MuJoCo's warning about the sub-specs' empty prefix reaches neither the user nor
    a MUJOCO_LOG.TXT in the working directory."""
    import warnings

    from formation_mj.model import builder
    from formation_mj.maths.obstacles import Obstacle

    path = ASSETS_DIR / f"{agent}.xml"
    if agent == "keyframed":  # an agent file with a keyframe: MuJoCo notes it at each group attach
        path = tmp_path / "keyframed.xml"
        path.write_text((ASSETS_DIR / "point_mass.xml").read_text().replace(
            "</mujoco>", '  <keyframe><key name="home" qpos="0.5 -0.5"/></keyframe>\n</mujoco>'))
    if extra.get("world") == "obstacles":
        extra = {"world": World(contacts=True, floor=True, obstacles=(
            Obstacle("box", (3.0, 0.0, 0.5), (0.5, 1.0, 0.5)), Obstacle("cylinder", (-3.0, 2.0, 0.5), (0.4, 0.5))))}

    def mjb(model):
        buf = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
        mujoco.mj_saveModel(model, None, buf)
        return buf

    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        grouped, lay_g, _ = build(path, n, **extra)
    monkeypatch.setattr(builder, "GROUP", 10**9)
    direct, lay_d, _ = build(path, n, **extra)
    assert np.array_equal(mjb(grouped), mjb(direct))
    for field in ("qpos_adr", "dof_adr", "act_adr", "act_dof", "ctrl_gain"):
        np.testing.assert_array_equal(getattr(lay_g, field), getattr(lay_d, field), err_msg=field)
    np.testing.assert_array_equal(lay_g.body_ids, lay_d.body_ids)
    assert all(np.array_equal(a, b) for a, b in zip(lay_g.geom_ids, lay_d.geom_ids))
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    if agent == "keyframed":
        assert grouped.nkey == n and grouped.key(n - 1).name == f"agent{n - 1}/home"


@pytest.mark.parametrize("agent", ["point_mass", "arm_2link"])
def test_groups_merged_over_several_tree_levels_give_the_same_model_bit_for_bit(agent, monkeypatch):
    """With groups of 3 merged 4 at a time, 70 agents go through 24 groups and three merge
    levels (24 -> 6 -> 2 -> 1): the MJB is the one of attaching every agent straight into the
    world, per-agent masses and force limits (set on the attached copies) included."""
    from formation_mj.model import builder

    n = 70
    extra = {"masses": np.linspace(1.0, 5.0, n), "force_limits": np.full((n, 2), 3.0),
             "base_positions": np.arange(3.0 * n).reshape(n, 3)}

    def mjb(model):
        buf = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
        mujoco.mj_saveModel(model, None, buf)
        return buf

    monkeypatch.setattr(builder, "GROUP", 3)
    monkeypatch.setattr(builder, "FANOUT", 4)
    grouped, lay_g, _ = build(ASSETS_DIR / f"{agent}.xml", n, **extra)
    monkeypatch.setattr(builder, "GROUP", 10**9)
    direct, lay_d, _ = build(ASSETS_DIR / f"{agent}.xml", n, **extra)
    assert np.array_equal(mjb(grouped), mjb(direct))
    np.testing.assert_array_equal(lay_g.body_ids, lay_d.body_ids)
    assert grouped.body_mass[lay_g.body_ids[-1]].sum() == pytest.approx(5.0)
    assert grouped.actuator_ctrlrange[lay_g.act_adr[-1]].max() > 0


def test_gear_map_follows_actuator_order():
    info = inspect_agent(ASSETS_DIR / "damped_geared.xml")
    assert info.actuator_names == ("fy", "fx")
    np.testing.assert_array_equal(info.act_dof, [1, 0])
    np.testing.assert_array_equal(info.ctrl_gain, [4.0, -2.5])


AGENT = """<mujoco><worldbody><body name="b">{joints}<geom type="sphere" size="0.1" mass="1"/></body></worldbody>
<actuator>{actuators}</actuator></mujoco>"""


def _write(tmp_path, joints, actuators, name="agent.xml"):
    p = tmp_path / name
    p.write_text(AGENT.format(joints=joints, actuators=actuators))
    return p


@pytest.mark.parametrize("joints,actuators,message", [
    ('<joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>',
     '<motor joint="x"/>', "not fully actuated: 2 DOFs but 1 actuator (need one per DOF; no actuator on joint 'y'; or lock it: agents.lock_joints = [\"y\"])"),
    ('<joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>',
     '<motor joint="x"/><motor joint="x"/>', "drive the same joint 'x'"),
    ('<freejoint name="f"/>', '<motor joint="f"/>' * 6, "is a free joint"),
    ('<joint name="b" type="ball"/>', '<motor joint="b"/>' * 3, "is a ball joint"),
    ('<joint name="x" type="slide" axis="1 0 0"/>', '<position joint="x" kp="10"/>', "has a bias"),
    ('<joint name="x" type="slide" axis="1 0 0"/>', '<motor joint="x" gear="0"/>', "zero gain or gear"),
    ('', '', "has no joints"),
])
def test_unusable_agents_are_rejected_naming_file_and_reason(tmp_path, joints, actuators, message):
    path = _write(tmp_path, joints, actuators)
    with pytest.raises(ModelError) as exc:
        build(path, 2)
    assert message in str(exc.value)
    assert str(path) in str(exc.value)
    assert "\n" not in str(exc.value)


def test_missing_and_non_mjcf_files_are_rejected(tmp_path):
    with pytest.raises(ModelError, match="file not found"):
        inspect_agent(tmp_path / "nope.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("hello")
    with pytest.raises(ModelError, match="not an MJCF file"):
        inspect_agent(bad)
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></worldbody></mujoco>")
    with pytest.raises(ModelError, match="not valid MJCF"):
        inspect_agent(broken)
    two = tmp_path / "two.xml"
    two.write_text('<mujoco><worldbody><body><joint type="slide"/><geom size=".1"/></body>'
                   '<body><geom size=".1"/></body></worldbody><actuator><motor joint="0"/></actuator></mujoco>')
    with pytest.raises(ModelError, match="exactly one root body"):
        inspect_agent(two)
