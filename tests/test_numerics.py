"""jaxtele.numerics: values against NumPy, finite gradients where the plain functions give NaN."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.numerics import floored_log, safe_log, safe_norm


def test_safe_log_values_and_zero_gradient_at_zero():
    p = np.array([0.0, 1e-30, 0.25, 1.0], np.float32)
    out = np.asarray(safe_log(p))
    assert out[0] == -np.inf
    np.testing.assert_allclose(out[1:], np.log(p[1:].astype(np.float64)), rtol=1e-6)
    g = np.asarray(jax.grad(lambda q: jnp.sum(jnp.where(q > 0, safe_log(q), 0.0)))(jnp.asarray(p)))
    assert g[0] == 0.0 and np.all(np.isfinite(g))
    np.testing.assert_allclose(g[2:], 1.0 / p[2:], rtol=1e-6)


def test_floored_log_is_finite_and_exact_above_the_floor():
    p = np.array([0.0, -1.0, 0.5], np.float32)
    out = np.asarray(floored_log(p))
    tiny = np.finfo(np.float32).tiny
    np.testing.assert_allclose(out, np.log([tiny, tiny, 0.5]), rtol=1e-6)
    assert floored_log(jnp.array([0, 1])).dtype == jnp.result_type(float)


@pytest.mark.parametrize("axis", [-1, 0, None])
def test_safe_norm_matches_numpy_and_has_zero_gradient_at_zero(axis):
    x = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(safe_norm(x, axis=axis), np.linalg.norm(x.astype(np.float64), axis=axis),
                               rtol=1e-6)
    g = np.asarray(jax.grad(lambda v: jnp.sum(safe_norm(v, axis=-1)))(jnp.asarray(x)))
    np.testing.assert_allclose(g, [[0.6, 0.8, 0.0], [0.0, 0.0, 0.0]], rtol=1e-6)
    assert safe_norm(x, axis=-1, keepdims=True).shape == (2, 1)
