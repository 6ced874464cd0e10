"""Simulated operators (jaxtele.sim.operators): minimum-jerk plan, visual correction, delay, bump and
wait, intention change, device noise. One compiled single rollout and one compiled batch of N
trials are reused by every test (params are python floats, so new values do not recompile)."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtele.sim import operators as ops

DT = 0.05
STEPS = 400            # 20 s
MAXD = 128             # 6.4 s of buffer
N = 1000
OP = ops.human(max_delay_steps=MAXD)

START = np.array([0.40, -0.30, 0.20])
GOALS = np.array([[0.60, 0.10, 0.30],
                  [0.25, 0.15, 0.10],
                  [0.50, -0.05, 0.45]])

QUIET = ops.OperatorParams(speed_cv=0.0, via_std=0.0, bias_std=0.0, tremor_amplitude=0.0,
                           change_prob=0.0, delay=0.0)
IDEAL = ops.ideal_device()


class Rec(NamedTuple):
    cmd: jax.Array      # (STEPS, 3) device output
    ee: jax.Array       # (STEPS, 3) observation passed at each step
    goal: jax.Array     # (STEPS,)
    seen: jax.Array     # (STEPS, 3)
    hand: jax.Array     # (STEPS, 3)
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
batch = jax.jit(jax.vmap(_rollout, in_axes=(0, None, None, None, None, 0, None, None, None)))
KEYS = jax.random.split(jax.random.PRNGKey(0), N)
GIDX = jnp.arange(N) % 3


def run(params, device=IDEAL, goal=0, tau=0.0, key=0, start=START, goals=GOALS, alpha=0.0, assist=START):
    return jax.tree.map(np.asarray, rollout(jax.random.PRNGKey(key), params, device, start, goals, goal, tau,
                                            alpha, jnp.asarray(assist, jnp.asarray(start).dtype)))


def run_batch(params, device=IDEAL, tau=0.1, goal_index=GIDX, alpha=0.0, assist=START):
    return jax.tree.map(np.asarray, batch(KEYS, params, device, START, GOALS, goal_index, tau, alpha,
                                          jnp.asarray(assist)))


def min_jerk_ref(x0, xf, t, t0, T):
    tau = np.clip((t - t0) / T, 0.0, 1.0)[:, None]
    return x0 + (xf - x0) * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)


def fitts(p, d):
    return p.fitts_a + p.fitts_b * np.log2(1.0 + d / p.target_width)


T_AXIS = np.arange(STEPS) * DT


def test_open_loop_is_minimum_jerk_and_ends_at_goal():
    for g in range(3):
        rec = run(QUIET, goal=g)            # tau = 0: the observation is the previous command itself
        xf = GOALS[g]
        T = fitts(QUIET, np.linalg.norm(xf - START))
        ref = min_jerk_ref(START, xf, T_AXIS, QUIET.reaction_time, T)
        np.testing.assert_allclose(rec.cmd, ref, atol=1e-10)
        np.testing.assert_allclose(rec.cmd[-1], xf, atol=1e-12)
        assert np.all(rec.goal == g)


def test_via_point_bends_path_across_the_movement():
    p = QUIET._replace(via_std=0.05, fitts_a=1.0, fitts_b=0.0)     # T = 1 s, midpoint at 0.7 s
    rec = run(p, goal=1, key=3)
    xf = GOALS[1]
    line = min_jerk_ref(START, xf, T_AXIS, 0.2, 1.0)
    tau = np.clip((T_AXIS - 0.2) / 1.0, 0.0, 1.0)[:, None]
    v = rec.cmd[14] - line[14]                                      # 64 tau^3 (1-tau)^3 = 1 at tau = 1/2
    assert np.linalg.norm(v) > 1e-3
    assert abs(v @ (xf - START)) < 1e-10                           # lateral
    np.testing.assert_allclose(rec.cmd, line + v * 64 * tau ** 3 * (1 - tau) ** 3, atol=1e-10)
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
    final = rec.ee[:, -20:].mean(axis=1)                            # average out device noise
    return np.linalg.norm(final - GOALS[np.asarray(goal_index)], axis=-1)


def test_closed_loop_reaches_every_goal_despite_bias_tremor_noise():
    p = ops.OperatorParams(bias_std=0.03)                            # defaults: via, speed variation, tremor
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
    np.testing.assert_allclose(basis @ coef, resid, atol=1e-12)     # a pure 3 Hz sinusoid per axis
    np.testing.assert_allclose(np.hypot(coef[0], coef[1]), 2e-4, rtol=1e-9)


def test_device_noise_and_offset_statistics():
    dev = ops.DeviceParams(noise_std=0.01, offset_std=0.02)
    rec = run_batch(QUIET, dev, tau=0.0)
    d = rec.cmd - rec.hand                                          # offset + noise
    off = d.mean(axis=1)                                            # (N, 3) per-trial offset estimate
    noise = d - off[:, None]
    assert noise.std() == pytest.approx(0.01, rel=0.02)
    assert off.std() == pytest.approx(0.02, rel=0.05)
    assert abs(noise.mean()) < 1e-4


def test_dropouts_rate_burst_length_and_hold():
    dev = ops.DeviceParams(noise_std=0.01, dropout_prob=0.1, dropout_duration=0.2)   # bursts of 4 samples
    rec = run_batch(QUIET, dev, tau=0.0)
    drop = rec.dropped[:, 1:]
    same = np.all(rec.cmd[:, 1:] == rec.cmd[:, :-1], axis=-1)
    np.testing.assert_array_equal(same, drop)                        # held exactly when lost, never otherwise
    assert drop.mean() == pytest.approx(0.1, abs=0.01)
    starts = np.sum(drop[:, 1:] & ~drop[:, :-1])
    assert drop[:, 1:].sum() / starts == pytest.approx(4.0, rel=0.08)


def test_depth_camera_preset_and_sample_and_hold():
    dev = ops.DeviceParams(noise_std=0.01, sample_rate=10.0)         # a new sample every 2nd step at 20 Hz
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
    p = ops.OperatorParams(delay=1.0)                               # L = (1.0 + 0.2) / 0.05 = 24
    rec = run(p, ops.vr_controller(), tau=0.1, key=7)
    L = 24
    np.testing.assert_array_equal(rec.seen[L:], rec.ee[:-L])
    np.testing.assert_array_equal(rec.seen[:L], np.broadcast_to(START, (L, 3)))
    assert np.linalg.norm(rec.ee[-20:].mean(0) - GOALS[0]) < 3e-3   # continuous mode still converges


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
    p = QUIET._replace(delay=3.0, bump_fraction=0.7)                 # wait = 3.2 s = 64 steps
    rec = run(p, tau=0.1, goal=0)
    still = np.all(rec.cmd[1:] == rec.cmd[:-1], axis=-1)
    pauses = _runs(still)
    moves = _runs(~still)
    assert len(moves) >= 3                                          # several bumps
    assert sum(n >= 63 for n in pauses) >= 3                        # each followed by a wait of ~64 steps
    assert max(moves) < 40                                          # no long continuous movement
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
        ri = jax.tree.map(np.asarray, rollout(KEYS[i], p, dev, START, GOALS, int(GIDX[i]), 0.1, 0.0,
                                              jnp.asarray(START)))
        np.testing.assert_allclose(ri.cmd, rb.cmd[i], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(ri.goal, rb.goal[i])


def test_noise_free_demonstrator():
    p = ops.noise_free(ops.OperatorParams(delay=4.0, change_prob=0.7))
    assert p.tremor_amplitude == 0 and p.bias_std == 0 and p.change_prob == 0 and p.delay == 0
    assert p.speed_cv > 0 and p.via_std > 0
    rec = run_batch(p, IDEAL, tau=0.1)
    assert _final_error(rec, GIDX).max() < 1e-3
    assert np.all(rec.goal == np.asarray(GIDX)[:, None])


def test_gradient_matches_finite_differences():
    def loss(fitts_a, gain):
        p = QUIET._replace(fitts_a=fitts_a, correction_gain=gain, bias_std=0.02, via_std=0.02)
        rec = _rollout(jax.random.PRNGKey(4), p, IDEAL, START, GOALS, 0, 0.1)
        return jnp.sum((rec.ee - GOALS[0]) ** 2) * DT

    g = jax.jit(jax.grad(loss, argnums=(0, 1)))(0.3, 3.0)

    def f(fitts_a, gain):              # the compiled forward rollout, loss in NumPy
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


@pytest.mark.parametrize("obj, field", [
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
])
def test_validation_names_the_field(obj, field):
    with pytest.raises(ValueError, match=field):
        ops.validate(obj)


def test_validation_delay_must_fit_the_buffer():
    ops.validate(ops.OperatorParams(delay=6.0), dt=DT, max_delay_steps=MAXD)      # 124 steps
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
    np.testing.assert_allclose(d, [0.0, 1.875, 0.0], atol=1e-12)        # rest at both ends, peak 15/8


def test_operator_is_a_chain_of_named_stages_and_hashes_by_value():
    assert ops.human() == ops.human(ops.MAX_DELAY_STEPS) and hash(ops.human(8)) == hash(ops.Human(8))
    assert ops.human(8) != ops.human(9)
    for stage in ("plan_trial", "perceive", "change_intention", "bump_and_wait", "visual_correction", "tremor",
                  "device_output"):
        assert callable(getattr(ops, stage))
    with pytest.raises(ValueError, match="max_delay_steps"):
        ops.human(0)
