"""Paper 004 closed loop (jaxtele.sim.ear_arena, run by the trial driver) against closed-form times
and gradients, and the ear recipe at a tiny size (results, intervals over seeds, the saved
recommenders reused, a sweep and a tuning run on its traced parameters)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele import recipes
from jaxtele.engine import config
from jaxtele.methods import ear_tasks as et
from jaxtele.methods import sap
from jaxtele.recipes import ear
from jaxtele.sim import ear_arena, trial
from jaxtele.studies import sweep, tune

QUIET = ear_arena.ArenaParams(tremor=0.0, tremor_rot=0.0, action_timeout=2.0)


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

    def steps(per_step):  # the first k with 0.1 - k * per_step < pos_tol
        return next(k for k in range(1000) if 0.1 - k * per_step < QUIET.pos_tol - 1e-9)

    T, t, done = ear_arena.teleop_motion(key, start, goal, [0, 0, 0, 0, 0, 0, 0], QUIET)
    assert bool(done) and float(t) == pytest.approx(steps(0.0125) * 0.05) and steps(0.0125) == 8
    np.testing.assert_allclose(np.asarray(T)[:3, 3], start[:3, 3] + [8 * 0.0125, 0, 0], atol=1e-6)
    _, t_fine, done = ear_arena.teleop_motion(key, start, goal, [1, 0, 0, 0, 0, 0, 0], QUIET)
    assert bool(done) and float(t_fine) == pytest.approx(steps(0.0125 / 4) * 0.05) and steps(0.0125 / 4) == 31
    goal[1, 3] += 0.05
    noisy = ear_arena.ArenaParams(action_timeout=2.0)
    T, t, done = ear_arena.teleop_motion(key, start, goal, [0, 1, 0, 0, 1, 0, 0], noisy)  # x and roll held
    T = np.asarray(T)
    assert T[0, 3] == start[0, 3]  # x held exactly
    roll = lambda R: float(et.rpy_from_rot(jnp.asarray(R @ et.HOME_ROT.T))[0])
    assert roll(T[:3, :3]) == pytest.approx(roll(start[:3, :3]), abs=1e-9)  # roll held
    if bool(done):  # the free DOFs settled within the tolerances, the held x is still 10 cm off
        assert abs(T[1, 3] - goal[1, 3]) < noisy.pos_tol
    assert 0 < float(t) <= 2.0 and abs(T[1, 3] - start[1, 3]) > 0.03
    e_p, _ = ear_arena.free_error(T, goal, np.zeros(6, int))
    assert float(e_p[0]) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="params"):
        ear_arena.teleop_motion(key, start, goal, [0, 2, 0, 0, 0, 0, 0], QUIET)


def test_snap_motion_time():
    start = _start()
    n, c = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0]), np.array([0.5, 0.1, 0.02])
    T, t = ear_arena.snap_motion(start, n, c, QUIET)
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
    return ear_arena.Episode(
        *(
            jnp.asarray(a)
            for a in (label, motion, normal, centroid, np.ones((1, 2), bool), start[None].astype(np.float32))
        )
    )


def _closed_form(p):
    """(snap duration, snap travel) of the episode's second action, from the moved start."""
    moved = _start()
    moved[0, 3] += 0.1
    T, t_snap = ear_arena.snap_motion(moved, np.array([0, 0, 1.0]), np.zeros(3), p)
    return float(t_snap), float(np.linalg.norm(np.asarray(T)[:3, 3] - moved[:3, 3]))


def test_completion_times_closed_form():
    """menu: 4 s per action + motion; right recommendations: 0.5 s each; a first recommendation
    holding x: accepted (0.5 s), no motion in its free DOFs, the menu (4 s), then the free move.
    The tool's path: the 10 cm move and the snap's straight line."""
    ep = _episode()
    p = QUIET
    t_snap, travel = _closed_form(p)
    move = 8 * p.dt
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    menu = ear_arena.completion_times(keys[:1], ep, [0], None, p)
    right = ear_arena.completion_times(keys[1:2], ep, [0], np.asarray(ep.label), p)
    held_x = np.array([[sap.teleop_index([0, 1, 0, 0, 0, 0, 0]), sap.N_TELEOP + 1]])
    wrong = ear_arena.completion_times(keys[2:], ep, [0], held_x, p)
    np.testing.assert_allclose(menu["completion_time"], 2 * p.menu_time + move + t_snap, rtol=1e-5)
    np.testing.assert_allclose(right["completion_time"], 2 * p.accept_time + move + t_snap, rtol=1e-5)
    np.testing.assert_allclose(right["top1_right"], 1.0)
    np.testing.assert_allclose(wrong["completion_time"], 2 * p.accept_time + p.menu_time + move + t_snap, rtol=1e-5)
    np.testing.assert_allclose(wrong["fallbacks"], 1.0)
    np.testing.assert_allclose(wrong["top1_right"], 0.5)
    for m in (menu, right, wrong):
        np.testing.assert_allclose(m["path_length"], 8 * 0.0125 + travel, rtol=1e-5)
        np.testing.assert_allclose(m["success"], 1.0)
    with pytest.raises(ValueError, match="recommended"):
        ear_arena.ear_task(ep, p, recommended=np.zeros((1, 1, 3), int))
    with pytest.raises(ValueError, match="which"):
        ear_arena.completion_times(keys[:1], ep, [1], None, p)


def test_gradients_of_the_traced_times_and_speeds():
    """Through the driver's soft path (masked scans): d completion / d menu_time = 2 (two menu
    selections), d / d accept_time = 0, d / d snap_speed = -travel / snap_speed^2 (the snap's
    duration is its travel over the speed: no rotation), d / d hand_speed = 0 (step counts);
    the same as one central difference of the hard trial in snap_speed."""
    ep = _episode()
    p = QUIET
    task = ear_arena.ear_task(ep, p)
    loop = ear_arena.make_loop(task)
    keys = jax.random.split(jax.random.PRNGKey(2), 1)
    samples = ear_arena._episode_samples(task, [0], 1)
    names = ("closed_loop.menu_time", "closed_loop.accept_time", "closed_loop.snap_speed", "closed_loop.hand_speed")

    def cost(x):
        full = trial.full_values(loop, dict(zip(names, x)), 1)
        return trial.evaluate_traced(loop, full, keys, trial.Soft(), samples=samples)["soft_cost"][0]

    x0 = jnp.asarray([p.menu_time, p.accept_time, p.snap_speed, p.hand_speed])
    g = np.asarray(jax.jit(jax.grad(cost))(x0))
    _, travel = _closed_form(p)
    np.testing.assert_allclose(g, [2.0, 0.0, -travel / p.snap_speed**2, 0.0], rtol=1e-4, atol=1e-6)
    h = 1e-3
    hard = lambda s: float(trial.evaluate(loop, {names[2]: s}, keys, samples=samples)["cost"][0])
    assert (hard(p.snap_speed + h) - hard(p.snap_speed - h)) / (2 * h) == pytest.approx(g[2], rel=1e-2)


TINY = {
    "demos.splits": {"jar": [1, 0, 1], "animal": [0, 0, 0], "erase": [1, 0, 1]},
    "task.n_points": 512,
    "task.max_planes": 4,
    "demos.workers": 1,
    "model.sap_epochs": 2,
    "model.rnn_epochs": 2,
    "model.n_seeds": 2,
    "model.hidden": 8,
    "model.d_feature": 4,
    "analysis.tables": ["v", "closed_loop"],
    "n_trials": 4,
    "closed_loop.action_timeout": 1.0,
}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ear")
    cfg = config.load("ear").replace(**TINY)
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
    assert set(cl["metrics"]) == set(ear_arena.GROUPS)
    assert (folder / "closed_loop_completion.png").is_file() and (folder / "model").is_dir()
    csv = (folder / "trials.csv").read_text().splitlines()
    assert csv[0].startswith("group,trial") and sum(line.startswith("menu,") for line in csv) == 4
    assert "Table V" in res["table"] and "Closed loop" in res["table"]
    # Table V's snap-only rows beside the paper's (R+NN 56.6 / 58.5 %, SAP 90.6 / 94.3 %).
    snap = res["table"].split("Table V, snap actions only")[1].split("\n\n")[1].splitlines()[2:]
    assert [line.split(" | ")[:2] for line in snap] == [
        ["| Known", "R+NN"],
        ["| Known", "SAP"],
        ["| Unknown", "R+NN"],
        ["| Unknown", "SAP"],
    ]
    assert [line.split(" | ")[3] for line in snap] == ["56.6", "90.6", "58.5", "94.3"]
    for line, r in zip(snap, rows):
        assert line.split(" | ")[5] == str(r["n_snap"]) and r["n_snap"] >= 0


def test_saved_recommenders_give_the_same_known_rows_and_loop(tiny_run):
    cfg, out, res = tiny_run
    again = recipes.run(cfg.replace(**{"model.path": str(out / "ear"), "analysis.tables": ["v", "closed_loop"]}))
    for a, b in zip(res["tables"]["v"][:2], again["tables"]["v"][:2]):  # the Known rows: saved models
        assert a["top5"]["values"] == b["top5"]["values"]
    for g in ear_arena.GROUPS:
        assert again["tables"]["closed_loop"]["metrics"][g]["completion_time"]["mean"] == pytest.approx(
            res["tables"]["closed_loop"]["metrics"][g]["completion_time"]["mean"]
        )
    assert again["model"]["source"] == str(out / "ear")


def test_config_and_bad_input():
    with pytest.raises(ValueError, match="splits"):
        config.load("ear").replace(**{"demos.splits": {"jar": [1, 0]}})
    with pytest.raises(ValueError, match="tables"):
        config.load("ear").replace(**{"analysis.tables": ["vii"]})
    with pytest.raises(ValueError, match="operator"):
        config.load("ear").replace(**{"closed_loop.operator": "accept_best"})
    assert ear.nominal_label(
        [0, sap.teleop_index(et.Z_ONLY), sap.teleop_index([1, 1, 0, 1, 0, 1, 0]), 130]
    ).tolist() == [True, True, False, True]


def test_sweep_and_tune_on_the_traced_parameters(tiny_run):
    """jaxtele sweep ear over menu_time x operator (the same trials at every point: the menu's
    completion time grows by 2 s per second of menu_time and action exactly where nothing else
    changes) and jaxtele tune ear on menu_time (its gradient is the number of menu selections:
    one step moves it down), on the run's fit."""
    cfg, _, _ = tiny_run
    scfg = cfg.replace(
        **{
            "sweep.params": {
                "closed_loop.menu_time": {"low": 2.0, "high": 3.0, "n": 2},
                "closed_loop.operator": {"values": ["menu", "accept_sap"]},
            },
            "sweep.n_trials": 3,
            "sweep.metric": "completion_time",
        }
    )
    res = sweep.run(scfg)
    assert res["n_points"] == 4 and res["n_trials"] == 3
    by = {
        (res["points"]["closed_loop.menu_time"][i], res["points"]["closed_loop.operator"][i]): s
        for i, s in enumerate(res["summaries"])
    }
    loop = ear.pipeline.build(cfg)
    keys = ear.pipeline.trial_keys(cfg, 0, 3)
    m = trial.evaluate(loop, {"closed_loop.operator": 0.0, "closed_loop.menu_time": 2.0}, keys)
    assert by[(2.0, "menu")]["completion_time"]["mean"] == pytest.approx(float(np.mean(m["completion_time"])), rel=1e-5)
    m3 = trial.evaluate(loop, {"closed_loop.operator": 0.0, "closed_loop.menu_time": 3.0}, keys)
    sel2 = np.asarray(m["selection_time"])
    n_menu = np.round((np.asarray(m3["selection_time"]) - sel2) / 1.0)
    np.testing.assert_allclose(np.asarray(m3["completion_time"]) - np.asarray(m["completion_time"]), n_menu, atol=1e-3)
    assert np.all(n_menu >= 1)
    tcfg = cfg.replace(
        **{
            "tune.params": {"closed_loop.menu_time": {"low": 1.0, "high": 4.0}},
            "tune.steps": 1,
            "tune.batch": 2,
            "tune.n_test": 2,
            "closed_loop.operator": "menu",
        }
    )
    out = tune.run(tcfg)
    assert out["tuned"]["closed_loop.menu_time"] < cfg.closed_loop.menu_time


def test_the_arena_knows_no_protocol():
    """jaxtele.sim.ear_arena / ear_mjx import nothing of results, recipes, config or the CLI (the
    statistics are the recipe's)."""
    import ast
    import inspect

    from jaxtele.sim import ear_mjx

    banned = ("jaxtele.engine.results", "jaxtele.recipes", "jaxtele.engine.config", "jaxtele.cli")
    for module in (ear_arena, ear_mjx):
        tree = ast.parse(inspect.getsource(module))
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [f"{n.module}.{a.name}" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names]
        assert names and not [n for n in names if n.startswith(banned)], module.__name__


# The person's plane selection (ear_tasks.click_plane): the snap label follows the intended surface.


def _lid(center, radius=0.05, step=0.004):
    """Samples (N, 3) of a horizontal disc at center (3,) on a grid of ``step``."""
    g = np.arange(-radius, radius + 1e-9, step)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    xy = xy[np.linalg.norm(xy, axis=1) <= radius]
    return np.concatenate([xy + center[:2], np.full((len(xy), 1), center[2])], axis=1)


def test_expert_choice_follows_the_surface_not_the_features():
    """Two lids side by side at one height; the target lid's extracted plane A is tilted by 20
    degrees (a coarse fit at an edge) and the other lid's plane B is level with its centroid nearest
    to the target's centre. A rule on the plane features (normal within 15 degrees of the surface's,
    nearest centroid) picks B; the person, aiming at the target lid with no click error, picks A
    whatever the features, follows A when the slots are relabelled, and finds no plane when the
    target's samples lie in a plane that is mostly elsewhere."""
    target_c, other_c = np.array([0.5, 0.0, 0.1]), np.array([0.62, 0.0, 0.1])
    pts = np.concatenate([_lid(target_c), _lid(other_c)])
    n_a = len(_lid(target_c))
    labels = np.r_[np.zeros(n_a, int), np.ones(len(pts) - n_a, int)]
    surface = et.Surface(np.array([0.0, 0, 1]), target_c, np.eye(3)[:, :2], np.zeros(2), 0.05)
    on = et.on_surface(pts, surface)
    assert on[:n_a].all() and not on[n_a:].any()
    tilt = np.radians(20)
    normals = np.array([[np.sin(tilt), 0, np.cos(tilt)], [0, 0, 1.0]])
    centroids = np.array([target_c + [0.0, 0.04, 0], target_c + [0.03, 0, 0]])
    ok = np.abs(normals @ surface.normal) > np.cos(np.radians(15))
    rule = int(np.argmin(np.where(ok, np.linalg.norm(centroids - target_c, axis=1), np.inf)))
    assert rule == 1
    cam = np.array([0.5, 0.0, 0.4])
    rng = np.random.default_rng(0)
    picks = {et.click_plane(rng, pts, labels, on, cam, 0.0, 4) for _ in range(20)}
    assert picks == {0}
    assert {et.click_plane(rng, pts, 1 - labels, on, cam, 0.0, 4) for _ in range(20)} == {1}
    np.testing.assert_array_equal(et.intended_planes(labels, on, 4), [True, False, False, False])
    # The target lid inside one plane with two more lids: most of that plane lies elsewhere.
    extra = np.concatenate([pts, _lid(other_c + [0.0, 0.12, 0]), _lid(other_c + [0.0, -0.12, 0])])
    on_extra = np.r_[on, np.zeros(len(extra) - len(pts), bool)]
    merged = np.zeros(len(extra), int)
    assert et.click_plane(rng, extra, merged, on_extra, cam, 0.0, 4) == -1


def test_click_error_rate_closed_form():
    """A 5 cm wide strip (the intended surface) beside another plane, seen from 100 m above (the
    angle under the cursor is the lateral offset): with the aim uniform over the strip and a
    Gaussian click error sigma per axis, the click lands on the other plane with probability
    (sigma / L) (c Q(c) + phi(0) - phi(c)), c = L / sigma (Q the normal tail, phi its density),
    L the width of the strip's grid cells (the boundary lies midway between the two grids): 2,000
    clicks within 4 standard errors, with the strip across x and, turned by 90 degrees, across y
    (the error acts on both axes across the line of sight)."""
    from scipy.stats import norm

    h, L0, sigma = 0.001, 0.05, 0.01
    xs = np.arange(0.0, 2 * L0 - 1e-9, h)
    ys = np.arange(-0.1, 0.1 + 1e-9, 0.002)
    xy = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    c = L0 / sigma  # aims on x = 0, h, ..., L0 - h: cells [-h / 2, L0 - h / 2], the boundary
    expected = (sigma / L0) * (c * norm.sf(c) + norm.pdf(0) - norm.pdf(c))
    n = 2000
    for turn in (False, True):
        pts = np.concatenate([xy[:, ::-1] if turn else xy, np.zeros((len(xy), 1))], axis=1)
        across = pts[:, 1] if turn else pts[:, 0]
        labels = (across > L0 - h / 2).astype(int)
        on = labels == 0
        cam = np.array([0.0, L0 / 2, 100.0] if turn else [L0 / 2, 0.0, 100.0])
        rng = np.random.default_rng(1)
        wrong = np.mean([et.click_plane(rng, pts, labels, on, cam, sigma, 2) == 1 for _ in range(n)])
        assert abs(wrong - expected) < 4 * np.sqrt(expected * (1 - expected) / n), (turn, wrong, expected)


def test_snap_ranks_against_a_loop():
    """ear.snap_ranks on random SAP and R+NN models: the share of snap labels whose top-1
    candidate is a teleop action, and the label's place among the valid planes alone (first,
    within 5), against a loop over the contexts that sorts each context's scores in float64;
    teleop labels do not count, and no snap label gives NaN."""
    rng = np.random.default_rng(4)
    n, n_slots = 40, 8
    valid = rng.random((n, n_slots)) < 0.7
    valid[:, 0] = True
    labels = np.where(
        rng.random(n) < 0.6,
        sap.N_TELEOP + np.array([rng.choice(np.flatnonzero(v)) for v in valid]),
        rng.integers(0, sap.N_TELEOP, n),
    )
    d = sap.context_dim() + 4
    models = {
        "sap": sap.init_sap(jax.random.PRNGKey(5), d, 15, d_feature=3, hidden=6, dtype=jnp.float64),
        "rnn": sap.init_rnn(jax.random.PRNGKey(6), d, 9, d_feature=3, hidden=6, dtype=jnp.float64),
    }
    for kind, model in models.items():
        x = rng.normal(size=(n, d))
        pf = rng.normal(size=(n, n_slots, 15 if kind == "sap" else 9))
        got = ear.snap_ranks(model, x, pf, valid, labels)
        type_miss, first, within5 = [], [], []
        for i in np.flatnonzero(labels >= sap.N_TELEOP):
            s = np.asarray(sap.scores(model, x[i], pf[i], valid[i]), np.float64)
            type_miss.append(int(np.argmax(s)) < sap.N_TELEOP)
            order = [int(j) for j in np.argsort(-s[sap.N_TELEOP :], kind="stable") if valid[i, j]]
            place = order.index(int(labels[i]) - sap.N_TELEOP)
            first.append(place == 0)
            within5.append(place < 5)
        assert np.mean(first) < np.mean(within5) < 1, kind  # neither check is vacuous here
        assert got["snap_top1_teleop"] == pytest.approx(np.mean(type_miss)), kind
        assert got["snap_plane_top1"] == pytest.approx(np.mean(first)), kind
        assert got["snap_plane_top5"] == pytest.approx(np.mean(within5)), kind
    none = ear.snap_ranks(models["rnn"], x[:3], pf[:3], valid[:3], np.zeros(3, int))
    assert all(np.isnan(v) for v in none.values())


def _lid_world(seed, click_sigma, n_points=8192):
    """A 40 x 50 cm table and two jars 20 cm apart whose lids (radius 5.4 cm) lie at one height,
    the tool pointing down 16 cm over the target lid; every observation the expert makes is kept."""
    w = et.World(np.random.default_rng(seed), n_points, 16)
    w.p_variant, w.click_sigma = 0.0, click_sigma
    w.add_box([0.5, 0.1, -0.02], [0.2, 0.25, 0.02])
    for y in (0.0, 0.2):
        w.add_cyl([0.5, y, 0.06], 0.05, 0.06)
        w.add_cyl([0.5, y, 0.13], 0.054, 0.01)
    w.tool = np.eye(4)
    w.tool[:3, :3], w.tool[:3, 3] = et.HOME_ROT, [0.5, 0.0, 0.30]
    seen, observe = [], w.observe
    w.observe = lambda: seen.append(observe()) or seen[-1]
    return w, seen


LID = et.Surface(np.array([0.0, 0, 1]), np.array([0.5, 0.0, 0.14]), np.eye(3)[:, :2], np.zeros(2), 0.054)


def _on_lid(obs, k):
    """Whether plane slot k of an observation lies mostly on the target lid, by the lid's
    geometry in float64 (within 6 mm of its plane, inside its rim)."""
    p = obs["points"][(obs["labels"] == k) & obs["mask"]]
    on = (np.abs(p[:, 2] - 0.14) <= 0.006) & (np.hypot(p[:, 0] - 0.5, p[:, 1]) <= 0.06)
    return len(p) > 0 and on.mean() >= 0.5


def test_the_expert_snaps_until_it_selects_the_intended_surface():
    """World.snap on two lids at one height: each selection is a recorded snap to a valid plane of
    what the camera saw, the person selects again after a plane that is not mostly on the target
    lid and stops at the first that is (at most MAX_CLICKS selections, or fewer when the next view
    holds no plane mostly on the lid, then a Sensitive free teleop onto the surface); a snap that
    reaches the lid leaves the tool axis on its normal and the tip D_SNAP above it. Without a
    click error the first selection is right; with a 3 cm click error some people select again
    and reach the lid, some run out of selections; a surface with no plane in view gives the
    Sensitive free teleop alone."""
    sensitive_free = sap.teleop_index((1, 0, 0, 0, 0, 0, 0))
    outcomes = set()
    for seed, sigma in [(0, 0.0)] + [(s, 0.03) for s in range(1, 9)]:
        w, seen = _lid_world(seed, sigma)
        reached = w.snap(LID)
        labels = [r[4] for r in w.records]
        snaps = [lab - sap.N_TELEOP for lab in labels if lab >= sap.N_TELEOP]
        assert labels[: len(snaps)] == [sap.N_TELEOP + j for j in snaps]
        intended = [_on_lid(seen[i], j) for i, j in enumerate(snaps)]
        assert all(bool(np.asarray(seen[i]["planes"].valid)[j]) for i, j in enumerate(snaps))
        assert not any(intended[:-1]) and 1 <= len(snaps) <= et.MAX_CLICKS, (seed, intended)
        assert reached == intended[-1], seed
        if reached:
            assert len(labels) == len(snaps)
            axis = w.tool[:3, 0]
            assert abs(axis[2]) > np.cos(np.radians(3)), (seed, axis)
            assert abs(w.tool[2, 3] - 0.14 - et.D_SNAP) < 0.004, seed
            if len(snaps) == 1:  # a snap keeps the tip's projection: over the lid when it started there
                assert np.hypot(w.tool[0, 3] - 0.5, w.tool[1, 3]) < 0.05, seed
        else:  # out of selections, or the next view shows no plane mostly on the lid
            assert labels[-1] == sensitive_free and len(labels) == len(snaps) + 1, seed
            if len(snaps) < et.MAX_CLICKS:
                last = seen[len(snaps)]
                assert not any(_on_lid(last, k) for k in np.flatnonzero(np.asarray(last["planes"].valid))), seed
        if sigma == 0:
            assert reached and len(snaps) == 1
        outcomes.add((reached, len(snaps) > 1))
    assert {(True, False), (True, True), (False, True)} <= outcomes, outcomes
    # A surface nowhere in view: no snap, one Sensitive free teleop towards its snap pose.
    w, _ = _lid_world(0, 0.0)
    far = LID._replace(point=np.array([0.5, 0.0, 0.25]))
    assert not w.snap(far)
    assert [r[4] for r in w.records] == [sensitive_free]
    goal = np.asarray(et.snap_target(jnp.asarray(w.records[0][5]), jnp.asarray(far.normal), jnp.asarray(far.point)))
    assert np.linalg.norm(w.tool[:3, 3] - goal[:3, 3]) < 0.02
