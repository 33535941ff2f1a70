"""The figure ``formation-mj run`` writes for every run (``NAME.png``): the report's figures
6.4-6.9 for any scenario, on one page.

Panels:

* x-y-t trajectories (fig. 6.4; the first two generalised coordinates, time up), with the
  formation at a few snapshot times drawn as the neighbour chain joining the agents (solid) and
  their desired positions (dashed);
* the formation in the group's frame at those times, side by side: q_i - q_L (dots) and the
  desired slots q_i^d - q_L^d (rings), so the shape and its changes show at any scale;
* log10-scale errors (fig. 6.5 across its whole range): max |.| over the L row and over the E
  rows of every error series of :func:`formation_mj.maths.shape.error_series`, with the settling
  threshold, the settling time and the steady window; the axis spans a decade either side of
  the curves and the threshold (not below the 1e-16 floor), the legend sits where it covers no
  curve (:func:`formation_mj.sinks.plots.place_legend`);
* the error components, linear (fig. 6.5 left); the inputs T_a (figs. 6.6-6.8); the sliding
  variable s (fig. 6.9) for sliding mode, else the agents' inputs T_i: the law's commanded T,
  or, where the actuators applied less (a ctrlrange, forcerange or actuatorfrcrange limited
  them: ``Result.T_applied`` differs from T), the applied forces solid, the commanded ones
  faint and dashed in the same colours, the limit as grey dotted lines (where it is one finite
  joint-force range for every agent and DOF) and the y range the applied forces' (the legend
  says how far the commands went off it) (:func:`applied_inputs`).

The log panel draws the decades' grid only (its range is a few decades at least, where minor
gridlines would be dense stripes).

Agents with one DOF (a pendulum's hinge) have no second coordinate to draw: their first panel
is q_i(t) against t, with the agents (dots) and their desired q_i^d (rings) at the snapshot
times, and the second q_i - q_L against the agent's index, the snapshots side by side.

Every axis names its unit from the agents' joint types (:mod:`formation_mj.units`): a
coordinate in m (slide) or rad (hinge), errors and s in the agents' units ("m or rad" where
they have both), inputs in N, N m or "N or N m".

Above :data:`MAX_LINES_AGENTS` agents the per-coordinate panels show max |.| and RMS over the
E rows instead, and at most :data:`MAX_DRAWN_AGENTS` trajectories are drawn (evenly chosen).
"""

from __future__ import annotations

import numpy as np

from .. import units
from ..maths import shape
from ..maths.actuation import differing, joint_force_limits, uniform_limit
from .plots import SuperscriptLogFormatter, new_canvas, place_legend, save, series_color, thin_lines

MAX_LINES_AGENTS = 8  # up to this many agents, one line per decomposed coordinate
MAX_DRAWN_AGENTS = 40  # trajectories and snapshot chains drawn at most
SNAPSHOTS = 5


def snapshot_rows(t: np.ndarray, k: int = SNAPSHOTS) -> np.ndarray:
    """k rows evenly spread over the run, the first and the last included."""
    return np.unique(np.searchsorted(t, np.linspace(t[0], t[-1], k), side="left").clip(0, len(t) - 1))


def write_run_figure(path, scenario, plant, result, metrics: dict | None = None) -> None:
    """Writes the run's figure as a PNG at ``path`` (see the module docstring).

    Args:
        path: the output file.
        scenario, plant, result: the run (as :func:`formation_mj.sinks.recording.write_recording` takes them).
        metrics: the run's metrics (:func:`formation_mj.sinks.metrics.compute`), for the settling time
            and the steady window; optional.
    """
    t = result.t
    n, m = result.q.shape[1:]
    names, dof_units = _dof_names(plant.info, m), _dof_units(plant.info.joint_types, m)
    types = plant.info.joint_types
    pos, force = units.position_unit(types), units.force_unit(types)
    snaps = snapshot_rows(t)
    qd = shape.desired_q(scenario, plant, result, snaps)
    rel, rel_des = shape.group_frame(result, qd, snaps)
    drawn = np.unique(np.linspace(0, n - 1, min(n, MAX_DRAWN_AGENTS)).astype(int))

    # Fixed margins rather than the constrained layout, which measures every tick label in a
    # first full draw (2.7 s of this figure's 4.2 s, measured under load): the page is always
    # these six panels at this size.
    fig = new_canvas(15, 8.6)
    grid = fig.add_gridspec(2, 3, left=0.045, right=0.985, bottom=0.06, top=0.9, wspace=0.2, hspace=0.3)
    fig.suptitle(f"{scenario.name}: {n} x {scenario.agents.info.path.stem}, {scenario.controller}", fontsize=11)
    axis = [f"{name} [{unit}]" for name, unit in zip(names, dof_units)]  # (m,) each coordinate, its unit
    if m == 1:  # one coordinate: q_i(t) against t and q_i - q_L against the agent (no invented second axis)
        _qt(fig.add_subplot(grid[0, 0]), result, qd, snaps, drawn, axis[0])
        _group_line(fig.add_subplot(grid[0, 1]), t, snaps, rel, rel_des, drawn, f"{names[0]} - q_L [{dof_units[0]}]")
    else:
        _xyt(fig.add_subplot(grid[0, 0], projection="3d"), result, qd, snaps, drawn, axis)
        _group_frame(fig.add_subplot(grid[0, 1]), t, snaps, rel, rel_des, drawn, names, dof_units)
    _log_errors(fig.add_subplot(grid[0, 2]), result, scenario, metrics, f"|e| [{pos}]")
    _components(fig.add_subplot(grid[1, 0]), t, result.e, "e", "fig. 6.5: errors e", f"e [{pos}]", names)
    _components(fig.add_subplot(grid[1, 1]), t, result.ua, "T", "figs. 6.6-6.8: inputs T_a", f"T_a [{force}]",
                names)
    if result.s is not None:
        _components(fig.add_subplot(grid[1, 2]), t, result.s, "s", "fig. 6.9: sliding variable s",
                    f"s [{units.rate_unit(types)}]", names)
    else:
        applied, limit = applied_inputs(result, plant, metrics)
        if applied is None:
            _agent_inputs(fig.add_subplot(grid[1, 2]), t, result.T, names, f"T_i [{force}]")
        else:
            _applied_inputs(fig.add_subplot(grid[1, 2]), t, result.T, applied, limit, names, force)
    save(fig, path, compress_level=1)  # (RGB at zlib level 1: half the encoding time of RGBA at 6, ~5% smaller)


def _title(ax, text: str) -> None:
    """The panel's title, at the height matplotlib would choose. Left to itself, matplotlib
    measures every tick label of the axes a second time before each draw to find it (a tenth
    of this figure's time); with the x ticks below the axes only a y offset text ("1e-6",
    above the axis) can push a title up, so without one the title is placed at once (y = 1)."""
    fmt = ax.yaxis.get_major_formatter()
    fmt.set_locs(ax.yaxis.get_majorticklocs())  # (what the draw does; the limits are final here)
    below = ax.xaxis.get_ticks_position() == "bottom" and ax.xaxis.get_label_position() == "bottom"
    ax.set_title(text, fontsize=9, y=1.0 if below and not fmt.get_offset() else None)


def _dof_names(info, m: int) -> tuple[str, ...]:
    """(m,) each DOF's name: its joint's (the DOF's label where joints have several DOFs),
    q{k} where the agent file names none."""
    names = tuple(info.joint_names) if len(info.joint_names) == m else tuple(getattr(info, "dof_labels", ()))
    return tuple(names[k] if k < len(names) and names[k] else f"q{k}" for k in range(m))


def _dof_units(joint_types, m: int) -> tuple[str, ...]:
    """(m,) each DOF's coordinate unit from its joint's type (:func:`formation_mj.units.dof_position_units`);
    the agents' units for every DOF where the types are not one per DOF."""
    if len(joint_types) == m:
        return units.dof_position_units(joint_types)
    return (units.position_unit(joint_types),) * m


def _xyt(ax, result, qd, snaps, drawn, axis) -> None:
    """The 3-D panel: x-y-t trajectories of the first two coordinates (``axis``: their labels)."""
    t, q = result.t, result.q
    step = max(1, len(t) // 1500)
    rows = np.arange(0, len(t), step)
    x = q[..., 0]
    y = q[..., 1] if q.shape[2] > 1 else np.zeros_like(x)
    for i in drawn:
        ax.plot(x[rows, i], y[rows, i], t[rows], color=series_color(i), lw=1.0)
    for f, k in enumerate(snaps):
        chain = q[k, drawn]
        ax.plot(chain[:, 0], chain[:, 1] if q.shape[2] > 1 else 0 * chain[:, 0], np.full(len(drawn), t[k]),
                color="0.15", lw=1.0, marker="o", ms=2.5)
        d = qd[f, drawn]
        ax.plot(d[:, 0], d[:, 1] if q.shape[2] > 1 else 0 * d[:, 0], np.full(len(drawn), t[k]),
                color="0.45", lw=0.8, ls="--")
    ax.set_xlabel(axis[0])
    ax.set_ylabel(axis[1] if len(axis) > 1 else "")
    ax.set_zlabel("t [s]")
    ax.view_init(elev=22, azim=-60)
    ax.set_title("fig. 6.4: trajectories, formation at snapshots\n(dark: the agents' chain, dashed: desired)",
                 fontsize=9)


def _group_frame(ax, t, snaps, rel, rel_des, drawn, names, dof_units) -> None:
    """The snapshots side by side in the group's frame, each shifted right by one width."""
    pts = np.concatenate([rel[:, drawn, :2].reshape(-1, 2), rel_des[:, drawn, :2].reshape(-1, 2)])
    width = max(float(np.ptp(pts[:, 0])), float(np.ptp(pts[:, 1])), 1e-6) * 1.35
    for f, k in enumerate(snaps):
        dx = f * width
        a, d = rel[f, drawn], rel_des[f, drawn]
        ax.plot(d[:, 0] + dx, d[:, 1], color="0.6", lw=0.8, ls="--")
        ax.plot(a[:, 0] + dx, a[:, 1], color="0.2", lw=0.9)
        ax.scatter(d[:, 0] + dx, d[:, 1], s=60, facecolors="none", edgecolors=[series_color(i) for i in drawn],
                   lw=1.0)
        ax.scatter(a[:, 0] + dx, a[:, 1], s=14, c=[series_color(i) for i in drawn], zorder=3)
        ax.annotate(f"t = {t[k]:.3g} s", (dx + np.mean(d[:, 0]), float(pts[:, 1].max())), ha="center",
                    va="bottom", fontsize=8, xytext=(0, 4), textcoords="offset points")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{names[0]} - q_L [{dof_units[0]}] (snapshots shifted right)")
    ax.set_ylabel(f"{names[1]} - q_L [{dof_units[1]}]" if len(names) > 1 else "")
    ax.set_title("formation in the group's frame: q_i - q_L (dots), desired slots (rings)", fontsize=9)
    ax.grid(True, alpha=0.3)


def _qt(ax, result, qd, snaps, drawn, ylabel: str) -> None:
    """1-DOF agents' trajectory panel: q_i(t) against t, and at each snapshot time the desired
    q_i^d (rings) and the agents (dots)."""
    t, q = result.t, result.q[..., 0]
    for i in drawn:
        ax.plot(t, q[:, i], color=series_color(i), lw=1.0)
    for f, k in enumerate(snaps):
        ax.plot(np.full(len(drawn), t[k]), qd[f, drawn, 0], ls="none", marker="o", ms=7, mfc="none",
                mec="0.35", mew=1.0)
        ax.plot(np.full(len(drawn), t[k]), q[k, drawn], ls="none", marker="o", ms=3, color="0.15")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    thin_lines(ax)
    _title(ax, "fig. 6.4: trajectories q_i(t), formation at snapshots\n(dots: the agents, rings: desired q_i^d)")


def _group_line(ax, t, snaps, rel, rel_des, drawn, ylabel: str) -> None:
    """1-DOF agents' formation panel: q_i - q_L (dots) and q_i^d - q_L^d (rings) against the
    agent's index i, the snapshots side by side (snapshot f at f (n + 1) + i)."""
    n = rel.shape[1]
    colors = [series_color(i) for i in drawn]
    for f in range(len(snaps)):
        x = f * (n + 1) + drawn
        a, d = rel[f, drawn, 0], rel_des[f, drawn, 0]
        ax.plot(x, d, color="0.6", lw=0.8, ls="--")
        ax.plot(x, a, color="0.2", lw=0.9)
        ax.scatter(x, d, s=60, facecolors="none", edgecolors=colors, lw=1.0)
        ax.scatter(x, a, s=14, c=colors, zorder=3)
    ax.set_xticks(np.arange(len(snaps)) * (n + 1) + (n - 1) / 2, [f"t = {t[k]:.3g} s" for k in snaps], fontsize=8)
    ax.set_xlim(-1, len(snaps) * (n + 1) - 1)
    ax.set_xlabel(f"agents 0-{n - 1} left to right, at each snapshot time" if n > 1
                  else "agent 0, at each snapshot time")
    ax.set_ylabel(ylabel)
    ax.set_title("formation in the group's frame: q_i - q_L (dots), desired slots (rings)", fontsize=9)
    ax.grid(True, alpha=0.3)


def _log_errors(ax, result, scenario, metrics, ylabel: str) -> None:
    """The errors' log panel, its range the data's (:func:`formation_mj.maths.shape.log_range`:
    a decade either side of the curves and the threshold) and its legend off the curves."""
    t = result.t
    curves = []
    for name, err, kind in shape.error_series(result):
        values, labels = shape.log_error_lines(name, err, rows=kind, per_row_limit=0)
        for col, lab in zip(values.T, labels):
            y = 10.0 ** col
            curves += ax.semilogy(t, y, lw=1.0, color=series_color(len(curves)), label=lab.removeprefix("log10 "))
    thr = float(scenario.metrics.threshold)
    marks = [ax.axhline(thr, color="k", lw=0.8, ls=":", label=f"settling threshold {thr:g}")]
    if metrics:
        ts = metrics.get("settling_time")
        if ts is not None:
            marks.append(ax.axvline(ts, color="k", lw=0.8, ls="--", label=f"settling time {ts:.3g} s"))
        start = metrics.get("steady_window_start")
        if start is not None:
            ax.axvspan(start, t[-1], color="0.5", alpha=0.08, lw=0,
                       label=f"steady window from {start:.3g} s")
    ax.set_ylim(*shape.log_range([c.get_ydata() for c in curves], marks=[thr]))
    ax.yaxis.set_major_formatter(SuperscriptLogFormatter())
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    # The decades' grid only: on a range of a few decades (a decade either side of the curves)
    # matplotlib puts minor ticks at 2..9 x each decade, whose lines would be dense grey stripes;
    # over more than 10 decades it has no minor ticks at all.
    ax.grid(True, alpha=0.3, which="major")
    thin_lines(ax)
    _title(ax, "fig. 6.5 over its whole range: |e|, log scale")
    place_legend(ax, curves, marks=marks, fontsize=7, framealpha=0.85)


def _components(ax, t, arr, sym, title, ylabel, names) -> None:
    N, n, m = arr.shape
    if n <= MAX_LINES_AGENTS:
        labels = [f"{sym}_L"] + [f"{sym}_E[{j}]" for j in range(1, n)]
        for j in range(n):
            for c in range(m):
                ax.plot(t, arr[:, j, c], lw=0.8, color=series_color(j * m + c), label=f"{labels[j]}.{names[c]}")
    else:
        for c in range(m):
            ax.plot(t, arr[:, 0, c], lw=0.9, color=series_color(c), label=f"{sym}_L.{names[c]}")
        ax.plot(t, np.abs(arr[:, 1:]).max(axis=(1, 2)), lw=0.9, color=series_color(m), label=f"max |{sym}_E|")
        ax.plot(t, np.sqrt(np.mean(arr[:, 1:] ** 2, axis=(1, 2))), lw=0.9, color=series_color(m + 1),
                label=f"rms {sym}_E")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    thin_lines(ax)
    _title(ax, title)
    ax.legend(fontsize=6, ncol=2 if n * m > 6 else 1, loc="best", framealpha=0.85)


def _agent_inputs(ax, t, T, names, ylabel: str) -> None:
    N, n, m = T.shape
    if n <= MAX_LINES_AGENTS:
        for i in range(n):
            for c in range(m):
                ax.plot(t, T[:, i, c], lw=0.8, color=series_color(i * m + c), label=f"agent{i}.{names[c]}")
    else:
        ax.plot(t, np.abs(T).max(axis=(1, 2)), lw=0.9, color=series_color(0), label="max |T_i|")
        ax.plot(t, np.sqrt(np.mean(T ** 2, axis=(1, 2))), lw=0.9, color=series_color(1), label="rms T_i")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    thin_lines(ax)
    _title(ax, "the agents' inputs T_i")
    ax.legend(fontsize=6, ncol=2 if n * m > 6 else 1, loc="best", framealpha=0.85)


def applied_inputs(result, plant, metrics: dict | None) -> tuple[np.ndarray | None, tuple[float, float] | None]:
    """(``result.T_applied`` (N, n, m), the actuators' joint-force limit (lo, hi) or None) where
    the forces MuJoCo's actuators applied differ from the law's commanded T beyond round-off
    (``metrics['applied_forces']['rows_differing']`` where the metrics have it, else
    :func:`formation_mj.maths.actuation.differing`); (None, None) where they do not, or the run
    has no T_applied: the panel is then the commanded T as ever.

    The limit is drawn only where it is one finite range for every agent and DOF
    (:func:`formation_mj.maths.actuation.uniform_limit`) of actuators whose forces numpy
    computes exactly (:func:`formation_mj.simulation.applied.simple_gap` None: a bias or
    activation dynamics make the reachable force state-dependent)."""
    figures = (metrics or {}).get("applied_forces")
    if figures is not None and not figures["rows_differing"]:
        return None, None
    applied = getattr(result, "T_applied", None)
    if applied is None or (figures is None and not differing(result.T, applied)["rows"]):
        return None, None
    return applied, _limit(plant)


def _limit(plant) -> tuple[float, float] | None:
    """The uniform finite joint-force limit of the plant's agent actuators, or None (see
    :func:`applied_inputs`)."""
    from ..simulation import applied as applied_mod

    model, layout = getattr(plant, "model", None), getattr(plant, "layout", None)
    if model is None or layout is None or applied_mod.simple_gap(model, layout) is not None:
        return None
    return uniform_limit(joint_force_limits(**applied_mod.tables(model, layout)))


#: How far the applied forces' y range is widened, as a fraction of its span, either side.
_INPUT_MARGIN = 0.08


def _applied_inputs(ax, t, T, applied, limit, names, force: str) -> None:
    """The T_i panel of a run whose actuators applied less than the law commanded: the applied
    forces solid (what the agents got), the commanded T thin, faint and dashed in the same colour
    per agent and DOF, the limit (``limit``: (lo, hi) or None) as grey dotted lines. The y range
    is the applied forces' and the limit's (:func:`_input_range`); where the commanded forces go
    beyond it, the legend's entry for them says how far ("commanded by the law, up to X: off
    the axis"; in the legend, which sits off the curves, rather than a note the curves or the
    legend could hide)."""
    from matplotlib.lines import Line2D

    N, n, m = T.shape
    if n <= MAX_LINES_AGENTS:
        for i in range(n):
            for c in range(m):
                ax.plot(t, applied[:, i, c], lw=0.8, color=series_color(i * m + c), label=f"agent{i}.{names[c]}")
        for i in range(n):
            for c in range(m):
                ax.plot(t, T[:, i, c], lw=0.6, ls="--", alpha=0.45, color=series_color(i * m + c))
    else:
        with np.errstate(over="ignore", invalid="ignore"):
            ax.plot(t, np.abs(applied).max(axis=(1, 2)), lw=0.9, color=series_color(0), label="max |T_i|")
            ax.plot(t, np.sqrt(np.mean(applied ** 2, axis=(1, 2))), lw=0.9, color=series_color(1), label="rms T_i")
            ax.plot(t, np.abs(T).max(axis=(1, 2)), lw=0.6, ls="--", alpha=0.45, color=series_color(0))
            ax.plot(t, np.sqrt(np.mean(T ** 2, axis=(1, 2))), lw=0.6, ls="--", alpha=0.45, color=series_color(1))
    lines = list(ax.lines)
    solid, dashed = lines[:len(lines) // 2], lines[len(lines) // 2:]
    commanded = Line2D([], [], color="0.35", lw=0.6, ls="--", label="commanded by the law")
    handles = solid + [commanded]
    if limit is not None:
        handles.append(ax.axhline(limit[0], color="0.45", lw=0.9, ls=":",
                                  label=f"actuator limit {_limit_text(limit)} {force}"))
        if limit[1] != limit[0]:
            ax.axhline(limit[1], color="0.45", lw=0.9, ls=":")
    span = _input_range([line.get_ydata() for line in solid], limit)
    if span is not None:
        ax.set_ylim(*span)
        peak = _beyond(np.concatenate([np.ravel(line.get_ydata()) for line in dashed]), span)
        if peak is not None:
            commanded.set_label(f"commanded by the law, up to {peak:.4g} {force}: off the axis")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"T_i [{force}]")
    ax.grid(True, alpha=0.3)
    thin_lines(ax)
    _title(ax, "the agents' inputs T_i: applied (solid),\ncommanded by the law (dashed)")
    ax.legend(handles=handles, fontsize=6, ncol=2 if len(handles) > 7 else 1, loc="best", framealpha=0.85)


def _beyond(values: np.ndarray, span: tuple[float, float]) -> float | None:
    """The finite value of ``values`` farthest outside ``span`` (lo, hi) (its sign kept), None
    when every finite one is inside."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v) & ((v < span[0]) | (v > span[1]))]
    return float(v[np.argmax(np.abs(v))]) if len(v) else None


def _limit_text(limit: tuple[float, float]) -> str:
    lo, hi = limit
    return f"\u00b1{hi:.4g}" if lo == -hi else f"{lo:.4g} .. {hi:.4g}"


def _input_range(lines, limit) -> tuple[float, float] | None:
    """The y range (lo, hi) of the applied forces ``lines`` (their finite values) and the limit,
    widened by :data:`_INPUT_MARGIN` of its span either side; None when nothing is finite."""
    values = [np.asarray(y, dtype=np.float64).ravel() for y in lines] + ([np.asarray(limit)] if limit else [])
    values = np.concatenate(values) if values else np.empty(0)
    values = values[np.isfinite(values)]
    if not len(values):
        return None
    lo, hi = float(values.min()), float(values.max())
    pad = _INPUT_MARGIN * (hi - lo) if hi > lo else max(abs(hi), 1.0) * _INPUT_MARGIN
    return lo - pad, hi + pad
