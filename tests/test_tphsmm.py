"""TP-HSMM (paper 000 eq 6-14) and the shipped datasets, against float64 NumPy references."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference

from jaxtele.core import checkpoint, hsmm, lqr, tphsmm
from jaxtele.core.tphsmm import TPHSMM, Frames
from jaxtele.engine import datasets
from jaxtele.studies.demo import DEFAULTS

K, P, D = 3, 2, 2
MAXD = 10


def _rand_spd(rng, *lead, d=D):
    m = rng.normal(size=lead + (d, d))
    return m @ np.swapaxes(m, -1, -2) + 0.5 * np.eye(d)


def _rand_frames(rng, *lead, p=P, d=D):
    A = rng.normal(size=lead + (p, d, d)) + 2.0 * np.eye(d)  # general invertible, not a rotation
    b = rng.normal(size=lead + (p, d)) * 5.0
    return Frames(A, b)


def _small_model(rng):
    trans = np.array([[0.0, 0.9, 0.1], [0.2, 0.0, 0.8], [0.5, 0.5, 0.0]])
    return TPHSMM(
        np.array([0.7, 0.2, 0.1]),
        trans,
        rng.normal(size=(K, P, D)) * 3.0,
        _rand_spd(rng, K, P),
        np.array([3.0, 5.0, 2.5]),
        np.array([1.0, 2.0, 0.7]),
    )


# Jitted once per module: eager calls would re-trace their scans on every call.
_in_frames = jax.jit(tphsmm.in_frames)
_state_probabilities = jax.jit(tphsmm.state_probabilities, static_argnums=(2, 3))
_state_sequence = jax.jit(tphsmm.state_sequence, static_argnums=(2, 3))


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="module")
def small(rng):
    return _small_model(rng)


# ----------------------------------------------------------------------------- NumPy references


def _np_observe(x, A, b):
    return np.stack([(np.linalg.inv(A[j]) @ (x - b[j]).T).T for j in range(A.shape[0])], axis=1)


def _np_in_frames(model, A, b):
    means, covs = [], []
    for i in range(model.means.shape[0]):
        lam = np.zeros((A.shape[-1],) * 2)
        eta = np.zeros(A.shape[-1])
        for j in range(A.shape[0]):
            mu = A[j] @ model.means[i, j] + b[j]
            sig = A[j] @ model.covs[i, j] @ A[j].T
            lam += np.linalg.inv(sig)
            eta += np.linalg.inv(sig) @ mu
        cov = np.linalg.inv(lam)
        means.append(cov @ eta)
        covs.append(cov)
    return np.array(means), np.array(covs)


def _np_duration_pmf(mean, std, dmax):
    d = np.arange(1, dmax + 1)
    w = np.exp(-0.5 * ((d[None] - mean[:, None]) / std[:, None]) ** 2)
    return w / w.sum(axis=1, keepdims=True)


def _np_occupancy(trans, pd, s0, horizon):
    """Expanded Markov chain over (state, remaining duration): independent of the F/survival form."""
    k, dmax = pd.shape
    prob = np.zeros((k, dmax))  # prob[i, r-1] = P(state i with r steps left, this one included)
    prob[s0] = pd[s0]
    out = [prob.sum(axis=1)]
    for _ in range(horizon - 1):
        new = np.zeros_like(prob)
        new[:, :-1] = prob[:, 1:]  # one step of the running segment passes
        ending = prob[:, 0]  # segments in their last step jump
        new += (ending @ trans)[:, None] * pd
        prob = new
        out.append(prob.sum(axis=1))
    return np.array(out)


# ----------------------------------------------------------------------------- frames


def test_observe_matches_numpy(rng):
    x = rng.normal(size=(7, D)) * 10
    fr = _rand_frames(rng)
    got = np.asarray(tphsmm.observe(jnp.asarray(x), Frames(jnp.asarray(fr.A), jnp.asarray(fr.b))))
    np.testing.assert_allclose(got, _np_observe(x, fr.A, fr.b), rtol=1e-10, atol=1e-10)


def test_emission_logpdf_matches_numpy(rng, small):
    xi = rng.normal(size=(5, P, D)) * 3
    got = np.asarray(tphsmm.emission_logpdf(small.means, small.covs, xi))
    ref = np.array(
        [
            [
                sum(reference.gauss_logpdf(xi[t, j], small.means[i, j], small.covs[i, j]) for j in range(P))
                for i in range(K)
            ]
            for t in range(5)
        ]
    )
    np.testing.assert_allclose(got, ref, rtol=1e-10)


def test_in_frames_matches_numpy(rng, small):
    fr = _rand_frames(rng)
    h = _in_frames(small, fr)
    assert isinstance(h, hsmm.GaussianHSMM)
    means, covs = _np_in_frames(small, fr.A, fr.b)
    np.testing.assert_allclose(h.means, means, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(h.covs, covs, rtol=1e-9, atol=1e-12)
    for f in ("init", "trans", "dur_mean", "dur_std"):
        np.testing.assert_array_equal(getattr(h, f), getattr(small, f))


def test_in_frames_identical_frames_and_gaussians(rng):
    # P copies of one Gaussian seen from P copies of one frame: the product keeps the moved mean
    # and divides the moved covariance by P.
    mu, sig = rng.normal(size=(K, 1, D)), _rand_spd(rng, K, 1)
    p = 3
    model = TPHSMM(
        np.ones(K) / K,
        np.ones((K, K)) - np.eye(K),
        np.repeat(mu, p, 1),
        np.repeat(sig, p, 1),
        np.full(K, 4.0),
        np.ones(K),
    )
    fr = _rand_frames(rng, p=1)
    frames = Frames(np.repeat(fr.A, p, 0), np.repeat(fr.b, p, 0))
    h = _in_frames(model, frames)
    A, b = fr.A[0], fr.b[0]
    np.testing.assert_allclose(h.means, mu[:, 0] @ A.T + b, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(h.covs, A @ sig[:, 0] @ A.T / p, rtol=1e-9, atol=1e-12)


def test_in_frames_equivariant_to_a_common_rigid_motion(rng, small):
    fr = _rand_frames(rng)
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    t = np.array([12.0, -4.0])
    moved = Frames(R @ fr.A, fr.b @ R.T + t)
    h0, h1 = _in_frames(small, fr), _in_frames(small, moved)
    np.testing.assert_allclose(h1.means, np.asarray(h0.means) @ R.T + t, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(h1.covs, R @ np.asarray(h0.covs) @ R.T, rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------- planning (eq 12-14)


def test_most_likely_state_eq12(rng, small):
    h = _in_frames(small, _rand_frames(rng))
    for _ in range(5):
        x = rng.normal(size=D) * 5
        score = [
            np.log(small.init[i]) + reference.gauss_logpdf(x, np.asarray(h.means[i]), np.asarray(h.covs[i]))
            for i in range(K)
        ]
        assert int(tphsmm.most_likely_state(h, x)) == int(np.argmax(score))


def test_state_probabilities_match_expanded_chain(rng, small):
    h = _in_frames(small, _rand_frames(rng))
    horizon = 25
    pd = _np_duration_pmf(small.dur_mean, small.dur_std, MAXD)
    for s0 in range(K):
        got = np.asarray(_state_probabilities(h, s0, horizon, MAXD))
        np.testing.assert_allclose(got, _np_occupancy(small.trans, pd, s0, horizon), atol=1e-12)


def test_state_sequence_and_reference(rng, small):
    h = _in_frames(small, _rand_frames(rng))
    x0 = np.asarray(h.means[1])  # starts in state 1
    seq = np.asarray(_state_sequence(h, x0, 20, MAXD))
    pd = _np_duration_pmf(small.dur_mean, small.dur_std, MAXD)
    np.testing.assert_array_equal(seq, np.argmax(_np_occupancy(small.trans, pd, 1, 20), axis=1))
    assert seq[0] == 1
    means, covs = tphsmm.reference(h, seq)
    np.testing.assert_array_equal(means, np.asarray(h.means)[seq])
    np.testing.assert_array_equal(covs, np.asarray(h.covs)[seq])


def test_reproduce_composes_the_steps_and_vmaps_over_goal_sets(rng, small):
    horizon, dt = 20, 0.1
    frames = _rand_frames(rng, 3)  # G = 3 candidate frame sets
    x0 = rng.normal(size=(3, D))
    batched = jax.vmap(lambda f, x: tphsmm.reproduce(small, f, x, horizon, MAXD, dt))(frames, x0)
    for g in range(3):
        fr = Frames(frames.A[g], frames.b[g])
        h = _in_frames(small, fr)
        mu, cov = tphsmm.reference(h, _state_sequence(h, x0[g], horizon, MAXD))
        tr = lqr.track_gaussian(mu, cov, np.concatenate([x0[g], np.zeros(D)]), dt)
        np.testing.assert_allclose(batched.positions[g], tr.states[1:, :D], rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(batched.means[g], mu, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(batched.covs[g], cov, rtol=1e-10, atol=1e-10)


def test_reproduce_gradient_wrt_goal_frame(rng, small):
    # The plan moves smoothly with the frames (the state sequence is locally constant).
    frames = _rand_frames(rng)
    x0 = np.zeros(D)

    def end(b1):
        fr = Frames(frames.A, jnp.asarray(frames.b).at[1].set(b1))
        return jnp.sum(tphsmm.reproduce(small, fr, x0, 15, MAXD, 0.1).positions[-1])

    b1 = jnp.asarray(frames.b[1])
    g = np.asarray(jax.grad(end)(b1))
    eps = 1e-5
    steps = eps * np.concatenate([np.eye(D), -np.eye(D)])
    vals = np.asarray(jax.vmap(end)(b1 + steps))  # one compiled call for all 2D points
    fd = (vals[:D] - vals[D:]) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


# ----------------------------------------------------------------------------- datasets


def test_load_reach():
    data = datasets.load_reach()
    n, t_max, d = data.demos.shape
    assert (n, d) == (9, 2) and data.lengths.shape == (9,) and t_max == data.lengths.max()
    chex.assert_shape([data.frames.A, data.frames.b], [(9, 2, 2, 2), (9, 2, 2)])
    for i in range(n):
        x = data.demos[i]
        np.testing.assert_array_equal(
            x[data.lengths[i] :], np.broadcast_to(x[data.lengths[i] - 1], x[data.lengths[i] :].shape)
        )
        # frame 0 at the start, frame 1 at the target; both frames are rotations
        assert np.linalg.norm(data.frames.b[i, 0] - x[0]) < 3.0
        assert np.linalg.norm(data.frames.b[i, 1] - x[data.lengths[i] - 1]) < 8.0
        for j in range(2):
            np.testing.assert_allclose(data.frames.A[i, j] @ data.frames.A[i, j].T, np.eye(2), atol=1e-9)


def test_load_letters():
    all_letters = datasets.load_letters()
    assert sorted(all_letters) == [chr(c) for c in range(ord("A"), ord("Z") + 1)]
    assert all(x.shape[1:] == (200, 2) and x.shape[0] >= 10 for x in all_letters.values())
    some = datasets.load_letters("CS", n_samples=50)
    assert sorted(some) == ["C", "S"] and some["C"].shape == all_letters["C"].shape[:1] + (50, 2)
    # linear resampling keeps the ends and the samples at matching normalised times
    np.testing.assert_allclose(some["C"][:, [0, -1]], all_letters["C"][:, [0, -1]])
    t_new = np.linspace(0, 1, 50)[7]
    ref = np.array([np.interp(t_new, np.linspace(0, 1, 200), all_letters["C"][0, :, k]) for k in range(2)])
    np.testing.assert_allclose(some["C"][0, 7], ref)
    with pytest.raises(ValueError, match="letters"):
        datasets.load_letters("a")
    with pytest.raises(ValueError, match="n_samples"):
        datasets.load_letters("A", n_samples=1)


# ----------------------------------------------------------------------------- EM on real data


@pytest.fixture(scope="module")
def reach_fit():
    data = datasets.load_reach()
    h = DEFAULTS["holdout"]
    train = [i for i in range(9) if i != h]
    model, curve = tphsmm.fit_with_history(
        jax.random.PRNGKey(DEFAULTS["seed"]),
        data.demos[train],
        Frames(data.frames.A[train], data.frames.b[train]),
        DEFAULTS["n_states"],
        DEFAULTS["max_duration"],
        DEFAULTS["n_iter"],
        data.lengths[train],
        n_restarts=DEFAULTS["n_restarts"],
    )
    return data, h, model, np.asarray(curve)


def test_fit_is_finite_valid_and_em_non_decreasing(reach_fit):
    _, _, model, curve = reach_fit
    assert model.means.dtype == jnp.float64
    checkpoint.check(model)  # finite, SPD covariances, init a distribution, dur_std > 0
    np.testing.assert_allclose(np.diagonal(model.trans), 0.0)
    assert np.all(np.isfinite(curve))
    assert np.all(np.diff(curve) >= -1e-8 * np.abs(curve[1:])), np.diff(curve)
    assert curve[-1] > curve[0]


def test_held_out_reproduction_reaches_its_end_point(reach_fit):
    # Tolerance 8 position units. Scale: the positions span about 100 x 90 units, the 9 targets
    # are 13 to 100 units apart, and each demonstration ends 1-5 units from its target frame's
    # origin. Leave-one-out over all 9 demonstrations (float32, the demo's settings) gave end-point
    # errors of 0.9-7.0 (4.6 for this held-out demonstration): the reference's last state is the
    # mean of the final segment, which the hand still traverses, so errors of a few units remain.
    data, h, model, _ = reach_fit
    held = data.demos[h, : data.lengths[h]]
    horizon = int(round(float(np.mean(np.delete(data.lengths, h)))))
    rep = tphsmm.reproduce(
        model,
        Frames(data.frames.A[h], data.frames.b[h]),
        held[0],
        horizon,
        DEFAULTS["max_duration"],
        DEFAULTS["dt"],
        control_cost=DEFAULTS["control_cost"],
    )
    end = np.asarray(rep.positions[-1])
    assert np.linalg.norm(end - held[-1]) < 8.0
    # and it ends nearer to this demonstration's end than to any other demonstration's
    ends = np.array([data.demos[i, data.lengths[i] - 1] for i in range(9)])
    assert int(np.argmin(np.linalg.norm(ends - end, axis=1))) == h
    # the plan starts in the first state and moves through the learned states in order
    product = np.asarray(_in_frames(model, Frames(data.frames.A[h], data.frames.b[h])).means)
    states = np.argmin(np.linalg.norm(np.asarray(rep.means)[:, None] - product[None], axis=-1), axis=1)
    assert states[0] == 0 and np.all(np.diff(states) >= 0) and states[-1] == len(product) - 1


def test_degenerate_single_constant_demonstration_gives_a_finite_model():
    # One demonstration that never moves (every point repeated): the regularisation floor keeps
    # every covariance positive-definite and nothing turns NaN.
    demos = np.full((1, 12, D), 3.0)
    frames = Frames(np.eye(D)[None, None].repeat(2, axis=1), np.array([[[0.0, 0.0], [5.0, -1.0]]]))
    model, curve = tphsmm.fit_with_history(jax.random.PRNGKey(0), demos, frames, 2, 5, 3, n_restarts=1)
    checkpoint.check(model)
    assert np.all(np.isfinite(np.asarray(curve)))


# ----------------------------------------------------------------------------- bad input


def _good_args():
    rng = np.random.default_rng(1)
    demos = rng.normal(size=(3, 12, D))
    return demos, _rand_frames(rng, 3)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d, f: (d[0], f, {}), "demos"),
        (lambda d, f: (np.where(d > 1.5, np.nan, d), f, {}), "demos"),
        (lambda d, f: (d, Frames(f.A[:2], f.b[:2]), {}), "frames.A"),
        (lambda d, f: (d, Frames(f.A, f.b[:, :1]), {}), "frames.b"),
        (lambda d, f: (d, Frames(f.A[..., :1, :1], f.b[..., :1]), {}), "frames.A"),
        (lambda d, f: (d, Frames(np.zeros_like(f.A), f.b), {}), "frames.A"),
        (lambda d, f: (d, Frames(f.A * np.inf, f.b), {}), "frames.A"),
        (lambda d, f: (d, "frames", {}), "frames"),
        (lambda d, f: (d, f, {"n_states": 0}), "n_states"),
        (lambda d, f: (d, f, {"max_duration": 0}), "max_duration"),
        (lambda d, f: (d, f, {"n_iter": 0}), "n_iter"),
        (lambda d, f: (d, f, {"lengths": np.array([12, 13, 5])}), "lengths"),
        (lambda d, f: (d, f, {"lengths": np.array([12, 5])}), "lengths"),
        (lambda d, f: (d, f, {"reg": -1.0}), "reg"),
        (lambda d, f: (d, f, {"n_restarts": 0}), "n_restarts"),
    ],
)
def test_fit_rejects_bad_input(mutate, match):
    demos, frames = _good_args()
    d, f, kw = mutate(demos, frames)
    args = dict(n_states=2, max_duration=5, n_iter=2)
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        tphsmm.fit(jax.random.PRNGKey(0), d, f, **args)


class TestJitAndEager(chex.TestCase):
    """observe, emission_logpdf and in_frames, traced under jit and run eagerly, against float64
    NumPy (the shapes of the docstrings)."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_observe_emissions_and_the_product_of_frames(self):
        rng = np.random.default_rng(17)
        model, fr = _small_model(rng), _rand_frames(rng)
        x = rng.normal(size=(6, D)) * 4
        xi = self.variant(tphsmm.observe)(x, fr)
        chex.assert_shape(xi, (6, P, D))
        np.testing.assert_allclose(xi, _np_observe(x, fr.A, fr.b), rtol=1e-10, atol=1e-10)
        ll = self.variant(tphsmm.emission_logpdf)(model.means, model.covs, xi)
        chex.assert_shape(ll, (6, K))
        ref = [
            [
                sum(reference.gauss_logpdf(xi[t, j], model.means[i, j], model.covs[i, j]) for j in range(P))
                for i in range(K)
            ]
            for t in range(6)
        ]
        np.testing.assert_allclose(ll, ref, rtol=1e-10)
        h = self.variant(tphsmm.in_frames)(model, fr)
        chex.assert_shape([h.means, h.covs], [(K, D), (K, D, D)])
        means, covs = _np_in_frames(model, fr.A, fr.b)
        np.testing.assert_allclose(h.means, means, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(h.covs, covs, rtol=1e-9, atol=1e-12)
