"""Simulated operators: goal-directed human reaching seen through an input device.

Pure JAX in the optax pattern, no MuJoCo. ``op = human(max_delay_steps)`` builds an
``Operator(init, update)``:

    state = op.init(key, params, device, start (3,), goals (G, 3), goal_index (), dt)
    state, command (3,) = op.update(state, OperatorObservation(time (), ee_position (3,)))

``command`` is the end-effector target position in the robot base frame as output by the input
device; the simulator passes the robot's end-effector position at each control step and the trial
clock starts at time 0 when ``init`` is called. ``update`` must be called once per control step
``dt`` (the delay buffer counts calls). ``params`` (``OperatorParams``) and ``device``
(``DeviceParams``) are NamedTuples of floats, so sweeps vmap over them and ``jax.grad`` flows to the
continuous ones (durations, gains, amplitudes, noise scales; not to probabilities or to the delay,
which enters as a whole number of steps). Every per-trial random quantity is drawn in ``init``
from its own split of ``key``, so two parameter settings run with the same key share their random
numbers (common random numbers for sweeps); per-step draws come from a key carried in the state.

The model, per trial
--------------------
1. Plan (feedforward). A minimum-jerk movement (Flash & Hogan 1985) from ``start`` to the aimed
   point goal + bias, starting after the reaction time, duration from Fitts' law
   ``T = speed * (fitts_a + fitts_b * log2(1 + D / target_width))`` with the per-trial speed factor
   ``speed = exp(speed_cv * z)``. The path bends through a mid-path via point: the lateral offset
   ``v`` (the part of a N(0, via_std^2 I) draw perpendicular to the movement) enters as
   ``v * 64 tau^3 (1 - tau)^3``, which is zero with zero velocity and acceleration at both ends and
   equals ``v`` at tau = 1/2 (a one-polynomial stand-in for Flash & Hogan's piecewise via-point
   solution). Trained-operator habit: with ``singular_radius > 0`` the via point is pushed so the
   path's midpoint stays at least that far from the vertical axis through the frame origin (the
   arm's base), the shoulder-singularity region of UR-type arms. Segments are quintics (degree 6
   with the via term) in normalised time, so a replan starts from the current position, velocity
   and acceleration and the command stays C2.
2. Visual correction (feedback). The operator sees the end effector ``L = round((delay +
   reaction_time) / dt)`` steps late (a ring buffer of ``max_delay_steps + 1`` past observations).
   They compare what they see with what they expected to see at that moment (their intended command
   of then, an internal forward model, Miall et al. 1993), and move a correction ``u`` toward the
   discrepancy: ``u += (1 - exp(-correction_gain dt)) * M (D - u)`` with
   ``D = expected(t - L) - seen(t - L)``. Because ``D`` counts the corrections already in flight,
   the loop converges whatever the delay when the robot follows the command, and a bias, a device
   offset or an assistance toward another goal is worked off (``u`` converges to the opposite of
   the bias/offset, and to alpha / (1 - alpha) (goal - assist) for a constant blend
   (1 - alpha) command + alpha assist). Two-component
   aiming (Woodworth 1899; Elliott et al. 2001): while the seen part of the plan is still moving,
   ``M`` projects out the component along the remaining planned path, so deviations across the
   path are corrected online but being ahead of or behind the plan is not (helpful assistance is
   accepted, a lagging robot is not "pushed"); once the seen plan has ended ``M = I`` and the full
   error to the goal is corrected. ``|u|`` is capped at ``max_correction``.
3. Tremor: ``tremor_amplitude * sin(2 pi tremor_frequency t + phase)`` per axis, random phases.
4. Intention change: with probability ``change_prob`` the operator switches, at a uniform time in
   [change_window_start, change_window_end] of the nominal first movement's duration (after the
   reaction time), to a uniformly drawn other goal, and replans from the current command (new
   duration from Fitts' law, new via point, new bias). ``true_goal(state)`` gives the goal the
   operator intends now.
5. Bump and wait (paper 003, Ferrell 1965, Sheridan 1993): when ``delay > bump_threshold`` the
   continuous correction is off and the operator moves in bumps: a minimum-jerk move of
   ``bump_fraction`` of the seen remaining distance ``goal - seen`` (no via point; the first bump
   toward a goal carries ``bump_fraction * bias``), then a wait of ``delay + reaction_time`` (in
   steps, L) during which the command does not move, then the next bump from what they see.
   Bumps shorter than ``bump_min`` are not made (the operator is satisfied and looks again after
   another wait).
6. Device: the intended command ``hand = plan + u + tremor + motor`` is sampled at ``sample_rate``
   (zero-order hold in between), with a constant per-trial calibration offset (N(0, offset_std^2)
   per axis) and white noise (``noise_std`` per axis); dropouts are bursts (a two-state Markov
   chain per device sample) in which the last valid output is repeated, as skeleton trackers do:
   ``dropout_prob`` is the long-run fraction of lost samples and ``dropout_duration`` the mean
   burst length in seconds (at least one sample; p_start is clipped to 1, which caps the fraction
   at m / (m + 1) for bursts of mean m samples). With ``vr_mapping`` the hand moves in the VR
   frame and the tracker's offset and noise are added there, then mapped by paper 000 eq 1-5
   (``jaxtele.methods.mapping.target_pose``, gain ``mapping_gamma``, left-right ``mirror``). The output
   reaches the robot ``device_latency`` later (a ring buffer of outputs).

Human-like stages (every one off by default, and then the trials are those of the
operator before them bit for bit; parameters and sources in ``OperatorParams``):
7. Perception. The operator sees through the task's display from an eye ``view_distance`` before
   the start along the viewing axis (``view_azimuth``, ``view_elevation``). What it sees of a
   point x is x plus ``perceived_offset``: distance along the axis from the eye scaled by
   ``depth_compression`` (HMDs: 0.73 on average) and an error with covariance R diag(lat^2, lat^2,
   depth^2) R^T in the viewing frame R (``view_frame``), drawn once per trial for the goals and the
   start and at every step for the end effector. It works in a believed frame anchored at the
   perceived start: the plan aims at the perceived goals and the correction compares its
   expectation with the perceived end effector, so what it cannot see (the goals' localisation
   error, amplified along the axis by 1 / depth_compression) stays as an end error.
8. Motor noise. The executed hand path carries a random walk with increments of per-axis variance
   (motor_noise_floor^2 + motor_noise_gain^2 |v|^2) dt, |v| the planned speed (signal-dependent
   noise with a floor), not known to the operator and worked off by the correction;
   ``calibrate_motor_noise`` sets the gain from Fitts' effective width.
9. Latency. The operator sees ``display_latency`` later on top of ``delay`` and
   ``reaction_time``; the robot receives the command ``device_latency`` later; the forward model
   compares with the command of the whole loop lag before. With ``fitts_lag_slope`` the plan slows
   with the lag (MacKenzie & Ware 1993: lag multiplies the index of difficulty).

10. Adaptation to the assistance (off by default: ``adaptation_rate = 0``). People do not
   correct a helping robot as hard as one that pulls them away: they relax their corrections while
   the assistance does what they want and stiffen them when it does not (co-contraction against an
   unhelpful or destabilising pull, Burdet et al. 2001, Nature 414; Franklin et al. 2003, J
   Neurophysiol 90; reliance that grows with the automation's seen reliability, Lee & See 2004,
   Human Factors 46). The correction gain is ``correction_gain * f`` with a factor f that follows
   ``adaptation_target`` at ``adaptation_rate``: the seen deviation of the robot from what the
   operator expected, d = seen - expected, judged by its cosine h with the direction from the seen
   end effector to the intended goal, weighted by w = |d| / (|d| + adaptation_deviation) (a deviation well below the
   scale is not noticed): f* = 1 + w ((adaptation_relaxed - 1) max(h, 0) + (adaptation_stiff - 1)
   max(-h, 0)), f <- f + (1 - exp(-adaptation_rate dt)) (f* - f).

``delay`` is the round-trip communication delay, all of it applied on the feedback path (the
robot receives the command at once); for a time-invariant robot this is the same loop as a split
delay, only the robot's trajectory is shifted in time. ``device_latency`` is on the output path,
``display_latency`` on the feedback path: the loop lag is their sum with ``delay`` and
``reaction_time``, and the delay buffer (``delay_steps``) grows with it.

Demonstrations: ``noise_free(params)`` (no tremor, no bias, no intention change, no delay, no motor
or perception noise, no compression or latency; speed and path variability kept) with
``ideal_device()``.

Validation: ``validate(params_or_device, dt=None, max_delay_steps=None)`` raises ValueError naming
the field, with the one range of each field in ``RANGES`` (the config schema reads it too,
``field_error``); the closed-loop code calls it at its Python boundary (``init``/``update`` never
check).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core.numerics import safe_norm
from jaxtele.core.static import static_dataclass
from jaxtele.methods import mapping
from jaxtele.sim.params import (
    OUR_VALUE_RANGES,
    RANGES,
    DeviceParams,
    OperatorParams,
    Range,
    depth_camera,
    field_error,
    ideal_device,
    vr_controller,
)

__all__ = [
    "OperatorParams",
    "DeviceParams",
    "OUR_VALUE_RANGES",
    "OperatorObservation",
    "OperatorState",
    "Operator",
    "human",
    "true_goal",
    "noise_free",
    "vr_controller",
    "depth_camera",
    "ideal_device",
    "validate",
    "minimum_jerk",
    "delay_steps",
    "RANGES",
    "Range",
    "field_error",
    "view_frame",
    "perception_noise",
    "perceived_offset",
    "adaptation_target",
    "adapt_to_assistance",
    "perceived_position",
    "motor_noise_increment",
    "calibrate_motor_noise",
    "VR_HEADSET",
    "FACING_ROBOT",
    "REALISTIC_TASKS",
    "realistic",
    "vr_arm_mapping",
    "vr_hand_position",
    "vr_device_sample",
    "plan_trial",
    "perceive",
    "change_intention",
    "bump_and_wait",
    "visual_correction",
    "tremor",
    "motor_noise",
    "device_output",
    "Human",
    "Segment",
    "MAX_DELAY_STEPS",
]


def noise_free(params: OperatorParams) -> OperatorParams:
    """The demonstrator: no tremor, no aiming bias, no intention change, no delay; no motor or
    perception noise, no depth compression, no display or device latency.

    Speed and via-point variability are kept: they are the natural variation that demonstrations
    for learning should show. Use it with ``ideal_device()``.
    """
    # x * 0 keeps each field's type and dtype (a Python float, an array, a tracer)
    zero = jax.tree.map(lambda x: x * 0, params)
    off = ("tremor_amplitude", "bias_std", "change_prob", "delay", "motor_noise_gain", "motor_noise_floor")
    off += ("perception_noise_lateral", "perception_noise_depth", "display_latency", "device_latency")
    return params._replace(**{f: getattr(zero, f) for f in off}, depth_compression=zero.depth_compression + 1.0)


class OperatorObservation(NamedTuple):
    """What the operator sees at a control step: time (), ee_position (3,) (robot base frame)."""

    time: jax.Array
    ee_position: jax.Array


class OperatorState(NamedTuple):
    """All fixed-shape; G goals, S = max_delay_steps + 1.

    Fields read by metrics: ``goal`` (the intended goal index now, see ``true_goal``), ``hand``
    (3,) (the intended command before the device, with the motor noise), ``seen`` (3,) (the
    delayed end-effector position the operator acted on at the last update, as perceived, in the
    operator's believed base-frame coordinates), ``dropped`` () (the last device sample was lost).
    """

    params: OperatorParams
    device: DeviceParams
    key: jax.Array
    step: jax.Array  # () int32, updates so far
    dt: jax.Array  # ()
    lag_steps: jax.Array  # () int32, L (feedback path)
    device_lag: jax.Array  # () int32, Ld (output path: device latency)
    bump_mode: jax.Array  # () bool
    start: jax.Array  # (3,) the end effector at the trial's start (p_0^r of the VR mapping)
    goals: jax.Array  # (G, 3)
    seen_goals: jax.Array  # (G, 3) the goals as the operator believes them (perception)
    view_axis: jax.Array  # (3,) viewing axis (unit)
    view_frame: jax.Array  # (3, 3) columns: across (horizontal), across (vertical), axis
    eye: jax.Array  # (3,)
    start_error: jax.Array  # (3,) perceived-minus-true start (the anchor of the believed frame)
    goal: jax.Array  # () int32
    change_pending: jax.Array  # () bool
    change_time: jax.Array  # ()
    change_goal: jax.Array  # () int32
    speed: jax.Array  # () duration factor
    bias: jax.Array  # (3,) aiming error of the current goal's primary movement
    bias_next: jax.Array  # (3,) aiming error after an intention change
    via_next: jax.Array  # (3,) raw via draw for the replanned movement
    coef: jax.Array  # (7, 6) current segment, polynomial in tau: columns 0:3 the intended
    # (internal-model) path, 3:6 the executed one (with the aiming error)
    seg_t0: jax.Array  # ()
    seg_T: jax.Array  # ()
    primary: jax.Array  # () bool, the next bump is the first toward this goal
    next_bump_time: jax.Array  # ()
    correction: jax.Array  # (3,) u
    expected_prev: jax.Array  # (3,) intended command of the previous step (what the robot should show)
    seen_buf: jax.Array  # (S, 3)
    expected_buf: jax.Array  # (S, 3)
    seen: jax.Array  # (3,)
    hand: jax.Array  # (3,)
    tremor_phase: jax.Array  # (3,)
    offset: jax.Array  # (3,)
    dropped: jax.Array  # () bool
    sample_index: jax.Array  # () float, index of the last device sample
    output: jax.Array  # (3,) last device output (before the device latency)
    motor: jax.Array  # (3,) accumulated motor noise of the hand
    output_buf: jax.Array  # (S, 3) past device outputs (device latency)
    gain_factor: jax.Array  # () the correction gain's factor (adaptation to the assistance)


class Operator(NamedTuple):
    """init(key, params, device, start (3,), goals (G, 3), goal_index (), dt) -> OperatorState;
    update(state, OperatorObservation) -> (state, command (3,))."""

    init: Callable
    update: Callable


def true_goal(state: OperatorState) -> jax.Array:
    """The goal index the operator intends now, () int32."""
    return state.goal


def minimum_jerk(tau: ArrayLike) -> jax.Array:
    """The minimum-jerk shape 10 tau^3 - 15 tau^4 + 6 tau^5 (Flash & Hogan 1985), tau in [0, 1]."""
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


# ---------------------------------------------------------------------------------------------
# segments: x(tau) = sum_k c_k tau^k, tau = clip((t - t0) / T, 0, 1), c: (7, 3)


def _quintic(p0, v0, a0, pf, T, via):
    """Minimum-jerk from (p0, v0, a0) (per second) to pf at rest in time T, plus the via bump
    via * 64 tau^3 (1 - tau)^3. All (C,); returns c (7, C)."""
    c1 = v0 * T
    c2 = 0.5 * a0 * T * T
    d = pf - p0
    c3 = 10.0 * d - 6.0 * c1 - 3.0 * c2 + 64.0 * via
    c4 = -15.0 * d + 8.0 * c1 + 3.0 * c2 - 192.0 * via
    c5 = 6.0 * d - 3.0 * c1 - c2 + 192.0 * via
    c6 = -64.0 * via
    return jnp.stack([p0, c1, c2, c3, c4, c5, c6])


def _tau(t, t0, T):
    return jnp.clip((t - t0) / T, 0.0, 1.0)


def _eval(c, t0, T, t):
    """Position, velocity, acceleration (C,) each of segment c (7, C) at time t."""
    tau = _tau(t, t0, T)
    # powers by products so that tau = 0 gives clean values and gradients (no 0 ** 0)
    pw = [jnp.ones_like(tau)]
    for _ in range(6):
        pw.append(pw[-1] * tau)
    pw = jnp.stack(pw)  # (7,)
    k = jnp.arange(7, dtype=c.dtype)
    pos = pw @ c
    vel = (pw[:6] * k[1:]) @ c[1:] / T
    acc = (pw[:5] * k[2:] * k[1:6]) @ c[2:] / (T * T)
    return pos, vel, acc


def _end(c):
    return jnp.sum(c, axis=0)


def _unit(v, fallback):
    n = safe_norm(v)
    return jnp.where(n > 1e-9, v / jnp.where(n > 1e-9, n, 1.0), fallback)


def _via(p0, pf, raw, radius):
    """The via offset (3,) of a movement p0 -> pf: the part of ``raw`` across the movement, then
    pushed so the midpoint is at least ``radius`` from the z axis (horizontal push)."""
    e1 = jnp.zeros_like(p0).at[0].set(1.0)
    u = _unit(pf - p0, e1)
    v = raw - jnp.dot(raw, u) * u
    mid = 0.5 * (p0 + pf) + v
    rho = safe_norm(mid[:2])
    across = jnp.stack([-u[1], u[0]])  # horizontal, across the movement
    away = _unit(mid[:2], _unit(across, e1[:2]))
    push = jnp.maximum(radius - rho, 0.0) * away
    return v + jnp.concatenate([push, jnp.zeros_like(p0[2:])])


def _duration(params, speed, distance, dt):
    ids = jnp.log2(1.0 + distance / jnp.maximum(params.target_width, 1e-9))
    lag = params.delay + params.device_latency + params.display_latency
    slope = params.fitts_b + params.fitts_lag_slope * lag  # MacKenzie & Ware 1993
    return jnp.maximum(speed * (params.fitts_a + slope * ids), dt)


def _clip_norm(u, max_norm):
    n = safe_norm(u)
    return u * jnp.minimum(1.0, max_norm / jnp.where(n > 0, n, 1.0))


def _select(cond, a, b):
    return jax.tree.map(lambda x, y: jnp.where(cond, x, y), a, b)


# ---------------------------------------------------------------------------------------------
# perception, motor noise and the VR mapping: the pieces of the stages below, public for tests


def view_frame(azimuth: ArrayLike, elevation: ArrayLike) -> jax.Array:
    """(3, 3) orthonormal, right-handed; columns: across the view (horizontal), across the view
    (vertical, up), the viewing axis (cos el cos az, cos el sin az, sin el), eye into the scene."""
    ca, sa = jnp.cos(azimuth), jnp.sin(azimuth)
    ce, se = jnp.cos(elevation), jnp.sin(elevation)
    zero = jnp.zeros_like(ca)
    return jnp.stack(
        [jnp.stack([-sa, ca, zero]), jnp.stack([-se * ca, -se * sa, ce]), jnp.stack([ce * ca, ce * sa, se])], axis=1
    )


def perception_noise(
    key: jax.Array, frame: jax.Array, lateral: ArrayLike, depth: ArrayLike, shape: tuple[int, ...] = ()
) -> jax.Array:
    """Perceived-position errors (*shape, 3) with covariance R diag(lateral^2, lateral^2, depth^2)
    R^T, R = frame (3, 3) (``view_frame``)."""
    return _perception_error(jax.random.normal(key, tuple(shape) + (3,), frame.dtype), frame, lateral, depth)


def _perception_error(z, frame, lateral, depth):
    return (z * jnp.stack([lateral, lateral, depth])) @ frame.T


def perceived_offset(
    x: ArrayLike, eye: ArrayLike, axis: ArrayLike, depth_compression: ArrayLike, noise: ArrayLike = 0.0
) -> jax.Array:
    """Perceived minus true position (..., 3) of points x (..., 3) seen from ``eye`` (3,) along the
    unit ``axis`` (3,): the distance along the axis from the eye scaled by depth_compression, plus
    noise (..., 3). Exactly zero when depth_compression = 1 and noise = 0."""
    along = jnp.sum((x - eye) * axis, axis=-1, keepdims=True)
    return (depth_compression - 1.0) * along * axis + noise


def perceived_position(
    x: ArrayLike, eye: ArrayLike, axis: ArrayLike, depth_compression: ArrayLike, noise: ArrayLike = 0.0
) -> jax.Array:
    """The perceived position of x (..., 3): x + ``perceived_offset``."""
    return x + perceived_offset(x, eye, axis, depth_compression, noise)


def motor_noise_increment(key: jax.Array, params: OperatorParams, speed: ArrayLike, dt: ArrayLike) -> jax.Array:
    """One step of the hand's motor-noise random walk (3,): sqrt(dt) sd z, z ~ N(0, I), with
    sd^2 = motor_noise_floor^2 + motor_noise_gain^2 speed^2: per axis variance sd^2 dt
    (signal-dependent noise plus a constant floor). speed: () the planned hand speed, m/s."""
    return _motor_step(jax.random.normal(key, (3,), jnp.result_type(dt, float)), params, speed, dt)


def _motor_step(z, params, speed, dt):
    var = params.motor_noise_floor**2 + (params.motor_noise_gain * speed) ** 2
    # sd = 0 exactly when off (the old trials), and no 0/0 in the gradient there
    sd = jnp.where(var > 0, jnp.sqrt(jnp.where(var > 0, var, 1.0)), 0.0)
    return jnp.sqrt(dt) * sd * z


def calibrate_motor_noise(params: OperatorParams, distance: float, target_width: float | None = None) -> float:
    """The signal-dependent coefficient ``motor_noise_gain`` for which the direct-mode endpoint
    spread of a primary movement of ``distance`` (m) matches Fitts' effective width: endpoint std
    W / 4.133 per axis (MacKenzie 1992: W_e = 4.133 SD), W = target_width (default
    params.target_width; give the task's real tolerance, e.g. twice a peg's radial clearance, and run
    the operator with target_width = W, since W also sets the planned movement time).

    Direct mode, open loop (no visual correction), at the end of the primary movement t = reaction
    time + T_s, T_s = s T the Fitts time T = fitts_a + (fitts_b + fitts_lag_slope lag) log2(1 + D / W)
    times the per-trial speed factor s = exp(speed_cv z): the endpoint variance per axis is

        bias_std^2 + floor^2 E[reaction_time + T_s] + gain^2 (10/7) D^2 E[1 / T_s]

    (the minimum-jerk speed profile has integral |v|^2 dt = (10/7) D^2 / T; E[T_s] = T e^(cv^2/2),
    E[1/T_s] = e^(cv^2/2) / T; the via point moves no endpoint), solved for gain. Motor sources
    only: perception noise and the device add their own scatter. Raises ValueError when bias_std and
    motor_noise_floor alone already exceed W / 4.133. Returns a Python float (s^(1/2))."""
    validate(params)
    d = float(distance)
    if not np.isfinite(d) or d <= 0:
        raise ValueError(f"distance: expected a finite number > 0, got {distance!r}")
    w = float(params.target_width if target_width is None else target_width)
    if not np.isfinite(w) or w <= 0:
        raise ValueError(f"target_width: expected a finite number > 0, got {target_width!r}")
    f = {k: float(np.asarray(getattr(params, k))) for k in params._fields}
    lag = f["delay"] + f["device_latency"] + f["display_latency"]
    T = f["fitts_a"] + (f["fitts_b"] + f["fitts_lag_slope"] * lag) * np.log2(1.0 + d / w)
    m = np.exp(0.5 * f["speed_cv"] ** 2)
    sd = w / 4.133
    rest = sd**2 - f["bias_std"] ** 2 - f["motor_noise_floor"] ** 2 * (f["reaction_time"] + T * m)
    if rest <= 0:
        raise ValueError(
            f"calibrate_motor_noise: bias_std and motor_noise_floor alone give an endpoint std of "
            f"{np.sqrt(sd**2 - rest):.4g} m >= W / 4.133 = {sd:.4g} m"
        )
    return float(np.sqrt(rest * T / (10.0 / 7.0 * d * d * m)))


VR_HEADSET = {
    "view_azimuth": 0.0,
    "view_elevation": -0.5,
    "view_distance": 0.8,
    "depth_compression": 0.73,
    "display_latency": 0.1,
    "device_latency": 0.03,
    "bias_std": 0.0,
    "motor_noise_floor": 1e-3,
}
"""Paper 000's VR set-up (Vive controller, headset showing the robot-mounted Kinect's video, Fig. 2a):
the view forward and down on the table (elevation, distance: OUR VALUES), Renner et al. 2013's mean
HMD depth compression 0.73, Kinect-video-to-headset lag 0.1 s and Vive-to-robot lag 0.03 s (OUR
VALUES), no separate aiming bias (the endpoint scatter is the calibrated motor noise), a motor-noise
floor of 1 mm/sqrt(s) (OUR VALUE). With ``vr_mapping = 1`` on the device."""

FACING_ROBOT = {
    "view_azimuth": math.pi,
    "view_elevation": -0.2,
    "view_distance": 2.0,
    "depth_compression": 1.0,
    "display_latency": 0.0,
    "device_latency": 0.1,
    "bias_std": 0.0,
    "motor_noise_floor": 1e-3,
    "perception_noise_lateral": 0.01,
    "perception_noise_depth": 0.03,
}
"""Paper 001's set-up (Sec. IV: the operator stands facing the robot and sees it and the goals, a
Kinect in front): view along -x, about 2 m away (OUR VALUE), a direct view (no compression, no
display lag), the skeleton pipeline's latency 0.1 s at 30 fps (OUR VALUE), perceived-position
errors of 1 cm across / 3 cm along the view at 2 m (OUR VALUES, small beside the 0.13 m ball)."""

REALISTIC_TASKS = {
    # task: (set-up, W = the task's real tolerance [m], mean start-to-goal distance D [m], perception
    # (lateral, depth) [m] or None: the set-up's)
    "reach": (VR_HEADSET, 0.06, 0.289, (0.001, 0.002)),
    "peg_in_hole": (VR_HEADSET, 0.008, 0.246, (0.001, 0.002)),
    "pointing": (FACING_ROBOT, 0.26, 0.95, None),
}
"""The realistic operator per task (values and sources in
experiments/results/operator_calibration.md): W is twice the success radius (reach, 3 cm), twice
the peg's radial clearance (4 mm) or the goal ball's diameter (pointing, 0.13 m); D the tasks' mean
distance (pointing: paper 001's goals, 0.92-0.97 m from the neutral pose); the headset's
perception noise 1 mm across / 2 mm along the view (OUR VALUES, checked against the direct-mode
constraint of the calibration: a direct-mode operator still inserts the peg)."""


def realistic(task: str) -> tuple[dict, dict]:
    """The realistic operator of ``task`` ("reach", "peg_in_hole", "pointing"; ``REALISTIC_TASKS``):
    (OperatorParams field overrides, DeviceParams field overrides), dicts of Python floats.
    ``target_width`` is the task's tolerance W and ``motor_noise_gain`` is solved by
    ``calibrate_motor_noise`` (Fitts' effective width W / 4.133 at the task's mean distance), never
    typed in. The device overrides turn paper 000's VR mapping on for the headset tasks."""
    if task not in REALISTIC_TASKS:
        raise ValueError(f"task: expected one of {sorted(REALISTIC_TASKS)}, got {task!r}")
    setup, width, distance, perception = REALISTIC_TASKS[task]
    over = dict(setup, target_width=width)
    if perception is not None:
        over.update(perception_noise_lateral=perception[0], perception_noise_depth=perception[1])
    over["motor_noise_gain"] = calibrate_motor_noise(OperatorParams(**over), distance, width)
    device = {"vr_mapping": 1.0} if setup is VR_HEADSET else {}
    return over, device


def vr_arm_mapping(device: DeviceParams, start: ArrayLike) -> mapping.ArmMapping:
    """The ``jaxtele.methods.mapping.ArmMapping`` of the device (paper 000 eq 3-5): p_0^r = start (3,),
    p_0^h = the VR origin, gamma = mapping_gamma, and R_r^b the identity, or with ``mirror`` the
    left-right reflection diag(1, -1, 1) (an operator facing the robot)."""
    start = jnp.asarray(start)
    start = start.astype(jnp.result_type(start, float))
    flip = jnp.stack([jnp.ones_like(device.mirror), 1.0 - 2.0 * device.mirror, jnp.ones_like(device.mirror)])
    return mapping.ArmMapping(
        R_robot_to_base=jnp.diag(flip).astype(start.dtype),
        p0_ee=start,
        p0_hand=jnp.zeros_like(start),
        gamma=jnp.asarray(device.mapping_gamma, start.dtype),
    )


def vr_hand_position(device: DeviceParams, start: ArrayLike, command: ArrayLike) -> jax.Array:
    """The hand position (3,) in the VR frame that the mapping takes to ``command`` (3,): the exact
    inverse of eq 3-4, the operator's model of the mapping."""
    arm = vr_arm_mapping(device, start)
    R = mapping.R_VR_TO_ROBOT.astype(arm.p0_ee.dtype)
    return arm.p0_hand + R.T @ (arm.R_robot_to_base @ (command - arm.p0_ee)) / arm.gamma


def vr_device_sample(device: DeviceParams, start: ArrayLike, command: ArrayLike, error_vr: ArrayLike) -> jax.Array:
    """What the robot receives (3,) when the operator's hand aims at ``command`` and the tracker
    adds ``error_vr`` (3,) (offset + noise, VR frame): ``jaxtele.methods.mapping.target_pose`` of the
    tracked hand."""
    arm = vr_arm_mapping(device, start)
    p_hand = vr_hand_position(device, start, command) + error_vr
    dtype = arm.p0_ee.dtype
    return mapping.target_pose(arm, p_hand.astype(dtype), jnp.eye(3, dtype=dtype))[0].astype(dtype)


# ---------------------------------------------------------------------------------------------

MAX_DELAY_STEPS = 32
"""The default delay-buffer size of ``human()``: 0.64 s at 50 Hz (delay + reaction time)."""


def plan_trial(
    key: jax.Array,
    params: OperatorParams,
    device: DeviceParams,
    start: ArrayLike,
    goals: ArrayLike,
    goal_index: ArrayLike,
    dt: ArrayLike,
    S: int,
) -> OperatorState:
    """Stage 0, per trial: every random draw of the trial and the first (feedforward) plan."""
    start = jnp.asarray(start)
    goals = jnp.asarray(goals)
    dtype = jnp.result_type(start, goals, 1.0)
    start = start.astype(dtype)
    goals = goals.astype(dtype)
    G = goals.shape[0]
    params = jax.tree.map(lambda x: jnp.asarray(x, dtype), params)
    device = jax.tree.map(lambda x: jnp.asarray(x, dtype), device)
    dt = jnp.asarray(dt, dtype)
    goal = jnp.asarray(goal_index, jnp.int32)
    (k_speed, k_via1, k_via2, k_bias1, k_bias2, k_phase, k_change, k_when, k_goal, k_offset, k_run) = jax.random.split(
        key, 11
    )
    n3 = lambda k: jax.random.normal(k, (3,), dtype)
    # the new stages' draws come from a key of their own, so the eleven above are those of before
    k_seen_goals, k_seen_start = jax.random.split(jax.random.fold_in(key, 11), 2)

    # perception: the goals in the operator's believed frame, anchored where it sees the start
    frame = view_frame(params.view_azimuth, params.view_elevation)
    axis = frame[:, 2]
    eye = start - params.view_distance * axis
    lat, dep = params.perception_noise_lateral, params.perception_noise_depth
    start_error = perceived_offset(
        start, eye, axis, params.depth_compression, perception_noise(k_seen_start, frame, lat, dep)
    )
    seen_goals = goals + (
        perceived_offset(
            goals, eye, axis, params.depth_compression, perception_noise(k_seen_goals, frame, lat, dep, (G,))
        )
        - start_error
    )

    speed = jnp.exp(params.speed_cv * jax.random.normal(k_speed, (), dtype))
    bias1 = params.bias_std * n3(k_bias1)
    bias2 = params.bias_std * n3(k_bias2)
    via2 = params.via_std * n3(k_via2)
    g = seen_goals[goal]
    rt = params.reaction_time
    T1 = _duration(params, speed, safe_norm(g - start), dt)
    via1 = _via(start, g, params.via_std * n3(k_via1), params.singular_radius)
    zero3 = jnp.zeros_like(start)
    zero6 = jnp.zeros((6,), dtype)
    start2 = jnp.concatenate([start, start])
    plan = _quintic(start2, zero6, zero6, jnp.concatenate([g, g + bias1]), T1, jnp.concatenate([via1, via1]))
    rest = _quintic(start2, zero6, zero6, start2, T1, zero6)

    lag = jnp.clip(jnp.round((params.delay + rt + params.display_latency) / dt), 0, S - 1).astype(jnp.int32)
    device_lag = jnp.clip(jnp.round(params.device_latency / dt), 0, S - 1 - lag).astype(jnp.int32)
    bump_mode = params.delay > params.bump_threshold

    changes = (jax.random.uniform(k_change, (), dtype) < params.change_prob) & (G > 1)
    frac = params.change_window_start + (params.change_window_end - params.change_window_start) * jax.random.uniform(
        k_when, (), dtype
    )
    change_goal = (goal + jax.random.randint(k_goal, (), 1, max(G, 2))) % G
    offset = device.offset_std * n3(k_offset)
    buf = jnp.broadcast_to(start, (S, 3))
    return OperatorState(
        params=params,
        device=device,
        key=k_run,
        step=jnp.zeros((), jnp.int32),
        dt=dt,
        lag_steps=lag,
        device_lag=device_lag,
        bump_mode=bump_mode,
        start=start,
        goals=goals,
        seen_goals=seen_goals,
        view_axis=axis,
        view_frame=frame,
        eye=eye,
        start_error=start_error,
        goal=goal,
        change_pending=changes,
        change_time=rt + frac * T1,
        change_goal=change_goal.astype(jnp.int32),
        speed=speed,
        bias=bias1,
        bias_next=bias2,
        via_next=via2,
        coef=jnp.where(bump_mode, rest, plan),
        seg_t0=rt,
        seg_T=T1,
        primary=jnp.array(True),
        next_bump_time=rt,
        correction=zero3,
        expected_prev=start,
        seen_buf=buf,
        expected_buf=buf,
        seen=start,
        hand=start,
        tremor_phase=2.0 * jnp.pi * jax.random.uniform(k_phase, (3,), dtype),
        offset=offset,
        dropped=jnp.array(False),
        sample_index=jnp.array(-1.0, dtype),
        output=start + offset,
        motor=zero3,
        output_buf=jnp.broadcast_to(start + offset, (S, 3)),
        gain_factor=jnp.ones((), dtype),
    )


class Segment(NamedTuple):
    """The current movement segment: coef (7, 6) (intended | executed path), t0 (), T ()."""

    coef: jax.Array
    t0: jax.Array
    T: jax.Array


def perceive(
    state: OperatorState, observation: OperatorObservation, S: int, z_see: jax.Array | None = None
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Stage 1: store the observation as perceived (depth compression about the eye and visual
    noise, in the frame anchored at the perceived start) with the command the robot was following
    when it was taken (the intended command device_lag steps before), and read the pair seen L
    steps ago. Returns (seen_buf, expected_buf, seen (3,), expected_then (3,))."""
    p = state.params
    ee = observation.ee_position
    noise = (
        0.0
        if z_see is None
        else _perception_error(z_see, state.view_frame, p.perception_noise_lateral, p.perception_noise_depth)
    )
    believed = ee + (perceived_offset(ee, state.eye, state.view_axis, p.depth_compression, noise) - state.start_error)
    i = state.step % S
    seen_buf = state.seen_buf.at[i].set(believed)
    expected_buf = state.expected_buf.at[i].set(state.expected_prev)
    j = (state.step - state.lag_steps) % S
    j_expected = (state.step - state.lag_steps - state.device_lag) % S
    return seen_buf, expected_buf, seen_buf[j], expected_buf[j_expected]


def change_intention(state: OperatorState, t: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, Segment]:
    """Stage 2: at the change time switch to the new goal with a new aiming error; outside bump
    mode replan at once from the current command. Returns (change, goal, bias, Segment)."""
    p = state.params
    change = state.change_pending & (t >= state.change_time)
    goal = jnp.where(change, state.change_goal, state.goal)
    bias = jnp.where(change, state.bias_next, state.bias)
    g = state.seen_goals[goal]
    x, v, a = _eval(state.coef, state.seg_t0, state.seg_T, t)  # (6,) intended | executed
    pi = x[:3]
    T_re = _duration(p, state.speed, safe_norm(g - pi), state.dt)
    via_re = _via(pi, g, state.via_next, p.singular_radius)
    seg = Segment(state.coef, state.seg_t0, state.seg_T)
    replanned = Segment(
        _quintic(x, v, a, jnp.concatenate([g, g + bias]), T_re, jnp.concatenate([via_re, via_re])), t, T_re
    )
    return change, goal, bias, _select(change & ~state.bump_mode, replanned, seg)


def bump_and_wait(
    state: OperatorState,
    t: jax.Array,
    seg: Segment,
    change: jax.Array,
    goal: jax.Array,
    bias: jax.Array,
    seen: jax.Array,
) -> tuple[Segment, jax.Array, jax.Array]:
    """Stage 3 (bump mode only): decide a bump from what is seen, then wait until its end can be
    seen. Returns (Segment, next_bump_time, primary)."""
    p = state.params
    g = state.seen_goals[goal]
    x, v, a = _eval(state.coef, state.seg_t0, state.seg_T, t)
    primary = state.primary | change
    due = state.bump_mode & (t >= state.next_bump_time)
    remaining = g - seen
    dist = safe_norm(remaining)
    make = due & (dist >= p.bump_min)
    T_b = _duration(p, state.speed, p.bump_fraction * dist, state.dt)
    step_vec = p.bump_fraction * remaining
    aim_err = jnp.where(primary, p.bump_fraction, 0.0) * bias
    bump = Segment(
        _quintic(x, v, a, x + jnp.concatenate([step_vec, step_vec + aim_err]), T_b, jnp.zeros_like(x)), t, T_b
    )
    seg = _select(make, bump, seg)
    wait = (state.lag_steps + state.device_lag).astype(t.dtype) * state.dt
    next_bump_time = jnp.where(due, t + jnp.where(make, T_b, 0.0) + wait, state.next_bump_time)
    return seg, next_bump_time, primary & ~make


def adaptation_target(
    seen: ArrayLike, expected: ArrayLike, goal: ArrayLike, relaxed: ArrayLike, stiff: ArrayLike, deviation: ArrayLike
) -> jax.Array:
    """The correction gain's target factor f* (model item 10): seen (3,), expected (3,) the
    end effector seen and what the operator expected to see then, goal (3,) the intended goal as
    believed; relaxed, stiff, deviation: the ``adaptation_*`` parameters. Returns f* ()."""
    d = seen - expected
    size = safe_norm(d)
    # judged against the way still to go from where the robot is seen: a lead toward the goal
    # relaxes, a pull aside, back or past the goal stiffens
    h = jnp.dot(d, _unit(goal - seen, jnp.zeros_like(d))) / jnp.maximum(size, 1e-12)
    w = size / (size + deviation)
    return 1.0 + w * ((relaxed - 1.0) * jnp.maximum(h, 0.0) + (stiff - 1.0) * jnp.maximum(-h, 0.0))


def adapt_to_assistance(state: OperatorState, goal: jax.Array, seen: jax.Array, expected_then: jax.Array) -> jax.Array:
    """Stage 3b: the correction gain's factor one step on toward ``adaptation_target`` (stays 1
    with adaptation_rate 0). Returns the factor ()."""
    p = state.params
    target = adaptation_target(
        seen, expected_then, state.seen_goals[goal], p.adaptation_relaxed, p.adaptation_stiff, p.adaptation_deviation
    )
    return state.gain_factor + (1.0 - jnp.exp(-p.adaptation_rate * state.dt)) * (target - state.gain_factor)


def visual_correction(
    state: OperatorState,
    t: jax.Array,
    seg: Segment,
    seen: jax.Array,
    expected_then: jax.Array,
    gain_factor: ArrayLike = 1.0,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Stage 4: move the correction u toward the seen discrepancy, across the path while the seen
    plan moves, fully once it has ended (off in bump mode), at the rate correction_gain *
    gain_factor. Returns (u (3,), intended (3,), executed (3,)) positions of the plan now."""
    p = state.params
    x, _, _ = _eval(seg.coef, seg.t0, seg.T, t)
    pi, pm = x[:3], x[3:]
    t_seen = t - (state.lag_steps + state.device_lag).astype(t.dtype) * state.dt
    p_seen_plan = _eval(seg.coef, seg.t0, seg.T, t_seen)[0][:3]
    to_end = _end(seg.coef)[:3] - p_seen_plan
    moving = (_tau(t_seen, seg.t0, seg.T) < 1.0) & (safe_norm(to_end) > 1e-9)
    d_hat = _unit(to_end, jnp.zeros_like(pi))
    u = state.correction
    err = (expected_then - seen) - u
    err = err - jnp.where(moving, jnp.dot(err, d_hat), 0.0) * d_hat
    gain = jnp.where(state.bump_mode, 0.0, 1.0 - jnp.exp(-p.correction_gain * gain_factor * state.dt))
    return _clip_norm(u + gain * err, p.max_correction), pi, pm


def tremor(state: OperatorState, t: jax.Array) -> jax.Array:
    """Stage 5: physiological tremor (3,), a sinusoid per axis with random phases."""
    p = state.params
    return p.tremor_amplitude * jnp.sin(2.0 * jnp.pi * p.tremor_frequency * t + state.tremor_phase)


def motor_noise(state: OperatorState, t: jax.Array, seg: Segment, z_motor: jax.Array) -> jax.Array:
    """Stage 5b: the hand's motor noise (3,), a random walk with signal-dependent increments
    (``motor_noise_increment`` at the speed of the executed plan now, z_motor (3,) its standard
    normal draw) the operator does not know of."""
    v = _eval(seg.coef, seg.t0, seg.T, t)[1][3:]
    return state.motor + _motor_step(z_motor, state.params, safe_norm(v), state.dt)


def device_output(
    state: OperatorState,
    hand: jax.Array,
    t: jax.Array,
    k_noise: jax.Array,
    k_drop: jax.Array,
    S: int = MAX_DELAY_STEPS + 1,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """Stage 6, the input device: sample-and-hold at its rate, offset and noise (in the VR frame
    through the mapping of paper 000 eq 1-5 when ``vr_mapping``), bursty dropouts that repeat the
    last output, then the device latency. Returns (output (3,) before the latency, dropped (),
    sample_index (), output_buf (S, 3), command (3,) what the robot receives now)."""
    dev = state.device
    rate = dev.sample_rate
    has_rate = rate > 0
    safe_rate = jnp.where(has_rate, rate, 1.0)
    idx = jnp.where(has_rate, jnp.floor(t * safe_rate + 1e-6), state.sample_index + 1.0)
    new = idx > state.sample_index
    period = jnp.where(has_rate, 1.0 / safe_rate, state.dt)
    m = jnp.maximum(dev.dropout_duration / period, 1.0)
    q = jnp.clip(dev.dropout_prob, 0.0, 1.0 - 1e-6)
    p_end = 1.0 / m
    p_start = jnp.minimum(q / ((1.0 - q) * m), 1.0)
    r = jax.random.uniform(k_drop, (), t.dtype)
    dropped = jnp.where(new, jnp.where(state.dropped, r >= p_end, r < p_start), state.dropped)
    noise = dev.noise_std * jax.random.normal(k_noise, (3,), t.dtype)
    sample = hand + state.offset + noise
    sample = jnp.where(dev.vr_mapping > 0.5, vr_device_sample(dev, state.start, hand, state.offset + noise), sample)
    output = jnp.where(new & ~dropped, sample, state.output)
    output_buf = state.output_buf.at[state.step % S].set(output)
    command = output_buf[(state.step - state.device_lag) % S]
    return output, dropped, jnp.where(new, idx, state.sample_index), output_buf, command


@static_dataclass
class Human:
    """The simulated operator of the module docstring, as a chain of named stages:
    ``plan_trial`` (init), then per step ``perceive -> change_intention -> bump_and_wait ->
    adapt_to_assistance -> visual_correction -> tremor -> motor_noise -> device_output``.

    max_delay_steps: static size of the delay buffers; ``delay_steps(params, dt)`` =
      round((delay + reaction_time + display_latency) / dt) + round(device_latency / dt) must not
      exceed it (``validate`` checks; inside jit the lags are clipped to it). 10 s delay at 50 Hz
      needs 510. Hashed by value, so equal operators share compilations.
    """

    max_delay_steps: int = MAX_DELAY_STEPS

    def __post_init__(self):
        if (
            isinstance(self.max_delay_steps, bool)
            or not isinstance(self.max_delay_steps, (int, np.integer))
            or self.max_delay_steps < 1
        ):
            raise ValueError(f"max_delay_steps: expected an integer >= 1, got {self.max_delay_steps!r}")

    @property
    def buffer_size(self) -> int:
        return int(self.max_delay_steps) + 1

    def init(self, *trial: Any) -> OperatorState:
        """``plan_trial(key, params, device, start, goals, goal_index, dt)`` with this operator's buffer."""
        return plan_trial(*trial, self.buffer_size)

    def update(self, state: OperatorState, observation: OperatorObservation) -> tuple[OperatorState, jax.Array]:
        S = self.buffer_size
        t = jnp.asarray(observation.time, state.dt.dtype)
        key, k_noise, k_drop = jax.random.split(state.key, 3)
        # the new stages' per-step draws (perception, motor) in one call, apart from the three above
        z_see, z_motor = jax.random.normal(jax.random.fold_in(state.key, 3), (2, 3), t.dtype)
        seen_buf, expected_buf, seen, expected_then = perceive(state, observation, S, z_see)
        change, goal, bias, seg = change_intention(state, t)
        seg, next_bump_time, primary = bump_and_wait(state, t, seg, change, goal, bias, seen)
        gain_factor = adapt_to_assistance(state, goal, seen, expected_then)
        u, pi, pm = visual_correction(state, t, seg, seen, expected_then, gain_factor)
        motor = motor_noise(state, t, seg, z_motor)
        hand = pm + u + tremor(state, t) + motor
        output, dropped, sample_index, output_buf, command = device_output(state, hand, t, k_noise, k_drop, S)
        new_state = state._replace(
            key=key,
            step=state.step + 1,
            goal=goal,
            change_pending=state.change_pending & ~change,
            bias=bias,
            coef=seg.coef,
            seg_t0=seg.t0,
            seg_T=seg.T,
            primary=primary,
            next_bump_time=next_bump_time,
            correction=u,
            expected_prev=pi + u,
            seen_buf=seen_buf,
            expected_buf=expected_buf,
            seen=seen,
            hand=hand,
            dropped=dropped,
            sample_index=sample_index,
            output=output,
            motor=motor,
            output_buf=output_buf,
            gain_factor=gain_factor,
        )
        return new_state, command


def human(max_delay_steps: int = MAX_DELAY_STEPS) -> Human:
    """The simulated operator (``Human``): init(key, params, device, start, goals, goal_index, dt)
    and update(state, OperatorObservation) -> (state, command)."""
    return Human(max_delay_steps)


# ---------------------------------------------------------------------------------------------
# validation (Python boundary only)


def _field(obj, name):
    v = np.asarray(getattr(obj, name), dtype=float)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{type(obj).__name__}.{name}: expected finite values, got {v}")
    return v


def _checked(obj, name):
    msg = field_error(type(obj), name, getattr(obj, name))
    if msg:
        raise ValueError(f"{type(obj).__name__}.{name}: {msg}")
    return np.asarray(getattr(obj, name), dtype=float)


def delay_steps(params: OperatorParams, dt: float) -> int:
    """The delay buffer that ``params`` (OperatorParams, fields floats or arrays) need at control
    period dt: the largest round((delay + reaction_time + display_latency) / dt) +
    round(device_latency / dt) (the feedback lag plus the output lag)."""
    feedback = np.round(
        (_field(params, "delay") + _field(params, "reaction_time") + _field(params, "display_latency")) / float(dt)
    )
    return int(np.max(feedback + np.round(_field(params, "device_latency") / float(dt))))


def validate(
    params: OperatorParams | DeviceParams, *, dt: float | None = None, max_delay_steps: int | None = None
) -> OperatorParams | DeviceParams:
    """Check an ``OperatorParams`` or a ``DeviceParams``; raise ValueError naming the field.

    Each field against its range in ``RANGES`` (the one definition), plus change_window_start <=
    change_window_end. For OperatorParams, with ``dt`` and ``max_delay_steps`` also check that the
    delays (``delay_steps``) fit the buffer of ``human(max_delay_steps)``. Fields may be arrays
    (sweeps); every element is checked. Returns ``params`` unchanged.
    """
    if not isinstance(params, (OperatorParams, DeviceParams)):
        raise ValueError(f"params: expected OperatorParams or DeviceParams, got {type(params).__name__}")
    for name in type(params)._fields:
        _checked(params, name)
    if isinstance(params, DeviceParams):
        return params
    lo, hi = _field(params, "change_window_start"), _field(params, "change_window_end")
    if np.any(lo > hi):
        raise ValueError(f"OperatorParams.change_window_start: expected <= change_window_end, got {lo} > {hi}")
    if (dt is None) != (max_delay_steps is None):
        raise ValueError("validate: pass both dt and max_delay_steps to check the delay buffer, or neither")
    if dt is not None:
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt: expected a finite number > 0, got {dt!r}")
        n = delay_steps(params, dt)
        if n > max_delay_steps:
            raise ValueError(
                f"OperatorParams.delay: delay + reaction_time + display_latency + device_latency needs "
                f"{n} steps of dt = {dt}, more than max_delay_steps = {max_delay_steps}; build the "
                f"operator with human(max_delay_steps={n}) or more"
            )
    return params
