"""Simulated operators (jaxtele.sim.operators): minimum-jerk plan, visual correction, delay, bump and
wait, intention change, device noise. One compiled single rollout and one compiled batch of N
trials are reused by every test (params are python floats, so new values do not recompile)."""

import re
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compiles import RUN_OPTIMIZED

from jaxtele.engine import config, pipeline
from jaxtele.methods import mapping
from jaxtele.sim import operators as ops

DT = 0.05
STEPS = 400  # 20 s
MAXD = 128  # 6.4 s of buffer
N = 1000
OP = ops.human(max_delay_steps=MAXD)

START = np.array([0.40, -0.30, 0.20])
GOALS = np.array([[0.60, 0.10, 0.30], [0.25, 0.15, 0.10], [0.50, -0.05, 0.45]])

QUIET = ops.OperatorParams(speed_cv=0.0, via_std=0.0, bias_std=0.0, tremor_amplitude=0.0, change_prob=0.0, delay=0.0)
IDEAL = ops.ideal_device()


class Rec(NamedTuple):
    cmd: jax.Array  # (STEPS, 3) device output
    ee: jax.Array  # (STEPS, 3) observation passed at each step
    goal: jax.Array  # (STEPS,)
    seen: jax.Array  # (STEPS, 3)
    hand: jax.Array  # (STEPS, 3)
    dropped: jax.Array  # (STEPS,)


def _rollout(key, params, device, start, goals, goal_index, plant_tau, alpha=0.0, assist=START):
    """First-order plant: ee follows (1 - alpha) command + alpha assist (a constant blend toward the
    point ``assist``, paper 000 eq 29) with time constant plant_tau (0: ee_{k+1} = that target)."""
    state = OP.init(key, params, device, start, goals, goal_index, DT)
    a = 1.0 - jnp.exp(-DT / jnp.maximum(plant_tau, 1e-12))

    def step(carry, k):
        st, ee = carry
        st, cmd = OP.update(st, ops.OperatorObservation(k * DT, ee))
        target = (1.0 - alpha) * cmd + alpha * assist
        return (st, ee + a * (target - ee)), Rec(cmd, ee, st.goal, st.seen, st.hand, st.dropped)

    _, rec = jax.lax.scan(step, (state, jnp.asarray(start, state.goals.dtype)), jnp.arange(STEPS))
    return rec


rollout = jax.jit(_rollout)
batch = jax.jit(
    jax.vmap(_rollout, in_axes=(0, None, None, None, None, 0, None, None, None)), compiler_options=RUN_OPTIMIZED
)  # run by a dozen tests
KEYS = jax.random.split(jax.random.PRNGKey(0), N)
GIDX = jnp.arange(N) % 3


def run(params, device=IDEAL, goal=0, tau=0.0, key=0, start=START, goals=GOALS, alpha=0.0, assist=START):
    return jax.tree.map(
        np.asarray,
        rollout(
            jax.random.PRNGKey(key),
            params,
            device,
            start,
            goals,
            goal,
            tau,
            alpha,
            jnp.asarray(assist, jnp.asarray(start).dtype),
        ),
    )


def run_batch(params, device=IDEAL, tau=0.1, goal_index=GIDX, alpha=0.0, assist=START):
    return jax.tree.map(
        np.asarray, batch(KEYS, params, device, START, GOALS, goal_index, tau, alpha, jnp.asarray(assist))
    )


def min_jerk_ref(x0, xf, t, t0, T):
    tau = np.clip((t - t0) / T, 0.0, 1.0)[:, None]
    return x0 + (xf - x0) * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)


def fitts(p, d):
    return p.fitts_a + p.fitts_b * np.log2(1.0 + d / p.target_width)


T_AXIS = np.arange(STEPS) * DT


def test_open_loop_is_minimum_jerk_and_ends_at_goal():
    for g in range(3):
        rec = run(QUIET, goal=g)  # tau = 0: the observation is the previous command itself
        xf = GOALS[g]
        T = fitts(QUIET, np.linalg.norm(xf - START))
        ref = min_jerk_ref(START, xf, T_AXIS, QUIET.reaction_time, T)
        np.testing.assert_allclose(rec.cmd, ref, atol=1e-10)
        np.testing.assert_allclose(rec.cmd[-1], xf, atol=1e-12)
        assert np.all(rec.goal == g)


def test_via_point_bends_path_across_the_movement():
    p = QUIET._replace(via_std=0.05, fitts_a=1.0, fitts_b=0.0)  # T = 1 s, midpoint at 0.7 s
    rec = run(p, goal=1, key=3)
    xf = GOALS[1]
    line = min_jerk_ref(START, xf, T_AXIS, 0.2, 1.0)
    tau = np.clip((T_AXIS - 0.2) / 1.0, 0.0, 1.0)[:, None]
    v = rec.cmd[14] - line[14]  # 64 tau^3 (1-tau)^3 = 1 at tau = 1/2
    assert np.linalg.norm(v) > 1e-3
    assert abs(v @ (xf - START)) < 1e-10  # lateral
    np.testing.assert_allclose(rec.cmd, line + v * 64 * tau**3 * (1 - tau) ** 3, atol=1e-10)
    np.testing.assert_allclose(rec.cmd[-1], xf, atol=1e-12)


def test_singular_region_habit_keeps_midpoint_off_the_base_axis():
    start = np.array([0.3, -0.3, 0.2])
    # goal 0: the straight line crosses the base axis; goal 1: it keeps away
    goals = np.array([[-0.3, 0.3, 0.2], [0.3, 0.3, 0.2], [0.0, 0.4, 0.3]])
    p = QUIET._replace(fitts_a=1.0, fitts_b=0.0)
    plain = run(p, start=start, goals=goals)
    habit = run(p._replace(singular_radius=0.15), start=start, goals=goals)
    assert np.linalg.norm(plain.cmd[14, :2]) < 1e-10
    assert np.linalg.norm(habit.cmd[14, :2]) == pytest.approx(0.15, abs=1e-10)
    np.testing.assert_allclose(habit.cmd[-1], goals[0], atol=1e-12)
    # a path that already keeps away is unchanged
    far = run(p, start=start, goals=goals, goal=1)
    far_h = run(p._replace(singular_radius=0.15), start=start, goals=goals, goal=1)
    np.testing.assert_allclose(far.cmd, far_h.cmd, atol=1e-12)


def _final_error(rec, goal_index):
    final = rec.ee[:, -20:].mean(axis=1)  # average out device noise
    return np.linalg.norm(final - GOALS[np.asarray(goal_index)], axis=-1)


def test_closed_loop_reaches_every_goal_despite_bias_tremor_noise():
    p = ops.OperatorParams(bias_std=0.03)  # defaults: via, speed variation, tremor
    err = _final_error(run_batch(p, ops.vr_controller()), GIDX)
    assert err.max() < 3e-3
    for g in range(3):
        assert err[np.asarray(GIDX) == g].max() < 3e-3
    # the correction is what removes the bias: without it the trial ends about |bias| away
    err0 = _final_error(run_batch(p._replace(correction_gain=0.0), ops.vr_controller()), GIDX)
    assert np.median(err0) > 0.03


def test_accepts_helpful_assistance_and_works_off_wrong_assistance():
    # a constant blend alpha = 0.5 toward goal 0: helpful for trials aiming at goal 0, wrong for the others
    p = ops.OperatorParams()
    free = run_batch(p, ops.vr_controller())
    helped = run_batch(p, ops.vr_controller(), alpha=0.5, assist=GOALS[0])
    gi = np.asarray(GIDX)

    def t_in(rec, r):
        d = np.linalg.norm(rec.ee - GOALS[gi][:, None], axis=-1)
        return np.argmax(d < r, axis=1) * DT

    mine = gi == 0
    assert np.mean(t_in(helped, 0.13)[mine]) < np.mean(t_in(free, 0.13)[mine]) - 0.1
    assert np.mean(t_in(helped, 0.02)[~mine]) > np.mean(t_in(free, 0.02)[~mine]) + 0.3
    assert _final_error(helped, GIDX).max() < 3e-3


def test_correction_removes_calibration_offset():
    dev = ops.DeviceParams(offset_std=0.05)
    rec = run_batch(QUIET, dev)
    assert _final_error(rec, GIDX).max() < 1e-3
    off = rec.cmd[:, -1] - rec.hand[:, -1]
    assert np.std(off) == pytest.approx(0.05, rel=0.06)


def test_tremor_amplitude_and_frequency():
    p = QUIET._replace(tremor_amplitude=2e-4, tremor_frequency=3.0, correction_gain=0.0)
    rec = run(p, goal=2, key=5)
    T = fitts(p, np.linalg.norm(GOALS[2] - START))
    resid = rec.cmd - min_jerk_ref(START, GOALS[2], T_AXIS, 0.2, T)
    w = 2 * np.pi * 3.0 * T_AXIS
    basis = np.stack([np.sin(w), np.cos(w)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, resid, rcond=None)
    np.testing.assert_allclose(basis @ coef, resid, atol=1e-12)  # a pure 3 Hz sinusoid per axis
    np.testing.assert_allclose(np.hypot(coef[0], coef[1]), 2e-4, rtol=1e-9)


def test_device_noise_and_offset_statistics():
    dev = ops.DeviceParams(noise_std=0.01, offset_std=0.02)
    rec = run_batch(QUIET, dev, tau=0.0)
    d = rec.cmd - rec.hand  # offset + noise
    off = d.mean(axis=1)  # (N, 3) per-trial offset estimate
    noise = d - off[:, None]
    assert noise.std() == pytest.approx(0.01, rel=0.02)
    assert off.std() == pytest.approx(0.02, rel=0.05)
    assert abs(noise.mean()) < 1e-4


def test_dropouts_rate_burst_length_and_hold():
    dev = ops.DeviceParams(noise_std=0.01, dropout_prob=0.1, dropout_duration=0.2)  # bursts of 4 samples
    rec = run_batch(QUIET, dev, tau=0.0)
    drop = rec.dropped[:, 1:]
    same = np.all(rec.cmd[:, 1:] == rec.cmd[:, :-1], axis=-1)
    np.testing.assert_array_equal(same, drop)  # held exactly when lost, never otherwise
    assert drop.mean() == pytest.approx(0.1, abs=0.01)
    starts = np.sum(drop[:, 1:] & ~drop[:, :-1])
    assert drop[:, 1:].sum() / starts == pytest.approx(4.0, rel=0.08)


def test_depth_camera_preset_and_sample_and_hold():
    dev = ops.DeviceParams(noise_std=0.01, sample_rate=10.0)  # a new sample every 2nd step at 20 Hz
    rec = run(QUIET, dev, key=2)
    same = np.all(rec.cmd[1:] == rec.cmd[:-1], axis=-1)
    np.testing.assert_array_equal(same, np.arange(1, STEPS) % 2 == 1)
    cam = ops.depth_camera()
    assert cam.noise_std >= 0.01 and cam.dropout_prob > 0 and cam.offset_std > 0
    assert ops.vr_controller().noise_std == pytest.approx(1e-3)
    ops.validate(cam)
    ops.validate(ops.vr_controller())
    ops.validate(ops.OperatorParams(), dt=0.02, max_delay_steps=10)


def test_view_lags_by_exactly_delay_plus_reaction_steps():
    p = ops.OperatorParams(delay=1.0)  # L = (1.0 + 0.2) / 0.05 = 24
    rec = run(p, ops.vr_controller(), tau=0.1, key=7)
    L = 24
    np.testing.assert_array_equal(rec.seen[L:], rec.ee[:-L])
    np.testing.assert_array_equal(rec.seen[:L], np.broadcast_to(START, (L, 3)))
    assert np.linalg.norm(rec.ee[-20:].mean(0) - GOALS[0]) < 3e-3  # continuous mode still converges


def test_internal_model_converges_under_long_delay_without_bumps():
    p = ops.OperatorParams(delay=5.0, bump_threshold=20.0, bias_std=0.03)
    err = _final_error(run_batch(p, ops.vr_controller()), GIDX)
    assert err.max() < 3e-3


def _runs(moving):
    """Lengths of the runs of True in a 1-D bool array."""
    out, n = [], 0
    for m in moving:
        if m:
            n += 1
        elif n:
            out.append(n)
            n = 0
    return out + ([n] if n else [])


def test_bump_and_wait_pauses_and_converges():
    p = QUIET._replace(delay=3.0, bump_fraction=0.7)  # wait = 3.2 s = 64 steps
    rec = run(p, tau=0.1, goal=0)
    still = np.all(rec.cmd[1:] == rec.cmd[:-1], axis=-1)
    pauses = _runs(still)
    moves = _runs(~still)
    assert len(moves) >= 3  # several bumps
    assert sum(n >= 63 for n in pauses) >= 3  # each followed by a wait of ~64 steps
    assert max(moves) < 40  # no long continuous movement
    assert np.linalg.norm(rec.ee[-1] - GOALS[0]) < 0.01
    # the first bump covers bump_fraction of the distance
    first_stop = rec.cmd[np.argmax(~still) + moves[0] + 1]
    np.testing.assert_allclose(first_stop, START + 0.7 * (GOALS[0] - START), atol=1e-12)
    # with noise, bias, tremor and via points, over many trials
    err = _final_error(run_batch(ops.OperatorParams(delay=3.0, bump_fraction=0.7), ops.vr_controller()), GIDX)
    assert np.quantile(err, 0.99) < 0.015


def test_intention_change_probability_window_and_new_goal():
    p = ops.OperatorParams(change_prob=0.3, speed_cv=0.0)
    goal0 = GIDX
    rec = run_batch(p, ops.vr_controller())
    changed = rec.goal[:, -1] != np.asarray(goal0)
    assert changed.mean() == pytest.approx(0.3, abs=0.05)
    assert np.all(rec.goal[~changed] == np.asarray(goal0)[~changed, None])
    new = rec.goal[changed, -1]
    old = np.asarray(goal0)[changed]
    assert np.all(new != old)
    assert np.mean((new - old) % 3 == 1) == pytest.approx(0.5, abs=0.07)
    # the switch time lies in [0.2, 0.6] of the first movement's duration, after the reaction time
    t_switch = np.argmax(rec.goal[changed] != old[:, None], axis=1) * DT
    T1 = fitts(p, np.linalg.norm(GOALS[old] - START, axis=-1))
    assert np.all(t_switch >= 0.2 + 0.2 * T1 - 1e-9)
    assert np.all(t_switch <= 0.2 + 0.6 * T1 + DT + 1e-9)
    # every trial ends at the goal intended at the end
    err = np.linalg.norm(rec.ee[:, -20:].mean(1) - GOALS[rec.goal[:, -1]], axis=-1)
    assert err.max() < 3e-3
    # the replanned command is continuous (no jump at the switch)
    step = np.linalg.norm(np.diff(rec.hand, axis=1), axis=-1)
    assert step.max() < 0.1


def test_same_key_same_result_and_vmap_equals_loop():
    p = ops.OperatorParams(change_prob=0.5)
    dev = ops.depth_camera()
    a = run(p, dev, goal=1, key=11, tau=0.1)
    b = run(p, dev, goal=1, key=11, tau=0.1)
    c = run(p, dev, goal=1, key=12, tau=0.1)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a.cmd, c.cmd)
    rb = run_batch(p, dev)
    for i in range(3):
        ri = jax.tree.map(
            np.asarray, rollout(KEYS[i], p, dev, START, GOALS, int(GIDX[i]), 0.1, 0.0, jnp.asarray(START))
        )
        np.testing.assert_allclose(ri.cmd, rb.cmd[i], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(ri.goal, rb.goal[i])


def test_noise_free_demonstrator():
    p = ops.noise_free(ops.OperatorParams(delay=4.0, change_prob=0.7))
    assert p.tremor_amplitude == 0 and p.bias_std == 0 and p.change_prob == 0 and p.delay == 0
    assert p.speed_cv > 0 and p.via_std > 0
    rec = run_batch(p, IDEAL, tau=0.1)
    assert _final_error(rec, GIDX).max() < 1e-3
    assert np.all(rec.goal == np.asarray(GIDX)[:, None])


def _ee_loss(params, key, goal):
    rec = _rollout(key, params, IDEAL, START, GOALS, goal, 0.1)
    return jnp.sum((rec.ee - jnp.asarray(GOALS)[goal]) ** 2) * DT


ee_loss_grad = jax.jit(jax.grad(_ee_loss))  # d loss / d every OperatorParams field, one compilation


def test_gradient_matches_finite_differences():
    grad = ee_loss_grad(
        QUIET._replace(fitts_a=0.3, correction_gain=3.0, bias_std=0.02, via_std=0.02), jax.random.PRNGKey(4), 0
    )
    g = (grad.fitts_a, grad.correction_gain)

    def f(fitts_a, gain):  # the compiled forward rollout, loss in NumPy
        p = QUIET._replace(fitts_a=fitts_a, correction_gain=gain, bias_std=0.02, via_std=0.02)
        return np.sum((run(p, goal=0, tau=0.1, key=4).ee - GOALS[0]) ** 2) * DT

    h = 1e-5
    fd_a = (f(0.3 + h, 3.0) - f(0.3 - h, 3.0)) / (2 * h)
    fd_k = (f(0.3, 3.0 + h) - f(0.3, 3.0 - h)) / (2 * h)
    assert np.isfinite(g[0]) and np.isfinite(g[1]) and abs(g[0]) > 1e-4
    np.testing.assert_allclose(g[0], fd_a, rtol=1e-5)
    np.testing.assert_allclose(g[1], fd_k, rtol=1e-4, atol=1e-9)


def test_float32_no_nan():
    p = ops.OperatorParams(delay=3.0, change_prob=1.0)
    rec = run(p, ops.depth_camera(), tau=0.1, start=START.astype(np.float32), goals=GOALS.astype(np.float32))
    assert rec.cmd.dtype == np.float32
    assert np.all(np.isfinite(rec.cmd)) and np.all(np.isfinite(rec.hand))


@pytest.mark.parametrize(
    "obj, field",
    [
        (ops.OperatorParams(via_std=-0.1), "via_std"),
        (ops.OperatorParams(bias_std=-1e-3), "bias_std"),
        (ops.OperatorParams(tremor_amplitude=-1.0), "tremor_amplitude"),
        (ops.OperatorParams(change_prob=1.5), "change_prob"),
        (ops.OperatorParams(change_window_start=0.7, change_window_end=0.5), "change_window_start"),
        (ops.OperatorParams(delay=10.5), "delay"),
        (ops.OperatorParams(delay=-1.0), "delay"),
        (ops.OperatorParams(fitts_a=0.0), "fitts_a"),
        (ops.OperatorParams(bump_fraction=0.0), "bump_fraction"),
        (ops.OperatorParams(reaction_time=float("nan")), "reaction_time"),
        (ops.OperatorParams(correction_gain=np.array([1.0, -2.0])), "correction_gain"),
        (ops.DeviceParams(noise_std=-0.01), "noise_std"),
        (ops.DeviceParams(dropout_prob=1.0), "dropout_prob"),
        (ops.DeviceParams(offset_std=-1.0), "offset_std"),
        (ops.DeviceParams(sample_rate=-30.0), "sample_rate"),
    ],
)
def test_validation_names_the_field(obj, field):
    with pytest.raises(ValueError, match=field):
        ops.validate(obj)


def test_validation_delay_must_fit_the_buffer():
    ops.validate(ops.OperatorParams(delay=6.0), dt=DT, max_delay_steps=MAXD)  # 124 steps
    with pytest.raises(ValueError, match="delay.*max_delay_steps"):
        ops.validate(ops.OperatorParams(delay=7.0), dt=DT, max_delay_steps=MAXD)
    with pytest.raises(ValueError, match="OperatorParams or DeviceParams"):
        ops.validate({"delay": 1.0})
    with pytest.raises(ValueError, match="max_delay_steps"):
        ops.human(max_delay_steps=0)


def test_minimum_jerk_closed_form():
    tau = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(ops.minimum_jerk(jnp.asarray(tau)), 10 * tau**3 - 15 * tau**4 + 6 * tau**5, atol=1e-12)
    d = jax.vmap(jax.grad(ops.minimum_jerk))(jnp.asarray([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(d, [0.0, 1.875, 0.0], atol=1e-12)  # rest at both ends, peak 15/8


def test_operator_is_a_chain_of_named_stages_and_hashes_by_value():
    assert ops.human() == ops.human(ops.MAX_DELAY_STEPS) and hash(ops.human(8)) == hash(ops.Human(8))
    assert ops.human(8) != ops.human(9)
    # the chain the operator's docstring gives is the one the module exports, stage by stage
    doc = " ".join(ops.Human.__doc__.split())
    chain = re.search(r"``plan_trial`` \(init\), then per step ``([^`]+)``", doc).group(1).split(" -> ")
    assert chain[0] == "perceive" and chain[-1] == "device_output" and len(chain) == 8, chain
    for stage in ("plan_trial", *chain):
        assert callable(getattr(ops, stage)) and stage in ops.__all__, stage
    with pytest.raises(ValueError, match="max_delay_steps"):
        ops.human(0)


# ------------------------------------------------------------------ the human-like stages

FIXTURE = Path(__file__).parent / "data" / "operator_trials_5089189.npz"
OLD_CASES = {  # name: (params, device, goal, tau, key, alpha, assist), as recorded at commit 5089189
    "default_vr": (ops.OperatorParams(), ops.vr_controller(), 1, 0.1, 3, 0.0, START),
    "change_camera": (ops.OperatorParams(change_prob=1.0, bias_std=0.03), ops.depth_camera(), 2, 0.1, 5, 0.0, START),
    "bump_vr": (ops.OperatorParams(delay=3.0), ops.vr_controller(), 0, 0.1, 7, 0.0, START),
    "delay_assist": (
        ops.OperatorParams(delay=1.0, singular_radius=0.15),
        ops.DeviceParams(noise_std=1e-3, offset_std=0.01, sample_rate=20.0),
        1,
        0.1,
        9,
        0.5,
        GOALS[0],
    ),
}


def test_new_stages_off_reproduce_the_old_operators_trials():
    """To rounding, not bitwise: the fixture was recorded at XLA's default optimization level and the
    suite compiles at level 0 (conftest), which moves float64 results by ulps (1e-14 here), float32
    ones by rounding compounded over the trial (6e-6 here)."""
    ref = np.load(FIXTURE)
    for name, (p, d, g, tau, key, alpha, assist) in OLD_CASES.items():
        rec = run(p, d, goal=g, tau=tau, key=key, alpha=alpha, assist=assist)
        np.testing.assert_allclose(rec.cmd, ref[name + "/cmd"], rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(rec.goal, ref[name + "/goal"], rtol=1e-12, atol=1e-12, err_msg=name)
    rec = run(
        ops.OperatorParams(change_prob=1.0, delay=0.5),
        ops.depth_camera(),
        goal=2,
        tau=0.1,
        key=5,
        start=START.astype(np.float32),
        goals=GOALS.astype(np.float32),
    )
    assert rec.cmd.dtype == np.float32
    np.testing.assert_allclose(rec.cmd, ref["f32_camera/cmd"], rtol=1e-4, atol=2e-5)  # float32 rounding over 400 steps


def _axis_np(az, el):
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def test_view_frame_and_depth_compression_closed_form():
    az, el, c = 2.3, -0.6, 0.73
    R = np.asarray(ops.view_frame(az, el))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    a = _axis_np(az, el)
    np.testing.assert_allclose(R[:, 2], a, atol=1e-12)
    assert abs(R[2, 0]) < 1e-12  # the first across axis is horizontal
    rng = np.random.default_rng(0)
    eye = np.array([0.1, -0.4, 0.9])
    x = rng.normal(size=(50, 3))
    seen = np.asarray(ops.perceived_position(jnp.asarray(x), eye, jnp.asarray(a), c))
    np.testing.assert_allclose((seen - eye) @ a, c * ((x - eye) @ a), atol=1e-12)  # distance along the axis scaled
    lateral = lambda y: (y - eye) - np.outer((y - eye) @ a, a)
    np.testing.assert_allclose(lateral(seen), lateral(x), atol=1e-12)  # across it unchanged
    np.testing.assert_array_equal(np.asarray(ops.perceived_offset(jnp.asarray(x), eye, jnp.asarray(a), 1.0)), 0.0)


def test_perception_noise_covariance_is_anisotropic_in_the_viewing_frame():
    az, el, lat, dep = 0.8, -0.5, 0.004, 0.02
    draws = np.asarray(
        jax.jit(lambda k: ops.perception_noise(k, ops.view_frame(az, el), lat, dep, (200_000,)))(jax.random.PRNGKey(1))
    )
    a = _axis_np(az, el)
    ref = lat**2 * np.eye(3) + (dep**2 - lat**2) * np.outer(a, a)  # R diag(lat^2, lat^2, dep^2) R^T
    cov = np.cov(draws.T)
    np.testing.assert_allclose(cov, ref, atol=4 * dep**2 * np.sqrt(2 / 200_000) + 1e-12)
    assert abs(draws.mean(0)).max() < 4 * dep / np.sqrt(200_000)


def test_compressed_depth_shortens_the_plan_and_amplifies_unseen_depth_error():
    az, el, c = 0.6, -0.4, 0.7
    a = _axis_np(az, el)
    view = dict(view_azimuth=az, view_elevation=el, view_distance=0.8, depth_compression=c)
    # open loop, no noise: the primary movement ends at start + C (goal - start), short in depth only
    p = QUIET._replace(correction_gain=0.0, **view)
    rec = run(p, goal=0)
    C = np.eye(3) + (c - 1.0) * np.outer(a, a)
    aim = START + C @ (GOALS[0] - START)
    np.testing.assert_allclose(rec.cmd[-1], aim, atol=1e-12)
    T = fitts(p, np.linalg.norm(aim - START))
    np.testing.assert_allclose(rec.cmd, min_jerk_ref(START, aim, T_AXIS, 0.2, T), atol=1e-10)
    # closed loop: compression alone leaves no end error; a perceived depth error e leaves e / c along the axis
    for g in range(3):
        rec = run(QUIET._replace(**view), goal=g, tau=0.1)
        assert np.linalg.norm(rec.ee[-1] - GOALS[g]) < 1e-4
    sd = 0.01
    rec = run_batch(QUIET._replace(perception_noise_depth=sd, **view))
    final = rec.ee[:, -100:].mean(axis=1) - GOALS[np.asarray(GIDX)]
    along = final @ a
    assert np.std(along) == pytest.approx(sd / c, rel=0.08)
    assert np.abs(final - np.outer(along, a)).max() < 2e-3


def test_signal_dependent_motor_noise_variance_and_floor():
    p = ops.OperatorParams(motor_noise_gain=0.03, motor_noise_floor=0.002)
    dt = 0.02
    keys = jax.random.split(jax.random.PRNGKey(3), 40_000)
    draw = jax.jit(jax.vmap(lambda k, s: ops.motor_noise_increment(k, p, s, dt), in_axes=(0, None)))
    for speed in (0.0, 0.5, 2.0):
        x = np.asarray(draw(keys, speed))
        var = (0.002**2 + 0.03**2 * speed**2) * dt
        np.testing.assert_allclose(x.var(axis=0), var, rtol=0.03)
        np.testing.assert_allclose(np.cov(x.T), var * np.eye(3), atol=0.03 * var)
    assert np.all(np.asarray(ops.motor_noise_increment(keys[0], ops.OperatorParams(), 1.0, dt)) == 0.0)


def test_motor_noise_random_walk_in_the_loop_and_its_correction():
    # open loop: the hand minus the plan is the random walk, with the variance of the closed form
    gain, floor = 0.05, 0.003
    p = QUIET._replace(correction_gain=0.0, motor_noise_gain=gain, motor_noise_floor=floor, fitts_a=1.0, fitts_b=0.0)
    rec = run_batch(p, tau=0.0, goal_index=jnp.zeros(N, GIDX.dtype))
    D = np.linalg.norm(GOALS[0] - START)
    plan = min_jerk_ref(START, GOALS[0], T_AXIS, 0.2, 1.0)
    walk = rec.hand - plan
    tau = np.clip((T_AXIS - 0.2) / 1.0, 0, 1)
    speed = D * 30 * tau**2 * (1 - tau) ** 2
    var = np.cumsum((floor**2 + gain**2 * speed**2) * DT)
    for k in (10, 24, 60):
        assert walk[:, k].var(axis=0).mean() == pytest.approx(var[k], rel=0.08)
    # closed loop: the correction works it off, the trial still ends at the goal
    for g in range(3):
        rec = run(ops.OperatorParams(motor_noise_gain=gain, motor_noise_floor=5e-4), goal=g, tau=0.1, key=g)
        assert np.linalg.norm(rec.ee[-20:].mean(0) - GOALS[g]) < 3e-3
        assert np.abs(rec.hand[-1] - rec.cmd[-1]).max() == 0.0 and np.abs(rec.hand[-1] - GOALS[g]).max() > 0


def test_calibrated_motor_noise_gives_fitts_effective_width():
    W = 0.02
    D = float(np.linalg.norm(GOALS[0] - START))
    p = QUIET._replace(correction_gain=0.0, target_width=W, motor_noise_floor=0.002, bias_std=0.002)
    gain = ops.calibrate_motor_noise(p, D)
    T = p.fitts_a + p.fitts_b * np.log2(1 + D / W)
    # closed form: bias^2 + floor^2 (rt + T) + gain^2 (10/7) D^2 / T = (W / 4.133)^2
    np.testing.assert_allclose(
        0.002**2 + 0.002**2 * (0.2 + T) + gain**2 * 10 / 7 * D**2 / T, (W / 4.133) ** 2, rtol=1e-12
    )
    rec = run_batch(p._replace(motor_noise_gain=gain), tau=0.0, goal_index=jnp.zeros(N, GIDX.dtype))
    k_end = int(round((0.2 + T) / DT))
    u = (GOALS[0] - START) / D
    spread = (rec.hand[:, k_end] - GOALS[0]) @ u
    assert np.std(spread) == pytest.approx(W / 4.133, rel=0.07)
    with pytest.raises(ValueError, match="bias_std and motor_noise_floor"):
        ops.calibrate_motor_noise(p._replace(bias_std=0.01), D)
    with pytest.raises(ValueError, match="distance"):
        ops.calibrate_motor_noise(p, -1.0)


def test_latencies_and_the_lag_slope():
    # device latency: open loop, the command is the old one shifted by device_latency / dt steps
    p = QUIET._replace(correction_gain=0.0)
    base = run(p, goal=1)
    late = run(p._replace(device_latency=0.2), goal=1)
    np.testing.assert_array_equal(late.cmd[4:], base.cmd[:-4])
    np.testing.assert_array_equal(late.cmd[:4], np.broadcast_to(START, (4, 3)))
    # display latency adds to the feedback path: seen L = (delay + rt + display) / dt steps late
    rec = run(ops.OperatorParams(delay=0.5, display_latency=0.3), ops.vr_controller(), tau=0.1, key=7)
    L = 20
    np.testing.assert_array_equal(rec.seen[L:], rec.ee[:-L])
    # with both, the operator's forward model is adapted to the whole loop and still converges
    err = _final_error(
        run_batch(ops.OperatorParams(bias_std=0.03, device_latency=0.3, display_latency=0.2), ops.vr_controller()), GIDX
    )
    assert err.max() < 3e-3
    # MacKenzie & Ware: the lag multiplies the index of difficulty
    q = QUIET._replace(delay=0.4, display_latency=0.1, fitts_lag_slope=1.0)
    rec = run(q, goal=2)
    T = q.fitts_a + (q.fitts_b + 1.0 * 0.5) * np.log2(1 + np.linalg.norm(GOALS[2] - START) / q.target_width)
    np.testing.assert_allclose(rec.hand, min_jerk_ref(START, GOALS[2], T_AXIS, 0.2, T), atol=1e-10)
    assert ops.delay_steps(ops.OperatorParams(delay=0.5, display_latency=0.3, device_latency=0.2), 0.05) == 24
    with pytest.raises(ValueError, match="max_delay_steps"):
        ops.validate(ops.OperatorParams(delay=5.0, device_latency=1.4), dt=DT, max_delay_steps=MAXD)


R_VR = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # paper 000 eq 1


def test_vr_mapping_stage_is_paper_000_eq_1_to_5():
    hand_position, device_sample = jax.jit(ops.vr_hand_position), jax.jit(ops.vr_device_sample)
    target_pose = jax.jit(mapping.target_pose)
    rng = np.random.default_rng(4)
    for mirror, gamma in ((0.0, 1.0), (0.0, 2.5), (1.0, 0.7)):
        dev = ops.DeviceParams(vr_mapping=1.0, mapping_gamma=gamma, mirror=mirror)
        start, cmd, err = rng.normal(size=(3, 3))
        p_hand = np.asarray(hand_position(dev, start, cmd))
        F = np.diag([1.0, 1.0 - 2.0 * mirror, 1.0])
        np.testing.assert_allclose(start + gamma * F @ R_VR @ p_hand, cmd, atol=1e-12)  # the exact inverse
        out = np.asarray(device_sample(dev, start, cmd, err))
        arm = mapping.ArmMapping(jnp.asarray(F), jnp.asarray(start), jnp.zeros(3), jnp.asarray(gamma))
        np.testing.assert_allclose(out, np.asarray(target_pose(arm, p_hand + err, jnp.eye(3))[0]), atol=1e-12)
        np.testing.assert_allclose(out, cmd + gamma * F @ R_VR @ err, atol=1e-12)
    # in the loop: tracker noise and offset live in the VR frame, scaled by gamma, mirrored left-right
    dev = ops.DeviceParams(noise_std=0.01, offset_std=0.02, vr_mapping=1.0, mapping_gamma=2.0)
    plain = run(QUIET, dev, key=2)
    mirrored = run(QUIET, dev._replace(mirror=1.0), key=2)
    d_plain, d_mirror = plain.cmd - plain.hand, mirrored.cmd - mirrored.hand
    np.testing.assert_allclose(d_mirror, d_plain * np.array([1.0, -1.0, 1.0]), atol=1e-12)
    off = jax.jit(lambda k: OP.init(k, QUIET, dev, START, GOALS, 0, DT).offset)(jax.random.PRNGKey(2))
    np.testing.assert_allclose(d_plain.mean(0), 2.0 * R_VR @ np.asarray(off), atol=3 * 2.0 * 0.01 / np.sqrt(STEPS))
    assert (d_plain - d_plain.mean(0)).std() == pytest.approx(2.0 * 0.01, rel=0.05)


def test_new_stages_are_differentiable():
    def params(c, gain, lat):
        return ops.OperatorParams(
            depth_compression=c,
            motor_noise_gain=gain,
            perception_noise_depth=0.01,
            view_elevation=-0.5,
            device_latency=0.1,
            display_latency=0.1,
            fitts_lag_slope=lat,
        )

    def f(*x):  # the compiled forward rollout, loss in NumPy
        return np.sum((run(params(*x), goal=1, tau=0.1, key=6).ee - GOALS[1]) ** 2) * DT

    x0 = (0.75, 0.05, 0.5)
    grad = ee_loss_grad(params(*x0), jax.random.PRNGKey(6), 1)
    g = (grad.depth_compression, grad.motor_noise_gain, grad.fitts_lag_slope)
    h = 1e-5
    for i in range(3):
        up, dn = list(x0), list(x0)
        up[i] += h
        dn[i] -= h
        fd = (f(*up) - f(*dn)) / (2 * h)
        assert np.isfinite(g[i]) and abs(g[i]) > 1e-7
        np.testing.assert_allclose(g[i], fd, rtol=1e-4)


@pytest.mark.parametrize(
    "obj, field",
    [
        (ops.OperatorParams(view_elevation=2.0), "view_elevation"),
        (ops.OperatorParams(view_azimuth=float("inf")), "view_azimuth"),
        (ops.OperatorParams(view_distance=0.0), "view_distance"),
        (ops.OperatorParams(depth_compression=0.0), "depth_compression"),
        (ops.OperatorParams(depth_compression=2.5), "depth_compression"),
        (ops.OperatorParams(perception_noise_lateral=-1e-3), "perception_noise_lateral"),
        (ops.OperatorParams(perception_noise_depth=np.array([0.01, -0.01])), "perception_noise_depth"),
        (ops.OperatorParams(display_latency=-0.1), "display_latency"),
        (ops.OperatorParams(device_latency=11.0), "device_latency"),
        (ops.OperatorParams(motor_noise_gain=-0.1), "motor_noise_gain"),
        (ops.OperatorParams(motor_noise_floor=float("nan")), "motor_noise_floor"),
        (ops.OperatorParams(fitts_lag_slope=-1.0), "fitts_lag_slope"),
        (ops.DeviceParams(vr_mapping=0.5), "vr_mapping"),
        (ops.DeviceParams(mirror=2.0), "mirror"),
        (ops.DeviceParams(mapping_gamma=0.0), "mapping_gamma"),
    ],
)
def test_validation_of_the_new_fields_names_the_field(obj, field):
    with pytest.raises(ValueError, match=rf"\.{field}: expected"):
        ops.validate(obj)


def test_noise_free_turns_every_noise_and_delay_off_and_keeps_the_rest():
    # every field moved off its default: the demonstrator's are the ones noise_free leaves alone
    noisy = ops.OperatorParams(*(2.0 * np.asarray(ops.OperatorParams()) + 0.05))
    off = {"tremor_amplitude", "bias_std", "change_prob", "delay", "motor_noise_gain", "motor_noise_floor"}
    off |= {"perception_noise_lateral", "perception_noise_depth", "display_latency", "device_latency"}
    p = ops.noise_free(noisy)
    for f in ops.OperatorParams._fields:
        want = 0.0 if f in off else 1.0 if f == "depth_compression" else getattr(noisy, f)
        assert getattr(p, f) == pytest.approx(want, abs=0), f


def test_new_fields_are_config_keys_swept_and_checked_by_the_one_range():
    base = 'experiment = "peg_in_hole"\n[operator]\n'
    cfg = config.loads(
        base + "depth_compression = 0.73\nview_elevation = -0.5\nvr_mapping = 1\nmirror = 1\n"
        "mapping_gamma = 1.5\ndevice_latency = 0.03\n",
        "p.toml",
    )
    assert config.operator_params(cfg).depth_compression == 0.73 and config.operator_params(cfg).view_elevation == -0.5
    dev = config.device_params(cfg)
    assert (dev.vr_mapping, dev.mirror, dev.mapping_gamma, dev.noise_std) == (1.0, 1.0, 1.5, 1e-3)
    assert config.device_params(config.loads(base, "p.toml")) == ops.vr_controller()
    for key, value in (
        ("depth_compression", 2.5),
        ("view_elevation", -2.0),
        ("vr_mapping", 0.5),
        ("perception_noise_depth", -0.01),
    ):
        with pytest.raises(ValueError, match=rf"p.toml: \[operator\] {key}: expected"):
            config.loads(base + f"{key} = {value}\n", "p.toml")
    params = pipeline.parameters(cfg)
    assert params["operator.motor_noise_gain"] == 0.0 and params["device.mirror"] == 1.0
    pipeline.check_values(cfg, {"operator.display_latency": np.array([0.0, 0.1]), "device.mapping_gamma": 2.0})
    with pytest.raises(ValueError, match="depth_compression"):
        pipeline.check_values(cfg, {"operator.depth_compression": np.array([0.7, 0.0])})
    with pytest.raises(ValueError, match="mirror"):
        pipeline.check_values(cfg, {"device.mirror": 0.3})
    with pytest.raises(ValueError, match="max_delay_steps"):  # a long device latency needs a bigger buffer
        pipeline.check_values(cfg, {"operator.device_latency": 9.0}, max_delay_steps=100)


@pytest.mark.parametrize("task", sorted(ops.REALISTIC_TASKS))
def test_realistic_operators_are_fitts_calibrated_and_valid(task):
    over, device = ops.realistic(task)
    setup, W, D, perception = ops.REALISTIC_TASKS[task]
    p = ops.OperatorParams(**over)
    ops.validate(p)
    assert p.target_width == W and all(getattr(p, k) == v for k, v in setup.items())
    # closed form of the endpoint variance at the end of the primary movement (calibrate_motor_noise's
    # docstring), in float64 NumPy: it equals Fitts' effective width (W / 4.133)^2
    lag = p.delay + p.device_latency + p.display_latency
    T = p.fitts_a + (p.fitts_b + p.fitts_lag_slope * lag) * np.log2(1.0 + D / W)
    m = np.exp(0.5 * p.speed_cv**2)
    var = (
        p.bias_std**2
        + p.motor_noise_floor**2 * (p.reaction_time + T * m)
        + p.motor_noise_gain**2 * 10.0 / 7.0 * D**2 * m / T
    )
    np.testing.assert_allclose(var, (W / 4.133) ** 2, rtol=1e-12)
    # the headset tasks map the Vive through paper 000's eq 1-5 and look through a compressing HMD
    headset = setup is ops.VR_HEADSET
    assert device == ({"vr_mapping": 1.0} if headset else {})
    assert p.depth_compression == (0.73 if headset else 1.0)
    if perception is not None:
        assert (p.perception_noise_lateral, p.perception_noise_depth) == perception


def test_realistic_refuses_an_unknown_task():
    with pytest.raises(ValueError, match="task"):
        ops.realistic("juggling")


def _np_adaptation_target(seen, expected, goal, relaxed, stiff, deviation):
    d = np.asarray(seen, np.float64) - np.asarray(expected, np.float64)
    size = np.linalg.norm(d)
    to_goal = np.asarray(goal, np.float64) - np.asarray(seen, np.float64)
    h = 0.0 if size == 0 else d @ (to_goal / np.linalg.norm(to_goal)) / size
    w = size / (size + deviation)
    return 1.0 + w * ((relaxed - 1.0) * max(h, 0.0) + (stiff - 1.0) * max(-h, 0.0))


@pytest.mark.parametrize(
    "d",
    [
        np.array([0.01, 0.0, 0.0]),
        np.array([-0.03, 0.0, 0.0]),
        np.array([0.0, 0.02, 0.0]),
        np.array([0.004, -0.004, 0.002]),
        np.zeros(3),
    ],
)
def test_the_adaptation_target_follows_the_gain_law(d):
    expected, goal = np.array([0.1, 0.2, 0.3]), np.array([0.6, 0.2, 0.3])  # the goal along +x
    got = ops.adaptation_target(jnp.asarray(expected + d), jnp.asarray(expected), jnp.asarray(goal), 0.3, 2.0, 0.01)
    np.testing.assert_allclose(
        float(got), _np_adaptation_target(expected + d, expected, goal, 0.3, 2.0, 0.01), rtol=1e-12, atol=1e-12
    )
    if d[0] == 0.01 and not d[1:].any():  # toward the goal at the half-way deviation: half of the relaxing
        np.testing.assert_allclose(float(got), 1.0 + 0.5 * (0.3 - 1.0), rtol=1e-12)


def test_the_gain_factor_relaxes_toward_its_target_at_the_adaptation_rate():
    p = QUIET._replace(adaptation_rate=2.0)
    state = OP.init(jax.random.PRNGKey(0), p, IDEAL, START, GOALS, 0, DT)
    seen, expected = jnp.asarray(START + np.array([0.0, 0.0, 0.02])), jnp.asarray(START)
    target = _np_adaptation_target(
        START + np.array([0.0, 0.0, 0.02]),
        START,
        GOALS[0],
        p.adaptation_relaxed,
        p.adaptation_stiff,
        p.adaptation_deviation,
    )
    f = []
    for _ in range(20):
        state = state._replace(gain_factor=ops.adapt_to_assistance(state, 0, seen, expected))
        f.append(float(state.gain_factor))
    k = np.arange(1, 21)
    np.testing.assert_allclose(f, target + (1.0 - target) * np.exp(-2.0 * k * DT), rtol=1e-10)


def test_adaptation_off_is_the_operator_without_it_and_stiffening_fights_a_wrong_assistance_sooner():
    wrong = dict(alpha=0.4, assist=GOALS[1])  # a constant blend toward another goal
    base = run(QUIET, **wrong)
    off = run(QUIET._replace(adaptation_relaxed=0.1, adaptation_stiff=3.0, adaptation_deviation=0.02), **wrong)
    np.testing.assert_array_equal(off.cmd, base.cmd)
    stiff = run(QUIET._replace(adaptation_rate=5.0, adaptation_relaxed=1.0, adaptation_stiff=3.0), **wrong)

    def time_to(rec, tol):
        near = np.linalg.norm(rec.ee - GOALS[0], axis=1) < tol
        return np.argmax(near) if near.any() else STEPS

    assert time_to(stiff, 0.02) < time_to(base, 0.02) < STEPS
    # helping: an assistance toward the intended goal meets softer corrections (less correction effort)
    help_ = dict(alpha=0.4, assist=GOALS[0] + np.array([0.0, 0.05, 0.0]))
    relaxed = run(QUIET._replace(adaptation_rate=5.0, adaptation_stiff=1.0), **help_)
    plain = run(QUIET, **help_)
    effort = lambda rec: np.abs(np.diff(rec.hand, axis=0)).sum()
    assert effort(relaxed) < effort(plain)
