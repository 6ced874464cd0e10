"""Gaussian algebra: log-density, product, affine transform, conditioning and GMR.

Paper 000 uses these throughout: the affine move of a state to a new task frame (eq 8), the
product of frames in precision form (eq 10-11, 27-28), and Gaussian mixture regression with
responsibilities h_i and the law of total covariance (eq 23-26). Everything works on one
instance; batch with ``jax.vmap``. Covariances are factorised by Cholesky, never inverted with
``inv``; regularisation is an explicit argument (``reg``, added to the diagonal).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve, solve_triangular

from jaxtele.numerics import floored_log

__all__ = ["regularize", "logpdf", "product", "transform", "condition", "gmr",
           "log_responsibilities", "weighted_mean_cov", "data_scale"]


def regularize(cov, reg=0.0):
    """cov (..., D, D) + reg * I, symmetrised. reg: () non-negative."""
    cov = 0.5 * (cov + jnp.swapaxes(cov, -1, -2))
    return cov + reg * jnp.eye(cov.shape[-1], dtype=cov.dtype)


def logpdf(x, mean, cov):
    """log N(x; mean, cov).

    x: (D,), mean: (D,), cov: (D, D) symmetric positive-definite. Returns ().
    """
    d = x.shape[-1]
    chol = jnp.linalg.cholesky(cov)
    z = solve_triangular(chol, x - mean, lower=True)
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol)))
    return -0.5 * (jnp.dot(z, z) + log_det + d * math.log(2.0 * math.pi))


def _inv_spd(cov):
    chol = jnp.linalg.cholesky(cov)
    eye = jnp.eye(cov.shape[-1], dtype=cov.dtype)
    return cho_solve((chol, True), eye)


def product(means, covs):
    """Product of P Gaussians, renormalised: N(mean, cov) proportional to prod_p N(means[p], covs[p]).

    Precision form (paper 000 eq 11 and 28): cov = (sum_p covs[p]^-1)^-1,
    mean = cov sum_p covs[p]^-1 means[p].
    means: (P, D), covs: (P, D, D). Returns mean (D,), cov (D, D).
    """
    precisions = jax.vmap(_inv_spd)(covs)
    precision = jnp.sum(precisions, axis=0)
    info = jnp.einsum("pij,pj->i", precisions, means)
    cov = _inv_spd(precision)
    cov = 0.5 * (cov + cov.T)
    return cov @ info, cov


def transform(mean, cov, A, b):
    """Affine image of a Gaussian (paper 000 eq 8): N(A mean + b, A cov A^T).

    mean: (D,), cov: (D, D), A: (E, D), b: (E,). Returns mean (E,), cov (E, E).
    """
    return A @ mean + b, A @ cov @ A.T


def _split(mean, cov, in_dims, out_dims):
    # Static NumPy indices: a jnp index array is traced under jit and cannot index a NumPy mean.
    i = np.asarray(in_dims, dtype=np.int32)
    o = np.asarray(out_dims, dtype=np.int32)
    mean, cov = jnp.asarray(mean), jnp.asarray(cov)
    return mean[i], mean[o], cov[np.ix_(i, i)], cov[np.ix_(o, i)], cov[np.ix_(o, o)]


def condition(mean, cov, x_in, in_dims, out_dims):
    """The conditional N(out | in = x_in) of a joint Gaussian.

    mean: (D,), cov: (D, D), x_in: (I,); in_dims (I ints) and out_dims (O ints) are static tuples.
    Returns mean (O,), cov (O, O):
      mean_o + cov_oi cov_ii^-1 (x_in - mean_i),  cov_oo - cov_oi cov_ii^-1 cov_io.
    """
    m_i, m_o, c_ii, c_oi, c_oo = _split(mean, cov, in_dims, out_dims)
    chol = jnp.linalg.cholesky(c_ii)
    gain_t = cho_solve((chol, True), c_oi.T)  # (I, O) = cov_ii^-1 cov_io
    cond_mean = m_o + gain_t.T @ (x_in - m_i)
    cond_cov = c_oo - c_oi @ gain_t
    return cond_mean, 0.5 * (cond_cov + cond_cov.T)


def log_responsibilities(weights, means, covs, x_in, in_dims):
    """log h_i(x_in) of paper 000 eq 26: the posterior of component i given the input part.

    weights: (K,) mixture weights, means: (K, D), covs: (K, D, D), x_in: (I,). Returns (K,).
    """
    i = np.asarray(in_dims, dtype=np.int32)
    log_lik = jax.vmap(lambda m, c: logpdf(x_in, m[i], c[np.ix_(i, i)]))(means, covs)
    log_w = floored_log(jnp.asarray(weights, means.dtype))
    joint = log_w + log_lik
    return joint - jax.nn.logsumexp(joint)


def gmr(weights, means, covs, x_in, in_dims, out_dims):
    """Gaussian mixture regression (paper 000 eq 23-26).

    weights: (K,), means: (K, D), covs: (K, D, D), x_in: (I,). Returns mean (O,), cov (O, O):
    the moment-matched conditional sum_i h_i N(mu_i(x_in), Sigma_i) with the law of total
    covariance, cov = sum_i h_i (Sigma_i + mu_i mu_i^T) - mean mean^T.
    """
    h = jnp.exp(log_responsibilities(weights, means, covs, x_in, in_dims))
    cond_means, cond_covs = jax.vmap(lambda m, c: condition(m, c, x_in, in_dims, out_dims))(means, covs)
    mean = h @ cond_means
    centred = cond_means - mean
    cov = jnp.einsum("k,kij->ij", h, cond_covs) + jnp.einsum("k,ki,kj->ij", h, centred, centred)
    return mean, 0.5 * (cov + cov.T)


def weighted_mean_cov(x, w, reg=0.0):
    """Weighted mean and covariance, the Gaussian M-step.

    x: (N, D) points, w: (N,) non-negative weights (need not sum to one). Returns mean (D,),
    cov (D, D) + reg * I. With zero total weight the mean is 0 and the covariance reg * I, never NaN.
    """
    total = jnp.sum(w)
    safe = jnp.where(total > 0, total, 1.0)
    mean = (w @ x) / safe
    centred = x - mean
    cov = jnp.einsum("n,ni,nj->ij", w, centred, centred) / safe
    return mean, regularize(cov, reg)


def data_scale(flat, w):
    """The data scale that a relative ``reg`` multiplies (hmm, hsmm and tphsmm fits).

    flat: (N, D) points, w: (N,) weights (0 for padding). Returns (mean (D,), cov (D, D), scale ()):
    the weighted moments and the mean per-dimension variance, floored for constant data so the
    regularisation never vanishes."""
    mean, cov = weighted_mean_cov(flat, w, 0.0)
    var = jnp.trace(cov) / flat.shape[-1]
    eps = jnp.finfo(flat.dtype).eps
    floor = eps * (jnp.sum(w * jnp.sum(flat**2, axis=-1)) / jnp.maximum(jnp.sum(w), 1.0) + 1.0)
    return mean, cov, jnp.maximum(var, floor)
