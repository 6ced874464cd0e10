"""Riemannian statistics on poses: R^d, unit quaternions S^3 and their products (paper 002, Sec. II).

A ``Manifold`` is a static product of parts, each ``R^d`` (an int d) or ``"S3"`` (unit quaternions
[w, x, y, z]); ``R3S3 = Manifold((3, "S3"))`` is the pose manifold of paper 002, a point (7,)
[px, py, pz, qw, qx, qy, qz] with tangent vectors (6,) [dp (3), dq (3)].

S^3 conventions
---------------
- q and -q are the same rotation: every map below picks the representative nearest the base point,
  so S^3 is used as the rotation manifold (RP^3 with the round metric of S^3).
- Tangent vectors at q are coordinates in the orthonormal basis {q i, q j, q k} of T_q S^3 (the
  left-trivialisation): ``Log_q(p) = Log_e(q^* p)``, ``Exp_q(u) = q Exp_e(u)`` with
  ``Exp_e(u) = [cos|u|, sin|u| u/|u|]`` (Zeestraten et al., RA-L 2017, Table I). The length of u is
  the S^3 geodesic distance, half the rotation angle: the rotation vector (body frame) is 2 u. The
  covariances of paper 002 (Sigma_H = diag(0.5, 0.5, 0.001), Sigma_var = 10 I) are in these units.
  In these coordinates a rotation of both points by the same g (g q, g p) leaves Log unchanged, so a
  covariance needs no change when a task frame is rotated.
- ``Log`` is defined everywhere: its result has length in [0, pi/2]; ``Exp(Log(p)) = +-p`` always and
  ``Log(Exp(u)) = u`` for |u| < pi/2 (the injectivity radius of the rotation manifold). Zero rotation,
  antipodal inputs (p = -q) and the grad of both stay finite (series near 0, no 0/0).
- Points returned by the statistics (means, products, conditionals, GMM means) have w >= 0.
- Parallel transport is the Levi-Civita transport of the sphere along the minimising geodesic;
  it is an isometry between the coordinate spaces (inner products are kept).

Statistics (paper 002 eq 1-7, Table I)
--------------------------------------
``logpdf`` is the Riemannian Gaussian of eq 1; ``mean`` (MLE), ``product`` and ``condition`` are
the Gauss-Newton iterations mu <- Exp_mu(Delta) of eq 2 with Delta and Sigma of Table I; ``gmr`` is
eq 4-7; ``fit_gmm`` is EM for the mixture of eq 3. Each iteration is a ``lax.while_loop`` that stops
when |Delta| <= tol or after ``max_iter`` steps and reports the steps used. Their derivatives
(``jax.grad`` / ``jax.jvp``) are implicit: at the solution Delta(x*, theta) = 0, so
dx* = -(dDelta/dx)^-1 (dDelta/dtheta) dtheta (a custom JVP; the loop itself is never
differentiated, and the derivative code is compiled only when a derivative is taken).

Public functions validate concrete inputs (``ValueError`` naming the argument); quaternion parts
whose norm is within ``QUAT_TOL`` of 1 are normalised, others raise. Under ``jit`` / ``vmap`` the
checks are skipped and quaternion parts are always normalised.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.linalg import solve_triangular
from jax.typing import ArrayLike

from jaxtele.core import _em, _validate, checkpoint, gaussian
from jaxtele.core.cluster import kmeans
from jaxtele.core.numerics import floored_log, safe_norm

__all__ = [
    "Manifold",
    "R3S3",
    "S3",
    "euclidean",
    "QUAT_TOL",
    "quat_mul",
    "quat_conj",
    "exp",
    "log",
    "distance",
    "transport",
    "transport_matrix",
    "normalize",
    "Gaussian",
    "logpdf",
    "mean",
    "product",
    "condition",
    "gmr",
    "GMM",
    "gmm_log_likelihood",
    "gmm_em_step",
    "fit_gmm",
]

QUAT_TOL = 1e-3  # |‖q‖ - 1| above this is an error at the boundary, below it is rounding
_SMALL_SQ = 1e-4  # |u|^2 below which the series forms are used (their error ~ |u|^4 / 120)


# ----------------------------------------------------------------------------- the manifold


@dataclasses.dataclass(frozen=True)
class Manifold:
    """A product of parts, each an int d >= 1 (R^d) or "S3" (unit quaternions [w, x, y, z]).

    Hashable and static (pass it to jitted functions as a static argument). point_dim: P, the
    length of a point (d, or 4 for S3, summed); tangent_dim: D (d, or 3 for S3, summed).
    """

    parts: tuple

    def __post_init__(self):
        parts = tuple(self.parts)
        if not parts:
            raise ValueError("parts: expected at least one part (an int d for R^d, or 'S3')")
        for p in parts:
            ok = p == "S3" or (isinstance(p, (int, np.integer)) and not isinstance(p, bool) and p >= 1)
            if not ok:
                raise ValueError(f"parts: expected ints >= 1 (R^d) or 'S3', got {p!r}")
        object.__setattr__(self, "parts", tuple(p if p == "S3" else int(p) for p in parts))

    @property
    def point_dims(self) -> tuple[int, ...]:
        return tuple(4 if p == "S3" else p for p in self.parts)

    @property
    def tangent_dims(self) -> tuple[int, ...]:
        return tuple(3 if p == "S3" else p for p in self.parts)

    @property
    def point_dim(self) -> int:
        return sum(self.point_dims)

    @property
    def tangent_dim(self) -> int:
        return sum(self.tangent_dims)

    def point_slices(self) -> tuple[slice, ...]:
        return _slices(self.point_dims)

    def tangent_slices(self) -> tuple[slice, ...]:
        return _slices(self.tangent_dims)

    def point_index(self, parts: Sequence[int]) -> np.ndarray:
        """Static indices into a point of the given parts (in the given order)."""
        s = self.point_slices()
        return np.concatenate([np.arange(s[i].start, s[i].stop) for i in parts]).astype(np.int32)

    def tangent_index(self, parts: Sequence[int]) -> np.ndarray:
        """Static indices into a tangent vector of the given parts (in the given order)."""
        s = self.tangent_slices()
        return np.concatenate([np.arange(s[i].start, s[i].stop) for i in parts]).astype(np.int32)

    def sub(self, parts: Sequence[int]) -> Manifold:
        """The product of the given parts (in that order)."""
        return Manifold(tuple(self.parts[i] for i in parts))

    @property
    def is_flat(self) -> bool:
        return all(p != "S3" for p in self.parts)


def _slices(dims):
    out, start = [], 0
    for d in dims:
        out.append(slice(start, start + d))
        start += d
    return tuple(out)


R3S3 = Manifold((3, "S3"))
S3 = Manifold(("S3",))


def euclidean(d: int) -> Manifold:
    """R^d as a Manifold (Exp / Log are + / -, transport the identity)."""
    return Manifold((d,))


# ----------------------------------------------------------------------------- quaternions


def quat_mul(a: ArrayLike, b: ArrayLike) -> jax.Array:
    """Hamilton product a b of quaternions [w, x, y, z]. a, b: (..., 4) -> (..., 4) (shapes
    broadcast; concrete values must be finite: ValueError naming the argument)."""
    for name, q in (("a", a), ("b", b)):
        shape = _validate.shape_of(q)
        if not shape or shape[-1] != 4:
            raise ValueError(f"{name}: expected quaternions of shape (..., 4), got {shape}")
        if _validate.is_concrete(q):
            _validate.array(name, q)
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: jax.Array) -> jax.Array:
    """Conjugate [w, -x, -y, -z] (the inverse of a unit quaternion). q: (..., 4)."""
    return q * jnp.asarray([1.0, -1.0, -1.0, -1.0], q.dtype)


def _unit(q):
    # Safe normalisation: a zero quaternion stays zero (no NaN) rather than raising inside jit.
    n = safe_norm(q)
    return q / jnp.where(n > 0, n, 1.0)[..., None]


def _sinc_cos(sq):
    """(sin n / n, cos n) of n = sqrt(sq), series below _SMALL_SQ so value and gradient stay finite."""
    small = sq < _SMALL_SQ
    n = jnp.sqrt(jnp.where(small, 1.0, sq))
    sinc = jnp.where(small, 1.0 - sq / 6.0 + sq * sq / 120.0, jnp.sin(n) / n)
    cos = jnp.where(small, 1.0 - sq / 2.0 + sq * sq / 24.0, jnp.cos(n))
    return sinc, cos


def _cosm1_over_sq(sq):
    """(cos n - 1) / n^2, series near 0."""
    small = sq < _SMALL_SQ
    n = jnp.sqrt(jnp.where(small, 1.0, sq))
    return jnp.where(small, -0.5 + sq / 24.0 - sq * sq / 720.0, (jnp.cos(n) - 1.0) / jnp.where(small, 1.0, sq))


def _s3_exp_e(u):
    """Exp at the identity: (3,) -> (4,)."""
    sinc, cos = _sinc_cos(jnp.sum(u * u, axis=-1))
    return jnp.concatenate([cos[..., None], sinc[..., None] * u], axis=-1)


def _s3_log_e(q):
    """Log at the identity of the representative of +-q with w >= 0: (4,) -> (3,), length <= pi/2."""
    q = jnp.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    sq = jnp.sum(v * v, axis=-1)
    small = sq < _SMALL_SQ
    n = jnp.sqrt(jnp.where(small, 1.0, sq))
    # atan2(n, w) / n, and near 0 its series (1/w)(1 - (n/w)^2 / 3) (w is about 1 there)
    w_safe = jnp.where(small, w, 1.0)
    factor = jnp.where(small, (1.0 - sq / (3.0 * w_safe * w_safe)) / w_safe, jnp.arctan2(n, w) / n)
    return factor[..., None] * v


def _s3_exp(base, u):
    return quat_mul(_unit(base), _s3_exp_e(u))


def _s3_log(base, x):
    return _s3_log_e(quat_mul(quat_conj(_unit(base)), _unit(x)))


def _s3_transport(a, b, v):
    """Transport v in T_a (coordinates) to T_b along the minimising geodesic.

    Left-translated to the identity: the geodesic runs from e along u = Log_e(a^* b); the sphere's
    transport turns the component of v along u into the plane (e, u) and keeps the rest; the result
    is read in the basis at d = a^* b (aligned with a, the representative the geodesic reaches).
    """
    d = quat_mul(quat_conj(_unit(a)), _unit(b))
    d = jnp.where(d[..., :1] < 0, -d, d)
    u = _s3_log_e(d)
    sq = jnp.sum(u * u, axis=-1)
    sinc, _ = _sinc_cos(sq)
    uv = jnp.sum(u * v, axis=-1)
    moved = jnp.concatenate([(-sinc * uv)[..., None], v + (_cosm1_over_sq(sq) * uv)[..., None] * u], axis=-1)
    return quat_mul(quat_conj(d), moved)[..., 1:]


# ----------------------------------------------------------------------------- product maps (cores)


def _split_point(M, x):
    return [x[..., s] for s in M.point_slices()]


def _split_tangent(M, u):
    return [u[..., s] for s in M.tangent_slices()]


def _normalize(M, x):
    parts = [(_unit(p) if kind == "S3" else p) for kind, p in zip(M.parts, _split_point(M, x))]
    return jnp.concatenate(parts, axis=-1)


def _canonical(M, x):
    """x (..., P) with every quaternion part flipped to w >= 0 (the same rotation)."""
    parts = [(jnp.where(p[..., :1] < 0, -p, p) if kind == "S3" else p) for kind, p in zip(M.parts, _split_point(M, x))]
    return jnp.concatenate(parts, axis=-1)


def _exp(M, base, u):
    out = [
        (_s3_exp(b, t) if kind == "S3" else b + t)
        for kind, b, t in zip(M.parts, _split_point(M, base), _split_tangent(M, u))
    ]
    return jnp.concatenate(out, axis=-1)


def _log(M, base, x):
    out = [
        (_s3_log(b, p) if kind == "S3" else p - b)
        for kind, b, p in zip(M.parts, _split_point(M, base), _split_point(M, x))
    ]
    return jnp.concatenate(out, axis=-1)


def _transport(M, a, b, v):
    out = [
        (_s3_transport(pa, pb, t) if kind == "S3" else t)
        for kind, pa, pb, t in zip(M.parts, _split_point(M, a), _split_point(M, b), _split_tangent(M, v))
    ]
    return jnp.concatenate(out, axis=-1)


def _left_matrix(q):
    """(4, 4) L(q) with q p = L(q) p."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [jnp.stack([w, -x, -y, -z]), jnp.stack([x, w, -z, y]), jnp.stack([y, z, w, -x]), jnp.stack([z, -y, x, w])]
    )


def _s3_transport_matrix(a, b):
    """(3, 3) matrix of ``_s3_transport(a, b, .)``, the same formula written as a matrix."""
    d = quat_mul(quat_conj(_unit(a)), _unit(b))
    d = jnp.where(d[:1] < 0, -d, d)
    u = _s3_log_e(d)
    sq = jnp.sum(u * u)
    sinc, _ = _sinc_cos(sq)
    moved = jnp.concatenate([-sinc * u[None, :], jnp.eye(3, dtype=u.dtype) + _cosm1_over_sq(sq) * jnp.outer(u, u)])
    return _left_matrix(quat_conj(d))[1:] @ moved


def _transport_matrix(M, a, b):
    """(D, D) A with transport(a, b, v) = A v (block-diagonal, orthogonal)."""
    dtype = jnp.result_type(a.dtype, b.dtype)
    A = jnp.zeros((M.tangent_dim, M.tangent_dim), dtype)
    for kind, pa, pb, s in zip(M.parts, _split_point(M, a), _split_point(M, b), M.tangent_slices()):
        block = _s3_transport_matrix(pa, pb) if kind == "S3" else jnp.eye(s.stop - s.start, dtype=dtype)
        A = A.at[s, s].set(block)
    return A


def _sym(c):
    return 0.5 * (c + jnp.swapaxes(c, -1, -2))


def _transport_cov(M, a, b, cov):
    A = _transport_matrix(M, a, b)
    return _sym(A @ cov @ A.T)


def _distance(M, a, b):
    return safe_norm(_log(M, a, b))


# ----------------------------------------------------------------------------- validation


def _is_manifold(M):
    if not isinstance(M, Manifold):
        raise ValueError(f"manifold: expected a jaxtele.core.manifold.Manifold, got {type(M).__name__}")


def _points(M, name, x, lead=()):
    """Validate points (*lead, P) and normalise their quaternion parts; returns a jnp array."""
    if not _validate.is_concrete(x):
        return jnp.asarray(x)
    a = _validate.array(name, x, tuple(lead) + (M.point_dim,))
    if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
        dtype = x.dtype
    else:
        dtype = a.dtype if np.issubdtype(a.dtype, np.floating) else jnp.result_type(float)
    # checked and normalised on the host: eager jnp ops here would cost a dispatch each
    a = np.array(a, dtype=np.float64)
    for kind, s in zip(M.parts, M.point_slices()):
        if kind != "S3":
            continue
        norms = np.linalg.norm(a[..., s], axis=-1)
        bad = np.abs(norms - 1.0) > QUAT_TOL
        if np.any(bad):
            raise ValueError(
                f"{name}: expected unit quaternions [w, x, y, z] in entries {s.start}..{s.stop - 1} "
                f"(norm within {QUAT_TOL} of 1), got norm {norms[bad].ravel()[0]:.6g}"
            )
        a[..., s] /= norms[..., None]
    return jnp.asarray(a, dtype)


def _tangent(M, name, u, lead=()):
    if not _validate.is_concrete(u):
        return jnp.asarray(u)
    a = jnp.asarray(_validate.array(name, u, tuple(lead) + (M.tangent_dim,)))
    return a if jnp.issubdtype(a.dtype, jnp.floating) else a.astype(jnp.result_type(float))


def _covs(M, name, c, lead=(), dims=None):
    if not _validate.is_concrete(c):
        return jnp.asarray(c)
    d = M.tangent_dim
    _validate.array(name, c, tuple(lead) + (d, d), dims=dims)
    a = jnp.asarray(_validate.spd(name, c))
    return a if jnp.issubdtype(a.dtype, jnp.floating) else a.astype(jnp.result_type(float))


def _common(*xs):
    xs = tuple(jnp.asarray(x) for x in xs)
    dtype = jnp.result_type(*xs, float)
    return tuple(x if x.dtype == dtype else x.astype(dtype) for x in xs)


def _check_parts(M, in_parts, out_parts):
    in_parts, out_parts = tuple(int(i) for i in in_parts), tuple(int(i) for i in out_parts)
    n = len(M.parts)
    if not in_parts or not out_parts:
        raise ValueError("in_parts / out_parts: expected non-empty tuples of part indices")
    if any(i < 0 or i >= n for i in in_parts + out_parts):
        raise ValueError(f"in_parts / out_parts: part indices must be in 0..{n - 1}, got {in_parts}, {out_parts}")
    if len(set(in_parts + out_parts)) != len(in_parts) + len(out_parts):
        raise ValueError(f"in_parts / out_parts: expected distinct parts, got {in_parts}, {out_parts}")
    return in_parts, out_parts


# ----------------------------------------------------------------------------- public maps


@partial(jax.jit, static_argnums=0)
def _exp_jit(M, base, u):
    return _exp(M, _normalize(M, base), u)


@partial(jax.jit, static_argnums=0)
def _log_jit(M, base, x):
    return _log(M, _normalize(M, base), _normalize(M, x))


@partial(jax.jit, static_argnums=0)
def _transport_jit(M, a, b, v):
    return _transport(M, _normalize(M, a), _normalize(M, b), v)


@partial(jax.jit, static_argnums=0)
def _transport_matrix_jit(M, a, b):
    return _transport_matrix(M, _normalize(M, a), _normalize(M, b))


@partial(jax.jit, static_argnums=0)
def _distance_jit(M, a, b):
    return _distance(M, _normalize(M, a), _normalize(M, b))


def normalize(M: Manifold, x: ArrayLike) -> jax.Array:
    """x (..., P) with its quaternion parts scaled to unit norm (a zero quaternion stays zero)."""
    _is_manifold(M)
    return _normalize(M, jnp.asarray(x))


def exp(M: Manifold, base: ArrayLike, u: ArrayLike) -> jax.Array:
    """Exp_base(u): base (P,), u (D,) -> (P,). S3 parts: base Exp_e(u)."""
    _is_manifold(M)
    base, u = _common(_points(M, "base", base), _tangent(M, "u", u))
    return _exp_jit(M, base, u)


def log(M: Manifold, base: ArrayLike, x: ArrayLike) -> jax.Array:
    """Log_base(x): base (P,), x (P,) -> (D,). S3 parts use the representative of +-x nearest base."""
    _is_manifold(M)
    base, x = _common(_points(M, "base", base), _points(M, "x", x))
    return _log_jit(M, base, x)


def distance(M: Manifold, a: ArrayLike, b: ArrayLike) -> jax.Array:
    """Geodesic distance |Log_a(b)|: a, b (P,) -> (). For S3 parts in [0, pi/2] (half the rotation
    angle between the two rotations)."""
    _is_manifold(M)
    a, b = _common(_points(M, "a", a), _points(M, "b", b))
    return _distance_jit(M, a, b)


def transport(M: Manifold, a: ArrayLike, b: ArrayLike, v: ArrayLike) -> jax.Array:
    """Parallel transport of v (D,) from T_a to T_b along the minimising geodesic: (D,)."""
    _is_manifold(M)
    a, b, v = _common(_points(M, "a", a), _points(M, "b", b), _tangent(M, "v", v))
    return _transport_jit(M, a, b, v)


def transport_matrix(M: Manifold, a: ArrayLike, b: ArrayLike) -> jax.Array:
    """The (D, D) orthogonal matrix A of ``transport(M, a, b, .)``; a covariance moves as A S A^T
    (paper 002 eq 7 with Sigma = L L^T)."""
    _is_manifold(M)
    a, b = _common(_points(M, "a", a), _points(M, "b", b))
    return _transport_matrix_jit(M, a, b)


# ----------------------------------------------------------------------------- Gaussians


class Gaussian(NamedTuple):
    """A Riemannian Gaussian (paper 002 eq 1): mean (P,) a point, cov (D, D) in T_mean."""

    mean: jax.Array
    cov: jax.Array


def _logpdf(M, x, mean, cov):
    u = _log(M, mean, x)
    return gaussian.logpdf(u, jnp.zeros_like(u), cov)


@partial(jax.jit, static_argnums=0)
def _logpdf_jit(M, x, mean, cov):
    return _logpdf(M, _normalize(M, x), _normalize(M, mean), cov)


def logpdf(M: Manifold, x: ArrayLike, mean: ArrayLike, cov: ArrayLike) -> jax.Array:
    """log N_M(x; mean, cov) of eq 1: log N(Log_mean(x); 0, cov). x, mean: (P,), cov: (D, D) -> ()."""
    _is_manifold(M)
    x, mean, cov = _common(_points(M, "x", x), _points(M, "mean", mean), _covs(M, "cov", cov))
    return _logpdf_jit(M, x, mean, cov)


def _default_tol(dtype):
    return float(100.0 * jnp.finfo(dtype).eps)


def _gauss_newton(step, x0, tol, max_iter):
    """Iterate x <- step(x) (returning (x_new, |Delta|)) while |Delta| > tol, at most max_iter times.

    Returns the last iterate and the steps taken (int32)."""

    def cond(c):
        _, delta, it = c
        return (it < max_iter) & (delta > tol)

    def body(c):
        x, _, it = c
        x_new, delta = step(x)
        return x_new, delta, it + 1

    init = (x0, jnp.asarray(jnp.inf, x0.dtype), jnp.zeros((), jnp.int32))
    x, _, it = lax.while_loop(cond, body, init)
    return x, it


@partial(jax.custom_jvp, nondiff_argnums=(0, 1, 5))
def _fixed_point(M, delta_fn, x0, theta, tol, max_iter):
    """x* on M with delta_fn(x*, theta) = 0, by Gauss-Newton x <- Exp_x(delta_fn(x, theta)) (eq 2).

    delta_fn(x, theta) -> (D,): the step of Table I at x; every array it depends on is in theta
    (a pytree). Returns (x*, n_iter). Its derivative is the implicit one (custom JVP below), so
    neither the loop nor an extra step is differentiated, and nothing extra is compiled unless a
    derivative is asked for."""
    return _gauss_newton(lambda x: _gn_step(M, delta_fn, x, theta), x0, tol, max_iter)


def _gn_step(M, delta_fn, x, theta):
    d = delta_fn(x, theta)
    return _exp(M, x, d), safe_norm(d)


@_fixed_point.defjvp
def _fixed_point_jvp(M, delta_fn, max_iter, primals, tangents):
    # Implicit function theorem at the solution, in the coordinates t of Exp_{x*}(t):
    # g(t, theta) = delta_fn(Exp_{x*}(t), theta) = 0 at t = 0, so dt = -(dg/dt)^-1 (dg/dtheta) dtheta.
    x0, theta, tol = primals
    _, dtheta, _ = tangents
    x, it = _fixed_point(M, delta_fn, x0, theta, tol, max_iter)
    zero = jnp.zeros((M.tangent_dim,), x.dtype)
    g = lambda t, th: delta_fn(_exp(M, x, t), th)
    jac = jax.jacfwd(g, argnums=0)(zero, theta)
    _, dg = jax.jvp(lambda th: g(zero, th), (theta,), (dtheta,))
    dt = -jnp.linalg.solve(jac, dg)
    _, dx = jax.jvp(lambda t: _exp(M, x, t), (zero,), (dt,))
    return (x, it), (dx, np.zeros((), dtype=jax.dtypes.float0))


def _weighted_tangent_mean(M, mu, x, w):
    u = jax.vmap(lambda p: _log(M, mu, p))(x)
    total = jnp.sum(w)
    return (w @ u) / jnp.where(total > 0, total, 1.0)


def _mean_core(M, x, w, init, reg, tol, max_iter):
    """Weighted MLE (Table I, MLE row) from init; x (N, P), w (N,). Returns mean, cov, iterations."""
    delta = lambda mu, th: _weighted_tangent_mean(M, mu, th[0], th[1])
    mu, it = _fixed_point(M, delta, init, (x, w), tol, max_iter)
    mu = _canonical(M, mu)
    u = jax.vmap(lambda p: _log(M, mu, p))(x)
    total = jnp.sum(w)
    cov = jnp.einsum("n,ni,nj->ij", w, u, u) / jnp.where(total > 0, total, 1.0)
    return mu, gaussian.regularize(cov, reg), it


@partial(jax.jit, static_argnums=(0, 6))
def _mean_jit(M, x, w, init, reg, tol, max_iter):
    x = _normalize(M, x)
    return _mean_core(M, x, w, _normalize(M, init), reg, tol, max_iter)


def mean(
    M: Manifold,
    x: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    init: ArrayLike | None = None,
    reg: float = 0.0,
    tol: float | None = None,
    max_iter: int = 50,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Maximum-likelihood Riemannian Gaussian of weighted points (Karcher mean by Gauss-Newton, eq 2
    with the MLE row of Table I).

    x: (N, P); weights: (N,) non-negative, not all zero (default ones); init: (P,) start point
    (default the point of largest weight); reg: () >= 0 added to the covariance diagonal;
    tol: stop when |Delta| <= tol (default 100 eps of the dtype); max_iter: static bound.
    Returns (mean (P,), cov (D, D), n_iter () int32).
    """
    _is_manifold(M)
    x = _points(M, "x", x, ("N",))
    n = x.shape[0]
    w = jnp.ones((n,), x.dtype) if weights is None else weights
    if _validate.is_concrete(w):
        wa = _validate.array("weights", w, (n,))
        if np.any(wa < 0) or not np.any(wa > 0):
            raise ValueError("weights: expected non-negative weights, not all zero")
    w = jnp.asarray(w)
    if init is None:
        init = x[jnp.argmax(w)]
    init = _points(M, "init", init)
    max_iter = _validate.positive_int("max_iter", max_iter)
    if _validate.is_concrete(reg):
        _validate.positive_float("reg", reg, strict=False)
    x, w, init, reg = _common(x, w, init, reg)
    tol = _default_tol(x.dtype) if tol is None else tol
    return _mean_jit(M, x, w, init, reg, jnp.asarray(tol, x.dtype), max_iter)


def _inv_spd(c):
    chol = jnp.linalg.cholesky(c)
    inv = jax.scipy.linalg.cho_solve((chol, True), jnp.eye(c.shape[-1], dtype=c.dtype))
    return 0.5 * (inv + inv.T)


def _product_terms(M, mu, means, covs):
    """The precisions transported to T_mu (P, D, D), their sum (D, D) and the Gauss-Newton step of
    Table I's product row, (sum_p L_p)^-1 sum_p L_p Log_mu(mu_p)."""
    lam = jax.vmap(lambda m, c: _inv_spd(_transport_cov(M, m, mu, c)))(means, covs)
    u = jax.vmap(lambda m: _log(M, mu, m))(means)
    total = jnp.sum(lam, axis=0)
    delta = jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(total), True), jnp.einsum("pij,pj->i", lam, u))
    return total, delta


def _product_core(M, means, covs, init, tol, max_iter):
    delta = lambda mu, th: _product_terms(M, mu, th[0], th[1])[1]
    mu, it = _fixed_point(M, delta, init, (means, covs), tol, max_iter)
    mu = _canonical(M, mu)
    total, _ = _product_terms(M, mu, means, covs)
    return mu, _inv_spd(total), it


@partial(jax.jit, static_argnums=(0, 5))
def _product_jit(M, means, covs, init, tol, max_iter):
    means = _normalize(M, means)
    return _product_core(M, means, covs, _normalize(M, init), tol, max_iter)


def product(
    M: Manifold,
    means: ArrayLike,
    covs: ArrayLike,
    *,
    init: ArrayLike | None = None,
    tol: float | None = None,
    max_iter: int = 50,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Product of P Riemannian Gaussians (Table I, product row), renormalised to one Gaussian.

    means: (P, Pt) points, covs: (P, D, D), each in the tangent space of its own mean; init: start
    point (default means[0]). Iterates Delta = (sum_p L_p)^-1 sum_p L_p Log_mu(mu_p), with L_p the
    precision transported to T_mu, mu <- Exp_mu(Delta). Returns (mean (Pt,), cov (D, D), n_iter).
    On flat parts this is ``jaxtele.core.gaussian.product``.
    """
    _is_manifold(M)
    dims: dict[str, int] = {}
    means = _points(M, "means", means, ("P",))
    covs = _covs(M, "covs", covs, (means.shape[0],), dims)
    init = means[0] if init is None else _points(M, "init", init)
    max_iter = _validate.positive_int("max_iter", max_iter)
    means, covs, init = _common(means, covs, init)
    tol = _default_tol(means.dtype) if tol is None else tol
    return _product_jit(M, means, covs, init, jnp.asarray(tol, means.dtype), max_iter)


def _assemble(M, template, parts, values):
    """The point ``template`` with the given parts replaced by ``values`` (concatenated, in order)."""
    idx = M.point_index(parts)
    return template.at[idx].set(values)


def _cond_delta(M, mean, cov, x_out, x_in, in_parts, out_parts):
    """Per-component Delta (Table I, condition row) at p = (x_out, x_in) and the conditional covariance
    there, in covariance form: Delta = m_O - S_OI S_II^-1 m_I, S = Sigma transported to T_p."""
    p = _assemble(M, _assemble(M, mean, out_parts, x_out), in_parts, x_in)
    s = _transport_cov(M, mean, p, cov)
    m = _log(M, p, mean)
    i, o = M.tangent_index(in_parts), M.tangent_index(out_parts)
    s_ii, s_oi, s_oo = s[np.ix_(i, i)], s[np.ix_(o, i)], s[np.ix_(o, o)]
    chol = jnp.linalg.cholesky(s_ii)
    gain_t = jax.scipy.linalg.cho_solve((chol, True), s_oi.T)  # S_II^-1 S_IO
    delta = m[o] - gain_t.T @ m[i]
    cond = s_oo - s_oi @ gain_t
    return delta, 0.5 * (cond + cond.T)


def _condition_core(M, mean, cov, x_in, in_parts, out_parts, tol, max_iter):
    Mo = M.sub(out_parts)
    x0 = mean[M.point_index(out_parts)]
    delta = lambda x, th: _cond_delta(M, th[0], th[1], x, th[2], in_parts, out_parts)[0]
    x_out, it = _fixed_point(Mo, delta, x0, (mean, cov, x_in), tol, max_iter)
    x_out = _canonical(Mo, x_out)
    _, cond = _cond_delta(M, mean, cov, x_out, x_in, in_parts, out_parts)
    return x_out, cond, it


@partial(jax.jit, static_argnums=(0, 4, 5, 7))
def _condition_jit(M, mean, cov, x_in, in_parts, out_parts, tol, max_iter):
    return _condition_core(
        M, _normalize(M, mean), cov, _normalize(M.sub(in_parts), x_in), in_parts, out_parts, tol, max_iter
    )


def condition(
    M: Manifold,
    mean: ArrayLike,
    cov: ArrayLike,
    x_in: ArrayLike,
    in_parts: Sequence[int],
    out_parts: Sequence[int],
    *,
    tol: float | None = None,
    max_iter: int = 50,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The conditional N_M(out | in = x_in) of a joint Riemannian Gaussian (Table I, condition row).

    mean: (P,), cov: (D, D) in T_mean; in_parts / out_parts: static tuples of part indices of M
    (disjoint; parts in neither are marginalised); x_in: a point of M.sub(in_parts). Iterates
    Delta = Log_x(mu_O) - S_OI S_II^-1 Log_{x_in}(mu_I) (S the covariance transported to
    (x, x_in); this is Table I's Log_x(mu_O) + L_OO^-1 L_OI Log(mu_I) in covariance form),
    x <- Exp_x(Delta). Returns (mean (P_O,), cov (D_O, D_O), n_iter); on a flat manifold it equals
    ``jaxtele.core.gaussian.condition``.
    """
    _is_manifold(M)
    in_parts, out_parts = _check_parts(M, in_parts, out_parts)
    mean = _points(M, "mean", mean)
    cov = _covs(M, "cov", cov)
    x_in = _points(M.sub(in_parts), "x_in", x_in)
    max_iter = _validate.positive_int("max_iter", max_iter)
    mean, cov, x_in = _common(mean, cov, x_in)
    tol = _default_tol(mean.dtype) if tol is None else tol
    return _condition_jit(M, mean, cov, x_in, in_parts, out_parts, jnp.asarray(tol, mean.dtype), max_iter)


def _log_responsibilities(M, weights, means, covs, x_in, in_parts):
    Mi = M.sub(in_parts)
    pi, ti = M.point_index(in_parts), M.tangent_index(in_parts)
    ll = jax.vmap(lambda m, c: _logpdf(Mi, x_in, m[pi], c[np.ix_(ti, ti)]))(means, covs)
    joint = floored_log(weights) + ll
    return joint - jax.nn.logsumexp(joint)


def _gmr_terms(M, x_out, h, means, covs, x_in, in_parts, out_parts):
    d, conds = jax.vmap(lambda m, c: _cond_delta(M, m, c, x_out, x_in, in_parts, out_parts))(means, covs)
    return h @ d, d, conds


def _gmr_core(M, weights, means, covs, x_in, in_parts, out_parts, tol, max_iter, spread):
    Mo = M.sub(out_parts)
    h = jnp.exp(_log_responsibilities(M, weights, means, covs, x_in, in_parts))
    x0 = means[jnp.argmax(h)][M.point_index(out_parts)]
    delta = lambda x, th: _gmr_terms(M, x, *th, in_parts, out_parts)[0]
    x_out, it = _fixed_point(Mo, delta, x0, (h, means, covs, x_in), tol, max_iter)
    x_out = _canonical(Mo, x_out)
    mean_d, d, conds = _gmr_terms(M, x_out, h, means, covs, x_in, in_parts, out_parts)
    cov = jnp.einsum("k,kij->ij", h, conds)
    if spread:
        cov = cov + jnp.einsum("k,ki,kj->ij", h, d, d) - jnp.outer(mean_d, mean_d)
    return x_out, _sym(cov), it


@partial(jax.jit, static_argnums=(0, 5, 6, 8, 9))
def _gmr_jit(M, weights, means, covs, x_in, in_parts, out_parts, tol, max_iter, spread):
    return _gmr_core(
        M,
        weights,
        _normalize(M, means),
        covs,
        _normalize(M.sub(in_parts), x_in),
        in_parts,
        out_parts,
        tol,
        max_iter,
        spread,
    )


def gmr(
    M: Manifold,
    weights: ArrayLike,
    means: ArrayLike,
    covs: ArrayLike,
    x_in: ArrayLike,
    in_parts: Sequence[int],
    out_parts: Sequence[int],
    *,
    tol: float | None = None,
    max_iter: int = 50,
    spread: bool = True,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Gaussian mixture regression on the manifold (paper 002 eq 4-7).

    weights: (K,) priors; means: (K, P); covs: (K, D, D), each in T_{means[k]}; x_in: a point of
    M.sub(in_parts); in_parts / out_parts as in ``condition``. h_k(x_in) are the responsibilities of
    the input marginals (eq 1 on the input parts). The mean iterates eq 4-5 with Delta =
    sum_k h_k Delta_k (Delta_k the condition step of component k at the current estimate); the
    covariance (eq 6-7) is sum_k h_k S_k with S_k the conditional covariance of component k
    transported to the estimate, plus (spread=True, static) the spread of the component means
    sum_k h_k Delta_k Delta_k^T - Delta Delta^T, the law of total covariance of
    ``jaxtele.core.gaussian.gmr``; spread=False is eq 6 as printed. Returns (mean (P_O,), cov (D_O, D_O),
    n_iter); on a flat manifold it equals ``jaxtele.core.gaussian.gmr``.
    """
    _is_manifold(M)
    in_parts, out_parts = _check_parts(M, in_parts, out_parts)
    dims: dict[str, int] = {}
    means = _points(M, "means", means, ("K",))
    k = means.shape[0]
    covs = _covs(M, "covs", covs, (k,), dims)
    if _validate.is_concrete(weights):
        _validate.array("weights", weights, (k,))
        _validate.probabilities("weights", weights)
    x_in = _points(M.sub(in_parts), "x_in", x_in)
    max_iter = _validate.positive_int("max_iter", max_iter)
    weights, means, covs, x_in = _common(weights, means, covs, x_in)
    tol = _default_tol(means.dtype) if tol is None else tol
    return _gmr_jit(
        M, weights, means, covs, x_in, in_parts, out_parts, jnp.asarray(tol, means.dtype), max_iter, bool(spread)
    )


# ----------------------------------------------------------------------------- mixture and EM


class GMM(NamedTuple):
    """A mixture of Riemannian Gaussians (paper 002 eq 3): weights (K,) priors, means (K, P),
    covs (K, D, D), each in the tangent space of its mean."""

    weights: jax.Array
    means: jax.Array
    covs: jax.Array


checkpoint.register(
    GMM,
    shapes={"weights": ("K",), "means": ("K", "P"), "covs": ("K", "D", "D")},
    spd=("covs",),
    probabilities=("weights",),
)

# Expected-count floor of the M-step: no component's prior reaches exactly zero.
_COUNT_FLOOR = 1e-10
_KMEANS_ITERS = 20


def _joint_log(M, gmm, x):
    """(N, K) log pi_k + log N_M(x_n; mu_k, Sigma_k).

    One Cholesky factor per component, applied as its triangular inverse (a batched matmul: XLA's
    CPU triangular solve on the computed (K, N, D) tangent vectors was ~100x slower)."""
    d = M.tangent_dim
    u = jax.vmap(lambda m: jax.vmap(lambda p: _log(M, m, p))(x))(gmm.means)  # (K, N, D)
    chol = jnp.linalg.cholesky(gmm.covs)
    eye = jnp.eye(d, dtype=chol.dtype)
    chol_inv = jax.vmap(lambda c: solve_triangular(c, eye, lower=True))(chol)
    z = jnp.einsum("kij,knj->kni", chol_inv, u)  # (K, N, D)
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    ll = -0.5 * (jnp.sum(z * z, axis=-1) + log_det[:, None] + d * math.log(2.0 * math.pi))
    return floored_log(gmm.weights) + ll.T


@partial(jax.jit, static_argnums=0)
def _gmm_ll_jit(M, gmm, x):
    return jnp.sum(jax.nn.logsumexp(_joint_log(M, gmm, _normalize(M, x)), axis=1))


def _check_gmm(M, gmm, name="gmm"):
    if not isinstance(gmm, GMM):
        raise ValueError(f"{name}: expected a jaxtele.core.manifold.GMM, got {type(gmm).__name__}")
    means = _points(M, f"{name}.means", gmm.means, ("K",))
    k = means.shape[0]
    covs = _covs(M, f"{name}.covs", gmm.covs, (k,))
    if _validate.is_concrete(gmm.weights):
        _validate.array(f"{name}.weights", gmm.weights, (k,))
        _validate.probabilities(f"{name}.weights", gmm.weights)
    return GMM(*_common(gmm.weights, means, covs))


def gmm_log_likelihood(M: Manifold, gmm: GMM, x: ArrayLike) -> jax.Array:
    """sum_n log sum_k pi_k N_M(x_n; mu_k, Sigma_k). x: (N, P). Returns ()."""
    _is_manifold(M)
    gmm = _check_gmm(M, gmm)
    x = _points(M, "x", x, ("N",)).astype(gmm.means.dtype)
    return _gmm_ll_jit(M, gmm, x)


def _m_step(M, gmm, x, log_r, reg_abs, tol, max_iter):
    r = jnp.exp(log_r)  # (N, K)
    count = jnp.sum(r, axis=0)
    means, covs, _ = jax.vmap(lambda w, m0: _mean_core(M, x, w, m0, reg_abs, tol, max_iter), in_axes=(1, 0))(
        r, gmm.means
    )
    # A component no point is assigned to keeps its Gaussian rather than collapsing.
    alive = count > jnp.finfo(x.dtype).tiny
    weights = (count + _COUNT_FLOOR) / jnp.sum(count + _COUNT_FLOOR)
    return GMM(weights, jnp.where(alive[:, None], means, gmm.means), jnp.where(alive[:, None, None], covs, gmm.covs))


@partial(jax.jit, static_argnums=(0, 5))
def _em_step_jit(M, gmm, x, reg, tol, max_iter):
    joint = _joint_log(M, gmm, x)
    lse = jax.nn.logsumexp(joint, axis=1)
    new = _m_step(M, gmm, x, joint - lse[:, None], reg, tol, max_iter)
    return new, jnp.sum(lse)


def gmm_em_step(
    M: Manifold, gmm: GMM, x: ArrayLike, reg: float = 0.0, *, tol: float | None = None, max_iter: int = 50
) -> tuple[GMM, jax.Array]:
    """One EM iteration (E-step, then the M-step of ``fit_gmm``), as ``fit_gmm`` runs it.

    gmm: the current GMM; x: (N, P); reg: () >= 0 absolute, added to every covariance diagonal;
    tol / max_iter: of the per-component Karcher means. Returns (new gmm, loglik () of gmm)."""
    _is_manifold(M)
    gmm = _check_gmm(M, gmm)
    x = _points(M, "x", x, ("N",)).astype(gmm.means.dtype)
    if _validate.is_concrete(reg):
        _validate.positive_float("reg", reg, strict=False)
    max_iter = _validate.positive_int("max_iter", max_iter)
    tol = _default_tol(x.dtype) if tol is None else tol
    return _em_step_jit(M, gmm, x, jnp.asarray(reg, x.dtype), jnp.asarray(tol, x.dtype), max_iter)


def _initial_gmm(M, key, x, center, gcov, k, reg_abs):
    """k-means in the tangent space at the data's Karcher mean; every component starts with the
    global covariance (robust for small clusters; the first E-step sharpens it)."""
    t = jax.vmap(lambda p: _log(M, center, p))(x)
    centers, labels = kmeans(key, t, k, _KMEANS_ITERS)
    means = jax.vmap(lambda c: _exp(M, center, c))(centers)
    count = jnp.sum(jax.nn.one_hot(labels, k, dtype=x.dtype), axis=0) + 1.0
    covs = jnp.broadcast_to(gaussian.regularize(gcov, reg_abs), (k,) + gcov.shape)
    return GMM(count / jnp.sum(count), means, covs)


@partial(jax.jit, static_argnames=("M", "n_components", "n_iter", "n_restarts", "max_iter"))
def _fit_core(key, x, reg, em_tol, tol, *, M, n_components, n_iter, n_restarts, max_iter):
    n = x.shape[0]
    center, gcov, _ = _mean_core(M, x, jnp.ones((n,), x.dtype), x[0], jnp.zeros((), x.dtype), tol, max_iter)
    reg_abs = reg * jnp.maximum(jnp.trace(gcov) / M.tangent_dim, jnp.finfo(x.dtype).eps)

    def e_step(gmm):
        joint = _joint_log(M, gmm, x)
        lse = jax.nn.logsumexp(joint, axis=1)
        return joint - lse[:, None], jnp.sum(lse)

    spec = _em.EMModel(
        init=lambda k: _initial_gmm(M, k, x, center, gcov, n_components, reg_abs),
        e_step=e_step,
        m_step=lambda gmm, log_r: _m_step(M, gmm, x, log_r, reg_abs, tol, max_iter),
        log_likelihood=lambda gmm: jnp.sum(jax.nn.logsumexp(_joint_log(M, gmm, x), axis=1)),
    )
    result = _em.fit(spec, jax.random.split(key, n_restarts), n_iter, tol=em_tol)
    return result.params._replace(means=_canonical(M, result.params.means)), result.loglik, result.n_used


def fit_gmm(
    key: jax.Array,
    M: Manifold,
    x: ArrayLike,
    n_components: int,
    n_iter: int = 100,
    *,
    n_restarts: int = 4,
    reg: float = 1e-6,
    em_tol: float | None = 1e-6,
    tol: float | None = None,
    max_iter: int = 50,
) -> tuple[GMM, jax.Array, jax.Array]:
    """Fit a Riemannian GMM (eq 3) by EM: E-step responsibilities from eq 1, M-step a weighted MLE
    per component (Table I) started from its previous mean.

    key: jax.random key; M: the manifold; x: (N, P) points; n_components: K; n_iter: static bound
    on EM iterations; EM stops early once one iteration raises the total log-likelihood by at most
    em_tol * (|loglik| + 1) (the shared engine ``jaxtele.core._em.fit``: finite guard, early stop,
    vmapped restarts, best restart). n_restarts: vmapped restarts, each seeded by k-means++ in the tangent
    space at the data's Karcher mean; the restart with the highest final log-likelihood wins.
    reg: relative covariance regularisation (times the mean tangent variance of the data);
    tol / max_iter: of the inner Karcher means.

    Returns (gmm, loglik_per_iter (n_iter,), n_used ()): entry i of the curve is the log-likelihood
    of the parameters entering iteration i (constant after convergence), n_used the EM iterations
    that changed the model.
    """
    _is_manifold(M)
    x = _points(M, "x", x, ("N",))
    n_components = _validate.positive_int("n_components", n_components)
    n_iter = _validate.positive_int("n_iter", n_iter)
    n_restarts = _validate.positive_int("n_restarts", n_restarts)
    max_iter = _validate.positive_int("max_iter", max_iter)
    reg = _validate.positive_float("reg", reg)
    em_tol = _validate.positive_float("em_tol", em_tol, strict=False)
    if x.shape[0] < n_components:
        raise ValueError(f"x: expected at least n_components = {n_components} points, got {x.shape[0]}")
    tol = _default_tol(x.dtype) if tol is None else _validate.positive_float("tol", tol, strict=False)
    return _fit_core(
        key,
        x,
        jnp.asarray(reg, x.dtype),
        jnp.asarray(em_tol, x.dtype),
        jnp.asarray(tol, x.dtype),
        M=M,
        n_components=n_components,
        n_iter=n_iter,
        n_restarts=n_restarts,
        max_iter=max_iter,
    )
