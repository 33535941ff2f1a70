"""The recorder: a run's arrays at step boundaries (:class:`Result`), preallocated row blocks
the law stage writes into, and the arrays a compiled-law run derives on access.

Shapes: N = steps / log_every + 1 rows; per-agent and decomposed arrays (N, n, m)."""

from __future__ import annotations

import numpy as np

from . import _kernels
from ..maths.decomposition import desired_configuration


class Result:
    """A run's arrays, N = steps / log_every + 1 rows, recorded at step boundaries only.

    Per-agent and decomposed arrays are (N, n, m); decomposed ones have row 0 = L and rows
    1..n-1 = E (q_E_j = q_j - q_{j+1}).

    Attributes:
        t: (N,) time (s).
        q, qvel: joint positions and velocities.
        qa, qa_des: decomposed coordinates and their reference; e = qa - qa_des; edot.
        q_des, qvel_des: each agent's desired configuration and velocity, the position-level
            map q^d = S_W^-1 q_a^d of the run's constant weights (see
            :func:`formation_mj.maths.decomposition.desired_configuration`); e_q = q - q_des and
            edot_q = qvel - qvel_des are the physical errors (derived on access).
        s: sliding variable (sliding-mode runs only, else None).
        u: actuator ctrl, per agent in the agent file's actuator order ((N, n, a) with a < m
            for an under-actuated agent).
        ua: T_a, the decomposed input; T: per-agent joint forces S^T T_a. ``u``, ``ua`` and
            ``T`` are the law's commands, whatever the actuators could apply.
        T_applied: the joint forces MuJoCo's actuators applied at each row, per agent in its
            joint order like T: ``d.qfrc_actuator`` for the row's state and ctrl, after the
            ctrlrange, forcerange and actuatorfrcrange limits (0 on a DOF no actuator drives);
            derived on first access (:mod:`formation_mj.simulation.applied`; None for a Result
            made by hand). It equals T to round-off where nothing saturates.
        V: (N,) the controller's Lyapunov function.
        F: the disturbance joint forces applied at the step boundaries (runs with disturbances
            only, else None).
        q_hat, qvel_hat: the controller's estimates of q and qdot (runs with sensing only).
        z: (N, k) the controller's own states (laws with ``STATES`` only, else None).
        collisions: with MuJoCo contacts on, {"steps": steps with a contact between two
            agents, "pairs": [[i, j], ...] the agent pairs that touched, "first_time"}.
        mujoco_warnings: MuJoCo's warnings that did not stop the run, one line per kind
            (:func:`formation_mj.mujoco_warnings.distinct`), e.g. a contact arena too small
            for the contacts of a step (some were then dropped); empty when there were none.
        diverged: None, or (time, reason) when the run stopped early (arrays are truncated to
            the last valid step).
        interrupted: None, or the time at which Ctrl-C stopped the run (``simulate`` with
            ``catch_interrupt=True``; arrays are truncated to the completed steps).
        wall_time: seconds spent in the stepping loop.
        control_path: ``"compiled"`` when the compiled control callback
            (:mod:`formation_mj.simulation._native`) ran the law, ``"python"`` when the Python callback did;
            control_path_reason: None, or one line saying why the run took the Python callback.
        log_every: the steps per recorded row (None: not known, e.g. a Result made by hand).
        step_sums: None, or the sums of every step boundary up to the last the run reports
            (``steps``), whatever ``log_every`` kept: ``control_effort`` (the trapezoid
            integral of sum_ij T_ij^2 over the boundary times), ``total_variation_T`` and
            ``total_variation_Ta`` (sum of |T_k - T_{k-1}| and |T_a,k - T_a,k-1| over every
            element), ``t0``, ``t1`` (the first and last boundary's time) and ``steps``; what
            :func:`formation_mj.sinks.metrics.compute` reads when ``log_every`` > 1.

    Runs of the compiled laws record only the state, the inputs, q_L and qdot_L during the
    run; ``qa``, ``qa_des``, ``e``, ``edot``, ``u`` and (for constant inertia) ``ua`` are
    computed from them on first access, by the same floating-point operations the controller
    used (the reference is re-sampled exactly as the run sampled it), so the values are the
    ones the controller saw, bit for bit, and a run that nobody asks for errors does not pay
    for storing them.
    """

    ARRAYS = ("t", "q", "qvel", "qa", "qa_des", "e", "edot", "q_des", "qvel_des", "e_q", "edot_q", "s", "u", "ua",
              "T", "T_applied", "V", "F", "q_hat", "qvel_hat", "z")
    DERIVED = ("qa", "qa_des", "e", "edot", "u", "ua")

    def __init__(self, *, derive=None, diverged=None, interrupted=None, wall_time=0.0, collisions=None,
                 control_path="python", control_path_reason=None, **arrays):
        unknown = set(arrays) - set(self.ARRAYS)
        if unknown:
            raise TypeError(f"unknown Result arrays: {sorted(unknown)}")
        self._derive = derive
        for k in self.ARRAYS:
            v = arrays.get(k)
            if v is None and derive is not None and k in derive.names:
                continue  # computed on first access (__getattr__)
            setattr(self, k, v)
        self.diverged = diverged
        self.interrupted = interrupted
        self.wall_time = wall_time
        self.collisions = collisions
        self.mujoco_warnings = ()
        self.control_path = control_path
        self.control_path_reason = control_path_reason
        self.log_every = None
        self.step_sums = None

    def __getattr__(self, name):
        # Only reached for attributes not set yet: the derived arrays.
        derive = self.__dict__.get("_derive")
        if derive is not None and name in derive.names:
            value = derive(self, name)
            setattr(self, name, value)
            return value
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __repr__(self) -> str:
        return (f"Result(rows={len(self.t)}, n={self.q.shape[1] if self.q.ndim > 1 else '?'}, "
                f"diverged={self.diverged!r}, interrupted={self.interrupted!r})")

    def arrays(self) -> dict:
        """The arrays by name (``s`` only when present), derived ones computed."""
        return {k: getattr(self, k) for k in self.ARRAYS if getattr(self, k) is not None}

    def truncate(self, rows: int) -> None:
        for k in self.ARRAYS:
            v = self.__dict__.get(k)
            if v is not None:
                setattr(self, k, v[:rows])
        if self._derive is not None:
            self._derive.truncate(rows)


class Recorder:
    """The run's arrays on the Python path, preallocated: one (K, N, n, m) block of q, qvel,
    qa, qa_des, e, edot, ua, T, u (+ s for sliding mode), one (2, N) block for t and V;
    u (N, n, a) apart for under-actuated agents; z (N, k), q_hat and qvel_hat (N, n, m) are set
    by the law stage when it has them."""

    NAMES = ("q", "qvel", "qa", "qa_des", "e", "edot", "ua", "T", "u", "s")

    def __init__(self, N: int, n: int, m: int, sliding: bool, n_act: int | None = None):
        names = self.NAMES if sliding else self.NAMES[:-1]
        if n_act is not None and n_act != m:  # under-actuated: u is (N, n, n_act), outside the block
            names = tuple(k for k in names if k != "u")
            self.u = np.zeros((N, n, n_act))
        self.block = np.zeros((len(names), N, n, m))
        self.scalars = np.zeros((2, N))
        self.t, self.V = self.scalars
        for k, name in enumerate(names):
            setattr(self, name, self.block[k])
        if not sliding:
            self.s = None
        self.F = None
        self.q_hat = self.qvel_hat = None
        self.z = None

    def record(self, row: int, *, t: float, q, qdot, qa, ref, qa_dot, Ta, T, u, V: float, z=None, s=None,
               q_hat=None, v_hat=None) -> None:
        """Writes row ``row``: q, qdot, qa, qa_dot, Ta, T, s, q^, qdot^ (n, m); ref (3, n, m) the
        reference sample (e = qa - ref[0], edot = qa_dot - ref[1]); u (n, a) the ctrl; z (k,)."""
        self.t[row] = t
        self.q[row] = q
        self.qvel[row] = qdot
        self.qa[row] = qa
        self.qa_des[row] = ref[0]
        self.e[row] = qa - ref[0]
        self.edot[row] = qa_dot - ref[1]
        self.ua[row] = Ta
        self.T[row] = T
        self.u[row] = u
        self.V[row] = V
        if z is not None:
            self.z[row] = z
        if self.s is not None:
            self.s[row] = s
        if q_hat is not None:
            self.q_hat[row] = q_hat
            self.qvel_hat[row] = v_hat

    def result(self, rows: int, derive=None) -> Result:
        r = Result(derive=derive, **{k: getattr(self, k, None) for k in Result.ARRAYS})
        r.truncate(rows)
        return r


class KernelRecorder:
    """What the compiled laws record (see :func:`formation_mj.simulation._kernels.stage`): a (K, N, n, m)
    block of q, qvel, T (+ T_a when the inertia changes, + s for sliding mode) and a
    (2 + 2m, N) block of t, V, q_L, qdot_L. The rest is derived on access (:class:`Derivation`)."""

    def __init__(self, N: int, n: int, m: int, sliding: bool, eager_ua: bool):
        names = ["q", "qvel", "T"] + (["ua"] if eager_ua else []) + (["s"] if sliding else [])
        self.names = names
        self.block = np.zeros((len(names), N, n, m))
        self.scalars = np.zeros((2 + 2 * m, N))

    def result(self, rows: int, derive: "Derivation") -> Result:
        arrays = {name: self.block[k] for k, name in enumerate(self.names)}
        arrays["t"], arrays["V"] = self.scalars[0], self.scalars[1]
        r = Result(derive=derive, **arrays)
        r.truncate(rows)
        return r


class Derivation:
    """The arrays a compiled-law run does not store, computed from a :class:`Result`'s stored
    ones with the operations the kernel used: qa = (q_L, q_j - q_{j+1}), e = qa - qa_des,
    edot = (qdot_L, qdot_j - qdot_{j+1}) - qdot_a^d, u = T / gain on the actuated DOFs,
    T_a = S^-T T (constant phi), and qa_des / qdot_a^d re-sampled chunk by chunk exactly as
    the run's reference table sampled them (same calls on the same time arrays)."""

    def __init__(self, *, reference, times: np.ndarray, chunk: int, log_every: int, scalars: np.ndarray, m: int,
                 phi: np.ndarray | None, act_dof: np.ndarray, ctrl_gain: np.ndarray, kept=None):
        self.names = {"qa", "qa_des", "e", "edot", "u"} | ({"ua"} if phi is not None else set())
        self.reference, self.times, self.chunk, self.log_every = reference, times, chunk, log_every
        self.kept = kept  # (q_a^d, qdot_a^d) of every recorded row, as the run's table sampled them, or None
        self.qL, self.qLd = scalars[2:2 + m].T, scalars[2 + m:2 + 2 * m].T
        self.phi, self.act_dof, self.ctrl_gain = phi, act_dof, ctrl_gain
        self._vel = None

    def truncate(self, rows: int) -> None:
        self.qL, self.qLd = self.qL[:rows], self.qLd[:rows]

    def _decomposed(self, first_row, x):
        out = np.empty_like(x)
        out[:, 0] = first_row
        np.subtract(x[:, :-1], x[:, 1:], out=out[:, 1:])
        return out

    def _sample(self, rows: int):
        """q_a^d and qdot_a^d at the recorded rows, (rows, n, m) each: the ones the run's table
        kept, else sampled again."""
        if self.kept is not None:
            return self.kept[0][:rows].copy(), self.kept[1][:rows].copy()
        return sample_rows(self.reference, self.times, self.chunk, self.log_every, rows)

    def velocity(self, rows: int) -> np.ndarray:
        """qdot_a^d at the recorded rows, (rows, n, m): the sample ``qa_des`` took, kept, or a new one."""
        if self._vel is None or len(self._vel) != rows:
            self._vel = self._sample(rows)[1]
        return self._vel

    def __call__(self, r: Result, name: str) -> np.ndarray:
        if name == "qa":
            return self._decomposed(self.qL, r.q)
        if name == "qa_des":
            pos, self._vel = self._sample(len(r.t))
            return pos
        if name == "e":
            return r.qa - r.qa_des
        if name == "edot":
            return self._decomposed(self.qLd, r.qvel) - self.velocity(len(r.t))
        if name == "u":
            rows = np.arange(r.T.shape[1])[:, None]
            return r.T[:, rows, self.act_dof] / self.ctrl_gain[rows, self.act_dof]
        if name == "ua":
            out = np.empty_like(r.T)
            _kernels.S_inv_T_rows(self.phi, np.ascontiguousarray(r.T), out)
            return out
        raise KeyError(name)


def sample_rows(reference, times: np.ndarray, chunk: int, log_every: int, rows: int):
    """q_a^d and qdot_a^d at the recorded rows, (rows, n, m) each, re-sampled chunk by chunk
    exactly as the run's reference table sampled them (same calls on the same time arrays)."""
    steps = np.arange(rows) * log_every
    bases = (steps // chunk) * chunk
    pos = vel = None
    for base in np.unique(bases):
        sel = np.flatnonzero(bases == base)
        window = reference.sample(times[base:base + chunk + 1])
        if pos is None:
            pos = np.empty((rows,) + window.shape[2:])
            vel = np.empty_like(pos)
        pos[sel] = window[steps[sel] - base, 0]
        vel[sel] = window[steps[sel] - base, 1]
    return pos, vel


class Physical:
    """The physical errors of a run, derived on access: q_des = S_W^-1 q_a^d and
    qvel_des = S_W^-1 qdot_a^d with the run's constant weights ``phi`` (n, m, m), those of the
    plant's true inertia blocks at the initial state (not the estimate's: where the agents
    should be is the scenario's), e_q = q - q_des, edot_q = qvel - qvel_des. Wraps the run's
    other derivation (``inner``, or None); ``applied``, when given, derives ``T_applied``
    (:class:`formation_mj.simulation.applied.Applied`)."""

    NAMES = {"q_des", "qvel_des", "e_q", "edot_q"}

    def __init__(self, inner, *, phi: np.ndarray, reference, times: np.ndarray, chunk: int, log_every: int,
                 applied=None):
        self.inner, self.phi, self.applied = inner, phi, applied
        self.reference, self.times, self.chunk, self.log_every = reference, times, chunk, log_every
        self.names = (self.NAMES | (inner.names if inner is not None else set())
                      | (applied.names if applied is not None else set()))

    def truncate(self, rows: int) -> None:
        if self.inner is not None:
            self.inner.truncate(rows)

    def __call__(self, r: Result, name: str) -> np.ndarray:
        if self.applied is not None and name in self.applied.names:
            return self.applied(r, name)
        if name not in self.NAMES:
            return self.inner(r, name)
        if name == "q_des":
            return desired_configuration(self.phi, r.qa_des)
        if name == "qvel_des":
            if isinstance(self.inner, Derivation):  # the velocity half of the sample q_a^d came from
                vel = self.inner.velocity(len(r.t))
            else:
                vel = sample_rows(self.reference, self.times, self.chunk, self.log_every, len(r.t))[1]
            return desired_configuration(self.phi, vel)
        if name == "e_q":
            return r.q - r.q_des
        return r.qvel - r.qvel_des
