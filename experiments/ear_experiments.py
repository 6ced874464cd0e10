"""Paper 004 experiments on the scripted expert's demonstrations: Tables IV, V, VI and Fig. 6.

    python experiments/ear_experiments.py [--seeds 5] [--epoch-scale 1.0] [--workers 4]
                                          [--data experiments/results/ear_data.npz] [--out experiments/results/ear.md]

1. Demonstrations (``jaxtele.ear_tasks.dataset``, Table III splits) are generated in ``--workers``
   processes, or loaded from ``--data`` when it exists (delete it to regenerate).
2. SAP (200 epochs) and R+NN (500 epochs), Adam, learning rate 1e-3, batch 10 as the paper, times
   ``--epoch-scale``; each configuration trains ``--seeds`` models in one vmapped run.
3. Top-1/3/5 test accuracy, mean and 95 % t-interval over the seeds (the seeds vary the
   initialisation and the batch order; the demonstrations are fixed).

Tables: IV single task (train and test on one task); V multi-task with the task one-hot appended
(Known) or not (Unknown), top-5 by action type; VI ablations of SAP in the Known setting (no
history, no gripper, no vision, no outer product); Fig. 6: SAP trained on the animal and erase
training demonstrations plus 0-8 jar demonstrations, tested on the jar test set (task unknown).
"""
from __future__ import annotations

import argparse
import datetime
import os
import sys
import time
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from scipy import stats  # noqa: E402

from jaxtele import ear_tasks, sap  # noqa: E402

PAPER_IV = {"jar": {"rnn": (65.4, 67.9, 69.1), "sap": (82.7, 85.2, 87.7)},
            "animal": {"rnn": (73.2, 82.1, 84.8), "sap": (79.5, 89.3, 91.1)},
            "erase": {"rnn": (72.0, 76.0, 82.0), "sap": (84.0, 90.0, 90.0)}}
PAPER_V = {("known", "rnn"): (84.7, 56.6, 78.6), ("known", "sap"): (90.5, 90.6, 90.5),
           ("unknown", "rnn"): (86.3, 58.5, 80.2), ("unknown", "sap"): (88.9, 94.3, 90.1)}
PAPER_VI = {"full": 90.5, "history": 65.0, "gripper": 86.8, "vision": 88.1, "outer": 89.7}


def _one_demo(args):
    return ear_tasks.demonstration(*args)


def _cpu_worker_init():
    os.environ["JAX_PLATFORMS"] = "cpu"
    jax.config.update("jax_platforms", "cpu")


def generate(workers: int, splits, seed: int = 0):
    """The demonstrations of every task and split, in ``workers`` CPU processes."""
    jobs, where = [], []
    for t_i, task in enumerate(ear_tasks.TASKS):
        n_tr, n_va, n_te = splits[task]
        for i in range(n_tr + n_va + n_te):
            jobs.append((seed * 100_000 + t_i * 10_000 + i, task))
            where.append((task, "train" if i < n_tr else "val" if i < n_tr + n_va else "test"))
    if workers > 1:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_cpu_worker_init) as ex:
            demos = list(ex.map(_one_demo, jobs))
    else:
        demos = [ear_tasks.demonstration(*j) for j in jobs]
    return demos, where


def save_data(path, demos, where):
    arrays = {}
    for i, (d, (task, split)) in enumerate(zip(demos, where)):
        for f in ("x", "plane_sap", "plane_rnn", "plane_valid", "labels", "tool"):
            arrays[f"{i}_{f}"] = getattr(d, f)
        arrays[f"{i}_meta"] = np.array([d.task, ("train", "val", "test").index(split)])
    tmp = str(path) + ".tmp.npz"
    np.savez_compressed(tmp, n=np.array(len(demos)), **arrays)
    os.replace(tmp, path)


def load_data(path):
    z = np.load(path)
    out = {t: {"train": [], "val": [], "test": []} for t in ear_tasks.TASKS}
    for i in range(int(z["n"])):
        task, split = (int(v) for v in z[f"{i}_meta"])
        d = ear_tasks.Demo(*(z[f"{i}_{f}"] for f in ("x", "plane_sap", "plane_rnn", "plane_valid", "labels")),
                           tool=z[f"{i}_tool"] if f"{i}_tool" in z else np.zeros((len(z[f"{i}_labels"]), 4, 4), np.float32),
                           task=task)
        out[ear_tasks.TASKS[task]][("train", "val", "test")[split]].append(d)
    return out


def arrays(demos, known=False, drop=(), kind="sap"):
    x, ps, pr, pv, lab = ear_tasks.stack(demos, task_onehot=known)
    cols = sap.select_columns(drop, task_dims=4 if known else 0)
    return x[:, cols], (ps if kind == "sap" else pr), pv, lab


def run(kind, train, test, seeds, scale, known=False, drop=(), outer=True, ks=(1, 3, 5)):
    """Train ``seeds`` models (one vmapped run) and return per-seed evaluate() dicts."""
    x, pf, pv, lab = arrays(train, known, drop, kind)
    keys = jax.random.split(jax.random.PRNGKey(1234), seeds)
    if kind == "sap":
        models, _ = sap.fit_sap(keys, x, pf, pv, lab, outer=outer, epochs=max(1, round(200 * scale)))
    else:
        models, _ = sap.fit_rnn(keys, x, pf, pv, lab, epochs=max(1, round(500 * scale)))
    tx, tpf, tpv, tlab = arrays(test, known, drop, kind)
    return [sap.evaluate(jax.tree.map(lambda a: a[s], models), tx, tpf, tpv, tlab, ks) for s in range(seeds)]


def ci(values):
    v = 100 * np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return "n/a"
    if len(v) == 1:
        return f"{v[0]:.1f}"
    half = stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))
    return f"{v.mean():.1f} ± {half:.1f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--epoch-scale", type=float, default=1.0)
    ap.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2) - 1))
    ap.add_argument("--data", default=os.path.join(os.path.dirname(__file__), "results", "ear_data.npz"))
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "ear.md"))
    ap.add_argument("--only", default="iv,v,vi,fig6", help="sections to run (comma-separated)")
    ap.add_argument("--small", action="store_true", help="a smoke-test size: 2-3 demonstrations per split")
    args = ap.parse_args(argv)
    t0 = time.time()
    if os.path.exists(args.data):
        data = load_data(args.data)
        print(f"loaded {args.data}")
    else:
        splits = {"jar": (3, 1, 2), "animal": (1, 1, 1), "erase": (2, 1, 1)} if args.small else ear_tasks.SPLITS
        demos, where = generate(args.workers, splits)
        os.makedirs(os.path.dirname(os.path.abspath(args.data)), exist_ok=True)
        save_data(args.data, demos, where)
        data = load_data(args.data)
        print(f"generated {len(demos)} demonstrations in {time.time() - t0:.0f} s -> {args.data}")
    t_data = time.time() - t0
    S, scale = args.seeds, args.epoch_scale
    only = set(args.only.split(","))
    lines = []
    counts = ["| Task | Train | Val | Test | Avg. actions per demo | snap share |", "| --- | --- | --- | --- | --- | --- |"]
    for task in ear_tasks.TASKS:
        d = data[task]
        alld = d["train"] + d["val"] + d["test"]
        n_act = [len(x.labels) for x in alld]
        snap = np.mean(np.concatenate([x.labels for x in alld]) >= sap.N_TELEOP)
        counts.append(f"| {task} | {len(d['train'])} | {len(d['val'])} | {len(d['test'])} | {np.mean(n_act):.1f} "
                      f"(paper {dict(jar=9.4, animal=52.0, erase=8.7)[task]}) | {100 * snap:.0f} % |")

    train_all = sum((data[t]["train"] for t in ear_tasks.TASKS), [])
    test_all = sum((data[t]["test"] for t in ear_tasks.TASKS), [])
    timings = {}

    full_known = None
    if "v" in only:
        t = time.time()
        lines += ["## Table V: multi-task, top-5 test accuracy (%) by action type", "",
                  "| Task type known? | Model | teleop | snap | Total | paper teleop / snap / Total |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for setting in ("known", "unknown"):
            for kind in ("rnn", "sap"):
                res = run(kind, train_all, test_all, S, scale, known=setting == "known")
                if setting == "known" and kind == "sap":
                    full_known = res
                cells = [ci([r[f"top5{s}"] for r in res]) for s in ("_teleop", "_snap", "")]
                paper = " / ".join(f"{v:.1f}" for v in PAPER_V[(setting, kind)])
                lines.append(f"| {setting.capitalize()} | {'R+NN' if kind == 'rnn' else 'SAP'} | {' | '.join(cells)} | {paper} |")
                print(lines[-1], flush=True)
        lines.append("")
        timings["v"] = time.time() - t
        write(args, S, scale, t_data, counts, timings, lines)

    if "vi" in only:
        t = time.time()
        lines += ["## Table VI: SAP ablations, Known-Task, top-5 test accuracy (%)", "",
                  "| Treatment | Test accuracy | paper |", "| --- | --- | --- |"]
        treatments = [("Full SAP", "full", {}), ("No History", "history", {"drop": ("history",)}),
                      ("No Gripper", "gripper", {"drop": ("gripper",)}), ("No Vision", "vision", {"drop": ("vision",)}),
                      ("No Outer Product", "outer", {"outer": False})]
        for name, key, kw in treatments:
            res = full_known if (key == "full" and full_known is not None) else run("sap", train_all, test_all, S, scale,
                                                                                      known=True, **kw)
            lines.append(f"| {name} | {ci([r['top5'] for r in res])} | {PAPER_VI[key]} |")
            print(lines[-1], flush=True)
        lines.append("")
        timings["vi"] = time.time() - t
        write(args, S, scale, t_data, counts, timings, lines)

    if "iv" in only:
        t = time.time()
        lines += ["## Table IV: single task, top-1 / 3 / 5 test accuracy (%)", "",
                  "| Task | Model | Top 1 | Top 3 | Top 5 | paper Top 1 / 3 / 5 |", "| --- | --- | --- | --- | --- | --- |"]
        for task in ear_tasks.TASKS:
            for kind in ("rnn", "sap"):
                res = run(kind, data[task]["train"], data[task]["test"], S, scale)
                cells = [ci([r[f"top{k}"] for r in res]) for k in (1, 3, 5)]
                paper = " / ".join(f"{v:.1f}" for v in PAPER_IV[task][kind])
                lines.append(f"| {task} | {'R+NN' if kind == 'rnn' else 'SAP'} | {' | '.join(cells)} | {paper} |")
                print(lines[-1], flush=True)
        lines.append("")
        timings["iv"] = time.time() - t
        write(args, S, scale, t_data, counts, timings, lines)

    if "fig6" in only:
        t = time.time()
        lines += ["## Fig. 6: few-shot on the jar task (SAP, task unknown), top-1 / 3 / 5 jar test accuracy (%)", "",
                  "Trained on all animal and erase training demonstrations plus the first k jar training demonstrations.",
                  "", "| jar demos k | Top 1 | Top 3 | Top 5 |", "| --- | --- | --- | --- |"]
        base = data["animal"]["train"] + data["erase"]["train"]
        for k in range(9):
            res = run("sap", base + data["jar"]["train"][:k], data["jar"]["test"], S, scale)
            lines.append(f"| {k} | " + " | ".join(ci([r[f'top{j}'] for r in res]) for j in (1, 3, 5)) + " |")
            print(lines[-1], flush=True)
        lines.append("")
        timings["fig6"] = time.time() - t
        write(args, S, scale, t_data, counts, timings, lines)

    write(args, S, scale, t_data, counts, timings, lines)


def write(args, S, scale, t_data, counts, timings, lines):
    """Write the report with the sections done so far (called after each section)."""
    dev = jax.devices()[0]
    head = ["# Paper 004: expert action recommender on the scripted expert", "",
            f"Generated by `experiments/ear_experiments.py --seeds {S} --epoch-scale {scale}` on "
            f"{datetime.date.today().isoformat()}, device {dev.device_kind} ({dev.platform}), jax {jax.__version__}; "
            f"SAP {max(1, round(200 * scale))} epochs, R+NN {max(1, round(500 * scale))} epochs, Adam 1e-3, batch 10, "
            f"d_f = 16, hidden 32. Each cell: mean ± 95 % t-interval over {S} seeds (initialisation and batch order; "
            "the demonstrations are fixed). Data: the scripted expert of `jaxtele.ear_tasks` in simulated "
            "cluttered scenes (8,192-point wrist-camera clouds, 2 mm noise, planes by volumetric AHC), not the "
            "paper's UR5e demonstrations: the numbers beside the paper's compare methods, not robots.", "",
            "## Demonstrations (Table III splits)", "", *counts, "",
            f"Wall time: data {t_data:.0f} s; " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()), ""]
    text = "\n".join(head + lines) + "\n"
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, args.out)
    print(f"wrote {args.out}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
