"""Paper 003: which handrail is the operator reaching for, early and without false alarms (Table 1),
and what an early classification buys: autonomous completion against bump-and-wait teleoperation.

The scene, the operator and the recording days are ``jaxtele.sim.handrail``'s (dual Baxter, right
arm, a vertical and a horizontal handrail; bump-and-wait under the delay, the approach curving
away from the shoulder axis and coming up to the rail from below; start poses varying by day).

``fit``: reaches recorded on the training days (``[demos]`` train_days x n_per_day trials through
the trial driver) in the ``[demos] regime``: "continuous" (the paper's: its operators worked in a
delay-free simulated environment, so the reaches are continuous; with the scene's shared lift
point their early paths overlap) or "bump_and_wait" (at the ``[demos]`` delay); and the four
classifiers of ``jaxtele.methods.intent`` fitted on them (mean trajectory, nearest neighbour, the HMMs per
rail, the Approach Manifold Method), each with its zero-false-alarm thresholds tuned on the
training reaches. The HMMs are paper 003's "optimized" ones: the feature set chosen among
``HMM_FEATURE_SETS`` by cross-validation over the training days (``intent.select_hmm_features``),
``[model] n_mix`` Gaussians per state, the winning-model arbitration with thresholds for zero false
alarms on the training reaches.

``run``:
1. Table 1: every classifier, streaming, on the reaches of each test set (``[task]``
   test_days, plus the swapped-handrail set: the first test day with the rails' positions
   exchanged after training), ``n_trials`` reaches per set at the ``[operator]`` delay: total,
   classified correct, failed to classify, classified wrong, and the mean time from the
   classification to the grasp (paper 003's "Avg. Time Delta"), with intervals; the paper's
   numbers beside them.
2. Closed loop: on the first test day, at each of ``[analysis] delays``, the same trials twice
   through the trial driver: bump-and-wait teleoperation (alpha 0) and the ``[model] method``
   classifier triggering the robot's autonomous completion (alpha = ``[arbiter] alpha``, 1);
   completion time (a trial that never grasps counts as the horizon) with intervals, the paired
   difference, success and wrong-rail rates.

Sweeps (``jaxtele sweep handrail``): ``operator.delay``, ``arbiter.alpha`` and
``predictor.threshold_scale`` (the factor on the tuned thresholds: below 1 classifies earlier and
risks false alarms) are traced parameters of the loop.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import checkpoint, hmm
from jaxtele.core.static import FrozenMap
from jaxtele.engine import config, pipeline, report, results
from jaxtele.engine.registry import register_module
from jaxtele.engine.schema import Config
from jaxtele.methods import intent
from jaxtele.methods.predictors import Predictor
from jaxtele.recipes import builders
from jaxtele.recipes.schemas.handrail import SCHEMA
from jaxtele.sim import handrail, operators, trial
from jaxtele.sim.tasks import Task, TaskSample

__all__ = [
    "RECIPE",
    "SCHEMA",
    "HandrailModels",
    "PAPER_TABLE1",
    "make_task",
    "task_params",
    "fit",
    "make_operator",
    "make_predictor",
    "make_loop",
    "record_days",
    "table1",
    "classify",
    "run",
]

PAPER_TABLE1 = {
    "HMM 6/16": {"total": 28, "correct": 26, "failed": 2, "wrong": 0, "time_delta": 6.9},
    "AMM 6/16": {"total": 28, "correct": 28, "failed": 0, "wrong": 0, "time_delta": 7.2},
    "AMM 10/7": {"total": 20, "correct": 20, "failed": 0, "wrong": 0, "time_delta": 5.0},
}
"""Paper 003, Table 1 (models trained on other days; time delta in s from classification to grasp)."""

HMM_FEATURE_SETS = ((1, 5), (1, 5, 6, 7), (6, 7), (0, 1, 2, 6, 7), (0, 1, 2, 3, 4, 5))
"""The HMMs' candidate feature sets (indices into ``intent.hmm_features``: 0-5 x, y, z, roll, pitch,
yaw; 6, 7 the distances to the vertical and the horizontal rail). Paper 003, "Stochastic Approach":
"initially we considered looking only at Y and Yaw", "subsets of the pose vector", "Euclidean
distances to the objects of interest"; the full pose is the baseline. The combinations are OUR
VALUES (the paper names the ingredients, not its final set)."""
SELECTION_FOLDS = 4
"""Cross-validation folds of the feature selection: the training days in this many groups of
consecutive days, each held out once (OUR VALUE; paper 003 trained on "other data sets")."""
WRONG_COST = 2.0
"""A wrong commit costs two correct ones in the feature selection's score (OUR VALUE; paper 003:
"it is better to not classify than to give the wrong classification")."""
CONTINUOUS_HORIZON = 30.0
"""s, the trial horizon of delay-free recordings (OUR VALUE: a continuous reach takes a few
seconds; reaches that have not grasped by then are dropped like any that never grasps)."""


class HandrailModels(NamedTuple):
    """The four fitted classifiers (``jaxtele.methods.intent``): mean trajectory, nearest neighbour, the
    Approach Manifold Method, and the HMMs per rail (``hmm``: the HMMIntentModel of the hmm_*
    fields, kept flat because a checkpoint's GMMHMM holds one model, not a stack; one Gaussian per
    state is a mixture of one)."""

    mean: intent.TemplateModel
    nn: intent.TemplateModel
    amm: intent.AMMModel
    hmm_init: jax.Array
    hmm_trans: jax.Array
    hmm_weights: jax.Array
    hmm_means: jax.Array
    hmm_covs: jax.Array
    hmm_feature_dims: jax.Array
    hmm_thresholds: jax.Array
    hmm_objects: jax.Array

    @property
    def hmm(self) -> intent.HMMIntentModel:
        return intent.HMMIntentModel(
            hmm.GMMHMM(self.hmm_init, self.hmm_trans, self.hmm_weights, self.hmm_means, self.hmm_covs),
            self.hmm_feature_dims,
            self.hmm_thresholds,
            self.hmm_objects,
        )

    def with_thresholds(self, method: str, scale: ArrayLike) -> HandrailModels:
        """The models with ``method``'s thresholds times scale."""
        if method == "hmm":
            return self._replace(hmm_thresholds=(self.hmm_thresholds * scale).astype(self.hmm_thresholds.dtype))
        m = getattr(self, method)
        return self._replace(**{method: m._replace(thresholds=(m.thresholds * scale).astype(m.thresholds.dtype))})


checkpoint.register(HandrailModels)


def task_params(cfg: Config) -> handrail.HandrailParams:
    t = cfg.task
    return handrail.HandrailParams(**{k: getattr(t, k) for k in handrail.HandrailParams._fields})


def _test_days(cfg):
    days = tuple(int(round(d)) for d in cfg.task.test_days)
    if not days:
        raise ValueError(f"{cfg.source}: [task] test_days: expected at least one day")
    return days


def make_task(cfg: Config) -> Task:
    return handrail.handrail_task(task_params(cfg), days=_test_days(cfg))


def _buffer(delays, dt):
    return max(
        operators.MAX_DELAY_STEPS,
        max(operators.delay_steps(operators.OperatorParams(delay=float(d)), dt) for d in delays),
    )


def make_loop(
    task: Task,
    op_params: operators.OperatorParams,
    device: operators.DeviceParams,
    *,
    model: HandrailModels | None = None,
    settings: Mapping | None = None,
    n_steps: int | None = None,
    buffer: int | None = None,
    alpha: float = 0.0,
    threshold_scale: float = 1.0,
    physics: str = "kinematic",
) -> trial.Loop:
    """The handrail closed loop (the approach operator of the task): model None records (uniform
    belief), else the settings' classifier triggers the robot's completion at ``arbiter.alpha``."""
    control = trial.ControlParams()
    buffer = buffer or _buffer([float(op_params.delay)], control.dt)
    base = {
        **trial.parameter_defaults(op_params, device),
        "arbiter.alpha": float(alpha),
        "predictor.threshold_scale": float(threshold_scale),
    }
    return trial.Loop(
        task=task,
        physics=physics,
        n_steps=int(n_steps or round(task.timeout / control.dt)),
        control=control,
        make_predictor=make_predictor,
        make_arbiter=handrail.make_arbiter,
        make_assistant=handrail.make_assistant,
        base=FrozenMap(base),
        model=model,
        settings=FrozenMap(settings or {"method": "amm", "sample_every": 10}),
        operator=make_operator(task, buffer),
    )


def make_operator(task: Task, buffer: int) -> handrail.ApproachOperator:
    """The task's approach operator with a delay buffer of ``buffer`` steps: the operator of the run,
    of ``pipeline.build`` and so of sweeps and tuning (``Recipe.make_operator``)."""
    return handrail.approach_operator(handrail.task_params(task), buffer)


def make_predictor(loop: trial.Loop, sample: TaskSample, values: Mapping, soft: trial.Soft | None) -> Predictor:
    """The loop's classifier (``settings["method"]``) with its thresholds times
    ``predictor.threshold_scale``; the uniform belief without a model (recordings)."""
    if loop.model is None:
        return handrail.uniform_predictor(sample.goals.shape[0])
    scale = values.get("predictor.threshold_scale", 1.0)
    method = loop.settings["method"]
    model = loop.model.with_thresholds(method, scale)
    return handrail.intent_predictor(
        handrail.classifier(method, model, sample),
        handrail.task_params(loop.task),
        sample,
        int(loop.settings["sample_every"]),
    )


def record_days(
    loop: trial.Loop,
    key: jax.Array,
    days: Sequence[int],
    per_day: int,
    *,
    swapped: bool = False,
    values: Mapping | None = None,
    batch_size: int = 250,
    progress: str | None = None,
) -> handrail.HandrailData:
    """Reaches recorded by ``loop`` on each of days (per_day trials each; trial keys from key):
    ``jaxtele.sim.handrail.HandrailData`` of len(days) * per_day reaches."""
    n = len(days) * per_day
    keys = trial.trial_keys(key, 0, n)
    day_of = np.repeat(np.asarray(days, np.int32), per_day)
    samples = handrail.scenes(loop.task, keys, day_of, swapped)
    return handrail.record(
        loop,
        keys,
        samples,
        values=values,
        sample_every=int(loop.settings["sample_every"]),
        batch_size=min(batch_size, n),
        progress=progress,
    )


def fit(key: jax.Array, demos_table: Any, model_table: Any, task: Task) -> tuple[HandrailModels, dict]:
    """Training reaches on the ``[demos]`` train days and the four classifiers (module docstring).
    Returns ({method: model}, settings)."""
    t0 = time.perf_counter()
    k_rec, k_hmm = jax.random.split(key)
    d = demos_table
    days = tuple(range(int(d.train_days)))
    if set(days) & set(task.params["days"]):
        raise ValueError(
            f"[demos] train_days: the first {d.train_days} days overlap the test days "
            f"{task.params['days']} ([task] test_days)"
        )
    continuous = d.regime == "continuous"
    delay = 0.0 if continuous else float(d.delay)
    op = operators.OperatorParams(delay=delay)
    settings = {"method": model_table.method, "sample_every": int(d.sample_every)}
    n_rec = int(round(min(CONTINUOUS_HORIZON, task.timeout) / trial.ControlParams().dt)) if continuous else None
    loop = make_loop(task, op, operators.ideal_device(), settings=settings, n_steps=n_rec)
    builders.say(f"recording {len(days)} training days x {d.n_per_day} reaches ({d.regime}, delay {delay:g} s) ...")
    data = record_days(loop, k_rec, days, int(d.n_per_day))
    ok = data.success
    builders.say(
        f"  {int(ok.sum())} of {ok.size} grasped in {time.perf_counter() - t0:.1f} s; fitting the classifiers ..."
    )
    x, ln, lab, obj, day = (data.poses[ok], data.lengths[ok], data.labels[ok], data.objects[ok], data.day[ok])
    x = np.asarray(x[:, : int(ln.max())], np.float32)  # the padding after the longest reach carries nothing
    m = model_table
    hm, selection = fit_hmms(k_hmm, x, ln, lab, obj[..., :3], day, m)
    models = HandrailModels(
        mean=intent.fit_mean_trajectory(x, ln, lab, n_points=m.n_points),
        nn=intent.fit_nearest_neighbour(x, ln, lab, n_points=m.n_points),
        amm=intent.fit_amm(
            x, ln, lab, obj[0], n_bins=m.n_bins, score_threshold=m.score_threshold, stability_rate=m.stability_rate
        ),
        hmm_init=hm.hmms.init,
        hmm_trans=hm.hmms.trans,
        hmm_weights=hm.hmms.weights,
        hmm_means=hm.hmms.means,
        hmm_covs=hm.hmms.covs,
        hmm_feature_dims=hm.feature_dims,
        hmm_thresholds=hm.thresholds,
        hmm_objects=hm.objects,
    )
    settings.update(
        n_train=int(ok.sum()),
        train_days=len(days),
        seconds=time.perf_counter() - t0,
        demo_dt=float(data.sample_dt),
        n_demos=int(ok.size),
        demo_success=float(ok.mean()),
        regime=d.regime,
        train_delay=delay,
        hmm_features=[int(v) for v in np.asarray(hm.feature_dims)],
        hmm_selection=selection,
    )
    return models, settings


def fit_hmms(
    key: jax.Array,
    x: ArrayLike,
    lengths: ArrayLike,
    labels: ArrayLike,
    objects: ArrayLike,
    day: ArrayLike,
    model_table: Any,
) -> tuple[intent.HMMIntentModel, dict]:
    """Paper 003's optimized HMMs on the training reaches x (N, T, 6) (objects (N, G, 3) the rails,
    day (N,) the recording day): the feature set of ``HMM_FEATURE_SETS`` chosen by cross-validation
    over ``SELECTION_FOLDS`` groups of days (``[model] select_features``; else the full pose), then
    ``[model] n_mix`` Gaussians per state on all training reaches, thresholds for zero false alarms
    on them. Returns (HMMIntentModel, the selection's table {features: {correct, wrong, score}})."""
    m = model_table
    k_sel, k_fit = jax.random.split(key)
    dims, table = (0, 1, 2, 3, 4, 5), {}
    if m.select_features:
        order = np.unique(day)
        fold_of = {int(dd): i * SELECTION_FOLDS // len(order) for i, dd in enumerate(order)}
        groups = np.array([fold_of[int(dd)] for dd in day])
        builders.say(f"  HMM feature selection: {len(HMM_FEATURE_SETS)} feature sets x {len(set(groups))} folds ...")
        sel = intent.select_hmm_features(
            k_sel,
            x,
            lengths,
            labels,
            groups,
            HMM_FEATURE_SETS,
            m.n_states,
            m.n_iter,
            n_mix=m.n_mix,
            objects=objects,
            wrong_cost=WRONG_COST,
            n_restarts=m.n_restarts,
        )
        dims = sel.best
        table = {
            ",".join(str(v) for v in c): {
                "correct": int(sel.correct[i]),
                "wrong": int(sel.wrong[i]),
                "score": float(sel.scores[i]),
            }
            for i, c in enumerate(HMM_FEATURE_SETS)
        }
        builders.say(f"  chosen: {dims} ({table})")
    hm = intent.fit_hmm(
        k_fit,
        x,
        lengths,
        labels,
        m.n_states,
        m.n_iter,
        feature_dims=dims,
        n_mix=m.n_mix,
        objects=objects,
        n_restarts=m.n_restarts,
    )[0]
    if not isinstance(hm.hmms, hmm.GMMHMM):
        g = hm.hmms
        hm = hm._replace(
            hmms=hmm.GMMHMM(
                g.init,
                g.trans,
                jnp.ones(g.means.shape[:2] + (1,), g.means.dtype),
                g.means[:, :, None],
                g.covs[:, :, None],
            )
        )
    return hm, table


# ----------------------------------------------------------------------------- Table 1


def classify(method: str, model: Any, data: handrail.HandrailData) -> tuple[np.ndarray, np.ndarray]:
    """The streaming classifier of ``method`` over the recorded reaches: (label (N,) committed at the
    end, -1 none; commit index (N,), -1 none)."""
    x = jnp.asarray(data.poses, jnp.float32)
    if method in ("mean", "nn"):
        track = intent.template_stream(model, x, data.lengths)
    elif method == "hmm":
        track = intent.hmm_stream(model, x, data.lengths, jnp.asarray(data.objects[..., :3], jnp.float32))
    else:
        track = intent.amm_stream(model, x, jnp.asarray(data.objects, jnp.float32), length=data.lengths)
    lab = np.asarray(track.decision.label)
    final = lab[np.arange(lab.shape[0]), data.lengths - 1]
    first = np.where(final >= 0, np.argmax(lab >= 0, axis=1), -1)
    return final, first


def table1(models: HandrailModels, data: handrail.HandrailData) -> dict:
    """Table 1's rows for every classifier on one test set (reaches that grasped): total, correct,
    failed, wrong (with Wilson intervals) and the mean time from classification to grasp of the
    correct ones (t interval)."""
    ok = data.success & np.isfinite(data.grasp_time)
    sub = handrail.HandrailData(*[a[ok] if isinstance(a, np.ndarray) and a.shape[:1] == ok.shape else a for a in data])
    out = {}
    for method in handrail.METHODS:
        label, first = classify(method, getattr(models, method), sub)
        n = label.size
        correct, wrong = label == sub.labels, (label >= 0) & (label != sub.labels)
        delta = sub.grasp_time - first * sub.sample_dt
        row = {
            "total": int(n),
            "correct": int(correct.sum()),
            "failed": int((label < 0).sum()),
            "wrong": int(wrong.sum()),
            "correct_rate": results.wilson_ci(int(correct.sum()), n),
            "wrong_rate": results.wilson_ci(int(wrong.sum()), n),
        }
        row["time_delta"] = results.mean_ci(delta[correct]) if correct.sum() > 1 else None
        out[method] = row
    out["not_grasped"] = int((~ok).sum())
    return out


def _table_md(tables: dict) -> str:
    names = {"mean": "mean trajectory", "nn": "nearest neighbour", "hmm": "HMM per rail", "amm": "AMM"}
    lines = [
        "| method | test set | total | correct | failed | wrong | time delta [s] (95 % CI) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, row in PAPER_TABLE1.items():
        lines.append(
            f"| paper: {label.split()[0]} | {label.split()[1]} | {row['total']} | {row['correct']} | "
            f"{row['failed']} | {row['wrong']} | {row['time_delta']} |"
        )
    for set_name, tab in tables.items():
        for m in handrail.METHODS:
            r = tab[m]
            td = r["time_delta"]
            tds = "-" if td is None else report.format_interval(td["mean"], td["ci_low"], td["ci_high"], 1)
            lines.append(
                f"| {names[m]} | {set_name} | {r['total']} | {r['correct']} | {r['failed']} | {r['wrong']} | {tds} |"
            )
    return "\n".join(lines)


def _closed_md(closed) -> str:
    def ci(x, digits=1):
        return report.format_interval(x["mean"], x["ci_low"], x["ci_high"], digits)

    lines = [
        "| delay [s] | teleoperation [s] | autonomous completion [s] | paired difference [s] | "
        "success teleop. | success auton. |",
        "|---|---|---|---|---|---|",
    ]
    for r in closed:
        d = r["difference"]
        lines.append(
            f"| {r['delay']:g} | {ci(r['teleoperation']['completion_time'])} | "
            f"{ci(r['autonomous']['completion_time'])} | {report.format_stat(d, 1)} | "
            f"{ci(r['teleoperation']['success'], 3)} | {ci(r['autonomous']['success'], 3)} |"
        )
    return "\n".join(lines)


def _delay_figure(closed, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    delays = [c["delay"] for c in closed]
    for g, style in (("teleoperation", "o-"), ("autonomous", "s-")):
        m = np.array([c[g]["completion_time"]["mean"] for c in closed])
        lo = np.array([c[g]["completion_time"]["ci_low"] for c in closed])
        hi = np.array([c[g]["completion_time"]["ci_high"] for c in closed])
        ax.errorbar(
            delays,
            m,
            yerr=[m - lo, hi - m],
            fmt=style,
            capsize=3,
            label="bump-and-wait teleoperation" if g == "teleoperation" else "classification + autonomous completion",
        )
    ax.set_xlabel("round-trip delay [s]")
    ax.set_ylabel("completion time [s] (95 % CI)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


_BANNER = (
    "handrail: 4 classifiers, Table 1 on the test days {cfg.task.test_days} and the first one with its rails swapped, "
    "{n_trials} reaches each; closed loop at delays {cfg.analysis.delays} s"
)


def _experiment(run: builders.RunContext) -> tuple[dict, dict, dict]:
    cfg, n_trials, say, progress = run.cfg, run.n_trials, run.say, run.progress
    task = make_task(cfg)
    fitted = pipeline.fit(cfg, task)
    models, settings = fitted.model, dict(fitted.settings)
    t_model = time.perf_counter() - run.t0
    op, dev = config.operator_params(cfg), config.device_params(cfg)
    delays = [float(d) for d in cfg.analysis.delays]
    dt = trial.ControlParams().dt
    loop = make_loop(
        task,
        op,
        dev,
        model=models,
        settings=settings,
        n_steps=pipeline.n_steps(cfg, task),
        buffer=_buffer(delays + [op.delay], dt),
        alpha=cfg.arbiter.alpha,
        threshold_scale=cfg.predictor.threshold_scale,
    )
    keys_all = pipeline.seed_keys(cfg)
    k_trials = keys_all[-1]
    days = _test_days(cfg)
    bs = min(cfg.batch_size, n_trials)
    teleop = {"arbiter.alpha": 0.0}

    # 1. Table 1: teleoperated reaches of each test set, classified offline by the streaming forms
    sets = {f"day {d}": (d, False) for d in days}
    sets[f"day {days[0]} swapped"] = (days[0], True)
    tables, trials = {}, {}
    for i, (name, (day, swapped)) in enumerate(sets.items()):
        say(f"recording the test set {name} ({n_trials} reaches, delay {op.delay:g} s) ...")
        data = record_days(
            loop,
            jax.random.fold_in(k_trials, 100 + i),
            [day],
            n_trials,
            swapped=swapped,
            values=teleop,
            batch_size=bs,
            progress=f"handrail {name}" if progress else None,
        )
        tables[name] = table1(models, data)
    # 2. closed loop: teleoperation vs classification + autonomous completion, the same trials
    keys = trial.trial_keys(k_trials, 0, n_trials)
    samples = handrail.scenes(task, keys, days[0])
    closed = []
    for delay in delays:
        row = {"delay": delay}
        for g, alpha in (("teleoperation", 0.0), ("autonomous", float(cfg.arbiter.alpha))):
            say(f"closed loop: {g} at {delay:g} s delay ({n_trials} trials) ...")
            m = trial.run(
                loop,
                {"operator.delay": delay, "arbiter.alpha": alpha},
                keys,
                batch_size=bs,
                samples=samples,
                progress=f"handrail {g} {delay:g} s" if progress else None,
            )
            m = {k: np.asarray(v) for k, v in m.items() if k != "cost"}
            trials[f"{g} {delay:g} s"] = m
            row[g] = {
                "completion_time": results.mean_ci(m["completion_time"]),
                "success": results.wilson_ci(int(m["success"].sum()), m["success"].size),
            }
        row["difference"] = results.paired_ttest(
            trials[f"teleoperation {delay:g} s"]["completion_time"],
            trials[f"autonomous {delay:g} s"]["completion_time"],
            "greater",
            name="teleoperation - autonomous",
            metric="completion_time",
            labels=("teleoperation", "autonomous"),
        )
        closed.append(row)
    table1_markdown, closed_loop_markdown = _table_md(tables), _closed_md(closed)
    entries = {
        "table1": tables,
        "paper_table1": PAPER_TABLE1,
        "table1_markdown": table1_markdown,
        "closed_loop": closed,
        "model": {**{k: v for k, v in settings.items()}, "seconds": t_model},
        "metrics": {k: results.summarize(v) for k, v in trials.items()},
        "closed_loop_markdown": closed_loop_markdown,
        "table": table1_markdown + "\n\n" + closed_loop_markdown,
    }
    return entries, trials, {"handrail_delay.png": functools.partial(_delay_figure, closed)}


run = builders.recipe_run(_experiment, _BANNER, physics="kinematic")
RECIPE = register_module(
    __name__,
    make_arbiter=handrail.make_arbiter,
    make_assistant=handrail.make_assistant,
    our_values=FrozenMap(
        {
            # the bump-and-wait values marked ours (jaxtele.sim.operators), half to twice each: paper 003
            # gives no number; the operator's others are operators.OUR_VALUE_RANGES
            "operator.bump_fraction": (0.25, 1.0),
            "operator.bump_min": (0.0025, 0.01),
        }
    ),
    physics=("kinematic",),
)
