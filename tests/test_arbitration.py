import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.methods import arbitration


class B(NamedTuple):  # the two fields of jaxtele.methods.predictors.Belief that arbiters read
    probs: jax.Array
    confidence: jax.Array


def belief(p):
    p = jnp.asarray(p, dtype=jnp.float64)
    h = -jnp.sum(p * jnp.log(jnp.where(p > 0, p, 1.0)))
    return B(p, 1.0 - h / math.log(p.shape[0]))


OP = jnp.array([0.0, 0.0, 0.0])
ASSIST = jnp.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])


def run(arbiter, beliefs, positions=None):
    state = arbiter.init(OP)
    out = []
    for i, b in enumerate(beliefs):
        pos = None if positions is None else positions[i]
        state, cmd, alpha = arbiter.update(state, b, OP, ASSIST, pos)
        out.append((np.asarray(cmd), float(alpha)))
    return state, out


def test_blend_convention_matches_paper000_eq29():
    # M = alpha mu_hat + (1 - alpha) p
    p, mu = jnp.array([1.0, 2.0]), jnp.array([3.0, -1.0])
    np.testing.assert_allclose(arbitration.blend(p, mu, 0.2), 0.2 * np.array([3.0, -1.0]) + 0.8 * np.array([1.0, 2.0]))


def test_fixed_alpha_picks_argmax_goal():
    _, out = run(arbitration.fixed(0.3), [belief([0.2, 0.8])])
    np.testing.assert_allclose(out[0][0], 0.3 * np.array([0.0, 2.0, 0.0]))
    assert out[0][1] == pytest.approx(0.3)


def test_confidence_switch_eq21():
    a = arbitration.confidence_switch(0.5, threshold=0.5)
    _, out = run(a, [belief([0.5, 0.5]), belief([0.99, 0.01])])
    assert out[0][1] == 0.0  # conf = 0 < T: direct mode
    assert out[1][1] == pytest.approx(0.5)


@pytest.mark.parametrize("i_val", [0.55, 0.7, 0.95])
def test_intent_sigmoid_maps_alpha_prime(i_val):
    a_, o_, amin = 10.0, 2.0, 0.3
    arbiter = arbitration.intent_sigmoid(a_, o_, alpha_min=amin, gate_distance=None)
    _, out = run(arbiter, [belief([i_val, 1 - i_val])])
    alpha_prime = 1.0 / (1.0 + math.exp(-a_ * (1 - i_val) + o_))  # eq 13 as printed
    alpha_prime = max(alpha_prime, amin)  # alpha' >= alpha_min
    assert out[0][1] == pytest.approx(1.0 - alpha_prime, rel=1e-9)


def test_intent_step_and_travel_gate():
    arbiter = arbitration.intent_step(0.6, c=0.4, gate_distance=0.6)
    positions = jnp.array([[0.0, 0, 0], [0.3, 0, 0], [0.5, 0, 0], [0.7, 0, 0]])
    beliefs = [belief([0.9, 0.1])] * 4
    state, out = run(arbiter, beliefs, positions)
    # travelled 0, 0.3, 0.5, 0.7: the gate opens only at the last step
    assert [o[1] for o in out] == pytest.approx([0.0, 0.0, 0.0, 0.6])
    assert float(state.travelled) == pytest.approx(0.7)
    _, out = run(arbitration.intent_step(0.95, c=0.4, gate_distance=None), [belief([0.9, 0.1])])
    assert out[0][1] == 0.0  # I = 0.9 < I_threshold


def test_smooth_variants_approach_hard_ones_and_have_gradients():
    b = belief([0.9, 0.1])

    def alpha_of(threshold, sharpness):
        a = arbitration.confidence_switch(0.5, threshold, smooth=True, sharpness=sharpness)
        _, _, alpha = a.update(a.init(OP), b, OP, ASSIST)
        return alpha

    hard = run(arbitration.confidence_switch(0.5, 0.3), [b])[1][0][1]
    assert float(alpha_of(0.3, 1e4)) == pytest.approx(hard, abs=1e-6)
    g = jax.grad(alpha_of)(0.5, 20.0)
    assert np.isfinite(g) and g < 0  # raising the threshold lowers assistance

    def cmd_of(a_, o_):
        arbiter = arbitration.intent_sigmoid(a_, o_, gate_distance=0.6, smooth=True)
        s = arbiter.init(OP)
        s, _, _ = arbiter.update(s, b, OP, ASSIST, jnp.zeros(3))
        s, cmd, _ = arbiter.update(s, b, OP, ASSIST, jnp.zeros(3))  # standing still: norm at 0
        return jnp.sum(cmd)

    ga = jax.grad(cmd_of, argnums=(0, 1))(5.0, 1.0)
    assert all(np.isfinite(np.asarray(x)) for x in ga)


def test_jit_and_vmap_consistency():
    arbiter = arbitration.intent_sigmoid(8.0, 1.0, alpha_min=0.2, gate_distance=None)
    probs = jnp.array([[0.6, 0.4], [0.1, 0.9], [0.5, 0.5]])

    def one(p):
        bb = belief(p)
        return arbiter.update(arbiter.init(OP), bb, OP, ASSIST)[1:]

    cmds, alphas = jax.jit(jax.vmap(one))(probs)
    for i in range(3):
        c, a = one(probs[i])
        np.testing.assert_allclose(cmds[i], c, rtol=1e-12)
        np.testing.assert_allclose(alphas[i], a, rtol=1e-12)


# ----------------------------------------------------------------------------- bugs the suite must catch


def test_intent_step_clamps_at_alpha_min_above_c():
    # alpha_min > c: the clamp alpha' >= alpha_min binds, alpha = 1 - alpha_min (not 1 - c)
    a = arbitration.intent_step(0.5, 0.2, alpha_min=0.7, gate_distance=None)
    _, out = run(a, [belief([0.9, 0.1])])
    assert out[0][1] == pytest.approx(1.0 - 0.7)
    _, out = run(arbitration.intent_step(0.5, 0.2, alpha_min=0.1, gate_distance=None), [belief([0.9, 0.1])])
    assert out[0][1] == pytest.approx(1.0 - 0.2)
    s = arbitration.intent_sigmoid(0.0, 20.0, alpha_min=0.6, gate_distance=None)  # alpha' ~ 0 -> clamp
    _, out = run(s, [belief([0.9, 0.1])])
    assert out[0][1] == pytest.approx(1.0 - 0.6)


def test_smooth_arbiters_blend_the_belief_weighted_assist():
    p = jnp.array([0.25, 0.75])
    np.testing.assert_allclose(arbitration.select_assist(p, ASSIST, smooth=True), 0.25 * ASSIST[0] + 0.75 * ASSIST[1])
    np.testing.assert_allclose(arbitration.select_assist(p, ASSIST), ASSIST[1])
    a = arbitration.fixed(0.5, smooth=True)
    _, out = run(a, [B(p, jnp.asarray(0.2))])
    np.testing.assert_allclose(out[0][0], 0.5 * (0.25 * ASSIST[0] + 0.75 * ASSIST[1]), atol=1e-12)
    c = arbitration.confidence_switch(0.8, 0.5, smooth=True, sharpness=10.0)
    _, out = run(c, [B(p, jnp.asarray(0.6))])
    assert out[0][1] == pytest.approx(0.8 / (1.0 + math.exp(-10.0 * (0.6 - 0.5))))


@pytest.mark.parametrize("method", [0, 1, 2])
def test_intent_combined_arbiter_equals_the_chosen_one(method):
    args = (10.0, 5.0, 0.6, 0.4, 0.1)
    one = {
        0: arbitration.fixed(0.0, gate_distance=0.05),
        1: arbitration.intent_sigmoid(*args[:2], args[4], gate_distance=0.05),
        2: arbitration.intent_step(*args[2:], gate_distance=0.05),
    }[method]
    both = arbitration.intent_arbitration(method, *args, gate_distance=0.05)
    beliefs = [belief([0.3, 0.7]), belief([0.1, 0.9]), belief([0.5, 0.5]), belief([0.05, 0.95])]
    pos = [
        jnp.array([0.0, 0.0, 0.0]),
        jnp.array([0.04, 0.0, 0.0]),
        jnp.array([0.08, 0.0, 0.0]),
        jnp.array([0.1, 0.0, 0.0]),
    ]
    _, want = run(one, beliefs, pos)
    _, got = run(both, beliefs, pos)
    for (c1, a1), (c2, a2) in zip(want, got):
        assert a1 == a2 and np.array_equal(c1, c2)
    assert arbitration.INTENT_METHODS[method] in ("none", "sigmoid", "step")


def test_travel_gate_defaults_and_keywords():
    # paper 001's arbiters gate by its 0.6 m unless told otherwise; the others have no gate
    positions = jnp.array([[0.0, 0, 0], [0.5, 0, 0], [0.7, 0, 0]])
    beliefs = [belief([0.9, 0.1])] * 3
    for arbiter in (arbitration.intent_step(0.6, c=0.4), arbitration.intent_arbitration(2, 10.0, 5.0, 0.6, 0.4)):
        _, out = run(arbiter, beliefs, positions)
        assert [o[1] for o in out] == pytest.approx([0.0, 0.0, 0.6])  # min(1 - c, 1 - 0) once past 0.6 m
    _, out = run(arbitration.fixed(0.3), beliefs, positions)
    assert [o[1] for o in out] == pytest.approx([0.3, 0.3, 0.3])
    # the combined arbiter hands its gate keywords to the chosen one
    kw = dict(gate_distance=0.4, smooth=True, sharpness=7.0)
    _, want = run(arbitration.intent_step(0.6, 0.4, 0.1, **kw), beliefs, positions)
    _, got = run(arbitration.intent_arbitration(2, 10.0, 5.0, 0.6, 0.4, 0.1, **kw), beliefs, positions)
    for (c1, a1), (c2, a2) in zip(want, got):
        assert a1 == a2 and np.array_equal(c1, c2)
    assert 0.0 < want[1][1] < want[2][1] < 0.6  # smooth: the gate a sigmoid of (travel - 0.4) * 7
    for make, word in (
        (lambda: arbitration.fixed(0.3, gate=0.6), "gate"),
        (lambda: arbitration.intent_step(0.6, 0.4, smoth=True), "smoth"),
        (lambda: arbitration.intent_arbitration(2, 1.0, 0.0, 0.5, 0.5, sharp=3.0), "sharp"),
    ):
        with pytest.raises(ValueError, match=f"^{word}: expected a keyword"):
            make()


class ArbiterVariants(chex.TestCase):
    """The same update with and without jit (chex.variants), and the command's shape."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_intent_update_jit_and_no_jit(self):
        a = arbitration.intent_arbitration(2, 10.0, 5.0, 0.6, 0.4, 0.1, gate_distance=None)

        @self.variant
        def step(p):
            state = a.init(OP)
            return a.update(state, belief(p), OP, ASSIST)[1:]

        cmd, alpha = step(jnp.array([0.2, 0.8]))
        chex.assert_shape(cmd, (3,))
        chex.assert_trees_all_close((cmd, alpha), (0.6 * ASSIST[1], 0.6), atol=1e-12)
