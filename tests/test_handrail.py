"""Paper 003's handrail scene and experiment (jaxtele.sim.handrail, jaxtele.recipes.handrail): the
scene and the wrist against NumPy, recording days, the approach operator through the trial driver,
and `jaxtele run` / `jaxtele sweep` of the handrail config at tiny size (kinematic physics)."""

import json

import jax
import numpy as np
import pytest

from jaxtele import recipes
from jaxtele.engine import config, pipeline
from jaxtele.recipes import handrail as RH
from jaxtele.sim import handrail, tasks, trial
from jaxtele.sim import operators as ops
from jaxtele.studies import sweep

# 18 s trials at 1.2 s delay (bump and wait), 2 training days x 2 reaches, 4 reaches per test set
FIT = [
    "task.timeout=18.0",
    "task.test_days=[8]",
    "demos.train_days=2",
    "demos.n_per_day=2",
    "demos.delay=1.2",
    "operator.delay=1.2",
    "analysis.delays=[1.2]",
    "model.n_iter=3",
    "model.n_restarts=1",
    "model.n_bins=6",
]
# every loop runs batches of 4, so the fit's recordings and the probe below share one compilation
SETS = [*FIT, "batch_size=4"]
N = 4


def tiny_cfg(*more):
    return config.apply_sets(config.load("handrail"), SETS + list(more))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("handrail")
    res = recipes.run(tiny_cfg(), n_trials=N, out=str(out))
    return res, out


def test_scene_days_swap_and_wrist_against_numpy():
    p = handrail.HandrailParams(start_std=0.0, trial_rpy_std=0.0, wrist_noise=0.0)
    task = handrail.handrail_task(p)
    keys = trial.trial_keys(jax.random.PRNGKey(3), 0, 3)
    s = handrail.scenes(task, keys, np.array([2, 2, 5]), np.array([False, True, False]))
    arm = int(s.arm[0])
    start = np.asarray(s.ee_start[:, arm])
    off2 = np.asarray(handrail.day_offsets(p, 2)[0])
    np.testing.assert_allclose(start[0], handrail.START_POS + off2, atol=1e-6)  # a day is its start offset
    np.testing.assert_allclose(start[1], start[0], atol=1e-6)  # ... the same on that day
    assert np.linalg.norm(start[2] - start[0]) > 1e-3  # and another day's differs
    rails = np.asarray(s.extras["rails"])
    np.testing.assert_allclose(rails[0, :, :3], handrail.RAIL_POSITIONS, atol=1e-6)
    np.testing.assert_allclose(rails[1, :, :3], handrail.RAIL_POSITIONS[::-1], atol=1e-6)  # swapped positions
    np.testing.assert_allclose(rails[1, :, 3:], handrail.GRASP_RPY, atol=1e-6)  # types keep their grasp
    # approach points: rail + offset, pushed push metres away from the base axis (NumPy)
    base = np.asarray(
        tasks.scene_info(handrail.SCENE).site_pos[tasks.scene_info(handrail.SCENE).robot.arms[arm].base_site]
    )
    way = handrail.RAIL_POSITIONS + handrail.APPROACH_OFFSET
    u = way[:, :2] - base[:2]
    way[:, :2] += 0.05 * u / np.linalg.norm(u, axis=1, keepdims=True)
    np.testing.assert_allclose(
        np.asarray(handrail.approach_points(jax.numpy.asarray(handrail.RAIL_POSITIONS), 0.05, base[:2])), way, atol=1e-6
    )
    # the wrist: grasp orientation at the rail, the start's beyond turn_distance, linear between
    one = jax.tree.map(lambda a: a[0], s)
    start_rpy = np.asarray(one.extras["start_rpy"])
    gs = np.repeat([0, 1], 4)
    ds = np.tile([0.0, 0.1, 0.2, 0.45], 2)
    xs = handrail.RAIL_POSITIONS[gs] + ds[:, None] * np.array([-1.0, 0.0, 0.0])
    got = np.asarray(jax.jit(jax.vmap(lambda x, g: handrail.hand_rpy(p, one, x, g, 0)))(xs, gs))
    want = (
        handrail.GRASP_RPY[gs] + (start_rpy - handrail.GRASP_RPY[gs]) * np.minimum(ds / p.turn_distance, 1.0)[:, None]
    )
    np.testing.assert_allclose(got, (want + np.pi) % (2 * np.pi) - np.pi, atol=1e-5)
    with pytest.raises(ValueError, match="days"):
        handrail.handrail_task(p, days=(10,))
    with pytest.raises(ValueError, match="grasp_radius"):
        handrail.handrail_task(p._replace(grasp_radius=0.0))


def test_approach_operator_curves_through_the_approach_point_and_grasps(run):
    cfg = tiny_cfg()
    task = RH.make_task(cfg)
    loop = RH.make_loop(
        task, ops.OperatorParams(delay=1.2), ops.ideal_device(), settings={"method": "amm", "sample_every": 10}
    )
    keys = trial.trial_keys(jax.random.PRNGKey(5), 0, N)
    samples = handrail.scenes(task, keys, 0)
    m, rec, smp = trial.run(loop, {}, keys, batch_size=N, with_records=True, samples=samples)
    assert np.all(m["success"])
    way = np.asarray(
        jax.vmap(lambda g: handrail.approach_points(g, loop.operator.push, np.asarray(loop.operator.base_xy)))(
            smp.goals
        )
    )[np.arange(N), smp.goal_index]
    ee = np.asarray(rec.ee)
    near_way = np.linalg.norm(ee - way[:, None], axis=-1).min(axis=1)
    assert np.all(near_way < 0.06), near_way  # it passed the approach point (switch radius 4 cm)
    # ... which is off the straight line from start to rail: the path curves
    start, rail = ee[:, 0], np.asarray(smp.goals)[np.arange(N), smp.goal_index]
    u = (rail - start) / np.linalg.norm(rail - start, axis=1, keepdims=True)
    rel = way - start
    off_line = np.linalg.norm(rel - np.sum(rel * u, 1, keepdims=True) * u, axis=1)
    assert np.all(off_line > 0.03), off_line
    # bump and wait: the command holds still for most of the trial
    still = np.linalg.norm(np.diff(np.asarray(rec.operator_cmd), axis=1), axis=-1) < 5e-4  # m per step: tremor only
    assert still.mean() > 0.4


def test_continuous_reaches_share_the_lift_point_then_part(run):
    """The paper's training regime: delay-free, continuous reaches whose first leg is the same for
    both rails (the lift point), which then part toward their approach points and grasp."""
    cfg = tiny_cfg()
    task = RH.make_task(cfg)
    p = handrail.task_params(task)
    assert p.lift_fraction > 0
    loop = RH.make_loop(
        task, ops.OperatorParams(delay=0.0), ops.ideal_device(), settings={"method": "amm", "sample_every": 10}
    )
    keys = trial.trial_keys(jax.random.PRNGKey(6), 0, N)
    samples = handrail.scenes(task, keys, 0)
    m, rec, smp = trial.run(loop, {}, keys, batch_size=N, with_records=True, samples=samples)
    assert np.all(m["success"]) and np.all(np.asarray(m["completion_time"]) < 10.0)
    ee, goals = np.asarray(rec.ee), np.asarray(smp.goals)
    way = np.asarray(
        jax.vmap(lambda g: handrail.approach_points(g, loop.operator.push, np.asarray(loop.operator.base_xy)))(
            smp.goals
        )
    )
    lift = ee[:, 0] + p.lift_fraction * (way.mean(1) - ee[:, 0])
    assert np.all(np.linalg.norm(ee - lift[:, None], axis=-1).min(1) < 0.06)
    mine = way[np.arange(N), smp.goal_index]
    assert np.all(np.linalg.norm(ee - mine[:, None], axis=-1).min(1) < 0.06)
    # continuous: the command keeps moving until the hand is at its rail
    cmd = np.asarray(rec.operator_cmd)
    at_rail = np.argmax(np.linalg.norm(ee - goals[np.arange(N), smp.goal_index][:, None], axis=-1) < 0.02, axis=1)
    for i in range(N):
        still = np.linalg.norm(np.diff(cmd[i, : at_rail[i]], axis=0), axis=-1) < 5e-4
        assert still.mean() < 0.3, still.mean()


def test_run_writes_table1_and_the_closed_loop(run):
    res, out = run
    assert res["model"]["regime"] == "continuous" and res["model"]["train_delay"] == 0.0
    assert tuple(res["model"]["hmm_features"]) in RH.HMM_FEATURE_SETS and res["model"]["hmm_selection"]
    tables = res["table1"]
    assert set(tables) == {"day 8", "day 8 swapped"}
    for tab in tables.values():
        for m in handrail.METHODS:
            r = tab[m]
            assert r["correct"] + r["failed"] + r["wrong"] == r["total"] == N - tab["not_grasped"]
    (row,) = res["closed_loop"]
    assert row["delay"] == 1.2
    for g in ("teleoperation", "autonomous"):
        ct = row[g]["completion_time"]
        assert ct["n"] == N and ct["ci_low"] <= ct["mean"] <= ct["ci_high"]
    doc = json.loads((out / "handrail" / "results.json").read_text())
    assert doc["paper_table1"]["AMM 6/16"]["correct"] == 28
    assert (out / "handrail" / "handrail_delay.png").exists() and (out / "handrail" / "model").is_dir()


def test_sweep_over_delay_and_threshold_scale(run, tmp_path):
    cfg = tiny_cfg(
        'sweep.params={"operator.delay" = {values = [1.2, 1.5]}, "predictor.threshold_scale" = {values = [1.0, 3.0]}}'
    )
    res = sweep.run(cfg, str(tmp_path), n_trials=2, chunk=8)
    assert res["n_points"] == 4 and len(res["summaries"]) == 4
    assert sorted(set(res["points"]["operator.delay"])) == [1.2, 1.5]
    assert sorted(set(res["points"]["predictor.threshold_scale"])) == [1.0, 3.0]
    assert all(np.isfinite(s["completion_time"]["mean"]) for s in res["summaries"])
    assert (tmp_path / "handrail-sweep" / "results.json").exists()
    # the sweep's loop runs the run's operator (the recipe's make_operator), not the plain one
    assert isinstance(pipeline.build(cfg).operator, handrail.ApproachOperator)
