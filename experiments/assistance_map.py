"""When does assistance pay? The best assistance setting and its gain over direct control against
operator skill, for each of the six experiments, with the sweep engine (``jaxtele.studies.sweep``: one
compilation, the same trials at every point).

Per experiment a grid of two skill axes x its assistance settings; at every skill cell the cost of
every setting on the same trials, the best setting, and the paired gain of the best assisted one
over direct control with its 95 % CI (``gains``: every assisted setting's; each setting's success).

- peg, reach, pointing: perception noise along the view (``operator.perception_noise_depth``, the
  noisy axis) x signal-dependent motor noise (``operator.motor_noise_gain``, as multiples of the
  calibrated value), around the calibrated realistic operator of experiments/realistic_operators.py;
  cost: completion time, a failure counting as the timeout. Peg and reach: alpha in {0, ..., 0.7}
  (reach: eq 29's alpha above the config's confidence threshold); pointing: none / sigmoid / step
  (``sigmoid_vs_step``: their paired difference).
- collimator (configs/collimator.toml, location P1): the per-look tilt error of the cap
  (``task.tilt_std``) x the position's perception noise along the view; MAN / HSC / SSC; cost:
  completion time (an unfinished trial counts its 30 s).
- handrail (configs/handrail.toml): the round-trip delay x the aiming error per movement
  (``operator.bias_std``); bump-and-wait teleoperation (alpha 0) against the classifier's autonomous
  completion (alpha 1); cost: completion time (a trial that never grasps counts its horizon).
- ear (configs/ear.toml): the controller's speed x its jitter (``closed_loop.hand_speed``,
  ``closed_loop.tremor``); the menu against accepting SAP's or R+NN's top recommendation
  (``sap_vs_rnn``: their paired difference); cost: completion time.

    python experiments/assistance_map.py peg --trials 64
    python experiments/assistance_map.py reach --trials 64
    python experiments/assistance_map.py pointing --trials 256 --depths 1,4,12 --motor 1,4 --chunk 216
    python experiments/assistance_map.py collimator --trials 256 --chunk 256

Figures: experiments/figures/assistance_map_<task>.png; JSON: experiments/results/assistance_map_<task>.json.
Kinematic physics on a CPU.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

import realistic_operators
from jaxtele.engine import config, report, results
from jaxtele.studies import sweep

HERE = Path(__file__).resolve().parent
DEPTH_MM = (0.5, 1.0, 2.0, 4.0, 8.0)
MOTOR_SCALE = (0.5, 1.0, 2.0, 4.0)
PEG_ALPHAS = (0.0, 0.1, 0.2, 0.3, 0.5, 0.7)
POINTING_DEPTH_CM = (1.0, 3.0, 6.0, 12.0)
REACH_DEPTH_MM = (2.0, 5.0, 10.0, 20.0, 40.0)  # success radius 30 mm: the headset's 2 mm up to its size
COLLIMATOR_TILT_DEG = (0.86, 1.72, 3.44)  # per-look tilt error: half, once, twice the config's 0.03 rad
COLLIMATOR_DEPTH_MM = (3.0, 6.0, 12.0)  # position error along the view: half to twice the config's
HANDRAIL_DELAY_S = (2.0, 5.0, 10.0)  # paper 003's delays
HANDRAIL_BIAS_MM = (5.0, 10.0, 20.0)  # aiming error per bump: half to twice the operator's default
EAR_HAND_SPEED = (0.125, 0.25, 0.5)  # m/s: half to twice the config's controller speed
EAR_TREMOR_MM = (2.0, 4.0, 8.0)  # controller jitter: half to twice the config's


class Axis(NamedTuple):
    """A skill axis of a map: the traced parameter, its values, the factor and label of the figure."""

    name: str
    values: tuple
    scale: float
    label: str


def reach_config():
    """configs/reach.toml with the realistic VR-headset operator (kinematic physics)."""
    return config.load("reach").replace(physics="kinematic", **realistic_operators.operator_overrides("reach"))


def _motor_axis(cfg, motor):
    gain = cfg.operator.motor_noise_gain
    return Axis(
        "operator.motor_noise_gain", tuple(s * gain for s in motor), 1.0 / gain, "motor noise gain (x calibrated)"
    )


# the figure's units: (the traced parameter's value of one unit, the figure's factor back)
UNITS = {
    "mm": (lambda v: 1e-3 * v, 1e3),
    "cm": (lambda v: 1e-2 * v, 1e2),
    "deg": (lambda v: float(np.radians(v)), float(np.degrees(1.0))),
    "s": (lambda v: v, 1.0),
    "m/s": (lambda v: v, 1.0),
}


class Setup(NamedTuple):
    """A task's map: its config, the assistance setting compared with its values (the first: without
    assistance), the x and y axes as (traced parameter, default values in the figure's units, unit,
    label) (y None: the motor noise gain, x calibrated) and the cost metric."""

    config: object
    compared: tuple
    x: tuple
    y: tuple | None
    metric: str


def _along_the_view(values, unit="mm"):
    return ("operator.perception_noise_depth", values, unit, "perception noise along the view")


def _loaded(name):
    return lambda: config.load(name)


SETUPS = {
    "peg": Setup(
        realistic_operators.peg_config, ("arbiter.alpha", PEG_ALPHAS), _along_the_view(DEPTH_MM), None, "cost"
    ),
    "reach": Setup(reach_config, ("arbiter.alpha", PEG_ALPHAS), _along_the_view(REACH_DEPTH_MM), None, "cost"),
    # the facing operator sees 2 m away: cm
    "pointing": Setup(
        realistic_operators.pointing_config,
        ("arbiter.method", ("none", "sigmoid", "step")),
        _along_the_view(POINTING_DEPTH_CM, "cm"),
        None,
        "cost",
    ),
    # the orientation is what the assistance acts on: its per-look error x the position's along the view
    "collimator": Setup(
        _loaded("collimator"),
        ("arbiter.method", ("man", "hsc", "ssc")),
        ("task.tilt_std", COLLIMATOR_TILT_DEG, "deg", "per-look tilt error of the cap"),
        _along_the_view(COLLIMATOR_DEPTH_MM),
        "completion_time",
    ),
    # the delay of paper 003 x the operator's aiming error per bump; autonomous completion once classified
    "handrail": Setup(
        _loaded("handrail"),
        ("arbiter.alpha", (0.0, 1.0)),
        ("operator.delay", HANDRAIL_DELAY_S, "s", "round-trip delay"),
        ("operator.bias_std", HANDRAIL_BIAS_MM, "mm", "aiming error per movement"),
        "completion_time",
    ),
    # the hand on the controller: its speed x its jitter; the menu against accepting a recommendation
    "ear": Setup(
        _loaded("ear"),
        ("closed_loop.operator", ("menu", "accept_sap", "accept_rnn")),
        ("closed_loop.hand_speed", EAR_HAND_SPEED, "m/s", "controller speed"),
        ("closed_loop.tremor", EAR_TREMOR_MM, "mm", "controller jitter per axis"),
        "completion_time",
    ),
}

TASKS = tuple(SETUPS)


def _axis(row, values):
    """The Axis of a set-up's row with ``values`` (the figure's units; None: the row's defaults)."""
    name, default, unit, label = row
    to_value, scale = UNITS[unit]
    return Axis(name, tuple(to_value(v) for v in (values or default)), scale, f"{label} ({unit})")


def _setup(task, n, depths=None, motor=None, chunk=2048, overrides=None):
    """(config of the grid sweep, (direct setting's name, value), (x axis, y axis), the cost metric).
    depths / motor: the first / second axis's values in the figure's units (None: the task's own);
    overrides: config keys set on the task's config (e.g. a smaller fit)."""
    if task not in TASKS:
        raise ValueError(f"task: expected one of {TASKS}, got {task!r}")
    setup = SETUPS[task]
    cfg = setup.config().replace(name=f"assistance_map_{task}")
    setting, values = setup.compared
    settings = {setting: {"values": list(values)}}
    direct = (setting, values[0])
    x = _axis(setup.x, depths)
    y = _motor_axis(cfg, motor or MOTOR_SCALE) if setup.y is None else _axis(setup.y, motor)
    metric = setup.metric
    params = {x.name: {"values": list(x.values)}, y.name: {"values": list(y.values)}, **settings}
    cfg = cfg.replace(
        **(overrides or {}),
        **{
            "sweep.params": params,
            "sweep.n_trials": n,
            "sweep.mode": "grid",
            "sweep.metric": metric,
            "sweep.chunk": chunk,
        },
    )
    return cfg, direct, (x, y), metric


def _trial_columns(folder: Path, P: int, N: int, columns) -> dict:
    """{column: (P, N)} of a sweep folder's trials.csv."""
    out = {c: np.full((P, N), np.nan) for c in columns}
    with open(folder / "trials.csv") as fh:
        for row in csv.DictReader(fh):
            for c in columns:
                out[c][int(row["point"]), int(row["trial"])] = float(row[c])
    return out


def run(task, n, out, depths=None, motor=None, chunk=2048, overrides=None, progress=True, **written):
    """The map of a task: its grid sweep (``_setup``'s arguments) into ``out``, then ``analyse``
    (written: its command, results_dir and figures_dir)."""
    cfg = _setup(task, n, depths, motor, chunk, overrides)[0]
    t0 = time.perf_counter()
    res = sweep.run(cfg, out=out, progress=progress, print_fn=print if progress else None)
    return analyse(task, Path(res["out"]), time.perf_counter() - t0, **written)


def _paired(a, b):
    """mean [95 % CI] of a - b (paired over the same trials)."""
    ci = results.mean_ci(a - b)
    return [ci["mean"], ci["ci_low"], ci["ci_high"]]


def analyse(task, folder: Path, wall=None, command=None, results_dir=None, figures_dir=None):
    """The map from a finished sweep folder (results.json, trials.csv): per skill cell, the best
    setting, and the best ASSISTED setting with its paired gain over direct control (cost of direct
    minus cost of that setting on the same trials, mean and 95 % CI; negative: assistance costs).
    Writes assistance_map_<task>.json into results_dir and its figure into figures_dir (default:
    experiments/results and experiments/figures)."""
    res = json.loads((folder / "results.json").read_text())
    n, P = res["n_trials"], res["n_points"]
    pts = res["points"]
    names = list(res["params"])
    x_name, y_name, setting_name = names
    _, (dname, dval), axes, metric = _setup(task, n)
    if (axes[0].name, axes[1].name) != (x_name, y_name):
        raise ValueError(
            f"folder: its sweep varies {x_name}, {y_name}; the {task} map's axes are {axes[0].name}, {axes[1].name}"
        )
    cols = _trial_columns(folder, P, n, (metric, "success"))
    cost, success = cols[metric], cols["success"]
    cells = {}
    for p in range(P):
        cells.setdefault((pts[x_name][p], pts[y_name][p]), {})[pts[setting_name][p]] = p
    rows = []
    for (xv, yv), members in cells.items():
        means = {s: float(np.mean(cost[p])) for s, p in members.items()}
        best = min(means, key=means.get)
        assisted = {s: m for s, m in means.items() if s != dval}
        best_a = min(assisted, key=assisted.get)
        ci = results.mean_ci(cost[members[dval]] - cost[members[best_a]])
        ok = {s: float(np.mean(success[p] > 0.5)) for s, p in members.items()}
        row = {
            "x": xv,
            "y": yv,
            "best": best,
            "costs": means,
            "best_assisted": best_a,
            "gain": ci["mean"],
            "gain_ci": [ci["ci_low"], ci["ci_high"]],
            "direct_cost": means[dval],
            "direct_success": ok[dval],
            "success": ok,
            "gains": {s: _paired(cost[members[dval]], cost[p]) for s, p in members.items() if s != dval},
        }
        if {"sigmoid", "step"} <= set(members):
            row["sigmoid_vs_step"] = _paired(cost[members["step"]], cost[members["sigmoid"]])  # > 0: sigmoid faster
        if {"accept_sap", "accept_rnn"} <= set(members):
            row["sap_vs_rnn"] = _paired(cost[members["accept_rnn"]], cost[members["accept_sap"]])  # > 0: SAP faster
        rows.append(row)
    doc = {
        "task": task,
        "n_trials": n,
        "points": P,
        "wall_seconds": wall if wall is not None else res["wall_seconds"],
        "x_axis": axes[0]._asdict(),
        "y_axis": axes[1]._asdict(),
        "metric": metric,
        "direct": [dname, dval],
        "settings": setting_name,
        "rows": rows,
        "device": res["device"],
        "created": res["created"],
        "provenance": res.get("provenance"),
        "command": command or f"python experiments/assistance_map.py {task} --trials {n}",
    }
    Path(results_dir or HERE / "results").mkdir(parents=True, exist_ok=True)
    (Path(results_dir or HERE / "results") / f"assistance_map_{task}.json").write_text(
        json.dumps(doc, indent=1, default=float)
    )
    figure(doc, Path(figures_dir or HERE / "figures") / f"assistance_map_{task}.png")
    return doc


def figure(doc, path):
    plt = report.pyplot()
    rows = doc["rows"]
    xa, ya = doc["x_axis"], doc["y_axis"]
    xs = sorted({r["x"] for r in rows})
    ys = sorted({r["y"] for r in rows})
    G = np.full((len(ys), len(xs)), np.nan)
    best = [[None] * len(xs) for _ in ys]
    for r in rows:
        i, j = ys.index(r["y"]), xs.index(r["x"])
        G[i, j] = r["gain"]
        lo, hi = r["gain_ci"]
        best[i][j] = (r["best"], r["best_assisted"], lo, hi)
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    lim = np.nanmax(np.abs(G)) or 1.0
    im = ax.imshow(G, origin="lower", cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto")
    ax.set_xticks(range(len(xs)), [f"{xa['scale'] * v:.3g}" for v in xs])
    ax.set_yticks(range(len(ys)), [f"{ya['scale'] * v:.3g}" for v in ys])
    ax.set_xlabel(xa["label"])
    ax.set_ylabel(ya["label"])
    for i in range(len(ys)):
        for j in range(len(xs)):
            b, ba, lo, hi = best[i][j]
            fmt = (lambda v: f"a={v:g}") if not isinstance(b, str) else (lambda v: v)
            sig = "+" if lo > 0 else ("-" if hi < 0 else "")
            ax.text(j, i, f"best {fmt(b)}\n{fmt(ba)}: {G[i, j]:+.2f}s{sig}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, label="direct minus best assisted cost (s): > 0 assistance pays")
    ax.set_title(
        f"{doc['task']}: best setting; best assisted one and its paired gain\n"
        f"(+/-: 95% CI above / below 0; {doc['n_trials']} trials per point)",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", choices=TASKS)
    ap.add_argument("--trials", type=int, default=48)
    ap.add_argument("--out", default="/tmp/jaxtele-assistance-map")
    ap.add_argument("--analyse", default=None, help="a finished sweep folder: redo the map from it, no trials")
    ap.add_argument(
        "--depths",
        default=None,
        help="the first axis's values, comma-separated (peg, reach: perception "
        "along the view in mm; pointing: in cm; collimator: tilt error in deg; handrail: delay in s; "
        "ear: controller speed in m/s)",
    )
    ap.add_argument(
        "--motor",
        default=None,
        help="the second axis's values, comma-separated (peg, reach, pointing: "
        "motor-noise gain multiples; collimator: perception along the view in mm; handrail: aiming "
        "error in mm; ear: controller jitter in mm)",
    )
    ap.add_argument("--chunk", type=int, default=2048)
    a = ap.parse_args()
    floats = lambda t: None if t is None else tuple(float(x) for x in t.split(","))
    command = "python experiments/assistance_map.py " + " ".join(sys.argv[1:])
    d = (
        run(a.task, a.trials, a.out, floats(a.depths), floats(a.motor), a.chunk, command=command)
        if a.analyse is None
        else analyse(a.task, Path(a.analyse))
    )
    for r in d["rows"]:
        print(json.dumps(r))
