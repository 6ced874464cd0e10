"""Core benchmark: Baum-Welch EM for a Gaussian HMM, jaxtele against a plain NumPy baseline.

Sizes (the benchmark's targets in BENCHMARKS.md): K = 6 states with full covariances, 15 demonstrations x 200 steps x 6 dims,
50 EM iterations, the same data for every method in the same run. Reported per method: time per
EM iteration (steady state, best of --repeats), compile time apart (first call minus a steady
call), and the ratio to the NumPy baseline. The jaxtele time per iteration is the whole fit
(k-means initialisation and the final likelihood included) divided by n_iter, so it is an upper
bound on the EM iteration itself.

Modes:
  python experiments/bench_core.py                 HMM EM, jaxtele float32 and float64 vs NumPy
  python experiments/bench_core.py --hsmm          also HSMM EM (max_duration 60) if jaxtele.core.hsmm
                                                   is importable
  python experiments/bench_core.py --restarts 1000 EM with 1,000 random restarts vmapped (for GPU)
  --quick   tiny sizes, a smoke run;  --write   update this script's section of BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64 for the f64 row; float32 stays explicit

import jax.numpy as jnp  # noqa: E402

from jaxtele.core import hmm  # noqa: E402
from jaxtele.studies.benchmarks import backend, machine, write_section  # noqa: E402

SECTION = "bench_core"


# ----------------------------------------------------------------------------------------------
# The baseline: Baum-Welch in plain NumPy, vectorised over demonstrations, the scaled
# (Rabiner) forward-backward with one Python step per time index, BLAS for every product.


def numpy_log_emission(flat, means, covs):
    """(M, D) points -> (M, K) log N(x; means_k, covs_k), through each Cholesky factor."""
    m, d = flat.shape
    out = np.empty((m, means.shape[0]))
    for k in range(means.shape[0]):
        chol = np.linalg.cholesky(covs[k])
        z = (flat - means[k]) @ np.linalg.inv(chol).T
        out[:, k] = -0.5 * (np.einsum("ij,ij->i", z, z) + 2 * np.log(np.diag(chol)).sum() + d * np.log(2 * np.pi))
    return out


def numpy_forward_backward(b, init, trans):
    """Scaled forward-backward on b (n, T, K) = emission likelihoods shifted per step.

    Returns alpha, beta (n, T, K) and the scale factors c (n, T).
    """
    n, t_max, k = b.shape
    alpha = np.empty((n, t_max, k))
    c = np.empty((n, t_max))
    a = init * b[:, 0]
    c[:, 0] = a.sum(-1)
    alpha[:, 0] = a / c[:, 0, None]
    for t in range(1, t_max):
        a = (alpha[:, t - 1] @ trans) * b[:, t]
        c[:, t] = a.sum(-1)
        alpha[:, t] = a / c[:, t, None]
    beta = np.empty((n, t_max, k))
    beta[:, -1] = 1.0
    trans_t = trans.T
    for t in range(t_max - 2, -1, -1):
        beta[:, t] = ((b[:, t + 1] * beta[:, t + 1]) @ trans_t) / c[:, t + 1, None]
    return alpha, beta, c


def numpy_em_iteration(data, init, trans, means, covs, reg_abs, per_demo=False):
    """One Baum-Welch iteration on data (N, T, D), all sequences of full length.

    per_demo: run the forward-backward one demonstration at a time (the textbook loop, as
    hmmlearn does) instead of vectorised across demonstrations.
    Returns the new (init, trans, means, covs) and the log-likelihood of the old parameters.
    """
    n, t_max, d = data.shape
    k = init.shape[0]
    flat = data.reshape(-1, d)
    log_b = numpy_log_emission(flat, means, covs).reshape(n, t_max, k)
    shift = log_b.max(axis=-1, keepdims=True)
    b = np.exp(log_b - shift)
    if per_demo:
        parts = [numpy_forward_backward(b[i : i + 1], init, trans) for i in range(n)]
        alpha, beta, c = (np.concatenate(p) for p in zip(*parts))
    else:
        alpha, beta, c = numpy_forward_backward(b, init, trans)
    loglik = np.log(c).sum() + shift.sum()
    gamma = alpha * beta
    right = (b[:, 1:] * beta[:, 1:] / c[:, 1:, None]).reshape(-1, k)
    xi_sum = trans * (alpha[:, :-1].reshape(-1, k).T @ right)
    new_init = gamma[:, 0].sum(0) + 1e-10
    new_trans = xi_sum + 1e-10
    g = gamma.reshape(-1, k)
    w = g.sum(0)
    new_means = (g.T @ flat) / w[:, None]
    new_covs = np.empty((k, d, d))
    for j in range(k):
        centred = flat - new_means[j]
        new_covs[j] = (g[:, j, None] * centred).T @ centred / w[j] + reg_abs * np.eye(d)
    return (new_init / new_init.sum(), new_trans / new_trans.sum(1, keepdims=True), new_means, new_covs), loglik


def numpy_fit(data, n_states, n_iter, reg=1e-6, seed=0, per_demo=False):
    """Baum-Welch from random distinct points as means and the global covariance."""
    rng = np.random.default_rng(seed)
    n, t_max, d = data.shape
    flat = data.reshape(-1, d)
    gcov = np.cov(flat.T, bias=True)
    reg_abs = reg * np.trace(gcov) / d
    params = (
        np.full(n_states, 1.0 / n_states),
        np.full((n_states, n_states), 1.0 / n_states),
        flat[rng.choice(flat.shape[0], n_states, replace=False)],
        np.tile(gcov + reg_abs * np.eye(d), (n_states, 1, 1)),
    )
    curve = np.empty(n_iter)
    for i in range(n_iter):
        params, curve[i] = numpy_em_iteration(data, *params, reg_abs, per_demo=per_demo)
    return params, curve


# ----------------------------------------------------------------------------------------------


def make_data(n_demos, t_max, dim, n_states, seed=0):
    """Demonstrations sampled from a random left-to-right-ish Gaussian HMM (float64)."""
    rng = np.random.default_rng(seed)
    stay = 1.0 - n_states / t_max
    trans = np.full((n_states, n_states), (1 - stay) / max(n_states - 1, 1))
    np.fill_diagonal(trans, stay if n_states > 1 else 1.0)
    a = rng.normal(size=(n_states, dim, dim)) * 0.3
    true = hmm.GaussianHMM(
        jnp.full(n_states, 1.0 / n_states),
        jnp.asarray(trans),
        jnp.asarray(rng.normal(size=(n_states, dim)) * 3.0),
        jnp.asarray(a @ np.swapaxes(a, 1, 2) + 0.2 * np.eye(dim)),
    )
    keys = jax.random.split(jax.random.key(seed), n_demos)
    _, x = jax.vmap(lambda k: hmm.sample(k, true, t_max))(keys)
    return np.asarray(x, np.float64)


def _timed_fit(method, fit, seed, n_iter, repeats, **extra):
    """A row of the tables: ``fit(key)`` (an EM fit returning (model, log-likelihood curve, ...)) timed
    on fresh keys of ``seed``, once (compiling), then best of ``repeats``; its time per EM iteration,
    the compile time (first call minus a steady one) and the final log-likelihood."""
    keys = iter(jax.random.split(jax.random.key(seed), repeats + 1))
    t0 = time.perf_counter()
    out = jax.block_until_ready(fit(next(keys)))
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fit(next(keys)))
        best = min(best, time.perf_counter() - t0)
    return dict(method=method, per_iter=best / n_iter, compile=first - best, loglik=float(out[1][-1]), **extra)


def bench_hmm(data, n_states, n_iter, repeats, dtypes=("float32", "float64")):
    rows = []
    for per_demo, name in (
        (False, "NumPy Baum-Welch, vectorised across demos (float64)"),
        (True, "NumPy Baum-Welch, one demo at a time (float64)"),
    ):
        t_np = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            _, curve_np = numpy_fit(data, n_states, n_iter, per_demo=per_demo)
            t_np = min(t_np, time.perf_counter() - t0)
        rows.append(dict(method=name, per_iter=t_np / n_iter, compile=0.0, loglik=float(curve_np[-1])))
    for dt in dtypes:
        x = jnp.asarray(data, dtype=dt)
        fit = lambda key: hmm.fit(key, x, n_states, n_iter, n_restarts=1)
        rows.append(_timed_fit(f"jaxtele.core.hmm.fit ({dt})", fit, 1, n_iter, repeats))
    for r in rows:
        r["ratio"] = rows[0]["per_iter"] / r["per_iter"]
        r["ratio_per_demo"] = rows[1]["per_iter"] / r["per_iter"]
    return rows


def bench_hsmm(data, n_states, n_iter, repeats, max_duration=60):
    """HSMM EM on the same data, when the HSMM module provides ``fit``; None otherwise."""
    try:
        from jaxtele.core import hsmm

        fit = hsmm.fit
    except (ImportError, AttributeError) as e:
        print(f"HSMM skipped: jaxtele.core.hsmm.fit not importable ({e})", file=sys.stderr)
        return None
    x = jnp.asarray(data, dtype="float32")
    method = f"jaxtele.core.hsmm.fit max_duration={max_duration} (float32)"
    return [
        _timed_fit(method, lambda key: fit(key, x, n_states, max_duration, n_iter, n_restarts=1), 2, n_iter, repeats)
    ]


def bench_restarts(data, n_states, n_iter, n_restarts, repeats):
    """EM with n_restarts random restarts vmapped, against the same fit with one restart."""
    x = jnp.asarray(data, dtype="float32")
    rows = []
    for r in (1, n_restarts):
        fit = lambda key: hmm.fit(key, x, n_states, n_iter, n_restarts=r)
        row = _timed_fit(f"jaxtele.core.hmm.fit, {r} restart{'s' if r > 1 else ''} (float32)", fit, 3, n_iter, repeats)
        rows.append({**row, "per_restart_iter": row["per_iter"] / r})
    return rows


# ----------------------------------------------------------------------------------------------


def table(rows, with_ratio=True, per_restart=False):
    head = "| method | ms / EM iteration | compile (s) | final log-lik |"
    sep = "| --- | ---: | ---: | ---: |"
    if with_ratio:
        head += " speed-up vs NumPy vectorised | vs NumPy per demo |"
        sep += " ---: | ---: |"
    if per_restart:
        head += " ms / restart-iteration |"
        sep += " ---: |"
    lines = [head, sep]
    for r in rows:
        line = f"| {r['method']} | {1e3 * r['per_iter']:.3f} | {r['compile']:.2f} | {r['loglik']:.2f} |"
        if with_ratio:
            line += "".join(f" {r[key]:.1f}x |" if key in r else " |" for key in ("ratio", "ratio_per_demo"))
        if per_restart:
            line += f" {1e3 * r['per_restart_iter']:.4f} |"
        lines.append(line)
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run")
    p.add_argument("--hsmm", action="store_true", help="also HSMM EM (max_duration 60)")
    p.add_argument("--restarts", type=int, default=0, help="EM with this many vmapped restarts")
    p.add_argument("--repeats", type=int, default=3, help="timed repetitions (best is kept)")
    p.add_argument("--write", action="store_true", help="update experiments/BENCHMARKS.md")
    args = p.parse_args(argv)

    if args.quick:
        n_demos, t_max, dim, k, n_iter, max_dur = 3, 30, 2, 3, 5, 10
    else:
        n_demos, t_max, dim, k, n_iter, max_dur = 15, 200, 6, 6, 50, 60
    data = make_data(n_demos, t_max, dim, k)
    sizes = f"K={k} full covariances, {n_demos} demos x {t_max} steps x {dim} dims, {n_iter} EM iterations"
    out = [
        f"Machine: {machine()}",
        f"Date: {datetime.date.today().isoformat()}",
        f"Sizes: {sizes}" + (" (--quick smoke run)" if args.quick else ""),
        "",
    ]

    if args.restarts:
        rows = bench_restarts(data, k, n_iter, args.restarts, args.repeats)
        out += [
            f"### Random restarts vmapped ({args.restarts})",
            "",
            table(rows, with_ratio=False, per_restart=True),
            "",
        ]
    else:
        rows = bench_hmm(data, k, n_iter, args.repeats)
        out += ["### Gaussian HMM, Baum-Welch", "", table(rows), ""]
        if args.hsmm:
            hrows = bench_hsmm(data, k, n_iter, args.repeats, max_dur)
            if hrows:
                for r in hrows:
                    r["ratio"] = rows[0]["per_iter"] / r["per_iter"]
                    r["ratio_per_demo"] = rows[1]["per_iter"] / r["per_iter"]
                out += [
                    f"### Gaussian HSMM, explicit-duration EM (max_duration {max_dur})",
                    "",
                    table(hrows),
                    "",
                    "(speed-up column: against the NumPy *HMM* baseline above)",
                    "",
                ]
    text = "\n".join(out)
    print(text)
    if args.write:
        title = "## bench_core: EM for the Gaussian HMM / HSMM" + (" (restarts)" if args.restarts else "")
        note = (
            "Baselines: Baum-Welch in NumPy written in the script (scaled forward-backward, one "
            "Python step per time index, BLAS products), either vectorised across the "
            "demonstrations (all of equal length) or one demonstration at a time (the textbook "
            "loop, as hmmlearn runs it). Per iteration = best steady-state fit time / n_iter "
            "(jaxtele: k-means initialisation and final likelihood included); compile time apart."
        )
        name = f"{SECTION}_restarts" if args.restarts else SECTION
        write_section(f"{name}.{backend()}", f"{title}\n\n{note}\n\n{text}")


if __name__ == "__main__":
    main()
