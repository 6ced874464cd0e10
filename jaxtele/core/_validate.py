"""Input validation at the Python boundary (fit, load, CLI and config entry points).

Every check raises ``ValueError`` whose message names the argument and what was expected.
Arrays must be real: complex values are refused (no result of jaxtele is complex), and so is
float16 (refused, not promoted: its 3 significant digits break the Cholesky factorisations and
log-space recursions, and LAPACK has no float16 kernels; pass float32 or float64). These
functions run on concrete arrays only (``is_symmetric`` excepted: the traced form of a test, for
jitted cores that report a bad value through their output). A public function's later calls
should cost what its work costs, so the checks are cheap where they run on every call (shape
tuples memoised by ``Shapes``, ``all_finite`` in one BLAS pass) and run once per JAX array object
where the argument is a model that stays the same between calls (``once``).
"""

from __future__ import annotations

import functools
import math
import weakref
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

_NUMERIC_KINDS = frozenset("biufc")  # bool, signed and unsigned int, float, complex (np.number or bool)


def _fmt_shape(shape: Sequence[int | str | None]) -> str:
    parts = ["?" if s is None else str(s) for s in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def check_shape(
    name: str,
    got: tuple,
    shape: Sequence[int | str | None] | None = None,
    *,
    ndim: int | None = None,
    dims: dict[str, int] | None = None,
) -> None:
    """Check a shape tuple ``got`` (static: it also works for tracers, whose values are unknown).

    shape: expected shape; an int must match, None matches anything, a str names a dimension that
      must agree with the same name elsewhere (recorded in and checked against ``dims``).
    Empty shapes (a zero-size axis) are refused.
    """
    if ndim is not None and len(got) != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {got}")
    if shape is not None:
        if len(got) != len(shape):
            raise ValueError(f"{name}: expected shape {_fmt_shape(shape)}, got {got}")
        for axis, (want, size) in enumerate(zip(shape, got)):
            if want is None:
                continue
            if isinstance(want, str):
                if dims is not None:
                    if want in dims and dims[want] != size:
                        raise ValueError(
                            f"{name}: axis {axis} ({want}) has size {size}, expected {dims[want]} "
                            f"to match the other arguments; expected shape {_fmt_shape(shape)}"
                        )
                    dims.setdefault(want, size)
                continue
            if want != size:
                raise ValueError(f"{name}: expected shape {_fmt_shape(shape)}, got {got}")
    if 0 in got:
        raise ValueError(f"{name}: expected a non-empty array, got shape {got}")


class Shapes:
    """The shape check of a function's arguments, memoised on the shapes seen.

    ``Shapes(("x", "cov"), (("D",), ("D", "D")))(x.shape, cov.shape)`` runs ``check_shape`` on
    each argument in turn (named sizes shared through one ``dims``) and returns ``dims`` (shared
    with the memo: read it, do not modify it); a loop calling with the same shapes pays one
    comparison with the last shapes seen, or one dictionary look-up.
    """

    def __init__(self, names: Sequence[str], specs: Sequence[Sequence[int | str | None]]):
        self.names, self.specs = tuple(names), tuple(tuple(s) for s in specs)
        self._passed: dict[tuple, dict[str, int]] = {}
        self._last: tuple = (None, None)

    def __call__(self, *shapes: tuple) -> dict[str, int]:
        last_shapes, last_dims = self._last
        if shapes == last_shapes:
            return last_dims
        dims = self._passed.get(shapes)
        if dims is None:
            dims = {}
            for name, got, spec in zip(self.names, shapes, self.specs):
                check_shape(name, tuple(got), spec, dims=dims)
            if len(self._passed) >= 1024:  # a bound no sane caller reaches
                self._passed.clear()
            self._passed[shapes] = dims
        self._last = (shapes, dims)
        return dims


def shape_of(a: ArrayLike) -> tuple:
    """np.shape(a) without NumPy's dispatch for JAX and NumPy arrays (tracers included)."""
    return a.shape if isinstance(a, (jax.Array, np.ndarray)) else np.shape(a)


def all_finite(a: np.ndarray) -> bool:
    """True when every element of the NumPy array ``a`` is finite.

    One BLAS pass instead of ``isfinite`` + ``all`` (two passes, a boolean temporary and several
    times the cost on small arrays): the sum of squares is finite when every element is (NaN and
    inf make it NaN or inf); only a non-finite sum, which may also be an overflow of large finite
    elements (|a| > 1e19 in float32; NumPy then warns of the overflow), is looked at element by
    element.
    """
    if a.dtype.kind != "f":
        return a.dtype.kind != "c" or bool(np.isfinite(a).all())
    if a.ndim == 0:
        return math.isfinite(a)
    flat = a.reshape(-1)
    if math.isfinite(flat.dot(flat)):
        return True
    return bool(np.isfinite(a).all())


def array(
    name: str,
    x: ArrayLike,
    shape: Sequence[int | str | None] | None = None,
    *,
    ndim: int | None = None,
    finite: bool = True,
    dims: dict[str, int] | None = None,
) -> np.ndarray:
    """Return ``x`` as a float NumPy array after checking its shape and values.

    shape: expected shape; an int must match, None matches anything, a str names a dimension that
      must agree with the same name elsewhere (recorded in and checked against ``dims``).
    """
    try:
        a = np.asarray(x)
    except Exception as e:  # noqa: BLE001 - any object NumPy cannot read is a caller's error  # pragma: no cover
        raise ValueError(f"{name}: expected an array, got {type(x).__name__} ({e})") from None
    real_dtype(name, a.dtype)
    check_shape(name, a.shape, shape, ndim=ndim, dims=dims)
    if finite and not all_finite(a):
        raise ValueError(f"{name}: contains non-finite values (NaN or inf)")
    return a


def real_dtype(name: str, dtype: Any) -> None:
    """Refuse a dtype that is not bool, integer, float32 or float64 (complex, float16, text,
    objects), naming the argument (the module docstring says why float16 is refused)."""
    dtype = np.dtype(dtype)
    if dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(f"{name}: expected a numeric array, got dtype {dtype}")
    if dtype.kind == "c":
        raise ValueError(f"{name}: expected real numbers, got dtype {dtype} (complex values are refused)")
    if dtype.kind == "f" and dtype.itemsize < 4:
        raise ValueError(
            f"{name}: dtype {dtype} is refused (too few digits for jaxtele's numerics); expected float32 or float64"
        )


def number(
    name: str,
    v: ArrayLike,
    low: float | None = None,
    high: float | None = None,
    *,
    open_low: bool = False,
    open_high: bool = False,
) -> ArrayLike:
    """Check that the concrete real value(s) ``v`` (a scalar or an array) are finite and within
    [low, high] (``open_low`` / ``open_high``: the bound itself excluded; None: no bound).
    Traced values pass unchecked (jitted code cannot raise). Returns v unchanged."""
    if not is_concrete(v):
        return v
    if isinstance(v, bool) or v is None:
        raise ValueError(f"{name}: expected a number, got {v!r}")
    if type(v) in (int, float):
        a = np.asarray(float(v))
    else:
        try:
            a = np.asarray(v)
        except Exception:  # noqa: BLE001 - anything that is not an array
            raise ValueError(f"{name}: expected a number, got {type(v).__name__}") from None
        real_dtype(name, a.dtype)
        if a.dtype.kind == "b":
            raise ValueError(f"{name}: expected a number, got dtype {a.dtype}")
    if a.size == 0:
        raise ValueError(f"{name}: expected a number, got an empty array")
    if not all_finite(np.asarray(a, np.float64)):
        raise ValueError(f"{name}: expected a finite number, got {_show(v)}")
    lo_bad = low is not None and (np.any(a <= low) if open_low else np.any(a < low))
    hi_bad = high is not None and (np.any(a >= high) if open_high else np.any(a > high))
    if lo_bad or hi_bad:
        lo = "" if low is None else f"{'(' if open_low else '['}{low:g}"
        hi = "" if high is None else f"{high:g}{')' if open_high else ']'}"
        want = (
            f"in {lo}, {hi}"
            if low is not None and high is not None
            else (
                f"{'>' if open_low else '>='} {low:g}" if low is not None else f"{'<' if open_high else '<='} {high:g}"
            )
        )
        raise ValueError(f"{name}: expected a number {want}, got {_show(v)}")
    return v


def _show(v) -> str:
    a = np.asarray(v)
    return repr(v) if a.ndim == 0 else f"an array with values {a.min():.4g}..{a.max():.4g}"


def index(name: str, i: ArrayLike, n: int, what: str = "index") -> ArrayLike:
    """Check that the concrete integer(s) ``i`` lie in 0..n-1 (n >= 1); traced values pass.
    Returns i unchanged."""
    if not is_concrete(i):
        return i
    a = np.asarray(i)
    if a.dtype.kind == "f" and a.size and all_finite(a) and np.all(a == np.round(a)):
        a = a.astype(np.int64)
    if a.dtype.kind not in "iu" or isinstance(i, bool):
        raise ValueError(f"{name}: expected an integer {what} in 0..{n - 1}, got {i!r}")
    if a.size == 0:
        raise ValueError(f"{name}: expected at least one {what}, got an empty array")
    if np.any(a < 0) or np.any(a >= n):
        got = repr(i) if a.ndim == 0 else f"values {a.min()}..{a.max()}"
        raise ValueError(f"{name}: expected {what}(es) in 0..{n - 1}, got {got}")
    return i


def positive_int(name: str, n: ArrayLike, minimum: int = 1) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or int(n) < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {n!r}")
    return int(n)


def positive_float(name: str, v: ArrayLike, *, strict: bool = True) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {v!r}") from None
    if not np.isfinite(f) or (f <= 0 if strict else f < 0):
        raise ValueError(f"{name}: expected a finite number {'>' if strict else '>='} 0, got {v!r}")
    return f


def _symmetry_tolerance(c, ct, xp):
    # the test of np.allclose(c, c.T, rtol=1e-5, atol=1e-8 * scale), written out (it is cheaper)
    return 1e-8 * xp.maximum(1.0, xp.abs(c).max()) + 1e-5 * xp.abs(ct)


def is_symmetric(c: jax.Array) -> jax.Array:
    """() bool: the traced form of ``spd``'s symmetry test, for jitted code (c (..., n, n))."""
    ct = jnp.swapaxes(c, -1, -2)
    return jnp.all(jnp.abs(c - ct) <= _symmetry_tolerance(c, ct, jnp))


def _symmetric64(name: str, c, what: str) -> np.ndarray:
    """c as float64 after checking it holds finite square symmetric matrices (..., n, n)."""
    c = array(name, c)
    if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
        raise ValueError(f"{name}: expected square matrices (..., {what}, {what}), got shape {c.shape}")
    c64 = np.asarray(c, dtype=np.float64)
    ct = np.swapaxes(c64, -1, -2)
    if np.any(np.abs(c64 - ct) > _symmetry_tolerance(c64, ct, np)):
        raise ValueError(f"{name}: expected symmetric matrices")
    return c64


def _has_cholesky(c64: np.ndarray) -> bool:
    try:  # a Cholesky factor exists iff positive-definite: the cheap test, eigenvalues only after
        np.linalg.cholesky(c64)
        return True
    except np.linalg.LinAlgError:
        return False


def spd(name: str, c: ArrayLike, tol: float = 0.0) -> np.ndarray:
    """Check that ``c (..., D, D)`` holds symmetric positive-definite matrices (eigenvalues > tol)."""
    c64 = _symmetric64(name, c, "D")
    if tol == 0.0 and _has_cholesky(c64):
        return np.asarray(c)
    eig = np.linalg.eigvalsh(c64)
    if not np.all(eig > tol):
        raise ValueError(f"{name}: expected positive-definite matrices, smallest eigenvalue {eig.min():.3g}")
    return np.asarray(c)


def psd(name: str, c: ArrayLike) -> np.ndarray:
    """Check that ``c (..., n, n)`` holds symmetric positive semi-definite matrices (eigenvalues
    >= -1e-8 max(1, max |c|))."""
    c64 = _symmetric64(name, c, "n")
    if _has_cholesky(c64):
        return np.asarray(c)
    eig = np.linalg.eigvalsh(c64)
    if not np.all(eig >= -1e-8 * max(1.0, float(np.abs(c64).max()))):
        raise ValueError(f"{name}: expected positive semi-definite matrices, smallest eigenvalue {eig.min():.3g}")
    return np.asarray(c)


def probabilities(name: str, p: ArrayLike, axis: int = -1, atol: float = 1e-4) -> np.ndarray:
    """Check that ``p`` is non-negative and sums to one along ``axis``."""
    p = array(name, p)
    if np.any(p < 0):
        raise ValueError(f"{name}: expected non-negative probabilities")
    if not np.all(np.abs(p.sum(axis=axis) - 1.0) <= atol + 1e-5):  # np.allclose's test, written out
        raise ValueError(f"{name}: expected probabilities that sum to 1 along axis {axis}")
    return p


def lengths(name: str, lengths_: ArrayLike | None, n: int, t_max: int) -> np.ndarray:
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


# Types seen to be concrete arrays or scalars (a JAX array's type is one, a tracer's never is:
# tracers subclass jax.core.Tracer); filled on first sight, so that the common case is one set
# look-up per argument.
_CONCRETE_TYPES = {np.ndarray, float, int, complex, bool, type(None)}


def is_concrete(*xs: Any) -> bool:
    """True when no argument is a JAX tracer, i.e. values can be checked on the host.

    Public functions that must also run under ``jit`` / ``vmap`` validate only when this holds.
    """
    for x in xs:
        if type(x) in _CONCRETE_TYPES:
            continue
        if isinstance(x, jax.core.Tracer):
            return False
        if isinstance(x, (jax.Array, np.generic)):
            _CONCRETE_TYPES.add(type(x))
            continue
        if isinstance(x, tuple):  # models (NamedTuples): no pytree walk
            if is_concrete(*x):
                continue
            return False
        if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x)):
            return False
    return True


def boundary_jit(fn: Callable | None = None, *, static_argnames: Sequence[str] = ()) -> Callable:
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
        if is_concrete(*args, *kwargs.values()):
            return jitted(*args, **kwargs)
        return fn(*args, **kwargs)

    call.jitted = jitted
    return call


def length(name: str, n: ArrayLike | None, t_max: int) -> ArrayLike | None:
    """A valid-steps count: None (all t_max) or an integer in 1..t_max. Traced values pass (their
    range cannot be seen; jitted code clamps). Returns n unchanged."""
    if n is None or not is_concrete(n):
        return n
    a = np.asarray(n)
    if a.ndim != 0 or not (
        np.issubdtype(a.dtype, np.integer)
        or (np.issubdtype(a.dtype, np.floating) and np.isfinite(a) and a == np.round(a))
    ):
        raise ValueError(f"{name}: expected an integer in 1..{t_max} (the number of valid steps), got {n!r}")
    if not 1 <= int(a) <= t_max:
        raise ValueError(f"{name}: expected an integer in 1..{t_max} (the number of valid steps of x), got {int(a)}")
    return n


def as_array(a: ArrayLike) -> jax.Array | np.ndarray:
    """a unchanged when it already is a JAX or NumPy array (no copy, no dispatch), else jnp.asarray."""
    return a if isinstance(a, (jax.Array, np.ndarray)) else jnp.asarray(a)


def sequence(name: str, x: ArrayLike, dim: int, values: bool = True) -> None:
    """One sequence x (T, dim) with T >= 1: shapes always (static), finiteness when concrete
    (and values)."""
    shape = shape_of(x)
    if len(shape) != 2 or shape[-1] != dim or shape[0] < 1:
        raise ValueError(f"{name}: expected shape (T, {dim}) with T >= 1, one sequence, got {shape}")
    if values and is_concrete(x):
        a = np.asarray(x)
        if a.dtype.kind not in "biuf" or (a.dtype.kind == "f" and a.dtype.itemsize < 4) or not all_finite(a):
            array(name, x)  # raises, naming the argument


_PASSED: dict = {}
_PASSED_SIZE = 256
_SCALARS = (bool, int, float, complex, str)


_JAX_VALUE_TYPES: set = set()  # concrete JAX array types, filled on first sight


def _is_jax_value(a) -> bool:
    if type(a) in _JAX_VALUE_TYPES:
        return True
    if isinstance(a, jax.Array) and not isinstance(a, jax.core.Tracer):
        _JAX_VALUE_TYPES.add(type(a))
        return True
    return False


def once(check: Callable, tree: Any, *args: Any) -> None:
    """``check(tree, *args)`` unless it already passed on these very JAX arrays (same objects).

    A JAX array is immutable, so an array validated once stays valid: a loop that scores one model
    on many sequences validates it once, and a public function's later calls cost what the work
    costs. Python scalars among the leaves (a model's static horizon, say) are immutable too and
    enter the cache key by value. Trees holding anything else (NumPy arrays are mutable; tracers
    have no values) are checked every time, as are calls with unhashable ``args``.

    The key holds the arrays' ids and the cache weak references only, so it keeps no array alive;
    each weak reference removes its entry when its array dies, before the id can be reused, so
    an entry present is one whose arrays are all alive: the very objects that passed. At most
    256 entries; the oldest go first.
    """
    if type(tree) in _JAX_VALUE_TYPES:  # one array: no tree walk
        leaves, treedef, ids = (tree,), None, (id(tree),)
    elif isinstance(tree, tuple) and tree and _JAX_VALUE_TYPES.issuperset(map(type, tree)):  # a model
        leaves, treedef, ids = tree, type(tree), tuple(map(id, tree))
    else:
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        ids = []
        for a in leaves:
            if _is_jax_value(a):
                ids.append(id(a))
            elif type(a) in _SCALARS:
                ids.append((type(a), a))
            else:
                check(tree, *args)
                return
        if not leaves:
            check(tree, *args)
            return
        ids = tuple(ids)
    key = (check, treedef, ids, args)
    try:
        if key in _PASSED:
            return
    except TypeError:  # unhashable args: no caching
        check(tree, *args)
        return
    check(tree, *args)
    forget = lambda _, key=key, passed=_PASSED: passed.pop(key, None)  # bound: safe at exit too
    _PASSED[key] = tuple(weakref.ref(a, forget) for a in leaves if _is_jax_value(a))
    while len(_PASSED) > _PASSED_SIZE:
        _PASSED.pop(next(iter(_PASSED)), None)


def _spd_of(c, name: str, tol: float) -> None:
    spd(name, c, tol)


def _psd_of(c, name: str) -> None:
    psd(name, c)


def _finite_of(a, name: str) -> None:
    array(name, a)


def spd_once(name: str, c: ArrayLike, tol: float = 0.0) -> None:
    """``spd(name, c, tol)``, skipped when these very JAX arrays already passed it (see ``once``)."""
    once(_spd_of, c, name, tol)


def psd_once(name: str, c: ArrayLike) -> None:
    """``psd(name, c)``, skipped when these very JAX arrays already passed it (see ``once``)."""
    once(_psd_of, c, name)


def finite_once(name: str, a: ArrayLike) -> None:
    """``array(name, a)`` (numeric, non-empty, finite), skipped when ``a`` is a JAX array that
    already passed it (see ``once``)."""
    once(_finite_of, a, name)
