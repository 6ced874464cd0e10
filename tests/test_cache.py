"""The fit cache of the user's cache folder (jaxtele.engine.cache): keys by value, atomic entries, a second
identical run that does not fit and writes the same trials; the compilation cache switch."""

import hashlib
import json
import os

import numpy as np
import pytest

from jaxtele import recipes
from jaxtele.engine import cache, config, pipeline, registry
from jaxtele.sim import demos as sim_demos


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(cache.ENV_DIR, str(d))
    monkeypatch.setenv(cache.ENV_FIT, "1")
    pipeline.fitted.cache_clear()
    yield d
    pipeline.fitted.cache_clear()


def test_folder_follows_the_env_var_then_xdg_then_home(monkeypatch, tmp_path):
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "mine"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.folder() == tmp_path / "mine"
    monkeypatch.delenv(cache.ENV_DIR)
    assert cache.folder() == tmp_path / "xdg" / "jaxtele"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.folder() == tmp_path / "home" / ".cache" / "jaxtele"
    for off in ("0", "false", "off"):
        monkeypatch.setenv(cache.ENV_FIT, off)
        monkeypatch.setenv(cache.ENV_COMPILATION, off)
        assert not cache.fit_cache_on() and not cache.compilation_cache_on()
        assert cache.enable_compilation_cache(tmp_path / "jax") is None and not (tmp_path / "jax").exists()


def test_digest_is_by_value_and_tells_types_apart(tmp_path):
    cfg = config.load("reach")
    assert cache.digest(cfg.model) == cache.digest(config.load("reach").model)  # rebuilt: equal
    assert cache.digest(cfg.model) != cache.digest(cfg.replace(**{"model.n_iter": 11}).model)
    assert len({cache.digest(x) for x in (1, 1.0, "1", (1,), [1.0], True, None)}) == 7
    a = np.arange(6, dtype=np.float32)
    assert cache.digest(a) == cache.digest(a.copy()) != cache.digest(a.astype(np.float64))
    assert cache.digest(a) != cache.digest(a.reshape(2, 3))
    f = tmp_path / "f.bin"
    f.write_bytes(b"demos" * 1000)
    assert cache.file_digest(f) == hashlib.sha256(b"demos" * 1000).hexdigest()  # an independent reference


def test_the_key_changes_with_each_input_the_fit_reads(tmp_path):
    cfg = config.load("reach")
    task = registry.get("reach").make_task(cfg)
    base = cache.fit_key("reach", 0, task, cfg.demos, cfg.model)
    assert base == cache.fit_key(
        "reach", 0, registry.get("reach").make_task(config.load("reach")), cfg.demos, cfg.model
    )
    other_task = registry.get("reach").make_task(cfg.replace(**{"task.timeout": 6.0}))
    demos_file = tmp_path / "d.npz"
    demos_file.write_bytes(b"one")
    with_file = cfg.replace(**{"demos.path": str(demos_file)}).demos
    k_file = cache.fit_key("reach", 0, task, with_file, cfg.model)[0]
    demos_file.write_bytes(b"two")  # same path, new bytes
    keys = {
        base[0],
        cache.fit_key("reach", 1, task, cfg.demos, cfg.model)[0],
        cache.fit_key("pointing", 0, task, cfg.demos, cfg.model)[0],
        cache.fit_key("reach", 0, other_task, cfg.demos, cfg.model)[0],
        cache.fit_key("reach", 0, task, cfg.replace(**{"demos.n_demos": 14}).demos, cfg.model)[0],
        cache.fit_key("reach", 0, task, cfg.demos, cfg.replace(**{"model.n_states": 4}).model)[0],
        k_file,
        cache.fit_key("reach", 0, task, with_file, cfg.model)[0],
    }
    assert len(keys) == 8
    desc = base[1]
    assert desc["jaxtele"] and desc["jax"] and desc["experiment"] == "reach" and desc["seed"] == 0


def _demos(n=3, T=5):
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(n, T, 3))
    return sim_demos.from_arrays(pos, np.zeros((n, 1, 3)), 0.02, task="reach")


def test_store_is_atomic_and_lookup_reads_what_was_stored(cache_dir, monkeypatch):
    cfg = config.load("reach")
    task = registry.get("reach").make_task(cfg)
    key, desc = cache.fit_key("reach", 0, task, cfg.demos, cfg.model)
    ioc_model = _small_ioc_model()
    demos = _demos()

    def broken(path, d):
        raise RuntimeError("disk full")

    monkeypatch.setattr(sim_demos, "save_demos", broken)
    with pytest.raises(RuntimeError):
        cache.store(key, desc, ioc_model, {"n_demos": 3}, demos)
    assert cache.lookup(key) is None and list((cache_dir / "fits").iterdir()) == []  # nothing half-written
    monkeypatch.undo()
    monkeypatch.setenv(cache.ENV_DIR, str(cache_dir))
    monkeypatch.setenv(cache.ENV_FIT, "1")
    path = cache.store(key, desc, ioc_model, {"n_demos": 3, "pair": (1, 2)}, demos)
    assert path == cache_dir / "fits" / key and json.loads((path / "entry.json").read_text())["fit"] == desc
    entry = cache.lookup(key)
    assert entry.settings == {"n_demos": 3, "pair": (1, 2)}  # tuples come back as tuples
    for a, b in zip(entry.model, ioc_model):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(entry.demos.positions, demos.positions)
    (path / "entry.json").write_text("{not json")  # a damaged entry: absent
    assert cache.lookup(key) is None
    monkeypatch.setenv(cache.ENV_FIT, "0")
    assert cache.store(key, desc, ioc_model, {}, demos) is None


def _small_ioc_model():
    import jax

    from jaxtele.methods import ioc

    x = np.cumsum(np.full((2, 6, 3), 0.01), axis=1)
    return ioc.fit(jax.random.PRNGKey(0), x.astype(np.float32), x[:, -1].astype(np.float32), 0.02, 2)


@pytest.fixture
def reach_fits(monkeypatch):
    """The calls of the reach recipe's fit, counted from here on (the list grows with each)."""
    recipe = registry.get("reach")
    calls = []

    def counting_fit(*args):
        calls.append(args)
        return recipe.fit(*args)

    monkeypatch.setitem(registry.RECIPES, "reach", recipe._replace(fit=counting_fit))
    return calls


def test_a_second_identical_run_does_not_fit_and_writes_the_same_trials(cache_dir, tmp_path, reach_fits):
    from test_recipes import tiny

    cfg = tiny("reach")
    calls = reach_fits
    first = recipes.run(cfg, n_trials=4, seed=3, out=tmp_path / "a")
    assert len(calls) == 1 and len(list((cache_dir / "fits").iterdir())) == 1
    pipeline.fitted.cache_clear()  # as a new process
    second = recipes.run(cfg, n_trials=4, seed=3, out=tmp_path / "b")
    assert len(calls) == 1  # read, not fitted
    a, b = tmp_path / "a" / cfg.name, tmp_path / "b" / cfg.name
    assert (a / "trials.csv").read_bytes() == (b / "trials.csv").read_bytes()
    assert first["metrics"] == second["metrics"]
    da, db = sim_demos.load_demos(a / "demos.npz"), sim_demos.load_demos(b / "demos.npz")
    np.testing.assert_array_equal(da.positions, db.positions)
    assert os.path.isdir(b / "model")
    pipeline.fitted.cache_clear()
    with cache.refitting():  # --refit
        recipes.run(cfg, n_trials=4, seed=3, out=tmp_path / "c")
    assert len(calls) == 2
    assert (tmp_path / "c" / cfg.name / "trials.csv").read_bytes() == (a / "trials.csv").read_bytes()


def test_a_sweep_reads_the_fit_its_run_cached(cache_dir, tmp_path, reach_fits):
    from test_recipes import tiny

    from jaxtele.studies import sweep

    cfg = tiny("reach").replace(**{"sweep.params": {"arbiter.alpha": {"low": 0.0, "high": 0.5, "n": 2}}})
    calls = reach_fits
    pipeline.fit(cfg)
    assert len(calls) == 1
    pipeline.fitted.cache_clear()  # as a new process
    res = sweep.run(cfg, n_trials=4, chunk=8)
    assert len(calls) == 1 and res["evaluations"] == 8  # the sweep did not fit
