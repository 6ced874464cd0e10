"""Gaussian HMM: the log-space recursions against NumPy float64 references and brute-force
enumeration of state paths, padding, batching, gradients, Baum-Welch EM, k-means, bad input."""

import itertools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compiles import assert_compiles_once
from reference import gauss_logpdf as np_gauss_logpdf

from jaxtele.core import cluster, hmm
from jaxtele.kernels import hmm as khmm

# ----------------------------------------------------------------------------------------------
# Independent references (NumPy, float64)


def random_problem(rng, k, t, scale=2.0):
    log_init = np.log(rng.dirichlet(np.ones(k)))
    log_trans = np.log(rng.dirichlet(np.ones(k), size=k))
    log_em = rng.normal(size=(t, k)) * scale - 3.0
    return log_init, log_trans, log_em


def brute_force(log_init, log_trans, log_em):
    """Every state path: log p(x, z) for each, as (paths (P, T), log_joint (P,))."""
    t, k = log_em.shape
    paths = np.array(list(itertools.product(range(k), repeat=t)))
    lj = log_init[paths[:, 0]] + log_em[0, paths[:, 0]]
    for s in range(1, t):
        lj = lj + log_trans[paths[:, s - 1], paths[:, s]] + log_em[s, paths[:, s]]
    return paths, lj


def np_forward_backward(log_init, log_trans, log_em):
    """Scaled (Rabiner) forward-backward. Returns filtered alpha, gamma, xi_sum, loglik."""
    t, k = log_em.shape
    shift = log_em.max(axis=1, keepdims=True)
    b = np.exp(log_em - shift)
    a_mat = np.exp(log_trans)
    alpha = np.zeros((t, k))
    c = np.zeros(t)
    a = np.exp(log_init) * b[0]
    c[0] = a.sum()
    alpha[0] = a / c[0]
    for s in range(1, t):
        a = (alpha[s - 1] @ a_mat) * b[s]
        c[s] = a.sum()
        alpha[s] = a / c[s]
    beta = np.ones((t, k))
    for s in range(t - 2, -1, -1):
        beta[s] = a_mat @ (b[s + 1] * beta[s + 1]) / c[s + 1]
    gamma = alpha * beta
    xi = sum(np.outer(alpha[s], b[s + 1] * beta[s + 1] / c[s + 1]) * a_mat for s in range(t - 1))
    return alpha, gamma, xi, np.log(c).sum() + shift.sum()


def np_log_beta(log_trans, log_em):
    """Unscaled log backward variable, log p(x_{t+1:} | z_t), in log space."""
    t, k = log_em.shape
    lb = np.zeros((t, k))
    for s in range(t - 2, -1, -1):
        m = log_trans + (log_em[s + 1] + lb[s + 1])[None, :]
        mx = m.max(axis=1, keepdims=True)
        lb[s] = (mx + np.log(np.exp(m - mx).sum(axis=1, keepdims=True)))[:, 0]
    return lb


# ----------------------------------------------------------------------------------------------
# Kernels

_fwd = jax.jit(khmm.forward)
_bwd = jax.jit(khmm.backward)
_post = jax.jit(khmm.posteriors)
_vit = jax.jit(khmm.viterbi)


@pytest.mark.parametrize("k", [2, 3])
def test_kernels_against_brute_force(k):
    rng = np.random.default_rng(k)
    li, lt, le = random_problem(rng, k, 4)
    paths, lj = brute_force(li, lt, le)
    log_z = np.logaddexp.reduce(lj)
    w = np.exp(lj - log_z)

    log_alpha, ll = _fwd(li, lt, le, 4)
    np.testing.assert_allclose(ll, log_z, rtol=1e-12)
    # Filtered posterior at t from the paths of the prefix x_0..x_t.
    for t in range(4):
        _, ljt = brute_force(li, lt, le[: t + 1])
        pref = np.array(list(itertools.product(range(k), repeat=t + 1)))
        filt = np.array([np.exp(ljt[pref[:, -1] == s] - np.logaddexp.reduce(ljt)).sum() for s in range(k)])
        np.testing.assert_allclose(np.exp(log_alpha[t]), filt, rtol=1e-10, atol=1e-14)

    gamma, xi_sum, ll2 = _post(li, lt, le, 4)
    gamma_bf = np.stack([[w[paths[:, t] == s].sum() for s in range(k)] for t in range(4)])
    xi_bf = np.zeros((k, k))
    for t in range(3):
        np.add.at(xi_bf, (paths[:, t], paths[:, t + 1]), w)
    np.testing.assert_allclose(gamma, gamma_bf, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(xi_sum, xi_bf, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(ll2, log_z, rtol=1e-12)

    path, lp = _vit(li, lt, le, 4)
    best = np.argmax(lj)
    np.testing.assert_array_equal(path, paths[best])
    np.testing.assert_allclose(lp, lj[best], rtol=1e-12)


def test_kernels_against_numpy_forward_backward():
    rng = np.random.default_rng(7)
    li, lt, le = random_problem(rng, 4, 40)
    alpha, gamma, xi, ll = np_forward_backward(li, lt, le)
    log_alpha, ll_k = _fwd(li, lt, le, 40)
    np.testing.assert_allclose(np.exp(log_alpha), alpha, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(ll_k, ll, rtol=1e-12)
    g, x, ll_p = _post(li, lt, le, 40)
    np.testing.assert_allclose(g, gamma, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x, xi, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(g.sum(1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(x.sum(), 39.0, rtol=1e-12)
    # Exact (unscaled) backward, and scaled by the forward normalisers it gives gamma directly.
    np.testing.assert_allclose(_bwd(li, lt, le, 40), np_log_beta(lt, le), rtol=1e-10)
    x0 = li + le[0]
    log_c = np.concatenate(
        [[np.logaddexp.reduce(x0)], np.diff(np.array([_fwd(li, lt, le, t)[1] for t in range(1, 41)]))]
    )
    lb_scaled = khmm.backward(li, lt, le, 40, log_norm=jnp.asarray(log_c))
    np.testing.assert_allclose(np.exp(log_alpha + lb_scaled), gamma, rtol=1e-8, atol=1e-12)


def test_padding_equals_truncation():
    rng = np.random.default_rng(3)
    li, lt, le = random_problem(rng, 3, 10)
    n = 6
    padded = le.copy()
    padded[n:] = np.inf  # padding may hold anything; it is masked before use
    la_p, ll_p = _fwd(li, lt, padded, n)
    la_t, ll_t = khmm.forward(li, lt, le[:n])
    np.testing.assert_allclose(ll_p, ll_t, rtol=1e-13)
    np.testing.assert_allclose(la_p[:n], la_t, rtol=1e-13)
    np.testing.assert_allclose(la_p[n:], np.broadcast_to(la_t[-1], (10 - n, 3)))
    np.testing.assert_allclose(_bwd(li, lt, padded, n)[:n], khmm.backward(li, lt, le[:n]), rtol=1e-12)
    g_p, x_p, l2 = _post(li, lt, padded, n)
    g_t, x_t, _ = khmm.posteriors(li, lt, le[:n])
    np.testing.assert_allclose(g_p[:n], g_t, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(g_p[n:], 0.0)
    np.testing.assert_allclose(x_p, x_t, rtol=1e-12, atol=1e-15)
    path_p, lp_p = _vit(li, lt, padded, n)
    path_t, lp_t = khmm.viterbi(li, lt, le[:n])
    np.testing.assert_array_equal(path_p[:n], path_t)
    np.testing.assert_array_equal(path_p[n:], path_t[-1])
    np.testing.assert_allclose(lp_p, lp_t, rtol=1e-13)
    assert all(np.all(np.isfinite(a)) for a in (la_p, g_p, x_p, ll_p, lp_p))


def test_trailing_batch_axis_matches_vmap():
    rng = np.random.default_rng(4)
    li, lt, _ = random_problem(rng, 3, 12)
    le = rng.normal(size=(5, 12, 3)) * 2
    lengths = np.array([12, 7, 1, 12, 3])
    le_tail = np.moveaxis(le, 0, -1)  # (T, K, N)
    for fn in (khmm.forward, khmm.posteriors, khmm.viterbi):
        ref = jax.jit(jax.vmap(fn, in_axes=(None, None, 0, 0)))(li, lt, le, lengths)
        got = jax.jit(fn)(li, lt, le_tail, lengths)
        for r, g in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)):
            np.testing.assert_allclose(np.moveaxis(np.asarray(g), -1, 0), r, rtol=1e-12, atol=1e-14)


def test_float32_long_sequence_matches_float64():
    rng = np.random.default_rng(5)
    li, lt, le = random_problem(rng, 4, 2000, scale=3.0)
    ll64 = _fwd(li, lt, le, 2000)[1]
    f32 = [jnp.asarray(a, jnp.float32) for a in (li, lt, le)]
    la32, ll32 = _fwd(*f32, 2000)
    g32, x32, _ = _post(*f32, 2000)
    assert ll32.dtype == jnp.float32
    np.testing.assert_allclose(ll32, ll64, rtol=2e-5)
    np.testing.assert_allclose(np.asarray(g32).sum(1), 1.0, atol=1e-5)
    g64 = _post(li, lt, le, 2000)[0]
    np.testing.assert_allclose(g32, g64, atol=1e-3)
    assert np.all(np.isfinite(la32)) and np.all(np.isfinite(x32))


def test_impossible_transitions_are_exact():
    """Zero transitions (-inf in log space): a left-to-right chain, checked by brute force, with
    finite gradients through the unreachable columns."""
    with np.errstate(divide="ignore"):
        lt = np.log(np.array([[0.7, 0.3, 0.0], [0.0, 0.8, 0.2], [0.0, 0.0, 1.0]]))
        li = np.log(np.array([1.0, 0.0, 0.0]))
    le = np.random.default_rng(6).normal(size=(5, 3))
    paths, lj = brute_force(li, lt, le)
    ok = np.isfinite(lj)
    np.testing.assert_allclose(_fwd(li, lt, le, 5)[1], np.logaddexp.reduce(lj[ok]), rtol=1e-12)
    path, lp = _vit(li, lt, le, 5)
    np.testing.assert_array_equal(path, paths[np.argmax(lj)])
    g = jax.jit(jax.grad(lambda e: khmm.forward(li, lt, e)[1]))(jnp.asarray(le))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, _post(li, lt, le, 5)[0], rtol=1e-10, atol=1e-14)  # d ll / d e = gamma


# ----------------------------------------------------------------------------------------------
# Gaussian HMM


def known_model(dtype=jnp.float64):
    """Three well-separated states in 2-D with sticky transitions."""
    trans = np.array([[0.90, 0.07, 0.03], [0.05, 0.90, 0.05], [0.04, 0.06, 0.90]])
    means = np.array([[0.0, 0.0], [4.0, 1.0], [-1.0, 5.0]])
    covs = np.array([[[0.5, 0.2], [0.2, 0.4]], [[0.3, -0.1], [-0.1, 0.6]], [[0.4, 0.0], [0.0, 0.3]]])
    return hmm.GaussianHMM(*(jnp.asarray(a, dtype) for a in (np.array([0.5, 0.3, 0.2]), trans, means, covs)))


def test_log_emission_and_likelihood_against_numpy():
    model = known_model()
    x = np.random.default_rng(8).normal(size=(30, 2)) * 3
    le = np.stack([np_gauss_logpdf(x, model.means[k], model.covs[k]) for k in range(3)], 1)
    np.testing.assert_allclose(hmm.log_emission(model, x), le, rtol=1e-12)
    alpha, gamma, xi, ll = np_forward_backward(np.log(model.init), np.log(model.trans), le)
    np.testing.assert_allclose(jax.jit(hmm.log_likelihood)(model, x), ll, rtol=1e-12)
    np.testing.assert_allclose(hmm.forward(model, x)[0], alpha, rtol=1e-9, atol=1e-13)
    g, x_sum, _ = hmm.posteriors(model, x)
    np.testing.assert_allclose(g, gamma, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x_sum, xi, rtol=1e-9, atol=1e-12)


def test_jit_vmap_consistency():
    model = known_model()
    xs = np.random.default_rng(9).normal(size=(4, 15, 2)) * 3
    lengths = np.array([15, 9, 4, 15])
    log_pi, log_a = np.log(model.init), np.log(model.trans)
    loop = np.array(
        [
            np_forward_backward(
                log_pi, log_a, np.stack([np_gauss_logpdf(x[:n], model.means[k], model.covs[k]) for k in range(3)], 1)
            )[3]
            for x, n in zip(xs, lengths)
        ]
    )
    batched = jax.jit(jax.vmap(hmm.log_likelihood, in_axes=(None, 0, 0)))(model, xs, lengths)
    np.testing.assert_allclose(batched, loop, rtol=1e-12)
    # vmap over models, too (a batch of means).
    ms = np.asarray(model.means)[None] + np.arange(3.0)[:, None, None]
    per_model = jax.jit(jax.vmap(lambda m: hmm.log_likelihood(model._replace(means=m), xs[0])))(ms)
    ref = [
        np_forward_backward(
            log_pi, log_a, np.stack([np_gauss_logpdf(xs[0], m[k], model.covs[k]) for k in range(3)], 1)
        )[3]
        for m in ms
    ]
    np.testing.assert_allclose(per_model, ref, rtol=1e-12)


def test_grad_wrt_means_matches_finite_differences():
    model = known_model()
    x = np.asarray(hmm.sample(jax.random.key(0), model, 25)[1])
    f = jax.jit(lambda m: hmm.log_likelihood(model._replace(means=m), x))
    g = jax.jit(jax.grad(lambda m: hmm.log_likelihood(model._replace(means=m), x)))(model.means)
    h = 1e-6
    fd = np.zeros((3, 2))
    for k, d in itertools.product(range(3), range(2)):
        e = np.zeros((3, 2))
        e[k, d] = h
        fd[k, d] = (f(model.means + e) - f(model.means - e)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6)


def test_sample_follows_the_model():
    model = known_model()
    states, x = jax.jit(hmm.sample, static_argnums=2)(jax.random.key(1), model, 3000)
    states, x = np.asarray(states), np.asarray(x)
    chex.assert_shape([states, x], [(3000,), (3000, 2)])
    counts = np.zeros((3, 3))
    np.add.at(counts, (states[:-1], states[1:]), 1)
    np.testing.assert_allclose(counts / counts.sum(1, keepdims=True), model.trans, atol=0.03)
    for k in range(3):
        np.testing.assert_allclose(x[states == k].mean(0), model.means[k], atol=0.1)


# ----------------------------------------------------------------------------------------------
# Baum-Welch


N_DEMOS, T_LEN = 8, 60


@pytest.fixture(scope="module")
def sampled():
    model = known_model()
    keys = jax.random.split(jax.random.key(2), N_DEMOS)
    _, x = jax.vmap(lambda k: hmm.sample(k, model, T_LEN))(keys)
    return model, np.asarray(x)


@pytest.fixture(scope="module")
def fitted(sampled):
    _, x = sampled
    return hmm.fit(jax.random.key(3), x, 3, 25, n_restarts=2)


def test_em_loglik_non_decreasing(fitted, sampled):
    model, curve = fitted
    curve = np.asarray(curve)
    assert curve.shape == (25,) and curve.dtype == np.float64
    assert np.all(np.diff(curve) >= -1e-9 * np.abs(curve[:-1])), np.diff(curve).min()
    assert curve[-1] > curve[0]
    # The curve is the likelihood of the parameters entering each iteration; the returned model
    # comes out of one more M-step, so it scores at least the last entry.
    ll_model = float(sum(hmm.log_likelihood(model, x) for x in sampled[1]))
    assert ll_model >= curve[-1] - 1e-9 * abs(curve[-1])


def test_em_recovers_known_parameters(fitted, sampled):
    true, x = sampled
    model, curve = fitted
    perm = min(
        itertools.permutations(range(3)), key=lambda p: np.sum((np.asarray(model.means)[list(p)] - true.means) ** 2)
    )
    p = list(perm)
    np.testing.assert_allclose(np.asarray(model.means)[p], true.means, atol=0.15)
    np.testing.assert_allclose(np.asarray(model.covs)[p], true.covs, atol=0.12)
    np.testing.assert_allclose(np.asarray(model.trans)[np.ix_(p, p)], true.trans, atol=0.06)
    np.testing.assert_allclose(np.asarray(model.trans).sum(1), 1.0, rtol=1e-12)
    # Maximum likelihood: at least as likely as the model that generated the data.
    ll_true = float(sum(hmm.log_likelihood(true, xi) for xi in x))
    assert curve[-1] >= ll_true - 1e-6 * abs(ll_true)


def test_fit_padding_does_not_matter(fitted, sampled):
    """Variable lengths: whatever the padding holds, the fit is the same (one compiled fit is
    shared with the fixture: same shapes, lengths are traced)."""
    _, x = sampled
    lengths = np.array([60, 45, 60, 30, 60, 52, 60, 10])
    a = x.copy()
    b = x.copy()
    for i, n in enumerate(lengths):
        a[i, n:] = 0.0
        b[i, n:] = 1e3 * np.random.default_rng(i).normal(size=(T_LEN - n, 2))
    ma, ca = hmm.fit(jax.random.key(4), a, 3, 25, lengths, n_restarts=2)
    mb, cb = hmm.fit(jax.random.key(4), b, 3, 25, lengths, n_restarts=2)
    for u, v in zip(ma, mb):
        np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ca, cb, rtol=1e-12)
    ll = sum(hmm.log_likelihood(ma, xi, n) for xi, n in zip(a, lengths))
    assert float(ll) >= float(ca[-1]) - 1e-9 * abs(float(ca[-1]))


def test_fit_validation_errors(sampled):
    _, x = sampled
    key = jax.random.key(0)
    bad = x.copy()
    bad[0, 3, 1] = np.nan
    cases = [
        (dict(data=x[0]), "data"),
        (dict(data=bad), "data"),
        (dict(data=x, n_states=0), "n_states"),
        (dict(data=x, n_states=2.5), "n_states"),
        (dict(data=x, n_iter=0), "n_iter"),
        (dict(data=x, lengths=np.full(N_DEMOS - 1, 10)), "lengths"),
        (dict(data=x, lengths=np.full(N_DEMOS, T_LEN + 1)), "lengths"),
        (dict(data=x, lengths=np.zeros(N_DEMOS, int)), "lengths"),
        (dict(data=x, n_restarts=0), "n_restarts"),
        (dict(data=x, reg=0.0), "reg"),
        (dict(data=x, reg=-1.0), "reg"),
        (dict(data=x, init="random"), "init"),
    ]
    for kw, name in cases:
        args = dict(data=x, n_states=3, n_iter=5) | kw
        data = args.pop("data")
        with pytest.raises(ValueError, match=name):
            hmm.fit(key, data, args.pop("n_states"), args.pop("n_iter"), **args)


def _finite(model, curve):
    return all(np.all(np.isfinite(np.asarray(a))) for a in (*model, curve))


@pytest.mark.parametrize("dtype, n_demos, init", [(np.float64, 1, "kmeans"), (np.float32, 2, "time")])
def test_degenerate_data_gives_finite_models(dtype, n_demos, init):
    """Constant demonstrations, two repeated points (more states than distinct points), a single
    demonstration (n_demos=1), float32: finite models with positive-definite covariances. One
    compiled fit per parametrisation."""
    rng = np.random.default_rng(10)
    shape = (n_demos, 20, 2)
    constant = np.full(shape, 3.5)
    two_points = np.where(rng.random(shape[:2] + (1,)) < 0.5, 0.0, 1.0) * np.array([1.0, -2.0]) + 100.0
    noise = rng.normal(size=shape)
    for data in (constant, two_points, noise):
        model, curve = hmm.fit(jax.random.key(5), data.astype(dtype), 3, 5, n_restarts=2, init=init)
        assert _finite(model, curve) and model.means.dtype == dtype
        assert np.all(np.linalg.eigvalsh(np.asarray(model.covs, np.float64)) > 0)
    np.testing.assert_allclose(model.init.sum(), 1.0, rtol=1e-5)


# ----------------------------------------------------------------------------------------------
# k-means


def test_kmeans_finds_separated_blobs_and_ignores_zero_weight():
    rng = np.random.default_rng(11)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    x = np.concatenate(
        [c + rng.normal(size=(40, 2)) * 0.3 for c in centres] + [np.full((10, 2), 1e4)]
    )  # far outliers, weight 0
    w = np.concatenate([np.ones(120), np.zeros(10)])
    km = jax.jit(cluster.kmeans, static_argnums=(2, 3))
    c, labels = km(jax.random.key(0), x, 3, 10, w)
    order = np.argsort(np.asarray(c)[:, 0] + 2 * np.asarray(c)[:, 1])
    truth = np.array([x[i * 40 : (i + 1) * 40].mean(0) for i in range(3)])
    np.testing.assert_allclose(np.asarray(c)[order], truth, atol=1e-9)
    lab = np.asarray(labels[:120]).reshape(3, 40)
    assert all(len(set(row)) == 1 for row in lab) and len({row[0] for row in lab}) == 3
    # More clusters than distinct points: finite, every centre one of the points.
    c2, _ = km(jax.random.key(1), np.repeat(centres[:2], 5, axis=0), 3, 10, None)
    assert np.all(np.isfinite(c2))
    assert all(np.any(np.all(np.isclose(ci, centres[:2]), axis=1)) for ci in np.asarray(c2))


def test_sequence_functions_reject_wrong_shapes():
    model = known_model()
    with pytest.raises(ValueError, match="x"):
        hmm.log_likelihood(model, np.zeros((2, 10, 2)))
    with pytest.raises(ValueError, match="x"):
        hmm.viterbi(model, np.zeros((10, 3)))


def test_predict_side_refuses_bad_input():
    model = known_model()
    x = np.zeros((10, 2))
    for bad_x, match in [
        (np.full((10, 2), np.nan), "x: contains non-finite"),
        (np.zeros((0, 2)), r"x: expected shape \(T, 2\) with T >= 1"),
    ]:
        with pytest.raises(ValueError, match=match):
            hmm.log_likelihood(model, bad_x)
    for length in (0, -1, 11):
        with pytest.raises(ValueError, match=r"length: expected an integer in 1\.\.10"):
            hmm.log_likelihood(model, x, length)
    with pytest.raises(ValueError, match="length: expected an integer"):
        hmm.forward(model, x, 2.5)
    with pytest.raises(ValueError, match="model.trans: expected probabilities that sum to 1 along axis -1"):
        hmm.log_likelihood(model._replace(trans=model.trans * 1.5), x)
    with pytest.raises(ValueError, match="model.init: expected probabilities"):
        hmm.viterbi(model._replace(init=jnp.array([0.5, 0.5, 0.5])), x)
    with pytest.raises(ValueError, match="model.covs: expected positive-definite"):
        hmm.posteriors(model._replace(covs=model.covs.at[1].set(jnp.diag(jnp.array([1.0, -1.0])))), x)
    with pytest.raises(ValueError, match="model.means: contains non-finite"):
        hmm.log_emission(model._replace(means=model.means.at[0, 0].set(jnp.nan)), x)
    with pytest.raises(ValueError, match="T: expected an integer >= 1, got 0"):
        hmm.sample(jax.random.key(0), model, 0)


def test_public_functions_compile_once_per_shape():
    model = known_model()
    rng = np.random.default_rng(3)
    xs = [rng.normal(size=(12, 2)) for _ in range(3)]
    lls = assert_compiles_once(hmm.log_likelihood, *[(model, x) for x in xs])
    assert len(set(map(float, lls))) == 3
    assert_compiles_once(hmm.log_likelihood, *[(model, xs[0], n) for n in (12, 7, 3)])
    other = model._replace(means=model.means + 1.0)  # a new model of the same shapes
    assert_compiles_once(hmm.viterbi, (model, xs[0]), (other, xs[1]))
    assert_compiles_once(hmm.sample, (jax.random.key(0), model, 5), (jax.random.key(1), other, 5))


# ----------------------------------------------------------------------------------------------
# Gaussian-mixture emissions


def known_gmm_model(dtype=jnp.float64):
    """Three states, two components each, 2-D."""
    rng = np.random.default_rng(21)
    trans = np.array([[0.8, 0.15, 0.05], [0.1, 0.8, 0.1], [0.05, 0.15, 0.8]])
    weights = np.array([[0.7, 0.3], [0.5, 0.5], [0.2, 0.8]])
    means = np.array([[[0.0, 0.0], [1.5, -1.0]], [[4.0, 1.0], [5.0, 3.0]], [[-1.0, 5.0], [-3.0, 4.0]]])
    a = rng.normal(size=(3, 2, 2, 2)) * 0.4
    covs = a @ np.swapaxes(a, -1, -2) + 0.2 * np.eye(2)
    return hmm.GMMHMM(*(jnp.asarray(v, dtype) for v in (np.array([0.5, 0.3, 0.2]), trans, weights, means, covs)))


def np_gmm_log_emission(model, x):
    """(T, K): log sum_m w_km N(x_t; mu_km, S_km), float64 NumPy."""
    w, mu, s = (np.asarray(a, np.float64) for a in (model.weights, model.means, model.covs))
    K, M = w.shape
    out = np.zeros((len(x), K))
    for k in range(K):
        comp = np.stack([np.log(w[k, m]) + np_gauss_logpdf(x, mu[k, m], s[k, m]) for m in range(M)], 1)
        top = comp.max(1, keepdims=True)
        out[:, k] = (top + np.log(np.exp(comp - top).sum(1, keepdims=True)))[:, 0]
    return out


def test_gmm_log_likelihood_against_numpy_forward():
    model = known_gmm_model()
    x = np.random.default_rng(22).normal(size=(25, 2)) * 3
    le = np_gmm_log_emission(model, x)
    np.testing.assert_allclose(hmm.gmm_log_emission(model, x), le, rtol=1e-12)
    ll = np_forward_backward(np.log(model.init), np.log(model.trans), le)[3]
    np.testing.assert_allclose(hmm.gmm_log_likelihood(model, x), ll, rtol=1e-12)
    # a prefix, under jit and vmap over lengths
    lengths = np.array([25, 7, 1])
    got = jax.jit(jax.vmap(hmm.gmm_log_likelihood, in_axes=(None, None, 0)))(model, x, lengths)
    want = [np_forward_backward(np.log(model.init), np.log(model.trans), le[:n])[3] for n in lengths]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # one component per state is the Gaussian HMM
    g = known_model()
    one = hmm.GMMHMM(g.init, g.trans, jnp.ones((3, 1)), g.means[:, None], g.covs[:, None])
    np.testing.assert_allclose(hmm.gmm_log_likelihood(one, x), hmm.log_likelihood(g, x), rtol=1e-12)


def test_gmm_grad_wrt_means_matches_finite_differences():
    model = known_gmm_model()
    x = np.random.default_rng(23).normal(size=(12, 2)) * 2
    f = jax.jit(lambda m: hmm.gmm_log_likelihood(model._replace(means=m), x))
    g = jax.grad(lambda m: hmm.gmm_log_likelihood(model._replace(means=m), x))(model.means)
    h = 1e-6
    e = np.zeros(model.means.shape)
    e[0, 0, 1] = h
    fd = (f(model.means + e) - f(model.means - e)) / (2 * h)
    assert abs(float(g[0, 0, 1])) > 1e-2
    np.testing.assert_allclose(g[0, 0, 1], fd, rtol=1e-6)


def test_fit_gmm_is_monotone_and_recovers_a_bimodal_state():
    """One state's emission is bimodal: a two-component fit finds both modes and beats a
    one-component fit in likelihood; the EM curve never decreases."""
    rng = np.random.default_rng(24)
    n, t = 6, 50
    z = rng.integers(0, 2, size=(n, t))
    x = np.where(z[..., None] == 0, [-3.0, 0.0], [3.0, 0.0]) + 0.3 * rng.normal(size=(n, t, 2))
    model, curve = hmm.fit_gmm(jax.random.key(5), x, 1, 2, 15, n_restarts=2)
    curve = np.asarray(curve)
    assert np.all(np.diff(curve) >= -1e-9 * np.abs(curve[:-1])), np.diff(curve).min()
    mu = np.sort(np.asarray(model.means)[0, :, 0])
    np.testing.assert_allclose(mu, [-3.0, 3.0], atol=0.15)
    np.testing.assert_allclose(np.asarray(model.weights)[0], [0.5, 0.5], atol=0.1)
    one, curve1 = hmm.fit(jax.random.key(5), x, 1, 15, n_restarts=1)
    assert curve[-1] > np.asarray(curve1)[-1] + 100.0
    with pytest.raises(ValueError, match="n_mix"):
        hmm.fit_gmm(jax.random.key(5), x, 1, 0, 3)


class TestJitAndEager(chex.TestCase):
    """The likelihood, posteriors and Viterbi path, traced under jit and run eagerly, against the
    enumeration of every state path in float64 (the shapes of the docstrings)."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_likelihood_posteriors_and_viterbi_against_every_path(self):
        model, T = known_model(), 5
        x = np.random.default_rng(12).normal(size=(T, 2)) * 3
        le = np.stack([np_gauss_logpdf(x, model.means[k], model.covs[k]) for k in range(3)], 1)
        paths, lj = brute_force(np.log(model.init), np.log(model.trans), le)
        ll = self.variant(hmm.log_likelihood)(model, x)
        chex.assert_shape(ll, ())
        np.testing.assert_allclose(ll, np.logaddexp.reduce(lj), rtol=1e-12)
        gamma, xi_sum, ll2 = self.variant(hmm.posteriors)(model, x)
        chex.assert_shape([gamma, xi_sum, ll2], [(T, 3), (3, 3), ()])
        w = np.exp(lj - np.logaddexp.reduce(lj))
        np.testing.assert_allclose(gamma, [[w[paths[:, t] == k].sum() for k in range(3)] for t in range(T)], atol=1e-12)
        xi_ref = [
            [sum(w[(paths[:, t] == i) & (paths[:, t + 1] == j)].sum() for t in range(T - 1)) for j in range(3)]
            for i in range(3)
        ]
        np.testing.assert_allclose(xi_sum, xi_ref, atol=1e-12)
        path, best = self.variant(hmm.viterbi)(model, x)
        chex.assert_shape([path, best], [(T,), ()])
        np.testing.assert_array_equal(path, paths[np.argmax(lj)])
        np.testing.assert_allclose(best, lj.max(), rtol=1e-12)


def test_fit_is_scale_equivariant_down_to_the_regularisation():
    """fit(c x) is fit(x) with means times c and covariances times c^2, the regularisation
    included: it is relative to the data's variance, so a dimension without variance keeps reg
    times that variance whatever the units."""
    rng = np.random.default_rng(4)
    x = np.stack([rng.normal(size=(3, 12)), np.zeros((3, 12))], -1)
    m1, _ = hmm.fit(jax.random.key(5), x, 2, 5, n_restarts=1)
    m2, _ = hmm.fit(jax.random.key(5), 1000.0 * x, 2, 5, n_restarts=1)
    np.testing.assert_allclose(m2.means, 1000.0 * np.asarray(m1.means), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(m2.covs, 1e6 * np.asarray(m1.covs), rtol=1e-6, atol=1e-9)
    assert np.all(np.asarray(m1.covs)[:, 1, 1] > 0)
