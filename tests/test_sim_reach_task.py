"""jaxtele.sim.tasks.reach_task: the reach among separated objects on any scene, against NumPy
float64 distances, for a 3-D box (a user robot's layout) and the table's 2-D box with a height."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.sim import tasks

BOX3 = ((0.25, -0.55, 0.80), (0.45, -0.15, 0.95))


def make(**kw):
    args = {
        "height": None,
        "min_separation": 0.08,
        "yaw_range": 0.5,
        "success_radius": 0.03,
        "near_radius": 0.10,
        "hold_time": 0.5,
        "timeout": 10.0,
        "arm": 1,
        "rot_weight": 0.0,
        "max_tries": 32,
        "params": {"robot": "reach"},
    }
    args.update(kw)
    box = args.pop("box", BOX3)
    return tasks.reach_task("reach", args.pop("n_objects", 3), box, **args)


def test_objects_lie_in_the_box_apart_and_the_margins_are_distances():
    t = make()
    keys = jax.random.split(jax.random.PRNGKey(5), 8)
    s = jax.vmap(t.sample)(keys)
    pos = np.asarray(s.goals, np.float64)
    assert pos.shape == (8, 3, 3)
    lo, hi = np.array(BOX3)
    assert np.all((pos >= lo - 1e-6) & (pos <= hi + 1e-6))
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) + np.eye(3) * 1e9
    assert np.all(d.min(axis=(1, 2)) >= 0.08)
    np.testing.assert_allclose(np.asarray(s.goal_frames.b[:, :, 0]), pos, rtol=0, atol=0)
    yaw = np.asarray(s.extras["yaw"], np.float64)
    assert np.all(np.abs(yaw) <= 0.5)
    rot = np.asarray(s.goal_frames.A[:, :, 0], np.float64)
    np.testing.assert_allclose(rot[..., 0, 0], np.cos(yaw), atol=1e-6)
    np.testing.assert_allclose(rot[..., 1, 0], np.sin(yaw), atol=1e-6)
    assert np.all(np.asarray(s.arm) == 1)
    assert set(np.asarray(s.goal_index).tolist()) <= {0, 1, 2}
    # margins: success_radius / near_radius minus the active arm's distance to the goal
    ee = np.tile(np.array([0.3, -0.3, 0.9]), (8, t.n_arms, 1))
    for g in range(3):
        m = jax.vmap(lambda s, e: t.margins(s, g, e, None))(s, jnp.asarray(ee))
        dist = np.linalg.norm(ee[:, 1] - pos[:, g], axis=-1)
        np.testing.assert_allclose(np.asarray(m["at_goal"]), 0.03 - dist, atol=1e-6)
        np.testing.assert_allclose(np.asarray(m["near"]), 0.10 - dist, atol=1e-6)
    one = jax.jit(t.sample)(keys[2])
    for a, b in zip(
        jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[2], s))
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_2d_box_puts_the_objects_at_the_height_and_records_the_parameters():
    t = make(box=((0.25, -0.55), (0.45, -0.15)), height=0.82, n_objects=2, arm=0, rot_weight=1.0)
    s = t.sample(jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(s.goals[:, 2]), 0.82, atol=1e-6)
    assert t.params == {
        "robot": "reach",
        "n_objects": 2,
        "min_separation": 0.08,
        "success_radius": 0.03,
        "near_radius": 0.10,
        "hold_time": 0.5,
        "timeout": 10.0,
        "max_tries": 32,
    }
    assert (t.n_goals, t.rot_weight, t.success_condition, t.metric_spec.hold_time) == (2, 1.0, "at_goal", 0.5)
    # the mocap bodies show the objects; the unused slots are parked under the floor
    np.testing.assert_array_equal(np.asarray(s.mocap_pos[:2]), np.asarray(s.goals))
    assert np.all(np.asarray(s.mocap_pos[2:, 2]) == -1.0)


def test_reach_is_reach_task_on_the_table():
    t = tasks.reach(2, yaw_range=1.0, max_tries=16)
    u = tasks.reach_task(
        "reach",
        2,
        ((0.25, -0.55), (0.45, -0.15)),
        height=float(tasks.scene_info("reach").mocap_pos[0, 2]),
        min_separation=0.10,
        yaw_range=1.0,
        success_radius=0.03,
        near_radius=0.10,
        hold_time=0.5,
        timeout=10.0,
        arm=1,
        rot_weight=1.0,
        max_tries=16,
        # reach records its ranges as the validated arrays' entries
        params=dict(
            x_range=tuple(np.array([0.25, 0.45])), y_range=tuple(np.array([-0.55, -0.15])), yaw_range=1.0, arm="right"
        ),
    )
    assert t == u
    k = jax.random.PRNGKey(9)
    for a, b in zip(jax.tree_util.tree_leaves(t.sample(k)), jax.tree_util.tree_leaves(u.sample(k))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(box=((0.0, 0.0, 0.0), (1.0, 1.0))), "box"),
        (dict(box=((0.0, 0.0), (1.0, 1.0))), "box"),  # 2-D without a height
        (dict(height=0.8), "box"),  # 3-D with a height
        (dict(box=((0.5, 0.0, 0.0), (0.4, 1.0, 1.0))), "box"),
        (dict(arm=2), "arm"),
        (dict(n_objects=0), "n_objects"),
        (dict(near_radius=0.0), "near_radius"),
        (dict(hold_time=20.0), "hold_time"),
    ],
)
def test_bad_arguments_name_themselves(kw, name):
    with pytest.raises(ValueError, match=name):
        make(**kw)
