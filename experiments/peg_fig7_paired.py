"""Peg-in-hole Fig. 7 (paper 000): paired comparisons between the alpha levels of one run, on the
same trials.

    python experiments/peg_fig7_paired.py RUN_FOLDER [--reference alpha=0] [--reference alpha=0.2]

RUN_FOLDER is a peg-in-hole run (``realistic_operator_runs.py peg`` or ``hindsight_runs.py peg``:
results.json and trials.csv). For every group against each reference group (default alpha = 0,
the direct mode, and alpha = 0.2, the paper's best), per-trial differences a - b (95 % t intervals,
two-sided t-test): the insertion phase on the trials inserted in both, the completion time (a
failed insertion counts as the timeout) and the inserted share (percentage points); and the
insertion phase's variance difference on the trials inserted in both, var(a) - var(b), with a
paired bootstrap 95 % percentile interval (trials resampled together, 2,000 resamples, seed 0)
and the Pitman-Morgan test of equal variances of paired samples (the correlation of a + b with
a - b). Prints Markdown tables.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from scipy import stats

from jaxtele.engine import results

N_RESAMPLES = 2000


def paired_variance(a, b, n_resamples=N_RESAMPLES, seed=0) -> dict:
    """var(a) - var(b) (ddof 1) of paired samples a, b (N,) with a paired bootstrap percentile 95 %
    interval and the Pitman-Morgan p-value (var(a) = var(b) iff corr(a + b, a - b) = 0)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 1 or a.size < 3:
        raise ValueError(f"a, b: expected two 1-D arrays of the same length >= 3, got {a.shape} and {b.shape}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, (n_resamples, a.size))
    boot = a[idx].var(1, ddof=1) - b[idx].var(1, ddof=1)
    r = stats.pearsonr(a + b, a - b)
    return {
        "diff": float(a.var(ddof=1) - b.var(ddof=1)),
        "ci_low": float(np.quantile(boot, 0.025)),
        "ci_high": float(np.quantile(boot, 0.975)),
        "p": float(r.pvalue),
        "n": int(a.size),
    }


def comparisons(trials, reference: str) -> list:
    """Rows of every group of the trials table against ``reference`` (see the module docstring)."""
    groups = list(dict.fromkeys(trials["group"]))
    if reference not in groups:
        raise ValueError(f"reference: expected one of {groups}, got {reference!r}")

    def column(g, name):
        sel = trials["group"] == g
        order = np.argsort(trials["trial"][sel])
        return np.asarray(trials[name][sel], np.float64)[order]

    ref = {k: column(reference, k) for k in ("phase_insertion", "phase_insertion_complete", "completion_time")}
    out = []
    for g in groups:
        if g == reference:
            continue
        phase, done = column(g, "phase_insertion"), column(g, "phase_insertion_complete") > 0.5
        both = done & (ref["phase_insertion_complete"] > 0.5)
        name = f"{g} -> {reference}"
        out.append(
            {
                "name": name,
                "phase": results.paired_ttest(phase[both], ref["phase_insertion"][both], "two-sided", name=name),
                "phase_variance": paired_variance(phase[both], ref["phase_insertion"][both]),
                "completion_time": results.paired_ttest(
                    column(g, "completion_time"), ref["completion_time"], "two-sided", name=name
                ),
                "inserted": results.paired_ttest(
                    done.astype(float), ref["phase_insertion_complete"], "two-sided", name=name
                ),
            }
        )
    return out


def _t(t, scale=1.0, fmt="+.3f"):
    return (
        f"{scale * t['mean_diff']:{fmt}} [{scale * t['ci_low']:{fmt}}, {scale * t['ci_high']:{fmt}}] (p {t['p']:.2g})"
    )


HEADER = (
    "| paired (a - b, same trials) | insertion phase s (both inserted) | phase variance s^2 [bootstrap] (Pitman-Morgan p) "
    "| completion time s | inserted (pp) | n both |\n| --- | ---: | ---: | ---: | ---: | ---: |"
)


def _variance(v):
    return f"{v['diff']:+.3f} [{v['ci_low']:+.3f}, {v['ci_high']:+.3f}] (p {v['p']:.2g})"


def markdown(rows) -> str:
    cells = (
        (
            r["name"],
            _t(r["phase"]),
            _variance(r["phase_variance"]),
            _t(r["completion_time"]),
            _t(r["inserted"], 100, "+.1f"),
            str(r["phase"]["n"]),
        )
        for r in rows
    )
    return "\n".join([HEADER, *("| " + " | ".join(c) + " |" for c in cells)])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--reference", action="append", default=None, help="reference group (repeatable)")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    trials = results.load(a.run).trials
    for ref in a.reference or ["alpha=0", "alpha=0.2"]:
        print(f"\nagainst {ref}:\n")
        print(markdown(comparisons(trials, ref)))


if __name__ == "__main__":
    main()
