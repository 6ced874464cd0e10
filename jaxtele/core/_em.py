"""The EM engine shared by every model fitted by expectation-maximisation (HMM, HSMM, TP-HSMM,
and any other mixture or latent-state model, e.g. a Riemannian GMM).

The engine owns what is the same for every such model: the iteration loop (one ``lax.scan``
inside the model's jitted core, so a fit compiles once whatever the number of iterations; dynamax
issue #359 shows what a Python-level loop costs), the finite-value guard (a numerically failed
step keeps the previous parameters instead of poisoning the chain), optional early stopping, the
random restarts (a ``vmap`` over per-restart inputs), the choice of the best restart, and the
argument checks of the public ``fit`` entry points. A model supplies only its statistics and its
M-step, following dynamax's ``collect_suff_stats`` / ``m_step`` split.

Interface for a model (all pure functions, closed over the data and the settings inside the
model's own jitted core)::

    spec = EMModel(
        init=lambda r: params0,          # r: one restart's input (one row of ``restarts``,
                                         #   e.g. a key, or (key, jitter)) -> initial params
        e_step=lambda p: (stats, ll),    # sufficient statistics of all the data under p (any
                                         #   pytree) and the total log-likelihood of p, ()
        m_step=lambda p, stats: p_new,   # new params from the statistics; p is given so that a
                                         #   component without weight can keep its old value
        log_likelihood=lambda p: ll,     # total log-likelihood of p, () -- ranks the restarts;
                                         #   None: the e_step's (costs a full E-step)
    )
    result = fit(spec, restarts, n_iter, tol=None)

``params`` is any pytree of arrays (a NamedTuple model, or a tuple carrying extra state); every
leaf of ``m_step``'s output must be finite for the step to be accepted. ``restarts`` is a pytree
whose leaves have a leading axis R (R restarts); with R = 1 no batch axis is added (a size-1
vmap still costs layout changes) unless ``vmap_single`` is set. ``fit`` returns ``EMResult(params, loglik (n_iter,), n_used ())``:
loglik[i] is the total log-likelihood of the parameters entering iteration i (the E-step computes
it for free), so for exact EM the curve is non-decreasing; n_used counts the iterations whose
M-step was accepted. ``tol``: None runs all n_iter iterations; a float stops (keeps the parameters
fixed for the remaining iterations, the curve then repeats) once an iteration raises the
log-likelihood by at most tol * (|loglik| + 1).

Shared argument checks: ``check_fit_args`` (data (N, T, D), n_states, n_iter, n_restarts, reg,
lengths), ``as_float`` (integer data becomes the default float dtype).

The lower-level ``run_em`` (the scan alone) and ``best_restart`` remain for models whose loop
carries more than parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate

__all__ = [
    "EMModel",
    "EMResult",
    "FitArgs",
    "fit",
    "run_em",
    "best_restart",
    "keep_finite",
    "check_fit_args",
    "as_float",
]

P = TypeVar("P")


class EMModel(NamedTuple):
    """What a model supplies to ``fit`` (see the module docstring)."""

    init: Callable[[Any], Any]
    e_step: Callable[[Any], tuple[Any, jax.Array]]
    m_step: Callable[[Any, Any], Any]
    log_likelihood: Callable[[Any], jax.Array] | None = None


class EMResult(NamedTuple):
    """params: the best restart's final parameters; loglik: (n_iter,) its curve; n_used: () int32
    its accepted M-steps."""

    params: Any
    loglik: jax.Array
    n_used: jax.Array


def keep_finite(new: P, old: P) -> tuple[P, jax.Array]:
    """(new if every leaf of new is finite else old, ok ()). The guard of every EM step."""
    ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(new)]))
    return jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, old), ok


def run_em(step: Callable[[P], tuple[P, jax.Array]], params0: P, n_iter: int) -> tuple[P, jax.Array]:
    """Iterate ``step(params) -> (new_params, loglik_of_params)`` n_iter times in one lax.scan.

    Returns the final parameters and (n_iter,) log-likelihoods, entry i being that of the
    parameters entering iteration i.
    """

    def body(params, _):
        new, ll = step(params)
        return new, ll

    return jax.lax.scan(body, params0, None, length=n_iter)


def best_restart(params: P, logliks: jax.Array, final_loglik: jax.Array) -> tuple[P, jax.Array]:
    """Pick the restart with the highest final log-likelihood.

    params: a pytree with leading axis R (restarts); logliks: (R, n_iter); final_loglik: (R,).
    NaN scores never win. Returns the chosen parameters and its (n_iter,) curve.
    """
    score = jnp.where(jnp.isfinite(final_loglik), final_loglik, -jnp.inf)
    best = jnp.argmax(score)
    return jax.tree_util.tree_map(lambda a: a[best], params), logliks[best]


def _guarded_step(spec: EMModel):
    def step(params):
        stats, ll = spec.e_step(params)
        new, ok = keep_finite(spec.m_step(params, stats), params)
        return (new, ok), ll

    return step


def _iterate(spec: EMModel, params0, n_iter: int, tol):
    step = _guarded_step(spec)
    if tol is None:

        def plain(carry):
            params, used = carry
            (new, ok), ll = step(params)
            return (new, used + ok.astype(jnp.int32)), ll

        (params, used), curve = run_em(plain, (params0, jnp.zeros((), jnp.int32)), n_iter)
        return params, curve, used

    def stopping(carry):
        params, prev, done, used = carry
        (new, ok), ll = step(params)
        # stop once an iteration gains at most tol (relative); later steps keep the parameters
        done_now = done | ((ll - prev) <= tol * (jnp.abs(ll) + 1.0))
        keep = done_now | ~ok
        nxt = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, b, a), new, params)
        return (nxt, jnp.where(done, prev, ll), done_now, used + jnp.where(keep, 0, 1)), ll

    ll0 = jnp.asarray(-jnp.inf, jnp.result_type(*jax.tree_util.tree_leaves(params0), float))
    carry0 = (params0, ll0, jnp.array(False), jnp.zeros((), jnp.int32))
    (params, _, _, used), curve = run_em(stopping, carry0, n_iter)
    return params, curve, used


def fit(spec: EMModel, restarts: Any, n_iter: int, tol: float | None = None, *, vmap_single: bool = False) -> EMResult:
    """Run EM from every restart and keep the best (see the module docstring). Call it inside the
    model's jitted core; n_iter is static, tol None or a () float (may be traced). vmap_single:
    also vmap a single restart (R = 1) instead of running it unbatched; the two agree to rounding,
    and hsmm / tphsmm keep the vmap so that their fits reproduce the recorded results bitwise."""
    score = spec.log_likelihood
    if score is None:
        score = lambda p: spec.e_step(p)[1]

    def one_restart(r):
        params, curve, used = _iterate(spec, spec.init(r), n_iter, tol)
        return params, curve, score(params), used

    n_restarts = jax.tree_util.tree_leaves(restarts)[0].shape[0]
    if n_restarts == 1 and not vmap_single:  # no batch axis: a size-1 vmap costs layout changes
        first = jax.tree_util.tree_map(lambda a: a[0], restarts)
        params, curves, final, used = jax.tree_util.tree_map(lambda a: a[None], one_restart(first))
    else:
        params, curves, final, used = jax.vmap(one_restart)(restarts)
    (best, n_used), curve = best_restart((params, used), curves, final)
    return EMResult(best, curve, n_used)


# ----------------------------------------------------------------------------- argument checks


class FitArgs(NamedTuple):
    """Checked arguments of a fit: data (N, T, D) NumPy, lengths (N,) int32 in 1..T, the ints and
    the relative regularisation, and the named dimensions {"N", "T", "D"}."""

    data: np.ndarray
    lengths: np.ndarray
    n_states: int
    n_iter: int
    n_restarts: int
    reg: float
    dims: dict


def check_fit_args(
    data: ArrayLike,
    n_states: int,
    n_iter: int,
    lengths: ArrayLike | None,
    n_restarts: int,
    reg: float,
    *,
    data_name: str = "data",
    dims: dict | None = None,
) -> FitArgs:
    """The checks every EM fit shares; ValueError naming the argument. dims: shared named
    dimensions (filled with N, T, D), e.g. to check frames against the data afterwards."""
    dims = {} if dims is None else dims
    x = _validate.array(data_name, data, ("N", "T", "D"), dims=dims)
    n_states = _validate.positive_int("n_states", n_states)
    n_iter = _validate.positive_int("n_iter", n_iter)
    n_restarts = _validate.positive_int("n_restarts", n_restarts)
    reg = _validate.positive_float("reg", reg)
    ln = _validate.lengths("lengths", lengths, dims["N"], dims["T"])
    return FitArgs(x, ln, n_states, n_iter, n_restarts, reg, dims)


def as_float(x: ArrayLike) -> jax.Array:
    """x as a JAX array of a floating dtype (integers become the default float)."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x
