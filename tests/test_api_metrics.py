"""``formation_mj.metrics_of(result, scenario)`` gives the figures ``formation-mj run`` writes into
NAME.json's "metrics", and the README's Python example reads as it says."""

from __future__ import annotations

import json

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, cli

TIMING = {"wall_time_s", "real_time_factor"}  # (the run's own wall clock: differs between two runs)


def test_metrics_of_equals_the_run_json(tmp_path):
    overrides = ["duration=3", "output.rerun=false"]
    sc = formation_mj.load_scenario(ROOT / "scenarios" / "seed_ch6_smc_sat.toml", overrides=overrides)
    m = formation_mj.metrics_of(formation_mj.run(sc), sc)
    args = ["run", ROOT / "scenarios" / "seed_ch6_smc_sat.toml", "--out", tmp_path, "--quiet", "--no-plot"]
    for o in overrides:
        args += ["--set", o]
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / f"{sc.name}.json").read_text())["metrics"]
    for key, value in m.items():
        if key in TIMING:
            continue
        assert key in doc, key
        assert json.dumps(doc[key], sort_keys=True) == json.dumps(json.loads(json.dumps(value, default=float)),
                                                                 sort_keys=True), key


def test_the_readme_example_reads_e_q_where_the_agents_are():
    sc = formation_mj.load_scenario(ROOT / "scenarios" / "seed_ch6_smc_sat.toml", overrides=["duration=20"])
    result = formation_mj.run(sc)
    late = result.t >= 13
    e_q, e = abs(result.e_q[late]).max(), abs(result.e[late]).max()
    # the README's figures (3 significant digits / 2): the wrong masses' offset against the law's own error
    assert round(float(e_q), 3) == 0.197 and round(float(e), 4) == 0.0042
    # the offset is common to the agents: the formation is held to the law's few mm
    off = result.e_q[-1]
    assert np.abs(off - off.mean(axis=0)).max() < 0.01 < np.abs(off).max()


def test_metrics_of_names_an_argument_of_the_wrong_kind():
    """`metrics_of(sc, sc)` (a Scenario where the Result belongs) was AttributeError "'Scenario'
    object has no attribute 't'"; each argument is now checked with a line naming it."""
    sc = formation_mj.load_scenario("seed_ch6_ct", overrides=["duration=0.05"])
    result = formation_mj.run(sc)
    with pytest.raises(TypeError) as info:
        formation_mj.metrics_of(sc, sc)
    assert str(info.value) == "result: expected a Result (formation_mj.run(scenario)), got Scenario"
    with pytest.raises(TypeError, match=r"^scenario: expected a Scenario, got Result;"):
        formation_mj.metrics_of(result, result)
    with pytest.raises(TypeError, match=r"^plant: expected a Plant .* got str$"):
        formation_mj.metrics_of(result, sc, plant="plant")
    assert formation_mj.metrics_of(result, sc)["steps"] == result.t.size - 1  # (the right call still works)
