"""The law stage: what runs at every integrator stage as MuJoCo's ``mjcb_control``.

* :class:`PythonStage`: the plain-numpy path. It builds the law's :class:`~formation_mj.controllers.State`
  and :class:`~formation_mj.controllers.GroupModel` from the stage's state (or from the
  :class:`SensedState` estimates), calls ``controller.compute`` and writes ctrl;
* :class:`KernelStage`: the tables of a law :mod:`formation_mj.simulation._kernels` implements and the
  Python callback that calls its compiled ``stage`` kernel; the compiled C callback
  (:mod:`formation_mj.simulation._native`) reads the very same tables (see ``formation_mj.simulation.sim._native_context``).

Both read the step index and the boundary flag from a :class:`StepClock` that the step loop
sets before each ``mj_step``, the reference from a :class:`~formation_mj.simulation.sources.ReferenceTable`,
and write their rows into a recorder (:mod:`formation_mj.simulation.recorder`). At every step
boundary, recorded or not, both add T and T_a to the run's :class:`StepSums` (the integrated
metrics of every step whatever ``log_every``). Shapes: n agents, m DOFs.
"""

from __future__ import annotations

import numpy as np

from . import _kernels
from ..controllers import GroupModel, State
from ..maths.decomposition import Decomposition, average_position
from ..model.terms import ModelTerms


class StepClock:
    """Where the run is: the step being taken, whether the next callback is at its boundary
    (the first callback of a step: MuJoCo's step starts with a full forward pass) and the row
    recorded there (-1: none)."""

    context = None  # the compiled callback's context (NativeClock); None on the Python path

    def __init__(self):
        self.step, self.boundary, self.row = 0, False, -1

    def before_step(self, k: int, row: int) -> None:
        self.step, self.boundary, self.row = k, True, row

    def take_boundary(self) -> tuple[int, bool, int]:
        """(step, at its boundary, row or -1); the boundary is taken once per step."""
        if self.boundary:
            self.boundary = False
            return self.step, True, self.row
        return self.step, False, -1

    def step_now(self) -> int:
        return self.step


class StepSums:
    """The sums a run's integrated metrics need, added at every step boundary (not at the RK4
    stages: only step-boundary states are points of the solution) whatever ``log_every``
    records: ``sums`` (``_kernels.SUMS_SIZE``,) and ``prev`` (2, n, m), the arrays
    :func:`formation_mj.simulation._kernels.step_sums` fills (the compiled callback's
    ``sums`` and ``sumsprev`` slots point at them)."""

    def __init__(self, n: int, m: int):
        _kernels.warm_up()  # (its kernel loaded before the run: not part of the run's wall time)
        self.sums = np.zeros(_kernels.SUMS_SIZE)
        self.prev = np.zeros((2, n, m))

    def add(self, t: float, T: np.ndarray, Ta: np.ndarray) -> None:
        """Adds the boundary at time ``t`` with the forces T, T_a (n, m) its row would record."""
        _kernels.step_sums(self.sums, self.prev, t, T, Ta)


class SensedState:
    """The sensor and estimator of a run with sensing (:mod:`formation_mj.maths.sensing`): from the
    true q (n, m) to the estimates q^, qdot^ (n, m), and the law's state and model built from
    them. Holds the last sample's values (the law is held between sensor samples)."""

    def __init__(self, config, *, n: int, m: int, seed: int, q: np.ndarray, terms: ModelTerms, phi_W: np.ndarray,
                 holonomic: bool):
        from ..maths import sensing as sensing_mod

        self.config, self.terms, self.phi_W, self.holonomic = config, terms, phi_W, holonomic
        self.sensor = sensing_mod.Sensor(config, n, m, np.random.default_rng(np.random.SeedSequence([seed, 0x5E45])))
        self.est = None if config.velocity == "exact" else sensing_mod.estimator(config, q)
        self.accel = None  # the acceleration the controller expects, for the observer
        self.q_hat = self.v_hat = self.M = self.h = self.D = self.out = None

    def sense(self, q: np.ndarray, qdot: np.ndarray, Fh, z) -> tuple[State, GroupModel, Decomposition]:
        """Measures, estimates, and builds the controller's state and model from the estimates."""
        if self.config.velocity == "exact":
            q_hat, v_hat = q.copy(), qdot.copy()
        else:
            q_hat, v_hat = self.est.update(self.sensor.measure(q), self.accel)
        th = self.terms.evaluate(q_hat.ravel(), v_hat.ravel())
        Dh = Decomposition(th.M.copy(), None if th.Mdot is None else th.Mdot.copy(),
                           self.phi_W if self.holonomic else None)
        qL_h = np.einsum("iab,ib->a", self.phi_W, q_hat) if self.holonomic else average_position(th.M, q_hat)
        qa_h = np.vstack([qL_h[None], q_hat[:-1] - q_hat[1:]])
        self.q_hat, self.v_hat, self.M, self.h, self.D = q_hat, v_hat, th.M.copy(), th.h.copy(), Dh
        return (State(q=q_hat, qdot=v_hat, qa=qa_h, qa_dot=Dh.S(v_hat), z=z),
                GroupModel(Dh, self.h, v_hat, F_hat=None if Fh is None else Fh.copy()), Dh)

    def expect(self, T: np.ndarray, Fh) -> None:
        """The acceleration the controller expects under the forces T (n, m), for the observer."""
        rhs = T - self.h + (0.0 if Fh is None else Fh)
        self.accel = np.linalg.solve(self.M, rhs[..., None])[..., 0]


class PythonStage:
    """The law in Python, called as ``mjcb_control(model, data)`` at every integrator stage:
    decomposed coordinates qa, qa_dot (n, m) of the stage's state, the law at sample stages
    (every stage for continuous control), ctrl = T / gain on the actuated DOFs, and the
    boundary row into ``recorder`` (:class:`formation_mj.simulation.recorder.Recorder`)."""

    def __init__(self, plant, *, controller, params, refs, dist, clock: StepClock, recorder, hold: int,
                 sensing=None, seed: int = 0):
        layout, d = plant.layout, plant.data
        n, m = layout.n, layout.m
        self.plant, self.layout, self.controller, self.params = plant, layout, controller, params
        self.refs, self.dist, self.clock, self.rec, self.hold = refs, dist, clock, recorder, hold
        self.phi_W = plant.phi_W
        self.qpos, self.qvel, self.act, self.ctrl = d.qpos, d.qvel, d.act, d.ctrl  # views into d (d_ is d)
        self.q, self.qdot = self.qpos.reshape(n, m), self.qvel.reshape(n, m)
        self.Ta, self.T, self.qa, self.qa_dot = (np.zeros((n, m)) for _ in range(4))
        self.step_sums = StepSums(n, m)
        self.const_D = None
        self.act_idx = layout.act_adr.ravel()
        self.rows_ix = np.arange(n)[:, None]
        unactuated = np.ones((n, m), dtype=bool)  # DOFs without an actuator (under-actuated agents)
        unactuated[self.rows_ix, layout.act_dof] = False
        self.unactuated, self.check_unactuated = unactuated, bool(unactuated.any())
        self.sensed = None
        if sensing is not None:
            terms = plant.estimate if plant.estimate is not None else ModelTerms(plant.model, layout)
            self.sensed = SensedState(sensing, n=n, m=m, seed=seed, q=self.q, terms=terms, phi_W=plant.phi_W,
                                      holonomic=plant.holonomic)
            recorder.q_hat = np.zeros_like(recorder.q)
            recorder.qvel_hat = np.zeros_like(recorder.q)

    def _decompose(self, terms) -> Decomposition:
        # Constant inertia blocks give a constant S: build it once.
        if self.const_D is not None:
            return self.const_D
        D = Decomposition(terms.M, terms.Mdot, self.phi_W if self.plant.holonomic else None)
        if self.plant.constant_M:
            self.const_D = D
        return D

    def _coordinates(self, D: Decomposition) -> None:
        """qa = (q_L, q_j - q_{j+1}) and qa_dot = S qdot; the carried q_L integrates qdot_L."""
        q, qa = self.q, self.qa
        if self.plant.holonomic:
            np.einsum("iab,ib->a", self.phi_W, q, out=qa[0])
        else:
            qa[0] = self.act[self.layout.ql_act]
        np.subtract(q[:-1], q[1:], out=qa[1:])
        self.qa_dot[:] = D.S(self.qdot)
        self.ctrl[self.layout.ql_actuators] = self.qa_dot[0]

    def __call__(self, m_, d_) -> None:
        plant = self.plant
        terms = plant.plant_terms.read_from(d_) if plant.direct else plant.estimate.evaluate(self.qpos, self.qvel)
        D = self._decompose(terms)
        self._coordinates(D)
        step, boundary, row = self.clock.take_boundary()
        apply = self.hold == 0 or (boundary and step % self.hold == 0)
        t = d_.time
        # F(t) acts at every stage, whether or not the (held) control is recomputed here
        Fh = self.dist(step, t) if self.dist is not None else None
        if apply or row >= 0:
            ref = self.refs.at(step, t)
            out, Dc = self._law(t, ref, D, terms, Fh, apply)
            if apply:
                self._apply(out, Dc, Fh)
            if row >= 0:
                self._record(row, t, ref, out)
        if boundary:
            self.sum_boundary(t)

    def sum_boundary(self, t: float) -> None:
        """The step boundary at ``t`` into the run's :class:`StepSums` (T and T_a as a row records them)."""
        self.step_sums.add(t, self.T, self.Ta)

    def _law(self, t: float, ref: np.ndarray, D, terms, Fh, apply: bool):
        """The law's output and the decomposition it used (the held ones between sensor samples)."""
        z = self.act[self.layout.z_act] if self.plant.n_z else None
        if self.sensed is None:
            x = State(q=self.q, qdot=self.qdot, qa=self.qa, qa_dot=self.qa_dot, z=z)
            return self.controller.compute(t, x, ref, GroupModel(D, terms.h, self.qdot, F_hat=Fh), self.params), D
        if apply:
            x, gm, Dc = self.sensed.sense(self.q, self.qdot, Fh, None if z is None else z.copy())
            self.sensed.out = self.controller.compute(t, x, ref, gm, self.params)
            return self.sensed.out, Dc
        return self.sensed.out, self.sensed.D

    def _apply(self, out, Dc: Decomposition, Fh) -> None:
        """T (n, m) and T_a from the law's output; ctrl = T / gain on the actuated DOFs."""
        layout, T = self.layout, self.T
        if self.plant.n_z:
            self.ctrl[layout.z_actuators] = out.zdot
        if out.Ta is not None:
            self.Ta[:] = out.Ta
            T[:] = Dc.S_T(out.Ta)
        else:  # a per-agent law: log its forces in decomposed coordinates too
            if self.check_unactuated and np.any(out.T[self.unactuated] != 0):
                raise ValueError(f"controller {self.controller.NAME}: joint forces on DOFs without an "
                                 "actuator (an under-actuated law must put them on actuated DOFs only)")
            T[:] = out.T
            self.Ta[:] = Dc.S_inv_T(out.T)
        rows = self.rows_ix
        self.ctrl[self.act_idx] = (T[rows, layout.act_dof] / layout.ctrl_gain[rows, layout.act_dof]).ravel()
        if self.sensed is not None:
            self.sensed.expect(T, Fh)

    def _record(self, row: int, t: float, ref: np.ndarray, out) -> None:
        sensed, n = self.sensed, self.layout.n
        self.rec.record(row, t=t, q=self.q, qdot=self.qdot, qa=self.qa, ref=ref, qa_dot=self.qa_dot, Ta=self.Ta,
                        T=self.T, u=self.ctrl[self.act_idx].reshape(n, -1), V=out.V,
                        z=self.act[self.layout.z_act] if self.plant.n_z else None, s=out.s,
                        q_hat=None if sensed is None else sensed.q_hat, v_hat=None if sensed is None else sensed.v_hat)


class KernelStage:
    """A law of :mod:`formation_mj.simulation._kernels` (computed torque, sliding mode) as the kernel's
    tables and the Python callback that calls its compiled ``stage`` kernel.

    Tables: P (5, n, m) the law's four gain arrays and the ctrl gains; IX (2, n, m) actuator
    ids and DOFs; JX (2, m) the q_L activations (or 0..m-1: q_L read from ``qL_pos``) and
    actuators; PH (2, n, m, m) phi and phidot; OUT (14, n, m) T_a, T, qa, qa_dot, s and the
    diagonal-inertia rows; ``switching`` carries the law's flags (+10 diagonal inertia, +20
    ctrl = T, +40 uniform E gains)."""

    def __init__(self, plant, fast: tuple, *, refs, dist, clock: StepClock, recorder, hold: int):
        _kernels.warm_up()  # one-time compilation is not part of the run's wall time
        layout, d = plant.layout, plant.data
        n, m = layout.n, layout.m
        self.plant, self.refs, self.dist, self.clock, self.rec, self.hold = plant, refs, dist, clock, recorder, hold
        self.law, p1, p2, p3, p4, self.switching, self.bl = fast
        self.Ms_inv = np.empty((m, m))
        self.phi_work = np.zeros((2, m, m))  # phi_of's and phidot_of's scratch (no allocation per stage)
        self.no_mdot = np.zeros((1, 1, 1))
        self.qpos, self.qvel, self.act, self.ctrl = d.qpos, d.qvel, d.act, d.ctrl  # views into d (d_ is d)
        self.q, self.qdot = self.qpos.reshape(n, m), self.qvel.reshape(n, m)
        self.bias, self.passive = d.qfrc_bias.reshape(n, m), d.qfrc_passive.reshape(n, m)
        self.minus_buf = np.zeros((n, m))
        self.P = np.stack([p1, p2, p3, p4, layout.ctrl_gain])
        self.IX = np.stack([layout.act_adr, layout.act_dof])
        self.JX = np.stack([layout.ql_act, layout.ql_actuators])
        self.PH = np.zeros((2, n, m, m))
        self.OUT = np.zeros((14, n, m))
        self.step_sums = StepSums(n, m)
        self.phi_W = plant.phi_W
        self.M_const = self._weights(plant)
        # Mdot only where the law reads it (sliding mode's Mdot_a, the report's phidot): with the
        # exact model and no Mdot, M(q) is read from the stage's own plant data, which holds it
        self.need_mdot = not plant.constant_M and (self.law == _kernels.SMC or not plant.holonomic)
        self.reads_plant = plant.exact and not plant.constant_M and not self.need_mdot
        self.M_buf = np.zeros((n, m, m))
        self._flags(plant, p1, p2)

    def _weights(self, plant) -> np.ndarray:
        """phi (PH[0]) for constant inertia, the holonomic decomposition's q_L table; returns
        the constant inertia blocks (n, m, m) the exact-model law reads."""
        m = plant.layout.m
        if plant.constant_M:
            _kernels.phi_of(plant.M0, self.PH[0], self.Ms_inv, self.phi_work)
            self.phi_W = self.PH[0].copy()  # the phi the law uses, bit for bit
        if plant.holonomic:  # constant S: phi fixed, phidot = 0; q_L = sum phi_i q_i read from qL_pos
            self.PH[0] = self.phi_W
            self.JX = np.stack([np.arange(m), plant.layout.ql_actuators])
            self.qL_pos = np.zeros(m)
        return plant.M0.copy()

    def _flags(self, plant, p1: np.ndarray, p2: np.ndarray) -> None:
        """The kernels' shortcuts for diagonal inertia blocks (point masses), ctrl = T and uniform E gains."""
        layout, M_const = plant.layout, self.M_const
        n, m = layout.n, layout.m
        offdiag = M_const * (1.0 - np.eye(m))
        if not (plant.constant_M and not offdiag.any()):
            return
        self.switching += 10  # the kernels' flag for diagonal inertia blocks (point masses)
        self.OUT[12] = np.diagonal(self.PH[0], axis1=1, axis2=2)
        self.OUT[13] = np.diagonal(M_const, axis1=1, axis2=2)
        identity = (np.array_equal(layout.act_adr, np.arange(n * m).reshape(n, m))
                    and np.array_equal(layout.act_dof, np.broadcast_to(np.arange(m), (n, m)))
                    and np.all(layout.ctrl_gain == 1.0))
        if identity:
            self.switching += 20  # and ctrl = T (actuator k of agent i on its DOF k, unit gain)
        if n > 1 and self.law == _kernels.CT and (p1[1:] == p1[1]).all() and (p2[1:] == p2[1]).all():
            self.switching += 40  # and every E row has row 1's gains

    def _terms(self):
        """(h or bias, the term the law subtracts or None, M, Mdot) at the stage's state."""
        plant, PH = self.plant, self.PH
        if plant.direct:
            return self.bias, self.passive, self.M_const, self.no_mdot
        if self.reads_plant:
            return self.bias, self.passive, plant.layout.M_blocks(plant.data, out=self.M_buf), self.no_mdot
        terms = plant.estimate.evaluate(self.qpos, self.qvel)
        M = terms.M
        Mdot = terms.Mdot if self.need_mdot else self.no_mdot
        if not (plant.constant_M or plant.holonomic):
            _kernels.phi_of(M, PH[0], self.Ms_inv, self.phi_work)
            if terms.Mdot is not None:
                _kernels.phidot_of(M, Mdot, PH[0], self.Ms_inv, PH[1], self.phi_work)
        return terms.h, None, M, Mdot

    def __call__(self, m_, d_) -> None:
        h_or_bias, minus, M, Mdot = self._terms()
        step, boundary, row = self.clock.take_boundary()
        t = d_.time
        if self.dist is not None:
            Fh = self.dist(step, t)
            if Fh is not None:  # the law subtracts F^: fold it into the "minus" term
                if minus is None:
                    minus = Fh
                else:
                    minus = np.add(minus, Fh, out=self.minus_buf)
        hold = self.hold
        apply = hold == 0 or (boundary and step % hold == 0)
        holonomic = self.plant.holonomic
        if holonomic:
            _kernels.average_of(self.phi_W, self.q, self.qL_pos)
        # (T stored and T_a formed at every boundary, as the compiled callback does: the step sums)
        _kernels.stage(self.law, self.switching, Mdot is not self.no_mdot, apply, (apply and hold > 0) or boundary,
                       row, t, self.bl, self.q, self.qdot, self.qL_pos if holonomic else self.act, self.ctrl, h_or_bias,
                       minus, M, Mdot, self.refs.at(step, t), self.P, self.IX, self.JX, self.PH, self.OUT,
                       self.rec.block, self.rec.scalars)
        if boundary:
            self.step_sums.add(t, self.OUT[1], self.OUT[0])
