"""HSMM: recursions against brute-force enumeration of segmentations, EM, sampling, letters."""

import itertools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compiles import assert_compiles_once
from reference import gauss_logpdf as np_gauss_logpdf

import jaxtele
from jaxtele.core import hsmm
from jaxtele.kernels import hsmm as khsmm

# ----------------------------------------------------------------------------------------------
# Independent float64 NumPy reference: enumerate every segmentation.


def np_dur_log_pmf(mean, std, d_max):
    d = np.arange(1, d_max + 1)
    z = -0.5 * ((d[None] - mean[:, None]) / std[:, None]) ** 2
    return z - np.log(np.exp(z).sum(1, keepdims=True))


def np_log(p):
    with np.errstate(divide="ignore"):
        return np.log(p)


def segmentations(t_len, k, d_max):
    """Yield (states, durations) of every segmentation of 1..t_len."""

    def comps(n):
        if n == 0:
            yield ()
            return
        for d in range(1, min(n, d_max) + 1):
            for rest in comps(n - d):
                yield (d,) + rest

    for durs in comps(t_len):
        for states in itertools.product(range(k), repeat=len(durs)):
            yield states, durs


def brute_force(init, trans, log_dur, log_em):
    """Everything by enumeration; the last segment is right-censored. log_em: (T, K)."""
    t_len, k = log_em.shape
    d_max = log_dur.shape[1]
    p_dur = np.exp(log_dur)
    surv = np.cumsum(p_dur[:, ::-1], axis=1)[:, ::-1]
    li, lt = np_log(init), np_log(trans)
    weights, items = [], []
    for states, durs in segmentations(t_len, k, d_max):
        lw = li[states[0]]
        path = np.repeat(states, durs)
        lw += log_em[np.arange(t_len), path].sum()
        for a in range(len(durs) - 1):
            lw += log_dur[states[a], durs[a] - 1] + lt[states[a], states[a + 1]]
        lw += np.log(surv[states[-1], durs[-1] - 1])
        weights.append(lw)
        items.append((states, durs, path))
    weights = np.array(weights)
    ll = np.logaddexp.reduce(weights)
    post = np.exp(weights - ll)
    gamma = np.zeros((t_len, k))
    xi = np.zeros((k, k))
    dur = np.zeros((k, d_max))
    init_c = np.zeros(k)
    for w, (states, durs, path) in zip(post, items):
        gamma[np.arange(t_len), path] += w
        init_c[states[0]] += w
        for a in range(len(durs) - 1):
            xi[states[a], states[a + 1]] += w
            dur[states[a], durs[a] - 1] += w
        j, r = states[-1], durs[-1]
        dur[j, r - 1 :] += w * p_dur[j, r - 1 :] / surv[j, r - 1]
    best = int(np.argmax(weights))
    return dict(
        loglik=ll,
        gamma=gamma,
        xi=xi,
        dur=dur,
        init=init_c,
        viterbi=items[best][2],
        viterbi_lp=weights[best],
        margin=np.sort(weights)[-1] - np.sort(weights)[-2],
    )


def random_case(seed, k, t_len, d_max, zero_init=False):
    rng = np.random.default_rng(seed)
    init = rng.dirichlet(np.ones(k))
    if zero_init:
        init[-1] = 0.0
        init /= init.sum()
    trans = rng.dirichlet(np.ones(k), size=k)
    np.fill_diagonal(trans, 0.0)
    trans /= trans.sum(1, keepdims=True)
    log_dur = np_dur_log_pmf(rng.uniform(1, d_max, k), rng.uniform(0.7, 2.0, k), d_max)
    log_em = rng.normal(size=(t_len, k)) * 1.5
    return init, trans, log_dur, log_em


CASES = [(0, 2, 5, 2), (1, 3, 6, 3), (2, 3, 6, 4), (3, 2, 6, 4), (4, 3, 4, 4), (5, 3, 6, 2)]
# Every case runs through one compiled shape: a smaller K gets an unreachable extra state, a
# smaller Dmax zero mass on the extra durations and a shorter T padding beyond ``length``; this also
# exercises structural zeros and padding. One unpadded case checks the genuine small shapes.
K_PAD, T_PAD, D_PAD = 3, 6, 4


def padded_case(seed, k, t_len, d_max):
    init, trans, log_dur, log_em = random_case(seed, k, t_len, d_max, zero_init=seed % 2 == 1)
    ref = brute_force(init, trans, log_dur, log_em)
    li = np.full(K_PAD, -np.inf)
    li[:k] = np_log(init)
    lt = np.full((K_PAD, K_PAD), -np.inf)
    lt[:k, :k] = np_log(trans)
    lt[k:, 0] = 0.0
    ld = np.full((K_PAD, D_PAD), -np.inf)
    ld[:k, :d_max] = log_dur
    ld[k:, 0] = 0.0
    le = np.random.default_rng(seed + 100).normal(size=(T_PAD, K_PAD)) * 3.0
    le[:t_len, :k] = log_em
    return (li, lt, ld, le), ref


_e_step = jax.jit(khsmm.e_step)
_forward = jax.jit(khsmm.forward)
_viterbi = jax.jit(khsmm.viterbi)
_backward = jax.jit(khsmm.backward)


@pytest.mark.parametrize("seed,k,t_len,d_max", CASES)
def test_e_step_matches_brute_force(seed, k, t_len, d_max):
    args, ref = padded_case(seed, k, t_len, d_max)
    st = _e_step(*args, t_len)
    np.testing.assert_allclose(st.loglik, ref["loglik"], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(st.gamma[:t_len, :k], ref["gamma"], atol=1e-10)
    np.testing.assert_allclose(st.gamma[t_len:], 0.0)
    np.testing.assert_allclose(st.gamma[:, k:], 0.0, atol=1e-12)
    np.testing.assert_allclose(st.trans_counts[:k, :k], ref["xi"], atol=1e-10)
    np.testing.assert_allclose(st.dur_counts[:k, :d_max], ref["dur"], atol=1e-10)
    np.testing.assert_allclose(st.dur_counts[:, d_max:], 0.0, atol=1e-12)
    np.testing.assert_allclose(st.init_counts[:k], ref["init"], atol=1e-10)


def test_unpadded_small_shape():
    init, trans, log_dur, log_em = random_case(9, 2, 5, 2)
    ref = brute_force(init, trans, log_dur, log_em)
    st = _e_step(np_log(init), np_log(trans), log_dur, log_em, None)
    np.testing.assert_allclose(st.loglik, ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(st.gamma, ref["gamma"], atol=1e-10)
    np.testing.assert_allclose(st.dur_counts, ref["dur"], atol=1e-10)
    np.testing.assert_allclose(st.trans_counts, ref["xi"], atol=1e-10)


@pytest.mark.parametrize("seed,k,t_len,d_max", CASES[1:4])
def test_forward_filtered_matches_brute_force(seed, k, t_len, d_max):
    args, _ = padded_case(seed, k, t_len, d_max)
    init, trans, log_dur, log_em = random_case(seed, k, t_len, d_max, zero_init=seed % 2 == 1)
    out = _forward(*args, t_len)
    for t in range(1, t_len + 1):
        ref = brute_force(init, trans, log_dur, log_em[:t])
        # the filtered marginal at t is the smoothed marginal of the last step of the prefix
        np.testing.assert_allclose(out.filtered[t - 1, :k], ref["gamma"][-1], atol=1e-10)
        np.testing.assert_allclose(np.sum(out.log_c[:t]), ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(out.filtered[t_len:], out.filtered[t_len - 1][None].repeat(T_PAD - t_len, 0))


@pytest.mark.parametrize("seed,k,t_len,d_max", CASES)
def test_viterbi_matches_brute_force(seed, k, t_len, d_max):
    args, ref = padded_case(seed, k, t_len, d_max)
    states, lp = _viterbi(*args, t_len)
    np.testing.assert_allclose(lp, ref["viterbi_lp"], rtol=1e-10)
    np.testing.assert_array_equal(states[t_len:], states[t_len - 1])
    if ref["margin"] > 1e-8:  # ties make the path ambiguous, not the score
        np.testing.assert_array_equal(states[:t_len], ref["viterbi"])


def np_lse(a, axis=None):
    m = np.max(a, axis=axis, keepdims=True)
    return np.squeeze(m + np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)), axis=axis)


def np_forward(li, lt, ld, le, length):
    """The module docstring's forward recursion in float64 NumPy, the (Dmax, K) window shifted and
    renormalised every step: (log_start, log_end, log_c, filtered)."""
    neg = khsmm.NEG
    li, lt, ld, le = (np.maximum(np.asarray(a, np.float64), neg) for a in (li, lt, ld, le))
    lsurv = np.maximum(np.logaddexp.accumulate(ld[:, ::-1], axis=1)[:, ::-1], neg).T
    ldur = ld.T
    t_max, k = le.shape
    win, end_prev = np.full((ld.shape[1], k), neg), np.full(k, neg)
    rows = []
    for t in range(t_max):
        start = li if t == 0 else np_lse(end_prev[:, None] + lt, axis=0)
        new = np.concatenate([start[None], win[:-1]]) + le[t]
        running = np_lse(new + lsurv, axis=0)
        c = np_lse(running)
        new = np.maximum(new - c, neg)
        end = np_lse(new + ldur, axis=0)
        rows.append((start, end, c if t < length else 0.0, np.exp(running - c)))
        if t < length:
            win, end_prev = new, end
    start, end, c, filt = (np.array(x) for x in zip(*rows))
    filt[length:] = filt[max(length, 1) - 1]
    return start, end, c, filt


def hsmm_case(seed, k, t_len, d_max, scale):
    """A random model with structural zeros (a state never entered first, forbidden jumps) and
    log-emissions of spread ``scale`` (large: states improbable by hundreds of nats)."""
    rng = np.random.default_rng(seed)
    trans = rng.dirichlet(np.ones(k), size=k) * (rng.uniform(size=(k, k)) > 0.2)
    np.fill_diagonal(trans, 0.0)
    trans[np.arange(k), (np.arange(k) + 1) % k] += 0.1
    trans /= trans.sum(1, keepdims=True)
    init = rng.dirichlet(np.ones(k))
    init[0] = 0.0
    init /= init.sum()
    ld = np_dur_log_pmf(rng.uniform(1, d_max, k), rng.uniform(0.7, 0.4 * d_max + 1, k), d_max)
    le = rng.normal(size=(t_len, k)) * scale
    return np_log(init), np_log(trans), ld, le


@pytest.mark.parametrize(
    "seed, k, t_len, d_max, length, scale",
    [
        (0, 6, 200, 60, 200, 3.0),
        (1, 6, 200, 60, 137, 30.0),
        (2, 3, 40, 1, 40, 2.0),
        (3, 4, 30, 7, 1, 5.0),
        (4, 2, 25, 25, 25, 100.0),
    ],
)
def test_forward_matches_the_window_recursion(seed, k, t_len, d_max, length, scale):
    args = hsmm_case(seed, k, t_len, d_max, scale)
    ref = np_forward(*args, length)
    neg = 0.1 * khsmm.NEG  # log 0 on both sides counts as equal
    for dtype, tol in ((jnp.float64, 1e-9), (jnp.float32, 2e-4)):
        out = _forward(*(jnp.asarray(a, dtype) for a in args), length)
        for name, got, want in zip(out._fields, out, ref):
            got = np.asarray(got, np.float64)
            both_zero = (got < neg) & (want < neg)
            assert np.array_equal(got < neg, want < neg), name
            scale_ = 1.0 if name == "filtered" else np.maximum(1.0, np.abs(want))
            err = np.where(both_zero, 0.0, np.abs(got - want) / scale_)
            assert err.max() < tol, (name, dtype, err.max())
    # the likelihood is the sum of the normalisers, whatever the padding
    np.testing.assert_allclose(np.sum(ref[2]), np.sum(np.asarray(_forward(*args, length).log_c)), rtol=1e-10)


def test_forward_many_is_the_vmapped_forward():
    """N sequences of one model in one scan (sequences innermost) against the NumPy recursion per
    sequence and against jax.vmap(forward), lengths mixed (padding) and None (all T)."""
    li, lt, ld, _ = hsmm_case(7, 4, 30, 9, 3.0)
    le = np.random.default_rng(8).normal(size=(5, 30, 4)) * 4.0
    lengths = np.array([30, 17, 1, 29, 9])
    many = jax.jit(khsmm.forward_many)(li, lt, ld, le, lengths)
    one = jax.vmap(_forward, in_axes=(None, None, None, 0, 0))(li, lt, ld, le, lengths)
    for name, a, b in zip(many._fields, many, one):
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=name)
    for i, n in enumerate(lengths):
        for name, got, want in zip(many._fields, many, np_forward(li, lt, ld, le[i], n)):
            np.testing.assert_allclose(got[i], want, rtol=1e-9, atol=1e-9, err_msg=name)
    full = khsmm.forward_many(li, lt, ld, le)
    np.testing.assert_allclose(full.log_c, jax.vmap(_forward, in_axes=(None, None, None, 0))(li, lt, ld, le).log_c)


def test_backward_is_consistent():
    """exp(F_t + B_t) is the posterior that a segment ends at t; summed it is E[#segments] - 1."""
    args, ref = padded_case(7, 3, 6, 3)
    fwd = _forward(*args, 6)
    b = _backward(*args, 6)
    np.testing.assert_allclose(b[-1], 0.0)
    np.testing.assert_allclose(np.exp(fwd.log_end[:-1] + b[:-1]).sum(), ref["xi"].sum(), atol=1e-10)


def test_padding_and_traced_length():
    """Garbage beyond length changes nothing; length may be traced (vmap over lengths)."""
    args, _ = padded_case(11, 3, 6, 4)
    li, lt, ld, le = args
    lens = jnp.array([6, 4, 5, 2])
    st = jax.jit(jax.vmap(khsmm.e_step, in_axes=(None, None, None, None, 0)))(li, lt, ld, le, lens)
    for row, n in enumerate([6, 4, 5, 2]):
        ref = brute_force(np.exp(li), np.exp(lt), ld, le[:n])
        np.testing.assert_allclose(st.loglik[row], ref["loglik"], rtol=1e-10)
        np.testing.assert_allclose(st.gamma[row, :n], ref["gamma"], atol=1e-10)
        np.testing.assert_allclose(st.dur_counts[row], ref["dur"], atol=1e-10)
    # None means the full T
    np.testing.assert_allclose(_e_step(li, lt, ld, le, None).loglik, st.loglik[0], rtol=1e-12)


def test_float32_finite_and_close():
    args, _ = padded_case(3, 2, 6, 4)
    args32 = [jnp.asarray(a, jnp.float32) for a in args]
    st32 = _e_step(*args32, 5)
    st64 = _e_step(*args, 5)
    for a, b in zip(st32, st64):
        assert a.dtype == jnp.float32
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, atol=1e-4, rtol=1e-4)


# ----------------------------------------------------------------------------------------------
# Public API with Gaussian emissions


def small_model(k=3, d=2, seed=0):
    rng = np.random.default_rng(seed)
    trans = rng.dirichlet(np.ones(k), size=k)
    np.fill_diagonal(trans, 0.0)
    trans /= trans.sum(1, keepdims=True)
    a = rng.normal(size=(k, d, d)) * 0.3
    covs = a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(d)
    return hsmm.GaussianHSMM(
        jnp.asarray(rng.dirichlet(np.ones(k))),
        jnp.asarray(trans),
        jnp.asarray(rng.normal(size=(k, d))),
        jnp.asarray(covs),
        jnp.asarray(rng.uniform(1.5, 3.0, k)),
        jnp.asarray(rng.uniform(0.8, 1.5, k)),
    )


_ll = jax.jit(hsmm.log_likelihood, static_argnums=2)
_ll_batch = jax.jit(jax.vmap(hsmm.log_likelihood, in_axes=(None, 0, None)), static_argnums=2)


def test_public_api_matches_brute_force():
    model = small_model()
    d_max = 3
    x = np.random.default_rng(1).normal(size=(6, 2))
    log_em = np.stack(
        [np_gauss_logpdf(x, np.asarray(model.means[j]), np.asarray(model.covs[j])) for j in range(3)], axis=1
    )
    log_dur = np_dur_log_pmf(np.asarray(model.dur_mean), np.asarray(model.dur_std), d_max)
    ref = brute_force(np.asarray(model.init), np.asarray(model.trans), log_dur, log_em)

    @jax.jit
    def everything(model, x):
        return (
            hsmm.duration_log_pmf(model.dur_mean, model.dur_std, d_max),
            hsmm.log_likelihood(model, x, d_max),
            hsmm.forward(model, x, d_max),
            hsmm.posteriors(model, x, d_max),
            hsmm.viterbi(model, x, d_max),
            hsmm.e_step(model.init, model.trans, jnp.asarray(log_dur), jnp.asarray(log_em), 6),
            hsmm.forward_log_emission(model.init, model.trans, jnp.asarray(log_dur), hsmm.log_emission(model, x)),
        )

    ld, ll, (alpha, ll2), post, (states, lp), st, (alpha3, ll3) = everything(model, x)
    np.testing.assert_allclose(alpha3, alpha, atol=1e-12)
    np.testing.assert_allclose(ll3, ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(ld, log_dur, atol=1e-12)
    np.testing.assert_allclose(ll, ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(ll2, ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(alpha.sum(1), 1.0, atol=1e-12)
    np.testing.assert_allclose(post.gamma, ref["gamma"], atol=1e-10)
    np.testing.assert_allclose(lp, ref["viterbi_lp"], rtol=1e-10)
    # e_step on the same log-emission matrix is the same computation
    np.testing.assert_allclose(st.dur_counts, ref["dur"], atol=1e-10)
    np.testing.assert_allclose(st.loglik, ref["loglik"], rtol=1e-10)


def test_jit_vmap_grad_consistency():
    model = small_model()
    d_max = 3
    xs = jnp.asarray(np.random.default_rng(2).normal(size=(4, 6, 2)))
    single = np.array([_ll(model, x, d_max) for x in xs])
    np.testing.assert_allclose(_ll_batch(model, xs, d_max), single, rtol=1e-12)
    np.testing.assert_allclose(hsmm.log_likelihood(model, xs[1], d_max), single[1], rtol=1e-12)

    f = jax.jit(lambda means: hsmm.log_likelihood(model._replace(means=means), xs[0], d_max))
    g = jax.jit(jax.grad(f))(model.means)
    assert np.all(np.isfinite(g))
    eps = 1e-6
    fd = np.zeros(model.means.shape)
    for idx in np.ndindex(*model.means.shape):
        e = np.zeros(model.means.shape)
        e[idx] = eps
        fd[idx] = (f(model.means + e) - f(model.means - e)) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


def test_grad_finite_with_structural_zeros_float32():
    """Left-to-right zeros in init/trans must not produce NaN gradients (or values) in float32."""
    k, d_max = 3, 3
    model = small_model(k)
    trans = np.roll(np.eye(k), 1, axis=1)
    model = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, jnp.float32), model._replace(init=jnp.array([1.0, 0.0, 0.0]), trans=jnp.asarray(trans))
    )
    x = jnp.asarray(np.random.default_rng(3).normal(size=(6, 2)), jnp.float32)
    val, g = jax.jit(jax.value_and_grad(lambda m: hsmm.log_likelihood(model._replace(means=m), x, d_max)))(model.means)
    assert val.dtype == jnp.float32
    assert np.isfinite(val) and np.all(np.isfinite(g))


# ----------------------------------------------------------------------------------------------
# EM

TRUE = hsmm.GaussianHSMM(
    init=jnp.array([1.0, 0.0, 0.0]),
    trans=jnp.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
    means=jnp.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]]),
    covs=jnp.tile(0.1 * jnp.eye(2), (3, 1, 1)),
    dur_mean=jnp.array([5.0, 8.0, 6.0]),
    dur_std=jnp.array([1.0, 1.5, 1.0]),
)
D_MAX = 14
T_LEN = 40


@pytest.fixture(scope="module")
def sampled():
    keys = jax.random.split(jax.random.PRNGKey(0), 12)
    states, x = jax.jit(jax.vmap(lambda k: hsmm.sample(k, TRUE, T_LEN, D_MAX)))(keys)
    return np.asarray(states), np.asarray(x)


@pytest.fixture(scope="module")
def fitted(sampled):
    _, x = sampled
    return hsmm.fit(jax.random.PRNGKey(1), x, 3, D_MAX, 25, n_restarts=3)


def test_sample_durations(sampled):
    states, _ = sampled
    # Completed segments (not the censored last one) of state 1 have mean about 8.
    runs = []
    for s in states:
        change = np.flatnonzero(np.diff(s)) + 1
        bounds = np.concatenate([[0], change, [len(s)]])
        for a, b in zip(bounds[:-2], bounds[1:-1]):
            if s[a] == 1:
                runs.append(b - a)
    assert abs(np.mean(runs) - 8.0) < 1.0
    assert np.all(states[:, 0] == 0)


def test_em_monotone_and_recovers(fitted):
    model, curve = fitted
    model = jax.tree_util.tree_map(np.asarray, model)
    curve = np.asarray(curve)
    assert np.all(np.isfinite(curve))
    assert np.all(np.diff(curve) >= -1e-8 * np.abs(curve[1:])), np.diff(curve).min()
    np.testing.assert_allclose(np.diagonal(model.trans), 0.0)
    np.testing.assert_allclose(model.trans.sum(1), 1.0, atol=1e-10)
    # Recovered up to a permutation of states; match by means.
    order = [int(np.argmin(np.linalg.norm(model.means - m, axis=1))) for m in np.asarray(TRUE.means)]
    assert sorted(order) == [0, 1, 2]
    np.testing.assert_allclose(model.means[order], TRUE.means, atol=0.2)
    np.testing.assert_allclose(model.dur_mean[order], TRUE.dur_mean, atol=0.8)
    np.testing.assert_allclose(model.dur_std[order], TRUE.dur_std, atol=0.6)
    np.testing.assert_allclose(model.trans[order[0], order[1]], 1.0, atol=0.05)


def test_em_monotone_variable_lengths(sampled):
    _, x = sampled
    lengths = np.array([40, 33, 25, 40, 38, 30, 40, 29, 40, 35, 40, 31])
    model, curve = hsmm.fit(jax.random.PRNGKey(2), x, 3, D_MAX, 25, lengths=lengths, n_restarts=3)
    curve = np.asarray(curve)
    assert np.all(np.diff(curve) >= -1e-8 * np.abs(curve[1:])), np.diff(curve).min()
    # Padding does not matter: garbage beyond the lengths gives the same fit.
    x2 = x.copy()
    for n, ln in enumerate(lengths):
        x2[n, ln:] = 100.0
    model2, curve2 = hsmm.fit(jax.random.PRNGKey(2), x2, 3, D_MAX, 25, lengths=lengths, n_restarts=3)
    np.testing.assert_allclose(curve2, curve, rtol=1e-9)
    np.testing.assert_allclose(model2.means, model.means, atol=1e-8)


def test_kmeans_init_recovers(sampled):
    _, x = sampled
    model, curve = hsmm.fit(jax.random.PRNGKey(3), x, 3, D_MAX, 25, n_restarts=3, init="kmeans")
    model = jax.tree_util.tree_map(np.asarray, model)
    assert np.all(np.diff(np.asarray(curve)) >= -1e-8 * np.abs(np.asarray(curve)[1:]))
    order = [int(np.argmin(np.linalg.norm(model.means - m, axis=1))) for m in np.asarray(TRUE.means)]
    assert sorted(order) == [0, 1, 2]
    np.testing.assert_allclose(model.means[order], TRUE.means, atol=0.2)
    np.testing.assert_allclose(model.dur_mean[order], TRUE.dur_mean, atol=0.8)


def test_m_step_dynamics_fallbacks():
    k, d_max = 3, 5
    stats = hsmm.HSMMStats(
        gamma=jnp.zeros((4, k)),
        trans_counts=jnp.zeros((k, k)),
        dur_counts=jnp.zeros((k, d_max)).at[0, 2].set(3.0),
        init_counts=jnp.zeros(k),
        loglik=jnp.zeros(()),
    )
    m_step = jax.jit(hsmm.m_step_dynamics, static_argnums=1)
    init, trans, mean, std = m_step(stats, d_max, 0.5)
    np.testing.assert_allclose(init, 1 / 3)
    np.testing.assert_allclose(trans, (1 - np.eye(3)) / 2)
    np.testing.assert_allclose(mean[0], 3.0)
    np.testing.assert_allclose(std[0], 0.5)  # zero spread, floored
    assert np.all(np.isfinite(mean)) and np.all(std > 0)
    # Moment matching on counts
    counts = jnp.array([[1.0, 2.0, 1.0, 0.0, 0.0]] * 3)
    _, _, mean, std = m_step(stats._replace(dur_counts=counts), d_max, 0.1)
    np.testing.assert_allclose(mean, 2.0)
    np.testing.assert_allclose(std, np.sqrt(0.5))


def test_degenerate_data_finite():
    """A single, constant demonstration (float32, and K = 1 in float64) gives a finite model."""
    const = np.ones((1, 20, 2))
    model, curve = hsmm.fit(jax.random.PRNGKey(0), const.astype(np.float32), 3, 10, 5, n_restarts=2)
    for leaf in model:
        assert leaf.dtype == jnp.float32
        assert np.all(np.isfinite(leaf))
    assert np.all(np.isfinite(curve))
    np.testing.assert_allclose(np.diagonal(model.trans), 0.0)
    one_state, curve1 = hsmm.fit(jax.random.PRNGKey(0), const, 1, 10, 3, n_restarts=1)
    assert np.all(np.isfinite(curve1))
    np.testing.assert_allclose(one_state.trans, [[1.0]])


def test_validation_errors():
    good = np.zeros((2, 10, 2))
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="data"):
        hsmm.fit(key, np.zeros((10, 2)), 2, 5, 3)
    bad = good.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="data"):
        hsmm.fit(key, bad, 2, 5, 3)
    with pytest.raises(ValueError, match="n_states"):
        hsmm.fit(key, good, 0, 5, 3)
    with pytest.raises(ValueError, match="max_duration"):
        hsmm.fit(key, good, 2, 0, 3)
    with pytest.raises(ValueError, match="n_iter"):
        hsmm.fit(key, good, 2, 5, 0)
    with pytest.raises(ValueError, match="lengths"):
        hsmm.fit(key, good, 2, 5, 3, lengths=[10, 11])
    with pytest.raises(ValueError, match="lengths"):
        hsmm.fit(key, good, 2, 5, 3, lengths=[10])
    with pytest.raises(ValueError, match="init"):
        hsmm.fit(key, good, 2, 5, 3, init="random")
    with pytest.raises(ValueError, match="min_dur_std"):
        hsmm.fit(key, good, 2, 5, 3, min_dur_std=0.0)
    with pytest.raises(ValueError, match="x"):
        hsmm.log_likelihood(TRUE, np.zeros((5, 3)), 5)
    with pytest.raises(ValueError, match="max_duration"):
        hsmm.log_likelihood(TRUE, np.zeros((5, 2)), 0)
    hsmm.validate_model(TRUE)
    with pytest.raises(ValueError, match="model.covs"):
        hsmm.validate_model(TRUE._replace(covs=TRUE.covs.at[0].set(-jnp.eye(2))))
    with pytest.raises(ValueError, match="model.trans"):
        hsmm.validate_model(TRUE._replace(trans=jnp.full((3, 3), 1 / 3)))
    with pytest.raises(ValueError, match="model.dur_std"):
        hsmm.validate_model(TRUE._replace(dur_std=-TRUE.dur_std))
    with pytest.raises(ValueError, match="model.init"):
        hsmm.validate_model(TRUE._replace(init=jnp.ones(2) / 2))


def test_predict_side_refuses_bad_input():
    x = np.zeros((8, 2))
    with pytest.raises(ValueError, match="x: contains non-finite"):
        hsmm.log_likelihood(TRUE, np.full((8, 2), np.nan), 5)
    with pytest.raises(ValueError, match=r"x: expected shape \(T, 2\) with T >= 1"):
        hsmm.forward(TRUE, np.zeros((0, 2)), 5)
    for length in (0, -2, 9):
        with pytest.raises(ValueError, match=r"length: expected an integer in 1\.\.8"):
            hsmm.log_likelihood(TRUE, x, 5, length)
    with pytest.raises(ValueError, match="model.trans: expected probabilities that sum to 1"):
        hsmm.log_likelihood(TRUE._replace(trans=TRUE.trans * 0.5), x, 5)
    with pytest.raises(ValueError, match="model.covs: expected positive-definite"):
        hsmm.backward(TRUE._replace(covs=-TRUE.covs), x, 5)
    with pytest.raises(ValueError, match="model.dur_mean: contains non-finite"):
        hsmm.viterbi(TRUE._replace(dur_mean=TRUE.dur_mean.at[0].set(jnp.nan)), x, 5)
    with pytest.raises(ValueError, match="model.dur_std: contains non-finite"):
        hsmm.posteriors(TRUE._replace(dur_std=TRUE.dur_std.at[1].set(jnp.nan)), x, 5)
    with pytest.raises(ValueError, match="T: expected an integer >= 1, got 0"):
        hsmm.sample(jax.random.key(0), TRUE, 0, 5)


def test_public_functions_compile_once_per_shape():
    rng = np.random.default_rng(4)
    xs = [rng.normal(size=(9, 2)) for _ in range(3)]
    lls = assert_compiles_once(hsmm.log_likelihood, *[(TRUE, x, 6) for x in xs])
    assert len(set(map(float, lls))) == 3
    assert_compiles_once(hsmm.forward, *[(TRUE, xs[0], 6, n) for n in (9, 4, 1)])
    other = TRUE._replace(dur_mean=TRUE.dur_mean + 0.5)
    assert_compiles_once(hsmm.backward, (TRUE, xs[0], 6), (other, xs[1], 6))


# ----------------------------------------------------------------------------------------------
# Real data: one HSMM per handwritten letter classifies held-out demonstrations.

LETTERS = ("A", "C", "E", "M", "S", "Z")


def test_letters_classification():
    path = Path(jaxtele.__file__).parent / "data" / "letters2d.npz"
    raw = np.load(path)
    data = np.stack([raw[f"{c}_pos"][:10, ::4] for c in LETTERS])  # (L, 10, 50, 2)
    train = data[:, :7]
    test = [raw[f"{c}_pos"][7:, ::4] for c in LETTERS]  # every held-out demonstration (3 to 8)
    n_states, d_max = 6, 20
    lengths = np.full((7,), 50, np.int32)

    @jax.jit
    def fit_all(keys, train):
        one = lambda k, x: hsmm.fit_core(
            k, x, jnp.asarray(lengths), 1e-4, 1.0, 0.8, n_states=n_states, max_duration=d_max, n_iter=15, n_restarts=2
        )
        return jax.vmap(one)(keys, train)

    models, curves = fit_all(jax.random.split(jax.random.PRNGKey(0), len(LETTERS)), jnp.asarray(train))
    assert np.all(np.isfinite(curves))
    score = jax.vmap(jax.vmap(hsmm.log_likelihood, in_axes=(None, 0, None)), in_axes=(0, None, None))
    flat_test = jnp.asarray(np.concatenate(test))
    ll = jax.jit(score, static_argnums=2)(models, flat_test, d_max)  # (models, demos)
    pred = np.argmax(np.asarray(ll), axis=0)
    truth = np.concatenate([np.full(len(t), i) for i, t in enumerate(test)])
    assert np.mean(pred == truth) >= 0.9, (pred, truth)


# ----------------------------------------------------------------------------------------------
# The pieces of the fit that the TP-HSMM shares


def test_absolute_reg_is_reg_times_the_mean_variance_of_the_valid_steps():
    rng = np.random.default_rng(4)
    data = rng.normal(size=(3, 7, 2)) * np.array([1.0, 3.0])
    lengths = np.array([7, 4, 2])
    padded = data.copy()
    for n, ln in enumerate(lengths):
        padded[n, ln:] = 1e6  # padding must not enter the scale
    valid = np.concatenate([data[n, :ln] for n, ln in enumerate(lengths)])
    want = 0.01 * np.mean(np.var(valid, axis=0))  # population variance per dimension, float64
    got = hsmm.absolute_reg(jnp.asarray(padded), jnp.asarray(lengths), 0.01)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_summed_e_step_sums_the_per_sequence_posteriors():
    rng = np.random.default_rng(5)
    lengths = np.array([9, 6, 4])
    x = rng.normal(size=(3, 9, 2))
    log_em = jnp.stack([hsmm.log_emission(TRUE, x[n]) for n in range(3)])
    (summed, gamma), ll = hsmm.summed_e_step(TRUE, log_em, jnp.asarray(lengths), 6)
    one = [hsmm.posteriors(TRUE, x[n], 6, lengths[n]) for n in range(3)]
    for field in ("trans_counts", "dur_counts", "init_counts"):
        want = np.sum([np.asarray(getattr(s, field)) for s in one], axis=0)
        np.testing.assert_allclose(getattr(summed, field), want, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gamma, np.stack([s.gamma for s in one]), atol=1e-12)
    # the total log-likelihood by the forward pass alone, a second route
    want_ll = sum(float(hsmm.log_likelihood(TRUE, x[n], 6, lengths[n])) for n in range(3))
    np.testing.assert_allclose(ll, want_ll, rtol=1e-10)
    np.testing.assert_allclose(summed.loglik, want_ll, rtol=1e-10)


def test_check_fit_args_keeps_each_setting_in_its_place():
    x = np.random.default_rng(6).normal(size=(2, 10, 2))
    c = hsmm.check_fit_args(x, 3, 8, 5, None, (2, 1e-3, 1.5, 0.25))
    assert c.settings == (1e-3, 1.5, 0.25)  # (reg, min_dur_std, jitter), fit_core's order
    assert c.static == {"n_states": 3, "max_duration": 8, "n_iter": 5, "n_restarts": 2}
    np.testing.assert_array_equal(c.args.lengths, [10, 10])
    for settings, name in (
        ((0, 1e-3, 1.0, 0.5), "n_restarts"),
        ((2, 0.0, 1.0, 0.5), "reg"),
        ((2, 1e-3, 0.0, 0.5), "min_dur_std"),
        ((2, 1e-3, 1.0, -0.5), "jitter"),
    ):
        with pytest.raises(ValueError, match=name):
            hsmm.check_fit_args(x, 3, 8, 5, None, settings)


def test_fit_restarts_hands_each_restart_its_key_and_jitter_and_keeps_the_best():
    from jaxtele.core import _em

    keys = np.asarray(jax.random.split(jax.random.PRNGKey(3), 3))

    def spec(target):
        # params: (the restart's jitter, its key as floats); the log-likelihood peaks at target
        init = lambda r: (r[1], r[0].astype(jnp.float64))
        score = lambda p: -((p[0] - target) ** 2)
        return _em.EMModel(init=init, e_step=lambda p: (None, score(p)), m_step=lambda p, _: p, log_likelihood=score)

    # restart 0 has jitter 0, restarts 1 and 2 the given one (a tie goes to the first)
    for target, best in ((0.0, 0), (0.9, 1)):
        (jit_r, key_r), curve = hsmm.fit_restarts(spec(target), jax.random.PRNGKey(3), 0.9, jnp.float64, 3, 2)
        assert float(jit_r) == [0.0, 0.9][best]
        np.testing.assert_array_equal(key_r, keys[best])
        np.testing.assert_array_equal(curve, [0.0, 0.0])
