"""Skeleton-to-joint correspondence regression (paper 001 III-A)."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.methods import correspondence

N, F, J = 6000, correspondence.N_FEATURES, correspondence.N_JOINTS
SIGMA2 = 0.04  # the paper's reported validation variance, rad^2


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(N, F))
    W = rng.normal(size=(F, J)) * 0.1
    b = rng.normal(size=J)
    Y = X @ W + b + rng.normal(size=(N, J)) * np.sqrt(SIGMA2)
    return X, Y, W, b


@pytest.fixture(scope="module")
def fitted(data):
    X, Y, _, _ = data
    return correspondence.fit(jax.random.PRNGKey(0), X, Y, val_fraction=0.3)


def test_split(data, fitted):
    _, report = fitted
    assert report.n_val == round(0.3 * N) and report.n_train == N - report.n_val
    idx = np.asarray(report.val_index)
    assert len(np.unique(idx)) == report.n_val and idx.min() >= 0 and idx.max() < N
    _, report2 = correspondence.fit(jax.random.PRNGKey(0), *data[:2])
    np.testing.assert_array_equal(idx, np.asarray(report2.val_index))


def test_matches_numpy_lstsq(data, fitted):
    X, Y, _, _ = data
    model, report = fitted
    train = np.setdiff1d(np.arange(N), np.asarray(report.val_index))
    X1 = np.concatenate([X[train], np.ones((len(train), 1))], axis=1)
    coef = np.linalg.lstsq(X1, Y[train], rcond=None)[0]
    np.testing.assert_allclose(np.asarray(model.W), coef[:-1], atol=1e-9)
    np.testing.assert_allclose(np.asarray(model.b), coef[-1], atol=1e-9)
    np.testing.assert_allclose(
        np.asarray(correspondence.predict(model, X[:5])), X[:5] @ coef[:-1] + coef[-1], atol=1e-9
    )


def test_validation_variance_is_noise_variance(data, fitted):
    model, report = fitted
    n_tr, n_val, p = report.n_train, report.n_val, F + 1
    # Expected held-out MSE of OLS with Gaussian design: sigma^2 (1 + p / (n - p - 1)).
    expected = SIGMA2 * (1 + p / (n_tr - p - 1))
    sd_joint = expected * np.sqrt(2 / n_val)  # sampling sd of one joint's estimate
    v = np.asarray(report.val_variance)
    chex.assert_shape(v, (J,))
    assert np.all(np.abs(v - expected) < 5 * sd_joint)
    assert abs(float(report.mean_val_variance) - expected) < 4 * sd_joint / np.sqrt(J)
    # Training error is optimistic by the same factor, from below.
    assert float(jnp.mean(report.train_variance)) < float(report.mean_val_variance)
    assert float(jnp.mean(report.train_variance)) == pytest.approx(SIGMA2 * (1 - p / n_tr), rel=0.05)


def test_recovers_map(data, fitted):
    _, _, W, b = data
    model, _ = fitted
    assert np.abs(np.asarray(model.W) - W).max() < 0.03
    assert np.abs(np.asarray(model.b) - b).max() < 0.03


def test_float32(data):
    X, Y, _, _ = data
    model, report = correspondence.fit(jax.random.PRNGKey(1), X.astype(np.float32), Y.astype(np.float32))
    assert model.W.dtype == jnp.float32
    assert np.isfinite(float(report.mean_val_variance))
    assert float(report.mean_val_variance) == pytest.approx(SIGMA2, rel=0.1)


def test_skeleton_features():
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(15, 3))
    q = rng.normal(size=(15, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    f = np.asarray(correspondence.skeleton_features(pos, q))
    chex.assert_shape(f, (105,))
    np.testing.assert_allclose(f[:3], pos[0])
    np.testing.assert_allclose(f, np.asarray(correspondence.skeleton_features(pos, -q)))
    assert np.all(f.reshape(15, 7)[:, 6] >= 0)


def test_bad_input(data):
    X, Y, _, _ = data
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="joints"):
        correspondence.fit(key, X, Y[:-1])
    with pytest.raises(ValueError, match="features"):
        correspondence.fit(key, X[:100], Y[:100])  # too few rows for 106 unregularised weights
    with pytest.raises(ValueError, match="val_fraction"):
        correspondence.fit(key, X, Y, val_fraction=1.0)
    bad = X.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="features"):
        correspondence.fit(key, bad, Y)
    with pytest.raises(ValueError, match="features"):
        correspondence.fit(key, X[0], Y)
