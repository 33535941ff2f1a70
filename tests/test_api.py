"""The Python API's contract with a user: the scenario a run saves in its JSON loads back to the
same scenario, and arguments of the wrong kind are clear errors."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

import formation_mj
from formation_mj.commands.cli import main
from conftest import ROOT
from test_validation import dumps

#: seed (no estimate), a wrong-model [estimate] (masses, and another agent file), sensing (kalman),
#: actuator limits, disturbances (an endless one: "end" unset), 6-DOF arms (masses unset: the
#: file's own are written), and a scenario of another law with obstacles.
ROUND_TRIP = ["seed_ch6_ct", "seed_ch6_smc_sat", "planar_wrong_model", "sensing", "actuator_limits",
              "disturbance_rejection", "arms_6dof_formation", "obstacle_field"]


def _mjb(model: mujoco.MjModel) -> bytes:
    buf = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf.tobytes()


def _differences(a, b, where="scenario") -> list[str]:
    """Where two scenarios' values differ: dataclass fields and objects' attributes recursively,
    arrays by shape, dtype and bits, compiled MuJoCo models by their MJB bytes."""
    if isinstance(a, mujoco.MjModel):
        return [] if isinstance(b, mujoco.MjModel) and _mjb(a) == _mjb(b) else [f"{where}: models differ"]
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a2, b2 = np.asarray(a), np.asarray(b)
        same = a2.shape == b2.shape and a2.dtype == b2.dtype and np.array_equal(a2, b2, equal_nan=a2.dtype.kind == "f")
        return [] if same else [f"{where}: {a!r} != {b!r}"]
    if type(a) is not type(b):
        return [f"{where}: {type(a).__name__} != {type(b).__name__}"]
    if dataclasses.is_dataclass(a):
        return sum((_differences(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
                    for f in dataclasses.fields(a)), [])
    if isinstance(a, (list, tuple)):
        if len(a) != len(b):
            return [f"{where}: {len(a)} != {len(b)} items"]
        return sum((_differences(x, y, f"{where}[{i}]") for i, (x, y) in enumerate(zip(a, b))), [])
    if isinstance(a, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(a)} != {sorted(b)}"]
        return sum((_differences(a[k], b[k], f"{where}[{k!r}]") for k in a), [])
    if type(a).__module__.startswith("formation_mj") and hasattr(a, "__dict__"):
        return _differences(vars(a), vars(b), where)
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


@pytest.mark.parametrize("name", ROUND_TRIP)
def test_the_saved_scenario_loads_back_to_the_same_scenario(name, tmp_path, monkeypatch):
    """``scenario_from_dict(json["scenario"])`` is the scenario that ran, from any folder: every
    field (the compiled agent model byte for byte), but where it was read from (``source``,
    ``overrides``). Unset keys are left out of the saved scenario (JSON's null is no scenario
    value; TOML has none), so it is also a scenario file as it is."""
    sc = formation_mj.load_scenario(name)
    saved = json.loads(json.dumps(sc.resolved))  # (what `run` writes as "scenario", cli.py)
    monkeypatch.chdir(tmp_path)  # (another folder: the saved model paths are absolute)
    back = formation_mj.scenario_from_dict(saved)
    assert _differences(dataclasses.replace(sc, source=None, overrides=()), back) == []
    as_toml = tmp_path / "back.toml"
    as_toml.write_text(dumps(saved))
    assert _differences(dataclasses.replace(sc, source=as_toml), formation_mj.load_scenario(as_toml)) == []


def test_a_run_of_the_saved_scenario_is_the_same_run(tmp_path, monkeypatch):
    """The walkthrough's case: the JSON `run seed_ch6_ct` wrote (its metrics.after unset) loads
    back, and running it gives the npz's arrays bit for bit."""
    monkeypatch.chdir(tmp_path)
    assert main(["run", "seed_ch6_ct", "--set", "duration=0.3", "--no-rerun", "--no-plot", "--quiet"]) == 0
    doc = json.loads((tmp_path / "runs" / "seed_ch6_ct.json").read_text())
    assert "after" not in doc["scenario"]["metrics"] and None not in doc["scenario"]["metrics"].values()
    result = formation_mj.run(formation_mj.scenario_from_dict(doc["scenario"]))
    with np.load(tmp_path / "runs" / "seed_ch6_ct.npz") as z:
        for key in ("t", "q", "qvel", "e", "u"):
            assert np.array_equal(getattr(result, key), z[key]), key


def test_masses_equal_to_the_file_s_own_are_unset(tmp_path):
    """agents.masses equal to the agent file's own mass scale nothing: the scenario is the one
    without them (as the saved scenario writes unset masses), and the plant is the same model."""
    from formation_mj.simulation.runner import build_plant

    sc = formation_mj.load_scenario("arms_6dof_formation")
    assert sc.agents.masses is None
    doc = tomllib.loads((ROOT / "scenarios" / "arms_6dof_formation.toml").read_text())
    doc["agents"]["masses"] = [sc.agents.info.total_mass] * sc.agents.count
    doc["agents"]["model"] = str(sc.agents.model)
    same = formation_mj.scenario_from_dict(doc)
    assert same.agents.masses is None and same.resolved["agents"]["masses"] == doc["agents"]["masses"]
    doc["agents"]["masses"][0] *= 1.5
    other = formation_mj.scenario_from_dict(doc)
    assert other.agents.masses[0] == 1.5 * sc.agents.info.total_mass
    assert _mjb(build_plant(same).model) == _mjb(build_plant(sc).model) != _mjb(build_plant(other).model)


@pytest.mark.parametrize("overrides, message", [
    ("duration=2", "overrides: expected a list of \"KEY=VALUE\" strings, got a str 'duration=2'; give a list: "
                   "overrides=['duration=2']"),
    (5, "overrides: expected a list of \"KEY=VALUE\" strings, got int"),
    ([("duration", 2)], "overrides[0]: expected a \"KEY=VALUE\" string, got tuple ('duration', 2)"),
    (["duration=2", None], "overrides[1]: expected a \"KEY=VALUE\" string, got NoneType None"),
])
def test_load_scenario_refuses_overrides_that_are_no_list_of_strings(overrides, message):
    """One str is refused (it was read character by character: `--set d: expected KEY=VALUE`),
    and so is anything but an iterable of strings; a list or a tuple of them is taken."""
    with pytest.raises(TypeError) as info:
        formation_mj.load_scenario("seed_ch6_ct", overrides=overrides)
    assert str(info.value) == message
    assert formation_mj.load_scenario("seed_ch6_ct", overrides=("duration=2",)).duration == 2.0
    assert formation_mj.load_scenario("seed_ch6_ct", overrides=None).overrides == ()


def test_load_scenario_refuses_a_dict_for_a_path():
    with pytest.raises(TypeError, match=r"^path: expected a scenario file \(a str or a Path\), got a dict; "
                                        r"formation_mj\.scenario_from_dict\(data\)"):
        formation_mj.load_scenario({"name": "x"})


@pytest.mark.parametrize("given, message", [
    ("seed_ch6_ct", "scenario: expected a Scenario, got str 'seed_ch6_ct'; load it first: "
                    "formation_mj.run(formation_mj.load_scenario('seed_ch6_ct'))"),
    (Path("scenarios/x.toml"), "scenario: expected a Scenario, got PosixPath 'scenarios/x.toml'; load it first: "
                               "formation_mj.run(formation_mj.load_scenario('scenarios/x.toml'))"),
    ({"name": "x"}, "scenario: expected a Scenario, got dict; validate it first: "
                    "formation_mj.run(formation_mj.scenario_from_dict(data))"),
    (None, "scenario: expected a Scenario, got NoneType; make one with formation_mj.load_scenario(path) or "
           "formation_mj.scenario_from_dict(data)"),
])
def test_run_and_build_plant_say_to_load_a_scenario_first(given, message):
    """`run("seed_ch6_ct")` was AttributeError: 'str' object has no attribute 'agents'."""
    for call in (formation_mj.run, formation_mj.build_plant):
        with pytest.raises(TypeError) as info:
            call(given)
        assert str(info.value) == message


def test_run_refuses_a_plant_of_another_kind_and_keeps_its_options_keyword_only():
    sc = formation_mj.load_scenario("seed_ch6_ct", overrides=["duration=0.05"])
    with pytest.raises(TypeError, match=r"^plant: expected a Plant \(formation_mj\.build_plant\(scenario\)\) or None, "
                                        r"got str$"):
        formation_mj.run(sc, plant="plant")
    with pytest.raises(TypeError, match="positional argument"):
        formation_mj.run(sc, formation_mj.build_plant(sc))
    assert formation_mj.run(sc, plant=formation_mj.build_plant(sc)).t.shape == (6,)


@pytest.mark.parametrize("progress", [False, True, 0, "yes"])
def test_run_refuses_a_progress_that_is_not_callable_before_simulating(progress):
    """`run(sc, progress=False)` was "'bool' object is not callable" deep in the step loop, after
    part of the run had been simulated."""
    sc = formation_mj.load_scenario("seed_ch6_ct", overrides=["duration=0.05"])
    with pytest.raises(TypeError) as info:
        formation_mj.run(sc, progress=progress)
    assert str(info.value) == (f"progress: expected None or a callable(step, nsteps), "
                               f"got {type(progress).__name__} {progress!r}")
    seen = []
    formation_mj.run(sc, progress=lambda step, n: seen.append((step, n)))
    assert seen and seen[-1][1] >= seen[-1][0]
