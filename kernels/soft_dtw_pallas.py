"""Soft-DTW as one fused Pallas kernel per direction: each pair's whole DP in one GPU thread.

The same function as ``jaxtele.kernels.soft_dtw.soft_dtw`` without a band (Cuturi and Blondel
2017; R[0, 0] = 0, borders BIG, squared Euclidean costs), for batches on a GPU, where the
lax.scan wavefront launches a few kernels per anti-diagonal and is bound by those launches.

Layout. A program owns ``pairs`` pairs (one per lane of its warps; batch-minor blocks
(rows, D, pairs)), and each lane walks its pair's DP row by row. Columns are cut into strips of
``strip`` columns: within a strip the previous row lives in registers (the strip's cells are a
static, unrolled loop, so nothing is indexed at run time), and the column at a strip's right edge
goes through a small (rows, pairs) buffer in device memory to the next strip; only the lane that
wrote it reads it back, so no barrier is needed. ``rows_per_step`` rows are unrolled per loop
iteration: their cells are independent along anti-diagonals, which lets the compiler overlap the
dependent exp/log chains of neighbouring rows. Each loop iteration loads the next one's inputs
(x and the strip's left column forward, a row of the stored R backward), so that a row never
waits on its own loads: with one thread per pair, small batches leave too few warps per SM to
hide that latency otherwise.

Per cell the forward pass spends 2 exp and 1 log: softmin of (a, b, c) is
min - gamma log(1 + exp((min - mid)/gamma) + exp((min - max)/gamma)), the order statistics from a
min/max network (exact, no cancellation).

Gradient. The forward pass of ``jax.vjp`` stores R (4 bytes per cell); the backward kernel walks
the pair in reverse (strips right to left, rows bottom to top) with Cuturi and Blondel's
recursion E[i,j] = E[i+1,j] w_up + E[i,j+1] w_left + E[i+1,j+1] w_diag, recomputing the softmin
weights of each cell's in-edges from the stored R of its predecessors (the same float32 numbers
the forward pass used), and accumulates dx_i = sum_j 2 E_ij (x_i - y_j) per row and
dy_j = -sum_i 2 E_ij (x_i - y_j) per strip column in registers: E is never stored. What crosses a
strip boundary is E's contribution to the column left of it, one number per row.

Wavefront layout (``Settings(threads=T)``, T > 1). One thread per pair leaves a card mostly
idle below about 100,000 pairs (10,000 pairs are 313 one-warp programs on 132 SMs), and each
thread's dependent exp / log chain then sets the time. Here the T threads of a pair each own a
strip of w = ceil(M / T) columns and run as a pipeline: at step k thread t computes row
k - t + 1 of its strip, from its own previous row (registers) and the right-edge value its left
neighbour computed at step k - 1, so the N + T - 1 steps keep T cells of a pair in flight. The
edge values go through a small double-buffered block of device memory (written, then a barrier
of the program's threads, then read: a program holds whole pairs, so no other synchronisation is
needed); threads before their first row compute from the border (BIG) values and reproduce the
border. Arrays are program-major, (programs, ..., T, P), so that the T x P values a program
stores per cell are contiguous; x is stored reversed, so that the T threads' rows at a step are
one contiguous slice of it. The backward pass runs the steps in reverse with the roles mirrored:
each thread sends its left neighbour E's inflow into the neighbour's last column and the row's
running sum of dx, so thread 0 ends each row with the whole row's dx.

Limits: no Sakoe-Chiba band, no gradient in gamma (a static float here), reverse mode only, and
one level of ``vmap`` (the batch is the vmapped axis; the residual R is kept in the kernel's own
layout and marked unbatched). ``interpret=True`` runs the same kernels through the Pallas
interpreter (CPU tests); otherwise they compile through Triton.
"""

from __future__ import annotations

from functools import cache, partial

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plt

__all__ = ["BIG", "soft_dtw", "soft_dtw_batch", "Settings", "DEFAULT", "max_points"]

BIG = 1e30
"""Stands in for +inf on the borders (as in ``jaxtele.kernels.soft_dtw``)."""

_INDEX_LIMIT = 2**31  # offsets into R (rows x columns x pairs of one launch) stay inside int32
_MAX_THREADS = 1024  # threads of one program (a CUDA block)


class Settings(tuple):
    """(pairs per program, forward strip width, backward strip width, rows per step, warps,
    interpret, fast, chunk, threads): static kernel settings; hashable. interpret None: on any
    backend but the GPU. fast: the GPU's approximate ex2 / lg2 / rcp instructions (relative error
    about 2^-22) instead of libdevice's exp / log / division; the interpreter always uses the
    exact ones. chunk: the most pairs per kernel launch; None: the most whose offsets into the
    stored R fit in int32 (131,040 pairs at 128 x 128); a batch above it runs as equal launches
    (tests set it small to exercise that path). threads: GPU threads per pair, a power of 2; 1:
    the strip layout (one thread walks its pair's strips); above 1: the wavefront layout (each
    thread owns one column strip of width ceil(M / threads), and the threads of a pair run as a
    pipeline one row apart; strip is then the widest such strip, more threads being taken where
    M / threads would exceed it, strip_bwd and rows_per_step are unused, and warps is
    pairs x threads / 32)."""

    def __new__(cls, pairs=32, strip=32, strip_bwd=16, rows_per_step=2, warps=1, interpret=None, fast=True, **rest):
        chunk, threads = rest.pop("chunk", None), rest.pop("threads", 1)
        if rest:
            raise TypeError(f"settings: unknown {sorted(rest)}")
        if threads < 1 or threads & (threads - 1):
            raise ValueError(f"settings: threads must be a power of 2, got {threads}")
        return super().__new__(cls, (pairs, strip, strip_bwd, rows_per_step, warps, interpret, fast, chunk, threads))

    pairs = property(lambda s: s[0])
    strip = property(lambda s: s[1])
    strip_bwd = property(lambda s: s[2])
    rows_per_step = property(lambda s: s[3])
    warps = property(lambda s: s[4])
    interpret = property(lambda s: s[5])
    fast = property(lambda s: s[6])
    chunk = property(lambda s: s[7])
    threads = property(lambda s: s[8])


# The wavefront layout at 16 threads per pair of strips of at most 8 columns, 2 pairs per
# one-warp program: the fastest value+grad of the settings profiled at 10,000 pairs of
# 128 x 128 x 3 on an H200 (1.30 ms, 127 Gcells/s; 16 threads of 8 columns), and a cold compile of
# about 1 s (value) and 5 s (value+grad), against 21 s for value+grad at strips of 16
# (experiments/BENCHMARKS.md, "Soft-DTW, the wavefront layout")
DEFAULT = Settings(pairs=2, strip=8, strip_bwd=8, threads=16)


def max_points(settings: Settings = DEFAULT) -> float:
    """The longest sequence the settings take: the wavefront layout's 1,024 threads per program
    times its strip; the strip layout has no limit (inf)."""
    return _MAX_THREADS * settings.strip if settings.threads > 1 else float("inf")


def _interpret(st: Settings) -> bool:
    return jax.default_backend() != "gpu" if st.interpret is None else bool(st.interpret)


def _fast(st: Settings) -> bool:
    return bool(st.fast) and not _interpret(st)


def _params(st: Settings):
    if _interpret(st):
        return {}
    return {"compiler_params": plt.CompilerParams(num_warps=st.warps, num_stages=1)}


def _padded(n, m, st: Settings):
    """(rows, columns) of the padded grid: rows a multiple of rows_per_step, columns of the
    forward strip width (a multiple of the backward one)."""
    if st.strip % st.strip_bwd:
        raise ValueError(f"settings: strip {st.strip} must be a multiple of strip_bwd {st.strip_bwd}")
    g = st.rows_per_step
    return -(-n // g) * g, -(-m // st.strip) * st.strip


# ------------------------------------------------------------------------------------------------
# kernels (one program: refs of blocks (rows, D, P) / (columns, D, P) / (rows, columns, P))


_LOG2E = 1.4426950408889634
_LN2 = 0.6931471805599453


def _asm(op, v):
    return plt.elementwise_inline_asm(
        f"{op}.approx.ftz.f32 $0, $1;",
        args=[v],
        constraints="=r,r",
        pack=1,
        result_shape_dtypes=[jax.ShapeDtypeStruct(v.shape, v.dtype)],
    )[0]


def _ex2(v, fast):
    return _asm("ex2", v) if fast else jnp.exp2(v)


def _lg2(v, fast):
    return _asm("lg2", v) if fast else jnp.log2(v)


def _rcp(v, fast):
    return _asm("rcp", v) if fast else 1.0 / v


def _softmin3(a, b, c, inv2, gam2, fast):
    """softmin_gamma(a, b, c) in base 2: inv2 = log2(e) / gamma, gam2 = gamma ln 2."""
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    mn = jnp.minimum(lo, c)
    mx = jnp.maximum(hi, c)
    md = jnp.maximum(lo, jnp.minimum(hi, c))
    z = 1.0 + _ex2((mn - md) * inv2, fast) + _ex2((mn - mx) * inv2, fast)
    return mn - gam2 * _lg2(z, fast)


def _fwd_row(prev, corner, left, xi, ys, inv2, gam2, fast):
    """R of one row's cells j0 + 1 .. j0 + len(prev) from the row above (prev), R[i - 1, j0]
    (corner), R[i, j0] (left), x_i and the columns' y (lists over the D coordinates)."""
    new, dgl, l = [], corner, left
    for u, yj in zip(prev, ys):
        c = sum((a - b) ** 2 for a, b in zip(xi, yj))
        r = jnp.minimum(c + _softmin3(dgl, u, l, inv2, gam2, fast), BIG)
        new.append(r)
        dgl, l = u, r
    return new


def _fwd_kernel(x_ref, y_ref, v_ref, b_ref, *r_ref, n, m, strip, g, inv2, gam2, fast):
    """Value R[n, m] of each lane's pair; with r_ref, every R[i, j] (i, j >= 1) stored.

    Strips and row groups are loops (traced once); the cells of a row group are unrolled."""
    keep = bool(r_ref)
    np_, d, p = x_ref.shape
    n_strips = (m - 1) // strip + 1  # the strip holding column m is the last
    big = jnp.full((p,), BIG, jnp.float32)
    t_m = (m - 1) % strip

    def strip_body(s, val):
        j0 = s * strip
        first, last = s == 0, s == n_strips - 1
        ys = [[y_ref[j0 + t, k, :] for k in range(d)] for t in range(strip)]

        def row_in(i):
            """(x_i, R[i + 1, j0]) of a traced 0-based row i (clamped: the prefetch past the
            last row group reads the last row and is never used)."""
            i = jnp.minimum(i, np_ - 1)
            return [x_ref[i, k, :] for k in range(d)], jnp.where(first, big, b_ref[i, :])

        def body(it, carry):
            prev, corner, val, pre = carry
            prev = list(prev)
            # the next row group's inputs are loaded one group ahead: with few warps per SM
            # (small batches) nothing else hides the load latency before a row's first cell
            ahead = tuple(row_in((it + 1) * g + gg) for gg in range(g))
            for gg in range(g):
                i = it * g + gg  # 0-based row: R row i + 1
                xi, left = pre[gg]  # x_i, R[i + 1, j0]
                new = _fwd_row(prev, corner, left, xi, ys, inv2, gam2, fast)
                if keep:
                    for t in range(strip):
                        r_ref[0][i, j0 + t, :] = new[t]
                b_ref[i, :] = new[-1]  # R[i + 1, j0 + strip] for the next strip
                val = jnp.where(last & (i == n - 1), new[t_m], val)
                prev, corner = new, left
            return tuple(prev), corner, val, ahead

        corner0 = jnp.where(first, 0.0, big)  # R[0, j0]
        pre0 = tuple(row_in(jnp.int32(gg)) for gg in range(g))
        return lax.fori_loop(0, np_ // g, body, (tuple([big] * strip), corner0, val, pre0))[2]

    v_ref[...] = lax.fori_loop(0, n_strips, strip_body, big)


def _bwd_row(up, lft, above, cur, xi, ys, dx, dy, end, inv2, fast):
    """One row of the backward recursion over a strip's cells j0 + 1 .. j0 + S, right to left.

    up: E's inflow into each cell from the row below; lft: the inflow into the last cell from
    the right; above, cur: [R[., j0], R[., j0 + 1 .. j0 + S]] of the rows i - 1 and i; dx: the
    row's running sum over D coordinates, dy: per cell, the column's (both lists, accumulated);
    end: (cell, condition) where E[n, m] = 1 is set. Returns (the inflow into the row above per
    cell, the diagonal inflow into (i - 1, j0), the left inflow into (i, j0), dx, dy)."""
    zero = jnp.zeros_like(lft)
    width = len(up)
    new_up, dx, dy, dg_out = [zero] * width, list(dx), [list(v) for v in dy], zero
    for c in range(width - 1, -1, -1):
        e = up[c] + lft
        if c == end[0]:
            e = jnp.where(end[1], 1.0, e)  # E[n, m] = 1
        a, b, cc = above[c], above[c + 1], cur[c]
        mn = jnp.minimum(jnp.minimum(a, b), cc)
        ea, eb, ec = (_ex2((mn - v) * inv2, fast) for v in (a, b, cc))
        rz = e * _rcp(ea + eb + ec, fast)
        new_up[c] = new_up[c] + eb * rz  # to (i-1, j)
        if c >= 1:
            new_up[c - 1] = new_up[c - 1] + ea * rz  # to (i-1, j-1)
        else:
            dg_out = ea * rz  # to (i-1, j0), the strip on the left
        lft = ec * rz  # to (i, j-1)
        for k, (xk, yk) in enumerate(zip(xi, ys[c])):
            g = 2.0 * e * (xk - yk)
            dx[k] = dx[k] + g
            dy[c][k] = dy[c][k] - g
    return new_up, dg_out, lft, dx, dy


def _bwd_start(cur, above, d):
    """The backward loop's first carry: R of the last row and the one above it ([R[., j0]] + a
    strip's S cells), and zeros for the inflow from below, the diagonal inflow and dy (S x D)."""
    zero = jnp.zeros_like(cur[0])
    width = len(cur) - 1
    return tuple(cur), tuple(above), tuple([zero] * width), zero, tuple(tuple([zero] * d) for _ in range(width))


def _bwd_kernel(x_ref, y_ref, r_ref, dx_ref, dy_ref, b_ref, *, n, m, strip, inv2, fast):
    """dR[n, m]/dx, /dy of each lane's pair from the stored R (see the module docstring)."""
    _, d, p = x_ref.shape
    n_strips = (m - 1) // strip + 1  # strips right of column m get E = 0
    big = jnp.full((p,), BIG, jnp.float32)
    zero = jnp.zeros((p,), jnp.float32)
    t_m = (m - 1) % strip
    for j in range(n_strips * strip, y_ref.shape[0]):
        for k in range(d):
            dy_ref[j, k, :] = zero

    def strip_body(kk, _):
        s = n_strips - 1 - kk  # right to left
        j0 = s * strip
        first = kk == 0
        ys = [[y_ref[j0 + t, k, :] for k in range(d)] for t in range(strip)]

        def r_row(i):
            """R[i, j0 .. j0+strip] for a traced row i in -1..n (row 0 is the border; row -1, the
            prefetch past the top, reads row 1 and is never used)."""
            ii = jnp.maximum(i - 1, 0)
            top = i == 0
            vals = [jnp.where(top, big, r_ref[ii, j0 + t, :]) for t in range(strip)]
            inner = r_ref[ii, jnp.maximum(j0 - 1, 0), :]
            c0 = jnp.where(s == 0, jnp.where(top, 0.0, big), jnp.where(top, big, inner))
            return [c0] + vals

        def body(q, carry):
            cur, above, up, dgp, dy = carry
            i = n - q  # 1-based row
            # the next row's R is loaded one row ahead: with few warps per SM (small batches)
            # nothing else hides the load latency, and this row's cells need none of it
            ahead = r_row(i - 2)
            xi = [x_ref[i - 1, k, :] for k in range(d)]
            lft = jnp.where(first, zero, b_ref[i - 1, :])
            end = (t_m, first & (i == n))
            new_up, dg_out, lft, dx, dy = _bwd_row(up, lft, above, cur, xi, ys, [zero] * d, dy, end, inv2, fast)
            b_ref[i - 1, :] = lft + dgp  # E's inflow into (i, j0) from this strip
            for k in range(d):
                dx_ref[i - 1, k, :] = jnp.where(first, dx[k], dx_ref[i - 1, k, :] + dx[k])
            return tuple(above), tuple(ahead), tuple(new_up), dg_out, tuple(tuple(v) for v in dy)

        dy = lax.fori_loop(0, n, body, _bwd_start(r_row(jnp.int32(n)), r_row(jnp.int32(n - 1)), d))[4]
        for t in range(strip):
            for k in range(d):
                dy_ref[j0 + t, k, :] = dy[t][k]
        return 0

    lax.fori_loop(0, n_strips, strip_body, 0)


# ------------------------------------------------------------------------------------------------
# launches: batch-minor arrays (rows, D, B) with B a multiple of the pairs per program


def _fwd_call(xt, yt, n, m, gamma, keep, st: Settings):
    np_, d, bsz = xt.shape
    mp = yt.shape[0]
    p = st.pairs
    kern = partial(
        _fwd_kernel,
        n=n,
        m=m,
        strip=st.strip,
        g=st.rows_per_step,
        inv2=_LOG2E / gamma,
        gam2=gamma * _LN2,
        fast=_fast(st),
    )
    out_shape = [jax.ShapeDtypeStruct((bsz,), jnp.float32), jax.ShapeDtypeStruct((np_, bsz), jnp.float32)]
    out_specs = [pl.BlockSpec((p,), lambda b: (b,)), pl.BlockSpec((np_, p), lambda b: (0, b))]
    if keep:
        out_shape.append(jax.ShapeDtypeStruct((np_, mp, bsz), jnp.float32))
        out_specs.append(pl.BlockSpec((np_, mp, p), lambda b: (0, 0, b)))
    outs = pl.pallas_call(
        kern,
        out_shape=tuple(out_shape),
        grid=(bsz // p,),
        in_specs=[pl.BlockSpec((np_, d, p), lambda b: (0, 0, b)), pl.BlockSpec((mp, d, p), lambda b: (0, 0, b))],
        out_specs=tuple(out_specs),
        interpret=_interpret(st),
        **_params(st),
    )(xt, yt)
    return outs[0], (outs[2] if keep else None)


def _bwd_call(xt, yt, r, n, m, gamma, st: Settings):
    np_, d, bsz = xt.shape
    mp = yt.shape[0]
    p = st.pairs
    kern = partial(_bwd_kernel, n=n, m=m, strip=st.strip_bwd, inv2=_LOG2E / gamma, fast=_fast(st))
    dx, dy, _ = pl.pallas_call(
        kern,
        grid=(bsz // p,),
        out_shape=(
            jax.ShapeDtypeStruct((np_, d, bsz), jnp.float32),
            jax.ShapeDtypeStruct((mp, d, bsz), jnp.float32),
            jax.ShapeDtypeStruct((np_, bsz), jnp.float32),
        ),
        in_specs=[
            pl.BlockSpec((np_, d, p), lambda b: (0, 0, b)),
            pl.BlockSpec((mp, d, p), lambda b: (0, 0, b)),
            pl.BlockSpec((np_, mp, p), lambda b: (0, 0, b)),
        ],
        out_specs=(
            pl.BlockSpec((np_, d, p), lambda b: (0, 0, b)),
            pl.BlockSpec((mp, d, p), lambda b: (0, 0, b)),
            pl.BlockSpec((np_, p), lambda b: (0, b)),
        ),
        interpret=_interpret(st),
        **_params(st),
    )(xt, yt, r)
    return jnp.transpose(dx, (2, 0, 1))[:, :n], jnp.transpose(dy, (2, 0, 1))


def _launches(bsz, limit, p):
    """(launches, pairs per launch) for a batch of bsz: equal launches, each a multiple of the
    pairs per program p and at most limit pairs (the settings' chunk, or what keeps the offsets
    into the stored R inside int32)."""
    limit = max(p, limit // p * p)
    bpad = -(-bsz // p) * p
    k = -(-bpad // limit)
    per_launch = -(-bpad // k)
    return k, -(-per_launch // p) * p


def _layout(x, y, st: Settings):
    """Batch-leading (B, N, D), (B, M, D) -> per launch, padded batch-minor (rows, D, C)."""
    bsz, n, _ = x.shape
    m = y.shape[1]
    np_, mp = _padded(n, m, st)
    k, c = _launches(bsz, st.chunk if st.chunk is not None else _INDEX_LIMIT // (np_ * mp) - 1, st.pairs)
    x = jnp.pad(x.astype(jnp.float32), ((0, k * c - bsz), (0, np_ - n), (0, 0)))
    y = jnp.pad(y.astype(jnp.float32), ((0, k * c - bsz), (0, mp - m), (0, 0)))
    xt, yt = jnp.transpose(x, (1, 2, 0)), jnp.transpose(y, (1, 2, 0))
    return [(xt[..., a * c : (a + 1) * c], yt[..., a * c : (a + 1) * c]) for a in range(k)]


def _fwd_batch(x, y, gamma, keep, st: Settings):
    """(values (B,), R (launches, ...) or None), in the layout of the settings (threads 1: the
    strip layout, else the wavefront layout). R is one array whatever the number of launches:
    the residual of the custom-vmapped forward must have the unbatched call's pytree structure
    (one launch), so several launches' R are stacked (a copy, only above the chunk)."""
    n, m = x.shape[1], y.shape[1]
    layout, call = (_wave_layout, _wave_fwd_call) if st.threads > 1 else (_layout, _fwd_call)
    vals, rs = [], []
    for xt, yt in layout(x, y, st):
        v, r = call(xt, yt, n, m, gamma, keep, st)
        vals.append(v)
        rs.append(r)
    value = jnp.concatenate(vals)[: x.shape[0]]
    if not keep:
        return value, None
    return value, (rs[0][None] if len(rs) == 1 else jnp.stack(rs))


def _bwd_batch(x, y, r, g, gamma, st: Settings):
    bsz, n, _ = x.shape
    m = y.shape[1]
    layout, call = (_wave_layout, _wave_bwd_call) if st.threads > 1 else (_layout, _bwd_call)
    dxs, dys = [], []
    for a, (xt, yt) in enumerate(layout(x, y, st)):
        dx, dy = call(xt, yt, r[a], n, m, gamma, st)
        dxs.append(dx)
        dys.append(dy)
    dx = jnp.concatenate(dxs)[:bsz]
    dy = jnp.concatenate(dys)[:bsz, :m]
    return dx * g[:, None, None], dy * g[:, None, None]


# ------------------------------------------------------------------------------------------------
# the wavefront layout: T threads per pair, thread t owning columns t w + 1 .. t w + w; all
# blocks program-major (programs, ..., T, P) so that a program's T x P values of one cell are
# contiguous


def _wave_geometry(n, m, st: Settings):
    """(T, w, K, P): threads per pair (the settings' threads, or more where M / T would exceed
    the settings' strip: the unrolled row of w cells is what compiles and what lives in
    registers), columns per thread, pipeline steps (n + T - 1; thread t works on row k - t + 1
    at step k), pairs per program (the settings', fewer where P T would pass a program's 1,024
    threads)."""
    t = max(st.threads, 1 << max(0, (-(-m // st.strip) - 1).bit_length()))
    if t > _MAX_THREADS:
        raise ValueError(f"x, y: {m} points are more than the wavefront layout's {_MAX_THREADS} strips of {st.strip}")
    return t, -(-m // t), n + t - 1, max(1, min(st.pairs, _MAX_THREADS // t))


def _thread_index(t, p):
    """(T, P) int32: the thread's column-strip index t of each lane."""
    return lax.broadcast_in_dim(lax.iota(jnp.int32, t), (t, p), (0,))


def _fill(ref, runs, p, value, *channel):
    """ref[a, *channel, s : s + r, :] = value for (a, s, r) in runs (blocks of T or 1 rows: a
    Triton block's sizes are powers of 2)."""
    for a, start, rows in runs:
        ref[(a, *channel, pl.ds(start, rows), slice(None))] = jnp.full((rows, p), value, jnp.float32)


def _parity(k):
    """k mod 2 of a traced int32 step, the double buffer's slot."""
    return lax.bitwise_and(k, lax.convert_element_type(1, k.dtype))


def _barrier(interpret):
    # the interpreter runs a program's block as one array program, in order: nothing to wait for
    if not interpret:
        plt.debug_barrier()


def _wave_fwd_kernel(x_ref, y_ref, v_ref, ex_ref, *r_ref, n, m, w, inv2, gam2, fast, interpret):
    """Forward pass of a program's P pairs, T threads each: x_ref (n + 2T - 2, D, T... ) see
    ``_wave_layout``; v_ref (T, P) (the value sits in thread (M-1) // w); ex_ref (2, T + 1, P):
    the right-edge R of each thread's row for its right neighbour, double-buffered by step
    parity, slot 0 the border; with r_ref (K, w + 1, T, P): R of every cell and, in slot w, the
    left column each thread received."""
    keep = bool(r_ref)
    _, d, t, p = y_ref.shape
    k_steps = n + t - 1
    tid = _thread_index(t, p)
    big = jnp.full((t, p), BIG, jnp.float32)
    t_m, c_m = (m - 1) // w, (m - 1) % w
    ys = [[y_ref[c, k, :, :] for k in range(d)] for c in range(w)]
    _fill(ex_ref, [(0, 0, t), (0, t, 1), (1, 0, 1)], p, BIG)
    _barrier(interpret)

    def x_at(k):
        """x of each thread's row at step k (x_ref is x reversed: thread t gets x_{k - t})."""
        k = jnp.minimum(k, k_steps - 1)
        return [x_ref[pl.ds(n + t - 2 - k, t), kk, :] for kk in range(d)]

    def body(k, carry):
        prev, corner, val, xi = carry
        left = ex_ref[_parity(k), pl.ds(0, t), :]  # R[i, t w] from the left neighbour's last step
        ahead = x_at(k + 1)
        new = _fwd_row(prev, corner, left, xi, ys, inv2, gam2, fast)
        if keep:
            for c in range(w):
                r_ref[0][k, c, :, :] = new[c]
            r_ref[0][k, w, :, :] = left
        ex_ref[_parity(k + 1), pl.ds(1, t), :] = new[-1]
        val = jnp.where((tid == t_m) & (k == n - 1 + t_m), new[c_m], val)
        _barrier(interpret)
        return tuple(new), left, val, ahead

    corner0 = jnp.where(tid == 0, 0.0, big)  # R[0, t w]
    out = lax.fori_loop(0, k_steps, body, (tuple([big] * w), corner0, big, x_at(jnp.int32(0))))
    v_ref[...] = out[2]


def _wave_bwd_kernel(x_ref, y_ref, r_ref, dx_ref, dy_ref, ex_ref, *, n, m, w, inv2, fast, interpret):
    """Backward pass from the stored R (see ``_wave_fwd_kernel``): the steps in reverse, each
    thread sending its left neighbour, per row, E's inflow into the neighbour's last column and
    the row's running sum of dx (thread 0 holds the whole row's dx and stores it); dx_ref
    (K, D, P) (row k + 1 at k), dy_ref (w, D, T, P), ex_ref (2, 1 + D, T + 1, P), slot T the
    border."""
    _, d, t, p = y_ref.shape
    k_steps = n + t - 1
    tid = _thread_index(t, p)
    big = jnp.full((t, p), BIG, jnp.float32)
    zero = jnp.zeros((t, p), jnp.float32)
    t_m, c_m = (m - 1) // w, (m - 1) % w
    ys = [[y_ref[c, k, :, :] for k in range(d)] for c in range(w)]
    for j in range(1 + d):
        _fill(ex_ref, [(0, 0, t), (0, t, 1), (1, t, 1)], p, 0.0, j)
    _barrier(interpret)

    def r_row(k):
        """[R[i, t w], R[i, t w + 1 .. t w + w]] of each thread's row i = k - t + 1 at step k;
        row 0 (k == t - 1) is the border (R[0, 0] = 0); earlier steps are never used."""
        kk = jnp.maximum(k, 0)
        top = k - tid == -1
        c0 = jnp.where(top, jnp.where(tid == 0, 0.0, big), r_ref[kk, w, :, :])
        return [c0] + [jnp.where(top, big, r_ref[kk, c, :, :]) for c in range(w)]

    def x_at(k):
        k = jnp.maximum(k, 0)
        return [x_ref[pl.ds(n + t - 2 - k, t), kk, :] for kk in range(d)]

    def body(q, carry):
        cur, above, up, dgp, dy = carry
        k = k_steps - 1 - q
        active = k >= tid  # rows i >= 1; above the grid E is 0
        xi = x_at(k)
        ahead = r_row(k - 2)
        inflow = [ex_ref[_parity(q), j, pl.ds(1, t), :] for j in range(1 + d)]
        lft = jnp.where(active, inflow[0], zero)
        up = [jnp.where(active, v, zero) for v in up]
        end = (c_m, (tid == t_m) & (k == n - 1 + t_m))
        new_up, dg_out, lft, dx, dy = _bwd_row(up, lft, above, cur, xi, ys, inflow[1:], dy, end, inv2, fast)
        ex_ref[_parity(q + 1), 0, pl.ds(0, t), :] = lft + dgp
        for kk in range(d):
            ex_ref[_parity(q + 1), 1 + kk, pl.ds(0, t), :] = dx[kk]
            dx_ref[k, kk, :] = jnp.sum(jnp.where(tid == 0, dx[kk], 0.0), axis=0)
        _barrier(interpret)
        return tuple(above), tuple(ahead), tuple(new_up), dg_out, tuple(tuple(v) for v in dy)

    start = _bwd_start(r_row(jnp.int32(k_steps - 1)), r_row(jnp.int32(k_steps - 2)), d)
    dy = lax.fori_loop(0, k_steps, body, start)[4]
    for c in range(w):
        for kk in range(d):
            dy_ref[c, kk, :, :] = dy[c][kk]


def _wave_params(st: Settings, threads):
    """Compiler parameters for programs of ``threads`` threads (T P)."""
    if _interpret(st):
        return {}
    warps = max(1, threads // 32)
    return {"compiler_params": plt.CompilerParams(num_warps=warps, num_stages=1)}


def _spec(shape):
    """A program's block of a program-major array (programs,) + shape."""
    return pl.BlockSpec((None,) + shape, lambda b: (b,) + (0,) * len(shape))


def _wave_layout(x, y, st: Settings):
    """Batch-leading (B, N, D), (B, M, D) -> per launch (xp (G, N + 2T - 2, D, P): x reversed
    and padded, thread t at step k reading row n + T - 2 - k + t, i.e. x_{k - t}; y4 (G, w, D,
    T, P): y4[.., c, :, t, :] = y_{t w + c})."""
    bsz, n, d = x.shape
    m = y.shape[1]
    t, w, k_steps, p = _wave_geometry(n, m, st)
    chunk = st.chunk if st.chunk is not None else _INDEX_LIMIT // (k_steps * (w + 1) * t) - 1
    launches, c = _launches(bsz, chunk, p)
    total = launches * c
    x = jnp.asarray(x, jnp.float32)[:, ::-1]
    x = jnp.pad(x, ((0, total - bsz), (t - 1, t - 1), (0, 0)))
    y = jnp.pad(jnp.asarray(y, jnp.float32), ((0, total - bsz), (0, t * w - m), (0, 0)))
    xp = jnp.transpose(x.reshape(total // p, p, n + 2 * t - 2, d), (0, 2, 3, 1))
    y4 = jnp.transpose(y.reshape(total // p, p, t, w, d), (0, 3, 4, 2, 1))
    g = c // p
    return [(xp[a * g : (a + 1) * g], y4[a * g : (a + 1) * g]) for a in range(launches)]


def _wave_fwd_call(xp, y4, n, m, gamma, keep, st: Settings):
    g, _, d, t, p = y4.shape
    w = y4.shape[1]
    k_steps = n + t - 1
    interp = _interpret(st)
    kern = partial(
        _wave_fwd_kernel, n=n, m=m, w=w, inv2=_LOG2E / gamma, gam2=gamma * _LN2, fast=_fast(st), interpret=interp
    )
    shapes = [(t, p), (2, t + 1, p)] + ([(k_steps, w + 1, t, p)] if keep else [])
    outs = pl.pallas_call(
        kern,
        out_shape=tuple(jax.ShapeDtypeStruct((g,) + s, jnp.float32) for s in shapes),
        grid=(g,),
        in_specs=[_spec(xp.shape[1:]), _spec(y4.shape[1:])],
        out_specs=tuple(_spec(s) for s in shapes),
        interpret=interp,
        **_wave_params(st, t * p),
    )(xp, y4)
    value = outs[0][:, (m - 1) // w, :].reshape(-1)
    return value, (outs[2] if keep else None)


def _wave_bwd_call(xp, y4, r, n, m, gamma, st: Settings):
    g, w, d, t, p = y4.shape
    k_steps = n + t - 1
    interp = _interpret(st)
    kern = partial(_wave_bwd_kernel, n=n, m=m, w=w, inv2=_LOG2E / gamma, fast=_fast(st), interpret=interp)
    shapes = [(k_steps, d, p), (w, d, t, p), (2, 1 + d, t + 1, p)]
    dx, dy, _ = pl.pallas_call(
        kern,
        out_shape=tuple(jax.ShapeDtypeStruct((g,) + s, jnp.float32) for s in shapes),
        grid=(g,),
        in_specs=[_spec(xp.shape[1:]), _spec(y4.shape[1:]), _spec(r.shape[1:])],
        out_specs=tuple(_spec(s) for s in shapes),
        interpret=interp,
        **_wave_params(st, t * p),
    )(xp, y4, r)
    # (G, K, D, P) -> (G P, n, D); (G, w, D, T, P) -> (G P, T w, D)
    dx = jnp.transpose(dx[:, :n], (0, 3, 1, 2)).reshape(g * p, n, d)
    dy = jnp.transpose(dy, (0, 4, 3, 1, 2)).reshape(g * p, t * w, d)
    return dx, dy


# ------------------------------------------------------------------------------------------------
# the public functions: single pair, vmap runs the batched kernel


def _bcast(axis_size, in_batched, args):
    return [a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip(args, in_batched)]


@cache
def _fns(gamma, st: Settings):
    def value_one(x, y):
        return _fwd_batch(x[None], y[None], gamma, False, st)[0][0]

    def fwd_one(x, y):
        v, rs = _fwd_batch(x[None], y[None], gamma, True, st)
        return v[0], rs

    def bwd_one(x, y, rs, g):
        dx, dy = _bwd_batch(x[None], y[None], rs, g[None], gamma, st)
        return dx[0], dy[0]

    value, fwd, bwd = custom_vmap(value_one), custom_vmap(fwd_one), custom_vmap(bwd_one)

    @value.def_vmap
    def _(axis_size, in_batched, x, y):
        x, y = _bcast(axis_size, in_batched, (x, y))
        return _fwd_batch(x, y, gamma, False, st)[0], True

    @fwd.def_vmap
    def _(axis_size, in_batched, x, y):
        x, y = _bcast(axis_size, in_batched, (x, y))
        v, r = _fwd_batch(x, y, gamma, True, st)
        # R stays in the kernel's layout: the whole batch's, passed on as one unbatched value
        return (v, r), (True, False)

    @bwd.def_vmap
    def _(axis_size, in_batched, x, y, rs, g):
        if in_batched[2]:
            raise NotImplementedError("soft_dtw_pallas: one level of vmap only")
        x, y, g = _bcast(axis_size, (in_batched[0], in_batched[1], in_batched[3]), (x, y, g))
        return _bwd_batch(x, y, rs, g, gamma, st), (True, True)

    @partial(jax.custom_vjp)
    def sdtw(x, y):
        return value(x, y)

    def sdtw_fwd(x, y):
        v, rs = fwd(x, y)
        return v, (x, y, rs)

    def sdtw_bwd(res, g):
        x, y, rs = res
        return bwd(x, y, rs, g)

    sdtw.defvjp(sdtw_fwd, sdtw_bwd)
    return sdtw


def soft_dtw(x, y, gamma: float, settings: Settings = DEFAULT):
    """Soft-DTW value R[N, M] of x: (N, D), y: (M, D) (float32), gamma: a static float > 0.

    Differentiable in x and y (reverse mode); batch with one ``jax.vmap``, which runs the fused
    kernel over the batch. ``settings``: static kernel settings (``Settings``).
    """
    gamma = float(gamma)
    if not gamma > 0:
        raise ValueError(f"gamma: expected a float > 0, got {gamma!r}")
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"x, y: expected shapes (N, D) and (M, D), got {x.shape} and {y.shape}")
    x, y = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)
    if x.shape[0] > y.shape[0]:  # symmetric: the shorter sequence on the rows
        x, y = y, x
    return _fns(gamma, settings)(x, y)


def soft_dtw_batch(x, y, gamma: float, settings: Settings = DEFAULT):
    """``vmap(soft_dtw)`` over x: (B, N, D), y: (B, M, D). Returns (B,)."""
    return jax.vmap(lambda a, b: soft_dtw(a, b, gamma, settings))(x, y)
