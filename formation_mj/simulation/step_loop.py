"""The step loop: ``mj_step`` N times with the law stage installed as ``mjcb_control`` and
MuJoCo's profiling timer off (:func:`formation_mj.simulation._native.timer_off`) for the run
only (the previous callback, timer and warning handler are restored on every exit path), the
divergence checks, contacts between agents, progress and Ctrl-C.

With the compiled callback the steps themselves run in compiled code too
(:func:`formation_mj.simulation._kernels.step_loop`), a reference chunk at a time, where a MuJoCo error
(arena or stack exhausted) is not turned into an exception but ends the process: so only for
models whose memory use is bounded by their structure (:func:`bounded_memory`: no contacts,
no equality constraints, limits whose rows all fit at once; a fixed set of constraint rows at
most, e.g. friction loss and limits), after a first step through the bindings.
"""

from __future__ import annotations

import time as _time

import mujoco
import numpy as np

from . import _kernels, _native
from ..mujoco_warnings import captured

BAD_WARNINGS = {
    mujoco.mjtWarning.mjWARN_BADQACC: "bad qacc (MuJoCo's instability warning)",
    mujoco.mjtWarning.mjWARN_BADQPOS: "bad qpos (MuJoCo's instability warning)",
    mujoco.mjtWarning.mjWARN_BADQVEL: "bad qvel (MuJoCo's instability warning)",
    mujoco.mjtWarning.mjWARN_BADCTRL: "non-finite or huge ctrl (MuJoCo's instability warning)",
}


class StepLoop:
    """Runs the steps of one simulation.

    ``clock`` (:class:`formation_mj.simulation.law_stage.StepClock`, or the compiled callback's clock
    with ``context``, ``chunk`` and ``load``) is told each step before it is taken (a clock
    with ``steps_in_python`` set needs that for every step: no compiled step loop then);
    ``callback`` is the law stage; ``times`` (nsteps + 2,) the step-start times; ``scalars``
    the recorder's (2+, N) block (row 0: t). After :meth:`run`: ``rows`` recorded,
    ``diverged`` None or (time, reason), ``interrupted`` None or the time Ctrl-C stopped at,
    ``collisions`` None (contacts off) or the agent contacts, ``start`` the loop's start time.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, *, layout, timing, times: np.ndarray, clock,
                 callback, scalars: np.ndarray, progress=None, catch_interrupt: bool = False):
        self.model, self.d, self.timing, self.times, self.clock = model, data, timing, times, clock
        self.qpos, self.qvel, self.act = data.qpos, data.qvel, data.act  # views into data
        self.callback, self.scalars, self.progress, self.catch_interrupt = callback, scalars, progress, catch_interrupt
        self.C = clock.context
        self.rows = timing.rows
        self.diverged = self.interrupted = None
        self.geom_agent, self.collided = None, {"steps": 0, "pairs": set(), "first_time": None}
        if not model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT:
            self.geom_agent = np.full(model.ngeom, -1)
            for i, gids in enumerate(layout.geom_ids):
                self.geom_agent[gids] = i
        self.loop = None
        if self.C is not None and bounded_memory(model) and not getattr(clock, "steps_in_python", False):
            self.loop = _native.loop_layout(data)
        self.warnings, self.notes, self.reset = [], [], False

    @property
    def collisions(self) -> dict | None:
        """{"steps", "pairs" [[i, j], ...], "first_time"} with contacts on, else None."""
        if self.geom_agent is None:
            return None
        c = self.collided
        return {"steps": c["steps"], "pairs": sorted(map(list, c["pairs"])), "first_time": c["first_time"]}

    def run(self) -> "StepLoop":
        previous = mujoco.get_mjcb_control()
        self.start = _time.perf_counter()
        _native.install_context(self.C)
        mujoco.set_mjcb_control(self.callback)
        # MuJoCo's own warnings are kept: an instability one for the divergence reason, the others
        # (a full contact arena, ...) in ``notes``, not printed nor appended to MUJOCO_LOG.TXT.
        # MuJoCo's profiling timer is off (the bindings' default costs ~30 % of a small model's step).
        try:
            with captured(self.warnings), _native.timer_off():
                self._steps()
        except KeyboardInterrupt:
            if not self.catch_interrupt:
                raise
            self.rows = max(1, (self.clock.step_now() - 1) // self.timing.log_every + 1)  # steps < step are complete
            self.interrupted = float(self.scalars[0, self.rows - 1])
        finally:
            mujoco.set_mjcb_control(previous)
            _native.install_context(None)
        return self

    def _steps(self) -> None:
        model, d, nsteps, log_every = self.model, self.d, self.timing.nsteps, self.timing.log_every
        self.warn0 = {w: d.warning[w].number for w in BAD_WARNINGS}
        if self.loop is not None:
            self._prepare_compiled()
        k = 0
        while k < nsteps:
            if self.loop is not None and k > 0:
                k, what = self._compiled_steps(k)
                if what == "redo":
                    break
                if what == "chunk":
                    continue
            else:
                self.clock.before_step(k, k // log_every if k % log_every == 0 else -1)
                mujoco.mj_step(model, d)
            if self._after_step(k):
                break
            k += 1
        else:
            self.clock.before_step(nsteps, nsteps // log_every)
            mujoco.mj_forward(model, d)

    def _prepare_compiled(self) -> None:
        loop = self.loop
        self.warn_at = np.array([loop["warning"][int(w)] for w in BAD_WARNINGS], dtype=np.int64)
        self.warn_sum = int(loop["ints"][self.warn_at].sum())
        self.ncon_at = -1 if self.geom_agent is None else loop["ncon"]

    def _compiled_steps(self, k: int) -> tuple[int, str]:
        """Steps in compiled code up to the end of the reference chunk, or up to a step after
        which something needs Python; that step is then checked as in the per-step loop.
        Returns (k, "chunk": no event | "event": check step k | "redo": a stage time was
        missing from the tables, the run is to be repeated in Python)."""
        C, S, d, loop = self.C, _native.S, self.d, self.loop
        nsteps, chunk = self.timing.nsteps, self.clock.chunk
        if k - C[S["base"]] >= chunk:
            self.clock.load(k)
        end = min(nsteps, int(C[S["base"]]) + chunk)
        steps = getattr(self.clock, "step_loop", _kernels.step_loop)  # a sensed run's own (simulation.sensed_path)
        k = steps(loop["fn"], self.model._address, d._address, C, k, end, self.timing.log_every,
                  self.qpos, self.qvel, self.act, 1e8, loop["ints"], self.warn_at, self.warn_sum, self.ncon_at)
        if C[S["miss"]]:
            if check(d, self.warn0) is None:
                return k, "redo"
            C[S["miss"]] = 0  # MuJoCo reset the data after a bad state: a divergence (below)
            self.reset = True
        if k == end:  # no event
            self._keep_warnings()  # harmless ones only (the instability counters did not move)
            if self.progress is not None:
                self.progress(k, nsteps)
            return k, "chunk"
        return k, "event"

    def _keep_warnings(self) -> None:
        """Moves the warnings that did not stop the run to ``notes`` (the run reports them)."""
        self.notes.extend(self.warnings)
        self.warnings.clear()

    def _after_step(self, k: int) -> bool:
        """Checks step k: True when the run diverged there (``diverged`` and ``rows`` set)."""
        d, warnings = self.d, self.warnings
        # MuJoCo reports every warning through the handler above the first time it happens,
        # so the (slow) warning counters are read only when a message came in.
        if self.reset or warnings or _kernels.unhealthy(self.qpos, self.qvel, self.act, 1e8):
            reason = check(d, self.warn0)
        else:
            reason = None
        if reason is not None:
            if warnings:
                reason = f"{reason}: {warnings[-1].strip()}"
            self.diverged = (float(self.times[k + 1]), reason)  # d.time may have been reset
            self.rows = k // self.timing.log_every + 1  # the rows recorded at steps <= k
            return True
        if warnings:
            self._keep_warnings()  # a harmless warning (e.g. contact buffer full): keep going
        if self.geom_agent is not None and d.ncon:
            count_collisions(d, self.geom_agent, self.collided, self.times[k + 1])
        if self.progress is not None and k % 250 == 0 and self.loop is None:
            self.progress(k, self.timing.nsteps)
        return False


def count_collisions(d: mujoco.MjData, geom_agent: np.ndarray, collided: dict, t: float) -> None:
    """Counts a step whose contacts include two different agents' geoms (touching or closer)."""
    hit = False
    for c in range(d.ncon):
        con = d.contact[c]
        a, b = int(geom_agent[con.geom[0]]), int(geom_agent[con.geom[1]])  # ints in the JSON, not floats
        if a >= 0 and b >= 0 and a != b and con.dist <= 0:
            collided["pairs"].add((min(a, b), max(a, b)))
            hit = True
    if hit:
        collided["steps"] += 1
        if collided["first_time"] is None:
            collided["first_time"] = float(t)


def bounded_memory(model: mujoco.MjModel) -> bool:
    """True when the memory a forward pass of ``model`` uses is bounded by the model's
    structure, whatever the state: contacts disabled, no equality constraints, and joint or
    tendon limits only where their rows fit (:func:`limit_rows_fit`). The constraint rows are
    then at most a fixed set (friction loss, if any, and a row per side of each limit) and the
    arena use varies only slightly with the state (measured for four agents with tendons and
    friction loss: 2328 bytes at rest, at most 2424 over 2000 random states, in a 13.6 MB
    arena), so no arena or stack error can arise."""
    if not (model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT) or model.neq:
        return False
    return not (model.jnt_limited.any() or model.tendon_limited.any()) or limit_rows_fit(model)


#: The share of MuJoCo's arena (``narena``: its stack and its arena together) that a forward
#: pass with every limit row active may use, for :func:`limit_rows_fit`.
LIMIT_ARENA_SHARE = 0.25


def limit_rows_fit(model: mujoco.MjModel) -> bool:
    """Whether a forward pass with every limit of ``model`` active at once fits in a quarter of
    its arena (:data:`LIMIT_ARENA_SHARE`). A joint or tendon limit adds a row per side (a ball
    joint's one) only while the state is within its margin of that side: with the model's limit
    margins wider than any range (for the check only: they are restored), every row its limits
    can make is active in any state, the most they can ever make (the arena use grows with the
    rows). Its forward pass at qpos0 is measured (``maxuse_arena`` + ``maxuse_stack``, bytes); a
    pass that runs out of memory (MuJoCo's FatalError through the bindings) does not fit."""
    jnt, ten = model.jnt_limited.astype(bool), model.tendon_limited.astype(bool)
    margins = model.jnt_margin.copy(), model.tendon_margin.copy()
    # (on the model itself, restored below: a copy of an MjModel costs the bindings ~40 ms)
    try:
        model.jnt_margin[jnt] = 1e9  # (wider than any range: every side active)
        model.tendon_margin[ten] = 1e9
        d = mujoco.MjData(model)
        with captured():  # (a full arena would be a warning, and then no fit)
            mujoco.mj_forward(model, d)
    except mujoco.FatalError:  # (the stack overflowed: mujoco 4.0's solver takes more per row)
        return False
    finally:
        model.jnt_margin[...], model.tendon_margin[...] = margins
    rows = int(jnt.sum() + ten.sum())  # (at least a row each: a ball joint's limit has one)
    used = int(d.maxuse_arena) + int(d.maxuse_stack)
    return int(d.nefc) >= rows and used <= LIMIT_ARENA_SHARE * model.narena and not d.warning[
        mujoco.mjtWarning.mjWARN_CNSTRFULL].number


def check(d: mujoco.MjData, warn0: dict) -> str | None:
    """Why the state is not a point of a stable run (one line), or None."""
    for w, label in BAD_WARNINGS.items():
        if d.warning[w].number > warn0[w]:
            return label
    if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(d.act).all()):
        return "non-finite state"
    if np.abs(d.qpos).max() > 1e8 or np.abs(d.qvel).max() > 1e8:
        return "state magnitude above 1e8"
    return None
