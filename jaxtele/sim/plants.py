"""The plants of jaxtele's closed loops, as one table: ``PLANTS[name](task, sample, control, dtype) -> Plant``.

A plant is what the loop's command acts on: its state, how the loop observes it and how one
control period advances it (``Plant``). Every closed loop (``jaxtele.sim.closed_loop``) takes its
plant from this table by the Loop's ``physics`` name when it is built, so a new physics is one entry
here. The unprefixed names are the position loop's plants (``jaxtele.sim.position_loop``), the
physics a config or the CLI names (``PHYSICS``); a loop of another family of plants (an
end-effector pose, a tool) adds its entries under a prefix, ``"<family>.<physics>"`` (e.g.
``"pose.kinematic"``, ``"tool.mjx"``).

Adding an entry: a module-level function ``plant(task, sample, control, dtype) -> Plant`` (task:
the Loop's task; sample: one trial's sample, whatever its loop draws; control: ``ControlParams``;
dtype: the loop's float dtype), called inside the driver's trace (the sample is traced, the rest
static), and one line ``PLANTS["<family>.<physics>"] = plant`` in the module that defines it
(imported before the loop is built: a recipe's import). Its ``observe`` and ``step`` take and give
what its family's loop reads: the position family observes ``(ee (A, 3), rot (A, 3, 3))`` and steps
toward end-effector targets (A, 3); another family documents its own next to its entries. The
optional fields are the position family's (joint blending, orientation tracks); ``parts`` holds
whatever further operations another family's loop needs, by name.

``"mjx"``: the full robot. ``jaxtele.sim.control.control_step``: damped least-squares IK
(``n_iter`` iterations per step), joint targets rate-limited to the data-sheet speeds, position
actuators, ``n_substeps`` MJX steps (50 Hz control over 500 Hz physics). Positions are read from
the MJX data after the period (computed at its last substep, 2 ms before its end). Use it for
results that depend on the robot: reachability, joint limits and speeds, orientation, tracking lag.
Compiling it takes tens of seconds on a CPU and it costs ``n_substeps`` physics steps per control
step.

``"mjx_fast"``: the ``"mjx"`` robot on its scene's dynamics-only model
(``jaxtele.sim.robots.dynamics_scene``: no geoms, lights or mocap bodies, gravity compensation
folded into gravity off, the contact and, without constraint rows, the constraint code off) at the
timestep ``dt / n_substeps``: the same motion as ``"mjx"`` (to float rounding) at 10 substeps, for
less work per step; fewer substeps trade accuracy for speed (``experiments/bench_gpu.py`` measures
both on the same trials). Scenes whose motion the reduction would change (geoms that can collide,
equality constraints) are refused, so tasks with contacts keep ``"mjx"``.

``"kinematic"``: no MJX. Every end effector follows its target through a first-order lag,
ee_{k+1} = ee_k + (1 - exp(-dt / lag_time)) (target_k - ee_k), orientations are the targets
(``sample.ee_rot``). Cheap, compiles in seconds, differentiable end to end: for large parameter
sweeps, CI, gradient tuning of alpha/beta and for demonstrations. It ignores reachability, joint
limits and speeds, so confirm conclusions with ``mjx``. With joint blending (``Task.blend ==
"joint"``) it lags in joint space with forward kinematics (``joint_kinematic_plant``).

``"point.exact"``: the end effectors are at their targets one period later (no dynamics; reads
``sample.ee_start`` only): the robot that follows the command exactly, for loops that study the
operator alone (``jaxtele.studies.predictor_bench.operator_reaches``).

``"pose.kinematic"``: the kinematic plant of pose commands (``pose_kinematic_plant``): position and
orientation lag toward their targets (on S^3 the shorter way); its parts ``pose`` / ``place`` let a
loop constrain the poses after the step (the collimator's pins and stops, ``jaxtele.sim.collimator``).

``ControlParams`` are the plants' settings (control period, substeps, IK); ``pose_tracks`` the
per-step pose tracks a sample may carry (peg-in-hole's wrist and hand-drift options), which the
plants and the position loop read.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import DTypeLike

from jaxtele.core import manifold
from jaxtele.sim import control as ctl
from jaxtele.sim import orientation, robots
from jaxtele.sim.tasks import Task, TaskSample

__all__ = [
    "ControlParams",
    "Plant",
    "PLANTS",
    "PHYSICS",
    "kinematic_plant",
    "mjx_plant",
    "mjx_fast_plant",
    "joint_kinematic_plant",
    "exact_point_plant",
    "pose_kinematic_plant",
    "check_physics",
    "check_physics_timestep",
    "pose_tracks",
    "POSE_TRACKS",
]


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
    rot_weight: float | None = None
    max_step: float = 0.5
    lag_time: float = 0.08


POSE_TRACKS = ("ee_quat_track", "ee_rot_track", "hold_offset", "goal_offset")


def pose_tracks(sample: TaskSample) -> dict:
    """{name: (T, ...)} the per-step pose tracks the sample carries (``POSE_TRACKS`` found in its
    extras; see ``jaxtele.sim.tasks.peg_in_hole``'s options); {} for every task without them."""
    ex = sample.extras if isinstance(sample.extras, dict) else {}
    return {name: ex[name] for name in POSE_TRACKS if name in ex}


class Plant(NamedTuple):
    """state: the plant's initial state; observe(state) -> what the loop sees of it; step(state,
    command) -> state after one control period. The position family's: observe(state) -> (ee (A, 3),
    rot (A, 3, 3)) of every arm; step(state, targets (A, 3)).

    Joint blending (``Task.blend == "joint"``) needs the joint-space part too (None otherwise):
    joints(state) -> qpos (nq,); ik(q_seed (nq,), targets (A, 3)) -> qpos (nq,), the IK of the
    end-effector targets from the seed (the control step's IK: ``control.n_iter`` damped
    least-squares iterations); bodies(qpos) -> (xpos (nbody, 3), xquat (nbody, 4)) body poses;
    step_joints(state, qpos (nq,)) -> state after one control period toward the joint command
    (clipped to the joint limits); fk(qpos (nq,)) -> (A, 3) every arm's end-effector position
    (``control.ee_poses``: for an arbiter that acts in Cartesian space within the joint blend).

    A task whose sample carries an orientation track (``jaxtele.sim.orientation``, peg-in-hole's
    ``wrist`` option) needs step_pose(state, targets (A, 3), quats (A, 4), rots (A, 3, 3)) -> state:
    the step toward those target orientations too (None otherwise).

    parts: None, or {name: function} of the further operations a loop of another family reads
    (its entries document them)."""

    state: Any
    observe: Callable
    step: Callable
    parts: Any = None
    step_pose: Callable | None = None
    joints: Callable | None = None
    ik: Callable | None = None
    bodies: Callable | None = None
    step_joints: Callable | None = None
    fk: Callable | None = None


def kinematic_plant(task: Task, sample: TaskSample, control: ControlParams, dtype: DTypeLike) -> Plant:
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

        return Plant(
            (sample.ee_start.astype(dtype), rot),
            lambda s: s,
            lambda s, targets: (s[0] + gain * (targets - s[0]), s[1]),
            step_pose=step_pose,
        )
    return Plant(sample.ee_start.astype(dtype), lambda ee: (ee, rot), lambda ee, targets: ee + gain * (targets - ee))


def _joint_parts(task: Task, sample: TaskSample, control, mjx_model, robot, data):
    """joints / ik / bodies / fk of a plant on the scene's kinematics (``Plant``)."""
    mjx = robots.mjx_module()
    rot_weight = task.rot_weight if control.rot_weight is None else control.rot_weight
    ddt = data.qpos.dtype

    def ik(q_seed, targets):
        return ctl.solve_ik(
            mjx_model,
            q_seed.astype(ddt),
            robot.arms,
            targets.astype(ddt),
            sample.ee_quat.astype(ddt),
            n_iter=control.n_iter,
            damping=control.damping,
            rot_weight=rot_weight,
            max_step=control.max_step,
            data=data,
        )

    def bodies(q):
        d = mjx.kinematics(mjx_model, data.replace(qpos=q.astype(ddt)))
        return d.xpos, d.xquat

    def fk(q):
        return ctl.ee_poses(mjx_model, q.astype(ddt), robot.arms, data)[0]

    return dict(joints=lambda d: d.qpos, ik=ik, bodies=bodies, fk=fk)


def _start(task: Task, sample: TaskSample, mjx_model, robot):
    """(home data, the starting qpos (nq,)): the home pose, or the IK of ``sample.ee_start`` /
    ``sample.ee_quat`` from it when the task asks for it (``Task.start_ik_iters``)."""
    d = robots.home_data(mjx_model, robot)
    if not task.start_ik_iters:
        return d, d.qpos
    ddt = d.qpos.dtype
    targets, quats = sample.ee_start.astype(ddt), sample.ee_quat.astype(ddt)
    return d, ctl.solve_ik(mjx_model, d.qpos, robot.arms, targets, quats, n_iter=task.start_ik_iters)


def _clip_joints(robot, q):
    for arm in robot.arms:
        idx = np.asarray(arm.qpos_idx)
        q = q.at[idx].set(jnp.clip(q[idx], np.asarray(arm.lo, q.dtype), np.asarray(arm.hi, q.dtype)))
    return q


def joint_kinematic_plant(task: Task, sample: TaskSample, control: ControlParams, dtype: DTypeLike) -> Plant:
    """The kinematic plant of joint blending: no dynamics, every joint follows its command through
    the first-order lag of ``control.lag_time``; end-effector poses by MJX forward kinematics.
    Its state is the model's kinematics data (qpos in it); it starts at the robot's home pose
    (or the IK of ``sample.ee_start`` as the MJX plant does)."""
    mjx = robots.mjx_module()
    _, mjx_model, robot = robots.load_scene(task.scene)
    d, q = _start(task, sample, mjx_model, robot)
    ddt = q.dtype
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


def mjx_plant(task: Task, sample: TaskSample, control: ControlParams, dtype: DTypeLike) -> Plant:
    """The MJX robot of the task's scene under IK control (see the module docstring)."""
    return _mjx_robot(task, sample, control, task.scene)


def mjx_fast_plant(task: Task, sample: TaskSample, control: ControlParams, dtype: DTypeLike) -> Plant:
    """The MJX robot on the dynamics-only model of the task's scene at the timestep control.dt /
    control.n_substeps (``jaxtele.sim.robots.dynamics_scene``; see the module docstring)."""
    return _mjx_robot(task, sample, control, robots.dynamics_scene(task.scene, control.dt / control.n_substeps))


def _mjx_robot(task: Task, sample: TaskSample, control, scene: str) -> Plant:
    mjx = robots.mjx_module()
    _, mjx_model, robot = robots.load_scene(scene)
    rot_weight = task.rot_weight if control.rot_weight is None else control.rot_weight
    d, q = _start(task, sample, mjx_model, robot)
    ddt = q.dtype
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
        return ctl.control_step(
            mjx_model,
            robot,
            d,
            targets.astype(ddt),
            quats.astype(ddt),
            sample.gripper.astype(ddt),
            n_substeps=control.n_substeps,
            n_iter=control.n_iter,
            damping=control.damping,
            rot_weight=rot_weight,
            max_step=control.max_step,
        )

    def step(d, targets):
        return step_pose(d, targets, sample.ee_quat)

    def step_joints(d, q_cmd):
        return ctl.joint_control_step(
            mjx_model,
            robot,
            d,
            _clip_joints(robot, q_cmd.astype(ddt)),
            sample.gripper.astype(ddt),
            n_substeps=control.n_substeps,
        )

    return Plant(
        d,
        observe,
        step,
        step_joints=step_joints,
        step_pose=step_pose,
        **_joint_parts(task, sample, control, mjx_model, robot, d),
    )


def exact_point_plant(task: Task, sample: Any, control: ControlParams, dtype: DTypeLike) -> Plant:
    """Every end effector is at its target one control period later, ee_{k+1} = target_k (no
    dynamics, the identity orientation): the robot that follows the command exactly. It reads
    ``sample.ee_start`` (A, 3) only, so a loop of its own may give any sample with that field."""
    eye = jnp.eye(3, dtype=dtype)
    return Plant(
        jnp.asarray(sample.ee_start, dtype),
        lambda ee: (ee, jnp.broadcast_to(eye, ee.shape + (3,))),
        lambda ee, targets: jnp.asarray(targets, dtype),
    )


def pose_kinematic_plant(task: Task, sample: TaskSample, control: ControlParams, dtype: DTypeLike) -> Plant:
    """The kinematic plant of pose commands ("pose.kinematic"): every end effector's position and
    orientation follow their targets through the first-order lag of ``control.lag_time``,
    ee <- ee + g (target - ee) and q <- Exp(g Log(target q^-1)) q on S^3 (g = 1 - exp(-dt /
    lag_time)), the orientation the shorter way. Its state is (ee (A, 3), quat (A, 4)), from the
    sample's ``ee_start`` / ``ee_quat``; ``step`` (positions only) holds the sample's orientations.

    The pose family's parts (``Plant.parts``), read by a loop that constrains the poses after the
    step (the collimator's pins and stops): pose(state) -> (ee (A, 3), quat (A, 4));
    place(state, ee (A, 3), quat (A, 4)) -> the state with the end effectors there."""
    gain = 1.0 - math.exp(-control.dt / control.lag_time)
    state = (sample.ee_start.astype(dtype), sample.ee_quat.astype(dtype))

    def turn_toward(q, target):
        e = jnp.zeros_like(q).at[0].set(1.0)
        rv = 2.0 * manifold.log(manifold.S3, e, manifold.quat_mul(target, manifold.quat_conj(q)))
        return orientation.rotate_quat(q, gain * rv)

    def step_pose(s, targets, quats, rots=None):
        return s[0] + gain * (targets - s[0]), jax.vmap(turn_toward)(s[1], quats.astype(s[1].dtype))

    def observe(s):
        return s[0], jax.vmap(orientation.quat_mat)(s[1])

    return Plant(
        state,
        observe,
        lambda s, targets: step_pose(s, targets, state[1]),
        step_pose=step_pose,
        parts={"pose": lambda s: s, "place": lambda s, ee, quat: (ee, quat)},
    )


PLANTS = {
    "mjx": mjx_plant,
    "mjx_fast": mjx_fast_plant,
    "kinematic": kinematic_plant,
    "point.exact": exact_point_plant,
    "pose.kinematic": pose_kinematic_plant,
}
"""The one table of plants: name -> plant(task, sample, control, dtype) -> Plant (see the module
docstring; a loop of another family of plants adds its entries as "<family>.<physics>")."""
PHYSICS = tuple(name for name in PLANTS if "." not in name)
"""The physics a config or the CLI names: the position loop's plants."""


def check_physics(physics: str) -> str:
    if physics not in PLANTS or "." in str(physics):
        raise ValueError(f"physics: expected one of {PHYSICS}, got {physics!r}")
    return physics


def check_physics_timestep(task: Task, physics: str, control: ControlParams) -> None:
    """MJX: the control period must be n_substeps times the scene's timestep ("mjx_fast" sets its
    timestep from them; its scene must reduce: ``jaxtele.sim.robots.dynamics_scene``)."""
    if physics == "mjx_fast":
        # outside any jit trace: a scene that does not reduce is refused here, with its reason
        robots.dynamics_scene(task.scene, control.dt / control.n_substeps)
    if physics != "mjx":
        return
    mj_model = robots.load_scene(task.scene)[0]  # loaded (and cached) here, outside any jit trace
    physics_dt = control.n_substeps * float(mj_model.opt.timestep)
    if not math.isclose(physics_dt, control.dt, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(
            f"control.dt: expected n_substeps * timestep = {control.n_substeps} * "
            f"{mj_model.opt.timestep} = {physics_dt} s for MJX physics, got {control.dt}"
        )
