"""The "mjx_fast" plant: the scene's dynamics-only model (jaxtele.sim.robots.dynamics_scene).

- MuJoCo in float64 (the C library, independent of MJX): the dynamics-only pointing model and the
  pointing scene at the same timestep move the same joints the same way under the same actuator
  targets, at the shipped 2 ms and at 4 ms;
- the reduced model has no geoms, mocap bodies or gravity, the contact and constraint code off,
  and the same joints, actuators and end-effector sites as the robot of the scene;
- scenes the reduction would change are refused (contacts), and so are bad timesteps;
- closed-loop pointing trials on "mjx" and "mjx_fast" (10 substeps) give the same end-effector
  paths and metrics at a small size (2 trials x 100 control steps, CPU).
"""

import dataclasses

import jax
import mujoco
import numpy as np
import pytest

from jaxtele.methods import predictors
from jaxtele.sim import demos, plants, robots, tasks, trial
from jaxtele.sim import operators as ops


def _rollout(m, n_steps, period):
    """qpos (n_steps // period, nq) and the end-effector sites (.., 2, 3) after every period of
    piecewise-constant actuator targets (sinusoids about the home pose, clipped to the ranges)."""
    d = mujoco.MjData(m)
    home = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0] * 2)
    d.qpos[:] = home
    d.ctrl[:] = home
    lo, hi = m.actuator_ctrlrange.T
    sites = [m.site("left_ee").id, m.site("right_ee").id]
    qs, ees = [], []
    for k in range(n_steps):
        if k % period == 0:
            d.ctrl[:] = np.clip(home + 0.6 * np.sin(0.5 * 2 * np.pi * k * m.opt.timestep + np.arange(14)), lo, hi)
        mujoco.mj_step(m, d)
        if (k + 1) % period == 0:
            mujoco.mj_kinematics(m, d)
            qs.append(d.qpos.copy())
            ees.append(d.site_xpos[sites].copy())
    return np.array(qs), np.array(ees)


@pytest.mark.parametrize("timestep", [0.002, 0.004])
def test_dynamics_scene_moves_as_the_scene(timestep):
    full = robots.load_mj_model("pointing")
    full.opt.timestep = timestep
    fast = robots.load_mj_model(robots.dynamics_scene("pointing", timestep))
    n = int(round(1.5 / timestep))
    period = int(round(0.02 / timestep))
    q_full, ee_full = _rollout(full, n, period)
    q_fast, ee_fast = _rollout(fast, n, period)
    assert np.abs(q_full[-1] - q_full[0]).max() > 0.3  # the arms do move
    np.testing.assert_allclose(q_fast, q_full, atol=1e-10)
    np.testing.assert_allclose(ee_fast, ee_full, atol=1e-10)


def test_dynamics_scene_keeps_the_robot_and_drops_the_rest():
    name = robots.dynamics_scene("pointing", 0.004)
    assert robots.dynamics_scene("pointing", 0.004) == name  # registered once
    full, _, robot = robots.load_scene("pointing")
    fast, mjx_model, reduced = robots.load_scene(name)
    assert (fast.ngeom, fast.nmocap, fast.nlight) == (0, 0, 0)
    assert fast.nbody == full.nbody - full.nmocap
    assert np.all(fast.opt.gravity == 0.0) and np.all(fast.body_gravcomp == 0.0)
    off = mujoco.mjtDisableBit
    assert fast.opt.disableflags & off.mjDSBL_CONTACT and fast.opt.disableflags & off.mjDSBL_CONSTRAINT
    assert fast.opt.timestep == 0.004 and float(mjx_model.opt.timestep) == pytest.approx(0.004)
    assert (fast.nq, fast.nv, fast.nu) == (full.nq, full.nv, full.nu)
    np.testing.assert_array_equal(fast.body_mass, full.body_mass[: fast.nbody])
    for a, b in zip(reduced.arms, robot.arms):
        assert (a.qpos_idx, a.dof_idx, a.actuator_idx, a.lo, a.hi) == (
            b.qpos_idx,
            b.dof_idx,
            b.actuator_idx,
            b.lo,
            b.hi,
        )
        np.testing.assert_allclose(a.home_pos, b.home_pos, atol=1e-12)
    assert reduced.mocap_names == ()


def test_dynamics_scene_refuses_what_it_would_change():
    with pytest.raises(ValueError, match="collide"):
        robots.dynamics_scene("peg_in_hole_contact", 0.002)
    assert not any(k.startswith("peg_in_hole_contact+") for k in robots.SCENES)
    for bad in (0.0, -0.002, float("nan")):
        with pytest.raises(ValueError, match="timestep"):
            robots.dynamics_scene("pointing", bad)
    with pytest.raises(ValueError, match="dynamics-only"):
        robots.dynamics_scene(robots.dynamics_scene("pointing", 0.002), 0.002)
    with pytest.raises(ValueError, match="scene"):
        robots.dynamics_scene("no_such_scene", 0.002)


def test_mjx_fast_is_a_plant_of_the_table_and_checks_its_scene():
    assert "mjx_fast" in trial.PHYSICS and trial.PLANTS["mjx_fast"] is plants.mjx_fast_plant
    contact = dataclasses.replace(tasks.peg_in_hole(), scene="peg_in_hole_contact")
    with pytest.raises(ValueError, match="collide"):
        trial.check_physics_timestep(contact, "mjx_fast", trial.ControlParams())


def test_closed_loop_pointing_trials_are_the_same_on_mjx_fast():
    task = tasks.pointing()
    op = ops.noise_free(ops.OperatorParams())

    def run(physics):
        return trial.run_trials(
            jax.random.PRNGKey(3),
            task,
            op,
            lambda s: predictors.distance_predictor(s.goals, 5.0),
            demos.NO_ASSIST,
            2,
            physics=physics,
            n_steps=100,
            return_records=True,
        )

    m_ref, rec_ref, _ = run("mjx")
    m_fast, rec_fast, _ = run("mjx_fast")
    ee_ref, ee_fast = np.asarray(rec_ref.ee), np.asarray(rec_fast.ee)
    assert np.linalg.norm(ee_ref[:, -1] - ee_ref[:, 0], axis=-1).min() > 0.1  # the arm travels
    np.testing.assert_allclose(ee_fast, ee_ref, atol=1e-6)
    for k in ("path_length", "completion_time", "success"):
        np.testing.assert_allclose(m_fast[k], m_ref[k], atol=1e-6, err_msg=k)


@pytest.mark.parametrize("physics", ["mjx", "mjx_fast"])
def test_the_mjx_plants_start_at_the_ik_of_the_sample(physics):
    """Peg-in-hole asks for a start by IK (``Task.start_ik_iters``): both MJX plants start with the
    end effectors at the sample's start positions and at rest, with the actuators holding there."""
    task = tasks.peg_in_hole()
    assert task.start_ik_iters > 0
    sample = task.sample(jax.random.PRNGKey(0))
    plant = trial.PLANTS[physics](task, sample, trial.ControlParams(), np.float64)
    ee, _ = plant.observe(plant.state)
    np.testing.assert_allclose(ee, sample.ee_start, atol=2e-3)
    home = np.asarray(robots.load_scene(task.scene)[2].home_qpos)
    assert np.abs(np.asarray(plant.state.qpos) - home).max() > 1e-3  # the IK moved the arms
    np.testing.assert_array_equal(np.asarray(plant.state.qvel), 0.0)
    for arm in robots.load_scene(task.scene)[2].arms:
        np.testing.assert_allclose(
            np.asarray(plant.state.ctrl)[list(arm.actuator_idx)], np.asarray(plant.state.qpos)[list(arm.qpos_idx)]
        )


@pytest.mark.parametrize("n_substeps", [10, 5])
def test_one_mjx_fast_period_is_n_substeps_mujoco_steps_of_the_scene(n_substeps):
    """One control period of the "mjx_fast" plant (float64 MJX) against MuJoCo's C library stepping
    the unreduced pointing scene n_substeps times at dt / n_substeps under the actuator targets
    the plant's IK and rate limits set."""
    task = tasks.pointing()
    sample = task.sample(jax.random.PRNGKey(1))
    control = trial.ControlParams(n_substeps=n_substeps)
    plant = trial.PLANTS["mjx_fast"](task, sample, control, np.float64)
    ee, _ = plant.observe(plant.state)
    after = plant.step(plant.state, np.asarray(ee) + np.array([0.08, -0.05, 0.06]))
    m = robots.load_mj_model("pointing")
    m.opt.timestep = control.dt / n_substeps
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(plant.state.qpos)
    d.ctrl[:] = np.asarray(after.ctrl)
    for _ in range(n_substeps):
        mujoco.mj_step(m, d)
    assert np.abs(d.qpos - np.asarray(plant.state.qpos)).max() > 1e-3  # the period moves the arm
    np.testing.assert_allclose(np.asarray(after.qpos), d.qpos, atol=1e-8)
    np.testing.assert_allclose(np.asarray(after.qvel), d.qvel, atol=1e-6)
