"""The builders the recipes share: fits, loop builders (predictors, arbiters, assistants) and the
pieces of a results dict.

Loop builders have the signatures of ``jaxtele.sim.trial.Loop``: ``make_predictor(loop, sample,
values, soft)``, ``make_arbiter(loop, values, soft)``, ``make_assistant(loop, values)``; ``values`` holds
the traced parameters by name (``predictor.beta``, ``arbiter.alpha``, ...), ``loop.model`` the
fitted model and ``loop.settings`` the fit's static settings.

Demonstrations (``record_demos``): recorded by the noise-free operator, or read from ``[demos] path``
(an npz of the ``jaxtele.demos/1`` schema, ``jaxtele.sim.demos``). Progress lines of the slow
phases (recording, fitting; ``say``) go to the print function of the run in progress
(``start_run`` / ``progress_to``); ``collect_demos()`` hands the demonstrations a fit used to its
caller (``jaxtele.engine.pipeline`` saves them beside the model): ``say``, ``progress_to``,
``collect_demos`` are ``jaxtele.engine.progress``'s, ``resolve_physics`` is ``jaxtele.engine.config.physics_resolved``.
"""

from __future__ import annotations

import inspect
import os
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele import recipes
from jaxtele.core import tphsmm
from jaxtele.core.static import FrozenMap
from jaxtele.engine import pipeline, progress, report, results
from jaxtele.engine.config import physics_resolved as resolve_physics
from jaxtele.engine.progress import collect_demos, progress_to, say
from jaxtele.engine.schema import Config
from jaxtele.methods import arbitration, assistance, goals, hindsight, ioc
from jaxtele.methods.arbitration import Arbiter
from jaxtele.methods.predictors import Predictor
from jaxtele.recipes.schemas import HINDSIGHT_ARBITER, INTENT_OR_HINDSIGHT, SWITCH_OR_HINDSIGHT, TPHSMM_MODEL
from jaxtele.sim import demos as sim_demos
from jaxtele.sim import trial
from jaxtele.sim.tasks import Task, TaskSample

__all__ = [
    "TPHSMM_MODEL",
    "record_demos",
    "say",
    "progress_to",
    "collect_demos",
    "fit_tphsmm",
    "tphsmm_predictor",
    "tphsmm_assistant",
    "confidence_switch_arbiter",
    "fit_ioc",
    "ioc_predictor",
    "goal_assistant",
    "intent_arbiter",
    "HINDSIGHT_ARBITER",
    "SWITCH_OR_HINDSIGHT",
    "INTENT_OR_HINDSIGHT",
    "hindsight_params",
    "hindsight_arbiter",
    "switch_or_hindsight_arbiter",
    "intent_or_hindsight_arbiter",
    "tphsmm_or_goal_assistant",
    "SWITCH_OR_HINDSIGHT_LOOP",
    "INTENT_OR_HINDSIGHT_LOOP",
    "RUN_SIGNATURE",
    "RunContext",
    "recipe_run",
    "start_run",
    "run_groups",
    "finish_run",
    "run_args",
    "header",
    "paired",
    "trial_conditions",
    "metric_columns",
    "resolve_physics",
]


Assistant = Callable[[TaskSample, jax.Array, jax.Array], jax.Array]
"""An assistant (``jaxtele.sim.trial``): (sample, the operator's command (3,), the active end
effector (3,)) -> the assistive commands (G, 3), one per goal."""


def record_demos(key: jax.Array, demos_table: Any, task: Task) -> sim_demos.Demos:
    """Demonstrations for a fit: read from ``[demos] path`` when set (checked against the task: its
    number of frames P), else recorded by the noise-free operator on an ideal device (``[demos]``
    n_demos, physics)."""
    t0 = time.perf_counter()
    path = getattr(demos_table, "path", "")
    if path:
        d = sim_demos.load_demos(path)
        P = d.frames.A.shape[1]
        if P != task.n_frames:
            raise ValueError(
                f"[demos] path: {path} has {P} task frame(s) per demonstration; the {task.name} task "
                f"has {task.n_frames} (frames_A: expected (N, {task.n_frames}, 3, 3))"
            )
        say(f"demonstrations: {d.positions.shape[0]} read from {path} (T = {d.positions.shape[1]}, dt = {d.dt:g} s)")
    else:
        say(f"recording {demos_table.n_demos} demonstrations ({demos_table.physics} physics) ...")
        d = sim_demos.record_demos(key, task, demos_table.n_demos, physics=demos_table.physics)
        say(
            f"  {demos_table.n_demos} demonstrations in {time.perf_counter() - t0:.1f} s "
            f"({int(np.sum(d.success))} completed)"
        )
    progress.keep_demos(d)
    return d


# ----------------------------------------------------------------------------- paper 000


def fit_tphsmm(key: jax.Array, demos_table: Any, model_table: Any, task: Task) -> tuple[tphsmm.TPHSMM, dict]:
    """Demonstrations and a TP-HSMM in the paper layout (``[model]`` n_states, max_duration
    (0: 2 T / K), n_iter, n_restarts). Returns (model, settings {max_duration, demo_dt, n_demos,
    demo_success, seconds})."""
    t0 = time.perf_counter()
    k_demo, k_fit = jax.random.split(key)
    d = record_demos(k_demo, demos_table, task)
    T = int(d.lengths.max())
    K = model_table.n_states
    max_duration = model_table.max_duration or max(2, int(2 * T / K))
    say(f"fitting the TP-HSMM (K = {K}, {model_table.n_iter} EM iterations, {model_table.n_restarts} restart(s)) ...")
    t1 = time.perf_counter()
    x2, f2 = tphsmm.paper_layout(d.positions[:, :T], d.frames)
    f32 = lambda a: np.asarray(a, np.float32)
    model = tphsmm.fit(
        k_fit,
        f32(x2),
        tphsmm.Frames(f32(f2.A), f32(f2.b)),
        K,
        max_duration,
        model_table.n_iter,
        lengths=d.lengths,
        n_restarts=model_table.n_restarts,
    )
    say(f"  fitted in {time.perf_counter() - t1:.1f} s")
    return model, {
        "max_duration": int(max_duration),
        "demo_dt": float(d.dt),
        "n_demos": int(d.positions.shape[0]),
        "demo_success": float(np.mean(d.success)),
        "seconds": time.perf_counter() - t0,
    }


def tphsmm_predictor(loop: trial.Loop, sample: TaskSample, values: Mapping, soft: trial.Soft | None) -> Predictor:
    """Paper 000's predictor (eq 15-19) on the sample's goal frames; beta = ``predictor.beta``;
    soft-DTW (``soft.gamma``) in soft trials; the forgetting DTW's ``predictor.discount`` where the
    experiment has one (reach; ``goals.tphsmm_predictor``'s discount)."""
    s = loop.settings
    return goals.tphsmm_predictor(
        loop.model,
        tphsmm.paper_frames(sample.goal_frames),
        values["predictor.beta"],
        s["max_duration"],
        start=sample.ee_start[sample.arm],
        n_in=3,
        dt=s["demo_dt"],
        gamma=None if soft is None else soft.gamma,
        discount=values.get("predictor.discount"),
    )


def tphsmm_assistant(loop: trial.Loop, values: Mapping) -> Assistant:
    """Paper 000's assistance (eq 22-28): the desired position given the operator's input, for
    every goal, from the TP-HSMM in the paper layout and the sample's goal frames."""

    def assistant(sample, operator_cmd, ee):
        return assistance.tphsmm_assist_commands(loop.model, tphsmm.paper_frames(sample.goal_frames), operator_cmd, 3)

    return assistant


def confidence_switch_arbiter(loop: trial.Loop, values: Mapping, soft: trial.Soft | None) -> Arbiter:
    """Paper 000 eq 21 / 29: alpha = ``arbiter.alpha`` once the confidence reaches
    ``arbiter.threshold`` (one goal: confidence 1, so threshold 0 is Fig. 7's fixed alpha)."""
    return arbitration.confidence_switch(
        values["arbiter.alpha"],
        values["arbiter.threshold"],
        smooth=soft is not None,
        sharpness=soft.sharpness if soft else 50.0,
    )


# ----------------------------------------------------------------------------- paper 001


def fit_ioc(key: jax.Array, demos_table: Any, model_table: Any, task: Task) -> tuple[ioc.IOCModel, dict]:
    """Demonstrations and the inverse-LQR model (``[model]`` n_iter, learning_rate, horizon: the
    demonstration steps used). Returns (model, settings {demo_dt, n_demos, demo_success, seconds})."""
    t0 = time.perf_counter()
    k_demo, k_fit = jax.random.split(key)
    d = record_demos(k_demo, demos_table, task)
    H = min(model_table.horizon, d.positions.shape[1])
    say(f"fitting the inverse LQR ({model_table.n_iter} Adam steps on {d.positions.shape[0]} demonstrations) ...")
    t1 = time.perf_counter()
    model = ioc.fit(
        k_fit,
        np.asarray(d.positions[:, :H], np.float32),
        np.asarray(d.goals, np.float32),
        float(d.dt),
        model_table.n_iter,
        learning_rate=model_table.learning_rate,
    )
    say(f"  fitted in {time.perf_counter() - t1:.1f} s")
    return model, {
        "demo_dt": float(d.dt),
        "n_demos": int(d.positions.shape[0]),
        "demo_success": float(np.mean(d.success)),
        "seconds": time.perf_counter() - t0,
    }


def ioc_predictor(loop: trial.Loop, sample: TaskSample, values: Mapping, soft: trial.Soft | None) -> Predictor:
    """Paper 001's predictor (eq 10-11) with the distance prior ``predictor.beta``."""
    return ioc.ioc_predictor(loop.model, sample.goals, loop.control.dt, values["predictor.beta"])


def goal_assistant(loop: trial.Loop, values: Mapping) -> Assistant:
    """Paper 001's assist: the goal itself (an IK solution at the goal, as an end-effector target)."""

    def assistant(sample, operator_cmd, ee):
        return sample.goals

    return assistant


def intent_arbiter(loop: trial.Loop, values: Mapping, soft: trial.Soft | None) -> Arbiter:
    """Paper 001 eq 12-14 by ``arbiter.method`` (an index into ``arbitration.INTENT_METHODS``):
    no assist, the sigmoid (sigmoid_a, sigmoid_o) or the step (step_threshold, step_c), with
    alpha_min and the travel gate gate_distance."""
    v = values
    return arbitration.intent_arbitration(
        v["arbiter.method"],
        v["arbiter.sigmoid_a"],
        v["arbiter.sigmoid_o"],
        v["arbiter.step_threshold"],
        v["arbiter.step_c"],
        v["arbiter.alpha_min"],
        gate_distance=v["arbiter.gate_distance"],
        smooth=soft is not None,
        sharpness=soft.sharpness if soft else 50.0,
    )


# ----------------------------------------------------------------------------- hindsight optimisation


def hindsight_params(values: Mapping) -> hindsight.HindsightParams:
    """The ``HindsightParams`` of the ``arbiter.hindsight_*`` values (traced in a loop)."""
    return hindsight.HindsightParams(*(values[f"arbiter.hindsight_{f}"] for f in hindsight.HindsightParams._fields))


def hindsight_arbiter(loop: trial.Loop, values: Mapping, soft: trial.Soft | None) -> Arbiter:
    """Shared autonomy by hindsight optimisation (``jaxtele.methods.hindsight.hindsight``) at the loop's control
    period over the task's G goals; its goals are the rows of the assistive commands (the task's goal
    positions: ``goal_assistant``, ``tphsmm_or_goal_assistant``). Continuous in its parameters, so soft
    trials change nothing in it."""
    return hindsight.hindsight(loop.control.dt, loop.task.n_goals, hindsight_params(values))


def switch_or_hindsight_arbiter(loop: trial.Loop, values: Mapping, soft: trial.Soft | None) -> Arbiter:
    """By ``arbiter.method`` (an index into ``SWITCH_OR_HINDSIGHT``): paper 000's confidence switch
    (``confidence_switch_arbiter``) or hindsight optimisation (``hindsight_arbiter``), one compiled loop."""
    return arbitration.choose(
        values["arbiter.method"], (confidence_switch_arbiter(loop, values, soft), hindsight_arbiter(loop, values, soft))
    )


def intent_or_hindsight_arbiter(loop: trial.Loop, values: Mapping, soft: trial.Soft | None) -> Arbiter:
    """By ``arbiter.method`` (an index into ``INTENT_OR_HINDSIGHT``): paper 001's no assist, sigmoid
    or step (``intent_arbiter``), or hindsight optimisation (``hindsight_arbiter``) over the task's
    goal positions (``goal_assistant``'s targets), one compiled loop. In a joint blend hindsight
    stays Cartesian (``jaxtele.methods.hindsight``, ``in_joints``)."""
    method = jnp.asarray(values["arbiter.method"])
    h = INTENT_OR_HINDSIGHT.index("hindsight")
    paper = intent_arbiter(loop, {**values, "arbiter.method": jnp.minimum(method, h - 1)}, soft)
    return arbitration.choose((method == h).astype(jnp.int32), (paper, hindsight_arbiter(loop, values, soft)))


def tphsmm_or_goal_assistant(loop: trial.Loop, values: Mapping) -> Assistant:
    """The assistive commands of ``switch_or_hindsight_arbiter``: paper 000's TP-HSMM targets
    (``tphsmm_assistant``), or with ``arbiter.method`` "hindsight" the task's goal positions (the
    goals whose cost-to-go hindsight optimisation minimises; a selection, so every group of the loop
    runs the same program)."""
    tp = tphsmm_assistant(loop, values)
    is_hindsight = values["arbiter.method"] == SWITCH_OR_HINDSIGHT.index("hindsight")

    def assistant(sample, operator_cmd, ee):
        targets = tp(sample, operator_cmd, ee)
        return jnp.where(is_hindsight, sample.goals.astype(targets.dtype), targets)

    return assistant


# ----------------------------------------------------------------------------- the loops of the recipes

SWITCH_OR_HINDSIGHT_LOOP = {
    "make_predictor": tphsmm_predictor,
    "make_arbiter": switch_or_hindsight_arbiter,
    "make_assistant": tphsmm_or_goal_assistant,
    "categorical": FrozenMap({"arbiter.method": SWITCH_OR_HINDSIGHT}),
}
"""The ``Recipe`` fields of paper 000's loop with hindsight optimisation beside it (reach, peg-in-hole):
the TP-HSMM predictor, ``arbiter.method`` picks the confidence switch or hindsight, and the
assistive targets that go with it."""

INTENT_OR_HINDSIGHT_LOOP = {
    "make_predictor": ioc_predictor,
    "make_arbiter": intent_or_hindsight_arbiter,
    "make_assistant": goal_assistant,
    "categorical": FrozenMap({"arbiter.method": INTENT_OR_HINDSIGHT}),
}
"""The ``Recipe`` fields of paper 001's loop with hindsight optimisation beside it (pointing): the
inverse-LQR predictor, ``arbiter.method`` picks no assist, sigmoid, step or hindsight, the goals
as assistive targets."""


# ----------------------------------------------------------------------------- results


RUN_SIGNATURE = inspect.signature(recipes.run)
"""The signature of every recipe's ``run``: ``jaxtele.recipes.run``'s (which calls it)."""


class RunContext(NamedTuple):
    """A recipe's run under way (``recipe_run``): ``cfg`` the effective config (the run's seed,
    n_trials and physics), ``n_trials``, ``seed``, ``say`` the run's print function (a no-op when
    silent), ``progress`` (progress lines per group of trials) and ``t0`` its start
    (``time.perf_counter``)."""

    cfg: Config
    n_trials: int
    seed: int
    say: Callable[[str], None]
    progress: bool
    t0: float


def recipe_run(
    experiment: Callable[[RunContext], tuple[dict, dict, dict]],
    message: str,
    physics: str | None = None,
) -> Callable[..., dict]:
    """A recipe module's ``run(cfg, n_trials=None, seed=None, out=None, progress=False,
    print_fn=None) -> results dict`` (``RUN_SIGNATURE``): ``start_run`` (its first line
    ``message.format(cfg=cfg, n_trials=n_trials)``, the run's n_trials; physics: the one the
    experiment runs on whatever the config says, None: the config's), then ``experiment(context)`` -> (its entries of the results dict, trials
    {group: {column: (N,)}} for trials.csv, figures {file name: draw(path)}), then the results dict
    (``header`` and those entries) through ``finish_run``."""

    def run(*args: Any, **kwargs: Any) -> dict:
        call = RUN_SIGNATURE.bind(*args, **kwargs)
        call.apply_defaults()
        cfg, n_trials, seed, out, progress, print_fn = call.args
        t0 = time.perf_counter()
        if physics is not None:
            cfg = cfg.replace(physics=physics)
        first = message.format(cfg=cfg, n_trials=run_args(cfg, n_trials, seed)[0])
        cfg, n_trials, seed, say = start_run(cfg, n_trials, seed, out, print_fn, first)
        entries, trials, figures = experiment(RunContext(cfg, n_trials, seed, say, progress, t0))
        res = header(cfg, n_trials, seed, t0)
        res.update(entries)
        return finish_run(res, t0, cfg, out, trials, figures)

    name = experiment.__module__.rpartition(".")[2]
    run.__module__, run.__qualname__, run.__signature__ = experiment.__module__, "run", RUN_SIGNATURE
    run.__doc__ = f"The {name} experiment (the module docstring of ``{experiment.__module__}``); the results dict."
    return run


def start_run(
    cfg: Config,
    n_trials: int | None,
    seed: int | None,
    out: str | os.PathLike | None,
    print_fn: Callable[[str], None] | None,
    message: str,
) -> tuple[Config, int, int, Callable[[str], None]]:
    """The head of every recipe's ``run``: checks the arguments and the output folder before any
    work, resolves physics "auto" (``jaxtele.engine.config.physics_resolved``, said in one line), prints
    ``message`` through print_fn (None: silent) and sends the progress lines of the run to it;
    returns (the effective cfg: with the run's seed, n_trials and physics; n_trials, seed, say)."""
    n_trials, seed = run_args(cfg, n_trials, seed)
    results.check_out(out)
    out_fn = print_fn or (lambda *a: None)
    progress.send_to(print_fn)
    cfg = resolve_physics(cfg)
    out_fn(message)
    return cfg.replace(seed=seed, n_trials=n_trials), n_trials, seed, out_fn


def run_groups(
    loop: trial.Loop,
    cfg: Config,
    categorical: Mapping[str, tuple],
    groups: Mapping[str, dict],
    keys: jax.Array,
    label: str,
    progress: bool = False,
    reduce: Callable | None = None,
) -> Iterator[tuple[str, Any]]:
    """Each group of a recipe's run on the same trials: yields (group, ``trial.run``'s output) for
    groups {name: values} (categorical values by name, encoded by ``categorical``), keys the trial
    keys, at the config's batch size; progress lines "<label> <group>" when progress."""
    for g, values in groups.items():
        yield (
            g,
            trial.run(
                loop,
                pipeline.encode(categorical, values),
                keys,
                batch_size=cfg.batch_size,
                reduce=reduce,
                progress=f"{label} {g}" if progress else None,
            ),
        )


def finish_run(res: dict, t0: float, cfg: Config, out: str | os.PathLike | None, trials: dict, figures: dict) -> dict:
    """The tail of every recipe's ``run``: the wall time since t0, and with out the run folder
    (``results.write_run``: results.json, trials.csv, the figures {file name: draw(path)})."""
    res["wall_seconds"] = time.perf_counter() - t0
    if out is not None:
        res["out"] = str(results.write_run(out, cfg.name, res, trials, figures))
    return res


def run_args(cfg: Config, n_trials: int | None, seed: int | None) -> tuple[int, int]:
    """(n_trials, seed) of a run: the config's unless given; validated."""
    n_trials = cfg.n_trials if n_trials is None else n_trials
    seed = cfg.seed if seed is None else seed
    if isinstance(n_trials, bool) or not isinstance(n_trials, (int, np.integer)) or n_trials < 1:
        raise ValueError(f"n_trials: expected an integer >= 1, got {n_trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    return int(n_trials), int(seed)


def header(cfg: Config, n_trials: int, seed: int, t0: float) -> dict:
    """The common head of a run's results dict."""
    return {
        "kind": "run",
        "name": cfg.name,
        "experiment": cfg.experiment,
        "config": cfg.replace(seed=int(seed), n_trials=int(n_trials)).as_dict(),
        "seed": int(seed),
        "n_trials": int(n_trials),
        "versions": results.versions(),
        "device": results.device_info(),
        "created": results.now(),
        "provenance": results.provenance(),
        "physics": cfg.physics,
        "wall_seconds": time.perf_counter() - t0,
    }


def trial_conditions(true_goal: ArrayLike, k_end: ArrayLike) -> dict:
    """The per-trial conditions of trials.csv (``jaxtele.engine.results.CONDITION_COLUMNS``) from the
    recorded intended goal true_goal (N, T) int and the last valid step k_end (N,)
    (``jaxtele.engine.report.k_end``): ``goal`` (told at the start), ``goal_final`` (intended at k_end) and
    ``mind_change`` (they differ)."""
    tg = np.asarray(true_goal)
    first = tg[:, 0].astype(np.int64)
    last = tg[np.arange(tg.shape[0]), np.asarray(k_end)].astype(np.int64)
    return {"goal": first, "goal_final": last, "mind_change": first != last}


def metric_columns(
    *metrics: str, labels: Mapping[str, str] = FrozenMap(), units: Mapping[str, str] = FrozenMap()
) -> tuple[tuple[str, str, str], ...]:
    """The columns (key, label, unit) of ``report.metric_table`` for the metrics in order: the label
    from ``labels``, else the key with spaces; the unit from ``units``, else the table of units
    ``report.UNITS`` (none there: a count or a share)."""
    return tuple((m, labels.get(m, m.replace("_", " ")), units.get(m, report.UNITS.get(m, ""))) for m in metrics)


def paired(trials: Mapping[str, Mapping], a: str, b: str, metric: str, alternative: str) -> dict:
    """Paired one-sided t-test of metric between groups a and b (``jaxtele.engine.results.paired_ttest``)."""
    return results.paired_ttest(
        trials[a][metric], trials[b][metric], alternative, name=f"{a} -> {b}", metric=metric, labels=(a, b)
    )
