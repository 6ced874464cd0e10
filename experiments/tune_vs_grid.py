"""Gradient tuning against a 100-point grid sweep, on held-out trials.

    python experiments/tune_vs_grid.py [--tasks pointing,peg_in_hole] [--quick] [--fd-trials 64]
                                       [--out experiments/results]

For each task (its shipped config, kinematic physics):

1. grid: ``jaxtele.studies.sweep.run`` of the config's [sweep] (100 points, pointing: sigmoid_o x alpha_min
   10 x 10; peg-in-hole: 100 alphas) on n_trials training trials per point, hard cost
   (completion time, a failure counting as the timeout); its best point;
2. tune: ``jaxtele.studies.tune.run`` of the config's [tune] (Adam on the soft cost, fresh training
   trials each step), from the config's values;
3. held-out: the grid's best point, the tuned point and the initial point on the same n_test
   held-out trials (``jaxtele.studies.tune.HELD_OUT``..., never trained on), hard pipeline; mean cost with
   95 % CI and the paired difference tuned - grid with its 95 % CI;
4. gradient check: the chosen gradient path (kinematic physics, soft pipeline) at the initial
   point and at the grid's best point against central finite differences of the same soft cost with the full simulator
   (physics "mjx") on the same --fd-trials trials: sign and ratio per parameter.

Prints a markdown report and writes it with the figures to --out (default experiments/results).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxtele.engine import config, results
from jaxtele.engine import pipeline as PL
from jaxtele.studies import sweep, tune

FLAT = 1e-5  # |gradient| below which a parameter counts as having no effect at that point


def _paired_ci(a, b):
    d = np.asarray(b, np.float64) - np.asarray(a, np.float64)
    return results.mean_ci(d)


def grad_check(cfg, x0: dict, n_trials: int, eps: dict, print_fn=print):
    """Kinematic soft gradient vs central differences of the MJX soft cost, on the same trials."""
    soft = tune.soft_settings(cfg)
    keys = PL.trial_keys(cfg, 0, n_trials)
    x = {k: jnp.asarray(v) for k, v in x0.items()}
    kin = PL.build(cfg, physics="kinematic")
    g = jax.jit(jax.grad(lambda x: PL.cost(kin, x, keys, soft, path_weight=cfg.tune.path_weight)))(x)
    out = {}
    for physics in ("kinematic", "mjx"):
        pipe = PL.build(cfg, physics=physics)
        f = jax.jit(lambda x: PL.cost(pipe, x, keys, soft, path_weight=cfg.tune.path_weight))
        t0 = time.perf_counter()
        for k in x0:
            e = eps[k]
            hi = dict(x, **{k: x[k] + e})
            lo = dict(x, **{k: x[k] - e})
            fd = float((f(hi) - f(lo)) / (2 * e))
            out.setdefault(k, {})[f"fd_{physics}"] = fd
        print_fn(f"  finite differences with {physics} physics: {time.perf_counter() - t0:.0f} s")
    for k in x0:
        out[k]["grad_kinematic"] = float(g[k])
        fd = out[k]["fd_mjx"]
        out[k]["same_sign"] = bool(np.sign(fd) == np.sign(out[k]["grad_kinematic"]))
        out[k]["ratio_to_mjx_fd"] = out[k]["grad_kinematic"] / fd if fd != 0 else float("nan")
    return out


def run_task(name, out, quick, fd_trials, print_fn=print):
    cfg = config.load(name).replace(physics="kinematic")
    if quick:
        params = {k: {**v, "n": min(v["n"], 3)} for k, v in cfg.sweep.params.items()}
        cfg = cfg.replace(
            n_steps=100,
            **{
                "demos.n_demos": 10,
                "model.n_iter": 30,
                "sweep.n_trials": 4,
                "sweep.params": params,
                "tune.steps": 3,
                "tune.batch": 4,
                "tune.n_test": 16,
            },
        )
    t0 = time.perf_counter()
    grid = sweep.run(cfg, out=out, print_fn=print_fn)
    t_grid = time.perf_counter() - t0
    best = {k: grid["best"][k] for k in grid["params"]}
    print_fn(f"{name}: grid best {best} ({grid['evaluations']} evaluations, {t_grid:.0f} s)")
    t0 = time.perf_counter()
    tuned = tune.run(cfg, out=out, print_fn=print_fn)
    t_tune = time.perf_counter() - t0
    print_fn(f"{name}: tuned {tuned['tuned']} ({tuned['train_evaluations']} evaluations, {t_tune:.0f} s)")

    hard = PL.build(cfg)
    n_test = cfg.tune.n_test
    keys = PL.trial_keys(cfg, tune.HELD_OUT, n_test)
    held = {}
    for g, x in (("initial", tuned["initial"]), ("grid best", best), ("tuned", tuned["tuned"])):
        m = PL.evaluate(hard, x, keys, path_weight=cfg.tune.path_weight)
        held[g] = {k: np.asarray(v) for k, v in m.items()}
    diff = _paired_ci(held["grid best"]["cost"], held["tuned"]["cost"])
    names = list(grid["params"])
    eps = {k: 0.02 * (cfg.tune.params[k]["high"] - cfg.tune.params[k]["low"]) for k in names}
    gc = {
        g: grad_check(cfg, x, fd_trials if not quick else 4, eps, print_fn)
        for g, x in (("initial", tuned["initial"]), ("grid best", best))
    }
    return {
        "task": name,
        "params": names,
        "grid": {"best": best, "evaluations": grid["evaluations"], "seconds": t_grid, "n_trials": grid["n_trials"]},
        "tune": {
            "initial": tuned["initial"],
            "tuned": tuned["tuned"],
            "evaluations": tuned["train_evaluations"],
            "steps": tuned["steps_done"],
            "batch": cfg.tune.batch,
            "seconds": t_tune,
        },
        "held_out": {
            g: {
                "cost": results.mean_ci(m["cost"]),
                "success": results.wilson_ci(int(m["success"].sum()), m["success"].size),
            }
            for g, m in held.items()
        },
        "n_test": n_test,
        "tuned_minus_grid": diff,
        "grad_check": gc,
        "device": results.device_info(),
    }


def report(runs) -> str:
    lines = [
        "Written by `python experiments/tune_vs_grid.py` (each task's device: tune_vs_grid.json); set-up, machine",
        "and date of the published run: docs/sweeps_tuning.md.",
        "",
        "| task | method | parameters | training trial evaluations | held-out cost (s) [95% CI] | held-out success |",
        "| --- | --- | --- | ---: | ---: | ---: |",
    ]
    for r in runs:
        for g in ("initial", "grid best", "tuned"):
            x = (
                r["tune"]["initial"]
                if g == "initial"
                else r["grid"]["best"]
                if g == "grid best"
                else r["tune"]["tuned"]
            )
            ev = {
                "initial": "-",
                "grid best": f"{r['grid']['evaluations']:,}",
                "tuned": f"{r['tune']['evaluations']:,} ({r['tune']['steps']} steps x {r['tune']['batch']}, gradients)",
            }[g]
            c, s = r["held_out"][g]["cost"], r["held_out"][g]["success"]
            ps = ", ".join(f"{k.split('.')[-1]}={v:.3g}" for k, v in x.items())
            lines.append(
                f"| {r['task']} | {g} | {ps} | {ev} | {c['mean']:.3f} [{c['ci_low']:.3f}, {c['ci_high']:.3f}] | "
                f"{100 * s['mean']:.1f}% |"
            )
    lines += ["", "| task | tuned - grid best, paired (s) [95% CI] | held-out trials |", "| --- | ---: | ---: |"]
    for r in runs:
        d = r["tuned_minus_grid"]
        lines.append(f"| {r['task']} | {d['mean']:+.3f} [{d['ci_low']:+.3f}, {d['ci_high']:+.3f}] | {r['n_test']} |")
    lines += [
        "",
        "| task | at | parameter | kinematic soft gradient (tuning) | FD, kinematic | FD, MJX | same sign as MJX FD | ratio |",
        "| --- | --- | --- | ---: | ---: | ---: | :---: | ---: |",
    ]
    for r in runs:
        for at, gc in r["grad_check"].items():
            for k, v in gc.items():
                flat = abs(v["fd_mjx"]) < FLAT and abs(v["grad_kinematic"]) < FLAT
                sign = "flat (both ~0)" if flat else ("yes" if v["same_sign"] else "no")
                ratio = "" if flat else f"{v['ratio_to_mjx_fd']:.2f}"
                lines.append(
                    f"| {r['task']} | {at} | {k} | {v['grad_kinematic']:.4g} | {v['fd_kinematic']:.4g} | "
                    f"{v['fd_mjx']:.4g} | {sign} | {ratio} |"
                )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="pointing,peg_in_hole")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--fd-trials", type=int, default=64)
    ap.add_argument("--out", default=str(Path(__file__).with_name("results")))
    a = ap.parse_args(argv)
    runs = []
    for name in a.tasks.split(","):
        runs.append(run_task(name, a.out, a.quick, a.fd_trials))
        text = report(runs)
        print(text, flush=True)
        Path(a.out).mkdir(parents=True, exist_ok=True)
        (Path(a.out) / "tune_vs_grid.json").write_text(json.dumps(results.to_json(runs), indent=1))
        (Path(a.out) / "tune_vs_grid.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
