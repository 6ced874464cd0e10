"""Experiment recipes at tiny size (kinematic physics), the results schema, determinism, atomic
writes, the invariants of the groups (the same trials; direct groups are unassisted; paper 001's
alphas follow eq 13 / 14 on the recorded beliefs), and the statistics against scipy / NumPy
references."""

import json
import math
import sys

import jax
import numpy as np
import pytest
from scipy import stats

from jaxtele import recipes
from jaxtele.engine import config, pipeline, registry, report, results
from jaxtele.recipes import peg_in_hole, pointing, reach
from jaxtele.sim import skeleton, tasks, trial

STAT_KEYS = {
    "mean": {"kind", "mean", "std", "n", "ci_low", "ci_high", "level"},
    "proportion": {"kind", "mean", "n", "successes", "ci_low", "ci_high", "level"},
}
TEST_KEYS = {"name", "metric", "a", "b", "n", "mean_diff", "std_diff", "ci_low", "ci_high", "t", "p", "alternative"}
TOP_KEYS = {
    "schema",
    "name",
    "experiment",
    "config",
    "seed",
    "n_trials",
    "versions",
    "device",
    "created",
    "physics",
    "wall_seconds",
    "metrics",
    "tests",
    "curves",
    "figures",
    "trials_csv",
}
N = 6


def tiny(name, **over):
    # 3 s trials (4 s pointing), 2 chunks (one padded)
    cfg = config.load(name).replace(
        physics="kinematic", batch_size=4, n_steps=150, **{"demos.n_demos": 3, "model.n_iter": 3}
    )
    if name == "pointing":
        cfg = cfg.replace(n_steps=200, **{"model.horizon": 60})
    if name == "peg_in_hole":
        cfg = cfg.replace(**{"arbiter.alphas": [0.0, 0.5]})
    return cfg.replace(**over)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    return out, {
        name: recipes.run(tiny(name), n_trials=N, seed=3, out=out) for name in ("reach", "peg_in_hole", "pointing")
    }


def _check_stat(s):
    assert set(s) == STAT_KEYS[s["kind"]]
    assert s["ci_low"] <= s["mean"] <= s["ci_high"] and s["n"] == N


@pytest.mark.parametrize(
    "name, groups, figures",
    [
        ("reach", {"direct", "assisted", "hindsight"}, {"fig4_cases.png", "accuracy_vs_fraction.png", "headline.png"}),
        ("peg_in_hole", {"alpha=0", "alpha=0.5", "hindsight"}, {"fig7_insertion_boxplot.png", "headline.png"}),
        ("pointing", {"no_assist", "sigmoid", "step", "hindsight"}, {"fig8_ioc_minus_distance.png", "headline.png"}),
    ],
)
def test_shipped_config_runs_and_writes_the_documented_schema(runs, name, groups, figures):
    out, res = runs
    folder = out / name
    doc = json.loads((folder / "results.json").read_text())
    assert TOP_KEYS <= set(doc) and doc["schema"] == results.SCHEMA
    assert doc["experiment"] == name and doc["seed"] == 3 and doc["n_trials"] == N
    assert {"jaxtele", "jax", "mujoco", "python"} <= set(doc["versions"]) and doc["device"]["platform"] == "cpu"
    assert doc["config"]["physics"] == "kinematic" and doc["config"]["demos"]["n_demos"] == 3
    assert set(doc["metrics"]) == groups and set(doc["figures"]) == figures
    for g in groups:
        for key in ("success", "completion_time", "path_length"):
            _check_stat(doc["metrics"][g][key])
        assert doc["metrics"][g]["success"]["kind"] == "proportion"
    for t in doc["tests"]:
        assert set(t) == TEST_KEYS and 0 <= t["p"] <= 1
    for f in figures:
        assert (folder / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = (folder / "trials.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[:2] == ["group", "trial"] and "completion_time" in header
    if name != "peg_in_hole":  # one goal there: nothing to condition on
        assert header[2:5] == ["goal", "goal_final", "mind_change"], header
    assert len(rows) == 1 + N * len(groups)
    # the csv holds the same numbers as the summary
    col = header.index("completion_time")
    g0 = sorted(groups)[0]
    vals = [float(r.split(",")[col]) for r in rows[1:] if r.split(",")[0] == g0]
    assert np.mean(vals) == pytest.approx(doc["metrics"][g0]["completion_time"]["mean"], rel=1e-6)


def test_paired_groups_share_trials(runs):
    _, res = runs
    # Table I's layout: three paired comparisons, each for time and distance (one-sided), then each
    # of them against hindsight optimisation (two-sided)
    tests = res["pointing"]["tests"]
    metrics = ("completion_time", "path_length")
    table_i = [("no_assist", "sigmoid"), ("no_assist", "step"), ("step", "sigmoid")]
    want = [(a, b, m, "greater") for a, b in table_i for m in metrics]
    want += [(g, "hindsight", m, "two-sided") for g in ("no_assist", "sigmoid", "step") for m in metrics]
    assert [(t["a"], t["b"], t["metric"], t["alternative"]) for t in tests] == want
    assert "No Assist to Sigmoid" in res["pointing"]["table_i"]
    cases = res["reach"]["curves"]["fig4_cases"]
    assert cases["probs"].shape[0] == 3 and np.allclose(cases["probs"].sum(-1), 1.0, atol=1e-4)
    tg = cases["true_goal"]
    assert (tg[0] == 0).all() and (tg[1] == 1).all() and tg[2, 0] == 0 and tg[2, -1] == 1  # mind change


def test_same_seed_same_numbers_and_a_failed_run_keeps_the_previous_result(runs, tmp_path, monkeypatch):
    out, res = runs
    again = recipes.run(tiny("peg_in_hole"), n_trials=N, seed=3, out=tmp_path)
    a = json.loads((out / "peg_in_hole" / "results.json").read_text())["metrics"]
    b = json.loads((tmp_path / "peg_in_hole" / "results.json").read_text())["metrics"]
    assert a == b
    assert (out / "peg_in_hole" / "trials.csv").read_text() == (tmp_path / "peg_in_hole" / "trials.csv").read_text()
    before = {p.name: p.read_bytes() for p in (tmp_path / "peg_in_hole").iterdir() if p.is_file()}

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(report, "fig7_insertion", boom)
    with pytest.raises(RuntimeError, match="disk full"):  # fails after the trials, at the figure
        recipes.run(tiny("peg_in_hole"), n_trials=N, seed=3, out=tmp_path)
    assert {p.name: p.read_bytes() for p in (tmp_path / "peg_in_hole").iterdir() if p.is_file()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["peg_in_hole"]  # no temporary folder left
    assert again["metrics"].keys() == res["peg_in_hole"]["metrics"].keys()


def test_write_run_replaces_atomically(tmp_path):
    results.write_run(tmp_path, "x", {"a": 1}, {"g": {"m": np.arange(3.0)}})
    results.write_run(tmp_path, "x", {"a": 2}, {"g": {"m": np.arange(2.0)}})
    assert json.loads((tmp_path / "x" / "results.json").read_text())["a"] == 2
    assert len((tmp_path / "x" / "trials.csv").read_text().splitlines()) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]


# ----------------------------------------------------------------------------- statistics


def test_mean_ci_matches_scipy_t_interval():
    x = np.random.default_rng(0).normal(2.0, 1.5, size=17)
    s = results.mean_ci(x)
    lo, hi = stats.t.interval(0.95, 16, loc=x.mean(), scale=stats.sem(x))
    assert s["mean"] == pytest.approx(x.mean()) and s["std"] == pytest.approx(x.std(ddof=1))
    assert (s["ci_low"], s["ci_high"]) == pytest.approx((lo, hi))
    one = results.mean_ci([3.0])
    assert one["ci_low"] == one["ci_high"] == 3.0
    with pytest.raises(ValueError, match="x: expected a non-empty finite array"):
        results.mean_ci([1.0, math.nan])


@pytest.mark.parametrize("k, n", [(0, 10), (7, 10), (10, 10), (512, 1000)])
def test_wilson_interval_against_the_closed_form(k, n):
    z = 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    s = results.wilson_ci(k, n)
    assert s["mean"] == p and (s["ci_low"], s["ci_high"]) == pytest.approx(
        (max(centre - half, 0), min(centre + half, 1))
    )
    if k == 0:
        assert s["ci_high"] == pytest.approx(0.2775, abs=1e-4)  # the textbook value for 0 / 10


def test_paired_ttest_matches_numpy_reference():
    rng = np.random.default_rng(1)
    a = rng.normal(5.0, 1.0, 25)
    b = a - 0.3 + rng.normal(0, 0.5, 25)
    r = results.paired_ttest(a, b, "greater")
    d = a - b
    t = d.mean() / (d.std(ddof=1) / np.sqrt(d.size))
    assert r["t"] == pytest.approx(t) and r["p"] == pytest.approx(stats.t.sf(t, d.size - 1))
    assert results.paired_ttest(a, b, "less")["p"] == pytest.approx(1 - r["p"])
    assert r["mean_diff"] == pytest.approx(d.mean()) and r["ci_low"] < d.mean() < r["ci_high"]
    const = results.paired_ttest([2.0, 3.0], [1.0, 2.0], "greater")
    assert const["p"] == 0.0 and np.isfinite(const["mean_diff"])


def test_summarize_and_accuracy_curve_against_loops():
    m = {"ok": np.array([True, False, True, True]), "t": np.array([1.0, 2.0, 3.0, 4.0])}
    s = results.summarize(m)
    assert s["ok"]["kind"] == "proportion" and s["ok"]["successes"] == 3 and s["t"]["kind"] == "mean"
    rng = np.random.default_rng(2)
    probs = rng.dirichlet(np.ones(3), size=(5, 20))
    truth = rng.integers(0, 3, size=(5, 20))
    k_end = np.array([19, 10, 0, 5, 13])
    fr = np.array([0.0, 0.33, 0.5, 1.0])
    got = report.accuracy_curve(probs, truth, k_end, fr)
    for i in range(5):
        for j, f in enumerate(fr):
            k = int(math.floor(f * k_end[i]))
            assert got[i, j] == (np.argmax(probs[i, k]) == truth[i, k])


# ----------------------------------------------------------------------------- group invariants


def _group_records(name, groups, n=4):
    cfg = tiny(name, seed=3)  # the runs' seed: the fitted model is shared
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, n)
    cats = recipes.get(name).categorical
    return loop, {
        g: trial.run(loop, pipeline.encode(cats, v), keys, batch_size=4, with_records=True) for g, v in groups.items()
    }


@pytest.fixture(scope="module")
def pointing_groups():
    return _group_records("pointing", pointing.GROUPS)


@pytest.fixture(scope="module")
def reach_groups():
    return _group_records("reach", reach.GROUPS)


@pytest.mark.parametrize("which", ["pointing", "reach"])
def test_every_group_sees_the_same_trials(which, pointing_groups, reach_groups):
    _, out = pointing_groups if which == "pointing" else reach_groups
    (_, r0, s0), *rest = out.values()
    for _, r, s in rest:
        for a, b in zip(jax_leaves(s0), jax_leaves(s)):  # scenes: start poses, goals, frames
            np.testing.assert_array_equal(a, b)
        # the operator's draws: its first command (before any assistance can act) and its goal
        np.testing.assert_array_equal(r0.operator_cmd[:, 0], r.operator_cmd[:, 0])
        np.testing.assert_array_equal(r0.true_goal, r.true_goal)


def jax_leaves(tree):
    return jax.tree_util.tree_leaves(tree)


@pytest.mark.parametrize("which, group", [("pointing", "no_assist"), ("reach", "direct")])
def test_unassisted_groups_have_alpha_zero_and_pass_the_operator_through(which, group, pointing_groups, reach_groups):
    _, out = pointing_groups if which == "pointing" else reach_groups
    _, rec, _ = out[group]
    assert np.all(np.asarray(rec.alpha) == 0.0)
    np.testing.assert_array_equal(rec.command, rec.operator_cmd)


def _gate_open(rec, gate):
    step = np.linalg.norm(np.diff(np.asarray(rec.ee, np.float64), axis=1), axis=-1)
    travelled = np.concatenate([np.zeros(step.shape[0])[:, None], np.cumsum(step, axis=1)], axis=1)
    return travelled >= gate


def test_sigmoid_and_step_alphas_follow_eq_13_and_14_on_the_recorded_beliefs(pointing_groups):
    loop, out = pointing_groups
    b = loop.base
    for g in ("sigmoid", "step"):
        _, rec, _ = out[g]
        intent = np.max(np.asarray(rec.probs, np.float64), axis=-1)
        if g == "sigmoid":  # eq 13: alpha' = 1 / (1 + exp(-a (1 - I) + o)); ours alpha = 1 - alpha'
            alpha_paper = 1.0 / (1.0 + np.exp(-b["arbiter.sigmoid_a"] * (1.0 - intent) + b["arbiter.sigmoid_o"]))
        else:  # eq 14: alpha' = 1 if I < threshold else c
            alpha_paper = np.where(intent < b["arbiter.step_threshold"], 1.0, b["arbiter.step_c"])
        want = np.minimum(1.0 - alpha_paper, 1.0 - b["arbiter.alpha_min"])
        want = np.where(_gate_open(rec, b["arbiter.gate_distance"]), want, 0.0)
        assert np.any(want > 0), g  # the test sees assistance
        np.testing.assert_allclose(rec.alpha, want, atol=1e-5, err_msg=g)


# ----------------------------------------------------------------------------- paper 001's pointing setup


def test_hold_breaks_on_a_hand_made_trajectory():
    T, F = True, False
    within = np.array(
        [
            [F, T, T, F, T, T, T, T],  # one exit, then a hold to the end
            [F, F, F, F, F, F, F, F],  # never in
            [T, F, T, F, T, F, F, F],  # three exits ...
            [T, F, T, F, T, F, F, F],
        ]
    )  # ... of which one before its end at step 2
    k_end = np.array([7, 7, 7, 2])
    np.testing.assert_array_equal(pointing.hold_breaks(within, k_end), [1, 0, 3, 1])


def test_hold_breaks_are_pointing_metrics(runs):
    _, res = runs
    m = res["pointing"]["metrics"]["no_assist"]
    assert m["hold_broken"]["kind"] == "proportion" and m["hold_breaks"]["kind"] == "mean"
    assert "hold broken" in res["pointing"]["table"]
    assert res["pointing"]["setup"] == {"layout": "scene", "blend": "cartesian", "skeleton": None}


def test_pointing_options_default_to_the_old_loop():
    cfg = config.load("pointing")
    t = cfg.task
    assert pointing.make_task(cfg) == tasks.pointing(
        goal_jitter=t.goal_jitter, radius=t.radius, hold_time=t.hold_time, timeout=t.timeout
    )
    assert pipeline.parameters(cfg)["predictor.beta"] == 5.0  # eq 11's distance prior is on


def test_pointing_options_select_paper001s_setup(monkeypatch):
    cfg = config.load("pointing").replace(
        **{
            "task.layout": "paper001",
            "task.blend": "joint",
            "task.skeleton": True,
            "task.skeleton_bias_var": 0.01,
            "task.skeleton_noise_var": 0.03,
        }
    )
    task = pointing.make_task(cfg)
    assert task.blend == "joint" and task.params["layout"] == "paper001"
    sk = task.joint_input
    assert isinstance(sk, skeleton.Skeleton) and sk.noise == skeleton.SkeletonNoise(0.01, 0.03, 0.5)
    seen = []
    monkeypatch.setattr(pointing.builders, "fit_ioc", lambda key, demos, model, t: seen.append(t))
    pointing.fit(None, cfg.demos, cfg.model, task)
    np.testing.assert_array_equal(np.asarray(seen[0].params["goals"]), tasks.POINTING_TRAIN_GOALS)
    with pytest.raises(ValueError, match="skeleton"):
        pointing.make_task(cfg.replace(**{"task.blend": "cartesian"}))


# ----------------------------------------------------------------------------- peg-in-hole: the task options and the assistance target's error


def test_peg_setup_reports_the_assist_target_error_beside_the_clearance(runs):
    out, res = runs
    setup = json.loads((out / "peg_in_hole" / "results.json").read_text())["setup"]
    # all off in the shipped config: the schema's defaults (the one home of the defaults)
    assert setup["options"] == {k: peg_in_hole.SCHEMA["task"][k].default for k in peg_in_hole.PERTURBATION_OPTIONS}
    assert setup["options"]["contacts"] is False and setup["options"]["wrist_aim_std"] == 0.0
    a = setup["assist_target"]
    assert a["radial_clearance"] == pytest.approx(0.016 - 0.012, abs=1e-12)  # bore half-width - peg radius (MJCF)
    for k in ("error_total", "error_lateral", "error_axial"):
        assert a[k]["n"] == N and 0 <= a[k]["median"] <= a[k]["p90"] <= a[k]["max"]
    assert a["error_lateral"]["max"] <= a["error_total"]["max"] + 1e-12


def test_peg_assist_target_error_against_a_direct_computation():
    from jaxtele.core import tphsmm
    from jaxtele.methods import assistance

    cfg = tiny("peg_in_hole")
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, 3)
    err = peg_in_hole.assist_target_error(loop, keys)
    np.testing.assert_allclose(err["total"] ** 2, err["lateral"] ** 2 + err["axial"] ** 2, rtol=1e-6)
    s = loop.task.sample(jax.random.split(keys[1])[0])
    goal = np.asarray(s.goals[0])
    mu = np.asarray(assistance.tphsmm_assist_commands(loop.model, tphsmm.paper_frames(s.goal_frames), s.goals[0], 3))[0]
    np.testing.assert_allclose(err["total"][1], np.linalg.norm(mu - goal), rtol=1e-6)
    assert peg_in_hole.make_task(cfg) == tasks.peg_in_hole(
        left_jitter=cfg.task.left_jitter,
        start_jitter=cfg.task.start_jitter,
        near_radius=cfg.task.near_radius,
        timeout=cfg.task.timeout,
        lateral_tolerance=cfg.task.lateral_tolerance,
    )  # options off: the old task


def test_register_module_takes_the_modules_parts_by_name_and_the_rest_by_keyword(monkeypatch):
    import types

    from jaxtele.core.static import FrozenMap
    from jaxtele.recipes import builders, collimator

    monkeypatch.setattr(registry, "RECIPES", dict(registry.RECIPES))
    # the shipped registrations against the fields spelled out
    assert reach.RECIPE == recipes.Recipe(
        name="reach",
        make_task=reach.make_task,
        fit=builders.fit_tphsmm,
        make_predictor=builders.tphsmm_predictor,
        make_arbiter=builders.switch_or_hindsight_arbiter,
        make_assistant=builders.tphsmm_or_goal_assistant,
        run=reach.run,
        key_split=3,
        categorical=FrozenMap({"arbiter.method": ("confidence_switch", "hindsight")}),
        schema=reach.SCHEMA,
    )
    assert pointing.RECIPE.categorical == FrozenMap(
        {"arbiter.method": ("none", "sigmoid", "step", "hindsight"), "predictor.method": ("ioc", "true_goal")}
    )
    assert pointing.RECIPE.make_predictor is pointing.ioc_or_true_goal_predictor
    assert pointing.RECIPE.make_arbiter is builders.intent_or_hindsight_arbiter
    assert collimator.RECIPE.our_values is collimator.OUR_VALUES and collimator.RECIPE.schema is collimator.SCHEMA
    assert collimator.RECIPE[3:6] == (None, None, None) and collimator.RECIPE.physics == ("kinematic",)

    mod = types.ModuleType("my_package.my_recipe")
    mod.make_task, mod.fit, mod.run, mod.SCHEMA = reach.make_task, peg_in_hole.fit, reach.run, reach.SCHEMA
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    with pytest.raises(
        ValueError, match=r"my_recipe: expected the recipe's make_predictor, make_arbiter, make_assistant"
    ):
        registry.register_module(mod.__name__)
    got = registry.register_module(mod.__name__, fit=builders.fit_ioc, key_split=4, **builders.INTENT_OR_HINDSIGHT_LOOP)
    assert got.name == "my_recipe" and registry.get("my_recipe") is got
    assert (got.make_task, got.run, got.schema) == (reach.make_task, reach.run, reach.SCHEMA)
    assert got.fit is builders.fit_ioc and got.key_split == 4  # a keyword wins over the module's part
    assert got.make_predictor is builders.ioc_predictor and got.make_operator is None
    own = registry.register_module(mod.__name__, build_loop=collimator.RECIPE.build_loop)
    assert own[3:6] == (None, None, None) and own.build_loop is collimator.RECIPE.build_loop
    mine = registry.register_module(mod.__name__, build_loop=own.build_loop, make_assistant=builders.goal_assistant)
    assert mine[3:6] == (None, None, builders.goal_assistant)  # a builder it names stays
    del mod.run
    with pytest.raises(ValueError, match="expected the recipe's run"):
        registry.register_module(mod.__name__, build_loop=collimator.RECIPE.build_loop)
    with pytest.raises(ValueError, match="module: expected the name of an imported module"):
        registry.register_module("no_such_module_here")


def test_recipe_run_is_the_head_and_tail_of_every_run():
    import inspect

    from jaxtele.recipes import builders

    seen, lines = [], []

    def experiment(run):
        seen.append(run)
        run.say("inside")
        return {"metrics": {"g": 1.5}, "table": "t"}, {"g": {"x": np.arange(run.n_trials, dtype=float)}}, {}

    run = builders.recipe_run(
        experiment, "{cfg.name}: {n_trials} trials, {cfg.demos.n_demos} demos", physics="kinematic"
    )
    assert inspect.signature(run) == inspect.signature(recipes.run) == builders.RUN_SIGNATURE
    assert run.__module__ == __name__ and run.__name__ == "run"
    cfg = config.load("reach").replace(physics="mjx", n_trials=9, seed=1)
    res = run(cfg, 5, seed=7, print_fn=lines.append, progress=True)
    assert lines == ["reach: 5 trials, 15 demos", "inside"]  # the forced physics: no "physics auto" line
    (ctx,) = seen
    assert (ctx.cfg.physics, ctx.cfg.n_trials, ctx.cfg.seed) == ("kinematic", 5, 7)
    assert (ctx.n_trials, ctx.seed, ctx.progress) == (5, 7, True) and ctx.say == lines.append
    assert res["physics"] == res["config"]["physics"] == "kinematic" and res["config"]["n_trials"] == 5
    assert (res["kind"], res["name"], res["seed"], res["n_trials"]) == ("run", "reach", 7, 5)
    assert res["metrics"] == {"g": 1.5} and res["table"] == "t" and "out" not in res
    assert list(res)[-2:] == ["metrics", "table"] and 0 <= res["wall_seconds"] and ctx.t0 > 0
    # the config's values where none are given; silent without a print function
    lines.clear()
    res = run(cfg.replace(physics="kinematic"))
    assert (res["n_trials"], res["seed"], seen[-1].progress, lines) == (9, 1, False, [])
    run(cfg, print_fn=lines.append)
    assert lines == ["reach: 9 trials, 15 demos", "inside"]
    assert seen[-1].say("ignored") is None
    with pytest.raises(ValueError, match="n_trials: expected an integer >= 1, got 0"):
        run(cfg, 0)
    with pytest.raises(TypeError):
        run(cfg, 5, 7, None, False, None, "one too many")


def test_metric_columns_take_units_from_the_one_table_unless_told():
    from jaxtele.recipes import builders, collimator

    assert peg_in_hole.TABLE == (
        ("success", "inserted", ""),
        ("phase_insertion", "insertion phase", "s"),
        ("completion_time", "completion time", "s"),
        ("path_length", "path length", "m"),
    )
    got = builders.metric_columns(
        "grasp_failures", "path_length", labels={"path_length": "x"}, units={"path_length": "km"}
    )
    assert got == (("grasp_failures", "grasp failures", ""), ("path_length", "x", "km"))
    assert builders.metric_columns() == ()
    rows = {k: (label, unit) for k, label, unit in collimator.TABLE}
    assert rows["phase_removal"] == ("removal, " + collimator.CENSORED, "s")
    assert rows["phase_removal_complete"] == ("removal: trials that completed it", "")
    assert rows["fight_work"] == ("HSC: work against u_A", "J") and rows["lift_jams"] == ("lift jams", "")
    assert [k for k, _, _ in collimator.TABLE][:4] == [
        "success",
        "phase_grasping_complete",
        "phase_grasping",
        "phase_grasping_completed",
    ]
