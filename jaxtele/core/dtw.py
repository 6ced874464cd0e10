"""Soft-DTW and DTW between trajectories (Cuturi and Blondel 2017), batch and streaming.

    soft_dtw(x (N,D), y (M,D), gamma, band=None) -> ()   R[N, M] of
        R[i, j] = |x_i - y_j|^2 + softmin_gamma(R[i-1, j-1], R[i-1, j], R[i, j-1]),
        softmin_gamma(a) = -gamma log sum exp(-a / gamma), R[0, 0] = 0, borders +inf
    dtw(x (N,D), y (M,D), band=None) -> ()              the same with min: the minimal accumulated
                                                        squared Euclidean cost over warping paths

Both run as an anti-diagonal wavefront (one ``lax.scan`` step per diagonal, the diagonal
vectorised) and differentiate by a custom VJP that runs Cuturi and Blondel's backward recursion as
a second wavefront; the forward pass keeps R and the log softmin normaliser of every cell (two
numbers per cell, about 2.3 N M per pair with the diagonal layout), DTW keeps R only (details in
``jaxtele.kernels.soft_dtw``). ``soft_dtw`` is differentiable in x, y and gamma (the gamma
gradient is exact: minus the alignment-weighted entropy of the local softmin weights, computed
only when gamma is differentiated); ``dtw``'s gradient is the one along the optimal path (a
subgradient). Reverse mode only (``jax.grad``, ``jax.vjp``): no ``jax.jvp`` and no second
derivatives through ``soft_dtw`` / ``dtw`` (the streaming step supports every mode). The
functions take one pair; batch with ``jax.vmap`` (also nested), which runs the batched kernel.
Each public function validates its arguments in Python and then calls a cached jitted core: a
first call compiles for a while (about 20 s for value and gradient at 128 x 128 on a 2-core CPU);
later calls of the same shapes reuse it.

Note that soft-DTW is not a distance: it can be negative (softmin(a, a, a) = a - gamma log 3)
and soft_dtw(x, x) != 0. As gamma -> 0 it tends to ``dtw``.

Sakoe-Chiba band: ``band=None`` (all cells) or a non-negative int b. Cell (i, j) (1-based) is
kept when |(i-1)(M-1) - (j-1)(N-1)| <= b (min(N, M) - 1): its distance to the straight line from
(1, 1) to (N, M), counted in steps of the longer sequence, is at most b. For N == M this is
|i - j| <= b; b >= max(N, M) keeps every cell. A band so narrow that no warping path fits raises
ValueError (the message gives the smallest b that works).

Streaming (online prediction). For observed x_1..x_t against a planned y_1..y_M,

    row = soft_dtw_init_row(y)                      # (M+1,), row t = 0
    row = soft_dtw_step(row, x_new, y, gamma)       # row t -> t+1 in O(M)

keeps row[j] = R[t, j] = soft-DTW(x_1..x_t, y_1..y_j): row[M] is the distance of the observed
path to the full plan and row[j] the distance to the plan's prefix y_1..y_j. Paper 000's
predictor (Algorithm 1) compares the observed S -> C with the planned S -> D, D being the plan
point closest to the current C: that is row[d] with d the (1-based) index of D, available from
the same row for every d. ``dtw_init_row`` / ``dtw_step`` are the hard-DTW versions. Entries not
yet reachable (row[0] after the first step, everything but row[0] before it) hold ``BIG``, a large
finite stand-in for +inf. Streaming has no band (the final length N is not known online).
Streaming and batch agree to rounding: after N steps, row[M] == soft_dtw(x, y, gamma).

Validation: shapes are checked always (they are static); values (finite inputs, gamma > 0) when
the inputs are concrete, i.e. not while being traced by jit/vmap/grad. Errors are ValueError
naming the argument.
"""

from __future__ import annotations

from functools import cache, lru_cache

import jax
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate
from jaxtele.core._validate import boundary_jit
from jaxtele.kernels import soft_dtw as _k

__all__ = [
    "BIG",
    "dtw_path",
    "soft_dtw",
    "soft_dtw_path",
    "dtw",
    "soft_dtw_init_row",
    "soft_dtw_step",
    "dtw_init_row",
    "dtw_step",
    "band_mask",
]

BIG = _k.BIG
band_mask = _k.band_mask

# The cached jitted cores behind the public functions: a call from a Python loop compiles once per
# shape (and band / method), then runs at the speed of the work.
_soft_dtw = boundary_jit(_k.soft_dtw, static_argnames=("band",))
_dtw = boundary_jit(_k.dtw, static_argnames=("band",))
_init_row = boundary_jit(_k.init_row)
_soft_dtw_step = boundary_jit(_k.soft_dtw_step, static_argnames=("method",))
_dtw_step = boundary_jit(_k.dtw_step, static_argnames=("method",))


def _is_traced(a) -> bool:
    return isinstance(a, jax.core.Tracer)


def _check_array(name, a, shape, dims):
    """Shape check (always) and finiteness (only for concrete values)."""
    if _is_traced(a):
        # a zero-stride view with the tracer's static shape runs the same shape checks
        _validate.array(name, np.broadcast_to(np.zeros((), np.float32), a.shape), shape, dims=dims, finite=False)
    else:
        _validate.array(name, a, shape, dims=dims)


def _check_gamma(gamma):
    if _is_traced(gamma):
        if gamma.ndim != 0:
            raise ValueError(f"gamma: expected a scalar, got shape {gamma.shape}")
        return
    if np.ndim(gamma) != 0:
        raise ValueError(f"gamma: expected a scalar, got shape {np.shape(gamma)}")
    _validate.positive_float("gamma", gamma)


@lru_cache(maxsize=256)
def _min_band(n: int, m: int) -> int:
    """Smallest Sakoe-Chiba half-width for which a warping path fits in the band."""
    return next(b for b in range(max(n, m) + 1) if _band_feasible(n, m, b))


def _band_feasible(n: int, m: int, band: int) -> bool:
    keep = np.asarray(band_mask(n, m, band))
    # a monotone path exists iff the kept cells of each row form intervals that chain
    if not (keep[0, 0] and keep[-1, -1]):
        return False
    rows = keep.any(axis=1)
    if not rows.all():
        return False
    lo = keep.argmax(axis=1)
    hi = m - 1 - keep[:, ::-1].argmax(axis=1)
    contiguous = (keep.sum(axis=1) == hi - lo + 1).all()
    return bool(contiguous and np.all(lo[1:] <= hi[:-1] + 1))


def _check_band(band, n, m):
    if band is None:
        return None
    band = _validate.positive_int("band", band, minimum=0)
    need = _min_band(n, m)
    if band < need:
        raise ValueError(
            f"band: {band} is too narrow for lengths N={n}, M={m}: no warping path fits; use band >= {need} (or None)"
        )
    return band


def _check_pair(x, y):
    dims: dict[str, int] = {}
    _check_array("x", x, ("N", "D"), dims)
    _check_array("y", y, ("M", "D"), dims)
    return dims["N"], dims["M"]


def soft_dtw_path(
    x: ArrayLike, y: ArrayLike, gamma: float | ArrayLike, band: int | None = None, backend: str | None = None
) -> str:
    """Which kernel ``soft_dtw`` runs for these arguments: "pallas" or "scan".

    "pallas" (``jaxtele.kernels.soft_dtw_pallas`` at its default settings: one fused kernel per
    direction, several GPU threads per pair) on a GPU for float32 inputs without a band, with a
    concrete gamma and sequences of at most ``soft_dtw_pallas.max_points()`` points: on the H100
    and H200 the fused kernel is faster than the lax.scan wavefront at every batch measured,
    1,000 to 100,000 pairs of 128 x 128 (experiments/BENCHMARKS.md, bench_gpu sections); it
    computes in float32, has no band and takes gamma as a static number (so no gradient in
    gamma). "scan" (the lax.scan wavefront of ``jaxtele.kernels.soft_dtw``) everywhere else, and
    always on a CPU or TPU. backend: None (``jax.default_backend()``) or a backend name.
    """
    backend = jax.default_backend() if backend is None else backend
    if backend != "gpu" or band is not None or _is_traced(gamma):
        return "scan"
    if max(np.shape(x)[0], np.shape(y)[0]) > _pallas_module().max_points():
        return "scan"
    if not all(np.dtype(a.dtype) == np.float32 for a in (x, y) if hasattr(a, "dtype")):
        return "scan"
    return "pallas"


@cache
def _pallas_module():
    # imported on first use: Pallas' Triton lowering is not needed off the GPU path
    from jaxtele.kernels import soft_dtw_pallas

    return soft_dtw_pallas


@cache
def _pallas():
    return boundary_jit(_pallas_module().soft_dtw, static_argnames=("gamma",))


def soft_dtw(x: ArrayLike, y: ArrayLike, gamma: float | ArrayLike, band: int | None = None) -> jax.Array:
    """Soft-DTW between x: (N, D) and y: (M, D) with smoothing gamma: () > 0. Returns ().

    band: None or a static int (Sakoe-Chiba half-width, see the module docstring).
    Differentiable with respect to x, y and gamma (gamma only when traced, e.g. differentiated:
    on a GPU a concrete gamma selects the fused kernel, see ``soft_dtw_path``).
    """
    n, m = _check_pair(x, y)
    _check_gamma(gamma)
    band = _check_band(band, n, m)
    if soft_dtw_path(x, y, gamma, band) == "pallas":
        return _pallas()(x, y, gamma=float(gamma))
    return _soft_dtw(x, y, gamma, band)


def dtw(x: ArrayLike, y: ArrayLike, band: int | None = None) -> jax.Array:
    """DTW between x: (N, D) and y: (M, D): minimal accumulated squared Euclidean cost. Returns ().

    band: None or a static int (Sakoe-Chiba half-width). The gradient is the optimal path's.
    """
    n, m = _check_pair(x, y)
    return _dtw(x, y, _check_band(band, n, m))


def soft_dtw_init_row(y: ArrayLike) -> jax.Array:
    """Row 0 of the soft-DTW recursion against y: (M, D): [0, BIG, ..., BIG], shape (M+1,)."""
    _check_array("y", y, ("M", "D"), {})
    return _init_row(y)


dtw_init_row = soft_dtw_init_row  # the same border row starts both recursions


def _check_step(row, x_new, y):
    dims: dict[str, int] = {}
    _check_array("y", y, ("M", "D"), dims)
    _check_array("x_new", x_new, ("D",), dims)
    if tuple(np.shape(row)) != (dims["M"] + 1,):
        raise ValueError(f"row: expected shape (M+1,) = ({dims['M'] + 1},) to match y, got {tuple(np.shape(row))}")
    if not _is_traced(row):
        r = np.asarray(row)
        if np.any(np.isnan(r)):
            raise ValueError("row: contains NaN")


def _check_method(method):
    if method not in ("auto", "scan", "associative"):
        raise ValueError(f"method: expected 'auto', 'scan' or 'associative', got {method!r}")


def soft_dtw_step(
    row: ArrayLike, x_new: ArrayLike, y: ArrayLike, gamma: float | ArrayLike, method: str = "auto"
) -> jax.Array:
    """One streaming step: row (M+1,) = R[t, :] of x_1..x_t vs y: (M, D), x_new: (D,) -> R[t+1, :].

    row[j] of the result is soft-DTW(x_1..x_{t+1}, y_1..y_j); O(M) work, differentiable.
    method: "scan" (sequential along the row), "associative" (lax.associative_scan, O(log M)
    depth) or "auto" (scan on CPU, where it is about 3x faster, associative on accelerators).
    """
    _check_step(row, x_new, y)
    _check_gamma(gamma)
    _check_method(method)
    return _soft_dtw_step(row, x_new, y, gamma, method)


def dtw_step(row: ArrayLike, x_new: ArrayLike, y: ArrayLike, method: str = "auto") -> jax.Array:
    """Hard-DTW streaming step; the same shapes, meaning and methods as ``soft_dtw_step``."""
    _check_step(row, x_new, y)
    _check_method(method)
    return _dtw_step(row, x_new, y, method)


def dtw_path(x: np.ndarray, y: np.ndarray) -> list[tuple[int, int]]:
    """The optimal DTW alignment of x (N, D) and y (M, D) under the (unsquared) Euclidean cost:
    the monotone path [(i, j), ...] from (0, 0) to (N-1, M-1). NumPy on the host, O(N M): for
    reporting (e.g. a mean aligned distance), not for jitted code, which uses ``dtw``.
    x, y: finite, non-empty, of the same D (ValueError naming the argument)."""
    dims: dict[str, int] = {}
    x = np.asarray(_validate.array("x", x, ("N", "D"), dims=dims), np.float64)
    y = np.asarray(_validate.array("y", y, ("M", "D"), dims=dims), np.float64)
    cost = np.linalg.norm(x[:, None, :] - y[None, :, :], axis=-1)
    n, m = cost.shape
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            acc[i, j] = cost[i - 1, j - 1] + min(acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
    path, i, j = [], n, m
    while i > 0 and j > 0:
        path.append((i - 1, j - 1))
        step = int(np.argmin([acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]]))
        i, j = (i - 1, j - 1) if step == 0 else (i - 1, j) if step == 1 else (i, j - 1)
    return path[::-1]
