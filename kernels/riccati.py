"""Riccati recursions: finite-horizon affine LQ backward pass, rollout, and the DARE.

Value function convention: V_t(x) = x' P_t x - 2 p_t' x + const for the problem

    minimise  sum_{t=0}^{H-1} [(x_t - r_t)' Q_t (x_t - r_t) + u_t' R u_t] + (x_H - r_H)' Q_H (x_H - r_H)
    subject to x_{t+1} = A x_t + B u_t,

whose optimal policy is u_t = -K_t x_t + k_t. With r = 0 this is the plain regulator (p = 0).
Each recursion comes sequential (lax.scan) and parallel-in-time (lax.associative_scan).
All functions work on one problem; batch with ``jax.vmap``. No Python-side validation here: the
public wrappers in ``jaxtele.core.lqr`` do that.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.linalg import cho_factor, cho_solve

from .small_linalg import cho_solve_unrolled

__all__ = ["lq_backward", "lq_backward_parallel", "rollout", "rollout_parallel", "dare_doubling", "lyapunov_doubling"]


def _sym(m):
    return 0.5 * (m + jnp.swapaxes(m, -1, -2))


# The largest m whose Cholesky solve is unrolled (OUR VALUE: m^3 / 6 terms stay small).
_UNROLL_M = 4


def _gains(A, B, R, P, p):
    # One Cholesky solve of S = R + B'PB with right-hand side [B'PA, B'p]: K and k together.
    n, m = B.shape
    S = _sym(R + B.T @ P @ B)
    rhs = jnp.concatenate([B.T @ P @ A, (B.T @ p)[:, None]], axis=1)
    if m <= _UNROLL_M:
        sol = cho_solve_unrolled(S, rhs)
    else:
        sol = cho_solve(cho_factor(S, lower=True), rhs)
    return sol[:, :n], sol[:, n]


def lq_backward(A, B, Q, r, R):
    """Affine Riccati recursion, backwards over a lax.scan.

    A: (n, n), B: (n, m), Q: (H+1, n, n) stage weights (Q[H] is the terminal weight),
    r: (H+1, n) stage references, R: (m, m) positive-definite.
    Returns K (H, m, n), k (H, m), P (H+1, n, n), p (H+1, n) with
    V_t(x) = x' P[t] x - 2 p[t]' x + const the optimal cost-to-go from time t.
    """
    q = jnp.einsum("tij,tj->ti", Q, r)

    def step(carry, inputs):
        P, p = carry
        Qt, qt = inputs
        K, k = _gains(A, B, R, P, p)
        Acl = A - B @ K
        # Joseph form keeps P positive semi-definite in float32 where Q + A'PA - A'PBK can drift.
        P_new = _sym(Qt + K.T @ R @ K + Acl.T @ P @ Acl)
        p_new = qt + Acl.T @ p
        return (P_new, p_new), (K, k, P_new, p_new)

    init = (_sym(Q[-1]), q[-1])
    _, (K, k, P, p) = lax.scan(step, init, (Q[:-1], q[:-1]), reverse=True)
    P = jnp.concatenate([P, init[0][None]], axis=0)
    p = jnp.concatenate([p, init[1][None]], axis=0)
    return K, k, P, p


def lq_backward_parallel(A, B, Q, r, R):
    """``lq_backward`` in O(log H) depth by lax.associative_scan (Sarkka & Garcia-Fernandez 2023).

    Same arguments and results. Each step t is an element (A_t, b_t, C_t, eta_t, J_t) of the
    conditional value function from x_t to x_{t+1}; their suffix combinations give J = P_t and
    eta = p_t. The gains then follow from P_{t+1}, p_{t+1} independently at every step.
    More work than the sequential pass (one n x n solve per combination); it wins only where the
    sequential scan's H dependent steps dominate (long horizons on an accelerator).
    """
    H = Q.shape[0] - 1
    n = A.shape[0]
    dtype = Q.dtype
    q = jnp.einsum("tij,tj->ti", Q, r)
    C = _sym(B @ cho_solve(cho_factor(_sym(R), lower=True), B.T))
    zero = jnp.zeros((1, n, n), dtype)
    elems = (
        jnp.concatenate([jnp.broadcast_to(A, (H, n, n)), zero]),  # A_t (the terminal element: 0)
        jnp.zeros((H + 1, n), dtype),  # b_t (no drift term)
        jnp.concatenate([jnp.broadcast_to(C, (H, n, n)), zero]),  # C_t = B R^-1 B'
        q,  # eta_t = Q_t r_t
        _sym(Q),  # J_t = Q_t
    )
    eye = jnp.eye(n, dtype=dtype)

    def combine(later, earlier):
        # reverse=True hands the already-combined later suffix first; the operator is earlier (x) later.
        Ai, bi, Ci, ei, Ji = earlier
        Aj, bj, Cj, ej, Jj = later
        mv = lambda X, v: (X @ v[..., None])[..., 0]
        Ai_t, Aj_t = jnp.swapaxes(Ai, -1, -2), jnp.swapaxes(Aj, -1, -2)
        U = jnp.linalg.solve(eye + Ci @ Jj, jnp.concatenate([Ai, (bi + mv(Ci, ej))[..., None], Ci], -1))
        V = jnp.linalg.solve(eye + Jj @ Ci, jnp.concatenate([Jj @ Ai, (ej - mv(Jj, bi))[..., None]], -1))
        return (
            Aj @ U[..., :n],  # A_j (I + C_i J_j)^-1 A_i
            mv(Aj, U[..., n]) + bj,  # A_j (I + C_i J_j)^-1 (b_i + C_i eta_j) + b_j
            _sym(Aj @ U[..., n + 1 :] @ Aj_t + Cj),  # A_j (I + C_i J_j)^-1 C_i A_j' + C_j
            mv(Ai_t, V[..., n]) + ei,  # A_i' (I + J_j C_i)^-1 (eta_j - J_j b_i) + eta_i
            _sym(Ai_t @ V[..., :n] + Ji),
        )  # A_i' (I + J_j C_i)^-1 J_j A_i + J_i

    _, _, _, p, P = lax.associative_scan(combine, elems, reverse=True)
    K, k = jax.vmap(lambda P1, p1: _gains(A, B, R, P1, p1))(P[1:], p[1:])
    return K, k, P, p


def rollout(A, B, K, k, x0):
    """Closed-loop rollout under u_t = -K_t x_t + k_t.

    A: (n, n), B: (n, m), K: (H, m, n), k: (H, m), x0: (n,). Returns states (H+1, n), controls (H, m).
    """

    def step(x, gains):
        Kt, kt = gains
        u = kt - Kt @ x
        x_next = A @ x + B @ u
        return x_next, (x_next, u)

    _, (xs, us) = lax.scan(step, x0, (K, k))
    return jnp.concatenate([x0[None], xs], axis=0), us


def rollout_parallel(A, B, K, k, x0):
    """``rollout`` by lax.associative_scan over the affine closed-loop maps x -> M_t x + g_t."""
    M = A - B @ K  # (H, n, n)
    g = jnp.einsum("ij,tj->ti", B, k)  # (H, n)

    def compose(first, second):
        M1, g1 = first
        M2, g2 = second
        return M2 @ M1, (M2 @ g1[..., None])[..., 0] + g2

    Mc, gc = lax.associative_scan(compose, (M, g))
    xs = jnp.einsum("tij,j->ti", Mc, x0) + gc
    states = jnp.concatenate([x0[None], xs], axis=0)
    controls = k - jnp.einsum("tij,tj->ti", K, states[:-1])
    return states, controls


def lyapunov_doubling(Acl, M, n_iter):
    """X = sum_{j>=0} (Acl')^j M Acl^j, the solution of X = Acl' X Acl + M, by squaring.

    After i iterations the first 2^i terms are summed; needs spectral radius of Acl < 1.
    Linear in M, so it transposes cleanly inside reverse-mode differentiation.
    """

    def step(carry, _):
        X, a = carry
        return (X + a.T @ X @ a, a @ a), None

    (X, _), _ = lax.scan(step, (M, Acl), None, length=n_iter)
    return _sym(X)


def _dare_primal(A, B, Q, R, n_iter):
    # Structure-preserving doubling (Chu, Fan, Lin 2005): H_i converges quadratically to P,
    # A_i to zero (for a stabilisable, detectable pair), so a fixed count is safe under jit.
    n = A.shape[0]
    eye = jnp.eye(n, dtype=A.dtype)
    G = _sym(B @ cho_solve(cho_factor(_sym(R), lower=True), B.T))

    def step(carry, _):
        Ai, Gi, Hi = carry
        W = eye + Gi @ Hi
        sol = jnp.linalg.solve(W, jnp.concatenate([Ai, Gi], axis=1))  # W^-1 [A_i, G_i]
        WA, WG = sol[:, :n], sol[:, n:]
        return (Ai @ WA, _sym(Gi + Ai @ WG @ Ai.T), _sym(Hi + Ai.T @ Hi @ WA)), None

    (_, _, P), _ = lax.scan(step, (A, G, _sym(Q)), None, length=n_iter)
    return P


def _dare_gain(A, B, R, P):
    S = _sym(R + B.T @ P @ B)
    return cho_solve(cho_factor(S, lower=True), B.T @ P @ A)


def dare_doubling(A, B, Q, R, n_iter=40):
    """Stabilising solution P of P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA.

    A: (n, n), B: (n, m), Q: (n, n) PSD, R: (m, m) PD; n_iter: static doubling steps (error after
    i steps ~ rho^(2^i), rho the closed-loop spectral radius). Differentiable: derivatives come from
    the implicit function theorem (a discrete Lyapunov equation in the closed loop), not from
    differentiating through the iterations.
    """
    return _dare(A, B, Q, R, n_iter)


@partial(jax.custom_jvp, nondiff_argnums=(4,))
def _dare(A, B, Q, R, n_iter):
    return _dare_primal(A, B, Q, R, n_iter)


@_dare.defjvp
def _dare_jvp(n_iter, primals, tangents):
    A, B, Q, R = primals
    dA, dB, dQ, dR = tangents
    P = _dare_primal(A, B, Q, R, n_iter)
    K = _dare_gain(A, B, R, P)
    Acl = A - B @ K
    # Envelope theorem on P = min_K Q + K'RK + (A-BK)'P(A-BK): the K-derivative vanishes, so
    # dP = Acl' dP Acl + M, a discrete Lyapunov equation in the (stable) closed loop.
    dAcl = dA - dB @ K
    M = _sym(dQ) + K.T @ _sym(dR) @ K + dAcl.T @ P @ Acl + Acl.T @ P @ dAcl
    return P, lyapunov_doubling(Acl, _sym(M), n_iter)
