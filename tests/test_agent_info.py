"""`formation-mj info`'s account of an agent file: what its inertia does and the springs its
controllers compensate (both from the compiled file, computed when the description asks)."""

import numpy as np

from conftest import ROOT
from formation_mj.model.agents import _inertia_varies, inspect_agent


def _xml(tmp_path, body: str):
    path = tmp_path / "agent.xml"
    path.write_text(f"<mujoco><worldbody>{body}</worldbody><actuator>"
                    '<motor joint="a"/><motor joint="b"/></actuator></mujoco>')
    return path


def test_a_hinge_agent_whose_inertia_never_changes_is_said_to_be_treated_as_configuration_dependent():
    """planar_body (x, y slides and a hinge through its centre of mass: M constant) is
    described as such, while the two-link arm's M(q) does change with the elbow."""
    flat = inspect_agent(ROOT / "assets" / "planar_body.xml")
    arm = inspect_agent(ROOT / "assets" / "arm_2link.xml")
    assert not flat.constant_inertia and not _inertia_varies(flat.model)
    assert "though M(q) was the same at qpos0 and 16 random configurations" in flat.describe()
    assert _inertia_varies(arm.model)
    assert "inertia: configuration-dependent\n" in arm.describe()
    assert "inertia: constant (slide joints only)" in inspect_agent(ROOT / "assets" / "point_mass.xml").describe()


def test_an_off_centre_hinge_chain_varies(tmp_path):
    """Two hinges, the second link's mass off its axis: M_11 depends on the second angle."""
    path = _xml(tmp_path, '<body><joint name="a" type="hinge" axis="0 0 1"/><geom size=".1" mass="1"/>'
                          '<body pos="1 0 0"><joint name="b" type="hinge" axis="0 0 1"/>'
                          '<geom size=".1" pos=".5 0 0" mass="2"/></body></body>')
    assert _inertia_varies(inspect_agent(path).model)


def test_the_joint_table_lists_springs_when_a_joint_has_one(tmp_path):
    path = _xml(tmp_path, '<body name="box"><joint name="a" type="slide" axis="1 0 0" stiffness="240" springref="0.3"/>'
                          '<joint name="b" type="slide" axis="0 1 0"/><geom size=".1" mass="1"/></body>')
    lines = inspect_agent(path).describe().splitlines()
    head = next(ln for ln in lines if ln.split()[:1] == ["joint"])
    assert "stiffness" in head and "springref" in head
    row = next(ln.split() for ln in lines if ln.split()[:1] == ["a"])
    col = head.split()
    assert float(row[col.index("stiffness")]) == 240 and np.isclose(float(row[col.index("springref")]), 0.3)
    plain = inspect_agent(ROOT / "assets" / "point_mass.xml").describe()
    assert "stiffness" not in plain  # (no spring: no columns)


def test_a_pickled_agent_info_keeps_its_inertia_but_not_its_model():
    """(A sweep ships each job's scenario to its worker: the inertia at qpos0 goes with it, the
    compiled model does not.)"""
    import pickle

    info = inspect_agent(ROOT / "assets" / "arm_2link.xml")
    copy = pickle.loads(pickle.dumps(info))
    assert copy.model is None and info.model is not None
    np.testing.assert_array_equal(copy.inertia_diag, info.inertia_diag)
    assert copy.inertia_min == info.inertia_min and np.isfinite(copy.inertia_min)
    assert "inertia: configuration-dependent" in copy.describe()


def test_an_actuator_whose_gain_times_gear_overflows_is_a_problem_not_a_traceback(tmp_path):
    """Each of gainprm and gear is finite (the finite checks pass) but their product is not:
    the agent is unusable, said in one line (it raised a NameError before)."""
    path = _xml(tmp_path, '<body name="box"><joint name="a" type="slide" axis="1 0 0"/>'
                          '<joint name="b" type="slide" axis="0 1 0"/><geom size=".1" mass="1"/></body>')
    path.write_text(path.read_text().replace('<motor joint="a"/>', '<general joint="a" gear="1e300" gainprm="1e10"/>'))
    import pytest

    from formation_mj.errors import ModelError

    with pytest.raises(ModelError) as err:
        inspect_agent(path)
    assert str(err.value) == f"{path}: actuator '#0': gain * gear = inf is not a finite number"


def test_the_description_makes_one_mjdata_for_the_inertia(monkeypatch):
    """describe() needs M at qpos0 twice over (the joint table's M_kk and the smallest
    eigenvalue; whether M varies): the inertia probe hands its M(qpos0) to the qpos0 figures,
    so one MjData (~1.5 ms in the bindings) serves both, and the figures are the same bits as
    when they are asked for on their own."""
    import mujoco

    made = []
    real = mujoco.MjData

    def counted(model):
        made.append(model)
        return real(model)

    for name in ("arm_2link", "planar_body"):
        alone = inspect_agent(ROOT / "assets" / f"{name}.xml")
        diag, low = alone.inertia_diag, alone.inertia_min  # (its own MjData: nothing else asked)
        info = inspect_agent(ROOT / "assets" / f"{name}.xml")
        monkeypatch.setattr(mujoco, "MjData", counted)
        made.clear()
        text = info.describe()
        monkeypatch.setattr(mujoco, "MjData", real)
        assert len(made) == 1, name
        np.testing.assert_array_equal(info.inertia_diag, diag)
        assert info.inertia_min == low and f"smallest eigenvalue {low:.4g}" in text
        assert ("though M(q) was the same" in text) == (name == "planar_body")


def test_the_inertia_unit_is_the_joints_own():
    """The smallest eigenvalue of M is in kg for slide joints only, kg m^2 for hinges only, and
    both for mixed agents (formation_mj.units: slide kg, hinge kg m^2): it said "(kg m^2 or kg)"
    for every agent."""
    for name, unit in (("point_mass", "(kg)"), ("arm_2link", "(kg m^2)"), ("planar_body", "(kg or kg m^2)")):
        line = next(ln for ln in inspect_agent(ROOT / "assets" / f"{name}.xml").describe().splitlines()
                    if "smallest eigenvalue" in ln)
        assert line.endswith(unit), (name, line)


def test_an_agent_short_of_actuators_is_told_which_joints_have_none(tmp_path):
    """"2 DOFs but 1 actuators" had the plural wrong and named no joint: the joints without an
    actuator are named (an actuator with a problem of its own still counts as on its joint);
    an under-actuated description counts in the singular too."""
    path = tmp_path / "agent.xml"
    path.write_text('<mujoco><worldbody><body><joint name="a" type="slide"/><joint name="b" type="hinge"/>'
                    '<joint name="c" type="slide" axis="0 1 0"/><geom size=".1" mass="1"/></body></worldbody>'
                    '<actuator><motor joint="a"/><position joint="c" kp="1"/></actuator></mujoco>')
    from formation_mj.model.agents import examine_agent  # (inspect_agent raises on a problem: examine lists them)

    problems = examine_agent(path).problems
    assert "not fully actuated: 3 DOFs but 2 actuators (need one per DOF; no actuator on joint 'b'; or lock it: agents.lock_joints = [\"b\"])" in problems
    path.write_text(path.read_text().replace('<position joint="c" kp="1"/>', ""))
    problems = examine_agent(path).problems
    assert problems == ("not fully actuated: 3 DOFs but 1 actuator (need one per DOF; no actuator on joints 'b', "
                        "'c'; or lock them: agents.lock_joints = [\"b\", \"c\"])",), problems
    under = inspect_agent(path, underactuated=True).describe()
    assert "usable: under-actuated (1 actuator, 3 DOFs)" in under, under
