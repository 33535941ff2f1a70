"""Which control path ran, and why: the compiled callback finds mjData.time at run time on every
MuJoCo the project accepts (no struct offset is compiled in), says when it cannot, and a run,
its metrics and its console table always name the path that ran."""

from __future__ import annotations

import ctypes
import json

import mujoco
import numpy as np
import pytest

import formation_mj
from conftest import ROOT, seed
from formation_mj.simulation import _kernels, _native
from formation_mj import controllers
from formation_mj.sinks import metrics
from formation_mj.simulation import sim as sim_mod
from formation_mj.commands.cli import main
from formation_mj.simulation.sim import simulate


def _kwargs(sc):
    return dict(controller=controllers.get(sc.controller), params=sc.controller_params, reference=sc.reference,
                estimate=None, q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities, duration=sc.duration)


def test_mjdata_time_is_located_on_this_mujoco():
    """The probe must find mjData.time on the MuJoCo installed here (else every run of the
    seed scenario falls back to the Python callback: see the reason)."""
    word, reason = _native.time_word()
    assert reason is None, f"mujoco {mujoco.__version__}: {reason}"
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><joint type='slide'/>"
                                           "<geom size='.1'/></body></worldbody></mujoco>")
    data = mujoco.MjData(model)
    data.time = 0.125
    words = np.ctypeslib.as_array((ctypes.c_double * (word + 1)).from_address(data._address))
    assert words[word] == 0.125
    ok, reason = _native.available(model, data)
    assert ok, reason
    assert data.time == 0.125  # the probe restores what it wrote


class _FakeData:
    """A stand-in for MjData over a plain buffer, whose ``time`` writes to the given words."""

    def __init__(self, words: int, time_at: tuple[int, ...]):
        self.buf = np.zeros(words)
        self._address = self.buf.ctypes.data
        self.time_at = time_at
        self.energy = self.buf[words - 2:]  # a "struct array" at the end bounds the scan

    @property
    def time(self):
        return float(self.buf[self.time_at[0]])

    @time.setter
    def time(self, value):
        self.buf[list(self.time_at)] = value


def test_the_time_probe_requires_one_match_of_each_sentinel():
    assert _native._find_time(_FakeData(64, (17,)), 62) == 17
    assert _native._find_time(_FakeData(64, (17, 40)), 62) is None  # two places: ambiguous
    assert _native._find_time(_FakeData(64, (61,)), 40) is None  # beyond the bound: not found
    fake = _FakeData(64, (17,))
    fake.buf[30] = _native._SENTINELS[0]  # a word that happens to hold the first sentinel
    assert _native._find_time(fake, 62) is None


@pytest.mark.parametrize("changes, fragment", [
    ({}, None),
    ({"sensing": {"rate": 100.0}}, None),  # sensing: the integrator stages compiled (simulation.sensed_path)
    ({"agents": {"model": "arm_2link", "count": 3, "masses": [1.0, 1.2, 0.8],
                 "initial_positions": [[0.1, 0.2], [0.0, 0.3], [-0.1, 0.1]], "_replace": True},
      "average": {"kind": "polynomial", "coefficients": [[0.2], [0.4]], "_replace": True},
      "formation": {"initial": [[0.1, 0.0], [0.1, 0.0]], "_replace": True}, "sim": {"gravity": [0, 0, -9.81]}},
     None),  # configuration-dependent inertia runs compiled too
    ({"agents": {"model": "arm_2link", "count": 3, "initial_positions": [[0.1, 0.2], [0.0, 0.3], [-0.1, 0.1]],
                 "_replace": True},
      "average": {"kind": "polynomial", "coefficients": [[0.2], [0.4]], "_replace": True},
      "formation": {"initial": [[0.0, 0.0], [0.0, 0.0]], "_replace": True}, "sim": {"gravity": [0, 0, -9.81]},
      "controller": {"kind": "synchronization", "kp": 25.0, "kd": 10.0, "damping": 0.1, "coupling": 1.0,
                     "neighbours": [[0, 1], [1, 2], [2, 0]], "_replace": True}},
     "the synchronization law has no compiled kernel"),
])
def test_every_run_names_its_control_path(changes, fragment):
    sc = formation_mj.scenario_from_dict(seed(duration=0.5, **changes))
    r = formation_mj.run(sc)
    m = metrics.compute(r, threshold=sc.metrics.threshold, duration=sc.duration)
    if fragment is None:
        assert r.control_path == m["control_path"] == "compiled", r.control_path_reason
        assert r.control_path_reason is None and m["control_path_reason"] is None
    else:
        assert r.control_path == m["control_path"] == "python"
        assert fragment in r.control_path_reason and "\n" not in r.control_path_reason


def test_a_fallback_is_named_warned_once_and_changes_no_number(monkeypatch, capsys):
    """Where the compiled path should run but cannot (here: the probe is made to fail), the run
    takes the Python callback with the same numbers, says why, and the process warns once."""
    sc = formation_mj.scenario_from_dict(seed(duration=1.0))
    plant = formation_mj.build_plant(sc)
    compiled = simulate(plant.model, plant.layout, native=True, **_kwargs(sc))
    assert compiled.control_path == "compiled", compiled.control_path_reason
    monkeypatch.setattr(_native, "available", lambda model, data: (False, "probe made to fail by the test"))
    monkeypatch.setattr(sim_mod, "_WARNED", set())
    capsys.readouterr()
    runs = [simulate(plant.model, plant.layout, native=True, **_kwargs(sc)) for _ in range(2)]
    err = capsys.readouterr().err
    assert err.count("warning: the compiled control path is unavailable") == 1, err
    assert "probe made to fail by the test" in err
    for r in runs:
        assert r.control_path == "python" and r.control_path_reason == "probe made to fail by the test"
        for k, v in compiled.arrays().items():
            np.testing.assert_array_equal(r.arrays()[k], v, err_msg=k)


def test_run_reports_the_path_in_its_json_and_console_table(tmp_path, capsys):
    seed_file = ROOT / "scenarios" / "seed_ch6_ct.toml"
    assert main(["run", str(seed_file), "--out", str(tmp_path), "--set", "duration=0.5", "--no-rerun"]) == 0
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "seed_ch6_ct.json").read_text())
    assert doc["metrics"]["control_path"] == "compiled", doc["metrics"]["control_path_reason"]
    assert "control path" in out and "compiled" in out


@pytest.mark.parametrize("switching", [0, 10], ids=["general", "point-mass"])
def test_the_callback_ignores_an_mjdata_that_is_not_its_runs(switching):
    """The context is process-global (as mjcb_control is): the callback (of either law family)
    acts only on the mjData the context names, so stepping another model while a run's context
    is installed leaves that model's ctrl alone."""
    sc = formation_mj.scenario_from_dict(seed(duration=0.2))
    plant = formation_mj.build_plant(sc)
    other = mujoco.MjData(plant.model)
    C = np.zeros(len(_kernels.SLOTS), dtype=np.int64)
    C[_native.S["data"]] = other._address + 8  # some other mjData
    C[_native.S["wtime"]] = _native.time_word()[0]
    C[_native.S["switching"]] = switching
    assert _kernels.family_of(C) == (_kernels.GENERAL if switching == 0 else _kernels.POINT_MASS_CT)
    previous = mujoco.get_mjcb_control()
    try:
        _native.install_context(C)
        mujoco.set_mjcb_control(_native.callback(C)[0].ctypes)
        other.ctrl[:] = 7.0
        mujoco.mj_step(plant.model, other)
        assert (other.ctrl == 7.0).all() and C[_native.S["miss"]] == 0
    finally:
        mujoco.set_mjcb_control(previous)
        _native.install_context(None)
