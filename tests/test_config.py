"""Experiment configs: every shipped config loads into a frozen typed Config hashed by value;
invalid configs give errors naming the key."""

import dataclasses
import pathlib

import pytest

from jaxtele.engine import config, registry

BASE = 'experiment = "reach"\n'


def test_every_shipped_config_loads_with_defaults_filled():
    cfgs = config.shipped()
    assert set(cfgs) == set(registry.builtin()) == {"reach", "peg_in_hole", "pointing", "collimator", "handrail", "ear"}
    for name, path in cfgs.items():
        cfg = config.load(name)
        assert cfg == config.load(path)  # by name or by path, the same
        assert hash(cfg) == hash(config.load(path))
        assert cfg.name == name and cfg.experiment == name
        # MJX on an accelerator, kinematic on a CPU; the collimator and handrail loops have a kinematic
        # plant only (their configs say so)
        assert cfg.physics == ("kinematic" if name in ("collimator", "handrail") else "auto"), name
        d = cfg.as_dict()
        assert cfg.schema is config.schema_of(name) is registry.get(name).schema
        assert set(d) == set(config.TOP) | set(cfg.schema)
        for section, fields in cfg.schema.items():
            assert set(d[section]) == set(fields)
            assert {f.name for f in dataclasses.fields(getattr(cfg, section))} == set(fields)
    assert config.load("reach").model.n_states == 3 and config.load("peg_in_hole").model.n_states == 4
    assert config.load("pointing").operator.device == "depth_camera"
    assert config.load("reach").predictor.beta == 50.0 and config.load("reach").demos.n_demos == 15


def test_config_is_frozen_and_replace_revalidates():
    cfg = config.load("reach")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.arbiter.alpha = 0.1
    c2 = cfg.replace(seed=3, **{"arbiter.alpha": 0.25, "analysis.fractions": [0.5, 1.0]})
    assert (c2.seed, c2.arbiter.alpha, c2.analysis.fractions) == (3, 0.25, (0.5, 1.0))
    assert cfg.seed == 0 and cfg.arbiter.alpha == 0.5  # the original is unchanged
    assert c2 != cfg and c2 == config.load("reach").replace(
        seed=3, **{"arbiter.alpha": 0.25, "analysis.fractions": [0.5, 1.0]}
    )
    with pytest.raises(ValueError, match=r"\[arbiter\] alpha: expected a value in \[0, 1\]"):
        cfg.replace(**{"arbiter.alpha": 2.0})
    with pytest.raises(ValueError, match="unknown table"):
        cfg.replace(**{"nope.alpha": 2.0})


def test_defaults_and_int_for_float():
    cfg = config.loads(BASE + "[operator]\nspeed_cv = 1\n", "x.toml")
    assert cfg.operator.speed_cv == 1.0 and isinstance(cfg.operator.speed_cv, float)
    assert cfg.name == "x" and cfg.seed == 0 and cfg.arbiter.alpha == 0.5
    assert config.operator_params(cfg).speed_cv == 1.0


@pytest.mark.parametrize(
    "text, message",
    [
        ('[operator]\nspeed_cv = "fast"\n', "reach.toml: [operator] speed_cv: expected float, got str"),
        ("[operator]\nspeedcv = 0.1\n", "reach.toml: [operator] speedcv: unknown key"),
        ("trials = 3\n", "reach.toml: trials: unknown key"),
        ("[bogus]\nx = 1\n", "reach.toml: bogus: unknown key"),
        ("n_trials = 2.5\n", "reach.toml: n_trials: expected int, got float"),
        ("n_trials = true\n", "reach.toml: n_trials: expected int, got bool"),
        ("n_trials = 0\n", "reach.toml: n_trials: expected > 0"),
        ('physics = "gpu"\n', "reach.toml: physics: expected one of"),
        ("[arbiter]\nalpha = 1.5\n", "reach.toml: [arbiter] alpha: expected a value in [0, 1]"),
        ('[operator]\ndevice = "mouse"\n', "reach.toml: [operator] device: expected one of"),
        ('[analysis]\nfractions = [0.1, "a"]\n', "reach.toml: [analysis] fractions: expected list of float"),
        ("operator = 3\n", "reach.toml: [operator]: expected a table, got int"),
    ],
)
def test_invalid_config_names_the_key(text, message):
    with pytest.raises(ValueError) as e:
        config.loads(BASE + text, "reach.toml")
    assert message in str(e.value)


def test_invalid_experiment_toml_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match="experiment: missing"):
        config.loads("seed = 1\n", "a.toml")
    with pytest.raises(ValueError, match="experiment: expected one of"):
        config.loads('experiment = "juggle"\n', "a.toml")
    with pytest.raises(ValueError, match="a.toml: not valid TOML"):
        config.loads("seed = = 1\n", "a.toml")
    with pytest.raises(ValueError, match="neither a file nor a shipped config"):
        config.load("no_such_config")
    with pytest.raises(ValueError, match="no such file"):
        config.load(tmp_path / "missing.toml")
    # a per-experiment key is unknown to another experiment
    with pytest.raises(ValueError, match=r"pointing.toml: \[arbiter\] alphas: unknown key"):
        config.loads('experiment = "pointing"\n[arbiter]\nalphas = [0.1]\n', "pointing.toml")


def test_describe_lists_keys():
    text = config.describe("pointing")
    assert "[arbiter]" in text and "gate_distance (float) = 0.6" in text


# ----------------------------------------------------------------------------- overrides, TOML, physics auto


def test_every_shipped_config_round_trips_through_toml():
    for name in config.shipped():
        cfg = config.load(name)
        assert config.loads(config.to_toml(cfg), f"{name}.toml") == cfg


def test_dotted_overrides_parse_toml_values_and_revalidate():
    assert config.parse_set("arbiter.alpha=0.3") == ("arbiter.alpha", 0.3)
    assert config.parse_set("arbiter.method = step") == ("arbiter.method", "step")  # a bare word: a string
    assert config.parse_set("analysis.fractions=[0.5, 1.0]") == ("analysis.fractions", [0.5, 1.0])
    assert config.parse_set("seed=3") == ("seed", 3)
    cfg = config.apply_sets(
        config.load("reach"),
        [
            "arbiter.alpha=0.3",
            "seed=4",
            "arbiter.params.power=2.0",
            "sweep.params.arbiter.alpha={low = 0.0, high = 1.0, n = 3}",
        ],
    )
    assert (cfg.arbiter.alpha, cfg.seed, dict(cfg.arbiter.params)) == (0.3, 4, {"power": 2.0})
    assert dict(cfg.sweep.params["arbiter.alpha"]) == {"low": 0.0, "high": 1.0, "n": 3}  # one entry replaced
    assert set(cfg.sweep.params) == set(config.load("reach").sweep.params)
    for bad, msg in (
        ("alpha", "expected KEY=VALUE"),
        ("arbiter.alpha=2.0", r"\[arbiter\] alpha: expected a value"),
        ("a b=1", "expected a key like"),
    ):
        with pytest.raises(ValueError, match=msg):
            config.apply_sets(config.load("reach"), [bad])


def test_physics_auto_is_the_default_and_resolves_by_backend(tmp_path):
    cfg = config.loads(BASE, "x.toml")
    assert cfg.physics == "auto"
    assert config.resolve_physics("auto", backend="cpu") == "kinematic"
    assert (
        config.resolve_physics("auto", backend="gpu") == "mjx" and config.resolve_physics("mjx", backend="cpu") == "mjx"
    )
    from jaxtele.recipes import builders

    lines = []
    with builders.progress_to(lines.append):
        assert builders.resolve_physics(cfg).physics == "kinematic"  # this suite runs on the CPU
    assert len(lines) == 1 and lines[0].startswith("physics auto -> kinematic")


def test_paths_are_relative_to_the_config_file(tmp_path):
    (tmp_path / "sub").mkdir()
    f = tmp_path / "sub" / "mine.toml"
    f.write_text(BASE + '[demos]\npath = "my_demos.npz"\n[model]\npath = "../runs/reach"\n')
    cfg = config.load(f)
    assert cfg.demos.path == str(tmp_path / "sub" / "my_demos.npz")
    assert pathlib.Path(cfg.model.path).resolve() == (tmp_path / "runs" / "reach").resolve()
    assert cfg.base_dir == str(tmp_path / "sub") and config.loads(BASE, "x.toml").demos.path == ""


def test_a_schema_checks_its_tables_and_extends_without_changing_its_base():
    base = config.schema_of("reach")
    mine = base.extend(
        {"analysis": {"repeats": config.Field(int, 2, config.positive)}, "extra": {"label": config.Field(str, "a")}},
        name="mine",
    )
    assert list(mine) == list(base) + ["extra"] and mine.name == "mine"
    assert list(mine["analysis"]) == ["fractions", "repeats"] and list(base["analysis"]) == ["fractions"]
    assert mine["arbiter"]["alpha"] is base["arbiter"]["alpha"]
    with pytest.raises(TypeError):
        base["analysis"]["repeats"] = config.Field(int, 2)  # read-only: a built-in stays as it is
    t = mine.table_type("analysis")
    assert t is mine.table_type("analysis") and t is not base.table_type("analysis")
    assert [f.name for f in dataclasses.fields(t)] == ["fractions", "repeats"]
    for tables, msg in (
        ({"seed": {}}, "not a top-level key"),
        ({"1x": {}}, "expected an identifier"),
        ({"t": {"k": 3}}, r"\[t\] k: expected a Field"),
        ({"t": {"k": config.Field(complex, 0j)}}, r"\[t\] k: expected a Field of type"),
        ({"t": []}, r"\[t\]: expected \{key: Field\}"),
    ):
        with pytest.raises(ValueError, match=msg):
            config.Schema("bad", tables)
    with pytest.raises(ValueError, match="Schema name: expected a non-empty str"):
        config.Schema("", {})
    with pytest.raises(ValueError, match=r"tables\['t'\]: expected \{key: Field\}"):
        base.extend({"t": 3})
    assert [(t, k) for t, k in base.path_keys] == [("demos", "path"), ("model", "path"), ("robot", "mjcf")]
