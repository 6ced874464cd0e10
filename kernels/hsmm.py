"""Explicit-duration HSMM recursions on a log-emission matrix (forward, backward, Viterbi).

The model is segment based (Yu, "Hidden semi-Markov models", Artificial Intelligence 2010): a
state j is entered, stays for a duration d ~ p_j(d), d in 1..Dmax, then jumps to i != j with
trans[j, i]. The first segment starts at t = 1 (no left censoring); the last one is right-censored:
it may still be running at T = length, so it contributes the survival S_j(r) = P(d >= r) of its
observed part r instead of p_j(r).

Everything here takes logs: log_init (K,), log_trans (K, K) (the diagonal is usually -inf; a
non-zero diagonal is allowed and means "renewal into the same state"), log_dur (K, Dmax) the log
duration pmf and log_emission (T, K) = log b_j(x_t). ``length`` () is the number of valid steps
(may be traced); steps t >= length are padding and do not affect any result.

Forward quantities are kept normalised by the running likelihood L_t = log P(x_1..t) so that
they stay O(1) in float32 (no cumulative emission sums whose cancellation would lose digits):

  window  W_t[d, j] = log P(segment of j started at t-d+1, x_1..t) - L_t          d = 1..Dmax
  start   S_t[j]    = log P(segment of j starts at t, x_1..t-1)  - L_{t-1}
  end     F_t[j]    = log P(segment of j ends at t,   x_1..t)    - L_t   = lse_d W_t[d,j] + log p_j(d)

  W_t[1] = S_t + e_t - c_t,  W_t[d] = W_{t-1}[d-1] + e_t - c_t,  S_{t+1} = lse_i F_t[i] + log a_ij,
  c_t = log P(x_t | x_1..t-1) = lse_{d,j} (W'_t[d,j] + log S_j(d))   (W' before the -c_t)

since at any time exactly one segment is running, started d steps ago with a duration >= d.
The filtered marginal P(state t = j | x_1..t) = sum_d exp(W_t[d, j] + log S_j(d)).

The backward pass runs with the same normalisers, over a window of the next Dmax steps:

  B_t[i]     = log P(x_t+1..T | segment of i ends at t)      - (L_T - L_t)      (B_T = 0, sentinel)
  G_t[d, j]  = log P(x_t..t+d-1 | j) + B_{t+d-1}[j]         - (L_T - L_{t-1})
  B*_t[j]    = log P(x_t..T | segment of j starts at t)     - (L_T - L_{t-1})
             = lse_d G_t[d, j] + w_t[d, j],   w = log p_j(d) if t+d-1 < T, log S_j(d) if t+d-1 = T

so each step costs O(K Dmax + K^2) and the memory is O(T K + Dmax K) per sequence: the
segment posteriors are accumulated by their start time, never stored as (T, Dmax, K).

Censored final segments in the expected duration counts: we count them censoring-aware, which is
the exact E-step of the right-censored model. The true duration of a final segment observed for
r steps is latent with posterior p_j(d | d >= r) = p_j(d) / S_j(r) for d >= r, so it adds
P(that segment | x) * p_j(d) / S_j(r) to dur_counts[j, d] for every d >= r (and nothing below r).
Counting it "as observed so far" (at d = r) would bias the duration of the state that ends the
demonstrations downwards; imputation keeps EM an exact EM for the likelihood it reports.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.nn import logsumexp

__all__ = ["NEG", "HSMMStats", "ForwardOut", "log_survival", "forward", "forward_many", "backward", "e_step", "viterbi"]

# A finite stand-in for log(0): -inf would turn the gradients of logsumexp over all-impossible
# entries into NaN; -1e30 is exp-underflowed in float32 and float64 and never overflows here
# (at most a few of them are added together).
NEG = -1e30


class HSMMStats(NamedTuple):
    """Expected sufficient statistics of one sequence (sum them over sequences for the M-step).

    gamma: (T, K) P(state at t = j | x), zero on padding; trans_counts: (K, K) expected number of
    i -> j segment transitions; dur_counts: (K, Dmax) expected number of segments of j with
    duration d (censored final segments imputed, see the module docstring); init_counts: (K,)
    P(first segment is j | x) (= gamma[0]); loglik: () log P(x_1..length).
    """

    gamma: jax.Array
    trans_counts: jax.Array
    dur_counts: jax.Array
    init_counts: jax.Array
    loglik: jax.Array


class ForwardOut(NamedTuple):
    """log_start (T, K) S_t, log_end (T, K) F_t, log_c (T,) c_t (0 on padding), filtered (T, K)."""

    log_start: jax.Array
    log_end: jax.Array
    log_c: jax.Array
    filtered: jax.Array


def _floor(a):
    return jnp.maximum(a, NEG)


def log_survival(log_dur):
    """log S_j(d) = log P(duration >= d) from log_dur (K, Dmax). Returns (K, Dmax)."""
    return _floor(lax.cumlogsumexp(log_dur, axis=log_dur.ndim - 1, reverse=True))


def _prepare(log_init, log_trans, log_dur, log_emission, length):
    t_max = log_emission.shape[0]
    length = jnp.asarray(t_max if length is None else length, dtype=jnp.int32)
    log_dur = _floor(log_dur)
    return (_floor(log_init), _floor(log_trans), log_dur, log_survival(log_dur), _floor(log_emission), length)


def forward(log_init, log_trans, log_dur, log_emission, length=None) -> ForwardOut:
    """Normalised explicit-duration forward pass (see the module docstring).

    log_init: (K,), log_trans: (K, K), log_dur: (K, Dmax), log_emission: (T, K), length: ().
    Returns ForwardOut; loglik = sum(log_c). Rows t >= length hold the last valid values.
    Many sequences at once: ``forward_many`` (the same recursion, batch innermost).
    """
    log_init, log_trans, log_dur, log_surv, log_em, length = _prepare(
        log_init, log_trans, log_dur, log_emission, length
    )
    return ForwardOut(*_forward_scan(log_init, log_trans, log_dur, log_surv, log_em, length))


def forward_many(log_init, log_trans, log_dur, log_emissions, lengths=None) -> ForwardOut:
    """``forward`` of N sequences of one model in one scan: log_emissions (N, T, K), lengths (N,)
    or None (all T). Returns ForwardOut with a leading axis N (log_c (N, T)).

    Equal to ``jax.vmap(forward)``, but the sequences are the innermost axis of every array the
    scan carries ((Dmax, K, N) window): the sums over durations then read memory in runs along N,
    where a vmap makes N the outermost axis and each sum reduces the middle axis of an (N, Dmax,
    K) array in runs of K values.
    """
    n, t_max, _ = log_emissions.shape
    lengths = jnp.full((n,), t_max, jnp.int32) if lengths is None else jnp.asarray(lengths, jnp.int32)
    log_init, log_trans, log_dur, log_surv, log_em, _ = _prepare(log_init, log_trans, log_dur, log_emissions[0], None)
    log_em = _floor(jnp.moveaxis(log_emissions, 0, -1))  # (T, K, N)
    out = _forward_scan(log_init, log_trans, log_dur, log_surv, log_em, lengths)
    return ForwardOut(*(jnp.moveaxis(x, -1, 0) for x in out))


def _forward_scan(log_init, log_trans, log_dur, log_surv, log_em, length):
    """The forward recursion over log_em (T, K, *batch), length (*batch): (start (T, K, *batch),
    end (T, K, *batch), log_c (T, *batch), filtered (T, K, *batch)); batch () for one sequence
    (``forward``), (N,) for N sequences innermost (``forward_many``)."""
    t_max, k, *batch = log_em.shape
    d_max = log_dur.shape[1]
    ex = lambda a: a.reshape(a.shape + (1,) * len(batch))  # a model array against the batch axes
    ldur, lsurv = ex(log_dur.T), ex(log_surv.T)  # (Dmax, K, 1...)

    def step(carry, inp):
        win, end_prev = carry
        t, e = inp
        start = jnp.where(t == 0, ex(log_init), logsumexp(end_prev[:, None] + ex(log_trans), axis=0))
        new = jnp.concatenate([start[None], win[:-1]], axis=0) + e[None]
        running = logsumexp(new + lsurv, axis=0)  # (K, ...) log P(state j at t, x_1..t) - L_{t-1}
        log_c = logsumexp(running, axis=0)
        new = _floor(new - log_c)
        end = logsumexp(new + ldur, axis=0)
        filt = jnp.exp(running - log_c)
        valid = t < length
        win = jnp.where(valid, new, win)
        end_c = jnp.where(valid, end, end_prev)
        return (win, end_c), (start, end, jnp.where(valid, log_c, 0.0), filt)

    dtype = log_em.dtype
    carry0 = (jnp.full((d_max, k, *batch), NEG, dtype), jnp.full((k, *batch), NEG, dtype))
    _, (start, end, log_c, filt) = lax.scan(step, carry0, (jnp.arange(t_max, dtype=jnp.int32), log_em))
    # Padding rows repeat the last valid filtered row so that argmax over them stays meaningful.
    last = jnp.clip(length - 1, 0, t_max - 1)
    pad = ex(jnp.arange(t_max, dtype=jnp.int32)) >= length  # (T, *batch)
    filt = jnp.where(pad[:, None], jnp.take_along_axis(filt, last.reshape((1, 1, *batch)), axis=0), filt)
    return start, end, log_c, filt


def _backward_scan(log_trans, log_dur, log_surv, log_em, length, fwd):
    """The backward recursion plus everything EM needs from it, accumulated by segment start.

    Within the scan the window's sentinel is B_{length-1} = log 0 (no segment may *complete* at
    the end); the censored segment reaching the end is carried apart as ``chain`` (the normalised
    emissions from t to the end) and enters B*_t with the survival S_j(length - t). Padding steps
    get log-emissions of log 0, which makes every quantity of theirs vanish without selects on the
    (Dmax, K) window.
    """
    t_max, k = log_em.shape
    d_max = log_dur.shape[1]
    dtype = log_em.dtype
    ldur = log_dur.T  # (Dmax, K)
    t_idx = jnp.arange(t_max, dtype=jnp.int32)
    valid = (t_idx < length)[:, None]
    ec = log_em - fwd.log_c[:, None]
    r = length - t_idx  # steps from t to the end, both included
    in_reach = ((r >= 1) & (r <= d_max))[:, None]
    lsurv_r = jnp.where(in_reach, log_surv.T[jnp.clip(r - 1, 0, d_max - 1)], NEG)  # (T, K)
    xs = (jnp.where(valid, ec, NEG), jnp.where(valid, ec, 0.0), lsurv_r, in_reach, fwd.log_start, fwd.log_end)

    def step(carry, inp):
        gwin, bstar_next, chain_next, xi, dur = carry
        ec_t, ec0_t, lsurv_t, reach_t, log_start, log_end = inp
        b = logsumexp(log_trans + bstar_next[None, :], axis=1)
        g = jnp.concatenate([b[None], gwin[:-1]], axis=0) + ec_t[None]
        chain = chain_next + ec0_t
        bstar = jnp.logaddexp(logsumexp(g + ldur, axis=0), chain + lsurv_t)
        p_start = jnp.exp(log_start + bstar)
        p_end = jnp.exp(log_end + b)
        xi = xi + jnp.exp(log_end[:, None] + log_trans + bstar_next[None, :])
        dur = dur + jnp.exp(log_start[None] + g + ldur)
        cens = jnp.where(reach_t, jnp.exp(log_start + chain), 0.0)
        return (g, bstar, chain, xi, dur), (p_start, p_end, cens, b)

    carry0 = (
        jnp.full((d_max, k), NEG, dtype),
        jnp.full((k,), NEG, dtype),
        jnp.zeros((k,), dtype),
        jnp.zeros((k, k), dtype),
        jnp.zeros((d_max, k), dtype),
    )
    (_, _, _, xi, dur), (p_start, p_end, cens, b) = lax.scan(step, carry0, xs, reverse=True)
    return xi, dur, p_start, p_end, cens, b


def backward(log_init, log_trans, log_dur, log_emission, length=None, fwd: ForwardOut | None = None):
    """Normalised backward variables B_t (T, K) (segment of i ends at t; see the module docstring).

    Row length-1 is 0 (the censored end); padding rows are 0. ``fwd`` may pass a forward result.
    """
    log_init, log_trans, log_dur, log_surv, log_em, length = _prepare(
        log_init, log_trans, log_dur, log_emission, length
    )
    if fwd is None:
        fwd = forward(log_init, log_trans, log_dur, log_em, length)
    *_, b = _backward_scan(log_trans, log_dur, log_surv, log_em, length, fwd)
    t_idx = jnp.arange(log_em.shape[0], dtype=jnp.int32)[:, None]
    return jnp.where(t_idx < length - 1, _floor(b), 0.0)


def e_step(log_init, log_trans, log_dur, log_emission, length=None) -> HSMMStats:
    """Expected statistics of one sequence for explicit-duration EM.

    log_init: (K,), log_trans: (K, K), log_dur: (K, Dmax), log_emission: (T, K), length: ().
    Returns HSMMStats (gamma (T, K), trans_counts (K, K), dur_counts (K, Dmax), init_counts (K,),
    loglik ()). Censored final segments are imputed in dur_counts (module docstring).
    """
    log_init, log_trans, log_dur, log_surv, log_em, length = _prepare(
        log_init, log_trans, log_dur, log_emission, length
    )
    t_max, k = log_em.shape
    d_max = log_dur.shape[1]
    fwd = forward(log_init, log_trans, log_dur, log_em, length)
    xi, dur, p_start, p_end, cens, _ = _backward_scan(log_trans, log_dur, log_surv, log_em, length, fwd)

    # A segment of j is active at t iff it started at s <= t and has not ended before t.
    gamma = jnp.cumsum(p_start, axis=0) - (jnp.cumsum(p_end, axis=0) - p_end)
    valid = (jnp.arange(t_max, dtype=jnp.int32) < length)[:, None]
    gamma = jnp.where(valid, jnp.clip(gamma, 0.0, 1.0), 0.0)
    total = jnp.sum(gamma, axis=1, keepdims=True)
    gamma = jnp.where(total > 0, gamma / jnp.where(total > 0, total, 1.0), 0.0)

    # Imputed censored durations: dur[d, j] += p_j(d) * sum over starts s with r_s = length-s <= d.
    tail = jnp.concatenate([jnp.cumsum(cens[::-1], axis=0)[::-1], jnp.zeros((1, k), cens.dtype)])
    first = jnp.clip(length - jnp.arange(1, d_max + 1), 0, t_max)  # smallest s with r_s <= d
    dur = dur + jnp.exp(log_dur.T) * tail[first]

    return HSMMStats(gamma=gamma, trans_counts=xi, dur_counts=dur.T, init_counts=p_start[0], loglik=jnp.sum(fwd.log_c))


def viterbi(log_init, log_trans, log_dur, log_emission, length=None):
    """Most likely segmentation (max-product over segments, censored last segment).

    Returns states (T,) int32 (padding repeats the last valid state, as jaxtele.kernels.hmm does)
    and the joint log-probability () of the best segmentation with x_1..length.
    """
    log_init, log_trans, log_dur, log_surv, log_em, length = _prepare(
        log_init, log_trans, log_dur, log_emission, length
    )
    t_max, k = log_em.shape
    d_max = log_dur.shape[1]
    ldur, lsurv = log_dur.T, log_surv.T

    def step(carry, inp):
        win, end_prev, offset = carry
        t, e = inp
        cand = end_prev[:, None] + log_trans
        start = jnp.where(t == 0, log_init, jnp.max(cand, axis=0))
        prev = jnp.where(t == 0, 0, jnp.argmax(cand, axis=0)).astype(jnp.int32)
        new = jnp.concatenate([start[None], win[:-1]], axis=0) + e[None]
        m = jnp.max(new + lsurv)  # keeps the window O(1); the offset is added back at the end
        new = _floor(new - m)
        end_all = new + ldur
        best_d = (jnp.argmax(end_all, axis=0) + 1).astype(jnp.int32)
        end = jnp.max(end_all, axis=0)
        valid = t < length
        carry = (jnp.where(valid, new, win), jnp.where(valid, end, end_prev), jnp.where(valid, offset + m, offset))
        return carry, (prev, best_d)

    dtype = log_em.dtype
    carry0 = (jnp.full((d_max, k), NEG, dtype), jnp.full((k,), NEG, dtype), jnp.zeros((), dtype))
    (win, _, offset), (prev, best_d) = lax.scan(step, carry0, (jnp.arange(t_max, dtype=jnp.int32), log_em))
    final = win + lsurv
    flat = jnp.argmax(final.reshape(-1))
    d_last = (flat // k + 1).astype(jnp.int32)
    j_last = (flat % k).astype(jnp.int32)
    log_prob = offset + final.reshape(-1)[flat]

    def back(carry, t):
        j, s = carry
        out = j  # padding (t >= length) repeats the last valid state
        jump = (t == s) & (t > 0) & (t < length)
        j_new = prev[t, j]
        s_new = t - best_d[jnp.maximum(t - 1, 0), j_new]
        return (jnp.where(jump, j_new, j), jnp.where(jump, s_new, s)), out

    _, states = lax.scan(back, (j_last, length - d_last), jnp.arange(t_max, dtype=jnp.int32), reverse=True)
    return states.astype(jnp.int32), log_prob
