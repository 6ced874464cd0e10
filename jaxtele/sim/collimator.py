"""Paper 002's collimator task: a teleoperated WAM removes and replaces a protection cap, its
orientation assisted by state (SSC) or haptic (HSC) shared control. Pose commands, one closed loop.

The scene (``collimator.xml``, registered as ``robots.SCENES["collimator"]`` on the Barrett WAM of
``wam.xml``): the collimator at one of the locations P0 (training, demonstrations), P1, P2 (the
experiment: "by changing the location of the collimator, the movements required to remove the
cap change significantly"), its cap seated on two locking pins. Everything task-related is in the
collimator frame (the paper's task context: demonstrations are "projected in the collimator
frame"); ``SEAT`` is the cap's grasp point seated, ``g`` the grasp orientation (tool down).

The task (paper 002 Sec. IV-A: "moving towards it, grasping it, unlocking it using a 10 degree
clockwise rotation, and sliding it from the locking pins"; then replacing it) as kinematic
constraints on the slave, no contacts (as every jaxtele scene):
- grasp: succeeds when the tool centre point is within ``grasp_pos_tol`` of the cap's grasp point
  and its orientation within ``grasp_rot_tol`` of the cap's (geodesic angle); the cap then moves
  with the hand (its yaw = the hand's yaw minus the yaw offset at the grasp).
- on the pins (grasped, the cap less than ``pin_length`` above its seat, over the seat): the pins
  hold the cap's horizontal position at the seat; its yaw is held by the bayonet's stops to
  [-unlock_angle, 0] (locked at 0, unlocked at -10 deg, clockwise seen from above); it slides up
  only when unlocked (yaw within ``yaw_tol`` of -unlock_angle) and not tilted (tilt of the hand
  <= ``pin_tilt_tol``), otherwise it jams (no upward motion);
- replacing: lowered over the seat, the cap goes onto the pins only when its horizontal offset is
  within ``pin_xy_tol``, its tilt within ``pin_tilt_tol`` and its yaw within ``yaw_tol`` of the
  unlocked yaw (the pins must meet the slots), otherwise it rests on the pins' tops; seated, it is
  locked by turning it back to yaw 0 (within ``lock_tol``) and released.
The plant is "pose.kinematic" (``jaxtele.sim.plants.pose_kinematic_plant``), the kinematic plant
made pose-aware: position and orientation follow the slave's targets through the first-order lag of
``ControlParams.lag_time`` (the orientation on S^3: q <- Exp_q(gain Log_q(target))); the loop then
applies the constraints above. The MJX WAM is not in this loop (its IK with orientation exists in
``jaxtele.sim.control``; wiring it is left).

Phases (Sec. IV-D, the 0.08 m manipulation zone around the cap): GRASPING from entering the zone to
the grasp, REMOVAL from the grasp to leaving the zone with the cap, REPLACING from entering the zone
again to releasing the locked cap. They are latched events of the loop (``entered``, ``grasped``,
``removed``, ``reentered``, ``released``); ``jaxtele.sim.metrics`` derives ``phase_grasping``,
``phase_removal``, ``phase_replacing`` and success (= released) from them.

The operator (``PoseOperator`` parameters in ``PoseParams`` and the human-like stages of ``OperatorParams``)
controls position and orientation of the haptic interface (the master WAM's handle), stage by stage:
approach above the cap, descend, grasp, unlock (turn -10 deg), lift, carry the cap out to a park
point, hold it there (``park_time``), return above the seat, lower, lock (turn +10 deg), release.
Per stage a minimum-jerk movement (``operators.minimum_jerk``; Flash & Hogan 1985) in position and,
on S^3, in orientation, from the current plan to the perceived target, duration from Fitts' law
``speed * (fitts_a + fitts_b * log2(1 + max(D / target_width, theta / rot_width)))`` with the
per-trial speed factor exp(speed_cv z) and a via point (``via_std``) as ``operators.human``. The
stage ends when the plan has ended and what the operator sees has been still for ``settle_time``
(``park_time`` at the park point); then the operator acts (grasp, release) or moves on, judging
from what they see whether the step worked (lifted? seated?). A failed grasp, a jammed lift, a
cap that does not go onto the pins or a release refused because the cap is not locked make the
operator look again (a fresh perception draw) and retry: the failure counts are metrics.
- Perception (the operator's perception stage, per look): the target's position is seen with an error of
  covariance ``view_frame`` diag(lateral^2, lateral^2, depth^2) (``perception_noise_lateral`` /
  ``_depth`` and the view angles of OperatorParams), its orientation with an error rotation of
  ``tilt_std`` per horizontal axis and ``yaw_std`` about the vertical (collimator frame).
- Feedback (stage 2): the operator sees the slave L = round((delay + reaction_time +
  display_latency) / dt) steps late and, once a planned movement has ended, corrects
  u <- u + (1 - exp(-correction_gain dt)) (D - u) with D = expected(t - L) - seen(t - L) in position
  and the rotation vector from the seen to the expected orientation, where expected is their forward
  model of the slave (Miall et al. 1993; the command through the slave's known lag), as
  ``operators.visual_correction``; |u| <= max_correction / ``max_rot_correction``.
- Motor noise (stage 8): the position's random walk of ``operators.motor_noise_increment`` and an
  orientation random walk of ``rot_motor_noise`` rad/sqrt(s) per axis, worked off by the correction.
- Device (stage 6): the position gets ``DeviceParams.noise_std`` white noise (the master WAM's
  encoders: ``ideal`` by default in configs/collimator.toml).

Shared control of the orientation (``jaxtele.methods.shared_control``; the automation N_A = P(q | x) of the
GMM in the collimator frame at the slave's position, ``automation_in_frame``), by ``method``:
- MAN (0): the slave's target orientation is the interface's.
- HSC (1): the LQR torque of eq 13-14, u_A = -K [e; e_dot] with the gain of ``hsc_gain`` on the
  interface model of eq 9 (``interface_inertia``, ``interface_damping``) and R_H = diag(r_h), acts on
  the operator's hand. The hand holds the handle through the wrist's impedance: the interface
  orientation is the operator's intended one turned by a deflection delta with
  I delta'' = tau_world - k delta - c delta' (I = interface_inertia, k = ``wrist_stiffness``,
  c = interface_damping + ``wrist_damping``; integrated in ``hsc_substeps`` substeps). The slave
  follows the interface (HSC mixes at the interface). How the operator meets the force: their
  correction works against what the force moved, except for the fraction ``hsc_yield`` of the
  deflection that they accept: D_rot = command - seen + hsc_yield * delta (0: they resist and hold
  their own target, 1: they let the force place the handle). Fighting (Table III, question B):
  ``fight_work`` = sum max(0, -tau . omega) dt and ``fight_impulse`` = sum |tau| dt over the steps
  where the operator's intended rotation omega runs against the torque tau (body frame,
  ``shared_control.fighting``); ``assist_impulse`` = sum |tau| dt.
- SSC (2): the slave's target orientation is the product N_A N_H on S^3 with N_H = N(interface
  orientation, diag(sigma_h)) (eq 11-12, ``shared_control.ssc``); position is the operator's.
Outside the demonstrated region the variant Gaussian wins (``shared_control.add_variant``): HSC is
compliant there and SSC follows the operator.

Soft trials (``jaxtele tune collimator``; ``soft`` given): the loop runs as above (its decisions
stay hard), the derivatives of R_H and Sigma_H (``TUNED``) are kept, every other value's are cut, and
the success margin is replaced by a soft release at the surrogate time of ``soft_completion_time``
(``release_margin``). The surrogate: the operator's checked decisions (``DECISIONS``: grasp, lift,
seat, lock; each failure is retried) succeed with probability sigmoid(margin / temperature), the
margin of each in units of its tolerances (grasp: position and orientation within grasp_pos_tol /
grasp_rot_tol; lift: the best bayonet release of the attempt, yaw within yaw_tol of unlocked and
tilt within pin_tilt_tol; seat: the best fit onto the pins, offset / tilt / yaw; lock: the cap's yaw
within lock_tol), its sign forced to the loop's outcome; an earlier success moves every later event
with it, a failure of the last attempt costs ``RETRY_TIME``. RETRY_TIME 1.5 s: OUR VALUE, the
order of a retry in this loop (a fresh look, a small correction movement by Fitts' law and
settle_time). The stage timings (plan ends, the "it has stopped" counters) are not smoothed: they
stay integer step counts, so the soft objective is piecewise smooth, with small steps where a
parameter moves a decision by a step. Not differentiated either: the automation's dependence on
the slave's position (its GMR fixed point per step). The HSC gain is differentiated through its
eigendecomposition by divided differences (``shared_control.hsc_gain_isotropic(smooth=True)``:
eigh's own derivative is NaN at the variant's tied eigenvalues).

``alpha`` (recorded, ``mean_alpha`` in the metrics): how far the slave's orientation was moved from
the operator's intention toward the automation, |rv(intended -> slave target)| / |rv(intended ->
mu_A)| clipped to [0, 1] (0 for MAN).

Parameters of ``PoseParams`` (all OUR VALUES unless a source is named; the paper prints none of its
tolerances or its operators' skill):
  tilt_std 0.03 rad, yaw_std 0.03 rad: per-look error of the perceived cap orientation (about
    1.7 deg): the subjects saw the slave directly, partly occluded by the hand ("part of the scene
    is still occluded by the hand and arm of the slave").
  rot_motor_noise 0.01 rad/sqrt(s); max_rot_correction 0.5 rad; rot_width 0.1 rad (Fitts' width of
    a rotation, twice grasp_rot_tol's order).
  grasp_pos_tol 0.01 m, grasp_rot_tol 0.087 rad (5 deg): the BH8 hand closing on the cap's handle.
  pin_length 0.04 m, unlock_angle 10 deg: the pins' height in collimator.xml and the paper's
    "10 degree clockwise rotation"; pin_tilt_tol 0.07 rad (4 deg), pin_xy_tol 0.006 m,
    yaw_tol 0.035 rad (2 deg), lock_tol 0.035 rad: the cap's play on its pins.
  settle_time 0.3 s, still_speed 0.01 m/s, still_rate 0.05 rad/s: the operator's "it has stopped"
    (the seen motion over 0.1 s below both);
    park_time 1.0 s: the cap held out of the zone before it is put back.
  wrist_stiffness 1.0 N m/rad: passive wrist stiffness is of this order (Formica et al. 2012,
    J Neurophysiol 108, as we recall it: about 0.5-1.5 N m/rad; a grip on the handle stiffens it);
    wrist_damping 0.05 N m s/rad; interface_inertia 0.05 kg m^2 and interface_damping 0.5 N m s/rad:
    the master WAM's wrist with the haptic ball (no Barrett figure used); hsc_substeps 5.
  hsc_yield 0.5: the operator accepts half of the haptic deflection (no data; Table III's subjects
    report having to fight HSC, mean 0.55 on [-2, 2]).
  demo_std 0.01 rad: the demonstrator's per-demonstration orientation variability (kinesthetic
    teaching holds a tool's orientation to about a degree); it replaces tilt_std / yaw_std in the
    demonstrations, which are otherwise noise-free (``operators.noise_free``).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax
from jax.typing import ArrayLike

from jaxtele.core import _validate
from jaxtele.core import manifold as mf
from jaxtele.core.numerics import safe_norm
from jaxtele.core.tphsmm import Frames
from jaxtele.methods import shared_control as sc
from jaxtele.sim import metrics as sim_metrics
from jaxtele.sim import operators as ops
from jaxtele.sim import orientation, plants, robots, trial
from jaxtele.sim.closed_loop import ClosedLoop
from jaxtele.sim.tasks import Task, TaskSample

__all__ = [
    "PoseParams",
    "CollimatorRecord",
    "Geometry",
    "geometry",
    "LOCATIONS",
    "METHODS",
    "STAGES",
    "CHECKS",
    "RETRIES",
    "collimator",
    "collimator_loop",
    "to_frame",
    "yaw_tilt",
    "GRASP_QUAT",
    "frame_poses",
    "DECISIONS",
    "FAILURES",
    "TUNED",
    "TRACED_POSE",
    "MARGIN_FLOOR",
    "RETRY_TIME",
    "soft_completion_time",
    "release_margin",
]

LOCATIONS = ("P0", "P1", "P2")
METHODS = ("man", "hsc", "ssc")
STAGES = ("approach", "descend", "unlock", "lift", "park", "return", "lower", "lock", "done")
CONDITIONS = ("entered", "grasped", "removed", "reentered", "released")
DECISIONS = ("grasp", "lift", "seat", "lock")
"""The operator's checked decisions (stages descend, lift, lower, lock; their failures are retried)."""
FAILURES = ("grasp_failures", "lift_jams", "seat_jams", "lock_failures")
"""The metrics counting each decision's failures (in the order of ``DECISIONS``)."""
TUNED = (
    "arbiter.sigma_h_x",
    "arbiter.sigma_h_y",
    "arbiter.sigma_h_z",
    "arbiter.r_h_x",
    "arbiter.r_h_y",
    "arbiter.r_h_z",
)
"""The parameters a soft trial differentiates (R_H, Sigma_H); every other value is cut."""
TRACED_POSE = (
    "tilt_std",
    "yaw_std",
    "grasp_pos_tol",
    "grasp_rot_tol",
    "pin_tilt_tol",
    "pin_xy_tol",
    "yaw_tol",
    "lock_tol",
    "wrist_stiffness",
    "wrist_damping",
    "interface_inertia",
    "interface_damping",
    "hsc_yield",
)
"""The ``PoseParams`` fields the loop reads as traced parameters ``task.<field>`` where its values
hold them (a sweep or a sensitivity analysis over the values that are ours, one compilation); the
others fix step counts or targets, and the demonstrator's loop keeps the task's own."""
MARGIN_FLOOR = 1e-3
"""The smallest |margin| of a decision in soft trials (its sign is the loop's outcome)."""
RETRY_TIME = 1.5
"""s, the soft surrogate's cost of a failed last attempt (module docstring, OUR VALUE)."""
PHASES = (("grasping", "entered", "grasped"), ("removal", "grasped", "removed"), ("replacing", "reentered", "released"))
GRASP_QUAT = (0.0, 1.0, 0.0, 0.0)
"""g: the grasp orientation in the collimator frame (tool z down, tool x along the collimator's x)."""


class PoseParams(NamedTuple):
    """The orientation operator, the hand on the haptic interface and the task's tolerances (floats;
    units and values in the module docstring)."""

    tilt_std: float = 0.03
    yaw_std: float = 0.03
    rot_motor_noise: float = 0.01
    max_rot_correction: float = 0.5
    rot_width: float = 0.1
    grasp_pos_tol: float = 0.01
    grasp_rot_tol: float = 0.087
    pin_length: float = 0.04
    unlock_angle: float = math.radians(10.0)
    pin_tilt_tol: float = 0.07
    pin_xy_tol: float = 0.006
    yaw_tol: float = 0.035
    lock_tol: float = 0.035
    settle_time: float = 0.3
    still_speed: float = 0.01
    still_rate: float = 0.05
    park_time: float = 1.0
    wrist_stiffness: float = 1.0
    wrist_damping: float = 0.05
    interface_inertia: float = 0.05
    interface_damping: float = 0.5
    hsc_substeps: int = 5
    hsc_yield: float = 0.5
    demo_std: float = 0.01


class Geometry(NamedTuple):
    """Read from collimator.xml: seat (3,) the cap's grasp point seated, collimator frame; cap_radius
    (m); pin_top (m, collimator z of the pins' tops); locations {name: (pos (3,), yaw)}; home_pos (3,),
    home_quat (4,): the WAM's tool centre point at its home pose (world)."""

    seat: tuple
    cap_radius: float
    pin_top: float
    locations: dict
    home_pos: tuple
    home_quat: tuple


@functools.lru_cache(maxsize=1)
def geometry() -> Geometry:
    """The scene's geometry (see ``Geometry``), read once from the compiled model."""
    m = robots.load_mj_model("collimator")
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    col, cap = m.body("collimator").id, m.body("cap").id
    seat = d.xpos[cap] - d.xpos[col]  # the XML places both at P1, yaw 0
    radius = max(
        float(m.geom_size[g, 0])
        for g in range(m.ngeom)
        if m.geom_bodyid[g] == cap and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
    )
    pins = [g for g in range(m.ngeom) if m.geom_bodyid[g] == col and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER]
    pin_top = max(float(m.geom_pos[g, 2] + m.geom_size[g, 1]) for g in pins)
    locs = {}
    for name in LOCATIONS:
        s = m.site(name).id
        x = d.site_xmat[s].reshape(3, 3)[:, 0]
        locs[name] = (tuple(map(float, d.site_xpos[s])), float(math.atan2(x[1], x[0])))
    _, _, robot = robots.load_scene("collimator")
    arm = robot.arm("wam")
    return Geometry(tuple(map(float, seat)), radius, pin_top, locs, arm.home_pos, arm.home_quat)


# ----------------------------------------------------------------------------- rotations


def _rz(yaw):
    """(4,) rotation by yaw about z."""
    h = 0.5 * yaw
    z = jnp.zeros_like(h)
    return jnp.stack([jnp.cos(h), z, z, jnp.sin(h)])


def _rv(q_from, q_to):
    """(3,) world-frame rotation vector r with q_to = Exp(r) q_from (the shorter way)."""
    e = jnp.zeros_like(q_from).at[0].set(1.0)
    return 2.0 * mf.log(mf.S3, e, mf.quat_mul(q_to, mf.quat_conj(q_from)))


def _turn(q, r):
    """(4,) q turned by the world-frame rotation vector r (3,)."""
    return orientation.rotate_quat(q, r)


def _body_rate(q_prev, q, dt):
    """(3,) body-frame rotation rate from q_prev to q over dt."""
    e = jnp.zeros_like(q).at[0].set(1.0)
    return 2.0 * mf.log(mf.S3, e, mf.quat_mul(mf.quat_conj(q_prev), q)) / dt


def yaw_tilt(q_loc: jax.Array, g: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(yaw (), swing (4,), tilt (3,)) of an orientation q_loc (4,) in the collimator frame relative to
    g (4,): q_loc = swing Rz(yaw) g, swing a rotation about a horizontal axis; tilt its rotation
    vector (3,) (its length the tilt angle)."""
    d = mf.quat_mul(q_loc, mf.quat_conj(g))
    d = jnp.where(d[0] < 0, -d, d)
    yaw = 2.0 * jnp.arctan2(d[3], d[0])
    swing = mf.quat_mul(d, mf.quat_conj(_rz(yaw)))
    e = jnp.zeros_like(q_loc).at[0].set(1.0)
    return yaw, swing, 2.0 * mf.log(mf.S3, e, swing)


def to_frame(
    frame_pos: jax.Array, frame_quat: jax.Array, pos: jax.Array, quat: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(pos (3,), quat (4,)) of a world pose in the frame (frame_pos (3,), frame_quat (4,))."""
    R = orientation.quat_mat(frame_quat)
    return R.T @ (pos - frame_pos), mf.quat_mul(mf.quat_conj(frame_quat), quat)


def frame_poses(frame_pos: jax.Array, frame_quat: jax.Array, pos: jax.Array, quat: jax.Array) -> jax.Array:
    """(T, 7) poses [p, q] in the frame of world poses pos (T, 3), quat (T, 4) (w >= 0)."""
    p, q = jax.vmap(lambda a, b: to_frame(frame_pos, frame_quat, a, b))(pos, quat)
    q = jnp.where(q[:, :1] < 0, -q, q)
    return jnp.concatenate([p, q], axis=-1)


# ----------------------------------------------------------------------------- the task


def collimator(
    location: str = "P1",
    *,
    timeout: float = 30.0,
    location_jitter: float = 0.0,
    park: ArrayLike = (0.0, -0.15, 0.16),
    pose: PoseParams = PoseParams(),
    zone_radius: float = 0.08,
) -> Task:
    """The collimator task at ``location`` ("P0", "P1", "P2"; see the module docstring).

    timeout: s; location_jitter: m, uniform +- per horizontal axis on the collimator's position (0:
    the fixed locations of the paper); park: (3,) the park point relative to the seat, collimator
    frame (0.22 m from it: out of the 0.08 m zone); pose: PoseParams; zone_radius: m, the
    manipulation zone (paper 002 Sec. IV-D: 0.08 m). One goal (G = 1): the cap's grasp point, its
    task frame the collimator frame."""
    if location not in LOCATIONS:
        raise ValueError(f"location: expected one of {LOCATIONS}, got {location!r}")
    _validate.positive_float("timeout", timeout)
    _validate.positive_float("location_jitter", location_jitter, strict=False)
    _validate.positive_float("zone_radius", zone_radius)
    park = tuple(float(x) for x in _validate.array("park", np.asarray(park, float), (3,)))
    if not isinstance(pose, PoseParams):
        raise ValueError(f"pose: expected PoseParams, got {type(pose).__name__}")
    for name, v in zip(pose._fields, pose):
        if name == "hsc_substeps":
            _validate.positive_int("pose.hsc_substeps", v)
        elif name == "hsc_yield":
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"pose.hsc_yield: expected a value in [0, 1], got {v!r}")
        else:
            _validate.positive_float(
                f"pose.{name}",
                v,
                strict=name not in ("tilt_std", "yaw_std", "rot_motor_noise", "demo_std", "wrist_damping"),
            )
    geo = geometry()
    pos, yaw = geo.locations[location]
    params = {
        "location": location,
        "location_pos": pos,
        "location_yaw": yaw,
        "location_jitter": float(location_jitter),
        "park": park,
        "pose": tuple(int(v) if n == "hsc_substeps" else float(v) for n, v in zip(pose._fields, pose)),
        "zone_radius": float(zone_radius),
        "timeout": float(timeout),
    }
    seat = np.asarray(geo.seat)

    def sample(key) -> TaskSample:
        dtype = jnp.result_type(float)
        jit = jax.random.uniform(key, (2,), dtype, -1.0, 1.0) * location_jitter
        c_p = jnp.asarray(pos, dtype) + jnp.concatenate([jit, jnp.zeros((1,), dtype)])
        c_q = _rz(jnp.asarray(yaw, dtype))
        R = orientation.quat_mat(c_q)
        cap = c_p + R @ jnp.asarray(seat, dtype)
        home_p = jnp.asarray(geo.home_pos, dtype)
        home_q = jnp.asarray(geo.home_quat, dtype)
        return TaskSample(
            goals=cap[None],
            goal_frames=Frames(R[None, None], c_p[None, None]),
            goal_index=jnp.zeros((), jnp.int32),
            arm=jnp.zeros((), jnp.int32),
            ee_start=home_p[None],
            hold_pos=home_p[None],
            ee_quat=home_q[None],
            ee_rot=orientation.quat_mat(home_q)[None],
            gripper=jnp.zeros((1,), dtype),
            mocap_pos=jnp.stack([c_p, cap]),
            mocap_quat=jnp.stack([c_q, c_q]),
            extras={"frame_pos": c_p, "frame_quat": c_q},
        )

    def margins(sample, goal, ee, ee_rot):
        return {"in_zone": zone_radius - safe_norm(ee[0] - sample.goals[0])}

    return Task(
        name="collimator",
        scene="collimator",
        n_goals=1,
        n_frames=1,
        n_arms=1,
        timeout=float(timeout),
        success_condition="released",
        hold_time=0.0,
        phases=PHASES,
        condition_names=CONDITIONS,
        start_ik_iters=0,
        rot_weight=0.1,
        params=params,
        sample=sample,
        margins=margins,
    )


# ----------------------------------------------------------------------------- the loop


class _Plan(NamedTuple):
    p0: jax.Array
    q0: jax.Array
    p1: jax.Array
    q1: jax.Array
    t0: jax.Array
    T: jax.Array
    via: jax.Array


class _Operator(NamedTuple):
    """The operator: the stage they are at, their movement plan, their looks, corrections and
    motor noise, their forward model of the slave and what they saw and felt (ring buffers)."""

    stage: jax.Array  # () int32, an index into STAGES
    still: jax.Array  # () int32 steps the seen slave has been still after the plan
    plan: _Plan
    speed: jax.Array  # () the trial's speed factor exp(speed_cv z)
    e_p: jax.Array  # (3,) perception error of the target position (world)
    e_r: jax.Array  # (3,) perception error of the target orientation (collimator frame)
    u_p: jax.Array  # (3,) position correction
    u_r: jax.Array  # (3,) orientation correction (world rotation vector)
    m_p: jax.Array  # (3,) position motor-noise walk
    m_r: jax.Array  # (3,) orientation motor-noise walk
    fwd_p: jax.Array  # (3,) the operator's forward model of the slave: the command through the lag
    fwd_q: jax.Array  # (4,)
    buf_cmd_p: jax.Array  # (S, 3) ring buffers of the forward model's pose ...
    buf_cmd_q: jax.Array  # (S, 4)
    buf_seen_p: jax.Array  # (S, 3) ... of the slave's pose ...
    buf_seen_q: jax.Array  # (S, 4)
    buf_defl: jax.Array  # (S, 3) ... and of the haptic deflection
    cmd_q_prev: jax.Array  # (4,) the intended orientation at the previous step
    key: jax.Array


class _Hand(NamedTuple):
    """The hand on the haptic interface (HSC): its deflection by the assistance's torque."""

    defl: jax.Array  # (3,) haptic deflection of the hand (world rotation vector)
    defl_rate: jax.Array  # (3,)
    qs_prev: jax.Array  # (4,) interface orientation at the previous step


class _Cap(NamedTuple):
    grasped: jax.Array  # () bool
    cap_yaw: jax.Array  # () rad, the cap's yaw relative to its seat
    yaw_off: jax.Array  # () rad, hand yaw minus cap yaw at the grasp


class _Progress(NamedTuple):
    """The task's latched events and what the soft surrogate keeps of the current attempt."""

    events: jax.Array  # (len(CONDITIONS),) bool, latched
    grasp_tilt: jax.Array  # () rad, the hand's tilt at the grasp
    free_max: jax.Array  # () the best bayonet-release margin of the current lift attempt
    fits_max: jax.Array  # () the best pin-fit margin of the current lowering attempt


class _Carry(NamedTuple):
    plant: Any  # the pose plant's state ("pose.<physics>")
    cap: _Cap
    operator: _Operator
    hand: _Hand
    progress: _Progress


class CollimatorRecord(NamedTuple):
    """Per-step record of a collimator trial (T steps): trial, the ``jaxtele.sim.trial.TrialRecord``
    of the position loop's fields that ``jaxtele.sim.metrics`` reads (the slave's position, the
    operator's position command, alpha, the events as conditions; one goal, always "predicted");
    quat (T, 4) the slave's orientation, operator_quat (T, 4) the operator's intended orientation,
    interface_quat (T, 4) the interface's, torque (T, 3) the HSC torque on the hand (body frame,
    N m), omega (T, 3) the operator's intended rotation rate (body frame, rad/s), stage (T,) int32
    (``STAGES``), grasped (T,) bool; decision (T,) int32 the checked decision taken at the step (an
    index into ``DECISIONS``, -1 none), outcome (T,) bool its result, margin (T,) its margin in
    units of its tolerances (``soft_completion_time``); grasp_tilt (T,) the hand's tilt at the
    grasp so far (rad, 0 before it)."""

    trial: trial.TrialRecord
    quat: jax.Array
    operator_quat: jax.Array
    interface_quat: jax.Array
    torque: jax.Array
    omega: jax.Array
    stage: jax.Array
    grasped: jax.Array
    decision: jax.Array
    outcome: jax.Array
    margin: jax.Array
    grasp_tilt: jax.Array


class _Setting(NamedTuple):
    """One trial's constants: the operator's, the task's and the shared control's (``collimator_loop``)."""

    pp: PoseParams
    op: Any  # OperatorParams
    dev: Any  # DeviceParams
    dtype: Any
    dt: jax.Array
    gain: float  # the slave's lag per step, 1 - exp(-dt / lag_time)
    zone_radius: float
    c_p: jax.Array  # (3,) the collimator frame's position ...
    c_q: jax.Array  # (4,) ... and orientation (world)
    R_c: jax.Array  # (3, 3)
    seat_w: jax.Array  # (3,) the cap's grasp point seated (world)
    seat: tuple  # the same in the collimator frame
    cap_radius: float
    TP: jax.Array  # (len(STAGES), 3) the stages' target positions (collimator frame)
    TY: jax.Array  # (len(STAGES),) and yaws
    g: jax.Array  # (4,) GRASP_QUAT
    frame: jax.Array  # (3, 3) the operator's view frame
    L: jax.Array  # () int32 steps the operator sees late
    k_corr: jax.Array  # () the correction's gain per step
    settle: jax.Array  # () int32 steps of "it has stopped"
    park_steps: jax.Array  # () int32 steps held at the park point
    method: jax.Array  # () int32, an index into METHODS
    gmm: Any  # the task GMM (collimator frame, variant included)
    cov_h: jax.Array  # (3, 3) Sigma_H
    r_h: jax.Array  # (3,) R_H's diagonal
    A: jax.Array  # the interface model of eq 9, discrete
    B: jax.Array
    smooth: bool  # soft trials: the HSC gain's eigendecomposition differentiated safely


_S = ops.MAX_DELAY_STEPS + 1
_NO_MARGIN = -1e3  # "no margin seen in this attempt" (finite: its gradient stays 0, not NaN)
_STILL_WINDOW = 5  # steps over which the operator judges "it has stopped" (0.1 s at 50 Hz)
_STAGE = {name: i for i, name in enumerate(STAGES)}
_METHOD = {name: i for i, name in enumerate(METHODS)}
_RELEASED = CONDITIONS.index("released")
CHECKS = (("descend", "grasp"), ("lift", "lift"), ("lower", "seat"), ("lock", "lock"))
"""(stage, decision): the stages whose end the operator checks, in the order of ``DECISIONS``."""
RETRIES = (("lift", "unlock"), ("lower", "return"))
"""(stage, stage): where a failed check sends the operator back (a jammed lift turns again, a cap
that does not go onto the pins comes back above the seat); the other checks retry their stage."""


def _targets(geo_seat, park, unlock):
    """(len(STAGES), 3) target positions and (len(STAGES),) yaws of the stages, collimator frame."""
    seat = np.asarray(geo_seat)
    above = seat + np.array([0.0, 0.0, 0.06])
    out = seat + np.asarray(park)
    by_stage = {
        "approach": (above, 0.0),
        "descend": (seat, 0.0),
        "unlock": (seat, -unlock),
        "lift": (above, -unlock),
        "park": (out, -unlock),
        "return": (above, -unlock),
        "lower": (seat, -unlock),
        "lock": (seat, 0.0),
        "done": (seat, 0.0),
    }
    return np.stack([by_stage[n][0] for n in STAGES]), np.array([by_stage[n][1] for n in STAGES])


def _look(key, op, pp, frame, R_c, dtype):
    """A fresh look: (e_p (3,) world, e_r (3,) collimator frame)."""
    k1, k2 = jax.random.split(key)
    e_p = ops.perception_noise(k1, frame, op.perception_noise_lateral, op.perception_noise_depth)
    z = jax.random.normal(k2, (3,), dtype)
    e_r = z * jnp.stack([pp.tilt_std, pp.tilt_std, pp.yaw_std]).astype(dtype)
    return e_p.astype(dtype), e_r


def _plan_eval(plan: _Plan, t):
    tau = jnp.clip((t - plan.t0) / plan.T, 0.0, 1.0)
    s = ops.minimum_jerk(tau)
    p = plan.p0 + s * (plan.p1 - plan.p0) + plan.via * 64.0 * tau**3 * (1.0 - tau) ** 3
    q = _turn(plan.q0, s * _rv(plan.q0, plan.q1))
    return p, q, tau


def _new_plan(key, op, pp, speed, p_now, q_now, p1, q1, t, dtype):
    dist = safe_norm(p1 - p_now)
    ang = safe_norm(_rv(q_now, q1))
    ID = jnp.log2(1.0 + jnp.maximum(dist / op.target_width, ang / pp.rot_width))
    T = jnp.maximum(speed * (op.fitts_a + op.fitts_b * ID), 0.05)
    raw = jax.random.normal(key, (3,), dtype) * op.via_std
    axis = (p1 - p_now) / jnp.maximum(dist, 1e-9)
    via = jnp.where(dist > 1e-6, raw - (raw @ axis) * axis, 0.0)
    return _Plan(p_now, q_now, p1, q1, jnp.asarray(t, dtype), T, via)


def _constrain(pp, seat, cap_radius, c_p, c_q, grasped, yaw_off, cap_yaw, ee_old, ee_new, q_new):
    """The pins and the bayonet (module docstring) on the slave's next pose. Returns (ee, q, cap_yaw,
    (on_pins, free margin, entering, fit margin)): the margins, in units of each tolerance, of the
    cap's release from the pins' stops (> 0: it slides up) and of its fit onto the pins (> 0: it goes
    on), for the soft surrogate of the lift and seat decisions."""
    R = orientation.quat_mat(c_q)
    g = jnp.asarray(GRASP_QUAT, q_new.dtype)
    x_old = R.T @ (ee_old - c_p)
    x_new = R.T @ (ee_new - c_p)
    q_loc = mf.quat_mul(mf.quat_conj(c_q), q_new)
    yaw_h, swing, tilt_v = yaw_tilt(q_loc, g)
    tilt = safe_norm(tilt_v)
    seat = jnp.asarray(seat, ee_new.dtype)
    h_old = x_old[2] - seat[2]
    r_old = safe_norm(x_old[:2] - seat[:2])
    on_pins = grasped & (h_old < pp.pin_length - 1e-6) & (r_old < cap_radius)
    # on the pins: held at the seat, the stops on the yaw, a jam unless unlocked and straight
    yaw_pinned = jnp.clip(yaw_h - yaw_off, -pp.unlock_angle, 0.0)
    free = (yaw_pinned <= -pp.unlock_angle + pp.yaw_tol) & (tilt <= pp.pin_tilt_tol)
    z_pinned = jnp.maximum(jnp.where(free, x_new[2], jnp.minimum(x_new[2], x_old[2])), seat[2])
    x_a = jnp.stack([seat[0], seat[1], z_pinned])
    # coming down onto the pins: it fits, or rests on the pins' tops
    r_new = safe_norm(x_new[:2] - seat[:2])
    yaw_c = yaw_h - yaw_off
    entering = grasped & ~on_pins & (r_new < cap_radius) & (x_new[2] - seat[2] < pp.pin_length)
    fits = (r_new <= pp.pin_xy_tol) & (tilt <= pp.pin_tilt_tol) & (jnp.abs(yaw_c + pp.unlock_angle) <= pp.yaw_tol)
    x_b = jnp.where(
        fits, jnp.stack([seat[0], seat[1], x_new[2]]), jnp.stack([x_new[0], x_new[1], seat[2] + pp.pin_length])
    )
    x = jnp.where(on_pins, x_a, jnp.where(entering, x_b, x_new))
    yaw = jnp.where(on_pins, yaw_pinned + yaw_off, yaw_h)
    q_loc = mf.quat_mul(mf.quat_mul(swing, _rz(yaw)), g)
    cap_yaw = jnp.where(grasped, yaw - yaw_off, cap_yaw)
    m_free = jnp.minimum(
        (-pp.unlock_angle + pp.yaw_tol - yaw_pinned) / pp.yaw_tol, (pp.pin_tilt_tol - tilt) / pp.pin_tilt_tol
    )
    m_fits = jnp.minimum(
        jnp.minimum((pp.pin_xy_tol - r_new) / pp.pin_xy_tol, (pp.pin_tilt_tol - tilt) / pp.pin_tilt_tol),
        (pp.yaw_tol - jnp.abs(yaw_c + pp.unlock_angle)) / pp.yaw_tol,
    )
    return c_p + R @ x, mf.quat_mul(c_q, q_loc), cap_yaw, (on_pins, m_free, entering, m_fits)


def _grasp_ok(pp, seat_w, c_q, cap_yaw, ee, q):
    required = mf.quat_mul(c_q, mf.quat_mul(_rz(cap_yaw), jnp.asarray(GRASP_QUAT, q.dtype)))
    return (safe_norm(ee - seat_w) <= pp.grasp_pos_tol) & (safe_norm(_rv(q, required)) <= pp.grasp_rot_tol)


def _grasp_margin(pp, seat_w, c_q, cap_yaw, ee, q):
    """() the grasp's margin in units of its tolerances (> 0 exactly where ``_grasp_ok``)."""
    required = mf.quat_mul(c_q, mf.quat_mul(_rz(cap_yaw), jnp.asarray(GRASP_QUAT, q.dtype)))
    return jnp.minimum(
        (pp.grasp_pos_tol - safe_norm(ee - seat_w)) / pp.grasp_pos_tol,
        (pp.grasp_rot_tol - safe_norm(_rv(q, required))) / pp.grasp_rot_tol,
    )


def _stage_target(st: _Setting, stage, e_p, e_r):
    """(p (3,), q (4,)) the operator's perceived target of a stage (world), with the look's errors."""
    s = jnp.minimum(stage, len(STAGES) - 2)
    p = st.c_p + st.R_c @ st.TP[s] + e_p
    q = mf.quat_mul(st.c_q, mf.quat_mul(_rz(st.TY[s]), st.g))
    return p, _turn(q, st.R_c @ e_r)


def _zone_events(st: _Setting, events, ee, grasped):
    """(len(CONDITIONS),) bool: the phase events (CONDITIONS) latched at the slave's position ee (3,); the last
    (released) is the operator's decision, set by ``_decide``."""
    in_zone = safe_norm(ee - st.seat_w) < st.zone_radius
    ev = dict(zip(CONDITIONS, events))
    entered = ev["entered"] | in_zone
    grasped_ev = ev["grasped"] | grasped
    removed = ev["removed"] | (grasped_ev & grasped & ~in_zone)
    reentered = ev["reentered"] | (removed & in_zone)
    return jnp.stack([entered, grasped_ev, removed, reentered, ev["released"]])


def _view(st: _Setting, o: _Operator, k):
    """What the operator sees, L steps late: (seen position (3,), orientation (4,), its speed and
    rotation rate over the still window, the buffers' index of then)."""
    i_then = (k - st.L) % _S
    i_before = (k - st.L - _STILL_WINDOW) % _S
    seen_p, seen_q = o.buf_seen_p[i_then], o.buf_seen_q[i_then]
    moving = safe_norm(seen_p - o.buf_seen_p[i_before]) / (_STILL_WINDOW * st.dt)
    turning = safe_norm(_rv(o.buf_seen_q[i_before], seen_q)) / (_STILL_WINDOW * st.dt)
    return seen_p, seen_q, moving, turning, i_then


def _checks(st: _Setting, seen_p, cap: _Cap, ee, q):
    """{decision: () bool} what each checked step achieved, as the operator sees it (lift, seat)
    and as the task decides (grasp, lock)."""
    x_seen = st.R_c.T @ (seen_p - st.c_p)
    return {
        "grasp": _grasp_ok(st.pp, st.seat_w, st.c_q, cap.cap_yaw, ee, q),
        "lift": x_seen[2] >= st.seat[2] + st.pp.pin_length + 0.005,
        "seat": x_seen[2] <= st.seat[2] + 0.005,
        "lock": cap.cap_yaw >= -st.pp.lock_tol,
    }


def _at_checks(stage):
    """[() bool] the stage is each of CHECKS' stages."""
    return [stage == _STAGE[name] for name, _ in CHECKS]


class _Decision(NamedTuple):
    stage: jax.Array  # () int32 the stage after this step
    still: jax.Array  # () int32
    ready: jax.Array  # () bool the stage ended at this step
    success: jax.Array  # () bool its check passed (True for unchecked stages)
    check: jax.Array  # () int32 the stage's check (an index into DECISIONS, -1 none)
    failed: jax.Array  # () bool a check failed (the operator looks again and retries)
    grasp: jax.Array  # () bool the hand closes on the cap
    release: jax.Array  # () bool the hand lets go of the locked cap


def _decide(st: _Setting, o: _Operator, ended, moving, turning, outcome: dict) -> _Decision:
    """The phases: a stage ends when the plan has ended and what the operator sees has been still
    for settle_time (park_time at the park point); then its check decides the next stage."""
    s = o.stage
    still = jnp.where(ended & (moving < st.pp.still_speed) & (turning < st.pp.still_rate), o.still + 1, 0)
    need = jnp.where(s == _STAGE["park"], st.park_steps, st.settle)
    ready = ended & (still >= need) & (s < _STAGE["done"])
    at = _at_checks(s)
    success = jnp.select(at, [outcome[d] for _, d in CHECKS], True)
    retry = jnp.select([s == _STAGE[a] for a, _ in RETRIES], [_STAGE[b] for _, b in RETRIES], s)
    stage = jnp.where(ready, jnp.where(success, s + 1, retry), s)
    check = jnp.select(at, list(range(len(CHECKS))), -1)
    failed = ready & ~success & (check >= 0)
    return _Decision(
        stage=stage,
        still=jnp.where(ready, 0, still),
        ready=ready,
        success=success,
        check=check,
        failed=failed,
        grasp=ready & success & (s == _STAGE["descend"]),
        release=ready & success & (s == _STAGE["lock"]),
    )


def _grasp_or_release(st: _Setting, cap: _Cap, q, d: _Decision, grasp_tilt):
    """(cap, grasp_tilt): the hand closes on the cap (its yaw offset and tilt kept) or lets it go."""
    yaw, _, tilt = yaw_tilt(mf.quat_mul(mf.quat_conj(st.c_q), q), st.g)
    grasp_tilt = jnp.where(d.grasp, safe_norm(tilt), grasp_tilt)
    yaw_off = jnp.where(d.grasp, yaw - cap.cap_yaw, cap.yaw_off)
    return cap._replace(grasped=(cap.grasped | d.grasp) & ~d.release, yaw_off=yaw_off), grasp_tilt


def _look_again(st: _Setting, key, o: _Operator, failed):
    """(e_p, e_r): a fresh perception draw after a failed check, else the current one."""
    new_e_p, new_e_r = _look(key, st.op, st.pp, st.frame, st.R_c, st.dtype)
    return jnp.where(failed, new_e_p, o.e_p), jnp.where(failed, new_e_r, o.e_r)


def _replan(st: _Setting, key, o: _Operator, d: _Decision, e_p, e_r, plan_p, plan_q, t):
    """The next stage's movement from where the plan is, when a stage has ended."""
    p1, q1 = _stage_target(st, d.stage, e_p, e_r)
    replanned = _new_plan(key, st.op, st.pp, o.speed, plan_p, plan_q, p1, q1, t, st.dtype)
    return jax.tree.map(lambda a, b: jnp.where(d.ready, a, b), replanned, o.plan)


def _visual_correction(st: _Setting, o: _Operator, seen_p, seen_q, i_then, ended):
    """(u_p, u_r): once the movement has ended, the correction toward what the forward model
    expected then minus what was seen then (HSC: but for the accepted share of the deflection)."""
    d_p = o.buf_cmd_p[i_then] - seen_p
    d_r = _rv(seen_q, o.buf_cmd_q[i_then]) + st.pp.hsc_yield * o.buf_defl[i_then]
    u_p = jnp.where(ended, o.u_p + st.k_corr * (d_p - o.u_p), o.u_p)
    u_r = jnp.where(ended, o.u_r + st.k_corr * (d_r - o.u_r), o.u_r)
    u_p = u_p * jnp.minimum(1.0, st.op.max_correction / jnp.maximum(safe_norm(u_p), 1e-12))
    u_r = u_r * jnp.minimum(1.0, st.pp.max_rot_correction / jnp.maximum(safe_norm(u_r), 1e-12))
    return u_p, u_r


def _operator_command(st: _Setting, keys, o: _Operator, plan_p, plan_q, u_p, u_r, t):
    """(hand_p (3,), cmd_p (3,), cmd_q (4,), m_p, m_r): the plan plus correction plus motor noise
    (the hand), through the device (cmd_p); the intended orientation cmd_q."""
    k_mp, k_mr, k_dev = keys
    plan_speed = safe_norm(_plan_eval(o.plan, t + st.dt)[0] - plan_p) / st.dt
    m_p = o.m_p + ops.motor_noise_increment(k_mp, st.op, plan_speed, st.dt).astype(st.dtype)
    m_r = o.m_r + jnp.sqrt(st.dt) * st.pp.rot_motor_noise * jax.random.normal(k_mr, (3,), st.dtype)
    hand_p = plan_p + u_p + m_p
    cmd_p = hand_p + st.dev.noise_std * jax.random.normal(k_dev, (3,), st.dtype)
    return hand_p, cmd_p, _turn(plan_q, u_r + m_r), m_p, m_r


def _hsc_hand(st: _Setting, h: _Hand, cmd_q, mu_a, cov_a):
    """The interface under HSC: (q_s (4,) the interface orientation, tau_b (3,) the LQR torque on
    the hand (body frame; 0 unless HSC), the hand's next state): the intended orientation turned by
    the deflection, the torque of eq 13-14, the wrist's impedance integrated in hsc_substeps."""
    pp = st.pp
    q_s = _turn(cmd_q, h.defl)
    omega_s = -mf.log(mf.S3, q_s, h.qs_prev) / st.dt
    K = sc.hsc_gain_isotropic(cov_a, st.r_h, st.A, st.B, smooth=st.smooth)
    u_a = sc.hsc_torque(K, mu_a, q_s, omega_s)
    is_hsc = st.method == _METHOD["hsc"]
    tau_b = jnp.where(is_hsc, 0.5 * u_a, 0.0)  # body-frame torque, N m
    tau_w = orientation.quat_mat(q_s) @ tau_b
    c_h = pp.interface_damping + pp.wrist_damping
    h_sub = st.dt / pp.hsc_substeps

    def substep(c, _):
        d, v = c
        v = v + h_sub * (tau_w - pp.wrist_stiffness * d - c_h * v) / pp.interface_inertia
        return (d + h_sub * v, v), None

    (defl, defl_rate), _ = lax.scan(substep, (h.defl, h.defl_rate), None, length=pp.hsc_substeps)
    return q_s, tau_b, _Hand(jnp.where(is_hsc, defl, 0.0), jnp.where(is_hsc, defl_rate, 0.0), q_s)


def _mix(st: _Setting, q_s, cmd_q, mu_a, cov_a):
    """(q_target (4,) the slave's target orientation, alpha ()): the interface's (MAN, HSC) or
    its product with the automation (SSC, eq 11-12); alpha as the module docstring."""
    q_ssc, _, _ = sc.ssc(mu_a, cov_a, q_s, st.cov_h)
    q_target = jnp.where(st.method == _METHOD["ssc"], q_ssc, q_s)
    reach = safe_norm(_rv(cmd_q, mu_a))
    alpha = jnp.where(
        st.method == _METHOD["man"], 0.0, jnp.clip(safe_norm(_rv(cmd_q, q_target)) / jnp.maximum(reach, 1e-6), 0, 1)
    )
    return q_target, alpha


def _forward_model(st: _Setting, o: _Operator, cmd_p, cmd_q):
    """The operator's model of the slave: their command through the slave's known lag."""
    fwd_p = o.fwd_p + st.gain * (cmd_p - o.fwd_p)
    fwd_q = _turn(o.fwd_q, st.gain * _rv(o.fwd_q, cmd_q))
    return fwd_p, fwd_q / safe_norm(fwd_q)


def _slave(st: _Setting, plant, state, sample: TaskSample, cap: _Cap, ee, cmd_p, q_target):
    """(the plant's next state, the cap's yaw, the pins' margins): the plant's step toward the
    pose command (the other arms hold), then the pins and the bayonet (``_constrain``)."""
    arm = sample.arm
    targets = sample.hold_pos.astype(st.dtype).at[arm].set(cmd_p)
    quats = sample.ee_quat.astype(st.dtype).at[arm].set(q_target)
    free = plant.step_pose(state, targets, quats)
    ee_all, q_all = plant.parts["pose"](free)
    ee_n, q_n, cap_yaw, pins = _constrain(
        st.pp,
        st.seat,
        st.cap_radius,
        st.c_p,
        st.c_q,
        cap.grasped,
        cap.yaw_off,
        cap.cap_yaw,
        ee,
        ee_all[arm],
        q_all[arm],
    )
    return plant.parts["place"](free, ee_all.at[arm].set(ee_n), q_all.at[arm].set(q_n / safe_norm(q_n))), cap_yaw, pins


def _decision_margins(st: _Setting, o: _Operator, d: _Decision, p: _Progress, cap: _Cap, ee, q, pins):
    """(margin (), free_max, fits_max): the margin of this step's check in units of its tolerances
    (the soft surrogate's), and the best bayonet release / pin fit of the current attempt."""
    margin = jnp.select(
        _at_checks(o.stage),
        [
            _grasp_margin(st.pp, st.seat_w, st.c_q, cap.cap_yaw, ee, q),
            p.free_max,
            p.fits_max,
            (cap.cap_yaw + st.pp.lock_tol) / st.pp.lock_tol,
        ],
        _NO_MARGIN,
    )
    on_pins, m_free, entering, m_fits = pins
    keep = ~d.ready  # a decision or a new stage starts a new attempt
    free_max = jnp.maximum(
        jnp.where(keep, p.free_max, _NO_MARGIN), jnp.where(on_pins & (d.stage == _STAGE["lift"]), m_free, _NO_MARGIN)
    )
    fits_max = jnp.maximum(
        jnp.where(keep, p.fits_max, _NO_MARGIN), jnp.where(entering & (d.stage == _STAGE["lower"]), m_fits, _NO_MARGIN)
    )
    return margin, free_max, fits_max


def collimator_loop(loop: trial.Loop, sample: TaskSample, values: dict, soft: trial.Soft | None = None) -> ClosedLoop:
    """The collimator's closed loop (the module docstring), a ``Loop.build`` of ``jaxtele.sim.trial``.

    values: the loop's traced parameters (``arbiter.method`` an index into ``METHODS``,
    ``arbiter.sigma_h_{x,y,z}``, ``arbiter.r_h_{x,y,z}``, ``operator.*``, ``device.*``); loop.model:
    the task GMM on R3S3 in the collimator frame (variant included); the plant is "pose." +
    loop.physics (``jaxtele.sim.plants.PLANTS``). Per step, the stages: the zone's events, what the operator
    sees, the phase decision (grasp, release), a fresh look after a failure, the next
    movement, the visual correction, the operator's command (motor noise, device), the automation
    (GMR), the HSC hand, the mix (MAN / HSC / SSC), the operator's forward model, the plant and the
    pins, the soft surrogate's margins. Records: ``CollimatorRecord``; metrics: those of
    ``jaxtele.sim.metrics.compute`` with the fighting and retry metrics (and with soft, the soft
    metrics of the surrogate release, ``release_margin``)."""
    plant_name = "pose." + loop.physics
    if plant_name not in plants.PLANTS:
        raise ValueError(
            f"physics: the collimator loop needs a pose plant {plant_name!r}; there is none for "
            f"{loop.physics!r} (pose plants: {', '.join(k for k in plants.PLANTS if k.startswith('pose.'))})"
        )
    # The loop's outcomes are latched decisions (grasp, lift, seat, release): piecewise constant in
    # the parameters. Hard trials cut every derivative; soft trials keep those of R_H and Sigma_H
    # (the paper's free parameters) for the soft completion time (``soft_completion_time``), with the
    # HSC gain's eigendecomposition differentiated safely (hsc_gain_isotropic(smooth=True)).
    values = {k: v if soft is not None and k in TUNED else jax.lax.stop_gradient(v) for k, v in values.items()}
    task = loop.task
    P = task.params
    pp = PoseParams(*P["pose"])._replace(**{f: values[f"task.{f}"] for f in TRACED_POSE if f"task.{f}" in values})
    geo = geometry()
    op, dev = trial.operator_values(values)
    dtype = jnp.result_type(sample.goals.dtype, float)
    dt = jnp.asarray(loop.control.dt, dtype)
    A, B = sc.hsc_system(pp.interface_inertia, pp.interface_damping, loop.control.dt)
    c_q = sample.extras["frame_quat"].astype(dtype)
    TP, TY = _targets(geo.seat, P["park"], pp.unlock_angle)
    st = _Setting(
        pp=pp,
        op=op,
        dev=dev,
        dtype=dtype,
        dt=dt,
        gain=1.0 - math.exp(-loop.control.dt / loop.control.lag_time),
        zone_radius=P["zone_radius"],
        c_p=sample.extras["frame_pos"].astype(dtype),
        c_q=c_q,
        R_c=orientation.quat_mat(c_q),
        seat_w=sample.goals[0].astype(dtype),
        seat=geo.seat,
        cap_radius=geo.cap_radius,
        TP=jnp.asarray(TP, dtype),
        TY=jnp.asarray(TY, dtype),
        g=jnp.asarray(GRASP_QUAT, dtype),
        frame=ops.view_frame(op.view_azimuth, op.view_elevation).astype(dtype),
        L=jnp.clip(
            jnp.round((op.delay + op.reaction_time + op.display_latency) / dt).astype(jnp.int32),
            0,
            _S - 1 - _STILL_WINDOW,
        ),
        k_corr=1.0 - jnp.exp(-op.correction_gain * dt),
        settle=jnp.round(pp.settle_time / dt).astype(jnp.int32),
        park_steps=jnp.round(pp.park_time / dt).astype(jnp.int32),
        method=jnp.round(values["arbiter.method"]).astype(jnp.int32),
        gmm=jax.tree.map(lambda x: jnp.asarray(x, dtype), loop.model),
        cov_h=jnp.diag(
            jnp.stack([values["arbiter.sigma_h_x"], values["arbiter.sigma_h_y"], values["arbiter.sigma_h_z"]]).astype(
                dtype
            )
        ),
        r_h=jnp.stack([values["arbiter.r_h_x"], values["arbiter.r_h_y"], values["arbiter.r_h_z"]]).astype(dtype),
        A=A.astype(dtype),
        B=B.astype(dtype),
        smooth=soft is not None,
    )
    plant = plants.PLANTS[plant_name](task, sample, loop.control, dtype)
    arm = sample.arm

    def init(key) -> _Carry:
        k_look, k_speed, k_plan, k_run = jax.random.split(key, 4)
        e_p0, e_r0 = _look(k_look, op, pp, st.frame, st.R_c, dtype)
        speed = jnp.exp(op.speed_cv * jax.random.normal(k_speed, (), dtype))
        ee_all, q_all = plant.parts["pose"](plant.state)
        ee0, q0 = ee_all[arm], q_all[arm]
        p1, q1 = _stage_target(st, jnp.zeros((), jnp.int32), e_p0, e_r0)
        z3 = jnp.zeros((3,), dtype)
        o = _Operator(
            stage=jnp.zeros((), jnp.int32),
            still=jnp.zeros((), jnp.int32),
            plan=_new_plan(k_plan, op, pp, speed, ee0, q0, p1, q1, op.reaction_time, dtype),
            speed=speed,
            e_p=e_p0,
            e_r=e_r0,
            u_p=z3,
            u_r=z3,
            m_p=z3,
            m_r=z3,
            fwd_p=ee0,
            fwd_q=q0,
            buf_cmd_p=jnp.broadcast_to(ee0, (_S, 3)),
            buf_cmd_q=jnp.broadcast_to(q0, (_S, 4)),
            buf_seen_p=jnp.broadcast_to(ee0, (_S, 3)),
            buf_seen_q=jnp.broadcast_to(q0, (_S, 4)),
            buf_defl=jnp.zeros((_S, 3), dtype),
            cmd_q_prev=q0,
            key=k_run,
        )
        return _Carry(
            plant=plant.state,
            cap=_Cap(jnp.array(False), jnp.zeros((), dtype), jnp.zeros((), dtype)),
            operator=o,
            hand=_Hand(z3, z3, q0),
            progress=_Progress(
                jnp.zeros((len(CONDITIONS),), bool),
                jnp.zeros((), dtype),
                jnp.asarray(_NO_MARGIN, dtype),
                jnp.asarray(_NO_MARGIN, dtype),
            ),
        )

    def step(c: _Carry, k):
        t = k.astype(dtype) * dt
        o, p = c.operator, c.progress
        key, k_mp, k_mr, k_dev, k_look, k_via = jax.random.split(o.key, 6)
        ee_all, q_all = plant.parts["pose"](c.plant)
        ee, q = ee_all[arm], q_all[arm]
        events = _zone_events(st, p.events, ee, c.cap.grasped)
        seen_p, seen_q, moving, turning, i_then = _view(st, o, k)
        plan_p, plan_q, tau = _plan_eval(o.plan, t)
        ended = tau >= 1.0
        d = _decide(st, o, ended, moving, turning, _checks(st, seen_p, c.cap, ee, q))
        events = events.at[_RELEASED].set(events[_RELEASED] | d.release)
        cap, grasp_tilt = _grasp_or_release(st, c.cap, q, d, p.grasp_tilt)
        e_p, e_r = _look_again(st, k_look, o, d.failed)
        plan = _replan(st, k_via, o, d, e_p, e_r, plan_p, plan_q, t)
        u_p, u_r = _visual_correction(st, o, seen_p, seen_q, i_then, ended)
        hand_p, cmd_p, cmd_q, m_p, m_r = _operator_command(st, (k_mp, k_mr, k_dev), o, plan_p, plan_q, u_p, u_r, t)
        # the automation's dependence on the slave's position is not differentiated (a GMR fixed point per
        # step; R_H and Sigma_H move the orientation, the position only through the pins)
        mu_a, cov_a, _ = sc.automation_in_frame(st.gmm, st.c_p, st.c_q, lax.stop_gradient(ee))
        q_s, tau_b, hand = _hsc_hand(st, c.hand, cmd_q, mu_a, cov_a)
        q_target, alpha = _mix(st, q_s, cmd_q, mu_a, cov_a)
        fwd_p, fwd_q = _forward_model(st, o, cmd_p, cmd_q)
        state, cap_yaw, pins = _slave(st, plant, c.plant, sample, cap, ee, cmd_p, q_target)
        margin, free_max, fits_max = _decision_margins(st, o, d, p, cap, ee, q, pins)
        i_now = k % _S
        # the trial's speed factor stays; everything else the step moves
        o_next = o._replace(
            stage=d.stage,
            still=d.still,
            plan=plan,
            e_p=e_p,
            e_r=e_r,
            u_p=u_p,
            u_r=u_r,
            m_p=m_p,
            m_r=m_r,
            fwd_p=fwd_p,
            fwd_q=fwd_q,
            buf_cmd_p=o.buf_cmd_p.at[i_now].set(o.fwd_p),
            buf_cmd_q=o.buf_cmd_q.at[i_now].set(o.fwd_q),
            buf_seen_p=o.buf_seen_p.at[i_now].set(ee),
            buf_seen_q=o.buf_seen_q.at[i_now].set(q),
            buf_defl=o.buf_defl.at[i_now].set(c.hand.defl),
            cmd_q_prev=cmd_q,
            key=key,
        )
        carry = _Carry(
            plant=state,
            cap=cap._replace(cap_yaw=cap_yaw),
            operator=o_next,
            hand=hand,
            progress=_Progress(events, grasp_tilt, free_max, fits_max),
        )
        conds = {name: events[i] for i, name in enumerate(CONDITIONS)}
        margins = {
            "released": jnp.where(events[_RELEASED], 1.0, -1.0).astype(dtype),
            "in_zone": (st.zone_radius - safe_norm(ee - st.seat_w)).astype(dtype),
        }
        base = trial.TrialRecord(
            time=t,
            dt=dt,
            ee=ee,
            operator_cmd=cmd_p,
            command=cmd_p,
            alpha=alpha.astype(dtype),
            probs=jnp.ones((1,), dtype),
            confidence=jnp.ones((), dtype),
            true_goal=jnp.zeros((), jnp.int32),
            hand=hand_p,
            correction=u_p,
            conditions=conds,
            margins=margins,
        )
        rec = CollimatorRecord(
            trial=base,
            quat=q,
            operator_quat=cmd_q,
            interface_quat=q_s,
            torque=tau_b,
            omega=_body_rate(o.cmd_q_prev, cmd_q, dt),
            stage=o.stage,
            grasped=c.cap.grasped,
            decision=jnp.where(d.ready & (d.check >= 0), d.check, -1),
            outcome=d.success,
            margin=margin.astype(dtype),
            grasp_tilt=grasp_tilt,
        )
        return carry, rec

    def finish(rec: CollimatorRecord) -> CollimatorRecord:
        # the control period is the trial's constant (TrialRecord.dt ()), not a per-step record
        return rec._replace(trial=rec.trial._replace(dt=dt))

    def metrics(rec: CollimatorRecord) -> dict:
        base = rec.trial
        n_steps = base.time.shape[0]
        done = base.conditions["released"]
        k_done = jnp.where(jnp.any(done), jnp.argmax(done), n_steps - 1)
        valid = (jnp.arange(n_steps) <= k_done)[:, None]
        work, impulse = sc.fighting(jnp.where(valid, rec.torque, 0.0), rec.omega, dt)
        fails = {name: jnp.sum((rec.decision == i) & ~rec.outcome).astype(jnp.int32) for i, name in enumerate(FAILURES)}
        m = sim_metrics.compute(base, task.metric_spec)
        m.update(
            fight_work=work,
            fight_impulse=impulse,
            assist_impulse=dt * jnp.sum(jnp.where(valid[:, 0], safe_norm_rows(rec.torque), 0.0)),
            **fails,
            grasp_tilt=rec.grasp_tilt[-1],
        )
        if soft is not None:
            horizon = n_steps * dt
            completion = jnp.where(jnp.any(done), k_done * dt, horizon)
            tau = soft_completion_time(
                base.time, rec.decision, rec.outcome, rec.margin, completion, horizon, soft.temperature
            )
            released = release_margin(tau, n_steps, dt, soft.temperature)
            m.update(
                sim_metrics.soft(
                    base._replace(margins={**base.margins, "released": released}),
                    task.metric_spec,
                    temperature=soft.temperature,
                )
            )
        return m

    return ClosedLoop(init, step, metrics, finish)


def release_margin(tau: jax.Array, n_steps: int, dt: float | jax.Array, temperature: float | jax.Array) -> jax.Array:
    """(n_steps,) the success margin of a soft trial: the release as a soft event at time tau.

    ``jaxtele.sim.metrics.soft`` turns a margin into the survival S_k = prod_{j <= k} (1 - c_j),
    c_j = sigmoid(margin_j / temperature), and soft_completion_time = dt sum_k S_k. With K =
    floor(tau / dt) and f = tau / dt - K the margin is -1e3 temperature before step K (c ~ 0), +1e3
    temperature after it (c = 1) and temperature logit(1 - f) at it (S_K = f): so dt sum_k S_k = tau
    (to c's floor of exp(-30)), soft_path_length is the path up to tau and soft_success is 1 when
    tau is within the horizon; differentiable in tau (f is kept in [1e-6, 1 - 1e-6])."""
    x = tau / dt
    K = jnp.floor(lax.stop_gradient(x))
    f = jnp.clip(x - K, 1e-6, 1.0 - 1e-6)
    k = jnp.arange(n_steps, dtype=tau.dtype)
    at = temperature * (jnp.log1p(-f) - jnp.log(f))
    return jnp.where(k < K, -1e3 * temperature, jnp.where(k > K, 1e3 * temperature, at)).astype(tau.dtype)


def soft_completion_time(
    time: jax.Array,
    decision: jax.Array,
    outcome: jax.Array,
    margin: jax.Array,
    completion: jax.Array,
    horizon: jax.Array,
    temperature: float | jax.Array,
) -> jax.Array:
    """() a smooth surrogate of the completion time, from one trial's checked decisions.

    time (T,) s; decision (T,) int32 the decision group taken at each step (``DECISIONS``, -1 none);
    outcome (T,) bool the loop's result; margin (T,) its margin in units of the tolerances;
    completion, horizon: () s, the trial's (hard) completion time and its horizon; temperature: ()
    dimensionless. An attempt i of a group succeeds with c_i = sigmoid(m_i / temperature), m_i the
    margin with its sign forced to the outcome's (|m_i| >= ``MARGIN_FLOOR``); per group, with
    S_i = prod_{l <= i} (1 - c_l) over its n attempts at times t_i, the soft time of its success is
    E = sum_i t_i c_i S_{i-1} + tau' S_n, tau' = t_n + ``RETRY_TIME`` if the group succeeded (its last
    attempt) and the horizon if not. Every later event is taken to move with it, so the surrogate is
    completion + sum_groups (E - tau), tau the group's hard success time (the horizon if none).
    With hard c (0 for the failed attempts, 1 for the successful one) E = tau: as the temperature
    falls it tends to ``completion``. Differentiable in margin; a group never tried adds 0."""
    dtype = margin.dtype
    m = jnp.where(outcome, jnp.maximum(margin, MARGIN_FLOOR), jnp.minimum(margin, -MARGIN_FLOOR))
    z = m / temperature
    groups = decision[None, :] == jnp.arange(len(DECISIONS))[:, None]  # (4, T)
    log_fail = jnp.where(groups, jax.nn.log_sigmoid(-z), 0.0)  # log(1 - c)
    log_s = jnp.cumsum(log_fail, axis=1)  # log S_i
    acc = jnp.sum(jnp.where(groups, time * jax.nn.sigmoid(z) * jnp.exp(log_s - log_fail), 0.0), axis=1)
    surv = jnp.exp(log_s[:, -1])
    done = jnp.any(groups & outcome, axis=1)
    t_last = jnp.max(jnp.where(groups, time, -jnp.inf), axis=1)
    tau = jnp.where(done, t_last, horizon)
    after = jnp.where(done, t_last + RETRY_TIME, horizon)
    return (completion + jnp.sum(acc + after * surv - tau)).astype(dtype)


def safe_norm_rows(x: jax.Array) -> jax.Array:
    """(N,) norms of the rows of x (N, d), finite gradient at zero rows."""
    return jax.vmap(safe_norm)(x)
