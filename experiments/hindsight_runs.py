"""Shared autonomy by hindsight optimisation (Javdani et al., ``jaxtele.methods.hindsight``) beside no
assistance and the papers' arbiters, on the same trials, with the calibrated realistic operators
(experiments/realistic_operators.py), kinematic physics.

    python experiments/hindsight_runs.py reach --trials 1000 --out /tmp/hindsight
    python experiments/hindsight_runs.py peg --trials 1000 --alphas 0 0.3 --out /tmp/hindsight
    python experiments/hindsight_runs.py pointing --trials 1000 --out /tmp/hindsight

Each runs the recipe (its groups, hindsight among them, are value dicts of one compiled loop on the
same trial keys) and prints, as JSON lines, one row per group (success with its Wilson interval,
completion time and path length with their intervals) and one row per paired t-interval of the
recipe's tests; the run folder (results.json, trials.csv) goes under ``--out``.

    python experiments/hindsight_runs.py table /tmp/hindsight/reach_hindsight

prints the Markdown tables of experiments/results/hindsight.md from a run folder's results.json.

    python experiments/hindsight_runs.py paired /tmp/hindsight/pointing_hindsight hindsight success hold_broken

prints, from the folder's trials.csv, the paired t-interval (two-sided) of each named metric between
every other group and the named one, on the same trials (a Markdown table).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import realistic_operators
from jaxtele import recipes
from jaxtele.engine import config, results

METRICS = ("success", "completion_time", "path_length", "mean_alpha")


def reach_config(physics="kinematic", **over):
    """configs/reach.toml with the realistic VR-headset operator (kinematic physics by default)."""
    return config.load("reach").replace(physics=physics, **realistic_operators.operator_overrides("reach"), **over)


def configs(experiment: str, alphas=None):
    if experiment == "reach":
        return reach_config().replace(name="reach_hindsight")
    if experiment == "peg":
        over = {} if alphas is None else {"arbiter.alphas": [float(a) for a in alphas]}
        return realistic_operators.peg_config(**over).replace(name="peg_in_hole_hindsight")
    if experiment == "pointing":
        return realistic_operators.pointing_config().replace(name="pointing_hindsight")
    raise ValueError(f"experiment: expected reach, peg or pointing, got {experiment!r}")


def rows(res) -> list:
    out = []
    for g, s in res["metrics"].items():
        out.append(
            {
                "group": g,
                **{k: {"mean": s[k]["mean"], "ci": [s[k]["ci_low"], s[k]["ci_high"]]} for k in METRICS if k in s},
            }
        )
    for t in res["tests"]:
        out.append(
            {
                "test": t["name"],
                "metric": t["metric"],
                "n": t["n"],
                "mean_diff": t["mean_diff"],
                "ci": [t["ci_low"], t["ci_high"]],
                "p": t["p"],
                "alternative": t["alternative"],
            }
        )
    return out


def _ci(s, scale=1.0, fmt=".2f"):
    return f"{scale * s['mean']:{fmt}} [{scale * s['ci_low']:{fmt}}, {scale * s['ci_high']:{fmt}}]"


def markdown(res) -> str:
    """The group table and the paired table of a results dict (``results.json``)."""
    out = [
        "| group | success % | completion time s | path length m | mean alpha |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for g, s in res["metrics"].items():
        out.append(
            f"| {g} | {_ci(s['success'], 100, '.1f')} | {_ci(s['completion_time'])} | "
            f"{_ci(s['path_length'], fmt='.3f')} | {s['mean_alpha']['mean']:.3f} |"
        )
    out += [
        "",
        "| paired (a - b, same trials) | metric | mean difference [95 % t] | p | alternative |",
        "| --- | --- | ---: | ---: | --- |",
    ]
    for t in res["tests"]:
        scale, fmt = (100, ".1f") if t["metric"] == "success" else (1.0, ".3f")
        unit = " (pp)" if t["metric"] == "success" else ""
        out.append(
            f"| {t['name']} | {t['metric']}{unit} | {scale * t['mean_diff']:+{fmt}} "
            f"[{scale * t['ci_low']:+{fmt}}, {scale * t['ci_high']:+{fmt}}] | {t['p']:.2g} | {t['alternative']} |"
        )
    return "\n".join(out)


def paired_markdown(folder, against, metrics) -> str:
    """Two-sided paired t-intervals of metrics between every group of a run folder and ``against``
    (per-trial rows of its trials.csv, joined on the trial index)."""
    trials = results.load(folder).trials
    groups = list(dict.fromkeys(str(g) for g in trials["group"]))
    if against not in groups:
        raise ValueError(f"against: expected one of the folder's groups {groups}, got {against!r}")
    rows = [
        "| paired (a - b, same trials) | metric | mean difference [95 % t] | p |",
        "| --- | --- | ---: | ---: |",
    ]

    def column(group, metric):
        mask = np.asarray(trials["group"]) == group
        order = np.argsort(np.asarray(trials["trial"])[mask])
        return np.asarray(trials[metric], np.float64)[mask][order]

    for g in groups:
        if g == against:
            continue
        for metric in metrics:
            t = results.paired_ttest(column(g, metric), column(against, metric), "two-sided", name=f"{g} -> {against}")
            scale, fmt = (100, ".1f") if metric in ("success", "hold_broken") else (1.0, ".3f")
            unit = " (pp)" if scale == 100 else ""
            rows.append(
                f"| {g} -> {against} | {metric}{unit} | {scale * t['mean_diff']:+{fmt}} "
                f"[{scale * t['ci_low']:+{fmt}}, {scale * t['ci_high']:+{fmt}}] | {t['p']:.2g} |"
            )
    return "\n".join(rows)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["table"]:
        print(markdown(json.loads((Path(argv[1]) / "results.json").read_text())))
        return
    if argv[:1] == ["paired"]:
        if len(argv) < 4:
            raise SystemExit("usage: hindsight_runs.py paired FOLDER GROUP METRIC [METRIC ...]")
        print(paired_markdown(argv[1], argv[2], argv[3:]))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("experiment", choices=("reach", "peg", "pointing"))
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--alphas", type=float, nargs="*", default=None, help="peg-in-hole's fixed alphas")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    cfg = configs(a.experiment, a.alphas)
    res = recipes.run(cfg, n_trials=a.trials, seed=0, out=a.out, progress=False)
    for r in rows(res):
        print(json.dumps(r), flush=True)
    print(
        json.dumps(
            {
                "experiment": a.experiment,
                "trials_per_group": a.trials,
                "wall_s": time.perf_counter() - t0,
                "provenance": res.get("provenance"),
                "out": res.get("out"),
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
