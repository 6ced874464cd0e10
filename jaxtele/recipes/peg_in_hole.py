"""Paper 000, experiment 2: bimanual peg-in-hole (Fig. 7).

The pipeline of the reach with K = 4 and the left end-effector as the task frame; a fixed
assistance level for each value of ``[arbiter] alphas`` (one goal: the confidence switch with
threshold 0 is a fixed alpha), all on the same trials; the insertion-phase duration per alpha.
"""
from __future__ import annotations

import functools
import time

import numpy as np

from jaxtele import pipeline, report
from jaxtele import results as R
from jaxtele.recipes import builders as B
from jaxtele.recipes.registry import Recipe, register
from jaxtele.sim import tasks, trial

__all__ = ["make_task", "groups", "run", "RECIPE"]

TABLE = (("success", "inserted", ""), ("phase_insertion", "insertion phase", "s"),
         ("completion_time", "completion time", "s"), ("path_length", "path length", "m"))


def make_task(cfg):
    t = cfg.task
    return tasks.peg_in_hole(left_jitter=t.left_jitter, start_jitter=t.start_jitter, near_radius=t.near_radius,
                             timeout=t.timeout, lateral_tolerance=t.lateral_tolerance)


def groups(cfg) -> dict:
    """{"alpha=0.1": values, ...}: one fixed assistance level per value of [arbiter] alphas."""
    return {f"alpha={a:g}": {"arbiter.alpha": a, "arbiter.threshold": 0.0} for a in cfg.arbiter.alphas}


def run(cfg, n_trials=None, seed=None, out=None, progress=False, print_fn=None) -> dict:
    """The peg-in-hole experiment (see the module docstring). Returns the results dict."""
    t0 = time.perf_counter()
    cfg, n_trials, seed, _ = B.start_run(
        cfg, n_trials, seed, out, print_fn, f"recording {cfg.demos.n_demos} demonstrations and fitting the TP-HSMM "
        f"(K={cfg.model.n_states}, left end-effector frame) ...")
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, n_trials)
    summaries, trials, box = {}, {}, {}
    for g, values in groups(cfg).items():
        m = trial.run(loop, values, keys, batch_size=cfg.batch_size, progress=f"peg-in-hole {g}" if progress else None)
        trials[g], summaries[g] = m, R.summarize(m)
        ins = m["phase_insertion"][np.asarray(m["phase_insertion_complete"])]
        box[g] = ins
        summaries[g]["insertion_variance"] = {"kind": "variance", "mean": float(np.var(ins, ddof=1)) if ins.size > 1
                                              else 0.0, "n": int(ins.size)}
    s = loop.settings
    res = B.header(cfg, n_trials, seed, t0)
    res.update(metrics=summaries, tests=[], curves={"insertion_phase": {g: v.tolist() for g, v in box.items()}},
               model={"n_states": int(cfg.model.n_states), "max_duration": int(s["max_duration"]),
                      "demo_success": float(s["demo_success"])},
               table=report.metric_table(summaries, TABLE))
    res["wall_seconds"] = time.perf_counter() - t0
    if out is not None:
        res["out"] = str(R.write_run(out, cfg.name, res, trials,
                                     {"fig7_insertion_boxplot.png": functools.partial(report.fig7_insertion, box)}))
    return res


RECIPE = register(Recipe(name="peg_in_hole", make_task=make_task, fit=B.fit_tphsmm,
                         make_predictor=B.tphsmm_predictor, make_arbiter=B.confidence_switch_arbiter,
                         make_assistant=B.tphsmm_assistant, run=run))
