"""The integrated metrics of a run that records every k-th step only (``output.log_every`` = k):
the control effort (trapezoid integral of sum_ij T_ij^2 over the step-boundary times), TV(T)
and TV(T_a) per second are those of every step, from the sums the law stage adds at every step
boundary (simulation.law_stage.StepSums), on every control path; the other figures stay
sampled at the recorded rows.

The tolerance. The run itself does not depend on k (tests/test_closed_loop.py: the kept rows
are bit for bit the full record's), so the k = 1 run's rows and the k > 1 run's sums add the
very same T and T_a values at the very same times: only the order of the additions differs
(numpy's pairwise sums over the rows, one boundary after the other in the law stage). Every term
is >= 0 (the effort's y_k dt_k, the |differences|), so each order is within N eps (relative) of
the exact sum: N = 210 boundaries, 5e-14; rel = 1e-12 leaves a margin and is still far below
what the rows alone give (tens of per cent, :func:`test_the_rows_alone_are_far_off`).
(``log_every`` must divide the step count, so k = 7 divides the 210 steps here too; it is not
a divisor of 10, so the two decimated runs keep different rows.)
"""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, SMC, seed
from formation_mj import controllers
from formation_mj.simulation import _kernels
from formation_mj.simulation.runner import build_estimate
from formation_mj.simulation.sim import simulate
from formation_mj.sinks import metrics
from test_native_inertia import _arm

KEYS = ("control_effort", "total_variation_T_per_s", "total_variation_Ta_per_s")
RTOL = 1e-12  # summation order only (module docstring)
NOISY = {"rate": 100.0, "position_noise": [0.002, 0.002], "quantization": [0.001, 0.001], "delay": 0.01,
         "velocity": "kalman"}


def _sync(**extra) -> dict:
    """sync_fig2_1 (a law without a kernel: the numpy stage), 210 steps."""
    d = tomllib.loads((ROOT / "scenarios" / "sync_fig2_1.toml").read_text())
    d.pop("compare", None)
    d["duration"] = 210 * d["sim"]["timestep"]
    d.update(extra)
    return d


CASES = {
    "ct": seed(duration=2.1),
    "ct-sampled": seed(duration=2.1, sim={"control": "sampled", "control_period": 0.05}),
    "smc-sign": seed(duration=2.1, controller={**SMC, "switching": "sign", "_replace": True},
                     estimate={"masses": [37, 24, 35, 9]}),
    # configuration-dependent inertia (arms_sync's 2-link arms, 5 ms steps): phi(q) at every stage; sliding mode
    "arm-integrated": _arm("arm_2link", "ct", "integrated", duration=1.05),
    "arm-smc": _arm("arm_2link", "smc", "holonomic", duration=1.05),
    "sensed": seed(duration=2.1, sensing=dict(NOISY)),
    "sensed-slow": seed(duration=2.1, sensing={**NOISY, "rate": 25.0, "delay": 0.08}),  # the law held over 4 steps
    "sync": _sync(),
    "sync-sensed": _sync(sensing={"rate": 100.0, "position_noise": [1e-3], "velocity": "differentiation",
                                  "cutoff": 20.0}),
}


def _kwargs(sc, log_every: int) -> dict:
    return dict(controller=controllers.get(sc.controller), params=sc.controller_params, reference=sc.reference,
                q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities, duration=sc.duration,
                control=sc.sim.control, control_period=sc.sim.control_period, log_every=log_every,
                disturbances=sc.disturbances, disturbance_belief=sc.estimate.disturbance, sensing=sc.sensing,
                seed=sc.seed, decomposition=sc.decomposition, estimate=build_estimate(sc))


def _run(sc, log_every: int, native: bool, **kw):
    plant = formation_mj.build_plant(sc)
    return simulate(plant.model, plant.layout, native=native, **_kwargs(sc, log_every), **kw)


def _figures(result) -> dict:
    m = metrics.compute(result)
    return {k: m.get(k) for k in KEYS + ("integrals_from",)}


def _rows_only(result) -> dict:
    """The figures from the recorded rows alone (what the metrics were before the step sums)."""
    result.step_sums = None
    return _figures(result)


def _assert_close(got: dict, want: dict) -> None:
    for k in KEYS:
        assert got[k] == pytest.approx(want[k], rel=RTOL, abs=0), (k, got[k], want[k])


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
@pytest.mark.parametrize("case", list(CASES))
def test_integrals_with_sparse_rows_are_those_of_every_step(case, native):
    sc = formation_mj.scenario_from_dict(copy.deepcopy(CASES[case]), base_dir=ROOT / "scenarios")
    full = _run(sc, 1, native)
    want = _figures(full)
    if native and case != "sync":  # (the numpy law of sync_fig2_1 runs on the Python callback)
        assert full.control_path == "compiled", full.control_path_reason
    else:
        assert full.control_path == "python"
    assert want["control_effort"] > 0 and want["total_variation_T_per_s"] > 0
    for k in (10, 7):
        r = _run(sc, k, native)
        assert len(r.t) == 210 // k + 1 and r.control_path == full.control_path
        got = _figures(r)
        _assert_close(got, want)  # (before the step sums, the rows' figures: the effort 0.3-11 % off here)
        assert got["integrals_from"] == want["integrals_from"] == "every step" and full.log_every == 1
        assert r.step_sums["steps"] == 210 and r.step_sums["t1"] == r.t[-1] and r.step_sums["t0"] == r.t[0]
    # the k = 1 run's own sums agree with its rows too (same terms, other order)
    full.log_every = 10  # (read the sums)
    _assert_close(_figures(full), want)


def test_the_rows_alone_are_far_off():
    """What the metrics were before the step sums (the figures of the recorded rows): the t = 0
    force spike of computed torque counted as lasting k steps, sliding mode's chattering between
    the rows not seen; the note's figures (README, output.log_every) at k = 100 over 50 s."""
    ct = formation_mj.scenario_from_dict(seed(duration=50.0))
    sign = formation_mj.scenario_from_dict(seed(duration=50.0, controller={**SMC, "switching": "sign",
                                                                           "_replace": True}))
    for sc, key, lo, hi in ((ct, "control_effort", 4.0, 7.0), (sign, "total_variation_T_per_s", 0.0, 0.5)):
        want = _figures(_run(sc, 1, True))
        r = _run(sc, 100, True)
        _assert_close(_figures(r), want)
        rows = _rows_only(r)
        assert rows["integrals_from"] == "recorded rows"
        assert lo < rows[key] / want[key] < hi, (key, rows[key], want[key])


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_a_diverged_run_sums_up_to_its_last_valid_step(native):
    """A run that blows up (huge gains for the timestep): the sums stop where the rows of the
    k = 1 run stop, at the start of the step after which the divergence was found."""
    sc = formation_mj.scenario_from_dict(seed(duration=2.1))
    p = sc.controller_params
    object.__setattr__(sc, "controller_params", type(p)(**{**p.__dict__, "kp": p.kp * 1e6, "kv": p.kv * 1e3}))
    full = _run(sc, 1, native)
    assert full.diverged is not None and len(full.t) < 211
    want = _figures(full)
    for k in (10, 7):
        r = _run(sc, k, native)
        assert r.diverged == full.diverged
        assert r.step_sums["steps"] == len(full.t) - 1 and r.step_sums["t1"] == full.t[-1]
        _assert_close(_figures(r), want)


class _Stop:
    """A progress callback that presses Ctrl-C once, at its first call after step 0."""

    def __init__(self):
        self.pressed = False

    def __call__(self, k: int, nsteps: int) -> None:
        if k > 0 and not self.pressed:
            self.pressed = True
            raise KeyboardInterrupt


@pytest.mark.parametrize("native, duration", [(True, 42.0), (False, 3.5)], ids=["compiled", "python"])
def test_an_interrupted_run_sums_up_to_its_completed_steps(native, duration):
    """Ctrl-C (from the progress callback: at step 250 of the Python loop, at the end of the
    compiled loop's first 4096-step chunk): the law stage has taken the boundary of the step
    it stopped in, the rows (and so the sums) end one boundary earlier, as the k = 1 run's."""
    sc = formation_mj.scenario_from_dict(seed(duration=duration))
    full = _run(sc, 1, native, progress=_Stop(), catch_interrupt=True)
    assert full.interrupted is not None and 200 < len(full.t) < round(duration / 0.01)
    want = _figures(full)
    for k in (10, 7):
        r = _run(sc, k, native, progress=_Stop(), catch_interrupt=True)
        assert r.interrupted is not None and r.step_sums["steps"] == len(full.t) - 1
        assert r.step_sums["t1"] == full.t[-1]
        _assert_close(_figures(r), want)


def test_step_sums_kernel_against_the_rows_formulas():
    """The kernel on random forces at uneven times: the rows' trapezoid and total variations."""
    rng = np.random.default_rng(3)
    N, n, m = 500, 5, 3
    t = np.cumsum(rng.uniform(0.001, 0.02, N))
    T, Ta = rng.standard_normal((2, N, n, m)) * 50
    S, P = np.zeros(_kernels.SUMS_SIZE), np.zeros((2, n, m))
    for k in range(N):
        _kernels.step_sums(S, P, t[k], T[k], Ta[k])
    y = (T ** 2).sum(axis=(1, 2))
    assert S[_kernels.SUMS_EFFORT] == pytest.approx(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)), rel=RTOL)
    assert S[_kernels.SUMS_TV] == pytest.approx(np.abs(np.diff(T, axis=0)).sum(), rel=RTOL)
    assert S[_kernels.SUMS_TVA] == pytest.approx(np.abs(np.diff(Ta, axis=0)).sum(), rel=RTOL)
    assert (S[_kernels.SUMS_T0], S[_kernels.SUMS_T1], S[_kernels.SUMS_COUNT]) == (t[0], t[-1], N)
    before = S[_kernels.SUMS_BEFORE:_kernels.SUMS_BEFORE + 4]  # the sums without the last boundary
    y1 = y[:-1]
    assert before[0] == pytest.approx(np.sum(0.5 * (y1[1:] + y1[:-1]) * np.diff(t[:-1])), rel=RTOL)
    assert before[1] == pytest.approx(np.abs(np.diff(T[:-1], axis=0)).sum(), rel=RTOL)
    assert before[3] == t[-2]
