"""Issue 13's diagnosis of `jaxtele demo`'s early accuracy: the accuracy of the predicted object at
fractions of the trajectory observed (against the object intended at that step, as the demo counts it),
split into trials with and without a mind change. Same config, seed, trials and batch as the demo.

    python experiments/demo_mind_change_split.py
"""
import numpy as np

from jaxtele import config, pipeline, report
from jaxtele.demo import MAIN_DEFAULTS
from jaxtele.recipes.reach import GROUPS
from jaxtele.sim import trial

FRACTIONS = np.array([0.05, 0.1, 0.2, 0.3, 0.5])


def main(n_trials: int = MAIN_DEFAULTS["n_trials"]):
    cfg = config.load("reach").replace(physics="kinematic", batch_size=MAIN_DEFAULTS["batch_size"])
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, n_trials)

    def reduce(rec, samples, m):
        k_end = report.k_end(m, loop.control.dt, loop.n_steps)
        goals = np.asarray(rec.true_goal)
        return report.accuracy_curve(rec.probs, rec.true_goal, k_end, FRACTIONS), np.any(goals != goals[:, :1], axis=1)

    for group, values in GROUPS.items():
        _, (correct, changed) = trial.run(loop, values, keys, batch_size=cfg.batch_size, reduce=reduce)
        print(f"{group}: {int(changed.sum())} of {n_trials} trials change their mind")
        for name, sel in (("all", np.ones_like(changed)), ("no mind change", ~changed), ("mind change", changed)):
            cells = " ".join(f"{f:g}: {100 * correct[sel, i].mean():.0f}%" for i, f in enumerate(FRACTIONS))
            print(f"  {name:15s} n = {int(sel.sum()):4d}  {cells}")


if __name__ == "__main__":
    main()
