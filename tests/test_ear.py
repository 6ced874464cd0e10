"""Paper 004 closed loop (jaxtele.sim.ear_arena) against closed-form times, and the ear recipe at a
tiny size (results, intervals over seeds, the saved recommenders reused)."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele import config as C, ear_tasks as et, recipes, sap
from jaxtele.recipes import ear
from jaxtele.sim import ear_arena as A

QUIET = A.ArenaParams(tremor=0.0, tremor_rot=0.0, action_timeout=2.0)


def _start():
    """The tool pointing down 30 cm over the table."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = et.HOME_ROT, [0.4, 0.0, 0.3]
    return T


def test_teleop_motion_sensitivity_and_fixtures():
    """Free Normal: the hand's 0.25 m/s (12.5 mm per 50 ms step) brings a 0.1 m move within the
    5 mm tolerance after 8 steps; Sensitive moves the tool 1/4 as far per step (31 steps); a held x
    never moves, under tremor too, and the goal it needs is never reached (the motion runs to the
    timeout)."""
    start = _start()
    goal = start.copy()
    goal[0, 3] += 0.1
    key = jax.random.PRNGKey(0)

    def steps(per_step):          # the first k with 0.1 - k * per_step < pos_tol
        return next(k for k in range(1000) if 0.1 - k * per_step < QUIET.pos_tol - 1e-9)

    T, t, done = A.teleop_motion(key, start, goal, [0, 0, 0, 0, 0, 0, 0], QUIET)
    assert bool(done) and float(t) == pytest.approx(steps(0.0125) * 0.05) and steps(0.0125) == 8
    np.testing.assert_allclose(np.asarray(T)[:3, 3], start[:3, 3] + [8 * 0.0125, 0, 0], atol=1e-6)
    _, t_fine, done = A.teleop_motion(key, start, goal, [1, 0, 0, 0, 0, 0, 0], QUIET)
    assert bool(done) and float(t_fine) == pytest.approx(steps(0.0125 / 4) * 0.05) and steps(0.0125 / 4) == 31
    goal[1, 3] += 0.05
    noisy = A.ArenaParams(action_timeout=2.0)
    T, t, done = A.teleop_motion(key, start, goal, [0, 1, 0, 0, 1, 0, 0], noisy)   # x and roll held
    T = np.asarray(T)
    assert T[0, 3] == start[0, 3]                                                  # x held exactly
    roll = lambda R: float(et.rpy_from_rot(jnp.asarray(R @ et.HOME_ROT.T))[0])
    assert roll(T[:3, :3]) == pytest.approx(roll(start[:3, :3]), abs=1e-9)           # roll held
    if bool(done):      # the free DOFs settled within the tolerances, the held x is still 10 cm off
        assert abs(T[1, 3] - goal[1, 3]) < noisy.pos_tol
    assert 0 < float(t) <= 2.0 and abs(T[1, 3] - start[1, 3]) > 0.03
    e_p, _ = A.free_error(T, goal, np.zeros(6, int))
    assert float(e_p[0]) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="params"):
        A.teleop_motion(key, start, goal, [0, 2, 0, 0, 0, 0, 0], QUIET)


def test_snap_motion_time():
    start = _start()
    n, c = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0]), np.array([0.5, 0.1, 0.02])
    T, t = A.snap_motion(start, n, c, QUIET)
    T = np.asarray(T)
    travel = np.linalg.norm(T[:3, 3] - start[:3, 3])
    cos = np.clip((np.trace(T[:3, :3] @ start[:3, :3].T) - 1) / 2, -1, 1)
    assert float(t) == pytest.approx(max(travel / QUIET.snap_speed, np.arccos(cos) / QUIET.snap_rot_speed), rel=1e-5)


def _episode():
    """Two actions: a free 10 cm move in x, then a snap to the table plane (z = 0)."""
    start = _start()
    motion = np.tile(np.eye(4, dtype=np.float32), (1, 2, 1, 1))
    motion[0, 0, 0, 3] = 0.1
    normal = np.zeros((1, 2, 2, 3), np.float32)
    normal[..., 2] = 1.0
    centroid = np.zeros((1, 2, 2, 3), np.float32)
    label = np.array([[sap.teleop_index([0] * 7), sap.N_TELEOP + 1]], np.int32)
    return A.Episode(*(jnp.asarray(a) for a in (label, motion, normal, centroid, np.ones((1, 2), bool),
                                                start[None].astype(np.float32))))


def test_completion_times_closed_form():
    """menu: 4 s per action + motion; right recommendations: 0.5 s each; a first recommendation
    holding x: accepted (0.5 s), no motion in its free DOFs, the menu (4 s), then the free move."""
    ep = _episode()
    p = QUIET
    start = np.asarray(ep.start[0])
    moved = start.copy()
    moved[0, 3] += 0.1
    _, t_snap = A.snap_motion(moved, np.array([0, 0, 1.0]), np.zeros(3), p)
    move = 8 * p.dt
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    menu = A.completion_times(keys[:1], ep, [0], np.full((1, 2), -1), p)
    right = A.completion_times(keys[1:2], ep, [0], np.asarray(ep.label), p)
    held_x = np.array([[sap.teleop_index([0, 1, 0, 0, 0, 0, 0]), sap.N_TELEOP + 1]])
    wrong = A.completion_times(keys[2:], ep, [0], held_x, p)
    np.testing.assert_allclose(menu["completion_time"], 2 * p.menu_time + move + float(t_snap), rtol=1e-5)
    np.testing.assert_allclose(right["completion_time"], 2 * p.accept_time + move + float(t_snap), rtol=1e-5)
    np.testing.assert_allclose(right["top1_right"], 1.0)
    np.testing.assert_allclose(wrong["completion_time"], 2 * p.accept_time + p.menu_time + move + float(t_snap),
                               rtol=1e-5)
    np.testing.assert_allclose(wrong["fallbacks"], 1.0)
    np.testing.assert_allclose(wrong["top1_right"], 0.5)


TINY = {"demos.splits": {"jar": [1, 0, 1], "animal": [0, 0, 0], "erase": [1, 0, 1]}, "task.n_points": 512,
        "task.max_planes": 4, "demos.workers": 1, "model.sap_epochs": 2, "model.rnn_epochs": 2, "model.n_seeds": 2,
        "model.hidden": 8, "model.d_feature": 4, "analysis.tables": ["v", "closed_loop"], "n_trials": 4,
        "closed_loop.action_timeout": 1.0}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ear")
    cfg = C.load("ear").replace(**TINY)
    return cfg, out, recipes.run(cfg, out=out)


def test_tiny_run_writes_tables_with_seed_intervals(tiny_run):
    cfg, out, res = tiny_run
    folder = out / "ear"
    doc = json.loads((folder / "results.json").read_text())
    assert doc["experiment"] == "ear" and set(doc["tables"]) == {"v", "closed_loop"}
    rows = doc["tables"]["v"]
    assert [(r["setting"], r["model"]) for r in rows] == [(s, m) for s in ("known", "unknown") for m in ("rnn", "sap")]
    for r in rows:
        v = np.array(r["top5"]["values"])
        assert v.shape == (2,) and np.all((v >= 0) & (v <= 1))
        assert r["top5"]["mean"] == pytest.approx(v.mean())
        assert r["top5"]["ci_low"] <= r["top5"]["mean"] <= r["top5"]["ci_high"]
        assert r["n_nominal"] + r["n_off_script"] == r["n_test"]
    cl = doc["tables"]["closed_loop"]
    assert set(cl["metrics"]) == set(A.GROUPS)
    assert (folder / "closed_loop_completion.png").is_file() and (folder / "model").is_dir()
    csv = (folder / "trials.csv").read_text().splitlines()
    assert csv[0].startswith("group,trial") and sum(line.startswith("menu,") for line in csv) == 4
    assert "Table V" in res["table"] and "Closed loop" in res["table"]


def test_saved_recommenders_give_the_same_known_rows_and_loop(tiny_run):
    cfg, out, res = tiny_run
    again = recipes.run(cfg.replace(**{"model.path": str(out / "ear"), "analysis.tables": ["v", "closed_loop"]}))
    for a, b in zip(res["tables"]["v"][:2], again["tables"]["v"][:2]):        # the Known rows: saved models
        assert a["top5"]["values"] == b["top5"]["values"]
    for g in A.GROUPS:
        assert again["tables"]["closed_loop"]["metrics"][g]["completion_time"]["mean"] == pytest.approx(
            res["tables"]["closed_loop"]["metrics"][g]["completion_time"]["mean"])
    assert again["model"]["source"] == str(out / "ear")


def test_config_and_bad_input():
    with pytest.raises(ValueError, match="splits"):
        C.load("ear").replace(**{"demos.splits": {"jar": [1, 0]}})
    with pytest.raises(ValueError, match="tables"):
        C.load("ear").replace(**{"analysis.tables": ["vii"]})
    with pytest.raises(ValueError, match="trial loop"):
        ear.RECIPE.make_predictor(None, None, None, False)
    assert ear.nominal_label([0, sap.teleop_index(et.Z_ONLY), sap.teleop_index([1, 1, 0, 1, 0, 1, 0]), 130]).tolist() \
        == [True, True, False, True]
