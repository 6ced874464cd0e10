"""Issue 12: "when does assistance pay?" -- the best assistance setting and its gain over direct
control against operator skill, with the sweep engine (``jaxtele.sweep``: one compilation, the same
trials at every point).

Operator skill: perception noise along the view (``operator.perception_noise_depth``, the noisy axis)
x signal-dependent motor noise (``operator.motor_noise_gain``, as multiples of the calibrated value),
around the calibrated realistic operator of experiments/realistic_operators.py. At every skill cell:
the cost (completion time, a failure counting as the timeout) of every assistance setting on the
same trials; the best setting and the paired gain over direct control (alpha = 0 / no assist) with
its 95 % CI.

    python experiments/assistance_map.py peg --trials 64
    python experiments/assistance_map.py reach --trials 64
    python experiments/assistance_map.py pointing --trials 256 --depths 1,4,12 --motor 1,4 --chunk 216

Reach (paper 000's two-object reach, configs/reach.toml, the realistic VR-headset operator of
``operators.realistic("reach")``): the assistance level alpha of eq 29 above the config's confidence
threshold (0.5), perception noise along the view in mm. Per cell the JSON also holds every assisted
setting's paired gain over direct control (``gains``) and, for pointing, the paired sigmoid-minus-step
difference (``sigmoid_vs_step``), each mean [95 % CI], and each setting's success rate.

Figures: experiments/figures/assistance_map_<task>.png; JSON: experiments/results/assistance_map_<task>.json.
Kinematic physics (this 2-core CPU).
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

from jaxtele import config as C
from jaxtele import report, sweep
from jaxtele import results as R

import realistic_operators as H

HERE = Path(__file__).resolve().parent
DEPTH_MM = (0.5, 1.0, 2.0, 4.0, 8.0)
MOTOR_SCALE = (0.5, 1.0, 2.0, 4.0)
PEG_ALPHAS = (0.0, 0.1, 0.2, 0.3, 0.5, 0.7)
POINTING_DEPTH_CM = (1.0, 3.0, 6.0, 12.0)
REACH_DEPTH_MM = (2.0, 5.0, 10.0, 20.0, 40.0)   # success radius 30 mm: the headset's 2 mm up to its size
UNITS = {"peg": (1e3, "mm"), "reach": (1e3, "mm"), "pointing": (1e2, "cm")}


def reach_config():
    """configs/reach.toml with the realistic VR-headset operator (kinematic physics)."""
    return C.load("reach").replace(physics="kinematic", **H.operator_overrides("reach"))


def _setup(task, n, depths=None, motor=MOTOR_SCALE, chunk=2048):
    if task == "peg":
        cfg = H.peg_config().replace(name="assistance_map_peg")
        settings = {"arbiter.alpha": {"values": list(PEG_ALPHAS)}}
        direct = ("arbiter.alpha", 0.0)
        depth = [1e-3 * d for d in (depths or DEPTH_MM)]
    elif task == "reach":
        cfg = reach_config().replace(name="assistance_map_reach")
        settings = {"arbiter.alpha": {"values": list(PEG_ALPHAS)}}
        direct = ("arbiter.alpha", 0.0)
        depth = [1e-3 * d for d in (depths or REACH_DEPTH_MM)]
    else:
        cfg = H.pointing_config().replace(name="assistance_map_pointing")
        settings = {"arbiter.method": {"values": ["none", "sigmoid", "step"]}}
        direct = ("arbiter.method", "none")
        depth = [1e-2 * d for d in (depths or POINTING_DEPTH_CM)]  # the facing operator sees 2 m away: cm
    gain = cfg.operator.motor_noise_gain
    params = {"operator.perception_noise_depth": {"values": depth},
              "operator.motor_noise_gain": {"values": [s * gain for s in motor]}, **settings}
    cfg = cfg.replace(**{"sweep.params": params, "sweep.n_trials": n, "sweep.mode": "grid", "sweep.metric": "cost",
                         "sweep.chunk": chunk})
    return cfg, direct


def _trial_costs(folder: Path, P: int, N: int) -> np.ndarray:
    cost = np.full((P, N), np.nan)
    with open(folder / "trials.csv") as fh:
        for row in csv.DictReader(fh):
            cost[int(row["point"]), int(row["trial"])] = float(row["cost"])
    return cost


def run(task, n, out, depths=None, motor=MOTOR_SCALE, chunk=2048, command=None):
    cfg, _ = _setup(task, n, depths, motor, chunk)
    t0 = time.perf_counter()
    res = sweep.run(cfg, out=out, progress=True, print_fn=print)
    return analyse(task, Path(res["out"]), time.perf_counter() - t0, command)


def _paired(a, b):
    """mean [95 % CI] of a - b (paired over the same trials)."""
    ci = R.mean_ci(a - b)
    return [ci["mean"], ci["ci_low"], ci["ci_high"]]


def analyse(task, folder: Path, wall=None, command=None):
    """The map from a finished sweep folder (results.json, trials.csv): per skill cell, the best
    setting, and the best ASSISTED setting with its paired gain over direct control (cost of direct
    minus cost of that setting on the same trials, mean and 95 % CI; negative: assistance costs)."""
    res = json.loads((folder / "results.json").read_text())
    n, P = res["n_trials"], res["n_points"]
    cfg, (dname, dval) = _setup(task, n)
    pts = res["points"]
    cost = _trial_costs(folder, P, n)
    names = list(res["params"])
    setting_name = names[2]
    cells = {}
    for p in range(P):
        cells.setdefault((pts[names[0]][p], pts[names[1]][p]), {})[pts[setting_name][p]] = p
    rows = []
    for (depth, gain), members in cells.items():
        means = {s: float(np.mean(cost[p])) for s, p in members.items()}
        best = min(means, key=means.get)
        assisted = {s: m for s, m in means.items() if s != dval}
        best_a = min(assisted, key=assisted.get)
        ci = R.mean_ci(cost[members[dval]] - cost[members[best_a]])
        ok = {s: float(np.mean(cost[p] < cfg.task.timeout - 1e-6)) for s, p in members.items()}
        row = {"perception_depth": depth, "motor_noise_gain": gain, "best": best, "costs": means,
               "best_assisted": best_a, "gain": ci["mean"], "gain_ci": [ci["ci_low"], ci["ci_high"]],
               "direct_cost": means[dval], "direct_success": ok[dval], "success": ok,
               "gains": {s: _paired(cost[members[dval]], cost[p]) for s, p in members.items() if s != dval}}
        if {"sigmoid", "step"} <= set(members):
            row["sigmoid_vs_step"] = _paired(cost[members["step"]], cost[members["sigmoid"]])  # > 0: sigmoid faster
        rows.append(row)
    doc = {"task": task, "n_trials": n, "points": P, "wall_seconds": wall if wall is not None else res["wall_seconds"],
           "calibrated_motor_noise_gain": cfg.operator.motor_noise_gain, "direct": [dname, dval],
           "settings": setting_name, "rows": rows, "device": res["device"], "created": res["created"],
           "command": command or f"python experiments/assistance_map.py {task} --trials {n}"}
    (HERE / "results" / f"assistance_map_{task}.json").write_text(json.dumps(doc, indent=1, default=float))
    figure(doc, HERE / "figures" / f"assistance_map_{task}.png")
    return doc


def figure(doc, path):
    plt = report.pyplot()
    rows = doc["rows"]
    depths = sorted({r["perception_depth"] for r in rows})
    gains = sorted({r["motor_noise_gain"] for r in rows})
    G = np.full((len(gains), len(depths)), np.nan)
    best = [[None] * len(depths) for _ in gains]
    for r in rows:
        i, j = gains.index(r["motor_noise_gain"]), depths.index(r["perception_depth"])
        G[i, j] = r["gain"]
        lo, hi = r["gain_ci"]
        best[i][j] = (r["best"], r["best_assisted"], lo, hi)
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    lim = np.nanmax(np.abs(G)) or 1.0
    im = ax.imshow(G, origin="lower", cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto")
    unit, unit_name = UNITS[doc["task"]]
    ax.set_xticks(range(len(depths)), [f"{unit * d:g}" for d in depths])
    ax.set_yticks(range(len(gains)), [f"{g / doc['calibrated_motor_noise_gain']:g}x" for g in gains])
    ax.set_xlabel(f"perception noise along the view ({unit_name})")
    ax.set_ylabel("motor noise gain (x calibrated)")
    for i in range(len(gains)):
        for j in range(len(depths)):
            b, ba, lo, hi = best[i][j]
            fmt = (lambda v: f"a={v:g}") if not isinstance(b, str) else (lambda v: v)
            sig = "+" if lo > 0 else ("-" if hi < 0 else "")
            ax.text(j, i, f"best {fmt(b)}\n{fmt(ba)}: {G[i, j]:+.2f}s{sig}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, label="direct minus best assisted cost (s): > 0 assistance pays")
    ax.set_title(f"{doc['task']}: best setting; best assisted one and its paired gain\n"
                 f"(+/-: 95% CI above / below 0; {doc['n_trials']} trials per point)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", choices=("peg", "reach", "pointing"))
    ap.add_argument("--trials", type=int, default=48)
    ap.add_argument("--out", default="/tmp/jaxtele-assistance-map")
    ap.add_argument("--analyse", default=None, help="a finished sweep folder: redo the map from it, no trials")
    ap.add_argument("--depths", default=None, help="perception noise values (peg, reach: mm; pointing: cm), "
                    "comma-separated")
    ap.add_argument("--motor", default=None, help="motor-noise gain multiples, comma-separated")
    ap.add_argument("--chunk", type=int, default=2048)
    a = ap.parse_args()
    floats = lambda t: None if t is None else tuple(float(x) for x in t.split(","))  # noqa: E731
    command = "python experiments/assistance_map.py " + " ".join(sys.argv[1:])
    d = run(a.task, a.trials, a.out, floats(a.depths), floats(a.motor) or MOTOR_SCALE, a.chunk, command) \
        if a.analyse is None else analyse(a.task, Path(a.analyse))
    for r in d["rows"]:
        print(json.dumps(r))
