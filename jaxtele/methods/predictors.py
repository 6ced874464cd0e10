"""Goal predictors in the optax pattern, and the two baselines every learned predictor is measured against.

A predictor is ``Predictor(init, update)``: ``init() -> state`` and
``update(state, position (D,)) -> (state, Belief(probs (G,), confidence ()))``. Feed every observed
end-effector position, the first one included, in time order; the state is a fixed-shape pytree,
so a closed-loop trial can carry any predictor in a ``lax.scan``.

A non-finite position (NaN or inf: a lost tracker sample) is not evidence: every predictor of
this module (and ``jaxtele.methods.goals.tphsmm_predictor``) then returns its state unchanged and the last
belief again (the uniform belief before any finite position), instead of NaN probabilities.
Constructors validate their concrete parameters (beta, kappa, min_step finite and >= 0, window
>= 1) and raise ``ValueError`` naming the parameter; traced parameters pass unchecked.

Confidence is the normalised negative entropy 1 - H(probs) / log G, in [0, 1]: 0 for the uniform
belief, 1 for a point mass (paper 000 eq 20 prints sum p log p, which is <= 0; this is that sum
divided by log G, plus one). With a single goal the confidence is 1.

Baselines:
- ``distance_predictor``: the distance prior of paper 001 eq 11 alone,
  P(g | s_t) proportional to exp(-beta ||p_t - g||).
- ``moving_towards_predictor``: paper 003's first heuristic, the goal the operator is "moving
  towards the most", from the first derivative of position only. Paper 003 gives no formula; ours:
  the displacement d_t = p_t - p_{t-1} scores each goal by the cosine between d_t and g - p_t, the
  scores are averaged over the last ``window`` displacements (steps with no motion, |d_t| below
  ``min_step``, are skipped so that a pause keeps the belief instead of resetting it), and the
  belief is softmax(kappa * mean cosine). Before any motion the belief is uniform.
- ``heading_predictor``: the goal nearest the current direction of motion, the rule a user writes
  in one line: the heading h_t = p_t - p_{t-w} (the net displacement over the last ``window``
  steps, p_t - p_0 before w steps exist) scores each goal by cos(h_t, g - p_t); belief
  softmax(kappa * cos). No motion yet (|h_t| <= ``min_step``): uniform.
- ``nearest_demo_predictor``: oracle-free "nearest demonstration". Each training demonstration i
  (start s_i, end e_i) is moved onto every candidate goal g by the similarity transform that maps
  s_i to the observed start S and e_i to g (``retarget``: the plane rotation taking e_i - s_i to
  g - S, any D, and a uniform scale); a goal's distance is the smallest over the demonstrations of
  DTW(observed S..C, template prefix up to the template point closest to C), divided by the number
  of observed points and by |g - S|^2 (so beta is unitless: the mean squared deviation in units of
  the reach length; it does not depend on the sampling rate or on metres). Belief
  softmax(-beta * distance). Streaming: one DTW row per (goal, demonstration), O(G N M) per update.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import ArrayLike

from jaxtele.core import _validate, dtw

__all__ = [
    "Belief",
    "Predictor",
    "confidence",
    "belief_from_logits",
    "distance_log_prior",
    "distance_predictor",
    "moving_towards_predictor",
    "check_goals",
    "heading_predictor",
    "heading_probs",
    "uniform_belief",
    "hold_if_nonfinite",
    "plane_rotation",
    "retarget",
    "templates",
    "nearest_demo_predictor",
    "nearest_demo_probs",
    "run_predictor",
]


class Belief(NamedTuple):
    """probs: (G,) posterior over goals, sums to one; confidence: () in [0, 1], 1 - H(probs)/log G."""

    probs: jnp.ndarray
    confidence: jnp.ndarray


class Predictor(NamedTuple):
    """init() -> state; update(state, position (D,)) -> (state, Belief)."""

    init: Callable
    update: Callable


def confidence(probs: ArrayLike) -> jax.Array:
    """1 - H(probs) / log G for probs (G,) -> () in [0, 1]; 1 when G == 1."""
    G = probs.shape[-1]
    if G == 1:
        return jnp.ones(probs.shape[:-1], dtype=probs.dtype)
    # p log p -> 0 as p -> 0; the where keeps log(0) out of the value and the gradient.
    safe = jnp.where(probs > 0, probs, 1.0)
    ent = -jnp.sum(jnp.where(probs > 0, probs * jnp.log(safe), 0.0), axis=-1)
    return jnp.clip(1.0 - ent / jnp.log(float(G)), 0.0, 1.0)


def belief_from_logits(logits: ArrayLike) -> Belief:
    """Belief from unnormalised log-probabilities logits (G,)."""
    probs = jax.nn.softmax(logits, axis=-1)
    return Belief(probs, confidence(probs))


def uniform_belief(n_goals: int, dtype: jnp.dtype) -> Belief:
    """The belief before any evidence: probs 1/G each, confidence 0 (1 when G == 1)."""
    probs = jnp.full((n_goals,), 1.0 / n_goals, dtype)
    return Belief(probs, confidence(probs))


def hold_if_nonfinite(
    position: jax.Array, state: Any, new_state: Any, last_belief: Belief, belief: Belief
) -> tuple[Any, Belief]:
    """(new_state, belief) when every entry of position is finite, else (state, last_belief):
    a non-finite position leaves a predictor's state and belief as they were. Traceable. The state
    keeps the dtypes of ``state`` (a scan's carry: a belief made wider by a float64 parameter is
    stored at the state's precision); the belief returned has the dtype of ``belief``'s promotion."""
    ok = jnp.all(jnp.isfinite(position))
    keep = lambda new, old: jnp.where(ok, new, old).astype(old.dtype)
    pick = lambda new, old: jnp.where(ok, new, old)
    return jax.tree_util.tree_map(keep, new_state, state), jax.tree_util.tree_map(pick, belief, last_belief)


def _check_rate(name, v):
    _validate.number(name, v, 0.0)


def distance_log_prior(position: ArrayLike, goals: ArrayLike, beta: ArrayLike) -> jax.Array:
    """Unnormalised log of paper 001 eq 11: -beta ||position - g|| for each goal.

    position: (D,), goals: (G, D), beta: () -> (G,). The norm is smoothed at zero distance so the
    gradient stays finite when the end-effector sits exactly on a goal.
    """
    d2 = jnp.sum((goals - position) ** 2, axis=-1)
    return -beta * jnp.sqrt(d2 + jnp.finfo(d2.dtype).tiny)


def check_goals(goals: ArrayLike, dim: int | None = None, name: str = "goals") -> np.ndarray | jax.Array:
    """Validate goals (G, D) at the Python boundary: non-empty, finite, D == dim when given.

    Traced goals (a predictor built inside jit / vmap, e.g. per sampled trial) get the shape check
    only."""
    if not _validate.is_concrete(goals):
        shape = np.shape(goals)
        if len(shape) != 2 or shape[0] == 0 or (dim is not None and shape[1] != dim):
            raise ValueError(f"{name}: expected shape (G, {'D' if dim is None else dim}) with G >= 1, got {shape}")
        return goals
    g = _validate.array(name, goals, ndim=2) if dim is None else _validate.array(name, goals, (None, dim))
    if g.shape[0] == 0:  # pragma: no cover - array() already rejects empty arrays
        raise ValueError(f"{name}: expected at least one goal, shape (G, D) with G >= 1")
    return g


class _DistanceState(NamedTuple):
    logits: jnp.ndarray  # (G,)


def distance_predictor(goals: ArrayLike, beta: ArrayLike) -> Predictor:
    """Baseline: belief = softmax(-beta * ||p_t - g||) from the current position alone (eq 11).

    goals: (G, D); beta: () >= 0 (may be traced, so it can be tuned by gradient). A non-finite
    position keeps the last belief (module docstring).
    """
    goals = jnp.asarray(check_goals(goals))
    _check_rate("beta", beta)

    def init():
        return _DistanceState(jnp.zeros(goals.shape[0], dtype=goals.dtype))

    def update(state, position):
        # the last logits stand for the last belief (zeros: uniform) on a non-finite position
        logits = jnp.where(jnp.all(jnp.isfinite(position)), distance_log_prior(position, goals, beta), state.logits)
        return _DistanceState(logits), belief_from_logits(logits)

    return Predictor(init, update)


class _MovingState(NamedTuple):
    prev: jnp.ndarray  # (D,) last position
    started: jnp.ndarray  # () bool, a previous position exists
    cosines: jnp.ndarray  # (W, G) ring buffer of per-step cosines
    valid: jnp.ndarray  # (W,) bool, which buffer slots hold a moving step
    head: jnp.ndarray  # () int, next slot to write
    belief: Belief  # the last belief (kept on a non-finite position)


def _check_windowed(goals, kappa, min_step, window):
    """The arguments the windowed direction baselines share, checked: (goals (G, D), window)."""
    _check_rate("kappa", kappa)
    _check_rate("min_step", min_step)
    return jnp.asarray(check_goals(goals)), _validate.positive_int("window", window)


def moving_towards_predictor(
    goals: ArrayLike, kappa: ArrayLike = 10.0, window: int = 10, min_step: float = 1e-6
) -> Predictor:
    """Baseline after paper 003: softmax(kappa * mean over the last `window` moving steps of cos(d_t, g - p_t)).

    goals: (G, D); kappa: () inverse temperature (traceable); window: static number of steps;
    min_step: displacements shorter than this count as no motion. Each update is O(G * window).
    kappa, min_step: finite, >= 0. A non-finite position keeps the last belief (module docstring).
    """
    goals, window = _check_windowed(goals, kappa, min_step, window)
    G, D = goals.shape

    def init():
        return _MovingState(
            jnp.zeros(D, goals.dtype),
            jnp.array(False),
            jnp.zeros((window, G), goals.dtype),
            jnp.zeros(window, bool),
            jnp.array(0, jnp.int32),
            uniform_belief(G, goals.dtype),
        )

    def update(state, position):
        d = position - state.prev
        to_goal = goals - position
        dn = jnp.sqrt(jnp.sum(d**2) + jnp.finfo(d.dtype).tiny)
        gn = jnp.sqrt(jnp.sum(to_goal**2, axis=-1) + jnp.finfo(d.dtype).tiny)
        cos = (to_goal @ d) / (gn * dn)
        moving = state.started & (dn > min_step)
        cosines = jnp.where(moving, state.cosines.at[state.head].set(cos), state.cosines)
        valid = jnp.where(moving, state.valid.at[state.head].set(True), state.valid)
        head = jnp.where(moving, (state.head + 1) % window, state.head)
        count = jnp.sum(valid)
        mean_cos = jnp.sum(jnp.where(valid[:, None], cosines, 0.0), axis=0) / jnp.maximum(count, 1)
        belief = belief_from_logits(kappa * mean_cos)
        new = _MovingState(position, jnp.array(True), cosines, valid, head, belief)
        return hold_if_nonfinite(position, state, new, state.belief, belief)

    return Predictor(init, update)


class _HeadingState(NamedTuple):
    buffer: jnp.ndarray  # (W+1, D) ring buffer of the last W+1 positions
    count: jnp.ndarray  # () int, positions seen
    belief: Belief  # the last belief (kept on a non-finite position)


def heading_predictor(goals: ArrayLike, kappa: ArrayLike = 10.0, window: int = 5, min_step: float = 1e-9) -> Predictor:
    """Baseline: softmax(kappa * cos(p_t - p_{t-window}, g - p_t)) (module docstring).

    goals: (G, D); kappa: () (traceable); window: static int >= 1 steps of the heading; min_step:
    headings no longer than this count as no motion (uniform belief). O(G D) per update.
    kappa, min_step: finite, >= 0. A non-finite position keeps the last belief (module docstring).
    """
    goals, window = _check_windowed(goals, kappa, min_step, window)
    G, D = goals.shape
    W = window + 1

    def init():
        return _HeadingState(jnp.zeros((W, D), goals.dtype), jnp.array(0, jnp.int32), uniform_belief(G, goals.dtype))

    def update(state, position):
        buffer = state.buffer.at[state.count % W].set(position)
        # p_{t-w}, or p_0 while fewer than w earlier positions exist.
        back = jnp.where(state.count >= window, (state.count - window) % W, 0)
        h = position - buffer[back]
        to_goal = goals - position
        tiny = jnp.finfo(goals.dtype).tiny
        hn = jnp.sqrt(jnp.sum(h**2) + tiny)
        gn = jnp.sqrt(jnp.sum(to_goal**2, axis=-1) + tiny)
        cos = jnp.where(hn > min_step, (to_goal @ h) / (gn * hn), 0.0)
        belief = belief_from_logits(kappa * cos)
        return hold_if_nonfinite(position, state, _HeadingState(buffer, state.count + 1, belief), state.belief, belief)

    return Predictor(init, update)


def heading_probs(
    observed: ArrayLike, goals: ArrayLike, kappa: ArrayLike = 10.0, window: int = 5, min_step: float = 1e-9
) -> jax.Array:
    """Batch form of ``heading_predictor`` for the whole prefix: observed (T, D), goals (G, D) -> (G,)."""
    goals = jnp.asarray(check_goals(goals))
    _check_rate("kappa", kappa)
    _check_rate("min_step", min_step)
    window = _validate.positive_int("window", window)
    _validate.sequence("observed", observed, goals.shape[1])
    observed = jnp.asarray(observed, goals.dtype)
    return _heading_probs(observed, goals, kappa, window, min_step)


@partial(jax.jit, static_argnames=("window",))
def _heading_probs(observed, goals, kappa, window, min_step):
    T = observed.shape[0]
    h = observed[-1] - observed[max(T - 1 - window, 0)]
    to_goal = goals - observed[-1]
    tiny = jnp.finfo(to_goal.dtype).tiny
    hn = jnp.sqrt(jnp.sum(h**2) + tiny)
    cos = jnp.where(hn > min_step, (to_goal @ h) / (jnp.sqrt(jnp.sum(to_goal**2, -1) + tiny) * hn), 0.0)
    return jax.nn.softmax(kappa * cos)


def plane_rotation(a: ArrayLike, b: ArrayLike) -> jax.Array:
    """The rotation (D, D) taking the direction of a (D,) to that of b (D,) in the plane they span
    (identity on its complement): R = I + K + K^2 / (1 + c), K = b a' - a b' for unit a, b,
    c = a.b. Opposite directions (c = -1) have no unique such rotation; c is floored at -1 + 1e-6."""
    tiny = jnp.finfo(jnp.result_type(a, float)).tiny
    a = a / jnp.sqrt(jnp.sum(a**2) + tiny)
    b = b / jnp.sqrt(jnp.sum(b**2) + tiny)
    c = jnp.maximum(a @ b, -1.0 + 1e-6)
    K = jnp.outer(b, a) - jnp.outer(a, b)
    return jnp.eye(a.shape[0], dtype=a.dtype) + K + K @ K / (1.0 + c)


def retarget(
    demo: ArrayLike, demo_start: ArrayLike, demo_end: ArrayLike, start: ArrayLike, goal: ArrayLike
) -> jax.Array:
    """The similarity transform of demo (M, D) mapping demo_start -> start and demo_end -> goal:
    start + s R (x - demo_start), R = plane_rotation(demo_end - demo_start, goal - start),
    s = |goal - start| / |demo_end - demo_start|. Returns (M, D)."""
    u, w = demo_end - demo_start, goal - start
    tiny = jnp.finfo(jnp.result_type(demo, float)).tiny
    scale = jnp.sqrt(jnp.sum(w**2) + tiny) / jnp.sqrt(jnp.sum(u**2) + tiny)
    R = plane_rotation(u, w)
    return start + scale * (demo - demo_start) @ R.T


def templates(demos: ArrayLike, lengths: ArrayLike, start: ArrayLike, goals: ArrayLike) -> jax.Array:
    """Every demonstration retargeted onto every goal from start: demos (N, M, D) padded after
    lengths (N,) with their last sample; start (D,); goals (G, D) -> (G, N, M, D)."""
    last = jnp.take_along_axis(demos, (lengths - 1)[:, None, None], axis=1)[:, 0]
    one = lambda d, s, e, g: retarget(d, s, e, start, g)
    over_demos = jax.vmap(one, in_axes=(0, 0, 0, None))
    return jax.vmap(over_demos, in_axes=(None, None, None, 0))(demos, demos[:, 0], last, goals)


def _nearest_logits(rows, temps, position, start, goals, count, beta):
    # rows (G, N, M+1): DTW of the n observed points against template prefixes; the prefix ends at
    # the template point closest to C (the first of ties, so edge padding never wins).
    d2 = jnp.sum((temps - position) ** 2, axis=-1)  # (G, N, M)
    idx = jnp.argmin(d2, axis=-1)
    dist = jnp.take_along_axis(rows, (idx + 1)[..., None], axis=-1)[..., 0]  # (G, N)
    scale2 = jnp.sum((goals - start) ** 2, axis=-1) + jnp.finfo(rows.dtype).tiny
    norm = jnp.min(dist, axis=1) / (count * scale2)
    return -beta * norm


class _NearestState(NamedTuple):
    temps: jnp.ndarray  # (G, N, M, D) templates (made at the first update)
    rows: jnp.ndarray  # (G, N, M+1) streaming DTW rows
    start: jnp.ndarray  # (D,)
    count: jnp.ndarray  # () int32
    belief: Belief  # the last belief (kept on a non-finite position)


def _check_demos(demos, lengths, dim):
    if not _validate.is_concrete(demos, lengths):  # built inside jit / vmap: shapes only
        N = np.shape(demos)[0]
        if np.ndim(demos) != 3 or np.shape(demos)[2] != dim or (lengths is not None and np.shape(lengths) != (N,)):
            raise ValueError(
                f"demos, lengths: expected shapes (N, M, {dim}) and (N,), got {np.shape(demos)} and {np.shape(lengths)}"
            )
        return demos, jnp.full((N,), np.shape(demos)[1], jnp.int32) if lengths is None else lengths
    dims: dict[str, int] = {}
    demos = _validate.array("demos", demos, ("N", None, dim), dims=dims)
    return demos, _validate.lengths("lengths", lengths, dims["N"], demos.shape[1])


def nearest_demo_predictor(demos: ArrayLike, lengths: ArrayLike, goals: ArrayLike, beta: ArrayLike) -> Predictor:
    """Baseline: the nearest retargeted training demonstration (module docstring).

    demos: (N, M, D) training demonstrations, each padded after its length with its last sample;
    lengths: (N,) int or None (all M); goals: (G, D) candidate goals; beta: () >= 0 (traceable).
    Feed every position, the first (S) included; the templates are made at the first update.
    A non-finite position keeps the last belief (module docstring).
    """
    goals = jnp.asarray(check_goals(goals))
    _check_rate("beta", beta)
    demos, lengths = _check_demos(demos, lengths, goals.shape[1])
    demos = jnp.asarray(demos, goals.dtype)
    lengths = jnp.asarray(lengths, jnp.int32)
    G, (N, M, D) = goals.shape[0], demos.shape

    def init():
        temps = jnp.zeros((G, N, M, D), goals.dtype)
        rows = jnp.zeros((G, N, M + 1), goals.dtype)
        return _NearestState(
            temps, rows, jnp.zeros(D, goals.dtype), jnp.array(0, jnp.int32), uniform_belief(G, goals.dtype)
        )

    def update(state, position):
        given = position
        # the DTW step refuses a concrete NaN; the result of a non-finite position is dropped anyway
        position = jnp.where(jnp.all(jnp.isfinite(position)), position, state.start)
        first = state.count == 0
        start = jnp.where(first, position, state.start)
        temps = lax.cond(first, lambda: templates(demos, lengths, position, goals), lambda: state.temps)
        rows0 = jax.vmap(jax.vmap(dtw.dtw_init_row))(temps)
        rows = jnp.where(first, rows0, state.rows)
        step = jax.vmap(jax.vmap(lambda r, y: dtw.dtw_step(r, position, y)))
        rows = step(rows, temps)
        count = state.count + 1
        logits = _nearest_logits(rows, temps, position, start, goals, count, beta)
        belief = belief_from_logits(logits)
        return hold_if_nonfinite(given, state, _NearestState(temps, rows, start, count, belief), state.belief, belief)

    return Predictor(init, update)


def nearest_demo_probs(
    observed: ArrayLike, demos: ArrayLike, lengths: ArrayLike, goals: ArrayLike, beta: ArrayLike
) -> jax.Array:
    """Batch form of ``nearest_demo_predictor`` on the whole prefix observed (T, D) -> (G,):
    the DTW table of the prefix against every template, computed afresh."""
    goals = jnp.asarray(check_goals(goals))
    _check_rate("beta", beta)
    demos, lengths = _check_demos(demos, lengths, goals.shape[1])
    _validate.sequence("observed", observed, goals.shape[1])
    observed = jnp.asarray(observed, goals.dtype)
    return _nearest_batch(observed, jnp.asarray(demos, goals.dtype), jnp.asarray(lengths), goals, beta)


@jax.jit
def _nearest_batch(observed, demos, lengths, goals, beta):
    temps = templates(demos, lengths, observed[0], goals)
    step = jax.vmap(jax.vmap(lambda r, y, x: dtw.dtw_step(r, x, y), in_axes=(0, 0, None)), in_axes=(0, 0, None))
    rows, _ = lax.scan(lambda r, x: (step(r, temps, x), None), jax.vmap(jax.vmap(dtw.dtw_init_row))(temps), observed)
    logits = _nearest_logits(rows, temps, observed[-1], observed[0], goals, observed.shape[0], beta)
    return jax.nn.softmax(logits)


def run_predictor(predictor: Predictor, trajectory: ArrayLike, length: ArrayLike | None = None) -> Belief:
    """Feed trajectory (T, D) through a predictor by lax.scan: Belief with probs (T, G), confidence
    (T,); row t is the belief after positions 0..t. length: optional () valid rows; rows past it
    repeat the belief at length - 1 (the state stops advancing)."""
    shape = _validate.shape_of(trajectory)
    if len(shape) != 2 or shape[0] < 1:
        raise ValueError(f"trajectory: expected shape (T, D) with T >= 1, got {shape}")
    T = trajectory.shape[0]
    _validate.length("length", length, T)
    n = T if length is None else length

    def body(carry, inp):
        state, last = carry
        t, x = inp
        new_state, belief = predictor.update(state, x)
        keep = t < n
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), new_state, state)
        belief = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), belief, last)
        return (state, belief), belief

    state0 = predictor.init()
    _, b0 = predictor.update(state0, trajectory[0])
    _, beliefs = lax.scan(body, (state0, b0), (jnp.arange(T), trajectory))
    return beliefs
