"""References: exact derivatives, the third-order transition profile, vector = scalar sampling."""

from __future__ import annotations

import numpy as np
import pytest

from formation_mj.maths.references import Formation, Polynomial, Reference, Sinusoids, Transition, ref3_profile


def _fd_check(sample, t, h=1e-5):
    """Central differences of position and velocity against the analytic derivatives."""
    p0, v0, a0 = sample(t)
    pp, vp, _ = sample(t + h)
    pm, vm, _ = sample(t - h)
    return np.abs((pp - pm) / (2 * h) - v0).max(), np.abs((vp - vm) / (2 * h) - a0).max()


def test_ref3_profile_is_rest_to_rest_with_continuous_acceleration():
    p, v, a = ref3_profile(np.array([0.0, 1.0]))
    np.testing.assert_array_equal(p, [0.0, 1.0])
    np.testing.assert_array_equal(v, [0.0, 0.0])
    np.testing.assert_array_equal(a, [0.0, 0.0])
    tau = np.linspace(0, 1, 4001)
    p, v, a = ref3_profile(tau)
    assert np.all(np.diff(p) >= 0)  # monotone
    assert np.abs(np.diff(a)).max() < 32 * (tau[1] - tau[0]) * 1.0001  # jerk bounded by 32: a continuous
    np.testing.assert_allclose(p + p[::-1], 1.0, atol=1e-15)  # odd symmetry about tau = 1/2


@pytest.mark.parametrize("t", [0.3, 10.5, 12.7, 15.2, 20.99, 33.0])  # away from the jerk steps
def test_formation_derivatives_are_exact(t):
    f = Formation(initial=np.array([[0.0, 10.0], [0.0, 10.0], [0.0, 10.0]]),
                  transitions=(Transition(10.0, 21.0, np.array([[0, 10], [-10, -10], [0, 10.0]])),
                               Transition(31.0, 45.0, np.array([[0, 10], [-20, -10], [0, 10.0]]))))
    dv, da = _fd_check(f, t)
    assert dv < 1e-8 and da < 1e-7  # central-difference truncation at h = 1e-5


def test_formation_holds_and_reaches_targets():
    to = np.array([[1.0, 2.0]])
    f = Formation(initial=np.zeros((1, 2)), transitions=(Transition(2.0, 4.0, to),))
    for t, want in [(0.0, 0.0), (2.0, 0.0), (4.0, 1.0), (9.0, 1.0)]:
        np.testing.assert_array_equal(f(t)[0], want * to)
    np.testing.assert_allclose(f(3.0)[0], 0.5 * to, atol=1e-15)


def test_polynomial_and_sinusoids_derivatives():
    poly = Polynomial(np.array([[0.0, 0.0, 0.05], [1.0, -2.0, 0.3, 0.01]][0:1] * 2))
    for t in (0.0, 1.0, 7.5):
        p, v, a = poly(t)
        np.testing.assert_allclose(p, 0.05 * t * t)
        np.testing.assert_allclose(v, 0.1 * t)
        np.testing.assert_allclose(a, 0.1)
    sin = Sinusoids(offset=np.array([0.5]), amplitude=np.array([[1.0, 0.5]]), omega=np.array([[1.0, 5.0]]),
                    phase=np.array([[0.0, -5 * np.pi / 2]]))
    for t in (0.0, 0.7, 3.1):
        dv, da = _fd_check(sin, t)
        assert dv < 1e-8 and da < 1e-7


def test_vector_sampling_equals_scalar_evaluation_bit_for_bit():
    ref = Reference(Polynomial(np.array([[0, 0, 0.05], [0, 1.0, 0]])),
                    Formation(np.array([[0.0, 10.0], [3.0, 1.0]]),
                              (Transition(1.0, 2.5, np.array([[1.0, 1.0], [2.0, 2.0]])),)))
    times = np.linspace(0, 4, 401)
    block = ref.sample(times)
    for k, t in enumerate(times):
        np.testing.assert_array_equal(block[k], ref(t))


def test_ordered_times_give_the_same_samples_as_unordered_ones_bit_for_bit():
    """Ordered times (a reference table's) are indexed by slices, any other by masks: the same
    elements, the same values, including times exactly at a transition's ends."""
    f = Formation(initial=np.array([[0.0, 10.0], [0.0, 10.0]]),
                  transitions=(Transition(1.0, 2.5, np.array([[1.0, 1.0], [2.0, 2.0]])),
                               Transition(3.0, 3.7, np.array([[-1.0, 0.5], [2.0, -2.0]]))))
    times = np.add.accumulate(np.concatenate([[0.0], np.full(500, 0.01)]))  # MuJoCo's times: by additions
    times = np.sort(np.concatenate([times, times + 0.005, [1.0, 2.5, 3.0, 3.7, 3.7]]))
    perm = np.random.default_rng(3).permutation(len(times))
    ordered, shuffled = f.sample(times), f.sample(times[perm])
    assert np.all(np.diff(times) >= 0) and not np.all(np.diff(times[perm]) >= 0)
    for a, b in zip(ordered, shuffled):
        np.testing.assert_array_equal(a[perm], b)
    np.testing.assert_array_equal(f.sample(times[::-1])[0][::-1], ordered[0])


def test_polynomial_is_numpys_polyval_of_polyders_coefficients_bit_for_bit():
    """The average polynomial and its derivatives are Horner's rule, the values numpy's own
    numpy.polynomial.polynomial.polyval gives for polyder's coefficients (an implementation
    nobody here wrote), bit for bit, for every degree, at MuJoCo's step times and anywhere."""
    from numpy.polynomial import polynomial as P

    rng = np.random.default_rng(5)
    t = np.concatenate([np.add.accumulate(np.full(3000, 0.01)), rng.uniform(-40, 40, 2000), [0.0, -0.0]])
    for K in (1, 2, 3, 5, 8):
        c = rng.normal(size=(2, K))
        p, v, a = Polynomial(c).sample(t)
        for d in range(2):
            c1 = P.polyder(c[d])
            np.testing.assert_array_equal(p[:, d], P.polyval(t, c[d]))
            np.testing.assert_array_equal(v[:, d], P.polyval(t, c1))
            np.testing.assert_array_equal(a[:, d], P.polyval(t, P.polyder(c1)))


def test_polynomial_is_accurate_to_its_rounding():
    """Horner's value of the seed's 0.05 t^2 is within an ulp or two of the exact square (a
    correctly rounded t * t times 0.05): no pow from the machine's vector library in between."""
    t = np.add.accumulate(np.concatenate([[0.0], np.full(5000, 0.01)]))
    p, v, a = Polynomial(np.array([[0.0, 0.0, 0.05]])).sample(t)
    exact = 0.05 * (t * t)
    assert np.all(np.abs(p[:, 0] - exact) <= 2 * np.spacing(np.maximum(exact, 1e-300)))
    np.testing.assert_array_equal(a[:, 0], 0.1)
    np.testing.assert_array_equal(v[:, 0], 0.1 * t)


def _ref3_both_formulas(tau):
    """The profile as its two quarter formulas evaluated on every element and picked by np.where
    (the definition :func:`ref3_profile` evaluates more cheaply, each element by its own formula)."""
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    j, q = 32.0, 0.25
    x = np.where(tau <= 0.5, tau, 1.0 - tau)
    first = x <= q
    y = x - q
    # powers as products (pow's last bit would be the vector library's, not IEEE's)
    p_half = np.where(first, j * (x * x * x) / 6.0, j * q ** 3 / 6.0 + j * q ** 2 / 2.0 * y + j * q * (y * y) / 2.0
                      - j * (y * y * y) / 6.0)
    v_half = np.where(first, j * (x * x) / 2.0, j * q ** 2 / 2.0 + j * q * y - j * (y * y) / 2.0)
    a_half = np.where(first, j * x, j * q - j * y)
    upper = tau > 0.5
    return np.where(upper, 1.0 - p_half, p_half), v_half, np.where(upper, -a_half, a_half)


def test_ref3_profile_is_its_quarter_formulas_bit_for_bit():
    """Each element computed by its own quarter's formula only gives the values of both formulas
    evaluated everywhere and picked per element: ordered and shuffled, at the quarter and half
    points and next to them, outside [0, 1] (clipped), NaN, and as a scalar."""
    rng = np.random.default_rng(11)
    edges = [0.0, 0.25, 0.5, 0.75, 1.0]
    near = [np.nextafter(e, d) for e in edges for d in (-1.0, 2.0)]
    tau = np.concatenate([np.linspace(-0.1, 1.1, 3001), rng.uniform(0, 1, 4000), edges, near, [np.nan]])
    for x in (tau, rng.permutation(tau), tau[:1], tau[:0]):
        for got, want in zip(ref3_profile(x), _ref3_both_formulas(x)):
            np.testing.assert_array_equal(got, want)
    for s in (0.1, 0.3, 0.6, 0.9):
        for got, want in zip(ref3_profile(s), _ref3_both_formulas(s)):
            assert np.shape(got) == np.shape(want) == () and got == want


def test_formation_at_table_times_writes_every_time_once_with_the_overwriting_definition():
    """At ordered times (a reference table's) each time is written once, by the hold or the
    transition it falls in; the values are those of the definition (every transition's span and
    the times after it, overwritten in order), which unordered times still take: transitions that
    touch (start = previous end) and times exactly at their ends included."""
    f = Formation(initial=np.array([[0.0, 10.0], [5.0, -1.0]]),
                  transitions=(Transition(1.0, 2.5, np.array([[1.0, 1.0], [2.0, 2.0]])),
                               Transition(2.5, 3.0, np.array([[-1.0, 0.5], [2.0, -2.0]])),
                               Transition(3.7, 4.1, np.array([[0.0, 0.0], [1.0, 1.0]]))))
    times = np.add.accumulate(np.concatenate([[0.0], np.full(500, 0.01)]))
    times = np.sort(np.concatenate([times, times + 0.005, [1.0, 2.5, 3.0, 3.7, 4.1, 4.1]]))
    perm = np.random.default_rng(4).permutation(len(times))
    out = tuple(np.full((len(times), 2, 2), np.nan) for _ in range(3))
    f.sample(times, out=out)
    shuffled = f.sample(times[perm])
    for a, b in zip(out, shuffled):
        assert np.isfinite(a).all()  # every time written
        np.testing.assert_array_equal(a[perm], b)


def test_a_polynomial_without_coefficients_is_zero():
    p, v, a = Polynomial(np.zeros((2, 0))).sample(np.array([0.0, 1.5, 40.0]))
    for x in (p, v, a):
        np.testing.assert_array_equal(x, np.zeros((3, 2)))
