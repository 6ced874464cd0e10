"""The simulator's settings a config names, importable without JAX (``jaxtele config show`` and
``config keys`` read them): the physics of the position loop, the operator's parameters
(``OperatorParams``), the input device's (``DeviceParams``, the named devices) and the one range of
each of their fields (``RANGES``, ``field_error``), and the handrail scene's (``HandrailParams``).
``jaxtele.sim.operators`` and ``jaxtele.sim.handrail`` use them (their module docstrings tell what
each stage does with them) and export them under the same names.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "PHYSICS",
    "OperatorParams",
    "OUR_VALUE_RANGES",
    "DeviceParams",
    "ideal_device",
    "vr_controller",
    "depth_camera",
    "Range",
    "RANGES",
    "field_error",
    "HandrailParams",
]

PHYSICS = ("mjx", "mjx_fast", "kinematic")
"""The physics a config or the CLI names: the position loop's plants, here without JAX for ``jaxtele
config`` (``jaxtele.sim.plants.PLANTS`` holds a plant of each name; a test holds its names equal to
these)."""


class OperatorParams(NamedTuple):
    """Human variability. Each field a float (or an array of them, for sweeps).

    Movement (feedforward plan)
      fitts_a: 0.3 s. Fitts-law intercept, T = a + b log2(1 + D/W) (Fitts 1954; Shannon form,
        MacKenzie 1992). Direct arm pointing has a ~ 0.1-0.2 s, b ~ 0.1-0.2 s/bit; teleoperation
        through a video/VR view is slower, so a = b = 0.3 is OUR ASSUMPTION (a 0.5 m reach to a
        0.1 m goal takes 1.1 s).
      fitts_b: 0.3 s/bit. Fitts-law slope, see fitts_a (OUR ASSUMPTION for teleoperation).
      target_width: 0.10 m. W of Fitts' law: paper 001's goals are ~four-inch (0.10 m) spheres.
      speed_cv: 0.15. Per-trial duration factor exp(speed_cv z), z ~ N(0, 1): trial-to-trial
        movement-time variability of ~10-20 % (OUR ASSUMPTION).
      via_std: 0.02 m. Std of the lateral offset of the mid-path via point. Hand paths are nearly
        straight (Morasso 1981) with some curvature (Flash & Hogan 1985 model it by via points);
        4 % of a 0.5 m reach is OUR ASSUMPTION.
      bias_std: 0.01 m. Per-trial aiming error of each primary movement, per axis; endpoint errors
        of about a centimetre before visual homing (OUR ASSUMPTION).
      singular_radius: 0.0 m (off). Trained-operator habit: keep the path's midpoint this far from
        the vertical axis through the base, where UR-type arms meet the shoulder singularity (UR
        manuals advise keeping the tool out of the cylinder above and below the base); ~0.15 m suits
        a UR3 (OUR ASSUMPTION).
    Feedback
      reaction_time: 0.2 s. Visual reaction / feedback-processing time (simple visual reaction time
        ~0.2 s; Keele & Posner 1968 found visual feedback takes ~0.2 s to be used). Also the
        latency of the first movement after the trial starts.
      correction_gain: 3.0 1/s. Rate of the visual correction; in the range of human crossover
        frequencies in compensatory tracking (a few rad/s, McRuer & Jex 1967); OUR ASSUMPTION.
      max_correction: 0.5 m. Cap on |u|, the reach left to the operator beyond the plan (OUR
        ASSUMPTION); it bounds the fight against an assistance that never yields.
      tremor_amplitude: 1e-4 m. Physiological tremor is sub-millimetre (Elble & Koller 1990); the
        value is OUR ASSUMPTION within that range.
      tremor_frequency: 10.0 Hz. Physiological tremor 8-12 Hz (Elble & Koller 1990).
    Intention change
      change_prob: 0.0. Probability of a change per trial (papers 000/001 tell the goal in advance;
        an experimental condition, not a measured number).
      change_window_start: 0.2, change_window_end: 0.6. The change happens at a uniform time in
        this fraction of the nominal first movement's duration (OUR ASSUMPTION: mid-reach).
    Time delay
      delay: 0.0 s, in [0, 10]. Round-trip communication delay; paper 003 works with 2-10 s
        (low Earth orbit up to 2 s, the Moon 8-10 s).
      bump_threshold: 1.0 s. Above this delay the operator uses bump-and-wait (paper 003: operators
        are "forced to adapt a bump and wait strategy" under 2-10 s; Ferrell 1965 saw move-and-wait
        at delays of seconds). The exact threshold is OUR ASSUMPTION; set it above 10 s to model a
        predictive display (paper 003's operators worked in a simulated environment).
      bump_fraction: 0.5. Length of a bump as a fraction of the seen remaining distance (OUR
        ASSUMPTION; paper 003 gives no number).
      bump_min: 0.005 m. Bumps shorter than this are not made (OUR ASSUMPTION).

    The stages below are all off by default: with their defaults the operator's trials
    are those of the operator before them, bit for bit (tests/data/operator_trials_5089189.npz).
    Perception (``perceived_offset``; the operator sees the scene through the task's display)
      view_azimuth: 0.0 rad, view_elevation: 0.0 rad. Direction of the viewing axis (from the eye
        into the scene) in the robot base frame: (cos el cos az, cos el sin az, sin el). 0, 0 looks
        along +x, as the robot-mounted Kinect of paper 000 (Sec. "Experiments", Fig. 2a) and a
        viewer standing behind the robot do; an operator facing the robot (paper 001, Sec. IV: the
        Kinect in front of the robot, the operator seeing robot and goals) looks along -x:
        view_azimuth = pi. Looking down on the table: view_elevation < 0. OUR VALUE per task.
      view_distance: 1.0 m, > 0. The eye sits view_distance before the trial's start position
        along the viewing axis (eye = start - view_distance * axis); the centre of the depth
        compression. OUR VALUE (arm's length to a workspace seen through a headset).
      depth_compression: 1.0 (off), in (0, 2]. Perceived distance along the viewing axis, measured
        from the eye, is this factor times the true one. Head-mounted displays compress depth:
        mean 0.73 of the true distance across studies, 0.68-0.82 in recent HMDs (Renner,
        Velichkovsky & Helmert 2013, ACM Computing Surveys 46(2)). The
        operator does not know it: the primary movement, planned from what is seen, is short in
        depth by (1 - c) times its depth extent, and a constant perceptual error e (see the noise)
        leaves the end effector at C^-1 e from the goal, its depth part amplified by 1 / c, which
        the operator cannot see (a uniform compression alone leaves no end error: ee and goal are
        compressed alike, the loop's gain in depth is c times smaller).
      perception_noise_lateral: 0.0 m, perception_noise_depth: 0.0 m. Std of the perceived-position
        error across and along the viewing axis (covariance R diag(lat^2, lat^2, depth^2) R^T in the
        base frame, R = ``view_frame``): drawn once per trial for every goal and for the start
        (localisation error, constant over the trial), and afresh at every control step for the end
        effector (visual noise, averaged out by the correction). Depth is the noisy axis in HMDs
        and stereo video (depth-from-stereo thresholds are several times the lateral ones; no single
        number for a headset is sourced here): OUR VALUE, to be set per display.
      display_latency: 0.0 s, in [0, 10]. Video capture + transport + rendering lag of the display,
        added to the feedback path (seen L = round((delay + reaction_time + display_latency) / dt)
        steps late). reaction_time above is the visual feedback delay of the operator itself
        (Saunders & Knill 2005, Exp Brain Res 162: online corrections start 100-200 ms after a
        perturbation, the same range); this is the display's. OUR VALUE per display (e.g.
        0.05-0.1 s for a Kinect-to-headset video path).
    Motor noise (``motor_noise_increment``; Harris & Wolpert 1998, Nature 394; van Beers, Haggard &
    Wolpert 2004, J Neurophysiol 91)
      motor_noise_gain: 0.0 s^(1/2) (off). Signal-dependent noise: the executed hand path drifts by
        a random walk whose increments over dt have std sqrt(dt) * gain * |v| per axis, |v| the
        planned hand speed (SD proportional to the command, Harris & Wolpert 1998). The operator
        does not know it: it is worked off by the visual correction like an aiming bias, across the
        path during the movement and fully after it (the corrective submovements of bump mode
        likewise). ``calibrate_motor_noise`` sets it from Fitts' effective width.
      motor_noise_floor: 0.0 m s^(-1/2) (off). Signal-independent part of the same random walk
        (std sqrt(dt) * floor per axis and step, whatever the speed; van Beers et al. 2004's
        constant noise; the two parts add in variance). OUR VALUE (van Beers et al. give it in
        motor-command units).
    Interface latency
      device_latency: 0.0 s, in [0, 10]. Input-device lag: the command reaches the robot
        round(device_latency / dt) steps after the hand made it (a ring buffer of device outputs);
        the operator's forward model is adapted to the whole loop lag (it compares what it sees
        with what it commanded device_latency + delay + display_latency + reaction_time before).
        Vive tracking to robot command: tens of ms; OUR VALUE per device.
      fitts_lag_slope: 0.0 (off) (s/bit per s of lag). Lag multiplies Fitts' index of difficulty
        (MacKenzie & Ware 1993, CHI '93: at 225 ms lag, movement time +64 % and errors +214 %): the
        plan's duration becomes speed * (fitts_a + (fitts_b + fitts_lag_slope * lag) * ID) with
        lag = delay + device_latency + display_latency. Their fitted slope is about 1 (s/bit)/s
        (1.03 as we recall it, not checked against the paper's text here). Off by default because
        the closed loop already slows under lag (the corrections come later); turning it on models
        the operator's deliberate slowing on top (risk of counting the lag twice).
    Adaptation to the assistance (``adapt_to_assistance``; model item 10 of the module docstring)
      adaptation_rate: 0.0 1/s (off). Rate at which the correction gain's factor follows its
        target; 1.0 (a time constant of 1 s, a few corrective submovements) is OUR VALUE for "on".
      adaptation_relaxed: 0.3. The factor when the robot is seen to deviate toward the intended
        goal (OUR VALUE; Burdet et al. and Franklin et al. measure stiffness changes of this order
        against destabilising and stable force fields, not in teleoperation).
      adaptation_stiff: 2.0. The factor when it is seen to deviate away from the goal (OUR VALUE).
      adaptation_deviation: 0.01 m, > 0. The seen deviation at which half of the factor's change is
        made (OUR VALUE: a noticeable centimetre).
    """

    fitts_a: float = 0.3
    fitts_b: float = 0.3
    target_width: float = 0.10
    speed_cv: float = 0.15
    via_std: float = 0.02
    bias_std: float = 0.01
    singular_radius: float = 0.0
    reaction_time: float = 0.2
    correction_gain: float = 3.0
    max_correction: float = 0.5
    tremor_amplitude: float = 1e-4
    tremor_frequency: float = 10.0
    change_prob: float = 0.0
    change_window_start: float = 0.2
    change_window_end: float = 0.6
    delay: float = 0.0
    bump_threshold: float = 1.0
    bump_fraction: float = 0.5
    bump_min: float = 0.005
    view_azimuth: float = 0.0
    view_elevation: float = 0.0
    view_distance: float = 1.0
    depth_compression: float = 1.0
    perception_noise_lateral: float = 0.0
    perception_noise_depth: float = 0.0
    display_latency: float = 0.0
    motor_noise_gain: float = 0.0
    motor_noise_floor: float = 0.0
    device_latency: float = 0.0
    fitts_lag_slope: float = 0.0
    adaptation_rate: float = 0.0
    adaptation_relaxed: float = 0.3
    adaptation_stiff: float = 2.0
    adaptation_deviation: float = 0.01


OUR_VALUE_RANGES = {
    # field: (low, high): the range over which a sensitivity analysis varies a value marked OUR
    # ASSUMPTION / OUR VALUE above (``jaxtele sensitivity``'s default), and why that range
    "fitts_a": (0.15, 0.45),  # s: direct arm pointing's 0.1-0.2 s up to 1.5x ours
    "fitts_b": (0.15, 0.45),  # s/bit: as fitts_a
    "speed_cv": (0.10, 0.20),  # the 10-20 % trial-to-trial movement-time variability
    "via_std": (0.0, 0.04),  # m: straight paths to twice ours
    "bias_std": (0.005, 0.02),  # m: half to twice ours
    "correction_gain": (1.5, 6.0),  # 1/s: half to twice ours, within human crossover frequencies
    "max_correction": (0.25, 1.0),  # m: half to twice ours
    "tremor_amplitude": (0.0, 5e-4),  # m: physiological tremor is sub-millimetre
    "perception_noise_lateral": (0.0, 0.01),  # m: none to 1 cm across the viewing axis
    "perception_noise_depth": (0.0, 0.04),  # m: none to 4 cm along it (depth is the noisy axis)
    "display_latency": (0.0, 0.1),  # s: a Kinect-to-headset video path 0.05-0.1 s
    "device_latency": (0.0, 0.05),  # s: tens of ms from a tracker to the robot command
    "adaptation_relaxed": (0.1, 1.0),  # no relaxing to 10x softer corrections
    "adaptation_stiff": (1.0, 3.0),  # no stiffening to 3x
    "adaptation_deviation": (0.005, 0.02),  # m: half to twice ours
}
"""{field of OperatorParams: (low, high)}: the sensitivity ranges of the operator values that are ours."""


class DeviceParams(NamedTuple):
    """Input device. Defaults: an ideal device (see ``vr_controller`` and ``depth_camera``).

    noise_std: m, white noise per axis and sample.
    dropout_prob: long-run fraction of lost samples, in [0, 1).
    dropout_duration: s, mean length of a dropout burst (at least one sample).
    offset_std: m, std per axis of the constant per-trial calibration offset.
    sample_rate: Hz; 0 means a new sample every control step.
    vr_mapping: 0 (off) or 1. The VR controller's motion mapping of paper 000 (eq 1-5,
      ``jaxtele.methods.mapping.target_pose``) in the loop: the operator's hand moves in the VR frame so
      that, mapped, it gives the intended command (the operator's model of the mapping is exact);
      the tracker's offset and noise are added in the VR frame (metres of hand motion) and mapped
      with it, so in the robot frame they are scaled by mapping_gamma. p_0^r is the trial's start,
      p_0^h the VR origin, orientation the identity (positions only).
    mapping_gamma: 1.0, > 0. gamma of eq 4 (paper 000 prints no value: OUR VALUE).
    mirror: 0 (off) or 1. The operator faces the robot and the mapping mirrors left-right: robot
      y = +VR x instead of eq 1's -VR x (a reflection in place of R_r^b). Paper 001's operator
      stands facing the robot (Sec. IV; its correspondence was recorded by a demonstrator mimicking
      the robot arm); paper 000's wears a headset looking through the robot's camera (no mirror).
      With the exact inverse mapping the operator keeps, mirroring changes only the frame in which
      hand-frame errors act (isotropic noise and offsets are unchanged by it); a facing operator's
      view is set by view_azimuth = pi. Used only with vr_mapping = 1.
    """

    noise_std: float = 0.0
    dropout_prob: float = 0.0
    dropout_duration: float = 0.0
    offset_std: float = 0.0
    sample_rate: float = 0.0
    vr_mapping: float = 0.0
    mapping_gamma: float = 1.0
    mirror: float = 0.0


def ideal_device() -> DeviceParams:
    """No noise, no dropouts, no offset, a sample every control step (demonstrations)."""
    return DeviceParams()


def vr_controller() -> DeviceParams:
    """HTC Vive controller, as in paper 000.

    noise_std 1e-3 m: Vive tracking precision is about a millimetre or below (Niehorster, Li &
      Lappe 2017, i-Perception 8(3)).
    dropout_prob 0: lighthouse tracking rarely loses a controller in view (OUR ASSUMPTION).
    offset_std 0: paper 000 maps hand displacements from the start pose (eq 3-5), so a constant
      offset of the tracking frame cancels.
    sample_rate 90 Hz: the Vive's pose/display rate.
    """
    return DeviceParams(noise_std=1e-3, dropout_prob=0.0, dropout_duration=0.0, offset_std=0.0, sample_rate=90.0)


def depth_camera() -> DeviceParams:
    """Depth-camera skeleton tracking (Kinect with OpenNI), as in paper 001.

    noise_std 0.02 m: Kinect v1/v2 skeleton joint positions scatter by 1-3 cm (Obdrzalek et al.
      2012, EMBC; Wang et al. 2015, ICHI); the middle of that range.
    dropout_prob 0.05, dropout_duration 0.3 s: skeleton trackers lose joints in bursts (self-
      occlusion, fast motion) and repeat the last pose; rate and length are OUR ASSUMPTION.
    offset_std 0.03 m: paper 001 names "the difficulty of calibrating a frame of reference for the
      operator"; skeleton joint accuracy errors are several cm (Obdrzalek et al. 2012); OUR
      ASSUMPTION for the per-trial constant.
    sample_rate 30 Hz: both Kinect generations stream skeletons at 30 frames per second.
    """
    return DeviceParams(noise_std=0.02, dropout_prob=0.05, dropout_duration=0.3, offset_std=0.03, sample_rate=30.0)


# ---------------------------------------------------------------------------------------------
# the range of every field (checked at the Python boundary only)


class Range(NamedTuple):
    """The allowed values of one field: lo .. hi (open ends as flagged), or one of ``choices``."""

    lo: float = 0.0
    hi: float = float("inf")
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()


_POS = Range(0.0, lo_open=True)
_NONNEG = Range(0.0)
_UNIT = Range(0.0, 1.0)
_SWITCH = Range(choices=(0.0, 1.0))
_LATENCY = Range(0.0, 10.0)

RANGES = {
    OperatorParams: {
        "fitts_a": _POS,
        "fitts_b": _NONNEG,
        "target_width": _POS,
        "speed_cv": _NONNEG,
        "via_std": _NONNEG,
        "bias_std": _NONNEG,
        "singular_radius": _NONNEG,
        "reaction_time": _NONNEG,
        "correction_gain": _NONNEG,
        "max_correction": _POS,
        "tremor_amplitude": _NONNEG,
        "tremor_frequency": _NONNEG,
        "change_prob": _UNIT,
        "change_window_start": _UNIT,
        "change_window_end": _UNIT,
        "delay": _LATENCY,
        "bump_threshold": _NONNEG,
        "bump_fraction": Range(0, 1, lo_open=True),
        "bump_min": _NONNEG,
        "view_azimuth": Range(-2 * math.pi, 2 * math.pi),
        "view_elevation": Range(-math.pi / 2, math.pi / 2),
        "view_distance": _POS,
        "depth_compression": Range(0, 2, lo_open=True),
        "perception_noise_lateral": _NONNEG,
        "perception_noise_depth": _NONNEG,
        "display_latency": _LATENCY,
        "motor_noise_gain": _NONNEG,
        "motor_noise_floor": _NONNEG,
        "device_latency": _LATENCY,
        "fitts_lag_slope": _NONNEG,
        "adaptation_rate": _NONNEG,
        "adaptation_relaxed": _NONNEG,
        "adaptation_stiff": _NONNEG,
        "adaptation_deviation": _POS,
    },
    DeviceParams: {
        "noise_std": _NONNEG,
        "dropout_prob": Range(0.0, 1.0, hi_open=True),
        "dropout_duration": _NONNEG,
        "offset_std": _NONNEG,
        "sample_rate": _NONNEG,
        "vr_mapping": _SWITCH,
        "mapping_gamma": _POS,
        "mirror": _SWITCH,
    },
}
"""The one range definition of every field of OperatorParams and DeviceParams: ``validate`` and the
config schema (``jaxtele.engine.config``, through ``field_error``) read it."""


def _range_text(r: Range) -> str:
    if r.choices:
        return "expected one of " + " or ".join(f"{c:g}" for c in r.choices)
    if math.isinf(r.hi):
        return f"expected {'>' if r.lo_open else '>='} {r.lo}"
    return f"expected a value in {'(' if r.lo_open else '['}{r.lo}, {r.hi}{')' if r.hi_open else ']'}"


def field_error(params_type: type, name: str, value: ArrayLike) -> str | None:
    """The error text (without the field's name) if ``value`` (a float or an array of them) is out of
    the range of field ``name`` of ``params_type`` (OperatorParams or DeviceParams), else None."""
    r = RANGES[params_type][name]
    v = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(v)):
        return f"expected finite values, got {v}"
    if r.choices:
        bad = ~np.isin(v, r.choices)
    else:
        bad = (v <= r.lo if r.lo_open else v < r.lo) | (v >= r.hi if r.hi_open else v > r.hi)
    return f"{_range_text(r)}, got {v}" if np.any(bad) else None


class HandrailParams(NamedTuple):
    """The scene's and the operator habits' parameters (static floats; sources in
    ``jaxtele.sim.handrail``'s module docstring: every one OUR VALUE).

    day_std: 0.05 m, start offset per axis of a recording day; day_rpy_std: 0.15 rad, its wrist
    offset per angle; start_std: 0.01 m, a trial's start scatter within a day; trial_rpy_std: 0.05
    rad; wrist_noise: 0.01 rad per sample (tracker noise); turn_distance: 0.3 m, the wrist turns
    to the grasp over the last turn_distance; singular_push: 0.05 m; switch_radius: 0.04 m;
    grasp_radius: 0.02 m; near_radius: 0.10 m; hold_time: 0.5 s; timeout: 120 s; auto_speed:
    0.2 m/s, the robot's autonomous completion; day_seed: 17; n_days: 10 recording days;
    lift_fraction: 0.5, the shared first leg of every reach (phase 0 of the operator; 0: none)."""

    day_std: float = 0.05
    day_rpy_std: float = 0.15
    start_std: float = 0.01
    trial_rpy_std: float = 0.05
    wrist_noise: float = 0.01
    turn_distance: float = 0.3
    singular_push: float = 0.05
    switch_radius: float = 0.04
    grasp_radius: float = 0.02
    near_radius: float = 0.10
    hold_time: float = 0.5
    timeout: float = 120.0
    auto_speed: float = 0.2
    day_seed: int = 17
    n_days: int = 10
    lift_fraction: float = 0.5
