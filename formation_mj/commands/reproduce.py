"""Regenerates the numbers and figures of ``docs/reproduction.md`` (the seed report's chapter 6).

    python -m formation_mj.commands.reproduce --out docs          # numbers, figures, tables in the doc
    python -m formation_mj.commands.reproduce --check             # rerun and compare with the JSON only
    python -m formation_mj.commands.reproduce --list              # every value: how it is measured

What it does:

1. runs the simulations in :data:`JOBS` (the bundled seed scenarios with ``--set``-style
   overrides: timestep and sampling sweeps, the gains the report's text gives, a linear
   reference) and a 30-line pure-numpy RK4 model of the error dynamics (:func:`rk4_error_model`);
2. measures every quantity quoted in the document (:func:`measure`), each with the tolerance
   the tests use to keep the document from going stale (:data:`TOL`);
3. writes ``OUT/reproduction_numbers.json``, the figures ``OUT/figures/*.png`` (the report's
   figs. 6.4-6.9 plus the floor and timestep studies) and fills the generated parts of
   ``OUT/reproduction.md``: the tables between ``<!-- BEGIN generated: NAME -->`` and
   ``<!-- END generated: NAME -->`` and every inline value ``<!--v KEY FMT-->...<!--/v-->``.

Nothing else in the document is touched: the prose is written by hand around these values.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

from .compare import PHYSICAL_ROWS, TABLE_ROWS

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
DOC_NAME = "reproduction.md"
JSON_NAME = "reproduction_numbers.json"
COMMAND = "python -m formation_mj.commands.reproduce --out docs"

CT, SIGN, SAT = "seed_ch6_ct.toml", "seed_ch6_smc_sign.toml", "seed_ch6_smc_sat.toml"
COMPARE_FILE = "seed_ch6_compare.toml"
COMPARE_VARIANTS = ["ct", "smc_sign", "smc_sat", "ct_wrong_masses"]
COMPARE_SET = ["metrics.after=46"]  # the steady window: the held rectangle, after the last change

STEPS = [0.02, 0.01, 0.005, 0.002, 0.001]  # integrator steps of the sweeps
PERIODS = [0.002, 0.005, 0.01, 0.02]  # zero-order-hold periods (at timestep 0.001)


def tag(x: float) -> str:
    """0.005 -> '0p005' (a key-safe number)."""
    return f"{x:g}".replace(".", "p").replace("-", "m")


def _jobs() -> dict:
    """name -> (scenario file, overrides). Every run is as short as its claims allow."""
    jobs = {
        "ct": (CT, []),
        "ct_text_gains": (CT, ["controller.kp=5", "controller.kv=10"]),
        "ct_linear_ref": (CT, ["average.coefficients=[[0, 1], [0, 1]]", "duration=31"]),
        "smc_sign": (SIGN, []),
        "smc_sat": (SAT, []),
        # q(0) of agent 1 moved by 1 um: how sensitive are the sign law's statistics?
        "smc_sign_perturbed": (SIGN, ["agents.initial_positions=[[1e-6, 0], [-2, -1], [-3, 2], [-1, 3]]"]),
    }
    for h in STEPS:
        if h != 0.01:
            jobs[f"ct_dt{tag(h)}"] = (CT, [f"sim.timestep={h:g}", "duration=31"])
            jobs[f"sign_dt{tag(h)}"] = (SIGN, [f"sim.timestep={h:g}", "duration=31"])
    for h in (0.02, 0.001):
        jobs[f"sat_dt{tag(h)}"] = (SAT, [f"sim.timestep={h:g}", "duration=31"])
    for T in PERIODS:
        jobs[f"sign_zoh{tag(T)}"] = (SIGN, ["sim.timestep=0.001", "sim.control=sampled",
                                            f"sim.control_period={T:g}", "duration=31"])
    jobs["sat_zoh0p02"] = (SAT, ["sim.timestep=0.001", "sim.control=sampled", "sim.control_period=0.02",
                                 "duration=31"])
    return jobs


JOBS = _jobs()


def job_command(job: str) -> str:
    """The formation-mj command line that runs a job."""
    path, overrides = JOBS[job]
    sets = "".join(f" --set '{o}'" if " " in o else f" --set {o}" for o in overrides)
    return f"formation-mj run scenarios/{path}{sets}"


# ----------------------------------------------------------------------------- measurements
def _mask(t, a, b):
    return (t >= a - 1e-9) & (t <= b + 1e-9)


def max_abs(r, a, b, array="e", rows=slice(None)) -> float:
    """max abs(array) over rows (0 = L, 1: = E) for a <= t <= b."""
    return float(np.abs(getattr(r, array)[_mask(r.t, a, b)][:, rows]).max())


def at(r, t0, array="e", rows=slice(None)) -> float:
    k = int(np.argmin(np.abs(r.t - t0)))
    return float(np.abs(getattr(r, array)[k][rows]).max())


def total_variation(r, a, b) -> float:
    """sum over components of sum_k abs(T_a[k+1] - T_a[k]), per second, on [a, b]."""
    w = _mask(r.t, a, b)
    return float(np.abs(np.diff(r.ua[w], axis=0)).sum() / (r.t[w][-1] - r.t[w][0]))


def max_jump(r, a, b) -> float:
    """The largest one-step change of one T_a component on [a, b]."""
    w = _mask(r.t, a, b)
    return float(np.abs(np.diff(r.ua[w], axis=0)).max())


def switch_rate(r, a, b, level: float) -> float:
    """One-step jumps of a T_a component larger than ``level``, per second (all components)."""
    w = _mask(r.t, a, b)
    return float((np.abs(np.diff(r.ua[w], axis=0)) > level).sum() / (r.t[w][-1] - r.t[w][0]))


def settling(r, threshold: float) -> float:
    from ..sinks.metrics import settling_time

    ts = settling_time(r.t, np.abs(r.e).max(axis=(1, 2)), threshold)
    return float("nan") if ts is None else ts


def overshoot(r, until: float = 10.0):
    """(max over coordinates with abs(e0) > 0.1 m of the excursion past zero -sign(e0) e(t) on
    [0, until], the same relative to abs(e0)); negative: no coordinate crosses zero."""
    e0 = r.e[0]
    big = np.abs(e0) > 0.1
    w = r.t <= until + 1e-9
    past = (-np.sign(e0) * r.e[w]).max(axis=0)
    return float(past[big].max()), float((past[big] / np.abs(e0[big])).max())


def homogeneous(kp: float, kv: float, t: float, e0: np.ndarray) -> np.ndarray:
    """exp(A t) (e0, 0) of e'' + kv e' + kp e = 0, position part, elementwise in e0."""
    l1, l2 = np.roots([1.0, kv, kp]).astype(complex)
    if abs(l1 - l2) < 1e-12:
        return np.real(e0 * (1 - l1 * t) * np.exp(l1 * t))
    return np.real(e0 * (l1 * np.exp(l2 * t) - l2 * np.exp(l1 * t)) / (l1 - l2))


def rk4_error_model(reference, qa0, *, kp, kv, h, duration, integrate_L=False, integrate_E=False,
                    exact_time=False):
    """Classical RK4 of q_a'' = q_a^d'' - kv (q_a' - r') - kp (q_a - r), every coordinate.

    With the exact model and point masses this *is* the testbed's closed loop in decomposed
    coordinates (RK4 commutes with the constant linear map S). ``integrate_L``/``integrate_E``:
    the reference r of that part is not evaluated in closed form at the stage times but
    integrated from its acceleration by the same RK4 alongside the plant, as Integrator blocks
    in a Simulink ode4 model would be; its stage values then carry the same stage defects as the
    plant's and the error is measured against it. Time is accumulated as MuJoCo does
    (t_{k+1} = t_k + h, stages at t_k + h/2 and t_k + h); ``exact_time`` uses k h instead.

    Returns:
        (N+1, n, m) errors at the step boundaries.
    """
    N = int(round(duration / h))
    n, m = qa0.shape
    if exact_time:
        tk = np.arange(N + 1) * h
    else:
        tk = np.empty(N + 1)
        tk[0] = 0.0
        for k in range(N):
            tk[k + 1] = tk[k] + h
    times = np.empty(2 * N + 2)
    times[0::2] = tk + 0.0 * h  # stage 1 at t_k (and t_N at the end)
    times[1::2] = tk + h / 2
    for k in range(N):
        times[2 * k + 2] = tk[k] + h  # stage 4 of step k: t_k + h (may differ from t_{k+1} by nothing)
    if hasattr(reference, "sample"):
        R = reference.sample(times)
    else:
        R = np.stack([reference(float(t)) for t in times])
    integ = np.zeros((n, m), dtype=bool)
    integ[0] = integrate_L
    integ[1:] = integrate_E

    def f(i, z):  # z = (x, x', y, y'); i = index into the half-step grid
        r, rd, rdd = R[i]
        y = np.where(integ, z[2], r)
        yd = np.where(integ, z[3], rd)
        return np.stack([z[1], rdd - kv * (z[1] - yd) - kp * (z[0] - y), z[3], rdd])

    z = np.stack([qa0, np.zeros_like(qa0), R[0, 0], R[0, 1]])
    out = np.empty((N + 1, n, m))
    for k in range(N + 1):
        out[k] = z[0] - np.where(integ, z[2], R[2 * k, 0])
        if k == N:
            break
        k1 = f(2 * k, z)
        k2 = f(2 * k + 1, z + h / 2 * k1)
        k3 = f(2 * k + 1, z + h / 2 * k2)
        k4 = f(2 * k + 2, z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


def sat_steady_state(scenario) -> tuple[float, float]:
    """The saturation law's residual inside the boundary layer, from the model mismatch alone.

    With point masses, the controller's S-hat (from the believed masses) and the true masses,
    the plant in the controller's coordinates has M'_a = S-hat^-T M S-hat^-1 (not block
    diagonal) while the law uses M-hat_a. Inside the layer (5.7) is linear, -k s / Phi, so with
    constant formation (e' = 0, q_a^d'' = (q_L^d'', 0)) the steady state is
    s = -(Phi / k) (M'_a - M-hat_a) q_a^d'' and e = s / lambda. Returns max abs of (s, e).
    """
    n = scenario.n
    masses = np.asarray(scenario.resolved["agents"]["masses"], dtype=float)
    est = np.asarray(scenario.resolved["estimate"]["masses"], dtype=float)
    p = scenario.controller_params
    S = np.zeros((n, n))
    S[0] = est / est.sum()
    for j in range(1, n):
        S[j, j - 1], S[j, j] = 1.0, -1.0
    Si = np.linalg.inv(S)
    Mp, Mh = Si.T @ np.diag(masses) @ Si, Si.T @ np.diag(est) @ Si
    qdd = scenario.reference(30.0)[2]  # (n, m), formation constant at 30 s
    k = float(p.m1.max() + p.gamma.max())
    s = -(p.phi / k) * (Mp - Mh) @ qdd
    lam = float(p.lam.max())
    return float(np.abs(s).max()), float(np.abs(s).max() / lam)


# Tolerances of the staleness test (tests/test_reproduction.py), by kind:
#   ("rel", r): abs(new - old) <= r abs(old).  Runs are deterministic (bit-exact on one machine
#       and numpy build), so these only have to absorb a refactor's change of operation order:
#       1e-6 for smooth quantities (transients, the saturation law, analytic values: round-off
#       is ~1e-14 of values of order 1e-3 and up); 1e-3 for the computed-torque floors of
#       ~1e-10 m, whose round-off share is eps * abs(q_L) ~ 3e-14 m (3e-4 relative); 1e-2 for
#       statistics of the sign law's limit cycle (bands, TV, switch counts): perturbing q(0) by
#       1e-6 m moves them by < 2e-5 relative, by 1e-2 m up to 35 % (TV), so 1e-2 tolerates
#       any round-off-level change and still pins the value to two digits.
#   ("below", b): round-off-level values (formation errors at machine precision): new <= b.
TOL: dict = {}


class _Values(dict):
    """Measured values with how each was measured and its tolerance."""

    def __init__(self):
        super().__init__()
        self.how: dict = {}

    def add(self, key, value, how, tol=("rel", 1e-6)):
        self[key] = float(value)
        self.how[key] = how
        TOL[key] = tol


def run_jobs(names=None, log=None) -> dict:
    """Runs the jobs (all by default); returns name -> (scenario, result)."""
    from ..simulation.runner import run
    from ..model.scenario import load_scenario

    out = {}
    for name in names or JOBS:
        path, overrides = JOBS[name]
        sc = load_scenario(SCENARIOS / path, overrides)
        if log:
            log(f"reproduce: {name}: {job_command(name)}")
        out[name] = (sc, run(sc))
    return out


def measure(runs: dict) -> _Values:
    """Every value the document quotes, from the job results."""
    v = _Values()
    R = {k: r for k, (_, r) in runs.items()}
    S = {k: s for k, (s, _) in runs.items()}
    ct, tg, sg, st = R["ct"], R["ct_text_gains"], R["smc_sign"], R["smc_sat"]
    L, E = slice(0, 1), slice(1, None)

    # -- computed torque, kp = 10, kv = 5 (the bundled scenario) -----------------------------
    v.add("ct_e_13", at(ct, 13.0), "ct: max abs e (all coordinates) at t = 13 s", ("rel", 1e-3))
    v.add("ct_e_13_50", max_abs(ct, 13, 50), "ct: max abs e, 13 <= t <= 50 s", ("rel", 1e-3))
    v.add("ct_eL_13_50", max_abs(ct, 13, 50, rows=L), "ct: max abs e_L, 13 <= t <= 50 s", ("rel", 1e-3))
    v.add("ct_eL_25_31", max_abs(ct, 25, 31, rows=L), "ct: max abs e_L, 25 <= t <= 31 s", ("rel", 1e-3))
    v.add("ct_eL_46_50", max_abs(ct, 46, 50, rows=L), "ct: max abs e_L, 46 <= t <= 50 s", ("rel", 1e-3))
    v.add("ct_eE_10_21", max_abs(ct, 10, 21, rows=E), "ct: max abs e_E, 10 <= t <= 21 s (1st change)",
          ("rel", 1e-3))
    w = _mask(ct.t, 10, 21)
    v.add("ct_eE_10_21_t", ct.t[w][np.argmax(np.abs(ct.e[w][:, 1:]).max(axis=(1, 2)))],
          "ct: time of that maximum [s]", ("rel", 1e-3))
    v.add("ct_eE_31_45", max_abs(ct, 31, 45, rows=E), "ct: max abs e_E, 31 <= t <= 45 s (2nd change)",
          ("rel", 1e-3))
    v.add("ct_eE_25_31", max_abs(ct, 25, 31, rows=E), "ct: max abs e_E, 25 <= t <= 31 s (held square)",
          ("below", 1e-13))
    v.add("ct_eE_48_50", max_abs(ct, 48, 50, rows=E), "ct: max abs e_E, 48 <= t <= 50 s (held rectangle)",
          ("below", 1e-13))
    w = _mask(ct.t, 25, 31)
    v.add("ct_TL_25_31", ct.ua[w][:, 0].mean(), "ct: mean T_L, 25 <= t <= 31 s [N]")
    v.add("ct_TL_dev_25_31", np.abs(ct.ua[w][:, 0] - 10.6).max(),
          "ct: max abs(T_L - 10.6 N), 25 <= t <= 31 s", ("rel", 1e-2))
    v.add("ct_TE_25_31", max_abs(ct, 25, 31, "ua", E), "ct: max abs T_E, 25 <= t <= 31 s [N]", ("below", 1e-9))
    v.add("ct_TE_48_50", max_abs(ct, 48, 50, "ua", E), "ct: max abs T_E, 48 <= t <= 50 s [N]", ("below", 1e-9))
    v.add("ct_TE_10_21", max_abs(ct, 10, 21, "ua", E), "ct: max abs T_E, 10 <= t <= 21 s [N]")
    over_m, over_rel = overshoot(ct)
    v.add("ct_overshoot_m", over_m, "ct: largest excursion past zero of an error, t <= 10 s [m]")
    v.add("ct_overshoot_rel", over_rel, "ct: the same relative to that coordinate's abs(e0)")
    v.add("ct_settle", settling(ct, 0.1), "ct: time after which max abs e stays below 0.1 m [s]")
    v.add("ct_e0", np.abs(ct.e[0]).max(), "ct: max abs e at t = 0 [m]")

    # -- the reconstructed references (Appendix B) ------------------------------------------
    ref = S["ct"].reference
    tt = np.arange(0, 50.0 + 1e-9, 0.01)
    samples = ref.sample(tt) if hasattr(ref, "sample") else np.stack([ref(float(x)) for x in tt])  # (N, 3, n, m)
    for a, b, name in ((10, 21, "1"), (31, 45, "2")):
        w = _mask(tt, a, b)
        v.add(f"ref_E2_v_max_{name}", np.abs(samples[w, 1, 2]).max(), f"q_E2^d: max abs velocity, {a}-{b} s [m/s]")
        v.add(f"ref_E2_a_max_{name}", np.abs(samples[w, 2, 2]).max(), f"q_E2^d: max abs acceleration, {a}-{b} s")
    v.add("ref_E13_ptp", np.ptp(samples[:, 0, [1, 3]], axis=0).max(), "q_E1^d, q_E3^d: max peak-to-peak over 0-50 s",
          ("below", 1e-12))

    # -- the gains of the report's text, kp = 5, kv = 10 --------------------------------------
    v.add("tg_e_13", at(tg, 13.0), "ct_text_gains: max abs e at t = 13 s")
    v.add("tg_e_13_21", max_abs(tg, 13, 21), "ct_text_gains: max abs e, 13 <= t <= 21 s")
    v.add("tg_e_25_31", max_abs(tg, 25, 31), "ct_text_gains: max abs e, 25 <= t <= 31 s")
    v.add("tg_e_46_50", max_abs(tg, 46, 50), "ct_text_gains: max abs e, 46 <= t <= 50 s", ("rel", 1e-3))
    over_m, over_rel = overshoot(tg)
    v.add("tg_overshoot_m", over_m, "ct_text_gains: largest excursion past zero, t <= 10 s [m] "
                                    "(negative: no error crosses zero)")
    qa0_err = ct.e[0]
    for name, kp, kv in (("ct", 10.0, 5.0), ("tg", 5.0, 10.0)):
        poles = np.roots([1.0, kv, kp]).astype(complex)
        zeta = kv / (2 * math.sqrt(kp))
        v.add(f"an_{name}_pole_re_slow", max(poles.real), f"analytic: slowest real part, kp={kp:g} kv={kv:g} [1/s]")
        v.add(f"an_{name}_pole_im", abs(poles.imag).max(), f"analytic: imaginary part [rad/s], kp={kp:g} kv={kv:g}")
        v.add(f"an_{name}_pole_fast", min(poles.real), f"analytic: fastest real part, kp={kp:g} kv={kv:g}")
        v.add(f"an_{name}_zeta", zeta, f"analytic: damping ratio kv / (2 sqrt kp), kp={kp:g} kv={kv:g}")
        v.add(f"an_{name}_e_13", np.abs(homogeneous(kp, kv, 13.0, qa0_err)).max(),
              f"analytic: max abs exp(A 13 s)(e0, 0) with the run's e0, kp={kp:g} kv={kv:g}")
    z = 5.0 / (2 * math.sqrt(10.0))
    v.add("an_ct_overshoot", math.exp(-math.pi * z / math.sqrt(1 - z * z)),
          "analytic: exp(-pi zeta / sqrt(1 - zeta^2)), kp=10 kv=5")

    # -- the computed-torque floor ------------------------------------------------------------
    h = S["ct"].sim.timestep
    qdd_L = float(S["ct"].reference(20.0)[2, 0, 0])
    v.add("an_floor", 10.0 * h ** 4 * qdd_L / 96.0, "analytic: RK4 stage-defect floor kp h^4 q_L^d'' / 96 [m]")
    for hh in STEPS:
        job = "ct" if hh == 0.01 else f"ct_dt{tag(hh)}"
        r, sch = R[job], S[job]
        v.add(f"fl_dt{tag(hh)}", max_abs(r, 25, 31, rows=L), f"ct at dt = {hh:g}: max abs e_L, 25 <= t <= 31 s",
              ("rel", 1e-3) if hh >= 0.005 else ("rel", 3e-2))
        v.add(f"an_fl_dt{tag(hh)}", 10.0 * hh ** 4 * qdd_L / 96.0, f"analytic floor at dt = {hh:g}")
        w = _mask(r.t, 25, 31)
        for exact in (False, True):
            e = rk4_error_model(sch.reference, r.qa[0], kp=10.0, kv=5.0, h=hh, duration=31.0, exact_time=exact)
            k = len(e)
            if exact:
                v.add(f"nm_fl_exact_dt{tag(hh)}", np.abs(e[w[:k], 0]).max(),
                      f"numpy RK4 at dt = {hh:g}, time k h: max abs e_L, 25 <= t <= 31 s", ("rel", 3e-2))
            else:
                v.add(f"nm_fl_diff_dt{tag(hh)}", np.abs(e - r.e[:k]).max(),
                      f"numpy RK4 at dt = {hh:g}, time accumulated: max abs(e_model - e_testbed), 0-31 s",
                      ("below", 1e-11))
        v.add(f"time_drift_dt{tag(hh)}", abs(r.t[_mask(r.t, 31, 31)][0] - 31.0),
              f"ct at dt = {hh:g}: abs(t_mujoco - 31 s) at step 31/dt [s]", ("below", 1e-10))
    lin = R["ct_linear_ref"]
    v.add("lin_eL_25_31", max_abs(lin, 25, 31, rows=L), "ct_linear_ref: max abs e_L, 25 <= t <= 31 s",
          ("below", 1e-13))
    v.add("lin_e_25_31", max_abs(lin, 25, 31), "ct_linear_ref: max abs e (all), 25 <= t <= 31 s", ("below", 1e-13))

    # -- the pure-numpy RK4 model ---------------------------------------------------------------
    sc = S["ct"]
    kw = dict(kp=10.0, kv=5.0, h=h, duration=sc.duration)
    closed = rk4_error_model(sc.reference, ct.qa[0], **kw)
    v.add("nm_closed_diff", np.abs(closed - ct.e).max(),
          "numpy RK4, reference in closed form: max abs(e_model - e_testbed), 0 <= t <= 50 s", ("below", 1e-11))
    intL = rk4_error_model(sc.reference, ct.qa[0], integrate_L=True, **kw)
    t = ct.t
    v.add("nm_intL_eL_13", np.abs(intL[np.argmin(np.abs(t - 13.0)), 0]).max(),
          "numpy RK4, q_L^d integrated: max abs e_L at t = 13 s", ("below", 1e-12))
    v.add("nm_intL_eL_13_50", np.abs(intL[_mask(t, 13, 50), 0]).max(),
          "numpy RK4, q_L^d integrated: max abs e_L, 13 <= t <= 50 s", ("below", 1e-12))
    v.add("nm_intL_eE_10_21", np.abs(intL[_mask(t, 10, 21), 1:]).max(),
          "numpy RK4, q_L^d integrated: max abs e_E, 10 <= t <= 21 s", ("rel", 1e-3))
    intA = rk4_error_model(sc.reference, ct.qa[0], integrate_L=True, integrate_E=True, **kw)
    v.add("nm_intA_e_13", np.abs(intA[np.argmin(np.abs(t - 13.0))]).max(),
          "numpy RK4, all references integrated: max abs e at t = 13 s", ("rel", 1e-2))
    v.add("nm_intA_eE_15_50", np.abs(intA[_mask(t, 15, 50), 1:]).max(),
          "numpy RK4, all references integrated: max abs e_E, 15 <= t <= 50 s", ("below", 1e-12))

    # -- sliding mode -----------------------------------------------------------------------------
    for pre, r in (("sg", sg), ("sat", st)):
        tol = ("rel", 1e-2) if pre == "sg" else ("rel", 1e-6)
        for a, b in ((13, 21), (25, 31), (31, 45), (46, 50), (10, 50)):
            v.add(f"{pre}_e_{a}_{b}", max_abs(r, a, b), f"{pre}: max abs e, {a} <= t <= {b} s", tol)
            v.add(f"{pre}_s_{a}_{b}", max_abs(r, a, b, "s"), f"{pre}: max abs s, {a} <= t <= {b} s", tol)
        v.add(f"{pre}_settle", settling(r, 0.1), f"{pre}: time after which max abs e stays below 0.1 m [s]", tol)
        v.add(f"{pre}_tv_25_31", total_variation(r, 25, 31), f"{pre}: TV(T_a) per second, 25 <= t <= 31 s [N/s]",
              ("rel", 1e-2) if pre == "sg" else ("rel", 1e-3))
        v.add(f"{pre}_jump_25_31", max_jump(r, 25, 31), f"{pre}: largest one-step change of a T_a component, "
                                                       "25 <= t <= 31 s [N]", ("rel", 1e-2) if pre == "sg" else ("rel", 1e-3))
        v.add(f"{pre}_switch_25_31", switch_rate(r, 25, 31, 200.0),
              f"{pre}: one-step T_a jumps above gamma = 200 N per second (all 8 components), 25 <= t <= 31 s", tol)
    jumps = (np.abs(np.diff(sg.ua, axis=0)) > 200.0).sum(axis=(1, 2))  # per step, all components
    per_s = np.convolve(jumps, np.ones(100), "valid")  # sliding 1 s (100 steps) windows
    starts = sg.t[1:len(per_s) + 1] - 0.01
    ok = (starts >= 10 - 1e-9) & (starts <= 49 + 1e-9)
    k = int(np.argmax(np.where(ok, per_s, -1)))
    v.add("sg_switch_10_50", jumps[_mask(sg.t[1:], 10.01, 50)].sum() / 40.0,
          "smc_sign: one-step T_a jumps above 200 N per second (all components), 10 < t <= 50 s", ("rel", 1e-2))
    v.add("sg_switch_peak", per_s[k], "smc_sign: most such jumps in any 1 s window starting in 10-49 s", ("rel", 1e-2))
    v.add("sg_switch_peak_t", starts[k], "smc_sign: start of that window [s]", ("rel", 1e-2))
    v.add("ct_tv_25_31", total_variation(ct, 25, 31), "ct: TV(T_a) per second, 25 <= t <= 31 s [N/s]",
          ("below", 1e-7))
    pert = R["smc_sign_perturbed"]
    stats = [(lambda r, a=a, b=b, arr=arr: max_abs(r, a, b, arr)) for a, b in ((13, 21), (25, 31), (46, 50))
             for arr in ("e", "s")] + [lambda r: total_variation(r, 25, 31), lambda r: switch_rate(r, 25, 31, 200.0)]
    v.add("sg_perturb_rel", max(abs(f(pert) - f(sg)) / abs(f(sg)) for f in stats),
          "smc_sign_perturbed vs smc_sign: largest relative change of the band, abs(s), TV and switch-rate "
          "statistics", ("below", 1e-3))
    v.add("ratio_sign_sat_13_21", v["sg_e_13_21"] / v["sat_e_13_21"], "sg_e_13_21 / sat_e_13_21", ("rel", 1e-2))
    v.add("ratio_sign_sat_25_31", v["sg_e_25_31"] / v["sat_e_25_31"], "sg_e_25_31 / sat_e_25_31", ("rel", 1e-2))
    v.add("ratio_settle_sign_ct", v["sg_settle"] / v["ct_settle"], "sg_settle / ct_settle", ("rel", 1e-2))
    v.add("an_ct_t_1e13", math.log(v["ct_e0"] / 1e-13) / 2.5,
          "analytic: time for exp(-2.5 t) to take the largest initial error to 1e-13 m [s]")
    s_ss, e_ss = sat_steady_state(S["smc_sat"])
    v.add("an_sat_s_ss", s_ss, "analytic: saturation steady state max abs s = (Phi/k) abs((M'_a - M^_a) q_a^d'')")
    v.add("an_sat_e_ss", e_ss, "analytic: the same for e = s / lambda")
    p = S["smc_sat"].controller_params
    v.add("an_sat_bound_e", p.phi / float(p.lam.max()), "analytic: boundary-layer guarantee abs(e) <= Phi / lambda")

    # -- timestep and sampling ----------------------------------------------------------------------
    for hh in STEPS:
        r = sg if hh == 0.01 else R[f"sign_dt{tag(hh)}"]
        v.add(f"sw_sign_dt{tag(hh)}", max_abs(r, 25, 31), f"sign at dt = {hh:g}: max abs e, 25 <= t <= 31 s", ("rel", 1e-2))
        v.add(f"sw_sign_s_dt{tag(hh)}", max_abs(r, 25, 31, "s"), f"sign at dt = {hh:g}: max abs s, 25 <= t <= 31 s",
              ("rel", 1e-2))
    for hh in (0.02, 0.001):
        v.add(f"sw_sat_dt{tag(hh)}", max_abs(R[f"sat_dt{tag(hh)}"], 25, 31),
              f"saturation at dt = {hh:g}: max abs e, 25 <= t <= 31 s")
    for T in PERIODS:
        r = R[f"sign_zoh{tag(T)}"]
        v.add(f"zoh_sign_{tag(T)}", max_abs(r, 25, 31), f"sign, dt 0.001, zero-order hold {T:g} s: max abs e, "
                                                        "25 <= t <= 31 s", ("rel", 1e-2))
        v.add(f"zoh_sign_s_{tag(T)}", max_abs(r, 25, 31, "s"), f"the same, max abs s", ("rel", 1e-2))
    v.add("ratio_zoh_cont_0p01", v["zoh_sign_0p01"] / v["sw_sign_dt0p01"],
          "sign band: zero-order hold 0.01 s (dt 0.001) / continuous at dt 0.01", ("rel", 1e-2))
    v.add("zoh_sat_0p02", max_abs(R["sat_zoh0p02"], 25, 31),
          "saturation, dt 0.001, zero-order hold 0.02 s: max abs e, 25 <= t <= 31 s")
    # least-squares slope of log(band) against log(dt): the order of the sign law's residual
    hs = np.array(STEPS)
    bands = np.array([v[f"sw_sign_dt{tag(x)}"] for x in STEPS])
    v.add("sw_sign_order", np.polyfit(np.log(hs), np.log(bands), 1)[0], "slope of log band vs log dt (sign)",
          ("rel", 1e-2))
    Ts = np.array(PERIODS)
    zb = np.array([v[f"zoh_sign_{tag(x)}"] for x in PERIODS])
    v.add("zoh_sign_order", np.polyfit(np.log(Ts), np.log(zb), 1)[0], "slope of log band vs log T (sign, ZOH)",
          ("rel", 1e-2))
    return v


# ----------------------------------------------------------------------------- comparison
def run_compare(log=None):
    from .compare import load_variants, run_variants

    _, variants = load_variants(SCENARIOS / COMPARE_FILE, COMPARE_VARIANTS, COMPARE_SET)
    return run_variants(variants, log=log)


COMPARE_KEYS = ([key for _, key, _ in TABLE_ROWS if key not in ("wall_time_s", "diverged")]
                + [key for _, key, _ in PHYSICAL_ROWS])  # (e_q: where the agents are; the prose quotes it)


def compare_numbers(runs) -> dict:
    return {r.variant.name: {k: r.metrics.get(k) for k in COMPARE_KEYS} for r in runs}


# ----------------------------------------------------------------------------- the claims table
#: (section, the report's claim, the report's value, our value (format string over the values),
#:  job(s) measured, verdict, why)
CLAIMS = [
    ("6.3.1", "errors from t = 13 s", "O(1e-13) m",
     "e_E {ct_eE_25_31:.1e} (held square), {ct_eE_48_50:.1e} (held rectangle); e_L {ct_eL_13_50:.2e}",
     "ct", "partly",
     "formation errors reach round-off between changes; e_L floors at kp h^4 q_L^d''/96 = {an_floor:.2e} m, "
     "an RK4 stage defect of the curved q_L^d (see 'What limits the floor')"),
    ("6.3.1", "max error at the formation changes", "2e-9 m",
     "{ct_eE_10_21:.2e} (10-21 s, peak at {ct_eE_10_21_t:.2f} s), {ct_eE_31_45:.2e} (31-45 s)",
     "ct", "agree", "same order; ours is raised through each whole transition, largest at its jerk switches"),
    ("6.3.1", "conclusion: maximum error", "1e-13 m", "{ct_e_13_50:.2e} (13-50 s)", "ct", "disagree",
     "the 1e-13 holds only between changes and only for e_E; see the two rows above"),
    ("6.3.1", "T_L converges to a constant", "constant, nonzero",
     "{ct_TL_25_31:.7g} N (M_L q_L^d'' = 106 * 0.1 = 10.6 N; max deviation {ct_TL_dev_25_31:.1e} N)", "ct",
     "agree", "M_L = sum of the masses"),
    ("6.3.1", "T_E converges to zero between changes", "0",
     "{ct_TE_25_31:.1e} N (25-31 s), {ct_TE_48_50:.1e} N (48-50 s); up to {ct_TE_10_21:.3g} N during a change",
     "ct", "agree", ""),
    ("6.3.1", "overshoot is present", "yes",
     "yes with kp=10, kv=5: {ct_overshoot_m:.3f} m = {ct_overshoot_rel:.2%} of e0 (analytic {an_ct_overshoot:.2%}); "
     "none with kp=5, kv=10", "ct, ct_text_gains", "agree (kp=10, kv=5)",
     "kp=5, kv=10 is overdamped (zeta {an_tg_zeta:.2f}): from rest no error crosses zero"),
    ("6.3.1", "gains", "kp = 5, kv = 10",
     "kp = 5, kv = 10: e(13 s) = {tg_e_13:.2e} m (analytic {an_tg_e_13:.2e}), no overshoot; kp = 10, kv = 5: "
     "transient left at 13 s {an_ct_e_13:.1e} m (analytic)", "ct_text_gains, ct", "disagree",
     "only kp = 10, kv = 5 fits the report's figures: see Gains"),
    ("6.3.2", "sign: error band", "0.06 m",
     "{sg_e_13_21:.3f} (13-21 s), {sg_e_25_31:.3f} (25-31 s), {sg_e_46_50:.3f} m (46-50 s)", "smc_sign", "agree", ""),
    ("6.3.2", "sign: abs(s) band", "0.2",
     "{sg_s_13_21:.3f}, {sg_s_25_31:.3f}, {sg_s_46_50:.3f}", "smc_sign", "agree", ""),
    ("6.3.2", "sign converges later than computed torque", "later",
     "max abs e < 0.1 m from {sg_settle:.2f} s vs {ct_settle:.2f} s ({ratio_settle_sign_ct:.1f} x)",
     "smc_sign, ct", "agree", "reaching phase at abs(T) ~ k, then e decays as exp(-lambda t)"),
    ("6.3.2", "sign: chattering", "clearly visible",
     "TV(T_a) {sg_tv_25_31:.0f} N/s, jumps up to {sg_jump_25_31:.0f} N, {sg_switch_25_31:.1f} jumps > 200 N per s "
     "(saturation: {sat_tv_25_31:.1e} N/s, {sat_jump_25_31:.1e} N)", "smc_sign, smc_sat", "agree",
     "25-31 s; switching is intermittent, not every step"),
    ("6.3.2", "saturation: error band", "0.004 m",
     "{sat_e_13_21:.4f} (13-21 s), {sat_e_25_31:.1e} (25-31 s), {sat_e_31_45:.4f} m (31-45 s)", "smc_sat",
     "agree", "the 0.004 is the band during the first change; between changes it is {sat_e_25_31:.1e} m"),
    ("6.3.2", "saturation: abs(s) band", "0.008",
     "{sat_s_13_21:.4f} (13-21 s), {sat_s_25_31:.1e} (25-31 s)", "smc_sat", "agree", "same order during a change"),
    ("6.3.2", "saturation: error smaller than sign", "0.004 vs 0.06",
     "{ratio_sign_sat_13_21:.0f} x smaller (13-21 s), {ratio_sign_sat_25_31:.0f} x (25-31 s)", "smc_sign, smc_sat",
     "agree", "sat's residual is the model mismatch through the linear layer gain, (Phi/k) abs(dM q_a^d'') = "
              "{an_sat_s_ss:.2e} in s, {an_sat_e_ss:.2e} m in e, independent of dt"),
    ("6.3.2", "sign's residual comes from the sample time", "error smaller for smaller steps",
     "band {sw_sign_dt0p02:.3f} / {sw_sign_dt0p01:.3f} / {sw_sign_dt0p005:.3f} / {sw_sign_dt0p002:.4f} / "
     "{sw_sign_dt0p001:.4f} m at dt 0.02 / 0.01 / 0.005 / 0.002 / 0.001 (order {sw_sign_order:.2f})",
     "smc_sign, sign_dt*", "agree", "roughly proportional to the step; a zero-order hold gives the same "
                                   "(order {zoh_sign_order:.2f} in the period)"),
]


def claims_table(values: dict) -> str:
    lines = ["| § | report's claim | report | testbed | run (see below) | verdict | why |",
             "|---|---|---|---|---|---|---|"]
    for sec, claim, theirs, ours, job, verdict, why in CLAIMS:
        lines.append(f"| {sec} | {claim} | {theirs} | {ours.format(**values)} | {job} | {verdict} | "
                     f"{why.format(**values)} |")
    return "\n".join(lines)


def jobs_table(names) -> str:
    lines = ["| run | command |", "|---|---|"]
    for name in names:
        lines.append(f"| `{name}` | `{job_command(name)}` |")
    return "\n".join(lines)


def floor_table(values: dict) -> str:
    lines = ["| dt [s] | testbed: max abs e_L, 25-31 s [m] | kp h^4 q_L^d'' / 96 [m] | numpy RK4, clock t += h: "
             "max abs(e - e_testbed) [m] | numpy RK4, clock k h: max abs e_L [m] | MuJoCo clock drift at 31 s [s] |",
             "|---|---|---|---|---|---|"]
    for h in STEPS:
        t = tag(h)
        lines.append(f"| {h:g} | {values[f'fl_dt{t}']:.3e} | {values[f'an_fl_dt{t}']:.3e} | "
                     f"{values[f'nm_fl_diff_dt{t}']:.1e} | {values[f'nm_fl_exact_dt{t}']:.3e} | "
                     f"{values[f'time_drift_dt{t}']:.1e} |")
    return "\n".join(lines)


def sweep_table(values: dict) -> str:
    lines = ["| step or period [s] | sign, continuous (RK4 stages), dt = step: e / s | "
             "sign, zero-order hold, dt = 0.001: e / s | saturation: e |",
             "|---|---|---|---|"]
    for h in STEPS:
        cont = f"{values[f'sw_sign_dt{tag(h)}']:.4f} / {values[f'sw_sign_s_dt{tag(h)}']:.3f}"
        zoh = (f"{values[f'zoh_sign_{tag(h)}']:.4f} / {values[f'zoh_sign_s_{tag(h)}']:.3f}"
               if h in PERIODS else "-")
        sat = "-"
        if h == 0.01:
            sat = f"{values['sat_e_25_31']:.3e} (continuous)"
        elif h in (0.02, 0.001):
            sat = f"{values[f'sw_sat_dt{tag(h)}']:.3e} (continuous)"
        if h == 0.02:
            sat += f", {values['zoh_sat_0p02']:.3e} (hold)"
        lines.append(f"| {h:g} | {cont} | {zoh} | {sat} |")
    return "\n".join(lines)


def compare_table(runs) -> str:
    """The comparison's Markdown table without its wall-time row (timings are not reproducible)."""
    from .compare import TABLE_ROWS, markdown_table

    wall = next(label for label, key, _ in TABLE_ROWS if key == "wall_time_s")
    return "\n".join(x for x in markdown_table(runs).splitlines() if not x.startswith(f"| {wall} |"))


# ----------------------------------------------------------------------------- figures
def figures(out: Path, runs: dict, values: dict, compare_runs) -> list[Path]:
    from .compare import plot_error_norms
    from ..sinks.plots import new_figure, save, series_color

    out.mkdir(parents=True, exist_ok=True)
    ct_sc, ct = runs["ct"]
    _, sg = runs["smc_sign"]
    _, st = runs["smc_sat"]
    labels = ["L.x", "L.y"] + [f"E{j}.{c}" for j in range(1, ct_sc.n) for c in "xy"]
    written = []

    def comps(ax, r, array, title, ylabel, tmax=None, lw=0.9):
        a = getattr(r, array).reshape(len(r.t), -1)
        w = r.t <= (tmax if tmax is not None else r.t[-1]) + 1e-9
        for k in range(a.shape[1]):
            ax.plot(r.t[w], a[w, k], lw=lw, color=series_color(k), label=labels[k])
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)

    def finish(fig, name, legend_ax=None):
        if legend_ax is not None:
            fig.legend(*legend_ax.get_legend_handles_labels(), loc="outside right center", fontsize=8, frameon=False)
        p = out / name
        save(fig, p)
        written.append(p)

    # fig. 6.4: x-y-time
    from ..maths.decomposition import Decomposition

    masses = np.asarray(ct_sc.resolved["agents"]["masses"], dtype=float)
    M = masses[:, None, None] * np.eye(2)[None]
    D = Decomposition(M)
    qd = np.stack([D.S_inv(x) for x in ct.qa_des[::5]])
    q = ct.q[::5]
    tt = ct.t[::5]
    fig = new_figure(6.4, 5.6)[0]
    fig.clear()
    ax = fig.add_subplot(projection="3d")
    for i in range(ct_sc.n):
        ax.plot(q[:, i, 0], q[:, i, 1], tt, color=series_color(i), lw=1.4, label=f"agent {i + 1}")
        ax.plot(qd[:, i, 0], qd[:, i, 1], tt, color=series_color(i), lw=0.8, ls="--", alpha=0.7)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("t [s]")
    ax.view_init(elev=22, azim=-60)
    ax.set_title("fig. 6.4: computed torque, x-y-t (dashed: desired)", fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    finish(fig, "fig6_4_xyt.png")

    def envelope(t, y, block=10):
        """Block maxima (10 steps = 0.1 s) of a positive series: readable on a log axis where
        round-off alternates with exact zeros."""
        k = len(y) // block * block
        return t[:k:block], np.maximum(y[:k].reshape(-1, block).max(axis=1), 1e-16)

    # fig. 6.5: computed torque errors, full, zoom, and log
    fig, axes = new_figure(11, 6.4, 2, 2)
    comps(axes[0, 0], ct, "e", "fig. 6.5 left: errors e", "e [m]")
    comps(axes[0, 1], ct, "e", "fig. 6.5 right: the first 8 s", "e [m]", tmax=8.0)
    ax = axes[1, 0]
    ax.semilogy(*envelope(ct.t, np.abs(ct.e[:, 0]).max(axis=1)), lw=1.0, color=series_color(0),
                label="max abs e_L")
    ax.semilogy(*envelope(ct.t, np.abs(ct.e[:, 1:]).max(axis=(1, 2))), lw=1.0, color=series_color(3),
                label="max abs e_E")
    ax.axhline(1e-13, color="k", ls=":", lw=1.0, label="report: 1e-13")
    ax.axhline(2e-9, color="k", ls="--", lw=1.0, label="report: 2e-9")
    for tx in (10, 21, 31, 45):
        ax.axvline(tx, color="0.6", lw=0.6)
    ax.set_ylim(1e-16, 1e2)
    ax.set_title("log scale, maxima over 0.1 s (grey: formation changes)", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("abs e [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    ax = axes[1, 1]
    w = _mask(ct.t, 9, 50)
    ax.semilogy(*envelope(ct.t[w], np.abs(ct.e[w, 0]).max(axis=1)), lw=1.0, color=series_color(0),
                label="testbed e_L (q_L^d closed form)")
    ax.semilogy(*envelope(ct.t[w], np.abs(ct.e[w, 1:]).max(axis=(1, 2))), lw=1.0, color=series_color(3),
                label="testbed e_E")
    intL = rk4_error_model(ct_sc.reference, ct.qa[0], kp=10.0, kv=5.0, h=ct_sc.sim.timestep, duration=ct_sc.duration,
                           integrate_L=True)
    ax.semilogy(*envelope(ct.t[w], np.abs(intL[w, 0]).max(axis=1)), lw=1.0, color=series_color(2),
                label="numpy RK4 e_L, q_L^d integrated")
    ax.axhline(1e-13, color="k", ls=":", lw=1.0)
    ax.set_ylim(1e-16, 1e-7)
    ax.set_title("zoom 9-50 s: the floor of e_L", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    finish(fig, "fig6_5_ct_errors.png", axes[0, 0])

    # fig. 6.6: computed torque inputs
    fig, axes = new_figure(11, 3.4, 1, 2)
    comps(axes[0], ct, "ua", "fig. 6.6: inputs T_a", "T_a [N]")
    comps(axes[1], ct, "ua", "zoom: T_a after 8 s", "T_a [N]")
    axes[1].set_xlim(8, 50)
    w = ct.t >= 8
    lo, hi = ct.ua[w].min(), ct.ua[w].max()
    axes[1].set_ylim(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))
    finish(fig, "fig6_6_ct_inputs.png", axes[0])

    # figs. 6.7 and 6.8: sliding mode errors and inputs
    for r, name, title in ((sg, "fig6_7_smc_sign.png", "fig. 6.7: sliding mode, sign"),
                           (st, "fig6_8_smc_sat.png", "fig. 6.8: sliding mode, saturation (Phi = 1)")):
        fig, axes = new_figure(11, 6.4, 2, 2)
        comps(axes[0, 0], r, "e", f"{title}: errors e", "e [m]")
        comps(axes[0, 1], r, "ua", f"{title}: inputs T_a", "T_a [N]", lw=0.6)
        comps(axes[1, 0], r, "e", "errors after 8 s", "e [m]")
        axes[1, 0].set_xlim(8, 50)
        band = max_abs(r, 8, 50)
        axes[1, 0].set_ylim(-1.3 * band, 1.3 * band)
        t0 = round(values["sg_switch_peak_t"], 1)  # the sign law's busiest second, for both laws
        comps(axes[1, 1], r, "ua", f"inputs T_a, {t0:.1f}-{t0 + 1:.1f} s (sign's busiest second)", "T_a [N]", lw=0.8)
        axes[1, 1].set_xlim(t0, t0 + 1)
        w = _mask(r.t, t0, t0 + 1)
        lo, hi = r.ua[w].min(), r.ua[w].max()
        axes[1, 1].set_ylim(lo - 0.1 * (hi - lo) - 1e-6, hi + 0.1 * (hi - lo) + 1e-6)
        finish(fig, name, axes[0, 0])

    # fig. 6.9: sliding surfaces
    fig, axes = new_figure(11, 6.4, 2, 2)
    comps(axes[0, 0], sg, "s", "fig. 6.9 left: s, sign", "s [m/s]")
    comps(axes[0, 1], st, "s", "fig. 6.9 right: s, saturation", "s [m/s]")
    for ax, r in ((axes[1, 0], sg), (axes[1, 1], st)):
        comps(ax, r, "s", "after 8 s", "s [m/s]")
        ax.set_xlim(8, 50)
        band = max_abs(r, 8, 50, "s")
        ax.set_ylim(-1.3 * band, 1.3 * band)
    finish(fig, "fig6_9_sliding.png", axes[0, 0])

    # the timestep and sampling study
    fig, ax = new_figure(6.4, 4.6)
    hs = np.array(STEPS)
    ax.loglog(hs, [values[f"sw_sign_dt{tag(h)}"] for h in STEPS], "o-", color=series_color(1),
              label="sign, continuous, dt = step")
    ax.loglog(PERIODS, [values[f"zoh_sign_{tag(T)}"] for T in PERIODS], "s--", color=series_color(3),
              label="sign, zero-order hold, dt = 0.001")
    sat = [values["sw_sat_dt0p001"], values["sat_e_25_31"], values["sw_sat_dt0p02"]]
    ax.loglog([0.001, 0.01, 0.02], sat, "^-", color=series_color(2), label="saturation, continuous")
    ax.loglog(hs, values["sw_sign_dt0p01"] * hs / 0.01, ":", color="0.5", label="proportional to the step")
    ax.axhline(0.06, color="k", ls=":", lw=0.8)
    ax.text(0.0011, 0.066, "report: 0.06 (sign)", fontsize=7)
    ax.axhline(0.004, color="k", ls="--", lw=0.8)
    ax.text(0.0011, 0.0044, "report: 0.004 (saturation)", fontsize=7)
    ax.set_xlabel("integrator step or hold period [s]")
    ax.set_ylabel("max abs e, 25-31 s [m]")
    ax.set_title("residual error band vs step", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=2, fontsize=7, frameon=False)
    finish(fig, "fig_step_study.png")

    # computed-torque floor vs dt
    fig, ax = new_figure(6.4, 4.2)
    ax.loglog(hs, [values[f"fl_dt{tag(h)}"] for h in STEPS], "o-", color=series_color(0),
              label="testbed: max abs e_L, 25-31 s")
    ax.loglog(hs, [values[f"an_fl_dt{tag(h)}"] for h in STEPS], "k--", lw=0.8, label="kp h^4 q_L^d'' / 96")
    ax.loglog(hs, [values[f"nm_fl_exact_dt{tag(h)}"] for h in STEPS], "s:", color=series_color(2), ms=4,
              label="numpy RK4 with the clock k h (no drift)")
    ax.axhline(1e-13, color="k", ls=":", lw=0.8)
    ax.text(0.0011, 1.3e-13, "report: 1e-13", fontsize=7)
    ax.set_xlabel("integrator step [s]")
    ax.set_ylabel("e_L floor [m]")
    ax.set_title("computed torque: floor of e_L vs step (RK4)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    finish(fig, "fig_ct_floor.png")

    p = out / "compare_error_norms.png"
    plot_error_norms(p, compare_runs, "seed ch. 6: " + " vs ".join(r.variant.name for r in compare_runs))
    written.append(p)
    return written


# ----------------------------------------------------------------------------- the document
_BLOCK = re.compile(r"(<!-- BEGIN generated: (?P<name>[a-z_]+) -->\n)(?P<body>.*?)(<!-- END generated: (?P=name) -->)",
                    re.S)
BLOCKS = ("claims", "jobs", "sweep_jobs", "floor", "sweep", "compare")
_INLINE = re.compile(r"<!--v (?P<key>[A-Za-z0-9_]+)(?: (?P<fmt>[^ \n]+?))?-->(?P<text>[^<\n]*)<!--/v-->")


def fmt_value(value, fmt: str | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return format(value, fmt or ".3g")


def render_blocks(values: dict, compare_runs_or_md) -> dict:
    """name -> Markdown of every generated block."""
    cmp_md = compare_runs_or_md if isinstance(compare_runs_or_md, str) else compare_table(compare_runs_or_md)
    used_jobs = ["ct", "ct_text_gains", "ct_linear_ref", "smc_sign", "smc_sat"]
    sweep_jobs = [j for j in JOBS if j not in used_jobs]
    return {
        "claims": claims_table(values),
        "jobs": jobs_table(used_jobs),
        "sweep_jobs": jobs_table(sweep_jobs),
        "floor": floor_table(values),
        "sweep": sweep_table(values),
        "compare": cmp_md,
    }


def fill_document(text: str, values: dict, blocks: dict) -> str:
    """The document with every generated block and inline value replaced."""

    def block(mt):
        name = mt.group("name")
        if name not in blocks:
            raise KeyError(f"{DOC_NAME}: unknown generated block {name!r}")
        return mt.group(1) + blocks[name] + "\n" + mt.group(4)

    def inline(mt):
        key = mt.group("key")
        if key not in values:
            raise KeyError(f"{DOC_NAME}: unknown value {key!r}")
        fmt = mt.group("fmt")
        return f"<!--v {key}{' ' + fmt if fmt else ''}-->{fmt_value(values[key], fmt)}<!--/v-->"

    return _INLINE.sub(inline, _BLOCK.sub(block, text))


def doc_values(doc: dict) -> dict:
    """The values the document may quote: the measured ones, the comparison's metrics as
    ``cmp_VARIANT_KEY`` and the run's meta (``meta_wall_time``, not checked by the tests)."""
    out = {**doc["values"], "meta_wall_time": doc["meta"]["wall_time_s"]}
    for variant, metrics in doc["compare"]["metrics"].items():
        for key, value in metrics.items():
            out[f"cmp_{variant}_{key}"] = value
    return out


def inline_keys(text: str) -> list[str]:
    return [mt.group("key") for mt in _INLINE.finditer(text)]


# ----------------------------------------------------------------------------- checking
def compare_values(new: dict, old: dict, keys=None) -> list[str]:
    """Problems (one line each) where ``new`` leaves the tolerance of ``old``."""
    problems = []
    for key in keys or old:
        if key not in new:
            problems.append(f"{key}: no longer measured")
            continue
        a, b = new[key], old[key]
        kind, x = TOL.get(key, ("rel", 1e-6))
        if kind == "below":
            ok = a <= x
            want = f"<= {x:g}"
        else:
            ok = (math.isnan(a) and math.isnan(b)) or abs(a - b) <= x * abs(b)
            want = f"{b:.6g} +- {x:g} relative"
        if not ok:
            problems.append(f"{key}: measured {a:.6g}, document says {want} ({TOL.get(key)})")
    return problems


def compare_metrics_problems(new: dict, old: dict, rel: float = 1e-2) -> list[str]:
    """The comparison table's metrics: every variant and metric within ``rel`` (the sign law's
    statistics set the tolerance, see :data:`TOL`); None (never settled) must stay None."""
    problems = []
    for variant, metrics in old.items():
        for key, b in metrics.items():
            a = new.get(variant, {}).get(key, "missing")
            if b is None or a is None or isinstance(b, bool):
                if a != b:
                    problems.append(f"compare {variant}.{key}: {a} != {b}")
            elif a == "missing" or abs(a - b) > rel * abs(b):
                problems.append(f"compare {variant}.{key}: measured {a}, document says {b}")
    return problems


# ----------------------------------------------------------------------------- main
def reproduce(out: Path, log=None) -> dict:
    """Runs everything and writes the JSON, the figures and the document's generated parts."""
    import mujoco

    from .. import __version__

    t0 = time.perf_counter()
    runs = run_jobs(log=log)
    values = measure(runs)
    crun = run_compare(log=log)
    elapsed_sim = time.perf_counter() - t0
    figs = figures(out / "figures", runs, values, crun)
    elapsed = time.perf_counter() - t0
    doc = {
        "generated_by": COMMAND,
        "meta": {"formation_mj": __version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
                 "python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
                 "wall_time_s": round(elapsed, 1), "simulation_wall_time_s": round(elapsed_sim, 1)},
        "jobs": {k: {"scenario": f"scenarios/{p}", "overrides": o, "command": job_command(k)}
                 for k, (p, o) in JOBS.items()},
        "values": dict(values),
        "how": values.how,
        "tolerances": {k: list(TOL[k]) for k in values},
        "compare": {"command": f"formation-mj compare scenarios/{COMPARE_FILE} --controllers "
                               f"{','.join(COMPARE_VARIANTS)} " + " ".join(f"--set {x}" for x in COMPARE_SET),
                    "metrics": compare_numbers(crun), "table": compare_table(crun)},
        "figures": [str(p.relative_to(out)) for p in figs],
    }
    (out / JSON_NAME).write_text(json.dumps(doc, indent=1, allow_nan=True) + "\n")
    md = out / DOC_NAME
    if md.exists():
        md.write_text(fill_document(md.read_text(), doc_values(doc), render_blocks(values, crun)))
    elif log:
        log(f"reproduce: {md} does not exist; numbers and figures written, no document filled")
    return doc


def check(json_path: Path, log=None) -> list[str]:
    """Reruns everything and lists what left the tolerances of the stored JSON."""
    old = json.loads(json_path.read_text())
    runs = run_jobs(log=log)
    values = measure(runs)
    problems = compare_values(values, old["values"])
    problems += compare_metrics_problems(compare_numbers(run_compare(log=log)), old["compare"]["metrics"])
    return problems


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m formation_mj.commands.reproduce", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "docs", help="where reproduction.md lives (default: docs/)")
    p.add_argument("--check", action="store_true", help="rerun and compare with OUT/reproduction_numbers.json only")
    p.add_argument("--list", action="store_true", help="list the stored values and how each is measured")
    p.add_argument("--fill", action="store_true",
                   help="only refill OUT/reproduction.md from the stored JSON (after editing its prose; no runs)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    log = None if args.quiet else (lambda msg: print(msg, file=sys.stderr))
    if args.list:
        doc = json.loads((args.out / JSON_NAME).read_text())
        for k, val in doc["values"].items():
            print(f"{k:<24} {val:<12.6g} {doc['how'][k]}  {doc['tolerances'][k]}")
        return 0
    if args.fill:
        doc = json.loads((args.out / JSON_NAME).read_text())
        md = args.out / DOC_NAME
        md.write_text(fill_document(md.read_text(), doc_values(doc),
                                    render_blocks(doc["values"], doc["compare"]["table"])))
        print(f"reproduce: refilled {md} from {args.out / JSON_NAME}")
        return 0
    if args.check:
        problems = check(args.out / JSON_NAME, log=log)
        for line in problems:
            print(f"stale: {line}", file=sys.stderr)
        print(f"reproduce --check: {len(problems)} problem(s)")
        return 1 if problems else 0
    reproduce(args.out, log=log)
    print(f"reproduce: wrote {args.out / JSON_NAME}, {args.out / 'figures'}/*.png and the generated parts of "
          f"{args.out / DOC_NAME}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
