"""The simulation runner: plant (MuJoCo) and controller in a loop, recorded at step boundaries.

Continuous control evaluates the law at every integrator stage with that stage's state and
time, through ``mjcb_control`` (for RK4 this reproduces the seed's ode4 simulations). The
callback is process-global: :func:`simulate` installs it for the run only and restores the
previous one on every exit path. It never calls ``mj_forward``; an estimate model is evaluated
in its own data with ``mj_fwdPosition`` + ``mj_fwdVelocity``.

Sampled control holds T (zero-order hold) between samples every ``control_period``; the
carried q_L is still integrated from the stage's qdot_L, since it is a coordinate, not an
input.

Recording. The first control callback of each ``mj_step`` runs at the step boundary (t_k, x_k)
(MuJoCo's step starts with a full forward pass), so that is where row k is recorded: state,
decomposed coordinates, reference, errors and the control applied over the step. Intermediate
RK4 stage states are not points of the solution and are never recorded. The last row (t_N)
comes from one extra forward pass after the loop.
"""

from __future__ import annotations

import dataclasses
import time as _time

import mujoco
import numpy as np

from .builder import Layout
from .controllers import GroupModel, State
from .decomposition import Decomposition, average_position
from .errors import SimulationDiverged
from .terms import ModelTerms

_BAD_WARNINGS = {
    mujoco.mjtWarning.mjWARN_BADQACC: "bad qacc (MuJoCo's instability warning)",
    mujoco.mjtWarning.mjWARN_BADQPOS: "bad qpos (MuJoCo's instability warning)",
    mujoco.mjtWarning.mjWARN_BADQVEL: "bad qvel (MuJoCo's instability warning)",
    mujoco.mjtWarning.mjWARN_BADCTRL: "non-finite or huge ctrl (MuJoCo's instability warning)",
}


@dataclasses.dataclass
class Result:
    """A run's arrays, N = steps + 1 rows, recorded at step boundaries only.

    Per-agent and decomposed arrays are (N, n, m); decomposed ones have row 0 = L and rows
    1..n-1 = E (q_E_j = q_j - q_{j+1}).

    Attributes:
        t: (N,) time (s).
        q, qvel: joint positions and velocities.
        qa, qa_des: decomposed coordinates and their reference; e = qa - qa_des; edot.
        s: sliding variable (sliding-mode runs only, else None).
        u: actuator ctrl, per agent in the agent file's actuator order.
        ua: T_a, the decomposed input; T: per-agent joint forces S^T T_a.
        V: (N,) the controller's Lyapunov function.
        diverged: None, or (time, reason) when the run stopped early (arrays are truncated to
            the last valid step).
        interrupted: None, or the time at which Ctrl-C stopped the run (``simulate`` with
            ``catch_interrupt=True``; arrays are truncated to the completed steps).
        wall_time: seconds spent in the stepping loop.
    """

    t: np.ndarray
    q: np.ndarray
    qvel: np.ndarray
    qa: np.ndarray
    qa_des: np.ndarray
    e: np.ndarray
    edot: np.ndarray
    s: np.ndarray | None
    u: np.ndarray
    ua: np.ndarray
    T: np.ndarray
    V: np.ndarray
    diverged: tuple | None = None
    interrupted: float | None = None
    wall_time: float = 0.0

    ARRAYS = ("t", "q", "qvel", "qa", "qa_des", "e", "edot", "s", "u", "ua", "T", "V")

    def arrays(self) -> dict:
        """The arrays by name (``s`` only when present)."""
        return {k: getattr(self, k) for k in self.ARRAYS if getattr(self, k) is not None}

    def truncate(self, rows: int) -> None:
        for k in self.ARRAYS:
            v = getattr(self, k)
            if v is not None:
                setattr(self, k, v[:rows])


class _Recorder:
    def __init__(self, N: int, n: int, m: int, sliding: bool):
        shape = (N, n, m)
        self.t = np.zeros(N)
        self.V = np.zeros(N)
        names = ("q", "qvel", "qa", "qa_des", "e", "edot", "u", "ua", "T")
        for k in names:
            setattr(self, k, np.zeros(shape))
        self.s = np.zeros(shape) if sliding else None

    def result(self, rows: int) -> Result:
        r = Result(**{k: getattr(self, k) for k in Result.ARRAYS})
        r.truncate(rows)
        return r


def simulate(model: mujoco.MjModel, layout: Layout, *, controller, params, reference,
             estimate: ModelTerms | None, q0: np.ndarray, v0: np.ndarray, duration: float,
             control: str = "continuous", control_period: float | None = None,
             progress=None, catch_interrupt: bool = False) -> Result:
    """Runs one closed-loop simulation.

    Args:
        model, layout: the composed plant model and its layout.
        controller: a controller module (see :mod:`formation_mj.controllers`).
        params: its parameters.
        reference: a callable t -> (3, n, m) q_a^d samples.
        estimate: the controller's model terms, or ``None`` for the exact model (then the
            plant data's own terms at each stage are used for constant-inertia agents, and a
            separate evaluation of the plant model otherwise).
        q0, v0: (n, m) initial joint positions and velocities.
        duration: seconds; the run has round(duration / timestep) steps.
        control: 'continuous' or 'sampled'.
        control_period: seconds, a whole multiple of the timestep (sampled only).
        progress: optional callable(step, nsteps) called every few hundred steps.
        catch_interrupt: on KeyboardInterrupt return the completed steps (with
            ``Result.interrupted`` set) instead of raising.

    Returns:
        A :class:`Result`.
    """
    n, m = layout.n, layout.m
    dt = model.opt.timestep
    nsteps = int(round(duration / dt))
    hold = 1
    if control == "sampled":
        hold = int(round(control_period / dt))
    elif control != "continuous":
        raise ValueError(f"unknown control mode {control!r}")

    d = mujoco.MjData(model)
    d.qpos[layout.qpos_adr.ravel()] = np.asarray(q0, dtype=float).ravel()
    d.qvel[layout.dof_adr.ravel()] = np.asarray(v0, dtype=float).ravel()

    direct = estimate is None and layout.constant_inertia
    if estimate is None and not layout.constant_inertia:
        estimate = ModelTerms(model, layout)
    plant_terms = ModelTerms(model, layout) if direct else None

    # q_L(0) from (3.3) with the controller's inertia blocks at the initial state.
    mujoco.mj_fwdPosition(model, d)
    mujoco.mj_fwdVelocity(model, d)
    terms0 = plant_terms.read_from(d) if direct else estimate.evaluate(d.qpos, d.qvel)
    d.act[layout.ql_act] = average_position(terms0.M, d.qpos.reshape(n, m))

    sliding = controller.NAME == "sliding_mode"
    rec = _Recorder(nsteps + 1, n, m, sliding)
    ref_buf = np.empty((3, n, m))
    ctrl_buf = np.empty((n, m))
    const_D = [None]
    state = {"row": -1, "step": 0, "Ta": np.zeros((n, m)), "T": np.zeros((n, m))}
    qa = np.empty((n, m))
    act_idx = layout.act_adr.ravel()
    act_dof = layout.act_dof
    agent_rows = np.arange(n)[:, None]

    constant_M = (plant_terms or estimate).layout.constant_inertia

    def decompose(terms):
        # Constant inertia blocks give a constant S: build it once.
        if const_D[0] is not None:
            return const_D[0]
        D = Decomposition(terms.M, terms.Mdot)
        if constant_M:
            const_D[0] = D
        return D

    def callback(m_, d_):
        if direct:
            terms = plant_terms.read_from(d_)
        else:
            terms = estimate.evaluate(d_.qpos, d_.qvel)
        D = decompose(terms)
        q = d_.qpos.reshape(n, m)
        qdot = d_.qvel.reshape(n, m)
        qa[0] = d_.act[layout.ql_act]
        np.subtract(q[:-1], q[1:], out=qa[1:])
        qa_dot = D.S(qdot)
        d_.ctrl[layout.ql_actuators] = qa_dot[0]
        row = state["row"]
        at_boundary = row >= 0
        if at_boundary:
            state["row"] = -1
        sample = at_boundary and (state["step"] % hold == 0)
        if hold == 1 or sample or at_boundary:
            reference(d_.time, out=ref_buf)
            x = State(q=q, qdot=qdot, qa=qa, qa_dot=qa_dot)
            out = controller.compute(d_.time, x, ref_buf, GroupModel(D, terms.h, qdot), params)
            if hold == 1 or sample:
                if out.Ta is not None:
                    state["Ta"] = out.Ta
                    state["T"] = D.S_T(out.Ta)
                else:  # a per-agent law: log its forces in decomposed coordinates too
                    state["T"] = out.T
                    state["Ta"] = D.S_inv_T(out.T)
                T = state["T"]
                ctrl_buf[:] = T[agent_rows, act_dof] / layout.ctrl_gain[agent_rows, act_dof]
                d_.ctrl[act_idx] = ctrl_buf.ravel()
            if at_boundary:
                rec.t[row] = d_.time
                rec.q[row] = q
                rec.qvel[row] = qdot
                rec.qa[row] = qa
                rec.qa_des[row] = ref_buf[0]
                rec.e[row] = qa - ref_buf[0]
                rec.edot[row] = qa_dot - ref_buf[1]
                rec.ua[row] = state["Ta"]
                rec.T[row] = state["T"]
                rec.u[row] = d_.ctrl[act_idx].reshape(n, m)
                rec.V[row] = out.V
                if rec.s is not None:
                    rec.s[row] = out.s

    previous = mujoco.get_mjcb_control()
    previous_warning = mujoco.get_mju_user_warning()
    warnings = []
    diverged = None
    interrupted = None
    rows = nsteps + 1
    start = _time.perf_counter()
    mujoco.set_mjcb_control(callback)
    # MuJoCo's own warnings (instability) are kept for the divergence reason instead of being
    # printed and appended to MUJOCO_LOG.TXT in the user's working directory.
    mujoco.set_mju_user_warning(warnings.append)
    try:
        warn0 = {w: d.warning[w].number for w in _BAD_WARNINGS}
        for k in range(nsteps):
            state["row"] = k
            state["step"] = k
            mujoco.mj_step(model, d)
            reason = _check(d, warn0)
            if reason is not None:
                if warnings:
                    reason = f"{reason}: {warnings[-1].strip()}"
                diverged = (float(rec.t[k] + dt), reason)
                rows = k + 1
                break
            if progress is not None and k % 250 == 0:
                progress(k, nsteps)
        else:
            state["row"] = nsteps
            state["step"] = nsteps
            mujoco.mj_forward(model, d)
    except KeyboardInterrupt:
        if not catch_interrupt:
            raise
        rows = max(1, state["step"])  # rows 0..step-1 are complete
        interrupted = float(rec.t[rows - 1])
    finally:
        mujoco.set_mjcb_control(previous)
        mujoco.set_mju_user_warning(previous_warning)
    result = rec.result(rows)
    result.diverged = diverged
    result.interrupted = interrupted
    result.wall_time = _time.perf_counter() - start
    if progress is not None:
        progress(nsteps if diverged is None else rows - 1, nsteps)
    return result


def _check(d: mujoco.MjData, warn0: dict) -> str | None:
    for w, label in _BAD_WARNINGS.items():
        if d.warning[w].number > warn0[w]:
            return label
    if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(d.act).all()):
        return "non-finite state"
    if np.abs(d.qpos).max() > 1e8 or np.abs(d.qvel).max() > 1e8:
        return "state magnitude above 1e8"
    return None
