"""'steady band e_q' has one meaning: max |e_q| from e_q's own settling time (the scenario's
``[metrics] after`` when it sets one; the last 20 % of the run when e_q never settles), in
``run``, ``compare``, ``sweep`` and ``tune`` alike; the console header says which window each
row is measured in, and the header's numbers are those of the computation."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import formation_mj
from formation_mj.commands import compare
from formation_mj.model.scenario import scenario_from_dict
from formation_mj.sinks import metrics
from conftest import ROOT, cli, seed

COMPARE = ROOT / "scenarios" / "seed_ch6_compare.toml"


def _header_start(text: str, pattern: str) -> float:
    match = re.search(pattern + r" t >= ([0-9.e+-]+) s", text)
    assert match, (pattern, text)
    return float(match.group(1))


def _max_from(result, start: float) -> float:
    """max |e_q| over the rows from ``start`` as printed (4 significant digits; a recorded t is
    k * dt in floating point, 3.9499999999999997 for 3.95): from the first row after
    start - dt / 4 (the rows are 0.01 s apart, the printing error below 5e-4 s here)."""
    dt = result.t[1] - result.t[0]
    return float(np.abs(result.e_q[result.t >= start - 0.25 * dt]).max())


@pytest.fixture(scope="module")
def seed_run():
    return formation_mj.run(scenario_from_dict(seed(duration=8.0), base_dir=ROOT / "scenarios"))


@pytest.mark.parametrize("options, rule", [({}, "e_q's own settling time"),
                                           ({"after": 6.505}, "[metrics] after"),
                                           ({"threshold": 1e-14}, "e_q never settles: the last 20 % of the run")])
def test_the_console_header_says_where_each_row_is_measured(seed_run, options, rule):
    """The run's table: the steady window's start is that of the 'after' rows, and the band
    line's start is that of 'steady band e_q' (its own settling time for the seed: 4.09 s while
    the law's error settles at 3.95 s), recomputed here from e_q itself."""
    m = metrics.compute(seed_run, **options)
    text = metrics.table(m, "seed")
    window = _header_start(text, "steady window:")
    band = _header_start(text, re.escape("steady band e_q = max |e_q| for"))
    assert f"({rule})" in text
    assert m["max_abs_e_q_after"] == _max_from(seed_run, window)
    assert m["steady_band_e_q"] == _max_from(seed_run, band)
    assert abs(m["steady_band_e_q_window"]["start"] - band) < 1e-12
    if not options:  # the two windows differ, and so do the two rows (the header says so)
        assert (window, band) == (3.95, 4.09) and abs(m["settling_time_e_q"] - band) < 1e-12
        assert m["steady_band_e_q"] < m["max_abs_e_q_after"]
    if "after" in options:
        assert window == band == 6.505  # (off the 0.01 s grid: the first row in both is 6.51 s)


def test_compare_reports_the_steady_band_e_q_that_run_reports():
    """compare measures the 'after' rows in one shared window (the latest settling time of the
    variants), but each variant's e_q band is its own, the number `run` gives for that run:
    not the 'max abs e_q after' row over the shared window (which it used to copy)."""
    _, variants = compare.load_variants(COMPARE, ["ct", "smc_sat"], overrides=["duration=12"])
    runs = compare.run_variants(variants)
    alone = [metrics.compute(r.result, threshold=r.variant.scenario.metrics.threshold,
                             after=r.variant.scenario.metrics.after) for r in runs]
    for r, m in zip(runs, alone):
        assert r.metrics["steady_band_e_q"] == m["steady_band_e_q"]
        assert r.metrics["steady_band_e_q_window"] == m["steady_band_e_q_window"]
        assert r.metrics["settling_time_e_q"] == m["settling_time_e_q"]
    ct = runs[0].metrics
    assert ct["steady_window_rule"] == "common_settling_time" and ct["steady_window_start"] > ct["settling_time"]
    assert ct["steady_band_e_q"] != ct["max_abs_e_q_after"]
    text = compare.console_table(runs, "x")
    assert "steady window: t >= 5 s (the latest settling time of the compared runs)" in text
    assert "steady band e_q = max |e_q| from each variant's own e_q settling time" in text


def test_run_and_compare_commands_agree_on_the_steady_band(tmp_path):
    """The commands themselves: `run` of the compare file's base (its ct variant) and `compare`
    write the same steady band e_q and settling time e_q for it."""
    p = cli("run", COMPARE, "--out", tmp_path, "--set", "duration=12", "--no-rerun", "--no-plot", "--quiet")
    assert p.returncode == 0, p.stderr
    alone = json.loads((tmp_path / "seed_ch6.json").read_text())["metrics"]
    p = cli("compare", COMPARE, "--controllers", "ct,smc_sat", "--out", tmp_path, "--set", "duration=12",
            "--no-rerun", "--quiet")
    assert p.returncode == 0, p.stderr
    ct = json.loads((tmp_path / "seed_ch6.compare.json").read_text())["runs"][0]
    assert ct["name"] == "ct" and ct["metrics"]["steady_window_start"] != alone["steady_window_start"]
    for key in ("steady_band_e_q", "settling_time_e_q", "steady_band_e_q_window"):
        assert ct["metrics"][key] == alone[key], key
