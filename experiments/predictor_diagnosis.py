"""Issue 13's diagnosis of the inverse-LQR failure, measured (not assumed): the inverse LQR of
paper 001 on simulated operator reaches toward held-out goals, varying one thing at a time.

    python experiments/predictor_diagnosis.py [--quick] [--md experiments/results/predictor_bench_diagnosis.md]

Rows: the fitted model's fixed horizon (paper 001), the duration mixture of ``ioc.goal_posterior``
(``horizons`` from the fit demonstrations' lengths, ``predictor_bench.duration_grid``), each test
trial's own duration as its horizon (an oracle, to bound what knowing the time-to-go is worth),
the fit with per-demonstration lengths, causal smoothing of the positions (rate 0.5, also applied to
the fit demonstrations); on the VR controller's 1 mm noise, on noise-free device output, and with
a straight (no via-point bend) operator. The heading rule on the same trials for reference.
Accuracy of the most likely goal at fractions 0.2 / 0.3 / 0.4 / 0.5 / 0.6 (beta = 0).
"""
from __future__ import annotations

import argparse
import datetime
import sys

import jax
import jax.numpy as jnp
import numpy as np

from benchmd import machine

from jaxtele import ioc, predictor_bench as B, predictors
from jaxtele.sim import operators as ops

COLS = (2, 3, 4, 5, 6)


def _fit(ds, rate=1.0, own_lengths=False, n_iter=300):
    pos = ds.fit.positions
    if rate < 1.0:
        pos = np.stack([np.asarray(ioc.causal_smooth(jnp.asarray(p), rate)) for p in pos])
    m = ioc.fit(jax.random.PRNGKey(0), pos, ds.fit.goals, ds.dt, n_iter,
                lengths=ds.fit.lengths if own_lengths else None)
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), m)


def _beliefs(model, ds, trials, horizons=None, smoothing=1.0):
    @jax.jit
    def run(p, n, g):
        pred = ioc.ioc_predictor(model, g, ds.dt, 0.0, horizons=horizons, smoothing=smoothing)
        return predictors.run_predictor(pred, p, n).probs
    return np.asarray(jax.vmap(run)(jnp.asarray(trials.paths, jnp.float32), jnp.asarray(trials.lengths),
                                    jnp.asarray(trials.goals, jnp.float32)))


def _oracle(model, ds, trials):
    """Each trial scored under the horizon of its own length (grouped by length: one compile each)."""
    out = np.zeros(trials.paths.shape[:2] + (trials.goals.shape[1],))
    for n in np.unique(trials.lengths):
        ids = np.nonzero(trials.lengths == n)[0]
        sub = B.Trials(trials.paths[ids][:, :n], trials.lengths[ids], trials.goals[ids], trials.truth[ids], None, None)
        p = _beliefs(model, ds, sub, horizons=(int(n) - 1,))
        out[ids, :n], out[ids, n:] = p, p[:, -1:]
    return out


def _acc(probs, trials):
    correct, _ = B.scores(probs, trials.lengths, trials.truth)
    return [float(correct[i].mean()) for i in COLS], len(trials.truth)


def _heading(ds, trials):
    @jax.jit
    def run(p, n, g):
        return predictors.run_predictor(predictors.heading_predictor(g, 5.0, window=5), p, n).probs
    return np.asarray(jax.vmap(run)(jnp.asarray(trials.paths, jnp.float32), jnp.asarray(trials.lengths),
                                    jnp.asarray(trials.goals, jnp.float32)))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--md", default="experiments/results/predictor_bench_diagnosis.md")
    args = ap.parse_args(argv)
    n = dict(n_fit=24, n_tune=4, n_test=30) if args.quick else dict(n_fit=48, n_tune=4, n_test=120)
    key = jax.random.PRNGKey(1)
    sets = {"VR controller (1 mm noise)": B.operator_dataset("vr", key, ops.vr_controller(), **n),
            "noise-free device": B.operator_dataset("clean", key, ops.ideal_device(), **n),
            "VR, straight operator (via_std 0)": B.operator_dataset(
                "straight", key, ops.vr_controller(), params=ops.OperatorParams(via_std=0.0), **n)}
    rows = []
    for label, ds in sets.items():
        tr = ds.test
        hs = B.duration_grid(ds.fit.lengths)
        plain = _fit(ds)
        rows.append((label, "heading rule (kappa 5)", *_acc(_heading(ds, tr), tr)))
        rows.append((label, f"paper 001: fixed horizon {plain.horizon}", *_acc(_beliefs(plain, ds, tr), tr)))
        rows.append((label, f"duration mixture {hs[0]}..{hs[-1]}", *_acc(_beliefs(plain, ds, tr, hs), tr)))
        rows.append((label, "oracle: own duration", *_acc(_oracle(plain, ds, tr), tr)))
        own = _fit(ds, own_lengths=True)
        rows.append((label, "fit with own lengths + mixture", *_acc(_beliefs(own, ds, tr, hs), tr)))
        smooth = _fit(ds, rate=0.5)
        rows.append((label, "smoothing 0.5 (fit and test) + mixture", *_acc(_beliefs(smooth, ds, tr, hs, 0.5), tr)))
        print(*rows[-6:], sep="\n", flush=True)
    lines = [f"# Inverse-LQR diagnosis (issue 13)\n\n`python experiments/predictor_diagnosis.py`. "
             f"Machine: {machine()}; {datetime.date.today().isoformat()}; float32; beta = 0 (no distance prior). "
             "Simulated operator reaches (``jaxtele.predictor_bench`` operator data set: fit on 48 reaches to 5 "
             "training goals, test on reaches to 5 held-out goals from held-out starts, paths from movement onset "
             "to the end of the planned movement). Accuracy of the most likely goal (fraction of test trials).\n",
             "| device / operator | predictor | 0.2 | 0.3 | 0.4 | 0.5 | 0.6 | n |", "| --- | --- |" + " ---: |" * 6]
    for label, name, acc, m in rows:
        lines.append(f"| {label} | {name} | " + " | ".join(f"{a:.2f}" for a in acc) + f" | {m} |")
    with open(args.md, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("wrote", args.md)


if __name__ == "__main__":
    sys.exit(main())
