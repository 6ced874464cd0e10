"""The Fig. 7 (peg-in-hole, paper 000) and Table I / Fig. 4 (pointing, paper 001) analogues re-run
with the calibrated realistic operators (experiments/realistic_operators.py), kinematic physics
(MJX on this 2-core CPU is too slow for 1,000 trials per group).

    python experiments/realistic_operator_runs.py peg --trials 1000 --out experiments/results/realistic_operator
    python experiments/realistic_operator_runs.py pointing --trials 1000 --out experiments/results/realistic_operator

Each writes the recipe's run folder (results.json, trials.csv, figures) under ``--out`` and prints
the summary rows used in experiments/results/realistic_operator_runs.md. ``--adaptation-rate R``
turns the operator's adaptation to the assistance on (``operator.adaptation_rate``). For peg-in-hole
it also prints the assistance target's lateral error over the same trials (quantiles beside the
radial clearance, ``jaxtele.recipes.peg_in_hole.assist_target_error``), the insertion phase per
alpha split by that trial's target error (lateral inside / beyond the clearance, bins of the total
error), and with ``--target-figure PATH`` draws the error's histogram beside the clearance;
``--from-run FOLDER`` prints only these rows for a run already made (the same trials and seed);
``--set KEY=VALUE`` (repeatable) overrides the peg-in-hole config (e.g. ``task.left_jitter=0.005``).
"""

from __future__ import annotations

import argparse
import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

import realistic_operators
from jaxtele import recipes
from jaxtele.engine import config, pipeline, report, results
from jaxtele.methods import arbitration
from jaxtele.methods.predictors import Belief, confidence
from jaxtele.recipes import peg_in_hole as PEG

QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99)


TOTAL_BINS_MM = (0.0, 2.0, 4.0, 8.0, np.inf)


def target_error_rows(cfg, n, run_folder, figure=None):
    """The assistance target's error over trials 0 .. n-1 of ``cfg`` beside the radial clearance,
    and the insertion phase of each alpha group of the run in ``run_folder`` split by the trial's
    target error: lateral inside / beyond the clearance, and the total error in ``TOTAL_BINS_MM``.
    Returns the dict printed."""
    loop = pipeline.build(cfg)  # cached: the run's fitted loop
    err = PEG.assist_target_error(loop, pipeline.trial_keys(cfg, 0, n))
    lateral, total = err["lateral"], err["total"]
    clearance = PEG.radial_clearance()
    inside = lateral <= clearance
    out = {
        "radial_clearance": clearance,
        "n": int(lateral.size),
        "beyond_clearance": float(np.mean(~inside)),
        "lateral_quantiles_mm": {f"{q:g}": 1e3 * float(np.quantile(lateral, q)) for q in QUANTILES},
        "total_quantiles_mm": {f"{q:g}": 1e3 * float(np.quantile(total, q)) for q in QUANTILES},
        "lateral_mean_mm": 1e3 * float(lateral.mean()),
        "by_group": {},
    }
    masks = {"lateral_inside": inside, "lateral_beyond": ~inside}
    for lo, hi in itertools.pairwise(TOTAL_BINS_MM):
        masks[f"total_{lo:g}-{hi:g}mm"] = (1e3 * total >= lo) & (1e3 * total < hi)
    t = results.load(run_folder).trials
    for g in dict.fromkeys(t["group"]):
        sel = t["group"] == g
        idx = t["trial"][sel].astype(np.int64)
        phase, done = t["phase_insertion"][sel], t["phase_insertion_complete"][sel] > 0.5
        row = {}
        for name, mask in masks.items():
            mask = mask[idx]
            ok = phase[mask & done]
            row[name] = {
                "n": int(mask.sum()),
                "inserted": float(done[mask].mean()) if mask.any() else None,
                "phase_median": float(np.median(ok)) if ok.size else None,
                "phase_mean": float(ok.mean()) if ok.size else None,
            }
        out["by_group"][g] = row
    if figure:
        plt = report.pyplot()
        fig, ax = plt.subplots(figsize=(5.5, 3.4))
        ax.hist(1e3 * lateral, bins=60, color="0.5")
        ax.axvline(1e3 * clearance, color="C3", lw=2, label=f"radial clearance {1e3 * clearance:g} mm")
        ax.axvline(1e3 * np.median(lateral), color="C0", ls="--", label=f"median {1e3 * np.median(lateral):.2f} mm")
        ax.set_xlabel("assistance target's lateral error at the goal (mm)")
        ax.set_ylabel(f"trials (of {lateral.size})")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(figure, dpi=110)
        plt.close(fig)
    return out


def peg_cfg(adaptation_rate=0.0, sets=()):
    """The realistic operator's peg-in-hole config with ``--set KEY=VALUE`` overrides ``sets``
    (``jaxtele.engine.config.apply_sets``, e.g. ``task.left_jitter=0.005``) applied last."""
    cfg = realistic_operators.peg_config(**{"operator.adaptation_rate": adaptation_rate}).replace(
        name="peg_in_hole_realistic" + ("_adapting" if adaptation_rate > 0 else "")
    )
    return config.apply_sets(cfg, sets)


def peg(n, out, adaptation_rate=0.0, target_figure=None, sets=()):
    cfg = peg_cfg(adaptation_rate, sets)
    res = recipes.run(cfg, n_trials=n, seed=0, out=out, progress=True)
    rows = []
    for g, box in res["curves"]["insertion_phase"].items():
        box = np.asarray(box)
        s = res["metrics"][g]
        ci = results.mean_ci(box) if box.size else None
        # variance CI: chi-square interval for the variance of the inserted trials
        v = float(np.var(box, ddof=1)) if box.size > 1 else float("nan")
        k = box.size - 1
        v_ci = (k * v / stats.chi2.ppf(0.975, k), k * v / stats.chi2.ppf(0.025, k)) if k > 0 else (np.nan, np.nan)
        rows.append(
            {
                "group": g,
                "inserted": s["success"]["mean"],
                "inserted_ci": [s["success"]["ci_low"], s["success"]["ci_high"]],
                "phase_mean": None if ci is None else ci["mean"],
                "phase_ci": None if ci is None else [ci["ci_low"], ci["ci_high"]],
                "phase_median": float(np.median(box)) if box.size else None,
                "phase_std": float(np.sqrt(v)),
                "phase_var": v,
                "phase_var_ci": list(v_ci),
                "completion_time": s["completion_time"]["mean"],
                "completion_ci": [s["completion_time"]["ci_low"], s["completion_time"]["ci_high"]],
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    print(json.dumps(res["setup"]), flush=True)
    print(json.dumps({"target_error": target_error_rows(cfg, n, res["out"], target_figure)}), flush=True)
    print("wall", res["wall_seconds"])
    return rows


def fig4_alpha_curves(cfg, path, n_goals=10):
    """Paper 001 Fig. 4 analogue: alpha' (the paper's operator weight, 1 - our alpha) against the
    intent I for no assist / sigmoid / step with the config's parameters, through the library's
    arbiter (``arbitration.intent_arbitration``) with the 0.6 m gate open. Returns {method: (I, alpha')}."""
    a = cfg.arbiter
    intents = np.linspace(1.0 / n_goals, 1.0, 181)

    def alpha(method, i):
        rest = (1.0 - i) / (n_goals - 1)
        probs = jnp.full((n_goals,), rest).at[0].set(i)
        arb = arbitration.intent_arbitration(
            method, a.sigmoid_a, a.sigmoid_o, a.step_threshold, a.step_c, a.alpha_min, gate_distance=a.gate_distance
        )
        st = arb.init(jnp.zeros(3))._replace(travelled=jnp.asarray(10.0 * a.gate_distance), started=jnp.array(True))
        _, _, al = arb.update(
            st, Belief(probs, confidence(probs)), jnp.zeros(3), jnp.zeros((n_goals, 3)), position=jnp.zeros(3)
        )
        return al

    curves = {}
    f = jax.jit(jax.vmap(alpha, (None, 0)))
    for m, name in enumerate(arbitration.INTENT_METHODS):
        curves[name] = (intents, 1.0 - np.asarray(f(m, jnp.asarray(intents))))
    plt = report.pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, (i, ap) in curves.items():
        ax.plot(i, ap, label=name, lw=2)
    ax.set_xlabel("I (probability of the most likely goal)")
    ax.set_ylabel("alpha' (operator weight, eq 12)")
    ax.set_ylim(0, 1.05)
    ax.set_title(
        f"Fig. 4 analogue: a={a.sigmoid_a:g}, o={a.sigmoid_o:g}, I_thr={a.step_threshold:g}, "
        f"c={a.step_c:g}, alpha_min={a.alpha_min:g}",
        fontsize=8,
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return curves


def pointing(n, out, adaptation_rate=0.0):
    cfg = realistic_operators.pointing_config(**{"operator.adaptation_rate": adaptation_rate}).replace(
        name="pointing_realistic"
    )
    fig4_alpha_curves(cfg, "experiments/figures/pointing_fig4_alpha_selection.png")
    res = recipes.run(cfg, n_trials=n, seed=0, out=out, progress=True)
    print(res["table"])
    print(res["table_i"])
    for t in res["tests"]:
        print(json.dumps(t), flush=True)
    print("wall", res["wall_seconds"])
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", choices=("peg", "pointing"))
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--out", default="experiments/results/realistic_operator")
    ap.add_argument("--adaptation-rate", type=float, default=0.0, help="operator.adaptation_rate, 1/s (0: off)")
    ap.add_argument("--target-figure", default=None, help="peg: the target error's histogram (PNG) here")
    ap.add_argument("--from-run", default=None, help="peg: only the target error rows, for this run folder")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="peg: KEY=VALUE config override")
    a = ap.parse_args()
    if a.task == "peg" and a.from_run:
        print(
            json.dumps(
                {
                    "target_error": target_error_rows(
                        peg_cfg(a.adaptation_rate, a.sets), a.trials, a.from_run, a.target_figure
                    )
                }
            ),
            flush=True,
        )
    elif a.task == "peg":
        peg(a.trials, a.out, a.adaptation_rate, a.target_figure, a.sets)
    else:
        pointing(a.trials, a.out, a.adaptation_rate)
