"""experiments/peg_target_error.py, peg_alpha_mechanism.py and peg_fig7_paired.py: the target's
gain on the operator's input against a linear target's closed form, the insertion phase's split on
hand-made records, and the paired comparisons against float64 NumPy references."""

import pathlib
import sys
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

EXPERIMENTS = pathlib.Path(__file__).resolve().parent.parent / "experiments"
sys.path.insert(0, str(EXPERIMENTS))

import peg_alpha_mechanism as MECH  # noqa: E402  (the experiments folder is put on sys.path first)
import peg_fig7_paired as PAIRED  # noqa: E402  (the experiments folder is put on sys.path first)
import peg_target_error as TARGET  # noqa: E402  (the experiments folder is put on sys.path first)
import realistic_operator_runs as RUNS  # noqa: E402  (the experiments folder is put on sys.path first)


def _linear_loop(M, e0, axis):
    """A loop whose assistant's target is goal + e0 + M (p - goal): J = M everywhere."""
    M, e0, axis = (jnp.asarray(x, jnp.float32) for x in (M, e0, axis))

    def sample(key):
        goal = jax.random.uniform(key, (3,), minval=-0.1, maxval=0.1)
        return SimpleNamespace(
            goals=goal[None], extras={"slot_axis": axis}, goal_frames=SimpleNamespace(b=(goal + 1.0)[None, None])
        )

    def make_assistant(loop, values):
        return lambda s, op, ee: (s.goals[0] + e0 + M @ (op - s.goals[0]))[None]

    return SimpleNamespace(task=SimpleNamespace(sample=sample), make_assistant=make_assistant, base={})


def test_blend_gains_are_the_linear_targets_gain_split_along_and_across_the_axis():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 3))
    e0 = np.array([0.003, -0.002, 0.001])
    axis = np.array([0.0, 0.6, 0.8])
    g = TARGET.blend_gains(_linear_loop(M, e0, axis), jax.random.split(jax.random.PRNGKey(0), 5))
    lat = np.eye(3) - np.outer(axis, axis)
    np.testing.assert_allclose(g["j_axial"], axis @ M @ axis, rtol=1e-5)
    np.testing.assert_allclose(g["j_lateral"], 0.5 * np.trace(lat @ M @ lat), rtol=1e-5)
    np.testing.assert_allclose(g["error"], np.broadcast_to(e0, (5, 3)), atol=1e-7)
    np.testing.assert_allclose(g["error_axial"], e0 @ axis, atol=1e-7)
    np.testing.assert_allclose(g["error_lateral"], np.linalg.norm(lat @ e0), rtol=1e-5)
    # the identity target follows the operator: gain 1 both ways
    g = TARGET.blend_gains(_linear_loop(np.eye(3), e0, axis), jax.random.split(jax.random.PRNGKey(1), 2))
    np.testing.assert_allclose(g["j_lateral"], 1.0, rtol=1e-6)
    np.testing.assert_allclose(g["j_axial"], 1.0, rtol=1e-6)


def _records():
    """Two trials of 12 steps, dt 0.02 s, the slot axis z, the goal at the origin: trial 0 comes
    down the axis 2 cm off to the side, is near from step 2, at depth (z <= 0.01) from step 9 and
    inserted (back on the axis) from step 10; trial 1, 5 cm further off, is near from step 3 and
    never inserted."""
    T = 12
    z = np.linspace(0.06, -0.005, T)
    x = np.where(np.arange(T) >= 10, 0.0, 0.02)
    ee0 = np.stack([x, np.zeros(T), z], 1)
    ee = np.stack([ee0, ee0 + [0.05, 0.0, 0.0]])
    op = ee - [0.0, 0.0, 0.001]  # the blend moved the command 1 mm out of the bore ...
    cmd = ee.copy()
    cmd[:, :, 1] += 0.001 * np.arange(T)  # ... and k mm sideways at step k
    near = np.zeros((2, T), bool)
    near[0, 2:], near[1, 3:] = True, True
    inserted = np.zeros((2, T), bool)
    inserted[0, 10:] = True
    rec = SimpleNamespace(ee=ee, command=cmd, operator_cmd=op, conditions={"near_slot": near, "inserted": inserted})
    smp = SimpleNamespace(goals=np.zeros((2, 1, 3)), extras={"slot_axis": np.tile([0.0, 0.0, 1.0], (2, 1))})
    return rec, smp, z


def test_phase_split_finds_near_depth_and_inserted_and_averages_the_pull_per_part():
    rec, smp, z = _records()
    split = MECH.phase_split(0.01, 0.02)(rec, smp, None)
    k_depth = int(np.argmax(z <= 0.01))
    assert k_depth == 9
    np.testing.assert_array_equal(split["k_near"], [2, 3])
    np.testing.assert_array_equal(split["k_depth"], [k_depth, k_depth])
    np.testing.assert_array_equal(split["k_inserted"], [10, -1])
    np.testing.assert_allclose(split["lateral_at_depth"], [0.02, 0.07], rtol=1e-12)
    for part, steps in (("to_depth", range(2, k_depth)), ("at_depth", range(k_depth, 10))):
        np.testing.assert_allclose(split[f"pull_axial_{part}"][0], 0.001, rtol=1e-12)
        np.testing.assert_allclose(split[f"pull_lateral_{part}"][0], 0.001 * np.mean(steps), rtol=1e-12)
    d = MECH.durations(split)
    np.testing.assert_allclose(d["phase"][0], (10 - 2) * 0.02, rtol=1e-12)
    np.testing.assert_allclose(d["to_depth"][0], (k_depth - 2) * 0.02, rtol=1e-12)
    np.testing.assert_allclose(d["at_depth"][0], (10 - k_depth) * 0.02, rtol=1e-12)
    assert all(np.isnan(d[k][1]) for k in MECH.PHASES)


def test_summary_pairs_each_phase_on_the_trials_inserted_in_both():
    base = {k: np.array([1.0, 2.0, np.nan, 4.0]) for k in MECH.PHASES}
    d = {k: np.array([1.5, np.nan, 3.0, 4.5]) for k in MECH.PHASES}
    s = MECH.summary(d, base, np.array([True, True, True, True]))
    assert s["phase"]["mean"] == pytest.approx(np.mean([1.5, 3.0, 4.5]))
    assert s["phase_minus_alpha0"]["mean"] == pytest.approx(0.5)
    assert s["phase_minus_alpha0"]["n"] == 2
    s = MECH.summary(d, base, np.array([True, False, False, False]))
    assert s["phase"]["n"] == 1 and s["phase_minus_alpha0"] is None


def test_paired_variance_matches_numpy_and_the_pitman_morgan_closed_form():
    rng = np.random.default_rng(3)
    b = rng.normal(1.5, 0.5, 400)
    a = 0.3 + 1.6 * b + rng.normal(0.0, 0.1, 400)  # the same trials, 2.6 times the variance
    v = PAIRED.paired_variance(a, b)
    assert v["diff"] == pytest.approx(np.var(a, ddof=1) - np.var(b, ddof=1), rel=1e-12)
    r = np.corrcoef(a + b, a - b)[0, 1]
    t = r * np.sqrt((a.size - 2) / (1.0 - r * r))
    assert v["p"] == pytest.approx(2.0 * stats.t.sf(abs(t), a.size - 2), rel=1e-6)
    assert 0.0 < v["ci_low"] < v["diff"] < v["ci_high"]
    # the percentile interval of the paired bootstrap, resampled here in float64 with the same draws
    idx = np.random.default_rng(0).integers(0, a.size, (PAIRED.N_RESAMPLES, a.size))
    boot = np.array([np.var(a[i], ddof=1) - np.var(b[i], ddof=1) for i in idx])
    assert (v["ci_low"], v["ci_high"]) == pytest.approx(tuple(np.quantile(boot, [0.025, 0.975])), rel=1e-12)
    # equal variances, strongly correlated samples: the interval covers 0 and the test does not reject
    x = rng.normal(size=400)
    y = x + rng.normal(0.0, 0.05, 400)
    y = (y - y.mean()) * x.std(ddof=1) / y.std(ddof=1) + y.mean()  # the same sample variance as x
    same = PAIRED.paired_variance(y, x)
    assert same["diff"] == pytest.approx(0.0, abs=1e-12)
    assert same["ci_low"] < 0.0 < same["ci_high"] and same["p"] > 0.5
    with pytest.raises(ValueError, match="a, b"):
        PAIRED.paired_variance(a, b[:-1])


def test_comparisons_pair_the_phase_on_trials_inserted_in_both_and_count_timeouts():
    trials = {
        "group": np.array(["alpha=0"] * 5 + ["alpha=0.2"] * 5),
        # the order inside a group is not the trial order; trial 4 is inserted only at alpha = 0.2
        "trial": np.array([3, 2, 1, 0, 4, 0, 1, 2, 3, 4]),
        "phase_insertion": np.array([4.0, 3.0, 2.0, 1.0, 0.0, 1.5, 2.5, 3.5, 0.0, 7.0]),
        "phase_insertion_complete": np.array([1, 1, 1, 1, 0, 1, 1, 1, 0, 1], float),
        "completion_time": np.array([5.0, 4.0, 3.0, 2.0, 10.0, 2.5, 3.5, 4.5, 10.0, 8.0]),
    }
    (row,) = PAIRED.comparisons(trials, "alpha=0")
    assert row["name"] == "alpha=0.2 -> alpha=0"
    assert row["phase"]["n"] == 3 and row["phase"]["mean_diff"] == pytest.approx(0.5)
    assert row["completion_time"]["mean_diff"] == pytest.approx((0.5 + 0.5 + 0.5 + 5.0 - 2.0) / 5)
    assert row["inserted"]["mean_diff"] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="reference"):
        PAIRED.comparisons(trials, "alpha=0.5")


def test_the_realistic_peg_config_takes_set_overrides_last():
    cfg = RUNS.peg_cfg(0.0, ["task.left_jitter=0.002", "task.lateral_tolerance=0.008"])
    assert cfg.task.left_jitter == pytest.approx(0.002) and cfg.task.lateral_tolerance == pytest.approx(0.008)
    # the realistic operator's values stay (display latency 0.1 s, not the schema's 0)
    assert cfg.operator.display_latency == pytest.approx(RUNS.peg_cfg().operator.display_latency)
    assert cfg.operator.display_latency > 0.0
    assert RUNS.peg_cfg().task.left_jitter == pytest.approx(0.03)
    with pytest.raises(ValueError, match="no_such_key"):
        RUNS.peg_cfg(0.0, ["task.no_such_key=1"])
