"""The experiment-level Sobol analysis (jaxtele.studies.sensitivity.run, `jaxtele sensitivity`) on the tiny
kinematic pointing config of tests/_multiprocess_sweep.py: every point of the Saltelli design runs on
the same trials (trial i of every point is trial i of `jaxtele run`), the outputs are the paired
means that the driver gives point by point, the indices are the function-level estimate of those
outputs, a rerun resumes every chunk to the same numbers, and wrong requests are refused before any
trial runs."""

import json

import _multiprocess_sweep
import jax
import numpy as np
import pytest

from jaxtele import cli
from jaxtele.engine import pipeline as PL
from jaxtele.sim import trial
from jaxtele.studies import sensitivity

N, n = 5, 4  # trials per point; rows of the design (n (d + 2) = 16 points, twice with the baseline)
PARAMS = {"arbiter.sigmoid_o": (0.0, 4.0), "operator.correction_gain": (2.0, 4.0)}
BASELINE = {"arbiter.method": "none"}


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    out = tmp_path_factory.mktemp("sens")
    cfg = _multiprocess_sweep.tiny_cfg()
    res = sensitivity.run(cfg, PARAMS, n=n, n_trials=N, chunk=8, metric="completion_time", baseline=BASELINE, out=out)
    return cfg, out, res


def test_every_point_runs_on_the_same_trials_and_the_output_is_the_paired_mean(first):
    cfg, _, res = first
    pts = res["points"]
    M = n * (len(PARAMS) + 2)
    assert res["n_points"] == 2 * M and res["evaluations"] == 2 * M * N
    assert pts["arbiter.method"] == ["sigmoid"] * M + ["none"] * M
    for k in PARAMS:
        assert pts[k][:M] == pts[k][M:]  # the baseline half repeats the design
    keys = np.asarray(PL.trial_keys(cfg, 0, N))
    values = PL.encode(PL.categorical(cfg), {k: np.repeat(np.asarray(v), N) for k, v in pts.items()})
    ref = trial.run(
        PL.build(cfg), {k: np.asarray(v, float) for k, v in values.items()}, np.tile(keys, (2 * M, 1)), batch_size=8
    )["completion_time"]
    ref = np.asarray(ref, np.float64).reshape(2 * M, N)
    np.testing.assert_allclose(res["outputs"], (ref[:M] - ref[M:]).mean(axis=1), rtol=0, atol=1e-6)
    lo = np.array([PARAMS[k][0] for k in PARAMS])
    hi = np.array([PARAMS[k][1] for k in PARAMS])
    x = np.stack([pts[k][:M] for k in PARAMS], axis=1)
    assert np.all((x >= lo) & (x <= hi))


def test_the_indices_are_the_function_level_estimate_of_the_outputs(first):
    cfg, _, res = first
    k_design, k_boot = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 0x5E7))
    x = sensitivity.design(np.array(list(PARAMS.values())), n, k_design)
    np.testing.assert_array_equal(x, np.stack([res["points"][k][: x.shape[0]] for k in PARAMS], axis=1))
    idx = sensitivity.indices(np.asarray(res["outputs"]), len(PARAMS), n, k_boot)
    np.testing.assert_array_equal(idx.first, res["first"])
    np.testing.assert_array_equal(idx.total_interval, res["total_interval"])
    assert list(res["params"]) == list(PARAMS) and "| arbiter.sigmoid_o |" in res["table"]


def test_the_results_folder_and_a_rerun_that_resumes_every_chunk(first):
    cfg, out, res = first
    folder = out / f"{cfg.name}-sensitivity"
    doc = json.loads((folder / "results.json").read_text())
    assert doc["schema"] == "jaxtele.engine.results.sensitivity/1" and doc["first"] == res["first"]
    assert (folder / "sensitivity.png").stat().st_size > 0
    rows = (folder / "trials.csv").read_text().splitlines()
    assert len(rows) == 1 + res["evaluations"]
    again = sensitivity.run(cfg, PARAMS, n=n, n_trials=N, chunk=8, metric="completion_time", baseline=BASELINE, out=out)
    assert again["chunks_run"] == 0 and again["chunks_resumed"] == res["chunks_run"]
    assert again["outputs"] == res["outputs"] and again["total"] == res["total"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"params": {"operator.nope": (0.0, 1.0)}}, "params: 'operator.nope'"),
        ({"params": {"arbiter.method": (0.0, 1.0)}}, "params: 'arbiter.method'"),
        ({"params": {"arbiter.sigmoid_o": (2.0, 1.0)}}, r"params\['arbiter.sigmoid_o'\]: expected finite low < high"),
        ({"params": {"arbiter.sigmoid_o": "wide"}}, r"params\['arbiter.sigmoid_o'\]: expected \(low, high\)"),
        ({"params": PARAMS, "baseline": {"arbiter.sigmoid_o": 0.0}}, "baseline: 'arbiter.sigmoid_o' is also varied"),
        (
            {"params": PARAMS, "baseline": {"arbiter.method": "manual"}},
            r"baseline\['arbiter.method'\]: expected one of",
        ),
        ({"params": PARAMS, "n": 6}, "n: expected a power of 2"),
        ({"params": PARAMS, "n_trials": 0}, "n_trials"),
    ],
)
def test_wrong_requests_are_refused_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        sensitivity.run(_multiprocess_sweep.tiny_cfg(), **kwargs)


def test_an_unknown_metric_is_refused_before_any_trial(tmp_path):
    with pytest.raises(ValueError, match="metric: 'speed' is not a metric"):
        sensitivity.run(_multiprocess_sweep.tiny_cfg(), PARAMS, n=n, n_trials=N, chunk=8, metric="speed", out=tmp_path)
    assert not list((tmp_path / "tiny-sensitivity-chunks").glob("*.npz"))


def test_the_default_parameters_are_the_values_marked_ours_with_their_ranges():
    cfg = _multiprocess_sweep.tiny_cfg()
    ours = sensitivity.our_values(cfg)
    known = PL.parameters(cfg)
    assert ours and all(k in known for k in ours)
    assert ours["operator.correction_gain"] == (1.5, 6.0)
    assert all(lo < hi for lo, hi in ours.values())
    assert "operator.delay" not in ours  # a condition of the experiment, not a value of ours


def test_the_cli_writes_the_results_and_refuses_a_malformed_range(tmp_path, capsys, first):
    assert cli.main(["sensitivity", "x.toml", "--param", "arbiter.sigmoid_o=0"]) == 2
    assert "--param: expected NAME=LOW:HIGH" in capsys.readouterr().err
    cfg, out, res = first
    toml = tmp_path / "tiny.toml"
    toml.write_text(_multiprocess_sweep.TINY_TOML)
    code = cli.main(
        [
            "sensitivity",
            str(toml),
            "--param",
            "arbiter.sigmoid_o=0:4",
            "--param",
            "operator.correction_gain=2:4",
            "--baseline",
            "arbiter.method=none",
            "--metric",
            "completion_time",
            "--n",
            str(n),
            "--trials",
            str(N),
            "--chunk",
            "8",
            "--out",
            str(out),
            "--no-progress",
            "--overwrite",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "chunk(s) resumed" in printed and "operator.correction_gain" in printed
