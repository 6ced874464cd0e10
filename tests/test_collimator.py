"""Paper 002's collimator task and loop (jaxtele.sim.collimator) and its recipe (jaxtele.recipes.collimator).

One closed loop at P1, batch 2, for the tests (besides the demonstrator's at P0): the CLI's tiny run
(demonstrations at P0, the fitted GMM + the variant) builds it; MAN / HSC / SSC on the same two trials at P1 through it, recorded; the
checks recompute from the records, independently of the loop: the SSC product (shared_control.ssc),
the HSC torque with the full 6 x 6 DARE gain (shared_control.hsc_gain, not the loop's isotropic
split), the fighting metric in NumPy, the lag plant step, the pins' constraint, the phase durations
from the event times, the soft completion time (a NumPy reference and its hard limit). The CLI's
sweep and the tune's held-out evaluation reuse the run's compiled batch; the tiny tune (HSC, R_H)
compiles the one soft gradient step, which the finite-difference check calls again (its value and
gradient at the start are the tune's first step). Without a loop: the "pose.kinematic" plant's step
against NumPy, the phase table's censored and completed-only means on hand-made records.
"""

import json
import math
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.special import expit

from jaxtele import cli
from jaxtele.core import manifold as mf
from jaxtele.core.static import FrozenMap
from jaxtele.engine import config, report, results
from jaxtele.engine import pipeline as PL
from jaxtele.methods import shared_control as sc
from jaxtele.recipes import builders
from jaxtele.recipes import collimator as rc
from jaxtele.sim import collimator as col
from jaxtele.sim import metrics, plants, trial
from jaxtele.sim import operators as ops
from jaxtele.studies import sensitivity, tune

N_STEPS = 1100  # 22 s (task.timeout of TINY): most trials complete (about 13-20 s)
N = 2


def _rot(q):
    """scipy Rotation of a (w, x, y, z) quaternion."""
    q = np.asarray(q, np.float64)
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def test_yaw_tilt_decomposition_and_the_geometry():
    rng = np.random.default_rng(0)
    g = np.asarray(col.GRASP_QUAT)
    for _ in range(5):
        yaw = rng.uniform(-1.0, 1.0)
        axis = np.r_[rng.normal(size=2), 0.0]
        axis /= np.linalg.norm(axis)
        tilt = rng.uniform(0.0, 0.3)
        q = (Rotation.from_rotvec(tilt * axis) * Rotation.from_rotvec([0, 0, yaw]) * _rot(g)).as_quat()
        y, swing, tv = col.yaw_tilt(jnp.asarray([q[3], q[0], q[1], q[2]]), jnp.asarray(g))
        assert abs(float(y) - yaw) < 1e-9
        np.testing.assert_allclose(np.asarray(tv), tilt * axis, atol=1e-9)
    geo = col.geometry()
    assert geo.seat == pytest.approx((0.0, 0.0, 0.24)) and geo.pin_top == pytest.approx(0.24)
    s = col.collimator("P2").sample(jax.random.PRNGKey(0))
    pos, yaw = geo.locations["P2"]
    np.testing.assert_allclose(np.asarray(s.goals[0]), np.asarray(pos) + np.array([0, 0, 0.24]), atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(s.goal_frames.A[0, 0]), Rotation.from_rotvec([0, 0, yaw]).as_matrix(), atol=1e-6
    )
    with pytest.raises(ValueError, match="location"):
        col.collimator("P3")
    with pytest.raises(ValueError, match="pose.hsc_yield"):
        col.collimator("P1", pose=col.PoseParams(hsc_yield=1.5))


def test_config_schema_defaults_are_the_loop_defaults():
    task = config.schema_of("collimator")["task"]
    for name, value in zip(col.PoseParams._fields, col.PoseParams()):
        assert task[name].default == pytest.approx(value), name
    arb = config.schema_of("collimator")["arbiter"]
    assert (arb["sigma_h_x"].default, arb["sigma_h_y"].default, arb["sigma_h_z"].default) == sc.PAPER_SIGMA_H
    assert (arb["r_h_x"].default, arb["r_h_y"].default, arb["r_h_z"].default) == sc.PAPER_R_H
    cfg = config.load(config.shipped()["collimator"])
    assert cfg.n_trials >= 1000 and tuple(cfg.task.locations) == ("P1", "P2")


def _hand_record(events: dict, n_steps: int, dt: float) -> trial.TrialRecord:
    """A TrialRecord of n_steps steps whose conditions latch at the given steps {condition: k}."""
    k = np.arange(n_steps)
    conds = {c: jnp.asarray(k >= events[c]) if c in events else jnp.zeros(n_steps, bool) for c in col.CONDITIONS}
    z3 = jnp.zeros((n_steps, 3))
    return trial.TrialRecord(
        time=jnp.asarray(k * dt),
        dt=jnp.asarray(dt),
        ee=z3,
        operator_cmd=z3,
        command=z3,
        alpha=jnp.zeros(n_steps),
        probs=jnp.ones((n_steps, 1)),
        confidence=jnp.ones(n_steps),
        true_goal=jnp.zeros(n_steps, jnp.int32),
        hand=z3,
        correction=z3,
        conditions=conds,
    )


def test_phase_table_censored_and_completed_only_means():
    """Two hand-made trials of 10 steps of 0.5 s: one completes every phase (1 s each), the other
    enters at 1 s, grasps at 2 s and never leaves the zone (its removal censored at the trial's end,
    4.5 - 2 = 2.5 s; its replacing never starts: 0 s, not complete). The table's censored rows are
    the plain means, its completed-only rows the means over the completing trial."""
    spec = col.collimator("P1").metric_spec
    recs = [
        _hand_record({"entered": 1, "grasped": 3, "removed": 5, "reentered": 6, "released": 8}, 10, 0.5),
        _hand_record({"entered": 2, "grasped": 4}, 10, 0.5),
    ]
    ms = [metrics.compute(r, spec) for r in recs]
    m = {k: np.stack([np.asarray(x[k]) for x in ms]) for k in ms[0]}
    np.testing.assert_allclose(m["phase_removal"], [1.0, 2.5])
    np.testing.assert_allclose(m["phase_replacing"], [1.0, 0.0])
    summ = {**results.summarize(m), **rc.phase_summaries(m)}
    expect = {"grasping": (1.0, 1.0), "removal": (1.75, 1.0), "replacing": (0.5, 1.0)}
    for p, (censored, completed) in expect.items():
        assert summ[f"phase_{p}"]["mean"] == pytest.approx(censored)
        assert summ[f"phase_{p}_completed"]["mean"] == pytest.approx(completed)
        assert summ[f"phase_{p}_completed"]["n"] == (2 if p == "grasping" else 1)
    table = report.metric_table({"g": summ}, rc.TABLE).splitlines()
    row = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1] for line in table[2:]}
    assert row[f"removal, {rc.CENSORED} [s]"].startswith("1.750 [")
    assert row[f"removal, {rc.COMPLETED} [s]"].startswith("1.000 [")
    assert row["removal: trials that completed it"].startswith("50.0%")
    # no trial completed a phase: its completed-only row stays empty rather than a mean of nothing
    none = rc.phase_summaries({**m, "phase_removal_complete": np.zeros(2, bool)})
    assert "phase_removal_completed" not in none and "phase_grasping_completed" in none


def test_pose_plant_step_against_numpy():
    """The "pose.kinematic" plant: one step toward a pose target against the lag in NumPy (position
    and, on S^3, orientation); pose / place round-trip; a physics without a pose plant is an error."""
    task = col.collimator("P1")
    smp = task.sample(jax.random.PRNGKey(0))
    control = trial.ControlParams()
    plant = plants.pose_kinematic_plant(task, smp, control, jnp.float64)
    gain = 1.0 - math.exp(-control.dt / control.lag_time)
    rng = np.random.default_rng(1)
    target_p = np.asarray(smp.ee_start) + rng.normal(size=(1, 3)) * 0.1
    q = Rotation.from_rotvec(rng.normal(size=3) * 0.8).as_quat()
    target_q = np.r_[q[3], q[:3]][None]
    ee, quat = plant.parts["pose"](plant.step_pose(plant.state, jnp.asarray(target_p), jnp.asarray(target_q)))
    np.testing.assert_allclose(
        np.asarray(ee), np.asarray(smp.ee_start) + gain * (target_p - np.asarray(smp.ee_start)), atol=1e-12
    )
    assert _same_rotation(quat[0], _step(np.asarray(smp.ee_quat[0]), target_q[0], gain), 1e-9)
    ee_o, rot_o = plant.observe(plant.parts["place"](plant.state, jnp.asarray(target_p), jnp.asarray(target_q)))
    np.testing.assert_allclose(np.asarray(ee_o), target_p, atol=1e-12)
    np.testing.assert_allclose(np.asarray(rot_o[0]), _rot(target_q[0]).as_matrix(), atol=1e-9)
    held = plant.parts["pose"](plant.step(plant.state, jnp.asarray(target_p)))[1]  # positions only: orientation held
    np.testing.assert_allclose(np.asarray(held), np.asarray(smp.ee_quat), atol=1e-12)
    loop = trial.Loop(
        task=task, physics="mjx", n_steps=2, control=control, base=FrozenMap({}), build=col.collimator_loop
    )
    with pytest.raises(ValueError, match="physics"):
        col.collimator_loop(loop, smp, {}, None)


# [arbiter] method (the condition of sweep and tune; a run does all three) is HSC for every command
# here: the base values are part of a loop's identity (its jit cache key), so the run, the sweep and
# the tune's held-out evaluation share one compiled batch of trials
TINY = [
    "--set",
    "demos.n_demos=3",
    "--set",
    'task.locations=["P1"]',
    "--set",
    "task.timeout=22.0",
    "--set",
    'arbiter.method="hsc"',
    "--set",
    "batch_size=2",
    "--set",
    "sweep.chunk=2",
    "--set",
    "tune.batch=2",
    "--set",
    "tune.n_test=2",
    "--no-progress",
]
TUNE = [
    "--set",
    'tune.params={"arbiter.r_h_x" = {low = 10.0, high = 600.0}, "arbiter.r_h_z" = {low = 10.0, high = 600.0}}',
]


def _sets(args):
    return [a for a, prev in zip(args[1:], args) if prev == "--set"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The CLI's tiny run (demonstrations at P0, the fitted GMM + the variant, MAN / HSC / SSC at P1):
    its loop (the fit is cached per process) is the one loop every test here runs, batch 2."""
    out = tmp_path_factory.mktemp("collimator")
    assert cli.main(["run", "collimator", "--trials", "2", "--out", str(out)] + TINY) == 0
    return json.loads((out / "collimator" / "results.json").read_text()), out


@pytest.fixture(scope="module")
def loop_records(tiny_run):
    """MAN / HSC / SSC on the same N trials at P1 through the tiny run's loop, recorded."""
    cfg = config.apply_sets(config.load(config.shipped()["collimator"]), _sets(TINY))
    loop = PL.build(cfg)
    keys = trial.trial_keys(jax.random.PRNGKey(3), 0, N)
    m, rec, smp = trial.run(
        loop,
        {"arbiter.method": np.repeat(np.arange(3.0), N)},
        jnp.concatenate([keys] * 3),
        batch_size=2,
        with_records=True,
    )
    return loop, jax.tree.map(np.asarray, m), jax.tree.map(np.asarray, rec), jax.tree.map(np.asarray, smp)


def _step(q, target, gain):
    """The lag plant's orientation step in NumPy: Exp(gain rv(q -> target)) q."""
    r = (_rot(target) * _rot(q).inv()).as_rotvec()
    out = (Rotation.from_rotvec(gain * r) * _rot(q)).as_quat()
    return np.r_[out[3], out[:3]]


def _same_rotation(a, b, atol):
    return min(np.abs(np.asarray(a) - np.asarray(b)).max(), np.abs(np.asarray(a) + np.asarray(b)).max()) < atol


def test_events_phases_and_the_pins(loop_records):
    loop, m, rec, smp = loop_records
    assert m["success"].sum() >= N  # most trials complete in 22 s
    dt = loop.control.dt
    for i in np.nonzero(m["success"])[0]:
        t = [m[f"t_{c}"][i] for c in col.CONDITIONS]
        assert np.all(np.diff(t) >= 0), t
        assert m["phase_grasping"][i] == pytest.approx(t[1] - t[0], abs=1e-5)
        assert m["phase_removal"][i] == pytest.approx(t[2] - t[1], abs=1e-5)
        assert m["phase_replacing"][i] == pytest.approx(t[4] - t[3], abs=1e-5)
        d = np.linalg.norm(rec.trial.ee[i] - smp.goals[i, 0], axis=-1)
        k0 = int(round(t[0] / dt))
        assert d[k0] < 0.08 and np.all(d[:k0] >= 0.08)  # GRASPING starts at entering the 0.08 m zone
    # held by the pins: grasped, less than the pins' length up, the hand is over the seat
    c_p, c_q = smp.extras["frame_pos"], smp.extras["frame_quat"]
    seat = np.asarray(col.geometry().seat)
    n_pinned = 0
    for i in range(3 * N):
        x = _rot(c_q[i]).inv().apply(rec.trial.ee[i] - c_p[i])
        pinned = rec.grasped[i] & (x[:, 2] - seat[2] < 0.04 - 1e-4)
        pinned[1:] &= pinned[:-1]
        n_pinned += pinned.sum()
        np.testing.assert_allclose(x[pinned, :2], np.broadcast_to(seat[:2], (pinned.sum(), 2)), atol=1e-5)
    assert n_pinned > 0


def test_man_ssc_hsc_recomputed_from_the_records(loop_records):
    loop, m, rec, smp = loop_records
    gain = 1.0 - math.exp(-loop.control.dt / loop.control.lag_time)
    pp = col.PoseParams()
    A, B = sc.hsc_system(pp.interface_inertia, pp.interface_damping, loop.control.dt)
    cov_h = np.diag(sc.PAPER_SIGMA_H)
    man, hsc, ssc = range(0, N), range(N, 2 * N), range(2 * N, 3 * N)
    assert np.all(rec.trial.alpha[list(man)] == 0) and np.all(rec.torque[list(man)] == 0)
    assert np.all(m["fight_impulse"][list(man) + list(ssc)] == 0)
    checked = {"man": 0, "ssc": 0, "hsc": 0}
    for i in list(man) + list(ssc) + list(hsc):
        for k in range(30, N_STEPS - 1, 97):
            if rec.grasped[i, k] or rec.grasped[i, k + 1]:
                continue  # the constraints act: not the free lag step
            mu, cov, _ = sc.automation_in_frame(
                loop.model, smp.extras["frame_pos"][i], smp.extras["frame_quat"][i], rec.trial.ee[i, k]
            )
            if i in ssc:
                target, _, _ = sc.ssc(mu, cov, rec.interface_quat[i, k], cov_h)
                kind = "ssc"
            else:
                target = rec.interface_quat[i, k]
                kind = "man" if i in man else "hsc"
            assert _same_rotation(rec.quat[i, k + 1], _step(rec.quat[i, k], np.asarray(target), gain), 2e-5), (i, k)
            if i in hsc:
                K = sc.hsc_gain(cov, np.asarray(sc.PAPER_R_H), A, B)  # the full DARE
                omega = -np.asarray(mf.log(mf.S3, rec.interface_quat[i, k], rec.interface_quat[i, k - 1])) / 0.02
                u = np.asarray(sc.hsc_torque(K, mu, rec.interface_quat[i, k], omega))
                # float32 records: omega is a difference of quaternions over 20 ms
                np.testing.assert_allclose(rec.torque[i, k], 0.5 * u, rtol=2e-3, atol=2e-5)
            checked[kind] += 1
    assert min(checked.values()) >= 3, checked
    # fighting: |tau| dt where the operator's intended rotation runs against the torque (valid window)
    for i in hsc:
        k_end = int(round(m["completion_time"][i] / 0.02)) if m["success"][i] else N_STEPS - 1
        tau, om = rec.torque[i, : k_end + 1], rec.omega[i, : k_end + 1]
        against = np.sum(tau * om, axis=-1) < 0
        assert m["fight_impulse"][i] == pytest.approx(0.02 * np.linalg.norm(tau[against], axis=-1).sum(), rel=1e-4)
        assert m["fight_work"][i] == pytest.approx(-0.02 * np.sum(tau[against] * om[against]), rel=1e-4)
    assert np.all(m["fight_impulse"][list(hsc)] > 0) and np.all(m["mean_alpha"][list(ssc)] > 0)


HSC_VALUES = (
    "task.wrist_stiffness",
    "task.wrist_damping",
    "task.interface_inertia",
    "task.interface_damping",
    "task.hsc_yield",
)


def _wrist_map(stiffness, damping, inertia, dt, n_sub):
    """(M (2, 2), b (2,)): one control step of the hand on the handle, [d, d'] -> M [d, d'] + b tau per
    axis, for I d'' = tau - k d - c d' by n_sub semi-implicit Euler substeps (NumPy, float64)."""
    h = dt / n_sub

    def step(d, v, tau):
        for _ in range(n_sub):
            v = v + h * (tau - stiffness * d - damping * v) / inertia
            d = d + h * v
        return np.array([d, v])

    return np.stack([step(1.0, 0.0, 0.0), step(0.0, 1.0, 0.0)], axis=1), step(0.0, 0.0, 1.0)


def test_hsc_values_move_hsc_alone_through_the_hand_and_the_lqr(loop_records):
    """The wrist, the master and hsc_yield (traced ``task.*``): MAN and SSC run every trial to the same
    metrics at the upper ends of their ranges; HSC moves with each one alone; the recorded deflection
    follows the wrist's dynamics at the trial's values (each step predicted from the two before) and
    the torque is the full-DARE LQR on the trial's interface (eq 9, 13-14)."""
    loop, m0, _, _ = loop_records
    dt, n_sub = loop.control.dt, col.PoseParams().hsc_substeps
    low = {k: rc.OUR_VALUES[k][0] for k in HSC_VALUES}
    high = {k: rc.OUR_VALUES[k][1] for k in HSC_VALUES}
    base = {k: float(loop.base[k]) for k in HSC_VALUES}
    settings = [(0.0, high), (2.0, high), (1.0, low), (1.0, high)]
    settings += [(1.0, {**base, k: high[k]}) for k in HSC_VALUES]  # one value at a time
    values = {"arbiter.method": np.repeat([s[0] for s in settings], N)}
    values.update({k: np.repeat([s[1][k] for s in settings], N) for k in HSC_VALUES})
    keys = jnp.concatenate([trial.trial_keys(jax.random.PRNGKey(3), 0, N)] * len(settings))
    m, rec, smp = trial.run(loop, values, keys, batch_size=2, with_records=True)
    m, rec, smp = jax.tree.map(np.asarray, m), jax.tree.map(np.asarray, rec), jax.tree.map(np.asarray, smp)

    def rows(j):
        return slice(j * N, (j + 1) * N)

    for j, method in ((0, 0), (1, 2)):  # MAN, SSC: as at the config's values, trial by trial
        for name in m:
            np.testing.assert_array_equal(m[name][rows(j)], m0[name][rows(method)], err_msg=name)
    moved = ("fight_impulse", "fight_work", "assist_impulse", "completion_time")
    for j in range(2, len(settings)):
        assert any(not np.array_equal(m[n][rows(j)], m0[n][rows(1)]) for n in moved), settings[j]
    n_checked = 0
    for j in range(2, len(settings)):
        v = settings[j][1]
        M, b = _wrist_map(
            v["task.wrist_stiffness"],
            v["task.interface_damping"] + v["task.wrist_damping"],
            v["task.interface_inertia"],
            dt,
            n_sub,
        )
        A, B = sc.hsc_system(v["task.interface_inertia"], v["task.interface_damping"], dt)
        for i in range(j * N, (j + 1) * N):
            # q_s = Exp(d) q_operator: the deflection d (world); the torque in the world frame
            defl = np.stack(
                [(_rot(s) * _rot(o).inv()).as_rotvec() for s, o in zip(rec.interface_quat[i], rec.operator_quat[i])]
            )
            tau = np.stack([_rot(s).apply(t) for s, t in zip(rec.interface_quat[i], rec.torque[i])])
            assert np.abs(defl).max() > 1e-3
            for k in range(30, N_STEPS - 2, 37):
                rate = (defl[k + 1] - M[0, 0] * defl[k] - b[0] * tau[k]) / M[0, 1]
                d2 = M[0, 0] * defl[k + 1] + M[0, 1] * (M[1, 0] * defl[k] + M[1, 1] * rate + b[1] * tau[k])
                np.testing.assert_allclose(defl[k + 2], d2 + b[0] * tau[k + 1], rtol=0, atol=2e-5)
                n_checked += 1
            for k in range(60, N_STEPS - 1, 211):
                mu, cov, _ = sc.automation_in_frame(
                    loop.model, smp.extras["frame_pos"][i], smp.extras["frame_quat"][i], rec.trial.ee[i, k]
                )
                K = sc.hsc_gain(cov, np.asarray(sc.PAPER_R_H), A, B)
                omega = -np.asarray(mf.log(mf.S3, rec.interface_quat[i, k], rec.interface_quat[i, k - 1])) / dt
                u = np.asarray(sc.hsc_torque(K, mu, rec.interface_quat[i, k], omega))
                np.testing.assert_allclose(rec.torque[i, k], 0.5 * u, rtol=2e-3, atol=2e-5)
    assert n_checked > 100


def test_values_marked_ours_say_so_with_their_range_and_are_refused_outside_their_domain():
    """Every value of ``OUR_VALUES``: its config key's help says OUR VALUE with the same range; a value
    outside the key's allowed values is refused before any trial, by a sweep's check and by a
    sensitivity analysis whose range reaches it."""
    cfg = config.load("collimator")
    for name, (low, high) in rc.OUR_VALUES.items():
        table, _, key = name.partition(".")
        field = cfg.schema[table][key]
        assert "OUR VALUE" in field.help and f"range {low:g}-{high:g}" in field.help, (name, field.help)
        bad = [-1.0] + ([0.0] if field.check(0.0) else []) + ([1.5] if key == "hsc_yield" else [])
        for v in bad:
            with pytest.raises(ValueError, match=re.escape(name)):
                PL.check_values(cfg, {name: [v]})
    with pytest.raises(ValueError, match="hsc_yield"):
        sensitivity.run(cfg, {"task.hsc_yield": (0.0, 2.0)}, n=2, metric="completion_time", n_trials=1)


def test_jaxtele_run_collimator_tiny(tiny_run):
    res, out = tiny_run
    assert set(res["metrics"]) == {"P1/MAN", "P1/HSC", "P1/SSC"}
    assert res["model"]["n_demos"] == 3 and res["model"]["demo_success"] == 1.0
    assert set(res["table_ii"]) == {"MAN != HSC", "MAN != SSC"}
    assert res["paper_table_ii"]["MAN != SSC"]["grasping"] == [0.06, 0.25]
    assert res["conditions"] == {"sigma_h": [0.5, 0.5, 0.001], "r_h": [75.0, 75.0, 150.0]}
    assert (out / "collimator" / "fig6_phase_durations.png").exists() and (out / "collimator" / "model").is_dir()
    lines = (out / "collimator" / "trials.csv").read_text().splitlines()
    assert len(lines) == 1 + 3 * 2


def test_jaxtele_sweep_collimator_tiny(tiny_run, tmp_path):
    """A grid of R_H's z and Sigma_H's z under HSC: Sigma_H acts on SSC only, so points that differ
    in it alone run the same trials to the same per-trial metrics, and R_H's z moves them."""
    assert (
        cli.main(
            [
                "sweep",
                "collimator",
                "--trials",
                "2",
                "--out",
                str(tmp_path),
                "--set",
                'sweep.params={"arbiter.r_h_z" = {values = [75.0, 300.0]}, '
                '"arbiter.sigma_h_z" = {values = [0.001, 0.5]}}',
            ]
            + TINY
        )
        == 0
    )
    folder = tmp_path / "collimator-sweep"
    doc = json.loads((folder / "results.json").read_text())
    assert doc["n_points"] == 4
    rows = results.load(folder).trials
    rows = {k: np.asarray(rows[k]) for k in (rows.columns if hasattr(rows, "columns") else rows)}
    per_point = {p: rows["fight_impulse"][rows["point"] == p] for p in range(4)}
    r_h_z = np.asarray(doc["points"]["arbiter.r_h_z"])
    for a in range(4):
        for b in range(a + 1, 4):
            same = np.array_equal(per_point[a], per_point[b])
            assert same == (r_h_z[a] == r_h_z[b]), (a, b, per_point)


def _np_soft_completion(time, decision, outcome, margin, completion, horizon, temperature):
    """NumPy reference of collimator.soft_completion_time, attempt by attempt."""
    total = completion
    for g in range(len(col.DECISIONS)):
        idx = np.nonzero(decision == g)[0]
        if idx.size == 0:
            continue
        surv, e = 1.0, 0.0
        for i in idx:
            m = max(margin[i], col.MARGIN_FLOOR) if outcome[i] else min(margin[i], -col.MARGIN_FLOOR)
            c = float(expit(m / temperature))
            e += time[i] * c * surv
            surv *= 1.0 - c
        done = bool(outcome[idx].any())
        tau = time[idx[-1]] if done else horizon
        total += e + (tau + col.RETRY_TIME if done else horizon) * surv - tau
    return total


def test_soft_completion_time_reference_and_its_hard_limit(loop_records):
    """The surrogate against its NumPy reference on the recorded decisions, and |soft - hard| falling
    to 0 with the temperature; the soft release margin gives metrics.soft the surrogate's time."""
    loop, m, rec, smp = loop_records
    horizon = N_STEPS * 0.02
    f = jax.jit(col.soft_completion_time)
    assert np.sum(rec.decision >= 0) > 3 * 3 * N  # at least the four checks of most trials
    gaps = []
    for temp in (0.3, 0.1, 0.01, 1e-3, 1e-4, 1e-5):
        cases = [
            (rec.trial.time[i], rec.decision[i], rec.outcome[i], rec.margin[i], m["completion_time"][i], horizon, temp)
            for i in range(3 * N)
        ]
        soft = np.array([float(f(*c)) for c in cases])
        ref = [_np_soft_completion(*c) for c in cases]
        np.testing.assert_allclose(soft, ref, rtol=1e-10)
        gaps.append(np.abs(soft - m["completion_time"]).max())
    # not monotone (a retry's cost and an earlier success pull opposite ways), but to 0 once the
    # temperature is below the margins (|margin| >= MARGIN_FLOOR = 1e-3)
    assert gaps[0] > 0.05 and gaps[-2] < 1e-3 and gaps[-1] < 1e-9, gaps
    r0 = jax.tree.map(lambda x: x[0], rec.trial)
    for tau in (13.37, 21.999):
        margin = col.release_margin(jnp.asarray(tau), N_STEPS, 0.02, 0.1)
        got = metrics.soft(r0._replace(margins={"released": margin}), loop.task.metric_spec, temperature=0.1)
        assert float(got["soft_completion_time"]) == pytest.approx(tau, rel=1e-9)


@pytest.fixture(scope="module")
def tiny_tune(tiny_run, tmp_path_factory):
    """`jaxtele tune collimator` at the tiny size: HSC, R_H's x and z, 2 steps of 2 trials."""
    out = tmp_path_factory.mktemp("collimator-tune")
    assert cli.main(["tune", "collimator", "--steps", "2", "--out", str(out)] + TINY + TUNE) == 0
    return json.loads((out / "collimator-tune" / "results.json").read_text())


def test_jaxtele_tune_collimator_moves_r_h(tiny_tune):
    doc = tiny_tune
    grads = np.array([doc["history"][f"grad.{n}"] for n in ("arbiter.r_h_x", "arbiter.r_h_z")])
    assert np.all(np.isfinite(grads)) and np.all(np.abs(grads).sum(axis=0) > 0), grads
    for n in ("arbiter.r_h_x", "arbiter.r_h_z"):
        assert abs(doc["tuned"][n] - doc["initial"][n]) > 1.0, (n, doc["tuned"][n], doc["initial"][n])


def test_soft_objective_gradient_against_finite_differences(tiny_tune):
    """The tuning step's gradient against a finite difference of the same soft objective (float64),
    finite where the variant's gain has tied eigenvalues; the tuned R_H has a lower soft objective
    than the start on the first step's trials. The value and the gradient at the start are the
    CLI tune's first step (its history: trials 0 .. B - 1 from the initial R_H, a fresh optimiser),
    the differences evaluate the same compiled step (no new compilation)."""
    cfg = builders.resolve_physics(config.apply_sets(config.load(config.shipped()["collimator"]), _sets(TINY + TUNE)))
    spec = tune.space(cfg)
    delay = ops.delay_steps(config.operator_params(cfg), trial.ControlParams().dt)
    step = tune.make_step(
        PL.build(cfg, physics="kinematic", delay_steps=delay),
        spec,
        tune.soft_settings(cfg),
        cfg.tune.optimizer,
        cfg.tune.learning_rate,
        path_weight=cfg.tune.path_weight,
    )
    lo = np.array([spec[n]["low"] for n in spec])
    span = np.array([spec[n]["high"] - spec[n]["low"] for n in spec])
    u0 = (np.array(list(tiny_tune["initial"].values())) - lo) / span
    keys = PL.trial_keys(cfg, 0, cfg.tune.batch)
    opt = step.transformation().init(jnp.asarray(u0))
    n_compiled = tune.compiled_steps()

    def loss(u):
        return float(step(jnp.asarray(u), opt, keys)[2])

    value = tiny_tune["history"]["loss"][0]
    g_u = np.array([tiny_tune["history"][f"grad.{n}"][0] for n in spec]) * span
    assert np.isfinite(value) and np.all(np.isfinite(g_u)) and np.all(g_u != 0), g_u
    # along one direction, scaled so that every component adds a comparable share (1, 1/2, ...) to
    # the directional derivative (none can hide); one-sided from the start's value
    d = np.linspace(1.0, 0.5, len(spec)) / np.abs(g_u)
    h, d = 1e-6, d / np.abs(d).max()
    fd = (loss(u0 + h * d) - value) / h
    np.testing.assert_allclose(g_u @ d, fd, rtol=1e-4)
    u1 = (np.array(list(tiny_tune["tuned"].values())) - lo) / span
    assert loss(u1) < value, (loss(u1), value)
    assert tune.compiled_steps() == n_compiled  # the CLI's compiled step


def test_the_report_says_what_a_paired_sensitivity_output_is_made_of(tmp_path):
    """experiments/collimator_report.py --sensitivity on a hand-made folder (n = 1, one parameter: rows
    A and B are points 0 and 1, their baselines 3 and 4): the means per metric and the halves'
    shares and paired differences, recomputed by hand."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import collimator_report

    names = collimator_report.MECHANISM
    rng = np.random.default_rng(7)
    trials = {p: {k: rng.integers(0, 4, size=2).astype(float) for k in names} for p in range(6)}
    for p in range(6):
        trials[p]["completion_time"] = rng.uniform(10.0, 30.0, size=2)
    ct = np.stack([trials[p]["completion_time"] for p in range(6)])
    res = {
        "kind": "sensitivity",
        "n": 1,
        "n_trials": 2,
        "n_points": 6,
        "baseline": {"arbiter.method": "man"},
        "params": {"task.hsc_yield": [0.0, 1.0]},
        "points": {"task.hsc_yield": [0.2, 0.8, 0.5] * 2},
        "outputs": (ct[:3] - ct[3:]).mean(axis=1).tolist(),
    }
    folder = results.write_run(tmp_path, "s", res, trials, kind="sensitivity", key="point")
    text = collimator_report.mechanism(folder)
    for k in names:
        own = np.mean([trials[p][k] for p in (0, 1)])
        base = np.mean([trials[p][k] for p in (3, 4)])
        assert f"| {k} | {own:.3f} | {base:.3f} | {own - base:+.3f} |" in text, k
    out = (ct[:2] - ct[3:5]).mean(axis=1)
    d = {
        k: [np.mean(trials[p][k] - trials[p + 3][k]) for p in (0, 1)] for k in ("success", "lift_jams", "lock_failures")
    }
    row = (
        f"| task.hsc_yield | {float(out[0] < 0):.0%} / {float(out[1] < 0):.0%} | {out[0]:+.2f} / {out[1]:+.2f} | "
        + " | ".join(f"{d[k][0]:+.2f} / {d[k][1]:+.2f}" for k in ("success", "lift_jams", "lock_failures"))
        + " |"
    )
    assert row in text, text
    with pytest.raises(ValueError, match="baseline"):
        collimator_report.mechanism(
            results.write_run(tmp_path, "t", {**res, "baseline": {}}, trials, kind="sensitivity", key="point")
        )
