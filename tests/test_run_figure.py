"""The run figure (NAME.png, formation_mj/sinks/run_figure.py) and its drawing helpers
(formation_mj/sinks/plots.py): what the page shows, that thinning a line to its per-pixel-column
extremes keeps its peaks and its floor, and that the fast PNG writer writes the canvas's pixels."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

import formation_mj
from formation_mj.maths import shape
from formation_mj.sinks import metrics as metrics_mod
from formation_mj.sinks import plots, run_figure
from formation_mj.sinks.plots import m4_rows

from conftest import ROOT, seed

SEED_FILE = ROOT / "scenarios" / "seed_ch6_ct.toml"
SUP = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079")


# -- m4_rows: the rows a thinned line keeps ------------------------------------------------------
def _column_extremes(columns, y):
    out = {}
    for c in np.unique(columns):
        v = y[columns == c]
        v = v[np.isfinite(v)]
        out[c] = (v.min(), v.max()) if len(v) else None
    return out


def test_m4_rows_keep_every_columns_peak_floor_and_ends():
    rng = np.random.default_rng(3)
    N = 20_000
    t = np.linspace(0.0, 50.0, N)
    # an error decaying over 16 decades with isolated one-sample spikes and one-sample dips to
    # the floor: the shapes a log-scale error panel shows and a plain subsampling loses
    y = 10.0 ** (1.0 - 0.34 * t) * (1 + 0.5 * rng.random(N))
    y = np.maximum(y, 1e-16)
    spikes, dips = rng.choice(N, 40, replace=False), rng.choice(N, 40, replace=False)
    y[spikes] = 1e3
    y[dips] = 1e-16
    columns = np.floor(t / 50.0 * 437.3)  # ~46 samples a pixel column
    rows = m4_rows(columns, y)
    assert np.all(np.diff(rows) > 0)  # sorted, no repeats
    assert len(rows) <= 4 * len(np.unique(columns)) < N // 10
    assert rows[0] == 0 and rows[-1] == N - 1
    assert _column_extremes(columns[rows], y[rows]) == _column_extremes(columns, y)
    kept = {c: y[rows][columns[rows] == c] for c in np.unique(columns)}
    assert all(kept[columns[i]].max() == 1e3 for i in spikes if y[i] == 1e3)  # every spike's column keeps one
    assert all(kept[columns[i]].min() == 1e-16 for i in dips)  # and every dip's its floor
    assert y[rows].min() == 1e-16 and y[rows].max() == 1e3
    # each column's first and last rows stay: the joins to the neighbouring columns
    starts = np.flatnonzero(np.r_[True, columns[1:] != columns[:-1]])
    assert set(starts) | set(np.r_[starts[1:] - 1, N - 1]) <= set(rows)


def test_m4_rows_keep_non_finite_rows_so_gaps_stay_gaps():
    y = np.sin(np.linspace(0, 20, 5000))
    y[1000:1010] = np.nan
    y[3000] = np.inf
    columns = np.arange(5000) // 25
    rows = m4_rows(columns, y)
    assert set(range(1000, 1010)) | {3000} <= set(rows)
    assert _column_extremes(columns[rows], y[rows]) == _column_extremes(columns, y)
    assert m4_rows(np.zeros(2), np.array([1.0, 2.0])).tolist() == [0, 1]


def test_thin_lines_thins_only_long_data_lines_and_keeps_the_limits():
    fig = plots.new_canvas(5, 3)
    ax = fig.add_subplot()
    t = np.linspace(0, 10, 50_001)
    y = np.sin(7 * t) * np.exp(-t / 4)
    y[12_345] = 3.0  # one sample, far above the rest
    long_line = ax.plot(t, y)[0]
    short_line = ax.plot(t[::1000], y[::1000])[0]
    hline = ax.axhline(0.5)
    limits = (ax.get_xlim(), ax.get_ylim())
    plots.thin_lines(ax)
    assert (ax.get_xlim(), ax.get_ylim()) == limits
    assert len(long_line.get_xdata()) < 50_001 // 10
    assert long_line.get_ydata().max() == 3.0 and long_line.get_ydata().min() == y.min()
    assert len(short_line.get_xdata()) == 51
    assert hline.get_xdata() == [0, 1]
    # per pixel column of the drawn canvas (measured through matplotlib's own transform), the
    # thinned line spans what the whole line spans
    fig.canvas.draw()
    px_full = np.floor(ax.transData.transform(np.c_[t, y])[:, 0])
    px_thin = np.floor(ax.transData.transform(np.c_[long_line.get_xdata(), long_line.get_ydata()])[:, 0])
    assert _column_extremes(px_thin, long_line.get_ydata()) == _column_extremes(px_full, y)


# -- the superscript log labels ------------------------------------------------------------------
def test_superscript_log_formatter_writes_matplotlibs_decades_in_plain_text():
    f = plots.SuperscriptLogFormatter()
    assert [f(v) for v in (1e-16, 1e-3, 1.0, 10.0, 1e3)] == ["10⁻¹⁶", "10⁻³", "10⁰", "10¹", "10³"]
    assert "$" not in f(1e-16)


# -- the log panel's range -----------------------------------------------------------------------
def test_log_range_is_a_decade_either_side_of_the_finite_values_and_marks():
    y = np.array([np.nan, np.inf, 3e-4, 2.0, 0.0])  # a diverged run's NaN and inf, an exact zero: not drawn
    assert shape.log_range([y], marks=[1e-3]) == (3e-4 / 10, 20.0)
    assert shape.log_range([y], marks=[1e-6]) == (1e-6 / 10, 20.0)  # the threshold below the data
    assert shape.log_range([y, np.array([[50.0]])]) == (3e-4 / 10, 500.0)
    floor = 10.0 ** shape.LOG_FLOOR
    assert shape.log_range([np.array([floor, 1.0])]) == (floor, 10.0)  # never below the floor
    assert shape.log_range([np.array([np.nan])]) == (floor, 1.0)


# -- the legend placed off the curves -----------------------------------------------------------
def test_place_legend_finds_the_gap_between_curves_and_marks():
    """Curves along the top and the bottom, a reference line across the middle: the legend's
    default corners (upper/lower right) would cover a curve, and eight entries in one column
    are taller than either free band, so the legend goes into a band in two columns."""
    from matplotlib.path import Path as DrawnPath

    fig = plots.new_canvas(5, 3)
    ax = fig.add_subplot()
    x = np.linspace(0, 10, 200)
    curves = [ax.plot(x, np.full_like(x, v), label=f"at {v}")[0] for v in (0.9, 0.1)]
    marks = [ax.axhline(0.5, label="a threshold")]
    for k in range(5):
        ax.plot([], [], label=f"entry {k}")
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 1)
    one_column = ax.legend(fontsize=7, loc="upper right")
    fig.canvas.draw()
    band = ax.transData.transform([(0, 0.5), (0, 0.9)])[:, 1]
    assert one_column.get_window_extent().height > band[1] - band[0]  # (one column fits in no band)
    legend = plots.place_legend(ax, curves, marks=marks, fontsize=7)
    fig.canvas.draw()
    box = legend.get_window_extent()
    assert ax.get_legend() is legend and len(legend.get_texts()) == 8
    assert box.height < band[1] - band[0]  # (so in two columns)
    assert ax.get_window_extent().contains(box.x0, box.y0) and ax.get_window_extent().contains(box.x1, box.y1)
    for line in curves + marks:
        xy = line.get_transform().transform(np.c_[line.get_xdata(), line.get_ydata()])
        assert box.count_contains(xy) == 0 and not DrawnPath(xy).intersects_bbox(box, filled=False), line.get_label()


# -- the PNG writer ------------------------------------------------------------------------------
def test_fast_save_writes_the_pixels_savefig_writes(tmp_path):
    fig = plots.new_canvas(4, 3)
    ax = fig.add_subplot()
    ax.plot(np.linspace(0, 1, 300), np.sin(np.linspace(0, 9, 300)), lw=1.3, label="sin")
    ax.set_yscale("symlog")
    ax.set_title("a title")
    ax.legend()
    plots.save(fig, tmp_path / "slow.png")
    plots.save(fig, tmp_path / "fast.png", compress_level=1)
    slow, fast = iio.imread(tmp_path / "slow.png"), iio.imread(tmp_path / "fast.png")
    assert slow.shape == (300, 400, 4) and fast.shape == (300, 400, 3)  # opaque: written as RGB
    assert np.all(slow[..., 3] == 255)
    assert np.array_equal(slow[..., :3], fast)
    fig.set_facecolor((1, 1, 1, 0))  # a transparent figure keeps its alpha channel
    plots.save(fig, tmp_path / "clear.png", compress_level=1)
    assert iio.imread(tmp_path / "clear.png").shape == (300, 400, 4)


# -- the seed's run figure -----------------------------------------------------------------------
def _draw(tmp_path_factory, scenario):
    """Runs ``scenario`` and writes its figure twice: {fig (the first), result, metrics, paths, plant}."""
    plant = formation_mj.build_plant(scenario)
    result = formation_mj.run(scenario, plant=plant)
    m = metrics_mod.compute(result, threshold=scenario.metrics.threshold, after=scenario.metrics.after,
                            duration=scenario.duration, scenario=scenario, ctrl_range=plant.ctrl_range())
    tmp = tmp_path_factory.mktemp("run_figure")
    figs = []
    mp = pytest.MonkeyPatch()
    real_save = run_figure.save
    mp.setattr(run_figure, "save", lambda fig, path, **kw: (figs.append(fig), real_save(fig, path, **kw)))
    try:
        for name in ("a.png", "b.png"):
            run_figure.write_run_figure(tmp / name, scenario, plant, result, m)
    finally:
        mp.undo()
    return {"fig": figs[0], "result": result, "metrics": m, "paths": (tmp / "a.png", tmp / "b.png"),
            "plant": plant}


@pytest.fixture(scope="module")
def seed_figure(tmp_path_factory):
    return _draw(tmp_path_factory, formation_mj.load_scenario(SEED_FILE))


def test_seed_figure_has_its_panels_titles_labels_and_legends(seed_figure):
    fig = seed_figure["fig"]
    axes = fig.axes
    assert len(axes) == 6 and axes[0].name == "3d"
    assert fig.get_suptitle() == "seed_ch6_ct: 4 x point_mass, computed_torque"
    assert [ax.get_title() for ax in axes] == [
        "fig. 6.4: trajectories, formation at snapshots\n(dark: the agents' chain, dashed: desired)",
        "formation in the group's frame: q_i - q_L (dots), desired slots (rings)",
        "fig. 6.5 over its whole range: |e|, log scale",
        "fig. 6.5: errors e", "figs. 6.6-6.8: inputs T_a", "the agents' inputs T_i"]
    # point masses (x, y slides): lengths in m, forces in N
    assert [ax.get_ylabel() for ax in axes[2:]] == ["|e| [m]", "e [m]", "T_a [N]", "T_i [N]"]
    assert all(ax.get_xlabel() == "t [s]" for ax in axes[2:])
    assert (axes[0].get_xlabel(), axes[0].get_ylabel(), axes[0].get_zlabel()) == ("x [m]", "y [m]", "t [s]")
    assert (axes[1].get_xlabel(), axes[1].get_ylabel()) == ("x - q_L [m] (snapshots shifted right)", "y - q_L [m]")
    log_legend = [t.get_text() for t in axes[2].get_legend().get_texts()]
    ts = seed_figure["metrics"]["settling_time"]
    start = seed_figure["metrics"]["steady_window_start"]
    assert log_legend == ["max|e_L|", "max|e_E|", "max|e_q|", "settling threshold 0.001",
                          f"settling time {ts:.3g} s", f"steady window from {start:.3g} s"]
    names = ("x", "y")
    assert [t.get_text() for t in axes[3].get_legend().get_texts()] == [
        f"e_{r}.{c}" for r in ("L", "E[1]", "E[2]", "E[3]") for c in names]
    assert [t.get_text() for t in axes[5].get_legend().get_texts()] == [
        f"agent{i}.{c}" for i in range(4) for c in names]
    # the drawn artists: 4 trajectories + 5 chains + 5 desired chains; 5 snapshots x (2 lines, 2 scatters)
    assert len(axes[0].lines) == 14
    assert len(axes[1].lines) == 10 and len(axes[1].collections) == 10 and len(axes[1].texts) == 5
    assert [len(ax.lines) for ax in axes[2:]] == [5, 8, 8, 8]


def test_seed_figure_draws_every_series_to_its_peaks_and_floor(seed_figure):
    fig, result = seed_figure["fig"], seed_figure["result"]
    t = result.t
    N = len(t)
    for ax, arr in ((fig.axes[3], result.e), (fig.axes[4], result.ua), (fig.axes[5], result.T)):
        series = arr.reshape(N, -1)
        for line, y in zip(ax.lines, series.T):
            drawn = np.asarray(line.get_ydata())
            assert len(drawn) < N  # thinned ...
            assert drawn.max() == y.max() and drawn.min() == y.min()  # ... to the same extremes
            assert line.get_xdata()[0] == t[0] and line.get_xdata()[-1] == t[-1]
    floor = 10.0 ** shape.LOG_FLOOR
    expected = [10.0 ** c for name, err, kind in shape.error_series(result)
                for c in shape.log_error_lines(name, err, rows=kind, per_row_limit=0)[0].T]
    log_ax = fig.axes[2]
    for line, y in zip(log_ax.lines, expected):
        drawn = np.asarray(line.get_ydata())
        assert drawn.max() == y.max() and drawn.min() == y.min()
        # per pixel column of the saved canvas, the drawn line spans what the whole series spans
        px_full = np.floor(log_ax.transData.transform(np.c_[t, y])[:, 0])
        px_drawn = np.floor(log_ax.transData.transform(np.c_[line.get_xdata(), drawn])[:, 0])
        assert _column_extremes(px_drawn, drawn) == _column_extremes(px_full, y)
    assert min(y.min() for y in expected) == floor  # the seed's e_E reaches the floor ...
    assert log_ax.get_ylim() == (floor, 10 * max(y.max() for y in expected))  # ... and the axis goes down to it


def test_seed_figure_log_axis_labels_are_its_decades(seed_figure):
    log_ax = seed_figure["fig"].axes[2]
    lo, hi = log_ax.get_ylim()
    shown = [(tk.get_loc(), tk.label1.get_text()) for tk in log_ax.yaxis.get_major_ticks()
             if lo <= tk.get_loc() <= hi]
    assert len(shown) >= 8  # 1e-16 .. 1e1, every other decade
    for loc, text in shown:
        assert text == "10" + str(round(math.log10(loc))).translate(SUP)


def test_seed_figure_titles_sit_where_matplotlib_puts_them(seed_figure):
    fig = seed_figure["fig"]
    # the time panels' titles were placed at once (no y offset text to avoid); redrawn with
    # matplotlib's own placement they do not move
    placed = [ax.title.get_window_extent().bounds for ax in fig.axes[2:]]
    assert all(ax.title.get_position()[1] == 1.0 for ax in fig.axes[2:])
    assert all(not ax.yaxis.get_offset_text().get_text() for ax in fig.axes[2:])
    for ax in fig.axes[2:]:
        ax.set_title(ax.get_title(), fontsize=9, y=None)  # matplotlib's search
    fig.canvas.draw()
    assert [ax.title.get_window_extent().bounds for ax in fig.axes[2:]] == placed


def test_seed_figure_png_is_deterministic_and_drawn(seed_figure):
    a, b = seed_figure["paths"]
    assert a.read_bytes() == b.read_bytes()
    img = iio.imread(a)
    assert img.shape == (860, 1500, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 500


# -- 1-DOF agents, mixed joints, the log panel's range and legend -----------------------------------
def _suite() -> Path:
    """dm_control's suite folder, found without importing dm_control (its MJCF files only)."""
    spec = importlib.util.find_spec("dm_control")
    if spec is None:
        pytest.fail("dm-control is not installed: it is in the test extra (pip install -e '.[test]')")
    return Path(spec.submodule_search_locations[0]) / "suite"


@pytest.fixture(scope="module")
def pendulum_figure(tmp_path_factory):
    """Three of dm_control's pendulums (one hinge each, upright at q = 0, a motor limited to
    +-1 N m): the computed torque law asks for up to ~120 N m, the motors give 1 and gravity's
    torque reaches 4.9 N m, so the pendulums fall away and their errors stay far above the threshold."""
    d = seed(agents={"model": str(_suite() / "pendulum.xml"), "count": 3, "actuators": "torque",
                     "base_positions": [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
                     "initial_positions": [[0.1], [-0.2], [0.3]], "_replace": True},
             duration=2.0, sim={"timestep": 0.005, "integrator": "RK4", "gravity": [0, 0, -9.81]},
             average={"kind": "polynomial", "coefficients": [[0.0, 0.1]], "_replace": True},
             formation={"initial": [[0.2], [0.2]], "transitions": [], "_replace": True},
             controller={"kind": "computed_torque", "kp": 100.0, "kv": 20.0, "_replace": True})
    return _draw(tmp_path_factory, formation_mj.scenario_from_dict(d))


def test_a_1dof_figure_draws_one_coordinate_and_invents_no_second(pendulum_figure):
    fig, result = pendulum_figure["fig"], pendulum_figure["result"]
    assert pendulum_figure["plant"].info.joint_names == ("hinge",) and result.q.shape[1:] == (3, 1)
    axes = fig.axes
    assert len(axes) == 6 and all(ax.name == "rectilinear" for ax in axes)  # no 3-D panel, no dummy axis
    labels = [(ax.get_xlabel(), ax.get_ylabel()) for ax in axes]
    assert labels[:2] == [("t [s]", "hinge [rad]"),
                          ("agents 0-2 left to right, at each snapshot time", "hinge - q_L [rad]")]
    # a hinge: angles in rad, torques in N m
    assert [y for _, y in labels[2:]] == ["|e| [rad]", "e [rad]", "T_a [N m]", "T_i [N m]"]
    assert not [lab for pair in labels for lab in pair if "q1" in lab or not lab]
    assert axes[0].get_title().startswith("fig. 6.4: trajectories q_i(t)")
    # the trajectories are q_i(t) against t; at each snapshot the agents and their desired q_i^d
    t, q = result.t, result.q[..., 0]
    for i, line in enumerate(axes[0].lines[:3]):
        assert line.get_ydata().max() == q[:, i].max() and line.get_ydata().min() == q[:, i].min()
        assert line.get_xdata()[0] == t[0] and line.get_xdata()[-1] == t[-1]
    snaps = run_figure.snapshot_rows(t)
    qd = shape.desired_q(None, pendulum_figure["plant"], result, snaps)
    marks = axes[0].lines[3:]
    assert len(marks) == 2 * len(snaps)
    for f, k in enumerate(snaps):
        np.testing.assert_array_equal(marks[2 * f].get_xdata(), np.full(3, t[k]))
        np.testing.assert_array_equal(marks[2 * f].get_ydata(), qd[f, :, 0])
        np.testing.assert_array_equal(marks[2 * f + 1].get_ydata(), q[k])
    # the formation: q_i - q_L (dots) and q_i^d - q_L^d (rings) against the agent's index, per snapshot
    rel, rel_des = shape.group_frame(result, qd, snaps)
    dots, rings = axes[1].collections[1::2], axes[1].collections[0::2]
    assert len(dots) == len(rings) == len(snaps)
    for f in range(len(snaps)):
        np.testing.assert_array_equal(dots[f].get_offsets(), np.c_[4 * f + np.arange(3), rel[f, :, 0]])
        np.testing.assert_array_equal(rings[f].get_offsets(), np.c_[4 * f + np.arange(3), rel_des[f, :, 0]])
    assert [tk.get_text() for tk in axes[1].get_xticklabels()] == [f"t = {t[k]:.3g} s" for k in snaps]
    a, b = pendulum_figure["paths"]
    assert a.read_bytes() == b.read_bytes()


def test_the_log_range_is_the_datas_and_the_legend_covers_no_curve(pendulum_figure):
    """The pendulums' errors stay near 1 (never below 1e-2): the axis spans a decade either side
    of what is drawn (the threshold line included), not down to the 1e-16 floor, and the legend
    sits off the curves."""
    fig, result, m = pendulum_figure["fig"], pendulum_figure["result"], pendulum_figure["metrics"]
    ax = fig.axes[2]
    drawn = [10.0 ** c for name, err, kind in shape.error_series(result)
             for c in shape.log_error_lines(name, err, rows=kind, per_row_limit=0)[0].T]
    lo = min(min(y.min() for y in drawn), m["settling_threshold"])
    assert lo == 1e-3 and min(y.min() for y in drawn) > 1e-2
    assert ax.get_ylim() == (lo / 10, 10 * max(y.max() for y in drawn))
    from matplotlib.path import Path as DrawnPath

    box = ax.get_legend().get_window_extent()
    for line in ax.lines[:len(drawn)]:
        xy = ax.transData.transform(np.c_[line.get_xdata(), line.get_ydata()])  # (pixels, as drawn)
        assert box.count_contains(xy) == 0, line.get_label()
        assert not DrawnPath(xy).intersects_bbox(box, filled=False), line.get_label()  # nor crosses it


def test_mixed_agents_axes_name_both_units(tmp_path_factory):
    """planar_body_offset: x, y slides and a theta hinge."""
    sc = formation_mj.load_scenario(ROOT / "scenarios" / "planar_bodies.toml", overrides=["duration=0.2"])
    fig = _draw(tmp_path_factory, sc)["fig"]
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes[2:]] == ["|e| [m or rad]", "e [m or rad]", "T_a [N or N m]",
                                                    "T_i [N or N m]"]
    assert (axes[0].get_xlabel(), axes[0].get_ylabel()) == ("x [m]", "y [m]")  # the slides' own unit
    assert (axes[1].get_xlabel(), axes[1].get_ylabel()) == ("x - q_L [m] (snapshots shifted right)", "y - q_L [m]")


def test_the_log_panel_draws_the_decades_grid_not_the_dense_minor_one(pendulum_figure):
    """The pendulums' log axis spans about five decades: matplotlib puts minor ticks at 2..9 x
    every decade there, and a grid on them is dense grey stripes; only the decades' lines are drawn."""
    ax = pendulum_figure["fig"].axes[2]
    lo, hi = ax.get_ylim()
    minor = [tk for tk in ax.yaxis.get_minor_ticks() if lo <= tk.get_loc() <= hi]
    major = [tk for tk in ax.yaxis.get_major_ticks() if lo <= tk.get_loc() <= hi]
    assert len(minor) >= 16 and len(major) >= 4  # (the minor ticks are there: a grid on them could be drawn)
    assert not [tk.get_loc() for tk in minor if tk.gridline.get_visible()]
    assert all(tk.gridline.get_visible() for tk in major)


# -- the T_i panel where the actuators applied less than the law commanded ------------------------
def test_saturated_inputs_panel_draws_the_applied_forces_the_commands_dashed_and_the_limit(pendulum_figure):
    """dm_control's pendulum motor: ctrlrange +-1, gear 1, so the joints get at most 1 N m while
    the law commands up to ~120 N m. The panel draws what the agents got (solid), the commands
    (faint, dashed, same colour), the +-1 N m limit, a y range for the applied forces, and says
    how far the commands went off it."""
    fig, result = pendulum_figure["fig"], pendulum_figure["result"]
    ax = fig.axes[5]
    assert pendulum_figure["metrics"]["applied_forces"]["rows_differing"] > 0
    assert ax.get_title() == "the agents' inputs T_i: applied (solid),\ncommanded by the law (dashed)"
    n, m = result.T.shape[1:]
    data = [line for line in ax.lines if line.get_transform() is ax.transData]
    limits = [line for line in ax.lines if line.get_transform() is not ax.transData]
    assert len(data) == 2 * n * m
    applied, commanded = data[:n * m], data[n * m:]
    for k, (a, c) in enumerate(zip(applied, commanded)):
        i, d = divmod(k, m)
        assert a.get_linestyle() == "-" and c.get_linestyle() == "--" and c.get_alpha() < 1
        assert a.get_color() == c.get_color() == plots.series_color(k)
        assert a.get_ydata().max() == result.T_applied[:, i, d].max()  # (thinned to the same extremes)
        assert a.get_ydata().min() == result.T_applied[:, i, d].min()
        assert c.get_ydata().max() == result.T[:, i, d].max() and c.get_ydata().min() == result.T[:, i, d].min()
    assert sorted(line.get_ydata()[0] for line in limits) == [-1.0, 1.0]
    assert all(line.get_linestyle() == ":" for line in limits)
    lo, hi = ax.get_ylim()
    assert -1.2 < lo < -1.0 and 1.0 < hi < 1.2  # the applied forces' range (and the limit's), readable
    peak = result.T.reshape(-1)[np.argmax(np.abs(result.T))]
    assert abs(peak) > 100  # the commands go far off the axis, and the legend says how far
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts == [f"agent{i}.hinge" for i in range(n)] + [
        f"commanded by the law, up to {peak:.4g} N m: off the axis", "actuator limit \u00b11 N m"]


def test_an_unsaturated_runs_inputs_panel_is_the_commanded_T_as_before(seed_figure):
    """The seed saturates nothing (no limits): its T_i panel is what it was before the applied
    forces were drawn: n * m solid lines of the commanded T, the title and legend unchanged, no
    limit lines, the axis matplotlib's own for T; the applied-forces path is not taken at all,
    whether the metrics are given or not."""
    fig, result, plant, m = seed_figure["fig"], seed_figure["result"], seed_figure["plant"], seed_figure["metrics"]
    assert m["applied_forces"]["rows_differing"] == 0
    assert run_figure.applied_inputs(result, plant, m) == (None, None)
    assert run_figure.applied_inputs(result, plant, None) == (None, None)
    ax = fig.axes[5]
    n, k = result.T.shape[1:]
    assert ax.get_title() == "the agents' inputs T_i" and len(ax.lines) == n * k
    assert all(line.get_linestyle() == "-" and line.get_transform() is ax.transData for line in ax.lines)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        f"agent{i}.{c}" for i in range(n) for c in ("x", "y")]
    lo, hi = ax.get_ylim()  # (the default 5 % margin round the commanded T)
    span = result.T.max() - result.T.min()
    assert lo == pytest.approx(result.T.min() - 0.05 * span) and hi == pytest.approx(result.T.max() + 0.05 * span)


def test_applied_inputs_without_metrics_or_without_a_model(pendulum_figure):
    """Without the metrics the difference is measured from T and T_applied; a plant without a
    model gives no limit to draw (which limits are drawn: tests/test_applied.py's uniform_limit)."""
    result, plant = pendulum_figure["result"], pendulum_figure["plant"]
    applied, limit = run_figure.applied_inputs(result, plant, None)
    assert applied is result.T_applied and limit == (-1.0, 1.0)

    class NoModel:  # (a plant without a model: the limit cannot be read)
        info = plant.info

    assert run_figure.applied_inputs(result, NoModel(), None)[1] is None


@pytest.mark.parametrize("limit", [(-1.0, 1.0), None])
def test_many_saturated_agents_draw_max_and_rms_of_the_applied_forces_and_of_the_commands(limit):
    """Above MAX_LINES_AGENTS agents the panel draws max |.| and RMS of the applied forces
    (solid) and of the commands (dashed); without a uniform limit no dotted line, the range the
    applied forces' alone."""
    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 1.0, 60)
    T = rng.normal(0, 5, (60, run_figure.MAX_LINES_AGENTS + 2, 2))
    applied = np.clip(T, -1.0, 1.0)
    fig, ax = plots.new_figure(5, 4, layout=None)
    run_figure._applied_inputs(ax, t, T, applied, limit, ("x", "y"), "N")
    data = [line for line in ax.lines if line.get_transform() is ax.transData]
    assert [line.get_linestyle() for line in data] == ["-", "-", "--", "--"]
    np.testing.assert_array_equal(data[0].get_ydata(), np.abs(applied).max(axis=(1, 2)))
    np.testing.assert_array_equal(data[2].get_ydata(), np.abs(T).max(axis=(1, 2)))
    dotted = [line for line in ax.lines if line.get_transform() is not ax.transData]
    texts = [x.get_text() for x in ax.get_legend().get_texts()]
    assert texts[:2] == ["max |T_i|", "rms T_i"] and texts[2].startswith("commanded by the law, up to ")
    lo, hi = ax.get_ylim()
    assert hi < np.abs(T).max()  # (the commands' peak is off the axis, as the legend says)
    if limit is None:
        assert not dotted and len(texts) == 3
        a, b = min(line.get_ydata().min() for line in data[:2]), max(line.get_ydata().max() for line in data[:2])
        assert b == 1.0 and lo == pytest.approx(a - 0.08 * (b - a)) and hi == pytest.approx(b + 0.08 * (b - a))
    else:
        assert sorted(line.get_ydata()[0] for line in dotted) == [-1.0, 1.0] and texts[3] == "actuator limit \u00b11 N"
        assert lo == pytest.approx(-1.16) and hi == pytest.approx(1.16)
