"""Goal prediction by maximum-causal-entropy inverse LQR (paper 001 section III-B, eq 1-11).

Follows Monfort, Liu and Ziebart, "Intent prediction and trajectory forecasting via predictive
inverse linear-quadratic regulation" (AAAI 2015) and Ziebart et al. 2012 (pointing target
prediction by inverse optimal control).

Model
-----
State s = [p (3), v (3), acc (3), 1] (eq 7, n = 10), action a = velocity (3) (eq 8). Positions are
sampled every ``dt``; velocity and acceleration are backward differences, and a trajectory starts
at rest (v_0 = acc_0 = 0), as the reaches of paper 001 start from a neutral pose:

    v_t = (p_t - p_{t-1}) / dt,  acc_t = (v_t - v_{t-1}) / dt,  a_t = (p_{t+1} - p_t) / dt = v_{t+1}.

The linear dynamics of eq 1 that make "action = velocity" exact are therefore

    p_{t+1} = p_t + dt a_t,  v_{t+1} = a_t,  acc_{t+1} = (a_t - v_t) / dt,  1 -> 1     (``dynamics``)

and the state is a deterministic function of the position history. The process noise Sigma_w
(``process_noise`` * I on the 9 kinematic components, 0 on the constant) is 0 by default: noise in
the state would contradict the finite differences, and all the stochasticity the likelihood needs
is already in the maximum-entropy policy. Sigma_w only moves the soft-value constants by
tr(P Sigma_w); it never changes the policy.

Cost: [a; s]' M [a; s] per step (eq 2, M (13, 13) positive definite; the constant component lets
M hold linear terms) and (s_T - s_G)' M_F (s_T - s_G) at the end (eq 3), with s_G = [g, 0, ..., 0]
on the 9 kinematic components (eq 9) and M_F (9, 9): the constant component is excluded from the
deviation, so it cancels. In the augmented state this terminal cost is s' E_g' M_F E_g s with
E_g = [I_9, -s_G].

Policy: the soft Bellman recursion of eq 4-6 (``jaxtele.kernels.maxent_lqr.soft_riccati``, cost
convention: paper 001 writes reward = -cost) gives the time-indexed Gaussian policy
pi_t(a | s) = N(a; -K_t s, (2 H_t)^-1) with H_t = M_aa + B' P_{t+1} B.

One recursion serves every goal: the goal enters only the terminal cost, so we run the recursion
on the goal-augmented state x = [s (10), g (3)] with g' = g (no noise, no stage cost), where the
terminal cost is the goal-independent quadratic x' E' M_F E x, E = [I_9, 0, -S_G], S_G g = s_G.
For a fixed g this is exactly the per-goal recursion (same gains on s, same H_t and constants;
the goal only moves the feedforward term K_t[:, 10:] g), and it costs one recursion for all the
goals of a posterior and all the demonstrations of a fit.

Horizon
-------
A demonstration of T positions has H = T - 1 actions; the final cost applies at step H. The fit
requires all demonstrations to share T. For a partial trajectory the time-to-go is unknown; we
align the observation with the start of the motion (paper 001's trials, like its demonstrations,
start from the neutral pose) and use the demonstrations' horizon as the typical duration:
observed step t is scored under pi_t (time-to-go H - t). Steps past the
horizon (a slower operator) reuse the last policy pi_{H-1}. ``with_horizon`` sets another horizon
(e.g. the typical duration of the teleoperated reach, in steps of dt).

Unknown duration
---------------------------
A fixed horizon assumes every reach takes the demonstrations' duration; reaches of another
duration are then scored under policies with the wrong time-to-go. ``horizons=(H_1, ..., H_J)``
marginalises the duration: P(g | s_0..s_t) is proportional to exp(-beta ||p_t - g||) times
(1/J) sum_j prod_k pi^{H_j}_{k,g}(a_k | s_k)^tau, where pi^{H_j}_k is the policy with time-to-go
H_j - k (one recursion of max H_j steps serves all of them: pi^{H_j}_k = pi^{H_max}_{H_max - H_j + k}).
``temperature`` tau in (0, 1] tempers the per-step likelihoods (the policy is a model of one
demonstrator; tau < 1 lets the distance prior and the motion share the evidence). horizons=None
and tau = 1 give eq 10 exactly.

Goal frame (ours)
---------------------------
The learned cost is quadratic in WORLD coordinates; only the terminal cost depends on the goal,
so a motion whose shape carries the goal (a letter drawn toward one of several goals around the
start) gives almost no goal evidence until its end, and a model fitted on one orientation does
not transfer to a rotated one. ``goal_frame=True`` scores the motion toward goal g in g's
start -> goal frame: positions p -> R_g' (p - S), R_g = plane_rotation(e1, g - S) (S the first
observed position; ``to_goal_frame``), the goal -> (|g - S|, 0, 0). The map is a rigid motion
(Jacobian 1), so the per-goal likelihoods stay comparable: P(g | path) is proportional to
exp(-beta ||p_t - g||) (world distance) times the policy likelihood of the path expressed in g's
frame. The model must then be fitted on demonstrations in their own start -> goal frames
(``to_goal_frame(demo, demo[0], goal)``). With goal_frame=True the posterior takes the mixture
code path (``horizons=None`` means the model's horizon alone).

Goal posterior (eq 10-11)
-------------------------
log P(g | s_0..s_t) = -beta ||p_t - g|| + sum_{k<t} log pi_{k,g}(a_k | s_k) + const, normalised
over goals by logsumexp; beta = 0 gives the uniform prior. ``ioc_predictor`` computes the same
online, O(G) per observation.

Learning
--------
M and M_F maximise the mean log-likelihood of the demonstrated actions, each demonstration under
its own goal, by Adam (optax) on Cholesky factors, M = D^-1 (L L') D^-1 + reg I with L lower
triangular with a positive (exponentiated) diagonal and D the per-feature standard deviations of
the demonstrations (only for conditioning; M itself is in physical units). The whole loop is one
lax.scan inside jit.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax
from jax.typing import ArrayLike

from jaxtele.core import _validate, checkpoint
from jaxtele.core._validate import boundary_jit
from jaxtele.kernels import maxent_lqr
from jaxtele.kernels.maxent_lqr import SoftPolicy
from jaxtele.methods.predictors import (
    Belief,
    Predictor,
    belief_from_logits,
    distance_log_prior,
    hold_if_nonfinite,
    plane_rotation,
    uniform_belief,
)

__all__ = [
    "IOCModel",
    "dynamics",
    "initial_state",
    "states_from_positions",
    "augment",
    "augmented_problem",
    "policy",
    "step_log_likelihoods",
    "log_likelihood",
    "goal_posterior",
    "goal_posterior_path",
    "most_likely_intent",
    "fit",
    "sample_trajectories",
    "ioc_predictor",
    "with_horizon",
    "check_model",
    "causal_smooth",
    "goal_frame_rotation",
    "to_goal_frame",
    "N_STATE",
    "N_ACTION",
]

N_POS = 3
N_KIN = 9  # p, v, acc
N_STATE = 10  # p, v, acc, 1
N_ACTION = 3  # velocity


class IOCModel(NamedTuple):
    """Inverse-LQR goal model.

    M: (13, 13) stage cost over [a; s]; M_F: (9, 9) final cost over s[:9] - s_G;
    A: (10, 10), B: (10, 3) dynamics for ``dt``; Sigma_w: (10, 10) process noise; dt: ();
    horizon: int, number of actions per trajectory (static: kept out of the pytree leaves so the
    model can go through jit and vmap); fit_history: (n_iter,) mean negative log-likelihood per
    action at each optimisation step (for a hand-made model, any non-empty array if it is to be
    saved with ``jaxtele.core.checkpoint``, which refuses empty arrays).
    """

    M: jnp.ndarray
    M_F: jnp.ndarray
    A: jnp.ndarray
    B: jnp.ndarray
    Sigma_w: jnp.ndarray
    dt: jnp.ndarray
    horizon: int
    fit_history: jnp.ndarray


_LEAVES = ("M", "M_F", "A", "B", "Sigma_w", "dt", "fit_history")
jax.tree_util.register_pytree_node(
    IOCModel,
    lambda m: (tuple(getattr(m, k) for k in _LEAVES), m.horizon),
    lambda horizon, leaves: IOCModel(**dict(zip(_LEAVES, leaves)), horizon=horizon),
)


checkpoint.register(
    IOCModel,
    shapes={
        "M": (13, 13),
        "M_F": (9, 9),
        "A": (10, 10),
        "B": (10, 3),
        "Sigma_w": (10, 10),
        "dt": (),
        "fit_history": (None,),
    },
    spd=("M", "M_F"),
    positive=("dt",),
)


def with_horizon(model: IOCModel, horizon: int) -> IOCModel:
    """The same cost with another number of steps to the final cost."""
    return model._replace(horizon=_validate.positive_int("horizon", horizon))


# ---------------------------------------------------------------------------------------------
# Dynamics and features


def dynamics(dt: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """A (10, 10), B (10, 3) of the module docstring for sampling period dt (traceable)."""
    dtype = jnp.result_type(dt, float)  # a Python float gives the default float width
    dt = jnp.asarray(dt, dtype)
    I3 = jnp.eye(3, dtype=dtype)
    A = jnp.zeros((N_STATE, N_STATE), dtype)
    A = A.at[0:3, 0:3].set(I3).at[6:9, 3:6].set(-I3 / dt).at[9, 9].set(1.0)
    B = jnp.zeros((N_STATE, N_ACTION), dtype)
    B = B.at[0:3].set(dt * I3).at[3:6].set(I3).at[6:9].set(I3 / dt)
    return A, B


def initial_state(p0: jax.Array) -> jax.Array:
    """State at rest at position p0 (3,) -> (10,)."""
    z = jnp.zeros(3, p0.dtype)
    return jnp.concatenate([p0, z, z, jnp.ones(1, p0.dtype)])


def states_from_positions(positions: jax.Array, dt: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """positions (T, 3), dt () -> states (T, 10), actions (T-1, 3); starts at rest (see module doc)."""
    p = positions
    v = jnp.concatenate([jnp.zeros_like(p[:1]), (p[1:] - p[:-1]) / dt], axis=0)
    acc = jnp.concatenate([jnp.zeros_like(v[:1]), (v[1:] - v[:-1]) / dt], axis=0)
    states = jnp.concatenate([p, v, acc, jnp.ones_like(p[:, :1])], axis=1)
    return states, v[1:]


def augment(state: jax.Array, goal: jax.Array) -> jax.Array:
    """Goal-augmented state [s (10), g (3)] -> (13,) on which ``policy`` acts."""
    return jnp.concatenate([state, goal.astype(state.dtype)])


def augmented_problem(model: IOCModel) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """(A_x (13, 13), B_x (13, 3), M_x (16, 16), P_H (13, 13), Sigma_x (13, 13)) on x = [s, g]."""
    n, m, ng = N_STATE, N_ACTION, N_POS
    dtype = model.M.dtype
    A_x = jnp.zeros((n + ng, n + ng), dtype).at[:n, :n].set(model.A).at[n:, n:].set(jnp.eye(ng, dtype=dtype))
    B_x = jnp.zeros((n + ng, m), dtype).at[:n].set(model.B)
    M_x = jnp.zeros((m + n + ng,) * 2, dtype).at[: m + n, : m + n].set(model.M)
    # Terminal deviation s[:9] - [g, 0, 0] = E x; the constant component is not part of it.
    E = jnp.zeros((N_KIN, n + ng), dtype).at[:, :N_KIN].set(jnp.eye(N_KIN, dtype=dtype))
    E = E.at[:N_POS, n:].set(-jnp.eye(N_POS, dtype=dtype))
    P_H = E.T @ model.M_F @ E
    Sigma_x = jnp.zeros((n + ng, n + ng), dtype).at[:n, :n].set(model.Sigma_w)
    return A_x, B_x, M_x, P_H, Sigma_x


@boundary_jit
def _policy(model):
    A_x, B_x, M_x, P_H, Sigma_x = augmented_problem(model)
    return maxent_lqr.soft_riccati(A_x, B_x, M_x, P_H, Sigma_x, model.horizon)


def check_model(model: IOCModel, name: str = "model") -> IOCModel:
    """Check a concrete model: an IOCModel with finite M (13, 13), M_F (9, 9), A (10, 10), B (10, 3),
    Sigma_w (10, 10), dt () > 0 and an integer horizon >= 1; ValueError naming the field."""
    if not isinstance(model, IOCModel):
        raise ValueError(f"{name}: expected a jaxtele.methods.ioc.IOCModel, got {type(model).__name__}")
    for f, shape in (
        ("M", (13, 13)),
        ("M_F", (9, 9)),
        ("A", (N_STATE, N_STATE)),
        ("B", (N_STATE, N_ACTION)),
        ("Sigma_w", (N_STATE, N_STATE)),
    ):
        _validate.array(f"{name}.{f}", getattr(model, f), shape)
    _validate.positive_float(f"{name}.dt", model.dt)
    _validate.positive_int(f"{name}.horizon", model.horizon)
    return model


def _checked(model):
    if _validate.is_concrete(model):
        _validate.once(check_model, model)
    return model


def policy(model: IOCModel) -> SoftPolicy:
    """Time-indexed maximum-entropy policy on the goal-augmented state x = [s, g] (module doc).

    Returns SoftPolicy with K (horizon, 3, 13), H (horizon, 3, 3), log_norm (horizon,),
    P (horizon+1, 13, 13), c (horizon+1,); pi_t(a | s, g) = N(a; -K[t] augment(s, g), (2 H[t])^-1)
    and the soft value towards g is V_t(s) = x' P[t] x + c[t].
    """
    return _policy(_checked(model))


def _logpdfs_at(pol: SoftPolicy, rows, states, actions, goal):
    """log pi_{rows[k]}(actions[k] | states[k], goal) for every step k: rows (T-1,) policy rows,
    states (T, 10), actions (T-1, 3), goal (3,). Returns (T-1,)."""
    x = jax.vmap(augment, in_axes=(0, None))(states[:-1], goal)
    return jax.vmap(maxent_lqr.policy_logpdf)(pol.K[rows], pol.H[rows], pol.log_norm[rows], x, actions)


def _policy_logpdfs(pol: SoftPolicy, states, actions, goal):
    # Step k is scored under pi_k; past the horizon the last policy is reused (module doc).
    H = pol.K.shape[0]
    return _logpdfs_at(pol, jnp.minimum(jnp.arange(actions.shape[0]), H - 1), states, actions, goal)


@boundary_jit
def _step_log_likelihoods(model, positions, goal, dt):
    states, actions = states_from_positions(positions, dt)
    return _policy_logpdfs(_policy(model), states, actions, goal)


def step_log_likelihoods(model: IOCModel, positions: ArrayLike, goal: ArrayLike, dt: ArrayLike) -> jax.Array:
    """log pi_k(a_k | s_k) for each step of positions (T, 3) under goal (3,) -> (T-1,)."""
    _checked(model)
    if _validate.is_concrete(positions, goal):
        _validate.array("positions", positions, (None, N_POS))
        _validate.array("goal", goal, (N_POS,))
    return _step_log_likelihoods(model, _validate.as_array(positions), _validate.as_array(goal), dt)


@boundary_jit
def _log_likelihood(model, demos, goals, dt):
    pol = _policy(model)
    states, actions = jax.vmap(states_from_positions, in_axes=(0, None))(demos, dt)
    ll = jax.vmap(_policy_logpdfs, in_axes=(None, 0, 0, 0))(pol, states, actions, goals)
    return jnp.mean(ll)


def log_likelihood(model: IOCModel, demos: ArrayLike, goals: ArrayLike, dt: ArrayLike) -> jax.Array:
    """Mean log-likelihood per action of demos (N, T, 3), each under its goal (N, 3) -> ()."""
    _checked(model)
    if _validate.is_concrete(demos, goals):
        dims: dict[str, int] = {}
        _validate.array("demos", demos, ("N", None, N_POS), dims=dims)
        _validate.array("goals", goals, ("N", N_POS), dims=dims)
    return _log_likelihood(model, _validate.as_array(demos), _validate.as_array(goals), dt)


# ---------------------------------------------------------------------------------------------
# Goal posterior


def _check_beta(beta):
    if np.ndim(beta) != 0:
        raise ValueError(f"beta: expected a scalar >= 0, got shape {np.shape(beta)}")
    if _validate.is_concrete(beta):
        _validate.positive_float("beta", beta, strict=False)


def _check_posterior_inputs(model, observed, goals, dt, beta=0.0, length=None):
    # Validation only on concrete inputs: under jit / vmap the caller validates before tracing.
    _checked(model)
    _check_beta(beta)
    if length is not None:
        _validate.length("length", length, np.shape(observed)[0])
    if _validate.is_concrete(observed):
        _validate.array("observed", observed, (None, N_POS))
    if _validate.is_concrete(goals):
        _validate.array("goals", goals, (None, N_POS))
    if _validate.is_concrete(dt):
        dt_f = _validate.positive_float("dt", np.asarray(dt).item() if np.ndim(dt) == 0 else dt)
        if _validate.is_concrete(model.dt) and not np.isclose(dt_f, float(model.dt), rtol=1e-6):
            raise ValueError(
                f"dt: the model was fit with dt={float(model.dt)}, got {dt_f}; resample the observation or refit"
            )


def _goal_logliks(model, observed, goals, dt):
    # (G, T-1): log pi_{k,g}(a_k | s_k), one recursion shared by all goals.
    states, actions = states_from_positions(observed, dt)
    pol = _policy(model)
    return jax.vmap(_policy_logpdfs, in_axes=(None, None, None, 0))(pol, states, actions, goals)


def _plain(horizons, temperature, smoothing):
    """True for eq 10 exactly (no mixture, no tempering, no smoothing): the paper's code path."""
    return (
        horizons is None
        and _validate.is_concrete(temperature, smoothing)
        and float(temperature) == 1.0
        and float(smoothing) == 1.0
    )


def _check_goal_frame(goal_frame):
    if not isinstance(goal_frame, (bool, np.bool_)):
        raise ValueError(f"goal_frame: expected True or False, got {goal_frame!r}")
    return bool(goal_frame)


def _check_horizons(horizons, temperature, smoothing=1.0):
    if horizons is not None:
        try:
            hs = tuple(sorted({_validate.positive_int("horizons", h) for h in horizons}))
        except TypeError:
            raise ValueError(f"horizons: expected None or a sequence of integers >= 1, got {horizons!r}") from None
        if not hs:
            raise ValueError("horizons: expected at least one horizon")
        horizons = hs
    for name, v in (("temperature", temperature), ("smoothing", smoothing)):
        if np.ndim(v) != 0:
            raise ValueError(f"{name}: expected a scalar in (0, 1], got shape {np.shape(v)}")
        if _validate.is_concrete(v) and _validate.positive_float(name, v) > 1.0:
            raise ValueError(f"{name}: expected a number in (0, 1], got {float(v)}")
    return horizons


def _policy_index(k, horizons, H_max):
    """(J,) policy rows for step k under each horizon of the tuple (static)."""
    hs = np.asarray(horizons)
    return jnp.asarray(H_max - hs) + jnp.minimum(k, jnp.asarray(hs - 1))


def _mixture_logliks(model, observed, goals, dt, horizons):
    # (G, J, T-1) step log-likelihoods under each horizon of the mixture.
    H_max = max(horizons)
    pol = _policy(with_horizon(model, H_max))
    states, actions = states_from_positions(observed, dt)
    idx = jax.vmap(lambda k: _policy_index(k, horizons, H_max))(jnp.arange(actions.shape[0])).T  # (J, T-1)

    return jax.vmap(lambda g: jax.vmap(lambda r: _logpdfs_at(pol, r, states, actions, g))(idx))(goals)


def goal_frame_rotation(start: jax.Array, goal: jax.Array) -> jax.Array:
    """R (3, 3) of goal's start -> goal frame: the plane rotation taking e1 to goal - start
    (``jaxtele.methods.predictors.plane_rotation``). start, goal: (3,)."""
    e1 = jnp.zeros_like(goal).at[0].set(1.0)
    return plane_rotation(e1, goal - start)


def to_goal_frame(positions: jax.Array, start: jax.Array, goal: jax.Array) -> tuple[jax.Array, jax.Array]:
    """positions (..., 3) in goal's start -> goal frame (module doc, "Goal frame"): R' (p - start)
    and the goal there, R' (goal - start) = (|goal - start|, 0, 0) up to rounding. start, goal:
    (3,). Returns (positions (..., 3), goal (3,)). Traceable; vmap over goals at the call site."""
    positions, start, goal = jnp.asarray(positions), jnp.asarray(start), jnp.asarray(goal)
    R = goal_frame_rotation(start, goal)
    return (positions - start) @ R, (goal - start) @ R


def _frame_mixture_logliks(model, observed, goals, dt, horizons):
    # (G, J, T-1): each goal's step log-likelihoods of the path in that goal's frame.
    def one(goal):
        local, g_local = to_goal_frame(observed, observed[0], goal)
        return _mixture_logliks(model, local, g_local[None], dt, horizons)[0]

    return jax.vmap(one)(goals)


def _any_logliks(model, observed, goals, dt, horizons, goal_frame):
    if goal_frame:
        return _frame_mixture_logliks(model, observed, goals, dt, horizons)
    return _mixture_logliks(model, observed, goals, dt, horizons)


def _mixture_total(cum, temperature):
    # cum (G, J): per-horizon sums -> (G,) log of the mixture of tempered likelihoods.
    return jax.scipy.special.logsumexp(temperature * cum, axis=-1) - jnp.log(cum.shape[-1])


@boundary_jit
def _goal_posterior_path(model, observed, goals, dt, beta):
    ll = _goal_logliks(model, observed, goals, dt)
    cum = jnp.concatenate([jnp.zeros_like(ll[:, :1]), jnp.cumsum(ll, axis=1)], axis=1).T
    prior = jax.vmap(distance_log_prior, in_axes=(0, None, None))(observed, goals, beta)
    return jax.nn.softmax(cum + prior, axis=-1)


@partial(boundary_jit, static_argnames=("horizons", "goal_frame"))
def _mixture_posterior_path(model, observed, goals, dt, beta, horizons, temperature, smoothing, goal_frame=False):
    ll = _any_logliks(model, causal_smooth(observed, smoothing), goals, dt, horizons, goal_frame)  # (G, J, T-1)
    cum = jnp.concatenate([jnp.zeros_like(ll[..., :1]), jnp.cumsum(ll, axis=-1)], axis=-1)
    total = jax.vmap(_mixture_total, in_axes=(2, None))(cum, temperature)  # (T, G)
    prior = jax.vmap(distance_log_prior, in_axes=(0, None, None))(observed, goals, beta)
    return jax.nn.softmax(total + prior, axis=-1)


def goal_posterior_path(
    model: IOCModel,
    observed: ArrayLike,
    goals: ArrayLike,
    dt: ArrayLike,
    beta: ArrayLike = 0.0,
    *,
    horizons: Sequence[int] | None = None,
    temperature: ArrayLike = 1.0,
    smoothing: ArrayLike = 1.0,
    goal_frame: bool = False,
) -> jax.Array:
    """Posterior after each prefix: observed (T, 3), goals (G, 3) -> (T, G); row t uses s_0..s_t.
    beta: () >= 0; horizons: None (the model's) or a sequence of ints, the durations marginalised
    (module doc, "Unknown duration"); temperature: () in (0, 1]; smoothing: () in (0, 1], the
    ``causal_smooth`` rate applied to the positions whose actions are scored (1: none; the
    distance prior uses the raw position); goal_frame: score each goal's motion in its start -> goal
    frame (module doc, "Goal frame"; the model fitted in those frames)."""
    _check_posterior_inputs(model, observed, goals, dt, beta)
    horizons = _check_horizons(horizons, temperature, smoothing)
    goal_frame = _check_goal_frame(goal_frame)
    observed, goals = _validate.as_array(observed), _validate.as_array(goals)
    if _plain(horizons, temperature, smoothing) and not goal_frame:
        return _goal_posterior_path(model, observed, goals, dt, beta)
    horizons = (model.horizon,) if horizons is None else horizons
    return _mixture_posterior_path(model, observed, goals, dt, beta, horizons, temperature, smoothing, goal_frame)


def goal_posterior(
    model: IOCModel,
    observed: ArrayLike,
    goals: ArrayLike,
    dt: ArrayLike,
    beta: ArrayLike = 0.0,
    length: ArrayLike | None = None,
    *,
    horizons: Sequence[int] | None = None,
    temperature: ArrayLike = 1.0,
    smoothing: ArrayLike = 1.0,
    goal_frame: bool = False,
) -> jax.Array:
    """P(g | observed) for each goal (paper 001 eq 10-11): observed (T, 3), goals (G, 3) -> (G,).

    log P(g | s_0..s_t) = -beta ||p_t - g|| + sum_k log pi_{k,g}(a_k | s_k), normalised over goals.
    beta: () >= 0 (0: the uniform prior). length: optional () int in 1..T, the number of valid
    leading rows of observed (the rest is padding), so trials of different lengths can be vmapped
    at one padded shape (a traced length is clamped to 1..T). horizons, temperature, smoothing: the
    duration mixture, tempering and causal smoothing of the module doc ("Unknown duration",
    ``goal_posterior_path``); goal_frame: each goal's motion in its start -> goal frame (module doc,
    "Goal frame"); the defaults give eq 10.
    """
    _check_posterior_inputs(model, observed, goals, dt, beta, length)
    horizons = _check_horizons(horizons, temperature, smoothing)
    goal_frame = _check_goal_frame(goal_frame)
    length = None if length is None else jnp.asarray(length)
    observed, goals = _validate.as_array(observed), _validate.as_array(goals)
    if _plain(horizons, temperature, smoothing) and not goal_frame:
        return _goal_posterior(model, observed, goals, dt, beta, length)
    horizons = (model.horizon,) if horizons is None else horizons
    return _mixture_posterior(model, observed, goals, dt, beta, length, horizons, temperature, smoothing, goal_frame)


@boundary_jit
def _goal_posterior(model, observed, goals, dt, beta, length):
    T = observed.shape[0]
    ll = _goal_logliks(model, observed, goals, dt)
    if length is None:
        last = observed[-1]
        total = jnp.sum(ll, axis=1)
    else:
        length = jnp.clip(jnp.asarray(length), 1, T)
        last = observed[length - 1]
        total = jnp.sum(jnp.where(jnp.arange(T - 1) < length - 1, ll, 0.0), axis=1)
    return jax.nn.softmax(total + distance_log_prior(last, goals, beta))


@partial(boundary_jit, static_argnames=("horizons", "goal_frame"))
def _mixture_posterior(model, observed, goals, dt, beta, length, horizons, temperature, smoothing, goal_frame=False):
    T = observed.shape[0]
    ll = _any_logliks(model, causal_smooth(observed, smoothing), goals, dt, horizons, goal_frame)
    if length is None:
        last, cum = observed[-1], jnp.sum(ll, axis=-1)
    else:
        length = jnp.clip(jnp.asarray(length), 1, T)
        last = observed[length - 1]
        cum = jnp.sum(jnp.where(jnp.arange(T - 1) < length - 1, ll, 0.0), axis=-1)
    return jax.nn.softmax(_mixture_total(cum, temperature) + distance_log_prior(last, goals, beta))


def most_likely_intent(probs: ArrayLike) -> jax.Array:
    """I of eq 10: the probability of the most likely goal, probs (G,) -> (). argmax gives which goal."""
    return jnp.max(probs, axis=-1)


# ---------------------------------------------------------------------------------------------
# Online predictor


class IOCPredictorState(NamedTuple):
    t: jnp.ndarray  # () int, number of positions seen
    state: jnp.ndarray  # (10,) last state s_{t-1}
    loglik: jnp.ndarray  # (G, J) sum of log pi over the actions seen, per horizon of the mixture
    belief: Belief  # the last belief (kept on a non-finite position)


def ioc_predictor(
    model: IOCModel,
    goals: ArrayLike,
    dt: ArrayLike,
    beta: ArrayLike = 0.0,
    *,
    goal_frame: bool = False,
    horizons: Sequence[int] | None = None,
    temperature: ArrayLike = 1.0,
    smoothing: ArrayLike = 1.0,
) -> Predictor:
    """Streaming goal_posterior: Predictor(init, update) with update(state, position (3,)).

    The policy is computed once here; each update adds one log pi per goal and horizon (O(G J))
    and returns Belief(goal_posterior of the positions seen so far, 1 - H / log G). init() takes no
    argument: feed the first position too (it sets s_0 at rest and returns the distance prior).
    goal_frame: True gives ``_frame_predictor``, one state per goal in that goal's frame; horizons,
    temperature, smoothing: as in ``goal_posterior`` (the defaults give eq 10). A non-finite
    position keeps the state and the last belief (``jaxtele.methods.predictors.hold_if_nonfinite``).
    """
    _check_posterior_inputs(model, np.zeros((1, N_POS)), goals, dt, beta)
    horizons = _check_horizons(horizons, temperature, smoothing)
    if _check_goal_frame(goal_frame):
        return _frame_predictor(model, goals, dt, beta, horizons, temperature, smoothing)
    hs = (model.horizon,) if horizons is None else horizons
    H_max = max(hs)
    goals = jnp.asarray(goals)
    pol = _policy(with_horizon(model, H_max) if H_max != model.horizon else model)
    dtype = pol.K.dtype
    goals = goals.astype(dtype)
    plain = _plain(horizons, temperature, smoothing)

    def init():
        return IOCPredictorState(
            jnp.array(0, jnp.int32),
            jnp.zeros(N_STATE, dtype),
            jnp.zeros((goals.shape[0], len(hs)), dtype),
            uniform_belief(goals.shape[0], dtype),
        )

    def update(st: IOCPredictorState, position):
        raw = jnp.asarray(position, dtype)
        prev = st.state
        # causal_smooth's step (the first position passes unchanged), then the same arithmetic as
        # states_from_positions, so streaming and batch agree to rounding.
        position = raw if plain else jnp.where(st.t == 0, raw, prev[0:3] + smoothing * (raw - prev[0:3]))
        v = (position - prev[0:3]) / dt
        acc = (v - prev[3:6]) / dt
        idx = _policy_index(st.t - 1, hs, H_max)  # (J,)
        x = jax.vmap(augment, in_axes=(None, 0))(prev, goals)  # (G, 13)
        per_h = jax.vmap(maxent_lqr.policy_logpdf, in_axes=(0, 0, 0, None, None))
        step_ll = jax.vmap(lambda xg: per_h(pol.K[idx], pol.H[idx], pol.log_norm[idx], xg, v))(x)  # (G, J)
        first = st.t == 0
        loglik = jnp.where(first, st.loglik, st.loglik + step_ll)
        new_state = jnp.where(first, initial_state(position), jnp.concatenate([position, v, acc, jnp.ones(1, dtype)]))
        total = loglik[:, 0] if plain else _mixture_total(loglik, temperature)
        logits = total + distance_log_prior(raw, goals, beta)
        belief = belief_from_logits(logits)
        return hold_if_nonfinite(raw, st, IOCPredictorState(st.t + 1, new_state, loglik, belief), st.belief, belief)

    return Predictor(init, update)


class IOCFramePredictorState(NamedTuple):
    t: jnp.ndarray  # () int, number of positions seen
    start: jnp.ndarray  # (3,) S, the first position
    last: jnp.ndarray  # (3,) the last (smoothed) world position
    states: jnp.ndarray  # (G, 10) last state s_{t-1} of each goal, in that goal's frame
    loglik: jnp.ndarray  # (G, J) sum of log pi over the actions seen, per horizon of the mixture
    belief: Belief  # the last belief (kept on a non-finite position)


def _frame_predictor(model, goals, dt, beta, horizons, temperature, smoothing) -> Predictor:
    """The streaming form of goal_posterior(..., goal_frame=True): the world position is smoothed
    as ``causal_smooth`` does, mapped into every goal's frame (``to_goal_frame``, S fixed at the first
    update) and differenced there, the same arithmetic as the batch form."""
    hs = (model.horizon,) if horizons is None else horizons
    H_max = max(hs)
    pol = _policy(with_horizon(model, H_max) if H_max != model.horizon else model)
    dtype = pol.K.dtype
    goals = jnp.asarray(goals).astype(dtype)
    G = goals.shape[0]

    def init():
        z3 = jnp.zeros(N_POS, dtype)
        return IOCFramePredictorState(
            jnp.array(0, jnp.int32),
            z3,
            z3,
            jnp.zeros((G, N_STATE), dtype),
            jnp.zeros((G, len(hs)), dtype),
            uniform_belief(G, dtype),
        )

    def update(st: IOCFramePredictorState, position):
        raw = jnp.asarray(position, dtype)
        first = st.t == 0
        start = jnp.where(first, raw, st.start)
        q = jnp.where(first, raw, st.last + smoothing * (raw - st.last))
        local, g_local = jax.vmap(lambda g: to_goal_frame(q, start, g))(goals)  # (G, 3) each
        prev = st.states
        v = (local - prev[:, 0:3]) / dt
        acc = (v - prev[:, 3:6]) / dt
        idx = _policy_index(st.t - 1, hs, H_max)  # (J,)
        per_h = jax.vmap(maxent_lqr.policy_logpdf, in_axes=(0, 0, 0, None, None))
        step_ll = jax.vmap(lambda s, g, a: per_h(pol.K[idx], pol.H[idx], pol.log_norm[idx], augment(s, g), a))(
            prev, g_local, v
        )  # (G, J)
        loglik = jnp.where(first, st.loglik, st.loglik + step_ll)
        ones = jnp.ones((G, 1), dtype)
        states = jnp.where(first, jax.vmap(initial_state)(local), jnp.concatenate([local, v, acc, ones], axis=1))
        logits = _mixture_total(loglik, temperature) + distance_log_prior(raw, goals, beta)
        belief = belief_from_logits(logits)
        return hold_if_nonfinite(
            raw, st, IOCFramePredictorState(st.t + 1, start, q, states, loglik, belief), st.belief, belief
        )

    return Predictor(init, update)


# ---------------------------------------------------------------------------------------------
# Sampling


def sample_trajectories(key: jax.Array, model: IOCModel, goal: ArrayLike, s0: ArrayLike, T: int) -> jax.Array:
    """Sample positions (T, 3) from the maximum-entropy policy towards goal (3,), from state s0 (10,).

    Step t uses pi_min(t, horizon-1); s_{t+1} = A s_t + B a_t + w_t. T: static int >= 1. vmap over
    keys (and goals, start states) for many trajectories.
    """
    T = _validate.positive_int("T", T)
    _checked(model)
    if _validate.is_concrete(goal, s0):
        _validate.array("goal", goal, (N_POS,))
        _validate.array("s0", s0, (N_STATE,))
    return _sample_trajectories(key, model, goal, s0, T)


@partial(boundary_jit, static_argnames=("T",))
def _sample_trajectories(key, model: IOCModel, goal, s0, T: int):
    pol = _policy(model)
    H = model.horizon
    m = N_ACTION
    # A square root of Sigma_w that tolerates the default zero (no Cholesky of a singular matrix).
    lam, U = jnp.linalg.eigh(model.Sigma_w)
    w_sqrt = U * jnp.sqrt(jnp.clip(lam, 0.0))[None, :]
    chol_H = jnp.linalg.cholesky(pol.H)  # (H, m, m)
    s0 = jnp.asarray(s0, pol.K.dtype)
    goal = jnp.asarray(goal, pol.K.dtype)

    def step(s, inputs):
        t, k = inputs
        ka, kw = jax.random.split(k)
        i = jnp.minimum(t, H - 1)
        z = jax.random.normal(ka, (m,), s.dtype)
        # a ~ N(-K x, (2 H)^-1): with H = L L', L'^-1 z / sqrt(2) has covariance (2 H)^-1.
        eps = jax.scipy.linalg.solve_triangular(chol_H[i].T, z, lower=False) / jnp.sqrt(2.0)
        a = maxent_lqr.policy_mean(pol.K[i], augment(s, goal)) + eps
        w = w_sqrt @ jax.random.normal(kw, (N_STATE,), s.dtype)
        s_next = model.A @ s + model.B @ a + w
        return s_next, s_next

    keys = jax.random.split(key, T - 1)
    _, ss = lax.scan(step, s0, (jnp.arange(T - 1), keys))
    return jnp.concatenate([s0[None], ss], axis=0)[:, :N_POS]


# ---------------------------------------------------------------------------------------------
# Learning


class _Params(NamedTuple):
    raw_M: jnp.ndarray  # (13, 13)
    raw_F: jnp.ndarray  # (9, 9)


def _spd_from_raw(raw, scale, reg):
    # L lower triangular with a positive diagonal; M = D^-1 L L' D^-1 + reg I.
    L = jnp.tril(raw, -1) + jnp.diag(jnp.exp(jnp.diagonal(raw)))
    Ls = L / scale[:, None]
    return Ls @ Ls.T + reg * jnp.eye(raw.shape[0], dtype=raw.dtype)


def _model_from_params(params, scale_M, scale_F, reg, A, B, Sigma_w, dt, horizon, history):
    return IOCModel(
        _spd_from_raw(params.raw_M, scale_M, reg),
        _spd_from_raw(params.raw_F, scale_F, reg),
        A,
        B,
        Sigma_w,
        dt,
        horizon,
        history,
    )


def _fit_impl(key, states, actions, goals, dt, learning_rate, reg, process_noise, n_iter, horizon, lengths=None):
    dtype = states.dtype
    A, B = dynamics(dt)
    A, B = A.astype(dtype), B.astype(dtype)
    Sigma_w = jnp.zeros((N_STATE, N_STATE), dtype).at[:N_KIN, :N_KIN].set(process_noise * jnp.eye(N_KIN, dtype=dtype))

    def spread(x):  # per-feature standard deviation, floored so a constant feature keeps scale 1
        sd = jnp.std(x.reshape(-1, x.shape[-1]), axis=0)
        return jnp.where(sd > 1e-8, sd, 1.0)

    s_scale = spread(states[..., :N_KIN])
    scale_M = jnp.concatenate([spread(actions), s_scale, jnp.ones(1, dtype)])
    scale_F = s_scale
    k1, k2 = jax.random.split(key)
    params0 = _Params(
        0.01 * jax.random.normal(k1, (N_ACTION + N_STATE,) * 2, dtype),
        0.01 * jax.random.normal(k2, (N_KIN, N_KIN), dtype),
    )
    empty = jnp.zeros((0,), dtype)

    def loss(params):
        model = _model_from_params(params, scale_M, scale_F, reg, A, B, Sigma_w, dt, horizon, empty)
        pol = _policy(model)
        if lengths is None:
            ll = jax.vmap(_policy_logpdfs, in_axes=(None, 0, 0, 0))(pol, states, actions, goals)
            return -jnp.mean(ll)
        ll, mask = jax.vmap(_own_horizon_logpdfs, in_axes=(None, 0, 0, 0, 0))(pol, states, actions, goals, lengths)
        return -jnp.sum(jnp.where(mask, ll, 0.0)) / jnp.sum(mask)

    opt = optax.adam(learning_rate)
    value_and_grad = jax.value_and_grad(loss)

    def step(carry, _):
        params, opt_state, best, best_loss = carry
        value, grads = value_and_grad(params)
        # Keep the best iterate seen: Adam's last step is not guaranteed to be its best.
        better = value < best_loss
        best = jax.tree_util.tree_map(lambda b, p: jnp.where(better, p, b), best, params)
        best_loss = jnp.where(better, value, best_loss)
        updates, opt_state = opt.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state, best, best_loss), value

    carry0 = (params0, opt.init(params0), params0, jnp.array(jnp.inf, dtype))
    (_, _, best, _), history = lax.scan(step, carry0, None, length=n_iter)
    return _model_from_params(best, scale_M, scale_F, reg, A, B, Sigma_w, jnp.asarray(dt, dtype), horizon, history)


_fit_jit = jax.jit(_fit_impl, static_argnames=("n_iter", "horizon"))


def _own_horizon_logpdfs(pol: SoftPolicy, states, actions, goal, length):
    # A demonstration of `length` positions has length - 1 actions and ends at its own final cost:
    # step k is scored under the row with time-to-go length - 1 - k; padded steps are masked.
    H = pol.K.shape[0]
    k = jnp.arange(actions.shape[0])
    idx = jnp.clip(H - (length - 1) + k, 0, H - 1)
    return _logpdfs_at(pol, idx, states, actions, goal), k < length - 1


def causal_smooth(positions: jax.Array, rate: ArrayLike) -> jax.Array:
    """First-order causal low-pass of positions (T, D): q_0 = p_0, q_t = q_{t-1} + rate (p_t - q_{t-1});
    rate: () in (0, 1] (1: unchanged). Velocities and accelerations of q are what the predictor
    differences when ``smoothing`` is set (noisy samples make the backward differences of eq 7
    noise-dominated: sd(v) ~ sqrt(2) sd(p) / dt, sd(acc) ~ sqrt(6) sd(p) / dt^2)."""
    positions = jnp.asarray(positions)

    def step(q, p):
        q = q + rate * (p - q)
        return q, q

    _, out = lax.scan(step, positions[0], positions[1:])
    return jnp.concatenate([positions[:1], out], axis=0)


def fit(
    key: jax.Array,
    demos: ArrayLike,
    goals: ArrayLike,
    dt: float,
    n_iter: int,
    *,
    learning_rate: float = 0.05,
    reg: float = 1e-6,
    process_noise: float = 0.0,
    lengths: ArrayLike | None = None,
) -> IOCModel:
    """Learn M and M_F from demonstrations by maximum causal entropy (paper 001 III-B).

    key: PRNG key (initial Cholesky factors); demos: (N, T, 3) end-effector positions every dt,
    each starting at rest and ending at its goal, T >= 2; goals: (N, 3) the goal of each demo;
    dt: () > 0 sampling period; n_iter: Adam steps (one jitted lax.scan); learning_rate: Adam step
    on the Cholesky factors; reg: added to the diagonal of M and M_F; process_noise: variance of
    Sigma_w on the kinematic components (only moves the value constants); lengths: None (every
    demonstration ends its reach at step T - 1) or (N,) ints in 2..T, the valid positions of each
    (padded after with anything finite): demonstration i's step k is then scored under the policy
    with time-to-go lengths[i] - 1 - k (its own duration), padded steps not at all.
    Returns IOCModel with horizon T - 1 and fit_history (n_iter,), the mean negative
    log-likelihood per action at each step; the best iterate is returned.
    """
    dims: dict[str, int] = {}
    demos = _validate.array("demos", demos, ("N", None, N_POS), dims=dims)
    goals = _validate.array("goals", goals, ("N", N_POS), dims=dims)
    if demos.shape[1] < 2:
        raise ValueError(f"demos: expected shape (N, T, 3) with T >= 2 positions, got {demos.shape}")
    dt = _validate.positive_float("dt", dt)
    n_iter = _validate.positive_int("n_iter", n_iter)
    learning_rate = _validate.positive_float("learning_rate", learning_rate)
    reg = _validate.positive_float("reg", reg, strict=False)
    process_noise = _validate.positive_float("process_noise", process_noise, strict=False)
    if lengths is not None:
        lengths = _validate.lengths("lengths", lengths, demos.shape[0], demos.shape[1])
        if np.any(lengths < 2):
            raise ValueError("lengths: expected lengths >= 2 (at least one action per demonstration)")
        lengths = jnp.asarray(lengths)
    demos_j = jnp.asarray(demos)
    dtype = demos_j.dtype if jnp.issubdtype(demos_j.dtype, jnp.floating) else jnp.float32
    demos_j = demos_j.astype(dtype)
    states, actions = jax.vmap(states_from_positions, in_axes=(0, None))(demos_j, jnp.asarray(dt, dtype))
    model = _fit_jit(
        key,
        states,
        actions,
        jnp.asarray(goals, dtype),
        jnp.asarray(dt, dtype),
        jnp.asarray(learning_rate, dtype),
        jnp.asarray(reg, dtype),
        jnp.asarray(process_noise, dtype),
        n_iter=n_iter,
        horizon=demos.shape[1] - 1,
        lengths=lengths,
    )
    history = np.asarray(model.fit_history)
    if not np.all(np.isfinite(history)):
        first = int(np.argmin(np.isfinite(history)))
        raise ValueError(
            f"learning_rate: the optimisation diverged (non-finite loss from step {first} of "
            f"{n_iter}) with learning_rate={learning_rate}; use a smaller learning_rate"
        )
    return model
