"""The heading and nearest-demonstration baselines against NumPy, every predictor's
streaming update against its batch form, the inverse LQR's duration mixture / tempering /
smoothing and per-demonstration-length fit against a float64 NumPy soft LQR, the paper-000
predictor's unitless / time-aligned cost against NumPy, and the predictor benchmark's scores."""

from contextlib import nullcontext as enable_x64  # conftest turns float64 on for the whole suite

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference
from test_goals import tiny_problem

from jaxtele.core.tphsmm import Frames
from jaxtele.methods import goals, intent, ioc, predictors
from jaxtele.sim import operators, trial
from jaxtele.studies import predictor_bench

DT = 0.1
ARC = np.array([[1.0, 0.0, 0.0], [0.8, 0.6, 0.0], [0.8, -0.6, 0.0], [0.6, 0.0, 0.8]])


def _reach(rng, start, goal, T=16, bend=0.15, noise=0.0):
    """Minimum-jerk reach start -> goal with a lateral bend (zero at both ends)."""
    tau = np.linspace(0, 1, T)[:, None]
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    d = goal - start
    side = np.cross(d, [0.0, 0.0, 1.0]) if len(d) == 3 else np.array([-d[1], d[0]])
    side = side / (np.linalg.norm(side) + 1e-12)
    return start + s * d + bend * 64 * (tau * (1 - tau)) ** 3 * side + noise * rng.normal(size=(T, len(d)))


# --------------------------------------------------------------------------- NumPy references


def np_heading(path, goals_, kappa, window):
    t = len(path) - 1
    h = path[t] - path[max(t - window, 0)]
    if np.linalg.norm(h) <= 1e-9:
        return np.full(len(goals_), 1.0 / len(goals_))
    tg = goals_ - path[t]
    return reference.softmax(kappa * (tg @ h) / (np.linalg.norm(tg, axis=1) * np.linalg.norm(h)))


def np_rotation(a, b):
    """Rotation taking a to b in their plane, by an orthonormal basis of the plane (not K + K^2)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    c = np.clip(a @ b, -1.0, 1.0)
    w = b - c * a
    if np.linalg.norm(w) < 1e-12:
        return np.eye(len(a))
    w = w / np.linalg.norm(w)
    s = np.sqrt(1 - c * c)
    # in the basis (a, w): [[c, -s], [s, c]]; identity on the complement
    return np.eye(len(a)) + (c - 1) * (np.outer(a, a) + np.outer(w, w)) + s * (np.outer(w, a) - np.outer(a, w))


def np_nearest(path, demos, lengths, goals_, beta):
    S, C, n = path[0], path[-1], len(path)
    dists = []
    for g in goals_:
        best = np.inf
        for d, L in zip(demos, lengths):
            s0, e0 = d[0], d[L - 1]
            R = np_rotation(e0 - s0, g - S)
            temp = S + np.linalg.norm(g - S) / np.linalg.norm(e0 - s0) * (d - s0) @ R.T
            idx = int(np.argmin(np.sum((temp - C) ** 2, axis=1)))
            best = min(best, reference.dtw_table(path, temp[: idx + 1])[-1, -1])
        dists.append(best / (n * np.sum((g - S) ** 2)))
    return reference.softmax(-beta * np.array(dists))


# --------------------------------------------------------------------------- baselines


def test_heading_against_numpy_streaming_and_batch():
    rng = np.random.default_rng(0)
    path = _reach(rng, np.zeros(3), ARC[1], T=12, noise=0.01)
    path[3] = path[2]  # a pause
    with enable_x64():
        probs = np.asarray(
            predictors.run_predictor(predictors.heading_predictor(ARC, 4.0, window=3), jnp.asarray(path)).probs
        )
        for t in range(len(path)):
            want = np_heading(path[: t + 1], ARC, 4.0, 3)
            np.testing.assert_allclose(probs[t], want, rtol=1e-10, atol=1e-14)
            np.testing.assert_allclose(predictors.heading_probs(path[: t + 1], ARC, 4.0, 3), want, rtol=1e-10)
    assert np.allclose(probs[0], 0.25)  # no motion yet: uniform
    with pytest.raises(ValueError, match="window"):
        predictors.heading_predictor(ARC, window=0)


def test_plane_rotation_and_retarget_against_numpy():
    rng = np.random.default_rng(1)
    with enable_x64():
        for d in (2, 3):
            a, b = rng.normal(size=d), rng.normal(size=d)
            R = np.asarray(predictors.plane_rotation(jnp.asarray(a), jnp.asarray(b)))
            np.testing.assert_allclose(R, np_rotation(a, b), atol=1e-12)
            np.testing.assert_allclose(R @ R.T, np.eye(d), atol=1e-12)
            demo = rng.normal(size=(7, d))
            start, goal = rng.normal(size=d), rng.normal(size=d)
            out = np.asarray(predictors.retarget(jnp.asarray(demo), demo[0], demo[-1], start, goal))
            np.testing.assert_allclose(out[0], start, atol=1e-12)
            np.testing.assert_allclose(out[-1], goal, atol=1e-12)
            # a similarity: all pairwise distances scale by one factor
            ratio = np.linalg.norm(out[1:] - out[:-1], axis=1) / np.linalg.norm(demo[1:] - demo[:-1], axis=1)
            np.testing.assert_allclose(ratio, ratio[0], rtol=1e-10)


@pytest.fixture(scope="module")
def demo_set():
    rng = np.random.default_rng(2)
    starts = rng.normal(size=(3, 2)) * 0.1
    ends = np.array([[1.0, 0.2], [0.9, -0.4], [1.2, 0.5]])
    demos = np.stack([_reach(rng, s, e, T=10, bend=0.2 * (i - 1)) for i, (s, e) in enumerate(zip(starts, ends))])
    lengths = np.array([10, 8, 9])
    for i, L in enumerate(lengths):
        demos[i, L:] = demos[i, L - 1]
    goals2 = np.array([[1.0, 0.0], [0.0, 1.0], [-0.7, 0.7]])
    path = _reach(rng, np.array([0.05, 0.0]), goals2[1], T=7, bend=0.1, noise=0.01)
    return demos, lengths, goals2, path


def test_nearest_demo_against_numpy_streaming_and_batch(demo_set):
    demos, lengths, goals2, path = demo_set
    with enable_x64():
        stream = np.asarray(
            predictors.run_predictor(
                predictors.nearest_demo_predictor(demos, lengths, goals2, 3.0), jnp.asarray(path)
            ).probs
        )
        for t in (1, 3, len(path) - 1):
            want = np_nearest(path[: t + 1], demos, lengths, goals2, 3.0)
            np.testing.assert_allclose(stream[t], want, rtol=1e-9, atol=1e-12)
            if t == len(path) - 1:  # the batch form once (one compilation per prefix length)
                np.testing.assert_allclose(
                    predictors.nearest_demo_probs(path, demos, lengths, goals2, 3.0), want, rtol=1e-9, atol=1e-12
                )
    with pytest.raises(ValueError, match="lengths"):
        predictors.nearest_demo_predictor(demos, lengths[:2], goals2, 1.0)
    with pytest.raises(ValueError, match="demos"):
        predictors.nearest_demo_predictor(demos[..., :1], lengths, goals2, 1.0)


def test_true_goals_own_prefix_beats_chance_at_20_percent():
    """Trials made from a demonstration retargeted onto each candidate goal: given 20 % of the
    true goal's own trajectory, the nearest-demonstration and heading baselines name it more often
    than chance (1/4)."""
    rng = np.random.default_rng(3)
    demos = np.stack([_reach(rng, np.zeros(3), ARC[0], T=20, bend=b) for b in (0.1, 0.15)])
    paths, truth = [], []
    for k, g in enumerate(ARC):
        for bend in (0.08, 0.12):
            paths.append(_reach(rng, np.zeros(3), g, T=20, bend=bend, noise=0.002)[:4])  # 20 %
            truth.append(k)
    paths, truth = jnp.asarray(np.stack(paths)), np.array(truth)

    @jax.jit
    def last_beliefs(paths):
        one = lambda pred: jax.vmap(lambda p: predictors.run_predictor(pred, p).probs[-1])(paths)
        return (
            one(predictors.nearest_demo_predictor(demos, None, ARC, 30.0)),
            one(predictors.heading_predictor(ARC, 5.0)),
        )

    nearest, heading = (np.mean(np.argmax(p, axis=1) == truth) for p in last_beliefs(paths))
    assert nearest > 0.5 and heading > 0.25, (nearest, heading)


# --------------------------------------------------------------------------- inverse LQR (paper 001)


def _model(horizon=15):
    A, B = ioc.dynamics(DT)
    M = np.zeros((13, 13))
    M[:3, :3] = 5 * np.eye(3)
    M[9:12, 9:12] = 0.002 * np.eye(3)
    MF = np.zeros((9, 9))
    MF[:3, :3] = 100 * np.eye(3)
    MF[3:6, 3:6] = 2 * np.eye(3)
    return ioc.IOCModel(
        jnp.asarray(M), jnp.asarray(MF), A, B, jnp.zeros((10, 10)), jnp.asarray(DT), horizon, jnp.zeros(1)
    )


def test_duration_mixture_tempering_smoothing_against_numpy():
    """P(g | s_0..s_k) = softmax_g(log mean_j exp(tau sum_{i<k} log pi^{H_j}_i) - beta ||p_k - g||)
    with pi^{H} the float64 NumPy soft LQR of horizon H and the actions of the causally smoothed
    positions; batch, path and streaming forms."""
    rng = np.random.default_rng(4)
    traj = _reach(rng, np.zeros(3), ARC[1], T=14, noise=0.01)
    hs, tau, beta, rate = (9, 13, 18), 0.6, 0.7, 0.5
    with enable_x64():
        m = _model()
        q = np.array(traj)
        for t in range(1, len(q)):
            q[t] = q[t - 1] + rate * (traj[t] - q[t - 1])
        np.testing.assert_allclose(ioc.causal_smooth(traj, rate), q, rtol=1e-12)
        steps = np.stack(
            [[reference.soft_lqr_step_logliks(m.M, m.M_F, m.A, m.B, q, g, DT, h) for h in hs] for g in ARC]
        )  # (G, J, T-1)
        kw = dict(horizons=hs, temperature=tau, smoothing=rate)
        stream = np.asarray(
            predictors.run_predictor(ioc.ioc_predictor(m, ARC, DT, beta, **kw), jnp.asarray(traj)).probs
        )
        path = np.asarray(ioc.goal_posterior_path(m, traj, ARC, DT, beta, **kw))
        discriminates = False
        for k in (1, 5, len(traj) - 1):
            cum = tau * steps[:, :, :k].sum(-1)
            mix = np.log(np.mean(np.exp(cum - cum.max()), axis=1)) + cum.max()
            want = reference.softmax(mix - beta * np.linalg.norm(traj[k] - ARC, axis=1))
            if k == len(traj) - 1:  # the unpadded batch form once (one compilation per length)
                np.testing.assert_allclose(ioc.goal_posterior(m, traj, ARC, DT, beta, **kw), want, rtol=1e-9)
            np.testing.assert_allclose(ioc.goal_posterior(m, traj, ARC, DT, beta, length=k + 1, **kw), want, rtol=1e-9)
            np.testing.assert_allclose(stream[k], want, rtol=1e-9, atol=1e-14)
            np.testing.assert_allclose(path[k], want, rtol=1e-9, atol=1e-14)
            one = reference.softmax(tau * steps[:, 1, :k].sum(-1) - beta * np.linalg.norm(traj[k] - ARC, axis=1))
            discriminates |= np.max(np.abs(one - want)) > 1e-3
        assert discriminates  # the mixture is not its middle horizon alone
        # horizons=None, tau = 1, no smoothing: exactly eq 10 (the paper's form)
        plain = ioc.goal_posterior(m, traj, ARC, DT, beta)
        np.testing.assert_allclose(ioc.goal_posterior(m, traj, ARC, DT, beta, horizons=(15,)), plain, rtol=1e-12)
    for bad, match in [
        (dict(horizons=()), "horizons"),
        (dict(horizons=(0,)), "horizons"),
        (dict(temperature=1.5), "temperature"),
        (dict(smoothing=0.0), "smoothing"),
    ]:
        with pytest.raises(ValueError, match=match):
            ioc.goal_posterior(_model(), traj, ARC, DT, 0.1, **bad)


def test_goal_frame_posterior_against_numpy_streaming_and_batch():
    """goal_frame=True: P(g | s_0..s_k) = softmax_g(log mean_j exp(tau sum_{i<k} log pi^{H_j}_i of the
    smoothed path in g's start -> goal frame, R_g' (q - S) with R_g e1 = (g - S)/|g - S| and the goal
    at R_g' (g - S)) - beta ||p_k - g|| (world distance)); the rotation by an orthonormal basis of
    the plane (``np_rotation``), the soft LQR in float64 NumPy; batch (padded, with length) and
    streaming forms (the path form shares the batch form's code)."""
    rng = np.random.default_rng(6)
    start = np.array([0.2, -0.1, 0.05])
    traj = _reach(rng, start, ARC[1], T=14, noise=0.01)
    hs, tau, beta, rate = (9, 13, 18), 0.6, 0.7, 0.5
    e1 = np.array([1.0, 0.0, 0.0])
    with enable_x64():
        M = np.array(_model().M)
        M[:3, :3] = np.diag([5.0, 9.0, 3.0])  # an anisotropic action cost: the world frame is not the goal's
        m = _model()._replace(M=jnp.asarray(M))
        q = np.array(traj)
        for t in range(1, len(q)):
            q[t] = q[t - 1] + rate * (traj[t] - q[t - 1])
        world = np.array(
            [[reference.soft_lqr_step_logliks(m.M, m.M_F, m.A, m.B, q, g, DT, h) for h in hs] for g in ARC]
        )
        steps = []
        start = traj[0]  # S: the first observed position (with its noise)
        for g in ARC:
            R = np_rotation(e1, g - start)
            local, g_local = (q - start) @ R, (g - start) @ R
            np.testing.assert_allclose(g_local, [np.linalg.norm(g - start), 0.0, 0.0], atol=1e-12)
            got_local, got_goal = ioc.to_goal_frame(q, start, g)
            np.testing.assert_allclose(got_local, local, atol=1e-12)
            np.testing.assert_allclose(got_goal, g_local, atol=1e-12)
            steps.append([reference.soft_lqr_step_logliks(m.M, m.M_F, m.A, m.B, local, g_local, DT, h) for h in hs])
        steps = np.array(steps)  # (G, J, T-1)
        kw = dict(horizons=hs, temperature=tau, smoothing=rate, goal_frame=True)
        stream = np.asarray(
            predictors.run_predictor(ioc.ioc_predictor(m, ARC, DT, beta, **kw), jnp.asarray(traj)).probs
        )

        def ref(k, scale=1.0, steps=steps):
            cum = scale * tau * steps[:, :, :k].sum(-1)
            mix = np.log(np.mean(np.exp(cum - cum.max()), axis=1)) + cum.max()
            return reference.softmax(mix - beta * np.linalg.norm(traj[k] - ARC, axis=1))

        discriminates = in_frame = False
        for k in (1, 5, len(traj) - 1):
            want = ref(k)
            np.testing.assert_allclose(ioc.goal_posterior(m, traj, ARC, DT, beta, length=k + 1, **kw), want, rtol=1e-9)
            np.testing.assert_allclose(stream[k], want, rtol=1e-9, atol=1e-14)
            discriminates |= np.max(np.abs(ref(k, 0.5) - want)) > 1e-3  # half the log-likelihood fails
            in_frame |= np.max(np.abs(ref(k, steps=world) - want)) > 1e-3  # not the world-frame posterior
        assert discriminates and in_frame
    with pytest.raises(ValueError, match="goal_frame"):
        ioc.goal_posterior(_model(), traj, ARC, DT, 0.1, goal_frame="yes")


def test_tphsmm_true_goals_own_prefix_beats_chance_at_20_percent(tiny_tphsmm):
    """Given 20 % of the TP-HSMM's own plan toward the true goal (plus noise), eq 17-19 name the true
    goal more often than chance (1/3). (The inverse LQR's counterpart: test_ioc's test_mind_change.)"""
    model, frames, _, plans = tiny_tphsmm
    rng = np.random.default_rng(7)
    n = int(np.ceil(0.2 * plans.shape[1]))
    obs = np.stack([plans[g, :n] + rng.normal(size=(n, 2)) * 0.05 for g in range(3) for _ in range(2)])
    obs[:, 0] = plans[0, 0]
    with enable_x64():
        # on the fixture's plans (the planner itself: test_goals), one compilation for the six
        tp = [goals.posterior_from_rows(goals.prefix_rows(x, n, plans), plans, x[-1], 5.0, np.zeros(3)) for x in obs]
    tp_acc = np.mean(np.argmax(np.asarray(tp), axis=1) == np.repeat(np.arange(3), 2))
    assert tp_acc > 0.5, tp_acc


def test_fit_with_lengths_scores_each_demo_under_its_own_horizon():
    """The fit's objective with lengths: demonstration i's steps under the policy of time-to-go
    lengths[i] - 1 - k (the NumPy soft LQR of horizon lengths[i] - 1), padded steps left out; checked
    at the first iterate through the best-iterate fit history of one Adam step with rate ~0."""
    rng = np.random.default_rng(5)
    T = 12
    lengths = np.array([12, 9, 7])
    demos = np.stack([_reach(rng, np.zeros(3), ARC[i], T=T, noise=0.003) for i in range(3)])
    for i, L in enumerate(lengths):
        demos[i, :L] = _reach(rng, np.zeros(3), ARC[i], T=L, noise=0.003)
        demos[i, L:] = demos[i, L - 1]
    with enable_x64():
        fitted = ioc.fit(jax.random.PRNGKey(0), demos, ARC[:3], DT, 1, learning_rate=1e-12, lengths=lengths)
        m = fitted
        ll = np.concatenate(
            [
                reference.soft_lqr_step_logliks(m.M, m.M_F, m.A, m.B, demos[i, :L], ARC[i], DT, L - 1)
                for i, L in enumerate(lengths)
            ]
        )
        np.testing.assert_allclose(float(m.fit_history[0]), -ll.mean(), rtol=1e-7)
        # without lengths every step of the padded demonstrations counts, under horizon T - 1
        plain = ioc.fit(jax.random.PRNGKey(0), demos, ARC[:3], DT, 1, learning_rate=1e-12)
        ll2 = np.concatenate(
            [reference.soft_lqr_step_logliks(m.M, m.M_F, m.A, m.B, demos[i], ARC[i], DT, T - 1) for i in range(3)]
        )
        np.testing.assert_allclose(float(plain.fit_history[0]), -ll2.mean(), rtol=1e-7)
    with pytest.raises(ValueError, match="lengths"):
        ioc.fit(jax.random.PRNGKey(0), demos, ARC[:3], DT, 1, lengths=np.array([12, 1, 7]))


# --------------------------------------------------------------------------- TP-HSMM + DTW (paper 000)


@pytest.fixture(scope="module")
def tiny_tphsmm():
    """``test_goals.tiny_problem`` with isotropic covariances and unturned goal frames."""
    rng = np.random.default_rng(0)
    covs = np.broadcast_to(0.2 * np.eye(2), (3, 2, 2, 2)).copy()
    return tiny_problem(covs, rng, angle=0.0)


@pytest.mark.parametrize("align", ["closest", "time"])
def test_tphsmm_normalised_cost_against_numpy_and_streaming(tiny_tphsmm, align):
    model, frames, observed, plans = tiny_tphsmm
    beta = 5.0
    with enable_x64():
        pred = goals.tphsmm_predictor(model, frames, beta, 8, horizon=12, normalise=True, align=align)
        stream = np.asarray(predictors.run_predictor(pred, jnp.asarray(observed)).probs)
        for n in (2, 5, 8):
            obs = observed[:n]
            dist = []
            for plan in plans:
                idx = (
                    int(np.argmin(np.sum((plan - obs[-1]) ** 2, axis=1)))
                    if align == "closest"
                    else min(n - 1, len(plan) - 1)
                )
                d = reference.dtw_table(obs, plan[: idx + 1])[-1, -1]
                dist.append(d / (n * np.sum((plan[-1] - plan[0]) ** 2)))
            want = reference.softmax(-beta * np.array(dist))
            if n == 8:  # the batch form once (it plans and compiles per prefix length)
                got = goals.tphsmm_dtw_posterior(model, obs, frames, beta, 8, horizon=12, normalise=True, align=align)
                np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12)
            np.testing.assert_allclose(stream[n - 1], want, rtol=1e-8, atol=1e-12)
    with pytest.raises(ValueError, match="align"):
        goals.make_config(model, 8, horizon=12, align="nearest")


# --------------------------------------------------------------------------- the benchmark's scores


def test_benchmark_scores_and_stable_time_against_hand_counts():
    probs = np.zeros((2, 5, 3))
    probs[0, :, 0] = 1.0  # trial 0: right from the start (truth 0)
    probs[1, :3, 2] = 1.0  # trial 1: wrong for 3 steps, then right (truth 1)
    probs[1, 3:, 1] = 1.0
    lengths, truth = np.array([5, 5]), np.array([0, 1])
    np.testing.assert_array_equal(predictor_bench.prefix_index(lengths, 0.2), [0, 0])
    np.testing.assert_array_equal(predictor_bench.prefix_index(lengths, 0.7), [3, 3])
    correct, loss = predictor_bench.scores(probs, lengths, truth, (0.2, 0.7, 1.0))
    np.testing.assert_array_equal(correct, [[True, False], [True, True], [True, True]])
    np.testing.assert_allclose(loss[0], [0.0, -np.log(1e-6)])
    np.testing.assert_allclose(predictor_bench.stable_correct_fraction(probs, lengths, truth), [0.2, 0.8])
    res = predictor_bench.summary(
        probs, predictor_bench.Trials(np.zeros((2, 5, 2)), lengths, np.zeros((2, 3, 2)), truth, None, None), (0.2, 1.0)
    )
    lo, hi = res["accuracy_ci"][0]
    assert res["accuracy"] == [0.5, 1.0] and 0.0 < lo < 0.5 < hi < 1.0  # Wilson interval of 1/2


def test_rotated_scene_trials_keep_the_candidates_equidistant():
    path = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]])
    fr = predictor_bench.start_goal_frames(path[0], path[-1])
    angles = np.deg2rad([-30.0, 0.0, 30.0])
    t = predictor_bench.trials_by_rotation([path], [fr], [path[-1]], angles, [0])
    assert t.goals.shape == (3, 3, 2) and list(t.truth) == [0, 1, 2]
    np.testing.assert_allclose(np.linalg.norm(t.goals[0] - path[0], axis=1), 2.0)
    for k in range(3):
        np.testing.assert_allclose(t.paths[k, -1], t.goals[k, k], atol=1e-12)
        np.testing.assert_allclose(t.frames.b[k, k, 1], t.goals[k, k], atol=1e-12)


def test_six_d_poses_position_predictors_see_xyz_and_paper003_specs_match_intent():
    """The handrail layout of the benchmark (6-D poses): a position predictor's belief is its own
    on x, y, z (NumPy distance rule), and the AMM spec's belief is ``intent.amm_stream``'s."""
    rng = np.random.default_rng(0)
    goals6 = np.array([[0.8, -0.4, 0.35, 0.0, 0.0, 0.25], [0.8, -0.7, 0.22, -1.3, 0.25, 0.1]])
    lab = np.array([0, 1] * 4)
    T = 12
    paths = []
    for g in lab:
        p = _reach(rng, np.array([0.5, -0.6, 0.05]), goals6[g, :3], T=T, noise=0.002)
        tau = np.linspace(0, 1, T)[:, None]
        rpy = np.array([0.0, 0.35, -0.3]) + tau * (goals6[g, 3:] - np.array([0.0, 0.35, -0.3]))
        paths.append(np.concatenate([p, rpy + 0.01 * rng.normal(size=(T, 3))], 1))
    paths = np.asarray(paths)
    lengths = np.full(len(lab), T)
    fr = [predictor_bench.start_goal_frames(x[0, :3], g[:3]) for x in paths for g in goals6]
    frames = Frames(
        np.stack([f.A for f in fr]).reshape(len(lab), 2, 2, 3, 3),
        np.stack([f.b for f in fr]).reshape(len(lab), 2, 2, 3),
    )
    trials = predictor_bench.Trials(
        paths, lengths, np.broadcast_to(goals6, (len(lab), 2, 6)).copy(), lab, frames, np.arange(len(lab))
    )
    fit = predictor_bench.Demos(paths[..., :3], lengths, goals6[lab, :3], Frames(frames.A[:, 0], frames.b[:, 0]))
    ds = predictor_bench.Dataset(
        "six_d", 0.2, fit, trials, trials, "test", fit_poses=paths, fit_labels=lab, fit_objects=goals6
    )
    specs = {s.name: s for s in predictor_bench.make_specs(ds, include=["distance", "amm"])}
    assert set(specs) == {"distance", "amm"}
    key = jax.random.PRNGKey(0)
    art, static = predictor_bench.fit_spec(specs["distance"], ds, key)
    scale = predictor_bench.reach_scale(fit)
    probs = predictor_bench.beliefs(specs["distance"], art, static, {"beta": 2.0, "scale": scale}, trials)
    d = np.linalg.norm(paths[:, :, None, :3] - goals6[None, None, :, :3], axis=-1)
    want = np.exp(-2.0 / scale * d)
    np.testing.assert_allclose(probs, want / want.sum(-1, keepdims=True), atol=2e-5)
    art, static = predictor_bench.fit_spec(specs["amm"], ds, key)
    probs = predictor_bench.beliefs(specs["amm"], art, static, {"t": 1.0}, trials)
    track = intent.amm_stream(art, jnp.asarray(paths, jnp.float32), jnp.asarray(goals6, jnp.float32), length=lengths)
    np.testing.assert_allclose(probs, np.asarray(track.belief.probs), atol=1e-5)


def test_operator_reaches_run_through_the_driver_and_equal_a_direct_scan_of_the_operator():
    """The benchmark's simulated reaches are trials of the one driver (one compiled loop): each equals
    the operator alone scanned here with the trial's operator key, fed its own commands back (the
    robot follows exactly), cut from the plan's onset to its end."""
    key, dt, duration = jax.random.PRNGKey(3), 0.02, 1.2
    starts = np.array([[0.35, 0.0, 0.25], [0.32, 0.04, 0.22], [0.33, 0.0, 0.30]])
    goal_sets = np.broadcast_to(ARC * 0.4 + np.array([0.35, 0.0, 0.25]), (3, 4, 3)).copy()
    gi = np.array([0, 2, 3])
    device = operators.vr_controller()
    before = trial.compiled_loops()
    paths = predictor_bench.operator_reaches(key, starts, goal_sets, gi, device, dt, duration=duration)
    assert trial.compiled_loops() == before + 1
    params, op = operators.OperatorParams(via_std=0.05), operators.human()
    dt32 = jnp.float32(dt)
    for i, path in enumerate(paths):
        k_op = jax.random.split(trial.trial_keys(key, 0, 3)[i])[1]
        s = jnp.asarray(starts[i], jnp.float32)
        state = op.init(k_op, params, device, s, jnp.asarray(goal_sets[i], jnp.float32), gi[i], dt32)

        def step(carry, k):
            st, ee = carry
            st, cmd = op.update(st, operators.OperatorObservation(k.astype(jnp.float32) * dt32, ee))
            return (st, cmd), cmd

        cmds = jax.lax.scan(step, (state, s), jnp.arange(int(round(duration / dt))))[1]
        full = np.concatenate([starts[i][None], np.asarray(cmds)])
        e0, e1 = float(state.seg_t0), float(state.seg_t0 + state.seg_T)
        want = full[int(round(e0 / dt)) : int(min(len(full), max(round(e0 / dt) + 3, round(e1 / dt) + 1)))]
        assert len(path) == len(want) >= 3
        np.testing.assert_allclose(path, want, atol=1e-6)
        assert np.linalg.norm(path[-1] - goal_sets[i, gi[i]]) < np.linalg.norm(path[0] - goal_sets[i, gi[i]])
