"""A newcomer's path through the README, followed at tiny sizes: the install and test commands
(the test command is what .ci/run runs), the quick start's commands (every flag exists; the demo,
a run with an override and a sweep run on the tiny reach config of tests/test_recipes.py, so that
they share its compiled trials in one pytest session), the Python example, and the bring-your-own
arbiter named by the README (the example module and function exist, the round-trip script uses it)."""

import importlib.util
import json
import pathlib
import re
import shlex
import tomllib

import chex
import jax
import pytest

from jaxtele import cli
from jaxtele.core.hsmm import GaussianHSMM
from jaxtele.engine import config
from jaxtele.studies import demo

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
EXAMPLES = ROOT / "experiments" / "examples"


def _blocks(lang, text=README):
    return re.findall(rf"^ *```{lang}\n(.*?)^ *```", text, flags=re.M | re.S)


def _section(title):
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", README, flags=re.M | re.S)
    assert m, f"README: no section {title!r}"
    return m.group(1)


def _commands(block):
    """The shell commands of a block, without comments, one list of words each."""
    return [shlex.split(line.split("#")[0]) for line in block.splitlines() if line.split("#")[0].strip()]


def test_the_two_commands_install_and_run_the_demo_and_the_tests_that_ci_runs():
    install, tests = (_blocks("bash", _section("Install"))[i].strip() for i in (0, 1))
    steps = [s.strip() for s in install.split("&&")]
    assert steps == ["python3 -m venv .venv", ". .venv/bin/activate", "pip install -e .", "jaxtele demo"]
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["scripts"]["jaxtele"] == "jaxtele.cli:main"
    steps = [s.strip() for s in tests.split("&&")]
    assert steps[:3] == ["python3 -m venv .venv", ". .venv/bin/activate", 'pip install -e ".[dev]"']
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert 'python -m pip install -q -e ".[dev]"' in ci
    ran = [
        line
        for line in ci[ci.index('python -m pip install -q -e ".[dev]"') + 1 :]
        if line.startswith(("ruff", "python -m pytest"))
    ]
    assert steps[3:] == ran == ["ruff check .", "ruff format --check .", "python -m pytest"]
    dev = pyproject["project"]["optional-dependencies"]["dev"]
    assert any(re.fullmatch(r"ruff==[\d.]+", d) for d in dev), dev  # the lint CI runs is pinned


def test_every_quick_start_flag_is_one_of_its_command(capsys):
    commands = _commands(_blocks("bash", _section("Quick start"))[0])
    assert [c[:2] for c in commands] == [
        ["jaxtele", "demo"],
        ["jaxtele", "list"],
        ["jaxtele", "config"],
        ["jaxtele", "run"],
        ["jaxtele", "run"],
        ["jaxtele", "sweep"],
    ]
    for words in commands:
        sub = words[1:3] if words[1] == "config" else words[1:2]
        with pytest.raises(SystemExit) as e:
            cli.main([*sub, "--help"])
        assert e.value.code == 0
        usage = capsys.readouterr().out
        for flag in (w.split("=")[0] for w in words if w.startswith("--")):
            assert re.search(rf"{re.escape(flag)}\b", usage), f"{' '.join(words)}: {flag} is not in its --help"


def test_list_and_config_keys_answer(capsys):
    assert cli.main(["list"]) == 0
    assert "reach" in capsys.readouterr().out
    assert cli.main(["config", "keys", "reach"]) == 0
    assert re.search(r"^\s+alpha \(float\) = ", capsys.readouterr().out, flags=re.M)  # [arbiter] alpha


def _tiny_reach(tmp_path, **over):
    from test_recipes import tiny

    path = tmp_path / "tiny_reach.toml"
    path.write_text(config.to_toml(tiny("reach", **over).replace(name="tiny_reach")))
    return path


def test_the_demo_at_a_tiny_size(tmp_path):
    from test_recipes import tiny

    lines = []
    res = demo.run_main_demo(
        tmp_path, n_trials=4, seed=3, batch_size=4, progress=False, print_fn=lines.append, cfg=tiny("reach")
    )
    assert set(res["metrics"]) == {"direct", "assisted", "hindsight"} and res["n_trials"] == 4
    assert (tmp_path / "reach" / "results.json").is_file()


def test_a_run_with_an_override_then_a_sweep(tmp_path, capsys):
    path = _tiny_reach(tmp_path)
    out = tmp_path / "runs"
    assert cli.main(["run", str(path), "--trials", "4", "--out", str(out), "--no-progress"]) == 0
    assert (
        cli.main(["run", str(path), "--trials", "4", "--out", str(out), "--no-progress", "--set", "arbiter.alpha=0.3"])
        == 0
    )
    first = json.loads((out / "tiny_reach" / "results.json").read_text())
    second = json.loads((out / "tiny_reach-2" / "results.json").read_text())  # the first run is kept
    assert first["config"]["arbiter"]["alpha"] != 0.3 and second["config"]["arbiter"]["alpha"] == 0.3
    assert first["n_trials"] == second["n_trials"] == 4
    sweep_cfg = _tiny_reach(
        tmp_path, **{"sweep.params": {"arbiter.alpha": {"values": [0.0, 0.5]}}, "sweep.n_trials": 2, "sweep.chunk": 4}
    )
    capsys.readouterr()
    assert cli.main(["sweep", str(sweep_cfg), "--out", str(out), "--no-progress"]) == 0
    assert "4 trial evaluations" in capsys.readouterr().out
    doc = json.loads((out / "tiny_reach-sweep" / "results.json").read_text())
    assert doc["kind"] == "sweep" and doc["n_points"] == 2 and doc["n_trials"] == 2


def test_the_python_example_runs_and_gives_a_gaussian_hsmm():
    (code,) = _blocks("python", _section("Quick start"))
    scope = {}
    exec(compile(code, "README.md", "exec"), scope)
    product = scope["product"]
    assert isinstance(product, GaussianHSMM)
    K, D = product.means.shape
    assert K == 3 and D == scope["data"].demos.shape[-1]
    chex.assert_shape([product.init, product.dur_mean, product.dur_std], (K,))
    chex.assert_shape(product.covs, (K, D, D))
    chex.assert_tree_all_finite(jax.tree.leaves(product))


def test_the_bring_your_own_arbiter_is_the_shipped_example():
    (block,) = _blocks("toml", _section("Bring your own"))
    arbiter = tomllib.loads(block)["arbiter"]
    module, function = arbiter["builder"].split(":")
    spec = importlib.util.spec_from_file_location(module, EXAMPLES / f"{module}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert callable(getattr(mod, function))
    # the round trip CI runs (tests/test_byo.py) uses the same builder and parameter
    script = (EXAMPLES / "byo_run.py").read_text()
    assert f'builder = "{arbiter["builder"]}"' in script and "power" in script
    for name in re.findall(r"experiments/examples/[\w.]+", README):
        assert (ROOT / name).exists(), name
