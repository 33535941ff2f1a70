"""The compiled reference-table fill (formation_mj.simulation._reference_kernels) gives the
numpy definition's values (formation_mj.maths.references) bit for bit: the table a run's
callback reads equals what the recorder, the metrics and any other time's direct evaluation
compute. Exact equality is the right test: both do the same IEEE operations in the same order
per element (numba compiles without fast-math)."""

import numpy as np
import pytest

from formation_mj import load_scenario
from formation_mj.maths.references import Formation, Polynomial, Reference, Sinusoids, Transition
from formation_mj.simulation._reference_kernels import TableFill
from formation_mj.simulation.sources import ReferenceTable


def _bits(x):
    return np.ascontiguousarray(x).view(np.int64)


def _check(ref, times):
    fill = TableFill.of(ref)
    assert fill is not None
    got = np.full((len(times), 3) + ref.sample(times[:1]).shape[2:], np.nan)
    fill(times, got)
    np.testing.assert_array_equal(_bits(got), _bits(ref.sample(times)))  # (signed zeros too)
    return got


def _steps(n, dt):
    return np.add.accumulate(np.concatenate([[0.0], np.full(n, dt)]))  # MuJoCo's times: by additions


def test_bundled_scenarios_tables_equal_the_numpy_definition_bit_for_bit():
    """Every bundled scenario's reference at its run's step starts and half steps."""
    from pathlib import Path

    seen = 0
    for path in sorted(Path(__file__).resolve().parents[1].glob("scenarios/*.toml")):
        sc = load_scenario(path)
        if TableFill.of(sc.reference) is None:
            continue
        dt = sc.sim.timestep
        t0 = _steps(int(round(sc.duration / dt)) + 1, dt)
        _check(sc.reference, t0)
        _check(sc.reference, t0[:-1] + 0.5 * dt)
        seen += 1
    assert seen >= 5


@pytest.mark.parametrize("K", [1, 2, 3, 4, 7])
def test_random_polynomials_and_formations_bit_for_bit(K):
    """Random degrees and coefficients; transitions that touch, overlap and come out of order
    (the overwriting definition); times at the transitions' ends and next to them, before the
    first, after the last, negative, shuffled, repeated, and NaN."""
    rng = np.random.default_rng(K)
    m, r = 3, 4
    starts = [1.0, 2.5, 2.0, 6.0]
    ends = [2.5, 3.0, 4.0, 6.5]
    trs = tuple(Transition(s, e, rng.normal(size=(r, m)) * 5) for s, e in zip(starts, ends))
    ref = Reference(Polynomial(rng.normal(size=(m, K))), Formation(rng.normal(size=(r, m)), trs))
    edges = np.array(starts + ends)
    near = np.concatenate([np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf)])
    times = np.concatenate([_steps(800, 0.01), rng.uniform(-1, 8, 500), edges, near, [np.nan, 3.0, 3.0]])
    _check(ref, times)
    _check(ref, rng.permutation(times))
    _check(ref, times[:1])


def test_an_average_without_a_kernel_is_numpys_and_the_formation_still_compiled():
    """A sinusoid average (sin and cos: numpy's) beside a compiled formation fill."""
    rng = np.random.default_rng(2)
    avg = Sinusoids(offset=rng.normal(size=2), amplitude=rng.normal(size=(2, 3)), omega=rng.uniform(0.1, 3, (2, 3)),
                    phase=rng.normal(size=(2, 3)))
    ref = Reference(avg, Formation(np.ones((2, 2)), (Transition(0.5, 1.5, np.zeros((2, 2))),)))
    _check(ref, _steps(300, 0.01))


def test_the_run_table_holds_the_reference_at_every_stage_time():
    """ReferenceTable (a run's): each loaded chunk's step starts and half steps are
    ``reference.sample`` at those times, and a single-time evaluation (any other time) gives
    the same values as the table at its times (the run never depends on the table)."""
    sc = load_scenario("scenarios/seed_ch6_ct.toml", overrides=["duration=12"])
    dt = sc.sim.timestep
    nsteps = int(round(sc.duration / dt))
    table = ReferenceTable(sc.reference, dt, nsteps, (3, sc.n, sc.m), chunk=256)
    for step in (0, 256, 1024):
        table.load(step)
        L = np.isfinite(table.T0).sum()
        np.testing.assert_array_equal(table.R0[:L], sc.reference.sample(table.T0[:L]))
        np.testing.assert_array_equal(table.RH[:L - 1], sc.reference.sample(table.TH[:L - 1]))
        for k in (0, 7, L - 1):
            np.testing.assert_array_equal(table.R0[k], sc.reference(table.T0[k]))


def test_a_large_group_is_sampled_by_numpy_and_a_small_one_by_the_kernel():
    """From TableFill.LARGE formation values per time, numpy's vectorised sample is the faster
    (the kernel's fill is still the same values: checked on such a group directly)."""
    big = Reference(Polynomial(np.array([[0.0, 1.0], [2.0, 0.5]])),
                    Formation(np.ones((TableFill.LARGE // 2, 2)), (Transition(0.1, 0.3, np.zeros((TableFill.LARGE // 2, 2))),)))
    assert TableFill.of(big) is None
    times = _steps(60, 0.01)
    got = np.zeros((len(times), 3, TableFill.LARGE // 2 + 1, 2))
    TableFill(big)(times, got)
    np.testing.assert_array_equal(_bits(got), _bits(big.sample(times)))
    table = ReferenceTable(big, 0.01, 60, (3, TableFill.LARGE // 2 + 1, 2))
    table.load(0)
    np.testing.assert_array_equal(table.R0[:61], big.sample(times))


def test_a_polynomial_without_coefficients_fills_zeros():
    """(The kernel reads c[:, K-1]: an empty polynomial is given as one zero coefficient.)"""
    ref = Reference(Polynomial(np.zeros((2, 0))), Formation(np.ones((1, 2))))
    got = _check(ref, _steps(10, 0.01))
    np.testing.assert_array_equal(got[:, :, 0], 0.0)
