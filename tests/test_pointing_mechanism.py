"""Pointing's two diagnostics of the assistance's mechanism, at tiny size (kinematic physics, the
experiments' set-up of paper 001: goal layout, joint blend, skeleton, realistic operator): the true-goal oracle predictor
(``[predictor] method = "true_goal"``) against a belief fixed by hand, and the ``observe_operator``
option of the position loop (the predictor sees the forward kinematics of the operator's joint
command A_tel) against a float64 distance-prior belief of that path."""

import dataclasses
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele import recipes
from jaxtele.engine import pipeline
from jaxtele.methods import predictors
from jaxtele.recipes import pointing
from jaxtele.sim import plants, trial

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "experiments"))
import realistic_operators

N = 3


def tiny_paper001():
    # the experiments' set-up (realistic operator, skeleton bias), a tiny fit and 4 s trials
    over = {"demos.n_demos": 3, "model.n_iter": 3, "model.horizon": 60}
    return realistic_operators.pointing_config(batch_size=N, n_steps=200, seed=3, **over)


@pytest.fixture(scope="module")
def setup():
    cfg = tiny_paper001()
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, 40)
    samples = trial.sample_scenes(loop.task, keys)
    return cfg, loop, keys, samples


def records(loop, values, keys):
    cats = recipes.get("pointing").categorical
    _, rec, samples = trial.run(loop, pipeline.encode(cats, values), keys, batch_size=N, with_records=True)
    return rec, samples


def test_the_true_goal_belief_is_one_hot_on_the_goal():
    for g in range(4):
        b = pointing.true_goal_belief(jnp.int32(g), 4, jnp.float32)
        np.testing.assert_array_equal(b.probs, np.eye(4)[g])
        assert float(b.confidence) == 1.0
    batched = jax.vmap(lambda g: pointing.true_goal_belief(g, 3, jnp.float32))(jnp.array([2, 0]))
    np.testing.assert_array_equal(batched.probs, np.eye(3)[[2, 0]])


def test_the_oracle_commands_equal_those_of_a_belief_fixed_by_hand(setup):
    _, loop, keys, samples = setup
    goal_index = np.asarray(samples.goal_index)
    G = samples.goals.shape[1]
    goal = int(goal_index[0])
    chosen = keys[np.flatnonzero(goal_index == goal)[:N]]
    assert len(chosen) >= 2  # the test compares more than one trial
    oracle, _ = records(loop, {"arbiter.method": "sigmoid", "predictor.method": "true_goal"}, chosen)
    # the operator keeps the goal they are told, so the oracle's belief is one-hot on it throughout
    np.testing.assert_array_equal(np.asarray(oracle.true_goal), goal)
    np.testing.assert_array_equal(oracle.probs, np.broadcast_to(np.eye(G)[goal], oracle.probs.shape))
    fixed = predictors.Belief(jnp.asarray(np.eye(G)[goal], jnp.float32), jnp.float32(1.0))
    by_hand = predictors.Predictor(lambda: jnp.zeros(()), lambda state, position: (state, fixed))
    hand_loop = dataclasses.replace(loop, make_predictor=lambda lp, sample, values, soft: by_hand)
    hand, _ = records(hand_loop, {"arbiter.method": "sigmoid"}, chosen)
    assert np.any(np.asarray(oracle.alpha) > 0)  # the assistance acts
    np.testing.assert_allclose(oracle.joint_command, hand.joint_command, atol=1e-6)
    np.testing.assert_allclose(oracle.alpha, hand.alpha, atol=1e-6)
    np.testing.assert_allclose(oracle.ee, hand.ee, atol=1e-6)


def _softmax_distance(seen, goals, beta):
    """Paper 001 eq 11's belief, float64: softmax(-beta ||seen - g||), seen (T, 3), goals (G, 3)."""
    logits = -beta * np.linalg.norm(
        np.asarray(goals, np.float64)[None] - np.asarray(seen, np.float64)[:, None], axis=-1
    )
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def test_observe_operator_changes_what_the_predictor_sees_and_nothing_else(setup):
    _, loop, keys, _ = setup
    keys = keys[:N]
    robot, samples = records(loop, {"arbiter.method": "none"}, keys)
    operator, _ = records(loop, {"arbiter.method": "none", "predictor.observe_operator": 1.0}, keys)
    # without assistance the belief acts on nothing: the trials are the same, the beliefs are not
    for name in ("ee", "command", "joints", "joint_operator", "joint_command", "alpha"):
        np.testing.assert_array_equal(getattr(robot, name), getattr(operator, name), err_msg=name)
    assert np.max(np.abs(np.asarray(robot.probs) - np.asarray(operator.probs))) > 1e-3
    # what the predictor sees, read through a belief that is a smooth function of it (eq 11 alone)
    beta = 20.0
    seeing = dataclasses.replace(
        loop, make_predictor=lambda lp, sample, values, soft: predictors.distance_predictor(sample.goals, beta)
    )
    for w in (0.0, 1.0):
        rec, _ = records(seeing, {"arbiter.method": "sigmoid", "predictor.observe_operator": w}, keys)
        assert np.any(np.asarray(rec.alpha) > 0)  # the assistance acts, so the two paths differ
        for i in range(N):
            sample = jax.tree.map(lambda a: a[i], samples)
            if w == 0.0:
                seen = np.asarray(rec.ee[i])
            else:
                plant = plants.PLANTS[loop.physics](loop.task, sample, loop.control, jnp.float32)
                fk = np.asarray(jax.vmap(lambda q: plant.fk(q)[sample.arm])(jnp.asarray(rec.joint_operator[i])))
                # step k sees the position the operator commanded at step k - 1; step 0 the start
                seen = np.concatenate([np.asarray(rec.ee[i, :1]), fk[:-1]])
                assert np.max(np.linalg.norm(seen - np.asarray(rec.ee[i]), axis=-1)) > 0.01
            want = _softmax_distance(seen, sample.goals, beta)
            np.testing.assert_allclose(rec.probs[i], want, atol=2e-5, err_msg=f"w = {w}, trial {i}")
