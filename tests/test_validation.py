"""Scenario validation: one test per rule (exit status 2 and a one-line message naming the file,
the key path and the problem), plus a property-based test over mutated scenarios."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import formation_mj
from formation_mj.commands.cli import main
from formation_mj.errors import ScenarioError
from formation_mj.commands.sweep import toml_value
from conftest import ROOT, SEED, cli, seed

SEED_FILE = ROOT / "scenarios" / "seed_ch6_ct.toml"


def _toml(value) -> str:
    """One TOML value (the sweep's writer; arrays of tables are written by dumps)."""
    if isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
        raise TypeError("arrays of tables are written by dumps")
    return toml_value(value)


def dumps(d: dict) -> str:
    """A small TOML writer for the scenario shape (tables, arrays of tables, inline values)."""
    lines = []
    for k, v in d.items():
        if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
            lines.append(f"{k} = {_toml(v)}")
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            for kk, vv in v.items():
                if isinstance(vv, list) and vv and all(isinstance(x, dict) for x in vv):
                    continue
                lines.append(f"{kk} = {_toml(vv)}")
            for kk, vv in v.items():
                if isinstance(vv, list) and vv and all(isinstance(x, dict) for x in vv):
                    for item in vv:
                        lines.append(f"[[{k}.{kk}]]")
                        lines.extend(f"{a} = {_toml(b)}" for a, b in item.items())
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for item in v:
                lines.append(f"[[{k}]]")
                lines.extend(f"{a} = {_toml(b)}" for a, b in item.items())
    return "\n".join(lines) + "\n"


def _write(tmp_path, d, name="x.toml"):
    p = tmp_path / name
    p.write_text(dumps(d))
    return p


def _validate(capsys, path, *extra):
    code = main(["validate", str(path), *extra])
    err = capsys.readouterr().err
    return code, err


def _expect(capsys, path, key, fragment, *extra):
    code, err = _validate(capsys, path, *extra)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"error: {path}: {key}" if key else f"error: {path}: "), lines[0]
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in err


def test_the_bundled_scenarios_are_valid(capsys):
    files = sorted((ROOT / "scenarios").glob("*.toml"))
    assert len(files) >= 5
    assert main(["validate", *map(str, files)]) == 0


def test_dumps_round_trips_the_seed(tmp_path):
    assert formation_mj.load_scenario(_write(tmp_path, seed())).n == 4


def test_toml_syntax_error_has_line_and_column(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\nduration = 5\n[sim\ntimestep = 0.01\n')
    _expect(capsys, p, "", "TOML syntax error")
    code, err = _validate(capsys, p)
    assert "line 3" in err and "column" in err


@pytest.mark.parametrize("where,key,hint", [
    ((), "durration", "duration"),
    (("sim",), "timestepp", "timestep"),
    (("agents",), "initial_position", "initial_positions"),
    (("controller",), "kpp", "kp"),
])
def test_unknown_keys_suggest_the_close_one(tmp_path, capsys, where, key, hint):
    d = seed()
    target = d
    for w in where:
        target = target[w]
    target[key] = 1.0
    path = ".".join((*where, key))
    _expect(capsys, _write(tmp_path, d), path, f"did you mean '{hint}'?")


def test_unknown_key_in_a_transition(tmp_path, capsys):
    d = seed()
    d["formation"]["transitions"][1]["stop"] = 40.0
    _expect(capsys, _write(tmp_path, d), "formation.transitions[1].stop", "unknown key")


@pytest.mark.parametrize("section,key,value,fragment", [
    (None, "duration", "fifty", "expected a number, got 'fifty' (a string)"),
    ("sim", "integrator", 4, "expected a string, got an integer"),
    ("agents", "count", 4.5, "expected an integer, got 4.5"),  # (the value, not only its kind)
    ("agents", "count", 4.0, "expected an integer, got 4.0 (write 4, without the decimal point)"),
    ("agents", "count", "4", "expected an integer, got '4' (a string)"),
    ("agents", "initial_positions", [[0, 0], [1, "a"], [2, 2], [3, 3]], "([1][1] is a string)"),  # (which element)
    ("agents", "initial_positions", [[0, 0], "a", [2, 2], [3, 3]], "([1] is a string)"),
    ("agents", "masses", "heavy", "expected a list of numbers"),
    ("controller", "kp", [True, 1], "expected a number"),
    ("sim", "contacts", "yes", "expected true or false"),
    ("sim", "integrator", "RK5", "is not one of Euler, RK4, implicit, implicitfast; did you mean 'RK4'?"),
])
def test_wrong_types(tmp_path, capsys, section, key, value, fragment):
    d = seed()
    (d[section] if section else d)[key] = value
    _expect(capsys, _write(tmp_path, d), f"{section}.{key}" if section else key, fragment)


@pytest.mark.parametrize("section,key,value,fragment", [
    ("agents", "initial_positions", [[0, 0], [1, 1], [2, 2]], "expected shape 4 x 2"),
    ("agents", "initial_positions", [[0, 0, 0]] * 4, "expected shape 4 x 2"),
    ("agents", "masses", [1, 2, 3], "expected shape 4"),
    ("formation", "initial", [[0, 10], [0, 10]], "expected shape 3 x 2"),
    ("average", "coefficients", [[0, 0, 0.05]], "expected shape 2 x any"),
])
def test_shapes(tmp_path, capsys, section, key, value, fragment):
    d = seed()
    d[section][key] = value
    _expect(capsys, _write(tmp_path, d), f"{section}.{key}", fragment)


def test_transition_target_shape(tmp_path, capsys):
    d = seed()
    d["formation"]["transitions"][0]["to"] = [[0, 10]]
    _expect(capsys, _write(tmp_path, d), "formation.transitions[0].to", "expected shape 3 x 2")


@pytest.mark.parametrize("section,key,value,fragment", [
    ("agents", "masses", [42, 0, 32, 12], "must be positive"),
    ("agents", "masses", [42, -1, 32, 12], "must be positive"),
    ("sim", "timestep", 0.0, "must be positive"),
    (None, "duration", -5.0, "must be positive"),
    (None, "duration", float("inf"), "not finite"),
    ("agents", "initial_positions", [[0, float("nan")], [1, 1], [2, 2], [3, 3]], "must be finite"),
    ("sim", "gravity", [0, 0, float("-inf")], "must be finite"),
])
def test_positive_and_finite(tmp_path, capsys, section, key, value, fragment):
    d = seed()
    (d[section] if section else d)[key] = value
    _expect(capsys, _write(tmp_path, d), f"{section}.{key}" if section else key, fragment)


@pytest.mark.parametrize("controller,key,fragment", [
    ({"kind": "computed_torque", "kp": -1.0, "kv": 5.0}, "controller.kp", "must be positive for the law to be stable"),
    ({"kind": "computed_torque", "kp": 10.0, "kv": 0.0}, "controller.kv", "must be positive"),
    ({"kind": "computed_torque", "kp": 1e6, "kv": 10.0}, "controller.kp", "unstable error dynamics with RK4"),
    ({"kind": "sliding_mode", "lambda": 0.0, "gamma": 1.0}, "controller.lambda", "must be positive"),
    ({"kind": "sliding_mode", "lambda": 1.0, "gamma": 1.0, "m1": -3.0}, "controller.m1", "must not be negative"),
    ({"kind": "sliding_mode", "lambda": 1.0, "gamma": 1.0, "boundary_layer": 0.0}, "controller.boundary_layer",
     "must be positive"),
    ({"kind": "computed_torque", "kv": 5.0}, "controller.kp", "missing"),
    ({"kind": "pid", "kp": 1.0}, "controller.kind", "is not one of"),
])
def test_gains_must_be_in_the_stable_range(tmp_path, capsys, controller, key, fragment):
    _expect(capsys, _write(tmp_path, seed(controller=dict(controller, _replace=True))), key, fragment)


def test_sampled_gains_are_checked_against_the_sampler(tmp_path, capsys):
    d = seed(sim={"control": "sampled", "control_period": 0.5})
    _expect(capsys, _write(tmp_path, d), "controller.kp", "sampled every 0.5 s")


def test_transitions_must_be_ordered_and_not_overlap(tmp_path, capsys):
    d = seed()
    d["formation"]["transitions"][1]["start"] = 20.0
    _expect(capsys, _write(tmp_path, d), "formation.transitions[1].start",
            "20 is before the end of transitions[0] (21): the transitions must be in time order")
    d = seed()
    d["formation"]["transitions"][0]["end"] = 9.0
    _expect(capsys, _write(tmp_path, d), "formation.transitions[0].end", "must be after start (10)")


@pytest.mark.parametrize("setting, fragment", [
    # a number's error quotes what was given, as the integer check does ("got 4.5")
    ("duration='fifty'", "duration: expected a number, got 'fifty' (a string)"),
    ("duration=true", "duration: expected a number, got true (a boolean)"),
    ("duration=[1, 2]", "duration: expected a number, got [1, 2] (a list)"),
    ("duration=1979-05-27", "duration: expected a number, got 1979-05-27 (a date)"),
    ("duration={a = 1}", "duration: expected a number, got a table"),
    # out of range: the value in full, not rounded to the limit it broke (-1.0000001 is not -1)
    ("duration=-1.0000001", "duration: -1.0000001 must be positive"),
    ("sim.fluid_density=-0.1234567", "sim.fluid_density: -0.1234567 must not be negative"),
    ("duration=-5.0", "duration: -5 must be positive"),  # (a whole float as a whole number)
    ("duration=nan", "duration: nan is not finite"),
])
def test_a_bad_number_quotes_the_value_given(capsys, setting, fragment):
    _expect(capsys, SEED_FILE, f"--set {setting}: {fragment}", "", "--set", setting)


def test_estimate_masses_beyond_the_float_range_are_refused(tmp_path, capsys):
    """Four masses of 1e308 sum to inf (M_s of (3.3)): refused up front, naming the field, and no
    numpy RuntimeWarning (an overflow in average_position) reaches the user; nothing is written."""
    smc = str(ROOT / "scenarios" / "seed_ch6_smc_sat.toml")
    setting = "estimate.masses=[1e308, 1e308, 1e308, 1e308]"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _expect(capsys, smc, f"--set {setting}: estimate.masses", "the masses sum beyond the largest float",
                "--set", setting)
        assert main(["run", smc, "--set", setting, "--out", str(tmp_path / "out")]) == 2
    assert "estimate.masses: the masses sum beyond" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
    # large but summable masses are the user's to try (the run diverges and says so)
    sc = formation_mj.load_scenario(smc, overrides=["estimate.masses=[4e307, 4e307, 4e307, 4e307]"])
    assert np.all(sc.estimate.masses == 4e307)


def test_agent_masses_beyond_the_float_range_are_refused(capsys):
    """The plant's masses too: their M_s is the same sum (the run warned of the same overflow)."""
    setting = "agents.masses=[1e308, 1e308, 1e308, 1e308]"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _expect(capsys, SEED_FILE, f"--set {setting}: agents.masses", "the masses sum beyond the largest float",
                "--set", setting)


def _third(**kw) -> dict:
    """The seed scenario with a third transition (after its two): 50 -> 60 s, back to the line."""
    return {"start": 50.0, "end": 60.0, "to": [[0, 10], [0, 10], [0, 10]]} | kw


@pytest.mark.parametrize("transitions, key, fragment", [
    # each problem is named with its transition's index (here the third, [2])
    ([_third(start=None)], "formation.transitions[2].start", "missing"),
    ([_third(end=None)], "formation.transitions[2].end", "missing"),
    ([_third(to=None)], "formation.transitions[2].to", "missing"),
    ([_third(start="50")], "formation.transitions[2].start", "expected a number, got '50' (a string)"),
    ([_third(end=True)], "formation.transitions[2].end", "expected a number, got true (a boolean)"),
    ([_third(start=40.0)], "formation.transitions[2].start",
     "40 is before the end of transitions[1] (45): the transitions must be in time order"),
    ([_third(end=50.0)], "formation.transitions[2].end", "50 must be after start (50)"),
    ([_third(to=[[0, 10], [0, 10]])], "formation.transitions[2].to", "expected shape 3 x 2 (count-1 rows x 2 DOFs), got 2 x 2"),
    ([_third(to=[0, 10, 0])], "formation.transitions[2].to", "got 3"),
    ([_third(to=[[0, 10], [0], [0, 10]])], "formation.transitions[2].to", "rows have unequal lengths (2, 1, 2)"),
    ([_third(to=[[0, 10], [True, 1], [0, 10]])], "formation.transitions[2].to", "([1][0] is a boolean)"),
    ([_third(to=[[0, 10], [0, 10], [0, "x"]])], "formation.transitions[2].to", "([2][1] is a string)"),
    ([_third(time=55.0)], "formation.transitions[2].time", "unknown key; known keys: end, start, to"),
    ([5], "formation.transitions[2]", "expected a table (start, end, to), got 5"),
])
def test_a_bad_transition_is_named_by_its_index(tmp_path, capsys, transitions, key, fragment):
    d = seed()
    d["duration"] = 70.0
    d["formation"]["transitions"] += [{k: v for k, v in t.items() if v is not None} if isinstance(t, dict) else t
                                      for t in transitions]
    _expect(capsys, _write(tmp_path, d), key, fragment)


CT_FILE = ROOT / "scenarios" / "seed_ch6_ct.toml"


def test_a_transition_s_non_finite_entry_is_located(tmp_path, capsys):
    """(TOML has nan: the entry is named by its row and column, as the other checks name theirs.)"""
    p = tmp_path / "x.toml"
    p.write_text(CT_FILE.read_text().replace("to = [[0, 10], [-20, -10], [0, 10]]", "to = [[0, 10], [-20, nan], [0, 10]]"))
    _expect(capsys, p, "formation.transitions[1].to", "all values must be finite, got nan at [1][1]")


def test_a_single_bracket_transitions_table_says_so(tmp_path, capsys):
    p = tmp_path / "x.toml"
    text = CT_FILE.read_text()
    head = text.index("[[formation.transitions]]")
    tail = text.index("[controller]")
    p.write_text(text[:head] + "[formation.transitions]\nstart = 10.0\nend = 21.0\n"
                 "to = [[0, 10], [-10, -10], [0, 10]]\n\n" + text[tail:])
    _expect(capsys, p, "formation.transitions", "got one table ([formation.transitions] has single brackets)")


def test_control_period_must_be_a_multiple_of_the_timestep(tmp_path, capsys):
    d = seed(sim={"control": "sampled", "control_period": 0.015})
    _expect(capsys, _write(tmp_path, d), "sim.control_period", "not a whole multiple of sim.timestep (0.01)")


def test_model_file_problems(tmp_path, capsys):
    d = seed(agents={"model": "no_such_agent.xml"})
    _expect(capsys, _write(tmp_path, d), "agents.model", "file not found (bare names are looked up in assets/: ")
    _expect(capsys, _write(tmp_path, seed(agents={"model": "point_mas"})), "agents.model",
            "file not found; did you mean 'point_mass'? (bare names are looked up in assets/: arm_2link, ")
    _expect(capsys, _write(tmp_path, seed(estimate={"model": "pointmass"})), "estimate.model",
            "did you mean 'point_mass'?")
    (tmp_path / "text.xml").write_text("just text")
    _expect(capsys, _write(tmp_path, seed(agents={"model": "text.xml"})), "agents.model", "not an MJCF file")
    (tmp_path / "binary.xml").write_bytes(b"\xff\xfe\x00<mujoco>")
    _expect(capsys, _write(tmp_path, seed(agents={"model": "binary.xml"})), "agents.model", "unreadable")
    (tmp_path / "under.xml").write_text(
        '<mujoco><worldbody><body><joint name="x" type="slide" axis="1 0 0"/>'
        '<joint name="y" type="slide" axis="0 1 0"/><geom size=".1" mass="1"/></body></worldbody>'
        '<actuator><motor joint="x"/></actuator></mujoco>')
    _expect(capsys, _write(tmp_path, seed(agents={"model": "under.xml"})), "agents.model",
            "not fully actuated: 2 DOFs but 1 actuator (need one per DOF; no actuator on joint 'y'; or lock it: agents.lock_joints = [\"y\"])")


@pytest.mark.skipif(os.geteuid() == 0, reason="root can read a chmod 000 file")
def test_unreadable_model_file(tmp_path, capsys):  # pragma: no cover - CI runs as root
    p = tmp_path / "locked.xml"
    p.write_text("<mujoco/>")
    p.chmod(0)
    _expect(capsys, _write(tmp_path, seed(agents={"model": "locked.xml"})), "agents.model", "unreadable")


@pytest.mark.parametrize("name", ["../evil", "a/b", "/abs", "x y", ""])  # ("..": test_hardening, a leading '.')
def test_name_cannot_escape_the_output_directory(tmp_path, capsys, name):
    _expect(capsys, _write(tmp_path, seed(name=name)), "name", "file stem, not a path")


def test_estimate_model_must_match_the_agent(tmp_path, capsys):
    d = seed(estimate={"model": "planar_body"})
    _expect(capsys, _write(tmp_path, d), "estimate.model", "do not match")


def test_overrides_are_validated_too(tmp_path, capsys):
    # an error a --set caused names it: the key is on the command line, not in the file
    _expect(capsys, SEED_FILE, "--set controller.kp=-7: controller.kp", "must be positive", "--set", "controller.kp=-7")
    _expect(capsys, SEED_FILE, "--set duration=0: duration", "must be positive", "--set", "duration=0")
    _expect(capsys, SEED_FILE, "--set controler.kp=3: controler", "unknown key; did you mean 'controller'?",
            "--set", "controler.kp=3")  # (a table the override made)
    _expect(capsys, SEED_FILE, "--set agents.masses[1]=-3: agents.masses", "must be positive",
            "--set", "agents.masses[1]=-3")  # (an element of the list in error)
    _expect(capsys, SEED_FILE, "--set controller.kp=abc: controller.kp", "'abc'", "--set", "controller.kp=3",
            "--set", "controller.kp=abc")  # (the last override of the key)
    # an error in the file itself is the file's, whatever the overrides: its table exists there
    bad = tmp_path / "bad.toml"
    bad.write_text(SEED_FILE.read_text().replace('kind = "computed_torque"', 'kind = "computed_torque"\nkpp = 1', 1))
    # (the overrides given are named, as they could be the cause: test below)
    assert main(["validate", str(bad), "--set", "controller.kp=3"]) == 2
    assert capsys.readouterr().err == f"error: {bad} (with --set controller.kp=3): controller.kpp: unknown key; " \
                                      "did you mean 'kp'?\n"
    _expect(capsys, SEED_FILE, "--set controller.kp", "not a TOML value", "--set", "controller.kp=[1,")
    _expect(capsys, SEED_FILE, "--set nokey", "expected KEY=VALUE", "--set", "nokey")
    assert main(["validate", str(SEED_FILE), "--set", "agents.initial_positions=[[1,1],[-3,0],[-2,4],[0,2]]",
                 "--set", "controller.kp=7", "--set", "duration=15"]) == 0


def test_an_error_an_override_caused_elsewhere_names_the_overrides(tmp_path, capsys):
    """An override can break a key it did not set (count = 7 makes the file's four masses the
    wrong shape; a 3-DOF agent makes its 2-column positions wrong): each line names the overrides
    given, before the key in error, so the user sees what the file alone would not explain (one
    line per field the override broke: tests/test_model_swap.py; the first is checked here)."""
    d = seed(agents={"masses": [1.0, 1.0, 1.0, 1.0]})
    path = _write(tmp_path, d)
    for sets, key, problem in [
            (["agents.count=7"], "agents.masses", "expected shape 7 (one per agent), got 4"),
            (["agents.model=planar_body_offset"], "agents.initial_positions", "expected shape 4 x 3"),
            (["controller.kp=7", "agents.count=5"], "agents.masses", "expected shape 5 (one per agent), got 4")]:
        code, err = _validate(capsys, path, *[a for s_ in sets for a in ("--set", s_)])
        given = " ".join(f"--set {s_}" for s_ in sets)
        lines = err.splitlines()
        assert code == 2 and len(lines) > 1 and "Traceback" not in err, err
        assert all(line.startswith(f"error: {path} (with {given}): ") for line in lines), err
        assert lines[0].startswith(f"error: {path} (with {given}): {key}: {problem}"), err
        with pytest.raises(ScenarioError) as info:  # the API says the same
            formation_mj.load_scenario(path, overrides=sets)
        assert str(info.value) == "\n".join(line.removeprefix("error: ") for line in lines)
    # without overrides the same file is valid (notes only: its transitions outlast the 20 s run);
    # an error without overrides has no "(with ...)"
    code, err = _validate(capsys, path)
    assert code == 0 and all(line.startswith("note: formation.transitions[") for line in err.splitlines()), err
    d["agents"]["count"] = 5
    d["agents"]["initial_positions"] += [[5.0, 5.0]]
    d["formation"] = {"initial": [[0, 10]] * 4}
    _expect(capsys, _write(tmp_path, d, "five.toml"), "agents.masses", "expected shape 5")


@pytest.mark.parametrize("file, sets, key, fragment", [
    ((50.05, 0.3), [], "duration", "50.05 s is not a whole number of sim.timestep = 0.3 s steps (166.83); use a "
                                   "multiple, e.g. 49.8 or 50.1"),
    ((50.05, 0.01), ["sim.timestep=0.02"], "--set sim.timestep=0.02: sim.timestep",
     "0.02 s does not divide duration = 50.05 s into whole steps (2502.5); use a timestep that divides it "
     "(e.g. 0.014 or 0.022) or a duration of 50.04 or 50.06"),  # (50.05 = 0.014 x 3575 = 0.022 x 2275)
    ((50.1, 0.3), ["duration=50.05"], "--set duration=50.05: duration", "whole number of sim.timestep = 0.3 s steps"),
    ((50.0, 0.01), ["duration=0.95", "sim.timestep=0.02"], "--set duration=0.95: duration",
     "0.95 s is not a whole number of sim.timestep = 0.02 s steps (47.5)"),
])
def test_the_duration_must_be_a_whole_number_of_timesteps(tmp_path, capsys, file, sets, key, fragment):
    """A fraction of a step would be rounded: 50 s at 0.3 s steps ran 167 steps, to t = 50.1. The
    error names duration, or sim.timestep when an override set it (and not duration)."""
    d = seed(duration=file[0], sim={"timestep": file[1]})
    _expect(capsys, _write(tmp_path, d), key, fragment, *[a for s_ in sets for a in ("--set", s_)])


@pytest.mark.parametrize("duration, timestep", [(0.3, 0.1), (0.7, 0.001), (2.3, 0.01), (3.3, 0.05),
                                                (2.0, 1 / 3), (49.8, 0.3), (2e5, 0.01), (0.1 * 3, 0.1)])
def test_durations_a_division_rounds_near_a_whole_number_pass(duration, timestep):
    """0.3 / 0.1 is 2.9999999999999996, 0.7 / 0.001 699.9999999999999 and 0.1 * 3 / 0.1
    3.0000000000000004 in floating point:
    the check allows 1e-9 relative (a few ulps is 1e-16), so whole step counts pass."""
    sc = formation_mj.scenario_from_dict(seed(duration=duration, sim={"timestep": timestep}),
                                         base_dir=ROOT / "scenarios")
    assert sc.duration == duration


def test_load_scenario_takes_bundled_names_as_the_cli_does(tmp_path, monkeypatch):
    """``load_scenario("seed_ch6_ct")`` from any folder loads the bundled file (as ``formation-mj
    run seed_ch6_ct`` does); a missing name's hint never suggests the name given."""
    monkeypatch.chdir(tmp_path)
    for name in ("seed_ch6_ct", "seed_ch6_ct.toml"):
        sc = formation_mj.load_scenario(name)
        assert sc.name == "seed_ch6_ct" and sc.source == SEED_FILE, sc.source
    assert formation_mj.load_scenario("seed_ch6_ct", overrides=["duration=2"]).duration == 2.0
    (tmp_path / "seed_ch6_ct.toml").write_text(SEED_FILE.read_text().replace("duration = 50.0", "duration = 7.0"))
    assert formation_mj.load_scenario("seed_ch6_ct").duration == 7.0  # (a file in the current folder first)
    with pytest.raises(ScenarioError) as info:
        formation_mj.load_scenario("seed_ch6_cx")
    assert str(info.value) == ("seed_ch6_cx: file not found (nor a bundled scenario; did you mean 'seed_ch6_ct'? "
                               "see formation-mj list)")
    with pytest.raises(ScenarioError) as info:
        formation_mj.load_scenario("nothing_like_any")
    assert str(info.value) == "nothing_like_any: file not found (nor a bundled scenario: see formation-mj list)"
    from formation_mj.model.bundled import bundled_hint, bundled_names

    for name in bundled_names():  # (the hint of a name never suggests that name; it says a str names it)
        hint = bundled_hint(tmp_path.joinpath(name).relative_to(tmp_path))
        assert f"did you mean '{name}'" not in hint and f"formation_mj.load_scenario('{name}')" in hint, hint


def test_load_scenario_accepts_the_same_overrides():
    sc = formation_mj.load_scenario(SEED_FILE, overrides=["controller.kp=7", "duration=15",
                                                         "formation.transitions[0].end=20.5"])
    assert sc.duration == 15.0
    assert float(sc.controller_params.kp[0, 0]) == 7.0
    assert sc.reference.formation.transitions[0].end == 20.5
    with pytest.raises(ScenarioError, match="duration: 0 must be positive"):
        formation_mj.load_scenario(SEED_FILE, overrides=["duration=0"])


def test_cli_argument_errors_are_one_line(tmp_path):
    for args in (["run"], ["frobnicate"], ["view", "--port", "x", "r.rrd"]):
        p = subprocess.run([sys.executable, "-m", "formation_mj", *args], capture_output=True, text=True)
        assert p.returncode == 2
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert p.stderr.startswith("error:")


def test_invalid_run_exits_2_with_no_traceback_and_no_output(tmp_path):
    d = seed()
    d["formation"]["transitions"][1]["start"] = 20.0
    path = _write(tmp_path, d)
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "formation_mj", "run", str(path), "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert p.stderr.strip() == (f"error: {path}: formation.transitions[1].start: 20 is before the end of "
                                "transitions[0] (21): the transitions must be in time order, one after another")
    assert not out.exists()  # validation runs before any output is touched


# ------------------------------------------------------------------ property-based
def _paths(d, prefix=()):
    """Every (path) to a leaf or a table in a nested scenario dict/list."""
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.append(prefix + (k,))
            out.extend(_paths(v, prefix + (k,)))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.append(prefix + (i,))
            out.extend(_paths(v, prefix + (i,)))
    return out


PATHS = _paths(SEED)
VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.lists(st.floats(-100, 100), max_size=5),
    st.lists(st.lists(st.integers(-20, 20), max_size=4), max_size=5),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(PATHS), VALUES), min_size=1, max_size=3))
def test_mutated_scenarios_give_only_clean_validation_errors(mutations):
    d = copy.deepcopy(SEED)
    for path, value in mutations:
        target = d
        try:
            for p in path[:-1]:
                target = target[p]
            if value is None:
                del target[path[-1]]
            else:
                target[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        sc = formation_mj.scenario_from_dict(d, source="mutated.toml")
    except ScenarioError as exc:
        # one line per problem: several when values sized by the agents misfit (ScenarioErrors)
        lines = str(exc).split("\n")
        assert len(lines) == len(getattr(exc, "errors", (exc,)))
        assert all(line.startswith("mutated.toml: ") for line in lines), lines
    else:
        assert sc.n >= 2


def test_the_readme_says_which_shapes_the_sliding_mode_gains_and_the_estimate_masses_take():
    """lambda, gamma, m1, m2: a number, one per DOF (m) or count x m (one row per decomposed
    coordinate), as the README's rows say; estimate.masses: one per agent only. The code and
    the text are checked together, so that neither can change alone."""
    from conftest import SMC

    text = " ".join((ROOT / "README.md").read_text().split())
    gamma_row = text[text.index("| `gamma` | sliding mode γ"):][:400]
    m12_row = text[text.index("| `m1`, `m2` | uncertainty bounds"):][:300]
    for row in (gamma_row, m12_row):
        assert "a list of m (" in row and "per DOF" in row and "`count` × m (" in row and \
            "per decomposed coordinate" in row, row
    masses_row = text[text.index("| `masses` | believed total mass per agent"):][:250]
    assert "one per agent, not per DOF" in masses_row, masses_row
    n, m = 4, 2  # the seed scenario: 4 planar point masses
    for key in ("lambda", "gamma", "m1", "m2"):
        for value in (3.0, [3.0, 4.0], [[3.0, 4.0]] * n):
            sc = formation_mj.scenario_from_dict(seed(controller=dict(SMC, _replace=True, **{key: value})), source="x.toml")
            got = {"lambda": sc.controller_params.lam}.get(key, getattr(sc.controller_params, key, None))
            np.testing.assert_array_equal(got, np.broadcast_to(np.asarray(value, float), (n, m)))
        with pytest.raises(ScenarioError, match=rf"controller.{key}: expected a number, a list of {m} \(one per "
                                                rf"DOF\) or {n} x {m} \(one row per decomposed coordinate\)"):
            formation_mj.scenario_from_dict(seed(controller=dict(SMC, _replace=True, **{key: [[3.0, 4.0]] * (n - 1)})),
                                            source="x.toml")
    for bad in ([[37.0, 37.0]] * n, 37.0):
        with pytest.raises(ScenarioError, match=r"estimate.masses: expected shape 4 \(one per agent\)"):
            formation_mj.scenario_from_dict(seed(estimate={"masses": bad}), source="x.toml")


def test_validate_reports_each_argument_in_the_order_given(tmp_path, capsys):
    """Scenarios and sweep specs mixed: one line each, in the argument order (the specs came
    first whatever the order), a bad one's error in its place, and the spec's base path as a user
    would write it (scenarios/x.toml, not scenarios/sweeps/../x.toml)."""
    from formation_mj.commands.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "scenarios" / "seed_ch6_ct.toml").read_text().replace("duration = 50.0", "duration = -1.0"))
    args = [str(ROOT / "scenarios" / "seed_ch6_ct.toml"), str(bad),
            str(ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml"), str(ROOT / "scenarios" / "sensing.toml")]
    assert main(["validate", *args]) == 2
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert [ln.split(" ")[1] for ln in lines] == [args[0], args[2], args[3]], lines
    assert f"runs of {ROOT / 'scenarios' / 'seed_ch6_smc_sat.toml'}, each valid" in lines[1]
    assert err.count("\n") == 1 and "duration" in err, err


@pytest.mark.parametrize("field, scenario, setting", [
    ("agents.masses", "seed_ch6_ct", "[1e-300, 1, 1, 1]"),
    ("agents.masses", "seed_ch6_ct", "[1, 1, 9e-15, 1]"),  # (point_mass's inertia 0.1 kg m^2 per kg: 9e-16)
    ("estimate.masses", "planar_wrong_model", "[1e-300, 1, 1]"),
])
def test_masses_that_scale_a_body_below_mujocos_smallest_are_refused(tmp_path, field, scenario, setting):
    """`validate --set agents.masses=[1e-300,1,1,1]` said ok and `run` then failed in the build with
    "point_mass.xml: the composed model does not compile: ... larger than mjMINVAL", naming the
    asset: the masses scale each body's mass and inertia (builder._scale_masses), and MuJoCo
    refuses one below mujoco.mjMINVAL (1e-15). Refused at validation, naming the field."""
    path = ROOT / "scenarios" / f"{scenario}.toml"
    for command in (["validate", path], ["run", path, "--out", tmp_path / "o", "--quiet", "--no-plot"]):
        r = cli(*command, "--set", f"{field}={setting}")
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and f"{field}: agent " in lines[0] and "mjMINVAL" not in lines[0], r.stderr
        assert "below MuJoCo's smallest (1e-15)" in lines[0], r.stderr
    assert not (tmp_path / "o").exists()


def test_tiny_masses_that_mujoco_compiles_still_run():
    """1e-12 kg (and point_mass's boundary, 1e-14 kg: inertia 1e-15) compiles: not refused."""
    for mass in ("1e-12", "1e-14"):
        sc = formation_mj.load_scenario("seed_ch6_ct", overrides=[f"agents.masses=[{mass}, 1, 1, 1]",
                                                                  "duration=0.02"])
        assert formation_mj.run(sc).t.shape == (3,)


@pytest.mark.parametrize("section", ["agents", "estimate"])
def test_a_relative_model_found_only_from_the_current_folder_says_so(tmp_path, monkeypatch, section):
    """`--set agents.model=.venv/.../reacher.xml` from the repository's root said
    "scenarios/.venv/.../reacher.xml: file not found": a relative path is the scenario folder's.
    When it exists from the current folder, the same line says so and how to give it."""
    (tmp_path / "models").mkdir()
    agent = tmp_path / "models" / "agent.xml"
    agent.write_bytes((ROOT / "assets" / "point_mass.xml").read_bytes())
    (tmp_path / "scen").mkdir()
    monkeypatch.chdir(tmp_path)
    data = seed(**{section: {"model": "models/agent.xml"}})
    with pytest.raises(ScenarioError) as info:
        formation_mj.scenario_from_dict(data, source="x.toml", base_dir=tmp_path / "scen")
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"x.toml: {section}.model: "), text
    assert text.endswith(f"; relative paths are relative to the scenario's folder {tmp_path / 'scen'}; "
                         f"models/agent.xml exists from the current folder: give it as an absolute path ({agent})"), text
    # found from the scenario's folder: it loads; found from neither folder: no such words
    assert formation_mj.scenario_from_dict(data, source="x.toml", base_dir=tmp_path) is not None
    monkeypatch.chdir(tmp_path / "scen")
    with pytest.raises(ScenarioError) as info:
        formation_mj.scenario_from_dict(data, source="x.toml", base_dir=tmp_path / "scen")
    assert "file not found" in str(info.value) and "current folder" not in str(info.value)


def test_a_kind_changed_by_an_override_says_how_to_replace_the_table():
    """`--set controller.kind=sliding_mode --set controller.lambda=2 ...` on a computed-torque file
    said "controller.kp: unknown key; known keys: ..." (--set merges into the file's table, whose
    gains are the old law's); the same line now says how to replace the whole table, and that
    replacement validates."""
    sets = ["controller.kind=sliding_mode", "controller.lambda=2", "controller.gamma=200"]
    with pytest.raises(ScenarioError) as info:
        formation_mj.load_scenario("seed_ch6_ct", overrides=sets)
    text = str(info.value)
    assert "\n" not in text and "controller.kp: unknown key; known keys: " in text, text
    hint = "--set 'controller={kind=\"sliding_mode\", lambda=2, gamma=200}'"
    assert text.endswith(f"replace the whole table: {hint})"), text
    table = hint.split("'")[1]
    assert formation_mj.load_scenario("seed_ch6_ct", overrides=[table]).controller == "sliding_mode"
    # a misspelt key of the law the file has (no kind change): no such hint
    with pytest.raises(ScenarioError) as info:
        formation_mj.load_scenario("seed_ch6_ct", overrides=["controller.kpp=2"])
    assert "replace the whole table" not in str(info.value)


def test_a_path_named_as_a_bundled_scenario_says_a_str_names_it(tmp_path, monkeypatch):
    """`load_scenario(Path('seed_ch6_ct'))` said "file not found (nor a bundled scenario; did you
    mean 'seed_ch6_smc_sat'? ...)" of a bundled scenario. A Path stays a path (the command line
    passes load_scenario the Path its lookup found, and `run ./seed_ch6_ct` means a file here):
    the line now says so, and that the name as a str is the bundled one."""
    from pathlib import Path

    monkeypatch.chdir(tmp_path)
    for given in (Path("seed_ch6_ct"), Path("seed_ch6_ct.toml")):
        with pytest.raises(ScenarioError) as info:
            formation_mj.load_scenario(given)
        text = str(info.value)
        assert text == (f"{given}: file not found (taken as a path: './{given}' and a pathlib.Path name a file; "
                        "the bundled scenario seed_ch6_ct is named by the bare name as a str: formation-mj run "
                        "seed_ch6_ct, formation_mj.load_scenario('seed_ch6_ct'))"), text
        assert "did you mean" not in text
    assert formation_mj.load_scenario(str(Path("seed_ch6_ct"))).name == "seed_ch6_ct"
    r = cli("validate", "./seed_ch6_ct")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "formation-mj run seed_ch6_ct" in r.stderr and "did you mean" not in r.stderr, r.stderr
