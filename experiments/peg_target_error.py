"""Peg-in-hole: the TP-HSMM assistance target at the goal (paper 000 eq 23-28 with the operator's
input at the true goal) against the slot's radial clearance, over the number of demonstrations and
of states and the spread of the task frame (``[task] left_jitter``), with the error's linear
dependence on the task frame's displacement.

    python experiments/peg_target_error.py [--demos 15,60] [--states 3,4,8] [--jitter 0.03] [--trials 256]
                                           [--out FILE.json]

Kinematic demonstrations and trials of ``configs/peg_in_hole.toml`` (only [demos] n_demos and
[model] n_states changed), the same trial scenes for every row. Per row: the lateral error
(perpendicular to the slot axis) median and 90th percentile, the fraction beyond the clearance, the
axial error's median magnitude, and the least-squares fit e = B (b - mean b) + e0 of the error
vector on the left end-effector frame's offset b (the only task parameter that varies): its R^2,
the constant e0 and B's largest singular value (an error that a frame displacement of 1 mm moves by
that many mm); and the medians of the target's gain J on the operator's input at the goal, across
and along the axis (``blend_gains``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxtele.engine import config as C
from jaxtele.engine import pipeline as PL
from jaxtele.recipes import peg_in_hole as peg


def blend_gains(loop, keys) -> dict:
    """Per trial of ``keys`` (E,): the target's error at the goal ``error`` (E, 3) [m] (its lateral
    magnitude ``error_lateral`` and signed axial part ``error_axial``, + out of the bore), the task
    frame's offset ``frame`` (E, 3), the slot's axis ``axis`` (E, 3), and the target's gain on the
    operator's input there, J = dmu_hat / dp at p = the goal (``jax.jacfwd``; eq 29's blend
    (1 - alpha) p + alpha mu_hat(p) passes (1 - alpha) I + alpha J of a change of p to the robot):
    ``j_axial`` a^T J a and ``j_lateral`` half the trace of its lateral block. J = I: the target
    follows the operator (the blend only adds alpha times the error); J = 0: a fixed target (the
    blend scales the operator's corrections by 1 - alpha). {name: NumPy array}."""
    assistant = loop.make_assistant(loop, dict(loop.base))

    def one(key):
        s = loop.task.sample(jax.random.split(key)[0])  # the trial's scene (the driver's split)
        goal, a = s.goals[0], s.extras["slot_axis"]
        target = lambda p: assistant(s, p, p)[0]
        J = jax.jacfwd(target)(goal)
        lat = jnp.eye(3, dtype=a.dtype) - jnp.outer(a, a)
        e = target(goal) - goal
        return {
            "error": e,
            "frame": s.goal_frames.b[0, 0],
            "axis": a,
            "error_lateral": jnp.linalg.norm(lat @ e),
            "error_axial": e @ a,
            "j_axial": a @ J @ a,
            "j_lateral": 0.5 * jnp.trace(lat @ J @ lat),
        }

    return {k: np.asarray(v) for k, v in jax.jit(jax.vmap(one))(keys).items()}


def row(n_demos: int, n_states: int, n_trials: int, jitter: float) -> dict:
    t0 = time.perf_counter()
    cfg = C.load("peg_in_hole").replace(
        physics="kinematic", **{"demos.n_demos": n_demos, "model.n_states": n_states, "task.left_jitter": jitter}
    )
    loop = PL.build(cfg)
    g = blend_gains(loop, PL.trial_keys(cfg, 0, n_trials))
    e, b, lateral = g["error"], g["frame"], g["error_lateral"]
    X = np.concatenate([b - b.mean(0), np.ones((len(b), 1))], axis=1)
    coef, *_ = np.linalg.lstsq(X, e, rcond=None)
    resid = e - X @ coef
    clearance = peg.radial_clearance()
    return {
        "n_demos": n_demos,
        "n_states": n_states,
        "n_trials": n_trials,
        "left_jitter": jitter,
        "lateral_median_mm": 1e3 * float(np.median(lateral)),
        "lateral_p90_mm": 1e3 * float(np.percentile(lateral, 90)),
        "beyond_clearance": float(np.mean(lateral > clearance)),
        "axial_median_mm": 1e3 * float(np.median(np.abs(g["error_axial"]))),
        "j_lateral_median": float(np.median(g["j_lateral"])),
        "j_axial_median": float(np.median(g["j_axial"])),
        "frame_fit_r2": float(1.0 - resid.var(0).sum() / e.var(0).sum()),
        "constant_mm": (1e3 * coef[-1]).tolist(),
        "frame_gain": float(np.linalg.svd(coef[:3], compute_uv=False)[0]),
        "clearance_mm": 1e3 * clearance,
        "seconds": time.perf_counter() - t0,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", default="15,60")
    ap.add_argument("--states", default="3,4,8")
    ap.add_argument("--jitter", default="0.03", help="[task] left_jitter values, m")
    ap.add_argument("--trials", type=int, default=256)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    rows = []
    print(
        "| left_jitter (m) | demos | K | lateral median (p90) mm | beyond the clearance | axial median mm | R^2 on the frame offset "
        "| constant e0 (mm) | frame gain | J lateral / axial |"
    )
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: |")
    for jit, nd, K in itertools.product(
        (float(x) for x in a.jitter.split(",")),
        (int(x) for x in a.demos.split(",")),
        (int(x) for x in a.states.split(",")),
    ):
        r = row(nd, K, a.trials, jit)
        rows.append(r)
        print(
            f"| {jit:g} | {nd} | {K} | {r['lateral_median_mm']:.2f} ({r['lateral_p90_mm']:.2f}) | {100 * r['beyond_clearance']:.0f} % "
            f"| {r['axial_median_mm']:.2f} | {r['frame_fit_r2']:.2f} | "
            f"({', '.join(f'{v:.1f}' for v in r['constant_mm'])}) | {r['frame_gain']:.2f} "
            f"| {r['j_lateral_median']:.2f} / {r['j_axial_median']:.2f} |",
            flush=True,
        )
    if a.out:
        with open(a.out, "w") as f:
            json.dump(
                {"command": "python experiments/peg_target_error.py " + " ".join(argv or []), "rows": rows}, f, indent=1
            )


if __name__ == "__main__":
    main(__import__("sys").argv[1:])
