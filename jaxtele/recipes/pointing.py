"""Paper 001: pointing at one of 10 goals with the dual Baxter (Table I, Fig. 8).

An inverse-LQR model (``jaxtele.ioc.fit``) on recorded demonstrations; no assist, sigmoid (eq 13)
and step (eq 14) assistance with alpha_min and the 0.6 m travel gate, as the three groups of one
compiled loop (``arbiter.method`` is categorical); the paired differences of Table I with
one-sided paired t-tests; the Fig. 8 analogue (P_IOC(true goal) - P_distance(true goal)).
"""
from __future__ import annotations

import functools
import time

import jax
import numpy as np

from jaxtele import arbitration, pipeline, predictors, report
from jaxtele import results as R
from jaxtele.recipes import builders as B
from jaxtele.recipes.registry import Recipe, register
from jaxtele.sim import tasks, trial
from jaxtele.static import FrozenMap

__all__ = ["make_task", "GROUPS", "run", "RECIPE"]

GROUPS = {"no_assist": {"arbiter.method": "none"}, "sigmoid": {"arbiter.method": "sigmoid"},
          "step": {"arbiter.method": "step"}}
TABLE = (("success", "success", ""), ("completion_time", "completion time", "s"),
         ("path_length", "distance travelled", "m"), ("mean_alpha", "mean alpha", ""))


def make_task(cfg):
    t = cfg.task
    return tasks.pointing(goal_jitter=t.goal_jitter, radius=t.radius, hold_time=t.hold_time, timeout=t.timeout)


def run(cfg, n_trials=None, seed=None, out=None, progress=False, print_fn=None) -> dict:
    """The pointing experiment (see the module docstring). Returns the results dict."""
    t0 = time.perf_counter()
    cfg, n_trials, seed, _ = B.start_run(
        cfg, n_trials, seed, out, print_fn, f"recording {cfg.demos.n_demos} demonstrations and fitting the inverse LQR ...")
    loop = pipeline.build(cfg)
    dt = loop.control.dt
    beta_d = cfg.predictor.distance_beta
    fractions = np.linspace(0.0, 1.0, 11)

    def reduce(rec, samples, m):
        # Fig. 8 analogue: P_ioc(true goal) - P_distance-prior(true goal) at fractions of the window
        ks = np.floor(fractions[None, :] * report.k_end(m, dt, loop.n_steps)[:, None]).astype(np.int64)
        rows = np.arange(ks.shape[0])[:, None]
        ee = rec.ee[rows, ks]                                                # (N, F, 3)
        logits = jax.vmap(jax.vmap(predictors.distance_log_prior, (0, None, None)), (0, 0, None))(
            ee, np.asarray(samples.goals), beta_d)
        p_dist = np.asarray(jax.nn.softmax(logits, axis=-1))
        tg = rec.true_goal[rows, ks]
        p_ioc = np.take_along_axis(rec.probs[rows, ks], tg[..., None], -1)[..., 0]
        return p_ioc - np.take_along_axis(p_dist, tg[..., None], -1)[..., 0]

    keys = pipeline.trial_keys(cfg, 0, n_trials)
    groups, trials, fig8 = {}, {}, None
    for g, values in GROUPS.items():
        m, diff = trial.run(loop, pipeline.encode(RECIPE.categorical, values), keys, batch_size=cfg.batch_size,
                            reduce=reduce, progress=f"pointing {g}" if progress else None)
        trials[g], groups[g] = m, R.summarize(m)
        if g == "no_assist":
            fig8 = {"fractions": fractions.tolist(), "stats": [R.mean_ci(c) for c in diff.T]}
    tests = [B.paired(trials, a, b, metric, "greater")
             for a, b in (("no_assist", "sigmoid"), ("no_assist", "step"), ("step", "sigmoid"))
             for metric in ("completion_time", "path_length")]
    s = loop.settings
    res = B.header(cfg, n_trials, seed, t0)
    res.update(metrics=groups, tests=tests, curves={"fig8_ioc_minus_distance": fig8},
               model={"n_demos": int(s["n_demos"]), "horizon": int(loop.model.horizon),
                      "demo_success": float(s["demo_success"])},
               table=report.metric_table(groups, TABLE), table_i=report.table_i(tests))
    res["wall_seconds"] = time.perf_counter() - t0
    if out is not None:
        res["out"] = str(R.write_run(out, cfg.name, res, trials,
                                     {"fig8_ioc_minus_distance.png": functools.partial(report.fig8_ioc_minus_distance,
                                                                                       fig8)}))
    return res


RECIPE = register(Recipe(name="pointing", make_task=make_task, fit=B.fit_ioc, make_predictor=B.ioc_predictor,
                         make_arbiter=B.paper001_arbiter, make_assistant=B.goal_assistant, run=run,
                         categorical=FrozenMap({"arbiter.method": arbitration.PAPER001_METHODS})))
