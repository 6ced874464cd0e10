"""The figures of a run, a sweep and a tuning: the headline figure's numbers against an
independent float64 reference (NumPy, scipy's t quantile and Wilson interval), its comparisons by
group name, the folder that gets it; units in brackets, the cost with its unit, heatmap cells within
the swept range, a flat Fig. 4 alpha explained. No trial is run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from jaxtele.engine import report, results


def _t_interval(d, level=0.95):
    """The Student-t interval of the mean of d by its formula (float64 NumPy, scipy's t quantile)."""
    d = np.asarray(d, np.float64)
    half = stats.t.ppf((1 + level) / 2, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size)
    return d.mean(), d.mean() - half, d.mean() + half


def _groups(rng, names, n=40):
    out = {}
    for i, g in enumerate(names):
        out[g] = {
            "success": rng.random(n) < 0.8 - 0.1 * i,
            "completion_time": (3.0 + 0.4 * i + rng.normal(0, 0.5, n)).astype(np.float32),
            "path_length": rng.gamma(3.0, 0.1, n),
        }
    return out


# ----------------------------------------------------------------------------- the headline figure


def test_headline_data_paired_differences_against_a_float64_reference():
    rng = np.random.default_rng(1)
    trials = _groups(rng, ["P1/MAN", "P1/HSC", "P1/SSC", "P2/MAN", "P2/HSC", "P2/SSC"])
    trials["v/task/model"] = {"top1": rng.random(40)}  # a table group: no completion time
    blocks = report.headline_data(trials)
    assert [(b["condition"], b["reference"], [g["name"] for g in b["groups"]]) for b in blocks] == [
        ("P1", "P1/MAN", ["P1/MAN", "P1/HSC", "P1/SSC"]),
        ("P2", "P2/MAN", ["P2/MAN", "P2/HSC", "P2/SSC"]),
    ]
    for b in blocks:
        for g in b["groups"]:
            for k in ("completion_time", "path_length", "success"):
                o = g["outcomes"][k]
                x = np.asarray(trials[g["name"]][k], np.float64)
                if g["name"] == b["reference"]:
                    assert o["diff"] is None
                    continue
                mean, lo, hi = _t_interval(x - np.asarray(trials[b["reference"]][k], np.float64))
                np.testing.assert_allclose(
                    [o["diff"]["mean"], o["diff"]["ci_low"], o["diff"]["ci_high"]],
                    [mean, lo, hi],
                    rtol=1e-10,
                    atol=1e-12,
                )
            s = g["outcomes"]["success"]["stat"]
            ci = stats.binomtest(int(trials[g["name"]]["success"].sum()), 40).proportion_ci(method="wilson")
            np.testing.assert_allclose([s["ci_low"], s["ci_high"]], [ci.low, ci.high], rtol=1e-12)


def test_comparisons_by_group_name():
    assert report.comparison_of("P1/HSC") == ("P1", "HSC")
    assert report.comparison_of("teleoperation 2.5 s") == ("2.5 s", "teleoperation")
    assert report.comparison_of("alpha=0.3") == ("", "alpha=0.3")
    assert report.group_label("SSC") == "SSC: state shared control"
    assert report.group_label("no_assist") == "no assist"
    blocks = report.headline_data(
        _groups(
            np.random.default_rng(0), ["teleoperation 0 s", "autonomous 0 s", "teleoperation 5 s", "autonomous 5 s"]
        )
    )
    assert [(b["condition"], b["reference"]) for b in blocks] == [
        ("0 s", "teleoperation 0 s"),
        ("5 s", "teleoperation 5 s"),
    ]


def test_unequal_groups_are_refused():
    trials = _groups(np.random.default_rng(0), ["direct", "assisted"])
    trials["assisted"] = {k: v[:-1] for k, v in trials["assisted"].items()}
    with pytest.raises(ValueError, match="the same trials"):
        report.headline_data(trials)


def test_a_run_folder_gets_the_headline_figure_from_its_trials_csv(tmp_path):
    trials = _groups(np.random.default_rng(2), ["direct", "assisted"])
    folder = results.write_run(tmp_path, "reach", {"kind": "run", "experiment": "reach"}, trials)
    doc = json.loads((folder / "results.json").read_text())
    assert report.HEADLINE in doc["figures"] and report.HEADLINE not in doc["artefacts"]
    assert (folder / report.HEADLINE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    back = report.read_trials(folder / "trials.csv")
    # the figure reads what the file holds: each value of its own dtype (float32 completion times)
    for k in ("completion_time", "path_length"):
        x = np.asarray(trials["assisted"][k])
        np.testing.assert_array_equal(back["assisted"][k].astype(x.dtype), x)
    swept = results.write_run(tmp_path, "reach-sweep", {"kind": "sweep"}, {0: trials["direct"]}, key="point")
    assert not (swept / report.HEADLINE).exists()


def test_units_in_brackets():
    table = report.metric_table(
        {"a": results.summarize({"completion_time": np.array([1.0, 2.0])})},
        (("completion_time", "completion time", "s"),),
    )
    assert "completion time [s]" in table and "(s)" not in table
    assert report.metric_label("cost", 0.5) == "cost [s] = completion time + 0.5 s/m x path length"
    assert report.metric_label("success") == "success"


def test_heatmap_cells_end_at_the_swept_values():
    np.testing.assert_allclose(report.cell_edges([0.0, 0.3, 0.6], clip=True), [0.0, 0.15, 0.45, 0.6])
    np.testing.assert_allclose(report.cell_edges([0.0, 0.3, 0.6]), [-0.15, 0.15, 0.45, 0.75])


def test_a_flat_alpha_is_explained():
    alpha, conf = np.zeros(5), np.array([0.0, 0.1, 0.37, 0.3, 0.2])
    assert report.flat_alpha_note(alpha, conf, 0.5) == (
        "alpha = 0 throughout: the confidence (at most 0.37) never reaches the threshold 0.5"
    )
    assert report.flat_alpha_note(np.array([0.0, 0.5]), conf[:2], 0.5) == ""


def test_the_heatmap_stays_in_the_swept_range_and_names_the_cost_unit(monkeypatch, tmp_path):
    xs, ys = [-5.0, 5.0, 15.0], [0.0, 0.3, 0.6]
    pts = {"arbiter.sigmoid_o": [x for x in xs for _ in ys], "arbiter.alpha_min": [y for _ in xs for y in ys]}
    summaries = [
        {"cost": {"mean": 5.0 + x / 10 + y, "ci_low": 4.0, "ci_high": 6.0}}
        for x, y in zip(pts["arbiter.sigmoid_o"], pts["arbiter.alpha_min"])
    ]
    res = {
        "params": {"arbiter.sigmoid_o": {}, "arbiter.alpha_min": {}},
        "metric": "cost",
        "points": pts,
        "best": {"index": 0},
        "n_points": 9,
        "summaries": summaries,
        "name": "pointing",
        "n_trials": 8,
        "config": {"sweep": {"mode": "grid", "path_weight": 0.0}},
    }
    figs = []
    monkeypatch.setattr(report, "save", lambda fig, path, caption="": figs.append(fig))
    (draw,) = report.sweep_heatmaps(res, None).values()
    draw(tmp_path / "h.png")
    ax, cax = figs[0].axes
    assert ax.get_ylim() == pytest.approx((0.0, 0.6)) and ax.get_xlim() == pytest.approx((-5.0, 15.0))
    assert "cost [s]" in cax.get_ylabel().replace("\n", " ")
