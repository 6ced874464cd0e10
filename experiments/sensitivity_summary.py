"""The summary of a finished ``jaxtele sensitivity`` folder for experiments/results: the indices,
their intervals and the sign of the output over the design (``jaxtele.studies.sensitivity.summary``) as
experiments/results/sensitivity_<name>.json, the bar chart as
experiments/figures/sensitivity_<name>.png, and the table printed. With a baseline and a
``success`` metric in trials.csv, also the failures behind the paired output (``failures``): the
failure rate of the config's setting and of the baseline, the correlation over the points of the
output with the difference in the number of failed trials, and the paired difference of the metric
on the trials that succeed both ways.

    python experiments/sensitivity_summary.py /tmp/sens/reach-sensitivity reach
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

import numpy as np

from jaxtele.studies import sensitivity

HERE = Path(__file__).resolve().parent


def failures(folder: Path, res: dict) -> dict:
    """The failures behind a paired output (module docstring); {} without a baseline or success."""
    P, N = res["n_points"], res["n_trials"]
    if not res.get("baseline"):
        return {}
    metric = res["metric"]
    succ, val = np.full((P, N), np.nan), np.full((P, N), np.nan)
    with open(folder / "trials.csv") as fh:
        for row in csv.DictReader(fh):
            if "success" not in row:
                return {}
            p, t = int(row["point"]), int(row["trial"])
            succ[p, t], val[p, t] = float(row["success"]), float(row[metric])
    M = P // 2
    out = np.asarray(res["outputs"], np.float64)
    d_fail = (1.0 - succ[:M]).sum(axis=1) - (1.0 - succ[M:]).sum(axis=1)
    both = (succ[:M] > 0.5) & (succ[M:] > 0.5)
    diff = (val[:M] - val[M:])[both]
    return {
        "failure_rate": float(1.0 - succ[:M].mean()),
        "failure_rate_baseline": float(1.0 - succ[M:].mean()),
        "corr_output_failure_difference": float(np.corrcoef(out, d_fail)[0, 1]) if np.std(d_fail) > 0 else None,
        "share_of_trials_succeeding_both_ways": float(both.mean()),
        "paired_difference_where_both_succeed": float(diff.mean()) if diff.size else None,
        "share_faster_where_both_succeed": float(np.mean(diff < 0)) if diff.size else None,
    }


def main(folder: Path, name: str) -> dict:
    res = json.loads((folder / "results.json").read_text())
    doc = sensitivity.summary(res)
    doc["failures"] = failures(folder, res)
    (HERE / "results" / f"sensitivity_{name}.json").write_text(json.dumps(doc, indent=1))
    shutil.copyfile(folder / "sensitivity.png", HERE / "figures" / f"sensitivity_{name}.png")
    print(res["table"])
    keys = (
        "output_mean",
        "output_std",
        "outputs_min",
        "outputs_max",
        "share_of_points_where_assistance_pays",
        "evaluations",
        "wall_seconds",
    )
    print(json.dumps({k: doc[k] for k in keys if k in doc}))
    print(json.dumps({"failures": doc["failures"]}))
    for param, (low, high) in doc.get("share_pays_by_half", {}).items():
        print(
            f"{param}: assistance pays at {100 * low:.0f} % of the points in the lower half of its range, "
            f"{100 * high:.0f} % in the upper half"
        )
    return doc


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a <out>/<name>-sensitivity folder (results.json, sensitivity.png)")
    ap.add_argument("name", help="the results' name: sensitivity_<name>.json / .png")
    a = ap.parse_args()
    main(a.folder, a.name)
