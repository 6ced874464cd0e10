"""Goal prediction with a TP-HSMM as motion planner and DTW as similarity (paper 000, "Target
prediction", eq 15-21, Algorithm 1 lines 1-7).

For every candidate goal G (one set of task frames per goal), the TP-HSMM is moved to G's frames
and fused (eq 8-11, ``jaxtele.core.tphsmm.in_frames``) and plans the motion S -> G from the first
observed position S (eq 12-14 and LQR tracking, ``jaxtele.core.tphsmm.reproduce``). With C the current
position and D the point of that plan closest to C, the observed S -> C and the planned S -> D are
compared by DTW; the similarity is C_G = -DTW (eq 17), the likelihood exp(beta C_G) normalised over
the goals (eq 18), and the posterior P(G | S -> C) proportional to exp(beta C_G) P(G) (eq 19,
computed as a softmax of beta C_G + log P(G) in log space).

Details the paper leaves open, and what jaxtele does:

- The plan is ``[S, reproduce(...).positions]``: S itself is its first point (the LQR rollout
  starts at S and its positions are the states after each control), so M = horizon + 1 points.
  With nothing but S observed, every goal has distance 0 and the posterior is the prior.
- DTW is ``jaxtele.core.dtw``'s: the minimal accumulated SQUARED Euclidean cost over warping paths
  (units of length^2, growing with the number of observed steps, so beta is in 1/length^2 and the
  posterior sharpens as the motion goes on, as in the paper's Fig. 4). ``gamma=None`` uses hard
  DTW; a float gamma > 0 uses soft-DTW (differentiable in beta, the positions and the frames;
  soft-DTW can be negative, which is fine for C_G).
- The distance to the plan's prefix S -> D is read from the last row of the DTW recursion of the
  observed path against the whole plan (row[j] = DTW(observed, plan[:j])), so one pass serves
  every D. The streaming predictor keeps that row and advances it in O(M) per new position
  (``jaxtele.core.dtw.dtw_step`` / ``soft_dtw_step``).
- The learned transition row of the state reached last may point back to an earlier state (the
  final segment of every demonstration is censored); by default (``absorbing=True``) the planner
  makes that state absorbing (``jaxtele.core.tphsmm.absorbing_last_state``), so a plan longer than the
  expected total duration waits at the goal instead of jumping back. The default horizon is
  ceil(1.25 * sum_i dur_mean_i), the expected total duration plus a margin for the LQR to settle.
- Forgetting DTW (``discount``, ours; default None, paper 000's eq 17). With a discount
  lambda in (0, 1] the cost of a warping path is sum over its cells (i, j) of lambda^(n - i) c(i, j)
  (n observed points, i = 1..n the observed index), so the minimum is still one row recursion:
  R_n[j] = c(n, j) + min(lambda R_{n-1}[j-1], lambda R_{n-1}[j], R_n[j-1]) (the previous row scaled
  once per new point; R_n[0] stays the border). lambda = 1 is the paper's DTW (the same numbers:
  the scaling multiplies by 1.0); a small lambda keeps about 1 / (1 - lambda) recent points, and as
  lambda -> 0 the cost is the squared distance of C to D alone. With soft-DTW the same scaled
  recursion is used (it tends to the hard one as gamma -> 0). ``normalise`` then divides by the
  discounted count sum_{i<n} lambda^i (``discounted_count``). The discount may be traced (sweeps,
  ``jaxtele tune``): the reach recipe's ``[predictor] discount``.
- The optional Sakoe-Chiba ``band`` (the definition of ``jaxtele.core.dtw``, applied to the observed
  path against the prefix S -> D) is available in the batch and recompute forms only; a band too
  narrow for some goal leaves that goal at distance ``jaxtele.core.dtw.BIG`` (probability ~0).

Confidence (eq 20). The paper prints conf = sum_G P log P, which is minus the entropy and <= 0.
jaxtele exposes the normalised version conf_ours = 1 + (sum_G p log p) / log|G| = 1 - H(p)/log|G|
in [0, 1] (0 for the uniform belief, 1 for a point mass), computed on the posterior of eq 19
(which is the paper's likelihood of eq 18 when the prior is uniform): ``confidence``, which is
``jaxtele.methods.predictors.confidence`` (imported here under the paper's name). The mode switch of
eq 21, assist iff conf >= T, is ``mode``, which is ``jaxtele.methods.arbitration.switch`` (1.0 iff
conf >= threshold; ``smooth=True``: sigmoid((conf - T) * sharpness)). A paper threshold T_paper on
its scale maps to T = 1 + T_paper / log|G|.

Public functions:

    tphsmm_dtw_posterior(model, observed (T,D), goal_frames (Frames with leading axis G), beta,
                         max_duration, prior=None, *, discount=None, **kw) -> (G,)
    tphsmm_predictor(model, goal_frames, beta, max_duration, prior=None, *, streaming=True,
                     max_steps=128, start=None, plans=None, discount=None, **kw) -> Predictor
    plan_goals(model, goal_frames, start, config) -> (G, M, D)
    confidence(probs) -> ();  mode(conf, threshold, smooth=False, sharpness=50.0) -> ()

Cost per update: streaming O(G M) (one DTW row step per goal); recompute O(G B M) for a buffer
of B positions; a plan is one LQR solve of M steps per goal, made once (at the first update, at
``init`` with ``start=``, or given with ``plans=``). Under ``vmap`` with a batched state, the
first-update ``lax.cond`` becomes a select and then plans at EVERY step; a batched closed loop
should pass ``start=`` or ``plans=`` (``experiments/bench_goals.py predictor_update`` measures all
three).

``**kw`` are the planning and DTW settings of ``Config`` (horizon, dt, order, control_cost, reg,
n_in, gamma, band, absorbing, normalise, align); ``make_config`` validates them. The model may be either layout of
``jaxtele.core.tphsmm``: the general one (n_in=None) or the paper's 2d-dimensional one (n_in=d).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import ArrayLike

from jaxtele.core import _validate, dtw, tphsmm
from jaxtele.core._validate import boundary_jit
from jaxtele.core.numerics import exprel, floored_log, log1p_ratio
from jaxtele.core.tphsmm import Frames
from jaxtele.methods.arbitration import switch as mode
from jaxtele.methods.predictors import Belief, Predictor, confidence, hold_if_nonfinite, uniform_belief

__all__ = [
    "Config",
    "PredictorState",
    "make_config",
    "plan_goals",
    "init_rows",
    "prefix_rows",
    "closest_index",
    "posterior_from_rows",
    "tphsmm_dtw_posterior",
    "tphsmm_predictor",
    "predictor_init",
    "predictor_update",
    "confidence",
    "mode",
    "check_goal_frames",
    "check_model",
    "log_prior",
    "check_discount",
    "discounted_count",
]


class Config(NamedTuple):
    """Static settings of the planner and the DTW (hashable; pass to jitted functions as static).

    max_duration: HSMM duration support (as in the fit); horizon: plan steps (the plan has
    horizon + 1 points, S first); dt, order, control_cost, reg: the LQR tracking of
    ``jaxtele.core.tphsmm.reproduce`` (dt is the sampling period of the observed positions, i.e. of the
    demonstrations); n_in: None, or d for a model in the paper's layout; gamma: None (DTW) or the
    soft-DTW smoothing; band: None or a Sakoe-Chiba half-width (batch / recompute only);
    absorbing: make the state reached last absorbing in the planner; normalise: divide the DTW
    cost by n |D_end - S|^2 (n observed points, D_end the plan's last point), so beta is unitless
    and does not grow with the sampling rate or the squared length unit (default False
    is paper 000's eq 17); align: "closest" (paper 000: D is the plan point closest to C) or
    "time" (D is the plan point at the step of C, plan[min(n - 1, M - 1)]).
    """

    max_duration: int
    horizon: int
    dt: float = 0.05
    order: int = 2
    control_cost: float = 1e-3
    reg: float = 1e-6
    n_in: int | None = None
    gamma: float | None = None
    band: int | None = None
    absorbing: bool = True
    normalise: bool = False
    align: str = "closest"


def _model_dim(model):
    return int(np.shape(model.means)[-1])


def make_config(
    model: tphsmm.TPHSMM,
    max_duration: int,
    *,
    horizon: int | None = None,
    dt: float = 0.05,
    order: int = 2,
    control_cost: float = 1e-3,
    reg: float = 1e-6,
    n_in: int | None = None,
    gamma: float | None = None,
    band: int | None = None,
    absorbing: bool = True,
    normalise: bool = False,
    align: str = "closest",
) -> Config:
    """Validated ``Config``. horizon=None: ceil(1.25 * sum(model.dur_mean)) (needs a concrete model).

    Raises ValueError naming the bad argument.
    """
    max_duration = _validate.positive_int("max_duration", max_duration)
    if horizon is None:
        if not _validate.is_concrete(model.dur_mean):
            raise ValueError("horizon: give it explicitly when the model is traced (jit / vmap)")
        total = float(np.sum(np.asarray(model.dur_mean, dtype=np.float64)))
        if not np.isfinite(total):
            raise ValueError("model.dur_mean: contains non-finite values")
        horizon = max(1, int(math.ceil(1.25 * total)))
    horizon = _validate.positive_int("horizon", horizon)
    order = _validate.positive_int("order", order)
    if order > 3:
        raise ValueError(f"order: expected 1, 2 or 3, got {order}")
    dt = _validate.positive_float("dt", dt)
    control_cost = _validate.positive_float("control_cost", control_cost)
    reg = _validate.positive_float("reg", reg, strict=False)
    if n_in is not None:
        n_in = _validate.positive_int("n_in", n_in)
        if _model_dim(model) != 2 * n_in:
            raise ValueError(
                f"n_in: the paper layout needs model dimension 2 * n_in = {2 * n_in}, "
                f"the model has dimension {_model_dim(model)}"
            )
    if gamma is not None:
        gamma = _validate.positive_float("gamma", gamma)
    if band is not None:
        band = _validate.positive_int("band", band, minimum=0)
    if align not in ("closest", "time"):
        raise ValueError(f"align: expected 'closest' or 'time', got {align!r}")
    if band is not None and align != "closest":
        raise ValueError("align: a band is drawn for the closest plan point; use align='closest'")
    return Config(
        max_duration, horizon, dt, order, control_cost, reg, n_in, gamma, band, bool(absorbing), bool(normalise), align
    )


def check_goal_frames(goal_frames: Frames, dim: int, n_frames: int | None = None, name: str = "goal_frames") -> Frames:
    """Validate goal frames Frames(A (G, P, dim, dim), b (G, P, dim)) at the Python boundary:
    at least one goal, the model's frame count and dimension, finite values, invertible A."""
    if not isinstance(goal_frames, Frames):
        try:
            A, b = goal_frames
        except (TypeError, ValueError):
            raise ValueError(
                f"{name}: expected Frames(A (G, P, D, D), b (G, P, D)), got {type(goal_frames).__name__}"
            ) from None
        goal_frames = Frames(A, b)
    shape_a, shape_b = np.shape(goal_frames.A), np.shape(goal_frames.b)
    if len(shape_a) != 4 or len(shape_b) != 3:
        raise ValueError(
            f"{name}: expected A (G, P, {dim}, {dim}) and b (G, P, {dim}) (leading axis G "
            f"= goals), got A {shape_a} and b {shape_b}"
        )
    if shape_a[0] == 0 or shape_b[0] == 0:
        raise ValueError(f"{name}: expected at least one goal (G >= 1), got A {shape_a}")
    P = "P" if n_frames is None else n_frames
    dims: dict = {}
    concrete = _validate.is_concrete(goal_frames)
    fake = (lambda a: np.broadcast_to(np.zeros((), np.float32), np.shape(a))) if not concrete else (lambda a: a)
    A = _validate.array(f"{name}.A", fake(goal_frames.A), ("G", P, dim, dim), dims=dims, finite=concrete)
    _validate.array(f"{name}.b", fake(goal_frames.b), ("G", P, dim), dims=dims, finite=concrete)
    if concrete:
        tphsmm.check_invertible(f"{name}.A", A)
    return goal_frames


def log_prior(prior: ArrayLike | None, n_goals: int, dtype: Any) -> jax.Array:
    """log P(G) (G,) from prior probabilities (None: uniform, returned as zeros: the softmax does
    not see a constant). Zero probabilities get a floor (log of the smallest normal) so that no
    -inf enters the softmax."""
    if prior is None:
        return jnp.zeros((n_goals,), dtype)
    return floored_log(jnp.asarray(prior, dtype))


def _check_prior(prior, n_goals):
    if prior is None or not _validate.is_concrete(prior):
        return prior
    p = _validate.probabilities("prior", prior)
    if p.shape != (n_goals,):
        raise ValueError(f"prior: expected shape ({n_goals},), one probability per goal, got {p.shape}")
    return p


def _check_beta(beta):
    if _validate.is_concrete(beta):
        if np.ndim(beta) != 0:
            raise ValueError(f"beta: expected a scalar, got shape {np.shape(beta)}")
        _validate.positive_float("beta", beta, strict=False)


def check_discount(discount: ArrayLike | None) -> ArrayLike | None:
    """Validate the forgetting discount at the Python boundary: None, or a scalar in (0, 1] (traced
    values: the shape only). Raises ValueError naming ``discount``."""
    if discount is None:
        return None
    if np.ndim(discount) != 0:
        raise ValueError(f"discount: expected a scalar in (0, 1], got shape {np.shape(discount)}")
    if _validate.is_concrete(discount):
        value = float(np.asarray(discount))
        if not (0.0 < value <= 1.0):
            raise ValueError(f"discount: expected a value in (0, 1] (1: no forgetting), got {value}")
    return discount


def check_model(model: tphsmm.TPHSMM) -> tuple[int, int]:
    """Check the TP-HSMM of a predictor: the type and shapes always, the values (``jaxtele.core.tphsmm.
    check_model``: probabilities, SPD covariances, ...) when concrete. Returns (P, D)."""
    if not isinstance(model, tphsmm.TPHSMM):
        raise ValueError(f"model: expected a jaxtele.core.tphsmm.TPHSMM, got {type(model).__name__}")
    if np.ndim(model.means) != 3:
        raise ValueError(f"model.means: expected shape (K, P, D), got {np.shape(model.means)}")
    if _validate.is_concrete(model):
        _validate.once(tphsmm.check_model, model)
    return np.shape(model.means)[1], np.shape(model.means)[2]


# ----------------------------------------------------------------------------- core (pure, jittable)


def _dtype(*xs):
    return jnp.result_type(*[jnp.asarray(x) for x in jax.tree_util.tree_leaves(xs)], float)


@partial(jax.jit, static_argnames=("config",))
def plan_goals(model: tphsmm.TPHSMM, goal_frames: Frames, start: jax.Array, config: Config) -> jax.Array:
    """Algorithm 1 lines 1-3: the plan S -> G for every goal. Jitted (config static); vmap friendly.

    model: TPHSMM; goal_frames: Frames(A (G, P, Dm, Dm), b (G, P, Dm)); start: (d,) the position S;
    config: ``Config``. Returns (G, M, d) with M = config.horizon + 1 and plans[:, 0] = S.
    """
    c = config

    def one(frames):
        rep = tphsmm.reproduce(
            model,
            frames,
            start,
            c.horizon,
            c.max_duration,
            c.dt,
            c.order,
            c.control_cost,
            c.reg,
            n_in=c.n_in,
            absorbing=c.absorbing,
        )
        return jnp.concatenate([start[None].astype(rep.positions.dtype), rep.positions], axis=0)

    return jax.vmap(one)(goal_frames)


def _step(row, x_new, plan, gamma):
    if gamma is None:
        return dtw.dtw_step(row, x_new, plan)
    return dtw.soft_dtw_step(row, x_new, plan, gamma)


def _step_all(rows, x_new, plans, gamma, discount=None):
    # The discount scales every earlier observed row once per new point, so a cell of row i weighs
    # discount^(n - i) in row n (module docstring); row[0] stays 0 (start) or BIG (border, reset by the step).
    if discount is not None:
        rows = rows * discount
    return jax.vmap(lambda r, p: _step(r, x_new, p, gamma))(rows, plans)


def discounted_count(n: ArrayLike, discount: ArrayLike | None = None) -> jax.Array:
    """The weight of n observed points under the forgetting discount: sum_{i<n} discount^i
    ((1 - discount^n) / (1 - discount); n itself without a discount or at discount 1). n: () int;
    discount: None or () in (0, 1]. The normaliser of ``normalise`` with forgetting."""
    n = jnp.asarray(n)
    if discount is None:
        return n
    lam = jnp.asarray(discount)
    lam = lam.astype(jnp.result_type(lam, float))
    nf = n.astype(lam.dtype)
    # (1 - lam^n) / (1 - lam) = -expm1(n log lam) / (1 - lam), factored into two ratios that stay
    # accurate (value and derivative) as lam -> 1 for every n (the 0/0 at lam = 1 is n, d/dlam n (n - 1) / 2)
    d = 1.0 - lam
    log_lam = jnp.log1p(-d)
    return nf * exprel(nf * log_lam) * log1p_ratio(d)


@boundary_jit
def init_rows(plans: jax.Array) -> jax.Array:
    """Row 0 of the DTW recursion for every plan: (G, M+1)."""
    return jax.vmap(dtw.dtw_init_row)(plans)


@boundary_jit
def closest_index(plans: jax.Array, position: jax.Array) -> jax.Array:
    """0-based index of D, the plan point closest to C = position, per goal. plans: (G, M, d),
    position: (d,). Returns (G,) int32 (the first of ties)."""
    d2 = jnp.sum((plans - position) ** 2, axis=-1)
    return jnp.argmin(d2, axis=-1).astype(jnp.int32)


def _in_band(i, n, m_prefix, band, m):
    """Mask (G, M) of plan columns j = 1..M kept in row i (1-based) for a path of n observed points
    against prefixes of m_prefix (G,) points (``jaxtele.core.dtw`` band definition)."""
    j = jnp.arange(1, m + 1)[None, :]
    mp = m_prefix[:, None]
    lhs = jnp.abs((i - 1) * (mp - 1) - (j - 1) * (n - 1))
    return lhs <= band * (jnp.minimum(n, mp) - 1)


@partial(boundary_jit, static_argnames=("gamma", "band"))
def prefix_rows(
    observed: jax.Array,
    n_valid: ArrayLike,
    plans: jax.Array,
    gamma: float | None = None,
    band: int | None = None,
    idx: jax.Array | None = None,
    discount: ArrayLike | None = None,
) -> jax.Array:
    """The DTW row of the first n_valid observed points against every plan: (G, M+1), row[g, j] =
    DTW(observed[:n_valid], plans[g, :j]) (soft-DTW when gamma is a float).

    observed: (B, d) (rows past n_valid are ignored); n_valid: () int in 1..B; plans: (G, M, d);
    band: None or int; idx: (G,) the prefix end (0-based) the band is drawn for (needed with band);
    discount: None (paper 000) or () in (0, 1], the forgetting DTW (module docstring): a cost of
    observed point i (1-based) weighs discount^(n_valid - i).
    O(B M) work per goal (a scan over the B rows, each O(M)).
    """
    rows0 = init_rows(plans)
    m = plans.shape[1]
    big = jnp.asarray(dtw.BIG, rows0.dtype)
    # Points outside the band get a cost above BIG by moving the plan point far away for that row:
    # the row recursion then treats the cell as unreachable, exactly like a BIG border.
    far = jnp.asarray(math.sqrt(dtw.BIG), rows0.dtype)

    def body(rows, inp):
        i, x = inp
        if band is None:
            new = _step_all(rows, x, plans, gamma, discount)
        else:
            keep = _in_band(i, n_valid, idx + 1, band, m)  # (G, M)
            moved = jnp.where(keep[..., None], plans, x + far)
            new = jnp.minimum(_step_all(rows, x, moved, gamma, discount), big)
        return jnp.where(i <= n_valid, new, rows), None

    steps = jnp.arange(1, observed.shape[0] + 1)
    rows, _ = lax.scan(body, rows0, (steps, observed))
    return rows


@partial(boundary_jit, static_argnames=("normalise", "align"))
def posterior_from_rows(
    rows: jax.Array,
    plans: jax.Array,
    position: jax.Array,
    beta: ArrayLike,
    log_p: jax.Array,
    n_observed: ArrayLike | None = None,
    normalise: bool = False,
    align: str = "closest",
    discount: ArrayLike | None = None,
) -> jax.Array:
    """Eq 17-19 from the DTW rows: probs (G,) = softmax(log P(G) - beta * row[g, 1 + idx_g]),
    idx_g = ``closest_index(plans, position)`` (align="closest") or min(n_observed - 1, M - 1)
    (align="time"); normalise: the cost divided by n |plans[g, -1] - plans[g, 0]|^2 with
    n = ``discounted_count(n_observed, discount)`` (n_observed without a discount).
    n_observed: () int, needed by normalise and align="time"."""
    if align == "time":
        idx = jnp.full(plans.shape[:1], jnp.clip(n_observed - 1, 0, plans.shape[1] - 1), jnp.int32)
    else:
        idx = closest_index(plans, position)
    dist = jnp.take_along_axis(rows, (idx + 1)[:, None], axis=1)[:, 0]
    if normalise:
        scale2 = jnp.sum((plans[:, -1] - plans[:, 0]) ** 2, axis=-1) + jnp.finfo(rows.dtype).tiny
        n_eff = (
            jnp.maximum(n_observed, 1) if discount is None else discounted_count(jnp.maximum(n_observed, 1), discount)
        )
        dist = dist / (n_eff * scale2)
    logits = log_p - beta * dist
    # beta * BIG (an unreachable prefix) may overflow to -inf in float32; keep the softmax finite.
    lo = jnp.asarray(jnp.finfo(logits.dtype).min / 4, logits.dtype)
    return jax.nn.softmax(jnp.maximum(logits, lo))


@partial(jax.jit, static_argnames=("config",))
def _posterior(model, observed, goal_frames, beta, log_p, config, discount=None):
    plans = plan_goals(model, goal_frames, observed[0], config)
    n = observed.shape[0]
    idx = closest_index(plans, observed[-1]) if config.band is not None else None
    rows = prefix_rows(observed, jnp.asarray(n), plans, config.gamma, config.band, idx, discount)
    return posterior_from_rows(
        rows, plans, observed[-1], beta, log_p, jnp.asarray(n), config.normalise, config.align, discount
    )


def _validate_call(model, observed, goal_frames, beta, prior, kw, max_duration):
    _, dm = check_model(model)
    config = make_config(model, max_duration, **kw)
    d = dm if config.n_in is None else config.n_in
    if observed is not None and _validate.is_concrete(observed):
        _validate.array("observed", observed, (None, d))
    elif observed is not None and (np.ndim(observed) != 2 or np.shape(observed)[1] != d or np.shape(observed)[0] == 0):
        raise ValueError(f"observed: expected shape (T, {d}) with T >= 1, got {np.shape(observed)}")
    P = np.shape(model.means)[1]
    goal_frames = check_goal_frames(goal_frames, dm, P)
    _check_beta(beta)
    G = np.shape(goal_frames.A)[0]
    prior = _check_prior(prior, G)
    return config, goal_frames, prior, d, G


def tphsmm_dtw_posterior(
    model: tphsmm.TPHSMM,
    observed: ArrayLike,
    goal_frames: Frames,
    beta: ArrayLike,
    max_duration: int,
    prior: ArrayLike | None = None,
    *,
    discount: ArrayLike | None = None,
    **kw: Any,
) -> jax.Array:
    """Paper 000 eq 15-19: P(G | S -> C) for every candidate goal from the observed path.

    model: ``jaxtele.core.tphsmm.TPHSMM`` (K states, P frames, dimension Dm = d, or 2d in the paper
    layout with ``n_in=d``); observed: (T, d) positions S = observed[0] .. C = observed[-1];
    goal_frames: Frames(A (G, P, Dm, Dm), b (G, P, Dm)), the task frames for each candidate goal;
    beta: () >= 0 (eq 18; may be traced); max_duration: static int (as in the fit);
    prior: None (uniform) or (G,) probabilities P(G).
    kw: horizon (default ceil(1.25 sum dur_mean)), dt=0.05, order=2, control_cost=1e-3, reg=1e-6
    (the LQR of the plan), n_in=None, gamma=None (hard DTW; a float: soft-DTW), band=None,
    absorbing=True; see ``Config`` and the module docstring.
    discount: None (paper 000's eq 17: every observed point counts alike) or () in (0, 1] (may be
    traced): the forgetting DTW, the cost of the i-th of n observed points weighted discount^(n - i)
    (module docstring); 1.0 gives the same numbers as None.

    Returns (G,) probabilities summing to one. Jitted on the inside (static settings); differentiable
    in beta (and, with gamma set, smoothly in the positions and frames). Raises ValueError naming the
    argument on bad input (no goals, wrong dimensions, empty or non-finite trajectories, ...).
    """
    config, goal_frames, prior, d, G = _validate_call(model, observed, goal_frames, beta, prior, kw, max_duration)
    check_discount(discount)
    dtype = _dtype(model, observed, goal_frames)
    cast = lambda t: type(t)(*(jnp.asarray(a, dtype) for a in t))
    return _posterior(
        cast(model),
        jnp.asarray(observed, dtype),
        cast(goal_frames),
        jnp.asarray(beta, dtype),
        log_prior(prior, G, dtype),
        config,
        None if discount is None else jnp.asarray(discount, dtype),
    )


# ----------------------------------------------------------------------------- predictor (optax pattern)


class PredictorState(NamedTuple):
    """State of ``tphsmm_predictor``: plans (G, M, d) (valid once count > 0 or when planned at init);
    rows (G, M+1) the streaming DTW rows ((G, 0) when recomputing); buffer (B, d) the observed
    positions when recomputing ((0, d) when streaming); count () int32 positions seen so far;
    belief the last belief (returned again on a non-finite position)."""

    plans: jax.Array
    rows: jax.Array
    buffer: jax.Array
    count: jax.Array
    belief: Belief


def predictor_init(
    n_goals: int,
    dim: int,
    config: Config,
    dtype: Any,
    *,
    streaming: bool = True,
    max_steps: int = 128,
    plans: jax.Array | None = None,
    log_p: jax.Array | None = None,
) -> PredictorState:
    """Initial ``PredictorState`` (static shapes). plans: (G, M, d) made in advance, or None (the
    first update makes them); log_p: (G,) the log prior, the belief before any position (None:
    uniform)."""
    m = config.horizon + 1
    if plans is None:
        plans = jnp.zeros((n_goals, m, dim), dtype)
    rows = init_rows(plans) if streaming else jnp.zeros((n_goals, 0), dtype)
    buffer = jnp.zeros((0 if streaming else max_steps, dim), dtype)
    if log_p is None:
        belief = uniform_belief(n_goals, dtype)
    else:
        probs = jax.nn.softmax(jnp.asarray(log_p, dtype))
        belief = Belief(probs, confidence(probs))
    return PredictorState(plans, rows, buffer, jnp.zeros((), jnp.int32), belief)


@partial(boundary_jit, static_argnames=("config", "streaming", "planned", "replan"))
def predictor_update(
    state: PredictorState,
    position: jax.Array,
    model: tphsmm.TPHSMM,
    goal_frames: Frames,
    beta: ArrayLike,
    log_p: jax.Array,
    config: Config,
    *,
    streaming: bool = True,
    planned: bool = False,
    replan: bool = False,
    discount: ArrayLike | None = None,
) -> tuple[PredictorState, Belief]:
    """One step of the paper-000 predictor. Pure; jit / vmap / scan friendly.

    state: ``PredictorState``; position: (d,) the newest observed position C (the first call gets
    S); model, goal_frames: as in ``tphsmm_dtw_posterior`` (goal_frames: the current frames);
    beta: (); log_p: (G,) log prior; config: ``Config`` (static).
    streaming (static): advance the stored DTW rows by one O(M) step; else recompute the rows from
    the buffer of observed positions (O(B M)).
    planned (static): the plans in the state were made in advance; else they are made at the first
    update from S = position (``lax.cond``; note that under ``vmap`` with a batched state JAX turns
    the cond into a select, which then plans at every step: make the plans in advance for speed).
    replan (static, recompute only): plan again from S = buffer[0] with the given goal_frames at
    every step (frames that move during the trial; the streaming rows would not match new plans).
    discount: None or () in (0, 1], the forgetting DTW (``tphsmm_dtw_posterior``).
    Returns (state, Belief(probs (G,), confidence ())); a non-finite position returns the state
    unchanged and its last belief (``jaxtele.methods.predictors.hold_if_nonfinite``).
    """
    if streaming and replan:
        raise ValueError("replan: needs the recompute form (streaming=False)")

    def made_plans(start):
        if replan:
            return plan_goals(model, goal_frames, start, config)
        if planned:
            return state.plans
        return lax.cond(state.count == 0, lambda: plan_goals(model, goal_frames, start, config), lambda: state.plans)

    if streaming:
        plans = made_plans(position)
        rows = _step_all(state.rows, position, plans, config.gamma, discount)
        buffer = state.buffer
        full = rows
    else:
        cap = state.buffer.shape[0]
        # Past the buffer's capacity the last slot always holds the current C (S and the first
        # cap - 1 positions are kept): O(1) memory, but the middle of a long path is then lost.
        buffer = state.buffer.at[jnp.minimum(state.count, cap - 1)].set(position)
        plans = made_plans(buffer[0])
        idx = closest_index(plans, position) if config.band is not None else None
        full = prefix_rows(buffer, jnp.minimum(state.count + 1, cap), plans, config.gamma, config.band, idx, discount)
        rows = state.rows
    n_seen = state.count + 1
    if not streaming:
        n_seen = jnp.minimum(n_seen, state.buffer.shape[0])
    probs = posterior_from_rows(full, plans, position, beta, log_p, n_seen, config.normalise, config.align, discount)
    belief = Belief(probs, confidence(probs))
    new = PredictorState(plans, rows, buffer, state.count + 1, belief)
    return hold_if_nonfinite(position, state, new, state.belief, belief)


def tphsmm_predictor(
    model: tphsmm.TPHSMM,
    goal_frames: Frames,
    beta: ArrayLike,
    max_duration: int,
    prior: ArrayLike | None = None,
    *,
    streaming: bool = True,
    max_steps: int = 128,
    start: ArrayLike | None = None,
    plans: jax.Array | None = None,
    discount: ArrayLike | None = None,
    **kw: Any,
) -> Predictor:
    """The paper-000 predictor in the ``jaxtele.methods.predictors.Predictor`` form.

    ``init() -> state``; ``update(state, position (d,), goal_frames=None) -> (state, Belief)``:
    feed every observed position, the first one (S) included. Arguments as in
    ``tphsmm_dtw_posterior`` (kw: the ``Config`` settings).

    streaming=True: one DTW row per goal, advanced in O(M) per step (``jaxtele.core.dtw.dtw_step`` /
    ``soft_dtw_step``); the plans are made once, and frames passed to ``update`` are used only if
    the plans are made there (the first update). No band.
    streaming=False: the observed positions are kept in a buffer of ``max_steps`` (static) and the
    rows recomputed from it at every step (O(max_steps M)). ``update(state, position,
    goal_frames)`` with frames then plans again from S with those frames at every step: the
    variant for frames that move during the trial (peg-in-hole: the left end-effector frame).
    After max_steps positions, the last buffer slot is overwritten by each new position.
    For static frames the two forms give the same beliefs (and the same as
    ``tphsmm_dtw_posterior`` on the path so far).

    start: None (plan at the first update, S = the first position) or (d,) S known in advance
    (e.g. the robot's initial position): ``init()`` then makes the plans and ``update`` never
    plans (with static frames), which keeps the per-step cost O(G M) also under ``vmap``.
    plans: None or (G, horizon + 1, d) plans made in advance (``plan_goals`` with the same
    settings, e.g. for a batch of trials in one call before the closed loop); as with ``start``,
    ``update`` then never plans.
    discount: None (paper 000) or () in (0, 1] (traceable: sweeps and tuning), the forgetting DTW
    (``tphsmm_dtw_posterior``; both forms).
    Construction validates concrete arguments; it also works inside jit / vmap with traced goal
    frames, beta and start (give ``horizon`` when the model is traced).
    """
    _, dm = check_model(model)
    config = make_config(model, max_duration, **kw)
    if streaming and config.band is not None:
        raise ValueError(
            "band: the streaming predictor has no band (the final length is not known online); use streaming=False"
        )
    max_steps = _validate.positive_int("max_steps", max_steps)
    d = dm if config.n_in is None else config.n_in
    P = np.shape(model.means)[1]
    goal_frames = check_goal_frames(goal_frames, dm, P)
    _check_beta(beta)
    check_discount(discount)
    G = int(np.shape(goal_frames.A)[0])
    prior = _check_prior(prior, G)
    if start is not None and _validate.is_concrete(start):
        _validate.array("start", start, (d,))
    if plans is not None:
        if start is not None:
            raise ValueError("plans: give either start or plans, not both")
        want = (G, config.horizon + 1, d)
        if tuple(np.shape(plans)) != want:
            raise ValueError(f"plans: expected shape (G, horizon + 1, d) = {want}, got {np.shape(plans)}")
        if _validate.is_concrete(plans):
            _validate.array("plans", plans, want)
    dtype = _dtype(model, goal_frames)
    cast = lambda t: type(t)(*(jnp.asarray(a, dtype) for a in t))
    model_c, frames_c = cast(model), cast(goal_frames)
    beta_c = jnp.asarray(beta, dtype)
    discount_c = None if discount is None else jnp.asarray(discount, dtype)
    log_p = log_prior(prior, G, dtype)

    given = None if plans is None else jnp.asarray(plans, dtype)

    def init():
        made = given
        if start is not None:
            made = plan_goals(model_c, frames_c, jnp.asarray(start, dtype), config)
        return predictor_init(G, d, config, dtype, streaming=streaming, max_steps=max_steps, plans=made, log_p=log_p)

    def update(state, position, goal_frames=None):
        frames = frames_c if goal_frames is None else cast(Frames(*goal_frames))
        return predictor_update(
            state,
            jnp.asarray(position, dtype),
            model_c,
            frames,
            beta_c,
            log_p,
            config,
            streaming=streaming,
            planned=start is not None or plans is not None,
            replan=(not streaming) and goal_frames is not None,
            discount=discount_c,
        )

    return Predictor(init, update)
