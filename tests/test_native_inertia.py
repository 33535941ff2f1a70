"""The compiled control callback for configuration-dependent inertia (formation_mj.simulation._kernels,
_native): M_i(q) gathered from MuJoCo's sparse M, Mdot by RNE polarisation called from compiled
code, both decompositions, the exact model and estimate models. The Python callback is the
reference: every run here must equal it bit for bit (np.array_equal on every recorded and
derived array), and go through the compiled step loop."""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import mujoco
import numpy as np
import pytest

import formation_mj
from conftest import ROOT
from formation_mj.simulation import _kernels as K
from formation_mj.simulation import _native
from formation_mj import controllers
from formation_mj.simulation import sim as sim_mod
from formation_mj.simulation.runner import build_estimate
from formation_mj.model.scenario import read_toml
from formation_mj.simulation.sim import simulate
from formation_mj.model.terms import ModelTerms

SCENARIOS = ROOT / "scenarios"
SMC = {"kind": "sliding_mode", "lambda": 4.0, "gamma": 5.0, "m1": 1.0, "switching": "saturation",
       "boundary_layer": 0.5}
# the estimate models: believed masses, or another file (the 2-link arm with heavier links and
# other damping: its passive forces depend on the stage's velocity)
ESTIMATES = {"arm_2link": {"masses": [3.3, 3.2, 2.7]}, "arm_6dof": {"masses": [24.0, 23.0, 25.0]}}


def _arm(agent: str, law: str, decomposition: str, estimate=None, duration=None) -> dict:
    """3 arm_2link arms (arms_sync's set-up, computed torque) or 3 arm_6dof arms (its bundled
    formation), with ``law`` ("ct" or "smc") and ``decomposition``."""
    if agent == "arm_2link":
        d = read_toml(SCENARIOS / "arms_sync.toml")
        d.pop("compare")
        d["controller"] = {"kind": "computed_torque", "kp": 25.0, "kv": 10.0}
        d["duration"] = duration or 1.0
    else:
        d = read_toml(SCENARIOS / "arms_6dof_formation.toml")
        d["duration"] = duration or 0.3
    if law == "smc":
        d["controller"] = dict(SMC)
    d["decomposition"] = {"kind": decomposition}
    if estimate is not None:
        d["estimate"] = copy.deepcopy(estimate)
    return d


def _kwargs(sc):
    return dict(controller=controllers.get(sc.controller), params=sc.controller_params, reference=sc.reference,
                q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities, duration=sc.duration,
                decomposition=sc.decomposition)


def _both(sc, monkeypatch):
    """(compiled run, Python run, steps the compiled loop took) of one scenario."""
    plant = formation_mj.build_plant(sc)
    calls = []
    real = K.step_loop
    monkeypatch.setattr(K, "step_loop", lambda *a: calls.append(a[5] - a[4]) or real(*a))
    a = simulate(plant.model, plant.layout, native=True, estimate=build_estimate(sc), **_kwargs(sc))
    compiled_steps = sum(calls)
    calls.clear()
    b = simulate(plant.model, plant.layout, native=False, estimate=build_estimate(sc), **_kwargs(sc))
    assert not calls
    return a, b, compiled_steps


def _assert_identical(a, b):
    assert a.arrays().keys() == b.arrays().keys()
    for k, v in a.arrays().items():
        assert np.array_equal(v, b.arrays()[k]), k


@pytest.mark.parametrize("model", ["exact", "estimate"])
@pytest.mark.parametrize("decomposition", ["holonomic", "integrated"])
@pytest.mark.parametrize("law", ["ct", "smc"])
@pytest.mark.parametrize("agent", ["arm_2link", "arm_6dof"])
def test_compiled_and_python_callbacks_give_bit_identical_arm_runs(agent, law, decomposition, model, monkeypatch):
    """Every combination runs compiled, through the compiled step loop (every step after the
    first), with the Python callback's numbers bit for bit. The runs are not trivial: the
    arms move under gravity with errors far above round-off, and an estimate model gives a
    different run than the exact one (so the estimate is what the compiled callback used)."""
    estimate = ESTIMATES[agent] if model == "estimate" else None
    sc = formation_mj.scenario_from_dict(_arm(agent, law, decomposition, estimate), base_dir=SCENARIOS)
    a, b, steps = _both(sc, monkeypatch)
    assert a.control_path == "compiled", a.control_path_reason
    assert a.control_path_reason is None and b.control_path == "python"
    nsteps = len(a.t) - 1
    assert steps == nsteps - 1
    assert a.diverged is None and np.abs(a.e).max() > 0.1 and np.abs(a.qvel).max() > 0.1
    _assert_identical(a, b)
    if model == "estimate":
        exact = formation_mj.scenario_from_dict(_arm(agent, law, decomposition), base_dir=SCENARIOS)
        plant = formation_mj.build_plant(exact)
        c = simulate(plant.model, plant.layout, estimate=None, **_kwargs(exact))
        assert c.control_path == "compiled" and np.abs(c.T - a.T).max() > 1e-3


@pytest.mark.parametrize("law", ["ct", "smc"])
def test_an_estimate_from_another_file_runs_compiled_like_the_python_callback(law, tmp_path, monkeypatch):
    """[estimate] model = another XML (heavier links, more damping: the estimate's passive
    forces depend on the stage's velocity), integrated decomposition (phi(q) and phidot)."""
    text = (ROOT / "assets" / "arm_2link.xml").read_text()
    other = text.replace('mass="2"', 'mass="2.4"').replace('damping="0.1"', 'damping="0.35"')
    assert other != text
    (tmp_path / "arm_2link_estimate.xml").write_text(other)
    sc = formation_mj.scenario_from_dict(
        _arm("arm_2link", law, "integrated", {"model": str(tmp_path / "arm_2link_estimate.xml")}), base_dir=SCENARIOS)
    a, b, steps = _both(sc, monkeypatch)
    assert a.control_path == "compiled", a.control_path_reason
    assert steps == len(a.t) - 2
    _assert_identical(a, b)


def test_reading_the_plants_own_M_equals_evaluating_the_plant_model_apart():
    """Computed torque, holonomic, exact model: the callback reads M(q), qfrc_bias and
    qfrc_passive from the plant's data at the stage (no MuJoCo call); the same model evaluated
    in its own data (mj_fwdPosition + mj_fwdVelocity, the general path) gives the same run bit
    for bit, so reading the plant is not an approximation."""
    sc = formation_mj.scenario_from_dict(_arm("arm_6dof", "ct", "holonomic"), base_dir=SCENARIOS)
    plant = formation_mj.build_plant(sc)
    read = simulate(plant.model, plant.layout, estimate=None, **_kwargs(sc))
    apart = simulate(plant.model, plant.layout, estimate=ModelTerms(plant.model, plant.layout), **_kwargs(sc))
    assert read.control_path == apart.control_path == "compiled"
    _assert_identical(read, apart)


def test_the_compiled_mdot_equals_terms_py_bit_for_bit():
    """rne_mdot (mj_comVel + mj_rne by address) against ModelTerms._mdot on random states of
    three 6-DOF arms, velocities up to 3 rad/s (the scale s > 1 there) and below 1 (s = 1);
    the data's qvel and velocity pass are restored; and Mdot is the derivative of M along the
    motion (a central difference of M(q + t qdot) agrees to its truncation error)."""
    sc = formation_mj.scenario_from_dict(_arm("arm_6dof", "smc", "integrated"), base_dir=SCENARIOS)
    plant = formation_mj.build_plant(sc)
    model, lay = plant.model, plant.layout
    ref, mine = ModelTerms(model, lay), ModelTerms(model, lay)
    fns, reason = _native.rne_functions()
    assert reason is None, reason
    rng = np.random.default_rng(3)
    n, m = lay.n, lay.m
    W, Cb, out = np.zeros((8, n * m)), np.zeros((n, m, m)), np.zeros((n, m, m))
    for speed in (3.0, 0.5):
        q, v = rng.uniform(-2, 2, n * m), rng.uniform(-speed, speed, n * m)
        expected = ref.evaluate(q, v).Mdot.copy()
        d = mine.data
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_fwdPosition(model, d)
        mujoco.mj_fwdVelocity(model, d)
        cvel = d.cvel.copy()
        K.rne_mdot(fns[0], fns[1], model._address, d._address, d.qvel, m, W, Cb, out)
        assert np.array_equal(out, expected)
        assert np.array_equal(d.qvel, v) and np.array_equal(d.cvel, cvel)
        eps = 1e-6
        Ms = [ModelTerms(model, lay).evaluate(q + s * eps * v, v).M.copy() for s in (1, -1)]
        np.testing.assert_allclose(out, (Ms[0] - Ms[1]) / (2 * eps), atol=1e-6 * max(1.0, np.abs(out).max()))


def test_without_mj_rne_the_laws_that_need_mdot_say_so_and_the_others_stay_compiled(monkeypatch):
    """When mj_rne / mj_comVel cannot be called (here: the check is made to fail), a run that
    needs Mdot (sliding mode) takes the Python callback with that reason and the same numbers;
    computed torque under the holonomic decomposition needs no MuJoCo call and stays compiled."""
    sc = formation_mj.scenario_from_dict(_arm("arm_2link", "smc", "holonomic"), base_dir=SCENARIOS)
    plant = formation_mj.build_plant(sc)
    compiled = simulate(plant.model, plant.layout, estimate=None, **_kwargs(sc))
    assert compiled.control_path == "compiled", compiled.control_path_reason
    monkeypatch.setattr(_native, "rne_functions", lambda: (None, "mj_rne made unavailable by the test"))
    python = simulate(plant.model, plant.layout, estimate=None, **_kwargs(sc))
    assert python.control_path == "python" and python.control_path_reason == "mj_rne made unavailable by the test"
    _assert_identical(compiled, python)
    ct = formation_mj.scenario_from_dict(_arm("arm_2link", "ct", "holonomic"), base_dir=SCENARIOS)
    r = simulate(plant.model, plant.layout, estimate=None, **_kwargs(ct))
    assert r.control_path == "compiled", r.control_path_reason


def test_the_rne_signature_check_reads_the_bindings():
    assert _native._arguments("mj_rne") == ("m", "d", "flg_acc", "result")
    assert _native._arguments("mj_comVel") == ("m", "d")
    assert _native._arguments("no_such_function") is None


def _cheetah() -> Path:
    spec = importlib.util.find_spec("dm_control")
    if spec is None:
        pytest.fail("dm-control is not installed: it is in the test extra (pip install -e '.[test]')")
    return Path(spec.submodule_search_locations[0]) / "suite" / "cheetah.xml"


def cheetah_scenario(duration: float, controller: dict, **extra) -> dict:
    """Three dm_control cheetahs side by side, their planar root locked (six limited hinges
    each), a slow ramp of the average and a small formation offset."""
    return {"name": "cheetahs", "duration": duration,
            "sim": {"timestep": 0.002, "integrator": "RK4", "control": "continuous", "gravity": [0, 0, -9.81]},
            "agents": {"model": str(_cheetah()), "count": 3, "lock_joints": ["root*"],
                       "base_positions": [[0, 0, 0], [0, 1.5, 0], [0, 3, 0]],
                       "initial_positions": [[0.1, -0.2, 0.1, -0.3, 0.2, -0.1], [0.0, 0.1, -0.1, -0.4, 0.0, 0.1],
                                             [-0.1, 0.0, 0.2, -0.5, 0.1, 0.0]]},
            "average": {"kind": "polynomial", "coefficients": [[0.0, 0.2]] * 3 + [[-0.4, 0.2]] + [[0.0, 0.2]] * 2},
            "formation": {"initial": [[0.1, 0.0, 0.0, 0.0, 0.0, 0.0]] * 2},
            "controller": controller, **extra}


@pytest.mark.parametrize("law", ["ct", "smc"])
def test_a_published_robot_with_joint_limits_runs_compiled_steps_and_all(law, monkeypatch):
    """dm_control's cheetah (a file nobody here wrote), its planar root locked: six limited
    hinge joints. A limit adds constraint rows only near its range's ends, but never more than
    a row per side, and those fit its arena (step_loop.limit_rows_fit): so the steps run in the
    compiled loop (all but the first, through the bindings), and sliding mode's plant model,
    evaluated apart, in the compiled callback too. The numbers are the Python callback's."""
    d = cheetah_scenario(0.5, {"kind": "computed_torque", "kp": 100.0, "kv": 20.0} if law == "ct" else dict(SMC))
    sc = formation_mj.scenario_from_dict(d)
    a, b, steps = _both(sc, monkeypatch)
    assert steps == round(sc.duration / sc.sim.timestep) - 1
    assert a.control_path == "compiled", a.control_path_reason
    assert a.diverged is None and np.abs(a.qvel).max() > 0.1
    _assert_identical(a, b)


@pytest.mark.parametrize("law", ["ct", "smc"])
def test_runs_that_press_on_their_joint_limits_run_compiled_like_the_python_callback(law, monkeypatch):
    """The cheetahs' average ramps at 1.5 rad/s for 1 s, far past every joint's range (ffoot's
    is +-28 degrees): their limits hold them, so the constraint rows come and go during the
    compiled steps (the arena use varies with them), and the runs still equal the Python
    callback's bit for bit."""
    d = cheetah_scenario(1.0, {"kind": "computed_torque", "kp": 100.0, "kv": 20.0} if law == "ct" else dict(SMC))
    d["average"]["coefficients"] = [[0.0, 1.5]] * 6
    sc = formation_mj.scenario_from_dict(d)
    plant = formation_mj.build_plant(sc)
    a, b, steps = _both(sc, monkeypatch)
    assert steps == round(sc.duration / sc.sim.timestep) - 1 and a.control_path == "compiled", a.control_path_reason
    joint = {int(adr): j for j, adr in enumerate(plant.model.jnt_qposadr)}
    lo, hi = plant.model.jnt_range[[joint[int(adr)] for adr in plant.layout.qpos_adr.ravel()]].T
    q = a.q.reshape(len(a.t), -1)
    at_limit = (q > hi - 1e-2) | (q < lo + 1e-2)
    assert at_limit[-1].any() and 0 < at_limit.any(axis=1).mean() < 1  # on and off their limits
    _assert_identical(a, b)


def test_the_gap_no_longer_refuses_configuration_dependent_inertia():
    assert sim_mod._compiled_gap(native=True, fast=True) is None
    assert sim_mod._compiled_gap(native=True, fast=True, sensing="the sensed path's reason") == "the sensed path's reason"
    assert sim_mod._compiled_gap(native=True, fast=True, direct=False, reason="why") == "why"


@pytest.mark.parametrize("law, decomposition, model", [("ct", "holonomic", "exact"), ("smc", "integrated", "estimate")])
def test_sampled_control_and_disturbances_on_arms_run_compiled_like_the_python_callback(law, decomposition, model,
                                                                                        monkeypatch):
    """Zero-order hold every 4 steps and a sinusoidal disturbance, half of it known to the
    controller (F^ folded into the law's terms as the Python callback folds them), on the
    plant-read path (exact, holonomic computed torque) and the evaluated one (an estimate,
    Mdot and phi(q)): bit-identical, through the compiled step loop."""
    d = _arm("arm_2link", law, decomposition, dict(ESTIMATES["arm_2link"]) if model == "estimate" else None)
    d["sim"].update(control="sampled", control_period=0.02)
    d["disturbances"] = [{"kind": "sinusoid", "agents": [1], "amplitude": [4.0, 2.5], "omega": [3.0, 5.0]}]
    d.setdefault("estimate", {})["disturbance"] = 0.5
    sc = formation_mj.scenario_from_dict(d, base_dir=SCENARIOS)
    plant = formation_mj.build_plant(sc)
    kw = {**_kwargs(sc), "control": sc.sim.control, "control_period": sc.sim.control_period,
          "disturbances": sc.disturbances, "disturbance_belief": sc.estimate.disturbance}
    calls = []
    real = K.step_loop
    monkeypatch.setattr(K, "step_loop", lambda *a: calls.append(a[5] - a[4]) or real(*a))
    a = simulate(plant.model, plant.layout, native=True, estimate=build_estimate(sc), **kw)
    assert a.control_path == "compiled", a.control_path_reason
    assert sum(calls) == len(a.t) - 2
    b = simulate(plant.model, plant.layout, native=False, estimate=build_estimate(sc), **kw)
    _assert_identical(a, b)
    quiet = simulate(plant.model, plant.layout, estimate=build_estimate(sc), **{**kw, "disturbances": None})
    assert np.abs(quiet.T - a.T).max() > 0.1  # the disturbance reached the run


@pytest.mark.parametrize("model", ["exact", "estimate"])
def test_a_diverging_arm_run_stops_at_the_same_step_on_both_paths(model):
    """Sliding mode with lambda = 120 at h = 0.02 s (lambda h = 2.4: outside RK4's stable range
    for the sliding surface) blows up within a few steps: Mdot, phi(q) and the evaluated model
    see huge states inside compiled code; the run stops with the Python callback's divergence
    (time and reason) and arrays."""
    d = _arm("arm_2link", "smc", "integrated", dict(ESTIMATES["arm_2link"]) if model == "estimate" else None)
    d["sim"]["timestep"] = 0.02
    d["duration"] = 4.0
    d["controller"].update({"lambda": 120.0, "gamma": 40.0})
    sc = formation_mj.scenario_from_dict(d, base_dir=SCENARIOS)
    plant = formation_mj.build_plant(sc)
    a = simulate(plant.model, plant.layout, native=True, estimate=build_estimate(sc), **_kwargs(sc))
    b = simulate(plant.model, plant.layout, native=False, estimate=build_estimate(sc), **_kwargs(sc))
    assert a.control_path == "compiled", a.control_path_reason
    assert a.diverged is not None and a.diverged == b.diverged and a.diverged[0] < 1.0
    _assert_identical(a, b)


def test_a_constant_inertia_estimate_of_arms_under_the_holonomic_decomposition():
    """Through the Python API a configuration-dependent plant may be given a constant-inertia
    estimate (point masses here; scenario files refuse the joint mismatch): the decomposition is
    still holonomic (the plant's q_L = sum phi_i q_i with the estimate's weights), which the
    compiled callback must form too, not read the integrated q_L."""
    from formation_mj.model.agents import ASSETS_DIR
    from formation_mj.model.builder import World, build

    d = _arm("arm_2link", "ct", "holonomic")
    d["sim"]["gravity"] = [0, 0, 0]
    sc = formation_mj.scenario_from_dict(d, base_dir=SCENARIOS)
    plant = formation_mj.build_plant(sc)
    em, el, _ = build(ASSETS_DIR / "point_mass.xml", 3, world=World(timestep=0.005, gravity=(0, 0, 0)))
    assert el.constant_inertia and not plant.layout.constant_inertia
    a = simulate(plant.model, plant.layout, native=True, estimate=ModelTerms(em, el), **_kwargs(sc))
    b = simulate(plant.model, plant.layout, native=False, estimate=ModelTerms(em, el), **_kwargs(sc))
    assert a.control_path == "compiled", a.control_path_reason
    _assert_identical(a, b)


_ALLOC_PROBE = r"""
import json, sys
import numpy as np
import formation_mj
from formation_mj.simulation import _kernels as K
from numba.core.runtime import rtsys

def allocs():
    return rtsys.get_allocation_stats().alloc

K.warm_up()  # (loads kernels: numba's runtime, and its statistics, start with the first one)
try:
    allocs()
except RuntimeError as exc:  # numba ignored NUMBA_NRT_STATS=1
    print("NOSTATS " + str(exc))
    sys.exit(0)
from numba import njit

@njit
def bare(M, phi, Ms_inv, work):  # the form without scratch (work unused: the same arguments to unbox)
    K.phi_of(M, phi, Ms_inv)

@njit
def scratch(M, phi, Ms_inv, work):
    K.phi_of(M, phi, Ms_inv, work)

args = (np.ones((2, 1, 1)), np.empty((2, 1, 1)), np.empty((1, 1)), np.zeros((2, 1, 1)))
counts = []
for f in (bare, scratch, bare, scratch):
    a = allocs()
    f(*args)
    counts.append(allocs() - a)
counted = counts[2] - counts[3]  # phi_of's own arrays (sum M, its elimination)
out = {}
for name, (short, long_, base_dir) in json.loads(sys.argv[1]).items():
    got = []
    for d in (short, long_, short, long_):  # (each twice: the first pair loads what a run loads once)
        sc = formation_mj.scenario_from_dict(d, base_dir=base_dir)
        a = allocs()
        r = formation_mj.run(sc)
        got.append((allocs() - a, r.control_path, r.control_path_reason))
    out[name] = got[2:]
print("RESULT " + json.dumps({"counted": counted, "runs": out}))
"""


def test_integrated_arm_stages_allocate_nothing_in_compiled_code():
    """Under the integrated decomposition every stage forms phi(q) and phidot (and sliding
    mode's Mdot_a products, also under the holonomic one; a sensed run phi(q) at each stage and
    the model terms at each sample) in compiled code; the scratch comes with the run's context,
    so no numba heap allocation is made per step: numba's own allocation counter
    (NUMBA_NRT_STATS, in a fresh process) reads the same for a 10-step and a 60-step run.
    (Before: 16 allocations a step under computed torque, 21 under sliding mode, 5 holonomic
    sliding mode, 15 sensed.) The counter is checked to count: phi_of without scratch makes 2
    arrays more than with it."""
    import json
    import os
    import subprocess
    import sys

    cases = {}
    for agent, law, sensing, kind in (("arm_2link", "ct", None, "integrated"), ("arm_2link", "smc", None, "integrated"),
                                      ("arm_6dof", "ct", None, "integrated"), ("arm_2link", "smc", None, "holonomic"),
                                      ("arm_2link", "ct", "kalman", "integrated"),
                                      ("arm_6dof", "smc", "differentiation", "integrated")):
        pair = []
        for steps in (10, 60):
            d = _arm(agent, law, kind)
            d["duration"] = steps * d["sim"]["timestep"]
            if sensing is not None:
                m = len(d["agents"]["initial_positions"][0])
                d["sensing"] = {"rate": 100.0, "position_noise": [0.001] * m, "velocity": sensing}
            pair.append(d)
        cases[f"{agent} {law} {sensing} {kind}"] = (*pair, str(SCENARIOS))
    proc = subprocess.run([sys.executable, "-c", _ALLOC_PROBE, json.dumps(cases)], capture_output=True, text=True,
                          cwd=ROOT, env={**os.environ, "NUMBA_NRT_STATS": "1"}, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    if any(x.startswith("NOSTATS") for x in lines):
        pytest.skip(f"numba keeps no allocation statistics here: {lines}")
    got = json.loads([x for x in lines if x.startswith("RESULT ")][-1][7:])
    assert got["counted"] == 2
    for name, ((short, path, why), (long_, path2, why2)) in got["runs"].items():
        assert path == path2 == "compiled" and why is None and why2 is None, (name, why, why2)
        assert long_ == short, f"{name}: {(long_ - short) / 50} numba heap allocations per step"


def _limited_chain(n: int, memory: str) -> str:
    bodies = "".join('<body pos="0 0 .1"><joint type="hinge" axis="1 0 0" range="-0.5 0.5" limited="true"/>'
                     '<geom size=".05" mass="1"/>' for _ in range(n))
    return (f'<mujoco><size memory="{memory}"/><option><flag contact="disable"/></option>'
            f'<worldbody>{bodies}{"</body>" * n}</worldbody></mujoco>')


def test_limits_whose_rows_do_not_fit_the_arena_keep_the_steps_in_python():
    """A chain of 50 limited hinges: with every side of every limit active (100 rows) its
    forward pass uses ~30 kB on mujoco 4.1 and ~270 kB on 4.0 (whose solver keeps more per row).
    In a 4 MB arena that fits (the steps may run compiled); in 100 kB it does not (more than a
    quarter; on 4.0 the check's own forward pass runs out of stack, which is no fit either), although the chain at rest uses ~10 kB: a state that presses on its limits could
    exhaust the arena inside compiled code, where a MuJoCo error ends the process, so the steps
    stay in Python."""
    from formation_mj.simulation.step_loop import LIMIT_ARENA_SHARE, bounded_memory, limit_rows_fit

    big = mujoco.MjModel.from_xml_string(_limited_chain(50, "4M"))
    small = mujoco.MjModel.from_xml_string(_limited_chain(50, "100K"))
    assert limit_rows_fit(big) and bounded_memory(big)
    assert not limit_rows_fit(small) and not bounded_memory(small)
    d = mujoco.MjData(small)
    mujoco.mj_forward(small, d)  # at rest (no limit active) it would have looked bounded
    assert d.nefc == 0 and d.maxuse_arena + d.maxuse_stack < LIMIT_ARENA_SHARE * small.narena
    assert big.jnt_margin.max() == 0  # (the model itself is untouched: the check works on a copy)
