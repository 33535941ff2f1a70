"""System identification of the agents' masses: ``formation-mj identify SCENARIO``.

The seed report's sliding-mode controller assumes "an available system identification method"
for its estimate masses. This module is that method, on the testbed's own plant:

1. **Experiment.** The scenario's plant (:func:`formation_mj.simulation.runner.build_plant`: the same
   composed model ``run`` uses, masses, gravity, integrator and timestep as the scenario says)
   is driven open loop from the scenario's initial state by a seeded multisine joint force per
   actuator: ``T_j(t) = force * sum_k sin(2 pi f_k t + phi_jk) / sines`` with ``sines``
   frequencies spread evenly over ``(0, bandwidth]`` Hz and phases drawn from
   ``numpy.random.default_rng(seed)`` (so ``|T_j| <= force``). It is stepped with
   ``mujoco.mj_step``, ``ctrl`` set every step; q, q̇ and the applied joint forces
   (``qfrc_actuator``) are recorded.
2. **Estimation** with ``mujoco.sysid`` (the ``mujoco[sysid]`` extra). The agents of the plant
   are physically independent (contacts must be off), so each agent is identified on its own
   candidate model: the agent file alone, with the scenario's world options and a
   ``jointpos``/``jointvel`` sensor per joint. Its parameter ``mass`` (kg, total) scales every
   body's mass and inertia tensor together (as ``agents.masses`` does); agents with a hinge
   also get ``inertia_scale``, a further factor on the inertia tensors only, so the rotational
   inertia is identified separately from the mass. ``mujoco.sysid.optimize`` (the ``mujoco``
   Gauss-Newton optimizer) fits the simulated q, q̇ to the recorded ones
   (``sysid.ModelSequences`` + ``sysid.build_residual_fn``).
3. **Outputs** in ``--out``: ``NAME.estimate.toml`` (an ``[estimate]`` table with the
   identified ``masses``, ready for ``--set estimate.masses=[...]`` or to paste into a scenario;
   a comment block gives identified vs true values), ``NAME.identify.json`` (identified vs true
   per agent, the experiment and the optimizer's report) and a table on stdout.

The experiment is defined by an optional ``[identify]`` table of the scenario (keys
``duration``, ``force``, ``bandwidth``, ``sines``, see :data:`DEFAULTS`). The scenario schema
does not know this table, so it is read from the raw TOML, validated here and removed before
the rest of the file goes through :func:`formation_mj.model.scenario.scenario_from_dict`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
from pathlib import Path

import mujoco
import numpy as np

from ..model.bundled import scenario_path
from ..errors import FormationError, ScenarioError
from ..mujoco_warnings import captured

DEFAULTS = {"duration": 5.0, "force": 10.0, "bandwidth": 2.0, "sines": 8, "noise": 0.0}
KEYS = tuple(DEFAULTS)
FORCE_MAX = 1e12  # N (N m): the largest identify.force accepted
MASS_RANGE = (0.01, 500.0)  # search box of each mass, times the agent file's total mass
INERTIA_RANGE = (0.01, 100.0)  # search box of inertia_scale
STARTS = (1.0, 10.0, 0.3, 3.0, 30.0, 0.1)  # initial masses tried, times the agent file's total mass


@dataclasses.dataclass(frozen=True)
class Experiment:
    duration: float  # s
    force: float  # N (N m): peak joint force per actuator
    bandwidth: float  # Hz: highest excitation frequency
    sines: int  # number of frequencies
    seed: int
    noise: float = 0.0  # std of the Gaussian noise added to the recorded q (m, rad) and qvel (/s)


# ----------------------------------------------------------------------------- configuration
def load(path, *, overrides=(), seed=None, duration=None):
    """Reads a scenario file with an optional ``[identify]`` table.

    Returns ``(scenario, experiment)``; raises ScenarioError (one line, exit 2) on bad input.
    """
    from ..model.scenario import Checker, apply_overrides, read_scenario_toml, scenario_from_dict

    path = Path(path)
    data = apply_overrides(read_scenario_toml(path), overrides, source=path)
    table = data.pop("identify", {})  # not in the scenario SCHEMA: validated here, then removed
    c = Checker(path, "identify")
    if not isinstance(table, dict):
        c.fail(None, f"expected a table, got {type(table).__name__}")
    c.unknown(table, KEYS)
    scenario = scenario_from_dict(data, source=path, base_dir=path.parent)
    if scenario.sim.contacts:
        raise ScenarioError(path, "sim.contacts", "identify needs contacts off (the agents are identified one by one)")
    exp_duration = c.positive(table, "duration", default=DEFAULTS["duration"])
    if duration is not None:
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise ScenarioError(path, "--duration", f"{duration} must be a positive number")
        exp_duration = float(duration)
    force = c.positive(table, "force", default=DEFAULTS["force"])
    bandwidth = c.positive(table, "bandwidth", default=DEFAULTS["bandwidth"])
    nyquist = 0.5 / scenario.sim.timestep
    if bandwidth >= nyquist:
        c.fail("bandwidth", f"{bandwidth:g} Hz must be below the Nyquist frequency {nyquist:g} Hz of sim.timestep")
    sines = c.integer(table, "sines", default=DEFAULTS["sines"], minimum=1, maximum=100)
    if exp_duration < 2 * scenario.sim.timestep:
        c.fail("duration", f"{exp_duration:g} s is shorter than two time steps")
    noise = c.number(table, "noise", default=DEFAULTS["noise"], nonneg=True)
    if seed is not None and not (isinstance(seed, int) and 0 <= seed < 2**63):
        raise ScenarioError(path, "--seed", f"{seed} must be a non-negative integer below 2^63")
    exp = Experiment(duration=exp_duration, force=force, bandwidth=bandwidth, sines=sines,
                     seed=int(scenario.seed if seed is None else seed), noise=noise)
    _check_force(path, scenario, exp)
    _check_memory(path, scenario, exp, "--duration" if duration is not None else "identify.duration")
    return scenario, exp


def _check_force(path, scenario, exp: Experiment) -> None:
    """The actuator ctrl the multisine needs (force / gain) must be a finite number."""
    if exp.force > FORCE_MAX:
        raise ScenarioError(path, "identify.force", f"{exp.force:g} is above {FORCE_MAX:g} (N or N m): no agent's "
                                                    "experiment needs it, and the recorded states would overflow")
    gain = np.asarray(scenario.agents.info.ctrl_gain, float)
    gain = gain[gain != 0]
    if gain.size and not np.all(np.isfinite(exp.force / np.abs(gain))):
        raise ScenarioError(path, "identify.force", f"{exp.force:g} divided by the actuator gain is not a finite "
                                                    "number; use a smaller force")


def memory_estimate(scenario, exp: Experiment) -> int:
    """Bytes of the experiment's arrays: q, qvel, T (n m each), the forces and ctrl (n a each)
    and the multisine's (steps, n a, sines) phase array, per step, in float64."""
    steps = int(round(exp.duration / scenario.sim.timestep))
    n, m, na = scenario.n, scenario.m, scenario.agents.info.n_act
    return 8 * steps * n * (3 * m + na * (3 + exp.sines) + 2 * m)


def _check_memory(path, scenario, exp: Experiment, key: str) -> None:
    from ..simulation.memory import available_memory

    need, have = memory_estimate(scenario, exp), available_memory()
    if need > have:
        raise ScenarioError(path, key, f"an experiment of {exp.duration:g} s needs about {need / 2**30:.3g} GiB, "
                                       f"more than the {have / 2**30:.3g} GiB available; shorten it")


# ----------------------------------------------------------------------------- experiment
def multisine(exp: Experiment, n_channels: int, t: np.ndarray) -> np.ndarray:
    """(len(t), n_channels) joint forces, |T| <= exp.force."""
    rng = np.random.default_rng(exp.seed)
    freqs = exp.bandwidth * np.arange(1, exp.sines + 1) / exp.sines
    phases = rng.uniform(0.0, 2 * np.pi, size=(n_channels, exp.sines))
    arg = 2 * np.pi * t[:, None, None] * freqs[None, None, :] + phases[None]
    return exp.force * (np.sin(arg).sum(axis=2) / exp.sines)  # (in this order: no overflow near the float limit)


def run_experiment(scenario, exp: Experiment):
    """Drives the scenario's plant open loop; returns a dict of recorded arrays.

    ``q``, ``qvel``: (N, n, m) before step k (t_k = k h); ``T``: (N, n, m) applied joint forces;
    ``ctrl``: (N, n, a) actuator ctrl (agent file order).
    """
    from ..simulation.runner import build_plant

    plant = build_plant(scenario)
    model, lay = plant.model, plant.layout
    n, m, na = lay.n, lay.m, lay.n_act
    h = model.opt.timestep
    steps = int(round(exp.duration / h))
    t = np.arange(steps) * h
    forces = multisine(exp, n * na, t).reshape(steps, n, na)
    gain = lay.ctrl_gain[np.arange(n)[:, None], lay.act_dof]  # (n, a) joint force per ctrl
    ctrl = forces / gain[None]
    data = mujoco.MjData(model)
    data.qpos[lay.qpos_adr.ravel()] = np.asarray(scenario.agents.initial_positions, float).ravel()
    data.qvel[lay.dof_adr.ravel()] = np.asarray(scenario.agents.initial_velocities, float).ravel()
    with captured():  # MuJoCo's warnings go here, not to MUJOCO_LOG.TXT in the working directory
        return _experiment(scenario, exp, plant, data, ctrl, t, steps)


def _experiment(scenario, exp, plant, data, ctrl, t, steps):
    model, lay = plant.model, plant.layout
    n, m = lay.n, lay.m
    mujoco.mj_forward(model, data)
    q = np.zeros((steps, n, m))
    qvel = np.zeros((steps, n, m))
    T = np.zeros((steps, n, m))
    for k in range(steps):
        data.ctrl[:] = 0.0
        data.ctrl[lay.act_adr.ravel()] = ctrl[k].ravel()
        q[k] = data.qpos[lay.qpos_adr]
        qvel[k] = data.qvel[lay.dof_adr]
        mujoco.mj_step(model, data)
        T[k] = data.qfrc_actuator[lay.dof_adr]  # computed in this step from ctrl[k]
        if not np.all(np.isfinite(data.qpos)):
            raise FormationError(f"{scenario.source}: identify: the experiment diverged at t = {t[k]:.4g} s "
                                 "(lower identify.force or identify.duration)")
    if exp.noise > 0:  # measurement noise, its own stream (the excitation is unchanged)
        rng = np.random.default_rng([exp.seed, 1])
        q = q + rng.normal(0.0, exp.noise, q.shape)
        qvel = qvel + rng.normal(0.0, exp.noise, qvel.shape)
    true_masses = np.array([model.body_subtreemass[lay.body_ids[i][0]] for i in range(n)])
    return {"t": t, "q": q, "qvel": qvel, "T": T, "ctrl": ctrl, "plant": plant, "true_masses": true_masses}


# ----------------------------------------------------------------------------- estimation
def _sysid():
    try:
        from mujoco import sysid
        sysid.Parameter  # noqa: B018  (the package imports empty without its extra)
    except (ImportError, AttributeError):
        raise FormationError(f"identify needs the extra 'sysid' (mujoco.sysid's dependencies): {_sysid_install()}") \
            from None
    return sysid


def _sysid_install() -> str:
    """How to install the extra, as the README says: from the project folder (the package is
    not on PyPI, so ``pip install 'formation-mj[sysid]'`` cannot work)."""
    root = Path(__file__).resolve().parents[2]
    if (root / "pyproject.toml").is_file():
        return f"pip install -e \"{root}[sysid]\""
    return "pip install -e \".[sysid]\" in the formation_mj project folder"


def _agent_spec(scenario):
    """The candidate model of one agent: its file, the scenario's world options, q/q̇ sensors."""
    from ..model.agents import parse_agent
    from ..model.builder import INTEGRATORS

    spec = parse_agent(scenario.agents.model, scenario.agents.adaptation)
    # (a file's <compiler settotalmass> would rescale the masses the "mass" parameter sets at
    # every compile, and the fit could not move: the inertials are set from the file as
    # compiled, its total mass included, see _inertia_modifier)
    spec.compiler.settotalmass = -1
    s = scenario.sim
    spec.option.timestep = s.timestep
    spec.option.integrator = INTEGRATORS[s.integrator]
    spec.option.gravity = np.asarray(s.gravity, dtype=float)
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    for suffix, kind in (("pos", mujoco.mjtSensor.mjSENS_JOINTPOS), ("vel", mujoco.mjtSensor.mjSENS_JOINTVEL)):
        for jn in scenario.agents.info.joint_names:  # all positions first, then all velocities
            sensor = spec.add_sensor()
            sensor.name = f"{jn}_{suffix}"
            sensor.type = kind
            sensor.objtype = mujoco.mjtObj.mjOBJ_JOINT
            sensor.objname = jn
    return spec


def _inertia_modifier(compiled, total_mass):
    """Modifier setting explicit inertials: mass scale (mass / total) on every body, and the
    optional ``inertia_scale`` on the inertia tensors."""
    state = {"mass": total_mass, "inertia_scale": 1.0}

    def apply(spec):
        factor = state["mass"] / total_mass
        bodies = [b for b in spec.bodies if b is not spec.worldbody and b.name != "world"]
        for b, bid in zip(bodies, range(1, compiled.nbody)):
            b.explicitinertial = True
            b.mass = compiled.body_mass[bid] * factor
            b.inertia = compiled.body_inertia[bid] * factor * state["inertia_scale"]
            b.ipos = compiled.body_ipos[bid]
            b.iquat = compiled.body_iquat[bid]
            b.fullinertia = [np.nan, 0, 0, 0, 0, 0]

    return state, apply


def _hinge_inertia(model, q0, hinges):
    """Diagonal of the joint-space inertia at q0 for the hinge DOFs (kg m^2)."""
    d = mujoco.MjData(model)
    d.qpos[:len(q0)] = q0
    mujoco.mj_forward(model, d)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, M)
    return [float(M[k, k]) for k in hinges]


def estimate(scenario, rec, *, log=None, notes: list | None = None):
    """Identifies each agent's total mass (and hinge inertia); returns a list of dicts.

    ``notes``: a list that receives what MuJoCo's compiler warns of in the agent file, one line
    each (the agent file is compiled here and in mujoco.sysid's rollouts, again and again: the
    warnings are the file's ``compile_notes``, which the caller prints once, not Python's
    print of each compile's source line)."""
    from ..model.agents import compile_warnings

    info = scenario.agents.info
    notes = list(info.compile_notes) if notes is None else notes
    with compile_warnings(notes, only=info.compile_notes):
        return _estimate(scenario, rec, log, notes)


def _estimate(scenario, rec, log, notes):
    sysid = _sysid()
    from ..model.agents import compile_spec, parse_agent

    info = scenario.agents.info
    compiled = compile_spec(parse_agent(scenario.agents.model, scenario.agents.adaptation), notes=notes)
    hinges = [k for k, tp in enumerate(info.joint_types) if tp == "hinge"]
    na = info.n_act
    t = rec["t"]
    h = scenario.sim.timestep
    results = []
    plant_model = rec["plant"].model
    lay = rec["plant"].layout
    for i in range(scenario.n):
        spec = _agent_spec(scenario)
        state, apply_inertials = _inertia_modifier(compiled, info.total_mass)
        params = sysid.ParameterDict()
        guess = info.total_mass
        params.add(sysid.Parameter("mass", nominal=guess, min_value=guess * MASS_RANGE[0], max_value=guess * MASS_RANGE[1],
                                   modifier=lambda s, p: (state.__setitem__("mass", float(p.value[0])),
                                                          apply_inertials(s))))
        if hinges:
            params.add(sysid.Parameter("inertia_scale", nominal=1.0, min_value=INERTIA_RANGE[0], max_value=INERTIA_RANGE[1],
                                       modifier=lambda s, p: (state.__setitem__("inertia_scale", float(p.value[0])),
                                                              apply_inertials(s))))
        model0 = compile_spec(spec, notes=notes)
        d0 = mujoco.MjData(model0)
        initial_state = sysid.create_initial_state(model0, rec["q"][0, i], rec["qvel"][0, i], d0.act)
        # rollout convention: the sensors read after step k are those of the state before it,
        # stamped with the state's time after it, (k + 1) h
        measured = np.concatenate([rec["q"][:, i], rec["qvel"][:, i]], axis=1)

        def residual_on(steps):
            control = sysid.TimeSeries(t[:steps], rec["ctrl"][:steps, i, :na])
            sensor_ts = sysid.TimeSeries.from_names(t[:steps] + h, measured[:steps], model0)
            ms = sysid.ModelSequences(f"agent{i}", spec, "multisine", initial_state, control, sensor_ts)
            return sysid.build_residual_fn(models_sequences=[ms])

        # The rollout residual is not convex in the parameters (long open-loop swings of hinge
        # agents under gravity have many local minima), so: multi-start on the first eighth of
        # the record, then continuation over growing horizons (1/8, 1/4, 1/2, all), each fit
        # warm-started from the previous one.
        n_steps = len(t)
        horizons = sorted({min(n_steps, max(20, n_steps // d)) for d in (8, 4, 2, 1)})
        n_iter, start = 0, None
        for j, steps in enumerate(horizons):
            residual_fn = residual_on(steps)
            best = None
            starts = [guess * s0 for s0 in STARTS] if j == 0 else [None]
            for m0 in starts:
                if m0 is not None:
                    params["mass"].value[:] = m0
                    if hinges:
                        params["inertia_scale"].value[:] = 1.0
                with contextlib.redirect_stdout(io.StringIO()) as iters, _quiet_absl():  # per-iteration prints
                    opt_params, opt_result = sysid.optimize(initial_params=params, residual_fn=residual_fn,
                                                            optimizer="mujoco", verbose=False)
                n_iter += iters.getvalue().count("iter:")
                residuals, _, _ = residual_fn(opt_result.x, opt_params)
                r = np.concatenate([np.ravel(x) for x in residuals])
                cost = float(0.5 * r @ r)
                if best is None or cost < best[0]:
                    best = (cost, opt_params, opt_result, residuals, m0)
                if cost <= 1e-12 * r.size:
                    break
            _, opt_params, opt_result, residuals, m0 = best
            start = m0 if j == 0 else start
            params = opt_params.copy()
        try:
            _, intervals = sysid.calculate_intervals(residuals, opt_result.jac)
            intervals = [float(v) for v in np.ravel(intervals)]
        except Exception:  # noqa: BLE001 - a degenerate Jacobian: no interval
            intervals = None
        mass = float(opt_params["mass"].value[0])
        r = np.concatenate([np.ravel(x) for x in residuals])
        at_bound = not (guess * MASS_RANGE[0] * 1.001 < mass < guess * MASS_RANGE[1] * 0.999)
        true_mass = float(rec["true_masses"][i])
        row = {"agent": i, "mass": mass,
               "true_mass": true_mass,
               "rel_error": mass / true_mass - 1.0,
               "mass_ci95": intervals[0] if intervals else None,
               "at_bound": at_bound,
               "started_at_truth": started_at_truth(start, true_mass),
               "optimizer": {"name": "mujoco", "initial_mass": start, "horizons_s": [float(k * h) for k in horizons], "cost": float(0.5 * r @ r),
                             "residuals": int(r.size), "iterations": n_iter}}
        if hinges:
            scale = float(opt_params["inertia_scale"].value[0])
            state["mass"], state["inertia_scale"] = mass, scale
            spec_id = _agent_spec(scenario)
            apply_inertials(spec_id)
            ident = _hinge_inertia(compile_spec(spec_id, notes=notes), rec["q"][0, i], hinges)
            d = mujoco.MjData(plant_model)
            d.qpos[lay.qpos_adr[i]] = rec["q"][0, i]
            mujoco.mj_forward(plant_model, d)
            M = np.zeros((plant_model.nv, plant_model.nv))
            mujoco.mj_fullM(plant_model, d, M)
            true = [float(M[lay.dof_adr[i, k], lay.dof_adr[i, k]]) for k in hinges]
            row["hinge_inertia"] = {info.joint_names[k]: {"identified": a, "true": b}
                                    for k, a, b in zip(hinges, ident, true)}
            row["inertia_scale"] = scale
        if log:
            log(f"agent {i}: mass {mass:.6g} kg (true {row['true_mass']:.6g})")
        results.append(row)
    return results


#: Relative distance of the fit's start from the true mass under which the fit "started at the
#: truth": 1e-9 (the masses as compiled, summed over the agent's bodies, are exact to round-off).
AT_TRUTH_RTOL = 1e-9


def started_at_truth(start, true_mass: float) -> bool:
    """Whether the fit's chosen start (``optimizer.initial_mass``) was the true mass: the plant is
    the agent file as it is (no ``agents.masses``), whose mass is the fit's first guess, so the
    fit found what it was given and its zero error tests nothing."""
    return start is not None and abs(start - true_mass) <= AT_TRUTH_RTOL * abs(true_mass)


def truth_note(results) -> str | None:
    """One line when the fit started at the true mass of some agent (:func:`started_at_truth`),
    naming them, its iterations and how to make it a test; None otherwise. The estimator never
    looks at the truth (a start chosen away from it would be that), so this is said, not avoided."""
    hit = [r for r in results if r.get("started_at_truth")]
    if not hit:
        return None
    who = "every agent" if len(hit) == len(results) else "agent" + ("s " if len(hit) > 1 else " ") + ", ".join(
        str(r["agent"]) for r in hit)
    iters = sorted({r["optimizer"]["iterations"] for r in hit})
    other = "[" + ",".join(f"{2 * r['true_mass']:g}" for r in results) + "]" if len(results) <= 4 else "[...]"
    return (f"note: the fit started at the true mass of {who} ({', '.join(map(str, iters))} iterations): the "
            "plant's masses are the agent file's (no agents.masses, or the same), the fit's first guess, so its "
            f"zero error tests nothing; set other masses (e.g. --set agents.masses={other}) to identify masses it "
            "does not start from")


@contextlib.contextmanager
def _quiet_absl():
    """Silences sysid's absl warnings (a start near the wide mass box's lower bound is harmless
    here: the multi-start tries several starts on purpose)."""
    import logging

    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v if isinstance(v, (int, float, str, bool)) else str(v)


# ----------------------------------------------------------------------------- outputs
def estimate_toml(name, source, exp, results) -> str:
    lines = [f"# formation-mj identify {source} --seed {exp.seed} --duration {exp.duration:g}",
             f"# multisine: force {exp.force:g}, bandwidth {exp.bandwidth:g} Hz, {exp.sines} sines",
             "# agent   true mass   identified   rel. error"]
    for r in results:
        lines.append(f"# {r['agent']:>5}   {r['true_mass']:>9.6g}   {r['mass']:>10.6g}   {r['rel_error']:+.2e}")
    for r in results:
        for jn, v in r.get("hinge_inertia", {}).items():
            lines.append(f"# agent {r['agent']} {jn} inertia at q0: true {v['true']:.6g}, identified "
                         f"{v['identified']:.6g} kg m^2")
    note = truth_note(results)
    if note:
        lines.append(f"# {note}")
    lines += ["# use: --set estimate.masses=[...] or paste this table into a scenario", "[estimate]",
              "masses = [" + ", ".join(repr(float(r["mass"])) for r in results) + "]", ""]
    return "\n".join(lines)


def table(results) -> str:
    rows = ["agent   true mass   identified   rel. error", "-----   ---------   ----------   ----------"]
    for r in results:
        rows.append(f"{r['agent']:>5}   {r['true_mass']:>9.6g}   {r['mass']:>10.6g}   {r['rel_error']:+10.2e}")
        for jn, v in r.get("hinge_inertia", {}).items():
            rows.append(f"        {jn} inertia: true {v['true']:.6g}, identified {v['identified']:.6g} kg m^2")
    return "\n".join(rows)


def add_arguments(p) -> None:
    p.add_argument("scenario", metavar="SCENARIO", type=scenario_path)
    p.add_argument("--out", type=Path, default=Path("runs"), help="output directory (default: runs/)")
    p.add_argument("--seed", type=int, default=None, help="excitation seed (default: the scenario's seed)")
    p.add_argument("--duration", type=float, default=None, help="experiment length, s (default: identify.duration)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value (also identify.KEY); repeatable")
    p.add_argument("--quiet", action="store_true", help="no table")


#: The members of an identify output set (after the stem NAME).
SUFFIXES = (".estimate.toml", ".identify.json")


def cmd(args) -> int:
    import sys

    from ..outputs import EXIT_OK, OutputSet, compile_note_lines, json_safe

    scenario, exp = load(args.scenario, overrides=args.overrides, seed=args.seed, duration=args.duration)
    _sysid()
    out = args.out
    name = scenario.name
    if not args.quiet:  # (as `run` prints them)
        for line in compile_note_lines(scenario):
            print(line, file=sys.stderr)
    notes = list(scenario.agents.info.compile_notes)
    with OutputSet(out, name, SUFFIXES) as outs:  # checked and locked before the experiment
        rec = run_experiment(scenario, exp)
        try:
            results = estimate(scenario, rec, notes=notes)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            raise FormationError(f"{args.scenario}: identify: mujoco.sysid could not fit the record "
                                 f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); try a smaller "
                                 "identify.force or a shorter identify.duration") from None
        doc = {"scenario": str(args.scenario), "name": name, "run_id": outs.run_id,
               "method": "mujoco.sysid (optimizer 'mujoco')",
               "experiment": dataclasses.asdict(exp), "timestep": scenario.sim.timestep,
               "integrator": scenario.sim.integrator, "gravity": list(scenario.sim.gravity),
               "agents": results,
               "estimate": {"masses": [r["mass"] for r in results]},
               "true": {"masses": [r["true_mass"] for r in results]},
               "started_at_truth": any(r["started_at_truth"] for r in results), "note": truth_note(results)}
        outs.write(".estimate.toml", lambda p: p.write_text(estimate_toml(name, args.scenario, exp, results)))
        outs.write(".identify.json", lambda p: p.write_text(json.dumps(json_safe(doc), indent=2, allow_nan=False,
                                                                       default=float)))
    if not args.quiet:
        for note in notes[len(scenario.agents.info.compile_notes):]:  # (the compiles here warned of more)
            print(f"note: {scenario.agents.model}: {note}", file=sys.stderr)
        print(f"{name}: identified {scenario.n} x {scenario.agents.info.path.stem} from a {exp.duration:g} s multisine "
              f"(seed {exp.seed}) -> {out}/{name}.estimate.toml, .identify.json")
        print(table(results))
    note = truth_note(results)
    if note and not args.quiet:
        print(note, file=sys.stderr)
    return EXIT_OK

