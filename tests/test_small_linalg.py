"""The unrolled positive-definite solve against scipy's float64 Cholesky solve, under jit / vmap /
grad, and its input checks."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxtele.kernels.small_linalg import MAX_UNROLLED, cho_solve_unrolled

jax.config.update("jax_enable_x64", True)


def _spd(rng, m):
    a = rng.normal(size=(m, m))
    return a @ a.T + 0.1 * np.eye(m)


@pytest.mark.parametrize("m", [1, 2, 3, 6, MAX_UNROLLED])
@pytest.mark.parametrize("cols", [None, 3])
def test_equals_scipys_cholesky_solve(m, cols):
    rng = np.random.default_rng(m)
    S = _spd(rng, m)
    rhs = rng.normal(size=(m,) if cols is None else (m, cols))
    want = scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, lower=True), rhs)
    got = cho_solve_unrolled(jnp.asarray(S), jnp.asarray(rhs))
    chex.assert_shape(got, rhs.shape)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-10, atol=1e-12)


def test_reads_only_the_lower_triangle():
    rng = np.random.default_rng(0)
    S, rhs = _spd(rng, 6), rng.normal(size=6)
    upper_garbage = np.tril(S) + np.triu(rng.normal(size=(6, 6)), 1)
    np.testing.assert_allclose(
        np.asarray(cho_solve_unrolled(jnp.asarray(upper_garbage), jnp.asarray(rhs))),
        np.linalg.solve(S, rhs),
        rtol=1e-10,
    )


class TestTransforms(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_vmap_and_grad_match_the_dense_solve(self):
        rng = np.random.default_rng(1)
        S = jnp.asarray(np.stack([_spd(rng, 6) for _ in range(5)]))
        rhs = jnp.asarray(rng.normal(size=(5, 6)))
        solve = self.variant(jax.vmap(cho_solve_unrolled))
        np.testing.assert_allclose(
            np.asarray(solve(S, rhs)), np.linalg.solve(np.asarray(S), np.asarray(rhs)[..., None])[..., 0], rtol=1e-10
        )
        # d/dS of sum(S^-1 b) against the dense solve's gradient
        g = self.variant(jax.grad(lambda s, b: cho_solve_unrolled(s, b).sum()))(S[0], rhs[0])
        g_ref = jax.grad(lambda s, b: jnp.linalg.solve(jnp.tril(s) + jnp.tril(s, -1).T, b).sum())(S[0], rhs[0])
        np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize(
    ("S", "rhs", "arg"),
    [(np.eye(9), np.ones(9), "S"), (np.ones((2, 3)), np.ones(2), "S"), (np.eye(3), np.ones(4), "rhs")],
)
def test_refuses_bad_shapes(S, rhs, arg):
    with pytest.raises(ValueError, match=arg):
        cho_solve_unrolled(jnp.asarray(S), jnp.asarray(rhs))
