"""Closed-loop trials: operator -> predictor -> arbiter -> controller -> physics, thousands at once.

This module is jaxtele's one trial driver: every closed-loop trial of the project (experiments,
sweeps, tuning, the demo, benchmarks, demonstrations) runs through ``evaluate`` (one jitted vmap)
and ``run`` (the same, in padded chunks: ``map_chunks`` is the one chunker).

One trial
---------
``run_trial(key, sample, operator_params, device, predictor, arbiter, assistant, control, ...)
-> TrialRecord``: a ``lax.scan`` over control steps with the plant, the operator, the predictor and
the arbiter states in the carry. Per control step k (t_k = k dt):

1. the operator sees the active arm's end-effector position ee_k (through its own delay buffer)
   and issues ``operator_cmd`` (the device output, ``jaxtele.sim.operators``);
2. the predictor updates on ee_k and gives the belief over the G candidate goals;
3. the assistant gives an assistive command for every goal, ``assist_cmds (G, 3)``;
4. the arbiter blends: ``command = (1 - alpha) operator_cmd + alpha assist`` (paper 000 eq 29,
   ``jaxtele.arbitration``), its travel gate fed with ee_k;
5. the active arm's end-effector target becomes ``command`` (the other arms keep
   ``sample.hold_pos``), and the plant advances one control period to ee_{k+1}.
The task's conditions (``jaxtele.sim.tasks``) are evaluated on the poses at t_k with the goal the
operator intends at t_k.

Joint-space blending (``task.blend == "joint"``, paper 001 eq 12 and Sec. III-C; the default
"cartesian" is the loop above, unchanged): steps 4-5 become ``joint_blend_step``. The operator's
joint command A_tel is the IK of operator_cmd continued from the operator's previous arm pose (an
operator who mimics the robot), passed through the task's ``joint_input`` when it has one (the
depth-camera skeleton and correspondence regression of ``jaxtele.sim.skeleton``); the assistive
joint command A_assist is the IK of the predicted goal's assistive target seeded at the robot's
current joints ("applying inverse kinematics to goal position with the current arm joint positions
as seeds"); the robot gets A_r = (1 - alpha) A_tel + alpha A_assist (= alpha' A_tel + (1 - alpha')
A_assist) as its joint command, clipped to the joint limits. The MJX plant sends it to its
position actuators (rate-limited as the Cartesian path's IK solution); the kinematic plant lags in
joint space with forward kinematics (``joint_kinematic_plant``). IK settings are the control's
(``n_iter`` damped least-squares iterations per step, position-only for pointing).

Plants (``PLANTS``, one interface: ``plant(task, sample, control, dtype) -> Plant(state, observe,
step)``)
-------------------------------------------------------------------------------------------------
``"mjx"``: the full robot. ``jaxtele.sim.control.control_step``: damped least-squares IK
(``n_iter`` iterations per step), joint targets rate-limited to the data-sheet speeds, position
actuators, ``n_substeps`` MJX steps (50 Hz control over 500 Hz physics). Positions are read from
the MJX data after the period (computed at its last substep, 2 ms before its end). Use it for
results that depend on the robot: reachability, joint limits and speeds, orientation, tracking lag.
Compiling it takes tens of seconds on a CPU and it costs ``n_substeps`` physics steps per control
step.

``"kinematic"``: no MJX. Every end effector follows its target through a first-order lag,
ee_{k+1} = ee_k + (1 - exp(-dt / lag_time)) (target_k - ee_k), orientations are the targets
(``sample.ee_rot``). Cheap, compiles in seconds, differentiable end to end: for large parameter
sweeps, CI, gradient tuning of alpha/beta and for demonstrations. It ignores reachability, joint
limits and speeds, so confirm conclusions with ``mjx``.

The driver
----------
A ``Loop`` is the static part of a batch of trials: the task, the plant, the number of steps, the
control settings, the operator, the fitted model and three builders,

    make_predictor(loop, sample, values, soft) -> Predictor      (runs inside vmap: traced goals)
    make_arbiter(loop, values, soft) -> Arbiter
    make_assistant(loop) -> assistant(sample, operator_cmd (3,), ee (3,)) -> (G, 3)

and ``base``, the default value of every traced parameter, named ``table.key``: ``operator.*``
(``OperatorParams`` fields), ``device.*`` (``DeviceParams`` fields) and whatever the builders read
(``arbiter.alpha``, ``predictor.beta``, ...). A Loop hashes by value (``jaxtele.static``): rebuilt
from the same settings and model arrays it reuses the compiled trials.

    evaluate(loop, values {name: (E,) or ()}, keys (E,), soft=None) -> metrics {name: (E,)}

runs evaluation e = trial ``keys[e]`` at the parameter values ``values[name][e]``: it splits the key
into the scene's and the operator's, samples the scene, builds operator, predictor, arbiter and
assistant from the values, runs the trial and computes its metrics (``jaxtele.sim.metrics``), all
in one jitted vmap whose values are traced (any set of points, one compilation; differentiable in
the values with ``soft``). The groups of an experiment (direct / assisted, the alphas of Fig. 7,
none / sigmoid / step) are value dicts evaluated on the same keys, so they share their trials (the
same scenes and the same operator noise) by construction. ``trial_keys(key, start, n)`` gives the
keys of a trial stream: trial i is ``fold_in(key, i)`` whatever the batch size.

``run_trials(key, task, operator_params, predictor_fn, arbiter, n_trials, ...)`` is the front for
hand-built pieces (a predictor function of the sample, an arbiter object): it wraps them into a
Loop and calls ``run``. Reuse the same predictor_fn, arbiter and assistant objects to reuse the
compiled function (a fresh lambda compiles again).

Soft trials (``Soft(sharpness, gamma, temperature, belief_gradient)``): where the loop decides
hard, a smooth stand-in (the arbiters' sigmoid switches and belief-weighted assist, soft-DTW, the
soft metrics of ``jaxtele.sim.metrics.soft``). With ``belief_gradient=False`` (the default for
tuning) the gradient through the belief's dependence on the observed path is cut (a
``stop_gradient`` on the positions the predictor sees; see ``jaxtele.pipeline``).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from tqdm import tqdm

from jaxtele import _validate as V
from jaxtele import arbitration
from jaxtele.predictors import Predictor
from jaxtele.sim import control as ctl
from jaxtele.sim import metrics as sim_metrics
from jaxtele.sim import operators as ops
from jaxtele.sim import robots
from jaxtele.sim.tasks import Task, TaskSample
from jaxtele.static import FrozenMap, static_dataclass

__all__ = ["ControlParams", "TrialRecord", "Soft", "Loop", "Plant", "PLANTS", "PHYSICS", "run_trial",
           "evaluate", "run", "map_chunks", "trial_keys", "run_trials", "goal_assistant",
           "operator_values", "parameter_defaults", "check_physics_timestep", "check_physics", "full_values",
           "evaluate_traced", "compiled_loops", "kinematic_plant", "mjx_plant", "joint_kinematic_plant",
           "joint_blend_step", "pose_tracks", "moved_sample", "POSE_TRACKS"]


class ControlParams(NamedTuple):
    """Control settings (static: hashable floats and ints).

    dt: 0.02 s control period (50 Hz); n_substeps: 10 physics steps per period (MJX; the scene's
    timestep of 2 ms times n_substeps must equal dt); n_iter: 3 IK iterations per step; damping:
    0.05 IK damping; rot_weight: None (the task's, ``Task.rot_weight``) or the IK's orientation
    weight [m/rad]; max_step: 0.5 rad, IK step cap; lag_time: 0.08 s, the first-order lag of the
    kinematic physics (about the MJX UR3's end-effector tracking lag, see the tests).
    """
    dt: float = 0.02
    n_substeps: int = 10
    n_iter: int = 3
    damping: float = 0.05
    rot_weight: Optional[float] = None
    max_step: float = 0.5
    lag_time: float = 0.08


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


class Soft(NamedTuple):
    """Smoothing of soft trials: sharpness of the arbiters' sigmoid switches (1/unit of the switched
    quantity), gamma of the predictor's soft-DTW (m^2), temperature of the soft success margin (m);
    belief_gradient: differentiate through the belief's dependence on the observed path too (a
    bool; inside a caller's jit it may be a traced bool, e.g. to compare both gradients with one
    compiled program: ``evaluate_traced`` and ``jaxtele.pipeline.cost``, not the jitted ``evaluate``)."""
    sharpness: float = 50.0
    gamma: float = 1e-3
    temperature: float = 0.005
    belief_gradient: bool = False


# ----------------------------------------------------------------------------- assistants

def goal_assistant(sample: TaskSample, operator_cmd, ee):
    """Assistive target = the goal itself for every goal: (G, 3) (paper 001's assist, an IK
    solution at the goal, expressed as an end-effector position target)."""
    return sample.goals


# ----------------------------------------------------------------------------- plants

class Plant(NamedTuple):
    """state: the plant's initial state; observe(state) -> (ee (A, 3), rot (A, 3, 3)) of every arm;
    step(state, targets (A, 3)) -> state after one control period.

    Joint blending (``Task.blend == "joint"``) needs the joint-space part too (None otherwise):
    joints(state) -> qpos (nq,); ik(q_seed (nq,), targets (A, 3)) -> qpos (nq,), the IK of the
    end-effector targets from the seed (the control step's IK: ``control.n_iter`` damped
    least-squares iterations); bodies(qpos) -> (xpos (nbody, 3), xquat (nbody, 4)) body poses;
    step_joints(state, qpos (nq,)) -> state after one control period toward the joint command
    (clipped to the joint limits).

    A task whose sample carries an orientation track (``jaxtele.sim.orientation``, peg-in-hole's
    ``wrist`` option) needs step_pose(state, targets (A, 3), quats (A, 4), rots (A, 3, 3)) -> state:
    the step toward those target orientations too (None otherwise).

    parts: None, or {name: function} of the further operations a loop of another family reads
    (its entries document them)."""
    state: Any
    observe: Callable
    step: Callable
    joints: Optional[Callable] = None
    ik: Optional[Callable] = None
    bodies: Optional[Callable] = None
    step_joints: Optional[Callable] = None
    step_pose: Optional[Callable] = None
    parts: Any = None


def kinematic_plant(task: Task, sample: TaskSample, control, dtype) -> Plant:
    """First-order lag of every end effector toward its target (see the module docstring); with
    joint blending, the same lag in joint space: q_{k+1} = q_k + g (q_cmd - q_k), positions by
    forward kinematics (``joint_kinematic_plant``)."""
    if task.blend == "joint":
        return joint_kinematic_plant(task, sample, control, dtype)
    gain = 1.0 - math.exp(-control.dt / control.lag_time)
    rot = sample.ee_rot.astype(dtype)
    if "ee_rot_track" in pose_tracks(sample):
        # orientations are the commanded ones at once (the lag acts on positions only)
        def step_pose(s, targets, quats, rots):
            return s[0] + gain * (targets - s[0]), rots.astype(dtype)

        return Plant((sample.ee_start.astype(dtype), rot), lambda s: s,
                     lambda s, targets: (s[0] + gain * (targets - s[0]), s[1]), step_pose=step_pose)
    return Plant(sample.ee_start.astype(dtype), lambda ee: (ee, rot), lambda ee, targets: ee + gain * (targets - ee))


def _joint_parts(task: Task, sample: TaskSample, control, mjx_model, robot, data):
    """joints / ik / bodies of a plant on the scene's kinematics (``Plant``)."""
    mjx = robots.mjx_module()
    rot_weight = task.rot_weight if control.rot_weight is None else control.rot_weight
    ddt = data.qpos.dtype

    def ik(q_seed, targets):
        return ctl.solve_ik(mjx_model, q_seed.astype(ddt), robot.arms, targets.astype(ddt),
                            sample.ee_quat.astype(ddt), n_iter=control.n_iter, damping=control.damping,
                            rot_weight=rot_weight, max_step=control.max_step, data=data)

    def bodies(q):
        d = mjx.kinematics(mjx_model, data.replace(qpos=q.astype(ddt)))
        return d.xpos, d.xquat

    return dict(joints=lambda d: d.qpos, ik=ik, bodies=bodies)


def _clip_joints(robot, q):
    for arm in robot.arms:
        idx = np.asarray(arm.qpos_idx)
        q = q.at[idx].set(jnp.clip(q[idx], np.asarray(arm.lo, q.dtype), np.asarray(arm.hi, q.dtype)))
    return q


def joint_kinematic_plant(task: Task, sample: TaskSample, control, dtype) -> Plant:
    """The kinematic plant of joint blending: no dynamics, every joint follows its command through
    the first-order lag of ``control.lag_time``; end-effector poses by MJX forward kinematics.
    Its state is the model's kinematics data (qpos in it); it starts at the robot's home pose
    (or the IK of ``sample.ee_start`` as the MJX plant does)."""
    mjx = robots.mjx_module()
    _, mjx_model, robot = robots.load_scene(task.scene)
    d = robots.home_data(mjx_model, robot)
    ddt = d.qpos.dtype
    q = d.qpos
    if task.start_ik_iters:
        q = ctl.solve_ik(mjx_model, q, robot.arms, sample.ee_start.astype(ddt), sample.ee_quat.astype(ddt),
                         n_iter=task.start_ik_iters)
    if mjx_model.nmocap:
        d = d.replace(mocap_pos=sample.mocap_pos.astype(ddt), mocap_quat=sample.mocap_quat.astype(ddt))
    d = mjx.kinematics(mjx_model, d.replace(qpos=q))
    gain = 1.0 - math.exp(-control.dt / control.lag_time)
    sites = np.array([a.ee_site for a in robot.arms])
    parts = _joint_parts(task, sample, control, mjx_model, robot, d)

    def observe(d):
        return d.site_xpos[sites], d.site_xmat[sites].reshape(len(sites), 3, 3)

    def step_joints(d, q_cmd):
        q = d.qpos + gain * (_clip_joints(robot, q_cmd.astype(ddt)) - d.qpos)
        return mjx.kinematics(mjx_model, d.replace(qpos=q))

    def step(d, targets):
        return step_joints(d, parts["ik"](d.qpos, targets))

    return Plant(d, observe, step, step_joints=step_joints, **parts)


def mjx_plant(task: Task, sample: TaskSample, control, dtype) -> Plant:
    """The MJX robot of the task's scene under IK control (see the module docstring)."""
    mjx = robots.mjx_module()
    _, mjx_model, robot = robots.load_scene(task.scene)
    rot_weight = task.rot_weight if control.rot_weight is None else control.rot_weight
    d = robots.home_data(mjx_model, robot)
    q = d.qpos
    ddt = q.dtype
    if task.start_ik_iters:
        q = ctl.solve_ik(mjx_model, q, robot.arms, sample.ee_start.astype(ddt), sample.ee_quat.astype(ddt),
                         n_iter=task.start_ik_iters)
    ctrl = d.ctrl
    for arm in robot.arms:
        ctrl = ctrl.at[np.asarray(arm.actuator_idx)].set(q[np.asarray(arm.qpos_idx)])
    ctrl = ctl.gripper_ctrl(ctrl, robot.arms, sample.gripper.astype(ddt))
    d = d.replace(qpos=q, ctrl=ctrl)
    if mjx_model.nmocap:
        d = d.replace(mocap_pos=sample.mocap_pos.astype(ddt), mocap_quat=sample.mocap_quat.astype(ddt))
    d = mjx.kinematics(mjx_model, d)
    sites = np.array([a.ee_site for a in robot.arms])

    def observe(d):
        return d.site_xpos[sites], d.site_xmat[sites].reshape(len(sites), 3, 3)

    def step_pose(d, targets, quats, rots=None):
        return ctl.control_step(mjx_model, robot, d, targets.astype(ddt), quats.astype(ddt),
                                sample.gripper.astype(ddt), n_substeps=control.n_substeps,
                                n_iter=control.n_iter, damping=control.damping, rot_weight=rot_weight,
                                max_step=control.max_step)

    def step(d, targets):
        return step_pose(d, targets, sample.ee_quat)

    def step_joints(d, q_cmd):
        return ctl.joint_control_step(mjx_model, robot, d, _clip_joints(robot, q_cmd.astype(ddt)),
                                      sample.gripper.astype(ddt), n_substeps=control.n_substeps)

    return Plant(d, observe, step, step_joints=step_joints, step_pose=step_pose,
                 **_joint_parts(task, sample, control, mjx_model, robot, d))


PLANTS = {"mjx": mjx_plant, "kinematic": kinematic_plant}
PHYSICS = tuple(PLANTS)


def check_physics(physics) -> str:
    if physics not in PLANTS:
        raise ValueError(f"physics: expected one of {PHYSICS}, got {physics!r}")
    return physics


def check_physics_timestep(task: Task, physics: str, control) -> None:
    """MJX: the control period must be n_substeps times the scene's timestep."""
    if physics != "mjx":
        return
    mj_model = robots.load_scene(task.scene)[0]  # loaded (and cached) here, outside any jit trace
    physics_dt = control.n_substeps * float(mj_model.opt.timestep)
    if not math.isclose(physics_dt, control.dt, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"control.dt: expected n_substeps * timestep = {control.n_substeps} * "
                         f"{mj_model.opt.timestep} = {physics_dt} s for MJX physics, got {control.dt}")


# ----------------------------------------------------------------------------- one trial

POSE_TRACKS = ("ee_quat_track", "ee_rot_track", "hold_offset", "goal_offset")


def pose_tracks(sample: TaskSample) -> dict:
    """{name: (T, ...)} the per-step pose tracks the sample carries (``POSE_TRACKS`` found in its
    extras; see ``jaxtele.sim.tasks.peg_in_hole``'s options); {} for every task without them."""
    ex = sample.extras if isinstance(sample.extras, dict) else {}
    return {name: ex[name] for name in POSE_TRACKS if name in ex}


def moved_sample(sample: TaskSample, offset) -> TaskSample:
    """The sample with its goals and goal frames translated by offset (3,) (a drifting holder)."""
    fr = sample.goal_frames
    return sample._replace(goals=sample.goals + offset, goal_frames=type(fr)(fr.A, fr.b + offset))


def joint_blend_step(plant: Plant, state, hold, arm, operator_cmd, assist_target, q_operator, arbiter, a_state,
                     belief, ee, joint_input=None, j_state=None, dt=None):
    """Paper 001's blend in joint space (eq 12, Sec. III-C), one control step.

    The operator's arm pose: the IK of operator_cmd (3,) continued from their previous pose
    q_operator (nq,) (an operator who mimics the robot, paper 001 Sec. III-A); their joint command
    A_tel is that pose, or ``joint_input.update``'s joint command from it when given (e.g. the
    skeleton regression of ``jaxtele.sim.skeleton``). The assistive joint command A_assist: the IK
    of assist_target (3,) (the predicted goal's assistive end-effector target) seeded at the
    robot's current joints, as the paper's. hold (A, 3): the other arms' targets. The arbiter
    blends them, (1 - alpha) A_tel + alpha A_assist (alpha = 1 - alpha' of paper 001), its travel
    gate fed with ee. Both IKs run as one vmapped solve. Returns (a_state, j_state, alpha,
    q_pose (nq,) the operator's new pose, q_tel (nq,), q_cmd (nq,))."""
    seeds = jnp.stack([q_operator.astype(plant.joints(state).dtype), plant.joints(state)])
    targets = jnp.stack([hold.at[arm].set(operator_cmd), hold.at[arm].set(assist_target)])
    q_pose, q_assist = jax.vmap(plant.ik)(seeds, targets)
    q_tel = q_pose
    if joint_input is not None:
        xpos, xquat = plant.bodies(q_pose)
        j_state, q_tel = joint_input.update(j_state, xpos, xquat, q_pose, arm, dt)
    G = belief.probs.shape[-1]
    # every goal's row is the chosen goal's joint command: the goal was chosen in Cartesian space
    a_state, q_cmd, alpha = arbiter.update(a_state, belief, q_tel, jnp.broadcast_to(q_assist, (G,) + q_assist.shape),
                                           position=ee)
    return a_state, j_state, alpha, q_pose, q_tel, q_cmd


def run_trial(key, sample: TaskSample, operator_params, device, predictor, arbiter, assistant,
              control: ControlParams = ControlParams(), *, task: Task, n_steps: int,
              physics: str = "kinematic", operator=None, smooth_select: bool = False) -> TrialRecord:
    """One closed-loop trial (see the module docstring); no validation (see ``run_trials``).

    key: the operator's key; sample: the task's sample; operator_params: OperatorParams; device:
    DeviceParams; predictor: Predictor built for this sample; arbiter: Arbiter; assistant:
    (sample, operator_cmd (3,), ee (3,)) -> (G, 3); control: ControlParams; task, n_steps,
    physics (a key of ``PLANTS``), operator (default ``operators.human()``): static;
    smooth_select (static): with joint blending, the assisted goal is the belief-weighted mean of
    the assistive targets (soft trials) instead of the most probable one's. Returns a TrialRecord
    of n_steps steps. With ``task.blend == "joint"`` the blend is ``joint_blend_step``'s, and the
    task's ``joint_input`` (if any) draws its randomness from ``fold_in(key, 1)`` (the operator's
    own draws are unchanged).
    """
    operator = ops.human() if operator is None else operator
    dtype = jnp.result_type(sample.goals.dtype, float)
    dt = jnp.asarray(control.dt, dtype)
    arm = sample.arm
    plant = PLANTS[check_physics(physics)](task, sample, control, dtype)
    joint = task.blend == "joint"
    joint_input = task.joint_input
    tracks = pose_tracks(sample)
    if tracks and joint:
        raise ValueError("task: per-step pose tracks (peg-in-hole's wrist / hand_drift) need blend='cartesian'")
    if "ee_quat_track" in tracks and plant.step_pose is None:
        raise ValueError(f"physics: the {physics!r} plant cannot take target orientations")
    if joint and plant.step_joints is None:
        raise ValueError(f"physics: the {physics!r} plant has no joint space for blend='joint'")

    ee0 = plant.observe(plant.state)[0][arm].astype(dtype)
    j_state = joint_input.init(jax.random.fold_in(key, 1), dtype) if joint_input is not None else None
    q_op = plant.joints(plant.state) if joint else None
    carry = (plant.state, operator.init(key, operator_params, device, ee0, sample.goals, sample.goal_index, dt),
             predictor.init(), arbiter.init(ee0), (j_state, q_op))

    def body(carry, k):
        state, op_state, p_state, a_state, (j_state, q_op) = carry
        t = k.astype(dtype) * dt
        ee_all, rot_all = plant.observe(state)
        ee_all, rot_all = ee_all.astype(dtype), rot_all.astype(dtype)
        ee = ee_all[arm]
        if tracks:
            pose = {name: tr[jnp.minimum(k, tr.shape[0] - 1)].astype(dtype) for name, tr in tracks.items()}
        if "goal_offset" in tracks:
            # the operator sees the peg relative to the drifting slot and follows it with the
            # right hand; the assistance's task frame is updated at each step (paper 000)
            off = pose["goal_offset"]
            op_state, op_cmd = operator.update(op_state, ops.OperatorObservation(t, ee - off))
            op_cmd = op_cmd + off
            p_state, belief = predictor.update(p_state, ee)
            assist = assistant(moved_sample(sample, off), op_cmd, ee)
        else:
            op_state, op_cmd = operator.update(op_state, ops.OperatorObservation(t, ee))
            p_state, belief = predictor.update(p_state, ee)
            assist = assistant(sample, op_cmd, ee)
        joint_rec = {}
        if joint:
            hold = sample.hold_pos.astype(dtype)
            target = arbitration.select_assist(belief.probs, assist, smooth=smooth_select)
            a_state, j_state, alpha, q_op, q_tel, q_cmd = joint_blend_step(
                plant, state, hold, arm, op_cmd, target, q_op, arbiter, a_state, belief, ee, joint_input, j_state, dt)
            command = arbitration.blend(op_cmd, target, alpha)
            joint_rec = dict(joints=plant.joints(state).astype(dtype), joint_operator=q_tel.astype(dtype),
                             joint_command=q_cmd.astype(dtype))
            next_state = plant.step_joints(state, q_cmd)
        else:
            a_state, command, alpha = arbiter.update(a_state, belief, op_cmd, assist, position=ee)
            hold = sample.hold_pos.astype(dtype)
            if "hold_offset" in tracks:
                hold = hold + pose["hold_offset"]
            targets = hold.at[arm].set(command)
            if "ee_quat_track" in tracks:
                next_state = plant.step_pose(state, targets, pose["ee_quat_track"], pose["ee_rot_track"])
            else:
                next_state = plant.step(state, targets)
        goal = ops.true_goal(op_state)
        margins = task.margins(sample, goal, ee_all, rot_all)
        conds = {name: m >= 0 for name, m in margins.items()}
        rec = TrialRecord(time=t, dt=dt, ee=ee, operator_cmd=op_cmd, command=command,
                          alpha=jnp.asarray(alpha, dtype), probs=belief.probs,
                          confidence=belief.confidence, true_goal=goal, hand=op_state.hand,
                          correction=op_state.correction, conditions=conds,
                          margins=margins, **joint_rec)
        return (next_state, op_state, p_state, a_state, (j_state, q_op)), rec

    _, rec = lax.scan(body, carry, jnp.arange(n_steps))
    return rec._replace(dt=dt)


# ----------------------------------------------------------------------------- the driver

@static_dataclass
class Loop:
    """The static part of a batch of closed-loop trials (see the module docstring).

    task; physics: a key of ``PLANTS``; n_steps; control: ControlParams; make_predictor,
    make_arbiter, make_assistant: the builders; base: FrozenMap {name: float}, every traced
    parameter with its default; model: the fitted model (a pytree of arrays) the builders read;
    settings: FrozenMap of static settings for the builders; operator: the simulated operator
    (``operators.human()``); build: None (the position loop) or a builder
    ``build(loop, sample, values, soft) -> jaxtele.sim.closed_loop.ClosedLoop``.
    """
    task: Task
    physics: str
    n_steps: int
    control: ControlParams
    make_predictor: Callable
    make_arbiter: Callable
    make_assistant: Callable
    base: FrozenMap
    model: Any = None
    settings: FrozenMap = FrozenMap()
    operator: Any = None
    build: Optional[Callable] = None

    @property
    def names(self) -> tuple:
        """The traced parameters' names."""
        return tuple(self.base)


def parameter_defaults(operator_params=None, device=None) -> dict:
    """{"operator.<field>": float, "device.<field>": float} of the given (default) parameters."""
    op = ops.OperatorParams() if operator_params is None else operator_params
    dev = ops.ideal_device() if device is None else device
    return {**{f"operator.{k}": float(v) for k, v in zip(op._fields, op)},
            **{f"device.{k}": float(v) for k, v in zip(dev._fields, dev)}}


def operator_values(values: dict):
    """(OperatorParams, DeviceParams) of a value dict with ``operator.*`` and ``device.*`` names."""
    op = ops.OperatorParams(**{f: values[f"operator.{f}"] for f in ops.OperatorParams._fields})
    dev = ops.DeviceParams(**{f: values[f"device.{f}"] for f in ops.DeviceParams._fields})
    return op, dev


def _cut_belief_gradient(pred: Predictor, keep=False) -> Predictor:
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


def _one(loop: Loop, values: dict, key, sample, soft: Optional[Soft], path_weight: float, with_records: bool):
    k_operator = jax.random.split(key)[1]           # the first split is the scene's (sample_scenes)
    if loop.build is not None:
        cl = loop.build(loop, sample, values, soft)
        _, rec = lax.scan(cl.step, cl.init(k_operator), jnp.arange(loop.n_steps))
        m = dict(cl.metrics(rec))
        m["cost"] = m["completion_time"] + path_weight * m["path_length"]
        if soft is not None:
            m["soft_cost"] = m["soft_completion_time"] + path_weight * m["soft_path_length"]
        return (m, rec, sample) if with_records else m
    op, device = operator_values(values)
    pred = loop.make_predictor(loop, sample, values, soft)
    if soft is not None and not V.is_concrete(soft.belief_gradient):
        pred = _cut_belief_gradient(pred, keep=soft.belief_gradient)    # traced (inside the caller's jit)
    elif soft is not None and not soft.belief_gradient:
        pred = _cut_belief_gradient(pred)
    task = loop.task
    if hasattr(task.joint_input, "with_values"):
        # a joint input stage with traced parameters (the skeleton's variances, jaxtele.sim.skeleton)
        task = dataclasses.replace(task, joint_input=task.joint_input.with_values(values))
    rec = run_trial(k_operator, sample, op, device, pred, loop.make_arbiter(loop, values, soft),
                    loop.make_assistant(loop), loop.control, task=task, n_steps=loop.n_steps,
                    physics=loop.physics, operator=loop.operator, smooth_select=soft is not None)
    return _trial_metrics(loop, rec, sample, soft, path_weight, with_records)


def _trial_metrics(loop: Loop, rec, sample, soft: Optional[Soft], path_weight: float, with_records: bool):
    """One trial's metrics from its record, its cost, with soft its soft metrics and soft cost;
    with with_records (metrics, record, sample)."""
    m = sim_metrics.compute(rec, loop.task.metric_spec)
    m["cost"] = m["completion_time"] + path_weight * m["path_length"]
    if soft is not None:
        s = sim_metrics.soft(rec, loop.task.metric_spec, temperature=soft.temperature)
        m.update(s, soft_cost=s["soft_completion_time"] + path_weight * s["soft_path_length"])
    if with_records:
        return m, rec, sample
    return m


def evaluate_traced(loop: Loop, values: dict, keys, soft: Optional[Soft] = None, *, path_weight: float = 0.0,
                    with_records: bool = False, samples=None):
    """``evaluate`` without jit or checks, for use inside a caller's jit / grad: values are the
    full (E,) arrays of every name of ``loop.base`` (``full_values``)."""
    if samples is None:
        samples = sample_scenes(loop.task, keys)
    return jax.vmap(lambda v, k, s: _one(loop, v, k, s, soft, path_weight, with_records))(values, keys, samples)


# path_weight is traced: runs that differ only in it (a sweep's or a tuning run's cost) share a program
_evaluate_jit = jax.jit(evaluate_traced, static_argnames=("loop", "soft", "with_records"))


def sample_scenes(task: Task, keys):
    """The TaskSamples (E,) of trial keys (E,): the scenes the trials run (each key's first split)."""
    return jax.vmap(lambda k: task.sample(jax.random.split(k)[0]))(keys)


# evaluate samples the scenes in a program of their own (one per task and batch, whatever the loop)
# and always runs the closed loop on given scenes: hand-made cases (samples=...) and sampled trials
# then share one compiled loop per shape
_sample_jit = jax.jit(sample_scenes, static_argnames=("task",))


def compiled_loops() -> int:
    """How many compiled batches of trials the driver holds (one per loop, smoothing, batch shape)."""
    return _evaluate_jit._cache_size()


def full_values(loop: Loop, values: dict, n: int, dtype=None) -> dict:
    """Every traced parameter as an (n,) array: the given values, the base for the rest."""
    unknown = sorted(set(values) - set(loop.base))
    if unknown:
        raise ValueError(f"values: unknown parameter(s) {unknown} (known: {', '.join(loop.base)})")
    dtype = jnp.result_type(float) if dtype is None else dtype
    return {k: jnp.broadcast_to(jnp.asarray(values.get(k, b), dtype), (n,)) for k, b in loop.base.items()}


def evaluate(loop: Loop, values: dict, keys, soft: Optional[Soft] = None, *, path_weight: float = 0.0,
             with_records: bool = False, samples=None):
    """Metrics {name: (E,)} of E evaluations: trial keys[e] at the parameter values[name][e]
    (each (E,) or () for all; parameters not given take ``loop.base``'s value). With soft, adds
    the soft metrics and ``soft_cost``. With with_records, returns (metrics, records, samples).
    samples: optional TaskSamples (E,) used instead of sampling the scenes (hand-made cases)."""
    if not isinstance(loop, Loop):
        raise ValueError(f"loop: expected a jaxtele.sim.trial.Loop, got {type(loop).__name__}")
    keys = jnp.asarray(keys)
    if keys.ndim != 2 or keys.shape[-1] != 2 or keys.dtype != jnp.uint32:
        raise ValueError(f"keys: expected (E, 2) uint32 PRNG keys (trial_keys), got {keys.shape} {keys.dtype}")
    if samples is None:
        samples = _sample_jit(loop.task, keys)
    return _evaluate_jit(loop=loop, values=full_values(loop, values, keys.shape[0]), keys=keys, soft=soft,
                         path_weight=float(path_weight), with_records=bool(with_records), samples=samples)


def map_chunks(fn: Callable, n: int, size: int, *, multiple: int = 1, post: Optional[Callable] = None,
               progress: Optional[str] = None):
    """The one chunker: ``fn(idx)`` on padded index chunks of ``size`` (rounded up to a multiple of
    ``multiple``; the last chunk repeats its first index, so every call has the compiled shape),
    each output (a pytree with leading axis size) cut to its valid rows, passed through
    ``post(out, start, stop)`` when given, and concatenated (NumPy). progress: a tqdm label or None."""
    n = V.positive_int("n", n)
    size = V.positive_int("size", size)
    size = -(-min(size, n) // multiple) * multiple
    bar = tqdm(total=n, desc=progress, unit="trial", leave=False, delay=2.0) if progress else None
    outs = []
    try:
        for start in range(0, n, size):
            stop = min(start + size, n)
            idx = np.arange(start, start + size)
            idx = np.where(idx < stop, idx, start)
            out = jax.tree.map(lambda x: np.asarray(x)[:stop - start], fn(idx))
            outs.append(out if post is None else post(out, start, stop))
            if bar is not None:
                bar.update(stop - start)
    finally:
        if bar is not None:
            bar.close()
    if len(outs) == 1:
        return outs[0]
    return jax.tree.map(lambda *xs: np.concatenate(xs), *outs)


def run(loop: Loop, values: dict, keys, *, batch_size: int, soft: Optional[Soft] = None, path_weight: float = 0.0,
        with_records: bool = False, reduce: Optional[Callable] = None, samples=None,
        progress: Optional[str] = None, multiple: int = 1):
    """``evaluate`` in chunks of ``batch_size`` (one compilation): metrics {name: (E,)} NumPy.
    values: {name: (E,) or ()}. With with_records: (metrics, records, samples); with ``reduce``
    (records, samples, metrics of a chunk -> pytree), records are kept per chunk only and
    (metrics, reduced) is returned. multiple: chunks padded to a multiple of it (``map_chunks``;
    e.g. a few hand-made cases padded to another run's batch, to reuse its compiled loop)."""
    keys = np.asarray(keys)
    E = keys.shape[0]
    full = {k: np.asarray(v) for k, v in full_values(loop, values, E).items()}
    keep = with_records or reduce is not None

    def fn(idx):
        return evaluate(loop, {k: v[idx] for k, v in full.items()}, keys[idx], soft, path_weight=path_weight,
                        with_records=keep, samples=None if samples is None else jax.tree.map(lambda x: x[idx], samples))

    post = None
    if reduce is not None:
        post = lambda out, start, stop: (out[0], reduce(out[1], out[2], out[0]))  # noqa: E731
    return map_chunks(fn, E, batch_size, multiple=multiple, post=post, progress=progress)


def trial_keys(key, start: int, n: int):
    """(n,) keys of trials start .. start + n - 1 of the stream of ``key``: trial i is
    ``fold_in(key, i)``, the same trial whatever the batch size."""
    return jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, jnp.arange(start, start + n))


# ----------------------------------------------------------------------------- front for hand-built pieces

@static_dataclass
class FromSample:
    """make_predictor of ``run_trials``: ``fn(sample) -> Predictor``, hashed by fn."""
    fn: Callable

    def __call__(self, loop, sample, values, soft):
        return self.fn(sample)


@static_dataclass
class Given:
    """make_arbiter / make_assistant of ``run_trials``: a given object, hashed by it."""
    obj: Any

    def __call__(self, *args):
        return self.obj


def _check_control(control) -> ControlParams:
    if not isinstance(control, ControlParams):
        raise ValueError(f"control: expected ControlParams, got {type(control).__name__}")
    V.positive_float("control.dt", control.dt)
    V.positive_int("control.n_substeps", control.n_substeps)
    V.positive_int("control.n_iter", control.n_iter)
    V.positive_float("control.damping", control.damping, strict=False)
    if control.rot_weight is not None:
        V.positive_float("control.rot_weight", control.rot_weight, strict=False)
    V.positive_float("control.max_step", control.max_step)
    V.positive_float("control.lag_time", control.lag_time)
    return control._replace(dt=float(control.dt), n_substeps=int(control.n_substeps),
                            n_iter=int(control.n_iter))


def run_trials(key, task: Task, operator_params, predictor_fn, arbiter, n_trials, *, device=None,
               assistant=goal_assistant, physics="mjx", n_steps=None, batch_size=None,
               control: ControlParams | None = None, max_delay_steps=ops.MAX_DELAY_STEPS,
               return_records=False, progress: Optional[str] = None):
    """Run ``n_trials`` closed-loop trials of ``task`` with hand-built pieces and return their metrics.

    key: PRNG key (same key, same trials: trial i uses ``trial_keys(key, 0, n)[i]``); task:
    ``jaxtele.sim.tasks.Task``; operator_params: ``OperatorParams``; predictor_fn: sample ->
    Predictor; arbiter: ``jaxtele.arbitration.Arbiter``; n_trials: int; device: ``DeviceParams``
    (default ``ideal_device()``); assistant: see the module docstring; physics: a key of
    ``PLANTS``; n_steps: control steps (default round(task.timeout / dt)); batch_size: trials per
    compiled call (default all); control: ControlParams; max_delay_steps: the operator's delay
    buffer (``human(max_delay_steps)``).

    Returns metrics, a dict {name: (n_trials,) array} (see ``jaxtele.sim.metrics``); with
    return_records=True, (metrics, records, samples): the TrialRecord and the TaskSample of every
    trial, with a leading axis n_trials.

    The MJX robot starts at its home pose, or at the IK solution of ``sample.ee_start`` /
    ``sample.ee_quat`` from home when the task asks for it (``Task.start_ik_iters``), at rest,
    with the actuators holding that pose and the mocap bodies at the sample's poses.
    """
    if not isinstance(task, Task):
        raise ValueError(f"task: expected a jaxtele.sim.tasks.Task, got {type(task).__name__}")
    n_trials = V.positive_int("n_trials", n_trials)
    check_physics(physics)
    control = _check_control(ControlParams() if control is None else control)
    max_delay_steps = V.positive_int("max_delay_steps", max_delay_steps)
    device = ops.ideal_device() if device is None else device
    if not isinstance(operator_params, ops.OperatorParams):
        raise ValueError(f"operator_params: expected OperatorParams, got {type(operator_params).__name__}")
    if not isinstance(device, ops.DeviceParams):
        raise ValueError(f"device: expected DeviceParams, got {type(device).__name__}")
    ops.validate(operator_params, dt=control.dt, max_delay_steps=max_delay_steps)
    ops.validate(device)
    if not callable(predictor_fn):
        raise ValueError("predictor_fn: expected a function sample -> Predictor")
    if not (hasattr(arbiter, "init") and hasattr(arbiter, "update")):
        raise ValueError(f"arbiter: expected an Arbiter(init, update), got {type(arbiter).__name__}")
    if not callable(assistant):
        raise ValueError("assistant: expected a function (sample, operator_cmd, ee) -> (G, 3)")
    if n_steps is None:
        n_steps = max(1, int(round(task.timeout / control.dt)))
    n_steps = V.positive_int("n_steps", n_steps)
    batch_size = n_trials if batch_size is None else V.positive_int("batch_size", batch_size)
    check_physics_timestep(task, physics, control)
    loop = Loop(task=task, physics=physics, n_steps=n_steps, control=control,
                make_predictor=FromSample(predictor_fn), make_arbiter=Given(arbiter),
                make_assistant=Given(assistant), base=FrozenMap(parameter_defaults(operator_params, device)),
                operator=ops.human(max_delay_steps))
    out = run(loop, {}, trial_keys(key, 0, n_trials), batch_size=batch_size, with_records=bool(return_records),
              progress=progress)
    metrics = out[0] if return_records else out
    metrics = {k: v for k, v in metrics.items() if k != "cost"}   # the experiments' cost is theirs
    return (metrics,) + tuple(out[1:]) if return_records else metrics
