"""The cheaper metrics of a sweep's runs give the same values, bit for bit: the row maxima
(column by column instead of numpy's reduction over short trailing axes), the reference
velocity the physical error reuses (sampled once with q_a^d instead of twice), and a sweep
job's metrics and error norms against plain numpy over the run's own arrays."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT
from formation_mj import run, scenario_from_dict
from formation_mj.commands import sweep
from formation_mj.model.scenario import read_toml
from formation_mj.sinks import metrics

SPEC = ROOT / "scenarios" / "sweeps" / "estimate_mass_spread.toml"


@pytest.mark.parametrize("shape", [(5001, 4, 2), (7, 3), (9, 1, 1), (40, 50, 2), (3, 2, 40), (0, 4, 2)])
def test_row_max_is_numpys_max_bit_for_bit(shape):
    rng = np.random.default_rng(1)
    a = np.abs(rng.standard_normal(shape))
    if a.size:
        a.reshape(len(a), -1)[len(a) // 2, -1] = np.nan  # a NaN propagates as numpy's does
        a.reshape(len(a), -1)[0] = 0.0
    want = a.max(axis=tuple(range(1, a.ndim)))
    got = metrics.row_max(a)
    assert got.shape == want.shape and got.tobytes() == want.tobytes()
    if a.ndim == 3 and a.shape[1] > 1:  # a non-contiguous slice, as the metrics take them
        assert metrics.row_max(a[:, 1:]).tobytes() == a[:, 1:].max(axis=(1, 2)).tobytes()


def test_the_reused_reference_velocity_is_the_resampled_one():
    """qvel_des read after qa_des reuses the velocity sampled with it; read first, it samples
    the reference itself: both give the same bytes."""
    data = read_toml(ROOT / "scenarios" / "seed_ch6_smc_sat.toml")
    data["duration"] = 2.0
    sc = scenario_from_dict(data, base_dir=ROOT / "scenarios")
    first, after = run(sc), run(sc)
    assert first.control_path == "compiled"
    alone = first.qvel_des
    after.qa_des
    assert after._derive.inner._vel is not None  # (the sample the reuse takes)
    assert after.qvel_des.tobytes() == alone.tobytes()
    assert after.edot_q.tobytes() == first.edot_q.tobytes()


def test_a_sweep_jobs_metrics_are_plain_numpys_over_its_arrays():
    job = sweep.jobs(sweep.load_spec(SPEC, ["duration=5"]))[1]
    out = sweep.run_job(job, keep_payload=True)
    m, arrays = out["metrics"], out["keep"]["arrays"]
    e, t = np.abs(arrays["e"]), arrays["t"]
    per_row = e.max(axis=(1, 2))
    w = t >= m["steady_window_start"]
    eq = np.abs(arrays["q"] - arrays["q_des"]).max(axis=(1, 2))
    eqd = np.abs(arrays["qvel"] - arrays["qvel_des"]).max(axis=(1, 2))
    assert m["max_abs_e_L"] == e[:, 0].max() and m["max_abs_e_E"] == e[:, 1:].max()
    assert m["steady_state_band"] == per_row[w].max() and m["max_abs_e_L_after"] == e[w, 0].max()
    assert m["max_abs_e_q"] == eq.max() and m["e_q_final"] == eq[-1]
    assert m["max_abs_edot_q_after"] == eqd[w].max()
    assert m["max_abs_s"] == np.abs(arrays["s"]).max()
    assert out["norms"]["max_abs_e"].tobytes() == per_row.tobytes()
    assert out["norms"]["max_abs_e_L"].tobytes() == e[:, 0].max(axis=1).tobytes()
    assert out["norms"]["max_abs_e_E"].tobytes() == e[:, 1:].max(axis=(1, 2)).tobytes()
