"""The operator's wrist orientation and their other hand: per-step pose tracks of a bimanual trial.

Paper 000 (peg-in-hole, Sec. "Bimanual peg-in-hole") maps "the orientations of the user's hands
... to the robot directly" (no assistance on orientation: "the learned model assisted the
operator in controlling the position of the right end-effector while the orientation was
controlled by the operator directly"), and the user "teleoperated the dual arm robot": the left
arm holding the slot follows the operator's left hand, and "the position and orientation of the
task-parameterized frame are updated at each time step". Both are open-loop disturbances of the
commanded poses here, drawn once per trial as tracks over the control steps:

``wrist_track(key, noise, n_steps, dt, axis) -> rotvecs (T, 3)``: the world-frame rotation vector
that the operator's wrist adds to the nominal peg orientation at each step, the sum of
  - a per-trial aiming error: a tilt of the peg's axis, isotropic in the plane perpendicular to
    ``axis``, each component N(0, aim_std^2) [rad];
  - tremor-like per-step noise: an Ornstein-Uhlenbeck process (stationary sd ``tremor_std`` rad,
    correlation time ``tremor_time`` s) on all three components.
``hand_drift_track(key, drift, n_steps, dt) -> offsets (T, 3)``: the left hand's displacement [m]
from its start, an Ornstein-Uhlenbeck process of stationary sd ``drift_std`` per axis and
correlation time ``drift_time``, started at zero (the hand starts where it is held).

The parameters (``WristNoise``, ``HandDrift``; all zero = off):
  - aim_std: OUR VALUE (recommended 0.03 rad, about 1.7 deg): position/orientation matching of
    the hand with a VR controller lies at a few degrees (no single sourced number for a
    headset view of a robot-mounted camera); the Vive's own orientation noise is far below it.
  - tremor_std: physiological tremor is sub-millimetre at the fingertip (Elble & Koller 1990,
    as the operator's ``tremor_amplitude``); 1e-4 m at a ~0.1 m hand lever is ~1e-3 rad: OUR VALUE
    (recommended 0.002 rad, the tremor plus slow wrist wander).
  - tremor_time: OUR VALUE (0.1 s; physiological tremor is 8-12 Hz, the wander slower).
  - drift_std / drift_time: OUR VALUE (recommended 0.003 m, 2 s): a hand held still in the air
    drifts by millimetres over seconds; paper 000 prints no number for the left hand's motion.

What is not modelled: the operator does not correct the orientation from what they see (the
aiming error stays for the trial); the left hand's drift is followed by the right hand at once
(the operator perceives the peg relative to the slot: ``jaxtele.sim.trial`` feeds the operator the
peg's position in the drifting slot's frame and adds the drift to its command).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

__all__ = [
    "WristNoise",
    "HandDrift",
    "wrist_track",
    "hand_drift_track",
    "rotvec_quat",
    "rotate_quat",
    "quat_mat",
    "ou_track",
]


class WristNoise(NamedTuple):
    """aim_std [rad], tremor_std [rad], tremor_time [s] (see the module docstring)."""

    aim_std: float = 0.0
    tremor_std: float = 0.0
    tremor_time: float = 0.1


class HandDrift(NamedTuple):
    """drift_std [m] per axis, drift_time [s] (see the module docstring)."""

    drift_std: float = 0.0
    drift_time: float = 2.0


def ou_track(
    key: ArrayLike,
    n_steps: int,
    dim: int,
    std: ArrayLike,
    time_constant: ArrayLike,
    dt: ArrayLike,
    *,
    stationary_start: bool = True,
) -> jax.Array:
    """(n_steps, dim) Ornstein-Uhlenbeck samples x_{k+1} = r x_k + sqrt(1 - r^2) std e_k, r =
    exp(-dt / time_constant): stationary sd ``std``; x_0 ~ N(0, std^2) or 0."""
    dtype = jnp.result_type(float)
    r = jnp.exp(-jnp.asarray(dt, dtype) / jnp.asarray(time_constant, dtype))
    e = jax.random.normal(key, (n_steps, dim), dtype)
    x0 = e[0] * std if stationary_start else jnp.zeros((dim,), dtype)

    def step(x, ek):
        x = r * x + jnp.sqrt(1.0 - r * r) * std * ek
        return x, x

    _, xs = jax.lax.scan(step, x0, e[1:])
    return jnp.concatenate([x0[None], xs])


def wrist_track(key: ArrayLike, noise: WristNoise, n_steps: int, dt: ArrayLike, axis: ArrayLike) -> jax.Array:
    """(n_steps, 3) world-frame rotation vectors [rad]: the per-trial tilt perpendicular to ``axis``
    (3,) (unit) plus the tremor track (see the module docstring)."""
    k_aim, k_tremor = jax.random.split(key)
    axis = jnp.asarray(axis, jnp.result_type(float))
    tilt = jax.random.normal(k_aim, (3,), axis.dtype) * noise.aim_std
    tilt = tilt - (tilt @ axis) * axis  # a tilt of the peg's axis, not a roll about it
    tremor = ou_track(k_tremor, n_steps, 3, noise.tremor_std, noise.tremor_time, dt)
    return tilt[None] + tremor


def hand_drift_track(key: ArrayLike, drift: HandDrift, n_steps: int, dt: ArrayLike) -> jax.Array:
    """(n_steps, 3) displacements [m] of the other hand from its start (zero at step 0)."""
    return ou_track(key, n_steps, 3, drift.drift_std, drift.drift_time, dt, stationary_start=False)


def rotvec_quat(v: jax.Array) -> jax.Array:
    """(4,) unit quaternion (w, x, y, z) of a rotation vector v (3,) [rad]; smooth at 0."""
    th2 = v @ v
    th = jnp.sqrt(th2 + jnp.finfo(v.dtype).tiny)
    half = 0.5 * th
    # sin(th/2)/th by its series near 0, where the division is ill-conditioned
    s = jnp.where(th2 < 1e-8, 0.5 - th2 / 48.0, jnp.sin(half) / th)
    return jnp.concatenate([jnp.cos(half)[None], s * v])


def rotate_quat(q: jax.Array, v: jax.Array) -> jax.Array:
    """(4,): the orientation q (4,) turned by the world-frame rotation vector v (3,): exp(v) * q."""
    a = rotvec_quat(v.astype(q.dtype))
    aw, av, bw, bv = a[0], a[1:], q[0], q[1:]
    return jnp.concatenate([jnp.array([aw * bw - av @ bv]), aw * bv + bw * av + jnp.cross(av, bv)])


def quat_mat(q: ArrayLike) -> jax.Array:
    """(3, 3) rotation matrix of a unit quaternion q (4,) (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )
