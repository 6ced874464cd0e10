"""Structured action prediction (paper 004 eq 1-7): scoring, inference, loss-augmented inference,
the structured SVM loss, R+NN, context features, checkpoints and input validation."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.core import checkpoint
from jaxtele.methods import sap

D, P, NP = 10, 3, 5  # context dim, plane slots, plane feature dim


def _np_mlp(m, x):
    h = np.maximum(x @ np.asarray(m.hidden.w) + np.asarray(m.hidden.b), 0.0)
    return h @ np.asarray(m.out.w) + np.asarray(m.out.b)


def _np_scores(model, x, pf, pv):
    """Eq 1 by plain NumPy, one candidate at a time."""
    xn = (x - np.asarray(model.x_norm.mean)) / np.asarray(model.x_norm.std)
    a = xn @ np.asarray(model.action.w) + np.asarray(model.action.b)

    def g(scorer, psi):
        o = np.concatenate([_np_mlp(scorer.feature, xn), psi])
        if scorer.head.hidden.w.shape[0] != o.shape[0]:
            o = np.concatenate([o, [o[i] * o[j] for i in range(len(o)) for j in range(i, len(o))]])
        return _np_mlp(scorer.head, o)[0]

    out = []
    for s, *flags in itertools.product((0, 1), *[(0, 1)] * 6):
        out.append(a[0] + g(model.teleop, np.array([s == 0, s == 1, *flags], float)))
    pn = (pf - np.asarray(model.plane_norm.mean)) / np.asarray(model.plane_norm.std)
    for j in range(pf.shape[0]):
        out.append(a[1] + g(model.snap, pn[j]) if pv[j] else -np.inf)
    return np.array(out)


def _np_delta(cand, label):
    """Eq 5-6 from the decoded actions (Hamming over the parameter lists, Delta_max across types)."""
    (ta, pa), (tb, pb) = sap.decode(cand), sap.decode(label)
    if ta != tb:
        return 7.0
    if ta == "teleop":
        return float(sum(u != v for u, v in zip(pa, pb)))
    return float(pa != pb)


@pytest.fixture(scope="module")
def toy():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, D))
    pf = rng.normal(size=(4, P, NP))
    pv = np.array([[True, False, True]] * 4)
    model = sap.init_sap(jax.random.PRNGKey(0), D, NP, d_feature=3, hidden=6, dtype=jnp.float64)
    model = model._replace(
        x_norm=sap.Standardizer(jnp.asarray(rng.normal(size=D)), jnp.asarray(rng.uniform(0.5, 2, D)))
    )
    return model, x, pf, pv


def test_scores_match_numpy_and_vmap(toy):
    model, x, pf, pv = toy
    got = np.asarray(sap.scores(model, x[0], pf[0], pv[0]))
    np.testing.assert_allclose(got, _np_scores(model, x[0], pf[0], pv[0]), rtol=1e-10, atol=1e-12)
    batched = jax.vmap(lambda a, b, c: sap.scores(model, a, b, c))(x, pf, pv)
    for i in range(4):
        np.testing.assert_allclose(batched[i], sap.scores(model, x[i], pf[i], pv[i]), rtol=1e-12)
    no_outer = sap.init_sap(jax.random.PRNGKey(1), D, NP, d_feature=3, hidden=6, outer=False, dtype=jnp.float64)
    np.testing.assert_allclose(
        sap.scores(no_outer, x[1], pf[1], pv[1]), _np_scores(no_outer, x[1], pf[1], pv[1]), rtol=1e-10, atol=1e-12
    )


def test_loss_augmented_inference_brute_force(toy):
    model, x, pf, pv = toy
    e = _np_scores(model, x[0], pf[0], pv[0])
    for label in (0, 37, 127, 128, 130):
        aug = np.array([_np_delta(c, label) + e[c] for c in range(len(e))])
        best, value, e_y = sap.loss_augmented(model, x[0], pf[0], pv[0], label)
        assert int(best) == int(np.argmax(aug))
        np.testing.assert_allclose(value, aug.max(), rtol=1e-10)
        np.testing.assert_allclose(e_y, e[label], rtol=1e-10)
        np.testing.assert_allclose(sap.hamming(label, len(e)), [_np_delta(c, label) for c in range(len(e))])
    hinge = sap.ssvm_losses(model, x, pf, pv, np.array([0, 37, 128, 130]))
    for i, label in enumerate((0, 37, 128, 130)):
        ei = _np_scores(model, x[i], pf[i], pv[i])
        want = max(max(_np_delta(c, label) + ei[c] for c in range(len(ei))) - ei[label], 0.0)
        np.testing.assert_allclose(hinge[i], want, rtol=1e-10)


def test_top_k_sorted_distinct_and_masked(toy):
    model, x, pf, pv = toy
    n = sap.N_TELEOP + P
    for m in (model, sap.init_rnn(jax.random.PRNGKey(2), D, NP, d_feature=3, hidden=6, dtype=jnp.float64)):
        idx, val, ok = (np.asarray(a) for a in sap.top_k(m, x[0], pf[0], pv[0], n))
        assert len(set(idx.tolist())) == n
        assert np.all(np.diff(val) <= 0)
        assert ok.sum() == n - 1 and not ok[-1]
        assert idx[-1] == sap.N_TELEOP + 1  # the masked plane, last and flagged
        assert sap.N_TELEOP + 1 not in idx[ok]
    # A plane that would win is never recommended once masked.
    big = pf.copy()
    winner = int(np.argmax(_np_scores(model, x[0], pf[0], np.ones(P, bool))[sap.N_TELEOP :]))
    mask = np.ones(P, bool)
    mask[winner] = False
    idx, _, ok = sap.top_k(model, x[0], big[0], mask, 5)
    assert sap.N_TELEOP + winner not in np.asarray(idx)[np.asarray(ok)]
    # Batched top-k equals the single calls; predict is top-1.
    bi, bv, _ = sap.top_k(model, x, pf, pv, 3)
    for i in range(4):
        si, sv, _ = sap.top_k(model, x[i], pf[i], pv[i], 3)
        np.testing.assert_array_equal(bi[i], si)
    np.testing.assert_array_equal(sap.predict(model, x, pf, pv), bi[:, 0])


def test_rnn_ranking_order(toy):
    """R+NN: candidates of the likelier type first, each type by distance to its regression
    (reference: the regressions and distances in NumPy)."""
    _, x, pf, pv = toy
    m = sap.init_rnn(jax.random.PRNGKey(3), D, NP, d_feature=3, hidden=6, dtype=jnp.float64)
    s = np.asarray(sap.scores(m, x[2], pf[2], pv[2]))
    xn = (x[2] - np.asarray(m.x_norm.mean)) / np.asarray(m.x_norm.std)

    def regress(r):
        f = _np_mlp(r.feature, xn)
        return _np_mlp(r.head, np.concatenate([f, [f[i] * f[j] for i in range(len(f)) for j in range(i, len(f))]]))

    logits = xn @ np.asarray(m.action.w) + np.asarray(m.action.b)
    d_t = np.linalg.norm(sap.TELEOP_FEATURES - regress(m.teleop), axis=1)
    pn = (pf[2] - np.asarray(m.plane_norm.mean)) / np.asarray(m.plane_norm.std)
    d_s = np.linalg.norm(pn - regress(m.snap), axis=1)
    first = int(np.argmax(logits))
    order = np.argsort(-s, kind="stable")
    n_t, n_s = sap.N_TELEOP, int(pv[2].sum())
    teleop_order = np.argsort(d_t, kind="stable")
    snap_order = sap.N_TELEOP + np.nonzero(pv[2])[0][np.argsort(d_s[pv[2]], kind="stable")]
    want = np.concatenate([teleop_order, snap_order] if first == sap.TELEOP else [snap_order, teleop_order])
    np.testing.assert_array_equal(order[: n_t + n_s], want)


def test_class_weights():
    lab = np.array([0, 5, 128, 3, 129])
    np.testing.assert_allclose(sap.class_weights(lab), [5 / 3, 5 / 3, 5 / 2, 5 / 3, 5 / 2])


@pytest.fixture(scope="module")
def trained():
    """A separable toy set: 16 contexts, labels a fixed function of the context (teleop lists by
    the signs of x[:3], snap to the plane with the largest first feature when x[3] > 0)."""
    rng = np.random.default_rng(4)
    n = 16
    x = rng.normal(size=(n, D)).astype(np.float32)
    pf = rng.normal(size=(n, P, NP)).astype(np.float32)
    pv = np.ones((n, P), bool)
    pv[::3, 2] = False
    snap_choice = np.argmax(np.where(pv, pf[..., 0], -np.inf), axis=1)
    teleop = [sap.teleop_index([int(a > 0), int(b > 0), 0, 0, int(c > 0), 1, 1]) for a, b, c in x[:, :3]]
    lab = np.where(x[:, 3] > 0, sap.N_TELEOP + snap_choice, teleop).astype(np.int32)
    model, hist = sap.fit_sap(
        jax.random.PRNGKey(5), x, pf, pv, lab, d_feature=8, hidden=16, epochs=150, batch_size=4, learning_rate=1e-2
    )
    return model, hist, (x, pf, pv, lab)


def test_structured_loss_reaches_zero(trained):
    model, hist, (x, pf, pv, lab) = trained
    assert hist.dtype == jnp.float32 and hist.shape == (150,)
    assert float(hist[0]) > 1.0
    final = np.asarray(sap.ssvm_losses(model, x, pf, pv, lab))
    assert np.all(final == 0.0)
    assert sap.evaluate(model, x, pf, pv, lab)["top1"] == 1.0
    # Zero hinge means every wrong candidate is beaten by at least its Hamming distance.
    e = np.asarray(jax.vmap(lambda a, b, c: sap.scores(model, a, b, c))(x, pf, pv))
    for i in range(len(lab)):
        margin = e[i, lab[i]] - e[i]
        delta = np.array([_np_delta(c, lab[i]) for c in range(e.shape[1])])
        fin = np.isfinite(e[i])
        assert np.all(margin[fin] >= delta[fin] - 1e-4)


def test_rnn_fits_and_checkpoint_roundtrip(trained, tmp_path):
    model, _, (x, pf, pv, lab) = trained
    rnn, hist = sap.fit_rnn(
        jax.random.PRNGKey(6), x, pf, pv, lab, d_feature=8, hidden=16, epochs=60, batch_size=4, learning_rate=1e-2
    )
    assert float(hist[-1]) < 0.5 * float(hist[0])
    assert sap.evaluate(rnn, x, pf, pv, lab)["top5"] >= 0.75
    for m, kind in ((model, "SAPModel"), (rnn, "RNNModel")):
        checkpoint.save(tmp_path / kind, m, {"note": "toy"})
        back, meta = checkpoint.load(tmp_path / kind, kind=kind)
        assert meta == {"note": "toy"}
        np.testing.assert_array_equal(sap.scores(back, x[0], pf[0], pv[0]), sap.scores(m, x[0], pf[0], pv[0]))


def test_padded_fit_is_the_same_training(trained):
    """pad_to adds rows that never enter an update: the same batches, models and losses (to float32
    rounding: XLA may order a sum differently for the larger arrays)."""
    _, _, (x, pf, pv, lab) = trained
    kw = dict(d_feature=3, hidden=6, epochs=3, batch_size=4)
    a, ha = sap.fit_rnn(jax.random.PRNGKey(8), x, pf, pv, lab, **kw)
    b, hb = sap.fit_rnn(jax.random.PRNGKey(8), x, pf, pv, lab, pad_to=len(lab) + 7, **kw)
    np.testing.assert_allclose(ha, hb, rtol=1e-5)
    for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(u, v, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="pad_to"):
        sap.fit_rnn(jax.random.PRNGKey(8), x, pf, pv, lab, pad_to=len(lab) - 1, **kw)


def test_context_features_against_numpy():
    rng = np.random.default_rng(7)
    pts = rng.uniform(-0.1, 0.1, (60, 3))
    mask = rng.random(60) > 0.2
    tip, cam = np.array([0.01, -0.02, 0.0]), np.array([0.0, 0.0, 0.2])
    ht = np.array([1, 0, -1, -1])
    hd = rng.normal(size=(4, 3))
    got = np.asarray(sap.context_features(0.45, tip, cam, pts, mask, ht, hd))
    assert got.shape == (sap.context_dim(),)
    np.testing.assert_allclose(got[:4], [0.45, 1, 0, 0])
    np.testing.assert_allclose(got[4], np.min(np.linalg.norm(pts[mask] - cam, axis=1)))
    occ = np.zeros((3, 3))
    for p in pts[mask]:
        r = (p - tip) / 0.05
        i, j = int(np.floor(r[0] + 1.5)), int(np.floor(r[1] + 1.5))
        if 0 <= i <= 2 and 0 <= j <= 2 and abs(r[2]) <= 0.5:
            occ[i, j] = 1
    np.testing.assert_allclose(got[5:14], occ.reshape(-1))
    np.testing.assert_allclose(got[14:24], [0, 1, *hd[0], 1, 0, *hd[1]])
    assert np.all(got[24:] == 0)
    assert len(sap.select_columns(("history",))) == 14
    assert len(sap.select_columns(("gripper", "vision"), task_dims=4)) == 24


def test_train_settings_reach_the_networks(trained):
    """The keywords both trainers share (TrainSettings) size the networks; a misspelt one is
    refused by name."""
    _, _, (x, pf, pv, lab) = trained
    kw = dict(d_feature=3, hidden=5, epochs=1)
    rnn, _ = sap.fit_rnn(jax.random.PRNGKey(8), x, pf, pv, lab, **kw)
    want = sap.init_rnn(jax.random.PRNGKey(0), D, NP, d_feature=3, hidden=5)
    model, _ = sap.fit_sap(jax.random.PRNGKey(8), x, pf, pv, lab, outer=False, **kw)
    want_sap = sap.init_sap(jax.random.PRNGKey(0), D, NP, d_feature=3, hidden=5, outer=False)
    for got, ref in ((rnn, want), (model, want_sap)):
        assert [np.shape(a) for a in jax.tree.leaves(got)] == [np.shape(a) for a in jax.tree.leaves(ref)]
    for fit in (sap.fit_sap, sap.fit_rnn):
        with pytest.raises(ValueError, match="^hiden: expected a keyword"):
            fit(jax.random.PRNGKey(0), x, pf, pv, lab, hiden=4, epochs=1)


def test_bad_input(toy):
    model, x, pf, pv = toy
    with pytest.raises(ValueError, match="no plane slots"):
        sap.top_k(model, x[0], np.zeros((0, NP)), np.zeros((0,), bool))
    with pytest.raises(ValueError, match="plane_feats"):
        sap.scores(model, x[0], pf[0, :, :4], pv[0])
    with pytest.raises(ValueError, match="x"):
        sap.scores(model, x[0, :5], pf[0], pv[0])
    with pytest.raises(ValueError, match="non-finite"):
        sap.scores(model, np.full(D, np.nan), pf[0], pv[0])
    with pytest.raises(ValueError, match="masked"):
        sap.fit_sap(jax.random.PRNGKey(0), x, pf, pv, np.array([0, 1, 129, 2]), epochs=1)
    with pytest.raises(ValueError, match="labels"):
        sap.fit_sap(jax.random.PRNGKey(0), x, pf, pv, np.array([0, 1, 999, 2]), epochs=1)
    with pytest.raises(ValueError, match="no plane slots"):
        sap.fit_rnn(jax.random.PRNGKey(0), x, np.zeros((4, 0, NP)), np.zeros((4, 0), bool), np.zeros(4, int))
    with pytest.raises(ValueError, match="k"):
        sap.top_k(model, x[0], pf[0], pv[0], 0)
    with pytest.raises(ValueError, match="hidden"):
        sap.init_sap(jax.random.PRNGKey(0), D, NP, hidden=0)
    with pytest.raises(ValueError, match="n_plane"):
        sap.init_rnn(jax.random.PRNGKey(0), D, 0)
    with pytest.raises(ValueError, match="hist_type"):
        sap.context_features(
            0.1, np.zeros(3), np.zeros(3), np.zeros((5, 3)), np.ones(5, bool), np.array([2, 0, 0, 0]), np.zeros((4, 3))
        )
    with pytest.raises(ValueError, match="params"):
        sap.teleop_index([0, 1, 2, 0, 0, 0, 0])
    assert sap.decode(sap.teleop_index([1, 0, 0, 1, 0, 1, 1])) == ("teleop", (1, 0, 0, 1, 0, 1, 1))
    assert sap.decode(130) == ("snap", 2)


def test_action_effects():
    """teleop: Sensitive scales the controller motion by 1/4, held DOF keep their start values;
    snap: tool axis on the closer of +-normal, tip 3 cm from the plane over its projection."""
    from scipy.spatial.transform import Rotation

    from jaxtele.methods import ear_tasks

    start = np.eye(4)
    start[:3, :3] = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_matrix() @ ear_tasks.HOME_ROT
    start[:3, 3] = [0.4, 0.1, 0.3]
    dp = np.array([0.08, -0.04, 0.02])
    dR = Rotation.from_rotvec([0.0, 0.0, 0.4]).as_matrix()
    free = np.asarray(ear_tasks.teleop_target(start, dp, dR, np.array([0, 0, 0, 0, 0, 0, 0])))
    np.testing.assert_allclose(free[:3, 3], start[:3, 3] + dp, atol=1e-12)
    np.testing.assert_allclose(free[:3, :3], dR @ start[:3, :3], atol=1e-9)
    fine = np.asarray(ear_tasks.teleop_target(start, dp, dR, np.array([1, 0, 0, 0, 0, 0, 0])))
    np.testing.assert_allclose(fine[:3, 3], start[:3, 3] + dp / 4, atol=1e-12)
    np.testing.assert_allclose(fine[:3, :3], Rotation.from_rotvec([0, 0, 0.1]).as_matrix() @ start[:3, :3], atol=1e-9)
    held = np.asarray(ear_tasks.teleop_target(start, dp, dR, np.array([0, 1, 0, 1, 1, 1, 0])))
    np.testing.assert_allclose(held[:3, 3], start[:3, 3] + [0, dp[1], 0], atol=1e-12)
    rel = lambda R: Rotation.from_matrix(R @ ear_tasks.HOME_ROT.T).as_euler("xyz")
    np.testing.assert_allclose(rel(held[:3, :3])[:2], rel(start[:3, :3])[:2], atol=1e-9)
    np.testing.assert_allclose(rel(held[:3, :3])[2], rel(dR @ start[:3, :3])[2], atol=1e-9)

    n = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    c = np.array([0.5, 0.0, 0.05])
    snapped = np.asarray(ear_tasks.snap_target(start, n, c))
    axis = snapped[:3, 0]
    np.testing.assert_allclose(axis, -n, atol=1e-9)  # tool axis pointed down: -n is closer
    tip = snapped[:3, 3]
    np.testing.assert_allclose((tip - c) @ n, 0.03, atol=1e-12)
    proj = lambda p: p - ((p - c) @ n) * n
    np.testing.assert_allclose(proj(tip), proj(start[:3, 3]), atol=1e-12)
    # The smallest rotation: the component of the old orientation about the axis is kept.
    R_min = snapped[:3, :3] @ start[:3, :3].T
    w = Rotation.from_matrix(R_min).as_rotvec()
    assert abs(w @ start[:3, 0]) < 1e-9 and abs(w @ n) < 1e-9
