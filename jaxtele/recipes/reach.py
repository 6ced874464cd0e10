"""Paper 000, experiment 1: reach one of several objects (Fig. 4, prediction accuracy).

Demonstrations of the noise-free operator, a TP-HSMM in the paper layout (K = 3, P = 1 object
frame), the paper-000 predictor (beta) and assistance (eq 22-28) with the confidence switch
(eq 21). Groups: "direct" (alpha = 0) and "assisted" (the config's alpha), on the same trials; the
three cases of Fig. 4 on one scene (straight to object 1, straight to object 2, a mind change);
the accuracy of the predicted object against the fraction of the trajectory observed.
"""
from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxtele import pipeline, report
from jaxtele import results as R
from jaxtele.recipes import builders as B
from jaxtele.recipes.registry import Recipe, register
from jaxtele.sim import tasks, trial

__all__ = ["make_task", "run", "RECIPE", "GROUPS"]

# the groups: value dicts over the config's base values (direct = no assistance)
GROUPS = {"direct": {"arbiter.alpha": 0.0}, "assisted": {}}


def make_task(cfg):
    t = cfg.task
    return tasks.reach(t.n_objects, success_radius=t.success_radius, near_radius=t.near_radius,
                       hold_time=t.hold_time, timeout=t.timeout, min_separation=t.min_separation)


def fig4_cases(loop, cfg, k_case):
    """The three Fig. 4 cases on one scene (sampled from k_case): records of (3, T)."""
    sample = loop.task.sample(jax.random.split(k_case)[0])
    samples = jax.tree.map(lambda x: jnp.stack([x] * 3), sample)._replace(goal_index=jnp.array([0, 1, 0], jnp.int32))
    values = {"operator.change_prob": np.array([0.0, 0.0, cfg.arbiter.case_change_prob])}
    _, rec, _ = trial.evaluate(loop, values, jnp.stack([k_case] * 3), with_records=True, samples=samples)
    return {"time": np.asarray(rec.time[0]), "probs": np.asarray(rec.probs), "confidence": np.asarray(rec.confidence),
            "alpha": np.asarray(rec.alpha), "true_goal": np.asarray(rec.true_goal),
            "labels": ["straight to object 1", "straight to object 2", "mind change (object 1 -> 2)"]}


def run(cfg, n_trials=None, seed=None, out=None, progress=False, print_fn=None) -> dict:
    """The reach experiment (see the module docstring). Returns the results dict."""
    t0 = time.perf_counter()
    cfg, n_trials, seed, _ = B.start_run(
        cfg, n_trials, seed, out, print_fn, f"reach: TP-HSMM (K={cfg.model.n_states}, P=1 object frame, paper layout), "
        f"{n_trials or cfg.n_trials} trials per group")
    loop = pipeline.build(cfg)
    t_model = time.perf_counter() - t0
    _, k_case, _ = pipeline.seed_keys(cfg)
    cases = fig4_cases(loop, cfg, k_case)

    fractions = np.asarray(cfg.analysis.fractions)
    dt = loop.control.dt

    def reduce(rec, samples, m):
        k_end = report.k_end(m, dt, loop.n_steps)
        return report.accuracy_curve(rec.probs, rec.true_goal, k_end, fractions), B.trial_conditions(rec.true_goal, k_end)

    keys = pipeline.trial_keys(cfg, 0, n_trials)
    groups, trials, curves = {}, {}, {}
    for g, values in GROUPS.items():
        m, (correct, conditions) = trial.run(loop, values, keys, batch_size=cfg.batch_size, reduce=reduce,
                                             progress=f"reach {g}" if progress else None)
        trials[g], groups[g] = {**conditions, **m}, R.summarize(m)
        curves[f"accuracy_{g}"] = {"fractions": fractions.tolist(),
                                   "stats": [R.wilson_ci(int(c.sum()), c.size) for c in correct.T]}
    s = loop.settings
    res = B.header(cfg, n_trials, seed, t0)
    res.update(metrics=groups, tests=[B.paired(trials, "direct", "assisted", k, "greater")
                                      for k in ("completion_time", "path_length")],
               curves={**curves, "fig4_cases": cases},
               model={"n_states": int(cfg.model.n_states), "max_duration": int(s["max_duration"]),
                      "n_demos": int(s["n_demos"]), "demo_success": float(s["demo_success"]), "seconds": t_model},
               table=report.metric_table(groups, report.REACH_TABLE))
    res["wall_seconds"] = time.perf_counter() - t0
    figures = {"fig4_cases.png": functools.partial(report.fig4_cases, cases, cfg.arbiter.threshold),
               "accuracy_vs_fraction.png": functools.partial(report.accuracy_figure, curves)}
    if out is not None:
        res["out"] = str(R.write_run(out, cfg.name, res, trials, figures))
    return res


RECIPE = register(Recipe(name="reach", make_task=make_task, fit=B.fit_tphsmm, make_predictor=B.tphsmm_predictor,
                         make_arbiter=B.confidence_switch_arbiter, make_assistant=B.tphsmm_assistant, run=run,
                         key_split=3))
