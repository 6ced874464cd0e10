"""Task-parameterized hidden semi-Markov model (paper 000, "Task-parameterized HSMM" and
"Target prediction", eq 6-14).

A TP-HSMM sees each demonstration from P task frames {A_j, b_j} (eq 6): the observation from frame
j is xi_t^(j) = A_j^-1 (xi_t - b_j) (eq 7, ``observe``). Each of its K states holds one Gaussian per
frame, N(mu_i^(j), Sigma_i^(j)), and all frames share one state sequence, so the emission of state i
is prod_j N(xi_t^(j); mu_i^(j), Sigma_i^(j)). Durations and transitions are those of an HSMM
(``jaxtele.core.hsmm``). ``fit`` learns it by explicit-duration EM on the (N, T, P, D) tensor and returns
the model (the public contract); ``fit_with_history`` also returns the log-likelihood per EM
iteration, and ``fit_core`` is the same jitted fit without validation, to vmap over problems (e.g.
leave-one-out folds).

For a new situation (new frames), ``in_frames`` moves every per-frame Gaussian back to the base
frame (eq 8) and fuses the P of them by the Gaussian product (eq 10-11), giving an ordinary
``jaxtele.core.hsmm.GaussianHSMM`` in the base frame. On it, ``most_likely_state`` is eq 12,
``state_sequence`` eq 13, ``reference`` eq 14, and ``reproduce`` tracks that stepwise reference with
the LQR of ``jaxtele.core.lqr.track_gaussian``.

Mapping to the paper's block form. The paper writes the frame-j observation as
xi^(j) = [xi^I; xi^Oj] with A_j = blockdiag(I, R_j), b_j = [0; p_j]: the first block is the motion
seen from the robot's base frame, shared by every frame, the second the motion seen from frame j;
eq 10 then multiplies the base-frame Gaussian once with the P frame Gaussians. jaxtele uses the
general task-parameterized formulation (Calinon, "A tutorial on task-parameterized movement
learning and retrieval", 2016): each frame sees the D-dimensional motion only, and the product runs
over all frames. The paper's model is the special case with one extra frame A = I, b = 0 (the base
frame) in the list: its Gaussians are the paper's N(mu^I, Sigma^I), the other frames' are the
N(mu^Oj, Sigma^Oj), and the product over the P+1 frames is exactly eq 10-11. (The cross-covariance
blocks Sigma^IOj of the paper's joint model are what its assistance step, eq 22-29, conditions on;
they belong to that step, not to planning.)

The paper's own layout is also available: ``paper_layout`` turns d-dimensional demonstrations and
frames into the 2d-dimensional observations xi^(j) = [xi^I; xi^Oj] of eq 6 (demonstrations [x; x],
A_j = blockdiag(I, R_j), b_j = [0; p_j]), so that every per-frame Gaussian is the JOINT Gaussian
of the base-frame and the frame-j coordinates, with the cross-covariances Sigma^IOj that the
assistance (eq 23-26, ``jaxtele.methods.assistance``) conditions on. ``in_frames(..., n_in=d)`` then fuses
such a model exactly as eq 10-11 print it: the shared input block once, times each frame's output
block, a d-dimensional GaussianHSMM; ``reproduce(..., n_in=d)`` plans with it.

Shapes are for one instance; ``in_frames``, ``state_sequence``, ``reference`` and ``reproduce`` take
arrays only (static ints for horizon, max_duration, order) so they ``jit`` and ``vmap`` over sets
of frames, e.g. G candidate goals.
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

from jaxtele.core import _em, _validate, checkpoint, gaussian, hsmm, lqr
from jaxtele.core._validate import boundary_jit
from jaxtele.core.numerics import floored_log

__all__ = [
    "Frames",
    "TPHSMM",
    "Reproduction",
    "observe",
    "emission_logpdf",
    "in_frames",
    "paper_frames",
    "paper_layout",
    "most_likely_state",
    "state_probabilities",
    "last_state",
    "absorbing_last_state",
    "state_sequence",
    "reference",
    "reproduce",
    "fit",
    "fit_with_history",
    "fit_core",
    "check_model",
    "check_invertible",
]


class Frames(NamedTuple):
    """Task frames, paper 000 eq 6: frame j maps its local coordinates to the base frame by
    x_base = A[j] x_local + b[j].

    A: (..., P, D, D) invertible, b: (..., P, D). One set per demonstration (leading axis N for
    ``fit``), or per candidate goal (leading axis G).
    """

    A: jax.Array
    b: jax.Array


def _as_frames(frames, name="frames"):
    if isinstance(frames, Frames):
        return frames
    try:
        A, b = frames
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected Frames(A, b), got {type(frames).__name__}") from None
    return Frames(A, b)


# The fields of an HSMM: a TP-HSMM differs only in having one emission Gaussian per frame.
TPHSMM = NamedTuple("TPHSMM", [(field, jax.Array) for field in hsmm.GaussianHSMM._fields])
TPHSMM.__doc__ = """TP-HSMM with K states and P frames in D dimensions (probabilities, not logs).

    init: (K,) initial state distribution; trans: (K, K) transitions with a zero diagonal;
    means: (K, P, D), covs: (K, P, D, D): state i seen from frame j is N(means[i, j], covs[i, j]);
    dur_mean, dur_std: (K,) Gaussian state durations in steps (as in ``jaxtele.core.hsmm``).
    """


hsmm.register_semi_markov(TPHSMM, ("K", "P", "D"), ("K", "P", "D", "D"))


class Reproduction(NamedTuple):
    """positions: (T, D) the LQR rollout, positions[t] being the state reached by control t, which
    targets means[t]; means: (T, D), covs: (T, D, D) the stepwise reference of eq 14."""

    positions: jax.Array
    means: jax.Array
    covs: jax.Array


# ----------------------------------------------------------------------------- frames (eq 7, 8, 10-11)


@boundary_jit
def observe(x: ArrayLike, frames: Frames) -> jax.Array:
    """Paper 000 eq 7: the trajectory seen from every frame, xi[t, j] = A_j^-1 (x_t - b_j).

    x: (T, D) in the base frame; frames: Frames(A (P, D, D), b (P, D)). Returns (T, P, D).
    Solved by LU (``jnp.linalg.solve``), not by forming A_j^-1.
    """

    def one(A, b):
        return jnp.linalg.solve(A, (x - b).T).T

    return jnp.swapaxes(jax.vmap(one)(frames.A, frames.b), 0, 1)


@boundary_jit
def emission_logpdf(means: ArrayLike, covs: ArrayLike, xi: ArrayLike) -> jax.Array:
    """log prod_j N(xi[:, j]; means[i, j], covs[i, j]) for every step and state.

    means: (K, P, D), covs: (K, P, D, D), xi: (T, P, D) from ``observe``. Returns (T, K).
    One Cholesky per (state, frame), shared by all T steps.
    """
    d = xi.shape[-1]
    chol = jnp.linalg.cholesky(covs)  # (K, P, D, D)
    diff = jnp.moveaxis(xi, 0, 1)[None] - means[:, :, None, :]  # (K, P, T, D)
    solve = lambda c, r: solve_triangular(c, r.T, lower=True).T
    z = jax.vmap(jax.vmap(solve))(chol, diff)  # (K, P, T, D)
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)  # (K, P)
    per_frame = jnp.sum(z * z, axis=-1) + log_det[..., None] + d * math.log(2.0 * math.pi)
    return -0.5 * jnp.sum(per_frame, axis=1).T


def _check_frames(frames, name):
    """Concrete frames: finite A (P, D, D), b (P, D), each A invertible (eq 7 solves by it)."""
    dims: dict[str, int] = {}
    A = _validate.array(f"{name}.A", frames.A, (None, "D", "D"), dims=dims)
    _validate.array(f"{name}.b", frames.b, (A.shape[0], "D"), dims=dims)
    check_invertible(f"{name}.A", A)


def _check_planning(model, frames, name="frames"):
    """The checks of a plan's concrete inputs (model and one set of frames), once per JAX array
    object; returns frames as ``Frames``."""
    frames = _as_frames(frames, name)
    if _validate.is_concrete(model, frames):
        _validate.once(check_model, model, "model")
        _validate.once(_check_frames, frames, name)
        P, D = _validate.shape_of(model.means)[1:]
        if _validate.shape_of(frames.b) != (P, D):
            raise ValueError(
                f"{name}.b: expected shape ({P}, {D}), one origin per frame of the model, got {_validate.shape_of(frames.b)}"
            )
    return frames


def in_frames(model: TPHSMM, frames: Frames, n_in: int | None = None) -> hsmm.GaussianHSMM:
    """The model moved to new frames (eq 8) and fused by the product of Gaussians (eq 10-11).

    model: TPHSMM; frames: Frames(A (P, D, D), b (P, D)), one set. Returns a
    ``jaxtele.core.hsmm.GaussianHSMM`` in the base frame with the same init, transitions and durations.

    n_in: None (the general layout): state i is prod_j N(A_j mu_i^(j) + b_j, A_j Sigma_i^(j) A_j^T)
    renormalised, of dimension D.
    n_in: static int d with D = 2 d (the paper's layout of eq 6, see ``paper_layout``): each
    moved Gaussian is split as in eq 9 into the input block (the first d coordinates, the motion
    in the base frame, which A_j = blockdiag(I, R_j), b_j = [0; p_j] leave unchanged) and the
    output block (the motion seen from frame j, moved to the base frame); eq 10 multiplies the
    input Gaussian N(mu^I, Sigma^I) once with the P output Gaussians N(mu^Oj, Sigma^Oj). EM learns
    the same input block for every frame (same data, shared state posteriors); the mean of the P
    moved input blocks is used, which is that block. The result has dimension d.

    Concrete inputs are validated (``check_model``; frames finite and invertible, one per frame
    of the model); ValueError naming the argument.
    """
    frames = _check_planning(model, frames)
    if n_in is not None:
        n_in = _validate.positive_int("n_in", n_in)
    return _in_frames(model, frames, n_in=n_in)


@partial(boundary_jit, static_argnames=("n_in",))
def _in_frames(model, frames, n_in=None):
    move = jax.vmap(gaussian.transform)  # over frames
    moved_means, moved_covs = jax.vmap(lambda m, c: move(m, c, frames.A, frames.b))(model.means, model.covs)
    if n_in is not None:
        moved_means, moved_covs = _paper_factors(moved_means, moved_covs, n_in)
    means, covs = jax.vmap(gaussian.product)(moved_means, moved_covs)
    return hsmm.GaussianHSMM(model.init, model.trans, means, covs, model.dur_mean, model.dur_std)


def _paper_factors(moved_means, moved_covs, n_in):
    """(K, P, 2d), (K, P, 2d, 2d) moved joint Gaussians -> the P + 1 factors of eq 10, each d-dim."""
    d = moved_means.shape[-1]
    if d != 2 * n_in:
        raise ValueError(f"n_in: the paper layout needs model dimension 2 * n_in, got dimension {d} and n_in = {n_in}")
    inp_mean = jnp.mean(moved_means[:, :, :n_in], axis=1, keepdims=True)  # (K, 1, d)
    inp_cov = jnp.mean(moved_covs[:, :, :n_in, :n_in], axis=1, keepdims=True)  # (K, 1, d, d)
    means = jnp.concatenate([inp_mean, moved_means[:, :, n_in:]], axis=1)  # (K, P+1, d)
    covs = jnp.concatenate([inp_cov, moved_covs[:, :, n_in:, n_in:]], axis=1)
    return means, covs


def paper_frames(frames: Frames) -> Frames:
    """Frames in the paper's layout (eq 6): A'_j = blockdiag(I, A_j), b'_j = [0; b_j].

    frames: Frames(A (..., P, d, d), b (..., P, d)) of the d-dimensional motion. Returns
    Frames(A (..., P, 2d, 2d), b (..., P, 2d)). Works on traced arrays (jit / vmap).
    """
    frames = _as_frames(frames)
    A, b = jnp.asarray(frames.A), jnp.asarray(frames.b)
    d = A.shape[-1]
    lead = A.shape[:-2]
    top = jnp.concatenate(
        [jnp.broadcast_to(jnp.eye(d, dtype=A.dtype), lead + (d, d)), jnp.zeros(lead + (d, d), A.dtype)], axis=-1
    )
    bottom = jnp.concatenate([jnp.zeros(lead + (d, d), A.dtype), A], axis=-1)
    return Frames(jnp.concatenate([top, bottom], axis=-2), jnp.concatenate([jnp.zeros(b.shape, b.dtype), b], axis=-1))


def paper_layout(demos: ArrayLike, frames: Frames) -> tuple[jax.Array, Frames]:
    """The paper's observation layout (eq 6-7) for d-dimensional demonstrations.

    demos: (N, T, d) in the base frame; frames: Frames(A (N, P, d, d), b (N, P, d)).
    Returns (demos (N, T, 2d) = [x; x], ``paper_frames(frames)``): seen from frame j by eq 7,
    the first block of each observation is the base-frame motion xi^I and the second the motion in
    frame j, xi^Oj = A_j^-1 (x - b_j). Fit these with ``fit``; use ``in_frames`` / ``reproduce``
    with ``n_in=d`` and ``jaxtele.methods.assistance.tphsmm_assist`` on the result.
    """
    x = jnp.asarray(demos)
    return jnp.concatenate([x, x], axis=-1), paper_frames(frames)


# ----------------------------------------------------------------------------- planning (eq 12-14)


@boundary_jit
def most_likely_state(hsmm_model: hsmm.GaussianHSMM, x: ArrayLike) -> jax.Array:
    """Paper 000 eq 12: argmax_i pi_i N(x; mu_i, Sigma_i) (the normaliser does not change the argmax).

    hsmm_model: GaussianHSMM in the base frame (e.g. from ``in_frames``); x: (D,). Returns () int32.
    """
    log_lik = jax.vmap(lambda m, c: gaussian.logpdf(x, m, c))(hsmm_model.means, hsmm_model.covs)
    return jnp.argmax(floored_log(hsmm_model.init) + log_lik).astype(jnp.int32)


def _check_hsmm_dynamics(hsmm_model, name="hsmm_model"):
    """Concrete transitions (K, K) non-negative and finite, durations finite with dur_std > 0
    (a row without outgoing mass is allowed: ``absorbing_last_state`` makes one)."""
    dims: dict[str, int] = {}
    trans = _validate.array(f"{name}.trans", hsmm_model.trans, ("K", "K"), dims=dims)
    if np.any(trans < 0):
        raise ValueError(f"{name}.trans: expected non-negative transition probabilities")
    _validate.array(f"{name}.dur_mean", hsmm_model.dur_mean, ("K",), dims=dims)
    std = _validate.array(f"{name}.dur_std", hsmm_model.dur_std, ("K",), dims=dims)
    if not np.all(std > 0):
        raise ValueError(f"{name}.dur_std: expected values > 0, smallest {std.min():.3g}")


def state_probabilities(hsmm_model: hsmm.GaussianHSMM, s0: ArrayLike, horizon: int, max_duration: int) -> jax.Array:
    """The HSMM forward variable without observations: P(state at t = i | a segment of s0 starts at 0).

    Only durations and transitions act (as in pbdlib's HSMM reproduction): with F[t, i] the
    probability that a segment of state i starts at t, F[0] = onehot(s0),
    F[t, i] = sum_j sum_d F[t-d, j] p_j(d) a_ji, and the state is occupied while its segment runs,
    alpha[t, i] = sum_{d=0}^{max_duration-1} F[t-d, i] P(D_i > d).

    hsmm_model: GaussianHSMM (only trans, dur_mean and dur_std are used); s0: () int;
    horizon, max_duration: static ints >= 1. Returns alpha (horizon, K), rows summing to one
    (a state without outgoing transitions, e.g. the only state of K = 1, keeps its mass at the end).
    Concrete s0 must lie in 0..K-1; ValueError naming the argument.
    """
    horizon = _validate.positive_int("horizon", horizon)
    max_duration = _validate.positive_int("max_duration", max_duration)
    if _validate.is_concrete(hsmm_model):
        _validate.once(_check_hsmm_dynamics, hsmm_model)
    _validate.index("s0", s0, _validate.shape_of(hsmm_model.trans)[0], "state index")
    return _state_probabilities(hsmm_model, s0, horizon=horizon, max_duration=max_duration)


@partial(boundary_jit, static_argnames=("horizon", "max_duration"))
def _state_probabilities(hsmm_model, s0, horizon, max_duration):
    K = hsmm_model.trans.shape[0]
    dtype = jnp.result_type(hsmm_model.trans, hsmm_model.dur_mean, float)
    pd = jnp.exp(hsmm.duration_log_pmf(hsmm_model.dur_mean, hsmm_model.dur_std, max_duration)).astype(dtype)
    # survival[:, d] = P(D > d), d = 0..max_duration-1
    survival = jnp.clip(
        1.0 - jnp.concatenate([jnp.zeros((K, 1), dtype), jnp.cumsum(pd, axis=1)[:, :-1]], axis=1), 0.0, 1.0
    )
    start = jax.nn.one_hot(s0, K, dtype=dtype)
    trans = hsmm_model.trans.astype(dtype)
    # A row without outgoing mass (K = 1, or an end state with no learned exit) would leak
    # probability; it stays in its state instead (a self-loop only for such rows).
    row = jnp.sum(trans, axis=1)
    trans = jnp.where((row > 0)[:, None], trans / jnp.where(row > 0, row, 1.0)[:, None], jnp.eye(K, dtype=dtype))
    buf0 = jnp.zeros((max_duration, K), dtype).at[0].set(start)  # buf[d] = F[t-1-d]

    def step(buf, _):
        ends = jnp.sum(buf * pd.T, axis=0)  # segments ending at t-1, (K,)
        new = jnp.concatenate([(ends @ trans)[None], buf[:-1]], axis=0)  # new[d] = F[t-d]
        occ = jnp.sum(new * survival.T, axis=0)
        return new, occ

    _, occ = jax.lax.scan(step, buf0, None, length=horizon - 1)
    alpha = jnp.concatenate([start[None], occ], axis=0)
    total = jnp.sum(alpha, axis=1, keepdims=True)
    return alpha / jnp.where(total > 0, total, 1.0)


@boundary_jit
def last_state(trans: ArrayLike, s0: ArrayLike) -> jax.Array:
    """The state reached last when following the most likely transitions from s0 without revisiting.

    trans: (K, K); s0: () int. From s0, repeatedly take argmax_j trans[s, j]; stop when that
    transition leads back to a visited state (or has no mass). For a left-right model this is the
    final state of the demonstrations, whose learned row may point back to an earlier state because
    the final segment is censored. Returns () int32. Jittable (K static steps).
    """
    K = trans.shape[0]
    s0 = jnp.asarray(s0, jnp.int32)
    visited = jax.nn.one_hot(s0, K, dtype=bool)
    cur, done = s0, jnp.array(False)
    for _ in range(K - 1):
        nxt = jnp.argmax(trans[cur]).astype(jnp.int32)
        ok = (~done) & (~visited[nxt]) & (trans[cur, nxt] > 0)
        cur = jnp.where(ok, nxt, cur)
        visited = visited | (ok & jax.nn.one_hot(nxt, K, dtype=bool))
        done = done | ~ok
    return cur


@boundary_jit
def absorbing_last_state(hsmm_model: hsmm.GaussianHSMM) -> hsmm.GaussianHSMM:
    """The model with the transition row of the final state zeroed, the final state being
    ``last_state(trans, argmax(init))``: the state reached last along the most likely transitions
    from where the demonstrations start (so the same state whatever state a plan starts in).

    ``state_probabilities`` keeps a state without outgoing mass occupied, so a plan then stays in
    the final state instead of jumping back once its duration has run out: a plan whose horizon
    exceeds the expected total duration waits at its end. hsmm_model: GaussianHSMM (or TPHSMM).
    Returns the same type.
    """
    last = last_state(hsmm_model.trans, jnp.argmax(hsmm_model.init))
    K = hsmm_model.trans.shape[0]
    keep = (jnp.arange(K) != last)[:, None]
    return hsmm_model._replace(trans=jnp.where(keep, hsmm_model.trans, 0.0))


def state_sequence(
    hsmm_model: hsmm.GaussianHSMM, x0: ArrayLike, horizon: int, max_duration: int, absorbing: bool = False
) -> jax.Array:
    """Paper 000 eq 12-13: s_0 from x0 by eq 12, then s_t = argmax_i alpha[t, i] of
    ``state_probabilities``. x0: (D,); horizon, max_duration: static ints >= 1; absorbing: static
    bool, True makes the state reached last absorbing (``absorbing_last_state``) so that the
    sequence never jumps back. Returns (horizon,) int32. Concrete inputs are validated (x0 finite
    of the model's dimension, the model's dynamics); ValueError naming the argument."""
    horizon = _validate.positive_int("horizon", horizon)
    max_duration = _validate.positive_int("max_duration", max_duration)
    _check_x0("x0", x0, _validate.shape_of(hsmm_model.means)[-1])
    if _validate.is_concrete(hsmm_model):
        _validate.once(_check_hsmm_dynamics, hsmm_model)
    return _state_sequence(hsmm_model, x0, horizon=horizon, max_duration=max_duration, absorbing=bool(absorbing))


def _check_x0(name, x0, d):
    """x0 (d,): the shape always (static), finite values when concrete."""
    if _validate.shape_of(x0) != (d,):
        raise ValueError(
            f"{name}: expected shape ({d},), a start position of the model's dimension, got {_validate.shape_of(x0)}"
        )
    if _validate.is_concrete(x0):
        _validate.array(name, x0)


@partial(boundary_jit, static_argnames=("horizon", "max_duration", "absorbing"))
def _state_sequence(hsmm_model, x0, horizon, max_duration, absorbing=False):
    s0 = most_likely_state(hsmm_model, x0)
    if absorbing:
        hsmm_model = absorbing_last_state(hsmm_model)
    alpha = _state_probabilities(hsmm_model, s0, horizon, max_duration)
    return jnp.argmax(alpha, axis=1).astype(jnp.int32)


def reference(hsmm_model: hsmm.GaussianHSMM, states: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """Paper 000 eq 14: the stepwise reference N(mu_{s_t}, Sigma_{s_t}).

    states: (T,) ints, concrete ones in 0..K-1 (ValueError naming ``states``). Returns means
    (T, D), covs (T, D, D)."""
    _validate.index("states", states, _validate.shape_of(hsmm_model.means)[0], "state index")
    return _reference(hsmm_model, states)


@boundary_jit
def _reference(hsmm_model, states):
    return hsmm_model.means[states], hsmm_model.covs[states]


@partial(jax.jit, static_argnames=("horizon", "max_duration", "order", "n_in", "absorbing"))
def _reproduce(model, frames, x0, dt, control_cost, reg, *, horizon, max_duration, order, n_in=None, absorbing=False):
    h = _in_frames(model, frames, n_in)
    states = _state_sequence(h, x0, horizon, max_duration, absorbing)
    means, covs = _reference(h, states)
    d = x0.shape[-1]
    start = jnp.concatenate([x0, jnp.zeros(((order - 1) * d,), x0.dtype)])
    tr = lqr.track_gaussian(means, covs, start, dt, order, control_cost, reg)
    return Reproduction(tr.states[1:, :d], means, covs)


def reproduce(
    model: TPHSMM,
    frames: Frames,
    x0: ArrayLike,
    horizon: int,
    max_duration: int,
    dt: float,
    order: int = 2,
    control_cost: float = 1e-3,
    reg: float = 1e-6,
    n_in: int | None = None,
    absorbing: bool = False,
) -> Reproduction:
    """Plan a motion for new frames: ``in_frames``, eq 12-14, then LQR tracking of the reference.

    model: TPHSMM; frames: Frames(A (P, D, D), b (P, D)); x0: (D,) start position (at rest; (n_in,)
    in the paper layout); horizon, max_duration, order: static ints; dt, control_cost, reg: as in
    ``jaxtele.core.lqr.track_gaussian`` (arrays or floats; may be traced); n_in: static, None or the
    paper layout's input dimension (see ``in_frames``); absorbing: static, make the state reached
    last absorbing (see ``state_sequence``). Returns ``Reproduction`` (positions (horizon, d),
    means (horizon, d), covs (horizon, d, d)). Jitted; vmap it over a leading axis of frames (and
    x0) for several goal sets. Concrete inputs are validated (the model by ``check_model``,
    transitions included; frames finite and invertible; x0 finite; dt > 0; control_cost, reg
    >= 0); ValueError naming the argument.
    """
    horizon = _validate.positive_int("horizon", horizon)
    max_duration = _validate.positive_int("max_duration", max_duration)
    order = _validate.positive_int("order", order)
    if order > 3:
        raise ValueError(f"order: expected 1, 2 or 3, got {order}")
    if n_in is not None:
        n_in = _validate.positive_int("n_in", n_in)
    frames = _check_planning(model, frames)
    _check_x0("x0", x0, _validate.shape_of(model.means)[-1] if n_in is None else n_in)
    _validate.number("dt", dt, 0.0, open_low=True)
    _validate.number("control_cost", control_cost, 0.0)
    _validate.number("reg", reg, 0.0)
    leaves = [jnp.asarray(a) for a in (*model, *frames, x0)]
    dtype = jnp.result_type(*leaves, float)
    cast = lambda t: type(t)(*(jnp.asarray(a, dtype) for a in t))
    return _reproduce(
        cast(model),
        cast(frames),
        *(jnp.asarray(v, dtype) for v in (x0, dt, control_cost, reg)),
        horizon=horizon,
        max_duration=max_duration,
        order=order,
        n_in=n_in,
        absorbing=bool(absorbing),
    )


# ----------------------------------------------------------------------------- EM


def _validate_frames(frames, dims, lead=("N",), name="frames"):
    frames = _as_frames(frames, name)
    A = _validate.array(f"{name}.A", frames.A, (*lead, "P", "D", "D"), dims=dims)
    b = _validate.array(f"{name}.b", frames.b, (*lead, "P", "D"), dims=dims)
    check_invertible(f"{name}.A", A)
    return Frames(A, b)


def check_invertible(name: str, A: ArrayLike) -> None:
    """Refuse concrete frame matrices A (..., D, D) that are singular or too ill-conditioned for
    eq 7's solve (relative smallest singular value <= 1e-10); ValueError naming the argument."""
    s = np.linalg.svd(np.asarray(A, dtype=np.float64), compute_uv=False)
    rel = s[..., -1] / np.maximum(s[..., 0], np.finfo(np.float64).tiny)
    if not np.all(rel > 1e-10):
        raise ValueError(
            f"{name}: expected invertible matrices (..., P, D, D); smallest relative singular value {rel.min():.3g}"
        )


def check_model(model: TPHSMM, name: str = "model") -> TPHSMM:
    """Check a concrete TPHSMM: shapes, finite values, init and transition rows summing to 1 with a
    zero diagonal, SPD covariances, positive dur_std (the rules it is registered with in
    ``jaxtele.core.checkpoint``); ValueError naming the field. Returns the model unchanged."""
    if not isinstance(model, TPHSMM):
        raise ValueError(f"{name}: expected a jaxtele.core.tphsmm.TPHSMM, got {type(model).__name__}")
    checkpoint.check(model, name)
    return model


def _observe_all(demos, frames):
    return jax.vmap(observe)(demos, frames)  # (N, T, P, D)


def _log_emissions(model, xi):
    return jax.vmap(emission_logpdf, in_axes=(None, None, 0))(model.means, model.covs, xi)


def _initial_model(xi, lengths, n_states, key, jitter, reg_abs, min_dur_std):
    # The HSMM time split on the frames stacked side by side; keep each frame's diagonal block.
    n, t, p, d = xi.shape
    h = hsmm.init_time_split(
        xi.reshape(n, t, p * d), lengths, n_states, key, jitter, reg=reg_abs, min_dur_std=min_dur_std
    )
    means = h.means.reshape(n_states, p, d)
    blocks = h.covs.reshape(n_states, p, d, p, d)
    covs = jnp.einsum("kpipj->kpij", blocks)
    return TPHSMM(h.init, h.trans, means, covs, h.dur_mean, h.dur_std)


def _m_step(model, stats, xi, max_duration, reg_abs, min_dur_std):
    summed, gamma = stats
    init, trans, dur_mean, dur_std = hsmm.m_step_dynamics(summed, max_duration, min_dur_std)
    # One shared state posterior, a Gaussian M-step per frame.
    per_frame = jax.vmap(hsmm.m_step_emissions, in_axes=(None, 2, None, 1, 1), out_axes=1)
    means, covs = per_frame(gamma, xi, reg_abs, model.means, model.covs)
    return TPHSMM(init, trans, means, covs, dur_mean, dur_std)


@partial(jax.jit, static_argnames=("n_states", "max_duration", "n_iter", "n_restarts"))
def fit_core(
    key: jax.Array,
    demos: jax.Array,
    frames: Frames,
    lengths: jax.Array,
    reg: float,
    min_dur_std: float,
    jitter: float,
    *,
    n_states: int,
    max_duration: int,
    n_iter: int,
    n_restarts: int,
) -> tuple[TPHSMM, jax.Array]:
    """``fit_with_history`` without validation, for use under jit / vmap.

    demos: (N, T, D) floating; frames: Frames(A (N, P, D, D), b (N, P, D)); lengths: (N,) int;
    reg, min_dur_std, jitter: (). Returns (model, loglik_per_iter (n_iter,)).
    """
    xi = _observe_all(demos, frames)
    n, t_max, p, d = xi.shape
    # Regularisation relative to the data scale seen from the frames (rotations keep it).
    reg_abs = hsmm.absolute_reg(xi.reshape(n, t_max, p * d), lengths, reg)
    spec = _em.EMModel(
        init=lambda r: _initial_model(xi, lengths, n_states, r[0], r[1], reg_abs, min_dur_std),
        e_step=lambda m: hsmm.summed_e_step(m, _log_emissions(m, xi), lengths, max_duration),
        m_step=lambda m, stats: _m_step(m, stats, xi, max_duration, reg_abs, min_dur_std),
    )
    return hsmm.fit_restarts(spec, key, jitter, demos.dtype, n_restarts, n_iter)


def fit_with_history(
    key: jax.Array,
    demos: ArrayLike,
    frames: Frames,
    n_states: int,
    max_duration: int,
    n_iter: int,
    lengths: ArrayLike | None = None,
    *,
    n_restarts: int = 4,
    reg: float = 1e-6,
    min_dur_std: float = 1.0,
    jitter: float = 0.8,
) -> tuple[TPHSMM, jax.Array]:
    """Fit a TP-HSMM by explicit-duration EM on the demonstrations seen from their frames.

    key: a jax.random key; demos: (N, T, D) in the base frame, padded to a common T;
    frames: Frames(A (N, P, D, D), b (N, P, D)), one set per demonstration (constant over time);
    n_states: K; max_duration: the longest state duration in steps (static); n_iter: EM iterations;
    lengths: (N,) valid steps in 1..T (None: all T).
    n_restarts: restarts vmapped in parallel, restart 0 from the equal time split, the others with
    split points moved by up to +-jitter/2 of a segment; the best final log-likelihood wins.
    reg: relative covariance regularisation (reg times the mean per-dimension variance of the
    observations in the frames is added to every covariance diagonal); min_dur_std: floor of
    dur_std in steps.

    The E-step is that of ``jaxtele.core.hsmm.e_step`` with log b_i(t) = sum_j log N(xi_t^(j);
    mu_i^(j), Sigma_i^(j)); the M-step re-estimates each frame's Gaussians from the shared state
    posteriors and the dynamics by ``jaxtele.core.hsmm.m_step_dynamics``.

    Returns (model, loglik_per_iter (n_iter,)): entry i is the total log-likelihood of the
    parameters entering iteration i (non-decreasing up to the moment-matched duration M-step).
    Raises ValueError naming the bad argument.
    """
    dims: dict[str, int] = {}
    settings = (n_restarts, reg, min_dur_std, jitter)
    c = hsmm.check_fit_args(demos, n_states, max_duration, n_iter, lengths, settings, data_name="demos", dims=dims)
    x = c.args.data
    fr = _validate_frames(frames, dims)
    dtype = jnp.result_type(jnp.asarray(x).dtype, jnp.asarray(fr.A).dtype, jnp.asarray(fr.b).dtype, float)
    as_x = lambda v: jnp.asarray(v, dtype)
    fr = Frames(as_x(fr.A), as_x(fr.b))
    return fit_core(key, as_x(x), fr, jnp.asarray(c.args.lengths), *map(as_x, c.settings), **c.static)


def fit(
    key: jax.Array,
    demos: ArrayLike,
    frames: Frames,
    n_states: int,
    max_duration: int,
    n_iter: int,
    lengths: ArrayLike | None = None,
    **kwargs: Any,
) -> TPHSMM:
    """Fit a TP-HSMM (see ``fit_with_history`` for the arguments); returns the model only.
    The log-likelihood curve is ``fit_with_history(...)[1]``."""
    return fit_with_history(key, demos, frames, n_states, max_duration, n_iter, lengths, **kwargs)[0]
