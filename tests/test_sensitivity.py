"""jaxtele.studies.sensitivity: Sobol indices against the analytic indices of standard test functions."""

import jax
import numpy as np
import pytest

from jaxtele.studies import sensitivity

KEY = jax.random.PRNGKey(0)


def _linear_indices(a, bounds):
    # y = sum a_i x_i with x_i ~ U(lo_i, hi_i): Var_i = a_i^2 (hi - lo)^2 / 12, no interactions
    v = a**2 * (bounds[:, 1] - bounds[:, 0]) ** 2 / 12.0
    return v / v.sum(), v / v.sum()


def _g_function(x, a):
    return np.prod((np.abs(4.0 * x - 2.0) + a) / (1.0 + a), axis=-1)


def _g_indices(a):
    # Sobol's g-function on [0, 1]^d: V_i = 1 / (3 (1 + a_i)^2), V = prod(1 + V_i) - 1
    vi = 1.0 / (3.0 * (1.0 + a) ** 2)
    var = np.prod(1.0 + vi) - 1.0
    total = np.array([vi[i] * np.prod(np.delete(1.0 + vi, i)) for i in range(len(a))]) / var
    return vi / var, total


def _ishigami(x, a=7.0, b=0.1):
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def _ishigami_indices(a=7.0, b=0.1):
    # Ishigami & Homma (1990) on [-pi, pi]^3: the closed-form variance decomposition
    v1 = 0.5 * (1 + b * np.pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * np.pi**8 * (1 / 18 - 1 / 50)
    var = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / var, np.array([v1 + v13, v2, v13]) / var


def test_design_is_saltelli_A_B_and_AB_with_column_i_from_B():
    bounds = np.array([[0.0, 1.0], [-2.0, 2.0], [10.0, 11.0]])
    n, d = 8, 3
    pts = sensitivity.design(bounds, n, KEY)
    assert pts.shape == (n * (d + 2), d) and pts.dtype == np.float64
    A, B, AB = pts[:n], pts[n : 2 * n], pts[2 * n :].reshape(d, n, d)
    for i in range(d):
        np.testing.assert_array_equal(AB[i][:, i], B[:, i])
        np.testing.assert_array_equal(np.delete(AB[i], i, axis=1), np.delete(A, i, axis=1))
    assert np.all(pts >= bounds[:, 0]) and np.all(pts <= bounds[:, 1])
    np.testing.assert_array_equal(pts, sensitivity.design(bounds, n, KEY))  # same key, same design
    assert not np.array_equal(pts, sensitivity.design(bounds, n, jax.random.PRNGKey(1)))


def test_linear_model_indices_and_intervals_cover_the_truth():
    bounds = np.array([[0.0, 1.0], [0.0, 2.0], [-1.0, 1.0], [0.0, 1.0]])
    a = np.array([1.0, 2.0, 0.5, 0.0])
    res = sensitivity.sobol_indices(lambda x: x @ a, bounds, 1024, KEY, n_resamples=200)
    first, total = _linear_indices(a, bounds)
    np.testing.assert_allclose(res.first, first, atol=0.03)
    np.testing.assert_allclose(res.total, total, atol=0.03)
    assert res.first.shape == res.total.shape == (4,)
    assert res.first_interval.shape == res.total_interval.shape == (4, 2)
    assert np.all(res.first_interval[:, 0] <= first + 0.01) and np.all(first - 0.01 <= res.first_interval[:, 1])
    assert np.all(res.total_interval[:, 0] <= total + 0.01) and np.all(total - 0.01 <= res.total_interval[:, 1])
    assert res.total[3] == pytest.approx(0.0, abs=1e-12)  # an input the output ignores


@pytest.mark.parametrize("case", ["g_function", "ishigami"])
def test_indices_of_standard_test_functions(case):
    if case == "g_function":
        a = np.array([0.0, 1.0, 4.5, 9.0, 99.0])
        fn, bounds, (first, total) = (lambda x: _g_function(x, a)), np.tile([0.0, 1.0], (5, 1)), _g_indices(a)
    else:
        fn, bounds, (first, total) = _ishigami, np.tile([-np.pi, np.pi], (3, 1)), _ishigami_indices()
    res = sensitivity.sobol_indices(fn, bounds, 4096, KEY, n_resamples=200)
    np.testing.assert_allclose(res.first, first, atol=0.03)
    np.testing.assert_allclose(res.total, total, atol=0.03)
    # the 95 % intervals cover the analytic indices (a small slack for the bootstrap's own noise)
    slack = 0.01
    assert np.all((res.first_interval[:, 0] - slack <= first) & (first <= res.first_interval[:, 1] + slack))
    assert np.all((res.total_interval[:, 0] - slack <= total) & (total <= res.total_interval[:, 1] + slack))
    # interactions: S_T >= S within the estimate's error, and they differ where the truth does
    assert np.all(res.total >= res.first - 0.03)


def test_indices_are_scipys_on_the_same_evaluations():
    from scipy import stats

    bounds = np.tile([-np.pi, np.pi], (3, 1))
    n, d = 256, 3
    pts = sensitivity.design(bounds, n, KEY)
    v = _ishigami(pts)
    res = sensitivity.indices(v, d, n, KEY, n_resamples=50)
    ref = stats.sobol_indices(
        func={"f_A": v[:n][None], "f_B": v[n : 2 * n][None], "f_AB": v[2 * n :].reshape(d, 1, n)}, n=n
    )
    np.testing.assert_allclose(res.first, np.ravel(ref.first_order), rtol=1e-12)
    np.testing.assert_allclose(res.total, np.ravel(ref.total_order), rtol=1e-12)
    again = sensitivity.indices(v, d, n, KEY, n_resamples=50)  # same key, same intervals
    np.testing.assert_array_equal(res.first_interval, again.first_interval)


def test_a_jax_function_runs_once_on_all_points():
    calls = []

    def fn(x):
        calls.append(x.shape)
        return jax.numpy.sum(jax.numpy.asarray(x) ** 2, axis=-1)

    res = sensitivity.sobol_indices(fn, np.tile([0.0, 1.0], (2, 1)), 64, KEY, n_resamples=20)
    assert calls == [(64 * 4, 2)]
    np.testing.assert_allclose(res.first, [0.5, 0.5], atol=0.1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(bounds=[[0.0, 1.0], [1.0, 1.0]]), "bounds: expected low < high"),
        (dict(bounds=[0.0, 1.0]), "bounds"),
        (dict(bounds=[[0.0, np.nan]]), "bounds"),
        (dict(n=100), "n: expected a power of 2"),
        (dict(n=0), "n"),
        (dict(key=3), "key: expected a JAX PRNG key"),
        (dict(fn=lambda x: x), "fn: expected values of shape"),
        (dict(fn=lambda x: np.zeros(len(x))), "values: the output does not vary"),
        (dict(fn=lambda x: np.full(len(x), np.nan)), "values: expected finite"),
        (dict(fn="not a function"), "fn: expected a function"),
        (dict(confidence_level=1.5), "confidence_level"),
    ],
)
def test_bad_inputs_are_refused_naming_the_argument(kwargs, match):
    args = dict(fn=lambda x: x[:, 0], bounds=[[0.0, 1.0], [0.0, 1.0]], n=16, key=KEY)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        sensitivity.sobol_indices(args.pop("fn"), args.pop("bounds"), args.pop("n"), args.pop("key"), **args)
