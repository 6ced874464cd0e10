"""Shared autonomy by hindsight optimisation: the field's standard baseline, as an arbiter.

S. Javdani, S. S. Srinivasa, J. A. Bagnell, "Shared Autonomy via Hindsight Optimization", RSS 2015
(extended in IJRR 37(7), 2018). The user's goal g is unknown; the robot keeps a distribution b(g)
over the goals and acts to minimise the expected cost-to-go. Each goal has a cost-to-go V_g(x) and
an action value Q_g(x, u, a) for the user's action u and the robot's action a; the POMDP is
approximated in hindsight (QMDP): the robot's action minimises sum_g b(g) Q_g(x, u, a), as if the
goal were revealed after this step. The user is modelled as noisily optimal (MaxEnt inverse optimal
control): p(u | x, g) ~ exp(-(Q_g(x, u) - V_g(x))), so the belief update after a user action is

    log b(g) <- log b(g) - (Q_g(x, u) - V_g(x)),  normalised, no goal above ``max_prob``.

Cost, as in the authors' reference code (personalrobotics/ada_assistance_policy,
HuberAssistancePolicy.py and GoalPredictor.py; positions only): with d = |x - g|, the cost rate is
a Huber-like function of the distance, c(d) = (m / delta) d + c0 within ``delta`` of the goal and
m + c0 beyond, and V(d) its integral over a straight path at unit speed (V(d) = m d^2 / (2 delta) +
c0 d within delta, (m + c0) d - m delta / 2 beyond). An action is a velocity applied for the
control period tau: Q_g(x, u) = tau c(d) + V_g(x + tau u). The robot's action has a quadratic cost,
tau k |a|^2 / 2, so that

    a* = argmin_a sum_g b(g) [ Vd_g(y + tau a) ] + tau k |a|^2 / 2,   y = x + tau u,

with Vd the cost-to-go whose gradient is damped within ``damping_distance`` of the goal (the
reference code scales the action by d / 2 cm there: "to make it not jumpy"; Vd'(d) = V'(d) min(d /
d_damp, 1), so Vd is smooth and convex). a* is the fixed point a = -(1 / k) sum_g b(g) grad Vd_g(y +
tau a), a contraction for tau (m / delta) / k < 1 (0.02 x 32 / 40 = 0.016 at the defaults), reached
by ``iterations`` steps; one step is the reference code's first-order action
-(1 / k) sum_g b(g) grad Vd_g(y) (``get_assisted_action``). The robot moves with the user's action
plus a* (the blend of the paper: the two velocities add). In jaxtele's position loops the operator
commands a target position: the user's action is the velocity of that command, and the arbiter
adds the integral of a* to it (the command is the operator's plus the assistance's accumulated
displacement), so the operator's corrections act on the robot as the user's input does in the paper.

Defaults (each from the reference code, the constants named there): linear_multiplier m 2.25
(TRANSLATION_LINEAR_MULTIPLIER), delta 0.07 m (TRANSLATION_DELTA_SWITCH), constant_add c0 0.2
(TRANSLATION_CONSTANT_ADD), robot_cost k 40 (ROBOT_TRANSLATION_COST_MULTIPLIER), damping_distance
0.02 m (dist_translation_limit), max_prob 0.99 (GoalPredictor.max_prob_any_goal). tau: the loop's
control period (the reference code's ACTION_APPLY_TIME is 0.1 s at its own rate; with tau the
period, the evidence per second of the belief update and the assistance's velocity do not depend on
the rate: OUR choice).

The arbiter has the face of ``jaxtele.methods.arbitration.Arbiter``: ``init(operator_cmd (C,)) -> state``,
``update(state, belief, operator_cmd (C,), assist_cmds (G, C), position (C,) or None) -> (state,
command (C,), alpha ())``; the goals are the assistive targets ``assist_cmds``, the incoming
``belief`` is not used (the method keeps its own, ``HindsightState.log_belief``: read it with
``belief``), and alpha is the assistance's share of the command's motion, |a*| / (|u| + |a*|).
Everything is differentiable in the continuous parameters (m, delta, c0, k, ...), so ``jaxtele tune``
can tune them.

Within a joint blend (paper 001's pointing, eq 12) the arbiter stays Cartesian, as the paper's
robot executes a twist (``in_joints``, ``jaxtele.methods.arbitration.cartesian_in_joints``): the
user's action is the velocity of the end effector that the operator's joint command A_tel puts the
arm at, FK(A_tel); the assistance's displacement is added to that position and the robot's joint
command is its IK seeded at A_tel (A_tel itself while the displacement is zero). Blending joint
angles instead would need a joint-space cost-to-go, which the method does not define.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate
from jaxtele.core.numerics import safe_norm
from jaxtele.methods import defaults
from jaxtele.methods.arbitration import Arbiter, cartesian_in_joints
from jaxtele.methods.predictors import Belief, Predictor

__all__ = [
    "HindsightParams",
    "HindsightState",
    "PredictorState",
    "cost_rate",
    "value",
    "damped_value",
    "damped_gradient",
    "q_minus_v",
    "belief_update",
    "hindsight_action",
    "hindsight",
    "belief",
    "predictor",
    "DEFAULT_PARAMS",
]


class HindsightParams(NamedTuple):
    """The cost's parameters (module docstring), each default the reference code's constant:
    linear_multiplier m (TRANSLATION_LINEAR_MULTIPLIER), delta [m] (TRANSLATION_DELTA_SWITCH),
    constant_add c0 (TRANSLATION_CONSTANT_ADD), robot_cost k (ROBOT_TRANSLATION_COST_MULTIPLIER),
    damping_distance [m] (dist_translation_limit), max_prob (GoalPredictor.max_prob_any_goal)."""

    linear_multiplier: float = defaults.HINDSIGHT["linear_multiplier"]
    delta: float = defaults.HINDSIGHT["delta"]
    constant_add: float = defaults.HINDSIGHT["constant_add"]
    robot_cost: float = defaults.HINDSIGHT["robot_cost"]
    damping_distance: float = defaults.HINDSIGHT["damping_distance"]
    max_prob: float = defaults.HINDSIGHT["max_prob"]


DEFAULT_PARAMS = HindsightParams()
"""The reference code's parameters (``HindsightParams()``)."""


class HindsightState(NamedTuple):
    log_belief: jax.Array  # (G,) log b(g)
    last_operator: jax.Array  # (C,) the operator's command at the last update
    last_position: jax.Array  # (C,) the robot's position (or the last command) at the last update
    offset: jax.Array  # (C,) the assistance's accumulated displacement
    started: jax.Array  # () bool


def cost_rate(d: ArrayLike, p: HindsightParams) -> jax.Array:
    """c(d) (): the cost per second of being d from the goal, moving at unit speed."""
    return jnp.where(
        d <= p.delta, p.linear_multiplier / p.delta * d + p.constant_add, p.linear_multiplier + p.constant_add
    )


def value(d: ArrayLike, p: HindsightParams) -> jax.Array:
    """V(d) (): the cost-to-go from distance d (the integral of ``cost_rate``)."""
    m, delta, c0 = p.linear_multiplier, p.delta, p.constant_add
    return jnp.where(d <= delta, 0.5 * m / delta * d * d + c0 * d, (m + c0) * d - 0.5 * m * delta)


def damped_value(d: ArrayLike, p: HindsightParams) -> jax.Array:
    """Vd(d) (): the cost-to-go whose derivative is V'(d) min(d / damping_distance, 1)
    (damping_distance <= delta)."""
    m, delta, c0, e = p.linear_multiplier, p.delta, p.constant_add, p.damping_distance
    q = m / delta
    inner = q * d**3 / (3.0 * e) + c0 * d * d / (2.0 * e)
    at_e = q * e * e / 3.0 + c0 * e / 2.0
    middle = at_e + 0.5 * q * (d * d - e * e) + c0 * (d - e)
    at_delta = at_e + 0.5 * q * (delta * delta - e * e) + c0 * (delta - e)
    return jnp.where(d <= e, inner, jnp.where(d <= delta, middle, at_delta + (m + c0) * (d - delta)))


def damped_gradient(x: ArrayLike, goal: ArrayLike, p: HindsightParams) -> jax.Array:
    """grad_x Vd(|x - goal|) (C,): x, goal (C,)."""
    diff = x - goal
    d = safe_norm(diff)
    slope = cost_rate(d, p) * jnp.minimum(d / p.damping_distance, 1.0)
    return slope * diff / jnp.maximum(d, 1e-12)


def q_minus_v(x: ArrayLike, u: ArrayLike, goals: ArrayLike, p: HindsightParams, tau: ArrayLike) -> jax.Array:
    """Q_g(x, u) - V_g(x) (G,) of a user action u (C,) (a velocity over tau) at x (C,), goals (G, C):
    the MaxEnt user model's negative log-likelihood up to a constant."""
    d_now = safe_norm(x[None] - goals, axis=-1)
    d_next = safe_norm((x + tau * u)[None] - goals, axis=-1)
    return tau * cost_rate(d_now, p) + value(d_next, p) - value(d_now, p)


def belief_update(
    log_belief: ArrayLike, x: ArrayLike, u: ArrayLike, goals: ArrayLike, p: HindsightParams, tau: ArrayLike
) -> jax.Array:
    """The MaxEnt belief update (module docstring) -> log b (G,), normalised, every probability at
    most ``max_prob`` (the excess of the most likely goal spread evenly over the others, as the
    reference code's ``clip_prob``; G = 1 is left at 1)."""
    lb = log_belief - q_minus_v(x, u, goals, p, tau)
    lb = lb - jax.nn.logsumexp(lb)
    G = lb.shape[0]
    if G == 1:
        return lb
    probs = jnp.exp(lb)
    top = jnp.argmax(probs)
    excess = jnp.maximum(probs[top] - p.max_prob, 0.0)
    probs = jnp.where(jnp.arange(G) == top, probs - excess, probs + excess / (G - 1))
    return jnp.log(probs)


def hindsight_action(
    probs: ArrayLike, y: ArrayLike, goals: ArrayLike, p: HindsightParams, tau: ArrayLike, iterations: int = 8
) -> jax.Array:
    """a* (C,): the robot action minimising the expected cost-to-go after the user's action
    (module docstring); probs (G,) the belief, y (C,) the position after the user's action, goals
    (G, C). iterations = 1 is the reference code's first-order action."""

    def step(a, _):
        grads = jax.vmap(damped_gradient, in_axes=(None, 0, None))(y + tau * a, goals, p)
        return -(probs @ grads) / p.robot_cost, None

    a, _ = jax.lax.scan(step, jnp.zeros_like(y), None, length=iterations)
    return a


def _check(p: HindsightParams, tau, iterations):
    for name in ("linear_multiplier", "constant_add"):
        _validate.positive_float(name, getattr(p, name), strict=False)
    for name in ("delta", "robot_cost", "damping_distance"):
        _validate.positive_float(name, getattr(p, name))
    if not 0.0 < float(p.max_prob) <= 1.0:
        raise ValueError(f"max_prob: expected a probability in (0, 1], got {p.max_prob}")
    if float(p.damping_distance) > float(p.delta):
        raise ValueError(f"damping_distance: expected at most delta ({p.delta} m), got {p.damping_distance}")
    _validate.positive_float("tau", tau)
    _validate.positive_int("iterations", iterations)


def hindsight(
    tau: ArrayLike, n_goals: int, params: HindsightParams = DEFAULT_PARAMS, *, iterations: int = 8
) -> Arbiter:
    """The hindsight-optimisation arbiter (module docstring). tau: the control period (s);
    n_goals: G, the goals (the rows of ``assist_cmds``); params: ``HindsightParams`` (floats, or
    traced values inside a loop); iterations: the fixed-point steps of the action (1: the reference
    code's first-order action). The belief starts uniform."""
    G = _validate.positive_int("n_goals", n_goals)
    if _validate.is_concrete(*params, tau):
        _check(params, tau, iterations)

    def init(operator_cmd):
        operator_cmd = jnp.asarray(operator_cmd)
        return HindsightState(
            log_belief=jnp.full((G,), -np.log(G), operator_cmd.dtype),
            last_operator=operator_cmd,
            last_position=operator_cmd,
            offset=jnp.zeros_like(operator_cmd),
            started=jnp.array(False),
        )

    def update(state, belief_in, operator_cmd, assist_cmds, position=None):
        del belief_in  # the method keeps its own belief
        if assist_cmds.shape[0] != G:
            raise ValueError(f"assist_cmds: expected {G} goals (n_goals), got shape {assist_cmds.shape}")
        log_b = state.log_belief
        x = state.last_position if position is None else position
        u = jnp.where(state.started, (operator_cmd - state.last_operator) / tau, jnp.zeros_like(operator_cmd))
        log_b = belief_update(log_b, x, u, assist_cmds, params, tau)
        a = hindsight_action(jnp.exp(log_b), x + tau * u, assist_cmds, params, tau, iterations)
        offset = state.offset + tau * a
        command = operator_cmd + offset
        alpha = safe_norm(a) / (safe_norm(u) + safe_norm(a) + 1e-12)
        new_last = command if position is None else position
        return HindsightState(log_b, operator_cmd, new_last, offset, jnp.array(True)), command, alpha

    cartesian = Arbiter(init, update)
    return cartesian._replace(in_joints=lambda kin: cartesian_in_joints(cartesian, kin))


def belief(state: HindsightState | PredictorState) -> Belief:
    """The goal distribution of a ``HindsightState`` (the arbiter's) or a ``PredictorState`` as a
    ``Belief`` (probs (G,), confidence 1 - H / log G)."""
    probs = jnp.exp(state.log_belief)
    G = probs.shape[0]
    ent = -jnp.sum(jnp.where(probs > 0, probs * state.log_belief, 0.0))
    return Belief(probs, 1.0 - ent / np.log(G) if G > 1 else jnp.ones((), probs.dtype))


class PredictorState(NamedTuple):
    log_belief: jax.Array  # (G,) log b(g)
    last: jax.Array  # (D,) the last position seen
    started: jax.Array  # () bool


def predictor(goals: ArrayLike, tau: ArrayLike, params: HindsightParams = DEFAULT_PARAMS) -> Predictor:
    """Hindsight optimisation's goal distribution as a predictor of observed positions (a
    ``jaxtele.methods.predictors.Predictor``): each position p_k is the user's command, so the user's action
    is u = (p_k - p_{k-1}) / tau at x = p_{k-1} (u = 0 at the first, x = p_0), the belief update of
    ``hindsight``'s arbiter driven by the same commands with the robot at the previous one (the
    robot that follows the command exactly: the predictor benchmark's trajectories). goals (G, D),
    any D; tau: the sampling period (s). The belief starts uniform; the Belief's confidence is
    ``belief``'s."""
    goals = jnp.asarray(goals)
    if goals.ndim != 2 or goals.shape[0] < 1:
        raise ValueError(f"goals: expected shape (G, D) with G >= 1, got {goals.shape}")
    G = goals.shape[0]
    if _validate.is_concrete(*params, tau):
        _check(params, tau, 1)

    def init():
        return PredictorState(
            jnp.full((G,), -np.log(G), goals.dtype), jnp.zeros(goals.shape[1:], goals.dtype), jnp.array(False)
        )

    def update(state, position):
        position = jnp.asarray(position, goals.dtype)
        x = jnp.where(state.started, state.last, position)
        u = (position - x) / tau
        log_b = belief_update(state.log_belief, x, u, goals, params, tau)
        new = PredictorState(log_b, position, jnp.array(True))
        return new, belief(new)

    return Predictor(init, update)
