"""The compiled callback is one cfunc per law family (simulation._kernels.family_of), compiled
when a run first needs it: a point-mass computed-torque run (the seed) compiles its own small
callback, not the general one with every law path (stage, law_stage, inertia_stage, Mdot by
RNE), which is most of a first run's compile time. No wall clock is read: what a run compiled
is what numba wrote into an empty cache directory, and which dispatchers hold a signature."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

import formation_mj
from conftest import ROOT, seed
from formation_mj.simulation import _kernels, _native

# A run in a fresh process: its control path, the families it compiled, the _kernels
# dispatchers that hold a signature (compiled or loaded from the cache in that process).
_PROBE = """
import json, sys
from numba.core.registry import CPUDispatcher
from formation_mj import load_scenario, run
from formation_mj.simulation import _kernels
r = run(load_scenario(sys.argv[1], ["duration=0.2"]))
print(json.dumps({"path": r.control_path,
                  "families": sorted(k for k, (fn, _) in _kernels._CONTROLS.items() if fn is not None),
                  "dispatchers": sorted(k for k, v in vars(_kernels).items()
                                        if isinstance(v, CPUDispatcher) and v.signatures)}))
"""

# The general callback's own kernels: none of them is on the point-mass path.
_GENERAL_ONLY = ("stage", "law_stage", "inertia_stage", "rne_mdot", "gather_blocks", "Madot_mul", "average_of")


def _new_process_run(scenario: str, cache=None) -> dict:
    """The probe's report for ``scenario`` run in a new process (``cache``: its NUMBA_CACHE_DIR)."""
    env = {**os.environ, **({"NUMBA_CACHE_DIR": str(cache)} if cache is not None else {})}
    # a generous bound (a first compile on 2 loaded cores), not a timing
    proc = subprocess.run([sys.executable, "-c", _PROBE, str(ROOT / "scenarios" / scenario)], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _fresh_run(tmp_path, scenario: str) -> tuple[dict, list[str]]:
    """(the probe's report, the names of the cache index files written) for ``scenario`` run
    in a new process with an empty NUMBA_CACHE_DIR (so every kernel it needs is compiled)."""
    cache = tmp_path / "numba_cache"
    cache.mkdir()
    report = _new_process_run(scenario, cache)
    return report, sorted(p.name for p in cache.rglob("*.nbi"))


def _kernel_files(written: list[str], name: str) -> list[str]:
    """The index files of _kernels' function ``name`` (``_kernels.NAME-LINE.pyXY.nbi``)."""
    return [f for f in written if f.startswith(f"_kernels.{name}-")]


def test_a_seed_run_compiles_only_the_point_mass_callback(tmp_path):
    report, written = _fresh_run(tmp_path, "seed_ch6_ct.toml")
    assert report["path"] == "compiled"
    assert report["families"] == [_kernels.POINT_MASS_CT]
    # the observation sees what the run compiled: the point-mass callback and its callee
    assert _kernel_files(written, f"_control_{_kernels.POINT_MASS_CT}"), written
    assert _kernel_files(written, "S_inv_T_mul"), written
    # and the general callback with its law paths was not compiled, nor loaded
    assert not _kernel_files(written, "_control"), written
    for name in _GENERAL_ONLY:
        assert not _kernel_files(written, name), (name, written)
        assert name not in report["dispatchers"], (name, report["dispatchers"])


def test_a_sensed_run_takes_the_sensed_stages_callback_alone():
    """Its integrator stages write qdot_L alone: not the general callback (the probe before
    the run checks that qdot_L bit for bit against the stage's own sum)."""
    report = _new_process_run("sensing.toml")
    assert report["path"] == "compiled"
    assert report["families"] == [_kernels.SENSED_STAGES]


def test_family_of_picks_the_point_mass_family_for_point_masses_under_computed_torque():
    C = np.zeros(len(_kernels.SLOTS), dtype=np.int64)
    S = _native.S
    C[S["law"]], C[S["switching"]] = _kernels.CT, 10  # diagonal constant blocks
    assert _kernels.family_of(C) == _kernels.POINT_MASS_CT
    C[S["switching"]] = 70  # and ctrl = T, uniform E gains
    assert _kernels.family_of(C) == _kernels.POINT_MASS_CT
    for slot, value in (("law", _kernels.SMC), ("switching", 0), ("mdot", 1), ("inertia", _kernels.INERTIA_PLANT)):
        D = C.copy()
        D[S[slot]] = value
        assert _kernels.family_of(D) == _kernels.GENERAL, slot


def test_the_point_mass_callback_and_the_general_one_give_the_same_run(monkeypatch):
    """The point-mass family is the general callback with branches removed: forced onto the
    general one, a seed run's arrays are the same bit for bit."""
    sc = formation_mj.scenario_from_dict(seed(duration=1.0))
    first = formation_mj.run(sc)
    monkeypatch.setattr(_kernels, "family_of", lambda C: _kernels.GENERAL)
    general = formation_mj.run(sc)
    assert first.control_path == general.control_path == "compiled"
    assert {_kernels.POINT_MASS_CT, _kernels.GENERAL} <= set(_kernels._CONTROLS)
    a, b = first.arrays(), general.arrays()
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=True), k
