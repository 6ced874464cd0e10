"""What a researcher at the keyboard meets: intervals written one way, trials.csv floats without
float32 noise, paired tests naming their groups, a tuned point worse than its start said so,
Ctrl-C with one line and no folder, the new folder named only after the checks, a finished sweep
not run twice and its chunks removed, the tune and demo options, help examples that are valid.
Tiny sizes (one tiny pointing sweep; the rest runs no trial)."""

from __future__ import annotations

import csv
import json
import re

import _multiprocess_sweep
import numpy as np
import pytest

from jaxtele import cli
from jaxtele.engine import config, report, results
from jaxtele.recipes import handrail
from jaxtele.studies import sweep, tune

# ----------------------------------------------------------------------------- one way of writing


def test_intervals_are_written_one_way():
    assert report.format_interval(-6.8, -27.1, 13.5, 1) == "-6.8 [-27.1, 13.5]"
    share = {"kind": "proportion", "mean": 0.5, "ci_low": 0.25, "ci_high": 0.75}
    assert report.format_stat(share) == "50.0% [25.0, 75.0]"
    assert report.format_stat({"mean_diff": 0.25, "ci_low": 0.125, "ci_high": 0.375}, 2) == "0.25 [0.12, 0.38]"
    stat = {"mean": 12.0, "ci_low": 10.0, "ci_high": 14.0}
    row = {
        "delay": 5.0,
        "teleoperation": {"completion_time": stat, "success": {**stat, "mean": 0.5}},
        "autonomous": {"completion_time": stat, "success": {**stat, "mean": 0.5}},
        "difference": {"mean_diff": -6.8, "ci_low": -27.1, "ci_high": 13.5},
    }
    text = handrail._closed_md([row])
    assert "-6.8 [-27.1, 13.5]" in text and not re.search(r"\(\d[\d.]*-\d", text)


def test_trials_csv_floats_are_the_shortest_repr_of_their_dtype(tmp_path):
    x32 = np.array([1.56, 0.1, 1e-8, 123456.78, 2.0], np.float32)
    x64 = np.array([1.56, 0.1, 1 / 3, 2.0, 5e-324])
    folder = results.write_run(tmp_path, "f", {"kind": "sweep"}, {0: {"a": x32, "b": x64}}, key="point")
    with open(folder / "trials.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["a"] for r in rows][:3] == ["1.56", "0.1", "1e-08"]
    # each cell reads back as the same value of its dtype, and no shorter text would
    np.testing.assert_array_equal(np.array([r["a"] for r in rows], np.float32), x32)
    np.testing.assert_array_equal(np.array([float(r["b"]) for r in rows]), x64)
    assert [r["b"] for r in rows] == [repr(float(v)) for v in x64]


def test_a_paired_test_names_its_groups():
    a, b = np.array([3.0, 2.0, 4.0]), np.array([2.0, 2.5, 1.0])
    t = results.paired_ttest(a, b, "greater", name="initial -> tuned", metric="cost")
    assert (t["a"], t["b"]) == ("initial", "tuned")
    t = results.paired_ttest(a, b, "greater", name="x", labels=("direct", "assisted"))
    assert (t["a"], t["b"]) == ("direct", "assisted")


def test_tune_verdict_says_a_worse_point():
    worse = results.paired_ttest([1.0, 1.1, 0.9, 1.0], [1.5, 1.4, 1.6, 1.5], "greater", name="initial -> tuned")
    v = tune.verdict(worse)
    assert v["worse"] and not v["better"] and "WORSE" in v["message"]
    better = tune.verdict(results.paired_ttest([1.5, 1.4, 1.6, 1.5], [1.0, 1.1, 0.9, 1.0], "greater"))
    assert better["better"] and not better["worse"]


# ----------------------------------------------------------------------------- the command line


def test_the_help_examples_are_valid_for_the_experiments_they_name():
    examples = re.findall(r"jaxtele run (\w+) --set (\S+?)`", cli.__doc__)
    assert examples
    for name, text in examples:
        config.apply_sets(config.load(name), [text])  # raises if the key is not the experiment's


def test_demo_takes_physics_auto_and_tune_takes_trials():
    args = cli._parser().parse_args(["demo", "--physics", "auto"])
    assert args.physics == "auto"
    assert cli._parser().parse_args(["tune", "reach", "--trials", "16"]).trials == 16


def test_ctrl_c_prints_one_line_and_leaves_no_folder(tmp_path, monkeypatch, capsys):
    def interrupted_run(cfg, n_trials=None, seed=None, out=None, progress=False, print_fn=None):
        def draw(path):
            raise KeyboardInterrupt

        results.write_run(out, cfg.name, {"kind": "run"}, {"g": {"x": np.zeros(2)}}, {"f.png": draw})

    monkeypatch.setattr(cli.recipes, "run", interrupted_run)
    assert cli.main(["run", "reach", "--out", str(tmp_path), "--no-progress"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "interrupted" in err[0] and "Traceback" not in err[0]
    assert list(tmp_path.iterdir()) == []  # nor the temporary folder


def test_the_new_folder_is_named_only_after_the_checks(tmp_path, capsys):
    (tmp_path / "pointing").mkdir()
    assert cli.main(["run", "pointing", "--out", str(tmp_path), "--trials", "0", "--no-progress"]) == 2
    captured = capsys.readouterr()
    assert "pointing-2" not in captured.out + captured.err and "n_trials" in captured.err


# ----------------------------------------------------------------------------- a finished sweep


def test_a_finished_sweep_is_not_run_twice_and_its_chunks_are_removed(tmp_path):
    cfg = _multiprocess_sweep.tiny_cfg("edges")
    res = sweep.run(cfg, out=tmp_path, overwrite=False)
    assert not (tmp_path / "edges-sweep-chunks").exists() and (tmp_path / "edges-sweep" / "results.json").exists()
    lines = []
    again = sweep.run(cfg, out=tmp_path, overwrite=False, print_fn=lines.append)
    assert again["done"] and again["out"] == res["out"] and "done already" in lines[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["edges-sweep"]  # no edges-sweep-2, no chunks
    assert again["summaries"] == json.loads(json.dumps(results.to_json(res["summaries"])))
    other = sweep.run(cfg, out=tmp_path, n_trials=3, overwrite=False, keep_state=True)
    assert other["out"].endswith("edges-sweep-2") and (tmp_path / "edges-sweep-chunks").is_dir()


def test_ctrl_c_on_the_real_command_is_one_line_and_no_folder(tmp_path):
    """SIGINT to `jaxtele run reach` while it records its demonstrations (a compiled loop in
    flight): exit 130, one line on stderr, no folder."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=str(root))
    # a child inherits an ignored SIGINT (a shell's background job): give it the default, which an
    # interactive shell gives, for the moment of the spawn (no fork-time hook: JAX is threaded)
    before = signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "jaxtele.cli",
                "run",
                "reach",
                "--trials",
                "2",
                "--out",
                str(tmp_path),
                "--no-progress",
            ],
            cwd=root,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    finally:
        signal.signal(signal.SIGINT, before)
    lines = []
    for line in p.stdout:  # wait until the run is at work
        lines.append(line)
        if line.startswith("recording"):
            break
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 130, (lines, out, err)
    assert err.strip().splitlines() == [
        "jaxtele run: interrupted; nothing was written (a results folder appears only once complete)"
    ]
    assert list(tmp_path.iterdir()) == []


def test_tune_trials_is_checked_before_any_work(tmp_path):
    with pytest.raises(ValueError, match=r"n_trials: expected an integer >= 2"):
        tune.run(_multiprocess_sweep.tiny_cfg(), out=tmp_path, n_trials=1)
    assert list(tmp_path.iterdir()) == []
