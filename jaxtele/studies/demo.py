"""`jaxtele demo`: the main job, and `jaxtele real-demo` (`jaxtele demo --real`).

``run_main_demo``: the simulated shared-control demo (paper 000's reach): record demonstrations,
learn the TP-HSMM, run about 1,000 reach trials direct and assisted (the same trials), print the
table and write the figures (``jaxtele.recipes.reach`` on the shipped reach config, kinematic
physics by default so that it runs in well under 3 minutes on a CPU); then the same two groups on
the same trials with the realistic operator (``operators.realistic("reach")``,
``run_realistic_groups``: the fit and the compiled trials of the run, its parameters being traced
values), printed and written to ``<out>/reach-realistic/`` (``REALISTIC_NAME``).

``run_demo``: a TP-HSMM learned from real reaching demonstrations reproduces a held-out one
(paper 000, eq 6-14): fit a TP-HSMM with P = 2 frames (start, target) on 8 of the 9 pbdlib reach
demonstrations, move it to the frames of the held-out demonstration (eq 8-11), plan from that
demonstration's start point (eq 12-14, LQR tracking) and compare with what the person drew: the
end-point error and the mean distance after DTW time alignment. Everything runs in float32, as
on an accelerator. Prints what was learned and saves a figure (matplotlib, Agg).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import jaxtele
from jaxtele import recipes
from jaxtele.core import tphsmm
from jaxtele.core.dtw import dtw_path
from jaxtele.engine import config, datasets, pipeline, report, results
from jaxtele.recipes import builders
from jaxtele.sim import operators, trial

__all__ = [
    "DEFAULTS",
    "MAIN_DEFAULTS",
    "aligned_distance",
    "run_demo",
    "run_main_demo",
    "realistic_values",
    "run_realistic_groups",
    "REALISTIC_NAME",
]

# The settings the demo and its test share. dt: the recording's sample period (the stored
# velocities are the position differences divided by 0.05 s).
DEFAULTS = dict(holdout=4, n_states=6, max_duration=30, n_iter=20, n_restarts=2, seed=0, dt=0.05, control_cost=1e-3)


def aligned_distance(x: np.ndarray, y: np.ndarray) -> float:
    """Mean Euclidean distance between x (N, D) and y (M, D) along their DTW alignment."""
    path = dtw_path(x, y)
    return float(np.mean([np.linalg.norm(x[i] - y[j]) for i, j in path]))


def _plan(model, frames, x0, horizon, max_duration):
    """The product model in the new frames and its state sequence, in one compiled call."""

    @partial(jax.jit, static_argnums=(3, 4))
    def plan(model, frames, x0, horizon, max_duration):
        product = tphsmm.in_frames(model, frames)
        return product, tphsmm.state_sequence(product, x0, horizon, max_duration)

    return plan(model, frames, x0, horizon, max_duration)


def _ellipse(ax, mean, cov, **kw):
    from matplotlib.patches import Ellipse

    w, v = np.linalg.eigh(np.asarray(cov, dtype=np.float64))
    angle = np.degrees(np.arctan2(v[1, 1], v[0, 1]))
    # 2 standard deviations
    ax.add_patch(Ellipse(mean, 4 * np.sqrt(w[1]), 4 * np.sqrt(w[0]), angle=angle, **kw))


def _figure(path, data, train, holdout, model, product, rep, lengths):
    plt = report.pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    names = ("start frame", "target frame")
    colors = plt.cm.viridis(np.linspace(0, 1, model.means.shape[0]))
    for j, ax in enumerate(axes[:2]):
        for n in train:
            # eq 7 in NumPy: one small solve per demonstration, no compilation per length
            local = np.linalg.solve(data.frames.A[n, j], (data.demos[n, : lengths[n]] - data.frames.b[n, j]).T).T
            ax.plot(local[:, 0], local[:, 1], color="0.6", lw=0.8)
        for k in range(model.means.shape[0]):
            _ellipse(ax, model.means[k, j], model.covs[k, j], color=colors[k], alpha=0.45)
        ax.set_title(f"model seen from the {names[j]} ({len(train)} demonstrations)")
        ax.set_aspect("equal")
    ax = axes[2]
    for n in train:
        x = data.demos[n, : lengths[n]]
        ax.plot(x[:, 0], x[:, 1], color="0.8", lw=0.8)
    for k in range(product.means.shape[0]):
        _ellipse(ax, product.means[k], product.covs[k], color=colors[k], alpha=0.45)
    held = data.demos[holdout, : lengths[holdout]]
    ax.plot(held[:, 0], held[:, 1], "k--", lw=1.5, label=f"held-out demonstration {holdout}")
    pos = np.concatenate([held[:1], np.asarray(rep.positions)])
    ax.plot(pos[:, 0], pos[:, 1], "r-", lw=2, label="reproduction (LQR)")
    ax.plot(*data.frames.b[holdout, 1], "kx", ms=10, label="target frame")
    ax.set_title("product model in the held-out frames")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_demo(
    out: str | os.PathLike | None = "jaxtele-demo",
    *,
    holdout: int = DEFAULTS["holdout"],
    n_states: int = DEFAULTS["n_states"],
    max_duration: int = DEFAULTS["max_duration"],
    n_iter: int = DEFAULTS["n_iter"],
    n_restarts: int = DEFAULTS["n_restarts"],
    seed: int = DEFAULTS["seed"],
    dt: float = DEFAULTS["dt"],
    control_cost: float = DEFAULTS["control_cost"],
    figure: bool = True,
    print_fn: Callable[[str], Any] = print,
) -> dict:
    """Run the demo; returns a summary dict (errors, log-likelihoods, timings, figure path).

    out: directory for the figure (created; None or figure=False: no figure). holdout: index of the
    held-out demonstration (0..8). The other arguments are the TP-HSMM and LQR settings.
    """
    data = datasets.load_reach()
    n = data.demos.shape[0]
    if isinstance(holdout, bool) or not isinstance(holdout, (int, np.integer)) or not 0 <= holdout < n:
        raise ValueError(f"holdout: expected an index in 0..{n - 1}, got {holdout!r}")
    train = [i for i in range(n) if i != holdout]
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    frames_train = tphsmm.Frames(f32(data.frames.A[train]), f32(data.frames.b[train]))
    lengths = data.lengths

    p = print_fn
    p(
        f"jaxtele {jaxtele.__version__} demo: TP-HSMM on real reach demonstrations "
        f"(pbdlib, {n} demos, {int(lengths.min())}-{int(lengths.max())} steps, 2-D, P=2 frames: start, target)"
    )
    p(
        f"fit: K={n_states} states, max_duration={max_duration}, {n_iter} EM iterations, "
        f"{n_restarts} restarts, on {len(train)} demos (held out: {holdout}), float32, "
        f"{jax.devices()[0].platform}"
    )
    t0 = time.perf_counter()
    model, curve = tphsmm.fit_with_history(
        jax.random.PRNGKey(seed),
        f32(data.demos[train]),
        frames_train,
        n_states,
        max_duration,
        n_iter,
        lengths[train],
        n_restarts=n_restarts,
    )
    jax.block_until_ready(model)
    t_fit = time.perf_counter() - t0
    curve = np.asarray(curve)
    p(
        f"  EM log-likelihood: {curve[0]:.1f} (iteration 0) -> {curve[-1]:.1f} (iteration {n_iter - 1}); "
        f"{t_fit:.1f} s including compilation"
    )
    model = jax.tree_util.tree_map(np.asarray, model)  # host copies for printing and plotting
    p("  state  init   duration (steps)   mean in start frame   mean in target frame")
    for k in range(n_states):
        ms, mt = np.asarray(model.means[k, 0]), np.asarray(model.means[k, 1])
        p(
            f"  {k:5d}  {float(model.init[k]):.2f}   {float(model.dur_mean[k]):5.1f} +- {float(model.dur_std[k]):4.1f}"
            f"      ({ms[0]:6.1f}, {ms[1]:6.1f})        ({mt[0]:6.1f}, {mt[1]:6.1f})"
        )

    held = np.asarray(data.demos[holdout, : lengths[holdout]])
    frames_h = tphsmm.Frames(f32(data.frames.A[holdout]), f32(data.frames.b[holdout]))
    horizon = int(round(float(np.mean(lengths[train]))))  # the held-out length is not used
    t0 = time.perf_counter()
    rep = tphsmm.reproduce(model, frames_h, f32(held[0]), horizon, max_duration, dt, control_cost=control_cost)
    jax.block_until_ready(rep)
    t_rep = time.perf_counter() - t0
    product, states = _plan(model, frames_h, f32(held[0]), horizon, max_duration)
    product = jax.tree_util.tree_map(np.asarray, product)
    states = np.asarray(states)
    positions = np.asarray(rep.positions, dtype=np.float64)
    end_err = float(np.linalg.norm(positions[-1] - held[-1]))
    traj = np.concatenate([held[:1], positions])
    mean_dist = aligned_distance(traj, held)
    ends = np.array([data.demos[i, lengths[i] - 1] for i in range(n)])
    nearest = int(np.argmin(np.linalg.norm(ends - positions[-1], axis=1)))
    target_gap = float(np.min([np.linalg.norm(ends[holdout] - ends[i]) for i in train]))
    changes = [0] + [t for t in range(1, horizon) if states[t] != states[t - 1]]
    p(f"reproduction of demo {holdout} from its start, {horizon} steps (dt={dt}), {t_rep:.1f} s:")
    p("  state sequence: " + " -> ".join(f"{states[t]}@{t}" for t in changes))
    p(f"  end-point error: {end_err:.2f}   mean distance after DTW alignment: {mean_dist:.2f}")
    p(
        f"  (scale: positions span {float(np.ptp(data.demos[:, :, 0])):.0f} x {float(np.ptp(data.demos[:, :, 1])):.0f}; "
        f"the nearest other demonstration ends {target_gap:.1f} away; the reproduction ends nearest "
        f"to demonstration {nearest}'s end)"
    )
    summary = dict(
        holdout=holdout,
        loglik_first=float(curve[0]),
        loglik_last=float(curve[-1]),
        loglik=curve,
        end_error=end_err,
        mean_distance=mean_dist,
        nearest_end=nearest,
        fit_seconds=t_fit,
        reproduce_seconds=t_rep,
        figure=None,
        model=model,
        positions=positions,
    )
    if figure and out is not None:
        os.makedirs(out, exist_ok=True)
        path = os.path.join(os.fspath(out), "reach_tphsmm.png")
        _figure(path, data, train, holdout, model, product, rep, lengths)
        p(f"figure: {path}")
        summary["figure"] = path
    return summary


# The main demo's settings: kinematic physics (MJX compiles for tens of seconds on a CPU and costs
# 10 physics substeps per control step; see jaxtele.sim.trial), 1,000 trials per group.
MAIN_DEFAULTS = dict(n_trials=1000, seed=0, physics="kinematic", batch_size=250)


def run_main_demo(
    out: str | os.PathLike | None = "jaxtele-demo",
    *,
    n_trials: int = MAIN_DEFAULTS["n_trials"],
    seed: int = MAIN_DEFAULTS["seed"],
    physics: str = MAIN_DEFAULTS["physics"],
    batch_size: int = MAIN_DEFAULTS["batch_size"],
    progress: bool = True,
    print_fn: Callable[[str], Any] = print,
    cfg: config.Config | None = None,
) -> dict:
    """The main job (see the module docstring). out: folder for ``<out>/reach/`` (results.json,
    trials.csv, figures; None: nothing written); cfg: a reach config (default the shipped one).
    physics: "kinematic", "mjx" or "auto" (MJX on an accelerator, the kinematic plant on a CPU).
    Returns the reach results dict; its "realistic_operator" holds the realistic operator's groups,
    also written to ``<out>/reach-realistic/`` (results.json, trials.csv, the headline figure)."""
    if physics == "auto":
        physics = config.resolve_physics(physics)
        print_fn(f"physics auto -> {physics}")
    trial.check_physics(physics)
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size: expected a positive int, got {batch_size!r}")
    cfg = config.load("reach") if cfg is None else cfg
    if cfg.experiment != "reach":
        raise ValueError(f"cfg: expected a reach config, got experiment {cfg.experiment!r}")
    cfg = cfg.replace(physics=physics, batch_size=batch_size)
    p = print_fn
    p(
        f"jaxtele {jaxtele.__version__} demo: goal-predictive shared control, paper 000 reach "
        f"in simulation ({physics} physics, {jax.devices()[0].platform})"
    )
    p(
        f"  {cfg.demos.n_demos} demonstrations with random object poses -> TP-HSMM K={cfg.model.n_states}, "
        f"P=1 object frame, beta={cfg.predictor.beta:g}; {cfg.task.n_objects} objects; "
        f"{n_trials} randomized trials, direct and assisted (alpha={cfg.arbiter.alpha:g} once the "
        f"confidence exceeds {cfg.arbiter.threshold:g}), the same trials; seed {seed}"
    )
    t0 = time.perf_counter()
    res = recipes.reach.run(cfg, n_trials=n_trials, seed=seed, out=out, progress=progress, print_fn=p)
    wall = time.perf_counter() - t0
    p("")
    p(res["table"])
    p(
        "(mean [95% CI]; success: Wilson interval; time to correct prediction: first time from which the "
        "predicted object stays the intended one)"
    )
    acc = res["curves"]["accuracy_assisted"]
    p(
        "accuracy of the predicted object (assisted) at fractions of the trajectory observed: "
        + ", ".join(f"{f:g}: {100 * s['mean']:.0f}%" for f, s in zip(acc["fractions"], acc["stats"]))
    )
    p(
        f"time: {wall:.1f} s wall in total ({res['model']['seconds']:.1f} s demonstrations + fit), "
        f"{2 * n_trials} trials, {physics} physics"
    )
    if physics == "kinematic":
        p(
            "  (kinematic physics: a first-order end-effector lag, no joint limits; MJX costs 10 physics "
            "substeps per control step and compiles for tens of seconds on a CPU: `--physics mjx` on a GPU)"
        )
    t1 = time.perf_counter()
    real = run_realistic_groups(cfg.replace(seed=seed, n_trials=n_trials), n_trials, out=out)
    res["realistic_operator"] = {k: v for k, v in real.items() if k != "trials"}
    p("")
    p(
        "The realistic operator (jaxtele.sim.operators.realistic('reach'): perceived end effector and "
        "goal through a VR headset, depth compression 0.73, display / device latency 0.1 / 0.03 s, Fitts-calibrated "
        "signal-dependent motor noise, paper 000's VR mapping), the same trials:"
    )
    p(real["table"])
    p(
        f"  ({time.perf_counter() - t1:.1f} s, the same compiled trials: its parameters are traced values)"
        + (f"; results: {real['out']}" if real.get("out") else "")
    )
    if res.get("out"):
        p(f"results and figures: {res['out']}")
    return res


def realistic_values(task: str) -> dict:
    """The realistic operator of ``task`` (``operators.realistic``) as the loop's named values
    (``operator.<field>``, ``device.<field>``)."""
    params, device = operators.realistic(task)
    return {**{f"operator.{k}": v for k, v in params.items()}, **{f"device.{k}": v for k, v in device.items()}}


REALISTIC_NAME = "reach-realistic"
"""The results folder of the demo's realistic-operator groups (``<out>/reach-realistic/``)."""


def run_realistic_groups(cfg: config.Config, n_trials: int, out: str | os.PathLike | None = None) -> dict:
    """The reach groups (direct, assisted) with the realistic operator on trials 0 .. n_trials - 1 of
    ``cfg``'s stream (those of the run with the shipped operator): ``pipeline.build(cfg)`` (the fit
    cached by the run) and the run's compiled trials (the operator's parameters are traced values).
    out: a folder: the groups are written to ``<out>/reach-realistic/`` (``REALISTIC_NAME``;
    results.json with the table and the operator's values, trials.csv, the headline figure), a
    folder of an earlier demo replaced as the demo's reach folder is. Returns {"metrics": {group:
    summary}, "table": markdown, "values": the operator's values, "trials", "out" (with out)}."""
    t0 = time.perf_counter()
    loop = pipeline.build(cfg)
    real = realistic_values("reach")
    pipeline.check_values(loop, real)
    keys = pipeline.trial_keys(cfg, 0, n_trials)
    metrics, trials = {}, {}
    for g in ("direct", "assisted"):
        values = pipeline.encode(recipes.reach.RECIPE.categorical, recipes.reach.GROUPS[g])
        # with a reduce, as the recipe's run: the same compiled program (records kept per chunk)
        m, _ = trial.run(loop, {**values, **real}, keys, batch_size=cfg.batch_size, reduce=lambda r, s, m: None)
        metrics[g], trials[g] = results.summarize(m), {k: np.asarray(v) for k, v in m.items()}
    rows = tuple(r for r in report.REACH_TABLE if r[0] in ("success", "completion_time", "path_length"))
    res = {"metrics": metrics, "table": report.metric_table(metrics, rows), "values": real, "trials": trials}
    if out is not None:
        doc = {
            **builders.header(cfg.replace(name=REALISTIC_NAME), n_trials, cfg.seed, t0),
            "metrics": metrics,
            "table": res["table"],
            "operator_values": real,
            "tests": [
                builders.paired(trials, "direct", "assisted", k, "greater") for k in ("completion_time", "path_length")
            ],
            "description": "the demo's reach groups with the realistic operator (operators.realistic('reach')), "
            "on the trials of the demo's reach run",
        }
        res["out"] = str(results.write_run(out, REALISTIC_NAME, doc, trials))
    return res
