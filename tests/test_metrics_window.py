"""``[metrics] after`` means the rows at or after that time on the run's time grid.

A recorded time is MuJoCo's accumulated ``d.time``: the seed's row 650 holds 6.499999999999906
for 6.5 s. ``t >= after`` left that row out, so ``after = 6.5`` started the window at 6.51 s.
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_mj
from formation_mj.model.scenario import scenario_from_dict
from formation_mj.sinks import metrics
from conftest import ROOT, seed


@pytest.fixture(scope="module")
def seed_run():
    return formation_mj.run(scenario_from_dict(seed(duration=8.0), base_dir=ROOT / "scenarios"))


def test_the_row_at_a_round_start_time_is_in_the_window(seed_run):
    t = seed_run.t
    k = 650  # 6.5 s at dt = 0.01
    assert t[k] < 6.5, "the test needs a recorded time a few ulps short of the nominal one"
    assert abs(t[k] - 6.5) < 1e-9
    w = metrics.from_time(t, 6.5)
    assert w[k] and not w[k - 1] and w[k:].all() and not w[:k].any()


def test_after_figures_include_that_row(seed_run):
    m = metrics.compute(seed_run, threshold=1e-3, after=6.5)
    e = np.abs(seed_run.e)
    k = 650
    assert m["steady_window_start"] == 6.5
    assert m["max_abs_e_L_after"] == float(e[k:, 0].max())
    assert m["rms_e_after"] == float(np.sqrt(np.mean(seed_run.e[k:] ** 2)))
    band_q = np.abs(seed_run.e_q).reshape(len(seed_run.t), -1).max(axis=1)
    assert m["steady_band_e_q"] == float(band_q[k:].max())


def test_the_tolerance_never_reaches_the_previous_row():
    # rows 1e-9 s apart at t = 1000 s: the 1e-9 relative tolerance (1e-6 s) is capped at a quarter of the spacing
    t = 1000.0 + np.arange(10) * 1e-9
    w = metrics.from_time(t, t[5])
    assert not w[4] and w[5:].all()
    assert metrics.from_time(np.array([0.0, 1.0]), np.inf).tolist() == [False, False]
    assert metrics.from_time(np.array([0.0, 1.0]), -np.inf).tolist() == [True, True]


def test_a_window_of_few_rows_is_short():
    """Short: under 10 rows, or under 1 % of the run's rows, whichever is more (a max over fewer
    is a few samples, or the run's last moments, not a steady level)."""
    t = np.arange(201) * 0.01  # 2 s: 1 % is 2 rows, so 10 rows is the limit
    assert metrics.window_size(t >= t[-9], t) | {"last_20_percent_from": 0} == {
        "rows": 9, "of": 201, "short": True, "last_20_percent_from": 0, "last_20_percent_short": False}
    assert not metrics.window_size(t >= t[-10], t)["short"]
    t = np.arange(2001) * 0.01  # 20 s: 1 % is 20.01 rows
    assert metrics.window_size(t >= t[-20], t)["short"] and not metrics.window_size(t >= t[-21], t)["short"]
    assert metrics.window_size(t >= 16.0, t)["last_20_percent_from"] == pytest.approx(16.0)


def test_a_window_of_one_row_is_warned_with_what_to_do(seed_run):
    """[metrics] after at the last row: the band and 'after' rows are of that one sample; the
    console table says so in one line, and the JSON's metrics carry the flag."""
    m = metrics.compute(seed_run, threshold=1e-3, after=float(seed_run.t[-1]))
    assert m["steady_window_size"]["rows"] == 1 and m["steady_window_size"]["short"]
    warned = [ln for ln in metrics.table(m, "x").splitlines() if "warning" in ln]
    assert len(warned) == 1, warned
    assert warned[0].startswith("  warning: the steady window t >= 8 s ([metrics] after) holds 1 row of 801")
    assert "of that one sample" in warned[0] and "--set metrics.after=6.4" in warned[0]
    assert "an earlier [metrics] after" in warned[0]
    m = metrics.compute(seed_run, threshold=1e-3, after=6.5)  # 151 rows of 801
    assert not m["steady_window_size"]["short"] and "warning" not in metrics.table(m, "x")


def test_a_short_e_q_band_window_is_warned_too():
    """The 'steady band e_q' row is measured from e_q's own settling time (4.09 s in the seed): a
    run that ends a few rows after it (4.12 s: 4 rows of 413) has a band of those rows only, while
    e's steady window (from 3.95 s, 18 rows) is not short. The console says so in one line, the
    JSON's window carries the flag; compare names the variant; with [metrics] after the band's
    window is the steady window, warned once by the steady window's line."""
    from formation_mj.commands import compare

    run = formation_mj.run(scenario_from_dict(seed(duration=4.12), base_dir=ROOT / "scenarios"))
    m = metrics.compute(run, threshold=1e-3)
    w = m["steady_band_e_q_window"]
    assert w["rule"] == "settling_time_e_q" and w["start"] == m["settling_time_e_q"]
    k = int(np.flatnonzero(metrics.from_time(run.t, w["start"]))[0])
    assert (w["rows"], w["of"], w["short"]) == (len(run.t) - k, len(run.t), True) and w["rows"] < 10
    assert not m["steady_window_size"]["short"]
    warned = [ln for ln in metrics.table(m, "x").splitlines() if "warning" in ln]
    assert len(warned) == 1 and warned[0].startswith(
        f"  warning: the e_q band's window t >= {w['start']:.4g} s (e_q's own settling time) holds {w['rows']} rows "
        f"of {len(run.t)}: the steady band e_q is of those rows only"), warned
    assert f"--set metrics.after={w['last_20_percent_from']:.3g}" in warned[0]
    fake = type("R", (), {"metrics": m, "variant": type("V", (), {"name": "ct"})()})()
    assert [ln for ln in compare.short_window_lines([fake]) if "e_q band" in ln] == [
        metrics.short_band_e_q_text(m, runs="ct")]
    assert " of 413 in ct: " in metrics.short_band_e_q_text(m, runs="ct")
    # 8 s: e_q settles at 4.09 s with 392 rows to go: no warning
    assert not metrics.compute(formation_mj.run(scenario_from_dict(seed(duration=8.0), base_dir=ROOT / "scenarios")),
                               threshold=1e-3)["steady_band_e_q_window"]["short"]
    late = metrics.compute(run, threshold=1e-3, after=float(run.t[-2]))  # 2 rows: the steady window's line only
    lines = [ln for ln in metrics.table(late, "x").splitlines() if "warning" in ln]
    assert len(lines) == 1 and "the steady window" in lines[0]


def test_a_run_of_too_few_rows_is_told_to_record_more_not_to_move_the_window(tmp_path):
    """duration = 2 with output.log_every = 100 records 3 rows: the warning advised --set
    metrics.after=1.6, the last 20 %, and following it gave the same warning (that window holds
    1 row too). When even the last 20 % is short, the advice is more rows or a longer run; a run of
    enough rows still gets the [metrics] after advice (test above)."""
    from conftest import cli

    args = ("run", ROOT / "scenarios" / "seed_ch6_ct.toml", "--set", "duration=2", "--set", "output.log_every=100",
            "--no-rerun", "--no-plot")
    for extra in ((), ("--set", "metrics.after=1.6")):  # as run, then following the old advice
        p = cli(*args, *extra, "--out", tmp_path)
        assert p.returncode == 0, p.stderr
        warned = [ln for ln in p.stdout.splitlines() if "warning: the steady window" in ln]
        assert len(warned) == 1, p.stdout
        assert "of 3:" in warned[0] and "metrics.after=" not in warned[0], warned[0]
        assert "records only 3 rows" in warned[0] and "a smaller output.log_every" in warned[0], warned[0]
    t = np.arange(3) * 1.0
    size = metrics.window_size(t >= 2.0, t)
    assert size["short"] and size["last_20_percent_short"]
    t = np.arange(51) * 0.04  # 51 rows: the last 20 % holds 11, not short, so moving the window helps
    assert not metrics.window_size(t >= 1.6, t)["last_20_percent_short"]
