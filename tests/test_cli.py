"""The `jaxtele` command line: list, run --help, demo --help, errors, and a tiny run end to end."""

import json

import pytest

from jaxtele import cli
from jaxtele.engine import config


def test_list_shows_the_shipped_configs(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("reach", "peg_in_hole", "pointing"):
        assert name in out


@pytest.mark.parametrize(
    "command, words",
    [
        (["run", "--help"], ("CONFIG", "--trials", "--seed", "--out", "results.json")),
        (["demo", "--help"], ("--trials", "--real", "TP-HSMM")),
        (["list", "--help"], ("shipped",)),
        (["bench-predict", "--help"], ("--quick", "--only", "--predictors", "--merge", "fraction observed")),
        (["--help"], ("jaxtele run CONFIG", "jaxtele demo")),
    ],
)
def test_help_explains_each_command(capsys, command, words):
    with pytest.raises(SystemExit) as e:
        cli.main(command)
    assert e.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    for w in words:
        assert w in out


def test_bench_predict_passes_its_options_on(monkeypatch):
    seen = []
    monkeypatch.setattr(cli.predictor_bench, "main", seen.append)
    assert (
        cli.main(["bench-predict", "--only", "letters", "--predictors", "ioc_frame", "--merge", "old", "--out", "new"])
        == 0
    )
    assert cli.main(["bench-predict", "--quick"]) == 0
    assert seen == [
        ["--only", "letters", "--predictors", "ioc_frame", "--merge", "old", "--out", "new"],
        ["--quick", "--out", "jaxtele-predict"],
    ]


def test_run_reports_config_errors(tmp_path, capsys):
    assert cli.main(["run", "no_such_config"]) == 2
    assert "neither a file nor a shipped config" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('experiment = "reach"\n[operator]\nspeed_cv = "fast"\n')
    assert cli.main(["run", str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.toml: [operator] speed_cv: expected float, got str" in capsys.readouterr().err
    assert cli.main(["run", "reach", "--trials", "0", "--out", str(tmp_path)]) == 2
    assert "n_trials" in capsys.readouterr().err
    assert not (tmp_path / "reach").exists()


def test_run_a_tiny_config_end_to_end(tmp_path, capsys):
    # tests/test_recipes.py's tiny peg-in-hole config, so that in one pytest session (one xdist group)
    # its compiled trials are reused
    from test_recipes import tiny

    cfg = tmp_path / "tiny_peg.toml"
    cfg.write_text(config.to_toml(tiny("peg_in_hole").replace(name="tiny_peg")))
    assert (
        cli.main(["run", str(cfg), "--trials", "6", "--seed", "3", "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    )
    out = capsys.readouterr().out
    assert "insertion phase" in out and "alpha=0.5" in out
    doc = json.loads((tmp_path / "o" / "tiny_peg" / "results.json").read_text())
    assert doc["seed"] == 3 and doc["n_trials"] == 6 and doc["name"] == "tiny_peg"
    assert set(doc["metrics"]) == {"alpha=0", "alpha=0.5", "hindsight"}


# ----------------------------------------------------------------------------- version, config show, overrides


def test_version_and_config_show_with_overrides(capsys, tmp_path):
    import jaxtele

    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"jaxtele {jaxtele.__version__}"
    assert (
        cli.main(
            [
                "config",
                "show",
                "pointing",
                "--set",
                "arbiter.alpha_min=0.25",
                "--set",
                "arbiter.method=step",
                "--set",
                "demos.path=d.npz",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    cfg = config.loads(text, "pointing.toml")
    assert cfg == config.load("pointing").replace(
        **{"arbiter.alpha_min": 0.25, "arbiter.method": "step", "demos.path": str(tmp_path.cwd() / "d.npz")}
    )
    assert cli.main(["config", "show", "pointing", "--set", "arbiter.alpha_min=7"]) == 2
    assert "[arbiter] alpha_min: expected a value in [0, 1]" in capsys.readouterr().err
    assert cli.main(["config", "keys", "reach"]) == 0
    assert "[arbiter]" in capsys.readouterr().out
    assert cli.main(["config", "keys", "nope"]) == 2  # the built-in experiments are named
    err = capsys.readouterr().err
    assert "experiment: expected one of" in err and "'reach'" in err and "'ear'" in err and "'nope'" in err


def test_no_stdout_line_starts_with_failed_to_import_and_every_lazy_submodule_loads():
    import subprocess
    import sys

    code = (
        "import jaxtele\nfor n in jaxtele._SUBMODULES:\n    getattr(jaxtele, n)\n"
        "from jaxtele import cli\ncli.main(['list'])\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "reach" in r.stdout
    assert not [line for line in r.stdout.splitlines() if line.startswith("Failed to import")]
