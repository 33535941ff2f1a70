"""The law stage of a sensed run on compiled kernels (constant-inertia agents, and
configuration-dependent ones under either decomposition; a law with a kernel: computed
torque, sliding mode; all three estimators, exact or estimate model, noise, quantisation,
delay, disturbances).

:class:`SensedKernelStage` is the Python callback of such a run and its reference. At every
integrator stage it writes the q_L integrators' ctrl, qdot_L = sum phi_i qdot_i of the stage's
true velocities (:func:`~formation_mj.simulation._sensing_kernels.rate_L`, in the order the compiled
callback sums it; under the integrated decomposition phi(q) of the stage's state,
:func:`~formation_mj.simulation._sensing_kernels.stage_phi`), and F(t) to ``qfrc_applied``. At each sensor sample (a step boundary) it
calls :func:`~formation_mj.simulation._sensing_kernels.sample`: the sensor (noise pre-drawn from the
run's seeded Generator, ``CHUNK`` samples at a time: memory bounded at 10 000 agents; a ring
buffer for the delay), the estimator, the estimate model at the estimates (for
configuration-dependent agents M(q^), and Mdot(q^, qdot^) where the law reads it, as
``ModelTerms.evaluate`` forms them; S keeps the constant phi_W, or under the integrated
decomposition is that of the estimates), the law kernel and the
acceleration the observer expects; the output is held until the next sample. The
compiled run (:mod:`formation_mj.simulation.sensed_path`) takes the integrator stages in the
compiled callback and calls this very stage at each step boundary, so both run the same
kernels on the same values: bit-identical. Shapes: n agents, m DOFs.
"""

from __future__ import annotations

import numpy as np

from . import _kernels, _native
from . import _sensing_kernels as sk
from ..compile_notice import compiling
from .law_stage import StepSums

#: noise samples drawn at a time (each (n, m)), fewer for large groups: about 8 MB at most
CHUNK = 256
_CHUNK_VALUES = 1 << 20


def noise_chunk(n: int, m: int) -> int:
    """Sensor samples whose noise is drawn at a time: ``CHUNK``, fewer for large groups (at
    most about 2^20 values, 8 MB)."""
    return max(1, min(CHUNK, _CHUNK_VALUES // (n * m)))


def gap(plant, fast, terms) -> str | None:
    """Why a sensed run cannot take the kernel stage (one line), or None. ``fast``: the law's
    kernel parameters (None: no kernel); ``terms``: the model the law evaluates at the estimates."""
    from ..model.terms import ModelTerms
    from .step_loop import bounded_memory

    layout = plant.layout
    if fast is None:
        return "a law without a compiled kernel"
    if layout.n_act not in (None, layout.m) or plant.n_z:
        return "under-actuated agents or a law with its own states"
    nv = layout.n * layout.m
    plain = type(terms).evaluate is ModelTerms.evaluate and "evaluate" not in vars(terms)
    if not (plain and terms.model.nq == terms.model.nv == nv and bounded_memory(terms.model)):
        return ("the model at the estimates evaluated in Python: its forward pass may need unbounded memory "
                "(contacts, equality constraints, limits beyond its arena) or its evaluate is overridden")
    if None in (_native.function_address("mj_fwdPosition"), _native.function_address("mj_fwdVelocity")):
        return "mj_fwdPosition / mj_fwdVelocity not found in MuJoCo's library"
    if not plant.constant_M and (fast[0] == _kernels.SMC or not plant.holonomic):  # Mdot(q^, qdot^) by RNE
        return _native.rne_functions()[1]
    return None


class SensedKernelStage:
    """The Python callback (``mjcb_control``) of a sensed run on the kernels (module docstring).
    ``fast``: the law's kernel parameters (:func:`formation_mj.simulation.sim._fast_law`); ``terms``
    the model the law evaluates at the estimates; ``recorder`` a
    :class:`~formation_mj.simulation.recorder.Recorder` (its blocks are written by the kernels)."""

    def __init__(self, plant, fast, *, terms, refs, dist, clock, recorder, hold: int, sensing, seed: int):
        _kernels.warm_up()
        layout, d = plant.layout, plant.data
        n, m = layout.n, layout.m
        self.plant, self.layout, self.refs, self.dist, self.clock, self.rec = plant, layout, refs, dist, clock, recorder
        self.phi_W, self.hold = plant.phi_W, max(1, hold)
        self.qpos, self.qvel, self.act, self.ctrl = d.qpos, d.qvel, d.act, d.ctrl
        self.q, self.qdot = self.qpos.reshape(n, m), self.qvel.reshape(n, m)
        self.qLd, self.qLh, self.uctrl = np.zeros(m), np.zeros(m), np.zeros_like(d.ctrl)
        law, p1, p2, p3, p4, switching, bl = fast
        self.PL = np.stack([p1, p2, p3, p4, layout.ctrl_gain]).astype(float)
        self.IX = np.stack([layout.act_adr, layout.act_dof]).astype(np.int64)
        self.JX = np.stack([np.arange(m), layout.ql_actuators, layout.ql_act]).astype(np.int64)
        self.PH, self.OUT = np.zeros((2, n, m, m)), np.zeros((14, n, m))
        self.step_sums = StepSums(n, m)  # (T, T_a: OUT[1], OUT[0], the held law's)
        cd, integ = not plant.constant_M, not (plant.constant_M or plant.holonomic)
        mdot = cd and (law == _kernels.SMC or integ)
        self._terms(terms, cd, mdot)
        self._estimator(sensing, n, m, seed)
        diag = self._inertia(plant, cd, integ)
        self.IS[[sk.I_HOLD, sk.I_LAW, sk.I_SW, sk.I_DIAG, sk.I_SMC]] = (max(1, hold), law, switching, diag,
                                                                      law == _kernels.SMC)
        self.IS[[sk.I_CD, sk.I_MDOT, sk.I_INTEG]] = cd, mdot, integ
        self.IS[sk.I_HASF] = dist is not None and dist.belief != 0.0
        self.FS[[sk.F_BL, sk.F_BELIEF]] = bl, 0.0 if dist is None else dist.belief
        self.E[sk.E_MD] = np.diagonal(self.M, axis1=1, axis2=2)
        self.HAT = np.zeros((2,) + recorder.q.shape)
        recorder.q_hat, recorder.qvel_hat = self.HAT
        self._warm_up()

    def _inertia(self, plant, cd: bool, integ: bool) -> bool:
        """M (the constant blocks, or M(q0) until the first sample), its inverse blocks, the
        law's phi in PH[0] (constant, the holonomic phi_W, or phi(q0) until the first sample)
        and ``phi``, the one the q_L integrators' qdot_L uses (PH[0], or with ``integ`` phi(q)
        of the true state in MD[3]). Returns whether every block is diagonal (constant)."""
        n, m = self.layout.n, self.layout.m
        self.M = np.array(plant.M0, dtype=float) if cd else np.ascontiguousarray(plant.M0, dtype=float)
        if cd and not integ:
            self.PH[0] = plant.phi_W
        else:
            _kernels.phi_of(self.M, self.PH[0], np.empty((m, m)), np.zeros((2, m, m)))
        self.phi = self.PH[0]
        if integ:
            self.phi = self.MD[3]
            sk.stage_phi(self.EF, self.q, self.qdot, self.terms_data.qpos, self.terms_data.qvel, self.MS, self.MX,
                         self.MD, self.work)
        self.Minv = np.zeros((n, m, m))
        diag = not cd and not (self.M * (1.0 - np.eye(m))).any()
        if not diag:
            for i in range(n):
                _kernels.inverse(self.M[i], self.Minv[i])
        return diag

    def _warm_up(self) -> None:
        """Compiles (or loads from numba's cache) the boundary kernel for this run's argument
        types, so the run's wall time is not charged with it: a boundary that is neither a
        sample nor a row (a copy of IS with hold 2, step 1) writes only the q_L integrators'
        ctrl, with the qdot_L of the initial state that the first stage writes anyway."""
        IS = self.IS.copy()
        IS[sk.I_HOLD] = 2
        with compiling("the sensing kernels"):  # (the first sensed run on a machine: half a minute or so)
            sk.boundary(1, -1, 0.0, IS, self.FS, self.q, self.qdot, self.act, self.ctrl, self.H, self.W, self.NZ,
                        self.E, self.EF, self.terms_data.qpos, self.terms_data.qvel, self.bias, self.passive,
                        self.refs.R0[0], self.PL, self.IX, self.JX, self.PH, self.OUT, self.M, self.Minv, self.MS,
                        self.MX, self.MD, self.RB, self.qLd, self.qLh, self.uctrl, self.work, self.rec.block,
                        self.rec.scalars, self.HAT)

    def _terms(self, terms, cd: bool, mdot: bool) -> None:
        """The estimate model's data, evaluated in place by the sample kernel; with ``cd``
        (configuration-dependent agents) its sparse M and the index of the blocks in it, with
        ``mdot`` the RNE functions and scratch of Mdot (one-element placeholders otherwise)."""
        n, m = self.layout.n, self.layout.m
        ed = self.terms_data = terms.data
        rne = _native.rne_functions()[0] if mdot else (0, 0)
        self.EF = np.array([_native.function_address("mj_fwdPosition"), _native.function_address("mj_fwdVelocity"),
                            terms.model._address, ed._address, *rne], dtype=np.int64)
        self.bias, self.passive = ed.qfrc_bias.reshape(n, m), ed.qfrc_passive.reshape(n, m)
        lay = terms.layout
        self.MS = ed.M if cd else np.zeros(1)
        self.MX = (np.where(lay.M_present, lay.M_index, -1).astype(np.int64) if cd
                   else np.zeros((1, 1, 1), dtype=np.int64))
        self.MD = np.zeros((4, n, m, m) if cd else (4, 1, 1, 1))
        self.RB = np.zeros((8, n * m) if mdot else (8, 1))

    def _estimator(self, cfg, n: int, m: int, seed: int) -> None:
        """The sensor's ring buffer and noise chunk, the estimator's state and scalars."""
        self.IS, self.FS = np.zeros(14, dtype=np.int64), np.zeros(8)
        self.IS[sk.I_EST] = {"exact": sk.EXACT, "differentiation": sk.DIFFERENTIATION, "kalman": sk.KALMAN}[cfg.velocity]
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5E45]))
        self.H = np.zeros((cfg.delay_samples + 1, n, m))
        self.NZ = np.stack([cfg.noise, cfg.resolution]).astype(float)
        chunk = 1 if cfg.velocity == "exact" else noise_chunk(n, m)
        self.W = np.zeros((chunk, n, m))
        self.IS[sk.I_CHUNK] = self.IS[sk.I_WNEXT] = chunk  # drawn when first needed
        self.E = np.zeros((16, n, m))
        Ts = cfg.period
        self.E[sk.E_R] = cfg.noise ** 2 + cfg.resolution ** 2 / 12.0 + 1e-18
        self.E[sk.E_P] = self.E[sk.E_R].max() + 1e-12
        self.E[sk.E_P + 2] = 1.0
        q_ = cfg.process_noise ** 2
        self.FS[:5] = (Ts, 1.0 - np.exp(-2 * np.pi * cfg.cutoff * Ts), q_ * Ts ** 4 / 4, q_ * Ts ** 3 / 2,
                       q_ * Ts ** 2)
        self.work = np.zeros((4, m, m))  # the kernels' scratch (no allocation per sample or stage)

    @staticmethod
    def rate(phi: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """(m,) qdot_L as this stage writes it to the q_L integrators' ctrl."""
        out = np.zeros(qdot.shape[1])
        sk.rate_L(phi, qdot, out)
        return out

    def refill(self) -> None:
        """Draws the next chunk of noise when the sensor has used up the last one."""
        if self.IS[sk.I_WNEXT] >= self.IS[sk.I_CHUNK] and self.IS[sk.I_EST] != sk.EXACT:
            self.W[:] = self.rng.standard_normal(self.W.shape)
            self.IS[sk.I_WNEXT] = 0

    def __call__(self, m_, d_) -> None:
        if self.IS[sk.I_INTEG]:  # phi(q) of the stage's state (the compiled callback forms it too)
            sk.stage_phi(self.EF, self.q, self.qdot, self.terms_data.qpos, self.terms_data.qvel, self.MS, self.MX,
                         self.MD, self.work)
        sk.rate_L(self.phi, self.qdot, self.qLd)
        self.ctrl[self.layout.ql_actuators] = self.qLd
        step, boundary, row = self.clock.take_boundary()
        t = d_.time
        Fh = self.dist(step, t) if self.dist is not None else None  # F(t) acts at every stage
        if boundary and (row >= 0 or step % self.IS[sk.I_HOLD] == 0):
            if Fh is not None:
                self.E[sk.E_FH] = Fh
            self.boundary(step, row, t, self.refs.at(step, t))
        if boundary:
            self.sum_boundary(t)

    def sum_boundary(self, t: float) -> None:
        """The step boundary at ``t`` into the run's step sums (the held law's T, T_a)."""
        self.step_sums.add(t, self.OUT[1], self.OUT[0])

    def boundary(self, step: int, row: int, t: float, ref: np.ndarray) -> None:
        """The kernels' :func:`~formation_mj.simulation._sensing_kernels.boundary` at step ``step``."""
        if step % self.IS[sk.I_HOLD] == 0:
            self.refill()
        sk.boundary(step, row, t, self.IS, self.FS, self.q, self.qdot, self.act, self.ctrl, self.H, self.W, self.NZ,
                    self.E, self.EF, self.terms_data.qpos, self.terms_data.qvel, self.bias, self.passive, ref,
                    self.PL, self.IX, self.JX, self.PH, self.OUT, self.M, self.Minv, self.MS, self.MX, self.MD, self.RB,
                    self.qLd, self.qLh, self.uctrl, self.work, self.rec.block, self.rec.scalars, self.HAT)

    def steps(self, loop_args: tuple, base: int, T0, R0, D0) -> int:
        """:func:`~formation_mj.simulation._sensing_kernels.steps` over ``loop_args`` (those of
        ``_kernels.step_loop``), refilling the noise whenever it stops for it."""
        k0, k1 = loop_args[4], loop_args[5]
        while True:
            self.IS[sk.I_REFILL] = 0
            k = sk.steps(*loop_args[:4], k0, k1, *loop_args[6:], base, T0, R0, D0, self.IS, self.FS, self.q,
                         self.qdot, self.ctrl, self.H, self.W, self.NZ, self.E, self.EF, self.terms_data.qpos,
                         self.terms_data.qvel, self.bias, self.passive, self.PL, self.IX, self.JX, self.PH, self.OUT,
                         self.M, self.Minv, self.MS, self.MX, self.MD, self.RB, self.qLd, self.qLh, self.uctrl,
                         self.work, self.rec.block, self.rec.scalars, self.HAT, self.step_sums.sums,
                         self.step_sums.prev)
            if not self.IS[sk.I_REFILL]:
                return k
            self.refill()
            k0 = k
