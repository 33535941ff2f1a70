"""The joint forces MuJoCo's actuators apply for a ctrl: plain numpy, no MuJoCo.

A law writes a ctrl; MuJoCo turns it into the joint force ``qfrc_actuator``. For the simple
actuators an agent has (fixed gain, no bias, no activation dynamics, a joint transmission on a
slide or hinge joint) ``mj_fwdActuation`` does, per actuator and in this order (MuJoCo's
``engine_forward.c``):

1. ctrl = clip(ctrl, ctrlrange) where ``ctrllimited`` (and clamping is not disabled);
2. if any clamped ctrl of the model is bad (NaN, or |ctrl| > mjMAXVAL = 1e10: ``mju_isBad``),
   every ctrl is set to 0 (MuJoCo's BADCTRL warning);
3. force = gain * ctrl, then force += bias (0.0 for no bias);
4. force = clip(force, forcerange) where ``forcelimited``;
5. qfrc_actuator = moment' * force (``mju_mulMatTVecSparse``: zeroed, then += gear * force, a
   zero force skipped; the moment of a joint transmission on a slide or hinge joint is gear);
6. qfrc_actuator = clip(qfrc_actuator, the joint's actuatorfrcrange) where ``actfrclimited``.

``clip`` is ``mju_clip``: x < lo -> lo, x > hi -> hi, else x (NaN stays NaN). An unlimited range
is passed as (-inf, inf), which clips nothing, bit for bit. The zero-gain bookkeeping
actuators of the composed model (q_L and the law's states) give force 0 * act + 0.0 = 0 for a
finite activation, which step 5 skips, so they change no joint force.

:func:`applied_forces` does those steps on whole (N, n, a) arrays of recorded ctrl, with the
same floating-point operations, so its result is MuJoCo's bit for bit.
"""

from __future__ import annotations

import numpy as np

#: MuJoCo's mjMAXVAL: a ctrl beyond +-this (or NaN) is "bad" and zeroes every ctrl (mju_isBad).
MJ_MAXVAL = 1e10


def mj_clip(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``mju_clip`` elementwise: lo where x < lo, hi where x > hi, else x (NaN stays NaN, a
    signed zero keeps its sign); lo and hi broadcast against x."""
    return np.where(x < lo, lo, np.where(x > hi, hi, x))


def _check_shapes(u, act_dof, gain, gear, ctrl_range, force_range, joint_range, m) -> None:
    if u.ndim != 3:
        raise ValueError(f"u must be (N, n, a), got shape {u.shape}")
    n, a = u.shape[1:]
    for name, arr, shape in (("act_dof", act_dof, (n, a)), ("gain", gain, (n, a)), ("gear", gear, (n, a)),
                             ("ctrl_range", ctrl_range, (n, a, 2)), ("force_range", force_range, (n, a, 2)),
                             ("joint_range", joint_range, (n, m, 2))):
        if np.shape(arr) != shape:
            raise ValueError(f"{name} must be {shape} for u of shape {u.shape}, got {np.shape(arr)}")


def applied_forces(u: np.ndarray, *, act_dof: np.ndarray, gain: np.ndarray, gear: np.ndarray,
                   ctrl_range: np.ndarray, force_range: np.ndarray, joint_range: np.ndarray, m: int) -> np.ndarray:
    """The joint forces MuJoCo applies for the ctrl ``u`` of simple actuators (see the module).

    Args:
        u: (N, n, a) ctrl, per agent in its actuator order.
        act_dof: (n, a) the agent's DOF (0..m-1) each actuator drives, one actuator per DOF.
        gain, gear: (n, a) ``actuator_gainprm[:, 0]`` and ``actuator_gear[:, 0]``.
        ctrl_range, force_range: (n, a, 2) ``actuator_ctrlrange`` / ``actuator_forcerange``,
            (-inf, inf) where not limited (or where ctrl clamping is disabled).
        joint_range: (n, m, 2) the joints' ``jnt_actfrcrange``, (-inf, inf) where not limited.
        m: DOFs per agent.

    Returns:
        (N, n, m) ``qfrc_actuator`` per agent and DOF; 0.0 on a DOF no actuator drives.
    """
    u = np.asarray(u, dtype=np.float64)
    _check_shapes(u, act_dof, gain, gear, ctrl_range, force_range, joint_range, m)
    N, n, a = u.shape
    ctrl = mj_clip(u, ctrl_range[..., 0], ctrl_range[..., 1])
    with np.errstate(invalid="ignore"):  # (NaN compares False: it is bad, as in mju_isBad)
        bad = ~(np.abs(ctrl) <= MJ_MAXVAL)
    bad_rows = bad.reshape(N, -1).any(axis=1)
    if bad_rows.any():  # MuJoCo zeroes every ctrl of such a step
        ctrl[bad_rows] = 0.0
    with np.errstate(over="ignore", invalid="ignore"):  # (inf and NaN as MuJoCo has them)
        force = gain * ctrl
        force += 0.0  # the bias term of an actuator without bias
        force = mj_clip(force, force_range[..., 0], force_range[..., 1])
        frc = 0.0 + gear * force  # qfrc_actuator zeroed, then += moment * force (a zero force adds +0.0 too)
    out = np.zeros((N, n, m))
    rows = np.arange(n)[:, None]
    out[:, rows, act_dof] = frc
    return mj_clip(out, joint_range[..., 0], joint_range[..., 1])


#: Relative round-off of an unsaturated actuator: the law's ctrl = T / (gain * gear) and MuJoCo's
#: gear * (gain * ctrl) are three roundings away from T (about 3 ulps, 7e-16); a difference
#: above this fraction of |T| is the actuator's doing, not round-off.
ROUNDOFF = 1e-12


def differs(T: np.ndarray, T_applied: np.ndarray, *, rtol: float = ROUNDOFF) -> np.ndarray:
    """(N, n, m) True where |T_applied - T| > rtol |T| (a NaN difference, a diverged row, too):
    a limit acted there, not round-off."""
    T, Ta = np.asarray(T, dtype=np.float64), np.asarray(T_applied, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        return ~(np.abs(Ta - T) <= rtol * np.abs(T))


def differing(T: np.ndarray, T_applied: np.ndarray, *, rtol: float = ROUNDOFF) -> dict:
    """How the applied joint forces differ from the commanded ones, both (N, n, m): ``rows``
    and ``fraction`` of the rows where some |T_applied - T| > rtol |T| (a NaN difference, a
    diverged row, counts), ``max_abs`` the largest finite |T_applied - T| over the run."""
    T, Ta = np.asarray(T, dtype=np.float64), np.asarray(T_applied, dtype=np.float64)
    N = len(T)
    if N == 0:
        return {"rows": 0, "fraction": 0.0, "max_abs": 0.0}
    rows = differs(T, Ta, rtol=rtol).reshape(N, -1).any(axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        diff = np.abs(Ta - T)
        finite = np.where(np.isfinite(diff), diff, 0.0)
    return {"rows": int(rows.sum()), "fraction": float(rows.mean()), "max_abs": float(finite.max(initial=0.0))}


def joint_force_limits(*, act_dof: np.ndarray, gain: np.ndarray, gear: np.ndarray, ctrl_range: np.ndarray,
                       force_range: np.ndarray, joint_range: np.ndarray, m: int) -> np.ndarray:
    """The range of joint forces the actuators can apply, per agent and DOF: the image of every
    ctrl under :func:`applied_forces`'s steps 1, 3-6 (a ctrl beyond mjMAXVAL is bad and gives 0,
    not a larger force, so an unlimited ctrl range gives an unlimited force).

    Args: as :func:`applied_forces` takes them (``act_dof``, ``gain``, ``gear`` (n, a),
    ``ctrl_range``, ``force_range`` (n, a, 2), ``joint_range`` (n, m, 2), ``m``).

    Returns:
        (n, m, 2) (lowest, highest) joint force, -inf / inf where nothing limits it; (0, 0) on a
        DOF no actuator drives or whose actuator has zero gain or gear.
    """
    n, a = np.shape(act_dof)
    ends = []
    for end in (0, 1):  # each end of the ctrl range through gain, forcerange and gear
        with np.errstate(invalid="ignore"):  # (0 * inf: a zero gain applies no force)
            force = np.where(gain == 0, 0.0, gain * np.asarray(ctrl_range, dtype=np.float64)[..., end])
        force = mj_clip(force, force_range[..., 0], force_range[..., 1])
        with np.errstate(invalid="ignore"):
            ends.append(np.where(gear == 0, 0.0, gear * force))
    lo, hi = np.minimum(*ends), np.maximum(*ends)  # (a negative gain or gear swaps the ends)
    out = np.zeros((n, m, 2))
    rows = np.arange(n)[:, None]
    out[rows, act_dof, 0], out[rows, act_dof, 1] = lo, hi
    return mj_clip(out, joint_range[..., 0:1], joint_range[..., 1:2])


def uniform_limit(limits: np.ndarray) -> tuple[float, float] | None:
    """(lo, hi) when every agent and DOF of ``limits`` (n, m, 2, :func:`joint_force_limits`)
    has the same finite range, lo < hi; None otherwise (unlimited somewhere, or ranges that
    differ between agents or DOFs: one pair of lines could not say whose they are)."""
    flat = np.asarray(limits, dtype=np.float64).reshape(-1, 2)
    if not len(flat) or not np.isfinite(flat).all() or not (flat == flat[0]).all() or not flat[0, 0] < flat[0, 1]:
        return None
    return float(flat[0, 0]), float(flat[0, 1])
