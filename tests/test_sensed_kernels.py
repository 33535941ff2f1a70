"""The compiled sensing kernels (formation_mj.simulation._sensing_kernels, used by both paths
of a sensed run through formation_mj.simulation.sensed_stage): checked against the plain-numpy
sensor and estimators of formation_mj.maths.sensing, and the runs built on them."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest

import formation_mj
from conftest import ROOT, seed
from formation_mj.maths import sensing
from formation_mj.simulation import _sensing_kernels as sk
from formation_mj.simulation import sensed_stage
from test_sensed_path import DISTURBANCES, NOISY, _assert_identical, _both

N, M, SAMPLES = 5, 2, 40


def _config(velocity: str, delay: int = 2) -> sensing.SensingConfig:
    return sensing.SensingConfig(period=0.01, noise=np.array([0.003, 0.001]), resolution=np.array([0.001, 0.0]),
                                 delay_samples=delay, velocity=velocity, cutoff=10.0, process_noise=1.5)


def _trajectory() -> tuple[np.ndarray, np.ndarray]:
    t = 0.01 * np.arange(SAMPLES)[:, None, None]
    w = np.linspace(0.5, 2.0, N * M).reshape(1, N, M)
    return np.sin(w * t) + 0.1 * w, np.random.default_rng(7).standard_normal((SAMPLES, N, M))


def _kernel_sensor(cfg, q, chunk: int) -> np.ndarray:
    """The sensor kernel's outputs, the noise drawn ``chunk`` samples at a time."""
    rng = np.random.default_rng(11)
    H, y, out = np.zeros((cfg.delay_samples + 1, N, M)), np.zeros((N, M)), []
    W, used = np.zeros((chunk, N, M)), chunk
    for k in range(SAMPLES):
        if used == chunk:
            W[:], used = rng.standard_normal(W.shape), 0
        sk.measure(H, k, q[k], W[used], cfg.noise, cfg.resolution, y)
        used += 1
        out.append(y.copy())
    return np.array(out)


@pytest.mark.parametrize("chunk", [1, 3, 64])
def test_the_sensor_kernel_is_the_numpy_sensor_bit_for_bit_for_any_noise_chunk(chunk):
    """Noise drawn K samples at a time from the seeded Generator is the same sequence as one
    draw per sample; the ring buffer returns the sample ``delay`` samples back (the first until
    then); quantisation rounds half to even as numpy does. So equal, not close."""
    cfg = _config("kalman")
    q, _ = _trajectory()
    ref = sensing.Sensor(cfg, N, M, np.random.default_rng(11))
    want = np.array([ref.measure(q[k]) for k in range(SAMPLES)])
    np.testing.assert_array_equal(_kernel_sensor(cfg, q, chunk), want)


def test_the_kalman_kernel_follows_the_numpy_filter():
    """The scalar 2x2 Kalman (explicit formulas, symmetric P) against the numpy filter (its
    ``x @ F.T`` and full P): the same recursion, so equal up to the rounding of a few
    operations per step (1e-12 relative over 40 steps is a thousand times that)."""
    cfg = _config("kalman")
    q, acc = _trajectory()
    ref = sensing.Kalman(cfg, q[0])
    X, P = np.zeros((2, N, M)), np.zeros((3, N, M))
    R = np.ascontiguousarray(np.broadcast_to(cfg.noise ** 2 + cfg.resolution ** 2 / 12.0 + 1e-18, (N, M)))
    P[0], P[2] = R.max() + 1e-12, 1.0
    Ts, qn = cfg.period, cfg.process_noise ** 2
    for k in range(SAMPLES):
        want = ref.update(q[k], acc[k - 1] if k else None)
        sk.kalman(q[k], acc[k - 1] if k else acc[0], X, P, R, k == 0, Ts, qn * Ts ** 4 / 4, qn * Ts ** 3 / 2,
                  qn * Ts ** 2)
        np.testing.assert_allclose(X[0], want[0], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(X[1], want[1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(P[1], ref.P[..., 0, 1], rtol=1e-12)


def test_the_differentiation_kernel_is_the_numpy_filter():
    cfg = _config("differentiation")
    q, _ = _trajectory()
    ref = sensing.Differentiator(cfg, q[0])
    Y, V = np.zeros((N, M)), np.zeros((N, M))
    alpha = 1.0 - np.exp(-2 * np.pi * cfg.cutoff * cfg.period)
    for k in range(SAMPLES):
        want = ref.update(q[k])
        sk.differentiate(q[k], Y, V, k == 0, alpha, cfg.period)
        np.testing.assert_array_equal(Y, want[0])
        np.testing.assert_array_equal(V, want[1])


def test_the_noise_chunk_keeps_memory_bounded_at_10000_agents():
    assert sensed_stage.noise_chunk(4, 2) == sensed_stage.CHUNK
    assert 1 <= sensed_stage.noise_chunk(10_000, 2) * 10_000 * 2 <= 2 ** 20
    assert sensed_stage.noise_chunk(10 ** 7, 3) == 1


def test_a_small_noise_chunk_changes_no_number_and_the_run_steps_in_compiled_code(monkeypatch):
    """Three samples of noise at a time (refilled from Python 100 times in a 3 s run, inside the
    compiled step loop): the same arrays as the default chunk, on both paths; the compiled run
    took its steps in the sensed step loop."""
    sc = formation_mj.scenario_from_dict(seed(duration=3.0, sensing={**NOISY, "velocity": "kalman"},
                                              disturbances=copy.deepcopy(DISTURBANCES), estimate={"disturbance": 1.0}))
    a, b = _both(sc)
    _assert_identical(a, b)
    calls = []
    real = sensed_stage.SensedKernelStage.steps
    monkeypatch.setattr(sensed_stage, "CHUNK", 3)
    monkeypatch.setattr(sensed_stage.SensedKernelStage, "steps", lambda self, *args: calls.append(1) or real(self, *args))
    c, d = _both(sc)
    _assert_identical(c, d)
    assert calls
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(c.arrays()[k], v, err_msg=k)


def test_a_sensed_law_without_kernel_says_it_runs_in_python_at_each_sample():
    """Potentials have no compiled kernel: the run is "compiled" (its integrator stages) and
    its reason says that the sensor, the estimator and the law run in Python at each sample."""
    d = tomllib.loads((ROOT / "scenarios" / "potentials_tetrahedron.toml").read_text())
    d.pop("compare", None)
    dt = d.get("sim", {}).get("timestep", 0.01)
    d["duration"] = 20 * dt
    d["sensing"] = {"rate": 1.0 / dt, "velocity": "differentiation", "cutoff": 0.2 / dt}
    r = formation_mj.run(formation_mj.scenario_from_dict(d))
    assert r.control_path == "compiled"
    assert "run in Python at each sample" in r.control_path_reason and "\n" not in r.control_path_reason


def test_the_recorded_hash_of_the_law_kernels_file_is_current():
    """The sensing kernels that call into _kernels.py are cached on disk only while
    _kernels.py is the file whose hash _sensing_kernels.KERNELS_SHA records (numba's cache
    does not notice a change of another file). After a change of _kernels.py, set KERNELS_SHA
    to the first 16 hex digits of its sha256 (else those kernels compile afresh in every process)."""
    import hashlib
    from pathlib import Path

    from formation_mj.simulation import _kernels

    current = hashlib.sha256(Path(_kernels.__file__).read_bytes()).hexdigest()[:16]
    assert sk.KERNELS_CURRENT, f"set KERNELS_SHA = \"{current}\" in formation_mj/simulation/_sensing_kernels.py"


@pytest.mark.parametrize("changes", [
    {"sensing": {**NOISY, "velocity": "kalman"}, "estimate": {"masses": [37, 24, 35, 9], "disturbance": 1.0},
     "disturbances": DISTURBANCES},
    {"sensing": {**NOISY, "velocity": "differentiation", "cutoff": 10.0}, "controller": {
        "kind": "sliding_mode", "lambda": 2.0, "gamma": 200.0, "m1": 120.0, "switching": "saturation",
        "boundary_layer": 0.5, "_replace": True}},
], ids=["kalman-estimate-disturbed", "differentiation-smc"])
def test_the_kernel_path_agrees_with_the_numpy_sensor_estimator_and_law(changes, monkeypatch):
    """The kernel stage against the plain-numpy one (numpy sensor, estimators, law, LAPACK
    solves; forced by refusing the kernel stage): the same run up to rounding. 3 s of a stable
    closed loop keep the rounding differences near 1e-13 of each array's scale; 1e-11 leaves a
    factor 100 for that, while a wrong sample (a delay off by one, a wrong h^ or expected acceleration)
    would move the numbers by the sensor's millimetres."""
    sc = formation_mj.scenario_from_dict(seed(duration=3.0, **copy.deepcopy(changes)))
    a = formation_mj.run(sc)
    assert a.control_path == "compiled" and a.control_path_reason is None
    monkeypatch.setattr(sensed_stage, "gap", lambda *args: "refused by the test")
    b = formation_mj.run(sc)
    assert "refused by the test" in b.control_path_reason
    for k, v in b.arrays().items():
        np.testing.assert_allclose(a.arrays()[k], v, rtol=0, atol=1e-11 * max(1.0, np.abs(v).max()), err_msg=k)
    assert np.abs(a.q_hat - a.q).max() > 1e-4  # the sensor's noise is in both
