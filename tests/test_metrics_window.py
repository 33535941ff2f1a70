"""``[metrics] after`` means the rows at or after that time on the run's time grid.

A recorded time is MuJoCo's accumulated ``d.time``: the seed's row 650 holds 6.499999999999906
for 6.5 s. ``t >= after`` left that row out, so ``after = 6.5`` started the window at 6.51 s.
"""

from __future__ import annotations

import numpy as np
import pytest

import formation_mj
from formation_mj.model.scenario import scenario_from_dict
from formation_mj.sinks import metrics
from conftest import ROOT, seed


@pytest.fixture(scope="module")
def seed_run():
    return formation_mj.run(scenario_from_dict(seed(duration=8.0), base_dir=ROOT / "scenarios"))


def test_the_row_at_a_round_start_time_is_in_the_window(seed_run):
    t = seed_run.t
    k = 650  # 6.5 s at dt = 0.01
    assert t[k] < 6.5, "the test needs a recorded time a few ulps short of the nominal one"
    assert abs(t[k] - 6.5) < 1e-9
    w = metrics.from_time(t, 6.5)
    assert w[k] and not w[k - 1] and w[k:].all() and not w[:k].any()


def test_after_figures_include_that_row(seed_run):
    m = metrics.compute(seed_run, threshold=1e-3, after=6.5)
    e = np.abs(seed_run.e)
    k = 650
    assert m["steady_window_start"] == 6.5
    assert m["max_abs_e_L_after"] == float(e[k:, 0].max())
    assert m["rms_e_after"] == float(np.sqrt(np.mean(seed_run.e[k:] ** 2)))
    band_q = np.abs(seed_run.e_q).reshape(len(seed_run.t), -1).max(axis=1)
    assert m["steady_band_e_q"] == float(band_q[k:].max())


def test_the_tolerance_never_reaches_the_previous_row():
    # rows 1e-9 s apart at t = 1000 s: the 1e-9 relative tolerance (1e-6 s) is capped at a quarter of the spacing
    t = 1000.0 + np.arange(10) * 1e-9
    w = metrics.from_time(t, t[5])
    assert not w[4] and w[5:].all()
    assert metrics.from_time(np.array([0.0, 1.0]), np.inf).tolist() == [False, False]
    assert metrics.from_time(np.array([0.0, 1.0]), -np.inf).tolist() == [True, True]
