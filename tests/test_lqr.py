"""LQR: Riccati recursion, DARE, integrators and Gaussian-reference tracking vs float64 NumPy/SciPy."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

from jaxtele.core import lqr

N, M, T = 4, 2, 6  # one state/control/horizon size for most tests, so each function compiles once


def _system(seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N, N)) * 0.6 + np.eye(N) * 0.5  # typically open-loop unstable
    B = rng.normal(size=(N, M))
    L = rng.normal(size=(N, N))
    Q = L @ L.T / N + 0.1 * np.eye(N)
    Lr = rng.normal(size=(M, M))
    R = Lr @ Lr.T / M + 0.5 * np.eye(M)
    return A, B, Q, R


def _np_riccati(A, B, Qs, R, Qf):
    """Textbook backward recursion in float64: P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA."""
    H = len(Qs)
    P = [None] * (H + 1)
    K = [None] * H
    P[H] = Qf
    for t in reversed(range(H)):
        S = R + B.T @ P[t + 1] @ B
        K[t] = np.linalg.solve(S, B.T @ P[t + 1] @ A)
        P[t] = Qs[t] + A.T @ P[t + 1] @ A - A.T @ P[t + 1] @ B @ K[t]
    return np.array(K), np.array(P)


def _stacked(A, B, x0, H):
    """x = Sx x0 + Su u for all states x_0..x_H stacked, u_0..u_{H-1} stacked."""
    n, m = B.shape
    Sx = np.zeros(((H + 1) * n, n))
    Su = np.zeros(((H + 1) * n, H * m))
    for t in range(H + 1):
        Sx[t * n : (t + 1) * n] = np.linalg.matrix_power(A, t)
        for s in range(t):
            Su[t * n : (t + 1) * n, s * m : (s + 1) * m] = np.linalg.matrix_power(A, t - 1 - s) @ B
    return Sx, Su


def _brute_force(A, B, x0, Qbig, rbig, R, H):
    """Minimise (x - r)' Qbig (x - r) + sum_t u_t' R u_t over the stacked controls, densely."""
    Sx, Su = _stacked(A, B, x0, H)
    Rbig = np.kron(np.eye(H), R)
    u = np.linalg.solve(Su.T @ Qbig @ Su + Rbig, Su.T @ Qbig @ (rbig - Sx @ x0))
    x = Sx @ x0 + Su @ u
    cost = (x - rbig) @ Qbig @ (x - rbig) + u @ Rbig @ u
    return u.reshape(H, -1), x.reshape(H + 1, -1), cost


# ----------------------------------------------------------------------------- riccati


def test_riccati_matches_numpy_recursion():
    A, B, Q, R = _system(0)
    Qf = 2.0 * Q
    K, P = lqr.riccati(A, B, Q, R, Qf, T)
    K_ref, P_ref = _np_riccati(A, B, [Q] * T, R, Qf)
    assert K.shape == (T, M, N) and P.shape == (T + 1, N, N)
    np.testing.assert_allclose(K, K_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P[T], Qf)


@pytest.mark.parametrize("m", [1, 4, 5])
def test_riccati_gain_solve_each_control_size(m):
    """m <= 4 solves R + B'PB by an unrolled Cholesky, larger m by the library's: both equal the
    float64 recursion."""
    rng = np.random.default_rng(m)
    n = 6
    A = rng.normal(size=(n, n)) * 0.4 + np.eye(n) * 0.6
    B = rng.normal(size=(n, m))
    L = rng.normal(size=(n, n))
    Q = L @ L.T / n + 0.1 * np.eye(n)
    Lr = rng.normal(size=(m, m))
    R = Lr @ Lr.T / m + 0.5 * np.eye(m)
    K, P = lqr.riccati(A, B, Q, R, Q, 5)
    K_ref, P_ref = _np_riccati(A, B, [Q] * 5, R, Q)
    np.testing.assert_allclose(K, K_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-9)


def test_riccati_time_varying_q():
    A, B, Q, R = _system(1)
    Qs = np.stack([Q * (1.0 + t) for t in range(T)])
    K, P = lqr.riccati(A, B, Qs, R, Q, T)
    K_ref, P_ref = _np_riccati(A, B, list(Qs), R, Q)
    np.testing.assert_allclose(K, K_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-9)


def test_riccati_vs_stacked_least_squares():
    A, B, Q, R = _system(2)
    Qf = 3.0 * Q
    x0 = np.array([1.0, -0.5, 0.3, 2.0])
    K, P = lqr.riccati(A, B, Q, R, Qf, T)
    xs, us = [x0], []
    for t in range(T):
        us.append(-np.asarray(K[t]) @ xs[-1])
        xs.append(A @ xs[-1] + B @ us[-1])
    Qbig = sla.block_diag(*([Q] * T + [Qf]))
    u_bf, x_bf, cost_bf = _brute_force(A, B, x0, Qbig, np.zeros((T + 1) * N), R, T)
    np.testing.assert_allclose(np.array(us), u_bf, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(np.array(xs), x_bf, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(x0 @ P[0] @ x0, cost_bf, rtol=1e-9)


def test_long_horizon_riccati_reaches_dare():
    A, B, Q, R = _system(3)
    P_inf = sla.solve_discrete_are(A, B, Q, R)
    _, P = lqr.riccati(A, B, Q, R, np.zeros((N, N)), 200)
    np.testing.assert_allclose(P[0], P_inf, rtol=1e-8, atol=1e-8)


# ----------------------------------------------------------------------------- dare


@pytest.mark.parametrize("seed", [0, 4])
def test_dare_matches_scipy(seed):
    A, B, Q, R = _system(seed)
    np.testing.assert_allclose(lqr.dare(A, B, Q, R), sla.solve_discrete_are(A, B, Q, R), rtol=1e-9, atol=1e-9)


def test_dare_integrator_position_only_weight():
    # Marginally stable A, PSD Q (position only): detectable, so the stabilising solution exists.
    A, B = (np.asarray(a) for a in lqr.integrator(2, 2, 0.05))
    Q = np.diag([1.0, 1.0, 0.0, 0.0])
    R = 1e-2 * np.eye(2)
    np.testing.assert_allclose(lqr.dare(A, B, Q, R), sla.solve_discrete_are(A, B, Q, R), rtol=1e-8, atol=1e-9)


def test_dare_gradient_vs_finite_differences():
    A, B, Q, R = _system(0)
    W = np.random.default_rng(5).normal(size=(N, N))

    def f_np(A_, R_):
        return np.sum(W * sla.solve_discrete_are(A_, B, Q, R_))

    f = jax.jit(lambda A_, R_: jnp.sum(W * lqr.dare(A_, B, Q, R_)))
    gA, gR = jax.grad(f, argnums=(0, 1))(jnp.asarray(A), jnp.asarray(R))
    eps = 1e-6
    for i, j in [(0, 0), (1, 3), (2, 1)]:
        E = np.zeros((N, N))
        E[i, j] = eps
        fd = (f_np(A + E, R) - f_np(A - E, R)) / (2 * eps)
        np.testing.assert_allclose(gA[i, j], fd, rtol=1e-5, atol=1e-6)
    E = np.zeros((M, M))
    E[0, 1] = E[1, 0] = eps  # symmetric perturbation: R stays symmetric
    fd = (f_np(A, R + E) - f_np(A, R - E)) / (2 * eps)
    np.testing.assert_allclose(gR[0, 1] + gR[1, 0], fd, rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- integrator


@pytest.mark.parametrize("order", [1, 2, 3])
def test_integrator_exact_discretisation(order):
    dim, dt = 2, 0.07
    A, B = lqr.integrator(dim, order, dt)
    n = order * dim
    Ac = np.zeros((n, n))
    Bc = np.zeros((n, dim))
    for i in range(order - 1):
        Ac[i * dim : (i + 1) * dim, (i + 1) * dim : (i + 2) * dim] = np.eye(dim)
    Bc[(order - 1) * dim :] = np.eye(dim)
    # Zero-order hold via the exponential of the augmented generator [[Ac, Bc], [0, 0]].
    aug = np.zeros((n + dim, n + dim))
    aug[:n, :n], aug[:n, n:] = Ac, Bc
    E = sla.expm(aug * dt)
    assert A.shape == (n, n) and B.shape == (n, dim)
    np.testing.assert_allclose(A, E[:n, :n], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(B, E[:n, n:], rtol=1e-12, atol=1e-14)


# ----------------------------------------------------------------------------- tracking


def _track_problem(seed=0):
    rng = np.random.default_rng(seed)
    A, B, _, R = _system(seed)
    x_ref = rng.normal(size=(T, N))
    L = rng.normal(size=(T, N, N))
    Q = np.einsum("tij,tkj->tik", L, L) / N
    Q[:, :, -1] = Q[:, -1, :] = 0.0  # PSD, singular: one state unweighted
    x0 = rng.normal(size=N)
    return A, B, x_ref, Q, R, x0


def test_track_vs_stacked_least_squares():
    A, B, x_ref, Q, R, x0 = _track_problem(0)
    tr = lqr.track(A, B, x_ref, Q, R, x0)
    Qbig = sla.block_diag(np.zeros((N, N)), *Q)  # x0 is not charged; x_{t+1} targets x_ref[t]
    rbig = np.concatenate([np.zeros(N), x_ref.ravel()])
    u_bf, x_bf, cost_bf = _brute_force(A, B, x0, Qbig, rbig, R, T)
    assert tr.gains.shape == (T, M, N) and tr.feedforward.shape == (T, M)
    assert tr.states.shape == (T + 1, N) and tr.controls.shape == (T, M)
    assert tr.P.shape == (T + 1, N, N) and tr.p.shape == (T + 1, N)
    np.testing.assert_allclose(tr.controls, u_bf, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(tr.states, x_bf, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(tr.cost, cost_bf, rtol=1e-9)
    # The policy is affine state feedback: u_t = -K_t x_t + k_t along the rollout.
    u_pol = np.einsum("tij,tj->ti", -np.asarray(tr.gains), np.asarray(tr.states[:-1])) + tr.feedforward
    np.testing.assert_allclose(u_pol, tr.controls, rtol=1e-12, atol=1e-12)


def test_track_with_zero_reference_is_riccati():
    A, B, _, Q, R, x0 = _track_problem(1)
    Qc = Q[0]
    tr = lqr.track(A, B, np.zeros((T, N)), Qc, R, x0)
    K, P = lqr.riccati(A, B, np.concatenate([np.zeros((1, N, N)), np.broadcast_to(Qc, (T - 1, N, N))]), R, Qc, T)
    np.testing.assert_allclose(tr.gains, K, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(tr.P, P, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(tr.feedforward, 0.0, atol=1e-12)


_cost_x0 = jax.jit(jax.value_and_grad(lambda A, B, r, Q, R, x0: lqr.track(A, B, r, Q, R, x0).cost, argnums=5))


def test_track_cost_gradient_wrt_x0():
    A, B, x_ref, Q, R, x0 = _track_problem(2)
    cost, g = _cost_x0(A, B, x_ref, Q, R, x0)
    tr = lqr.track(A, B, x_ref, Q, R, x0)
    # V_0(x) = x'P0 x - 2 p0'x + c0, so dV/dx0 = 2 P0 x0 - 2 p0 (the rollout is optimal: envelope).
    np.testing.assert_allclose(g, 2 * tr.P[0] @ x0 - 2 * tr.p[0], rtol=1e-9, atol=1e-9)
    eps = 1e-6
    for i in range(N):
        e = np.zeros(N)
        e[i] = eps
        fd = (_cost_x0(A, B, x_ref, Q, R, x0 + e)[0] - _cost_x0(A, B, x_ref, Q, R, x0 - e)[0]) / (2 * eps)
        np.testing.assert_allclose(g[i], fd, rtol=1e-6, atol=1e-6)


def _gaussian_ref(T_=T, D=2, seed=0):
    rng = np.random.default_rng(seed)
    means = np.cumsum(rng.normal(size=(T_, D)) * 0.1, axis=0)
    L = rng.normal(size=(T_, D, D)) * 0.1
    covs = np.einsum("tij,tkj->tik", L, L) + 1e-3 * np.eye(D)
    return means, covs


def test_track_gaussian_builds_precision_weighted_problem():
    D, order, dt, rc, reg = 2, 2, 0.1, 1e-2, 1e-6
    means, covs = _gaussian_ref()
    x0 = np.array([0.1, -0.2, 0.0, 0.3])
    tr = lqr.track_gaussian(means, covs, x0, dt, order=order, control_cost=rc, reg=reg)
    A, B = (np.asarray(a) for a in lqr.integrator(D, order, dt))
    Q = np.zeros((T, 2 * D, 2 * D))
    Q[:, :D, :D] = np.linalg.inv(covs + reg * np.eye(D))
    r = np.zeros((T, 2 * D))
    r[:, :D] = means
    u_bf, x_bf, cost_bf = _brute_force(
        A,
        B,
        x0,
        sla.block_diag(np.zeros((2 * D, 2 * D)), *Q),
        np.concatenate([np.zeros(2 * D), r.ravel()]),
        rc * np.eye(D),
        T,
    )
    np.testing.assert_allclose(tr.controls, u_bf, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(tr.states, x_bf, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(tr.cost, cost_bf, rtol=1e-8)


@pytest.mark.parametrize("order", [1, 3])
def test_track_gaussian_orders_follow_tight_reference(order):
    means, _ = _gaussian_ref()
    covs = np.tile(1e-4 * np.eye(2), (T, 1, 1))
    x0 = np.zeros(order * 2)
    x0[:2] = means[0]
    tr = lqr.track_gaussian(means, covs, x0, 0.1, order=order, control_cost=1e-8)
    assert tr.states.shape == (T + 1, order * 2) and tr.controls.shape == (T, 2)
    if order == 1:  # a velocity-controlled point can hit each mean exactly; cheap control -> tiny error
        np.testing.assert_allclose(tr.states[1:, :2], means, atol=1e-5)
    else:  # a jerk-controlled point lags but ends near the last mean and stays finite
        assert np.all(np.isfinite(tr.states))
        assert np.linalg.norm(tr.states[-1, :2] - means[-1]) < np.linalg.norm(x0[:2] - means[-1])


_batched = jax.jit(jax.vmap(lambda m, c, x0: lqr.track_gaussian(m, c, x0, 0.1, order=2)))


def test_track_gaussian_vmap_equals_loop():
    batch = [_gaussian_ref(seed=s) for s in range(3)]
    means = np.stack([b[0] for b in batch])
    covs = np.stack([b[1] for b in batch])
    x0s = np.random.default_rng(0).normal(size=(3, 4))
    out = _batched(means, covs, x0s)
    for i in range(3):
        single = lqr.track_gaussian(means[i], covs[i], x0s[i], 0.1, order=2)
        for a, b in zip(out, single):
            np.testing.assert_allclose(a[i], b, rtol=1e-10, atol=1e-12)


def test_riccati_and_dare_under_vmap_and_jit():
    systems = [_system(s) for s in range(3)]
    As, Bs, Qs, Rs = (np.stack(x) for x in zip(*systems))
    P_b = jax.jit(jax.vmap(lqr.dare))(As, Bs, Qs, Rs)
    K_b, Pr_b = jax.vmap(lambda a, b, q, r: lqr.riccati(a, b, q, r, q, T))(As, Bs, Qs, Rs)
    for i, (A, B, Q, R) in enumerate(systems):
        np.testing.assert_allclose(P_b[i], sla.solve_discrete_are(A, B, Q, R), rtol=1e-9, atol=1e-9)
        K, P = lqr.riccati(A, B, Q, R, Q, T)
        np.testing.assert_allclose(K_b[i], K, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Pr_b[i], P, rtol=1e-12, atol=1e-12)


def test_track_gaussian_grad_wrt_means_vs_finite_differences():
    means, covs = _gaussian_ref()
    x0 = np.zeros(4)
    f = jax.jit(lambda m: lqr.track_gaussian(m, covs, x0, 0.1).states[-1, 0])
    g = jax.grad(f)(means)
    eps = 1e-6
    for t, d in [(T - 1, 0), (2, 0), (3, 1)]:
        e = np.zeros_like(means)
        e[t, d] = eps
        np.testing.assert_allclose(g[t, d], (f(means + e) - f(means - e)) / (2 * eps), rtol=1e-6, atol=1e-8)


def test_float32_finite():
    means, covs = _gaussian_ref()
    tr = lqr.track_gaussian(
        means.astype(np.float32),
        covs.astype(np.float32),
        np.zeros(4, np.float32),
        np.float32(0.1),
        control_cost=np.float32(1e-3),
        reg=np.float32(1e-6),
    )
    assert tr.states.dtype == jnp.float32
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in tr)
    ref = lqr.track_gaussian(means, covs, np.zeros(4), 0.1)
    np.testing.assert_allclose(tr.states, ref.states, rtol=1e-3, atol=1e-3)
    A, B, Q, R = (a.astype(np.float32) for a in _system(0))
    P32 = lqr.dare(A, B, Q, R)
    assert P32.dtype == jnp.float32
    np.testing.assert_allclose(
        P32, sla.solve_discrete_are(*(a.astype(np.float64) for a in (A, B, Q, R))), rtol=1e-3, atol=1e-3
    )


# ----------------------------------------------------------------------------- validation


def test_validation_errors_name_the_argument():
    A, B, Q, R = _system(0)
    cases = [
        (lambda: lqr.riccati(A, B[:3], Q, R, Q, T), "B"),
        (lambda: lqr.riccati(A, B, Q, R[:1, :1], Q, T), "R"),
        (lambda: lqr.riccati(A, B, Q, R, Q, 0), "horizon"),
        (lambda: lqr.riccati(A, B, np.stack([Q] * (T + 1)), R, Q, T), "Q"),
        (lambda: lqr.riccati(A, B, -Q, R, Q, T), "Q"),
        (lambda: lqr.riccati(A, B, Q, -R, Q, T), "R"),
        (lambda: lqr.riccati(A, B, Q, R, Q + np.triu(np.ones((N, N)), 1), T), "Qf"),
        (lambda: lqr.riccati(np.full((N, N), np.nan), B, Q, R, Q, T), "A"),
        (lambda: lqr.dare(A, B, Q, np.zeros((M, M))), "R"),
        (lambda: lqr.track(A, B, np.zeros((T, N + 1)), Q, R, np.zeros(N)), "x_ref"),
        (lambda: lqr.track(A, B, np.zeros((T, N)), Q, R, np.zeros(N + 1)), "x0"),
        (lambda: lqr.integrator(2, 4, 0.1), "order"),
        (lambda: lqr.integrator(2, 2, -0.1), "dt"),
        (lambda: lqr.track_gaussian(np.zeros((T, 2)), np.zeros((T, 2, 2)), np.zeros(4), 0.1, reg=0.0), "covs"),
        (lambda: lqr.track_gaussian(np.zeros((T, 2)), np.tile(np.eye(2), (T, 1, 1)), np.zeros(3), 0.1), "x0"),
        (
            lambda: lqr.track_gaussian(
                np.zeros((T, 2)), np.tile(np.eye(2), (T, 1, 1)), np.zeros(4), 0.1, control_cost=0.0
            ),
            "control_cost",
        ),
    ]
    for fn, name in cases:
        with pytest.raises(ValueError, match=rf"^{name}:"):
            fn()


# ----------------------------------------------------------------------------- parallel-in-time


def test_parallel_track_vs_stacked_least_squares_and_sequential():
    A, B, x_ref, Q, R, x0 = _track_problem(3)
    par = lqr.track(A, B, x_ref, Q, R, x0, parallel=True)
    seq = lqr.track(A, B, x_ref, Q, R, x0)
    Qbig = sla.block_diag(np.zeros((N, N)), *Q)
    u_bf, x_bf, cost_bf = _brute_force(A, B, x0, Qbig, np.concatenate([np.zeros(N), x_ref.ravel()]), R, T)
    np.testing.assert_allclose(par.controls, u_bf, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(par.states, x_bf, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(par.cost, cost_bf, rtol=1e-9)
    for a, b in zip(par, seq):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-10)


def test_parallel_riccati_matches_numpy_and_differentiates():
    A, B, Q, R = _system(0)
    K, P = lqr.riccati(A, B, Q, R, 2.0 * Q, T, parallel=True)
    K_ref, P_ref = _np_riccati(A, B, [Q] * T, R, 2.0 * Q)
    np.testing.assert_allclose(K, K_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-9)
    f = lambda par: lambda a: jnp.sum(lqr.riccati(A * a, B, Q, R, 2.0 * Q, T, parallel=par)[1][0])
    np.testing.assert_allclose(jax.grad(f(True))(1.0), jax.grad(f(False))(1.0), rtol=1e-9)


def test_dare_refuses_a_pair_that_is_not_stabilisable():
    A = np.diag([1.2, 0.5])
    B = np.array([[0.0], [1.0]])  # the unstable mode 1.2 is not reachable
    with pytest.raises(
        ValueError, match=r"^\(A, B\): expected a stabilisable pair; the mode of A with eigenvalue 1\.2"
    ):
        lqr.dare(A, B, np.eye(2), np.eye(1))
    # an unstable but reachable mode is fine
    P = lqr.dare(A, np.array([[1.0], [1.0]]), np.eye(2), np.eye(1))
    np.testing.assert_allclose(P, sla.solve_discrete_are(A, np.array([[1.0], [1.0]]), np.eye(2), np.eye(1)), rtol=1e-9)


def test_public_functions_compile_once_per_shape():
    from compiles import assert_compiles_once

    (A0, B0, Q0, R0), (A1, B1, Q1, R1) = _system(0), _system(4)
    assert_compiles_once(lqr.dare, (A0, B0, Q0, R0), (A1, B1, Q1, R1))
    assert_compiles_once(lqr.riccati, (A0, B0, Q0, R0, Q0, T), (A1, B1, Q1, R1, Q1, T))
    assert_compiles_once(lqr.integrator, (2, 2, 0.05), (2, 2, 0.1))


class TestJitAndEager(chex.TestCase):
    """riccati, dare and integrator, traced under jit and run eagerly, against the float64
    textbook recursion, SciPy's DARE and the matrix exponential (the shapes of the docstrings)."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_riccati_dare_and_integrator(self):
        A, B, Q, R = _system(3)
        H = T  # the size the other tests compile for
        K, P = self.variant(lqr.riccati, static_argnums=(5,))(A, B, Q, R, 2.0 * Q, H)
        chex.assert_shape([K, P], [(H, M, N), (H + 1, N, N)])
        K_ref, P_ref = _np_riccati(A, B, [Q] * H, R, 2.0 * Q)
        np.testing.assert_allclose(K, K_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-12)
        P_inf = self.variant(lqr.dare)(A, B, Q, R)
        chex.assert_shape(P_inf, (N, N))
        np.testing.assert_allclose(P_inf, sla.solve_discrete_are(A, B, Q, R), rtol=1e-8, atol=1e-10)
        Ad, Bd = self.variant(lqr.integrator, static_argnums=(0, 1))(2, 3, 0.1)
        chex.assert_shape([Ad, Bd], [(6, 6), (6, 2)])
        Ac = np.zeros((8, 8))  # [pos, vel, acc, u] per axis: the augmented matrix's exponential is (A, B)
        Ac[:6, 2:8] = np.eye(6)
        E = sla.expm(Ac * 0.1)
        np.testing.assert_allclose(Ad, E[:6, :6], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Bd, E[:6, 6:], rtol=1e-12, atol=1e-14)
