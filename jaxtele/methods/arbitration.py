"""Arbitration: how much to assist, and the blend of the operator's and the assistive command.

One convention for the whole package (paper 000, eq 29): ``alpha`` is the **assistance level**,

    command = (1 - alpha) * operator_cmd + alpha * assist_cmd,      alpha in [0, 1],

so alpha = 0 is direct teleoperation and alpha = 1 full autonomy. Paper 001 (eq 12) weights the
operator instead, A_r = alpha' A_tel + (1 - alpha') A_assist; its parameters map onto ours by
alpha = 1 - alpha':

- no assist (alpha' = 1)                      -> alpha = 0 (``fixed(0.0)``);
- sigmoid, eq 13, alpha' = 1 / (1 + exp(-a (1 - I) + o)) = sigmoid(a (1 - I) - o)
                                               -> alpha = 1 - alpha' = sigmoid(o - a (1 - I))
  (``intent_sigmoid`` takes (a, o) exactly as printed in the paper);
- step, eq 14, alpha' = 1 if I < I_threshold else c
                                               -> alpha = 0 if I < I_threshold else 1 - c;
- alpha' >= alpha_min                          -> alpha <= 1 - alpha_min (``max_alpha``).

Paper 001 also keeps alpha' = 1 until the end-effector has travelled 0.6 m (the travel gate): the
arbiter state accumulates the distance travelled by the end effector (the ``position`` passed to
``update``; when it is omitted, the previous blended command stands in for it, which for a
position-controlled arm tracking its target is the same up to the tracking lag).

Every hard switch has a smooth variant (``smooth=True``, temperature ``sharpness``) so that
``jax.grad`` flows to the thresholds, the sigmoid parameters and alpha: the step becomes a
sigmoid of (I - I_threshold) * sharpness, the travel gate a sigmoid of (travel - 0.6) * sharpness,
the confidence switch of paper 000 (eq 21) a sigmoid of (conf - T) * sharpness, and the choice of
the assisted goal (argmax of the belief) becomes the belief-weighted mean of the assistive commands.

Arbiters follow the optax pattern: ``Arbiter(init, update)`` with
``init(operator_cmd (C,)) -> state`` and
``update(state, belief, operator_cmd (C,), assist_cmds (G, C), position=None) -> (state, command (C,), alpha ())``
where ``belief`` has ``probs (G,)`` and ``confidence ()`` (``jaxtele.methods.predictors.Belief``).

Joint-space blending (paper 001 eq 12, ``jaxtele.sim.position_loop.joint_blend_step``) hands an
arbiter joint commands: A_tel as ``operator_cmd`` and A_assist as every row of ``assist_cmds``, so
a blend rule acts on joints unchanged. An arbiter whose assistance is Cartesian (hindsight
optimisation's velocity toward the goals) says so by its ``in_joints``: the loop gives it the step's
``JointKinematics`` and runs ``in_joints(kin)``, an arbiter of the same state that reads the
operator's end-effector position FK(A_tel) and sends its Cartesian command as IK seeded at A_tel
(``cartesian_in_joints``; ``joint_arbiter`` picks). ``choose`` carries the choice through, so
joint-blend and Cartesian arbiters are groups of one compiled loop.

Every constructor validates its concrete parameters (assistance levels, thresholds and alpha_min
in [0, 1], finite sigmoid parameters, gate_distance >= 0 or None, sharpness > 0, method 0, 1 or
2) and raises ``ValueError`` naming the parameter; traced parameters (sweeps, tuning) pass
unchecked. ``update`` checks the shapes (G >= 1 assistive commands, one per belief entry, of the
operator command's size) at trace time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from jaxtele.core import _validate
from jaxtele.core.numerics import safe_norm
from jaxtele.methods import defaults

__all__ = [
    "Arbiter",
    "ArbiterState",
    "JointKinematics",
    "cartesian_in_joints",
    "joint_arbiter",
    "blend",
    "select_assist",
    "switch",
    "Gate",
    "GATE_DISTANCE",
    "fixed",
    "confidence_switch",
    "intent_sigmoid",
    "intent_step",
    "intent_arbitration",
    "INTENT_METHODS",
    "intent",
    "choose",
]


class ArbiterState(NamedTuple):
    travelled: jax.Array  # () distance travelled so far by the end effector
    last_position: jax.Array  # (C,) last end-effector position (or command) seen
    started: jax.Array  # () bool, False until the first update


class Arbiter(NamedTuple):
    """init, update: the module docstring's. in_joints: None for a rule that blends whatever
    commands it is given (in joint blending, the joint commands), or in_joints(kin:
    ``JointKinematics``) -> Arbiter, the arbiter as it acts within a joint blend (same state; its
    update takes A_tel (nq,) and returns a joint command (nq,))."""

    init: Callable
    update: Callable
    in_joints: Callable | None = None


class JointKinematics(NamedTuple):
    """One step's kinematics of a joint blend, for a Cartesian arbiter: fk(q (nq,)) -> (3,) the
    active arm's end-effector position; ik(q_seed (nq,), x (3,)) -> (nq,) joints that put it at x,
    from the seed (the other arms kept where the seed has them); targets (G, 3) the goals'
    Cartesian assistive targets."""

    fk: Callable
    ik: Callable
    targets: jax.Array


def cartesian_in_joints(arbiter: Arbiter, kin: JointKinematics) -> Arbiter:
    """A Cartesian arbiter inside a joint blend: its operator command is FK(A_tel), the end effector
    where the operator's joint command puts the arm, its assistive commands ``kin.targets``, and its
    Cartesian command x goes to the robot as IK(x) seeded at A_tel, so A_tel itself where x =
    FK(A_tel) (no assistance). update(state, belief, q_tel (nq,), assist_rows (ignored: the joint
    rows of the blend rules), position (3,)) -> (state, q_cmd (nq,), alpha ())."""

    def update(state, belief, q_tel, assist_rows, position=None):
        state, x_cmd, alpha = arbiter.update(state, belief, kin.fk(q_tel), kin.targets, position=position)
        return state, kin.ik(q_tel, x_cmd), alpha

    return Arbiter(arbiter.init, update)


def joint_arbiter(arbiter: Arbiter, kin: JointKinematics) -> Arbiter:
    """The arbiter as it acts within a joint blend: ``arbiter.in_joints(kin)`` where it has one,
    else the arbiter itself (a blend of the joint commands)."""
    return arbiter if arbiter.in_joints is None else arbiter.in_joints(kin)


def blend(operator_cmd: ArrayLike, assist_cmd: ArrayLike, alpha: ArrayLike) -> jax.Array:
    """(1 - alpha) * operator_cmd + alpha * assist_cmd (paper 000 eq 29). Shapes broadcast."""
    return (1.0 - alpha) * operator_cmd + alpha * assist_cmd


def select_assist(probs: ArrayLike, assist_cmds: ArrayLike, smooth: bool = False) -> jax.Array:
    """The assistive command for the predicted goal.

    probs: (G,), assist_cmds: (G, C). Hard: the command of argmax probs (paper 000 line 11,
    paper 001 section III-C). Smooth: the belief-weighted mean, differentiable in probs.
    """
    if smooth:
        return probs @ assist_cmds
    return assist_cmds[jnp.argmax(probs)]


def intent(probs: ArrayLike) -> jax.Array:
    """I of paper 001 eq 10: the probability of the most likely goal. probs: (G,) -> ()."""
    return jnp.max(probs)


def switch(x: ArrayLike, threshold: ArrayLike, smooth: bool = False, sharpness: ArrayLike = 50.0) -> jax.Array:
    """1 where x >= threshold (0 below); with smooth=True, sigmoid((x - threshold) * sharpness)."""
    x = jnp.asarray(x)
    if smooth:
        return jax.nn.sigmoid((x - threshold) * sharpness)
    return (x >= threshold).astype(jnp.result_type(x, float))


class Gate(NamedTuple):
    """The travel gate and the smoothing of an arbiter, the keywords every constructor here takes
    (``**gate``): gate_distance >= 0 [m] travelled by the end effector before any assistance (None:
    no gate); smooth: the smooth variants of the hard switches and of the goal choice (module
    docstring); sharpness > 0, their temperature."""

    gate_distance: ArrayLike | None = None
    smooth: bool = False
    sharpness: ArrayLike = 50.0


GATE_DISTANCE = 0.6
"""Paper 001's travel gate [m] (Sec. IV: alpha stays off until the end effector has travelled 0.6 m), the
default of its arbiters (``intent_*``)."""


def _gate(gate: dict, gate_distance: float | None = None) -> Gate:
    """The Gate of a constructor's keywords (gate_distance defaulting to the constructor's own)."""
    unknown = sorted(set(gate) - set(Gate._fields))
    if unknown:
        raise ValueError(f"{unknown[0]}: expected a keyword of the arbiter or of its gate {Gate._fields}")
    g = Gate(gate_distance)._replace(**gate)
    if g.gate_distance is not None:
        _validate.number("gate_distance", g.gate_distance, 0.0)
    _validate.number("sharpness", g.sharpness, 0.0, open_low=True)
    return g


def _check_shapes(belief, operator_cmd, assist_cmds) -> None:
    """Static shape checks of an update (run at trace time, so free inside a compiled loop)."""
    probs, op, assist = (
        _validate.shape_of(belief.probs),
        _validate.shape_of(operator_cmd),
        _validate.shape_of(assist_cmds),
    )
    if len(assist) != 2 or assist[0] < 1:
        raise ValueError(f"assist_cmds: expected shape (G, C) with G >= 1, got {assist}")
    if probs[-1:] != assist[:1]:
        raise ValueError(f"assist_cmds: expected one command per goal of belief.probs {probs}, got shape {assist}")
    if op[-1:] != assist[1:]:
        raise ValueError(f"operator_cmd: expected shape ({assist[1]},) like each assistive command, got {op}")


def _make(alpha_fn: Callable, g: Gate) -> Arbiter:
    """Wrap an alpha rule of the belief into an arbiter with the travel gate."""

    def init(operator_cmd):
        operator_cmd = jnp.asarray(operator_cmd)
        zero = jnp.zeros((), operator_cmd.dtype)
        return ArbiterState(travelled=zero, last_position=operator_cmd, started=jnp.array(False))

    def update(state, belief, operator_cmd, assist_cmds, position=None):
        _check_shapes(belief, operator_cmd, assist_cmds)
        here = state.last_position if position is None else position
        step = jnp.where(state.started, safe_norm(here - state.last_position), 0.0)
        travelled = state.travelled + step
        alpha = alpha_fn(belief)
        if g.gate_distance is not None:
            alpha = alpha * switch(travelled, g.gate_distance, g.smooth, g.sharpness)
        assist = select_assist(belief.probs, assist_cmds, smooth=g.smooth)
        command = blend(operator_cmd, assist, alpha)
        new_last = command if position is None else position
        return ArbiterState(travelled, new_last, jnp.array(True)), command, alpha

    return Arbiter(init, update)


def fixed(alpha: ArrayLike, **gate: Any) -> Arbiter:
    """Constant assistance level alpha in [0, 1] (alpha = 0: no assist; paper 000 Fig. 7 sweeps
    0..0.5). gate: the keywords of ``Gate`` (no travel gate unless gate_distance is given)."""
    _validate.number("alpha", alpha, 0.0, 1.0)
    return _make(lambda belief: jnp.asarray(alpha, belief.probs.dtype), _gate(gate))


def confidence_switch(alpha: ArrayLike, threshold: ArrayLike, **gate: Any) -> Arbiter:
    """Paper 000 eq 21: direct mode while conf < T, assist with level alpha once conf >= T.

    conf is the normalised confidence 1 - H(probs) / log G in [0, 1] of ``Belief.confidence``;
    alpha and threshold in [0, 1]. gate: the keywords of ``Gate`` (as ``fixed``).
    """
    _validate.number("alpha", alpha, 0.0, 1.0)
    _validate.number("threshold", threshold, 0.0, 1.0)
    g = _gate(gate)

    def alpha_fn(belief):
        return alpha * switch(belief.confidence, threshold, g.smooth, g.sharpness)

    return _make(alpha_fn, g)


def intent_sigmoid(a: ArrayLike, o: ArrayLike, alpha_min: ArrayLike = 0.0, **gate: Any) -> Arbiter:
    """Paper 001 eq 13 in our convention: alpha = min(1 - alpha'(I), 1 - alpha_min),
    alpha'(I) = 1 / (1 + exp(-a (1 - I) + o)), I = max_g P(g).

    (a, o, alpha_min) are the paper's parameters as printed; gate: the keywords of ``Gate``,
    gate_distance by default the paper's 0.6 m (``GATE_DISTANCE``). The sigmoid itself is smooth;
    ``smooth`` softens the travel gate and the goal choice. a, o: finite; alpha_min in [0, 1].
    """
    _validate.number("a", a)
    _validate.number("o", o)
    _validate.number("alpha_min", alpha_min, 0.0, 1.0)

    def alpha_fn(belief):
        alpha_paper = jax.nn.sigmoid(a * (1.0 - intent(belief.probs)) - o)
        return jnp.minimum(1.0 - alpha_paper, 1.0 - alpha_min)

    return _make(alpha_fn, _gate(gate, GATE_DISTANCE))


def intent_step(i_threshold: ArrayLike, c: ArrayLike, alpha_min: ArrayLike = 0.0, **gate: Any) -> Arbiter:
    """Paper 001 eq 14 in our convention: alpha = 0 while I < I_threshold, else
    min(1 - c, 1 - alpha_min). i_threshold, c, alpha_min in [0, 1]; gate as ``intent_sigmoid``."""
    _validate.number("i_threshold", i_threshold, 0.0, 1.0)
    _validate.number("c", c, 0.0, 1.0)
    _validate.number("alpha_min", alpha_min, 0.0, 1.0)
    g = _gate(gate, GATE_DISTANCE)

    def alpha_fn(belief):
        on = switch(intent(belief.probs), i_threshold, g.smooth, g.sharpness)
        return on * jnp.minimum(1.0 - c, 1.0 - alpha_min)

    return _make(alpha_fn, g)


INTENT_METHODS = defaults.INTENT_METHODS


def intent_arbitration(
    method: ArrayLike,
    a: ArrayLike,
    o: ArrayLike,
    i_threshold: ArrayLike,
    c: ArrayLike,
    alpha_min: ArrayLike = 0.0,
    **gate: Any,
) -> Arbiter:
    """Paper 001's three arbiters in one, chosen by ``method``, an index into ``INTENT_METHODS``
    that may be traced: 0 no assist (alpha = 0), 1 the sigmoid (eq 13, ``intent_sigmoid``),
    2 the step (eq 14, ``intent_step``); gate as ``intent_sigmoid``. One compiled loop serves all
    three methods, so they can be groups of one experiment or points of one sweep."""
    _validate.index("method", method, len(INTENT_METHODS), "method index")
    g = _gate(gate, GATE_DISTANCE)._asdict()
    sig = intent_sigmoid(a, o, alpha_min, **g)
    step = intent_step(i_threshold, c, alpha_min, **g)
    off = fixed(0.0, **g)

    def update(state, belief, operator_cmd, assist_cmds, position=None):
        _check_shapes(belief, operator_cmd, assist_cmds)
        outs = [arb.update(state, belief, operator_cmd, assist_cmds, position=position) for arb in (off, sig, step)]
        m = jnp.asarray(method)
        return jax.tree.map(lambda x0, x1, x2: jnp.where(m == 2, x2, jnp.where(m == 1, x1, x0)), *outs)

    return Arbiter(sig.init, update)


def choose(method: ArrayLike, arbiters: Sequence[Arbiter]) -> Arbiter:
    """One arbiter of a tuple, chosen by ``method``, an index into ``arbiters`` that may be traced.
    Every arbiter runs on every update (their states side by side, a tuple) and the chosen one's
    (command, alpha) is returned, so arbiters of different kinds (different states) are groups of
    one compiled loop and points of one sweep; the gradient flows to the chosen one's parameters.
    arbiters: a non-empty tuple of ``Arbiter``; method: an int, or a traced number. Within a joint
    blend each acts as ``joint_arbiter`` makes it (the result has ``in_joints`` where one of them
    does)."""
    arbiters = tuple(arbiters)
    if not arbiters or not all(isinstance(a, Arbiter) for a in arbiters):
        raise ValueError(f"arbiters: expected a non-empty tuple of Arbiter, got {arbiters!r}")
    _validate.index("method", method, len(arbiters), "method index")

    def init(operator_cmd):
        return tuple(a.init(operator_cmd) for a in arbiters)

    def update(state, belief, operator_cmd, assist_cmds, position=None):
        outs = [a.update(s, belief, operator_cmd, assist_cmds, position=position) for a, s in zip(arbiters, state)]
        m = jnp.asarray(method)
        command, alpha = outs[-1][1], outs[-1][2]
        for i in range(len(arbiters) - 2, -1, -1):
            command = jnp.where(m == i, outs[i][1], command)
            alpha = jnp.where(m == i, outs[i][2], alpha)
        return tuple(o[0] for o in outs), command, alpha

    if all(a.in_joints is None for a in arbiters):
        return Arbiter(init, update)
    return Arbiter(init, update, lambda kin: choose(method, tuple(joint_arbiter(a, kin) for a in arbiters)))
