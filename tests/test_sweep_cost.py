"""What a sweep job no longer repeats in its worker, and that the runs are the same without it:
the Scenario the driver validated is shipped with the job (validated again only when the
job's document changed, or on a Ray worker), and the agent file behind each run's estimate
model is checked and compiled once per process."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from conftest import ROOT
from formation_mj.commands import sweep
from formation_mj.model import builder
from formation_mj.model.scenario import scenario_from_dict

SPEC = ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml"


def _jobs(duration="2"):
    return sweep.jobs(sweep.load_spec(SPEC, [f"duration={duration}"]))


def test_the_shipped_scenario_is_the_one_the_worker_would_validate():
    for job in _jobs():
        job = pickle.loads(pickle.dumps(job))  # as a pool worker receives it
        mine = scenario_from_dict(job.data, source=job.source, base_dir=job.base_dir)
        assert sweep._scenario(job) is job.validated[1]
        _same(job.validated[1], mine)  # every field, every array the same bytes


def _same(x, y, where="scenario"):
    assert type(x) is type(y), where
    if isinstance(x, np.ndarray):
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), where
    elif isinstance(x, float):
        assert np.float64(x).tobytes() == np.float64(y).tobytes(), where
    elif isinstance(x, dict):
        assert list(x) == list(y), where
        for k in x:
            _same(x[k], y[k], f"{where}[{k!r}]")
    elif isinstance(x, (list, tuple)):
        assert len(x) == len(y), where
        for i, (u, v) in enumerate(zip(x, y)):
            _same(u, v, f"{where}[{i}]")
    elif dataclasses.is_dataclass(x) or hasattr(x, "__dict__"):
        # (a dataclass's fields outside its equality, such as AgentInfo's compiled model, are not its value)
        names = ([f.name for f in dataclasses.fields(x) if f.compare] if dataclasses.is_dataclass(x)
                 else sorted(vars(x)))
        for k in names:
            _same(getattr(x, k), getattr(y, k), f"{where}.{k}")
    else:
        assert x == y, where


def test_a_worker_does_not_validate_a_shipped_job_again_but_does_a_changed_one(monkeypatch):
    job = _jobs()[0]
    calls = []
    real = sweep.scenario_from_dict
    monkeypatch.setattr(sweep, "scenario_from_dict", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert "error" not in sweep.guarded_job(job) and calls == []
    bad = dataclasses.replace(job, data=dict(job.data, duration="long"))  # the document changed
    r = sweep.guarded_job(bad)
    assert calls == [1] and "duration" in r["error"] and "\n" not in r["error"]
    local, _ = sweep.localize(job, {})  # a Ray worker: validated there
    assert local.validated is None


def test_runs_reusing_the_checked_agent_file_give_the_fresh_arrays_bit_for_bit():
    a, b = _jobs()[:2]  # other estimate masses: the estimate model is built again, from the one file
    builder._AGENTS.clear()
    fresh = _arrays(b, reuse=False)
    builder._AGENTS.clear()
    builder._MODELS.clear()  # (no composition from an earlier test)
    _arrays(a, reuse=True)
    assert len(builder._AGENTS) == 1  # the agent file, checked once
    calls = []
    real = builder.inspected_agent
    builder.inspected_agent = lambda *x, **k: calls.append(1) or real(*x, **k)
    try:
        again = _arrays(b, reuse=True)
    finally:
        builder.inspected_agent = real
    assert calls == []  # taken from the earlier build
    _equal(fresh, again)


def test_a_run_whose_estimate_was_built_before_gives_the_fresh_arrays_bit_for_bit():
    jobs = _jobs()
    a, b = jobs[0], jobs[4]  # draw 0 at both gains: the same estimate model
    assert a.values["estimate.masses"] == b.values["estimate.masses"]
    builder._AGENTS.clear()
    builder._MODELS.clear()
    fresh = _arrays(b, reuse=False)
    _arrays(a, reuse=True)
    models = dict(builder._MODELS)
    again = _arrays(b, reuse=True)
    assert builder._MODELS == models  # b's estimate model was a's: not built again
    _equal(fresh, again)


def _equal(fresh: dict, again: dict) -> None:
    assert sorted(fresh) == sorted(again)
    for k in fresh:
        assert np.asarray(fresh[k]).tobytes() == np.asarray(again[k]).tobytes(), k


def _arrays(job, *, reuse: bool) -> dict:
    """The run's arrays: through the sweep's job (reusing the checked agent file), or as
    `formation-mj run` makes them (plant and estimate model built from scratch)."""
    from formation_mj import run
    from formation_mj.simulation.runner import build_plant

    if reuse:
        return sweep.run_job(job, keep_payload=True)["keep"]["arrays"]
    sc = sweep._scenario(job)
    assert not sc.estimate.exact  # (an estimate model to build)
    return run(sc, plant=build_plant(sc)).arrays()


def test_a_changed_agent_file_is_checked_again(tmp_path):
    src = (ROOT / "assets" / "point_mass.xml").read_text()
    path = tmp_path / "agent.xml"
    path.write_text(src)
    builder._AGENTS.clear()
    with builder.reusing_agents():
        builder.build(path, 2)
        path.write_text("<mujoco><worldbody/></mujoco>")  # another size: not the file checked before
        with pytest.raises(Exception, match="root body"):
            builder.build(path, 2)
