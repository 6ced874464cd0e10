"""Reporting: the markdown tables and the figures of experiments, sweeps, tuning and the demo.

One home for how a result is shown: ``format_stat`` (mean [95 % CI], percent for proportions),
``metric_table`` (one row per metric, one column per group), the Table I layout of paper 001,
the figure functions (each ``draw(..., path)`` writing a PNG), and the analysis helpers the
figures read (``accuracy_curve``, ``k_end``). ``pyplot()`` imports matplotlib lazily and leaves the
user's backend alone unless there is no display.
"""

from __future__ import annotations

import csv
import os
import re
import sys
import textwrap
from collections.abc import Mapping, Sequence
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from jaxtele.engine import results

__all__ = [
    "pyplot",
    "save",
    "format_stat",
    "metric_table",
    "table_i",
    "accuracy_curve",
    "k_end",
    "fig4_cases",
    "accuracy_figure",
    "fig7_insertion",
    "fig8_ioc_minus_distance",
    "sweep_heatmaps",
    "cell_edges",
    "tune_history",
    "REACH_TABLE",
    "format_interval",
    "headline",
    "headline_data",
    "headline_writer",
    "read_trials",
    "comparison_of",
    "group_label",
    "HEADLINE",
    "OUTCOMES",
    "GROUP_NAMES",
    "UNITS",
    "metric_label",
    "BOX_MARKS",
    "sensitivity_bars",
    "flat_alpha_note",
]

# The columns of the reach table (``jaxtele demo``): metric key, label, unit.
REACH_TABLE = (
    ("success", "success", ""),
    ("completion_time", "completion time", "s"),
    ("path_length", "path length", "m"),
    ("time_stable_correct", "time to correct prediction", "s"),
    ("time_wrong_assist", "assisted toward a wrong object", "s"),
)


def pyplot() -> ModuleType:
    """matplotlib.pyplot; the Agg backend only where no display can be opened (a headless Linux
    shell with no backend chosen), never forced on a notebook or a desktop."""
    import matplotlib

    if (
        sys.platform.startswith("linux")
        and not os.environ.get("DISPLAY")
        and not os.environ.get("WAYLAND_DISPLAY")
        and not os.environ.get("MPLBACKEND")
        and "matplotlib.pyplot" not in sys.modules
    ):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


BOX_MARKS = (
    "box: median and quartiles; whiskers: the furthest trial within 1.5 x the interquartile range; triangle: the mean"
)
"""What the marks of a matplotlib boxplot with ``showmeans=True`` are (a figure's caption)."""


def save(fig: Any, path: str | os.PathLike, caption: str = "") -> None:
    """Lay out, write (PNG, 100 dpi) and close a figure; ``caption``: a line of small text under it
    (what its marks mean), wrapped."""
    if caption:
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        fig.text(0.5, 0.01, textwrap.fill(caption, 150), ha="center", va="bottom", fontsize=7, color="0.3")
    else:
        fig.tight_layout()
    fig.savefig(path, dpi=100)
    pyplot().close(fig)


def format_interval(mean: float, low: float, high: float, digits: int = 3, unit: str = "") -> str:
    """The one way an estimate and its interval are written: ``mean [low, high]`` (e.g.
    "-6.8 [-27.1, 13.5]"), each with ``digits`` decimals, then the unit if given."""
    text = f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"
    return f"{text} {unit}" if unit else text


def format_stat(s: dict, digits: int = 3) -> str:
    """mean [ci_low, ci_high] of a summary (``jaxtele.engine.results.summarize``) or of a paired test
    (``mean_diff``); proportions in % (one decimal)."""
    if s.get("kind") == "proportion":
        return f"{100 * s['mean']:.1f}% [{100 * s['ci_low']:.1f}, {100 * s['ci_high']:.1f}]"
    mean = s["mean"] if "mean" in s else s["mean_diff"]
    return format_interval(mean, s["ci_low"], s["ci_high"], digits)


def metric_table(groups: dict, columns: Sequence[str]) -> str:
    """Markdown table: one row per metric (key, label, unit), one column per group, mean [95% CI]."""
    names = list(groups)
    lines = ["| metric | " + " | ".join(names) + " |", "| --- |" + " ---: |" * len(names)]
    for key, label, unit in columns:
        cells = ["" if groups[g].get(key) is None else format_stat(groups[g][key]) for g in names]
        lines.append(f"| {label}{f' [{unit}]' if unit else ''} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def k_end(metrics: Mapping[str, ArrayLike], dt: float, n_steps: int) -> np.ndarray:
    """(N,) index of the last valid step (the completion step on success, else the last)."""
    k = np.round(np.asarray(metrics["completion_time"], np.float64) / dt).astype(np.int64)
    return np.where(np.asarray(metrics["success"]), np.clip(k, 0, n_steps - 1), n_steps - 1)


def accuracy_curve(probs: np.ndarray, true_goal: np.ndarray, k_end_: np.ndarray, fractions: ArrayLike) -> np.ndarray:
    """Correct predictions at fractions of the valid window: probs (N, T, G), true_goal (N, T),
    k_end (N,), fractions (F,) -> (N, F) bool; step floor(f k_end) of each trial."""
    probs, true_goal = np.asarray(probs), np.asarray(true_goal)
    ks = np.floor(np.asarray(fractions)[None, :] * np.asarray(k_end_)[:, None]).astype(np.int64)  # (N, F)
    rows = np.arange(probs.shape[0])[:, None]
    return np.argmax(probs[rows, ks], axis=-1) == true_goal[rows, ks]


def table_i(tests: Mapping[str, Mapping]) -> str:
    """Table I layout: comparison, delta t [s], p, delta d [m], p."""
    by = {(t["a"], t["b"], t["metric"]): t for t in tests}
    lines = ["| comparison | Δt [s] | p | Δd [m] | p |", "| --- | ---: | ---: | ---: | ---: |"]
    label = {"no_assist": "No Assist", "sigmoid": "Sigmoid", "step": "Step"}
    for a_, b_ in (("no_assist", "sigmoid"), ("no_assist", "step"), ("step", "sigmoid")):
        t, d = by.get((a_, b_, "completion_time")), by.get((a_, b_, "path_length"))
        if t is None or d is None:
            continue
        lines.append(
            f"| {label[a_]} to {label[b_]} | {t['mean_diff']:.2f} | {t['p']:.1e} | "
            f"{d['mean_diff']:.3f} | {d['p']:.1e} |"
        )
    return "\n".join(lines)


def flat_alpha_note(alpha: ArrayLike, confidence: ArrayLike, threshold: float) -> str:
    """The note a Fig. 4 panel carries when its assistance never switched on (alpha (T,) never
    above 0): the confidence (T,) stayed below the threshold of eq 21, which the data, not the
    plot, decides; "" when alpha rose."""
    alpha, confidence = np.asarray(alpha, np.float64), np.asarray(confidence, np.float64)
    if np.any(alpha > 0):
        return ""
    top = float(np.max(confidence))
    if top < threshold:
        return f"alpha = 0 throughout: the confidence (at most {top:.2f}) never reaches the threshold {threshold:g}"
    return f"alpha = 0 throughout although the confidence reaches {top:.2f} (threshold {threshold:g}): the assistance level set is 0"


def fig4_cases(cases: Mapping[str, Any], threshold: float, path: str | os.PathLike) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True)
    t = cases["time"]
    for j, label in enumerate(cases["labels"]):
        ax = axes[0, j]
        for g in range(cases["probs"].shape[-1]):
            ax.plot(t, cases["probs"][j, :, g], label=f"P(object {g + 1})")
        ax.plot(t, cases["true_goal"][j] + 0.0, "k:", lw=0.8, label="intended object (0: object 1, 1: object 2, ...)")
        ax.set_title(label)
        ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=7)
        ax = axes[1, j]
        ax.plot(t, cases["confidence"][j], label="confidence")
        ax.plot(t, cases["alpha"][j], label="alpha (assistance level)")
        ax.axhline(threshold, color="0.5", ls="--", lw=0.8, label="threshold")
        note = flat_alpha_note(cases["alpha"][j], cases["confidence"][j], threshold)
        if note:
            ax.text(0.02, 0.62, textwrap.fill(note, 38), transform=ax.transAxes, fontsize=7, color="C1")
        ax.set_xlabel("time [s]")
        ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("goal probability")
    axes[1, 0].set_ylabel("normalised confidence")
    fig.suptitle("TP-HSMM goal probabilities and confidence (as in paper 000, Fig. 4)")
    save(fig, path)


def accuracy_figure(curves: Mapping[str, Mapping], path: str | os.PathLike) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, c in curves.items():
        f = np.asarray(c["fractions"])
        m = np.array([s["mean"] for s in c["stats"]])
        lo = np.array([s["ci_low"] for s in c["stats"]])
        hi = np.array([s["ci_high"] for s in c["stats"]])
        ax.plot(f, m, marker="o", label=name.replace("accuracy_", ""))
        ax.fill_between(f, lo, hi, alpha=0.25)
    ax.set_xlabel("fraction of the trajectory observed")
    ax.set_ylabel("accuracy of the predicted goal")
    ax.set_ylim(0, 1.02)
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, path)


def fig7_insertion(box: Mapping[str, np.ndarray], path: str | os.PathLike) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    names = list(box)
    data = [v if v.size else np.zeros(1) for v in box.values()]
    ax.boxplot(data, showmeans=True)
    ax.set_xticks(range(1, len(names) + 1), [n.replace("alpha=", "") for n in names])
    for i, v in enumerate(box.values()):
        if v.size > 1:
            ax.annotate(
                f"{v.mean():.2f}\n±{v.std(ddof=1):.2f}", (i + 1, float(np.max(v))), ha="center", va="bottom", fontsize=7
            )
    ax.set_xlabel("alpha")
    ax.set_ylabel("insertion-phase duration [s]")
    ax.set_title("Insertion phase per assistance level (as in paper 000, Fig. 7)")
    save(
        fig, path, caption=f"Trials that completed the insertion; {BOX_MARKS}; the numbers: mean ± standard deviation."
    )


def fig8_ioc_minus_distance(c: Mapping[str, Any], path: str | os.PathLike) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    f = np.asarray(c["fractions"])
    m = np.array([s["mean"] for s in c["stats"]])
    ax.plot(f, m, marker="o")
    ax.fill_between(f, [s["ci_low"] for s in c["stats"]], [s["ci_high"] for s in c["stats"]], alpha=0.25)
    ax.axhline(0, color="0.5", lw=0.8)
    ax.set_xlabel("fraction of the sequence completed")
    ax.set_ylabel("P_IOC(true goal) - P_distance(true goal)")
    ax.set_title("IOC minus distance prior, true goal, no assist (as in paper 001, Fig. 8)")
    ax.grid(alpha=0.3)
    save(fig, path)


UNITS = {
    "cost": "s",
    "completion_time": "s",
    "path_length": "m",
    "soft_cost": "s",
    "soft_completion_time": "s",
    "soft_path_length": "m",
    "time_wrong_assist": "s",
    "time_assisted": "s",
    "time_first_correct": "s",
    "time_stable_correct": "s",
    "phase_insertion": "s",
    "selection_time": "s",
    "motion_time": "s",
}
"""The units of the trial metrics a figure or table names (a metric not here is a count or a share)."""


def metric_label(metric: str, path_weight: float | None = None) -> str:
    """A metric's axis label with its unit, e.g. "completion time [s]"; the cost with its
    definition, ``jaxtele.sim.trial``'s completion_time + path_weight * path_length."""
    unit = UNITS.get(metric, "")
    text = metric.replace("_", " ") + (f" [{unit}]" if unit else "")
    if metric in ("cost", "soft_cost") and path_weight is not None:
        text += f" = completion time + {float(path_weight):g} s/m x path length"
    return text


def sweep_heatmaps(res: Mapping[str, Any], metrics: Sequence[str], static_names: Sequence[str] = ()) -> dict:
    """{file: draw(path)}: the metric's mean over the first two numeric swept parameters (the
    other swept parameters at the best point's values), or a line with its CI for one."""
    numeric = [n for n in res["params"] if n not in static_names]
    if not numeric:
        return {}
    metric = res["metric"]
    pts, best = res["points"], res["best"]["index"]
    others = [n for n in res["params"] if n not in numeric[:2]]
    sel = [p for p in range(res["n_points"]) if all(pts[n][p] == pts[n][best] for n in others)]

    label = metric_label(metric, res["config"]["sweep"].get("path_weight"))

    def draw(path):
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(6, 4.5))
        mean = np.array([res["summaries"][p][metric]["mean"] for p in sel])
        if len(numeric) == 1:
            x = np.array([pts[numeric[0]][p] for p in sel])
            lo = np.array([res["summaries"][p][metric]["ci_low"] for p in sel])
            hi = np.array([res["summaries"][p][metric]["ci_high"] for p in sel])
            o = np.argsort(x)
            ax.plot(x[o], mean[o], marker="o", ms=3)
            ax.fill_between(x[o], lo[o], hi[o], alpha=0.25)
            ax.set_xlabel(numeric[0])
            ax.set_ylabel(label)
        else:
            x = np.array([pts[numeric[0]][p] for p in sel])
            y = np.array([pts[numeric[1]][p] for p in sel])
            xs, ys = np.unique(x), np.unique(y)
            if res["config"]["sweep"]["mode"] == "grid" and xs.size * ys.size == len(sel):
                img = np.full((ys.size, xs.size), np.nan)
                for xi, yi, m in zip(np.searchsorted(xs, x), np.searchsorted(ys, y), mean):
                    img[yi, xi] = m
                # the cells end at the swept range: no edge beyond a value the sweep could take
                im = ax.pcolormesh(
                    cell_edges(xs, clip=True), cell_edges(ys, clip=True), img, shading="flat", cmap="viridis"
                )
            else:
                im = ax.scatter(x, y, c=mean, cmap="viridis", s=25)
            fig.colorbar(im, ax=ax, label=textwrap.fill(label, 45))
            ax.plot(
                [pts[numeric[0]][best]], [pts[numeric[1]][best]], "r*", ms=12, label="best", clip_on=False, zorder=5
            )
            ax.legend(loc="upper right", fontsize=8)
            ax.set_xlabel(numeric[0])
            ax.set_ylabel(numeric[1])
        ax.set_title(
            textwrap.fill(
                f"sweep {res['name']}: mean {metric.replace('_', ' ')} ({res['n_trials']} trials per point)", 60
            ),
            fontsize=10,
        )
        save(fig, path)

    return {f"heatmap_{metric}.png": draw}


def sensitivity_bars(res: dict, path: str | os.PathLike) -> None:
    """First-order and total Sobol indices per parameter (``jaxtele.studies.sensitivity.run``'s results),
    bars with their bootstrap intervals as whiskers, the most influential parameter on top."""
    plt = pyplot()
    names = list(res["params"])
    order = np.argsort(res["total"])
    y = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(7, 1.2 + 0.45 * len(names)))
    for shift, key, label in ((0.2, "first", "first-order S"), (-0.2, "total", "total S_T")):
        v = np.asarray(res[key])[order]
        iv = np.asarray(res[f"{key}_interval"])[order]
        err = np.abs(np.stack([v - iv[:, 0], iv[:, 1] - v]))
        ax.barh(y + shift, v, height=0.38, xerr=err, capsize=2, label=label)
    ax.set_yticks(y)
    ax.set_yticklabels([names[i] for i in order])
    ax.axvline(0.0, color="k", lw=0.6)
    pct = int(round(100 * res["confidence_level"]))
    ax.set_xlabel(f"Sobol index: share of the output's variance\n(whiskers: {pct} % bootstrap interval)")
    ax.set_title(textwrap.fill(f"{res['name']}: {res['output']}", 60), fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    save(fig, path)


def cell_edges(v: ArrayLike, clip: bool = False) -> np.ndarray:
    """The edges (M + 1,) of the cells centred on the sorted values v (M,): midpoints inside, the
    outer edges mirrored; clip: the outer edges at v's first and last value (the cells then end
    where the values do, e.g. at alpha_min = 0 rather than at an impossible -0.15)."""
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    if clip:
        return np.concatenate([[v[0]], mid, [v[-1]]])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def tune_history(res: Mapping[str, Any], path: str | os.PathLike) -> None:
    plt = pyplot()
    names = list(res["params"])
    h = res["history"]
    fig, axes = plt.subplots(1, 1 + len(names), figsize=(4 * (1 + len(names)), 3.2))
    axes[0].plot(h["step"], h["loss"])
    axes[0].set_xlabel("step")
    axes[0].set_ylabel(
        textwrap.fill(
            "soft " + metric_label("cost", res["config"]["tune"].get("path_weight")) + " (training batch)", 40
        ),
        fontsize=8,
    )
    for ax, n in zip(axes[1:], names):
        ax.plot(h["step"], h[f"x.{n}"])
        ax.set_xlabel("step")
        ax.set_ylabel(n)
    fig.suptitle(f"tune {res['name']}")
    save(fig, path)


# ----------------------------------------------------------------------------- the headline figure

HEADLINE = "headline.png"
"""The file name of a run's headline figure (``headline_writer``)."""

OUTCOMES = (
    ("completion_time", "completion time", "s"),
    ("path_length", "path length", "m"),
    ("success", "success", "%"),
)
"""The outcomes of the headline figure: metric key, label, unit (success: a proportion, in %)."""

GROUP_NAMES = {"MAN": "MAN: manual control", "HSC": "HSC: haptic shared control", "SSC": "SSC: state shared control"}
"""The conditions whose short names a figure spells out (paper 002, section IV)."""

_DELAY_SUFFIX = re.compile(r"^(?P<name>.+) (?P<condition>-?[0-9.]+ s)$")


def group_label(name: str) -> str:
    """A group's name as a legend or tick shows it: paper 002's MAN / HSC / SSC spelled out,
    underscores as spaces."""
    return GROUP_NAMES.get(name, name.replace("_", " "))


def comparison_of(group: str) -> tuple:
    """(condition, method) of a group name: "P1/HSC" -> ("P1", "HSC") (collimator: a location),
    "teleoperation 5 s" -> ("5 s", "teleoperation") (handrail: a delay), else ("", name). The
    groups of one condition are compared with its first group, the reference."""
    if "/" in group:
        condition, _, method = group.rpartition("/")
        return condition, method
    m = _DELAY_SUFFIX.match(group)
    if m:
        return m["condition"], m["name"]
    return "", group


def headline_data(trials: dict) -> list:
    """The numbers of the headline figure from trials {group: {metric: (N,)}} (trials.csv's
    groups in their order): the groups holding ``completion_time`` for every trial, cut into the
    comparisons of ``comparison_of``, each group's outcomes with their intervals and the paired
    differences to the comparison's reference group (its first) on the same trials. Returns
    [{"condition", "reference", "groups": [{"name", "outcomes": {metric: {"values" (N,),
    "stat": STAT, "diff": TEST-like STAT of d = group - reference | None}}}]}]; STAT of
    ``jaxtele.engine.results.mean_ci`` (success: ``wilson_ci``), the paired difference a t-interval
    (``mean_ci`` of d, scipy's ``ttest_1samp``; success in proportion units)."""
    blocks: dict = {}
    for g, m in trials.items():
        v = m.get("completion_time")
        if v is None or np.asarray(v).size == 0 or not np.all(np.isfinite(np.asarray(v, np.float64))):
            continue
        blocks.setdefault(comparison_of(g)[0], []).append(g)
    out = []
    for condition, names in blocks.items():
        ref = names[0]
        keys = [k for k, _, _ in OUTCOMES if all(k in trials[g] for g in names)]
        rows = []
        for g in names:
            outcomes = {}
            for k in keys:
                x = np.asarray(trials[g][k], np.float64)
                r = np.asarray(trials[ref][k], np.float64)
                if x.shape != r.shape:
                    raise ValueError(
                        f"trials: groups {ref!r} and {g!r} have {r.size} and {x.size} trials; expected the same trials"
                    )
                stat = results.wilson_ci(int(x.sum()), x.size) if k == "success" else results.mean_ci(x)
                outcomes[k] = {"values": x, "stat": stat, "diff": None if g == ref else results.mean_ci(x - r)}
            rows.append({"name": g, "outcomes": outcomes})
        out.append({"condition": condition, "reference": ref, "groups": rows})
    return out


def _interval_bar(ax: Any, x: float, s: dict, scale: float, **style: Any) -> None:
    # a summary's mean and its interval (ci_low .. ci_high) as one error bar, scaled to the axis' unit
    yerr = [[scale * (s["mean"] - s["ci_low"])], [scale * (s["ci_high"] - s["mean"])]]
    ax.errorbar(x, scale * s["mean"], yerr=yerr, **style)


def headline(blocks: list, title: str, path: str | os.PathLike) -> None:
    """The headline figure of a run (``headline_data``): per outcome (rows) the distribution over
    the trials of every group (violins; success: the proportion as a bar) with the mean and its
    95 % interval, and the paired difference of each group to its comparison's reference with its
    95 % t-interval; a caption says what the marks are."""
    plt = pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    keys = [k for k, _, _ in OUTCOMES if all(k in g["outcomes"] for b in blocks for g in b["groups"])]
    meta = {k: (label, unit) for k, label, unit in OUTCOMES}
    pos, labels, dpos, dlabels = [], [], [], []
    x = dx = 0.0
    for b in blocks:
        for i, g in enumerate(b["groups"]):
            pos.append(x)
            labels.append(
                comparison_of(g["name"])[1].replace("_", " ") + (f"\n{b['condition']}" if b["condition"] else "")
            )
            x += 1.0
            if i:
                dpos.append(dx)
                dlabels.append(
                    f"{comparison_of(g['name'])[1].replace('_', ' ')}\n− {comparison_of(b['reference'])[1].replace('_', ' ')}"
                    + (f"\n{b['condition']}" if b["condition"] else "")
                )
                dx += 1.0
        x += 0.6
        dx += 0.6
    groups = [g for b in blocks for g in b["groups"]]
    methods = list(dict.fromkeys(comparison_of(g["name"])[1] for g in groups))
    n = groups[0]["outcomes"][keys[0]]["values"].size
    # inches per group: room for its tick label (e.g. "teleoperation") beside the next one's
    per = 0.9 if max(len(comparison_of(g["name"])[1]) for g in groups) <= 9 else 1.3
    width = max(4.0, per * len(pos) + 1.5)
    fig, axes = plt.subplots(
        len(keys),
        2,
        figsize=(width + max(3.5, per * len(dpos) + 1.5), 2.8 * len(keys) + 1.6),
        gridspec_kw={"width_ratios": [width, max(3.5, per * len(dpos) + 1.5)]},
        squeeze=False,
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for row, k in enumerate(keys):
        label, unit = meta[k]
        scale = 100.0 if k == "success" else 1.0
        ax, dax = axes[row]
        for p, g in zip(pos, groups):
            o = g["outcomes"][k]
            s = o["stat"]
            color = colors[methods.index(comparison_of(g["name"])[1]) % len(colors)]
            if k == "success":
                ax.bar(p, scale * s["mean"], width=0.6, color=color, alpha=0.45)
            elif np.ptp(o["values"]) > 0:
                parts = ax.violinplot(o["values"], [p], widths=0.8, showextrema=False)
                for body in parts["bodies"]:
                    body.set_facecolor(color)
                    body.set_alpha(0.45)
            else:
                ax.plot([p - 0.3, p + 0.3], [o["values"][0]] * 2, color=color, lw=3, alpha=0.6)
            _interval_bar(ax, p, s, scale, fmt="D", color="k", ms=4, capsize=3)
        ax.set_xticks(pos, labels, fontsize=8)
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(axis="y", alpha=0.3)
        j = 0
        for g in groups:
            d = g["outcomes"][k]["diff"]
            if d is None:
                continue
            ax_p = dpos[j]
            _interval_bar(dax, ax_p, d, scale, fmt="o", color="C3", ms=5, capsize=4)
            dax.annotate(
                format_interval(
                    scale * d["mean"], scale * d["ci_low"], scale * d["ci_high"], 1 if k == "success" else 3
                ),
                (ax_p, scale * d["mean"]),
                textcoords="offset points",
                xytext=(7, 0),
                ha="left",
                va="center",
                fontsize=7,
            )
            j += 1
        dax.axhline(0.0, color="0.4", lw=0.8)
        dax.set_xticks(dpos, dlabels, fontsize=8)
        dax.set_xlim(-0.5, max(dpos, default=0.0) + 1.2)
        dax.set_ylabel(f"paired difference [{'percentage points' if k == 'success' else unit}]")
        dax.grid(axis="y", alpha=0.3)
    axes[0, 0].set_title("outcome per group", fontsize=10)
    axes[0, 1].set_title("paired difference to the reference group", fontsize=10)
    handles = [
        Patch(facecolor="C0", alpha=0.45, label="distribution over the trials (kernel density; success: share)"),
        Line2D([], [], color="k", marker="D", ms=4, ls="none", label="mean with its 95 % interval"),
        Line2D([], [], color="C3", marker="o", ms=5, ls="none", label="mean paired difference, 95 % t-interval"),
    ]
    wide = fig.get_figwidth() >= 11
    fig.legend(
        handles=handles, loc="lower center", ncol=3 if wide else 1, fontsize=8, frameon=False, bbox_to_anchor=(0.5, 0.0)
    )
    fig.suptitle(textwrap.fill(f"{title}: {n} trials per group, the same trials in every group", 90), fontsize=11)
    h = fig.get_figheight()
    legend_h, caption_h = (0.25 if wide else 0.6), 0.45  # inches under the axes
    fig.text(
        0.5,
        legend_h / h,
        textwrap.fill(
            "Intervals: completion time and path length Student-t, success Wilson; the paired difference is group minus "
            "reference on each trial (t-interval of the differences, scipy.stats.ttest_1samp). A failed trial's "
            "completion time is the timeout." + "".join(f" {group_label(m)}." for m in methods if m in GROUP_NAMES),
            int(14 * fig.get_figwidth()),
        ),
        ha="center",
        va="bottom",
        fontsize=7,
        color="0.3",
    )
    fig.tight_layout(rect=(0, (legend_h + caption_h) / h, 1, 0.97))
    fig.savefig(path, dpi=100)
    pyplot().close(fig)


def read_trials(path: str | os.PathLike, key: str = "group") -> dict:
    """trials.csv (``jaxtele.engine.results.write_run``) as {group: {column: (N,) float64}} in the file's
    order; empty cells (a metric a group does not have) leave the column out of that group."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out: dict = {}
    for r in rows:
        g = out.setdefault(r[key], {})
        for c, v in r.items():
            if c in (key, "trial"):
                continue
            g.setdefault(c, []).append(v)
    parsed = {}
    for g, cols in out.items():
        parsed[g] = {}
        for c, vals in cols.items():
            if any(v == "" for v in vals):
                continue
            try:
                parsed[g][c] = np.array([float(v) for v in vals], np.float64)
            except ValueError:
                continue
    return parsed


def headline_writer(doc: dict, folder: str | os.PathLike) -> list:
    """The ``jaxtele.engine.results.add_writer`` writer of a run's headline figure (``HEADLINE``): drawn
    from the trials.csv just written, so the figure shows the file's numbers; runs only (not
    sweeps, tuning or sensitivity) whose groups hold a completion time."""
    if doc.get("kind") != "run" or doc.get("join_key", "group") != "group":
        return []
    blocks = headline_data(read_trials(os.path.join(os.fspath(folder), doc.get("trials_csv", "trials.csv"))))
    if not blocks:
        return []
    headline(blocks, f"{doc.get('experiment', doc.get('name', 'run'))}", os.path.join(os.fspath(folder), HEADLINE))
    return [HEADLINE]


results.add_writer(headline_writer)
