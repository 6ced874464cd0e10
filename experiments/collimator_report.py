"""The collimator experiment's write-up (paper 002) from one or more ``jaxtele run collimator`` folders.

    jaxtele run collimator --out experiments/results/collimator_run --no-progress
    python experiments/collimator_report.py experiments/results/collimator_run/collimator \
        --md experiments/results/collimator_tables.md --figures experiments/figures

Several folders (e.g. one per location, ``--set 'task.locations=["P1"]'`` and ``["P2"]``, run as two
processes; the same seed gives the same model and the same trials) are merged: their trials.csv
are read back (``jaxtele.engine.results.load``) and the tables recomputed from them (the metric table per
condition and location as ``jaxtele run collimator`` prints it, Table II beside the paper's, the HSC
fighting table); the Fig. 6 analogue is drawn to ``<figures>/collimator_fig6.png``.

With ``--sensitivity FOLDER`` (a ``jaxtele sensitivity collimator`` folder with a baseline, e.g.
``--set arbiter.method=hsc --baseline arbiter.method=man``) it prints what the paired output is
made of instead (``mechanism``): per metric the setting's and the baseline's means over the
design's independent rows A and B (2 n points, every trial), and per parameter, in the lower and
the upper half of its range, the share of those points where the setting is faster and its paired
differences in completion, lift jams and lock failures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from jaxtele.engine import report, results
from jaxtele.recipes import collimator as rc


def read_trials(folders) -> tuple[dict, list]:
    """({"P1/MAN": {metric: (N,)}}, [results.json docs]) of the run folders."""
    trials, docs = {}, []
    for folder in folders:
        r = results.load(folder)
        docs.append(r.doc)
        t = r.trials
        cols = {k: np.asarray(t[k]) for k in (t.columns if hasattr(t, "columns") else t)}
        groups = cols.pop("group").astype(str)
        for g in np.unique(groups):
            sel = groups == g
            m = {}
            for k, v in cols.items():
                if v.dtype.kind not in "fiub":
                    continue
                v = v[sel]
                m[k] = v.astype(bool) if (k == "success" or k.endswith("_complete") or k.startswith("reached_")) else v
            trials[g] = m
    return trials, docs


def power_at_n(trials, locations, n=11, n_draws=2000, seed=0) -> str:
    """The paper's sample size: the fraction of n-pair subsamples (paired trials drawn without
    replacement from the completed ones) whose paired t-test gives p < 0.05, per test and location."""
    from scipy import stats

    rng = np.random.default_rng(seed)
    lines = [f"| test (n = {n} pairs) | " + " | ".join(rc.PHASES) + " |", "| --- |" + " ---: |" * len(rc.PHASES)]
    for other in ("HSC", "SSC"):
        cells = []
        for phase in rc.PHASES:
            rates = []
            for loc in locations:
                a, b = trials[f"{loc}/MAN"], trials[f"{loc}/{other}"]
                both = np.asarray(a[f"phase_{phase}_complete"], bool) & np.asarray(b[f"phase_{phase}_complete"], bool)
                x, y = np.asarray(a[f"phase_{phase}"])[both], np.asarray(b[f"phase_{phase}"])[both]
                idx = np.stack([rng.choice(x.size, n, replace=False) for _ in range(n_draws)])
                p = stats.ttest_rel(x[idx], y[idx], axis=1).pvalue
                rates.append(f"{100 * np.mean(p < 0.05):.0f} %")
            cells.append(", ".join(rates))
        lines.append(f"| MAN != {other} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fighting_table(summaries, locations) -> str:
    keys = ("fight_impulse", "fight_work", "assist_impulse")
    lines = [
        "| location | fight_impulse (N m s) | fight_work (J) | assist_impulse (N m s) |",
        "| --- | ---: | ---: | ---: |",
    ]
    for loc in locations:
        lines.append(f"| {loc} | " + " | ".join(report.format_stat(summaries[f"{loc}/HSC"][k]) for k in keys) + " |")
    return "\n".join(lines)


def markdown(trials, docs) -> str:
    locations = sorted({g.split("/")[0] for g in trials})
    # the run's own summary: each phase censored (phase_*) and over the trials that completed it
    summaries = {
        g: {**results.summarize(trials[g]), **rc.phase_summaries(trials[g])}
        for g in (f"{loc}/{c}" for loc in locations for c in rc.CONDITIONS)
    }
    t2 = rc.table_ii(trials, locations)
    d0 = docs[0]
    m = d0["model"]
    runs = "; ".join(
        f"{', '.join(d['config']['task']['locations'])}: {d['wall_seconds']:.0f} s wall, {d['created']}" for d in docs
    )
    return "\n\n".join(
        [
            f"Runs: seed {d0['seed']}, {d0['n_trials']} trials per condition and location (the same trials for every "
            f"one), physics {d0['physics']} ({runs}).",
            f"Model: {m.get('n_demos')} demonstrations at P0 ({100 * m.get('demo_success', 0):.0f} % completed), "
            f"{m.get('n_points')} poses within the kept radius, one skill Gaussian + the variant; Sigma_H = "
            f"diag{tuple(d0['conditions']['sigma_h'])}, R_H = diag{tuple(d0['conditions']['r_h'])}.",
            "Per condition and location (mean [95 % CI]; each phase twice, labelled: censored and over the "
            "trials that completed it):\n\n" + report.metric_table(summaries, rc.TABLE),
            "Table II analogue: paired two-sided t-tests (scipy ttest_rel) of the phase durations on the trials that "
            "completed the phase in both conditions (p for " + ", ".join(locations) + "; mean difference shared "
            "control minus MAN):\n\n" + rc.table_ii_markdown(t2, locations),
            "HSC, how much the operator fights the assistance (Table III question B):\n\n"
            + fighting_table(summaries, locations),
            "At the paper's sample size (11 subjects): how often a paired t-test on 11 of these pairs finds p < 0.05 "
            "(2,000 subsamples; " + ", ".join(locations) + "):\n\n" + power_at_n(trials, locations),
        ]
    ), locations


MECHANISM = ("success", "completion_time", "grasp_failures", "lift_jams", "seat_jams", "lock_failures", "fight_impulse")


def mechanism(folder) -> str:
    """Markdown: what a sensitivity folder's paired output is made of (module docstring)."""
    r = results.load(folder)
    doc, t = r.doc, r.trials
    if not doc.get("baseline"):
        raise ValueError(f"folder: {folder} is a sensitivity analysis without a baseline (nothing is paired)")
    n, N, M = int(doc["n"]), int(doc["n_trials"]), int(doc["n_points"]) // 2
    point, trial = np.asarray(t["point"], int), np.asarray(t["trial"], int)

    def grid(name):  # (2M, N) metric of every point and trial
        g = np.full((2 * M, N), np.nan)
        g[point, trial] = np.asarray(t[name], float)
        return g

    rows = np.arange(2 * n)  # the independent rows A and B of the design
    m = {k: grid(k) for k in MECHANISM}
    own, base = {k: v[rows] for k, v in m.items()}, {k: v[M + rows] for k, v in m.items()}
    lines = [
        f"Over the design's rows A and B ({2 * n} points x {N} trials, paired):",
        "",
        "| metric | the setting | the baseline | setting - baseline |",
        "| --- | ---: | ---: | ---: |",
    ]
    for k in MECHANISM:
        a, b = own[k].mean(), base[k].mean()
        lines.append(f"| {k} | {a:.3f} | {b:.3f} | {a - b:+.3f} |")
    out = np.asarray(doc["outputs"], float)[rows]
    diff = {k: (own[k] - base[k]).mean(axis=1) for k in ("success", "lift_jams", "lock_failures")}
    lines += [
        "",
        "Per parameter, its lower / upper half (points of rows A and B):",
        "",
        "| parameter | setting faster | completion diff (s) | success diff | lift jams diff | lock failures diff |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, (low, high) in doc["params"].items():
        upper = np.asarray(doc["points"][name], float)[rows] >= 0.5 * (low + high)
        cells = [
            f"{fmt.format(v[~upper].mean())} / {fmt.format(v[upper].mean())}"
            for v, fmt in (
                (out < 0, "{:.0%}"),
                (out, "{:+.2f}"),
                (diff["success"], "{:+.2f}"),
                (diff["lift_jams"], "{:+.2f}"),
                (diff["lock_failures"], "{:+.2f}"),
            )
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", help="run folders (holding results.json and trials.csv)")
    ap.add_argument("--sensitivity", default=None, help="a sensitivity folder: print what its paired output is made of")
    ap.add_argument("--md", default=None, help="write the markdown here (default: print)")
    ap.add_argument("--figures", default=None, help="draw the Fig. 6 analogue into this folder")
    a = ap.parse_args(argv)
    if a.sensitivity:
        print(mechanism(a.sensitivity))
        return
    if not a.runs:
        ap.error("expected run folders, or --sensitivity FOLDER")
    trials, docs = read_trials(a.runs)
    text, locations = markdown(trials, docs)
    if a.md:
        Path(a.md).write_text(text + "\n")
    else:
        print(text)
    if a.figures:
        Path(a.figures).mkdir(parents=True, exist_ok=True)
        rc.fig6(trials, locations, Path(a.figures) / "collimator_fig6.png")


if __name__ == "__main__":
    main()
