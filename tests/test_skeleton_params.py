"""Paper 001's skeleton residual variances as traced parameters (``task.skeleton_bias_var``,
``task.skeleton_noise_var``; ``jaxtele.sim.skeleton.PARAMETERS``): listed by pipeline.parameters
only where the config's task uses the skeleton; range-checked by pipeline.check_values with the
config schema's check (ValueError naming the value); the stage with traced variances equals the
stage with the same static setting bitwise, and its draws have the variances asked for, per
evaluation in one vmap (closed form: Var bias = bias_var, Var n_k = noise_var, Corr(n_k, n_k+1) =
rho); a sweep over both names runs on ONE compiled loop, and each of its points equals the
closed loop built with that static setting, trial by trial (kinematic physics, tiny size)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from jaxtele import config as C
from jaxtele import pipeline as PL
from jaxtele import sweep
from jaxtele.sim import demos as sim_demos
from jaxtele.sim import skeleton, tasks, trial
from jaxtele.static import FrozenMap

BIAS, NOISE = "task.skeleton_bias_var", "task.skeleton_noise_var"
N = 3                                   # trials per sweep point


def _cfg(**over):
    # paper 001's set-up with the skeleton, a tiny fit and 0.4 s trials (the residual acts from step 1)
    return C.load("pointing").replace(physics="kinematic", n_steps=20, **{**{
        "demos.n_demos": 3, "model.n_iter": 3, "model.horizon": 60, "operator.device": "ideal",
        "task.layout": "paper001", "task.blend": "joint", "task.skeleton": True,
        "sweep.params": {BIAS: {"values": [0.0, 0.05]}, NOISE: {"values": [0.0, 0.03]}},
        "sweep.n_trials": N, "sweep.chunk": 4 * N, "sweep.metric": "cost"}, **over})


@pytest.fixture(scope="module")
def fitted_skeleton():
    return skeleton.fit("pointing", tasks.POINTING_TRAIN_GOALS)[0]


# ----------------------------------------------------------------------------- names and ranges

def test_parameters_list_the_variances_only_with_the_skeleton():
    cfg = _cfg(**{"task.skeleton_bias_var": 0.03, "task.skeleton_noise_var": 0.01})
    base = PL.parameters(cfg)
    assert base[BIAS] == 0.03 and base[NOISE] == 0.01
    assert set(skeleton.PARAMETERS) == {BIAS, NOISE}
    for plain in (C.load("pointing"), _cfg(**{"task.skeleton": False}), C.load("peg_in_hole"), C.load("reach")):
        assert not any(n.startswith("task.") for n in PL.parameters(plain))


@pytest.mark.parametrize("name, bad", [(BIAS, -0.01), (NOISE, -1.0), (BIAS, float("nan"))])
def test_bad_values_raise_naming_the_value(name, bad):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        PL.check_values(_cfg(), {name: np.array([0.02, bad])})
    with pytest.raises(ValueError, match="unknown parameter"):   # no skeleton: no such parameter
        PL.check_values(_cfg(**{"task.skeleton": False}), {name: np.array([0.02])})
    bad_sweep = _cfg(**{"sweep.params": {name: {"values": [0.02, bad]}}})
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        sweep.run(bad_sweep)                                      # before any fit or trial
    PL.check_values(_cfg(), {BIAS: np.array([0.0, 0.1]), NOISE: np.array(0.2)})   # in range: quiet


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
    for dtype in (jnp.float32, jnp.float64):                   # float32: the GPU's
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
    bias, err = map(np.asarray, _draws(sk, {BIAS: jnp.asarray(b), NOISE: jnp.asarray(n)},
                                       jax.random.split(jax.random.PRNGKey(2), E), K, dt=dt))
    ar1 = err - bias[:, None, :]                                  # n_k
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

@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    # given demonstrations (minimum-jerk reaches to 3 training goals): no demonstration loop to compile
    start = np.asarray(tasks.pointing(layout="paper001").sample(jax.random.PRNGKey(0)).ee_start[0])
    goals = np.asarray(tasks.POINTING_TRAIN_GOALS)[:3]
    s = np.linspace(0.0, 1.0, 60)[:, None]
    paths = np.stack([start + (g - start) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5) for g in goals])
    path = tmp_path_factory.mktemp("demos") / "demos.npz"
    sim_demos.save_demos(path, sim_demos.from_arrays(paths, goals[:, None], 0.02))
    cfg = _cfg(**{"demos.path": str(path)})
    PL.build(cfg)                                                 # the fit
    before = trial.compiled_loops()
    res = sweep.run(cfg)
    return cfg, res, trial.compiled_loops() - before


def test_a_sweep_over_the_variances_is_one_loop_and_each_point_is_the_static_setting(swept):
    cfg, res, compiled = swept
    assert compiled == 1                                          # 4 points, one compiled loop
    pts = res["points"]
    loop = PL.build(cfg)
    P = res["n_points"]
    keys = np.asarray(PL.trial_keys(cfg, 0, N))
    values = {k: np.repeat(np.asarray(v, float), N) for k, v in pts.items()}
    n_compiled = trial.compiled_loops()
    traced = PL.evaluate(loop, values, np.tile(keys, (P, 1)))
    assert trial.compiled_loops() == n_compiled                   # the sweep's program
    for p in range(P):
        for k in ("completion_time", "path_length"):
            np.testing.assert_allclose(res["summaries"][p][k]["mean"], np.mean(np.asarray(traced[k])[p * N:(p + 1) * N]),
                                       rtol=1e-12)
    path = np.asarray(traced["path_length"]).reshape(P, N)
    assert np.ptp(path.mean(1)) > 1e-3                            # the variances change the trials
    # the point (0.05, 0.03) with the static setting and no traced names: the old driver path
    p = next(i for i in range(P) if pts[BIAS][i] == 0.05 and pts[NOISE][i] == 0.03)
    sk = loop.task.joint_input
    static = dataclasses.replace(
        loop, task=dataclasses.replace(loop.task, joint_input=dataclasses.replace(
            sk, noise=skeleton.SkeletonNoise(0.05, 0.03, sk.noise.corr_time))),
        base=FrozenMap({k: v for k, v in loop.base.items() if k not in skeleton.PARAMETERS}))
    want = trial.evaluate(static, {}, jnp.asarray(np.tile(keys, (P, 1))))
    for k in ("completion_time", "path_length", "mean_alpha", "cost"):
        np.testing.assert_array_equal(np.asarray(traced[k])[p * N:(p + 1) * N], np.asarray(want[k])[:N], err_msg=k)
