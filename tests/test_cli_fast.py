"""The command line's quick commands import no JAX or MuJoCo (--version, --help, list, config show
and config keys, whose output is the loaded config's), list agrees with the loaded configs, and
the computing commands keep compiled programs in the cache folder unless told not to."""

import json
import os
import subprocess
import sys

import pytest

import jaxtele
from jaxtele import cli
from jaxtele.engine import cache, config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROBE = (
    "import json, sys\nfrom jaxtele import cli\ncode = 0\ntry:\n    code = cli.main(sys.argv[1:])\n"
    "except SystemExit as e:\n    code = e.code\n"
    "print(json.dumps({'code': code, 'heavy': sorted(m for m in ('jax', 'jaxlib', 'mujoco', 'numpy', "
    "'jaxtele.engine.config', 'jaxtele.recipes.reach') if m in sys.modules)}), file=sys.stderr)\n"
)


def _probe(*argv, env=None):
    r = subprocess.run(
        [sys.executable, "-c", PROBE, *argv],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env=env,
    )
    return r.stdout, json.loads(r.stderr.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--version"], (f"jaxtele {jaxtele.__version__}",)),
        (["--help"], ("jaxtele run CONFIG", "jaxtele list", "jaxtele reproduce", "--refit", "~/.cache/jaxtele")),
        (["list"], ("reach", "pointing", "collimator")),
    ],
)
def test_quick_commands_import_no_jax_nor_mujoco(argv, words):
    out, seen = _probe(*argv)
    assert seen == {"code": 0, "heavy": []}
    for w in words:
        assert w in out


def test_version_import_alone_imports_no_jax():
    code = "import sys, jaxtele\nprint(jaxtele.__version__, 'jax' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.stdout.split() == [jaxtele.__version__, "False"]


def test_list_shows_what_the_loaded_configs_say(capsys):
    assert cli.main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    shipped = config.shipped()
    assert [line.split()[0] for line in lines] == list(shipped)
    for line, path in zip(lines, shipped.values()):
        cfg = config.load(path)
        assert line.split()[1:4] == [cfg.experiment, str(cfg.n_trials), "trials"]
        assert line.split()[4] == cfg.physics and line.endswith(cfg.description)


def test_run_help_still_lists_the_physics_and_the_cache_flags(capsys):
    from jaxtele.sim import trial

    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--refit" in out and "--cache-dir" in out and "--no-compilation-cache" in out
    assert "{" + ",".join(("auto",) + tuple(trial.PHYSICS)) + "}" in out
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "reach", "--physics", "nope"])
    assert e.value.code == 2


COMPILE = (
    "import os, sys\nfrom jaxtele.engine import cache\nprint(cache.enable_compilation_cache())\n"
    "import jax, jax.numpy as jnp\n"
    "jax.jit(lambda x: jnp.sin(x) * 2.0 + jnp.cos(x))(jnp.arange(7.0)).block_until_ready()\n"
)


@pytest.mark.parametrize("switch, kept", [("1", True), ("0", False)])
def test_compiled_programs_are_kept_in_the_cache_folder_unless_turned_off(tmp_path, switch, kept):
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update({cache.ENV_DIR: str(tmp_path / "c"), cache.ENV_COMPILATION: switch})
    r = subprocess.run(
        [sys.executable, "-c", COMPILE], check=False, capture_output=True, text=True, timeout=300, cwd=ROOT, env=env
    )
    assert r.returncode == 0, r.stderr[-2000:]
    files = list((tmp_path / "c" / "jax").glob("*")) if (tmp_path / "c" / "jax").is_dir() else []
    assert bool(files) == kept
    assert r.stdout.split()[-1] == (str(tmp_path / "c" / "jax") if kept else "None")


def test_the_cache_folder_flag_and_refit_reach_the_fit(monkeypatch, tmp_path):
    seen = {}

    def fake_run(cfg, **kw):
        seen.update(
            dir=os.environ[cache.ENV_DIR], refit=cache.refit_requested(), compile=os.environ[cache.ENV_COMPILATION]
        )
        raise ValueError("stop here")

    monkeypatch.setattr(cli.recipes, "run", fake_run)
    monkeypatch.setenv(cache.ENV_COMPILATION, "1")
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "before"))
    assert (
        cli.main(
            [
                "run",
                "reach",
                "--out",
                str(tmp_path / "o"),
                "--cache-dir",
                str(tmp_path / "x"),
                "--refit",
                "--no-compilation-cache",
            ]
        )
        == 2
    )
    assert seen == {"dir": str(tmp_path / "x"), "refit": True, "compile": "0"}
    assert not cache.refit_requested()  # only within the command


SHIPPED = sorted(config.shipped())


@pytest.mark.parametrize("name", SHIPPED)
def test_config_show_and_keys_import_no_jax_nor_mujoco_nor_a_recipe(name):
    from jaxtele.engine import registry

    cfg = config.load(name)
    for argv, want in (
        (["config", "show", name], config.to_toml(cfg)),
        (["config", "keys", cfg.experiment], config.describe(cfg.experiment) + "\n"),
    ):
        out, seen = _probe(*argv)
        assert seen["code"] == 0
        assert [m for m in seen["heavy"] if m != "numpy"] == [], argv
        assert out == want, argv
    # the recipe validates against the very schema the quick path reads
    assert registry.get(cfg.experiment).schema is registry.schema(cfg.experiment) is cfg.schema


def test_every_built_in_experiment_has_its_schema_module():
    import pkgutil

    from jaxtele.engine import registry
    from jaxtele.recipes import schemas

    modules = {m.name for m in pkgutil.iter_modules(schemas.__path__)}
    assert modules == set(registry.builtin())


def test_the_schemas_defaults_are_the_jax_modules_values():
    from jaxtele.methods import arbitration, ear_tasks, hindsight
    from jaxtele.recipes import schemas
    from jaxtele.recipes.schemas import ear
    from jaxtele.sim import params, plants

    assert params.PHYSICS == plants.PHYSICS
    assert ear.CLICK_SIGMA == ear_tasks.CLICK_SIGMA
    defaults = {f"hindsight_{k}": v for k, v in hindsight.HindsightParams()._asdict().items()}
    assert {k: f.default for k, f in schemas.HINDSIGHT_ARBITER.items()} == defaults
    assert schemas.INTENT_OR_HINDSIGHT == (*arbitration.INTENT_METHODS, "hindsight")


USER_RECIPE = """
from jaxtele.recipes import reach
from jaxtele.engine.registry import Recipe
from jaxtele.engine.schema import Field

RECIPE = reach.RECIPE._replace(
    name="mine", schema=reach.SCHEMA.extend({"arbiter": {"gain": Field(float, 0.25)}}, name="mine")
)
"""


def test_config_keys_and_show_of_a_recipe_of_ones_own(tmp_path):
    (tmp_path / "my_recipe.py").write_text(USER_RECIPE)
    (tmp_path / "mine.toml").write_text('experiment = "my_recipe:RECIPE"\n[arbiter]\ngain = 0.5\n')
    both = (
        "from jaxtele import cli\n"
        "assert cli.main(['config', 'keys', 'my_recipe:RECIPE']) == 0\n"
        "assert cli.main(['config', 'show', 'mine.toml']) == 0\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", both],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": ROOT},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.splitlines()
    for w in ("  gain (float) = 0.25", "[robot]", 'experiment = "my_recipe:RECIPE"', "gain = 0.5"):
        assert w in lines, w
