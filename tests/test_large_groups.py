"""Large groups (issue 17, part 3; issue 14, item 7): MuJoCo's arena sized for the composed
model, and the run's memory estimated before anything is allocated.

The 20 000 point-mass build and run itself takes minutes and ~3 GB on the 2 shared cores, so
it is the benchmark's ``--large`` check (formation_mj/commands/bench.py), not a test; here the sizing
logic is checked at sizes where MuJoCo's own arena would be too large, without building them."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from formation_mj.model import builder
from formation_mj import scenario_from_dict
from formation_mj.model.agents import compile_spec, parse_agent
from formation_mj.commands.bench import grid_scenario
from formation_mj.model.builder import World, arena_bytes, build
from formation_mj.commands.cli import main
from formation_mj.errors import ScenarioError
from formation_mj.simulation.runner import check_memory, memory_estimate
from test_validation import dumps

ASSETS = Path(__file__).resolve().parent.parent / "assets"
MiB, GiB = 2**20, 2**30


def _agent(name: str) -> mujoco.MjModel:
    return compile_spec(parse_agent(ASSETS / f"{name}.xml"))


@pytest.mark.parametrize("agent, n, world", [
    ("point_mass", 40, World()),
    ("planar_body", 120, World(contacts=True, floor=True)),
    ("arm_2link", 7, World(integrator="implicitfast")),
])
def test_the_default_arena_formula_is_mujocos(agent, n, world):
    """mujoco_default_arena (the size the builder decides on) against the narena MuJoCo gives
    the composed model itself (no memory set at these sizes). Within 1 MiB: MuJoCo rounds up to
    whole MiB and sizeof(mjContact) is bounded (1 KiB), not read."""
    model, layout, info = build(ASSETS / f"{agent}.xml", n, world=world)
    counts = builder._counts(_agent(agent), n, info.dof, world)
    for key in ("nq", "nv", "nu", "na", "nbody", "njnt", "ngeom", "nsite"):
        assert counts[key] == getattr(model, key), key
    assert abs(builder.mujoco_default_arena(counts) - model.narena) <= MiB
    assert arena_bytes(_agent(agent), n, actuators=info.dof, world=world) is None  # small: MuJoCo's own


def test_mujocos_default_arena_cannot_be_allocated_at_20000_point_masses_ours_can():
    """What made 20 000 point masses fail with "Could not allocate memory": MuJoCo's default
    arena has a dense (njmax + nv)^2 term, 65 GB at nv = 40 000, more than this 24 GiB machine;
    the builder's is linear in the model's size."""
    agent, world = _agent("point_mass"), World()
    c = builder._counts(agent, 20000, 2, world)
    assert builder.mujoco_default_arena(c) > 60e9
    ours = arena_bytes(agent, 20000, actuators=2, world=world)
    assert ours is not None and 50 * MiB < ours < 256 * MiB
    with_contacts = arena_bytes(agent, 20000, actuators=2, world=World(contacts=True, floor=True))
    assert ours < with_contacts < 1 * GiB
    assert arena_bytes(agent, 10000, actuators=2, world=world) < ours  # linear, not constant


@pytest.mark.parametrize("agent, world, touching", [
    ("point_mass", World(integrator="RK4"), False),
    ("point_mass", World(integrator="implicit", contacts=True, floor=True, gravity=(0, 0, -9.81)), True),
    ("planar_body", World(integrator="implicitfast", contacts=True, floor=True), False),
    ("diff_drive", World(integrator="RK4", contacts=True, floor=True, gravity=(0, 0, -9.81)), True),
    ("arm_2link", World(integrator="Euler"), False),
])
def test_a_sized_arena_holds_what_the_steps_use(agent, world, touching, monkeypatch):
    """The builder's size forced at a small n (ARENA_DEFAULT_LIMIT = 0): the model gets exactly
    that arena, and 20 steps from a grid (agents on the floor and touching it where contacts
    are on) use at most half of it (MjData.maxuse_arena, MuJoCo's own high-water mark)."""
    monkeypatch.setattr(builder, "ARENA_DEFAULT_LIMIT", 0)
    n = 60
    model, layout, info = build(ASSETS / f"{agent}.xml", n, world=world, underactuated=True)
    assert model.narena == arena_bytes(_agent(agent), n, actuators=info.dof, world=world)
    data = mujoco.MjData(model)
    if agent != "arm_2link":  # spread over a grid 1.5 m apart (the arms stand at the origin)
        q = data.qpos[layout.qpos_adr]
        q[:, 0] += 1.5 * (np.arange(n) % 8)
        q[:, 1] += 1.5 * (np.arange(n) // 8)
        data.qpos[layout.qpos_adr] = q
    for _ in range(20):
        mujoco.mj_step(model, data)
    if touching:
        assert data.ncon >= n  # (the floor holds every agent)
    assert 0 < data.maxuse_arena <= model.narena / 2


def test_a_group_past_the_limit_gets_the_sized_arena_and_runs():
    """3000 point masses: MuJoCo's default would be 1.7 GB; the builder's is used instead (the
    MJB's narena), and a few steps fit in it."""
    model, layout, info = build(ASSETS / "point_mass.xml", 3000)
    sized = arena_bytes(_agent("point_mass"), 3000, actuators=2, world=World())
    assert sized is not None and model.narena == sized < 64 * MiB
    data = mujoco.MjData(model)
    data.qpos[layout.qpos_adr[:, 0]] = 2.0 * np.arange(3000)
    for _ in range(3):
        mujoco.mj_step(model, data)
    assert 0 < data.maxuse_arena <= model.narena / 2


@pytest.fixture(scope="module")
def swarm_20000(tmp_path_factory):
    data = grid_scenario(20000, 10.0, name="swarm_20000")
    path = tmp_path_factory.mktemp("large") / "swarm_20000.toml"
    path.write_text(dumps(data))
    return path, data


def test_20000_point_masses_are_accepted_where_24_gib_hold_them(swarm_20000):
    """10 s of 20 000 point masses, every step logged: arrays and build together are estimated
    under the 24 GiB of this machine, so the run is accepted."""
    _, data = swarm_20000
    sc = scenario_from_dict(data)
    need = memory_estimate(sc)
    assert 4 * GiB < need < 20 * GiB
    check_memory(sc, available=24 * GiB)  # does not raise
    with pytest.raises(ScenarioError, match="output.log_every"):
        check_memory(sc, available=need - 1)


def test_an_impossible_size_is_refused_before_allocating_with_a_one_line_hint(swarm_20000, capsys):
    path, _ = swarm_20000
    code = main(["validate", str(path), "--set", "duration=100000"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "20000 agents" in err and "GiB" in err and "output.log_every" in err and "Traceback" not in err


def _crowd(n: int, memory, duration: float = 0.02) -> dict:
    """n point masses packed 1 cm apart on a colliding floor: every sphere overlaps many others,
    so the contacts at once far exceed the 4 per geom the builder sizes the arena for."""
    data = grid_scenario(n, duration, name="crowd")
    data["sim"].update(contacts=True, floor=True, gravity=[0.0, 0.0, -9.81])
    if memory is not None:
        data["sim"]["memory"] = memory
    data["agents"]["initial_positions"] = [[0.01 * (i % 10), 0.01 * (i // 10)] for i in range(n)]
    return data


@pytest.mark.parametrize("value, nbytes", [("512M", 512 * MiB), ("2g", 2 * GiB), (" 3 K ", None),
                                           (4 * MiB, 4 * MiB), ("1024K", MiB)])
def test_sim_memory_takes_mjcf_sizes_and_bytes(value, nbytes):
    """sim.memory in MJCF's <size memory> syntax (a number with K, M, G or T) or in bytes; under
    1 MiB is refused (no model runs in less), the builder then uses it as MuJoCo's arena."""
    data = _crowd(4, value)
    if nbytes is None:
        with pytest.raises(ScenarioError, match=r"sim\.memory: .* is less than 1M"):
            scenario_from_dict(data)
        return
    sc = scenario_from_dict(data)
    assert sc.sim.memory == nbytes and sc.resolved["sim"]["memory"] == nbytes
    if nbytes <= 512 * MiB:
        from formation_mj.simulation.runner import build_plant
        assert build_plant(sc).model.narena == nbytes


@pytest.mark.parametrize("value", ["lots", "1.5G", "-2M", True, 1.5, [1]])
def test_a_bad_sim_memory_is_one_line_naming_the_key(value):
    with pytest.raises(ScenarioError, match=r"^sim\.memory: .*(not a size|less than)"):
        scenario_from_dict(_crowd(4, value))


def test_sim_memory_is_in_the_resolved_scenario_only_when_set():
    """Unset, the resolved scenario (and so every earlier run's resolved TOML) is unchanged."""
    assert "memory" not in scenario_from_dict(_crowd(4, None)).resolved["sim"]


def test_sim_memory_counts_in_the_memory_estimate():
    plain, big = scenario_from_dict(_crowd(4, None)), scenario_from_dict(_crowd(4, "4G"))
    assert memory_estimate(big) - memory_estimate(plain) == 4 * GiB
    with pytest.raises(ScenarioError, match="lower sim.memory"):
        check_memory(big, available=2 * GiB)


def test_an_arena_too_small_for_a_crowded_scene_is_one_line_with_the_size_that_runs(tmp_path, capsys):
    """200 spheres in a 10 cm square with a 1 MiB arena: MuJoCo's narrowphase runs out of the
    arena (a mujoco.FatalError, formerly a traceback). The run stops with one line naming
    sim.memory and a size; the run's outputs are not written; with that size the run completes."""
    import re
    import formation_mj

    path = tmp_path / "crowd.toml"
    path.write_text(dumps(_crowd(200, "1M")))
    out = tmp_path / "runs"
    code = main(["run", str(path), "--out", str(out), "--no-rerun", "--no-plot"])
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error: ")]  # (after numba's note, if any)
    assert code == 2 and len(errors) == 1 and "Traceback" not in err, err
    assert "sim.memory" in errors[0] and "too small" in errors[0], err
    assert not list(out.glob("crowd*")) if out.exists() else True
    size = re.search(r'sim\.memory = "([0-9]+)M"', err).group(1)
    result = formation_mj.run(scenario_from_dict(_crowd(200, f"{size}M")))
    assert int(size) >= 4 and result.diverged is None and result.collisions["steps"] > 0


def test_mujoco_warnings_of_a_run_are_reported_not_written_to_the_working_directory(tmp_path, monkeypatch, capfd):
    """100 spheres packed on a floor with a 1 MiB arena: MuJoCo's contact arena fills at t = 0
    (in the forward pass before the first step) and it drops contacts. With no handler MuJoCo
    prints that and appends it to MUJOCO_LOG.TXT in the working directory (a file outside the
    output folder, as it did here once); the run keeps each kind once, with its time, and the
    summary and the JSON report it with what to change."""
    import json

    from formation_mj.mujoco_warnings import distinct

    monkeypatch.chdir(tmp_path)
    (tmp_path / "crowd.toml").write_text(dumps(_crowd(100, "1M")))
    code = main(["run", "crowd.toml", "--out", "out", "--no-rerun", "--no-plot"])
    captured = capfd.readouterr()
    assert code == 0
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert "WARNING" not in captured.out + captured.err  # MuJoCo's own printing
    warned = [line for line in captured.out.splitlines() if "MuJoCo warned" in line]
    assert warned and any("Too many contacts" in w and "at t = 0 s" in w and "raise sim.memory" in w for w in warned)
    metrics = json.loads((tmp_path / "out" / "crowd.json").read_text())
    found = metrics.get("metrics", metrics)["mujoco_warnings"]
    assert any(w.startswith("Too many contacts") for w in found) and len(found) == len(warned)
    assert distinct(["Too many contacts (ncon = 5) Time = 0.0100.", "Too many contacts (ncon = 9) Time = 0.0200.",
                     "WARNING: other"]) == ("Too many contacts (ncon = 5) (at t = 0.01 s), 2 times", "other")


def test_a_run_without_mujoco_warnings_reports_none():
    import formation_mj

    result = formation_mj.run(scenario_from_dict(_crowd(4, None)))  # (touching, but the arena holds the contacts)
    assert result.collisions["steps"] > 0 and result.mujoco_warnings == ()
