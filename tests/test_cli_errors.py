"""The CLI's foreseeable errors are one line naming the input and the fix, exit code 2, no
traceback, checked before any work; results.load refuses a trials.csv cut short or deleted."""

import os

import numpy as np
import pytest

from jaxtele import cli, recipes
from jaxtele.engine import config, results


def _error(capsys, argv, *words):
    """Run the CLI in process (an exception escaping main would fail the test: no traceback) and
    return its one stderr line, which must hold every word."""
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"jaxtele {argv[0]}: error: "), err
    for w in words:
        assert w in err, (w, err)
    return err


def test_seed_out_of_range(capsys, tmp_path):
    for argv in (["run", "reach"], ["sweep", "reach"], ["tune", "reach"], ["demo"]):
        _error(capsys, argv + ["--seed", str(2**70), "--out", str(tmp_path)], "--seed", "0..")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("command", [["run", "reach"], ["sweep", "reach"], ["tune", "reach"], ["demo"]])
def test_out_under_a_file_or_a_file_refused_before_any_work(capsys, tmp_path, command, monkeypatch):
    f = tmp_path / "a_file"
    f.write_text("x")
    # the work would be the config, the fit and the trials: none may start
    monkeypatch.setattr(config, "load", lambda *a, **k: pytest.fail("work started before --out was checked"))
    _error(capsys, command + ["--out", str(f / "sub" / "dir")], "out:", str(f), "lies under the file")
    _error(capsys, command + ["--out", str(f)], "out:", "is a file")


def test_unwritable_out_refused_before_any_work(capsys, tmp_path, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    if os.access(locked, os.W_OK):  # root writes anywhere: simulate the permission bits
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, mode: False if os.fspath(p) == str(locked) else real(p, mode))
    monkeypatch.setattr(config, "load", lambda *a, **k: pytest.fail("work started before --out was checked"))
    _error(capsys, ["run", "reach", "--out", str(locked / "new")], "out:", str(locked), "not writable")


def test_binary_config_names_the_file(capsys, tmp_path):
    p = tmp_path / "model.toml"
    p.write_bytes(bytes(range(256)))
    _error(capsys, ["run", str(p), "--out", str(tmp_path)], str(p), "not a text file", "TOML")
    _error(capsys, ["config", "show", str(p)], str(p))


def test_a_builder_path_that_is_not_a_builder_is_refused_before_the_fit(capsys, tmp_path, monkeypatch):
    from jaxtele.engine import pipeline

    monkeypatch.setattr(pipeline, "fit", lambda *a, **k: pytest.fail("the fit started"))
    for table, spec in (("arbiter", "math:sqrt"), ("predictor", "os.path:basename")):
        p = tmp_path / f"{table}.toml"
        p.write_text(config.to_toml(config.load("reach").replace(**{f"{table}.builder": spec})))
        _error(
            capsys,
            ["run", str(p), "--trials", "2", "--out", str(tmp_path / "o")],
            f"[{table}] builder",
            spec,
            "not a builder",
        )
    assert not (tmp_path / "o" / "reach").exists()


def test_an_os_error_is_one_line_naming_the_path(capsys, tmp_path, monkeypatch):
    def denied(*a, **k):
        raise PermissionError(13, "Permission denied", "/somewhere/trials.csv")

    monkeypatch.setattr(recipes, "run", denied)
    _error(capsys, ["run", "reach", "--out", str(tmp_path)], "/somewhere/trials.csv", "Permission denied")


# ----------------------------------------------------------------------------- results.load


@pytest.fixture
def folder(tmp_path):
    trials = {
        "a": {"cost": np.arange(3.0), "success": np.array([True, False, True])},
        "b": {"cost": np.arange(2.0) + 0.5, "success": np.array([True, True])},
    }
    return results.write_run(tmp_path, "tiny", {"name": "tiny"}, trials)


def test_load_checks_the_rows_results_json_records(folder):
    res = results.load(folder)
    assert res.doc["trials_rows"] == 5
    cost = res.trials["cost"]
    np.testing.assert_allclose(np.asarray(cost), [0.0, 1.0, 2.0, 0.5, 1.5])


def test_load_refuses_a_csv_truncated_mid_row(folder):
    f = folder / "trials.csv"
    f.write_bytes(f.read_bytes()[:-4])
    with pytest.raises(ValueError, match="path: .*trials.csv is truncated"):
        results.load(folder)


def test_load_refuses_missing_rows(folder):
    f = folder / "trials.csv"
    lines = f.read_bytes().splitlines(keepends=True)
    f.write_bytes(b"".join(lines[:-2]))  # two whole rows gone: row boundaries intact
    with pytest.raises(ValueError, match="has 3 trial rows, results.json records 5"):
        results.load(folder)


def test_load_refuses_a_deleted_csv(folder):
    (folder / "trials.csv").unlink()
    with pytest.raises(ValueError, match="path: .* has no trials.csv"):
        results.load(folder)
