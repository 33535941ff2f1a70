"""Run metrics: error levels, settling, effort and chattering, computed from a Result.

The figures use the recorded step-boundary rows, except the integrated ones (control effort,
TV(T), TV(T_a)) of a run that records every k-th boundary only (``output.log_every`` = k > 1):
those come from the sums the law stage adds at every step boundary (:attr:`Result.step_sums`),
so they are the figures of every step whatever k (``integrals_from``); with k = 1 they are
computed from the rows, which are every step. ``e`` errors are in decomposed
coordinates (row 0 = e_L, rows 1.. = e_E); ``e_q`` ones are the physical errors q - q^d per
agent and joint (:class:`formation_mj.simulation.sim.Result`).

Every law is judged by its own error: the settling time, steady window and band, and RMS are
those of e for the laws designed in decomposed coordinates (computed torque, sliding mode), and
of the error a per-agent law drives to zero (its module's ``own_error``: synchronisation
q_i - q_i^d and q_i - q_j, potentials the spacings, Lawton the hand points) otherwise; the
``error`` entry names it.
"""

from __future__ import annotations

import numpy as np

from ..simulation.sim import Result
from ..maths.synchrony import leader_follower  # noqa: F401  (below the controllers: master_slave reports it too)
from ..maths.shape import row_max  # (N, ...) -> (N,) max over the trailing axes, fast for short ones
from ..maths.actuation import ROUNDOFF, differing, differs


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def from_time(t: np.ndarray, start: float) -> np.ndarray:
    """(N,) bool: the rows at or after ``start`` (s) on the run's time grid. A recorded time is
    MuJoCo's accumulated ``d.time``, which can fall a few ulps short of the nominal k dt (the seed's
    row 650 is 6.499999999999906 s for 6.5): a start given as a round number (``[metrics] after``)
    includes that row. The tolerance, 1e-9 relative (as the duration's check on the step grid), is
    capped at a quarter of the smallest recorded interval, so it never reaches the row before."""
    if not np.isfinite(start):
        return t >= start
    tol = 1e-9 * max(1.0, abs(float(start)))
    if len(t) > 1:
        gaps = np.diff(t)
        tol = min(tol, 0.25 * float(gaps.min())) if gaps.min() > 0 else 0.0
    return t >= start - tol


#: A steady window is *short* below this many rows, or below :data:`SHORT_WINDOW_FRACTION` of
#: the run's rows, whichever is more. Its band and 'after' rows are a maximum over those rows:
#: under 10 they are a few samples (one, when the run settles at its last row), not a level
#: (sliding mode's chattering alone spans a few steps); and under 1 % of the run (the default
#: window, the last 20 %, is 20 times that) they are of the run's end, not of its steady state.
SHORT_WINDOW_ROWS = 10
SHORT_WINDOW_FRACTION = 0.01


def window_size(w: np.ndarray, t: np.ndarray) -> dict:
    """How many rows the steady window ``w`` ((N,) bool over the run's times ``t``, (N,)) holds:
    ``{"rows", "of", "short", "last_20_percent_from", "last_20_percent_short"}``; ``short`` below
    :data:`SHORT_WINDOW_ROWS` rows or :data:`SHORT_WINDOW_FRACTION` of the run's,
    ``last_20_percent_from`` the start of the default window (the one to suggest instead) and
    ``last_20_percent_short`` whether that one is short too (the run records too few rows for any
    [metrics] after to help: the advice is then to record more rows)."""
    rows, total = int(np.count_nonzero(w)), int(len(t))
    limit = max(SHORT_WINDOW_ROWS, SHORT_WINDOW_FRACTION * total)
    last = float(t[0] + 0.8 * (t[-1] - t[0])) if total else 0.0
    last_rows = int(np.count_nonzero(from_time(t, last))) if total else 0
    return {"rows": rows, "of": total, "short": rows < limit, "last_20_percent_from": last,
            "last_20_percent_short": last_rows < limit}


def _short_window_fix(size: dict, move: str) -> str:
    """What to do about a short window ``size`` (:func:`window_size`): a [metrics] after (``move``:
    how to name it) at the last 20 %, unless that window is short too, when only more rows help."""
    if size.get("last_20_percent_short"):
        return (f"the run records only {size['of']} rows, so even the last 20 % is short: "
                "record more rows (a smaller output.log_every) or a longer duration")
    return (f"set {move} (e.g. --set metrics.after={size['last_20_percent_from']:.3g}, the last 20 %) "
            "or a longer duration")


def short_window_text(metrics: dict, *, window: str | None = None, runs: str = "") -> str | None:
    """One line warning that the steady window holds very few rows (:func:`window_size`), naming
    it and what to do; None when it is not short. ``window``: how to name it (default: ``t >= START
    s (RULE)``); ``runs``: whose (compare: the variants' names)."""
    size = metrics.get("steady_window_size")
    if not size or not size["short"]:
        return None
    start, rule = metrics["steady_window_start"], metrics.get("steady_window_rule")
    what = window or f"t >= {start:.4g} s ({_WINDOW_RULES.get(rule, rule)})"
    held = "no row" if not size["rows"] else "1 row" if size["rows"] == 1 else f"{size['rows']} rows"
    of = ("that one sample" if size["rows"] == 1 else "no sample" if not size["rows"] else "those rows only")
    move = "an earlier [metrics] after" if rule == "metrics.after" else "[metrics] after"
    return (f"warning: the steady window {what} holds {held} of {size['of']}{' in ' + runs if runs else ''}: the "
            f"steady-state band and the 'after' rows are of {of}; {_short_window_fix(size, move)}")


def settling_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """The first time after which max |err| stays below ``threshold`` (None: never)."""
    above = np.flatnonzero(err >= threshold)
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1])


def compute(result: Result, *, threshold: float = 1e-3, after: float | None = None,
            duration: float | None = None, scenario=None, ctrl_range=None, window: float | None = None) -> dict:
    """The metrics of one run as a JSON-ready dict.

    Args:
        result: the run.
        threshold: |e| level (m or rad) that defines the settling time.
        after: start of the steady-state window (s), the scenario's ``[metrics] after``; default
            the settling time, or the last 20 % of the run when it never settles. It also
            starts e_q's steady band (see :func:`physical_error`).
        window: a steady-window start shared with other runs (``formation-mj compare``: the
            latest settling time of the compared runs), used where ``after`` is None by the
            'after' rows and the steady-state band, not by e_q's steady band, which is the
            run's own whichever command computes it.
        duration: the scenario's duration (for the real-time factor).
        scenario: optional; a controller module with ``extra_metrics(result, params)`` (e.g.
            ``lawton``'s hand-point errors) then adds its own figures, and the scenario's
            disturbances give the rejection figures (per kick: peak max abs(e) and recovery
            time; RMS while a persistent disturbance acts).
        ctrl_range: (n, m, 2) the agents' actuator ctrl ranges (inf where unlimited), for the
            fraction of time each agent saturates.

    The effort and total variations are of the law's commanded T (and T_a); where the run has
    ``T_applied`` (what MuJoCo's actuators applied), ``applied_forces`` says how often and by how
    much it differed from T (:func:`applied_forces_figures`).
    """
    t = result.t
    e = np.abs(result.e)
    eL = row_max(e[:, 0])
    eE = row_max(e[:, 1:]) if e.shape[1] > 1 else np.zeros_like(eL)
    label, own = _own_error(result, scenario)
    per_row = np.maximum(eL, eE) if own is None else np.abs(own).max(axis=1)
    ts = settling_time(t, per_row, threshold)
    default = window if window is not None else ts if ts is not None else t[0] + 0.8 * (t[-1] - t[0])
    start = after if after is not None else default
    rule = ("metrics.after" if after is not None else "common_settling_time" if window is not None
            else "settling_time" if ts is not None else "last_20_percent")
    w = from_time(t, start)
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    effort, tv, tv_a, integrals_from = _integrals(result, t, span)
    out = {
        "max_abs_e_L": float(eL.max()),
        "max_abs_e_E": float(eE.max()),
        "settling_threshold": threshold,
        "settling_time": ts,
        "steady_window_start": float(start),
        "steady_window_rule": rule,
        # (a table, not a scalar: a sweep's columns are the scalar figures)
        "steady_window_size": window_size(w, t),
        "max_abs_e_L_after": float(eL[w].max()) if w.any() else None,
        "max_abs_e_E_after": float(eE[w].max()) if w.any() else None,
        "steady_state_band": float(per_row[w].max()) if w.any() else None,
        "rms_e": float(np.sqrt(np.mean(result.e ** 2))) if own is None else float(np.sqrt(np.mean(own ** 2))),
        "rms_e_after": (float(np.sqrt(np.mean((result.e if own is None else own)[w] ** 2))) if w.any() else None),
        "error": label,
        "control_effort": effort,
        "total_variation_T_per_s": tv,
        "total_variation_Ta_per_s": tv_a,
        "integrals_from": integrals_from,
        "wall_time_s": result.wall_time,
        "real_time_factor": (span / result.wall_time) if result.wall_time > 0 else None,
        "diverged": result.diverged is not None,
        "diverged_time": result.diverged[0] if result.diverged else None,
        "diverged_reason": result.diverged[1] if result.diverged else None,
        "steps": int(len(t) - 1),
        "control_path": getattr(result, "control_path", "python"),
        "control_path_reason": getattr(result, "control_path_reason", None),
    }
    positions = scenario is not None and all(j == "slide" for j in scenario.agents.info.joint_types)
    out.update(physical_error(result, threshold, w, after, distances=positions))
    applied = getattr(result, "T_applied", None)
    if applied is not None:  # what the actuators applied against what the law commanded
        out["applied_forces"] = applied_forces_figures(result.T, applied, t)
    if result.q_hat is not None:  # sensing: how good were the controller's estimates
        with _overflow_quiet():  # (a diverged run's estimates can be huge)
            out["estimation_rms_q"] = float(np.sqrt(np.mean((result.q_hat - result.q) ** 2)))
            out["estimation_rms_qvel"] = float(np.sqrt(np.mean((result.qvel_hat - result.qvel) ** 2)))
            out["estimation_rms_qvel_after"] = (float(np.sqrt(np.mean((result.qvel_hat[w] - result.qvel[w]) ** 2)))
                                                if w.any() else None)
    if result.collisions is not None:
        out["collisions"] = dict(result.collisions)
    if getattr(result, "mujoco_warnings", ()):
        out["mujoco_warnings"] = list(result.mujoco_warnings)
    if scenario is not None and planar_positions(scenario):
        dmin = min_agent_distance(result.q)
        if np.isfinite(dmin).all():
            out["min_agent_distance"] = float(dmin.min())
    disturbances = getattr(scenario, "disturbances", None)
    if disturbances:
        out["disturbance"] = disturbance_rejection(result, disturbances, threshold)
    out.update(_saturation(result, ctrl_range, applied))
    if result.s is not None:
        s = row_max(np.abs(result.s))
        out["max_abs_s"] = float(s.max())
        out["max_abs_s_after"] = float(s[w].max()) if w.any() else None
    if scenario is not None:
        from .. import controllers

        module = controllers.get(scenario.controller)
        if getattr(module, "REFERENCE", True):
            exits = desired_outside_ranges(result, scenario.agents.info)
            if exits is not None:
                out["desired_outside_joint_range"] = exits
        extra = getattr(module, "extra_metrics", None)
        if extra is not None:
            out.update(extra(result, scenario.controller_params))
        if not getattr(module, "REFERENCE", True):
            out["tracks_reference"] = False
    return out


def desired_outside_ranges(result: Result, info) -> dict | None:
    """Where the desired configuration q^d leaves a joint's range (a published arm's limits:
    the Panda's joint4 ends at -0.07 rad), None when it never does. The limit's constraint force
    is no law's model, so such a run settles off target with no other sign of why.

    Returns {"joints": the DOFs whose q^d leaves its range (agent order), "agents", "first_time"
    (s), "fraction" (of the rows, any agent and DOF), "worst": {"joint", "agent", "beyond"} (by
    how much, in the joint's "unit")}."""
    ranges = getattr(info, "joint_ranges", None)
    if ranges is None or not np.isfinite(ranges).any():
        return None
    qd = result.q_des  # (N, n, m)
    lo, hi = ranges[:, 0], ranges[:, 1]
    with np.errstate(invalid="ignore"):  # (inf - inf where a side is unlimited: never beyond)
        beyond = np.maximum(lo - qd, qd - hi)
    beyond = np.where(np.isfinite(beyond), beyond, -np.inf)
    outside = beyond > 1e-9 * np.maximum(1.0, np.abs(qd))  # (round-off at a reference that touches a bound)
    if not outside.any():
        return None
    labels = info.dof_labels or info.joint_names
    rows = outside.any(axis=(1, 2))
    r, i, k = np.unravel_index(int(np.argmax(np.where(outside, beyond, -np.inf))), beyond.shape)
    return {"joints": [labels[j] for j in np.flatnonzero(outside.any(axis=(0, 1)))],
            "agents": [int(a) for a in np.flatnonzero(outside.any(axis=(0, 2)))],
            "first_time": float(result.t[np.argmax(rows)]), "fraction": float(rows.mean()),
            "worst": {"joint": labels[k], "agent": int(i), "beyond": float(beyond[r, i, k]),
                      "unit": "rad" if tuple(info.joint_types)[k:k + 1] == ("hinge",) else "m"}}


def _integrals(result: Result, t: np.ndarray, span: float) -> tuple[float, float, float, str]:
    """(control effort, TV(T) per s, TV(T_a) per s, where they come from): from the rows when
    they are every step (``log_every`` = 1: exactly as ever), from the run's step sums when it
    recorded every k-th step only and has them ("every step" either way), else from the rows
    ("recorded rows": a Result without step sums, made by hand)."""
    every = getattr(result, "log_every", None)
    sums = getattr(result, "step_sums", None)
    if every is not None and every > 1 and sums is not None:
        width = sums["t1"] - sums["t0"]
        per_s = (lambda x: x / width) if width > 0 else (lambda x: 0.0)
        return (sums["control_effort"], per_s(sums["total_variation_T"]), per_s(sums["total_variation_Ta"]),
                "every step")
    T = result.T
    with _overflow_quiet():  # (a diverged run's T can be ~1e160: T**2 is inf, said as such, not warned)
        effort = _trapz((T ** 2).sum(axis=(1, 2)), t)
        tv = float(np.abs(np.diff(T, axis=0)).sum()) / span if span > 0 else 0.0
        tv_a = float(np.abs(np.diff(result.ua, axis=0)).sum()) / span if span > 0 else 0.0
    return effort, tv, tv_a, "every step" if every == 1 else "recorded rows"


def _overflow_quiet():
    """numpy's overflow and invalid-operation warnings off for the block: a diverged run's
    inputs reach 1e160 and more (a model that believes masses 1e160 asks for that at t = 0), and
    their squares, sums and differences are inf or NaN, which the figures then are; a Python
    RuntimeWarning on the console would say nothing more, and hides the run's own report."""
    return np.errstate(over="ignore", invalid="ignore")


def _saturation(result: Result, ctrl_range, T_applied) -> dict:
    """``saturated_fraction`` (per agent) and ``saturated_fraction_any``: the fraction of the
    rows where an agent's ctrl sat at its ctrlrange (``ctrl_range`` (n, a, 2), inf where
    unlimited), or where its applied joint forces ``T_applied`` (N, n, m) differed from the
    commanded T beyond round-off (a forcerange or a joint's actuatorfrcrange, limits the ctrl
    does not show); {} when no ctrl is limited and no applied force differed."""
    sat = None
    if ctrl_range is not None and np.isfinite(ctrl_range).any():
        u = result.u
        sat = ((u <= ctrl_range[None, :, :, 0]) | (u >= ctrl_range[None, :, :, 1])).any(axis=2)
    if T_applied is not None:
        clipped = differs(result.T, T_applied).any(axis=2)
        if clipped.any():
            sat = clipped if sat is None else sat | clipped
    if sat is None:
        return {}
    return {"saturated_fraction": [float(x) for x in sat.mean(axis=0)],
            "saturated_fraction_any": float(sat.any(axis=1).mean())}


def applied_forces_figures(T: np.ndarray, T_applied: np.ndarray, t: np.ndarray) -> dict:
    """How the joint forces the actuators applied differ from the law's commanded T, both
    (N, n, m) at the row times t (N,): ``rows_differing_fraction`` (rows where some
    |T_applied - T| > ``rtol`` |T|: saturation, not round-off,
    :data:`formation_mj.maths.actuation.ROUNDOFF`), ``rows_differing``, ``max_abs_difference``
    (N or N m), ``rtol`` and, where they differed, ``control_effort_applied``: the effort
    int sum |T_applied|^2 dt the agents received (trapezoid over the recorded rows), beside the
    commanded ``control_effort``."""
    d = differing(T, T_applied)
    out = {"rows_differing_fraction": d["fraction"], "rows_differing": d["rows"],
           "max_abs_difference": d["max_abs"], "rtol": ROUNDOFF}
    if d["rows"]:
        with _overflow_quiet():
            out["control_effort_applied"] = _trapz((np.asarray(T_applied) ** 2).sum(axis=(1, 2)), t)
    return out


def applied_forces_line(metrics: dict) -> str | None:
    """The console's one line when the applied forces differed from the commanded ones (None:
    they did not, or the run has no T_applied)."""
    a = metrics.get("applied_forces")
    if not a or not a["rows_differing"]:
        return None
    return (f"  {'applied != commanded':<24} in {a['rows_differing_fraction']:.1%} of the rows, by up to "
            f"{a['max_abs_difference']:.4g}: T, T_a, u, effort and TV are the law's commands; T_applied (npz) is "
            f"what the agents got\n  {'effort applied':<24} {a['control_effort_applied']:.4g}")


def _own_error(result: Result, scenario):
    """(label, (N, k) errors) of a per-agent law's ``own_error``, or the decomposed e's
    label and None."""
    if scenario is not None:
        from .. import controllers

        own = getattr(controllers.get(scenario.controller), "own_error", None)
        if own is not None:
            return own(result, scenario.controller_params)
    return "e = q_a - q_a^d (decomposed)", None


def physical_error(result: Result, threshold: float, w: np.ndarray, after: float | None, *,
                   distances: bool = False) -> dict:
    """The physical error e_q = q - q^d: its maximum, its maximum in the run's steady window
    ``w`` (the same rows as the other ``_after`` figures), its own settling time (``threshold``)
    and the steady band from there (from ``after``, the scenario's ``[metrics] after``, when
    given; the last 20 % of the run when it never settles; where it starts and why in
    ``steady_band_e_q_window``), and the velocity error edot_q in the window. The band is the
    run's own whatever window the 'after' rows use (a compare's shared one): run, compare,
    sweep and tune report the same band for the same run. These are of its largest
    coordinate, max_i,k |q_ik - q^d_ik|. With ``distances`` (agents whose coordinates are all
    slide joints: positions), also the farthest agent's distance from where it should be,
    max_i ||q_i - q^d_i|| (Euclidean over its coordinates): over the run, in the window and at
    the end."""
    t = result.t
    eq = row_max(np.abs(result.e_q))
    eqd = row_max(np.abs(result.edot_q))
    ts = settling_time(t, eq, threshold)
    start = after if after is not None else (ts if ts is not None else t[0] + 0.8 * (t[-1] - t[0]))
    rule = "metrics.after" if after is not None else "settling_time_e_q" if ts is not None else "last_20_percent"
    wq = from_time(t, start)
    out = {
        "max_abs_e_q": float(eq.max()),
        "max_abs_e_q_after": float(eq[w].max()) if w.any() else None,
        "max_abs_edot_q_after": float(eqd[w].max()) if w.any() else None,
        "settling_time_e_q": ts,
        "steady_band_e_q": float(eq[wq].max()) if wq.any() else None,
        # (a table, not a scalar: a sweep's columns are the scalar figures)
        "steady_band_e_q_window": {"start": float(start), "rule": rule, **window_size(wq, t)},
        "e_q_final": float(eq[-1]),
    }
    if distances:
        dist = np.sqrt(np.sum(np.square(result.e_q), axis=2)).max(axis=1)  # (N,) the farthest agent's
        out.update(max_distance_e_q=float(dist.max()),
                   max_distance_e_q_after=float(dist[w].max()) if w.any() else None,
                   distance_e_q_final=float(dist[-1]))
    return out


def planar_positions(scenario) -> bool:
    """True when the agents' first two coordinates are world x and y (slide joints, all agents
    at the origin), so that distances between them are distances between the agents."""
    info = scenario.agents.info
    return (len(info.joint_types) >= 2 and info.joint_types[:2] == ("slide", "slide")
            and scenario.agents.base_positions is None)


def min_agent_distance(q: np.ndarray, max_agents: int = 200) -> np.ndarray:
    """(N,) the smallest distance between two agents' first two coordinates (the x-y position
    of point masses, planar bodies and robots), per recorded row; NaN above ``max_agents``
    (O(n^2) per row)."""
    N, n = q.shape[:2]
    if n > max_agents:
        return np.full(N, np.nan)
    from ..simulation._kernels import min_pair_distance  # one pass, no (N, n, n) temporaries

    return min_pair_distance(np.ascontiguousarray(q[:, :, :2], dtype=np.float64))


PRE_KICK_S = 1.0  # the window before a kick whose max abs(e_q) is its level_before_q (s)


def disturbance_rejection(result: Result, disturbances, threshold: float) -> dict:
    """Per kick: the peak of max abs(e_q) (where the agents are, q - q^d) until the next kick (or
    the end) and the time until it is back below ``threshold`` for good (None: never), the same
    two of the decomposed e (``peak_error``, ``recovery_time``); RMS of e_q and of e while
    persistent disturbances act.

    A run whose agents sit off target before the kick (a wrong model's offset) can never come
    back below ``threshold``: each kick also gives ``level_before_q``, max abs(e_q) over the
    :data:`PRE_KICK_S` before it (or since the previous kick), and ``recovery_time_q_to_level``,
    the time until max abs(e_q) stays below that level + ``threshold`` for good."""
    t = result.t
    err = row_max(np.abs(result.e))
    err_q = row_max(np.abs(result.e_q))
    kicks = sorted(disturbances.kicks())
    rows = []
    for k, (tk, agents) in enumerate(kicks):
        end = kicks[k + 1][0] if k + 1 < len(kicks) else np.inf
        w = (t >= tk) & (t < end)
        if not w.any():
            continue
        ts, ts_q = settling_time(t[w], err[w], threshold), settling_time(t[w], err_q[w], threshold)
        row = {"time": tk, "agents": list(agents),
               "peak_error_q": float(err_q[w].max()), "recovery_time_q": None if ts_q is None else float(ts_q - tk),
               "peak_error": float(err[w].max()), "recovery_time": None if ts is None else float(ts - tk)}
        before = (t < tk) & (t >= max(tk - PRE_KICK_S, kicks[k - 1][0] if k else -np.inf))
        if before.any():
            level = float(err_q[before].max())
            ts_l = settling_time(t[w], err_q[w], level + threshold)
            row.update(level_before_q=level, recovery_time_q_to_level=None if ts_l is None else float(ts_l - tk))
        rows.append(row)
    mask = disturbances.active_mask(t)
    return {"kicks": rows,
            "rms_e_q_while_disturbed": float(np.sqrt(np.mean(result.e_q[mask] ** 2))) if mask.any() else None,
            "rms_e_while_disturbed": float(np.sqrt(np.mean(result.e[mask] ** 2))) if mask.any() else None,
            "max_abs_F": float(np.abs(result.F).max()) if result.F is not None and len(result.F) else 0.0}


ROWS = [
    ("max |e_q| (q - q^d)", "max_abs_e_q", "{:.3g}"),
    ("max |e_q| after", "max_abs_e_q_after", "{:.3g}"),
    ("settling time e_q [s]", "settling_time_e_q", "{:.3f}"),
    ("steady band e_q", "steady_band_e_q", "{:.3g}"),
    ("max |e_q| final", "e_q_final", "{:.3g}"),
    ("max distance to q^d", "max_distance_e_q", "{:.3g}"),
    ("max distance after", "max_distance_e_q_after", "{:.3g}"),
    ("distance to q^d final", "distance_e_q_final", "{:.3g}"),
    ("max |e_L|", "max_abs_e_L", "{:.3g}"),
    ("max |e_E|", "max_abs_e_E", "{:.3g}"),
    ("settling time [s]", "settling_time", "{:.3f}"),
    ("steady-state band", "steady_state_band", "{:.3g}"),
    ("max |e_L| after", "max_abs_e_L_after", "{:.3g}"),
    ("max |e_E| after", "max_abs_e_E_after", "{:.3g}"),
    ("sync |e_i - e_j| final", "sync_error_final", "{:.3g}"),
    ("max |s|", "max_abs_s", "{:.3g}"),
    ("max |s| after", "max_abs_s_after", "{:.3g}"),
    ("RMS e", "rms_e", "{:.3g}"),
    ("hand-point |r~| final", "hand_error_final", "{:.3g}"),
    ("hand formation final", "hand_formation_error_final", "{:.3g}"),
    ("master error final", "master_error_final", "{:.3g}"),
    ("sync error final", "sync_error_final", "{:.3g}"),
    ("sync error max", "sync_error_max", "{:.3g}"),
    ("master error disturbed", "master_error_disturbed", "{:.3g}"),
    ("sync error disturbed", "sync_error_disturbed", "{:.3g}"),
    ("targets reached [s]", "all_targets_time", "{:.2f}"),
    ("coverage final", "coverage_final", "{:.1%}"),
    ("min threat distance", "min_threat_distance", "{:.3g}"),
    ("target detected [s]", "detection_time", "{:.2f}"),
    ("fleet time [UAV s]", "fleet_time", "{:.1f}"),
    ("planned sweep time [s]", "sweep_time", "{:.2f}"),
    ("min flown turn radius", "min_turn_radius_flown", "{:.3g}"),
    ("slot error final", "slot_error_final", "{:.3g}"),
    ("slot error max", "slot_error_max", "{:.3g}"),
    ("FRP speed final [m/s]", "frp_speed_final", "{:.4g}"),
    ("FRP path error final", "frp_path_error_final", "{:.3g}"),
    ("FRP lag behind clock", "frp_lag_final", "{:.3g}"),
    ("estimate RMS q", "estimation_rms_q", "{:.3g}"),
    ("estimate RMS qvel", "estimation_rms_qvel", "{:.3g}"),
    ("estimate RMS qvel after", "estimation_rms_qvel_after", "{:.3g}"),
    ("min agent distance", "min_agent_distance", "{:.3g}"),
    ("effort int |T|^2 dt", "control_effort", "{:.4g}"),
    ("TV(T) per s", "total_variation_T_per_s", "{:.4g}"),
    ("saturated (any agent)", "saturated_fraction_any", "{:.1%}"),
    ("simulation wall [s]", "wall_time_s", "{:.2f}"),  # the step loop only (not compile, build, outputs)
    ("real-time factor", "real_time_factor", "{:.1f}"),
]

#: The rows measured against [average]/[formation] (and the law's s): meaningless for a law that
#: follows no such trajectory (a controller module's ``REFERENCE = False``).
REFERENCE_KEYS = {"max_abs_e_L", "max_abs_e_E", "max_abs_e_L_after", "max_abs_e_E_after", "max_abs_s",
                  "max_abs_s_after"}
#: The rows of the law's error: its own one (``own_error``) when it has one, else e against the reference.
SETTLING_KEYS = {"settling_time", "steady_state_band", "rms_e"}

_WINDOW_RULES = {
    "metrics.after": "[metrics] after",
    "settling_time": "the settling time",
    "last_20_percent": "never settles: the last 20 % of the run",
    "common_settling_time": "the latest settling time of the compared runs",
}
_BAND_E_Q_RULES = {
    "metrics.after": "[metrics] after",
    "settling_time_e_q": "e_q's own settling time",
    "last_20_percent": "e_q never settles: the last 20 % of the run",
}


def window_text(metrics: dict, *, e_q: bool = True) -> list[str]:
    """What the settling time and the steady-state rows are measured against, in words (with
    ``e_q``, also the window of the e_q band where the run has one)."""
    thr = metrics.get("settling_threshold")
    start = metrics.get("steady_window_start")
    rule = _WINDOW_RULES.get(metrics.get("steady_window_rule"), "")
    out = [f"  settling: the first time after which max |e| stays below {thr:g} ([metrics] threshold)"]
    if start is not None:
        out.append(f"  steady window: t >= {start:.4g} s ({rule}); steady-state band = max |e| in it, "
                   "'after' rows too")
    band = band_e_q_text(metrics) if e_q else None
    if band:
        out.append(band)
    return out


def band_e_q_text(metrics: dict) -> str | None:
    """The window of the 'steady band e_q' row, in words (None: the run has no e_q)."""
    w = metrics.get("steady_band_e_q_window")
    if not w:
        return None
    return (f"  steady band e_q = max |e_q| for t >= {w['start']:.4g} s ({_BAND_E_Q_RULES[w['rule']]}); "
            "settling time e_q at the same threshold")


def short_band_e_q_text(metrics: dict, *, runs: str = "") -> str | None:
    """One line warning that the window of the 'steady band e_q' row holds very few rows
    (:func:`window_size`), when that window is e_q's own (its settling time): with ``[metrics]
    after`` it is the steady window, which :func:`short_window_text` already names. None when it
    is not short. ``runs``: whose (compare: the variants' names)."""
    w = metrics.get("steady_band_e_q_window")
    if not w or not w.get("short") or w["rule"] == "metrics.after":
        return None
    held = "no row" if not w["rows"] else "1 row" if w["rows"] == 1 else f"{w['rows']} rows"
    return (f"warning: the e_q band's window t >= {w['start']:.4g} s ({_BAND_E_Q_RULES[w['rule']]}) holds {held} "
            f"of {w['of']}{' in ' + runs if runs else ''}: the steady band e_q is of "
            f"{'that one sample' if w['rows'] == 1 else 'those rows only'}; {_short_window_fix(w, '[metrics] after')}")


def _extra_rows(metrics: dict) -> list[str]:
    """Rows only some scenarios have: kicks, persistent disturbances, contacts, saturation per agent."""
    out = []
    dist = metrics.get("disturbance")
    if dist:
        for k in dist["kicks"]:
            rec, peak = k.get("recovery_time_q", k["recovery_time"]), k.get("peak_error_q", k["peak_error"])
            back_below = "never back below the threshold" if rec is None else \
                f"back below the threshold {rec:.3g} s later"
            line = f"  {'kick at ' + format(k['time'], 'g') + ' s':<24} peak |e_q| {peak:.3g}, {back_below}"
            level = k.get("level_before_q")
            if level is not None and rec is None:  # (off target before the kick already: back to that level?)
                back = k["recovery_time_q_to_level"]
                line += (f"; to its pre-kick level {level:.3g} (+ threshold) "
                         f"{'never' if back is None else format(back, '.3g') + ' s later'}")
            out.append(f"{line} (agent{'s' if len(k['agents']) != 1 else ''} {', '.join(map(str, k['agents']))})")
        if dist.get("rms_e_q_while_disturbed") is not None:
            out.append(f"  {'RMS e_q while disturbed':<24} {dist['rms_e_q_while_disturbed']:.3g}")
        elif dist.get("rms_e_while_disturbed") is not None:
            out.append(f"  {'RMS e while disturbed':<24} {dist['rms_e_while_disturbed']:.3g}")
    if metrics.get("agent_overlap"):
        from .overlap import overlap_line

        out.append(overlap_line(metrics["agent_overlap"]))
    col = metrics.get("collisions")
    if col is not None:
        out.append(f"  {'contact steps':<24} {col['steps']} ({len(col['pairs'])} agent pair{'s' if len(col['pairs']) != 1 else ''} touched)")
    for w in metrics.get("mujoco_warnings", ()):  # e.g. contacts dropped: the physics is not the model's
        hint = ": raise sim.memory" if "arena" in w.lower() else ""
        out.append(f"  {'MuJoCo warned':<24} {w}{hint}")
    exits = metrics.get("desired_outside_joint_range")
    if exits:
        w = exits["worst"]
        out.append(f"  {'q^d outside a range':<24} {', '.join(exits['joints'])} (agents "
                   f"{', '.join(map(str, exits['agents']))}) from t = {exits['first_time']:.3g} s, "
                   f"{exits['fraction']:.0%} of the rows, up to {w['beyond']:.3g} {w['unit']} beyond ({w['joint']}, agent"
                   f"{w['agent']}): the joint limit is a force no law models")
    applied = applied_forces_line(metrics)
    if applied:
        out.append(applied)
    sat = metrics.get("saturated_fraction")
    if sat and max(sat) > 0:
        worst = int(np.argmax(sat))
        out.append(f"  {'saturated, worst agent':<24} agent{worst}: {sat[worst]:.1%} of the steps")
    return out


def table(metrics: dict, title: str, *, joint_types=None) -> str:
    """A compact console table: its units (for the agents' ``joint_types``, AgentInfo's; None:
    every unit named), what the thresholds are, then the rows the run has."""
    from .. import units  # (here: this function is the only user in the module)

    lines = [title, units.units_line(joint_types, tv="TV(T) per s")]
    if "max_distance_e_q" in metrics:
        lines.append("  (|e_q|: the largest coordinate of q - q^d; distance: the farthest agent's |q_i - q_i^d|)")
    if "hand_error_final" in metrics:  # lawton: its own coordinates are the hand points
        lines.append("  (this law controls hand points, not q_L and q_E: read the hand-point rows)")
    follows = metrics.get("tracks_reference", True)  # False: a task law (REFERENCE = False)
    err = metrics.get("error") or ""
    tracks = follows and (not err or err.startswith(("e = ", "q_i - q_i^d")))  # the law tracks q^d = S_W^-1 q_a^d
    own = bool(err) and not err.startswith(("e = ", "q_i - q_i^d"))  # the law's own error (its plan, hand points)
    hidden = set() if follows else (REFERENCE_KEYS if own else REFERENCE_KEYS | SETTLING_KEYS)
    if "settling_threshold" in metrics and "settling_time" not in hidden:
        lines += window_text(metrics, e_q=tracks)
        for short in (short_window_text(metrics), short_band_e_q_text(metrics) if tracks else None):
            if short:
                lines.append(f"  {short}")
    # (above the first row it explains, not above the e_q rows, which are q - q^d whatever the law)
    err_line = f"  (settling time, steady band and RMS e of the law's own error: {err})" \
        if err and "settling_time" not in hidden else None
    if not follows:
        lines.append("  (this law follows no [average]/[formation] trajectory: the errors against them are left "
                     "out; " + ("its own error and figures follow)" if own else "its own figures follow)"))
    elif not tracks:
        lines.append("  (this law does not track [average]/[formation]: e_q rows against them left out)")
    if "slot_error_final" in metrics:  # formation reference point: slots relative to the FRP
        lines.append("  (this law controls slots relative to a moving FRP, not q_L and q_E: read the slot/FRP rows)")
    for label, key, fmt in ROWS:
        if key not in metrics or (not tracks and "e_q" in key) or key in hidden:
            continue
        v = metrics[key]
        if err_line and key in REFERENCE_KEYS | SETTLING_KEYS:
            lines.append(err_line)
            err_line = None
        if key == "all_targets_time" and len(metrics.get("target_times") or ()) > 1:  # each target's time
            lines.append(f"  {label:<24} " + ", ".join("never" if x is None else fmt.format(x)
                                                      for x in metrics["target_times"]))
            continue
        lines.append(f"  {label:<24} {'never' if v is None else fmt.format(v)}")
    lines += _extra_rows(metrics)
    if "control_path" in metrics:
        why = metrics.get("control_path_reason")
        lines.append(f"  {'control path':<24} {metrics['control_path']}" + (f" ({why})" if why else ""))
    if metrics.get("diverged"):
        lines.append(f"  DIVERGED in the step ending at t = {metrics['diverged_time']:.4g} s (the rows end before it): "
                     f"{metrics['diverged_reason']}")
    return "\n".join(lines)


def _check_result(result) -> None:
    """``result`` is a :class:`Result` (``metrics_of(scenario, scenario)`` was AttributeError
    "'Scenario' object has no attribute 't'")."""
    if not isinstance(result, Result):
        raise TypeError(f"result: expected a Result (formation_mj.run(scenario)), got {type(result).__name__}")


def metrics_of(result: Result, scenario, *, plant=None) -> dict:
    """The metrics ``formation-mj run`` writes into ``NAME.json`` (its "metrics"), for a run of
    ``scenario``: :func:`compute` with the scenario's ``[metrics]`` threshold and window, its
    duration, and the actuators' ctrl ranges of ``plant`` (built from the scenario when None:
    the saturation fractions need them). Public: ``formation_mj.metrics_of``."""
    from ..simulation.runner import _check_plant, _check_scenario, build_plant

    _check_result(result)
    _check_scenario(scenario)
    _check_plant(plant)
    if plant is None:
        plant = build_plant(scenario)
    out = compute(result, threshold=scenario.metrics.threshold, after=scenario.metrics.after,
                  duration=scenario.duration, scenario=scenario, ctrl_range=plant.ctrl_range())
    if "min_agent_distance" in out and not scenario.sim.contacts:  # (with contacts on: "collisions")
        from .overlap import agent_overlap

        hit = agent_overlap(plant, result, min_agent_distance(result.q))
        if hit is not None:
            out["agent_overlap"] = hit
    return out
