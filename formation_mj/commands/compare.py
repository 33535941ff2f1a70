"""One scenario under several controllers, side by side: ``formation-mj compare``.

A *variant* is data, never code. It is either

* a ``[compare.NAME]`` table in the scenario file::

      [compare.smc_sign]
      label = "sliding mode, sign"           # legend and table header (default: NAME)
      set = ["controller.gamma = 250"]        # --set-style overrides, applied last (optional)
      [compare.smc_sign.controller]           # any scenario table given here replaces the
      kind = "sliding_mode"                   # base scenario's table of that name, whole
      lambda = 2.0
      gamma = 200.0
      [compare.smc_sign.estimate]             # an empty table = the exact model
      masses = [37, 24, 35, 9]

* or another scenario file (``--controllers other.toml``): its ``[controller]`` and
  ``[estimate]`` tables replace the base's (a file without ``[estimate]`` means the exact
  model), everything else (agents, references, sim, duration) stays the base's.

The variant is built as: base scenario -> tables replaced -> the variant's ``set`` -> the
command line's ``--set`` (so ``--set duration=10`` shortens every run). Every variant is
validated as a full scenario before anything runs, and ``formation-mj validate`` checks the
``[compare]`` tables of a file too. An entry of ``--controllers`` that is not a variant name
(names have no '/' or '.') is a path; one that is no scenario file is a one-line error naming it.
A note (one line, on stderr) names what a variant says that its run does not use (a
``--controllers`` file's tables besides [controller] and [estimate] that differ from the
base's; its own ``[compare.NAME]`` tables, a line of their own), and a variant whose run
differs from the first one's in more than compare varies (:data:`VARIED`: e.g. its duration
or masses), whose metrics are then of a different task.

Outputs (``DIR/NAME.compare.*``, one output set of :mod:`formation_mj.outputs`: written together or not at all):
``.rrd`` one recording, each run under its own entity prefix ``/VARIANT/...`` (the same layout
as ``formation-mj run`` writes at the root) plus ``/compare/max_abs_e/VARIANT``,
``/compare/log10_max_abs_e/VARIANT`` overlays and their physical-error twins
``/compare/max_abs_e_q/VARIANT``, ``/compare/log10_max_abs_e_q/VARIANT`` (e_q = q - q^d, as
``run`` reports it), its blueprint a column of panels per variant (a panel of the applied
forces ``/VARIANT/inputs/T_applied`` where they differ from the commanded ones); ``.json`` one
entry per variant (its spec, the resolved scenario, its control path and the metrics of
:mod:`formation_mj.sinks.metrics`); ``.md`` the metrics table in
Markdown (the console's metric rows, e_q's among them; where a variant's actuators have limits,
also the saturation and applied-vs-commanded rows of :func:`limit_rows`); ``.png`` the error
norms max |e(t)| and max |e_q(t)| of all runs, each on a log axis. The metrics are ``run``'s, the
saturation fractions included (each variant's ctrl ranges are passed); effort and TV stay those
of the law's commanded T, as in ``run``.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import json
import re
import sys
from pathlib import Path

import numpy as np

from ..model.bundled import scenario_path
from ..errors import ScenarioError
from .. import units
from ..maths.shape import row_max

from ..model.scenario import REPLACEABLE, VARIANT_KEYS, VARIANT_RE, check_variants, variant_tables  # noqa: F401
from ..model.scenario import build_variant as _build


# The rows of the comparison table: (label, metrics key, format).
TABLE_ROWS = [
    ("max abs e_L", "max_abs_e_L", "{:.3g}"),
    ("max abs e_E", "max_abs_e_E", "{:.3g}"),
    ("settling time [s]", "settling_time", "{:.2f}"),
    ("steady window from [s]", "steady_window_start", "{:.2f}"),
    ("steady-state band", "steady_state_band", "{:.3g}"),
    ("max abs e_L after", "max_abs_e_L_after", "{:.3g}"),
    ("max abs e_E after", "max_abs_e_E_after", "{:.3g}"),
    ("max abs s after", "max_abs_s_after", "{:.3g}"),
    ("RMS e after", "rms_e_after", "{:.3g}"),
    ("master error max, disturbed", "master_error_disturbed", "{:.3g}"),
    ("followers off q_d, disturbed", "follower_error_disturbed", "{:.3g}"),
    ("sync error max, disturbed", "sync_error_disturbed", "{:.3g}"),
    ("sync error final", "sync_error_final", "{:.3g}"),
    ("effort int T^2 dt", "control_effort", "{:.4g}"),
    ("TV(T_a) per s", "total_variation_Ta_per_s", "{:.4g}"),
    ("diverged", "diverged", "{}"),
    ("simulation wall [s]", "wall_time_s", "{:.2f}"),  # the step loop only, not the command
]


@dataclasses.dataclass(frozen=True)
class Variant:
    """A validated variant: its name, label, what defines it and the resulting scenario."""

    name: str
    label: str
    spec: dict
    scenario: object
    notes: tuple = ()  # one-line notes of what the variant's definition says that is not used


@dataclasses.dataclass
class Run:
    variant: Variant
    plant: object
    result: object
    metrics: dict


# ----------------------------------------------------------------------------- variants
def _file_variant(spec: str, base: dict, *, source, base_dir, overrides) -> Variant:
    """A variant from another scenario file: its [controller] and [estimate] tables."""
    from ..model.scenario import read_scenario_toml

    path = Path(spec)
    try:
        other = read_scenario_toml(path)
    except ScenarioError as exc:  # (not found, a directory, not TOML: named as the argument it is)
        raise ScenarioError(source, f"--controllers {spec}", f"{exc.key + ': ' if exc.key else ''}{exc.problem}"
                            f"{'' if spec.lower().endswith('.toml') else ' (give a [compare.NAME] name or a scenario .toml file)'}") \
            from None
    if not isinstance(other.get("controller"), dict):
        raise ScenarioError(path, "controller", "missing table (a scenario file given to --controllers "
                                                "contributes its [controller] and [estimate])")
    estimate = copy.deepcopy(other.get("estimate", {}))
    if isinstance(estimate, dict) and isinstance(estimate.get("model"), str):
        candidate = path.parent / estimate["model"]
        if candidate.exists():  # relative to that file, not to the base scenario
            estimate["model"] = str(candidate.resolve())
    table = {"controller": copy.deepcopy(other["controller"]), "estimate": estimate}
    name = re.sub(r"[^A-Za-z0-9_-]", "_", path.stem)
    if not name[:1].isalpha():
        name = "v" + name
    sc = _build(base, table, source=source, base_dir=base_dir, where=f"--controllers {spec}", overrides=overrides)
    unused = unused_tables(other, sc.resolved, base=base, base_dir=path.parent, overrides=overrides)
    notes = (f"note: --controllers {spec}: the run takes only its [controller] and [estimate]; its "
             f"{_listed(unused)} {'differs' if len(unused) == 1 else 'differ'} from the base scenario's, which "
             "the run uses",) if unused else ()
    notes += _variant_tables_note(spec, other)
    return Variant(name=name, label=path.stem, spec={"file": str(path)}, scenario=sc, notes=notes)


def _variant_tables_note(spec: str, other: dict) -> tuple:
    """The note of a ``--controllers`` file's own ``[compare.NAME]`` tables (``other``, its
    document), or (): a file given there is one variant, its [controller] and [estimate]; its
    variants are run by giving the file as the scenario."""
    if "compare" not in other:
        return ()
    own = other["compare"]
    named = _listed([f"[compare.{k}]" for k in own]) if isinstance(own, dict) and own else "[compare]"
    return (f"note: --controllers {spec}: its {named} {'table is' if named.count('[') == 1 else 'tables are'} not "
            f"used: a file given to --controllers is one variant (its [controller] and [estimate]); "
            f"`formation-mj compare {spec}` runs its variants",)


#: What compare varies between its runs: a variant's controller and model, how it senses and
#: decomposes, and how it is recorded and measured (the settling thresholds have their own line).
#: A difference anywhere else (duration, seed, sim, agents, references, obstacles, disturbances)
#: makes the variants different tasks: :func:`mismatch_notes` says so.
VARIED = ("name", "description", "controller", "estimate", "sensing", "decomposition", "output", "metrics")


def differing(a: dict, b: dict, *, skip=()) -> list[str]:
    """The dotted key paths where two resolved scenarios (or tables of one) differ, tables
    recursed, top-level keys in ``skip`` left out."""
    out = []
    for key in dict.fromkeys([*a, *b]):
        if key in skip:
            continue
        if key not in a or key not in b:
            out.append(key)
        elif isinstance(a[key], dict) and isinstance(b[key], dict):
            out += [f"{key}.{p}" for p in differing(a[key], b[key])]
        elif a[key] != b[key]:
            out.append(key)
    return out


def unused_tables(other: dict, resolved: dict, *, base: dict, base_dir: Path, overrides=()) -> list[str]:
    """The key paths where the scenario of a ``--controllers`` file (``other``, its document;
    ``base_dir`` its folder) is not the run's (``resolved``: the variant's resolved scenario,
    ``base`` the base document), outside its [controller] and [estimate] (which the run takes):
    what the file says that the run does not use. The command line's ``--set`` applies to
    both. A file that is not a full scenario is compared table by table (each put in the base)."""
    from ..model.scenario import apply_overrides, scenario_from_dict

    skip = ("name", "description", "controller", "estimate", "compare")
    doc = {k: v for k, v in other.items() if k != "compare"}
    try:
        mine = scenario_from_dict(apply_overrides(doc, overrides), base_dir=base_dir).resolved
        return differing(mine, resolved, skip=skip)
    except ScenarioError:
        pass
    out = []
    for key in other:
        if key in skip:
            continue
        try:
            data = apply_overrides({k: v for k, v in base.items() if k != "compare"} | {key: other[key]}, overrides)
            table = scenario_from_dict(data, base_dir=base_dir).resolved
        except ScenarioError:
            out.append(key)
            continue
        out += differing({key: table.get(key)}, {key: resolved.get(key)})
    return out


def _listed(paths: list[str], most: int = 4) -> str:
    return ", ".join(paths[:most]) + (", ..." if len(paths) > most else "")


def _short(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


def mismatch_notes(variants: list["Variant"]) -> list[str]:
    """One ``note:`` line per variant whose run differs from the first variant's in more than
    what compare varies (:data:`VARIED`): its key paths (at most 4, scalars with both values)."""
    notes = []
    for v in variants[1:]:
        first, mine = variants[0].scenario.resolved, v.scenario.resolved
        paths = differing(mine, first, skip=VARIED)
        if not paths:
            continue
        shown = []
        for p in paths[:4]:
            a, b = _get(first, p), _get(mine, p)
            scalar = all(isinstance(x, (int, float, str)) for x in (a, b))
            shown.append(f"{p} {_short(b)} vs {_short(a)}" if scalar else p)
        notes.append(f"note: variant {v.name} differs from {variants[0].name} in more than controller, estimate, "
                     f"sensing and decomposition: {', '.join(shown)}{', ...' if len(paths) > 4 else ''} "
                     "(its metrics are of a different task)")
    return notes


def _get(data: dict, path: str):
    for seg in path.split("."):
        if not isinstance(data, dict) or seg not in data:
            return None
        data = data[seg]
    return data


def load_variants(path, controllers: list[str] | None = None, overrides=()) -> tuple[dict, list[Variant]]:
    """Reads a scenario file and builds the selected variants (all ``[compare.*]`` tables, in file
    order, when ``controllers`` is None). Each entry of ``controllers`` is a variant name or a
    path to a ``.toml`` scenario file.

    Returns:
        (the base scenario document without ``compare``, the variants).

    Raises:
        ScenarioError: one line, naming the file and the variant.
    """
    from ..model.scenario import read_scenario_toml

    path = Path(path)
    data = read_scenario_toml(path)
    tables = variant_tables(data, path)
    base = {k: v for k, v in data.items() if k != "compare"}
    if controllers is None:
        if not tables:
            raise ScenarioError(path, "compare", "no [compare.NAME] tables in this file; name the variants with "
                                                 "--controllers (scenario files) or add [compare.NAME] tables")
        controllers = list(tables)
    if not controllers:
        raise ScenarioError(path, "--controllers", "empty list")
    variants, seen = [], set()
    for spec in controllers:
        spec = spec.strip()
        if spec in tables:
            table = tables[spec]
            sc = _build(base, table, source=path, base_dir=path.parent, where=f"compare.{spec}",
                        overrides=overrides)
            v = Variant(name=spec, label=table.get("label", spec), spec=_spec_of(table), scenario=sc)
        elif spec.lower().endswith(".toml") or "/" in spec or Path(spec).exists():  # (no variant name has . or /)
            v = _file_variant(spec, base, source=path, base_dir=path.parent, overrides=overrides)
        else:
            close = difflib.get_close_matches(spec, list(tables), n=1, cutoff=0.5)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            have = f" (variants here: {', '.join(tables)})" if tables else " (this file has no [compare.NAME] tables)"
            raise ScenarioError(path, "--controllers", f"no variant {spec!r}{hint}{have}; "
                                                       "give a [compare.NAME] name or a scenario .toml file")
        if v.name in seen:
            raise ScenarioError(path, "--controllers", f"{spec!r}: variant {v.name!r} is named twice")
        seen.add(v.name)
        variants.append(v)
    return base, variants


def _spec_of(table: dict) -> dict:
    spec = {k: copy.deepcopy(table[k]) for k in REPLACEABLE if k in table}
    if table.get("set"):
        spec["set"] = list(table["set"])
    return spec


# ----------------------------------------------------------------------------- running
def run_variants(variants: list[Variant], *, log=None) -> list[Run]:
    """Runs every variant (sequentially: MuJoCo's control callback is process-global).

    The metrics of all runs use one steady-state window, so that the "after" rows compare like
    with like: a variant's ``[metrics] after`` when it sets one, else the latest settling time
    of all runs (when none settles, each run's default, its last 20 %). The steady band of e_q
    stays each run's own (from its e_q settling time, or its ``[metrics] after``), the figure
    ``formation-mj run`` reports for that run.
    """
    from ..sinks import metrics as metrics_mod
    from ..simulation.runner import build_plant, run

    runs = []
    for v in variants:
        sc = v.scenario
        if log:
            log(f"compare: running {v.name} ({sc.controller}, {sc.duration:g} s)")
        plant = build_plant(sc)
        result = run(sc, plant=plant)
        m = metrics_mod.compute(result, threshold=sc.metrics.threshold, after=sc.metrics.after, duration=sc.duration,
                                ctrl_range=plant.ctrl_range())  # (the saturation fractions, as `run` has them)
        runs.append(Run(variant=v, plant=plant, result=result, metrics=m))
    _add_leader_follower(runs)
    settled = [r.metrics["settling_time"] for r in runs if r.metrics["settling_time"] is not None]
    common = max(settled) if settled else None
    for r in runs:
        sc = r.variant.scenario
        if sc.metrics.after is None and common is not None:
            wall = r.metrics["wall_time_s"]
            r.metrics = metrics_mod.compute(r.result, threshold=sc.metrics.threshold, window=common,
                                            duration=sc.duration, ctrl_range=r.plant.ctrl_range())
            r.metrics["wall_time_s"] = wall
    _add_leader_follower(runs)
    return runs


def _add_leader_follower(runs: list[Run]) -> None:
    """With a ``master_slave`` variant among the runs, every run gets the master-slave figures
    (its master's tracking error, the others' synchronisation errors, while disturbed too),
    measured from the same master, so the laws compare on what master-slave is about."""
    from ..sinks import metrics as metrics_mod

    masters = [r.variant.scenario.controller_params.leader for r in runs
               if r.variant.scenario.controller == "master_slave"]
    if not masters:
        return
    for r in runs:
        r.metrics.update(metrics_mod.leader_follower(r.result, masters[0], r.variant.scenario.disturbances))


def error_norm(result) -> np.ndarray:
    """max over all decomposed coordinates of abs(e), per recorded row."""
    return np.abs(result.e).max(axis=(1, 2))


def error_norm_q(result) -> np.ndarray | None:
    """(N,) max over every agent and coordinate of abs(e_q), e_q = q - q^d (the physical
    error of ``run``'s e_q rows, :func:`formation_mj.sinks.metrics.physical_error`), per
    recorded row; None for a result without e_q."""
    e_q = getattr(result, "e_q", None)
    return None if e_q is None else row_max(np.abs(e_q))


def _kinds(runs: list[Run]) -> set:
    return {t for r in runs for t in r.variant.scenario.agents.info.joint_types}


def error_unit(runs: list[Run]) -> str:
    """The errors' unit over the runs' agents: m (slide joints), rad (hinges) or both."""
    return units.position_unit(_kinds(runs))


def units_line(runs: list[Run]) -> str:
    """The console table's units, as ``run``'s table gives them, for the runs' joint types."""
    return units.units_line(_kinds(runs), tv="TV(T_a) per s")


def control_path(result) -> tuple[str, str | None]:
    """(the run's control path, "compiled" or "python"; why it took Python, or None)."""
    return getattr(result, "control_path", "python"), getattr(result, "control_path_reason", None)


# ----------------------------------------------------------------------------- outputs
def _cell(metrics: dict, key: str, fmt: str) -> str:
    if key not in metrics:
        return "-"
    v = metrics[key]
    if v is None:
        return "never" if key.startswith("settling_time") else "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return fmt.format(v)


# The physical error q - q^d, in the console and the Markdown table (so in the reproduction
# document's comparison table too), after TABLE_ROWS; reproduce.py stores and checks these keys
# too (its prose quotes the e_q bands).
PHYSICAL_ROWS = [
    ("max abs e_q", "max_abs_e_q", "{:.3g}"),
    ("max abs e_q after", "max_abs_e_q_after", "{:.3g}"),
    ("settling time e_q [s]", "settling_time_e_q", "{:.2f}"),
    ("steady band e_q", "steady_band_e_q", "{:.3g}"),
]


def limited(run: Run) -> bool:
    """The run's agents have an actuator limit (a finite joint force bound from a ctrlrange,
    forcerange or actuatorfrcrange: :func:`formation_mj.maths.actuation.joint_force_limits`), or
    their applied forces differed from the commanded ones (``metrics['applied_forces']``)."""
    from ..maths.actuation import joint_force_limits
    from ..simulation import applied

    if (run.metrics.get("applied_forces") or {}).get("rows_differing"):
        return True
    plant = getattr(run, "plant", None)  # (a Run made by hand, without its plant: its metrics say)
    if plant is None:
        return False
    return bool(np.isfinite(joint_force_limits(**applied.tables(plant.model, plant.layout))).any())


def limit_rows(runs: list[Run]) -> list[tuple[str, str, str]]:
    """The rows of the actuators' limits, where a variant has one (:func:`limited`; none
    otherwise, so the table of variants without limits is what it was): the fraction of the
    steps some agent's ctrl sat at its ctrlrange (``saturated_fraction_any``, as `run` reports
    it), and how the applied joint forces differed from the law's commanded T (the fraction of
    rows, the largest difference, in the agents' force unit, and the effort the agents got:
    beside the commanded effort row, which reads the law's demand). Keys with a dot are nested
    (``applied_forces.rows_differing_fraction``)."""
    if not any(limited(r) for r in runs):
        return []
    force = units.force_unit(_kinds(runs))
    return [("saturated (any agent)", "saturated_fraction_any", "{:.1%}"),
            ("applied != commanded rows", "applied_forces.rows_differing_fraction", "{:.1%}"),
            (f"max abs(T_applied - T) [{force}]", "applied_forces.max_abs_difference", "{:.4g}"),
            ("effort applied int T^2 dt", "applied_forces.control_effort_applied", "{:.4g}")]


def _flat_metrics(metrics: dict) -> dict:
    """The metrics with the applied forces' figures as dotted keys besides (for :func:`_cell`)."""
    nested = metrics.get("applied_forces") or {}
    return metrics | {f"applied_forces.{k}": v for k, v in nested.items()}


def table_rows(runs: list[Run], table=TABLE_ROWS) -> list[list[str]]:
    rows = []
    flat = [_flat_metrics(r.metrics) for r in runs]
    for label, key, fmt in table:
        if all(key not in m for m in flat):
            continue
        rows.append([label] + [_cell(m, key, fmt) for m in flat])
    return rows


def console_table(runs: list[Run], title: str) -> str:
    """The metrics side by side, after the variants' labels and what settling is measured against
    (thresholds may differ from a plain ``run`` of one of the variants' files)."""
    head = ["metric"] + [r.variant.name for r in runs]
    rows = table_rows(runs, TABLE_ROWS + PHYSICAL_ROWS + limit_rows(runs)) + [
        ["control path"] + [control_path(r.result)[0] for r in runs]]
    widths = [max(len(x[i]) for x in [head] + rows) for i in range(len(head))]
    fmt = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))
    lines = [title, units_line(runs)] + [f"  {r.variant.name}: {r.variant.label}" for r in runs]
    lines += _threshold_lines(runs) + [f"  {x}" for x in short_window_lines(runs)]
    why = [f"  control path of {r.variant.name}: {path} ({reason})" for r in runs
           for path, reason in [control_path(r.result)] if reason]
    return "\n".join(lines + ["  " + fmt(head)] + ["  " + fmt(r) for r in rows] + why)


def short_window_lines(runs: list[Run]) -> list[str]:
    """One warning line per steady window that holds very few rows
    (:func:`formation_mj.sinks.metrics.short_window_text`): compare's common window once, naming
    the runs it is short in and the variant whose settling time set it; a run's own window
    (its [metrics] after, or its settling time or last 20 % when no run settles) per run; then
    each run's e_q band window that is short
    (:func:`formation_mj.sinks.metrics.short_band_e_q_text`)."""
    from ..sinks.metrics import short_band_e_q_text, short_window_text

    short = [r for r in runs if (r.metrics.get("steady_window_size") or {}).get("short")]
    common = [r for r in short if r.metrics["steady_window_rule"] == "common_settling_time"]
    lines = []
    if common:
        start = common[0].metrics["steady_window_start"]
        setters = [r.variant.name for r in runs if r.metrics["settling_time"] == start]
        by = f", {' and '.join(setters)}'s" if setters else ""
        window = f"t >= {start:.4g} s (compare's common one: the latest settling time{by})"
        lines.append(short_window_text(common[0].metrics, window=window,
                                       runs=", ".join(r.variant.name for r in common)))
    lines += [short_window_text(r.metrics, runs=r.variant.name) for r in short if r not in common]
    # (the 'steady band e_q' row is each run's own window, from its e_q settling time)
    return lines + [x for x in (short_band_e_q_text(r.metrics, runs=r.variant.name) for r in runs) if x]


def _threshold_lines(runs: list[Run]) -> list[str]:
    from ..sinks.metrics import window_text

    thresholds = {r.metrics["settling_threshold"] for r in runs}
    if len(thresholds) == 1:
        lines = window_text(runs[0].metrics, e_q=False)
        if len({r.metrics["steady_window_start"] for r in runs}) > 1:
            lines = lines[:1] + ["  steady window: per variant (see the table)"]
        return lines + _band_e_q_lines(runs)
    return [f"  settling thresholds differ: " + ", ".join(f"{r.variant.name} {r.metrics['settling_threshold']:g}"
                                                         for r in runs)] + _band_e_q_lines(runs)


def _band_e_q_lines(runs: list[Run]) -> list[str]:
    """The window of the 'steady band e_q' row: each run's own, as ``formation-mj run`` takes it."""
    from ..sinks.metrics import band_e_q_text

    texts = {band_e_q_text(r.metrics) for r in runs} - {None}
    if not texts:
        return []
    if len(texts) == 1 and all(band_e_q_text(r.metrics) for r in runs):
        return list(texts)
    return ["  steady band e_q = max |e_q| from each variant's own e_q settling time (row 'settling time e_q'),",
            "    its [metrics] after where set, its last 20 % where e_q never settles: as `run` reports it"]


def markdown_table(runs: list[Run]) -> str:
    head = ["metric"] + [f"{r.variant.label} (`{r.variant.name}`)" for r in runs]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(runs, TABLE_ROWS + PHYSICAL_ROWS + limit_rows(runs))]
    return "\n".join(lines)


def json_document(path, runs: list[Run]) -> dict:
    from .. import __version__
    from ..outputs import json_safe as _json_safe

    return {
        "formation_mj": __version__,
        "scenario_file": str(path),
        "runs": [{"name": r.variant.name, "label": r.variant.label, "spec": r.variant.spec,
                  "controller": r.variant.scenario.controller, "scenario": r.variant.scenario.resolved,
                  "control_path": control_path(r.result)[0], "control_path_reason": control_path(r.result)[1],
                  "metrics": _json_safe(r.metrics)} for r in runs],
        # (each run's metrics.steady_window_size.short is the flag; these are the console's lines)
        "warnings": short_window_lines(runs),
    }


def plot_error_norms(path, runs: list[Run], title: str = "") -> None:
    """PNG: max abs(e(t)) of every run on one log axis and, beside it, max abs(e_q(t)) (the
    physical error q - q^d) on another."""
    from ..sinks.plots import new_figure, save, series_color

    unit = error_unit(runs)
    physical = any(error_norm_q(r.result) is not None for r in runs)
    fig, axes = new_figure(11.0 if physical else 7.5, 4.2, 1, 2 if physical else 1, squeeze=False, sharey=True)
    panels = [(axes[0, 0], error_norm, f"max |e| over e_L, e_E [{unit}]", "decomposed e")]
    if physical:
        panels.append((axes[0, 1], error_norm_q, f"max |e_q| over agents [{unit}]", "physical e_q = q - q^d"))
    for ax, norm, ylabel, what in panels:
        for k, r in enumerate(runs):
            values = norm(r.result)
            if values is not None:
                ax.semilogy(r.result.t, np.maximum(values, 1e-16), lw=1.0, color=series_color(k),
                            label=r.variant.label if ax is axes[0, 0] else None)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(what, fontsize=9)
        ax.grid(True, which="major", alpha=0.3)
    fig.suptitle(title or "error norms", fontsize=10)
    fig.legend(loc="outside lower center", ncols=min(len(runs), 2), fontsize=8, frameon=False)
    save(fig, path)


def write_recording(path, runs: list[Run], name: str) -> None:
    """One .rrd with every run under /VARIANT and the error-norm overlays under /compare."""
    import rerun as rr

    from ..sinks.recording import APPLICATION_ID, PALETTE, TIMELINE, log_run, time_ns

    rec = rr.RecordingStream(APPLICATION_ID)
    rec.save(str(path))
    try:
        rec.send_recording_name(name)
        rec.send_blueprint(_blueprint(runs), make_active=True, make_default=True)
        for k, r in enumerate(runs):
            log_run(rec, r.variant.scenario, r.plant, r.result, prefix=f"/{r.variant.name}")
            ns = time_ns(r.result.t)
            color = PALETTE[k % len(PALETTE)]
            for what, values in _overlays(r.result):
                ent = f"/compare/{what}/{r.variant.name}"
                rec.log(ent, rr.SeriesLines(names=r.variant.label, colors=color, widths=1.5), static=True, strict=True)
                rec.send_columns(ent, indexes=[rr.TimeColumn(TIMELINE, duration=ns)],
                                 columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values, dtype=np.float64)),
                                 strict=True)
    finally:
        rec.flush()
        rec.disconnect()


def _overlays(result) -> list:
    """(entity name under /compare, values (N,)): max |e| and max |e_q|, each also as log10."""
    out = []
    for sym, norm in (("e", error_norm(result)), ("e_q", error_norm_q(result))):
        if norm is not None:
            out += [(f"max_abs_{sym}", norm), (f"log10_max_abs_{sym}", np.log10(np.maximum(norm, 1e-16)))]
    return out


def _blueprint(runs: list[Run]):
    import rerun.blueprint as rrb

    from ..sinks.recording import TIMELINE

    unit = error_unit(runs)
    columns = []
    for r in runs:
        v, lab = r.variant.name, r.variant.label
        views = [rrb.Spatial3DView(origin=f"/{v}/world", name=f"{lab}: agents"),
                 rrb.TimeSeriesView(origin=f"/{v}/errors", name=f"{lab}: errors e")]
        if error_norm_q(r.result) is not None:  # (run's layout: physical/e_q, or e_q_summary above 32 agents)
            views.append(rrb.TimeSeriesView(origin=f"/{v}/physical", name=f"{lab}: physical error e_q = q - q^d",
                                            contents=[f"+ /{v}/physical/e_q", f"+ /{v}/physical/e_q_summary"]))
        if r.result.s is not None:
            views.append(rrb.TimeSeriesView(origin=f"/{v}/sliding", name=f"{lab}: s"))
        views.append(rrb.TimeSeriesView(origin=f"/{v}/inputs/T_a", name=f"{lab}: inputs T_a"))
        if (r.metrics.get("applied_forces") or {}).get("rows_differing"):  # (recorded only then: log_run)
            views.append(rrb.TimeSeriesView(origin=f"/{v}/inputs", name=f"{lab}: inputs T_i applied by the actuators "
                                            "(after their limits)",
                                            contents=[f"+ /{v}/inputs/T_applied", f"+ /{v}/inputs/T_applied_summary"]))
        columns.append(rrb.Vertical(*views))
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/compare/log10_max_abs_e", name="log10 max |e| (all runs)"),
                rrb.TimeSeriesView(origin="/compare/log10_max_abs_e_q", name="log10 max |e_q| (all runs)"),
                rrb.TimeSeriesView(origin="/compare/max_abs_e", name=f"max |e| [{unit}] (all runs)"),
                rrb.TimeSeriesView(origin="/compare/max_abs_e_q", name=f"max |e_q| [{unit}] (all runs)"),
            ),
            rrb.Horizontal(*columns),
            row_shares=[1, 3],
        ),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


#: The members of a compare output set (after the stem NAME).
SUFFIXES = (".compare.png", ".compare.md", ".compare.rrd", ".compare.json")


def write_outputs(outs, source, runs: list[Run], *, rerun: bool = True) -> dict:
    """Stages NAME.compare.{json,md,png[,rrd]} in the open :class:`~formation_mj.outputs.OutputSet`
    ``outs`` (written all together when it closes); returns {kind: final path}."""
    stem = outs.stem
    title = f"{stem}: " + " vs ".join(r.variant.name for r in runs)
    outs.write(".compare.png", lambda p: plot_error_norms(p, runs, title))
    notes = "\n\n".join(x.strip() for x in [units_line(runs)] + _band_e_q_lines(runs)  # (+ the e_q band's window)
                          + short_window_lines(runs))
    outs.write(".compare.md", lambda p: p.write_text(f"# {title}\n\n{notes}\n\n{markdown_table(runs)}\n"))
    if rerun:
        outs.write(".compare.rrd", lambda p: write_recording(p, runs, f"{stem}.compare"))
    doc = json_document(source, runs)
    doc["run_id"] = outs.run_id
    doc["outputs"] = {s.removeprefix(".compare."): str(p) for s, p in outs.written.items()} | {
        "json": str(outs.final(".compare.json"))}
    outs.write(".compare.json", lambda p: p.write_text(json.dumps(doc, indent=2, allow_nan=False, default=float)))
    return {s.removeprefix(".compare."): p for s, p in outs.written.items()}


# ----------------------------------------------------------------------------- command line
def add_arguments(p) -> None:
    p.add_argument("scenario", metavar="SCENARIO", type=scenario_path)
    p.add_argument("--controllers", metavar="A,B,...",
                   help="variants to run, in order: [compare.NAME] names of the scenario and/or scenario .toml "
                        "files (their [controller] and [estimate]); default: every [compare.NAME] table")
    p.add_argument("--out", type=Path, default=Path("runs"), help="output directory (default: runs/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a value in every variant (applied last); repeatable")
    p.add_argument("--no-rerun", action="store_true", help="do not write the .rrd recording")
    p.add_argument("--quiet", action="store_true", help="no progress lines, no metrics table")


def cmd(args) -> int:
    from ..outputs import EXIT_DIVERGED, EXIT_INVALID, EXIT_OK, OutputSet, check_name, counted, error
    from ..simulation.memory import check_memory

    names = None
    if args.controllers is not None:
        names = [x for x in args.controllers.split(",")]
        if any(not x.strip() for x in names):
            error(f"{args.scenario}: --controllers: empty name in {args.controllers!r}")
            return EXIT_INVALID
    base, variants = load_variants(args.scenario, names, args.overrides)
    stem = base.get("name") if isinstance(base.get("name"), str) else args.scenario.stem
    check_name(stem, source=args.scenario, key="name")
    for v in variants:
        check_memory(v.scenario)
    out = args.out
    log = None if args.quiet else (lambda msg: print(msg, file=sys.stderr))
    if log:  # what the variants define that their runs do not use, or that makes them different tasks
        for line in [n for v in variants for n in v.notes] + mismatch_notes(variants):
            log(line)
    if log:  # what MuJoCo's compiler warned of in the variants' agent and estimate files, once each, as `run` says it
        from ..outputs import compile_note_lines

        for line in dict.fromkeys(x for v in variants for x in compile_note_lines(v.scenario)):
            log(line)
    with OutputSet(out, stem, SUFFIXES) as outs:  # checked and locked before the first run
        runs = run_variants(variants, log=log)
        write_outputs(outs, args.scenario, runs, rerun=not args.no_rerun)
    if not args.quiet:
        print(console_table(runs, f"{stem}: {counted(len(runs), 'variant')} -> {out}/{stem}.compare.*"))
    status = EXIT_OK
    for r in runs:
        if r.result.diverged is not None:
            t, reason = r.result.diverged
            error(f"{r.variant.name}: the simulation diverged in the step ending at t = {t:.4g} s ({reason}); "
                  "the outputs hold its rows recorded before it")
            status = EXIT_DIVERGED
    return status
