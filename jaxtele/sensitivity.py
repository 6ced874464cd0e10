"""Variance-based global sensitivity: which inputs decide an output, alone and with the others.

For an output y = f(x) of d independent inputs, each uniform over its range, the first-order Sobol
index of input i is S_i = Var(E[y | x_i]) / Var(y) (the share of the variance that x_i explains
alone) and the total index is S_Ti = E[Var(y | x_~i)] / Var(y) (its share with every interaction
it takes part in). An input whose total index is near 0 does not matter over its range, whatever
the others do; S_Ti - S_i is what it does only through interactions.

The estimators are scipy's (``scipy.stats.sobol_indices``: Saltelli 2010 for the first-order and
Jansen 1999 for the total indices) on a Saltelli design: two independent matrices A and B of n
points of a scrambled Sobol sequence (``scipy.stats.qmc.Sobol`` over 2d dimensions, split in two)
and, for every input i, the matrix AB_i (A with its column i from B): n (d + 2) evaluations in
all. Their intervals are scipy's bootstrap (``scipy.stats.bootstrap``) over the n rows, percentile
intervals.

The design and the estimate are separate steps (``design``, ``indices``), so that the n (d + 2)
evaluations can run anywhere in between: ``sobol_indices(fn, bounds, n, key)`` calls a vectorised
function on all of them at once; the experiment-level entry runs them as the points of one sweep.
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax
import numpy as np
from scipy import stats
from scipy.stats import qmc

from jaxtele import _validate as V

__all__ = ["SobolIndices", "design", "indices", "sobol_indices", "seed_of"]


class SobolIndices(NamedTuple):
    """first (d,), total (d,): the first-order and total indices; first_interval (d, 2),
    total_interval (d, 2): their bootstrap intervals (low, high) at ``confidence_level``;
    n: the rows of the design (n (d + 2) evaluations)."""
    first: np.ndarray
    total: np.ndarray
    first_interval: np.ndarray
    total_interval: np.ndarray
    n: int
    confidence_level: float


def seed_of(key) -> np.random.Generator:
    """A NumPy generator seeded by a JAX PRNG key (typed or raw uint32): same key, same design."""
    if isinstance(key, (int, np.integer)):
        raise ValueError(f"key: expected a JAX PRNG key (jax.random.key or PRNGKey), got the int {key}")
    try:
        data = jax.random.key_data(key) if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) else key
        data = np.asarray(data)
    except (AttributeError, TypeError):
        raise ValueError(f"key: expected a JAX PRNG key, got {type(key).__name__}") from None
    if data.dtype != np.uint32 or data.size == 0:
        raise ValueError(f"key: expected a JAX PRNG key (uint32 data), got {data.dtype} of shape {data.shape}")
    return np.random.default_rng(data.ravel().tolist())


def _check_bounds(bounds) -> np.ndarray:
    b = V.array("bounds", np.asarray(bounds, dtype=float) if not isinstance(bounds, np.ndarray) else bounds,
                (None, 2))
    b = np.asarray(b, dtype=np.float64)
    if not np.all(b[:, 1] > b[:, 0]):
        bad = int(np.flatnonzero(~(b[:, 1] > b[:, 0]))[0])
        raise ValueError(f"bounds: expected low < high in every row, got row {bad} = {b[bad].tolist()}")
    return b


def _check_n(n) -> int:
    n = V.positive_int("n", n, minimum=2)
    if n & (n - 1):
        raise ValueError(f"n: expected a power of 2 (a balanced Sobol sequence), got {n}")
    return n


def design(bounds, n: int, key) -> np.ndarray:
    """The Saltelli design: points (n (d + 2), d) in float64, in the order A (n rows), B (n rows),
    AB_0, ..., AB_{d-1} (n rows each; AB_i is A with column i from B), each column scaled from the
    unit interval to its row of bounds (d, 2) = (low, high). n: a power of 2; key: a JAX PRNG key."""
    b = _check_bounds(bounds)
    n = _check_n(n)
    d = b.shape[0]
    unit = qmc.Sobol(d=2 * d, scramble=True, seed=seed_of(key)).random(n)
    A, B = unit[:, :d], unit[:, d:]
    AB = np.repeat(A[None], d, axis=0)
    AB[np.arange(d), :, np.arange(d)] = B.T
    unit_points = np.concatenate([A, B, AB.reshape(d * n, d)])
    return b[:, 0] + unit_points * (b[:, 1] - b[:, 0])


def indices(values, d: int, n: int, key=None, *, confidence_level: float = 0.95,
            n_resamples: int = 999) -> SobolIndices:
    """The indices of outputs values (n (d + 2),) at the points of ``design(bounds, n, key)``, in its
    order; intervals by scipy's bootstrap over the n rows (key seeds it: same key, same intervals)."""
    d = V.positive_int("d", d)
    n = _check_n(n)
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (n * (d + 2),):
        raise ValueError(f"values: expected shape ({n * (d + 2)},) = n (d + 2) for n = {n}, d = {d}, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"values: expected finite outputs, got {int(np.sum(~np.isfinite(v)))} non-finite")
    if np.var(v[:2 * n]) == 0.0:
        raise ValueError("values: the output does not vary over the design (zero variance): no index is defined")
    level = V.positive_float("confidence_level", confidence_level)
    if level >= 1.0:
        raise ValueError(f"confidence_level: expected a value in (0, 1), got {confidence_level}")
    n_resamples = V.positive_int("n_resamples", n_resamples)
    f_A, f_B, f_AB = v[:n][None], v[n:2 * n][None], v[2 * n:].reshape(d, 1, n)

    def estimate(rows):
        r = stats.sobol_indices(func={"f_A": f_A[:, rows], "f_B": f_B[:, rows], "f_AB": f_AB[..., rows]}, n=n)
        return np.concatenate([np.atleast_1d(r.first_order).ravel(), np.atleast_1d(r.total_order).ravel()])

    point = estimate(np.arange(n))
    # scipy's bootstrap over the n rows with a generator of the key, so that the intervals are a
    # pure function of it; percentile intervals (as jaxtele.results.summarize): BCa's jackknife
    # would need n - 1 rows, which the estimator refuses (a Sobol design has a power of 2)
    boot = stats.bootstrap((np.arange(n),), estimate, vectorized=False, method="percentile", n_resamples=n_resamples,
                           confidence_level=level, rng=np.random.default_rng() if key is None else seed_of(key))
    low, high = np.asarray(boot.confidence_interval.low), np.asarray(boot.confidence_interval.high)
    interval = np.stack([low, high], axis=-1)
    return SobolIndices(point[:d], point[d:], interval[:d], interval[d:], n, level)


def sobol_indices(fn: Callable, bounds, n: int, key, *, confidence_level: float = 0.95,
                  n_resamples: int = 999, names: Optional[tuple] = None) -> SobolIndices:
    """First-order and total Sobol indices of a vectorised function with their bootstrap intervals.

    fn: points (m, d) -> values (m,) (NumPy or JAX; called once, on all m = n (d + 2) points);
    bounds: (d, 2), each input uniform over (low, high); n: a power of 2, the rows of the design
    (the estimate's error falls as 1/sqrt(n)); key: a JAX PRNG key (same key, same design and
    intervals). Returns ``SobolIndices`` (first, total (d,), their intervals (d, 2)).
    """
    if not callable(fn):
        raise ValueError(f"fn: expected a function points (m, d) -> values (m,), got {type(fn).__name__}")
    b = _check_bounds(bounds)
    if names is not None and len(names) != b.shape[0]:
        raise ValueError(f"names: expected {b.shape[0]} names (one per row of bounds), got {len(names)}")
    k_design, k_boot = jax.random.split(key) if not isinstance(key, (int, np.integer)) else (key, key)
    pts = design(b, n, k_design)
    out = np.asarray(fn(pts), dtype=np.float64)
    if out.shape != (pts.shape[0],):
        raise ValueError(f"fn: expected values of shape ({pts.shape[0]},) for points {pts.shape}, got {out.shape}")
    return indices(out, b.shape[0], n, k_boot, confidence_level=confidence_level, n_resamples=n_resamples)
