"""The position loop: operator -> predictor -> assistant -> arbiter -> plant, as a chain of named stages.

The closed loop of reach, peg-in-hole, pointing and handrail (and of every ``jaxtele.sim.trial.Loop``
that names no loop of its own): ``position_loop(loop, sample, values, soft) -> ClosedLoop``
(``jaxtele.sim.closed_loop``) builds the operator, the predictor, the arbiter and the assistant from
the Loop's builders and the traced values, takes the plant ``PLANTS[loop.physics]``
(``jaxtele.sim.plants``) and chains the stages of one control step k (t_k = k dt):

1. ``observe``: every arm's end-effector pose; ee_k the active arm's position;
2. ``operate``: the operator sees ee_k (through its own delay buffer) and issues ``operator_cmd``
   (the device output, ``jaxtele.sim.operators``);
3. ``predict``: the predictor updates on ee_k and gives the belief over the G candidate goals
   (with ``observe_operator`` w, on (1 - w) ee_k + w the position the operator commanded at
   t_{k-1}: a diagnostic of what the prediction follows, ``remember_operator``);
4. ``assist``: the assistant gives an assistive command for every goal, ``assist (G, 3)``;
5. ``arbitrate``: ``command = (1 - alpha) operator_cmd + alpha assist`` (paper 000 eq 29,
   ``jaxtele.methods.arbitration``), its travel gate fed with ee_k;
6. ``actuate``: the active arm's end-effector target becomes ``command`` (the other arms keep
   ``sample.hold_pos``), and the plant advances one control period to ee_{k+1};
7. ``record``: the task's conditions (``jaxtele.sim.tasks``) on the poses at t_k with the goal the
   operator intends at t_k, and the step's ``TrialRecord`` row.

The variants are stages chosen when the loop is built, not branches of one body:

- peg-in-hole's pose tracks (``plants.pose_tracks``: the sample's per-step ``goal_offset``,
  ``hold_offset``, ``ee_quat_track`` / ``ee_rot_track``): ``tracks`` reads the step's row;
  ``operate_in_moving_frame`` (the operator sees the peg relative to the drifting slot and follows
  it) and ``assist_in_moving_frame`` (the assistance's task frame moves with it) replace
  ``operate`` / ``assist``; ``drifting_hold`` moves the other arm's target; ``actuate_pose``
  sends the target orientations too.
- joint-space blending (``task.blend == "joint"``, paper 001 eq 12 and Sec. III-C):
  ``arbitrate_joints`` and ``actuate_joints`` replace ``arbitrate`` / ``actuate``
  (``joint_blend_step``). The operator's joint command A_tel is the IK of operator_cmd continued
  from the operator's previous arm pose (an operator who mimics the robot), passed through the
  task's ``joint_input`` when it has one (the depth-camera skeleton and correspondence regression
  of ``jaxtele.sim.skeleton``); the assistive joint command A_assist is the IK of the predicted
  goal's assistive target seeded at the robot's current joints ("applying inverse kinematics to
  goal position with the current arm joint positions as seeds"); the robot gets
  A_r = (1 - alpha) A_tel + alpha A_assist (= alpha' A_tel + (1 - alpha') A_assist) as its joint
  command, clipped to the joint limits. The MJX plant sends it to its position actuators
  (rate-limited as the Cartesian path's IK solution); the kinematic plant lags in joint space with
  forward kinematics (``plants.joint_kinematic_plant``). IK settings are the control's (``n_iter``
  damped least-squares iterations per step, position-only for pointing).

A stage is ``stage(carry, x) -> (carry, x)``: carry the ``PositionCarry`` (the states), x a dict of
the step's values so far (``k``, ``t``, ``ee``, ``operator_cmd``, ``belief``, ...). The metrics are
``jaxtele.sim.metrics``' of the record (and with soft its soft metrics).

Soft trials (``jaxtele.sim.trial.Soft``): the arbiters' sigmoid switches and belief-weighted assist
come from the builders; with ``belief_gradient=False`` (the default for tuning) the gradient through
the belief's dependence on the observed path is cut (``cut_belief_gradient``; see
``jaxtele.engine.pipeline``).

``position_trial`` builds the same ClosedLoop from hand-built pieces (a Predictor, an Arbiter, an
assistant); ``run_trial`` scans it once (no driver: for tests and single trials).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.typing import ArrayLike, DTypeLike

from jaxtele.core import _validate
from jaxtele.methods import arbitration
from jaxtele.methods.predictors import Predictor
from jaxtele.sim import metrics as sim_metrics
from jaxtele.sim import operators as ops
from jaxtele.sim.closed_loop import ClosedLoop
from jaxtele.sim.plants import PLANTS, ControlParams, Plant, check_physics, pose_tracks
from jaxtele.sim.tasks import Task, TaskSample

if TYPE_CHECKING:  # annotations only: the trial driver imports this module
    from jaxtele.sim.trial import Loop, Soft

__all__ = [
    "TrialRecord",
    "PositionCarry",
    "position_loop",
    "position_trial",
    "run_trial",
    "goal_assistant",
    "operator_values",
    "parameter_defaults",
    "cut_belief_gradient",
    "joint_blend_step",
    "moved_sample",
    "observe",
    "tracks",
    "operate",
    "operate_in_moving_frame",
    "predict",
    "remember_operator",
    "assist",
    "assist_in_moving_frame",
    "arbitrate",
    "direct",
    "hold",
    "drifting_hold",
    "actuate",
    "actuate_pose",
    "arbitrate_joints",
    "actuate_joints",
    "record",
    "chain",
    "trial_metrics",
]


class TrialRecord(NamedTuple):
    """Per-step record of one trial, T control steps, G goals. Step k is at t_k = k dt.

    time (T,) s; dt () s; ee (T, 3) the active arm's end-effector position at t_k (seen by the
    operator, fed to the predictor); operator_cmd (T, 3) the device output; command (T, 3) the
    blended end-effector target; alpha (T,) the assistance level; probs (T, G) and confidence (T,)
    the belief; true_goal (T,) int32 the goal the operator intends at t_k; hand (T, 3) the
    operator's intended command before the device; correction (T, 3) the operator's visual
    correction u; conditions {name: (T,) bool} the task's conditions at t_k; margins
    {name: (T,) float} their signed margins (``Task.margins``; for the soft metrics).
    """

    time: jax.Array
    dt: jax.Array
    ee: jax.Array
    operator_cmd: jax.Array
    command: jax.Array
    alpha: jax.Array
    probs: jax.Array
    confidence: jax.Array
    true_goal: jax.Array
    hand: jax.Array
    correction: jax.Array
    conditions: Any
    margins: Any = None
    joints: Any = None
    joint_operator: Any = None
    joint_command: Any = None


class PositionCarry(NamedTuple):
    """The position loop's carry: the plant's, the operator's, the predictor's and the arbiter's
    states; with joint blending the joint input's state (None without one) and the operator's arm
    pose q_operator (nq,) (None otherwise); with ``observe_operator`` the position (3,) the operator
    commanded at the previous step (``remember_operator``; None otherwise)."""

    plant: Any
    operator: Any
    predictor: Any
    arbiter: Any
    joint_input: Any = None
    q_operator: Any = None
    operator_position: Any = None


# ----------------------------------------------------------------------------- pieces


def goal_assistant(sample: TaskSample, operator_cmd: jax.Array, ee: jax.Array) -> jax.Array:
    """Assistive target = the goal itself for every goal: (G, 3) (paper 001's assist, an IK
    solution at the goal, expressed as an end-effector position target)."""
    return sample.goals


def parameter_defaults(
    operator_params: ops.OperatorParams | None = None, device: ops.DeviceParams | None = None
) -> dict:
    """{"operator.<field>": float, "device.<field>": float} of the given (default) parameters."""
    op = ops.OperatorParams() if operator_params is None else operator_params
    dev = ops.ideal_device() if device is None else device
    return {
        **{f"operator.{k}": float(v) for k, v in zip(op._fields, op)},
        **{f"device.{k}": float(v) for k, v in zip(dev._fields, dev)},
    }


def operator_values(values: dict) -> tuple[ops.OperatorParams, ops.DeviceParams]:
    """(OperatorParams, DeviceParams) of a value dict with ``operator.*`` and ``device.*`` names."""
    op = ops.OperatorParams(**{f: values[f"operator.{f}"] for f in ops.OperatorParams._fields})
    dev = ops.DeviceParams(**{f: values[f"device.{f}"] for f in ops.DeviceParams._fields})
    return op, dev


def cut_belief_gradient(pred: Predictor, keep: bool | jax.Array = False) -> Predictor:
    """The predictor with the gradient through its observed positions cut; keep: a traced bool
    that switches the cut off at run time (the same values either way: a select of two equal
    positions), so both gradients come from one compiled program."""

    def update(state, position, *args):
        # the belief's sensitivity to the path is a near-switch (one position can flip it), which
        # compounded over hundreds of steps makes the full loop gradient explode: the gradient
        # keeps every direct path (parameters -> belief, alpha, command, path) and cuts this one
        cut = jax.lax.stop_gradient(position)
        # a select, not a product, so that an inf or NaN of the cut path does not leak through
        return pred.update(state, cut if keep is False else jnp.where(keep, position, cut), *args)

    return Predictor(pred.init, update)


def moved_sample(sample: TaskSample, offset: jax.Array) -> TaskSample:
    """The sample with its goals and goal frames translated by offset (3,) (a drifting holder)."""
    fr = sample.goal_frames
    return sample._replace(goals=sample.goals + offset, goal_frames=type(fr)(fr.A, fr.b + offset))


def joint_blend_step(
    plant: Plant,
    state: Any,
    hold: jax.Array,
    arm: jax.Array,
    operator_cmd: jax.Array,
    assist_target: jax.Array,
    q_operator: jax.Array,
    arbiter: arbitration.Arbiter,
    a_state: arbitration.ArbiterState,
    belief: jax.Array,
    ee: jax.Array,
    joint_input: Any = None,
    j_state: Any = None,
    dt: float | jax.Array | None = None,
    assist_cmds: jax.Array | None = None,
) -> tuple:
    """Paper 001's blend in joint space (eq 12, Sec. III-C), one control step.

    The operator's arm pose: the IK of operator_cmd (3,) continued from their previous pose
    q_operator (nq,) (an operator who mimics the robot, paper 001 Sec. III-A); their joint command
    A_tel is that pose, or ``joint_input.update``'s joint command from it when given (e.g. the
    skeleton regression of ``jaxtele.sim.skeleton``). The assistive joint command A_assist: the IK
    of assist_target (3,) (the predicted goal's assistive end-effector target) seeded at the
    robot's current joints, as the paper's. hold (A, 3): the other arms' targets. The arbiter
    blends them, (1 - alpha) A_tel + alpha A_assist (alpha = 1 - alpha' of paper 001), its travel
    gate fed with ee. Both IKs run as one vmapped solve. An arbiter with ``in_joints`` (a Cartesian
    one, ``arbitration.joint_arbiter``) acts through the plant's forward kinematics and IK on
    assist_cmds (G, 3), every goal's assistive target. Returns (a_state, j_state, alpha, q_pose
    (nq,) the operator's new pose, q_tel (nq,), q_cmd (nq,))."""
    seeds = jnp.stack([q_operator.astype(plant.joints(state).dtype), plant.joints(state)])
    targets = jnp.stack([hold.at[arm].set(operator_cmd), hold.at[arm].set(assist_target)])
    q_pose, q_assist = jax.vmap(plant.ik)(seeds, targets)
    q_tel = q_pose
    if joint_input is not None:
        xpos, xquat = plant.bodies(q_pose)
        j_state, q_tel = joint_input.update(j_state, xpos, xquat, q_pose, arm, dt)
    if arbiter.in_joints is not None:
        if plant.fk is None:
            raise ValueError("physics: the plant has no forward kinematics for a Cartesian arbiter in a joint blend")

        def ik(seed, x):
            # the other arms' targets are where the seed has them, so only the active arm moves
            return plant.ik(seed, plant.fk(seed).at[arm].set(x))

        # in the arbiter's dtype (the observed position's), whatever the kinematics' own
        kin = arbitration.JointKinematics(lambda q: plant.fk(q)[arm].astype(ee.dtype), ik, assist_cmds)
        arbiter = arbitration.joint_arbiter(arbiter, kin)
    G = belief.probs.shape[-1]
    # every goal's row is the chosen goal's joint command: the goal was chosen in Cartesian space
    a_state, q_cmd, alpha = arbiter.update(
        a_state, belief, q_tel, jnp.broadcast_to(q_assist, (G,) + q_assist.shape), position=ee
    )
    return a_state, j_state, alpha, q_pose, q_tel, q_cmd


# ----------------------------------------------------------------------------- stages
# Each returns stage(carry: PositionCarry, x: dict) -> (carry, x), x the step's values so far.


def observe(plant: Plant, arm: jax.Array, dtype: DTypeLike) -> Callable:
    """Every arm's end-effector pose (``ee_all`` (A, 3), ``rot_all`` (A, 3, 3)) and the active arm's
    position ``ee`` (3,)."""

    def stage(carry, x):
        ee_all, rot_all = plant.observe(carry.plant)
        ee_all, rot_all = ee_all.astype(dtype), rot_all.astype(dtype)
        return carry, {**x, "ee_all": ee_all, "rot_all": rot_all, "ee": ee_all[arm]}

    return stage


def tracks(pose: dict, dtype: DTypeLike) -> Callable:
    """The step's row of the sample's pose tracks {name: (T, ...)} (the last row beyond their end):
    ``pose`` {name: (...)}."""

    def stage(carry, x):
        k = x["k"]
        return carry, {
            **x,
            "pose": {name: tr[jnp.minimum(k, tr.shape[0] - 1)].astype(dtype) for name, tr in pose.items()},
        }

    return stage


def operate(operator: ops.Operator) -> Callable:
    """The operator sees ee at t and issues ``operator_cmd`` (3,)."""

    def stage(carry, x):
        op_state, cmd = operator.update(carry.operator, ops.OperatorObservation(x["t"], x["ee"]))
        return carry._replace(operator=op_state), {**x, "operator_cmd": cmd}

    return stage


def operate_in_moving_frame(operator: ops.Operator) -> Callable:
    """The operator sees the peg relative to the drifting slot (ee - goal_offset) and follows the
    slot with the right hand (operator_cmd + goal_offset; paper 000's task frame)."""

    def stage(carry, x):
        off = x["pose"]["goal_offset"]
        op_state, cmd = operator.update(carry.operator, ops.OperatorObservation(x["t"], x["ee"] - off))
        return carry._replace(operator=op_state), {**x, "operator_cmd": cmd + off}

    return stage


def predict(predictor: Predictor, observe_operator: ArrayLike | None = None) -> Callable:
    """The predictor updates on ee: ``belief`` (probs (G,), confidence ()). With observe_operator
    w () (may be traced) it updates on (1 - w) ee + w carry.operator_position instead (the
    operator's own commanded path at w = 1, ``remember_operator``); the loop is otherwise the same."""

    def stage(carry, x):
        seen = x["ee"]
        if observe_operator is not None:
            w = jnp.asarray(observe_operator, seen.dtype)
            seen = seen + w * (carry.operator_position - seen)
        p_state, belief = predictor.update(carry.predictor, seen)
        return carry._replace(predictor=p_state), {**x, "belief": belief}

    return stage


def remember_operator(plant: Plant, arm: ArrayLike, dtype: DTypeLike, joint: bool) -> Callable:
    """The position the operator commanded this step, kept for the next step's ``predict``
    (``operator_position`` (3,)): in a joint blend the forward kinematics of their joint command
    A_tel (after the joint input: what the robot would follow without assistance), else
    operator_cmd."""

    def stage(carry, x):
        if joint:
            position = plant.fk(x["joint_record"]["joint_operator"])[arm].astype(dtype)
        else:
            position = x["operator_cmd"].astype(dtype)
        return carry._replace(operator_position=position), x

    return stage


def assist(assistant: Callable, sample: TaskSample) -> Callable:
    """The assistive command of every goal: ``assist`` (G, 3)."""

    def stage(carry, x):
        return carry, {**x, "assist": assistant(sample, x["operator_cmd"], x["ee"])}

    return stage


def assist_in_moving_frame(assistant: Callable, sample: TaskSample) -> Callable:
    """``assist`` with the sample's goals and task frames moved by the step's goal_offset (the
    assistance's task frame is updated at each step, paper 000)."""

    def stage(carry, x):
        return carry, {
            **x,
            "assist": assistant(moved_sample(sample, x["pose"]["goal_offset"]), x["operator_cmd"], x["ee"]),
        }

    return stage


def arbitrate(arbiter: arbitration.Arbiter) -> Callable:
    """The arbiter blends operator_cmd and assist: ``command`` (3,), ``alpha`` ()."""

    def stage(carry, x):
        a_state, command, alpha = arbiter.update(
            carry.arbiter, x["belief"], x["operator_cmd"], x["assist"], position=x["ee"]
        )
        return carry._replace(arbiter=a_state), {**x, "command": command, "alpha": alpha}

    return stage


def direct(dtype: DTypeLike) -> Callable:
    """No assistance: the command is the operator's (``command`` (3,), ``alpha`` () = 0)."""

    def stage(carry, x):
        return carry, {**x, "command": x["operator_cmd"], "alpha": jnp.zeros((), dtype)}

    return stage


def hold(sample: TaskSample, dtype: DTypeLike) -> Callable:
    """Every arm's target (``targets`` (A, 3)): the active arm's is the command, the others hold
    ``sample.hold_pos``."""

    def stage(carry, x):
        return carry, {**x, "targets": sample.hold_pos.astype(dtype).at[sample.arm].set(x["command"])}

    return stage


def drifting_hold(sample: TaskSample, dtype: DTypeLike) -> Callable:
    """``hold`` with the other arms' targets moved by the step's hold_offset (a drifting hand)."""

    def stage(carry, x):
        held = sample.hold_pos.astype(dtype) + x["pose"]["hold_offset"]
        return carry, {**x, "targets": held.at[sample.arm].set(x["command"])}

    return stage


def actuate(plant: Plant) -> Callable:
    """The plant advances one control period toward the targets."""

    def stage(carry, x):
        return carry._replace(plant=plant.step(carry.plant, x["targets"])), x

    return stage


def actuate_pose(plant: Plant) -> Callable:
    """``actuate`` toward the step's target orientations too (ee_quat_track, ee_rot_track)."""

    def stage(carry, x):
        pose = x["pose"]
        return carry._replace(
            plant=plant.step_pose(carry.plant, x["targets"], pose["ee_quat_track"], pose["ee_rot_track"])
        ), x

    return stage


def arbitrate_joints(
    plant: Plant,
    sample: TaskSample,
    arbiter: arbitration.Arbiter,
    joint_input: Any,
    dt: float | jax.Array,
    dtype: DTypeLike,
    smooth_select: bool,
) -> Callable:
    """Paper 001's blend of joint commands (``joint_blend_step``): the assisted goal's target (the
    most probable goal's, or with smooth_select the belief-weighted mean), ``q_command`` (nq,), the
    Cartesian ``command`` (3,) that alpha blends, ``alpha`` and the record's joint rows. With an
    arbiter that acts in Cartesian space (``in_joints``) among the loop's, ``command`` is the end
    effector where q_command puts the arm (forward kinematics), in every group of the loop."""

    def stage(carry, x):
        target = arbitration.select_assist(x["belief"].probs, x["assist"], smooth=smooth_select)
        a_state, j_state, alpha, q_op, q_tel, q_cmd = joint_blend_step(
            plant,
            carry.plant,
            sample.hold_pos.astype(dtype),
            sample.arm,
            x["operator_cmd"],
            target,
            carry.q_operator,
            arbiter,
            carry.arbiter,
            x["belief"],
            x["ee"],
            joint_input,
            carry.joint_input,
            dt,
            x["assist"],
        )
        if arbiter.in_joints is None:
            command = arbitration.blend(x["operator_cmd"], target, alpha)
        else:
            command = plant.fk(q_cmd)[sample.arm].astype(dtype)
        joint_rec = {
            "joints": plant.joints(carry.plant).astype(dtype),
            "joint_operator": q_tel.astype(dtype),
            "joint_command": q_cmd.astype(dtype),
        }
        return (
            carry._replace(arbiter=a_state, joint_input=j_state, q_operator=q_op),
            {
                **x,
                "command": command,
                "alpha": alpha,
                "q_command": q_cmd,
                "joint_record": joint_rec,
            },
        )

    return stage


def actuate_joints(plant: Plant) -> Callable:
    """The plant advances one control period toward the joint command q_command."""

    def stage(carry, x):
        return carry._replace(plant=plant.step_joints(carry.plant, x["q_command"])), x

    return stage


def record(task: Task, sample: TaskSample, dtype: DTypeLike) -> Callable:
    """The task's conditions and margins on the poses at t with the goal the operator intends at t,
    and the step's ``record`` (a TrialRecord row; its dt is set once, by the loop's finish)."""

    def stage(carry, x):
        goal = ops.true_goal(carry.operator)
        margins = task.margins(sample, goal, x["ee_all"], x["rot_all"])
        conds = {name: m >= 0 for name, m in margins.items()}
        belief = x["belief"]
        rec = TrialRecord(
            time=x["t"],
            dt=None,
            ee=x["ee"],
            operator_cmd=x["operator_cmd"],
            command=x["command"],
            alpha=jnp.asarray(x["alpha"], dtype),
            probs=belief.probs,
            confidence=belief.confidence,
            true_goal=goal,
            hand=carry.operator.hand,
            correction=carry.operator.correction,
            conditions=conds,
            margins=margins,
            **x.get("joint_record", {}),
        )
        return carry, {**x, "record": rec}

    return stage


# ----------------------------------------------------------------------------- the loop


def chain(stages: Sequence[Callable], dt: jax.Array, out: str = "record") -> Callable:
    """The step of a chain of stages: step(carry, k () int32) -> (carry, x[out]), the stages run in
    order on x = {"k": k, "t": k dt} (dt () of the loop's dtype, which t takes)."""

    def step(carry, k):
        x = {"k": k, "t": k.astype(dt.dtype) * dt}
        for stage in stages:
            carry, x = stage(carry, x)
        return carry, x[out]

    return step


def trial_metrics(task: Task, temperature: float | jax.Array | None = None) -> Callable:
    """metrics(record) -> {name: ()} of a TrialRecord: ``jaxtele.sim.metrics.compute`` with the task's
    metric spec, and with a temperature (soft trials) its soft metrics too."""

    def metrics(rec):
        m = sim_metrics.compute(rec, task.metric_spec)
        if temperature is not None:
            m.update(sim_metrics.soft(rec, task.metric_spec, temperature=temperature))
        return m

    return metrics


def position_trial(
    sample: TaskSample,
    operator_params: ops.OperatorParams,
    device: ops.DeviceParams,
    predictor: Predictor,
    arbiter: arbitration.Arbiter,
    assistant: Callable,
    control: ControlParams = ControlParams(),
    *,
    task: Task,
    physics: str = "kinematic",
    operator: ops.Operator | None = None,
    smooth_select: bool = False,
    temperature: float | jax.Array | None = None,
    observe_operator: ArrayLike | None = None,
) -> ClosedLoop:
    """The position loop of one trial from its pieces (see the module docstring): sample: the
    task's sample; operator_params: OperatorParams; device: DeviceParams; predictor: Predictor
    built for this sample; arbiter: Arbiter; assistant: (sample, operator_cmd (3,), ee (3,)) ->
    (G, 3); control: ControlParams; task, physics (a key of ``PLANTS``), operator (default
    ``operators.human()``): static; smooth_select (static): with joint blending, the assisted goal
    is the belief-weighted mean of the assistive targets (soft trials) instead of the most probable
    one's; temperature: None, or the soft metrics' temperature (their metrics added);
    observe_operator: None, or the weight w () (may be traced) of the operator's commanded path in
    the positions the predictor sees (``predict``, ``remember_operator``).

    init(key) takes the operator's key; with ``task.blend == "joint"`` the task's ``joint_input``
    (if any) draws its randomness from ``fold_in(key, 1)`` (the operator's own draws are
    unchanged). The record is a ``TrialRecord``."""
    operator = ops.human() if operator is None else operator
    dtype = jnp.result_type(sample.goals.dtype, float)
    dt = jnp.asarray(control.dt, dtype)
    plant = PLANTS[check_physics(physics)](task, sample, control, dtype)
    joint = task.blend == "joint"
    joint_input = task.joint_input
    pose = pose_tracks(sample)
    if pose and joint:
        raise ValueError("task: per-step pose tracks (peg-in-hole's wrist / hand_drift) need blend='cartesian'")
    if "ee_quat_track" in pose and plant.step_pose is None:
        raise ValueError(f"physics: the {physics!r} plant cannot take target orientations")
    if joint and plant.step_joints is None:
        raise ValueError(f"physics: the {physics!r} plant has no joint space for blend='joint'")
    if observe_operator is not None and joint and plant.fk is None:
        raise ValueError(f"observe_operator: the {physics!r} plant has no forward kinematics for A_tel")

    moving = "goal_offset" in pose
    stages = [observe(plant, sample.arm, dtype)]
    if pose:
        stages.append(tracks(pose, dtype))
    stages += [
        operate_in_moving_frame(operator) if moving else operate(operator),
        predict(predictor, observe_operator),
        assist_in_moving_frame(assistant, sample) if moving else assist(assistant, sample),
    ]
    if joint:
        stages += [
            arbitrate_joints(plant, sample, arbiter, joint_input, dt, dtype, smooth_select),
            actuate_joints(plant),
        ]
    else:
        stages += [
            arbitrate(arbiter),
            drifting_hold(sample, dtype) if "hold_offset" in pose else hold(sample, dtype),
            actuate_pose(plant) if "ee_quat_track" in pose else actuate(plant),
        ]
    if observe_operator is not None:
        stages.append(remember_operator(plant, sample.arm, dtype, joint))
    stages.append(record(task, sample, dtype))

    def init(key):
        ee0 = plant.observe(plant.state)[0][sample.arm].astype(dtype)
        return PositionCarry(
            plant.state,
            operator.init(key, operator_params, device, ee0, sample.goals, sample.goal_index, dt),
            predictor.init(),
            arbiter.init(ee0),
            joint_input.init(jax.random.fold_in(key, 1), dtype) if joint_input is not None else None,
            plant.joints(plant.state) if joint else None,
            ee0 if observe_operator is not None else None,
        )

    def finish(records):
        return records._replace(dt=dt)

    return ClosedLoop(init, chain(stages, dt), trial_metrics(task, temperature), finish)


def position_loop(loop: Loop, sample: TaskSample, values: dict, soft: Soft | None) -> ClosedLoop:
    """The position loop of a ``jaxtele.sim.trial.Loop`` (its default ``build``): the operator and
    device of the ``operator.*`` / ``device.*`` values, the Loop's predictor, arbiter and assistant
    built from the values (with soft, the belief gradient cut unless ``soft.belief_gradient``), a
    joint input with traced parameters given its values, the value ``predictor.observe_operator``
    where the loop has one (``predict``), ``position_trial``."""
    for name in ("make_predictor", "make_arbiter", "make_assistant"):
        if not callable(getattr(loop, name)):
            raise ValueError(f"loop.{name}: expected the position loop's builder, got {getattr(loop, name)!r}")
    op, device = operator_values(values)
    pred = loop.make_predictor(loop, sample, values, soft)
    if soft is not None and not _validate.is_concrete(soft.belief_gradient):
        pred = cut_belief_gradient(pred, keep=soft.belief_gradient)  # traced (inside the caller's jit)
    elif soft is not None and not soft.belief_gradient:
        pred = cut_belief_gradient(pred)
    task = loop.task
    if hasattr(task.joint_input, "with_values"):
        # a joint input stage with traced parameters (the skeleton's variances, jaxtele.sim.skeleton)
        task = dataclasses.replace(task, joint_input=task.joint_input.with_values(values))
    return position_trial(
        sample,
        op,
        device,
        pred,
        loop.make_arbiter(loop, values, soft),
        loop.make_assistant(loop, values),
        loop.control,
        task=task,
        physics=loop.physics,
        operator=loop.operator,
        smooth_select=soft is not None,
        temperature=None if soft is None else soft.temperature,
        observe_operator=values.get("predictor.observe_operator"),
    )


def run_trial(key: jax.Array, sample: TaskSample, *pieces: Any, n_steps: int, **options: Any) -> TrialRecord:
    """One position-loop trial of ``n_steps`` steps from the operator's key: ``pieces`` and ``options``
    are ``position_trial``'s after the sample (no validation, see ``jaxtele.sim.trial.run_trials``).
    Returns its TrialRecord."""
    cl = position_trial(sample, *pieces, **options)
    _, rec = lax.scan(cl.step, cl.init(key), jnp.arange(n_steps))
    return cl.finish(rec)
