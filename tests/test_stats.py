"""Statistics of results.json against scipy: t and Wilson intervals equal scipy's forms, bootstrap
intervals equal scipy.stats.bootstrap's and stay inside the metric's range where the t-interval
leaves it, the per-metric choice; the Sobol / Latin-hypercube designs of random sweeps."""

import math

import numpy as np
import pytest
from scipy import stats
from scipy.stats import qmc

from jaxtele.engine import config, results
from jaxtele.studies import sweep


@pytest.mark.parametrize("n", [2, 17, 400])
def test_mean_ci_equals_scipy_ttest_interval_and_the_closed_form(n):
    x = np.random.default_rng(n).normal(2.0, 1.5, size=n)
    s = results.mean_ci(x, 0.9)
    ci = stats.ttest_1samp(x, 0.0).confidence_interval(0.9)
    assert (s["ci_low"], s["ci_high"]) == pytest.approx((ci.low, ci.high), rel=1e-12)
    half = stats.t.ppf(0.95, n - 1) * x.std(ddof=1) / math.sqrt(n)  # closed form, float64
    assert (s["ci_low"], s["ci_high"]) == pytest.approx((x.mean() - half, x.mean() + half), rel=1e-12)
    flat = results.mean_ci(np.full(5, 0.25))
    assert flat["ci_low"] == flat["ci_high"] == 0.25  # zero spread: the point
    with pytest.raises(ValueError, match="level"):
        results.mean_ci(x, 1.5)


@pytest.mark.parametrize("k, n, level", [(0, 10, 0.95), (7, 10, 0.95), (10, 10, 0.9), (512, 1000, 0.99)])
def test_wilson_ci_equals_scipy_binomtest(k, n, level):
    s = results.wilson_ci(k, n, level)
    ci = stats.binomtest(k, n).proportion_ci(level, method="wilson")
    assert (s["ci_low"], s["ci_high"]) == pytest.approx((ci.low, ci.high), rel=1e-12, abs=1e-15)
    z = stats.norm.ppf(0.5 + level / 2)  # the score interval by hand
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert s["ci_low"] == pytest.approx(max(0.0, centre - half), abs=1e-12)
    assert s["ci_high"] == pytest.approx(min(1.0, centre + half), abs=1e-12)


def _zero_inflated(n, seed):
    # seconds assisted toward a wrong goal: most trials 0, a few long (as time_wrong_assist)
    rng = np.random.default_rng(seed)
    return np.where(rng.random(n) < 0.1, rng.exponential(2.0, n), 0.0)


def test_bootstrap_ci_equals_scipy_and_stays_in_the_metrics_range():
    x = _zero_inflated(30, 3)
    s = results.bootstrap_ci(x, n_resamples=999, seed=7)
    ref = stats.bootstrap(
        (x,), np.mean, n_resamples=999, method="BCa", rng=np.random.default_rng(7)
    ).confidence_interval
    assert s["method"] == "bootstrap-bca" and (s["ci_low"], s["ci_high"]) == pytest.approx((ref.low, ref.high))
    t = results.mean_ci(x)
    assert t["ci_low"] < 0 <= s["ci_low"]  # the t-interval goes negative, the bootstrap does not
    for seed in range(20):  # non-negative and [0, 1]-bounded metrics
        for x in (_zero_inflated(12, seed), np.random.default_rng(seed).beta(0.3, 0.3, 9)):
            s = results.bootstrap_ci(x, n_resamples=500, seed=seed)
            assert x.min() <= s["ci_low"] <= s["mean"] <= s["ci_high"] <= x.max()
    few = results.bootstrap_ci([0.0, 0.0, 0.0, 1.0], n_resamples=200)  # BCa undefined: percentile
    assert few["method"] in ("bootstrap-bca", "bootstrap-percentile") and 0 <= few["ci_low"] <= few["ci_high"] <= 1
    assert results.bootstrap_ci([2.0, 2.0])["ci_low"] == 2.0


def test_summarize_chooses_the_interval_per_metric_and_names_it():
    rng = np.random.default_rng(0)
    m = {
        "success": rng.random(50) < 0.8,
        "completion_time": rng.normal(2.0, 0.3, 50),
        "time_wrong_assist": _zero_inflated(50, 1),
        "goal": rng.integers(0, 2, 50),
    }
    s = results.summarize(m)
    assert s["success"]["kind"] == "proportion"
    assert (s["completion_time"]["ci_low"], s["completion_time"]["ci_high"]) == pytest.approx(
        tuple(stats.ttest_1samp(m["completion_time"], 0).confidence_interval())
    )
    boot = results.bootstrap_ci(m["time_wrong_assist"])
    assert (s["time_wrong_assist"]["ci_low"], s["time_wrong_assist"]["ci_high"]) == (boot["ci_low"], boot["ci_high"])
    got = results.intervals({"g": m})
    assert got == {"completion_time": "t", "success": "wilson", "time_wrong_assist": "bootstrap-bca"}  # no conditions


def _random_cfg(design, n=64):
    text = (
        f'experiment = "pointing"\n[sweep]\nmode = "random"\nn_points = {n}\ndesign = "{design}"\n[sweep.params]\n'
        '"arbiter.sigmoid_o" = {low = -5.0, high = 15.0}\n"arbiter.alpha_min" = {low = 0.0, high = 0.9}\n'
    )
    return config.loads(text, "r.toml")


def test_random_sweep_designs_are_scipy_qmc_and_cover_the_space_better():
    sob = sweep.design("sobol", 64, 2, 5)
    ref = qmc.Sobol(2, scramble=True, rng=np.random.default_rng(5)).random_base2(6)
    np.testing.assert_array_equal(sob, ref)
    lhs = sweep.design("lhs", 20, 3, 1)
    for j in range(3):  # Latin hypercube: one point in every stratum
        assert sorted(np.floor(lhs[:, j] * 20).astype(int)) == list(range(20))
    uni = sweep.design("uniform", 64, 2, 5)
    assert qmc.discrepancy(sob) < qmc.discrepancy(uni)
    pts = sweep.points(_random_cfg("sobol"))
    o = np.array(pts["arbiter.sigmoid_o"])
    np.testing.assert_allclose(o, -5.0 + 20.0 * sweep.design("sobol", 64, 2, 0)[:, 0])
    assert sweep.points(_random_cfg("lhs", 10)) != sweep.points(_random_cfg("uniform", 10))
    with pytest.raises(ValueError, match="design: expected one of"):
        _random_cfg("halton")


def test_summarize_many_is_summarize_per_point_with_vectorised_bootstraps():
    rng = np.random.default_rng(4)
    points = [
        {
            "time_wrong_assist": _zero_inflated(40, i),
            "completion_time": rng.normal(2.0, 0.2, 40),
            "success": rng.random(40) < 0.7,
        }
        for i in range(6)
    ]
    many = results.summarize_many(points, n_resamples=999)
    for m, s in zip(points, many):
        ref = results.summarize(m)
        assert s["completion_time"] == ref["completion_time"] and s["success"] == ref["success"]
        one = results.bootstrap_ci(m["time_wrong_assist"], n_resamples=999, method="percentile")
        x = m["time_wrong_assist"]
        assert x.min() <= s["time_wrong_assist"]["ci_low"] <= s["time_wrong_assist"]["ci_high"] <= x.max()
        assert (s["time_wrong_assist"]["ci_low"], s["time_wrong_assist"]["ci_high"]) == pytest.approx(
            (one["ci_low"], one["ci_high"]), abs=0.05 * x.max()
        )
        assert list(s) == list(m)
