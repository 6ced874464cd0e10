"""Why SAP's top 5 stays below paper 004's 90 %: the misses of a run's Known-task recommenders.

    python experiments/ear_snap_ranks.py runs/ear [--data experiments/results/ear_data.npz]

Reads the run's saved recommenders (``model/``, every seed) and its demonstrations, and reports
per model (SAP, R+NN; mean over the seeds): top-5 accuracy on the training and the test set; on
the test set by label kind (snap, the script's nominal teleop modes, the expert's off-script
flips); the Hamming distance from the top-1 teleop list to the lists ranked 2-5 (how much of the
top 5 is one-flag variants of the best guess); the Hamming distance from the top-1 to the missed
label; and the first action of each test demonstration (the expert's coin flip between FREE and
TRANSLATE, three flags apart). A second table takes the test snaps apart: how often the top-1 is a
teleop action (the action type missed), the label's rank among the context's valid planes alone
(first; within 5, against the chance of a random order of the planes), the planes per context,
and the top 5 on the person's first selection vs a reselection after a wrong plane (a snap right
after a snap, ``ear_tasks.click_plane``). Prints markdown.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys

import jax
import numpy as np

from jaxtele.engine import pipeline
from jaxtele.methods import sap
from jaxtele.recipes import ear


def _hamming(a, b):
    return int((sap.TELEOP_PARAMS[a] != sap.TELEOP_PARAMS[b]).sum()) if a < sap.N_TELEOP and b < sap.N_TELEOP else -1


def diagnose(model, kind, train, test):
    out = {}
    for name, demos in (("train", train), ("test", test)):
        x, pf, pv, lab = ear.arrays(demos, True, (), kind)
        idx, _, ok = (np.asarray(a) for a in sap.top_k(model, x, pf, pv, 5))
        hit = np.any((idx == lab[:, None]) & ok, axis=1)
        out[f"top5_{name}"] = hit.mean()
        if name != "test":
            continue
        nominal = ear.nominal_label(lab)
        snap = lab >= sap.N_TELEOP
        out["top5_snap"] = hit[snap].mean()
        out["top5_nominal_teleop"] = hit[nominal & ~snap].mean()
        out["top5_off_script"] = hit[~nominal].mean()
        rows = np.nonzero(idx[:, 0] < sap.N_TELEOP)[0]
        d = collections.Counter(_hamming(idx[i, 0], idx[i, j]) for i in rows for j in range(1, 5))
        out["rank2to5_hamming1"] = d[1] / max(sum(d.values()), 1)
        out["miss_hamming"] = collections.Counter(_hamming(lab[i], idx[i, 0]) for i in np.nonzero(~hit & nominal)[0])
        first = np.concatenate([np.arange(len(dm.labels)) == 0 for dm in demos])
        out["first_actions"] = int(first.sum())
        out["first_missed"] = int((first & ~hit).sum())
        out["first_missed_translate"] = int((first & ~hit & (lab == sap.teleop_index((0, 0, 0, 0, 1, 1, 1)))).sum())
        out["test_misses"] = int((~hit).sum())
        out["n_test"] = int(len(lab))
    return out


def diagnose_snap(model, kind, test):
    """The test snaps of one model: type misses at top 1, plane ranks, reselections."""
    x, pf, pv, lab = ear.arrays(test, True, (), kind)
    snap = lab >= sap.N_TELEOP
    ranks = ear.snap_ranks(model, x, pf, pv, lab)
    n_planes = pv[snap].sum(1)
    idx, _, ok = (np.asarray(a) for a in sap.top_k(model, x[snap], pf[snap], pv[snap], 5))
    hit = np.any((idx == lab[snap][:, None]) & ok, axis=1)
    prev = np.concatenate([np.r_[False, d.labels[:-1] >= sap.N_TELEOP] for d in test])[snap]
    return {
        "top1_teleop": ranks["snap_top1_teleop"],
        "plane_rank1": ranks["snap_plane_top1"],
        "plane_rank5": ranks["snap_plane_top5"],
        "chance5": np.mean(np.minimum(1.0, 5.0 / n_planes)),
        "planes": n_planes.mean(),
        "n": int(snap.sum()),
        "n_reselect": int(prev.sum()),
        "top5_first": hit[~prev].mean(),
        "top5_reselect": hit[prev].mean() if prev.any() else np.nan,
    }


def _per_seed(fn, stacked, *args) -> list:
    """fn(model of one seed, *args) for every seed of the stacked models."""
    return [fn(jax.tree.map(lambda a, s=s: a[s], stacked), *args) for s in range(jax.tree.leaves(stacked)[0].shape[0])]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument(
        "--data", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "ear_data.npz")
    )
    args = ap.parse_args(argv)
    doc = json.load(open(os.path.join(args.run, "results.json")))
    models, _, _ = pipeline.load_model(args.run, "ear")
    data, _, _ = ear.load_demos(args.data)
    if doc["demonstrations"]["counts"] != ear._counts(data):
        raise SystemExit(f"{args.data}: not the demonstrations of {args.run}")
    train, test = ear._all(data, "train"), ear._all(data, "test")
    print(
        "| model | top-5 train | top-5 test | test snap | test nominal teleop | test off-script | "
        "ranks 2-5 one flag from top-1 | test first actions missed (TRANSLATE) | Hamming top-1 -> missed "
        "nominal label |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for kind in ("sap", "rnn"):
        per = _per_seed(diagnose, getattr(models, kind), kind, train, test)
        mean = lambda k: 100 * np.mean([p[k] for p in per])
        ham = sum((p["miss_hamming"] for p in per), collections.Counter())
        ham_text = ", ".join(f"{k}: {v}" for k, v in sorted(ham.items()))
        print(
            f"| {ear.MODELS[kind]} | {mean('top5_train'):.1f} | {mean('top5_test'):.1f} | {mean('top5_snap'):.1f} | "
            f"{mean('top5_nominal_teleop'):.1f} | {mean('top5_off_script'):.1f} | {mean('rank2to5_hamming1'):.0f} % | "
            f"{np.mean([p['first_missed'] for p in per]):.1f} of {per[0]['first_actions']} "
            f"({np.mean([p['first_missed_translate'] for p in per]):.1f}) | {ham_text} (all seeds) |"
        )
    print()
    print(
        "| model | test snaps | top 1 a teleop action | label first among the planes | within 5 among the planes "
        "(chance) | planes per context | top 5, first selections | top 5, reselections (n) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for kind in ("sap", "rnn"):
        per = _per_seed(diagnose_snap, getattr(models, kind), kind, test)
        m = {k: np.mean([p[k] for p in per]) for k in per[0]}
        print(
            f"| {ear.MODELS[kind]} | {per[0]['n']} | {100 * m['top1_teleop']:.1f} | {100 * m['plane_rank1']:.1f} | "
            f"{100 * m['plane_rank5']:.1f} ({100 * m['chance5']:.1f}) | {m['planes']:.1f} | "
            f"{100 * m['top5_first']:.1f} | {100 * m['top5_reselect']:.1f} ({per[0]['n_reselect']}) |"
        )


if __name__ == "__main__":
    sys.exit(main())
