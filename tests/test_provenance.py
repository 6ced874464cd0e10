"""Result folders: a schema id per kind, provenance (argv, versions of every package, git commit
in a checkout and None outside one), the trial conditions first in trials.csv, the join key,
earlier folders kept unless overwrite, results.load of runs and sweeps (plain arrays without
pandas)."""
import json
import subprocess

import numpy as np
import pytest

from jaxtele import results as R


def _trials():
    return {"direct": {"completion_time": np.array([1.0, 2.0]), "success": np.array([True, False]),
                       "goal": np.array([0, 1]), "mind_change": np.array([False, True])}}


def test_write_run_schema_provenance_conditions_and_keeping_earlier_runs(tmp_path):
    a = R.write_run(tmp_path, "x", {"name": "x"}, _trials(), overwrite=False)
    b = R.write_run(tmp_path, "x", {"name": "x", "note": 2}, _trials(), overwrite=False)
    c = R.write_run(tmp_path, "x-sweep", {"kind": "sweep"}, {0: _trials()["direct"]}, key="point", overwrite=False)
    assert (a.name, b.name, c.name) == ("x", "x-2", "x-sweep")
    assert "note" not in json.loads((a / "results.json").read_text())                   # the first is kept
    doc = json.loads((b / "results.json").read_text())
    assert doc["schema"] == R.SCHEMAS["run"] == R.SCHEMA and doc["kind"] == "run" and doc["join_key"] == "group"
    assert doc["intervals"] == {"completion_time": "t", "success": "wilson"}              # conditions are not metrics
    assert doc["provenance"]["argv"] and doc["provenance"]["cwd"]
    header = (b / "trials.csv").read_text().splitlines()[0].split(",")
    assert header == ["group", "trial", "goal", "mind_change", "completion_time", "success"]
    sweep_doc = json.loads((c / "results.json").read_text())
    assert sweep_doc["schema"] == R.SCHEMAS["sweep"] and sweep_doc["join_key"] == "point"
    assert (c / "trials.csv").read_text().splitlines()[1].startswith("0,0,")
    R.write_run(tmp_path, "x", {"name": "x", "note": 3}, _trials())                       # overwrite (the default)
    assert json.loads((a / "results.json").read_text())["note"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x", "x-2", "x-sweep"]
    assert R.free_name(tmp_path, "x") == "x-3" and R.free_name(tmp_path, "y") == "y"
    with pytest.raises(ValueError, match="kind"):
        R.write_run(tmp_path, "z", {}, _trials(), kind="bench")


def test_versions_and_git_provenance(tmp_path):
    v = R.versions()
    assert {"jaxtele", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy", "optax", "orbax-checkpoint",
            "python"} <= set(v) and all(v[k] for k in ("jax", "jaxlib", "mujoco", "mujoco-mjx"))
    assert R.git_info(tmp_path) is None                                                    # not a checkout
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "f").write_text("1")
    subprocess.run(["git", "-C", str(tmp_path), "add", "f"], check=True)
    subprocess.run(["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "m"],
                   check=True)
    head = subprocess.run(["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    assert R.git_info(tmp_path) == {"commit": head.strip(), "dirty": False}
    (tmp_path / "f").write_text("2")
    assert R.git_info(tmp_path)["dirty"] is True


def test_load_reads_runs_and_sweeps_back(tmp_path):
    f = R.write_run(tmp_path, "s", {"kind": "sweep"}, {0: _trials()["direct"], 1: _trials()["direct"]}, key="point")
    (f / "points.csv").write_text("point,arbiter.alpha\n0,0.1\n1,0.2\n")
    r = R.load(f / "results.json")
    assert r.folder == f and r.doc["kind"] == "sweep"
    if R.pd is None:                                       # plain arrays (pandas is optional)
        np.testing.assert_array_equal(r.trials["point"], [0, 0, 1, 1])
        np.testing.assert_array_equal(r.trials["completion_time"], [1.0, 2.0, 1.0, 2.0])
        np.testing.assert_array_equal(r.points["arbiter.alpha"], [0.1, 0.2])
    else:
        assert r.trials["point"].tolist() == [0, 0, 1, 1] and r.points["arbiter.alpha"].tolist() == [0.1, 0.2]
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.json").write_text('{"schema": "other"}')
    with pytest.raises(ValueError, match="not a jaxtele results document"):
        R.load(tmp_path / "bad")
