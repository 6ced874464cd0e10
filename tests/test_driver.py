"""The one trial driver (jaxtele.sim.trial): loops hash by value and compile once, the chunker pads
and cuts, chunked runs equal one evaluation, hand-made samples, and the typed config's loop."""
import chex
import jax
import numpy as np
import pytest

from jaxtele import pipeline
from jaxtele.sim import operators as ops
from jaxtele.sim import tasks, trial
from jaxtele.static import FrozenMap, by_value, static_dataclass

import _multiprocess_sweep as H


@pytest.fixture(scope="module")
def loop():
    return pipeline.build(H.tiny_cfg())


def test_static_dataclass_hashes_by_value():
    @static_dataclass
    class S:
        a: object
        b: int = 0

    x, y = S(np.arange(3.0), 1), S(np.arange(3.0), 1)
    assert x == y and hash(x) == hash(y) and x != S(np.arange(3.0) + 1, 1) and x != S(np.arange(3.0), 2)
    assert FrozenMap({"a": 1}) == {"a": 1} and hash(FrozenMap({"a": (1, 2)})) == hash(FrozenMap({"a": (1, 2)}))
    assert by_value([1, np.float32(2)]) != by_value([1, np.float64(2)])       # the dtype is part of the value
    assert tasks.pointing() == tasks.pointing() and tasks.pointing() != tasks.pointing(radius=0.2)


def test_a_rebuilt_loop_is_equal_and_compiles_once(loop):
    again = pipeline.build(H.tiny_cfg())
    assert again == loop and hash(again) == hash(loop) and again is not loop
    assert loop.names == tuple(loop.base) and "arbiter.method" in loop.names and "operator.delay" in loop.names
    keys = pipeline.trial_keys(H.tiny_cfg(), 0, 2)
    pipeline.evaluate(loop, {}, keys)
    size = trial.compiled_loops()
    pipeline.evaluate(again, {"arbiter.alpha_min": np.array([0.1, 0.2]), "arbiter.method": "step"}, keys)
    assert trial.compiled_loops() == size


def test_map_chunks_pads_with_the_first_index_and_cuts():
    seen = []

    def fn(idx):
        seen.append(idx.copy())
        return {"x": idx * 2.0, "y": (idx, idx + 1)}

    out = trial.map_chunks(fn, 7, 3)
    np.testing.assert_array_equal(out["x"], 2.0 * np.arange(7))
    np.testing.assert_array_equal(out["y"][1], np.arange(1, 8))
    assert [s.tolist() for s in seen] == [[0, 1, 2], [3, 4, 5], [6, 6, 6]]
    out = trial.map_chunks(fn, 5, 3, multiple=4, post=lambda o, a, b: {"n": np.array([b - a])})
    assert out["n"].tolist() == [4, 1]
    with pytest.raises(ValueError, match="size"):
        trial.map_chunks(fn, 5, 0)


def test_chunked_run_equals_one_evaluation_and_validates(loop):
    keys = pipeline.trial_keys(H.tiny_cfg(), 0, 3)
    values = {"arbiter.alpha_min": np.linspace(0.0, 0.4, 3)}
    one = pipeline.evaluate(loop, values, keys)
    chunked = trial.run(loop, values, keys, batch_size=2)
    chex.assert_shape([one["success"], chunked["completion_time"]], (3,))
    for k in one:
        np.testing.assert_array_equal(np.asarray(one[k]), chunked[k], err_msg=k)
    with pytest.raises(ValueError, match="unknown parameter"):
        trial.run(loop, {"arbiter.nope": 1.0}, keys, batch_size=2)
    with pytest.raises(ValueError, match="keys: expected"):
        trial.evaluate(loop, {}, np.zeros((3, 4)))


def test_run_trials_is_the_same_driver(loop):
    # hand-built pieces through run_trials equal the recipe's loop on the same keys
    task = loop.task
    cfg = H.tiny_cfg()
    key = pipeline.seed_keys(cfg)[-1]
    base = dict(loop.base)
    model = loop.model

    def pred(sample):
        return loop.make_predictor(loop, sample, base, None)

    arbiter = loop.make_arbiter(loop, base, None)
    m = trial.run_trials(key, task, ops.OperatorParams(**{f: base[f"operator.{f}"] for f in ops.OperatorParams._fields}),
                         pred, arbiter, 2, device=ops.DeviceParams(**{f: base[f"device.{f}"] for f in
                                                                      ops.DeviceParams._fields}),
                         assistant=loop.make_assistant(loop), physics="kinematic", n_steps=loop.n_steps)
    ref = pipeline.evaluate(loop, {}, pipeline.trial_keys(cfg, 0, 2))
    assert model is loop.model
    np.testing.assert_array_equal(m["success"], np.asarray(ref["success"]))
    for k in m:
        # the hand-built pieces hold the parameters as constants, the loop as traced values: XLA folds
        # them differently (x / c -> x * (1 / c)), and the closed loop carries the last bits along
        np.testing.assert_allclose(m[k], np.asarray(ref[k]), rtol=1e-3, atol=1e-6, err_msg=k)
