"""Paper 004's actions on the WAM in the MJX arena (jaxtele.sim.ear_mjx, the tool plant
``PLANTS["tool.mjx"]``): one compiled MJX program (``ear_arena.run_actions``, the menu operator's
episode of three actions through the trial driver) for the whole file, checked against the action
definitions (closed form on the measured tool poses) and against the kinematic tool plant."""

import jax
import numpy as np
import pytest

from jaxtele.engine import config
from jaxtele.methods import ear_tasks as et
from jaxtele.methods import sap
from jaxtele.recipes import ear
from jaxtele.sim import ear_arena, ear_mjx

# Fast hand and snap (few simulated seconds: every 2 ms of them is an MJX step), default tremor.
P = ear_arena.ArenaParams(
    dt=0.02, hand_speed=0.5, hand_rot_speed=2.0, snap_speed=0.5, snap_rot_speed=2.0, action_timeout=0.6
)
SENSITIVE = sap.teleop_index([1, 0, 0, 0, 0, 0, 0])
HOLD_Z_YAW = sap.teleop_index([0, 0, 0, 1, 0, 0, 1])
PLANE_N = np.array([0.15, 0.0, 1.0]) / np.linalg.norm([0.15, 0.0, 1.0])
PLANE_C = np.array([0.52, 0.05, 0.24])


def _sequence():
    """Sensitive free 2 cm in x; z and yaw held while the goal asks 4 cm in y, 3 cm in z and 0.2
    rad of yaw; a snap to a tilted plane 6 cm under the tool (slot 1)."""
    start = np.eye(4)
    start[:3, :3], start[:3, 3] = et.HOME_ROT, [0.5, 0.0, 0.32]
    motion = np.tile(np.eye(4), (3, 1, 1))
    motion[0, :3, 3] = [0.02, 0.0, 0.0]
    motion[1, :3, 3] = [0.0, 0.04, 0.03]
    motion[1, :3, :3] = np.asarray(et.rot_from_rpy(np.array([0.0, 0.0, 0.2])))
    normal = np.zeros((3, 2, 3))
    normal[..., 2] = 1.0
    normal[:, 1] = PLANE_N
    centroid = np.zeros((3, 2, 3))
    centroid[:, 1] = PLANE_C
    return start, [SENSITIVE, HOLD_Z_YAW, sap.N_TELEOP + 1], motion, normal, centroid


@pytest.fixture(scope="module")
def runs():
    args = _sequence()
    key = jax.random.PRNGKey(3)
    arm = ear_mjx.arm_plant("collimator", dt=P.dt)
    return ear_arena.run_actions(key, *args, P, "mjx", arm), ear_arena.run_actions(key, *args, P)


def test_sensitive_scales_the_tool_motion_by_a_quarter(runs):
    """Sensitive: the tool's measured displacement is 1/4 of the controller's (tremor included)
    within pos_tol (the action ends once the arm is within pos_tol of its goal: its tracking lag
    then), the ratio of the norms 0.25 +- 0.06; Normal (the held-z action's free y): 1 +- 0.15."""
    mjx, _ = runs
    assert mjx["reached"][0]
    disp = mjx["pose"][:2, :3, 3] - mjx["start"][:2, :3, 3]
    ctl = mjx["controller"][:2, :3]
    assert np.linalg.norm(ctl[0]) > 0.07  # the hand moved the controller ~8 cm for 2 cm
    np.testing.assert_allclose(disp[0], 0.25 * ctl[0], atol=P.pos_tol)
    assert abs(np.linalg.norm(disp[0]) / np.linalg.norm(ctl[0]) - 0.25) < 0.06
    assert abs(disp[1, 1] / ctl[1, 1] - 1.0) < 0.15


def test_held_dofs_stay_under_tremor(runs):
    """z and yaw held: over the whole action the measured z stays within 2 mm and the yaw within
    0.03 rad of their start values (tremor 4 mm / 0.02 rad per axis and step), though the goal lies
    3 cm and 0.2 rad away in them; the free y reaches its goal (4 cm) within pos_tol."""
    mjx, _ = runs
    held = mjx["held_error"][1]
    assert held[2] < 2e-3 and held[5] < 0.03
    assert mjx["reached"][1] and held[1] > 0.035
    end, goal = mjx["pose"][1], mjx["goal"][1]
    assert abs(end[1, 3] - goal[1, 3]) < P.pos_tol
    assert abs(end[2, 3] - goal[2, 3]) > 0.025


def test_snap_aligns_the_tool_axis_with_the_plane(runs):
    """After the snap the tool axis is within 0.05 rad of -n (the closer of +-n to the tool's
    down axis), the tip 3 cm +- 5 mm from the plane and its projection on the plane within 5 mm of
    the start tip's projection."""
    mjx, _ = runs
    start, end = mjx["start"][2], mjx["pose"][2]
    assert mjx["reached"][2]
    n = -PLANE_N if start[:3, 0] @ PLANE_N < 0 else PLANE_N
    assert np.arccos(np.clip(end[:3, 0] @ n, -1, 1)) < 0.05
    dist = lambda p: (p - PLANE_C) @ PLANE_N
    assert abs(abs(dist(end[:3, 3])) - et.D_SNAP) < 5e-3
    proj = lambda p: p - dist(p) * PLANE_N
    assert np.linalg.norm(proj(end[:3, 3]) - proj(start[:3, 3])) < 5e-3


def test_mjx_and_kinematic_plants_agree(runs):
    """The same three actions (same tremor) on both plants: every action's end position within
    1 cm and orientation within 0.1 rad (each plant ends within its tolerances of its goal), and
    every duration within 0.2 s (the arm's lag; the kinematic snap time is not quantised)."""
    mjx, kin = runs
    np.testing.assert_allclose(mjx["pose"][:, :3, 3], kin["pose"][:, :3, 3], atol=0.01)
    for a, b in zip(mjx["pose"], kin["pose"]):
        assert np.linalg.norm(et.log_rot(a[:3, :3] @ b[:3, :3].T)) < 0.1
    np.testing.assert_allclose(mjx["duration"], kin["duration"], atol=0.2)
    assert kin["reached"].all()


def test_arm_plant_and_config_boundaries():
    with pytest.raises(ValueError, match="scene"):
        ear_mjx.arm_plant("nowhere")
    with pytest.raises(ValueError, match="dt"):
        ear_mjx.arm_plant("collimator", dt=0.003)
    with pytest.raises(ValueError, match="arm"):
        ear_mjx.arm_plant("collimator", arm=1)
    with pytest.raises(ValueError, match="tasks"):
        config.load("ear").replace(**{"closed_loop.tasks": ["cook"]})
    assert ear.closed_loop_arm(config.load("ear")) == ear_mjx.ArmPlant(n_substeps=25)
    with pytest.raises(ValueError, match="index"):
        ear_arena.run_actions(
            jax.random.PRNGKey(0),
            np.eye(4),
            [sap.N_TELEOP + 2],
            np.eye(4)[None],
            np.zeros((1, 2, 3)),
            np.zeros((1, 2, 3)),
            P,
        )
