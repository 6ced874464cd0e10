"""Action effects and a scripted expert for the expert action recommender (paper 004, sections III-B, V).

Action effects (pure JAX functions on poses, 4x4 homogeneous matrices in the robot base frame)
-------------------------------------------------------------------------------------------
``teleop_target``: the controller's relative motion (dp (3,), dR (3, 3), both in the base frame)
applied to the tool pose at the action's start; in Sensitive mode both are scaled by 1/4 (the
rotation by scaling its axis-angle). Each active flag holds one degree of freedom at its start
value (a virtual fixture): x, y, z of the tool tip, and roll, pitch, yaw of the tool orientation
relative to ``HOME_ROT`` (tool axis down; extrinsic x-y-z angles about the base axes; measured
relative to home so that the usual tool-down poses are far from the gimbal lock).
``snap_target``: the tool axis (R_wt.x, as in paper 004) turned onto the plane normal or its
negative, whichever is closer, by the smallest rotation, and the tool tip put d_s = 3 cm from the
plane on the line through its projection on the plane (the projection stays fixed).

Scripted expert (``demonstration``)
-----------------------------------
Three table-top tasks like the paper's, each in a randomised cluttered scene of boxes and
cylinders: ``jar`` (approach, snap to the lid, descend, grasp, 1-3 twist/regrasp cycles, lift,
put aside; distractor jars with nearly parallel lids), ``animal`` (6-8 pieces, each: approach,
optional yaw alignment, grasp, lift, carry, snap to the tilted puzzle board, fine alignment,
release), ``erase`` (grasp the eraser, carry it to a tilted whiteboard, snap to it, 1-3 wiping
strokes in the board's plane, retreat). The expert takes a random variant of its choice with
probability ``p_variant`` (one flag or the sensitivity flipped), as a human expert is not
deterministic. Before each action the wrist camera's point cloud is sampled
(``jaxtele.methods.planes.sample_scene``), planes are extracted, and the Table I context and Table II
plane features are recorded with the action.

Snap labels follow the task's intent, not the plane features: each task names the physical
surface it needs (the target jar's lid, the puzzle board, the whiteboard), and every scene holds
competing near-parallel planes (other jars' lids at the target's height, a second tilted board, a
second panel beside the whiteboard) that change from scene to scene. The person selects a plane
as in paper 004's menu (``click_plane``): they aim at a random point of the intended surface among
the extracted planes that mostly lie on it, and their click lands ``click_sigma`` off it (OUR
VALUE: 1 cm in the scene, a few pixels on the menu's image at the wrist camera's 0.2-0.5 m;
paper 004 reports no pointing data); the plane under the cursor is selected. A click on another
plane snaps there; the person sees the wrong plane highlighted and selects again (each selection
is a recorded snap, at most ``MAX_CLICKS``). When no extracted plane lies mostly on the intended
surface, the person aligns by a Sensitive free teleop instead. Which samples lie on the surface is
geometry (within 3 sensor sigma of the face, inside its outline), never a plane feature.
Motions are kinematic: the tool reaches each action's target (the lead runs these effects in the
MJX arena).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from scipy.spatial.transform import Rotation

from jaxtele.core import _validate
from jaxtele.methods import defaults, planes, sap, trajectory_features

__all__ = [
    "HOME_ROT",
    "D_SNAP",
    "TOOL_OFFSET",
    "TASKS",
    "SPLITS",
    "CLICK_SIGMA",
    "MAX_CLICKS",
    "rpy_from_rot",
    "rot_from_rpy",
    "log_rot",
    "exp_rot",
    "teleop_target",
    "snap_target",
    "Surface",
    "on_surface",
    "intended_planes",
    "click_plane",
    "Demo",
    "World",
    "demonstration",
    "dataset",
    "stack",
]

# Tool axis (x) pointing down: columns x = -z_base, y = y_base, z = x_base.
HOME_ROT = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
D_SNAP = 0.03
TOOL_OFFSET = 0.15  # flange to tool tip along the tool axis (m)
CAMERA_BACK = 0.20  # wrist camera behind the tool tip along the tool axis (m)
MAX_BOXES, MAX_CYLINDERS = 16, 8
SENSOR_NOISE = 0.002  # m, the wrist camera's per-axis noise (OUR VALUE)
# Plane extraction for the 8,192-point wrist-camera clouds, with Feng et al.'s refinement.
EXTRACTION = dict(cell_size=0.03, min_cell_points=4, min_plane_points=20, mse_threshold=2.5e-5, refine=2)
CLICK_SIGMA = defaults.CLICK_SIGMA  # m, the person's click error per axis across the view (OUR VALUE; module docstring)
MAX_CLICKS = 3  # selections before the person gives up on snapping (OUR VALUE)
TASKS = ("jar", "animal", "erase")
SPLITS = {"jar": (25, 5, 9), "animal": (4, 1, 2), "erase": (15, 4, 6)}  # Table III

# Teleop parameter lists [s, x, y, z, roll, pitch, yaw]; 1 = Sensitive / On (held).
FREE = (0, 0, 0, 0, 0, 0, 0)
TRANSLATE = (0, 0, 0, 0, 1, 1, 1)
Z_ONLY = (0, 1, 1, 0, 1, 1, 1)
Z_ONLY_FINE = (1, 1, 1, 0, 1, 1, 1)
YAW_ONLY = (0, 1, 1, 1, 1, 1, 0)
XY_ONLY = (0, 0, 0, 1, 1, 1, 1)
XY_ONLY_FINE = (1, 0, 0, 1, 1, 1, 1)


# the tool's orientation as extrinsic x-y-z angles (roll, pitch, yaw), R = Rz(yaw) Ry(pitch) Rx(roll):
# the convention of the trajectory features, and their implementation
rpy_from_rot = trajectory_features.rpy_from_rotation
rot_from_rpy = trajectory_features.rotation_from_rpy


def log_rot(R: jax.Array) -> jax.Array:
    """Rotation matrix -> axis * angle (3,), for angles < pi."""
    c = jnp.clip((jnp.trace(R) - 1) / 2, -1.0, 1.0)
    theta = jnp.arccos(c)
    v = jnp.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = jnp.sin(theta)
    scale = jnp.where(s > 1e-8, theta / (2 * jnp.where(s > 1e-8, s, 1.0)), 0.5)
    return v * scale


def exp_rot(w: jax.Array) -> jax.Array:
    """Axis * angle (3,) -> rotation matrix (Rodrigues)."""
    theta = jnp.linalg.norm(w)
    safe = jnp.where(theta > 1e-12, theta, 1.0)
    k = w / safe
    zero = jnp.zeros((), k.dtype)
    K = jnp.array([[zero, -k[2], k[1]], [k[2], zero, -k[0]], [-k[1], k[0], zero]])
    eye = jnp.eye(3, dtype=k.dtype)
    R = eye + jnp.sin(theta) * K + (1 - jnp.cos(theta)) * K @ K
    return jnp.where(theta > 1e-12, R, eye)


@jax.jit
def teleop_target(start: ArrayLike, dp: ArrayLike, dR: ArrayLike, params: ArrayLike) -> jax.Array:
    """Target tool pose (4, 4) of teleop(params (7,)) after controller motion dp (3,), dR (3, 3)
    relative to the action's start pose ``start`` (4, 4); see the module docstring."""
    params = jnp.asarray(params)
    scale = jnp.where(params[0] == 1, 0.25, 1.0)
    R0, p0 = start[:3, :3], start[:3, 3]
    p = p0 + scale * dp
    R = exp_rot(scale * log_rot(dR)) @ R0
    held = params[1:] == 1
    p = jnp.where(held[:3], p0, p)
    home = jnp.asarray(HOME_ROT, R.dtype)
    a0 = rpy_from_rot(R0 @ home.T)
    a = jnp.where(held[3:], a0, rpy_from_rot(R @ home.T))
    R = rot_from_rpy(a).astype(R.dtype) @ home
    return planes.pose(R, p)


@jax.jit
def snap_target(tool: ArrayLike, normal: ArrayLike, centroid: ArrayLike, d_s: ArrayLike = D_SNAP) -> jax.Array:
    """Tool pose (4, 4) after snap to the plane (normal (3,), centroid (3,)); module docstring."""
    R, p = tool[:3, :3], tool[:3, 3]
    axis = R[:, 0]
    n = normal / jnp.linalg.norm(normal)
    n = jnp.where(jnp.dot(axis, n) >= 0, n, -n)
    w = jnp.cross(axis, n)
    s, c = jnp.linalg.norm(w), jnp.clip(jnp.dot(axis, n), -1.0, 1.0)
    rot = exp_rot(w / jnp.where(s > 1e-12, s, 1.0) * jnp.arctan2(s, c))
    proj = p - jnp.dot(p - centroid, n) * n
    return planes.pose(rot @ R, proj - d_s * n)


# ---------------------------------------------------------------------------------------------
# The person's plane selection


class Surface(NamedTuple):
    """A planar face of the scene: unit normal (3,), a point on it (3,), axes (3, 2) spanning it,
    half extents (2,) along them (a rectangle) or, with ``radius`` > 0, a disc about ``point``."""

    normal: np.ndarray
    point: np.ndarray
    axes: np.ndarray
    half: np.ndarray
    radius: float = 0.0


def on_surface(points: ArrayLike, surface: Surface, tol: float = 3 * SENSOR_NOISE) -> np.ndarray:
    """(N,) bool: the samples points (N, 3) within ``tol`` of the face's plane and inside its
    outline (widened by ``tol``): the face's own samples, by geometry."""
    rel = np.asarray(points, float) - surface.point
    near = np.abs(rel @ surface.normal) <= tol
    uv = rel @ surface.axes
    if surface.radius > 0:
        return near & (np.linalg.norm(uv, axis=1) <= surface.radius + tol)
    return near & np.all(np.abs(uv) <= surface.half + tol, axis=1)


def intended_planes(point_plane: ArrayLike, on: ArrayLike, n_planes: int, share: float = 0.5) -> np.ndarray:
    """(P,) bool: the extracted planes with at least ``share`` of their supporting points on the
    intended surface (on (N,) bool; point_plane (N,) slots or -1): the outlines a person would
    accept as that surface."""
    lab = np.asarray(point_plane)
    n = np.bincount(lab[lab >= 0], minlength=n_planes)[:n_planes]
    hit = np.bincount(lab[(lab >= 0) & on], minlength=n_planes)[:n_planes]
    return (n > 0) & (hit >= share * np.maximum(n, 1))


def click_plane(
    rng: np.random.Generator,
    points: ArrayLike,
    point_plane: ArrayLike,
    on: ArrayLike,
    camera_pos: ArrayLike,
    click_sigma: float,
    n_planes: int,
) -> int:
    """The plane slot a person selects when they mean the surface whose samples are ``on`` (N,):
    they aim at a random sample of the surface inside a plane that mostly lies on it
    (``intended_planes``), the click lands ``click_sigma`` (m, per axis, across the line of sight)
    off it, and the plane whose supporting point is closest in angle to the click, seen from
    camera_pos (3,), is selected. -1: no extracted plane lies mostly on the surface."""
    lab = np.asarray(point_plane)
    pts = np.asarray(points, float)
    ok = intended_planes(lab, on, n_planes)
    target = np.flatnonzero(on & (lab >= 0) & ok[np.maximum(lab, 0)])
    if target.size == 0:
        return -1
    aim = pts[target[int(rng.integers(target.size))]]
    ray = aim - camera_pos
    ray = ray / np.linalg.norm(ray)
    u = np.cross(ray, [1.0, 0, 0] if abs(ray[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    click = aim + click_sigma * (rng.normal() * u + rng.normal() * np.cross(ray, u))
    d = click - camera_pos
    d /= np.linalg.norm(d)
    cand = np.flatnonzero(lab >= 0)
    v = pts[cand] - camera_pos
    cos = (v @ d) / np.linalg.norm(v, axis=1)
    return int(lab[cand[int(np.argmax(cos))]])


# ---------------------------------------------------------------------------------------------
# The scripted expert


class Demo(NamedTuple):
    """One demonstration of T actions (P plane slots).

    x (T, 34) Table I contexts; plane_sap (T, P, 15), plane_rnn (T, P, 9) Table II features;
    plane_valid (T, P); labels (T,) flat action indices (``jaxtele.methods.sap``); tool (T, 4, 4) the tool
    pose at each action's start; task: index into TASKS.
    """

    x: np.ndarray
    plane_sap: np.ndarray
    plane_rnn: np.ndarray
    plane_valid: np.ndarray
    labels: np.ndarray
    tool: np.ndarray
    task: int


class World:
    """Mutable simulation state of one demonstration (NumPy; only the expert's bookkeeping): the
    scene's boxes and cylinders, the tool pose, the gripper, the held object, the action history
    and the recorded actions (``records``: context, plane features, plane validity, label, start
    tool pose). ``teleop`` and ``snap`` act as the expert and record what they do; ``observe`` is
    the wrist camera's view (cloud, planes, features)."""

    def __init__(self, rng, n_points, max_planes):
        self.rng = rng
        self.boxes: list = []  # [center, rot, half]
        self.cyls: list = []  # [center, rot, radius, half_height]
        self.tool = planes.pose(jnp.asarray(HOME_ROT), jnp.array([0.45, 0.0, 0.35]))
        self.tool = np.asarray(self.tool)
        self.q_g = 0.0
        self.held = None  # ("box" | "cyl", index, tool^-1 @ object pose)
        self.hist_type = [-1] * sap.ETA
        self.hist_delta = [np.zeros(3)] * sap.ETA
        self.records: list = []
        self.n_points, self.max_planes = n_points, max_planes
        self.key = jax.random.PRNGKey(int(rng.integers(2**31)))
        self.p_variant = 0.1
        self.click_sigma = CLICK_SIGMA

    # scene
    def add_box(self, center: ArrayLike, half: ArrayLike, rot: ArrayLike | None = None) -> int:
        self.boxes.append(
            [np.asarray(center, float), np.eye(3) if rot is None else np.asarray(rot), np.asarray(half, float)]
        )
        return len(self.boxes) - 1

    def add_cyl(self, center: ArrayLike, radius: float, half_height: float) -> int:
        self.cyls.append([np.asarray(center, float), np.eye(3), float(radius), float(half_height)])
        return len(self.cyls) - 1

    def scene(self) -> planes.Scene:
        """The scene padded to MAX_BOXES / MAX_CYLINDERS (absent slots), so that every
        demonstration shares one compilation of the point-cloud sampler."""
        nb, nc = len(self.boxes), len(self.cyls)
        if nb > MAX_BOXES or nc > MAX_CYLINDERS:
            raise ValueError(f"scene: {nb} boxes / {nc} cylinders exceed {MAX_BOXES} / {MAX_CYLINDERS}")
        b = self.boxes + [[np.zeros(3), np.eye(3), np.full(3, 1e-3)]] * (MAX_BOXES - nb)
        c = self.cyls + [[np.zeros(3), np.eye(3), 1e-3, 1e-3]] * (MAX_CYLINDERS - nc)
        return planes.Scene(
            planes.Boxes(
                jnp.asarray(np.stack([v[0] for v in b])),
                jnp.asarray(np.stack([v[1] for v in b])),
                jnp.asarray(np.stack([v[2] for v in b])),
                jnp.asarray(np.arange(MAX_BOXES) < nb),
            ),
            planes.Cylinders(
                jnp.asarray(np.stack([v[0] for v in c])),
                jnp.asarray(np.stack([v[1] for v in c])),
                jnp.asarray(np.array([v[2] for v in c])),
                jnp.asarray(np.array([v[3] for v in c])),
                jnp.asarray(np.arange(MAX_CYLINDERS) < nc),
            ),
        )

    def camera(self) -> np.ndarray:
        R = self.tool[:3, :3]
        cam = np.eye(4)
        cam[:3, :3] = np.stack([R[:, 1], R[:, 2], R[:, 0]], axis=1)  # viewing along the tool axis
        cam[:3, 3] = self.tool[:3, 3] - CAMERA_BACK * R[:, 0]
        return cam

    def flange(self) -> np.ndarray:
        T = self.tool.copy()
        T[:3, 3] = T[:3, 3] - TOOL_OFFSET * T[:3, 0]
        return T

    # perception and recording
    def observe(self) -> dict:
        self.key, k = jax.random.split(self.key)
        cam = self.camera()
        pts, mask = planes.sample_scene(
            k, self.scene(), self.n_points, cam, fov=np.radians(100), max_range=1.2, noise=SENSOR_NOISE
        )
        found, labels = planes.extract_planes(pts, mask, cam[:3, 3], max_planes=self.max_planes, **EXTRACTION)
        x = sap.context_features(
            self.q_g, self.tool[:3, 3], cam[:3, 3], pts, mask, np.array(self.hist_type), np.stack(self.hist_delta)
        )
        eye = np.eye(4)
        return dict(
            planes=found,
            x=np.asarray(x),
            points=np.asarray(pts, float),
            mask=np.asarray(mask),
            labels=np.asarray(labels),
            cam=cam[:3, 3],
            sap=np.asarray(planes.plane_features(found, eye, self.flange(), self.tool, "sap")),
            rnn=np.asarray(planes.plane_features(found, eye, self.flange(), self.tool, "rnn")),
        )

    def _record(self, obs, label, a_type, start_tool, start_q):
        self.records.append((obs["x"], obs["sap"], obs["rnn"], np.asarray(obs["planes"].valid), label, start_tool))
        d = self.tool[:3, 3] - start_tool[:3, 3]
        self.hist_type = [a_type] + self.hist_type[:-1]
        self.hist_delta = [np.array([self.q_g - start_q, d[2], np.hypot(d[0], d[1])])] + self.hist_delta[:-1]

    def _move_held(self, before):
        if self.held is None:
            return
        kind, i, rel = self.held
        obj = self.tool @ rel
        store = self.boxes if kind == "box" else self.cyls
        store[i][0] = obj[:3, 3]
        store[i][1] = obj[:3, :3]

    def _object_pose(self, kind, i):
        store = self.boxes if kind == "box" else self.cyls
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = store[i][1], store[i][0]
        return T

    def _variant(self, params):
        params = list(params)
        if self.rng.random() < self.p_variant:
            k = int(self.rng.integers(7))
            params[k] = 1 - params[k]
        return tuple(params)

    # actions
    def teleop(
        self,
        params: Sequence[int],
        goal_pos: ArrayLike | None = None,
        goal_rot: ArrayLike | None = None,
        q_g: float | None = None,
        grasp: tuple | None = None,
        release: bool = False,
    ) -> None:
        """The expert moves the controller towards goal (position (3,), rotation (3, 3)) under teleop
        (params); noise in every DOF (the fixtures remove it from the held ones)."""
        params = self._variant(params)
        obs = self.observe()
        start, start_q = self.tool.copy(), self.q_g
        scale = 0.25 if params[0] == 1 else 1.0
        p0, R0 = start[:3, 3], start[:3, :3]
        gp = p0 if goal_pos is None else np.asarray(goal_pos)
        gR = R0 if goal_rot is None else np.asarray(goal_rot)
        dp = (gp - p0) / scale + self.rng.normal(0, 0.004 / scale, 3)
        w = Rotation.from_matrix(gR @ R0.T).as_rotvec() / scale + self.rng.normal(0, 0.02 / scale, 3)
        if np.linalg.norm(w) > 3.0:
            w = w * 3.0 / np.linalg.norm(w)
        dR = Rotation.from_rotvec(w).as_matrix()
        self.tool = np.asarray(teleop_target(jnp.asarray(start), jnp.asarray(dp), jnp.asarray(dR), jnp.asarray(params)))
        self._move_held(start)
        if q_g is not None:
            self.q_g = float(np.clip(q_g + self.rng.normal(0, 0.01), 0.0, 1.0))
        if grasp is not None:
            self.held = (grasp[0], grasp[1], np.linalg.inv(self.tool) @ self._object_pose(*grasp))
        if release:
            self.held = None
        self._record(obs, sap.teleop_index(params), sap.TELEOP, start, start_q)

    def snap(self, surface: Surface) -> bool:
        """The person selects planes for the intended surface (``click_plane``; each selection a
        recorded snap) until one lies mostly on it, at most MAX_CLICKS times; when the surface
        has no such plane in view, they align by a Sensitive free teleop instead. Returns whether
        the last snap reached the intended surface."""
        for _ in range(MAX_CLICKS):
            obs = self.observe()
            on = on_surface(obs["points"], surface) & obs["mask"]
            j = click_plane(self.rng, obs["points"], obs["labels"], on, obs["cam"], self.click_sigma, self.max_planes)
            if j < 0:
                break
            seen = obs["planes"]
            start, start_q = self.tool.copy(), self.q_g
            self.tool = np.asarray(snap_target(jnp.asarray(start), seen.normal[j], seen.centroid[j]))
            self._move_held(start)
            self._record(obs, sap.N_TELEOP + j, sap.SNAP, start, start_q)
            if intended_planes(obs["labels"], on, self.max_planes)[j]:
                return True
        target = np.asarray(
            snap_target(jnp.asarray(self.tool), jnp.asarray(surface.normal), jnp.asarray(surface.point))
        )
        self.teleop((1, 0, 0, 0, 0, 0, 0), target[:3, 3], target[:3, :3])
        return False

    def goal_above(self, p: ArrayLike, height: float) -> np.ndarray:
        return np.asarray(p) + np.array([0.0, 0.0, height])

    def demo(self, task: str) -> Demo:
        rec = self.records
        return Demo(
            x=np.stack([r[0] for r in rec]).astype(np.float32),
            plane_sap=np.stack([r[1] for r in rec]).astype(np.float32),
            plane_rnn=np.stack([r[2] for r in rec]).astype(np.float32),
            plane_valid=np.stack([r[3] for r in rec]),
            labels=np.array([r[4] for r in rec], np.int32),
            tool=np.stack([r[5] for r in rec]).astype(np.float32),
            task=TASKS.index(task),
        )


def _table_and_clutter(w: World, keep_out, n_clutter):
    w.add_box([0.5, 0.0, -0.02], [0.4, 0.5, 0.02])
    placed = 0
    while placed < n_clutter:
        c = np.array([w.rng.uniform(0.2, 0.85), w.rng.uniform(-0.4, 0.4)])
        if min(np.linalg.norm(c - np.asarray(k)[:2]) for k in keep_out) < 0.15:
            continue
        half = w.rng.uniform([0.015, 0.015, 0.01], [0.06, 0.05, 0.06])
        yaw = w.rng.uniform(0, np.pi)
        w.add_box([c[0], c[1], half[2]], half, Rotation.from_euler("z", yaw).as_matrix())
        placed += 1


def _draw_apart(rng, n, low, high, avoid, min_avoid, min_between):
    """n table positions (2,) drawn uniformly in [low, high] by rejection: farther than min_avoid
    from avoid (2,) and than min_between from each other (the draws of rng are those of a loop
    that redraws one position until it fits)."""
    out: list = []
    while len(out) < n:
        p = np.array([rng.uniform(low[0], high[0]), rng.uniform(low[1], high[1])])
        if np.linalg.norm(p - avoid) > min_avoid and all(np.linalg.norm(p - q) > min_between for q in out):
            out.append(p)
    return out


def _yaw_rot(R, yaw):
    return Rotation.from_euler("z", yaw).as_matrix() @ R


def _jar(w: World):
    rng = w.rng
    c = np.array([rng.uniform(0.4, 0.65), rng.uniform(-0.2, 0.2)])
    r, hh = rng.uniform(0.04, 0.055), rng.uniform(0.05, 0.07)
    # Competing lids: 2-3 other jars 11 cm or more apart, their lids within 2 cm of the target's
    # height (OUR VALUES: near-parallel planes at the same height).
    others = _draw_apart(rng, int(rng.integers(2, 4)), (0.3, -0.3), (0.75, 0.3), c, 0.11, 0.11)
    _table_and_clutter(w, [c, *others], int(rng.integers(2, 5)))
    w.add_cyl([c[0], c[1], hh], r, hh)
    lid = w.add_cyl([c[0], c[1], 2 * hh + 0.01], r + 0.004, 0.01)
    for o in others:
        ohh = hh + rng.uniform(-0.01, 0.01)
        orad = rng.uniform(0.035, 0.05)
        w.add_cyl([o[0], o[1], ohh], orad, ohh)
        w.add_cyl([o[0], o[1], 2 * ohh + 0.01], orad + 0.004, 0.01)
    top = np.array([c[0], c[1], 2 * hh + 0.02])
    lid_top = Surface(np.array([0.0, 0.0, 1.0]), top, np.eye(3)[:, :2], np.zeros(2), r + 0.004)
    tilt = Rotation.from_euler("xy", rng.normal(0, 0.12, 2)).as_matrix() @ HOME_ROT
    w.teleop(FREE if rng.random() < 0.5 else TRANSLATE, w.goal_above(top, 0.12) + rng.normal(0, 0.015, 3), tilt)
    w.snap(lid_top)
    w.teleop(Z_ONLY, w.goal_above(top, 0.03 + rng.uniform(0, 0.02)))
    w.teleop(Z_ONLY_FINE, top + np.array([0, 0, -0.005]), q_g=0.42, grasp=("cyl", lid))
    n_twist = int(rng.choice([1, 2, 3], p=[0.3, 0.4, 0.3]))
    for k in range(n_twist):
        R = w.tool[:3, :3]
        w.teleop(YAW_ONLY, goal_rot=_yaw_rot(R, -rng.uniform(1.0, 1.5)))
        if k < n_twist - 1:
            w.teleop(YAW_ONLY, goal_rot=_yaw_rot(w.tool[:3, :3], rng.uniform(1.0, 1.5)), q_g=0.05, release=True)
            w.teleop(Z_ONLY_FINE, w.tool[:3, 3] + np.array([0, 0, -0.003]), q_g=0.42, grasp=("cyl", lid))
    w.teleop(Z_ONLY, w.tool[:3, 3] + np.array([0, 0, rng.uniform(0.08, 0.15)]))
    aside = np.array([rng.uniform(0.3, 0.7), rng.uniform(-0.35, 0.35), 0.2])
    w.teleop(TRANSLATE, aside, q_g=0.0, release=True)


def _animal(w: World):
    rng = w.rng
    board_c = np.array([rng.uniform(0.55, 0.7), rng.uniform(-0.15, 0.15)])
    n_pieces = int(rng.integers(6, 9))
    pieces = _draw_apart(rng, n_pieces, (0.25, -0.35), (0.5, 0.35), board_c, 0.22, 0.08)
    _table_and_clutter(w, [board_c, *pieces], int(rng.integers(1, 3)))
    tilt = rng.uniform(0.15, 0.35)
    board_rot = Rotation.from_euler("zy", [rng.uniform(-0.3, 0.3), -tilt]).as_matrix()
    board_half = np.array([0.15, 0.11, 0.01])
    board_center = np.array([board_c[0], board_c[1], 0.05])
    w.add_box(board_center, board_half, board_rot)
    normal = board_rot[:, 2]
    board = Surface(normal, board_center + board_half[2] * normal, board_rot[:, :2], board_half[:2])
    # A competing near-parallel plane: the puzzle box's lid leaning beside the board (OUR VALUES).
    side = 1.0 if board_c[1] < 0 else -1.0
    lid_rot = Rotation.from_euler("zy", [rng.uniform(-0.3, 0.3), -tilt + rng.uniform(-0.08, 0.08)]).as_matrix()
    w.add_box([board_c[0] + 0.05, board_c[1] + side * 0.27, 0.05], np.array([0.12, 0.09, 0.01]), lid_rot)
    ids = []
    for p in pieces:
        half = rng.uniform([0.015, 0.015, 0.012], [0.025, 0.025, 0.02])
        ids.append(w.add_box([p[0], p[1], half[2]], half, Rotation.from_euler("z", rng.uniform(0, np.pi)).as_matrix()))
    slots = [board_center + board_rot @ np.array([u, v, 0.01]) for u in (-0.09, 0.0, 0.09) for v in (-0.06, 0.06)]
    slots += [board_center + board_rot @ np.array([u, 0.0, 0.01]) for u in (-0.045, 0.045)]
    for k, (p, i) in enumerate(zip(pieces, ids)):
        height = 2 * w.boxes[i][2][2]
        w.teleop(TRANSLATE, np.array([p[0], p[1], height + 0.08]) + rng.normal(0, 0.01, 3))
        if rng.random() < 0.5:
            w.teleop(YAW_ONLY, goal_rot=_yaw_rot(w.tool[:3, :3], rng.uniform(-0.8, 0.8)))
        w.teleop(Z_ONLY_FINE, np.array([p[0], p[1], height - 0.005]), q_g=0.62 + rng.normal(0, 0.02), grasp=("box", i))
        w.teleop(Z_ONLY, w.tool[:3, 3] + np.array([0, 0, rng.uniform(0.1, 0.16)]))
        s = slots[k % len(slots)]
        above = s + 0.1 * normal
        w.teleop(XY_ONLY, np.array([above[0], above[1], w.tool[2, 3]]))
        w.snap(board)
        w.teleop(XY_ONLY_FINE, w.tool[:3, 3] + rng.normal(0, 0.004, 3))
        w.teleop(
            Z_ONLY_FINE if rng.random() < 0.7 else Z_ONLY,
            w.tool[:3, 3] - np.array([0, 0, 0.015]),
            q_g=0.0,
            release=True,
        )


def _erase(w: World):
    rng = w.rng
    eraser_c = np.array([rng.uniform(0.3, 0.5), rng.uniform(-0.3, 0.3)])
    board_x = rng.uniform(0.75, 0.85)
    side = rng.choice([-1.0, 1.0])
    _table_and_clutter(
        w,
        [
            eraser_c,
            np.array([board_x, 0.0]),
            np.array([board_x, 0.2]),
            np.array([board_x, -0.2]),
            np.array([board_x, side * 0.42]),
        ],
        int(rng.integers(2, 4)),
    )
    lean = rng.uniform(0.0, 0.25)
    yaw = rng.uniform(-0.3, 0.3)
    board_rot = Rotation.from_euler("zy", [yaw, -np.pi / 2 + lean]).as_matrix()  # board normal ~ -x
    board_center = np.array([board_x, 0.0, 0.25])
    w.add_box(board_center, np.array([0.2, 0.3, 0.01]), board_rot)
    normal = -board_rot[:, 2]
    face = board_center + 0.01 * normal
    # A competing near-parallel plane: a panel beside the whiteboard (OUR VALUES).
    panel_rot = Rotation.from_euler("zy", [yaw + rng.uniform(-0.1, 0.1), -np.pi / 2 + lean + rng.uniform(-0.08, 0.08)])
    w.add_box(
        [board_x + rng.uniform(-0.03, 0.05), side * 0.45, 0.22], np.array([0.15, 0.1, 0.01]), panel_rot.as_matrix()
    )
    half = np.array([0.06, 0.025, 0.015])
    e_rot = Rotation.from_euler("z", rng.uniform(-0.5, 0.5)).as_matrix()
    eraser = w.add_box([eraser_c[0], eraser_c[1], half[2]], half, e_rot)
    w.teleop(
        FREE if rng.random() < 0.6 else TRANSLATE,
        np.array([eraser_c[0], eraser_c[1], 0.12]) + rng.normal(0, 0.01, 3),
        _yaw_rot(HOME_ROT, rng.normal(0, 0.3)),
    )
    w.teleop(Z_ONLY_FINE, np.array([eraser_c[0], eraser_c[1], 2 * half[2] - 0.003]), q_g=0.52, grasp=("box", eraser))
    w.teleop(Z_ONLY, w.tool[:3, 3] + np.array([0, 0, rng.uniform(0.1, 0.18)]))
    towards = face + normal * 0.12 + rng.normal(0, 0.03, 3)
    goal_rot = Rotation.align_vectors([-normal], [HOME_ROT[:, 0]])[0].as_matrix() @ HOME_ROT
    goal_rot = Rotation.from_rotvec(rng.normal(0, 0.15, 3)).as_matrix() @ goal_rot
    w.teleop(FREE, towards, goal_rot)
    w.snap(Surface(normal, face, board_rot[:, :2], np.array([0.2, 0.3])))
    for _ in range(int(rng.choice([1, 2, 3], p=[0.3, 0.4, 0.3]))):
        stroke = w.tool[:3, 3] + np.array([0.0, rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1)])
        w.teleop((0, 1, 0, 0, 1, 1, 1) if rng.random() < 0.8 else (1, 1, 0, 0, 1, 1, 1), stroke)
    w.teleop(FREE, np.array([0.45, 0.0, 0.3]), HOME_ROT)


_SCRIPTS = {"jar": _jar, "animal": _animal, "erase": _erase}


def demonstration(
    seed: int,
    task: str,
    *,
    n_points: int = 8192,
    max_planes: int = 16,
    p_variant: float = 0.1,
    click_sigma: float = CLICK_SIGMA,
) -> Demo:
    """One scripted expert demonstration of ``task`` in a random scene drawn from ``seed``
    (click_sigma: the person's click error in m, ``click_plane``)."""
    if task not in _SCRIPTS:
        raise ValueError(f"task: expected one of {TASKS}, got {task!r}")
    _validate.positive_int("n_points", n_points)
    _validate.positive_int("max_planes", max_planes)
    w = World(np.random.default_rng(seed), n_points, max_planes)
    w.p_variant = float(p_variant)
    w.click_sigma = _validate.positive_float("click_sigma", click_sigma, strict=False)
    _SCRIPTS[task](w)
    return w.demo(task)


def dataset(seed: int = 0, splits: dict | None = None, **kw: Any) -> dict:
    """{task: {"train": [Demo], "val": [Demo], "test": [Demo]}} with Table III's counts by default."""
    splits = SPLITS if splits is None else splits
    out = {}
    for t_i, task in enumerate(TASKS):
        n_tr, n_va, n_te = splits[task]
        demos = [demonstration(seed * 100_000 + t_i * 10_000 + i, task, **kw) for i in range(n_tr + n_va + n_te)]
        out[task] = {"train": demos[:n_tr], "val": demos[n_tr : n_tr + n_va], "test": demos[n_tr + n_va :]}
    return out


def stack(demos: Sequence[Demo], task_onehot: bool = False) -> tuple[np.ndarray, ...]:
    """Concatenate demonstrations -> (x (N, d[+4]), plane_sap, plane_rnn, plane_valid, labels);
    task_onehot appends the four-element task one-hot of section V-B (jar, animal, erase, unknown)."""
    if not demos:
        raise ValueError("demos: expected at least one demonstration")
    x = np.concatenate([d.x for d in demos])
    if task_onehot:
        t = np.concatenate([np.full(len(d.labels), d.task) for d in demos])
        x = np.concatenate([x, np.eye(4, dtype=x.dtype)[t]], axis=1)
    return (
        x,
        np.concatenate([d.plane_sap for d in demos]),
        np.concatenate([d.plane_rnn for d in demos]),
        np.concatenate([d.plane_valid for d in demos]),
        np.concatenate([d.labels for d in demos]),
    )
