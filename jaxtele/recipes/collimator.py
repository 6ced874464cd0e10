"""Paper 002: shared control of the end-effector orientation on the collimator task (Fig. 6, Table II).

The pipeline: demonstrations of cap removal and replacement by the noise-free operator at the
training location P0 (``jaxtele.sim.collimator``: the operator without perception, motor or device
noise, speed and via-point variability kept, orientation held to ``[task] demo_std``), recorded
in the collimator frame; the poses within ``[model] keep_radius`` of the cap fitted by a Riemannian
GMM on R^3 x S^3 (``jaxtele.core.manifold.fit_gmm``, ``[model] n_components`` skill Gaussians, the paper's
one by default) and the variant Gaussian N(origin, 10 I_6) added with equal priors
(``shared_control.add_variant``) at the collimator base's origin with the tool-down orientation g
(the frame's own identity orientation would be a tool pointing up: 180 deg from every demonstrated
orientation, on the cut locus of S^3, where Log has no direction and the wide Gaussian pulls the
product of SSC and the GMR mean in erratic directions). The assistance is P(q | x) at the slave's
position.

Conditions (``[arbiter]``): MAN, HSC (R_H = diag(r_h_x, r_h_y, r_h_z), the paper's diag(75, 75,
150)), SSC (Sigma_H = diag(sigma_h_x, sigma_h_y, sigma_h_z), the paper's diag(0.5, 0.5, 0.001)), at
every location of ``[task] locations`` (P1, P2), all on the SAME trials (the same keys: the same
operator noise and perception draws for every condition and location). Per trial the phase
durations GRASPING / REMOVAL / REPLACING (the 0.08 m zone), success, the operator's retries
(grasp failures, lift jams, seat jams, lock failures) and, for HSC, the fighting metrics.

Outputs: ``fig6_phase_durations.png`` (as in paper 002, Fig. 6: the phase durations per condition and
location), ``table_ii`` (paired two-sided t-tests, scipy ``ttest_rel``, MAN against HSC and SSC per
phase and location, on the trials where both completed the phase, beside the paper's p-values), the
fighting table (Table III's question B: ``fight_impulse`` / ``fight_work`` of HSC), the metric table
per group, each phase's duration in it twice, labelled: the censored mean (an unfinished phase counted
to the end of the trial, ``phase_<name>``) and the mean over the trials that completed it
(``phase_<name>_completed``, ``phase_summaries``), with the share that completed it. Physics: the
kinematic pose plant (the module docstring of ``jaxtele.sim.collimator``); ``physics`` "auto"
resolves to it here on any machine.

``[arbiter] method`` (man / hsc / ssc) is the condition of ``jaxtele sweep`` and ``jaxtele tune``;
``[task] location`` their location. The traced parameters are R_H and Sigma_H (``arbiter.r_h_*``,
``arbiter.sigma_h_*``), the operator's ``operator.*`` and the unsourced task values of
``jaxtele.sim.collimator.TRACED_POSE`` (``task.tilt_std``, the pins' tolerances, the wrist and the
master; ``OUR_VALUES`` holds their sensitivity ranges, ``jaxtele sensitivity collimator``'s default
besides the operator's). Tuning (``jaxtele tune collimator``) runs
on the soft completion time of ``jaxtele.sim.collimator.soft_completion_time`` (the operator's
checked decisions as sigmoids of their margins; the loop's events stay latched) and differentiates
R_H and Sigma_H only; ``[arbiter] method`` decides which of them act.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from scipy import stats

from jaxtele.core import manifold
from jaxtele.core.static import FrozenMap
from jaxtele.engine import pipeline, report, results
from jaxtele.engine.registry import register_module
from jaxtele.engine.schema import Config
from jaxtele.methods import shared_control
from jaxtele.recipes import builders
from jaxtele.recipes.schemas.collimator import SCHEMA
from jaxtele.sim import collimator, operators, tasks, trial

__all__ = [
    "make_task",
    "fit",
    "groups",
    "run",
    "RECIPE",
    "SCHEMA",
    "OUR_VALUES",
    "PAPER_TABLE_II",
    "PHASES",
    "demonstrations",
    "pose_params",
    "phase_summaries",
    "TABLE",
    "table_ii",
    "table_ii_markdown",
    "fig6",
]

PHASES = ("grasping", "removal", "replacing")
PAPER_TABLE_II = {
    ("MAN", "HSC"): {"grasping": (0.62, 0.21), "removal": (0.47, 0.16), "replacing": (0.69, 0.24)},
    ("MAN", "SSC"): {"grasping": (0.06, 0.25), "removal": (0.64, 0.40), "replacing": (0.63, 0.75)},
}
"""Paper 002 Table II: paired t-test p-values (P1, P2) of the phase durations, MAN against HSC / SSC."""

CONDITIONS = {"MAN": 0.0, "HSC": 1.0, "SSC": 2.0}
CENSORED = "censored mean: an unfinished phase counted to the end of the trial"
COMPLETED = "mean over the trials that completed it"
TABLE = builders.metric_columns(
    "success",
    *(f"phase_{p}{end}" for p in PHASES for end in ("_complete", "", "_completed")),
    "completion_time",
    "grasp_failures",
    "lift_jams",
    "seat_jams",
    "lock_failures",
    "mean_alpha",
    "fight_impulse",
    "fight_work",
    "assist_impulse",
    labels={
        "success": "completed",
        **{
            f"phase_{p}{end}": f"{p}{label}"
            for p in PHASES
            for end, label in (
                ("_complete", ": trials that completed it"),
                ("", f", {CENSORED}"),
                ("_completed", f", {COMPLETED}"),
            )
        },
        "fight_impulse": "HSC: |u_A| against the operator",
        "fight_work": "HSC: work against u_A",
        "assist_impulse": "HSC: |u_A| total",
    },
    units={
        **{f"phase_{p}{end}": "s" for p in PHASES for end in ("", "_completed")},
        "fight_impulse": "N m s",
        "fight_work": "J",
        "assist_impulse": "N m s",
    },
)


def phase_summaries(m: dict) -> dict:
    """{f"phase_{p}_completed": mean [95 % CI]} of one group's trials m {metric: (N,)}: each phase's
    duration over the trials that completed it (absent where none did). ``phase_{p}`` itself
    (``jaxtele.sim.metrics``) is censored: an unfinished phase counts up to the end of the trial."""
    out = {}
    for p in PHASES:
        done = np.asarray(m[f"phase_{p}_complete"], bool)
        if done.any():
            out[f"phase_{p}_completed"] = results.mean_ci(np.asarray(m[f"phase_{p}"], float)[done])
    return out


def pose_params(task_table: Any) -> collimator.PoseParams:
    """``PoseParams`` of a config's ``[task]`` (every field is a key of it)."""
    return collimator.PoseParams(**{f: getattr(task_table, f) for f in collimator.PoseParams._fields})


def make_task(cfg: Config) -> tasks.Task:
    t = cfg.task
    return collimator.collimator(
        t.location, timeout=t.timeout, location_jitter=t.location_jitter, zone_radius=t.zone_radius, pose=pose_params(t)
    )


def _demo_loop(task, n_steps):
    """The demonstrator's loop: the noise-free operator on an ideal device, MAN, at P0."""
    base = {
        "arbiter.method": 0.0,
        **{f"arbiter.{k}": 1.0 for k in ("sigma_h_x", "sigma_h_y", "sigma_h_z", "r_h_x", "r_h_y", "r_h_z")},
    }
    base.update(trial.parameter_defaults(operators.noise_free(operators.OperatorParams()), operators.ideal_device()))
    dtype = np.float32
    variant = manifold.GMM(
        np.ones((1,), dtype), np.asarray(shared_control.identity_pose(), dtype)[None], 10 * np.eye(6, dtype=dtype)[None]
    )
    return trial.Loop(
        task=task,
        physics="kinematic",
        n_steps=n_steps,
        control=trial.ControlParams(),
        base=FrozenMap(base),
        model=variant,
        build=collimator.collimator_loop,
    )


def demonstrations(
    key: jax.Array, task: tasks.Task, n_demos: int, *, keep_radius: float, stride: int
) -> tuple[np.ndarray, np.ndarray]:
    """Demonstrations at P0 by the noise-free operator (module docstring): (poses (N, 7) in the
    collimator frame within keep_radius of the cap, every stride-th step of the completed part of
    each demonstration; success (n_demos,) bool)."""
    pp = collimator.PoseParams(*task.params["pose"])._replace(rot_motor_noise=0.0)
    pp = pp._replace(tilt_std=pp.demo_std, yaw_std=pp.demo_std)
    p0 = collimator.collimator(
        "P0", timeout=task.params["timeout"], zone_radius=task.params["zone_radius"], park=task.params["park"], pose=pp
    )
    loop = _demo_loop(p0, max(1, int(round(p0.timeout / trial.ControlParams().dt))))
    m, rec, smp = trial.run(loop, {}, trial.trial_keys(key, 0, n_demos), batch_size=n_demos, with_records=True)
    k_end = report.k_end(m, trial.ControlParams().dt, loop.n_steps)
    poses = []
    for i in range(n_demos):
        if not m["success"][i]:
            continue
        ee, q = rec.trial.ee[i, : k_end[i] + 1 : stride], rec.quat[i, : k_end[i] + 1 : stride]
        near = np.linalg.norm(ee - smp.goals[i, 0], axis=-1) <= keep_radius
        poses.append(
            np.asarray(
                collimator.frame_poses(smp.extras["frame_pos"][i], smp.extras["frame_quat"][i], ee[near], q[near])
            )
        )
    x = np.concatenate(poses) if poses else np.zeros((0, 7), np.float32)
    return x.astype(np.float32), np.asarray(m["success"])


def fit(key: jax.Array, demos_table: Any, model_table: Any, task: tasks.Task) -> tuple[manifold.GMM, dict]:
    """Demonstrations (``demonstrations``) and the task GMM with the variant. Returns (GMM, settings)."""
    if getattr(demos_table, "path", ""):
        raise ValueError(
            "[demos] path: the collimator records its own demonstrations (pose demonstrations are not "
            "in the jaxtele.demos/1 schema)"
        )
    t0 = time.perf_counter()
    k_demo, k_fit = jax.random.split(key)
    builders.say(f"recording {demos_table.n_demos} demonstrations at P0 (kinematic pose plant) ...")
    x, success = demonstrations(
        k_demo, task, demos_table.n_demos, keep_radius=model_table.keep_radius, stride=model_table.stride
    )
    if x.shape[0] < 10 * model_table.n_components:
        raise ValueError(
            f"demonstrations: only {x.shape[0]} poses near the cap from {int(success.sum())} completed "
            f"demonstrations; expected at least {10 * model_table.n_components}"
        )
    builders.say(
        f"  {int(success.sum())} / {success.size} completed, {x.shape[0]} poses; fitting the GMM on R3 x S3 "
        f"(K = {model_table.n_components} + the variant) ..."
    )
    gmm, curve, used = manifold.fit_gmm(
        k_fit,
        manifold.R3S3,
        x,
        model_table.n_components,
        model_table.n_iter,
        n_restarts=model_table.n_restarts,
        reg=model_table.reg,
    )
    origin = np.r_[np.zeros(3), np.asarray(collimator.GRASP_QUAT)].astype(np.float32)
    model = shared_control.add_variant(
        gmm, origin=origin, cov=model_table.variant_cov, weight=model_table.variant_weight
    )
    model = manifold.GMM(*(np.asarray(a, np.float32) for a in model))
    return model, {
        "n_demos": int(success.size),
        "demo_success": float(np.mean(success)),
        "n_points": int(x.shape[0]),
        "em_iterations": int(used),
        "loglik": float(np.asarray(curve)[-1]),
        "seconds": time.perf_counter() - t0,
    }


def groups(cfg: Config) -> dict:
    """{"MAN": values, "HSC": values, "SSC": values}: the three conditions (the config's Sigma_H, R_H)."""
    return {name: {"arbiter.method": v} for name, v in CONDITIONS.items()}


def table_ii(trials: dict, locations: Sequence[str]) -> dict:
    """{f"{a} != {b}": {phase: {location: {p, t, n, mean_diff}}}}: paired two-sided t-tests of the
    phase durations, MAN against HSC / SSC, on the trials where both completed the phase."""
    out = {}
    for other in ("HSC", "SSC"):
        row = {}
        for phase in PHASES:
            cell = {}
            for loc in locations:
                a, b = trials[f"{loc}/MAN"], trials[f"{loc}/{other}"]
                both = np.asarray(a[f"phase_{phase}_complete"]) & np.asarray(b[f"phase_{phase}_complete"])
                x, y = np.asarray(a[f"phase_{phase}"], float)[both], np.asarray(b[f"phase_{phase}"], float)[both]
                if x.size < 2:
                    cell[loc] = {"p": float("nan"), "t": float("nan"), "n": int(x.size), "mean_diff": float("nan")}
                    continue
                r = stats.ttest_rel(x, y)
                cell[loc] = {
                    "p": float(r.pvalue),
                    "t": float(r.statistic),
                    "n": int(x.size),
                    "mean_diff": float(np.mean(y - x)),
                }
            row[phase] = cell
        out[f"MAN != {other}"] = row
    return out


def table_ii_markdown(t2: dict, locations: Sequence[str]) -> str:
    lines = ["| test | " + " | ".join(PHASES) + " |", "| --- |" + " --- |" * len(PHASES)]
    for name, row in t2.items():
        cells = []
        for phase in PHASES:
            ours = ", ".join(
                "n/a" if np.isnan(row[phase][loc]["p"]) else f"{row[phase][loc]['p']:.2g}" for loc in locations
            )
            diff = ", ".join(
                "n/a" if np.isnan(row[phase][loc]["mean_diff"]) else f"{row[phase][loc]['mean_diff']:+.2f} s"
                for loc in locations
            )
            paper = PAPER_TABLE_II[("MAN", name.split()[-1])][phase]
            cells.append(f"p = {ours} (paper {paper[0]:.2f}, {paper[1]:.2f}); diff {diff}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fig6(trials: dict, locations: Sequence[str], path: str | os.PathLike) -> None:
    """The durations of the completed phases per condition and location (as in paper 002, Fig. 6)."""
    plt = report.pyplot()
    fig, axes = plt.subplots(1, len(PHASES), figsize=(12, 4), sharey=False)
    for ax, phase in zip(np.atleast_1d(axes), PHASES):
        data, labels = [], []
        for loc in locations:
            for c in CONDITIONS:
                m = trials[f"{loc}/{c}"]
                v = np.asarray(m[f"phase_{phase}"], float)[np.asarray(m[f"phase_{phase}_complete"])]
                data.append(v if v.size else np.zeros(1))
                labels.append(f"{loc}\n{c}")
        ax.boxplot(data, showmeans=True, showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.set_title(phase.upper())
        ax.set_ylabel("duration [s]")
    fig.suptitle("Phase durations (simulated operators, same trials per condition; as in paper 002, Fig. 6)")
    report.save(
        fig,
        path,
        caption=f"Trials that completed the phase; {report.BOX_MARKS} (trials beyond it not drawn). "
        + ", ".join(report.group_label(c) for c in CONDITIONS)
        + ".",
    )


_BANNER = (
    "collimator: {cfg.demos.n_demos} demonstrations at P0, the GMM on R3 x S3, MAN / HSC / SSC at the locations "
    "{cfg.task.locations} (kinematic pose plant)"
)


def _experiment(run: builders.RunContext) -> tuple[dict, dict, dict]:
    cfg = run.cfg
    locations = tuple(cfg.task.locations)
    if not locations or any(loc not in collimator.LOCATIONS for loc in locations):
        raise ValueError(
            f"{cfg.source}: [task] locations: expected a non-empty list of {collimator.LOCATIONS}, "
            f"got {list(locations)}"
        )
    keys = pipeline.trial_keys(cfg, 0, run.n_trials)
    trials, summaries, settings = {}, {}, {}
    for loc in locations:
        loop = pipeline.build(cfg.replace(**{"task.location": loc}))
        settings = dict(loop.settings)
        for name, values in groups(cfg).items():
            g = f"{loc}/{name}"
            m = trial.run(
                loop, values, keys, batch_size=cfg.batch_size, progress=f"collimator {g}" if run.progress else None
            )
            m = {k: v for k, v in m.items() if k != "cost"}
            trials[g], summaries[g] = m, {**results.summarize(m), **phase_summaries(m)}
    t2 = table_ii(trials, locations)
    fighting = {
        loc: {k: summaries[f"{loc}/HSC"][k] for k in ("fight_impulse", "fight_work", "assist_impulse")}
        for loc in locations
    }
    entries = {
        "metrics": summaries,
        "tests": [],
        "table": report.metric_table(summaries, TABLE),
        "table_ii": t2,
        "table_ii_markdown": table_ii_markdown(t2, locations),
        "paper_table_ii": {
            f"MAN != {b}": {p: list(v) for p, v in row.items()} for (_, b), row in PAPER_TABLE_II.items()
        },
        "fighting": fighting,
        "model": {k: v for k, v in settings.items() if k != "experiment"},
        "conditions": {
            "sigma_h": [cfg.arbiter.sigma_h_x, cfg.arbiter.sigma_h_y, cfg.arbiter.sigma_h_z],
            "r_h": [cfg.arbiter.r_h_x, cfg.arbiter.r_h_y, cfg.arbiter.r_h_z],
        },
    }
    return entries, trials, {"fig6_phase_durations.png": functools.partial(fig6, trials, locations)}


run = builders.recipe_run(_experiment, _BANNER, physics="kinematic")

OUR_VALUES = FrozenMap(
    {
        # the unsourced values Table II's comparison rests on (jaxtele.sim.collimator's docstring), each
        # from half to twice its value unless a bound says otherwise, and why
        "task.tilt_std": (0.015, 0.06),  # rad, per-look tilt error: 0.9-3.4 deg, an occluded view
        "task.yaw_std": (0.015, 0.06),  # rad, as tilt_std
        "task.grasp_pos_tol": (0.005, 0.02),  # m, the BH8 hand's capture of the handle
        "task.grasp_rot_tol": (0.044, 0.175),  # rad, 2.5-10 deg
        "task.pin_tilt_tol": (0.035, 0.14),  # rad, the cap's play on its pins: 2-8 deg
        "task.pin_xy_tol": (0.003, 0.012),  # m
        "task.yaw_tol": (0.0175, 0.07),  # rad, 1-4 deg
        "task.lock_tol": (0.0175, 0.07),  # rad, 1-4 deg
        "task.wrist_stiffness": (0.5, 2.0),  # N m/rad: the 0.5-1.5 of relaxed wrists, a grip stiffens it
        "task.wrist_damping": (0.025, 0.1),  # N m s/rad
        "task.interface_inertia": (0.025, 0.1),  # kg m^2, the master's wrist with the haptic ball
        "task.interface_damping": (0.25, 1.0),  # N m s/rad
        "task.hsc_yield": (0.0, 1.0),  # the whole [0, 1]: no data on how much of the force they accept
    }
)
"""{parameter: (low, high)}: the collimator's values marked ours with their sensitivity ranges."""


# no goal predictor, arbiter or position assistant: the loop is the collimator's own (build_loop), its
# conditions [arbiter] method / sigma_h_* / r_h_*
RECIPE = register_module(
    __name__,
    categorical=FrozenMap({"arbiter.method": collimator.METHODS}),
    build_loop=collimator.collimator_loop,
    traced=tuple(f"task.{f}" for f in collimator.TRACED_POSE),
    physics=("kinematic",),
)
