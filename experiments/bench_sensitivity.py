"""The experiment-level Sobol analysis against a plain sweep of the same points: trial evaluations
per second.

    python experiments/bench_sensitivity.py [--n 16] [--trials 64] [--chunk 4096] [--quick] [--write]

``jaxtele.studies.sensitivity.run`` of the pointing config (kinematic physics) over four operator values
marked ours, n rows of the Saltelli design (n (d + 2) points), N trials per point, against
``jaxtele.studies.sweep.evaluate_points`` of the same points on the same trials (the sweep's own engine,
no estimate) and the per-point loop a user writes without either (``jaxtele.engine.pipeline.evaluate``
of one point's N trials at a time). Each is timed after a first call that compiles; the ratio is
against the plain sweep (the estimate and its bootstrap should cost little beside the trials).
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import time

import numpy as np

from jaxtele.engine import config
from jaxtele.engine import pipeline as PL
from jaxtele.studies import sensitivity, sweep
from jaxtele.studies.benchmarks import backend, machine, write_section

PARAMS = {
    "operator.correction_gain": (1.5, 6.0),
    "operator.bias_std": (0.005, 0.02),
    "operator.fitts_a": (0.15, 0.45),
    "operator.perception_noise_depth": (0.0, 0.04),
}


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--trials", type=int, default=64)
    ap.add_argument("--chunk", type=int, default=4096)
    ap.add_argument("--quick", action="store_true", help="short trials and a small fit (a smoke run)")
    ap.add_argument("--write", action="store_true", help="write the section of BENCHMARKS.md")
    a = ap.parse_args(argv)
    cfg = config.load("pointing").replace(physics="kinematic")
    if a.quick:
        cfg = cfg.replace(n_steps=100, **{"demos.n_demos": 10, "model.n_iter": 30})
    N = a.trials

    def sens():
        return sensitivity.run(cfg, PARAMS, n=a.n, n_trials=N, chunk=a.chunk, metric="path_length")

    first, t_first = _timed(sens)
    res, t_sens = _timed(sens)
    pts = res["points"]
    P = res["n_points"]
    E = P * N

    def plain():
        return sweep.evaluate_points(cfg, pts, N, chunk=a.chunk)[0]

    plain()
    swept, t_sweep = _timed(plain)
    keys = np.asarray(PL.trial_keys(cfg, 0, N))
    pipe = PL.build(cfg)

    def per_point():
        return [PL.evaluate(pipe, {k: pts[k][p] for k in PARAMS}, keys)["path_length"] for p in range(P)]

    per_point()
    looped, t_loop = _timed(per_point)
    diff = np.concatenate(
        [np.abs(np.asarray(swept[p]["path_length"], np.float64) - np.asarray(looped[p], np.float64)) for p in range(P)]
    )
    n_steps = pipe.n_steps
    mean_sweep = np.array([np.mean(np.asarray(m["path_length"], np.float64)) for m in swept])
    same_outputs = np.allclose(mean_sweep, res["outputs"], rtol=0, atol=1e-9)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    rows = [
        ("jaxtele.studies.sensitivity.run (design, sweep, estimate, 999 bootstrap resamples)", t_sens, E / t_sens),
        ("jaxtele.studies.sweep.evaluate_points of the same points", t_sweep, E / t_sweep),
        (f"per-point loop ({P} calls of pipeline.evaluate, {N} trials each)", t_loop, E / t_loop),
    ]
    lines = [
        "## Sensitivity against a plain sweep (bench_sensitivity.py) [" + backend() + "]",
        "",
        f"`python experiments/bench_sensitivity.py --n {a.n} --trials {N} --chunk {a.chunk}"
        + (" --quick" if a.quick else "")
        + "`",
        "",
        f"Machine: {machine()}; {datetime.date.today()}; commit {commit}; pointing, kinematic physics, "
        f"{n_steps}-step trials; d = {len(PARAMS)} operator values, n = {a.n}: {P} points x {N} trials "
        f"= {E} trial evaluations; steady state (the first call, compile included: {t_first:.1f} s).",
        "",
        "| computation | s | trial evaluations / s | vs plain sweep |",
        "| --- | ---: | ---: | ---: |",
    ]
    lines += [f"| {name} | {t:.2f} | {rate:.0f} | {rate / (E / t_sweep):.2f}x |" for name, t, rate in rows]
    lines += [
        "",
        f"The per-point loop's trials against the sweep's (batches of {N} against {a.chunk}: float32 "
        f"rounding may differ, and a closed loop can amplify it): {int(np.sum(diff == 0))} of {diff.size} trials' "
        f"path lengths equal, {int(np.sum(diff > 1e-3))} differ by more than 1 mm (median difference "
        f"{np.median(diff):.2g} m, largest {diff.max():.2g} m); the analysis's outputs are the sweep's per-point "
        f"means: {same_outputs}.",
    ]
    text = "\n".join(lines)
    print(text)
    if a.write:
        write_section(f"bench_sensitivity.{backend()}", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
