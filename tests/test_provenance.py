"""Result folders: a schema id per kind, provenance (argv, versions of every package, git commit
in a checkout and None outside one), the trial conditions first in trials.csv, the join key,
earlier folders kept unless overwrite, results.load of runs and sweeps (plain arrays without
pandas)."""

import json
import subprocess

import numpy as np
import pytest

from jaxtele.engine import results


def _trials():
    return {
        "direct": {
            "completion_time": np.array([1.0, 2.0]),
            "success": np.array([True, False]),
            "goal": np.array([0, 1]),
            "mind_change": np.array([False, True]),
        }
    }


def test_write_run_schema_provenance_conditions_and_keeping_earlier_runs(tmp_path):
    a = results.write_run(tmp_path, "x", {"name": "x"}, _trials(), overwrite=False)
    b = results.write_run(tmp_path, "x", {"name": "x", "note": 2}, _trials(), overwrite=False)
    c = results.write_run(
        tmp_path, "x-sweep", {"kind": "sweep"}, {0: _trials()["direct"]}, key="point", overwrite=False
    )
    assert (a.name, b.name, c.name) == ("x", "x-2", "x-sweep")
    assert "note" not in json.loads((a / "results.json").read_text())  # the first is kept
    doc = json.loads((b / "results.json").read_text())
    assert (
        doc["schema"] == results.SCHEMAS["run"] == results.SCHEMA
        and doc["kind"] == "run"
        and doc["join_key"] == "group"
    )
    assert doc["intervals"] == {"completion_time": "t", "success": "wilson"}  # conditions are not metrics
    assert doc["provenance"]["argv"] and doc["provenance"]["cwd"]
    header = (b / "trials.csv").read_text().splitlines()[0].split(",")
    assert header == ["group", "trial", "goal", "mind_change", "completion_time", "success"]
    sweep_doc = json.loads((c / "results.json").read_text())
    assert sweep_doc["schema"] == results.SCHEMAS["sweep"] and sweep_doc["join_key"] == "point"
    assert (c / "trials.csv").read_text().splitlines()[1].startswith("0,0,")
    results.write_run(tmp_path, "x", {"name": "x", "note": 3}, _trials())  # overwrite (the default)
    assert json.loads((a / "results.json").read_text())["note"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x", "x-2", "x-sweep"]
    assert results.free_name(tmp_path, "x") == "x-3" and results.free_name(tmp_path, "y") == "y"
    with pytest.raises(ValueError, match="kind"):
        results.write_run(tmp_path, "z", {}, _trials(), kind="bench")


def test_versions_and_git_provenance(tmp_path):
    v = results.versions()
    heavy = ("jax", "jaxlib", "mujoco", "mujoco-mjx")
    assert set(heavy) | {"numpy", "scipy", "optax", "orbax-checkpoint"} <= set(results.PACKAGES)
    assert {"jaxtele", "python", *results.PACKAGES} <= set(v) and all(v[k] for k in heavy)
    assert results.git_info(tmp_path) is None  # not a checkout
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "f").write_text("1")
    subprocess.run(["git", "-C", str(tmp_path), "add", "f"], check=True)
    subprocess.run(
        ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "m"], check=True
    )
    head = subprocess.run(["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    assert results.git_info(tmp_path) == {"commit": head.strip(), "dirty": False}
    (tmp_path / "f").write_text("2")
    assert results.git_info(tmp_path)["dirty"] is True


def test_load_reads_runs_and_sweeps_back(tmp_path):
    f = results.write_run(
        tmp_path, "s", {"kind": "sweep"}, {0: _trials()["direct"], 1: _trials()["direct"]}, key="point"
    )
    (f / "points.csv").write_text("point,arbiter.alpha\n0,0.1\n1,0.2\n")
    r = results.load(f / "results.json")
    assert r.folder == f and r.doc["kind"] == "sweep"
    if results.pd is None:  # plain arrays (pandas is optional)
        np.testing.assert_array_equal(r.trials["point"], [0, 0, 1, 1])
        np.testing.assert_array_equal(r.trials["completion_time"], [1.0, 2.0, 1.0, 2.0])
        np.testing.assert_array_equal(r.points["arbiter.alpha"], [0.1, 0.2])
    else:
        assert r.trials["point"].tolist() == [0, 0, 1, 1] and r.points["arbiter.alpha"].tolist() == [0.1, 0.2]
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.json").write_text('{"schema": "other"}')
    with pytest.raises(ValueError, match="not a jaxtele results document"):
        results.load(tmp_path / "bad")


# ----------------------------------------------------------------------------- reproduce --check


def _reach_run(tmp_path, **over):
    from jaxtele.engine import config

    cfg = config.load("reach").replace(**over)
    # a sweep's document: a run's would have the pipeline's writer save the run's model, fitting one
    return results.write_run(
        tmp_path / "runs",
        "reach",
        {
            "name": "reach",
            "experiment": "reach",
            "config": cfg.as_dict(),
            "provenance": results.provenance(["jaxtele", "run", "reach"]),
        },
        _trials(),
        kind="sweep",
    )


def _shipped_reach_changed(tmp_path, monkeypatch, *edits):
    from jaxtele.engine import config, shipped

    text = config.shipped()["reach"].read_text()
    for old, new in edits:
        assert old in text
        text = text.replace(old, new, 1)
    changed = tmp_path / "shipped" / "reach.toml"
    changed.parent.mkdir()
    changed.write_text(text)
    monkeypatch.setattr(shipped, "shipped", lambda: {"reach": changed})


def test_results_record_how_their_config_departs_from_the_shipped_one(tmp_path):
    folder = _reach_run(tmp_path, seed=3, n_trials=10, **{"arbiter.alpha": 0.3, "operator.device": "ideal"})
    doc = json.loads((folder / "results.json").read_text())
    assert doc["shipped_config"] == {
        "name": "reach",
        "overrides": {"seed": 3, "n_trials": 10, "arbiter.alpha": 0.3, "operator.device": "ideal"},
    }
    assert results.config_changes(doc) == []
    assert results.check_reproducible(folder)[0]
    plain = results.write_run(
        tmp_path, "x", {"name": "x", "config": {"experiment": "my.module:RECIPE", "seed": 0}}, _trials(), kind="sweep"
    )
    assert json.loads((plain / "results.json").read_text())["shipped_config"] is None  # nothing shipped to compare


def test_reproduce_check_fails_when_the_shipped_config_changed_since(tmp_path, monkeypatch, capsys):
    from jaxtele import cli

    folder = _reach_run(tmp_path, **{"arbiter.alpha": 0.3})
    page = tmp_path / "page.md"
    page.write_text(
        f"| a | b |\n| --- | --- |\n| 1 | 2 |\n\nMade by `jaxtele run reach` ({folder}/), see also "
        f"[the json]({folder / 'results.json'}).\n"
    )
    assert cli.main(["reproduce", "--check", str(page)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == f"{page}: quotes 1 results file(s)" and "matches the shipped config" in out
    # the forgetting DTW's discount changes in the shipped config; the run's own alpha override changes too
    _shipped_reach_changed(tmp_path, monkeypatch, ("discount = 0.5", "discount = 1.0"), ("alpha = 0.5", "alpha = 0.9"))
    assert cli.main(["reproduce", "--check", str(page)]) == 1
    out = capsys.readouterr().out
    assert "STALE" in out and "predictor.discount: made with 0.5, the shipped reach config now gives 1.0" in out
    assert "arbiter.alpha" not in out  # an override of the run: not stale
    doc = json.loads((folder / "results.json").read_text())
    del doc["config"]["predictor"]["discount"]  # made before the key existed
    assert results.config_changes(doc)[-1] == "keys the results do not record (added since): predictor.discount"
    assert cli.main(["reproduce", str(folder)]) == 0
    assert "jaxtele run reach" in capsys.readouterr().out


def test_reproduce_check_fails_on_files_it_cannot_check(tmp_path, capsys):
    from jaxtele import cli

    (tmp_path / "script.json").write_text(json.dumps({"rows": [1, 2], "command": "python x.py"}))
    page = tmp_path / "p.md"
    page.write_text("numbers from script.json\n")
    assert cli.main(["reproduce", "--check", str(page)]) == 1
    assert "records no effective config" in capsys.readouterr().out
    (tmp_path / "q.md").write_text("no file named here\n")
    ok, lines = results.check_reproducible(tmp_path / "q.md")
    assert not ok and "quotes no results file" in lines[0]


def test_the_shipped_configs_are_found_in_a_checkout_that_is_not_installed(monkeypatch):
    """A checkout on sys.path (no install, so no ``jaxtele.configs`` package): the repository's configs/."""
    from importlib import resources

    from jaxtele.engine import shipped

    def not_installed(name):
        raise ModuleNotFoundError(name)

    monkeypatch.setattr(resources, "files", not_installed)
    assert (shipped.shipped_dir() / "reach.toml").is_file()
