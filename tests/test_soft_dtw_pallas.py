"""The fused Pallas soft-DTW kernel (jaxtele.kernels.soft_dtw_pallas) in interpret mode on CPU.

Reference: the float64 double-loop DP for the value and Cuturi and Blondel's backward recursion
(their Algorithm 2) for the gradient, in plain NumPy here. Tiny sizes whose padding exercises
every path of the kernel: rows not a multiple of the rows per step, columns not a multiple of
the strip, several forward and backward strips, the sequences swapped (N > M).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.kernels import soft_dtw_pallas as P

GAMMA = 0.7
# 2 rows per step over 5 rows (one padding row); strips of 4 forward, 2 backward over 7 columns
SETTINGS = P.Settings(pairs=8, strip=4, strip_bwd=2, rows_per_step=2, interpret=True)


def softmin(vals, gamma):
    vals = np.asarray(vals)
    mn = vals.min()
    if not np.isfinite(mn):
        return np.inf
    return mn - gamma * np.log(np.sum(np.exp(-(vals - mn) / gamma)))


def ref_value_grad(x, y, gamma):
    """float64 soft-DTW value and gradients wrt x and y."""
    n, m = len(x), len(y)
    d = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
    r = np.full((n + 2, m + 2), np.inf)
    r[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            r[i, j] = d[i - 1, j - 1] + softmin([r[i - 1, j - 1], r[i - 1, j], r[i, j - 1]], gamma)
    value = r[n, m]
    dd = np.zeros((n + 2, m + 2))
    dd[1:n + 1, 1:m + 1] = d
    r[:, m + 1] = -np.inf
    r[n + 1, :] = -np.inf
    r[n + 1, m + 1] = r[n, m]
    e = np.zeros((n + 2, m + 2))
    e[n + 1, m + 1] = 1.0
    for j in range(m, 0, -1):
        for i in range(n, 0, -1):
            a = np.exp((r[i + 1, j] - r[i, j] - dd[i + 1, j]) / gamma)
            b = np.exp((r[i, j + 1] - r[i, j] - dd[i, j + 1]) / gamma)
            c = np.exp((r[i + 1, j + 1] - r[i, j] - dd[i + 1, j + 1]) / gamma)
            e[i, j] = e[i + 1, j] * a + e[i, j + 1] * b + e[i + 1, j + 1] * c
    e = e[1:n + 1, 1:m + 1]
    gx = 2.0 * (e.sum(1)[:, None] * x - e @ y)
    gy = 2.0 * (e.sum(0)[:, None] * y - e.T @ x)
    return value, gx, gy


def batch(n, m, b, seed):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(b, n, 3)), rng.normal(size=(b, m, 3))


def kernel(a, b):
    return P.soft_dtw(a, b, GAMMA, SETTINGS)


@pytest.fixture(scope="module")
def batched():
    """3 pairs of 5 x 7: value alone and value+grad, vmapped and jitted (two compilations)."""
    x, y = batch(5, 7, 3, seed=1)
    xf, yf = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)
    value = jax.jit(jax.vmap(kernel))(xf, yf)
    vg = jax.jit(jax.vmap(jax.value_and_grad(kernel, argnums=(0, 1))))(xf, yf)
    return x, y, value, vg


def test_value_matches_float64_reference(batched):
    x, y, value, _ = batched
    ref = np.array([ref_value_grad(a, b, GAMMA)[0] for a, b in zip(x, y)])
    assert value.shape == (3,)
    np.testing.assert_allclose(np.asarray(value), ref, rtol=2e-6, atol=1e-5)


def test_value_and_grad_match_float64_reference(batched):
    x, y, value, (v, (gx, gy)) = batched
    assert gx.shape == x.shape and gy.shape == y.shape
    np.testing.assert_array_equal(np.asarray(v), np.asarray(value))   # the same forward kernel
    for k in range(3):
        _, rgx, rgy = ref_value_grad(x[k], y[k], GAMMA)
        np.testing.assert_allclose(np.asarray(gx[k]), rgx, rtol=1e-4, atol=1e-5 * np.abs(rgx).max())
        np.testing.assert_allclose(np.asarray(gy[k]), rgy, rtol=1e-4, atol=1e-5 * np.abs(rgy).max())


def test_single_pair_unbatched_swapped():
    """Without vmap (a batch of one inside), N > M (the kernel swaps the sequences); the grad
    wrt the longer x agrees with the reference."""
    x, y = batch(7, 5, 1, seed=2)
    gx = jax.grad(kernel)(jnp.asarray(x[0], jnp.float32), jnp.asarray(y[0], jnp.float32))
    _, rgx, _ = ref_value_grad(x[0], y[0], GAMMA)
    np.testing.assert_allclose(np.asarray(gx), rgx, rtol=1e-4, atol=1e-5 * np.abs(rgx).max())


def test_rejects_bad_arguments():
    x = jnp.zeros((4, 3))
    with pytest.raises(ValueError, match="gamma"):
        P.soft_dtw(x, x, 0.0)
    with pytest.raises(ValueError, match="x, y"):
        P.soft_dtw(x, jnp.zeros((4, 2)), 0.1)
    with pytest.raises(ValueError, match="strip"):
        P.soft_dtw(x, x, 0.1, P.Settings(strip=4, strip_bwd=8, interpret=True))


def test_value_and_grad_over_several_launches():
    """A batch above the settings' chunk runs as several launches (on the GPU: above ~131,000
    pairs of 128 x 128). The custom-vmap rule of the forward must return R with the unbatched
    call's pytree structure (a per-launch tuple of R raised 'structure of output returned by custom
    vmap rule' at 100,000 pairs); value and gradient agree with the reference on every launch."""
    chunked = P.Settings(pairs=4, strip=4, strip_bwd=2, rows_per_step=2, interpret=True, chunk=4)
    x, y = batch(5, 7, 9, seed=3)      # 9 pairs: 3 launches of 4 (the last padded)
    f = jax.vmap(jax.value_and_grad(lambda a, b: P.soft_dtw(a, b, GAMMA, chunked), argnums=(0, 1)))
    v, (gx, gy) = jax.jit(f)(jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32))
    for k in range(9):
        rv, rgx, rgy = ref_value_grad(x[k], y[k], GAMMA)
        np.testing.assert_allclose(float(v[k]), rv, rtol=2e-6, atol=1e-5)
        np.testing.assert_allclose(np.asarray(gx[k]), rgx, rtol=1e-4, atol=1e-5 * np.abs(rgx).max())
        np.testing.assert_allclose(np.asarray(gy[k]), rgy, rtol=1e-4, atol=1e-5 * np.abs(rgy).max())

