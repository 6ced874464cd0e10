"""Solves with small positive-definite matrices, unrolled into elementwise ops.

Batched on a GPU (a vmap over thousands of problems), the library's Cholesky factor and triangular
solves (potrf / trsm) run as separate launches, each on a batch of tiny matrices; written out as
scalar arithmetic on the matrix entries they fuse with the surrounding step instead. The number of
terms grows as m^3 / 6, so this is for m up to about 8 (the IK's 6 x 6 system, the Riccati gain's
m x m).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

MAX_UNROLLED = 8
"""The largest matrix size ``cho_solve_unrolled`` accepts (OUR VALUE: its compile grows as m^3)."""


def cho_solve_unrolled(S: jax.Array, rhs: jax.Array) -> jax.Array:
    """S^-1 rhs for a symmetric positive-definite S (m, m) and rhs (m,) or (m, c), m <= MAX_UNROLLED:
    the Cholesky factor S = L L' and both triangular solves written out entry by entry (only the
    lower triangle of S is read). Returns an array of rhs's shape."""
    m = S.shape[0]
    if S.ndim != 2 or S.shape[1] != m or not 1 <= m <= MAX_UNROLLED:
        raise ValueError(f"S: expected a square (m, m) matrix with 1 <= m <= {MAX_UNROLLED}, got shape {S.shape}")
    if rhs.shape[0] != m:
        raise ValueError(f"rhs: expected a leading axis of {m} (S's size), got shape {rhs.shape}")
    L = [[None] * m for _ in range(m)]
    for j in range(m):
        L[j][j] = jnp.sqrt(S[j, j] - sum(L[j][k] ** 2 for k in range(j)))
        inv = 1.0 / L[j][j]
        for i in range(j + 1, m):
            L[i][j] = (S[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) * inv
    z = []
    for i in range(m):
        z.append((rhs[i] - sum(L[i][k] * z[k] for k in range(i))) / L[i][i])
    x = [None] * m
    for i in reversed(range(m)):
        x[i] = (z[i] - sum(L[k][i] * x[k] for k in range(i + 1, m))) / L[i][i]
    return jnp.stack(x)
