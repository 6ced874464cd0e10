"""Linear-quadratic regulation and tracking of Gaussian references.

Paper 000 (eq 14) tracks the stepwise reference N(mu_t, Sigma_t) of the TP-HSMM "by a finite
horizon discrete-time linear quadratic regulator": the state weight is the reference precision
Q_t = Sigma_t^-1 on the position part, so the robot follows the reference tightly where the
demonstrations agree and loosely where they vary. The recursions live in ``jaxtele.kernels.riccati``.

Every function works on one problem and runs under ``jax.jit``, ``jax.vmap`` and ``jax.grad``.
Arguments are validated (``ValueError`` naming the argument) only when they are concrete arrays;
under ``jit`` / ``vmap`` the checks are skipped, since traced values cannot be inspected.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve
from jax.typing import ArrayLike

from jaxtele.core import _validate
from jaxtele.core._validate import boundary_jit
from jaxtele.kernels import riccati as _kr

__all__ = ["riccati", "dare", "integrator", "Tracking", "track", "track_gaussian"]


class Tracking(NamedTuple):
    """Solution of a finite-horizon tracking problem over T steps (see ``track``).

    gains: (T, m, n) K_t; feedforward: (T, m) k_t; the optimal control is u_t = -K_t x_t + k_t.
    states: (T+1, n) the closed-loop rollout from x0 (states[0] = x0).
    controls: (T, m) u_t along that rollout.
    P: (T+1, n, n), p: (T+1, n): the cost-to-go from time t is V_t(x) = x' P[t] x - 2 p[t]' x + const.
    cost: () total cost of the rollout (equal to the optimal V_0(x0)).
    """

    gains: jax.Array
    feedforward: jax.Array
    states: jax.Array
    controls: jax.Array
    P: jax.Array
    p: jax.Array
    cost: jax.Array


# ----------------------------------------------------------------------------- validation

# Value checks of the arguments that are models (A, B, Q, R, Qf) run once per JAX array object
# (``_validate.once``: an immutable array that passed stays valid), so a loop over new states or
# references with one system pays for the shapes only; NumPy arrays are checked on every call.


def _check_system(A, B, dims):
    _validate.check_shape("A", _validate.shape_of(A), ("n", "n"), dims=dims)
    _validate.check_shape("B", _validate.shape_of(B), ("n", "m"), dims=dims)
    _validate.finite_once("A", A)
    _validate.finite_once("B", B)


def _check_weights(Q, R, dims, horizon=None, q_name="Q"):
    q_shape = _validate.shape_of(Q)
    if horizon is not None and len(q_shape) == 3:
        _validate.check_shape(q_name, q_shape, (horizon, "n", "n"), dims=dims)
    else:
        _validate.check_shape(q_name, q_shape, ("n", "n"), dims=dims)
    _validate.check_shape("R", _validate.shape_of(R), ("m", "m"), dims=dims)
    _validate.psd_once(q_name, Q)
    _validate.spd_once("R", R)


def _floats(*xs):
    """The arguments in their common floating dtype (inside the jitted cores: a no-op when they
    already share it, and no eager conversion per call)."""
    dtype = jnp.result_type(*xs, float)
    return tuple(jnp.asarray(x, dtype) for x in xs)


# ----------------------------------------------------------------------------- regulator


def _solver(parallel):
    if parallel:
        return _kr.lq_backward_parallel, _kr.rollout_parallel
    return _kr.lq_backward, _kr.rollout


@partial(jax.jit, static_argnums=(5, 6))
def _riccati(A, B, Q, R, Qf, horizon, parallel):
    A, B, Q, R, Qf = _floats(A, B, Q, R, Qf)
    n = A.shape[0]
    Q = jnp.broadcast_to(Q, (horizon, n, n)) if Q.ndim == 2 else Q
    Qs = jnp.concatenate([Q, Qf[None]], axis=0)
    K, _, P, _ = _solver(parallel)[0](A, B, Qs, jnp.zeros((horizon + 1, n), Qs.dtype), R)
    return K, P


def riccati(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, Qf: ArrayLike, horizon: int, parallel: bool = False
) -> tuple[jax.Array, jax.Array]:
    """Finite-horizon discrete-time LQR by the backward Riccati recursion.

    Minimises sum_{t=0}^{horizon-1} (x_t' Q_t x_t + u_t' R u_t) + x_H' Qf x_H subject to
    x_{t+1} = A x_t + B u_t; the optimal control is u_t = -K[t] x_t and the optimal cost from x at
    time t is x' P[t] x, with P[horizon] = Qf.

    A: (n, n), B: (n, m), Q: (n, n) or time-varying (horizon, n, n) PSD, R: (m, m) PD,
    Qf: (n, n) PSD, horizon: static int >= 1. parallel: static; True runs the recursion as a
    parallel-in-time associative scan (O(log horizon) depth, more total work: see
    ``jaxtele.kernels.riccati.lq_backward_parallel``). Returns K (horizon, m, n), P (horizon+1, n, n).
    """
    horizon = _validate.positive_int("horizon", horizon)
    if _validate.is_concrete(A, B, Q, R, Qf):
        dims = {}
        _check_system(A, B, dims)
        _check_weights(Q, R, dims, horizon)
        _validate.check_shape("Qf", _validate.shape_of(Qf), ("n", "n"), dims=dims)
        _validate.psd_once("Qf", Qf)
    return _riccati(*map(_validate.as_array, (A, B, Q, R, Qf)), horizon, bool(parallel))


def _check_stabilisable(system):
    """PBH test: for every eigenvalue lambda of A with |lambda| >= 1, rank [A - lambda I, B] = n.
    system: (A, B)."""
    A, B = system
    A64, B64 = np.asarray(A, dtype=np.float64), np.asarray(B, dtype=np.float64)
    n = A64.shape[0]
    scale = max(1.0, float(np.abs(A64).max()), float(np.abs(B64).max()))
    for lam in np.linalg.eigvals(A64):
        if abs(lam) < 1.0 - 1e-9:
            continue
        s = np.linalg.svd(np.concatenate([A64 - lam * np.eye(n), B64], axis=1), compute_uv=False)
        if s[-1] <= 1e-9 * scale:
            raise ValueError(
                f"(A, B): expected a stabilisable pair; the mode of A with eigenvalue "
                f"{complex(lam):.4g} (|lambda| >= 1) cannot be reached by B, so no "
                "stabilising Riccati solution exists"
            )


@partial(jax.jit, static_argnums=4)
def _dare(A, B, Q, R, n_iter):
    A, B, Q, R = _floats(A, B, Q, R)
    return _kr.dare_doubling(A, B, Q, R, n_iter)


def dare(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, n_iter: int = 40) -> jax.Array:
    """Stabilising solution of the discrete algebraic Riccati equation (infinite-horizon LQR).

    P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA; the optimal control is u = -(R + B'PB)^-1 B'PA x.
    A: (n, n), B: (n, m), Q: (n, n) PSD, R: (m, m) PD; (A, B) stabilisable and (A, Q^1/2)
    detectable. n_iter: static number of doubling steps (quadratic convergence; 40 is ample unless
    the optimal closed loop is within ~1e-10 of instability). Differentiable by the implicit function
    theorem. Returns P (n, n). Concrete arguments are checked: a pair (A, B) that is not
    stabilisable (PBH test) and a non-finite result raise ValueError.
    """
    n_iter = _validate.positive_int("n_iter", n_iter)
    concrete = _validate.is_concrete(A, B, Q, R)
    if concrete:
        dims = {}
        _check_system(A, B, dims)
        _check_weights(Q, R, dims)
        _validate.once(_check_stabilisable, (A, B))
    P = _dare(*map(_validate.as_array, (A, B, Q, R)), n_iter)
    if concrete and not _validate.all_finite(np.asarray(P)):
        raise ValueError(
            f"n_iter: the doubling iteration did not converge to a finite solution in "
            f"{n_iter} steps (is (A, Q^1/2) detectable and the problem well scaled?)"
        )
    return P


# ----------------------------------------------------------------------------- tracking


@partial(boundary_jit, static_argnames=("dim", "order"))
def _integrator(dim, order, dt):
    # For the nilpotent chain the exponential series ends: block (i, j) of A is dt^(j-i)/(j-i)!.
    a1 = jnp.stack(
        [
            jnp.stack([dt ** (j - i) / math.factorial(j - i) if j >= i else jnp.zeros_like(dt) for j in range(order)])
            for i in range(order)
        ]
    )
    b1 = jnp.stack([dt ** (order - i) / math.factorial(order - i) for i in range(order)])[:, None]
    eye = jnp.eye(dim, dtype=dt.dtype)
    return jnp.kron(a1, eye), jnp.kron(b1, eye)


def integrator(dim: int, order: int, dt: float) -> tuple[jax.Array, jax.Array]:
    """Exactly discretised (zero-order hold) integrator chain in ``dim`` dimensions.

    State x = [pos, vel, acc][:order], each block (dim,), so n = order * dim; the control (dim,) is
    the highest derivative: order 1 a velocity command, order 2 an acceleration, order 3 a jerk.
    dim, order: static ints (order in 1..3); dt: () step (may be traced).
    Returns A (n, n), B (n, dim): A = exp(A_c dt), B = int_0^dt exp(A_c s) ds B_c.
    """
    dim = _validate.positive_int("dim", dim)
    order = _validate.positive_int("order", order)
    if order > 3:
        raise ValueError(f"order: expected 1, 2 or 3 (velocity, acceleration or jerk control), got {order}")
    if _validate.is_concrete(dt):
        _validate.positive_float("dt", dt)
    return _integrator(dim, order, jnp.asarray(dt, dtype=jnp.result_type(dt, float)))


@partial(jax.jit, static_argnums=6)
def _track(A, B, x_ref, Q, R, x0, parallel=False):
    A, B, x_ref, Q, R, x0 = _floats(A, B, x_ref, Q, R, x0)
    T, n = x_ref.shape
    Q = jnp.broadcast_to(Q, (T, n, n)) if Q.ndim == 2 else Q
    # The stage at time 0 carries no state cost: x0 is given, u_t is charged with x_{t+1}.
    Qs = jnp.concatenate([jnp.zeros((1, n, n), Q.dtype), Q], axis=0)
    rs = jnp.concatenate([jnp.zeros((1, n), x_ref.dtype), x_ref], axis=0)
    backward, forward = _solver(parallel)
    K, k, P, p = backward(A, B, Qs, rs, R)
    states, controls = forward(A, B, K, k, x0)
    err = states[1:] - x_ref
    cost = jnp.einsum("ti,tij,tj->", err, Q, err) + jnp.einsum("ti,ij,tj->", controls, R, controls)
    return Tracking(K, k, states, controls, P, p, cost)


def track(
    A: ArrayLike, B: ArrayLike, x_ref: ArrayLike, Q: ArrayLike, R: ArrayLike, x0: ArrayLike, parallel: bool = False
) -> Tracking:
    """Finite-horizon LQ tracking of a time-varying reference by the affine Riccati recursion.

    Minimises, over u_0..u_{T-1} with x_{t+1} = A x_t + B u_t from the given x_0,

        sum_{t=0}^{T-1} (x_{t+1} - x_ref[t])' Q[t] (x_{t+1} - x_ref[t]) + u_t' R u_t,

    i.e. x_ref[t] is the target of the state that control u_t produces (states[t+1]); the last
    reference x_ref[T-1] with Q[T-1] is the terminal cost. x0 itself is not charged.

    A: (n, n), B: (n, m), x_ref: (T, n), Q: (T, n, n) PSD (or (n, n), the same at every step),
    R: (m, m) PD, x0: (n,). parallel: static; True runs the backward pass and the rollout as
    associative scans (O(log T) depth; see ``riccati``). Returns ``Tracking`` (gains (T, m, n), feedforward (T, m),
    states (T+1, n), controls (T, m), P (T+1, n, n), p (T+1, n), cost ()).
    """
    if _validate.is_concrete(A, B, x_ref, Q, R, x0):
        dims = {}
        _check_system(A, B, dims)
        _validate.array("x_ref", x_ref, (None, "n"), dims=dims)
        _check_weights(Q, R, dims, np.shape(x_ref)[0])
        _validate.array("x0", x0, ("n",), dims=dims)
    return _track(*map(_validate.as_array, (A, B, x_ref, Q, R, x0)), bool(parallel))


@partial(jax.jit, static_argnums=(4, 7))
def _track_gaussian(means, covs, x0, dt, order, control_cost, reg, parallel):
    means, covs, x0, dt, control_cost, reg = _floats(means, covs, x0, dt, control_cost, reg)
    T, D = means.shape
    n = order * D
    A, B = integrator(D, order, dt)
    eye = jnp.eye(D, dtype=covs.dtype)
    chol = jnp.linalg.cholesky(covs + reg * eye)
    prec = jax.vmap(lambda c: cho_solve((c, True), eye))(chol)
    prec = 0.5 * (prec + jnp.swapaxes(prec, -1, -2))
    Q = jnp.zeros((T, n, n), covs.dtype).at[:, :D, :D].set(prec)
    x_ref = jnp.zeros((T, n), means.dtype).at[:, :D].set(means)
    R = control_cost * eye if control_cost.ndim == 0 else control_cost
    return _track(A, B, x_ref, Q, R, x0, parallel)


def track_gaussian(
    means: ArrayLike,
    covs: ArrayLike,
    x0: ArrayLike,
    dt: float,
    order: int = 2,
    control_cost: float = 1e-3,
    reg: float = 1e-6,
    parallel: bool = False,
) -> Tracking:
    """Track a stepwise Gaussian reference N(means[t], covs[t]) with an integrator (paper 000 eq 14).

    The integrator of ``integrator(D, order, dt)`` (control = the order-th derivative) tracks the
    means with the state weight Q_t = blockdiag((covs[t] + reg I)^-1, 0) (precision by Cholesky, no
    weight on the derivatives, whose reference is zero) and control weight R = control_cost * I.
    Timing follows ``track``: means[t] is the target of states[t+1], so states[1:, :D] is the
    reproduced trajectory.

    means: (T, D), covs: (T, D, D) SPD, x0: (order*D,) [pos, vel, acc][:order], dt: () > 0,
    order: static int in 1..3, control_cost: () > 0 or (D, D) PD, in units of the position
    precision per squared control (smaller tracks tighter), reg: () >= 0 added to covs' diagonal,
    parallel: static, as in ``track``.
    Returns ``Tracking`` with n = order * D, m = D.
    """
    order = _validate.positive_int("order", order)
    if order > 3:
        raise ValueError(f"order: expected 1, 2 or 3 (velocity, acceleration or jerk control), got {order}")
    if _validate.is_concrete(means, covs, x0, dt, control_cost, reg):
        dims = {}
        _validate.array("means", means, ("T", "D"), dims=dims)
        _validate.check_shape("covs", _validate.shape_of(covs), ("T", "D", "D"), dims=dims)
        _validate.array("x0", x0, (order * dims["D"],))
        _validate.positive_float("dt", dt)
        _validate.once(_check_reference_covs, covs, _validate.positive_float("reg", reg, strict=False))
        if np.ndim(control_cost) == 0:
            _validate.positive_float("control_cost", control_cost)
        else:
            _validate.check_shape("control_cost", _validate.shape_of(control_cost), (dims["D"], dims["D"]))
            _validate.spd_once("control_cost", control_cost)
    return _track_gaussian(
        *map(_validate.as_array, (means, covs, x0)), dt, order, _validate.as_array(control_cost), reg, bool(parallel)
    )


def _check_reference_covs(covs, reg):
    """covs (T, D, D) finite and covs + reg I positive-definite."""
    c = _validate.array("covs", covs)
    _validate.spd("covs", np.asarray(c, dtype=np.float64) + reg * np.eye(c.shape[-1]))
