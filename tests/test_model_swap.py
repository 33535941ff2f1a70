"""Swapping the agent model: validation names every field the new model no longer fits in one
run (one ``error: SOURCE: FIELD: problem`` line each, exit code 2), not one field per round.

The fields expected are derived from what each scenario sets (:func:`dof_sized_fields`), not
listed by hand: a scenario that gains a per-DOF value must see it reported too.
"""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import pytest

import formation_mj
from formation_mj.errors import ScenarioError, ScenarioErrors
from formation_mj.model.scenario import read_toml
from conftest import ROOT, cli, seed

SCENARIOS = ROOT / "scenarios"
SEED_FILE = SCENARIOS / "seed_ch6_ct.toml"


#: The laws' gains that take one value per DOF (computed torque, sliding mode, synchronization,
#: master_slave; README, "Controllers").
GAINS = {"kp", "kv", "kd", "damping", "lambda", "gamma", "m1", "m2", "kp_L", "kp_E", "kv_L", "kv_E"}


def dof_sized_fields(data: dict) -> list[str]:
    """The dotted keys of every value ``data`` sets whose shape follows the agent's DOF count
    (README, scenario reference): the initial state, the reference, per-DOF force limits,
    disturbance and sensor arrays, and controller gains given as lists."""
    out = []
    agents = data["agents"]
    out += [f"agents.{k}" for k in ("initial_positions", "initial_velocities") if k in agents]
    if isinstance(agents.get("force_limits"), list):
        out.append("agents.force_limits")
    out += [f"average.{k}" for k in ("coefficients", "amplitude", "omega", "phase", "offset")
            if k in data.get("average", {})]
    formation = data.get("formation", {})
    out += ["formation.initial"] if "initial" in formation else []
    out += [f"formation.transitions[{i}].to" for i in range(len(formation.get("transitions", [])))]
    out += [f"controller.{k}" for k, v in data["controller"].items() if k in GAINS and isinstance(v, list)]
    for i, d in enumerate(data.get("disturbances", [])):
        out += [f"disturbances[{i}].{k}" for k in ("force", "amplitude", "omega", "phase", "sigma", "impulse")
                if k in d]
    out += [f"sensing.{k}" for k in ("position_noise", "quantization") if k in data.get("sensing", {})]
    return out


def _dm_control_pendulum() -> Path:
    """dm_control's pendulum.xml (1 hinge DOF), a published MJCF file, found without importing
    dm_control (as tests/test_applied.py finds it)."""
    spec = importlib.util.find_spec("dm_control")
    if spec is None:
        pytest.fail("dm-control is not installed: it is in the test extra (pip install -e '.[test]')")
    return Path(spec.submodule_search_locations[0]) / "suite" / "pendulum.xml"


def _swap_error(path: Path, model: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        formation_mj.load_scenario(path, overrides=[f"agents.model={model}"])
    return info.value


@pytest.mark.parametrize("scenario, model", [
    ("seed_ch6_ct", "point_mass_3d"),  # the fresh-user walkthrough: 2 -> 3 DOFs
    ("disturbance_rejection", "point_mass_3d"),  # per-DOF disturbance arrays too
    ("actuator_limits", "point_mass_3d"),  # per-DOF force limits
    ("sensing", "slider_1dof"),  # per-DOF sensor noise and resolution, 2 -> 1 DOF
    ("arms_6dof_formation", "arm_2link"),  # the bundled 6-DOF arm's scenario onto the 2-DOF arm: sinusoids
    ("seed_ch6_ct", "dm_control_pendulum"),  # a published file: dm_control's pendulum (1 DOF)
])
def test_a_swapped_model_names_every_field_it_no_longer_fits_once(scenario, model):
    path = SCENARIOS / f"{scenario}.toml"
    model = str(_dm_control_pendulum()) if model == "dm_control_pendulum" else model
    expected = dof_sized_fields(read_toml(path))
    assert len(expected) >= 5, expected  # (a swap the walkthrough took five rounds or more for)
    exc = _swap_error(path, model)
    assert isinstance(exc, ScenarioErrors)
    keys = [e.key for e in exc.errors]
    assert sorted(keys) == sorted(expected)  # every one of them, each once
    lines = str(exc).split("\n")
    assert len(lines) == len(expected)
    given = f"{path} (with --set agents.model={model}): "
    for line, key in zip(lines, keys):
        assert line.startswith(f"{given}{key}: expected "), line
    # the first line is what validation said before it collected the rest
    assert (exc.source, exc.key) == (exc.errors[0].source, exc.errors[0].key)


def test_the_walkthrough_swap_gives_the_old_first_line_then_the_rest():
    exc = _swap_error(SEED_FILE, "point_mass_3d")
    assert str(exc).split("\n")[0] == (
        f"{SEED_FILE} (with --set agents.model=point_mass_3d): agents.initial_positions: expected shape 4 x 3 "
        "(count rows x 3 DOFs of point_mass_3d.xml), got 4 x 2")
    assert [e.key for e in exc.errors] == [  # in the order checked, as the file reads
        "agents.initial_positions", "agents.initial_velocities", "average.coefficients", "formation.initial",
        "formation.transitions[0].to", "formation.transitions[1].to"]


def _seed_in_3d(**leave_2d) -> dict:
    """The seed scenario on point_mass_3d with every per-DOF value given 3 columns (rows of the
    average), except the keys of ``leave_2d`` (name -> True), left at 2."""
    d = seed(agents={"model": "point_mass_3d"})
    if not leave_2d.get("initial_positions"):
        d["agents"]["initial_positions"] = [row + [0.0] for row in d["agents"]["initial_positions"]]
    if not leave_2d.get("coefficients"):
        d["average"]["coefficients"] = d["average"]["coefficients"] + [[0.0, 0.0, 0.0]]
    if not leave_2d.get("initial"):
        d["formation"]["initial"] = [row + [0.0] for row in d["formation"]["initial"]]
    for tr in d["formation"]["transitions"]:
        tr["to"] = [row + [0.0] for row in tr["to"]]
    return d


def test_one_misfit_is_still_exactly_the_old_single_line():
    d = _seed_in_3d(initial=True)
    with pytest.raises(ScenarioError) as info:
        formation_mj.scenario_from_dict(d, source="x.toml")
    assert type(info.value) is ScenarioError  # not a ScenarioErrors of one
    assert str(info.value) == ("x.toml: formation.initial: expected shape 3 x 3 (count-1 rows q_i - q_(i+1) "
                               "x 3 DOFs), got 3 x 2")
    formation_mj.scenario_from_dict(_seed_in_3d(), source="x.toml")  # and all fitted is valid


def test_after_the_misfits_the_first_other_problem_is_the_last_line():
    """A problem that is no misfit (a negative gain) ends validation; it is said after the
    misfits found before it, not instead of them."""
    d = _seed_in_3d(initial_positions=True, coefficients=True)
    d["controller"]["kv"] = -1.0
    with pytest.raises(ScenarioErrors) as info:
        formation_mj.scenario_from_dict(d, source="x.toml")
    assert [e.key for e in info.value.errors] == ["agents.initial_positions", "average.coefficients",
                                                  "controller.kv"]
    assert str(info.value).split("\n")[-1] == "x.toml: controller.kv: -1 must be positive for the law to be stable"


def test_an_unusable_model_file_is_still_one_immediate_error(tmp_path):
    """Without a readable model there is no DOF count to check the other fields against."""
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    d = seed(agents={"model": str(bad)})
    with pytest.raises(ScenarioError) as info:
        formation_mj.scenario_from_dict(d, source="x.toml")
    assert type(info.value) is ScenarioError and info.value.key == "agents.model"
    assert "\n" not in str(info.value)


RANGED_3D = """<mujoco model="ranged_3d">
  <worldbody>
    <body name="body">
      <joint name="x" type="slide" axis="1 0 0" limited="true" range="1 5"/>
      <joint name="y" type="slide" axis="0 1 0" limited="true" range="1 5"/>
      <joint name="z" type="slide" axis="0 0 1" limited="true" range="1 5"/>
      <geom type="sphere" size="0.1" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="x"/><motor joint="y"/><motor joint="z"/></actuator>
</mujoco>
"""


def test_no_line_comes_from_the_stand_in_of_a_misfit(tmp_path):
    """Validation goes on past a misfit with a stand-in of the wanted shape (zeros): an agent
    whose joints all range over [1, 5] would put such a stand-in outside them. The range check
    of a misfit initial_positions is skipped: only the misfits are said."""
    (tmp_path / "ranged_3d.xml").write_text(RANGED_3D)
    d = seed(agents={"model": "ranged_3d.xml"})
    with pytest.raises(ScenarioErrors) as info:
        formation_mj.scenario_from_dict(d, source="x.toml", base_dir=tmp_path)
    assert sorted(e.key for e in info.value.errors) == sorted(dof_sized_fields(d))
    assert "outside the range" not in str(info.value)


def test_a_compare_variant_that_swaps_the_model_names_each_field_under_the_variant():
    d = seed(compare={"big": {"set": ["agents.model=point_mass_3d"]}})
    with pytest.raises(ScenarioErrors) as info:
        formation_mj.scenario_from_dict(copy.deepcopy(d), source="x.toml")
    errors = info.value.errors
    assert all(e.key == "compare.big" for e in errors)
    fields = [e.problem.split(":")[0] for e in errors]
    assert sorted(fields) == sorted(dof_sized_fields(d))


@pytest.mark.parametrize("command", ["validate", "run"])
def test_the_cli_prints_every_misfit_on_its_own_line_exits_2_and_writes_nothing(tmp_path, command):
    out = tmp_path / "out"
    extra = ["--out", out, "--quiet"] if command == "run" else []
    p = cli(command, SEED_FILE, "--set", "agents.model=point_mass_3d", *extra)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and p.stdout == ""
    lines = p.stderr.splitlines()
    expected = dof_sized_fields(read_toml(SEED_FILE))
    assert len(lines) == len(expected), p.stderr
    prefix = f"error: {SEED_FILE} (with --set agents.model=point_mass_3d): "
    assert [line.removeprefix(prefix).split(":")[0] for line in lines] == expected, p.stderr
    assert all(line.startswith(prefix) for line in lines), p.stderr
    assert not out.exists()


@pytest.mark.parametrize("scenario, gains", [
    ("seed_ch6_ct", {"kp": [10.0, 10.0]}),  # computed torque's per-DOF gains (Checker.gain)
    ("seed_ch6_smc_sat", {"lambda": [2.0, 2.0], "gamma": [[200.0, 200.0]] * 4}),  # (m,) and (n, m)
    ("arms_sync", {"kp": [25.0, 25.0], "kd": [[10.0, 10.0]] * 3}),  # synchronization's per-agent gains
])
def test_gains_given_per_dof_are_named_with_the_rest(scenario, gains):
    path = SCENARIOS / f"{scenario}.toml"
    data = read_toml(path)
    data.pop("compare", None)
    data["controller"].update(gains)
    data["agents"]["model"] = "point_mass_3d"
    with pytest.raises(ScenarioErrors) as info:
        formation_mj.scenario_from_dict(data, source="x.toml", base_dir=path.parent)
    keys = [e.key for e in info.value.errors]
    assert sorted(keys) == sorted(dof_sized_fields(data))
    assert {f"controller.{k}" for k in gains} <= set(keys)


def _spec(tmp_path: Path, sets, axis: str) -> Path:
    path = tmp_path / "swap_sweep.toml"
    path.write_text(f'name = "swp"\nbase = "seed_ch6_smc_sat"\nsamples = 1\nset = {sets!r}\n'.replace("'", '"')
                    + f"[[axes]]\n{axis}\n")
    return path


def test_a_sweep_of_a_swapped_base_names_every_field(tmp_path):
    """A sweep spec whose base (with the spec's set list) swaps the agent model: validate names
    every misfitting field of the base, one line each, as `validate SCENARIO` does."""
    data = read_toml(SCENARIOS / "seed_ch6_smc_sat.toml")
    spec = _spec(tmp_path, ["duration=1", "agents.model=point_mass_3d"], 'key = "controller.gamma"\nvalues = [150.0]')
    proc = cli("validate", spec)
    rc, err = proc.returncode, proc.stderr
    lines = err.strip().splitlines()
    assert rc == 2 and "Traceback" not in err and len(lines) > 1, err
    assert all(ln.startswith(f"error: {spec}: base: seed_ch6_smc_sat: ") for ln in lines), lines
    named = [ln.split(": ")[4] for ln in lines]
    assert sorted(named) == sorted(set(dof_sized_fields(data)) - {"controller.gamma"}), named
    assert not (tmp_path / "o").exists()


def test_a_sweep_axis_that_swaps_the_model_names_every_field_of_the_run(tmp_path):
    """The base is valid and an axis swaps the model: the first run's problems, every one, each
    line naming the run."""
    data = read_toml(SCENARIOS / "seed_ch6_smc_sat.toml")
    spec = _spec(tmp_path, ["duration=1"], 'key = "agents.model"\nvalues = ["point_mass_3d"]')
    proc = cli("sweep", spec, "--out", tmp_path / "o")
    rc, err = proc.returncode, proc.stderr
    lines = err.strip().splitlines()
    assert rc == 2 and "Traceback" not in err and len(lines) == len(dof_sized_fields(data)), err
    assert all(ln.startswith(f"error: {spec}: run 0 (agents.model=") for ln in lines), lines
    assert not (tmp_path / "o").exists()
