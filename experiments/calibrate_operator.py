"""Issue 12: calibrate the realistic operators against the papers' direct-mode figures only.

Pointing (paper 001): the no-assist group alone (``arbiter.method = "none"``), paper 001's setup
(``layout = "paper001"``, ``blend = "joint"``, ``skeleton = true``, device "ideal": the skeleton's
joint error is the tracking noise), for splits of the correspondence regression's 0.04 rad^2 joint
variance (Sec. III-A) into a per-trial bias (slow: the operator sees the robot and works it off)
and AR(1) noise (fast), total kept at 0.04; with the noise-free skeleton as the reference. The
target: the no-assist completion time and distance implied by Table I (see
experiments/results/operator_calibration.md).

Peg-in-hole (paper 000): the alpha = 0 group alone for the perception noise levels given.

    python experiments/calibrate_operator.py pointing --trials 128 --fractions 0.5,0.8,0.9,0.95,1.0
    python experiments/calibrate_operator.py peg --trials 256 --noise 0.001:0.002,0.002:0.004

Kinematic physics (MJX on this 2-core CPU is too slow for these counts).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from jaxtele import pipeline, recipes
from jaxtele import results as R
from jaxtele.sim import trial
from jaxtele.sim.skeleton import PAPER001_JOINT_VARIANCE

import realistic_operators as H


def _group(cfg, values, n):
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, n)
    cats = recipes.get(cfg.experiment).categorical
    return trial.run(loop, pipeline.encode(cats, values), keys, batch_size=cfg.batch_size)


def _row(label, m):
    s = R.summarize({k: m[k] for k in ("success", "completion_time", "path_length")})
    return {"setting": label, **{k: {"mean": s[k]["mean"], "ci": [s[k]["ci_low"], s[k]["ci_high"]]} for k in s}}


def pointing(n, fractions, corr_time, reference=True):
    rows = []
    for f in [None] * reference + list(fractions):
        bias, noise = (0.0, 0.0) if f is None else (f * PAPER001_JOINT_VARIANCE, (1 - f) * PAPER001_JOINT_VARIANCE)
        cfg = H.pointing_config(bias_var=bias, noise_var=noise, corr_time=corr_time)
        t0 = time.perf_counter()
        m = _group(cfg, {"arbiter.method": "none"}, n)
        label = "noise-free skeleton" if f is None else f"bias {bias:.3f} + AR(1) {noise:.3f} rad^2"
        rows.append({**_row(label, m), "bias_var": bias, "noise_var": noise, "corr_time": corr_time,
                     "seconds": time.perf_counter() - t0})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def peg(n, levels):
    rows = []
    cfg = H.peg_config()
    loop = pipeline.build(cfg)                      # one loop: the perception noise is a traced value
    keys = pipeline.trial_keys(cfg, 0, n)
    for lat, depth in levels:
        t0 = time.perf_counter()
        m = trial.run(loop, {"arbiter.alpha": 0.0, "arbiter.threshold": 0.0, "operator.perception_noise_lateral": lat,
                             "operator.perception_noise_depth": depth}, keys, batch_size=cfg.batch_size)
        ins = np.asarray(m["phase_insertion"])[np.asarray(m["phase_insertion_complete"])]
        row = {**_row(f"perception {1e3 * lat:g} / {1e3 * depth:g} mm", m), "lateral": lat, "depth": depth,
               "insertion_phase": {"mean": float(ins.mean()) if ins.size else None,
                                   "median": float(np.median(ins)) if ins.size else None,
                                   "p90": float(np.percentile(ins, 90)) if ins.size else None,
                                   "std": float(ins.std(ddof=1)) if ins.size > 1 else None, "n": int(ins.size)},
               "seconds": time.perf_counter() - t0}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", choices=("pointing", "peg"))
    ap.add_argument("--trials", type=int, default=128)
    ap.add_argument("--fractions", default="0.5,0.8,0.9,0.95,1.0", help="pointing: bias share of 0.04 rad^2")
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
