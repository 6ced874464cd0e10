"""Input validation at the Python boundary (fit, load, CLI and config entry points).

Every check raises ``ValueError`` whose message names the argument and what was expected. These
functions run on concrete arrays only; jitted code never calls them.
"""
from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np


def _fmt_shape(shape: Sequence[int | str | None]) -> str:
    parts = ["?" if s is None else str(s) for s in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def array(name: str, x, shape: Sequence[int | str | None] | None = None, *, ndim: int | None = None,
          finite: bool = True, dims: dict[str, int] | None = None) -> np.ndarray:
    """Return ``x`` as a float NumPy array after checking its shape and values.

    shape: expected shape; an int must match, None matches anything, a str names a dimension that
      must agree with the same name elsewhere (recorded in and checked against ``dims``).
    """
    try:
        a = np.asarray(x)
    except Exception as e:  # pragma: no cover - exotic inputs
        raise ValueError(f"{name}: expected an array, got {type(x).__name__} ({e})") from None
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"{name}: expected a numeric array, got dtype {a.dtype}")
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {a.shape}")
    if shape is not None:
        if a.ndim != len(shape):
            raise ValueError(f"{name}: expected shape {_fmt_shape(shape)}, got {a.shape}")
        for axis, (want, got) in enumerate(zip(shape, a.shape)):
            if want is None:
                continue
            if isinstance(want, str):
                if dims is not None:
                    if want in dims and dims[want] != got:
                        raise ValueError(
                            f"{name}: axis {axis} ({want}) has size {got}, expected {dims[want]} "
                            f"to match the other arguments; expected shape {_fmt_shape(shape)}")
                    dims.setdefault(want, got)
                continue
            if want != got:
                raise ValueError(f"{name}: expected shape {_fmt_shape(shape)}, got {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name}: expected a non-empty array, got shape {a.shape}")
    if finite and np.issubdtype(a.dtype, np.number) and not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains non-finite values (NaN or inf)")
    return a


def positive_int(name: str, n, minimum: int = 1) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or int(n) < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {n!r}")
    return int(n)


def positive_float(name: str, v, *, strict: bool = True) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {v!r}") from None
    if not np.isfinite(f) or (f <= 0 if strict else f < 0):
        raise ValueError(f"{name}: expected a finite number {'>' if strict else '>='} 0, got {v!r}")
    return f


def spd(name: str, c, tol: float = 0.0) -> np.ndarray:
    """Check that ``c (..., D, D)`` holds symmetric positive-definite matrices."""
    c = array(name, c)
    if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
        raise ValueError(f"{name}: expected square matrices (..., D, D), got shape {c.shape}")
    c64 = np.asarray(c, dtype=np.float64)
    ct = np.swapaxes(c64, -1, -2)
    # the test of np.allclose(c, c.T, rtol=1e-5, atol=1e-8 * scale), written out (it is cheaper)
    if np.any(np.abs(c64 - ct) > 1e-8 * max(1.0, float(np.abs(c64).max())) + 1e-5 * np.abs(ct)):
        raise ValueError(f"{name}: expected symmetric matrices")
    if tol == 0.0:
        try:  # a Cholesky factor exists iff positive-definite; the eigenvalues only for the message
            np.linalg.cholesky(c64)
            return c
        except np.linalg.LinAlgError:
            pass
    eig = np.linalg.eigvalsh(c64)
    if not np.all(eig > tol):
        raise ValueError(f"{name}: expected positive-definite matrices, smallest eigenvalue {eig.min():.3g}")
    return c


def probabilities(name: str, p, axis: int = -1, atol: float = 1e-4) -> np.ndarray:
    """Check that ``p`` is non-negative and sums to one along ``axis``."""
    p = array(name, p)
    if np.any(p < 0):
        raise ValueError(f"{name}: expected non-negative probabilities")
    if not np.all(np.abs(p.sum(axis=axis) - 1.0) <= atol + 1e-5):   # np.allclose's test, written out
        raise ValueError(f"{name}: expected probabilities that sum to 1 along axis {axis}")
    return p


def lengths(name: str, lengths_, n: int, t_max: int) -> np.ndarray:
    """Check per-sequence lengths: integers in 1..t_max, one per sequence; None means all full."""
    if lengths_ is None:
        return np.full((n,), t_max, dtype=np.int32)
    ln = np.asarray(lengths_)
    if ln.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), one length per sequence, got {ln.shape}")
    if not np.issubdtype(ln.dtype, np.integer):
        if not np.all(np.equal(np.mod(ln, 1), 0)):
            raise ValueError(f"{name}: expected integer lengths")
    ln = ln.astype(np.int32)
    if np.any(ln < 1) or np.any(ln > t_max):
        raise ValueError(f"{name}: expected lengths in 1..{t_max} (the padded T), got {ln.min()}..{ln.max()}")
    return ln


def is_concrete(*xs) -> bool:
    """True when no argument is a JAX tracer, i.e. values can be checked on the host.

    Public functions that must also run under ``jit`` / ``vmap`` validate only when this holds.
    """
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(xs))


def boundary_jit(fn: Callable | None = None, *, static_argnames: Sequence[str] = ()):
    """``jax.jit`` for calls from Python, inline for traced calls.

    A call whose arguments are all concrete runs the cached jitted ``fn`` (compiled once per
    shape and static arguments); a call inside someone else's jit / vmap / grad (any tracer among
    the arguments) runs ``fn`` itself, so the caller's computation is traced exactly as if ``fn``
    were a plain function (no nested jit: the same XLA program, the same numbers). Usable as
    ``@boundary_jit`` or ``@partial(boundary_jit, static_argnames=(...))``.
    """
    if fn is None:
        return functools.partial(boundary_jit, static_argnames=static_argnames)
    jitted = jax.jit(fn, static_argnames=tuple(static_argnames))

    @functools.wraps(fn)
    def call(*args, **kwargs):
        if is_concrete(args, kwargs):
            return jitted(*args, **kwargs)
        return fn(*args, **kwargs)

    call.jitted = jitted
    return call


def length(name: str, n, t_max: int):
    """A valid-steps count: None (all t_max) or an integer in 1..t_max. Traced values pass (their
    range cannot be seen; jitted code clamps). Returns n unchanged."""
    if n is None or not is_concrete(n):
        return n
    a = np.asarray(n)
    if a.ndim != 0 or not (np.issubdtype(a.dtype, np.integer)
                           or (np.issubdtype(a.dtype, np.floating) and np.isfinite(a) and a == np.round(a))):
        raise ValueError(f"{name}: expected an integer in 1..{t_max} (the number of valid steps), got {n!r}")
    if not 1 <= int(a) <= t_max:
        raise ValueError(f"{name}: expected an integer in 1..{t_max} (the number of valid steps of x), "
                         f"got {int(a)}")
    return n


def as_array(a):
    """a unchanged when it already is a JAX or NumPy array (no copy, no dispatch), else jnp.asarray."""
    return a if isinstance(a, (jax.Array, np.ndarray)) else jnp.asarray(a)


def sequence(name: str, x, dim: int) -> None:
    """One sequence x (T, dim) with T >= 1: shapes always (static), finiteness when concrete."""
    shape = np.shape(x)
    if len(shape) != 2 or shape[-1] != dim or shape[0] < 1:
        raise ValueError(f"{name}: expected shape (T, {dim}) with T >= 1, one sequence, got {shape}")
    if is_concrete(x):
        array(name, x, (None, dim))


_PASSED: OrderedDict = OrderedDict()
_PASSED_SIZE = 64


def once(check: Callable, tree, *args) -> None:
    """``check(tree, *args)`` unless it already passed on these very JAX arrays (same objects).

    A JAX array is immutable, so a model validated once stays valid: a loop that scores one model
    on many sequences validates it once, and a public function's later calls cost what the work
    costs. Trees holding NumPy arrays (mutable) or tracers are checked every time (tracers: not
    at all, the check is the caller's concern). The cache holds the last 64 trees (keeping them
    alive, so that an id cannot be reused while it is cached).
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    if not leaves or not all(isinstance(a, jax.Array) and not isinstance(a, jax.core.Tracer) for a in leaves):
        check(tree, *args)
        return
    key = (check, treedef, tuple(map(id, leaves)), args)
    if key in _PASSED:
        _PASSED.move_to_end(key)
        return
    check(tree, *args)
    _PASSED[key] = leaves
    if len(_PASSED) > _PASSED_SIZE:
        _PASSED.popitem(last=False)
