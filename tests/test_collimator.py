"""Paper 002's collimator task and loop (jaxtele.sim.collimator) and its recipe (jaxtele.recipes.collimator).

One closed-loop shape: a hand-made task model (one skill Gaussian at the cap + the variant) and
MAN / HSC / SSC on the same three trials at P1, recorded; the checks recompute from the records,
independently of the loop: the SSC product (shared_control.ssc), the HSC torque with the full 6 x 6
DARE gain (shared_control.hsc_gain, not the loop's isotropic split), the fighting metric in NumPy,
the lag plant step, the pins' constraint, the phase durations from the event times. The recipe
and the CLI commands (run, sweep, tune) at a tiny size share one fitted model.
"""
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxtele import config as C
from jaxtele import manifold as mf
from jaxtele import shared_control as sc
from jaxtele.sim import collimator as col
from jaxtele.sim import operators as ops
from jaxtele.sim import trial
from jaxtele.static import FrozenMap

N_STEPS = 1100         # 22 s: most trials complete (about 13-20 s)
N = 3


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
    np.testing.assert_allclose(np.asarray(s.goal_frames.A[0, 0]), Rotation.from_rotvec([0, 0, yaw]).as_matrix(),
                               atol=1e-6)
    with pytest.raises(ValueError, match="location"):
        col.collimator("P3")
    with pytest.raises(ValueError, match="pose.hsc_yield"):
        col.collimator("P1", pose=col.PoseParams(hsc_yield=1.5))


def test_config_schema_defaults_are_the_loop_defaults():
    task = C.SCHEMAS["collimator"]["task"]
    for name, value in zip(col.PoseParams._fields, col.PoseParams()):
        assert task[name].default == pytest.approx(value), name
    arb = C.SCHEMAS["collimator"]["arbiter"]
    assert (arb["sigma_h_x"].default, arb["sigma_h_y"].default, arb["sigma_h_z"].default) == sc.PAPER_SIGMA_H
    assert (arb["r_h_x"].default, arb["r_h_y"].default, arb["r_h_z"].default) == sc.PAPER_R_H
    cfg = C.load(C.shipped()["collimator"])
    assert cfg.n_trials >= 1000 and tuple(cfg.task.locations) == ("P1", "P2")


@pytest.fixture(scope="module")
def loop_records():
    pp = col.PoseParams()
    task = col.collimator("P1", pose=pp)
    seat = np.asarray(col.geometry().seat)
    mean = np.r_[seat + np.array([0, 0, 0.03]), np.asarray(col.GRASP_QUAT)]
    cov = np.diag([2e-3, 2e-3, 2e-3, 1e-4, 1e-4, 2e-3])
    cov[2, 5] = cov[5, 2] = -1.5e-3            # higher up, the unlocked yaw (clockwise: negative)
    origin = np.r_[np.zeros(3), np.asarray(col.GRASP_QUAT)]     # as the recipe's (not the cut locus)
    gmm = sc.add_variant(mf.GMM(jnp.ones((1,)), jnp.asarray(mean)[None], jnp.asarray(cov)[None]), origin=origin)
    base = {"arbiter.method": 0.0, "arbiter.sigma_h_x": 0.5, "arbiter.sigma_h_y": 0.5, "arbiter.sigma_h_z": 0.001,
            "arbiter.r_h_x": 75.0, "arbiter.r_h_y": 75.0, "arbiter.r_h_z": 150.0}
    base.update(trial.parameter_defaults(ops.OperatorParams(perception_noise_lateral=0.003,
                                                            perception_noise_depth=0.006), ops.ideal_device()))
    loop = trial.Loop(task=task, physics="kinematic", n_steps=N_STEPS, control=trial.ControlParams(),
                      make_predictor=None, make_arbiter=None, make_assistant=None, base=FrozenMap(base), model=gmm)
    keys = trial.trial_keys(jax.random.PRNGKey(3), 0, N)
    m, rec, smp = trial.evaluate(loop, {"arbiter.method": jnp.repeat(jnp.arange(3.0), N)},
                                 jnp.concatenate([keys] * 3), with_records=True)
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
    assert m["success"].sum() >= N                          # most trials complete in 22 s
    dt = loop.control.dt
    for i in np.nonzero(m["success"])[0]:
        t = [m[f"t_{c}"][i] for c in col.CONDITIONS]
        assert np.all(np.diff(t) >= 0), t
        assert m["phase_grasping"][i] == pytest.approx(t[1] - t[0], abs=1e-5)
        assert m["phase_removal"][i] == pytest.approx(t[2] - t[1], abs=1e-5)
        assert m["phase_replacing"][i] == pytest.approx(t[4] - t[3], abs=1e-5)
        d = np.linalg.norm(rec.ee[i] - smp.goals[i, 0], axis=-1)
        k0 = int(round(t[0] / dt))
        assert d[k0] < 0.08 and np.all(d[:k0] >= 0.08)      # GRASPING starts at entering the 0.08 m zone
    # held by the pins: grasped, less than the pins' length up, the hand is over the seat
    c_p, c_q = smp.extras["frame_pos"], smp.extras["frame_quat"]
    seat = np.asarray(col.geometry().seat)
    n_pinned = 0
    for i in range(3 * N):
        x = _rot(c_q[i]).inv().apply(rec.ee[i] - c_p[i])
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
    assert np.all(rec.alpha[list(man)] == 0) and np.all(rec.torque[list(man)] == 0)
    assert np.all(m["fight_impulse"][list(man) + list(ssc)] == 0)
    checked = {"man": 0, "ssc": 0, "hsc": 0}
    for i in list(man) + list(ssc) + list(hsc):
        for k in range(30, N_STEPS - 1, 97):
            if rec.grasped[i, k] or rec.grasped[i, k + 1]:
                continue                                  # the constraints act: not the free lag step
            mu, cov, _ = sc.automation_in_frame(loop.model, smp.extras["frame_pos"][i], smp.extras["frame_quat"][i],
                                                rec.ee[i, k])
            if i in ssc:
                target, _, _ = sc.ssc(mu, cov, rec.interface_quat[i, k], cov_h)
                kind = "ssc"
            else:
                target = rec.interface_quat[i, k]
                kind = "man" if i in man else "hsc"
            assert _same_rotation(rec.quat[i, k + 1], _step(rec.quat[i, k], np.asarray(target), gain), 2e-5), (i, k)
            if i in hsc:
                K = sc.hsc_gain(cov, np.asarray(sc.PAPER_R_H), A, B)          # the full DARE
                omega = -np.asarray(mf.log(mf.S3, rec.interface_quat[i, k], rec.interface_quat[i, k - 1])) / 0.02
                u = np.asarray(sc.hsc_torque(K, mu, rec.interface_quat[i, k], omega))
                # float32 records: omega is a difference of quaternions over 20 ms
                np.testing.assert_allclose(rec.torque[i, k], 0.5 * u, rtol=2e-3, atol=2e-5)
            checked[kind] += 1
    assert min(checked.values()) >= 3, checked
    # fighting: |tau| dt where the operator's intended rotation runs against the torque (valid window)
    for i in hsc:
        k_end = int(round(m["completion_time"][i] / 0.02)) if m["success"][i] else N_STEPS - 1
        tau, om = rec.torque[i, :k_end + 1], rec.omega[i, :k_end + 1]
        against = np.sum(tau * om, axis=-1) < 0
        assert m["fight_impulse"][i] == pytest.approx(0.02 * np.linalg.norm(tau[against], axis=-1).sum(), rel=1e-4)
        assert m["fight_work"][i] == pytest.approx(-0.02 * np.sum(tau[against] * om[against]), rel=1e-4)
    assert np.all(m["fight_impulse"][list(hsc)] > 0) and np.all(m["mean_alpha"][list(ssc)] > 0)


TINY = ["--set", "demos.n_demos=3", "--set", 'task.locations=["P1"]', "--set", "task.timeout=18.0",
        "--set", "batch_size=2", "--set", "sweep.chunk=2", "--set", "tune.batch=2", "--set", "tune.n_test=2",
        "--no-progress"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from jaxtele import cli
    out = tmp_path_factory.mktemp("collimator")
    assert cli.main(["run", "collimator", "--trials", "2", "--out", str(out)] + TINY) == 0
    return json.loads((out / "collimator" / "results.json").read_text()), out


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


def test_jaxtele_sweep_and_tune_collimator_tiny(tiny_run, tmp_path):
    from jaxtele import cli
    assert cli.main(["sweep", "collimator", "--trials", "2", "--out", str(tmp_path),
                     "--set", 'sweep.params={"arbiter.sigma_h_z" = {values = [0.001, 0.01]}}'] + TINY) == 0
    doc = json.loads((tmp_path / "collimator-sweep" / "results.json").read_text())
    assert doc["n_points"] == 2
    assert cli.main(["tune", "collimator", "--steps", "1", "--out", str(tmp_path)] + TINY) == 0
    doc = json.loads((tmp_path / "collimator-tune" / "results.json").read_text())
    # the loop's outcomes are latched: the gradient is zero and tuning keeps its start
    assert doc["tuned"]["arbiter.sigma_h_z"] == pytest.approx(0.001)
