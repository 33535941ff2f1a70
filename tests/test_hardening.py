"""Regression tests of issue 14: hostile inputs and faults against the command line.

Each test names the defect it guards (1-10 of the issue). The commands run in this process
(``cli.main``) where a hang cannot happen any more, and in a subprocess where the point is a
signal, a hang or a traceback; waits are on conditions (a file appears, a line is printed),
with generous bounds for a loaded two-core machine.
"""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from formation_mj import outputs
from formation_mj.commands.cli import main
from test_cli import _line_matching
from conftest import ROOT, cli, seed
from test_validation import dumps

SEED_FILE = ROOT / "scenarios" / "seed_ch6_ct.toml"
SHORT = ["--set", "duration=0.5", "--quiet", "--no-rerun", "--no-plot"]


def _tree(path: Path) -> dict:
    """Every entry under ``path`` (names -> bytes for files), to compare before and after."""
    out = {}
    for p in sorted(path.rglob("*")):
        out[str(p.relative_to(path))] = p.read_bytes() if p.is_file() and not p.is_symlink() else None
    return out


def _write(tmp_path: Path, name: str, data: dict) -> Path:
    path = tmp_path / name
    path.write_text(dumps(data))
    return path


# ----------------------------------------------------------------------------- 1: writes outside --out
@pytest.mark.parametrize("relative", [False, True])
def test_1_tune_with_a_path_as_name_writes_nothing_anywhere(tmp_path, monkeypatch, capsys, relative):
    text = SEED_FILE.read_text()
    text = re.sub(r'(?m)^name = .*$', 'name = "/../../../../../../../../../../ESCAPED"\nfoo = 1.0', text)
    work = tmp_path / "work"
    (work / "o5").mkdir(parents=True)
    (work / "evil.toml").write_text(text)
    monkeypatch.chdir(work)
    before = _tree(tmp_path)
    out = "o5" if relative else str(work / "o5")
    code = main(["tune", "evil.toml", "--params", "foo", "--objective", "ise", "--budget", "7", "--out", out])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert _tree(tmp_path) == before
    assert not Path("/ESCAPED.tune.json").exists() and not Path("/ESCAPED.tune.png").exists()


def test_1_tune_validates_the_name_even_when_the_tuned_key_is_unstable(tmp_path, capsys):
    # kp = 1e6 is unstable at this timestep (the tuned key fails): the bad name must still be caught
    path = _write(tmp_path, "x.toml", seed(name="../up", controller={"kp": 1e6, "kv": 5.0}))
    code = main(["tune", str(path), "--params", "controller.kp", "--objective", "ise", "--budget", "7",
                 "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "name:" in err and "file stem" in err, err
    assert not (tmp_path / "o").exists() and not (tmp_path.parent / "up.tune.json").exists()


@pytest.mark.parametrize("missing", ["name", "duration"])
def test_1_tune_without_name_or_duration_is_a_one_line_error(tmp_path, capsys, missing):
    data = seed()
    del data[missing]
    path = _write(tmp_path, "x.toml", data)
    code = main(["tune", str(path), "--params", "controller.kp", "--objective", "ise", "--budget", "7",
                 "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and f"{missing}: missing" in err and "Traceback" not in err, err


def test_1_output_paths_are_built_from_checked_stems_only(tmp_path):
    for bad in ("../x", "/abs", "a/b", "x\n", ".", "..", "", "a\0b", "é"):
        with pytest.raises(Exception) as exc:
            outputs.OutputSet(tmp_path, bad, (".json",))
        assert "name" in str(exc.value)
    s = outputs.OutputSet(tmp_path, "ok", (".json",))
    assert s.final(".json") == tmp_path / "ok.json"
    with pytest.raises(ValueError):
        s.final("/../../x")  # only declared members


# ----------------------------------------------------------------------------- 3: FIFO / devices
def test_3_fifo_and_devices_are_refused_by_every_command(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    agent_fifo = tmp_path / "agent.xml"
    os.mkfifo(agent_fifo)
    with_agent = _write(tmp_path, "a.toml", seed(agents={"model": str(agent_fifo)}))
    spec = tmp_path / "s.sweep.toml"
    spec.write_text(f'base = "{fifo}"\n[[axes]]\nkey = "controller.kp"\nvalues = [1.0]\n')
    script = f"""
import sys
from formation_mj.commands.cli import main
out = {str(tmp_path / 'o')!r}
cases = [["validate", {str(fifo)!r}], ["validate", "/dev/zero"], ["run", {str(fifo)!r}, "--out", out],
         ["run", "/dev/zero", "--out", out], ["validate", {str(with_agent)!r}], ["info", {str(agent_fifo)!r}],
         ["compare", {str(fifo)!r}, "--out", out], ["sweep", {str(spec)!r}, "--out", out],
         ["tune", {str(fifo)!r}, "--params", "controller.kp", "--objective", "ise", "--out", out],
         ["identify", {str(fifo)!r}, "--out", out], ["validate", {str(tmp_path)!r}]]
print([main(c) for c in cases])
"""
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=240)
    codes = json.loads(p.stdout.strip().splitlines()[-1])
    assert codes == [2] * len(codes), p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == len(codes) and "Traceback" not in p.stderr, p.stderr
    assert sum("FIFO" in ln for ln in lines) == 8 and sum("character device" in ln for ln in lines) == 2
    assert "is a directory, not a regular file" in lines[-1]
    assert not (tmp_path / "o").exists()


def test_3_size_cap(tmp_path, monkeypatch, capsys):
    from formation_mj import inputs

    big = _write(tmp_path, "big.toml", seed())
    monkeypatch.setattr(inputs, "MAX_TEXT_BYTES", 100)
    monkeypatch.setattr(inputs.read_regular, "__kwdefaults__", {"limit": 100})
    assert main(["validate", str(big)]) == 2
    assert "larger than" in capsys.readouterr().err


# ----------------------------------------------------------------------------- 4: one consistent set
def test_4_a_set_is_replaced_as_a_whole(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "seed_ch6_ct.mp4").write_bytes(b"from an earlier run with --video")
    (out / "seed_ch6_ct.rrd").write_bytes(b"from an earlier run")
    assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT]) == 0
    assert sorted(os.listdir(out)) == ["seed_ch6_ct.json", "seed_ch6_ct.npz"]  # no stale members, no temporaries
    doc = json.loads((out / "seed_ch6_ct.json").read_text())
    assert re.fullmatch(r"[0-9a-f]{32}", doc["run_id"])
    assert set(doc["outputs"]) == {"npz", "json"}


def test_4_a_second_writer_of_the_same_set_refuses_before_running(tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "seed_ch6_ct.json").write_text("A's")
    lock = outputs._Lock(out, "seed_ch6_ct")
    assert lock.try_acquire()  # as a concurrent process holding the set would
    import formation_mj.simulation.runner as runner

    monkeypatch.setattr(runner, "run", lambda *a, **k: pytest.fail("ran although the set is locked"))
    try:
        assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT]) == 2
    finally:
        lock.release()
    err = capsys.readouterr().err
    assert "another formation-mj process" in err and f"pid {os.getpid()}" in err and err.count("\n") == 1
    assert sorted(os.listdir(out)) == ["seed_ch6_ct.json"] and (out / "seed_ch6_ct.json").read_text() == "A's"


def test_4_concurrent_runs_into_one_set_leave_one_run_s_files(tmp_path):
    out = tmp_path / "o"
    procs = [subprocess.Popen([sys.executable, "-m", "formation_mj", "run", str(SEED_FILE), "--out", str(out),
                               "--set", f"duration={d}", "--quiet", "--no-rerun", "--no-plot"], stderr=subprocess.PIPE,
                              text=True)
             for d in (1, 2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    assert sorted(code for code, _ in results) in ([0, 0], [0, 2]), results
    for code, err in results:
        assert "Traceback" not in err
        if code == 2:
            assert "another formation-mj process" in err
    doc = json.loads((out / "seed_ch6_ct.json").read_text())
    with np.load(out / "seed_ch6_ct.npz") as z:
        assert z["t"][-1] == pytest.approx(doc["scenario"]["duration"])  # npz and json of the same run
    assert sorted(os.listdir(out)) == ["seed_ch6_ct.json", "seed_ch6_ct.npz"]


_KILL_IN_COMMIT = """
import os, sys
from pathlib import Path
from formation_mj import outputs
out = Path(sys.argv[1])
real = os.replace
calls = []
def replace(src, dst):
    real(src, dst)
    calls.append(dst)
    if len(calls) == 1:
        os._exit(9)  # as a SIGKILL between two renames
outputs.os.replace = replace
with outputs.OutputSet(out, "x", (".npz", ".json")) as s:
    s.write(".npz", lambda p: p.write_text("new npz " + s.run_id))
    s.write(".json", lambda p: p.write_text("new json " + s.run_id))
"""


def test_4_a_commit_cut_by_a_kill_is_completed_by_the_next_command(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "x.npz").write_text("old npz")
    (out / "x.json").write_text("old json")
    p = subprocess.run([sys.executable, "-c", _KILL_IN_COMMIT, str(out)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 9, p.stderr
    assert (out / ".x.fmj-commit").is_dir()  # decided, half applied
    with outputs.OutputSet(out, "other", (".json",)):  # any later command in this directory
        pass
    npz, js = (out / "x.npz").read_text(), (out / "x.json").read_text()
    assert npz.startswith("new npz") and js.startswith("new json") and npz.split()[-1] == js.split()[-1]
    assert sorted(os.listdir(out)) == ["x.json", "x.npz"]


# ----------------------------------------------------------------------------- 5: write failures
def test_5_a_full_disk_is_one_line_and_keeps_the_earlier_set(tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT]) == 0
    before = _tree(out)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez", full)
    capsys.readouterr()
    assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT, "--set", "duration=1"]) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and err.count("\n") == 1 and "Traceback" not in err, err
    assert _tree(out) == before


def test_5_an_unwritable_out_is_refused_before_running(tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    out.mkdir()
    import formation_mj.simulation.runner as runner

    def read_only(*a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(outputs.tempfile, "mkstemp", read_only)
    monkeypatch.setattr(runner, "run", lambda *a, **k: pytest.fail("ran into an unwritable directory"))
    for argv in (["run", str(SEED_FILE)], ["compare", str(ROOT / "scenarios" / "seed_ch6_compare.toml")],
                 ["identify", str(ROOT / "scenarios" / "identify_seed.toml")],
                 ["tune", str(SEED_FILE), "--params", "controller.kp", "--objective", "ise"],
                 ["sweep", str(ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml")]):
        assert main([*argv, "--out", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert "not writable (Read-only file system)" in err and err.count("\n") == 1, err
    assert os.listdir(out) == []


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to ignore the permission bits")
def test_5_a_read_only_directory_as_root_still_works_or_fails_cleanly(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    out.chmod(0o555)
    p = cli("run", SEED_FILE, "--out", out, *SHORT)
    assert p.returncode in (0, 2) and "Traceback" not in p.stderr


def test_5_long_names_fail_validate_not_run(tmp_path, capsys):
    long = "n" * 250
    assert main(["validate", str(SEED_FILE), "--set", f"name={long}"]) == 2
    err = capsys.readouterr().err
    assert "too long" in err and err.count("\n") == 1
    with pytest.raises(outputs.FormationError, match="more than the file system allows"):
        outputs.check_fits(tmp_path, ["x" * 300])


# ----------------------------------------------------------------------------- 6: Ctrl-C stops a sweep
def test_6_ctrl_c_stops_a_sweep_and_keeps_the_finished_rows(tmp_path):
    spec = tmp_path / "s.sweep.toml"
    spec.write_text(f'name = "s"\nbase = "{SEED_FILE}"\nset = ["duration=200", "output.log_every=100"]\n'
                    '[[axes]]\nkey = "controller.kp"\nvalues = [8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0, '
                    '16.0, 17.0, 18.0, 19.0]\n')
    out = tmp_path / "o"
    out.mkdir()
    (out / "s.sweep.json").write_text("an earlier complete sweep")  # (stands for one: nothing reads it)
    proc = subprocess.Popen([sys.executable, "-m", "formation_mj", "sweep", str(spec), "--out", str(out),
                             "--workers", "2"], stderr=subprocess.PIPE, text=True)
    lines, first = [], threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            if "[1/12]" in line:
                first.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    assert first.wait(240), "".join(lines)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    code = proc.wait(timeout=120)
    took = time.monotonic() - t0
    reader.join(10)
    err = "".join(lines)
    assert code == 130 and "Traceback" not in err, err
    assert took < 30, took  # about a second here when idle; the bound is for a loaded machine
    # the finished rows are the partial set s.partial.sweep.*; the earlier set is untouched
    assert (out / "s.sweep.json").read_text() == "an earlier complete sweep"
    assert f"are in {out / 's.partial.sweep.json'}" in err, err
    doc = json.loads((out / "s.partial.sweep.json").read_text())
    assert doc["interrupted"] is True and doc["planned_runs"] == 12 and 1 <= doc["finished_runs"] < 12
    assert len(doc["runs"]) == doc["finished_runs"]
    csv_rows = (out / "s.partial.sweep.csv").read_text().strip().splitlines()
    assert len(csv_rows) == 1 + doc["finished_runs"]


def test_6_ctrl_c_stops_a_tune_with_workers_and_keeps_the_finished_evaluations(tmp_path):
    """`tune --workers 2`: its workers leave Ctrl-C to the parent, which terminates them at once
    and writes the evaluations that finished (marked interrupted, no tuned scenario: an
    interrupted search has no result), exit 130."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "seed_ch6_ct.tuned.toml").write_text("# an earlier tuned scenario\n")  # (must survive)
    proc = subprocess.Popen([sys.executable, "-m", "formation_mj", "tune", str(SEED_FILE), "--params",
                             "controller.kp", "--objective", "ise", "--budget", "40", "--workers", "2",
                             "--set", "duration=100", "--set", "output.log_every=100", "--out", str(out)],
                            stderr=subprocess.PIPE, text=True)
    lines, first = [], threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            if "[1/" in line:  # the starting point is evaluated: the pool's first generation is running
                first.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    assert first.wait(240), "".join(lines)
    proc.send_signal(signal.SIGINT)  # the parent only: the workers must not need their own
    code = proc.wait(timeout=120)
    reader.join(10)
    err = "".join(lines)
    assert code == 130 and "Traceback" not in err and "interrupted after" in err, err
    doc = json.loads((out / "seed_ch6_ct.partial.tune.json").read_text())
    assert doc["interrupted"] is True and 1 <= len(doc["history"]) < 40
    assert [e["eval"] for e in doc["history"]] == list(range(len(doc["history"])))
    assert all(e["objective"] is not None for e in doc["history"])
    assert not (out / "seed_ch6_ct.partial.tuned.toml").exists()
    assert (out / "seed_ch6_ct.tuned.toml").read_text() == "# an earlier tuned scenario\n"


def test_7_tune_memory_check_counts_the_workers(monkeypatch, tmp_path, capsys):
    """--workers N runs N evaluations at once: the memory estimate must fit N times."""
    from formation_mj.simulation import memory
    from formation_mj.model.scenario import load_scenario

    need = memory.memory_estimate(load_scenario(SEED_FILE, ["duration=100"]))
    monkeypatch.setattr(memory, "available_memory", lambda: int(need * 1.5))
    argv = ["tune", str(SEED_FILE), "--params", "controller.kp", "--objective", "ise", "--budget", "7",
            "--set", "duration=100", "--quiet"]
    assert main(argv + ["--workers", "2", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "2 runs at once" in err and "--workers" in err and err.count("\n") == 1, err
    assert not (tmp_path / "a").exists()
    assert main(argv + ["--workers", "1", "--out", str(tmp_path / "b")]) == 0, capsys.readouterr().err


# ----------------------------------------------------------------------------- 7: sizes
def test_7_a_run_that_cannot_fit_is_refused_with_a_hint(capsys):
    code = main(["validate", str(ROOT / "scenarios" / "swarm_1000.toml"), "--set", "duration=500000"])
    err = capsys.readouterr().err
    assert code == 2 and "GiB" in err and "output.log_every" in err and err.count("\n") == 1, err


def test_7_identify_duration_too_long(tmp_path, capsys):
    code = main(["identify", str(ROOT / "scenarios" / "identify_seed.toml"), "--duration", "1e9",
                 "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "GiB" in err and "--duration" in err, err
    assert not (tmp_path / "o").exists()


def test_7_sweep_size_is_capped_before_any_run_is_built(tmp_path, capsys):
    from formation_mj.commands import sweep

    values = ", ".join(str(float(k)) for k in range(1, 1001))
    spec = tmp_path / "big.sweep.toml"
    spec.write_text(f'base = "{SEED_FILE}"\n[[axes]]\nkey = "controller.kp"\nvalues = [{values}]\n'
                    f'[[axes]]\nkey = "controller.kv"\nvalues = [{values}]\n')
    t0 = time.monotonic()
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    assert time.monotonic() - t0 < 60  # refused from the axes' lengths, not after validating 10^6 runs
    err = capsys.readouterr().err
    assert "1,000,000 runs" in err and "--max-runs" in err
    assert sweep.check_size(sweep.load_spec(spec), max_runs=10**6) == 10**6  # the flag lifts the cap


# ----------------------------------------------------------------------------- 8, 9: numbers
@pytest.mark.parametrize("overrides, key", [
    (["sim.control_period=1e308"], "sim.control_period"),
    (["sim.control=sampled", "sim.control_period=1e300"], "sim.control_period"),
    (["sensing={rate=100,delay=1e308}"], "sensing.delay"),
    (["sensing={rate=1e-300}"], "sensing.rate"),
    (["sensing={rate=100,delay=60}"], "sensing.delay"),  # longer than the 50 s run
    (["controller.kp=1e200"], "controller.kp"),
    (["controller.kp=nan"], "controller.kp"),
    (["duration=nan"], "duration"),
    (["seed=1e400"], "seed"),
    (["seed=99999999999999999999999"], "seed"),
    ([r'name="abc\n"'], "name"),  # (a TOML escape: the name ends in a newline)
])
def test_8_9_numbers_are_finite_and_in_range(capsys, overrides, key):
    argv = ["validate", str(SEED_FILE)]
    for o in overrides:
        argv += ["--set", o]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f": {key}:" in err and err.count("\n") == 1 and "Traceback" not in err, err


@pytest.mark.parametrize("args, fragment", [
    (["--seed", "-1"], "--seed"),
    (["--set", "identify.force=1e308"], "identify.force"),
])
def test_8_identify_bad_numbers(tmp_path, capsys, args, fragment):
    code = main(["identify", str(ROOT / "scenarios" / "identify_seed.toml"), *args, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and err.count("\n") == 1, err


def test_9_a_nan_gear_is_not_usable(tmp_path, capsys):
    text = (ROOT / "assets" / "point_mass.xml").read_text()
    bad = tmp_path / "nan.xml"
    bad.write_text(re.sub(r'gear="[^"]*"', 'gear="nan"', text) if 'gear="' in text
                   else text.replace("<motor ", '<motor gear="nan" '))
    cwd_before = sorted(os.listdir())
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "NaN" in err and err.count("\n") == 1, err
    assert sorted(os.listdir()) == cwd_before  # no MUJOCO_LOG.TXT in the working directory
    from formation_mj.model.agents import _check_finite
    from formation_mj.errors import ModelError
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(ROOT / "assets" / "point_mass.xml"))
    model.actuator_gear[0, 0] = np.nan  # (what the parse check catches first, the compiled check catches too)
    with pytest.raises(ModelError, match="not a finite number"):
        _check_finite(model, bad)


def test_9_objective_weights_must_be_finite(tmp_path, capsys):
    code = main(["tune", str(SEED_FILE), "--params", "controller.kp", "--objective", "1e999*ise",
                 "--out", str(tmp_path / "o")])
    assert code == 2 and "not a finite number" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_9_view_refuses_what_is_not_a_recording(tmp_path, capsys):
    text = tmp_path / "x.rrd"
    text.write_text("plain text\n")
    assert main(["view", str(text), "--web"]) == 2
    assert "Rerun recording" in capsys.readouterr().err
    out = tmp_path / "o"
    assert main(["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.5", "--quiet"]) == 0
    data = (out / "seed_ch6_ct.rrd").read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["view", str(cut), "--web"]) == 2
    assert "Rerun recording" in capsys.readouterr().err
    os.mkfifo(tmp_path / "p.rrd")
    assert main(["view", str(tmp_path / "p.rrd")]) == 2
    assert "FIFO" in capsys.readouterr().err


# ----------------------------------------------------------------------------- 10: temporary files
def test_10_planted_symlinks_are_never_followed(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    victim = tmp_path / "victim"
    victim.write_text("precious")
    (out / "seed_ch6_ct.json").symlink_to(victim)
    for pid in range(os.getpid() - 50, os.getpid() + 50):  # every name the old code could have used
        (out / f".seed_ch6_ct.tmp-{pid}.npz").symlink_to(victim)
    assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT]) == 0
    assert victim.read_text() == "precious"
    assert (out / "seed_ch6_ct.json").is_file() and not (out / "seed_ch6_ct.json").is_symlink()
    (out / ".seed_ch6_ct.lock").symlink_to(victim)
    assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT]) == 2
    assert victim.read_text() == "precious"


def test_10_leftovers_of_dead_runs_are_removed(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    (out / f".seed_ch6_ct.tmp-{dead}.npz").write_bytes(b"\0" * 1000)
    (out / f".other.tmp-{dead}.rrd").write_bytes(b"\0" * 1000)
    stale = out / ".gone.fmj-abcd1234"
    stale.mkdir()
    (stale / ".stem").write_text("gone")
    (stale / "gone.npz").write_bytes(b"\0" * 1000)
    (out / "keep.txt").write_text("not ours")
    assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT]) == 0
    assert sorted(os.listdir(out)) == ["keep.txt", "seed_ch6_ct.json", "seed_ch6_ct.npz"]


def test_10_sigterm_is_handled_as_ctrl_c(tmp_path):
    """SIGTERM stops a run as Ctrl-C does; its steps go to NAME.partial.*, and the earlier
    complete set NAME.* stays byte for byte as it was."""
    out = tmp_path / "o"
    assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT[:-1]]) == 0  # an earlier set, with .png
    earlier = _tree(out)
    assert sorted(earlier) == ["seed_ch6_ct.json", "seed_ch6_ct.npz", "seed_ch6_ct.png"]
    proc = subprocess.Popen([sys.executable, "-m", "formation_mj", "run", str(SEED_FILE), "--out", str(out),
                             "--set", "duration=20000", "--set", "output.log_every=50", "--no-plot"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    # stderr is a pipe: the run logs a line at each tenth of its steps; SIGTERM after the first
    first = _line_matching(proc.stderr, "simulating", timeout=300)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=180)
    err = first + err
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: seed_ch6_ct: interrupted at t = ") and f"{out}/seed_ch6_ct.partial.*" in last
    # the log's lines count the steps done: no "100 %" for a run that stopped at about 10 %
    assert "(100 %)" not in err, err
    doc = json.loads((out / "seed_ch6_ct.partial.json").read_text())
    assert doc["metrics"]["interrupted"] is True
    assert doc["outputs"]["npz"] == str(out / "seed_ch6_ct.partial.npz")
    assert {k: v for k, v in _tree(out).items() if ".partial." not in k} == earlier
    assert sorted(k for k in _tree(out) if ".partial." in k) == [
        "seed_ch6_ct.partial.json", "seed_ch6_ct.partial.npz", "seed_ch6_ct.partial.rrd"]
    # a later complete run replaces the set and removes the stale partial one
    assert main(["run", str(SEED_FILE), "--out", str(out), *SHORT]) == 0
    assert sorted(os.listdir(out)) == ["seed_ch6_ct.json", "seed_ch6_ct.npz"]


def test_10_an_interrupted_run_writes_a_partial_set_beside_the_earlier_one(tmp_path):
    """OutputSet.divert_to_partial: the earlier complete set (with a member, .mp4, the partial
    run does not write) is untouched; a second partial run replaces the first partial set
    whole; a complete set removes the partial one."""
    out = tmp_path / "o"
    sfx = (".npz", ".mp4", ".json")
    with outputs.OutputSet(out, "five", sfx) as outs:
        for s in sfx:
            outs.write(s, lambda p, s=s: p.write_text(f"complete {s}"))
    earlier = _tree(out)
    with outputs.OutputSet(out, "five", sfx) as outs:
        outs.divert_to_partial()
        assert outs.partial and outs.final(".json") == out / "five.partial.json"
        outs.write(".npz", lambda p: p.write_text("partial 1"))
        outs.write(".mp4", lambda p: p.write_text("partial 1"))
    with outputs.OutputSet(out, "five", sfx) as outs:
        outs.divert_to_partial()
        outs.write(".npz", lambda p: p.write_text("partial 2"))
    tree = _tree(out)
    assert {k: v for k, v in tree.items() if ".partial." not in k} == earlier
    assert {k: v for k, v in tree.items() if ".partial." in k} == {"five.partial.npz": b"partial 2"}
    with outputs.OutputSet(out, "five", sfx) as outs:  # a member staged before the diversion goes with it
        outs.write(".npz", lambda p: p.write_text("partial 3"))
        outs.divert_to_partial()
        outs.write(".json", lambda p: p.write_text("partial 3"))
        assert outs.written == {".npz": out / "five.partial.npz", ".json": out / "five.partial.json"}
    tree = _tree(out)
    assert {k: v for k, v in tree.items() if ".partial." not in k} == earlier
    assert {k: v for k, v in tree.items() if ".partial." in k} == {"five.partial.npz": b"partial 3",
                                                                   "five.partial.json": b"partial 3"}
    with outputs.OutputSet(out, "five", sfx) as outs:
        outs.write(".npz", lambda p: p.write_text("new"))
    assert _tree(out) == {"five.npz": b"new"}


def _partial_set(out, stem, suffixes, sizes: dict) -> None:
    """An interrupted command's NAME.partial.* set, as OutputSet writes one (sizes in bytes; a
    directory member holds one file of its size)."""
    with outputs.OutputSet(out, stem, suffixes) as outs:
        outs.divert_to_partial()
        for s, size in sizes.items():
            if s == ".runs":
                (outs.add_dir(s) / "x_0.npz").write_bytes(b"\0" * size)
            else:
                outs.write(s, lambda p, size=size: p.write_bytes(b"\0" * size))


@pytest.mark.parametrize("command", ["run", "sweep", "tune"])
def test_10_a_complete_set_that_removes_a_partial_one_says_so(command, tmp_path, capsys):
    """A complete run (sweep, tune) removes an earlier interrupted one's NAME.partial.* (45 MB
    in a walkthrough, silently): one note names the files and their size, as the removal of a
    stale .rrd is noted; --quiet prints none."""
    from formation_mj.commands import sweep, tune
    from formation_mj.commands.cli import RUN_SUFFIXES

    out = tmp_path / "o"
    if command == "run":
        stem, suffixes, sizes, what = "seed_ch6_ct", RUN_SUFFIXES, {".npz": 1_500_000, ".json": 500_000}, "run"
        args = ["run", str(SEED_FILE), "--out", str(out), "--set", "duration=0.1", "--no-rerun", "--no-plot"]
    elif command == "sweep":
        spec = tmp_path / "pt.toml"
        spec.write_text(f'base = "{SEED_FILE}"\nset = ["duration=0.1"]\n[[axes]]\nkey = "controller.kp"\n'
                        'values = [10.0]\n')
        stem, suffixes, what = "pt", sweep.SUFFIXES, "sweep"
        sizes = {".sweep.json": 1_000_000, ".runs": 1_000_000}
        args = ["sweep", str(spec), "--out", str(out), "--workers", "1"]
    else:
        stem, suffixes, sizes, what = "seed_ch6_ct", tune.SUFFIXES, {".tune.json": 2_000_000}, "tune"
        args = ["tune", str(SEED_FILE), "--params", "controller.kp", "--objective", "ise", "--budget", "7",
                "--set", "duration=0.2", "--out", str(out)]  # (at 0.1 s the .tune.png's layout warns: left alone)
    names = [f"{stem}.partial{s}" + ("/" if s == ".runs" else "") for s in suffixes if s in sizes]
    _partial_set(out, stem, suffixes, sizes)
    capsys.readouterr()
    assert main(args) == 0
    notes = [ln for ln in capsys.readouterr().err.splitlines() if ".partial" in ln]
    assert notes == [f"note: removed {', '.join(names)} (2 MB) of an earlier interrupted {stem} {what} from {out}: "
                     f"this complete {what} replaces {'it' if len(names) == 1 else 'them'}"], notes
    assert not [p for p in os.listdir(out) if ".partial" in p]
    _partial_set(out, stem, suffixes, sizes)
    assert main([*args, "--quiet"]) == 0
    assert ".partial" not in capsys.readouterr().err and not [p for p in os.listdir(out) if ".partial" in p]


@pytest.mark.parametrize("name, fragment", [
    (".", "starts with '.'"), ("..", "starts with '.'"), ("-rf", "starts with '-'"), (".hidden", "starts with '.'"),
    ("a/b", "contains '/'"), ("run.partial", "ends with '.partial'"), ("", "is empty")])
def test_10_a_bad_name_says_what_is_wrong(name, fragment, capsys):
    assert main(["validate", str(SEED_FILE), "--set", f"name={json.dumps(name)}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "name" in err and fragment in err, err


# ----------------------------------------------------------------------------- 2: Ray address
def test_2_an_unreachable_ray_address_fails_within_the_timeout(tmp_path):
    t0 = time.monotonic()
    p = cli("sweep", ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml", "--out", tmp_path / "o",
            "--ray", "127.0.0.1:1", "--ray-timeout", "3", timeout=120)
    assert time.monotonic() - t0 < 100
    assert p.returncode == 2 and "--ray 127.0.0.1:1: cannot reach Ray within 3 s" in p.stderr, p.stderr
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()


def test_7_sweep_runs_at_once_must_fit_in_memory(tmp_path, monkeypatch, capsys):
    import formation_mj.simulation.memory as memory
    import formation_mj.simulation.runner as runner

    monkeypatch.setattr(memory, "available_memory", lambda: 2**20)  # 1 MiB: less than one run's arrays
    monkeypatch.setattr(runner, "run", lambda *a, **k: pytest.fail("ran although it cannot fit"))
    out = tmp_path / "o"
    code = main(["sweep", str(ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml"), "--out", str(out),
                 "--workers", "2", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "2 runs at once need about" in err and "--workers" in err, err
    assert not out.exists() or os.listdir(out) == []


def test_the_ctrl_c_tests_start_their_processes_with_sigint_at_its_default():
    """What the Ctrl-C tests above rely on: a process they start handles SIGINT (conftest gives
    the suite a handler when it was started with SIGINT ignored, as a background job is)."""
    out = subprocess.run([sys.executable, "-c", "import signal; print(signal.getsignal(signal.SIGINT).__name__)"],
                         capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "default_int_handler", out.stdout + out.stderr
