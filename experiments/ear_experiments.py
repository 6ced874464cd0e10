"""Paper 004 results page: experiments/results/ear.md from a run of the ear recipe.

    jaxtele run ear --set demos.path=runs/ear_data.npz --out runs     # the experiment
    python experiments/ear_experiments.py runs/ear [more run folders] [--out experiments/results/ear.md]
                                          [--figures experiments/figures] [--notes NOTES.md]

The tables (Tables IV, V, VI, Fig. 6, the closed loop) are those of ``jaxtele.recipes.ear.markdown``
on each run's results.json, each run's tables headed by its settings (epochs, seeds, device,
commit, wall time, and which sizes differ from the paper's), the runs in the order given (a
table per run lets a long table be written as soon as it is done); ``--notes`` appends a file of
findings; the runs' figures are copied to ``--figures`` as ear_*.png and their results.json to
experiments/results/ear_run.json (one run) or ear_run_<tables>.json (several).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys

from jaxtele.recipes import ear

PAPER_SIZE = {
    "sap_epochs": 200,
    "rnn_epochs": 500,
    "splits": {"jar": [25, 5, 9], "animal": [4, 1, 2], "erase": [15, 4, 6]},
}


def header(doc: dict) -> list:
    cfg = doc["config"]
    m, d = cfg["model"], cfg["demos"]
    t = doc.get("timings", {})
    dev = doc.get("device", {})
    git = doc.get("provenance", {}).get("git", {})
    reduced = [f"{k} {m[k]} (paper {v})" for k, v in PAPER_SIZE.items() if k in m and m[k] != v]
    if {k: list(v) for k, v in d["splits"].items()} != PAPER_SIZE["splits"]:
        reduced.append(f"splits {d['splits']} (paper Table III {PAPER_SIZE['splits']})")
    size = ["**Reduced size** (to finish on the shared CPU): " + "; ".join(reduced) + ".", ""] if reduced else []
    intro = (
        f"`jaxtele run ear` ({doc.get('created', '')}), device {dev.get('platform', dev)}, commit "
        f"{git.get('commit', '?')[:7]}{' (uncommitted changes)' if git.get('dirty') else ''}; "
        f"SAP {m['sap_epochs']} epochs, R+NN {m['rnn_epochs']} epochs, Adam {m['learning_rate']}, batch "
        f"{m['batch_size']}, d_f = {m['d_feature']}, hidden {m['hidden']}; splits {d['splits']}; the person's "
        f"click error {d.get('click_sigma', '?')} m. Each accuracy "
        f"cell: mean [95 % t-interval] over {m['n_seeds']} seeds (initialisation and batch order; the "
        "demonstrations are fixed). Data: the scripted expert of `jaxtele.methods.ear_tasks` in simulated cluttered "
        "scenes with competing near-parallel planes (8,192-point wrist-camera clouds, 2 mm noise, planes by "
        "volumetric AHC with Feng et al.'s refinement; snap labels: the plane the person clicks for the "
        "task's intended surface), not the paper's UR5e demonstrations: the numbers beside the paper's "
        "compare methods, not robots."
    )
    return [
        intro,
        "",
        *size,
        f"Wall time {doc['wall_seconds']:.0f} s: " + ", ".join(f"{k} {v:.0f} s" for k, v in t.items()),
        "",
    ]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run folders of the ear recipe (or their results.json)")
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--out", default=os.path.join(here, "results", "ear.md"))
    ap.add_argument("--figures", default=os.path.join(here, "figures"))
    ap.add_argument("--notes", default=None, help="a markdown file appended after the tables")
    args = ap.parse_args(argv)
    lines = ["# Paper 004: expert action recommender on the scripted expert", ""]
    copies = []
    for i, run in enumerate(args.runs):
        folder = run if os.path.isdir(run) else os.path.dirname(run)
        doc = json.load(open(os.path.join(folder, "results.json")))
        if doc.get("experiment") != "ear":
            raise SystemExit(f"{run}: not a run of the ear recipe (experiment {doc.get('experiment')!r})")
        counts = doc["demonstrations"]["counts"] if i == 0 else None
        lines += header(doc) + [ear.markdown(doc["tables"], counts)]
        name = "ear_run.json" if len(args.runs) == 1 else f"ear_run_{'_'.join(doc['tables'])}.json"
        copies.append((folder, doc, name))
    if args.notes:
        lines += ["", open(args.notes).read()]
    with open(args.out + ".tmp", "w") as fh:
        fh.write("\n".join(lines).rstrip() + "\n")
    os.replace(args.out + ".tmp", args.out)
    os.makedirs(args.figures, exist_ok=True)
    for folder, doc, name in copies:
        for fig in doc.get("figures", []):
            shutil.copyfile(os.path.join(folder, fig), os.path.join(args.figures, f"ear_{fig}"))
        shutil.copyfile(os.path.join(folder, "results.json"), os.path.join(os.path.dirname(args.out), name))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    sys.exit(main())
