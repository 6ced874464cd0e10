"""`jaxtele sweep NAME` and `jaxtele tune NAME` reach every experiment through the one trial driver:
each shipped config at a tiny size (kinematic physics, a few control steps, 2 points x 2 trials, one
Adam step), in process through the CLI. The sweep's points run the same trials (the trials.csv
conditions agree point by point), the tuning step's loss and gradient are finite and the tuned
value stays in its bounds. A sweep and a tune of one experiment share the fit (the same model
tables) and the held-out trials' batch shape (``n_test`` = the sweep's evaluations)."""

import csv
import json

import numpy as np
import pytest
import test_ear
import test_handrail
import test_recipes
from conftest import FIT_SHARING
from test_handrail import FIT as HANDRAIL_FIT

from jaxtele import cli
from jaxtele.engine import config, registry

COMMON = [
    "n_steps=3",
    "batch_size=4",
    "sweep.n_trials=2",
    "sweep.chunk=4",
    "tune.steps=1",
    "tune.batch=2",
    "tune.n_test=4",
    "tune.checkpoint_every=1",
]
# tests/test_recipes.py's tiny runs (their seed too): in the one worker of both files, their fits
# (cached per process) serve here
SMALL_FIT = ["seed=3", "demos.n_demos=3", "model.n_iter=3"]
# tests/test_ear.py's tiny run: 2 training and 2 test demonstrations, 2-epoch recommenders
EAR_FIT = [
    "demos.splits={jar = [1, 0, 1], animal = [0, 0, 0], erase = [1, 0, 1]}",
    "task.n_points=512",
    "task.max_planes=4",
    "demos.workers=1",
    "model.sap_epochs=2",
    "model.rnn_epochs=2",
    "model.n_seeds=2",
    "model.hidden=8",
    "model.d_feature=4",
    "closed_loop.action_timeout=1.0",
]
EXPERIMENTS = {
    "reach": (SMALL_FIT, "arbiter.alpha", 0.0, 1.0),
    "peg_in_hole": (SMALL_FIT, "arbiter.alpha", 0.0, 1.0),
    "pointing": (SMALL_FIT + ["model.horizon=60"], "arbiter.alpha_min", 0.0, 0.9),
    "handrail": (HANDRAIL_FIT, "predictor.threshold_scale", 0.5, 3.0),
    "ear": (EAR_FIT, "closed_loop.menu_time", 1.0, 4.0),
}


def _sets(name):
    fit, param, lo, hi = EXPERIMENTS[name]
    space = f'{{"{param}" = {{low = {lo}, high = {hi}, n = 2}}}}'
    bounds = f'{{"{param}" = {{low = {lo}, high = {hi}}}}}'
    sets = COMMON + fit + [f"sweep.params={space}", f"tune.params={bounds}"]
    return [a for s in sets for a in ("--set", s)] + ["--physics", "kinematic", "--no-progress"]


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_sweep_and_tune_every_experiment(name, tmp_path, capsys):
    _, param, lo, hi = EXPERIMENTS[name]
    assert cli.main(["sweep", name, "--out", str(tmp_path)] + _sets(name)) == 0
    assert "4 trial evaluations" in capsys.readouterr().out
    folder = tmp_path / f"{name}-sweep"
    doc = json.loads((folder / "results.json").read_text())
    assert doc["n_points"] == 2 and doc["n_trials"] == 2
    assert sorted(doc["points"][param]) == [lo, hi]
    assert all(np.isfinite(s["cost"]["mean"]) for s in doc["summaries"])
    rows = list(csv.DictReader(open(folder / "trials.csv")))
    assert len(rows) == 4
    # the same trials at every point: every column of a trial's conditions agrees between the points
    by_point = {}
    for r in rows:
        by_point.setdefault(r["point"], []).append(r)
    first, second = by_point.values()
    conditions = [k for k in rows[0] if k in ("goal", "day", "true_goal", "target")]
    assert conditions, list(rows[0])
    for a, b in zip(first, second):
        assert a["trial"] == b["trial"] and all(a[k] == b[k] for k in conditions)

    assert cli.main(["tune", name, "--out", str(tmp_path)] + _sets(name)) == 0
    doc = json.loads((tmp_path / f"{name}-tune" / "results.json").read_text())
    assert doc["steps_done"] == 1 and np.isfinite(doc["history"]["loss"][0])
    assert np.isfinite(doc["history"][f"grad.{param}"][0])
    assert lo <= doc["tuned"][param] <= hi
    for g in ("initial", "tuned"):
        assert doc["metrics"][g]["cost"]["n"] == 4


# the group conftest.FIT_SHARING runs a parametrisation in, and the config of that group's file
# whose fit it shares
SHARED_FIT = {
    "reach": ("recipes", lambda: test_recipes.tiny("reach", seed=3)),
    "peg_in_hole": ("recipes", lambda: test_recipes.tiny("peg_in_hole", seed=3)),
    "pointing": ("recipes", lambda: test_recipes.tiny("pointing", seed=3)),
    "handrail": ("test_handrail", test_handrail.tiny_cfg),
    "ear": ("test_ear", lambda: config.load("ear").replace(**test_ear.TINY)),
}


def _fit_settings(cfg):
    """What jaxtele.engine.pipeline.fit caches a fit by: the experiment, the seed, the task, [demos], [model]."""
    return cfg.experiment, int(cfg.seed), registry.get(cfg.experiment).make_task(cfg), cfg.demos, cfg.model


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_each_experiment_fits_what_the_file_of_its_group_fits(name):
    """The tiny sweep's and tune's fit settings are those of a file of the group conftest runs it in,
    so that the one worker of both fits the model once."""
    group, shared = SHARED_FIT[name]
    assert FIT_SHARING["test_sweep_tune_experiments"][name] == group
    sets = [a for a, prev in zip(_sets(name)[1:], _sets(name)) if prev == "--set"]
    ours = config.apply_sets(config.load(name), sets).replace(physics="kinematic")
    assert _fit_settings(ours) == _fit_settings(shared())
