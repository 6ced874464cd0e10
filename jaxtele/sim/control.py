"""End-effector control: damped least-squares IK on MJX kinematics -> joint position actuators.

A control step (``control_step``) takes end-effector targets for every arm, runs a few damped
least-squares IK iterations from the measured joint angles, limits the joint-target rate to the
arms' speed limits, writes the targets (and the grippers' open/close commands) to ``data.ctrl`` and
advances the physics by ``n_substeps`` MJX steps (50 Hz control over 500 Hz physics: 10).

Everything here is pure and works under jit, vmap (over worlds: batch ``data`` and the targets) and
grad (through the IK: finite gradients with respect to targets and damping).  ``Arm`` / ``Robot``
are static (hashable) arguments.

Conventions: quaternions are MuJoCo's (w, x, y, z); positions and orientations are in the world
frame; orientation errors are rotation vectors (axis * angle, rad).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import ArrayLike

from jaxtele.kernels.small_linalg import cho_solve_unrolled
from jaxtele.sim.robots import Arm, Robot, mjx

# ---------------------------------------------------------------------------------------------
# quaternions


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product of (4,) quaternions (w, x, y, z)."""
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    return jnp.concatenate([jnp.array([aw * bw - av @ bv]), aw * bv + bw * av + jnp.cross(av, bv)])


def quat_conj(q: jax.Array) -> jax.Array:
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_error(target: jax.Array, current: jax.Array) -> jax.Array:
    """Rotation vector (3,) of ``target * conj(current)``: the world-frame rotation that takes
    ``current`` to ``target`` along the shorter way; zero for equal orientations."""
    q = quat_mul(target, quat_conj(current))
    q = jnp.where(q[0] < 0, -q, q)  # q and -q are one rotation; take the one with angle <= pi
    v = q[1:]
    n2 = v @ v
    small = n2 < 1e-12
    n = jnp.sqrt(jnp.where(small, 1.0, n2))  # guarded: sqrt'(0) would poison the gradient
    angle_over_n = jnp.where(small, 2.0 / jnp.maximum(q[0], 1e-6), 2.0 * jnp.arctan2(n, q[0]) / n)
    return angle_over_n * v


# ---------------------------------------------------------------------------------------------
# kinematics


def _as_arms(arms) -> tuple[Arm, ...]:
    return (arms,) if isinstance(arms, Arm) else tuple(arms)


def _kinematics(mjx_model, qpos, data):
    d = mjx.make_data(mjx_model) if data is None else data
    return mjx.kinematics(mjx_model, d.replace(qpos=qpos))


def _site_pose(mjx_model, d, site: int):
    """World position (3,) and quaternion (4,) of a site from kinematics output ``d``."""
    body = int(mjx_model.site_bodyid[site])
    return d.site_xpos[site], quat_mul(d.xquat[body], mjx_model.site_quat[site])


def ee_poses(
    mjx_model: mjx.Model, qpos: jax.Array, arms: Arm | Sequence[Arm], data: mjx.Data | None = None
) -> tuple[jax.Array, jax.Array]:
    """End-effector poses: pos (A, 3), quat (A, 4) for ``arms`` (an Arm or a sequence of A Arms)
    at joint configuration ``qpos (nq,)``.  ``data`` (optional) supplies mocap poses."""
    d = _kinematics(mjx_model, qpos, data)
    poses = [_site_pose(mjx_model, d, a.ee_site) for a in _as_arms(arms)]
    return jnp.stack([p for p, _ in poses]), jnp.stack([q for _, q in poses])


def _arm_jacobian(d, arm: Arm, site_pos):
    """Geometric Jacobian (6, J) of the arm's end-effector site, rows (linear; angular), from the
    world joint axes and anchors that kinematics computes (all arm joints are hinges on the
    site's chain, checked when the robot is built)."""
    idx = np.asarray(arm.jnt_ids)
    axis, anchor = d.xaxis[idx], d.xanchor[idx]
    jp = jnp.cross(axis, site_pos[None, :] - anchor)
    return jnp.concatenate([jp.T, axis.T], axis=0)


# ---------------------------------------------------------------------------------------------
# inverse kinematics


def _ik_step(mjx_model, qpos, arms, tp, tq, data, damping=0.05, step_size=1.0, rot_weight=1.0, max_step=0.5):
    # one damped least-squares step of every arm (see solve_ik) toward tp (A, 3), tq (A, 4)
    dtype = qpos.dtype
    d = _kinematics(mjx_model, qpos, data)
    qpos = d.qpos
    for i, arm in enumerate(arms):
        p, q = _site_pose(mjx_model, d, arm.ee_site)
        w = jnp.concatenate([jnp.ones(3, p.dtype), jnp.full(3, rot_weight, p.dtype)])
        e = w * jnp.concatenate([tp[i] - p, quat_error(tq[i], q)])
        jac = w[:, None] * _arm_jacobian(d, arm, p)
        a = jac @ jac.T + (damping**2 + 1e-12) * jnp.eye(6, dtype=p.dtype)
        dq = jac.T @ cho_solve_unrolled(a, e)
        dq = dq * jnp.minimum(1.0, max_step / (jnp.max(jnp.abs(dq)) + 1e-12))
        idx = np.asarray(arm.qpos_idx)
        lo, hi = np.asarray(arm.lo, dtype), np.asarray(arm.hi, dtype)
        qpos = qpos.at[idx].set(jnp.clip(qpos[idx] + step_size * dq, lo, hi).astype(dtype))
    return qpos


def solve_ik(
    mjx_model: mjx.Model,
    qpos: jax.Array,
    arms: Arm | Sequence[Arm],
    target_pos: ArrayLike,
    target_quat: ArrayLike | None = None,
    n_iter: int = 4,
    data: mjx.Data | None = None,
    **step: float,
) -> jax.Array:
    """``n_iter`` (static) damped least-squares steps from the seed ``qpos (nq,)``: returns qpos (nq,).

    arms: an Arm (then target_pos (3,), target_quat (4,)) or a sequence of A Arms (target_pos
    (A, 3), target_quat (A, 4)).  target_quat None holds the orientation the arms have at the seed
    (not re-read at every iterate, so it does not drift).  A step, per arm, with e = [target_pos -
    p; rot_weight * quat_error(target_quat, q)] and the row-weighted Jacobian J (6, J):
    dq = J' (J J' + damping^2 I)^-1 e, scaled so that max|dq| <= max_step [rad], then
    q <- clip(q + step_size * dq, lo, hi).  step: damping (default 0.05), step_size (1.0),
    rot_weight [m/rad] (1.0; trades orientation against position error, 0 gives position-only IK),
    max_step (0.5).  Arms do not share joints, so the per-arm solves equal one solve of the
    stacked system.  Differentiable end to end (lax.scan; clipping at a limit gives a zero gradient
    for that joint).
    """
    arms_t = _as_arms(arms)
    if target_quat is None:
        _, target_quat = ee_poses(mjx_model, qpos, arms_t, data)
    dtype = qpos.dtype
    tp = jnp.reshape(jnp.asarray(target_pos, dtype), (len(arms_t), 3))
    tq = jnp.reshape(jnp.asarray(target_quat, dtype), (len(arms_t), 4))

    def body(q, _):
        return _ik_step(mjx_model, q, arms_t, tp, tq, data, **step), None

    q, _ = lax.scan(body, qpos, None, length=n_iter)
    return q


# ---------------------------------------------------------------------------------------------
# closed-loop control step


def gripper_ctrl(ctrl: jax.Array, arms: Sequence[Arm], commands: ArrayLike) -> jax.Array:
    """Write gripper targets into ``ctrl (nu,)``: commands (A,) in [0, 1], 0 open, 1 closed
    (clipped; intermediate values interpolate the finger targets).  Arms without gripper skip."""
    for i, arm in enumerate(arms):
        if not arm.gripper_actuator_idx:
            continue
        c = jnp.clip(commands[i], 0.0, 1.0)
        op, cl = np.asarray(arm.gripper_open), np.asarray(arm.gripper_closed)
        ctrl = ctrl.at[np.asarray(arm.gripper_actuator_idx)].set((op + c * (cl - op)).astype(ctrl.dtype))
    return ctrl


def rate_limited_ctrl(robot: Robot, ctrl: jax.Array, q: jax.Array, control_dt: float = 0.02) -> jax.Array:
    """Actuator targets ``ctrl (nu,)`` moved from their previous values toward the joint solution
    ``q (nq,)``, each arm's step scaled so that no joint moves more than vel_limit * control_dt."""
    for arm in robot.arms:
        act = np.asarray(arm.actuator_idx)
        prev = ctrl[act]
        delta = q[np.asarray(arm.qpos_idx)] - prev
        # one scale for the whole arm keeps the direction of the joint-space step, hence the
        # end effector's path and orientation, where clipping joint by joint would distort them
        ratio = jnp.abs(delta) / (np.asarray(arm.vel_limit) * control_dt)
        ctrl = ctrl.at[act].set((prev + delta / jnp.maximum(1.0, jnp.max(ratio))).astype(ctrl.dtype))
    return ctrl


def control_step(
    mjx_model: mjx.Model,
    robot: Robot,
    data: mjx.Data,
    target_pos: ArrayLike,
    target_quat: ArrayLike | None = None,
    gripper: ArrayLike | None = None,
    n_substeps: int = 10,
    n_iter: int = 3,
    **ik: float,
) -> mjx.Data:
    """One control period: IK -> rate-limited joint targets (+ gripper) -> n_substeps mjx.step.

    data: mjx.Data of one world; target_pos (A, 3); target_quat (A, 4) or None: keep the arms'
    home orientation (Arm.home_quat).  Holding "the current orientation" instead would let the
    orientation drift with every step's tracking error (nothing remembers where it started) and
    can walk the arm into a singular pose; pass explicit quaternions for other orientations.
    gripper (A,) in [0, 1] (0 open, 1 closed) or None (leave the fingers' targets).  robot,
    n_substeps, n_iter static; ik: ``solve_ik``'s damping, step_size, rot_weight, max_step (its
    defaults where not given).  The control period is n_substeps * timestep (10 * 2 ms = 50 Hz).

    IK (solve_ik seeded at the measured data.qpos) gives the joint solution; each arm's joint
    target then moves from its previous value (data.ctrl) toward it, the whole arm's step scaled
    down so that no joint moves more than vel_limit * control period [rad] (``rate_limited_ctrl``):
    commanded joint speeds respect the robots' data-sheet limits.  Returns the data after the last
    substep.
    """
    if target_quat is None:
        target_quat = jnp.asarray(np.array([a.home_quat for a in robot.arms]), data.qpos.dtype)
    q = solve_ik(mjx_model, data.qpos, robot.arms, target_pos, target_quat, n_iter, data=data, **ik)
    return joint_control_step(mjx_model, robot, data, q, gripper, n_substeps)


def joint_control_step(
    mjx_model: mjx.Model,
    robot: Robot,
    data: mjx.Data,
    q_target: jax.Array,
    gripper: ArrayLike | None = None,
    n_substeps: int = 10,
) -> mjx.Data:
    """One control period from a joint command: ``q_target (nq,)`` (the arms' joint positions)
    -> rate-limited actuator targets (``rate_limited_ctrl``) (+ gripper (A,) in [0, 1], or None:
    leave the fingers' targets) -> ``n_substeps`` (static) mjx.step. The tail of ``control_step``,
    and the step of drivers that blend in joint space (paper 001 Sec. III-C). Returns the data
    after the last substep."""
    dt = n_substeps * mjx_model.opt.timestep
    ctrl = rate_limited_ctrl(robot, data.ctrl, q_target.astype(data.qpos.dtype), dt)
    if gripper is not None:
        ctrl = gripper_ctrl(ctrl, robot.arms, gripper)
    data = data.replace(ctrl=ctrl)

    def body(d, _):
        return mjx.step(mjx_model, d), None

    data, _ = lax.scan(body, data, None, length=n_substeps)
    return data
