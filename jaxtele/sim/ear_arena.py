"""The expert action recommender in closed loop (paper 004): an operator who accepts the top
recommendation vs one who chooses every action in the standard menu, task completion time.

The episode is a ``jaxtele.sim.closed_loop.ClosedLoop`` (``episode_loop``, the ``Loop.build`` of
``make_loop`` and of the ear recipe) run by the one trial driver (``jaxtele.sim.trial``): one
driver step is one action of the demonstration, a chain of named stages

    intend -> choose -> act -> check -> fall back -> time

on a tool plant of ``jaxtele.sim.plants.PLANTS``: ``"tool.kinematic"`` (``tool_kinematic_plant``) (physics "kinematic": the
tool tip pose (4, 4, robot base frame) follows its command exactly; no arm dynamics, no contacts;
cheap enough for CI and the full-size run) or ``"tool.mjx"`` (physics "mjx": the arm of
``jaxtele.sim.ear_mjx.ArmPlant`` in the MJX arena, ``ear_mjx.tool_mjx_plant``). Both observe
(tips (1, 3), rotations (1, 3, 3)) in the EAR base frame and step toward a tool pose with
``step_pose(state, tips (1, 3), quats (unused, may be None), rots (1, 3, 3))``.

The actions act as paper 004 states (``jaxtele.methods.ear_tasks``; ``tool_motion``, one stage for either
plant):

- teleop(s, flags): the operator's controller pose relative to the action's start drives the tool
  through ``ear_tasks.teleop_target``: Sensitive scales the controller motion (and the hand's
  tremor) by 1/4, each active flag holds that degree of freedom at its start value (a virtual
  fixture: the tremor in it is removed too).
- snap(plane): ``ear_tasks.snap_target`` (tool axis onto the closer of +-normal, tip 3 cm from the
  plane over its projection), executed by the arm at ``snap_speed`` / ``snap_rot_speed``: on the
  kinematic plant in one move of the exact duration (``snap_motion``), on the arm as a commanded
  straight line and shortest rotation at those speeds, held once reached.

The operator (``ArenaParams``; every value OUR VALUE, paper 004 has no user study): at each step
of ``dt`` the hand moves the controller to cancel the error of the commanded tool pose to the
action's goal (at most ``hand_speed``, ``hand_rot_speed``; the hand knows the 1/4 scale and moves
4x as far), plus white tremor of ``tremor`` / ``tremor_rot`` per axis. An action's motion ends when
the MEASURED tool is within ``pos_tol`` / ``rot_tol`` of the goal in the degrees of freedom its
mode frees (roll, pitch, yaw relative to ``ear_tasks.HOME_ROT``, as the fixtures hold them), or
after ``action_timeout``; its duration is the number of operator steps times ``dt`` (the kinematic
snap's is exact).

Goals come from a recorded demonstration: the goal of action t is the expert's motion of that
action (tool[t] -> tool[t + 1], position offset and base-frame rotation) applied to the operator's
own pose at the action's start, or, for a snap, the snap to the demonstrated plane; the last action
of each demonstration has no recorded end and is left out. Recommendations are the top 1 of the
loop's recommenders (``loop.model``: fields ``sap`` and ``rnn``, every seed stacked, seed 0 used)
on the recorded contexts (the scene is not re-perceived from the operator's path, which ends
within the tolerances of the expert's), or hand-made ones (``ear_task(recommended=...)``).

One action, per operator (the traced parameter ``closed_loop.operator``, an index of ``GROUPS``):

- ``menu`` (no recommendations): ``menu_time``, then the intended (demonstrated) action; a teleop
  action in the mode of the action before it costs ``accept_time`` only (the mode stays set);
- ``accept_sap`` / ``accept_rnn`` (a recommender): ``accept_time``, then the top-1
  recommendation. If it is not the intended action, it is executed all the same (a teleop mode
  toward the goal, or a snap), and if the tool is then not within the tolerances of the goal in
  every degree of freedom, the operator falls back on the menu (``menu_time``) and the intended
  action from where the tool is.

A trial is one test demonstration (drawn uniformly from the trial's scene key) and the operator's
tremor (its operator key); every operator and parameter point of a batch with the same keys runs
the same trials. Traced parameters (``TRACED``): the operator and every ``ArenaParams`` field but
``dt`` and ``action_timeout`` (they fix the step counts). Metrics per trial: success (every
action's last motion reached its goal before ``action_timeout``), completion_time =
selection_time + motion_time (s), top1_right (share of the actions whose top 1 was the intended
one; 0 for the menu), fallbacks, path_length (m, the tool tip's travel). The soft metrics are the
hard ones: the times add up smoothly in the traced selection times and snap speeds, the step
counts are integers; the soft loop runs every motion masked to its timeout (``lax.scan``, for
reverse mode) and cuts the gradient through the tool's path (the hand's speeds, tremor and
tolerances then have gradient 0).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike, DTypeLike

from jaxtele.core import _validate
from jaxtele.core.static import FrozenMap
from jaxtele.core.tphsmm import Frames
from jaxtele.methods import ear_tasks, planes, sap
from jaxtele.sim import ear_mjx, trial  # ear_mjx's import also registers PLANTS["tool.mjx"]
from jaxtele.sim.closed_loop import ClosedLoop
from jaxtele.sim.orientation import rotvec_quat
from jaxtele.sim.plants import PLANTS, ControlParams, Plant
from jaxtele.sim.tasks import Task, TaskSample

__all__ = [
    "ArenaParams",
    "params_from_config",
    "free_error",
    "within",
    "clip_norm",
    "teleop_motion",
    "snap_motion",
    "Episode",
    "episodes",
    "action_goal",
    "tool_kinematic_plant",
    "tool_pose",
    "tool_sample",
    "tool_motion",
    "ear_task",
    "episode_loop",
    "loop_control",
    "make_loop",
    "completion_times",
    "run_actions",
    "GROUPS",
    "RECOMMENDERS",
    "OPERATOR",
    "TRACED",
    "METRICS",
]

GROUPS = ("menu", "accept_sap", "accept_rnn")
RECOMMENDERS = ("sap", "rnn")
"""The recommenders of ``GROUPS[1:]``: fields of the loop's model, with their plane features."""


class ArenaParams(NamedTuple):
    """The operator and the arena (module docstring; every value OUR VALUE, paper 004 has no user
    study): dt [s] the operator's step; accept_time [s] one controller button (Fig. 1b); menu_time
    [s] an action and its parameters chosen in the standard menu (Fig. 1a); hand_speed [m/s],
    hand_rot_speed [rad/s] the controller's; tremor [m], tremor_rot [rad] per axis and step;
    pos_tol [m], rot_tol [rad] an action's goal reached; action_timeout [s] the operator gives up
    on a mode; snap_speed [m/s], snap_rot_speed [rad/s] the arm's snap motion."""

    dt: float = 0.05
    accept_time: float = 0.5
    menu_time: float = 4.0
    hand_speed: float = 0.25
    hand_rot_speed: float = 1.0
    tremor: float = 0.004
    tremor_rot: float = 0.02
    pos_tol: float = 0.005
    rot_tol: float = 0.05
    action_timeout: float = 10.0
    snap_speed: float = 0.1
    snap_rot_speed: float = 0.5


OPERATOR = "closed_loop.operator"
TRACED = (OPERATOR,) + tuple(f"closed_loop.{f}" for f in ArenaParams._fields if f not in ("dt", "action_timeout"))
METRICS = ("success", "completion_time", "selection_time", "motion_time", "top1_right", "fallbacks", "path_length")


def params_from_config(cfg: Any) -> ArenaParams:
    """The ``[closed_loop]`` table of an ear config as ``ArenaParams``."""
    return ArenaParams(*(float(getattr(cfg.closed_loop, f)) for f in ArenaParams._fields))


def _angles(R):
    return ear_tasks.rpy_from_rot(R @ jnp.asarray(ear_tasks.HOME_ROT, R.dtype).T)


def free_error(T: jax.Array, goal: jax.Array, flags: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """(position error (3,), angle error (3,)) of pose T (4, 4) to goal (4, 4) with the components
    held by flags (6,) (1 = held: x, y, z, roll, pitch, yaw) zeroed; angles relative to HOME_ROT,
    wrapped to (-pi, pi]."""
    free = 1 - jnp.asarray(flags)
    e_p = (goal[:3, 3] - T[:3, 3]) * free[:3]
    d = _angles(goal[:3, :3]) - _angles(T[:3, :3])
    e_a = jnp.arctan2(jnp.sin(d), jnp.cos(d)) * free[3:]
    return e_p, e_a


def within(T: jax.Array, goal: jax.Array, flags: ArrayLike, p: ArenaParams) -> jax.Array:
    """Whether pose T (4, 4) is within ``p.pos_tol`` / ``p.rot_tol`` of goal in the degrees of
    freedom that flags (6,) leave free (``free_error``)."""
    e_p, e_a = free_error(T, goal, flags)
    return (jnp.linalg.norm(e_p) < p.pos_tol) & (jnp.linalg.norm(e_a) < p.rot_tol)


def clip_norm(v: jax.Array, limit: ArrayLike) -> jax.Array:
    """v (n,) shortened to norm at most ``limit``."""
    n = jnp.linalg.norm(v)
    return v * jnp.minimum(1.0, limit / jnp.maximum(n, 1e-12))


def _n_steps(p: ArenaParams) -> int:
    for name in (
        "dt",
        "action_timeout",
        "hand_speed",
        "hand_rot_speed",
        "pos_tol",
        "rot_tol",
        "snap_speed",
        "snap_rot_speed",
    ):
        if _validate.is_concrete(getattr(p, name)):
            _validate.positive_float(name, getattr(p, name))
    return int(np.ceil(p.action_timeout / p.dt))


def snap_motion(
    start: jax.Array, normal: ArrayLike, centroid: ArrayLike, p: ArenaParams = ArenaParams()
) -> tuple[jax.Array, jax.Array]:
    """One snap: (tool pose (4, 4) after ``ear_tasks.snap_target``, its duration (s): the longer of
    the tip's travel / snap_speed and the rotation angle / snap_rot_speed)."""
    target = ear_tasks.snap_target(start, normal, centroid)
    travel = jnp.linalg.norm(target[:3, 3] - start[:3, 3])
    angle = jnp.linalg.norm(ear_tasks.log_rot(target[:3, :3] @ start[:3, :3].T))
    return target, jnp.maximum(travel / p.snap_speed, angle / p.snap_rot_speed)


# ---------------------------------------------------------------------------------------------
# One action on a tool plant


def tool_pose(observed: tuple[jax.Array, jax.Array]) -> jax.Array:
    """The tool pose (4, 4) of a tool plant's observation (tips (1, 3), rotations (1, 3, 3))."""
    tips, rots = observed
    return planes.pose(rots[0], tips[0])


def tool_kinematic_plant(task: Task, sample: TaskSample, control: ControlParams, dtype: DTypeLike) -> Plant:
    """The kinematic tool pose (module docstring): one arm whose tool pose
    IS its commanded pose (no arm dynamics, no contacts). State (tip (1, 3), rotation (1, 3, 3)) in
    the task's frame, starting at ``sample.ee_start`` / ``sample.ee_rot``; ``step_pose`` takes the
    commanded rotations ``rots`` (``quats`` unused, may be None); ``step`` keeps the rotation."""
    state = (sample.ee_start.astype(dtype), sample.ee_rot.astype(dtype))
    return Plant(
        state,
        lambda s: s,
        lambda s, targets: (targets.astype(dtype), s[1]),
        step_pose=lambda s, targets, quats, rots: (targets.astype(dtype), rots.astype(dtype)),
    )


PLANTS["tool.kinematic"] = tool_kinematic_plant


def tool_sample(start: ArrayLike, extras: dict | None = None, goal_index: ArrayLike = 0) -> TaskSample:
    """The ``TaskSample`` a tool plant starts from: one arm at the tool pose start (4, 4) (its
    goal the start too: an episode's goals are its actions', in ``extras``); no mocap bodies."""
    start = jnp.asarray(start)
    dtype = start.dtype
    tip, rot = start[:3, 3][None], start[:3, :3][None]
    return TaskSample(
        goals=tip,
        goal_frames=Frames(jnp.eye(3, dtype=dtype)[None, None], tip[:, None]),
        goal_index=jnp.asarray(goal_index, jnp.int32),
        arm=jnp.int32(0),
        ee_start=tip,
        hold_pos=tip,
        ee_quat=rotvec_quat(ear_tasks.log_rot(rot[0]))[None],
        ee_rot=rot,
        gripper=jnp.zeros(1, dtype),
        mocap_pos=jnp.zeros((0, 3), dtype),
        mocap_quat=jnp.zeros((0, 4), dtype),
        extras=extras or {},
    )


def _tree_where(c, a, b):
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


def _command_pose(plant, state, T):
    return plant.step_pose(state, T[:3, 3][None], None, T[:3, :3][None])


def tool_motion(
    key: jax.Array,
    plant: Plant,
    state: Any,
    goal: jax.Array,
    index: jax.Array,
    normal: jax.Array,
    centroid: jax.Array,
    active: jax.Array,
    p: ArenaParams,
    n_steps: int,
    *,
    exact_snap: bool,
    early_exit: bool,
) -> tuple[Any, dict]:
    """Action ``index`` (flat, ``jaxtele.methods.sap``) on a tool plant (``jaxtele.sim.trial.Plant``: observe,
    step_pose) from its state toward goal (4, 4); a snap goes to plane slot index - N_TELEOP of
    normal, centroid (P, 3). Every operator step of ``p.dt`` (at most n_steps): the hand's
    controller update (module docstring), the command (teleop target or the snap's line), the
    plant's step toward it, the check of the measured pose. exact_snap (static): a snap is one move
    of the exact duration (``snap_motion``; the kinematic plant) instead of commanded steps;
    early_exit (static): the steps stop once the action ended (``lax.while_loop``; not
    reverse-differentiable) instead of running masked to n_steps (``lax.scan``). An inactive
    action (active False) takes no step (its results are not used).

    Returns (state, {"duration" () s, "reached" () bool, "held_error" (6,): the largest deviation of
    the measured pose from its start in x, y, z, roll, pitch, yaw (``free_error``), "controller"
    (6,): the controller's final offset (position, rotation vector, tremor included), "travel" ()
    m: the tool tip's path})."""
    T0 = tool_pose(plant.observe(state))
    dtype = T0.dtype
    is_snap = index >= sap.N_TELEOP
    params = jnp.asarray(sap.TELEOP_PARAMS)[jnp.minimum(index, sap.N_TELEOP - 1)]
    scale = jnp.where(params[0] == 1, 0.25, 1.0).astype(dtype)
    flags = jnp.where(is_snap, 0, params[1:])
    j = jnp.clip(index - sap.N_TELEOP, 0, normal.shape[0] - 1)
    snap_goal, t_snap = snap_motion(T0, normal[j], centroid[j], p)
    target = jnp.where(is_snap, snap_goal, goal)
    w_snap = ear_tasks.log_rot(snap_goal[:3, :3] @ T0[:3, :3].T)
    noise = jax.random.normal(key, (n_steps, 6), dtype) * jnp.concatenate(
        [jnp.full(3, p.tremor, dtype), jnp.full(3, p.tremor_rot, dtype)]
    )
    no_flags = jnp.zeros(6, jnp.int32)

    def hand(c):
        """The controller moved to cancel the commanded pose's error to the goal."""
        cmd, ctl_p, ctl_w = c[1], c[2], c[3]
        e_p = goal[:3, 3] - cmd[:3, 3]
        e_r = ear_tasks.log_rot(goal[:3, :3] @ cmd[:3, :3].T)
        return (
            ctl_p + clip_norm(e_p / scale, p.hand_speed * p.dt),
            ctl_w + clip_norm(e_r / scale, p.hand_rot_speed * p.dt),
        )

    def command(k, ctl_p, ctl_w):
        """The tool command: the teleop target of the controller (tremor added), or the snap's line."""
        n_k = noise[k]
        cmd_tel = ear_tasks.teleop_target(T0, ctl_p + n_k[:3], ear_tasks.exp_rot(ctl_w + n_k[3:]), params)
        if exact_snap:
            return cmd_tel.astype(dtype)
        s = jnp.minimum(1.0, (k + 1) * p.dt / jnp.maximum(t_snap, 1e-9)).astype(dtype)
        cmd_snap = planes.pose(
            ear_tasks.exp_rot(s * w_snap) @ T0[:3, :3], T0[:3, 3] + s * (snap_goal[:3, 3] - T0[:3, 3])
        )
        return jnp.where(is_snap, cmd_snap, cmd_tel).astype(dtype)

    def body(c):
        k, cmd, ctl_p, ctl_w, S, _, dev, travel = c
        ctl_p, ctl_w = hand(c)
        cmd = command(k, ctl_p, ctl_w)
        S = _command_pose(plant, S, cmd)
        T = tool_pose(plant.observe(S))
        e_p0, e_a0 = free_error(T, T0, no_flags)
        dev = jnp.maximum(dev, jnp.abs(jnp.concatenate([e_p0, e_a0])))
        travel = travel + jnp.linalg.norm(T[:3, 3] - tool_pose(plant.observe(c[4]))[:3, 3])
        return k + 1, cmd, ctl_p, ctl_w, S, within(T, target, flags, p), dev, travel

    zero = jnp.zeros(3, dtype)
    done0 = ~active | within(T0, target, flags, p) | (is_snap & exact_snap)
    c0 = (jnp.int32(0), T0, zero, zero, state, done0, jnp.zeros(6, dtype), jnp.zeros((), dtype))
    if early_exit:
        c = jax.lax.while_loop(lambda c: (c[0] < n_steps) & ~c[5], body, c0)
    else:
        c = jax.lax.scan(lambda c, _: (_tree_where(c[5], c, body(c)), None), c0, None, length=n_steps)[0]
    k, _, ctl_p, ctl_w, S, done, dev, travel = c
    last = noise[jnp.maximum(k - 1, 0)] * (k > 0)
    controller = jnp.concatenate([ctl_p + last[:3], ear_tasks.log_rot(ear_tasks.exp_rot(ctl_w + last[3:]))])
    duration = k.astype(dtype) * p.dt
    if exact_snap:
        e_p0, e_a0 = free_error(snap_goal, T0, no_flags)
        jump = is_snap & active
        S = _tree_where(jump, _command_pose(plant, state, snap_goal), S)
        duration = jnp.where(jump, t_snap.astype(dtype), duration)
        done = jnp.where(jump, True, done)
        dev = jnp.where(jump, jnp.abs(jnp.concatenate([e_p0, e_a0])), dev)
        travel = jnp.where(jump, jnp.linalg.norm(snap_goal[:3, 3] - T0[:3, 3]), travel)
    return S, {"duration": duration, "reached": done, "held_error": dev, "controller": controller, "travel": travel}


def teleop_motion(
    key: ArrayLike, start: ArrayLike, goal: ArrayLike, params: ArrayLike, p: ArenaParams = ArenaParams()
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One teleop action on the kinematic tool plant: (final tool pose (4, 4), its duration (s),
    whether the goal was reached in the mode's free degrees of freedom before ``action_timeout``).
    start, goal: (4, 4); params (7,) [s, x, y, z, roll, pitch, yaw] of 0 / 1."""
    n_steps = _n_steps(p)
    if _validate.is_concrete(start, goal, params):
        _validate.array("start", start, (4, 4))
        _validate.array("goal", goal, (4, 4))
        q = _validate.array("params", params, (7,))
        if not np.all((q == 0) | (q == 1)):
            raise ValueError(f"params: expected 7 values in {{0, 1}}, got {q}")
    start = jnp.asarray(start)
    index = sap.teleop_index(np.asarray(params, int)) if _validate.is_concrete(params) else None
    if index is None:
        raise ValueError("params: expected concrete 0 / 1 values (the mode selects the action)")
    return _teleop_jit(key, start, jnp.asarray(goal, start.dtype), jnp.int32(index), p, n_steps)


@functools.partial(jax.jit, static_argnames=("p", "n_steps"))
def _teleop_jit(key, start, goal, index, p, n_steps):
    plant = PLANTS["tool.kinematic"](None, tool_sample(start), None, start.dtype)
    normal = jnp.zeros((1, 3), start.dtype).at[0, 2].set(1.0)
    S, rec = tool_motion(
        key,
        plant,
        plant.state,
        goal,
        index,
        normal,
        jnp.zeros((1, 3), start.dtype),
        jnp.bool_(True),
        p,
        n_steps,
        exact_snap=True,
        early_exit=False,
    )
    return tool_pose(plant.observe(S)), rec["duration"], rec["reached"]


# ---------------------------------------------------------------------------------------------
# Episodes from demonstrations


class Episode(NamedTuple):
    """Demonstrations padded to T actions (E episodes): the intended flat action label (E, T), the
    expert's motion of each action (E, T, 4, 4) (tool[t]^-1-free: position offset in [:3, 3],
    base-frame rotation in [:3, :3]), each plane slot's normal and centroid (E, T, P, 3), the
    valid actions (E, T) and the tool pose at the start (E, 4, 4); the recorded contexts the
    recommenders see (None for hand-made episodes): x (E, T, d + 4) with the task one-hot (the
    Known-task models'), plane_sap (E, T, P, n_sap), plane_rnn (E, T, P, n_rnn), plane_valid
    (E, T, P)."""

    label: jnp.ndarray
    motion: jnp.ndarray
    normal: jnp.ndarray
    centroid: jnp.ndarray
    valid: jnp.ndarray
    start: jnp.ndarray
    x: jnp.ndarray | None = None
    plane_sap: jnp.ndarray | None = None
    plane_rnn: jnp.ndarray | None = None
    plane_valid: jnp.ndarray | None = None


def episodes(demos: Sequence[ear_tasks.Demo]) -> Episode:
    """The closed-loop episodes of demonstrations (``ear_tasks.Demo`` with tool poses); plane
    normals and centroids read from the R+NN features (base frame = world, Table II)."""
    if not demos:
        raise ValueError("demos: expected at least one demonstration")
    for i, d in enumerate(demos):
        if not np.all(np.isfinite(d.tool)):
            raise ValueError(f"demos: demonstration {i} has no tool poses (a cache written without them)")
    T = max(len(d.labels) - 1 for d in demos)
    if T < 1:
        raise ValueError("demos: expected demonstrations of at least 2 actions")
    P = demos[0].plane_rnn.shape[1]
    E = len(demos)
    label = np.zeros((E, T), np.int32)
    motion = np.tile(np.eye(4, dtype=np.float32), (E, T, 1, 1))
    normal = np.zeros((E, T, P, 3), np.float32)
    normal[..., 2] = 1.0
    centroid = np.zeros((E, T, P, 3), np.float32)
    valid = np.zeros((E, T), bool)
    x0, ps0, pr0, pv0, _ = ear_tasks.stack(demos[:1], task_onehot=True)
    ctx = [np.zeros((E, T) + a.shape[1:], a.dtype) for a in (x0, ps0, pr0, pv0)]
    for e, d in enumerate(demos):
        n = len(d.labels) - 1
        label[e, :n] = d.labels[:n]
        valid[e, :n] = True
        tool = np.asarray(d.tool, np.float64)
        motion[e, :n, :3, 3] = tool[1 : n + 1, :3, 3] - tool[:n, :3, 3]
        motion[e, :n, :3, :3] = np.einsum("tij,tkj->tik", tool[1 : n + 1, :3, :3], tool[:n, :3, :3])
        nb = d.plane_rnn[:n, :, 3:6]
        ok = np.linalg.norm(nb, axis=-1) > 0.5
        normal[e, :n] = np.where(ok[..., None], nb, normal[e, :n])
        centroid[e, :n] = d.plane_rnn[:n, :, 6:9]
        for c, a in zip(ctx, ear_tasks.stack([d], task_onehot=True)[:4]):
            c[e, :n] = a[:n]
    start = np.stack([d.tool[0] for d in demos]).astype(np.float32)
    return Episode(*(jnp.asarray(a) for a in (label, motion, normal, centroid, valid, start, *ctx)))


def action_goal(T: jax.Array, index: ArrayLike, motion: jax.Array, normal: jax.Array, centroid: jax.Array) -> jax.Array:
    """The goal (4, 4) of action ``index`` (flat) from tool pose T (4, 4): the demonstrated motion
    (4, 4; position offset, base-frame rotation) applied to T, or the snap to plane slot index -
    N_TELEOP of normal, centroid (P, 3)."""
    j = jnp.clip(index - sap.N_TELEOP, 0, normal.shape[0] - 1)
    teleop_goal = planes.pose(motion[:3, :3] @ T[:3, :3], T[:3, 3] + motion[:3, 3])
    return jnp.where(index >= sap.N_TELEOP, ear_tasks.snap_target(T, normal[j], centroid[j]), teleop_goal)


# ---------------------------------------------------------------------------------------------
# The episode as a closed loop


def _episode_sample(ep: Episode, recommended, e) -> TaskSample:
    extras = {k: v[e] for k, v in ep._asdict().items() if v is not None and k != "start"}
    if recommended is not None:
        extras["recommended"] = recommended[:, e]
    return tool_sample(ep.start[e], extras, goal_index=e)


def _sample(ep: Episode, recommended, key) -> TaskSample:
    return _episode_sample(ep, recommended, jax.random.randint(key, (), 0, ep.label.shape[0]))


def _as_jnp(ep: Episode) -> Episode:
    return Episode(*(None if a is None else jnp.asarray(a) for a in ep))


def ear_task(
    ep: Episode,
    p: ArenaParams = ArenaParams(),
    *,
    recommended: ArrayLike | None = None,
    arm: ear_mjx.ArmPlant | None = None,
) -> Task:
    """The closed loop's task: its sample(key) draws one of the E episodes uniformly (its index is
    the sample's ``goal_index``: the demonstration the operator carries out) and starts the tool at
    its start pose; the sample's extras hold that episode's rows (``Episode``'s fields but start)
    and, with recommended (K, E, T) int (hand-made top-1 recommendations of K recommenders,
    ``GROUPS[1:K + 1]``), its recommendations (K, T). p: the arena's settings (the static ones and
    the traced ones' defaults); arm: an ``jaxtele.sim.ear_mjx.ArmPlant`` for physics "mjx"."""
    if not isinstance(ep, Episode):
        raise ValueError(f"ep: expected an ear_arena.Episode, got {type(ep).__name__}")
    _n_steps(p)
    if recommended is not None:
        recommended = np.asarray(recommended, np.int32)
        if (
            recommended.ndim != 3
            or recommended.shape[1:] != tuple(ep.label.shape)
            or not 1 <= recommended.shape[0] <= len(RECOMMENDERS)
        ):
            raise ValueError(
                f"recommended: expected (K, E, T) = (1..{len(RECOMMENDERS)}, "
                f"{tuple(ep.label.shape)}) flat actions, got {recommended.shape}"
            )
        n_actions = sap.N_TELEOP + ep.normal.shape[-2]
        if np.any((recommended < 0) | (recommended >= n_actions)):
            raise ValueError(f"recommended: expected flat actions in 0..{n_actions - 1}")
    ep = Episode(*(None if a is None else np.asarray(a) for a in ep))
    return ear_mjx.tool_task(
        "ear",
        "" if arm is None else arm.scene,
        1,
        0 if arm is None else arm.start_ik_iters,
        {"episodes": ep, "arena": p, "recommended": recommended, "arm": arm},
        functools.partial(_sample, _as_jnp(ep), None if recommended is None else jnp.asarray(recommended)),
    )


def _recommendations(loop, sample):
    """(K, T) int: each recommender's top 1 on the sample's recorded contexts (seed 0 of
    ``loop.model``'s fields ``RECOMMENDERS``), or the sample's hand-made ones."""
    x = sample.extras
    if loop.model is None:
        if "recommended" not in x:
            return None
        return x["recommended"]
    out = []
    for kind in RECOMMENDERS:
        model = jax.tree.map(lambda a: a[0], getattr(loop.model, kind))
        out.append(sap.predict(model, x["x"], x[f"plane_{kind}"], x["plane_valid"]).astype(jnp.int32))
    return jnp.stack(out)


_PATH_PARAMS = ("hand_speed", "hand_rot_speed", "tremor", "tremor_rot", "pos_tol", "rot_tol")


def _arena(loop, values, dtype) -> ArenaParams:
    """The task's arena settings with the traced values of this evaluation (in the tool's dtype)."""
    p = loop.task.params["arena"]
    return p._replace(
        **{f: jnp.asarray(values[f"closed_loop.{f}"], dtype) for f in p._fields if f"closed_loop.{f}" in values}
    )


def episode_loop(loop: trial.Loop, sample: TaskSample, values: dict, soft: trial.Soft | None) -> ClosedLoop:
    """The episode's ``ClosedLoop`` (``Loop.build``; module docstring): carry (plant state, the
    previous action, the operator's key), one step per action slot k of the episode (loop.n_steps =
    T). Stages: intend (the goal of the demonstrated action from the measured tool), choose (the
    menu's intended action or the accepted top 1), act (``tool_motion``), check (a wrong top 1
    that did not reach the goal in every DOF), fall back (the menu's intended action), time
    (selection and motion). Records per slot: valid, selection_time, motion_time, right, fallback,
    travel, done (the action's last motion reached its goal), and the first motion's start, goal, pose (4, 4), duration, reached, held_error,
    controller."""
    dtype = sample.ee_start.dtype
    p = _arena(loop, values, dtype)
    n_motion = _n_steps(p)
    if soft is not None:
        # the soft loop's gradient keeps the times' and the snap speeds' direct effects and cuts the
        # tool's path (the hand's speeds, tremor and tolerances move the tool by whole steps: their
        # path derivatives pass rotation logarithms at the identity, 0 * inf)
        p = p._replace(**{f: jax.lax.stop_gradient(getattr(p, f)) for f in _PATH_PARAMS})
    plant = PLANTS[f"tool.{loop.physics}"](loop.task, sample, loop.control, dtype)
    rec = _recommendations(loop, sample)
    operator = jnp.round(jnp.asarray(values.get(OPERATOR, 0.0))).astype(jnp.int32)
    x = sample.extras
    motion = functools.partial(
        tool_motion, plant=plant, p=p, n_steps=n_motion, exact_snap=loop.physics == "kinematic", early_exit=soft is None
    )

    def intend(S, k):
        T = tool_pose(plant.observe(S))
        lab = x["label"][k]
        return T, lab, action_goal(T, lab, x["motion"][k], x["normal"][k], x["centroid"][k])

    def choose(k, lab):
        if rec is None:
            return jnp.bool_(True), lab
        top1 = rec[jnp.clip(operator - 1, 0, rec.shape[0] - 1), k]
        menu = operator == 0
        return menu, jnp.where(menu, lab, top1)

    def check(first, lab, S1, goal):
        return ~((first == lab) | within(tool_pose(plant.observe(S1)), goal, jnp.zeros(6, jnp.int32), p))

    def timing(menu, repeat, fallback, t1, t2):
        selection = jnp.where(menu & ~repeat, p.menu_time, p.accept_time) + jnp.where(fallback, p.menu_time, 0.0)
        return selection.astype(dtype), (t1 + jnp.where(fallback, t2, 0.0)).astype(dtype)

    def init(key):
        return plant.state, jnp.int32(-1), key

    def step(carry, k):
        S, prev, key = carry
        if soft is not None:
            S = jax.lax.stop_gradient(S)
        ok = x["valid"][k]
        k1, k2 = jax.random.split(jax.random.fold_in(key, k))
        T, lab, goal = intend(S, k)
        menu, first = choose(k, lab)
        nrm, cen = x["normal"][k], x["centroid"][k]
        S1, m1 = motion(k1, state=S, goal=goal, index=first, normal=nrm, centroid=cen, active=ok)
        fallback = check(first, lab, S1, goal)
        S2, m2 = motion(k2, state=S1, goal=goal, index=lab, normal=nrm, centroid=cen, active=ok & fallback)
        # the menu operator keeps a configured teleop mode: repeating it is one button press
        repeat = menu & (lab == prev) & (lab < sap.N_TELEOP)
        selection, motion_time = timing(menu, repeat, fallback, m1["duration"], m2["duration"])
        S_end = _tree_where(ok, _tree_where(fallback, S2, S1), S)
        last = jnp.where(fallback | menu, lab, first)
        z = jnp.zeros((), dtype)
        record = {
            "valid": ok,
            "selection_time": jnp.where(ok, selection, z),
            "motion_time": jnp.where(ok, motion_time, z),
            "right": ok & ~menu & (first == lab),
            "fallback": ok & fallback,
            "travel": jnp.where(ok, m1["travel"] + jnp.where(fallback, m2["travel"], z), z),
            "done": ~ok | jnp.where(fallback, m2["reached"], m1["reached"]),
            "start": T,
            "goal": goal,
            "pose": tool_pose(plant.observe(S1)),
            **{n: m1[n] for n in ("duration", "reached", "held_error", "controller")},
        }
        return (S_end, jnp.where(ok, last, prev), key), record

    def metrics(r):
        selection, motion_time = jnp.sum(r["selection_time"]), jnp.sum(r["motion_time"])
        n = jnp.maximum(jnp.sum(r["valid"]), 1).astype(dtype)
        m = {
            "success": jnp.all(r["done"]).astype(dtype),
            "completion_time": selection + motion_time,
            "selection_time": selection,
            "motion_time": motion_time,
            "top1_right": jnp.sum(r["right"]).astype(dtype) / n,
            "fallbacks": jnp.sum(r["fallback"]).astype(dtype),
            "path_length": jnp.sum(r["travel"]),
        }
        if soft is not None:
            m.update(
                soft_success=m["success"], soft_completion_time=m["completion_time"], soft_path_length=m["path_length"]
            )
        return m

    return ClosedLoop(init, step, metrics)


def loop_control(task: Task, physics: str) -> tuple[ControlParams, int]:
    """(ControlParams, n_steps) of the episode loop of ``task`` on physics "kinematic" | "mjx": the
    operator's step ``dt``; on the arm its MJX substeps and IK iterations; one driver step per
    action slot."""
    p, arm = task.params["arena"], task.params["arm"]
    if physics == "mjx":
        if arm is None:
            raise ValueError("physics: 'mjx' needs the task's arm (ear_task(arm=ear_mjx.arm_plant(...)))")
        control = trial.ControlParams(dt=p.dt, n_substeps=arm.n_substeps, n_iter=arm.n_iter)
    else:
        control = trial.ControlParams(dt=p.dt)
    return control, int(task.params["episodes"].label.shape[1])


def make_loop(task: Task, physics: str = "kinematic", model: Any = None) -> trial.Loop:
    """The episode loop of ``task`` (``ear_task``) as a ``jaxtele.sim.trial.Loop`` (build:
    ``episode_loop``); model: the recommenders (fields ``RECOMMENDERS``) or None (the task's
    hand-made recommendations, or the menu only). Its traced parameters: ``TRACED``."""
    physics = trial.check_physics(physics)
    control, n_steps = loop_control(task, physics)
    p = task.params["arena"]
    base = {OPERATOR: 0.0, **{n: float(getattr(p, n.partition(".")[2])) for n in TRACED[1:]}}
    return trial.Loop(
        task=task,
        physics=physics,
        n_steps=n_steps,
        control=control,
        base=FrozenMap(base),
        model=model,
        build=episode_loop,
    )


def _episode_samples(task: Task, which, n: int):
    """The TaskSamples (n,) of hand-made trials: trial i runs episode which[i] of the task."""
    ep, recommended = task.params["episodes"], task.params["recommended"]
    which = np.asarray(which)
    if which.shape != (n,) or np.any((which < 0) | (which >= ep.label.shape[0])):
        raise ValueError(f"which: expected {n} episode indices in 0..{ep.label.shape[0] - 1}, got {which.tolist()}")
    rec = None if recommended is None else jnp.asarray(recommended)
    return jax.vmap(functools.partial(_episode_sample, _as_jnp(ep), rec))(jnp.asarray(which, jnp.int32))


def completion_times(
    keys: ArrayLike,
    ep: Episode,
    which: ArrayLike,
    rec: ArrayLike | None,
    p: ArenaParams = ArenaParams(),
    physics: str = "kinematic",
    arm: ear_mjx.ArmPlant | None = None,
    model: Any = None,
) -> dict:
    """Trials of hand-made episodes through the trial driver: keys (N, 2), which (N,) the episode of
    each trial, rec (E, T) the accepted top-1 flat index per action (None: the menu operator; with
    model, the recommenders' top 1 of ``GROUPS[operator]``). Returns ``METRICS`` {name: (N,)}."""
    task = ear_task(ep, p, recommended=None if rec is None else np.asarray(rec)[None], arm=arm)
    loop = make_loop(task, physics, model)
    operator = 0.0 if rec is None and model is None else 1.0
    samples = _episode_samples(task, which, np.shape(keys)[0])
    out = trial.evaluate(loop, {OPERATOR: operator}, jnp.asarray(keys), samples=samples)
    return {k: np.asarray(out[k], np.float64) for k in METRICS}


def run_actions(
    key: ArrayLike,
    start: ArrayLike,
    index: ArrayLike,
    motion: ArrayLike,
    normal: ArrayLike,
    centroid: ArrayLike,
    p: ArenaParams = ArenaParams(),
    physics: str = "kinematic",
    arm: ear_mjx.ArmPlant | None = None,
) -> dict:
    """A sequence of T actions executed one after the other (the menu operator's episode, the
    trial driver's records): start (4, 4) the tool pose; index (T,) flat actions; motion (T, 4, 4)
    each teleop goal as in ``Episode``; normal, centroid (T, P, 3) the planes; physics "kinematic" or
    "mjx" (arm: ``jaxtele.sim.ear_mjx.ArmPlant``). Returns {"start", "goal", "pose" (T, 4, 4): the
    tool at each action's start, its goal, the tool at its end; "duration" (T,); "reached" (T,),
    "held_error", "controller" (T, 6) (``tool_motion``)}, NumPy."""
    index = np.asarray(index)
    T = index.shape[0] if index.ndim == 1 else -1
    if T < 1 or np.any((index < 0) | (index >= sap.N_TELEOP + np.shape(normal)[-2])):
        raise ValueError(f"index: expected (T,) flat actions in 0..{sap.N_TELEOP + np.shape(normal)[-2] - 1}")
    start = _validate.array("start", start, (4, 4))
    motion = _validate.array("motion", motion, (T, 4, 4))
    normal = _validate.array("normal", normal, (T, None, 3))
    centroid = _validate.array("centroid", centroid, (T, normal.shape[1], 3))
    dt = jnp.asarray(0.0).dtype
    ep = Episode(
        *(
            jnp.asarray(a, t)[None]
            for a, t in (
                (index, jnp.int32),
                (motion, dt),
                (normal, dt),
                (centroid, dt),
                (np.ones(T, bool), bool),
                (start, dt),
            )
        )
    )
    task = ear_task(ep, p, arm=arm)
    keys = jnp.asarray(key)[None]
    _, rec, _ = trial.evaluate(
        make_loop(task, physics), {}, keys, with_records=True, samples=_episode_samples(task, [0], 1)
    )
    return {
        k: np.asarray(rec[k][0]) for k in ("start", "goal", "pose", "duration", "reached", "held_error", "controller")
    }
