"""Benchmark: the public core functions called from Python, against an explicit jax.jit.

    python experiments/bench_api.py [--repeats 100] [--models 16] [--prefixes 48] [--write]

For each public function (T = 60, D = 2, K = 3 as in the issue's table) it times the first call
(tracing, compilation and validation included) and the median of later calls with new values of
the same shapes, against the same computation under an explicit ``jax.jit`` (validation skipped,
since its arguments are tracers) in the same run, the two interleaved call by call; the ratio is
later-call / jit. Then the loop of
the issue: ``hsmm.log_likelihood`` of 16 HSMMs on 48 prefixes at three lengths (2,304 calls),
in seconds, with the process's resident memory before and after (flat memory: no executable
piles up). ``--write`` updates the "Public API" section of experiments/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxtele.core import dtw, gaussian, hmm, hsmm, lqr
from jaxtele.methods import ioc
from jaxtele.studies.benchmarks import backend, machine, write_section

SECTION = "## Public API: first and later calls vs an explicit jax.jit"
T, D, K, MAX_D = 60, 2, 3, 20


def _rss_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _hsmm_model(rng, dtype):
    trans = rng.dirichlet(np.ones(K), size=K)
    np.fill_diagonal(trans, 0.0)
    trans /= trans.sum(1, keepdims=True)
    L = rng.normal(size=(K, D, D)) * 0.3
    covs = L @ np.swapaxes(L, -1, -2) + 0.2 * np.eye(D)
    arrays = (
        rng.dirichlet(np.ones(K)),
        trans,
        rng.normal(size=(K, D)) * 2.0,
        covs,
        rng.uniform(5.0, 15.0, K),
        rng.uniform(1.0, 3.0, K),
    )
    return hsmm.GaussianHSMM(*(jnp.asarray(a, dtype) for a in arrays))


def _hmm_model(rng, dtype):
    h = _hsmm_model(rng, dtype)
    trans = rng.dirichlet(np.ones(K), size=K)
    return hmm.GaussianHMM(h.init, jnp.asarray(trans, dtype), h.means, h.covs)


def _cases(rng, dtype, n_calls):
    """(name, public fn, explicit-jit fn, n_calls argument tuples: the first call's, then one per
    later call). What changes between calls is a new array object with new values every call
    (x and y, Q, x and cov, the observed path); the models (the HMM, the HSMM, A, B, R, the IOC
    model and goals) are the same objects throughout, as in a user's loop."""
    new = lambda make: [jnp.asarray(make(), dtype) for _ in range(n_calls)]
    xs = new(lambda: rng.normal(size=(T, D)) * 2.0)
    ys = new(lambda: rng.normal(size=(T, D)) * 2.0)
    hm, sm = _hmm_model(rng, dtype), _hsmm_model(rng, dtype)
    n, m = 4, 2
    A = jnp.asarray(np.eye(n) + 0.1 * rng.normal(size=(n, n)), dtype)
    B = jnp.asarray(rng.normal(size=(n, m)), dtype)
    Qs = new(lambda: np.diag(rng.uniform(0.5, 2.0, n)))
    R = jnp.eye(m, dtype=dtype)
    iA, iB = ioc.dynamics(jnp.asarray(0.1, dtype))
    M = jnp.eye(13, dtype=dtype).at[:3, :3].set(5.0)
    imodel = ioc.IOCModel(
        M,
        10.0 * jnp.eye(9, dtype=dtype),
        iA,
        iB,
        jnp.zeros((10, 10), dtype),
        jnp.asarray(0.1, dtype),
        30,
        jnp.zeros(1, dtype),
    )
    goals = jnp.asarray(rng.normal(size=(4, 3)), dtype)
    paths = new(lambda: np.cumsum(rng.normal(size=(31, 3)) * 0.01, axis=0))
    points = new(lambda: rng.normal(size=(2, D)))
    covs = new(lambda: np.diag(rng.uniform(0.5, 2.0, D)))
    return [
        ("hmm.log_likelihood", hmm.log_likelihood, jax.jit(hmm.log_likelihood), [(hm, x) for x in xs]),
        (
            f"hsmm.log_likelihood (max_duration {MAX_D})",
            hsmm.log_likelihood,
            jax.jit(hsmm.log_likelihood, static_argnums=2),
            [(sm, x, MAX_D) for x in xs],
        ),
        ("hsmm.forward", hsmm.forward, jax.jit(hsmm.forward, static_argnums=2), [(sm, x, MAX_D) for x in xs]),
        (f"dtw.soft_dtw ({T} x {T})", dtw.soft_dtw, jax.jit(dtw.soft_dtw), [(x, y, 0.5) for x, y in zip(xs, ys)]),
        ("dtw.dtw", dtw.dtw, jax.jit(dtw.dtw), list(zip(xs, ys))),
        (
            f"lqr.riccati (n {n}, horizon {T})",
            lqr.riccati,
            jax.jit(lqr.riccati, static_argnums=5),
            [(A, B, Q, R, Q, T) for Q in Qs],
        ),
        ("lqr.dare", lqr.dare, jax.jit(lqr.dare), [(A, B, Q, R) for Q in Qs]),
        ("gaussian.logpdf", gaussian.logpdf, jax.jit(gaussian.logpdf), [(p[0], p[1], c) for p, c in zip(points, covs)]),
        (
            "ioc.goal_posterior (G 4, 31 steps)",
            ioc.goal_posterior,
            jax.jit(ioc.goal_posterior),
            [(imodel, p, goals, 0.1, 0.5) for p in paths],
        ),
    ]


def _time_case(fn, jitted, calls):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*calls[0]))
    first = time.perf_counter() - t0
    jax.block_until_ready(jitted(*calls[0]))  # compiled (and warm) before timing
    # Interleaved, so that a change of the machine's load hits both alike, in alternating order:
    # on the shared 2-core machine the call that follows the other function's call was seen to
    # run slower, so a fixed order would bias whichever always comes second.
    runs = {fn: [], jitted: []}
    for r, args in enumerate(calls[1:]):
        for f in (fn, jitted) if r % 2 == 0 else (jitted, fn):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            runs[f].append(time.perf_counter() - t0)
    return first, statistics.median(runs[fn]), statistics.median(runs[jitted])


def _loop(rng, dtype, n_models, n_prefixes, lengths):
    models = [_hsmm_model(rng, dtype) for _ in range(n_models)]
    prefixes = [jnp.asarray(rng.normal(size=(max(lengths), D)) * 2.0, dtype) for _ in range(n_prefixes)]
    rss0 = _rss_mib()
    t0 = time.perf_counter()
    total = 0.0
    for model in models:
        for x in prefixes:
            for n in lengths:
                total += float(hsmm.log_likelihood(model, x[:n], MAX_D))
    seconds = time.perf_counter() - t0
    assert np.isfinite(total)
    return seconds, rss0, _rss_mib(), n_models * n_prefixes * len(lengths)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=100)
    ap.add_argument("--models", type=int, default=16)
    ap.add_argument("--prefixes", type=int, default=48)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args(argv)
    dtype = jnp.dtype(args.dtype)
    rng = np.random.default_rng(0)
    load = os.getloadavg()[0]

    rows = []
    for name, fn, jitted, calls in _cases(rng, dtype, 1 + args.repeats):
        first, later, jit_later = _time_case(fn, jitted, calls)
        rows.append((name, first, later, jit_later))
        print(
            f"{name:45s} first {first:7.3f} s  later {later * 1e3:8.3f} ms  jit {jit_later * 1e3:8.3f} ms  "
            f"ratio {later / jit_later:5.2f}",
            flush=True,
        )
    lengths = (20, 40, 60)
    seconds, rss0, rss1, n_calls = _loop(rng, dtype, args.models, args.prefixes, lengths)
    print(f"loop: {n_calls} calls in {seconds:.2f} s; RSS {rss0:.0f} -> {rss1:.0f} MiB", flush=True)

    if args.write:
        lines = [
            SECTION,
            "",
            f"Machine: {machine()}. Date: {datetime.date.today().isoformat()}. dtype {args.dtype}; "
            f"T = {T}, D = {D}, K = {K}; the same shapes on every call, new values. First call: "
            "tracing, compilation and validation; later calls: median of "
            f"{args.repeats}, against the same computation under an explicit `jax.jit` measured in "
            "the same run, interleaved call by call in alternating order (ratio = later / jit; the "
            "target is within 2x). Every later call gets new array objects with new values for what "
            "changes (x and y, Q, the point and cov of `logpdf`, the observed path); the models (the "
            "HMM, the HSMM, A, B, R, the IOC model and goals) are the same objects throughout, as in "
            "a user's loop. Run: `python experiments/bench_api.py --write`.",
            "",
            "| call | first call | later calls | explicit jax.jit | ratio |",
            "| --- | ---: | ---: | ---: | ---: |",
        ]
        overheads = [later - jit_later for _, _, later, jit_later in rows]
        worst = max(((name, later / jit_later) for name, _, later, jit_later in rows), key=lambda r: r[1])
        for name, first, later, jit_later in rows:
            lines.append(
                f"| `{name}` | {first:.2f} s | {later * 1e3:.3f} ms | {jit_later * 1e3:.3f} ms | "
                f"{later / jit_later:.2f} |"
            )
        lines += [
            "",
            f"The issue's loop, `hsmm.log_likelihood` of {args.models} HSMMs (max_duration {MAX_D}) on "
            f"{args.prefixes} prefixes at lengths {', '.join(map(str, lengths))} ({n_calls} calls, three "
            f"compilations): {seconds:.1f} s; resident memory {rss0:.0f} MiB before, {rss1:.0f} MiB after "
            "(the issue measured over 13 minutes and a crash from LLVM memory exhaustion).",
            "",
            "`hsmm.forward` shares its compiled core with `hsmm.log_likelihood`, hence its first call. "
            f"The later-call overhead over the explicit jit, {min(overheads) * 1e3:.3f} to "
            f"{max(overheads) * 1e3:.3f} ms a call here (worst ratio {worst[1]:.2f}, `{worst[0]}`), is "
            "what is left of the boundary validation: shape checks (memoised per function and shape, "
            "`_validate.Shapes`), the finiteness of each new data array (one host copy and one BLAS "
            "pass), the PSD/SPD test of a new weight matrix (NumPy Cholesky: the new Q of every "
            "`lqr.riccati` / `lqr.dare` call) and the dispatch. The value checks of a model run once "
            "per array object (`_validate.once`: a JAX array is immutable, so an object that passed "
            "stays valid; the cache holds weak references only, so it keeps no array alive and a "
            "dead array's reused id never matches): the HMM's SPD covariances and row sums, A, B and "
            "R, and the PBH stabilisability test of (A, B). `gaussian.logpdf`, whose whole work is a "
            "dispatch of about 0.03 ms, checks its values through its output instead (NaN or inf in "
            "x or mean, and a cov that is not finite, not positive-definite or not symmetric, all "
            "make it non-finite; one scalar is fetched, and only a non-finite one sends the arguments "
            "to the host checks that name the bad one). `hmm.log_likelihood` runs a core that returns "
            "the log-likelihood only, as the explicit jit does after dead-code elimination of alpha, "
            "and without padding (`length` None) looks at x's values in the same way, only when the "
            "log-likelihood is not finite. "
            "The previous version of this table, before these changes (each later call reusing one "
            "of three argument tuples, the public function always timed first), had `gaussian.logpdf` "
            "at 6.84x and `lqr.riccati` at 2.21x. The machine is shared (load average at the start of "
            f"the run: {load:.1f} on 2 cores): ratios move by a few tenths between runs, and on the "
            "rows whose work takes milliseconds the later-call minus jit difference is of the order "
            "of that noise (it has come out negative) rather than a measure of the validation.",
        ]
        write_section(f"bench_api.{backend()}", "\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
