"""Paper 001's depth-camera input: operator arm pose -> skeleton -> correspondence regression -> joints.

Paper 001 (Sec. III-A) tracks the operator with a Kinect and OpenNI: a skeleton of 15 points, each
with x, y, z translation and x, y, z, w rotation (105 features), mapped to Baxter's 2 x 7 arm joint
angles by "a simple linear regression model with no regularization" (``jaxtele.methods.correspondence``),
trained on a demonstrator who "mimics the robot's arm motions with his/her arms" while the robot
arm is moved "from a neutral arm position ... to a final position", validated on 30 % held-out data
with "an average variance between a predicted joint to the actual value in the validation set of
0.04 rad^2". The joint values of this regression are the teleoperation action A_tel of eq 12
(Sec. III-C: "A_tel,t is the joint values from the linear correspondence model").

The stage here, per control step (``Skeleton.update``, pure; the trial driver calls it when the
task's ``joint_input`` is a Skeleton, ``jaxtele.sim.trial``):

1. Operator pose. The operator mimics the robot: their arm takes the pose of the robot arm that
   puts the end effector at their intended point (the driver's IK of the operator's command,
   seeded at the robot's current joints). Their skeleton points are the robot arm's shoulder
   (``<arm>_lower_shoulder``), elbow (``<arm>_lower_elbow``) and hand (``<arm>_wrist``) body poses
   at that configuration, seen as a mirror image: the operator faces the robot (paper 001 Fig. 1:
   the Kinect stands in front of the robot and the demonstrator "can see both the Baxter robot and
   the goals"), so a point (x, y, z) of the robot frame appears at (2 mirror_x - x, y, z), a
   rotation R as S R S with S = diag(-1, 1, 1) (quaternion (w, x, -y, -z)), and the robot's left
   arm is the operator's right arm. Head, neck, torso, hips, knees and feet stand still at a
   standing pose (constant features). ``features`` gives the 105-vector in the order
   ``OPENNI_POINTS`` (``jaxtele.methods.correspondence.skeleton_features``).
2. Correspondence. joints_hat = features @ W + b (``jaxtele.methods.correspondence.predict``), fitted by
   ``fit`` on training poses of the training goals (never the test goals).
3. Residual joint error. A per-trial bias (N(0, bias_var) per joint, drawn at the trial start)
   plus temporally correlated noise, a stationary AR(1) process per joint
   n_{k+1} = rho n_k + sqrt(1 - rho^2) sigma e_k, rho = exp(-dt / corr_time), Var n_k = noise_var,
   Corr(n_k, n_{k+j}) = rho^j. Its total variance bias_var + noise_var defaults to paper 001's
   0.04 rad^2 (Sec. III-A, quoted above). The split (half per-trial bias: the operator's
   body and the "difficulty of calibrating a frame of reference for the operator" of the abstract;
   half correlated tracking noise) and corr_time = 0.5 s are OUR VALUES: the paper reports only the
   total. Fitted to a literature direct-mode time (experiments/calibrate_operator.py; values in
   experiments/results/operator_calibration.md) the split goes to its bound, all per-trial bias
   (0.04 + 0 rad^2), the setting of the realistic-operator runs. The regression's own error on the operator's (noise-free) mimicry is reported by ``fit``
   (``regression_mse``, small next to 0.04) and comes on top.
4. The active arm's 7 joints of joints_hat + error replace the pose's; the other arm keeps the
   pose's joints (paper 001 enables only the selected goal's arm controller).

Traced variances. ``PARAMETERS`` names the residual's two variances as traced parameters of the
closed loop, ``task.skeleton_bias_var`` and ``task.skeleton_noise_var`` (the config's ``[task]``
keys): ``jaxtele.engine.pipeline.parameters`` lists them when the config's task uses the skeleton, and the
trial driver replaces the stage's static values by the trial's traced ones (``Skeleton.with_values``),
so a sweep over them shares one compiled loop. The correlation time stays a static setting (it sets
the AR(1) coefficient).

Shapes: nbody bodies and nq joint positions of the scene's model; J = 14 regression outputs (both
arms, ``qpos_idx``). Everything is jit / vmap friendly; ``fit`` runs once on the host (CPU MuJoCo).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.typing import ArrayLike, DTypeLike

from jaxtele.core import _validate
from jaxtele.core.static import static_dataclass
from jaxtele.methods import correspondence
from jaxtele.sim import tasks

__all__ = [
    "OPENNI_POINTS",
    "PAPER001_JOINT_VARIANCE",
    "PARAMETERS",
    "SkeletonNoise",
    "NoiseState",
    "Skeleton",
    "ar1_coefficient",
    "noise_init",
    "noise_step",
    "features",
    "fit",
    "training_poses",
]

OPENNI_POINTS = (
    "head",
    "neck",
    "torso",
    "left_shoulder",
    "left_elbow",
    "left_hand",
    "right_shoulder",
    "right_elbow",
    "right_hand",
    "left_hip",
    "left_knee",
    "left_foot",
    "right_hip",
    "right_knee",
    "right_foot",
)
PAPER001_JOINT_VARIANCE = 0.04
"""rad^2: paper 001 Sec. III-A, the correspondence model's average validation variance per joint."""
PARAMETERS = {"task.skeleton_bias_var": "bias_var", "task.skeleton_noise_var": "noise_var"}
"""{traced parameter name: SkeletonNoise field} of the residual's variances (module docstring)."""

_ARM_BODIES = ("lower_shoulder", "lower_elbow", "wrist")  # shoulder, elbow, hand
# a standing operator facing the robot (robot frame, before mirroring), metres: OUR POSE (constant
# features: the linear regression gives them no weight)
_REST = {
    "head": (0.0, 0.0, 0.75),
    "neck": (0.0, 0.0, 0.55),
    "torso": (0.0, 0.0, 0.25),
    "left_hip": (0.0, 0.1, -0.1),
    "left_knee": (0.0, 0.1, -0.55),
    "left_foot": (0.0, 0.1, -1.0),
    "right_hip": (0.0, -0.1, -0.1),
    "right_knee": (0.0, -0.1, -0.55),
    "right_foot": (0.0, -0.1, -1.0),
}


class SkeletonNoise(NamedTuple):
    """The residual joint error (see the module docstring): bias_var rad^2 (per-trial bias, per
    joint), noise_var rad^2 (stationary AR(1) variance), corr_time s (AR(1) correlation time)."""

    bias_var: float = 0.5 * PAPER001_JOINT_VARIANCE
    noise_var: float = 0.5 * PAPER001_JOINT_VARIANCE
    corr_time: float = 0.5


class NoiseState(NamedTuple):
    """bias (J,), noise (J,) the AR(1) value of the current step, key: the per-step key."""

    bias: jax.Array
    noise: jax.Array
    key: jax.Array


def ar1_coefficient(corr_time: jax.Array, dt: jax.Array) -> jax.Array:
    """rho = exp(-dt / corr_time) of the AR(1) noise (0 for corr_time = 0: white noise)."""
    corr_time = jnp.asarray(corr_time)
    return jnp.where(corr_time > 0, jnp.exp(-dt / jnp.where(corr_time > 0, corr_time, 1.0)), 0.0)


def noise_init(key: jax.Array, noise: SkeletonNoise, n_joints: int, dtype: DTypeLike = jnp.float32) -> NoiseState:
    """Per-trial bias ~ N(0, bias_var I) and the AR(1) start ~ N(0, noise_var I) (stationary)."""
    k_bias, k_noise, k_run = jax.random.split(key, 3)
    bias = jnp.sqrt(jnp.asarray(noise.bias_var, dtype)) * jax.random.normal(k_bias, (n_joints,), dtype)
    n0 = jnp.sqrt(jnp.asarray(noise.noise_var, dtype)) * jax.random.normal(k_noise, (n_joints,), dtype)
    return NoiseState(bias, n0, k_run)


def noise_step(state: NoiseState, noise: SkeletonNoise, dt: float | jax.Array) -> tuple[NoiseState, jax.Array]:
    """The joint error of this step, bias + n_k (J,), and the state holding n_{k+1}."""
    key, k = jax.random.split(state.key)
    dtype = state.noise.dtype
    rho = ar1_coefficient(jnp.asarray(noise.corr_time, dtype), jnp.asarray(dt, dtype))
    sigma = jnp.sqrt(jnp.asarray(noise.noise_var, dtype))
    nxt = rho * state.noise + jnp.sqrt(1.0 - rho * rho) * sigma * jax.random.normal(k, state.noise.shape, dtype)
    return NoiseState(state.bias, nxt, key), state.bias + state.noise


def _reflect_quat_wxyz(q):
    # S R S with S = diag(-1, 1, 1): quaternion (w, x, y, z) -> (w, x, -y, -z)
    return q * jnp.asarray([1.0, 1.0, -1.0, -1.0], q.dtype)


@static_dataclass
class Skeleton:
    """The skeleton stage of one scene (see the module docstring), static and hashed by value.

    body_ids: ((3 ints),) per arm of ``robot.arms``: its shoulder, elbow and hand bodies;
    arm_names: the robot's arm names ("left", "right"); qpos_idx: (J,) qpos indices of the
    regression's outputs, arm by arm; arm_of_output: (J,) the arm of each output; mirror_x: m, the
    mirror plane between robot and operator; W (105, J), b (J,): the correspondence model;
    noise: SkeletonNoise; regression_mse: rad^2, the fitted model's validation mean squared error
    on noise-free mimicry (``fit``).
    """

    body_ids: tuple
    arm_names: tuple
    qpos_idx: tuple
    arm_of_output: tuple
    mirror_x: float
    W: np.ndarray
    b: np.ndarray
    noise: SkeletonNoise = SkeletonNoise()
    regression_mse: float = 0.0

    @property
    def model(self) -> correspondence.CorrespondenceModel:
        return correspondence.CorrespondenceModel(jnp.asarray(self.W), jnp.asarray(self.b))

    def with_values(self, values: Mapping[str, ArrayLike]) -> Skeleton:
        """The stage with the residual variances of ``values`` ({name: ()}, traced or not) where
        they name ``PARAMETERS``; itself when they name none (the trial driver's override)."""
        given = {field: values[name] for name, field in PARAMETERS.items() if name in values}
        if not given:
            return self
        return dataclasses.replace(self, noise=self.noise._replace(**given))

    def init(self, key: jax.Array, dtype: DTypeLike = jnp.float32) -> NoiseState:
        return noise_init(key, self.noise, len(self.qpos_idx), dtype)

    def update(
        self,
        state: NoiseState,
        xpos: jax.Array,
        xquat: jax.Array,
        q_pose: jax.Array,
        arm: jax.Array,
        dt: float | jax.Array,
    ) -> tuple[NoiseState, jax.Array]:
        """(state, q_tel (nq,)): the joint command of the operator whose mimicked pose is
        ``q_pose (nq,)`` with body poses xpos (nbody, 3), xquat (nbody, 4) (MuJoCo wxyz); arm: ()
        int, the active arm's index."""
        dtype = q_pose.dtype
        f = features(self, xpos.astype(dtype), xquat.astype(dtype))
        joints = correspondence.predict(
            correspondence.CorrespondenceModel(jnp.asarray(self.W, dtype), jnp.asarray(self.b, dtype)), f
        )
        state, err = noise_step(state, self.noise, dt)
        idx = np.asarray(self.qpos_idx)
        mine = jnp.asarray(np.asarray(self.arm_of_output)) == arm
        q = q_pose.at[idx].set(jnp.where(mine, joints + err.astype(dtype), q_pose[idx]))
        return state, q


def features(sk: Skeleton, xpos: jax.Array, xquat: jax.Array) -> jax.Array:
    """The operator's 105 skeleton features (``OPENNI_POINTS`` order) from the robot's body poses
    xpos (nbody, 3), xquat (nbody, 4) at the mimicked configuration (module docstring, step 1)."""
    dtype = xpos.dtype
    m = jnp.asarray([2.0 * sk.mirror_x, 0.0, 0.0], dtype)
    s = jnp.asarray([-1.0, 1.0, 1.0], dtype)
    pos, quat = {}, {}
    for name, p in _REST.items():
        pos[name] = m + s * jnp.asarray(p, dtype)
        quat[name] = jnp.asarray([0.0, 0.0, 0.0, 1.0], dtype)
    mid = {"left": "right", "right": "left"}  # the robot's left arm is the operator's right
    for arm, ids in zip(sk.arm_names, sk.body_ids):
        for point, i in zip(("shoulder", "elbow", "hand"), ids):
            key = f"{mid[arm]}_{point}"
            pos[key] = m + s * xpos[i]
            q = _reflect_quat_wxyz(xquat[i])
            quat[key] = jnp.concatenate([q[1:], q[:1]])  # OpenNI order x, y, z, w
    return correspondence.skeleton_features(
        jnp.stack([pos[n] for n in OPENNI_POINTS]), jnp.stack([quat[n] for n in OPENNI_POINTS])
    )


# ----------------------------------------------------------------------------- fitting (host)


def _ik_cpu(mj, d, arm, target, iters=15, damping=0.05, max_step=0.5):
    """Position-only damped least squares from d.qpos (the driver's IK, on CPU MuJoCo)."""
    idx, dof = np.asarray(arm.qpos_idx), np.asarray(arm.dof_idx)
    jp = np.zeros((3, mj.nv))
    for _ in range(iters):
        mujoco.mj_kinematics(mj, d)
        mujoco.mj_comPos(mj, d)
        e = target - d.site_xpos[arm.ee_site]
        mujoco.mj_jacSite(mj, d, jp, None, arm.ee_site)
        J = jp[:, dof]
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(3), e)
        dq *= min(1.0, max_step / (np.max(np.abs(dq)) + 1e-12))
        d.qpos[idx] = np.clip(d.qpos[idx] + dq, arm.lo, arm.hi)
    mujoco.mj_kinematics(mj, d)


def training_poses(
    scene: str, train_goals: ArrayLike, n_per_goal: int = 32, jitter: float = 0.05, seed: int = 0
) -> np.ndarray:
    """(N, nq) robot configurations of the correspondence training data: each arm moved from its
    neutral pose toward each of its training goals (paper 001: "from a neutral arm position ... to
    a final position"), along the straight line with a N(0, jitter^2) per-axis offset of every
    waypoint, solved by IK continued from the previous waypoint; the two arms' samples are paired
    row by row. train_goals: (A * G_arm, 3), the arms' goals in order."""
    info = tasks.scene_info(scene)
    mj, robot = info.mj_model, info.robot
    goals = np.asarray(train_goals, np.float64).reshape(len(robot.arms), -1, 3)
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(mj)
    per_arm = []
    for a, arm in enumerate(robot.arms):
        rows = []
        for g in goals[a]:
            d.qpos[:] = robot.home_qpos
            start = np.asarray(arm.home_pos)
            for tau in np.linspace(0.0, 1.0, n_per_goal + 1)[1:]:
                target = start + tau * (g - start) + jitter * rng.standard_normal(3)
                _ik_cpu(mj, d, arm, target)
                rows.append(d.qpos[np.asarray(arm.qpos_idx)].copy())
        per_arm.append(np.array(rows))
    q = np.tile(np.asarray(robot.home_qpos, np.float64), (per_arm[0].shape[0], 1))
    for arm, rows in zip(robot.arms, per_arm):
        q[:, np.asarray(arm.qpos_idx)] = rows[rng.permutation(rows.shape[0])]
    return q


def fit(
    scene: str,
    train_goals: ArrayLike,
    *,
    noise: SkeletonNoise = SkeletonNoise(),
    mirror_x: float = 1.25,
    n_per_goal: int = 32,
    seed: int = 0,
) -> tuple[Skeleton, correspondence.CorrespondenceReport]:
    """Fit the correspondence regression on the operator's mimicry of training poses
    (``training_poses``; 30 % held out, paper 001 Sec. III-A) and return the ``Skeleton`` stage and
    the ``jaxtele.methods.correspondence.CorrespondenceReport``. noise: SkeletonNoise (variances >= 0,
    corr_time >= 0); mirror_x: m. Cached per arguments (a task rebuilt from the same settings gets
    the same stage)."""
    goals = _validate.array("train_goals", train_goals, (None, 3))
    noise = SkeletonNoise(
        *(float(_validate.positive_float(f"noise.{k}", v, strict=False)) for k, v in zip(SkeletonNoise._fields, noise))
    )
    return _fit(
        scene,
        tuple(map(tuple, goals.tolist())),
        noise,
        float(_validate.array("mirror_x", mirror_x, ())),
        _validate.positive_int("n_per_goal", n_per_goal),
        int(seed),
    )


@functools.lru_cache(maxsize=16)
def _fit(scene: str, train_goals, noise, mirror_x, n_per_goal, seed):
    info = tasks.scene_info(scene)
    mj, robot = info.mj_model, info.robot
    body_ids = tuple(tuple(int(mj.body(f"{arm.name}_{b}").id) for b in _ARM_BODIES) for arm in robot.arms)
    qpos_idx = tuple(int(i) for arm in robot.arms for i in arm.qpos_idx)
    arm_of = tuple(a for a, arm in enumerate(robot.arms) for _ in arm.qpos_idx)
    q = training_poses(scene, train_goals, n_per_goal=n_per_goal, seed=seed)
    d = mujoco.MjData(mj)
    xpos, xquat = [], []
    for row in q:
        d.qpos[:] = row
        mujoco.mj_kinematics(mj, d)
        xpos.append(d.xpos.copy())
        xquat.append(d.xquat.copy())
    shell = Skeleton(
        body_ids,
        tuple(a.name for a in robot.arms),
        qpos_idx,
        arm_of,
        mirror_x,
        np.zeros((correspondence.N_FEATURES, len(qpos_idx))),
        np.zeros(len(qpos_idx)),
        noise,
    )
    X = np.asarray(
        jax.vmap(lambda p, r: features(shell, p, r))(jnp.asarray(np.array(xpos)), jnp.asarray(np.array(xquat)))
    )
    model, report = correspondence.fit(jax.random.PRNGKey(seed), X, q[:, np.asarray(qpos_idx)])
    W, b = np.asarray(model.W, np.float64), np.asarray(model.b, np.float64)
    mse = float(report.mean_val_variance)
    if not math.isfinite(mse):
        raise ValueError("train_goals: the correspondence fit is not finite")
    return Skeleton(body_ids, shell.arm_names, qpos_idx, arm_of, mirror_x, W, b, noise, mse), report
