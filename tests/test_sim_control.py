"""End-effector control: quaternion error vs SciPy, the IK Jacobian vs CPU mujoco.mj_jacSite,
IK reaching FK-sampled targets within limits, gradients through the IK vs finite differences,
control_step tracking, rate limits and gripper, and batched trials kept apart.

MJX compiles slowly on CPU: every jitted function below is module level and sees one shape."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxtele.sim import control, robots

N_TARGETS = 6  # one batch size for every vmapped IK call, so each robot's IK compiles once
N_IK = 40  # iterations for the reach test (a control step uses 3-5, warm-started)


@pytest.fixture(scope="module")
def reach():
    return robots.load_scene("reach")


@pytest.fixture(scope="module")
def pointing():
    return robots.load_scene("pointing")


def _sample_configs(robot, rng, n, spread):
    """(n, nq) configurations: home plus uniform offsets of +-spread on every arm joint, clipped."""
    qs = np.tile(np.array(robot.home_qpos), (n, 1))
    for arm in robot.arms:
        idx = list(arm.qpos_idx)
        qs[:, idx] = np.clip(qs[:, idx] + rng.uniform(-spread, spread, (n, len(idx))), arm.lo, arm.hi)
    return qs


def _cpu_ee(mj_model, robot, q):
    """End-effector positions (A, 3) and rotation matrices (A, 3, 3) by CPU MuJoCo."""
    d = mujoco.MjData(mj_model)
    d.qpos[:] = q
    mujoco.mj_kinematics(mj_model, d)
    return (
        np.array([d.site_xpos[a.ee_site] for a in robot.arms]),
        np.array([d.site_xmat[a.ee_site].reshape(3, 3) for a in robot.arms]),
    )


@functools.partial(jax.jit, static_argnames=("robot",))
def _solve_batch(mjx_model, robot, q0, target_pos, target_quat):
    return jax.vmap(lambda p, q: control.solve_ik(mjx_model, q0, robot.arms, p, q, n_iter=N_IK))(
        target_pos, target_quat
    )


@functools.partial(jax.jit, static_argnames=("robot",))
def _fk_batch(mjx_model, robot, qs):
    return jax.vmap(lambda q: control.ee_poses(mjx_model, q, robot.arms))(qs)


# ------------------------------------------------------------------ quaternions and Jacobian


def test_quat_error_matches_scipy_rotation_vector():
    rng = np.random.default_rng(0)
    r_t, r_c = Rotation.random(20, random_state=1), Rotation.random(20, random_state=2)
    wxyz = lambda r: np.roll(r.as_quat(), 1, axis=-1)  # SciPy is (x, y, z, w)
    sign = rng.choice([-1.0, 1.0], (20, 1))  # q and -q are the same rotation
    err = jax.jit(jax.vmap(control.quat_error))
    got = err(jnp.asarray(wxyz(r_t) * sign), jnp.asarray(wxyz(r_c)))
    np.testing.assert_allclose(got, (r_t * r_c.inv()).as_rotvec(), atol=1e-10)
    same = err(jnp.asarray(wxyz(r_c)), jnp.asarray(wxyz(r_c)))
    np.testing.assert_allclose(same, 0.0, atol=1e-12)
    # at zero error (the IK's fixed point) the gradient stays finite: it is 2 * (identity) there
    g = jax.jit(jax.jacobian(lambda q, q0: control.quat_error(q, q0)))(
        jnp.asarray(wxyz(r_c)[0]), jnp.asarray(wxyz(r_c)[0])
    )
    assert np.all(np.isfinite(g))


def test_jacobian_matches_mj_jac_site(reach):
    mj_model, mjx_model, robot = reach
    q = _sample_configs(robot, np.random.default_rng(3), 1, 1.0)[0]

    @jax.jit
    def jacs(mjx_model, q):
        d = control._kinematics(mjx_model, q, None)
        return [control._arm_jacobian(d, a, d.site_xpos[a.ee_site]) for a in robot.arms]

    d = mujoco.MjData(mj_model)
    d.qpos[:] = q
    mujoco.mj_forward(mj_model, d)
    for arm, j in zip(robot.arms, jacs(mjx_model, jnp.asarray(q))):
        jp, jr = np.zeros((3, mj_model.nv)), np.zeros((3, mj_model.nv))
        mujoco.mj_jacSite(mj_model, d, jp, jr, arm.ee_site)
        np.testing.assert_allclose(j, np.vstack([jp, jr])[:, list(arm.dof_idx)], atol=1e-10)


# ------------------------------------------------------------------ IK


@pytest.mark.parametrize("scene", ["reach", "pointing"])
def test_ik_reaches_fk_sampled_targets(scene, reach, pointing):
    mj_model, mjx_model, robot = {"reach": reach, "pointing": pointing}[scene]
    qs = _sample_configs(robot, np.random.default_rng(4), N_TARGETS, 0.6)
    ref = [_cpu_ee(mj_model, robot, q) for q in qs]
    target_pos = np.array([p for p, _ in ref])
    target_quat = np.array([[Rotation.from_matrix(r).as_quat()[[3, 0, 1, 2]] for r in rs] for _, rs in ref])
    q0 = jnp.asarray(robot.home_qpos)
    sol = np.asarray(_solve_batch(mjx_model, robot, q0, target_pos, target_quat))
    for k in range(N_TARGETS):
        pos, mat = _cpu_ee(mj_model, robot, sol[k])
        assert np.linalg.norm(pos - target_pos[k], axis=-1).max() < 0.01
        for a in range(len(robot.arms)):
            angle = np.linalg.norm(Rotation.from_matrix(mat[a] @ ref[k][1][a].T).as_rotvec())
            assert angle < 0.02
    # joint limits and untouched non-arm joints
    for arm in robot.arms:
        qa = sol[:, list(arm.qpos_idx)]
        assert np.all(qa >= np.array(arm.lo) - 1e-12) and np.all(qa <= np.array(arm.hi) + 1e-12)
    other = np.setdiff1d(np.arange(robot.nq), np.concatenate([a.qpos_idx for a in robot.arms]))
    np.testing.assert_array_equal(sol[:, other], np.broadcast_to(np.asarray(q0)[other], (N_TARGETS, len(other))))


def test_ik_respects_limits_on_unreachable_targets(pointing):
    mj_model, mjx_model, robot = pointing
    # far outside the workspace: the solve stretches the arms into their limits, never past them
    far = np.tile(np.array([[2.5, 2.0, 1.5], [2.5, -2.0, -1.5]]), (N_TARGETS, 1, 1))
    far = far * np.linspace(0.5, 1.5, N_TARGETS)[:, None, None]
    quat = np.tile(np.array([1.0, 0, 0, 0]), (N_TARGETS, 2, 1))
    sol = np.asarray(_solve_batch(mjx_model, robot, jnp.asarray(robot.home_qpos), far, quat))
    assert np.all(np.isfinite(sol))
    at_limit = False
    for arm in robot.arms:
        qa, lo, hi = sol[:, list(arm.qpos_idx)], np.array(arm.lo), np.array(arm.hi)
        assert np.all(qa >= lo) and np.all(qa <= hi)
        at_limit |= bool(np.any(np.isclose(qa, lo) | np.isclose(qa, hi)))
    assert at_limit


def test_ik_gradient_is_finite_and_matches_finite_differences(reach):
    _, mjx_model, robot = reach
    arm = robot.arms[0]
    q0 = jnp.asarray(robot.home_qpos)
    p0, quat0 = np.array(arm.home_pos), np.array(arm.home_quat)
    goal = p0 + np.array([0.05, -0.04, 0.03])

    @jax.jit
    def loss_and_grad(mjx_model, offset, damping):
        def loss(offset, damping):
            q = control.solve_ik(mjx_model, q0, arm, p0 + offset, quat0, n_iter=3, damping=damping)
            return jnp.sum((control.ee_poses(mjx_model, q, arm)[0][0] - goal) ** 2)

        return jax.value_and_grad(loss, argnums=(0, 1))(offset, damping)

    f = functools.partial(loss_and_grad, mjx_model)
    x, lam = np.array([0.02, 0.01, -0.01]), 0.1
    _, (g_x, g_lam) = f(x, lam)
    assert np.all(np.isfinite(g_x)) and np.isfinite(g_lam) and np.abs(g_x).max() > 0
    h, v = 1e-6, np.array([0.3, -0.5, 0.8])
    fd = (f(x + h * v, lam)[0] - f(x - h * v, lam)[0]) / (2 * h)
    np.testing.assert_allclose(np.dot(g_x, v), fd, rtol=1e-5, atol=1e-10)
    fd_lam = (f(x, lam + h)[0] - f(x, lam - h)[0]) / (2 * h)
    np.testing.assert_allclose(g_lam, fd_lam, rtol=1e-5, atol=1e-10)


# ------------------------------------------------------------------ control_step

N_SUB = 10


def _step(mjx_model, robot, data, target_pos, gripper):
    return control.control_step(mjx_model, robot, data, target_pos, None, gripper, n_substeps=N_SUB, n_iter=3)


# one compiled control step for the file (MJX compiles slowly): the batched one, as trials run it
_step_batch = jax.jit(jax.vmap(_step, in_axes=(None, None, 0, 0, 0)), static_argnames=("robot",))


def _committed(tree):
    # jit keys its cache on argument placement too: fresh arrays (make_data, jnp.stack) are
    # uncommitted, jit outputs committed, and mixing them would compile every step function twice
    return jax.device_put(tree, jax.devices()[0])


def _home_batch(mjx_model, robot, n):
    d0 = jax.device_get(robots.home_data(mjx_model, robot))  # NumPy leaves: no compile per leaf shape
    return _committed(jax.tree_util.tree_map(lambda x: np.stack([x] * n), d0))


def _row(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


@pytest.fixture(scope="module")
def tracking(reach):
    """Run 40 control steps (0.8 s) from home toward two FK-sampled targets (a batch of 2) with
    the grippers closing. Returns targets (2, A, 3) and the per-trial histories (41 Data each)."""
    mj_model, mjx_model, robot = reach
    q_goals = _sample_configs(robot, np.random.default_rng(5), 2, 0.5)
    targets = np.array([_cpu_ee(mj_model, robot, q)[0] for q in q_goals])
    data = _home_batch(mjx_model, robot, 2)
    hist = [data]
    for _ in range(40):
        hist.append(_step_batch(mjx_model, robot, hist[-1], targets, np.ones((2, 2))))
    hist = jax.device_get(hist)
    return targets, [[_row(d, i) for d in hist] for i in range(2)]


def test_control_step_drives_the_end_effectors_to_the_target(reach, tracking):
    mj_model, _, robot = reach
    targets, hists = tracking
    for target, hist in zip(targets, hists):
        err = [np.linalg.norm(_cpu_ee(mj_model, robot, np.asarray(d.qpos))[0] - target, axis=-1) for d in hist]
        assert err[0].min() > 0.05
        assert np.all(err[-1] < 0.01)
        assert np.all(np.isfinite(np.asarray(hist[-1].qvel)))
        # orientation kept: target_quat None holds the home orientation (the start pose here)
        r0 = _cpu_ee(mj_model, robot, np.asarray(hist[0].qpos))[1]
        r1 = _cpu_ee(mj_model, robot, np.asarray(hist[-1].qpos))[1]
        for a in range(2):
            assert np.linalg.norm(Rotation.from_matrix(r1[a] @ r0[a].T).as_rotvec()) < 0.01


def test_control_step_rate_limits_and_grippers(reach, tracking):
    mj_model, mjx_model, robot = reach
    _, (hist, _) = tracking
    dt = N_SUB * float(mjx_model.opt.timestep)
    ctrl = np.array([np.asarray(d.ctrl) for d in hist])
    moved = False
    for arm in robot.arms:
        dq = np.abs(np.diff(ctrl[:, list(arm.actuator_idx)], axis=0))
        assert np.all(dq <= np.array(arm.vel_limit) * dt * (1 + 1e-9))
        moved |= bool(np.any(dq >= np.array(arm.vel_limit) * dt * (1 - 1e-6)))
        fingers = list(arm.gripper_actuator_idx)
        np.testing.assert_allclose(ctrl[-1, fingers], arm.gripper_closed)
        q_f = np.asarray(hist[-1].qpos)[[mj_model.jnt_qposadr[mj_model.actuator_trnid[i, 0]] for i in fingers]]
        np.testing.assert_allclose(q_f, arm.gripper_closed, atol=2e-3)
    assert moved  # the limit was active at some step


def test_batched_control_step_keeps_trials_apart(reach):
    """A trial's step does not depend on the other trials of its batch: each of two trials stepped
    beside the other, beside itself, and in the swapped order gives the same state (the suite's one
    compiled control step is the batched one)."""
    mj_model, mjx_model, robot = reach
    rng = np.random.default_rng(6)
    targets = np.array([_cpu_ee(mj_model, robot, q)[0] for q in _sample_configs(robot, rng, 2, 0.5)])
    grip = np.array([[0.0, 1.0], [1.0, 0.3]])
    orders = ([0, 1], [1, 0], [0, 0], [1, 1])
    batches = [_home_batch(mjx_model, robot, 2) for _ in orders]
    for _ in range(3):
        batches = [_step_batch(mjx_model, robot, b, targets[o], grip[o]) for b, o in zip(batches, orders)]
    got = {i: [] for i in range(2)}
    for b, o in zip(batches, orders):
        for row, i in enumerate(o):
            got[i].append((np.asarray(b.qpos[row]), np.asarray(b.ctrl[row])))
    for i in range(2):
        for q, c in got[i][1:]:
            np.testing.assert_allclose(q, got[i][0][0], atol=1e-12)
            np.testing.assert_allclose(c, got[i][0][1], atol=1e-12)
    assert np.abs(got[0][0][0] - got[1][0][0]).max() > 1e-3


def test_ik_settings_reach_the_step(reach):
    # one step from home toward a target 5 cm away: the step's largest joint move is max_step
    # (the unclamped step is larger), scaled by step_size; position-only IK (rot_weight 0) moves
    # otherwise than IK that holds the orientation
    _, mjx_model, robot = reach
    arm = robot.arms[0]
    q0 = jnp.asarray(robot.home_qpos)
    target = np.array(arm.home_pos) + np.array([0.05, -0.04, 0.03])
    quat = np.array(arm.home_quat)

    def moved(**step):
        q = control.solve_ik(mjx_model, q0, arm, target, quat, n_iter=1, **step)
        return np.asarray(q - q0, np.float64)

    np.testing.assert_allclose(np.abs(moved(max_step=0.01)).max(), 0.01, rtol=1e-5)
    np.testing.assert_allclose(np.abs(moved(max_step=0.01, step_size=0.5)).max(), 0.005, rtol=1e-5)
    assert np.abs(moved(rot_weight=0.0) - moved()).max() > 1e-4
    assert np.abs(moved(damping=10.0)).max() < 0.1 * np.abs(moved()).max()
