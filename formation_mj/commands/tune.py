"""Gain tuning: ``formation-mj tune SCENARIO --params KEY,... --objective EXPR``.

The objective is data, not code: a sum of ``weight*metric`` terms over a fixed set of metric
names (:data:`OBJECTIVE_METRICS`), e.g. ``"ise + 0.001*effort"``. The parameters are scenario
keys holding positive numbers (or positive arrays, scaled by one common factor); they are
optimised in log space within bounds by CMA-ES (the ``cma`` package), seeded through
``numpy.random.default_rng(seed)`` (no global random state). A proposal that fails the
scenario validation (an unstable computed-torque pair, say), diverges, or exceeds
``--max-force`` is a penalised point, never a crash.

Outputs in DIR: ``NAME.tuned.toml`` (the base scenario with the tuned values, re-emitted as
TOML, validated as it will be read from DIR before it is written),
``NAME.tune.json`` (every evaluation) and ``NAME.tune.png`` (convergence).
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
from pathlib import Path

import numpy as np

from ..model.bundled import scenario_path
from ..errors import ScenarioError
from ..model.scenario import apply_overrides, read_scenario_toml, scenario_from_dict
from .sweep import Job, extra_metrics, get_path, run_job, set_values, toml_value  # noqa: F401

#: Objective metric names -> (meaning, unit). Values come from metrics.compute + sweep.extra_metrics.
OBJECTIVE_METRICS = {
    "ise": ("integral of sum e^2 dt over every decomposed component", "m^2 s"),
    "iae": ("integral of sum |e| dt", "m s"),
    "itae": ("integral of t * sum |e| dt", "m s^2"),
    "effort": ("control effort, integral of sum T^2 dt", "N^2 s"),
    "max_e": ("max |e| over the run (e_L and e_E, the decomposed coordinates)", "m"),
    "max_e_q": ("max |e_q| over the run: how far any agent was from where it should be, q - q^d", "m"),
    "band_e_q": ("steady band of e_q: max |q - q^d| once e_q has settled", "m"),
    "settling_e_q": ("settling time of e_q (the duration when it never settles)", "s"),
    "band": ("steady-state band: max |e| in the steady window", "m"),
    "rms": ("RMS of e over the run", "m"),
    "settling": ("settling time (the duration when it never settles)", "s"),
    "tv": ("total variation of T per second (chattering)", "N/s"),
    "max_force": ("max |T| over the run", "N"),
}
PENALTY = 1e12
_NUM = r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?"
_TERM = re.compile(rf"^\s*(?:(?P<w1>{_NUM})\s*\*\s*(?P<n1>[a-z_]+)|(?P<n2>[a-z_]+)\s*\*\s*(?P<w2>{_NUM})|"
                   rf"(?P<n3>[a-z_]+))\s*$")


def parse_objective(text: str) -> list[tuple[float, str]]:
    """``"ise + 0.001*effort - 0*tv"`` -> [(1.0, "ise"), (0.001, "effort"), (-0.0, "tv")]."""
    if not text or not text.strip():
        raise ScenarioError(None, "--objective", "empty objective")
    parts = re.split(r"(?<![0-9.][eE])([+-])", text.strip())  # not the sign of an exponent (1e-3)
    # parts alternate term, sign, term, ...; only the first term may be empty (a leading sign)
    terms, sign = [], 1.0
    for k, part in enumerate(parts):
        if k % 2:
            sign = -1.0 if part == "-" else 1.0
            continue
        if not part.strip() and k == 0:
            continue
        m = _TERM.match(part)
        if not m:
            raise ScenarioError(None, "--objective", f"cannot read term {part.strip()!r}: write WEIGHT*METRIC, "
                                                     f"METRIC*WEIGHT or METRIC, joined by + or -")
        name = m.group("n1") or m.group("n2") or m.group("n3")
        w = float(m.group("w1") or m.group("w2") or 1.0)
        if not math.isfinite(w):
            raise ScenarioError(None, "--objective", f"the weight of {name!r} ({m.group('w1') or m.group('w2')}) "
                                                     "is not a finite number")
        if name not in OBJECTIVE_METRICS:
            import difflib

            close = difflib.get_close_matches(name, list(OBJECTIVE_METRICS), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ScenarioError(None, "--objective", f"unknown metric {name!r}{hint} "
                                                     f"(known: {', '.join(OBJECTIVE_METRICS)})")
        terms.append((sign * w, name))
        sign = 1.0
    if not terms:
        raise ScenarioError(None, "--objective", "no terms")
    return terms


def metric_values(m: dict, duration: float) -> dict:
    ts = m.get("settling_time")
    return {"ise": m["ise"], "iae": m["iae"], "itae": m["itae"], "effort": m["control_effort"],
            "max_e": max(m["max_abs_e_L"], m["max_abs_e_E"]),
            "band": m["steady_state_band"] if m.get("steady_state_band") is not None else math.inf,
            "rms": m["rms_e"], "settling": duration if ts is None else ts,
            "tv": m["total_variation_T_per_s"], "max_force": m["max_abs_T"],
            # (laws without a desired configuration have no e_q: a missing value is not finite, infeasible)
            "max_e_q": _finite_or_inf(m.get("max_abs_e_q")), "band_e_q": _finite_or_inf(m.get("steady_band_e_q")),
            "settling_e_q": duration if m.get("settling_time_e_q") is None else m["settling_time_e_q"]}


def _finite_or_inf(v) -> float:
    return math.inf if v is None else float(v)


def objective_value(terms, values: dict) -> float:
    return float(sum(w * values[name] for w, name in terms))


# ----------------------------------------------------------------------------- TOML output
def dump_toml(doc: dict) -> str:
    """A TOML document for plain scenario data (tables, arrays of tables, inline values)."""
    lines: list[str] = []

    def is_table_array(v):
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    def body(d: dict, prefix: str):
        for k, v in d.items():
            if not isinstance(v, dict) and not is_table_array(v):
                lines.append(f"{_key(k)} = {toml_value(v)}")
        for k, v in d.items():
            path = f"{prefix}.{_key(k)}" if prefix else _key(k)
            if isinstance(v, dict):
                lines.append("")
                lines.append(f"[{path}]")
                body(v, path)
            elif is_table_array(v):
                for item in v:
                    lines.append("")
                    lines.append(f"[[{path}]]")
                    body(item, path)

    body(doc, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _rebase_paths(data: dict, base_dir: Path, out_dir: Path) -> dict:
    """Relative agent paths of the base scenario, re-expressed relative to the output directory."""
    from ..model.agents import resolve_agent_path

    for section in ("agents", "estimate"):
        t = data.get(section)
        if isinstance(t, dict) and isinstance(t.get("model"), str):
            here = resolve_agent_path(t["model"], base_dir)
            if resolve_agent_path(t["model"], out_dir).resolve() != here.resolve():
                t["model"] = os.path.relpath(here.resolve(), out_dir.resolve())
    return data


# ----------------------------------------------------------------------------- tuning
class Param:
    def __init__(self, key: str, start, lo: float, hi: float):
        self.key, self.start, self.lo, self.hi = key, start, lo, hi
        self.array = isinstance(start, list)

    def value(self, y: float):
        """y: log of the value (scalars) or of the scale factor (arrays)."""
        if self.array:
            return (np.asarray(self.start, float) * math.exp(y)).tolist()
        return self.start * math.exp(y - self.y0)  # exactly the start at y0

    @property
    def y0(self) -> float:
        return 0.0 if self.array else math.log(self.start)


def parse_params(keys: str, bounds_args, data: dict, source) -> list[Param]:
    names = [k.strip() for k in keys.split(",")]
    if not names or any(not k for k in names):
        raise ScenarioError(source, "--params", f"expected KEY,KEY,...; got {keys!r}")
    if len(set(names)) != len(names):
        raise ScenarioError(source, "--params", "a key is given twice")
    bounds = {}
    for item in bounds_args or ():
        m = re.fullmatch(r"\s*([^=]+?)\s*=\s*([^:]+):([^:]+)\s*", item)
        try:
            lo, hi = float(m.group(2)), float(m.group(3))
        except (AttributeError, ValueError):
            raise ScenarioError(source, "--bounds", f"{item!r}: expected KEY=LOW:HIGH") from None
        if m.group(1) not in names:
            raise ScenarioError(source, "--bounds", f"{m.group(1)} is not one of --params")
        if not (0 < lo < hi) or not math.isfinite(hi):
            raise ScenarioError(source, "--bounds", f"{item!r}: need 0 < LOW < HIGH (log-space search)")
        bounds[m.group(1)] = (lo, hi)
    out = []
    for k in names:
        try:
            v = get_path(data, k)
        except KeyError:
            raise ScenarioError(source, k, "not set in the scenario: --params needs a starting value") from None
        arr = np.asarray(v, float) if isinstance(v, (int, float, list)) and not isinstance(v, bool) else None
        if arr is None or arr.dtype == object or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ScenarioError(source, k, "--params keys must hold positive numbers (gains) to search in log space")
        start = arr.tolist() if isinstance(v, list) else float(v)
        if k in bounds:
            lo, hi = bounds[k]
        else:  # a decade either side of the start (arrays: of the scale factor)
            c = 1.0 if isinstance(v, list) else float(v)
            lo, hi = c / 10, c * 10
        out.append(Param(k, start, lo, hi))
    return out


#: What tune appends to the scenario's name for the tuned scenario (NAME_tuned).
TUNED_SUFFIX = "_tuned"


def check_base(data: dict, plist: list[Param], path: Path):
    """The whole base scenario must be valid, for one point of the search box at least.

    The starting values may fail a check that depends on them (an unstable computed-torque
    pair: a penalised point, the search moves on); then the box's corners (every parameter at
    its low end, at its high end) and its centre are tried, and the scenario is valid when one
    of them passes. Anything else (an unknown key, a bad name, a missing duration) is an error
    here, before anything runs or is written. Returns the validated Scenario.
    """
    from ..outputs import NAME_MAX_CHARS

    try:
        sc = scenario_from_dict(data, source=path, base_dir=path.parent)
    except ScenarioError as first:
        keys = {p.key for p in plist}
        if first.key not in keys or first.problem.startswith("unknown key"):
            raise
        sc = None
        for where in (0.0, 1.0, 0.5):
            values = {p.key: p.value(math.log(p.lo) + where * (math.log(p.hi) - math.log(p.lo))) for p in plist}
            try:
                sc = scenario_from_dict(set_values(data, values, source=path), source=path, base_dir=path.parent)
                break
            except ScenarioError:
                continue
        if sc is None:
            raise ScenarioError(path, first.key, f"{first.problem} (and at the corners and the centre of the "
                                                 "search box: widen --bounds)") from None
    if len(sc.name) + len(TUNED_SUFFIX) > NAME_MAX_CHARS:
        raise ScenarioError(path, "name", f"{len(sc.name)} characters leaves no room for {TUNED_SUFFIX!r} "
                                          f"(at most {NAME_MAX_CHARS - len(TUNED_SUFFIX)} for tune)")
    return sc


def prepare(scenario_path, params: str, objective: str, *, bounds=(), overrides=()):
    """Every check of a tuning job, nothing run: (path, terms, data, params, base Scenario)."""
    from ..model.scenario import attributed

    path = Path(scenario_path)
    terms = parse_objective(objective)
    original = read_scenario_toml(path)
    data = apply_overrides(original, overrides, source=path)
    plist = parse_params(params, bounds, data, path)
    try:
        return path, terms, data, plist, check_base(data, plist, path)
    except ScenarioError as exc:  # (named after the --set that caused it, as run names it)
        said = attributed(exc, overrides, original)
        if said is exc:
            raise
        raise said from None


def tune(scenario_path, params: str, objective: str, *, budget: int = 60, seed: int = 0, max_force=None,
         bounds=(), overrides=(), workers: int = 1, sigma0: float = 0.3, log=None) -> dict:
    """Runs the optimisation; returns {"base", "params", "history", "best", ...} (no files)."""
    import cma

    path, terms, data, plist, base = prepare(scenario_path, params, objective, bounds=bounds, overrides=overrides)
    name = base.name
    duration = base.duration
    lo = np.array([math.log(p.lo) for p in plist])
    hi = np.array([math.log(p.hi) for p in plist])
    y0 = np.clip(np.array([p.y0 for p in plist]), lo, hi)
    rng = np.random.default_rng(seed)
    history: list[dict] = []
    pool = _start_pool(workers)
    interrupted = False

    def evaluate(Y) -> list[float]:
        entries, todo = [], []
        for y in Y:
            values = {p.key: p.value(float(v)) for p, v in zip(plist, y)}
            entry = {"eval": len(history) + len(entries), "y": [float(v) for v in y], "values": values}
            upd = dict(values)
            upd["name"] = f"{name}_tune"
            try:
                doc = set_values(data, upd, source=path)
                scenario_from_dict(doc, source=path, base_dir=path.parent)
            except ScenarioError as exc:
                entry.update(objective=None, penalised=PENALTY * 2, feasible=False,
                             reason=f"invalid: {exc.key + ': ' if exc.key else ''}{exc.problem}")
            else:
                todo.append((len(entries), Job(index=entry["eval"], name=upd["name"], values=values, grid_point=0,
                                               sample=0, seed=0, data=doc, source=str(path),
                                               base_dir=str(path.parent))))
            entries.append(entry)
        jobs = [j for _, j in todo]
        results = []
        try:  # (in job order: on Ctrl-C the runs that finished before the first unfinished one are kept)
            for r in (pool.imap(run_job, jobs) if pool and len(jobs) > 1 else map(run_job, jobs)):
                results.append(r)
        except KeyboardInterrupt:
            if len(results) < len(todo):
                del entries[todo[len(results)][0]:]  # from the first unfinished evaluation on
            _score(todo[:len(results)], results, entries)
            history.extend(entries)
            raise
        _score(todo, results, entries)
        history.extend(entries)
        if log:
            for e in entries:
                vals = ", ".join(f"{k}={_fmt(v)}" for k, v in e["values"].items())
                obj = f"{e['objective']:.6g}" if e.get("objective") is not None else "-"
                log(f"  [{e['eval'] + 1}/{planned}] {vals}: J = {obj}"
                    f"{'' if e['feasible'] else '  (' + e['reason'] + ')'}")
        return [e["penalised"] for e in entries]

    def _score(todo, results, entries) -> None:
        for (k, _), r in zip(todo, results):
            m = r["metrics"]
            vals = metric_values(m, duration)
            J = objective_value(terms, vals)
            e = entries[k]
            e["metrics"] = vals
            e["objective"] = J if math.isfinite(J) else None
            reason = None
            excess = 1.0
            if m["diverged"]:
                reason = f"diverged in the step ending at t = {m['diverged_time']:.4g} s"
            elif not math.isfinite(J):
                reason = "objective is not finite"
            elif max_force is not None and vals["max_force"] > max_force:
                excess = 1.0 + vals["max_force"] / max_force
                reason = f"max |T| = {vals['max_force']:.4g} N exceeds --max-force {max_force:g}"
            e["feasible"] = reason is None
            e["reason"] = reason
            e["penalised"] = J if reason is None else PENALTY * excess

    planned = budget  # (read by evaluate) CMA-ES runs whole generations: known once their size is
    try:
        span = float(np.min(hi - lo))
        es = cma.CMAEvolutionStrategy(
            y0.tolist() if len(plist) > 1 else [float(y0[0]), 0.0], sigma0 * span,
            {"bounds": [lo.tolist(), hi.tolist()] if len(plist) > 1 else [[lo[0], -1.0], [hi[0], 1.0]],
             "seed": np.nan, "randn": lambda *shape: rng.standard_normal(shape), "verbose": -9,
             "verb_log": 0, "verb_disp": 0, "maxfevals": max(0, budget - 1), "tolfun": 1e-12, "tolx": 1e-8})
        planned = 1 + es.popsize * ((budget - 1) // es.popsize)  # (fewer if it converges first)
        if log and planned < budget:
            log(budget_note(budget, planned, es.popsize))
        evaluate([y0])  # the starting gains: the reference point of the result
        while len(history) < budget and not es.stop():
            X = es.ask()
            if len(history) + len(X) > budget:
                break
            Y = [np.asarray(x)[:len(plist)] for x in X]  # 1-D: CMA needs >= 2 dims, the 2nd is a dummy
            es.tell(X, evaluate(Y))
    except KeyboardInterrupt:
        interrupted = True  # (Ctrl-C or SIGTERM: the workers are terminated at once, below)
        if pool:
            pool.terminate()
        if not history:
            raise  # nothing finished: nothing to write
    finally:
        if pool:
            pool.close()
            pool.join()
    feasible = [e for e in history if e["feasible"]]
    best = min(feasible, key=lambda e: e["objective"]) if feasible else None
    return {"scenario": str(path), "name": name, "objective": objective,
            "terms": [{"weight": w, "metric": n} for w, n in terms], "max_force": max_force, "seed": seed,
            "budget": budget, "planned": planned, "popsize": int(es.popsize), "set": list(overrides),
            "params": [{"key": p.key, "start": p.start, "low": p.lo, "high": p.hi,
                        "space": "log of the scale factor" if p.array else "log of the value"} for p in plist],
            "start": history[0], "best": best, "history": history, "interrupted": interrupted, "_data": data}


def _start_pool(workers: int):
    """A pool of ``workers`` processes (None for 1) whose workers leave Ctrl-C to this process,
    which terminates them at once (as a sweep does)."""
    if workers <= 1:
        return None
    from .sweep import _pool_context, _pool_worker_init

    return _pool_context().Pool(processes=workers, initializer=_pool_worker_init)


def generation_size(n_params: int) -> int:
    """CMA-ES's generation size (its default popsize, 4 + 3 ln N, int) for ``n_params`` tuned
    parameters, as :func:`tune` runs it (one parameter is searched in 2-D with a dummy)."""
    import cma

    es = cma.CMAEvolutionStrategy([0.0] * max(2, int(n_params)), 1.0, {"verbose": -9, "verb_log": 0, "verb_disp": 0})
    return int(es.popsize)


def min_budget(n_params: int) -> int:
    """The smallest ``--budget`` that tunes anything: the start and one whole generation."""
    return 1 + generation_size(n_params)


def budget_note(budget: int, planned: int, popsize: int) -> str:
    """Why fewer evaluations than the budget run: CMA-ES evaluates whole generations."""
    gens = (planned - 1) // popsize
    return (f"--budget {budget}: {planned} evaluations will run, the start and {gens} whole generations of "
            f"{popsize} (CMA-ES evaluates a generation at once; the other {budget - planned} would not fill one)")


def best_warnings(res: dict) -> list[str]:
    """Warnings about the best point: a value on (within 1 % of the log range of) its bound, where
    the optimum is likely outside the bounds; a best run that never settled."""
    best = res["best"]
    if best is None:
        return []
    out = []
    for p, y in zip(res["params"], best["y"]):
        lo, hi = p["low"], p["high"]
        ylo, yhi = math.log(lo), math.log(hi)  # y: the log of the value, or of an array's scale factor
        what = "" if p["space"] == "log of the value" else " (scale factor)"
        tol = 0.01 * (yhi - ylo)
        for side, bound, yb in (("lower", lo, ylo), ("upper", hi, yhi)):
            if abs(y - yb) <= tol:
                out.append(f"warning: {p['key']} = {_fmt(best['values'][p['key']])} sits on its {side} bound "
                           f"{_fmt(bound)}{what}: the optimum may lie beyond it (widen it with --bounds "
                           f"{p['key']}=LOW:HIGH)")
    metrics = best.get("metrics") or {}
    duration = float(res["_data"]["duration"])
    if metrics.get("settling") is not None and metrics["settling"] >= duration:
        out.append(f"warning: the best run does not settle within its {duration:g} s: its settling time reads "
                   "as the whole duration")
    return out


def _fmt(v):
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.4g}" for x in np.ravel(v)) + "]"
    return f"{v:.5g}"


def tuned_document(res: dict, out_dir: Path) -> tuple[dict, str]:
    """The tuned scenario as data and as TOML text (with a header naming what was tuned)."""
    path = Path(res["scenario"])
    best = res["best"]
    doc = set_values(res["_data"], dict(best["values"], name=f"{res['name']}{TUNED_SUFFIX}"), source=path)
    doc = _rebase_paths(doc, path.parent, out_dir)
    if isinstance(doc.get("description"), str):
        doc["description"] = (doc["description"] + " [tuned]").strip()
    from ..outputs import counted

    head = [f"# tuned by formation-mj tune from {path}",
            f"# objective: {res['objective']}" + (f", max |T| <= {res['max_force']:g} N" if res["max_force"] else ""),
            f"# seed {res['seed']}, budget {counted(res['budget'], 'evaluation')}; J: start "
            f"{_fmt(res['start']['objective']) if res['start']['feasible'] else 'infeasible'}"
            f" -> best {best['objective']:.6g}"]
    if res["set"]:
        head.append("# tuned with (and included below): " + " ".join(f"--set {x}" for x in res["set"]))
    head.append("# the tuned values, as --set overrides of the original file:")
    head += [f"#   --set {k}={toml_value(v)}" for k, v in best["values"].items()]
    return doc, "\n".join(head) + "\n\n" + dump_toml(doc)


def plot_convergence(path, res: dict) -> None:
    """NAME.tune.png: :func:`convergence_figure`, saved."""
    import matplotlib.pyplot as plt

    fig = convergence_figure(res)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def convergence_figure(res: dict):
    """The objective per evaluation, the best so far and the starting gains (a star at evaluation
    1, with a dotted line at its J; a red star at the penalised row when they were infeasible),
    evaluations counted from 1 as the console counts them (``eval`` + 1 of the JSON's history)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = res["history"]
    fig, ax = plt.subplots(figsize=(7.5, 4.2), layout="constrained")  # (tight_layout, called once, could warn)
    ok = [(e["eval"] + 1, e["objective"]) for e in h if e["feasible"]]
    bad = [e["eval"] + 1 for e in h[1:] if not e["feasible"]]
    ymax = max(v for _, v in ok) if ok else 1.0
    if ok:
        ax.plot(*zip(*ok), "o", ms=3.5, alpha=0.6, label="evaluations")
        run, best = [], math.inf
        for e in h:
            if e["feasible"]:
                best = min(best, e["objective"])
            run.append(best)
        xs = [e["eval"] + 1 for e in h]
        ax.step(xs, [b if math.isfinite(b) else np.nan for b in run], where="post", lw=1.6, label="best so far")
        if _log_axis([v for _, v in ok]):
            ax.set_yscale("log")
    if bad:
        ax.plot(bad, [ymax] * len(bad), "x", color="red", label="penalised (invalid / diverged / force)")
    if h:
        s = h[0]
        if s["feasible"]:
            ax.axhline(s["objective"], color="gray", ls=":", lw=1)
            ax.plot([s["eval"] + 1], [s["objective"]], "*", ms=11, color="gray", zorder=4,
                    label=f"starting gains (eval {s['eval'] + 1})")
        else:
            ax.plot([s["eval"] + 1], [ymax], "*", ms=11, color="red", zorder=4,
                    label=f"starting gains (eval {s['eval'] + 1}, penalised)")
    ax.set_xlabel("evaluation (1 = the starting gains)")
    ax.set_ylabel(f"J = {res['objective']}")
    ax.set_title(f"{res['name']}: tuning {', '.join(p['key'] for p in res['params'])}", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _log_axis(values: list) -> bool:
    """Whether the objective values (the feasible ones) are drawn on a log axis: all positive
    and spread by more than round-off. Equal values (a settling time that reads as the whole
    duration, every evaluation alike) on a log axis gave limits a few ulps apart, on which
    matplotlib placed the ticks by round-off, warned (divide by zero, identical ylims) and laid
    the figure out around a label far off the axes; a linear axis widens equal limits itself."""
    lo, hi = min(values), max(values)
    return lo > 0 and hi > lo * (1 + 1e-6)


#: The members of a tune output set (after the stem NAME).
SUFFIXES = (".tuned.toml", ".tune.png", ".tune.json")


def write_outputs(res: dict, outs) -> dict:
    """Stages NAME.tuned.toml (validated first), NAME.tune.json and NAME.tune.png in the open
    :class:`~formation_mj.outputs.OutputSet` ``outs`` (all or nothing); returns {kind: path}."""
    import tomllib

    from .. import __version__
    from ..outputs import json_safe

    out = outs.out
    if res["best"] is not None and not res.get("interrupted"):  # (an interrupted search has no result)
        doc, text = tuned_document(res, out)
        if tomllib.loads(text) != doc:  # the writer must round-trip exactly
            raise RuntimeError("internal error: the tuned TOML does not read back as written")
        # validated as the final file will be read: paths relative to DIR
        scenario_from_dict(tomllib.loads(text), source=outs.final(".tuned.toml"), base_dir=out)
        outs.write(".tuned.toml", lambda p: p.write_text(text))
    outs.write(".tune.png", lambda p: plot_convergence(p, res))
    body = {k: v for k, v in res.items() if not k.startswith("_")}
    body["formation_mj"] = __version__
    body["run_id"] = outs.run_id
    kinds = {".tuned.toml": "toml", ".tune.png": "png", ".tune.json": "json"}
    body["outputs"] = {kinds[s]: str(p) for s, p in outs.written.items()} | {"json": str(outs.final(".tune.json"))}
    outs.write(".tune.json", lambda p: p.write_text(json.dumps(json_safe(body), indent=2, allow_nan=False,
                                                               default=float)))
    return {kinds[s]: p for s, p in outs.written.items()}


# ----------------------------------------------------------------------------- command line
def add_arguments(p) -> None:
    p.add_argument("scenario", metavar="SCENARIO", type=scenario_path)
    p.add_argument("--params", required=True, metavar="KEY,KEY,...",
                   help="scenario keys to tune, e.g. controller.kp,controller.kv (positive numbers; arrays are "
                        "scaled by one factor)")
    p.add_argument("--objective", required=True, metavar="EXPR",
                   help=f"sum of WEIGHT*METRIC terms, e.g. 'ise+0.001*effort'; metrics: {', '.join(OBJECTIVE_METRICS)}")
    p.add_argument("--max-force", type=float, default=None, metavar="F",
                   help="saturation limit: runs with max |T| > F (N or N m) are penalised")
    p.add_argument("--budget", type=int, default=60, metavar="N",
                   help="maximum number of simulations, the starting gains included (default 60; at least "
                        "1 + one CMA-ES generation: 7 for one or two parameters, 8 for three, ...); CMA-ES "
                        "runs whole generations, so up to one generation fewer may run")
    p.add_argument("--seed", type=int, default=0, help="optimiser seed (default 0)")
    p.add_argument("--bounds", action="append", default=[], metavar="KEY=LOW:HIGH",
                   help="search interval of a parameter (default: a decade either side of the start); repeatable")
    p.add_argument("--sigma0", type=float, default=0.3,
                   help="initial CMA-ES step as a fraction of the log-space search interval (default 0.3)")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes per CMA-ES generation (default 1: in this process)")
    p.add_argument("--out", type=Path, default=Path("runs"), help="output directory (default: runs/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value before tuning; repeatable")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def cmd(args) -> int:
    from ..outputs import EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_INVALID, EXIT_OK, OutputSet, error as _error
    from ..outputs import counted, partial_removed_note
    from ..simulation.memory import check_memory

    for flag, v, ok, rng in (
            ("--budget", args.budget, args.budget <= 100000, "must be at most 100000 simulations"),
            ("--workers", args.workers, args.workers >= 1, "must be at least 1"),
            ("--seed", args.seed, args.seed >= 0, "must be 0 or more"),
            ("--sigma0", args.sigma0, 0 < args.sigma0 <= 1 and math.isfinite(args.sigma0),
             "must be above 0 and at most 1 (a fraction of the log-space search interval)"),
            ("--max-force", args.max_force, args.max_force is None or (args.max_force > 0
                                                                      and math.isfinite(args.max_force)),
             "must be a positive finite force (N or N m)")):
        if not ok:
            _error(f"{args.scenario}: {flag} {v}: out of range: {rng}")
            return EXIT_INVALID
    try:
        parse_objective(args.objective)  # fail before any run
    except ScenarioError as exc:
        raise ScenarioError(args.scenario, exc.key, exc.problem) from None
    *_, plist, base = prepare(args.scenario, args.params, args.objective, bounds=args.bounds,
                              overrides=args.overrides)
    low = min_budget(len(plist))
    if args.budget < low:  # (fewer would run the start alone and tune nothing)
        _error(f"{args.scenario}: --budget {args.budget}: out of range: must be from {low} to 100000 simulations "
               f"(the starting gains and one whole CMA-ES generation, {low - 1} for {len(plist)} "
               f"parameter{'s' if len(plist) != 1 else ''})")
        return EXIT_INVALID
    check_memory(base, concurrent=args.workers)  # --workers runs at once
    log = None if args.quiet else (lambda msg: print(msg, file=sys.stderr))
    if log is not None:  # what MuJoCo's compiler warned of in the agent / estimate.model file, as run says it
        from ..outputs import compile_note_lines

        for line in compile_note_lines(base):
            log(line)
    with OutputSet(args.out, base.name, SUFFIXES) as outs:  # checked and locked before the first run
        res = tune(args.scenario, args.params, args.objective, budget=args.budget, seed=args.seed,
                   max_force=args.max_force, bounds=args.bounds, overrides=args.overrides, workers=args.workers,
                   sigma0=args.sigma0, log=log)
        if res["interrupted"]:  # NAME.partial.tune.*: the earlier complete set stays as it was
            outs.divert_to_partial()
        files = write_outputs(res, outs)
        partial = outs.superseded_partial()  # (an earlier interrupted tune's, sized before the commit)
        partial_note = partial_removed_note(base.name, args.out, partial, "tune") if partial else None
    if partial_note and log:
        log(partial_note)
    if res["interrupted"]:
        best = res["best"]
        _error(f"{args.scenario}: interrupted after {counted(len(res['history']), 'evaluation')}; they are in {files['json']} "
               f"(marked \"interrupted\": true; any earlier {base.name}.tune.* set is unchanged)"
               + (f", best J = {best['objective']:.6g} (eval {best['eval'] + 1}); no tuned scenario written"
                  if best else ", none feasible"))
        return EXIT_INTERRUPTED
    if res["best"] is None:
        _error(f"{args.scenario}: no feasible point in {counted(len(res['history']), 'evaluation')} "
               f"(see {files['json']}); no tuned scenario written")
        return EXIT_DIVERGED
    if not args.quiet:
        s, b = res["start"], res["best"]
        start = f"{s['objective']:.6g}" if s.get("objective") is not None and s["feasible"] else "infeasible"
        print(f"{res['name']}: J = {res['objective']}: {start} (start) -> {b['objective']:.6g} "
              f"(eval {b['eval'] + 1}/{len(res['history'])})")
        for p in res["params"]:
            print(f"  {p['key']}: {_fmt(p['start'])} -> {_fmt(b['values'][p['key']])}")
        print(f"  -> {files['toml']}, {files['json']}, {files['png']}")
    for w in best_warnings(res):
        print(w, file=sys.stderr)
    return EXIT_OK
