"""The paper-000 goal predictor (eq 15-21, Algorithm 1 lines 1-7): float64 NumPy references for the
DTW / prefix / softmax part, batch == streaming == recompute, behaviour on synthetic reaches and on
the real handwritten letters, a mind change, gradients and bad input."""

import math
from functools import partial

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference
from jax import lax

from jaxtele.core import tphsmm
from jaxtele.core.tphsmm import TPHSMM, Frames
from jaxtele.engine import datasets
from jaxtele.methods import goals, predictors

K, P, D = 3, 2, 2
MAXD = 8
HORIZON = 12
T_OBS = 8
G = 3
START = np.array([0.1, -0.2])
# each state hands over to the next, the last back to either of the first two
LEFT_RIGHT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.5, 0.0]])


def rot2d(th):
    return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])


def _spd(rng, *lead, d=D, scale=1.0):
    m = rng.normal(size=lead + (d, d))
    return scale * (m @ np.swapaxes(m, -1, -2) + 0.5 * np.eye(d))


def tiny_problem(covs, rng, angle=0.3):
    """A hand-made left-right TP-HSMM (K=3, P=2 frames, 2-D) with covariances ``covs (K, P, D, D)``, 3
    candidate goal frame sets (goal g's frame turned by ``angle * g``), their plans and a noisy observed
    path of T_OBS points that follows the plan towards goal 1 (its noise drawn from ``rng``).
    Returns (model, frames, observed (T_OBS, D), plans (G, HORIZON, D))."""
    means = np.zeros((K, P, D))
    # frame 0 (start) sees the motion leave its origin, frame 1 (goal) sees it arrive at its origin
    means[:, 0] = np.array([[0.0, 0.0], [2.0, 1.0], [4.0, 0.5]])
    means[:, 1] = np.array([[-4.0, -0.5], [-2.0, -1.0], [0.0, 0.0]])
    durations = np.array([3.0, 4.0, 3.0])
    model = TPHSMM(np.array([1.0, 0.0, 0.0]), LEFT_RIGHT, means, covs, durations, np.ones(K))
    goal_pos = np.array([[4.0, 1.0], [3.5, -2.0], [1.0, 3.5]])
    A = np.stack([np.stack([np.eye(D), rot2d(angle * g)]) for g in range(G)])
    b = np.stack([np.stack([START, goal_pos[g]]) for g in range(G)])
    frames = Frames(A, b)
    cfg = goals.make_config(model, MAXD, horizon=HORIZON)
    plans = np.asarray(_plan(model, frames, START, cfg))
    observed = plans[1, :T_OBS] + rng.normal(size=(T_OBS, D)) * 0.05
    observed[0] = START
    return model, frames, observed, plans


@pytest.fixture(scope="module")
def tiny():
    """``tiny_problem`` with random SPD covariances, two of them narrowed."""
    rng = np.random.default_rng(0)
    covs = np.stack([_spd(rng, P, scale=0.2) for _ in range(K)])
    covs[0, 0] *= 0.1
    covs[2, 1] *= 0.1
    return tiny_problem(covs, rng)


_plan = goals.plan_goals  # jitted (static config), compiled once per shape


# ----------------------------------------------------------------------------- NumPy references


def _np_posterior(observed, plans, beta, prior=None, gamma=None, band=None):
    """Eq 17-19 in NumPy from given plans (G, M, D): D = closest plan point to C, distance of the
    observed path to the plan prefix S..D, softmax of beta * C_G + log P(G)."""
    c = observed[-1]
    dist = []
    for plan in plans:
        idx = int(np.argmin(np.sum((plan - c) ** 2, axis=1)))
        prefix = plan[: idx + 1]
        keep = None if band is None else reference.band_keep(len(observed), len(prefix), band)
        dist.append(reference.dtw_table(observed, prefix, gamma, keep)[-1, -1])
    logits = -beta * np.array(dist)
    if prior is not None:
        logits = logits + np.log(prior)
    e = np.exp(logits - logits.max())
    return e / e.sum()


# ----------------------------------------------------------------------------- eq 15-19 against NumPy


def test_the_tiny_problem_is_the_one_its_docstring_gives(tiny):
    model, frames, observed, plans = tiny
    np.testing.assert_array_equal(frames.b[:, 0], np.broadcast_to(START, (G, D)))  # frame 0 at the start
    np.testing.assert_array_equal(observed[0], START)
    err = np.linalg.norm(observed[None] - plans[:, :T_OBS], axis=-1).mean(-1)  # (G,)
    assert np.argmin(err) == 1 and err[1] < 0.1, err  # the path follows goal 1's plan


def test_plans_start_at_S_and_follow_reproduce(tiny):
    model, frames, observed, plans = tiny
    chex.assert_shape(plans, (G, HORIZON + 1, D))
    np.testing.assert_array_equal(plans[:, 0], np.broadcast_to(observed[0], (G, D)))
    rep = tphsmm.reproduce(model, Frames(frames.A[2], frames.b[2]), observed[0], HORIZON, MAXD, 0.05, absorbing=True)
    np.testing.assert_allclose(plans[2, 1:], rep.positions, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("gamma, band", [(None, None), (0.5, 1)])
def test_posterior_matches_numpy(tiny, gamma, band):
    model, frames, observed, plans = tiny
    prior = np.array([0.2, 0.3, 0.5])
    beta = 0.7
    got = np.asarray(
        goals.tphsmm_dtw_posterior(model, observed, frames, beta, MAXD, prior, horizon=HORIZON, gamma=gamma, band=band)
    )
    ref = _np_posterior(observed, plans, beta, prior, gamma, band)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    assert int(np.argmax(got)) == 1


def test_posterior_sums_to_one_and_is_permutation_equivariant(tiny):
    model, frames, observed, _ = tiny
    prior = np.array([0.5, 0.2, 0.3])
    p = np.asarray(goals.tphsmm_dtw_posterior(model, observed, frames, 0.3, MAXD, prior, horizon=HORIZON))
    np.testing.assert_allclose(p.sum(), 1.0, rtol=1e-12)
    perm = np.array([2, 0, 1])
    q = np.asarray(
        goals.tphsmm_dtw_posterior(
            model, observed, Frames(frames.A[perm], frames.b[perm]), 0.3, MAXD, prior[perm], horizon=HORIZON
        )
    )
    np.testing.assert_allclose(q, p[perm], rtol=1e-10, atol=1e-14)


def test_beta_zero_gives_the_prior(tiny):
    model, frames, observed, _ = tiny
    prior = np.array([0.5, 0.2, 0.3])
    p = goals.tphsmm_dtw_posterior(model, observed, frames, 0.0, MAXD, prior, horizon=HORIZON)
    np.testing.assert_allclose(p, prior, rtol=1e-12)
    u = goals.tphsmm_dtw_posterior(model, observed, frames, 0.0, MAXD, horizon=HORIZON)
    np.testing.assert_allclose(u, np.full(G, 1 / G), rtol=1e-12)


# ----------------------------------------------------------------------------- predictor forms


def _run(model, frames, beta, prior, xs, plans=None, *, maxd=MAXD, **options):
    """Beliefs (probs (T, G), confidence (T,)) of the predictor fed xs (T, d) one by one. The
    predictor is built inside jit from traced arguments, as a closed-loop trial would. options:
    ``goals.tphsmm_predictor``'s keywords (horizon HORIZON unless given), static."""
    options = tuple(sorted({"horizon": HORIZON, **options}.items()))
    return _run_jitted(model, frames, beta, prior, xs, plans, maxd, options)


@partial(jax.jit, static_argnames=("maxd", "options"))
def _run_jitted(model, frames, beta, prior, xs, plans, maxd, options):
    pred = goals.tphsmm_predictor(model, frames, beta, maxd, prior, plans=plans, **dict(options))

    def body(s, x):
        s, b = pred.update(s, x)
        return s, (b.probs, b.confidence)

    return lax.scan(body, pred.init(), xs)[1]


PRIOR = np.array([0.2, 0.3, 0.5])


def test_streaming_equals_recompute_equals_batch(tiny):
    model, frames, observed, plans = tiny
    stream = _run(model, frames, 0.7, PRIOR, observed, plans)
    recomp = _run(model, frames, 0.7, PRIOR, observed, plans, streaming=False, max_steps=10)
    np.testing.assert_allclose(stream[0], recomp[0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(stream[1], recomp[1], rtol=1e-12, atol=1e-15)
    # first update: only S seen, every goal at distance 0: the prior
    np.testing.assert_allclose(stream[0][0], PRIOR, rtol=1e-12)
    batch = goals.tphsmm_dtw_posterior(model, observed, frames, 0.7, MAXD, PRIOR, horizon=HORIZON)
    np.testing.assert_allclose(stream[0][-1], batch, rtol=1e-10, atol=1e-14)
    for t in (2, 5):
        np.testing.assert_allclose(stream[0][t - 1], _np_posterior(observed[:t], plans, 0.7, PRIOR), rtol=1e-9)
    np.testing.assert_allclose(stream[1], jax.vmap(goals.confidence)(stream[0]), rtol=1e-12)
    # planning at the first update (S = the first position) gives the same beliefs
    first = _run(model, frames, 0.7, PRIOR, observed)
    np.testing.assert_allclose(first[0], stream[0], rtol=1e-10, atol=1e-14)


def test_recompute_buffer_overflow_keeps_start_and_current(tiny):
    # max_steps = 5 < 8 observations: the buffer holds x_1..x_4 and the current position.
    model, frames, observed, plans = tiny
    probs = _run(model, frames, 0.7, PRIOR, observed, plans, streaming=False, max_steps=5)[0]
    kept = np.concatenate([observed[:4], observed[-1:]])
    np.testing.assert_allclose(probs[-1], _np_posterior(kept, plans, 0.7, PRIOR), rtol=1e-9)


def test_soft_streaming_equals_soft_recompute_and_numpy(tiny):
    model, frames, observed, plans = tiny
    s = _run(model, frames, 0.7, PRIOR, observed, plans, gamma=0.5)[0]
    r = _run(model, frames, 0.7, PRIOR, observed, plans, gamma=0.5, streaming=False, max_steps=T_OBS)[0]
    np.testing.assert_allclose(s, r, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(s[-1], _np_posterior(observed, plans, 0.7, PRIOR, gamma=0.5), rtol=1e-9)


def test_recompute_band_matches_numpy(tiny):
    model, frames, observed, plans = tiny
    r = _run(model, frames, 0.7, PRIOR, observed, plans, band=1, streaming=False, max_steps=T_OBS)[0]
    for t in (3, T_OBS):
        np.testing.assert_allclose(r[t - 1], _np_posterior(observed[:t], plans, 0.7, PRIOR, band=1), rtol=1e-9)


def test_gradient_wrt_beta_matches_finite_differences(tiny):
    model, frames, observed, plans = tiny

    def p1(beta):
        return _run(model, frames, beta, PRIOR, observed, plans, gamma=0.5)[0][-1, 1]

    g = float(jax.grad(p1)(0.4))
    eps = 1e-6
    fd = (float(p1(0.4 + eps)) - float(p1(0.4 - eps))) / (2 * eps)
    assert np.isfinite(g) and g > 0  # sharper belief on the goal the path follows
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_recompute_replans_with_moving_frames(tiny):
    # Frames passed to update (recompute form) replace the construction frames at every step.
    model, frames, observed, plans = tiny
    perm = np.array([1, 2, 0])
    moved = Frames(jnp.asarray(frames.A[perm]), jnp.asarray(frames.b[perm]))
    pred = goals.tphsmm_predictor(model, frames, 0.7, MAXD, PRIOR, streaming=False, max_steps=T_OBS, horizon=HORIZON)

    @jax.jit
    def run(xs):
        def body(s, x):
            s, b = pred.update(s, x, moved)
            return s, b.probs

        return lax.scan(body, pred.init(), xs)[1]

    probs = run(observed)
    np.testing.assert_allclose(probs[-1], _np_posterior(observed, plans[perm], 0.7, PRIOR), rtol=1e-9)


def test_float32_gives_finite_beliefs(tiny):
    model, frames, observed, plans = tiny
    f32 = lambda t: type(t)(*(np.asarray(a, np.float32) for a in t))
    probs = _run(
        f32(model),
        f32(frames),
        np.float32(0.7),
        PRIOR.astype(np.float32),
        observed.astype(np.float32),
        plans.astype(np.float32),
    )[0]
    assert probs.dtype == jnp.float32 and np.all(np.isfinite(probs))
    np.testing.assert_allclose(np.asarray(probs).sum(axis=1), 1.0, rtol=1e-5)
    assert int(np.argmax(probs[-1])) == 1


def test_mode_and_confidence_follow_eq_20_21():
    p = jnp.array([0.7, 0.2, 0.1])
    paper = float(jnp.sum(p * jnp.log(p)))  # eq 20 as printed (<= 0)
    np.testing.assert_allclose(goals.confidence(p), 1 + paper / math.log(3), rtol=1e-12)
    c = goals.confidence(p)
    assert float(goals.mode(c, c - 1e-3)) == 1.0 and float(goals.mode(c, c + 1e-3)) == 0.0
    np.testing.assert_allclose(goals.mode(c, c, smooth=True), 0.5)


# ----------------------------------------------------------------------------- synthetic reaches (paper layout)

# The same reaches and fit settings as tests/test_assistance.py: the compiled fit is shared.
T_REACH = 30
MAXD_REACH = 15
_BOX = ([0.6, -0.6], [1.2, 0.6])


def _reach(rng, goal, start=None, T=T_REACH, bend=0.3, noise=0.005):
    """A minimum-jerk reach from near the origin to goal, bowed sideways by ``bend``."""
    s = np.linspace(0, 1, T)
    prof = 10 * s**3 - 15 * s**4 + 6 * s**5
    start = rng.normal(size=2) * 0.02 if start is None else start
    d = goal - start
    perp = np.array([-d[1], d[0]])
    x = start + prof[:, None] * d + (bend * np.sin(np.pi * prof))[:, None] * perp
    return x + rng.normal(size=x.shape) * noise


def _goal_frames(goal_pos):
    g = len(goal_pos)
    return tphsmm.paper_frames(Frames(np.broadcast_to(np.eye(2), (g, 1, 2, 2)), goal_pos[:, None, :]))


@pytest.fixture(scope="module")
def reach_model():
    """TP-HSMM in the paper's layout with the reach experiment's structure (K=3, P=1 object frame
    at the goal) from 8 synthetic reaches to random goals."""
    rng = np.random.default_rng(0)
    gs = rng.uniform(*_BOX, size=(8, 2))
    demos = np.stack([_reach(rng, g) for g in gs])
    d2, f2 = tphsmm.paper_layout(demos, Frames(np.broadcast_to(np.eye(2), (8, 1, 2, 2)), gs[:, None, :]))
    return tphsmm.fit(
        jax.random.PRNGKey(0),
        np.asarray(d2),
        Frames(np.asarray(f2.A), np.asarray(f2.b)),
        3,
        MAXD_REACH,
        10,
        n_restarts=1,
    )


def _reach_plans(model, frames, start):
    cfg = goals.make_config(model, MAXD_REACH, n_in=2)
    return _plan(model, frames, start, cfg), cfg.horizon


def test_true_goal_wins_once_most_of_the_reach_is_observed(reach_model):
    rng = np.random.default_rng(1)
    n_trials, g = 8, 4
    cands = rng.uniform(*_BOX, size=(n_trials, g, 2))
    truth = rng.integers(0, g, size=n_trials)
    paths = np.stack([_reach(rng, cands[k, truth[k]]) for k in range(n_trials)])
    frames = [_goal_frames(c) for c in cands]
    made = [_reach_plans(reach_model, f, p[0]) for f, p in zip(frames, paths)]
    plans, horizon = np.stack([m[0] for m in made]), made[0][1]
    # the plans end near their goals (a tenth of the goal box; the last state's mean lies where the
    # hand still moves, so a few hundredths remain)
    assert np.max(np.linalg.norm(plans[:, :, -1] - cands, axis=-1)) < 0.1
    frames = Frames(np.stack([f.A for f in frames]), np.stack([f.b for f in frames]))
    run = jax.vmap(partial(_run, maxd=MAXD_REACH, horizon=horizon, n_in=2), in_axes=(None, 0, None, None, 0, 0))
    probs, conf = run(reach_model, frames, 50.0, None, paths, plans)
    late = np.asarray(probs[:, 23])  # 80% observed
    np.testing.assert_allclose(late.sum(axis=1), 1.0, rtol=1e-10)
    np.testing.assert_array_equal(np.argmax(late, axis=1), truth)
    assert np.mean(late[np.arange(n_trials), truth]) > 0.8
    assert np.all(conf[:, 3] < conf[:, 23])  # 13% observed: less confident


def test_mind_change_moves_the_belief_to_the_new_goal(reach_model):
    # Heads for A for 15 steps (half a reach), then turns and reaches B.
    rng = np.random.default_rng(2)
    cand = np.array([[1.0, 0.45], [1.0, -0.45], [0.7, 0.0], [1.2, 0.1]])
    a, b = 0, 1
    first = _reach(rng, cand[a])[:15]
    second = _reach(rng, cand[b], start=first[-1], T=16, bend=0.0)[1:]
    path = np.concatenate([first, second])  # 30 points, as the reaches
    frames = _goal_frames(cand)
    plans, horizon = _reach_plans(reach_model, frames, path[0])
    probs = np.asarray(_run(reach_model, frames, 50.0, None, path, plans, maxd=MAXD_REACH, horizon=horizon, n_in=2)[0])
    assert int(np.argmax(probs[14])) == a and probs[14, a] > 0.5
    assert int(np.argmax(probs[-1])) == b and probs[-1, b] > 0.9
    switch = int(np.argmax(probs[:, b] > 0.5))
    assert 15 < switch < len(path) - 1  # after the turn, before the end


# ----------------------------------------------------------------------------- real human data: letters

LETTERS = "CJSU"
T_LET, N_TRAIN, N_TEST, K_LET, MAXD_LET = 40, 7, 3, 6, 14


def _letter_frames(start, ends):
    """Frames (G, 2, 2, 2): frame 0 at the start, frame 1 at each candidate end (axis-aligned)."""
    g = len(ends)
    b = np.stack([np.broadcast_to(start, (g, 2)), ends], axis=1)
    return Frames(np.broadcast_to(np.eye(2), (g, 2, 2, 2)).copy(), b)


def test_letters_tphsmm_finds_the_true_end_among_distractors_near_the_pen():
    """Real handwriting (pbdlib's 2-D letters C, J, S, U; 7 demonstrations of each to train, the
    other 3 held out). A TP-HSMM per letter (K=6, P=2: a frame at the demonstration's start and one
    at its end point) is fitted. For each held-out demonstration, 65% of it is observed; the
    candidate goals are its true end point and 3 distractors placed on a circle around the current
    pen position C at 0.4 times the distance from C to the true end, so every distractor is nearer
    to C than the true goal: the distance prior (paper 001 eq 11, ``distance_predictor``) is
    misled by construction, and only the shape of the motion so far can tell the goals apart. The
    TP-HSMM plans the letter to each candidate end and compares by DTW (beta = 0.05 per squared
    unit; the letters span about 18 units): it must find the true end in at least 10 of the 12
    trials and beat the distance baseline."""
    data = datasets.load_letters(LETTERS, n_samples=T_LET)
    demos = np.stack([data[c][: N_TRAIN + N_TEST] for c in LETTERS])  # (4, 10, 60, 2)
    train = demos[:, :N_TRAIN]
    b = np.stack([train[..., 0, :], train[..., -1, :]], axis=-2)  # (4, 7, 2, 2)
    A = np.broadcast_to(np.eye(2), b.shape[:-1] + (2, 2))

    def fit_one(d, a, bb):
        return tphsmm.fit_core(
            jax.random.PRNGKey(0),
            d,
            Frames(a, bb),
            jnp.full((N_TRAIN,), T_LET),
            1e-6,
            1.0,
            0.8,
            n_states=K_LET,
            max_duration=MAXD_LET,
            n_iter=10,
            n_restarts=1,
        )[0]

    models = jax.jit(jax.vmap(fit_one))(jnp.asarray(train), jnp.asarray(A), jnp.asarray(b))
    horizon = int(math.ceil(1.25 * float(np.max(np.sum(np.asarray(models.dur_mean), axis=1)))))
    n_obs = int(0.65 * T_LET)
    rng = np.random.default_rng(1)
    observed, frames, cands, truth = [], [], [], []
    for li in range(len(LETTERS)):
        for k in range(N_TEST):
            x = demos[li, N_TRAIN + k]
            c, end = x[n_obs - 1], x[-1]
            ang = rng.uniform(0, 2 * np.pi, 3)
            dis = c + 0.4 * np.linalg.norm(end - c) * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
            order = rng.permutation(4)
            cand = np.concatenate([end[None], dis])[order]
            observed.append(x[:n_obs])
            frames.append(_letter_frames(x[0], cand))
            cands.append(cand)
            truth.append(int(np.argmin(order)))
    observed, cands, truth = np.stack(observed), np.stack(cands), np.array(truth)
    frames = Frames(np.stack([f.A for f in frames]), np.stack([f.b for f in frames]))
    letter = np.repeat(np.arange(len(LETTERS)), N_TEST)
    model_of = jax.tree_util.tree_map(lambda a: a[letter], models)

    post = jax.jit(jax.vmap(lambda m, o, f: goals.tphsmm_dtw_posterior(m, o, f, 0.05, MAXD_LET, horizon=horizon)))
    probs = np.asarray(post(model_of, jnp.asarray(observed), frames))
    acc_tphsmm = np.mean(np.argmax(probs, axis=1) == truth)

    def distance_belief(goal_pos, position):
        pred = predictors.distance_predictor(goal_pos, 1.0)
        return pred.update(pred.init(), position)[1].probs

    dist = jax.jit(jax.vmap(distance_belief))(jnp.asarray(cands), jnp.asarray(observed[:, -1]))
    acc_distance = np.mean(np.argmax(dist, axis=1) == truth)
    assert acc_tphsmm >= 10 / 12, (acc_tphsmm, np.round(probs, 3), truth)
    assert acc_tphsmm > acc_distance


# ----------------------------------------------------------------------------- bad input


def _bad_cases():
    return [
        (lambda m, o, f, kw: (m, o, Frames(f.A[:0], f.b[:0]), kw), "goal_frames"),
        (lambda m, o, f, kw: (m, o, Frames(np.zeros((G, P, 3, 3)), np.zeros((G, P, 3))), kw), "goal_frames.A"),
        (lambda m, o, f, kw: (m, o, Frames(f.A[:, :1], f.b[:, :1]), kw), "goal_frames.A"),
        (lambda m, o, f, kw: (m, o, Frames(f.A, f.b[..., :1]), kw), "goal_frames.b"),
        (lambda m, o, f, kw: (m, o, Frames(f.A, f.b * np.nan), kw), "goal_frames.b"),
        (lambda m, o, f, kw: (m, o, "frames", kw), "goal_frames"),
        (lambda m, o, f, kw: (m, o[:0], f, kw), "observed"),
        (lambda m, o, f, kw: (m, np.where(o > 1.0, np.inf, o), f, kw), "observed"),
        (lambda m, o, f, kw: (m, o[:, :1], f, kw), "observed"),
        (lambda m, o, f, kw: (m, o[0], f, kw), "observed"),
        (lambda m, o, f, kw: (m, o, f, dict(kw, beta=-1.0)), "beta"),
        (lambda m, o, f, kw: (m, o, f, dict(kw, beta=np.nan)), "beta"),
        (lambda m, o, f, kw: (m, o, f, dict(kw, prior=np.array([0.5, 0.5]))), "prior"),
        (lambda m, o, f, kw: (m, o, f, dict(kw, prior=np.array([0.5, 0.5, 0.5]))), "prior"),
        (lambda m, o, f, kw: (m, o, f, dict(kw, max_duration=0)), "max_duration"),
        (lambda m, o, f, kw: (m, o, f, dict(kw, horizon=0)), "horizon"),
        (lambda m, o, f, kw: (m, o, f, dict(kw, gamma=0.0)), "gamma"),
        (lambda m, o, f, kw: (m, o, f, dict(kw, n_in=2)), "n_in"),
        (lambda m, o, f, kw: (tuple(m), o, f, kw), "model"),
        (
            lambda m, o, f, kw: (
                m,
                o,
                Frames(np.asarray(f.A).copy() * np.array([1.0, 0.0])[None, None, None], f.b),
                kw,
            ),
            "goal_frames.A: expected invertible matrices",
        ),
        (
            lambda m, o, f, kw: (m._replace(covs=-np.asarray(m.covs)), o, f, kw),
            "model.covs: expected positive-definite",
        ),
        (
            lambda m, o, f, kw: (m._replace(trans=np.asarray(m.trans) * 0.5), o, f, kw),
            "model.trans: expected probabilities",
        ),
    ]


@pytest.mark.parametrize("case", range(len(_bad_cases())))
def test_bad_input_raises_value_error_naming_the_argument(tiny, case):
    model, frames, observed, _ = tiny
    mutate, match = _bad_cases()[case]
    base = dict(beta=0.5, max_duration=MAXD, horizon=HORIZON)
    m, o, f, kw = mutate(model, observed, frames, base)
    with pytest.raises(ValueError, match=match):
        goals.tphsmm_dtw_posterior(m, o, f, **kw)


def test_predictor_rejects_bad_construction(tiny):
    model, frames, observed, _ = tiny
    with pytest.raises(ValueError, match="goal_frames"):
        goals.tphsmm_predictor(model, Frames(frames.A[:0], frames.b[:0]), 0.5, MAXD, horizon=HORIZON)
    with pytest.raises(ValueError, match="band"):
        goals.tphsmm_predictor(model, frames, 0.5, MAXD, horizon=HORIZON, band=2)
    with pytest.raises(ValueError, match="max_steps"):
        goals.tphsmm_predictor(model, frames, 0.5, MAXD, horizon=HORIZON, streaming=False, max_steps=0)
    with pytest.raises(ValueError, match="start"):
        goals.tphsmm_predictor(model, frames, 0.5, MAXD, horizon=HORIZON, start=np.zeros(3))


def test_posterior_compiles_once_per_shape(tiny):
    from compiles import assert_compiles_once

    model, frames, observed, _ = tiny
    moved = Frames(frames.A, np.asarray(frames.b) + 0.1)
    f = lambda o, fr, beta: goals.tphsmm_dtw_posterior(model, o, fr, beta, MAXD, horizon=HORIZON)
    p = assert_compiles_once(f, (observed, frames, 0.5), (observed + 0.05, moved, 0.7))
    assert not np.allclose(p[0], p[1])


class TestJitAndEager(chex.TestCase):
    """The DTW rows, the posterior of eq 17-19, the closest plan point and the forgetting count,
    traced under jit and run eagerly, against float64 NumPy (the shapes of the docstrings)."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_rows_posterior_closest_index_and_discounted_count(self):
        rng = np.random.default_rng(23)
        plans = np.cumsum(rng.normal(size=(G, HORIZON + 1, D)) * 0.3, axis=1)
        observed = plans[1, :T_OBS] + rng.normal(size=(T_OBS, D)) * 0.05
        beta = 0.7

        def posterior(obs, p):
            rows = goals.prefix_rows(obs, T_OBS, p)
            return rows, goals.posterior_from_rows(rows, p, obs[-1], beta, jnp.zeros(G))

        rows, probs = self.variant(posterior)(observed, plans)
        chex.assert_shape([rows, probs], [(G, HORIZON + 2), (G,)])
        np.testing.assert_allclose(probs, _np_posterior(observed, plans, beta), rtol=1e-9, atol=1e-12)
        for g in range(G):
            table = reference.dtw_table(observed, plans[g], None, None)
            np.testing.assert_allclose(rows[g, 1:], table[-1, 1:], rtol=1e-12)
        idx = self.variant(goals.closest_index)(plans, observed[-1])
        chex.assert_shape(idx, (G,))
        np.testing.assert_array_equal(idx, np.argmin(np.sum((plans - observed[-1]) ** 2, axis=-1), axis=-1))
        n = self.variant(goals.discounted_count)(jnp.asarray(5), jnp.asarray(0.8))
        chex.assert_shape(n, ())
        np.testing.assert_allclose(n, sum(0.8**i for i in range(5)), rtol=1e-12)
