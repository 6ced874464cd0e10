"""Tasks: each samples its scene, defines the candidate goals, their task frames, success and phases.

A ``Task`` is static configuration plus two pure functions:

    sample(key) -> TaskSample                  one randomised scene (a pytree; vmap over keys)
    margins(sample, goal (), ee (A, 3), ee_rot (A, 3, 3)) -> {name: () float, metres}

and the predicates they define, ``conditions(...) -> {name: margin >= 0}``. A margin is a signed
distance to its condition's boundary, positive inside (e.g. radius - distance); a conjunction of
inequalities takes the minimum of theirs, each in metres. The hard pipeline uses the conditions;
the differentiable surrogates of ``jaxtele.sim.metrics.soft`` use sigmoid(margin / temperature).

``conditions`` are the task's per-step predicates, evaluated by the closed loop
(``jaxtele.sim.trial``) at every control step on the end-effector poses of all A arms, with
``goal`` the goal the operator intends at that step. From their time series ``jaxtele.sim.metrics``
derives events (the first time a condition holds), success (``success_condition`` held
continuously for ``hold_time``) and phase durations (``phases``: (name, start, end) with start a
condition or "start", end a condition or "done"). A new task adds its own conditions and phases;
the metrics need no change.

Frames and units: everything is in the world frame of the scene's MJCF, metres and radians
(for the UR3 scenes the world is the robot's frame with the arm bases at (0, +-0.3, 0.8); for the
Baxter the world is Baxter's base frame). Quaternions are MuJoCo's (w, x, y, z). Goal frames are
``jaxtele.core.tphsmm.Frames`` in the general d = 3 layout (x_world = A x_local + b); the paper-000 layout
is ``jaxtele.core.tphsmm.paper_frames(sample.goal_frames)``.

The three tasks
---------------
``reach`` (paper 000, experiment 1): ``n_objects`` objects placed uniformly at random on the table
in the active (right) arm's workspace, at least ``min_separation`` apart, each with a random yaw;
the goal is one of them, drawn uniformly. Goal = the object's centre (the tool centre point
between the fingers at the object frame's origin); its task frame is the object frame (P = 1,
A = Rz(yaw), b = the object's position). Success (OUR CHOICE; the paper times no reach): within
``success_radius`` of the intended object for ``hold_time``. Phases: "approach" (start -> within
``near_radius``), "homing" (within ``near_radius`` -> done).

``peg_in_hole`` (paper 000, experiment 2): the left gripper holds the slot at a pose drawn around
``left_pos`` (uniform +-``left_jitter`` per axis), gripper facing -y (toward the right arm), and
holds it (a still left arm; the hold target is exact in kinematic physics and tracked by the
position servo in MJX). The right gripper holds the peg, facing +y, starting at ``right_start``
(+-``start_jitter``). One goal (G = 1): the right end-effector position that puts the peg tip
``goal_depth`` deep on the slot's axis. Its task frame is the left end-effector frame (P = 1,
A = the left EE's rotation, b = its position), as in the paper. Geometry (sites of the MJCF, read
at construction; see scene_peg_in_hole.xml): axis a = unit(slot_entry - slot_bottom), depth
s = dot(slot_entry - peg_tip, a), lateral offset = |slot_entry - peg_tip - s a|.
"inserted" = insert_depth <= s <= slot depth, lateral offset <= ``lateral_tolerance`` (default the
4 mm clearance between the 12 mm peg and the 16 mm bore) and the angle between the peg's axis and
-a <= ``axis_tolerance``. "near_slot" = peg tip within ``near_radius`` (0.10 m, paper 000 Fig. 6-7)
of the slot's mouth. Success = inserted (``hold_time`` 0). Phase "insertion" = near_slot -> done
(paper 000 Fig. 7's insertion-phase duration). The approach direction is not checked (no
contacts): a peg that reaches the bore through a wall would count; the operator's goal lies on
the axis, so straight approaches are the norm.

``pointing`` (paper 001): 10 goals, 5 per arm (goals 0-4 left, 5-9 right), optionally jittered.
A trial draws one of the 10 uniformly; its arm is the active arm and the other arm holds its home
pose. Prediction is among the active arm's 5 goals (G = 5): the paper enables only the selected
goal's arm controller, so the other arm's goals are not candidates. Frames: P = 1, A = I, b = the
goal. Success: end effector within ``radius`` (0.13 m) of the goal for ``hold_time`` (2.0 s)
continuously, ``timeout`` 15 s (all paper 001 Sec. IV). Phase "approach" (start -> within radius).
Goal layouts (``layout``): "scene" (the scene MJCF's default positions, 0.21-0.61 m from the
neutral start: every goal lies inside the 0.6 m travel gate, so assistance can act only during the
hold) or "paper001" (``POINTING_TEST_GOALS``): paper 001 prints no coordinates, only that the
assistance stays off until the end effector "travels at least 0.6 meters" so that "a partial
trajectory" is established (Sec. IV); goals must therefore lie farther than 0.6 m + 0.13 m from the
neutral pose for assistance to act before the ball is entered. OUR LAYOUT: 5 goals per arm in
front of the robot, 0.92-0.97 m from the arm's neutral end-effector position (as far as Baxter's
reach allows; every goal checked reachable by IK), at least 0.39 m apart; the gate opens after
~0.6 m, about 0.2 m before a straight approach enters the ball. Training goals
(``train_goals``, for demonstrations and the skeleton correspondence) differ from the test goals
as in the paper ("The selected goals are different than any of the goals used to train the goal
prediction and linear correspondence models", Sec. IV): ``POINTING_TRAIN_GOALS``, in the same
region, at least 0.22 m from every test goal. With layout "scene" the training goals are the test
goals (the old behaviour). ``blend`` and ``joint_input`` select the driver's joint-space blend
and the operator's joint-space input stage (``jaxtele.sim.trial``, ``jaxtele.sim.skeleton``).

Adding a task: one scene MJCF (registered in ``jaxtele.sim.robots.SCENES``) and one function here
that validates its parameters and returns a ``Task``.

Validation: bad task parameters raise ValueError naming the parameter.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate
from jaxtele.core.static import static_dataclass
from jaxtele.core.tphsmm import Frames
from jaxtele.sim import orientation, robots

__all__ = [
    "TaskSample",
    "MetricSpec",
    "Task",
    "reach",
    "reach_task",
    "peg_in_hole",
    "pointing",
    "scene_info",
    "SceneInfo",
    "BLENDS",
    "POINTING_LAYOUTS",
    "POINTING_TEST_GOALS",
    "POINTING_TRAIN_GOALS",
    "pointing_training_task",
]

BLENDS = ("cartesian", "joint")


class TaskSample(NamedTuple):
    """One randomised scene. G candidate goals, P frames, A arms, M mocap bodies.

    goals: (G, 3) candidate goal positions for the active arm's end effector.
    goal_frames: Frames(A (G, P, 3, 3), b (G, P, 3)), the task frames of each candidate goal.
    goal_index: () int32, the goal the operator is told (the true goal at the start).
    arm: () int32, index of the active arm in ``robot.arms``.
    ee_start: (A, 3) end-effector start positions of all arms.
    hold_pos: (A, 3) end-effector targets of all arms (the active arm's row is replaced by the
      blended command at every step).
    ee_quat: (A, 4) end-effector target orientations; ee_rot: (A, 3, 3) the same as matrices.
    gripper: (A,) gripper command in [0, 1] (0 open, 1 closed).
    mocap_pos: (M, 3), mocap_quat: (M, 4) poses of the scene's mocap bodies (objects, goal markers).
    extras: dict of per-task arrays (e.g. object yaws, the slot's geometry).
    """

    goals: jax.Array
    goal_frames: Frames
    goal_index: jax.Array
    arm: jax.Array
    ee_start: jax.Array
    hold_pos: jax.Array
    ee_quat: jax.Array
    ee_rot: jax.Array
    gripper: jax.Array
    mocap_pos: jax.Array
    mocap_quat: jax.Array
    extras: Any


class MetricSpec(NamedTuple):
    """What the metrics need to know of a task (hashable, static).

    success_condition: the condition that must hold for ``hold_time`` seconds (continuously) for
    success; phases: ((name, start, end), ...) with start a condition name or "start" and end a
    condition name or "done"; condition_names: every condition the task reports.
    """

    success_condition: str
    hold_time: float
    phases: tuple
    condition_names: tuple


@static_dataclass
class Task:
    """A task: static configuration and its two pure functions (see the module docstring).

    name; scene: key of ``jaxtele.sim.robots.SCENES``; n_goals: G; n_frames: P; n_arms: A;
    timeout: s, the default trial horizon; success_condition, hold_time, phases, condition_names:
    see ``MetricSpec``; start_ik_iters: IK iterations that bring the MJX robot from its home pose
    to ``sample.ee_start`` before the trial (0: start at home, ee_start is the home pose);
    rot_weight: the IK's orientation weight [m/rad] for this task (0: position-only IK);
    params: the task's validated parameters (a dict, for reference); blend: "cartesian" (the
    driver blends end-effector targets, paper 000 eq 29) or "joint" (it blends the IK joint
    commands of the operator and of the assistance, paper 001 eq 12 and Sec. III-C); joint_input:
    None or the operator's joint-space input stage of joint blending (e.g. ``jaxtele.sim.skeleton.
    Skeleton``; None: the operator's joint command is the IK of its end-effector command). These
    two are driver settings carried by the task because the task is what a recipe builds from its
    config; both default to the old Cartesian loop.
    Hashed by value (name, scene, settings and params; not the two functions, which the
    constructor derives from them), so a Task rebuilt with the same parameters is a cache hit
    as a static argument of jit.
    """

    name: str
    scene: str
    n_goals: int
    n_frames: int
    n_arms: int
    timeout: float
    success_condition: str
    hold_time: float
    phases: tuple
    condition_names: tuple
    start_ik_iters: int
    rot_weight: float
    params: dict
    blend: str = "cartesian"
    joint_input: Any = None
    sample: Callable = dataclasses.field(compare=False, default=None)
    margins: Callable = dataclasses.field(compare=False, default=None)

    def __post_init__(self):
        if self.blend not in BLENDS:
            raise ValueError(f"blend: expected one of {BLENDS}, got {self.blend!r}")
        if self.joint_input is not None and self.blend != "joint":
            raise ValueError("joint_input: an operator joint-space input needs blend='joint'")

    def conditions(self, sample: TaskSample, goal: ArrayLike, ee: jax.Array, ee_rot: jax.Array) -> dict:
        """{name: () bool}: each condition holds where its margin is >= 0."""
        return {k: m >= 0 for k, m in self.margins(sample, goal, ee, ee_rot).items()}

    @property
    def metric_spec(self) -> MetricSpec:
        return MetricSpec(
            self.success_condition, float(self.hold_time), tuple(self.phases), tuple(self.condition_names)
        )


# ----------------------------------------------------------------------------- scene constants


class SceneInfo(NamedTuple):
    """Constants of a scene read once with CPU MuJoCo: the model, the robot metadata, the site
    positions and rotations at the home pose (``site_pos (nsite, 3)``, ``site_rot (nsite, 3, 3)``),
    the mocap bodies' default poses (M, 3) / (M, 4)."""

    mj_model: Any
    robot: robots.Robot
    site_pos: np.ndarray
    site_rot: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray


@functools.cache
def scene_info(name: str) -> SceneInfo:
    """SceneInfo of scene ``name`` (cached)."""
    mj = robots.load_mj_model(name)
    robot = robots.ROBOTS[robots.SCENES[name].robot].build(mj, name)
    d = mujoco.MjData(mj)
    d.qpos[:] = robot.home_qpos
    mujoco.mj_kinematics(mj, d)
    ids = [mj.body(n).id for n in robot.mocap_names]
    return SceneInfo(
        mj,
        robot,
        np.array(d.site_xpos),
        np.array(d.site_xmat).reshape(-1, 3, 3),
        np.array(mj.body_pos[ids]).reshape(-1, 3),
        np.array(mj.body_quat[ids]).reshape(-1, 4),
    )


def _site(info: SceneInfo, name: str) -> int:
    i = mujoco.mj_name2id(info.mj_model, mujoco.mjtObj.mjOBJ_SITE, name)
    if i < 0:
        raise ValueError(f"scene {info.robot.scene!r} has no site {name!r}")
    return int(i)


def _mat2quat(R) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=np.float64).reshape(9))
    return q


def _rot_x(t) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(yaw):
    """(..., 3, 3) rotations about z by yaw (...,), traceable."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(yaw), jnp.ones_like(yaw)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2)


def _f(x):
    """A constant as an array of the default float dtype (float64 with x64, else float32)."""
    return jnp.asarray(np.asarray(x, dtype=np.float64), dtype=jnp.result_type(float))


def _norm(v):
    # smoothed so that gradients stay finite at zero distance
    return jnp.sqrt(jnp.sum(v * v, axis=-1) + jnp.finfo(jnp.result_type(v, float)).tiny)


def _arm_index(robot, name: str, param: str = "arm") -> int:
    names = [a.name for a in robot.arms]
    if name not in names:
        raise ValueError(f"{param}: expected one of {names}, got {name!r}")
    return names.index(name)


def _home(robot):
    """Per-arm home positions (A, 3), quaternions (A, 4) and rotations (A, 3, 3)."""
    pos = np.array([a.home_pos for a in robot.arms])
    quat = np.array([a.home_quat for a in robot.arms])
    rot = np.zeros((len(robot.arms), 9))
    for i, q in enumerate(quat):
        mujoco.mju_quat2Mat(rot[i], q)
    return pos, quat, rot.reshape(-1, 3, 3)


def _at_home(pos, quat, rot, robot):
    """The TaskSample fields of a trial that starts and holds at the home pose (``_home``'s pos, quat,
    rot) with the grippers open, as arrays of the default float dtype."""
    return dict(
        ee_start=_f(pos), hold_pos=_f(pos), ee_quat=_f(quat), ee_rot=_f(rot), gripper=_f(np.zeros(len(robot.arms)))
    )


def _check_range(name, lo_hi, *, positive_width=True):
    a = _validate.array(name, lo_hi, (2,))
    if positive_width and not a[0] < a[1]:
        raise ValueError(f"{name}: expected (low, high) with low < high, got {tuple(a)}")
    return a


def _check_timing(timeout, hold_time):
    timeout = _validate.positive_float("timeout", timeout)
    hold_time = _validate.positive_float("hold_time", hold_time, strict=False)
    if hold_time >= timeout:
        raise ValueError(f"hold_time: expected < timeout = {timeout}, got {hold_time}")
    return timeout, hold_time


# ----------------------------------------------------------------------------- reach

# the reach's success and phases (``MetricSpec``'s fields but the hold time, a setting of the task):
# the same on every robot it runs on
REACH_CONDITIONS = dict(
    success_condition="at_goal",
    phases=(("approach", "start", "near"), ("homing", "near", "done")),
    condition_names=("near", "at_goal"),
)


def reach(
    n_objects: int = 2,
    *,
    x_range: ArrayLike = (0.25, 0.45),
    y_range: ArrayLike = (-0.55, -0.15),
    min_separation: float = 0.10,
    yaw_range: float = math.pi,
    success_radius: float = 0.03,
    near_radius: float = 0.10,
    hold_time: float = 0.5,
    timeout: float = 10.0,
    arm: str = "right",
    max_tries: int = 64,
) -> Task:
    """Reach among ``n_objects`` objects on the table (paper 000, experiment 1).

    x_range, y_range: the table region [m] where object centres are drawn (defaults: inside the
    right UR3's reach with the gripper pointing down, checked by IK); min_separation: m between
    object centres (rejection sampling with ``max_tries`` fixed-shape tries; construction checks
    by Monte Carlo that a try succeeds often enough); yaw_range: object yaw uniform in
    [-yaw_range, yaw_range]; success_radius, near_radius: m; hold_time, timeout: s; arm: the
    active arm. The object height is the scene's (table top + half the object).
    """
    info = scene_info("reach")
    robot = info.robot
    n_slots = len(robot.mocap_names)
    if (
        isinstance(n_objects, bool)
        or not isinstance(n_objects, (int, np.integer))
        or not 1 <= int(n_objects) <= n_slots
    ):
        raise ValueError(
            f"n_objects: expected an integer in 1..{n_slots} (the scene's object slots), got {n_objects!r}"
        )
    G = int(n_objects)
    xr = _check_range("x_range", x_range)
    yr = _check_range("y_range", y_range)
    sep = _validate.positive_float("min_separation", min_separation, strict=False)
    yaw_range = _validate.positive_float("yaw_range", yaw_range, strict=False)
    timeout, hold_time = _check_timing(timeout, hold_time)
    a_idx = _arm_index(robot, arm)
    # a try draws G centres; it succeeds when all pairs are >= sep apart
    rng = np.random.default_rng(0)
    xy = rng.uniform([xr[0], yr[0]], [xr[1], yr[1]], (2000, G, 2))
    d = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1) + np.eye(G) * 1e9
    p_ok = float(np.mean(d.min(axis=(1, 2)) >= sep))
    if p_ok < 0.2:
        raise ValueError(
            f"min_separation: {sep} m is too large for {G} objects in x_range {tuple(xr)}"
            f" x y_range {tuple(yr)} (a random placement succeeds {p_ok:.1%} of the time)"
        )
    return reach_task(
        "reach",
        G,
        ([xr[0], yr[0]], [xr[1], yr[1]]),
        height=float(info.mocap_pos[0, 2]),
        min_separation=sep,
        yaw_range=yaw_range,
        success_radius=success_radius,
        near_radius=near_radius,
        hold_time=hold_time,
        timeout=timeout,
        arm=a_idx,
        rot_weight=1.0,
        max_tries=max_tries,
        params=dict(x_range=tuple(xr), y_range=tuple(yr), yaw_range=yaw_range, arm=arm),
    )


def reach_task(
    scene: str,
    n_objects: int,
    box: tuple[ArrayLike, ArrayLike],
    *,
    height: float | None,
    min_separation: float,
    yaw_range: float,
    success_radius: float,
    near_radius: float,
    hold_time: float,
    timeout: float,
    arm: int,
    rot_weight: float,
    max_tries: int,
    params: dict,
) -> Task:
    """The reach among ``n_objects`` objects on any scene: the objects' sampling, the margins and
    the Task of ``reach`` (the shipped scene) and of a user robot's reach.

    scene: a key of ``jaxtele.sim.robots.SCENES`` (its robot's home pose is the start, its mocap
    bodies show the first objects); box: (low (D,), high (D,)) where object centres are drawn
    uniformly [m], D = 2 (x, y at ``height``) or 3 (x, y, z; ``height`` None); min_separation: m
    between centres (``max_tries`` fixed-shape tries, the first far enough apart, else the best
    separated); yaw_range: object yaw uniform in [-yaw_range, yaw_range]; success_radius,
    near_radius: m; hold_time, timeout: s; arm: the active arm's index in the robot's arms;
    rot_weight: the IK's orientation weight [m/rad]; params: the caller's own parameters, recorded
    in ``Task.params`` beside these.
    """
    info = scene_info(scene)
    robot = info.robot
    G = _validate.positive_int("n_objects", n_objects)
    lo = _validate.array("box[0]", box[0], (None,))
    hi = _validate.array("box[1]", box[1], lo.shape)
    if lo.shape[0] not in (2, 3) or (height is None) != (lo.shape[0] == 3) or np.any(lo > hi):
        raise ValueError(
            f"box: expected (low, high) of 2 (with a height) or 3 (without) coordinates, low <= high, "
            f"got {tuple(lo)}, {tuple(hi)} with height {height}"
        )
    sep = _validate.positive_float("min_separation", min_separation, strict=False)
    yaw_range = _validate.positive_float("yaw_range", yaw_range, strict=False)
    success_radius = _validate.positive_float("success_radius", success_radius)
    near_radius = _validate.positive_float("near_radius", near_radius)
    timeout, hold_time = _check_timing(timeout, hold_time)
    max_tries = _validate.positive_int("max_tries", max_tries)
    if _validate.positive_int("arm", arm, minimum=0) >= len(robot.arms):
        raise ValueError(f"arm: expected an index in 0..{len(robot.arms) - 1} (the scene's arms), got {arm!r}")
    n_slots = len(robot.mocap_names)
    home_pos, home_quat, home_rot = _home(robot)
    park = np.array([0.0, 0.0, -1.0])  # unused object slots go under the floor

    def sample(key):
        k_xy, k_yaw, k_goal = jax.random.split(key, 3)
        low, high = _f(lo), _f(hi)
        tries = jax.random.uniform(k_xy, (max_tries, G, lo.shape[0]), low.dtype, low, high)
        dist = _norm(tries[:, :, None] - tries[:, None]) + _f(np.eye(G) * 1e9)
        closest = jnp.min(dist, axis=(1, 2))
        ok = closest >= sep
        # the first try that satisfies the separation, else the best-separated one
        pos = tries[jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(closest))]
        if height is not None:
            pos = jnp.concatenate([pos, jnp.full((G, 1), height, pos.dtype)], axis=-1)
        yaw = jax.random.uniform(k_yaw, (G,), pos.dtype, -yaw_range, yaw_range)
        quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)
        k = min(G, n_slots)
        mocap_pos = jnp.broadcast_to(_f(park), (n_slots, 3)).at[:k].set(pos[:k])
        mocap_quat = jnp.broadcast_to(_f([1.0, 0, 0, 0]), (n_slots, 4)).at[:k].set(quat[:k])
        return TaskSample(
            goals=pos,
            goal_frames=Frames(_rot_z(yaw)[:, None], pos[:, None]),
            goal_index=jax.random.randint(k_goal, (), 0, G).astype(jnp.int32),
            arm=jnp.asarray(arm, jnp.int32),
            **_at_home(home_pos, home_quat, home_rot, robot),
            mocap_pos=mocap_pos,
            mocap_quat=mocap_quat,
            extras={"yaw": yaw},
        )

    def margins(sample, goal, ee, ee_rot):
        dist = _norm(ee[sample.arm] - sample.goals[goal])
        return {"near": near_radius - dist, "at_goal": success_radius - dist}

    recorded = ("n_objects", "min_separation", "success_radius", "near_radius", "hold_time", "timeout", "max_tries")
    return Task(
        name="reach",
        scene=scene,
        n_goals=G,
        n_frames=1,
        n_arms=len(robot.arms),
        timeout=timeout,
        hold_time=hold_time,
        **REACH_CONDITIONS,
        start_ik_iters=0,
        rot_weight=rot_weight,
        params={**params, **dict(zip(recorded, (G, sep, success_radius, near_radius, hold_time, timeout, max_tries)))},
        sample=sample,
        margins=margins,
    )


# ----------------------------------------------------------------------------- peg in hole


def _check_noise(name, value, cls):
    if value is None:
        return None
    if not isinstance(value, cls):
        raise ValueError(f"{name}: expected None or jaxtele.sim.orientation.{cls.__name__}, got {value!r}")
    for f, x in zip(value._fields, value):
        _validate.positive_float(f"{name}.{f}", x, strict=f.endswith("_time"))
    return cls(*map(float, value))


def _peg_options(wrist, hand_drift, contacts, dt):
    # only the options that are on enter params: off, the Task hashes as before the options existed
    out = {}
    if wrist is not None:
        out["wrist"] = tuple(wrist)
    if hand_drift is not None:
        out["hand_drift"] = tuple(hand_drift)
    if contacts:
        out["contacts"] = True
    if out:
        out["dt"] = dt
    return out


def peg_in_hole(
    *,
    left_pos: ArrayLike = (0.30, 0.10, 1.00),
    left_jitter: float = 0.03,
    right_start: ArrayLike = (0.30, -0.22, 0.95),
    start_jitter: float = 0.0,
    goal_depth: float = 0.04,
    insert_depth: float = 0.03,
    lateral_tolerance: float = 0.004,
    axis_tolerance: float = 0.1,
    near_radius: float = 0.10,
    hold_time: float = 0.0,
    timeout: float = 15.0,
    start_ik_iters: int = 60,
    wrist: orientation.WristNoise | None = None,
    hand_drift: orientation.HandDrift | None = None,
    contacts: bool = False,
    dt: float = 0.02,
) -> Task:
    """Bimanual peg-in-hole (paper 000, experiment 2); see the module docstring.

    left_pos: (3,) nominal left end-effector (slot holder) position [m]; left_jitter: m, uniform
    +- per axis per trial; right_start: (3,) right end-effector start [m]; start_jitter: m, uniform
    +- per axis; goal_depth: m, the peg tip's depth on the slot axis at the goal; insert_depth: m,
    depth that counts as inserted (<= goal_depth <= slot depth); lateral_tolerance: m;
    axis_tolerance: rad; near_radius: m (insertion phase start); hold_time, timeout: s;
    start_ik_iters: IK iterations from home to the start poses (MJX physics).
    Options (all off by default, and off the scene and its draws are the old ones):
    wrist: None or ``jaxtele.sim.orientation.WristNoise``: the operator commands the peg's
    orientation with a per-trial tilt and tremor (``extras["ee_quat_track"] (T, A, 4)``,
    ``extras["ee_rot_track"] (T, A, 3, 3)``, T = round(timeout / dt) + 1; the trial driver sends
    them to the plant's target orientation); hand_drift: None or ``orientation.HandDrift``: the left
    hand holding the slot drifts (``extras["hold_offset"] (T, A, 3)``, ``extras["goal_offset"]
    (T, 3)``: the slot, its frame and the goal move with it); contacts: the "peg_in_hole_contact"
    scene (MJX contacts between the peg and the slot's walls: a misaligned peg jams; kinematic
    physics has no contacts); dt: s, the control period of the tracks.
    """
    info = scene_info("peg_in_hole")
    robot = info.robot
    left_pos = _validate.array("left_pos", left_pos, (3,))
    right_start = _validate.array("right_start", right_start, (3,))
    left_jitter = _validate.positive_float("left_jitter", left_jitter, strict=False)
    start_jitter = _validate.positive_float("start_jitter", start_jitter, strict=False)
    goal_depth = _validate.positive_float("goal_depth", goal_depth)
    insert_depth = _validate.positive_float("insert_depth", insert_depth)
    lateral_tolerance = _validate.positive_float("lateral_tolerance", lateral_tolerance)
    axis_tolerance = _validate.positive_float("axis_tolerance", axis_tolerance)
    near_radius = _validate.positive_float("near_radius", near_radius)
    timeout, hold_time = _check_timing(timeout, hold_time)
    start_ik_iters = _validate.positive_int("start_ik_iters", start_ik_iters)
    wrist = _check_noise("wrist", wrist, orientation.WristNoise)
    hand_drift = _check_noise("hand_drift", hand_drift, orientation.HandDrift)
    if not isinstance(contacts, (bool, np.bool_)):
        raise ValueError(f"contacts: expected a bool, got {contacts!r}")
    dt = _validate.positive_float("dt", dt)
    n_track = int(round(timeout / dt)) + 1

    li, ri = _arm_index(robot, "left"), _arm_index(robot, "right")
    left, right = robot.arms[li], robot.arms[ri]

    def local(site, arm):
        # offset of a site in its end effector's frame (rigid: the parts are welded to the grippers)
        return info.site_rot[arm.ee_site].T @ (info.site_pos[_site(info, site)] - info.site_pos[arm.ee_site])

    tip_local = local("peg_tip", right)
    entry_local = local("slot_entry", left)
    bottom_local = local("slot_bottom", left)
    slot_depth = float(np.linalg.norm(entry_local - bottom_local))
    if not insert_depth <= goal_depth <= slot_depth:
        raise ValueError(
            f"goal_depth: expected insert_depth = {insert_depth} <= goal_depth <= the "
            f"slot depth {slot_depth:.3f} m, got {goal_depth}"
        )
    # both grippers turned from pointing down to face each other: left +z -> -y, right +z -> +y
    _, home_quat, home_rot = _home(robot)
    rot = home_rot.copy()
    rot[li] = _rot_x(-math.pi / 2) @ home_rot[li]
    rot[ri] = _rot_x(math.pi / 2) @ home_rot[ri]
    quat = np.array([_mat2quat(r) for r in rot])
    axis_local = (entry_local - bottom_local) / slot_depth
    gripper = np.zeros(len(robot.arms))
    gripper[[li, ri]] = 1.0  # both hold their part

    def geometry(ee, ee_rot):
        """Peg tip, peg axis, slot entry and slot axis (all (3,)) from the EE poses."""
        tip = ee[ri] + ee_rot[ri] @ _f(tip_local)
        peg_axis = ee_rot[ri] @ _f(tip_local / np.linalg.norm(tip_local))
        entry = ee[li] + ee_rot[li] @ _f(entry_local)
        axis = ee_rot[li] @ _f(axis_local)
        return tip, peg_axis, entry, axis

    def sample(key):
        k_left, k_right = jax.random.split(key)
        lp = _f(left_pos) + jax.random.uniform(k_left, (3,), minval=-1.0, maxval=1.0, dtype=_f(0).dtype) * left_jitter
        rs = (
            _f(right_start)
            + jax.random.uniform(k_right, (3,), minval=-1.0, maxval=1.0, dtype=_f(0).dtype) * start_jitter
        )
        start = jnp.zeros((len(robot.arms), 3), lp.dtype).at[li].set(lp).at[ri].set(rs)
        R = _f(rot)
        _, peg_axis, entry, axis = geometry(start, R)
        # the right EE where the tip sits goal_depth deep on the axis (peg axis = -slot axis)
        goal = entry - goal_depth * axis - R[ri] @ _f(tip_local)
        extras = {"slot_entry": entry, "slot_axis": axis}
        if wrist is not None:  # its own key: the scene's draws stay those of the option off
            v = orientation.wrist_track(jax.random.fold_in(key, 101), wrist, n_track, dt, peg_axis)
            q_right = jax.vmap(orientation.rotate_quat, (None, 0))(_f(quat[ri]), v)
            q = jnp.broadcast_to(_f(quat), (n_track,) + quat.shape).at[:, ri].set(q_right)
            extras.update(ee_quat_track=q, ee_rot_track=jax.vmap(jax.vmap(orientation.quat_mat))(q))
        if hand_drift is not None:
            off = orientation.hand_drift_track(jax.random.fold_in(key, 102), hand_drift, n_track, dt)
            extras.update(
                hold_offset=jnp.zeros((n_track, len(robot.arms), 3), off.dtype).at[:, li].set(off), goal_offset=off
            )
        return TaskSample(
            goals=goal[None],
            goal_frames=Frames(R[li][None, None], lp[None, None]),
            goal_index=jnp.zeros((), jnp.int32),
            arm=jnp.asarray(ri, jnp.int32),
            ee_start=start,
            hold_pos=start,
            ee_quat=_f(quat),
            ee_rot=R,
            gripper=_f(gripper),
            mocap_pos=jnp.zeros((0, 3), lp.dtype),
            mocap_quat=jnp.zeros((0, 4), lp.dtype),
            extras=extras,
        )

    def margins(sample, goal, ee, ee_rot):
        tip, peg_axis, entry, axis = geometry(ee, ee_rot)
        rel = entry - tip
        depth = rel @ axis
        lateral = _norm(rel - depth * axis)
        cos = jnp.clip(-(peg_axis @ axis), -1.0, 1.0)
        # the angle condition in metres: (cos - cos(tol)) times the slot depth as a lever arm
        inserted = jnp.min(
            jnp.stack(
                [
                    depth - insert_depth,
                    slot_depth - depth,
                    lateral_tolerance - lateral,
                    slot_depth * (cos - math.cos(axis_tolerance)),
                ]
            )
        )
        return {"near_slot": near_radius - _norm(rel), "inserted": inserted}

    return Task(
        name="peg_in_hole",
        scene="peg_in_hole_contact" if contacts else "peg_in_hole",
        n_goals=1,
        n_frames=1,
        n_arms=len(robot.arms),
        timeout=timeout,
        success_condition="inserted",
        hold_time=hold_time,
        phases=(("insertion", "near_slot", "done"),),
        condition_names=("near_slot", "inserted"),
        start_ik_iters=start_ik_iters,
        rot_weight=1.0,
        params=dict(
            left_pos=tuple(left_pos),
            left_jitter=left_jitter,
            right_start=tuple(right_start),
            start_jitter=start_jitter,
            goal_depth=goal_depth,
            insert_depth=insert_depth,
            lateral_tolerance=lateral_tolerance,
            axis_tolerance=axis_tolerance,
            near_radius=near_radius,
            hold_time=hold_time,
            timeout=timeout,
            slot_depth=slot_depth,
            tip_local=tuple(tip_local),
            entry_local=tuple(entry_local),
            **_peg_options(wrist, hand_drift, contacts, dt),
        ),
        sample=sample,
        margins=margins,
    )


# ----------------------------------------------------------------------------- pointing

# the left arm's goals [m] (robot base frame); the right arm's are the same with y -> -y. See the
# module docstring ("paper001" layout): 0.92-0.97 m from the left neutral end-effector position
# (0.638, 0.833, 0.170), reachable (IK), >= 0.39 m apart; training goals >= 0.22 m from them.
_LEFT_TEST = ((0.80, -0.10, 0.20), (0.55, -0.05, -0.20), (1.05, 0.10, 0.55), (0.55, -0.05, 0.55), (0.95, 0.00, -0.15))
_LEFT_TRAIN = ((0.85, -0.10, 0.50), (0.55, -0.15, 0.10), (1.05, -0.05, 0.30), (0.75, -0.15, -0.05), (0.60, -0.15, 0.35))


def _both_arms(left):
    left = np.asarray(left, dtype=np.float64)
    return np.concatenate([left, left * np.array([1.0, -1.0, 1.0])])


POINTING_TEST_GOALS = _both_arms(_LEFT_TEST)
"""(10, 3) the "paper001" layout's test goals: 0-4 left arm, 5-9 right arm (mirrored in y)."""
POINTING_TRAIN_GOALS = _both_arms(_LEFT_TRAIN)
"""(10, 3) the "paper001" layout's training goals (demonstrations, skeleton correspondence)."""
POINTING_LAYOUTS = ("scene", "paper001")


def pointing(
    *,
    goals: ArrayLike | None = None,
    goal_jitter: float = 0.0,
    radius: float = 0.13,
    hold_time: float = 2.0,
    timeout: float = 15.0,
    layout: str = "scene",
    train_goals: ArrayLike | None = None,
    blend: str = "cartesian",
    joint_input: Any = None,
) -> Task:
    """Pointing (paper 001, Sec. IV); see the module docstring.

    goals: None (the layout's 10 positions) or (10, 3) [m], goals 0-4 for the left arm and 5-9
    for the right; goal_jitter: m, uniform +- per axis per trial; radius: m; hold_time, timeout:
    s; layout: "scene" or "paper001" (``POINTING_LAYOUTS``); train_goals: None (the layout's: the
    test goals for "scene", ``POINTING_TRAIN_GOALS`` for "paper001") or (10, 3) [m], the goals
    of demonstrations and correspondence fits (``pointing_training_task``); blend, joint_input:
    see ``Task``. Position-only IK (rot_weight 0): pointing does not constrain the orientation.
    """
    info = scene_info("pointing")
    robot = info.robot
    M = len(robot.mocap_names)
    A = len(robot.arms)
    per_arm = M // A
    if layout not in POINTING_LAYOUTS:
        raise ValueError(f"layout: expected one of {POINTING_LAYOUTS}, got {layout!r}")
    default_goals = info.mocap_pos if layout == "scene" else POINTING_TEST_GOALS
    goals = default_goals if goals is None else _validate.array("goals", goals, (M, 3))
    if train_goals is None:
        train_goals = goals if layout == "scene" else POINTING_TRAIN_GOALS
    train_goals = _validate.array("train_goals", train_goals, (M, 3))
    goal_jitter = _validate.positive_float("goal_jitter", goal_jitter, strict=False)
    radius = _validate.positive_float("radius", radius)
    timeout, hold_time = _check_timing(timeout, hold_time)
    home_pos, home_quat, home_rot = _home(robot)
    all_goals = np.asarray(goals, dtype=np.float64)

    def sample(key):
        k_goal, k_jit = jax.random.split(key)
        j = jax.random.randint(k_goal, (), 0, M)
        arm = (j // per_arm).astype(jnp.int32)
        g = _f(all_goals) + goal_jitter * jax.random.uniform(k_jit, (M, 3), _f(0).dtype, -1.0, 1.0)
        mine = jax.lax.dynamic_slice_in_dim(g, arm * per_arm, per_arm)  # (5, 3)
        eye = jnp.broadcast_to(jnp.eye(3, dtype=g.dtype), (per_arm, 1, 3, 3))
        return TaskSample(
            goals=mine,
            goal_frames=Frames(eye, mine[:, None]),
            goal_index=(j % per_arm).astype(jnp.int32),
            arm=arm,
            **_at_home(home_pos, home_quat, home_rot, robot),
            mocap_pos=g,
            mocap_quat=jnp.broadcast_to(_f([1.0, 0, 0, 0]), (M, 4)),
            extras={"goal_id": j.astype(jnp.int32)},
        )

    def margins(sample, goal, ee, ee_rot):
        return {"within": radius - _norm(ee[sample.arm] - sample.goals[goal])}

    return Task(
        name="pointing",
        scene="pointing",
        n_goals=per_arm,
        n_frames=1,
        n_arms=A,
        timeout=timeout,
        success_condition="within",
        hold_time=hold_time,
        phases=(("approach", "start", "within"),),
        condition_names=("within",),
        start_ik_iters=0,
        rot_weight=0.0,
        params=dict(
            goals=tuple(map(tuple, all_goals)),
            goal_jitter=goal_jitter,
            radius=radius,
            hold_time=hold_time,
            timeout=timeout,
            layout=layout,
            train_goals=tuple(map(tuple, np.asarray(train_goals, np.float64))),
        ),
        blend=blend,
        joint_input=joint_input,
        sample=sample,
        margins=margins,
    )


def pointing_training_task(task: Task) -> Task:
    """The pointing task of demonstrations and correspondence fits: ``task``'s settings with its
    training goals as the goals, Cartesian blending and no joint input (the demonstrator moves the
    robot arm itself, paper 001 Sec. III-A/B)."""
    if not isinstance(task, Task) or task.name != "pointing":
        raise ValueError("task: expected a pointing Task (jaxtele.sim.tasks.pointing)")
    kept = ("goal_jitter", "radius", "hold_time", "timeout", "layout", "train_goals")
    return pointing(goals=task.params["train_goals"], **{k: task.params[k] for k in kept})
