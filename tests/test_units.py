"""The units of what a run reports, picked by the agents' joint types (formation_mj/units.py):
the run figure's axes, run's and compare's console tables."""

from __future__ import annotations

import pytest

from formation_mj import units
from formation_mj.model.agents import ASSETS_DIR, inspect_agent


@pytest.mark.parametrize("agent, position, force, rate", [
    ("point_mass", "m", "N", "m/s"),  # x, y slides
    ("arm_2link", "rad", "N m", "rad/s"),  # shoulder, elbow hinges
    ("planar_body", "m or rad", "N or N m", "m/s or rad/s"),  # x, y slides and a theta hinge
])
def test_units_follow_the_bundled_agents_joints(agent, position, force, rate):
    types = inspect_agent(ASSETS_DIR / f"{agent}.xml").joint_types
    assert (units.position_unit(types), units.force_unit(types), units.rate_unit(types)) == (position, force, rate)


def test_each_dof_has_its_own_joints_unit():
    assert units.dof_position_units(("slide", "slide", "hinge")) == ("m", "m", "rad")
    assert units.dof_position_units(()) == ()


def test_the_units_line_names_only_the_kinds_the_agents_have():
    slide = units.units_line(("slide",), tv="TV(T_a) per s")
    hinge = units.units_line(("hinge", "hinge"))
    both = units.units_line(("hinge", "slide"))
    assert "rad" not in slide and "N m" not in slide and "TV(T_a) per s in N/s" in slide
    assert "errors in rad" in hinge and "in m/s" not in hinge and "N^2" not in hinge and "TV(T) per s in N m/s" in hinge
    assert "errors in m" in both and "for hinge DOFs rad" in both
    assert units.units_line(None) == both  # joint types unknown: every unit named
