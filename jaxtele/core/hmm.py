"""Gaussian hidden Markov model: likelihood, smoothing, Viterbi, sampling and Baum-Welch EM.

A second emission model, ``GMMHMM``, has a Gaussian mixture per state (paper 003's "Gaussian
mixture emissions"; Rabiner 1989, Sec. IV-D, eqs. 49-54 for its Baum-Welch re-estimation):
``gmm_log_emission``, ``gmm_log_likelihood`` and ``fit_gmm`` on the same kernels and EM engine.

The recursions live in ``jaxtele.kernels.hmm`` (log space, on a log-emission matrix); this module
adds the Gaussian emissions and the fit. ``fit`` runs the whole EM loop inside one jitted function
(``fit_core``, on the EM engine ``jaxtele.core._em.fit``, to which this module supplies its E-step
statistics and M-step): the E-step batched over demonstrations (on the kernels' trailing batch
axis, which vectorises better on CPU than vmap; see ``jaxtele.kernels.hmm``), random restarts
vmapped over k-means seeds, and the restart with the best final log-likelihood returned.

Every public function validates its arguments in Python (values only when they are concrete,
not while traced by jit / vmap) and then calls a cached jitted core, so a loop over models and
sequences compiles once per shape; a model made of JAX arrays is validated once.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import solve_triangular
from jax.typing import ArrayLike

from jaxtele.core import _em, _validate, checkpoint, gaussian
from jaxtele.core._validate import boundary_jit
from jaxtele.core.cluster import kmeans
from jaxtele.core.numerics import safe_log
from jaxtele.kernels import hmm as _k

__all__ = [
    "GaussianHMM",
    "log_emission",
    "log_likelihood",
    "forward",
    "posteriors",
    "viterbi",
    "sample",
    "check_model",
    "fit",
    "fit_core",
    "GMMHMM",
    "gmm_log_emission",
    "gmm_log_likelihood",
    "fit_gmm",
    "fit_gmm_core",
]

# Expected-count floor of the M-step: keeps every row of trans (and init) strictly positive, so no
# state becomes unreachable for good; small enough not to move the likelihood measurably.
_COUNT_FLOOR = 1e-10
_KMEANS_ITERS = 20
_INITS = ("kmeans", "time")


class GaussianHMM(NamedTuple):
    """init: (K,) P(z_0); trans: (K, K) P(z_{t+1}=j | z_t=i) at [i, j]; means: (K, D);
    covs: (K, D, D). Probabilities, not logs."""

    init: jax.Array
    trans: jax.Array
    means: jax.Array
    covs: jax.Array


checkpoint.register(
    GaussianHMM,
    shapes={"init": ("K",), "trans": ("K", "K"), "means": ("K", "D"), "covs": ("K", "D", "D")},
    spd=("covs",),
    probabilities=("init", "trans"),
)


def _log_emission(means, covs, x):
    """log N(x; means_k, covs_k) for x (..., D): (..., K).

    One Cholesky factor per state, applied as its triangular inverse to the centred points (a
    batched matmul, about twice as fast on CPU as a triangular solve per point).
    """
    d = x.shape[-1]
    chol = jnp.linalg.cholesky(covs)
    eye = jnp.eye(d, dtype=covs.dtype)
    chol_inv = jax.vmap(lambda c: solve_triangular(c, eye, lower=True))(chol)
    z = jnp.einsum("kij,...kj->...ki", chol_inv, x[..., None, :] - means)
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    return -0.5 * (jnp.sum(z * z, axis=-1) + log_det + d * math.log(2.0 * math.pi))


def check_model(model: GaussianHMM, name: str = "model") -> GaussianHMM:
    """Check a concrete model: shapes, finite values, init and every transition row summing to 1,
    SPD covariances (the rules it is registered with in ``jaxtele.core.checkpoint``); ValueError naming
    the field. Returns the model unchanged."""
    if not isinstance(model, GaussianHMM):
        raise ValueError(f"{name}: expected a jaxtele.core.hmm.GaussianHMM, got {type(model).__name__}")
    checkpoint.check(model, name)
    return model


def _as_model(model):
    if all(isinstance(a, jax.Array) for a in model):
        return model
    return type(model)(*(_validate.as_array(a) for a in model))


def _prepare(model, x, length=None, x_values=True):
    """Validate a call on one sequence (values only when concrete; x's only with x_values) and
    make its arguments arrays."""
    if _validate.is_concrete(model):
        _validate.once(check_model, model)
    _validate.sequence("x", x, jnp.shape(model.means)[-1], values=x_values)
    _validate.length("length", length, jnp.shape(x)[0])
    length = None if length is None else jnp.asarray(length)
    return _as_model(model), _validate.as_array(x), length


@boundary_jit
def _log_emission_core(model, x):
    return _log_emission(model.means, model.covs, x)


def log_emission(model: GaussianHMM, x: ArrayLike) -> jax.Array:
    """log N(x_t; means_k, covs_k) at [t, k]. x: (T, D). Returns (T, K)."""
    model, x, _ = _prepare(model, x)
    return _log_emission_core(model, x)


def _logs(model):
    return safe_log(model.init), safe_log(model.trans)


@boundary_jit
def _forward(model, x, length):
    li, lt = _logs(model)
    log_alpha, ll = _k.forward(li, lt, _log_emission(model.means, model.covs, x), length)
    return jnp.exp(log_alpha), ll


@boundary_jit
def _posteriors(model, x, length):
    li, lt = _logs(model)
    return _k.posteriors(li, lt, _log_emission(model.means, model.covs, x), length)


@boundary_jit
def _viterbi(model, x, length):
    li, lt = _logs(model)
    return _k.viterbi(li, lt, _log_emission(model.means, model.covs, x), length)


@boundary_jit
def _log_likelihood(model, x, length):
    # forward's own core without alpha (T, K): no exp and no output buffer for a scalar.
    return _forward(model, x, length)[1]


def log_likelihood(model: GaussianHMM, x: ArrayLike, length: ArrayLike | None = None) -> jax.Array:
    """log p(x_0..x_{length-1}) under the model. x: (T, D); length: () valid steps in 1..T
    (None: T). Returns ()."""
    if length is not None:
        return _log_likelihood(*_prepare(model, x, length))
    # Without padding every row of x enters the likelihood, and a NaN or inf in x makes it
    # non-finite: x's values are looked at only then (one scalar fetched instead of x copied and
    # scanned, most of a later call's cost at T = 60; the 2x of an explicit jit in BENCHMARKS.md).
    out = _log_likelihood(*_prepare(model, x, None, x_values=False))
    if _validate.is_concrete(model, x) and not _validate.all_finite(np.asarray(out)):
        _validate.sequence("x", x, jnp.shape(model.means)[-1])
    return out


def forward(model: GaussianHMM, x: ArrayLike, length: ArrayLike | None = None) -> tuple[jax.Array, jax.Array]:
    """Returns alpha (T, K) with alpha[t, k] = P(z_t = k | x_0..x_t) and loglik ()."""
    return _forward(*_prepare(model, x, length))


def posteriors(
    model: GaussianHMM, x: ArrayLike, length: ArrayLike | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Returns gamma (T, K) state posteriors (0 on padding), xi_sum (K, K) expected transition
    counts and loglik (). x: (T, D)."""
    return _posteriors(*_prepare(model, x, length))


def viterbi(model: GaussianHMM, x: ArrayLike, length: ArrayLike | None = None) -> tuple[jax.Array, jax.Array]:
    """Returns the most likely path (T,) int32 (repeating the last valid state on padding) and its
    joint log-probability ()."""
    return _viterbi(*_prepare(model, x, length))


@partial(boundary_jit, static_argnames=("T",))
def _sample(key, model, T):
    k_z0, k_z, k_x = jax.random.split(key, 3)
    li, lt = _logs(model)
    z0 = jax.random.categorical(k_z0, li).astype(jnp.int32)

    def step(z, k):
        nz = jax.random.categorical(k, lt[z]).astype(jnp.int32)
        return nz, nz

    _, rest = jax.lax.scan(step, z0, jax.random.split(k_z, T - 1))
    states = jnp.concatenate([z0[None], rest])
    chol = jnp.linalg.cholesky(model.covs)
    eps = jax.random.normal(k_x, (T, model.means.shape[-1]), model.means.dtype)
    x = model.means[states] + jnp.einsum("tij,tj->ti", chol[states], eps)
    return states, x


def sample(key: jax.Array, model: GaussianHMM, T: int) -> tuple[jax.Array, jax.Array]:
    """Draw a sequence. T: static int >= 1. Returns states (T,) int32 and x (T, D)."""
    T = _validate.positive_int("T", T)
    if _validate.is_concrete(model):
        _validate.once(check_model, model)
    return _sample(key, _as_model(model), T)


# ----------------------------------------------------------------------------------------------
# Baum-Welch


def _counts_to_params(labels, mask, k):
    """init and trans from hard labels (N, T): counts plus one pseudo-count per cell."""
    onehot = jax.nn.one_hot(labels, k, dtype=jnp.result_type(float)) * mask[..., None]
    init = jnp.sum(onehot[:, 0], axis=0) + 1.0
    pairs = jnp.einsum("nti,ntj->ij", onehot[:, :-1], onehot[:, 1:])
    trans = pairs + 1.0
    return init / jnp.sum(init), trans / jnp.sum(trans, axis=1, keepdims=True)


def _initial_model(key, data, lengths, mask, k, init, reg_abs, gcov):
    """Initial parameters for data centred on its mean (an empty cluster's mean is 0)."""
    n, t_max, d = data.shape
    flat = data.reshape(-1, d)
    w = mask.reshape(-1).astype(data.dtype)
    if init == "kmeans":
        _, labels = kmeans(key, flat, k, _KMEANS_ITERS, weights=w)
        labels = labels.reshape(n, t_max)
    else:  # "time": equal time segments per demonstration
        t = jnp.arange(t_max)[None, :]
        labels = jnp.minimum((t * k) // lengths[:, None], k - 1).astype(jnp.int32)
    resp = jax.nn.one_hot(labels.reshape(-1), k, dtype=data.dtype) * w[:, None]
    count = jnp.sum(resp, axis=0)
    means = (resp.T @ flat) / jnp.where(count > 0, count, 1.0)[:, None]
    means = jnp.where((count > 0)[:, None], means, 0.0)
    # The global covariance for every state: robust for clusters of one point, and the first
    # E-step sharpens it.
    covs = jnp.broadcast_to(gaussian.regularize(gcov, reg_abs), (k, d, d))
    pi, a = _counts_to_params(labels, mask, k)
    return GaussianHMM(pi.astype(data.dtype), a.astype(data.dtype), means, covs)


# The E-step runs the kernels with the demonstrations on a trailing batch axis (T, K, N) rather
# than under vmap: the reductions over states then vectorise across demonstrations, about twice
# as fast on CPU. data_tn is the data as (T, N, D).


def _batch_emission(model, data_tn):
    """(T, K, N) log-emissions of data_tn (T, N, D).

    z = L^-1 x - L^-1 mu as one (T N, D) x (D, K D) matmul. Unlike ``log_emission`` this does not
    centre x on each mean first, so it is meant for data centred on its global mean (as ``fit``
    does), where that loses nothing.
    """
    t_max, n, d = data_tn.shape
    k = model.means.shape[0]
    chol = jnp.linalg.cholesky(model.covs)
    eye = jnp.eye(d, dtype=model.covs.dtype)
    chol_inv = jax.vmap(lambda c: solve_triangular(c, eye, lower=True))(chol)
    z = (data_tn.reshape(-1, d) @ chol_inv.reshape(k * d, d).T).reshape(t_max, n, k, d)
    z = z - jnp.einsum("kij,kj->ki", chol_inv, model.means)
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    log_e = -0.5 * (jnp.sum(z * z, axis=-1) + log_det + d * math.log(2.0 * math.pi))
    return jnp.swapaxes(log_e, 1, 2)


def _e_step(model, data_tn, lengths):
    """Sufficient statistics (gamma (T, K, N), xi_sum (K, K, N)) and the total log-likelihood ()."""
    li, lt = _logs(model)
    gamma, xi_sum, ll = _k.posteriors(li, lt, _batch_emission(model, data_tn), lengths)
    return (gamma, xi_sum), jnp.sum(ll)


def _total_loglik(model, data_tn, lengths):
    li, lt = _logs(model)
    return jnp.sum(_k.forward(li, lt, _batch_emission(model, data_tn), lengths)[1])


def _m_step(model, stats, data_tn, reg_abs):
    gamma, xi_sum = stats
    t_max, k, n = gamma.shape
    d = data_tn.shape[-1]
    init = jnp.sum(gamma[0], axis=1) + _COUNT_FLOOR
    trans = jnp.sum(xi_sum, axis=2) + _COUNT_FLOOR
    flat = data_tn.reshape(-1, d)
    g = jnp.swapaxes(gamma, 1, 2).reshape(-1, k)  # rows in (t, n) order, as flat
    means, covs = jax.vmap(gaussian.weighted_mean_cov, in_axes=(None, 1, None))(flat, g, reg_abs)
    # A state no point is assigned to keeps its Gaussian rather than collapsing to N(0, reg I).
    alive = jnp.sum(g, axis=0) > jnp.finfo(data_tn.dtype).tiny
    return GaussianHMM(
        init / jnp.sum(init),
        trans / jnp.sum(trans, axis=1, keepdims=True),
        jnp.where(alive[:, None], means, model.means),
        jnp.where(alive[:, None, None], covs, model.covs),
    )


def _centred(data, lengths, reg):
    """(data (N, T, D) centred on the mean of its valid steps, the same (T, N, D), mask (N, T),
    that mean (D,), the data's covariance (D, D), the absolute regularisation ()). EM runs on the
    centred data: float32 keeps its resolution for data far from the origin, and the E-step can use
    the cheaper emission form of _batch_emission."""
    t_max, d = data.shape[1:]
    mask = jnp.arange(t_max)[None, :] < lengths[:, None]
    gmean, gcov, scale = gaussian.data_scale(data.reshape(-1, d), mask.reshape(-1).astype(data.dtype))
    data = data - gmean
    return data, jnp.swapaxes(data, 0, 1), mask, gmean, gcov, reg * scale


@partial(jax.jit, static_argnames=("n_states", "n_iter", "n_restarts", "init", "n_mix"))
def fit_core(
    key: jax.Array,
    data: jax.Array,
    lengths: jax.Array,
    reg: float,
    *,
    n_states: int,
    n_iter: int,
    n_restarts: int,
    init: str = "kmeans",
    n_mix: int | None = None,
) -> tuple[GaussianHMM | GMMHMM, jax.Array]:
    """``fit`` (n_mix None) or ``fit_gmm`` (n_mix Gaussians a state) without validation, for use
    under jit / vmap (e.g. one model per class at once).

    data: (N, T, D) floating; lengths: (N,) int; reg: () relative regularisation (as in ``fit``).
    Returns (GaussianHMM, or GMMHMM when n_mix is set; loglik_per_iter (n_iter,)).
    """
    data, data_tn, mask, gmean, gcov, reg_abs = _centred(data, lengths, reg)
    if n_mix is None:
        initial = lambda k: _initial_model(k, data, lengths, mask, n_states, init, reg_abs, gcov)
        e_step, m_step, total = _e_step, _m_step, _total_loglik
    else:
        initial = lambda k: _gmm_initial_model(k, data, lengths, mask, n_states, init, reg_abs, gcov, n_mix)
        e_step, m_step, total = _gmm_e_step, _gmm_m_step, _gmm_total_loglik
    spec = _em.EMModel(
        init=initial,
        e_step=lambda m: e_step(m, data_tn, lengths),
        m_step=lambda m, stats: m_step(m, stats, data_tn, reg_abs),
        log_likelihood=lambda m: total(m, data_tn, lengths),
    )
    # EM ran on the centred data (see _centred): move the means back
    model, curve, _ = _em.fit(spec, jax.random.split(key, n_restarts), n_iter)
    return model._replace(means=model.means + gmean), curve


def _fit_checked(key, data, n_states, n_iter, lengths, n_restarts, reg, init, n_mix=None):
    """The argument checks of ``fit`` and ``fit_gmm`` (n_mix checked by the caller), then ``fit_core``."""
    a = _em.check_fit_args(data, n_states, n_iter, lengths, n_restarts, reg)
    if init not in _INITS:
        raise ValueError(f"init: expected one of {_INITS}, got {init!r}")
    x = _em.as_float(a.data)
    reg = jnp.asarray(a.reg, x.dtype)
    static = {"n_states": a.n_states, "n_iter": a.n_iter, "n_restarts": a.n_restarts, "init": init, "n_mix": n_mix}
    return fit_core(key, x, jnp.asarray(a.lengths), reg, **static)


def fit(
    key: jax.Array,
    data: ArrayLike,
    n_states: int,
    n_iter: int,
    lengths: ArrayLike | None = None,
    *,
    n_restarts: int = 4,
    reg: float = 1e-6,
    init: str = "kmeans",
) -> tuple[GaussianHMM, jax.Array]:
    """Fit a Gaussian HMM (full covariances) by Baum-Welch EM.

    key: a jax.random key; data: (N, T, D) demonstrations, padded to a common T; lengths: (N,)
    valid steps per demonstration, in 1..T (None: all T). n_restarts: random restarts run in
    parallel (vmapped), each seeded by its own k-means++ draw; the one with the highest final
    log-likelihood is returned. reg: relative covariance regularisation, reg * s is added to every
    covariance diagonal where s is the mean per-dimension variance of the data (floored for
    constant data). init: "kmeans" (k-means on all points; init and trans from the label
    sequence) or "time" (equal time segments per demonstration; deterministic, so restarts agree).

    Returns (model, loglik_per_iter (n_iter,)): entry i is the total log-likelihood of the
    parameters entering iteration i, so the curve is non-decreasing; the model is the one after
    the last M-step. Raises ValueError naming the bad argument.
    """
    return _fit_checked(key, data, n_states, n_iter, lengths, n_restarts, reg, init)


# ----------------------------------------------------------------------------------------------
# Gaussian-mixture emissions


class GMMHMM(NamedTuple):
    """An HMM whose state k emits the mixture sum_m weights[k, m] N(means[k, m], covs[k, m]).
    init: (K,); trans: (K, K) at [i, j] = P(z_{t+1}=j | z_t=i); weights: (K, M); means: (K, M, D);
    covs: (K, M, D, D). Probabilities, not logs. M = 1 is a ``GaussianHMM``."""

    init: jax.Array
    trans: jax.Array
    weights: jax.Array
    means: jax.Array
    covs: jax.Array


checkpoint.register(
    GMMHMM,
    shapes={
        "init": ("K",),
        "trans": ("K", "K"),
        "weights": ("K", "M"),
        "means": ("K", "M", "D"),
        "covs": ("K", "M", "D", "D"),
    },
    spd=("covs",),
    probabilities=("init", "trans", "weights"),
)


def _gmm_component_log_emission(model, x):
    """log w_km + log N(x; means_km, covs_km) for x (..., D): (..., K, M)."""
    K, M, D = model.means.shape
    comp = _log_emission(model.means.reshape(K * M, D), model.covs.reshape(K * M, D, D), x)
    return comp.reshape(comp.shape[:-1] + (K, M)) + safe_log(model.weights)


def _gmm_log_emission(model, x):
    return jax.nn.logsumexp(_gmm_component_log_emission(model, x), axis=-1)


def _prepare_gmm(model, x, length=None):
    if _validate.is_concrete(model):
        if not isinstance(model, GMMHMM):
            raise ValueError(f"model: expected a jaxtele.core.hmm.GMMHMM, got {type(model).__name__}")
        _validate.once(checkpoint.check, model, "model")
    _validate.sequence("x", x, jnp.shape(model.means)[-1])
    _validate.length("length", length, jnp.shape(x)[0])
    length = None if length is None else jnp.asarray(length)
    return _as_model(model), _validate.as_array(x), length


@boundary_jit
def _gmm_log_emission_core(model, x):
    return _gmm_log_emission(model, x)


@boundary_jit
def _gmm_log_likelihood(model, x, length):
    li, lt = _logs(model)
    return _k.forward(li, lt, _gmm_log_emission(model, x), length)[1]


def gmm_log_emission(model: GMMHMM, x: ArrayLike) -> jax.Array:
    """log sum_m w_km N(x_t; means_km, covs_km) at [t, k]. x: (T, D). Returns (T, K)."""
    model, x, _ = _prepare_gmm(model, x)
    return _gmm_log_emission_core(model, x)


def gmm_log_likelihood(model: GMMHMM, x: ArrayLike, length: ArrayLike | None = None) -> jax.Array:
    """log p(x_0..x_{length-1}) under the mixture-emission model. x: (T, D); length: () in 1..T
    (None: T). Returns ()."""
    return _gmm_log_likelihood(*_prepare_gmm(model, x, length))


def _gmm_initial_model(key, data, lengths, mask, k, init, reg_abs, gcov, n_mix):
    """The Gaussian initial model of ``fit`` with each state's mean split into n_mix components,
    jittered by half the data's standard deviation per dimension (so EM can pull them apart)."""
    k_init, k_jit = jax.random.split(key)
    base = _initial_model(k_init, data, lengths, mask, k, init, reg_abs, gcov)
    d = data.shape[-1]
    sd = jnp.sqrt(jnp.diagonal(gcov))
    jitter = 0.5 * sd * jax.random.normal(k_jit, (k, n_mix, d), data.dtype)
    means = base.means[:, None, :] + jnp.where(n_mix > 1, jitter, 0.0)
    covs = jnp.broadcast_to(base.covs[:, None], (k, n_mix, d, d))
    weights = jnp.full((k, n_mix), 1.0 / n_mix, data.dtype)
    return GMMHMM(base.init, base.trans, weights, means, covs)


def _gmm_e_step(model, data_tn, lengths):
    """Statistics (gamma (T, K, N), component responsibilities (T, N, K, M), xi_sum (K, K, N))
    and the total log-likelihood ()."""
    li, lt = _logs(model)
    comp = _gmm_component_log_emission(model, data_tn)  # (T, N, K, M)
    log_e = jax.nn.logsumexp(comp, axis=-1)  # (T, N, K)
    gamma, xi_sum, ll = _k.posteriors(li, lt, jnp.swapaxes(log_e, 1, 2), lengths)
    within = jnp.exp(comp - log_e[..., None])  # P(m | k, x_t)
    resp = jnp.swapaxes(gamma, 1, 2)[..., None] * within  # (T, N, K, M), 0 on padding
    return (gamma, resp, xi_sum), jnp.sum(ll)


def _gmm_total_loglik(model, data_tn, lengths):
    li, lt = _logs(model)
    log_e = _gmm_log_emission(model, data_tn)
    return jnp.sum(_k.forward(li, lt, jnp.swapaxes(log_e, 1, 2), lengths)[1])


def _gmm_m_step(model, stats, data_tn, reg_abs):
    gamma, resp, xi_sum = stats
    K, M, D = model.means.shape
    init = jnp.sum(gamma[0], axis=1) + _COUNT_FLOOR
    trans = jnp.sum(xi_sum, axis=2) + _COUNT_FLOOR
    flat = data_tn.reshape(-1, D)
    r = resp.reshape(-1, K * M)  # rows in (t, n) order
    means, covs = jax.vmap(gaussian.weighted_mean_cov, in_axes=(None, 1, None))(flat, r, reg_abs)
    count = jnp.sum(r, axis=0).reshape(K, M)
    weights = count + _COUNT_FLOOR
    alive = (count > jnp.finfo(data_tn.dtype).tiny)[..., None]
    return GMMHMM(
        init / jnp.sum(init),
        trans / jnp.sum(trans, axis=1, keepdims=True),
        weights / jnp.sum(weights, axis=1, keepdims=True),
        jnp.where(alive, means.reshape(K, M, D), model.means),
        jnp.where(alive[..., None], covs.reshape(K, M, D, D), model.covs),
    )


def fit_gmm_core(
    key: jax.Array, data: jax.Array, lengths: jax.Array, reg: float, *, n_mix: int, **settings: Any
) -> tuple[GMMHMM, jax.Array]:
    """``fit_gmm`` without validation (under jit / vmap): ``fit_core`` with n_mix Gaussians a
    state; settings: fit_core's n_states, n_iter, n_restarts and init. Returns (GMMHMM,
    loglik_per_iter (n_iter,))."""
    return fit_core(key, data, lengths, reg, n_mix=n_mix, **settings)


def fit_gmm(
    key: jax.Array,
    data: ArrayLike,
    n_states: int,
    n_mix: int,
    n_iter: int,
    lengths: ArrayLike | None = None,
    *,
    n_restarts: int = 4,
    reg: float = 1e-6,
    init: str = "kmeans",
) -> tuple[GMMHMM, jax.Array]:
    """Fit an HMM with n_mix full-covariance Gaussians per state by Baum-Welch EM (Rabiner 1989,
    eqs. 52-54 for the mixture weights, means and covariances). Arguments and returns as ``fit``
    (the initial states as there, each state's mean split into n_mix jittered components, equal
    weights); returns (GMMHMM, loglik_per_iter (n_iter,)), the curve non-decreasing."""
    n_mix = _validate.positive_int("n_mix", n_mix)
    return _fit_checked(key, data, n_states, n_iter, lengths, n_restarts, reg, init, n_mix)
