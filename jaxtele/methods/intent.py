"""Paper 003's intent classifiers: which object is the hand reaching for, early and without false alarms.

Four classifiers, each a streaming ``predictors.Predictor(init, update)`` whose observation is the
hand's **6-D pose** ``(x, y, z, roll, pitch, yaw)`` (6,) in the world frame (rpy as in
``jaxtele.methods.trajectory_features``: R = Rz(yaw) Ry(pitch) Rx(roll); angles may wrap at +-pi, the
predictors unwrap them online). ``update(state, pose) -> (state, Belief(probs (G,), confidence ()))``;
feed every observed pose, the first one included, in time order. Each also has

- ``*_update(model, ..., state, pose)`` / ``*_init(model, ...)``: the same as module-level functions of
  the model (a pytree argument), so one jit serves every model of the same shapes;
- ``*_stream(model, ..., trajectories, lengths)``: the streaming predictor run over padded
  trajectories by ``lax.scan``, and ``*_batch(...)``: the same outputs recomputed from scratch for
  every prefix; both take one trajectory (T, 6) with a length () or a batch (N, T, 6) with lengths
  (N,) (vmapped, one compilation per shape), return a ``Track`` (entries at t >= length repeat
  those at length - 1) and give the same answers;
- a decision, "classified yet? which?": every state carries
  ``decision = Decision(label, leader, evidence)``
  (``intent.decision(state)``), label -1 until the classifier commits, then the target it committed to,
  latched (paper 003: better not to classify than to be wrong). It commits at the first step where
  the evidence of the leading target exceeds that target's threshold; ``evidence`` is that excess
  (> 0 commits). The thresholds are tuned on the training data for zero false alarms
  (``zero_false_alarm_thresholds``): the largest evidence the training prefixes ever gave a wrong
  leader.

The classifiers (paper 003 gives no formulas; ours are stated here):

1. Mean trajectory (``fit_mean_trajectory``): per target, the average of its training trajectories
   recast at equal path lengths (0, spacing, ..., (P - 1) spacing along the hand's position path;
   angles by circular mean). A partial trajectory is compared by its *average distance error*
   along its path, A = (w0 e(0) + int_0^s e(u) du) / (w0 + s), e(u) the weighted distance between
   the hand and the template at the same path length u (trapezoid rule over the samples; w0 = half
   a spacing gives the start point the weight of half a resampled point). Speed invariant.
2. Nearest neighbour (``fit_nearest_neighbour``): the same with every training trajectory a
   template; a target's error is the smallest over its trajectories (thresholds tuned leave one out).
   Both use ``TemplateModel`` and ``template_*``. Belief: softmax(-A_g / temperature); the evidence is
   the gap from the best target's error to the second best.
3. HMMs (``fit_hmm``): one HMM per target (``jaxtele.core.hmm``: one Gaussian or a Gaussian mixture
   per state) on selected features (``hmm_features``: the unwrapped pose and the hand-object
   distances, paper 003 "Stochastic Approach"); the winning model is the one of highest forward
   log-likelihood of the prefix; belief softmax(log-likelihoods) (uniform prior); evidence the
   log-likelihood ratio of the winner to the runner-up. ``select_hmm_features`` picks the feature
   set by cross-validation over recording days (paper 003: feature selection "a very important
   factor").
4. Approach Manifold Method (``fit_amm``, ``amm_*``): per object type, the mean and variance of each
   hand-pose variable in the object's frame, in bins of hand-object distance (from arc-length
   resampled training approaches, so the operator's speed does not weight them). At run time each
   object scores the hand pose in its frame by the chi-square tail s = P(chi2_6 >= sum_v z_v^2)
   (z_v the deviation in standard deviations, angles wrapped; 0 outside the trained bins; a pose
   typical of the manifold scores uniformly in [0, 1], an atypical one near 0); objects with s above
   ``score_threshold`` are candidates; a candidate's confidence is s * stability * (1 - d / d_max),
   stability the exponential moving average (rate ``stability_rate``) of being a candidate, d the
   linear hand-object distance; non-candidates have confidence 0. The evidence is the leading
   confidence; thresholds per object type. Belief: probs the confidences normalised (uniform while
   all are 0), Belief.confidence the leading confidence (not the entropy-based one).

Orientation angles of templates and HMMs are unwrapped from the first sample's principal value;
templates compare angles by wrapped differences, so the branch does not matter to them, but HMM
Gaussians see the unwrapped values: put the world frame where start orientations stay clear of
+-pi (or use position features only).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate, checkpoint, hmm, numerics
from jaxtele.methods import trajectory_features
from jaxtele.methods.predictors import Belief, Predictor, confidence

__all__ = [
    "Decision",
    "Track",
    "decision",
    "zero_false_alarm_thresholds",
    "TemplateModel",
    "TemplateState",
    "fit_mean_trajectory",
    "fit_nearest_neighbour",
    "template_init",
    "template_update",
    "template_predictor",
    "template_stream",
    "template_batch",
    "HMMIntentModel",
    "HMMState",
    "fit_hmm",
    "hmm_init",
    "hmm_update",
    "hmm_predictor",
    "hmm_stream",
    "hmm_batch",
    "hmm_features",
    "hmm_commits",
    "FeatureSelection",
    "select_hmm_features",
    "AMMModel",
    "AMMState",
    "fit_amm",
    "amm_init",
    "amm_update",
    "amm_predictor",
    "amm_stream",
    "amm_batch",
    "amm_scores",
]

# Relative slack on tuned thresholds: the streaming and batch forms round differently, and a
# wrong training prefix must not clear its threshold by a rounding error.
_THRESHOLD_SLACK = 1e-5


class Decision(NamedTuple):
    """label: () int32, -1 until classified, then the committed target (latched); leader: () int32
    the currently leading target (-1 before the first observation); evidence: () the leader's
    evidence minus its threshold (> 0: it would commit now; -inf before the first observation)."""

    label: jnp.ndarray
    leader: jnp.ndarray
    evidence: jnp.ndarray


class Track(NamedTuple):
    """Per-step outputs over a trajectory: belief (probs (T, G), confidence (T,)), decision
    (label (T,), leader (T,), evidence (T,)); with a leading (N,) axis for a batch."""

    belief: Belief
    decision: Decision


def decision(state: TemplateState | HMMState | AMMState) -> Decision:
    """The decision carried by any of this module's predictor states."""
    return state.decision


def _no_decision(dtype):
    return Decision(jnp.array(-1, jnp.int32), jnp.array(-1, jnp.int32), jnp.array(-jnp.inf, dtype))


def _latch(prev: Decision, leader, evidence, thresholds_of_leader):
    ev = evidence - thresholds_of_leader
    label = jnp.where(prev.label >= 0, prev.label, jnp.where(ev > 0, leader, -1)).astype(jnp.int32)
    return Decision(label, leader.astype(jnp.int32), ev)


def _latch_track(leader, evidence, thresholds_of_leader):
    """Decisions (T,) from per-step leaders and evidence: the first step that commits, latched."""
    ev = evidence - thresholds_of_leader
    now = ev > 0
    first = jnp.argmax(now)
    t = jnp.arange(leader.shape[0])
    label = jnp.where(jnp.any(now) & (t >= first), leader[first], -1).astype(jnp.int32)
    return Decision(label, leader.astype(jnp.int32), ev)


@partial(jax.jit, static_argnames=("n_groups",))
def _zfa_core(evidence, group, wrong, *, n_groups):
    hit = wrong[:, None] & (group[:, None] == jnp.arange(n_groups))
    worst = jnp.max(jnp.where(hit, evidence[:, None], 0.0), axis=0)
    return jnp.maximum(worst, 0.0) * (1.0 + _THRESHOLD_SLACK)


def zero_false_alarm_thresholds(evidence: ArrayLike, group: ArrayLike, wrong: ArrayLike, n_groups: int) -> jax.Array:
    """The smallest thresholds that never commit wrongly on the given (training) prefixes.

    evidence: (M,) the leader's evidence at each prefix; group: (M,) int, which threshold applies
    (the leader, or its object type); wrong: (M,) bool, the leader is not the true target (False
    for padding). Returns (n_groups,): per group the largest evidence of a wrong leader (0 if none;
    commit needs evidence > threshold), with a relative slack of 1e-5 against rounding."""
    n_groups = _validate.positive_int("n_groups", n_groups)
    if _validate.is_concrete(evidence, group, wrong):
        m = np.size(evidence)
        for name, v in (("group", group), ("wrong", wrong)):
            if np.size(v) != m:
                raise ValueError(f"{name}: expected {m} entries, one per entry of evidence, got {np.size(v)}")
        _validate.array("evidence", evidence)
        _validate.index("group", group, n_groups, "group index")
        if np.asarray(wrong).dtype.kind != "b":
            raise ValueError(f"wrong: expected booleans, got dtype {np.asarray(wrong).dtype}")
    return _zfa_core(jnp.ravel(evidence), jnp.ravel(group), jnp.ravel(wrong), n_groups=n_groups)


def _tune(track, labels, lengths, group_of_target, n_groups):
    """Zero-false-alarm thresholds from the batch tracks (N, T) of the training trajectories, run
    with zero thresholds (so evidence = the leader's raw evidence)."""
    leader = track.decision.leader
    valid = jnp.arange(leader.shape[1])[None] < lengths[:, None]
    wrong = valid & (leader != labels[:, None])
    return _zfa_core(track.decision.evidence.ravel(), group_of_target[leader].ravel(), wrong.ravel(), n_groups=n_groups)


# ----------------------------------------------------------------------------------------------
# validation


def _float(x):
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


def _check_training(trajectories, lengths, labels, n_targets=None):
    """(N, T, 6) poses, (N,) lengths, (N,) labels with >= 2 targets, each target present."""
    dims: dict[str, int] = {}
    x = _validate.array("trajectories", trajectories, ("N", "T", 6), dims=dims)
    ln = _validate.lengths("lengths", lengths, dims["N"], dims["T"])
    lab = np.asarray(labels)
    if lab.shape != (dims["N"],):
        raise ValueError(f"labels: expected shape ({dims['N']},), one target per trajectory, got {lab.shape}")
    if not (
        np.issubdtype(lab.dtype, np.integer)
        or (np.issubdtype(lab.dtype, np.floating) and np.all(np.isfinite(lab)) and np.all(lab % 1 == 0))
    ):
        raise ValueError(f"labels: expected integer target indices, got dtype {lab.dtype}")
    lab = lab.astype(np.int32)
    if np.any(lab < 0):
        raise ValueError("labels: expected target indices >= 0")
    G = int(lab.max()) + 1 if n_targets is None else n_targets
    if np.any(lab >= G):
        raise ValueError(f"labels: expected target indices in 0..{G - 1}, got {lab.max()}")
    if len(np.unique(lab)) < 2:
        raise ValueError("labels: expected trajectories of at least two targets, got one")
    if n_targets is None and len(np.unique(lab)) != G:
        missing = sorted(set(range(G)) - set(lab.tolist()))
        raise ValueError(f"labels: targets 0..{G - 1} expected, each with a trajectory; none for {missing}")
    return _float(x), jnp.asarray(ln), jnp.asarray(lab), G


def _check_weights(name, w, default, dtype):
    w = _validate.array(name, default if w is None else w, (6,))
    if np.any(w < 0):
        raise ValueError(f"{name}: expected non-negative weights")
    return jnp.asarray(w, dtype)


def _check_pose_traj(model_dtype, trajectory, length):
    """-> (x (N, T, 6), lengths (N,), single): one trajectory (T, 6) becomes a batch of one."""
    nd = np.ndim(trajectory)
    if nd not in (2, 3) or np.shape(trajectory)[-1] != 6:
        raise ValueError(f"trajectory: expected shape (T, 6) or (N, T, 6), got {np.shape(trajectory)}")
    x = _validate.array("trajectory", trajectory) if _validate.is_concrete(trajectory) else trajectory
    single = nd == 2
    x = jnp.asarray(x, model_dtype)
    if single:
        x = x[None]
    N, T = x.shape[:2]
    if length is None:
        length = np.full((N,), T, np.int32)
    elif _validate.is_concrete(length):
        ln = np.asarray(length)
        want = () if single else (N,)
        if ln.shape != want or np.any(ln.astype(int) != ln) or np.any(ln < 1) or np.any(ln > T):
            raise ValueError(f"length: expected integers in 1..{T} (the padded T) of shape {want}, got {length!r}")
    length = jnp.reshape(jnp.asarray(length, jnp.int32), (N,))
    return x, length, single


def _public(fn: Callable, name: str, doc: str) -> Callable:
    """fn (a closure of one of the factories below, which give twin public functions one
    signature and one body) under its public name and docstring."""
    fn.__name__ = fn.__qualname__ = name
    fn.__doc__ = doc
    return fn


def _unbatch(track, single):
    return jax.tree_util.tree_map(lambda a: a[0], track) if single else track


# ----------------------------------------------------------------------------------------------
# shared pieces of the streaming forms


def _unwrapped(started, prev_raw, prev, pose):
    """The pose with its angles continued from the previous sample (the first one as given)."""
    ang = jnp.where(started, trajectory_features.unwrap_step(prev_raw, prev[3:], pose[3:]), pose[3:])
    return jnp.concatenate([pose[:3], ang])


def _path_step(weights, prev, x):
    return numerics.safe_norm(jnp.sqrt(weights) * (x - prev))


def _run(init_state, step, x, length):
    """Scan step over x (T, 6) from init_state; steps at t >= length keep the state and output."""
    first_state, first_out = step(init_state, x[0])

    def body(carry, inp):
        state, out = carry
        t, obs = inp
        new_state, new_out = step(state, obs)
        keep = t < length
        pick = lambda a, b: jnp.where(keep, a, b)
        carry = (jax.tree_util.tree_map(pick, new_state, state), jax.tree_util.tree_map(pick, new_out, out))
        return carry, carry[1]

    _, outs = jax.lax.scan(body, (first_state, first_out), (jnp.arange(1, x.shape[0]), x[1:]))
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first_out, outs)


def _two_best(scores):
    """Leader (argmax) and its gap to the runner-up, for scores (..., G), higher better."""
    top, idx = jax.lax.top_k(scores, 2)
    return idx[..., 0].astype(jnp.int32), top[..., 0] - top[..., 1]


# ----------------------------------------------------------------------------------------------
# 1, 2: mean trajectory and nearest neighbour


class TemplateModel(NamedTuple):
    """templates: (N, P, 6) poses at path lengths 0, spacing, .., (P-1) spacing (angles wrapped);
    member: (N, G) bool, template n belongs to target g; spacing: () path length between template
    points; arc_weights: (6,) the path-length metric; error_weights: (6,) the distance-error metric;
    temperature: () of the belief softmax; thresholds: (G,) of the decision."""

    templates: jnp.ndarray
    member: jnp.ndarray
    spacing: jnp.ndarray
    arc_weights: jnp.ndarray
    error_weights: jnp.ndarray
    temperature: jnp.ndarray
    thresholds: jnp.ndarray


class TemplateState(NamedTuple):
    started: jnp.ndarray  # () bool
    prev_raw: jnp.ndarray  # (3,) last angles as observed
    prev: jnp.ndarray  # (6,) last pose, angles unwrapped
    s: jnp.ndarray  # () path length so far
    first_err: jnp.ndarray  # (N,) distance error of the first sample
    prev_err: jnp.ndarray  # (N,)
    integral: jnp.ndarray  # (N,) trapezoid integral of the error over path length
    decision: Decision


def _template_at(model, s):
    """The templates at path length s: (N, 6)."""
    P = model.templates.shape[1]
    u = s / jnp.maximum(model.spacing, jnp.finfo(model.spacing.dtype).tiny)
    i = jnp.clip(jnp.floor(u), 0, P - 2).astype(jnp.int32)
    f = jnp.clip(u - i, 0.0, 1.0)
    a, b = model.templates[:, i], model.templates[:, i + 1]
    step = b - a
    step = jnp.concatenate([step[..., :3], trajectory_features.wrap_angle(step[..., 3:])], -1)
    return a + f * step


def _template_errors(model, x, s):
    """Weighted distance (N,) of the pose x (6,) to every template at path length s."""
    diff = x - _template_at(model, s)
    diff = jnp.concatenate([diff[..., :3], trajectory_features.wrap_angle(diff[..., 3:])], -1)
    return numerics.safe_norm(jnp.sqrt(model.error_weights) * diff)


def _big(dtype):
    return jnp.asarray(jnp.finfo(dtype).max / 8, dtype)


def _template_outputs(model, avg, exclude):
    """Belief, leader and evidence from the average errors avg (..., N) of the templates."""
    use = model.member & ~exclude[:, None]
    err = jnp.min(jnp.where(use, avg[..., :, None], _big(avg.dtype)), axis=-2)  # (..., G)
    probs = jax.nn.softmax(-err / model.temperature, axis=-1)
    leader, gap = _two_best(-err)
    return Belief(probs, confidence(probs)), leader, gap


def template_init(model: TemplateModel) -> TemplateState:
    dtype = model.templates.dtype
    n = model.templates.shape[0]
    z = jnp.zeros((n,), dtype)
    return TemplateState(
        jnp.array(False), jnp.zeros(3, dtype), jnp.zeros(6, dtype), jnp.zeros((), dtype), z, z, z, _no_decision(dtype)
    )


def template_update(model: TemplateModel, state: TemplateState, pose: jax.Array) -> tuple[TemplateState, Belief]:
    """One observed pose (6,) -> (state, Belief). O(N) per update: one interpolated point per template."""
    pose = jnp.asarray(pose, model.templates.dtype)
    x = _unwrapped(state.started, state.prev_raw, state.prev, pose)
    ds = jnp.where(state.started, _path_step(model.arc_weights, state.prev, x), 0.0)
    s = state.s + ds
    e = _template_errors(model, x, s)
    first = jnp.where(state.started, state.first_err, e)
    integral = state.integral + 0.5 * ds * (e + jnp.where(state.started, state.prev_err, e))
    w0 = 0.5 * model.spacing
    avg = (w0 * first + integral) / (w0 + s)
    belief, leader, gap = _template_outputs(model, avg, jnp.zeros(avg.shape, bool))
    dec = _latch(state.decision, leader, gap, model.thresholds[leader])
    return TemplateState(jnp.array(True), pose[3:], x, s, first, e, integral, dec), belief


def template_predictor(model: TemplateModel) -> Predictor:
    """The mean-trajectory or nearest-neighbour classifier as a Predictor of 6-D poses."""
    return Predictor(lambda: template_init(model), partial(template_update, model))


def _template_avg_track(model, x_raw, length):
    """Average distance errors (T, N) of every prefix, from scratch."""
    x = trajectory_features.unwrap_pose(x_raw)
    s = trajectory_features.arc_lengths(x, length, model.arc_weights)  # (T,)
    e = jax.vmap(lambda xt, st: _template_errors(model, xt, st))(x, s)  # (T, N)
    ds = jnp.concatenate([jnp.zeros((1,), s.dtype), jnp.diff(s)])
    e_prev = jnp.concatenate([e[:1], e[:-1]])
    integral = jnp.cumsum(0.5 * ds[:, None] * (e + e_prev), axis=0)
    w0 = 0.5 * model.spacing
    return (w0 * e[0] + integral) / (w0 + s[:, None])


def _template_batch_one(model, x_raw, length, exclude):
    avg = _template_avg_track(model, x_raw, length)
    belief, leader, gap = _template_outputs(model, avg, exclude)
    return Track(belief, _latch_track(leader, gap, model.thresholds[leader]))


def _template_stream_one(model, x_raw, length):
    def step(state, pose):
        state, belief = template_update(model, state, pose)
        return state, (belief, state.decision)

    belief, dec = _run(template_init(model), step, x_raw, length)
    return Track(belief, dec)


# exclude: (N, templates) bool, templates left out per trajectory (leave-one-out tuning)
_template_batch_many = jax.jit(jax.vmap(_template_batch_one, in_axes=(None, 0, 0, 0)))
_template_stream_many = jax.jit(jax.vmap(_template_stream_one, in_axes=(None, 0, 0)))


def template_batch(model: TemplateModel, trajectory: ArrayLike, length: ArrayLike | None = None) -> Track:
    """Recompute from scratch, for every prefix of trajectory (T, 6) or (N, T, 6) (valid
    0..length-1), the outputs of ``template_predictor``. O(T N_templates) per trajectory."""
    x, length, single = _check_pose_traj(model.templates.dtype, trajectory, length)
    exclude = jnp.zeros((x.shape[0], model.templates.shape[0]), bool)
    return _unbatch(_template_batch_many(model, x, length, exclude), single)


def template_stream(model: TemplateModel, trajectory: ArrayLike, length: ArrayLike | None = None) -> Track:
    """``template_predictor`` run over trajectory (T, 6) or (N, T, 6) by lax.scan."""
    x, length, single = _check_pose_traj(model.templates.dtype, trajectory, length)
    return _unbatch(_template_stream_many(model, x, length), single)


def _circular_mean(a, w, axis):
    return jnp.arctan2(jnp.sum(w * jnp.sin(a), axis), jnp.sum(w * jnp.cos(a), axis))


def _point_errors(a, b, weights):
    """Mean over points of the weighted distance between resampled paths a, b (..., P, 6)."""
    d = a - b
    d = jnp.concatenate([d[..., :3], trajectory_features.wrap_angle(d[..., 3:])], -1)
    return jnp.mean(numerics.safe_norm(jnp.sqrt(weights) * d), axis=-1)


@partial(jax.jit, static_argnames=("n_points", "n_targets", "mean"))
def _fit_template_core(x, lengths, labels, arc_w, err_w, temperature, *, n_points, n_targets, mean):
    n = x.shape[0]
    unw = jax.vmap(trajectory_features.unwrap_pose)(x)
    total = jax.vmap(lambda a, ln: trajectory_features.arc_lengths(a, ln, arc_w)[-1])(unw, lengths)
    spacing = jnp.max(total) / (n_points - 1)
    q = spacing * jnp.arange(n_points, dtype=x.dtype)
    res = jax.vmap(lambda a, ln: trajectory_features.resample_at_arc_lengths(a, q, ln, arc_w))(
        unw, lengths
    )  # (N, P, 6)
    onehot = jax.nn.one_hot(labels, n_targets, dtype=x.dtype)  # (N, G)
    if mean:
        count = jnp.sum(onehot, axis=0)
        pos = jnp.einsum("ng,npd->gpd", onehot, res[..., :3]) / count[:, None, None]
        w = onehot.T[:, :, None, None]  # (G, N, 1, 1)
        ang = _circular_mean(res[None, ..., 3:], w, axis=1)
        templates = jnp.concatenate([pos, ang], -1)
        member = jnp.eye(n_targets, dtype=bool)
        own = _point_errors(res, templates[labels], err_w)  # (N,)
    else:
        templates = res.at[..., 3:].set(trajectory_features.wrap_angle(res[..., 3:]))
        member = onehot > 0
        pair = _point_errors(res[:, None], res[None], err_w)  # (N, N)
        same = (labels[:, None] == labels[None]) & ~jnp.eye(n, dtype=bool)
        own = jnp.min(jnp.where(same, pair, _big(x.dtype)), axis=1)
        own = jnp.where(own < _big(x.dtype), own, jnp.nan)
    # the belief's temperature: the typical average distance error of a training trajectory to its
    # own target (the nearest other trajectory of its target for the nearest neighbour)
    typical = jnp.maximum(jnp.nanmedian(own), jnp.finfo(x.dtype).eps)
    temp = jnp.where(temperature > 0, temperature, typical)
    return TemplateModel(templates, member, spacing, arc_w, err_w, temp.astype(x.dtype), jnp.zeros(n_targets, x.dtype))


def _template_fitter(mean: bool) -> Callable[..., TemplateModel]:
    """The fit of a template classifier: mean, one average trajectory per target, else every
    training trajectory kept (``fit_mean_trajectory``, ``fit_nearest_neighbour``)."""

    def fit(
        trajectories: ArrayLike,
        lengths: ArrayLike,
        labels: ArrayLike,
        *,
        n_points: int = 32,
        arc_weights: ArrayLike | None = None,
        error_weights: ArrayLike | None = None,
        temperature: float | None = None,
    ) -> TemplateModel:
        x, ln, lab, G = _check_training(trajectories, lengths, labels)
        n_points = _validate.positive_int("n_points", n_points, minimum=2)
        arc_w = _check_weights("arc_weights", arc_weights, trajectory_features.POSITION_WEIGHTS, x.dtype)
        err_w = _check_weights("error_weights", error_weights, (1.0, 1.0, 1.0, 0.01, 0.01, 0.01), x.dtype)
        if not np.any(np.asarray(arc_w) > 0):
            raise ValueError("arc_weights: expected at least one positive weight")
        temp = 0.0 if temperature is None else _validate.positive_float("temperature", temperature)
        model = _fit_template_core(
            x, ln, lab, arc_w, err_w, jnp.asarray(temp, x.dtype), n_points=n_points, n_targets=G, mean=mean
        )
        if not float(model.spacing) > 0:
            raise ValueError("trajectories: no training trajectory moves (zero path length)")
        # leave one out for the nearest neighbour: against itself a trajectory is never wrong
        n = x.shape[0]
        exclude = jnp.zeros((n, model.templates.shape[0]), bool) if mean else jnp.eye(n, dtype=bool)
        track = _template_batch_many(model, x, ln, exclude)
        return model._replace(thresholds=_tune(track, lab, ln, jnp.arange(G), G).astype(x.dtype))

    return fit


fit_mean_trajectory = _public(
    _template_fitter(mean=True),
    "fit_mean_trajectory",
    """Paper 003's first classifier: one average trajectory per target.

    trajectories: (N, T, 6) poses (world frame, angles may wrap); lengths: (N,) valid steps (None:
    all T); labels: (N,) target index 0..G-1, G >= 2, every target present. n_points: template
    points P; the spacing is the longest training path / (P - 1), so every template covers every
    training path (a shorter one is held at its end). arc_weights (6,): the path-length metric
    (default position only); error_weights (6,): the distance-error metric, sum_d w_d diff_d^2
    (default 1 per metre^2 and 0.01 per rad^2, i.e. 1 rad counts as 10 cm). temperature: of the
    belief softmax (default: the median final average error of the training trajectories to their
    own target). The thresholds are tuned on the training trajectories themselves. Returns a
    TemplateModel (G templates).""",
)

fit_nearest_neighbour = _public(
    _template_fitter(mean=False),
    "fit_nearest_neighbour",
    """Paper 003's memory-based classifier: every training trajectory kept as a template (N of
    them); a target's error is its nearest trajectory's. Arguments as ``fit_mean_trajectory``;
    the thresholds are tuned leave one out (each training trajectory against the others), since
    against itself it would never be wrong.""",
)


# ----------------------------------------------------------------------------------------------
# 3: one HMM per target


class HMMIntentModel(NamedTuple):
    """hmms: a GaussianHMM or a GMMHMM (``jaxtele.core.hmm``) with a leading target axis (init (G, K),
    trans (G, K, K), [weights (G, K, M)], means (G, K, [M,] F), covs (G, K, [M,] F, F));
    feature_dims: (F,) int, which features it sees, indices into ``hmm_features`` (0..5 the pose,
    angles unwrapped; 6 + j the distance to object j); thresholds: (G,) on the log-likelihood ratio
    of the winner to the runner-up; objects: (J, 3) the object positions the distance features
    refer to by default (the training scene's)."""

    hmms: hmm.GaussianHMM | hmm.GMMHMM
    feature_dims: jnp.ndarray
    thresholds: jnp.ndarray
    objects: jnp.ndarray


class HMMState(NamedTuple):
    started: jnp.ndarray  # () bool
    prev_raw: jnp.ndarray  # (3,)
    prev: jnp.ndarray  # (6,) unwrapped
    log_alpha: jnp.ndarray  # (G, K) normalised log forward variable per target model
    loglik: jnp.ndarray  # (G,) log p(x_0..x_t) per target model
    decision: Decision


def hmm_features(pose: jax.Array, objects: jax.Array) -> jax.Array:
    """The HMMs' candidate features (..., 6 + J) of unwrapped poses (..., 6): the pose, then the
    Euclidean hand-object distances to objects (J, >= 3) (paper 003, "Stochastic Approach":
    subsets of the pose and "Euclidean distances to the objects of interest")."""
    return jnp.concatenate([pose, trajectory_features.object_distances(pose, objects)], -1)


def _hmm_log_emission(m, f):
    """(T, K) state log-emissions of one target's model for features f (T, F)."""
    return hmm.gmm_log_emission(m, f) if isinstance(m, hmm.GMMHMM) else hmm.log_emission(m, f)


def _hmm_log_likelihood(m, f, n):
    return hmm.gmm_log_likelihood(m, f, n) if isinstance(m, hmm.GMMHMM) else hmm.log_likelihood(m, f, n)


def _hmm_outputs(model, loglik):
    probs = jax.nn.softmax(loglik, axis=-1)
    leader, gap = _two_best(loglik)
    return Belief(probs, confidence(probs)), leader, gap


def hmm_init(model: HMMIntentModel) -> HMMState:
    dtype = model.hmms.means.dtype
    G, K = model.hmms.init.shape
    return HMMState(
        jnp.array(False),
        jnp.zeros(3, dtype),
        jnp.zeros(6, dtype),
        jnp.zeros((G, K), dtype),
        jnp.zeros(G, dtype),
        _no_decision(dtype),
    )


def hmm_update(
    model: HMMIntentModel, state: HMMState, pose: jax.Array, objects: jax.Array | None = None
) -> tuple[HMMState, Belief]:
    """One observed pose (6,) -> (state, Belief): one forward step of every target's HMM. O(G K^2 M).
    objects: (J, 3) positions for the distance features (None: the model's)."""
    pose = jnp.asarray(pose, model.hmms.means.dtype)
    objects = model.objects if objects is None else jnp.asarray(objects, pose.dtype)
    x = _unwrapped(state.started, state.prev_raw, state.prev, pose)
    f = hmm_features(x, objects)[model.feature_dims]
    log_e = jax.vmap(lambda m: _hmm_log_emission(m, f[None])[0])(model.hmms)  # (G, K)
    pred = jax.nn.logsumexp(state.log_alpha[:, :, None] + numerics.safe_log(model.hmms.trans), axis=1)
    la = jnp.where(state.started, pred, numerics.safe_log(model.hmms.init)) + log_e
    c = jax.nn.logsumexp(la, axis=-1)
    loglik = jnp.where(state.started, state.loglik, 0.0) + c
    belief, leader, gap = _hmm_outputs(model, loglik)
    dec = _latch(state.decision, leader, gap, model.thresholds[leader])
    return HMMState(jnp.array(True), pose[3:], x, la - c[:, None], loglik, dec), belief


def hmm_predictor(model: HMMIntentModel, objects: ArrayLike | None = None) -> Predictor:
    """Winning-model arbitration over per-target HMMs, as a Predictor of 6-D poses; objects (J, 3):
    the scene's object positions for the distance features (None: the model's)."""
    return Predictor(lambda: hmm_init(model), partial(hmm_update, model, objects=objects))


def _hmm_loglik_track(model, x_raw, length, objects):
    """(T, G) log-likelihood of every prefix under every target's HMM, each by its own forward pass."""
    f = hmm_features(trajectory_features.unwrap_pose(x_raw), objects)[:, model.feature_dims]
    T = x_raw.shape[0]
    prefix = jnp.minimum(jnp.arange(1, T + 1), length)
    per_model = lambda m: jax.vmap(lambda n: _hmm_log_likelihood(m, f, n))(prefix)
    return jax.vmap(per_model, out_axes=1)(model.hmms)


def _hmm_batch_one(model, x_raw, length, objects):
    belief, leader, gap = _hmm_outputs(model, _hmm_loglik_track(model, x_raw, length, objects))
    return Track(belief, _latch_track(leader, gap, model.thresholds[leader]))


def _hmm_stream_one(model, x_raw, length, objects):
    def step(state, pose):
        state, belief = hmm_update(model, state, pose, objects)
        return state, (belief, state.decision)

    belief, dec = _run(hmm_init(model), step, x_raw, length)
    return Track(belief, dec)


# objects: (N, J, 3), one scene per trajectory
_hmm_batch_many = jax.jit(jax.vmap(_hmm_batch_one, in_axes=(None, 0, 0, 0)))
_hmm_stream_many = jax.jit(jax.vmap(_hmm_stream_one, in_axes=(None, 0, 0, 0)))


def _hmm_objects(model, objects, n):
    """objects None (the model's), (J, 3) or (n, J, 3) -> (n, J, 3)."""
    J = model.objects.shape[0]
    o = model.objects if objects is None else objects
    if objects is not None and _validate.is_concrete(o):
        o = _validate.array("objects", o)
        if o.shape not in ((J, 3), (n, J, 3)):
            raise ValueError(f"objects: expected ({J}, 3) or ({n}, {J}, 3) positions, got {o.shape}")
    o = jnp.asarray(o, model.hmms.means.dtype)
    return jnp.broadcast_to(o, (n, J, 3))


def hmm_batch(
    model: HMMIntentModel, trajectory: ArrayLike, length: ArrayLike | None = None, objects: ArrayLike | None = None
) -> Track:
    """Recompute from scratch: every prefix's log-likelihoods by ``jaxtele.core.hmm.log_likelihood``
    (``gmm_log_likelihood`` for mixture emissions; O(T^2 G K^2 M) for all T prefixes); the same
    outputs as ``hmm_predictor``. trajectory: (T, 6) or (N, T, 6); objects: None (the model's),
    (J, 3) or (N, J, 3) one scene per trajectory."""
    x, length, single = _check_pose_traj(model.hmms.means.dtype, trajectory, length)
    return _unbatch(_hmm_batch_many(model, x, length, _hmm_objects(model, objects, x.shape[0])), single)


def hmm_stream(
    model: HMMIntentModel, trajectory: ArrayLike, length: ArrayLike | None = None, objects: ArrayLike | None = None
) -> Track:
    """``hmm_predictor`` run over trajectory (T, 6) or (N, T, 6) by lax.scan (objects as ``hmm_batch``)."""
    x, length, single = _check_pose_traj(model.hmms.means.dtype, trajectory, length)
    return _unbatch(_hmm_stream_many(model, x, length, _hmm_objects(model, objects, x.shape[0])), single)


def _check_hmm_objects(objects, n):
    """objects None, (J, 3+) or (n, J, 3+) -> (n, J, 3) NumPy (J = 0 for None)."""
    if objects is None:
        return np.zeros((n, 0, 3))
    o = _validate.array("objects", objects)
    if o.ndim == 2:
        o = np.broadcast_to(o, (n,) + o.shape)
    if o.ndim != 3 or o.shape[0] != n or o.shape[2] < 3:
        raise ValueError(
            f"objects: expected (J, 3), or ({n}, J, 3) per trajectory, positions first; got {np.shape(objects)}"
        )
    return np.asarray(o[..., :3])


def _fit_hmm_models(key, feats, lengths, labels, G, n_states, n_iter, n_mix, n_restarts, reg, init):
    """One HMM per target on the feature sequences feats (N, T, F) (NumPy), stacked."""
    models, curves = [], []
    for g, k in enumerate(jax.random.split(key, G)):
        sel = labels == g
        if n_mix == 1:
            m, curve = hmm.fit(
                k, feats[sel], n_states, n_iter, lengths=lengths[sel], n_restarts=n_restarts, reg=reg, init=init
            )
        else:
            m, curve = hmm.fit_gmm(
                k, feats[sel], n_states, n_mix, n_iter, lengths=lengths[sel], n_restarts=n_restarts, reg=reg, init=init
            )
        models.append(m)
        curves.append(curve)
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *models), jnp.stack(curves)


def fit_hmm(
    key: jax.Array,
    trajectories: ArrayLike,
    lengths: ArrayLike,
    labels: ArrayLike,
    n_states: int,
    n_iter: int,
    *,
    feature_dims: Sequence[int] = (0, 1, 2, 3, 4, 5),
    n_mix: int = 1,
    objects: ArrayLike | None = None,
    n_restarts: int = 4,
    reg: float = 1e-6,
    init: str = "kmeans",
) -> tuple[HMMIntentModel, jax.Array]:
    """One HMM per target by ``jaxtele.core.hmm.fit`` (n_mix = 1: one Gaussian per state) or
    ``jaxtele.core.hmm.fit_gmm`` (n_mix Gaussians per state) on that target's trajectories.

    trajectories: (N, T, 6) poses (angles unwrapped here); lengths: (N,); labels: (N,) targets
    0..G-1, G >= 2, each present. feature_dims: which features of ``hmm_features`` the HMMs see
    (0..5 the pose, e.g. (1, 5) for paper 003's Y and Yaw; 6 + j the distance to object j, which
    needs objects); objects: None, (J, 3+) or (N, J, 3+) the objects' positions (the model keeps
    the first trajectory's as its default scene). n_states, n_iter, n_restarts, reg, init: as
    ``hmm.fit`` (the same K for every target). Thresholds: tuned on the training trajectories for
    zero false alarms. Returns (HMMIntentModel, loglik_per_iter (G, n_iter))."""
    x, ln, lab, G = _check_training(trajectories, lengths, labels)
    obj = _check_hmm_objects(objects, x.shape[0])
    n_feat = 6 + obj.shape[1]
    dims = tuple(int(d) for d in np.atleast_1d(np.asarray(feature_dims)))
    if not dims or any(d < 0 or d >= n_feat for d in dims) or len(set(dims)) != len(dims):
        raise ValueError(
            f"feature_dims: expected distinct feature indices in 0..{n_feat - 1} (0..5 the pose"
            f"{', 6.. the distances to the objects' if obj.shape[1] else '; no objects given'}), "
            f"got {feature_dims!r}"
        )
    n_mix = _validate.positive_int("n_mix", n_mix)
    obj_j = jnp.asarray(obj, x.dtype)
    feats = np.asarray(jax.vmap(hmm_features)(jax.vmap(trajectory_features.unwrap_pose)(x), obj_j))[..., list(dims)]
    stacked, curves = _fit_hmm_models(
        key, feats, np.asarray(ln), np.asarray(lab), G, n_states, n_iter, n_mix, n_restarts, reg, init
    )
    model = HMMIntentModel(stacked, jnp.asarray(dims, jnp.int32), jnp.zeros(G, x.dtype), obj_j[0])
    thr = _tune(_hmm_batch_many(model, x, ln, obj_j), lab, ln, jnp.arange(G), G)
    return model._replace(thresholds=thr.astype(x.dtype)), curves


def hmm_commits(
    model: HMMIntentModel,
    trajectories: ArrayLike,
    lengths: ArrayLike,
    labels: ArrayLike,
    objects: ArrayLike | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Where the streaming HMM classifier commits on labelled trajectories: (label (N,) committed at
    the end, -1 none; first committing step (N,), -1 none; correct (N,) bool; wrong (N,) bool)."""
    track = hmm_stream(model, trajectories, lengths, objects)
    lab = np.asarray(track.decision.label)
    ln = np.asarray(lengths)
    final = lab[np.arange(lab.shape[0]), ln - 1]
    first = np.where(final >= 0, np.argmax(lab >= 0, axis=1), -1)
    truth = np.asarray(labels)
    return final, first, final == truth, (final >= 0) & (final != truth)


class FeatureSelection(NamedTuple):
    """best: the chosen candidate's feature_dims (tuple); scores: (C,) per candidate, correct -
    wrong_cost * wrong commits summed over the held-out folds; correct, wrong: (C,) int those
    counts; commit_fraction: (C,) mean fraction of a correctly classified reach's samples seen at
    the commit (the tie-break: earlier wins)."""

    best: tuple
    scores: np.ndarray
    correct: np.ndarray
    wrong: np.ndarray
    commit_fraction: np.ndarray


def select_hmm_features(
    key: jax.Array,
    trajectories: ArrayLike,
    lengths: ArrayLike,
    labels: ArrayLike,
    groups: ArrayLike,
    candidates: Sequence[Sequence[int]],
    n_states: int,
    n_iter: int,
    *,
    n_mix: int = 1,
    objects: ArrayLike | None = None,
    wrong_cost: float = 2.0,
    n_restarts: int = 1,
    reg: float = 1e-6,
    init: str = "kmeans",
) -> FeatureSelection:
    """Paper 003's feature selection for the per-target HMMs, by cross-validation over recording
    days: for each fold (the trajectories of one group held out, groups (N,) int, e.g. the
    recording day), ``fit_hmm`` with each candidate feature set (candidates: a sequence of
    feature_dims) on the other groups, its zero-false-alarm thresholds tuned there, and the
    held-out trajectories classified. Every fold fits the same number of trajectories per target
    (the smallest over folds, the first ones of each target), so that one compilation serves all
    folds of a candidate. A candidate's score is correct - wrong_cost * wrong commits over all
    folds (wrong_cost: paper 003 "it is better to not classify than to give the wrong
    classification"; its value is the caller's); the best score wins, ties by the earlier commit.
    Other arguments as ``fit_hmm``. Returns a FeatureSelection."""
    x, ln, lab, G = _check_training(trajectories, lengths, labels)
    grp = np.asarray(groups)
    if grp.shape != lab.shape:
        raise ValueError(f"groups: expected shape {tuple(lab.shape)}, one group per trajectory, got {grp.shape}")
    folds = np.unique(grp)
    if folds.size < 2:
        raise ValueError("groups: expected at least two groups (recording days) to hold out")
    cands = [tuple(int(d) for d in np.atleast_1d(c)) for c in candidates]
    if not cands:
        raise ValueError("candidates: expected at least one feature set")
    wrong_cost = _validate.positive_float("wrong_cost", wrong_cost, strict=False)
    obj = _check_hmm_objects(objects, x.shape[0])
    lab_np, ln_np = np.asarray(lab), np.asarray(ln)
    rest = [np.flatnonzero(grp != f) for f in folds]
    n_fit = min(int(np.sum(lab_np[r] == g)) for r in rest for g in range(G))
    if n_fit < 1:
        raise ValueError("groups: some target has no trajectory outside one of the groups")
    C = len(cands)
    correct, wrong, frac = np.zeros(C, int), np.zeros(C, int), np.zeros(C)
    n_frac = np.zeros(C)
    for c, dims in enumerate(cands):
        for i, (f, r) in enumerate(zip(folds, rest)):
            fit_idx = np.concatenate([r[lab_np[r] == g][:n_fit] for g in range(G)])
            test_idx = np.flatnonzero(grp == f)
            model, _ = fit_hmm(
                jax.random.fold_in(key, i),
                x[fit_idx],
                ln[fit_idx],
                lab[fit_idx],
                n_states,
                n_iter,
                feature_dims=dims,
                n_mix=n_mix,
                objects=obj[fit_idx] if obj.shape[1] else None,
                n_restarts=n_restarts,
                reg=reg,
                init=init,
            )
            _, first, ok, bad = hmm_commits(
                model, x[test_idx], ln[test_idx], lab[test_idx], obj[test_idx] if obj.shape[1] else None
            )
            correct[c] += int(ok.sum())
            wrong[c] += int(bad.sum())
            frac[c] += float(np.sum((first[ok] + 1) / ln_np[test_idx][ok]))
            n_frac[c] += int(ok.sum())
    scores = correct - wrong_cost * wrong
    commit = np.where(n_frac > 0, frac / np.maximum(n_frac, 1), 1.0)
    best = min(range(C), key=lambda c: (-scores[c], commit[c]))
    return FeatureSelection(cands[best], scores, correct, wrong, commit)


# ----------------------------------------------------------------------------------------------
# 4: the Approach Manifold Method


class AMMModel(NamedTuple):
    """mean, var: (C, B, 6) per object type and distance bin, of the hand pose in the object frame
    (angles: circular mean, variance of wrapped deviations); valid: (C, B) bool, the bin had data;
    bin_width: () metres; max_distance: () = B * bin_width, the farthest trained distance;
    score_threshold: () candidate score; stability_rate: () in [0, 1), the moving-average rate;
    thresholds: (C,) on the leading confidence, per object type."""

    mean: jnp.ndarray
    var: jnp.ndarray
    valid: jnp.ndarray
    bin_width: jnp.ndarray
    max_distance: jnp.ndarray
    score_threshold: jnp.ndarray
    stability_rate: jnp.ndarray
    thresholds: jnp.ndarray


class AMMState(NamedTuple):
    stability: jnp.ndarray  # (G,) moving average of being a candidate
    decision: Decision


def amm_scores(
    model: AMMModel, pose: jax.Array, objects: jax.Array, object_types: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Per-object manifold scores (G,) in [0, 1] of the hand pose (6,) (the chi-square(6) tail
    of its squared standardised deviation from the manifold at its distance), and the hand-object
    distances (G,). objects: (G, 6) poses; object_types: (G,) int."""
    rel = jax.vmap(lambda o: trajectory_features.pose_in_frame(pose, o))(objects)  # (G, 6)
    d = trajectory_features.object_distances(pose, objects)  # (G,)
    B = model.valid.shape[1]
    b = jnp.clip(jnp.floor(d / model.bin_width), 0, B - 1).astype(jnp.int32)
    ok = model.valid[object_types, b] & (d <= model.max_distance)
    diff = rel - model.mean[object_types, b]
    diff = jnp.concatenate([diff[:, :3], trajectory_features.wrap_angle(diff[:, 3:])], -1)
    h = 0.5 * jnp.sum(diff**2 / model.var[object_types, b], axis=-1)
    # the chi-square(6) tail P(chi2_6 >= 2h) = exp(-h) (1 + h + h^2 / 2), closed form for 6 dof:
    # how typical the pose is of the manifold at this distance, uniform in [0, 1] for poses drawn
    # from it
    return jnp.where(ok, jnp.exp(-h) * (1.0 + h + 0.5 * h * h), 0.0), d


def _amm_confidence(model, score, d, stability):
    cand = score > model.score_threshold
    w = jnp.clip(1.0 - d / model.max_distance, 0.0, 1.0)
    return jnp.where(cand, score * stability * w, 0.0)


def _amm_outputs(model, conf, object_types):
    G = conf.shape[-1]
    total = jnp.sum(conf, axis=-1, keepdims=True)
    probs = jnp.where(total > 0, conf / jnp.where(total > 0, total, 1.0), 1.0 / G)
    leader = jnp.argmax(conf, axis=-1).astype(jnp.int32)
    lead_conf = jnp.max(conf, axis=-1)
    return Belief(probs, lead_conf), leader, lead_conf, model.thresholds[object_types[leader]]


def amm_init(model: AMMModel, objects: ArrayLike, object_types: ArrayLike | None = None) -> AMMState:
    G = jnp.shape(objects)[0]
    return AMMState(jnp.zeros(G, model.mean.dtype), _no_decision(model.mean.dtype))


def amm_update(
    model: AMMModel, objects: jax.Array, object_types: jax.Array, state: AMMState, pose: jax.Array
) -> tuple[AMMState, Belief]:
    """One observed pose (6,) -> (state, Belief). objects: (G, 6); object_types: (G,) int. O(G)."""
    pose = jnp.asarray(pose, model.mean.dtype)
    score, d = amm_scores(model, pose, objects, object_types)
    cand = (score > model.score_threshold).astype(score.dtype)
    lam = model.stability_rate
    stability = lam * state.stability + (1.0 - lam) * cand
    belief, leader, lead_conf, thr = _amm_outputs(model, _amm_confidence(model, score, d, stability), object_types)
    return AMMState(stability, _latch(state.decision, leader, lead_conf, thr)), belief


def _check_objects(model, objects, object_types):
    C = model.valid.shape[0]
    if _validate.is_concrete(objects):
        objects = _validate.array("objects", objects, (None, 6))
        if objects.shape[0] < 2:
            raise ValueError(f"objects: expected at least two objects, shape (G, 6), got {objects.shape}")
    elif jnp.ndim(objects) != 2 or jnp.shape(objects)[-1] != 6:
        raise ValueError(f"objects: expected shape (G, 6), got {jnp.shape(objects)}")
    G = np.shape(objects)[0]
    if object_types is None:
        if G > C:
            raise ValueError(f"object_types: needed, the model knows {C} object types and the scene has {G} objects")
        object_types = np.arange(G)
    if _validate.is_concrete(object_types):
        t = np.asarray(object_types)
        if t.shape != (G,) or not np.issubdtype(t.dtype, np.integer) or np.any(t < 0) or np.any(t >= C):
            raise ValueError(f"object_types: expected ({G},) integers in 0..{C - 1}, got {object_types!r}")
    return jnp.asarray(objects, model.mean.dtype), jnp.asarray(object_types, jnp.int32)


def amm_predictor(model: AMMModel, objects: ArrayLike, object_types: ArrayLike | None = None) -> Predictor:
    """The Approach Manifold Method for a scene: objects (G, 6) world poses, object_types (G,) int
    (default: object g has type g). Any number of objects, any poses (the models are object-centric)."""
    objects, object_types = _check_objects(model, objects, object_types)
    return Predictor(lambda: amm_init(model, objects), partial(amm_update, model, objects, object_types))


def _amm_batch_one(model, x, length, objects, object_types):
    T = x.shape[0]
    score, d = jax.vmap(lambda p: amm_scores(model, p, objects, object_types))(x)  # (T, G)
    cand = (score > model.score_threshold).astype(score.dtype)
    # stability_t = (1 - lam) sum_{k <= t} lam^(t - k) cand_k, the moving average in closed form
    t = jnp.arange(T)
    lag = t[:, None] - t[None, :]
    lam = model.stability_rate
    weights = jnp.where(lag >= 0, (1.0 - lam) * lam ** jnp.maximum(lag, 0), 0.0)
    stability = weights @ cand
    conf = _amm_confidence(model, score, d, stability)
    held = jnp.minimum(t, length - 1)
    belief, leader, lead_conf, thr = _amm_outputs(model, conf[held], object_types)
    return Track(belief, _latch_track(leader, lead_conf, thr))


def _amm_stream_one(model, x, length, objects, object_types):
    def step(state, pose):
        state, belief = amm_update(model, objects, object_types, state, pose)
        return state, (belief, state.decision)

    belief, dec = _run(amm_init(model, objects), step, x, length)
    return Track(belief, dec)


# objects: (N, G, 6), one scene per trajectory
_amm_batch_many = jax.jit(jax.vmap(_amm_batch_one, in_axes=(None, 0, 0, 0, None)))
_amm_stream_many = jax.jit(jax.vmap(_amm_stream_one, in_axes=(None, 0, 0, 0, None)))


def _amm_args(model, trajectory, objects, object_types, length):
    x, length, single = _check_pose_traj(model.mean.dtype, trajectory, length)
    per_trial = np.ndim(objects) == 3
    if per_trial and (single or np.shape(objects)[0] != x.shape[0]):
        raise ValueError(
            f"objects: expected (G, 6), or ({x.shape[0]}, G, 6) for a batch of trajectories, got {np.shape(objects)}"
        )
    first = objects[0] if per_trial else objects
    _, object_types = _check_objects(model, first, object_types)
    if per_trial and _validate.is_concrete(objects):
        _validate.array("objects", objects)
    objects = jnp.asarray(objects, model.mean.dtype)
    if not per_trial:
        objects = jnp.broadcast_to(objects, (x.shape[0],) + objects.shape)
    return x, length, single, objects, object_types


def _amm_tracker(many: Callable) -> Callable[..., Track]:
    """The AMM's outputs for every prefix of a trajectory, by ``many`` (``_amm_batch_many``, the
    closed form; ``_amm_stream_many``, the predictor's scan)."""

    def track(
        model: AMMModel,
        trajectory: ArrayLike,
        objects: ArrayLike,
        object_types: ArrayLike | None = None,
        length: ArrayLike | None = None,
    ) -> Track:
        x, length, single, objects, object_types = _amm_args(model, trajectory, objects, object_types, length)
        return _unbatch(many(model, x, length, objects, object_types), single)

    return track


amm_batch = _public(
    _amm_tracker(_amm_batch_many),
    "amm_batch",
    """Recompute from scratch, for every prefix of trajectory (T, 6) or (N, T, 6), the outputs of
    ``amm_predictor(model, objects, object_types)`` (the moving average in closed form, O(T^2 G)).
    objects: (G, 6), or (N, G, 6) one scene per trajectory.""",
)

amm_stream = _public(
    _amm_tracker(_amm_stream_many),
    "amm_stream",
    """``amm_predictor`` run over trajectory (T, 6) or (N, T, 6) by lax.scan (arguments as
    ``amm_batch``).""",
)


@partial(jax.jit, static_argnames=("n_bins", "n_types", "n_resample", "min_count"))
def _fit_amm_stats(
    x,
    lengths,
    labels,
    objects,
    types,
    max_distance,
    min_var,
    score_threshold,
    stability_rate,
    *,
    n_bins,
    n_types,
    n_resample,
    min_count,
):
    unw = jax.vmap(trajectory_features.unwrap_pose)(x)
    res = jax.vmap(lambda a, ln: trajectory_features.arc_length_resample(a, n_resample, ln))(unw, lengths)  # (N, R, 6)
    target = objects[jnp.arange(x.shape[0]), labels]  # (N, 6)
    rel = jax.vmap(lambda r, o: trajectory_features.pose_in_frame(r, o))(res, target)  # (N, R, 6)
    d = jax.vmap(lambda r, o: trajectory_features.object_distances(r, o[None])[:, 0])(res, target)  # (N, R)
    dmax = jnp.where(max_distance > 0, max_distance, jnp.max(d))
    width = dmax / n_bins
    b = jnp.clip(jnp.floor(d / width), 0, n_bins - 1).astype(jnp.int32)
    inside = d <= dmax
    c = types[labels]  # (N,)
    w = (
        jax.nn.one_hot(c, n_types, dtype=x.dtype)[:, None, :, None]
        * jax.nn.one_hot(b, n_bins, dtype=x.dtype)[:, :, None, :]
        * inside[..., None, None]
    )  # (N, R, C, B)
    count = jnp.sum(w, axis=(0, 1))  # (C, B)
    safe = jnp.maximum(count, 1.0)[..., None]
    pos = jnp.einsum("nrcb,nrd->cbd", w, rel[..., :3]) / safe
    ang = jnp.arctan2(
        jnp.einsum("nrcb,nrd->cbd", w, jnp.sin(rel[..., 3:])), jnp.einsum("nrcb,nrd->cbd", w, jnp.cos(rel[..., 3:]))
    )
    mean = jnp.concatenate([pos, ang], -1)  # (C, B, 6)
    dev = rel[:, :, None, None, :] - mean  # (N, R, C, B, 6)
    dev = jnp.concatenate([dev[..., :3], trajectory_features.wrap_angle(dev[..., 3:])], -1)
    var = jnp.einsum("nrcb,nrcbd->cbd", w, dev**2) / safe
    var = jnp.maximum(var, min_var)
    return AMMModel(
        mean,
        var,
        count >= min_count,
        width.astype(x.dtype),
        dmax.astype(x.dtype),
        score_threshold,
        stability_rate,
        jnp.zeros(n_types, x.dtype),
    )


def fit_amm(
    trajectories: ArrayLike,
    lengths: ArrayLike,
    labels: ArrayLike,
    objects: ArrayLike,
    object_types: ArrayLike | None = None,
    *,
    n_bins: int = 20,
    max_distance: float | None = None,
    n_resample: int = 64,
    min_var: float = 1e-4,
    min_count: int = 2,
    score_threshold: float = 0.01,
    stability_rate: float = 0.8,
) -> AMMModel:
    """The Approach Manifold Method's object models from training approaches.

    trajectories: (N, T, 6) poses; lengths: (N,); labels: (N,) the object reached for, an index into
    objects: (G, 6) world poses of the scene's objects, or (N, G, 6) per trial; object_types: (G,)
    int type of each object (default: each object its own type). Each approach is resampled to
    n_resample points equidistant along its path, put in its target's frame, and binned by
    hand-object distance into n_bins bins over [0, max_distance] (default: the largest training
    distance); a bin needs min_count points to be valid; variances are floored at min_var (m^2 and
    rad^2). score_threshold: the candidate score in (0, 1); stability_rate: in [0, 1). The
    thresholds (per object type) are tuned on the training trials, with all their objects, for zero
    false alarms. Returns an AMMModel."""
    dims: dict[str, int] = {}
    x = _validate.array("trajectories", trajectories, ("N", "T", 6), dims=dims)
    obj = _validate.array("objects", objects)
    if obj.ndim == 2:
        obj = np.broadcast_to(obj, (dims["N"],) + obj.shape)
    if obj.ndim != 3 or obj.shape[0] != dims["N"] or obj.shape[2] != 6:
        raise ValueError(f"objects: expected shape (G, 6) or ({dims['N']}, G, 6), got {np.shape(objects)}")
    G = obj.shape[1]
    if G < 2:
        raise ValueError(f"objects: expected at least two objects (targets), got {G}")
    x, ln, lab, _ = _check_training(x, lengths, labels, n_targets=G)
    types = np.arange(G) if object_types is None else np.asarray(object_types)
    if types.shape != (G,) or not np.issubdtype(types.dtype, np.integer) or np.any(types < 0):
        raise ValueError(f"object_types: expected ({G},) non-negative integers, got {object_types!r}")
    n_types = int(types.max()) + 1
    n_bins = _validate.positive_int("n_bins", n_bins)
    n_resample = _validate.positive_int("n_resample", n_resample, minimum=2)
    min_count = _validate.positive_int("min_count", min_count)
    dmax = 0.0 if max_distance is None else _validate.positive_float("max_distance", max_distance)
    min_var = _validate.positive_float("min_var", min_var)
    st = float(score_threshold)
    if not 0.0 < st < 1.0:
        raise ValueError(f"score_threshold: expected a number in (0, 1), got {score_threshold!r}")
    lam = float(stability_rate)
    if not 0.0 <= lam < 1.0:
        raise ValueError(f"stability_rate: expected a number in [0, 1), got {stability_rate!r}")
    dt = x.dtype
    obj, types = jnp.asarray(obj, dt), jnp.asarray(types, jnp.int32)
    model = _fit_amm_stats(
        x,
        ln,
        lab,
        obj,
        types,
        *(jnp.asarray(v, dt) for v in (dmax, min_var, st, lam)),
        n_bins=n_bins,
        n_types=n_types,
        n_resample=n_resample,
        min_count=min_count,
    )
    track = _amm_batch_many(model, x, ln, obj, types)
    return model._replace(thresholds=_tune(track, lab, ln, types, n_types).astype(dt))


# saved with the run folders of the handrail experiment (jaxtele.core.checkpoint)
checkpoint.register(TemplateModel)
checkpoint.register(HMMIntentModel)
checkpoint.register(AMMModel)
