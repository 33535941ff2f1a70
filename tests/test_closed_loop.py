"""Closed-loop behaviour: computed torque against the error dynamics it promises, sliding mode,
sampled control, determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import formation_mj
from conftest import SMC, analytic_error, rk4_amplification, seed


def _run(d):
    return formation_mj.run(formation_mj.scenario_from_dict(d))


def _rk4_propagation(kp, kv, h, x0, N):
    R = rk4_amplification(kp, kv, h)
    out = np.empty((N, 2))
    x = x0.copy()
    for k in range(N):
        out[k] = x
        x = R @ x
    return out


def _error_vs_linear(result, kp, kv):
    """Max deviations of every recorded (e, edot) from R(hA)^k x0 and from exp(A t) x0."""
    h = result.t[1] - result.t[0]
    worst_discrete = worst_continuous = 0.0
    N = len(result.t)
    n, m = result.e.shape[1:]
    for i in range(n):
        for k in range(m):
            x0 = np.array([result.e[0, i, k], result.edot[0, i, k]])
            rec = np.column_stack([result.e[:, i, k], result.edot[:, i, k]])
            worst_discrete = max(worst_discrete, np.abs(rec - _rk4_propagation(kp, kv, h, x0, N)).max())
            worst_continuous = max(worst_continuous, np.abs(rec - analytic_error(kp, kv, result.t, x0)).max())
    return worst_discrete, worst_continuous


@pytest.mark.parametrize("kp,kv", [(10.0, 5.0), (4.0, 1.0), (2.0, 3.0)])
def test_computed_torque_point_masses_follows_rk4_error_dynamics(kp, kv):
    """Seed set-up (initial errors ~10), exact model, continuous RK4 control, dt 0.01, 20 s.

    The closed loop is e'' + kv e' + kp e = 0 in continuous time. RK4 applied to it gives
    x_k = R(hA)^k x_0 exactly when the reference is a polynomial of degree <= 4; the seed's
    formation transition (10 s - 21 s) is piecewise cubic and q_L^d is quadratic; RK4 has
    stage order 1, so a non-constant reference leaves a local defect O(h^5 |A|^3 |qdd^d|)
    (~5e-11 per step here) that the error dynamics accumulate to a few 1e-9: the 1e-8 bound.
    (With the report's stated kp = 5, kv = 10 the larger |A|^3 gives 1.2e-8, which is why that
    pair is not in this list; see the next test for the case where RK4 is exact.)
    Against exp(At) x0 the RK4 global error is O((h |lambda|)^4 |x0|): these gains have
    h |lambda| <= 0.032 and measure 2.0e-7 (10, 5), 5.1e-8 (4, 1), 1.2e-8 (2, 3): bound 1e-6.
    Stiffer gains leave more (25, 10: h |lambda| = 0.05, 5.5e-6), as RK4 must.
    """
    r = _run(seed(controller={"kind": "computed_torque", "kp": kp, "kv": kv}))
    assert np.abs(r.e[0]).max() > 5  # the errors start at order 10
    discrete, continuous = _error_vs_linear(r, kp, kv)
    assert discrete <= 1e-8, discrete
    assert continuous <= 1e-6, continuous


def test_computed_torque_with_linear_reference_is_rk4_exact():
    """With a constant formation and a constant-velocity q_L^d the reference has no second
    derivative, RK4's stage defects vanish, and the recorded error is R(hA)^k x_0 to round-off
    (measured 1.1e-13 after 2000 steps from errors of 10; bound 1e-11)."""
    r = _run(seed(formation={"initial": [[0, 10], [0, 10], [0, 10]], "transitions": [], "_replace": True},
                  average={"coefficients": [[1.0, 0.5], [0.0, -0.3]]}))
    discrete, _ = _error_vs_linear(r, 10.0, 5.0)
    assert discrete <= 1e-11, discrete


PLANAR = dict(
    agents={"model": "planar_body_offset", "count": 3, "masses": [3.0, 5.0, 2.0],
            "initial_positions": [[1, 2, 0.3], [-4, 0, -0.2], [3, -5, 0.4]], "_replace": True},
    average={"kind": "polynomial", "coefficients": [[0, 0.5, 0.02], [0, 0, 0.03], [0, 0.2, 0]], "_replace": True},
    formation={"initial": [[0, 4, 0], [4, -4, 0.5]],
               "transitions": [{"start": 5.0, "end": 12.0, "to": [[3, 3, 1.0], [-3, 0, -0.5]]}], "_replace": True},
)
DAMPED = dict(
    agents={"model": "damped_geared", "count": 4, "masses": [2.0, 1.0, 3.0, 0.5],
            "initial_positions": [[0, 0], [-2, -1], [-3, 2], [-1, 3]], "_replace": True},
)


@pytest.mark.parametrize("case,kp,kv,dt,bound", [
    (PLANAR, 10.0, 5.0, 0.01, 1e-6), (PLANAR, 4.0, 2.0, 0.01, 1e-6), (PLANAR, 10.0, 5.0, 0.005, 1e-7),
    (DAMPED, 10.0, 5.0, 0.01, 1e-6), (DAMPED, 10.0, 5.0, 0.005, 1e-7)],
    ids=["offset-10-5", "offset-4-2", "offset-10-5-dt0.005", "damped-geared", "damped-geared-dt0.005"])
def test_computed_torque_configuration_dependent_and_damped_agents(case, kp, kv, dt, bound):
    """planar_body_offset (M depends on theta, C != 0) and an agent with damping, a spring,
    armature and gears 4 / -2.5: the recorded error follows exp(At) x0.

    Initial errors are of order 10 m (and 0.3 rad). RK4 is not exact for the error system on
    this curved reference; what is left is RK4's own O(h^4) global error, measured (exp(At)
    deviation, default holonomic decomposition): offset body 1.7e-7 at dt 0.01 and 1.1e-8 at
    dt 0.005 (6.4e-7 and 4.0e-8 under the integrated one, the 16x ratio of a 4th-order
    method); damped/geared 2.0e-7 and 1.3e-8. The 1e-7 target is reached at dt = 0.005; at
    dt = 0.01 the bound is 1e-6.
    """
    d = seed(**{k: dict(v) for k, v in case.items()})
    d["controller"] = {"kind": "computed_torque", "kp": kp, "kv": kv}
    d["sim"]["timestep"] = dt
    r = _run(d)
    assert np.abs(r.e[0]).max() > 5
    _, continuous = _error_vs_linear(r, kp, kv)
    assert continuous <= bound, continuous


def test_qa_is_a_consistent_coordinate_for_configuration_dependent_agents():
    """The recorded qdot_L is the time derivative of the recorded q_L (by default the holonomic
    sum phi_i q_i with constant weights; the carried state under the integrated one): a 4th-order
    central difference matches to O(h^4) (measured 7e-9 after the 2 s transient), while the
    position-level (3.3) average of the same run is off by ~1 m/s (measured 0.95)."""
    from formation_mj.maths.decomposition import average_position
    from formation_mj.model.terms import ModelTerms

    d = seed(**{k: dict(v) for k, v in PLANAR.items()})
    sc = formation_mj.scenario_from_dict(d)
    plant = formation_mj.build_plant(sc)
    r = formation_mj.run(sc, plant=plant)
    h = r.t[1] - r.t[0]

    def fd(x):
        return (-x[4:] + 8 * x[3:-1] - 8 * x[1:-3] + x[:-4]) / (12 * h)

    vel = np.array([sc.reference(t)[1, 0] for t in r.t])
    qLdot = (r.edot[:, 0] + vel)[2:-2]
    late = r.t[2:-2] >= 2.0
    assert np.abs(fd(r.qa[:, 0]) - qLdot)[late].max() < 1e-7
    terms = ModelTerms(plant.model, plant.layout)
    q33 = np.array([average_position(terms.evaluate(q.ravel(), v.ravel()).M, q) for q, v in zip(r.q, r.qvel)])
    assert np.abs(fd(q33) - qLdot)[late].max() > 0.1
    assert np.abs(r.q[:, :, 2]).max() > 1.0  # the bodies do rotate


def _smc(switching, **extra):
    d = seed(controller=dict(SMC, switching=switching, _replace=True), duration=30.0)
    d["estimate"] = {"masses": [37, 24, 35, 9]}
    d.update(extra)
    return _run(d)


def test_sliding_mode_saturation_stays_in_boundary_layer_after_reaching():
    r = _smc("saturation")
    phi = 1.0
    inside = np.all(np.abs(r.s) <= phi, axis=(1, 2))
    assert not inside[0]  # starts outside: the reaching phase is real
    first = np.argmax(inside)
    assert r.t[first] < 10.0
    assert inside[first:].all()


def test_sliding_mode_sign_chatters_much_more_than_saturation():
    """Total variation of the control over the run: sign switching chatters (the report's
    fig. 6.7), saturation is smooth (fig. 6.8)."""
    tv = {}
    for sw in ("sign", "saturation"):
        r = _smc(sw)
        tv[sw] = np.abs(np.diff(r.ua, axis=0)).sum()
        assert np.abs(r.e[r.t > 25]).max() < 0.1  # both converge to a band
    assert tv["sign"] > 20 * tv["saturation"], tv


def test_sampled_control_runs_and_converges():
    """Zero-order hold every 0.05 s (5 steps): the computed-torque loop still converges.

    Error level vs continuous (measured, seed set-up, kp 10, kv 5): during the 10-21 s
    transition the held input leaves max |e| = 1.2e-3 m (continuous: 1.7e-9 m); once the
    formation is constant again, 25-30 s, 2.5e-8 m (continuous: 1.1e-10 m). With a 0.02 s
    period the transition error is 4.9e-4 m.
    """
    cont = _run(seed(duration=30.0))
    samp = _run(seed(duration=30.0, sim={"control": "sampled", "control_period": 0.05}))
    transition = (samp.t >= 12) & (samp.t <= 21)
    late = samp.t >= 25
    assert np.abs(samp.e[transition]).max() < 5e-3
    assert np.abs(samp.e[late]).max() < 1e-6
    assert np.abs(samp.e[late]).max() > 10 * np.abs(cont.e[late]).max()
    # the hold is real: T changes only every 5 steps
    dT = np.abs(np.diff(samp.ua, axis=0)).max(axis=(1, 2))
    changes = np.flatnonzero(dT > 0)
    assert np.all((changes + 1) % 5 == 0)


def test_runs_are_bit_identical():
    a = _smc("sign", duration=5.0)
    b = _smc("sign", duration=5.0)
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)


def test_a_plant_run_again_in_its_reset_data_gives_the_runs_of_a_new_plant():
    """A plant keeps the MjData of its last run (reset) for the next one: after a run of other
    gains and initial state, after a run that diverged and after a run that raised, a run gives
    bit for bit the arrays it gives on a newly built plant (whose data is new)."""
    base = formation_mj.scenario_from_dict(seed(duration=2.0))
    other = formation_mj.scenario_from_dict(seed(duration=1.0, controller={"kind": "computed_torque", "kp": 3.0,
                                                                           "kv": 1.0}))
    wild = formation_mj.scenario_from_dict(seed(duration=1.0))
    p = wild.controller_params  # unstable at dt = 0.01 (the scenario check refuses such gains)
    object.__setattr__(wild, "controller_params", type(p)(**{**p.__dict__, "kp": p.kp * 1e6, "kv": p.kv * 1e3}))
    fresh = formation_mj.run(base, plant=formation_mj.build_plant(base))
    plant = formation_mj.build_plant(base)
    assert formation_mj.run(wild, plant=plant).diverged is not None
    broken = formation_mj.scenario_from_dict(seed(duration=1.0))

    class Broken:
        def sample(self, times, out=None):
            raise RuntimeError("boom")

        __call__ = sample

    object.__setattr__(broken, "reference", Broken())
    for first in (other, wild, broken):
        if first is broken:
            with pytest.raises(RuntimeError, match="boom"):
                formation_mj.run(first, plant=plant)
        else:
            formation_mj.run(first, plant=plant)
        again = formation_mj.run(base, plant=plant)
        for k, v in fresh.arrays().items():
            np.testing.assert_array_equal(again.arrays()[k], v, err_msg=k)
    assert len(plant._spare) == 1  # one data, kept between the runs


@pytest.mark.parametrize("extra", [{}, {"estimate": {"masses": [40, 20, 30, 10]}},
                                   {"disturbances": [{"kind": "constant", "force": [3.0, -1.0]}]},
                                   {"sensing": {"rate": 100.0, "velocity": "exact"}}],
                         ids=["native", "native-estimate", "native-disturbances", "native-sensing"])
def test_control_callback_is_restored_even_on_error(extra):
    """The exact model, a constant-inertia estimate, disturbances and sensing run the native
    callback (the reference fails in the Python loop, which samples it in chunks; sensed runs
    of point masses are compiled too, simulation.sensed_stage)."""
    import mujoco

    def sentinel(m, d):
        pass

    mujoco.set_mjcb_control(sentinel)
    try:
        sc = formation_mj.scenario_from_dict(seed(duration=0.5, **extra))
        bad = formation_mj.scenario_from_dict(seed(duration=0.5, **extra))
        r = formation_mj.run(sc)
        assert r.control_path == "compiled", r.control_path_reason
        assert mujoco.get_mjcb_control() is sentinel
        class Broken:
            def sample(self, times, out=None):
                raise RuntimeError("boom")

            __call__ = sample

        object.__setattr__(bad, "reference", Broken())  # fails inside the control callback
        with pytest.raises(RuntimeError, match="boom"):
            formation_mj.run(bad)
        assert mujoco.get_mjcb_control() is sentinel
    finally:
        mujoco.set_mjcb_control(None)


def test_the_first_run_of_a_process_works_with_a_python_control_callback_installed():
    """The compiled path's one-time probes compile small models, and MuJoCo's compiler runs a
    forward pass: through a Python mjcb_control the bindings cannot hand it the model under
    construction ("engine error: Python exception raised"). A fresh process (nothing probed
    yet) with the caller's callback installed runs, compiled, and gets its callback back."""
    import subprocess
    import sys

    script = (
        "import mujoco, formation_mj\n"
        "from conftest import seed\n"
        "def mine(m, d):\n    pass\n"
        "mujoco.set_mjcb_control(mine)\n"
        "r = formation_mj.run(formation_mj.scenario_from_dict(seed(duration=0.2)))\n"
        "assert mujoco.get_mjcb_control() is mine\n"
        "print(r.control_path)\n")
    out = subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).parent, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "compiled"


@pytest.mark.parametrize("sim", [{}, {"control": "sampled", "control_period": 0.05}])
def test_log_every_decimates_the_record_without_changing_the_run(sim):
    """output.log_every = 4 keeps every 4th step boundary; the control still runs at every
    stage, so the kept rows are bit-identical to the full record's."""
    full = _run(seed(duration=3.0, sim=dict(sim)))
    dec = _run(seed(duration=3.0, sim=dict(sim), output={"log_every": 4}))
    assert len(dec.t) == 300 // 4 + 1
    for k, v in dec.arrays().items():
        np.testing.assert_array_equal(v, full.arrays()[k][::4], err_msg=k)


def test_sampled_at_the_timestep_holds_over_each_step():
    """sampled with control_period = timestep is a zero-order hold per step (the law is
    evaluated once per step, at its start), not continuous control."""
    cont = _run(seed(duration=2.0))
    samp = _run(seed(duration=2.0, sim={"control": "sampled", "control_period": 0.01}))
    assert np.abs(samp.e - cont.e).max() > 1e-6
    assert np.abs(samp.e[-1]).max() < 0.5 * np.abs(samp.e[0]).max()


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_mujoco_profiling_timer_is_off_during_a_run_and_restored_after(native, monkeypatch):
    """The bindings' default ``mjcb_time`` reads the clock at each of a step's 82 timer calls;
    a run sets it to NULL (simulation._native.timer_off): the run's data counts its timed
    sections with zero duration, the timer is back after the run (a step then has a
    duration) and after a run that raised, and the run's arrays are those of a run with the
    timer on, bit for bit."""
    import ctypes
    import contextlib

    import mujoco

    from formation_mj import controllers
    from formation_mj.simulation import _native
    from formation_mj.simulation.sim import simulate

    sc = formation_mj.scenario_from_dict(seed(duration=0.5))
    plant = formation_mj.build_plant(sc)
    slot = ctypes.c_void_p.in_dll(_native._library(), "mjcb_time")
    default = slot.value
    assert default, "the bindings no longer install a default timer: timer_off has nothing to do"
    kw = dict(controller=controllers.get(sc.controller), params=sc.controller_params, reference=sc.reference,
              estimate=None, q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities, duration=sc.duration,
              native=native)
    d = mujoco.MjData(plant.model)
    off = simulate(plant.model, plant.layout, data=d, **kw)
    assert off.control_path == ("compiled" if native else "python")
    step = d.timer[mujoco.mjtTimer.mjTIMER_STEP]
    assert step.number == 50 and step.duration == 0.0
    assert slot.value == default
    mujoco.mj_step(plant.model, d)
    assert d.timer[mujoco.mjtTimer.mjTIMER_STEP].duration > 0.0  # the bindings' timer is back

    class Broken:
        def sample(self, times, out=None):
            raise RuntimeError("boom")

        __call__ = sample

    with pytest.raises(RuntimeError, match="boom"):
        simulate(plant.model, plant.layout, **{**kw, "reference": Broken()})
    assert slot.value == default

    monkeypatch.setattr(_native, "timer_off", contextlib.nullcontext)
    d_on = mujoco.MjData(plant.model)
    on = simulate(plant.model, plant.layout, data=d_on, **kw)
    assert d_on.timer[mujoco.mjtTimer.mjTIMER_STEP].duration > 0.0  # (this run was timed)
    for k, v in on.arrays().items():
        np.testing.assert_array_equal(off.arrays()[k], v, err_msg=k)
