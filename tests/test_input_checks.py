"""Inputs checked against what the experiment expects before any fit: demonstrations at another
scale (millimetres for metres) or recorded for another task, a physics the experiment does not run on."""

import jax
import numpy as np
import pytest

from jaxtele import cli
from jaxtele.engine import config, pipeline, registry
from jaxtele.sim import demos as sim_demos
from jaxtele.sim import trial


def _straight_demos(task, n=4, T=30, scale=1.0, name=None):
    """n straight reaches from the start to the told goal of n scenes of the task (metres * scale)."""
    keys = jax.random.split(jax.random.PRNGKey(7), n)
    pos, frames = [], []
    for k in keys:
        s = task.sample(k)
        start = np.asarray(s.ee_start, np.float64)[int(s.arm)]
        goal = np.asarray(s.goals, np.float64)[int(s.goal_index)]
        pos.append(start + np.linspace(0.0, 1.0, T)[:, None] * (goal - start))
        frames.append(np.asarray(s.goal_frames.b, np.float64)[int(s.goal_index)])
    return sim_demos.from_arrays(
        np.stack(pos) * scale, np.stack(frames) * scale, 0.02, task=task.name if name is None else name
    )


def _no_fit(monkeypatch, experiment):
    recipe = registry.get(experiment)

    def refuse(*args):
        raise AssertionError("the fit ran before the demonstrations were checked")

    monkeypatch.setitem(registry.RECIPES, experiment, recipe._replace(fit=refuse))


def test_workspace_extent_equals_a_brute_force_bounding_box():
    task = registry.get("reach").make_task(config.load("reach"))
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    pts = []
    for k in keys:  # one scene at a time, float64 NumPy
        s = task.sample(k)
        pts += list(np.asarray(s.goals, np.float64)) + [np.asarray(s.ee_start, np.float64)[int(s.arm)]]
    pts = np.array(pts)
    assert pipeline.workspace_extent(task, 8) == pytest.approx(np.linalg.norm(pts.max(0) - pts.min(0)), rel=1e-6)
    d = _straight_demos(task)
    valid = np.concatenate([p[:n] for p, n in zip(d.positions, d.lengths)])
    assert pipeline.demos_extent(d) == pytest.approx(np.linalg.norm(valid.max(0) - valid.min(0)), rel=1e-12)


def test_demonstrations_in_millimetres_are_refused_naming_the_file_and_scale(tmp_path, monkeypatch):
    cfg = config.load("reach")
    task = registry.get("reach").make_task(cfg)
    pipeline.check_demos_for_task(_straight_demos(task), task)  # metres: accepted
    for own in ("user", "my_reach"):  # names of one's own: accepted
        pipeline.check_demos_for_task(_straight_demos(task, name=own), task)
    mm = tmp_path / "reach_mm.npz"
    sim_demos.save_demos(mm, _straight_demos(task, scale=1000.0))
    _no_fit(monkeypatch, "reach")
    pipeline.fitted.cache_clear()
    with pytest.raises(ValueError) as e:
        pipeline.fit(cfg.replace(**{"demos.path": str(mm)}))
    msg = str(e.value)
    assert str(mm) in msg and "millimetres" in msg and "times the reach task's workspace" in msg
    ratio = float(msg.split("), ")[1].split(" times")[0])
    d = sim_demos.load_demos(mm)
    assert ratio == pytest.approx(pipeline.demos_extent(d) / pipeline.workspace_extent(task), rel=1e-2)
    assert 300 < ratio < 3000
    sim_demos.save_demos(tmp_path / "cm.npz", _straight_demos(task, scale=100.0))
    with pytest.raises(ValueError, match="centimetres"):
        pipeline.fit(cfg.replace(**{"demos.path": str(tmp_path / "cm.npz")}))


def test_reach_demonstrations_given_to_pointing_are_refused(tmp_path, monkeypatch, capsys):
    reach_task = registry.get("reach").make_task(config.load("reach"))
    f = tmp_path / "reach_demos.npz"
    sim_demos.save_demos(f, _straight_demos(reach_task))
    _no_fit(monkeypatch, "pointing")
    pipeline.fitted.cache_clear()
    cfg = config.load("pointing").replace(**{"demos.path": str(f)})
    with pytest.raises(ValueError, match="recorded for the 'reach' task, not for this experiment's 'pointing' task"):
        pipeline.fit(cfg)
    monkeypatch.setenv("JAXTELE_COMPILATION_CACHE", "0")
    assert cli.main(["run", "pointing", "--demos", str(f), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "'reach'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "pointing").exists()


@pytest.mark.parametrize(
    "experiment, ok",
    [
        ("collimator", ("kinematic",)),
        ("handrail", ("kinematic",)),
        ("reach", tuple(trial.PHYSICS)),
        ("pointing", tuple(trial.PHYSICS)),
    ],
)
def test_a_physics_the_experiment_does_not_run_on_is_refused_with_the_list(
    experiment, ok, tmp_path, capsys, monkeypatch
):
    assert pipeline.supported_physics(experiment) == ok
    cfg = config.load(experiment)
    for p in ok + ("auto",):
        pipeline.check_physics(cfg.replace(physics=p))
    if "mjx" in ok:
        return
    with pytest.raises(ValueError, match=f"the {experiment} experiment runs on 'kinematic' physics"):
        pipeline.check_physics(cfg.replace(physics="mjx"))
    with pytest.raises(ValueError, match="not 'mjx'"):
        pipeline.build(cfg, physics="mjx")
    monkeypatch.setenv("JAXTELE_COMPILATION_CACHE", "0")
    assert cli.main(["run", experiment, "--physics", "mjx", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "'kinematic'" in err and "'mjx'" in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_auto_physics_resolves_to_one_the_experiment_runs_on(monkeypatch):
    real = config.physics_resolved
    monkeypatch.setattr(
        config,
        "physics_resolved",  # "auto" as on an accelerator
        lambda cfg: cfg.replace(physics="mjx") if cfg.physics == "auto" else real(cfg),
    )
    assert pipeline.resolved_physics(config.load("collimator").replace(physics="auto")).physics == "kinematic"
    assert pipeline.resolved_physics(config.load("reach").replace(physics="auto")).physics == "mjx"
    assert pipeline.resolved_physics(config.load("reach").replace(physics="kinematic")).physics == "kinematic"
    with pytest.raises(ValueError, match="runs on 'kinematic'"):
        pipeline.resolved_physics(config.load("handrail").replace(physics="mjx"))
