"""Paper 003's intent classifiers: streaming = batch, NumPy references, zero false alarms, bad input."""

import inspect

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.special import logsumexp
from scipy.stats import chi2, multivariate_normal

from jaxtele.methods import intent
from jaxtele.methods.predictors import Predictor

T = 40
TARGETS = np.array([[0.5, 0.2, 0.1], [0.5, -0.2, 0.1], [0.4, 0.0, 0.35]])
# grasp orientations; target 0's yaw crosses +pi on the way (start yaw 2.9), so angles wrap
GRASP = np.array([[0.0, 0.0, 3.5], [1.2, 0.0, 2.4], [0.0, 0.8, 3.0]])
OBJECTS = np.concatenate([TARGETS, (GRASP + np.pi) % (2 * np.pi) - np.pi], 1)
KINDS = ["mean", "nn", "hmm", "amm"]


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _reaches(rng, n_per, targets=TARGETS):
    """Smooth minimum-jerk reaches from a noisy common start to each target, of random duration
    (speed), bending upwards, orientation turning to the target's grasp; padded to T."""
    G = len(targets)
    lab = np.repeat(np.arange(G), n_per)
    X, L = np.zeros((len(lab), T, 6)), np.zeros(len(lab), int)
    for n, g in enumerate(lab):
        ln = int(rng.integers(T // 2, T + 1))
        s = np.linspace(0, 1, ln)
        s = 10 * s**3 - 15 * s**4 + 6 * s**5
        p0, r0 = rng.normal(0, 0.03, 3), np.array([0.0, 0.0, 2.9]) + rng.normal(0, 0.05, 3)
        p1, r1 = targets[g] + rng.normal(0, 0.01, 3), GRASP[g] + rng.normal(0, 0.05, 3)
        pos = p0 + s[:, None] * (p1 - p0) + np.array([0, 0, 0.1]) * np.sin(np.pi * s)[:, None]
        x = np.concatenate([pos, r0 + s[:, None] * (r1 - r0)], 1) + rng.normal(0, 0.005, (ln, 6))
        x[:, 3:] = _wrap(x[:, 3:])
        X[n, :ln], X[n, ln:], L[n] = x, x[-1], ln
    return X, L, lab


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    return _reaches(rng, 5), _reaches(rng, 5)  # train, test: the same shapes share compilations


@pytest.fixture(scope="module")
def models(data):
    (X, L, lab), _ = data
    return {
        "mean": intent.fit_mean_trajectory(X, L, lab, n_points=16),
        "nn": intent.fit_nearest_neighbour(X, L, lab, n_points=16),
        "hmm": intent.fit_hmm(jax.random.PRNGKey(0), X, L, lab, n_states=3, n_iter=8, n_restarts=1)[0],
        "amm": intent.fit_amm(X, L, lab, OBJECTS, n_bins=8, n_resample=24),
    }


def _classify(kind, form, model, x, n):
    """The ``form`` ("stream" or "batch") classification by the ``kind`` classifier's model of x
    (N, T, D) with lengths n (N,): its Track (N, T, ...)."""
    family = {"hmm": "hmm", "amm": "amm"}.get(kind, "template")  # mean and nn are templates
    fn = getattr(intent, f"{family}_{form}")
    return fn(model, x, OBJECTS, length=n) if family == "amm" else fn(model, x, n)


def _rows(track):
    """A batch Track (N, T, ...) as a list of per-trajectory Tracks."""
    n = track.decision.label.shape[0]
    return [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a[i]), track) for i in range(n)]


@pytest.fixture(scope="module")
def tracks(data, models):
    """Streaming and batch tracks of every classifier on the test and training trajectories."""
    out = {}
    for split, (X, L, _) in zip(("test", "train"), data[::-1]):
        for kind in KINDS:
            for form in ("stream", "batch"):
                out[kind, split, form] = _rows(_classify(kind, form, models[kind], X, L))
    return out


# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_streaming_equals_batch(kind, data, tracks):
    _, (X, L, _) = data
    for s, b, n in zip(tracks[kind, "test", "stream"], tracks[kind, "test", "batch"], L):
        np.testing.assert_allclose(s.belief.probs, b.belief.probs, atol=1e-9)
        np.testing.assert_allclose(s.belief.confidence, b.belief.confidence, atol=1e-9)
        np.testing.assert_array_equal(s.decision.label, b.decision.label)
        np.testing.assert_array_equal(s.decision.leader, b.decision.leader)
        np.testing.assert_allclose(s.decision.evidence, b.decision.evidence, atol=1e-9)
        # padding repeats the last valid step
        np.testing.assert_array_equal(
            s.belief.probs[n:], np.broadcast_to(s.belief.probs[n - 1], s.belief.probs[n:].shape)
        )


@pytest.mark.parametrize("kind", KINDS)
def test_zero_false_alarms_on_training_data_and_thresholds_are_tight(kind, data, models, tracks):
    (X, L, lab), _ = data
    for form in ("stream", "batch"):
        labels = np.stack([t.decision.label for t in tracks[kind, "train", form]])
        assert np.all((labels == -1) | (labels == lab[:, None]))
        assert np.any(labels[:, -1] >= 0)  # it does classify some
    model = models[kind]
    if kind == "nn":  # tuned leave one out: against itself a training trajectory is never wrong
        return
    thr = np.asarray(model.thresholds)
    assert np.any(thr > 0)
    loose = model._replace(thresholds=jnp.asarray(thr * 0.5))
    labels = np.asarray(_classify(kind, "batch", loose, X, L).decision.label)
    assert np.any((labels != -1) & (labels != lab[:, None]))  # halving the thresholds lets one through


@pytest.mark.parametrize("kind", KINDS)
def test_beats_chance_on_held_out_reaches(kind, data, tracks):
    _, (X, L, lab) = data
    final = np.array([int(np.argmax(t.belief.probs[-1])) for t in tracks[kind, "test", "stream"]])
    assert np.mean(final == lab) > 0.6  # chance is 1/3


# ---------------------------------------------------------------------------------------------- references


def _np_unwrap_pose(x):
    x = np.array(x, np.float64)
    x[:, 3:] = np.unwrap(x[:, 3:], axis=0)
    return x


def _np_path(x, w):
    seg = np.sqrt(np.sum(w * np.diff(x, axis=0) ** 2, axis=1))
    return np.concatenate([[0.0], np.cumsum(seg)])


def _np_interp(x, s, q):
    keep = np.concatenate([[True], np.diff(s) > 0])
    return np.stack([np.interp(np.clip(q, 0, s[-1]), s[keep], x[keep, d]) for d in range(x.shape[1])], 1)


def _np_resampled(X, L, w, P):
    paths = [_np_unwrap_pose(x[:n]) for x, n in zip(X, L)]
    spacing = max(_np_path(p, w)[-1] for p in paths) / (P - 1)
    return np.stack([_np_interp(p, _np_path(p, w), spacing * np.arange(P)) for p in paths]), spacing


def _np_template_avg(m, x, n):
    """Average distance error (n, templates) along the path of x[:n]: trapezoid rule, the start
    weighted half a spacing, templates interpolated at equal path length, angles wrapped."""
    aw, ew, tm = np.asarray(m.arc_weights), np.asarray(m.error_weights), np.asarray(m.templates)
    P = tm.shape[1]
    p = _np_unwrap_pose(x[:n])
    s = _np_path(p, aw)
    errs = []
    for t in range(n):
        u = s[t] / float(m.spacing)
        i = min(int(np.floor(u)), P - 2)
        f = np.clip(u - i, 0, 1)
        step = tm[:, i + 1] - tm[:, i]
        step[:, 3:] = _wrap(step[:, 3:])
        d = p[t] - (tm[:, i] + f * step)
        d[:, 3:] = _wrap(d[:, 3:])
        errs.append(np.sqrt(np.sum(ew * d**2, axis=1)))
    e = np.stack(errs)
    integral = np.concatenate([np.zeros((1, e.shape[1])), np.cumsum(0.5 * np.diff(s)[:, None] * (e[1:] + e[:-1]), 0)])
    w0 = float(m.spacing) / 2
    return (w0 * e[0] + integral) / (w0 + s[:, None])


def _np_softmax(z):
    e = np.exp(z - z.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


@pytest.mark.parametrize("kind", ["mean", "nn"])
def test_templates_against_numpy(kind, data, models, tracks):
    (X, L, lab), (Xt, Lt, _) = data
    m = models[kind]
    res, spacing = _np_resampled(X, L, np.asarray(m.arc_weights), m.templates.shape[1])
    np.testing.assert_allclose(float(m.spacing), spacing, rtol=1e-12)
    if kind == "mean":  # positions averaged, angles by circular mean
        want = np.stack(
            [
                np.concatenate(
                    [
                        res[lab == g, :, :3].mean(0),
                        np.arctan2(np.sin(res[lab == g, :, 3:]).mean(0), np.cos(res[lab == g, :, 3:]).mean(0)),
                    ],
                    -1,
                )
                for g in range(3)
            ]
        )
        member = np.eye(3, dtype=bool)
    else:  # every training trajectory
        want, member = res, np.eye(3, dtype=bool)[lab]
    np.testing.assert_allclose(m.templates[..., :3], want[..., :3], atol=1e-10)
    np.testing.assert_allclose(_wrap(np.asarray(m.templates[..., 3:]) - want[..., 3:]), 0, atol=1e-10)
    np.testing.assert_array_equal(m.member, member)
    # run time: each target's error is its best template's; belief softmax(-error / temperature)
    for x, n, tr in list(zip(Xt, Lt, tracks[kind, "test", "stream"]))[:4]:
        avg = _np_template_avg(m, x, n)
        err = np.stack([avg[:, member[:, g]].min(1) for g in range(3)], 1)
        np.testing.assert_allclose(tr.belief.probs[:n], _np_softmax(-err / float(m.temperature)), atol=1e-9)
        srt = np.sort(err, 1)
        np.testing.assert_allclose(
            tr.decision.evidence[:n], srt[:, 1] - srt[:, 0] - np.asarray(m.thresholds)[err.argmin(1)], atol=1e-9
        )


def test_hmm_against_numpy_forward(data, models, tracks):
    _, (Xt, Lt, _) = data
    m = models["hmm"]
    hm = jax.tree_util.tree_map(np.asarray, m.hmms)
    for x, n, tr in list(zip(Xt, Lt, tracks["hmm", "test", "stream"]))[:3]:
        f = _np_unwrap_pose(x[:n])[:, np.asarray(m.feature_dims)]
        ll = np.zeros((n, 3))
        for g in range(3):
            log_e = np.stack([multivariate_normal(hm.means[g, k], hm.covs[g, k]).logpdf(f) for k in range(3)], 1)
            with np.errstate(divide="ignore"):
                log_a, log_trans = np.log(hm.init[g]) + log_e[0], np.log(hm.trans[g])
            ll[0, g] = logsumexp(log_a)
            for t in range(1, n):
                log_a = logsumexp(log_a[:, None] + log_trans, axis=0) + log_e[t]
                ll[t, g] = logsumexp(log_a)
        want = np.exp(ll - ll.max(1, keepdims=True))
        np.testing.assert_allclose(tr.belief.probs[:n], want / want.sum(1, keepdims=True), atol=1e-8)
        gap = np.sort(ll, 1)[:, -1] - np.sort(ll, 1)[:, -2]
        lead = np.argmax(ll, 1)
        np.testing.assert_allclose(tr.decision.evidence[:n], gap - np.asarray(m.thresholds)[lead], rtol=1e-8, atol=1e-8)


def test_amm_against_numpy(data, models, tracks):
    (X, L, lab), (Xt, Lt, _) = data
    m = models["amm"]
    B, R = m.valid.shape[1], 24
    # fit: arc-length resampled approaches, in the target's frame, binned by distance
    rel, dist, typ = [], [], []
    for x, n, g in zip(X, L, lab):
        p = _np_unwrap_pose(x[:n])
        s = _np_path(p, np.array([1, 1, 1, 0, 0, 0.0]))
        r = _np_interp(p, s, np.linspace(0, s[-1], R))
        r[0], r[-1] = p[0], p[-1]
        R_o = Rotation.from_euler("xyz", OBJECTS[g, 3:])
        pos = R_o.inv().apply(r[:, :3] - OBJECTS[g, :3])
        ang = (R_o.inv() * Rotation.from_euler("xyz", r[:, 3:])).as_euler("xyz")
        rel.append(np.concatenate([pos, ang], 1))
        dist.append(np.linalg.norm(pos, axis=1))
        typ.append(np.full(R, g))
    rel, dist, typ = np.concatenate(rel), np.concatenate(dist), np.concatenate(typ)
    np.testing.assert_allclose(float(m.max_distance), dist.max(), rtol=1e-12)
    b = np.minimum((dist / (dist.max() / B)).astype(int), B - 1)
    for c in range(3):
        for k in range(B):
            sel = (typ == c) & (b == k)
            assert bool(m.valid[c, k]) == (sel.sum() >= 2)
            if sel.sum() < 2:
                continue
            mu = np.concatenate(
                [rel[sel, :3].mean(0), np.arctan2(np.sin(rel[sel, 3:]).mean(0), np.cos(rel[sel, 3:]).mean(0))]
            )
            dev = rel[sel] - mu
            dev[:, 3:] = _wrap(dev[:, 3:])
            np.testing.assert_allclose(_wrap(np.asarray(m.mean[c, k]) - mu), 0, atol=1e-9)
            np.testing.assert_allclose(m.var[c, k], np.maximum((dev**2).mean(0), 1e-4), rtol=1e-8, atol=1e-12)
    # run time: score, candidates, moving-average stability, distance weight
    lam, st, dmax = float(m.stability_rate), float(m.score_threshold), float(m.max_distance)
    for x, n, tr in list(zip(Xt, Lt, tracks["amm", "test", "stream"]))[:2]:
        score, d = np.zeros((n, 3)), np.zeros((n, 3))
        for g in range(3):
            R_o = Rotation.from_euler("xyz", OBJECTS[g, 3:])
            pos = R_o.inv().apply(x[:n, :3] - OBJECTS[g, :3])
            ang = (R_o.inv() * Rotation.from_euler("xyz", x[:n, 3:])).as_euler("xyz")
            d[:, g] = np.linalg.norm(pos, axis=1)
            k = np.minimum((d[:, g] / (dmax / B)).astype(int), B - 1)
            dev = np.concatenate([pos, ang], 1) - np.asarray(m.mean[g, k])
            dev[:, 3:] = _wrap(dev[:, 3:])
            ok = (d[:, g] <= dmax) & np.asarray(m.valid[g, k])
            score[:, g] = np.where(ok, chi2.sf(np.sum(dev**2 / np.asarray(m.var[g, k]), 1), 6), 0.0)
        stab = np.zeros(3)
        for t in range(n):
            cand = score[t] > st
            stab = lam * stab + (1 - lam) * cand
            conf = np.where(cand, score[t] * stab * np.clip(1 - d[t] / dmax, 0, 1), 0.0)
            want = conf / conf.sum() if conf.sum() > 0 else np.full(3, 1 / 3)
            np.testing.assert_allclose(tr.belief.probs[t], want, atol=1e-9)
            np.testing.assert_allclose(tr.belief.confidence[t], conf.max(), atol=1e-9)


# ---------------------------------------------------------------------------------------------- interface


def test_predictor_in_scan_float32_and_object_centric_amm(data, models, tracks):
    _, (Xt, Lt, _) = data
    # the Predictor in a user's lax.scan, in float32 (as on a GPU), against the float64 stream
    m32 = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32) if a.dtype == jnp.float64 else a, models["mean"])
    pred = intent.template_predictor(m32)
    assert isinstance(pred, Predictor)

    @jax.jit
    def run(x):
        def step(state, pose):
            state, belief = pred.update(state, pose)
            return state, (belief.probs, intent.decision(state).label)

        return jax.lax.scan(step, pred.init(), x)[1]

    n = int(Lt[0])
    probs, labels = run(Xt[0, :n].astype(np.float32))
    assert probs.dtype == jnp.float32
    ref = tracks["mean", "test", "stream"][0]
    np.testing.assert_allclose(probs, ref.belief.probs[:n], atol=1e-4)
    np.testing.assert_array_equal(labels, ref.decision.label[:n])
    # the AMM is object-centric: reordering the scene's objects reorders its belief
    perm = np.array([2, 0, 1])
    b = intent.amm_batch(models["amm"], Xt, OBJECTS[perm], object_types=perm, length=Lt)
    for i, a in enumerate(tracks["amm", "test", "batch"]):
        np.testing.assert_allclose(b.belief.probs[i], a.belief.probs[:, perm], atol=1e-12)


def test_amm_classifies_with_the_objects_swapped(models):
    # paper 003's reversed-handrail test: objects 0 and 1 exchange positions (each keeps its own
    # orientation) after training; the object-centric AMM follows them
    swapped = TARGETS[[1, 0, 2]]
    X, L, lab = _reaches(np.random.default_rng(7), 5, swapped)
    objects = np.concatenate([swapped, OBJECTS[:, 3:]], 1)
    tr = intent.amm_stream(models["amm"], X, objects, length=L)
    final = np.argmax(np.asarray(tr.belief.probs[:, -1]), axis=-1)
    assert np.mean(final == lab) > 0.6  # chance is 1/3


def test_nearest_neighbour_thresholds_are_tuned_leave_one_out(data, models):
    """Each training trajectory run against the other trajectories' templates (its own left out,
    as in the tuning) raises no false alarm, and halving the thresholds lets one through: tuned
    with its own template in, every threshold would be near 0 (against itself a trajectory is
    never wrong)."""
    (X, L, lab), _ = data
    nn = models["nn"]

    def left_out_labels(model):
        out = []
        for i in range(len(lab)):
            keep = np.arange(len(lab)) != i
            others = model._replace(templates=model.templates[keep], member=model.member[keep])
            out.append(np.asarray(intent.template_batch(others, X[i], L[i]).decision.label))
        return np.stack(out)

    labels = left_out_labels(nn)
    assert np.all((labels == -1) | (labels == lab[:, None])) and np.any(labels[:, -1] >= 0)
    loose = left_out_labels(nn._replace(thresholds=nn.thresholds * 0.5))
    assert np.any((loose != -1) & (loose != lab[:, None]))


def test_twin_functions_keep_their_public_names_and_signatures():
    """The template fitters and the AMM tracks share one body each; each keeps its own name,
    docstring and keyword signature (what help() and a typo show)."""
    twins = {
        "fit_mean_trajectory": intent.fit_mean_trajectory,
        "fit_nearest_neighbour": intent.fit_nearest_neighbour,
        "amm_batch": intent.amm_batch,
        "amm_stream": intent.amm_stream,
    }
    for name, fn in twins.items():
        assert fn.__name__ == fn.__qualname__ == name and fn.__module__ == "jaxtele.methods.intent"
    assert len({fn.__doc__ for fn in twins.values()}) == 4
    fit = inspect.signature(intent.fit_nearest_neighbour).parameters
    assert list(fit) == ["trajectories", "lengths", "labels", "n_points", "arc_weights", "error_weights", "temperature"]
    assert fit["n_points"].default == 32 and fit["n_points"].kind is inspect.Parameter.KEYWORD_ONLY
    track = ["model", "trajectory", "objects", "object_types", "length"]
    assert list(inspect.signature(intent.amm_stream).parameters) == track


def test_bad_input_raises(data, models):
    (X, L, lab), _ = data
    with pytest.raises(ValueError, match="trajectories"):
        intent.fit_mean_trajectory(X[..., :5], L, lab)
    bad = X.copy()
    bad[0, 3, 2] = np.nan
    with pytest.raises(ValueError, match="trajectories: contains non-finite"):
        intent.fit_nearest_neighbour(bad, L, lab)
    with pytest.raises(ValueError, match="labels: expected trajectories of at least two targets"):
        intent.fit_mean_trajectory(X, L, np.zeros_like(lab))
    with pytest.raises(ValueError, match="labels"):
        intent.fit_hmm(jax.random.PRNGKey(0), X, L, lab[:-1], 2, 2)
    with pytest.raises(ValueError, match="labels"):
        intent.fit_mean_trajectory(X, L, np.where(lab == 1, 3, lab))  # target 1 missing
    with pytest.raises(ValueError, match="lengths"):
        intent.fit_mean_trajectory(X, L + T, lab)
    with pytest.raises(ValueError, match="feature_dims"):
        intent.fit_hmm(jax.random.PRNGKey(0), X, L, lab, 2, 2, feature_dims=(0, 6))
    with pytest.raises(ValueError, match="objects"):
        intent.fit_amm(X, L, lab, OBJECTS[:, :3])
    with pytest.raises(ValueError, match="objects: expected at least two"):
        intent.fit_amm(X, L, np.zeros_like(lab), OBJECTS[:1])
    with pytest.raises(ValueError, match="score_threshold"):
        intent.fit_amm(X, L, lab, OBJECTS, score_threshold=1.5)
    with pytest.raises(ValueError, match="trajectory"):
        intent.template_batch(models["mean"], X[0, :, :3])
    with pytest.raises(ValueError, match="length"):
        intent.hmm_stream(models["hmm"], X, L + T)
    with pytest.raises(ValueError, match="object_types"):
        intent.amm_predictor(models["amm"], OBJECTS, object_types=[0, 1, 7])
    with pytest.raises(ValueError, match="n_groups"):
        intent.zero_false_alarm_thresholds(np.zeros(3), np.zeros(3, int), np.zeros(3, bool), 0)


# ---------------------------------------------------------------------------------------------- paper 003's optimized HMMs


@pytest.fixture(scope="module")
def gmm_case():
    """Two targets, three reaches each; mixture-emission HMMs on Y, yaw and the two hand-object
    distances (paper 003's feature examples)."""
    X, L, lab = _reaches(np.random.default_rng(3), 3, TARGETS[:2])
    model = intent.fit_hmm(
        jax.random.PRNGKey(1), X, L, lab, 2, 6, feature_dims=(1, 5, 6, 7), n_mix=2, objects=OBJECTS[:2], n_restarts=1
    )[0]
    return X, L, lab, model


def test_mixture_hmm_classifier_against_numpy_forward(gmm_case):
    X, L, lab, m = gmm_case
    hm = jax.tree_util.tree_map(np.asarray, m.hmms)
    track = intent.hmm_stream(m, X, L)
    batch = intent.hmm_batch(m, X, L)
    for i in (0, 4):
        n = int(L[i])
        pose = _np_unwrap_pose(X[i, :n])
        dist = np.linalg.norm(pose[:, None, :3] - OBJECTS[None, :2, :3], axis=-1)
        f = np.concatenate([pose, dist], 1)[:, [1, 5, 6, 7]]
        ll = np.zeros((n, 2))
        for g in range(2):
            K, M = hm.weights[g].shape
            log_e = np.stack(
                [
                    logsumexp(
                        np.stack(
                            [
                                np.log(hm.weights[g, k, c])
                                + multivariate_normal(hm.means[g, k, c], hm.covs[g, k, c]).logpdf(f)
                                for c in range(M)
                            ],
                            1,
                        ),
                        axis=1,
                    )
                    for k in range(K)
                ],
                1,
            )
            log_a = np.log(hm.init[g]) + log_e[0]
            ll[0, g] = logsumexp(log_a)
            for t in range(1, n):
                log_a = logsumexp(log_a[:, None] + np.log(hm.trans[g]), axis=0) + log_e[t]
                ll[t, g] = logsumexp(log_a)
        want = np.exp(ll - ll.max(1, keepdims=True))
        for tr in (track, batch):
            np.testing.assert_allclose(np.asarray(tr.belief.probs[i, :n]), want / want.sum(1, keepdims=True), atol=1e-8)
        gap = np.abs(ll[:, 0] - ll[:, 1])
        np.testing.assert_allclose(
            np.asarray(track.decision.evidence[i, :n]),
            gap - np.asarray(m.thresholds)[np.argmax(ll, 1)],
            rtol=1e-8,
            atol=1e-8,
        )
    # the scene's objects move: the distance features follow them
    moved = OBJECTS[:2] + np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    a = intent.hmm_batch(m, X, L, objects=moved[:, :3])
    b = intent.hmm_batch(m._replace(objects=jnp.asarray(moved[:, :3])), X, L)
    np.testing.assert_allclose(np.asarray(a.belief.probs), np.asarray(b.belief.probs), atol=1e-12)
    assert not np.allclose(np.asarray(a.belief.probs), np.asarray(batch.belief.probs))


def test_zero_false_alarm_thresholds_against_brute_force(gmm_case):
    """The tuned thresholds are the smallest whose every increase keeps zero false alarms of the
    latched streaming classifier on the training reaches: brute force over a grid of threshold
    pairs made of every leader evidence (the only values where a decision can change)."""
    X, L, lab, m = gmm_case
    raw = intent.hmm_batch(m._replace(thresholds=jnp.zeros(2)), X, L).decision
    ev, leader = np.asarray(raw.evidence), np.asarray(raw.leader)
    valid = np.arange(ev.shape[1])[None] < L[:, None]
    grid = [np.unique(np.concatenate([[0.0], ev[valid & (leader == g)], [np.inf]])) for g in range(2)]

    def wrong_commits(thr):
        cross = valid & (ev > thr[leader])
        first = np.argmax(cross, 1)
        committed = cross.any(1)
        return int(np.sum(committed & (leader[np.arange(len(L)), first] != lab)))

    fa = np.array([[wrong_commits(np.array([a, b])) for b in grid[1]] for a in grid[0]])
    # robust[i, j]: no false alarm at (grid0[i'], grid1[j']) for all i' >= i, j' >= j
    robust = np.flip(np.maximum.accumulate(np.maximum.accumulate(np.flip(fa), 0), 1)) == 0
    i_min = np.array([np.argmax(robust.any(1)), np.argmax(robust.any(0))])
    assert robust[i_min[0], i_min[1]]  # the robust set has a least element
    assert np.array_equal(
        robust, (np.arange(len(grid[0]))[:, None] >= i_min[0]) & (np.arange(len(grid[1]))[None] >= i_min[1])
    )
    want = np.array([grid[0][i_min[0]], grid[1][i_min[1]]])
    np.testing.assert_allclose(np.asarray(m.thresholds), want, rtol=2e-5)
    assert np.any(want > 0)
    np.testing.assert_allclose(
        np.asarray(
            intent.zero_false_alarm_thresholds(
                ev[valid], leader[valid], leader[valid] != np.broadcast_to(lab[:, None], ev.shape)[valid], 2
            )
        ),
        want,
        rtol=2e-5,
    )


def _session_reaches(rng, n_per, sign):
    """Two targets; Y separates them the same way every session, X the opposite way in a session
    of sign -1 (a habit that does not carry over). (N, 20, 6), lengths, labels."""
    T_s = 20
    lab = np.repeat([0, 1], n_per)
    s = np.linspace(0.25, 1.0, T_s)  # apart from the first sample on
    side = np.where(lab == 0, 1.0, -1.0)[:, None]
    X = 0.01 * rng.normal(size=(len(lab), T_s, 6))
    X[..., 0] += sign * 0.2 * side * s
    X[..., 1] += 0.2 * side * s
    return X, np.full(len(lab), T_s), lab


def test_feature_selection_picks_the_feature_that_carries_over_sessions():
    rng = np.random.default_rng(4)
    parts = [_session_reaches(rng, 4, sign) for sign in (1.0, -1.0)]
    X = np.concatenate([p[0] for p in parts])
    L = np.concatenate([p[1] for p in parts])
    lab = np.concatenate([p[2] for p in parts])
    groups = np.repeat([0, 1], 8)
    sel = intent.select_hmm_features(jax.random.PRNGKey(2), X, L, lab, groups, [(0,), (1,)], 2, 5)
    assert sel.best == (1,)
    n = len(lab)
    assert sel.wrong[1] == 0 and sel.correct[1] >= 3 * n // 4
    assert sel.wrong[0] > n // 2  # X, trained on one session, flips in the other
    np.testing.assert_allclose(sel.scores, sel.correct - 2.0 * sel.wrong)
    with pytest.raises(ValueError, match="groups"):
        intent.select_hmm_features(jax.random.PRNGKey(2), X, L, lab, np.zeros(n, int), [(1,)], 2, 5)


class TestJitAndEager(chex.TestCase):
    """The HMMs' features and the zero-false-alarm thresholds, traced under jit and run eagerly,
    against float64 NumPy (the shapes of the docstrings)."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_hmm_features_and_zero_false_alarm_thresholds(self):
        rng = np.random.default_rng(41)
        pose = rng.normal(size=(7, 6))
        f = self.variant(intent.hmm_features)(pose, OBJECTS)
        chex.assert_shape(f, (7, 6 + len(OBJECTS)))
        np.testing.assert_allclose(f[:, :6], pose, rtol=0, atol=0)
        dist = np.linalg.norm(pose[:, None, :3] - OBJECTS[None, :, :3], axis=-1)
        np.testing.assert_allclose(f[:, 6:], dist, rtol=1e-12)
        evidence, group = rng.uniform(size=40), rng.integers(0, 3, size=40)
        wrong = rng.uniform(size=40) < 0.3
        wrong[group == 2] = False  # a group with no wrong leader keeps threshold 0
        thr = self.variant(intent.zero_false_alarm_thresholds, static_argnums=(3,))(evidence, group, wrong, 3)
        chex.assert_shape(thr, (3,))
        want = [evidence[(group == g) & wrong].max(initial=0.0) for g in range(3)]
        np.testing.assert_allclose(thr, want, rtol=2e-5)
        assert thr[2] == 0.0 and np.all(thr[:2] > 0)
