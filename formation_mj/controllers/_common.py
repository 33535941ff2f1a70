"""Helpers shared by the per-agent (joint-space) baseline laws of chapters 2 and 4.

* :func:`per_agent_gain`: a gain given as a number, a per-DOF list or a ``count`` x m table
  (one row per *agent*, unlike the decomposed-coordinate gains of computed torque);
* :func:`desired_per_agent`: the joint-space desired trajectory of each agent,
  q^d = S^-1 q_a^d (and its derivatives with S frozen at the current state);
* :func:`feedback_linearize`: T_i = M^_i u_i + h^_i - F^_i, which makes every agent the double
  integrator qdd_i = u_i under the estimate model;
* :func:`check_oscillator`: the discrete-time stability check of a damped oscillator
  x'' + c x' + k x = 0 as the scenario's integrator (or sampler) sees it;
* :func:`planar_area`: the (x0, y0, x1, y1) area of a law for planar point masses (UAVs).
"""

from __future__ import annotations

import numpy as np

from .base import GroupModel


def per_agent_gain(check, table, name, n, m, *, default=None, required=False, allow_zero=False,
                   unit_rule="must be positive") -> np.ndarray | None:
    """A gain (n, m): a number, a list of m (one per DOF) or ``count`` x m (one row per agent)."""
    if name not in table:
        if required:
            check.fail(name, "missing")
        if default is None:
            return None
        return np.full((n, m), float(default))
    v = table[name]
    from ..values import numeric_array as _numeric_array

    arr = _numeric_array(v)
    if arr is None or not (arr.ndim == 0 or arr.shape == (m,) or arr.shape == (n, m)):
        problem = f"expected a number, a list of {m} (one per DOF) or {n} x {m} (one row per agent), got {_short(v)}"
        if arr is None:
            check.fail(name, problem)
        return check.misfit(name, problem, np.ones((n, m)))  # (numbers, sized for other agents: collected)
    if not np.all(np.isfinite(arr)):
        check.fail(name, "all values must be finite")
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        rule = "must not be negative" if allow_zero else unit_rule
        check.fail(name, f"{float(np.atleast_1d(arr)[np.atleast_1d(bad)][0]):g} {rule}")
    return np.broadcast_to(arr, (n, m)).astype(float).copy()


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def desired_per_agent(model: GroupModel, ref: np.ndarray):
    """(q^d, qdot^d, qdd^d), each (n, m): S^-1 applied to the decomposed reference rows.

    With constant inertia S is constant and these are exact; with a configuration-dependent M
    the map is frozen at the current state (exact whenever q_E^d = 0: then q_i^d = q_L^d)."""
    S_inv = model.decomposition.S_inv
    return S_inv(ref[0]), S_inv(ref[1]), S_inv(ref[2])


def feedback_linearize(model: GroupModel, u: np.ndarray) -> np.ndarray:
    """Joint forces T_i = M^_i u_i + h^_i - F^_i (n, m) that give qdd_i = u_i under the estimate."""
    T = np.einsum("iab,ib->ia", model.decomposition.M, u) + model.h
    if model.F_hat is not None:
        T -= model.F_hat
    return T


def oscillator_amplification(k: float, c: float, h: float, integrator: str, control: str,
                             period: float) -> float:
    """The spectral radius of one step of x'' + c x' + k x = 0 under the scenario's stepping
    (the same model as the computed-torque check in :mod:`formation_mj.model.scenario`)."""
    if control == "sampled":
        T = period
        Phi = np.array([[1 - T * T * k / 2, T - T * T * c / 2], [-T * k, 1 - T * c]])
        return float(max(abs(np.linalg.eigvals(Phi))))
    lam = np.roots([1.0, c, k]) * h
    if integrator == "RK4":
        R = 1 + lam + lam ** 2 / 2 + lam ** 3 / 6 + lam ** 4 / 24
    elif integrator == "Euler":
        R = 1 + lam
    else:
        R = 1 / (1 - lam)
    return float(max(abs(R)))


def check_oscillator(check, key, ctx, k: float, c: float, what: str) -> None:
    """Fails on ``key`` when x'' + c x' + k x = 0 is unstable as stepped by the scenario."""
    extra = ctx.extra if ctx is not None else {}
    integrator = extra.get("integrator", "RK4")
    control = extra.get("control", "continuous")
    period = extra.get("control_period", ctx.timestep if ctx is not None else 0.01)
    h = ctx.timestep if ctx is not None else 0.01
    rho = oscillator_amplification(k, c, h, integrator, control, period)
    if rho >= 1:
        how = f"sampled every {period:g} s" if control == "sampled" else f"with {integrator} at sim.timestep {h:g}"
        check.fail(key, f"{what} (stiffness {k:.4g} 1/s^2, damping {c:.4g} 1/s) is unstable {how} "
                        f"(amplification {rho:.3g} >= 1); lower the gains or the timestep")


def planar_area(check, table, m: int, ctx, law: str) -> np.ndarray:
    """A law for planar point masses (joints x, y): its ``area`` key, x0, y0, x1, y1 with
    x1 > x0 and y1 > y0 (the agent is checked first: ``kind`` names the problem)."""
    names = tuple(ctx.joint_names) if ctx is not None else ()
    if m != 2 or (names and names != ("x", "y")):
        check.fail("kind", f"{law} flies planar point masses with joints x, y (assets/point_mass.xml); "
                           f"this agent has {m} DOFs {list(names)}")
    area = check.array(table, "area", (4,), required=True, what="x0, y0, x1, y1 of the search area")
    if not (area[2] > area[0] and area[3] > area[1]):
        check.fail("area", "needs x1 > x0 and y1 > y0")
    return area
