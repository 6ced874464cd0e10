"""The expert action recommender's actions on an arm in the MJX arena (paper 004, issue 18).

``ArmPlant`` is a plant of ``jaxtele.sim.ear_arena.run_episode`` (and ``run_actions``): the tool
pose is the end-effector site of a registered robot's arm, driven through the MJX plant of
``jaxtele.sim.trial.PLANTS["mjx"]`` (damped least-squares IK -> rate-limited joint targets ->
position actuators -> ``n_substeps`` mjx.step per operator step of ``dt``), not a physics loop of
its own. The default arm is the Barrett WAM (7 DoF) of the ``collimator`` scene (its tank and cap
are inert mocap bodies: no contacts in any jaxtele scene). Why the WAM: the EAR workspace of the
scripted expert (``jaxtele.ear_tasks``, tool tip 0.24-0.98 m in front of the base, 0.01-0.35 m over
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

One action (``ArmPlant.build`` -> execute), every operator step of ``dt``:

- teleop(s, flags): the hand as in ``ear_arena`` (it moves the controller to cancel the error of
  the commanded tool pose to the goal, at most ``hand_speed`` / ``hand_rot_speed``, 4x as far in
  Sensitive, plus white tremor); the command is ``ear_tasks.teleop_target`` of the controller's
  offset from the action's start (Sensitive scales it by 1/4, each active flag holds that degree of
  freedom at the arm's measured pose at the action's start: the virtual fixture acts on the
  command, the arm's tracking error is what remains of the tremor in a held DOF). The hand servos
  its command (it knows where its controller is), not the measured tool, which lags.
- snap(plane): the command moves from the measured start pose to ``ear_tasks.snap_target`` along
  a straight line and the shortest rotation, at ``snap_speed`` / ``snap_rot_speed`` (the
  kinematic plant's duration), then holds it.

The action ends when the MEASURED tool pose is within ``pos_tol`` / ``rot_tol`` of the goal in the
free degrees of freedom (``ear_arena.within``), or after ``action_timeout``; its duration is the
number of operator steps times ``dt`` (the kinematic plant's snap duration is not quantised).
Extra records per action (``ear_arena.run_actions``): ``reached``, ``held_error`` (6,) the
largest deviation over the action of the measured pose from its start in each DOF (x, y, z, roll,
pitch, yaw; ``ear_arena.free_error``), ``controller`` (6,) the controller's final offset (position,
rotation vector, tremor included).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtele import _validate, ear_tasks, planes as pl, sap
from jaxtele.sim import ear_arena as A
from jaxtele.sim import robots, trial
from jaxtele.sim.orientation import quat_mat, rotate_quat
from jaxtele.sim.tasks import Task, TaskSample
from jaxtele.tphsmm import Frames

__all__ = ["ArmPlant", "arm_plant"]


class ArmPlant(NamedTuple):
    """An arm of a registered scene as the EAR tool plant (static, hashable).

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

    def build(self, start, p: A.ArenaParams, n_steps: int):
        """(mjx.Data, pose(data) -> tool pose (4, 4), execute) for ``ear_arena.run_episode``."""
        _, _, robot = robots.load_scene(self.scene)
        task = _task(self)
        control = trial.ControlParams(dt=p.dt, n_substeps=self.n_substeps, n_iter=self.n_iter)
        home_rot = quat_mat(jnp.asarray(robot.arms[self.arm].home_quat, start.dtype))
        frame = jnp.asarray(self.frame, start.dtype)
        hold_pos = jnp.asarray([a.home_pos for a in robot.arms], start.dtype)
        hold_quat = jnp.asarray([a.home_quat for a in robot.arms], start.dtype)

        def to_world(T):
            tool_home = jnp.asarray(ear_tasks.HOME_ROT, T.dtype)
            q = rotate_quat(hold_quat[self.arm], ear_tasks.log_rot(T[:3, :3] @ tool_home.T))
            return hold_pos.at[self.arm].set(frame + T[:3, 3]), hold_quat.at[self.arm].set(q)

        pos0, quat0 = to_world(start)
        plant = trial.mjx_plant(task, _sample(pos0, quat0, self.scene), control, start.dtype)

        def pose(d):
            ee, rot = plant.observe(d)
            R = rot[self.arm] @ home_rot.T @ jnp.asarray(ear_tasks.HOME_ROT, rot.dtype)
            return pl.pose(R.astype(start.dtype), (ee[self.arm] - frame).astype(start.dtype))

        def track(d, T):
            targets, quats = to_world(T)
            return plant.step_pose(d, targets, quats)

        def execute(key, d, goal, index, normal, centroid, active):
            return _motion(key, d, goal, index, normal, centroid, active, pose, track, p, n_steps)

        return plant.state, pose, execute


def _task(arm: ArmPlant) -> Task:
    _, _, robot = robots.load_scene(arm.scene)
    return Task(name="ear_arm", scene=arm.scene, n_goals=1, n_frames=1, n_arms=len(robot.arms), timeout=0.0,
                success_condition="reached", hold_time=0.0, phases=(), condition_names=("reached",),
                start_ik_iters=arm.start_ik_iters, rot_weight=1.0, params={})


def _sample(pos, quat, scene) -> TaskSample:
    """The MJX plant's start: the arms' end-effector poses pos (A, 3), quat (A, 4); grippers open."""
    mj_model, _, _ = robots.load_scene(scene)
    n_arms, dtype = pos.shape[0], pos.dtype
    bodies = np.flatnonzero(mj_model.body_mocapid >= 0)
    bodies = bodies[np.argsort(mj_model.body_mocapid[bodies])]       # the scene's mocap bodies where its XML puts them
    return TaskSample(goals=pos[:1], goal_frames=Frames(jnp.eye(3, dtype=dtype)[None, None], pos[:1, None]),
                      goal_index=jnp.int32(0), arm=jnp.int32(0), ee_start=pos, hold_pos=pos, ee_quat=quat,
                      ee_rot=jax.vmap(quat_mat)(quat), gripper=jnp.zeros(n_arms, dtype),
                      mocap_pos=jnp.asarray(mj_model.body_pos[bodies], dtype),
                      mocap_quat=jnp.asarray(mj_model.body_quat[bodies], dtype),
                      extras={})


def _motion(key, d, goal, index, normal, centroid, active, pose, track, p: A.ArenaParams, n_steps: int):
    """One action on the arm (module docstring): (data, duration (s), records)."""
    T0 = pose(d)
    dtype = T0.dtype
    is_snap = index >= sap.N_TELEOP
    params = jnp.asarray(sap.TELEOP_PARAMS)[jnp.minimum(index, sap.N_TELEOP - 1)]
    scale = jnp.where(params[0] == 1, 0.25, 1.0).astype(dtype)
    flags = jnp.where(is_snap, 0, params[1:])
    j = jnp.clip(index - sap.N_TELEOP, 0, normal.shape[0] - 1)
    snap_goal, t_snap = A.snap_motion(T0, normal[j], centroid[j], p)
    target = jnp.where(is_snap, snap_goal, goal)
    w_snap = ear_tasks.log_rot(snap_goal[:3, :3] @ T0[:3, :3].T)
    noise = jax.random.normal(key, (n_steps, 6), dtype) * jnp.concatenate(
        [jnp.full(3, p.tremor), jnp.full(3, p.tremor_rot)]).astype(dtype)
    no_flags = jnp.zeros(6, jnp.int32)

    def body(c):
        k, cmd, ctl_p, ctl_w, d, _, dev = c
        n_k = noise[k]
        e_p = goal[:3, 3] - cmd[:3, 3]
        e_r = ear_tasks.log_rot(goal[:3, :3] @ cmd[:3, :3].T)
        ctl_p = ctl_p + A.clip_norm(e_p / scale, p.hand_speed * p.dt)
        ctl_w = ctl_w + A.clip_norm(e_r / scale, p.hand_rot_speed * p.dt)
        cmd_tel = ear_tasks.teleop_target(T0, ctl_p + n_k[:3], ear_tasks.exp_rot(ctl_w + n_k[3:]), params)
        s = jnp.minimum(1.0, (k + 1) * p.dt / jnp.maximum(t_snap, 1e-9)).astype(dtype)
        cmd_snap = pl.pose(ear_tasks.exp_rot(s * w_snap) @ T0[:3, :3], T0[:3, 3] + s * (snap_goal[:3, 3] - T0[:3, 3]))
        cmd = jnp.where(is_snap, cmd_snap, cmd_tel).astype(dtype)
        d = track(d, cmd)
        T = pose(d)
        e_p0, e_a0 = A.free_error(T, T0, no_flags)
        dev = jnp.maximum(dev, jnp.abs(jnp.concatenate([e_p0, e_a0])))
        return k + 1, cmd, ctl_p, ctl_w, d, A.within(T, target, flags, p), dev

    def cond(c):
        return (c[0] < n_steps) & ~c[5]

    zero = jnp.zeros(3, dtype)
    done0 = ~active | A.within(T0, target, flags, p)
    k, _, ctl_p, ctl_w, d, done, dev = jax.lax.while_loop(
        cond, body, (jnp.int32(0), T0, zero, zero, d, done0, jnp.zeros(6, dtype)))
    last = noise[jnp.maximum(k - 1, 0)] * (k > 0)
    controller = jnp.concatenate([ctl_p + last[:3], ear_tasks.log_rot(ear_tasks.exp_rot(ctl_w + last[3:]))])
    return d, k.astype(dtype) * p.dt, {"reached": done, "held_error": dev, "controller": controller}


def arm_plant(scene: str = "collimator", frame=(-0.1, 0.0, 0.75), dt: float = 0.05, *, arm: int = 0, n_iter: int = 3,
              start_ik_iters: int = 60) -> ArmPlant:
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
    return ArmPlant(scene=scene, arm=arm, frame=tuple(float(v) for v in frame),
                    n_iter=_validate.positive_int("n_iter", n_iter),
                    start_ik_iters=_validate.positive_int("start_ik_iters", start_ik_iters, 0), n_substeps=n_substeps)

