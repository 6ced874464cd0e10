"""Bring your own work: demonstrations from plain arrays (the jaxtele.demos/1 converter), the
example round trip (a user npz fitted and used, an arbiter by import path, the run folder's
model and demonstrations, a second run that keeps the first, --model skipping the fit with the
same trials, results.load), and refusals that name the key."""

import contextlib
import importlib.util
import io
import json
import pathlib

import jax
import numpy as np
import pytest

from jaxtele.core import checkpoint
from jaxtele.core.tphsmm import Frames
from jaxtele.engine import config, pipeline, registry, results
from jaxtele.methods import arbitration, predictors
from jaxtele.recipes import builders
from jaxtele.sim import demos, trial
from jaxtele.sim import operators as ops

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "experiments" / "examples"


def _example(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_from_arrays_pads_ragged_demonstrations_and_fills_the_schema(tmp_path):
    rng = np.random.default_rng(0)
    paths = [rng.normal(size=(5, 3)), rng.normal(size=(3, 3))]
    origins = rng.normal(size=(2, 1, 3))
    d = demos.from_arrays(paths, origins, dt=0.02)
    assert d.positions.shape == (2, 5, 3) and d.lengths.tolist() == [5, 3]
    np.testing.assert_array_equal(d.positions[1, :3], paths[1])
    np.testing.assert_array_equal(d.positions[1, 3:], np.repeat(paths[1][-1:], 2, 0))  # edge padding
    np.testing.assert_array_equal(d.goals, [paths[0][-1], paths[1][-1]])  # the last valid sample
    np.testing.assert_array_equal(d.frames.A, np.broadcast_to(np.eye(3), (2, 1, 3, 3)))  # origins only: A = I
    assert d.success.all() and d.dt == 0.02
    demos.save_demos(tmp_path / "d.npz", d)
    back = demos.load_demos(tmp_path / "d.npz")
    for a, b in zip(back, d):
        if isinstance(a, Frames):
            np.testing.assert_array_equal(a.A, b.A) and np.testing.assert_array_equal(a.b, b.b)
        else:
            np.testing.assert_array_equal(a, b)
    full = demos.from_arrays(
        np.zeros((2, 4, 3)), Frames(np.broadcast_to(np.eye(3), (2, 1, 3, 3)), origins), 0.1, lengths=[4, 2]
    )
    assert full.lengths.tolist() == [4, 2]
    with pytest.raises(ValueError, match="positions"):
        demos.from_arrays(np.zeros((2, 4, 2)), origins, 0.1)
    with pytest.raises(ValueError, match="lengths"):
        demos.from_arrays(np.zeros((2, 4, 3)), origins, 0.1, lengths=[5, 1])


def test_import_paths_resolve_or_name_the_key(tmp_path):
    assert registry.resolve("intent", registry.ARBITERS) is builders.intent_arbiter
    fn = registry.resolve("belief_arbiter:make_arbiter", {}, base_dir=str(EXAMPLES))  # a module beside the config
    assert fn.__name__ == "make_arbiter"
    assert registry.resolve("jaxtele.recipes.builders:ioc_predictor", {}) is builders.ioc_predictor
    assert registry.resolve("ioc", registry.PREDICTORS) is builders.ioc_predictor
    for spec, msg in (
        ("nope", "neither a built-in name"),
        ("no_such_module_x:f", "cannot import"),
        ("jaxtele.recipes.builders:nope", "no attribute"),
        ("jaxtele:__version__", "not callable"),
    ):
        with pytest.raises(ValueError, match=msg):
            registry.resolve(spec, registry.ARBITERS, where="[arbiter] builder")
    cfg = config.loads('experiment = "reach"\n[arbiter]\nbuilder = "no_such_module_x:f"\n', "u.toml")
    with pytest.raises(ValueError, match=r"u.toml: \[arbiter\] builder: cannot import"):
        pipeline.builders_of(cfg)
    with pytest.raises(ValueError, match=r"\[arbiter\] params: \['alpha'\] are keys"):
        config.loads('experiment = "reach"\n[arbiter]\nparams = {alpha = 0.2}\n', "u.toml")
    with pytest.raises(ValueError, match=r"\[arbiter\] params: expected a table of finite floats"):
        config.loads('experiment = "reach"\n[arbiter]\nparams = {gain = "x"}\n', "u.toml")
    cfg = config.loads('experiment = "reach"\n[arbiter]\nparams = {power = 2}\n', "u.toml")
    assert pipeline.parameters(cfg)["arbiter.power"] == 2.0  # a traced parameter by name


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    out = tmp_path_factory.mktemp("byo")
    log = io.StringIO()
    with contextlib.redirect_stdout(log):  # the CLI prints to the sys.stdout of the moment
        got = _example("byo_run").main(["--out", str(out), "--tiny", "--trials", "4"])
    return out, got, log.getvalue()


def test_user_demonstrations_and_arbiter_run_and_the_folder_keeps_model_and_demos(example):
    out, got, log = example
    first = got["first"]
    doc = first.doc
    assert doc["schema"] == results.SCHEMAS["run"] and doc["kind"] == "run" and doc["join_key"] == "group"
    assert doc["config"]["demos"]["path"] == str(out / "my_demos.npz")
    assert doc["config"]["arbiter"]["builder"] == "belief_arbiter:make_arbiter"
    assert doc["config"]["predictor"]["builder"] == "heading_example:make_predictor"
    assert doc["config"]["predictor"]["params"] == {"kappa": 10.0}
    assert doc["config"]["n_trials"] == doc["n_trials"] == 4 and doc["config"]["physics"] == "kinematic"
    assert {"jaxlib", "mujoco-mjx", "numpy", "optax", "orbax-checkpoint"} <= set(doc["versions"])
    assert doc["provenance"]["argv"] and "git" in doc["provenance"]
    assert doc["intervals"]["time_wrong_assist"].startswith("bootstrap") and doc["intervals"]["success"] == "wilson"
    # the user's demonstrations were fitted: the folder keeps exactly them, and the model fitted on them
    mine = demos.load_demos(out / "my_demos.npz")
    kept = demos.load_demos(first.folder / "demos.npz")
    np.testing.assert_array_equal(kept.positions, mine.positions)
    first_log = log.split("; results: ", 1)[0]  # the first run's lines
    assert "demonstrations: 3 read from" in first_log and "recording" not in first_log
    model, meta = checkpoint.load(first.folder / "model")
    assert meta["experiment"] == "reach" and meta["settings"]["n_demos"] == 3
    assert meta["fit"]["demos"]["path"] == str(out / "my_demos.npz")
    # the import-path arbiter ran, and kept the recipe's groups: direct unassisted, assisted not
    t = first.trials
    alpha = np.asarray(t["mean_alpha"], float)
    groups = np.asarray(t["group"])
    assert np.all(alpha[groups == "direct"] == 0) and np.all(alpha[groups == "assisted"] > 0)
    assert {"goal", "goal_final", "mind_change"} <= set(t)


def test_model_reuse_skips_the_fit_gives_the_same_trials_and_keeps_the_first_run(example):
    out, got, log = example
    first, second = got["first"], got["second"]
    assert second.folder.name == "my_reach-2" and first.folder.name == "my_reach"
    second_log = log.split("; results: ", 1)[1]  # the second run's lines
    assert "exists (an earlier run, kept)" in second_log
    assert "model: read from" in second_log and "fitting" not in second_log
    assert (first.folder / "trials.csv").read_text() == (second.folder / "trials.csv").read_text()
    assert second.doc["config"]["model"]["path"] == str(first.folder)
    a, _ = checkpoint.load(first.folder / "model")
    b, meta = checkpoint.load(second.folder / "model")  # the loaded model, kept as used
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert meta["fit"]["loaded_from"] == str(first.folder / "model")


def test_results_load_round_trips_the_tables(example):
    _, got, _ = example
    r = got["first"]
    doc = json.loads((r.folder / "results.json").read_text())
    assert r.doc == doc
    t = r.trials
    groups = np.asarray(t["group"])
    for g in ("direct", "assisted"):
        for k in ("completion_time", "path_length"):
            vals = np.asarray(t[k], float)[groups == g]
            assert vals.mean() == pytest.approx(doc["metrics"][g][k]["mean"], rel=1e-7)
        assert np.asarray(t["success"], float)[groups == g].sum() == doc["metrics"][g]["success"]["successes"]
    with pytest.raises(ValueError, match="no results.json"):
        results.load(r.folder / "model")
    with pytest.raises(ValueError, match="holds a model of experiment"):
        pipeline.load_model(r.folder, experiment="pointing")


# ----------------------------------------------------------------------------- your own robot

ARM3 = """<mujoco model="arm3">
  <option timestep="0.002"><flag contact="disable"/></option>
  <worldbody>
    <site name="base" pos="0 0 0"/>
    <body name="link1" pos="0 0 0.1">
      <joint name="yaw" type="hinge" axis="0 0 1" range="-3 3"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.02" mass="1"/>
      <body name="link2" pos="0 0 0.1">
        <joint name="shoulder" type="hinge" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02" mass="0.5"/>
        <body name="link3" pos="0.25 0 0">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-2.5 2.5"/>
          <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02" mass="0.3"/>
          <site name="tip" pos="0.25 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="yaw_servo" joint="yaw" kp="60" kv="4"/>
    <position name="shoulder_servo" joint="shoulder" kp="60" kv="4"/>
    <position name="elbow_servo" joint="elbow" kp="40" kv="3"/>
  </actuator>
</mujoco>
"""

ARM_TOML = """experiment = "reach"
physics = "kinematic"
n_steps = 100
[task]
timeout = 2.0
[robot]
mjcf = "arm3.xml"
joints = ["yaw", "shoulder", "elbow"]
actuators = ["yaw_servo", "shoulder_servo", "elbow_servo"]
ee_site = "tip"
base_site = "base"
home = [0.0, -0.6, 1.4]
goal_low = [0.25, -0.15, 0.12]
goal_high = [0.40, 0.15, 0.12]
[demos]
path = "arm_demos.npz"
[model]
n_iter = 3
"""


def _tip(yaw, shoulder, elbow):
    # forward kinematics of ARM3 by hand: a rotation by q about +y takes x to (cos q, 0, -sin q)
    r = 0.25 * np.cos(shoulder) + 0.25 * np.cos(shoulder + elbow)
    z = 0.2 - 0.25 * np.sin(shoulder) - 0.25 * np.sin(shoulder + elbow)
    return np.array([r * np.cos(yaw), r * np.sin(yaw), z])


def test_a_users_mjcf_arm_runs_a_reach_through_the_config(tmp_path):
    from jaxtele.recipes import reach
    from jaxtele.sim import robots, trial

    (tmp_path / "arm3.xml").write_text(ARM3)
    (tmp_path / "arm.toml").write_text(ARM_TOML)
    cfg = config.load(tmp_path / "arm.toml")
    task = reach.make_task(cfg)
    assert task.scene.startswith("user:arm3-") and task.scene in robots.SCENES
    start = _tip(0.0, -0.6, 1.4)
    sample = task.sample(pipeline.trial_keys(cfg, 0, 1)[0])
    np.testing.assert_allclose(np.asarray(sample.ee_start[0]), start, atol=1e-9)  # the user's home pose
    g = np.asarray(sample.goals)
    assert np.all((g >= [0.25, -0.15, 0.12]) & (g <= [0.40, 0.15, 0.12])) and g.shape == (2, 3)
    # the user's demonstrations of this arm: minimum-jerk reaches from its home pose to objects in the box
    # (3 of them, the longest 81 samples: the shapes of the example's demonstrations, so that the
    # TP-HSMM fit reuses its compilation in this module)
    rng = np.random.default_rng(0)
    goals = np.column_stack([rng.uniform(0.25, 0.4, 3), rng.uniform(-0.15, 0.15, 3), np.full(3, 0.12)])
    paths = [
        start + (gl - start) * (10 * s**3 - 15 * s**4 + 6 * s**5)
        for gl, s in zip(goals, (np.linspace(0, 1, n)[:, None] for n in (81, 70, 64)))
    ]
    yaw = rng.uniform(-np.pi, np.pi, 3)
    A = np.stack([[[[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]]] for y in yaw])
    demos.save_demos(tmp_path / "arm_demos.npz", demos.from_arrays(paths, (A, goals[:, None]), 0.02))
    loop = pipeline.build(cfg)
    assert loop.task.scene == task.scene and loop.settings["n_demos"] == 3
    m = trial.run(loop, {}, pipeline.trial_keys(cfg, 0, 4), batch_size=4)
    assert m["success"].any() and np.all(m["path_length"] > 0)
    for old, bad, msg in (
        ('joints = ["yaw", "shoulder", "elbow"]', "joints = []", "joints: expected the arm's hinge"),
        ('ee_site = "tip"', 'ee_site = "nope"', "no site named 'nope'"),
        ("home = [0.0, -0.6, 1.4]", "home = [0.0]", "home: expected 3 values"),
    ):
        (tmp_path / "bad.toml").write_text(ARM_TOML.replace(old, bad))
        with pytest.raises(ValueError, match=msg):
            reach.make_task(config.load(tmp_path / "bad.toml"))


MY_EXPERIMENT = """
from jaxtele.engine import config
from jaxtele.recipes import Recipe, builders, reach


def run(cfg, n_trials, seed, out, progress, print_fn):
    cfg, n_trials, seed, _ = builders.start_run(cfg, n_trials, seed, out, print_fn, "my experiment")
    return {"name": cfg.name, "n_trials": n_trials, "task": reach.make_task(cfg).name, "alpha": cfg.arbiter.alpha,
            "repeats": cfg.analysis.repeats}


SCHEMA = reach.SCHEMA.extend({"analysis": {"repeats": config.Field(int, 2, config.positive, "runs per group")}}, name="mine")
RECIPE = Recipe(name="mine", make_task=reach.make_task, fit=builders.fit_tphsmm, make_predictor=builders.tphsmm_predictor,
                make_arbiter=builders.confidence_switch_arbiter, make_assistant=builders.tphsmm_assistant, run=run, key_split=3,
                categorical=reach.RECIPE.categorical, schema=SCHEMA)
NOT_A_RECIPE = 3
NO_SCHEMA = RECIPE._replace(schema="reach")
"""


def test_an_experiment_by_import_path_brings_its_own_schema_and_runs(tmp_path):
    from jaxtele import recipes
    from jaxtele.recipes import reach

    (tmp_path / "my_experiment_15.py").write_text(MY_EXPERIMENT)
    (tmp_path / "mine.toml").write_text('experiment = "my_experiment_15:RECIPE"\n[arbiter]\nalpha = 0.25\n')
    cfg = config.load(tmp_path / "mine.toml")
    assert cfg.experiment == "my_experiment_15:RECIPE" and cfg.arbiter.alpha == 0.25 and cfg.name == "mine"
    assert cfg.schema is registry.get("my_experiment_15:RECIPE").schema and cfg.schema.name == "mine"
    assert cfg.analysis.repeats == 2  # its own key, its default
    assert cfg.analysis.fractions == tuple(reach.SCHEMA["analysis"]["fractions"].default)  # the built-in's keys
    assert set(cfg.as_dict()["analysis"]) == {"fractions", "repeats"}
    assert set(pipeline.parameters(cfg)) == set(pipeline.parameters(config.loads('experiment = "reach"\n')))
    assert "repeats (int) = 2" in config.describe("my_experiment_15:RECIPE")
    mine = config.loads(
        'experiment = "my_experiment_15:RECIPE"\n[analysis]\nrepeats = 5\n', "m.toml", base_dir=tmp_path
    )
    assert mine.analysis.repeats == 5 and mine.replace(**{"analysis.repeats": 3}).analysis.repeats == 3
    assert config.apply_sets(mine, ["analysis.repeats=4"]).analysis.repeats == 4
    for value, msg in (
        ("0", r"m.toml: \[analysis\] repeats: expected > 0"),
        ('"two"', r"m.toml: \[analysis\] repeats: expected int, got str"),
        ("1.5", r"m.toml: \[analysis\] repeats: expected int, got float"),
    ):
        with pytest.raises(ValueError, match=msg):
            config.loads(
                f'experiment = "my_experiment_15:RECIPE"\n[analysis]\nrepeats = {value}\n', "m.toml", base_dir=tmp_path
            )
    with pytest.raises(ValueError, match=r"m.toml: \[analysis\] repeat: unknown key"):
        config.loads('experiment = "my_experiment_15:RECIPE"\n[analysis]\nrepeat = 5\n', "m.toml", base_dir=tmp_path)
    # the built-in experiment's schema is not changed by the one built on it
    assert "repeats" not in reach.SCHEMA["analysis"]
    with pytest.raises(ValueError, match=r"r.toml: \[analysis\] repeats: unknown key"):
        config.loads('experiment = "reach"\n[analysis]\nrepeats = 5\n', "r.toml")
    res = recipes.run(cfg, n_trials=2)
    assert res == {"name": "mine", "n_trials": 2, "task": "reach", "alpha": 0.25, "repeats": 2}
    assert config.loads(config.to_toml(cfg), "mine.toml", base_dir=tmp_path) == cfg
    for attr, msg in (
        ("NO_SCHEMA", "brings no config schema"),
        ("NOT_A_RECIPE", "is not a jaxtele.recipes.Recipe"),
        ("NOPE", "has no attribute"),
    ):
        with pytest.raises(ValueError, match=msg):
            config.loads(f'experiment = "my_experiment_15:{attr}"\n', "x.toml", base_dir=tmp_path)


def test_the_shipped_example_robot_config_builds_its_reach():
    from jaxtele.recipes import reach

    cfg = config.load(EXAMPLES / "my_arm.toml")
    assert cfg.robot.mjcf == str(EXAMPLES / "arm3.xml") and cfg.physics == "auto"
    task = reach.make_task(cfg)
    sample = task.sample(pipeline.trial_keys(cfg, 0, 1)[0])
    np.testing.assert_allclose(np.asarray(sample.ee_start[0]), _tip(0.0, -0.6, 1.4), atol=1e-9)
    assert (EXAMPLES / "arm3.xml").read_text().split("-->", 1)[1].strip() == ARM3.strip()  # the test's arm


def test_trial_goals_are_the_goals_the_trials_recorded(example):
    out, got, _ = example
    first = got["first"]
    cfg = config.load(out / "my_reach.toml").replace(seed=first.doc["seed"])
    loop = pipeline.build(cfg)  # the fit is cached from the example's first run
    goals = pipeline.trial_goals(loop, pipeline.trial_keys(cfg, 0, first.doc["n_trials"]))
    recorded = np.asarray(first.trials["goal"], float)[np.asarray(first.trials["group"]) == "direct"]
    np.testing.assert_array_equal(goals, recorded.astype(int))


def test_a_loop_of_your_own_runs_through_the_one_driver():
    """experiments/examples/own_loop.py at a tiny size: its loop (the position loop's stages with a
    fixture stage of its own) runs through the driver; stiffness 0 is the position loop with a
    fixed alpha of 0 on the same trials; a stiffness scales the command's part across
    the line to the most likely goal (NumPy on the records); the soft gradient is finite."""
    ex = _example("own_loop")
    res, grad = ex.main(["--trials", "2", "--steps", "40"])
    m0, r0 = res[0.0]
    want_m, want_r, _ = trial.run_trials(
        jax.random.PRNGKey(0),
        ex.make_loop().task,
        ops.OperatorParams(),
        # the loop's beta is a traced value of the driver's float dtype
        lambda s: predictors.distance_predictor(s.goals, np.asarray(ex.BETA, float)),
        arbitration.fixed(0.0),
        2,
        device=ops.vr_controller(),
        physics="kinematic",
        n_steps=40,
        return_records=True,
    )
    # the same trials in another batch shape (6 evaluations vs 2): equal to the last float64 digit
    for name in ("ee", "operator_cmd", "command", "probs"):
        np.testing.assert_allclose(getattr(r0, name), getattr(want_r, name), rtol=1e-12, atol=1e-12, err_msg=name)
    for name in ("completion_time", "path_length"):
        np.testing.assert_allclose(m0[name], want_m[name], rtol=1e-12, err_msg=name)
    np.testing.assert_array_equal(m0["success"], want_m["success"])
    goals = np.asarray(
        trial.sample_scenes(ex.make_loop().task, trial.trial_keys(jax.random.PRNGKey(0), 0, 2)).goals, np.float64
    )
    for s in (0.5, 0.9):
        _, r = res[s]
        ee, cmd = np.asarray(r.ee, np.float64), np.asarray(r.operator_cmd, np.float64)
        goal = np.take_along_axis(goals, np.argmax(np.asarray(r.probs), -1)[..., None], 1)  # (2, T, 3)
        u = (goal - ee) / np.linalg.norm(goal - ee, axis=-1, keepdims=True)
        delta = cmd - ee
        across = delta - np.sum(delta * u, -1, keepdims=True) * u
        np.testing.assert_allclose(r.command, cmd - s * across, atol=2e-6)
        np.testing.assert_allclose(r.alpha, s, rtol=1e-6)
    assert np.isfinite(float(grad))
