"""Runs with sensing on the compiled control path.

For constant-inertia agents, and configuration-dependent ones (either decomposition), under
a law with a kernel, the stage is the kernel stage of
:mod:`formation_mj.simulation.sensed_stage`: the boundary of each step is compiled as well, and
:class:`SensedClock` hands whole chunks of steps to its compiled step loop. What follows is
the general scheme, and what every other sensed run does (the numpy stage at each boundary).

With a ``[sensing]`` section the law is a digital controller: it runs once per sensor sample,
at the boundary of every ``hold``-th step, on the estimates of :class:`~formation_mj.simulation.law_stage.SensedState`,
and its output is held in between. What changes at every integrator stage is only

* the ctrl of the q_L integrators, qdot_L = (S qdot)_L of the stage's own (true) velocities, and
* the disturbance F(t) written to ``qfrc_applied``.

So the run takes the compiled callback (:mod:`formation_mj.simulation._native`) for the integrator
stages, with a context whose law is never applied (``hold`` > 0 and no boundary flag): it
writes those two and nothing else, from the same reference and disturbance tables (its own
callback family, ``_kernels.SENSED_STAGES``, compiles nothing else). The
boundary of each step, where the Python callback would sense, estimate, run the law and
record the row, is taken by the very same :class:`~formation_mj.simulation.law_stage.PythonStage`,
called by the step loop just before ``mj_step`` on the state that step starts from (the state
MuJoCo's first forward pass sees). The sensor, the estimators and the law stay the numpy
reference, so the recorded arrays are those of the Python callback, bit for bit; the run
costs one Python call per step instead of one per integrator stage (four with RK4).

Bit-identity needs the compiled qdot_L to sum in numpy's order: :func:`probe` checks it on
this run's own weights before the run (``einsum`` is numpy's, its order an implementation
detail), and the run keeps the Python callback, with the reason, when it does not hold.
Configuration-dependent agents under the integrated decomposition need phi(q) of the stage's
state: on the kernel stage the compiled callback evaluates the estimate model there and forms it
with the kernels the stage itself calls (:func:`context`); with the numpy stage (phi(q) at every
stage a numpy solve) the run keeps the Python callback.
"""

from __future__ import annotations

import numpy as np

from . import _kernels, _native
from ..compile_notice import compiling
from .law_stage import PythonStage


def gap(plant, part=None) -> str | None:
    """Why a sensed run on ``plant`` with the law stage ``part`` cannot take the compiled
    callback (one line), or None."""
    if not (plant.constant_M or plant.holonomic or hasattr(part, "steps")):
        return ("runs with sensing of configuration-dependent agents under the integrated decomposition use the "
                "Python callback (phi(q) at every stage is numpy's)")
    return None


def weights(part: PythonStage, plant) -> np.ndarray:
    """(n, m, m) the phi the Python stage's S uses at every stage (its constant decomposition,
    formed here as its first stage forms it, or the holonomic phi_W)."""
    if hasattr(part, "phi"):  # the kernel stage (simulation.sensed_stage): its kernel phi
        return part.phi
    if plant.holonomic:
        return part.phi_W
    terms = plant.plant_terms.read_from(plant.data) if plant.direct else plant.estimate.evaluate(part.qpos, part.qvel)
    return part._decompose(terms).phi


def context(part: PythonStage, plant, *, refs, dist, hold: int) -> tuple[np.ndarray, dict]:
    """The compiled callback's context for the integrator stages of a sensed run (see the
    module docstring) and the arrays it points into (kept alive by the caller)."""
    _native.warm_up()
    layout, d = plant.layout, plant.data
    n, m = layout.n, layout.m
    PH = np.zeros((2, n, m, m))
    PH[0] = weights(part, plant)
    z = np.zeros((n, m))
    keep = dict(qpos=part.qpos, qvel=part.qvel, act=part.act, ctrl=part.ctrl, bias=z, passive=z.copy(),
                M=np.zeros((n, m, m)), nomdot=np.zeros((1, 1, 1)), T0=refs.T0, TH=refs.TH, R0=refs.R0, RH=refs.RH,
                P=np.ones((5, n, m)), IX=np.zeros((2, n, m), dtype=np.int64),
                JX=np.stack([layout.ql_act, layout.ql_actuators]).astype(np.int64), PH=PH,
                OUT=np.zeros((14, n, m)), REC=np.zeros((3, 1, n, m)), RS=np.zeros((2 + 2 * m, 1)),
                F=np.array([1.0, dist.belief if dist is not None else 0.0]))
    # law CT with no flags (its general pass 1 forms qdot_L); it is never applied: hold > 0 and
    # the boundary flag is never set (the step loop takes the boundary in Python)
    scalars = dict(n=n, m=m, law=_kernels.CT, switching=0, hold=max(1, hold), base=-(refs.chunk + 1),
                   chunk=refs.chunk, K=3, N=1)
    if dist is not None:
        keep.update(D0=dist.table.R0, DH=dist.table.RH, applied=d.qfrc_applied, mbuf=np.zeros((n, m)),
                    hbuf=np.zeros((n, m)))
    if not (plant.constant_M or plant.holonomic):
        _stage_inertia(plant, keep, scalars)
    return _native.context(keep, scalars, d), keep


def _stage_inertia(plant, keep: dict, scalars: dict) -> None:
    """The integrated decomposition's phi(q) at every stage (kernel stage only, see :func:`gap`):
    the callback evaluates the estimate model at the stage's state (mj_fwdPosition,
    mj_fwdVelocity) and forms phi = Ms^-1 M_i from its sparse M into PH[0], as
    :func:`formation_mj.simulation._sensing_kernels.stage_phi` does (no Mdot: qdot_L reads phi only)."""
    est, (n, m) = plant.estimate, (plant.layout.n, plant.layout.m)
    ed = est.data
    arrays, more = _native.inertia_context(layout=est.layout, data=ed, M=np.zeros((n, m, m)), PH=keep["PH"],
                                           Ms_inv=np.zeros((m, m)), evaluated=True, holonomic=False, mdot_fns=None,
                                           qL_pos=None)
    keep.update(arrays, eqpos=ed.qpos, eqvel=ed.qvel, bias=ed.qfrc_bias, passive=ed.qfrc_passive)
    scalars.update(more, efp=_native.function_address("mj_fwdPosition"), efv=_native.function_address("mj_fwdVelocity"),
                   em=est.model._address, ed=ed._address)


def _einsum_rate(phi: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    return np.einsum("iab,ib->a", phi, qdot)


def probe(C: np.ndarray, plant, phi: np.ndarray, *, refs, dist, tries: int = 16, rate=_einsum_rate) -> str | None:
    """Runs the compiled callback on the plant's data at t = 0 for ``tries`` velocities (the
    initial one and seeded random ones of its scale) and compares the q_L ctrl it writes with
    numpy's (S qdot)_L; the data is restored. None when every one is equal bit for bit, else the reason."""
    control, why = _native.callback(C, sensed=True)
    if control is None:
        return why
    d, layout = plant.data, plant.layout
    n, m = layout.n, layout.m
    saved = (d.qvel.copy(), d.ctrl.copy(), d.qfrc_applied.copy(), d.time)
    refs.load(0)
    if dist is not None:
        dist.table.load(0)
    C[_native.S["base"]], C[_native.S["step"]], C[_native.S["boundary"]] = 0, 0, 0
    rng = np.random.default_rng(0x5E45)
    scale = max(1.0, float(np.abs(saved[0]).max()))
    try:
        _native.install_context(C)
        for k in range(tries):
            v = saved[0].reshape(n, m) if k == 0 else rng.standard_normal((n, m)) * scale
            d.qvel[:] = v.ravel()
            d.time = refs.T0[0]
            control.ctypes(plant.model._address, d._address)
            want = rate(phi, d.qvel.reshape(n, m))
            if C[_native.S["miss"]] or not np.array_equal(d.ctrl[layout.ql_actuators], want):
                return ("runs with sensing use the Python callback: the compiled qdot_L does not sum in numpy's "
                        f"order here (n = {n}, m = {m})")
    finally:
        _native.install_context(None)
        d.qvel[:], d.ctrl[:], d.qfrc_applied[:], d.time = saved
        C[_native.S["base"]], C[_native.S["miss"]] = -(refs.chunk + 1), 0
    return None


class SensedClock(_native.NativeClock):
    """The step clock of a sensed run on the compiled callback: before each step it sets the
    callback's context (step, no boundary, the reference and disturbance chunk) and then takes
    the step's boundary with the Python stage ``part`` itself (sensing, the law at sample
    steps, the recorded row); a step that is neither a sample nor recorded is left to the
    compiled stages alone. ``keep``: the arrays C points into."""

    steps_in_python = True  # the step loop calls before_step for every step (no compiled loop)

    def __init__(self, C: np.ndarray, part: PythonStage, refs, dist, *, keep: dict):
        super().__init__(C, refs, dist, keep=keep)
        self.part = part
        self.model, self.data, self.hold = part.plant.model, part.plant.data, part.hold
        # the kernel stage (simulation.sensed_stage) takes whole chunks of steps in compiled code
        self.steps_in_python = not hasattr(part, "steps")
        self.no_dist = np.zeros((1,) + part.q.shape)
        if not self.steps_in_python:
            self._warm_up()

    def _warm_up(self) -> None:
        """Compiles (or loads) the kernel stage's step loop for the types the step loop passes
        (no step is taken: k0 = k1)."""
        loop = _native.loop_layout(self.data)
        if loop is None:
            return
        d = self.data
        with compiling("the sensed step loop"):
            self.step_loop(loop["fn"], self.model._address, d._address, self.context, 0, 0, 1, d.qpos, d.qvel, d.act,
                           1e8, loop["ints"], np.zeros(1, dtype=np.int64), 0, -1)

    def before_step(self, k: int, row: int) -> None:
        super().before_step(k, row)
        C, slot = self.context, _native.S
        C[slot["boundary"]] = 0  # the compiled stages take no boundary: the Python stage below does
        C[slot["row"]] = -1
        self.part.clock.before_step(k, row)
        if row >= 0 or k % self.hold == 0:  # else the Python stage would do what the compiled one does
            self.part(self.model, self.data)  # the boundary: MuJoCo's first forward pass sees this very state
        else:  # (but for the held T, T_a in the step sums)
            self.part.sum_boundary(self.data.time)

    def step_loop(self, *args) -> int:
        """The compiled step loop of :func:`formation_mj.simulation._kernels.step_loop` (same arguments
        and result) with each step's boundary in the kernel stage's compiled code."""
        D0 = self.dist.table.R0 if self.dist is not None else self.no_dist
        return self.part.steps(args, int(self.context[_native.S["base"]]), self.refs.T0, self.refs.R0, D0)
