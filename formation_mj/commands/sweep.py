"""Monte-Carlo sweeps over scenario values: ``formation-mj sweep SPEC.toml``.

A sweep spec is TOML data (nothing in it is evaluated)::

    name = "estimate_mass_spread"          # output stem
    base = "../seed_ch6_smc_sat.toml"      # the scenario, relative to the spec (or "seed_ch6_smc_sat": bundled)
    seed = 1                               # root of every random draw
    samples = 8                            # random draws per grid point
    set = ["duration=3"]                   # --set-style overrides of the base (optional)

    [summary]                              # optional: the figure plots metrics against a value
    x = "agents.count"                     # a key of the runs' scenarios (e.g. an axis or part of one)
    metrics = ["detection_time"]           # metrics of the runs: mean, p5-p95 and every run

    [[axes]]                               # a grid axis: these values, each in turn
    key = "controller.gamma"
    values = [150.0, 250.0]

    [[axes]]                               # a random axis: `samples` seeded draws
    key = "estimate.masses"
    distribution = "uniform"               # uniform | normal | lognormal
    spread = 0.3                           # relative: base * (1 + U(-0.3, 0.3)), per element

The runs are the cartesian product of the grid axes, times ``samples`` random draws. Random
draw j uses ``numpy.random.default_rng(SeedSequence(seed).spawn(samples)[j])`` (the random axes
in spec order), so every grid point sees the same draws (common random numbers) and the same
spec and seed give the same runs. Every run is validated as a full scenario before any runs.

Runs execute in worker processes (``--workers``) or, with ``--ray ADDRESS``, as Ray tasks; the
job function is the same, so the results are identical. A Ray job carries the bytes of the
files it reads (:class:`Bundle`) and returns its outputs; results are taken as they complete; a
run that raises is a failed row; a task lost with its node is submitted again (bounded).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import itertools
import json
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np

from ..errors import ScenarioError, ScenarioErrors, scenario_errors
from ..model.bundled import bundled_hint, scenario_path
from ..model.scenario import Checker, apply_overrides, read_toml, scenario_from_dict

SPEC_KEYS = ("name", "description", "base", "seed", "samples", "set", "axes", "summary")
SUMMARY_KEYS = ("x", "metrics")
AXIS_KEYS = ("key", "values", "distribution", "low", "high", "mean", "std", "median", "sigma", "spread", "base")
DISTRIBUTIONS = ("uniform", "normal", "lognormal")
PERCENTILES = (5, 25, 50, 75, 95)
# Metrics that measure the machine, not the run: excluded from determinism claims.
TIMING_METRICS = ("wall_time_s", "real_time_factor")
# Metric columns of the table, in order (those present in a run).
METRIC_COLUMNS = (  # the agents' own error e_q = q - q^d first: where they are against where they should be
    "max_abs_e_q", "max_abs_e_q_after", "settling_time_e_q", "steady_band_e_q", "e_q_final",
    "max_abs_e_L", "max_abs_e_E", "settling_time", "steady_state_band", "max_abs_e_L_after",
    "max_abs_e_E_after", "rms_e", "rms_e_after", "ise", "iae", "itae", "control_effort", "max_abs_T",
    "total_variation_T_per_s", "max_abs_s", "max_abs_s_after", "diverged", "diverged_time", "steps",
    "wall_time_s",
)


# ----------------------------------------------------------------------------- TOML values
def toml_value(v) -> str:
    """A TOML inline value for plain data (numbers, booleans, strings, lists, tables)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, np.ndarray):
        return toml_value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _toml_key(k: str) -> str:
    import re

    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def get_path(data: dict, key: str):
    """The value at a dotted key path (``a.b[2].c``); KeyError when absent."""
    import re

    target = data
    for seg in key.split("."):
        mt = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)", seg)
        if not mt or not isinstance(target, dict) or mt.group(1) not in target:
            raise KeyError(key)
        target = target[mt.group(1)]
        for i in re.findall(r"\[(\d+)\]", mt.group(2)):
            if not isinstance(target, list) or int(i) >= len(target):
                raise KeyError(key)
            target = target[int(i)]
    return target


def set_values(data: dict, values: dict, *, source=None) -> dict:
    """``data`` with ``{dotted key: value}`` applied through the ``--set`` machinery (a copy)."""
    return apply_overrides(data, [f"{k}={toml_value(v)}" for k, v in values.items()], source=source)


# ----------------------------------------------------------------------------- the spec
@dataclasses.dataclass(frozen=True)
class Axis:
    key: str
    values: tuple | None = None  # a grid axis
    distribution: str | None = None  # a random axis
    params: dict = dataclasses.field(default_factory=dict)
    base: object = None  # centre of relative draws (a number or an array)

    @property
    def random(self) -> bool:
        return self.values is None

    def draw(self, rng: np.random.Generator):
        """One draw, with the base value's shape (a float or a nested list)."""
        p, base = self.params, self.base
        shape = np.shape(base) if base is not None else ()
        if self.distribution == "uniform":
            if "spread" in p:
                x = np.asarray(base, float) * (1.0 + rng.uniform(-p["spread"], p["spread"], size=shape))
            else:
                x = rng.uniform(p["low"], p["high"], size=shape)
        elif self.distribution == "normal":
            if "spread" in p:
                x = np.asarray(base, float) * (1.0 + p["spread"] * rng.standard_normal(size=shape))
            else:
                x = p["mean"] + p["std"] * rng.standard_normal(size=shape)
        else:  # lognormal: median * exp(sigma * N(0, 1))
            median = p["median"] if "median" in p else np.asarray(base, float)
            x = np.asarray(median, float) * np.exp(p["sigma"] * rng.standard_normal(size=shape))
        x = np.asarray(x, float)
        return float(x) if x.ndim == 0 else x.tolist()


@dataclasses.dataclass(frozen=True)
class Spec:
    path: Path
    name: str
    description: str
    base_path: Path
    base_data: dict  # the base scenario's document with the spec's `set` applied
    seed: int
    samples: int
    overrides: tuple
    axes: tuple
    summary: dict | None = None  # {"x": key, "metrics": [names]}: the figure plots those against x
    notes: tuple = ()  # one line per override no run uses (:func:`unused_override_notes`)

    @property
    def grid_axes(self):
        return [a for a in self.axes if not a.random]

    @property
    def random_axes(self):
        return [a for a in self.axes if a.random]


@dataclasses.dataclass(frozen=True)
class Job:
    """One run: plain data, picklable, the same for the process pool and for Ray."""

    index: int
    name: str
    values: dict  # axis key -> value
    grid_point: int
    sample: int
    seed: int
    data: dict  # the full scenario document
    source: str
    base_dir: str
    keep_dir: str | None = None
    memory: int = 0  # bytes its arrays need (formation_mj.simulation.runner.memory_estimate)
    # (digest of ``data``, the Scenario it validated to on the driver) (:func:`jobs`): a worker
    # on the driver's file system runs that Scenario instead of validating ``data`` again (one
    # check of each run, not two) while ``data`` is still what was validated. None: validated
    # where it runs (a Ray worker, whose files are local copies at other paths; jobs made
    # elsewhere, e.g. by ``tune``).
    validated: tuple | None = dataclasses.field(default=None, compare=False, repr=False)


def load_spec(path, overrides=()) -> Spec:
    """Reads and checks a sweep spec (the base scenario too); ScenarioError on any problem."""
    path = Path(path)
    doc = read_toml(path)
    from ..model.scenario import looks_like_scenario

    if looks_like_scenario(doc):
        raise ScenarioError(path, None, f"this is a scenario, not a sweep spec (run it with `formation-mj run "
                                        f"{path}`; a sweep spec names its scenario as `base`)")
    c = Checker(path)
    c.unknown(doc, SPEC_KEYS)
    name = c.string(doc, "name", default=path.stem.removesuffix(".sweep"))
    from ..outputs import check_name

    check_name(name, source=path, key="name")
    description = c.string(doc, "description", default="")
    base_rel = c.string(doc, "base", required=True)
    base_path = scenario_path(base_rel, folder=path.parent)  # (a bare name: the spec's folder, then bundled)
    seed = c.integer(doc, "seed", default=0, minimum=0)
    raw_set = doc.get("set", [])
    if not isinstance(raw_set, list) or not all(isinstance(x, str) for x in raw_set):
        c.fail("set", "expected a list of \"KEY=VALUE\" strings")
    sets = tuple(raw_set) + tuple(overrides)
    if not base_path.exists():  # (the hint is of the name as given, not of the spec's folder joined to it)
        c.fail("base", f"{base_path}: file not found{bundled_hint(Path(base_rel))}")
    try:
        base_data = read_toml(base_path)
    except ScenarioError as exc:
        c.fail("base", f"{base_path}: {exc.problem}")
    base_data = apply_overrides(base_data, sets, source=path)
    raw_axes = doc.get("axes", [])
    if not isinstance(raw_axes, list) or not all(isinstance(x, dict) for x in raw_axes):
        c.fail("axes", "expected an array of tables ([[axes]])")
    if not raw_axes:
        c.fail("axes", "a sweep needs at least one [[axes]] table")
    axes, seen = [], set()
    for i, at in enumerate(raw_axes):
        axes.append(_axis(Checker(path, f"axes[{i}]"), at, base_data))
        if axes[-1].key in seen:
            Checker(path, f"axes[{i}]").fail("key", f"{axes[-1].key!r} is swept by an earlier axis")
        seen.add(axes[-1].key)
    _check_base(c, base_data, base_path, base_rel, sets, overrides, seen)
    has_random = any(a.random for a in axes)
    samples = c.integer(doc, "samples", default=1, minimum=1, maximum=100000)
    if "samples" in doc and not has_random and samples != 1:
        c.fail("samples", "only applies with a random axis (one with `distribution`)")
    if has_random and "samples" not in doc:
        c.fail("samples", "missing: the number of random draws per grid point")
    summary = _summary(c, doc, base_data, axes)
    notes = unused_override_notes(tuple(raw_set), tuple(overrides), [a.key for a in axes])
    return Spec(path=path, name=name, description=description, base_path=base_path, base_data=base_data,
                seed=seed, samples=samples, overrides=sets, axes=tuple(axes), summary=summary, notes=notes)


def _covers(key: str, inner: str) -> bool:
    """Whether setting ``key`` replaces ``inner`` (the same key path, or one inside its table or list)."""
    return inner == key or inner.startswith(key + ".") or inner.startswith(key + "[")


def unused_override_notes(sets, overrides, axis_keys) -> tuple:
    """One ``note:`` line per key of the spec's ``set`` (``sets``) or of ``--set`` (``overrides``)
    that every run replaces: a key an axis sets, or one inside a table or list an axis sets (the
    axes apply last), ``name`` (each run is named NAME_INDEX) and ``seed`` (each run's is drawn
    from the spec's seed). A key set more than once is named once, as the last override to set
    it (the one in force before the axes)."""
    last = {}
    for label, items in (("set", sets), ("--set", overrides)):
        for item in items:
            key = item.split("=", 1)[0].strip()
            last.pop(key, None)  # (re-inserted: the order of the lines is that of the last setting)
            last[key] = label
    notes = []
    for key, label in last.items():
        axis = next((a for a in axis_keys if _covers(a, key)), None)
        if axis is not None:
            notes.append(f"note: {label} {key}: the sweep's axis {axis!r} sets it in every run (the axes apply "
                         "last): this value is not used")
        elif _covers("name", key):
            notes.append(f"note: {label} {key}: the sweep names every run NAME_INDEX from its spec's name: "
                         "this value is not used")
        elif _covers("seed", key):
            notes.append(f"note: {label} {key}: the sweep gives every run its own seed drawn from the spec's "
                         "seed (an axis of `seed` chooses them): this value is not used")
    return tuple(notes)


def _check_base(c: Checker, base_data: dict, base_path: Path, base_rel: str, sets, overrides, axis_keys) -> None:
    """The base with its overrides must be a valid scenario on its own, except for what the
    axes replace in every run: a mistake there (a misspelt override key, say) is reported as
    the override's or the base's, not as a problem of the first run; every problem of several
    (a swapped agent model: :class:`~formation_mj.errors.ScenarioErrors`) so, one line each."""
    try:
        scenario_from_dict(base_data, source=str(base_path), base_dir=base_path.parent)
    except ScenarioError as exc:
        found = [_base_error(c, e, base_rel, sets, overrides, axis_keys)
                 for e in (exc.errors if isinstance(exc, ScenarioErrors) else (exc,))]
        found = [e for e in found if e is not None]
        if found:
            raise scenario_errors(found) from None


def _base_error(c: Checker, exc: ScenarioError, base_rel: str, sets, overrides, axis_keys) -> ScenarioError | None:
    """One problem of the base, named as the override's that set its key or as the base's;
    None when every run replaces that key (an axis: the runs are checked one by one, jobs)."""
    key = exc.key or ""
    keys = getattr(exc, "keys", ()) or (key,)  # (duration / sim.timestep: an error of both)
    if any(kk == k or kk.startswith(k + ".") for kk in keys for k in axis_keys):
        return None
    cli = {item.split("=", 1)[0].strip() for item in overrides}
    for item in reversed(sets):  # (the last one to set a key is the one in force)
        k = item.split("=", 1)[0].strip()
        for kk in keys:
            if kk == k or kk.startswith(k + "."):
                return ScenarioError(c.source, f"--set {k}" if k in cli else f"set {k}",
                                     getattr(exc, "problems", {}).get(kk, exc.problem))
    given = f" (with {' '.join(f'--set {item}' for item in overrides)})" if overrides else ""
    return ScenarioError(c.source, "base", f"{base_rel}{given}: {key + ': ' if key else ''}{exc.problem}")


def _summary(c: Checker, doc: dict, base_data: dict, axes) -> dict | None:
    """The optional [summary] table: x, a number every run's scenario has (the base's, or every
    value of the grid axis whose table holds it), and the metrics to plot."""
    if "summary" not in doc:
        return None
    st = c.table(doc, "summary")
    cs = c.sub("summary")
    cs.unknown(st, SUMMARY_KEYS)
    x = cs.string(st, "x", required=True)
    under = [a for a in axes if x.startswith(a.key + ".") and not a.random]
    where = [(f"axis {a.key}'s value {i}", {a.key: v}) for a in under for i, v in enumerate(a.values)] or [
        ("the base scenario", base_data)]
    for what, data in where:
        try:
            value = get_path(data, x)
        except KeyError:
            cs.fail("x", f"{x} is not set in {what}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            cs.fail("x", f"{x} in {what} is not a number")
    names = st.get("metrics")
    if not isinstance(names, list) or not names or not all(isinstance(k, str) and k for k in names):
        cs.fail("metrics", "expected a non-empty list of metric names")
    return {"x": x, "metrics": list(names)}


def _axis(c: Checker, at: dict, base_data: dict) -> Axis:
    c.unknown(at, AXIS_KEYS)
    key = c.string(at, "key", required=True)
    try:
        apply_overrides(base_data, [f"{key}=0"])  # the key path itself must be well formed
    except ScenarioError as exc:
        c.fail("key", exc.problem)
    if "values" in at:
        if "distribution" in at:
            c.fail("values", "give either values (a grid) or distribution (random draws), not both")
        extra = [k for k in at if k not in ("key", "values")]
        if extra:
            c.fail(extra[0], "only applies to a random axis (with `distribution`)")
        vals = at["values"]
        if not isinstance(vals, list) or not vals:
            c.fail("values", "expected a non-empty list of values")
        return Axis(key=key, values=tuple(vals))
    dist = c.choice(at, "distribution", DISTRIBUTIONS, required=True)
    allowed = {"uniform": ({"low", "high"}, {"spread"}), "normal": ({"mean", "std"}, {"spread"}),
               "lognormal": ({"sigma"}, {"sigma", "median"})}[dist]
    given = {k for k in at if k not in ("key", "distribution", "base")}
    if not any(given == s or given <= s and s - given <= {"median"} for s in allowed):
        want = " or ".join("{" + ", ".join(sorted(s)) + "}" for s in allowed)
        c.fail("distribution", f"{dist} takes {want}; got {', '.join(sorted(given)) or 'no parameters'}")
    params = {}
    for k in sorted(given):
        params[k] = c.number(at, k, nonneg=k in ("spread", "std", "sigma"),
                             positive=k == "median")
    if dist == "uniform" and "low" in params and params["high"] <= params["low"]:
        c.fail("high", f"{params['high']:g} must be above low ({params['low']:g})")
    relative = "spread" in params or (dist == "lognormal" and "median" not in params)
    base = None
    if "base" in at:
        base = at["base"]
        if not isinstance(base, (int, float, list)) or isinstance(base, bool):
            c.fail("base", "expected a number or a list of numbers")
        arr = c.array_value(base, "base", (None,) * np.ndim(base)) if isinstance(base, list) else None
        base = arr.tolist() if arr is not None else float(base)
    elif relative:
        try:
            base = get_path(base_data, key)
        except KeyError:
            c.fail("base", f"{key} is not set in the base scenario: give the centre of the draws as `base`")
        if isinstance(base, bool) or not isinstance(base, (int, float, list)):
            c.fail("base", f"the base scenario's {key} is not numeric")
        base = c.array_value(base, "base", (None,) * np.ndim(base)).tolist() if isinstance(base, list) else float(base)
    return Axis(key=key, distribution=dist, params=params, base=base)


#: The most runs a sweep may have unless ``--max-runs`` lifts the cap (every run is validated,
#: and its row and error norms kept in memory, before the table is written).
MAX_RUNS = 10000


def run_count(spec: Spec) -> int:
    """The number of runs of the sweep (grid points x samples), computed without building them."""
    return math.prod(len(a.values) for a in spec.grid_axes) * spec.samples


def check_size(spec: Spec, max_runs: int = MAX_RUNS) -> int:
    """The run count, or ScenarioError when it exceeds ``max_runs`` (before anything is built)."""
    count = run_count(spec)
    if count > max_runs:
        raise ScenarioError(spec.path, "axes", f"{count:,} runs (grid points x samples) is more than the cap of "
                                               f"{max_runs:,}; use fewer values or samples, or raise the cap with "
                                               "--max-runs N")
    return count


def jobs(spec: Spec, *, keep_dir: Path | None = None, max_runs: int = MAX_RUNS) -> list[Job]:
    """Every run of the sweep, each validated as a full scenario (ScenarioError otherwise)."""
    check_size(spec, max_runs)
    grid = spec.grid_axes
    rand = spec.random_axes
    points = list(itertools.product(*[a.values for a in grid])) if grid else [()]
    children = np.random.SeedSequence(spec.seed).spawn(spec.samples)
    draws = []
    for j in range(spec.samples):
        rng = np.random.default_rng(children[j])
        draws.append({a.key: a.draw(rng) for a in rand})
    sample_seeds = [int(ch.generate_state(1, dtype=np.uint32)[0]) for ch in children]
    out = []
    width = len(str(len(points) * spec.samples - 1))
    for g, point in enumerate(points):
        for j in range(spec.samples):
            index = g * spec.samples + j
            values = dict(zip([a.key for a in grid], point))
            values.update(draws[j])
            name = f"{spec.name}_{index:0{width}d}"
            upd = dict(values)
            upd["name"] = name
            if "seed" not in values:
                upd["seed"] = sample_seeds[j]
            if "duration" in draws[j]:  # a drawn duration: on the step grid, as the run simulates it
                upd["duration"] = values["duration"] = _on_step_grid(set_values(spec.base_data, upd,
                                                                                source=spec.path), values["duration"])
            where = f"run {index} ({_describe(values)})"
            try:
                data = set_values(spec.base_data, upd, source=spec.path)
                sc = scenario_from_dict(data, source=f"{spec.path}: {where}", base_dir=spec.base_path.parent)
            except ScenarioError as exc:  # (each problem of several on its own line, all named by the run)
                raise scenario_errors([ScenarioError(spec.path, f"{where}", f"{e.key + ': ' if e.key else ''}{e.problem}")
                                       for e in (exc.errors if isinstance(exc, ScenarioErrors) else (exc,))]) from None
            out.append(Job(index=index, name=name, values=values, grid_point=g, sample=j,
                           seed=upd.get("seed", values.get("seed")), data=data, source=str(spec.base_path),
                           base_dir=str(spec.base_path.parent), keep_dir=str(keep_dir) if keep_dir else None,
                           memory=_memory_estimate(sc),
                           validated=(data_digest(data), dataclasses.replace(sc, source=Path(spec.base_path)))))
    return out


def _on_step_grid(data: dict, duration):
    """A randomly drawn ``duration`` as the nearest whole number of the run's sim.timestep steps
    (a scenario's duration must be one; the run simulated that many steps before it had to be):
    unchanged where the timestep is not a positive number (validation then names it)."""
    try:
        h = get_path(data, "sim.timestep")
    except KeyError:
        h = 0.01  # (the scenario's default)
    if isinstance(duration, bool) or not isinstance(duration, float) or isinstance(h, bool) \
            or not isinstance(h, (int, float)) or not h > 0 or round(duration / h) < 1:
        return duration
    return float(f"{round(duration / h) * h:.12g}")


def check_memory(job_list: list[Job], workers: int) -> None:
    """The largest runs, one per worker at once, must fit in the available memory (exit 2)."""
    from ..simulation.memory import available_memory

    if not job_list:
        return
    at_once = min(workers, len(job_list))
    need = sorted(j.memory for j in job_list)[-at_once:]
    have = available_memory()
    if sum(need) > have:
        raise ScenarioError(job_list[0].source, "duration",
                            f"{at_once} runs at once need about {sum(need) / 2**30:.3g} GiB, more than the "
                            f"{have / 2**30:.3g} GiB available; use fewer --workers, raise output.log_every or "
                            "shorten the runs")


def _describe(values: dict) -> str:
    parts = []
    for k, v in values.items():
        if isinstance(v, float):
            parts.append(f"{k}={v:.4g}")
        elif isinstance(v, list):
            parts.append(f"{k}=[{', '.join(f'{x:.4g}' if isinstance(x, float) else str(x) for x in v)}]"
                         if all(not isinstance(x, list) for x in v) else f"{k}=[...]")
        else:
            parts.append(f"{k}={v}")
    return ", ".join(parts)


# ----------------------------------------------------------------------------- one run
def extra_metrics(result) -> dict:
    """Integral error measures over the recorded rows (sum over every decomposed component)."""
    t = result.t
    e = result.e
    sq = (e ** 2).sum(axis=(1, 2))
    ab = np.abs(e).sum(axis=(1, 2))

    def trapz(y):
        return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if len(t) > 1 else 0.0

    return {"ise": trapz(sq), "iae": trapz(ab), "itae": trapz(t * ab),
            "max_abs_T": float(np.abs(result.T).max()) if result.T.size else 0.0}


def run_job(job: Job, *, keep_payload: bool = False, paths: dict | None = None) -> dict:
    """Runs one job; returns its metrics and error-norm time series (plain data, picklable).

    With ``job.keep_dir`` the run's NAME.npz/.json are written there (a worker on the driver's
    file system); with ``keep_payload`` they are returned instead, as ``result["keep"] =
    {"arrays": {...}, "doc": {...}}``, for the driver to write (a Ray worker). ``paths`` maps a
    worker-local folder to the driver's (file bundles, see :class:`Bundle`): the record shows
    the driver's paths."""
    from .. import _gl  # noqa: F401  (before mujoco)
    from ..sinks import metrics as metrics_mod
    from ..simulation.runner import run

    from ..model.builder import reusing_agents

    sc = _scenario(job)
    with reusing_agents():  # (the estimate model's agent file, checked and compiled once per process)
        plant = _plant(sc)
        result = run(sc, plant=plant)
    kwargs = {"ctrl_range": plant.ctrl_range()} if hasattr(plant, "ctrl_range") else {}
    m = metrics_mod.compute(result, threshold=sc.metrics.threshold, after=sc.metrics.after, duration=sc.duration,
                            scenario=sc, **kwargs)  # as `formation-mj run` computes them
    m.update(extra_metrics(result))
    e = np.abs(result.e)
    e_L, e_E = metrics_mod.row_max(e[:, 0]), (metrics_mod.row_max(e[:, 1:]) if e.shape[1] > 1
                                              else np.zeros(len(result.t)))
    norms = {"max_abs_e": np.maximum(e_L, e_E), "max_abs_e_L": e_L, "max_abs_e_E": e_E,
             "max_abs_e_q": metrics_mod.row_max(np.abs(result.e_q))}  # (where the agents are vs should be)
    out = {"index": job.index, "metrics": m, "t": result.t, "norms": norms}
    if job.keep_dir or keep_payload:
        from ..outputs import json_safe as _json_safe

        doc = {"values": job.values, "scenario": _repath(sc.resolved, paths or {}), "metrics": _json_safe(m)}
        if keep_payload:
            out["keep"] = {"arrays": result.arrays(), "doc": doc}
        else:
            _write_kept(Path(job.keep_dir), job.name, result.arrays(), doc)
    return out


def _memory_estimate(sc) -> int:
    from ..simulation.memory import memory_estimate

    return memory_estimate(sc)


def data_digest(data: dict) -> str:
    """A digest of a scenario document (its JSON form, keys sorted)."""
    import hashlib

    return hashlib.sha256(json.dumps(data, sort_keys=True, default=repr).encode()).hexdigest()


def _scenario(job: Job):
    """The job's Scenario: the one the driver validated ``job.data`` to, if ``data`` is still
    that document; else ``data`` validated here."""
    if job.validated is not None and job.validated[0] == data_digest(job.data):
        return job.validated[1]
    return scenario_from_dict(job.data, source=job.source, base_dir=job.base_dir)


#: Plants built in this process, by everything their build can read (a sweep's runs mostly
#: share one model). Only the last one is kept: a plant of a large group is big, and the memory
#: check counts one run per worker. A run never changes its plant's model (it simulates in the
#: plant's MjData, reset before and after: Plant.scratch); tests/test_sweep.py checks a reused
#: plant gives the fresh one's arrays bit for bit.
_PLANTS: dict = {}
_PLANTS_KEPT = 1


def _plant(sc):
    """The scenario's plant, built once per process for each distinct model (a few ms of the
    per-run overhead: the model is composed, compiled and checked)."""
    import pickle

    from .. import controllers
    from ..simulation.runner import build_plant

    try:
        st = os.stat(sc.agents.model)
        states = controllers.state_count(controllers.get(sc.controller), sc.controller_params)  # what the build reads
        key = pickle.dumps((st.st_size, st.st_mtime_ns, sc.agents, sc.sim, sc.obstacles, sc.controller, states))
    except Exception:  # noqa: BLE001  (anything unpicklable or unstattable: build it, as without a cache)
        return build_plant(sc)
    plant = _PLANTS.get(key)
    if plant is None:
        plant = build_plant(sc)
        while len(_PLANTS) >= _PLANTS_KEPT:
            _PLANTS.pop(next(iter(_PLANTS)))
        _PLANTS[key] = plant
    return plant


def _write_kept(keep: Path, name: str, arrays: dict, doc: dict) -> None:
    """A run's NAME.npz and NAME.json in the (staged) NAME.runs/ folder."""
    np.savez(keep / f"{name}.npz", **arrays)
    (keep / f"{name}.json").write_text(json.dumps(doc, indent=2, allow_nan=False, default=float))


def _repath(value, paths: dict):
    """``value`` with every string that starts with a key of ``paths`` re-rooted at its value."""
    if not paths:
        return value
    if isinstance(value, dict):
        return {k: _repath(v, paths) for k, v in value.items()}
    if isinstance(value, list):
        return [_repath(v, paths) for v in value]
    if isinstance(value, str):
        for local, origin in paths.items():
            if value == local or value.startswith(local + os.sep):
                return origin + value[len(local):]
    return value


def reason(exc: BaseException) -> str:
    """A one-line reason for a failed run: the exception's type and the first line of its message."""
    text = str(exc).strip()
    first = text.splitlines()[0] if text else ""
    if isinstance(exc, ScenarioError):
        return first
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def guarded_job(job: Job, **kwargs) -> dict:
    """:func:`run_job`, a job that raises becoming ``{"index", "error": one-line reason}``
    (a failed row of the table) instead of ending the sweep. Ctrl-C still propagates."""
    try:
        return run_job(job, **kwargs)
    except Exception as exc:  # noqa: BLE001  (any failure of one run is that run's row)
        return {"index": job.index, "error": reason(exc)}


# ----------------------------------------------------------------------------- files a job carries
#: The scenario keys that name a file (an MJCF agent: the plant's, the controller's estimate).
FILE_KEYS = ("agents", "estimate")


@dataclasses.dataclass(frozen=True)
class Bundle:
    """The bytes of one agent file and of every file it references (``<include>``, meshes,
    textures, height fields, skins), with their layout relative to one another: what a Ray
    worker writes into a folder of its own and reads instead of the driver's paths.

    ``files`` is ``((relative path, bytes), ...)``; ``entry`` the agent file's relative path;
    ``root`` the driver's folder the relative paths start from (for the records only)."""

    files: tuple
    entry: str
    root: str
    digest: str


def bundle_of(path) -> Bundle:
    """The :class:`Bundle` of the agent file ``path`` (ScenarioError when it cannot be carried)."""
    import hashlib

    from ..inputs import MAX_MODEL_BYTES, NotRegular, read_regular

    entry = Path(os.path.abspath(path))
    found, todo, seen = [], [entry], set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        try:
            data = read_regular(p, limit=MAX_MODEL_BYTES)
        except NotRegular as exc:
            raise ScenarioError(str(entry), "file", f"{p}: {exc}") from None
        except OSError as exc:
            raise ScenarioError(str(entry), "file", f"{p}: {exc.strerror or exc}") from None
        found.append((p, data))
        if p.suffix.lower() == ".xml":
            todo.extend(_referenced(entry, p, data))
    root = Path(os.path.commonpath([str(p.parent) for p, _ in found]))
    files = tuple(sorted((str(p.relative_to(root)), data) for p, data in found))
    h = hashlib.sha256()
    for rel, data in files:
        h.update(rel.encode() + b"\0" + hashlib.sha256(data).digest())
    return Bundle(files=files, entry=str(entry.relative_to(root)), root=str(root), digest=h.hexdigest())


def _referenced(entry: Path, path: Path, data: bytes) -> list:
    """The existing files an MJCF file names in ``file=`` attributes, looked up as MuJoCo does:
    against the agent file's folder and the compiler's asset folders (and, for safety, the
    naming file's own folder). A name that exists nowhere is left to MuJoCo to report."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(data.decode("utf-8"))
    except (ET.ParseError, UnicodeDecodeError):
        return []  # MuJoCo reports it, on the driver, when the run is validated
    bases = [entry.parent] + ([path.parent] if path.parent != entry.parent else [])
    dirs = list(bases)
    for comp in root.iter("compiler"):
        for key in ("assetdir", "meshdir", "texturedir"):
            if comp.get(key):
                dirs.extend(Path(os.path.abspath(b / comp.get(key))) for b in bases)
    out = []
    for el in root.iter():
        name = el.get("file")
        if not name:
            continue
        if Path(name).is_absolute():
            raise ScenarioError(str(path), f"<{el.tag} file=\"{name}\">",
                                "an absolute path cannot be carried to a Ray worker; make it relative to the agent file")
        out.extend(Path(os.path.abspath(d / name)) for d in dirs if (d / name).is_file())
    return out


def job_bundles(job: Job, cache: dict) -> dict:
    """{section: Bundle} of the files ``job`` reads (``cache``: path -> Bundle, shared by jobs)."""
    from ..model.agents import resolve_agent_path

    out = {}
    for section in FILE_KEYS:
        table_ = job.data.get(section)
        if isinstance(table_, dict) and isinstance(table_.get("model"), str):
            path = os.path.abspath(resolve_agent_path(table_["model"], Path(job.base_dir)))
            if path not in cache:
                cache[path] = bundle_of(path)
            out[section] = cache[path]
    return out


#: Bundles written out in this worker process: digest -> local folder (each once per process).
_LOCAL_FILES: dict = {}


def _local_folder(bundle: Bundle) -> Path:
    import atexit
    import shutil
    import tempfile

    folder = _LOCAL_FILES.get(bundle.digest)
    if folder is None:
        folder = Path(tempfile.mkdtemp(prefix="formation_mj-files-"))
        atexit.register(shutil.rmtree, folder, True)
        for rel, data in bundle.files:
            dest = folder / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
        _LOCAL_FILES[bundle.digest] = folder
    return folder


def localize(job: Job, bundles: dict) -> tuple[Job, dict]:
    """``job`` reading the bundles' bytes from worker-local copies, never the driver's paths;
    and the {local folder: driver folder} map for its records."""
    data = dict(job.data)
    paths = {}
    for section, bundle in bundles.items():
        folder = _local_folder(bundle)
        data[section] = dict(data[section])
        data[section]["model"] = str(folder / bundle.entry)
        paths[str(folder)] = bundle.root
    return dataclasses.replace(job, data=data, base_dir=str(next(iter(paths), job.base_dir)), keep_dir=None,
                               validated=None), paths  # (validated here: its files are at other paths)


def _ray_task(job: Job, keep: bool, sections: tuple, *bundles) -> dict:
    """One job on a Ray worker: its files from the object store, its outputs returned."""
    job, paths = localize(job, dict(zip(sections, bundles)))
    out = guarded_job(job, keep_payload=keep, paths=paths)
    try:
        import ray

        out["node"] = ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001  (the node is only reported)
        pass
    return out


# ----------------------------------------------------------------------------- executors
# Workers are forked from a fork server that has imported the package once (its imports take
# about a second, as long as a whole run of the bundled sweep), instead of spawned fresh. The
# parent itself is never forked: its MuJoCo callbacks, numba state and rerun threads are not
# fork-safe; the server is a fresh interpreter that only imports (it keeps the environment of
# the first pool this process starts). Where fork servers do not exist, workers are spawned.
_PRELOAD = ["formation_mj.commands._preload"]


def _pool_context():
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(_PRELOAD)  # used when the server starts (once per process)
    return ctx


def _worker_init() -> None:
    """Loads the compiled kernels before the first job (a no-op in workers forked from the
    preloaded server, which has them already)."""
    from . import _preload  # noqa: F401


def _pool_worker_init() -> None:
    """A sweep worker leaves Ctrl-C to the parent (which terminates the pool at once)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _worker_init()


def _indexed(item):
    """(k, the pickled result of job k, its timing in the worker): the result is serialised
    here, so that the job's time includes it (the pool then only copies the bytes)."""
    import pickle
    import time

    start = time.perf_counter()
    k, job = item
    r = guarded_job(job)
    payload = pickle.dumps(r, protocol=pickle.HIGHEST_PROTOCOL)
    return k, payload, {"job_s": time.perf_counter() - start, "sim_s": r.get("metrics", {}).get("wall_time_s")}


def run_pool(job_list: list[Job], workers: int, log=None, *, sink=None, timings: list | None = None
             ) -> tuple[list, bool]:
    """Runs the jobs in local worker processes; (results in job order, interrupted).

    A job that raises gives ``{"index", "error"}`` (a failed row). Results are taken in the
    order they complete; ``sink(k, result)``, when given, is stored instead of the result (the
    sweep keeps only what the table needs). On Ctrl-C (or SIGTERM, which the CLI turns into
    one) the workers are terminated at once; the results of the runs that finished are
    returned, the others are None. ``timings``, when given, is filled with one
    ``{"job_s", "sim_s"}`` per finished job, in job order: the job's wall time in its worker
    (from taking the job to its serialised result) and its simulation's (the step loop,
    ``Result.wall_time``; None for a failed run)."""
    import pickle

    results = [None] * len(job_list)
    timed = [None] * len(job_list)
    pool = _pool_context().Pool(processes=max(1, min(workers, len(job_list))), initializer=_pool_worker_init)
    interrupted = False
    try:
        for done, (k, payload, timing) in enumerate(pool.imap_unordered(_indexed, list(enumerate(job_list))), 1):
            r = pickle.loads(payload)
            timed[k] = timing
            results[k] = sink(k, r) if sink else r
            if log:
                log(f"  [{done}/{len(job_list)}] {job_list[k].name}" + (f" failed: {r['error']}" if "error" in r
                                                                        else ""))
        pool.close()
    except KeyboardInterrupt:
        interrupted = True
        pool.terminate()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    if timings is not None:
        timings[:] = [x for x in timed if x is not None]
    return results, interrupted


#: Host names that are this machine's loopback interface.
LOOPBACK = ("127.0.0.1", "localhost", "::1")
#: What Ray's driver needs, read when ray is imported, to stay on 127.0.0.1 with a loopback
#: cluster: on Linux, Ray turns a loopback bootstrap address (and ``_node_ip_address``) into
#: the machine's interface address, where a cluster bound to 127.0.0.1 is not listening; with
#: this variable at 0 it keeps loopback addresses loopback (its meaning on Windows and macOS,
#: where Ray clusters are off by default). Set only for a loopback address.
RAY_LOOPBACK_ENV = ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
SHIP_MODES = ("package", "package+deps")


def _split_address(address: str) -> tuple[str | None, int | None]:
    """(host, port) of ``HOST:PORT`` or ``ray://HOST:PORT``; (None, None) for ``auto``."""
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return None, None
    return host.strip("[]"), int(port)


def _effective(address: str) -> str:
    """``auto`` is the RAY_ADDRESS environment variable when that is set (as Ray reads it)."""
    if address == "auto" and os.environ.get("RAY_ADDRESS"):
        return os.environ["RAY_ADDRESS"]
    return address


def _unreachable(address: str, timeout: float, why: str):
    return ScenarioError(None, f"--ray {address}", f"cannot reach Ray within {timeout:g} s ({why}); "
                                                   "check the address or raise --ray-timeout")


def _probe(address: str, timeout: float) -> None:
    """A ``HOST:PORT`` or ``ray://HOST:PORT`` Ray address must accept a TCP connection within
    ``timeout`` s (``auto`` with RAY_ADDRESS set: that address)."""
    import socket

    host, port = _split_address(_effective(address))
    if host is None:
        return  # 'auto': Ray resolves it (bounded by _probe_init)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        why = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or type(exc).__name__)
        raise _unreachable(address, timeout, why) from None


_PROBE_SCRIPT = """
import sys
import ray
ray.init(address=sys.argv[1], log_to_driver=False, configure_logging=False)
try:
    print("GCS", ray.get_runtime_context().gcs_address, flush=True)
except Exception:
    print("GCS", flush=True)
ray.shutdown()
"""


def _ray_env(address: str, resolved: str | None = None) -> dict:
    """The environment for a Ray driver reaching ``address``: loopback kept loopback."""
    env = dict(os.environ)
    host, _ = _split_address(resolved or _effective(address))
    if host in LOOPBACK or (host is None and address == "auto"):
        env.setdefault(*RAY_LOOPBACK_ENV)
    return env


def _probe_init(address: str, timeout: float) -> str | None:
    """Connects a throw-away driver process to ``address``, killed after ``timeout`` s: Ray's
    own connect retries for minutes on any address form (a stale ``auto``, a ``ray://`` or
    ``HOST:PORT`` that accepts connections but does not answer). Returns the cluster's GCS
    address as the probe saw it (None where Ray does not say, e.g. a ``ray://`` client)."""
    import subprocess

    try:
        p = subprocess.run([sys.executable, "-c", _PROBE_SCRIPT, address], capture_output=True, text=True,
                           timeout=timeout, env=_ray_env(address), stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise _unreachable(address, timeout, "no Ray answer") from None
    if p.returncode != 0:
        lines = [ln.strip() for ln in p.stderr.splitlines() if ln.strip()]
        errs = [ln for ln in lines if "Error" in ln.split(":", 1)[0]] or lines or ["the probe failed"]
        raise ScenarioError(None, f"--ray {address}", f"cannot reach Ray: {errs[-1]}")
    gcs = [ln.split(None, 1)[1:] for ln in p.stdout.splitlines() if ln.startswith("GCS")]
    return gcs[-1][0].strip() if gcs and gcs[-1] else None


def runtime_env(ship: str | None) -> dict | None:
    """The Ray ``runtime_env`` that ships formation_mj to the workers: ``package`` uploads this
    package's source (``py_modules``: nodes need its dependencies installed); ``package+deps``
    also asks Ray to pip-install the dependencies the installed distribution declares."""
    if not ship:
        return None
    import formation_mj  # (the whole package, wherever this module sits in it)

    env = {"py_modules": [str(Path(formation_mj.__file__).resolve().parent)], "excludes": ["__pycache__", "*.pyc"]}
    if ship == "package+deps":
        from importlib import metadata

        try:
            reqs = metadata.requires("formation-mj") or []
        except metadata.PackageNotFoundError:
            reqs = []
        env["pip"] = [r for r in reqs if "extra ==" not in r]
    return env


def connect_ray(address: str, workers: int | None, timeout: float, ship: str | None = None):
    """Initializes Ray for a sweep; (the ray module, whether this call started it). Every
    address form but ``local`` is probed first, bounded by ``timeout`` (ScenarioError)."""
    if "ray" not in sys.modules:
        try:
            import importlib.util

            if importlib.util.find_spec("ray") is None:
                raise ImportError
        except (ImportError, ValueError):
            raise ScenarioError(None, "--ray", "ray is not installed (pip install 'formation-mj[ray]')") from None
    resolved = None
    if address != "local":
        _probe(address, timeout)
        resolved = _probe_init(address, timeout)
    target = address
    if address == "auto" and resolved:
        target = resolved  # what the probe reached: not a newer cluster started meanwhile
    env = _ray_env(address, resolved)
    if "ray" not in sys.modules:
        for k in RAY_LOOPBACK_ENV[:1]:
            if k in env and k not in os.environ:
                os.environ[k] = env[k]  # read when ray is imported
    elif RAY_LOOPBACK_ENV[0] in env and os.environ.get(RAY_LOOPBACK_ENV[0]) != RAY_LOOPBACK_ENV[1]:
        raise ScenarioError(None, f"--ray {address}", "ray was imported before the sweep could keep its driver on "
                                                      "the loopback address; set "
                                                      f"{'='.join(RAY_LOOPBACK_ENV)} before importing ray")
    import ray

    if ray.is_initialized():
        return ray, False
    try:
        if address == "local":
            ray.init(num_cpus=max(1, min(workers or 2, os.cpu_count() or 1)), include_dashboard=False,
                     log_to_driver=False, configure_logging=False, runtime_env=runtime_env(ship))
        else:
            ray.init(address=target, log_to_driver=False, configure_logging=False, runtime_env=runtime_env(ship))
    except (ConnectionError, RuntimeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ScenarioError(None, f"--ray {address}", f"cannot start or reach Ray: {first}") from None
    return ray, True


def _missing_package(exc) -> bool:
    text = str(exc)
    return "formation_mj" in text and ("No module named" in text or "ModuleNotFoundError" in text)


def run_ray(job_list: list[Job], address: str, workers: int | None = None, log=None, timeout: float = 30.0, *,
            ship: str | None = None, retries: int = 3, keep: bool = False, sink=None,
            stats: dict | None = None) -> tuple[list, bool]:
    """Runs the jobs as Ray tasks (``address = "local"``: a private local instance);
    (results in job order, interrupted), as :func:`run_pool`.

    Each task carries its files (:class:`Bundle`, one object-store copy per distinct file) and
    returns its outputs (``keep``: the per-run arrays, for the driver to write). Results are
    gathered as they complete (``ray.wait``). A job that raises is a failed row; a task lost
    with its node or worker is submitted again, at most ``retries`` times (then a failed
    row): the sweep resubmits rather than Ray's own ``max_retries`` so that each loss is seen
    and counted (``stats["retries"]``, and ``stats["nodes"]``: the nodes that ran jobs)."""
    ray, started = connect_ray(address, workers, timeout, ship)
    stats = {} if stats is None else stats
    stats.update(retries=0, nodes=set())
    try:
        cache = {}
        refs = {}
        args = []
        for job in job_list:
            bundles = job_bundles(job, cache)
            for b in bundles.values():
                if b.digest not in refs:
                    refs[b.digest] = ray.put(b)
            args.append((tuple(bundles), tuple(refs[b.digest] for b in bundles.values())))
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        pending = {}

        def submit(k, attempt):
            sections, brefs = args[k]
            ref = task.remote(dataclasses.replace(job_list[k], keep_dir=None, validated=None), keep, sections, *brefs)
            pending[ref] = (k, attempt)

        results = [None] * len(job_list)
        try:
            for k in range(len(job_list)):
                submit(k, 0)
            if log:
                log(f"  submitted {len(job_list)} jobs")
            done = 0
            while pending:
                refs_now = list(pending)
                ray.wait(refs_now, num_returns=1)  # the first to complete, then every one complete by now
                ready, _ = ray.wait(refs_now, num_returns=len(refs_now), timeout=0)
                for ref in ready:
                    k, attempt = pending.pop(ref)
                    r = _collect(ray, ref, job_list[k], attempt, retries, address)
                    del ref
                    if r is None:  # lost with its node: again
                        stats["retries"] += 1
                        if log:
                            log(f"  retrying {job_list[k].name} (attempt {attempt + 2}: its task was lost)")
                        submit(k, attempt + 1)
                        continue
                    if r.get("node"):
                        stats["nodes"].add(r["node"])
                    results[k] = sink(k, r) if sink else r
                    done += 1
                    if log:
                        where = f" on node {r['node'][:8]}" if r.get("node") else ""
                        log(f"  [{done}/{len(job_list)}] {job_list[k].name}{where}"
                            + (f" failed: {r['error']}" if "error" in r else ""))
        except KeyboardInterrupt:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            return results, True
        except BaseException:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
        return results, False
    finally:
        if started:
            ray.shutdown()


def _collect(ray, ref, job: Job, attempt: int, retries: int, address: str) -> dict | None:
    """The result of a finished task: a result dict (maybe a failed row), or None to retry."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:  # raised outside the job (guarded_job keeps its own)
        if _missing_package(exc):
            raise ScenarioError(None, f"--ray {address}", "the Ray workers cannot import formation_mj (No module "
                                                          "named 'formation_mj'); ship it with --ray-ship package, "
                                                          "or install formation-mj on every node") from None
        return {"index": job.index, "error": reason(exc.cause if getattr(exc, "cause", None) else exc)}
    except ray.exceptions.TaskCancelledError:
        raise KeyboardInterrupt from None
    except ray.exceptions.RayError as exc:  # the node, its worker or the result was lost
        if _missing_package(exc):
            raise ScenarioError(None, f"--ray {address}", "the Ray workers cannot import formation_mj; ship it with "
                                                          "--ray-ship package, or install formation-mj on every "
                                                          "node") from None
        if attempt < retries:
            return None
        return {"index": job.index, "error": f"lost {attempt + 1} times ({reason(exc)})"}


# ----------------------------------------------------------------------------- aggregation
def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return v


def table(job_list: list[Job], results: list[dict]) -> list[dict]:
    """One row per run: index, name, grid point, sample, seed, the axis values and the metrics;
    a run that failed has its one-line reason in ``error`` and no metrics."""
    rows = []
    for j, r in zip(job_list, results):
        row = {"index": j.index, "name": j.name, "grid_point": j.grid_point, "sample": j.sample, "seed": j.seed}
        row.update(j.values)
        if "error" in r:
            row["error"] = r["error"]
            rows.append(row)
            continue
        for k in METRIC_COLUMNS:
            if k in r["metrics"]:
                row[k] = r["metrics"][k]
        for k, v in r["metrics"].items():  # any other scalar figure (a controller's extra metrics)
            if k not in row and k not in ("settling_threshold", "steady_window_start", "real_time_factor",
                                          "diverged_reason") and (v is None or isinstance(v, (int, float))):
                row[k] = v
        rows.append(row)
    return rows


def csv_text(rows: list[dict]) -> str:
    cols = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(k)) for k in cols])
    return buf.getvalue()


SERIES = ("max_abs_e", "max_abs_e_L", "max_abs_e_E", "max_abs_e_q")


class SeriesStore:
    """The runs' error-norm series, kept on disk as they arrive (one small .npy per run, in the
    output set's staging area), so that a sweep's memory does not grow with its run count;
    :meth:`bands` reads them back a block of time columns at a time.

    Also checks, run by run, that they share one time grid (each run's ``t`` a prefix of the
    longest: runs that diverged stop early)."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir()
        self.t = None
        self.shared = True
        self.lengths = {}

    def add(self, k: int, result: dict) -> dict:
        """Stores run ``k``'s series; returns the result without them (what the sweep keeps)."""
        if "error" in result:
            return result
        t = result["t"]
        if self.shared:
            if self.t is None or len(t) > len(self.t):
                if self.t is not None and not np.array_equal(self.t, t[:len(self.t)]):
                    self.shared = False
                self.t = t
            elif not np.array_equal(t, self.t[:len(t)]):
                self.shared = False
        if self.shared:
            missing = np.full(len(t), np.nan)  # (a result without e_q: no band of it)
            np.save(self.folder / f"{k}.npy", np.stack([result["norms"].get(s, missing) for s in SERIES]))
            self.lengths[k] = len(t)
        return {key: v for key, v in result.items() if key not in ("t", "norms", "keep")}

    def bands(self, job_list: list[Job], done, grid_keys=(), block_bytes: int = 64 * 2**20) -> dict:
        """Percentiles across runs (per grid point) of the error norms over time.

        Returns {"t": array, "groups": [{"grid_point", "values", "runs", SERIES: (len(P), N)}]} or
        {} when the runs do not share one time grid (a swept duration or timestep). Runs that
        stopped early (diverged) count as missing after their end. ``done``: the indices of the
        runs that finished."""
        done = [k for k in done if k in self.lengths]
        if not self.shared or not done:
            return {}
        n_t = len(self.t)
        out = {"t": self.t, "percentiles": list(PERCENTILES), "groups": []}
        for g in sorted({job_list[k].grid_point for k in done}):
            members = [k for k in done if job_list[k].grid_point == g]
            first = job_list[members[0]]
            grp = {"grid_point": g, "values": {k: v for k, v in first.values.items() if k in grid_keys},
                   "runs": len(members)}
            arrays = {s: np.empty((len(PERCENTILES), n_t)) for s in SERIES}
            step = max(1, block_bytes // (8 * len(members) * len(SERIES)))
            for c0 in range(0, n_t, step):
                c1 = min(n_t, c0 + step)
                stack = np.full((len(SERIES), len(members), c1 - c0), np.nan)
                for i, k in enumerate(members):
                    run = np.load(self.folder / f"{k}.npy", mmap_mode="r")
                    hi = min(c1, run.shape[1])
                    if hi > c0:
                        stack[:, i, :hi - c0] = run[:, c0:hi]
                with warnings.catch_warnings():  # all-NaN columns (every run stopped) stay NaN
                    warnings.simplefilter("ignore", RuntimeWarning)
                    for si, s in enumerate(SERIES):
                        arrays[s][:, c0:c1] = np.nanpercentile(stack[si], PERCENTILES, axis=0)
            grp.update(arrays)
            out["groups"].append(grp)
        return out


def bands(job_list: list[Job], results: list[dict], grid_keys=()) -> dict:
    """:meth:`SeriesStore.bands` of results held in memory (a temporary store)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        store = SeriesStore(Path(tmp) / "series")
        for k, r in enumerate(results):
            store.add(k, r)
        return store.bands(job_list, range(len(results)), grid_keys)


def metric_percentiles(rows: list[dict], grid_keys) -> list[dict]:
    """p5..p95 of each numeric metric across the runs of each grid point (and 'all')."""
    groups = {}
    for r in rows:
        groups.setdefault(r["grid_point"], []).append(r)
    out = []
    for g, members in [("all", rows)] + sorted(groups.items()):
        entry = {"grid_point": g, "runs": len(members)}
        if g != "all":
            entry["values"] = {k: members[0][k] for k in grid_keys}
        stats = {}
        ok = [r for r in members if "error" not in r]  # failed runs have no metrics
        keys = [k for k in (ok[0] if ok else {}) if k not in ("index", "name", "grid_point", "sample", "seed")
                and k not in grid_keys]
        for k in keys:
            if k in TIMING_METRICS or k in ("steps", "diverged", "diverged_time"):
                continue
            vals = [r.get(k) for r in members]
            vals = [float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v)]
            if vals:
                stats[k] = {f"p{p}": float(np.percentile(vals, p)) for p in PERCENTILES}
                stats[k]["mean"] = float(np.mean(vals))
                stats[k]["n"] = len(vals)
        entry["diverged"] = sum(bool(r.get("diverged")) for r in members)
        entry["failed"] = len(members) - len(ok)
        entry["metrics"] = stats
        out.append(entry)
    return out


def summary_points(rows: list[dict], x: str, metric: str) -> list[dict]:
    """Per value of x (ascending): {x, n, missing, mean, std, p5, p50, p95, values} of the metric
    over the runs (a run whose metric is None, e.g. a target never found, counts as missing)."""
    out = []
    for xv in sorted({r[x] for r in rows}):
        vals = [r.get(metric) for r in rows if r[x] == xv]
        ok = [float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
        entry = {"x": xv, "n": len(ok), "missing": len(vals) - len(ok), "values": ok}
        if ok:
            entry.update(mean=float(np.mean(ok)), std=float(np.std(ok)),
                         **{f"p{p}": float(np.percentile(ok, p)) for p in (5, 50, 95)})
        out.append(entry)
    return out


def _plot_metrics_against(path, spec: Spec, rows: list[dict]) -> None:
    """One panel per summary metric: every run, the mean and the p5-p95 band against x."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, names = spec.summary["x"], spec.summary["metrics"]
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 4.2), squeeze=False)
    for ax, metric in zip(axes[0], names):
        pts = [p for p in summary_points(rows, x, metric) if p["n"]]
        for p in pts:
            ax.plot([p["x"]] * p["n"], p["values"], "o", color="0.6", ms=3.5, zorder=1)
        if pts:
            xs = [p["x"] for p in pts]
            ax.fill_between(xs, [p["p5"] for p in pts], [p["p95"] for p in pts], color="C0", alpha=0.2, lw=0,
                            label="p5-p95")
            ax.errorbar(xs, [p["mean"] for p in pts], yerr=[p["std"] for p in pts], color="C0", marker="s",
                        capsize=3, lw=1.6, label="mean +- std", zorder=3)
        missing = sum(p["missing"] for p in summary_points(rows, x, metric))
        ax.set_xlabel(x)
        ax.set_ylabel(metric + (f" ({missing} runs without a value)" if missing else ""))
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{spec.name}: {len(rows)} runs" + (f" - {spec.description}" if spec.description else ""),
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def error_unit(job_list: list[Job]) -> str:
    """The errors' unit over the runs' agents (validated on the driver): m (slide joints), rad
    (hinges), "m or rad" (both; also when a run's scenario is not at hand)."""
    from ..units import position_unit

    kinds = set()
    for j in job_list:
        if j.validated is None:
            return "m or rad"
        kinds.update(j.validated[1].agents.info.joint_types)
    return position_unit(kinds)


#: The figures the console summary gives per grid point (:func:`summary_text`).
SUMMARY_METRICS = ("steady_band_e_q", "max_abs_e_q", "steady_state_band", "ise", "control_effort")


def summary_units(job_list: list[Job]) -> dict:
    """{metric: unit} of :data:`SUMMARY_METRICS`, for the runs' joints (:func:`error_unit`; the
    effort's from the force unit): "m", "m^2 s", "N^2 s" for point masses, the hinge forms for
    arms, both joined by "or" for agents with both."""
    from ..units import force_unit

    unit = error_unit(job_list)
    kinds = set()
    for j in job_list:
        kinds.update(j.validated[1].agents.info.joint_types if j.validated is not None else ("slide", "hinge"))
    squared = lambda u: " or ".join(f"({x})^2" if " " in x else f"{x}^2" for x in u.split(" or "))
    return {"steady_band_e_q": unit, "max_abs_e_q": unit, "steady_state_band": unit,
            "ise": f"{squared(unit)} s", "control_effort": f"{squared(force_unit(kinds))} s"}


def steady_window_counts(results: list[dict]) -> dict:
    """How many of the runs (``results``, failed ones left out) never settled and so took the
    last 20 % of the run as their steady window: ``runs``; ``never_settled`` (settling_time
    None), ``last_20_percent`` (the steady_state_band's window then); the same two for e_q
    (``steady_band_e_q``'s own window); ``short`` (windows of very few rows,
    :func:`formation_mj.sinks.metrics.window_size`), ``e_q_short`` (the same of e_q's own band
    window, from its settling time; with [metrics] after it is the steady window)."""
    ms = [r["metrics"] for r in results if r is not None and "metrics" in r]
    rule_q = lambda m: (m.get("steady_band_e_q_window") or {}).get("rule")
    return {"runs": len(ms), "never_settled": sum(m.get("settling_time") is None for m in ms),
            "last_20_percent": sum(m.get("steady_window_rule") == "last_20_percent" for m in ms),
            "e_q_never_settled": sum("settling_time_e_q" in m and m["settling_time_e_q"] is None for m in ms),
            "e_q_last_20_percent": sum(rule_q(m) == "last_20_percent" for m in ms),
            "short": sum(bool((m.get("steady_window_size") or {}).get("short")) for m in ms),
            "e_q_short": sum(bool((m.get("steady_band_e_q_window") or {}).get("short")) and rule_q(m) != "metrics.after"
                             for m in ms)}


def steady_window_note(counts: dict) -> str | None:
    """One line saying how many runs never settled (their bands then of the last 20 % of the run,
    not of a steady state) or had a short steady window; None when all settled in time."""
    n = counts.get("runs", 0)
    parts = []
    if counts.get("never_settled"):
        tail = (": their steady_state_band is max |e| over the last 20 % of the run, not a settled band"
                if counts["last_20_percent"] else " (their bands are from [metrics] after)")
        parts.append(f"{counts['never_settled']} of {n} runs never settled (settling_time never){tail}")
    if counts.get("e_q_never_settled"):
        parts.append(f"{counts['e_q_never_settled']} of {n} never settled in e_q"
                     + (" (steady_band_e_q: of the last 20 % too)" if counts["e_q_last_20_percent"] else ""))
    if counts.get("short"):
        parts.append(f"{counts['short']} of {n} had a steady window of very few rows")
    if counts.get("e_q_short"):
        parts.append(f"{counts['e_q_short']} of {n} had an e_q band window (from e_q's settling time) of very few rows")
    if not parts:
        return None
    return "  note: " + "; ".join(parts) + "; run longer or set [metrics] after"


def plot_summary(path, spec: Spec, band: dict, rows: list[dict], grid_keys, *, unit: str = "m or rad") -> None:
    """Error-norm percentile bands per grid point and the spread of the steady-state band (or,
    with a [summary] table, its metrics against its x)."""
    if spec.summary:
        return _plot_metrics_against(path, spec, rows)
    fig = summary_figure(spec, band, rows, grid_keys, unit=unit)
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)


def summary_figure(spec: Spec, band: dict, rows: list[dict], grid_keys, *, unit: str = "m or rad"):
    """The figure of :func:`plot_summary` (a pyplot figure: the caller closes it): percentile
    bands per grid point of max |e(t)| (decomposed) and of max |e_q(t)| (the agents' own error
    q - q^d), and a box plot of the runs' steady band, every axis in ``unit``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, qx, bx) = plt.subplots(1, 3, figsize=(16, 4.5), gridspec_kw={"width_ratios": [2.2, 2.2, 1]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    labels = {}
    for g in sorted({r["grid_point"] for r in rows}):
        first = next(r for r in rows if r["grid_point"] == g)
        labels[g] = ", ".join(f"{k}={_short(first[k])}" for k in grid_keys) or "all runs"
    for a, series, name in ((ax, "max_abs_e", "max |e(t)|"), (qx, "max_abs_e_q", "max |e_q(t)|")):
        if band:
            t = band["t"]
            for k, grp in enumerate(band["groups"]):
                c = colors[k % len(colors)]
                p = np.maximum(grp[series], 1e-12)
                a.fill_between(t, p[0], p[4], color=c, alpha=0.15, lw=0)
                a.fill_between(t, p[1], p[3], color=c, alpha=0.3, lw=0)
                a.plot(t, p[2], color=c, lw=1.4, label=f"{labels[grp['grid_point']]} (n={grp['runs']})")
            a.set_yscale("log")
            a.set_xlabel("t [s]")
            a.set_ylabel(f"{name} [{unit}]  (p5-p95, p25-p75, median)")
        else:
            a.text(0.5, 0.5, "runs do not share a time grid: no bands", ha="center", transform=a.transAxes)
        a.grid(True, which="both", alpha=0.3)
    ax.set_title("decomposed e", fontsize=9)
    qx.set_title("physical e_q = q - q^d", fontsize=9)
    if band:
        ax.legend(fontsize=8, loc="best")
    metric = next((k for k in ("steady_band_e_q", "steady_state_band") if any(r.get(k) is not None for r in rows)),
                  "max_abs_e_E")
    data, names = [], []
    for g, lab in labels.items():
        vals = [r.get(metric) for r in rows if r["grid_point"] == g]
        data.append([v for v in vals if isinstance(v, (int, float)) and v is not None and math.isfinite(v)] or [np.nan])
        names.append(lab)
    bx.boxplot(data, whis=(5, 95))
    bx.set_xticks(range(1, len(names) + 1), names, rotation=20, fontsize=7, ha="right")
    bx.set_yscale("log")
    bx.set_ylabel(f"{metric} [{unit}] (whiskers p5-p95)")
    bx.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"{spec.name}: {len(rows)} runs", fontsize=10)
    fig.tight_layout()
    return fig


def _short(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[...]"
    if isinstance(v, dict):  # a swept table: its scalar members
        return "{" + ", ".join(f"{k}={_short(x)}" for k, x in v.items() if not isinstance(x, (list, dict))) + ", ...}"
    return str(v)


#: The members of a sweep output set (after the stem NAME); NAME.runs is a directory.
SUFFIXES = (".sweep.csv", ".sweep.bands.npz", ".sweep.png", ".sweep.json", ".runs")


def output_set(spec: Spec, out: Path, max_runs: int = MAX_RUNS):
    """The sweep's :class:`~formation_mj.outputs.OutputSet` (its per-run file names checked too)."""
    from ..outputs import OutputSet

    count = run_count(spec)
    width = len(str(max(count - 1, 0)))
    return OutputSet(out, spec.name, SUFFIXES, extra_names=(f"{spec.name}_{0:0{width}d}.json",))


def run_sweep(spec: Spec, out: Path, *, workers: int | None = None, ray_address: str | None = None,
              keep_runs: bool = False, log=None, max_runs: int = MAX_RUNS, ray_timeout: float = 30.0,
              ray_ship: str | None = None, ray_retries: int = 3, job_list: list[Job] | None = None) -> dict:
    """Builds, validates and runs every job, then writes the aggregated outputs; returns the document.
    ``job_list``: the spec's :func:`jobs`, when the caller has validated them already (``cmd``
    does, before it reaches Ray).

    On Ctrl-C the finished runs are kept: the table holds their rows, the document says
    ``"interrupted"`` (with the planned and finished counts). A run that raised is a row with
    its ``error`` (``"failed_runs"`` counts them)."""
    from ..outputs import partial_removed_note

    check_size(spec, max_runs)
    if job_list is None:
        job_list = jobs(spec, max_runs=max_runs)  # all validated before anything runs or --out is made
    workers = workers or os.cpu_count() or 1
    check_memory(job_list, 1 if ray_address else workers)
    with output_set(spec, out, max_runs) as outs:  # checked and locked before the first run
        doc = _run_sweep(spec, outs, job_list, workers=workers, ray_address=ray_address, keep_runs=keep_runs,
                         log=log, ray_timeout=ray_timeout, ray_ship=ray_ship, ray_retries=ray_retries)
        gone = outs.superseded()
        partial = outs.superseded_partial()
        partial_note = partial_removed_note(spec.name, out, partial, "sweep") if partial else None
    if gone and log:  # (committed: an earlier sweep's NAME.runs/ went, as `run` says of its members)
        log(superseded_note(spec.name, out, gone, keep_runs))
    if partial_note and log:  # (an earlier interrupted sweep's NAME.partial.sweep.*, as `run` says of its own)
        log(partial_note)
    return doc


def superseded_note(name: str, out: Path, gone, keep_runs: bool) -> str:
    """The note of an earlier sweep's members this one removed (its ``NAME.runs/`` when this
    sweep has no --keep-runs): the files in ``out`` are always one sweep's."""
    names = ", ".join(p.name + ("/" if p.suffix == ".runs" else "") for p in gone)
    why = "" if keep_runs or not any(p.name.endswith(".runs") for p in gone) else \
        "; --keep-runs keeps a sweep's runs"
    return (f"note: removed {names} of the earlier {name} sweep from {out}: this sweep did not write "
            f"{'it' if len(gone) == 1 else 'them'} (the files in {out} are always from one sweep{why})")


def _run_sweep(spec, outs, job_list, *, workers, ray_address, keep_runs, log, ray_timeout, ray_ship,
               ray_retries) -> dict:
    from .. import __version__
    from ..outputs import counted, json_safe

    keep_dir = outs.add_dir(".runs") if keep_runs else None
    if keep_dir is not None:  # (the jobs were validated before the output set had a staging folder)
        job_list = [dataclasses.replace(j, keep_dir=str(keep_dir)) for j in job_list]
    grid_keys = [a.key for a in spec.grid_axes]
    if log:
        where = f"Ray ({ray_address})" if ray_address else counted(min(workers, len(job_list)), "worker process")
        log(f"{spec.name}: {counted(len(job_list), 'run')} on {where}")
    store = SeriesStore(outs.staging_path(".sweep.csv").parent / ".series")

    def sink(k, r):
        if keep_dir is not None and "keep" in r:  # a Ray worker's outputs, written here
            _write_kept(keep_dir, job_list[k].name, r["keep"]["arrays"], r["keep"]["doc"])
        return store.add(k, r)

    stats = {}
    if ray_address:
        results, interrupted = run_ray(job_list, ray_address, workers, log, timeout=ray_timeout, ship=ray_ship,
                                       retries=ray_retries, keep=keep_runs, sink=sink, stats=stats)
    else:
        results, interrupted = run_pool(job_list, workers, log, sink=sink)
    planned = len(job_list)
    done = [k for k, r in enumerate(results) if r is not None]
    if interrupted and not done:
        raise KeyboardInterrupt  # nothing finished: the earlier outputs stay as they were
    if interrupted:  # the finished runs go to NAME.partial.sweep.*: the earlier complete set stays
        outs.divert_to_partial()
    band = store.bands(job_list, done, grid_keys)
    import shutil

    shutil.rmtree(store.folder, ignore_errors=True)  # (not an output: the staging area's scratch)
    job_list, results = [job_list[k] for k in done], [results[k] for k in done]
    rows = table(job_list, results)
    if spec.summary:  # its x as a column of every row (a swept table's member, e.g. agents.count)
        for j, row in zip(job_list, rows):
            row.setdefault(spec.summary["x"], get_path(j.data, spec.summary["x"]))
    failed = [r for r in rows if "error" in r]
    doc = {
        "formation_mj": __version__, "run_id": outs.run_id, "spec": str(spec.path), "name": spec.name,
        "base": str(spec.base_path),
        "seed": spec.seed, "samples": spec.samples, "set": list(spec.overrides),
        "axes": [dataclasses.asdict(a) for a in spec.axes], "executor": f"ray:{ray_address}" if ray_address else
        f"processes:{workers}", "interrupted": interrupted, "planned_runs": planned, "finished_runs": len(rows),
        "failed_runs": len(failed), "runs": rows, "percentiles": metric_percentiles(rows, grid_keys),
    }
    if spec.summary:
        doc["summary"] = {"x": spec.summary["x"], "metrics": {
            k: [{a: b for a, b in e.items() if a != "values"} for e in summary_points(rows, spec.summary["x"], k)]
            for k in spec.summary["metrics"]}}
    doc["units"] = summary_units(job_list)  # (of the summary's figures: the console's, and a reader's)
    doc["steady_windows"] = steady_window_counts(results)
    if ray_address:
        doc["ray"] = {"retries": stats.get("retries", 0), "nodes": len(stats.get("nodes", ())),
                      "ship": ray_ship}
    outs.write(".sweep.csv", lambda p: p.write_text(csv_text(rows)))
    if band:
        arrays = {"t": band["t"], "percentiles": np.array(PERCENTILES, float)}
        for grp in band["groups"]:
            for s in SERIES:
                arrays[f"g{grp['grid_point']}_{s}"] = grp[s]
        outs.write(".sweep.bands.npz", lambda p: np.savez(p, **arrays))
        doc["bands"] = {"file": str(outs.final(".sweep.bands.npz")), "percentiles": list(PERCENTILES),
                        "series": list(SERIES),
                        "groups": [{"grid_point": g["grid_point"], "values": g["values"], "runs": g["runs"],
                                    "arrays": f"g{g['grid_point']}_<series>"} for g in band["groups"]]}
    if not interrupted:  # (stopping promptly matters more than the plot: matplotlib takes seconds to load)
        unit = error_unit(job_list)
        outs.write(".sweep.png", lambda p: plot_summary(p, spec, band, rows, grid_keys, unit=unit))
    doc["outputs"] = {s.removeprefix(".sweep.").removeprefix("."): str(p) for s, p in outs.written.items()} | {
        "json": str(outs.final(".sweep.json"))}
    outs.write(".sweep.json", lambda p: p.write_text(
        json.dumps(json_safe(doc), indent=2, allow_nan=False, default=float)))
    doc["_results"] = results
    return doc


# ----------------------------------------------------------------------------- command line
def add_arguments(p) -> None:
    p.add_argument("spec", metavar="SPEC.toml", type=Path)
    p.add_argument("--out", type=Path, default=Path("runs"), help="output directory (default: runs/)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: os.cpu_count())")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run the jobs on a Ray cluster (an address, 'auto', or 'local' for a private instance)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a base-scenario value in every run (before the axes); repeatable")
    p.add_argument("--keep-runs", action="store_true", help="also write every run's NAME.npz/.json to DIR/NAME.runs/")
    p.add_argument("--max-runs", type=int, default=MAX_RUNS, metavar="N",
                   help=f"refuse a sweep of more than N runs (default {MAX_RUNS})")
    p.add_argument("--ray-timeout", type=float, default=30.0, metavar="S",
                   help="seconds to wait for the --ray address to answer (default 30)")
    p.add_argument("--ray-ship", choices=SHIP_MODES, default=None,
                   help="ship formation_mj to the Ray workers (runtime_env py_modules; package+deps also "
                        "pip-installs its dependencies there)")
    p.add_argument("--ray-retries", type=int, default=3, metavar="N",
                   help="submit a task lost with its node or worker again at most N times (default 3)")
    p.add_argument("--quiet", action="store_true", help="no progress lines, no summary")


def cmd(args) -> int:
    from ..outputs import EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_INVALID, EXIT_OK, error as _error

    if args.workers is not None and args.workers < 1:
        _error(f"--workers {args.workers}: must be at least 1")
        return EXIT_INVALID
    if args.max_runs < 1:
        _error(f"--max-runs {args.max_runs}: must be at least 1")
        return EXIT_INVALID
    if not (math.isfinite(args.ray_timeout) and 0 < args.ray_timeout <= 86400):
        _error(f"--ray-timeout {args.ray_timeout}: must be a positive number of seconds (at most 86400)")
        return EXIT_INVALID
    if not 0 <= args.ray_retries <= 100:
        _error(f"--ray-retries {args.ray_retries}: must be between 0 and 100")
        return EXIT_INVALID
    if (args.ray_ship or args.ray_retries != 3) and not args.ray:
        _error(f"{'--ray-ship' if args.ray_ship else '--ray-retries'}: only applies with --ray")
        return EXIT_INVALID
    spec = load_spec(args.spec, args.overrides)
    check_size(spec, args.max_runs)
    job_list = jobs(spec, max_runs=args.max_runs)  # every run valid, and fits, before Ray is touched
    check_memory(job_list, 1 if args.ray else args.workers or os.cpu_count() or 1)
    started = False
    if args.ray:  # connected (bounded by --ray-timeout) before the output set is opened
        ray, started = connect_ray(args.ray, args.workers, args.ray_timeout, args.ray_ship)
    log = None if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    for note in spec.notes if log else ():
        log(note)
    try:
        doc = run_sweep(spec, args.out, workers=args.workers, ray_address=args.ray, keep_runs=args.keep_runs,
                        log=log, max_runs=args.max_runs, ray_timeout=args.ray_timeout, ray_ship=args.ray_ship,
                        ray_retries=args.ray_retries, job_list=job_list)
    finally:
        if started:
            ray.shutdown()
    if not args.quiet:
        print(summary_text(doc))
    if doc["interrupted"]:
        _error(f"{spec.name}: interrupted after {doc['finished_runs']} of {doc['planned_runs']} runs; their rows "
               f"are in {doc['outputs']['json']} (marked \"interrupted\": true) and the .csv (any earlier "
               f"{spec.name}.sweep.* set is unchanged)")
        return EXIT_INTERRUPTED
    failed = [r for r in doc["runs"] if "error" in r]
    if failed:
        _error(f"{spec.name}: {len(failed)} of {len(doc['runs'])} runs failed ({failed[0]['name']}: "
               f"{failed[0]['error']}{'; ...' if len(failed) > 1 else ''}); their rows are in the table, "
               "all outputs written")
        return EXIT_RUNS_FAILED
    diverged = [r["name"] for r in doc["runs"] if r.get("diverged")]
    if diverged:
        _error(f"{spec.name}: {len(diverged)} of {len(doc['runs'])} runs diverged ({', '.join(diverged[:5])}"
               f"{', ...' if len(diverged) > 5 else ''}); all outputs written")
        return EXIT_DIVERGED
    return EXIT_OK


#: The exit code of a sweep in which runs failed (raised, or were lost more than --ray-retries
#: times): their rows carry the reason; every output is written.
EXIT_RUNS_FAILED = 4


def summary_text(doc: dict) -> str:
    others = [f".{k}" for k in ("csv", "bands.npz", "png") if k in doc["outputs"]] + (
        [f"{Path(doc['outputs']['runs']).name}/"] if "runs" in doc["outputs"] else [])
    lines = [f"{doc['name']}: {len(doc['runs'])} runs -> {doc['outputs']['json']}"
             f"{' (+ ' + ', '.join(others) + ')' if others else ''}"]
    for entry in doc["percentiles"]:
        head = "all runs" if entry["grid_point"] == "all" else ", ".join(
            f"{k}={_short(v)}" for k, v in entry.get("values", {}).items())
        st = entry["metrics"]
        parts = []
        units = doc.get("units", {})
        for k in SUMMARY_METRICS:
            if k in st:
                unit = f" {units[k]}" if k in units else ""
                parts.append(f"{k} p50 {st[k]['p50']:.3g}{unit} [p5 {st[k]['p5']:.3g}, p95 {st[k]['p95']:.3g}]")
        failed = f", failed {entry['failed']}" if entry.get("failed") else ""
        lines.append(f"  {head} (n={entry['runs']}, diverged {entry['diverged']}{failed}): " + "; ".join(parts))
    note = steady_window_note(doc.get("steady_windows", {}))
    if note:
        lines.append(note)
    for metric, pts in doc.get("summary", {}).get("metrics", {}).items():
        lines.append(f"  {metric} against {doc['summary']['x']}: " + "; ".join(
            f"{_short(p['x'])}: {p['mean']:.4g} +- {p['std']:.3g} (n={p['n']}{', missing ' + str(p['missing']) if p['missing'] else ''})"
            if p["n"] else f"{_short(p['x'])}: none of {p['missing']}" for p in pts))
    return "\n".join(lines)
