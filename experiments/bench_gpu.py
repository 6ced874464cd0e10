"""GPU benchmarks in one process: every hot path against its floor and its peer.

    . experiments/gpu_setup.sh && python experiments/bench_gpu.py [--tiny] [--budget 530]
        [--only floors,hsmm,riccati,sweep,mjx,soft_dtw] [--dtw-sizes 10000,100000]
        [--mjx-batches 65536] [--sweep-physics kinematic] [--commit HASH] [--out DIR]
    python experiments/bench_gpu.py --render experiments/results/gpu [--commit HASH] --write
        (here, afterwards: every run's raw files copied under experiments/results/gpu/; runs of one
        card and date merge into one section per card)
    python experiments/bench_gpu.py --unrun REASON      (no GPU could be had: say so in BENCHMARKS.md)

Sections, each guarded (an exception or an out-of-memory is recorded and the next one runs) and
given a share of the time budget (SECTIONS; the defaults fit one run in 9 minutes on an H100 or
H200); raw results go to OUT/gpu_results.json after every measurement (OUT: --out, else $OUT,
else .), a log to OUT/gpu_log.txt. --tiny: tiny sizes, a CPU smoke run of every section.

floors: the card's ceilings, measured: device copy bandwidth (x + 1 over 1 GiB, bytes read +
    written), float32 matrix rate (8192^3 at precision HIGHEST, and the default precision), and
    the rate of XLA's transcendentals (a fused chain of log(1 + exp(-x)) over 16 M elements).
soft_dtw: value and value+gradient (wrt x and y) of 128 x 128 pairs in 3-D, gamma 0.1, float32,
    at 10,000 / 100,000 pairs: the fused Pallas kernel ``jaxtele.kernels.soft_dtw_pallas`` (the
    path ``jaxtele.core.dtw.soft_dtw`` takes on a GPU), ott-jax's ``SoftDTW`` and the lax.scan
    wavefront ``jaxtele.kernels.soft_dtw``; first calls split into lowering and compiling; the
    per-pair difference to ott-jax (median, 99th percentile, largest); a float64 check of a few
    pairs on the host (``float64_check``), ott-jax again at matmul precision "highest"; the
    kernel's compile and steady times at other settings (PROFILE_SETTINGS: threads per pair and
    pairs per program of the wavefront layout, unrollings of the strip layout), and its first
    calls in a new process that finds them in this run's persistent compilation cache, if time
    is left. --dtw-methods picks the methods (e.g. "jaxtele pallas,pallas one thread per pair"),
    --dtw-profile the profiled settings (none: no profile).
soft_dtw_profile (only when named): the profile alone, at every --dtw-sizes (the fastest two
    value+grad of the first size again at the others).
hsmm: the explicit-duration HSMM forward pass (``jaxtele.kernels.hsmm.forward`` vmapped over
    sequences, and ``forward_many``, the sequences innermost; K=6, Dmax=60, T=200) against its bandwidth and transcendental floors and the
    measured floor of a scan carrying its window (``scan_floor``); EM
    (``jaxtele.core.hsmm.fit``, 15 x 200 x 6, K=6, Dmax=60) with 1,000 restarts vmapped vs 1 restart.
riccati: ``jaxtele.core.lqr.riccati`` (n=6, m=3, horizon 100) vmapped over batches of problems, and
    the measured floor of a scan carrying P and writing K and P per step (``scan_floor``).
mjx: the pointing loop on the plants of MJX_SETTINGS (the shipped "mjx" plant; "mjx_fast", the
    scene's dynamics-only model, at 10 / 6 / 5 / 4 substeps): bare physics of each model at 65,536
    worlds (the ceiling, and the joint trajectories against the shipped model's), then closed-loop
    pointing trials (15 s, the paper-001 loop through ``jaxtele.engine.pipeline``) at 65,536 trials
    for the shipped settings and those named by --mjx-loop (a "+autotune0" suffix: compiled with
    XLA's autotuning off), on the same trials: wall time, lowering and compile time, trials per
    minute, the metrics with their 95 % intervals and the paired differences; then the same loop
    on the kinematic plant and the shipped plant's control period by parts, as time allows.
sweep: 100 points (arbiter.alpha_min) x 1,024 trials, kinematic (and MJX with --sweep-physics),
    trial evaluations/s.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

RESULTS: dict = {"sections": {}}
LOG_LINES: list = []
STATE = {"t0": time.perf_counter(), "budget": 470.0, "out": Path("."), "tiny": False}


# ------------------------------------------------------------------------------------------------
# plumbing


def log(msg):
    line = f"[{time.perf_counter() - STATE['t0']:7.1f}s] {msg}"
    print(line, flush=True)
    LOG_LINES.append(line)
    if STATE.get("first_call"):  # the --first-call process prints JSON only; its parent keeps the log
        return
    try:
        (STATE["out"] / "gpu_log.txt").write_text("\n".join(LOG_LINES) + "\n")
    except OSError:
        pass


def save():
    RESULTS["elapsed_s"] = time.perf_counter() - STATE["t0"]
    tmp = STATE["out"] / "gpu_results.json.tmp"
    tmp.write_text(json.dumps(RESULTS, indent=1, default=float))
    os.replace(tmp, STATE["out"] / "gpu_results.json")


def left():
    """Seconds left of the running section's share (its deadline) and of the whole budget."""
    now = time.perf_counter() - STATE["t0"]
    return min(STATE["budget"], STATE.get("deadline", math.inf)) - now


def is_oom(e) -> bool:
    s = str(e)
    return "RESOURCE_EXHAUSTED" in s or "out of memory" in s.lower() or "OOM" in s


def err_text(e) -> str:
    return ("OOM: " if is_oom(e) else "") + f"{type(e).__name__}: {str(e)[:400]}"


def record(section, key, value):
    RESULTS["sections"].setdefault(section, {})[key] = value
    save()


def guarded(section, fn, need_s, deadline=math.inf):
    """Run fn() unless fewer than need_s seconds are left; record its failure, never raise.
    deadline: seconds from the start by which the section must stop starting new work (scaled
    to the run's budget)."""
    STATE["deadline"] = math.inf
    if left() < need_s:
        log(f"{section}: skipped ({left():.0f} s left, needs {need_s})")
        record(section, "skipped", f"{left():.0f} s left of the budget, needs {need_s}")
        return
    STATE["deadline"] = deadline
    t = time.perf_counter()
    try:
        fn()
    except Exception as e:  # noqa: BLE001 - one failure must not lose the other sections
        log(f"{section}: FAILED {err_text(e)}")
        record(section, "error", err_text(e))
        record(section, "traceback", traceback.format_exc()[-3000:])
    record(section, "section_s", time.perf_counter() - t)


def timed(fn, *args, repeats=3):
    """(first call s, best steady s, output). The first call includes the compile."""
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return first, best, out


def measure(section, key, fn, *args, repeats=3, extra=None):
    """timed() recorded under section/key as {first_s, s} or {error}; returns the output or None."""
    try:
        first, best, out = timed(fn, *args, repeats=repeats)
    except Exception as e:  # noqa: BLE001
        log(f"  {key}: {err_text(e)}")
        record(section, key, {"error": err_text(e), "oom": is_oom(e)})
        return None
    row = {"first_s": first, "s": best, **(extra or {})}
    record(section, key, row)
    log(f"  {key}: {best * 1e3:.3f} ms (first call {first:.1f} s)")
    return out


def free(*arrays):
    for a in arrays:
        try:
            a.delete()
        except Exception:  # noqa: BLE001
            pass


# ------------------------------------------------------------------------------------------------
# (a) the card's ceilings


def bench_floors():
    s = "floors"
    n = 2**18 if STATE["tiny"] else 2**28  # 1 GiB of float32
    x = jax.random.normal(jax.random.PRNGKey(0), (n,), jnp.float32)
    f = jax.jit(lambda a: a + 1.0)
    _, t, y = timed(f, x, repeats=10)
    record(s, "copy", {"bytes": 8 * n, "s": t, "GBps": 8 * n / t / 1e9})
    log(f"copy: {8 * n / t / 1e9:.0f} GB/s (read + write)")
    free(x, y)
    m = 256 if STATE["tiny"] else 8192
    a = jax.random.normal(jax.random.PRNGKey(1), (m, m), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(2), (m, m), jnp.float32)
    for prec in ("highest", "default"):
        g = jax.jit(lambda p, q, prec=prec: jnp.dot(p, q, precision=prec))
        _, t, c = timed(g, a, b, repeats=5)
        record(s, f"matmul_f32_{prec}", {"n": m, "s": t, "TFLOPs": 2 * m**3 / t / 1e12})
        log(f"matmul float32 {prec}: {2 * m**3 / t / 1e12:.1f} TFLOP/s")
        free(c)
    free(a, b)
    n = 2**14 if STATE["tiny"] else 2**24
    chain = 32

    def softplus_chain(v):
        for _ in range(chain):
            v = jnp.log(1.0 + jnp.exp(-v))
        return v

    x = jax.random.uniform(jax.random.PRNGKey(3), (n,), jnp.float32)
    _, t, y = timed(jax.jit(softplus_chain), x, repeats=5)
    record(s, "transcendental", {"n": n, "per_element": 2 * chain, "s": t, "Gps": 2 * chain * n / t / 1e9})
    log(f"XLA exp/log: {2 * chain * n / t / 1e9:.0f} G/s")
    free(x, y)


def floor_s(bytes_=0.0, flops=0.0, transc=0.0):
    """The floor (s) from the measured ceilings: max of bytes / copy bandwidth, flops / the f32
    matrix rate at HIGHEST precision, transcendentals / XLA's exp-log rate. Each term as well."""
    f = RESULTS["sections"].get("floors", {})
    bw = f.get("copy", {}).get("GBps", 3000.0) * 1e9
    fl = f.get("matmul_f32_highest", {}).get("TFLOPs", 50.0) * 1e12
    tr = f.get("transcendental", {}).get("Gps", 2000.0) * 1e9
    terms = {"bytes_s": bytes_ / bw, "flops_s": flops / fl, "transc_s": transc / tr}
    return max(terms.values()), terms


def scan_floor(section, key, steps, carry, out_shapes):
    """The measured floor of a batched lax.scan recursion: ``steps`` steps whose carry (arrays of
    the shapes in ``carry``, batch first) is read and rewritten once per step and one output per
    shape in ``out_shapes`` written per step, nothing else computed. What XLA's scan costs for
    this state and these outputs on this card whatever the step computes: the floor of a step
    that keeps its state in device memory between steps, as a vmapped lax.scan does."""
    c0 = tuple(jnp.full(c, 0.5, jnp.float32) for c in carry)

    def run(c0):
        def step(c, _):
            c = tuple(a * 0.999 + 0.001 for a in c)
            lead = c[0].reshape(c[0].shape[0], -1)
            outs = tuple(
                jnp.broadcast_to(lead[:, :1].reshape((o[0],) + (1,) * (len(o) - 1)), o) + 0.0 for o in out_shapes
            )
            return c, outs

        return jax.lax.scan(step, c0, None, length=steps)

    out = measure(
        section,
        key,
        jax.jit(run),
        c0,
        repeats=3,
        extra={"steps": steps, "carry": [list(c) for c in carry], "outputs": [list(o) for o in out_shapes]},
    )
    free(*c0, *jax.tree.leaves(out))


# ------------------------------------------------------------------------------------------------
# (b) soft-DTW


def soft_dtw_methods(gamma):
    """{name: one-pair fn (x, y) -> ()}: the fused Pallas kernel at its default settings (if it
    imports; "jaxtele pallas") and, where the default is another layout, in the strip layout of
    one thread per pair at the settings' defaults ("pallas one thread per pair"), ott-jax (if
    installed), the lax.scan wavefront ("jaxtele": ``jaxtele.kernels.soft_dtw``, the path
    ``jaxtele.core.dtw`` takes off the GPU); only those in --dtw-methods if given. The fused kernel
    first: when time runs short, the slower methods are the ones left out."""
    from jaxtele.kernels import soft_dtw

    out = {}
    try:
        from jaxtele.kernels import soft_dtw_pallas

        out["jaxtele pallas"] = lambda a, b: soft_dtw_pallas.soft_dtw(a, b, gamma)
        if soft_dtw_pallas.DEFAULT != soft_dtw_pallas.Settings():
            strips = soft_dtw_pallas.Settings()
            out["pallas one thread per pair"] = lambda a, b: soft_dtw_pallas.soft_dtw(a, b, gamma, strips)
    except ImportError as e:
        log(f"soft_dtw: no Pallas kernel ({e})")
    try:
        from ott.geometry.costs import SoftDTW

        ott = SoftDTW(gamma)
        out["ott-jax"] = lambda a, b: ott(a, b)
    except ImportError as e:
        log(f"soft_dtw: no ott-jax ({e})")
    out["jaxtele"] = lambda a, b: soft_dtw.soft_dtw(a, b, gamma)
    chosen = STATE.get("dtw_methods")
    return {k: v for k, v in out.items() if chosen is None or k in chosen}


def batched(f):
    """(value fn, value+grad fn) of a one-pair fn, vmapped, not yet jitted."""
    return jax.vmap(f), jax.vmap(jax.value_and_grad(f, argnums=(0, 1)))


def measure_split(section, key, fn, *args, repeats=3, extra=None):
    """Like ``measure`` with the first call split: lower_s (tracing and lowering), compile_s
    (XLA and, for Pallas, Triton), then the steady best of ``repeats`` runs."""
    try:
        t = time.perf_counter()
        lowered = jax.jit(fn).lower(*args)
        lower_s = time.perf_counter() - t
        t = time.perf_counter()
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t
        _, best, out = timed(compiled, *args, repeats=repeats)
    except Exception as e:  # noqa: BLE001
        log(f"  {key}: {err_text(e)}")
        record(section, key, {"error": err_text(e), "oom": is_oom(e)})
        return None
    row = {"lower_s": lower_s, "compile_s": compile_s, "first_s": lower_s + compile_s, "s": best, **(extra or {})}
    record(section, key, row)
    log(f"  {key}: {best * 1e3:.3f} ms (lower {lower_s:.1f} s, compile {compile_s:.1f} s)")
    return out


def per_pair_rel(v, g, ref_v, ref_g):
    """Per-pair relative differences (NumPy): value |v - r| / (1 + |r|); each gradient
    max_i |g - r| / max_i |r| over the pair's entries. Returns {value, dx, dy} arrays (pairs,)."""
    out = {"value": np.abs(np.asarray(v, np.float64) - ref_v) / (1.0 + np.abs(ref_v))}
    if g is not None and ref_g is not None:
        for name, a, b in (("dx", g[0], ref_g[0]), ("dy", g[1], ref_g[1])):
            a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
            out[name] = np.abs(a - b).max(axis=(1, 2)) / np.abs(b).max(axis=(1, 2))
    return out


def summary(rel):
    """{name_median, name_p99, name_max} of per_pair_rel's arrays."""
    return {
        f"{k}_{q}": float(f(v))
        for k, v in rel.items()
        for q, f in (("median", np.median), ("p99", lambda a: np.quantile(a, 0.99)), ("max", np.max))
    }


def float64_check(s, pairs, x, y, gamma, outs, methods):
    """Which path is right: a few pairs recomputed in float64 on the host (tests/reference.py),
    each method's float32 result on those pairs compared with it, and ott-jax again at matmul
    precision "highest" (its squared Euclidean cost is |x|^2 + |y|^2 - 2 <x, y>, a dot product:
    at the GPU's default precision that runs in TF32, 10 mantissa bits). The pairs: the 4 where
    the Pallas kernel and ott-jax differ most in value, the 4 where their x-gradients differ most,
    and the first 4 (12 or fewer)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    import reference

    pick = list(range(min(4, pairs)))
    a, b = outs.get(("jaxtele pallas", "grad")) or outs.get(("jaxtele", "grad")), outs.get(("ott-jax", "grad"))
    if a is not None and b is not None:
        rel = per_pair_rel(a[0], a[1], np.asarray(b[0], np.float64), b[1])
        pick += [int(i) for i in np.argsort(rel["value"])[-4:]] + [int(i) for i in np.argsort(rel["dx"])[-4:]]
    pick = sorted(set(pick))
    xs, ys = np.asarray(x[np.asarray(pick)], np.float64), np.asarray(y[np.asarray(pick)], np.float64)
    t = time.perf_counter()
    rv, rdx, rdy = reference.soft_dtw_value_grad(xs, ys, gamma)
    row = {"pairs": pick, "reference_s": time.perf_counter() - t}
    idx = jnp.asarray(pick)
    for name in methods:
        g = outs.get((name, "grad"))
        if g is None:
            continue
        rel = per_pair_rel(g[0][idx], (g[1][0][idx], g[1][1][idx]), rv, (rdx, rdy))
        row[name] = {k: float(v.max()) for k, v in rel.items()}
    if "ott-jax" in methods:
        with jax.default_matmul_precision("highest"):
            f = jax.jit(batched(methods["ott-jax"])[1])
            v, g = f(jnp.asarray(xs, jnp.float32), jnp.asarray(ys, jnp.float32))
        rel = per_pair_rel(v, g, rv, (rdx, rdy))
        row["ott-jax highest"] = {k: float(v.max()) for k, v in rel.items()}
    record(s, f"{pairs}/float64", row)
    log(
        f"  float64 check on {len(pick)} pairs: " + "; ".join(f"{k} {v}" for k, v in row.items() if isinstance(v, dict))
    )


# (length, dimension, gamma) of the soft-DTW pairs
DTW_SHAPE = (128, 3, 0.1)


def dtw_shape():
    return (16,) + DTW_SHAPE[1:] if STATE["tiny"] else DTW_SHAPE


def bench_soft_dtw():
    s = "soft_dtw"
    length, dim, gamma = dtw_shape()
    sizes = (8, 24) if STATE["tiny"] else STATE["dtw_sizes"]
    record(s, "config", {"length": length, "dim": dim, "gamma": gamma, "sizes": sizes})
    methods = soft_dtw_methods(gamma)
    rng = np.random.default_rng(0)
    compile_s = {}
    for pairs in sizes:
        if left() < 40:
            record(s, f"{pairs}", {"skipped": "budget"})
            break
        log(f"soft_dtw {pairs} pairs")
        x = jnp.asarray(np.cumsum(rng.normal(size=(pairs, length, dim)) * 0.1, axis=1), jnp.float32)
        y = jnp.asarray(np.cumsum(rng.normal(size=(pairs, length, dim)) * 0.1, axis=1), jnp.float32)
        cells = pairs * length * length
        # per cell: 3 exp + 1 log (2 exp + 1 log at the least) and ~20 flops; bytes: x, y read once
        fl, terms = floor_s(bytes_=4.0 * pairs * (2 * length * dim + 1), flops=20.0 * cells, transc=3.0 * cells)
        fl_g, terms_g = floor_s(bytes_=4.0 * pairs * (4 * length * dim + 1), flops=40.0 * cells, transc=3.0 * cells)
        record(
            s,
            f"{pairs}/floor",
            {"value_s": fl, "value_terms": terms, "grad_s": fl_g, "grad_terms": terms_g, "cells": cells},
        )
        outs = {}
        for name, f in methods.items():
            # a method whose first calls at the size before took longer than the time left is
            # skipped here (its compiles do not depend on the batch), so the sections after it run
            need = sum(compile_s.get((name, kind), 0.0) for kind in ("value", "value+grad"))
            if need and left() < 1.2 * need + 10:
                record(
                    s, f"{pairs}/{name}/value", {"skipped": f"budget: {left():.0f} s left, first calls {need:.0f} s"}
                )
                log(f"  {name}: skipped at {pairs} pairs ({left():.0f} s left, first calls took {need:.0f} s)")
                continue
            fv, fg = batched(f)
            reps = 5 if pairs <= 1000 else 3
            v = measure_split(s, f"{pairs}/{name}/value", fv, x, y, repeats=reps, extra={"cells": cells})
            free(v)
            outs[name, "grad"] = measure_split(
                s, f"{pairs}/{name}/value+grad", fg, x, y, repeats=reps, extra={"cells": cells}
            )
            for kind in ("value", "value+grad"):
                compile_s[name, kind] = RESULTS["sections"][s].get(f"{pairs}/{name}/{kind}", {}).get("first_s", 0.0)
            if left() < 30:
                break
        ref = outs.get(("ott-jax", "grad"))
        for name in methods:
            g = outs.get((name, "grad"))
            if name == "ott-jax" or g is None:
                continue
            agree = {}
            if ref is not None:
                agree.update(summary(per_pair_rel(g[0], g[1], np.asarray(ref[0], np.float64), ref[1])))
            if name != "jaxtele" and outs.get(("jaxtele", "grad")) is not None:
                sc = outs["jaxtele", "grad"]
                agree.update(
                    {
                        f"vs_jaxtele_{k}": v
                        for k, v in summary(per_pair_rel(g[0], g[1], np.asarray(sc[0], np.float64), sc[1])).items()
                        if k.endswith("max")
                    }
                )
            record(s, f"{pairs}/{name}/agreement", agree)
            log(f"  {name} agreement {agree}")
        if left() > 20:
            try:
                float64_check(s, pairs, x, y, gamma, outs, methods)
            except Exception as e:  # noqa: BLE001
                log(f"  float64 check: {err_text(e)}")
                record(s, f"{pairs}/float64", {"error": err_text(e)})
        del outs, ref
        free(x, y)
    if left() > 60 and "jaxtele pallas" in methods:
        pallas_compile_profile(s, length, dim, gamma, sizes[:1], STATE.get("dtw_profile"))
    if left() > 20 and "jaxtele pallas" in methods and os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        cached_first_calls(s, sizes[0])


# Settings of the fused kernel whose compile and steady times are measured beside the default:
# the wavefront layout (several threads per pair) at threads per pair x pairs per program, and
# the strip layout (one thread per pair) at smaller unrollings; name: Settings keywords
PROFILE_SETTINGS = {
    "wavefront T8 P4": {"threads": 8, "pairs": 4},
    "wavefront T8 P16": {"threads": 8, "pairs": 16},
    "wavefront T16 P2": {"threads": 16, "pairs": 2},
    "wavefront T16 P8": {"threads": 16, "pairs": 8},
    "wavefront T32 P1": {"threads": 32, "pairs": 1},
    "wavefront T32 P4": {"threads": 32, "pairs": 4},
    "strip16 bwd16 rows2": {"strip": 16, "strip_bwd": 16, "rows_per_step": 2},
    "wavefront T4 P8": {"threads": 4, "pairs": 8},
}
# how many of the profiled settings, the fastest value+grad at the first size, run at the others
PROFILE_KEEP = 2


def profile_float64(s, key, out, ref):
    """The largest per-pair difference of a profiled setting's value+grad to the float64
    reference on the reference's pairs (ref: (pairs, value, dx, dy))."""
    pick, rv, rdx, rdy = ref
    idx = jnp.asarray(pick)
    rel = per_pair_rel(out[0][idx], (out[1][0][idx], out[1][1][idx]), rv, (rdx, rdy))
    row = {k: float(v.max()) for k, v in rel.items()}
    record(s, key, row)
    log(f"  {key}: {row}")


def pallas_compile_profile(s, length, dim, gamma, sizes, names=None):
    """Compile and steady times of the fused kernel at PROFILE_SETTINGS (or those named), with
    the float64 difference on 6 pairs, at the first size; the PROFILE_KEEP fastest (value+grad)
    again at the other sizes; as long as time is left."""
    from jaxtele.kernels import soft_dtw_pallas

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    import reference

    names = list(PROFILE_SETTINGS) if names is None else names
    steady = {}
    for a, pairs in enumerate(sizes):
        rng = np.random.default_rng(1)
        x = jnp.asarray(np.cumsum(rng.normal(size=(pairs, length, dim)) * 0.1, axis=1), jnp.float32)
        y = jnp.asarray(np.cumsum(rng.normal(size=(pairs, length, dim)) * 0.1, axis=1), jnp.float32)
        pick = sorted({0, 1, 2, pairs // 2, pairs - 2, pairs - 1})
        xs, ys = np.asarray(x[np.asarray(pick)], np.float64), np.asarray(y[np.asarray(pick)], np.float64)
        ref = (pick, *reference.soft_dtw_value_grad(xs, ys, gamma))
        cells = pairs * length * length
        if a > 0:
            names = sorted(steady, key=steady.get)[:PROFILE_KEEP]
        for name in names:
            if left() < 45:
                break
            st = soft_dtw_pallas.Settings(**PROFILE_SETTINGS[name])
            fv, fg = batched(lambda a, b, st=st: soft_dtw_pallas.soft_dtw(a, b, gamma, st))
            free(measure_split(s, f"{pairs}/{name}/value", fv, x, y, extra={"cells": cells}))
            if left() > 30:
                out = measure_split(s, f"{pairs}/{name}/value+grad", fg, x, y, extra={"cells": cells})
                if out is not None:
                    steady[name] = RESULTS["sections"][s][f"{pairs}/{name}/value+grad"]["s"]
                    profile_float64(s, f"{pairs}/{name}/float64", out, ref)
                free(*jax.tree.leaves(out))
        free(x, y)


def bench_soft_dtw_profile():
    """The fused kernel's compile profile alone (pallas_compile_profile at --dtw-sizes)."""
    length, dim, gamma = dtw_shape()
    sizes = (8, 24) if STATE["tiny"] else STATE["dtw_sizes"]
    record("soft_dtw", "config", {"length": length, "dim": dim, "gamma": gamma, "sizes": list(sizes)})
    pallas_compile_profile("soft_dtw", length, dim, gamma, sizes, STATE.get("dtw_profile"))


def pallas_first_calls(pairs):
    """(the --first-call mode, in a fresh process) {value, value+grad: {lower_s, compile_s,
    first_s}} of the default fused kernel at pairs x DTW_SHAPE, as bench_soft_dtw builds them; with
    JAX_COMPILATION_CACHE_DIR set, the compile is a load from the cache that the run wrote."""
    length, dim, gamma = dtw_shape()
    f = soft_dtw_methods(gamma)["jaxtele pallas"]
    x = jnp.zeros((pairs, length, dim), jnp.float32)
    out = {}
    for name, fn in zip(("value", "value+grad"), batched(f)):
        t = time.perf_counter()
        lowered = jax.jit(fn).lower(x, x)
        lower_s = time.perf_counter() - t
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t - lower_s
        jax.block_until_ready(compiled(x, x))
        out[name] = {"lower_s": lower_s, "compile_s": compile_s, "first_s": time.perf_counter() - t}
    return out


def cached_first_calls(s, pairs):
    """First calls of the fused kernel at pairs in a new process that finds this run's compiled
    kernels in JAX's persistent compilation cache (how a second session meets them)."""
    import subprocess

    t = time.perf_counter()
    try:
        run = subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), "--first-call", str(pairs)]
            + (["--tiny"] if STATE["tiny"] else []),
            capture_output=True,
            text=True,
            timeout=max(20.0, left()),
            env=os.environ,
            check=False,
        )
        if run.returncode:
            raise RuntimeError(f"exit {run.returncode}: {run.stderr[-300:]}")
        row = json.loads(run.stdout.strip().splitlines()[-1])
    except Exception as e:  # noqa: BLE001
        record(s, f"{pairs}/pallas cached first calls", {"error": err_text(e)})
        log(f"  cached first calls: {err_text(e)}")
        return
    row["process_s"] = time.perf_counter() - t
    record(s, f"{pairs}/pallas cached first calls", row)
    log(
        f"  {pairs}/pallas first calls from the persistent cache, new process: "
        + ", ".join(
            f"{k} {v['first_s']:.1f} s (lower {v['lower_s']:.1f}, load {v['compile_s']:.1f})"
            for k, v in row.items()
            if isinstance(v, dict)
        )
        + f"; process {row['process_s']:.1f} s"
    )


# ------------------------------------------------------------------------------------------------
# (c) HSMM


def _hsmm_demos(rng, n, t_max, dim, k):
    """Piecewise-constant means (k segments of random lengths) plus noise: (n, t_max, dim)."""
    means = rng.normal(size=(k, dim)) * 2.0
    out = np.empty((n, t_max, dim))
    for i in range(n):
        cuts = np.sort(rng.choice(np.arange(1, t_max), k - 1, replace=False))
        seg = np.searchsorted(cuts, np.arange(t_max), side="right")
        out[i] = means[seg] + rng.normal(size=(t_max, dim)) * 0.3
    return out


def bench_hsmm():
    from jaxtele.core import hsmm
    from jaxtele.kernels import hsmm as hsmm_kernel

    s = "hsmm"
    k, dmax, t_max, dim = 6, 60, 200, 6
    n_seq = 64 if STATE["tiny"] else 65536
    rng = np.random.default_rng(0)
    trans = rng.uniform(0.1, 1.0, (k, k)) * (1 - np.eye(k))
    trans /= trans.sum(1, keepdims=True)
    li = jnp.log(jnp.full((k,), 1.0 / k, jnp.float32))
    lt = jnp.asarray(np.log(np.maximum(trans, 1e-30)), jnp.float32)
    ld = hsmm.duration_log_pmf(
        jnp.asarray(rng.uniform(10, 40, k), jnp.float32), jnp.asarray(rng.uniform(2, 8, k), jnp.float32), dmax
    )
    le = jnp.asarray(rng.normal(size=(n_seq, t_max, k)) * 3.0 - 5.0, jnp.float32)
    fwd = jax.jit(jax.vmap(hsmm_kernel.forward, in_axes=(None, None, None, 0)))
    steps = n_seq * t_max
    # bytes: read log_emission (T K), write start, end, filtered (3 T K) and log_c (T)
    bytes_ = 4.0 * steps * (4 * k + 1)
    # per step: K^2 + 2 K Dmax + 2 K exp, 3 K + 1 log; about 6 K Dmax + 3 K^2 flops
    transc = steps * (k * k + 2 * k * dmax + 2 * k + 3 * k + 1)
    flops = steps * (6 * k * dmax + 3 * k * k)
    fl, terms = floor_s(bytes_=bytes_, flops=flops, transc=transc)
    record(
        s,
        "forward/config",
        {
            "K": k,
            "Dmax": dmax,
            "T": t_max,
            "sequences": n_seq,
            "bytes": bytes_,
            "transcendentals": transc,
            "flops": flops,
            "floor_s": fl,
            "floor_terms": terms,
        },
    )
    out = measure(s, "forward", fwd, li, lt, ld, le, repeats=3)
    if out is not None:
        record(s, "forward/finite", bool(jnp.all(jnp.isfinite(out.log_c))))
    # the same recursion with the sequences innermost in the carried window (one scan, no vmap)
    many = measure(s, "forward_many", jax.jit(hsmm_kernel.forward_many), li, lt, ld, le, repeats=3)
    if out is not None and many is not None:
        record(s, "forward_many/max_abs_diff_log_c", float(jnp.max(jnp.abs(many.log_c - out.log_c))))
    del out, many
    free(le)
    # the bytes above leave out the carried window (Dmax x K per sequence), which a vmapped
    # lax.scan reads and rewrites in device memory every step
    scan_floor(s, "forward/scan_floor", t_max, [(n_seq, dmax, k), (n_seq, k)], [(n_seq, k)] * 3 + [(n_seq,)])
    # EM with restarts
    n_demo, n_iter = (4, 3) if STATE["tiny"] else (15, 10)
    restarts = (1, 8) if STATE["tiny"] else (1, 1000)
    data = jnp.asarray(_hsmm_demos(rng, n_demo, t_max, dim, k), jnp.float32)
    record(
        s,
        "em/config",
        {"demos": n_demo, "T": t_max, "D": dim, "K": k, "Dmax": dmax, "n_iter": n_iter, "restarts": restarts},
    )
    for r in restarts:
        if left() < 10:
            break
        fit = lambda d, r=r: hsmm.fit(jax.random.PRNGKey(0), d, k, dmax, n_iter, n_restarts=r)[1]
        measure(s, f"em/{r}", fit, data, repeats=2, extra={"restarts": r, "n_iter": n_iter})


# ------------------------------------------------------------------------------------------------
# (d) batched Riccati


def bench_riccati():
    from jaxtele.core import lqr

    s = "riccati"
    dim, order, horizon = 3, 2, 100
    n, m = dim * order, dim
    A, B = lqr.integrator(dim, order, 0.02)
    A, B = jnp.asarray(A, jnp.float32), jnp.asarray(B, jnp.float32)
    batches = (64, 256) if STATE["tiny"] else (1024, 16384, 131072)
    rng = np.random.default_rng(0)
    record(s, "config", {"n": n, "m": m, "horizon": horizon, "batches": batches})
    for bsz in batches:
        if left() < 5:
            break
        L = rng.normal(size=(bsz, n, n)) * 0.3
        Q = jnp.asarray(np.einsum("bij,bkj->bik", L, L) + 1e-2 * np.eye(n), jnp.float32)
        R = jnp.asarray(np.tile(np.eye(m) * 1e-2, (bsz, 1, 1)), jnp.float32)
        # the sequential scan only: the associative-scan variant takes minutes to compile
        for parallel in (False,):
            f = jax.jit(jax.vmap(lambda q, r, p=parallel: lqr.riccati(A, B, q, r, q, horizon, parallel=p)))
            steps = bsz * horizon
            # per step ~ 2 (2 n^3 + 3 m n^2 + m^2 n + m^3) flops; bytes: K (m n) and P (n n) out
            flops = steps * 2 * (2 * n**3 + 3 * m * n * n + m * m * n + m**3)
            fl, terms = floor_s(bytes_=4.0 * steps * (m * n + n * n), flops=flops)
            measure(
                s,
                f"{bsz}/{'parallel' if parallel else 'sequential'}",
                f,
                Q,
                R,
                repeats=3,
                extra={"floor_s": fl, "floor_terms": terms, "steps": steps},
            )
        # the carried P (and p) read and rewritten per step, K and P written per step
        scan_floor(s, f"{bsz}/scan_floor", horizon, [(bsz, n, n), (bsz, n)], [(bsz, m, n), (bsz, n, n)])
        free(Q, R)


# ------------------------------------------------------------------------------------------------
# (e) MJX: bare physics and the closed loop


# MJX settings of the pointing loop, (name, physics of the plant table, physics substeps per 20 ms
# control period): the shipped "mjx" plant (the scene at 2 ms, 10 substeps: its geoms have
# contype = conaffinity = 0 and its joint limits are disabled, so the constraint solver has no rows
# and its iterations do not matter) and the "mjx_fast" plant (the scene's dynamics-only model,
# ``robots.dynamics_scene``) at 10 substeps (the same motion for less work per step) and at 6 / 5 /
# 4 substeps of 3.3 / 4 / 5 ms (implicitfast integrates the actuators' damping implicitly, not their
# stiffness: kp 1000 on the shoulder joints limits the timestep).
MJX_SETTINGS = (
    ("shipped", "mjx", 10),
    ("fast", "mjx_fast", 10),
    ("fast_3ms", "mjx_fast", 6),
    ("fast_4ms", "mjx_fast", 5),
    ("fast_5ms", "mjx_fast", 4),
)


# XLA options a closed-loop setting may be compiled with, named after a "+" in --mjx-loop
# ("fast+autotune0"): on a GPU only (a CPU run compiles with the defaults)
COMPILE_OPTIONS = {"autotune0": {"xla_gpu_autotune_level": 0}}


def pointing_scene(physics, substeps):
    """The scene the pointing loop's plant ``physics`` steps at ``substeps`` per 20 ms period."""
    from jaxtele.sim import robots

    return "pointing" if physics == "mjx" else robots.dynamics_scene("pointing", 0.02 / substeps)


def bare_physics(scene, batch, periods, substeps):
    """Bare ``vmap(mjx.step)`` over ``batch`` worlds of ``scene`` for ``periods`` control periods
    of ``substeps`` steps, each world's actuator targets a sinusoid held per period (the same for
    every setting). Returns (row, qpos per period of the first 256 worlds (periods, 256, nq))."""
    from mujoco import mjx

    from jaxtele.sim import robots

    mj_model, mjx_model, robot = robots.load_scene(scene)
    rng = np.random.default_rng(0)
    lo, hi = mj_model.actuator_ctrlrange[:, 0], mj_model.actuator_ctrlrange[:, 1]
    mid, amp = (lo + hi) / 2, (hi - lo) / 2 * 0.3
    phase = jnp.asarray(rng.uniform(0, 2 * np.pi, (batch, mj_model.nu)), jnp.float32)
    d0 = robots.home_data(mjx_model, robot)
    data = jax.vmap(lambda _: d0)(jnp.arange(batch))
    t_k = jnp.arange(periods, dtype=jnp.float32) * 0.02

    @jax.jit
    def rollout(d):
        step = jax.vmap(lambda d: mjx.step(mjx_model, d))

        def period(d, t):
            d = d.replace(ctrl=jnp.asarray(mid + amp * jnp.sin(2 * np.pi * 0.5 * t + phase), d.ctrl.dtype))
            d = jax.lax.scan(lambda d, _: (step(d), None), d, None, length=substeps)[0]
            return d, d.qpos[:256]

        return jax.lax.scan(period, d, t_k)[1]

    first, best, q = timed(rollout, data, repeats=1)
    steps = batch * periods * substeps
    return (
        {
            "batch": batch,
            "periods": periods,
            "substeps": substeps,
            "first_s": first,
            "s": best,
            "steps_per_s": steps / best,
            "sim_s_per_s": batch * periods * 0.02 / best,
            "finite": bool(jnp.all(jnp.isfinite(q))),
            "timestep": float(mj_model.opt.timestep),
        },
        np.asarray(q),
    )


def closed_loop(cfg, physics, n, values=None, start=0):
    """The paper-001 loop through the public pipeline calls only (the lead keeps these working).
    Returns (pipeline, metrics fn of (values, keys), keys)."""
    from jaxtele.engine import pipeline

    p = pipeline.build(cfg, physics=physics)
    keys = pipeline.trial_keys(cfg, start, n)
    return p, (lambda vals, ks: pipeline.evaluate(p, vals, ks)), keys


def pointing_cfg():
    """The shipped pointing config (tiny: fewer demonstrations, fit steps and control steps).
    Works with the config as a plain dict or as a ``Config`` with ``replace``."""
    from jaxtele.engine import config

    cfg = config.load("pointing")
    if STATE["tiny"]:
        tiny = {"demos.n_demos": 10, "model.n_iter": 30, "n_steps": 50}
        if hasattr(cfg, "replace"):
            cfg = cfg.replace(**tiny)
        else:
            cfg["demos"]["n_demos"], cfg["model"]["n_iter"], cfg["n_steps"] = 10, 30, 50
    return cfg


def cfg_get(cfg, table, key, default=None):
    try:
        t = cfg[table] if isinstance(cfg, dict) else getattr(cfg, table)
        return t[key] if isinstance(t, dict) else getattr(t, key)
    except (KeyError, AttributeError, TypeError):
        return default


def interval(a):
    """(mean, half-width of the normal 95 % interval of the mean) of a 1-D array."""
    a = np.asarray(a, np.float64)
    return float(a.mean()), float(1.96 * a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else 0.0


def loop_profile(s, loop, batch, periods):
    """What one control period of ``loop``'s plant costs at ``batch`` worlds, by its parts: the
    control step (IK, rate-limited targets, the substeps), the IK alone and the substeps alone
    (``n_substeps`` vmapped mjx.step), each a jitted scan over ``periods`` periods at the home pose
    toward a fixed offset target; the closed loop's remainder per period is its wall time per
    control step minus the control step's (recorded by ``bench_mjx``)."""
    from mujoco import mjx

    from jaxtele.sim import control as ctl
    from jaxtele.sim import robots

    scene = pointing_scene(loop.physics, loop.control.n_substeps)
    _, mjx_model, robot = robots.load_scene(scene)
    c = loop.control
    d0 = mjx.forward(mjx_model, robots.home_data(mjx_model, robot))
    data = jax.vmap(lambda _: d0)(jnp.arange(batch))
    home = jnp.asarray([a.home_pos for a in robot.arms], jnp.float32)
    quat = jnp.asarray([a.home_quat for a in robot.arms], jnp.float32)
    targets = home + jnp.asarray([0.05, -0.05, 0.05], jnp.float32)
    parts = {
        "control_step": lambda d: ctl.control_step(
            mjx_model,
            robot,
            d,
            targets,
            quat,
            None,
            n_substeps=c.n_substeps,
            n_iter=c.n_iter,
            damping=c.damping,
            rot_weight=0.0,
            max_step=c.max_step,
        ),
        "ik": lambda d: d.replace(
            qpos=ctl.solve_ik(
                mjx_model,
                d.qpos,
                robot.arms,
                targets,
                quat,
                n_iter=c.n_iter,
                damping=c.damping,
                rot_weight=0.0,
                max_step=c.max_step,
                data=d,
            )
        ),
        "substeps": lambda d: jax.lax.scan(lambda d, _: (mjx.step(mjx_model, d), None), d, None, length=c.n_substeps)[
            0
        ],
    }
    for name, part in parts.items():
        if left() < 20:
            break
        f = jax.jit(
            lambda d, part=part: jax.lax.scan(lambda d, _: (jax.vmap(part)(d), None), d, None, length=periods)[0].qpos
        )
        try:
            first, best, _ = timed(f, data, repeats=2)
        except Exception as e:  # noqa: BLE001
            record(s, f"profile/{loop.physics}-{c.n_substeps}/{name}", {"error": err_text(e)})
            continue
        row = {"first_s": first, "s": best, "per_period_ms": best / periods * 1e3, "batch": batch, "periods": periods}
        record(s, f"profile/{loop.physics}-{c.n_substeps}/{name}", row)
        log(
            f"  profile {loop.physics} x{c.n_substeps} {name}: {row['per_period_ms']:.3f} ms per period (first {first:.1f} s)"
        )


def closed_run(s, name, loop, keys, metrics, options=None):
    """One program of ``loop`` over ``keys`` (the scene sampling and the trials) lowered, compiled
    and run once; its row (wall, lowering and compile times, trials per minute, the metrics with
    their intervals, and against ``metrics["shipped"]`` the paired differences) recorded under
    closed/<name>/<batch> and its metrics put in ``metrics[name]``; options: XLA compile options
    (``COMPILE_OPTIONS``), applied on a GPU. Returns the row or None."""
    from jaxtele.engine import pipeline

    batch = int(keys.shape[0])
    try:
        t = time.perf_counter()
        lowered = jax.jit(lambda k, loop=loop: pipeline.evaluate(loop, {}, k)).lower(keys)
        lower_s = time.perf_counter() - t
        on_gpu = bool(options) and jax.default_backend() == "gpu"
        compiled = lowered.compile(compiler_options=options) if on_gpu else lowered.compile()
        compile_s = time.perf_counter() - t
        t = time.perf_counter()
        m = jax.block_until_ready(compiled(keys))
        best = time.perf_counter() - t
    except Exception as e:  # noqa: BLE001
        record(s, f"closed/{name}/{batch}", {"error": err_text(e), "oom": is_oom(e)})
        log(f"closed loop {name} {batch}: {err_text(e)}")
        return None
    metrics[name] = {k: np.asarray(m[k], np.float64) for k in ("success", "completion_time", "path_length") if k in m}
    n_ctrl, substeps = int(loop.n_steps), int(loop.control.n_substeps)
    row = {
        "trials": batch,
        "physics": loop.physics,
        "first_s": compile_s + best,
        "s": best,
        "lower_s": lower_s,
        "compile_s": compile_s,
        "trials_per_s": batch / best,
        "trials_per_min": 60 * batch / best,
        "physics_steps_per_s": batch * n_ctrl * substeps / best,
        "control_step_ms": best / n_ctrl * 1e3,
        "substeps": substeps,
        "compile_options": options if on_gpu else None,
    }
    for k, v in metrics[name].items():
        row[k], row[f"{k}_ci"] = interval(v)
    if name != "shipped" and "shipped" in metrics:
        for k, v in metrics[name].items():
            d_mean, d_ci = interval(v - metrics["shipped"][k])
            row[f"{k}_diff"], row[f"{k}_diff_ci"] = d_mean, d_ci
            row[f"{k}_max_abs_diff"] = float(np.abs(v - metrics["shipped"][k]).max())
            ref_mean, ref_ci = interval(metrics["shipped"][k])
            row[f"{k}_within"] = bool(abs(row[k] - ref_mean) <= ref_ci)
    bare = [r for k, r in RESULTS["sections"][s].items() if k.startswith("bare/") and r.get("physics") == loop.physics]
    if bare and "steps_per_s" in bare[0]:
        # the bare rate of the same model (per step it does not depend on the timestep)
        row["vs_bare"] = row["physics_steps_per_s"] / bare[0]["steps_per_s"]
    record(s, f"closed/{name}/{batch}", row)
    log(
        f"closed loop {name} {batch} trials: {best:.1f} s wall (lower {lower_s:.1f} s, compile {compile_s:.1f} s), "
        f"{row['trials_per_min']:,.0f} trials/min, vs bare {row.get('vs_bare')}, "
        + ", ".join(f"{k} {row[k]:.4f} +- {row[k + '_ci']:.4f}" for k in metrics[name])
        + "".join(
            f", {k} diff {row[k + '_diff']:+.5f} +- {row[k + '_diff_ci']:.5f}"
            for k in metrics[name]
            if k + "_diff" in row
        )
    )
    return row


def bench_mjx():
    """Bare physics of each model the named settings step (its ceiling, and its joint trajectories
    against the shipped settings'), then the closed loop at the shipped settings and at the named
    faster ones (--mjx-loop), on the same trials: wall time, compile time (lowering and XLA's
    compile apart), the metrics with their 95 % intervals and the paired differences; then, as
    time allows, the same loop on the kinematic plant (what the loop costs without MJX, run and
    compile) and the profile of the shipped plant's control period (``loop_profile``)."""
    import dataclasses

    s = "mjx"
    batch = 32 if STATE["tiny"] else max(STATE["mjx_batches"])
    periods = 5 if STATE["tiny"] else 25
    names = STATE.get("mjx_loop") or tuple(n for n, _, _ in MJX_SETTINGS)
    by_name = {n: (ph, k) for n, ph, k in MJX_SETTINGS}
    # (name, physics, substeps, compile options) in the order named, the shipped one first
    settings = [("shipped", "mjx", 10, None)] + [
        (n, *by_name[n.split("+")[0]], COMPILE_OPTIONS.get(n.partition("+")[2]))
        for n in names
        if n != "shipped" and n.split("+")[0] in by_name
    ]
    # the bare ceiling of each model the settings step, at 10 substeps (per step it does not
    # depend on the timestep)
    models = {x[1] for x in settings}
    q_ref = None
    for name, physics, substeps in MJX_SETTINGS:
        if substeps != 10 or physics not in models:
            continue
        if left() < 60:
            break
        try:
            r, q = bare_physics(pointing_scene(physics, substeps), batch, periods, substeps)
            q_ref = q if q_ref is None else q_ref
            r["max_dq_vs_shipped"] = float(np.abs(q - q_ref).max())
            r["physics"] = physics
            record(s, f"bare/{name}/{batch}", r)
            log(
                f"bare MJX {name} {batch} worlds: {r['steps_per_s'] / 1e6:.1f} M steps/s, "
                f"{r['sim_s_per_s']:,.0f} simulated s/s, max |dq| {r['max_dq_vs_shipped']:.2e} (first {r['first_s']:.1f} s)"
            )
        except Exception as e:  # noqa: BLE001
            record(s, f"bare/{name}/{batch}", {"error": err_text(e), "oom": is_oom(e)})
            log(f"bare MJX {name}: {err_text(e)}")
    cfg = pointing_cfg()
    t = time.perf_counter()
    p, run, _ = closed_loop(cfg, "mjx", 1)
    record(s, "build_s", time.perf_counter() - t)
    record(
        s,
        "loop",
        {
            "control_steps": int(p.n_steps),
            "substeps": int(p.control.n_substeps),
            "horizon_s": cfg_get(cfg, "task", "timeout"),
        },
    )
    from jaxtele.engine import pipeline

    keys = pipeline.trial_keys(cfg, 0, batch)
    metrics = {}
    for name, physics, substeps, options in settings:
        if left() < 45:
            record(s, f"closed/{name}/{batch}", {"skipped": "budget"})
            break
        loop = dataclasses.replace(p, physics=physics, control=p.control._replace(n_substeps=substeps))
        closed_run(s, name, loop, keys, metrics, options)
    if left() >= 20:
        closed_run(s, "kinematic", dataclasses.replace(p, physics="kinematic"), keys, metrics)
    if left() >= 25:
        loop_profile(s, p, batch, periods)


# ------------------------------------------------------------------------------------------------
# (f) sweep


def bench_sweep():
    s = "sweep"
    n_points, n_trials = (4, 8) if STATE["tiny"] else (100, 1024)
    from jaxtele.engine import pipeline

    cfg = pointing_cfg()
    alpha = np.repeat(np.linspace(0.0, 0.9, n_points), n_trials)
    base_keys = np.asarray(pipeline.trial_keys(cfg, 0, n_trials))
    keys_all = np.tile(base_keys, (n_points, 1))
    total = n_points * n_trials
    # kinematic: 5 equal chunks (one compile); mjx: the chunk sizes the closed loop compiled
    big = max(STATE["mjx_batches"])
    mjx_chunks = [big] * -(-total // big)  # the last chunk padded: no compile of a new size
    plans = {
        "kinematic": [total // 5] * 5 if not STATE["tiny"] else [16, 16],
        "mjx": mjx_chunks if not STATE["tiny"] else [16, 16],
    }
    for physics in STATE["sweep_physics"]:
        chunks = plans[physics]
        if left() < 30:
            record(s, physics, {"skipped": "budget"})
            continue
        try:
            p, run, _ = closed_loop(cfg, physics, 1)
            padded = sum(chunks)
            alpha_p, keys_p = np.resize(alpha, padded), np.resize(keys_all, (padded,) + keys_all.shape[1:])
            t = time.perf_counter()
            jax.block_until_ready(run({"arbiter.alpha_min": alpha_p[: chunks[0]]}, keys_p[: chunks[0]]))
            compile_s = time.perf_counter() - t
            done, t_run, pos, costs = 0, 0.0, 0, []
            for c in chunks:
                if left() < 15:
                    break
                t = time.perf_counter()
                m = jax.block_until_ready(run({"arbiter.alpha_min": alpha_p[pos : pos + c]}, keys_p[pos : pos + c]))
                t_run += time.perf_counter() - t
                real = min(c, total - pos)
                costs.append(np.asarray(m.get("cost", m.get("completion_time", np.nan)))[:real])
                pos += c
                done += real
            row = {
                "points": n_points,
                "trials": n_trials,
                "chunks": chunks,
                "evaluations_done": done,
                "evaluations": total,
                "first_chunk_s": compile_s,
                "s": t_run,
                "evaluations_per_s": pos / t_run if t_run else None,
                "complete": done == total,
                "evaluated_incl_padding": pos,
            }
            if done:
                c = np.concatenate(costs)
                row["mean_cost"] = float(np.mean(c))
            record(s, physics, row)
            log(f"sweep {physics}: {done}/{total} evaluations in {t_run:.1f} s = {row['evaluations_per_s']} /s")
        except Exception as e:  # noqa: BLE001
            record(s, physics, {"error": err_text(e), "oom": is_oom(e)})
            log(f"sweep {physics}: {err_text(e)}")


# ------------------------------------------------------------------------------------------------
# markdown from the results


def _f(v, fmt="{:,.1f}"):
    return "" if v is None else fmt.format(v)


def _ms(row):
    if not isinstance(row, dict):
        return ""
    if "error" in row:
        return "OOM" if row.get("oom") else "failed"
    return f"{row['s'] * 1e3:,.2f}" if "s" in row else ""


def _setting_rows(rows: dict, unmeasured: Callable, measured: Callable) -> list:
    """One table row per ``<kind>/<setting>/<batch>`` entry of ``rows``: ``measured(setting, batch,
    entry)`` where the entry has a time, else ``unmeasured(setting, batch, entry)``."""
    out = []
    for k, r in rows.items():
        name, b = k.split("/")[1:]
        out.append((measured if "s" in r else unmeasured)(name, int(b), r))
    return out


def _closed_row(name: str, b: int, r: dict) -> str:
    """A closed-loop setting's row: times, rate, the metrics with their intervals, the paired
    differences to the shipped setting."""
    ci = lambda n, f="{:.3f}": f"{f.format(r[n])} +- {f.format(r[n + '_ci'])}" if n in r else ""
    diff = " / ".join(
        f"{r[n + '_diff']:+.3f} +- {r[n + '_diff_ci']:.3f}" + (" (within)" if r.get(n + "_within") else " (outside)")
        for n in ("completion_time", "path_length")
        if n + "_diff" in r
    )
    return (
        f"| {name} | {b:,} | {r['s']:.1f} | {r['compile_s']:.1f} | {r['trials_per_min']:,.0f} | "
        f"{_f(r.get('vs_bare'), '{:.0%}')} | {ci('success')} | {ci('completion_time')} | "
        f"{ci('path_length')} | {diff} |"
    )


def render_mjx_settings(m) -> list:
    """Lines of the MJX-settings tables (bare/<setting>/<batch>, closed/<setting>/<batch>)."""
    bare = {k: v for k, v in m.items() if k.startswith("bare/") and k.count("/") == 2}
    closed = {k: v for k, v in m.items() if k.startswith("closed/") and k.count("/") == 2}
    if not bare and not closed:
        return []
    loop = m.get("loop", {})
    out = [
        "#### MJX settings of the pointing scene: bare ceiling, and the closed loop on the same trials",
        "",
        "| setting | substeps x timestep | plant (or flags off) | worlds | bare M steps/s | bare simulated s/s | "
        "max joint difference to shipped, rad |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: |",
    ]
    out += _setting_rows(
        bare,
        lambda name, b, r: f"| {name} | | | {b:,} | {_ms(r)} | | |",
        lambda name, b, r: (
            f"| {name} | {r['substeps']} x {r['timestep'] * 1e3:g} ms | {r.get('physics') or ', '.join(['limit'] + r.get('disabled', []))} | "
            f"{b:,} | {r['steps_per_s'] / 1e6:,.1f} | {r['sim_s_per_s']:,.0f} | {r['max_dq_vs_shipped']:.1e} |"
        ),
    )
    out += [
        "",
        f"Bare: {next(iter(bare.values()), {}).get('periods', '')} control periods of 20 ms, each world's "
        "actuator targets a 0.5 Hz sinusoid of random phase (30 % of the range) held per period; the joint "
        "difference is over the first 256 worlds and every period. "
        + (
            f"A setting went to the closed loop when it stayed within {loop['track_tol']} rad."
            if "track_tol" in loop
            else "mjx_fast: the scene's dynamics-only model (jaxtele.sim.robots.dynamics_scene)."
        ),
        "",
    ]
    if closed:
        out += [
            "| setting | trials | wall s | compile s | trials / min | loop / bare | success | completion time s | "
            "path length m | paired difference to shipped (completion s / path m) |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
        ]
        out += _setting_rows(
            closed,
            lambda name, b, r: f"| {name} | {b:,} | {r.get('skipped') or _ms(r)} | | | | | | | |",
            _closed_row,
        )
        out += [
            "",
            "+- : half-width of the 95 % interval of the mean (normal); paired: the per-trial differences "
            "on the same trial keys; \"within\": the setting's mean lies inside the shipped setting's interval. "
            "Compile s: jax.jit(...).lower(keys).compile() of the whole batch (earlier runs: first call - steady call); "
            "wall s: the one run after it.",
            "",
        ]
    return out


def _soft_dtw_lines(d: dict, c: dict, sec: dict) -> list:
    """Below the soft-DTW title: times against the floor and ott-jax, agreement, float64 checks, first calls."""
    out = [
        "Floor: 3 transcendentals per cell (2 exp + 1 log at the least) over XLA's measured "
        "exp/log rate, or the bytes of x and y over the copy bandwidth, whichever is larger. "
        "Gcells/s = pairs x 128 x 128 / time."
        + (
            ""
            if sec.get("floors")
            else " This run measured no ceilings: the floor uses the script's assumed "
            "3,000 GB/s, 50 TFLOP/s and 2,000 G/s exp/log."
        ),
        "",
        "| pairs | method | value ms | value Gcells/s | value+grad ms | value+grad Gcells/s | "
        "floor value / grad ms | gap value / grad | vs ott-jax value / grad |",
        "| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for pairs in c["sizes"]:
        # a run of the compile profile alone has no floor: its rows without one
        fl = d.get(f"{pairs}/floor") or {"cells": pairs * c["length"] ** 2, "value_s": math.nan, "grad_s": math.nan}
        names = sorted(
            {
                k.split("/")[1]
                for k in d
                if k.startswith(f"{pairs}/") and k.count("/") == 2 and k.split("/")[1] != "floor"
            }
        )
        ott_v, ott_g = d.get(f"{pairs}/ott-jax/value", {}), d.get(f"{pairs}/ott-jax/value+grad", {})
        for name in names:
            v, g = d.get(f"{pairs}/{name}/value", {}), d.get(f"{pairs}/{name}/value+grad", {})
            ok_v, ok_g = "s" in v, "s" in g
            gc = lambda r: _f(fl["cells"] / r["s"] / 1e9, "{:,.2f}") if "s" in r else ""
            ok_fl = not math.isnan(fl["value_s"])
            gap = (
                (f"{v['s'] / fl['value_s']:,.0f}x" if ok_v and ok_fl else "")
                + " / "
                + (f"{g['s'] / fl['grad_s']:,.0f}x" if ok_g and ok_fl else "")
            )
            if name == "ott-jax":
                peer = ""
            else:
                pv = f"{ott_v['s'] / v['s']:.1f}x" if ok_v and "s" in ott_v else "-"
                pg = (
                    f"{ott_g['s'] / g['s']:.1f}x" if ok_g and "s" in ott_g else ("ott OOM" if ott_g.get("oom") else "-")
                )
                peer = f"{pv} / {pg}"
            floor = f"{fl['value_s'] * 1e3:.3f} / {fl['grad_s'] * 1e3:.3f}" if ok_fl else "-"
            out.append(f"| {pairs:,} | {name} | {_ms(v)} | {gc(v)} | {_ms(g)} | {gc(g)} | {floor} | {gap} | {peer} |")
    agree = [(k, v) for k, v in d.items() if k.endswith("/agreement") and v]
    old = [(k, v) for k, v in agree if "value_rel" in v]
    if old:
        out += [
            "",
            "Agreement (the largest over the pairs): "
            + "; ".join(
                f"{k.split('/')[1]} at {int(k.split('/')[0]):,} pairs "
                + ", ".join(f"{a} {b:.1e}" for a, b in v.items())
                for k, v in old
            )
            + " (value relative to 1 + |value|, gradients relative to max |grad|).",
        ]
    new = [(k, v) for k, v in agree if "value_median" in v]
    if new:
        out += [
            "",
            "Difference to ott-jax per pair, median / 99th percentile / largest over the pairs "
            "(value relative to 1 + |value|; each gradient max |difference| / max |ott's gradient| "
            "of the pair):",
            "",
            "| pairs | method | value | dx | dy | largest vs the lax.scan kernel (value / dx / dy) |",
            "| ---: | --- | ---: | ---: | ---: | ---: |",
        ]
        for k, v in new:
            q = lambda n: " / ".join(f"{v.get(f'{n}_{x}', math.nan):.1e}" for x in ("median", "p99", "max"))
            sc = " / ".join(
                f"{v[f'vs_jaxtele_{n}_max']:.1e}" for n in ("value", "dx", "dy") if f"vs_jaxtele_{n}_max" in v
            )
            out.append(
                f"| {int(k.split('/')[0]):,} | {k.split('/')[1]} | {q('value')} | {q('dx')} | {q('dy')} | {sc} |"
            )
    checks = [(k, v) for k, v in d.items() if k.endswith("/float64") and isinstance(v, dict) and "pairs" in v]
    if checks:
        out += [
            "",
            "Against float64 (tests/reference.py on the host), the largest over the checked pairs "
            "(those where the Pallas kernel and ott-jax differ most, and the first 4); "
            '"ott-jax highest": ott-jax recomputed at matmul precision highest:',
            "",
            "| pairs (checked) | method | value | dx | dy |",
            "| ---: | --- | ---: | ---: | ---: |",
        ]
        for k, v in checks:
            for name, r in v.items():
                if isinstance(r, dict):
                    out.append(
                        f"| {int(k.split('/')[0]):,} ({len(v['pairs'])}) | {name} | {r['value']:.1e} | "
                        f"{r.get('dx', math.nan):.1e} | {r.get('dy', math.nan):.1e} |"
                    )
    profiled = [(k, v) for k, v in d.items() if k.count("/") == 2 and k.endswith("/float64") and "value" in v]
    if profiled:
        out += [
            "",
            "Profiled settings against float64 (the largest over 6 pairs: the first 3, the middle one, the "
            "last 2): "
            + "; ".join(
                f"{k.split('/')[1]} at {int(k.split('/')[0]):,} pairs "
                + " / ".join(f"{v[n]:.1e}" for n in ("value", "dx", "dy") if n in v)
                for k, v in profiled
            )
            + " (value / dx / dy).",
        ]
    cached = [(k, v) for k, v in d.items() if k.endswith("/pallas cached first calls") and "value" in v]
    for k, v in cached:
        out += [
            "",
            f"First calls of the fused kernel at {int(k.split('/')[0]):,} pairs in a new process that "
            "finds this run's kernels in JAX's persistent compilation cache (`jax_compilation_cache_dir`): "
            + ", ".join(
                f"{n} {v[n]['first_s']:.1f} s (tracing and lowering {v[n]['lower_s']:.1f} s, "
                f"loading {v[n]['compile_s']:.1f} s)"
                for n in ("value", "value+grad")
                if n in v
            )
            + f"; the whole process, Python and JAX start included, {v.get('process_s', math.nan):.1f} s.",
        ]
    splits = [(k, v) for k, v in d.items() if isinstance(v, dict) and "compile_s" in v]
    if splits:
        out += [
            "",
            "First calls, s (tracing and lowering / XLA + Triton compile): "
            + "; ".join(
                f"{k.split('/')[1]} {k.split('/')[2]} at {int(k.split('/')[0]):,} pairs {v['lower_s']:.1f} / {v['compile_s']:.1f}"
                for k, v in splits
            )
            + ".",
        ]
    out.append("")
    return out


def _hsmm_forward_lines(h: dict, c: dict, sec: dict) -> list:
    """The HSMM forward pass against its floors and the measured scan floor."""
    r = h.get("forward", {})
    t = c["floor_terms"]
    out = [
        "| pass | measured ms | bandwidth floor ms | transcendental floor ms | flop floor ms | "
        "fraction of the bandwidth floor | fraction of the floor (max) | steps/s |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for key, label in (("forward", "vmap(forward)"), ("forward_many", "forward_many")):
        r = h.get(key, {})
        if key != "forward" and not r:
            continue
        if "s" in r:
            steps = c["sequences"] * c["T"]
            out.append(
                f"| {label} | {r['s'] * 1e3:,.2f} | {t['bytes_s'] * 1e3:.3f} | {t['transc_s'] * 1e3:.3f} | "
                f"{t['flops_s'] * 1e3:.3f} | {t['bytes_s'] / r['s']:.1%} | {c['floor_s'] / r['s']:.1%} | "
                f"{steps / r['s']:,.0f} |"
            )
        else:
            out.append(
                f"| {label} | {_ms(r) or 'not run'} | {t['bytes_s'] * 1e3:.3f} | {t['transc_s'] * 1e3:.3f} | "
                f"{t['flops_s'] * 1e3:.3f} | | | |"
            )
    out += [
        "",
        "Bytes: log-emissions read once, start / end / filtered and log c written once; "
        "transcendentals: the exp and log of every logsumexp (K^2 + 2 K Dmax + ... per step).",
    ]
    sf = h.get("forward/scan_floor", {})
    if "s" in sf and "s" in r:
        out.append(
            f"Measured scan floor (`scan_floor`: a vmapped lax.scan of {sf['steps']} steps that only reads "
            f"and rewrites the carried window (Dmax x K) and end vector and writes the four outputs): "
            f"{sf['s'] * 1e3:,.2f} ms; the forward pass is {r['s'] / sf['s']:,.1f}x of it."
        )
    out.append("")
    return out


def _hsmm_em_lines(h: dict, c: dict, sec: dict) -> list:
    """HSMM EM: restarts vmapped against one restart at a time."""
    one = h.get(f"em/{c['restarts'][0]}", {})
    out = [
        "| restarts | ms per iteration | ms per restart-iteration | first call s | vs one restart per iteration |",
        "| ---: | ---: | ---: | ---: | ---: |",
    ]
    for rr in c["restarts"]:
        r = h.get(f"em/{rr}", {})
        if "s" not in r:
            out.append(f"| {rr:,} | {_ms(r) or 'not run'} | | | |")
            continue
        it = r["s"] / c["n_iter"]
        ratio = f"{one['s'] * rr / r['s']:,.0f}x" if "s" in one and rr > 1 else ""
        out.append(f"| {rr:,} | {it * 1e3:,.2f} | {it / rr * 1e3:,.4f} | {r['first_s']:.1f} | {ratio} |")
    out += [
        "",
        "Last column: the time 1 restart would take for this many restarts run one after "
        "another, over the vmapped time.",
        "",
    ]
    return out


def _riccati_lines(rc: dict, c: dict, sec: dict) -> list:
    """Below the batched Riccati title: one row per ``<problems>/sequential`` entry, its time against
    its floor and against the measured scan floor (``<problems>/scan_floor``)."""
    out = [
        "| problems | ms | steps/s | floor ms (bytes / flops) | gap | measured scan floor ms | vs scan floor |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for b in c["batches"]:
        r = rc.get(f"{b}/sequential")
        if not r:
            continue
        if "s" not in r:
            out.append(f"| {b:,} | {_ms(r)} | | | | | |")
            continue
        t = r["floor_terms"]
        sf = rc.get(f"{b}/scan_floor", {})
        scan = f"{sf['s'] * 1e3:,.3f} | {r['s'] / sf['s']:,.1f}x" if "s" in sf else " | "
        out.append(
            f"| {b:,} | {r['s'] * 1e3:,.3f} | {r['steps'] / r['s']:,.0f} | "
            f"{t['bytes_s'] * 1e3:.4f} / {t['flops_s'] * 1e3:.4f} | {r['s'] / r['floor_s']:,.0f}x | {scan} |"
        )
    if any(k.endswith("/scan_floor") for k in rc):
        out += [
            "",
            "Measured scan floor (`scan_floor`): a vmapped lax.scan of the same horizon that only reads "
            "and rewrites the carried P and p and writes K and P per step.",
        ]
    out.append("")
    return out


# the sections rendered from their configuration entry, in the order of the tables: (section,
# configuration key, title (formatted with the configuration), the lines below the title of
# (section, its configuration, all sections))
CONFIGURED_SECTIONS = (
    ("soft_dtw", "config", "Soft-DTW, {length} x {length} x {dim}, gamma {gamma}, float32", _soft_dtw_lines),
    (
        "hsmm",
        "forward/config",
        "HSMM forward pass (K={K}, Dmax={Dmax}, T={T}, {sequences:,} sequences, float32)",
        _hsmm_forward_lines,
    ),
    ("hsmm", "em/config", "HSMM EM, {demos} x {T} x {D}, K={K}, Dmax={Dmax}, {n_iter} iterations", _hsmm_em_lines),
    (
        "riccati",
        "config",
        "Batched Riccati recursion (jaxtele.core.lqr.riccati vmapped), n={n}, m={m}, horizon {horizon}",
        _riccati_lines,
    ),
)


def render_tables(res) -> str:
    """The markdown of a results dict: one table per section, floor, measured, gap, peer ratio."""
    sec = res["sections"]
    out = []
    f = sec.get("floors", {})
    if f:
        out += ["### The card's ceilings (measured in this run)", "", "| ceiling | measured |", "| --- | ---: |"]
        if "copy" in f:
            out.append(
                f"| device copy, x + 1 over {f['copy']['bytes'] / 8 / 2**28:.0f} GiB (read + write) "
                f"| {f['copy']['GBps']:,.0f} GB/s |"
            )
        for p in ("highest", "default"):
            r = f.get(f"matmul_f32_{p}")
            if r:
                out.append(f"| float32 matrix product {r['n']}^3, precision {p} | {r['TFLOPs']:.1f} TFLOP/s |")
        if "transcendental" in f:
            r = f["transcendental"]
            out.append(f"| XLA exp + log, fused chain of log(1 + exp(-x)) | {r['Gps']:,.0f} G/s |")
        out.append("")
    for name, config, title, lines in CONFIGURED_SECTIONS:
        d = sec.get(name, {})
        if d.get(config):
            out += [f"### {title.format(**d[config])}", ""] + lines(d, d[config], sec)
    m = sec.get("mjx", {})
    loop = m.get("loop", {})
    legacy = sorted(
        {int(k.split("/")[1]) for k in m if k.startswith(("bare/", "closed/")) and k.split("/")[1].isdigit()}
    )
    if legacy:
        out += [
            "### MJX: bare physics and closed-loop pointing trials (paper-001 loop, 15 s, MJX physics)",
            "",
            "| batch | bare MJX steps/s | closed loop wall s | first call s | trials/s | "
            "physics steps/s in the loop | loop / bare | success |",
            "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        for b in legacy:
            br, cr = m.get(f"bare/{b}", {}), m.get(f"closed/{b}", {})
            bare = f"{br['steps_per_s'] / 1e6:,.1f} M" if "steps_per_s" in br else _ms(br)
            if "s" in cr:
                out.append(
                    f"| {b:,} | {bare} | {cr['s']:.1f} | {cr['first_s']:.1f} | {cr['trials_per_s']:,.0f} | "
                    f"{cr['physics_steps_per_s'] / 1e6:,.2f} M | {_f(cr.get('vs_bare'), '{:.0%}')} | "
                    f"{_f(cr.get('success'), '{:.0%}')} |"
                )
            else:
                why = cr.get("skipped") or ("OOM" if cr.get("oom") else cr.get("error", "not run")[:80])
                out.append(f"| {b:,} | {bare} | {why} | | | | | |")
        out += [
            "",
            f"Bare: a jitted scan of vmap(mjx.step) over the pointing scene (500 steps); loop: "
            f"{loop.get('control_steps')} control steps x {loop.get('substeps')} physics substeps per trial, "
            "through jaxtele.engine.pipeline.evaluate; wall = steady-state call (the first call compiles).",
            "",
        ]
    if m:
        out += (
            [f"### MJX, the pointing scene (paper-001 loop, {loop.get('control_steps')} control steps of 20 ms)", ""]
            if not legacy and loop
            else []
        )
        out += render_mjx_settings(m)
        if "error" in m:
            out += [f"MJX section failed: {m['error'][:300]}", ""]
    sw = sec.get("sweep", {})
    if sw:
        out += [
            "### Sweep: 100 points (arbiter.alpha_min) x 1,024 pointing trials",
            "",
            "| physics | evaluations run | chunks | s | trial evaluations/s | first chunk s (compile) |",
            "| --- | ---: | --- | ---: | ---: | ---: |",
        ]
        for ph in ("kinematic", "mjx"):
            r = sw.get(ph)
            if not r:
                continue
            if "evaluations_per_s" not in r:
                out.append(f"| {ph} | {r.get('skipped') or r.get('error', '')[:80]} | | | | |")
                continue
            out.append(
                f"| {ph} | {r['evaluations_done']:,} of {r['evaluations']:,} | "
                f"{'+'.join(str(c) for c in r['chunks'])} | {r['s']:.1f} | {_f(r['evaluations_per_s'], '{:,.0f}')} | "
                f"{r['first_chunk_s']:.1f} |"
            )
        out.append("")
    for name, v in sec.items():
        if isinstance(v, dict) and v.get("skipped") and name not in ("mjx", "sweep"):
            out.append(f"{name}: skipped ({v['skipped']}).")
        if isinstance(v, dict) and "error" in v and name not in ("mjx",):
            out.append(f"{name}: failed ({v['error'][:200]}).")
    return "\n".join(out)


PALLAS_PREDICTION = (
    "Prediction (written before any GPU run of the kernel, 2026-12-16): the lax.scan wavefront launches a few "
    "fused kernels per anti-diagonal (255 diagonals forward, 255 backward), so at 1,000 pairs it is "
    "bound by launches, not by the card. The fused kernel (`jaxtele.kernels.soft_dtw_pallas`: one GPU "
    "thread per pair, 32 pairs per one-warp program, the DP row of a 32-column strip in registers, two "
    "rows in flight, base-2 softmin with 2 ex2 + 1 lg2 per cell forward, 3 ex2 + 1 rcp backward, R "
    "stored once) is bound by the multi-function unit: about 24 cycles per cell per warp forward, so "
    "about 0.2-0.3 ms for the value at 1,000 pairs (one warp per SM sub-partition, 32 of 528 busy) "
    "and 0.5-0.6 ms for value+grad, i.e. >= 10x ott-jax's 3.6 / 7.1 ms (the issue's H100 figures); "
    "at 100,000 pairs the card is full: about 1.5-2 ms forward and 6-9 ms for value+grad, where "
    "writing and reading R (13 GB) is about half; memory 6.5 GB for R, so no out-of-memory."
)


WAVEFRONT_PREDICTION = (
    "Prediction for the wavefront layout (written before its first GPU run, 2026-12-25): at 10,000 pairs "
    "of 128 x 128 x 3 with 8 threads per pair (strips of 16 columns) and 4 pairs per one-warp program, "
    "80,000 threads in 2,500 programs, about 19 warps per SM: the card is about as full as the one-thread "
    "kernel's at 100,000 pairs (3,125 warps), so the rate per cell should approach that kernel's there "
    "(474 / 152 Gcells/s value / value+grad on the H200), less the pipeline's fill and drain (7 of 135 "
    "steps idle per thread) and the exchange per row (a store, a barrier and a load per 16 cells): value "
    "0.4-0.5 ms (330-410 Gcells/s), value+grad 1.2-1.5 ms (110-140 Gcells/s) on an H200, about 1.2x those "
    "times on an H100. Cold compile: one unrolled row of 16 cells per direction and no strip loop, like "
    "the strip layout at strips 16 / 16 and 1 row per step: about 2 s value, 6-8 s value+grad. At 100,000 "
    "pairs the card is full in both layouts, and the wavefront's extra work per cell makes it 0.8-1.0x "
    "the one-thread kernel's rate."
)


def render_pallas(res) -> str:
    """Prediction and outcome of the fused Pallas soft-DTW kernel from a results dict; with the
    wavefront layout's prediction and a column for the strip layout (one thread per pair) where
    the run measured it beside the default."""
    d = res["sections"].get("soft_dtw", {})
    rows = [
        "| pairs | Pallas value ms | value vs ott-jax | value vs lax.scan kernel | value vs one thread per pair | "
        "Pallas value+grad ms | value+grad vs ott-jax | value+grad vs lax.scan kernel | "
        "value+grad vs one thread per pair |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for pairs in d.get("config", {}).get("sizes", []):
        pv, pg = d.get(f"{pairs}/jaxtele pallas/value", {}), d.get(f"{pairs}/jaxtele pallas/value+grad", {})
        if not pv and not pg:
            continue

        def ratio(peer, mine):
            if "s" in peer and "s" in mine:
                return f"{peer['s'] / mine['s']:.1f}x"
            return "peer OOM" if peer.get("oom") else ("-" if "s" in mine else "")

        ov, og = d.get(f"{pairs}/ott-jax/value", {}), d.get(f"{pairs}/ott-jax/value+grad", {})
        xv, xg = d.get(f"{pairs}/jaxtele/value", {}), d.get(f"{pairs}/jaxtele/value+grad", {})
        one = f"{pairs}/pallas one thread per pair"
        sv, sg = d.get(f"{one}/value", {}), d.get(f"{one}/value+grad", {})
        rows.append(
            f"| {pairs:,} | {_ms(pv)} | {ratio(ov, pv)} | {ratio(xv, pv)} | {ratio(sv, pv)} | {_ms(pg)} | "
            f"{ratio(og, pg)} | {ratio(xg, pg)} | {ratio(sg, pg)} |"
        )
    wave = any(k.endswith("pallas one thread per pair/value") for k in d)
    return (
        f"## Fused Pallas soft-DTW: prediction and outcome [{card(res)}]\n\n{PALLAS_PREDICTION}\n\n"
        + (f"{WAVEFRONT_PREDICTION}\n\n" if wave else "")
        + f"Outcome ({res['date']}, {card(res)}, the same run as the table above; ratios = peer time / "
        f"Pallas time):\n\n" + "\n".join(rows) + "\n"
    )


def record_unrun(reason: str) -> int:
    """The GPU section when no GPU run could be made: what the script measures, the kernel's
    prediction, and why there is no outcome."""
    from jaxtele.studies.benchmarks import write_section

    text = (
        f"## GPU benchmarks (bench_gpu.py) [not run]\n\n"
        f"{datetime.date.today().isoformat()}: **not measured**: {reason}\n\n"
        "`. experiments/gpu_setup.sh && python experiments/bench_gpu.py` measures in one process "
        "(sections guarded, raw results in $OUT/gpu_results.json): the card's copy bandwidth, float32 "
        "matrix rate and XLA exp/log rate (the floors' inputs); soft-DTW value and value+grad at "
        "1,000 / 10,000 / 100,000 pairs of 128 x 128 x 3 for the fused Pallas kernel, ott-jax and the "
        "lax.scan kernel; the HSMM forward pass against its floors and EM with 1,000 restarts vs 1; "
        "batched Riccati; bare MJX and closed-loop pointing trials; a 100 x 1,024 sweep. Then "
        "`python experiments/bench_gpu.py --render gpu_results.json --write` writes the sections.\n\n"
        + PALLAS_PREDICTION
        + "\n\nOutcome: not measured. On CPU the fused kernel agrees with a "
        "float64 NumPy reference in the Pallas interpreter (tests/test_soft_dtw_pallas.py), and its "
        "forward and backward kernels lower to Triton for CUDA at 128 x 128 (jax.export for the cuda "
        "platform, on this CPU); compiling and timing them needs the GPU.\n"
    )
    write_section("bench_gpu.gpu", text)
    return 0


def card(res) -> str:
    kinds = "/".join(sorted(set(res.get("devices", []))))
    return "H200" if "H200" in kinds else "H100" if "H100" in kinds else (kinds or "unknown")


def load_runs(paths, commit=None) -> list:
    """The results dicts of ``paths`` (gpu_results.json files, or folders searched for *.json
    written by this script), runs of one card, date and commit (the file's, else ``commit``)
    merged into one dict in the order given: a later run's entries replace an earlier one's,
    section by section. Sorted by (date, card, commit)."""
    files = []
    for p in map(Path, paths):
        files += sorted(p.rglob("*.json")) if p.is_dir() else [p]
    merged: dict = {}
    for f in files:
        res = json.loads(f.read_text())
        if not isinstance(res, dict) or "sections" not in res or "devices" not in res:
            continue  # another script's output
        c = res.get("commit") or commit or "unknown"
        key = (res["date"], card(res), c)
        if key not in merged:
            merged[key] = {**res, "sections": {}, "runs": [], "commit": c}
        m = merged[key]
        for name, sec in res["sections"].items():
            m["sections"].setdefault(name, {}).update(sec)
        m["runs"].append(
            {"argv": res.get("argv", []), "elapsed_s": res.get("elapsed_s", 0.0), "file": f.name, "commit": c}
        )
        m["tiny"] = m.get("tiny") or res.get("tiny", False)
    return [merged[k] for k in sorted(merged)]


def run_line(res, commit=None) -> str:
    """Card, date, commit and each run's command line of a (merged) results dict."""
    runs = res.get("runs") or [
        {"argv": res.get("argv", []), "elapsed_s": res.get("elapsed_s", 0.0), "commit": res.get("commit")}
    ]
    commits = sorted({r.get("commit") or commit or "unknown" for r in runs})
    cmds = "; ".join(
        f"`bench_gpu.py {' '.join(a for a in r['argv'] if not a.startswith('/'))}` ({r['elapsed_s']:.0f} s)"
        for r in runs
    )
    return (
        f"Card: {', '.join(sorted(set(res.get('devices', []))))}; {res['date']}; commit "
        f"{', '.join(commits)}; {len(runs)} run(s): {cmds}."
    )


def render_one(res, commit=None) -> tuple:
    """(main section, Pallas section) of one card's merged results."""
    text = (
        f"## GPU benchmarks (bench_gpu.py) [{card(res)}, {res['date']}, {res.get('commit') or commit or 'unknown'}]\n\n"
        f"{run_line(res, commit)}\n\n"
        f"Machine: {res['machine']}; ott-jax {res.get('ott_jax', '-')}."
        + (" TINY RUN: smoke test, not a measurement." if res.get("tiny") else "")
        + "\n\n"
        + render_tables(res)
    )
    return text, render_pallas(res)


def render(paths, write=False, commit=None, path=None):
    """Print the sections of the runs in ``paths`` (see ``load_runs``); with write, replace each
    run's section of BENCHMARKS.md (``bench_gpu.<card>.<commit>``; ``path``: another file, for
    tests), the Pallas prediction-and-outcome section of each card from its latest run, and drop
    the section that said no run was made. Tiny runs are printed, never written."""
    from jaxtele.studies.benchmarks import BENCH_MD, drop_section, write_section

    target = Path(path) if path else BENCH_MD
    runs = load_runs(paths, commit)
    if not runs:
        raise SystemExit(f"--render: no results of bench_gpu.py in {', '.join(map(str, paths))}")
    latest = {
        card(r): r for r in runs if any(k.endswith("/jaxtele pallas/value") for k in r["sections"].get("soft_dtw", {}))
    }
    for res in runs:
        text, pallas = render_one(res, commit)
        print(text)
        if write and not res.get("tiny"):
            drop_section(f"bench_gpu.{card(res)}", target)  # a card's section named without a commit
            write_section(f"bench_gpu.{card(res)}.{res['commit']}", text, target)
        if latest.get(card(res)) is res:
            print(pallas)
            if write and not res.get("tiny"):
                write_section(f"bench_gpu.soft_dtw_pallas.{card(res)}", pallas, target)
    if write and not all(r.get("tiny") for r in runs):
        drop_section("bench_gpu.gpu", target)
    return 0


# name: (function, seconds it needs to start, its share of the budget); a section's deadline is
# the running sum of the shares of the sections run, in the order given, scaled to the budget.
# The shares: what each section took on an H100 / H200 at the default sizes (first calls
# included): floors 18 s, HSMM about 25 s, Riccati about 5 s, MJX about 200 s (50 s of bare
# physics, the model's fit, and per closed loop at 65,536 trials its compile, about 29 s, and one
# run, 49 s shipped), the sweep about 20 s (its build and compile about 10 s each), soft-DTW about 185 s (the Pallas kernel's compiles,
# 25-27 s for the value and 43-45 s for value+grad at each size, are most of it: at the last size
# the other paths run only if time is left) and its compile profile and cached first calls; the
# cheap sections first (the sweep before MJX, whose closed loops can overrun their share), soft-DTW
# last, where the budget's end cuts only its optional parts.
SECTIONS = {
    "floors": (bench_floors, 20, 20),
    "hsmm": (bench_hsmm, 20, 30),
    "riccati": (bench_riccati, 10, 10),
    "sweep": (bench_sweep, 20, 25),
    "mjx": (bench_mjx, 90, 230),
    "soft_dtw": (bench_soft_dtw, 60, 240),
}
# run only when named in --only: the compile profile without the rest of the soft-DTW section
EXTRA_SECTIONS = {"soft_dtw_profile": (bench_soft_dtw_profile, 45, 150)}


def git_commit():
    """The checkout's short commit hash, or None outside a git checkout (a plain copy on a card)."""
    import subprocess

    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="tiny sizes: a CPU smoke run of every section")
    ap.add_argument("--budget", type=float, default=530.0, help="seconds for the whole run")
    ap.add_argument("--only", default=",".join(SECTIONS))
    ap.add_argument("--out", default=os.environ.get("OUT", "."))
    ap.add_argument("--mjx-batches", default="65536", help="bare and closed-loop batch (the largest is used)")
    ap.add_argument("--dtw-sizes", default="10000,100000", help="soft-DTW batches (pairs)")
    ap.add_argument("--dtw-methods", default="", help="soft_dtw methods measured (default: all)")
    ap.add_argument(
        "--dtw-profile",
        default="",
        help="PROFILE_SETTINGS names the soft-DTW compile profile measures (default: all; none: no profile)",
    )
    ap.add_argument("--sweep-physics", default="kinematic", help="kinematic and / or mjx")
    ap.add_argument(
        "--mjx-loop",
        default="",
        help="MJX_SETTINGS names run in the closed loop beside the shipped one (default: all)",
    )
    ap.add_argument(
        "--render",
        nargs="+",
        metavar="PATH",
        help="results files or folders (experiments/results/gpu): print (and with --write, write) each card's sections",
    )
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--commit", help="the commit the runs were made at, where their files do not say")
    ap.add_argument("--unrun", help="write the GPU section saying why no run was made (REASON)")
    ap.add_argument(
        "--first-call",
        type=int,
        metavar="PAIRS",
        help="(run by the soft_dtw section in a new process) print the fused kernel's "
        "first calls at PAIRS pairs as JSON",
    )
    a = ap.parse_args(argv)
    if a.first_call:
        STATE.update(tiny=a.tiny, first_call=True)
        if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
            jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
        print(json.dumps(pallas_first_calls(a.first_call)))
        return 0
    if a.render:
        return render(a.render, write=a.write, commit=a.commit)
    if a.unrun:
        return record_unrun(a.unrun)
    STATE.update(
        budget=a.budget,
        out=Path(a.out),
        tiny=a.tiny,
        mjx_batches=tuple(int(b) for b in a.mjx_batches.split(",")),
        dtw_sizes=tuple(int(b) for b in a.dtw_sizes.split(",")),
        sweep_physics=tuple(a.sweep_physics.split(",")),
        mjx_loop=tuple(n for n in a.mjx_loop.split(",") if n),
        dtw_profile=None if not a.dtw_profile else [n for n in a.dtw_profile.split(",") if n not in ("", "none")],
        dtw_methods=[n for n in a.dtw_methods.split(",") if n] or None,
    )
    STATE["out"].mkdir(parents=True, exist_ok=True)
    fresh_cache = not os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if fresh_cache:
        # a fresh persistent cache: every first call below compiles, and the soft_dtw section's
        # new process (cached_first_calls) finds what this one compiled
        import tempfile

        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench-gpu-jax-cache-")
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    from jaxtele.studies.benchmarks import machine

    RESULTS.update(
        machine=machine(),
        date=datetime.date.today().isoformat(),
        tiny=a.tiny,
        devices=[d.device_kind for d in jax.devices()],
        jax=jax.__version__,
        argv=sys.argv[1:],
        commit=a.commit or git_commit(),
        compilation_cache={"dir": os.environ["JAX_COMPILATION_CACHE_DIR"], "fresh": fresh_cache},
    )
    try:
        import ott

        RESULTS["ott_jax"] = ott.__version__
    except ImportError:
        pass
    log(f"{RESULTS['machine']}")
    names = a.only.split(",")
    known = {**SECTIONS, **EXTRA_SECTIONS}
    total = sum(known[n][2] for n in names)
    share = 0.0
    for name in names:
        fn, need, part = known[name]
        share += part
        log(f"== {name}")
        guarded(name, fn, need, share / total * a.budget)
    log(f"done in {time.perf_counter() - STATE['t0']:.0f} s")
    save()
    return 0


if __name__ == "__main__":
    sys.exit(main())
