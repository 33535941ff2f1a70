"""formation-mj sweep: spec validation, deterministic seeded draws, the aggregated outputs, and
bit-identical results from the process pool and a local Ray instance."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil

import numpy as np
import pytest

from conftest import ROOT, cli as _cli
from formation_mj.commands import sweep
from formation_mj.errors import ScenarioError

SPEC = ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml"
BASE = ROOT / "scenarios" / "seed_ch6_smc_sat.toml"




def _spec(tmp_path, text: str, name="s.toml"):
    p = tmp_path / name
    p.write_text(f'base = "{BASE}"\n' + text)
    return p


@pytest.fixture(scope="module")
def pooled(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    p = _cli("sweep", SPEC, "--out", out, "--workers", "2", "--keep-runs")
    return out, p


def test_the_bundled_sweep_writes_table_bands_and_plot(pooled):
    out, p = pooled
    assert p.returncode == 0, p.stderr
    stem = out / "estimate_mass_spread.sweep"
    for suffix in (".json", ".csv", ".png", ".bands.npz"):
        assert stem.with_name(stem.name + suffix).is_file(), suffix
    assert not list(out.glob(".*tmp*"))
    doc = json.loads((out / "estimate_mass_spread.sweep.json").read_text())
    assert len(doc["runs"]) == 8  # 2 gains x 4 draws
    rows = list(csv.DictReader((out / "estimate_mass_spread.sweep.csv").open()))
    assert len(rows) == 8 and "controller.gamma" in rows[0] and "steady_state_band" in rows[0]
    assert {r["controller.gamma"] for r in rows} == {"150.0", "250.0"}
    # common random numbers: draw j is the same estimate for both gains, and within +-30 %
    base = np.array([37, 24, 35, 9.0])
    by = {(r["grid_point"], r["sample"]): r for r in doc["runs"]}
    for j in range(4):
        assert by[(0, j)]["estimate.masses"] == by[(1, j)]["estimate.masses"]
        assert np.all(np.abs(np.array(by[(0, j)]["estimate.masses"]) / base - 1) <= 0.3)
    assert len({tuple(by[(0, j)]["estimate.masses"]) for j in range(4)}) == 4
    bands = np.load(out / "estimate_mass_spread.sweep.bands.npz")
    p_ = bands["g0_max_abs_e"]
    assert p_.shape == (5, len(bands["t"])) and np.all(p_[0] <= p_[2]) and np.all(p_[2] <= p_[4])
    assert [e["grid_point"] for e in doc["percentiles"]] == ["all", 0, 1]
    assert len(list((out / "estimate_mass_spread.runs").glob("*.npz"))) == 8
    # the bands of the physical error max_i,k |q_ik - q^d_ik| too: the median over each grid
    # point's runs of their recorded e_q (the kept runs), row by row
    assert "max_abs_e_q" in doc["bands"]["series"]
    for g in (0, 1):
        names = [r["name"] for r in doc["runs"] if r["grid_point"] == g]
        e_q = np.stack([np.abs(np.load(out / "estimate_mass_spread.runs" / f"{n}.npz")["e_q"]).max(axis=(1, 2))
                        for n in names])
        np.testing.assert_array_equal(bands[f"g{g}_max_abs_e_q"][2], np.percentile(e_q, 50, axis=0))
    assert "controller.gamma=250" in p.stdout
    # the summary's first line names every output written, the bands' .npz among them
    assert p.stdout.splitlines()[0] == (f"estimate_mass_spread: 8 runs -> {out / 'estimate_mass_spread.sweep.json'} "
                                        "(+ .csv, .bands.npz, .png, estimate_mass_spread.runs/)"), p.stdout


def test_same_spec_and_seed_give_the_same_table(tmp_path, pooled):
    out, _ = pooled
    spec = sweep.load_spec(SPEC)
    jobs = sweep.jobs(spec)
    assert [j.values for j in jobs] == [j.values for j in sweep.jobs(sweep.load_spec(SPEC))]
    results = [sweep.run_job(j) for j in jobs]  # in-process: the same numbers as the pool
    rows = sweep.table(jobs, results)
    doc = json.loads((out / "estimate_mass_spread.sweep.json").read_text())
    strip = lambda rs: [{k: v for k, v in r.items() if k not in sweep.TIMING_METRICS} for r in rs]  # noqa: E731
    assert strip(json.loads(json.dumps(rows, default=float))) == strip(doc["runs"])
    other = tmp_path / "other_seed.toml"
    other.write_text(SPEC.read_text().replace("seed = 2005", "seed = 7").replace('"../', f'"{SPEC.parent}/../'))
    assert [j.values for j in sweep.jobs(sweep.load_spec(other))] != [j.values for j in jobs]


def test_ray_gives_bit_identical_results(pooled, tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (pip install 'formation-mj[ray]')")
    out, _ = pooled
    p = _cli("sweep", SPEC, "--out", tmp_path, "--ray", "local", "--workers", "2", "--keep-runs", "--quiet")
    assert p.returncode == 0, p.stderr
    a = json.loads((out / "estimate_mass_spread.sweep.json").read_text())
    b = json.loads((tmp_path / "estimate_mass_spread.sweep.json").read_text())
    assert a["executor"].startswith("processes:") and b["executor"] == "ray:local"
    strip = lambda rs: [{k: v for k, v in r.items() if k not in sweep.TIMING_METRICS} for r in rs]  # noqa: E731
    assert strip(a["runs"]) == strip(b["runs"])  # every metric, exactly
    for x, y in [(out / "estimate_mass_spread.sweep.bands.npz", tmp_path / "estimate_mass_spread.sweep.bands.npz")] + [
            (f, tmp_path / "estimate_mass_spread.runs" / f.name) for f in sorted((out / "estimate_mass_spread.runs").glob("*.npz"))]:
        ax, ay = np.load(x), np.load(y)
        assert sorted(ax.files) == sorted(ay.files)
        for k in ax.files:
            assert ax[k].tobytes() == ay[k].tobytes(), (x.name, k)


def test_grid_axes_form_the_cartesian_product_and_distributions_draw(tmp_path):
    spec = sweep.load_spec(_spec(tmp_path, """
name = "g"
seed = 3
samples = 3
[[axes]]
key = "controller.gamma"
values = [100.0, 200.0]
[[axes]]
key = "controller.lambda"
values = [1.0, 2.0, 3.0]
[[axes]]
key = "agents.initial_positions"
distribution = "normal"
spread = 0.1
[[axes]]
key = "controller.m1"
distribution = "lognormal"
median = 120.0
sigma = 0.2
[[axes]]
key = "duration"
distribution = "uniform"
low = 1.0
high = 2.0
"""))
    jobs = sweep.jobs(spec)
    assert len(jobs) == 2 * 3 * 3
    assert [(j.values["controller.gamma"], j.values["controller.lambda"]) for j in jobs[::3]] == [
        (g, lam) for g in (100.0, 200.0) for lam in (1.0, 2.0, 3.0)]
    assert np.array(jobs[0].values["agents.initial_positions"]).shape == (4, 2)
    assert all(1.0 <= j.values["duration"] <= 2.0 and j.values["controller.m1"] > 0 for j in jobs)
    # a drawn duration is a whole number of the 0.01 s steps (the run simulates that many)
    assert all(j.data["duration"] == j.values["duration"] == round(j.values["duration"] * 100) / 100 for j in jobs)
    assert len({j.values["duration"] for j in jobs}) == 3  # (one draw per sample: 3 distinct)
    assert jobs[0].data["controller"]["m1"] == jobs[0].values["controller.m1"]
    assert len({j.name for j in jobs}) == len(jobs)


@pytest.mark.parametrize("text, key, problem", [
    ('[[axes]]\nkey = "controller.kp"\nvalues = [1]\n', "run 0", "controller.kp: unknown key"),
    ('samples = 2\n[[axes]]\nkey = "controller.gamma"\nvalues = [1.0]\n', "samples", "only applies"),
    ('[[axes]]\nkey = "controller.gamma"\ndistribution = "uniform"\nspread = 0.1\n', "samples", "missing"),
    ('samples = 2\n[[axes]]\nkey = "controller.gamma"\ndistribution = "gauss"\n', "axes[0].distribution",
     "not one of"),
    ('samples = 2\n[[axes]]\nkey = "controller.gamma"\ndistribution = "normal"\nlow = 1\n',
     "axes[0].distribution", "normal takes"),
    ('[[axes]]\nkey = "controller.gamma"\nvalues = [1.0]\nspread = 2\n', "axes[0].spread", "only applies"),
    ('[[axes]]\nkey = "controller.gamma"\nvalues = [-1.0]\n', "run 0", "gamma"),
    ('[[axes]]\nkey = "controller.gama"\nvalues = [1.0]\n', "run 0", "unknown key"),
    ('samples = 2\n[[axes]]\nkey = "agents.nothing"\ndistribution = "normal"\nspread = 0.1\n', "axes[0].base",
     "not set"),
    ('axes = []\n', "axes", "at least one"),
    ('sede = 1\n[[axes]]\nkey = "controller.gamma"\nvalues = [1.0]\n', "sede", "did you mean 'seed'"),
])
def test_spec_errors_are_one_line_with_file_and_key(tmp_path, text, key, problem):
    path = _spec(tmp_path, text)
    with pytest.raises(ScenarioError) as exc:
        sweep.jobs(sweep.load_spec(path))
    msg = str(exc.value)
    assert str(path) in msg and key in msg and problem in msg, msg


AXIS = '[[axes]]\nkey = "controller.gamma"\nvalues = [150.0]\n'


@pytest.mark.parametrize("text, overrides, key, problem", [
    (AXIS, ["duraton=5"], "--set duraton", "unknown key; did you mean 'duration'?"),
    ('set = ["controller.lambda=-1"]\n' + AXIS, [], "set controller.lambda", "-1 must be positive"),
    (AXIS, ["agents.count=1"], "--set agents.count", "a formation needs at least 2 agents"),
    # duration / sim.timestep: the override that broke it, the last one to set either key
    ('set = ["duration=10"]\n' + AXIS, ["sim.timestep=0.3"], "--set sim.timestep",
     "0.3 s does not divide duration = 10 s into whole steps (33.333)"),
    ('set = ["duration=10.001"]\n' + AXIS, [], "set duration", "10.001 s is not a whole number of sim.timestep"),
    (AXIS, ["agents.count=7"], "base", f"{BASE} (with --set agents.count=7): agents.masses: expected shape 7"),
])
def test_a_bad_override_is_named_as_such_not_as_a_run(tmp_path, text, overrides, key, problem):
    """A mistake in the base's overrides (the spec's ``set`` or ``--set``) is the override's,
    reported when the spec is read, not as a problem of run 0 with its drawn values."""
    with pytest.raises(ScenarioError) as exc:
        sweep.load_spec(_spec(tmp_path, text), overrides)
    msg = str(exc.value)
    assert f": {key}: {problem}" in msg and "run 0" not in msg, msg


def test_an_invalid_base_value_that_every_run_replaces_is_allowed(tmp_path):
    """gamma = -5 in the base is no run's value: the axis replaces it in every run."""
    spec = sweep.load_spec(_spec(tmp_path, AXIS), ["controller.gamma=-5"])
    assert [j.data["controller"]["gamma"] for j in sweep.jobs(spec)] == [150.0]
    # (so is a timestep that does not divide the base's duration, when an axis sets the timestep)
    axis = '[[axes]]\nkey = "sim.timestep"\nvalues = [0.01, 0.02]\n'
    spec = sweep.load_spec(_spec(tmp_path, axis, "t.toml"), ["sim.timestep=0.3"])
    assert [j.data["sim"]["timestep"] for j in sweep.jobs(spec)] == [0.01, 0.02]


def test_an_invalid_base_is_named(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text(BASE.read_text().replace("duration = 50.0", "duration = 50.0\nduraton = 1.0"))
    spec = tmp_path / "s.toml"
    spec.write_text('base = "base.toml"\n' + AXIS)
    with pytest.raises(ScenarioError) as exc:
        sweep.load_spec(spec)
    assert ": base: base.toml: duraton: unknown key" in str(exc.value), str(exc.value)


@pytest.mark.parametrize("name", ["seed_ch6_smc_sat", "seed_ch6_smc_sat.toml"])
def test_a_bare_base_name_is_the_bundled_scenario_as_for_run(tmp_path, monkeypatch, name):
    """`base = "seed_ch6_smc_sat"` in a spec anywhere finds the bundled scenario, the lookup of
    `formation-mj run NAME` with the spec's folder for the current one: a file of that name beside
    the spec comes first, and the current folder plays no part."""
    spec = tmp_path / "spec" / "s.toml"
    spec.parent.mkdir()
    spec.write_text(f'base = "{name}"\n' + AXIS)
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    (elsewhere / "seed_ch6_smc_sat.toml").write_text("not = [toml")  # (the current folder's: never read)
    monkeypatch.chdir(elsewhere)
    loaded = sweep.load_spec(spec)
    assert loaded.base_path == BASE
    assert [j.data["controller"]["gamma"] for j in sweep.jobs(loaded)] == [150.0]
    # a file of that name beside the spec is the one used (relative paths stay the spec's)
    (spec.parent / "seed_ch6_smc_sat.toml").write_text(BASE.read_text().replace("duration = 50.0",
                                                                                "duration = 20.0"))
    assert sweep.load_spec(spec).base_path == spec.parent / "seed_ch6_smc_sat.toml"
    assert sweep.load_spec(spec).base_data["duration"] == 20.0


def test_a_missing_bare_base_name_gets_the_bundled_hint(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('base = "seed_ch6_smc_sa"\n' + AXIS)
    with pytest.raises(ScenarioError) as exc:
        sweep.load_spec(spec)
    assert str(exc.value) == (f"{spec}: base: {tmp_path / 'seed_ch6_smc_sa'}: file not found (nor a bundled "
                              "scenario; did you mean 'seed_ch6_smc_sat'? see formation-mj list)")


def test_cli_invalid_spec_exits_2_before_running(tmp_path):
    path = _spec(tmp_path, '[[axes]]\nkey = "controller.gamma"\nvalues = [100.0, -1.0]\n')
    p = _cli("sweep", path, "--out", tmp_path / "o")
    assert p.returncode == 2
    line = p.stderr.strip()
    assert line.startswith("error: ") and "\n" not in line and "run 1" in line
    assert not (tmp_path / "o" / "s.sweep.json").exists()


@pytest.mark.parametrize("address", ["local", "127.0.0.1:1"])
def test_a_spec_whose_runs_are_invalid_fails_before_ray_is_touched(tmp_path, monkeypatch, capsys, address):
    """`sweep --ray` validates every run first: run 1's gamma = -1 is one line, and Ray is neither
    started nor reached (its connect function fails the test if called; ray is not imported)."""
    import sys

    from formation_mj.commands.cli import main

    def connect(*args, **kwargs):
        raise AssertionError("connect_ray was called before the runs were validated")

    monkeypatch.setattr(sweep, "connect_ray", connect)
    imported = "ray" in sys.modules
    path = _spec(tmp_path, '[[axes]]\nkey = "controller.gamma"\nvalues = [100.0, -1.0]\n')
    assert main(["sweep", str(path), "--ray", address, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "run 1 (controller.gamma=-1): controller.gamma" in err, err
    assert ("ray" in sys.modules) == imported
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("out", [None, "o/deep"])
def test_a_spec_whose_runs_are_invalid_makes_no_output_folder(tmp_path, monkeypatch, capsys, out):
    """An axis key typo is one line naming run 0 and the key, and, as for run, compare, tune and
    identify, nothing is created: not ./runs/ (the default), not --out (nor its parents)."""
    from formation_mj.commands.cli import main

    monkeypatch.chdir(tmp_path)
    path = _spec(tmp_path, 'set = ["duration=1"]\n[[axes]]\nkey = "controller.kpp"\nvalues = [1.0, 2.0]\n')
    assert main(["sweep", str(path), *(["--out", out] if out else []), "--keep-runs"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "run 0 (controller.kpp=1): controller.kpp: unknown key" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


def test_toml_values_round_trip_through_overrides():
    import tomllib

    for v in (0.1, 1e-300, -2.5e10, 3, True, "sign", [[1.0, 2], [3.25, -4e-7]], [], {"a": [1, 2]}):
        assert tomllib.loads(f"v = {sweep.toml_value(v)}")["v"] == v


def test_a_bundle_carries_the_agent_its_includes_and_meshes_and_a_worker_reads_only_them(tmp_path):
    """What a Ray job carries: the agent file and the files it names (an include, a mesh under
    the compiler's meshdir, one folder up), laid out as on the driver; the worker's copy is
    what the run reads, and the record names the driver's path."""
    pytest.importorskip("mujoco")
    agent = tmp_path / "robot" / "agent"
    (agent / "parts").mkdir(parents=True)
    (tmp_path / "robot" / "meshes").mkdir()
    (tmp_path / "robot" / "meshes" / "box.obj").write_text(
        "".join(f"v {x} {y} {z}\n" for x in (0, 1) for y in (0, 1) for z in (0, 1))
        + "f 1 3 4 2\nf 5 6 8 7\nf 1 2 6 5\nf 3 7 8 4\nf 1 5 7 3\nf 2 4 8 6\n")
    text = (ROOT / "assets" / "point_mass.xml").read_text()
    text = text.replace("<worldbody>", '<compiler meshdir="../meshes"/>\n  <asset><mesh name="m" file="box.obj"/>'
                                       "</asset>\n  <worldbody>")
    head, motors = text.split("<actuator>")
    (agent / "parts" / "motors.xml").write_text("<mujoco>\n<actuator>" + motors.replace("</mujoco>", "") + "</mujoco>\n")
    (agent / "body.xml").write_text(head + '<include file="parts/motors.xml"/>\n</mujoco>\n')
    b = sweep.bundle_of(agent / "body.xml")
    assert dict(b.files).keys() == {"agent/body.xml", "agent/parts/motors.xml", "meshes/box.obj"}
    assert b.entry == "agent/body.xml" and b.root == str(tmp_path / "robot")
    assert sweep.bundle_of(agent / "body.xml").digest == b.digest
    base = tmp_path / "base.toml"
    base.write_text(BASE.read_text().replace('model = "point_mass"', 'model = "robot/agent/body.xml"'))
    spec = sweep.load_spec(_write(tmp_path / "t.toml", 'base = "base.toml"\n' + AXIS), ["duration=1"])
    job = sweep.jobs(spec)[0]
    bundles = sweep.job_bundles(job, {})
    assert list(bundles) == ["agents"]
    local, paths = sweep.localize(job, bundles)
    shutil.rmtree(tmp_path / "robot")  # the worker reads its own copy only
    r = sweep.run_job(local, keep_payload=True, paths=paths)
    assert r["keep"]["doc"]["scenario"]["agents"]["model"] == str(tmp_path / "robot" / "agent" / "body.xml")
    assert r["metrics"]["steps"] == 100 and set(r["keep"]["arrays"]) >= {"t", "q"}


def _write(path, text):
    path.write_text(text)
    return path


def test_an_absolute_file_reference_cannot_be_carried(tmp_path):
    (tmp_path / "a.xml").write_text('<mujoco><include file="/etc/x.xml"/></mujoco>')
    with pytest.raises(ScenarioError, match="absolute path cannot be carried"):
        sweep.bundle_of(tmp_path / "a.xml")


def test_the_series_store_gives_the_same_bands_block_by_block(tmp_path):
    """Bands read back a few time columns at a time equal those of one block (percentiles are
    per column); a run that stopped early counts as missing after its end."""
    spec = sweep.load_spec(SPEC)
    job_list = sweep.jobs(spec)
    rng = np.random.default_rng(3)
    t = np.arange(50) * 0.1
    store = sweep.SeriesStore(tmp_path / "s")
    for k in range(len(job_list)):
        n = 50 if k != 2 else 31
        norms = {s: rng.random(n) for s in sweep.SERIES}
        store.add(k, {"t": t[:n], "norms": norms, "metrics": {}})
    one = store.bands(job_list, range(len(job_list)), ["controller.gamma"])
    small = store.bands(job_list, range(len(job_list)), ["controller.gamma"], block_bytes=8 * 4 * 3 * 7)
    for a, b in zip(one["groups"], small["groups"]):
        for s in sweep.SERIES:
            assert a[s].tobytes() == b[s].tobytes()
    assert one["groups"][0]["runs"] == 4
    other = sweep.SeriesStore(tmp_path / "u")
    other.add(0, {"t": t, "norms": {s: t for s in sweep.SERIES}})
    other.add(1, {"t": t * 2, "norms": {s: t for s in sweep.SERIES}})
    assert other.bands(job_list, [0, 1]) == {}  # no shared time grid: no bands


def test_the_band_figure_shows_e_and_e_q_with_units(tmp_path):
    """Bands of max |e(t)| and, beside them, of max |e_q(t)| (where the agents are against where
    they should be), then the box plot; every axis in the agents' unit (point masses: m)."""
    import matplotlib.pyplot as plt

    spec = sweep.load_spec(SPEC)
    job_list = sweep.jobs(spec)
    assert sweep.error_unit(job_list) == "m"
    arms = _spec(tmp_path, '[[axes]]\nkey = "duration"\nvalues = [1.0]\n', "arms.toml")
    arms.write_text(arms.read_text().replace(str(BASE), str(ROOT / "scenarios" / "arms_sync.toml")))
    assert sweep.error_unit(sweep.jobs(sweep.load_spec(arms))) == "rad"  # hinge arms
    t = np.arange(50) * 0.1
    store = sweep.SeriesStore(tmp_path / "s")
    for k in range(len(job_list)):
        store.add(k, {"t": t, "norms": {s: np.exp(-t) * (1 + k) for s in sweep.SERIES}, "metrics": {}})
    band = store.bands(job_list, range(len(job_list)), ["controller.gamma"])
    rows = [{"grid_point": j.grid_point, "controller.gamma": j.values["controller.gamma"],
             "steady_band_e_q": 0.1 * (1 + k)} for k, j in enumerate(job_list)]
    fig = sweep.summary_figure(spec, band, rows, ["controller.gamma"], unit="m")
    try:
        labels = [ax.get_ylabel() for ax in fig.axes]
        assert len(fig.axes) == 3, labels
        assert labels[0].startswith("max |e(t)| [m]") and labels[1].startswith("max |e_q(t)| [m]"), labels
        assert labels[2].startswith("steady_band_e_q [m]"), labels
        assert fig.axes[1].get_lines() and all(ax.get_xlabel() == "t [s]" for ax in fig.axes[:2])
    finally:
        plt.close(fig)


def test_an_override_of_an_axis_key_is_noted_as_unused(tmp_path, capsys):
    """The axes apply last: a --set (or the spec's `set`) of a swept key, or of a key inside a
    swept table, is overridden in every run, and the sweep says so in one line per key."""
    from formation_mj.commands.cli import main

    spec = _spec(tmp_path, 'name = "k"\nset = ["duration=0.2", "estimate.masses=[1, 2, 3, 4]"]\n' + AXIS +
                 '[[axes]]\nkey = "estimate"\nvalues = [{}]\n')
    out = tmp_path / "o"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--set", "controller.gamma=300",
                 "--set", "controller.lambda=2"]) == 0
    notes = [x for x in capsys.readouterr().err.splitlines() if x.startswith("note: ")]
    assert notes == [
        "note: set estimate.masses: the sweep's axis 'estimate' sets it in every run (the axes apply last): "
        "this value is not used",
        "note: --set controller.gamma: the sweep's axis 'controller.gamma' sets it in every run (the axes apply "
        "last): this value is not used"], notes
    doc = json.loads((out / "k.sweep.json").read_text())
    assert doc["runs"][0]["controller.gamma"] == 150.0  # the axis's value, as said
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_validate_of_a_spec_gives_the_same_notes(tmp_path, capsys):
    from formation_mj.commands.cli import main

    spec = _spec(tmp_path, 'name = "k"\n' + AXIS)
    assert main(["validate", str(spec), "--set", "controller.gamma=300", "--set", "duration=1"]) == 0
    out, err = capsys.readouterr()
    assert err.splitlines() == ["note: --set controller.gamma: the sweep's axis 'controller.gamma' sets it in every "
                                "run (the axes apply last): this value is not used"], err
    assert out.startswith(f"ok: {spec} (sweep spec k: 1 runs of ")


def test_the_notes_name_each_unused_key_once_and_name_and_seed_too():
    """A key set twice is one line, named as its last setting; the sweep's own name and seed for
    each run replace any override of them; a table override with one member swept is still used
    (its other members are not replaced) and so has no note."""
    notes = sweep.unused_override_notes(
        ("controller.gamma=1", "name=x", "controller={kind='computed_torque', gamma=3}"),
        ("controller.gamma=2", "seed=5", "agents.initial_positions[1]=[0, 0]", "duration=3"),
        ["controller.gamma", "agents.initial_positions"])
    assert [n.split(":")[1].strip() for n in notes] == [
        "set name", "--set controller.gamma", "--set seed", "--set agents.initial_positions[1]"], notes
    assert "axis 'agents.initial_positions'" in notes[3] and "NAME_INDEX" in notes[0] and "seed" in notes[2]
    assert all("\n" not in n and n.endswith("this value is not used") for n in notes)
    # a seed axis: the axis is the one that replaces the override
    assert sweep.unused_override_notes((), ("seed=5",), ["seed"]) == (
        "note: --set seed: the sweep's axis 'seed' sets it in every run (the axes apply last): this value is "
        "not used",)


def test_a_job_that_raises_is_a_failed_row_in_the_process_pool_too(tmp_path):
    jobs = sweep.jobs(sweep.load_spec(_spec(tmp_path, AXIS.replace("[150.0]", "[150.0, 250.0]")), ["duration=1"]))
    jobs[1] = dataclasses.replace(jobs[1], data=dict(jobs[1].data, duration="long"))
    results, interrupted = sweep.run_pool(jobs, 2)
    assert not interrupted and "error" not in results[0] and "duration" in results[1]["error"]
    rows = sweep.table(jobs, results)
    assert rows[1]["error"] == results[1]["error"] and "steady_state_band" not in rows[1]
    assert sweep.metric_percentiles(rows, ["controller.gamma"])[0]["failed"] == 1


def test_a_plant_reused_by_later_runs_gives_the_fresh_plants_arrays_bit_for_bit():
    """Each worker builds a distinct model once (sweep._plant): a run on a plant that earlier
    runs used gives the same arrays as on a freshly built one."""
    job_list = sweep.jobs(sweep.load_spec(SPEC, ["duration=2"]))
    a, b = job_list[0], job_list[1]  # one grid point: the same plant, other estimates
    sweep._PLANTS.clear()
    fresh = sweep.run_job(b, keep_payload=True)["keep"]["arrays"]
    sweep._PLANTS.clear()
    sweep.run_job(a)
    assert len(sweep._PLANTS) == 1
    again = sweep.run_job(b, keep_payload=True)["keep"]["arrays"]
    assert len(sweep._PLANTS) == 1  # reused, not rebuilt
    assert sorted(fresh) == sorted(again)
    for k in fresh:
        assert np.asarray(fresh[k]).tobytes() == np.asarray(again[k]).tobytes(), k


def test_the_table_leads_with_the_agents_own_error(pooled):
    """A sweep row's first metric columns are e_q = q - q^d (where the agents are against where
    they should be), the values the run's own metrics give: recomputed here from a kept run's
    arrays."""
    out, p = pooled
    assert p.returncode == 0, p.stderr
    rows = list(csv.DictReader((out / "estimate_mass_spread.sweep.csv").open()))
    cols = list(rows[0])
    first = cols.index("max_abs_e_q")
    assert cols[first:first + 5] == ["max_abs_e_q", "max_abs_e_q_after", "settling_time_e_q", "steady_band_e_q",
                                     "e_q_final"]
    assert first < cols.index("max_abs_e_L")
    row = rows[0]
    kept = np.load(out / "estimate_mass_spread.runs" / f"{row['name']}.npz")  # the row's own run, by name
    assert float(row["max_abs_e_q"]) == np.abs(kept["q"] - kept["q_des"]).max()
    assert "steady_band_e_q p50" in p.stdout


def test_a_sweep_without_keep_runs_says_it_removed_the_earlier_runs_folder(tmp_path, capsys):
    """The files in --out are one sweep's: a sweep without --keep-runs removes an earlier sweep's
    NAME.runs/, and says so on stderr as `run` does of its members (not with --quiet, and not
    when nothing was removed)."""
    from formation_mj.commands.cli import main

    spec = _spec(tmp_path, 'name = "k"\nset = ["duration=0.2"]\n[[axes]]\nkey = "controller.gamma"\n'
                           'values = [150.0]\n')  # (one short run: the outputs, not the runs, are tested)
    out = tmp_path / "o"
    args = ["sweep", str(spec), "--out", str(out), "--workers", "1"]
    assert main(args + ["--keep-runs"]) == 0
    assert "note: removed" not in capsys.readouterr().err
    assert len(list((out / "k.runs").glob("k_*.npz"))) == 1
    assert main(args) == 0
    err = capsys.readouterr().err
    assert (f"note: removed k.runs/ of the earlier k sweep from {out}: this sweep did not write it (the files in "
            f"{out} are always from one sweep; --keep-runs keeps a sweep's runs)\n") in err, err
    assert not (out / "k.runs").exists() and (out / "k.sweep.json").is_file()
    assert main(args) == 0  # nothing to remove: nothing said
    assert "note: removed" not in capsys.readouterr().err
    assert main(args + ["--keep-runs"]) == 0
    capsys.readouterr()
    assert main(args + ["--quiet"]) == 0
    assert capsys.readouterr().err == "" and not (out / "k.runs").exists()


def test_the_summary_gives_units_and_counts_the_runs_that_never_settled(tmp_path, capsys):
    """0.5 s of sliding mode settles in neither e nor e_q: each run's band is then of the last
    20 % of the run (11 rows: not short), and the summary says so in one line with the count; its figures carry the
    agents' units (point masses: m, m^2 s, N^2 s; arms: rad, rad^2 s, (N m)^2 s)."""
    from formation_mj.commands.cli import main

    spec = _spec(tmp_path, 'name = "k"\nset = ["duration=0.5"]\n[[axes]]\nkey = "controller.gamma"\n'
                           'values = [150.0, 250.0]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    doc = json.loads((tmp_path / "o" / "k.sweep.json").read_text())
    assert doc["units"] == {"steady_band_e_q": "m", "max_abs_e_q": "m", "steady_state_band": "m", "ise": "m^2 s",
                            "control_effort": "N^2 s"}
    assert doc["steady_windows"] == {"runs": 2, "never_settled": 2, "last_20_percent": 2,
                                                     "e_q_never_settled": 2, "e_q_last_20_percent": 2, "short": 0,
                                                     "e_q_short": 0}
    every = next(ln for ln in out if ln.startswith("  all runs (n=2"))
    band = doc["percentiles"][0]["metrics"]["steady_state_band"]["p50"]
    assert f"steady_state_band p50 {band:.3g} m [p5 " in every and " ise p50 " in every and " m^2 s [p5" in every
    notes = [ln for ln in out if ln.startswith("  note:")]
    assert notes == ["  note: 2 of 2 runs never settled (settling_time never): their steady_state_band is max |e| "
                     "over the last 20 % of the run, not a settled band; 2 of 2 never settled in e_q "
                     "(steady_band_e_q: of the last 20 % too); run longer or set [metrics] after"], out
    settled = dict(doc, steady_windows={"runs": 2, "never_settled": 0, "last_20_percent": 0, "e_q_never_settled": 0,
                                        "e_q_last_20_percent": 0, "short": 0, "e_q_short": 0})
    assert "note:" not in sweep.summary_text(settled)
    after = dict(settled["steady_windows"], never_settled=1, short=1)
    assert sweep.steady_window_note(after) == ("  note: 1 of 2 runs never settled (settling_time never) (their "
                                               "bands are from [metrics] after); 1 of 2 had a steady window of "
                                               "very few rows; run longer or set [metrics] after")
    assert sweep.steady_window_note(dict(settled["steady_windows"], e_q_short=2)) == (
        "  note: 2 of 2 had an e_q band window (from e_q's settling time) of very few rows; run longer or set "
        "[metrics] after")
    arms = _spec(tmp_path, '[[axes]]\nkey = "duration"\nvalues = [1.0]\n', "arms.toml")
    arms.write_text(arms.read_text().replace(str(BASE), str(ROOT / "scenarios" / "arms_sync.toml")))
    units = sweep.summary_units(sweep.jobs(sweep.load_spec(arms)))
    assert (units["steady_state_band"], units["ise"], units["control_effort"]) == ("rad", "rad^2 s", "(N m)^2 s")
