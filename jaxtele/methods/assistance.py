"""Operation assistance (paper 000, "Operation assistance", eq 22-29) and Algorithm 1 as one update.

The model is a TP-HSMM in the paper's layout (eq 6, ``jaxtele.core.tphsmm.paper_layout``): state i
seen from frame j is the JOINT Gaussian of [xi^I; xi^Oj], the end-effector position in the base
frame and in frame j, so that each moved Gaussian (eq 8) splits as in eq 9 into the input block
(mu_i^I, Sigma_i^I), the output block (mu_i^Oj, Sigma_i^Oj) and the cross-covariance Sigma_i^OIj.

Given the operator's input position p (already mapped to the robot's base frame, eq 1-5,
``jaxtele.methods.mapping``):

- eq 23-26, per frame j: Gaussian mixture regression of the frame-j coordinate (moved to the base
  frame) on p, ``jaxtele.core.gaussian.gmr`` with in_dims = the input block and out_dims = the output
  block: h_i(p) proportional to w_i N(p; mu_i^I, Sigma_i^I), mu_i^Oj(p) = mu_i^Oj +
  Sigma_i^OIj (Sigma_i^I)^-1 (p - mu_i^I), Sigma_i^Oj(p) = Sigma_i^Oj - Sigma_i^OIj
  (Sigma_i^I)^-1 Sigma_i^IOj, and the moments of the mixture (law of total covariance). The paper
  prints Sigma_i^Oj where the cross-covariance Sigma_i^OIj belongs in the two conditional
  formulas (and Sigma_i^Oj Sigma_i^I^-1 Sigma_i^I in the covariance); the standard conditional
  is used here.
- eq 27-28: the product of the P per-frame conditionals, N(mu_hat, Sigma_hat)
  (``jaxtele.core.gaussian.product``), the most likely desired position given p.
- eq 29: M_t = alpha mu_hat + (1 - alpha) p (``jaxtele.methods.arbitration.blend``), position only.

State weights w_i of h_i. The paper writes pi_i, the initial-state prior. For the left-right
models of the paper's experiments (and of EM started from a time split) pi is nearly one-hot on
the first state, which would make h_i(p) = [1, 0, ...] for every p: the regression would always
return the first state's conditional and ignore where along the motion p is. What eq 26 needs is
the prior probability that a position of the motion belongs to state i, i.e. the state's share of
the time: for demonstrations that visit each state once, w_i = dur_mean_i / sum_k dur_mean_k (the
HSMM's average state occupancy, also what the EM mixture of the time points weights each state
by). That is the default, ``weights="durations"``; ``weights="init"`` uses pi_i as printed, and
an explicit (K,) array is also accepted.

``shared_control_step`` is Algorithm 1 as one pure update: the predictor of ``jaxtele.methods.goals``
(lines 1-7), the confidence switch of eq 21 (``jaxtele.methods.arbitration.confidence_switch``, lines 8-10),
the assistance for the predicted goal (eq 28, lines 11-12) and the blend of eq 29 (line 13).
``tphsmm_assist_commands`` gives the assistive target for every goal, for any arbiter of
``jaxtele.methods.arbitration`` (``update(state, belief, operator_cmd, assist_cmds)``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate, gaussian, tphsmm
from jaxtele.core.tphsmm import Frames
from jaxtele.methods import arbitration, goals
from jaxtele.methods.arbitration import ArbiterState
from jaxtele.methods.predictors import Belief

__all__ = [
    "state_weights",
    "frame_conditionals",
    "tphsmm_assist",
    "tphsmm_assist_commands",
    "assisted_target",
    "SharedControlParams",
    "SharedControlConfig",
    "SharedControlState",
    "make_shared_control_config",
    "shared_control_init",
    "shared_control_step",
]


def state_weights(model: tphsmm.TPHSMM, weights: str | ArrayLike = "durations") -> jax.Array:
    """The state weights w (K,) of eq 26: "durations" (default) dur_mean / sum(dur_mean), the
    average state occupancy; "init" the model's pi; or an explicit (K,) array (normalised here)."""
    if isinstance(weights, str):
        if weights == "durations":
            w = jnp.maximum(jnp.asarray(model.dur_mean), 0.0)
        elif weights == "init":
            w = jnp.asarray(model.init)
        else:
            raise ValueError(f"weights: expected 'durations', 'init' or an array (K,), got {weights!r}")
    else:
        w = jnp.asarray(weights)
    total = jnp.sum(w)
    return w / jnp.where(total > 0, total, 1.0)


def _moved(model, frames):
    move = jax.vmap(gaussian.transform)  # over frames
    return jax.vmap(lambda m, c: move(m, c, frames.A, frames.b))(model.means, model.covs)


def frame_conditionals(
    model: tphsmm.TPHSMM, frames: Frames, p: ArrayLike, n_in: int, weights: str | ArrayLike = "durations"
) -> tuple[jax.Array, jax.Array]:
    """Eq 23-26: N(mu_t^Oj, Sigma_t^Oj), the frame-j coordinate (in the base frame) given p, for every frame.

    model: TPHSMM in the paper layout (means (K, P, 2d)); frames: Frames(A (P, 2d, 2d), b (P, 2d))
    (``jaxtele.core.tphsmm.paper_frames``); p: (d,) operator position in the base frame; n_in: static d.
    Returns means (P, d), covs (P, d, d).
    """
    means, covs = _moved(model, frames)  # (K, P, 2d), (K, P, 2d, 2d)
    w = state_weights(model, weights)
    in_dims = tuple(range(n_in))
    out_dims = tuple(range(n_in, 2 * n_in))
    per_frame = jax.vmap(lambda m, c: gaussian.gmr(w, m, c, p, in_dims, out_dims), in_axes=(1, 1))
    return per_frame(means, covs)


def _check_assist(model, frames, p, n_in, lead=()):
    n_in = _validate.positive_int("n_in", n_in)
    goals.check_model(model)
    dm = int(np.shape(model.means)[-1])
    if dm != 2 * n_in:
        raise ValueError(
            f"n_in: the paper layout needs model dimension 2 * n_in = {2 * n_in}, the model has dimension {dm}"
        )
    if _validate.is_concrete(p):
        _validate.array("p", p, (n_in,))
    elif np.shape(p) != (n_in,):
        raise ValueError(f"p: expected shape ({n_in},), got {np.shape(p)}")
    return n_in


def tphsmm_assist(
    model: tphsmm.TPHSMM,
    frames: Frames,
    p: ArrayLike,
    n_in: int,
    *,
    weights: str | ArrayLike = "durations",
    reg: ArrayLike = 1e-6,
) -> tuple[jax.Array, jax.Array]:
    """Eq 23-28: the desired position N(mu_hat, Sigma_hat) given the operator input p.

    model: TPHSMM in the paper layout (``jaxtele.core.tphsmm.paper_layout``, dimension 2d); frames:
    Frames(A (P, 2d, 2d), b (P, 2d)) of the (predicted) goal; p: (d,); n_in: static int d;
    weights: see ``state_weights``; reg: () >= 0 added to each per-frame conditional covariance
    before the product (keeps it positive-definite when a frame's conditional is degenerate).
    Returns mu_hat (d,), Sigma_hat (d, d). jit / vmap / grad friendly.
    """
    frames = Frames(*frames)
    n_in = _check_assist(model, frames, p, n_in)
    m, c = frame_conditionals(model, frames, jnp.asarray(p), n_in, weights)
    c = gaussian.regularize(c, reg)
    return gaussian.product(m, c)


def tphsmm_assist_commands(
    model: tphsmm.TPHSMM, goal_frames: Frames, p: ArrayLike, n_in: int, **settings: Any
) -> jax.Array:
    """The assistive target mu_hat of eq 28 for every candidate goal: (G, d).

    goal_frames: Frames(A (G, P, 2d, 2d), b (G, P, 2d)); settings: the keywords of
    ``tphsmm_assist`` (weights, reg), passed to it for each goal; the rest as in
    ``tphsmm_assist``. Feed it as ``assist_cmds`` to any ``jaxtele.methods.arbitration`` arbiter
    (position commands).
    """
    goal_frames = Frames(*goal_frames)
    n_in = _check_assist(model, goal_frames, p, n_in)
    one = lambda A, b: tphsmm_assist(model, Frames(A, b), p, n_in, **settings)[0]
    return jax.vmap(one)(goal_frames.A, goal_frames.b)


def assisted_target(p: ArrayLike, mu_hat: ArrayLike, alpha: ArrayLike) -> jax.Array:
    """Eq 29: M_t = alpha mu_hat + (1 - alpha) p (``jaxtele.methods.arbitration.blend``). alpha = 0 gives p."""
    return arbitration.blend(p, mu_hat, alpha)


# ----------------------------------------------------------------------------- Algorithm 1


class SharedControlParams(NamedTuple):
    """The continuous parameters of Algorithm 1 (a pytree: jit, vmap and grad over any of them).

    model: TPHSMM in the paper layout; beta: () eq 18; alpha: () eq 29 assistance level;
    threshold: () eq 21 T on the normalised confidence scale; prior: None or (G,) P(G).
    """

    model: tphsmm.TPHSMM
    beta: jax.Array
    alpha: jax.Array
    threshold: jax.Array
    prior: jax.Array | None = None


class SharedControlConfig(NamedTuple):
    """Static settings of Algorithm 1: goals: ``jaxtele.methods.goals.Config`` (with n_in set);
    streaming / max_steps: the predictor form (``jaxtele.methods.goals.tphsmm_predictor``); replan: plan
    again at every step from the frames given (recompute form only, moving frames); planned: the
    plans are made by ``shared_control_init`` (start or plans given there) instead of at the
    first step (faster under vmap, see ``jaxtele.methods.goals.predictor_update``);
    smooth / sharpness: sigmoid switch and belief-weighted assistance instead of the hard ones
    (``jaxtele.methods.arbitration``); weights, assist_reg: of ``tphsmm_assist``."""

    goals: goals.Config
    streaming: bool = True
    max_steps: int = 128
    replan: bool = False
    planned: bool = False
    smooth: bool = False
    sharpness: float = 50.0
    weights: str = "durations"
    assist_reg: float = 1e-6


class SharedControlState(NamedTuple):
    predictor: goals.PredictorState
    arbiter: ArbiterState


def make_shared_control_config(
    model: tphsmm.TPHSMM,
    max_duration: int,
    n_in: int | None,
    *,
    streaming: bool = True,
    max_steps: int = 128,
    replan: bool = False,
    planned: bool = False,
    smooth: bool = False,
    sharpness: float = 50.0,
    weights: str = "durations",
    assist_reg: float = 1e-6,
    **kw: Any,
) -> SharedControlConfig:
    """Validated ``SharedControlConfig``; kw: the planning / DTW settings of ``jaxtele.methods.goals.Config``."""
    cfg = goals.make_config(model, max_duration, n_in=n_in, **kw)
    if streaming and (replan or cfg.band is not None):
        raise ValueError("streaming: replan and band need the recompute form (streaming=False)")
    if weights not in ("durations", "init"):
        raise ValueError(f"weights: expected 'durations' or 'init', got {weights!r}")
    if replan and planned:
        raise ValueError("planned: plans made in advance are not used when replanning at every step")
    return SharedControlConfig(
        cfg,
        bool(streaming),
        _validate.positive_int("max_steps", max_steps),
        bool(replan),
        bool(planned),
        bool(smooth),
        _validate.positive_float("sharpness", sharpness),
        weights,
        _validate.positive_float("assist_reg", assist_reg, strict=False),
    )


def shared_control_init(
    params: SharedControlParams,
    goal_frames: Frames,
    config: SharedControlConfig,
    start: ArrayLike | None = None,
    plans: ArrayLike | None = None,
) -> SharedControlState:
    """Initial ``SharedControlState``. goal_frames: Frames (G, ...) (their shapes fix G);
    start: None or (d,) S known in advance (then the plans are made here), or plans: None or
    (G, horizon + 1, d) made in advance by ``jaxtele.methods.goals.plan_goals`` with ``config.goals``
    (see ``jaxtele.methods.goals.tphsmm_predictor``); either one exactly when ``config.planned``."""
    cfg = config.goals
    d = cfg.n_in
    G = np.shape(goal_frames.A)[0]
    dtype = jnp.result_type(params.model.means, float)
    if start is not None and plans is not None:
        raise ValueError("plans: give either start or plans, not both")
    if config.planned != (start is not None or plans is not None):
        raise ValueError(
            f"start: give start or plans exactly when the config says planned=True (planned={config.planned})"
        )
    if plans is not None:
        want = (G, cfg.horizon + 1, d)
        if tuple(np.shape(plans)) != want:
            raise ValueError(f"plans: expected shape (G, horizon + 1, d) = {want}, got {np.shape(plans)}")
        plans = jnp.asarray(plans, dtype)
    if start is not None:
        plans = goals.plan_goals(params.model, goal_frames, jnp.asarray(start, dtype), cfg)
    pred = goals.predictor_init(
        G,
        d,
        cfg,
        dtype,
        streaming=config.streaming,
        max_steps=config.max_steps,
        plans=plans,
        log_p=goals.log_prior(params.prior, G, dtype),
    )
    arb = arbitration.confidence_switch(0.0, 0.0).init(jnp.zeros((d,), dtype))
    return SharedControlState(pred, arb)


def shared_control_step(
    state: SharedControlState,
    p: ArrayLike,
    goal_frames: Frames,
    params: SharedControlParams,
    config: SharedControlConfig,
) -> tuple[SharedControlState, jax.Array, Belief, jax.Array]:
    """Algorithm 1 as one pure update: (state, p, goal frames, params) -> (state, M_t, belief, alpha).

    state: ``SharedControlState``; p: (d,) the operator's position in the base frame (eq 22's
    p_b^r; it is also the observed end-effector position fed to the predictor); goal_frames:
    Frames(A (G, P, 2d, 2d), b (G, P, 2d)) now; params: ``SharedControlParams``; config:
    ``SharedControlConfig`` (static).
    Lines 1-7: predictor update, belief and confidence; line 8-10 / eq 21: alpha_t = alpha if
    conf >= T else 0 (smooth: alpha * sigmoid((conf - T) * sharpness)); lines 11-12: the assistive
    target of eq 28 for the predicted goal (smooth: the belief-weighted mean over goals);
    line 13 / eq 29: M_t = (1 - alpha_t) p + alpha_t mu_hat.
    Returns (state, M_t (d,), Belief, alpha_t ()). Differentiable in params (use gamma for smooth
    DTW and smooth=True for a smooth switch).
    """
    cfg = config.goals
    p = jnp.asarray(p)
    G = goal_frames.A.shape[0]
    dtype = jnp.result_type(params.model.means, float)
    log_p = goals.log_prior(params.prior, G, dtype)
    pred, belief = goals.predictor_update(
        state.predictor,
        p,
        params.model,
        goal_frames,
        params.beta,
        log_p,
        cfg,
        streaming=config.streaming,
        planned=config.planned,
        replan=config.replan,
    )
    assist = tphsmm_assist_commands(
        params.model, goal_frames, p, cfg.n_in, weights=config.weights, reg=config.assist_reg
    )
    arb = arbitration.confidence_switch(
        params.alpha, params.threshold, smooth=config.smooth, sharpness=config.sharpness
    )
    arb_state, command, alpha_t = arb.update(state.arbiter, belief, p, assist)
    return SharedControlState(pred, arb_state), command, belief, alpha_t
