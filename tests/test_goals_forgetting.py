"""The forgetting DTW of the paper-000 predictor (``goals`` discount): the recursion against
a brute force over warping paths, the posterior against a float64 NumPy reference (plain loops),
streaming == recompute == batch, jit == no jit, discount off == 1.0 == paper 000's eq 17 bitwise, a goal
switch named after it with forgetting and not without, the reach config's traced parameter."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

# the tiny problem of tests/test_goals.py and its sizes
from test_goals import HORIZON, MAXD, T_OBS, D, G, K, P, tiny_problem

from jaxtele.core.tphsmm import Frames
from jaxtele.engine import config, pipeline
from jaxtele.methods import goals


@functools.lru_cache(maxsize=1)
def _tiny():
    """``test_goals.tiny_problem`` with other random SPD covariances."""
    rng = np.random.default_rng(3)
    covs = np.zeros((K, P, D, D))
    for k in range(K):
        for p in range(P):
            m = rng.normal(size=(D, D))
            covs[k, p] = 0.2 * (m @ m.T + 0.5 * np.eye(D))
    return tiny_problem(covs, rng)


@pytest.fixture(scope="module")
def tiny():
    return _tiny()


# ----------------------------------------------------------------------------- float64 NumPy references


def _path_minimum(x, y, lam):
    """Brute force: for every j, the minimum over all warping paths from (1, 1) to (n, j) of
    sum over the path's cells (i, j') of lam^(n - i) |x_i - y_j'|^2. Returns (M,)."""
    n, m = len(x), len(y)
    c = np.sum((x[:, None] - y[None]) ** 2, axis=-1)
    best = np.full(m, np.inf)

    def walk(i, j, total):
        total = total + lam ** (n - 1 - i) * c[i, j]
        if i == n - 1:
            best[j] = min(best[j], total)
        for di, dj in ((1, 0), (0, 1), (1, 1)):
            if i + di < n and j + dj < m:
                walk(i + di, j + dj, total)

    walk(0, 0, 0.0)
    return best


def _weighted_dtw(x, y, lam):
    """Plain-loop DTW table (min-plus) of the cost matrix lam^(n - i) |x_i - y_j|^2: its last row."""
    n, m = len(x), len(y)
    r = np.full((n + 1, m + 1), np.inf)
    r[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cost = lam ** (n - i) * np.sum((x[i - 1] - y[j - 1]) ** 2)
            r[i, j] = cost + min(r[i - 1, j - 1], r[i - 1, j], r[i, j - 1])
    return r[n, 1:]


def _scaled_soft_dtw(x, y, lam, gamma):
    """Plain-loop soft-DTW with the earlier row scaled by lam at each new point (the soft form of
    the forgetting recursion): R[i, j] = c(i, j) + softmin_gamma(lam R[i-1, j-1], lam R[i-1, j],
    R[i, j-1]). Its last row."""
    n, m = len(x), len(y)
    r = np.full((n + 1, m + 1), np.inf)
    r[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            a = np.array([lam * r[i - 1, j - 1], lam * r[i - 1, j], r[i, j - 1]])
            lo = a.min()
            soft = lo - gamma * np.log(np.sum(np.exp(-(a - lo) / gamma))) if np.isfinite(lo) else lo
            r[i, j] = np.sum((x[i - 1] - y[j - 1]) ** 2) + soft
    return r[n, 1:]


def test_soft_dtw_with_discount_matches_numpy_and_tends_to_the_hard_one(tiny):
    _, _, observed, plans = tiny
    rows = np.asarray(goals.prefix_rows(observed, T_OBS, plans, gamma=0.1, discount=0.6))
    for g in range(G):
        np.testing.assert_allclose(rows[g, 1:], _scaled_soft_dtw(observed, plans[g], 0.6, 0.1), rtol=1e-10)
    hard = np.asarray(goals.prefix_rows(observed, T_OBS, plans, discount=0.6))
    near = np.asarray(goals.prefix_rows(observed, T_OBS, plans, gamma=1e-6, discount=0.6))
    np.testing.assert_allclose(near, hard, rtol=1e-4)


def _np_posterior(observed, plans, beta, lam, prior=None, normalise=False):
    """Eq 17-19 with the forgetting cost in NumPy: D = the plan point closest to C, the weighted DTW
    of the path to the prefix S..D, softmax(log prior - beta * cost)."""
    n = len(observed)
    dist = []
    for plan in plans:
        idx = int(np.argmin(np.sum((plan - observed[-1]) ** 2, axis=1)))
        cost = _weighted_dtw(observed, plan, lam)[idx]
        if normalise:
            cost /= sum(lam**i for i in range(n)) * np.sum((plan[-1] - plan[0]) ** 2)
        dist.append(cost)
    logits = -beta * np.array(dist) + (0.0 if prior is None else np.log(prior))
    e = np.exp(logits - logits.max())
    return e / e.sum()


PRIOR = np.array([0.2, 0.3, 0.5])


def _run(model, frames, beta, xs, discount, *, plans=None, streaming=True, max_steps=16, **kw):
    """Beliefs probs (T, G) of the predictor fed xs one by one; built inside jit from traced
    arguments (the discount too), as a closed-loop trial does."""

    @jax.jit
    def go(beta, xs, discount):
        pred = goals.tphsmm_predictor(
            model,
            frames,
            beta,
            MAXD,
            PRIOR,
            streaming=streaming,
            max_steps=max_steps,
            plans=plans,
            horizon=HORIZON,
            discount=discount,
            **kw,
        )
        return lax.scan(lambda s, x: (lambda s_b: (s_b[0], s_b[1].probs))(pred.update(s, x)), pred.init(), xs)[1]

    return np.asarray(go(beta, xs, discount))


# ----------------------------------------------------------------------------- tests


def test_discounted_rows_are_the_minimum_over_warping_paths():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 2))
    plans = rng.normal(size=(2, 5, 2))
    for lam in (1.0, 0.6, 0.2):
        rows = np.asarray(goals.prefix_rows(x, 4, plans, discount=lam))
        for g in range(2):
            np.testing.assert_allclose(rows[g, 1:], _path_minimum(x, plans[g], lam), rtol=1e-12)
        # rows past n_valid are ignored: the first 3 points alone
        rows3 = np.asarray(goals.prefix_rows(x, 3, plans, discount=lam))
        np.testing.assert_allclose(rows3[0, 1:], _path_minimum(x[:3], plans[0], lam), rtol=1e-12)
    np.testing.assert_allclose(goals.discounted_count(4, 0.6), 1 + 0.6 + 0.36 + 0.216, rtol=1e-12)
    assert float(goals.discounted_count(4, 1.0)) == 4.0 and int(goals.discounted_count(4)) == 4
    # its derivative at 1: d/dlam sum_i lam^i = sum_i i lam^(i-1) = 6 for n = 4
    np.testing.assert_allclose(jax.grad(lambda lam: goals.discounted_count(4, lam))(1.0), 6.0, rtol=1e-12)
    # near 1, for a short and a trial-long count (750 points: 15 s at 50 Hz, where a first-order
    # expansion is 9 % off at 0.9991), value and derivative against the sums, in float64 and float32
    for n in (4, 750):
        for lam in (0.9995, 0.9991, 0.99, 0.5):
            want = sum(lam**i for i in range(n))
            want_grad = sum(i * lam ** (i - 1) for i in range(1, n))
            for dtype, rtol in ((jnp.float64, 1e-11), (jnp.float32, 5e-5)):
                lam_d = jnp.asarray(lam, dtype)
                np.testing.assert_allclose(goals.discounted_count(n, lam_d), want, rtol=rtol, err_msg=(n, lam))
                np.testing.assert_allclose(
                    jax.grad(lambda x: goals.discounted_count(n, x))(lam_d), want_grad, rtol=rtol, err_msg=(n, lam)
                )


@pytest.mark.parametrize("lam,normalise", [(0.5, False), (0.8, True)])
def test_posterior_with_discount_matches_numpy(tiny, lam, normalise):
    model, frames, observed, plans = tiny
    got = goals.tphsmm_dtw_posterior(
        model, observed, frames, 0.7, MAXD, PRIOR, horizon=HORIZON, discount=lam, normalise=normalise
    )
    want = _np_posterior(observed, plans, 0.7, lam, PRIOR, normalise)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # the forgetting changes the answer (the test would not see a discount that is ignored)
    plain = _np_posterior(observed, plans, 0.7, 1.0, PRIOR, normalise)
    assert np.max(np.abs(want - plain)) > 1e-3


def test_streaming_equals_recompute_equals_batch_with_discount(tiny):
    model, frames, observed, plans = tiny
    stream = _run(model, frames, 0.7, observed, 0.6, plans=plans)
    recomp = _run(model, frames, 0.7, observed, 0.6, plans=plans, streaming=False)
    np.testing.assert_allclose(stream, recomp, rtol=1e-12, atol=1e-15)
    for t in (2, 5, T_OBS):
        batch = goals.tphsmm_dtw_posterior(model, observed[:t], frames, 0.7, MAXD, PRIOR, horizon=HORIZON, discount=0.6)
        np.testing.assert_allclose(stream[t - 1], batch, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(stream[t - 1], _np_posterior(observed[:t], plans, 0.7, 0.6, PRIOR), rtol=1e-9)


def test_discount_off_is_bitwise_the_paper_cost(tiny):
    model, frames, observed, plans = tiny
    off = _run(model, frames, 0.7, observed, None, plans=plans)
    one = _run(model, frames, 0.7, observed, 1.0, plans=plans)
    assert np.array_equal(off, one)
    before = goals.prefix_rows(observed, T_OBS, plans)
    assert np.array_equal(np.asarray(goals.prefix_rows(observed, T_OBS, plans, discount=1.0)), np.asarray(before))
    assert np.array_equal(
        np.asarray(goals.tphsmm_dtw_posterior(model, observed, frames, 0.7, MAXD, horizon=HORIZON)),
        np.asarray(goals.tphsmm_dtw_posterior(model, observed, frames, 0.7, MAXD, horizon=HORIZON, discount=1.0)),
    )


class TestJit(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_jit_equals_no_jit_in_the_discount(self):
        _, _, observed, plans = _tiny()
        log_p = np.log(PRIOR)

        @self.variant
        def posterior(observed, plans, discount):
            n = jnp.asarray(observed.shape[0])
            rows = goals.prefix_rows(observed, n, plans, discount=discount)
            return goals.posterior_from_rows(rows, plans, observed[-1], 0.7, log_p, n, True, "closest", discount)

        got = posterior(observed, plans, 0.4)
        chex.assert_shape(got, (G,))
        np.testing.assert_allclose(got, _np_posterior(observed, plans, 0.7, 0.4, PRIOR, normalise=True), rtol=1e-9)


def _switch_case(rng):
    """Two straight plans S -> G1, S -> G2 (G2 50-80 deg from G1) and a path that runs along plan 1 to
    70 % of it, crosses to plan 2's 87 % point in 4 steps and goes on along plan 2; returns (plans,
    path, t_on) with t_on the index of the first point on plan 2."""
    m = 31
    th = np.deg2rad(rng.uniform(50, 80))
    s = np.linspace(0.0, 1.0, m)[:, None]
    g1, g2 = np.array([1.0, 0.0]), np.array([np.cos(th), np.sin(th)])
    plans = np.stack([s * g1, s * g2])
    first = plans[0, :22]
    cross = first[-1] + (plans[1, 26] - first[-1]) * np.linspace(0.25, 1.0, 4)[:, None]
    path = np.concatenate([first, cross[:-1], plans[1, 26:]])
    path = path + rng.normal(size=path.shape) * 0.002
    path[0] = 0.0
    return plans, path, 22 + 3


def test_a_goal_switch_is_named_after_it_with_forgetting_and_not_without(tiny):
    model, frames, _, _ = tiny
    rng = np.random.default_rng(7)
    n_after = 2  # measured: without forgetting the belief turns 3 samples later
    for _ in range(6):
        plans, path, t_on = _switch_case(rng)
        two = Frames(np.asarray(frames.A)[:2], np.asarray(frames.b)[:2])
        forget = _run_plans(model, two, plans, path, 0.5)
        plain = _run_plans(model, two, plans, path, 1.0)
        k = t_on + n_after
        assert np.argmax(forget[k]) == 1, forget[k]
        assert np.argmax(plain[k]) == 0, plain[k]
        assert np.argmax(forget[t_on - 5]) == 0 and np.argmax(plain[t_on - 5]) == 0  # before the switch: goal 1


@jax.jit
def _run_plans(model, frames, plans, xs, discount):
    """Beliefs (T, G) of the streaming predictor on hand-made plans (G, M, d) (horizon M - 1)."""
    pred = goals.tphsmm_predictor(model, frames, 50.0, MAXD, horizon=plans.shape[1] - 1, plans=plans, discount=discount)
    return lax.scan(lambda s, x: (lambda s_b: (s_b[0], s_b[1].probs))(pred.update(s, x)), pred.init(), xs)[1]


def test_bad_discount_raises_naming_it(tiny):
    model, frames, observed, _ = tiny
    for bad in (0.0, 1.5, -0.2, np.array([0.5, 0.5])):
        with pytest.raises(ValueError, match="discount"):
            goals.tphsmm_dtw_posterior(model, observed, frames, 0.7, MAXD, horizon=HORIZON, discount=bad)
        with pytest.raises(ValueError, match="discount"):
            goals.tphsmm_predictor(model, frames, 0.7, MAXD, horizon=HORIZON, discount=bad)


def test_reach_config_has_a_traced_checked_discount():
    cfg = config.load("reach")
    assert 0.0 < cfg.predictor.discount <= 1.0
    assert pipeline.parameters(cfg)["predictor.discount"] == cfg.predictor.discount
    assert config.apply_sets(cfg, ["predictor.discount=0.3"]).predictor.discount == 0.3
    for bad in ("0.0", "1.5"):
        with pytest.raises(ValueError, match="discount"):
            config.apply_sets(cfg, [f"predictor.discount={bad}"])
