"""Human-skeleton to robot-joint correspondence by linear regression (paper 001 section III-A).

Paper 001 maps the 105 OpenNI skeleton features (15 points, each x, y, z translation and x, y, z, w
rotation) to the 2 x 7 joint angles of Baxter's arms with "a simple linear regression model with
no regularization", holds out 30% of the data for validation and reports an average validation
variance of 0.04 rad^2 between predicted and recorded joints.

Here: ordinary least squares with an intercept (``jnp.linalg.lstsq`` on [features, 1]), a random
split of ``val_fraction`` of the rows for validation, and the validation variance per joint taken
as the mean squared prediction error on the validation rows (the variance of the error around
zero: the paper's "variance between a predicted joint and the actual value"). With noise of
variance s^2 on the joints and p = F + 1 fitted coefficients per joint, its expectation is about
s^2 (1 + p / (n_train - p - 1)), so it approaches s^2 as n_train grows.

Quaternions q and -q are the same rotation but opposite features for a linear map;
``skeleton_features`` can put every quaternion in the w >= 0 hemisphere before regression.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from jaxtele.core import _validate

__all__ = [
    "CorrespondenceModel",
    "CorrespondenceReport",
    "fit",
    "predict",
    "skeleton_features",
    "N_POINTS",
    "N_FEATURES",
    "N_JOINTS",
]

N_POINTS = 15
N_FEATURES = N_POINTS * 7  # 105
N_JOINTS = 2 * 7  # 14


class CorrespondenceModel(NamedTuple):
    """joints = features @ W + b. W: (F, J), b: (J,)."""

    W: jnp.ndarray
    b: jnp.ndarray


class CorrespondenceReport(NamedTuple):
    """val_variance: (J,) validation mean squared error per joint; mean_val_variance: () their
    average (paper 001: 0.04 rad^2); train_variance: (J,) the same on the training rows;
    n_train, n_val: row counts; val_index: (n_val,) the validation rows."""

    val_variance: jnp.ndarray
    mean_val_variance: jnp.ndarray
    train_variance: jnp.ndarray
    n_train: int
    n_val: int
    val_index: jnp.ndarray


def skeleton_features(positions: ArrayLike, quaternions: ArrayLike, canonical: bool = True) -> jax.Array:
    """Feature vector of one skeleton frame: positions (P, 3), quaternions (P, 4) xyzw -> (7 P,).

    Per point [x, y, z, qx, qy, qz, qw], points in order; canonical=True flips each quaternion to
    qw >= 0 so that the same rotation always gives the same features.
    """
    q = quaternions
    if canonical:
        q = jnp.where(q[..., 3:4] < 0, -q, q)
    return jnp.concatenate([positions, q], axis=-1).reshape(-1)


def _lstsq(X, Y):
    X1 = jnp.concatenate([X, jnp.ones_like(X[:, :1])], axis=1)
    coef = jnp.linalg.lstsq(X1, Y)[0]
    return CorrespondenceModel(coef[:-1], coef[-1])


def predict(model: CorrespondenceModel, features: ArrayLike) -> jax.Array:
    """Joint angles for features (..., F) -> (..., J)."""
    return features @ model.W + model.b


def fit(
    key: jax.Array, features: ArrayLike, joints: ArrayLike, val_fraction: float = 0.3
) -> tuple[CorrespondenceModel, CorrespondenceReport]:
    """Least-squares correspondence with a random validation split (paper 001 III-A).

    key: PRNG key for the split; features: (N, F) skeleton features (F = 105 in the paper);
    joints: (N, J) joint angles (J = 14); val_fraction: share of rows held out, in (0, 1).
    Returns (CorrespondenceModel fit on the training rows, CorrespondenceReport).
    """
    dims: dict[str, int] = {}
    X = _validate.array("features", features, ("N", "F"), dims=dims)
    Y = _validate.array("joints", joints, ("N", "J"), dims=dims)
    try:
        vf = float(val_fraction)
    except (TypeError, ValueError):
        raise ValueError(f"val_fraction: expected a number in (0, 1), got {val_fraction!r}") from None
    if not 0.0 < vf < 1.0:
        raise ValueError(f"val_fraction: expected a number in (0, 1), got {val_fraction!r}")
    N, F = X.shape
    n_val = int(round(vf * N))
    n_train = N - n_val
    if n_val < 1:
        raise ValueError(f"features: {N} rows leave no validation row at val_fraction={vf}")
    if n_train < F + 1:
        raise ValueError(
            f"features: {n_train} training rows cannot determine {F} weights and an "
            f"intercept without regularisation; expected N with (1 - val_fraction) N >= {F + 1}"
        )
    X = jnp.asarray(X)
    Y = jnp.asarray(Y, X.dtype)
    perm = jax.random.permutation(key, N)
    val_idx, train_idx = perm[:n_val], perm[n_val:]
    model = _lstsq(X[train_idx], Y[train_idx])
    val_var = jnp.mean((predict(model, X[val_idx]) - Y[val_idx]) ** 2, axis=0)
    train_var = jnp.mean((predict(model, X[train_idx]) - Y[train_idx]) ** 2, axis=0)
    return model, CorrespondenceReport(val_var, jnp.mean(val_var), train_var, n_train, n_val, val_idx)
