"""The one trial driver (jaxtele.sim.trial): loops hash by value and compile once, the chunker pads
and cuts, chunked runs equal one evaluation, hand-made samples, and the typed config's loop."""

import dataclasses
import math

import _multiprocess_sweep
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from jaxtele.core.static import FrozenMap, by_value, static_dataclass
from jaxtele.engine import pipeline
from jaxtele.methods import arbitration, correspondence, predictors
from jaxtele.sim import operators as ops
from jaxtele.sim import skeleton, tasks, trial


@pytest.fixture(scope="module")
def loop():
    return pipeline.build(_multiprocess_sweep.tiny_cfg())


def test_static_dataclass_hashes_by_value():
    @static_dataclass
    class S:
        a: object
        b: int = 0

    x, y = S(np.arange(3.0), 1), S(np.arange(3.0), 1)
    assert x == y and hash(x) == hash(y) and x != S(np.arange(3.0) + 1, 1) and x != S(np.arange(3.0), 2)
    assert FrozenMap({"a": 1}) == {"a": 1} and hash(FrozenMap({"a": (1, 2)})) == hash(FrozenMap({"a": (1, 2)}))
    assert by_value([1, np.float32(2)]) != by_value([1, np.float64(2)])  # the dtype is part of the value
    assert tasks.pointing() == tasks.pointing() and tasks.pointing() != tasks.pointing(radius=0.2)


def test_a_rebuilt_loop_is_equal_and_compiles_once(loop):
    again = pipeline.build(_multiprocess_sweep.tiny_cfg())
    assert again == loop and hash(again) == hash(loop) and again is not loop
    assert loop.names == tuple(loop.base) and "arbiter.method" in loop.names and "operator.delay" in loop.names
    keys = pipeline.trial_keys(_multiprocess_sweep.tiny_cfg(), 0, 2)
    pipeline.evaluate(loop, {}, keys)
    size = trial.compiled_loops()
    pipeline.evaluate(again, {"arbiter.alpha_min": np.array([0.1, 0.2]), "arbiter.method": "step"}, keys)
    assert trial.compiled_loops() == size
    # the cost's path weight is a traced input too: cost = completion_time + path_weight * path_length
    weighted = pipeline.evaluate(loop, {}, keys, path_weight=0.7)
    assert trial.compiled_loops() == size
    t, d = np.asarray(weighted["completion_time"], np.float64), np.asarray(weighted["path_length"], np.float64)
    assert np.all(d > 0.1)
    np.testing.assert_allclose(np.asarray(weighted["cost"]), t + 0.7 * d, rtol=1e-12)


def test_map_chunks_pads_with_the_first_index_and_cuts():
    seen = []

    def fn(idx):
        seen.append(idx.copy())
        return {"x": idx * 2.0, "y": (idx, idx + 1)}

    out = trial.map_chunks(fn, 7, 3)
    np.testing.assert_array_equal(out["x"], 2.0 * np.arange(7))
    np.testing.assert_array_equal(out["y"][1], np.arange(1, 8))
    assert [s.tolist() for s in seen] == [[0, 1, 2], [3, 4, 5], [6, 6, 6]]
    out = trial.map_chunks(fn, 5, 3, multiple=4, post=lambda o, a, b: {"n": np.array([b - a])})
    assert out["n"].tolist() == [4, 1]
    with pytest.raises(ValueError, match="size"):
        trial.map_chunks(fn, 5, 0)


def test_chunked_run_equals_one_evaluation_and_validates(loop):
    # 7 trials in chunks of 2 (the last padded) against one evaluation of 8, the batch shapes of
    # test_sweep's chunks (one compiled loop each for the whole group)
    keys = pipeline.trial_keys(_multiprocess_sweep.tiny_cfg(), 0, 8)
    values = {"arbiter.alpha_min": np.linspace(0.0, 0.4, 8)}
    one = pipeline.evaluate(loop, values, keys)
    one = {k: np.asarray(v)[:7] for k, v in one.items()}
    chunked = trial.run(loop, {k: v[:7] for k, v in values.items()}, keys[:7], batch_size=2)
    chex.assert_shape([one["success"], chunked["completion_time"]], (7,))
    for k in one:
        # events to the bit; the continuous metrics to the float32 model's rounding, which differs
        # between a batch of 8 and one of 2 on some CPUs and which the loop amplifies (test_sweep's
        # ACROSS_BATCH_RTOL); a padding or ordering slip moves them by O(1)
        if k in ("success", "completion_time", "cost", "final_correct", "time_assisted"):
            np.testing.assert_array_equal(np.asarray(one[k]), chunked[k], err_msg=k)
        np.testing.assert_allclose(np.asarray(one[k]), chunked[k], rtol=1e-2, atol=1e-12, err_msg=k)
    with pytest.raises(ValueError, match="unknown parameter"):
        trial.run(loop, {"arbiter.nope": 1.0}, keys, batch_size=2)
    with pytest.raises(ValueError, match="keys: expected"):
        trial.evaluate(loop, {}, np.zeros((3, 4)))


def test_run_trials_is_the_same_driver(loop):
    # hand-built pieces through run_trials equal the recipe's loop on the same keys
    task = loop.task
    cfg = _multiprocess_sweep.tiny_cfg()
    key = pipeline.seed_keys(cfg)[-1]
    base = dict(loop.base)
    model = loop.model

    def pred(sample):
        return loop.make_predictor(loop, sample, base, None)

    arbiter = loop.make_arbiter(loop, base, None)
    m = trial.run_trials(
        key,
        task,
        ops.OperatorParams(**{f: base[f"operator.{f}"] for f in ops.OperatorParams._fields}),
        pred,
        arbiter,
        2,
        device=ops.DeviceParams(**{f: base[f"device.{f}"] for f in ops.DeviceParams._fields}),
        assistant=loop.make_assistant(loop, base),
        physics="kinematic",
        n_steps=loop.n_steps,
    )
    ref = pipeline.evaluate(loop, {}, pipeline.trial_keys(cfg, 0, 2))
    assert model is loop.model
    np.testing.assert_array_equal(m["success"], np.asarray(ref["success"]))
    for k in m:
        # the hand-built pieces hold the parameters as constants, the loop as traced values: XLA folds
        # them differently (x / c -> x * (1 / c)), and the closed loop carries the last bits along
        np.testing.assert_allclose(m[k], np.asarray(ref[k]), rtol=1e-3, atol=1e-6, err_msg=k)


# ----------------------------------------------------------------------------- joint-space blend (paper 001)


def _toy_plant(task, sample, control, dtype):
    """A plant whose joints are the arms' end-effector coordinates (nq = 3 A) with a closed-form
    partial IK from its seed (half way to the target), so the driver's joint path is checked
    without MJX."""
    A = sample.ee_start.shape[0]

    def ik(seed, targets):
        return seed + 0.5 * (targets.reshape(-1) - seed)

    return trial.Plant(
        sample.ee_start.reshape(-1).astype(dtype),
        lambda q: (q.reshape(A, 3), jnp.broadcast_to(jnp.eye(3, dtype=dtype), (A, 3, 3))),
        lambda q, targets: ik(q, targets),
        joints=lambda q: q,
        ik=ik,
        bodies=lambda q: (jnp.zeros((4, 3), dtype), jnp.zeros((4, 4), dtype)),
        step_joints=lambda q, q_cmd: q + 0.25 * (q_cmd - q),
    )


@static_dataclass
class _OffsetInput:
    """A joint input that adds a per-trial constant (drawn from its key) to the operator's pose."""

    scale: float = 0.1

    def init(self, key, dtype):
        return self.scale * jax.random.normal(key, (), dtype)

    def update(self, state, xpos, xquat, q_pose, arm, dt):
        return state, q_pose + state


@pytest.fixture(scope="module")
def toy_records():
    trial.PLANTS["toy"] = _toy_plant
    try:
        task = tasks.pointing(layout="paper001", blend="joint")
        with_input = tasks.pointing(layout="paper001", blend="joint", joint_input=_OffsetInput())
        sample = task.sample(jax.random.PRNGKey(2))
        pred = predictors.distance_predictor(sample.goals, 5.0)

        @jax.jit
        def go(alpha):
            out = []
            for t in (task, with_input):
                out.append(
                    trial.run_trial(
                        jax.random.PRNGKey(3),
                        sample,
                        ops.OperatorParams(),
                        ops.ideal_device(),
                        pred,
                        arbitration.fixed(alpha),
                        trial.goal_assistant,
                        task=t,
                        n_steps=40,
                        physics="toy",
                    )
                )
            return out

        return sample, go(0.3), go(0.0)
    finally:
        del trial.PLANTS["toy"]


def _operator_targets(sample, rec, k):
    op = np.asarray(sample.hold_pos, np.float64).copy()
    op[int(sample.arm)] = np.asarray(rec.operator_cmd[k], np.float64)
    return op.reshape(-1)


def test_joint_blend_is_alpha_prime_a_tel_plus_one_minus_alpha_prime_a_assist(toy_records):
    sample, (rec, rec_in), _ = toy_records
    q = np.asarray(rec.joints, np.float64)
    q_tel = np.asarray(rec.joint_operator, np.float64)
    for k in (1, 10, 38):
        targets = np.asarray(sample.hold_pos, np.float64).copy()
        targets[int(sample.arm)] = np.asarray(sample.goals, np.float64)[int(np.argmax(rec.probs[k]))]
        a_assist = q[k] + 0.5 * (targets.reshape(-1) - q[k])  # IK seeded at the robot's joints
        # A_tel: the operator's pose, IK continued from their previous pose
        np.testing.assert_allclose(
            q_tel[k], q_tel[k - 1] + 0.5 * (_operator_targets(sample, rec, k) - q_tel[k - 1]), atol=1e-12
        )
        # paper 001 eq 12: A_r = alpha' A_tel + (1 - alpha') A_assist with alpha' = 1 - alpha = 0.7
        np.testing.assert_allclose(rec.joint_command[k], 0.7 * q_tel[k] + 0.3 * a_assist, atol=1e-12)
        np.testing.assert_allclose(q[k + 1], q[k] + 0.25 * (rec.joint_command[k] - q[k]), atol=1e-12)
    np.testing.assert_allclose(rec.alpha, 0.3)
    np.testing.assert_allclose(
        rec.command,
        0.7 * np.asarray(rec.operator_cmd) + 0.3 * np.asarray(sample.goals)[np.argmax(rec.probs, -1)],
        atol=1e-12,
    )
    # a joint input's output is A_tel, and the pose it is fed continues from the operator's pose;
    # its randomness leaves the operator's draws alone
    np.testing.assert_array_equal(rec.operator_cmd[0], rec_in.operator_cmd[0])
    q0 = np.asarray(rec_in.joints[0], np.float64)
    pose = q0 + 0.5 * (_operator_targets(sample, rec_in, 0) - q0)
    offset = np.asarray(rec_in.joint_operator[0], np.float64) - pose
    assert abs(offset[0]) > 1e-4 and np.allclose(offset, offset[0])
    for k in range(1, 5):
        pose = pose + 0.5 * (_operator_targets(sample, rec_in, k) - pose)
        np.testing.assert_allclose(rec_in.joint_operator[k], pose + offset[0], atol=1e-12)


def test_alpha_prime_one_gives_the_operators_joint_command(toy_records):
    _, _, (rec, _) = toy_records
    np.testing.assert_array_equal(rec.alpha, 0.0)
    np.testing.assert_array_equal(rec.joint_command, rec.joint_operator)
    np.testing.assert_array_equal(rec.command, rec.operator_cmd)


def test_cartesian_trials_follow_the_old_loop_bitwise():
    # every recipe but an opted-in pointing runs the Cartesian path: it must equal the old loop
    # body, written out here (operator -> predictor -> assistant -> arbiter -> plant)
    control = trial.ControlParams()

    def old_loop(key, sample, task, pred, arb, n_steps):
        dtype = sample.goals.dtype
        dt = jnp.asarray(control.dt, dtype)
        plant = trial.kinematic_plant(task, sample, control, dtype)
        operator = ops.human()
        ee0 = plant.observe(plant.state)[0][sample.arm]
        carry = (
            plant.state,
            operator.init(key, ops.OperatorParams(), ops.depth_camera(), ee0, sample.goals, sample.goal_index, dt),
            pred.init(),
            arb.init(ee0),
        )

        def body(carry, k):
            state, op_state, p_state, a_state = carry
            ee = plant.observe(state)[0][sample.arm]
            op_state, op_cmd = operator.update(op_state, ops.OperatorObservation(k * dt, ee))
            p_state, belief = pred.update(p_state, ee)
            a_state, command, alpha = arb.update(a_state, belief, op_cmd, sample.goals, position=ee)
            targets = sample.hold_pos.at[sample.arm].set(command)
            return (plant.step(state, targets), op_state, p_state, a_state), (ee, op_cmd, command, alpha)

        return lax.scan(body, carry, jnp.arange(n_steps))[1]

    @jax.jit
    def both():
        out = []
        for task in (tasks.reach(2), tasks.peg_in_hole()):
            sample = task.sample(jax.random.PRNGKey(4))
            pred = predictors.distance_predictor(sample.goals, 5.0)
            arb = arbitration.fixed(0.3, gate_distance=0.05)
            rec = trial.run_trial(
                jax.random.PRNGKey(5),
                sample,
                ops.OperatorParams(),
                ops.depth_camera(),
                pred,
                arb,
                trial.goal_assistant,
                control,
                task=task,
                n_steps=30,
            )
            out.append(
                (
                    (rec.ee, rec.operator_cmd, rec.command, rec.alpha),
                    old_loop(jax.random.PRNGKey(5), sample, task, pred, arb, 30),
                    rec.joints,
                )
            )
        return out

    for new, old, joints in both():
        assert joints is None
        for a, b in zip(new, old):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert np.any(np.asarray(new[3]) > 0)  # the assisted part of the path is covered


# ----------------------------------------------------------------------------- the skeleton stage (paper 001)


@pytest.fixture(scope="module")
def fitted_skeleton():
    return skeleton.fit("pointing", tasks.POINTING_TRAIN_GOALS)


def test_skeleton_bias_and_ar1_noise_have_the_stated_variances():
    noise = skeleton.SkeletonNoise()  # 0.02 + 0.02 rad^2, 0.5 s
    assert noise.bias_var + noise.noise_var == pytest.approx(skeleton.PAPER001_JOINT_VARIANCE)
    dt, n, J, K = 0.02, 20000, 14, 12

    @jax.jit
    def draw(keys):
        def one(key):
            st = skeleton.noise_init(key, noise, J, jnp.float64)
            return lax.scan(lambda s, _: skeleton.noise_step(s, noise, dt), st, None, length=K)[1], st.bias

        return jax.vmap(one)(keys)

    err, bias = (np.asarray(x) for x in draw(jax.random.split(jax.random.PRNGKey(0), n)))  # (n, K, J), (n, J)
    ar = err - bias[:, None]
    rho = math.exp(-dt / noise.corr_time)
    tol = 4 * math.sqrt(2.0 / (n * J))  # relative standard error of a variance, x4
    assert np.var(bias) == pytest.approx(noise.bias_var, rel=tol)
    for k in (0, K - 1):  # stationary: the same variance at every step
        assert np.var(ar[:, k]) == pytest.approx(noise.noise_var, rel=tol)
        assert np.var(err[:, k]) == pytest.approx(skeleton.PAPER001_JOINT_VARIANCE, rel=tol)
    for lag in (1, 10):  # Corr(n_k, n_k+j) = rho^j
        c = np.mean(ar[:, 0] * ar[:, lag]) / noise.noise_var
        assert c == pytest.approx(rho**lag, abs=4 / math.sqrt(n * J))
    np.testing.assert_allclose(np.asarray(skeleton.ar1_coefficient(noise.corr_time, dt)), rho)


def _body_poses(q):
    import mujoco

    info = tasks.scene_info("pointing")
    d = mujoco.MjData(info.mj_model)
    xpos, xquat = [], []
    for row in q:
        d.qpos[:] = row
        mujoco.mj_kinematics(info.mj_model, d)
        xpos.append(d.xpos.copy())
        xquat.append(d.xquat.copy())
    return np.array(xpos), np.array(xquat)


def test_skeleton_regression_recovers_held_out_poses_and_mirrors_the_arms(fitted_skeleton):
    sk, report = fitted_skeleton
    assert (
        report.n_train >= correspondence.N_FEATURES + 1 and sk.regression_mse < 0.01 * skeleton.PAPER001_JOINT_VARIANCE
    )
    q = skeleton.training_poses("pointing", tasks.POINTING_TRAIN_GOALS, n_per_goal=8, seed=7)  # new poses
    xpos, xquat = _body_poses(q)
    quiet = dataclasses.replace(sk, noise=skeleton.SkeletonNoise(0.0, 0.0, 0.5))

    @jax.jit
    def regression(xpos, xquat, q0):
        # one program, not an op-by-op dispatch (each op compiles on its own: ~70 compiles, 2 CPU s)
        f = jax.vmap(lambda p, r: skeleton.features(sk, p, r))(xpos, xquat)
        state = quiet.init(jax.random.PRNGKey(0), jnp.float64)
        _, q_tel = quiet.update(state, xpos[0], xquat[0], q0, 0, 0.02)
        return f, correspondence.predict(sk.model, f), q_tel

    f, predicted, q_tel = map(np.asarray, regression(jnp.asarray(xpos), jnp.asarray(xquat), jnp.asarray(q[0])))
    assert f.shape == (q.shape[0], correspondence.N_FEATURES)
    idx = np.asarray(sk.qpos_idx)
    mse = np.mean((predicted - q[:, idx]) ** 2)
    assert mse < 0.01 * skeleton.PAPER001_JOINT_VARIANCE
    # facing the robot, the operator's right hand is the robot's left wrist, mirrored in x
    hand = skeleton.OPENNI_POINTS.index("right_hand")
    wrist = tasks.scene_info("pointing").mj_model.body("left_wrist").id
    np.testing.assert_allclose(f[:, 7 * hand : 7 * hand + 3], xpos[:, wrist] * [-1, 1, 1] + [2 * sk.mirror_x, 0, 0])
    # the stage: only the active arm's joints are replaced; without noise they are the regression's
    left, right = np.asarray(sk.arm_of_output) == 0, np.asarray(sk.arm_of_output) == 1
    np.testing.assert_array_equal(q_tel[idx[right]], q[0, idx[right]])
    np.testing.assert_allclose(q_tel[idx[left]], np.asarray(correspondence.predict(sk.model, f[0]))[left])
