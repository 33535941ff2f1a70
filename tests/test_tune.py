"""formation-mj tune: the objective grammar, penalised proposals, reproducibility, improvement over
the starting gains, and a tuned scenario file that validates."""

from __future__ import annotations

import json
import tomllib

import pytest

from conftest import ROOT, SETTOTALMASS, cli as _cli
from formation_mj.commands import tune
from formation_mj.errors import ScenarioError
from formation_mj.model.scenario import load_scenario

CT = ROOT / "scenarios" / "seed_ch6_ct.toml"
ARGS = ["--params", "controller.kp,controller.kv", "--objective", "ise+0.001*effort", "--budget", "19",
        "--seed", "4", "--set", "duration=4"]




@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    out = tmp_path_factory.mktemp("tune")
    p = _cli("tune", CT, *ARGS, "--out", out)
    return out, p


def test_tuning_improves_the_objective_and_writes_a_valid_scenario(tuned):
    out, p = tuned
    assert p.returncode == 0, p.stderr
    doc = json.loads((out / "seed_ch6_ct.tune.json").read_text())
    assert len(doc["history"]) <= 19
    start, best = doc["start"], doc["best"]
    assert start["values"] == {"controller.kp": 10.0, "controller.kv": 5.0}
    assert best["objective"] < 0.5 * start["objective"]
    assert (out / "seed_ch6_ct.tune.png").stat().st_size > 1000
    sc = load_scenario(out / "seed_ch6_ct.tuned.toml")
    assert sc.name == "seed_ch6_ct_tuned" and sc.duration == 4.0
    kp, kv = best["values"]["controller.kp"], best["values"]["controller.kv"]
    assert sc.resolved["controller"]["kp"] == kp and sc.resolved["controller"]["kv"] == kv
    assert "# tuned by formation-mj tune" in (out / "seed_ch6_ct.tuned.toml").read_text()
    # the rest of the document is the base scenario's
    base = tomllib.loads(CT.read_text())
    text = tomllib.loads((out / "seed_ch6_ct.tuned.toml").read_text())
    assert text["formation"] == base["formation"] and text["agents"] == base["agents"]


def test_tuning_is_reproducible_with_the_same_seed(tuned, tmp_path):
    out, _ = tuned
    res = tune.tune(CT, "controller.kp,controller.kv", "ise+0.001*effort", budget=19, seed=4,
                    overrides=["duration=4"])
    doc = json.loads((out / "seed_ch6_ct.tune.json").read_text())
    assert [e["values"] for e in res["history"]] == [e["values"] for e in doc["history"]]
    assert res["best"]["objective"] == doc["best"]["objective"]
    other = tune.tune(CT, "controller.kp,controller.kv", "ise+0.001*effort", budget=7, seed=5,
                      overrides=["duration=4"])
    assert [e["values"] for e in other["history"][1:]] != [e["values"] for e in doc["history"][1:7]]


def test_unstable_and_saturating_proposals_are_penalised_not_fatal(tmp_path):
    # kp = 2e5 at h = 0.01 (RK4) fails the discrete-stability check: the start is a penalised point
    res = tune.tune(CT, "controller.kp", "ise", budget=8, seed=1, overrides=["duration=1", "controller.kp=2e5"])
    start = res["history"][0]
    assert not start["feasible"] and start["reason"].startswith("invalid:") and "unstable" in start["reason"]
    assert start["penalised"] >= tune.PENALTY and len(res["history"]) == 7  # 1 + one generation of 6
    # a force limit below the starting gains' peak force rejects them
    res = tune.tune(CT, "controller.kp,controller.kv", "ise", budget=7, seed=1, overrides=["duration=1"],
                    max_force=500.0)
    start = res["history"][0]
    assert not start["feasible"] and start["reason"].startswith("max |T|") and start["penalised"] > tune.PENALTY
    assert all(e["metrics"]["max_force"] <= 500.0 for e in res["history"] if e["feasible"])


@pytest.mark.parametrize("text, ok", [
    ("ise+0.001*effort", [(1.0, "ise"), (0.001, "effort")]),
    ("ise + 1e-3*effort - tv*2", [(1.0, "ise"), (0.001, "effort"), (-2.0, "tv")]),
    ("band", [(1.0, "band")]),
    ("__import__('os')", None), ("ise**2", None), ("isee", None), ("", None), ("ise+", None), ("ise+-tv", None),
    ("-tv+ise", [(-1.0, "tv"), (1.0, "ise")]),
])
def test_the_objective_grammar(text, ok):
    if ok is None:
        with pytest.raises(ScenarioError):
            tune.parse_objective(text)
    else:
        assert tune.parse_objective(text) == ok


@pytest.mark.parametrize("extra", [["--objective", "ise+foo"], ["--params", "controller.nothing"],
                                   ["--params", "controller.kind"], ["--bounds", "controller.kp=5:1"],
                                   ["--budget", "1"], ["--max-force", "-1"]])
def test_cli_errors_are_one_line_exit_2(tmp_path, capsys, extra):
    from formation_mj.commands.cli import main

    code = main(["tune", str(CT), "--params", "controller.kp", "--objective", "ise", "--out", str(tmp_path),
                 *extra])
    err = capsys.readouterr().err
    assert code == 2, (extra, err)
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert not list(tmp_path.iterdir())


def test_progress_counts_the_evaluations_that_will_run():
    """CMA-ES runs whole generations (6 here, for two parameters): budget 12 is the start plus
    one generation, and the progress lines count to 7, not to 12."""
    lines = []
    res = tune.tune(CT, "controller.kp,controller.kv", "ise", budget=12, seed=4, overrides=["duration=2"],
                    log=lines.append)
    progress = [ln for ln in lines if ln.lstrip().startswith("[")]
    assert len(res["history"]) == 7 == len(progress)
    assert progress[0].lstrip().startswith("[1/7]") and progress[-1].lstrip().startswith("[7/7]")


def test_budget_note_says_why_fewer_evaluations_run():
    # one parameter: CMA-ES generations of 6; budget 60 = the start + 9 generations (55) + 5 left over
    note = tune.budget_note(60, 55, 6)
    assert "--budget 60: 55 evaluations" in note and "9 whole generations of 6" in note and "other 5" in note


def _res(y, values, settling, duration=4.0):
    return {"best": {"y": y, "values": values, "metrics": {"settling": settling}},
            "params": [{"key": "controller.kp", "low": 1.0, "high": 100.0, "space": "log of the value"}],
            "_data": {"duration": duration}}


def test_best_on_its_bound_and_never_settling_are_warned():
    import math

    on_hi = tune.best_warnings(_res([math.log(100.0)], {"controller.kp": 100.0}, 4.0))
    assert len(on_hi) == 2
    assert "controller.kp = 100 sits on its upper bound 100" in on_hi[0] and "--bounds" in on_hi[0]
    assert "does not settle within its 4 s" in on_hi[1]
    on_lo = tune.best_warnings(_res([math.log(1.02)], {"controller.kp": 1.02}, 1.5))
    assert len(on_lo) == 1 and "lower bound 1" in on_lo[0]
    assert tune.best_warnings(_res([math.log(10.0)], {"controller.kp": 10.0}, 1.5)) == []


def test_tune_reports_its_planned_evaluations(tuned):
    out, p = tuned
    doc = json.loads((out / "seed_ch6_ct.tune.json").read_text())
    # 2 parameters: generations of 6, budget 19 = 1 + 3 x 6, so every evaluation of the budget runs
    assert doc["popsize"] == 6 and doc["planned"] == 19 >= len(doc["history"])
    assert "whole generations" not in p.stderr


def test_physical_objective_terms_read_the_agents_own_error():
    """max_e_q / band_e_q / settling_e_q come from e_q = q - q^d (metrics.physical_error), not
    from the decomposed e; a run without e_q makes them infinite (infeasible), never zero."""
    from formation_mj.commands.tune import metric_values, objective_value, parse_objective

    base = {"ise": 1.0, "iae": 1.0, "itae": 1.0, "control_effort": 1.0, "max_abs_e_L": 0.0, "max_abs_e_E": 0.0,
            "steady_state_band": 0.0, "rms_e": 0.0, "settling_time": 0.0, "total_variation_T_per_s": 0.0,
            "max_abs_T": 0.0}
    vals = metric_values(base | {"max_abs_e_q": 0.25, "steady_band_e_q": 0.01, "settling_time_e_q": 3.0}, 10.0)
    assert (vals["max_e_q"], vals["band_e_q"], vals["settling_e_q"], vals["max_e"]) == (0.25, 0.01, 3.0, 0.0)
    assert objective_value(parse_objective("max_e_q + 2*band_e_q"), vals) == 0.27
    missing = metric_values(base, 10.0)
    assert missing["max_e_q"] == missing["band_e_q"] == float("inf") and missing["settling_e_q"] == 10.0


def test_tune_prints_the_agent_files_compile_notes_as_run_does(tmp_path):
    """An agent file MuJoCo's compiler warns of (a deprecated settotalmass) is noted once, in the
    line run prints (`note: FILE: ...`), with no Python warning print; --quiet prints none."""
    agent = tmp_path / "stm.xml"
    agent.write_text(SETTOTALMASS)
    scen = tmp_path / "s.toml"
    scen.write_text(CT.read_text().replace('model = "point_mass"', 'model = "stm.xml"'))
    args = ("tune", scen, "--params", "controller.kp", "--objective", "ise", "--budget", "7", "--set",
            "duration=0.2")
    p = _cli(*args, "--out", tmp_path / "a")
    assert p.returncode == 0, p.stderr
    notes = [ln for ln in p.stderr.splitlines() if "settotalmass" in ln]
    assert len(notes) == 1 and notes[0].startswith(f"note: {agent}: the agent file uses compiler attribute "
                                                   "'settotalmass'"), p.stderr
    assert "UserWarning" not in p.stderr, p.stderr
    q = _cli(*args, "--out", tmp_path / "b", "--quiet")
    assert q.returncode == 0 and "settotalmass" not in q.stderr, q.stderr


@pytest.mark.parametrize("extra, said", [
    (["--budget", "0"], "--budget 0: out of range: must be from 7 to 100000 simulations"),
    (["--budget", "3"], "--budget 3: out of range: must be from 7 to 100000 simulations (the starting gains and "
                        "one whole CMA-ES generation, 6 for 1 parameter)"),
    (["--budget", "100001"], "--budget 100001: out of range: must be at most 100000"),
    (["--workers", "0"], "--workers 0: out of range: must be at least 1"),
    (["--seed", "-1"], "--seed -1: out of range: must be 0 or more"),
    (["--sigma0", "1.5"], "--sigma0 1.5: out of range: must be above 0 and at most 1"),
    (["--max-force", "0"], "--max-force 0.0: out of range: must be a positive finite force"),
    (["--set", "controller.kq=1"], "seed_ch6_ct.toml: --set controller.kq=1: controller.kq: unknown key"),
    (["--set", "agents.count=4.5"], "--set agents.count=4.5: agents.count: expected an integer, got 4.5"),
])
def test_cli_errors_say_the_range_and_the_set_as_run_does(tmp_path, capsys, extra, said):
    """A flag out of range says its range; a --set a scenario check rejects is named as `run`
    names it (`--set KEY=VALUE: KEY: problem`)."""
    from formation_mj.commands.cli import main

    code = main(["tune", str(CT), "--params", "controller.kp", "--objective", "ise", "--out", str(tmp_path),
                 *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and said in err, err
    if extra[0] == "--set":  # the same line as run's
        assert main(["run", str(CT), "--out", str(tmp_path), *extra]) == 2
        assert capsys.readouterr().err == err


def _history(start_ok: bool):
    objs = [40.0, 30.0, None, 10.0, 20.0]  # eval 2 (the console's 3) penalised
    h = [{"eval": k, "objective": J, "feasible": J is not None} for k, J in enumerate(objs)]
    if not start_ok:
        h[0].update(objective=None, feasible=False)
    return {"history": h, "objective": "ise", "name": "x", "params": [{"key": "controller.kp"}]}


def _laid_out(fig) -> None:
    """The axes fill most of the figure and every label drawn (the y ticks in view, the axis
    labels, the title) lies inside it: what a wrecked layout around a stray tick label breaks."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    (ax,) = fig.axes
    assert ax.get_position().height > 0.6 and ax.get_position().width > 0.6, ax.get_position()
    lo, hi = sorted(ax.get_ylim())
    texts = [t for t, v in zip(ax.get_yticklabels(), ax.get_yticks()) if lo <= v <= hi and t.get_text()]
    assert texts, "no y tick label in view"
    for t in texts + [ax.xaxis.label, ax.yaxis.label, ax.title]:
        b = t.get_window_extent(renderer)
        assert b.x0 >= 0 and b.y0 >= 0 and b.x1 <= fig.bbox.width and b.y1 <= fig.bbox.height, (t.get_text(), b)


@pytest.mark.parametrize("value", [0.1, 10.0, 30.0, 2643.53])
def test_equal_objectives_draw_a_figure_without_warnings(value):
    """Every evaluation alike (a settling time that reads as the whole duration, e.g. with
    --set duration=0.1): on a log axis their limits were a few ulps apart, matplotlib warned
    (identical ylims, divide by zero) and the layout shrank the axes around a stray label. With
    warnings as errors the figure is drawn, linear, with its labels on it."""
    import io
    import warnings

    import matplotlib.pyplot as plt

    h = [{"eval": k, "objective": value, "feasible": True} for k in range(7)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = tune.convergence_figure({"history": h, "objective": "settling", "name": "seed_ch6_ct",
                                       "params": [{"key": "controller.kp"}]})
        fig.savefig(io.BytesIO(), format="png", dpi=110)
        _laid_out(fig)
    assert fig.axes[0].get_yscale() == "linear"
    plt.close(fig)
    fig = tune.convergence_figure(_history(True))  # (values that spread: still a log axis)
    assert fig.axes[0].get_yscale() == "log"
    plt.close(fig)


def test_tune_with_a_short_duration_warns_of_nothing_in_its_figure(tmp_path, capsys):
    """`tune --set duration=0.1` (the settling time of every evaluation is the duration): no
    Python warning from the figure, which is laid out."""
    import warnings

    import matplotlib.pyplot as plt
    from formation_mj.commands.cli import main

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["tune", str(CT), "--params", "controller.kp", "--objective", "settling", "--budget", "7",
                     "--set", "duration=0.1", "--out", str(tmp_path), "--quiet"]) == 0
        res = json.loads((tmp_path / "seed_ch6_ct.tune.json").read_text())
        assert {e["objective"] for e in res["history"]} == {0.1}
        fig = tune.convergence_figure(res)
        _laid_out(fig)
        plt.close(fig)
    assert (tmp_path / "seed_ch6_ct.tune.png").stat().st_size > 1000


@pytest.mark.parametrize("start_ok", [True, False])
def test_the_figure_counts_evaluations_from_1_and_draws_every_legend_entry(start_ok):
    """The console says 'eval 4/5' for history[3] (the best here): the figure's x is that 4, and
    every legend entry, the starting gains' included, is something drawn at a finite point."""
    import matplotlib.pyplot as plt
    import numpy as np

    fig = tune.convergence_figure(_history(start_ok))
    (ax,) = fig.axes
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    for label in labels:
        x, y = (np.asarray(v, float) for v in lines[label].get_data())
        assert (np.isfinite(x) & np.isfinite(y)).any(), label  # (best so far starts at the first feasible)
    start = "starting gains (eval 1)" if start_ok else "starting gains (eval 1, penalised)"
    assert start in labels and list(lines[start].get_xdata()) == [1]
    x, y = lines["evaluations"].get_data()
    assert list(x) == ([1, 2, 4, 5] if start_ok else [2, 4, 5]) and y[list(x).index(4)] == 10.0
    assert list(lines["penalised (invalid / diverged / force)"].get_xdata()) == [3]
    assert ax.get_xlabel() == "evaluation (1 = the starting gains)"
    plt.close(fig)


def test_the_smallest_budget_is_the_start_and_one_generation():
    """--budget 3 ran the start alone ("0 whole generations of 6") and exited 0 having tuned
    nothing; the smallest budget accepted is 1 + the generation size tune() runs with."""
    assert [tune.min_budget(k) for k in (1, 2, 3, 4)] == [7, 7, 8, 9]
    res = tune.tune(CT, "controller.kp", "ise", budget=tune.min_budget(1), seed=1, overrides=["duration=0.5"])
    assert res["planned"] == len(res["history"]) == 7 and res["popsize"] == 6
