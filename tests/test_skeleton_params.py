"""Paper 001's skeleton residual variances as traced parameters (``task.skeleton_bias_var``,
``task.skeleton_noise_var``; ``jaxtele.sim.skeleton.PARAMETERS``): listed by pipeline.parameters
only where the config's task uses the skeleton; range-checked by pipeline.check_values with the
config schema's check (ValueError naming the value); the stage with traced variances equals the
stage with the same static setting bitwise, and its draws have the variances asked for, per
evaluation in one vmap (closed form: Var bias = bias_var, Var n_k = noise_var, Corr(n_k, n_k+1) =
rho); the config's sweep takes both names; through the trial driver (``trial.evaluate``, a
toy joint plant so that no MJX loop compiles) evaluations at several traced settings share ONE
compiled loop, and each setting's trials equal, bitwise, the old driver path with that static
setting and no traced names."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from jaxtele.core.static import FrozenMap
from jaxtele.engine import config
from jaxtele.engine import pipeline as PL
from jaxtele.methods import arbitration, predictors
from jaxtele.sim import skeleton, tasks, trial
from jaxtele.studies import sweep

BIAS, NOISE = "task.skeleton_bias_var", "task.skeleton_noise_var"
N = 3  # trials per sweep point


def _cfg(**over):
    # paper 001's set-up with the skeleton, a tiny fit and 0.4 s trials (the residual acts from step 1)
    return config.load("pointing").replace(
        physics="kinematic",
        n_steps=20,
        **{
            **{
                "demos.n_demos": 3,
                "model.n_iter": 3,
                "model.horizon": 60,
                "operator.device": "ideal",
                "task.layout": "paper001",
                "task.blend": "joint",
                "task.skeleton": True,
                "sweep.params": {BIAS: {"values": [0.0, 0.05]}, NOISE: {"values": [0.0, 0.03]}},
                "sweep.n_trials": N,
                "sweep.chunk": 4 * N,
                "sweep.metric": "cost",
            },
            **over,
        },
    )


@pytest.fixture(scope="module")
def fitted_skeleton():
    return skeleton.fit("pointing", tasks.POINTING_TRAIN_GOALS)[0]


# ----------------------------------------------------------------------------- names and ranges


def test_parameters_list_the_variances_only_with_the_skeleton():
    cfg = _cfg(**{"task.skeleton_bias_var": 0.03, "task.skeleton_noise_var": 0.01})
    base = PL.parameters(cfg)
    assert base[BIAS] == 0.03 and base[NOISE] == 0.01
    assert set(skeleton.PARAMETERS) == {BIAS, NOISE}
    for plain in (
        config.load("pointing"),
        _cfg(**{"task.skeleton": False}),
        config.load("peg_in_hole"),
        config.load("reach"),
    ):
        assert not any(n.startswith("task.") for n in PL.parameters(plain))


@pytest.mark.parametrize("name, bad", [(BIAS, -0.01), (NOISE, -1.0), (BIAS, float("nan"))])
def test_bad_values_raise_naming_the_value(name, bad):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        PL.check_values(_cfg(), {name: np.array([0.02, bad])})
    with pytest.raises(ValueError, match="unknown parameter"):  # no skeleton: no such parameter
        PL.check_values(_cfg(**{"task.skeleton": False}), {name: np.array([0.02])})
    bad_sweep = _cfg(**{"sweep.params": {name: {"values": [0.02, bad]}}})
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        sweep.run(bad_sweep)  # before any fit or trial
    PL.check_values(_cfg(), {BIAS: np.array([0.0, 0.1]), NOISE: np.array(0.2)})  # in range: quiet


# ----------------------------------------------------------------------------- the stage


def _draws(sk, values, keys, n_steps, dtype=jnp.float64, dt=0.02):
    """(bias (E, J), errors (E, K, J)) of E evaluations, the stage's variances from values {name: (E,)}."""

    def one(v, k):
        stage = sk.with_values(v)
        st = stage.init(k, dtype)
        _, err = lax.scan(lambda s, _: skeleton.noise_step(s, stage.noise, dt), st, None, length=n_steps)
        return st.bias, err

    return jax.jit(jax.vmap(one))(values, keys)


def test_traced_variances_equal_the_static_setting_bitwise(fitted_skeleton):
    sk = fitted_skeleton
    keys = jax.random.split(jax.random.PRNGKey(1), 8)
    for dtype in (jnp.float32, jnp.float64):  # float32: the GPU's
        got = _draws(sk, {BIAS: jnp.full(8, 0.0392, dtype), NOISE: jnp.full(8, 0.0008, dtype)}, keys, 6, dtype)
        static = dataclasses.replace(sk, noise=skeleton.SkeletonNoise(0.0392, 0.0008, sk.noise.corr_time))
        want = _draws(static, {}, keys, 6, dtype)
        for g, w in zip(got, want):
            assert g.dtype == dtype
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    assert sk.with_values({"operator.delay": 0.1}) is sk


def test_the_residual_variance_follows_the_traced_value(fitted_skeleton):
    """Two settings in one vmap, half the evaluations each: sample variances against the closed form
    (chi-square: 14,000 draws per setting, sd of the ratio 1.2 %; tolerance 6 %)."""
    sk = fitted_skeleton
    E, K, dt = 2000, 4, 0.02
    b = np.where(np.arange(E) % 2 == 0, 0.01, 0.09)
    n = np.where(np.arange(E) % 2 == 0, 0.04, 0.0025)
    bias, err = map(
        np.asarray,
        _draws(sk, {BIAS: jnp.asarray(b), NOISE: jnp.asarray(n)}, jax.random.split(jax.random.PRNGKey(2), E), K, dt=dt),
    )
    ar1 = err - bias[:, None, :]  # n_k
    rho = np.exp(-dt / sk.noise.corr_time)
    for even, (bv, nv) in ((True, (0.01, 0.04)), (False, (0.09, 0.0025))):
        rows = (np.arange(E) % 2 == 0) == even
        assert np.mean(bias[rows] ** 2) == pytest.approx(bv, rel=0.06)
        for k in range(K):
            assert np.mean(ar1[rows, k] ** 2) == pytest.approx(nv, rel=0.06)
            assert np.var(err[rows, k]) == pytest.approx(bv + nv, rel=0.06)
        c = np.mean(ar1[rows, 1:] * ar1[rows, :-1]) / nv
        assert c == pytest.approx(rho, abs=0.03)


# ----------------------------------------------------------------------------- the closed loop


def test_the_sweep_takes_the_names():
    pts = sweep.points(_cfg())
    assert pts == {BIAS: [0.0, 0.0, 0.05, 0.05], NOISE: [0.0, 0.03, 0.0, 0.03]}


def _toy_joint_plant(task, sample, control, dtype):
    """A joint plant without MJX: an arm's first three regression joints are its end effector, the IK
    moves them half way to the target, the joints follow their command with gain 0.25; the hands'
    body positions are the end effectors (the skeleton's features see them)."""
    sk = task.joint_input
    mj = tasks.scene_info(task.scene).mj_model
    idx = np.asarray(sk.qpos_idx).reshape(len(sk.arm_names), -1)[:, :3]
    hands = np.asarray([ids[2] for ids in sk.body_ids])
    q0 = jnp.zeros(mj.nq, dtype).at[idx].set(sample.ee_start.astype(dtype))

    def ik(seed, targets):
        return seed.at[idx].add(0.5 * (targets.astype(seed.dtype) - seed[idx]))

    def bodies(q):
        xquat = jnp.zeros((mj.nbody, 4), q.dtype).at[:, 0].set(1.0)
        return jnp.zeros((mj.nbody, 3), q.dtype).at[hands].set(q[idx]), xquat

    return trial.Plant(
        q0,
        lambda q: (q[idx], jnp.broadcast_to(jnp.eye(3, dtype=dtype), (len(idx), 3, 3))),
        ik,
        joints=lambda q: q,
        ik=ik,
        bodies=bodies,
        step_joints=lambda q, q_cmd: q + 0.25 * (q_cmd.astype(q.dtype) - q),
    )


def test_traced_settings_share_one_loop_and_equal_the_static_setting(fitted_skeleton):
    trial.PLANTS["toy_joint"] = _toy_joint_plant
    try:
        task = tasks.pointing(layout="paper001", blend="joint", joint_input=fitted_skeleton)
        base = trial.parameter_defaults()

        def loop_of(t, names):
            return trial.Loop(
                task=t,
                physics="toy_joint",
                n_steps=30,
                control=trial.ControlParams(),
                make_predictor=trial.FromSample(_PREDICTOR),
                make_arbiter=trial.Given(_ARBITER),
                make_assistant=trial.Given(trial.goal_assistant),
                base=FrozenMap({**base, **names}),
                operator=None,
            )

        traced = loop_of(task, {BIAS: 0.02, NOISE: 0.02})  # the config's defaults as base
        settings = [(0.0, 0.0), (0.05, 0.03), (0.0392, 0.0008)]
        E = 4
        keys = jnp.asarray(np.tile(np.asarray(trial.trial_keys(jax.random.PRNGKey(5), 0, E)), (len(settings), 1)))
        values = {BIAS: np.repeat([b for b, _ in settings], E), NOISE: np.repeat([n for _, n in settings], E)}
        before = trial.compiled_loops()
        got = trial.evaluate(traced, values, keys)
        assert trial.compiled_loops() == before + 1  # three settings, one compiled loop
        path = np.asarray(got["path_length"]).reshape(len(settings), E)
        assert np.all(np.isfinite(path)) and np.ptp(path.mean(1)) > 1e-3  # the variances move the trials
        # each setting: the old path (static noise, no traced names) on the same trials, bitwise
        b, n = settings[1]
        sk = dataclasses.replace(fitted_skeleton, noise=skeleton.SkeletonNoise(b, n, fitted_skeleton.noise.corr_time))
        static = loop_of(dataclasses.replace(task, joint_input=sk), {})
        want = trial.evaluate(static, {}, keys)
        for k in ("completion_time", "path_length", "mean_alpha", "cost"):
            np.testing.assert_array_equal(np.asarray(got[k])[E : 2 * E], np.asarray(want[k])[E : 2 * E], err_msg=k)
    finally:
        trial.PLANTS.pop("toy_joint", None)


_PREDICTOR = lambda sample: predictors.distance_predictor(sample.goals, 5.0)
_ARBITER = arbitration.fixed(0.3)
