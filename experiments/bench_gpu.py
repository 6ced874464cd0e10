"""GPU benchmarks of issue 19 in one process: every hot path against its floor and its peer.

    . experiments/gpu_setup.sh && python experiments/bench_gpu.py [--tiny] [--budget 540] [--mjx-batches 4096,16384]
        [--only floors,soft_dtw,mjx,hsmm,sweep,riccati] [--out DIR]
    python experiments/bench_gpu.py --render experiments/results/gpu [--commit HASH] --write
        (here, afterwards: every run's raw files copied under experiments/results/gpu/; runs of one
        card and date merge into one section per card)
    python experiments/bench_gpu.py --unrun REASON      (no GPU could be had: say so in BENCHMARKS.md)

Sections, each guarded (an exception or an out-of-memory is recorded and the next one runs) and
given a share of the time budget; raw results go to OUT/gpu_results.json after every
measurement (OUT: --out, else $OUT, else .), a log to OUT/gpu_log.txt.

floors: the card's ceilings, measured: device copy bandwidth (x + 1 over 1 GiB, bytes read +
    written), float32 matrix rate (8192^3 at precision HIGHEST, and the default precision), and
    the rate of XLA's transcendentals (a fused chain of log(1 + exp(-x)) over 16 M elements).
soft_dtw: value and value+gradient (wrt x and y) of 128 x 128 pairs in 3-D, gamma 0.1, float32,
    at 1,000 / 10,000 / 100,000 pairs: ``jaxtele.dtw.soft_dtw`` vmapped (the lax.scan wavefront of
    ``jaxtele.kernels.soft_dtw``), the fused Pallas kernel ``jaxtele.kernels.soft_dtw_pallas``
    where it imports, and ott-jax's ``SoftDTW`` on the same data; agreement with ott-jax.
hsmm: the explicit-duration HSMM forward pass (``jaxtele.kernels.hsmm.forward`` vmapped over
    sequences, K=6, Dmax=60, T=200) against its bandwidth and transcendental floors; EM
    (``jaxtele.hsmm.fit``, 15 x 200 x 6, K=6, Dmax=60) with 1,000 restarts vmapped vs 1 restart.
riccati: ``jaxtele.lqr.riccati`` (n=6, m=3, horizon 100) vmapped over batches of problems.
mjx: bare MJX physics of the pointing scene (``vmap(mjx.step)`` in a scan) at 4,096 / 16,384
    worlds, and closed-loop pointing trials (15 s, MJX physics, the paper-001 loop) at 4,096 and
    16,384 trials through ``jaxtele.pipeline`` (``closed_loop`` below is the only place that
    touches it), with the ratio to bare physics.
sweep: 100 points (arbiter.alpha_min) x 1,024 trials, kinematic and MJX, trial evaluations/s.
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
from pathlib import Path

import numpy as np

import jax
import jax.numpy as jnp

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
    n = 2 ** 18 if STATE["tiny"] else 2 ** 28               # 1 GiB of float32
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
        record(s, f"matmul_f32_{prec}", {"n": m, "s": t, "TFLOPs": 2 * m ** 3 / t / 1e12})
        log(f"matmul float32 {prec}: {2 * m ** 3 / t / 1e12:.1f} TFLOP/s")
        free(c)
    free(a, b)
    n = 2 ** 14 if STATE["tiny"] else 2 ** 24
    chain = 32

    def softplus_chain(v):
        for _ in range(chain):
            v = jnp.log(1.0 + jnp.exp(-v))
        return v

    x = jax.random.uniform(jax.random.PRNGKey(3), (n,), jnp.float32)
    _, t, y = timed(jax.jit(softplus_chain), x, repeats=5)
    record(s, "transcendental", {"n": n, "per_element": 2 * chain, "s": t,
                                 "Gps": 2 * chain * n / t / 1e9})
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


# ------------------------------------------------------------------------------------------------
# (b) soft-DTW


def soft_dtw_methods(gamma):
    """{name: (value fn, value+grad fn)} of the batched methods: ours, Pallas (if present), ott."""
    from jaxtele import dtw
    ours = lambda a, b: dtw.soft_dtw(a, b, gamma)  # noqa: E731
    out = {}
    try:  # the fused kernel first: when time runs short, the slower methods are the ones left out
        from jaxtele.kernels import soft_dtw_pallas as P
        out["jaxtele pallas"] = lambda a, b: P.soft_dtw(a, b, gamma)  # noqa: E731
    except ImportError as e:
        log(f"soft_dtw: no Pallas kernel ({e})")
    try:
        from ott.geometry.costs import SoftDTW
        ott = SoftDTW(gamma)
        out["ott-jax"] = lambda a, b: ott(a, b)  # noqa: E731
    except ImportError as e:
        log(f"soft_dtw: no ott-jax ({e})")
    out["jaxtele"] = ours
    return {k: (jax.jit(jax.vmap(f)), jax.jit(jax.vmap(jax.value_and_grad(f, argnums=(0, 1)))))
            for k, f in out.items()}


def bench_soft_dtw():
    s = "soft_dtw"
    length, dim, gamma = (16, 3, 0.1) if STATE["tiny"] else (128, 3, 0.1)
    sizes = (8, 24) if STATE["tiny"] else (1000, 10000, 100000)
    record(s, "config", {"length": length, "dim": dim, "gamma": gamma, "sizes": sizes})
    methods = soft_dtw_methods(gamma)
    rng = np.random.default_rng(0)
    for pairs in sizes:
        if left() < 40:
            record(s, f"{pairs}", {"skipped": "budget"})
            break
        log(f"soft_dtw {pairs} pairs")
        x = jnp.asarray(np.cumsum(rng.normal(size=(pairs, length, dim)) * 0.1, axis=1), jnp.float32)
        y = jnp.asarray(np.cumsum(rng.normal(size=(pairs, length, dim)) * 0.1, axis=1), jnp.float32)
        cells = pairs * length * length
        # per cell: 3 exp + 1 log (2 exp + 1 log at the least) and ~20 flops; bytes: x, y read once
        fl, terms = floor_s(bytes_=4.0 * pairs * (2 * length * dim + 1), flops=20.0 * cells,
                            transc=3.0 * cells)
        fl_g, terms_g = floor_s(bytes_=4.0 * pairs * (4 * length * dim + 1), flops=40.0 * cells,
                                transc=3.0 * cells)
        record(s, f"{pairs}/floor", {"value_s": fl, "value_terms": terms, "grad_s": fl_g,
                                     "grad_terms": terms_g, "cells": cells})
        outs = {}
        for name, (fv, fg) in methods.items():
            reps = 5 if pairs <= 1000 else 3
            outs[name, "value"] = measure(s, f"{pairs}/{name}/value", fv, x, y, repeats=reps,
                                          extra={"cells": cells})
            outs[name, "grad"] = measure(s, f"{pairs}/{name}/value+grad", fg, x, y, repeats=reps,
                                         extra={"cells": cells})
            if left() < 30:
                break
        ref = outs.get(("ott-jax", "value"))
        refg = outs.get(("ott-jax", "grad"))
        for name in methods:
            v, g = outs.get((name, "value")), outs.get((name, "grad"))
            if name == "ott-jax" or v is None:
                continue
            agree = {}
            if ref is not None:
                agree["value_rel"] = float(jnp.max(jnp.abs(v - ref) / (1.0 + jnp.abs(ref))))
            if g is not None and refg is not None:
                agree["dx_rel"] = float(jnp.max(jnp.abs(g[1][0] - refg[1][0])) / jnp.max(jnp.abs(refg[1][0])))
                agree["dy_rel"] = float(jnp.max(jnp.abs(g[1][1] - refg[1][1])) / jnp.max(jnp.abs(refg[1][1])))
            if name != "jaxtele" and outs.get(("jaxtele", "value")) is not None:
                agree["value_vs_jaxtele"] = float(jnp.max(jnp.abs(v - outs["jaxtele", "value"])
                                                          / (1.0 + jnp.abs(outs["jaxtele", "value"]))))
            record(s, f"{pairs}/{name}/agreement", agree)
            log(f"  {name} agreement {agree}")
        del outs, ref, refg
        free(x, y)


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
    from jaxtele import hsmm
    from jaxtele.kernels import hsmm as K
    s = "hsmm"
    k, dmax, t_max, dim = 6, 60, 200, 6
    n_seq = 64 if STATE["tiny"] else 65536
    rng = np.random.default_rng(0)
    trans = rng.uniform(0.1, 1.0, (k, k)) * (1 - np.eye(k))
    trans /= trans.sum(1, keepdims=True)
    li = jnp.log(jnp.full((k,), 1.0 / k, jnp.float32))
    lt = jnp.asarray(np.log(np.maximum(trans, 1e-30)), jnp.float32)
    ld = hsmm.duration_log_pmf(jnp.asarray(rng.uniform(10, 40, k), jnp.float32),
                               jnp.asarray(rng.uniform(2, 8, k), jnp.float32), dmax)
    le = jnp.asarray(rng.normal(size=(n_seq, t_max, k)) * 3.0 - 5.0, jnp.float32)
    fwd = jax.jit(jax.vmap(K.forward, in_axes=(None, None, None, 0)))
    steps = n_seq * t_max
    # bytes: read log_emission (T K), write start, end, filtered (3 T K) and log_c (T)
    bytes_ = 4.0 * steps * (4 * k + 1)
    # per step: K^2 + 2 K Dmax + 2 K exp, 3 K + 1 log; about 6 K Dmax + 3 K^2 flops
    transc = steps * (k * k + 2 * k * dmax + 2 * k + 3 * k + 1)
    flops = steps * (6 * k * dmax + 3 * k * k)
    fl, terms = floor_s(bytes_=bytes_, flops=flops, transc=transc)
    record(s, "forward/config", {"K": k, "Dmax": dmax, "T": t_max, "sequences": n_seq,
                                 "bytes": bytes_, "transcendentals": transc, "flops": flops,
                                 "floor_s": fl, "floor_terms": terms})
    out = measure(s, "forward", fwd, li, lt, ld, le, repeats=3)
    if out is not None:
        record(s, "forward/finite", bool(jnp.all(jnp.isfinite(out.log_c))))
    del out
    free(le)
    # EM with restarts
    n_demo, n_iter = (4, 3) if STATE["tiny"] else (15, 10)
    restarts = (1, 8) if STATE["tiny"] else (1, 1000)
    data = jnp.asarray(_hsmm_demos(rng, n_demo, t_max, dim, k), jnp.float32)
    record(s, "em/config", {"demos": n_demo, "T": t_max, "D": dim, "K": k, "Dmax": dmax,
                            "n_iter": n_iter, "restarts": restarts})
    for r in restarts:
        if left() < 30:
            break
        fit = lambda d, r=r: hsmm.fit(jax.random.PRNGKey(0), d, k, dmax, n_iter, n_restarts=r)[1]  # noqa: E731
        measure(s, f"em/{r}", fit, data, repeats=2, extra={"restarts": r, "n_iter": n_iter})


# ------------------------------------------------------------------------------------------------
# (d) batched Riccati


def bench_riccati():
    from jaxtele import lqr
    s = "riccati"
    dim, order, horizon = 3, 2, 100
    n, m = dim * order, dim
    A, B = lqr.integrator(dim, order, 0.02)
    A, B = jnp.asarray(A, jnp.float32), jnp.asarray(B, jnp.float32)
    batches = (64, 256) if STATE["tiny"] else (1024, 16384, 131072)
    rng = np.random.default_rng(0)
    record(s, "config", {"n": n, "m": m, "horizon": horizon, "batches": batches})
    for bsz in batches:
        if left() < 25:
            break
        L = rng.normal(size=(bsz, n, n)) * 0.3
        Q = jnp.asarray(np.einsum("bij,bkj->bik", L, L) + 1e-2 * np.eye(n), jnp.float32)
        R = jnp.asarray(np.tile(np.eye(m) * 1e-2, (bsz, 1, 1)), jnp.float32)
        # the sequential scan only: the associative-scan variant takes minutes to compile
        for parallel in (False,):
            f = jax.jit(jax.vmap(lambda q, r, p=parallel: lqr.riccati(A, B, q, r, q, horizon, parallel=p)))
            steps = bsz * horizon
            # per step ~ 2 (2 n^3 + 3 m n^2 + m^2 n + m^3) flops; bytes: K (m n) and P (n n) out
            flops = steps * 2 * (2 * n ** 3 + 3 * m * n * n + m * m * n + m ** 3)
            fl, terms = floor_s(bytes_=4.0 * steps * (m * n + n * n), flops=flops)
            measure(s, f"{bsz}/{'parallel' if parallel else 'sequential'}", f, Q, R, repeats=3,
                    extra={"floor_s": fl, "floor_terms": terms, "steps": steps})
        free(Q, R)


# ------------------------------------------------------------------------------------------------
# (e) MJX: bare physics and the closed loop


def bare_physics(batch, n_steps):
    """Steps/s of a bare vmap(mjx.step) scan over ``batch`` worlds of the pointing scene."""
    from mujoco import mjx

    from jaxtele.sim import robots
    mj_model, mjx_model, _ = robots.load_scene("pointing")
    rng = np.random.default_rng(0)
    lo, hi = mj_model.actuator_ctrlrange[:, 0], mj_model.actuator_ctrlrange[:, 1]
    ctrl = jnp.asarray(rng.uniform(lo, hi, (batch, mj_model.nu)) * 0.3, jnp.float32)
    d0 = mjx.make_data(mjx_model)
    data = jax.vmap(lambda u: d0.replace(ctrl=u))(ctrl)

    @jax.jit
    def rollout(d):
        step = jax.vmap(lambda d: mjx.step(mjx_model, d))
        return jax.lax.scan(lambda d, _: (step(d), None), d, None, length=n_steps)[0].qpos

    first, best, q = timed(rollout, data, repeats=2)
    return {"batch": batch, "steps": n_steps, "first_s": first, "s": best,
            "steps_per_s": batch * n_steps / best, "finite": bool(jnp.all(jnp.isfinite(q))),
            "timestep": float(mj_model.opt.timestep)}


def closed_loop(cfg, physics, n, values=None, start=0):
    """The paper-001 loop through the public pipeline calls only (the lead keeps these working).
    Returns (pipeline, metrics fn of (values, keys), keys)."""
    from jaxtele import pipeline
    p = pipeline.build(cfg, physics=physics)
    keys = pipeline.trial_keys(cfg, start, n)
    return p, (lambda vals, ks: pipeline.evaluate(p, vals, ks)), keys


def pointing_cfg():
    """The shipped pointing config (tiny: fewer demonstrations, fit steps and control steps).
    Works with the config as a plain dict or as a ``Config`` with ``replace``."""
    from jaxtele import config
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


def bench_mjx():
    s = "mjx"
    batches = (16, 32) if STATE["tiny"] else STATE["mjx_batches"]
    n_steps = 20 if STATE["tiny"] else 500
    for b in batches:
        if left() < 30:
            break
        try:
            r = bare_physics(b, n_steps)
            record(s, f"bare/{b}", r)
            log(f"bare MJX {b} worlds: {r['steps_per_s'] / 1e6:.1f} M steps/s (first {r['first_s']:.1f} s)")
        except Exception as e:  # noqa: BLE001
            record(s, f"bare/{b}", {"error": err_text(e), "oom": is_oom(e)})
            log(f"bare MJX {b}: {err_text(e)}")
    cfg = pointing_cfg()
    t = time.perf_counter()
    p, run, _ = closed_loop(cfg, "mjx", 1)
    record(s, "build_s", time.perf_counter() - t)
    horizon_s = cfg_get(cfg, "task", "timeout")
    n_ctrl = getattr(p, "n_steps", None) or (cfg.get("n_steps") if isinstance(cfg, dict) else getattr(cfg, "n_steps", None))
    if not n_ctrl and horizon_s:
        n_ctrl = int(round(float(horizon_s) / 0.02))   # 50 Hz control
    n_ctrl = int(n_ctrl) if n_ctrl else None
    substeps = int(getattr(getattr(p, "control", None), "n_substeps", 10))
    record(s, "loop", {"control_steps": n_ctrl, "substeps": substeps, "horizon_s": horizon_s})
    from jaxtele import pipeline
    for b in batches:
        if left() < 60:
            record(s, f"closed/{b}", {"skipped": "budget"})
            break
        keys = pipeline.trial_keys(cfg, 0, b)
        try:
            first, best, m = timed(lambda k: run({}, k), keys, repeats=1)
        except Exception as e:  # noqa: BLE001
            record(s, f"closed/{b}", {"error": err_text(e), "oom": is_oom(e)})
            log(f"closed loop {b}: {err_text(e)}")
            continue
        row = {"trials": b, "first_s": first, "s": best, "trials_per_s": b / best,
               "physics_steps_per_s": b * (n_ctrl or 0) * substeps / best}
        for key in ("success", "completion_time"):
            if key in m:
                row[key] = float(jnp.mean(jnp.asarray(m[key], jnp.float32)))
        bare = RESULTS["sections"][s].get(f"bare/{b}", {}).get("steps_per_s")
        if bare:
            row["vs_bare"] = row["physics_steps_per_s"] / bare
        record(s, f"closed/{b}", row)
        log(f"closed loop {b} trials: {best:.1f} s wall ({first:.1f} s first call), "
            f"{row['physics_steps_per_s'] / 1e6:.2f} M physics steps/s, vs bare {row.get('vs_bare')}")


# ------------------------------------------------------------------------------------------------
# (f) sweep


def bench_sweep():
    s = "sweep"
    n_points, n_trials = (4, 8) if STATE["tiny"] else (100, 1024)
    from jaxtele import pipeline
    cfg = pointing_cfg()
    alpha = np.repeat(np.linspace(0.0, 0.9, n_points), n_trials)
    base_keys = np.asarray(pipeline.trial_keys(cfg, 0, n_trials))
    keys_all = np.tile(base_keys, (n_points, 1))
    total = n_points * n_trials
    # kinematic: 5 equal chunks (one compile); mjx: the chunk sizes the closed loop compiled
    big = max(STATE["mjx_batches"])
    mjx_chunks = [big] * -(-total // big)      # the last chunk padded: no compile of a new size
    plans = {"kinematic": [total // 5] * 5 if not STATE["tiny"] else [16, 16],
             "mjx": mjx_chunks if not STATE["tiny"] else [16, 16]}
    for physics, chunks in plans.items():
        if left() < 60:
            record(s, physics, {"skipped": "budget"})
            continue
        try:
            p, run, _ = closed_loop(cfg, physics, 1)
            padded = sum(chunks)
            alpha_p, keys_p = np.resize(alpha, padded), np.resize(keys_all, (padded,) + keys_all.shape[1:])
            t = time.perf_counter()
            jax.block_until_ready(run({"arbiter.alpha_min": alpha_p[:chunks[0]]}, keys_p[:chunks[0]]))
            compile_s = time.perf_counter() - t
            done, t_run, pos, costs = 0, 0.0, 0, []
            for c in chunks:
                if left() < 15:
                    break
                t = time.perf_counter()
                m = jax.block_until_ready(run({"arbiter.alpha_min": alpha_p[pos:pos + c]}, keys_p[pos:pos + c]))
                t_run += time.perf_counter() - t
                real = min(c, total - pos)
                costs.append(np.asarray(m.get("cost", m.get("completion_time", np.nan)))[:real])
                pos += c
                done += real
            row = {"points": n_points, "trials": n_trials, "chunks": chunks, "evaluations_done": done,
                   "evaluations": total, "first_chunk_s": compile_s, "s": t_run,
                   "evaluations_per_s": pos / t_run if t_run else None, "complete": done == total,
                   "evaluated_incl_padding": pos}
            if done:
                c = np.concatenate(costs)
                row["mean_cost"] = float(np.mean(c))
            record(s, physics, row)
            log(f"sweep {physics}: {done}/{total} evaluations in {t_run:.1f} s = "
                f"{row['evaluations_per_s']} /s")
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
    return f"{row['s'] * 1e3:,.2f}"


def render_tables(res) -> str:
    """The markdown of a results dict: one table per section, floor, measured, gap, peer ratio."""
    sec = res["sections"]
    out = []
    f = sec.get("floors", {})
    if f:
        out += ["### The card's ceilings (measured in this run)", "",
                "| ceiling | measured |", "| --- | ---: |"]
        if "copy" in f:
            out.append(f"| device copy, x + 1 over {f['copy']['bytes'] / 8 / 2 ** 28:.0f} GiB (read + write) "
                       f"| {f['copy']['GBps']:,.0f} GB/s |")
        for p in ("highest", "default"):
            r = f.get(f"matmul_f32_{p}")
            if r:
                out.append(f"| float32 matrix product {r['n']}^3, precision {p} | {r['TFLOPs']:.1f} TFLOP/s |")
        if "transcendental" in f:
            r = f["transcendental"]
            out.append(f"| XLA exp + log, fused chain of log(1 + exp(-x)) | {r['Gps']:,.0f} G/s |")
        out.append("")
    d = sec.get("soft_dtw", {})
    if d.get("config"):
        c = d["config"]
        out += [f"### Soft-DTW, {c['length']} x {c['length']} x {c['dim']}, gamma {c['gamma']}, float32", "",
                "Floor: 3 transcendentals per cell (2 exp + 1 log at the least) over XLA's measured "
                "exp/log rate, or the bytes of x and y over the copy bandwidth, whichever is larger. "
                "Gcells/s = pairs x 128 x 128 / time."
                + ("" if f else " This run measured no ceilings: the floor uses the script's assumed "
                   "3,000 GB/s, 50 TFLOP/s and 2,000 G/s exp/log."), "",
                "| pairs | method | value ms | value Gcells/s | value+grad ms | value+grad Gcells/s | "
                "floor value / grad ms | gap value / grad | vs ott-jax value / grad |",
                "| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for pairs in c["sizes"]:
            fl = d.get(f"{pairs}/floor")
            if fl is None:
                continue
            names = sorted({k.split("/")[1] for k in d if k.startswith(f"{pairs}/") and k.count("/") == 2
                            and k.split("/")[1] != "floor"})
            ott_v, ott_g = d.get(f"{pairs}/ott-jax/value", {}), d.get(f"{pairs}/ott-jax/value+grad", {})
            for name in names:
                v, g = d.get(f"{pairs}/{name}/value", {}), d.get(f"{pairs}/{name}/value+grad", {})
                ok_v, ok_g = "s" in v, "s" in g
                gc = lambda r: _f(fl["cells"] / r["s"] / 1e9, "{:,.2f}") if "s" in r else ""  # noqa: E731
                gap = (f"{v['s'] / fl['value_s']:,.0f}x" if ok_v else "") + " / " + \
                      (f"{g['s'] / fl['grad_s']:,.0f}x" if ok_g else "")
                if name == "ott-jax":
                    peer = ""
                else:
                    pv = f"{ott_v['s'] / v['s']:.1f}x" if ok_v and "s" in ott_v else "-"
                    pg = f"{ott_g['s'] / g['s']:.1f}x" if ok_g and "s" in ott_g else (
                        "ott OOM" if ott_g.get("oom") else "-")
                    peer = f"{pv} / {pg}"
                out.append(f"| {pairs:,} | {name} | {_ms(v)} | {gc(v)} | {_ms(g)} | {gc(g)} | "
                           f"{fl['value_s'] * 1e3:.3f} / {fl['grad_s'] * 1e3:.3f} | {gap} | {peer} |")
        agree = [(k, v) for k, v in d.items() if k.endswith("/agreement") and v]
        if agree:
            out += ["", "Agreement: " + "; ".join(
                f"{k.split('/')[1]} at {int(k.split('/')[0]):,} pairs " + ", ".join(f"{a} {b:.1e}" for a, b in v.items())
                for k, v in agree) + " (value relative to 1 + |value|, gradients relative to max |grad|)."]
        out.append("")
    h = sec.get("hsmm", {})
    if h.get("forward/config"):
        c, r = h["forward/config"], h.get("forward", {})
        t = c["floor_terms"]
        out += [f"### HSMM forward pass (K={c['K']}, Dmax={c['Dmax']}, T={c['T']}, {c['sequences']:,} sequences, float32)", "",
                "| measured ms | bandwidth floor ms | transcendental floor ms | flop floor ms | "
                "fraction of the bandwidth floor | fraction of the floor (max) | steps/s |",
                "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        if "s" in r:
            steps = c["sequences"] * c["T"]
            out.append(f"| {r['s'] * 1e3:,.2f} | {t['bytes_s'] * 1e3:.3f} | {t['transc_s'] * 1e3:.3f} | "
                       f"{t['flops_s'] * 1e3:.3f} | {t['bytes_s'] / r['s']:.1%} | {c['floor_s'] / r['s']:.1%} | "
                       f"{steps / r['s']:,.0f} |")
        else:
            out.append(f"| {_ms(r) or 'not run'} | {t['bytes_s'] * 1e3:.3f} | {t['transc_s'] * 1e3:.3f} | "
                       f"{t['flops_s'] * 1e3:.3f} | | | |")
        out += ["", "Bytes: log-emissions read once, start / end / filtered and log c written once; "
                "transcendentals: the exp and log of every logsumexp (K^2 + 2 K Dmax + ... per step).", ""]
    if h.get("em/config"):
        c = h["em/config"]
        out += [f"### HSMM EM, {c['demos']} x {c['T']} x {c['D']}, K={c['K']}, Dmax={c['Dmax']}, {c['n_iter']} iterations", "",
                "| restarts | ms per iteration | ms per restart-iteration | first call s | vs one restart per iteration |",
                "| ---: | ---: | ---: | ---: | ---: |"]
        one = h.get(f"em/{c['restarts'][0]}", {})
        for rr in c["restarts"]:
            r = h.get(f"em/{rr}", {})
            if "s" not in r:
                out.append(f"| {rr:,} | {_ms(r) or 'not run'} | | | |")
                continue
            it = r["s"] / c["n_iter"]
            ratio = f"{one['s'] * rr / r['s']:,.0f}x" if "s" in one and rr > 1 else ""
            out.append(f"| {rr:,} | {it * 1e3:,.2f} | {it / rr * 1e3:,.4f} | {r['first_s']:.1f} | {ratio} |")
        out += ["", "Last column: the time 1 restart would take for this many restarts run one after "
                "another, over the vmapped time.", ""]
    rc = sec.get("riccati", {})
    if rc.get("config"):
        c = rc["config"]
        out += [f"### Batched Riccati recursion (jaxtele.lqr.riccati vmapped), n={c['n']}, m={c['m']}, horizon {c['horizon']}", "",
                "| problems | ms | steps/s | floor ms (bytes / flops) | gap |", "| ---: | ---: | ---: | ---: | ---: |"]
        for b in c["batches"]:
            r = rc.get(f"{b}/sequential")
            if not r:
                continue
            if "s" not in r:
                out.append(f"| {b:,} | {_ms(r)} | | | |")
                continue
            t = r["floor_terms"]
            out.append(f"| {b:,} | {r['s'] * 1e3:,.3f} | {r['steps'] / r['s']:,.0f} | "
                       f"{t['bytes_s'] * 1e3:.4f} / {t['flops_s'] * 1e3:.4f} | {r['s'] / r['floor_s']:,.0f}x |")
        out.append("")
    m = sec.get("mjx", {})
    if m:
        loop = m.get("loop", {})
        out += ["### MJX: bare physics and closed-loop pointing trials (paper-001 loop, 15 s, MJX physics)", "",
                "| batch | bare MJX steps/s | closed loop wall s | first call s | trials/s | "
                "physics steps/s in the loop | loop / bare | success |",
                "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for b in sorted({int(k.split("/")[1]) for k in m if k.startswith(("bare/", "closed/"))}):
            br, cr = m.get(f"bare/{b}", {}), m.get(f"closed/{b}", {})
            bare = f"{br['steps_per_s'] / 1e6:,.1f} M" if "steps_per_s" in br else _ms(br)
            if "s" in cr:
                out.append(f"| {b:,} | {bare} | {cr['s']:.1f} | {cr['first_s']:.1f} | {cr['trials_per_s']:,.0f} | "
                           f"{cr['physics_steps_per_s'] / 1e6:,.2f} M | {_f(cr.get('vs_bare'), '{:.0%}')} | "
                           f"{_f(cr.get('success'), '{:.0%}')} |")
            else:
                why = cr.get("skipped") or ("OOM" if cr.get("oom") else cr.get("error", "not run")[:80])
                out.append(f"| {b:,} | {bare} | {why} | | | | | |")
        if "error" in m:
            out += ["", f"Closed loop failed: {m['error'][:300]}"]
        out += ["", f"Bare: a jitted scan of vmap(mjx.step) over the pointing scene (500 steps); loop: "
                f"{loop.get('control_steps')} control steps x {loop.get('substeps')} physics substeps per trial, "
                "through jaxtele.pipeline.evaluate; wall = steady-state call (the first call compiles).", ""]
    sw = sec.get("sweep", {})
    if sw:
        out += ["### Sweep: 100 points (arbiter.alpha_min) x 1,024 pointing trials", "",
                "| physics | evaluations run | chunks | s | trial evaluations/s | first chunk s (compile) |",
                "| --- | ---: | --- | ---: | ---: | ---: |"]
        for ph in ("kinematic", "mjx"):
            r = sw.get(ph)
            if not r:
                continue
            if "evaluations_per_s" not in r:
                out.append(f"| {ph} | {r.get('skipped') or r.get('error', '')[:80]} | | | | |")
                continue
            out.append(f"| {ph} | {r['evaluations_done']:,} of {r['evaluations']:,} | "
                       f"{'+'.join(str(c) for c in r['chunks'])} | {r['s']:.1f} | {_f(r['evaluations_per_s'], '{:,.0f}')} | "
                       f"{r['first_chunk_s']:.1f} |")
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
    "writing and reading R (13 GB) is about half; memory 6.5 GB for R, so no out-of-memory.")


def render_pallas(res) -> str:
    """Prediction and outcome of the fused Pallas soft-DTW kernel from a results dict."""
    d = res["sections"].get("soft_dtw", {})
    rows = ["| pairs | Pallas value ms | value vs ott-jax | value vs lax.scan kernel | Pallas value+grad ms | "
            "value+grad vs ott-jax | value+grad vs lax.scan kernel |",
            "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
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
        rows.append(f"| {pairs:,} | {_ms(pv)} | {ratio(ov, pv)} | {ratio(xv, pv)} | {_ms(pg)} | "
                    f"{ratio(og, pg)} | {ratio(xg, pg)} |")
    return (f"## Fused Pallas soft-DTW: prediction and outcome [{card(res)}]\n\n{PALLAS_PREDICTION}\n\n"
            f"Outcome ({res['date']}, {card(res)}, the same run as the table above; ratios = peer time / "
            f"Pallas time):\n\n" + "\n".join(rows) + "\n")


def record_unrun(reason: str) -> int:
    """The GPU section when no GPU run could be made: what the script measures, the kernel's
    prediction, and why there is no outcome."""
    from benchmd import write_section
    text = (f"## GPU benchmarks (bench_gpu.py) [not run]\n\n"
            f"{datetime.date.today().isoformat()}: **not measured**: {reason}\n\n"
            "`. experiments/gpu_setup.sh && python experiments/bench_gpu.py` measures in one process "
            "(sections guarded, raw results in $OUT/gpu_results.json): the card's copy bandwidth, float32 "
            "matrix rate and XLA exp/log rate (the floors' inputs); soft-DTW value and value+grad at "
            "1,000 / 10,000 / 100,000 pairs of 128 x 128 x 3 for the fused Pallas kernel, ott-jax and the "
            "lax.scan kernel; the HSMM forward pass against its floors and EM with 1,000 restarts vs 1; "
            "batched Riccati; bare MJX and closed-loop pointing trials; a 100 x 1,024 sweep. Then "
            "`python experiments/bench_gpu.py --render gpu_results.json --write` writes the sections.\n\n"
            + PALLAS_PREDICTION + "\n\nOutcome: not measured. On CPU the fused kernel agrees with a "
            "float64 NumPy reference in the Pallas interpreter (tests/test_soft_dtw_pallas.py), and its "
            "forward and backward kernels lower to Triton for CUDA at 128 x 128 (jax.export for the cuda "
            "platform, on this CPU); compiling and timing them needs the GPU.\n")
    write_section("bench_gpu.gpu", text)
    return 0


def card(res) -> str:
    kinds = "/".join(sorted(set(res.get("devices", []))))
    return "H200" if "H200" in kinds else "H100" if "H100" in kinds else (kinds or "unknown")


def load_runs(paths) -> list:
    """The results dicts of ``paths`` (gpu_results.json files, or folders searched for *.json
    written by this script), runs of one card and date merged into one dict in the order given:
    a later run's entries replace an earlier one's, section by section. Sorted by (date, card)."""
    files = []
    for p in map(Path, paths):
        files += sorted(p.rglob("*.json")) if p.is_dir() else [p]
    merged: dict = {}
    for f in files:
        res = json.loads(f.read_text())
        if not isinstance(res, dict) or "sections" not in res or "devices" not in res:
            continue                                     # another script's output
        key = (res["date"], card(res))
        if key not in merged:
            merged[key] = {**res, "sections": {}, "runs": []}
        m = merged[key]
        for name, sec in res["sections"].items():
            m["sections"].setdefault(name, {}).update(sec)
        m["runs"].append({"argv": res.get("argv", []), "elapsed_s": res.get("elapsed_s", 0.0),
                          "file": f.name, "commit": res.get("commit")})
        m["tiny"] = m.get("tiny") or res.get("tiny", False)
    return [merged[k] for k in sorted(merged)]


def run_line(res, commit=None) -> str:
    """Card, date, commit and each run's command line of a (merged) results dict."""
    runs = res.get("runs") or [{"argv": res.get("argv", []), "elapsed_s": res.get("elapsed_s", 0.0),
                                "commit": res.get("commit")}]
    commits = sorted({r.get("commit") or commit or "unknown" for r in runs})
    cmds = "; ".join(f"`bench_gpu.py {' '.join(a for a in r['argv'] if not a.startswith('/'))}`"
                     f" ({r['elapsed_s']:.0f} s)" for r in runs)
    return (f"Card: {', '.join(sorted(set(res.get('devices', []))))}; {res['date']}; commit "
            f"{', '.join(commits)}; {len(runs)} run(s): {cmds}.")


def render_one(res, commit=None) -> tuple:
    """(main section, Pallas section) of one card's merged results."""
    text = (f"## GPU benchmarks (bench_gpu.py) [{card(res)}, {res['date']}]\n\n"
            f"{run_line(res, commit)}\n\n"
            f"Machine: {res['machine']}; ott-jax {res.get('ott_jax', '-')}."
            + (" TINY RUN: smoke test, not a measurement." if res.get("tiny") else "") + "\n\n"
            + render_tables(res))
    return text, render_pallas(res)


def render(paths, write=False, commit=None, path=None):
    """Print the sections of the runs in ``paths`` (see ``load_runs``); with write, replace the
    card's sections of BENCHMARKS.md (``path``: another file, for tests) and drop the section
    that said no run was made. Tiny runs are printed, never written."""
    from benchmd import BENCH_MD, drop_section, write_section
    target = Path(path) if path else BENCH_MD
    runs = load_runs(paths)
    if not runs:
        raise SystemExit(f"--render: no results of bench_gpu.py in {', '.join(map(str, paths))}")
    for res in runs:
        text, pallas = render_one(res, commit)
        print(text)
        print(pallas)
        if write and not res.get("tiny"):
            write_section(f"bench_gpu.{card(res)}", text, target)
            write_section(f"bench_gpu.soft_dtw_pallas.{card(res)}", pallas, target)
    if write and not all(r.get("tiny") for r in runs):
        drop_section("bench_gpu.gpu", target)
    return 0


# name: (function, seconds it needs to start, its share of the budget); a section's deadline is
# the running sum of the shares of the sections run, in the order given, scaled to the budget
SECTIONS = {"floors": (bench_floors, 20, 10), "soft_dtw": (bench_soft_dtw, 60, 150),
            "mjx": (bench_mjx, 90, 140), "hsmm": (bench_hsmm, 40, 50),
            "sweep": (bench_sweep, 60, 50), "riccati": (bench_riccati, 30, 20)}


def git_commit():
    """The checkout's short commit hash, or None outside a git checkout (a plain copy on a card)."""
    import subprocess
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="tiny sizes: a CPU smoke run of every section")
    ap.add_argument("--budget", type=float, default=540.0, help="seconds for the whole run")
    ap.add_argument("--only", default=",".join(SECTIONS))
    ap.add_argument("--out", default=os.environ.get("OUT", "."))
    ap.add_argument("--mjx-batches", default="4096,16384", help="bare and closed-loop batches")
    ap.add_argument("--render", nargs="+", metavar="PATH",
                    help="results files or folders (experiments/results/gpu): print (and with "
                         "--write, write) each card's sections")
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--commit", help="the commit the runs were made at, where their files do not say")
    ap.add_argument("--unrun", help="write the GPU section saying why no run was made (REASON)")
    a = ap.parse_args(argv)
    if a.render:
        return render(a.render, write=a.write, commit=a.commit)
    if a.unrun:
        return record_unrun(a.unrun)
    STATE.update(budget=a.budget, out=Path(a.out), tiny=a.tiny,
                 mjx_batches=tuple(int(b) for b in a.mjx_batches.split(",")))
    STATE["out"].mkdir(parents=True, exist_ok=True)
    from benchmd import machine
    RESULTS.update(machine=machine(), date=datetime.date.today().isoformat(), tiny=a.tiny,
                   devices=[d.device_kind for d in jax.devices()], jax=jax.__version__,
                   argv=sys.argv[1:], commit=a.commit or git_commit())
    try:
        import ott
        RESULTS["ott_jax"] = ott.__version__
    except ImportError:
        pass
    log(f"{RESULTS['machine']}")
    names = a.only.split(",")
    total = sum(SECTIONS[n][2] for n in names)
    share = 0.0
    for name in names:
        fn, need, part = SECTIONS[name]
        share += part
        log(f"== {name}")
        guarded(name, fn, need, share / total * a.budget)
    log(f"done in {time.perf_counter() - STATE['t0']:.0f} s")
    save()
    return 0


if __name__ == "__main__":
    sys.exit(main())
