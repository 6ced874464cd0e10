"""Hidden semi-Markov model with explicit Gaussian state durations (paper 000, eq 13) and
explicit-duration EM.

A state j, once entered, stays for d steps, d in 1..max_duration with
p_j(d) proportional to N(d; dur_mean_j, dur_std_j^2) renormalised over 1..max_duration, then jumps
to i != j with trans[j, i] (zero diagonal). The first segment starts at t = 1; the last one is
right-censored (it may still be running at T), so it contributes P(d >= observed part). The
recursions are in ``jaxtele.kernels.hsmm`` and work on any log-emission matrix; ``e_step``,
``summed_e_step`` and ``m_step_dynamics`` expose them to other models with their own emissions
(the TP-HSMM), which also share this fit's regularisation (``absolute_reg``), restarts
(``fit_restarts``), argument checks (``check_fit_args``) and checkpoint rules
(``register_semi_markov``).

EM re-estimates init, transitions, durations and Gaussian emissions from expected segment
statistics (not from counting Viterbi segments). ``fit`` runs the whole loop in one jitted
function (``fit_core``, on the EM engine ``jaxtele.core._em.fit``, to which this module supplies its
E-step statistics and M-step), the E-step vmapped over demonstrations and the restarts vmapped
over perturbed time-split initialisations, and keeps the best restart.

Every public function validates its arguments in Python (values only when they are concrete)
and then calls a cached jitted core: a loop over models and sequences compiles once per shape.

The censored last segment enters the duration statistics through its posterior over the true
duration, p_j(d | d >= observed part) (the exact E-step of the censored model), so the state that
ends the demonstrations is not biased towards short durations. The duration M-step matches the
moments of the continuous Gaussian rather than maximising the renormalised discrete pmf exactly,
so EM is monotone up to that (tiny, for durations away from 1 and max_duration) mismatch.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _em, _validate, checkpoint, gaussian
from jaxtele.core import hmm as _hmm
from jaxtele.core._validate import boundary_jit
from jaxtele.core.cluster import kmeans
from jaxtele.core.numerics import safe_log
from jaxtele.kernels import hsmm as _k
from jaxtele.kernels.hsmm import HSMMStats

__all__ = [
    "GaussianHSMM",
    "HSMMStats",
    "duration_log_pmf",
    "log_emission",
    "log_likelihood",
    "forward",
    "backward",
    "posteriors",
    "viterbi",
    "sample",
    "e_step",
    "forward_log_emission",
    "m_step_dynamics",
    "m_step_emissions",
    "init_time_split",
    "init_kmeans",
    "restart_jitters",
    "absolute_reg",
    "summed_e_step",
    "fit_restarts",
    "register_semi_markov",
    "CheckedFit",
    "check_fit_args",
    "check_zero_diagonal",
    "validate_model",
    "fit",
    "fit_core",
]

# Transition/initial mass the time-split initialiser leaves off the left-to-right path, so that EM
# can still discover other orders (exact zeros would stay zero forever).
_LEAK = 1e-2


class GaussianHSMM(NamedTuple):
    """init: (K,) P(first state); trans: (K, K) P(next segment j | segment i) at [i, j], zero
    diagonal (K = 1: [[1.]], a renewal); means: (K, D); covs: (K, D, D); dur_mean, dur_std: (K,)
    of the Gaussian duration in steps. Probabilities, not logs."""

    init: jax.Array
    trans: jax.Array
    means: jax.Array
    covs: jax.Array
    dur_mean: jax.Array
    dur_std: jax.Array


def check_zero_diagonal(model: GaussianHSMM, name: str = "model") -> None:
    """Refuse a concrete transition matrix model.trans (K, K) with a non-zero diagonal when K > 1
    (a state is left only when its duration runs out); ValueError naming the field."""
    trans = np.asarray(model.trans)
    if trans.shape[-1] > 1 and np.any(np.abs(np.diagonal(trans, axis1=-2, axis2=-1)) > 0):
        raise ValueError(f"{name}.trans: expected a zero diagonal (a state is left only when its duration runs out)")


def register_semi_markov(cls: type, means: tuple, covs: tuple) -> type:
    """Register an explicit-duration model class with ``jaxtele.core.checkpoint`` under the HSMM's
    rules: fields init (K,), trans (K, K), means, covs, dur_mean (K,), dur_std (K,); init and trans
    rows are distributions, trans has a zero diagonal (``check_zero_diagonal``), covs are SPD and
    dur_std is positive. means, covs: the emission fields' dims (e.g. ("K", "D"), ("K", "D", "D")).
    Returns cls."""
    dims = {"init": ("K",), "trans": ("K", "K"), "means": means, "covs": covs, "dur_mean": ("K",), "dur_std": ("K",)}
    return checkpoint.register(
        cls,
        shapes=dims,
        spd=("covs",),
        probabilities=("init", "trans"),
        positive=("dur_std",),
        check=check_zero_diagonal,
    )


register_semi_markov(GaussianHSMM, ("K", "D"), ("K", "D", "D"))


@partial(boundary_jit, static_argnames=("max_duration",))
def duration_log_pmf(dur_mean: ArrayLike, dur_std: ArrayLike, max_duration: int) -> jax.Array:
    """log p_j(d) for d = 1..max_duration, N(d; dur_mean_j, dur_std_j^2) renormalised over them.

    dur_mean, dur_std: (K,); max_duration: static int. Returns (K, max_duration).
    """
    d = jnp.arange(1, max_duration + 1, dtype=jnp.result_type(dur_mean, float))
    std = jnp.maximum(dur_std, jnp.finfo(d.dtype).tiny ** 0.25)[:, None]
    # The Gaussian's own normaliser cancels in the renormalisation.
    return jax.nn.log_softmax(-0.5 * ((d[None] - dur_mean[:, None]) / std) ** 2, axis=-1)


@boundary_jit
def _log_emission(model, x):
    return _hmm.log_emission(model, x)  # traced here: hmm checks the shapes only


def log_emission(model: GaussianHSMM, x: ArrayLike) -> jax.Array:
    """log N(x_t; means_k, covs_k) at [t, k]. x: (T, D). Returns (T, K)."""
    model, x, _, _ = _prepare(model, x, 1)
    return _log_emission(model, x)


def _prepare(model: GaussianHSMM, x, max_duration, length=None):
    """Validate a call on one sequence (values only when concrete) and make its arguments arrays."""
    if isinstance(max_duration, bool) or not isinstance(max_duration, (int, np.integer)) or max_duration < 1:
        raise ValueError(f"max_duration: expected a static integer >= 1, got {max_duration!r}")
    if _validate.is_concrete(model):
        _validate.once(validate_model, model)
    _validate.sequence("x", x, jnp.shape(model.means)[-1])
    _validate.length("length", length, jnp.shape(x)[0])
    length = None if length is None else jnp.asarray(length)
    return type(model)(*map(_validate.as_array, model)), _validate.as_array(x), int(max_duration), length


def _logs(model: GaussianHSMM, max_duration):
    return (safe_log(model.init), safe_log(model.trans), duration_log_pmf(model.dur_mean, model.dur_std, max_duration))


@partial(boundary_jit, static_argnames=("max_duration",))
def _forward(model, x, max_duration, length):
    li, lt, ld = _logs(model, max_duration)
    out = _k.forward(li, lt, ld, _hmm.log_emission(model, x), length)
    return out.filtered, jnp.sum(out.log_c)


@partial(boundary_jit, static_argnames=("max_duration",))
def _backward(model, x, max_duration, length):
    li, lt, ld = _logs(model, max_duration)
    return _k.backward(li, lt, ld, _hmm.log_emission(model, x), length)


@partial(boundary_jit, static_argnames=("max_duration",))
def _posteriors(model, x, max_duration, length):
    li, lt, ld = _logs(model, max_duration)
    return _k.e_step(li, lt, ld, _hmm.log_emission(model, x), length)


@partial(boundary_jit, static_argnames=("max_duration",))
def _viterbi(model, x, max_duration, length):
    li, lt, ld = _logs(model, max_duration)
    return _k.viterbi(li, lt, ld, _hmm.log_emission(model, x), length)


def forward(
    model: GaussianHSMM, x: ArrayLike, max_duration: int, length: ArrayLike | None = None
) -> tuple[jax.Array, jax.Array]:
    """Filtered marginals and log-likelihood.

    x: (T, D); length: () valid steps in 1..T (None: T). Returns alpha (T, K) with
    alpha[t, i] = P(state at t is i | x_1..x_t) (paper 000 eq 13 takes its argmax; padding rows
    repeat the last valid one) and loglik () = log P(x_1..x_length), last segment censored.
    """
    return _forward(*_prepare(model, x, max_duration, length))


def log_likelihood(model: GaussianHSMM, x: ArrayLike, max_duration: int, length: ArrayLike | None = None) -> jax.Array:
    """log P(x_1..x_length) with a right-censored last segment. x: (T, D). Returns ()."""
    return forward(model, x, max_duration, length)[1]


def backward(model: GaussianHSMM, x: ArrayLike, max_duration: int, length: ArrayLike | None = None) -> jax.Array:
    """Normalised log backward variable (T, K): log P(x_t+1..x_T | a segment of i ends at t),
    minus log P(x_t+1..x_T | x_1..x_t). Row length-1 is 0; padding rows are 0. x: (T, D)."""
    return _backward(*_prepare(model, x, max_duration, length))


def posteriors(model: GaussianHSMM, x: ArrayLike, max_duration: int, length: ArrayLike | None = None) -> HSMMStats:
    """Smoothed statistics of one sequence: HSMMStats(gamma (T, K) P(state at t | x), trans_counts
    (K, K), dur_counts (K, max_duration), init_counts (K,), loglik ()). x: (T, D)."""
    return _posteriors(*_prepare(model, x, max_duration, length))


def viterbi(
    model: GaussianHSMM, x: ArrayLike, max_duration: int, length: ArrayLike | None = None
) -> tuple[jax.Array, jax.Array]:
    """Most likely segmentation. x: (T, D). Returns states (T,) int32 (padding repeats the last
    valid state) and the joint log-probability () of that segmentation with x_1..x_length."""
    return _viterbi(*_prepare(model, x, max_duration, length))


@partial(boundary_jit, static_argnames=("T", "max_duration"))
def _sample(key, model, T, max_duration):
    li, lt, ld = _logs(model, max_duration)
    k_seg, k_x = jax.random.split(key)

    def step(carry, k):
        z, remaining, first = carry
        k_z, k_d = jax.random.split(k)
        nz = jnp.where(first, jax.random.categorical(k_z, li), jax.random.categorical(k_z, lt[z])).astype(jnp.int32)
        z = jnp.where(remaining == 0, nz, z)
        nd = (jax.random.categorical(k_d, ld[z]) + 1).astype(jnp.int32)
        remaining = jnp.where(remaining == 0, nd, remaining) - 1
        return (z, remaining, jnp.array(False)), z

    carry0 = (jnp.int32(0), jnp.int32(0), jnp.array(True))
    _, states = jax.lax.scan(step, carry0, jax.random.split(k_seg, T))
    chol = jnp.linalg.cholesky(model.covs)
    eps = jax.random.normal(k_x, (T, model.means.shape[-1]), model.means.dtype)
    x = model.means[states] + jnp.einsum("tij,tj->ti", chol[states], eps)
    return states, x


def sample(key: jax.Array, model: GaussianHSMM, T: int, max_duration: int) -> tuple[jax.Array, jax.Array]:
    """Draw one sequence of T steps (the last segment is cut at T). T, max_duration: static ints
    >= 1. Returns states (T,) int32 and x (T, D).
    """
    T = _validate.positive_int("T", T)
    max_duration = _validate.positive_int("max_duration", max_duration)
    if _validate.is_concrete(model):
        _validate.once(validate_model, model)
    return _sample(key, type(model)(*map(_validate.as_array, model)), T, max_duration)


# ----------------------------------------------------------------------------------------------
# EM building blocks, shared with the TP-HSMM


@boundary_jit
def e_step(
    init: ArrayLike,
    trans: ArrayLike,
    dur_log_pmf: ArrayLike,
    log_emission: ArrayLike,
    length: ArrayLike | None = None,
) -> HSMMStats:
    """Explicit-duration E-step of one sequence on a given log-emission matrix.

    init: (K,), trans: (K, K) probabilities (zeros allowed); dur_log_pmf: (K, Dmax) log p_j(d)
    (e.g. from ``duration_log_pmf``); log_emission: (T, K) log b_j(x_t); length: () valid steps
    (None: T; may be traced). Returns HSMMStats(gamma (T, K), trans_counts (K, K),
    dur_counts (K, Dmax), init_counts (K,), loglik ()). The final, right-censored segment enters
    dur_counts imputed by its posterior p_j(d | d >= observed part) (see jaxtele.kernels.hsmm).
    Vmap it over sequences and sum the statistics over the sequence axis for the M-step.
    """
    return _k.e_step(safe_log(init), safe_log(trans), dur_log_pmf, log_emission, length)


@boundary_jit
def forward_log_emission(
    init: ArrayLike,
    trans: ArrayLike,
    dur_log_pmf: ArrayLike,
    log_emission: ArrayLike,
    length: ArrayLike | None = None,
) -> tuple[jax.Array, jax.Array]:
    """``forward`` on a given log-emission matrix (T, K): returns alpha (T, K) filtered marginals
    and loglik (). Cheaper than ``e_step`` when only the likelihood is needed."""
    out = _k.forward(safe_log(init), safe_log(trans), dur_log_pmf, log_emission, length)
    return out.filtered, jnp.sum(out.log_c)


@partial(boundary_jit, static_argnames=("max_duration",))
def m_step_dynamics(
    stats: HSMMStats, max_duration: int, min_dur_std: float = 1.0
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """M-step of everything but the emissions, from statistics summed over sequences.

    stats: HSMMStats with trans_counts (K, K), dur_counts (K, max_duration), init_counts (K,)
    (gamma and loglik are ignored). Returns init (K,), trans (K, K) with zero diagonal (K = 1:
    [[1.]]), dur_mean (K,), dur_std (K,): the duration Gaussian by moment matching of the expected
    duration counts, std floored at min_dur_std. A row without counts stays finite: init falls
    back to uniform, a transition row to uniform over the other states, a duration to a wide
    Gaussian centred in 1..max_duration.
    """
    init_c, xi, dur_c = stats.init_counts, stats.trans_counts, stats.dur_counts
    if dur_c.shape[-1] != max_duration:
        raise ValueError(f"stats.dur_counts: expected shape (K, {max_duration}), got {dur_c.shape}")
    k = init_c.shape[-1]
    dtype = jnp.result_type(init_c, float)
    tiny = jnp.finfo(dtype).tiny
    total = jnp.sum(init_c)
    init = jnp.where(total > tiny, init_c / jnp.where(total > tiny, total, 1.0), 1.0 / k)

    if k == 1:
        trans = jnp.ones((1, 1), dtype)
    else:
        off = 1.0 - jnp.eye(k, dtype=dtype)
        xi = xi * off
        row = jnp.sum(xi, axis=1, keepdims=True)
        trans = jnp.where(row > tiny, xi / jnp.where(row > tiny, row, 1.0), off / (k - 1))

    d = jnp.arange(1, max_duration + 1, dtype=dtype)
    n = jnp.sum(dur_c, axis=1)
    ok = n > tiny
    safe = jnp.where(ok, n, 1.0)
    mean = dur_c @ d / safe
    var = jnp.sum(dur_c * (d[None] - mean[:, None]) ** 2, axis=1) / safe
    mean = jnp.where(ok, mean, 0.5 * (1 + max_duration))
    std = jnp.where(ok, jnp.sqrt(jnp.maximum(var, 0.0)), float(max_duration))
    return init, trans, mean, jnp.maximum(std, min_dur_std)


@boundary_jit
def m_step_emissions(
    gamma: jax.Array, data: jax.Array, reg: float, means_old: jax.Array | None = None, covs_old: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """Gaussian emission M-step. gamma: (N, T, K) posteriors (zero on padding); data: (N, T, D);
    reg: () absolute diagonal regularisation. Returns means (K, D), covs (K, D, D); a state with no
    weight keeps means_old / covs_old when given (else N(0, reg I))."""
    k, d = gamma.shape[-1], data.shape[-1]
    flat, w = data.reshape(-1, d), gamma.reshape(-1, k)
    means, covs = jax.vmap(gaussian.weighted_mean_cov, in_axes=(None, 1, None))(flat, w, reg)
    if means_old is not None:
        alive = jnp.sum(w, axis=0) > jnp.finfo(data.dtype).tiny
        means = jnp.where(alive[:, None], means, means_old)
        covs = jnp.where(alive[:, None, None], covs, covs_old)
    return means, covs


def _label_emissions(labels, mask, data, k, reg):
    """Gaussians of the hard labels (N, T) in 0..k-1 on data (N, T, D), padding masked out by
    mask (N, T); a state that got no point (e.g. a zero-width segment) starts at the global
    Gaussian of the data."""
    dim = data.shape[-1]
    resp = jax.nn.one_hot(labels, k, dtype=data.dtype) * mask[..., None]
    means, covs = m_step_emissions(resp, data, reg)
    gmean, gcov = gaussian.weighted_mean_cov(data.reshape(-1, dim), mask.reshape(-1), reg)
    alive = jnp.sum(resp, axis=(0, 1)) > 0
    return (jnp.where(alive[:, None], means, gmean), jnp.where(alive[:, None, None], covs, gcov))


@partial(boundary_jit, static_argnames=("n_states",))
def init_time_split(
    data: jax.Array,
    lengths: jax.Array,
    n_states: int,
    key: jax.Array | None = None,
    jitter: float = 0.0,
    *,
    reg: float = 1e-6,
    min_dur_std: float = 1.0,
    leak: float = _LEAK,
) -> GaussianHSMM:
    """Left-to-right initial model by splitting every demonstration into n_states time segments.

    data: (N, T, D); lengths: (N,) valid steps (None: T); key, jitter: with a key, the split points
    (shared by all demonstrations) move by up to +-jitter/2 of a segment, so restarts differ.
    reg: absolute covariance regularisation. Means and covariances pool each segment over the
    demonstrations; durations are the segment lengths (std 20 % of the mean, at least
    min_dur_std); init and trans follow 0 -> 1 -> ... -> K-1 -> 0 with ``leak`` mass spread over
    the other states. Works under jit and vmap (n_states static).
    """
    n, t_max, dim = data.shape
    k = n_states
    dtype = data.dtype
    lengths = jnp.full((n,), t_max, jnp.int32) if lengths is None else jnp.asarray(lengths)
    q = jnp.arange(1, k, dtype=dtype) / k
    if key is not None and k > 1:
        u = jax.random.uniform(key, (k - 1,), dtype)
        q = jnp.sort(jnp.clip(q + jitter * (u - 0.5) / k, 0.0, 1.0))
    edges = jnp.concatenate([jnp.zeros(1, dtype), q, jnp.ones(1, dtype)])
    pos = (jnp.arange(t_max, dtype=dtype)[None] + 0.5) / lengths[:, None].astype(dtype)  # (N, T)
    labels = jnp.sum(pos[..., None] > q, axis=-1)
    mask = (jnp.arange(t_max)[None] < lengths[:, None]).astype(dtype)
    means, covs = _label_emissions(labels, mask, data, k, reg)

    seg = (edges[1:] - edges[:-1])[None] * lengths[:, None].astype(dtype)  # (N, K)
    dur_mean = jnp.maximum(jnp.mean(seg, axis=0), 1.0)
    dur_std = jnp.maximum(0.2 * dur_mean, min_dur_std)

    eye = jnp.eye(k, dtype=dtype)
    if k == 1:
        init, trans = jnp.ones(1, dtype), jnp.ones((1, 1), dtype)
    else:
        nxt = jnp.roll(eye, 1, axis=1)
        other = 1.0 - eye - nxt
        n_other = max(k - 2, 1)
        trans = nxt * (1.0 - leak) + other * leak / n_other if k > 2 else nxt
        init = eye[0] * (1.0 - leak) + (1.0 - eye[0]) * leak / (k - 1)
    return GaussianHSMM(init, trans, means, covs, dur_mean, dur_std)


@partial(boundary_jit, static_argnames=("n_states", "n_iter"))
def init_kmeans(
    key: jax.Array,
    data: jax.Array,
    lengths: jax.Array,
    n_states: int,
    *,
    reg: float = 1e-6,
    min_dur_std: float = 1.0,
    n_iter: int = 20,
) -> GaussianHSMM:
    """Initial model from k-means on all valid frames (jaxtele.core.cluster.kmeans), for tasks whose
    states do not follow the time order.

    data: (N, T, D); lengths: (N,) (None: T); reg: absolute covariance regularisation. Means and
    covariances per cluster; from the label sequences, init and trans are the first-label and
    label-change counts plus one pseudo-count per cell (zero diagonal) and the durations the mean
    run length per state (std half of it, at least min_dur_std).
    """
    n, t_max, dim = data.shape
    k = n_states
    dtype = data.dtype
    lengths = jnp.full((n,), t_max, jnp.int32) if lengths is None else jnp.asarray(lengths)
    mask = (jnp.arange(t_max)[None] < lengths[:, None]).astype(dtype)
    _, labels = kmeans(key, data.reshape(-1, dim), k, n_iter, weights=mask.reshape(-1))
    labels = labels.reshape(n, t_max)
    means, covs = _label_emissions(labels, mask, data, k, reg)
    resp = jax.nn.one_hot(labels, k, dtype=dtype) * mask[..., None]

    changed = jnp.concatenate([jnp.ones((n, 1), bool), labels[:, 1:] != labels[:, :-1]], axis=1)
    run_starts = resp * changed[..., None]  # (N, T, K): a run of state j starts at t
    n_runs = jnp.sum(run_starts, axis=(0, 1))
    dur_mean = jnp.maximum(jnp.sum(resp, axis=(0, 1)) / jnp.maximum(n_runs, 1.0), 1.0)
    dur_std = jnp.maximum(0.5 * dur_mean, min_dur_std)
    eye = jnp.eye(k, dtype=dtype)
    init = jnp.sum(resp[:, 0], axis=0) + 1.0
    if k == 1:
        trans = jnp.ones((1, 1), dtype)
    else:
        pairs = jnp.einsum("nti,ntj->ij", resp[:, :-1], run_starts[:, 1:]) * (1 - eye) + (1 - eye)
        trans = pairs / jnp.sum(pairs, axis=1, keepdims=True)
    return GaussianHSMM(init / jnp.sum(init), trans, means, covs, dur_mean, dur_std)


# ----------------------------------------------------------------------------------------------
# Fit


def summed_e_step(model: Any, log_em: jax.Array, lengths: jax.Array, max_duration: int) -> tuple[tuple, jax.Array]:
    """The E-step of an explicit-duration model over N sequences: ((HSMMStats summed over the
    sequences, gamma (N, T, K)), total log-likelihood ()). model: any pytree with the fields init,
    trans, dur_mean, dur_std of ``GaussianHSMM``; log_em: (N, T, K) log-emissions; lengths: (N,)."""
    ld = duration_log_pmf(model.dur_mean, model.dur_std, max_duration)
    stats = jax.vmap(e_step, in_axes=(None, None, None, 0, 0))(model.init, model.trans, ld, log_em, lengths)
    summed = jax.tree_util.tree_map(lambda a: jnp.sum(a, axis=0), stats)
    return (summed, stats.gamma), summed.loglik


def _log_emissions(model, data):
    return jax.vmap(_hmm.log_emission, in_axes=(None, 0))(model, data)


def _total_loglik(model, data, lengths, max_duration):
    ld = duration_log_pmf(model.dur_mean, model.dur_std, max_duration)
    li, lt = safe_log(model.init), safe_log(model.trans)
    em = _log_emissions(model, data)
    out = jax.vmap(_k.forward, in_axes=(None, None, None, 0, 0))(li, lt, ld, em, lengths)
    return jnp.sum(out.log_c)


def _m_step(model, stats, data, max_duration, reg_abs, min_dur_std):
    summed, gamma = stats
    init, trans, dur_mean, dur_std = m_step_dynamics(summed, max_duration, min_dur_std)
    means, covs = m_step_emissions(gamma, data, reg_abs, model.means, model.covs)
    return GaussianHSMM(init, trans, means, covs, dur_mean, dur_std)


def restart_jitters(n_restarts: int, jitter: float, dtype: Any) -> jax.Array:
    """(n_restarts,) split-point jitters of the time-split restarts: restart 0 is the plain equal
    split, the others move the split points by up to +-jitter/2 of a segment."""
    return jnp.where(jnp.arange(n_restarts) == 0, 0.0, jitter).astype(dtype)


def absolute_reg(data: jax.Array, lengths: jax.Array, reg: ArrayLike) -> jax.Array:
    """The absolute covariance regularisation of a fit: reg times the mean per-dimension variance
    of the valid steps of data (N, T, F) (``jaxtele.core.gaussian.data_scale``). lengths: (N,).
    Returns ()."""
    n, t_max, f = data.shape
    mask = (jnp.arange(t_max)[None, :] < lengths[:, None]).astype(data.dtype)
    _, _, scale = gaussian.data_scale(data.reshape(-1, f), mask.reshape(-1))
    return reg * scale


def fit_restarts(
    spec: _em.EMModel, key: jax.Array, jitter: ArrayLike, dtype: Any, n_restarts: int, n_iter: int
) -> tuple[Any, jax.Array]:
    """Explicit-duration EM (``jaxtele.core._em.fit``) from n_restarts starts, restart r getting
    key r of ``key`` and split-point jitter ``restart_jitters(n_restarts, jitter, dtype)[r]``
    (its ``spec.init`` takes the pair). Returns (the best restart's model, its loglik_per_iter
    (n_iter,))."""
    restarts = (jax.random.split(key, n_restarts), restart_jitters(n_restarts, jitter, dtype))
    model, curve, _ = _em.fit(spec, restarts, n_iter, vmap_single=True)
    return model, curve


@partial(jax.jit, static_argnames=("n_states", "max_duration", "n_iter", "n_restarts", "init"))
def fit_core(
    key: jax.Array,
    data: jax.Array,
    lengths: jax.Array,
    reg: float,
    min_dur_std: float,
    jitter: float,
    *,
    n_states: int,
    max_duration: int,
    n_iter: int,
    n_restarts: int,
    init: str = "time",
) -> tuple[GaussianHSMM, jax.Array]:
    """``fit`` without validation, for use under jit / vmap (e.g. one model per class at once).

    data: (N, T, D) floating; lengths: (N,) int; reg: () relative regularisation (as in ``fit``);
    min_dur_std, jitter: (). Returns (model, loglik_per_iter (n_iter,)).
    """
    reg_abs = absolute_reg(data, lengths, reg)

    def initial(restart):
        key_r, jit_r = restart
        if init == "kmeans":
            return init_kmeans(key_r, data, lengths, n_states, reg=reg_abs, min_dur_std=min_dur_std)
        return init_time_split(data, lengths, n_states, key_r, jit_r, reg=reg_abs, min_dur_std=min_dur_std)

    spec = _em.EMModel(
        init=initial,
        e_step=lambda m: summed_e_step(m, _log_emissions(m, data), lengths, max_duration),
        m_step=lambda m, stats: _m_step(m, stats, data, max_duration, reg_abs, min_dur_std),
        log_likelihood=lambda m: _total_loglik(m, data, lengths, max_duration),
    )
    return fit_restarts(spec, key, jitter, data.dtype, n_restarts, n_iter)


class CheckedFit(NamedTuple):
    """The checked arguments of an explicit-duration EM fit (``check_fit_args``): args, the
    shared ones (``jaxtele.core._em.FitArgs``); settings, the traced (reg, min_dur_std, jitter)
    floats of ``fit_core``; static, its static keywords {n_states, max_duration, n_iter,
    n_restarts}."""

    args: _em.FitArgs
    settings: tuple[float, float, float]
    static: dict


def check_fit_args(
    data: ArrayLike,
    n_states: int,
    max_duration: int,
    n_iter: int,
    lengths: ArrayLike | None,
    settings: tuple[int, float, float, float],
    *,
    data_name: str = "data",
    dims: dict | None = None,
) -> CheckedFit:
    """The argument checks of ``fit`` (and of the TP-HSMM's), ValueError naming the argument.
    settings: (n_restarts, reg, min_dur_std, jitter) as the caller got them; data_name, dims: as
    in ``jaxtele.core._em.check_fit_args``."""
    n_restarts, reg, min_dur_std, jitter = settings
    a = _em.check_fit_args(data, n_states, n_iter, lengths, n_restarts, reg, data_name=data_name, dims=dims)
    max_duration = _validate.positive_int("max_duration", max_duration)
    min_dur_std = _validate.positive_float("min_dur_std", min_dur_std)
    jitter = _validate.positive_float("jitter", jitter, strict=False)
    static = {"n_states": a.n_states, "max_duration": max_duration, "n_iter": a.n_iter, "n_restarts": a.n_restarts}
    return CheckedFit(a, (a.reg, min_dur_std, jitter), static)


def fit(
    key: jax.Array,
    data: ArrayLike,
    n_states: int,
    max_duration: int,
    n_iter: int,
    lengths: ArrayLike | None = None,
    *,
    n_restarts: int = 4,
    reg: float = 1e-6,
    min_dur_std: float = 1.0,
    jitter: float = 0.8,
    init: str = "time",
) -> tuple[GaussianHSMM, jax.Array]:
    """Fit a Gaussian HSMM (full covariances, Gaussian durations) by explicit-duration EM.

    key: a jax.random key; data: (N, T, D) demonstrations padded to a common T; lengths: (N,) valid
    steps in 1..T (None: all T); max_duration: the longest duration (static). n_restarts: restarts
    run in parallel (vmapped), restart 0 from the equal time split, the others with split points
    moved by up to +-jitter/2 of a segment; the one with the highest final log-likelihood wins.
    reg: relative covariance regularisation (reg times the mean per-dimension data variance is
    added to every covariance diagonal, as in jaxtele.core.hmm.fit); min_dur_std: floor of dur_std.
    init: "time" (``init_time_split``: left-to-right tasks such as demonstrations of one motion) or
    "kmeans" (``init_kmeans``, each restart with its own k-means++ seeds; jitter is unused).

    Returns (model, loglik_per_iter (n_iter,)): entry i is the total log-likelihood of the
    parameters entering iteration i (non-decreasing up to the moment-matched duration M-step);
    the model is the one after the last M-step. Raises ValueError naming the bad argument.
    """
    c = check_fit_args(data, n_states, max_duration, n_iter, lengths, (n_restarts, reg, min_dur_std, jitter))
    if init not in ("time", "kmeans"):
        raise ValueError(f"init: expected 'time' or 'kmeans', got {init!r}")
    x = _em.as_float(c.args.data)
    settings = (jnp.asarray(v, x.dtype) for v in c.settings)
    return fit_core(key, x, jnp.asarray(c.args.lengths), *settings, init=init, **c.static)


def validate_model(model: GaussianHSMM, max_duration: int | None = None) -> GaussianHSMM:
    """Check a concrete model (shapes, finiteness, init and transition rows summing to 1, zero
    diagonal, SPD covariances, positive dur_std: the rules it is registered with in
    ``jaxtele.core.checkpoint``); raises ValueError naming the field. Returns the model unchanged."""
    if not isinstance(model, GaussianHSMM):
        raise ValueError(f"model: expected a jaxtele.core.hsmm.GaussianHSMM, got {type(model).__name__}")
    checkpoint.check(model)
    if max_duration is not None:
        _validate.positive_int("max_duration", max_duration)
    return model
