"""Paper 000, experiment 2: bimanual peg-in-hole (Fig. 7).

The pipeline of the reach with K = 4 and the left end-effector as the task frame; a fixed
assistance level for each value of ``[arbiter] alphas`` (one goal: the confidence switch with
threshold 0 is a fixed alpha), and "hindsight" (shared autonomy by hindsight optimisation, Javdani et
al., ``jaxtele.methods.hindsight``, toward the slot's goal position, which moves with the slot), all in one
compiled loop (``arbiter.method`` is categorical) on the same trials; the insertion-phase duration
per group, and paired t-intervals of every alpha's metrics against hindsight's.

The operator perturbation options of ``[task]`` (``PERTURBATION_OPTIONS``, read as ``cfg.task.<name>``; all off by
default, the defaults in the config schema ``SCHEMA``): wrist_aim_std / wrist_tremor_std [rad], wrist_tremor_time [s] (the operator
commands the peg's orientation, ``jaxtele.sim.orientation.WristNoise``); hand_drift_std [m],
hand_drift_time [s] (the left hand holding the slot drifts, ``HandDrift``); contacts (MJX
contacts between the peg and the slot: a misaligned peg jams). The TP-HSMM assistance corrects
the position only and leaves the orientation to the operator, as paper 000 did ("the learned
model assisted the operator in controlling the position of the right end-effector while the
orientation was controlled by the operator directly"; its conclusion leaves orientation
assistance to future work): the model is fitted on positions (d = 3), so it has no orientation
to give. The demonstrations are recorded on the task without these options (an expert's
demonstrations; the options model the test operator).

``setup["assist_target"]``: the distance between the assistance target at the goal (eq 28 with the
operator's input at the true goal) and the true goal, total and lateral (perpendicular to the slot's
axis), over the run's trials, beside the radial clearance of the scene (bore half-width minus peg
radius): an assistance whose target misses the hole by more than the clearance cannot insert
at alpha = 1.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np

from jaxtele.core import tphsmm
from jaxtele.engine import pipeline, report, results
from jaxtele.engine.registry import register_module
from jaxtele.engine.schema import Config
from jaxtele.recipes import builders
from jaxtele.recipes.schemas.peg_in_hole import SCHEMA
from jaxtele.sim import orientation, tasks, trial

__all__ = [
    "make_task",
    "groups",
    "run",
    "RECIPE",
    "SCHEMA",
    "PERTURBATION_OPTIONS",
    "fit",
    "radial_clearance",
    "assist_target_error",
]

PERTURBATION_OPTIONS = (
    "wrist_aim_std",
    "wrist_tremor_std",
    "wrist_tremor_time",
    "hand_drift_std",
    "hand_drift_time",
    "contacts",
)
"""The names of the operator perturbation options of ``[task]`` (reported in ``setup["options"]``)."""

TABLE = builders.metric_columns(
    "success",
    "phase_insertion",
    "completion_time",
    "path_length",
    labels={"success": "inserted", "phase_insertion": "insertion phase"},
)


def _base_task(cfg, **options):
    t = cfg.task
    return tasks.peg_in_hole(
        left_jitter=t.left_jitter,
        start_jitter=t.start_jitter,
        near_radius=t.near_radius,
        timeout=t.timeout,
        lateral_tolerance=t.lateral_tolerance,
        **options,
    )


def make_task(cfg: Config) -> tasks.Task:
    t = cfg.task
    wrist = hand = None
    if t.wrist_aim_std > 0 or t.wrist_tremor_std > 0:
        wrist = orientation.WristNoise(t.wrist_aim_std, t.wrist_tremor_std, t.wrist_tremor_time)
    if t.hand_drift_std > 0:
        hand = orientation.HandDrift(t.hand_drift_std, t.hand_drift_time)
    return _base_task(cfg, wrist=wrist, hand_drift=hand, contacts=bool(t.contacts))


def fit(key: jax.Array, demos_table: Any, model_table: Any, task: tasks.Task) -> tuple[tphsmm.TPHSMM, dict]:
    """``builders.fit_tphsmm`` on ``task`` without the perturbation options (the demonstrator's task)."""
    p = task.params
    plain = tasks.peg_in_hole(
        left_pos=p["left_pos"],
        left_jitter=p["left_jitter"],
        right_start=p["right_start"],
        start_jitter=p["start_jitter"],
        goal_depth=p["goal_depth"],
        insert_depth=p["insert_depth"],
        lateral_tolerance=p["lateral_tolerance"],
        axis_tolerance=p["axis_tolerance"],
        near_radius=p["near_radius"],
        hold_time=p["hold_time"],
        timeout=p["timeout"],
        start_ik_iters=task.start_ik_iters,
    )
    return builders.fit_tphsmm(key, demos_table, model_table, plain)


def radial_clearance() -> float:
    """m: the scene's bore half-width minus the peg's radius (scene_peg_in_hole.xml's geoms)."""
    mj = tasks.scene_info("peg_in_hole").mj_model
    peg, slot = mj.body("peg").id, mj.body("slot").id
    radius = [float(mj.geom_size[g, 0]) for g in range(mj.ngeom) if mj.geom_bodyid[g] == peg][0]
    # the side walls: boxes off the axis in x or y; the bore's half-width is their inner face
    inner = [
        abs(float(mj.geom_pos[g, i])) - float(mj.geom_size[g, i])
        for g in range(mj.ngeom)
        if mj.geom_bodyid[g] == slot
        for i in (0, 1)
        if abs(float(mj.geom_pos[g, i])) > 1e-9
    ]
    return min(inner) - radius


def assist_target_error(loop: trial.Loop, keys: jax.Array) -> dict:
    """The assistance target at the goal minus the true goal over the trials ``keys`` (E,): the
    assistant's target for the operator's input at the true goal. Returns {"total", "lateral",
    "axial"}: (E,) NumPy arrays [m] (lateral: perpendicular to the slot's axis; axial: along it)."""
    assistant = loop.make_assistant(loop, dict(loop.base))

    def one(key):
        s = loop.task.sample(jax.random.split(key)[0])  # the trial's scene (trial._one's split)
        goal = s.goals[0]
        e = assistant(s, goal, goal)[0] - goal
        a = s.extras["slot_axis"]
        along = e @ a
        return {"total": jax.numpy.linalg.norm(e), "lateral": jax.numpy.linalg.norm(e - along * a), "axial": along}

    return {k: np.asarray(v) for k, v in jax.jit(jax.vmap(one))(keys).items()}


def _describe(x) -> dict:
    return {
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "p90": float(np.percentile(x, 90)),
        "max": float(np.max(x)),
        "n": int(x.size),
    }


def groups(cfg: Config) -> dict:
    """{"alpha=0.1": values, ..., "hindsight": values}: one fixed assistance level per value of
    [arbiter] alphas, and hindsight optimisation."""
    return {
        **{
            f"alpha={a:g}": {"arbiter.method": "confidence_switch", "arbiter.alpha": a, "arbiter.threshold": 0.0}
            for a in cfg.arbiter.alphas
        },
        "hindsight": {"arbiter.method": "hindsight"},
    }


_BANNER = (
    "recording {cfg.demos.n_demos} demonstrations and fitting the TP-HSMM (K={cfg.model.n_states}, left "
    "end-effector frame) ..."
)


def _experiment(run: builders.RunContext) -> tuple[dict, dict, dict]:
    cfg = run.cfg
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, run.n_trials)
    summaries, trials, box = {}, {}, {}
    for g, m in builders.run_groups(loop, cfg, RECIPE.categorical, groups(cfg), keys, "peg-in-hole", run.progress):
        trials[g], summaries[g] = m, results.summarize(m)
        ins = m["phase_insertion"][np.asarray(m["phase_insertion_complete"])]
        box[g] = ins
        summaries[g]["insertion_variance"] = {
            "kind": "variance",
            "mean": float(np.var(ins, ddof=1)) if ins.size > 1 else 0.0,
            "n": int(ins.size),
        }
    s = loop.settings
    err = assist_target_error(loop, keys)
    setup = {
        "options": {name: getattr(cfg.task, name) for name in PERTURBATION_OPTIONS},
        "assist_target": {
            "radial_clearance": radial_clearance(),
            "lateral_tolerance": float(loop.task.params["lateral_tolerance"]),
            "error_total": _describe(err["total"]),
            "error_lateral": _describe(err["lateral"]),
            "error_axial": _describe(np.abs(err["axial"])),
            "lateral_beyond_clearance": float(np.mean(err["lateral"] > radial_clearance())),
        },
    }
    tests = [
        builders.paired(trials, g, "hindsight", k, "two-sided")
        for g in trials
        if g != "hindsight"
        for k in ("success", "completion_time", "path_length")
    ]
    entries = {
        "metrics": summaries,
        "tests": tests,
        "curves": {"insertion_phase": {g: v.tolist() for g, v in box.items()}},
        "model": {
            "n_states": int(cfg.model.n_states),
            "max_duration": int(s["max_duration"]),
            "demo_success": float(s["demo_success"]),
        },
        "table": report.metric_table(summaries, TABLE),
        "setup": setup,
    }
    return entries, trials, {"fig7_insertion_boxplot.png": functools.partial(report.fig7_insertion, box)}


run = builders.recipe_run(_experiment, _BANNER)
RECIPE = register_module(__name__, **builders.SWITCH_OR_HINDSIGHT_LOOP)
