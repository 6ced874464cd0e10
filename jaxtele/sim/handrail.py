"""Paper 003's handrail scene: which handrail is the operator reaching for, under a 2-10 s delay.

The robot and the scene
-----------------------
Robonaut (paper 003) is a humanoid with two arms; jaxtele's humanoid-like stand-in is the **dual
Baxter** (``robots.ROBOTS["baxter_dual"]``, scene ``"baxter_dual"``), the **right arm** active,
the left one holding its home pose. World frame: Baxter's base frame (x forward, z up). A board
in front of the robot carries two handrails (paper 003, "Experiments": "a hand rail mounted
vertically" and "a hand rail mounted horizontally", on a board on a wall), goal 0 the vertical,
goal 1 the horizontal one. Each rail's pose (6,) is its grasp frame: the position where the hand
grasps it and the hand orientation of the grasp (roll, pitch, yaw as in
``jaxtele.methods.trajectory_features``). The positions (``RAIL_POSITIONS``) are OUR VALUES (the paper
gives no coordinates): 0.8 m ahead of the base, 0.32 m apart. The swapped layout (the paper's
"handrail orientations were reversed: the vertical and horizontal handrails positions were
swapped") exchanges the two positions; each rail keeps its type and grasp orientation. Physics:
the kinematic plant (``jaxtele.sim.trial``); reachability by the Baxter arm is not checked.

The operator
------------
``operators.human`` in **bump-and-wait** mode (delay > ``bump_threshold``, paper 003's 2-10 s),
wrapped by ``approach_operator`` into three phases, the trained operator's habits of paper 003
("Deterministic Approach": operators "move in such a way as to avoid singularities", and prefer
"underhand grasps so that the operator can see when the object is properly grasped"):

0. toward the **lift point**, the same for both rails: ``lift_fraction`` of the way from the start
   toward the midpoint of the two approach points (paper 003, "Technical Problem": "Since the
   operator starts in approximately the same location for every motion, the initial segments of
   all the trajectories are heavily overlapped", Fig. 2; the task's step 2, "Look down at hand ...
   and then at hand rails", before the reach). The fraction is OUR VALUE; 0 skips the phase;
1. toward the rail's **approach point** = rail + ``approach_offset`` of its type (below and in
   front of the rail: the hand comes up to it from underneath, OUR VALUES), pushed
   ``singular_push`` further away from the vertical axis through the right arm's base site (the
   shoulder-singularity region of the arm: paths curve away from it; OUR VALUE);
2. once the operator *sees* the hand within ``switch_radius`` of that point, toward the rail
   itself (the inner operator is planned afresh from the current command, its clock restarted).
   The switch from the lift point to the approach point is the same.

Delay-free (``delay`` at most the operator's ``bump_threshold``) the operator moves continuously:
paper 003's operators worked in "a simulated environment, so that the operators can perform tasks
without regard for the time-delay", and its trajectories were recorded there.

The hand orientation (the operator's wrist, which the kinematic plant follows at once) is not in
the driver's 3-D command, so it is a function of the hand position (``hand_rpy``): the start
orientation of the trial (the day's and the trial's wrist habit on top of ``START_RPY``) turns to
the target rail's grasp orientation as the hand closes in, rpy = grasp + (start - grasp) *
clip(d / ``turn_distance``, 0, 1), d the distance to the intended rail, plus tracker noise
(``wrist_noise`` rad per sample, white). Paper 003 measures the hand with magnetic trackers.

Recording days (paper 003: "conducted on many different days over six months. Initial conditions
varied noticeably from day to day"; "Within a single day's trials the trajectories tend to
cluster fairly nicely"): day d has a start offset ``day_std`` per axis and a wrist offset
``day_rpy_std`` per angle, drawn from ``fold_in(PRNGKey(day_seed), d)``; within a day each trial
adds ``start_std`` per axis and ``trial_rpy_std`` per angle. All OUR VALUES.

Success ("grasp"): the hand within ``grasp_radius`` of the intended rail for ``hold_time``.

Closed loop (``intent_predictor``, ``autonomous_assistant``): paper 003's goal, "recognize and
predict when the operator is performing one of the pre-defined autonomous tasks so that the
action can be triggered early and completed by the robot". The classifier (``jaxtele.methods.intent``)
sees the 6-D hand pose every ``sample_every`` control steps; once it commits, its belief becomes
the committed rail with confidence 1 (0 before), the confidence switch hands control to the
robot, which drives straight to the rail at ``auto_speed`` (OUR VALUE: paper 003 gives the
robot's rate limit no number) with no delay (it acts on board). The wrist pose the predictor
sees is the operator's (above): ``hand_rpy`` reads the goal the operator is told
(``sample.goal_index``; no mind changes here), which is the operator's own knowledge, never the
classifier's: the classifier only sees the pose.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate
from jaxtele.core.static import static_dataclass
from jaxtele.core.tphsmm import Frames
from jaxtele.methods import arbitration, intent
from jaxtele.methods import trajectory_features as tf
from jaxtele.methods.predictors import Belief, Predictor
from jaxtele.sim import operators as ops
from jaxtele.sim import tasks, trial
from jaxtele.sim.params import HandrailParams
from jaxtele.sim.tasks import Task, TaskSample

__all__ = [
    "SCENE",
    "ARM",
    "RAIL_TYPES",
    "RAIL_POSITIONS",
    "GRASP_RPY",
    "START_POS",
    "START_RPY",
    "APPROACH_OFFSET",
    "HandrailParams",
    "handrail_task",
    "handrail_sample",
    "day_offsets",
    "approach_points",
    "lift_point",
    "ApproachOperator",
    "approach_operator",
    "hand_rpy",
    "hand_pose",
    "rail_poses",
    "intent_predictor",
    "autonomous_assistant",
    "uniform_predictor",
    "task_params",
    "METHODS",
    "classifier",
    "make_arbiter",
    "make_assistant",
    "HandrailData",
    "scenes",
    "record",
]

SCENE = "baxter_dual"
ARM = "right"
RAIL_TYPES = ("vertical", "horizontal")
RAIL_POSITIONS = np.array([[0.80, -0.42, 0.35], [0.80, -0.74, 0.22]])
"""Grasp sites of the vertical (0) and horizontal (1) rail [m], OUR VALUES (paper 003: no coordinates)."""
GRASP_RPY = np.array([[0.0, 0.0, 0.25], [-1.3, 0.25, 0.1]])
"""Hand orientation at the grasp [rad]: vertical rail, fingers around it from the side; horizontal
rail, the underhand grasp (palm up: roll -1.3 rad from the start's), OUR VALUES."""
START_POS = np.array([0.50, -0.60, 0.05])
"""Nominal start of the hand [m] (paper 003: "Start in initial position"), OUR VALUE."""
START_RPY = np.array([0.0, 0.35, -0.3])
"""Nominal start orientation [rad], OUR VALUE."""
APPROACH_OFFSET = np.array([[-0.10, 0.0, -0.10], [-0.08, 0.0, -0.12]])
"""Approach point minus rail [m] per type: in front of and below the rail, the underhand approach
(the operator keeps the grasp in view), OUR VALUES."""


def _check_params(p: HandrailParams) -> HandrailParams:
    if not isinstance(p, HandrailParams):
        raise ValueError(f"params: expected HandrailParams, got {type(p).__name__}")
    for name in ("day_std", "day_rpy_std", "start_std", "trial_rpy_std", "wrist_noise", "singular_push"):
        _validate.positive_float(name, getattr(p, name), strict=False)
    for name in ("turn_distance", "switch_radius", "grasp_radius", "near_radius", "timeout", "auto_speed"):
        _validate.positive_float(name, getattr(p, name))
    _validate.positive_float("hold_time", p.hold_time, strict=False)
    if p.hold_time >= p.timeout:
        raise ValueError(f"hold_time: expected < timeout = {p.timeout}, got {p.hold_time}")
    _validate.positive_int("n_days", p.n_days)
    if not 0.0 <= float(p.lift_fraction) < 1.0:
        raise ValueError(f"lift_fraction: expected a value in [0, 1), got {p.lift_fraction!r}")
    if isinstance(p.day_seed, bool) or not isinstance(p.day_seed, (int, np.integer)) or p.day_seed < 0:
        raise ValueError(f"day_seed: expected an integer >= 0, got {p.day_seed!r}")
    return p._replace(
        **{k: float(v) for k, v in p._asdict().items() if k not in ("day_seed", "n_days")},
        day_seed=int(p.day_seed),
        n_days=int(p.n_days),
    )


def _f(x):
    return jnp.asarray(np.asarray(x, np.float64), jnp.result_type(float))


def day_offsets(params: HandrailParams, day: int | jax.Array) -> tuple[jax.Array, jax.Array]:
    """(start offset (3,), wrist offset (3,)) of recording day ``day`` () int (traceable)."""
    k = jax.random.fold_in(jax.random.PRNGKey(params.day_seed), day)
    z = jax.random.normal(k, (6,), jnp.result_type(float))
    return params.day_std * z[:3], params.day_rpy_std * z[3:]


def rail_poses(swapped: bool | jax.Array = False) -> jax.Array:
    """(G, 6) rail grasp poses (position, rpy), goal 0 vertical, 1 horizontal; swapped (traceable
    bool) exchanges the positions."""
    pos = _f(RAIL_POSITIONS)
    pos = jnp.where(jnp.asarray(swapped), pos[::-1], pos)
    return jnp.concatenate([pos, _f(GRASP_RPY)], -1)


def _base_axis():
    info = tasks.scene_info(SCENE)
    arm = [a.name for a in info.robot.arms].index(ARM)
    return np.asarray(info.site_pos[info.robot.arms[arm].base_site])


def approach_points(goals: jax.Array, push: float, base_xy: ArrayLike) -> jax.Array:
    """(G, 3) approach points of the rails goals (G, 3) (goal g of type g): rail + its type's
    offset, pushed ``push`` further from the vertical axis through base_xy (2,)."""
    p = goals + _f(APPROACH_OFFSET).astype(goals.dtype)
    away = p[:, :2] - jnp.asarray(base_xy, goals.dtype)
    away = away / jnp.linalg.norm(away, axis=-1, keepdims=True)
    return p.at[:, :2].add(push * away)


def lift_point(start: jax.Array, way: jax.Array, fraction: float) -> jax.Array:
    """(3,) the shared first waypoint: fraction of the way from start (3,) toward the mean of the
    approach points way (G, 3)."""
    return start + fraction * (jnp.mean(way, axis=0) - start)


def handrail_sample(
    params: HandrailParams, key: jax.Array, day: int | jax.Array, swapped: bool | jax.Array = False
) -> TaskSample:
    """One trial's scene on recording day ``day`` () int (swapped: () bool): the day's start and
    wrist offsets plus the trial's, a target rail drawn uniformly. Traceable (vmap over keys)."""
    info = tasks.scene_info(SCENE)
    robot = info.robot
    a_idx = [a.name for a in robot.arms].index(ARM)
    home_pos = np.array([a.home_pos for a in robot.arms])
    home_quat = np.array([a.home_quat for a in robot.arms])
    home_rot = np.stack([tasks.scene_info(SCENE).site_rot[a.ee_site] for a in robot.arms])
    k_start, k_rpy, k_goal, k_noise = jax.random.split(key, 4)
    dtype = jnp.result_type(float)
    off, rpy_off = day_offsets(params, day)
    start = _f(START_POS) + off + params.start_std * jax.random.normal(k_start, (3,), dtype)
    start_rpy = _f(START_RPY) + rpy_off + params.trial_rpy_std * jax.random.normal(k_rpy, (3,), dtype)
    rails = rail_poses(swapped)
    G = rails.shape[0]
    ee_start = _f(home_pos).at[a_idx].set(start)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (G, 1, 3, 3))
    return TaskSample(
        goals=rails[:, :3],
        goal_frames=Frames(eye, rails[:, None, :3]),
        goal_index=jax.random.randint(k_goal, (), 0, G).astype(jnp.int32),
        arm=jnp.asarray(a_idx, jnp.int32),
        ee_start=ee_start,
        hold_pos=_f(home_pos),
        ee_quat=_f(home_quat),
        ee_rot=_f(home_rot),
        gripper=jnp.zeros(len(robot.arms), dtype),
        mocap_pos=jnp.zeros((0, 3), dtype),
        mocap_quat=jnp.zeros((0, 4), dtype),
        extras={
            "day": jnp.asarray(day, jnp.int32),
            "swapped": jnp.asarray(swapped, bool),
            "rails": rails,
            "start_rpy": start_rpy,
            "noise_key": k_noise,
        },
    )


def handrail_task(params: HandrailParams = HandrailParams(), days: tuple[int, ...] = (8, 9)) -> Task:
    """The handrail task (see the module docstring). days: the recording days ``Task.sample``
    draws from (uniformly; recordings by day use ``handrail_sample``). Conditions: "near"
    (within near_radius of the intended rail) and "grasp" (within grasp_radius); success = grasp
    held for hold_time; phases "approach" (start -> near), "homing" (near -> done)."""
    p = _check_params(params)
    days = tuple(int(d) for d in np.atleast_1d(np.asarray(days)))
    if not days or any(d < 0 or d >= p.n_days for d in days):
        raise ValueError(f"days: expected recording days in 0..{p.n_days - 1}, got {days!r}")
    robot = tasks.scene_info(SCENE).robot
    day_arr = np.asarray(days, np.int32)

    def sample(key):
        k_day, k = jax.random.split(key)
        day = jnp.asarray(day_arr)[jax.random.randint(k_day, (), 0, len(days))]
        return handrail_sample(p, k, day)

    def margins(sample, goal, ee, ee_rot):
        d = jnp.sqrt(jnp.sum((ee[sample.arm] - sample.goals[goal]) ** 2) + jnp.finfo(ee.dtype).tiny)
        return {"near": p.near_radius - d, "grasp": p.grasp_radius - d}

    return Task(
        name="handrail",
        scene=SCENE,
        n_goals=len(RAIL_TYPES),
        n_frames=1,
        n_arms=len(robot.arms),
        timeout=p.timeout,
        success_condition="grasp",
        hold_time=p.hold_time,
        phases=(("approach", "start", "near"), ("homing", "near", "done")),
        condition_names=("near", "grasp"),
        start_ik_iters=0,
        rot_weight=0.0,
        params={**p._asdict(), "days": days},
        sample=sample,
        margins=margins,
    )


def task_params(task: Task) -> HandrailParams:
    """The HandrailParams a handrail task was built with."""
    return HandrailParams(**{k: task.params[k] for k in HandrailParams._fields})


# ----------------------------------------------------------------------------- the operator


class ApproachState(NamedTuple):
    inner: ops.OperatorState
    phase: jax.Array  # () int32: 0 toward the lift point, 1 the approach point, 2 the rail
    way: jax.Array  # (G, 3) the approach points
    rails: jax.Array  # (G, 3)
    goal: jax.Array  # () int32 (``operators.true_goal``)
    hand: jax.Array  # (3,)
    correction: jax.Array  # (3,)


@static_dataclass
class ApproachOperator:
    """``operators.human`` through the lift point and the rail's approach point (module docstring). The same interface as ``operators.Human``: init(key, params, device, start, goals,
    goal_index, dt), update(state, OperatorObservation) -> (state, command); ``true_goal`` reads
    ``state.goal``. At the switch the inner operator's goals become the rails (its perceived goals
    keep their perception error) and its next bump is a primary one (it carries the aiming bias):
    it bumps from what it sees toward the rail after the wait in progress. In continuous mode (delay
    at most ``bump_threshold``: the paper's delay-free simulated environment) the switch replans the
    movement from the current command toward the rail at the next step, as an intention change of
    ``operators.human`` does (its second aiming error and via point; a pending mind change of the
    trial is overridden)."""

    max_delay_steps: int = ops.MAX_DELAY_STEPS
    push: float = 0.05
    switch_radius: float = 0.04
    base_xy: tuple = (0.0, 0.0)
    lift_fraction: float = 0.0

    @property
    def human(self) -> ops.Operator:
        return ops.human(self.max_delay_steps)

    def init(
        self,
        key: jax.Array,
        params: ops.OperatorParams,
        device: ops.DeviceParams,
        start: ArrayLike,
        goals: ArrayLike,
        goal_index: jax.Array,
        dt: float,
    ) -> ApproachState:
        goals = jnp.asarray(goals)
        way = approach_points(goals, self.push, np.asarray(self.base_xy))
        lift = self.lift_fraction > 0
        first = (
            jnp.broadcast_to(lift_point(jnp.asarray(start, way.dtype), way, self.lift_fraction), way.shape)
            if lift
            else way
        )
        inner = self.human.init(key, params, device, start, first, goal_index, dt)
        return ApproachState(
            inner,
            jnp.asarray(0 if lift else 1, jnp.int32),
            inner.goals - first + way,
            inner.goals - first + goals,
            inner.goal,
            inner.hand,
            inner.correction,
        )

    def update(self, state: ApproachState, obs: ops.OperatorObservation) -> tuple[ApproachState, jax.Array]:
        inner, cmd = self.human.update(state.inner, obs)
        seen_way = jnp.linalg.norm(inner.seen - inner.goals[inner.goal])
        switch = (state.phase < 2) & (seen_way < self.switch_radius)
        nxt = jnp.where(state.phase == 0, state.way, state.rails)
        # continuous mode: the switch replans at the next step from the current command toward the
        # rail (the intention-change stage of operators.human, its own aiming error and via point)
        replan = switch & ~inner.bump_mode
        inner = inner._replace(
            goals=jnp.where(switch, nxt, inner.goals),
            seen_goals=jnp.where(switch, inner.seen_goals - inner.goals + nxt, inner.seen_goals),
            primary=inner.primary | switch,
            change_pending=inner.change_pending | replan,
            change_time=jnp.where(replan, obs.time, inner.change_time),
            change_goal=jnp.where(replan, inner.goal, inner.change_goal).astype(jnp.int32),
        )
        phase = jnp.where(switch, state.phase + 1, state.phase).astype(jnp.int32)
        return ApproachState(inner, phase, state.way, state.rails, inner.goal, inner.hand, inner.correction), cmd


def approach_operator(params: HandrailParams, max_delay_steps: int = ops.MAX_DELAY_STEPS) -> ApproachOperator:
    """The handrail operator of the task's habits (push, switch radius, lift fraction; base axis of
    the right arm)."""
    p = _check_params(params)
    return ApproachOperator(
        int(_validate.positive_int("max_delay_steps", max_delay_steps)),
        float(p.singular_push),
        float(p.switch_radius),
        tuple(float(v) for v in _base_axis()[:2]),
        float(p.lift_fraction),
    )


# ----------------------------------------------------------------------------- the wrist


def hand_rpy(
    params: HandrailParams, sample: TaskSample, position: jax.Array, goal: int | jax.Array, index: jax.Array
) -> jax.Array:
    """The operator's wrist (3,) rpy at hand position (3,) while reaching for rail ``goal`` ()
    at sample ``index`` () int (the tracker noise of that sample), see the module docstring."""
    rails = sample.extras["rails"]
    grasp = rails[goal, 3:]
    d = jnp.sqrt(jnp.sum((position - rails[goal, :3]) ** 2) + jnp.finfo(position.dtype).tiny)
    s = jnp.clip(d / params.turn_distance, 0.0, 1.0)
    k = jax.random.fold_in(sample.extras["noise_key"], index)
    noise = params.wrist_noise * jax.random.normal(k, (3,), position.dtype)
    return tf.wrap_angle(grasp + (sample.extras["start_rpy"].astype(position.dtype) - grasp) * s + noise)


def hand_pose(
    params: HandrailParams, sample: TaskSample, position: jax.Array, goal: int | jax.Array, index: jax.Array
) -> jax.Array:
    """(6,) the hand pose: position (3,) and ``hand_rpy``."""
    return jnp.concatenate([position, hand_rpy(params, sample, position, goal, index)])


# ----------------------------------------------------------------------------- closed loop


def _select(c, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)


class IntentLoopState(NamedTuple):
    step: jax.Array
    inner: Any


def intent_predictor(classifier: Predictor, params: HandrailParams, sample: TaskSample, sample_every: int) -> Predictor:
    """A ``jaxtele.methods.intent`` classifier in the trial driver: every ``sample_every`` control steps it
    sees the hand pose (position + the operator's wrist); its belief is the committed rail with
    confidence 1 once it commits, uniform with confidence 0 before."""
    G = sample.goals.shape[0]

    def init():
        return IntentLoopState(jnp.zeros((), jnp.int32), classifier.init())

    def update(state, position):
        n = state.step // sample_every
        due = state.step % sample_every == 0
        pose = hand_pose(params, sample, position, sample.goal_index, n)
        new, _ = classifier.update(state.inner, pose)
        inner = _select(due, new, state.inner)
        label = inner.decision.label
        committed = label >= 0
        probs = jnp.where(
            committed,
            jax.nn.one_hot(jnp.maximum(label, 0), G, dtype=position.dtype),
            jnp.full((G,), 1.0 / G, position.dtype),
        )
        return IntentLoopState(state.step + 1, inner), Belief(probs, committed.astype(position.dtype))

    return Predictor(init, update)


def uniform_predictor(G: int) -> Predictor:
    """No prediction (recording runs): the uniform belief, confidence 0."""

    def update(state, position):
        return state, Belief(jnp.full((G,), 1.0 / G, position.dtype), jnp.zeros((), position.dtype))

    return Predictor(lambda: jnp.zeros(()), update)


def autonomous_assistant(speed: float, dt: float) -> Callable:
    """assistant(sample, operator_cmd, ee) -> (G, 3): for every rail the next point of a straight
    move from ee toward it at ``speed`` (the robot's autonomous completion)."""
    step = float(speed) * float(dt)

    def assistant(sample, operator_cmd, ee):
        d = sample.goals - ee
        n = jnp.sqrt(jnp.sum(d * d, -1, keepdims=True) + jnp.finfo(ee.dtype).tiny)
        return ee + d * jnp.minimum(1.0, step / n)

    return assistant


# ----------------------------------------------------------------------------- loop builders and recordings

METHODS = ("mean", "nn", "hmm", "amm")
"""The classifiers of ``jaxtele.methods.intent``: mean trajectory, nearest neighbour, one HMM per rail, the
Approach Manifold Method."""


def classifier(method: str, model: Any, sample: TaskSample) -> Predictor:
    """The ``jaxtele.methods.intent`` predictor of ``method`` from the fitted models (a NamedTuple or dict
    with one field per method) for the sample's rails (the AMM is object-centric: it reads the
    scene's rail poses)."""
    m = model[method] if isinstance(model, dict) else getattr(model, method)
    if method in ("mean", "nn"):
        return intent.template_predictor(m)
    if method == "hmm":
        return intent.hmm_predictor(m, objects=sample.extras["rails"][:, :3].astype(m.hmms.means.dtype))
    if method == "amm":
        rails = sample.extras["rails"].astype(m.mean.dtype)
        return Predictor(
            lambda: intent.amm_init(m, rails),
            lambda s, pose: intent.amm_update(m, rails, jnp.arange(rails.shape[0]), s, pose),
        )
    raise ValueError(f"method: expected one of {METHODS}, got {method!r}")


def make_arbiter(loop: trial.Loop, values: dict, soft: trial.Soft | None) -> arbitration.Arbiter:
    """Loop builder: alpha = ``arbiter.alpha`` (1: autonomous completion, 0: teleoperation) once the
    classifier has committed (confidence 1 >= 0.5)."""
    return arbitration.confidence_switch(values["arbiter.alpha"], 0.5)


def make_assistant(loop: trial.Loop, values: dict) -> Callable:
    """Loop builder: the robot's straight completion at the task's auto_speed."""
    return autonomous_assistant(task_params(loop.task).auto_speed, loop.control.dt)


class HandrailData(NamedTuple):
    """Recorded reaches: poses (N, T, 6) the hand pose every sample_dt, up to the grasp; lengths
    (N,); labels (N,) the rail reached for; objects (N, G, 6) the rails' poses; grasp_time (N,) s,
    the first time the hand was within grasp_radius of its rail (nan: never); success (N,) bool
    (grasp held); completion_time (N,) s; day (N,) int; swapped (N,) bool; sample_dt () s."""

    poses: np.ndarray
    lengths: np.ndarray
    labels: np.ndarray
    objects: np.ndarray
    grasp_time: np.ndarray
    success: np.ndarray
    completion_time: np.ndarray
    day: np.ndarray
    swapped: np.ndarray
    sample_dt: float


@functools.partial(jax.jit, static_argnames=("params",))
def _scenes(params, keys, days, swapped):
    return jax.vmap(lambda k, d, s: handrail_sample(params, k, d, s))(keys, days, swapped)


def scenes(task: Task, keys: jax.Array, days: ArrayLike, swapped: bool | ArrayLike = False) -> TaskSample:
    """TaskSamples (E,) of trial keys (E,) (the driver's scene key: each key's first split) on the
    given days (E,) or () and layout (swapped (E,) or ())."""
    keys = jnp.asarray(keys)
    E = keys.shape[0]
    days = jnp.broadcast_to(jnp.asarray(days, jnp.int32), (E,))
    sw = jnp.broadcast_to(jnp.asarray(swapped, bool), (E,))
    scene_keys = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
    return _scenes(task_params(task), scene_keys, days, sw)


@functools.partial(jax.jit, static_argnames=("params", "every"))
def _poses_of(params, samples, ee, grasp, goal, *, every):
    """Hand poses (E, T', 6) every ``every`` steps of the ee records (E, T, 3), and the first grasp
    step (E,) (-1: none) of the grasp conditions (E, T)."""
    sub = ee[:, ::every]
    idx = jnp.arange(sub.shape[1])
    poses = jax.vmap(lambda s, e, g: jax.vmap(lambda x, i: hand_pose(params, s, x, g, i))(e, idx))(samples, sub, goal)
    first = jnp.where(jnp.any(grasp, 1), jnp.argmax(grasp, 1), -1)
    return poses, first


def record(
    loop: trial.Loop,
    keys: jax.Array,
    samples: TaskSample,
    *,
    values: dict | None = None,
    sample_every: int = 10,
    batch_size: int = 250,
    progress: str | None = None,
) -> HandrailData:
    """Run the trials keys (E,) on samples (E,) (``scenes``) through the trial driver
    (``trial.run``) with values (default: the loop's base) and keep the hand poses every
    sample_every control steps up to the first grasp (inclusive). Returns HandrailData."""
    params = task_params(loop.task)
    every = _validate.positive_int("sample_every", sample_every)
    dt = float(loop.control.dt)

    def reduce(rec, smp, m):
        poses, first = _poses_of(params, smp, rec.ee, rec.conditions["grasp"], rec.true_goal[:, 0], every=every)
        return np.asarray(poses), np.asarray(first)

    m, (poses, first) = trial.run(
        loop, values or {}, keys, batch_size=batch_size, reduce=reduce, samples=samples, progress=progress
    )
    T = poses.shape[1]
    g_sample = np.where(first >= 0, -(-first // every), T - 1)
    lengths = np.minimum(g_sample + 1, T).astype(np.int32)
    ex = samples.extras
    return HandrailData(
        poses=poses,
        lengths=lengths,
        labels=np.asarray(samples.goal_index, np.int32),
        objects=np.asarray(ex["rails"]),
        grasp_time=np.where(first >= 0, first * dt, np.nan),
        success=np.asarray(m["success"], bool),
        completion_time=np.asarray(m["completion_time"]),
        day=np.asarray(ex["day"]),
        swapped=np.asarray(ex["swapped"]),
        sample_dt=every * dt,
    )
