"""One benchmark for every goal predictor: the same trajectories, the same scores.

Data sets (``make_datasets``), each split BY DEMONSTRATION into three disjoint parts: ``fit``
(the demonstrations the models learn from), ``tune`` (trials made from other demonstrations, on
which every predictor's free parameters are chosen by a small grid) and ``test`` (trials made
from the remaining demonstrations, never seen by a fit or a grid):

- ``pbdlib_reach``: the 9 mouse-drawn 2-D reaches jaxtele ships, with their two task frames
  (start, target). Each test / tune demonstration is turned into G trials by rotating its whole
  scene (trajectory and both frames) about its start by G angles; the G rotated targets are the
  candidate goals, so every candidate is at the same distance from the start and the distance rule
  cannot tell them apart before the motion does.
- ``letters``: pbdlib's handwritten letters (several letters, one model per letter), each
  demonstration moved rigidly onto G goals on a circle around a common start (rotated about its
  end point, then translated so every copy starts at the same point, which is the same as a
  rotation about the start): curved paths whose early heading does not point at the goal.
- ``operator_vr`` / ``operator_camera``: reaches of the simulated operator of ``jaxtele.sim``
  (minimum-jerk plan with a via-point bend, Fitts-law durations that vary per trial, visual
  correction, tremor) seen through the VR controller (1 mm noise) or the depth camera (2 cm noise,
  dropouts, a per-trial offset) in 3-D, with the robot following the command exactly (no plant).
  Goals on an arc; the fit and tune reaches go to one set of goals from one set of starts, the test
  reaches to goals and from starts never seen in training (held-out goals and starts).

Scores (``evaluate``): for every trial and fraction f of its length observed (``FRACTIONS``), the
most likely goal's accuracy and the log-loss -log P(true goal) (probabilities floored at 1e-6),
with Wilson 95 % intervals for accuracies and t intervals for log-losses, and the time to a stable
correct prediction (the first fraction from which the most likely goal stays the true one to the
end; 1.0 for a trial that ends wrong). Margins between two predictors are paired (the same
trials): the mean difference of per-trial correctness with its 95 % t interval.

Run it: ``python -m jaxtele.studies.predictor_bench [--quick] [--out experiments/results]``; ``--predictors NAME ...``
runs only those (and the simple rules), ``--merge DIR`` keeps an earlier run's results for the others
(same data sets and splits; the simple rules must come out equal).
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from scipy import stats

from jaxtele.core import tphsmm
from jaxtele.core.static import FrozenMap
from jaxtele.core.tphsmm import Frames
from jaxtele.engine import datasets
from jaxtele.engine.results import wilson_ci
from jaxtele.methods import goals, hindsight, intent, ioc, predictors
from jaxtele.recipes import handrail as handrail_recipe
from jaxtele.sim import handrail, position_loop, trial
from jaxtele.sim import operators as ops
from jaxtele.sim.closed_loop import ClosedLoop
from jaxtele.sim.plants import PLANTS

__all__ = [
    "FRACTIONS",
    "Demos",
    "Trials",
    "Dataset",
    "PredictorSpec",
    "start_goal_frames",
    "rotate_scene",
    "rotation_2d",
    "trials_by_rotation",
    "pbdlib_reach",
    "letters",
    "operator_reaches",
    "OperatorReach",
    "operator_reach_loop",
    "operator_dataset",
    "make_datasets",
    "duration_grid",
    "reach_scale",
    "make_specs",
    "fit_spec",
    "beliefs",
    "run_spec",
    "run_dataset",
    "summary",
    "margins",
    "paired_margin",
    "tuning_score",
    "prefix_index",
    "scores",
    "stable_correct_fraction",
    "main",
]

FRACTIONS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


class Demos(NamedTuple):
    """positions (N, T, D) padded after lengths (N,) with the last sample; goals (N, D); frames
    Frames(A (N, P, D, D), b (N, P, D))."""

    positions: np.ndarray
    lengths: np.ndarray
    goals: np.ndarray
    frames: Frames


class Trials(NamedTuple):
    """paths (M, T, D) padded after lengths (M,); goals (M, G, D) candidates; truth (M,) the index
    of the true goal; frames Frames(A (M, G, P, D, D), b (M, G, P, D)) per candidate; source (M,)
    the demonstration (or trial) a path comes from."""

    paths: np.ndarray
    lengths: np.ndarray
    goals: np.ndarray
    truth: np.ndarray
    frames: Frames
    source: np.ndarray


class Dataset(NamedTuple):
    name: str
    dt: float
    fit: Demos
    tune: Trials
    test: Trials
    split: str
    group: np.ndarray | None = None  # (M,) per-test-trial model index (letters: which letter)
    fit_group: np.ndarray | None = None
    tune_group: np.ndarray | None = None
    fit_poses: np.ndarray | None = None  # (N, T, 6) handrail: the fit reaches' 6-D poses (fit has positions)
    fit_labels: np.ndarray | None = None  # (N,) handrail: the rail each fit reach went to
    fit_objects: np.ndarray | None = None  # (G, 6) handrail: the rails' poses in the fit reaches' layout


# ----------------------------------------------------------------------------- geometry


def rotation_2d(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _axis_rotation(direction):
    """(D, D) rotation taking the first axis to direction (D,) (2-D: the rotation by its angle)."""
    d = np.asarray(direction, np.float64)
    if d.shape[0] == 2:
        return rotation_2d(math.atan2(d[1], d[0]))
    e1 = np.zeros_like(d)
    e1[0] = 1.0
    return np.asarray(predictors.plane_rotation(jnp.asarray(e1), jnp.asarray(d)))


def start_goal_frames(start: ArrayLike, goal: ArrayLike) -> Frames:
    """Two task frames, at start and at goal, both with their first axis along goal - start:
    Frames(A (2, D, D), b (2, D))."""
    R = _axis_rotation(np.asarray(goal) - np.asarray(start))
    return Frames(np.stack([R, R]), np.stack([np.asarray(start), np.asarray(goal)]))


def rotate_scene(x: ArrayLike, center: ArrayLike, R: ArrayLike) -> np.ndarray:
    """Points x (..., D) rotated by R (D, D) about center (D,)."""
    return center + (x - center) @ R.T


def _pad(paths):
    lengths = np.array([len(p) for p in paths], np.int32)
    t = int(lengths.max())
    out = np.stack([np.pad(p, ((0, t - len(p)), (0, 0)), mode="edge") for p in paths])
    return out, lengths


def trials_by_rotation(
    paths: Sequence[np.ndarray],
    frames: Sequence[Frames],
    goal_of: Sequence[int],
    angles: Sequence[float],
    source: Sequence[int],
) -> Trials:
    """G trials per demonstration: its scene rotated about its start by each angle (2-D)."""
    out_p, out_g, out_t, out_A, out_b, out_s = [], [], [], [], [], []
    G = len(angles)
    for path, fr, g, s in zip(paths, frames, goal_of, source):
        S = path[0]
        Rs = [rotation_2d(a) for a in angles]
        cand = np.stack([rotate_scene(g, S, R) for R in Rs])
        A = np.stack([np.einsum("ij,pjk->pik", R, fr.A) for R in Rs])
        b = np.stack([rotate_scene(fr.b, S, R) for R in Rs])
        for k in range(G):
            out_p.append(rotate_scene(path, S, Rs[k]))
            out_g.append(cand), out_t.append(k), out_A.append(A), out_b.append(b), out_s.append(s)
    p, lengths = _pad(out_p)
    return Trials(
        p,
        lengths,
        np.stack(out_g),
        np.array(out_t, np.int32),
        Frames(np.stack(out_A), np.stack(out_b)),
        np.array(out_s, np.int32),
    )


# ----------------------------------------------------------------------------- data sets

PBDLIB_FOLDS = (((2, 5, 8), (4, 7)), ((0, 3, 6), (2, 8)), ((1, 4, 7), (0, 6)))


def pbdlib_reach(
    n_goals: int = 5, spread_deg: float = 120.0, test: Sequence[int] = (2, 5, 8), tune: Sequence[int] = (4, 7)
) -> Dataset:
    """The shipped pbdlib reaches; fit on the demonstrations not in test / tune (``PBDLIB_FOLDS``:
    three folds whose test sets cover all nine demonstrations once)."""
    data = datasets.load_reach()
    n = len(data.lengths)
    fit_ids = [i for i in range(n) if i not in test and i not in tune]
    paths = [data.demos[i, : data.lengths[i]] for i in range(n)]
    frames = [Frames(data.frames.A[i], data.frames.b[i]) for i in range(n)]
    goal_of = [data.frames.b[i, 1] for i in range(n)]
    angles = np.deg2rad(np.linspace(-spread_deg / 2, spread_deg / 2, n_goals))

    def trials(ids):
        return trials_by_rotation(
            [paths[i] for i in ids], [frames[i] for i in ids], [goal_of[i] for i in ids], angles, ids
        )

    fit = Demos(
        data.demos[fit_ids],
        data.lengths[fit_ids],
        data.frames.b[fit_ids, 1],
        Frames(data.frames.A[fit_ids], data.frames.b[fit_ids]),
    )
    split = (
        f"fit on demonstrations {fit_ids}, tune on {list(tune)}, test on {list(test)} "
        f"(of 0..{n - 1}); {n_goals} candidate goals = the scene rotated about the start by "
        f"{np.round(np.rad2deg(angles)).astype(int).tolist()} deg"
    )
    return Dataset("pbdlib_reach", 1.0, fit, trials(tune), trials(test), split)


def letters(
    chars: str = "CJSUW",
    n_samples: int = 60,
    n_goals: int = 5,
    spread_deg: float = 120.0,
    n_test: int = 4,
    n_tune: int = 3,
) -> Dataset:
    """pbdlib letters moved onto n_goals goals from a common start (module docstring). Per letter:
    the last n_test demonstrations test, the n_tune before them tune, the rest fit."""
    data = datasets.load_letters(chars, n_samples=n_samples)
    angles = np.deg2rad(np.linspace(-spread_deg / 2, spread_deg / 2, n_goals))
    fit_p, fit_g, fit_f, fit_grp = [], [], [], []
    tune_t, test_t, tune_grp, test_grp = [], [], [], []
    counts = []
    for li, c in enumerate(chars):
        x = data[c]
        n = len(x)
        ids_test = list(range(n - n_test, n))
        ids_tune = list(range(n - n_test - n_tune, n - n_test))
        ids_fit = list(range(0, n - n_test - n_tune))
        counts.append((c, len(ids_fit), n_tune, n_test))
        # Every demonstration starts at the origin, its end on the first axis' side it has.
        moved = []
        for d in x:
            R = rotation_2d(-math.atan2(*(d[-1] - d[0])[::-1]))
            moved.append(rotate_scene(d, d[0], R) - d[0])
        for i in ids_fit:
            fit_p.append(moved[i]), fit_g.append(moved[i][-1])
            fit_f.append(start_goal_frames(moved[i][0], moved[i][-1])), fit_grp.append(li)

        def trials(ids):
            fr = [start_goal_frames(moved[i][0], moved[i][-1]) for i in ids]
            return trials_by_rotation(
                [moved[i] for i in ids], fr, [moved[i][-1] for i in ids], angles, [li * 100 + i for i in ids]
            )

        tune_t.append(trials(ids_tune))
        tune_grp += [li] * (n_tune * n_goals)
        test_t.append(trials(ids_test))
        test_grp += [li] * (n_test * n_goals)
    fit = Demos(
        np.stack(fit_p),
        np.full(len(fit_p), n_samples, np.int32),
        np.stack(fit_g),
        Frames(np.stack([f.A for f in fit_f]), np.stack([f.b for f in fit_f])),
    )
    cat = lambda ts: Trials(
        *[
            np.concatenate([getattr(t, k) for t in ts])
            if k != "frames"
            else Frames(np.concatenate([t.frames.A for t in ts]), np.concatenate([t.frames.b for t in ts]))
            for k in Trials._fields
        ]
    )
    split = (
        "per letter (fit / tune / test demonstrations): "
        + ", ".join(f"{c} {a}/{b}/{t}" for c, a, b, t in counts)
        + f"; {n_samples} samples each; {n_goals} goals on a circle around the start, "
        f"{np.round(np.rad2deg(angles)).astype(int).tolist()} deg from the demonstration's own direction"
    )
    return Dataset(
        "letters", 1.0, fit, cat(tune_t), cat(test_t), split, np.array(test_grp), np.array(fit_grp), np.array(tune_grp)
    )


def _arc_goals(center, radius, angles_deg, height):
    a = np.deg2rad(np.asarray(angles_deg))
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), np.full_like(a, height)], axis=-1)


class OperatorReach(NamedTuple):
    """One reach of ``operator_reaches``: ee_start = hold_pos (1, 3) the start, arm () 0, goals (G, 3),
    goal_index () int32 (the fields the position loop's stages and the exact plant read)."""

    ee_start: jax.Array
    hold_pos: jax.Array
    arm: jax.Array
    goals: jax.Array
    goal_index: jax.Array


def operator_reach_loop(
    loop: trial.Loop, sample: OperatorReach, values: Mapping[str, jax.Array], soft: trial.Soft | None
) -> ClosedLoop:
    """The closed loop of ``operator_reaches`` (a ``Loop.build``): the operator's reach on the plant
    ``PLANTS[loop.physics]`` without assistance, the position loop's stages (observe -> plan ->
    operate -> direct -> hold -> actuate). The record per step: ``command`` (3,) the device output,
    ``plan`` (2,) the onset and end [s] of the operator's planned movement before the step; metrics:
    completion_time (the first plan's end), path_length (of the commands), plan_start, plan_end."""
    op_params, device = position_loop.operator_values(values)
    dtype = jnp.result_type(sample.goals.dtype, float)
    dt = jnp.asarray(loop.control.dt, dtype)
    plant = PLANTS[loop.physics](loop.task, sample, loop.control, dtype)

    def plan(carry, x):
        op = carry.operator
        return carry, {**x, "plan": jnp.stack([op.seg_t0, op.seg_t0 + op.seg_T]).astype(dtype)}

    def record(carry, x):
        return carry, {**x, "record": {"command": x["operator_cmd"], "plan": x["plan"]}}

    stages = [
        position_loop.observe(plant, 0, dtype),
        plan,
        position_loop.operate(loop.operator),
        position_loop.direct(dtype),
        position_loop.hold(sample, dtype),
        position_loop.actuate(plant),
        record,
    ]

    def init(key):
        start = sample.ee_start[0].astype(dtype)
        return position_loop.PositionCarry(
            plant.state,
            loop.operator.init(key, op_params, device, start, sample.goals, sample.goal_index, dt),
            None,
            None,
        )

    def metrics(rec):
        p0, p1 = rec["plan"][0, 0], rec["plan"][0, 1]
        length = jnp.sum(jnp.linalg.norm(jnp.diff(rec["command"], axis=0), axis=-1))
        return {"completion_time": p1, "path_length": length, "plan_start": p0, "plan_end": p1}

    return ClosedLoop(init, position_loop.chain(stages, dt), metrics)


def operator_reaches(
    key: jax.Array,
    starts: ArrayLike,
    goals: ArrayLike,
    goal_index: ArrayLike,
    device: ops.DeviceParams,
    dt: float = 0.02,
    duration: float = 2.5,
    params: ops.OperatorParams | None = None,
) -> list[np.ndarray]:
    """Reaches of the simulated operator (``jaxtele.sim.operators.human``) with the robot following
    the command exactly: starts (n, 3), goals (n, G, 3), goal_index (n,). One compiled run for all,
    through the trial driver (``operator_reach_loop`` on the ``"point.exact"`` plant; reach i is
    trial i of the stream of key, ``trial.trial_keys``). Returns a list of paths (T_i, 3): the
    device's commands from the onset of the operator's planned movement (after the reaction time)
    to its end (the Fitts-law duration), at most duration s."""
    params = ops.OperatorParams(via_std=0.05) if params is None else params
    n = len(goal_index)
    start = jnp.asarray(starts, jnp.float32)[:, None]
    samples = OperatorReach(
        start, start, jnp.zeros(n, jnp.int32), jnp.asarray(goals, jnp.float32), jnp.asarray(goal_index, jnp.int32)
    )
    loop = trial.Loop(
        task=None,
        physics="point.exact",
        n_steps=int(round(duration / dt)),
        control=trial.ControlParams(dt=float(dt)),
        base=FrozenMap(position_loop.parameter_defaults(params, device)),
        operator=ops.human(),
        build=operator_reach_loop,
    )
    metrics, rec, _ = trial.run(loop, {}, trial.trial_keys(key, 0, n), batch_size=n, with_records=True, samples=samples)
    paths = np.concatenate([np.asarray(starts, np.float32)[:, None], rec["command"]], axis=1).astype(np.float64)
    ends = np.stack([metrics["plan_start"], metrics["plan_end"]], axis=-1).astype(np.float64)
    # From the movement's onset (after the reaction time) to the end of its plan.
    return [
        p[int(round(e0 / dt)) : int(min(len(p), max(round(e0 / dt) + 3, round(e1 / dt) + 1)))]
        for p, (e0, e1) in zip(paths, ends)
    ]


def operator_dataset(
    name: str,
    key: jax.Array,
    device: ops.DeviceParams,
    n_fit: int = 48,
    n_tune: int = 40,
    n_test: int = 120,
    dt: float = 0.02,
    params: ops.OperatorParams | None = None,
) -> Dataset:
    """Simulated operator reaches (module docstring): fit and tune reaches to training goals from
    training starts, test reaches to held-out goals from held-out starts. params: OperatorParams
    (default via_std 0.05 m, the rest the defaults)."""
    centre = np.array([0.35, 0.0])
    train_goals = _arc_goals(centre, 0.45, [-60, -30, 0, 30, 60], 0.25)
    test_goals = _arc_goals(centre, 0.45, [-45, -15, 15, 45, 75], 0.25)
    train_starts = np.array([[0.35, 0.0, 0.25], [0.32, 0.04, 0.22]])
    test_starts = np.array([[0.38, -0.04, 0.27], [0.33, 0.0, 0.30]])
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel()[-1])
    n = n_fit + n_tune + n_test
    is_test = np.arange(n) >= n_fit + n_tune
    starts = np.where(is_test[:, None], test_starts[rng.integers(0, 2, n)], train_starts[rng.integers(0, 2, n)])
    goal_sets = np.where(is_test[:, None, None], test_goals, train_goals)
    gi = rng.integers(0, 5, n)
    paths = operator_reaches(key, starts, goal_sets, gi, device, dt, params=params)

    def trials(ids):
        p, lengths = _pad([paths[i] for i in ids])
        fr = [start_goal_frames(paths[i][0], g) for i in ids for g in goal_sets[i]]
        m = len(ids)
        return Trials(
            p,
            lengths,
            goal_sets[ids],
            gi[ids].astype(np.int32),
            Frames(np.stack([f.A for f in fr]).reshape(m, 5, 2, 3, 3), np.stack([f.b for f in fr]).reshape(m, 5, 2, 3)),
            np.asarray(ids),
        )

    ids_fit = np.arange(n_fit)
    fit_t = trials(ids_fit)
    fit_frames = [start_goal_frames(paths[i][0], goal_sets[i, gi[i]]) for i in ids_fit]
    fit = Demos(
        fit_t.paths,
        fit_t.lengths,
        goal_sets[ids_fit, gi[ids_fit]],
        Frames(np.stack([f.A for f in fit_frames]), np.stack([f.b for f in fit_frames])),
    )
    split = (
        f"{n_fit} fit and {n_tune} tune reaches toward 5 training goals on an arc "
        f"(radius 0.45 m, -60..60 deg) from 2 training starts; {n_test} test reaches toward 5 "
        f"held-out goals (-45..75 deg, between and beyond the training ones) from 2 held-out starts "
        f"(3-8 cm away); dt {dt} s; operator via_std 0.05 m, other OperatorParams defaults; a path "
        f"runs from the onset to the end of the operator's planned movement"
    )
    return Dataset(name, dt, fit, trials(np.arange(n_fit, n_fit + n_tune)), trials(np.arange(n_fit + n_tune, n)), split)


HANDRAIL_FIT_DAYS = 8


def handrail_dataset(
    key: jax.Array, n_per_day: int = 10, n_tune: int = 40, n_test: int = 60, delay: float = 5.0
) -> Dataset:
    """Paper 003's handrail reaches (``jaxtele.sim.handrail``, recorded through the trial driver
    by ``jaxtele.recipes.handrail``: bump and wait at ``delay`` s, 5 Hz hand poses up to the
    grasp): fit = days 0-7 (n_per_day each), tune = day 8, test = day 9 and day 9 with the rails
    swapped (n_test each, the swap unseen in training). Paths are 6-D hand poses (x, y, z, roll,
    pitch, yaw) and the goals the rails' 6-D grasp poses: paper 003's classifiers see them all;
    every position predictor sees the first three (``_positions_only``)."""
    task = handrail.handrail_task(handrail.HandrailParams(), days=(8, 9))
    loop = handrail_recipe.make_loop(
        task, ops.OperatorParams(delay=float(delay)), ops.ideal_device(), settings={"method": "amm", "sample_every": 10}
    )
    k_fit, k_tune, k_test, k_swap = jax.random.split(key, 4)
    parts = [
        handrail_recipe.record_days(loop, k_fit, list(range(HANDRAIL_FIT_DAYS)), n_per_day),
        handrail_recipe.record_days(loop, k_tune, [8], n_tune),
        handrail_recipe.record_days(loop, k_test, [9], n_test),
        handrail_recipe.record_days(loop, k_swap, [9], n_test, swapped=True),
    ]
    T = max(int(p.lengths.max()) for p in parts)

    def trials(d, offset):
        keep = np.nonzero(d.success)[0]
        paths = np.asarray(d.poses[keep][:, :T], np.float64)
        if paths.shape[1] < T:
            paths = np.pad(paths, ((0, 0), (0, T - paths.shape[1]), (0, 0)), mode="edge")
        ln = d.lengths[keep]
        paths = np.where(
            np.arange(T)[None, :, None] < ln[:, None, None], paths, paths[np.arange(len(keep)), ln - 1][:, None]
        )
        goals = np.asarray(d.objects[keep], np.float64)  # (M, G, 6)
        fr = [start_goal_frames(x[0, :3], g[:3]) for x, gs in zip(paths, goals) for g in gs]
        m, G = len(keep), goals.shape[1]
        frames = Frames(
            np.stack([f.A for f in fr]).reshape(m, G, 2, 3, 3), np.stack([f.b for f in fr]).reshape(m, G, 2, 3)
        )
        return Trials(paths, ln, goals, d.labels[keep].astype(np.int32), frames, offset + keep)

    fit_t = trials(parts[0], 0)
    fr = [start_goal_frames(x[0, :3], gs[t, :3]) for x, gs, t in zip(fit_t.paths, fit_t.goals, fit_t.truth)]
    fit = Demos(
        fit_t.paths[..., :3],
        fit_t.lengths,
        fit_t.goals[np.arange(len(fit_t.truth)), fit_t.truth, :3],
        Frames(np.stack([f.A for f in fr]), np.stack([f.b for f in fr])),
    )
    test = _concat_trials([trials(parts[2], 10_000), trials(parts[3], 20_000)])
    split = (
        f"handrail reaches (jaxtele.sim.handrail, bump and wait at {delay:g} s, 5 Hz 6-D hand poses up to the "
        f"grasp): fit = days 0-{HANDRAIL_FIT_DAYS - 1} x {n_per_day}, tune = day 8 x {n_tune}, test = day 9 x "
        f"{n_test} + day 9 with the rails swapped x {n_test} (reaches that grasped)"
    )
    return Dataset(
        "handrail",
        10 * 0.02,
        fit,
        trials(parts[1], 5_000),
        test,
        split,
        fit_poses=fit_t.paths,
        fit_labels=fit_t.truth,
        fit_objects=np.asarray(handrail.rail_poses(False)),
    )


def make_datasets(key: jax.Array | None = None, quick: bool = False, only: Sequence[str] | None = None) -> dict:
    """{name: [Dataset, ...]}: one Dataset per fold (pbdlib_reach has three); only: the names to
    build (default all)."""
    key = jax.random.PRNGKey(13) if key is None else key
    k1, k2 = jax.random.split(key)
    n = dict(n_fit=24, n_tune=20, n_test=30) if quick else {}
    folds = PBDLIB_FOLDS[:1] if quick else PBDLIB_FOLDS
    makers = {
        "pbdlib_reach": lambda: [pbdlib_reach(test=t, tune=u) for t, u in folds],
        "letters": lambda: [letters("CS" if quick else "CJS")],
        "operator_vr": lambda: [operator_dataset("operator_vr", k1, ops.vr_controller(), **n)],
        "operator_camera": lambda: [operator_dataset("operator_camera", k2, ops.depth_camera(), **n)],
        "handrail": lambda: [
            handrail_dataset(jax.random.fold_in(key, 3), **(dict(n_per_day=4, n_tune=16, n_test=20) if quick else {}))
        ],
    }
    return {name: make() for name, make in makers.items() if only is None or name in only}


# ----------------------------------------------------------------------------- scores


def prefix_index(lengths: ArrayLike, fraction: float) -> np.ndarray:
    """Index of the last observed sample when the fraction of each length (M,) is observed."""
    return np.clip(np.ceil(fraction * np.asarray(lengths)).astype(int), 1, None) - 1


def stable_correct_fraction(probs: np.ndarray, lengths: ArrayLike, truth: ArrayLike) -> np.ndarray:
    """probs (M, T, G) -> (M,) the first fraction (t+1)/length from which argmax stays truth up to
    length - 1; 1.0 when the last prediction is wrong."""
    pred = np.argmax(probs, axis=-1)
    out = np.ones(len(truth))
    for m, (p, n, y) in enumerate(zip(pred, lengths, truth)):
        wrong = np.nonzero(p[:n] != y)[0]
        if len(wrong) == 0:
            out[m] = 1.0 / n
        elif wrong[-1] < n - 1:
            out[m] = (wrong[-1] + 2) / n
    return out


def scores(
    probs: np.ndarray, lengths: ArrayLike, truth: ArrayLike, fractions: Sequence[float] = FRACTIONS
) -> tuple[np.ndarray, np.ndarray]:
    """Per-trial correctness (F, M) bool and log-loss (F, M) at each fraction."""
    probs = np.asarray(probs)
    M = len(truth)
    correct, loss = [], []
    for f in fractions:
        idx = prefix_index(lengths, f)
        p = probs[np.arange(M), idx]  # (M, G)
        correct.append(np.argmax(p, axis=-1) == truth)
        loss.append(-np.log(np.maximum(p[np.arange(M), truth], 1e-6)))
    return np.array(correct), np.array(loss)


def _mean_t_ci(x, level=0.95):
    x = np.asarray(x, np.float64)
    m = float(np.mean(x))
    if len(x) < 2 or np.std(x) == 0:
        return m, m, m
    h = float(stats.t.ppf(0.5 + level / 2, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x)))
    return m, m - h, m + h


def summary(probs: np.ndarray, trials: Trials, fractions: Sequence[float] = FRACTIONS) -> dict:
    """Accuracy (Wilson CI), log-loss (t CI) per fraction and the stable-correct fraction of one
    predictor on trials; also the per-trial correctness for paired margins."""
    correct, loss = scores(probs, trials.lengths, trials.truth, fractions)
    M = len(trials.truth)
    acc = [wilson_ci(int(c.sum()), M) for c in correct]
    ll = [_mean_t_ci(x) for x in loss]
    stable = stable_correct_fraction(np.asarray(probs), trials.lengths, trials.truth)
    return {
        "fractions": list(fractions),
        "n": M,
        "accuracy": [a["mean"] for a in acc],
        "accuracy_ci": [(a["ci_low"], a["ci_high"]) for a in acc],
        "log_loss": [x[0] for x in ll],
        "log_loss_ci": [(x[1], x[2]) for x in ll],
        "stable": _mean_t_ci(stable),
        "correct": correct,
    }


def paired_margin(correct_a: np.ndarray, correct_b: np.ndarray) -> list[tuple[float, float, float]]:
    """Mean of a - b per trial (F, M) bool each -> [(mean, lo, hi)] per fraction (t interval)."""
    return [_mean_t_ci(a.astype(float) - b.astype(float)) for a, b in zip(correct_a, correct_b)]


def tuning_score(probs: np.ndarray, trials: Trials) -> tuple:
    """What a grid maximises on the tune trials: mean accuracy over fractions 0.2 .. 1.0, then
    minus the mean log-loss there (ties)."""
    sel = [i for i, f in enumerate(FRACTIONS) if f >= 0.2 - 1e-9]
    correct, loss = scores(probs, trials.lengths, trials.truth)
    return float(np.mean(correct[sel])), -float(np.mean(loss[sel]))


# ----------------------------------------------------------------------------- predictors


class PredictorSpec(NamedTuple):
    """name; family ('simple', 'demo', 'paper', 'ours', 'field': the field's standard baseline); fit(dataset, key, rows) -> artefact (a
    pytree; ``rows`` selects the fit demonstrations of one model); build(artefact, theta, goals
    (G, D), frames Frames(A (G, P, D, D), b (G, P, D)), start (D,)) -> Predictor (traceable);
    grid: list of theta dicts of floats (traced, so one compilation serves the grid)."""

    name: str
    family: str
    fit: Callable
    build: Callable
    grid: list
    fit_grid: tuple = ({},)
    linear_in: str | None = None  # a theta key the logits are proportional to (no prior term)


def _rescaled(probs, factor):
    """softmax(factor * log probs): the beliefs of a predictor whose logits are linear in a
    parameter, at factor times the parameter the probs were computed with."""
    logp = np.log(np.maximum(probs, 1e-300)) * factor
    logp -= logp.max(axis=-1, keepdims=True)
    e = np.exp(logp)
    return e / e.sum(axis=-1, keepdims=True)


def reach_scale(demos: Demos) -> float:
    """Median start-to-goal distance of the fit demonstrations (the length unit of the grids)."""
    return float(np.median(np.linalg.norm(demos.goals - demos.positions[:, 0], axis=-1)))


def _scale_fit(ds, key, rows):
    return jnp.asarray(reach_scale(_rows(ds.fit, rows)), jnp.float32)


def _rows(demos: Demos, rows) -> Demos:
    if rows is None:
        return demos
    rows = np.asarray(rows)
    t = int(demos.lengths[rows].max())
    return Demos(
        demos.positions[rows][:, :t],
        demos.lengths[rows],
        demos.goals[rows],
        Frames(demos.frames.A[rows], demos.frames.b[rows]),
    )


def _distance_build(scale, theta, goals, frames, start):
    return predictors.distance_predictor(goals, theta["beta"] / scale)


def _moving_build(scale, theta, goals, frames, start):
    return predictors.moving_towards_predictor(goals, theta["kappa"], window=10)


def _heading_build(scale, theta, goals, frames, start):
    return predictors.heading_predictor(goals, theta["kappa"], window=5)


HINDSIGHT_DELTA = 0.25
"""hindsight's Huber switch distance in units of the reach length L (OUR VALUE: its 0.07 m over the
realistic reach's 0.289 m mean distance, ``jaxtele.sim.operators.REALISTIC_TASKS``); its damping
distance keeps the reference code's ratio to it (0.02 / 0.07)."""


def _hindsight_fit(ds, key, rows):
    return jnp.asarray(reach_scale(_rows(ds.fit, rows)), jnp.float32), jnp.asarray(ds.dt, jnp.float32)


def _hindsight_build(art, theta, goals, frames, start):
    """Hindsight optimisation's MaxEnt belief (``jaxtele.methods.hindsight.predictor``) with its cost in units
    of L: delta = HINDSIGHT_DELTA L, the cost rates (m, c0) the reference code's times theta["cost"] / L
    (the belief's inverse temperature, chosen on tune; theta["scale"] is the benchmark's own L)."""
    scale, dt = art
    ref = hindsight.HindsightParams()
    delta = HINDSIGHT_DELTA * scale
    p = ref._replace(
        linear_multiplier=ref.linear_multiplier * theta["cost"] / scale,
        constant_add=ref.constant_add * theta["cost"] / scale,
        delta=delta,
        damping_distance=delta * ref.damping_distance / ref.delta,
    )
    return hindsight.predictor(goals, dt, p)


def _nearest_fit(ds, key, rows):
    d = _rows(ds.fit, rows)
    return (jnp.asarray(d.positions, jnp.float32), jnp.asarray(d.lengths))


def _nearest_build(art, theta, goals, frames, start):
    demos, lengths = art
    return predictors.nearest_demo_predictor(demos, lengths, goals, theta["beta"])


def _tphsmm_fit(ds, key, rows, n_states=6):
    d = _rows(ds.fit, rows)
    max_d = int(math.ceil(3 * d.lengths.max() / n_states))
    model = tphsmm.fit(key, d.positions, d.frames, n_states, max_d, 20, lengths=d.lengths)
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), model), max_d


def _tphsmm_static(models_and_maxd):
    """(max_duration, horizon) shared by the models of a data set (the largest)."""
    max_d = max(m[1] for m in models_and_maxd)
    horizon = max(int(math.ceil(1.25 * float(np.sum(np.asarray(m[0].dur_mean))))) for m in models_and_maxd)
    return max_d, horizon


def _tphsmm_build(model, theta, goals_, frames, start, *, static, normalise=False, align="closest"):
    max_d, horizon, dt = static
    return goals.tphsmm_predictor(
        model, frames, theta["beta"], max_d, start=start, horizon=horizon, dt=dt, normalise=normalise, align=align
    )


def _embed3(x):
    return (
        jnp.concatenate([x, jnp.zeros(x.shape[:-1] + (3 - x.shape[-1],), x.dtype)], axis=-1) if x.shape[-1] < 3 else x
    )


def _ioc_fit(ds, key, rows, n_iter=300, smoothing=1.0, own_lengths=False, goal_frame=False):
    d = _rows(ds.fit, rows)
    demos = np.asarray(_embed3(jnp.asarray(d.positions)), np.float64)
    if smoothing < 1.0:
        demos = np.stack([np.asarray(ioc.causal_smooth(jnp.asarray(x), smoothing)) for x in demos])
    fit_goals = np.asarray(_embed3(jnp.asarray(d.goals)), np.float64)
    if goal_frame:  # every demonstration in its own start -> goal frame (ioc module doc, "Goal frame")
        local, local_goals = jax.vmap(ioc.to_goal_frame)(
            jnp.asarray(demos), jnp.asarray(demos[:, 0]), jnp.asarray(fit_goals)
        )
        demos, fit_goals = np.asarray(local, np.float64), np.asarray(local_goals, np.float64)
    model = ioc.fit(key, demos, fit_goals, ds.dt, n_iter, lengths=d.lengths if own_lengths else None)
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), model)


def duration_grid(lengths: ArrayLike) -> tuple[int, ...]:
    """The horizons the fixed inverse LQR marginalises: 0.8 x the shortest to 1.2 x the longest
    fit demonstration (actions), in about 12 steps; from the training data only."""
    lo, hi = max(2, int(0.8 * (lengths.min() - 1))), int(math.ceil(1.2 * (lengths.max() - 1)))
    step = max(1, (hi - lo) // 12)
    return tuple(range(lo, hi + 1, step))


class _Embedded(NamedTuple):
    init: Callable
    update: Callable


def _ioc_build(model, theta, goals_, frames, start, *, static):
    kw = {}
    if len(static) >= 3:  # the fixed form: duration mixture, tempering, smoothing (and the goal frame)
        kw = dict(horizons=static[1], temperature=theta["temperature"], smoothing=static[2])
    if len(static) == 4:
        kw["goal_frame"] = static[3]
    inner = ioc.ioc_predictor(model, _embed3(goals_), static[0], theta["beta"] / theta["scale"], **kw)
    return predictors.Predictor(inner.init, lambda s, x: inner.update(s, _embed3(x)))


def _positions_only(art, theta, goals_, frames, start, *, build, **kw):
    """A position predictor on 6-D poses (handrail): it sees x, y, z of the path and the goals."""
    pred = build(art, theta, goals_[:, :3], frames, start[:3], **kw)
    return predictors.Predictor(pred.init, lambda s, x: pred.update(s, x[:3]))


def _intent_data(ds):
    return np.asarray(ds.fit_poses, np.float32), ds.fit.lengths, ds.fit_labels


def _mean_traj_fit(ds, key, rows):
    return intent.fit_mean_trajectory(*_intent_data(ds), n_points=32)


def _nn_traj_fit(ds, key, rows):
    return intent.fit_nearest_neighbour(*_intent_data(ds), n_points=32)


def _template_build(model, theta, goals_, frames, start):
    return intent.template_predictor(model._replace(temperature=model.temperature * theta["temperature"]))


def _hmm_intent_fit(ds, key, rows, n_states=4):
    return intent.fit_hmm(key, *_intent_data(ds), n_states, 20, n_restarts=2)[0]


def _hmm_intent_build(model, theta, goals_, frames, start):
    return intent.hmm_predictor(model)


def _amm_fit(ds, key, rows):
    return intent.fit_amm(*_intent_data(ds), np.asarray(ds.fit_objects, np.float32), n_bins=20)


def _amm_build(model, theta, goals_, frames, start):
    return intent.amm_predictor(model, goals_)


def intent_specs() -> list[PredictorSpec]:
    """Paper 003's classifiers (``jaxtele.methods.intent``) on 6-D poses: the belief each gives (the
    decision's thresholds do not enter the benchmark's scores); the templates' softmax
    temperature (a factor on the fitted one) and the HMMs' number of states are chosen on tune."""
    temps = [{"temperature": t} for t in (0.3, 1.0, 3.0)]
    return [
        PredictorSpec("mean_trajectory", "paper", _mean_traj_fit, _template_build, temps),
        PredictorSpec("nearest_trajectory", "paper", _nn_traj_fit, _template_build, temps),
        PredictorSpec(
            "hmm_per_target",
            "paper",
            _hmm_intent_fit,
            _hmm_intent_build,
            [{"t": 1.0}],
            tuple({"n_states": k} for k in (3, 4)),
        ),
        PredictorSpec("amm", "paper", _amm_fit, _amm_build, [{"t": 1.0}]),
    ]


def make_specs(ds: Dataset, include: Sequence[str] | None = None) -> list[PredictorSpec]:
    """The predictors of the benchmark for one data set (grids in units of the reach length L)."""
    betas_d = [0.5, 1.0, 2.0, 4.0, 8.0, 16.0]
    kappas = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
    L2 = reach_scale(ds.fit) ** 2
    k_grid = tuple({"n_states": k} for k in (3, 4))
    specs = [
        PredictorSpec(
            "distance", "simple", _scale_fit, _distance_build, [{"beta": b} for b in betas_d], linear_in="beta"
        ),
        PredictorSpec(
            "moving_towards", "simple", _scale_fit, _moving_build, [{"kappa": k} for k in kappas], linear_in="kappa"
        ),
        PredictorSpec(
            "heading", "simple", _scale_fit, _heading_build, [{"kappa": k} for k in kappas], linear_in="kappa"
        ),
        PredictorSpec(
            "nearest_demo",
            "demo",
            _nearest_fit,
            _nearest_build,
            [{"beta": b} for b in (1.0, 3.0, 10.0, 30.0, 100.0, 300.0)],
            linear_in="beta",
        ),
        PredictorSpec(
            "tphsmm_dtw",
            "paper",
            _tphsmm_fit,
            _tphsmm_build,
            [{"beta": b / L2} for b in (0.1, 1.0, 10.0, 100.0)],
            k_grid,
            "beta",
        ),
        PredictorSpec(
            "tphsmm_dtw_norm",
            "ours",
            _tphsmm_fit,
            partial(_tphsmm_build, normalise=True),
            [{"beta": b} for b in (3.0, 10.0, 30.0, 100.0, 300.0)],
            k_grid,
            "beta",
        ),
        PredictorSpec("ioc", "paper", _ioc_fit, _ioc_build, [{"beta": 0.0}]),
        PredictorSpec("ioc_distance", "paper", _ioc_fit, _ioc_build, [{"beta": b} for b in [0.0] + betas_d]),
        PredictorSpec(
            "tphsmm_dtw_time",
            "ours",
            _tphsmm_fit,
            partial(_tphsmm_build, normalise=True, align="time"),
            [{"beta": b} for b in (3.0, 10.0, 30.0, 100.0, 300.0)],
            k_grid,
            "beta",
        ),
        PredictorSpec(
            "ioc_fixed",
            "ours",
            _ioc_fit,
            _ioc_build,
            [{"beta": b, "temperature": t} for b in (0.0, 2.0, 8.0) for t in (1.0, 0.3)],
            tuple({"smoothing": 1.0, "own_lengths": o} for o in (False, True)),
        ),
        # ioc_fixed with the frame of the cost (world, or each goal's start -> goal frame) chosen on tune
        PredictorSpec(
            "ioc_frame",
            "ours",
            _ioc_fit,
            _ioc_build,
            [{"beta": b, "temperature": t} for b in (0.0, 2.0, 8.0) for t in (1.0, 0.3)],
            tuple({"smoothing": 1.0, "own_lengths": o, "goal_frame": f} for f in (False, True) for o in (False, True)),
        ),
        PredictorSpec(
            "hindsight",
            "field",
            _hindsight_fit,
            _hindsight_build,
            [{"cost": c} for c in (0.1, 0.3, 1.0, 3.0, 10.0, 30.0)],
        ),
    ]
    if ds.fit_poses is not None:  # 6-D poses (handrail): positions for these, every pose for paper 003's
        specs = [s._replace(build=partial(_positions_only, build=s.build)) for s in specs] + intent_specs()
    return [s for s in specs if include is None or s.name in include]


_COMPILED: dict = {}
_FIT_CACHE: dict = {}  # fits shared by the predictors that use the same model (same data set, settings)


def _runner(spec: PredictorSpec, static, batched: bool):
    key = (spec.name, static, batched, spec.build)
    if key not in _COMPILED:
        build = spec.build if static is None else partial(spec.build, static=static)

        def one(art, theta, path, length, goals_, A, b):
            pred = build(art, theta, goals_, Frames(A, b), path[0])
            return predictors.run_predictor(pred, path, length).probs

        _COMPILED[key] = jax.jit(jax.vmap(one, in_axes=(0 if batched else None, None, 0, 0, 0, 0, 0)))
    return _COMPILED[key]


def beliefs(
    spec: PredictorSpec,
    art: Any,
    static: Any,
    theta: Any,
    trials: Trials,
    group: ArrayLike | None = None,
    chunk: int = 64,
) -> np.ndarray:
    """(M, T, G) beliefs of a predictor on every trial (chunks of ``chunk`` trials)."""
    batched = group is not None
    run = _runner(spec, static, batched)
    theta = {k: jnp.asarray(v, jnp.float32) for k, v in theta.items()}
    out = []
    M = len(trials.truth)
    for i in range(0, M, chunk):
        sl = slice(i, min(i + chunk, M))
        a = jax.tree_util.tree_map(lambda x: x[group[sl]], art) if batched else art
        f32 = lambda x: jnp.asarray(x[sl], jnp.float32)
        out.append(
            np.asarray(
                run(
                    a,
                    theta,
                    f32(trials.paths),
                    jnp.asarray(trials.lengths[sl]),
                    f32(trials.goals),
                    f32(trials.frames.A),
                    f32(trials.frames.b),
                )
            )
        )
    return np.concatenate(out)


def fit_spec(
    spec: PredictorSpec, ds: Dataset, key: jax.Array, fit_kw: Mapping[str, Any] | None = None
) -> tuple[Any, Any]:
    """The artefact (stacked over groups for a grouped data set) and the static settings."""
    groups = (
        [None]
        if ds.fit_group is None
        else [np.nonzero(ds.fit_group == g)[0] for g in range(int(ds.fit_group.max()) + 1)]
    )
    ck = (
        ds.name,
        ds.split,
        getattr(spec.fit, "func", spec.fit).__name__,
        tuple(sorted((fit_kw or {}).items())),
        tuple(sorted(getattr(spec.fit, "keywords", {}).items())),
    )
    if ck not in _FIT_CACHE:
        _FIT_CACHE[ck] = [spec.fit(ds, key, rows, **(fit_kw or {})) for rows in groups]
    arts = list(_FIT_CACHE[ck])
    static = None
    base = getattr(spec.fit, "func", spec.fit)
    if base is _tphsmm_fit:
        max_d, horizon = _tphsmm_static(arts)
        static = (max_d, horizon, ds.dt)
        arts = [a[0] for a in arts]
    elif base is _ioc_fit:
        static = (ds.dt,)
        if spec.name == "ioc_fixed":
            static = (ds.dt, duration_grid(ds.fit.lengths), float((fit_kw or {}).get("smoothing", 1.0)))
        elif spec.name == "ioc_frame":
            static = (
                ds.dt,
                duration_grid(ds.fit.lengths),
                float((fit_kw or {}).get("smoothing", 1.0)),
                bool((fit_kw or {}).get("goal_frame", False)),
            )
    if base is _nearest_fit and len(arts) > 1:  # equal shapes: repeat a demonstration (min unchanged)
        n = max(a[0].shape[0] for a in arts)
        t = max(a[0].shape[1] for a in arts)
        arts = [(jnp.pad(a[0], ((0, 0), (0, t - a[0].shape[1]), (0, 0)), mode="edge"), a[1]) for a in arts]
        arts = [
            (
                jnp.concatenate([a[0], jnp.repeat(a[0][:1], n - a[0].shape[0], 0)]),
                jnp.concatenate([a[1], jnp.repeat(a[1][:1], n - a[1].shape[0])]),
            )
            for a in arts
        ]
    if len(arts) == 1:
        return arts[0], static
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *arts), static


def run_spec(
    spec: PredictorSpec, ds: Dataset, key: jax.Array, log: Callable[[str], Any] = print
) -> tuple[dict, np.ndarray]:
    """Fit on ds.fit (for each fit setting of spec.fit_grid), choose the fit setting and theta on
    ds.tune by ``tuning_score``, score the chosen one on ds.test."""
    t0 = time.perf_counter()
    scale = reach_scale(ds.fit)
    best, best_score, grid_scores = None, None, []
    for fit_kw in spec.fit_grid:
        art, static = fit_spec(spec, ds, key, fit_kw)
        base = None
        if spec.linear_in is not None:
            th0 = dict(min(spec.grid, key=lambda t: t[spec.linear_in]), scale=scale)
            base = (th0[spec.linear_in], beliefs(spec, art, static, th0, ds.tune, ds.tune_group))
        for theta in spec.grid:
            th = dict(theta, scale=scale)
            probs = (
                beliefs(spec, art, static, th, ds.tune, ds.tune_group)
                if base is None
                else _rescaled(base[1], th[spec.linear_in] / base[0])
            )
            sc = tuning_score(probs, ds.tune)
            grid_scores.append((dict(fit_kw, **theta), sc))
            if best_score is None or sc > best_score:
                best, best_score = (fit_kw, th, art, static), sc
    t1 = time.perf_counter()
    fit_kw, th, art, static = best
    probs = beliefs(spec, art, static, th, ds.test, ds.group)
    res = summary(probs, ds.test)
    res.update(
        name=spec.name,
        family=spec.family,
        theta=dict(fit_kw, **{k: v for k, v in th.items() if k != "scale"}),
        grid=grid_scores,
        seconds=time.perf_counter() - t0,
        tune_score=best_score,
    )
    log(
        f"  {ds.name:16s} {spec.name:18s} theta={res['theta']} tune={best_score[0]:.3f} "
        f"test acc@0.2/0.3/0.5={res['accuracy'][2]:.2f}/{res['accuracy'][3]:.2f}/{res['accuracy'][5]:.2f} "
        f"tune {t1 - t0:.0f}s test {time.perf_counter() - t1:.0f}s"
    )
    return res, probs


def _concat_trials(ts):
    t = max(x.paths.shape[1] for x in ts)
    pad = lambda a: np.pad(a, ((0, 0), (0, t - a.shape[1])) + ((0, 0),) * (a.ndim - 2), mode="edge")
    return Trials(
        np.concatenate([pad(x.paths) for x in ts]),
        np.concatenate([x.lengths for x in ts]),
        np.concatenate([x.goals for x in ts]),
        np.concatenate([x.truth for x in ts]),
        Frames(np.concatenate([x.frames.A for x in ts]), np.concatenate([x.frames.b for x in ts])),
        np.concatenate([x.source for x in ts]),
    )


def run_dataset(
    folds: Sequence[Dataset],
    specs: Sequence[PredictorSpec] | None = None,
    key: jax.Array | None = None,
    log: Callable[[str], Any] = print,
) -> tuple[dict, Trials, dict]:
    """Every predictor on the folds of one data set; test trials pooled over the folds.
    Returns ({predictor: summary with 'theta' per fold}, pooled test Trials, {predictor: probs})."""
    key = jax.random.PRNGKey(0) if key is None else key
    specs = make_specs(folds[0]) if specs is None else specs
    test = _concat_trials([f.test for f in folds])
    out, all_probs = {}, {}
    for spec in specs:
        probs, thetas, secs = [], [], 0.0
        for ds in folds:
            res, p = run_spec(spec, ds, key, log)
            probs.append(p), thetas.append(res["theta"])
            secs += res["seconds"]
        t = test.paths.shape[1]
        probs = np.concatenate([np.pad(p, ((0, 0), (0, t - p.shape[1]), (0, 0)), mode="edge") for p in probs])
        res = summary(probs, test)
        res.update(name=spec.name, family=spec.family, theta=thetas, seconds=secs)
        out[spec.name], all_probs[spec.name] = res, probs
    return out, test, all_probs


SIMPLE = ("distance", "moving_towards", "heading")


def margins(results: dict, names: Sequence[str], against: Sequence[str] = SIMPLE) -> dict:
    """For each predictor in names: per fraction, its paired accuracy margin over the best of
    ``against`` at that fraction (best by test accuracy): [(baseline, mean, lo, hi)]."""
    out = {}
    for n in names:
        rows = []
        for i, _ in enumerate(FRACTIONS):
            best = max(against, key=lambda b: results[b]["accuracy"][i])
            m, lo, hi = _mean_t_ci(results[n]["correct"][i].astype(float) - results[best]["correct"][i].astype(float))
            rows.append((best, m, lo, hi))
        out[n] = rows
    return out


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", nargs="*", default=None, help="data set names")
    ap.add_argument("--out", default="experiments/results")
    ap.add_argument(
        "--predictors",
        nargs="*",
        default=None,
        help="predictor names to run (default all); the simple rules are run too",
    )
    ap.add_argument(
        "--merge",
        default=None,
        help="a folder of an earlier full run: its results for the "
        "predictors not run now are kept (same data sets and splits, checked)",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    all_sets = make_datasets(quick=args.quick, only=args.only or None)
    include = None
    if args.predictors:  # the simple rules always run: the margins are taken against them
        include = set(args.predictors) | set(SIMPLE)
    for name, folds in all_sets.items():
        if args.only and name not in args.only:
            continue
        t0 = time.perf_counter()
        res, test, probs = run_dataset(folds, make_specs(folds[0], include))
        doc = {
            "name": name,
            "split": [f.split for f in folds],
            "seconds": time.perf_counter() - t0,
            "n_test": len(test.truth),
            "n_goals": int(test.goals.shape[1]),
            "results": {k: {kk: vv for kk, vv in v.items() if kk != "correct"} for k, v in res.items()},
            "margins": margins(res, [k for k in res if res[k]["family"] in ("paper", "ours", "demo", "field")]),
        }
        correct = {k: v["correct"] for k, v in res.items()}
        if args.merge:
            doc, correct = _merged(Path(args.merge), name, doc, correct)
        (out / f"predictor_bench_{name}.json").write_text(json.dumps(doc, indent=1, default=float))
        with open(out / f"predictor_bench_{name}.pkl", "wb") as fh:
            pickle.dump({"correct": correct, "lengths": test.lengths, "truth": test.truth}, fh)
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)


def _merged(folder: Path, name, doc, correct):
    """doc and correct with an earlier run's results for the predictors not in this run. The two
    runs must share the data set (split text, trial count) and give the same simple rules'
    accuracies (the same trials): else ValueError."""
    old = json.loads((folder / f"predictor_bench_{name}.json").read_text())
    if old["split"] != doc["split"] or old["n_test"] != doc["n_test"]:
        raise ValueError(f"--merge: {folder} holds another split of {name}")
    for b in SIMPLE:
        if b in doc["results"] and not np.allclose(old["results"][b]["accuracy"], doc["results"][b]["accuracy"]):
            raise ValueError(f"--merge: {b} on {name} differs from the run in {folder}")
    pkl = folder / f"predictor_bench_{name}.pkl"
    old_correct = pickle.loads(pkl.read_bytes())["correct"] if pkl.exists() else {}
    results = dict(old["results"], **doc["results"])
    merged = dict(
        doc,
        results=results,
        margins=dict(old["margins"], **doc["margins"]),
        seconds=old["seconds"],
        seconds_merged=doc["seconds"],
        merged_from=str(folder),
        merged_names=sorted(doc["results"]),
    )
    return merged, dict(old_correct, **correct)


if __name__ == "__main__":
    main()
