"""Runs with sensing on the compiled control path (formation_mj.simulation.sensed_path): the
integrator stages in the compiled callback, each step's boundary (sensor, estimator, the law
at sample steps, the row) in the Python stage itself. The Python callback is the reference:
every recorded array is bit-identical."""

from __future__ import annotations

import copy
import dataclasses
import tomllib

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, seed
from formation_mj import controllers
from formation_mj.sinks import metrics
from formation_mj.simulation import sensed_path
from formation_mj.simulation import sim as sim_mod
from formation_mj.simulation.runner import build_estimate
from formation_mj.simulation.sim import simulate

NOISY = {"rate": 100.0, "position_noise": [0.002, 0.002], "quantization": [0.001, 0.001], "delay": 0.01}
DISTURBANCES = [{"kind": "sinusoid", "agents": [2], "amplitude": [40.0, 25.0], "omega": [0.8, 1.3]},
                {"kind": "random", "sigma": [8.0, 8.0], "bandwidth": 1.0},
                {"kind": "kick", "agents": [0], "impulse": [60.0, -30.0], "time": 1.3}]
ARM = {"agents": {"model": "arm_2link", "count": 3, "masses": [1.0, 1.2, 0.8],
                  "initial_positions": [[0.1, 0.2], [0.0, 0.3], [-0.1, 0.1]], "_replace": True},
       "average": {"kind": "polynomial", "coefficients": [[0.2], [0.4]], "_replace": True},
       "formation": {"initial": [[0.1, 0.0], [0.1, 0.0]], "_replace": True}, "sim": {"gravity": [0, 0, -9.81]}}


def _kwargs(sc):
    return dict(controller=controllers.get(sc.controller), params=sc.controller_params, reference=sc.reference,
                q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities, duration=sc.duration,
                control=sc.sim.control, control_period=sc.sim.control_period, log_every=sc.output.log_every,
                disturbances=sc.disturbances, disturbance_belief=sc.estimate.disturbance, sensing=sc.sensing,
                seed=sc.seed, decomposition=sc.decomposition)


def _both(sc):
    plant = formation_mj.build_plant(sc)
    a = simulate(plant.model, plant.layout, native=True, estimate=build_estimate(sc), **_kwargs(sc))
    b = simulate(plant.model, plant.layout, native=False, estimate=build_estimate(sc), **_kwargs(sc))
    return a, b


def _assert_identical(a, b):
    assert a.control_path == "compiled", a.control_path_reason
    assert b.control_path == "python"
    assert a.diverged is None
    arrays = a.arrays()
    assert {"q_hat", "qvel_hat", "q", "qvel", "T", "e"} <= set(arrays)
    assert arrays.keys() == b.arrays().keys()
    for k, v in arrays.items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)


@pytest.mark.parametrize("changes", [
    {"sensing": {**NOISY, "velocity": "kalman", "process_noise": 1.0}},
    {"sensing": {**NOISY, "velocity": "differentiation", "cutoff": 10.0}},
    {"sensing": {"rate": 20.0, "velocity": "exact"}},
    {"sensing": {**NOISY, "velocity": "kalman"}, "estimate": {"masses": [37, 24, 35, 9]}},
    {"sensing": {**NOISY, "velocity": "kalman"}, "disturbances": DISTURBANCES, "estimate": {"disturbance": 1.0}},
    {"sensing": {**NOISY, "rate": 25.0, "delay": 0.08, "velocity": "differentiation", "cutoff": 5.0},
     "output": {"log_every": 5}},
    {"sensing": {**NOISY, "velocity": "kalman"}, "controller": {
        "kind": "sliding_mode", "lambda": 2.0, "gamma": 200.0, "m1": 120.0, "switching": "saturation",
        "boundary_layer": 0.5, "_replace": True}},
    {"sensing": {**NOISY, "velocity": "kalman"}, "sim": {"integrator": "Euler"}},
], ids=["kalman", "differentiation", "exact", "estimate", "disturbed", "slow-sensor-log_every", "smc", "euler"])
def test_sensed_runs_on_the_compiled_path_are_bit_identical_to_the_python_callback(changes):
    """Point masses (the bundled seed): every estimator, noise, quantisation, delay, an
    estimate model, disturbances with the controller told of them, a sensor slower than the
    timestep (the law held over 4 steps) with every 5th row recorded, another law and another
    integrator (one stage per step)."""
    sc = formation_mj.scenario_from_dict(seed(duration=3.0, **copy.deepcopy(changes)))
    a, b = _both(sc)
    _assert_identical(a, b)
    if sc.sensing.velocity != "exact":
        assert np.abs(a.q_hat - a.q).max() > 1e-4  # the estimates are the sensor's, not the state


@pytest.mark.parametrize("name", ["frp_vessels", "potentials_tetrahedron", "sync_fig2_1"])
def test_other_laws_and_agents_with_sensing_are_bit_identical_too(name):
    """Laws without a compiled kernel (the compiled stages never run a law): the formation
    reference point (its own states carried as activations, m = 3), potentials (m = 3) and
    synchronisation (m = 1), each with a differentiating sensor at the step rate."""
    d = tomllib.loads((ROOT / "scenarios" / f"{name}.toml").read_text())
    d.pop("compare", None)
    dt = d.get("sim", {}).get("timestep", 0.01)
    d["duration"] = min(d.get("duration", 2.0), 300 * dt)
    d["sensing"] = {"rate": 1.0 / dt, "position_noise": [1e-3] * len(d["agents"]["initial_positions"][0]),
                    "velocity": "differentiation", "cutoff": 0.2 / dt}
    a, b = _both(formation_mj.scenario_from_dict(d))
    _assert_identical(a, b)


def test_under_actuated_agents_with_sensing_keep_the_python_callback():
    d = tomllib.loads((ROOT / "scenarios" / "lawton_formation.toml").read_text())
    d.pop("compare", None)
    d["duration"] = 0.1
    d["sensing"] = {"velocity": "exact"}
    r = formation_mj.run(formation_mj.scenario_from_dict(d))
    assert r.control_path == "python" and "under-actuated" in r.control_path_reason


def test_reference_chunks_reloaded_mid_run_change_no_number(monkeypatch):
    """A 4-step reference (and disturbance) chunk: the tables the compiled stages read are
    reloaded 75 times by the sensed clock, in step with the Python stage's lookups."""
    real_init = sim_mod._ReferenceTable.__init__
    monkeypatch.setattr(sim_mod._ReferenceTable, "__init__", lambda self, *args, chunk=None: real_init(self, *args, chunk=4))
    sc = formation_mj.scenario_from_dict(seed(duration=3.0, sensing={**NOISY, "velocity": "kalman"},
                                              disturbances=copy.deepcopy(DISTURBANCES)))
    a, b = _both(sc)
    _assert_identical(a, b)


@pytest.mark.parametrize("decomposition", ["holonomic", "integrated"])
def test_configuration_dependent_agents_run_compiled_under_both_decompositions(decomposition):
    """2-link arms with sensing: under the holonomic decomposition the stages' S is constant
    (the compiled stages use its phi); under the integrated one the compiled callback evaluates
    the model at each stage's state for phi(q), as the kernel stage does; the sensed kernels
    take the model terms at the estimates. Compiled, no reason given, bit-identical. (Before:
    the sensor, estimator and law in Python at each sample, and the integrated runs wholly on
    the Python callback.)"""
    arm = copy.deepcopy(ARM)
    arm["controller"] = {"kind": "computed_torque", "kp": 25.0, "kv": 10.0, "_replace": True}
    sens = {"rate": 100.0, "position_noise": [0.001, 0.001], "velocity": "kalman"}
    sc = formation_mj.scenario_from_dict(seed(duration=1.0, sensing=dict(sens), decomposition={"kind": decomposition},
                                              **copy.deepcopy(arm)))
    a, b = _both(sc)
    _assert_identical(a, b)
    assert a.control_path_reason is None


def test_the_probe_refuses_weights_the_compiled_stages_do_not_sum_like_numpy():
    """The probe compares the q_L ctrl the compiled callback writes with numpy's (S qdot)_L;
    weights other than the context's (a last-bit change) must be refused, the data restored."""
    sc = formation_mj.scenario_from_dict(seed(duration=1.0, sensing={**NOISY, "velocity": "kalman"}))
    plant_ = formation_mj.build_plant(sc)
    from formation_mj.simulation import plant as plant_mod
    from formation_mj.simulation.law_stage import PythonStage, StepClock
    from formation_mj.simulation.recorder import Recorder
    from formation_mj.simulation.sources import ReferenceTable

    kw = _kwargs(sc)
    p = plant_mod.start(plant_.model, plant_.layout, q0=kw["q0"], v0=kw["v0"], estimate=None,
                        decomposition="holonomic", controller=kw["controller"], params=kw["params"], n_z=0)
    n, m = p.layout.n, p.layout.m
    refs = ReferenceTable(sc.reference, p.model.opt.timestep, 100, (3, n, m))
    part = PythonStage(p, controller=kw["controller"], params=kw["params"], refs=refs, dist=None,
                       clock=StepClock(), recorder=Recorder(101, n, m, False, None), hold=1, sensing=sc.sensing, seed=3)
    C, keep = sensed_path.context(part, p, refs=refs, dist=None, hold=1)
    state = (p.data.qvel.copy(), p.data.ctrl.copy(), p.data.time)
    assert sensed_path.probe(C, p, keep["PH"][0], refs=refs, dist=None) is None
    wrong = np.nextafter(keep["PH"][0], 2.0)
    reason = sensed_path.probe(C, p, wrong, refs=refs, dist=None)
    assert reason is not None and "numpy's order" in reason
    np.testing.assert_array_equal(p.data.qvel, state[0])
    np.testing.assert_array_equal(p.data.ctrl, state[1])
    assert p.data.time == state[2]


def test_the_sensing_scenario_runs_on_the_compiled_path():
    """scenarios/sensing.toml (a 100 Hz noisy, quantised, delayed sensor and a Kalman observer)
    reports the compiled path in its result and its metrics."""
    sc = dataclasses.replace(formation_mj.load_scenario(ROOT / "scenarios" / "sensing.toml"), duration=1.0)
    r = formation_mj.run(sc)
    m = metrics.compute(r, scenario=sc)
    assert r.control_path == m["control_path"] == "compiled", r.control_path_reason
    assert r.control_path_reason is None and m["control_path_reason"] is None



def test_a_refused_probe_or_an_unavailable_callback_keeps_the_python_callback(monkeypatch, capsys):
    """Where the probe finds another summation order, or the compiled callback is unavailable
    on this MuJoCo, a sensed run takes the Python callback with that reason (the second also
    warns) and the same numbers."""
    sc = formation_mj.scenario_from_dict(seed(duration=1.0, sensing={**NOISY, "velocity": "kalman"}))
    a, _ = _both(sc)
    monkeypatch.setattr(sensed_path, "probe", lambda *args, **kw: "probe refused by the test")
    b, _ = _both(sc)
    assert b.control_path == "python" and b.control_path_reason == "probe refused by the test"
    monkeypatch.undo()
    from formation_mj.simulation import _native

    monkeypatch.setattr(_native, "available", lambda model, data: (False, "callback made unavailable by the test"))
    monkeypatch.setattr(sim_mod, "_WARNED", set())
    capsys.readouterr()
    c, _ = _both(sc)
    assert c.control_path == "python" and c.control_path_reason == "callback made unavailable by the test"
    assert "callback made unavailable by the test" in capsys.readouterr().err
    for r in (b, c):
        for k, v in a.arrays().items():
            np.testing.assert_array_equal(r.arrays()[k], v, err_msg=k)


def _sensed_arm(agent: str, law: str, velocity: str, estimate: bool, duration=None) -> dict:
    """A bundled arm formation (:func:`test_native_inertia._arm`: 3 arm_2link or 3 arm_6dof,
    holonomic) with a 100 Hz sensor (two 5 ms steps per sample): noisy, quantised and one
    sample late, or the exact state."""
    from test_native_inertia import ESTIMATES, _arm

    d = _arm(agent, law, "holonomic", dict(ESTIMATES[agent]) if estimate else None, duration=duration)
    m = len(d["agents"]["initial_positions"][0])
    if velocity == "exact":
        d["sensing"] = {"rate": 100.0, "velocity": "exact"}
    else:
        d["sensing"] = {"rate": 100.0, "position_noise": [0.001] * m, "quantization": [0.0005] * m, "delay": 0.01,
                        "velocity": velocity, **({"cutoff": 10.0} if velocity == "differentiation" else {})}
    return d


@pytest.mark.parametrize("agent, law, velocity, estimate, decomposition", [
    ("arm_2link", "ct", "kalman", False, "holonomic"), ("arm_2link", "ct", "differentiation", True, "holonomic"),
    ("arm_2link", "smc", "kalman", True, "holonomic"), ("arm_2link", "smc", "exact", False, "holonomic"),
    ("arm_6dof", "ct", "differentiation", False, "holonomic"), ("arm_6dof", "smc", "kalman", True, "holonomic"),
    ("arm_6dof", "ct", "exact", True, "holonomic"),
    ("arm_2link", "ct", "differentiation", True, "integrated"), ("arm_2link", "smc", "kalman", False, "integrated"),
    ("arm_6dof", "smc", "differentiation", True, "integrated"), ("arm_6dof", "ct", "kalman", False, "integrated")])
def test_sensed_arms_run_fully_compiled_and_bit_identical(agent, law, velocity, estimate, decomposition,
                                                          monkeypatch):
    """Configuration-dependent agents with sensing: the sensor, the estimator, the model terms
    at the estimates (M(q^) from the estimate data's sparse M, h, and where the law reads it,
    sliding mode or the integrated decomposition's phidot, Mdot(q^, qdot^) by RNE polarisation)
    and the law all in the compiled sensed step loop, with no reason given (integrated: phi(q)
    at every stage from the model evaluated there, in the compiled callback); the Python
    callback runs the same kernels: every array bit-identical."""
    from formation_mj.simulation import sensed_stage

    d = _sensed_arm(agent, law, velocity, estimate)
    d["decomposition"] = {"kind": decomposition}
    sc = formation_mj.scenario_from_dict(d, base_dir=ROOT / "scenarios")
    calls = []
    real = sensed_stage.SensedKernelStage.steps
    monkeypatch.setattr(sensed_stage.SensedKernelStage, "steps", lambda self, *a: calls.append(1) or real(self, *a))
    a, b = _both(sc)
    _assert_identical(a, b)
    assert a.control_path_reason is None
    assert calls  # the steps were taken by the compiled sensed loop
    if velocity != "exact":
        assert np.abs(a.q_hat - a.q).max() > 1e-4  # the law saw the sensor's estimates
    else:  # the exact state at each sample (every second step), held in between
        np.testing.assert_array_equal(a.q_hat[::2], a.q[::2])
        assert not np.array_equal(a.q_hat[1::2], a.q[1::2])


def test_a_disturbed_sensed_arm_run_with_sparse_rows_is_bit_identical():
    """Disturbances the controller is half told of (F^ folded into the law's terms at each
    sample) and every second row recorded, on sliding-mode arm_2link arms with a Kalman observer."""
    d = _sensed_arm("arm_2link", "smc", "kalman", True)
    d["disturbances"] = [{"kind": "sinusoid", "agents": [1], "amplitude": [4.0, 2.5], "omega": [3.0, 5.0]},
                         {"kind": "random", "sigma": [1.0, 1.0], "bandwidth": 2.0}]
    d["estimate"]["disturbance"] = 0.5
    d["output"] = {"log_every": 2}
    sc = formation_mj.scenario_from_dict(d, base_dir=ROOT / "scenarios")
    a, b = _both(sc)
    _assert_identical(a, b)
    assert a.control_path_reason is None and a.F is not None
    quiet = formation_mj.run(dataclasses.replace(sc, disturbances=None))
    assert np.abs(quiet.T - a.T).max() > 0.1  # the disturbance reached the run


@pytest.mark.parametrize("agent, law, velocity, duration, decomposition", [
    ("arm_2link", "smc", "differentiation", 2.0, "holonomic"), ("arm_6dof", "ct", "kalman", 1.0, "holonomic"),
    ("arm_2link", "smc", "differentiation", 2.0, "integrated"), ("arm_6dof", "ct", "kalman", 0.6, "integrated")])
def test_sensed_arm_kernels_agree_with_the_numpy_sensor_estimator_model_and_law(agent, law, velocity, duration,
                                                                                decomposition, monkeypatch):
    """The kernel stage of an arm run against the plain-numpy stage (ModelTerms.evaluate at
    the estimates, numpy's Decomposition, the laws' modules, LAPACK solves; forced by refusing
    the kernel stage; for arm_6dof, and under the integrated decomposition, that run keeps the
    Python callback: the old path's compiled qdot_L does not sum in einsum's order at m = 6, and
    phi(q) at every stage is numpy's), an estimate model in both: the same run up to rounding.
    Measured: at most 7e-14 of each array's scale (integrated: 2.5e-14); 1e-11 leaves a factor 100 for that,
    while a wrong term (M or Mdot at the true state instead of the estimates, a delay off by one)
    moves the numbers by the sensor's millimetres. (Sliding mode with the Kalman observer on these
    arms amplifies rounding a hundredfold every 10 steps, on both paths alike: not comparable.)"""
    from formation_mj.simulation import sensed_stage

    d = _sensed_arm(agent, law, velocity, True, duration=duration)
    d["decomposition"] = {"kind": decomposition}
    sc = formation_mj.scenario_from_dict(d, base_dir=ROOT / "scenarios")
    a = formation_mj.run(sc)
    assert a.control_path == "compiled" and a.control_path_reason is None
    monkeypatch.setattr(sensed_stage, "gap", lambda *args: "refused by the test")
    b = formation_mj.run(sc)
    assert any(why in b.control_path_reason for why in ("refused by the test", "numpy's order", "integrated"))
    for k, v in b.arrays().items():
        np.testing.assert_allclose(a.arrays()[k], v, rtol=0, atol=1e-11 * max(1.0, np.abs(v).max()), err_msg=k)
    assert np.abs(a.q_hat - a.q).max() > 1e-4


def test_sensed_arms_keep_their_fallbacks_with_a_reason():
    """What still leaves the compiled sensed loop, each with one line: a law without a kernel
    (the sensor, estimator and law in Python at each sample, the stages compiled) and a model
    whose forward pass may need unbounded memory (contacts on: evaluated in Python), which under
    the integrated decomposition keeps the Python callback (phi(q) at every stage numpy's)."""
    d = _sensed_arm("arm_2link", "ct", "kalman", False, duration=0.1)
    d["controller"] = {"kind": "synchronization", "kp": 25.0, "kd": 10.0, "damping": 0.1, "coupling": 1.0,
                       "neighbours": [[0, 1], [1, 2], [2, 0]]}
    d["decomposition"] = {"kind": "holonomic"}
    r = formation_mj.run(formation_mj.scenario_from_dict(d, base_dir=ROOT / "scenarios"))
    assert r.control_path == "compiled"
    assert "a law without a compiled kernel" in r.control_path_reason and "\n" not in r.control_path_reason
    for decomposition, path, fragment in (("holonomic", "compiled", "evaluated in Python: its forward pass"),
                                          ("integrated", "python", "integrated decomposition")):
        d = _sensed_arm("arm_2link", "smc", "kalman", True, duration=0.1)
        d["decomposition"] = {"kind": decomposition}
        d["sim"]["contacts"] = True
        r = formation_mj.run(formation_mj.scenario_from_dict(d, base_dir=ROOT / "scenarios"))
        assert r.control_path == path
        assert fragment in r.control_path_reason and "contacts" in r.control_path_reason
        assert "\n" not in r.control_path_reason


def test_a_published_robot_with_sensing_runs_compiled_like_the_python_callback():
    """dm_control's cheetah (a file nobody here wrote; six limited hinges): the law needs its
    model at the estimates, evaluated apart; a forward pass with joint limits needs memory
    bounded by the rows its limits can make, which fit its arena (step_loop.limit_rows_fit), so
    the sensed stages run compiled, and give the Python callback's numbers bit for bit."""
    from test_native_inertia import cheetah_scenario

    d = cheetah_scenario(0.1, {"kind": "computed_torque", "kp": 100.0, "kv": 20.0},
                         sensing={"rate": 250.0, "position_noise": [0.001] * 6, "velocity": "kalman"})
    sc = formation_mj.scenario_from_dict(d)
    a, b = _both(sc)
    _assert_identical(a, b)
    assert np.abs(a.q_hat - a.q).max() > 1e-4
