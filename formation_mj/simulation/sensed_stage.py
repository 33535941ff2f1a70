"""The law stage of a sensed run on compiled kernels (constant-inertia agents, a law with a
kernel: computed torque, sliding mode; all three estimators, exact or estimate model, noise,
quantisation, delay, disturbances).

:class:`SensedKernelStage` is the Python callback of such a run and its reference. At every
integrator stage it writes the q_L integrators' ctrl, qdot_L = sum phi_i qdot_i of the stage's
true velocities (:func:`~formation_mj.simulation._sensing_kernels.rate_L`, in the order the compiled
callback sums it), and F(t) to ``qfrc_applied``. At each sensor sample (a step boundary) it
calls :func:`~formation_mj.simulation._sensing_kernels.sample`: the sensor (noise pre-drawn from the
run's seeded Generator, ``CHUNK`` samples at a time: memory bounded at 10 000 agents; a ring
buffer for the delay), the estimator, the estimate model at the estimates, the law kernel
and the acceleration the observer expects; the output is held until the next sample. The
compiled run (:mod:`formation_mj.simulation.sensed_path`) takes the integrator stages in the
compiled callback and calls this very stage at each step boundary, so both run the same
kernels on the same values: bit-identical. Shapes: n agents, m DOFs.
"""

from __future__ import annotations

import numpy as np

from . import _kernels, _native
from . import _sensing_kernels as sk

#: noise samples drawn at a time (each (n, m)), fewer for large groups: about 8 MB at most
CHUNK = 256
_CHUNK_VALUES = 1 << 20


def gap(plant, fast, terms) -> str | None:
    """Why a sensed run cannot take the kernel stage (one line), or None. ``fast``: the law's
    kernel parameters (None: no kernel); ``terms``: the model the law evaluates at the estimates."""
    from ..model.terms import ModelTerms
    from .step_loop import bounded_memory

    layout = plant.layout
    if not plant.constant_M:
        return "configuration-dependent agents"
    if fast is None:
        return "a law without a compiled kernel"
    if layout.n_act not in (None, layout.m) or plant.n_z:
        return "under-actuated agents or a law with its own states"
    nv = layout.n * layout.m
    plain = type(terms).evaluate is ModelTerms.evaluate and "evaluate" not in vars(terms)
    if not (plain and terms.model.nq == terms.model.nv == nv and bounded_memory(terms.model)):
        return "an estimate model evaluated in Python"
    if None in (_native.function_address("mj_fwdPosition"), _native.function_address("mj_fwdVelocity")):
        return "mj_fwdPosition / mj_fwdVelocity not found in MuJoCo's library"
    return None


class SensedKernelStage:
    """The Python callback (``mjcb_control``) of a sensed run on the kernels (module docstring).
    ``fast``: the law's kernel parameters (:func:`formation_mj.simulation.sim._fast_law`)."""

    def __init__(self, plant, fast, *, terms, refs, dist, clock, recorder, hold: int, sensing, seed: int):
        _kernels.warm_up()
        layout, d = plant.layout, plant.data
        n, m = layout.n, layout.m
        self.plant, self.layout, self.refs, self.dist, self.clock, self.rec = plant, layout, refs, dist, clock, recorder
        self.hold, self.cfg, self.phi_W = max(1, hold), sensing, plant.phi_W
        self.qpos, self.qvel, self.act, self.ctrl = d.qpos, d.qvel, d.act, d.ctrl
        self.q, self.qdot = self.qpos.reshape(n, m), self.qvel.reshape(n, m)
        self.ql_actuators, self.ql_act = layout.ql_actuators, layout.ql_act
        self.qLd, self.qLh, self.uctrl = np.zeros(m), np.zeros(m), np.zeros_like(d.ctrl)
        self.act_idx = layout.act_adr.ravel()
        law, p1, p2, p3, p4, switching, self.bl = fast
        self.law, self.sliding = law, law == _kernels.SMC
        self.PL = np.stack([p1, p2, p3, p4, layout.ctrl_gain])
        self.IX = np.stack([layout.act_adr, layout.act_dof]).astype(np.int64)
        self.JX = np.stack([np.arange(m), layout.ql_actuators]).astype(np.int64)
        self.PH, self.OUT = np.zeros((2, n, m, m)), np.zeros((14, n, m))
        self.M = np.ascontiguousarray(plant.M0, dtype=float)
        _kernels.phi_of(self.M, self.PH[0], np.empty((m, m)))
        self.phi = self.PH[0]
        self.diag = not (self.M * (1.0 - np.eye(m))).any()
        self.Md = np.ascontiguousarray(np.diagonal(self.M, axis1=1, axis2=2))
        self.Minv = np.zeros((n, m, m))
        if not self.diag:
            for i in range(n):
                _kernels.inverse(self.M[i], self.Minv[i])
        self._terms(terms)
        self._estimator(sensing, n, m, seed, switching)
        self.mbuf, self.Fz, self.V = np.zeros((n, m)), np.zeros((n, m)), 0.0
        recorder.q_hat = np.zeros_like(recorder.q)
        recorder.qvel_hat = np.zeros_like(recorder.q)

    def _terms(self, terms) -> None:
        """The estimate model's data, evaluated in place by the sample kernel."""
        n, m = self.layout.n, self.layout.m
        ed = terms.data
        self.terms_data = ed
        self.EF = np.array([_native.function_address("mj_fwdPosition"), _native.function_address("mj_fwdVelocity"),
                            terms.model._address, ed._address], dtype=np.int64)
        self.bias, self.passive = ed.qfrc_bias.reshape(n, m), ed.qfrc_passive.reshape(n, m)

    def _estimator(self, cfg, n: int, m: int, seed: int, switching: int) -> None:
        """The sensor's ring buffer and noise chunk, the estimator's state and scalars."""
        self.est = {"exact": sk.EXACT, "differentiation": sk.DIFFERENTIATION, "kalman": sk.KALMAN}[cfg.velocity]
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5E45]))
        self.H = np.zeros((cfg.delay_samples + 1, n, m))
        self.NZ = np.stack([cfg.noise, cfg.resolution]).astype(float)
        self.chunk = max(1, min(CHUNK, _CHUNK_VALUES // (n * m)))
        self.W, self.w_next = np.zeros((self.chunk, n, m)), self.chunk  # drawn when first needed
        self.count = 0
        self.y, self.Y, self.Vd, self.acc = (np.zeros((n, m)) for _ in range(4))
        self.qh, self.vh = np.zeros((n, m)), np.zeros((n, m))
        Ts = cfg.period
        R = cfg.noise ** 2 + cfg.resolution ** 2 / 12.0 + 1e-18
        self.R = np.ascontiguousarray(np.broadcast_to(R, (n, m)))
        self.X, self.P = np.zeros((2, n, m)), np.zeros((3, n, m))
        self.P[0], self.P[2] = self.R.max() + 1e-12, 1.0
        alpha = 1.0 - np.exp(-2 * np.pi * cfg.cutoff * Ts)
        q_ = cfg.process_noise ** 2
        self.work = np.zeros(6 + m)
        self.work[:6] = (Ts, alpha, q_ * Ts ** 4 / 4, q_ * Ts ** 3 / 2, q_ * Ts ** 2, switching)

    @staticmethod
    def rate(phi: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """(m,) qdot_L as this stage writes it to the q_L integrators' ctrl."""
        out = np.zeros(qdot.shape[1])
        sk.rate_L(phi, qdot, out)
        return out

    def __call__(self, m_, d_) -> None:
        sk.rate_L(self.phi, self.qdot, self.qLd)
        self.ctrl[self.ql_actuators] = self.qLd
        step, boundary, row = self.clock.take_boundary()
        t = d_.time
        Fh = self.dist(step, t) if self.dist is not None else None  # F(t) acts at every stage
        if boundary and step % self.hold == 0:
            self._sample(step, t, Fh)
        if row >= 0:
            self._record(row, step, t)

    def _noise(self) -> np.ndarray:
        """This sample's (n, m) standard-normal draws, from the chunk (refilled when used up)."""
        if self.est == sk.EXACT:
            return self.W[0]
        if self.w_next == self.chunk:
            self.W[:] = self.rng.standard_normal(self.W.shape)
            self.w_next = 0
        w = self.W[self.w_next]
        self.w_next += 1
        return w

    def _sample(self, step: int, t: float, Fh) -> None:
        w = self._noise()
        self.V = sk.sample(self.est, self.count == 0, self.q, self.qdot, self.H, self.count, w, self.NZ, self.y,
                           self.Y, self.Vd, self.X, self.P, self.R, self.acc, self.EF, self.qh, self.vh,
                           self.terms_data.qpos, self.terms_data.qvel, self.bias, self.passive, self.law, self.bl,
                           self.refs.at(step, t), self.PL, self.IX, self.JX, self.PH, self.OUT, self.M, self.Md,
                           self.Minv, self.diag, self.qLh, self.uctrl, self.ctrl, self.Fz if Fh is None else Fh,
                           Fh is not None, self.mbuf, self.work)
        self.count += 1

    def _record(self, row: int, step: int, t: float) -> None:
        """The row: the true q, qdot, qa, qa_dot; the held T_a, T, V, s; the estimates."""
        n = self.layout.n
        q, qdot = self.q, self.qdot
        qa = np.vstack([self.act[self.ql_act][None], q[:-1] - q[1:]])
        qa_dot = np.vstack([self.qLd[None], qdot[:-1] - qdot[1:]])
        self.rec.record(row, t=t, q=q, qdot=qdot, qa=qa, ref=self.refs.at(step, t), qa_dot=qa_dot,
                        Ta=self.OUT[0], T=self.OUT[1], u=self.ctrl[self.act_idx].reshape(n, -1), V=self.V,
                        s=self.OUT[4] if self.sliding else None, q_hat=self.qh, v_hat=self.vh)
