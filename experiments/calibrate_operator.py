"""Calibrate the realistic operators against direct-mode (no-assistance) figures only.

Pointing (paper 001). Paper 001 prints no direct-mode figure: Table I and Figs. 5-6 give
improvements only, Fig. 7 one trajectory without numbers in the text. The target is therefore a
literature direct-mode time for the paper's protocol (``direct_mode_time``): the 2.0 s hold plus a
Fitts'-law movement time at the paper's distance and tolerance, with the throughput of
un-instrumented in-air pointing and the movement-time increase under the loop's lag (sources at
``MOUSE_THROUGHPUT``, ``IN_AIR_SHARE``, ``LAG_REF``). The knob is how paper 001's 0.04 rad^2
validation variance per joint (Sec. III-A, a direct-mode figure) splits into a per-trial bias and
AR(1) noise (total kept); only the no-assist group (``arbiter.method = "none"``) is ever run
(``direct_mode_rows``), on paper 001's setup (``layout = "paper001"``, ``blend = "joint"``,
``skeleton = true``, device "ideal"), one compiled loop with the variances as traced values.

Peg-in-hole (paper 000): the alpha = 0 group alone for the perception noise levels given.

    python experiments/calibrate_operator.py pointing --trials 128 --fractions 0.9,0.95,0.98,1.0
    python experiments/calibrate_operator.py peg --trials 256 --noise 0.001:0.002,0.002:0.004

Kinematic physics (MJX on this 2-core CPU is too slow for these counts).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time

import numpy as np

import realistic_operators
from jaxtele import recipes
from jaxtele.engine import pipeline, results
from jaxtele.sim import operators as ops
from jaxtele.sim import trial
from jaxtele.sim.skeleton import PAPER001_JOINT_VARIANCE

# Fitts throughput of the mouse: MacKenzie 2015 (HCI International, "Fitts' throughput and the
# remarkable case of touch-based target selection"): touch at 6.95 bps is "about 50 % higher than
# accepted values for a mouse", so 6.95 / 1.5 bps.
MOUSE_THROUGHPUT = 6.95 / 1.5
# Un-instrumented in-air pointing reaches "less than 75 % of mouse throughput" (Brown, Stuerzlinger
# & Mendonca Filho 2014, Graphics Interface, "The performance of un-instrumented in-air pointing"):
# 0.75 of the mouse is an upper bound of the throughput, so the time below is a lower bound.
IN_AIR_SHARE = 0.75
# Lag multiplies the index of difficulty; at 225 ms of lag movement time rose by 64 % (MacKenzie &
# Ware 1993, CHI '93, "Lag as a determinant of human performance in interactive systems").
LAG_REF, LAG_INCREASE = 0.225, 0.64


def direct_mode_time(
    distance, width, hold, lag, throughput=IN_AIR_SHARE * MOUSE_THROUGHPUT, lag_ref=LAG_REF, lag_increase=LAG_INCREASE
):
    """Literature direct-mode completion time (s) of a reach-and-hold: hold + (1 + lag_increase lag
    / lag_ref) log2(1 + distance / width) / throughput (Shannon's index of difficulty, MacKenzie
    1992; the lag's effect linear in lag as the multiplicative model of MacKenzie & Ware 1993).
    distance, width (m): the reach and the target's width (twice the success radius); hold (s);
    lag (s): the loop's lag; throughput (bits/s)."""
    for name, v in (("distance", distance), ("width", width), ("throughput", throughput), ("lag_ref", lag_ref)):
        if not v > 0:
            raise ValueError(f"{name}: expected > 0, got {v!r}")
    for name, v in (("hold", hold), ("lag", lag), ("lag_increase", lag_increase)):
        if not v >= 0:
            raise ValueError(f"{name}: expected >= 0, got {v!r}")
    return hold + (1.0 + lag_increase * lag / lag_ref) * math.log2(1.0 + distance / width) / throughput


def pointing_target(cfg, lag_time):
    """The direct-mode target of paper 001's protocol in ``cfg``: the task's hold and radius, the
    realistic pointing operator's mean distance, and the loop's lag (the operator's device and
    display latencies plus the robot's first-order lag ``lag_time``, s: the loop's
    ``control.lag_time``). Returns (target s, its inputs dict)."""
    params, _ = ops.realistic("pointing")
    distance = ops.REALISTIC_TASKS["pointing"][2]
    lag = params["device_latency"] + params["display_latency"] + lag_time
    inputs = {"distance": distance, "width": 2.0 * cfg.task.radius, "hold": cfg.task.hold_time, "lag": lag}
    return direct_mode_time(**inputs), inputs


def split_values(fraction, total=PAPER001_JOINT_VARIANCE):
    """The skeleton's traced variances for a bias share ``fraction`` of ``total`` rad^2."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction: expected in [0, 1], got {fraction!r}")
    return {"task.skeleton_bias_var": fraction * total, "task.skeleton_noise_var": (1.0 - fraction) * total}


def direct_mode_rows(metrics_of, fractions, reference=True):
    """No-assist rows of the split calibration. metrics_of(values) -> {metric: (N,)} runs the same
    trials at the traced values given; it is only ever asked for ``arbiter.method = "none"``.
    Returns rows {fraction (None: the noise-free skeleton), bias_var, noise_var, success,
    completion_time, path_length (mean and CI)}."""
    none = pipeline.encode(recipes.get("pointing").categorical, {"arbiter.method": "none"})
    rows = []
    for f in [None] * reference + list(fractions):
        values = {"task.skeleton_bias_var": 0.0, "task.skeleton_noise_var": 0.0} if f is None else split_values(f)
        m = metrics_of({**values, **none})
        rows.append(
            {
                "fraction": f,
                "bias_var": values["task.skeleton_bias_var"],
                "noise_var": values["task.skeleton_noise_var"],
                **_row(m),
            }
        )
    return rows


def fit_split(rows, target):
    """The bias share whose no-assist mean completion time meets ``target`` (s): linear
    interpolation between the two neighbouring fractions that bracket it, else the fraction nearest
    to it (then ``at_bound``). rows: ``direct_mode_rows``'s (the reference row is skipped).
    Returns {fraction, at_bound, residual (s, the chosen row's time - target, 0 when bracketed)}."""
    pts = sorted((r["fraction"], r["completion_time"]["mean"]) for r in rows if r["fraction"] is not None)
    if not pts:
        raise ValueError("rows: expected at least one row with a fraction")
    for (f0, t0), (f1, t1) in itertools.pairwise(pts):
        if min(t0, t1) <= target <= max(t0, t1) and t0 != t1:
            return {"fraction": f0 + (target - t0) * (f1 - f0) / (t1 - t0), "at_bound": False, "residual": 0.0}
    f, t = min(pts, key=lambda p: abs(p[1] - target))
    return {"fraction": f, "at_bound": True, "residual": t - target}


def _row(m):
    s = results.summarize({k: m[k] for k in ("success", "completion_time", "path_length")})
    return {k: {"mean": s[k]["mean"], "ci": [s[k]["ci_low"], s[k]["ci_high"]]} for k in s}


def pointing(n, fractions, corr_time, reference=True):
    cfg = realistic_operators.pointing_config(corr_time=corr_time)
    loop = pipeline.build(cfg)  # one loop: the skeleton's variances are traced
    target, inputs = pointing_target(cfg, loop.control.lag_time)
    print(json.dumps({"direct_mode_target": target, **inputs}), flush=True)
    keys = pipeline.trial_keys(cfg, 0, n)

    def metrics_of(values):
        t0 = time.perf_counter()
        m = trial.run(loop, values, keys, batch_size=cfg.batch_size)
        print(
            json.dumps(
                {
                    "bias_var": float(values["task.skeleton_bias_var"]),
                    "noise_var": float(values["task.skeleton_noise_var"]),
                    **_row(m),
                    "seconds": time.perf_counter() - t0,
                }
            ),
            flush=True,
        )
        return m

    rows = direct_mode_rows(metrics_of, fractions, reference)
    fit = fit_split(rows, target)
    print(json.dumps(fit), flush=True)
    return {"target": target, "target_inputs": inputs, "corr_time": corr_time, "n_trials": n, "rows": rows, "fit": fit}


def peg(n, levels):
    rows = []
    cfg = realistic_operators.peg_config()
    loop = pipeline.build(cfg)  # one loop: the perception noise is a traced value
    keys = pipeline.trial_keys(cfg, 0, n)
    for lat, depth in levels:
        t0 = time.perf_counter()
        m = trial.run(
            loop,
            {
                "arbiter.alpha": 0.0,
                "arbiter.threshold": 0.0,
                "operator.perception_noise_lateral": lat,
                "operator.perception_noise_depth": depth,
            },
            keys,
            batch_size=cfg.batch_size,
        )
        ins = np.asarray(m["phase_insertion"])[np.asarray(m["phase_insertion_complete"])]
        row = {
            "setting": f"perception {1e3 * lat:g} / {1e3 * depth:g} mm",
            **_row(m),
            "lateral": lat,
            "depth": depth,
            "insertion_phase": {
                "mean": float(ins.mean()) if ins.size else None,
                "median": float(np.median(ins)) if ins.size else None,
                "p90": float(np.percentile(ins, 90)) if ins.size else None,
                "std": float(ins.std(ddof=1)) if ins.size > 1 else None,
                "n": int(ins.size),
            },
            "seconds": time.perf_counter() - t0,
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", choices=("pointing", "peg"))
    ap.add_argument("--trials", type=int, default=128)
    ap.add_argument("--fractions", default="0.9,0.95,0.98,1.0", help="pointing: bias share of 0.04 rad^2")
    ap.add_argument("--corr-time", type=float, default=0.5)
    ap.add_argument("--no-reference", action="store_true", help="pointing: skip the noise-free skeleton")
    ap.add_argument("--noise", default="0.001:0.002,0.002:0.004", help="peg: lateral:depth perception noise, m")
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    a = ap.parse_args()
    if a.task == "pointing":
        out = pointing(a.trials, [float(x) for x in a.fractions.split(",")], a.corr_time, not a.no_reference)
    else:
        out = peg(a.trials, [tuple(float(v) for v in x.split(":")) for x in a.noise.split(",")])
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(out, fh, indent=1)
