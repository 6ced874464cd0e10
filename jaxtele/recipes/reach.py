"""Paper 000, experiment 1: reach one of several objects (Fig. 4, prediction accuracy).

Demonstrations of the noise-free operator, a TP-HSMM in the paper layout (K = 3, P = 1 object
frame), the paper-000 predictor (beta) and assistance (eq 22-28) with the confidence switch
(eq 21). Groups: "direct" (alpha = 0), "assisted" (the config's alpha) and "hindsight" (shared
autonomy by hindsight optimisation, Javdani et al., ``jaxtele.methods.hindsight``: its own MaxEnt belief over
the objects' positions, the field's standard baseline), all in one compiled loop (``arbiter.method``
is categorical) on the same trials; the recorded belief is the TP-HSMM predictor's in every group. The
three cases of Fig. 4 on one scene (straight to object 1, straight to object 2, a mind change);
the accuracy of the predicted object against the fraction of the trajectory observed.

Your own robot (``[robot]`` of the config): ``mjcf = "my_arm.xml"`` (relative to the config file)
with the arm's hinge ``joints`` (base to tip), their position ``actuators`` (default: named as the
joints), the end-effector ``ee_site``, ``home`` angles and ``vel_limit``; the reach then runs on
that robot (``user_task``: one arm, ``[task] n_objects`` virtual objects drawn in the box
``goal_low`` .. ``goal_high`` with a random yaw, the same success, phases and object frame as the
shipped reach; mocap bodies of the file, if any, are placed at the objects). The MJX physics runs
its IK (position only) and position servos; the kinematic physics only needs its home pose.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxtele.engine import pipeline, report, results
from jaxtele.engine.registry import register_module
from jaxtele.engine.schema import Config
from jaxtele.recipes import builders
from jaxtele.recipes.schemas.reach import SCHEMA
from jaxtele.sim import robots, tasks, trial

__all__ = ["make_task", "run", "RECIPE", "SCHEMA", "GROUPS", "robot_spec", "user_task", "fig4_cases"]

# the groups: value dicts over the config's base values (direct = no assistance)
GROUPS = {
    "direct": {"arbiter.method": "confidence_switch", "arbiter.alpha": 0.0},
    "assisted": {"arbiter.method": "confidence_switch"},
    "hindsight": {"arbiter.method": "hindsight"},
}


def robot_spec(cfg: Config) -> robots.RobotSpec:
    """The ``RobotSpec`` of a config's ``[robot]`` (one arm, explicit names)."""
    r = cfg.robot
    where = f"{cfg.source}: [robot]"
    if not r.joints:
        raise ValueError(f"{where} joints: expected the arm's hinge joints (names in {r.mjcf}), got none")
    J = len(r.joints)
    for key in ("home", "vel_limit"):
        v = getattr(r, key)
        if v and len(v) != J:
            raise ValueError(f"{where} {key}: expected {J} values (one per joint), got {len(v)}")
    if r.actuators and len(r.actuators) != J:
        raise ValueError(f"{where} actuators: expected {J} names (one per joint), got {len(r.actuators)}")
    if any(v <= 0 for v in r.vel_limit):
        raise ValueError(f"{where} vel_limit: expected values > 0")
    return robots.RobotSpec(
        name="user",
        arms=("arm",),
        joints=tuple(r.joints),
        vel_limit=tuple(r.vel_limit) or (3.0,) * J,
        home=(tuple(r.home) or (0.0,) * J,),
        joint_names=(tuple(r.joints),),
        actuator_names=(tuple(r.actuators or r.joints),),
        ee_sites=(r.ee_site,),
        base_sites=(r.base_site,),
    )


def user_task(cfg: Config, max_tries: int = 64) -> tasks.Task:
    """The reach on the config's own robot (see the module docstring)."""
    t, r = cfg.task, cfg.robot
    lo, hi = np.asarray(r.goal_low, np.float64), np.asarray(r.goal_high, np.float64)
    if np.any(lo > hi):
        raise ValueError(f"{cfg.source}: [robot] goal_low: expected <= goal_high per axis, got {lo} and {hi}")
    if not t.hold_time < t.timeout:
        raise ValueError(f"{cfg.source}: [task] hold_time: expected < timeout = {t.timeout}, got {t.hold_time}")
    scene = robots.register_user_scene(r.mjcf, robot_spec(cfg))
    return tasks.reach_task(
        scene,
        int(t.n_objects),
        (lo, hi),
        height=None,
        min_separation=float(t.min_separation),
        yaw_range=np.pi,
        success_radius=float(t.success_radius),
        near_radius=float(t.near_radius),
        hold_time=float(t.hold_time),
        timeout=float(t.timeout),
        arm=0,
        rot_weight=0.0,
        max_tries=max_tries,
        params=dict(goal_low=tuple(lo), goal_high=tuple(hi), robot=scene),
    )


def make_task(cfg: Config) -> tasks.Task:
    t = cfg.task
    if cfg.robot.mjcf:
        return user_task(cfg)
    return tasks.reach(
        t.n_objects,
        success_radius=t.success_radius,
        near_radius=t.near_radius,
        hold_time=t.hold_time,
        timeout=t.timeout,
        min_separation=t.min_separation,
    )


def fig4_cases(loop: trial.Loop, cfg: Config, k_case: jax.Array, batch_size: int = 3) -> dict:
    """The three Fig. 4 cases on one scene (sampled from k_case): records of (3, T). batch_size: the
    cases are padded to it (the main run's chunk, whose compiled loop they then reuse)."""
    sample = loop.task.sample(jax.random.split(k_case)[0])
    samples = jax.tree.map(lambda x: jnp.stack([x] * 3), sample)._replace(goal_index=jnp.array([0, 1, 0], jnp.int32))
    values = {"operator.change_prob": np.array([0.0, 0.0, cfg.arbiter.case_change_prob])}
    _, rec, _ = trial.run(
        loop,
        values,
        jnp.stack([k_case] * 3),
        batch_size=batch_size,
        multiple=batch_size,
        with_records=True,
        samples=samples,
    )
    return {
        "time": np.asarray(rec.time[0]),
        "probs": np.asarray(rec.probs),
        "confidence": np.asarray(rec.confidence),
        "alpha": np.asarray(rec.alpha),
        "true_goal": np.asarray(rec.true_goal),
        "labels": ["straight to object 1", "straight to object 2", "mind change (object 1 -> 2)"],
    }


_BANNER = "reach: TP-HSMM (K={cfg.model.n_states}, P=1 object frame, paper layout), {n_trials} trials per group"


def _experiment(run: builders.RunContext) -> tuple[dict, dict, dict]:
    cfg, n_trials = run.cfg, run.n_trials
    loop = pipeline.build(cfg)
    t_model = time.perf_counter() - run.t0
    _, k_case, _ = pipeline.seed_keys(cfg)
    cases = fig4_cases(loop, cfg, k_case, batch_size=min(cfg.batch_size, n_trials))

    fractions = np.asarray(cfg.analysis.fractions)
    dt = loop.control.dt

    def reduce(rec, samples, m):
        k_end = report.k_end(m, dt, loop.n_steps)
        return report.accuracy_curve(rec.probs, rec.true_goal, k_end, fractions), builders.trial_conditions(
            rec.true_goal, k_end
        )

    keys = pipeline.trial_keys(cfg, 0, n_trials)
    groups, trials, curves = {}, {}, {}
    for g, (m, (correct, conditions)) in builders.run_groups(
        loop, cfg, RECIPE.categorical, GROUPS, keys, "reach", run.progress, reduce
    ):
        trials[g], groups[g] = {**conditions, **m}, results.summarize(m)
        curves[f"accuracy_{g}"] = {
            "fractions": fractions.tolist(),
            "stats": [results.wilson_ci(int(c.sum()), c.size) for c in correct.T],
        }
    s = loop.settings
    tests = [
        builders.paired(trials, a, b, k, alt)
        for a, b, alt in (
            ("direct", "assisted", "greater"),
            ("direct", "hindsight", "greater"),
            ("assisted", "hindsight", "two-sided"),
        )
        for k in ("completion_time", "path_length")
    ]
    entries = {
        "metrics": groups,
        "tests": tests,
        "curves": {**curves, "fig4_cases": cases},
        "model": {
            "n_states": int(cfg.model.n_states),
            "max_duration": int(s["max_duration"]),
            "n_demos": int(s["n_demos"]),
            "demo_success": float(s["demo_success"]),
            "seconds": t_model,
        },
        "table": report.metric_table(groups, report.REACH_TABLE),
    }
    figures = {
        "fig4_cases.png": functools.partial(report.fig4_cases, cases, cfg.arbiter.threshold),
        "accuracy_vs_fraction.png": functools.partial(report.accuracy_figure, curves),
    }
    return entries, trials, figures


run = builders.recipe_run(_experiment, _BANNER)
RECIPE = register_module(__name__, fit=builders.fit_tphsmm, key_split=3, **builders.SWITCH_OR_HINDSIGHT_LOOP)
