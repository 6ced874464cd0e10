"""6-D trajectory features: rpy, unwrapping, arc-length resampling, poses in object frames."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxtele.methods import trajectory_features


def _np_resample(x, length, queries, weights):
    """Reference: piecewise-linear interpolation of x[:length] in the cumulative weighted length."""
    x = np.asarray(x, np.float64)[:length]
    seg = np.sqrt(np.sum(np.asarray(weights) * np.diff(x, axis=0) ** 2, axis=1))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.clip(queries, 0.0, s[-1])
    if s[-1] == 0:
        return np.repeat(x[:1], len(q), 0)
    keep = np.concatenate([[True], seg > 0])  # np.interp needs increasing s: drop pauses
    return np.stack([np.interp(q, s[keep], x[keep, d]) for d in range(x.shape[1])], 1)


def _path(rng, T, D=6):
    return np.cumsum(rng.normal(size=(T, D)) * 0.1, axis=0)


def test_rpy_matches_scipy_and_round_trips():
    rng = np.random.default_rng(0)
    rpy = rng.uniform(-np.pi, np.pi, (20, 3))
    rpy[:, 1] *= 0.49
    R = np.asarray(trajectory_features.rotation_from_rpy(rpy))
    np.testing.assert_allclose(R, Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(np.asarray(trajectory_features.rpy_from_rotation(R)), rpy, atol=1e-12)


def test_unwrap_matches_numpy_across_pi():
    rng = np.random.default_rng(1)
    raw = np.cumsum(rng.normal(size=(80, 3)) * 0.9, axis=0) + np.array([3.0, -3.0, 0.0])
    wrapped = np.asarray(trajectory_features.wrap_angle(raw))
    assert np.all(wrapped > -np.pi) and np.all(wrapped <= np.pi)
    assert np.any(np.abs(np.diff(wrapped, axis=0)) > np.pi)  # the data does cross +-pi
    want = np.unwrap(wrapped, axis=0)
    np.testing.assert_allclose(np.asarray(trajectory_features.unwrap_angles(wrapped)), want, atol=1e-12)
    np.testing.assert_allclose(want, raw - 2 * np.pi * np.round((raw[0] - wrapped[0]) / (2 * np.pi)), atol=1e-9)
    # sample by sample (the streaming form) gives the same
    out, prev_raw, prev = [wrapped[0]], wrapped[0], wrapped[0]
    for a in wrapped[1:]:
        prev = trajectory_features.unwrap_step(prev_raw, prev, a)
        prev_raw = a
        out.append(np.asarray(prev))
    np.testing.assert_allclose(np.stack(out), want, atol=1e-12)
    # only the angle columns of a pose trajectory
    pose = np.concatenate([rng.normal(size=(80, 3)) * 5, wrapped], 1)
    got = np.asarray(trajectory_features.unwrap_pose(pose))
    np.testing.assert_array_equal(got[:, :3], pose[:, :3])
    np.testing.assert_allclose(got[:, 3:], want, atol=1e-12)


def test_arc_length_resample_matches_numpy_reference_on_a_padded_prefix():
    rng = np.random.default_rng(2)
    x = _path(rng, 30)
    x[10:13] = x[9]  # a pause
    w = np.array(trajectory_features.POSITION_WEIGHTS)
    for length in (1, 2, 17, 30):
        got = np.asarray(trajectory_features.arc_length_resample(x, 9, length=length))
        total = np.sum(np.sqrt(np.sum(w * np.diff(x[:length], axis=0) ** 2, axis=1)))
        want = _np_resample(x, length, np.linspace(0, total, 9), w)
        want[-1] = x[length - 1]
        np.testing.assert_allclose(got, want, atol=1e-12)
    # what follows the valid part does not matter
    y = x.copy()
    y[17:] = 99.0
    np.testing.assert_allclose(
        trajectory_features.arc_length_resample(y, 9, length=17),
        trajectory_features.arc_length_resample(x, 9, length=17),
    )
    # general queries, clamped to the ends, all-ones weights
    q = np.array([-1.0, 0.0, 0.3, 1.1, 2.5, 100.0])
    np.testing.assert_allclose(
        np.asarray(trajectory_features.resample_at_arc_lengths(x, q, length=25, weights=np.ones(6))),
        _np_resample(x, 25, q, np.ones(6)),
        atol=1e-12,
    )
    s = np.asarray(trajectory_features.arc_lengths(x, length=25, weights=np.ones(6)))
    np.testing.assert_allclose(
        s[:25], np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(x[:25], axis=0), axis=1))])
    )
    assert np.all(s[25:] == s[24])


def test_arc_length_resample_is_invariant_to_retiming():
    rng = np.random.default_rng(3)
    vertices = _path(rng, 8)
    # the same polyline sampled at other times: extra points on its segments, pauses, one sample
    # per vertex kept (a slower, irregular operator)
    pieces = []
    for a, b in zip(vertices[:-1], vertices[1:]):
        u = np.sort(rng.uniform(0, 1, rng.integers(0, 5)))
        pause = rng.integers(1, 4) if rng.uniform() < 0.5 else 1
        pieces.append(np.concatenate([np.repeat(a[None], pause, 0), a + u[:, None] * (b - a)]))
    slow = np.concatenate(pieces + [vertices[-1:]] * 4)
    T = 64
    pad = lambda p: np.concatenate([p, np.repeat(p[-1:], T - len(p), 0)])
    fast, slow_p = pad(vertices), pad(slow)
    for w in (None, np.ones(6)):
        a = trajectory_features.arc_length_resample(fast, 16, length=len(vertices), weights=w)
        b = trajectory_features.arc_length_resample(slow_p, 16, length=len(slow), weights=w)
        np.testing.assert_allclose(a, b, atol=1e-12)
    # a time-based resampler would not be invariant: the slow path's midpoint in time differs
    assert np.abs(slow[len(slow) // 2] - vertices[len(vertices) // 2]).max() > 1e-3


def test_resample_jit_vmap_and_float32():
    rng = np.random.default_rng(4)
    xs = np.stack([_path(rng, 30) for _ in range(4)])
    lengths = np.array([30, 5, 1, 13])
    batched = jax.jit(jax.vmap(lambda x, n: trajectory_features.arc_length_resample(x, 9, length=n)))(xs, lengths)
    for x, n, b in zip(xs, lengths, batched):
        np.testing.assert_allclose(b, trajectory_features.arc_length_resample(x, 9, length=n), atol=1e-12)
    np.testing.assert_allclose(batched[2], np.repeat(xs[2, :1], 9, 0))  # one sample: no path
    f32 = trajectory_features.arc_length_resample(xs[0].astype(np.float32), 9, length=30)
    assert f32.dtype == jnp.float32
    np.testing.assert_allclose(f32, batched[0], atol=1e-5)


def test_pose_in_frame_and_distances_match_numpy():
    rng = np.random.default_rng(5)
    hand = np.concatenate([rng.normal(size=(5, 3)), rng.uniform(-1, 1, (5, 3))], 1)
    frame = np.array([0.3, -0.2, 0.5, 0.4, -0.3, 2.9])
    R_o = Rotation.from_euler("xyz", frame[3:])
    got = np.asarray(trajectory_features.pose_in_frame(hand, frame))
    np.testing.assert_allclose(got[:, :3], R_o.inv().apply(hand[:, :3] - frame[:3]), atol=1e-12)
    rel = (R_o.inv() * Rotation.from_euler("xyz", hand[:, 3:])).as_matrix()
    np.testing.assert_allclose(Rotation.from_euler("xyz", got[:, 3:]).as_matrix(), rel, atol=1e-12)
    objects = rng.normal(size=(3, 6))
    np.testing.assert_allclose(
        np.asarray(trajectory_features.object_distances(hand, objects)),
        np.linalg.norm(hand[:, None, :3] - objects[None, :, :3], axis=-1),
        atol=1e-12,
    )


def test_bad_input_raises():
    x = np.zeros((10, 6))
    with pytest.raises(ValueError, match="x"):
        trajectory_features.arc_length_resample(np.zeros(6), 5)
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="x: contains non-finite"):
        trajectory_features.arc_length_resample(bad, 5)
    with pytest.raises(ValueError, match="length"):
        trajectory_features.arc_length_resample(x, 5, length=11)
    with pytest.raises(ValueError, match="n_points"):
        trajectory_features.arc_length_resample(x, 1)
    with pytest.raises(ValueError, match="weights"):
        trajectory_features.arc_lengths(x, weights=-np.ones(6))
    with pytest.raises(ValueError, match="weights"):
        trajectory_features.arc_lengths(x, weights=np.ones(5))
    with pytest.raises(ValueError, match="trajectory"):
        trajectory_features.unwrap_pose(np.zeros((10, 5)))
    with pytest.raises(ValueError, match="angles"):
        trajectory_features.unwrap_angles(np.array([0.0, np.inf]))
