"""Paper 002's shared control of the end-effector orientation: state (SSC) and haptic (HSC).

Both combine the operator's intention N_H(mu_H, Sigma_H) (eq 11) with the automation's
N_A(mu_A, Sigma_A) (eq 12), the GMR of the task model P(q | x) on R^3 x S^3 at the current
end-effector position (``automation``). Orientations are unit quaternions [w, x, y, z]; tangent
vectors and covariances use the S^3 coordinates of ``jaxtele.core.manifold`` (length = half the rotation
angle, body frame).

- SSC (Sec. III-B1): the commanded orientation is the product N_A N_H on S^3 (``ssc``), with the
  operator's confidence Sigma_H isotropic, diagonal or full (Fig. 3, ``operator_cov``).
- HSC (Sec. III-B2): an LQR in the tangent space of the interface orientation x_s with the cost of
  eq 13, sum (x_s - mu_A)' Sigma_A^-1 (x_s - mu_A) + u' R_H u, on the interface dynamics of eq 9
  (inertia M, damping C, state [e, e_dot], e = Log_{mu_A}(x_s) read at x_s), discretised by a
  zero-order hold at dt; the gain comes from ``jaxtele.core.lqr.dare``. With the standard gain K
  (u = -K x) the feedback is u_A = -K [e; e_dot] (``hsc_torque``): eq 14 writes it
  u_A = -L (mu_A - x_s), i.e. the paper's L (eq 10, u = L Log) is -K. R_H is the operator's
  confidence: a larger R_H gives a softer assistance. u_A is the generalised force conjugate to the
  S^3 coordinates; the body-frame torque is u_A / 2 (the rotation vector is twice the coordinate).
- The variant Gaussian (Sec. IV-C): a wide component N(origin, 10 I_6) at the task-frame origin with
  prior 0.5 (``add_variant``). Away from the demonstrations its responsibility wins, Sigma_A becomes
  wide: SSC then follows the operator and HSC's gain falls towards zero (fully compliant).

The simulator's shapes (``jaxtele.methods.arbitration`` / ``jaxtele.sim.trial``): ``orientation_assistant``
returns per-goal automation Gaussians, ``ssc_arbiter`` and ``hsc_arbiter`` are ``Arbiter(init,
update)`` pairs whose commands are poses (7,) [position, quaternion] (see their docstrings).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve, expm
from jax.typing import ArrayLike, DTypeLike

from jaxtele.core import _validate, lqr
from jaxtele.core import manifold as mf
from jaxtele.core.numerics import safe_norm
from jaxtele.methods.arbitration import Arbiter

__all__ = [
    "operator_cov",
    "identity_pose",
    "add_variant",
    "automation",
    "automation_in_frame",
    "ssc",
    "ssc_alpha",
    "hsc_system",
    "hsc_gain",
    "hsc_gain_isotropic",
    "hsc_torque",
    "fighting",
    "orientation_assistant",
    "SSCState",
    "ssc_arbiter",
    "HSCState",
    "hsc_arbiter",
    "PAPER_SIGMA_H",
    "PAPER_R_H",
    "PAPER_VARIANT_COV",
]

# Paper 002, Sec. IV-C
PAPER_SIGMA_H = (0.5, 0.5, 0.001)
PAPER_R_H = (75.0, 75.0, 150.0)
PAPER_VARIANT_COV = 10.0

_POS, _ROT = (0,), (1,)  # the parts of R3S3: position in, orientation out


def operator_cov(sigma: ArrayLike, dim: int = 3, *, name: str = "sigma") -> jax.Array:
    """The operator's confidence as a covariance (Fig. 3): sigma () -> sigma I (isotropic),
    (dim,) -> diag(sigma) (diagonal), (dim, dim) -> sigma itself (full, SPD). Returns (dim, dim).
    name: the caller's name of sigma, for the messages of a concrete bad value."""
    s = jnp.asarray(sigma)
    if _validate.is_concrete(sigma):
        a = np.asarray(sigma, dtype=np.float64)
        _validate.real_dtype(name, np.asarray(sigma).dtype)
        if a.ndim == 0:
            _validate.positive_float(name, float(a))
        elif a.shape == (dim,):
            _validate.array(name, a, (dim,))
            if np.any(a <= 0):
                raise ValueError(f"{name}: expected positive variances, got {a}")
        elif a.shape == (dim, dim):
            _validate.spd(name, a)
        else:
            raise ValueError(f"{name}: expected (), ({dim},) or ({dim}, {dim}), got shape {a.shape}")
    s = s.astype(jnp.result_type(s, float))
    if s.ndim == 0:
        return s * jnp.eye(dim, dtype=s.dtype)
    if s.ndim == 1:
        return jnp.diag(s)
    return s


def identity_pose(dtype: DTypeLike = jnp.float32) -> jax.Array:
    """The origin of R^3 x S^3: (7,) [0, 0, 0, 1, 0, 0, 0]."""
    return jnp.asarray([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], dtype)


def add_variant(
    gmm: mf.GMM, origin: ArrayLike | None = None, cov: ArrayLike = PAPER_VARIANT_COV, weight: ArrayLike = 0.5
) -> mf.GMM:
    """The task model with the variant Gaussian N(origin, cov I_6) appended (paper 002 Sec. IV-C).

    gmm: a ``jaxtele.core.manifold.GMM`` on R3S3 (K components); origin: (7,) pose (default the task-frame
    origin, ``identity_pose``); cov: () variance or (6, 6); weight: () the variant's prior (the skill
    components share 1 - weight in their own proportions; 0.5 with one skill Gaussian gives the
    paper's equal priors). Returns a GMM with K + 1 components, the variant last.
    """
    dtype = gmm.means.dtype
    origin = identity_pose(dtype) if origin is None else jnp.asarray(origin, dtype)
    c = jnp.asarray(cov, dtype)
    c = c * jnp.eye(6, dtype=dtype) if c.ndim == 0 else c
    if _validate.is_concrete(weight):
        w = float(weight)
        if not 0.0 < w < 1.0:
            raise ValueError(f"weight: expected a prior in (0, 1), got {weight!r}")
        _validate.spd("cov", np.asarray(c))
    w = jnp.asarray(weight, dtype)
    return mf.GMM(
        jnp.concatenate([gmm.weights * (1.0 - w), w[None]]),
        jnp.concatenate([gmm.means, origin[None]]),
        jnp.concatenate([gmm.covs, c[None]]),
    )


def automation(
    gmm: mf.GMM, position: ArrayLike, *, tol: float | None = None, max_iter: int = 50
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """N_A = P(q | x = position) by GMR on R3S3 (eq 4-7): gmm on R3S3, position (3,) in the model's
    frame. Returns (mu_A (4,), Sigma_A (3, 3), n_iter)."""
    return mf.gmr(mf.R3S3, gmm.weights, gmm.means, gmm.covs, position, _POS, _ROT, tol=tol, max_iter=max_iter)


def automation_in_frame(
    gmm: mf.GMM,
    frame_pos: ArrayLike,
    frame_quat: ArrayLike,
    position: ArrayLike,
    *,
    tol: float | None = None,
    max_iter: int = 50,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """N_A for a model learned in a task frame (the collimator's), at a world position.

    frame_pos (3,), frame_quat (4,): the task frame in the world; position: (3,) world. The position
    is moved into the frame, the GMR's orientation moved back (q_world = frame_quat q_frame); the
    covariance (body-frame coordinates) is unchanged by the frame rotation. Returns as ``automation``.
    """
    frame_quat = jnp.asarray(frame_quat)
    frame_quat = frame_quat / safe_norm(frame_quat)
    p = jnp.concatenate([jnp.zeros((1,), frame_quat.dtype), jnp.asarray(position) - jnp.asarray(frame_pos)])
    local = mf.quat_mul(mf.quat_mul(mf.quat_conj(frame_quat), p), frame_quat)[1:]
    q, cov, it = automation(gmm, local, tol=tol, max_iter=max_iter)
    return mf.quat_mul(frame_quat, q), cov, it


def ssc(
    mean_a: ArrayLike,
    cov_a: ArrayLike,
    mean_h: ArrayLike,
    cov_h: ArrayLike,
    *,
    tol: float | None = None,
    max_iter: int = 50,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """State shared control (Sec. III-B1): N_d = N_A N_H on S^3 (Table I product).

    mean_a, mean_h: (4,) quaternions; cov_a, cov_h: (3, 3) in their own tangent spaces.
    Returns (q_d (4,), Sigma_d (3, 3), n_iter). With equal covariances q_d is the geodesic midpoint.
    """
    means = jnp.stack([jnp.asarray(mean_a), jnp.asarray(mean_h)])
    covs = jnp.stack([jnp.asarray(cov_a), jnp.asarray(cov_h)])
    return mf.product(mf.S3, means, covs, tol=tol, max_iter=max_iter)


def ssc_alpha(q_d: ArrayLike, cov_d: ArrayLike, mean_h: ArrayLike, cov_h: ArrayLike) -> jax.Array:
    """The automation's share of the SSC product, 1 - tr(Sigma_d Lambda_H) / 3 in [0, 1] (Lambda_H
    transported to q_d): 0 when the operator's command passes unchanged, 1 when the automation's
    does; with isotropic covariances it is the weight of mu_A in the product. () summary only.
    q_d, mean_h: (4,) quaternions; cov_d: (3, 3); cov_h: (3, 3) positive-definite. Concrete
    inputs are validated (ValueError naming the argument)."""
    if _validate.is_concrete(q_d, cov_d, mean_h, cov_h):
        for name, q in (("q_d", q_d), ("mean_h", mean_h)):
            _validate.array(name, q, (4,))
        _validate.array("cov_d", cov_d, (3, 3))
        _validate.spd("cov_h", _validate.array("cov_h", cov_h, (3, 3)))
    A = mf.transport_matrix(mf.S3, mean_h, q_d)
    cov_h = jnp.asarray(cov_h)
    lam_h = A @ cho_solve((jnp.linalg.cholesky(cov_h), True), jnp.eye(3, dtype=cov_h.dtype)) @ A.T
    return jnp.clip(1.0 - jnp.trace(cov_d @ lam_h) / 3.0, 0.0, 1.0)


# ----------------------------------------------------------------------------- HSC


def _check_weights(name: str, x, dim: int, expected: str, *, strict: bool = True) -> None:
    """A concrete weight of ``_matrix``'s forms: () or (dim,) entries > 0 (>= 0 unless strict),
    or a (dim, dim) matrix, SPD when strict; ValueError naming ``name`` and ``expected``."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < 2:
        low = np.broadcast_to(a, (dim,))
        if np.any(low <= 0 if strict else low < 0):
            raise ValueError(f"{name}: expected {expected}, got {a}")
    elif strict:
        _validate.spd(name, a)


def _matrix(x, dim, dtype):
    x = jnp.asarray(x, dtype)
    if x.ndim == 0:
        return x * jnp.eye(dim, dtype=dtype)
    if x.ndim == 1:
        return jnp.diag(x)
    return x


def hsc_system(inertia: ArrayLike, damping: ArrayLike, dt: ArrayLike, dim: int = 3) -> tuple[jax.Array, jax.Array]:
    """Eq 9 discretised by a zero-order hold at dt: state [e, e_dot] (2 dim,), control u (dim,).

    inertia M and damping C: () , (dim,) (diagonal) or (dim, dim), M positive-definite, C PSD;
    dt: () > 0. Continuous A_c = [[0, I], [0, -M^-1 C]], B_c = [[0], [M^-1]]. Returns A (2 dim, 2 dim),
    B (2 dim, dim).
    """
    if _validate.is_concrete(inertia, damping, dt):
        _validate.positive_float("dt", dt)
        _check_weights("inertia", inertia, dim, "positive values")
        _check_weights("damping", damping, dim, "non-negative values", strict=False)
    inertia, damping, dt = jnp.asarray(inertia), jnp.asarray(damping), jnp.asarray(dt)
    dtype = jnp.result_type(inertia, damping, dt, float)
    return _hsc_system(_matrix(inertia, dim, dtype), _matrix(damping, dim, dtype), jnp.asarray(dt, dtype))


@jax.jit
def _hsc_system(M, C, dt):
    d = M.shape[0]
    m_inv = cho_solve((jnp.linalg.cholesky(M), True), jnp.eye(d, dtype=M.dtype))
    z = jnp.zeros((d, d), M.dtype)
    ac = jnp.block([[z, jnp.eye(d, dtype=M.dtype)], [z, -m_inv @ C]])
    bc = jnp.concatenate([z, m_inv], axis=0)
    aug = jnp.zeros((3 * d, 3 * d), M.dtype).at[: 2 * d, : 2 * d].set(ac).at[: 2 * d, 2 * d :].set(bc)
    e = expm(aug * dt)
    return e[: 2 * d, : 2 * d], e[: 2 * d, 2 * d :]


def hsc_gain(cov_a: ArrayLike, r_h: ArrayLike, A: ArrayLike, B: ArrayLike, *, n_iter: int = 40) -> jax.Array:
    """The LQR gain of eq 13 on the system (A, B) of ``hsc_system``: state cost
    Q = blockdiag(Sigma_A^-1, 0), control cost R_H; P = lqr.dare(A, B, Q, R_H) and
    K = (R_H + B'PB)^-1 B'PA, so that u = -K [e; e_dot] minimises the cost.

    cov_a: (d, d) SPD; r_h: () , (d,) or (d, d) PD; A: (2d, 2d), B: (2d, d). Returns K (d, 2d).
    """
    cov_a = jnp.asarray(cov_a)
    d = cov_a.shape[-1]
    if _validate.is_concrete(cov_a, r_h):
        _validate.spd("cov_a", cov_a)
        _check_weights("r_h", r_h, d, "positive control costs")
        _validate.array("A", A, (2 * d, 2 * d))
        _validate.array("B", B, (2 * d, d))
    r_h, A, B = jnp.asarray(r_h), jnp.asarray(A), jnp.asarray(B)
    dtype = jnp.result_type(cov_a, r_h, A, B, float)
    return _hsc_gain(
        cov_a.astype(dtype),
        _matrix(r_h, d, dtype),
        A.astype(dtype),
        B.astype(dtype),
        _validate.positive_int("n_iter", n_iter),
    )


@partial(jax.jit, static_argnums=4)
def _hsc_gain(cov_a, R, A, B, n_iter):
    d = cov_a.shape[0]
    prec = cho_solve((jnp.linalg.cholesky(cov_a), True), jnp.eye(d, dtype=cov_a.dtype))
    Q = jnp.zeros((2 * d, 2 * d), cov_a.dtype).at[:d, :d].set(0.5 * (prec + prec.T))
    P = lqr.dare(A, B, Q, R, n_iter)
    H = R + B.T @ P @ B
    return cho_solve((jnp.linalg.cholesky(0.5 * (H + H.T)), True), B.T @ P @ A)


def hsc_gain_isotropic(
    cov_a: ArrayLike, r_h: ArrayLike, A: ArrayLike, B: ArrayLike, *, n_iter: int = 16, smooth: bool = False
) -> jax.Array:
    """``hsc_gain`` for an isotropic interface and a diagonal R_H, without a 6 x 6 Riccati solve.

    With A = a (x) I_3, B = b (x) I_3 (``hsc_system`` of scalar inertia and damping) and R_H =
    diag(r), the whitened error e~ = R_H^1/2 e and control u~ = R_H^1/2 u see the same dynamics and
    the costs e~' R^-1/2 Sigma_A^-1 R^-1/2 e~ + |u~|^2; in the eigenvectors V of that matrix
    (eigenvalues lambda_i) the problem splits into three 2-state LQRs (state cost diag(lambda_i, 0),
    control cost 1), each solved by structure-preserving doubling with explicit 2 x 2 inverses.
    Then K = [R^-1/2 V diag(kp) V' R^1/2, R^-1/2 V diag(kd) V' R^1/2]. The same K as ``hsc_gain``
    (see the tests) at a fraction of its cost inside a closed loop.

    cov_a: (3, 3) SPD; r_h: (3,) positive (the diagonal of R_H); A: (6, 6), B: (6, 3) isotropic
    (checked when concrete); n_iter: doubling steps (quadratic convergence; the slow mode of a
    wide Sigma_A on a well damped interface needs the most: with Sigma_A = 20 I and a damping /
    inertia ratio of 40 /s, 12 steps leave K more than 1 % off and 16 converge, see the tests). Returns K
    (3, 6).

    smooth: for gradients. The derivative of ``eigh``'s eigenvectors divides by the eigenvalue gaps
    (NaN where two coincide, e.g. the variant's 10 I with R_H = diag(75, 75, 150)); with smooth=True
    the two matrix functions V diag(kp) V', V diag(kd) V' of the whitened precision are
    differentiated instead by the Daleckii-Krein formula, V (D o (V' dW V)) V' with the divided
    differences D_ij = (k_i - k_j) / (lambda_i - lambda_j), and the mean of the two eigenvalues'
    derivatives dk/dlambda where |lambda_i - lambda_j| <= 1e-3 max |lambda| (finite everywhere,
    exact at ties). The value is the same K to rounding (smooth=False is kept bit for bit for the
    results already computed with it).
    """
    cov_a, r_h, A, B = jnp.asarray(cov_a), jnp.asarray(r_h), jnp.asarray(A), jnp.asarray(B)
    if _validate.is_concrete(cov_a, r_h, A, B):
        _validate.spd("cov_a", cov_a)
        _validate.array("r_h", r_h, (3,))
        if np.any(np.asarray(r_h) <= 0):
            raise ValueError(f"r_h: expected positive control costs, got {np.asarray(r_h)}")
        _validate.array("A", A, (6, 6))
        _validate.array("B", B, (6, 3))
        a, b = np.asarray(A, np.float64), np.asarray(B, np.float64)
        iso_a = np.kron(a[::3, ::3], np.eye(3))
        iso_b = np.kron(b[::3, :1], np.eye(3))
        if not (np.allclose(a, iso_a, atol=1e-12) and np.allclose(b, iso_b, atol=1e-12)):
            raise ValueError("A, B: expected an isotropic interface (hsc_system of scalar inertia and damping)")
    dtype = jnp.result_type(cov_a, r_h, A, B, float)
    core = _hsc_gain_iso_smooth if smooth else _hsc_gain_iso
    return core(
        cov_a.astype(dtype),
        r_h.astype(dtype),
        A.astype(dtype),
        B.astype(dtype),
        _validate.positive_int("n_iter", n_iter),
    )


def _inv2(m):
    det = m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
    adj = jnp.stack([jnp.stack([m[..., 1, 1], -m[..., 0, 1]], -1), jnp.stack([-m[..., 1, 0], m[..., 0, 0]], -1)], -2)
    return adj / det[..., None, None]


@partial(jax.jit, static_argnums=4)
def _hsc_gain_iso(cov_a, r_h, A, B, n_iter):
    a = A[::3, ::3]  # (2, 2)
    b = B[::3, :1]  # (2, 1)
    s = jnp.sqrt(r_h)
    prec = cho_solve((jnp.linalg.cholesky(cov_a), True), jnp.eye(3, dtype=cov_a.dtype))
    w = prec / (s[:, None] * s[None, :])
    lam, vec = jnp.linalg.eigh(0.5 * (w + w.T))
    kp, kd = _iso_lqr(lam, a, b, n_iter)
    left, right = vec / s[:, None], vec.T * s[None, :]
    return jnp.concatenate([left @ (kp[:, None] * right), left @ (kd[:, None] * right)], axis=1)


def _iso_lqr(lam, a, b, n_iter):
    """(kp (n,), kd (n,)): the gains of n 2-state LQRs x+ = a x + b u, state cost diag(lam_i, 0),
    control cost 1 (structure-preserving doubling; ``_hsc_gain_iso``'s core); elementwise in lam (n,)."""
    n = lam.shape[0]
    eye = jnp.eye(2, dtype=lam.dtype)
    Ak = jnp.broadcast_to(a, (n, 2, 2))
    Gk = jnp.broadcast_to(b @ b.T, (n, 2, 2))
    Hk = jnp.zeros((n, 2, 2), lam.dtype).at[:, 0, 0].set(lam)

    def step(c, _):
        Ak, Gk, Hk = c
        W = _inv2(eye + Gk @ Hk)
        At = jnp.swapaxes(Ak, -1, -2)
        return (Ak @ W @ Ak, Gk + Ak @ W @ Gk @ At, Hk + At @ Hk @ W @ Ak), None

    (_, _, P), _ = jax.lax.scan(step, (Ak, Gk, Hk), None, length=n_iter)
    bt = jnp.broadcast_to(b.T, (n, 1, 2))
    k = (bt @ P @ a) / (1.0 + bt @ P @ b)
    return k[:, 0, 0], k[:, 0, 1]


_TIE = 1e-3  # relative eigenvalue gap below which the divided difference is the mean derivative


@partial(jax.custom_jvp, nondiff_argnums=(3,))
def _spectral_gains(w, a, b, n_iter):
    """(Fp (3, 3), Fd (3, 3)) = V diag(kp(lambda)) V', V diag(kd(lambda)) V' for the symmetric w = V
    diag(lambda) V' (``_iso_lqr``'s gains as matrix functions of w)."""
    lam, vec = jnp.linalg.eigh(0.5 * (w + w.T))
    kp, kd = _iso_lqr(lam, a, b, n_iter)
    return (vec * kp) @ vec.T, (vec * kd) @ vec.T


@_spectral_gains.defjvp
def _spectral_gains_jvp(n_iter, primals, tangents):
    w, a, b = primals
    dw, da, db = tangents
    lam, vec = jnp.linalg.eigh(0.5 * (w + w.T))
    gains = lambda l, a_, b_: _iso_lqr(l, a_, b_, n_iter)
    (kp, kd), (dkp, dkd) = jax.jvp(gains, (lam, a, b), (jnp.zeros_like(lam), da, db))
    _, (kp1, kd1) = jax.jvp(lambda l: gains(l, a, b), (lam,), (jnp.ones_like(lam),))  # dk_i / dlambda_i
    gap = lam[:, None] - lam[None, :]
    tie = jnp.abs(gap) <= _TIE * jnp.max(jnp.abs(lam))
    safe_gap = jnp.where(tie, 1.0, gap)
    dwv = vec.T @ (0.5 * (dw + dw.T)) @ vec

    def tangent(k, k1, dk):
        dd = jnp.where(tie, 0.5 * (k1[:, None] + k1[None, :]), (k[:, None] - k[None, :]) / safe_gap)
        return vec @ (dd * dwv + jnp.diag(dk)) @ vec.T

    out = ((vec * kp) @ vec.T, (vec * kd) @ vec.T)
    return out, (tangent(kp, kp1, dkp), tangent(kd, kd1, dkd))


@partial(jax.jit, static_argnums=4)
def _hsc_gain_iso_smooth(cov_a, r_h, A, B, n_iter):
    s = jnp.sqrt(r_h)
    prec = cho_solve((jnp.linalg.cholesky(cov_a), True), jnp.eye(3, dtype=cov_a.dtype))
    fp, fd = _spectral_gains(prec / (s[:, None] * s[None, :]), A[::3, ::3], B[::3, :1], n_iter)
    scale = s[None, :] / s[:, None]  # R^-1/2 F R^1/2
    return jnp.concatenate([fp * scale, fd * scale], axis=1)


def hsc_torque(K: ArrayLike, mean_a: ArrayLike, q_s: ArrayLike, omega_s: ArrayLike | None = None) -> jax.Array:
    """Eq 14: u_A = -K [e; e_dot] with e = -Log_{q_s}(mu_A) (the interface's error from mu_A, read
    at q_s) and e_dot = omega_s (the interface's velocity in the same coordinates, default 0).

    K: (3, 6); mean_a, q_s: (4,); omega_s: (3,). Returns u_A (3,) (body-frame torque u_A / 2)."""
    q_s = jnp.asarray(q_s)
    e = -mf.log(mf.S3, q_s, mean_a)
    w = jnp.zeros_like(e) if omega_s is None else jnp.asarray(omega_s, e.dtype)
    return -K @ jnp.concatenate([e, w])


def fighting(torques: ArrayLike, velocities: ArrayLike, dt: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """How much the operator fights the haptic assistance: the work done against it,
    sum_t max(0, -u_t . v_t) dt, and the integral sum_t |u_t| dt over the steps where the operator
    moves against it (u_t . v_t < 0). torques, velocities: (T, 3) in the same coordinates; dt: ().
    Returns (work (), impulse ())."""
    power = jnp.sum(torques * velocities, axis=-1)
    against = power < 0
    work = jnp.sum(jnp.where(against, -power, 0.0)) * dt
    impulse = jnp.sum(jnp.where(against, safe_norm(torques), 0.0)) * dt
    return work, impulse


# ----------------------------------------------------------------------------- simulator shapes


def orientation_assistant(gmm: mf.GMM, frame: Callable) -> Callable:
    """assistant(sample, operator_cmd, ee (3,)) -> manifold.Gaussian(mean (G, 4), cov (G, 3, 3)).

    frame(sample) -> (frame_pos (G, 3), frame_quat (G, 4)): the task frame of every candidate goal
    in the world (the collimator at its location: G = 1). Each goal's N_A is
    ``automation_in_frame`` at the end-effector position ee."""

    def assistant(sample, operator_cmd, ee):
        pos, quat = frame(sample)
        q, cov, _ = jax.vmap(lambda p, r: automation_in_frame(gmm, p, r, ee))(pos, quat)
        return mf.Gaussian(q, cov)

    return assistant


class SSCState(NamedTuple):
    n_iter: jax.Array  # () Gauss-Newton steps of the last product


def _pick(belief, assist: mf.Gaussian):
    g = jnp.argmax(belief.probs)
    return assist.mean[g], assist.cov[g]


def ssc_arbiter(sigma_h: ArrayLike = PAPER_SIGMA_H, *, tol: float | None = None, max_iter: int = 50) -> Arbiter:
    """SSC as an Arbiter: update(state, belief, operator_cmd (7,) [pos, quat], assist, position=None)
    -> (state, command (7,), alpha ()).

    assist: the ``orientation_assistant`` output for the G goals; the most probable goal's N_A is
    multiplied with N_H(operator quat, operator_cov(sigma_h)); the command keeps the operator's
    position and takes the product's orientation; alpha is ``ssc_alpha``. sigma_h as
    ``operator_cov``'s sigma; tol None or > 0; max_iter int >= 1 (ValueError naming the argument)."""
    cov_h = operator_cov(sigma_h, name="sigma_h")
    if tol is not None:
        _validate.number("tol", tol, 0.0, open_low=True)
    max_iter = _validate.positive_int("max_iter", max_iter)

    def init(operator_cmd):
        return SSCState(jnp.zeros((), jnp.int32))

    def update(state, belief, operator_cmd, assist, position=None):
        mu_a, cov_a = _pick(belief, assist)
        q_h = operator_cmd[3:]
        ch = cov_h.astype(cov_a.dtype)
        q_d, cov_d, it = ssc(mu_a, cov_a, q_h, ch, tol=tol, max_iter=max_iter)
        command = jnp.concatenate([operator_cmd[:3], q_d.astype(operator_cmd.dtype)])
        return SSCState(it), command, ssc_alpha(q_d, cov_d, q_h, ch).astype(operator_cmd.dtype)

    return Arbiter(init, update)


class HSCState(NamedTuple):
    last_quat: jax.Array  # (4,) the interface orientation at the previous update
    started: jax.Array  # () bool
    torque: jax.Array  # (3,) u_A of the last update (S^3 coordinates at the interface)
    velocity: jax.Array  # (3,) the interface velocity estimate used for it


def hsc_arbiter(r_h: ArrayLike = PAPER_R_H, *, inertia: ArrayLike, damping: ArrayLike, dt: float) -> Arbiter:
    """HSC as an Arbiter: update(state, belief, operator_cmd (7,) [pos, quat], assist, position=None)
    -> (state, command (7,), alpha ()).

    The command is the interface pose itself (operator_cmd: HSC mixes at the interface, not after
    it); the assistance is ``state.torque``, u_A of eq 14 for the most probable goal's N_A, with the
    gain of ``hsc_gain`` on ``hsc_system(inertia, damping, dt)`` recomputed from Sigma_A at every
    update, and the interface velocity estimated as -Log_{q_now}(q_prev) / dt. The caller applies the
    torque to the operator's hand (the simulated operator decides whether to yield). alpha is 0:
    the command is never blended. r_h: (), (3,) or (3, 3) positive as ``operator_cov``'s sigma
    (ValueError naming the argument)."""
    r = operator_cov(r_h, name="r_h")
    A, B = hsc_system(inertia, damping, dt)
    r = r.astype(A.dtype)

    def init(operator_cmd):
        operator_cmd = jnp.asarray(operator_cmd)
        z = jnp.zeros((3,), operator_cmd.dtype)
        return HSCState(operator_cmd[3:], jnp.array(False), z, z)

    def update(state, belief, operator_cmd, assist, position=None):
        mu_a, cov_a = _pick(belief, assist)
        q_s = operator_cmd[3:]
        vel = jnp.where(state.started, -mf.log(mf.S3, q_s, state.last_quat) / dt, 0.0)
        K = hsc_gain(cov_a, r.astype(cov_a.dtype), A.astype(cov_a.dtype), B.astype(cov_a.dtype))
        u = hsc_torque(K, mu_a, q_s, vel).astype(operator_cmd.dtype)
        return (
            HSCState(q_s, jnp.array(True), u, vel.astype(operator_cmd.dtype)),
            operator_cmd,
            jnp.zeros((), operator_cmd.dtype),
        )

    return Arbiter(init, update)
