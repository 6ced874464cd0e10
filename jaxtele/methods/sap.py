"""Structured action prediction for an expert action recommender (paper 004, section IV).

Actions
-------
Two action types, ``TELEOP = 0`` and ``SNAP = 1``. teleop(s, x, y, z, roll, pitch, yaw) has
q = 7 parameters: sensitivity s (0 Normal, 1 Sensitive) and six constraint flags (1 = On: that
degree of freedom is held); its domain is the fixed list of 128 parameter lists ``TELEOP_PARAMS``
(index = 64 s + sum_k flag_k 2^(5-k)). snap(plane) has q = 1 parameter, a plane of the scene, so
its domain is dynamic: P plane slots with a validity mask.

One context's candidates are laid out flat: index i < 128 is teleop(TELEOP_PARAMS[i]); index
128 + j is snap(plane j). Labels use the same flat index.

Context features (Table I, ``context_features``): gripper [q_g, q_g > 0.4, q_g > 0.5, q_g > 0.6];
vision: distance from the wrist camera to the closest point, a 3x3x1 occupancy map of 5 cm cells
centred on the tool tip (base-frame axes); history of the last eta = 4 actions, most recent first:
the type's one-hot and [dq_g, dz, sqrt(dx^2 + dy^2)] of the tool tip between the action's start
and end (zeros where there was no action). ``CONTEXT_GROUPS`` names the column ranges.

Parameter features: teleop psi = [one-hot(s) (2), flags (6)] (8,); snap psi = the plane's Table II
features (``jaxtele.methods.planes.plane_features``; 15 for SAP, 9 for R+NN). Context and plane features
are standardised with training-set statistics stored in the model (not in the paper; the raw
features differ in scale by 10^6).

Scorer (eq 1, Fig. 4)
---------------------
E(x, a, psi) = e_a' A(x) + G^(a)(x, psi), A linear (|A| outputs), and
G^(a)(x, psi) = H^(a)([o, triu(o o')]) with o = [F^(a)(x), psi]: F and H are one-hidden-layer ReLU
MLPs; ``outer=False`` feeds o alone (the "No Outer Product" ablation). H's first layer is evaluated
bilinearly (the f-f terms once per context, the psi terms per candidate), the same function as
building [o, triu(o o')] per candidate without its (candidates, (d_f + q)^2 / 2) intermediate (7.8x
the scored actions per second at 1,024 contexts on the 2-core CPU: experiments/bench_sap.py).

Inference (eq 2) enumerates the 128 + P candidates, masked planes scoring -inf; ``top_k`` returns
the k best, distinct by construction and sorted.

Training (eq 3-6): the structured SVM loss sum_i lambda_i [max_y' (Delta(y', y_i) + E(y')) - E(y_i)]_+
with lambda_i = |D| / c_{a_i} (c_a: examples of type a) and the loss-augmented maximisation by the
same enumeration. Delta is the Hamming distance over the parameter lists within a type and
Delta_max = max_a q^(a) = 7 across types. (Paper 004's eq 6 prints the indicator of equal
parameters; a distance must count the unequal ones, which is what we do.) Adam, learning rate 1e-3,
batch 10, 200 epochs by default; the batch loss is the mean over its examples. The whole training
run is one jitted ``lax.scan`` over epochs and batches.

R+NN baseline (section IV-B, eq 7)
----------------------------------
A linear action-type classifier with cross-entropy, and per type a regressor B^(a)(x): an MLP like
F with d_f + q_bar outputs f, then an MLP like H on [f, triu(f f')] with q_bar outputs, trained with
the squared error to the demonstrated parameter features (eq 7) on the examples of that type (the
two terms summed, one Adam run, 500 epochs by default). Ranking: the types in order of p(a | x),
within a type the feasible parameter lists by distance to B^(a)(x) (nearest first). The paper ranks
parameters of the most likely type only; we let the second type fill a top-k that the first cannot.

Models are NamedTuple pytrees registered with ``jaxtele.core.checkpoint`` (save / load them with it).
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax
from jax.typing import ArrayLike, DTypeLike

from jaxtele.core import _validate, checkpoint

__all__ = [
    "TELEOP",
    "SNAP",
    "N_TYPES",
    "N_TELEOP",
    "TELEOP_PARAMS",
    "TELEOP_FEATURES",
    "Q",
    "DELTA_MAX",
    "CONTEXT_GROUPS",
    "ETA",
    "context_features",
    "context_dim",
    "teleop_index",
    "decode",
    "Affine",
    "MLP2",
    "Scorer",
    "Regressor",
    "Standardizer",
    "SAPModel",
    "RNNModel",
    "init_sap",
    "init_rnn",
    "scores",
    "hamming",
    "task_loss",
    "loss_augmented",
    "ssvm_losses",
    "class_weights",
    "top_k",
    "predict",
    "TrainSettings",
    "fit_sap",
    "fit_rnn",
    "evaluate",
    "select_columns",
]

TELEOP, SNAP = 0, 1
N_TYPES = 2
N_TELEOP = 128
Q = (7, 1)
DELTA_MAX = max(Q)
ETA = 4
TELEOP_PARAMS = np.array([[s, *flags] for s in (0, 1) for flags in itertools.product((0, 1), repeat=6)], dtype=np.int32)
TELEOP_FEATURES = np.concatenate([np.eye(2)[TELEOP_PARAMS[:, 0]], TELEOP_PARAMS[:, 1:]], axis=1).astype(np.float32)


def context_dim(eta: int = ETA) -> int:
    return 4 + 10 + 5 * eta


CONTEXT_GROUPS = {"gripper": (0, 4), "vision": (4, 14), "history": (14, 14 + 5 * ETA)}


def teleop_index(params: ArrayLike) -> int:
    """(7,) [s, x, y, z, roll, pitch, yaw] of 0/1 -> flat index in 0..127."""
    p = np.asarray(params, dtype=np.int64)
    if p.shape != (7,) or not np.all((p == 0) | (p == 1)):
        raise ValueError(f"params: expected 7 values in {{0, 1}}, got {p!r}")
    return int(64 * p[0] + sum(int(f) << (5 - k) for k, f in enumerate(p[1:])))


def decode(index: int) -> tuple[str, tuple | int]:
    """Flat candidate index -> ("teleop", params (7,) tuple) or ("snap", plane slot)."""
    index = int(index)
    if index < 0:
        raise ValueError(f"index: expected >= 0, got {index}")
    if index < N_TELEOP:
        return "teleop", tuple(int(v) for v in TELEOP_PARAMS[index])
    return "snap", index - N_TELEOP


# ---------------------------------------------------------------------------------------------
# Context features (Table I)


def _context(q_g, tip, camera, points, mask, hist_type, hist_delta, cell, far):
    grip = jnp.stack([q_g, q_g > 0.4, q_g > 0.5, q_g > 0.6]).astype(points.dtype)
    d = jnp.linalg.norm(points - camera, axis=1)
    dist = jnp.min(jnp.where(mask, d, far))
    rel = (points - tip) / cell
    ij = jnp.floor(rel[:, :2] + 1.5).astype(jnp.int32)
    inside = mask & jnp.all((ij >= 0) & (ij <= 2), axis=1) & (jnp.abs(rel[:, 2]) <= 0.5)
    occ = jnp.zeros(9, points.dtype).at[jnp.where(inside, ij[:, 0] * 3 + ij[:, 1], 9)].max(1.0, mode="drop")
    has = hist_type >= 0
    onehot = jax.nn.one_hot(jnp.where(has, hist_type, 0), N_TYPES, dtype=points.dtype) * has[:, None]
    hist = jnp.concatenate([onehot, hist_delta * has[:, None]], axis=1).reshape(-1)
    return jnp.concatenate([grip, dist[None], occ, hist])


_context_jit = jax.jit(_context)


def context_features(
    q_g: ArrayLike,
    tip: ArrayLike,
    camera: ArrayLike,
    points: ArrayLike,
    mask: ArrayLike,
    hist_type: ArrayLike,
    hist_delta: ArrayLike,
    *,
    cell: float = 0.05,
    far: float = 2.0,
) -> jax.Array:
    """Table I context vector (4 + 10 + 5 eta,).

    q_g: () gripper joint (0 open .. 1 closed); tip: (3,) tool tip; camera: (3,) wrist camera
    position; points: (N, 3), mask (N,) the point cloud (all in the robot base frame);
    hist_type: (eta,) int, action types of the previous actions, most recent first, -1 for none;
    hist_delta: (eta, 3) [dq_g, dz, horizontal displacement] of each. far: the distance feature
    when the cloud is empty.
    """
    if _validate.is_concrete(q_g, tip, camera, points, mask, hist_type, hist_delta):
        dims: dict = {}
        _validate.array("q_g", q_g, ())
        _validate.array("tip", tip, (3,))
        _validate.array("camera", camera, (3,))
        _validate.array("points", points, ("N", 3), dims=dims)
        _validate.array("mask", mask, ("N",), dims=dims, finite=False)
        ht = _validate.array("hist_type", hist_type, ("eta",), dims=dims)
        _validate.array("hist_delta", hist_delta, ("eta", 3), dims=dims)
        if np.any((ht < -1) | (ht >= N_TYPES)):
            raise ValueError(f"hist_type: expected values in -1..{N_TYPES - 1}, got {ht}")
    points = jnp.asarray(points)
    dt = jnp.result_type(points, float)
    return _context_jit(
        jnp.asarray(q_g, dt),
        jnp.asarray(tip, dt),
        jnp.asarray(camera, dt),
        points.astype(dt),
        jnp.asarray(mask, bool),
        jnp.asarray(hist_type, jnp.int32),
        jnp.asarray(hist_delta, dt),
        jnp.asarray(cell, dt),
        jnp.asarray(far, dt),
    )


def select_columns(drop: Sequence[str] = (), task_dims: int = 0, eta: int = ETA) -> np.ndarray:
    """Column indices of the context vector (plus ``task_dims`` appended task columns) that remain
    after dropping the named groups of ``CONTEXT_GROUPS`` (the ablations of Table VI)."""
    unknown = set(drop) - set(CONTEXT_GROUPS)
    if unknown:
        raise ValueError(f"drop: unknown groups {sorted(unknown)} (known: {sorted(CONTEXT_GROUPS)})")
    keep = np.ones(context_dim(eta) + task_dims, bool)
    for g in drop:
        lo, hi = CONTEXT_GROUPS[g] if g != "history" else (14, 14 + 5 * eta)
        keep[lo:hi] = False
    return np.nonzero(keep)[0]


# ---------------------------------------------------------------------------------------------
# Networks


class Affine(NamedTuple):
    w: jnp.ndarray  # (i, o)
    b: jnp.ndarray  # (o,)


class MLP2(NamedTuple):
    """One hidden ReLU layer."""

    hidden: Affine
    out: Affine


class Scorer(NamedTuple):
    """G^(a): feature MLP F (d -> d_f) and head MLP H (-> 1)."""

    feature: MLP2
    head: MLP2


class Regressor(NamedTuple):
    """B^(a) of R+NN: feature MLP (d -> d_f + q_bar) and head MLP (-> q_bar)."""

    feature: MLP2
    head: MLP2


class Standardizer(NamedTuple):
    mean: jnp.ndarray
    std: jnp.ndarray


class SAPModel(NamedTuple):
    action: Affine  # A(x): (d, 2)
    teleop: Scorer
    snap: Scorer
    x_norm: Standardizer  # (d,)
    plane_norm: Standardizer  # (n_plane,)


class RNNModel(NamedTuple):
    action: Affine
    teleop: Regressor
    snap: Regressor
    x_norm: Standardizer
    plane_norm: Standardizer


for _cls in (Affine, MLP2, Scorer, Regressor, Standardizer):
    checkpoint.register(_cls)
checkpoint.register(SAPModel)
checkpoint.register(RNNModel)


def _affine(key, n_in, n_out, dtype):
    w = jax.random.normal(key, (n_in, n_out), dtype) * jnp.sqrt(2.0 / n_in).astype(dtype)
    return Affine(w, jnp.zeros((n_out,), dtype))


def _mlp2(key, n_in, n_hidden, n_out, dtype):
    k1, k2 = jax.random.split(key)
    out = _affine(k2, n_hidden, n_out, dtype)
    return MLP2(_affine(k1, n_in, n_hidden, dtype), Affine(out.w * 0.5, out.b))


def _apply(layer: Affine, x):
    return x @ layer.w + layer.b


def _apply_mlp(m: MLP2, x):
    return _apply(m.out, jax.nn.relu(_apply(m.hidden, x)))


def _triu_products(o):
    """o (..., m) -> (..., m (m + 1) / 2): the unique terms of o o'."""
    i, j = np.triu_indices(o.shape[-1])
    return o[..., i] * o[..., j]


def _head_dim(m: int, outer: bool) -> int:
    return m + m * (m + 1) // 2 if outer else m


def _identity_norm(n, dtype):
    return Standardizer(jnp.zeros((n,), dtype), jnp.ones((n,), dtype))


def _sizes(d_context, n_plane, d_feature, hidden) -> tuple:
    """The model sizes, each checked to be a positive int (ValueError naming it)."""
    return tuple(
        _validate.positive_int(name, v)
        for name, v in (("d_context", d_context), ("n_plane", n_plane), ("d_feature", d_feature), ("hidden", hidden))
    )


def init_sap(
    key: ArrayLike,
    d_context: int,
    n_plane: int,
    *,
    d_feature: int = 16,
    hidden: int = 32,
    outer: bool = True,
    dtype: DTypeLike = jnp.float32,
) -> SAPModel:
    """Random SAP weights (He init); identity standardisers (``fit_sap`` sets them)."""
    return _init_sap(key, *_sizes(d_context, n_plane, d_feature, hidden), bool(outer), jnp.dtype(dtype))


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4, 5, 6))
def _init_sap(key, d_context, n_plane, d_feature, hidden, outer, dtype):
    ks = jax.random.split(key, 5)
    q_t = TELEOP_FEATURES.shape[1]

    def scorer(k1, k2, q):
        return Scorer(
            _mlp2(k1, d_context, hidden, d_feature, dtype), _mlp2(k2, _head_dim(d_feature + q, outer), hidden, 1, dtype)
        )

    kt, ks_ = jax.random.split(ks[1]), jax.random.split(ks[2])
    return SAPModel(
        _affine(ks[0], d_context, N_TYPES, dtype),
        scorer(*kt, q_t),
        scorer(*ks_, n_plane),
        _identity_norm(d_context, dtype),
        _identity_norm(n_plane, dtype),
    )


def init_rnn(
    key: ArrayLike,
    d_context: int,
    n_plane: int,
    *,
    d_feature: int = 16,
    hidden: int = 32,
    dtype: DTypeLike = jnp.float32,
) -> RNNModel:
    """Random R+NN weights (He init); identity standardisers (``fit_rnn`` sets them)."""
    return _init_rnn(key, *_sizes(d_context, n_plane, d_feature, hidden), jnp.dtype(dtype))


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4, 5))
def _init_rnn(key, d_context, n_plane, d_feature, hidden, dtype):
    ks = jax.random.split(key, 5)
    q_t = TELEOP_FEATURES.shape[1]

    def reg(k, q):
        k1, k2 = jax.random.split(k)
        m = d_feature + q
        return Regressor(_mlp2(k1, d_context, hidden, m, dtype), _mlp2(k2, _head_dim(m, True), hidden, q, dtype))

    return RNNModel(
        _affine(ks[0], d_context, N_TYPES, dtype),
        reg(ks[1], q_t),
        reg(ks[2], n_plane),
        _identity_norm(d_context, dtype),
        _identity_norm(n_plane, dtype),
    )


@functools.cache
def _pair_rows(d_f: int, q: int):
    """Rows of the head's input weights for o = [f (d_f), psi (q)] and triu(o o'): (linear f rows,
    linear psi rows, f-f pair rows, f-psi pair rows as (d_f, q), psi-psi pair rows)."""
    m = d_f + q
    i, j = np.triu_indices(m)
    rows = m + np.arange(len(i))
    ff, pp = (i < d_f) & (j < d_f), i >= d_f
    fp = rows[(i < d_f) & (j >= d_f)].reshape(d_f, q)  # row-major (i, j): i over f, j over psi
    return np.arange(d_f), np.arange(d_f, m), rows[ff], fp, rows[pp]


def _head_hidden(head: MLP2, f, psi):
    """The head's first layer on [o, triu(o o')] (or on o without outer products) for o = [f, psi_k]
    of every candidate: f (d_f,), psi (K, q) -> pre-activations (K, hidden).

    Computed bilinearly: W'[o, triu(o o')] = W_f' f + W_ff' triu(f f') + psi (W_psi + sum_i f_i W_fp[i])
    + W_pp' triu(psi psi'), the same function with the per-candidate work cut from
    (d_f + q)^2 / 2 to q^2 / 2 + q products per hidden unit (the f terms are shared by all K
    candidates, and under vmap the teleop lists' psi-psi term is computed once, not per context)."""
    w, b = head.hidden.w, head.hidden.b
    d_f, q = f.shape[0], psi.shape[1]
    lin_f, lin_p, ff, fp, pp = _pair_rows(d_f, q)
    shared = f @ w[lin_f] + b
    w_psi = w[lin_p]
    if w.shape[0] == d_f + q:  # the "No Outer Product" head: o alone
        return shared + psi @ w_psi
    shared = shared + _triu_products(f) @ w[ff]
    w_psi = w_psi + jnp.einsum("i,ijh->jh", f, w[fp])
    return shared + psi @ w_psi + _triu_products(psi) @ w[pp]


def _score_params(scorer: Scorer, xn, psi):
    """G^(a) for candidates psi (K, q) -> (K,)."""
    f = _apply_mlp(scorer.feature, xn)
    h = jax.nn.relu(_head_hidden(scorer.head, f, psi.astype(f.dtype)))
    return _apply(scorer.head.out, h)[:, 0]


def _norm(s: Standardizer, x):
    return (x - s.mean) / s.std


def _sap_scores(model: SAPModel, x, plane_feats, plane_valid):
    xn = _norm(model.x_norm, x)
    a = _apply(model.action, xn)
    teleop = a[TELEOP] + _score_params(model.teleop, xn, jnp.asarray(TELEOP_FEATURES, xn.dtype))
    snap = a[SNAP] + _score_params(model.snap, xn, _norm(model.plane_norm, plane_feats))
    snap = jnp.where(plane_valid, snap, -jnp.inf)
    return jnp.concatenate([teleop, snap])


def _regress(reg: Regressor, xn):
    f = _apply_mlp(reg.feature, xn)
    return _apply_mlp(reg.head, jnp.concatenate([f, _triu_products(f)]))


# Type ranks separate R+NN's candidates of different types by more than any feature distance.
_TYPE_GAP = 1e6


def _rnn_parts(model: RNNModel, x, plane_feats):
    xn = _norm(model.x_norm, x)
    logits = _apply(model.action, xn)
    b_t = _regress(model.teleop, xn)
    b_s = _regress(model.snap, xn)
    d_t = jnp.linalg.norm(jnp.asarray(TELEOP_FEATURES, xn.dtype) - b_t, axis=1)
    d_s = jnp.linalg.norm(_norm(model.plane_norm, plane_feats) - b_s, axis=1)
    return logits, b_t, b_s, d_t, d_s


def _rnn_scores(model: RNNModel, x, plane_feats, plane_valid):
    logits, _, _, d_t, d_s = _rnn_parts(model, x, plane_feats)
    second = jnp.argsort(-logits)[1]
    penalty = jnp.where(jnp.arange(N_TYPES) == second, _TYPE_GAP, 0.0).astype(d_t.dtype)
    teleop = -penalty[TELEOP] - d_t
    snap = jnp.where(plane_valid, -penalty[SNAP] - d_s, -jnp.inf)
    return jnp.concatenate([teleop, snap])


def _scores(model, x, plane_feats, plane_valid):
    if isinstance(model, SAPModel):
        return _sap_scores(model, x, plane_feats, plane_valid)
    return _rnn_scores(model, x, plane_feats, plane_valid)


def _check_inputs(model, x, plane_feats, plane_valid, batched: bool):
    if not isinstance(model, (SAPModel, RNNModel)):
        raise ValueError(f"model: expected a SAPModel or RNNModel, got {type(model).__name__}")
    if not _validate.is_concrete(x, plane_feats, plane_valid):
        return
    lead = ("B",) if batched else ()
    dims = {"d": model.x_norm.mean.shape[0], "n": model.plane_norm.mean.shape[0]}
    _validate.array("x", x, lead + ("d",), dims=dims)
    pf = np.asarray(plane_feats)
    if pf.ndim == len(lead) + 2 and pf.shape[-2] == 0:
        raise ValueError(
            "plane_feats: no plane slots (expected shape (..., P, n) with P >= 1; "
            "pad with invalid slots when the scene has no planes)"
        )
    _validate.array("plane_feats", plane_feats, lead + ("P", "n"), dims=dims)
    _validate.array("plane_valid", plane_valid, lead + ("P",), dims=dims, finite=False)


def scores(model: SAPModel | RNNModel, x: ArrayLike, plane_feats: ArrayLike, plane_valid: ArrayLike) -> jax.Array:
    """Score of every candidate (128 + P,): E(x, a, psi) of eq 1 for a SAPModel, the R+NN ranking
    score for an RNNModel; masked planes get -inf.

    x: (d,); plane_feats: (P, n); plane_valid: (P,) bool.
    """
    _check_inputs(model, x, plane_feats, plane_valid, False)
    return _scores_jit(model, jnp.asarray(x), jnp.asarray(plane_feats), jnp.asarray(plane_valid, bool))


_scores_jit = jax.jit(_scores)


def hamming(label: ArrayLike, n_candidates: int) -> jax.Array:
    """Delta(y', label) of eq 5-6 for every candidate y' (n_candidates,) (traceable in label).

    n_candidates: int >= 128 (the teleoperation candidates, then the planes); a concrete label
    must lie in 0..n_candidates-1 (ValueError naming the argument)."""
    n_candidates = _validate.positive_int("n_candidates", n_candidates, N_TELEOP)
    _validate.index("label", label, n_candidates, "candidate index")
    tp = jnp.asarray(TELEOP_PARAMS)
    idx = jnp.arange(n_candidates)
    is_teleop = idx < N_TELEOP
    lab_teleop = label < N_TELEOP
    within_t = jnp.sum(tp != tp[jnp.minimum(label, N_TELEOP - 1)], axis=1)
    within_t = jnp.concatenate([within_t, jnp.zeros(n_candidates - N_TELEOP, within_t.dtype)])
    within_s = (idx != label).astype(within_t.dtype)
    same_type = is_teleop == lab_teleop
    return jnp.where(same_type, jnp.where(is_teleop, within_t, within_s), DELTA_MAX).astype(jnp.float32)


task_loss = hamming


def _loss_augmented(model, x, plane_feats, plane_valid, label):
    e = _sap_scores(model, x, plane_feats, plane_valid)
    aug = hamming(label, e.shape[0]).astype(e.dtype) + e
    best = jnp.argmax(aug)
    return best, aug[best], e[label]


def loss_augmented(
    model: SAPModel, x: ArrayLike, plane_feats: ArrayLike, plane_valid: ArrayLike, label: ArrayLike
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Eq 4: (argmax_y' Delta(y', y) + E(y'), that maximum, E(y)) for one example."""
    _check_inputs(model, x, plane_feats, plane_valid, False)
    return _loss_aug_jit(
        model, jnp.asarray(x), jnp.asarray(plane_feats), jnp.asarray(plane_valid, bool), jnp.asarray(label, jnp.int32)
    )


_loss_aug_jit = jax.jit(_loss_augmented)


def _ssvm(model, x, plane_feats, plane_valid, label):
    _, m, e_y = _loss_augmented(model, x, plane_feats, plane_valid, label)
    return jax.nn.relu(m - e_y)


def ssvm_losses(
    model: SAPModel, x: ArrayLike, plane_feats: ArrayLike, plane_valid: ArrayLike, labels: ArrayLike
) -> jax.Array:
    """Unweighted hinge of eq 3 per example: x (B, d), plane_feats (B, P, n), plane_valid (B, P),
    labels (B,) -> (B,)."""
    _check_inputs(model, x, plane_feats, plane_valid, True)
    return _ssvm_batch(
        model, jnp.asarray(x), jnp.asarray(plane_feats), jnp.asarray(plane_valid, bool), jnp.asarray(labels, jnp.int32)
    )


_ssvm_batch = jax.jit(jax.vmap(_ssvm, in_axes=(None, 0, 0, 0, 0)))


def class_weights(labels: ArrayLike) -> np.ndarray:
    """lambda_i = |D| / c_{a_i} (eq 3) for flat labels (N,) of candidate indices >= 0
    (ValueError naming ``labels`` otherwise)."""
    labels = np.asarray(labels)
    if labels.ndim != 1:
        raise ValueError(f"labels: expected shape (N,), got {labels.shape}")
    if labels.dtype.kind not in "iu" or (labels.size and labels.min() < 0):
        raise ValueError(
            f"labels: expected integer candidate indices >= 0, got dtype {labels.dtype}"
            + (f", smallest {labels.min()}" if labels.size and labels.dtype.kind in "iuf" else "")
        )
    types = (labels >= N_TELEOP).astype(int)
    counts = np.bincount(types, minlength=N_TYPES)
    return (len(labels) / np.maximum(counts[types], 1)).astype(np.float32)


def _top_k(model, x, plane_feats, plane_valid, k):
    s = _scores(model, x, plane_feats, plane_valid)
    vals, idx = lax.top_k(s, k)
    return idx, vals, jnp.isfinite(vals)


@functools.partial(jax.jit, static_argnames=("k",))
def _top_k_batch(model, x, plane_feats, plane_valid, k):
    return jax.vmap(_top_k, in_axes=(None, 0, 0, 0, None))(model, x, plane_feats, plane_valid, k)


def top_k(
    model: SAPModel | RNNModel, x: ArrayLike, plane_feats: ArrayLike, plane_valid: ArrayLike, k: int = 5
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The k best candidates: (indices (k,), scores (k,), valid (k,)); sorted by score, distinct.
    valid is False where fewer than k candidates exist (masked planes). Batched inputs
    x (B, d), plane_feats (B, P, n), plane_valid (B, P) give (B, k) outputs."""
    k = _validate.positive_int("k", k)
    x = jnp.asarray(x)
    batched = x.ndim == 2
    _check_inputs(model, x, plane_feats, plane_valid, batched)
    pf, pv = jnp.asarray(plane_feats), jnp.asarray(plane_valid, bool)
    if k > N_TELEOP + pf.shape[-2]:
        raise ValueError(f"k: expected at most {N_TELEOP + pf.shape[-2]} (the candidates), got {k}")
    if batched:
        return _top_k_batch(model, x, pf, pv, k)
    out = _top_k_batch(model, x[None], pf[None], pv[None], k)
    return jax.tree.map(lambda a: a[0], out)


def predict(model: SAPModel | RNNModel, x: ArrayLike, plane_feats: ArrayLike, plane_valid: ArrayLike) -> jax.Array:
    """Eq 2: the flat index of the best candidate."""
    return top_k(model, x, plane_feats, plane_valid, 1)[0][..., 0]


# ---------------------------------------------------------------------------------------------
# Training


def _standardizer(a, axis=0):
    mean = a.mean(axis=axis)
    std = a.std(axis=axis)
    return Standardizer(mean.astype(np.float32), np.where(std > 1e-6, std, 1.0).astype(np.float32))


def _check_data(x, plane_feats, plane_valid, labels):
    dims: dict = {}
    x = _validate.array("x", x, ("N", "d"), dims=dims)
    pf = np.asarray(plane_feats)
    if pf.ndim == 3 and pf.shape[1] == 0:
        raise ValueError("plane_feats: no plane slots (expected (N, P, n) with P >= 1)")
    pf = _validate.array("plane_feats", plane_feats, ("N", "P", "n"), dims=dims)
    pv = _validate.array("plane_valid", plane_valid, ("N", "P"), dims=dims, finite=False).astype(bool)
    lab = _validate.array("labels", labels, ("N",), dims=dims)
    if not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels: expected integer flat indices, got dtype {lab.dtype}")
    P = pf.shape[1]
    if np.any((lab < 0) | (lab >= N_TELEOP + P)):
        raise ValueError(f"labels: expected flat indices in 0..{N_TELEOP + P - 1}")
    snap = lab >= N_TELEOP
    rows = np.nonzero(snap)[0]
    if rows.size and not np.all(pv[rows, lab[rows] - N_TELEOP]):
        bad = rows[~pv[rows, lab[rows] - N_TELEOP]][0]
        raise ValueError(f"labels: example {bad} snaps to plane {lab[bad] - N_TELEOP}, which is masked")
    return x, pf, pv, lab.astype(np.int32)


def _epoch_batches(key, n_rows, n_valid, batch_size, dtype):
    """(n_batches, batch_size) indices and weights of one epoch: a random permutation of the first
    n_valid rows (traced) in batches, the rest of the last batch and any later batches filled with
    weight-0 rows; n_batches = ceil(n_rows / batch_size) (static)."""
    n_batches = -(-n_rows // batch_size)
    valid = jnp.arange(n_rows) < n_valid
    perm = jnp.argsort(jnp.where(valid, jax.random.uniform(key, (n_rows,)), 2.0))
    pad = n_batches * batch_size - n_rows
    idx = jnp.concatenate([perm, jnp.zeros((pad,), perm.dtype)])
    w = (jnp.arange(n_batches * batch_size) < n_valid).astype(dtype)
    return idx.reshape(n_batches, batch_size), w.reshape(n_batches, batch_size)


@functools.partial(jax.jit, static_argnames=("loss_fn", "epochs", "batch_size", "learning_rate"))
def _train(params, key, data, n_valid, *, loss_fn, epochs, batch_size, learning_rate):
    opt = optax.adam(learning_rate)
    n = data[0].shape[0]

    def batch_step(carry, bw):
        b, w = bw
        batch = jax.tree.map(lambda a: a[b], data)
        loss, g = jax.value_and_grad(lambda p: jnp.sum(w * loss_fn(p, *batch)) / batch_size)(carry[0])
        upd, state = opt.update(g, carry[1], carry[0])
        new = (optax.apply_updates(carry[0], upd), state)
        # A batch of padding rows only (fits padded to a common size) is no step at all.
        carry = jax.tree.map(lambda a, b_: jnp.where(jnp.sum(w) > 0, a, b_), new, carry)
        return carry, loss * batch_size / jnp.maximum(jnp.sum(w), 1.0)

    def epoch(carry, k):
        idx, w = _epoch_batches(k, n, n_valid, batch_size, data[0].dtype)
        carry, losses = lax.scan(batch_step, carry, (idx, w))
        return carry, jnp.sum(losses) / jnp.ceil(n_valid / batch_size)

    (params, _), hist = lax.scan(epoch, (params, opt.init(params)), jax.random.split(key, epochs))
    return params, hist


def _sap_loss(model, x, pf, pv, lab, lam):
    return lam * jax.vmap(_ssvm, in_axes=(None, 0, 0, 0, 0))(model, x, pf, pv, lab)


def _frozen_norms(loss_fn):
    # The standardisers are data statistics, not weights: keep them out of the gradient step.
    def f(params, *batch):
        return loss_fn(
            params._replace(
                x_norm=jax.tree.map(lax.stop_gradient, params.x_norm),
                plane_norm=jax.tree.map(lax.stop_gradient, params.plane_norm),
            ),
            *batch,
        )

    return f


_SAP_LOSS = _frozen_norms(_sap_loss)


class TrainSettings(NamedTuple):
    """What SAP and the R+NN baseline are trained with alike (keywords of ``fit_sap`` and
    ``fit_rnn``): d_feature d_f and hidden, the widths of F and H (OUR VALUES: paper 004 prints
    none); batch_size and learning_rate of Adam (paper 004, Sec. IV-D: 10 and 0.001); pad_to (>= N,
    or 0: off): the data padded to pad_to rows that never enter an update (the same training: each
    epoch a permutation of the N rows in ceil(N / batch_size) batches), so that fits of different N
    padded to one size share one compilation."""

    d_feature: int = 16
    hidden: int = 32
    batch_size: int = 10
    learning_rate: float = 1e-3
    pad_to: int = 0


def _train_settings(settings: dict) -> TrainSettings:
    unknown = sorted(set(settings) - set(TrainSettings._fields))
    if unknown:
        raise ValueError(f"{unknown[0]}: expected a keyword of the trainer or of TrainSettings {TrainSettings._fields}")
    return TrainSettings(**settings)


def fit_sap(
    key: ArrayLike,
    x: ArrayLike,
    plane_feats: ArrayLike,
    plane_valid: ArrayLike,
    labels: ArrayLike,
    *,
    epochs: int = 200,
    outer: bool = True,
    weighted: bool = True,
    **settings: Any,
) -> tuple[SAPModel, jax.Array]:
    """Train SAP by the structured SVM loss (eq 3-6) with Adam.

    x: (N, d) contexts; plane_feats: (N, P, n) SAP plane features; plane_valid: (N, P) bool;
    labels: (N,) flat candidate indices. weighted: use lambda_i = |D| / c_{a_i} (else 1);
    settings: the keywords of ``TrainSettings`` (d_feature, hidden, batch_size, learning_rate,
    pad_to). Returns (SAPModel, loss per epoch (epochs,): the weighted mean hinge over the epoch's
    batches). key (S, 2), a batch of keys, trains S models in one vmapped run (every leaf gains an
    S axis).
    """
    s = _train_settings(settings)
    lam = class_weights(labels) if weighted else None
    data, norms, run = _prepare(
        x, plane_feats, plane_valid, labels, lam, epochs, s.batch_size, s.learning_rate, s.pad_to
    )
    dtype, d, n = data[0].dtype, data[0].shape[1], data[1].shape[2]

    def init(k):
        return init_sap(k, d, n, d_feature=s.d_feature, hidden=s.hidden, outer=outer, dtype=dtype)._replace(**norms)

    return _fit_keys(key, init, data, _SAP_LOSS, *run)


def _prepare(x, plane_feats, plane_valid, labels, weights, epochs, batch_size, learning_rate, pad_to=0):
    """The checks and data of ``fit_sap`` / ``fit_rnn``: (data tuple (x, pf, pv, labels, weights) as
    device arrays padded to ``pad_to`` rows (copies of row 0), the standardisers {x_norm,
    plane_norm} of the N real rows, (n_valid = N, epochs, batch_size, learning_rate)). weights: (N,)
    or None (all 1). float64 only where x is float64 and x64 is on."""
    x, pf, pv, lab = _check_data(x, plane_feats, plane_valid, labels)
    n = len(lab)
    if isinstance(pad_to, bool) or not isinstance(pad_to, (int, np.integer)) or (pad_to != 0 and pad_to < n):
        raise ValueError(f"pad_to: expected 0 (no padding) or at least the {n} examples, got {pad_to}")
    run = (
        n,
        _validate.positive_int("epochs", epochs),
        _validate.positive_int("batch_size", batch_size),
        _validate.positive_float("learning_rate", learning_rate),
    )
    dtype = jnp.float64 if x.dtype == np.float64 and jax.config.jax_enable_x64 else jnp.float32
    w = np.ones(n, np.float32) if weights is None else weights
    norms = _norms(x, pf, pv, dtype)
    rows = np.concatenate([np.arange(n), np.zeros(max(int(pad_to) - n, 0), int)])
    data = tuple(
        jnp.asarray(a[rows], t)
        for a, t in ((x, dtype), (pf, dtype), (pv, bool), (lab, jnp.int32), (np.asarray(w), dtype))
    )
    return data, norms, run


def _norms(x, pf, pv, dtype):
    planes = pf[pv] if np.any(pv) else pf.reshape(-1, pf.shape[-1])
    cast = lambda s: jax.tree.map(lambda a: jnp.asarray(a, dtype), s)
    return {"x_norm": cast(_standardizer(x)), "plane_norm": cast(_standardizer(planes))}


def _fit_keys(key, init, data, loss_fn, n_valid, epochs, batch_size, learning_rate):
    """Train from one key (2,) or, vmapped, from a batch of keys (S, 2) (stacked models)."""
    key = jnp.asarray(key)
    if key.ndim not in (1, 2) or key.shape[-1] != 2:
        raise ValueError(f"key: expected a PRNG key (2,) or a batch of keys (S, 2), got shape {key.shape}")

    def one(k):
        k_init, k_train = jax.random.split(k)
        return _train(
            init(k_init),
            k_train,
            data,
            jnp.int32(n_valid),
            loss_fn=loss_fn,
            epochs=epochs,
            batch_size=batch_size,
            learning_rate=learning_rate,
        )

    return jax.vmap(one)(key) if key.ndim == 2 else one(key)


def _rnn_example_loss(model, x, pf, pv, lab):
    logits, b_t, b_s, _, _ = _rnn_parts(model, x, pf)
    is_snap = lab >= N_TELEOP
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, is_snap.astype(jnp.int32))
    t_target = jnp.asarray(TELEOP_FEATURES, x.dtype)[jnp.minimum(lab, N_TELEOP - 1)]
    s_target = _norm(model.plane_norm, pf[jnp.clip(lab - N_TELEOP, 0, pf.shape[0] - 1)])
    reg = jnp.where(is_snap, jnp.sum((b_s - s_target) ** 2), jnp.sum((b_t - t_target) ** 2))
    return ce + reg


def _rnn_loss(model, x, pf, pv, lab, lam):
    return jax.vmap(_rnn_example_loss, in_axes=(None, 0, 0, 0, 0))(model, x, pf, pv, lab)


_RNN_LOSS = _frozen_norms(_rnn_loss)


def fit_rnn(
    key: ArrayLike,
    x: ArrayLike,
    plane_feats: ArrayLike,
    plane_valid: ArrayLike,
    labels: ArrayLike,
    *,
    epochs: int = 500,
    **settings: Any,
) -> tuple[RNNModel, jax.Array]:
    """Train the R+NN baseline (section IV-B): cross-entropy on the action type plus eq 7.

    plane_feats are the R+NN plane features ((N, P, 9) from ``plane_features(kind='rnn')``); the
    rest, settings (``TrainSettings``) included, as in ``fit_sap``. Returns (RNNModel, loss per
    epoch (epochs,)); a batch of keys (S, 2) trains S models at once.
    """
    s = _train_settings(settings)
    data, norms, run = _prepare(
        x, plane_feats, plane_valid, labels, None, epochs, s.batch_size, s.learning_rate, s.pad_to
    )
    dtype, d, n = data[0].dtype, data[0].shape[1], data[1].shape[2]

    def init(k):
        return init_rnn(k, d, n, d_feature=s.d_feature, hidden=s.hidden, dtype=dtype)._replace(**norms)

    return _fit_keys(key, init, data, _RNN_LOSS, *run)


def evaluate(
    model: SAPModel | RNNModel,
    x: ArrayLike,
    plane_feats: ArrayLike,
    plane_valid: ArrayLike,
    labels: ArrayLike,
    ks: Sequence[int] = (1, 3, 5),
) -> dict:
    """Top-k accuracy: {"top{k}": overall, "top{k}_teleop": on teleop labels, "top{k}_snap": on
    snap labels (NaN without such labels), "n", "n_teleop", "n_snap"}."""
    x, pf, pv, lab = _check_data(x, plane_feats, plane_valid, labels)
    kmax = max(ks)
    idx, _, ok = top_k(model, x, pf, pv, kmax)
    idx, ok = np.asarray(idx), np.asarray(ok)
    snap = lab >= N_TELEOP
    out = {"n": int(len(lab)), "n_teleop": int((~snap).sum()), "n_snap": int(snap.sum())}
    for k in ks:
        hit = np.any((idx[:, :k] == lab[:, None]) & ok[:, :k], axis=1)
        out[f"top{k}"] = float(hit.mean())
        out[f"top{k}_teleop"] = float(hit[~snap].mean()) if (~snap).any() else float("nan")
        out[f"top{k}_snap"] = float(hit[snap].mean()) if snap.any() else float("nan")
    return out
