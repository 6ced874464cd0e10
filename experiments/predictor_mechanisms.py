"""Issue 13, session 7: the mechanisms of the benchmark's below-baseline cells, measured.

    python experiments/predictor_mechanisms.py [--quick] [--only tphsmm ioc] \
        [--md experiments/results/predictor_bench_diagnosis.md]

1. TP-HSMM + DTW (paper 000, hard DTW, the plan point closest to C) on pbdlib_reach and
   operator_vr (and a straight operator, via_std 0): per test trial and fraction, the DTW cost of
   every candidate goal is split along the optimal warping path into the part paid by the first
   and by the second half of the observed prefix (a NumPy DTW with backtracking on the plans the
   predictor uses); the accuracy of each half's cost alone; how far the true goal's plan starts in
   the wrong direction (the angle between the observed and the planned displacement over the first
   20 % of the trajectory, against the 30 deg spacing of neighbouring goals); where D lies on the
   plan. K per fold as chosen on the tune trials of the committed run.
2. Inverse LQR on letters and pbdlib_reach: accuracy by the true goal's rotation away from the
   fit demonstrations' direction (letters: 0 deg is the orientation every fit demonstration has),
   the log-likelihood gap (true goal minus the best other, nats) as the prefix grows (does it
   saturate or run away?), and the same model with the motion expressed in each candidate's
   start -> goal frame (``ioc.goal_frame_positions``; fitted on the fit demonstrations in their own
   frames).
"""
from __future__ import annotations

import argparse
import datetime
import math
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np

from benchmd import machine

from jaxtele import goals as GO, ioc, predictor_bench as B, predictors
from jaxtele.sim import operators as ops

FR = (0.2, 0.3, 0.4, 0.5, 0.6)
MARK = "<!-- session 7 mechanisms -->"


def dtw_tables(x, plans):
    """Hard DTW of x (n, D) against every plan (G, m, D), squared Euclidean cost (``jaxtele.dtw``'s):
    the accumulated table (G, n+1, m+1) and the step taken into each cell (0 diagonal, 1 from the
    row above, 2 from the left), for backtracking any prefix x[:k] against any plan prefix."""
    n, (G, m, _) = len(x), plans.shape
    c = np.sum((x[None, :, None] - plans[:, None]) ** 2, axis=-1)           # (G, n, m)
    D = np.full((G, n + 1, m + 1), np.inf)
    D[:, 0, 0] = 0.0
    step = np.zeros((G, n + 1, m + 1), np.int8)
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cand = np.stack([D[:, i - 1, j - 1], D[:, i - 1, j], D[:, i, j - 1]])
            k = np.argmin(cand, axis=0)
            D[:, i, j] = c[:, i - 1, j - 1] + cand[k, np.arange(G)]
            step[:, i, j] = k
    return D, step, c


def first_half_cost(step, c, g, k, j):
    """The part of DTW(x[:k], plan_g[:j]) paid by the observed points 0 .. k//2 - 1, along the
    optimal path backtracked from cell (k, j)."""
    half, total, i = k // 2, 0.0, k
    while i > 0 and j > 0:
        if i <= half:
            total += c[g, i - 1, j - 1]
        s = step[g, i, j]
        i, j = (i - 1, j - 1) if s == 0 else (i - 1, j) if s == 1 else (i, j - 1)
    return total


def _angle(u, v):
    return math.degrees(math.acos(np.clip(u @ v / (np.linalg.norm(u) * np.linalg.norm(v) + 1e-12), -1, 1)))


def tphsmm_mechanism(folds, ks, label, fr=FR):
    """Rows of the TP-HSMM table for one data set (list of folds, K per fold)."""
    acc = {k: np.zeros(len(fr)) for k in ("all", "first", "second", "nbr", "share_true", "share_win",
                                          "idx", "ang", "ang_c", "c_on_plan")}
    n_tot = 0
    fails = np.zeros(len(fr))
    for ds, K in zip(folds, ks):
        spec = [s for s in B.make_specs(ds, ["tphsmm_dtw"])][0]
        art, static = B.fit_spec(spec, ds, jax.random.PRNGKey(0), {"n_states": K})
        model, = (art,)
        max_d, horizon, dt = static
        cfg = GO.make_config(model, max_d, horizon=horizon, dt=dt)
        tr = ds.test
        for m in range(len(tr.truth)):
            path = tr.paths[m, :tr.lengths[m]]
            frames = B.Frames(jnp.asarray(tr.frames.A[m], jnp.float32), jnp.asarray(tr.frames.b[m], jnp.float32))
            plans = np.asarray(GO.plan_goals(model, frames, jnp.asarray(path[0], jnp.float32), cfg), np.float64)
            y = int(tr.truth[m])
            n20 = max(2, int(math.ceil(0.2 * len(path))))
            ang = _angle(path[n20 - 1] - path[0], plans[y, n20 - 1] - plans[y, 0])
            nmax = max(1, int(math.ceil(max(fr) * len(path))))
            D, step, c = dtw_tables(path[:nmax], plans)
            for fi, f in enumerate(fr):
                n = max(1, int(math.ceil(f * len(path))))
                x = path[:n]
                costs, firsts, idxs = [], [], []
                for g in range(len(plans)):
                    j = int(np.argmin(np.sum((plans[g] - x[-1]) ** 2, axis=-1)))
                    costs.append(D[g, n, j + 1]), firsts.append(first_half_cost(step, c, g, n, j + 1)), idxs.append(j)
                costs, firsts = np.array(costs), np.array(firsts)
                win = int(np.argmin(costs))
                near = [np.min(np.sum((plans[g] - x[-1]) ** 2, axis=-1)) for g in range(len(plans))]
                acc["c_on_plan"][fi] += int(np.argmin(near)) == y
                acc["all"][fi] += win == y
                acc["first"][fi] += int(np.argmin(firsts)) == y
                acc["second"][fi] += int(np.argmin(costs - firsts)) == y
                if win != y:
                    fails[fi] += 1
                    acc["nbr"][fi] += abs(win - y) == 1
                    acc["share_win"][fi] += firsts[win] / max(costs[win], 1e-12)
                    acc["share_true"][fi] += firsts[y] / max(costs[y], 1e-12)
                acc["idx"][fi] += idxs[y] / (len(plans[y]) - 1)
                acc["ang"][fi] += ang
                acc["ang_c"][fi] += _angle(x[-1] - x[0], plans[y, idxs[y]] - plans[y, 0]) if n > 1 else 0.0
            n_tot += 1
    rows = [(label, "accuracy, DTW cost (paper 000)", acc["all"] / n_tot),
            (label, "accuracy, C's distance to each plan alone (no DTW)", acc["c_on_plan"] / n_tot),
            (label, "accuracy, the first half's share of the cost alone", acc["first"] / n_tot),
            (label, "accuracy, the second half's share alone", acc["second"] / n_tot),
            (label, "failures whose winner is a neighbouring goal", acc["nbr"] / np.maximum(fails, 1)),
            (label, "failures: first half's share of the TRUE goal's cost", acc["share_true"] / np.maximum(fails, 1)),
            (label, "failures: first half's share of the WINNER's cost", acc["share_win"] / np.maximum(fails, 1)),
            (label, "D's place on the true plan (index / horizon)", acc["idx"] / n_tot),
            (label, "angle (deg) observed vs true plan, first 20 %", acc["ang"] / n_tot),
            (label, "angle (deg) C - S vs D - S on the true plan", acc["ang_c"] / n_tot)]
    return rows, n_tot


def _local(paths, starts, goals_):
    """paths (..., T, 3) in the start -> goal frame of each goal: R' (p - S), R = plane_rotation(e1,
    g - S); goals_ (..., 3) -> (R' (g - S)). NumPy float64 (the reference form of the diagnosis)."""
    e1 = np.array([1.0, 0.0, 0.0])
    R = np.asarray(jax.vmap(lambda g, s: predictors.plane_rotation(jnp.asarray(e1), g - s))(
        jnp.asarray(goals_.reshape(-1, 3)), jnp.asarray(np.broadcast_to(starts, goals_.shape).reshape(-1, 3))), np.float64)
    R = R.reshape(goals_.shape[:-1] + (3, 3))
    return (np.einsum("...ij,...ti->...tj", R, paths - starts[..., None, :]),
            np.einsum("...ij,...i->...j", R, goals_ - starts))


def _embed(x):
    return np.concatenate([x, np.zeros(x.shape[:-1] + (1,))], axis=-1) if x.shape[-1] == 2 else x


def ioc_mechanism(folds, label, groups=None, fr=FR, n_iter=300):
    """Rows of the inverse-LQR table: world frame (paper 001, fixed horizon, beta 0) vs the same
    fit and scoring in each goal's start -> goal frame."""
    res = {k: [] for k in ("truth", "world", "local", "gap_w", "gap_l", "ang")}
    for ds in folds:
        grp = np.zeros(len(ds.fit.goals), int) if ds.fit_group is None else ds.fit_group
        tgrp = np.zeros(len(ds.test.truth), int) if ds.group is None else ds.group
        for g in np.unique(grp):
            rows = np.nonzero(grp == g)[0]
            demos = _embed(ds.fit.positions[rows])
            gl = _embed(ds.fit.goals[rows])
            world = ioc.fit(jax.random.PRNGKey(0), demos, gl, ds.dt, n_iter)
            ldemos, lgoals = _local(demos, demos[:, 0], gl)
            local = ioc.fit(jax.random.PRNGKey(0), ldemos, lgoals, ds.dt, n_iter)
            ids = np.nonzero(tgrp == g)[0]
            paths, cands = _embed(ds.test.paths[ids]), _embed(ds.test.goals[ids])
            sll = jax.jit(jax.vmap(jax.vmap(lambda m, p, q: ioc.step_log_likelihoods(m, p, q, ds.dt),
                                            in_axes=(None, None, 0)), in_axes=(None, 0, 0)))
            llw = np.asarray(sll(world, jnp.asarray(paths, jnp.float32), jnp.asarray(cands, jnp.float32)))
            lp, lg = _local(np.broadcast_to(paths[:, None], (len(ids), cands.shape[1]) + paths.shape[1:]),
                            paths[:, None, 0], cands)
            lll = np.asarray(jax.jit(jax.vmap(jax.vmap(lambda m, p, q: ioc.step_log_likelihoods(m, p, q, ds.dt),
                                                       in_axes=(None, 0, 0)), in_axes=(None, 0, 0)))(
                local, jnp.asarray(lp, jnp.float32), jnp.asarray(lg, jnp.float32)))
            for k, m in enumerate(ids):
                n_obs = [max(1, int(math.ceil(f * ds.test.lengths[m]))) for f in fr]
                y = int(ds.test.truth[m])
                for key_, ll in (("world", llw[k]), ("local", lll[k])):
                    tot = np.stack([ll[:, :n - 1].sum(axis=1) for n in n_obs])     # (F, G)
                    res[key_].append(np.argmax(tot, axis=1) == y)
                    others = np.delete(tot, y, axis=1).max(axis=1)
                    res["gap_w" if key_ == "world" else "gap_l"].append(tot[:, y] - others)
                res["truth"].append(y)
    out = {k: np.array(v) for k, v in res.items()}
    G = int(out["truth"].max()) + 1
    rows = [(label, "accuracy, world frame (paper 001)", out["world"].mean(0)),
            (label, "accuracy, start -> goal frame (ours)", out["local"].mean(0))]
    for g in range(G):
        sel = out["truth"] == g
        rows.append((label, f"world frame, true goal index {g} ({int(sel.sum())} trials)", out["world"][sel].mean(0)))
    rows += [(label, "median log-lik gap true - best other (nats), world", np.median(out["gap_w"], axis=0)),
             (label, "median log-lik gap true - best other (nats), goal frame", np.median(out["gap_l"], axis=0)),
             (label, "5th percentile of that gap, world", np.percentile(out["gap_w"], 5, axis=0))]
    return rows, len(out["truth"])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", nargs="*", default=("tphsmm", "ioc"))
    ap.add_argument("--md", default="experiments/results/predictor_bench_diagnosis.md")
    args = ap.parse_args(argv)
    sections = []
    if "tphsmm" in args.only:
        rows = []
        folds = [B.pbdlib_reach(test=t, tune=u) for t, u in (B.PBDLIB_FOLDS[:1] if args.quick else B.PBDLIB_FOLDS)]
        r, n = tphsmm_mechanism(folds, (3, 4, 3), f"pbdlib_reach ({'quick' if args.quick else 45})")
        rows += r
        print(*r, sep="\n", flush=True)
        nop = dict(n_fit=24, n_tune=20, n_test=30) if args.quick else {}
        key = jax.random.split(jax.random.PRNGKey(13))[0]
        for lab, params in (("operator_vr", None), ("operator_vr, straight (via_std 0)", ops.OperatorParams(via_std=0.0))):
            ds = B.operator_dataset("operator_vr", key, ops.vr_controller(), params=params, **nop)
            r, n = tphsmm_mechanism([ds], (4,), f"{lab} ({len(ds.test.truth)})")
            rows += r
            print(*r, sep="\n", flush=True)
        sections.append(("TP-HSMM + DTW: where the cost comes from", rows))
    if "ioc" in args.only:
        rows = []
        lt = B.letters("CS" if args.quick else "CJS")
        r, _ = ioc_mechanism([lt], f"letters ({len(lt.test.truth)})")
        rows += r
        print(*r, sep="\n", flush=True)
        folds = [B.pbdlib_reach(test=t, tune=u) for t, u in (B.PBDLIB_FOLDS[:1] if args.quick else B.PBDLIB_FOLDS)]
        r, n = ioc_mechanism(folds, f"pbdlib_reach ({sum(len(f.test.truth) for f in folds)})")
        rows += r
        print(*r, sep="\n", flush=True)
        sections.append(("Inverse LQR: the world frame of the cost", rows))
    text = [MARK, "", f"## Session 7: the mechanisms of the below-baseline cells", "",
            f"`python experiments/predictor_mechanisms.py{' --quick' if args.quick else ''}`. Machine: {machine()}; "
            f"{datetime.date.today().isoformat()}; float32 models, float64 NumPy DTW.", ""]
    for title, rows in sections:
        text += [f"### {title}", "", "| data set | measure | " + " | ".join(f"{f:.1f}" for f in FR) + " |",
                 "| --- | --- |" + " ---: |" * len(FR)]
        text += [f"| {a} | {b} | " + " | ".join(f"{v:.2f}" for v in vals) + " |" for a, b, vals in rows]
        text.append("")
    try:
        old = open(args.md).read()
    except FileNotFoundError:
        old = ""
    head = old.split(MARK)[0].rstrip() + "\n\n" if MARK in old else old.rstrip() + "\n\n"
    with open(args.md, "w") as fh:
        fh.write(head + "\n".join(text) + "\n")
    print("wrote", args.md)


if __name__ == "__main__":
    sys.exit(main())
