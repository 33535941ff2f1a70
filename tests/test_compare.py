"""formation-mj compare: variants as data, one recording with every run under its prefix,
metrics as console/JSON/Markdown, the error-norm PNG, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT, cli as _cli
import formation_mj
from formation_mj.commands.cli import main

COMPARE = ROOT / "scenarios" / "seed_ch6_compare.toml"
RERUN = Path(sys.executable).parent / "rerun"
VARIANTS = ["ct", "smc_sign", "smc_sat", "ct_wrong_masses"]




@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp")
    p = _cli("compare", COMPARE, "--out", out, "--set", "duration=2")
    return out, p


def test_compare_writes_all_outputs(compared):
    out, p = compared
    assert p.returncode == 0, p.stderr
    for suffix in (".rrd", ".json", ".md", ".png"):
        assert (out / f"seed_ch6.compare{suffix}").is_file(), suffix
    assert not list(out.glob(".*tmp*"))
    # the console table: one column per variant
    header = next(line for line in p.stdout.splitlines() if line.strip().startswith("metric"))
    assert header.split()[1:] == VARIANTS
    # before it: the variants' labels and what settling means here (0.1 m, not run's default 1e-3)
    labels = {v: t["label"] for v, t in __import__("tomllib").loads(COMPARE.read_text())["compare"].items()}
    for v in VARIANTS:
        assert f"  {v}: {labels[v]}" in p.stdout
    assert "stays below 0.1 ([metrics] threshold)" in p.stdout
    assert "steady window: t >= " in p.stdout


def test_the_json_has_one_row_per_controller(compared):
    out, _ = compared
    doc = json.loads((out / "seed_ch6.compare.json").read_text())
    assert [r["name"] for r in doc["runs"]] == VARIANTS
    assert [r["controller"] for r in doc["runs"]] == ["computed_torque", "sliding_mode", "sliding_mode",
                                                       "computed_torque"]
    for r in doc["runs"]:
        assert r["scenario"]["duration"] == 2.0  # the command line's --set reaches every variant
        assert r["metrics"]["steps"] == 200
        assert "steady_state_band" in r["metrics"] and "total_variation_Ta_per_s" in r["metrics"]
    by = {r["name"]: r for r in doc["runs"]}
    assert by["ct"]["scenario"]["estimate"] == {}
    assert by["smc_sat"]["scenario"]["controller"]["switching"] == "saturation"
    assert by["ct_wrong_masses"]["scenario"]["estimate"]["masses"] == [37.0, 24.0, 35.0, 9.0]
    assert "max_abs_s" in by["smc_sign"]["metrics"] and "max_abs_s" not in by["ct"]["metrics"]


def test_the_markdown_table(compared):
    out, _ = compared
    lines = [x for x in (out / "seed_ch6.compare.md").read_text().splitlines() if x.startswith("|")]
    assert all(x.count("|") == len(VARIANTS) + 2 for x in lines)
    assert any(x.startswith("| steady-state band |") for x in lines)
    # the physical error q - q^d as the console table has it: with a wrong model the decomposed e
    # reads far below where the agents are, so e alone would mislead
    labels = [x.split("|")[1].strip() for x in lines[2:]]
    for row in ("max abs e_q", "max abs e_q after", "settling time e_q [s]", "steady band e_q"):
        assert row in labels, row
    by = {x.split("|")[1].strip(): x.split("|")[2:-1] for x in lines[2:]}
    doc = json.loads((out / "seed_ch6.compare.json").read_text())
    for k, r in enumerate(doc["runs"]):  # the cells are the run's metrics
        assert float(by["max abs e_q after"][k]) == pytest.approx(r["metrics"]["max_abs_e_q_after"], rel=5e-3)
    # the window of the steady band e_q is said, as on the console
    assert "steady band e_q" in (out / "seed_ch6.compare.md").read_text().split("| metric")[0]


def test_the_png_is_a_small_png(compared):
    out, _ = compared
    data = (out / "seed_ch6.compare.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < 300_000


def test_the_recording_verifies_and_holds_every_run_under_its_prefix(compared):
    out, _ = compared
    rrd = out / "seed_ch6.compare.rrd"
    v = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stderr
    printed = subprocess.run([str(RERUN), "rrd", "print", str(rrd)], capture_output=True, text=True,
                             timeout=120).stdout
    for name in VARIANTS:
        assert f"/{name}/errors/e_L" in printed
        assert f"/{name}/world/bodies/ellipsoids" in printed
        assert f"/compare/max_abs_e/{name}" in printed
    assert "/smc_sign/sliding/s_L" in printed and "/ct/sliding" not in printed


def test_scenario_files_as_variants(tmp_path):
    code = main(["compare", str(ROOT / "scenarios" / "seed_ch6_ct.toml"), "--out", str(tmp_path), "--quiet",
                 "--no-rerun", "--set", "duration=1", "--controllers",
                 f"{ROOT / 'scenarios' / 'seed_ch6_ct.toml'},{ROOT / 'scenarios' / 'seed_ch6_smc_sat.toml'}"])
    assert code == 0
    doc = json.loads((tmp_path / "seed_ch6_ct.compare.json").read_text())
    assert [r["name"] for r in doc["runs"]] == ["seed_ch6_ct", "seed_ch6_smc_sat"]
    assert doc["runs"][1]["scenario"]["estimate"]["masses"] == [37.0, 24.0, 35.0, 9.0]
    assert doc["runs"][0]["scenario"]["estimate"] == {}
    assert not (tmp_path / "seed_ch6_ct.compare.rrd").exists()


@pytest.mark.parametrize("args, message", [
    (["--controllers", "ct,smc_sgn"], "no variant 'smc_sgn'; did you mean 'smc_sign'?"),
    (["--controllers", "ct,ct"], "named twice"),
    (["--controllers", "ct,"], "empty name"),
    (["--controllers", "ct,smc_sat", "--set", "controller.kp=3"], "compare.smc_sat: controller.kp: unknown key"),
    (["--controllers", "nothere.toml"], "file not found"),
])
def test_bad_selections_are_one_line_errors_with_exit_2(tmp_path, args, message):
    p = _cli("compare", COMPARE, "--out", tmp_path, *args)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], p.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def _folder(p: Path) -> Path:
    p.mkdir()
    return p


def _binary(p: Path) -> Path:
    p.write_bytes(b"\x00\xff not toml")
    return p


@pytest.mark.parametrize("make, problem", [
    (_folder, "is a directory, not a regular file"),
    (lambda d: _folder(d.with_suffix(".toml")), "is a directory, not a regular file"),
    (_binary, "not UTF-8 text"),
    (lambda d: Path("/dev/null"), "is a character device, not a regular file"),
])
def test_a_controllers_path_that_is_no_scenario_file_is_one_line_naming_it(tmp_path, make, problem):
    """A directory (with or without .toml), a file that is not TOML, a device: the argument is
    taken as the path it is (no variant name has '/' or '.'), and the error names it."""
    arg = make(tmp_path / "given")
    out = tmp_path / "o"
    p = _cli("compare", COMPARE, "--out", out, "--controllers", f"ct,{arg}")
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {COMPARE}: --controllers {arg}: {problem}"), p.stderr
    assert not out.exists()


def test_a_variant_that_differs_in_more_than_compare_varies_is_noted(tmp_path, capsys):
    """A --controllers file's tables besides [controller] and [estimate] are not used: a note
    names those that differ from the base's (--set applies to both: duration=0.2 here is not
    one); a [compare.NAME] variant whose run differs from the first in more than controller,
    estimate, sensing and decomposition (here its duration and masses) is a different task."""
    ct = ROOT / "scenarios" / "seed_ch6_ct.toml"
    other = tmp_path / "fine_step.toml"
    other.write_text((ROOT / "scenarios" / "seed_ch6_smc_sat.toml").read_text().replace(
        "timestep = 0.01", "timestep = 0.005").replace("duration = 50.0", "duration = 20.0"))
    assert main(["compare", str(ct), "--out", str(tmp_path / "a"), "--no-rerun", "--set", "duration=0.2",
                 "--controllers", f"{ct},{other}"]) == 0
    notes = [x for x in capsys.readouterr().err.splitlines() if x.startswith("note: ")]
    assert notes == [f"note: --controllers {other}: the run takes only its [controller] and [estimate]; its "
                     "sim.timestep, sim.control_period differ from the base scenario's, which the run uses"], notes
    scen = tmp_path / "s.toml"
    scen.write_text(ct.read_text() + '\n[compare.a]\n[compare.b]\nset = ["seed=3", '
                                     '"agents.masses=[1, 2, 3, 4]", "controller.kp=20"]\n'
                                     '[compare.c]\nset = ["controller.kp=30"]\n')
    assert main(["compare", str(scen), "--out", str(tmp_path / "b"), "--no-rerun", "--set", "duration=0.2"]) == 0
    notes = [x for x in capsys.readouterr().err.splitlines() if x.startswith("note: ")]
    assert notes == ["note: variant b differs from a in more than controller, estimate, sensing and "
                     "decomposition: seed 3 vs 0, agents.masses (its metrics are of a different task)"], notes
    assert main(["compare", str(scen), "--out", str(tmp_path / "b"), "--no-rerun", "--quiet",
                 "--set", "duration=0.2"]) == 0
    assert capsys.readouterr().err == ""


def test_a_controllers_files_own_compare_tables_are_noted_as_unused(tmp_path, capsys):
    """A --controllers file is one variant (its [controller] and [estimate]): its own
    [compare.NAME] tables are not run, and one note line says so and how to run them."""
    from formation_mj.commands import compare

    ct = ROOT / "scenarios" / "seed_ch6_ct.toml"
    _, variants = compare.load_variants(ct, [str(COMPARE)], ["duration=0.2"])
    assert [v.name for v in variants] == ["seed_ch6_compare"]
    mine = [n for n in variants[0].notes if "[compare." in n]
    assert mine == [f"note: --controllers {COMPARE}: its [compare.ct], [compare.smc_sign], [compare.smc_sat], "
                    "[compare.ct_wrong_masses] tables are not used: a file given to --controllers is one variant "
                    f"(its [controller] and [estimate]); `formation-mj compare {COMPARE}` runs its variants"], mine
    one = tmp_path / "one.toml"
    one.write_text(ct.read_text() + "\n[compare.fast]\n[compare.fast.controller]\nkind = \"computed_torque\"\n"
                                    "kp = 20.0\nkv = 9.0\n")
    assert main(["compare", str(ct), "--out", str(tmp_path / "o"), "--no-rerun", "--set", "duration=0.2",
                 "--controllers", f"{ct},{one}"]) == 0
    notes = [x for x in capsys.readouterr().err.splitlines() if x.startswith("note: ")]
    assert notes == [f"note: --controllers {one}: its [compare.fast] table is not used: a file given to "
                     f"--controllers is one variant (its [controller] and [estimate]); `formation-mj compare {one}` "
                     "runs its variants"], notes
    # (a file without [compare] tables: no such note, as for the bundled runs above)
    assert not compare._variant_tables_note(str(ct), {"controller": {}})


def test_the_bundled_variants_are_one_task_each():
    """No note for the bundled compare scenarios: their variants vary what compare varies."""
    from formation_mj.commands import compare

    for name in ("seed_ch6_compare", "arms_sync", "sensing", "master_slave_arms", "actuator_limits",
                 "disturbance_rejection", "planar_wrong_model"):
        _, variants = compare.load_variants(ROOT / "scenarios" / f"{name}.toml")
        assert compare.mismatch_notes(variants) == [], name
        assert all(not v.notes for v in variants), name


def test_a_scenario_without_variants_needs_controllers(tmp_path):
    p = _cli("compare", ROOT / "scenarios" / "seed_ch6_ct.toml", "--out", tmp_path)
    assert p.returncode == 2 and "no [compare.NAME] tables" in p.stderr and len(p.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("table, message", [
    ('[compare.x]\nfoo = 1\n', "compare.x.foo: unknown key"),
    ('[compare.x]\nset = "controller.kp=3"\n', "compare.x.set: expected a list"),
    ('[compare.x.controller]\nkind = "sliding_mode"\nlambda = 2.0\n', "compare.x: controller.gamma: missing"),
    ('[compare.x]\nset = ["controller.kp=-1"]\n', "compare.x"),
    ('[compare.1x]\n', "compare.1x: a variant name starts with a letter"),
])
def test_validate_checks_the_compare_tables(tmp_path, table, message):
    base = (ROOT / "scenarios" / "seed_ch6_ct.toml").read_text()
    f = tmp_path / "s.toml"
    f.write_text(base + "\n" + table)
    p = _cli("validate", f)
    assert p.returncode == 2 and message in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_the_bundled_compare_scenario_runs_as_a_plain_scenario(tmp_path):
    # `run` ignores the [compare] tables and runs the base (computed torque)
    assert main(["run", str(COMPARE), "--out", str(tmp_path), "--set", "duration=0.5", "--no-rerun", "--quiet"]) == 0
    doc = json.loads((tmp_path / "seed_ch6.json").read_text())
    assert doc["scenario"]["controller"]["kind"] == "computed_torque"


def test_the_console_table_gives_units_and_each_runs_control_path(compared):
    """Point masses: errors in m, inputs in N (as `run`'s table says them); every variant's
    control path is a row of the table and a field of its JSON entry."""
    out, p = compared
    lines = p.stdout.splitlines()
    assert lines[1] == "  (errors in m, s = edot + lambda e in m/s; effort in N^2 s, TV(T_a) per s in N/s)", lines[:2]
    row = next(ln.split() for ln in lines if ln.strip().startswith("control path"))
    doc = json.loads((out / "seed_ch6.compare.json").read_text())
    assert row[2:] == [r["control_path"] for r in doc["runs"]] and set(row[2:]) <= {"compiled", "python"}
    for r in doc["runs"]:
        assert (r["control_path"], r["control_path_reason"]) == (r["metrics"]["control_path"],
                                                                 r["metrics"]["control_path_reason"])
    assert "errors in m" in (out / "seed_ch6.compare.md").read_text()
    # e_q beside e: its maximum over the run is a row, the same number `run`'s metrics give
    e_q = next(ln.split() for ln in lines if ln.strip().startswith("max abs e_q ") and "after" not in ln)
    assert [float(x) for x in e_q[3:]] == [float(f"{r['metrics']['max_abs_e_q']:.3g}") for r in doc["runs"]]


def test_the_recording_overlays_e_q_beside_e(compared):
    out, _ = compared
    printed = subprocess.run([str(RERUN), "rrd", "print", str(out / "seed_ch6.compare.rrd")], capture_output=True,
                             text=True, timeout=120).stdout
    for name in VARIANTS:
        for what in ("max_abs_e_q", "log10_max_abs_e_q", "max_abs_e", "log10_max_abs_e"):
            assert f"/compare/{what}/{name}" in printed, what
        assert f"/{name}/physical/e_q" in printed


def test_a_python_path_variant_says_so_and_hinge_arms_give_rad(tmp_path):
    """arms_sync: two-link arms (hinges: rad, N m); its synchronization law has no compiled
    kernel, so that run takes the Python callback, and the table says so with the reason."""
    p = _cli("compare", ROOT / "scenarios" / "arms_sync.toml", "--controllers", "synchronization,lee_ct",
             "--out", tmp_path, "--set", "duration=0.1", "--no-rerun")
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[1] == "  (errors in rad, s = edot + lambda e in rad/s; effort in (N m)^2 s, TV(T_a) per s in N m/s)"
    row = next(ln.split() for ln in lines if ln.strip().startswith("control path"))
    assert row[2:] == ["python", "compiled"], row
    doc = json.loads(next(tmp_path.glob("*.compare.json")).read_text())
    reason = doc["runs"][0]["control_path_reason"]
    assert doc["runs"][0]["control_path"] == "python" and "no compiled kernel" in reason
    assert f"  control path of synchronization: python ({reason})" in lines
    assert doc["runs"][1]["control_path"] == "compiled" and doc["runs"][1]["control_path_reason"] is None


def test_the_png_draws_e_q_beside_e(monkeypatch, tmp_path):
    """The figure's second panel: max |e_q| per run (the physical error, agents' rows), the
    same values as the metrics' e_q rows reduce; its unit follows the agents' joints."""
    import types

    import numpy as np

    from formation_mj.commands import compare
    from formation_mj.sinks import plots

    rng = np.random.default_rng(1)
    t = np.linspace(0, 1, 11)
    runs = []
    for k, kinds in enumerate((("hinge", "hinge"), ("hinge", "hinge"))):
        res = types.SimpleNamespace(t=t, e=rng.normal(size=(11, 3, 2)), e_q=rng.normal(size=(11, 3, 2)),
                                    control_path="compiled", control_path_reason=None)
        sc = types.SimpleNamespace(agents=types.SimpleNamespace(info=types.SimpleNamespace(joint_types=kinds)))
        runs.append(compare.Run(variant=compare.Variant(f"v{k}", f"V{k}", {}, sc), plant=None, result=res, metrics={}))
    drawn = []
    monkeypatch.setattr(plots, "save", lambda fig, path: drawn.append(fig))
    compare.plot_error_norms(tmp_path / "x.png", runs, "t")
    (fig,) = drawn
    left, right = fig.axes
    assert right.get_ylabel() == "max |e_q| over agents [rad]" and left.get_ylabel().endswith("[rad]")
    for r, line in zip(runs, right.get_lines()):
        np.testing.assert_array_equal(line.get_ydata(), np.abs(r.result.e_q).max(axis=(1, 2)))
    for r, line in zip(runs, left.get_lines()):
        np.testing.assert_array_equal(line.get_ydata(), np.abs(r.result.e).max(axis=(1, 2)))


def test_compile_warnings_of_the_variants_files_are_runs_notes_once(tmp_path):
    """Every variant's estimate.model file here is one file with a deprecated compiler
    attribute: compare prints run's one-line note of it once, not once per variant."""
    from conftest import SETTOTALMASS

    est = tmp_path / "stm.xml"
    est.write_text(SETTOTALMASS)
    p = _cli("compare", COMPARE, "--controllers", "ct,smc_sat", "--out", tmp_path / "o", "--no-rerun",
             "--set", "duration=0.05", "--set", f'estimate.model="{est}"')
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if "settotalmass" in ln]
    assert len(lines) == 1 and lines[0].startswith(f"note: {est}: the agent file uses compiler attribute "
                                                   "'settotalmass'"), p.stderr
    assert "UserWarning" not in p.stderr, p.stderr


# ----------------------------------------------------------------------------- actuator limits
LIMITS = ROOT / "scenarios" / "actuator_limits.toml"
LIMIT_LABELS = ["saturated (any agent)", "applied != commanded rows", "max abs(T_applied - T) [N]"]


def _blueprint_strings(rrd: Path) -> list:
    """Every string value of the recording's blueprint store (view names, their contents' queries)."""
    import rerun as rr

    reader = rr.chunk.RrdReader(rrd)
    out = []
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        for name in ("ViewBlueprint:display_name", "ViewContents:query"):
            if name in batch.schema.names:
                for v in batch.column(name).to_pylist():
                    out += v if isinstance(v, list) else [v]
    return out


def _md_rows(path: Path) -> dict:
    lines = [x for x in path.read_text().splitlines() if x.startswith("|")][2:]
    return {x.split("|")[1].strip(): [c.strip() for c in x.split("|")[2:-1]] for x in lines}


@pytest.fixture(scope="module")
def limits_compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("limits")
    p = _cli("compare", LIMITS, "--out", out, "--set", "duration=5")
    assert p.returncode == 0, p.stderr
    return out, p, json.loads((out / "actuator_limits.compare.json").read_text())


def test_compare_reports_saturation_and_applied_forces_where_variants_have_limits(limits_compared):
    """actuator_limits (150 N ctrlrange per DOF): every variant's saturation fraction is measured
    (compare passes the ctrl ranges, as run does) and, with how far the applied forces differed
    from the commanded ones, is a row of the console's and the Markdown's tables."""
    out, p, doc = limits_compared
    runs = {r["name"]: r["metrics"] for r in doc["runs"]}
    for name, m in runs.items():
        assert m["saturated_fraction_any"] is not None and len(m["saturated_fraction"]) == 4, name
        assert m["applied_forces"]["rows_differing"] > 0, name
    # the ct variant is the file's own [controller]: its figures are `run`'s for the same scenario
    sc = formation_mj.load_scenario(LIMITS, overrides=["duration=5"])
    plant = formation_mj.build_plant(sc)
    mine = formation_mj.metrics_of(formation_mj.run(sc, plant=plant), sc, plant=plant)
    assert runs["ct"]["saturated_fraction"] == mine["saturated_fraction"]
    assert runs["ct"]["applied_forces"] == mine["applied_forces"]
    # CT asks for thousands of N where the motors give 150: the table says the effort is the commands'
    assert runs["ct"]["applied_forces"]["max_abs_difference"] > 1000
    md = _md_rows(out / "actuator_limits.compare.md")
    names = [r["name"] for r in doc["runs"]]
    assert md["saturated (any agent)"] == [f"{runs[v]['saturated_fraction_any']:.1%}" for v in names]
    assert md["applied != commanded rows"] == [f"{runs[v]['applied_forces']['rows_differing_fraction']:.1%}"
                                               for v in names]
    assert md["max abs(T_applied - T) [N]"] == [f"{runs[v]['applied_forces']['max_abs_difference']:.4g}"
                                                for v in names]
    # the effort the agents got, beside the commanded one (which reads the law's demand)
    assert md["effort applied int T^2 dt"] == [f"{runs[v]['applied_forces']['control_effort_applied']:.4g}"
                                               for v in names]
    assert all(runs[v]["applied_forces"]["control_effort_applied"] < runs[v]["control_effort"] for v in names)
    console = {ln.strip().rsplit(None, len(names))[0]: ln.split()[-len(names):] for ln in p.stdout.splitlines()
               if ln.strip().startswith(tuple(LIMIT_LABELS))}
    assert [console[lab] for lab in LIMIT_LABELS] == [md[lab] for lab in LIMIT_LABELS]


def test_compare_recording_has_a_panel_of_the_applied_forces_where_they_differ(limits_compared):
    out, _, doc = limits_compared
    strings = _blueprint_strings(out / "actuator_limits.compare.rrd")
    for r in doc["runs"]:
        assert f"{r['label']}: inputs T_i applied by the actuators (after their limits)" in strings
        assert f"+ /{r['name']}/inputs/T_applied" in strings


def test_compare_without_limits_keeps_its_table_and_blueprint(compared):
    """The bundled seed comparison (point masses, no limits) gains no row: its Markdown table has
    the rows of docs/reproduction.md's generated block (which embeds it, wall time left out),
    no saturation figures in its JSON and no applied-forces panel in its recording."""
    out, p = compared
    doc_text = (ROOT / "docs" / "reproduction.md").read_text()
    block = doc_text.split("<!-- BEGIN generated: compare -->")[1].split("<!-- END generated: compare -->")[0]
    documented = [x.split("|")[1].strip() for x in block.strip().splitlines()[2:]]
    from formation_mj.commands.compare import TABLE_ROWS

    wall = next(label for label, key, _ in TABLE_ROWS if key == "wall_time_s")
    assert list(_md_rows(out / "seed_ch6.compare.md")) == documented[:documented.index("diverged") + 1] + [
        wall] + documented[documented.index("diverged") + 1:]
    assert not [ln for ln in p.stdout.splitlines() if ln.strip().startswith(tuple(LIMIT_LABELS))]
    for r in json.loads((out / "seed_ch6.compare.json").read_text())["runs"]:
        assert "saturated_fraction_any" not in r["metrics"] and r["metrics"]["applied_forces"]["rows_differing"] == 0
    assert not [s for s in _blueprint_strings(out / "seed_ch6.compare.rrd") if "applied" in s.lower()]


def test_a_common_steady_window_of_one_row_is_warned(tmp_path):
    """5 s: smc_sat settles at its last row (5.00 s), so compare's common window t >= 5 s holds
    one row in every run; the console says so in one line naming the window and the fix, and the
    JSON carries the flag. With [metrics] after = 4 (the last 20 %), no warning."""
    p = _cli("compare", COMPARE, "--controllers", "ct,smc_sat", "--set", "duration=5", "--out", tmp_path,
             "--no-rerun")
    assert p.returncode == 0, p.stderr
    warned = [ln for ln in p.stdout.splitlines() if "warning" in ln]
    assert warned == ["  warning: the steady window t >= 5 s (compare's common one: the latest settling time, "
                      "smc_sat's) holds 1 row of 501 in ct, smc_sat: the steady-state band and the 'after' rows "
                      "are of that one sample; set [metrics] after (e.g. --set metrics.after=4, the last 20 %) or "
                      "a longer duration"], p.stdout
    doc = json.loads((tmp_path / "seed_ch6.compare.json").read_text())
    assert doc["warnings"] == [warned[0].strip()]
    for r in doc["runs"]:
        assert r["metrics"]["steady_window_size"] | {"last_20_percent_from": 4} == {
            "rows": 1, "of": 501, "short": True, "last_20_percent_from": 4, "last_20_percent_short": False}
    assert warned[0].strip() in (tmp_path / "seed_ch6.compare.md").read_text()
    p = _cli("compare", COMPARE, "--controllers", "ct,smc_sat", "--set", "duration=5", "--set", "metrics.after=4",
             "--out", tmp_path / "after", "--no-rerun", "--quiet")
    doc = json.loads((tmp_path / "after" / "seed_ch6.compare.json").read_text())
    assert p.returncode == 0 and doc["warnings"] == [], p.stderr
    assert [r["metrics"]["steady_window_size"]["rows"] for r in doc["runs"]] == [101, 101]


def test_one_variant_is_counted_in_the_singular(tmp_path, capsys):
    """The console said "seed_ch6_ct: 1 variants -> ..." for a compare of one variant."""
    ct = ROOT / "scenarios" / "seed_ch6_ct.toml"
    assert main(["compare", str(ct), "--out", str(tmp_path / "o"), "--no-rerun", "--set", "duration=0.2",
                 "--controllers", str(ct)]) == 0
    assert f"seed_ch6_ct: 1 variant -> {tmp_path / 'o'}/seed_ch6_ct.compare.*" in capsys.readouterr().out
