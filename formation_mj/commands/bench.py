"""Performance benchmark: ``python -m formation_mj.commands.bench [--quick] [--json PATH]``.

Every figure is a *ratio* measured in one process run, because the machines this runs on are
shared and noisy: each timed thing runs ``--repeats`` times, interleaved with its bare-physics
baseline (bare, measured, bare, measured, ...), and the best (minimum) wall time of each is used.
All samples are kept in the JSON.

Sections (keys of the JSON document):

* ``seed``: ``scenarios/seed_ch6_ct.toml`` run as ``formation-mj run`` does it minus process
  start-up (build the plant, :func:`formation_mj.run`, write the rrd to a temporary file) ÷
  bare ``mujoco.mj_step`` of the same compiled model for the same number of steps (fresh
  MjData, same initial state, no controller); the simulation-only ratio (``run`` with the plant
  already built) separately. Both again ÷ the bare loop with the bindings' default profiling
  timer on (``*_vs_timer``): every other bare figure has it off, as a run has (see
  :func:`bare_steps`), so that the ratios compare the same physics.
* ``scaling``: point-mass groups at n = 10, 100, 1000 (computed torque, 10 s, dt 0.01, RK4,
  continuous): ratio to bare physics, microseconds per step, and the growth t(1000)/t(100);
  also the ratio with every array the run derives on access (qa, qa_des, e, edot, u, T_a;
  see :class:`formation_mj.simulation.sim.Result`) computed after it.
* ``dense``: the same runs with :class:`DenseComputedTorque` and :class:`DenseModelTerms`, a
  deliberately dense reference implementation (mn x mn S, block-diagonal M, M_a = S^-T M S^-1
  by ``np.linalg.solve``, dense C_a q̇_a, inertia read through ``mujoco.mj_fullM``). Where a
  full dense run would exceed the time budget, only the first steps are timed and the per-step
  time is extrapolated; the output says so.
* ``memory``: peak RSS (VmHWM) of the n = 1000, 10 s run with the rrd recording written,
  measured inside a fresh subprocess so that this process's allocations do not count.
* ``arms``: configuration-dependent agents, 3 bundled ``arm_6dof`` arms (their formation
  scenario) and 3 ``arm_2link`` arms (``arms_sync`` with computed torque), computed torque with
  the exact model, 4000 RK4 steps: :func:`formation_mj.run` on the built plant ÷ bare
  ``mj_step`` of the same compiled model, interleaved, best of ``--repeats``.
* ``large``: n = 10 000 point masses (grid scenario, 1 s) in a fresh subprocess: build_plant
  seconds, run / bare (best of ``--repeats``, interleaved) and the subprocess's peak RSS;
  ``--large`` also builds 20 000 point masses and runs them for 3 steps (``large.check``).
* ``sweep``: the 2-worker speed-up of a sweep (the bundled spec, 32 runs) over one worker,
  through the same process pool; the pool's one-time fork-server start-up is reported apart.
  And the per-job overhead: per job, in its worker, the share of the job's wall time (from
  taking the job to its pickled result) that is not its simulation (``Result.wall_time``, the
  step loop), the median over the jobs of the 1-worker runs (see :func:`job_overhead`).

``--only SECTION`` runs one section (its figures and targets alone).

numpy's BLAS/LAPACK is limited to one thread by default (``--blas-threads``; the script restarts
itself with ``OPENBLAS_NUM_THREADS`` etc. set, since the limit must precede numpy's import), so
the dense path uses the same single core as the structured path and the physics.

Targets (printed next to each figure; judged in the full mode only): seed <= 2x bare (its
simulation alone <= 1.2x), n = 1000 <= 1.2x bare, t(1000)/t(100) <= 12, peak RSS <= 1 GB, 2-worker sweep >= 1.8x,
sweep per-job overhead <= 10 % of a job,
3 x arm_6dof <= 2x bare, 3 x arm_2link <= 1.5x bare.
n = 10 000 point masses: build <= 10 s, run <= 1.3x bare, peak RSS <= 4 GB.
``--quick`` is a smoke mode with tiny sizes (the test suite runs it); its figures are not
comparable with the targets and are marked n/a.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from .. import __version__, build_plant, load_scenario, run, scenario_from_dict
from ..controllers import Output
from ..controllers import get as get_controller
from ..controllers import computed_torque as _ct
from ..maths.decomposition import block_diag, dense_S
from ..model.scenario import read_toml
from ..simulation import _native
from ..simulation.runner import build_estimate
from ..simulation.sim import simulate
from ..model.terms import ModelTerms

ROOT = Path(__file__).resolve().parents[2]
SEED_SCENARIO = ROOT / "scenarios" / "seed_ch6_ct.toml"

TARGETS = {
    "seed_ratio": ("<=", 2.0),  # (issue 17 raised these: 3x and 1.3x before)
    "seed_sim_ratio": ("<=", 1.2),
    # the same two ÷ a bare loop with the bindings' default profiling timer on (a plain user loop; the
    # figures above divide by bare physics with the timer off, as in a run: the same physics)
    "seed_ratio_vs_timer": ("<=", 2.0),
    "seed_sim_ratio_vs_timer": ("<=", 1.2),
    "n1000_ratio": ("<=", 1.2),
    "growth_1000_100": ("<=", 12.0),
    "peak_rss_bytes": ("<=", 1e9),
    "sweep_speedup_2": (">=", 1.8),
    "sweep_job_overhead": ("<=", 0.10),
    "arm_6dof_ratio": ("<=", 2.0),
    "arm_2link_ratio": ("<=", 1.5),
    "large_build_s": ("<=", 10.0),
    "large_ratio": ("<=", 1.3),
    "large_peak_rss_bytes": ("<=", 4e9),
}


@dataclasses.dataclass(frozen=True)
class Config:
    """What one benchmark run measures."""

    mode: str
    repeats: int
    seed_duration: float | None  # None: the scenario file's duration
    sizes: tuple
    duration: float
    memory_n: int
    memory_duration: float
    dense_budget: float  # seconds of dense stepping per size and repeat before extrapolating
    dense_min_steps: int
    dense_max_steps: int | None = None  # cap on timed dense steps (quick: exercises extrapolation)
    arm_steps: int = 4000
    large_n: int = 10000  # the large-group figure: build seconds, run / bare, peak RSS
    large_duration: float = 1.0
    check_n: int | None = None  # --large: this many point masses must build and run (a few steps)


FULL = Config(mode="full", repeats=3, seed_duration=None, sizes=(10, 100, 1000), duration=10.0,
              memory_n=1000, memory_duration=10.0, dense_budget=20.0, dense_min_steps=5)
QUICK = Config(mode="quick", repeats=2, seed_duration=1.0, sizes=(3, 6, 12), duration=0.2,
               memory_n=6, memory_duration=0.2, dense_budget=2.0, dense_min_steps=5, dense_max_steps=10,
               arm_steps=100, large_n=40, large_duration=0.05)


# ---------------------------------------------------------------------------------------------
# The dense reference implementation.
class DenseModelTerms(ModelTerms):
    """The controller's model terms with the inertia read densely: ``mujoco.mj_fullM`` into an
    nv x nv array at every evaluation, the per-agent blocks sliced out of it. h and Ṁ are the
    structured source's (they are not what the contrast is about)."""

    def __init__(self, model: mujoco.MjModel, layout):
        super().__init__(model, layout)
        self.evaluations = 0
        self.M_full = np.zeros((model.nv, model.nv))
        idx = np.asarray(layout.dof_adr)
        self._rows = idx[:, :, None]
        self._cols = idx[:, None, :]

    def evaluate(self, qpos, qvel, act=None):
        self.evaluations += 1
        terms = super().evaluate(qpos, qvel, act)
        mujoco.mj_fullM(self.model, self.data, self.M_full)
        terms.M[...] = self.M_full[self._rows, self._cols]
        return terms


class DenseComputedTorque:
    """Computed torque (3.11) + (3.14) with mn x mn matrices, for the contrast and the
    equivalence test only: dense S (``dense_S``), dense block-diagonal M, M_a = S^-T M S^-1 by
    two ``np.linalg.solve`` calls, and C_a q̇_a = S^-T (M d(S^-1)/dt q̇_a + h) with
    d(S^-1)/dt = -S^-1 Ṡ S^-1 (Ṡ = 0 for constant inertia). The same interface as a controller
    module (``NAME``, ``KEYS``, ``parse_params``, ``compute``)."""

    NAME = _ct.NAME
    KEYS = _ct.KEYS
    parse_params = staticmethod(_ct.parse_params)

    def __init__(self):
        self.calls = 0

    def compute(self, t, x, ref, model, params) -> Output:
        self.calls += 1
        D = model.decomposition
        Mb = D.M
        n, m = Mb.shape[:2]
        S = dense_S(Mb)
        M = block_diag(Mb)
        Ma = np.linalg.solve(S.T, np.linalg.solve(S.T, M).T)  # S^-T (S^-T M)^T = S^-T M S^-1
        h = np.asarray(model.h, dtype=float).reshape(n * m)
        qa_dot = x.qa_dot.reshape(n * m)
        if D.Mdot is None:
            Ca_qa = np.linalg.solve(S.T, h)
        else:
            Ms = Mb.sum(axis=0)
            Msdot = D.Mdot.sum(axis=0)
            Sdot = np.zeros_like(S)
            Mdot_row = np.concatenate(list(D.Mdot), axis=1)  # (m, nm): [Mdot_1 ... Mdot_n]
            Sdot[:m] = np.linalg.solve(Ms, Mdot_row - Msdot @ S[:m])
            S_inv = np.linalg.solve(S, np.eye(n * m))
            S_inv_dot = -S_inv @ Sdot @ S_inv
            Ca_qa = np.linalg.solve(S.T, M @ (S_inv_dot @ qa_dot) + h)
        e = x.qa - ref[0]
        edot = x.qa_dot - ref[1]
        v = ref[2] - params.kv * edot - params.kp * e
        Ta = Ca_qa + Ma @ v.reshape(n * m)
        if model.F_hat is not None:
            Ta -= np.linalg.solve(S.T, np.asarray(model.F_hat, dtype=float).reshape(n * m))
        V = 0.5 * float(np.vdot(edot, edot)) + 0.5 * float(np.vdot(e, params.kp * e))
        return Output(Ta=Ta.reshape(n, m), V=V)


def run_dense(scenario, *, plant=None, duration: float | None = None):
    """The scenario with the dense reference implementation (same plant, same simulate loop).

    Raises RuntimeError if the loop did not call the dense law and terms at every integrator
    stage (a loop that short-circuited them would make the contrast meaningless)."""
    plant = plant or build_plant(scenario)
    law = DenseComputedTorque()
    terms = DenseModelTerms(plant.model, plant.layout)
    result = simulate(
        plant.model, plant.layout,
        controller=law,
        params=scenario.controller_params,
        reference=scenario.reference,
        estimate=terms,
        q0=scenario.agents.initial_positions,
        v0=scenario.agents.initial_velocities,
        duration=scenario.duration if duration is None else duration,
        control=scenario.sim.control,
        control_period=scenario.sim.control_period,
    )
    steps = len(result.t) - 1
    if scenario.sim.control == "continuous":  # the law runs at every integrator stage
        needed = steps * (4 if scenario.sim.integrator == "RK4" else 1)
    else:
        needed = 1
    if law.calls < needed or terms.evaluations < needed:
        raise RuntimeError(f"the dense law ran {law.calls} times and its terms {terms.evaluations} times "
                           f"for {steps} steps: the simulation loop bypassed the dense path")
    return result


# ---------------------------------------------------------------------------------------------
# Scenarios.
def grid_scenario(n: int, duration: float, *, model: str = "point_mass", name: str | None = None) -> dict:
    """n agents near a square grid (spacing 2 m, a fixed pseudo-random jitter), masses 1..5 kg,
    the grid as a constant formation, q_L^d = 0.05 t^2 per planar DOF; computed torque
    K_p = 10, K_v = 5, dt 0.01, RK4, continuous control, no gravity."""
    info_dof = {"point_mass": 2, "planar_body_offset": 3, "planar_body": 3}[model]
    side = max(1, math.ceil(math.sqrt(n)))
    grid = np.array([[2.0 * (i % side), 2.0 * (i // side)] for i in range(n)])
    jitter = np.random.default_rng(0).uniform(-0.5, 0.5, size=(n, 2))
    q0 = np.zeros((n, info_dof))
    q0[:, :2] = grid + jitter
    offsets = np.zeros((n - 1, info_dof))
    offsets[:, :2] = grid[:-1] - grid[1:]
    coeff = np.zeros((info_dof, 3))
    coeff[:2, 2] = 0.05
    if info_dof == 3:
        q0[:, 2] = 0.3 * np.sin(np.arange(n))
        coeff[2] = [0.0, 0.2, 0.0]
    return {
        "name": name or f"bench_{model}_n{n}",
        "duration": float(duration),
        "sim": {"timestep": 0.01, "integrator": "RK4", "control": "continuous", "gravity": [0, 0, 0]},
        "agents": {"model": model, "count": n, "masses": [1.0 + (i % 5) for i in range(n)],
                   "initial_positions": q0.tolist()},
        "average": {"kind": "polynomial", "coefficients": coeff.tolist()},
        "formation": {"initial": offsets.tolist()},
        "controller": {"kind": "computed_torque", "kp": 10.0, "kv": 5.0},
    }


# ---------------------------------------------------------------------------------------------
# Timing.
def _timed(fn):
    gc.collect()
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def bare_steps(model: mujoco.MjModel, layout, q0, v0, nsteps: int, *, timer: bool = False) -> float:
    """Wall time of ``nsteps`` bare ``mj_step`` calls (fresh MjData, the scenario's initial
    state, no controller, no control callback), with MuJoCo's profiling timer off as in a
    run (:func:`formation_mj.simulation._native.timer_off`), so that a ratio compares the same
    physics; ``timer=True``: with the bindings' default timer on, as a plain ``mj_step`` loop
    of the user's own runs it."""
    d = mujoco.MjData(model)
    d.qpos[np.asarray(layout.qpos_adr).ravel()] = np.asarray(q0, dtype=float).ravel()
    d.qvel[np.asarray(layout.dof_adr).ravel()] = np.asarray(v0, dtype=float).ravel()
    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(None)
    try:
        with contextlib.nullcontext() if timer else _native.timer_off():
            gc.collect()
            step = mujoco.mj_step
            t0 = time.perf_counter()
            for _ in range(nsteps):
                step(model, d)
            return time.perf_counter() - t0
    finally:
        mujoco.set_mjcb_control(previous)


def _nsteps(scenario) -> int:
    return int(round(scenario.duration / scenario.sim.timestep))


SEED_REPEATS = 15  # (a 4-agent run is ~0.1 s: on a host whose speed swings by 2x for seconds, 5 were too few to find its floor)


def bench_seed(cfg: Config) -> dict:
    overrides = [] if cfg.seed_duration is None else [f"duration={cfg.seed_duration}"]
    sc = load_scenario(SEED_SCENARIO, overrides=overrides)
    from ..sinks.recording import write_recording, write_series

    probe = build_plant(sc)
    nsteps = _nsteps(sc)
    bare, full, sim, build, rec, timed, floor = [], [], [], [], [], [], []
    # Repetition 0 is the process's first use of the plant builder, the simulation loop and
    # rerun (one-time initialisation that a `formation-mj run` process pays once): reported as
    # the cold figure; the figure is the best of the next SEED_REPEATS (at least cfg.repeats)
    # warm ones, since a 4-agent run is short enough for the machine's noise to matter.
    warm = max(cfg.repeats, SEED_REPEATS if cfg.mode == "full" else cfg.repeats)
    with tempfile.TemporaryDirectory(prefix="formation_mj_bench_") as tmp:
        for r in range(warm + 1):
            bare.append(bare_steps(probe.model, probe.layout, sc.agents.initial_positions,
                                   sc.agents.initial_velocities, nsteps))
            timed.append(bare_steps(probe.model, probe.layout, sc.agents.initial_positions,
                                    sc.agents.initial_velocities, nsteps, timer=True))
            path = Path(tmp) / f"seed_{r}.rrd"
            gc.collect()
            t0 = time.perf_counter()
            plant = build_plant(sc)
            t1 = time.perf_counter()
            result = run(sc, plant=plant)
            t2 = time.perf_counter()
            write_recording(path, sc, plant, result)
            t3 = time.perf_counter()
            build.append(t1 - t0)
            sim.append(t2 - t1)
            rec.append(t3 - t2)
            full.append(t3 - t0)
            if result.diverged is not None:
                raise RuntimeError(f"seed scenario diverged: {result.diverged}")
            rrd_bytes = path.stat().st_size
            path.unlink()
            floor.append(_timed(lambda: write_series(path, sc, plant, result))[0])  # (derived arrays computed above)
            floor_bytes = path.stat().st_size
            path.unlink()
    b = min(bare)
    cold = full[0]
    full, sim, build, rec, floor = full[1:], sim[1:], build[1:], rec[1:], floor[1:]
    return {
        "scenario": str(SEED_SCENARIO.relative_to(ROOT)),
        "n": sc.n, "duration_s": sc.duration, "steps": nsteps,
        "integrator": sc.sim.integrator, "control": sc.sim.control,
        "bare_s": b, "full_s": min(full), "sim_s": min(sim),
        "build_s": min(build), "recording_s": min(rec), "rrd_bytes": rrd_bytes,
        "recording_floor_s": min(floor), "floor_rrd_bytes": floor_bytes,
        # (the full run cannot be faster than its simulation, its build and its series' floor)
        "ratio_full_bound": (min(sim) + min(build) + min(floor)) / b,
        "ratio_full": min(full) / b, "ratio_sim": min(sim) / b,
        "bare_timer_s": min(timed), "ratio_full_vs_timer": min(full) / min(timed),
        "ratio_sim_vs_timer": min(sim) / min(timed),
        "full_s_first": cold, "ratio_full_first": cold / b, "warm_repetitions": warm,
        "us_per_step_full": min(full) / nsteps * 1e6, "us_per_step_bare": b / nsteps * 1e6,
        "samples": {"bare_s": bare, "bare_timer_s": timed, "full_s": full, "sim_s": sim, "build_s": build,
                    "recording_s": rec, "recording_floor_s": floor},
        "control_path": _path(result),
        "what": "full = build_plant + formation_mj.run + write_recording (rrd to a temp file); "
                "sim = formation_mj.run with the plant built; bare = mj_step loop, same model, "
                "same steps, fresh MjData, same initial state, no controller, MuJoCo's profiling timer "
                "off as in the run; bare_timer = the same loop with the bindings' default timer on "
                "(a plain mj_step loop): *_vs_timer ratios divide by it; recording_floor = the run's "
                "time series alone written to an rrd of their own (sinks.recording.write_series: "
                "rerun's cost of the bytes that grow with the steps), ratio_full_bound = (sim + build + "
                "recording_floor) / bare, the least the full run could take with this rerun",
    }


def bench_scaling(cfg: Config) -> tuple[dict, dict]:
    cases = []
    for n in cfg.sizes:
        sc = scenario_from_dict(grid_scenario(n, cfg.duration))
        cases.append((n, sc, build_plant(sc), _nsteps(sc)))

    # Structured runs: each repetition goes over every size (bare, run, bare, run, ...), so the
    # runs that the growth figure compares are close together in time.
    bare = {n: [] for n in cfg.sizes}
    struct = {n: [] for n in cfg.sizes}
    derive = {n: [] for n in cfg.sizes}
    paths = {}
    for _ in range(cfg.repeats):
        for n, sc, plant, nsteps in cases:
            bare[n].append(bare_steps(plant.model, plant.layout, sc.agents.initial_positions,
                                      sc.agents.initial_velocities, nsteps))
            ts, res = _timed(lambda: run(sc, plant=plant))
            if res.diverged is not None:
                raise RuntimeError(f"n = {n}: the structured run diverged: {res.diverged}")
            struct[n].append(ts)
            paths[n] = _path(res)
            # The arrays the run derives on first access (qa, e, edot, u, T_a), all of them.
            derive[n].append(_timed(res.arrays)[0])
            del res
    points = []
    for n, sc, plant, nsteps in cases:
        b, s = min(bare[n]), min(struct[n])
        points.append({
            "n": n, "m": plant.layout.m, "nv": plant.model.nv, "steps": nsteps,
            "bare_s": b, "structured_s": s, "ratio": s / b,
            "derive_all_s": min(derive[n]), "ratio_with_derived": (s + min(derive[n])) / b,
            "us_per_step": s / nsteps * 1e6, "bare_us_per_step": b / nsteps * 1e6,
            "samples": {"bare_s": bare[n], "structured_s": struct[n], "derive_all_s": derive[n]},
            "control_path": paths[n],
        })

    # Dense runs, interleaved with their own bare baseline.
    dense_points = []
    for (n, sc, plant, nsteps), p in zip(cases, points):
        dt = sc.sim.timestep
        # A short probe of the dense per-step cost decides how many steps are timed.
        probe_steps = min(nsteps, 2)
        t_probe, _ = _timed(lambda: run_dense(sc, plant=plant, duration=probe_steps * dt))
        per_step = t_probe / probe_steps
        dense_steps = nsteps if per_step * nsteps <= cfg.dense_budget else max(
            cfg.dense_min_steps, min(nsteps, int(cfg.dense_budget / per_step)))
        if cfg.dense_max_steps is not None:
            dense_steps = min(dense_steps, cfg.dense_max_steps)
        dbare, dense = [], []
        for _ in range(cfg.repeats):
            dbare.append(bare_steps(plant.model, plant.layout, sc.agents.initial_positions,
                                    sc.agents.initial_velocities, nsteps))
            td, _ = _timed(lambda: run_dense(sc, plant=plant, duration=dense_steps * dt))
            dense.append(td)
        bare_us = min(dbare) / nsteps * 1e6
        dense_us = min(dense) / dense_steps * 1e6
        dense_points.append({
            "n": n, "steps_timed": dense_steps, "steps": nsteps, "extrapolated": dense_steps < nsteps,
            "dense_s_timed": min(dense), "dense_s_full_run": dense_us * nsteps / 1e6,
            "us_per_step": dense_us, "bare_us_per_step": bare_us, "ratio": dense_us / bare_us,
            "ratio_to_structured": dense_us / p["us_per_step"],
            "samples": {"bare_s": dbare, "dense_s_timed": dense},
        })
    big, mid = points[-1], points[-2]
    scaling = {
        "model": "point_mass", "controller": "computed_torque", "duration_s": cfg.duration,
        "timestep": 0.01, "integrator": "RK4", "control": "continuous", "points": points,
        "growth": {"from_n": mid["n"], "to_n": big["n"], "ratio": big["structured_s"] / mid["structured_s"],
                   "bare_ratio": big["bare_s"] / mid["bare_s"],
                   "per_repetition": [x / y for x, y in zip(big["samples"]["structured_s"],
                                                            mid["samples"]["structured_s"])]},
        "what": "structured = formation_mj.run with the plant built; bare = mj_step loop, same "
                "model and steps; growth = t(largest n) / t(second largest n), structured run",
    }
    dense = {
        "points": dense_points, "budget_s": cfg.dense_budget,
        "what": "DenseComputedTorque + DenseModelTerms in the same simulate loop: dense S, "
                "block-diagonal M, M_a = S^-T M S^-1 by np.linalg.solve, dense C_a qdot_a, "
                "inertia via mj_fullM; when a full run would exceed budget_s only steps_timed "
                "steps are timed and the per-step time is extrapolated to the full run",
        "blas_threads": blas_threads(),
    }
    return scaling, dense


# ---------------------------------------------------------------------------------------------
# Memory, in a fresh subprocess.
def _status_kib(key: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def _memory_child(n: int, duration: float) -> dict:
    """Runs inside the subprocess: the n-agent run with the rrd written; peak RSS."""
    import resource

    from ..sinks.recording import write_recording

    rss_start = _status_kib("VmRSS")
    sc = scenario_from_dict(grid_scenario(n, duration))
    plant = build_plant(sc)
    result = run(sc, plant=plant)
    with tempfile.TemporaryDirectory(prefix="formation_mj_bench_") as tmp:
        path = Path(tmp) / "mem.rrd"
        write_recording(path, sc, plant, result)
        rrd_bytes = path.stat().st_size
    hwm = _status_kib("VmHWM")
    self_maxrss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"vmhwm_kib": hwm, "ru_maxrss_self_kib": self_maxrss, "rss_after_imports_kib": rss_start,
            "rrd_bytes": rrd_bytes, "diverged": result.diverged is not None, "control_path": _path(result)}


def bench_memory(cfg: Config) -> dict:
    import resource

    code = ("import json, sys; from formation_mj.commands.bench import _memory_child; "
            f"print('BENCH-MEMORY ' + json.dumps(_memory_child({cfg.memory_n}, {cfg.memory_duration!r})))")
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if proc.returncode != 0:
        raise RuntimeError(f"memory subprocess failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    line = [x for x in proc.stdout.splitlines() if x.startswith("BENCH-MEMORY ")][-1]
    child = json.loads(line[len("BENCH-MEMORY "):])
    peak_kib = child["vmhwm_kib"] if child["vmhwm_kib"] is not None else child["ru_maxrss_self_kib"]
    return {
        "n": cfg.memory_n, "duration_s": cfg.memory_duration, "recording": True,
        "peak_rss_bytes": peak_kib * 1024, "peak_rss_mib": peak_kib / 1024,
        "rss_after_imports_mib": (child["rss_after_imports_kib"] or 0) / 1024,
        # Not the figure: on Linux a child's ru_maxrss keeps the high-water mark of the mm it
        # was spawned from (carried across exec), so it includes this process's RSS.
        "ru_maxrss_children_mib": after / 1024 if after > before else None,
        "rrd_bytes": child["rrd_bytes"], "wall_s": wall, "control_path": child["control_path"],
        "method": "VmHWM of a fresh `python -c` subprocess (scenario_from_dict + build_plant + "
                  "formation_mj.run + write_recording), read inside the child; "
                  "ru_maxrss_children_mib (getrusage RUSAGE_CHILDREN) is an upper bound only: Linux "
                  "carries the spawning process's RSS high-water mark across exec",
    }


def bench_sensing(cfg: Config) -> dict:
    """scenarios/sensing.toml (4 point masses, a 100 Hz noisy, quantised, delayed sensor, Kalman):
    the compiled path and the Python callback (``native=False``), each ÷ bare, interleaved; and
    under ``arm_2link`` the same for the arm figure's 3 arm_2link arms (configuration-dependent
    M(q), ``cfg.arm_steps`` steps) with that scenario's sensor (no target: a figure)."""
    sc = load_scenario(ROOT / "scenarios" / "sensing.toml")
    if cfg.mode == "quick":
        sc = dataclasses.replace(sc, duration=1.0)
    out = _sensed_ratios(sc, cfg)
    sensor = read_toml(ROOT / "scenarios" / "sensing.toml")["sensing"]
    out["arm_2link"] = _sensed_ratios(arm_scenario("arm_2link", cfg.arm_steps, sensing=sensor), cfg)
    return out


def _sensed_ratios(sc, cfg: Config) -> dict:
    """A sensed run of ``sc`` compiled and on the Python callback, each ÷ bare, interleaved."""
    plant = build_plant(sc)
    nsteps = _nsteps(sc)
    kw = dict(controller=get_controller(sc.controller), params=sc.controller_params, reference=sc.reference,
              estimate=build_estimate(sc), q0=sc.agents.initial_positions, v0=sc.agents.initial_velocities,
              duration=sc.duration, control=sc.sim.control, control_period=sc.sim.control_period,
              log_every=sc.output.log_every, disturbances=sc.disturbances,
              disturbance_belief=sc.estimate.disturbance, sensing=sc.sensing, seed=sc.seed,
              decomposition=sc.decomposition)  # as formation_mj.run passes them
    times = {"bare_s": [], "compiled_s": [], "python_s": []}
    paths = {}
    for k in range(cfg.repeats + 1):  # the first round is not timed (kernel cache load)
        b = bare_steps(plant.model, plant.layout, sc.agents.initial_positions, sc.agents.initial_velocities, nsteps)
        for key, native in (("compiled_s", True), ("python_s", False)):
            t, res = _timed(lambda: simulate(plant.model, plant.layout, native=native, **kw))
            paths[key] = _path(res)
            if k:
                times[key].append(t)
        if k:
            times["bare_s"].append(b)
    b = min(times["bare_s"])
    return {"steps": nsteps, "bare_s": b, "compiled_ratio": min(times["compiled_s"]) / b,
            "python_ratio": min(times["python_s"]) / b, "control_path": paths, "samples": times,
            "what": "simulate(native=True / False) on the built plant ÷ bare mj_step of the same model"}


ARM_CASES = {"arm_6dof": ("arms_6dof_formation.toml", None),
             "arm_2link": ("arms_sync.toml", {"kind": "computed_torque", "kp": 25.0, "kv": 10.0})}


def arm_scenario(agent: str, steps: int, sensing: dict | None = None):
    """The arm figure's scenario: 3 ``agent`` arms, computed torque, exact model, ``steps`` steps
    (with ``sensing``: that ``[sensing]`` table)."""
    file, controller = ARM_CASES[agent]
    data = read_toml(ROOT / "scenarios" / file)
    data.pop("compare", None)
    if controller is not None:
        data["controller"] = dict(controller)
    if sensing is not None:
        data["sensing"] = dict(sensing)
    data["duration"] = steps * data["sim"]["timestep"]
    return scenario_from_dict(data, base_dir=ROOT / "scenarios")


def bench_arms(cfg: Config) -> dict:
    """Configuration-dependent inertia: run / bare for 3 arm_6dof and 3 arm_2link arms."""
    out = {}
    for agent in ARM_CASES:
        sc = arm_scenario(agent, cfg.arm_steps)
        plant = build_plant(sc)
        nsteps = _nsteps(sc)
        run(sc, plant=plant)  # not timed: the first run's one-time costs (kernel cache load)
        bare, runs = [], []
        for _ in range(cfg.repeats):
            bare.append(bare_steps(plant.model, plant.layout, sc.agents.initial_positions,
                                   sc.agents.initial_velocities, nsteps))
            t, res = _timed(lambda: run(sc, plant=plant))
            if res.diverged is not None:
                raise RuntimeError(f"{agent}: the arm run diverged: {res.diverged}")
            runs.append(t)
        b, r = min(bare), min(runs)
        out[agent] = {"n": sc.n, "m": sc.m, "steps": nsteps, "integrator": sc.sim.integrator,
                      "controller": sc.controller, "decomposition": sc.decomposition, "bare_s": b, "run_s": r,
                      "ratio": r / b, "us_per_step": r / nsteps * 1e6, "bare_us_per_step": b / nsteps * 1e6,
                      "samples": {"bare_s": bare, "run_s": runs}, "control_path": _path(res)}
    return out


def _large_child(n: int, duration: float, repeats: int) -> dict:
    """Runs inside the subprocess: n point masses built (timed), then bare mj_step and the
    run, interleaved, ``repeats`` times each; the process's peak RSS (VmHWM) at the end."""
    rss_start = _status_kib("VmRSS")
    sc = scenario_from_dict(grid_scenario(n, duration))
    t0 = time.perf_counter()
    plant = build_plant(sc)
    build_s = time.perf_counter() - t0
    hwm_build = _status_kib("VmHWM")
    nsteps = _nsteps(sc)
    bare, runs, result = [], [], None
    for _ in range(repeats):
        bare.append(bare_steps(plant.model, plant.layout, sc.agents.initial_positions,
                               sc.agents.initial_velocities, nsteps))
        result = None
        gc.collect()
        ts, result = _timed(lambda: run(sc, plant=plant))
        runs.append(ts)
    return {"n": n, "steps": nsteps, "build_s": build_s, "bare_s": bare, "run_s": runs,
            "narena_bytes": int(plant.model.narena), "vmhwm_kib": _status_kib("VmHWM"),
            "vmhwm_after_build_kib": hwm_build, "rss_after_imports_kib": rss_start,
            "diverged": result.diverged, "control_path": _path(result)}


def _in_subprocess(call: str, tag: str) -> tuple[dict, float]:
    code = f"import json; from formation_mj.commands.bench import _large_child; print('{tag} ' + json.dumps({call}))"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{tag} subprocess failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    line = [x for x in proc.stdout.splitlines() if x.startswith(tag + " ")][-1]
    return json.loads(line[len(tag) + 1:]), wall


def bench_large(cfg: Config) -> dict:
    """n = cfg.large_n point masses in a fresh subprocess (so the peak RSS is the run's own):
    build seconds, run / bare (best of cfg.repeats), peak RSS; with cfg.check_n (``--large``)
    also that many built and run for 3 steps, in another subprocess."""
    child, wall = _in_subprocess(f"_large_child({cfg.large_n}, {cfg.large_duration!r}, {cfg.repeats})",
                                 "BENCH-LARGE")
    doc = {**child, "duration_s": cfg.large_duration, "wall_s": wall,
           "bare_best_s": min(child["bare_s"]), "run_best_s": min(child["run_s"]),
           "ratio": min(child["run_s"]) / min(child["bare_s"]),
           "peak_rss_bytes": child["vmhwm_kib"] * 1024,
           "what": "build = build_plant of the grid scenario (point masses, computed torque); run = "
                   "formation_mj.run with the plant built / bare mj_step loop, same model and steps "
                   "(best of the repetitions, interleaved); peak RSS = VmHWM of the subprocess"}
    if cfg.check_n:
        dt = 0.01
        check, cwall = _in_subprocess(f"_large_child({cfg.check_n}, {3 * dt!r}, 1)", "BENCH-CHECK")
        doc["check"] = {"n": cfg.check_n, "steps": check["steps"], "build_s": check["build_s"],
                        "run_s": check["run_s"][0], "ran": check["diverged"] is None,
                        "narena_bytes": check["narena_bytes"], "peak_rss_bytes": check["vmhwm_kib"] * 1024,
                        "wall_s": cwall}
    return doc


def bench_sweep(cfg: Config) -> dict:
    """Wall time of a sweep's runs through the process pool with 1 and with 2 workers (same
    pool machinery); speed-up = t1 / t2. The sweep is the bundled spec over the base scenario's
    whole 50 s with 16 draws per grid point (32 runs of about 0.1 s each, so that a pool's fixed
    cost, some 20-60 ms to start its workers, is a small part of either time; quick: 4 runs of
    2 s). The pool's fork server, which imports the
    package once per process (see :mod:`formation_mj.commands.sweep`), is started first and its start-up
    reported separately: a `formation-mj sweep` pays it once, whatever the worker count."""
    from . import sweep as sweep_mod

    spec_path = ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml"
    quick = cfg.mode == "quick"
    overrides = ["duration=2"] if quick else ["duration=50"]
    spec = sweep_mod.load_spec(spec_path, overrides)
    spec = dataclasses.replace(spec, samples=2 if quick else 16)
    job_list = sweep_mod.jobs(spec)
    start = time.perf_counter()
    sweep_mod.run_pool(job_list[:1], 1)
    startup = time.perf_counter() - start
    samples = {1: [], 2: []}
    paths = set()
    timed = []  # every job of the 1-worker runs: {"job_s", "sim_s"} in its worker
    for _ in range(cfg.repeats):  # interleaved, best of each
        for workers in (1, 2):
            timings = []
            start = time.perf_counter()
            rows, _ = sweep_mod.run_pool(job_list, workers, timings=timings)
            samples[workers].append(time.perf_counter() - start)
            if workers == 1:
                timed += timings
            paths.update(r["metrics"]["control_path"] + (f" ({r['metrics']['control_path_reason']})"
                                                         if r["metrics"]["control_path_reason"] else "")
                         for r in rows)
    times = {w: min(v) for w, v in samples.items()}
    overhead = job_overhead(timed, serial_walls=samples[1], runs=len(job_list))
    return {
        "applicable": True, "speedup_2_workers": times[1] / times[2], "target": TARGETS["sweep_speedup_2"][1],
        "runs": len(job_list), "serial_s": times[1], "two_workers_s": times[2], "pool_startup_s": startup,
        "samples": {"serial_s": samples[1], "two_workers_s": samples[2]},
        "control_path": ", ".join(sorted(paths)), "job_overhead": overhead,
        "note": f"{len(job_list)} runs of {spec_path.name} ({overrides[0]}, {spec.samples} draws per grid point): "
                f"1 worker {times[1]:.2f} s, 2 workers {times[2]:.2f} s (fresh worker processes forked from the "
                f"pool's fork server; its one-time start-up, {startup:.2f} s with one run, not in either)",
    }


def job_overhead(timed: list, *, serial_walls: list, runs: int) -> dict:
    """The per-job overhead of a sweep: per job, in its worker, the share of the job's wall time
    (taking the job to its result serialised: scenario, plant and estimate-model build, the
    run's set-up, metrics, result pickling) that is not the simulation (``Result.wall_time``:
    the step loop to the assembled Result). Summarised as the median over the jobs of every
    1-worker run (the mean too). ``driver_share``: the same from the driver's side, 1 - (the
    simulations' total) / (the 1-worker pool's wall time), per run, the smallest; it adds the
    pool's worker start, the transfer of jobs and results and their unpickling."""
    ok = [x for x in timed if x["sim_s"] is not None and x["job_s"] > 0]
    shares = [1.0 - x["sim_s"] / x["job_s"] for x in ok]
    sims = [x["sim_s"] for x in ok]
    driver = [1.0 - sum(sims[i * runs:(i + 1) * runs]) / wall for i, wall in enumerate(serial_walls)
              if len(sims) >= (i + 1) * runs]
    return {"median_share": float(np.median(shares)) if shares else None,
            "mean_share": float(np.mean(shares)) if shares else None,
            "median_job_s": float(np.median([x["job_s"] for x in ok])) if ok else None,
            "median_sim_s": float(np.median(sims)) if sims else None,
            "jobs": len(ok), "target": TARGETS["sweep_job_overhead"][1],
            "driver_share": min(driver) if driver else None}


# ---------------------------------------------------------------------------------------------
# Machine and report.
def machine_info() -> dict:
    cpu = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:
        rev = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True,
                             text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        rev = None
    return {
        "platform": platform.platform(), "machine": platform.machine(), "cpu_model": cpu or platform.processor(),
        "cpu_count": os.cpu_count(), "cpus_usable": usable, "python": platform.python_version(),
        "git": rev,
    }


def versions() -> dict:
    import numba

    return {"formation_mj": __version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "numba": numba.__version__}


def _path(result) -> str:
    """The run's control path, with the reason when it is not the compiled one."""
    why = result.control_path_reason
    return result.control_path + (f" ({why})" if why else "")


def _judge(key: str, value, quick: bool):
    op, target = TARGETS[key]
    if value is None or quick:
        return None
    return bool(value <= target) if op == "<=" else bool(value >= target)


def summary(doc: dict) -> list[dict]:
    """The figures against their targets (those of the sections the document has: ``--only``)."""
    quick = doc["mode"] == "quick"
    rows = [row for name, part in (("seed", _seed_rows), ("scaling", _scaling_rows), ("memory", _memory_rows),
                                   ("sweep", _sweep_rows), ("arms", _arm_rows), ("large", _large_rows))
            if name in doc for row in part(doc)]
    out = []
    for key, label, value, unit, path in rows:
        op, target = TARGETS[key]
        out.append({"key": key, "figure": label, "value": value, "unit": unit, "target": f"{op} {target / 1e9:g} GB ({target / 2**20:.0f} MiB)" if unit == "B" else f"{op} {_fmt(target, unit)}",
                    "met": _judge(key, value, quick), "control_path": path})
    return out


def _seed_rows(doc: dict) -> list:
    seed = doc["seed"]
    return [
        ("seed_ratio", f"seed ({seed['n']} agents, {seed['duration_s']:g} s): full run / bare", seed["ratio_full"], "x",
         seed["control_path"]),
        ("seed_sim_ratio", "seed: simulation alone / bare", seed["ratio_sim"], "x", seed["control_path"]),
        ("seed_ratio_vs_timer", "seed: full run / bare with the bindings' timer on", seed["ratio_full_vs_timer"], "x",
         seed["control_path"]),
        ("seed_sim_ratio_vs_timer", "seed: simulation alone / bare with the bindings' timer on",
         seed["ratio_sim_vs_timer"], "x", seed["control_path"]),
    ]


def _scaling_rows(doc: dict) -> list:
    scaling = doc["scaling"]
    big = scaling["points"][-1]
    g = scaling["growth"]
    mid = scaling["points"][-2]
    growth_path = big["control_path"] if big["control_path"] == mid["control_path"] else (
        f"{mid['control_path']} / {big['control_path']}")
    return [
        ("n1000_ratio", f"n = {big['n']}: run / bare", big["ratio"], "x", big["control_path"]),
        ("growth_1000_100", f"growth t({g['to_n']}) / t({g['from_n']})", g["ratio"], "", growth_path),
    ]


def _memory_rows(doc: dict) -> list:
    memory = doc["memory"]
    return [("peak_rss_bytes", f"peak RSS, n = {memory['n']} x {memory['duration_s']:g} s, recording on",
             memory["peak_rss_bytes"], "B", memory["control_path"])]


def _sweep_rows(doc: dict) -> list:
    sweep = doc["sweep"]
    return [
        ("sweep_speedup_2", "2-worker sweep speed-up over serial", sweep["speedup_2_workers"], "x",
         sweep["control_path"]),
        ("sweep_job_overhead", "sweep: per-job overhead (median share of a job's time not simulating)",
         sweep["job_overhead"]["median_share"], "%", sweep["control_path"]),
    ]


def _arm_rows(doc: dict) -> list:
    return [(f"{agent}_ratio", f"3 x {agent}, computed torque, {a['steps']} steps: run / bare", a["ratio"], "x",
             a["control_path"]) for agent, a in doc["arms"].items()]


def _large_rows(doc: dict) -> list:
    large = doc["large"]
    return [
        ("large_build_s", f"n = {large['n']} point masses: build", large["build_s"], " s",
         large["control_path"]),
        ("large_ratio", f"n = {large['n']} point masses ({large['duration_s']:g} s): run / bare", large["ratio"], "x",
         large["control_path"]),
        ("large_peak_rss_bytes", f"n = {large['n']} point masses: peak RSS (build + run)", large["peak_rss_bytes"], "B",
         large["control_path"]),
    ]


def _fmt(value, unit: str) -> str:
    if value is None:
        return "n/a"
    if unit == "B":
        return f"{value / 2**20:.0f} MiB"
    if unit == "%":
        return f"{100 * value:.1f} %"
    return f"{value:.3g}{unit}"


def _status(met, quick: bool, applicable: bool = True) -> str:
    if not applicable:
        return "n/a"
    if quick:
        return "n/a (quick)"
    return "met" if met else "NOT met"


def render(doc: dict) -> str:
    quick = doc["mode"] == "quick"
    mi, v = doc["machine"], doc["versions"]
    lines = [
        f"formation_mj benchmark ({doc['mode']} mode, best of {doc['repeats']}, interleaved with bare physics)",
        f"machine: {mi['platform']}; CPU: {mi['cpu_model']}; cores: {mi['cpu_count']} "
        f"({mi['cpus_usable']} usable); python {mi['python']}",
        f"versions: formation_mj {v['formation_mj']}, mujoco {v['mujoco']}, numpy {v['numpy']}, "
        f"numba {v['numba']}; git {mi['git']}",
    ]
    if quick:
        lines.append("QUICK SMOKE MODE: tiny sizes and durations; figures are not comparable with the targets")
    lines.append("")
    rows = [(r["figure"], _fmt(r["value"], r["unit"]), r["target"],
             _status(r["met"], quick, not r["key"].startswith("sweep_") or doc["sweep"]["applicable"]), r["control_path"])
            for r in doc["summary"]]
    lines += _table(("figure", "value", "target", "status", "control path"), rows)

    for name, part in (("seed", _render_seed), ("scaling", _render_scaling), ("memory", _render_memory),
                       ("arms", _render_arms), ("sensing", _render_sensing), ("large", _render_large),
                       ("sweep", _render_sweep)):
        if name in doc:  # (--only: one section)
            lines += part(doc)
    lines += ["", f"benchmark runtime: {doc['runtime_s']:.1f} s"]
    return "\n".join(lines)


def _render_seed(doc: dict) -> list[str]:
    """The seed section's lines."""
    lines = []
    s = doc["seed"]
    lines += ["", f"seed scenario {s['scenario']}: {s['steps']} steps, {s['integrator']}, {s['control']} control "
                  f"(best of {s['warm_repetitions']} after one cold repetition)"]
    lines += _table(("part", "wall s", "us/step", "/ bare"), [
        ("bare mj_step loop", f"{s['bare_s']:.4f}", f"{s['us_per_step_bare']:.1f}", "1"),
        ("full: build + run + rrd", f"{s['full_s']:.4f}", f"{s['us_per_step_full']:.1f}", f"{s['ratio_full']:.2f}"),
        ("  first repetition (cold)", f"{s['full_s_first']:.4f}", f"{s['full_s_first'] / s['steps'] * 1e6:.1f}",
         f"{s['ratio_full_first']:.2f}"),
        ("  simulation only (run)", f"{s['sim_s']:.4f}", f"{s['sim_s'] / s['steps'] * 1e6:.1f}", f"{s['ratio_sim']:.2f}"),
        ("  build_plant", f"{s['build_s']:.4f}", "", f"{s['build_s'] / s['bare_s']:.2f}"),
        ("  write_recording", f"{s['recording_s']:.4f}", "", f"{s['recording_s'] / s['bare_s']:.2f}"),
        ("    its floor: the series alone", f"{s['recording_floor_s']:.4f}", "",
         f"{s['recording_floor_s'] / s['bare_s']:.2f}"),
        ("  sim + build + floor (a bound)", "", "", f"{s['ratio_full_bound']:.2f}"),
    ])
    return lines


def _render_scaling(doc: dict) -> list[str]:
    """The scaling (and dense) section's lines."""
    lines = []
    sc, dn = doc["scaling"], doc["dense"]
    lines += ["", f"scaling: point masses, computed torque, {sc['duration_s']:g} s, dt {sc['timestep']}, "
                  f"{sc['integrator']}, {sc['control']} (structured = this package, dense = mn x mn reference)"]
    rows = []
    notes = []
    for p, d in zip(sc["points"], dn["points"]):
        mark = ""
        if d["extrapolated"]:
            mark = " *"
            notes.append(f"* n = {d['n']}: dense timed over the first {d['steps_timed']} of {d['steps']} steps, "
                         f"per-step time extrapolated (full run ~{d['dense_s_full_run']:.3g} s)")
        rows.append((str(p["n"]), f"{p['bare_us_per_step']:.1f}", f"{p['us_per_step']:.1f}", f"{p['ratio']:.2f}",
                     f"{d['us_per_step']:.0f}{mark}", f"{d['ratio']:.1f}", f"{d['ratio_to_structured']:.1f}"))
    lines += _table(("n", "bare us/step", "us/step", "/ bare", "dense us/step", "dense / bare",
                     "dense / structured"), rows)
    lines.append("run / bare with every derived array (qa, qa_des, e, edot, u, T_a) computed afterwards: "
                 + ", ".join(f"n = {p['n']}: {p['ratio_with_derived']:.2f}" for p in sc["points"]))
    g = sc["growth"]
    lines.append(f"growth t({g['to_n']})/t({g['from_n']}): structured {g['ratio']:.2f} (per repetition "
                 f"{', '.join(f'{x:.2f}' for x in g['per_repetition'])}), bare physics {g['bare_ratio']:.2f}")
    lines += notes
    bt = dn["blas_threads"]
    lines.append(f"(numpy BLAS/LAPACK threads for the dense path: {bt if bt else 'library default'})")
    return lines


def _render_memory(doc: dict) -> list[str]:
    """The memory section's lines."""
    lines = []
    m = doc["memory"]
    lines += ["", f"memory: n = {m['n']}, {m['duration_s']:g} s, rrd written ({m['rrd_bytes'] / 2**20:.1f} MiB): "
                  f"peak RSS {m['peak_rss_mib']:.0f} MiB (after imports {m['rss_after_imports_mib']:.0f} MiB), "
                  f"fresh subprocess, {m['wall_s']:.1f} s"]
    return lines


def _render_arms(doc: dict) -> list[str]:
    """The arms section's lines."""
    lines = []
    lines += ["", "arms (configuration-dependent M(q), exact model, computed torque, "
                  f"{doc['repeats']} repetitions interleaved with bare physics)"]
    lines += _table(("agents", "steps", "bare us/step", "us/step", "/ bare", "decomposition"), [
        (f"{a['n']} x {agent} (m = {a['m']})", str(a["steps"]), f"{a['bare_us_per_step']:.1f}",
         f"{a['us_per_step']:.1f}", f"{a['ratio']:.2f}", a["decomposition"]) for agent, a in doc["arms"].items()])
    return lines


def _render_sensing(doc: dict) -> list[str]:
    """The sensing section's lines (no target: issue 17 asks that sensed runs take the compiled path)."""
    sens = doc["sensing"]
    rows = [("compiled", f"{sens['compiled_ratio']:.2f}", sens["control_path"]["compiled_s"]),
            ("Python callback", f"{sens['python_ratio']:.2f}", sens["control_path"]["python_s"])]
    arm = sens.get("arm_2link")
    if arm is not None:
        rows += [(f"3 x arm_2link ({arm['steps']} steps) compiled", f"{arm['compiled_ratio']:.2f}",
                  arm["control_path"]["compiled_s"]),
                 ("3 x arm_2link Python callback", f"{arm['python_ratio']:.2f}", arm["control_path"]["python_s"])]
    return ["", f"sensing (scenarios/sensing.toml, {sens['steps']} steps, 100 Hz sensor, Kalman; "
                f"{doc['repeats']} repetitions interleaved with bare physics)"] + _table(
        ("path", "/ bare", "control path"), rows)


def _render_large(doc: dict) -> list[str]:
    """The large section's lines."""
    lines = []
    lg = doc["large"]
    lines += ["", f"large: n = {lg['n']} point masses, {lg['steps']} steps: build {lg['build_s']:.1f} s, "
                  f"bare {lg['bare_best_s']:.3f} s, run {lg['run_best_s']:.3f} s ({lg['ratio']:.2f}x), arena "
                  f"{lg['narena_bytes'] / 2**20:.0f} MiB, peak RSS {lg['peak_rss_bytes'] / 2**20:.0f} MiB "
                  f"(after the build {lg['vmhwm_after_build_kib'] / 1024:.0f} MiB), fresh subprocess"]
    if "check" in lg:
        c = lg["check"]
        lines.append(f"--large: n = {c['n']} point masses {'built and ran' if c['ran'] else 'built, run DIVERGED'} "
                     f"{c['steps']} steps: build {c['build_s']:.1f} s, run {c['run_s']:.1f} s, arena "
                     f"{c['narena_bytes'] / 2**20:.0f} MiB, peak RSS {c['peak_rss_bytes'] / 2**20:.0f} MiB")
    return lines


def _render_sweep(doc: dict) -> list[str]:
    """The sweep section's lines."""
    lines = []
    lines += ["", f"sweep: {doc['sweep']['note']}"]
    o = doc["sweep"]["job_overhead"]
    if o["median_share"] is not None:
        lines.append(f"sweep per-job overhead, in the worker, over the {o['jobs']} jobs of the 1-worker runs: median "
                     f"{100 * o['median_share']:.1f} %, mean {100 * o['mean_share']:.1f} % of a job (median job "
                     f"{1e3 * o['median_job_s']:.0f} ms, its simulation {1e3 * o['median_sim_s']:.0f} ms); from the "
                     f"driver, with the pool's start and the transfers: {100 * o['driver_share']:.1f} %")
    return lines


def _table(header, rows) -> list[str]:
    cols = list(zip(header, *rows)) if rows else [(h,) for h in header]
    widths = [max(len(str(c)) for c in col) for col in cols]
    def fmt(r):
        return "  ".join(str(c).ljust(w) if i == 0 else str(c).rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
    return [fmt(header), "  ".join("-" * w for w in widths)] + [fmt(r) for r in rows]


#: The sections ``--only`` can pick (scaling includes dense).
SECTION_NAMES = ("seed", "scaling", "memory", "arms", "sensing", "large", "sweep")


def benchmark(cfg: Config, *, log=None, only: str | None = None) -> dict:
    """Runs every section (``only``: that one) and returns the JSON document."""
    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    doc = {"formation_mj_bench": 1, "mode": cfg.mode, "repeats": cfg.repeats,
           "config": dataclasses.asdict(cfg), "machine": machine_info(), "versions": versions(),
           "blas_threads": blas_threads(), "only": only}
    sections = [
        ("seed", "seed scenario", lambda: {"seed": bench_seed(cfg)}),
        ("scaling", f"scaling n = {', '.join(map(str, cfg.sizes))} (structured and dense)",
         lambda: dict(zip(("scaling", "dense"), bench_scaling(cfg)))),
        ("memory", f"memory (subprocess, n = {cfg.memory_n})", lambda: {"memory": bench_memory(cfg)}),
        ("arms", "arms (3 x arm_6dof, 3 x arm_2link)", lambda: {"arms": bench_arms(cfg)}),
        ("sensing", "sensing (scenarios/sensing.toml, compiled and Python callback)",
         lambda: {"sensing": bench_sensing(cfg)}),
        ("large", f"large group (subprocess, n = {cfg.large_n}{f', then {cfg.check_n}' if cfg.check_n else ''})",
         lambda: {"large": bench_large(cfg)}),
        ("sweep", "sweep (1 and 2 workers)", lambda: {"sweep": bench_sweep(cfg)}),
    ]
    for name, what, measure in sections:
        if only is None or only == name:
            log(f"{what} ...")
            doc.update(measure())
    doc["runtime_s"] = time.perf_counter() - t0
    doc["summary"] = summary(doc)
    return doc


BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def blas_threads() -> str | None:
    """The BLAS thread limit this process was started with (None: the library's default)."""
    values = {os.environ.get(k) for k in BLAS_ENV}
    return values.pop() if len(values) == 1 else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m formation_mj.commands.bench", description=(
        "formation_mj performance benchmark: ratios to bare MuJoCo stepping, measured in one process run."))
    p.add_argument("--json", type=Path, default=Path("runs/bench.json"), metavar="PATH",
                   help="where to write the JSON document (default: runs/bench.json)")
    p.add_argument("--quick", action="store_true", help="smoke mode: tiny sizes, a few seconds; no target judgement")
    p.add_argument("--repeats", type=int, default=None, help="timed repetitions per figure (default 3, quick 2)")
    p.add_argument("--dense-budget", type=float, default=None, metavar="SECONDS",
                   help="dense stepping time per size and repeat before extrapolating (default 20)")
    p.add_argument("--only", choices=SECTION_NAMES, default=None, metavar="SECTION",
                   help=f"run one section only ({', '.join(SECTION_NAMES)}); its figures and targets alone")
    p.add_argument("--large", action="store_true",
                   help="also build and run 20 000 point masses for 3 steps (minutes, ~3 GB)")
    p.add_argument("--blas-threads", default="1", metavar="N",
                   help="BLAS/LAPACK threads for numpy (the dense path): default 1, like the "
                        "single-threaded structured path and physics; 'default' leaves the library's choice")
    args = p.parse_args(argv)
    want = None if args.blas_threads == "default" else args.blas_threads
    if want is not None and (not want.isdigit() or int(want) < 1):
        p.error("--blas-threads must be a positive integer or 'default'")
    if argv is None and want is not None and blas_threads() != want:
        # The limit must be set before numpy loads its BLAS: start again with it in the environment.
        env = dict(os.environ, **{k: want for k in BLAS_ENV})
        sys.stdout.flush()
        os.execve(sys.executable, [sys.executable, "-m", "formation_mj.commands.bench", *sys.argv[1:]], env)
    cfg = QUICK if args.quick else FULL
    if args.repeats is not None:
        if args.repeats < 1:
            p.error("--repeats must be >= 1")
        cfg = dataclasses.replace(cfg, repeats=args.repeats)
    if args.dense_budget is not None:
        cfg = dataclasses.replace(cfg, dense_budget=args.dense_budget)
    if args.large:
        cfg = dataclasses.replace(cfg, check_n=200 if args.quick else 20000)
    doc = benchmark(cfg, log=lambda msg: print(msg, file=sys.stderr, flush=True), only=args.only)
    print(render(doc))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_name(f".{args.json.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(doc, indent=2, allow_nan=False))
    os.replace(tmp, args.json)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
