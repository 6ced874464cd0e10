"""Parameter sweeps (jaxtele.studies.sweep) on a tiny kinematic pointing config (tests/_multiprocess_sweep.py):
validation of [sweep.params] (ValueError naming the key), grid points are the product, random
points are reproducible and in bounds; every point's result equals jaxtele.engine.pipeline.evaluate of
that point on the same trials; the chunk size (with a padded last chunk) does not change the
results; resuming recomputes only missing chunks and gives the same table; a different sweep into
the same folder is refused; the output folder; sharding over 4 forced CPU devices (a subprocess)
equals 1 device bitwise at the same per-device batch; two jax.distributed processes of 2 devices
each equal the single-process sweep; the `jaxtele sweep` CLI."""

import csv
import json
import os
import pickle
import re
import socket
import subprocess
import sys
from pathlib import Path

import _multiprocess_sweep
import jax
import numpy as np
import pytest

from jaxtele import cli
from jaxtele.engine import pipeline as PL
from jaxtele.engine import results
from jaxtele.sim import trial
from jaxtele.studies import sweep

P, N = 4, 5  # the tiny config's 2 x 2 grid, 5 trials per point
HELPER = Path(__file__).with_name("_multiprocess_sweep.py")
ROOT = HELPER.parent.parent
SUB_TIMEOUT = 3600  # CI's own limit is 90 min; a hang, not the machine's speed, ends this


def _cfg(**sweep_over):
    return _multiprocess_sweep.tiny_cfg().replace(**{f"sweep.{k}": v for k, v in sweep_over.items()})


# ----------------------------------------------------------------------------- subprocesses


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _spawn(out, chunk, devices, *extra, fitted):
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}",
        JAXTELE_TEST_FITTED=str(fitted),
    )
    return subprocess.Popen(
        [sys.executable, str(HELPER), str(out), str(chunk), *map(str, extra)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.fixture(scope="module", autouse=True)
def subprocesses(tmp_path_factory):
    """Started first, so that they run while this process runs the other tests (2 cores)."""
    d = tmp_path_factory.mktemp("sub")
    pipe = PL.build(_cfg())
    fitted = d / "fitted.pkl"
    with open(fitted, "wb") as f:
        pickle.dump((jax.tree.map(np.asarray, pipe.model), dict(pipe.settings)), f)
    addr = f"localhost:{_free_port()}"
    procs = {
        "sharded": (_spawn(d / "sharded.json", 8, 4, fitted=fitted), d / "sharded.json"),
        "mp0": (_spawn(d / "mp0.json", 8, 2, addr, 2, 0, fitted=fitted), d / "mp0.json"),
        "mp1": (_spawn(d / "mp1.json", 8, 2, addr, 2, 1, fitted=fitted), d / "mp1.json"),
    }
    yield procs
    for proc, _ in procs.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _result(procs, name):
    proc, path = procs[name]
    try:
        log, _ = proc.communicate(timeout=SUB_TIMEOUT)
    except subprocess.TimeoutExpired:  # a hung process (a deadlocked collective), not a slow machine
        proc.kill()
        log, _ = proc.communicate()
        pytest.fail(f"{name}: still running after {SUB_TIMEOUT} s:\n{log[-3000:]}")
    assert proc.returncode == 0, f"{name} failed:\n{log[-3000:]}"
    return json.loads(path.read_text())


# ----------------------------------------------------------------------------- the design


@pytest.mark.parametrize(
    "params, key, msg",
    [
        ({"arbiter.nope": {"low": 0.0, "high": 1.0, "n": 2}}, "arbiter.nope", "unknown parameter"),
        ({"arbiter.alpha_min": [0.0, 1.0]}, "arbiter.alpha_min", "expected a table"),
        ({"arbiter.alpha_min": {"low": 0.0, "high": 1.0, "n": 2, "step": 1}}, "arbiter.alpha_min", "unknown key"),
        ({"arbiter.alpha_min": {"low": 1.0, "high": 0.0, "n": 2}}, "arbiter.alpha_min", "low <= high"),
        ({"arbiter.alpha_min": {"low": 0.0, "n": 2}}, "arbiter.alpha_min high", "finite number"),
        ({"arbiter.alpha_min": {"low": 0.0, "high": float("inf"), "n": 2}}, "arbiter.alpha_min high", "finite"),
        ({"arbiter.alpha_min": {"low": 0.0, "high": 1.0}}, "arbiter.alpha_min n", "grid mode"),
        ({"arbiter.alpha_min": {"low": 0.0, "high": 1.0, "n": 0}}, "arbiter.alpha_min n", ">= 1"),
        ({"arbiter.alpha_min": {"values": []}}, "arbiter.alpha_min values", "non-empty"),
        ({"arbiter.alpha_min": {"values": [0.1, "x"]}}, "arbiter.alpha_min values", "finite numbers"),
        ({"arbiter.method": {"low": 0.0, "high": 1.0, "n": 2}}, "arbiter.method", "static or categorical"),
        ({"arbiter.method": {"values": [1, 2]}}, "arbiter.method values", "expected names"),
        ({"physics": {"values": ["gpu"]}}, "physics values", "expected names"),
        ({}, "[sweep] params", "at least one parameter"),
    ],
)
def test_space_validation_names_the_key(params, key, msg):
    cfg = _cfg()
    with pytest.raises(ValueError, match=re.escape(key) + ".*" + re.escape(msg)):
        sweep.space(cfg, params)
    cfg = cfg.replace(**{"sweep.params": params})
    with pytest.raises(ValueError, match=re.escape(key)):  # run validates before any work
        sweep.run(cfg)


def test_space_accepts_the_documented_forms():
    spec = sweep.space(
        _cfg(mode="random"),
        {
            "arbiter.sigmoid_o": {"low": -5, "high": 15},
            "arbiter.method": {"values": ["sigmoid", "step"]},
            "operator.delay": {"values": [0.0, 0.1]},
        },
    )
    assert spec == {
        "arbiter.sigmoid_o": {"low": -5.0, "high": 15.0},
        "arbiter.method": {"values": ["sigmoid", "step"]},
        "operator.delay": {"values": [0.0, 0.1]},
    }


@pytest.mark.parametrize(
    "params, match",
    [
        ({"operator.delay": {"values": [-0.1]}}, "delay"),
        ({"device.dropout_prob": {"values": [1.5]}}, "dropout_prob"),
    ],
)
def test_run_checks_point_values(params, match):
    cfg = _cfg(params=params)
    with pytest.raises(ValueError, match=r"\[sweep.params\].*" + match):
        sweep.run(cfg)


def test_grid_points_are_the_product():
    cfg = _cfg()
    params = {
        "arbiter.alpha_min": {"values": [0.0, 0.3, 0.6]},
        "arbiter.sigmoid_o": {"low": -5.0, "high": 15.0, "n": 5},
        "arbiter.method": {"values": ["sigmoid", "step"]},
    }
    pts = sweep.points(cfg, sweep.space(cfg, params))
    want = [(a, o, m) for a in (0.0, 0.3, 0.6) for o in (-5.0, 0.0, 5.0, 10.0, 15.0) for m in ("sigmoid", "step")]
    assert list(pts) == list(params)
    assert [tuple(p) for p in zip(*pts.values())] == want


def test_random_points_reproducible_and_in_bounds():
    params = {
        "arbiter.sigmoid_o": {"low": -5.0, "high": 15.0},
        "operator.delay": {"low": 0.0, "high": 0.5},
        "arbiter.alpha_min": {"values": [0.0, 0.3, 0.6]},
    }
    cfg = _cfg(mode="random", n_points=200)
    spec = sweep.space(cfg, params)
    a, b = sweep.points(cfg, spec), sweep.points(cfg, spec)
    assert a == b and all(len(v) == 200 for v in a.values())
    c = sweep.points(cfg.replace(seed=1), spec)
    assert c["arbiter.sigmoid_o"] != a["arbiter.sigmoid_o"]
    o, d = np.array(a["arbiter.sigmoid_o"]), np.array(a["operator.delay"])
    assert np.all((-5 <= o) & (o <= 15)) and np.all((0 <= d) & (d <= 0.5))
    assert o.min() < 0 and o.max() > 10  # spread over the range
    assert set(a["arbiter.alpha_min"]) == {0.0, 0.3, 0.6}


# ----------------------------------------------------------------------------- the run


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    cfg = _cfg()
    return {
        "out": out,
        "cfg": cfg,
        "c8": sweep.run(cfg, out=out, keep_state=True),  # chunks 8, 8, 4 (+ 4 padding), kept
        "c2": sweep.run(cfg, chunk=2),
    }  # the per-device batch of 4 devices x chunk 8


@pytest.fixture(scope="module")
def reference(runs):
    """The driver's own chunked run (trial.run, which test_driver checks against one evaluation) of
    every point on trial_keys(cfg, 0, N), in chunks of the sweep's 8 (one compiled loop for both)."""
    cfg = runs["cfg"]
    pts = sweep.points(cfg)
    keys = np.asarray(PL.trial_keys(cfg, 0, N))
    values = {k: np.repeat(np.asarray(v, float), N) for k, v in pts.items()}
    loops = trial.compiled_loops()
    m = trial.run(PL.build(cfg), values, np.tile(keys, (P, 1)), batch_size=8)
    return pts, {k: np.asarray(v).reshape(P, N) for k, v in m.items()}, trial.compiled_loops() - loops


def test_each_point_equals_pipeline_evaluate(runs, reference):
    pts, ref, new_loops = reference
    assert new_loops == 0  # a one-device sweep runs the run's compiled loop (unplaced arrays)
    res = runs["c8"]
    assert res["points"] == pts and res["n_points"] == P and res["n_trials"] == N and res["evaluations"] == P * N
    assert pts == {"arbiter.alpha_min": [0.0, 0.0, 0.6, 0.6], "arbiter.sigmoid_o": [0.0, 4.0, 0.0, 4.0]}
    for p in range(P):
        s = res["summaries"][p]
        assert set(s) == set(ref)
        for k, v in ref.items():
            if v.dtype == bool:
                assert s[k]["successes"] == int(v[p].sum()), k
            else:
                np.testing.assert_allclose(s[k]["mean"], v[p].mean(), rtol=1e-9, atol=1e-12, err_msg=k)
    # per trial, through trials.csv (9 significant digits)
    rows = list(csv.DictReader(open(Path(res["out"]) / "trials.csv")))
    assert len(rows) == P * N
    for row in rows:
        p, i = int(row["point"]), int(row["trial"])
        for k in ("completion_time", "path_length", "mean_alpha", "cost"):
            np.testing.assert_allclose(float(row[k]), ref[k][p, i], rtol=1e-8, atol=1e-12, err_msg=k)
        assert int(row["success"]) == int(ref["success"][p, i])
    # the swept parameters matter, and the best point is the argmin of the metric
    cost = ref["cost"].mean(1)
    assert np.ptp(cost) > 1e-3
    assert res["best"]["index"] == int(np.argmin(cost)) and res["metric"] == "cost"
    assert np.ptp(ref["mean_alpha"].mean(1)) > 0.05


# A chunk of 8 and one of 2 are two XLA programs, and the tiny loop's IOC model is float32 (as the
# builders fit it): on an AMD EPYC (AVX2, no AVX-512; 2026-12-17) XLA:CPU rounds its float32
# arithmetic differently at the two batch widths, and the closed loop amplifies that (path length up
# to 1.7e-3 relative, mean alpha 3e-4, command path 5e-7; with a float64 model 2e-12), where earlier
# machines gave the same bits. Events (successes, completion times, the cost) stay equal. Programs of
# one per-device batch are equal to the last ulps.
ACROSS_BATCH_RTOL = 1e-2


def _assert_summaries_close(a, b, rtol):
    assert len(a) == len(b)
    for sa, sb in zip(a, b):
        assert set(sa) == set(sb)
        for k in sa:
            if sa[k]["kind"] == "proportion":
                assert sa[k]["successes"] == sb[k]["successes"], k
            else:
                np.testing.assert_allclose(sa[k]["mean"], sb[k]["mean"], rtol=rtol, atol=1e-9, err_msg=k)
                np.testing.assert_allclose(sa[k]["std"], sb[k]["std"], rtol=max(rtol, 1e-6), atol=1e-7, err_msg=k)


def test_chunk_size_does_not_change_results(runs):
    c8, c2 = runs["c8"], runs["c2"]
    assert c8["chunk"] == 8 and c2["chunk"] == 2 and c8["chunks_run"] == 3 and c2["chunks_run"] == 10
    _assert_summaries_close(c8["summaries"], c2["summaries"], ACROSS_BATCH_RTOL)
    assert c8["best"] == c2["best"]
    for sa, sb in zip(c8["summaries"], c2["summaries"]):
        assert sa["cost"] == sb["cost"] and sa["completion_time"] == sb["completion_time"]


def test_output_folder(runs):
    res = runs["c8"]
    folder = runs["out"] / "tiny-sweep"
    assert Path(res["out"]) == folder
    doc = json.loads((folder / "results.json").read_text())
    assert doc["kind"] == "sweep" and doc["n_points"] == P and doc["points"] == res["points"]
    assert doc["summaries"] == json.loads(json.dumps(results.to_json(res["summaries"])))
    assert f"heatmap_{res['metric']}.png" in doc["figures"]
    assert (folder / "heatmap_cost.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.reader(open(folder / "points.csv")))
    assert rows[0][:3] == ["point", "arbiter.alpha_min", "arbiter.sigmoid_o"] and len(rows) == 1 + P
    col = rows[0].index("cost_mean")
    np.testing.assert_allclose(
        [float(r[col]) for r in rows[1:]], [s["cost"]["mean"] for s in res["summaries"]], rtol=1e-8
    )
    assert len((folder / "trials.csv").read_text().splitlines()) == 1 + P * N
    assert "| rank |" in res["table"] and len(res["table"].splitlines()) == 2 + P


def test_resume_recomputes_only_missing_chunks(runs):
    out, cfg, first = runs["out"], runs["cfg"], runs["c8"]
    chunks = runs["out"] / "tiny-sweep-chunks"
    files = sorted(chunks.glob("group000-chunk*.npz"))
    assert [f.name for f in files] == [f"group000-chunk{i:06d}.npz" for i in range(3)]
    again = sweep.run(cfg, out=out, keep_state=True)  # everything saved: nothing recomputed
    assert again["chunks_run"] == 0 and again["chunks_resumed"] == 3
    files[1].unlink()  # as if killed while computing chunk 1
    resumed = sweep.run(cfg, out=out, keep_state=True)
    assert resumed["chunks_run"] == 1 and resumed["chunks_resumed"] == 2
    for res in (again, resumed):
        assert res["summaries"] == first["summaries"] and res["table"] == first["table"]
        assert res["best"] == first["best"]
    assert files[1].exists()


@pytest.mark.parametrize("change", ["params", "chunk", "n_trials"])
def test_a_different_sweep_into_the_same_folder_is_refused(runs, change):
    cfg = _cfg()
    kw = {}
    if change == "params":
        cfg = _cfg(params={"arbiter.alpha_min": {"values": [0.0, 0.3]}})
    elif change == "chunk":
        kw["chunk"] = 4
    else:
        kw["n_trials"] = 6
    before = sorted(p.name for p in (runs["out"] / "tiny-sweep-chunks").iterdir())
    with pytest.raises(ValueError, match="out: .*different"):
        sweep.run(cfg, out=runs["out"], **kw)
    assert sorted(p.name for p in (runs["out"] / "tiny-sweep-chunks").iterdir()) == before


# ----------------------------------------------------------------------------- devices and processes


def test_sharded_over_4_devices_equals_1_device(subprocesses, runs):
    doc = _result(subprocesses, "sharded")
    assert doc["devices"] == 4 and doc["local_devices"] == 4 and doc["processes"] == 1 and doc["chunk"] == 8
    assert doc["points"] == runs["c2"]["points"]
    # the same per-device batch (2): equal to the last ulps (bitwise under XLA's fusion emitters; the
    # suite's legacy emitters, tests/conftest.py, round the partitioned program differently)
    _assert_summaries_close(doc["summaries"], runs["c2"]["summaries"], 1e-9)
    # the same chunk on one device (a batch of 8): equal to rounding (ACROSS_BATCH_RTOL)
    _assert_summaries_close(doc["summaries"], runs["c8"]["summaries"], ACROSS_BATCH_RTOL)


def test_two_processes_equal_one(subprocesses, runs):
    docs = [_result(subprocesses, f"mp{i}") for i in range(2)]
    for i, doc in enumerate(docs):
        assert doc["processes"] == 2 and doc["devices"] == 4 and doc["local_devices"] == 2
        assert doc["process_index"] == i
    # every process gathers the whole result
    assert docs[0]["summaries"] == docs[1]["summaries"]
    _assert_summaries_close(docs[0]["summaries"], runs["c8"]["summaries"], ACROSS_BATCH_RTOL)
    assert docs[0]["best"]["index"] == runs["c8"]["best"]["index"]


# ----------------------------------------------------------------------------- CLI


def test_cli_sweep(tmp_path, capsys):
    path = tmp_path / "cli_tiny.toml"
    path.write_text(_multiprocess_sweep.TINY_TOML)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "| rank |" in text and "20 trial evaluations" in text
    doc = json.loads((out / "cli_tiny-sweep" / "results.json").read_text())
    assert doc["n_points"] == P and doc["n_trials"] == N and doc["name"] == "cli_tiny"
    assert (out / "cli_tiny-sweep" / "heatmap_cost.png").exists()


def test_cli_sweep_bad_params(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(
        _multiprocess_sweep.TINY_TOML.replace(
            '"arbiter.sigmoid_o" = {low = 0.0, high = 4.0, n = 2}', '"arbiter.bogus" = {low = 0.0, high = 4.0, n = 2}'
        )
    )
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "jaxtele sweep: error" in err and "arbiter.bogus" in err
    assert not (tmp_path / "out" / "bad-sweep").exists()


# ----------------------------------------------------------------------------- checks before work, damaged state


def test_damaged_chunks_are_recomputed_and_said(runs, capsys):
    out, cfg, first = runs["out"], runs["cfg"], runs["c8"]
    files = sorted((out / "tiny-sweep-chunks").glob("group000-chunk*.npz"))
    files[0].write_bytes(os.urandom(200))  # random bytes
    files[1].write_bytes(b"")  # empty
    with np.load(files[2]) as z:  # valid-looking, altered numbers, old checksum
        arrays = {k: z[k] for k in z.files}
    arrays["cost"] = arrays["cost"] + 1.0
    np.savez(files[2], **arrays)
    lines = []
    res = sweep.run(cfg, out=out, print_fn=lines.append, keep_state=True)
    assert res["chunks_damaged"] == 3 and res["chunks_run"] == 3 and res["chunks_resumed"] == 0
    assert sum("damaged" in line for line in lines) == 3
    assert res["summaries"] == first["summaries"] and res["table"] == first["table"]


def test_swapped_chunks_are_recomputed(runs):
    """Two chunk files of the same size swapped: each checksum is bound to its chunk's index (and
    the sweep's fingerprint), so both are recomputed and the results are those of the first run."""
    out, cfg, first = runs["out"], runs["cfg"], runs["c8"]
    files = sorted((out / "tiny-sweep-chunks").glob("group000-chunk*.npz"))
    a, b = files[0].read_bytes(), files[1].read_bytes()
    files[0].write_bytes(b)
    files[1].write_bytes(a)
    res = sweep.run(cfg, out=out, keep_state=True)
    assert res["chunks_damaged"] == 2 and res["chunks_run"] == 2 and res["chunks_resumed"] == 1
    assert res["summaries"] == first["summaries"] and res["table"] == first["table"]


def test_a_sweep_refused_for_its_values_claims_no_folder(tmp_path):
    with pytest.raises(ValueError, match=r"\[sweep.params\].*delay"):
        sweep.run(_cfg(params={"operator.delay": {"values": [-0.1]}}), out=tmp_path)
    assert not (tmp_path / "tiny-sweep-chunks").exists() and not list(tmp_path.iterdir())


def test_metric_is_checked_before_any_trial_and_is_not_in_the_fingerprint(runs, tmp_path):
    with pytest.raises(ValueError, match=r"\[sweep\] metric: 'cots' is not a metric"):
        sweep.run(_cfg(metric="cots"), out=tmp_path)
    assert not list(tmp_path.glob("*/*.npz"))
    res = sweep.run(_cfg(metric="success"), out=runs["out"], keep_state=True)  # the corrected rerun reuses the chunks
    assert res["chunks_resumed"] == 3 and res["chunks_run"] == 0 and res["metric"] == "success"


def test_out_naming_a_file_is_refused_before_any_work(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(ValueError, match="out: .* is a file"):
        sweep.run(_cfg(), out=f)


def test_parameters_are_range_checked_with_one_definition():
    cfg = _cfg()
    loop = PL.build(cfg)
    keys = PL.trial_keys(cfg, 0, 2)
    for bad, match in (
        ({"arbiter.alpha_min": float("nan")}, "finite"),
        ({"arbiter.alpha_min": 7.0}, r"\[0, 1\]"),
        ({"operator.change_prob": 5.0}, "change_prob"),
        ({"operator.delay": 1.0}, "max_delay_steps"),
    ):
        with pytest.raises(ValueError, match=match):
            PL.evaluate(loop, bad, keys)
    for bad, match in (({"operator.change_prob": 5.0}, "change_prob"), ({"operator.delay": 100.0}, "delay")):
        with pytest.raises(ValueError, match=match):
            PL.build(cfg.replace(**{k: v for k, v in bad.items()}))
    # a long delay grows the operator's buffer instead of being capped at it
    long = PL.build(cfg.replace(**{"operator.delay": 0.9}))
    assert long.operator.max_delay_steps == round((0.9 + cfg.operator.reaction_time) / 0.02)
    with pytest.raises(ValueError, match=r"\[sweep.params\].*bump_fraction"):
        sweep.run(_cfg(params={"operator.bump_fraction": {"values": [0.0]}}))


def test_a_garbage_fingerprint_is_named(tmp_path):
    d = tmp_path / "tiny-sweep-chunks"
    d.mkdir()
    (d / "fingerprint.json").write_text("{not json")
    with pytest.raises(ValueError, match="fingerprint.json is damaged"):
        sweep.run(_cfg(), out=tmp_path)
