"""The forgetting DTW's discount and beta of the reach recipe, chosen on TUNE trials only.

The demo's config, model (seed 0) and operator; the tune trials are trials 1000 .. 1000 + n - 1 of the
reach trial stream, which `jaxtele demo` and its mind-change diagnosis (docs/diagnoses.md) never report
(they report trials 0 .. 999). Every (discount, beta) point runs the assisted group on the same tune
trials in one compiled loop (both are traced parameters); the direct group once (alpha = 0: the
predictor does not move the robot). Printed: the point with the smallest mean completion time of the
assisted group (the reach sweep's metric, `cost` with path weight 0), and the discount chosen for the
shipped config: the smallest assisted completion time at the config's beta (paper 000's 50, kept).
Every grid point sets both values, so the table does not depend on the shipped discount. Printed
beside each point: success, the time assisted toward a wrong object, the share of steps with assistance on, and the accuracy of the
predicted object (against the object intended at that step) at 0.2 / 0.3 / 0.4 / 0.5 observed, all
trials and the mind-change ones.

    python experiments/reach_forgetting_tune.py [--trials 200]
"""

import argparse
import time

import numpy as np

from jaxtele.engine import config, pipeline, report
from jaxtele.sim import trial
from jaxtele.studies.demo import MAIN_DEFAULTS

FRACTIONS = np.array([0.2, 0.3, 0.4, 0.5])
DISCOUNTS = (1.0, 0.8, 0.5, 0.3, 0.1)
BETAS = (25.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0)
TUNE_START = 1000


def main(n_trials: int = 200):
    t0 = time.perf_counter()
    cfg = config.load("reach").replace(physics="kinematic", batch_size=MAIN_DEFAULTS["batch_size"])
    loop = pipeline.build(cfg)
    keys = np.asarray(pipeline.trial_keys(cfg, TUNE_START, n_trials))

    def reduce(rec, samples, m):
        k_end = report.k_end(m, loop.control.dt, loop.n_steps)
        goals = np.asarray(rec.true_goal)
        on = np.asarray(rec.alpha) > 0
        valid = np.arange(on.shape[1])[None, :] <= k_end[:, None]
        return (
            report.accuracy_curve(rec.probs, rec.true_goal, k_end, FRACTIONS),
            np.any(goals != goals[:, :1], axis=1),
            np.sum(on & valid, 1) / np.sum(valid, 1),
        )

    m_direct, _ = trial.run(loop, {"arbiter.alpha": 0.0}, keys, batch_size=cfg.batch_size, reduce=reduce)
    print(
        f"tune trials {TUNE_START} .. {TUNE_START + n_trials - 1}; direct: completion "
        f"{m_direct['completion_time'].mean():.3f} s, success {100 * m_direct['success'].mean():.1f} %"
    )
    grid = [(d, b) for d in DISCOUNTS for b in BETAS]
    P = len(grid)
    values = {
        "predictor.discount": np.repeat([g[0] for g in grid], n_trials),
        "predictor.beta": np.repeat([g[1] for g in grid], n_trials),
    }
    m, (correct, changed, share_on) = trial.run(
        loop, values, np.tile(keys, (P, 1)), batch_size=cfg.batch_size, reduce=reduce
    )
    rows = []
    print(
        "| discount | beta | completion (s) | success | toward a wrong object (s) | assisted steps | "
        "accuracy 0.2 / 0.3 / 0.4 / 0.5 (all) | (mind change) |"
    )
    print("| ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |")
    for i, (d, b) in enumerate(grid):
        sl = slice(i * n_trials, (i + 1) * n_trials)
        t = float(m["completion_time"][sl].mean())
        rows.append((t, d, b))
        acc = " / ".join(f"{100 * x:.0f}" for x in correct[sl].mean(0))
        acc_c = " / ".join(f"{100 * x:.0f}" for x in correct[sl][changed[sl]].mean(0))
        print(
            f"| {d:g} | {b:g} | {t:.3f} | {100 * m['success'][sl].mean():.1f} % | "
            f"{m['time_wrong_assist'][sl].mean():.3f} | {100 * share_on[sl].mean():.0f} % | {acc} | {acc_c} |"
        )
    best = min(rows)
    print(
        f"smallest assisted completion time on the tune trials: discount = {best[1]:g}, beta = {best[2]:g} "
        f"({best[0]:.3f} s)"
    )
    beta0 = float(cfg.predictor.beta)
    at = min(r for r in rows if r[2] == beta0)
    print(
        f"chosen for the shipped config (beta kept at paper 000's {beta0:g}): discount = {at[1]:g} "
        f"({at[0]:.3f} s); {time.perf_counter() - t0:.0f} s wall"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    main(ap.parse_args().trials)
