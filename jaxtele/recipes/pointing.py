"""Paper 001: pointing at one of 10 goals with the dual Baxter (Table I, Fig. 8).

An inverse-LQR model (``jaxtele.methods.ioc.fit``) on demonstrations recorded toward the task's training
goals; no assist, sigmoid (eq 13) and step (eq 14) assistance with alpha_min and the 0.6 m travel
gate, and shared autonomy by hindsight optimisation (Javdani et al., ``jaxtele.methods.hindsight``: the
field's standard baseline, its own MaxEnt belief over the goal positions, Cartesian even in the
joint blend) as the four groups of one compiled loop (``arbiter.method`` is categorical) on the
same trials; the paired differences of Table I with one-sided paired t-tests (two-sided against
hindsight); the Fig. 8 analogue (P_IOC(true goal) -
P_distance(true goal)); hold breaks (``hold_breaks``: exits from the 0.13 m ball before the trial
ends, ``hold_broken``: trials with at least one).

Paper 001's setup, selected by ``[task]`` options (``cfg.task.<name>``; their defaults, in the
config schema ``SCHEMA``, keep the scene layout and the Cartesian blend):

- ``layout = "paper001"``: goals 0.92-0.97 m from the neutral pose, beyond the 0.6 m gate, and
  training goals different from the test goals (``jaxtele.sim.tasks``, "paper001" layout; paper
  001 prints no coordinates). With ``layout = "scene"`` (the old goals, 0.21-0.61 m from the
  start) every goal lies inside the gate: the end effector enters the ball before the gate opens
  in most trials, so assistance acts mostly during the 2 s hold and cannot gain time on the
  approach.
- ``blend = "joint"``: A_r = alpha' A_tel + (1 - alpha') A_assist on joint commands (eq 12, Sec.
  III-C), both from IK (``jaxtele.sim.trial.joint_blend_step``).
- ``skeleton = true`` (needs the joint blend): the operator's joint command A_tel through the
  depth-camera skeleton and the correspondence regression, with the residual joint error split into
  a per-trial bias (``skeleton_bias_var``) and AR(1) noise (``skeleton_noise_var``,
  ``skeleton_corr_time``), 0.02 + 0.02 = 0.04 rad^2 (paper 001 Sec. III-A; the split and the
  0.5 s correlation time are OUR VALUES), ``jaxtele.sim.skeleton``. With it, set ``[operator]
  device = "ideal"``: the skeleton's joint error replaces the depth-camera device's Cartesian
  noise.
- The distance prior of eq 11 is ``[predictor] beta`` (the shipped config: 5.0 1/m, OUR VALUE, the
  same as the Fig. 8 baseline's ``distance_beta``; the paper gives no value).

Two diagnostics of what the assistance does with its predictions (not paper 001's method; both
traced, so they are groups of the one compiled loop; experiments/pointing_adaptation.py
``--arms mechanism``):

- ``[predictor] method = "true_goal"``: the belief is one-hot on the trial's true goal
  (``true_goal_belief``; the goal the operator is told, which they keep: the pointing operator
  never changes intention), confidence 1: the blend with perfect predictions.
- ``[predictor] observe_operator = 1.0``: the inverse-LQR predictor sees the operator's own
  commanded path (the forward kinematics of A_tel, the skeleton's output; one step old) instead of
  the robot's blended end effector (``jaxtele.sim.position_loop.predict``): the prediction cannot
  follow the assistance.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core.static import FrozenMap
from jaxtele.engine import config, pipeline, report, results
from jaxtele.engine.registry import register_module
from jaxtele.methods import predictors
from jaxtele.recipes import builders
from jaxtele.recipes.schemas.pointing import PREDICTORS, SCHEMA
from jaxtele.sim import skeleton, tasks, trial

__all__ = [
    "make_task",
    "fit",
    "hold_breaks",
    "true_goal_belief",
    "ioc_or_true_goal_predictor",
    "PREDICTORS",
    "GROUPS",
    "run",
    "RECIPE",
    "SCHEMA",
]

GROUPS = {
    "no_assist": {"arbiter.method": "none"},
    "sigmoid": {"arbiter.method": "sigmoid"},
    "step": {"arbiter.method": "step"},
    "hindsight": {"arbiter.method": "hindsight"},
}
TABLE = builders.metric_columns(
    "success",
    "completion_time",
    "path_length",
    "mean_alpha",
    "hold_broken",
    "hold_breaks",
    labels={"path_length": "distance travelled"},
    units={"hold_breaks": "per trial"},
)


def make_task(cfg: config.Config) -> tasks.Task:
    t = cfg.task
    scene = dict(goal_jitter=t.goal_jitter, radius=t.radius, hold_time=t.hold_time, timeout=t.timeout, layout=t.layout)
    joint_input = None
    if t.skeleton:
        if t.blend != "joint":
            raise ValueError(f'{cfg.source}: [task] skeleton: the skeleton path needs blend = "joint"')
        base = tasks.pointing(**scene)
        noise = skeleton.SkeletonNoise(t.skeleton_bias_var, t.skeleton_noise_var, t.skeleton_corr_time)
        joint_input, _ = skeleton.fit(base.scene, base.params["train_goals"], noise=noise)
    return tasks.pointing(**scene, blend=t.blend, joint_input=joint_input)


def fit(key: jax.Array, demos_table: object, model_table: object, task: tasks.Task) -> tuple:
    """The inverse-LQR fit (``builders.fit_ioc``) on demonstrations toward the task's training goals
    (``tasks.pointing_training_task``): paper 001's test goals differ from its training goals."""
    return builders.fit_ioc(key, demos_table, model_table, tasks.pointing_training_task(task))


def hold_breaks(within: ArrayLike, k_end: ArrayLike) -> np.ndarray:
    """Exits from the goal ball before the trial ends: within (N, T) bool (the "within" condition),
    k_end (N,) the last valid step (``report.k_end``) -> (N,) int, the number of steps k <= k_end
    with within[k - 1] and not within[k] (a trial that leaves the ball during its hold)."""
    within = np.asarray(within, bool)
    k = np.arange(within.shape[1])[None, 1:]
    exits = within[:, :-1] & ~within[:, 1:] & (k <= np.asarray(k_end)[:, None])
    return exits.sum(axis=1)


def true_goal_belief(goal_index: ArrayLike, n_goals: int, dtype: jnp.dtype) -> predictors.Belief:
    """The oracle's belief: probs (n_goals,) one-hot on goal_index () int, confidence () 1."""
    probs = jax.nn.one_hot(goal_index, n_goals, dtype=dtype)
    return predictors.Belief(probs, predictors.confidence(probs))


def ioc_or_true_goal_predictor(
    loop: trial.Loop, sample: tasks.TaskSample, values: dict, soft: trial.Soft | None
) -> predictors.Predictor:
    """By ``predictor.method`` (an index into ``PREDICTORS``, may be traced): paper 001's
    inverse-LQR posterior (``builders.ioc_predictor``), or with "true_goal" the diagnostic oracle
    (``true_goal_belief`` on ``sample.goal_index``) in its place. The posterior runs either way (one
    program for both), the oracle's belief only replaces what it returns."""
    pred = builders.ioc_predictor(loop, sample, values, soft)
    oracle = jnp.asarray(values["predictor.method"]) == PREDICTORS.index("true_goal")

    def update(state, position):
        state, belief = pred.update(state, position)
        truth = true_goal_belief(sample.goal_index, belief.probs.shape[-1], belief.probs.dtype)
        return state, jax.tree.map(lambda t, b: jnp.where(oracle, t, b), truth, belief)

    return predictors.Predictor(pred.init, update)


_BANNER = "recording {cfg.demos.n_demos} demonstrations and fitting the inverse LQR ..."


def _experiment(run: builders.RunContext) -> tuple[dict, dict, dict]:
    cfg = run.cfg
    loop = pipeline.build(cfg)
    dt = loop.control.dt
    beta_d = cfg.predictor.distance_beta
    fractions = np.linspace(0.0, 1.0, 11)

    def reduce(rec, samples, m):
        # Fig. 8 analogue: P_ioc(true goal) - P_distance-prior(true goal) at fractions of the window
        ks = np.floor(fractions[None, :] * report.k_end(m, dt, loop.n_steps)[:, None]).astype(np.int64)
        rows = np.arange(ks.shape[0])[:, None]
        ee = rec.ee[rows, ks]  # (N, F, 3)
        logits = jax.vmap(jax.vmap(predictors.distance_log_prior, (0, None, None)), (0, 0, None))(
            ee, np.asarray(samples.goals), beta_d
        )
        p_dist = np.asarray(jax.nn.softmax(logits, axis=-1))
        tg = rec.true_goal[rows, ks]
        p_ioc = np.take_along_axis(rec.probs[rows, ks], tg[..., None], -1)[..., 0]
        k_end = report.k_end(m, dt, loop.n_steps)
        breaks = hold_breaks(rec.conditions["within"], k_end)
        return (
            p_ioc - np.take_along_axis(p_dist, tg[..., None], -1)[..., 0],
            breaks,
            builders.trial_conditions(rec.true_goal, k_end),
        )

    keys = pipeline.trial_keys(cfg, 0, run.n_trials)
    groups, trials, fig8 = {}, {}, None
    for g, (m, (diff, breaks, conditions)) in builders.run_groups(
        loop, cfg, RECIPE.categorical, GROUPS, keys, "pointing", run.progress, reduce
    ):
        m = {**m, "hold_breaks": breaks.astype(np.float64), "hold_broken": breaks > 0}
        trials[g], groups[g] = {**conditions, **m}, results.summarize(m)
        if g == "no_assist":
            fig8 = {"fractions": fractions.tolist(), "stats": [results.mean_ci(c) for c in diff.T]}
    # Table I's comparisons, one-sided as in the paper; then each of its groups against hindsight
    pairs = [(a, b, "greater") for a, b in (("no_assist", "sigmoid"), ("no_assist", "step"), ("step", "sigmoid"))]
    pairs += [(g, "hindsight", "two-sided") for g in GROUPS if g != "hindsight"]
    tests = [
        builders.paired(trials, a, b, metric, alternative)
        for a, b, alternative in pairs
        for metric in ("completion_time", "path_length")
    ]
    s = loop.settings
    sk = loop.task.joint_input
    entries = {
        "metrics": groups,
        "tests": tests,
        "curves": {"fig8_ioc_minus_distance": fig8},
        "model": {
            "n_demos": int(s["n_demos"]),
            "horizon": int(loop.model.horizon),
            "demo_success": float(s["demo_success"]),
        },
        "setup": {
            "layout": loop.task.params["layout"],
            "blend": loop.task.blend,
            "skeleton": None if sk is None else {**sk.noise._asdict(), "regression_mse": sk.regression_mse},
        },
        "table": report.metric_table(groups, TABLE),
        "table_i": report.table_i(tests),
    }
    return entries, trials, {"fig8_ioc_minus_distance.png": functools.partial(report.fig8_ioc_minus_distance, fig8)}


run = builders.recipe_run(_experiment, _BANNER)
RECIPE = register_module(
    __name__,
    **{
        **builders.INTENT_OR_HINDSIGHT_LOOP,
        "make_predictor": ioc_or_true_goal_predictor,
        "categorical": FrozenMap({"arbiter.method": builders.INTENT_OR_HINDSIGHT, "predictor.method": PREDICTORS}),
    },
)
