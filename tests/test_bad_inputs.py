"""Bad and extreme inputs at the public entries: each is refused with ValueError naming the
caller's argument (one table per module), and a predictor's streaming update keeps its last
belief on a non-finite position."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.core import dtw, manifold, tphsmm
from jaxtele.core.tphsmm import TPHSMM, Frames
from jaxtele.methods import arbitration as arb
from jaxtele.methods import goals, intent, planes, predictors, sap, shared_control
from jaxtele.methods.predictors import Belief

K, P, D = 2, 1, 2


def _model(trans=((0.0, 1.0), (1.0, 0.0))):
    covs = np.broadcast_to(np.eye(D), (K, P, D, D)).copy()
    return TPHSMM(
        np.array([0.6, 0.4]),
        np.array(trans, float),
        np.array([[[0.0, 0.0]], [[1.0, 1.0]]]),
        covs,
        np.array([3.0, 4.0]),
        np.array([1.0, 1.0]),
    )


MODEL = _model()
FRAMES = Frames(np.eye(D)[None], np.zeros((1, D)))
HSMM = tphsmm.in_frames(MODEL, FRAMES)
X0 = np.zeros(D)
GOALS = np.array([[1.0, 0.0], [0.0, 1.0]])
NAN = float("nan")


def _reproduce(**kw):
    args = dict(model=MODEL, frames=FRAMES, x0=X0, horizon=4, max_duration=4, dt=0.1)
    args.update(kw)
    return tphsmm.reproduce(**args)


def _arbiter_update(assist_cmds, probs=(0.5, 0.5), operator_cmd=(0.0, 0.0)):
    a = arb.fixed(0.5)
    probs = jnp.asarray(probs)
    a.update(
        a.init(jnp.asarray(operator_cmd)),
        Belief(probs, predictors.confidence(probs)),
        jnp.asarray(operator_cmd),
        jnp.asarray(assist_cmds),
    )


TPHSMM_CASES = [
    (
        "in_frames singular A",
        lambda: tphsmm.in_frames(MODEL, Frames(np.zeros((1, D, D)), np.zeros((1, D)))),
        "frames.A",
    ),
    ("in_frames NaN b", lambda: tphsmm.in_frames(MODEL, Frames(np.eye(D)[None], np.full((1, D), NAN))), "frames.b"),
    (
        "in_frames too many frames",
        lambda: tphsmm.in_frames(MODEL, Frames(np.stack([np.eye(D)] * 2), np.zeros((2, D)))),
        "frames.b",
    ),
    ("reproduce NaN x0", lambda: _reproduce(x0=np.array([NAN, 0.0])), "x0"),
    ("reproduce wrong-size x0", lambda: _reproduce(x0=np.zeros(3)), "x0"),
    ("reproduce dt 0", lambda: _reproduce(dt=0.0), "dt"),
    ("reproduce dt -1", lambda: _reproduce(dt=-1.0), "dt"),
    ("reproduce negative reg", lambda: _reproduce(reg=-1.0), "reg"),
    ("reproduce unnormalised trans", lambda: _reproduce(model=_model(((0.0, 2.0), (1.0, 0.0)))), "model.trans"),
    ("reproduce horizon 0", lambda: _reproduce(horizon=0), "horizon"),
    ("state_probabilities s0 out of range", lambda: tphsmm.state_probabilities(HSMM, 2, 4, 4), "s0"),
    ("state_probabilities s0 negative", lambda: tphsmm.state_probabilities(HSMM, -1, 4, 4), "s0"),
    ("state_probabilities horizon 0", lambda: tphsmm.state_probabilities(HSMM, 0, 0, 4), "horizon"),
    (
        "state_probabilities negative trans",
        lambda: tphsmm.state_probabilities(HSMM._replace(trans=-HSMM.trans), 0, 4, 4),
        "hsmm_model.trans",
    ),
    ("state_sequence max_duration 0", lambda: tphsmm.state_sequence(HSMM, X0, 4, 0), "max_duration"),
    ("state_sequence wrong-size x0", lambda: tphsmm.state_sequence(HSMM, np.zeros(3), 4, 4), "x0"),
    ("state_sequence NaN x0", lambda: tphsmm.state_sequence(HSMM, np.array([NAN, 0.0]), 4, 4), "x0"),
    ("reference state out of range", lambda: tphsmm.reference(HSMM, np.array([0, 5])), "states"),
    ("reference float states", lambda: tphsmm.reference(HSMM, np.array([0.5])), "states"),
]

ARBITER_CASES = [
    ("fixed alpha 5", lambda: arb.fixed(5.0), "alpha"),
    ("fixed alpha -1", lambda: arb.fixed(-1.0), "alpha"),
    ("fixed alpha NaN", lambda: arb.fixed(NAN), "alpha"),
    ("fixed negative gate", lambda: arb.fixed(0.5, gate_distance=-1.0), "gate_distance"),
    ("fixed sharpness 0", lambda: arb.fixed(0.5, sharpness=0.0), "sharpness"),
    ("confidence_switch threshold 2", lambda: arb.confidence_switch(0.5, 2.0), "threshold"),
    ("confidence_switch alpha NaN", lambda: arb.confidence_switch(NAN, 0.5), "alpha"),
    ("intent_sigmoid alpha_min 2", lambda: arb.intent_sigmoid(1.0, 0.0, 2.0), "alpha_min"),
    ("intent_sigmoid a inf", lambda: arb.intent_sigmoid(float("inf"), 0.0), "a"),
    ("intent_step threshold 2", lambda: arb.intent_step(2.0, 0.5), "i_threshold"),
    ("intent_step c -1", lambda: arb.intent_step(0.5, -1.0), "c"),
    ("intent_arbitration method 7", lambda: arb.intent_arbitration(7, 1.0, 0.0, 0.5, 0.5), "method"),
    ("intent_arbitration method 1.5", lambda: arb.intent_arbitration(1.5, 1.0, 0.0, 0.5, 0.5), "method"),
    ("update G = 0", lambda: _arbiter_update(np.zeros((0, 2)), probs=np.zeros(0)), "assist_cmds"),
    ("update assist / belief mismatch", lambda: _arbiter_update(np.zeros((3, 2))), "assist_cmds"),
    ("update operator size", lambda: _arbiter_update(np.zeros((2, 2)), operator_cmd=(0.0, 0.0, 0.0)), "operator_cmd"),
    ("ssc_arbiter sigma_h -1", lambda: shared_control.ssc_arbiter(-1.0), "sigma_h"),
    ("ssc_arbiter max_iter 0", lambda: shared_control.ssc_arbiter(0.1, max_iter=0), "max_iter"),
    ("hsc_arbiter r_h 0", lambda: shared_control.hsc_arbiter(0.0, inertia=1.0, damping=1.0, dt=0.01), "r_h"),
]

PREDICTOR_CASES = [
    ("distance beta -1", lambda: predictors.distance_predictor(GOALS, -1.0), "beta"),
    ("distance beta NaN", lambda: predictors.distance_predictor(GOALS, NAN), "beta"),
    ("moving kappa NaN", lambda: predictors.moving_towards_predictor(GOALS, NAN), "kappa"),
    ("moving window 0", lambda: predictors.moving_towards_predictor(GOALS, 1.0, window=0), "window"),
    ("heading kappa -1", lambda: predictors.heading_predictor(GOALS, -1.0), "kappa"),
    ("heading min_step NaN", lambda: predictors.heading_predictor(GOALS, 1.0, min_step=NAN), "min_step"),
    ("heading_probs T = 0", lambda: predictors.heading_probs(np.zeros((0, 2)), GOALS), "observed"),
    ("nearest beta NaN", lambda: predictors.nearest_demo_predictor(np.zeros((1, 3, 2)), None, GOALS, NAN), "beta"),
    (
        "run_predictor T = 0",
        lambda: predictors.run_predictor(predictors.distance_predictor(GOALS, 1.0), jnp.zeros((0, 2))),
        "trajectory",
    ),
    (
        "run_predictor length 0",
        lambda: predictors.run_predictor(predictors.distance_predictor(GOALS, 1.0), jnp.zeros((3, 2)), 0),
        "length",
    ),
    ("goals empty", lambda: predictors.distance_predictor(np.zeros((0, 2)), 1.0), "goals"),
]

Q1 = np.array([1.0, 0.0, 0.0, 0.0])
PAPER_CASES = [
    ("quat_mul NaN", lambda: manifold.quat_mul(np.array([NAN, 0, 0, 0.0]), Q1), "a"),
    ("quat_mul 3-vector", lambda: manifold.quat_mul(Q1, np.zeros(3)), "b"),
    ("ssc_alpha non-PD cov_h", lambda: shared_control.ssc_alpha(Q1, np.eye(3), Q1, -np.eye(3)), "cov_h"),
    ("ssc_alpha NaN mean_h", lambda: shared_control.ssc_alpha(Q1, np.eye(3), np.full(4, NAN), np.eye(3)), "mean_h"),
    (
        "zero_false_alarm group out of range",
        lambda: intent.zero_false_alarm_thresholds(np.ones(3), np.array([0, 1, 5]), np.ones(3, bool), 2),
        "group",
    ),
    (
        "zero_false_alarm length mismatch",
        lambda: intent.zero_false_alarm_thresholds(np.ones(3), np.zeros(2, int), np.ones(3, bool), 2),
        "group",
    ),
    ("hull_area NaN points", lambda: planes.hull_area(np.array([[0.0, 0.0], [1.0, NAN], [0.0, 1.0]])), "points2d"),
    ("hull_area 3-D points", lambda: planes.hull_area(np.zeros((4, 3))), "points2d"),
    ("sap.hamming label out of range", lambda: sap.hamming(200, 130), "label"),
    ("sap.hamming too few candidates", lambda: sap.hamming(0, 5), "n_candidates"),
    ("class_weights negative labels", lambda: sap.class_weights(np.array([0, -1, 3])), "labels"),
    ("class_weights float labels", lambda: sap.class_weights(np.array([0.5])), "labels"),
    ("dtw_path NaN", lambda: dtw.dtw_path(np.array([[0.0], [NAN]]), np.zeros((2, 1))), "x"),
    ("dtw_path empty", lambda: dtw.dtw_path(np.zeros((2, 1)), np.zeros((0, 1))), "y"),
    ("dtw_path dimension mismatch", lambda: dtw.dtw_path(np.zeros((2, 1)), np.zeros((2, 2))), "y"),
]

DTYPE_CASES = [
    ("float16 goals", lambda: predictors.distance_predictor(GOALS.astype(np.float16), 1.0), "goals"),
    ("complex goals", lambda: predictors.distance_predictor(GOALS.astype(complex), 1.0), "goals"),
    ("complex beta", lambda: predictors.distance_predictor(GOALS, 1.0 + 1.0j), "beta"),
    ("float16 x0", lambda: _reproduce(x0=X0.astype(np.float16)), "x0"),
    (
        "complex frames",
        lambda: tphsmm.in_frames(MODEL, Frames(np.eye(D)[None].astype(complex), np.zeros((1, D)))),
        "frames.A",
    ),
    ("float16 dtw_path", lambda: dtw.dtw_path(np.zeros((2, 1), np.float16), np.zeros((2, 1))), "x"),
]


CASES = {
    "tphsmm": TPHSMM_CASES,
    "arbiter": ARBITER_CASES,
    "predictor": PREDICTOR_CASES,
    "paper": PAPER_CASES,
    "dtype": DTYPE_CASES,
}


@pytest.mark.parametrize(
    "call, name",
    [c[1:] for cases in CASES.values() for c in cases],
    ids=[f"{group}-{c[0]}" for group, cases in CASES.items() for c in cases],
)
def test_bad_input_is_refused_naming_the_argument(call, name):
    # the message starts with the argument's name (or names it after a prefix such as the function's)
    with pytest.raises(ValueError) as e:
        call()
    assert str(e.value).startswith(f"{name}:") or f" {name}:" in str(e.value), str(e.value)


def test_traced_parameters_pass_unchecked():
    """Under jit the value checks are skipped (a traced alpha or beta has no value to check), so
    the constructors stay usable in sweeps and tuning."""
    probs = jnp.array([0.9, 0.1])
    belief = Belief(probs, predictors.confidence(probs))

    def command(alpha):
        a = arb.fixed(alpha)
        return a.update(a.init(jnp.zeros(2)), belief, jnp.zeros(2), jnp.eye(2))[1]

    np.testing.assert_allclose(np.asarray(jax.jit(command)(0.25)), [0.25, 0.0], atol=1e-6)
    beta = jax.jit(
        lambda b: (
            predictors.distance_predictor(GOALS, b)
            .update(predictors.distance_predictor(GOALS, b).init(), jnp.array([1.0, 0.0]))[1]
            .probs
        )
    )(2.0)
    want = np.exp([0.0, -2.0 * np.sqrt(2.0)])
    np.testing.assert_allclose(np.asarray(beta), want / want.sum(), rtol=1e-5)


def test_valid_planning_inputs_still_run():
    """The accepted side of the table: the same model and frames plan, and the reference of a
    valid state sequence is the model's means at those states."""
    states = tphsmm.state_sequence(HSMM, X0, 4, 4)
    means, _ = tphsmm.reference(HSMM, states)
    np.testing.assert_allclose(np.asarray(means), np.asarray(HSMM.means)[np.asarray(states)])
    alpha = tphsmm.state_probabilities(HSMM, 1, 4, 4)
    np.testing.assert_allclose(np.asarray(alpha).sum(axis=1), 1.0, rtol=1e-5)


_STREAMING = {
    "distance": lambda: predictors.distance_predictor(GOALS, 3.0),
    "moving_towards": lambda: predictors.moving_towards_predictor(GOALS, 3.0, window=3),
    "heading": lambda: predictors.heading_predictor(GOALS, 3.0, window=2),
    "nearest_demo": lambda: predictors.nearest_demo_predictor(
        np.stack([np.linspace([0.0, 0.0], [1.0, 0.0], 4), np.linspace([0.0, 0.0], [0.0, 1.0], 4)]), None, GOALS, 3.0
    ),
    "tphsmm": lambda: goals.tphsmm_predictor(
        MODEL, Frames(np.stack([np.eye(D)[None]] * 2), GOALS[:, None, :]), 3.0, 4, horizon=4
    ),
}


@pytest.mark.parametrize("kind", sorted(_STREAMING))
def test_update_keeps_last_belief_on_nonfinite_position(kind):
    """A NaN (or inf) position leaves state and belief as they were: the belief after the NaN equals
    the one before it, and the next finite position continues as if the NaN had not been fed.
    Before any finite position the belief is uniform with confidence 0."""
    pred = _STREAMING[kind]()
    pred = pred._replace(update=jax.jit(pred.update))
    path = np.array([[0.0, 0.0], [0.3, 0.05], [0.6, 0.1]])
    bad = np.array([NAN, 0.0]), np.array([np.inf, 0.0])
    state = pred.init()
    state, first = pred.update(state, jnp.asarray(bad[0]))
    np.testing.assert_allclose(np.asarray(first.probs), [0.5, 0.5])
    assert float(first.confidence) == 0.0
    clean_state, with_nan = pred.init(), pred.init()
    for t, x in enumerate(path):
        clean_state, clean = pred.update(clean_state, jnp.asarray(x))
        with_nan, held = pred.update(with_nan, jnp.asarray(x))
        prev = held
        with_nan, held = pred.update(with_nan, jnp.asarray(bad[t % 2]))
        np.testing.assert_array_equal(np.asarray(held.probs), np.asarray(prev.probs))
        np.testing.assert_allclose(np.asarray(held.probs), np.asarray(clean.probs), rtol=1e-6)
        assert np.all(np.isfinite(np.asarray(held.probs)))
