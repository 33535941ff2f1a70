"""Published robot files as agents (formation_mj.model.robots): torque adaptation, locked joints, fixed
bases, asset paths, and what `formation-mj info` says about them.

Inputs are of two kinds: the project's fixtures in tests/fixtures/robots/ (written in the form
robot collections publish, see the README there) and dm_control's suite models, files nobody on
this project wrote, shipped by the dm-control wheel of the test extra."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest

import formation_mj
from conftest import ROOT, seed
from formation_mj.model.agents import examine_agent, inspect_agent, largest_stable_kp
from formation_mj.model.builder import World, agent_prefix, build
from formation_mj.commands.cli import main
from formation_mj.errors import ModelError, ScenarioError
from formation_mj.model.robots import Adaptation

FIXTURES = ROOT / "tests" / "fixtures" / "robots"
SERVO_ARM = FIXTURES / "servo_arm" / "arm.xml"
FLOATING = FIXTURES / "floating_base" / "robot.xml"
QUADROTOR = FIXTURES / "quadrotor.xml"
ARM_AS_AGENT = Adaptation(actuators="torque", lock_joints=("finger_*",))


def _suite() -> Path:
    """dm_control's suite folder, found without importing dm_control (its MJCF files only)."""
    spec = importlib.util.find_spec("dm_control")
    if spec is None:
        pytest.fail("dm-control is not installed: it is in the test extra (pip install -e '.[test]')")
    return Path(spec.submodule_search_locations[0]) / "suite"


# ----------------------------------------------------------------------------- torque
def test_servos_become_torque_motors_without_the_class_ctrlrange_gains_or_biases():
    """The fixture's <general class="arm"> carries ctrlrange -2.9..2.9 (radians) and a servo's
    gain and bias; after the adaptation every arm actuator is a unit motor whose ctrl is the joint
    force, limited by forcerange (pan, +-60), by the joint's actuatorfrcrange (lift, +-40), or
    not at all (elbow): never by the class's joint-angle ctrlrange."""
    model, layout, info = build(SERVO_ARM, 2, adaptation=ARM_AS_AGENT)
    assert info.dof == 3 and info.joint_names == ("shoulder_pan", "shoulder_lift", "elbow")
    np.testing.assert_array_equal(info.force_range, [[-60, 60], [-40, 40], [-np.inf, np.inf]])
    for i in range(2):
        adr = layout.act_adr[i]
        np.testing.assert_array_equal(model.actuator_gainprm[adr, 0], 1.0)
        np.testing.assert_array_equal(model.actuator_gear[adr, 0], 1.0)
        assert not model.actuator_biasprm[adr].any() and not model.actuator_forcelimited[adr].any()
        assert (model.actuator_biastype[adr] == mujoco.mjtBias.mjBIAS_NONE).all()
        np.testing.assert_array_equal(model.actuator_ctrllimited[adr], [1, 1, 0])
        np.testing.assert_array_equal(model.actuator_ctrlrange[adr[:2]], [[-60, 60], [-40, 40]])
    # the ctrl is the joint force: 7 N m asked on every joint gives 7 N m (pan and lift within range)
    d = mujoco.MjData(model)
    d.ctrl[layout.act_adr[0]] = 7.0
    mujoco.mj_forward(model, d)
    np.testing.assert_allclose(d.qfrc_actuator[layout.dof_adr[0]], 7.0, rtol=1e-15)
    assert any("'lift' (position servo) -> torque motor" in n and "actuatorfrcrange" in n for n in info.notes)


def test_a_motor_already_on_a_joint_is_kept_and_its_torque_limit_shown():
    """dm_control's pendulum: a motor with ctrlrange +-1 and gear 1 limits the torque to +-1 N m."""
    info = inspect_agent(_suite() / "pendulum.xml", adaptation=Adaptation(actuators="torque"))
    assert info.dof == 1 and info.ctrl_gain[0] == 1
    np.testing.assert_array_equal(info.force_range, [[-1, 1]])
    assert "[-1, 1]" in info.describe()
    # the file's floor, light and cameras sit under <worldbody>, outside the pendulum: said, not attached
    assert any(n.startswith("not attached") and "1 geom ('floor')" in n for n in info.notes)


def test_force_limits_never_raise_the_files_own_limits():
    """agents.force_limits set every ctrlrange to +-limit / gear, replacing the file's: 200 N m on
    a Panda lifted its published 12 N m wrist limits, and 1 N m on dm_control's reacher (motors
    of +-1 ctrl x gear 0.05) gave 20 times its torque. The tighter of the two is kept."""
    limits = np.array([[50.0, 50.0, 50.0], [30.0, 30.0, 30.0]])
    model, layout, info = build(SERVO_ARM, 2, adaptation=ARM_AS_AGENT, force_limits=limits)
    # the adapted file: pan +-60 (its forcerange), lift +-40 (its joint's actuatorfrcrange), elbow unlimited
    np.testing.assert_array_equal(model.actuator_ctrlrange[layout.act_adr[0]], [[-50, 50], [-40, 40], [-50, 50]])
    np.testing.assert_array_equal(model.actuator_ctrlrange[layout.act_adr[1]], [[-30, 30], [-30, 30], [-30, 30]])
    model, layout, info = build(_suite() / "reacher.xml", 2, force_limits=np.array([[1.0, 0.01], [1.0, 0.01]]))
    for i in range(2):  # ctrl +-1 is 0.05 N m: kept; 0.01 N m is ctrl +-0.2
        np.testing.assert_allclose(model.actuator_ctrlrange[layout.act_adr[i]], [[-1, 1], [-0.2, 0.2]], rtol=1e-15)


def test_an_actuator_on_a_tendon_of_one_joint_is_moved_onto_the_joint_with_the_same_force(tmp_path):
    """dm_control's point_mass drives root_x and root_y through fixed tendons whose other
    coefficient is 0: each tendon moves one joint alone, so its actuator drives that joint, and
    with actuators = "torque" it is moved onto it (gear x coefficient). It was refused as 'does
    not act on a joint', leaving the suite's point mass no agent. A tendon of two joints stays
    refused."""
    p = tmp_path / "tendons.xml"
    p.write_text('<mujoco><worldbody><body><joint name="a" type="slide"/><joint name="b" type="slide" axis="0 1 0"/>'
                 '<joint name="c" type="slide" axis="0 0 1"/><geom size=".1" mass="2"/></body></worldbody><tendon>'
                 '<fixed name="ta"><joint joint="a" coef="2"/><joint joint="b" coef="0"/></fixed>'
                 '<fixed name="tb"><joint joint="b" coef="-0.5"/></fixed>'
                 '<fixed name="tab"><joint joint="a" coef="1"/><joint joint="b" coef="1"/></fixed></tendon>'
                 '<actuator><motor name="ma" tendon="ta" gear="3" ctrlrange="-1 1"/>'
                 '<position name="pb" tendon="tb" kp="50" forcerange="-4 4"/><motor name="mc" joint="c"/></actuator>'
                 '</mujoco>')
    from formation_mj.mujoco_warnings import captured

    with captured():  # (MuJoCo warns of this test model's singular inertia: kept off MUJOCO_LOG.TXT)
        original = mujoco.MjModel.from_xml_path(str(p))
    info = inspect_agent(p, adaptation=Adaptation(actuators="torque"))
    assert info.actuator_names == ("ma", "pb", "mc") and list(info.act_dof) == [0, 1, 2]
    np.testing.assert_array_equal(info.force_range[:2], [[-6, 6], [-2, 2]])  # ctrlrange x 3 x 2; forcerange x 0.5
    assert any(n.startswith("actuator 'ma' on tendon 'ta', which moves joint 'a' alone (coefficient 2), -> on joint "
                            "'a'") for n in info.notes)
    d0, d = mujoco.MjData(original), mujoco.MjData(info.model)
    d0.ctrl[0] = d.ctrl[0] = 0.5
    with captured():
        for data, model in ((d0, original), (d, info.model)):
            mujoco.mj_forward(model, data)
    assert d.qfrc_actuator[0] == d0.qfrc_actuator[0] == 3.0  # 0.5 x gear 3 x coefficient 2
    p.write_text(p.read_text().replace('tendon="ta"', 'tendon="tab"'))
    assert any("actuator 'ma' does not act on a joint (it drives a tendon)" in x
               for x in examine_agent(p, adaptation=Adaptation(actuators="torque")).problems)
    assert examine_agent(_suite() / "point_mass.xml").problems == (  # as published: said what to set
        "actuators 't1', 't2' do not act on a joint (each drives a tendon); each actuator must drive one DOF (their "
        "tendons move one joint each: set agents.actuators = \"torque\"; info: --actuators torque)",)
    suite = inspect_agent(_suite() / "point_mass.xml", adaptation=Adaptation(actuators="torque"))
    assert suite.joint_names == ("root_x", "root_y") and suite.fully_actuated
    np.testing.assert_array_equal(suite.force_range, [[-0.1, 0.1], [-0.1, 0.1]])  # ctrlrange +-1 x gear 0.1


def test_masses_scale_an_adapted_agent():
    model, layout, info = build(SERVO_ARM, 2, masses=[5.0, 8.0], adaptation=ARM_AS_AGENT)
    for i, mass in enumerate((5.0, 8.0)):
        assert model.body_mass[layout.body_ids[i]].sum() == pytest.approx(mass, rel=1e-14)


def test_several_actuators_on_one_joint_keep_the_first(tmp_path):
    p = tmp_path / "two.xml"
    p.write_text('<mujoco><worldbody><body><joint name="j" type="hinge"/><geom size=".1" mass="1"/></body>'
                 '</worldbody><actuator><position name="p" joint="j" kp="5"/><velocity name="v" joint="j" kv="1"/>'
                 '</actuator></mujoco>')
    info = inspect_agent(p, adaptation=Adaptation(actuators="torque"))
    assert info.actuator_names == ("p",)
    assert any("removed actuator 'v'" in n for n in info.notes)


# ----------------------------------------------------------------------------- locking
def test_locked_fingers_are_welded_at_qpos0_and_what_couples_them_goes():
    """finger_* locked: the joints, their equality, the tendon, its actuator and the sensor on a
    finger are removed; the finger bodies stay, welded where qpos0 has them (same world pose as
    in the file at qpos0, offset by base_positions), and the agent's mass is unchanged."""
    base = np.array([[0.0, 0.0, 0.0], [1.5, -0.5, 0.2]])
    model, layout, info = build(SERVO_ARM, 2, adaptation=ARM_AS_AGENT, base_positions=base)
    original = mujoco.MjModel.from_xml_path(str(SERVO_ARM))
    assert model.neq == 0 and model.ntendon == 0
    assert model.nsensor == 2  # pan_pos of each agent; grip_pos went with finger_left
    d0 = mujoco.MjData(original)
    mujoco.mj_forward(original, d0)
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    for i in range(2):
        for body in ("left_finger", "right_finger", "hand"):
            np.testing.assert_allclose(d.xpos[model.body(agent_prefix(i) + body).id],
                                       d0.xpos[original.body(body).id] + base[i], atol=1e-15)
            np.testing.assert_allclose(d.xquat[model.body(agent_prefix(i) + body).id],
                                       d0.xquat[original.body(body).id], atol=1e-15)
        assert model.body_mass[layout.body_ids[i]].sum() == pytest.approx(original.body_mass.sum(), rel=1e-15)
    for what in ("removed tendon 'grip'", "removed equality constraint", "removed actuator 'gripper'",
                 "removed sensor 'grip_pos'", "dropped 1 keyframe(s) 'home'", "locked 2 joint(s)"):
        assert any(what in n for n in info.notes), what


def test_locking_one_of_two_coupled_fingers_or_nothing_is_a_problem():
    with pytest.raises(ModelError) as exc:
        inspect_agent(SERVO_ARM, adaptation=Adaptation(actuators="torque", lock_joints=("finger_left", "wrist*")))
    msg = str(exc.value)
    assert "lock_joints pattern 'wrist*' matches no joint (joints: shoulder_pan" in msg
    assert "tendon 'grip' couples locked joint(s) finger_left with finger_right" in msg
    assert "equality constraint between finger_left and finger_right couples locked finger_left" in msg
    assert "\n" not in msg
    # the tendon still names the removed finger_left: MuJoCo's "joint 'finger_left' not found in
    # tendon 0" only echoes the problems above, so it is not appended to them
    assert "does not compile" not in msg and "not found" not in msg


#: An arm joint and a gripper whose finger closes a loop, as xArm 7's and Robotiq 2F-85's do: the
#: driver link carries the finger, and a connect constraint ties the finger to a spring link
#: hinged on the gripper base; a weld ties a site on the finger to one on the driver link.
FOUR_BAR = """<mujoco><worldbody><body name="base"><geom size=".1" mass="2"/>
  <body name="link" pos="0 0 .2"><joint name="pan" axis="0 0 1"/><geom size=".05" mass="1"/>
    <body name="gripper" pos="0 0 .2"><geom size=".03" mass=".5"/>
      <body name="driver" pos="0 .03 .05"><joint name="driver_joint" axis="1 0 0"/><geom size=".01" mass=".05"/>
        <site name="on_driver" pos="0 0 .01"/>
        <body name="finger" pos="0 .03 .04"><joint name="finger_joint" axis="1 0 0"/><geom size=".01" mass=".05"/>
          <site name="on_finger"/></body></body>
      <body name="spring_link" pos="0 .02 .07"><joint name="spring_joint" axis="1 0 0"/>
        <geom size=".01" mass=".02"/></body></body></body></body></worldbody>
  <equality><connect body1="finger" body2="spring_link" anchor="0 .01 .01"/>
    <weld site1="on_finger" site2="on_driver"/></equality>
  <actuator><motor joint="pan"/></actuator></mujoco>"""


def test_a_loop_closed_by_connect_and_weld_goes_when_every_joint_in_it_is_locked(tmp_path):
    """A user locks a gripper's joints (xArm 7's six finger and knuckle joints): the connect and
    weld constraints between the now welded bodies hold nothing and are removed, so the arm is an
    agent; they stayed, and "equality constraints couple the agent's DOFs" named no way out."""
    p = tmp_path / "four_bar.xml"
    p.write_text(FOUR_BAR)
    info = inspect_agent(p, adaptation=Adaptation(lock_joints=("driver_joint", "finger_joint", "spring_joint")))
    assert info.dof == 1 and info.joint_names == ("pan",)
    assert info.model.neq == 0
    connect = [n for n in info.notes if n.startswith("removed the connect constraint between bodies 'finger' and "
                                                     "'spring_link'")]
    assert connect and "(finger_joint, driver_joint, spring_joint)" in connect[0]
    assert any(n.startswith("removed the weld constraint between sites 'on_finger' and 'on_driver'") for n in info.notes)
    model, layout, _ = build(p, 2, adaptation=Adaptation(lock_joints=("*_joint",)))
    assert model.neq == 0 and model.nv == 2


def test_a_loop_through_a_joint_left_free_still_couples_the_dofs(tmp_path):
    """The spring link's joint left free: the connect still closes a loop through it (kept, and
    reported); the weld's bodies are welded (finger and driver locked), so it goes."""
    p = tmp_path / "four_bar.xml"
    p.write_text(FOUR_BAR.replace('<motor joint="pan"/>', '<motor joint="pan"/><motor joint="spring_joint"/>'))
    info = examine_agent(p, adaptation=Adaptation(lock_joints=("driver_joint", "finger_joint")))
    assert info.model.neq == 1 and info.model.eq_type[0] == mujoco.mjtEq.mjEQ_CONNECT
    assert any(p.startswith("equality constraints couple") for p in info.problems)
    assert not any("connect constraint" in n for n in info.notes)
    assert any("weld constraint" in n for n in info.notes)


def test_the_equality_problem_names_each_constraint_and_the_joints_of_its_loop(tmp_path):
    """Cassie with its passive joints locked stays unusable: each shin's loops close through the
    knee and foot, motorised joints no lock may take. The problem said only "equality constraints
    couple the agent's DOFs ... (lock the coupled joints)"; it names each constraint, and for a
    connect or weld the joints of its loop (the ones to lock, all of them, for it to go)."""
    p = tmp_path / "four_bar.xml"
    p.write_text(FOUR_BAR)
    problem = next(x for x in examine_agent(p).problems if x.startswith("equality constraints"))
    assert problem.startswith("equality constraints couple the agent's DOFs (connect of bodies 'finger' and "
                              "'spring_link' (a loop through finger_joint, driver_joint, spring_joint); weld of bodies "
                              "'finger' and 'driver' (a loop through finger_joint)); ")
    problem = next(x for x in examine_agent(SERVO_ARM).problems if x.startswith("equality constraints"))
    assert "(joints finger_left and finger_right)" in problem


def test_cheetah_with_its_planar_root_locked_is_a_six_dof_agent():
    """dm_control's cheetah: rootx/rootz/rooty are unactuated slide/hinge joints of the torso;
    locking root* fixes the torso and leaves the six motorised leg joints."""
    info = inspect_agent(_suite() / "cheetah.xml", adaptation=Adaptation(lock_joints=("root*",)))
    assert info.dof == 6 and info.fully_actuated and info.joint_names[0] == "bthigh"
    np.testing.assert_array_equal(info.force_range[:, 1], [120, 90, 60, 90, 60, 30])  # ctrlrange 1 x gear
    model, layout, _ = build(_suite() / "cheetah.xml", 2, adaptation=Adaptation(lock_joints=("root*",)))
    assert model.nv == 12 and layout.m == 6
    # its <compiler settotalmass="14"> is deprecated in MuJoCo 3.3+: a note of the file's, not a
    # Python UserWarning naming formation_mj's source line
    assert any(n.startswith("the agent file uses compiler attribute 'settotalmass', which MuJoCo deprecates")
               for n in info.compile_notes), info.compile_notes


def test_a_dropped_keyframe_gives_its_pose_on_the_joints_the_agent_keeps(tmp_path):
    """Menagerie's 'home' keyframes are the robots' sensible start (the Panda's qpos0 has joint4 at
    0, outside its range [-3.07, -0.07]); dropped, the note gives each key's values on the DOFs
    left after the free joint and the locked ones are removed, in the agent's DOF order, to paste
    into initial_positions. A key with no qpos of the file's size has no values to give."""
    p = tmp_path / "keyed.xml"
    p.write_text('<mujoco><worldbody><body name="torso" pos="0 0 1"><freejoint name="root"/><geom size=".1"/>'
                 '<body name="a"><joint name="j1" axis="0 0 1"/><geom size=".1"/>'
                 '<body name="b"><joint name="ball" type="ball"/><joint name="j2" type="slide"/><geom size=".1"/>'
                 '<body name="c"><joint name="finger"/><geom size=".1"/></body></body></body></body></worldbody>'
                 '<actuator><motor joint="j1"/><motor joint="j2"/></actuator><keyframe>'
                 '<key name="home" qpos="0 0 1 1 0 0 0  -1.2345678 1 0 0 0  0.25 0.04"/>'
                 '<key name="push" ctrl="1 2"/></keyframe></mujoco>')
    info = examine_agent(p, adaptation=Adaptation(base="fixed", lock_joints=("finger",)))
    note = info.notes[0]
    assert note.startswith("dropped 2 keyframe(s) 'home', 'push':"), info.notes
    assert note.endswith("; on the agent's joints (j1, j2): 'home' = [-1.23457, 0.25]")
    assert info.joint_names == ("j1", "ball", "j2")  # (the ball joint is a problem of its own)


# ----------------------------------------------------------------------------- base
def test_a_floating_base_is_a_problem_naming_its_body_until_fixed():
    info = examine_agent(FLOATING)
    assert any("(unnamed in the file, here 'torso_joint') on body 'torso' is a free joint" in p
               and 'agents.base = "fixed"' in p for p in info.problems)
    base = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    model, layout, info = build(FLOATING, 2, adaptation=Adaptation(base="fixed"), base_positions=base)
    assert info.dof == 2 and info.joint_names == ("hip_a", "hip_b")
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    for i in range(2):  # the torso stays where qpos0 has it (0.5 m up in the file), offset by base_positions
        np.testing.assert_allclose(d.xpos[model.body(agent_prefix(i) + "torso").id], base[i] + [0, 0, 0.5])


def test_humanoid_with_a_fixed_base_is_a_21_dof_agent():
    info = inspect_agent(_suite() / "humanoid.xml", adaptation=Adaptation(base="fixed"))
    assert info.dof == 21 and info.fully_actuated and "root" not in info.joint_names


def test_a_quadrotor_is_said_plainly_to_be_driven_by_site_wrenches():
    info = examine_agent(QUADROTOR, adaptation=Adaptation(base="fixed", actuators="torque"))
    assert info.problems[0].startswith("this robot is driven by site or body wrenches (thrust1, thrust2, thrust3, "
                                       "thrust4)")
    assert "cannot be an agent for the joint-space laws" in info.problems[0]


# ----------------------------------------------------------------------------- assets
def test_meshes_textures_assetdir_and_includes_resolve_against_the_files_folder(tmp_path, monkeypatch):
    """The composed model is compiled from the working directory the user runs in: meshdir,
    texturedir (servo arm, with <include>), assetdir (floating base) and dm_control's
    ./common/*.xml includes still resolve against each file's own folder."""
    work = tmp_path / "elsewhere"
    work.mkdir()
    monkeypatch.chdir(work)
    rel = Path(os.path.relpath(SERVO_ARM, work))
    model, _, _ = build(rel, 2, adaptation=ARM_AS_AGENT)
    assert model.nmesh == 2 and model.ntex >= 2  # one mesh and one texture per agent
    model, _, _ = build(Path(os.path.relpath(FLOATING, work)), 2, adaptation=Adaptation(base="fixed"))
    assert model.nmesh == 2
    model, _, _ = build(Path(os.path.relpath(_suite() / "reacher.xml", work)), 2)
    assert model.nmat > 0  # from common/materials.xml


def test_a_missing_mesh_is_said_to_be_missing_with_the_path_looked_at(tmp_path, monkeypatch):
    """A Menagerie folder fetched without its largest meshes (the UR5e's upperarm_3.obj): MuJoCo
    says "Error: Error opening file 'PATH'", which read as "does not compile: Error: Error opening
    file ..."; the error says the file does not exist, at the path the file's folder gives,
    whatever the working directory."""
    robot = tmp_path / "robot"
    (robot / "assets").mkdir(parents=True)
    (robot / "arm.xml").write_text('<mujoco><compiler meshdir="assets"/><asset><mesh file="upperarm.obj"/></asset>'
                                   '<worldbody><body><joint name="j"/><geom type="mesh" mesh="upperarm"/></body>'
                                   '</worldbody><actuator><motor joint="j"/></actuator></mujoco>')
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ModelError) as exc:
        inspect_agent(Path("robot/arm.xml"))
    assert str(exc.value) == (f"robot/arm.xml: a file it names does not exist: {robot / 'assets' / 'upperarm.obj'} "
                              "(an asset of the file: meshdir, texturedir and assetdir are resolved against the agent "
                              "file's folder)")
    (robot / "assets" / "upperarm.obj").write_text("v 0 0 0\n")  # there, but not a mesh: MuJoCo's own words
    with pytest.raises(ModelError, match="does not compile: Error: at least 4 vertices required"):
        inspect_agent(robot / "arm.xml")


# ----------------------------------------------------------------------------- info
def test_info_lists_every_problem_at_once(capsys):
    """Every problem, the servos of one kind in one line: a Panda as published repeated "actuator
    'actuatorN' has a bias (position/velocity servo); use a motor (or set ...)" seven times, a
    1300-character error line."""
    assert main(["info", str(SERVO_ARM)]) == 2
    cap = capsys.readouterr()
    for problem in ("equality constraints couple", "actuators 'pan', 'lift', 'elbow_servo' have a bias "
                    "(position/velocity servos); use motors (or set agents.actuators = \"torque\"",
                    "actuator 'gripper' does not act on a joint (it drives a tendon)",
                    "not fully actuated: 5 DOFs but 4 actuators"):
        assert problem in cap.out and problem in cap.err
    assert "usable: no (4 problems)" in cap.out
    assert cap.err.count("has a bias") + cap.err.count("have a bias") == 1
    assert len(cap.err.strip().splitlines()) == 1


def test_actuators_of_one_kind_of_problem_are_one_line_each_kind(tmp_path):
    """The shadow hand's four tendon actuators, a servo and two actuators with activation dynamics:
    one line per kind, each naming its actuators in file order, at the place of the first."""
    p = tmp_path / "hand.xml"
    p.write_text('<mujoco><worldbody><body><joint name="a"/><geom size=".1"/><body><joint name="b"/><geom size=".1"/>'
                 '<body><joint name="c"/><geom size=".1"/></body></body></body></worldbody>'
                 '<tendon><fixed name="t"><joint joint="a" coef="1"/><joint joint="b" coef="1"/></fixed></tendon>'
                 '<actuator><intvelocity name="i1" joint="a" kp="1" actrange="-1 1"/><motor name="m1" tendon="t"/>'
                 '<position name="p" joint="b" kp="1"/><intvelocity name="i2" joint="c" kp="1" actrange="-1 1"/>'
                 '<motor name="m2" tendon="t"/></actuator></mujoco>')
    problems = examine_agent(p).problems
    assert problems[:3] == (
        "actuators 'i1', 'i2' have activation dynamics; use force actuators (motors) (or set agents.actuators = "
        "\"torque\"; info: --actuators torque)",
        "actuators 'm1', 'm2' do not act on a joint (each drives a tendon); each actuator must drive one DOF",
        "actuator 'p' has a bias (position/velocity servo); use a motor (or set agents.actuators = \"torque\"; "
        "info: --actuators torque)")


def test_info_names_the_actuators_it_cannot_use_rather_than_saying_there_are_none(capsys):
    """A Panda or UR5e as published: seven position servos on its joints and a tendon actuator.
    info said "actuators: none on joints", beside problems about those very actuators; it names
    each and what it drives, and after the adaptation only the one left unusable."""
    assert main(["info", str(SERVO_ARM)]) == 2
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("  actuators:"))
    assert line == ("  actuators: none usable as they are (see the problems): pan -> shoulder_pan, lift -> shoulder_lift, "
                    "elbow_servo -> elbow, gripper -> tendon 'grip'")
    assert main(["info", str(SERVO_ARM), "--actuators", "torque"]) == 2
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("  actuators:"))
    assert line.startswith("  actuators: pan -> shoulder_pan (force/ctrl 1), ")
    assert line.endswith("; not usable as they are (see the problems): gripper -> tendon 'grip'")
    assert main(["info", str(QUADROTOR), "--base", "fixed"]) == 2
    assert "  actuators: none usable as they are (see the problems): thrust1 -> site 'rotor1', " in capsys.readouterr().out


def test_info_shows_changes_ranges_passive_terms_inertia_gains_and_warnings(capsys):
    assert main(["info", str(SERVO_ARM), "--actuators", "torque", "--lock", "finger_*", "--timestep", "0.002"]) == 0
    out = capsys.readouterr().out
    assert "changes:" in out and "removed tendon 'grip'" in out and "usable: yes" in out
    row = next(line.split() for line in out.splitlines() if line.strip().startswith("shoulder_lift "))
    # the lift servo's ctrlrange -2..2 (radians) is gone with the servo: its ctrl is the force now
    assert row[1:] == ["fore", "[-2.9,", "2.9]", "0.05", "0.5", "0", row[7], "[-40,", "40]", "[-40,", "40]"]
    info = inspect_agent(SERVO_ARM, adaptation=ARM_AS_AGENT)
    assert info.inertia_min == pytest.approx(np.linalg.eigvalsh(_M0(SERVO_ARM, ARM_AS_AGENT))[0], rel=1e-12)
    assert f"smallest eigenvalue {info.inertia_min:.4g}" in out
    kp = largest_stable_kp(0.002)
    assert f"kp < {kp:.4g} 1/s^2" in out and f"kp < {kp * info.inertia_min:.4g}, " in out
    assert "joint limits on shoulder_pan, shoulder_lift, elbow" in out


def _M0(path, adaptation):
    model, _, _ = build(path, 1, adaptation=adaptation)
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, M)
    return M


def test_the_colliding_geoms_counted_are_the_agents_not_the_files_floor_and_walls(tmp_path):
    """A Menagerie scene.xml has a floor under <worldbody>, dm_control's reacher a floor, four
    walls and two marker geoms: composition leaves them behind (a note says so), so the warning
    counts the root body's geoms only (reacher said 10 where its arm has 3)."""
    p = tmp_path / "scene.xml"
    p.write_text('<mujoco><worldbody><geom name="floor" type="plane" size="1 1 .1"/><geom name="wall" size=".1"/>'
                 '<body><joint name="j"/><geom size=".1"/><geom size=".1" contype="0" conaffinity="0"/>'
                 '<body><joint name="k"/><geom size=".1"/></body></body></worldbody>'
                 '<actuator><motor joint="j"/><motor joint="k"/></actuator></mujoco>')
    info = inspect_agent(p)
    assert any(w.startswith("2 geom(s) can collide") for w in info.warnings), info.warnings
    assert any("2 geoms ('floor', 'wall')" in n for n in info.notes)
    info = inspect_agent(_suite() / "reacher.xml")
    assert any(w.startswith("3 geom(s) can collide") for w in info.warnings), info.warnings


def test_a_file_in_degrees_is_said_to_be_so_with_a_range_both_ways(tmp_path):
    """dm_control's files keep MuJoCo's default angle="degree" (reacher's wrist: range="-160 160"),
    while info's table, initial_positions and the references are radians: a user reading the
    file wrote degrees. info says so once, with the first limited hinge's range both ways; a file
    in radians, or one with no limited hinge, has no such note."""
    body = '<worldbody><body><joint name="{}" range="-90 45"/><geom size=".1"/></body></worldbody>'
    p = tmp_path / "deg.xml"
    p.write_text(f'<mujoco>{body.format("elbow")}<actuator><motor joint="elbow"/></actuator></mujoco>')
    info = inspect_agent(p)
    np.testing.assert_allclose(info.joint_ranges, [[-np.pi / 2, np.pi / 4]])
    assert ("the file writes angles in degrees (<compiler angle=\"degree\">, MuJoCo's default): joint 'elbow' "
            "range [-90, 45] there is [-1.571, 0.7854] rad; initial_positions") in " ".join(info.notes)
    p.write_text(f'<mujoco><compiler angle="radian"/>{body.format("elbow")}<actuator><motor joint="elbow"/>'
                 '</actuator></mujoco>')
    assert not any("degrees" in n for n in inspect_agent(p).notes)
    assert not any("degrees" in n for n in inspect_agent(_suite() / "pendulum.xml").notes)  # (no range)


def test_largest_stable_gain_is_the_rk4_real_axis_bound():
    """Critically damped, the error dynamics' double root is -sqrt(kp); RK4's stability interval
    on the negative real axis ends at -2.785293563... (the real root of 1 + x + x^2/2 + x^3/6 +
    x^4/24 = 1 other than 0), so kp < (2.7853 / h)^2. Semi-implicit Euler as the scenario checks
    it (1 + x): kp < (2 / h)^2."""
    x = np.roots([1 / 24, 1 / 6, 1 / 2, 1, 0])
    edge = min(r.real for r in x if abs(r.imag) < 1e-12 and r.real < 0)
    h = 0.004
    assert largest_stable_kp(h) == pytest.approx((edge / h) ** 2, rel=1e-9)
    assert largest_stable_kp(h, "Euler") == pytest.approx((2 / h) ** 2, rel=1e-9)
    assert largest_stable_kp(h, "implicit") == np.inf


def test_info_warns_about_dry_friction(tmp_path, capsys):
    p = tmp_path / "dry.xml"
    p.write_text('<mujoco><worldbody><body><joint name="j" type="hinge" frictionloss="0.3"/>'
                 '<geom size=".1" mass="1"/></body></worldbody><actuator><motor joint="j"/></actuator></mujoco>')
    assert main(["info", str(p)]) == 0
    assert "dry friction (frictionloss) on j 0.3" in capsys.readouterr().out


def test_dm_control_models_are_told_apart(capsys):
    """Several suite files at once: usable as published (reacher), under-actuated (acrobot,
    cartpole), several root bodies and under-actuated at once (finger)."""
    suite = _suite()
    reacher = inspect_agent(suite / "reacher.xml")
    assert reacher.dof == 2 and reacher.fully_actuated
    assert any("joint limits on wrist" in w for w in reacher.warnings)
    for name, bare in (("acrobot", "shoulder"), ("cartpole", "hinge_1")):  # (the joint with no motor named)
        assert examine_agent(suite / f"{name}.xml").problems == (
            f"not fully actuated: 2 DOFs but 1 actuator (need one per DOF; no actuator on joint '{bare}'; or lock "
            f"it: agents.lock_joints = [\"{bare}\"])",)
    # dm_control's hopper: its planar root has no actuators; locking it leaves the actuated leg
    hopper = examine_agent(suite / "hopper.xml").problems
    assert hopper == ("not fully actuated: 7 DOFs but 4 actuators (need one per DOF; no actuator on joints 'rootx', "
                      "'rootz', 'rooty'; or lock them: agents.lock_joints = [\"rootx\", \"rootz\", \"rooty\"])",), hopper
    assert examine_agent(suite / "hopper.xml", adaptation=Adaptation(lock_joints=("root*",))).fully_actuated
    finger = examine_agent(suite / "finger.xml").problems
    assert finger[0] == "an agent file needs exactly one root body under <worldbody>, found 2"
    assert "not fully actuated: 3 DOFs but 2 actuators" in finger[1]
    assert any("frictionloss" in w for w in examine_agent(suite / "finger.xml").warnings)


# ----------------------------------------------------------------------------- scenario
def _arm_scenario(**agents):
    a = {"model": str(SERVO_ARM), "count": 2, "actuators": "torque", "lock_joints": ["finger_*"],
         "base_positions": [[0, 0, 0], [1, 0, 0]], "initial_positions": [[0.1, -0.2, 0.3], [0.0, 0.1, -0.2]],
         "_replace": True}
    a.update(agents)
    return seed(agents=a, duration=2.0,
                sim={"timestep": 0.002, "integrator": "RK4", "control": "continuous", "gravity": [0, 0, -9.81]},
                average={"kind": "polynomial", "coefficients": [[0.0], [-0.3], [0.5]], "_replace": True},
                formation={"initial": [[0.2, 0.0, 0.0]], "transitions": [], "_replace": True},
                controller={"kind": "computed_torque", "kp": 100.0, "kv": 20.0, "_replace": True})


def test_a_scenario_adapts_the_file_as_it_builds_and_records_how():
    sc = formation_mj.scenario_from_dict(_arm_scenario())
    assert sc.m == 3 and sc.agents.adaptation == ARM_AS_AGENT
    assert sc.resolved["agents"]["lock_joints"] == ["finger_*"] and sc.resolved["agents"]["actuators"] == "torque"
    r = formation_mj.run(sc)
    assert r.diverged is None
    # Exact model, no friction, ranges not reached, constant reference: every error component
    # follows e'' + 20 e' + 100 e = 0 from rest, e(t) = e0 (1 + 10 t) e^-10t. The largest, e0 = 0.5
    # rad, is 0.5 * 21 * e^-20 = 2.16e-8 at t = 2 s; RK4's local error at h = 0.002 (kp h^2 = 4e-4)
    # is some 1e-10 relative, so 1e-6 relative is ample and still fails for any model mismatch.
    e0 = np.abs(r.e[0]).max()
    assert e0 == pytest.approx(0.5)
    assert np.abs(r.e[-1]).max() == pytest.approx(e0 * 21 * np.exp(-20.0), rel=1e-6)
    json.dumps(sc.resolved)


def test_initial_positions_outside_a_joints_range_name_the_joint():
    with pytest.raises(ScenarioError) as exc:
        formation_mj.scenario_from_dict(_arm_scenario(initial_positions=[[0.1, -0.2, 0.3], [0.0, 0.1, 2.7]]))
    assert str(exc.value) == ("agents.initial_positions[1][2]: 2.7 is outside the range [-2.5, 2.5] of joint "
                              "'elbow'")


@pytest.mark.parametrize("key, value, where, problem", [
    ("actuators", "torques", "agents.actuators", "'torques' is not one of as_is, torque; did you mean 'torque'?"),
    ("base", "floating", "agents.base", "is not one of as_is, fixed"),
    ("lock_joints", "finger_*", "agents.lock_joints", "expected a list of joint-name patterns"),
    ("lock_joints", ["nope*"], "agents.model", "lock_joints pattern 'nope*' matches no joint"),
])
def test_bad_adaptation_keys(key, value, where, problem):
    with pytest.raises(ScenarioError) as exc:
        formation_mj.scenario_from_dict(_arm_scenario(**{key: value}))
    assert exc.value.key == where and problem in str(exc.value)


def test_set_takes_a_bare_path_as_a_string(tmp_path, capsys):
    sub = tmp_path / "scen"
    sub.mkdir()
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "arm.xml").write_text((ROOT / "assets" / "point_mass.xml").read_text())
    scenario = sub / "s.toml"
    scenario.write_text((ROOT / "scenarios" / "seed_ch6_ct.toml").read_text())
    assert main(["validate", str(scenario), "--set", "agents.model=../robots/arm.xml"]) == 0
    assert main(["validate", str(scenario), "--set", "agents.model=../robots/nope.xml"]) == 2
    err = capsys.readouterr().err
    assert "agents.model" in err and "file not found" in err and "not a TOML value" not in err


def test_a_run_whose_desired_configuration_leaves_a_joint_range_says_so():
    """A Panda's reference 0.02 rad past joint4's upper limit (-0.07) settled 0.26 rad off with
    nothing to say why: the limit is a constraint force no law models. The run's metrics say
    where q^d = S_W^-1 q_a^d leaves a range; here the elbow's reference 2.4 + 0.1 t passes its
    limit 2.5 at t = 1 s, for both agents (the formation offsets only the pan joint)."""
    from formation_mj.sinks.metrics import metrics_of, table

    d = _arm_scenario()
    d["average"] = {"kind": "polynomial", "coefficients": [[0.0, 0.0], [-0.3, 0.0], [2.4, 0.1]]}
    d["agents"]["initial_positions"] = [[0.1, -0.3, 2.4], [-0.1, -0.3, 2.4]]
    sc = formation_mj.scenario_from_dict(d)
    r = formation_mj.run(sc)
    exits = metrics_of(r, sc)["desired_outside_joint_range"]
    assert exits["joints"] == ["elbow"] and exits["agents"] == [0, 1]
    t_out = r.t[np.flatnonzero(r.q_des[:, 0, 2] > 2.5 + 1e-9)]
    assert exits["first_time"] == t_out[0] == pytest.approx(1.0, abs=0.0021)  # (one step of 0.002 s)
    assert exits["fraction"] == pytest.approx(len(t_out) / len(r.t))
    assert exits["worst"] == {"joint": "elbow", "agent": exits["worst"]["agent"], "unit": "rad",
                              "beyond": pytest.approx(0.1, rel=1e-9)}  # 2.4 + 0.1 x 2 - 2.5
    line = [ln for ln in table(metrics_of(r, sc), "t").splitlines() if "q^d outside a range" in ln]
    assert line and "elbow (agents 0, 1) from t = 1 s" in line[0] and "0.1 rad beyond" in line[0]
    r = formation_mj.run(formation_mj.scenario_from_dict(_arm_scenario()))  # inside every range: no such figure
    assert "desired_outside_joint_range" not in metrics_of(r, formation_mj.scenario_from_dict(_arm_scenario()))


def test_the_estimate_model_is_adapted_as_the_agents_are():
    d = _arm_scenario()
    d["estimate"] = {"model": str(SERVO_ARM)}
    sc = formation_mj.scenario_from_dict(d)
    from formation_mj.simulation.runner import build_estimate

    assert build_estimate(sc).layout.m == 3


def test_an_estimate_file_without_the_locked_joints_is_the_estimate_of_one_with_them(tmp_path):
    """A Panda's estimate without its hand (Menagerie's panda_nohand.xml beside panda.xml): the
    agents' lock_joints = ["finger_*"] applied to it matched nothing, an error, so a model that
    leaves out the hand could not be the controller's. There it is a note; the estimate's joints
    must still match the agents' (checked)."""
    arm = "".join(f'<body name="l{k}" pos="0 0 .3"><joint name="{j}" axis="{ax}"/><geom size=".04" mass="2"/>'
                  for k, (j, ax) in enumerate([("shoulder_pan", "0 0 1"), ("shoulder_lift", "0 1 0"),
                                               ("elbow", "0 1 0")]))
    p = tmp_path / "arm_nohand.xml"
    p.write_text(f'<mujoco><worldbody><body name="base"><geom size=".1" mass="4"/>{arm}{"</body>" * 4}</worldbody>'
                 '<actuator><motor joint="shoulder_pan"/><motor joint="shoulder_lift"/><motor joint="elbow"/>'
                 '</actuator></mujoco>')
    d = _arm_scenario()
    d["estimate"] = {"model": str(p)}
    sc = formation_mj.scenario_from_dict(d)
    from formation_mj.simulation.runner import build_estimate

    assert build_estimate(sc).layout.m == 3
    info = inspect_agent(p, adaptation=sc.agents.adaptation.for_estimate())
    assert "lock_joints pattern 'finger_*' matches no joint (joints: shoulder_pan, shoulder_lift, elbow)" in info.notes
    with pytest.raises(ModelError, match="matches no joint"):  # (the agents' own file: still an error)
        inspect_agent(p, adaptation=sc.agents.adaptation)
    d["estimate"] = {"model": str(_suite() / "reacher.xml")}
    with pytest.raises(ScenarioError, match="do not match the agent's"):
        formation_mj.scenario_from_dict(d)


def test_world_options_reach_an_adapted_agent():
    model, _, _ = build(SERVO_ARM, 2, adaptation=ARM_AS_AGENT, world=World(timestep=0.004, integrator="Euler"))
    assert model.opt.timestep == 0.004 and model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
