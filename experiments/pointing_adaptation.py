"""Paper 001's Table I (pointing: no assist / step / sigmoid) with the realistic operator, with and
without its adaptation to the assistance (``jaxtele.sim.operators`` model item 10), and the arms
that isolate why the assistance loses.

One compiled loop (paper 001's setup with the calibrated skeleton residual,
experiments/realistic_operators.py ``pointing_config``): the arbiter's method and the operator's
``adaptation_rate`` are traced values, so the six groups (3 methods x adaptation off / on) run
the same trials (seed 0, trials 0 .. N-1). Reported per group: the recipe's metrics, hold breaks
(``jaxtele.recipes.pointing.hold_breaks``) and the time assisted toward a wrong / the right goal;
Table I's paired one-sided t-tests per adaptation setting; adaptation on against off per method
(paired, two-sided).

    python experiments/pointing_adaptation.py --trials 1000 --out experiments/results/pointing_adaptation.json
    python experiments/pointing_adaptation.py --render experiments/results/pointing_adaptation.json

``--arms mechanism`` runs the diagnostic arms instead (``arms``): the oracle predictor whose belief
is one-hot on the true goal, and the inverse LQR fed the operator's own commanded path, paired
with paper 001's predictor on the same trials (experiments/results/pointing_mechanism.md);
``--arms unbiased`` Table I with the skeleton's per-trial bias at 0.

Kinematic physics (MJX on this 2-core CPU is too slow for 1,000 trials per group). The JSON is
rewritten after every group, so a cut-off run keeps the groups it finished.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import realistic_operators
from jaxtele import recipes
from jaxtele.engine import pipeline, report, results
from jaxtele.recipes import pointing
from jaxtele.sim import trial

TABLE_I = (("no_assist", "sigmoid"), ("no_assist", "step"), ("step", "sigmoid"))
PAPER_TABLE_I = {
    ("no_assist", "sigmoid"): (2.1, 2.8e-6, 0.47, 2.2e-5),
    ("no_assist", "step"): (1.3, 5.8e-5, 0.29, 4.9e-5),
    ("step", "sigmoid"): (0.8, 1.3e-2, 0.18, 5.7e-5),
}
"""Paper 001 Table I: (time improvement s, p, distance improvement m, p), one-sided paired tests."""
METRICS = (
    "success",
    "completion_time",
    "path_length",
    "mean_alpha",
    "final_correct",
    "hold_broken",
    "hold_breaks",
    "assisted_wrong_s",
    "assisted_right_s",
)
EFFECTS = ("completion_time", "path_length", "success", "assisted_wrong_s")
"""The metrics of each arm against the baseline arm (paired, two-sided)."""


def assisted_time(rec, k_end, dt):
    """Seconds per trial assisted (alpha > 0) toward a wrong goal and toward the intended one, up to
    the last valid step: rec a TrialRecord chunk (alpha (N, T), probs (N, T, G), true_goal (N, T)),
    k_end (N,), dt s. Returns ((N,), (N,))."""
    alpha, probs, tg = np.asarray(rec.alpha), np.asarray(rec.probs), np.asarray(rec.true_goal)
    valid = np.arange(alpha.shape[1])[None, :] <= np.asarray(k_end)[:, None]
    on = (alpha > 0) & valid
    wrong = np.argmax(probs, axis=-1) != tg
    return (on & wrong).sum(axis=1) * dt, (on & ~wrong).sum(axis=1) * dt


WHICH = ("adaptation", "mechanism", "unbiased")
METHODS = tuple(pointing.GROUPS)[:3]  # no_assist, sigmoid, step: Table I's groups
ASSISTED = METHODS[1:]


def arms(which, rate):
    """The arms of a run: ((name, overrides {name: value}, methods), ...), the first the baseline
    that the others are paired against. "adaptation": the operator's adaptation off / on (rate
    1/s). "mechanism" (adaptation off): paper 001's predictor; the oracle whose belief is one-hot
    on the true goal (``[predictor] method = "true_goal"``); the inverse LQR fed the operator's
    own commanded path (``[predictor] observe_operator = 1``). No assist is the same program in
    every arm of "mechanism" (alpha = 0 whatever the belief), so only the assisted methods run
    again. "unbiased" (adaptation off): Table I with the skeleton's per-trial joint bias at 0 (its
    AR(1) noise is already 0 in this set-up), a diagnostic of how much of the predictor's error the
    calibrated bias carries; the operator changes too, so it is paired within itself only."""
    if which == "adaptation":
        return (
            ("off", {"operator.adaptation_rate": 0.0}, METHODS),
            ("on", {"operator.adaptation_rate": rate}, METHODS),
        )
    if which == "mechanism":
        off = {"operator.adaptation_rate": 0.0}
        return (
            ("paper", off, METHODS),
            ("oracle", {**off, "predictor.method": "true_goal"}, ASSISTED),
            ("feedback", {**off, "predictor.observe_operator": 1.0}, ASSISTED),
        )
    if which == "unbiased":
        return (("unbiased", {"operator.adaptation_rate": 0.0, "task.skeleton_bias_var": 0.0}, METHODS),)
    raise ValueError(f"which: expected one of {WHICH}, got {which!r}")


def group_of(groups, method, arm, baseline):
    """The name of ``method``'s group in ``arm``, or the baseline arm's where the arm did not run it."""
    g = f"{method}/{arm}"
    return g if g in groups else f"{method}/{baseline}"


def run(n, rate, out=None, which="adaptation"):
    cfg = realistic_operators.pointing_config().replace(name=f"pointing_{which}")
    loop = pipeline.build(cfg)
    keys = pipeline.trial_keys(cfg, 0, n)
    cats = recipes.get("pointing").categorical
    dt = loop.control.dt
    plan = arms(which, rate)
    baseline = plan[0][0]

    def reduce(rec, samples, m):
        k_end = report.k_end(m, dt, loop.n_steps)
        wrong, right = assisted_time(rec, k_end, dt)
        return pointing.hold_breaks(rec.conditions["within"], k_end), wrong, right

    res = {
        "n_trials": n,
        "seed": cfg.seed,
        "which": which,
        "arms": [{"name": a, "overrides": o, "methods": list(ms)} for a, o, ms in plan],
        "operator": {k: float(loop.base[k]) for k in loop.base if k.startswith("operator.adaptation")},
        "skeleton": {k: float(loop.base[k]) for k in loop.base if k.startswith("task.skeleton")},
        "provenance": results.provenance(),
        "groups": {},
        "table_i": {},
        "effects": {},
    }
    trials = {}
    for arm, overrides, methods in plan:
        for g in methods:
            t0 = time.perf_counter()
            name = f"{g}/{arm}"
            vals = pipeline.encode(cats, {**pointing.GROUPS[g], **overrides})
            m, (breaks, wrong, right) = trial.run(
                loop, vals, keys, batch_size=cfg.batch_size, reduce=reduce, progress=name
            )
            trials[name] = {
                **m,
                "hold_breaks": breaks.astype(np.float64),
                "hold_broken": breaks > 0,
                "assisted_wrong_s": wrong,
                "assisted_right_s": right,
            }
            s = results.summarize({k: trials[name][k] for k in METRICS})
            res["groups"][name] = {k: {"mean": s[k]["mean"], "ci": [s[k]["ci_low"], s[k]["ci_high"]]} for k in METRICS}
            res["groups"][name]["seconds"] = time.perf_counter() - t0
            print(json.dumps({"group": name, **res["groups"][name]}), flush=True)
            for a, b in TABLE_I:
                ga, gb = (group_of(trials, x, arm, baseline) for x in (a, b))
                if ga in trials and gb in trials:
                    for metric in ("completion_time", "path_length"):
                        res["table_i"][f"{a}->{b}/{metric}/{arm}"] = results.paired_ttest(
                            trials[ga][metric],
                            trials[gb][metric],
                            "greater",
                            name=f"{a} -> {b}",
                            metric=metric,
                            labels=(a, b),
                        )
            if arm != baseline:
                for metric in EFFECTS:
                    res["effects"][f"{g}/{metric}/{arm}"] = results.paired_ttest(
                        np.asarray(trials[name][metric], np.float64),
                        np.asarray(trials[f"{g}/{baseline}"][metric], np.float64),
                        "two-sided",
                        name=f"{g}: {arm} - {baseline}",
                        metric=metric,
                        labels=(arm, baseline),
                    )
            if out:
                with open(out, "w") as fh:
                    json.dump(res, fh, indent=1)
    return res


LABELS = {
    "success": ("success", ""),
    "completion_time": ("completion time", "s"),
    "path_length": ("distance travelled", "m"),
    "mean_alpha": ("mean alpha (ours)", ""),
    "final_correct": ("final prediction correct", ""),
    "hold_broken": ("hold broken", ""),
    "hold_breaks": ("hold breaks", "per trial"),
    "assisted_wrong_s": ("assisted toward a wrong goal", "s"),
    "assisted_right_s": ("assisted toward the intended goal", "s"),
}


def _cell(v, pct=False):
    if pct:
        return f"{100 * v['mean']:.1f}% [{100 * v['ci'][0]:.1f}, {100 * v['ci'][1]:.1f}]"
    return f"{v['mean']:.3f} [{v['ci'][0]:.3f}, {v['ci'][1]:.3f}]"


def _diff(t):
    return f"{t['mean_diff']:+.2f} [{t['ci_low']:+.2f}, {t['ci_high']:+.2f}]", f"{t['p']:.2g}"


def render(res) -> str:
    """The markdown tables of a results dict of ``run`` (the groups it finished)."""
    groups = list(res["groups"])
    # a results file of the adaptation run alone names its arms off / on and its effects by method
    names = [a["name"] for a in res["arms"]] if "arms" in res else ["off", "on"]
    effects = res.get("effects") or {f"{k}/on": v for k, v in res.get("adaptation_effect", {}).items()}
    baseline = names[0]
    lines = [
        "| metric | " + " | ".join(g.replace("/", ", ") for g in groups) + " |",
        "| --- |" + " ---: |" * len(groups),
    ]
    for k, (label, unit) in LABELS.items():
        pct = k in ("success", "final_correct", "hold_broken")
        lines.append(
            f"| {label}{f' ({unit})' if unit else ''} | "
            + " | ".join(_cell(res["groups"][g][k], pct) for g in groups)
            + " |"
        )
    lines += [
        "",
        "| comparison | paper dt (s) / p | paper dd (m) / p | arm | dt (s) [95% CI] | p | dd (m) [95% CI] | p |",
        "| --- | --- | --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for a, b in TABLE_I:
        pt, pp, pd, pq = PAPER_TABLE_I[(a, b)]
        for arm in names:
            t, d = (res["table_i"].get(f"{a}->{b}/{m}/{arm}") for m in ("completion_time", "path_length"))
            if t is None:
                continue
            lines.append(
                f"| {a} -> {b} | {pt} / {pp:g} | {pd} / {pq:g} | {arm} | "
                + " | ".join(_diff(t))
                + " | "
                + " | ".join(_diff(d))
                + " |"
            )
    if effects:
        metrics = [m for m in EFFECTS if any(k.split("/")[1] == m for k in effects)]
        head = " | ".join(f"{LABELS[m][0]}{f' ({LABELS[m][1]})' if LABELS[m][1] else ''} [95% CI] | p" for m in metrics)
        lines += ["", f"| method, arm - {baseline} | {head} |", "| --- |" + " ---: | ---: |" * len(metrics)]
        for arm in names[1:]:
            for g in METHODS:
                ts = [effects.get(f"{g}/{m}/{arm}") for m in metrics]
                if ts[0] is not None:
                    lines.append(f"| {g}, {arm} - {baseline} | " + " | ".join(" | ".join(_diff(t)) for t in ts) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument(
        "--arms",
        choices=WHICH,
        default="adaptation",
        help="adaptation: the operator's adaptation off / on; mechanism: the oracle and feedback diagnostics; "
        "unbiased: the skeleton's per-trial bias at 0",
    )
    ap.add_argument(
        "--rate",
        type=float,
        default=realistic_operators.ADAPTATION_RATE,
        help="adaptation_rate of the 'on' groups, 1/s",
    )
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument("--render", default=None, help="print the markdown tables of this results JSON and exit")
    a = ap.parse_args()
    if a.render:
        with open(a.render) as fh:
            print(render(json.load(fh)))
    else:
        print(render(run(a.trials, a.rate, a.out, a.arms)))
