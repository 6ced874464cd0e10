"""An experiment's closed loop as a pure function of its tunable parameters (runs, sweeps, tuning).

``build(cfg) -> Loop`` records the demonstrations and fits the experiment's model once (the same
seed, the same model and trials as ``jaxtele run``; cached per settings), and returns the
``jaxtele.sim.trial.Loop`` of its recipe (``jaxtele.recipes``); then

    evaluate(loop, values {name: (E,)}, keys (E,), soft=None) -> metrics {name: (E,)}

runs E trial evaluations in one jitted ``vmap`` through the one trial driver
(``jaxtele.sim.trial.evaluate``): evaluation e is trial ``keys[e]`` (``trial_keys``) with the
parameter values ``values[name][e]``. The values are traced, so any set of parameter points shares
one compilation, and with ``soft`` set the whole evaluation is differentiable in them
(``jax.grad`` of ``cost``).

Parameters are named ``table.key`` after the config tables they override (``parameters(cfg)``
lists them with their base values): every float key of ``[arbiter]`` and ``[predictor]`` (e.g.
``arbiter.alpha``, ``arbiter.threshold``, ``arbiter.sigmoid_a``, ``arbiter.alpha_min``,
``predictor.beta``), every ``OperatorParams`` field (``operator.delay``, ...) and every
``DeviceParams`` field of the configured device (``device.noise_std``, ...), and where the config's
task uses paper 001's skeleton (``[task] skeleton = true``) the residual's variances
``task.skeleton_bias_var`` / ``task.skeleton_noise_var`` (``jaxtele.sim.skeleton.PARAMETERS``). A recipe's categorical
parameters (``arbiter.method`` of pointing: "none", "sigmoid", "step") take their names and enter
the loop as their index, so they too share one compilation. ``physics`` changes the compiled
function: it is the one *static* parameter (``STATIC``); a sweep over it builds one loop per value.

Which gradient. With ``Soft(belief_gradient=True)`` ``jax.grad`` gives the exact gradient of the
soft cost (it matches its finite differences, see the tests). Over the long closed loops of the
experiments it is useless, though: the belief is nearly a switch in the observed path (the
paper-001 posterior accumulates hundreds of log-likelihood terms, so one position can flip it),
and the product of these sensitivities over hundreds of steps explodes (measured: 1e25 on the
pointing task with the depth-camera device). The default, ``belief_gradient=False``, cuts that
one path (a ``stop_gradient`` on the positions the predictor sees) and keeps every other one:
the parameters' effect on the belief (beta), on alpha, on the command and, through the operator
and the physics, on the path and the cost. It is a biased but stable descent direction;
``experiments/tune_vs_grid.py`` compares it with finite differences of the full simulator.
Gradients flow through the kinematic physics; jaxtele tunes on the kinematic path and checks its
gradient against finite differences of the MJX simulator.

The cost of a trial (lower is better): ``completion_time + path_weight * path_length`` (hard; a
timeout counts as the horizon) and its soft counterpart from the soft metrics (``cost``).

Artefacts and reuse. ``fit(cfg) -> Fit(model, settings, demos)`` is the fit ``build`` uses (cached
per settings in this process and, with its demonstrations, in the user's cache folder:
``jaxtele.engine.cache``, so a second identical run, sweep or tuning reads the fit instead of fitting). Every results folder of a run gets the fitted model (``model/``, an orbax checkpoint
of ``jaxtele.core.checkpoint`` whose metadata holds the experiment, the settings and the fit's
description) and the demonstrations it was fitted on (``demos.npz``, ``jaxtele.demos/1``): the
writer ``save_artefacts`` is registered with ``jaxtele.engine.results.add_writer``. ``[model] path`` (a run
folder or its ``model/``) skips the fit: the same seed then gives the same trials with the saved
model; ``[demos] path`` fits on given demonstrations. ``[predictor] builder`` / ``[arbiter] builder``
replace the experiment's predictor / arbiter (``jaxtele.engine.registry.resolve``); the tables'
``params`` add traced parameters (``predictor.<name>``, ``arbiter.<name>``).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate, checkpoint
from jaxtele.core.static import FrozenMap
from jaxtele.engine import cache, config, progress, registry, results
from jaxtele.sim import demos as sim_demos
from jaxtele.sim import operators as ops
from jaxtele.sim import skeleton, trial
from jaxtele.sim.position_loop import position_loop
from jaxtele.sim.tasks import Task
from jaxtele.sim.trial import Loop, Soft

__all__ = [
    "Soft",
    "Loop",
    "build",
    "parameters",
    "evaluate",
    "cost",
    "trial_keys",
    "seed_keys",
    "STATIC",
    "categorical",
    "encode",
    "n_steps",
    "check_values",
    "metric_names",
    "Fit",
    "fit",
    "load_model",
    "save_artefacts",
    "Builders",
    "builders_of",
    "trial_goals",
    "MODEL_DIR",
    "DEMOS_FILE",
    "supported_physics",
    "check_physics",
    "resolved_physics",
    "check_demos_for_task",
    "workspace_extent",
    "demos_extent",
    "DEMOS_SCALE_RANGE",
]

MODEL_DIR = "model"
DEMOS_FILE = "demos.npz"

STATIC = ("physics",)


def categorical(cfg: config.Config) -> FrozenMap:
    """{name: choices} of the config's categorical parameters."""
    return registry.get(cfg.experiment).categorical


def parameters(cfg: config.Config) -> dict:
    """{name: base value} of the traced parameters of a config (see the module docstring)."""
    cats = categorical(cfg)
    base = {}
    for table in ("arbiter", "predictor"):
        if table not in cfg.tables:  # a recipe's own loop (ear: build_loop) reads its traced keys only
            continue
        for k, field in cfg.schema[table].items():
            name = f"{table}.{k}"
            if field.type is float:
                base[name] = float(getattr(cfg.tables[table], k))
            elif name in cats:
                base[name] = float(cats[name].index(getattr(cfg.tables[table], k)))
        for k, v in cfg.tables[table].params.items():
            base[f"{table}.{k}"] = float(v)
    for name in registry.get(cfg.experiment).traced:
        table, _, k = name.partition(".")
        v = getattr(cfg.tables[table], k)
        base[name] = float(cats[name].index(v)) if name in cats else float(v)
    if "operator" in cfg.tables:
        base.update(trial.parameter_defaults(config.operator_params(cfg), config.device_params(cfg)))
    if getattr(cfg.task, "skeleton", False):
        base.update({name: float(getattr(cfg.task, name.partition(".")[2])) for name in skeleton.PARAMETERS})
    return base


def encode(cats: Mapping[str, tuple], values: dict) -> dict:
    """Values with the names of categorical parameters replaced by their indices."""
    out = {}
    for name, v in values.items():
        if name in cats:
            arr = np.asarray(v)
            if arr.dtype.kind in "US":
                bad = sorted(set(arr.ravel().tolist()) - set(cats[name]))
                if bad:
                    raise ValueError(f"values[{name!r}]: expected one of {tuple(cats[name])}, got {bad}")
                v = np.vectorize(lambda s: float(cats[name].index(s)), otypes=[float])(arr)
        out[name] = v
    return out


def seed_keys(cfg: config.Config, seed: int | None = None) -> tuple:
    """The split of the seed's key: (k_model, ..., k_trials), ``key_split`` keys of the recipe."""
    seed = cfg.seed if seed is None else int(seed)
    return tuple(jax.random.split(jax.random.PRNGKey(seed), registry.get(cfg.experiment).key_split))


def trial_keys(cfg: config.Config, start: int, n: int, seed: int | None = None) -> jax.Array:
    """(n,) keys of trials start .. start + n - 1 of the experiment's trial stream: trial i is
    trial i of ``jaxtele run`` with the same seed (the same scene and operator noise)."""
    return trial.trial_keys(seed_keys(cfg, seed)[-1], start, n)


def n_steps(cfg: config.Config, task: Task) -> int:
    """Control steps per trial: ``n_steps`` of the config, or the task's timeout / dt."""
    return cfg.n_steps or max(1, int(round(task.timeout / trial.ControlParams().dt)))


_DEMOS_OF: dict = {}


@functools.lru_cache(maxsize=8)
def fitted(experiment: str, seed: int, task: Task, demos: sim_demos.Demos | None, model_table: Any) -> tuple[Any, dict]:
    """(model, settings): the recipe's fit, once per (experiment, seed, task, demos, model) settings
    (the typed config tables hash by value): in this process, and across processes through the
    fit cache of the user's cache folder (``jaxtele.engine.cache``: keyed by these arguments by value,
    a demonstrations file they name, and the versions), unless ``jaxtele.engine.cache.refitting()``."""
    args = (experiment, seed, task, demos, model_table)
    key, description = cache.fit_key(*args)
    entry = None if cache.refit_requested() else cache.lookup(key)
    if entry is not None:
        progress.say(f"model: read from the fit cache {entry.path} (no fit; --refit fits again)")
        _keep_demos(args, entry.demos)
        return entry.model, entry.settings
    recipe = registry.get(experiment)
    k_model = jax.random.split(jax.random.PRNGKey(seed), recipe.key_split)[0]
    with progress.collect_demos() as got:
        model, settings = recipe.fit(k_model, demos, model_table, task)
    _keep_demos(args, got[-1] if got else None)
    if cache.store(key, description, model, settings, got[-1] if got else None) is None and cache.fit_cache_on():
        progress.say(f"model: not cached (a {type(model).__name__} cannot be saved as a jaxtele.core.checkpoint)")
    return model, settings


def _keep_demos(args, demos) -> None:
    if demos is None:
        return
    _DEMOS_OF[args] = demos
    while len(_DEMOS_OF) > 8:
        _DEMOS_OF.pop(next(iter(_DEMOS_OF)))


class Fit(NamedTuple):
    """A config's fitted model: model (a pytree), settings (dict, the builders' static values),
    demos (``jaxtele.sim.demos.Demos`` it was fitted on, None for a loaded model), source:
    "fitted" or the checkpoint's path."""

    model: Any
    settings: dict
    demos: Any
    source: str


def _model_dir(path: str) -> str:
    p = os.path.abspath(os.fspath(path))
    if os.path.isdir(os.path.join(p, MODEL_DIR)):
        return os.path.join(p, MODEL_DIR)
    return p


def load_model(path: str | os.PathLike, experiment: str | None = None) -> tuple[Any, dict, dict]:
    """(model, settings, metadata) of a saved model: a run folder or its ``model/`` checkpoint.
    experiment: refuse a model of another experiment (ValueError)."""
    d = _model_dir(path)
    try:
        model, meta = checkpoint.load(d)
    except ValueError as e:
        raise ValueError(f"[model] path: {path}: {e}") from None
    if experiment is not None and meta.get("experiment") != experiment:
        raise ValueError(
            f"[model] path: {path} holds a model of experiment {meta.get('experiment')!r}, not {experiment!r}"
        )
    return model, dict(meta.get("settings", {})), meta


# OUR VALUE: a decade either way between the demonstrations' extent and the task's workspace; a
# unit slip is a factor of 100 (centimetres) or 1000 (millimetres), a demonstration set that
# covers part of the workspace stays well within it
DEMOS_SCALE_RANGE = (0.1, 10.0)
# OUR VALUE: scenes sampled to measure a task's workspace (its goals and start positions)
WORKSPACE_SCENES = 64


def workspace_extent(task: Task, n_scenes: int = WORKSPACE_SCENES) -> float:
    """The diagonal [m] of the bounding box of the goals and the active arm's start positions of
    n_scenes scenes of the task (scenes from a fixed key): the size its demonstrations should span."""
    keys = jax.random.split(jax.random.PRNGKey(0), int(n_scenes))
    samples = jax.vmap(task.sample)(keys)
    goals = np.asarray(samples.goals, np.float64).reshape(-1, 3)
    starts = np.asarray(samples.ee_start, np.float64)[np.arange(keys.shape[0]), np.asarray(samples.arm)]
    pts = np.concatenate([goals, starts])
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def demos_extent(demos: sim_demos.Demos) -> float:
    """The diagonal of the bounding box of a Demos' valid positions (its own units)."""
    T = demos.positions.shape[1]
    valid = np.arange(T)[None, :] < np.asarray(demos.lengths)[:, None]
    pts = np.asarray(demos.positions, np.float64)[valid]
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def check_demos_for_task(demos: sim_demos.Demos, task: Task, where: str = "[demos] path") -> None:
    """Refuse (ValueError naming where) demonstrations recorded for another task (their ``task``
    names a built-in experiment's task, ``jaxtele.engine.registry.builtin()``, other than
    ``task.name``; a name of one's own is the user's to choose) or at another scale: the extent of their
    positions outside ``DEMOS_SCALE_RANGE`` times the task's workspace (``workspace_extent``), as
    positions in millimetres or centimetres instead of metres are."""
    if demos.task != task.name and demos.task in registry.builtin():
        raise ValueError(
            f"{where}: the demonstrations were recorded for the {demos.task!r} task, not for this "
            f"experiment's {task.name!r} task (record them for it, or name it in "
            f"jaxtele.sim.demos.from_arrays(task={task.name!r}))"
        )
    found, expected = demos_extent(demos), workspace_extent(task)
    ratio = found / expected if expected > 0 else float("inf")
    low, high = DEMOS_SCALE_RANGE
    if not low <= ratio <= high:
        unit = {3: " (millimetres?)", 2: " (centimetres?)"}.get(int(np.round(np.log10(ratio)))) if ratio > 0 else ""
        raise ValueError(
            f"{where}: the demonstrations' positions span {found:.4g} (the diagonal of their bounding "
            f"box), {ratio:.3g} times the {task.name} task's workspace of {expected:.3g} m{unit or ''}; "
            f"expected positions in metres in the task's base frame (within {low:g}-{high:g} times "
            f"its workspace)"
        )


def _checked_demos_file(cfg: config.Config, task) -> None:
    path = getattr(cfg.demos, "path", "") if "demos" in cfg.tables else ""
    if not path or not os.path.isfile(path):
        return
    try:
        with np.load(path, allow_pickle=False) as z:
            schema = str(z["schema"]) if "schema" in z.files else ""
    except (OSError, ValueError):
        return  # not an npz: the recipe's own reader says what is wrong
    if schema != sim_demos.SCHEMA:
        return  # a recipe's own demonstration format (ear)
    check_demos_for_task(sim_demos.load_demos(path), task, where=f"[demos] path: {path}")


def fit(cfg: config.Config, task: Task | None = None) -> Fit:
    """The fitted model of a config: loaded from ``[model] path`` when set, else the recipe's fit
    (on ``[demos] path`` or recorded demonstrations; cached per settings). Demonstrations of
    ``[demos] path`` are checked against the task first (``check_demos_for_task``)."""
    if task is None:
        task = registry.get(cfg.experiment).make_task(cfg)
    if not cfg.model.path:
        _checked_demos_file(cfg, task)
    if cfg.model.path:
        model, settings, _ = load_model(cfg.model.path, cfg.experiment)
        progress.say(f"model: read from {_model_dir(cfg.model.path)} (no fit)")
        return Fit(model, settings, None, _model_dir(cfg.model.path))
    key = (cfg.experiment, int(cfg.seed), task, cfg.demos, cfg.model)
    model, settings = fitted(*key)
    return Fit(model, settings, _DEMOS_OF.get(key), "fitted")


class Builders(NamedTuple):
    """The builders a closed loop takes from its config (``Loop``'s fields of the same names)."""

    make_predictor: Callable | None
    make_arbiter: Callable | None
    make_assistant: Callable | None


def builders_of(cfg: config.Config) -> Builders:
    """(make_predictor, make_arbiter, make_assistant) of a config: the recipe's, or the
    ``[predictor] builder`` / ``[arbiter] builder`` it names."""
    recipe = registry.get(cfg.experiment)
    pred, arb = recipe.make_predictor, recipe.make_arbiter
    if "predictor" not in cfg.tables:  # a recipe's own loop (build_loop)
        return Builders(pred, arb, recipe.make_assistant)
    named = []
    for section, own, builtins, arguments in (
        ("predictor", pred, registry.PREDICTORS, ("loop", "sample", "values", "soft")),
        ("arbiter", arb, registry.ARBITERS, ("loop", "values", "soft")),
    ):
        spec = getattr(cfg, section).builder
        where = f"{cfg.source}: [{section}] builder"
        named.append(
            registry.resolve(spec, builtins, where=where, base_dir=cfg.base_dir, arguments=arguments) if spec else own
        )
    return Builders(named[0], named[1], recipe.make_assistant)


def _fit_description(cfg: config.Config) -> dict:
    d = cfg.as_dict()
    return {
        "experiment": cfg.experiment,
        "seed": int(cfg.seed),
        "task": d["task"],
        "demos": d["demos"],
        "model": d["model"],
    }


def save_artefacts(doc: dict, folder: str | os.PathLike) -> list:
    """The ``jaxtele.engine.results.add_writer`` writer of runs: the fitted model of the run's config
    (``model/``, no new fit: the fit ``build`` cached) and its demonstrations (``demos.npz``) into
    folder. Returns the names written (nothing for sweeps and tuning, or where the config's fit is
    not in this process: a run that loaded its model keeps the model it loaded)."""
    if doc.get("kind", "run") != "run" or "config" not in doc:
        return []
    cfg = config.validate(doc["config"], doc.get("name", "config"))
    if cfg.model.path:
        model, settings, meta = load_model(cfg.model.path, cfg.experiment)
        demos, fit_info = None, {**meta.get("fit", {}), "loaded_from": _model_dir(cfg.model.path)}
    else:
        key = (cfg.experiment, int(cfg.seed), registry.get(cfg.experiment).make_task(cfg), cfg.demos, cfg.model)
        model, settings = fitted(*key)
        demos, fit_info = _DEMOS_OF.get(key), _fit_description(cfg)
    names = []
    checkpoint.save(
        os.path.join(os.fspath(folder), MODEL_DIR),
        model,
        metadata=results.to_json({"experiment": cfg.experiment, "settings": dict(settings), "fit": fit_info}),
    )
    names.append(MODEL_DIR)
    if demos is not None:
        sim_demos.save_demos(os.path.join(os.fspath(folder), DEMOS_FILE), demos)
        names.append(DEMOS_FILE)
    return names


results.add_writer(save_artefacts)


def build(cfg: config.Config, *, physics: str | None = None, delay_steps: int = 0) -> Loop:
    """The closed loop of a validated config (``jaxtele.engine.config.load``); physics overrides the
    config's. The operator's delay buffer holds the config's delay plus reaction time (at least
    ``operators.MAX_DELAY_STEPS`` and ``delay_steps`` steps): a long delay grows the buffer, it is
    never capped. The config's operator and device parameters are checked (``operators.validate``)
    before anything is fitted. Fits the model (cached per settings)."""
    if not isinstance(cfg, config.Config):
        raise ValueError(f"cfg: expected a validated config (jaxtele.engine.config.load), got {type(cfg).__name__}")
    if physics is not None:
        cfg = cfg.replace(physics=physics if physics == "auto" else trial.check_physics(physics))
    cfg = resolved_physics(cfg)
    control = trial.ControlParams()
    op = config.operator_params(cfg)
    try:
        ops.validate(op)
        if "operator" in cfg.tables:
            ops.validate(config.device_params(cfg))
    except ValueError as e:
        raise ValueError(f"{cfg.source}: [operator] {e}") from None
    buffer = max(ops.MAX_DELAY_STEPS, ops.delay_steps(op, control.dt), int(delay_steps))
    recipe = registry.get(cfg.experiment)
    builders = builders_of(cfg)
    task = recipe.make_task(cfg)
    model, settings, _, _ = fit(cfg, task)
    control, steps = (control, n_steps(cfg, task)) if recipe.make_control is None else recipe.make_control(cfg, task)
    trial.check_physics_timestep(task, cfg.physics, control)
    progress.say(
        f"closed loop ready ({cfg.physics} physics); the first batch of trials compiles it"
        + (" (tens of seconds on a CPU)" if cfg.physics == "mjx" else "")
    )
    return Loop(
        task=task,
        physics=cfg.physics,
        n_steps=steps,
        control=control,
        **builders._asdict(),
        base=FrozenMap(parameters(cfg)),
        model=model,
        settings=FrozenMap({**settings, "experiment": cfg.experiment}),
        operator=ops.human(buffer) if recipe.make_operator is None else recipe.make_operator(task, buffer),
        build=recipe.build_loop or position_loop,
    )


def supported_physics(experiment: str) -> tuple:
    """The physics an experiment's loop runs on: its recipe's ``physics``, or every physics of the
    position loop (``jaxtele.sim.trial.PHYSICS``)."""
    return tuple(registry.get(experiment).physics or trial.PHYSICS)


def check_physics(cfg: config.Config) -> None:
    """Refuse a config whose physics (other than "auto") its experiment does not run on, with
    the list it does (ValueError)."""
    ok = supported_physics(cfg.experiment)
    if cfg.physics != "auto" and cfg.physics not in ok:
        raise ValueError(
            f"physics: the {cfg.experiment} experiment runs on {' or '.join(map(repr, ok))} physics "
            f"(or 'auto'), not {cfg.physics!r}"
        )


def resolved_physics(cfg: config.Config) -> config.Config:
    """cfg with its physics checked (``check_physics``) and "auto" resolved
    (``jaxtele.engine.config.physics_resolved``) to one the experiment runs on: where "auto" gives a
    physics the experiment has no loop for (MJX on an accelerator), its first supported one."""
    check_physics(cfg)
    auto = cfg.physics == "auto"
    cfg = config.physics_resolved(cfg)
    ok = supported_physics(cfg.experiment)
    if auto and cfg.physics not in ok:
        progress.say(f"physics auto -> {ok[0]} (the {cfg.experiment} experiment runs on {', '.join(ok)} only)")
        cfg = cfg.replace(physics=ok[0])
    return cfg


def check_values(target: Loop | config.Config, values: dict, *, max_delay_steps: int = 0) -> None:
    """Range-check concrete parameter values {name: () or (E,)} before any trial runs, with the one
    definition of each range: the config schema's check for ``arbiter.*`` / ``predictor.*`` / ``task.*`` and
    ``operators.validate`` for ``operator.*`` / ``device.*`` (including the delay buffer).
    target: a Loop (its base values and operator buffer) or a Config (its parameters, and the
    buffer ``build`` would give it, at least max_delay_steps). Traced values are not checked."""
    if not all(_validate.is_concrete(v) for v in values.values()):
        return
    if isinstance(target, config.Config):
        exp, base, dt = target.experiment, parameters(target), trial.ControlParams().dt
        buffer = max(ops.MAX_DELAY_STEPS, ops.delay_steps(config.operator_params(target), dt), int(max_delay_steps))
    else:
        exp, base, dt = target.settings.get("experiment"), target.base, target.control.dt
        buffer = target.operator.max_delay_steps
    cats, schema = (registry.get(exp).categorical, registry.get(exp).schema) if exp else ({}, {})
    traced = registry.get(exp).traced if exp else ()
    for name, v in values.items():
        table, _, key = name.partition(".")
        if name in cats or (table not in ("arbiter", "predictor", "task") and name not in traced) or exp is None:
            continue
        arr = np.asarray(v, dtype=float).ravel()
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"values[{name!r}]: expected finite values, got {arr[~np.isfinite(arr)][:3].tolist()}")
        field = schema.get(table, {}).get(key)
        for x in [] if field is None or field.check is None else np.unique(arr):
            msg = field.check(float(x))
            if msg:
                raise ValueError(f"values[{name!r}]: {msg}, got {float(x)}")
    unknown = sorted(set(values) - set(base))
    if unknown:
        raise ValueError(f"values: unknown parameter(s) {unknown} (known: {', '.join(base)})")
    full = {k: np.asarray(values.get(k, b), dtype=float) for k, b in base.items()}
    if "operator.delay" not in full:  # a loop without the simulated operator of jaxtele.sim.operators
        return
    op, dev = trial.operator_values(full)
    try:
        ops.validate(op, dt=dt, max_delay_steps=buffer)
        ops.validate(dev)
    except ValueError as e:
        raise ValueError(f"values: {e}") from None


def trial_goals(loop: Loop, keys: ArrayLike) -> np.ndarray:
    """(E,) int: the goal the operator is told in each trial keys (E,) (the scene's draw, as the
    trial driver samples it from the key), without running the trials: the ``goal`` condition
    column of sweeps' and tuning's trials.csv."""
    keys = jnp.asarray(keys)
    return np.asarray(_goals_jit(loop.task, keys)).astype(np.int64)


@functools.partial(jax.jit, static_argnames=("task",))
def _goals_jit(task, keys):
    return jax.vmap(lambda k: task.sample(jax.random.split(k)[0]).goal_index)(keys)


def metric_names(loop: Loop) -> tuple:
    """The names of the per-trial metrics of a loop's trials (traced, nothing runs; once per loop:
    tracing a closed loop takes seconds, and every sweep of a config asks)."""
    return _metric_names(loop)


@functools.lru_cache(maxsize=8)
def _metric_names(loop: Loop) -> tuple:
    keys = trial.trial_keys(jax.random.PRNGKey(0), 0, 1)
    shapes = jax.eval_shape(lambda k: trial.evaluate_traced(loop, trial.full_values(loop, {}, 1), k), keys)
    return tuple(sorted(shapes))


def evaluate(
    loop: Loop,
    values: dict,
    keys: ArrayLike,
    soft: Soft | None = None,
    *,
    path_weight: float = 0.0,
    with_records: bool = False,
) -> dict[str, jax.Array]:
    """Metrics {name: (E,)} of E evaluations: trial keys[e] at the parameter values[name][e]
    (each (E,) or () for all; parameters not given take the config's base value; categorical
    ones may be given by name). With soft set, adds the soft metrics and ``soft_cost``. Jitted
    (the loop and soft are static)."""
    cats = registry.get(loop.settings["experiment"]).categorical if "experiment" in loop.settings else {}
    values = encode(cats, values)
    check_values(loop, values)
    return trial.evaluate(loop, values, keys, soft, path_weight=path_weight, with_records=with_records)


def cost(loop: Loop, values: dict, keys: ArrayLike, soft: Soft, *, path_weight: float = 0.0) -> jax.Array:
    """Mean soft cost () over the trials keys (B,) at ONE parameter point values {name: ()}: the
    objective of gradient tuning (differentiable in values; not jitted, call it inside jit, where
    ``soft.belief_gradient`` may be a traced bool: both gradients from one compiled program)."""
    keys = jnp.asarray(keys)
    full = trial.full_values(loop, values, keys.shape[0])
    return jnp.mean(trial.evaluate_traced(loop, full, keys, soft, path_weight=path_weight)["soft_cost"])
