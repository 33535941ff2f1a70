"""The benchmark: its quick smoke mode writes every section (no timing assertions: performance
targets are judged by the benchmark itself, never by timed tests), and its dense reference
implementation gives the structured path's trajectories, so the contrast is honest."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import formation_mj
from conftest import ROOT
from formation_mj.commands.bench import TARGETS, grid_scenario, run_dense

SECTIONS = ("machine", "versions", "seed", "scaling", "dense", "memory", "arms", "large", "sweep", "summary")


def _positive_finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def test_quick_mode_writes_every_section_with_positive_finite_ratios(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "formation_mj.commands.bench", "--quick", "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    for key in SECTIONS:
        assert key in doc, key
    assert doc["mode"] == "quick"
    assert doc["machine"]["cpu_count"] >= 1 and doc["machine"]["platform"]
    assert doc["versions"]["mujoco"] and doc["versions"]["numpy"]

    seed = doc["seed"]
    for k in ("ratio_full", "ratio_sim", "bare_s", "full_s", "sim_s", "bare_timer_s", "ratio_sim_vs_timer",
              "recording_floor_s", "ratio_full_bound"):
        assert _positive_finite(seed[k]), (k, seed[k])
    # The floor (the series alone) is a part of the recording: a smaller file.
    assert 0 < seed["floor_rrd_bytes"] < seed["rrd_bytes"]
    assert len(seed["samples"]["recording_floor_s"]) == len(seed["samples"]["recording_s"])
    sizes = [p["n"] for p in doc["scaling"]["points"]]
    assert len(sizes) == 3 and sizes == sorted(sizes)
    for p in doc["scaling"]["points"]:
        assert _positive_finite(p["ratio"]) and _positive_finite(p["us_per_step"])
    assert _positive_finite(doc["scaling"]["growth"]["ratio"])
    assert [p["n"] for p in doc["dense"]["points"]] == sizes
    for p in doc["dense"]["points"]:
        assert _positive_finite(p["ratio"]) and _positive_finite(p["ratio_to_structured"])
        assert isinstance(p["extrapolated"], bool) and 1 <= p["steps_timed"] <= p["steps"]
    assert _positive_finite(doc["memory"]["peak_rss_bytes"])
    for agent in ("arm_6dof", "arm_2link"):  # configuration-dependent inertia, on the compiled path too
        arm = doc["arms"][agent]
        assert arm["n"] == 3 and _positive_finite(arm["ratio"]) and arm["steps"] == 100
    large = doc["large"]
    for k in ("build_s", "ratio", "peak_rss_bytes", "narena_bytes"):
        assert _positive_finite(large[k]), (k, large[k])
    assert large["n"] == 40 and large["diverged"] is None and "check" not in large

    # The sweep figure is measured (a ratio of two real pool runs), not asserted.
    assert doc["sweep"]["applicable"] is True and doc["sweep"]["speedup_2_workers"] > 0
    # The per-job overhead: a share of each job's worker time, every job of the 1-worker runs timed.
    o = doc["sweep"]["job_overhead"]
    assert o["jobs"] == doc["sweep"]["runs"] * doc["repeats"]
    assert 0 < o["median_share"] < 1 and 0 < o["mean_share"] < 1 and 0 < o["driver_share"] < 1
    assert 0 < o["median_sim_s"] < o["median_job_s"]
    sens = doc["sensing"]  # scenarios/sensing.toml: the sensed kernel path, compiled and as the Python callback
    assert sens["control_path"]["compiled_s"] == "compiled" and sens["control_path"]["python_s"].startswith("python")
    assert _positive_finite(sens["compiled_ratio"]) and _positive_finite(sens["python_ratio"])
    arm = sens["arm_2link"]  # and a sensed run of configuration-dependent agents, fully compiled too
    assert arm["control_path"]["compiled_s"] == "compiled" and arm["steps"] == 100
    assert _positive_finite(arm["compiled_ratio"]) and _positive_finite(arm["python_ratio"])
    assert {r["key"] for r in doc["summary"]} == set(TARGETS)
    # Quick mode never judges the targets.
    assert all(r["met"] is None for r in doc["summary"])
    for label in ("seed", "growth", "peak RSS", "sweep", "mujoco", "numpy", "CPU", "control path"):
        assert label in proc.stdout, label
    # Every figure says which control path it measured: all of them cover the compiled one, and
    # a silent fall-back to the Python callback (3-5x slower) must show here.
    for r in doc["summary"]:
        assert r["control_path"] == "compiled", (r["figure"], r["control_path"])


def test_only_runs_one_section(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "formation_mj.commands.bench", "--quick", "--only", "sweep",
                           "--json", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["only"] == "sweep" and "sweep" in doc
    assert not {"seed", "scaling", "dense", "memory", "arms", "large"} & set(doc)
    assert {r["key"] for r in doc["summary"]} == {"sweep_speedup_2", "sweep_job_overhead"}
    assert "per-job overhead" in proc.stdout


@pytest.mark.parametrize("model", ["point_mass", "planar_body_offset"])
def test_dense_reference_gives_the_structured_trajectories(model, monkeypatch):
    # planar_body_offset has a configuration-dependent M, so the dense Sdot / C_a term is used.
    # The dense law builds the report's S(q) (dense_S of the current M), i.e. the integrated
    # decomposition: both runs use it (the holonomic default has a constant S instead).
    import functools

    from formation_mj.commands import bench

    data = grid_scenario(5, 2.0, model=model)
    data["decomposition"] = {"kind": "integrated"}
    sc = formation_mj.scenario_from_dict(data)
    monkeypatch.setattr(bench, "simulate", functools.partial(bench.simulate, decomposition="integrated"))
    structured = formation_mj.run(sc)
    dense = run_dense(sc)
    assert structured.diverged is None and dense.diverged is None
    for k in ("t", "q", "qvel", "qa", "e", "edot", "u", "ua", "T", "V"):
        a, b = getattr(structured, k), getattr(dense, k)
        assert a.shape == b.shape, k
        scale = max(1.0, float(np.abs(a).max()))
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * scale, err_msg=k)


def test_dense_path_is_not_bypassed_by_the_loop():
    # run_dense checks that its law and terms ran at every RK4 stage; here the counts directly.
    from formation_mj.commands import bench

    sc = formation_mj.scenario_from_dict(grid_scenario(3, 0.05))
    seen = {}
    original = bench.DenseComputedTorque.compute

    def counting(self, *args):
        seen["calls"] = self.calls + 1
        return original(self, *args)

    bench.DenseComputedTorque.compute = counting
    try:
        run_dense(sc)
    finally:
        bench.DenseComputedTorque.compute = original
    assert seen["calls"] >= 5 * 4
