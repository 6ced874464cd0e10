"""experiments/collimator_report.py's metric table: each phase printed twice, its censored mean (an
unfinished phase counted to the end of the trial) and its mean over the trials that completed it,
each checked against NumPy / scipy on hand-made trials where the two differ."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy import stats

from jaxtele.recipes import collimator as rc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import collimator_report


def _trials(rng, n=40):
    """{f"{loc}/{cond}": {metric: (n,)}} with every key of the recipe's table; a quarter of the
    trials leave REMOVAL unfinished, at the trial's end (30 s) in the censored durations."""
    out = {}
    for loc in ("P1", "P2"):
        for cond in rc.CONDITIONS:
            m = {}
            for p in rc.PHASES:
                m[f"phase_{p}"] = rng.uniform(2.0, 8.0, size=n)
                m[f"phase_{p}_complete"] = np.ones(n, bool)
            unfinished = rng.permutation(n)[: n // 4]
            m["phase_removal"][unfinished] = 30.0
            m["phase_removal_complete"][unfinished] = False
            m["success"] = m["phase_removal_complete"].copy()
            # every other column of the recipe's table, drawn at random
            for k in [k for k, *_ in rc.TABLE if k != "success" and not k.startswith("phase_")]:
                m[k] = rng.uniform(0.0, 3.0, size=n)
            out[f"{loc}/{cond}"] = m
    return out


def _cell(x: np.ndarray) -> str:
    ci = stats.ttest_1samp(x, 0.0).confidence_interval(0.95)
    return f"{x.mean():.3f} [{ci.low:.3f}, {ci.high:.3f}]"


def test_the_report_prints_each_phase_censored_and_over_the_trials_that_completed_it():
    trials = _trials(np.random.default_rng(3))
    doc = {
        "seed": 0,
        "n_trials": 40,
        "physics": "kinematic",
        "config": {"task": {"locations": ["P1", "P2"]}},
        "wall_seconds": 1.0,
        "created": "now",
        "model": {"n_demos": 10, "demo_success": 1.0, "n_points": 100},
        "conditions": {"sigma_h": [0.5, 0.5, 0.001], "r_h": [75.0, 75.0, 150.0]},
    }
    text, locations = collimator_report.markdown(trials, [doc])
    assert locations == ["P1", "P2"]
    rows = {
        line.split(" | ")[0].lstrip("| "): line.split(" | ")[1:] for line in text.splitlines() if line.startswith("| ")
    }
    groups = [f"{loc}/{c}" for loc in locations for c in rc.CONDITIONS]
    for p in rc.PHASES:
        censored = rows[f"{p}, {rc.CENSORED} [s]"]
        completed = rows[f"{p}, {rc.COMPLETED} [s]"]
        for i, g in enumerate(groups):
            x, done = trials[g][f"phase_{p}"], trials[g][f"phase_{p}_complete"]
            assert censored[i].rstrip(" |") == _cell(x), (p, g)
            assert completed[i].rstrip(" |") == _cell(x[done]), (p, g)
    # REMOVAL's unfinished trials separate the two rows
    assert rows[f"removal, {rc.CENSORED} [s]"] != rows[f"removal, {rc.COMPLETED} [s]"]
