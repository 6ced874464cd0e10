"""Benchmark: one EM iteration of the Riemannian GMM on R^3 x S^3, jaxtele against a NumPy loop.

    python experiments/bench_manifold.py [--sizes 1000,10000] [--k 5] [--repeats 5]
                                         [--dtype float64] [--quick] [--write]

The same iteration in both: E-step responsibilities from the Riemannian Gaussian (eq 1) and an
M-step that runs a weighted Karcher mean (Gauss-Newton, Table I) per component to the same
tolerance, then the weighted tangent covariance. jaxtele: ``manifold.fit_gmm`` timed over
--n-iter iterations (the shared EM engine's scan; the Karcher means of all components vmapped, each
a lax.while_loop), divided by the iterations. Baseline: plain NumPy written
here, vectorised over the points, a Python loop over components and Gauss-Newton steps (the way
pbdlib-style Riemannian GMMs are written). Both start from the same model on the same data, in
the same run; the results are compared (max abs difference of the new means). Reported: steady
time per iteration (best of --repeats), jaxtele compile time apart, the ratio.
``--write`` updates the ``bench_manifold.<backend>`` section of experiments/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import datetime
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from jaxtele.core import manifold as mf  # noqa: E402
from jaxtele.studies.benchmarks import backend, best, machine, write_section  # noqa: E402

SECTION = "bench_manifold"
TOL = 1e-10
MAX_ITER = 50


# ----------------------------------------------------------------------------- NumPy baseline


def np_qmul(a, b):
    """Hamilton products of (..., 4) quaternion arrays (w, v): (a_w b_w - a_v . b_v, a_w b_v + b_w a_v + a_v x b_v)."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    return np.concatenate([aw * bw - np.sum(av * bv, -1, keepdims=True), aw * bv + bw * av + np.cross(av, bv)], -1)


def np_log(mu, x):
    """Log_mu(x) on R^3 x S^3: mu (7,), x (N, 7) -> (N, 6)."""
    d = np_qmul(mu[3:] * [1, -1, -1, -1], x[:, 3:])
    d = np.where(d[:, :1] < 0, -d, d)
    n = np.linalg.norm(d[:, 1:], axis=1)
    f = np.where(n > 1e-12, np.arctan2(n, d[:, 0]) / np.maximum(n, 1e-300), 1.0)
    return np.concatenate([x[:, :3] - mu[:3], f[:, None] * d[:, 1:]], axis=1)


def np_exp(mu, u):
    """Exp_mu(u) on R^3 x S^3: mu (7,), u (6,) -> (7,)."""
    n = np.linalg.norm(u[3:])
    e = np.concatenate([[np.cos(n)], (np.sin(n) / n if n > 1e-12 else 1.0) * u[3:]])
    return np.concatenate([mu[:3] + u[:3], np_qmul(mu[3:], e)])


def np_em_step(weights, means, covs, x, reg):
    """One EM iteration; returns (weights, means, covs), loglik of the input model."""
    n, k = x.shape[0], len(weights)
    joint = np.empty((n, k))
    for j in range(k):
        u = np_log(means[j], x)
        chol = np.linalg.cholesky(covs[j])
        z = np.linalg.solve(chol, u.T).T
        joint[:, j] = (
            np.log(weights[j]) - 0.5 * np.einsum("ij,ij->i", z, z) - np.log(np.diag(chol)).sum() - 3 * np.log(2 * np.pi)
        )
    top = joint.max(axis=1, keepdims=True)
    lse = top[:, 0] + np.log(np.exp(joint - top).sum(axis=1))
    r = np.exp(joint - lse[:, None])
    count = r.sum(axis=0)
    new_means, new_covs = np.empty_like(means), np.empty_like(covs)
    for j in range(k):
        w = r[:, j]
        mu = means[j]
        for _ in range(MAX_ITER):
            delta = w @ np_log(mu, x) / w.sum()
            mu = np_exp(mu, delta)
            if np.linalg.norm(delta) <= TOL:
                break
        mu = np.concatenate([mu[:3], mu[3:] if mu[3] >= 0 else -mu[3:]])
        u = np_log(mu, x)
        new_means[j] = mu
        new_covs[j] = (w[:, None] * u).T @ u / w.sum() + reg * np.eye(6)
    floor = count + 1e-10
    return (floor / floor.sum(), new_means, new_covs), lse.sum()


# ----------------------------------------------------------------------------- problem


def problem(n, k, seed=0):
    rng = np.random.default_rng(seed)
    centres = np.concatenate([rng.normal(size=(k, 3)) * 0.3, rng.normal(size=(k, 4))], axis=1)
    centres[:, 3:] /= np.linalg.norm(centres[:, 3:], axis=1, keepdims=True)
    labels = rng.integers(0, k, size=n)
    u = rng.normal(size=(n, 6)) * np.array([0.05] * 3 + [0.1] * 3)
    x = np.stack([np_exp(centres[l], ui) for l, ui in zip(labels, u)])
    x[::2, 3:] *= -1  # both representatives occur
    # the model entering the timed iteration: perturbed centres, broad covariances
    start = np.stack([np_exp(c, rng.normal(size=6) * 0.05) for c in centres])
    covs = np.broadcast_to(np.diag([0.02] * 3 + [0.05] * 3), (k, 6, 6)).copy()
    return x, (np.full(k, 1.0 / k), start, covs)


def run(sizes, k, repeats, dtype, n_iter):
    rows = []
    tol = TOL if dtype == jnp.float64 else 1e-5
    for n in sizes:
        x, (w, m, c) = problem(n, k)
        reg = 1e-6
        gmm = mf.GMM(*(jnp.asarray(a, dtype) for a in (w, m, c)))
        xj = jnp.asarray(x, dtype)
        # the same iteration in both, from the same model: the results must agree
        new_j, ll_j = mf.gmm_em_step(mf.R3S3, gmm, xj, reg, tol=tol)
        (_, nm, _), ll_np = np_em_step(w, m, c, x, reg)
        diff = float(np.max(np.abs(np.asarray(new_j.means, np.float64) - nm)))
        # jaxtele's time per iteration: the whole fit (k-means start, n_iter scanned EM iterations,
        # final likelihood) over n_iter; em_tol = 0 so iterations are not skipped for speed
        key = jax.random.PRNGKey(0)
        fit = lambda: mf.fit_gmm(key, mf.R3S3, xj, k, n_iter, n_restarts=1, em_tol=0.0, tol=tol)
        t0 = time.perf_counter()
        jax.block_until_ready(fit())
        first = time.perf_counter() - t0
        t_jax = best(fit, repeats) / n_iter
        t_np = best(lambda: np_em_step(w, m, c, x, reg), max(1, repeats // 2))
        rows.append(
            (n, k, t_np * 1e3, t_jax * 1e3, t_np / t_jax, first - t_jax * n_iter, diff, float(ll_j), float(ll_np))
        )
        print(
            f"N={n} K={k}: NumPy {t_np * 1e3:.2f} ms, jaxtele {t_jax * 1e3:.3f} ms "
            f"({t_np / t_jax:.1f}x), compile {first - t_jax * n_iter:.1f} s, max |dmean| {diff:.1e}"
        )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,10000")
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--n-iter", type=int, default=20)
    ap.add_argument("--dtype", default="float64", choices=["float32", "float64"])
    ap.add_argument("--quick", action="store_true", help="tiny sizes, a smoke run")
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args(argv)
    sizes = [200] if args.quick else [int(s) for s in args.sizes.split(",")]
    dtype = jnp.dtype(args.dtype)
    rows = run(sizes, args.k, args.repeats, dtype, args.n_iter)
    lines = [
        f"## {SECTION}: Riemannian GMM EM on R^3 x S^3, one iteration",
        "",
        "Baseline: one EM iteration in plain NumPy written in the script (vectorised over points, "
        "Python loops over components and Gauss-Newton steps). jaxtele: the whole `manifold.fit_gmm` "
        f"(one restart, {args.n_iter} EM iterations in the shared engine's scan, k-means start and "
        "final likelihood included) divided by the iterations, an upper bound on one iteration; "
        f"its Karcher means vmapped over components, each a lax.while_loop to tol {TOL:g} "
        f"(float64) / 1e-5 (float32), at most {MAX_ITER} steps. The last columns check one "
        "iteration (`manifold.gmm_em_step`) against the NumPy one from the same model. Best of "
        "the repeats; compile time apart.",
        "",
        f"Machine: {machine()}",
        f"Date: {datetime.date.today().isoformat()}",
        f"dtype (jaxtele): {args.dtype}; NumPy: float64",
        "",
        "| N points | K | NumPy ms / iter | jaxtele ms / iter | speed-up | jaxtele compile (s) | max abs diff of means | loglik jaxtele | loglik NumPy |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r[0]} | {r[1]} | {r[2]:.2f} | {r[3]:.3f} | {r[4]:.1f}x | {r[5]:.1f} | {r[6]:.1e} | {r[7]:.2f} | {r[8]:.2f} |"
        )
    text = "\n".join(lines)
    print(text)
    if args.write and not args.quick:
        write_section(f"{SECTION}.{backend()}", text)


if __name__ == "__main__":
    main()
