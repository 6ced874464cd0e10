"""Peg-in-hole (paper 000, Fig. 7 analogue, realistic operator): what a fixed alpha does to the
insertion phase, separated into the candidate causes, on the same trials.

    python experiments/peg_alpha_mechanism.py [--trials 200] [--alphas 0,0.2,0.5]
                                              [--set task.left_jitter=0.002 ...] [--out FILE.json]

The config is the one of ``realistic_operator_runs.py peg`` (``peg_cfg``, the same ``--set``).
Three measurements:

1. The blend's gain on the operator's input near the goal. Eq 29 commands
   c = (1 - alpha) p + alpha mu_hat(p), so dc / dp = (1 - alpha) I + alpha J with J = dmu_hat / dp
   (eq 23-28, ``jax.jacfwd`` at p = the goal, per trial; ``peg_target_error.blend_gains``): the gain
   the operator's visual correction loop sees. Reported along the slot's axis (a^T J a) and across it (half the trace of
   the lateral block), with the target's error at the goal (the pull alpha (mu_hat - p) at p = goal).
2. The insertion phase (0.10 m from the slot's mouth to inserted) split at the first step at
   insertion depth (the peg tip ``insert_depth`` into the bore whatever its lateral offset; the
   kinematic plant has no walls): "to depth" (the approach along the axis) and "at depth" (from
   there to inside the lateral tolerance: the lateral homing), from the trials' records; and the
   blend's displacement c - p over the insertion phase, its mean component along the axis (signed,
   + out of the bore) and its mean lateral magnitude.
3. Arms (``ARMS``, ``--arms``): "compensated": every alpha again with the operator's correction
   gain divided by that trial's lateral blend gain (1 - alpha) + alpha j_lat, so the visual
   correction loop runs at the gain of direct mode; "lag_free": the operator without its loop lag
   (reaction time, display and device latency 0: it compares what it sees with its command of the
   same moment); "lag_free_compensated": both. The operator's forward model expects the robot to
   follow its command; under the blend the robot follows (1 - alpha) + alpha J of it, and the
   correction compares its command of one loop lag before with the robot's position, so the lag
   slows the loop beyond the gain's share. If the gain and the lag are the whole mechanism, alpha
   costs nothing in "lag_free_compensated".

Per alpha and arm: the means with t intervals, and the paired per-trial difference from the arm's
own alpha = 0 (95 % t) on the trials inserted in both. JSON lines on stdout; with ``--out`` one JSON file.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import realistic_operator_runs as runs
from jaxtele.engine import pipeline, results
from jaxtele.recipes import builders, peg_in_hole
from jaxtele.sim import trial
from peg_target_error import blend_gains

PHASES = ("phase", "to_depth", "at_depth")

LAG_FREE = {"operator.reaction_time": 0.0, "operator.display_latency": 0.0, "operator.device_latency": 0.0}
"""The operator's loop lag off (its delay is already 0): it sees the robot at once."""

ARMS = {
    "blend": ({}, False),
    "compensated": ({}, True),
    "lag_free": (LAG_FREE, False),
    "lag_free_compensated": (LAG_FREE, True),
}
"""{arm: (operator values, compensate)}: the operator as configured or without its loop lag
(``LAG_FREE``), with its correction gain as configured or divided by the lateral blend gain."""


def phase_split(depth_offset, dt):
    """The ``trial.run`` reduce of the split: records, samples -> per trial (B,) the step indices of
    near, at depth and inserted (-1 when never), the peg's lateral offset from the goal when it
    reaches depth [m] and the blend's pull c - p over each part of the insertion phase [m].
    depth_offset: m, goal_depth - insert_depth (the end effector at most this far out of the
    goal along the axis is at insertion depth)."""

    def reduce(rec, smp, metrics):
        ee, cmd, op = (np.asarray(x) for x in (rec.ee, rec.command, rec.operator_cmd))
        goal, axis = np.asarray(smp.goals)[:, 0], np.asarray(smp.extras["slot_axis"])
        along = np.einsum("btk,bk->bt", ee - goal[:, None], axis)
        near = np.asarray(rec.conditions["near_slot"])
        inserted = np.asarray(rec.conditions["inserted"])
        T = near.shape[1]
        k = np.arange(T)

        def first(mask):
            return np.where(mask.any(1), mask.argmax(1), -1)

        k_near = first(near)
        after = k[None] >= np.where(k_near < 0, T, k_near)[:, None]
        k_depth = first(after & (along <= depth_offset))
        k_ins = first(after & inserted)
        pull = cmd - op
        pull_axial = np.einsum("btk,bk->bt", pull, axis)
        pull_lateral = np.linalg.norm(pull - pull_axial[..., None] * axis[:, None], axis=-1)
        end = lambda idx: np.where(idx < 0, T, idx)[:, None]
        lateral = np.linalg.norm(ee - goal[:, None] - along[..., None] * axis[:, None], axis=-1)
        at = np.take_along_axis(lateral, np.maximum(k_depth, 0)[:, None], 1)[:, 0]
        # pull_* and lateral_* are averaged over the inserted trials by the caller
        out = {"k_near": k_near, "k_depth": k_depth, "k_inserted": k_ins, "lateral_at_depth": at}
        for part, lo, hi in (("to_depth", k_near, k_depth), ("at_depth", k_depth, k_ins)):
            window = (k[None] >= end(lo)) & (k[None] < end(hi))
            n = np.maximum(window.sum(1), 1)
            out[f"pull_axial_{part}"] = (pull_axial * window).sum(1) / n
            out[f"pull_lateral_{part}"] = (pull_lateral * window).sum(1) / n
        return {
            **out,
            "dt": np.full(k_near.shape, dt),
        }

    return reduce


def durations(split) -> dict:
    """{phase: (E,) s, nan where not inserted} of a ``phase_split`` result."""
    ok = (split["k_near"] >= 0) & (split["k_inserted"] >= 0)
    dt = split["dt"]
    nan = lambda x: np.where(ok, x * dt, np.nan)
    return {
        "phase": nan(split["k_inserted"] - split["k_near"]),
        "to_depth": nan(split["k_depth"] - split["k_near"]),
        "at_depth": nan(split["k_inserted"] - split["k_depth"]),
    }


def summary(d, base, mask) -> dict:
    """Means (t 95 %) of every phase of ``d`` over the trials of ``mask`` (E,) bool and its paired
    difference from ``base`` on those of them inserted in both."""
    out = {}
    for name in PHASES:
        x, b = d[name], base[name]
        both = np.isfinite(x) & np.isfinite(b) & mask
        out[name] = results.mean_ci(x[np.isfinite(x) & mask])
        diff = x[both] - b[both]
        out[f"{name}_minus_alpha0"] = results.mean_ci(diff) if diff.size > 1 else None
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--alphas", default="0,0.2,0.5")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="KEY=VALUE config override")
    ap.add_argument("--arms", default=",".join(ARMS), help=f"comma-separated, of {', '.join(ARMS)}")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    alphas = [float(x) for x in a.alphas.split(",")]
    if alphas[0] != 0.0:
        raise ValueError(f"--alphas: expected the list to start with 0 (the paired baseline), got {a.alphas!r}")
    t0 = time.perf_counter()
    provenance = results.provenance()  # the tree the run starts from
    cfg = runs.peg_cfg(0.0, a.sets)
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, a.trials)
    gains = blend_gains(loop, keys)
    # the kinematic plant has no walls: the insertion's lateral tolerance is the clearance (the
    # scene's radial clearance, peg_in_hole.radial_clearance(), is the default tolerance)
    clearance = float(loop.task.params["lateral_tolerance"])
    # the trials whose target lies inside the clearance: what alpha costs where the target is good
    subsets = {"all": np.ones(a.trials, bool), "target_inside": gains["error_lateral"] <= clearance}
    p = loop.task.params
    reduce = phase_split(float(p["goal_depth"]) - float(p["insert_depth"]), float(loop.control.dt))
    g0 = float(cfg.operator.correction_gain)
    method = builders.SWITCH_OR_HINDSIGHT.index("confidence_switch")
    out = {
        "sets": a.sets,
        "n_trials": a.trials,
        "clearance": clearance,
        "scene_radial_clearance": peg_in_hole.radial_clearance(),
        "target_beyond_clearance": float(np.mean(gains["error_lateral"] > clearance)),
        "correction_gain": g0,
        "gains": {
            k: {"median": float(np.median(v)), "p10": float(np.quantile(v, 0.1)), "p90": float(np.quantile(v, 0.9))}
            for k, v in gains.items()
            if v.ndim == 1
        },
        "rows": [],
    }
    print(json.dumps({"gains": out["gains"], "target_beyond_clearance": out["target_beyond_clearance"]}), flush=True)
    for arm in a.arms.split(","):
        if arm not in ARMS:
            raise ValueError(f"--arms: expected names among {tuple(ARMS)}, got {arm!r}")
        operator, compensate = ARMS[arm]
        base = None  # the arm's own alpha = 0
        for alpha in alphas:
            lateral_gain = (1.0 - alpha) + alpha * gains["j_lateral"]
            gain = g0 / lateral_gain if compensate else np.full(a.trials, g0)
            values = {
                "arbiter.method": method,
                "arbiter.alpha": alpha,
                "arbiter.threshold": 0.0,
                "operator.correction_gain": gain.astype(np.float32),
                **operator,
            }
            metrics, split = trial.run(loop, values, keys, batch_size=cfg.batch_size, reduce=reduce)
            d = durations(split)
            base = d if base is None else base
            for subset, mask in subsets.items():
                row = {
                    "arm": arm,
                    "alpha": alpha,
                    "subset": subset,
                    "n": int(mask.sum()),
                    "lateral_blend_gain_median": float(np.median(lateral_gain[mask])),
                    "inserted": results.wilson_ci(int(np.isfinite(d["phase"][mask]).sum()), int(mask.sum())),
                    **{
                        f"{k}_mm": 1e3 * float(np.mean(v[mask & np.isfinite(d["phase"])]))
                        for k, v in split.items()
                        if k.startswith(("pull_", "lateral_"))
                    },
                    **summary(d, base, mask),
                }
                out["rows"].append(row)
                print(json.dumps(row), flush=True)
    out["wall_s"] = time.perf_counter() - t0
    out["provenance"] = provenance
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
