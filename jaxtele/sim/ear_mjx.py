"""The expert action recommender's actions on an arm in the MJX arena (paper 004).

``ArmPlant`` holds the settings of the plant ``jaxtele.sim.plants.PLANTS["tool.mjx"]``
(``tool_mjx_plant``, the physics "mjx" of ``jaxtele.sim.ear_arena.episode_loop``): the tool
pose is the end-effector site of a registered robot's arm, driven through the MJX plant of
``jaxtele.sim.plants.PLANTS["mjx"]`` (damped least-squares IK -> rate-limited joint targets ->
position actuators -> ``n_substeps`` mjx.step per operator step of ``dt``), not a physics loop of
its own. The default arm is the Barrett WAM (7 DoF) of the ``collimator`` scene (its tank and cap
are inert mocap bodies: no contacts in any jaxtele scene). Why the WAM: the EAR workspace of the
scripted expert (``jaxtele.methods.ear_tasks``, tool tip 0.24-0.98 m in front of the base, 0.01-0.35 m over
the table, the tool down or tilted to horizontal at the whiteboard) is twice the UR3's 0.5 m reach;
the WAM reaches about 1 m (paper 004's UR5e 0.85 m). A one-off damped least-squares check on the
17 test demonstrations' tool poses (seeded from the previous pose, this frame): every jar pose (90)
reachable within 2 mm / 0.02 rad, 15 of the 89 animal poses not (close in front of the base), 23 of
the 47 erase poses not (the tool horizontal at the far whiteboard): the closed loop on the arm runs
the jar task (``[closed_loop] tasks``).

Frames. The EAR base frame (``ear_tasks``: the table, x forward, z up) sits at world position
``frame`` with the world's axes (default 0.1 m behind and 0.25 m below the WAM's shoulder, frame 0
of its DH table: a table top at the height of a pedestal-mounted WAM's mounting plate, OUR VALUE).
The tool tip is the arm's end-effector site; the tool orientation maps to the site's by the
arm's home: R_site = R_tool HOME_ROT^T R_site_home, so the arm's home orientation is
``ear_tasks.HOME_ROT`` (tool axis down).

One action (``ear_arena.tool_motion``, the same stage on either tool plant), every operator step
of ``dt``:

- teleop(s, flags): the hand as in ``ear_arena`` (it moves the controller to cancel the error of
  the commanded tool pose to the goal, at most ``hand_speed`` / ``hand_rot_speed``, 4x as far in
  Sensitive, plus white tremor); the command is ``ear_tasks.teleop_target`` of the controller's
  offset from the action's start (Sensitive scales it by 1/4, each active flag holds that degree of
  freedom at the arm's measured pose at the action's start: the virtual fixture acts on the
  command, the arm's tracking error is what remains of the tremor in a held DOF). The hand servos
  its command (it knows where its controller is), not the measured tool, which lags.
- snap(plane): the command moves from the measured start pose to ``ear_tasks.snap_target`` along
  a straight line and the shortest rotation, at ``snap_speed`` / ``snap_rot_speed``
  (``ear_arena.snap_motion``'s duration), then holds it.

The action ends when the MEASURED tool pose is within ``pos_tol`` / ``rot_tol`` of the goal in the
free degrees of freedom (``ear_arena.within``), or after ``action_timeout``; its duration is the
number of operator steps times ``dt``. Records per action (``ear_arena.episode_loop``'s step):
``reached``, ``held_error`` (6,) the
largest deviation over the action of the measured pose from its start in each DOF (x, y, z, roll,
pitch, yaw; ``ear_arena.free_error``), ``controller`` (6,) the controller's final offset (position,
rotation vector, tremor included).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import DTypeLike

from jaxtele.core import _validate
from jaxtele.core.tphsmm import Frames
from jaxtele.methods import ear_tasks
from jaxtele.sim import robots
from jaxtele.sim.orientation import quat_mat, rotate_quat
from jaxtele.sim.plants import PLANTS, ControlParams, Plant, mjx_plant
from jaxtele.sim.tasks import Task, TaskSample

__all__ = ["ArmPlant", "arm_plant", "tool_task", "tool_mjx_plant"]


class ArmPlant(NamedTuple):
    """An arm of a registered scene as the EAR tool plant (static, hashable; the settings that
    ``tool_mjx_plant`` reads from ``task.params["arm"]``).

    scene: a key of ``robots.SCENES``; arm: index of the arm in the robot (the others hold their
    home poses); frame: world position (3,) of the EAR base frame; n_iter: IK iterations per
    control step; start_ik_iters: IK iterations from the robot's home to an episode's start pose;
    n_substeps: MJX steps per operator step (dt / the scene's timestep; ``arm_plant`` sets it).
    """

    scene: str = "collimator"
    arm: int = 0
    frame: tuple = (-0.1, 0.0, 0.75)
    n_iter: int = 3
    start_ik_iters: int = 60
    n_substeps: int = 25


def arm_plant(
    scene: str = "collimator",
    frame: Sequence[float] = (-0.1, 0.0, 0.75),
    dt: float = 0.05,
    *,
    arm: int = 0,
    n_iter: int = 3,
    start_ik_iters: int = 60,
) -> ArmPlant:
    """An ``ArmPlant`` checked at the boundary: scene a key of ``robots.SCENES``, frame (3,)
    finite, dt a whole number of the scene's timesteps (MJX), arm an arm of the robot."""
    if scene not in robots.SCENES:
        raise ValueError(f"scene: unknown scene {scene!r}; available: {sorted(robots.SCENES)}")
    frame = _validate.array("frame", frame, (3,))
    mj_model, _, robot = robots.load_scene(scene)
    if isinstance(arm, bool) or not isinstance(arm, int) or not 0 <= arm < len(robot.arms):
        raise ValueError(f"arm: expected an arm index in 0..{len(robot.arms) - 1}, got {arm!r}")
    _validate.positive_float("dt", dt)
    n_substeps = round(dt / float(mj_model.opt.timestep))
    if n_substeps < 1 or not math.isclose(n_substeps * float(mj_model.opt.timestep), dt, rel_tol=1e-9):
        raise ValueError(f"dt: expected a whole number of the scene's {mj_model.opt.timestep} s timesteps, got {dt}")
    return ArmPlant(
        scene=scene,
        arm=arm,
        frame=tuple(float(v) for v in frame),
        n_iter=_validate.positive_int("n_iter", n_iter),
        start_ik_iters=_validate.positive_int("start_ik_iters", start_ik_iters, 0),
        n_substeps=n_substeps,
    )


# ----------------------------------------------------------------------------- the plant


def tool_task(
    name: str, scene: str, n_arms: int, start_ik_iters: int, params: dict, sample: Callable | None = None
) -> Task:
    """A task of the EAR tool plants: one goal (the action's tool pose) in one frame, one condition
    "reached", met at once (no hold, no phases); the trial's horizon is the loop's (timeout 0);
    the IK weighs the tool's orientation as its position (1 m/rad: a snap or a held angle is part
    of the action's goal). scene: "" for the kinematic plant (no robot)."""
    return Task(
        name=name,
        scene=scene,
        n_goals=1,
        n_frames=1,
        n_arms=n_arms,
        timeout=0.0,
        success_condition="reached",
        hold_time=0.0,
        phases=(),
        condition_names=("reached",),
        start_ik_iters=start_ik_iters,
        rot_weight=1.0,
        params=params,
        sample=sample,
    )


def _tool_arm_task(arm: ArmPlant) -> Task:
    _, _, robot = robots.load_scene(arm.scene)
    return tool_task("tool_arm", arm.scene, len(robot.arms), arm.start_ik_iters, {})


def _tool_arm_sample(pos, quat, scene) -> TaskSample:
    """The MJX plant's start: the arms' end-effector poses pos (A, 3), quat (A, 4); grippers open."""
    mj_model, _, _ = robots.load_scene(scene)
    n_arms, dtype = pos.shape[0], pos.dtype
    bodies = np.flatnonzero(mj_model.body_mocapid >= 0)
    bodies = bodies[np.argsort(mj_model.body_mocapid[bodies])]  # the scene's mocap bodies where its XML puts them
    return TaskSample(
        goals=pos[:1],
        goal_frames=Frames(jnp.eye(3, dtype=dtype)[None, None], pos[:1, None]),
        goal_index=jnp.int32(0),
        arm=jnp.int32(0),
        ee_start=pos,
        hold_pos=pos,
        ee_quat=quat,
        ee_rot=jax.vmap(quat_mat)(quat),
        gripper=jnp.zeros(n_arms, dtype),
        mocap_pos=jnp.asarray(mj_model.body_pos[bodies], dtype),
        mocap_quat=jnp.asarray(mj_model.body_quat[bodies], dtype),
        extras={},
    )


def tool_mjx_plant(task: Task, sample: TaskSample, control: ControlParams, dtype: DTypeLike) -> Plant:
    """The tool on an arm in the MJX arena (module docstring): the ``"mjx"`` plant of the arm's
    scene (``task.params["arm"]``, an ``ArmPlant``: scene, arm, frame, IK settings), its
    end-effector site the tool tip. The same interface as ``ear_arena.tool_kinematic_plant`` in the task's
    frame (the EAR base frame at world position ``arm.frame``, world axes): observe(data) -> (tip
    (1, 3), tool rotation (1, 3, 3)); step_pose(data, tips (1, 3), quats (unused), rots (1, 3, 3)):
    one control period toward that tool pose. The tool rotation maps to the site's by the arm's
    home, R_site = R_tool HOME_ROT^T R_site_home, so the arm's home is ``ear_tasks.HOME_ROT``.
    The other arms hold their home poses; the arm starts at the IK of the sample's tool pose."""
    arm = task.params["arm"]
    _, _, robot = robots.load_scene(arm.scene)
    home_rot = quat_mat(jnp.asarray(robot.arms[arm.arm].home_quat, dtype))
    frame = jnp.asarray(arm.frame, dtype)
    hold_pos = jnp.asarray([a.home_pos for a in robot.arms], dtype)
    hold_quat = jnp.asarray([a.home_quat for a in robot.arms], dtype)
    tool_home = jnp.asarray(ear_tasks.HOME_ROT, dtype)

    def to_world(tip, rot):
        q = rotate_quat(hold_quat[arm.arm], ear_tasks.log_rot(rot @ tool_home.T))
        return hold_pos.at[arm.arm].set(frame + tip), hold_quat.at[arm.arm].set(q)

    pos0, quat0 = to_world(sample.ee_start[0].astype(dtype), sample.ee_rot[0].astype(dtype))
    mjx = mjx_plant(_tool_arm_task(arm), _tool_arm_sample(pos0, quat0, arm.scene), control, dtype)

    def observe(d):
        ee, rot = mjx.observe(d)
        R = rot[arm.arm] @ home_rot.T @ tool_home
        return (ee[arm.arm] - frame)[None].astype(dtype), R[None].astype(dtype)

    def step_pose(d, targets, quats, rots):
        pos, quat = to_world(targets[0].astype(dtype), rots[0].astype(dtype))
        return mjx.step_pose(d, pos, quat)

    def step(d, targets):
        return step_pose(d, targets, None, observe(d)[1])

    return Plant(mjx.state, observe, step, step_pose=step_pose)


PLANTS["tool.mjx"] = tool_mjx_plant
