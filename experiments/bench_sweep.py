"""Sweep and tuning benchmarks: trial evaluations per second, a gradient step against the forward
pass, memory per trial.

    python experiments/bench_sweep.py [--quick] [--points 16] [--trials 256] [--chunks 1024,4096]
                                      [--physics kinematic,mjx] [--grad-batch 64] [--write]

sweep throughput: ``jaxtele.studies.sweep.evaluate_sharded`` (the flat, vmapped, sharded evaluation of a
sweep) of P points x N pointing trials (15 s each, the paper-001 loop: inverse-LQR predictor,
sigmoid arbiter) in chunks of C evaluations; trial evaluations/s = P N / steady-state time (the
compile apart). Baseline in the same run: the per-point loop a user writes without the sweep
module, ``jaxtele.engine.pipeline.evaluate`` of one point's N trials at a time (P calls, one
compilation); the ratio is sweep / loop.

gradient step: ``jax.value_and_grad`` of ``jaxtele.engine.pipeline.cost`` (the soft cost, kinematic
physics) wrt two arbiter parameters on a batch of B trials, against the forward soft cost of the
same batch (both jitted, steady state); ratio = grad / forward time.

memory per trial: XLA's compiled memory analysis (temp + output + argument bytes) of the forward
evaluation and of the gradient step, divided by the batch.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxtele.engine import config
from jaxtele.engine import pipeline as PL
from jaxtele.sim import trial
from jaxtele.studies import sweep
from jaxtele.studies.benchmarks import backend, best, machine, write_section


def _cfg(physics, quick):
    cfg = config.load("pointing").replace(physics=physics)
    if quick:
        cfg = cfg.replace(n_steps=100, **{"demos.n_demos": 10, "model.n_iter": 30})
    return cfg


def bench_throughput(physics, P, N, chunks, repeats, quick):
    cfg = _cfg(physics, quick)
    pipe = PL.build(cfg)
    o = np.linspace(-5.0, 15.0, P)
    keys = np.asarray(PL.trial_keys(cfg, 0, N))
    rows = []

    # baseline: one point at a time
    def loop():
        out = None
        for p in range(P):
            out = PL.evaluate(pipe, {"arbiter.sigmoid_o": o[p]}, keys)
        return out

    t0 = time.perf_counter()
    jax.block_until_ready(PL.evaluate(pipe, {"arbiter.sigmoid_o": o[0]}, keys))
    compile_loop = time.perf_counter() - t0
    t_loop = best(loop, repeats)
    rows.append((f"per-point loop ({P} calls of {N} trials)", N, P * N / t_loop, compile_loop, None))

    vals_all = {"arbiter.sigmoid_o": np.repeat(o, N)}
    keys_all = np.tile(keys, (P, 1))
    D = jax.device_count()
    for C_ in chunks:
        C_ = -(-min(C_, P * N) // D) * D
        n_chunks = -(-P * N // C_)
        pad = n_chunks * C_ - P * N
        v = {"arbiter.sigmoid_o": np.concatenate([vals_all["arbiter.sigmoid_o"], np.zeros(pad)])}
        k = np.concatenate([keys_all, np.repeat(keys_all[:1], pad, 0)])

        def sweep_all():
            out = None
            for c in range(n_chunks):
                sl = slice(c * C_, (c + 1) * C_)
                out = sweep.evaluate_sharded(pipe, {"arbiter.sigmoid_o": v["arbiter.sigmoid_o"][sl]}, k[sl])
            return out["cost"]

        t0 = time.perf_counter()
        sweep.evaluate_sharded(pipe, {"arbiter.sigmoid_o": v["arbiter.sigmoid_o"][:C_]}, k[:C_])
        compile_s = time.perf_counter() - t0
        t = best(sweep_all, repeats)
        rows.append((f"jaxtele.studies.sweep, chunks of {C_} on {D} device(s)", C_, P * N / t, compile_s, t_loop / t))
    return cfg, rows


def _mem(compiled):
    try:
        m = compiled.memory_analysis()
        return m.temp_size_in_bytes + m.output_size_in_bytes + m.argument_size_in_bytes
    except Exception:  # noqa: BLE001 - not every backend reports it
        return float("nan")


def bench_grad(B, repeats, quick):
    cfg = _cfg("kinematic", quick)
    pipe = PL.build(cfg)
    soft = PL.Soft(temperature=0.01)
    keys = PL.trial_keys(cfg, 0, B)
    x = {"arbiter.sigmoid_o": jnp.asarray(5.0), "arbiter.alpha_min": jnp.asarray(0.3)}
    fwd = jax.jit(lambda x, k: PL.cost(pipe, x, k, soft))
    grad = jax.jit(jax.value_and_grad(lambda x, k: PL.cost(pipe, x, k, soft)))
    hard = jax.jit(lambda k: trial.evaluate_traced(pipe, trial.full_values(pipe, {}, B), k)["cost"])
    out = []
    for name, f, args in (
        ("hard forward (evaluate)", hard, (keys,)),
        ("soft forward (cost)", fwd, (x, keys)),
        ("soft value_and_grad (2 parameters)", grad, (x, keys)),
    ):
        t0 = time.perf_counter()
        compiled = f.lower(*args).compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(f(*args))
        t = best(lambda: f(*args), repeats)
        out.append((name, t, compile_s, _mem(compiled) / B))
    return cfg, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    ap.add_argument("--points", type=int, default=16)
    ap.add_argument("--trials", type=int, default=256)
    ap.add_argument("--chunks", default="1024,4096")
    ap.add_argument("--physics", default="kinematic")
    ap.add_argument("--grad-batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.points, a.trials, a.chunks, a.grad_batch, a.repeats = 2, 8, "8", 4, 1
    chunks = [int(c) for c in a.chunks.split(",")]
    n_dev = jax.device_count()
    lines = [
        f"## Sweeps and tuning (bench_sweep.py) [{backend()}{f', {n_dev} devices' if n_dev > 1 else ''}]",
        "",
        f"`python experiments/bench_sweep.py --points {a.points} --trials {a.trials} --chunks {a.chunks} "
        f"--physics {a.physics} --grad-batch {a.grad_batch}`",
        "",
        f"Machine: {machine()}; {datetime.date.today().isoformat()}; pointing (paper 001 loop: inverse-LQR "
        f"predictor, sigmoid arbiter, depth-camera operator), "
        f"{'100-step' if a.quick else '15 s (750-step)'} trials, float32, best of {a.repeats}."
        + (" QUICK RUN: smoke test, not a measurement." if a.quick else ""),
        "",
    ]
    for physics in a.physics.split(","):
        _, rows = bench_throughput(physics, a.points, a.trials, chunks, a.repeats, a.quick)
        lines += [
            f"### Sweep throughput, {physics} physics, {a.points} points x {a.trials} trials",
            "",
            "| method | batch | trial evaluations / s | compile s | vs per-point loop |",
            "| --- | ---: | ---: | ---: | ---: |",
        ]
        for name, b, rate, comp, ratio in rows:
            lines.append(f"| {name} | {b} | {rate:,.0f} | {comp:.1f} | {'' if ratio is None else f'{ratio:.2f}x'} |")
        lines.append("")
        print("\n".join(lines[-len(rows) - 4 :]), flush=True)
    _, g = bench_grad(a.grad_batch, a.repeats, a.quick)
    fwd_t = g[1][1]
    lines += [
        f"### Gradient step vs forward pass, kinematic physics, batch {a.grad_batch}",
        "",
        "| computation | ms per batch | vs soft forward | compile s | memory per trial (MB) |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for name, t, comp, mem in g:
        lines.append(f"| {name} | {1e3 * t:.1f} | {t / fwd_t:.2f}x | {comp:.1f} | {mem / 1e6:.2f} |")
    lines.append("")
    lines.append(
        "Memory: XLA's compiled memory analysis (arguments + outputs + temporaries) / batch. "
        "The gradient keeps the scan's carries of all 750 steps for the backward pass."
    )
    text = "\n".join(lines)
    print(text)
    if a.write and not a.quick:
        n = jax.device_count()
        write_section(f"bench_sweep.{backend()}" + (f".{n}devices" if n > 1 else ""), text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
