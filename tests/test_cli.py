"""The formation-mj command line end to end: outputs, atomicity, divergence and Ctrl-C."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from formation_mj.commands.cli import main
from conftest import ROOT, SETTOTALMASS, seed, cli as _cli
from test_validation import dumps

SEED_FILE = ROOT / "scenarios" / "seed_ch6_ct.toml"
SMC_FILE = ROOT / "scenarios" / "seed_ch6_smc_sat.toml"
CORE = ["t", "q", "qvel", "qa", "qa_des", "e", "edot", "u", "ua", "V"]




def test_run_writes_npz_json_and_rrd_with_the_core_arrays(tmp_path):
    out = tmp_path / "runs"
    p = _cli("run", SMC_FILE, "--out", out, "--set", "duration=2", "--quiet")
    assert p.returncode == 0, p.stderr
    for suffix in (".npz", ".json", ".rrd"):
        assert (out / f"seed_ch6_smc_sat{suffix}").is_file()
    with np.load(out / "seed_ch6_smc_sat.npz") as z:
        assert set(CORE + ["s"]) <= set(z.files)
        assert z["t"].shape == (201,)
        assert z["e"].shape == (201, 4, 2)
    doc = json.loads((out / "seed_ch6_smc_sat.json").read_text())
    assert doc["scenario"]["duration"] == 2.0
    assert doc["scenario"]["estimate"]["masses"] == [37.0, 24.0, 35.0, 9.0]
    for key in ("max_abs_e_L", "max_abs_e_E", "settling_time", "steady_state_band", "rms_e", "control_effort",
                "total_variation_T_per_s", "wall_time_s", "real_time_factor", "diverged", "max_abs_s"):
        assert key in doc["metrics"]
    assert doc["metrics"]["diverged"] is False
    assert not list(out.glob(".*tmp*"))  # no temporary files left behind


def test_s_is_only_written_for_sliding_mode(tmp_path):
    assert main(["run", str(SEED_FILE), "--out", str(tmp_path), "--set", "duration=0.5", "--no-rerun",
                 "--quiet"]) == 0
    with np.load(tmp_path / "seed_ch6_ct.npz") as z:
        assert "s" not in z.files
        assert set(CORE) <= set(z.files)


def test_metrics_table_on_the_console(tmp_path, capsys):
    assert main(["run", str(SEED_FILE), "--out", str(tmp_path), "--set", "duration=1", "--no-rerun"]) == 0
    out = capsys.readouterr().out
    assert "max |e_L|" in out and "real-time factor" in out
    # the threshold, the steady window and its rule, the band
    assert "stays below 0.001 ([metrics] threshold)" in out
    assert "steady window: t >= 0.8 s (never settles: the last 20 % of the run)" in out
    assert "steady-state band" in out


def test_metrics_table_shows_what_the_scenario_has():
    from formation_mj.sinks.metrics import table

    base = {"max_abs_e_L": 1.0, "settling_threshold": 0.01, "settling_time": 2.5, "steady_window_start": 2.5,
            "steady_window_rule": "settling_time", "steady_state_band": 0.004}
    assert "steady window: t >= 2.5 s (the settling time)" in table(base, "x")
    text = table(base | {
        "disturbance": {"kicks": [{"time": 26.0, "agents": [1], "peak_error_q": 0.5, "recovery_time_q": 1.25,
                                   "peak_error": 9.0, "recovery_time": 9.0},
                                  {"time": 47.0, "agents": [0, 3], "peak_error_q": 0.7, "recovery_time_q": None,
                                   "peak_error": 9.0, "recovery_time": 9.0}],
                        "rms_e_q_while_disturbed": 0.02, "rms_e_while_disturbed": 9.0, "max_abs_F": 3.0},
        "estimation_rms_q": 1e-3, "estimation_rms_qvel": 2e-2, "estimation_rms_qvel_after": 1e-2,
        "collisions": {"steps": 7, "pairs": [[0, 1]]}, "min_agent_distance": 0.4,
        "saturated_fraction": [0.0, 0.25, 0.1], "saturated_fraction_any": 0.3}, "x")
    for fragment in ("kick at 26 s", "peak |e_q| 0.5, back below the threshold 1.25 s later (agent 1)",
                     "kick at 47 s", "peak |e_q| 0.7, never back below the threshold (agents 0, 3)", "RMS e_q while disturbed  0.02",
                     "estimate RMS q           0.001", "estimate RMS qvel after  0.01",
                     "contact steps            7 (1 agent pair touched)", "min agent distance       0.4",
                     "saturated (any agent)    30.0%", "saturated, worst agent   agent1: 25.0% of the steps"):
        assert fragment in text, (fragment, text)
    assert "kick" not in table(base, "x") and "saturated" not in table(base, "x")
    from formation_mj.sinks.metrics import ROWS

    assert [label for label, _, _ in ROWS if len(label) >= 24] == []  # (a longer label breaks the column)


def test_metrics_table_header_gives_each_row_s_unit():
    """s = edot + lambda e is a velocity (m/s, rad/s for hinges), not a length as the errors are;
    TV(T) per s is a force per second (N/s, N m/s)."""
    from formation_mj.sinks.metrics import table

    header = table({"max_abs_s": 1.0, "total_variation_T_per_s": 2.0}, "x").splitlines()[1]
    assert header == ("  (errors in m, s = edot + lambda e in m/s; effort in N^2 s, TV(T) per s in N/s; for hinge "
                      "DOFs rad, rad/s, (N m)^2 s, N m/s)"), header


def test_metrics_table_header_gives_the_agents_units():
    """The header's units are the agents' joints': m and N for slide joints, rad and N m for
    hinges, both for agents with both (diff_drive: x, y, z slides, yaw and wheel hinges)."""
    from formation_mj.sinks.metrics import table

    header = lambda types: table({"rms_e": 1.0}, "x", joint_types=types).splitlines()[1]
    assert header(("slide", "slide")) == ("  (errors in m, s = edot + lambda e in m/s; effort in N^2 s, TV(T) per s "
                                          "in N/s)")
    assert header(("hinge",)) == ("  (errors in rad, s = edot + lambda e in rad/s; effort in (N m)^2 s, TV(T) per s "
                                  "in N m/s)")
    assert header(("slide", "slide", "hinge")) == table({"rms_e": 1.0}, "x").splitlines()[1]


def test_run_prints_hinge_units_for_arms(tmp_path, capsys):
    """arms_sync's agents are two-link arms (two hinges): its errors are angles, its inputs torques."""
    assert main(["run", str(ROOT / "scenarios" / "arms_sync.toml"), "--out", str(tmp_path), "--set", "duration=0.1",
                 "--no-rerun", "--no-plot"]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = next(ln for ln in lines if ln.startswith("  (errors in"))
    assert header == ("  (errors in rad, s = edot + lambda e in rad/s; effort in (N m)^2 s, TV(T) per s in N m/s)")


def test_metrics_table_puts_each_note_next_to_its_rows():
    """The note on the law's own error sits above the e rows it explains, below the e_q rows
    (q - q^d, whatever the law); several targets print each target's time."""
    from formation_mj.sinks.metrics import table

    m = {"max_abs_e_q": 0.5, "steady_band_e_q": 0.01, "max_abs_e_L": 1.0, "settling_time": 2.5, "rms_e": 0.2,
         "error": "e = q_a - q_a^d (decomposed)"}
    lines = table(m, "x").splitlines()
    note = next(i for i, ln in enumerate(lines) if "of the law's own error: e = q_a - q_a^d" in ln)
    e_q = [i for i, ln in enumerate(lines) if "e_q" in ln]
    assert e_q and max(e_q) < note == min(i for i, ln in enumerate(lines) if "max |e_L|" in ln) - 1, lines
    two = table({"target_times": [19.2, 20.2], "all_targets_time": 20.2, "tracks_reference": False}, "x")
    assert "targets reached [s]      19.20, 20.20" in two, two
    one_missing = table({"target_times": [19.2, None], "all_targets_time": None, "tracks_reference": False}, "x")
    assert "targets reached [s]      19.20, never" in one_missing, one_missing
    single = table({"target_times": [7.5], "all_targets_time": 7.5, "tracks_reference": False}, "x")
    assert "targets reached [s]      7.50" in single, single


def test_a_failed_run_leaves_earlier_outputs_untouched(tmp_path):
    out = tmp_path / "runs"
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.5", "--no-rerun", "--quiet"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"seed_ch6_ct.npz", "seed_ch6_ct.json", "seed_ch6_ct.png"}
    # invalid input: rejected before anything is written
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "controller.kp=-1", "--quiet"]) == 2
    # a failure while writing the outputs: nothing of the new run replaces the old files
    bad_env = {"MUJOCO_GL": "definitely-not-a-backend"}
    p = _cli("run", SEED_FILE, "--out", out, "--set", "duration=0.7", "--video", "--no-rerun", "--quiet",
             env=bad_env)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert after == before


def test_divergence_exits_3_with_valid_partial_outputs(tmp_path):
    """The controller believes the masses are 100x the truth: computed torque then acts like
    gains 100x too high, beyond RK4's stability region at dt 0.01, and the state blows up."""
    d = seed(duration=30.0, estimate={"masses": [4200, 2000, 3200, 1200]})
    scen = tmp_path / "blowup.toml"
    scen.write_text(dumps(d))
    out = tmp_path / "runs"
    p = _cli("run", scen, "--out", out, "--quiet")
    assert p.returncode == 3, p.stderr
    # (MuJoCo's own text says "Time = " of the failing stage; ours names the step and where the rows end)
    assert "diverged in the step ending at t =" in p.stderr and "holds the rows recorded before it" in p.stderr
    assert "Traceback" not in p.stderr
    doc = json.loads((out / "seed_test.json").read_text())
    m = doc["metrics"]
    assert m["diverged"] is True and 0 < m["diverged_time"] < 30
    with np.load(out / "seed_test.npz") as z:
        assert np.isfinite(z["q"]).all()
        assert len(z["t"]) < 3001
        assert z["t"][-1] <= m["diverged_time"]
    rrd = out / "seed_test.rrd"
    assert rrd.is_file()
    verify = subprocess.run([os.path.join(os.path.dirname(sys.executable), "rerun"), "rrd", "verify", str(rrd)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


def test_a_diverged_run_with_huge_inputs_warns_nothing_on_the_console(tmp_path):
    """A controller that believes the masses are 1e160 asks for T ~ 1e162 at t = 0 (MuJoCo: a bad
    ctrl, the run stops there): T**2 overflows in the metrics, which report an inf or a number
    and no numpy RuntimeWarning (Python's default filters print those, once per place)."""
    d = seed(duration=30.0, estimate={"masses": [4e160, 2e160, 3e160, 1e160]})
    scen = tmp_path / "huge.toml"
    scen.write_text(dumps(d))
    p = _cli("run", scen, "--out", tmp_path / "runs", "--no-plot")
    assert p.returncode == 3, p.stderr
    assert "diverged in the step ending at t =" in p.stderr
    console = p.stdout + p.stderr
    assert "RuntimeWarning" not in console and "Warning:" not in console, console
    # the actuators got nothing of it (MuJoCo zeroes a bad ctrl), and the run says so
    assert "applied != commanded     in 100.0% of the rows" in p.stdout
    with np.load(tmp_path / "runs" / "seed_test.npz") as z:
        assert np.abs(z["T"]).max() > 1e160 and (z["T_applied"] == 0).all()


def _line_matching(stream, fragment: str, *, timeout: float) -> str:
    """The first line of ``stream`` (a text pipe) that contains ``fragment``, read as it comes."""
    deadline = time.monotonic() + timeout
    seen = ""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([stream], [], [], 0.5)
        if ready:
            line = stream.readline()
            if not line:
                break
            seen += line
            if fragment in line:
                return seen
    raise AssertionError(f"no line with {fragment!r} within {timeout} s: {seen[-2000:]!r}")


def test_ctrl_c_exits_130_and_closes_the_outputs(tmp_path):
    out = tmp_path / "runs"
    # 2e6 steps (~30 s of simulation here), recorded every 50th: still running when Ctrl-C comes
    proc = subprocess.Popen([sys.executable, "-m", "formation_mj", "run", str(SEED_FILE), "--out", str(out),
                             "--set", "duration=20000", "--set", "output.log_every=50"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # stderr is a pipe: the run logs a line at each tenth of its steps; Ctrl-C after the first
    # (a condition, not a wall-clock wait; the bound is generous for a loaded machine)
    first = _line_matching(proc.stderr, "simulating", timeout=300)
    assert "10 %" in first, first
    proc.send_signal(signal.SIGINT)
    rest, err = proc.communicate(timeout=120)
    err = first + err
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    doc = json.loads((out / "seed_ch6_ct.partial.json").read_text())  # (the partial set: NAME.partial.*)
    assert doc["metrics"]["interrupted"] is True
    assert not (out / "seed_ch6_ct.json").exists()
    with np.load(out / "seed_ch6_ct.partial.npz") as z:
        assert 1 < len(z["t"]) < 40001
        np.testing.assert_allclose(np.diff(z["t"]), 0.5, atol=1e-8)
        # the console header says where the run stopped, not the planned 20000 s
        assert f"{z['t'][-1]:.6g} of 20000 s" in rest, rest
    verify = subprocess.run([os.path.join(os.path.dirname(sys.executable), "rerun"), "rrd", "verify",
                             str(out / "seed_ch6_ct.partial.rrd")], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


def test_list_and_info(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("seed_ch6_ct", "seed_ch6_smc_sign", "seed_ch6_smc_sat", "planar_bodies", "spacecraft"):
        assert name in out
    assert main(["info", "planar_body_offset"]) == 0
    out = capsys.readouterr().out
    assert "DOFs: 3" in out and "theta (hinge)" in out and "configuration-dependent" in out
    assert main(["info", str(ROOT / "assets" / "point_mass.xml")]) == 0
    assert "usable: yes" in capsys.readouterr().out


def test_info_rejects_unusable_agent(tmp_path, capsys):
    p = tmp_path / "under.xml"
    p.write_text('<mujoco><worldbody><body><joint name="x" type="slide"/><joint name="y" type="hinge"/>'
                 '<geom size=".1" mass="1"/></body></worldbody><actuator><motor joint="x"/></actuator></mujoco>')
    assert main(["info", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (f"error: {p}: not fully actuated: 2 DOFs but 1 actuator (need one per DOF; no actuator "
                           "on joint 'y'; or lock it: agents.lock_joints = [\"y\"])")


def test_python_dash_m_and_console_script_agree():
    a = _cli("list")
    exe = os.path.join(os.path.dirname(sys.executable), "formation-mj")
    b = subprocess.run([exe, "list"], capture_output=True, text=True)
    assert a.returncode == b.returncode == 0
    assert a.stdout == b.stdout


def test_cli_rrd_holds_the_npz_errors_and_sliding_variable(tmp_path):
    """End to end: the CLI's recording, read back with rerun's own server, carries exactly the
    npz arrays (rerun stores Scalars as float64)."""
    import rerun as rr

    from test_recording import _read, _scalar_column

    out = tmp_path / "runs"
    p = _cli("run", SMC_FILE, "--out", out, "--set", "duration=1.5", "--quiet")
    assert p.returncode == 0, p.stderr
    with np.load(out / "seed_ch6_smc_sat.npz") as z:
        e, s, t = z["e"], z["s"], z["t"]
    with rr.server.Server(host="127.0.0.1", datasets={"run": [out / "seed_ch6_smc_sat.rrd"]}) as srv:
        client = srv.client()
        for prefix, arr in (("errors", e), ("sliding", s)):
            name = "e" if prefix == "errors" else "s"
            table = _read(client, "run", [f"/{prefix}/**"])
            assert table.num_rows == len(t)
            np.testing.assert_array_equal(_scalar_column(table, f"/{prefix}/{name}_L"), arr[:, 0])
            np.testing.assert_array_equal(_scalar_column(table, f"/{prefix}/{name}_E").reshape(arr[:, 1:].shape),
                                          arr[:, 1:])


# -- a newcomer's frictions ----------------------------------------------------------------------
def _cli_in(cwd, *args, timeout=300):
    import subprocess as sp

    return sp.run([sys.executable, "-m", "formation_mj", *map(str, args)], capture_output=True, text=True,
                  cwd=cwd, env=dict(os.environ), timeout=timeout)


def test_names_from_list_work_from_any_folder(tmp_path):
    names = [line.split()[0] for line in _cli_in(tmp_path, "list").stdout.splitlines()]
    assert "seed_ch6_ct" in names and "seed_ch6_compare" in names
    p = _cli_in(tmp_path, "validate", "seed_ch6_ct", "seed_ch6_smc_sat.toml")
    assert p.returncode == 0, p.stderr
    assert str(ROOT / "scenarios" / "seed_ch6_ct.toml") in p.stdout
    p = _cli_in(tmp_path, "run", "seed_ch6_ct", "--set", "duration=0.2", "--no-rerun", "--no-plot", "--quiet")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "runs" / "seed_ch6_ct.npz").is_file()  # --out is relative to the folder, as before
    doc = json.loads((tmp_path / "runs" / "seed_ch6_ct.json").read_text())
    assert doc["source"] == str(ROOT / "scenarios" / "seed_ch6_ct.toml")  # the file the name resolved to
    p = _cli_in(tmp_path, "compare", "seed_ch6_compare", "--set", "duration=0.2", "--no-rerun", "--quiet")
    assert p.returncode == 0, p.stderr
    # a misspelt name: one line, pointing at the list
    p = _cli_in(tmp_path, "validate", "seed_ch6_cx")
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert "did you mean 'seed_ch6_ct'?" in p.stderr and "formation-mj list" in p.stderr


def test_a_local_file_wins_over_a_bundled_name(tmp_path):
    (tmp_path / "seed_ch6_ct.toml").write_text(dumps(seed(name="local_one")))
    p = _cli_in(tmp_path, "validate", "seed_ch6_ct.toml")
    assert p.returncode == 0 and "local_one" in p.stdout, p.stdout + p.stderr


def test_a_bare_name_finds_the_local_toml_before_the_bundled_one(tmp_path, monkeypatch, capsys):
    """`validate NAME`: ./NAME, then ./NAME.toml, then the bundled scenario; the ok line names
    the file used."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "seed_ch6_ct.toml").write_text(dumps(seed(name="local_toml")))
    assert main(["validate", "seed_ch6_ct"]) == 0
    assert capsys.readouterr().out.startswith("ok: seed_ch6_ct.toml (local_toml:")
    (tmp_path / "seed_ch6_ct").write_text(dumps(seed(name="local_bare")))
    assert main(["validate", "seed_ch6_ct"]) == 0
    assert capsys.readouterr().out.startswith("ok: seed_ch6_ct (local_bare:")
    assert main(["validate", "seed_ch6_smc_sat"]) == 0  # no local file: the bundled one
    assert capsys.readouterr().out.startswith(f"ok: {ROOT / 'scenarios' / 'seed_ch6_smc_sat.toml'} (")


def test_a_folder_of_a_bundled_name_does_not_hide_the_bundled_scenario(tmp_path, monkeypatch, capsys):
    """`run seed_ch6_ct --out seed_ch6_ct` makes a folder of that name: the same command again
    still runs the bundled scenario (a folder is not "a file of that name in the current
    folder"); so does `seed_ch6_ct.toml` with a folder of that name. A path with a folder in it
    that is a directory, or a bare name that is a directory and no bundled scenario, stays a
    one-line error naming it."""
    monkeypatch.chdir(tmp_path)
    bundled = ROOT / "scenarios" / "seed_ch6_ct.toml"
    args = ["run", "seed_ch6_ct", "--set", "duration=0.05", "--out", "seed_ch6_ct", "--no-rerun", "--no-plot",
            "--quiet"]
    assert main(args) == 0
    assert (tmp_path / "seed_ch6_ct").is_dir() and (tmp_path / "seed_ch6_ct" / "seed_ch6_ct.npz").is_file()
    capsys.readouterr()
    assert main(args) == 0, capsys.readouterr().err
    (tmp_path / "seed_ch6_ct.toml").mkdir()
    for name in ("seed_ch6_ct", "seed_ch6_ct.toml"):
        assert main(["validate", name]) == 0
        assert capsys.readouterr().out.startswith(f"ok: {bundled} (")
    (tmp_path / "mine.toml").mkdir()
    for arg in ("./seed_ch6_ct", "mine.toml", str(tmp_path / "seed_ch6_ct")):
        assert main(["validate", arg]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "is a directory, not a regular file" in err and arg.lstrip("./") in err, err


def test_a_folder_of_a_bundled_agent_s_file_name_does_not_hide_the_bundled_agent(tmp_path, monkeypatch, capsys):
    """`agents.model = "point_mass.xml"` with a folder point_mass.xml next to the scenario, and
    `info point_mass.xml` with one in the current folder: the bundled agent; a folder of a name
    that is no bundled agent is still a one-line error."""
    (tmp_path / "point_mass.xml").mkdir()
    scen = tmp_path / "s.toml"
    scen.write_text(dumps(seed(name="s", agents={"model": "point_mass.xml"})))
    assert main(["validate", str(scen)]) == 0, capsys.readouterr().err
    capsys.readouterr()
    monkeypatch.chdir(tmp_path)
    assert main(["info", "point_mass.xml"]) == 0
    assert capsys.readouterr().out.startswith(f"agent: {ROOT / 'assets' / 'point_mass.xml'}")
    (tmp_path / "mine.xml").mkdir()
    scen.write_text(dumps(seed(name="s", agents={"model": "mine.xml"})))
    assert main(["validate", str(scen)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a directory, not a regular file" in err, err


@pytest.mark.parametrize("command", ["run", "validate", "sweep", "compare"])
def test_an_agent_file_given_for_a_scenario_is_named_so_in_one_line(tmp_path, monkeypatch, capsys, command):
    """`run assets/point_mass.xml` was "TOML syntax error: Invalid statement (at line 1, column
    1)": it says the file is an agent's MJCF, which `info` describes and agents.model names;
    other XML (a URDF) is named by its root; nothing is written."""
    monkeypatch.chdir(tmp_path)
    agent = ROOT / "assets" / "point_mass.xml"
    urdf = tmp_path / "arm.xml"
    urdf.write_text('<?xml version="1.0"?>\n<!-- an arm -->\n<robot name="arm"><link name="a"/></robot>\n')
    for path, problem in ((agent, f"an MJCF agent file (XML), not TOML: `formation-mj info {agent}` describes the "
                                  f"agent; a scenario uses it as agents.model"),
                          (urdf, "an XML file (its root element is <robot>), not TOML")):
        assert main([command, str(path), *(["--out", "o"] if command != "validate" else [])]) == 2
        out, err = capsys.readouterr()
        assert err == f"error: {path}: {problem}\n" and out == "", err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm.xml"]


def test_info_takes_a_bundled_agent_s_file_name(tmp_path, monkeypatch, capsys):
    """`info point_mass.xml` as the README's agent table spells it; a local file of that name wins."""
    monkeypatch.chdir(tmp_path)
    assert main(["info", "point_mass.xml"]) == 0
    assert capsys.readouterr().out.startswith(f"agent: {ROOT / 'assets' / 'point_mass.xml'}")
    (tmp_path / "point_mass.xml").write_text((ROOT / "assets" / "planar_body.xml").read_text())
    assert main(["info", "point_mass.xml"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"agent: {tmp_path / 'point_mass.xml'}") and "DOFs: 3" in out, out
    assert main(["info", "point_mas.xml"]) == 2
    assert "did you mean 'point_mass'?" in capsys.readouterr().err


def test_list_into_a_closed_pipe_has_no_traceback(tmp_path):
    import subprocess as sp

    p = sp.run(f"{sys.executable} -m formation_mj list | head -3", shell=True, capture_output=True, text=True,
               cwd=tmp_path, timeout=120)
    assert len(p.stdout.splitlines()) == 3
    assert "BrokenPipeError" not in p.stderr and "Traceback" not in p.stderr and "Exception" not in p.stderr, p.stderr


def test_unequal_coefficient_rows_are_named_as_such(tmp_path):
    from conftest import assert_scenario_error

    d = seed()
    d["average"]["coefficients"] = [[0, 0, 0.05], [0, 0.05]]
    text = assert_scenario_error(d, "average.coefficients", "rows have unequal lengths (3, 2)")
    assert "list of lists of numbers" not in text


def test_run_writes_a_figure_by_default_and_no_plot_skips_it(tmp_path):
    import imageio.v3 as iio

    from formation_mj.sinks.run_figure import snapshot_rows

    out = tmp_path / "runs"
    p = _cli("run", SMC_FILE, "--out", out, "--set", "duration=1.5", "--no-rerun", "--quiet")
    assert p.returncode == 0, p.stderr
    png = out / "seed_ch6_smc_sat.png"
    doc = json.loads((out / "seed_ch6_smc_sat.json").read_text())
    assert doc["outputs"]["png"] == str(png)
    img = iio.imread(png)
    assert img.shape[:2] == (860, 1500)  # 15 x 8.6 in at 100 dpi
    # drawn, not blank: many colours, and the agents' palette colours (lines, markers) are there
    rgb = img[..., :3].astype(int)
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 500
    for hexcol in ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728"):
        c = np.array([int(hexcol[k:k + 2], 16) for k in (1, 3, 5)])
        assert (np.abs(rgb - c).max(axis=-1) < 20).sum() > 200, hexcol
    assert png.stat().st_size < 400_000
    p = _cli("run", SEED_FILE, "--out", out, "--set", "duration=0.3", "--no-rerun", "--no-plot", "--quiet")
    assert p.returncode == 0, p.stderr
    assert not (out / "seed_ch6_ct.png").exists()
    assert "png" not in json.loads((out / "seed_ch6_ct.json").read_text())["outputs"]
    # snapshots: evenly over the run, first and last rows included
    t = np.arange(101) * 0.01
    assert snapshot_rows(t).tolist() == [0, 25, 50, 75, 100]


def test_a_sweep_spec_and_a_scenario_are_told_apart(tmp_path, capsys):
    """A scenario given to `sweep`, or a sweep spec to `run`: one line saying which it is and
    the command that takes it (not an "unknown key" of the other kind). `validate` checks a
    sweep spec as `sweep` would before running: its base, its axes, every run."""
    spec = ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml"
    assert main(["sweep", str(SEED_FILE), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == (f"error: {SEED_FILE}: this is a scenario, not a sweep spec (run it with `formation-mj run "
                   f"{SEED_FILE}`; a sweep spec names its scenario as `base`)\n"), err
    for command in ("run", "compare", "identify", "tune"):
        extra = ["--params", "controller.gamma", "--objective", "ise"] if command == "tune" else []
        assert main([command, str(spec), "--out", str(tmp_path / "o"), *extra]) == 2
        err = capsys.readouterr().err
        assert err == (f"error: {spec}: this is a sweep spec, not a scenario (run it with `formation-mj sweep "
                       f"{spec}`)\n"), (command, err)
    assert not (tmp_path / "o").exists()
    assert main(["validate", str(spec), str(SEED_FILE)]) == 0
    out = capsys.readouterr().out
    assert f"ok: {spec} (sweep spec estimate_mass_spread: 8 runs of " in out and "ok: " + str(SEED_FILE) in out
    assert main(["validate", str(spec), "--set", "controller.lambda=-1"]) == 2  # the base, checked
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.lambda" in err, err


def test_identify_without_its_extra_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    """The package is not on PyPI: the hint is the README's `pip install -e ".[sysid]"`, with the
    project folder, not a PyPI name that cannot install."""
    import mujoco

    monkeypatch.setitem(sys.modules, "mujoco.sysid", None)  # `from mujoco import sysid` -> ImportError
    monkeypatch.delattr(mujoco, "sysid", raising=False)  # (imported by an earlier test: the attribute is used first)
    code = main(["identify", str(ROOT / "scenarios" / "identify_seed.toml"), "--out", str(tmp_path / "o"),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert f'pip install -e "{ROOT}[sysid]"' in err and "formation-mj[sysid]" not in err, err


def test_mujoco_s_parse_errors_keep_their_reason(tmp_path, capsys):
    """A truncated MJCF: MuJoCo's first line is only "XML parse error 7:"; the line number and
    the reason come from its next line."""
    cut = tmp_path / "cut.xml"
    cut.write_text((ROOT / "assets" / "point_mass.xml").read_text()[:300])
    assert main(["info", str(cut)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not valid MJCF: XML parse error at line " in err, err
    assert not err.rstrip().endswith(":"), err
    bad = tmp_path / "bad.xml"
    bad.write_text('<mujoco><worldbody><body><geom type="sphere" size=".1" foo="1"/></body></worldbody></mujoco>')
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'foo'" in err and "line 1" in err, err


@pytest.mark.parametrize("content", ["this is text, not a recording\n", "hello\n", ""])
def test_view_of_a_file_that_is_not_a_recording_says_so_once(tmp_path, capsys, content):
    """Also a file shorter than the RRD header (which ``rerun rrd verify`` passes as an empty
    stream) or empty: not "truncated"."""
    text = tmp_path / "some.txt"
    text.write_text(content)
    assert main(["view", str(text)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {text}: not a Rerun recording (it does not start with rerun's RRD header; " \
                  "`formation-mj run` writes NAME.rrd)\n", err


def test_a_relative_model_path_is_relative_to_the_scenario_s_folder(tmp_path, monkeypatch, capsys):
    """As the README says, also for `--set agents.model=...` and whatever the current folder holds."""
    (tmp_path / "scen" / "robots").mkdir(parents=True)
    (tmp_path / "work" / "robots").mkdir(parents=True)
    (tmp_path / "scen" / "robots" / "arm.xml").write_text((ROOT / "assets" / "point_mass.xml").read_text())
    (tmp_path / "work" / "robots" / "arm.xml").write_text("<mujoco>not this one</mujoco>")
    scen = tmp_path / "scen" / "five.toml"
    scen.write_text(SEED_FILE.read_text())
    monkeypatch.chdir(tmp_path / "work")
    assert main(["validate", str(scen), "--set", "agents.model=robots/arm.xml"]) == 0, capsys.readouterr().err
    assert "4 x arm.xml" in capsys.readouterr().out


def test_the_run_json_lists_the_overrides_beside_the_file_and_the_resolved_scenario(tmp_path):
    """A run is reproducible from its JSON alone: the file, then what --set changed, in order."""
    out = tmp_path / "runs"
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.3", "--set", "controller.kp=7",
                 "--no-plot", "--no-rerun", "--quiet"]) == 0
    doc = json.loads((out / "seed_ch6_ct.json").read_text())
    assert doc["source"] == str(SEED_FILE) and doc["overrides"] == ["duration=0.3", "controller.kp=7"]
    assert doc["scenario"]["controller"]["kp"] == 7 and doc["scenario"]["duration"] == 0.3
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.3", "--no-plot", "--no-rerun",
                 "--quiet"]) == 0
    assert json.loads((out / "seed_ch6_ct.json").read_text())["overrides"] == ["duration=0.3"]


def test_a_run_says_which_earlier_members_it_removed(tmp_path, capsys):
    """A set in --out is always one run's: a run without a recording removes the earlier run's
    .rrd, and says so on stderr, naming it (nothing is said when nothing was removed, or with
    --quiet)."""
    out = tmp_path / "runs"
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.3", "--no-plot"]) == 0
    assert "note: removed" not in capsys.readouterr().err
    assert (out / "seed_ch6_ct.rrd").exists()
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.3", "--no-rerun", "--no-plot"]) == 0
    err = capsys.readouterr().err
    assert "note: removed seed_ch6_ct.rrd of the earlier seed_ch6_ct run" in err, err
    assert not (out / "seed_ch6_ct.rrd").exists()
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.3", "--no-plot"]) == 0
    capsys.readouterr()
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.3", "--no-rerun", "--no-plot",
                 "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_mujoco_compile_warnings_are_one_line_notes_of_the_file(tmp_path):
    """MuJoCo warns of a deprecated compiler attribute (settotalmass, which dm_control's
    cheetah uses) with a Python UserWarning at compile time; Python's default print names
    formation_mj's source file and line. info, validate and run say it as a note of the agent
    file instead, one line each, and nothing else of the warning leaks."""
    import warnings

    from formation_mj.model.agents import inspect_agent

    agent = tmp_path / "stm.xml"
    agent.write_text(SETTOTALMASS)
    with warnings.catch_warnings(record=True) as leaked:
        warnings.simplefilter("always")
        info = inspect_agent(agent)
    assert not leaked, [str(w.message) for w in leaked]  # (no warning escapes the compile)
    note = ("the agent file uses compiler attribute 'settotalmass', which MuJoCo deprecates (it will be removed "
            "in a future release): scale the masses and densities in the model")
    assert len(info.compile_notes) == 1 and info.compile_notes[0].startswith(note), info.compile_notes
    assert info.total_mass == 3.0  # (still applied: a note, not a refusal)
    scen = tmp_path / "s.toml"
    scen.write_text(SEED_FILE.read_text().replace('model = "point_mass"', 'model = "stm.xml"'))
    p_info = _cli("info", agent)
    p_val = _cli("validate", scen)
    p_run = _cli("run", scen, "--set", "duration=0.05", "--out", tmp_path / "o", "--no-rerun", "--no-plot")
    for p in (p_info, p_val, p_run):
        assert p.returncode == 0, p.stderr
        text = p.stdout + p.stderr
        assert "UserWarning" not in text and "spec.compile()" not in text and "agents.py" not in text, text
    assert f"  note: {note}" in p_info.stdout and p_info.stderr == "", p_info.stderr
    for p in (p_val, p_run):
        lines = [ln for ln in p.stderr.splitlines() if "settotalmass" in ln]
        assert len(lines) == 1 and lines[0].startswith(f"note: {agent}: {note}"), p.stderr
    quiet = _cli("run", scen, "--set", "duration=0.05", "--out", tmp_path / "o", "--no-rerun", "--no-plot",
                 "--quiet")
    assert quiet.returncode == 0 and "settotalmass" not in quiet.stderr, quiet.stderr


def test_log_every_says_which_metrics_are_sampled_at_the_recorded_rows(tmp_path, capsys):
    """With output.log_every = k > 1 the effort and TV(T) are still of every step (the law
    stage's step sums) and the other figures are sampled at one row per k steps: the console and
    the JSON say so in one line; with k = 1 nothing. (At k = 20 the rows alone would count the
    t = 0 force spike as lasting 20 steps: 1.32x the effort of every step.)"""
    base = ["run", str(SEED_FILE), "--set", "duration=2", "--no-rerun", "--no-plot"]
    assert main(base + ["--out", str(tmp_path / "k1")]) == 0
    assert "recorded rows" not in capsys.readouterr().out
    assert main(base + ["--out", str(tmp_path / "k20"), "--set", "output.log_every=20"]) == 0
    out = capsys.readouterr().out
    note = ("effort and TV(T) are of every step; settling times, maxima, bands, RMS and saturation are sampled at "
            "the recorded rows, every 20 steps (0.2 s, output.log_every): a peak between two rows is missed and a "
            "settling time is a row's time; output.log_every = 1 samples them at every step")
    assert f"\n  (note: {note})\n" in out, out
    exact, coarse = (json.loads((tmp_path / d / "seed_ch6_ct.json").read_text())["metrics"] for d in ("k1", "k20"))
    assert coarse["recorded_rows_note"] == note and coarse["recorded_every_steps"] == 20
    assert "recorded_rows_note" not in exact and "recorded_every_steps" not in exact
    assert exact["integrals_from"] == coarse["integrals_from"] == "every step"
    # the same sums in another order (tests/test_metrics_log_every.py: round-off only)
    for key in ("control_effort", "total_variation_T_per_s", "total_variation_Ta_per_s"):
        assert coarse[key] == pytest.approx(exact[key], rel=1e-12, abs=0), key


def test_an_estimate_model_files_compile_warnings_are_the_same_notes(tmp_path):
    """An ``estimate.model`` file is compiled (and checked) as an agent file is: what MuJoCo's
    compiler warned of in it is printed by run and validate as the agent file's notes are, one
    line naming that file, and nothing of Python's warning print leaks."""
    est = tmp_path / "stm.xml"
    est.write_text(SETTOTALMASS)
    note = ("the agent file uses compiler attribute 'settotalmass', which MuJoCo deprecates (it will be removed "
            "in a future release)")
    where = ["--set", f'estimate.model="{est}"']
    p_val = _cli("validate", SEED_FILE, *where)
    p_run = _cli("run", SEED_FILE, *where, "--set", "duration=0.05", "--out", tmp_path / "o", "--no-rerun",
                 "--no-plot")
    for p in (p_val, p_run):
        assert p.returncode == 0, p.stderr
        assert "UserWarning" not in p.stderr and "agents.py" not in p.stderr, p.stderr
        lines = [ln for ln in p.stderr.splitlines() if "settotalmass" in ln]
        assert len(lines) == 1 and lines[0].startswith(f"note: {est}: {note}"), p.stderr
    quiet = _cli("run", SEED_FILE, *where, "--set", "duration=0.05", "--out", tmp_path / "o", "--no-rerun",
                 "--no-plot", "--quiet")
    assert quiet.returncode == 0 and "settotalmass" not in quiet.stderr, quiet.stderr


@pytest.mark.parametrize("name, content, problem", [
    ("text.xml", "just some words <b>", "not an MJCF file: not XML (an agent file is MJCF XML"),
    ("empty.xml", "  \n", "not an MJCF file: the file is empty"),
    ("page.xml", "<?xml version='1.0'?>\n<!-- a page -->\n<html><body/></html>", "its root element is <html>, not <mujoco>"),
    ("arm.urdf", '<robot name="arm"><link name="a"/></robot>', "its root element is <robot>, not <mujoco> (a URDF"),
    ("run.toml", 'name = "x"\nduration = 1\n', "a TOML file, not an agent MJCF file: info describes one agent's"),
    ("folder.xml", None, "is a directory, not a regular file"),
])
def test_info_of_a_file_that_is_no_agent_says_what_it_is_in_one_line(tmp_path, capsys, name, content, problem):
    """Not XML, empty, XML of another root (a web page, a URDF), a scenario, a directory: one
    line naming the argument and what it is, exit 2, nothing on stdout."""
    p = tmp_path / name
    p.mkdir() if content is None else p.write_text(content)
    assert main(["info", str(p)]) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and err.startswith(f"error: {p}: ") and problem in err, err
    assert out == ""


def test_info_of_an_empty_argument_is_not_the_working_directory(capsys):
    assert main(["info", " "]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: AGENT.xml ' ': empty; give an agent MJCF file") and \
        "point_mass" in err, err


def test_an_unnamed_body_is_called_so_in_the_walk_s_problems(tmp_path, capsys):
    """A joint's body without a name was "on body ''": it is the unnamed body and its id."""
    p = tmp_path / "ball.xml"
    p.write_text('<mujoco><worldbody><body><joint name="b" type="ball"/><geom size=".1"/></body></worldbody>'
                 '<actuator><motor joint="b"/></actuator></mujoco>')
    assert main(["info", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "joint 'b' (on the unnamed body 1) is a ball joint" in err, err
    assert "''" not in err


def test_the_wall_time_row_says_it_is_the_simulations():
    """wall_time_s times the step loop only (a run of 7 s can read 0.01): the row says so, in
    run's table and compare's, under the same JSON key; the reproduction's table drops it."""
    import types

    from formation_mj.commands import compare, reproduce
    from formation_mj.sinks.metrics import table

    text = table({"wall_time_s": 0.25, "real_time_factor": 8.0}, "x")
    assert "  simulation wall [s]      0.25" in text.splitlines() and "wall time" not in text
    run = types.SimpleNamespace(variant=types.SimpleNamespace(label="A", name="a"),
                                metrics={"wall_time_s": 0.25, "max_abs_e_L": 1.0})
    md = compare.markdown_table([run])
    assert "| simulation wall [s] | 0.25 |" in md and "wall time" not in md
    assert "simulation wall" not in reproduce.compare_table([run]) and "| max abs e_L | 1 |" in reproduce.compare_table([run])


def test_a_run_that_fails_before_writing_leaves_no_out_folder_of_its_own(tmp_path):
    """`run --out o` that failed before writing anything (here: --video without an OpenGL
    context, refused after --out was checked) left an empty `o/`. The folders this invocation
    created and left empty are removed; a folder that was there before stays."""
    bad_env = {"MUJOCO_GL": "definitely-not-a-backend"}
    out = tmp_path / "new" / "runs"
    p = _cli("run", SEED_FILE, "--out", out, "--set", "duration=0.1", "--video", "--quiet", env=bad_env)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "new").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    p = _cli("run", SEED_FILE, "--out", kept, "--set", "duration=0.1", "--video", "--quiet", env=bad_env)
    assert p.returncode == 2, p.stderr
    assert kept.is_dir() and not any(kept.iterdir())


def test_counts_in_console_lines_agree_with_their_number():
    """ "1 evaluations" (tune), "1 worker processes" (sweep), "1 variants" (compare) and a kick's
    "back below the threshold never later" / "(agents 1)" read as English now."""
    from formation_mj.outputs import counted
    from formation_mj.sinks.metrics import _extra_rows

    assert [counted(n, "evaluation") for n in (0, 1, 2)] == ["0 evaluations", "1 evaluation", "2 evaluations"]
    assert [counted(n, "worker process") for n in (1, 2)] == ["1 worker process", "2 worker processes"]
    assert counted(1, "variant") == "1 variant" and counted(3, "variant") == "3 variants"
    kick = {"time": 5.0, "agents": [2], "peak_error_q": 0.5, "recovery_time_q": None, "peak_error": 1.0,
            "recovery_time": None}
    rows = _extra_rows({"disturbance": {"kicks": [kick]}, "collisions": {"steps": 3, "pairs": [[0, 1]]}})
    assert rows[0].endswith("peak |e_q| 0.5, never back below the threshold (agent 2)"), rows
    assert rows[1].endswith("3 (1 agent pair touched)"), rows
