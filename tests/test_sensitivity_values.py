"""The values marked ours that a sensitivity analysis varies by default (``Recipe.our_values``,
``operators.OUR_VALUE_RANGES``): each is a continuous traced parameter of its shipped config, its
range lies inside the config key's allowed values and holds the config's own value; the collimator's
unsourced task values are traced; and a tiny "when does assistance pay" map of a new experiment
(ear) runs every point on the same trials (its paired gains are those of the driver point by
point)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from jaxtele.engine import config, pipeline, registry
from jaxtele.sim import collimator as col
from jaxtele.sim import trial
from jaxtele.studies import sensitivity

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
from test_ear import TINY

import assistance_map

EXPERIMENTS = ("collimator", "handrail", "ear")


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_our_values_are_traced_and_inside_the_allowed_range(experiment):
    cfg = config.load(experiment)
    own = registry.get(experiment).our_values
    assert own, f"{experiment}: no value marked ours with a range"
    known, cats = pipeline.parameters(cfg), pipeline.categorical(cfg)
    for name, (low, high) in own.items():
        assert name in known and name not in cats, name
        assert low < high, name
        table, _, key = name.partition(".")
        field = cfg.schema[table][key]
        for v in (low, high, 0.5 * (low + high)):
            assert field.check is None or field.check(float(v)) is None, (name, v, field.check(float(v)))
        assert low <= known[name] <= high, (name, known[name])
    # the default analysis of a config is the operator's values and the recipe's own
    assert set(own) <= set(sensitivity.our_values(cfg))


def test_the_collimator_task_values_are_traced_with_the_config_values():
    cfg = config.load("collimator")
    known = pipeline.parameters(cfg)
    for f in col.TRACED_POSE:
        assert known[f"task.{f}"] == pytest.approx(getattr(cfg.task, f))
    # the fields that fix step counts or targets stay static
    assert not {"hsc_substeps", "unlock_angle", "settle_time", "park_time"} & set(col.TRACED_POSE)
    with pytest.raises(ValueError, match="hsc_yield"):
        pipeline.check_values(cfg, {"task.hsc_yield": [1.5]})


# tests/test_ear.py's tiny run with one seed
TINY_EAR = {k: v for k, v in TINY.items() if k not in ("analysis.tables", "n_trials")}
TINY_EAR["model.n_seeds"] = 1


def test_a_tiny_ear_map_pairs_the_trials_of_every_point(tmp_path):
    N = 3
    doc = assistance_map.run(
        "ear",
        N,
        tmp_path / "sweep",
        depths=(0.125, 0.5),
        motor=(2.0, 8.0),
        chunk=8,
        overrides=TINY_EAR,
        results_dir=tmp_path / "res",
        figures_dir=tmp_path / "fig",
        progress=False,
    )
    assert doc["points"] == 12 and doc["n_trials"] == N and len(doc["rows"]) == 4
    assert (tmp_path / "res" / "assistance_map_ear.json").is_file()
    assert (tmp_path / "fig" / "assistance_map_ear.png").is_file()
    cfg = assistance_map._setup("ear", N, (0.125, 0.5), (2.0, 8.0), 8, TINY_EAR)[0]
    loop, keys = pipeline.build(cfg), pipeline.trial_keys(cfg, 0, N)
    ops = pipeline.categorical(cfg)["closed_loop.operator"]
    for row in doc["rows"]:
        ref = {}
        for op in ops:
            m = trial.evaluate(
                loop,
                {
                    "closed_loop.operator": float(ops.index(op)),
                    "closed_loop.hand_speed": row["x"],
                    "closed_loop.tremor": row["y"],
                },
                keys,
            )
            ref[op] = np.asarray(m["completion_time"], np.float64)
        for op in ops:
            assert row["costs"][op] == pytest.approx(ref[op].mean(), rel=1e-5, abs=1e-5)
        for op in ("accept_sap", "accept_rnn"):
            assert row["gains"][op][0] == pytest.approx((ref["menu"] - ref[op]).mean(), rel=1e-5, abs=1e-5)
        assert row["sap_vs_rnn"][0] == pytest.approx((ref["accept_rnn"] - ref["accept_sap"]).mean(), rel=1e-5, abs=1e-5)
        best = min(("accept_sap", "accept_rnn"), key=lambda o: ref[o].mean())
        assert row["best_assisted"] == best
        assert row["gain"] == pytest.approx((ref["menu"] - ref[best]).mean(), rel=1e-5, abs=1e-5)


def test_summary_keeps_the_indices_and_counts_the_sign_of_the_paired_output():
    rng = np.random.default_rng(3)
    v = rng.normal(0.2, 1.0, 40)
    a = rng.uniform(0.0, 1.0, 40)
    res = {
        "name": "x",
        "n": 8,
        "first": [0.1, 0.2],
        "total": [0.3, 0.4],
        "outputs": v.tolist(),
        "params": {"a": [0.0, 1.0]},
        "points": {"a": a.tolist()},
        "baseline": {"arbiter.alpha": 0.0},
    }
    doc = sensitivity.summary(res)
    low = a[:16] < 0.5  # the rows A and B: 2 n = 16
    assert doc["share_pays_by_half"]["a"] == pytest.approx([np.mean(v[:16][low] < 0), np.mean(v[:16][~low] < 0)])
    assert "outputs" not in doc and "points" not in doc and doc["first"] == [0.1, 0.2]
    assert doc["outputs_min"] == v.min() and doc["outputs_max"] == v.max()
    assert doc["share_of_points_where_assistance_pays"] == pytest.approx(np.sum(v < 0) / 40)
    assert "share_of_points_where_assistance_pays" not in sensitivity.summary({**res, "baseline": {}})
