"""The fused Pallas soft-DTW kernel (jaxtele.kernels.soft_dtw_pallas) in interpret mode on CPU.

Reference: ``reference.soft_dtw_value_grad``, the float64 double-loop DP for the value and Cuturi and
Blondel's backward recursion (their Algorithm 2) for the gradient. The lax.scan wavefront
(``jaxtele.kernels.soft_dtw``, the path ``jaxtele.core.dtw`` takes on a CPU) is checked against the same
reference on the bench's kind of data; ``jaxtele.core.dtw``'s choice of path is checked per backend. Tiny sizes whose padding exercises
every path of the kernel: rows not a multiple of the rows per step, columns not a multiple of
the strip, several forward and backward strips, the sequences swapped (N > M).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference

from jaxtele.core import dtw as D
from jaxtele.kernels import soft_dtw as K
from jaxtele.kernels import soft_dtw_pallas as P

GAMMA = 0.7
# 2 rows per step over 5 rows (one padding row); strips of 4 forward, 2 backward over 7 columns
SETTINGS = P.Settings(pairs=8, strip=4, strip_bwd=2, rows_per_step=2, interpret=True)
# the wavefront layout: 4 threads per pair, 2 pairs per program
WAVE = P.Settings(pairs=2, threads=4, interpret=True)


def ref_value_grad(x, y, gamma):
    """float64 soft-DTW value and gradients wrt x and y of one pair."""
    return reference.soft_dtw_value_grad(x, y, gamma)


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
    np.testing.assert_array_equal(np.asarray(v), np.asarray(value))  # the same forward kernel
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
    x, y = batch(5, 7, 9, seed=3)  # 9 pairs: 3 launches of 4 (the last padded)
    f = jax.vmap(jax.value_and_grad(lambda a, b: P.soft_dtw(a, b, GAMMA, chunked), argnums=(0, 1)))
    v, (gx, gy) = jax.jit(f)(jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32))
    for k in range(9):
        rv, rgx, rgy = ref_value_grad(x[k], y[k], GAMMA)
        np.testing.assert_allclose(float(v[k]), rv, rtol=2e-6, atol=1e-5)
        np.testing.assert_allclose(np.asarray(gx[k]), rgx, rtol=1e-4, atol=1e-5 * np.abs(rgx).max())
        np.testing.assert_allclose(np.asarray(gy[k]), rgy, rtol=1e-4, atol=1e-5 * np.abs(rgy).max())


def test_wavefront_value_and_grad_match_float64_reference():
    """The wavefront layout on 5 pairs of 9 x 6 (swapped to 6 rows, 9 columns: 4 threads of 3
    columns, 3 of them padding, so the value sits in thread 2 of 4; 5 pairs over programs of 2,
    one padding pair; launches of at most 4 pairs, two of them): value alone and value+grad
    against the float64 reference."""
    chunked = P.Settings(pairs=2, threads=4, interpret=True, chunk=4)
    x, y = batch(9, 6, 5, seed=8)
    one = lambda a, b: P.soft_dtw(a, b, GAMMA, chunked)
    xf, yf = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)
    value = jax.jit(jax.vmap(one))(xf, yf)
    v, (gx, gy) = jax.jit(jax.vmap(jax.value_and_grad(one, argnums=(0, 1))))(xf, yf)
    assert value.shape == (5,) and gx.shape == x.shape and gy.shape == y.shape
    rv, rgx, rgy = reference.soft_dtw_value_grad(x, y, GAMMA)
    np.testing.assert_allclose(np.asarray(value), rv, rtol=2e-6, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(v), np.asarray(value))  # the same forward kernel
    for k in range(5):
        np.testing.assert_allclose(np.asarray(gx[k]), rgx[k], rtol=1e-4, atol=1e-5 * np.abs(rgx[k]).max())
        np.testing.assert_allclose(np.asarray(gy[k]), rgy[k], rtol=1e-4, atol=1e-5 * np.abs(rgy[k]).max())


def test_wavefront_adds_threads_for_long_sequences():
    """2 threads asked for, strips of at most 8 columns: 37 columns take 8 threads of 5 (three
    padding columns); value and gradient as the float64 reference."""
    long = P.Settings(pairs=4, strip=8, threads=2, interpret=True)
    x, y = random_walks(2, 6, 37, seed=10)
    vg = jax.vmap(jax.value_and_grad(lambda a, b: P.soft_dtw(a, b, 0.1, long), argnums=(0, 1)))
    v, (gx, gy) = jax.jit(vg)(jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32))
    rv, rgx, rgy = reference.soft_dtw_value_grad(x, y, 0.1)
    np.testing.assert_allclose(np.asarray(v), rv, rtol=1e-5, atol=1e-5)
    for k in range(2):
        for got, want in ((gx[k], rgx[k]), (gy[k], rgy[k])):
            np.testing.assert_allclose(np.asarray(got), want, rtol=1e-3, atol=2e-5 * np.abs(want).max())


def test_settings_reject_threads_not_a_power_of_two():
    with pytest.raises(ValueError, match="threads"):
        P.Settings(threads=3)


def random_walks(b, n, m, seed):
    """The bench's data (experiments/bench_gpu.py): 3-D random walks of steps N(0, 0.1^2)."""
    rng = np.random.default_rng(seed)
    return (np.cumsum(rng.normal(size=(b, n, 3)) * 0.1, axis=1), np.cumsum(rng.normal(size=(b, m, 3)) * 0.1, axis=1))


@pytest.mark.parametrize("path", ["pallas", "wavefront", "scan"])
def test_float32_paths_match_float64_on_random_walks(path):
    """gamma 0.1 on random walks (the bench's setting, small): the float32 paths within float32
    rounding of the float64 value and gradient, and nested vmap (2 x 3 pairs) equal to one vmap."""
    gamma = 0.1
    x, y = random_walks(6, 9, 11, seed=5)
    if path in ("pallas", "wavefront"):
        one = lambda a, b: P.soft_dtw(a, b, gamma, SETTINGS if path == "pallas" else WAVE)
    else:
        one = lambda a, b: K.soft_dtw(a, b, gamma)
    vg = jax.value_and_grad(one, argnums=(0, 1))
    xf, yf = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)
    v, (gx, gy) = jax.jit(jax.vmap(vg))(xf, yf)
    rv, rgx, rgy = reference.soft_dtw_value_grad(x, y, gamma)
    np.testing.assert_allclose(np.asarray(v), rv, rtol=1e-5, atol=1e-5)
    for k in range(6):
        for got, want in ((gx[k], rgx[k]), (gy[k], rgy[k])):
            np.testing.assert_allclose(np.asarray(got), want, rtol=1e-3, atol=2e-5 * np.abs(want).max())
    v2, (gx2, _) = jax.jit(jax.vmap(jax.vmap(vg)))(xf.reshape(2, 3, 9, 3), yf.reshape(2, 3, 11, 3))
    np.testing.assert_allclose(np.asarray(v2).ravel(), np.asarray(v), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(gx2).reshape(gx.shape), np.asarray(gx), rtol=1e-5, atol=1e-6)


def test_reference_batched_equals_per_pair():
    x, y = random_walks(3, 4, 6, seed=6)
    v, gx, gy = reference.soft_dtw_value_grad(x, y, 0.3)
    for k in range(3):
        table = reference.dtw_table(x[k], y[k], 0.3)
        np.testing.assert_allclose(v[k], table[-1, -1], rtol=1e-12)
        # the gradient by central differences of the float64 value
        eps, num = 1e-6, np.zeros_like(x[k])
        for i in range(4):
            for d in range(3):
                xp, xm = x[k].copy(), x[k].copy()
                xp[i, d] += eps
                xm[i, d] -= eps
                num[i, d] = (
                    reference.dtw_table(xp, y[k], 0.3)[-1, -1] - reference.dtw_table(xm, y[k], 0.3)[-1, -1]
                ) / (2 * eps)
        np.testing.assert_allclose(gx[k], num, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize(
    "backend, dtype, band, traced, want",
    [
        ("cpu", jnp.float32, None, False, "scan"),  # CPU: unchanged, the scan wavefront
        ("gpu", jnp.float32, None, False, "pallas"),  # GPU: the fused kernel (faster at every size)
        ("gpu", jnp.float64, None, False, "scan"),  # the kernel computes in float32 only
        ("gpu", jnp.float32, 3, False, "scan"),  # no Sakoe-Chiba band in the kernel
        ("gpu", jnp.float32, None, True, "scan"),  # gamma traced (e.g. differentiated): static there
        ("tpu", jnp.float32, None, False, "scan"),
    ],
)
def test_soft_dtw_path_choice(backend, dtype, band, traced, want):
    x = jnp.zeros((5, 3), dtype)
    if not traced:
        assert D.soft_dtw_path(x, x, 0.1, band, backend=backend) == want
        return
    got = []
    jax.jit(lambda g: got.append(D.soft_dtw_path(x, x, g, band, backend=backend)) or g)(0.1)
    assert got == [want]


def test_soft_dtw_path_takes_the_scan_kernel_beyond_the_fused_kernels_length():
    longest = int(P.max_points())
    short, long = jnp.zeros((longest, 3), jnp.float32), jnp.zeros((longest + 1, 3), jnp.float32)
    assert D.soft_dtw_path(short, short, 0.1, backend="gpu") == "pallas"
    assert D.soft_dtw_path(short[:5], long, 0.1, backend="gpu") == "scan"
    with pytest.raises(ValueError, match="x, y"):
        P.soft_dtw(short[:5], long, 0.1)


def test_soft_dtw_down_the_gpu_path_runs_the_fused_kernel(monkeypatch):
    """What ``jaxtele.core.dtw.soft_dtw`` runs where it chooses "pallas" (a GPU), here through the
    Pallas interpreter with the default settings: value and gradient equal to float64."""
    monkeypatch.setattr(D, "soft_dtw_path", lambda *a, **k: "pallas")
    x, y = random_walks(1, 6, 8, seed=9)
    xf, yf = jnp.asarray(x[0], jnp.float32), jnp.asarray(y[0], jnp.float32)
    v, gx = jax.value_and_grad(lambda a: D.soft_dtw(a, yf, 0.1))(xf)
    rv, rgx, _ = reference.soft_dtw_value_grad(x, y, 0.1)
    np.testing.assert_allclose(float(v), rv[0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(gx), rgx[0], rtol=1e-3, atol=2e-5 * np.abs(rgx[0]).max())
    np.testing.assert_array_equal(np.asarray(v), np.asarray(jax.jit(lambda a, b: P.soft_dtw(a, b, 0.1))(xf, yf)))


def test_soft_dtw_on_cpu_is_the_scan_kernel():
    x, y = random_walks(1, 6, 8, seed=7)
    xf, yf = jnp.asarray(x[0], jnp.float32), jnp.asarray(y[0], jnp.float32)
    assert jax.default_backend() == "cpu"
    np.testing.assert_array_equal(np.asarray(D.soft_dtw(xf, yf, 0.1)), np.asarray(jax.jit(K.soft_dtw)(xf, yf, 0.1)))
