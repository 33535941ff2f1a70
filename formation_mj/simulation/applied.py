"""``Result.T_applied``: the joint forces MuJoCo's actuators applied at each recorded row, what
``d.qfrc_actuator`` holds for that row's state and ctrl, derived on first access.

The recorded ``T`` (and ``u``, ``ua``) are the law's commands; an actuator with a ctrlrange, a
forcerange or a joint with an actuatorfrcrange applies less. Where every actuator on the agents'
DOFs is the simple kind (see :func:`simple_gap`), the forces are computed in numpy with MuJoCo's
own operations (:func:`formation_mj.maths.actuation.applied_forces`, bit for bit); otherwise each
row is replayed through MuJoCo's public forward stages (:func:`replay`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..maths.actuation import applied_forces
from ..mujoco_warnings import captured

_SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))
_JOINT_TRN = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
_NONE_DYN, _FIXED, _NO_BIAS = int(mujoco.mjtDyn.mjDYN_NONE), int(mujoco.mjtGain.mjGAIN_FIXED), int(
    mujoco.mjtBias.mjBIAS_NONE)


def _agent_actuator_gap(model: mujoco.MjModel, adr: np.ndarray, dof_jnt: np.ndarray) -> str | None:
    """Why the agents' actuators ``adr`` (n, a) are not all simple (None: they are)."""
    checks = (
        (model.actuator_trntype[adr], _JOINT_TRN, "a transmission other than a joint"),
        (model.actuator_dyntype[adr], (_NONE_DYN,), "activation dynamics"),
        (model.actuator_gaintype[adr], (_FIXED,), "a non-fixed gain"),
        (model.actuator_biastype[adr], (_NO_BIAS,), "a bias"),
    )
    for values, allowed, what in checks:
        if not np.isin(values, allowed).all():
            return f"an agent actuator has {what}"
    if not np.isin(model.jnt_type[model.actuator_trnid[adr, 0]], _SCALAR_JOINTS).all():
        return "an agent actuator drives a joint that is not a slide or hinge"
    if (model.actuator_plugin[adr] >= 0).any() or (model.actuator_delay[adr] != 0).any():
        return "an agent actuator is a plugin or has a delay"
    if (model.actuator_ctrlnum[adr] != 1).any() or (model.actuator_outnum[adr] != 1).any():
        return "an agent actuator has several inputs or outputs"
    if model.jnt_actgravcomp[dof_jnt].any():
        return "a joint has actuator gravity compensation"
    return None


def simple_gap(model: mujoco.MjModel, layout) -> str | None:
    """None when :func:`formation_mj.maths.actuation.applied_forces` gives MuJoCo's
    ``qfrc_actuator`` of the agents' DOFs bit for bit: every agent actuator has a fixed gain, no
    bias, no dynamics, no delay or plugin, one input and one output and drives a slide or hinge
    joint; every other actuator has zero gain and no bias (the builder's bookkeeping integrators:
    no force); no agent joint has actuator gravity compensation; actuation, actuator groups and
    sleep are not switched off or on. Else the reason, one line (then :func:`replay`)."""
    disabled = int(model.opt.disableflags)
    if disabled & int(mujoco.mjtDisableBit.mjDSBL_ACTUATION):
        return "actuation is disabled"
    if int(model.opt.disableactuator) or int(model.opt.enableflags) & int(mujoco.mjtEnableBit.mjENBL_SLEEP):
        return "actuator groups are disabled or sleep is enabled"
    adr = np.asarray(layout.act_adr)
    gap = _agent_actuator_gap(model, adr, model.dof_jntid[np.asarray(layout.dof_adr)])
    if gap is not None:
        return gap
    others = np.setdiff1d(np.arange(model.nu), adr.ravel())
    if len(others) and not ((model.actuator_gaintype[others] == _FIXED).all()
                            and (model.actuator_gainprm[others, 0] == 0).all()
                            and (model.actuator_biastype[others] == _NO_BIAS).all()
                            and (model.actuator_plugin[others] < 0).all()):
        return "an actuator outside the agents applies a force"
    return None


def _ranges(limited: np.ndarray, rng: np.ndarray) -> np.ndarray:
    """(..., 2) ``rng`` where ``limited``, (-inf, inf) elsewhere."""
    out = np.array(rng, dtype=np.float64)
    out[~np.asarray(limited, dtype=bool)] = (-np.inf, np.inf)
    return out


def tables(model: mujoco.MjModel, layout) -> dict:
    """The model arrays :func:`formation_mj.maths.actuation.applied_forces` takes (all but
    ``u``), per agent: act_dof, gain, gear (n, a), ctrl_range, force_range (n, a, 2), joint_range
    (n, m, 2), m."""
    adr = np.asarray(layout.act_adr)
    clamp = not (int(model.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL))
    ctrl_limited = model.actuator_ctrllimited[adr].astype(bool) & clamp
    jnt = model.dof_jntid[np.asarray(layout.dof_adr)]
    return dict(act_dof=np.asarray(layout.act_dof), gain=model.actuator_gainprm[adr, 0].copy(),
                gear=model.actuator_gear[adr, 0].copy(),
                ctrl_range=_ranges(ctrl_limited, model.actuator_ctrlrange[adr]),
                force_range=_ranges(model.actuator_forcelimited[adr], model.actuator_forcerange[adr]),
                joint_range=_ranges(model.jnt_actfrclimited[jnt], model.jnt_actfrcrange[jnt]), m=int(layout.m))


def may_differ(model: mujoco.MjModel, layout) -> bool:
    """False when the agents' actuators cannot make ``T_applied`` differ from the commanded T
    beyond round-off: simple actuators (:func:`simple_gap`) with no ctrl, force or joint
    actuator-force limit on any agent. (A bad ctrl, NaN or beyond 1e10, which MuJoCo zeroes,
    still can: it stops the run, as diverged, in that step.)"""
    if simple_gap(model, layout) is not None:
        return True
    t = tables(model, layout)
    return bool(any(np.isfinite(t[k]).any() for k in ("ctrl_range", "force_range", "joint_range")))


def replay(model: mujoco.MjModel, layout, *, t: np.ndarray, q: np.ndarray, qvel: np.ndarray,
           u: np.ndarray) -> np.ndarray:
    """(N, n, m) ``qfrc_actuator`` of the agents' DOFs for each row: time t (N,), state q, qvel
    (N, n, m) and agent ctrl u (N, n, a) set in a fresh MjData (the other ctrl and every
    activation 0: agents' actuators have no dynamics, see :mod:`formation_mj.model.agents`, and
    the builder's integrators have zero gain), then MuJoCo's public ``mj_fwdPosition``,
    ``mj_fwdVelocity`` and ``mj_fwdActuation``."""
    d = mujoco.MjData(model)
    qpos_adr, dof_adr, act_adr = (np.asarray(a).ravel() for a in (layout.qpos_adr, layout.dof_adr, layout.act_adr))
    N = len(t)
    out = np.empty((N,) + np.shape(q)[1:])
    with captured():  # (a bad ctrl row warns: kept from MUJOCO_LOG.TXT; the run reported it already)
        for k in range(N):
            _replay_row(model, d, t[k], q[k], qvel[k], u[k], qpos_adr, dof_adr, act_adr, out[k])
    return out


def _replay_row(model, d, t, q, qvel, u, qpos_adr, dof_adr, act_adr, out) -> None:
    """One row of :func:`replay` into ``out`` (n, m)."""
    d.time = t
    d.qpos[qpos_adr] = q.ravel()
    d.qvel[dof_adr] = qvel.ravel()
    d.ctrl[:] = 0.0
    d.ctrl[act_adr] = u.ravel()
    d.act[:] = 0.0
    mujoco.mj_fwdPosition(model, d)
    mujoco.mj_fwdVelocity(model, d)
    mujoco.mj_fwdActuation(model, d)
    out[:] = d.qfrc_actuator[dof_adr].reshape(out.shape)


class Applied:
    """The derivation of ``T_applied`` from a Result's ``u``, ``q``, ``qvel`` and ``t`` (the run's
    :class:`formation_mj.simulation.recorder.Physical` holds it): numpy where :func:`simple_gap`
    allows it, else a replay; ``how`` says which ("numpy", or "replay: REASON")."""

    NAMES = {"T_applied"}

    def __init__(self, *, model: mujoco.MjModel, layout):
        self.layout = layout
        gap = simple_gap(model, layout)
        self.tables = tables(model, layout) if gap is None else None
        self.model = model if gap is not None else None  # (kept only for a replay)
        self.how = "numpy" if gap is None else f"replay: {gap}"
        self.names = self.NAMES

    def __call__(self, r, name: str) -> np.ndarray:
        if name not in self.NAMES:
            raise KeyError(name)
        if self.tables is not None:
            return applied_forces(r.u, **self.tables)
        return replay(self.model, self.layout, t=r.t, q=r.q, qvel=r.qvel, u=r.u)
