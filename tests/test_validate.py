"""The boundary validation's caches (jaxtele.core._validate.once, Shapes) and the output-checked
gaussian.logpdf: a cached pass never hides a bad new array, the cache keeps nothing alive, and
repeated calls with new values do not compile again."""

import gc
import weakref

import jax.numpy as jnp
import numpy as np
import pytest
from compiles import assert_compiles_once, count_compiles
from scipy import stats

from jaxtele.core import _validate, gaussian, lqr


def _good_and_bad_cov():
    good = jnp.asarray([[2.0, 0.3], [0.3, 1.0]], jnp.float32)
    bad = jnp.asarray([[1.0, 2.0], [2.0, 1.0]], jnp.float32)  # symmetric, eigenvalues 3 and -1
    return good, bad


def test_once_refuses_a_new_bad_array_after_a_good_one_of_the_same_shape():
    good, bad = _good_and_bad_cov()
    _validate.spd_once("cov", good)
    _validate.spd_once("cov", good)  # cached: passes again
    with pytest.raises(ValueError, match="cov: expected positive-definite matrices, smallest eigenvalue -1"):
        _validate.spd_once("cov", bad)
    with pytest.raises(ValueError, match="cov: expected positive-definite"):
        _validate.spd_once("cov", bad)  # a failure is never cached
    nan = jnp.full((2, 2), jnp.nan, jnp.float32)
    with pytest.raises(ValueError, match="A: contains non-finite"):
        _validate.finite_once("A", nan)


def test_once_rechecks_numpy_arrays_every_call():
    c = np.array([[2.0, 0.3], [0.3, 1.0]])
    _validate.spd_once("cov", c)
    c[0, 0] = -5.0  # NumPy arrays are mutable: no caching
    with pytest.raises(ValueError, match="cov: expected positive-definite"):
        _validate.spd_once("cov", c)


def test_once_keeps_no_array_alive_and_never_matches_a_dead_one():
    good, bad = _good_and_bad_cov()
    ref = weakref.ref(good)
    old_id = id(good)
    _validate.spd_once("cov", good)
    del good
    gc.collect()
    assert ref() is None  # the cache held only a weak reference
    # New arrays until one takes the dead array's id (CPython reuses freed memory): it must be
    # checked, not taken for the array that passed.
    candidate = None
    for _ in range(200):
        new = bad + 0.0
        if id(new) == old_id:
            candidate = new
            break
    candidate = bad + 0.0 if candidate is None else candidate
    with pytest.raises(ValueError, match="cov: expected positive-definite"):
        _validate.spd_once("cov", candidate)


def test_once_caches_models_with_python_scalar_leaves_by_value():
    calls = []

    def check(tree):
        calls.append(tree)

    a = jnp.ones(3)
    _validate.once(check, (a, 30))
    _validate.once(check, (a, 30))
    _validate.once(check, (a, 31))  # another scalar: another entry
    assert len(calls) == 2


def test_shapes_memo_still_refuses_and_names_the_argument():
    shapes = _validate.Shapes(("x", "cov"), (("D",), ("D", "D")))
    assert shapes((3,), (3, 3)) == {"D": 3}
    assert shapes((3,), (3, 3)) == {"D": 3}
    with pytest.raises(ValueError, match=r"cov: axis 0 \(D\) has size 2, expected 3"):
        shapes((3,), (2, 2))
    with pytest.raises(ValueError, match=r"x: expected a non-empty array"):
        shapes((0,), (0, 0))


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_all_finite_agrees_with_numpy_including_overflow():
    rng = np.random.default_rng(0)
    for dtype in (np.float32, np.float64):
        big = np.finfo(dtype).max / 4
        for a in (
            rng.normal(size=7),
            np.array([big, big, -big]),
            np.array(3.0),
            np.array([np.nan, 1.0]),
            np.array([np.inf, -np.inf]),
            np.array([1.0, -np.inf]),
            np.array([[1.0, 2.0], [np.nan, 0.0]]),
        ):
            a = a.astype(dtype)
            assert _validate.all_finite(a) == bool(np.isfinite(a).all()), a
    assert _validate.all_finite(np.arange(4)) and _validate.all_finite(np.array([True]))
    assert not _validate.all_finite(np.array([1 + 1j, complex(0, np.nan)]))


def test_logpdf_refuses_bad_jax_values_after_good_calls():
    good, bad = _good_and_bad_cov()
    x, mean = jnp.asarray([0.1, -0.2], jnp.float32), jnp.zeros(2, jnp.float32)
    ref = stats.multivariate_normal(np.zeros(2), np.asarray(good, np.float64)).logpdf(np.asarray(x, np.float64))
    np.testing.assert_allclose(gaussian.logpdf(x, mean, good), ref, rtol=1e-5)
    cases = [
        ((x.at[0].set(jnp.nan), mean, good), "x: contains non-finite"),
        ((x.at[1].set(jnp.inf), mean, good), "x: contains non-finite"),
        ((x, mean.at[0].set(-jnp.inf), good), "mean: contains non-finite"),
        ((x, mean, bad), "cov: expected positive-definite"),
        ((x, mean, jnp.asarray([[1.0, 0.0], [0.0, 0.0]], jnp.float32)), "cov: expected positive-definite"),
        ((x, mean, good.at[0, 1].set(0.9)), "cov: expected symmetric"),  # the Cholesky factor reads one triangle
        ((x, mean, good.at[0, 0].set(jnp.nan)), "cov: contains non-finite"),
    ]
    for args, match in cases:
        with pytest.raises(ValueError, match=match):
            gaussian.logpdf(*args)
    np.testing.assert_allclose(gaussian.logpdf(x, mean, good), ref, rtol=1e-5)  # and good ones still pass


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_logpdf_returns_an_overflow_of_valid_arguments_as_it_is():
    # z'z = 1e40 overflows float32: -inf from valid arguments, not a refusal
    out = gaussian.logpdf(
        jnp.asarray([1e20, 0.0], jnp.float32), jnp.zeros(2, jnp.float32), jnp.eye(2, dtype=jnp.float32)
    )
    assert out == -np.inf


def test_new_jax_values_of_the_same_shapes_compile_nothing():
    rng = np.random.default_rng(1)
    spd = lambda: jnp.asarray(np.diag(rng.uniform(0.5, 2.0, 2)), jnp.float32)
    vec = lambda: jnp.asarray(rng.normal(size=2), jnp.float32)
    assert_compiles_once(gaussian.logpdf, *[(vec(), vec(), spd()) for _ in range(4)])
    n, m, horizon = 3, 1, 8
    A = jnp.asarray(np.eye(n) + 0.1 * rng.normal(size=(n, n)), jnp.float32)
    B = jnp.asarray(rng.normal(size=(n, m)), jnp.float32)
    R = jnp.eye(m, dtype=jnp.float32)
    Qs = [jnp.asarray(np.diag(rng.uniform(0.5, 2.0, n)), jnp.float32) for _ in range(4)]
    assert_compiles_once(lqr.riccati, *[(A, B, Q, R, Q, horizon) for Q in Qs])
    assert_compiles_once(lqr.dare, *[(A, B, Q, R) for Q in Qs])
    # a refused call after cached passes compiles nothing either
    negative = -Qs[0]
    with count_compiles() as c:
        with pytest.raises(ValueError, match="^Q: expected positive semi-definite"):
            lqr.riccati(A, B, negative, R, Qs[0], horizon)
    assert c["n"] == 0


def test_lqr_refuses_a_bad_new_weight_after_a_cached_good_system():
    A = jnp.asarray(np.diag([1.2, 0.5]), jnp.float32)
    B_good = jnp.asarray([[1.0], [1.0]], jnp.float32)
    B_bad = jnp.asarray([[0.0], [1.0]], jnp.float32)  # the unstable mode 1.2 not reachable
    Q, R = jnp.eye(2, dtype=jnp.float32), jnp.eye(1, dtype=jnp.float32)
    lqr.dare(A, B_good, Q, R)
    lqr.dare(A, B_good, Q, R)
    with pytest.raises(ValueError, match=r"^\(A, B\): expected a stabilisable pair"):
        lqr.dare(A, B_bad, Q, R)  # same A object, new B: checked
    with pytest.raises(ValueError, match="^R: expected positive-definite"):
        lqr.dare(A, B_good, Q, R.at[0, 0].set(0.0))
    with pytest.raises(ValueError, match="^A: contains non-finite"):
        lqr.riccati(A.at[0, 0].set(jnp.nan), B_good, Q, R, Q, 5)
