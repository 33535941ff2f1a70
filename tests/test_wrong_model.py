"""A whole separate estimate XML (wrong CoM offset, 20 % less inertia, no damping) on
configuration-dependent agents: sliding mode stays in its boundary layer and beats computed
torque, which has no robustness term."""

from __future__ import annotations

import numpy as np

import formation_mj
from formation_mj.model.scenario import read_toml, scenario_from_dict
from conftest import ROOT

SCENARIO = ROOT / "scenarios" / "planar_wrong_model.toml"


def _run(controller=None):
    data = read_toml(SCENARIO)
    variants = data.pop("compare")
    if controller:
        data["controller"] = variants[controller]["controller"]
    return formation_mj.run(scenario_from_dict(data, base_dir=SCENARIO.parent))


def test_sliding_mode_copes_with_a_wrong_estimate_model():
    smc = _run()
    ct = _run("ct")
    late = smc.t > 24
    assert np.abs(smc.s[late]).max() < 1.0  # inside the boundary layer Phi = 1
    band_smc, band_ct = np.abs(smc.e[late]).max(), np.abs(ct.e[late]).max()
    assert band_smc < 0.5 * band_ct, (band_smc, band_ct)  # measured 0.194 vs 0.457 (holonomic)
    # and so do the physical errors q - q^d (q^d of the true model: the wrong estimate moves
    # where the law steers the agents, so these are larger than S_W^-1 e of the law's weights)
    q_smc, q_ct = np.abs(smc.e_q[late]).max(), np.abs(ct.e_q[late]).max()
    assert q_smc < 0.5 * q_ct, (q_smc, q_ct)  # measured 0.355 vs 0.821 (0.238 vs 0.801 against the estimate's)
