"""Maximum-entropy inverse LQR goal prediction (paper 001 eq 1-11) and the baseline predictors."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference
from compiles import assert_compiles_once

from jaxtele.core import lqr
from jaxtele.kernels import maxent_lqr
from jaxtele.methods import ioc
from jaxtele.methods import predictors as pred

DT = 0.1
T = 16  # positions per demonstration -> horizon 15
GOALS = np.array([[1.0, 0.0, 0.0], [0.8, 0.6, 0.0], [0.8, 0.0, 0.6], [0.6, 0.6, 0.5]])
N_DEMO, N_TEST = 192, 16


# --------------------------------------------------------------------------- NumPy references


def np_soft_riccati(A, B, M, P_final, Sigma, H):
    """Float64 soft Bellman recursion written from eq 4-6 (standard, non-Joseph form)."""
    n, m = B.shape
    P, c = P_final, 0.0
    Ks, Hs, lns, Ps, cs = [], [], [], [P], [c]
    for _ in range(H):
        BA = np.concatenate([B, A], axis=1)
        G = M + BA.T @ P @ BA
        Gaa, Gas, Gss = G[:m, :m], G[:m, m:], G[m:, m:]
        K = np.linalg.solve(Gaa, Gas)
        ln = 0.5 * np.linalg.slogdet(Gaa)[1] - 0.5 * m * np.log(np.pi)
        c = c + np.trace(P @ Sigma) + ln
        P = Gss - Gas.T @ np.linalg.solve(Gaa, Gas)
        Ks.append(K), Hs.append(Gaa), lns.append(ln), Ps.append(P), cs.append(c)
    rev = lambda x: np.array(x[::-1])
    return rev(Ks), rev(Hs), rev(lns), rev(Ps), rev(cs)


def random_problem(rng, n, m):
    A = rng.normal(size=(n, n)) * 0.5 + np.eye(n)
    B = rng.normal(size=(n, m))
    L = rng.normal(size=(m + n, m + n))
    M = L @ L.T / (m + n) + 0.1 * np.eye(m + n)  # dense, with state-action cross terms
    Lf = rng.normal(size=(n, n))
    S = rng.normal(size=(n, n)) * 0.1
    return A, B, M, Lf @ Lf.T, S @ S.T


# --------------------------------------------------------------------------- fixtures


def generating_model():
    A, B = ioc.dynamics(DT)
    M = np.zeros((13, 13))
    M[:3, :3] = 5 * np.eye(3)  # velocity (action) cost
    M[12 - 3 : 12, 12 - 3 : 12] = 0.002 * np.eye(3)  # acceleration cost
    MF = np.zeros((9, 9))
    MF[:3, :3] = 100 * np.eye(3)  # reach the goal ...
    MF[3:6, 3:6] = 2 * np.eye(3)  # ... slowing down
    return ioc.IOCModel(
        jnp.asarray(M), jnp.asarray(MF), A, B, jnp.zeros((10, 10)), jnp.asarray(DT), T - 1, jnp.zeros(0)
    )


sample_many = jax.jit(jax.vmap(ioc.sample_trajectories, in_axes=(0, None, 0, None, None)), static_argnums=4)
posterior_paths = jax.jit(jax.vmap(ioc.goal_posterior_path, in_axes=(None, 0, None, None, None)))
posterior = jax.jit(ioc.goal_posterior)
loglik = jax.jit(ioc.log_likelihood)


@pytest.fixture(scope="module")
def true_model():
    return generating_model()


@pytest.fixture(scope="module")
def data(true_model):
    # One sampling call for demonstrations and held-out trials (one compiled shape).
    s0 = ioc.initial_state(jnp.zeros(3))
    gi = np.arange(N_DEMO + N_TEST) % len(GOALS)
    trajs = np.asarray(
        sample_many(jax.random.split(jax.random.PRNGKey(0), N_DEMO + N_TEST), true_model, jnp.asarray(GOALS[gi]), s0, T)
    )
    return trajs[:N_DEMO], gi[:N_DEMO], trajs[N_DEMO:], gi[N_DEMO:]


@pytest.fixture(scope="module")
def fitted(data):
    demos, gi, _, _ = data
    return ioc.fit(jax.random.PRNGKey(2), demos, GOALS[gi], DT, 200, learning_rate=0.1)


# --------------------------------------------------------------------------- the recursion


def test_soft_riccati_matches_numpy():
    rng = np.random.default_rng(0)
    n, m, H = 4, 2, 6
    A, B, M, Pf, Sig = random_problem(rng, n, m)
    pol = jax.jit(maxent_lqr.soft_riccati, static_argnums=5)(A, B, M, Pf, Sig, H)
    K, Hs, ln, P, c = np_soft_riccati(A, B, M, Pf, Sig, H)
    for got, want in zip(pol, (K, Hs, ln, P, c)):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-9, atol=1e-9)


def test_soft_value_and_normalisation_by_quadrature():
    """V_t = -log int exp(-Q_t) da (eq 5-6) and int pi_t(a|s) da = 1 (eq 4), on a 2-D action grid."""
    rng = np.random.default_rng(1)
    n, m, H = 3, 2, 3
    A, B, M, Pf, Sig = random_problem(rng, n, m)
    pol = maxent_lqr.soft_riccati(A, B, M, Pf, Sig, H)
    P, c = np.asarray(pol.P), np.asarray(pol.c)
    for t in (0, H - 1):
        s = rng.normal(size=n)
        mean = -np.asarray(pol.K[t]) @ s
        half = 10 * np.sqrt(np.linalg.eigvalsh(np.linalg.inv(2 * np.asarray(pol.H[t]))).max())
        g = np.linspace(-half, half, 401)
        a = mean + np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, m)
        da = (g[1] - g[0]) ** 2
        z = np.concatenate([a, np.broadcast_to(s, (len(a), n))], axis=1)
        nxt = s @ A.T + a @ B.T
        Q = (
            np.einsum("ki,ij,kj->k", z, M, z)
            + np.einsum("ki,ij,kj->k", nxt, P[t + 1], nxt)
            + np.trace(P[t + 1] @ Sig)
            + c[t + 1]
        )
        V_quad = -np.log(np.sum(np.exp(-(Q - Q.min()))) * da) + Q.min()
        assert s @ P[t] @ s + c[t] == pytest.approx(V_quad, abs=1e-8)
        logp = jax.vmap(maxent_lqr.policy_logpdf, in_axes=(None, None, None, None, 0))(
            pol.K[t], pol.H[t], pol.log_norm[t], jnp.asarray(s), jnp.asarray(a)
        )
        assert float(jnp.sum(jnp.exp(logp)) * da) == pytest.approx(1.0, abs=1e-8)
        np.testing.assert_allclose(np.asarray(logp), -(Q - (s @ P[t] @ s + c[t])), atol=1e-8)


def test_mean_policy_is_ordinary_lqr():
    rng = np.random.default_rng(2)
    n, m, H = 4, 2, 8
    A, B, _, Qf, _ = random_problem(rng, n, m)
    Lq = rng.normal(size=(n, n))
    Q, R = Lq @ Lq.T, np.diag([0.5, 2.0])
    M = np.zeros((m + n, m + n))
    M[:m, :m], M[m:, m:] = R, Q  # no cross term, no noise
    pol = maxent_lqr.soft_riccati(A, B, M, Qf, np.zeros((n, n)), H)
    K, P = lqr.riccati(A, B, Q, R, Qf, H)
    np.testing.assert_allclose(np.asarray(pol.K), np.asarray(K), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(pol.P), np.asarray(P), rtol=1e-8, atol=1e-10)


def test_float32_recursion_finite():
    rng = np.random.default_rng(3)
    A, B, M, Pf, Sig = (x.astype(np.float32) for x in random_problem(rng, 4, 2))
    pol = maxent_lqr.soft_riccati(A, B, M, Pf, Sig, 50)
    assert pol.K.dtype == jnp.float32
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in pol)


# --------------------------------------------------------------------------- the model


def test_dynamics_reproduce_finite_differences():
    rng = np.random.default_rng(4)
    p = np.cumsum(rng.normal(size=(7, 3)), axis=0)
    states, actions = ioc.states_from_positions(jnp.asarray(p), DT)
    A, B = ioc.dynamics(DT)
    np.testing.assert_allclose(
        np.asarray(states[1:]),
        np.asarray(states[:-1] @ A.T + actions @ B.T),
        rtol=1e-12,
        atol=1e-9 * np.abs(np.asarray(states)).max(),
    )
    np.testing.assert_allclose(np.asarray(actions), np.diff(p, axis=0) / DT)
    np.testing.assert_allclose(np.asarray(states[0]), np.r_[p[0], np.zeros(6), 1.0])
    np.testing.assert_allclose(np.asarray(states[2, 6:9]), (p[2] - 2 * p[1] + p[0]) / DT**2)


@jax.jit
def ll_and_value(model, traj, g):
    pol = ioc.policy(model)
    x0 = ioc.augment(ioc.initial_state(traj[0]), g)
    return ioc.step_log_likelihoods(model, traj, g, DT), maxent_lqr.soft_value(pol.P[0], pol.c[0], x0)


def test_log_likelihood_matches_per_goal_numpy(true_model, data):
    """The goal-augmented recursion equals one NumPy recursion per goal, and log pi is N(-Ks, (2H)^-1)."""
    _, _, test, _ = data
    model = true_model._replace(Sigma_w=jnp.eye(10).at[9, 9].set(0.0) * 1e-3)
    A, B, M, MF = (np.asarray(x) for x in (model.A, model.B, model.M, model.M_F))
    traj = test[0]
    v = np.vstack([np.zeros(3), np.diff(traj, axis=0) / DT])
    acc = np.vstack([np.zeros(3), np.diff(v, axis=0) / DT])
    S = np.hstack([traj, v, acc, np.ones((T, 1))])
    for g in GOALS[[0, 3]]:
        E = np.hstack([np.eye(9), -np.r_[g, np.zeros(6)][:, None]])
        K, Hs, _, Ps, cs = np_soft_riccati(A, B, M, E.T @ MF @ E, np.asarray(model.Sigma_w), T - 1)
        want = [reference.gauss_logpdf(v[k + 1], -K[k] @ S[k], np.linalg.inv(2 * Hs[k])) for k in range(T - 1)]
        got, V0 = ll_and_value(model, jnp.asarray(traj), jnp.asarray(g))
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-9, atol=1e-9)
        # Soft value from the augmented recursion at the start state equals the per-goal one.
        assert float(V0) == pytest.approx(S[0] @ Ps[0] @ S[0] + cs[0], rel=1e-9)


def test_mean_log_likelihood_is_the_mean_of_numpy_step_log_densities(true_model, data):
    """log_likelihood is the mean over demonstrations and steps of log pi(a_k | s_k, g): its scale
    matters (fit's history and model comparison read it), so it is checked against NumPy, not
    against the library's own per-step function."""
    _, _, test, gi = data
    model = true_model._replace(Sigma_w=jnp.eye(10).at[9, 9].set(0.0) * 1e-3)
    A, B, M, MF = (np.asarray(x) for x in (model.A, model.B, model.M, model.M_F))
    want = []
    for traj, g in zip(test[:2], GOALS[gi[:2]]):
        v = np.vstack([np.zeros(3), np.diff(traj, axis=0) / DT])
        acc = np.vstack([np.zeros(3), np.diff(v, axis=0) / DT])
        S = np.hstack([traj, v, acc, np.ones((T, 1))])
        E = np.hstack([np.eye(9), -np.r_[g, np.zeros(6)][:, None]])
        K, Hs, _, _, _ = np_soft_riccati(A, B, M, E.T @ MF @ E, np.asarray(model.Sigma_w), T - 1)
        want += [reference.gauss_logpdf(v[k + 1], -K[k] @ S[k], np.linalg.inv(2 * Hs[k])) for k in range(T - 1)]
    got = loglik(model, jnp.asarray(test[:2]), jnp.asarray(GOALS[gi[:2]]), DT)
    assert float(got) == pytest.approx(np.mean(want), rel=1e-9)


def test_fit_history_and_best_iterate(fitted, data):
    demos, gi, _, _ = data
    h = np.asarray(fitted.fit_history)
    assert h.shape == (200,) and np.all(np.isfinite(h))
    assert h[-1] < h[0] - 1.0
    # The returned model is the best iterate: its loss is at most the best recorded one.
    nll = -float(loglik(fitted, demos, GOALS[gi], DT))
    assert nll <= h.min() + 1e-9
    assert fitted.horizon == T - 1
    np.testing.assert_allclose(np.asarray(fitted.M), np.asarray(fitted.M).T)
    assert np.linalg.eigvalsh(np.asarray(fitted.M)).min() > 0
    assert np.linalg.eigvalsh(np.asarray(fitted.M_F)).min() > 0


def test_fit_recovers_generating_policy(true_model, fitted, data):
    """Sample from a known max-ent LQR policy, fit, compare on held-out trajectories."""
    _, _, test, gi_test = data
    ll_true = float(loglik(true_model, test, GOALS[gi_test], DT))
    ll_fit = float(loglik(fitted, test, GOALS[gi_test], DT))
    assert ll_fit > ll_true - 0.05  # nats per action, on held-out data
    p_true = np.asarray(posterior_paths(true_model, test, jnp.asarray(GOALS), DT, 0.0))
    p_fit = np.asarray(posterior_paths(fitted, test, jnp.asarray(GOALS), DT, 0.0))
    diff = np.abs(p_true - p_fit)
    assert diff.mean() < 0.02 and np.quantile(diff, 0.95) < 0.08
    confident = p_true.max(-1) > 0.6
    assert np.all(p_true.argmax(-1)[confident] == p_fit.argmax(-1)[confident])


@pytest.mark.parametrize("which", ["true", "fitted"])
def test_true_goal_wins_late(which, true_model, fitted, data):
    _, _, test, gi_test = data
    model = true_model if which == "true" else fitted
    probs = np.asarray(posterior_paths(model, test, jnp.asarray(GOALS), DT, 0.0))
    assert np.all(probs[:, int(0.8 * (T - 1))].argmax(-1) == gi_test)
    assert np.all(probs[:, -1].argmax(-1) == gi_test)
    assert probs[:, -1, :][np.arange(N_TEST), gi_test].min() > 0.9


def test_posterior_normalised_and_permutation_equivariant(fitted, data):
    _, _, test, _ = data
    obs = jnp.asarray(test[3])
    p = np.asarray(posterior(fitted, obs, jnp.asarray(GOALS), DT, 1.5, 6))
    assert p.shape == (4,) and p.sum() == pytest.approx(1.0, abs=1e-12) and np.all(p >= 0)
    perm = np.array([2, 0, 3, 1])
    p_perm = np.asarray(posterior(fitted, obs, jnp.asarray(GOALS[perm]), DT, 1.5, 6))
    np.testing.assert_allclose(p_perm, p[perm], atol=1e-12)


def test_length_masks_padding_and_vmap(fitted, data):
    """goal_posterior on a padded trajectory with `length` = the vmapped path's row length-1."""
    _, _, test, _ = data
    paths = np.asarray(posterior_paths(fitted, test, jnp.asarray(GOALS), DT, 0.7))
    for n, k in ((0, 1), (5, 4), (9, T)):
        got = posterior(fitted, jnp.asarray(test[n]), jnp.asarray(GOALS), DT, 0.7, k)
        np.testing.assert_allclose(np.asarray(got), paths[n, k - 1], atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(ioc.goal_posterior(fitted, test[2], GOALS, DT, 0.7)), paths[2, -1], atol=1e-12
    )


grad_beta = jax.jit(
    jax.grad(lambda m, obs, k, b: ioc.goal_posterior(m, obs, jnp.asarray(GOALS), DT, b, k)[1], argnums=3)
)


def test_distance_prior_and_beta_gradient(fitted, data):
    _, _, test, _ = data
    goals = jnp.asarray(GOALS)
    # One observation: no action yet, so the posterior is the prior of eq 11.
    traj = np.array(test[0])
    np.testing.assert_allclose(np.asarray(posterior(fitted, jnp.asarray(traj), goals, DT, 0.0, 1)), 0.25)
    traj[0] = [0.9, 0.5, 0.1]
    d = np.linalg.norm(GOALS - traj[0], axis=1)
    want = np.exp(-3.0 * d) / np.exp(-3.0 * d).sum()
    np.testing.assert_allclose(np.asarray(posterior(fitted, jnp.asarray(traj), goals, DT, 3.0, 1)), want, atol=1e-12)
    # Differentiable in beta, and the gradient agrees with finite differences.
    obs = jnp.asarray(test[1])
    g = float(grad_beta(fitted, obs, 5, 2.0))
    f = lambda b: float(posterior(fitted, obs, goals, DT, b, 5)[1])
    fd = (f(2.0 + 1e-5) - f(2.0 - 1e-5)) / 2e-5
    assert np.isfinite(g) and g != 0.0 and g == pytest.approx(fd, rel=1e-5, abs=1e-9)
    # On a goal exactly the distance is zero: the smoothed norm keeps the gradient finite.
    on_goal = jnp.broadcast_to(goals[1], (T, 3))
    assert np.isfinite(float(grad_beta(fitted, on_goal, 1, 1.0)))


def test_checkpoint_round_trip(fitted, data, tmp_path):
    from jaxtele.core import checkpoint

    _, _, test, _ = data
    checkpoint.save(tmp_path / "ioc", fitted, {"note": "test"})
    model, meta = checkpoint.load(tmp_path / "ioc", kind=ioc.IOCModel)
    assert meta == {"note": "test"} and model.horizon == fitted.horizon
    for a, b in zip(jax.tree_util.tree_leaves(model), jax.tree_util.tree_leaves(fitted)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(
        np.asarray(posterior(model, jnp.asarray(test[0]), jnp.asarray(GOALS), DT, 0.0, 8)),
        np.asarray(posterior(fitted, jnp.asarray(test[0]), jnp.asarray(GOALS), DT, 0.0, 8)),
    )


def test_most_likely_intent():
    probs = jnp.array([0.1, 0.6, 0.3])
    assert float(ioc.most_likely_intent(probs)) == pytest.approx(0.6)
    assert jax.vmap(ioc.most_likely_intent)(jnp.stack([probs, probs[::-1]])).shape == (2,)


def run_predictor(predictor, traj):
    def step(state, p):
        state, belief = predictor.update(state, p)
        return state, belief

    _, beliefs = jax.lax.scan(step, predictor.init(), jnp.asarray(traj))
    return beliefs


def test_streaming_equals_batch(fitted, data):
    _, _, test, _ = data
    # Longer than the horizon, so the reuse of the last policy is exercised as well.
    traj = np.concatenate([test[6], test[6][-1] + np.cumsum(np.full((5, 3), 0.01), axis=0)])
    beta = 1.3
    beliefs = jax.jit(run_predictor, static_argnums=0)(ioc.ioc_predictor(fitted, GOALS, DT, beta), traj)
    batch = np.asarray(jax.jit(ioc.goal_posterior_path)(fitted, traj, jnp.asarray(GOALS), DT, beta))
    np.testing.assert_allclose(np.asarray(beliefs.probs), batch, atol=1e-12)
    p = np.asarray(beliefs.probs)
    ent = -np.sum(p * np.log(np.maximum(p, 1e-300)), axis=1)
    np.testing.assert_allclose(np.asarray(beliefs.confidence), 1 - ent / np.log(4), atol=1e-9)


@pytest.mark.parametrize("goal_frame", [False, True])
def test_a_nan_position_keeps_the_last_belief(true_model, goal_frame):
    """NaN positions interleaved: each returns the belief before it, and the rest of the stream is
    the stream without them (the state does not advance)."""
    traj = np.cumsum(np.full((6, 3), 0.02), axis=0)
    with_nan = np.insert(traj, [0, 3, 6], np.nan, axis=0)
    run = jax.jit(run_predictor, static_argnums=0)
    pred = ioc.ioc_predictor(true_model, GOALS, DT, 0.5, goal_frame=goal_frame)
    clean, held = np.asarray(run(pred, traj).probs), np.asarray(run(pred, with_nan).probs)
    np.testing.assert_allclose(held[0], 0.25)
    np.testing.assert_allclose(np.delete(held, [0, 4, 8], axis=0), clean, rtol=1e-12)
    np.testing.assert_array_equal(held[4], held[3])
    np.testing.assert_array_equal(held[8], held[7])


def test_mind_change(true_model):
    """Head for goal 0, then switch to goal 3: the streaming belief follows."""
    pol = ioc.policy(true_model)
    A, B = np.asarray(true_model.A), np.asarray(true_model.B)
    s = np.asarray(ioc.initial_state(jnp.zeros(3)))
    traj = [s[:3]]
    for t in range(T - 1):
        g = GOALS[0] if t < 6 else GOALS[3]
        a = -np.asarray(pol.K[t]) @ np.r_[s, g]
        s = A @ s + B @ a
        traj.append(s[:3])
    beliefs = run_predictor(ioc.ioc_predictor(true_model, GOALS, DT, 0.0), np.array(traj))
    probs = np.asarray(beliefs.probs)
    assert probs[5].argmax() == 0 and probs[-1].argmax() == 3


def test_float32_fit_and_posterior(data):
    demos, gi, test, _ = data
    demos32 = demos[:16].astype(np.float32)
    model = ioc.fit(jax.random.PRNGKey(0), demos32, GOALS[gi[:16]].astype(np.float32), DT, 20)
    assert model.M.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(model.fit_history)))
    p = ioc.goal_posterior(model, test[0].astype(np.float32), GOALS.astype(np.float32), DT, 1.0)
    assert p.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(p)))
    assert float(p.sum()) == pytest.approx(1.0, abs=1e-5)


def test_bad_input(fitted, data):
    demos, gi, test, _ = data
    goals = GOALS[gi]
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="goals"):
        ioc.goal_posterior(fitted, test[0], np.zeros((0, 3)), DT)
    with pytest.raises(ValueError, match="goals"):
        ioc.goal_posterior(fitted, test[0], GOALS[:, :2], DT)
    with pytest.raises(ValueError, match="observed"):
        ioc.goal_posterior(fitted, np.zeros((0, 3)), GOALS, DT)
    bad = test[0].copy()
    bad[2, 1] = np.inf
    with pytest.raises(ValueError, match="observed"):
        ioc.goal_posterior(fitted, bad, GOALS, DT)
    with pytest.raises(ValueError, match="dt"):
        ioc.goal_posterior(fitted, test[0], GOALS, 0.0)
    with pytest.raises(ValueError, match="dt"):
        ioc.goal_posterior(fitted, test[0], GOALS, 2 * DT)  # not the model's sampling period
    with pytest.raises(ValueError, match="goals"):
        ioc.ioc_predictor(fitted, np.zeros((0, 3)), DT)
    with pytest.raises(ValueError, match="goals"):
        ioc.fit(key, demos, goals[:-1], DT, 1)
    with pytest.raises(ValueError, match="goals"):
        ioc.fit(key, demos, goals[:, :2], DT, 1)
    with pytest.raises(ValueError, match="demos"):
        ioc.fit(key, demos[:, :1], goals, DT, 1)
    with pytest.raises(ValueError, match="demos"):
        ioc.fit(key, demos[..., :2], goals, DT, 1)
    bad = demos.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="demos"):
        ioc.fit(key, bad, goals, DT, 1)
    with pytest.raises(ValueError, match="dt"):
        ioc.fit(key, demos, goals, -0.1, 1)
    with pytest.raises(ValueError, match="n_iter"):
        ioc.fit(key, demos, goals, DT, 0)


# --------------------------------------------------------------------------- baselines


def test_confidence():
    assert float(pred.confidence(jnp.full(5, 0.2))) == pytest.approx(0.0, abs=1e-12)
    assert float(pred.confidence(jnp.array([0.0, 1.0, 0.0]))) == pytest.approx(1.0)
    assert float(pred.confidence(jnp.array([1.0]))) == 1.0
    p = jnp.array([0.7, 0.2, 0.1])
    assert float(pred.confidence(p)) == pytest.approx(1 + float(jnp.sum(p * jnp.log(p))) / np.log(3))
    assert np.isfinite(float(jax.grad(lambda x: pred.confidence(jax.nn.softmax(x)))(jnp.array([50.0, 0.0, 0.0]))[0]))


def test_distance_predictor():
    beta = 2.0
    traj = np.array([[0.0, 0, 0], [0.5, 0.3, 0.1], [0.7, 0.1, 0.5]])
    beliefs = run_predictor(pred.distance_predictor(GOALS, beta), traj)
    for t, p in enumerate(traj):
        d = np.linalg.norm(GOALS - p, axis=1)
        np.testing.assert_allclose(
            np.asarray(beliefs.probs[t]), np.exp(-beta * d) / np.exp(-beta * d).sum(), atol=1e-12
        )
    with pytest.raises(ValueError, match="goals"):
        pred.distance_predictor(np.zeros((0, 3)), beta)


def test_moving_towards_predictor():
    goals = np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0]])
    kappa, window = 5.0, 3
    predictor = pred.moving_towards_predictor(goals, kappa=kappa, window=window)
    # Towards goal 0 for 4 steps, a pause, then towards goal 1.
    steps = [np.zeros(3)] + [np.array([0.1 * k, 0, 0]) for k in range(1, 5)]
    steps += [steps[-1]] * 2
    steps += [steps[-1] + np.array([-0.05, 0.1, 0]) * k for k in range(1, 5)]
    traj = np.array(steps)
    probs = np.asarray(run_predictor(predictor, traj).probs)
    np.testing.assert_allclose(probs[0], 1 / 3)  # no motion yet: uniform
    assert probs[4].argmax() == 0
    np.testing.assert_allclose(probs[6], probs[4])  # a pause keeps the belief
    assert probs[-1].argmax() == 1  # the window forgets the old direction
    # Reference for the last belief: mean cosine over the last `window` displacements.
    cos = []
    for t in range(len(traj) - window, len(traj)):
        d = traj[t] - traj[t - 1]
        tg = goals - traj[t]
        cos.append(tg @ d / (np.linalg.norm(tg, axis=1) * np.linalg.norm(d)))
    logits = kappa * np.mean(cos, axis=0)
    np.testing.assert_allclose(probs[-1], np.exp(logits) / np.exp(logits).sum(), atol=1e-9)
    with pytest.raises(ValueError, match="window"):
        pred.moving_towards_predictor(goals, window=0)


def test_posterior_after_k_actions_equals_numpy_softmax(true_model, data):
    """P(g | s_0..s_k) is the softmax over goals of the sum of the k step
    log-likelihoods (a float64 NumPy soft-LQR per goal, without the goal-augmented state) minus
    beta times the distance of p_k to the goal; batch (prefix and padded with length) and streaming."""
    _, _, test, _ = data
    traj, beta = test[3], 0.7
    m = true_model
    steps = np.stack(
        [reference.soft_lqr_step_logliks(m.M, m.M_F, m.A, m.B, traj, g, DT, m.horizon) for g in GOALS]
    )  # (G, T-1)
    streaming = np.asarray(run_predictor(ioc.ioc_predictor(m, GOALS, DT, beta), traj).probs)

    def ref(k, scale=1.0):
        dist = np.linalg.norm(traj[k] - GOALS, axis=1)
        return reference.softmax(scale * steps[:, :k].sum(axis=1) - beta * dist)

    discriminates = False
    for k in (1, 2, 4, T - 1):
        want = ref(k)
        np.testing.assert_allclose(ioc.goal_posterior(m, traj[: k + 1], GOALS, DT, beta), want, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(
            ioc.goal_posterior(m, traj, GOALS, DT, beta, length=k + 1), want, rtol=1e-9, atol=1e-14
        )
        np.testing.assert_allclose(streaming[k], want, rtol=1e-9, atol=1e-14)
        discriminates |= np.max(np.abs(ref(k, 0.5) - want)) > 1e-3
    assert discriminates  # a posterior with half the log-likelihood would fail this test


def test_posterior_refuses_bad_beta_and_length(fitted, data):
    _, _, test, _ = data
    obs = test[0]
    for beta, match in [
        (np.nan, "beta: expected a finite number >= 0"),
        (-1.0, "beta: expected a finite number >= 0"),
        (np.ones(2), r"beta: expected a scalar >= 0, got shape \(2,\)"),
    ]:
        with pytest.raises(ValueError, match=match):
            ioc.goal_posterior(fitted, obs, GOALS, DT, beta)
        with pytest.raises(ValueError, match="beta"):
            ioc.ioc_predictor(fitted, GOALS, DT, beta)
    for length in (0, len(obs) + 1):
        with pytest.raises(ValueError, match=rf"length: expected an integer in 1\.\.{len(obs)}"):
            ioc.goal_posterior(fitted, obs, GOALS, DT, 0.5, length=length)


def test_fit_with_a_diverging_learning_rate_is_refused(data):
    demos, gi, _, _ = data
    with pytest.raises(ValueError, match="learning_rate: the optimisation diverged"):
        ioc.fit(jax.random.PRNGKey(0), demos[:4], GOALS[gi[:4]], DT, 3, learning_rate=1e4)


def test_posterior_compiles_once_per_shape(true_model, data):
    _, _, test, _ = data
    other = true_model._replace(M_F=true_model.M_F * 2.0)
    p = assert_compiles_once(
        ioc.goal_posterior, (true_model, test[0], GOALS, DT, 0.3), (other, test[1], GOALS, DT, 0.6)
    )
    assert not np.allclose(p[0], p[1])
    assert_compiles_once(ioc.policy, (true_model,), (other,))


class TestJitAndEager(chex.TestCase):
    """The public functions, traced under jit and run eagerly, against float64 NumPy (the module
    docstring's equations, ``reference.soft_lqr_step_logliks``), with the docstrings' shapes."""

    def setUp(self):
        super().setUp()
        self.model = generating_model()
        rng = np.random.default_rng(40)
        self.trajs = np.cumsum(rng.normal(scale=0.05, size=(2, T, 3)), axis=1)

    def _steps(self, traj, goal):
        m = self.model
        return reference.soft_lqr_step_logliks(m.M, m.M_F, m.A, m.B, traj, goal, DT, m.horizon)

    @chex.variants(with_jit=True, without_jit=True)
    def test_dynamics_states_and_augmentation(self):
        A, B = self.variant(ioc.dynamics)(DT)
        chex.assert_shape([A, B], [(10, 10), (10, 3)])
        p = self.trajs[0]
        states, actions = self.variant(ioc.states_from_positions)(jnp.asarray(p), DT)
        chex.assert_shape([states, actions], [(T, 10), (T - 1, 3)])
        v = np.vstack([np.zeros(3), np.diff(p, axis=0) / DT])
        acc = np.vstack([np.zeros(3), np.diff(v, axis=0) / DT])
        np.testing.assert_allclose(states, np.hstack([p, v, acc, np.ones((T, 1))]), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(actions, v[1:], rtol=1e-12, atol=1e-12)
        # p+ = p + dt a, v+ = a, acc+ = (a - v) / dt: the finite differences, exactly
        s = np.hstack([p, v, acc, np.ones((T, 1))])
        np.testing.assert_allclose(s[:-1] @ np.asarray(A).T + v[1:] @ np.asarray(B).T, s[1:], rtol=1e-10, atol=1e-10)
        s0 = self.variant(ioc.initial_state)(jnp.asarray(p[0]))
        np.testing.assert_array_equal(s0, np.r_[p[0], np.zeros(6), 1.0])
        x = self.variant(ioc.augment)(s0, jnp.asarray(GOALS[1]))
        np.testing.assert_array_equal(x, np.r_[p[0], np.zeros(6), 1.0, GOALS[1]])
        A_x, B_x, M_x, P_H, S_x = self.variant(ioc.augmented_problem)(self.model)
        chex.assert_shape([A_x, B_x, M_x, P_H, S_x], [(13, 13), (13, 3), (16, 16), (13, 13), (13, 13)])
        # the terminal cost of x = [s, g] is (s[:9] - [g, 0, 0])' M_F (...)
        xg = np.r_[s[-1], GOALS[2]]
        dev = s[-1, :9] - np.r_[GOALS[2], np.zeros(6)]
        assert float(xg @ np.asarray(P_H) @ xg) == pytest.approx(dev @ np.asarray(self.model.M_F) @ dev, rel=1e-12)

    @chex.variants(with_jit=True, without_jit=True)
    def test_likelihoods_and_posteriors(self):
        m, traj, beta = self.model, self.trajs[1], 0.4
        steps = np.stack([self._steps(traj, g) for g in GOALS])  # (G, T-1)
        got = self.variant(ioc.step_log_likelihoods)(m, jnp.asarray(traj), jnp.asarray(GOALS[0]), DT)
        chex.assert_shape(got, (T - 1,))
        np.testing.assert_allclose(got, steps[0], rtol=1e-9, atol=1e-9)
        goals = GOALS[[0, 2]]
        ll = self.variant(ioc.log_likelihood)(m, jnp.asarray(self.trajs), jnp.asarray(goals), DT)
        chex.assert_shape(ll, ())
        want = np.mean([self._steps(t, g) for t, g in zip(self.trajs, goals)])
        assert float(ll) == pytest.approx(want, rel=1e-9)

        def ref(k):
            return reference.softmax(steps[:, :k].sum(axis=1) - beta * np.linalg.norm(traj[k] - GOALS, axis=1))

        post = self.variant(ioc.goal_posterior)(m, jnp.asarray(traj), jnp.asarray(GOALS), DT, beta)
        chex.assert_shape(post, (len(GOALS),))
        np.testing.assert_allclose(post, ref(T - 1), rtol=1e-9, atol=1e-14)
        path = self.variant(ioc.goal_posterior_path)(m, jnp.asarray(traj), jnp.asarray(GOALS), DT, beta)
        chex.assert_shape(path, (T, len(GOALS)))
        for k in (0, 3, T - 1):
            np.testing.assert_allclose(path[k], ref(k), rtol=1e-9, atol=1e-14)
        top = self.variant(ioc.most_likely_intent)(jnp.asarray(path))
        np.testing.assert_array_equal(top, np.asarray(path).max(axis=-1))

    @chex.variants(with_jit=True, without_jit=True)
    def test_goal_frame_smoothing_and_sampling(self):
        p, start, goal = self.trajs[0], self.trajs[0][0], GOALS[3]
        R = self.variant(ioc.goal_frame_rotation)(jnp.asarray(start), jnp.asarray(goal))
        chex.assert_shape(R, (3, 3))
        np.testing.assert_allclose(np.asarray(R).T @ np.asarray(R), np.eye(3), atol=1e-12)
        assert float(np.linalg.det(np.asarray(R))) == pytest.approx(1.0, abs=1e-12)
        local, g = self.variant(ioc.to_goal_frame)(jnp.asarray(p), jnp.asarray(start), jnp.asarray(goal))
        chex.assert_shape([local, g], [(T, 3), (3,)])
        np.testing.assert_allclose(g, [np.linalg.norm(goal - start), 0.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(local, axis=1), np.linalg.norm(p - start, axis=1), rtol=1e-12)
        q = self.variant(ioc.causal_smooth)(jnp.asarray(p), 0.3)
        want = [p[0]]
        for x in p[1:]:
            want.append(want[-1] + 0.3 * (x - want[-1]))
        np.testing.assert_allclose(q, np.array(want), rtol=1e-12, atol=1e-14)
        s0 = ioc.initial_state(jnp.asarray(start))
        draw = self.variant(ioc.sample_trajectories, static_argnums=4)
        x = draw(jax.random.PRNGKey(5), self.model, jnp.asarray(goal), s0, T)
        chex.assert_shape(x, (T, 3))
        np.testing.assert_allclose(
            x, ioc.sample_trajectories(jax.random.PRNGKey(5), self.model, goal, s0, T), rtol=1e-10
        )
        np.testing.assert_allclose(x[0], start, atol=1e-12)
