"""The simulation runner: plant (MuJoCo) and controller in a loop, recorded at step boundaries.

:func:`simulate` assembles a run from its parts, each a module with a narrow interface:

* the plant (:mod:`formation_mj.simulation.plant`): the model and layout, the data at t = 0, the timing;
* reference and disturbance sources (:mod:`formation_mj.simulation.sources`): q_a^d and F sampled ahead;
* the law stage (:mod:`formation_mj.simulation.law_stage`): the plain-numpy law (with the sensor and
  estimator) or the tables of a compiled kernel law; the compiled C callback
  (:mod:`formation_mj.simulation._native`) is assembled from the same tables (:func:`_native_context`);
* the recorder (:mod:`formation_mj.simulation.recorder`): the :class:`Result` arrays;
* one step loop (:mod:`formation_mj.simulation.step_loop`).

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
comes from one extra forward pass after the loop. Every boundary, recorded or not (``log_every``),
is also added to the law stage's step sums (effort, TV(T), TV(T_a): ``Result.step_sums``).
"""

from __future__ import annotations

import sys
import time as _time

import mujoco
import numpy as np

from . import _kernels, _native, sensed_path, sensed_stage
from .applied import Applied
from . import plant as plant_mod
from ..model.builder import Layout
from .law_stage import KernelStage, PythonStage, StepClock
from .recorder import Derivation, KernelRecorder, Physical, Recorder, Result
from .sources import DisturbanceSource, ReferenceTable
from .step_loop import StepLoop, bounded_memory as _bounded_memory
from ..model.terms import ModelTerms
from ..mujoco_warnings import distinct

_ReferenceTable = ReferenceTable  # (the name tests patch: one class)


def simulate(model: mujoco.MjModel, layout: Layout, *, controller, params, reference,
             estimate: ModelTerms | None, q0: np.ndarray, v0: np.ndarray, duration: float,
             control: str = "continuous", control_period: float | None = None,
             progress=None, catch_interrupt: bool = False, log_every: int = 1,
             native: bool = True, disturbances=None, disturbance_belief: float = 0.0, sensing=None,
             seed: int = 0, decomposition: str = "holonomic", data: mujoco.MjData | None = None) -> Result:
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
        log_every: record every k-th step boundary only (it must divide the step count);
            the control still runs at every stage.
        disturbances: optional :class:`~formation_mj.maths.disturbances.Disturbances`, applied at
            every stage through ``qfrc_applied``; the controller is told F^ =
            ``disturbance_belief`` * F.
        sensing: optional :class:`~formation_mj.maths.sensing.SensingConfig`: the law then runs at
            the sensor rate on estimated states (see :mod:`formation_mj.maths.sensing`); ``seed``
            seeds the sensor noise.
        decomposition: for configuration-dependent agents, ``"holonomic"`` (constant
            phi_i = W_s^-1 W_i with W_i the controller's inertia blocks at the initial state;
            q_L = sum phi_i q_i) or ``"integrated"`` (the report's S(q), q_L integrated from
            qdot_L); see :mod:`formation_mj.maths.decomposition`. Constant-inertia agents have one
            decomposition and ignore it.
        data: an MjData of ``model`` to run in, reset first (a new one when None; the run is the
            same either way, and making one costs ~1.5 ms in the bindings). The Result keeps none of it.
        native: allow the compiled C callback (:mod:`formation_mj.simulation._native`) where it applies
            (a kernel law, the exact model or an estimate whose forward pass needs bounded
            memory; configuration-dependent inertia too; disturbances are read from a table
            sampled in the reference's chunks; with sensing, any law: the integrator stages
            compiled, each step's boundary in the Python stage, see
            :mod:`formation_mj.simulation.sensed_path`, or, under a kernel law (fully actuated
            agents, constant or configuration-dependent inertia), in compiled kernels shared
            with the Python callback,
            :mod:`formation_mj.simulation.sensed_stage`); the results are the same as the Python
            callback's, bit for bit.

    Returns:
        A :class:`Result`.
    """
    options = dict(locals())  # the arguments, for a repeated run
    for k in ("model", "layout", "native"):
        del options[k]
    timing = plant_mod.timing(model, duration=duration, control=control, control_period=control_period,
                              sensing=sensing)
    plant_mod.check_decomposition(decomposition)
    n_z = plant_mod.check_states(controller, params, layout)
    timing = plant_mod.check_log_every(timing, log_every)
    plant = plant_mod.start(model, layout, q0=q0, v0=v0, estimate=estimate, decomposition=decomposition,
                            controller=controller, params=params, n_z=n_z, data=data)
    n, m = layout.n, layout.m
    refs = _ReferenceTable(reference, timing.dt, timing.nsteps, (3, n, m))
    refs.keep_rows(timing.log_every, timing.rows)  # (a small run's q_a^d rows, for its derived errors)
    dist = (DisturbanceSource(disturbances, belief=disturbance_belief, refs=refs, data=plant.data,
                              nsteps=timing.nsteps, n=n, m=m) if disturbances else None)
    stage = _law_stage(plant, timing, controller=controller, params=params, refs=refs, dist=dist, native=native,
                       sensing=sensing, seed=seed)
    loop = StepLoop(model, plant.data, layout=layout, timing=timing, times=refs.times, clock=stage.clock,
                    callback=stage.callback, scalars=stage.rec.scalars, progress=progress,
                    catch_interrupt=catch_interrupt).run()
    C = stage.clock.context
    if C is not None and C[_native.S["miss"]] and loop.diverged is None:
        # A stage time outside the reference table (not seen with MuJoCo's integrators): the
        # native callback left the ctrl untouched there, so redo the run on the Python path.
        result = simulate(model, layout, native=False, **options)
        result.control_path_reason = "a stage time outside the reference table: the run was repeated in Python"
        return result
    return _result(stage, loop, plant, refs, dist, reference=reference, timing=timing, progress=progress)


class _Stage:
    """The law stage as the loop sees it: ``callback`` (mjcb_control), ``clock``, the recorder
    ``rec``, ``gap`` (why the compiled callback does not run, or None) and the part itself."""

    def __init__(self, part, *, callback, clock, gap):
        self.part, self.callback, self.clock, self.gap = part, callback, clock, gap
        self.rec, self.phi_W = part.rec, part.phi_W


def _law_stage(plant, timing, *, controller, params, refs, dist, native: bool, sensing, seed: int) -> _Stage:
    """The law stage: a compiled kernel law (the compiled C callback where it applies, else the
    kernel's Python callback) or the plain-numpy law."""
    layout = plant.layout
    n, m = layout.n, layout.m
    sliding = controller.NAME == "sliding_mode"
    fast = (None if sensing is not None or layout.n_act not in (None, m) or plant.n_z
            else _fast_law(controller, params))
    clock = StepClock()
    if fast is None:
        rec = Recorder(timing.rows, n, m, sliding, layout.n_act)
        if plant.n_z:
            rec.z = np.zeros((timing.rows, plant.n_z))
        part, hybrid = None, None
        if sensing is not None:  # the sensor, estimator and law on kernels (simulation.sensed_stage)
            part, hybrid = _sensed_kernel_part(plant, timing, controller=controller, params=params, refs=refs,
                                               dist=dist, clock=clock, recorder=rec, sensing=sensing, seed=seed)
        if part is None:
            part = PythonStage(plant, controller=controller, params=params, refs=refs, dist=dist, clock=clock,
                               recorder=rec, hold=timing.hold, sensing=sensing, seed=seed)
        sensed = None if sensing is None else sensed_path.gap(plant, part)
        gap = _compiled_gap(native=native, fast=sensing is not None, sensing=sensed,
                            underactuated=layout.n_act not in (None, m), law=controller.NAME)
        if sensing is not None and gap is None:  # the integrator stages compiled (simulation.sensed_path)
            return _sensed_stage(part, plant, refs=refs, dist=dist, hold=timing.hold, why=hybrid)
        return _Stage(part, callback=part, clock=clock, gap=_numpy_note(gap, hybrid))
    rec = KernelRecorder(timing.rows, n, m, sliding, eager_ua=not plant.constant_M)
    part = KernelStage(plant, fast, refs=refs, dist=dist, clock=clock, recorder=rec, hold=timing.hold)
    # The native callback evaluates an estimate model itself (mj_fwdPosition and
    # mj_fwdVelocity called from compiled code, as ModelTerms.evaluate does through the
    # bindings; mj_comVel + mj_rne for Mdot by polarisation where the law reads it) where that
    # model's memory use is bounded by its structure (no MuJoCo error can arise there; see
    # formation_mj.simulation.step_loop), and where the estimate is a plain ModelTerms (a subclass or an
    # instance may override evaluate). The kernel's h = bias - passive is then computed from
    # the estimate's own arrays. The exact model of configuration-dependent agents without
    # Mdot reads M(q) from the plant's own data (``part.reads_plant``): nothing is evaluated.
    evaluated = not (plant.direct or part.reads_plant)
    est_fns, why = (_estimate_functions(plant.estimate, plant.model, n * m, part.need_mdot) if evaluated
                    else (None, None))
    gap = _compiled_gap(native=native, fast=True, direct=not evaluated, est_fns=est_fns, reason=why)
    if gap is None:
        ok, gap = _native.available(plant.model, plant.data)
        if not ok:
            _warn_fallback(gap)
    if gap is None:
        C, keep = _native_context(part, plant, refs=refs, dist=dist, hold=timing.hold, est_fns=est_fns)
        control, gap = _native.callback(C)  # (the callback of C's law family)
        if control is not None:
            return _Stage(part, callback=control.ctypes, clock=_native.NativeClock(C, refs, dist, keep=keep), gap=None)
        _warn_fallback(gap)
    _kernels.warm_up_stage()  # the kernel's Python callback
    return _Stage(part, callback=part, clock=clock, gap=gap)


def _sensed_kernel_part(plant, timing, *, controller, params, refs, dist, clock, recorder, sensing, seed):
    """(the kernel stage of a sensed run, None) where :func:`formation_mj.simulation.sensed_stage.gap`
    allows it, else (None, its reason: why the sensor, estimator and law are numpy's)."""
    fast = _fast_law(controller, params)
    terms = plant.estimate if plant.estimate is not None else ModelTerms(plant.model, plant.layout)
    why = sensed_stage.gap(plant, fast, terms)
    if why is not None:
        return None, why
    return sensed_stage.SensedKernelStage(plant, fast, terms=terms, refs=refs, dist=dist, clock=clock,
                                          recorder=recorder, hold=timing.hold, sensing=sensing, seed=seed), None


def _sensed_stage(part: PythonStage, plant, *, refs, dist, hold: int, why: str | None = None) -> _Stage:
    """A sensed run's stage: the compiled callback for the integrator stages and the Python
    stage ``part`` at each step's boundary (:mod:`formation_mj.simulation.sensed_path`), or ``part``
    alone with the reason when the compiled callback is unavailable or would not be bit-identical.
    ``why``: why ``part`` is the numpy stage, not the kernel one (None: it is the kernel stage)."""
    ok, gap = _native.available(plant.model, plant.data)
    if not ok:
        _warn_fallback(gap)
        return _Stage(part, callback=part, clock=part.clock, gap=_numpy_note(gap, why))
    C, keep = sensed_path.context(part, plant, refs=refs, dist=dist, hold=hold)
    gap = sensed_path.probe(C, plant, keep["PH"][0], refs=refs, dist=dist,
                            rate=getattr(part, "rate", sensed_path._einsum_rate))
    if gap is not None:
        return _Stage(part, callback=part, clock=part.clock, gap=_numpy_note(gap, why))
    reason = (None if why is None else
              f"the sensor, estimator and law run in Python at each sample ({why}); the stages between are compiled")
    return _Stage(part, callback=_native.callback(C, sensed=True)[0].ctypes,
                  clock=sensed_path.SensedClock(C, part, refs, dist, keep=keep),
                  gap=reason)


def _numpy_note(reason: str | None, why: str | None) -> str | None:
    """The one-line ``reason`` a sensed run took the Python callback, with ``why`` its sensor,
    estimator and law are the numpy ones (None: the kernels ran them)."""
    return reason if reason is None or why is None else f"{reason} (and the sensor, estimator and law are numpy's: {why})"


def _native_context(part: KernelStage, plant, *, refs, dist, hold: int, est_fns) -> tuple[np.ndarray, dict]:
    """The compiled callback's context C (:func:`formation_mj.simulation._native.context`): the arrays of
    the kernel stage ``part`` (its tables, the state and ctrl views, the reference and
    disturbance tables, the recorder's blocks) and the run's scalars. Returns (C, the arrays
    C points into: the caller keeps them alive while C is installed)."""
    _native.warm_up()
    d, estimate, rec = plant.data, plant.estimate, part.rec
    evaluated = not (plant.direct or part.reads_plant)
    n, m = plant.layout.n, plant.layout.m
    chunk = refs.chunk
    F = np.array([part.bl, dist.belief if dist is not None else 0.0])
    terms_data = estimate.data if evaluated else d
    keep = dict(qpos=part.qpos, qvel=part.qvel, act=part.act, ctrl=part.ctrl, bias=terms_data.qfrc_bias,
                passive=terms_data.qfrc_passive, M=part.M_const, nomdot=part.no_mdot, T0=refs.T0, TH=refs.TH,
                R0=refs.R0, RH=refs.RH, P=part.P, IX=part.IX, JX=part.JX, PH=part.PH, OUT=part.OUT, REC=rec.block,
                RS=rec.scalars, F=F, sums=part.step_sums.sums, sumsprev=part.step_sums.prev)
    scalars = dict(n=n, m=m, law=part.law, switching=part.switching, hold=hold, base=-(chunk + 1), chunk=chunk,
                   K=rec.block.shape[0], N=rec.block.shape[1])
    if evaluated:
        keep.update(eqpos=estimate.data.qpos, eqvel=estimate.data.qvel)
        scalars.update(efp=est_fns[0], efv=est_fns[1], em=estimate.model._address, ed=estimate.data._address)
    if not plant.constant_M or plant.holonomic:  # (holonomic with a constant-inertia estimate: q_L = sum phi_i q_i)
        arrays, more = _native.inertia_context(
            layout=estimate.layout if evaluated else plant.layout, data=estimate.data if evaluated else d,
            M=part.M_buf, PH=part.PH, Ms_inv=part.Ms_inv, evaluated=evaluated, holonomic=plant.holonomic,
            mdot_fns=est_fns[2:] if part.need_mdot else None, qL_pos=part.qL_pos if plant.holonomic else None)
        keep.update(arrays)
        scalars.update(more)
    if dist is not None:  # the disturbance table has the reference's chunks and times: one index for both
        keep.update(D0=dist.table.R0, DH=dist.table.RH, applied=d.qfrc_applied, mbuf=np.zeros((n, m)),
                    hbuf=np.zeros((n, m)))
    return _native.context(keep, scalars, d), keep


def _result(stage: _Stage, loop: StepLoop, plant, refs, dist, *, reference, timing, progress) -> Result:
    """The run's :class:`Result` from the recorder's rows and the loop's outcome."""
    if isinstance(stage.part, KernelStage):
        derive = Derivation(reference=reference, times=refs.times, chunk=refs.chunk, log_every=timing.log_every,
                            kept=refs.kept,
                            scalars=stage.rec.scalars, m=plant.layout.m,
                            phi=stage.part.PH[0].copy() if plant.constant_M else None,
                            act_dof=plant.layout.act_dof, ctrl_gain=plant.layout.ctrl_gain)
    else:
        derive = None
    result = stage.rec.result(loop.rows, Physical(derive, phi=_physical_phi(stage, plant), reference=reference,
                                                  times=refs.times, chunk=refs.chunk, log_every=timing.log_every,
                                                  applied=Applied(model=plant.model, layout=plant.layout)))
    if dist is not None:
        result.F = dist.disturbances.sample(result.t)
    result.collisions = loop.collisions
    result.mujoco_warnings = distinct(plant.warnings + tuple(loop.notes))
    result.diverged = loop.diverged
    result.interrupted = loop.interrupted
    result.log_every = timing.log_every
    result.step_sums = _step_sums(stage, loop, timing)
    result.control_path = "python" if stage.clock.context is None else "compiled"
    result.control_path_reason = stage.gap
    result.wall_time = _time.perf_counter() - loop.start
    if progress is not None:
        stopped = loop.diverged is not None or loop.interrupted is not None  # (then the steps done)
        progress((loop.rows - 1) * timing.log_every if stopped else timing.nsteps, timing.nsteps)
    return result


def _step_sums(stage: _Stage, loop: StepLoop, timing) -> dict | None:
    """The run's step sums (:class:`formation_mj.simulation.law_stage.StepSums`) up to the last
    step boundary the run reports (:attr:`Result.step_sums`): the end of the run, the step a
    divergence was found after (its start is the last valid state), or for Ctrl-C the start of
    the step it stopped in (the rows' "steps before it are complete"). The law stage may have
    added one boundary more (Ctrl-C after it); then the sums before it. None where they do not
    reach that boundary (Ctrl-C before the first one)."""
    K = _kernels
    step = stage.clock.step_now()
    last = step if loop.diverged is not None else max(0, step - 1) if loop.interrupted is not None else timing.nsteps
    S = stage.part.step_sums.sums
    count = int(S[K.SUMS_COUNT])
    if count == last + 1:
        effort, tv, tv_a, t1 = S[K.SUMS_EFFORT], S[K.SUMS_TV], S[K.SUMS_TVA], S[K.SUMS_T1]
    elif count == last + 2:
        effort, tv, tv_a, t1 = S[K.SUMS_BEFORE:K.SUMS_BEFORE + 4]
    else:
        return None
    return {"control_effort": float(effort), "total_variation_T": float(tv), "total_variation_Ta": float(tv_a),
            "t0": float(S[K.SUMS_T0]), "t1": float(t1), "steps": int(last)}


def _physical_phi(stage: _Stage, plant) -> np.ndarray:
    """(n, m, m) the weights of the run's q^d = S_W^-1 q_a^d: those of the plant's true inertia
    blocks at the initial state, whatever the controller believes (where the agents should be is
    the scenario's, not the estimate's), formed as the exact-model run of the same scenario forms
    them, so that its q^d and a wrong-estimate run's are the same bits. With the exact model they
    are the law's own (the kernel stage's phi_of of constant blocks, else weights_phi)."""
    if plant.exact:
        return stage.phi_W
    if isinstance(stage.part, KernelStage) and plant.layout.constant_inertia:
        m = plant.layout.m
        phi = np.zeros_like(plant.M0_plant)
        _kernels.phi_of(plant.M0_plant, phi, np.empty((m, m)), np.zeros((2, m, m)))
        return phi
    return plant.phi_plant


def _estimate_functions(estimate, model, nv, mdot=False):
    """((mj_fwdPosition, mj_fwdVelocity, mj_rne, mj_comVel) addresses (the last two 0 unless
    ``mdot``), None) when the compiled callback can evaluate ``estimate`` itself (a plain
    ModelTerms of a model of the plant's size whose forward pass needs bounded memory), else
    (None, the reason when it is not the general one of :func:`_compiled_gap`)."""
    if not (type(estimate).evaluate is ModelTerms.evaluate
            and "evaluate" not in vars(estimate) and estimate.model.nq == model.nq == nv
            and estimate.model.nv == model.nv and _bounded_memory(estimate.model)):
        return None, None
    fns = (_native.function_address("mj_fwdPosition"), _native.function_address("mj_fwdVelocity"))
    if None in fns:
        return None, f"mujoco {mujoco.__version__}: mj_fwdPosition / mj_fwdVelocity not found in its library"
    if not mdot:
        return fns + (0, 0), None
    rne, reason = _native.rne_functions()
    return (None, reason) if rne is None else (fns + rne, None)


def _compiled_gap(*, native, fast, direct=True, est_fns=None, sensing=None, underactuated=False,
                  law="", reason=None) -> str | None:
    """Why the compiled control callback does not cover a run (one line), or None when it does
    (then :func:`formation_mj.simulation._native.available` has the last word)."""
    if not native:
        return "the Python callback was asked for (native=False)"
    if sensing is not None:  # the reason of simulation.sensed_path.gap
        return sensing
    if underactuated:
        return "under-actuated agents use the Python callback"
    if not fast:
        return f"the {law} law has no compiled kernel"
    if not direct and est_fns is None:
        return reason or ("the controller's model is evaluated in Python (its forward pass may need unbounded "
                          "memory: contacts or equality constraints, or limits whose rows do not fit its arena; "
                          "or its evaluate is overridden)")
    return None


_WARNED: set = set()


def _warn_fallback(reason: str) -> None:
    """One stderr warning per process when a run that the compiled path covers cannot take it."""
    if not _WARNED:
        _WARNED.add(reason)
        print(f"formation_mj: warning: the compiled control path is unavailable, runs use the Python callback "
              f"(same results, 3-5x slower): {reason}", file=sys.stderr)


def _fast_law(controller, params):
    """The compiled-kernel parameters of a law :mod:`formation_mj.simulation._kernels` implements, or None."""
    from ..controllers import computed_torque, sliding_mode

    if controller is computed_torque and isinstance(params, computed_torque.Params):
        zero = np.zeros_like(params.kp)
        return _kernels.CT, params.kp, params.kv, zero, zero, 0, 1.0
    if controller is sliding_mode and isinstance(params, sliding_mode.Params):
        sw = _kernels.SIGN if params.switching == "sign" else _kernels.SATURATION
        return _kernels.SMC, params.lam, params.gamma, params.m1, params.m2, sw, float(params.phi)
    return None

