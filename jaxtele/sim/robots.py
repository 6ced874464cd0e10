"""Robots and scenes: MJCF files under ``assets/`` plus the static metadata the controller needs.

Adding a robot or a scene is one MJCF file and one entry here: a ``RobotSpec`` (which joints form
each arm, their speed limits, the home pose, the gripper) in ``ROBOTS`` and a ``SceneSpec`` (the
XML file, the robot, bodies to weld onto the robot) in ``SCENES``.

Naming conventions the specs rely on (see the XML headers): arm joints and their position
actuators are both named ``<arm>_<joint>``; the end-effector site is ``<arm>_ee`` and the arm's base
frame site ``<arm>_base``; gripper finger joints/actuators are ``<arm>_<finger>``.

A robot of your own (``register_user_scene``): any MJCF file (an absolute path) whose joints,
actuators and sites are named explicitly in a ``RobotSpec`` (``joint_names``, ``actuator_names``,
``ee_sites``, ``base_sites``) instead of by the conventions, registered at run time under a name
derived from the file and the spec (``user:<stem>-<hash>``); the reach recipe does this for
``[robot] mjcf = "my_arm.xml"`` of a config.

``Robot`` and ``Arm`` are frozen dataclasses of Python ints, floats and tuples: hashable, so they
are passed to jitted functions as static arguments (or closed over); they are not pytrees.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib
import io
import math
import os
import sys
import types
import xml.etree.ElementTree as ET
from importlib import resources
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np


class _DropWarpNotice(io.TextIOBase):
    """stdout while mujoco.mjx imports: mujoco-mjx prints "Failed to import warp" (a print, not a
    log record) when its optional warp backend is absent; only those lines are dropped."""

    def __init__(self, out):
        self.out = out
        self.line = ""

    def write(self, text):
        self.line += text
        *lines, self.line = self.line.split("\n")
        for line in lines:
            if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
                self.out.write(line + "\n")
        return len(text)

    def flush(self):
        if self.line and not self.line.startswith("Failed to import"):
            self.out.write(self.line)
        self.line = ""
        self.out.flush()


def mjx_module() -> types.ModuleType:
    """``mujoco.mjx``, imported once without its warp-backend notices on stdout."""
    if "mujoco.mjx" not in sys.modules:
        quiet = _DropWarpNotice(sys.stdout)
        with contextlib.redirect_stdout(quiet):
            importlib.import_module("mujoco.mjx")
        quiet.flush()
    return sys.modules["mujoco.mjx"]


mjx = mjx_module()


@dataclasses.dataclass(frozen=True)
class Arm:
    """Static description of one arm of a loaded scene (indices into that scene's model).

    joint_names: (J,) full joint names; qpos_idx / dof_idx / actuator_idx: (J,) indices of those
    joints in qpos, qvel and of their position actuators in ctrl; jnt_ids: (J,) joint ids;
    ee_site / base_site: site ids; lo, hi: (J,) joint limits [rad]; vel_limit: (J,) [rad/s];
    home: (J,) home joint angles; home_pos (3,), home_quat (4,): the end-effector site's world
    pose at the home pose; gripper_actuator_idx: (F,) finger actuators (empty without a gripper),
    gripper_open / gripper_closed: (F,) finger targets for the two commands.
    """

    name: str
    joint_names: tuple[str, ...]
    jnt_ids: tuple[int, ...]
    qpos_idx: tuple[int, ...]
    dof_idx: tuple[int, ...]
    actuator_idx: tuple[int, ...]
    ee_site: int
    base_site: int
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    vel_limit: tuple[float, ...]
    home: tuple[float, ...]
    home_pos: tuple[float, ...]
    home_quat: tuple[float, ...]
    gripper_actuator_idx: tuple[int, ...] = ()
    gripper_open: tuple[float, ...] = ()
    gripper_closed: tuple[float, ...] = ()

    @property
    def n_joints(self) -> int:
        return len(self.qpos_idx)


@dataclasses.dataclass(frozen=True)
class Robot:
    """Static metadata of a loaded scene's robot.

    robot / scene: names in ROBOTS / SCENES; arms: one Arm per arm, in ROBOTS order;
    nq, nv, nu: model sizes; home_qpos: (nq,) the model's qpos0 with the arms at home and the
    grippers open;
    home_ctrl: (nu,) actuator targets holding that pose with the grippers open;
    mocap_names: names of the scene's mocap bodies in mocap index order (objects, goals).
    """

    robot: str
    scene: str
    arms: tuple[Arm, ...]
    nq: int
    nv: int
    nu: int
    home_qpos: tuple[float, ...]
    home_ctrl: tuple[float, ...]
    mocap_names: tuple[str, ...]

    def arm(self, name: str) -> Arm:
        for a in self.arms:
            if a.name == name:
                return a
        raise ValueError(f"arm: unknown arm {name!r}; this robot has {[a.name for a in self.arms]}")


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """How to read a robot out of a compiled model (see the naming conventions above).

    joints: joint suffixes of one arm, base to tip; vel_limit: (J,) rad/s; home: per arm, (J,)
    home angles; fingers: finger joint suffixes (empty: no gripper); finger_open / finger_closed:
    finger joint targets. Explicit names instead of the conventions (a user's MJCF): joint_names,
    actuator_names: per arm, (J,) full names (actuators default to the joints' names); ee_sites,
    base_sites: per arm, a site name (base "": none).
    """

    name: str
    arms: tuple[str, ...]
    joints: tuple[str, ...]
    vel_limit: tuple[float, ...]
    home: tuple[tuple[float, ...], ...]
    fingers: tuple[str, ...] = ()
    finger_open: tuple[float, ...] = ()
    finger_closed: tuple[float, ...] = ()
    joint_names: tuple[tuple[str, ...], ...] = ()
    actuator_names: tuple[tuple[str, ...], ...] = ()
    ee_sites: tuple[str, ...] = ()
    base_sites: tuple[str, ...] = ()

    def _joints_of(self, i: int, arm: str) -> tuple:
        return tuple(self.joint_names[i]) if self.joint_names else tuple(f"{arm}_{j}" for j in self.joints)

    def build(self, m: mujoco.MjModel, scene: str) -> Robot:
        qpos = np.array(m.qpos0, dtype=np.float64)
        adr = lambda names: [m.jnt_qposadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names]
        for i, (arm, home) in enumerate(zip(self.arms, self.home)):
            qpos[adr(self._joints_of(i, arm))] = home
            qpos[adr(f"{arm}_{f}" for f in self.fingers)] = self.finger_open
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        arms = tuple(self._arm(m, d, i, arm, home) for i, (arm, home) in enumerate(zip(self.arms, self.home)))
        ctrl = np.zeros(m.nu)
        for a in arms:
            ctrl[list(a.actuator_idx)] = a.home
            ctrl[list(a.gripper_actuator_idx)] = a.gripper_open
        mocap = [""] * m.nmocap
        for b in range(m.nbody):
            if m.body_mocapid[b] >= 0:
                mocap[m.body_mocapid[b]] = m.body(b).name
        return Robot(
            robot=self.name,
            scene=scene,
            arms=arms,
            nq=m.nq,
            nv=m.nv,
            nu=m.nu,
            home_qpos=tuple(map(float, qpos)),
            home_ctrl=tuple(map(float, ctrl)),
            mocap_names=tuple(mocap),
        )

    def _arm(self, m: mujoco.MjModel, d: mujoco.MjData, i: int, arm: str, home) -> Arm:
        names = self._joints_of(i, arm)
        jnt = tuple(_id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names)
        for n, j in zip(names, jnt):
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"{self.name}: arm joint {n!r} must be a hinge")
        act_names = tuple(self.actuator_names[i]) if self.actuator_names else names
        act = tuple(_actuator_of(m, a, j, n) for a, n, j in zip(act_names, names, jnt))
        ee_name = self.ee_sites[i] if self.ee_sites else f"{arm}_ee"
        ee = _id(m, mujoco.mjtObj.mjOBJ_SITE, ee_name)
        # The Jacobian in control.py sums over these joints only: each must move the end effector.
        ancestors = set()
        b = int(m.site_bodyid[ee])
        while b > 0:
            ancestors.add(b)
            b = int(m.body_parentid[b])
        for n, j in zip(names, jnt):
            if int(m.jnt_bodyid[j]) not in ancestors:
                raise ValueError(f"{self.name}: joint {n!r} is not on the chain of site {ee_name}")
        fingers = tuple(f"{arm}_{f}" for f in self.fingers)
        f_act = tuple(_actuator_of(m, n, _id(m, mujoco.mjtObj.mjOBJ_JOINT, n), n) for n in fingers)
        base_name = self.base_sites[i] if self.base_sites else f"{arm}_base"
        base = _id(m, mujoco.mjtObj.mjOBJ_SITE, base_name) if base_name else -1
        home_quat = np.zeros(4)
        mujoco.mju_mat2Quat(home_quat, d.site_xmat[ee])
        return Arm(
            name=arm,
            joint_names=names,
            jnt_ids=jnt,
            qpos_idx=tuple(int(m.jnt_qposadr[j]) for j in jnt),
            dof_idx=tuple(int(m.jnt_dofadr[j]) for j in jnt),
            actuator_idx=act,
            ee_site=ee,
            base_site=base,
            lo=tuple(float(m.jnt_range[j, 0]) for j in jnt),
            hi=tuple(float(m.jnt_range[j, 1]) for j in jnt),
            vel_limit=tuple(map(float, self.vel_limit)),
            home=tuple(map(float, home)),
            home_pos=tuple(map(float, d.site_xpos[ee])),
            home_quat=tuple(map(float, home_quat)),
            gripper_actuator_idx=f_act,
            gripper_open=tuple(map(float, self.finger_open)),
            gripper_closed=tuple(map(float, self.finger_closed)),
        )


class SceneSpec(NamedTuple):
    """xml: file under assets/ (it <include>s the robot's file); robot: key of ROBOTS;
    attach: (body, parent) pairs: the scene's top-level ``body`` is moved under ``parent`` with its
    pose read as relative to ``parent`` (welds objects to the robot without joints or constraints);
    dynamics: None, or the timestep [s] of the scene's dynamics-only model (``dynamics_scene``)."""

    xml: str
    robot: str
    attach: tuple[tuple[str, str], ...] = ()
    dynamics: float | None = None


_DEG = math.pi / 180.0

ROBOTS: dict[str, RobotSpec] = {
    # Speeds: UR3 data sheet, 180 deg/s base/shoulder/elbow, 360 deg/s wrists.  Home: gripper
    # pointing down about 0.3 m in front of each base (the right arm's pan/wrist 3 turned by
    # -0.72 rad so that its tool sits mirror-wise to the left's, 0.41 m off the centre line).
    "ur3_dual": RobotSpec(
        name="ur3_dual",
        arms=("left", "right"),
        joints=("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"),
        vel_limit=(180 * _DEG,) * 3 + (360 * _DEG,) * 3,
        home=(
            (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0),
            (-0.72, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, -0.72),
        ),
        fingers=("finger_a", "finger_b"),
        finger_open=(0.0425, 0.0425),
        finger_closed=(0.0, 0.0),
    ),
    # Speeds: Baxter URDF velocity limits (2.5 rad/s S0..E1, 5.0 rad/s W0..W2).  Home: the
    # baxter_interface neutral pose.
    "baxter_dual": RobotSpec(
        name="baxter_dual",
        arms=("left", "right"),
        joints=("s0", "s1", "e0", "e1", "w0", "w1", "w2"),
        vel_limit=(2.5,) * 4 + (5.0,) * 3,
        home=((0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0),) * 2,
    ),
    # Barrett WAM 7-DoF with a BH8-280-like hand (wam.xml; paper 002).  Speeds: 2 rad/s for J1-J4 and
    # 4 rad/s for the wrist (OUR VALUES: Barrett publishes no per-joint limits; libbarrett's default
    # velocity limits are of this order).  Home: the tool pointing down in front of the robot.
    # Fingers: 0 open, 1.2 rad closed (the BH8 flexes 0..2.44 rad; 1.2 closes on the cap's handle).
    "wam": RobotSpec(
        name="wam",
        arms=("wam",),
        joints=tuple(f"j{i}" for i in range(1, 8)),
        vel_limit=(2.0,) * 4 + (4.0,) * 3,
        home=((0.0, 0.6, 0.0, 1.8, 0.0, 0.75, 0.0),),
        fingers=("f1", "f2", "f3"),
        finger_open=(0.0, 0.0, 0.0),
        finger_closed=(1.2, 1.2, 1.2),
    ),
}

SCENES: dict[str, SceneSpec] = {
    "ur3_dual": SceneSpec("ur3_dual.xml", "ur3_dual"),
    "baxter_dual": SceneSpec("baxter_dual.xml", "baxter_dual"),
    "reach": SceneSpec("scene_reach.xml", "ur3_dual"),
    "peg_in_hole": SceneSpec(
        "scene_peg_in_hole.xml", "ur3_dual", attach=(("peg", "right_gripper"), ("slot", "left_gripper"))
    ),
    "peg_in_hole_contact": SceneSpec(
        "scene_peg_in_hole_contact.xml", "ur3_dual", attach=(("peg", "right_gripper"), ("slot", "left_gripper"))
    ),
    "pointing": SceneSpec("scene_pointing.xml", "baxter_dual"),
    "collimator": SceneSpec("collimator.xml", "wam"),
}


def register_user_scene(mjcf: str | os.PathLike, spec: RobotSpec) -> str:
    """Register a user's MJCF file (its robot read by ``spec``, explicit names allowed) as a scene;
    returns its name in ``SCENES`` (``user:<stem>-<hash of the file's bytes and the spec>``; the
    same file and spec give the same name). The file is checked by compiling it and reading the
    robot (ValueError naming what is missing)."""
    path = os.path.abspath(os.fspath(mjcf))
    if not os.path.isfile(path):
        raise ValueError(f"[robot] mjcf: no file {path!r}")
    if not isinstance(spec, RobotSpec):
        raise ValueError(f"spec: expected a RobotSpec, got {type(spec).__name__}")
    with open(path, "rb") as f:
        digest = hashlib.sha256(f.read() + repr(spec).encode()).hexdigest()[:12]
    name = f"user:{os.path.splitext(os.path.basename(path))[0]}-{digest}"
    if name in SCENES:
        return name
    try:
        m = mujoco.MjModel.from_xml_path(path)
    except Exception as e:  # noqa: BLE001 - MuJoCo's compiler raises a ValueError or its own error
        raise ValueError(f"[robot] mjcf: {path} does not compile ({e})") from None
    robot_key = f"{name}/robot"
    try:
        spec.build(m, name)
    except ValueError as e:
        raise ValueError(f"[robot] {path}: {e}") from None
    ROBOTS[robot_key] = spec
    SCENES[name] = SceneSpec(path, robot_key)
    return name


def load_mj_model(name: str) -> mujoco.MjModel:
    """The compiled CPU model of scene ``name`` (a key of SCENES)."""
    spec = _scene_spec(name)
    if os.path.isabs(spec.xml) and spec.dynamics is None:  # a user's file (register_user_scene)
        return mujoco.MjModel.from_xml_path(spec.xml)
    with resources.as_file(resources.files("jaxtele.sim") / "assets" / spec.xml) as path:
        mj = mujoco.MjSpec.from_file(str(path))
        root = ET.parse(path).getroot() if spec.attach else None
    for child, parent in spec.attach:
        _weld_body(mj, root, child, parent)
    if spec.dynamics is not None:
        _keep_dynamics(mj, mj.compile(), spec.dynamics)
    return mj.compile()


def dynamics_scene(name: str, timestep: float) -> str:
    """The name of scene ``name``'s dynamics-only model at ``timestep`` [s], registered in
    ``SCENES`` on the first call ("<name>+dynamics@<timestep>").

    The model moves as the scene's does and computes less per step: its geoms are dropped (each
    body keeps the mass and inertia they gave it), so are its lights and its mocap bodies (with
    their sites: the goals and markers a loop places for display); gravity compensation of every
    moving body is folded into gravity off; the contact code is disabled, and so is the constraint
    code when the model has no constraint rows (no equality, no enabled limit, no friction loss).
    Scenes where that would change the motion are refused (ValueError): geoms that can collide,
    equality constraints (they may hold a mocap body), moving bodies without full gravity
    compensation beside ones with it, gravity compensation through the actuators, and mocap
    bodies before other bodies (their removal would renumber the robot's bodies). Its robot
    metadata indexes the reduced model (``load_scene``)."""
    base = _scene_spec(name)
    if base.dynamics is not None:
        raise ValueError(f"name: {name!r} is a dynamics-only scene already")
    timestep = float(timestep)
    if not (math.isfinite(timestep) and timestep > 0):
        raise ValueError(f"timestep: expected a positive number of seconds, got {timestep!r}")
    reduced = f"{name}+dynamics@{timestep:.9g}"
    if reduced not in SCENES:
        SCENES[reduced] = base._replace(dynamics=timestep)
        try:
            load_mj_model(reduced)
        except ValueError:
            del SCENES[reduced]
            raise
    return reduced


def _keep_dynamics(spec: mujoco.MjSpec, m: mujoco.MjModel, timestep: float) -> None:
    # m: spec compiled as it is; spec is edited in place into the dynamics-only model
    pairs = np.bitwise_and.outer(m.geom_contype, m.geom_conaffinity)
    if (pairs | pairs.T).any() and not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT:
        raise ValueError("scene: its geoms can collide, so its dynamics need them")
    if m.neq:
        raise ValueError("scene: it has equality constraints; only a scene without them is reduced")
    if m.jnt_actgravcomp.any():
        raise ValueError("scene: gravity compensation through actuators is not folded into gravity")
    mocap = m.body_mocapid >= 0
    moving = (m.body_weldid != 0) & ~mocap  # mocap bodies are placed, not simulated
    gravcomp = m.body_gravcomp[moving]
    fold = bool(moving.any() and np.all(gravcomp == 1.0))
    if not fold and gravcomp.any():
        raise ValueError("scene: moving bodies with partial gravity compensation")
    if mocap.any() and (~mocap[int(np.argmax(mocap)) :]).any():
        raise ValueError("scene: mocap bodies before other bodies")
    for body in spec.bodies:
        if body.name == "world":
            continue
        i = m.body(body.name).id
        body.explicitinertial = True
        body.mass = m.body_mass[i]
        body.ipos = m.body_ipos[i]
        body.iquat = m.body_iquat[i]
        body.inertia = m.body_inertia[i]
        body.fullinertia = [np.nan] * 6  # the compiled principal inertia replaces a full one
        if fold:
            body.gravcomp = 0.0
    for element in list(spec.geoms) + list(spec.lights):
        spec.delete(element)
    for body in list(spec.bodies):
        if body.name != "world" and body.mocap:
            spec.delete(body)
    if fold:
        spec.option.gravity = [0.0, 0.0, 0.0]
    off = mujoco.mjtDisableBit
    spec.option.disableflags |= off.mjDSBL_CONTACT
    limits = m.jnt_limited.any() or m.tendon_limited.any()
    if not ((limits and not m.opt.disableflags & off.mjDSBL_LIMIT) or m.dof_frictionloss.any()):
        spec.option.disableflags |= off.mjDSBL_CONSTRAINT
    spec.option.timestep = timestep


@functools.cache
def load_scene(name: str) -> tuple[mujoco.MjModel, mjx.Model, Robot]:
    """Load scene ``name`` once: returns (mj_model, mjx_model, robot).

    mj_model: mujoco.MjModel (CPU); mjx_model: the same put on the default device once with
    mjx.put_model; robot: Robot metadata.  Unknown names raise ValueError listing the scenes.
    """
    mj_model = load_mj_model(name)
    robot = ROBOTS[SCENES[name].robot].build(mj_model, name)
    # concrete arrays even when the first call comes from inside a jit trace: the cache outlives it
    with jax.ensure_compile_time_eval():
        mjx_model = mjx.put_model(mj_model)
    return mj_model, mjx_model, robot


def home_data(mjx_model: mjx.Model, robot: Robot) -> mjx.Data:
    """mjx.Data with qpos at the home pose, zero velocity and ctrl holding it (grippers open).

    Derived quantities (xpos, site_xpos, ...) are filled by the first mjx.step / mjx.forward.
    """
    d = mjx.make_data(mjx_model)
    # jnp, not np: MJX treats NumPy arrays as static, and kinematics fails on a NumPy qpos
    return d.replace(
        qpos=jnp.asarray(robot.home_qpos, dtype=d.qpos.dtype), ctrl=jnp.asarray(robot.home_ctrl, dtype=d.ctrl.dtype)
    )


def _scene_spec(name) -> SceneSpec:
    if not isinstance(name, str) or name not in SCENES:
        raise ValueError(f"scene: unknown scene {name!r}; available: {sorted(SCENES)}")
    return SCENES[name]


def _id(m, obj, name: str) -> int:
    i = mujoco.mj_name2id(m, obj, name)
    if i < 0:
        kind = mujoco.mjtObj(obj).name.removeprefix("mjOBJ_").lower()
        raise ValueError(f"model has no {kind} named {name!r}")
    return int(i)


def _actuator_of(m, name: str, jnt: int, joint: str) -> int:
    a = _id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
    if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or m.actuator_trnid[a, 0] != jnt:
        raise ValueError(f"actuator {name!r} must drive joint {joint!r}")
    return a


def _weld_body(spec: mujoco.MjSpec, root: ET.Element, child: str, parent: str) -> None:
    # MJCF cannot add children to a body defined in an included file, so the scene writes the body
    # at top level and it is moved here: copied on its own (hence without the scene's defaults)
    # from a one-body spec into a frame of the parent, then the original is deleted.
    el = root.find(f"./worldbody/body[@name='{child}']")
    if el is None or spec.body(parent) is None:
        raise ValueError(f"attach: scene needs a top-level body {child!r} and a body {parent!r}")
    src = mujoco.MjSpec.from_string(
        "<mujoco><worldbody>" + ET.tostring(el, encoding="unicode") + "</worldbody></mujoco>"
    )
    spec.delete(spec.body(child))
    prefix = "__attached__"  # an empty prefix makes MuJoCo warn; strip it afterwards
    spec.body(parent).add_frame().attach_body(src.body(child), prefix, "")
    for group in (spec.bodies, spec.geoms, spec.sites):
        for e in group:
            if e.name.startswith(prefix):
                e.name = e.name[len(prefix) :]
