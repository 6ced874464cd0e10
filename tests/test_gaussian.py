"""Gaussian algebra against float64 NumPy / SciPy references, numerical integration and Monte Carlo."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.integrate import trapezoid

from jaxtele.core import gaussian

D = 3


def _spd(rng, d=D, scale=1.0):
    L = rng.normal(size=(d, d))
    return scale * (L @ L.T / d + 0.2 * np.eye(d))


def _mixture(seed=0, K=3, d=D):
    rng = np.random.default_rng(seed)
    w = rng.dirichlet(np.ones(K))
    means = rng.normal(size=(K, d)) * 2.0
    covs = np.stack([_spd(rng, d) for _ in range(K)])
    return w, means, covs


# ----------------------------------------------------------------------------- regularize, logpdf


def test_regularize_symmetrises_and_adds_diagonal():
    c = np.array([[2.0, 1.0], [0.0, 3.0]])
    np.testing.assert_allclose(gaussian.regularize(c, 0.5), [[2.5, 0.5], [0.5, 3.5]])


# Module-level jitted entry points: one compile per shape/dtype instead of eager op-by-op dispatch.
_logpdf = jax.jit(gaussian.logpdf)
_product = jax.jit(gaussian.product)
_transform = jax.jit(gaussian.transform)
_condition = jax.jit(gaussian.condition, static_argnums=(3, 4))
_log_resp = jax.jit(gaussian.log_responsibilities, static_argnums=4)
_wmc = jax.jit(gaussian.weighted_mean_cov)


def test_logpdf_matches_scipy():
    rng = np.random.default_rng(0)
    for _ in range(3):
        mean, cov = rng.normal(size=D), _spd(rng)
        x = rng.normal(size=D) * 2
        np.testing.assert_allclose(_logpdf(x, mean, cov), stats.multivariate_normal(mean, cov).logpdf(x), rtol=1e-12)


def test_logpdf_vmap_and_jit_equal_eager():
    rng = np.random.default_rng(1)
    mean, cov = rng.normal(size=D), _spd(rng)
    xs = rng.normal(size=(5, D))
    batched = jax.vmap(gaussian.logpdf, in_axes=(0, None, None))(xs, mean, cov)
    np.testing.assert_allclose(batched, stats.multivariate_normal(mean, cov).logpdf(xs), rtol=1e-12)
    np.testing.assert_allclose(batched, [gaussian.logpdf(x, mean, cov) for x in xs], rtol=1e-13)


def test_logpdf_grad_wrt_mean():
    rng = np.random.default_rng(2)
    mean, cov, x = rng.normal(size=D), _spd(rng), rng.normal(size=D)
    g = jax.jit(jax.grad(gaussian.logpdf, argnums=1))(x, mean, cov)
    np.testing.assert_allclose(g, np.linalg.solve(cov, x - mean), rtol=1e-10)  # closed form
    eps = 1e-6
    fd = [(_logpdf(x, mean + e, cov) - _logpdf(x, mean - e, cov)) / (2 * eps) for e in np.eye(D) * eps]
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


def test_logpdf_grad_wrt_cov_vs_finite_differences():
    rng = np.random.default_rng(3)
    mean, cov, x = rng.normal(size=D), _spd(rng), rng.normal(size=D)
    g = jax.grad(gaussian.logpdf, argnums=2)(x, mean, cov)
    eps = 1e-6
    E = np.zeros((D, D))
    E[0, 1] = E[1, 0] = eps  # symmetric perturbation keeps cov SPD
    fd = (stats.multivariate_normal(mean, cov + E).logpdf(x) - stats.multivariate_normal(mean, cov - E).logpdf(x)) / (
        2 * eps
    )
    np.testing.assert_allclose(g[0, 1] + g[1, 0], fd, rtol=1e-5, atol=1e-8)


# ----------------------------------------------------------------------------- product


def test_product_precision_form_and_proportionality():
    rng = np.random.default_rng(4)
    P = 3
    means = rng.normal(size=(P, D))
    covs = np.stack([_spd(rng) for _ in range(P)])
    mean, cov = jax.jit(gaussian.product)(means, covs)
    lam = sum(np.linalg.inv(c) for c in covs)
    cov_ref = np.linalg.inv(lam)
    mean_ref = cov_ref @ sum(np.linalg.inv(c) @ m for m, c in zip(means, covs))
    np.testing.assert_allclose(cov, cov_ref, rtol=1e-10)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-10, atol=1e-12)
    # Independently of the formula: log N(x; mean, cov) - sum_p log N(x; m_p, c_p) is constant in x.
    xs = rng.normal(size=(6, D)) * 2
    diff = [
        stats.multivariate_normal(mean_ref, cov_ref).logpdf(x)
        - sum(stats.multivariate_normal(m, c).logpdf(x) for m, c in zip(means, covs))
        for x in xs
    ]
    fused = [
        float(_logpdf(x, mean, cov)) - sum(stats.multivariate_normal(m, c).logpdf(x) for m, c in zip(means, covs))
        for x in xs
    ]
    np.testing.assert_allclose(np.ptp(diff), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.ptp(fused), 0.0, atol=1e-9)


def test_product_1d_by_numerical_integration():
    means = np.array([[0.0], [1.5], [-0.7]])
    variances = np.array([1.0, 0.5, 2.0])
    grid = np.linspace(-10, 10, 200001)
    dens = np.prod([stats.norm(m[0], np.sqrt(v)).pdf(grid) for m, v in zip(means, variances)], axis=0)
    dens /= trapezoid(dens, grid)
    m_num = trapezoid(grid * dens, grid)
    v_num = trapezoid((grid - m_num) ** 2 * dens, grid)
    mean, cov = _product(means, variances[:, None, None])
    np.testing.assert_allclose(mean[0], m_num, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cov[0, 0], v_num, rtol=1e-8)


def test_product_of_one_is_identity():
    rng = np.random.default_rng(5)
    m, c = rng.normal(size=(1, D)), _spd(rng)[None]
    mean, cov = _product(m, c)
    np.testing.assert_allclose(mean, m[0], rtol=1e-10)
    np.testing.assert_allclose(cov, c[0], rtol=1e-10)


# ----------------------------------------------------------------------------- transform


def test_transform_matches_numpy_and_samples():
    rng = np.random.default_rng(6)
    mean, cov = rng.normal(size=D), _spd(rng)
    A, b = rng.normal(size=(2, D)), rng.normal(size=2)  # non-square: projection to 2-D
    m2, c2 = _transform(mean, cov, A, b)
    np.testing.assert_allclose(m2, A @ mean + b, rtol=1e-12)
    np.testing.assert_allclose(c2, A @ cov @ A.T, rtol=1e-12)
    samples = rng.multivariate_normal(mean, cov, size=200000) @ A.T + b
    np.testing.assert_allclose(samples.mean(0), m2, atol=0.03)
    np.testing.assert_allclose(np.cov(samples.T), c2, atol=0.05)


# ----------------------------------------------------------------------------- condition


def _np_condition(mean, cov, x_in, i, o):
    i, o = list(i), list(o)
    gain = cov[np.ix_(o, i)] @ np.linalg.inv(cov[np.ix_(i, i)])
    return mean[o] + gain @ (x_in - mean[i]), cov[np.ix_(o, o)] - gain @ cov[np.ix_(i, o)]


@pytest.mark.parametrize("in_dims,out_dims", [((0,), (1, 2)), ((2, 0), (1,)), ((1,), (2, 0))])
def test_condition_schur_complement(in_dims, out_dims):
    rng = np.random.default_rng(7)
    mean, cov = rng.normal(size=D), _spd(rng)
    x_in = rng.normal(size=len(in_dims))
    m, c = _condition(mean, cov, x_in, in_dims, out_dims)
    m_ref, c_ref = _np_condition(mean, cov, x_in, in_dims, out_dims)
    np.testing.assert_allclose(m, m_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(c, c_ref, rtol=1e-10, atol=1e-12)


def test_condition_jit_grad():
    rng = np.random.default_rng(8)
    mean, cov = rng.normal(size=D), _spd(rng)
    f = jax.jit(lambda x: _condition(mean, cov, x, (0,), (1, 2))[0].sum())
    x = np.array([0.3])
    g = jax.grad(f)(x)
    # The conditional mean is linear in x_in with slope cov_oi cov_ii^-1.
    np.testing.assert_allclose(g[0], (cov[1:, 0] / cov[0, 0]).sum(), rtol=1e-10)


# ----------------------------------------------------------------------------- GMR, responsibilities


def _np_gmr(w, means, covs, x_in, i, o):
    i, o = list(i), list(o)
    log_h = np.log(w) + np.array(
        [stats.multivariate_normal(m[i], c[np.ix_(i, i)]).logpdf(x_in) for m, c in zip(means, covs)]
    )
    h = np.exp(log_h - np.logaddexp.reduce(log_h))
    conds = [_np_condition(m, c, x_in, i, o) for m, c in zip(means, covs)]
    mu = sum(hk * mk for hk, (mk, _) in zip(h, conds))
    second = sum(hk * (ck + np.outer(mk, mk)) for hk, (mk, ck) in zip(h, conds))  # law of total covariance
    return h, mu, second - np.outer(mu, mu)


_gmr = jax.jit(gaussian.gmr, static_argnums=(4, 5))


def test_gmr_matches_numpy_law_of_total_covariance():
    w, means, covs = _mixture(0)
    for x_in in (np.array([0.1]), np.array([1.7]), np.array([-2.5])):
        h_ref, m_ref, c_ref = _np_gmr(w, means, covs, x_in, (0,), (1, 2))
        np.testing.assert_allclose(np.exp(_log_resp(w, means, covs, x_in, (0,))), h_ref, rtol=1e-10, atol=1e-14)
        m, c = _gmr(w, means, covs, x_in, (0,), (1, 2))
        np.testing.assert_allclose(m, m_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(c, c_ref, rtol=1e-10, atol=1e-12)


def test_gmr_2d_exact_conditional_moments_by_integration():
    # With 1-D input and 1-D output GMR's mean and variance are the exact moments of p(y | x).
    w, means, covs = _mixture(1, K=3, d=2)
    x = 0.4
    grid = np.linspace(-30, 30, 300001)
    pts = np.stack([np.full_like(grid, x), grid], axis=1)
    dens = sum(wk * stats.multivariate_normal(m, c).pdf(pts) for wk, m, c in zip(w, means, covs))
    dens /= trapezoid(dens, grid)
    m_num = trapezoid(grid * dens, grid)
    v_num = trapezoid((grid - m_num) ** 2 * dens, grid)
    m, c = _gmr(w, means, covs, np.array([x]), (0,), (1,))
    np.testing.assert_allclose(m[0], m_num, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(c[0, 0], v_num, rtol=1e-7)


def test_gmr_mixture_monte_carlo():
    # Sample the mixture of conditionals sum_i h_i N(mu_i(x), Sigma_i): its moments are GMR's output.
    w, means, covs = _mixture(2)
    x_in = np.array([0.5])
    h, _, _ = _np_gmr(w, means, covs, x_in, (0,), (1, 2))
    rng = np.random.default_rng(0)
    n = 400000
    comp = rng.choice(len(w), size=n, p=h)
    samples = np.empty((n, 2))
    for k in range(len(w)):
        mk, ck = _np_condition(means[k], covs[k], x_in, (0,), (1, 2))
        idx = comp == k
        samples[idx] = rng.multivariate_normal(mk, ck, size=idx.sum())
    m, c = _gmr(w, means, covs, x_in, (0,), (1, 2))
    np.testing.assert_allclose(samples.mean(0), m, atol=0.02)
    np.testing.assert_allclose(np.cov(samples.T), c, atol=0.05)


def test_gmr_vmap_over_inputs():
    w, means, covs = _mixture(0)
    xs = np.array([[0.1], [1.7], [-2.5]])
    mb, cb = jax.vmap(lambda x: _gmr(w, means, covs, x, (0,), (1, 2)))(xs)
    for k, x in enumerate(xs):
        _, m_ref, c_ref = _np_gmr(w, means, covs, x, (0,), (1, 2))
        np.testing.assert_allclose(mb[k], m_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(cb[k], c_ref, rtol=1e-10, atol=1e-12)


def test_log_responsibilities_zero_weight_is_finite():
    w, means, covs = _mixture(0)
    w = np.array([0.0, 0.3, 0.7])
    log_h = _log_resp(w, means, covs, np.array([1.0]), (0,))
    assert np.all(np.isfinite(log_h))
    np.testing.assert_allclose(np.exp(log_h).sum(), 1.0, rtol=1e-12)
    assert np.exp(log_h[0]) < 1e-200


# ----------------------------------------------------------------------------- jit and eager, shapes


def _np_gmr_moments(w, means, covs, x_in, i, o):
    """GMR by the law of total covariance, float64 NumPy (responsibilities by SciPy's densities)."""
    i, o = list(i), list(o)
    h = np.array([wk * stats.multivariate_normal(m[i], c[np.ix_(i, i)]).pdf(x_in) for wk, m, c in zip(w, means, covs)])
    h /= h.sum()
    parts = [_np_condition(m, c, x_in, i, o) for m, c in zip(means, covs)]
    mean = sum(hk * mk for hk, (mk, _) in zip(h, parts))
    cov = sum(hk * (ck + np.outer(mk, mk)) for hk, (mk, ck) in zip(h, parts)) - np.outer(mean, mean)
    return h, mean, cov


class TestJitAndEager(chex.TestCase):
    """Every public function, traced under jit and run eagerly, against its float64 reference; the
    shapes of the docstrings."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_logpdf_product_transform(self):
        rng = np.random.default_rng(21)
        mean, cov, x = rng.normal(size=D), _spd(rng), rng.normal(size=D)
        logpdf = self.variant(gaussian.logpdf)
        got = logpdf(x, mean, cov)
        chex.assert_shape(got, ())
        np.testing.assert_allclose(got, stats.multivariate_normal(mean, cov).logpdf(x), rtol=1e-12)

        means, covs = rng.normal(size=(4, D)), np.stack([_spd(rng) for _ in range(4)])
        m, c = self.variant(gaussian.product)(means, covs)
        chex.assert_shape([m, c], [(D,), (D, D)])
        prec = sum(np.linalg.inv(ck) for ck in covs)
        np.testing.assert_allclose(c, np.linalg.inv(prec), rtol=1e-10)
        np.testing.assert_allclose(
            m, np.linalg.solve(prec, sum(np.linalg.solve(ck, mk) for mk, ck in zip(means, covs))), rtol=1e-10
        )

        A, b = rng.normal(size=(2, D)), rng.normal(size=2)
        m2, c2 = self.variant(gaussian.transform)(mean, cov, A, b)
        chex.assert_shape([m2, c2], [(2,), (2, 2)])
        np.testing.assert_allclose(m2, A @ mean + b, rtol=1e-12)
        np.testing.assert_allclose(c2, A @ cov @ A.T, rtol=1e-12)

    @chex.variants(with_jit=True, without_jit=True)
    def test_condition_responsibilities_gmr(self):
        w, means, covs = _mixture(4)
        x_in, i, o = np.array([0.4]), (0,), (1, 2)
        m, c = self.variant(gaussian.condition, static_argnums=(3, 4))(means[0], covs[0], x_in, i, o)
        chex.assert_shape([m, c], [(2,), (2, 2)])
        m_ref, c_ref = _np_condition(means[0], covs[0], x_in, i, o)
        np.testing.assert_allclose(m, m_ref, rtol=1e-10)
        np.testing.assert_allclose(c, c_ref, rtol=1e-10, atol=1e-12)

        h_ref, gm_ref, gc_ref = _np_gmr_moments(w, means, covs, x_in, i, o)
        log_h = self.variant(gaussian.log_responsibilities, static_argnums=4)(w, means, covs, x_in, i)
        chex.assert_shape(log_h, (3,))
        np.testing.assert_allclose(np.exp(log_h), h_ref, rtol=1e-10)
        gm, gc = self.variant(gaussian.gmr, static_argnums=(4, 5))(w, means, covs, x_in, i, o)
        chex.assert_shape([gm, gc], [(2,), (2, 2)])
        np.testing.assert_allclose(gm, gm_ref, rtol=1e-10)
        np.testing.assert_allclose(gc, gc_ref, rtol=1e-9, atol=1e-12)

    @chex.variants(with_jit=True, without_jit=True)
    def test_weighted_moments_and_regularize(self):
        rng = np.random.default_rng(22)
        x, w = rng.normal(size=(40, D)), rng.uniform(size=40)
        mean, cov = self.variant(gaussian.weighted_mean_cov)(x, w, 1e-3)
        chex.assert_shape([mean, cov], [(D,), (D, D)])
        np.testing.assert_allclose(mean, np.average(x, axis=0, weights=w), rtol=1e-12)
        np.testing.assert_allclose(cov, np.cov(x.T, aweights=w, bias=True) + 1e-3 * np.eye(D), rtol=1e-12)
        c = np.array([[2.0, 1.0], [0.0, 3.0]])
        got = self.variant(gaussian.regularize)(c, 0.5)
        chex.assert_shape(got, (2, 2))
        np.testing.assert_allclose(got, (c + c.T) / 2 + 0.5 * np.eye(2), rtol=1e-15)


# ----------------------------------------------------------------------------- weighted_mean_cov


def test_weighted_mean_cov_matches_numpy():
    rng = np.random.default_rng(9)
    x = rng.normal(size=(50, D))
    w = rng.uniform(size=50) * 3.0  # unnormalised
    mean, cov = jax.jit(gaussian.weighted_mean_cov)(x, w, 1e-3)
    np.testing.assert_allclose(mean, np.average(x, axis=0, weights=w), rtol=1e-12)
    np.testing.assert_allclose(cov, np.cov(x.T, aweights=w, bias=True) + 1e-3 * np.eye(D), rtol=1e-12)


def test_weighted_mean_cov_zero_weight_finite():
    x = np.random.default_rng(10).normal(size=(5, D))
    mean, cov = _wmc(x, np.zeros(5), 1e-4)
    np.testing.assert_allclose(mean, 0.0)
    np.testing.assert_allclose(cov, 1e-4 * np.eye(D))
    g = jax.grad(lambda w: _wmc(x, w, 1e-4)[1].sum())(np.zeros(5))
    assert np.all(np.isfinite(g))


# ----------------------------------------------------------------------------- float32


def test_float32_inputs_give_finite_results():
    w, means, covs = (a.astype(np.float32) for a in _mixture(0))
    x = np.ones(D, np.float32)
    outs = [
        _logpdf(x, means[0], covs[0]),
        *_product(means, covs),
        *_transform(means[0], covs[0], np.eye(D, dtype=np.float32), np.zeros(D, np.float32)),
        *_condition(means[0], covs[0], x[:1], (0,), (1, 2)),
        *_gmr(w, means, covs, np.array([40.0], np.float32), (0,), (1, 2)),  # far input: tiny h's
        _log_resp(w, means, covs, np.array([40.0], np.float32), (0,)),
        *_wmc(means, np.zeros(3, np.float32), np.float32(1e-4)),
    ]
    for o in outs:
        assert o.dtype == jnp.float32
        assert np.all(np.isfinite(o))
    np.testing.assert_allclose(
        outs[0], stats.multivariate_normal(means[0].astype(float), covs[0].astype(float)).logpdf(x), rtol=1e-5
    )


# ----------------------------------------------------------------------------- bad input, compilations


def test_refuses_bad_input_naming_the_argument():
    w, means, covs = _mixture(1)
    x, m, c = np.zeros(D), means[0], covs[0]
    singular = np.diag([1.0, 1.0, 0.0])
    for cov, match in [
        (-c, "cov: expected positive-definite"),
        (singular, "cov: expected positive-definite"),
        (c + np.triu(np.ones((D, D)), 1), "cov: expected symmetric"),
    ]:
        with pytest.raises(ValueError, match=match):
            gaussian.logpdf(x, m, cov)
    with pytest.raises(ValueError, match=r"mean: axis 0 \(D\) has size 2, expected 3"):
        gaussian.logpdf(x, m[:2], c)
    with pytest.raises(ValueError, match=r"cov: axis 0 \(D\) has size 2, expected 3"):
        gaussian.logpdf(x, m, c[:2, :2])
    with pytest.raises(ValueError, match="x: contains non-finite"):
        gaussian.logpdf(np.full(D, np.nan), m, c)
    with pytest.raises(ValueError, match="covs: expected positive-definite"):
        gaussian.product(means, np.stack([covs[0], singular, covs[2]]))
    with pytest.raises(ValueError, match=r"covs: axis 1 \(D\) has size 2, expected 3"):
        gaussian.product(means, covs[:, :2, :2])
    with pytest.raises(ValueError, match=r"in_dims: indices \[3\] out of range; expected ints in 0\.\.2"):
        gaussian.condition(m, c, np.zeros(1), (3,), (0, 1))
    with pytest.raises(ValueError, match=r"out_dims: indices \[-1\] out of range"):
        gaussian.condition(m, c, np.zeros(1), (0,), (-1,))
    with pytest.raises(ValueError, match="in_dims: expected distinct indices"):
        gaussian.gmr(w, means, covs, np.zeros(2), (0, 0), (1,))
    with pytest.raises(ValueError, match=r"x_in: expected shape \(2,\)"):
        gaussian.condition(m, c, np.zeros(1), (0, 1), (2,))
    with pytest.raises(ValueError, match="w: expected non-negative values"):
        gaussian.weighted_mean_cov(means, np.array([1.0, -0.5, 1.0]))
    with pytest.raises(ValueError, match="weights: expected non-negative values"):
        gaussian.gmr(-w, means, covs, np.zeros(1), (0,), (1, 2))
    with pytest.raises(ValueError, match="reg: expected a finite number >= 0"):
        gaussian.regularize(c, -1.0)


def test_public_functions_compile_once_per_shape():
    from compiles import assert_compiles_once

    (w0, m0, c0), (w1, m1, c1) = _mixture(2), _mixture(3)
    assert_compiles_once(gaussian.logpdf, (np.ones(D), m0[0], c0[0]), (np.zeros(D), m1[1], c1[2]))
    assert_compiles_once(gaussian.product, (m0, c0), (m1, c1))
    assert_compiles_once(gaussian.gmr, (w0, m0, c0, np.ones(1), (0,), (1, 2)), (w1, m1, c1, np.zeros(1), (0,), (1, 2)))
    assert_compiles_once(gaussian.weighted_mean_cov, (m0, w0, 1e-3), (m1, w1, 1e-2))
