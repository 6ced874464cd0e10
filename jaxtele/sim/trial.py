"""jaxtele's one trial driver: closed-loop trials, thousands at once, whatever the loop.

Every closed-loop trial of the project (experiments, sweeps, tuning, the demo, benchmarks,
demonstrations) runs through ``evaluate`` (one jitted vmap) and ``run`` (the same, in padded chunks:
``map_chunks`` is the one chunker). The driver knows no experiment: a ``Loop`` names its closed loop
by a builder, ``loop.build(loop, sample, values, soft) -> ClosedLoop(init, step, metrics, finish)``
(``jaxtele.sim.closed_loop``), and the driver only vmaps a ``lax.scan`` of its step and calls its
metrics. The default builder is the position loop (``jaxtele.sim.position_loop``: operator ->
predictor -> assistant -> arbiter -> plant as named stages); plants are one table
(``jaxtele.sim.plants.PLANTS``).

The driver
----------
A ``Loop`` is the static part of a batch of trials: the task, the plant, the number of steps, the
control settings, the operator, the fitted model, the loop's builder ``build`` and the position
loop's three builders,

    make_predictor(loop, sample, values, soft) -> Predictor      (runs inside vmap: traced goals)
    make_arbiter(loop, values, soft) -> Arbiter
    make_assistant(loop, values) -> assistant(sample, operator_cmd (3,), ee (3,)) -> (G, 3)

and ``base``, the default value of every traced parameter, named ``table.key``: ``operator.*``
(``OperatorParams`` fields), ``device.*`` (``DeviceParams`` fields) and whatever the builders read
(``arbiter.alpha``, ``predictor.beta``, ...). A Loop hashes by value (``jaxtele.core.static``): rebuilt
from the same settings and model arrays it reuses the compiled trials.

    evaluate(loop, values {name: (E,) or ()}, keys (E,), soft=None) -> metrics {name: (E,)}

runs evaluation e = trial ``keys[e]`` at the parameter values ``values[name][e]``: it splits the key
into the scene's and the loop's (the operator's), samples the scene, builds the closed loop from the
values, scans its step ``loop.n_steps`` times and computes its metrics, plus the cost
``completion_time + path_weight * path_length`` (and ``soft_cost`` with soft), all in one jitted vmap
whose values are traced (any set of points, one compilation; differentiable in the values with
``soft``). The groups of an experiment are value dicts evaluated on the same keys, so they share
their trials (the same scenes and the same operator noise) by construction. ``trial_keys(key, start, n)`` gives the keys of a trial
stream: trial i is ``fold_in(key, i)`` whatever the batch size.

``run_trials(key, task, operator_params, predictor_fn, arbiter, n_trials, ...)`` is the front for
hand-built pieces of the position loop (a predictor function of the sample, an arbiter object): it
wraps them into a Loop and calls ``run``. Reuse the same predictor_fn, arbiter and assistant
objects to reuse the compiled function (a fresh lambda compiles again).

Soft trials (``Soft(sharpness, gamma, temperature, belief_gradient)``): where the loop decides
hard, a smooth stand-in (the arbiters' sigmoid switches and belief-weighted assist, soft-DTW, the
soft metrics of ``jaxtele.sim.metrics.soft``). With ``belief_gradient=False`` (the default for
tuning) the gradient through the belief's dependence on the observed path is cut (a
``stop_gradient`` on the positions the predictor sees; see ``jaxtele.engine.pipeline``).

The position loop's pieces (``TrialRecord``, ``run_trial``, ``goal_assistant``, ...) and the plants'
(``Plant``, ``PLANTS``, ``ControlParams``, ...) are importable from here too.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import DTypeLike
from tqdm import tqdm

from jaxtele.core import _validate
from jaxtele.core.static import FrozenMap, static_dataclass
from jaxtele.sim import operators as ops
from jaxtele.sim.plants import (
    PHYSICS,
    PLANTS,
    POSE_TRACKS,
    ControlParams,
    Plant,
    check_physics,
    check_physics_timestep,
    joint_kinematic_plant,
    kinematic_plant,
    mjx_plant,
    pose_tracks,
)
from jaxtele.sim.position_loop import (
    TrialRecord,
    goal_assistant,
    joint_blend_step,
    moved_sample,
    operator_values,
    parameter_defaults,
    position_loop,
    run_trial,
)
from jaxtele.sim.tasks import Task, TaskSample

__all__ = [
    "ControlParams",
    "TrialRecord",
    "Soft",
    "Loop",
    "Plant",
    "PLANTS",
    "PHYSICS",
    "run_trial",
    "evaluate",
    "run",
    "map_chunks",
    "trial_keys",
    "run_trials",
    "goal_assistant",
    "operator_values",
    "parameter_defaults",
    "check_physics_timestep",
    "check_physics",
    "full_values",
    "evaluate_traced",
    "compiled_loops",
    "kinematic_plant",
    "mjx_plant",
    "joint_kinematic_plant",
    "joint_blend_step",
    "pose_tracks",
    "moved_sample",
    "POSE_TRACKS",
]


class Soft(NamedTuple):
    """Smoothing of soft trials: sharpness of the arbiters' sigmoid switches (1/unit of the switched
    quantity), gamma of the predictor's soft-DTW (m^2), temperature of the soft success margin (m);
    belief_gradient: differentiate through the belief's dependence on the observed path too (a
    bool; inside a caller's jit it may be a traced bool, e.g. to compare both gradients with one
    compiled program: ``evaluate_traced`` and ``jaxtele.engine.pipeline.cost``, not the jitted ``evaluate``)."""

    sharpness: float = 50.0
    gamma: float = 1e-3
    temperature: float = 0.005
    belief_gradient: bool = False


# ----------------------------------------------------------------------------- the driver


@static_dataclass
class Loop:
    """The static part of a batch of closed-loop trials (see the module docstring).

    task: the scenes' sampler (``task.sample(key) -> sample``; with given samples, whatever the
    loop's builder reads); physics: a key of ``PLANTS``; n_steps; control: ControlParams;
    make_predictor, make_arbiter, make_assistant: the position loop's builders (a loop of its own
    may leave them None); base: FrozenMap {name: float}, every traced parameter with its default;
    model: the fitted model (a pytree of arrays) the builders read; settings: FrozenMap of static
    settings for the builders; operator: the simulated operator (``operators.human()``); build: the
    closed loop's builder ``build(loop, sample, values, soft) -> jaxtele.sim.closed_loop.ClosedLoop``,
    by default the position loop (``position_loop``).
    """

    task: Any
    physics: str
    n_steps: int
    control: ControlParams
    make_predictor: Callable | None = None
    make_arbiter: Callable | None = None
    make_assistant: Callable | None = None
    base: FrozenMap = FrozenMap()
    model: Any = None
    settings: FrozenMap = FrozenMap()
    operator: Any = None
    build: Callable = position_loop

    @property
    def names(self) -> tuple:
        """The traced parameters' names."""
        return tuple(self.base)


def _one(loop: Loop, values: dict, key, sample, soft: Soft | None, path_weight: float, with_records: bool):
    k_operator = jax.random.split(key)[1]  # the first split is the scene's (sample_scenes)
    cl = loop.build(loop, sample, values, soft)
    _, rec = lax.scan(cl.step, cl.init(k_operator), jnp.arange(loop.n_steps))
    if cl.finish is not None:
        rec = cl.finish(rec)
    m = dict(cl.metrics(rec))
    m["cost"] = m["completion_time"] + path_weight * m["path_length"]
    if soft is not None:
        m["soft_cost"] = m["soft_completion_time"] + path_weight * m["soft_path_length"]
    return (m, rec, sample) if with_records else m


def evaluate_traced(
    loop: Loop,
    values: dict,
    keys: jax.Array,
    soft: Soft | None = None,
    *,
    path_weight: float | jax.Array = 0.0,
    with_records: bool = False,
    samples: TaskSample | None = None,
) -> dict | tuple:
    """``evaluate`` (the same arguments) without jit or checks, for use inside a caller's jit /
    grad: values are the full (E,) arrays of every name of ``loop.base`` (``full_values``)."""
    if samples is None:
        samples = sample_scenes(loop.task, keys)
    return jax.vmap(lambda v, k, s: _one(loop, v, k, s, soft, path_weight, with_records))(values, keys, samples)


# path_weight is traced: runs that differ only in it (a sweep's or a tuning run's cost) share a program
_evaluate_jit = jax.jit(evaluate_traced, static_argnames=("loop", "soft", "with_records"))


def sample_scenes(task: Task, keys: jax.Array) -> TaskSample:
    """The TaskSamples (E,) of trial keys (E,): the scenes the trials run (each key's first split)."""
    return jax.vmap(lambda k: task.sample(jax.random.split(k)[0]))(keys)


# evaluate samples the scenes in a program of their own (one per task and batch, whatever the loop)
# and always runs the closed loop on given scenes: hand-made cases (samples=...) and sampled trials
# then share one compiled loop per shape
_sample_jit = jax.jit(sample_scenes, static_argnames=("task",))


def compiled_loops() -> int:
    """How many compiled batches of trials the driver holds (one per loop, smoothing, batch shape)."""
    return _evaluate_jit._cache_size()


def full_values(loop: Loop, values: dict, n: int, dtype: DTypeLike | None = None) -> dict:
    """Every traced parameter as an (n,) array: the given values, the base for the rest."""
    unknown = sorted(set(values) - set(loop.base))
    if unknown:
        raise ValueError(f"values: unknown parameter(s) {unknown} (known: {', '.join(loop.base)})")
    dtype = jnp.result_type(float) if dtype is None else dtype
    return {k: jnp.broadcast_to(jnp.asarray(values.get(k, b), dtype), (n,)) for k, b in loop.base.items()}


def evaluate(
    loop: Loop,
    values: dict,
    keys: jax.Array,
    soft: Soft | None = None,
    *,
    path_weight: float = 0.0,
    with_records: bool = False,
    samples: TaskSample | None = None,
) -> dict | tuple:
    """Metrics {name: (E,)} of E evaluations: trial keys[e] at the parameter values[name][e]
    (each (E,) or () for all; parameters not given take ``loop.base``'s value). With soft, adds
    the soft metrics and ``soft_cost``. With with_records, returns (metrics, records, samples).
    samples: optional TaskSamples (E,) used instead of sampling the scenes (hand-made cases)."""
    if not isinstance(loop, Loop):
        raise ValueError(f"loop: expected a jaxtele.sim.trial.Loop, got {type(loop).__name__}")
    if not callable(loop.build):
        raise ValueError(
            f"loop.build: expected a builder (loop, sample, values, soft) -> ClosedLoop, got {loop.build!r}"
        )
    keys = jnp.asarray(keys)
    if keys.ndim != 2 or keys.shape[-1] != 2 or keys.dtype != jnp.uint32:
        raise ValueError(f"keys: expected (E, 2) uint32 PRNG keys (trial_keys), got {keys.shape} {keys.dtype}")
    if samples is None:
        samples = _sample_jit(loop.task, keys)
    return _evaluate_jit(
        loop=loop,
        values=full_values(loop, values, keys.shape[0]),
        keys=keys,
        soft=soft,
        path_weight=float(path_weight),
        with_records=bool(with_records),
        samples=samples,
    )


def map_chunks(
    fn: Callable, n: int, size: int, *, multiple: int = 1, post: Callable | None = None, progress: str | None = None
) -> Any:
    """The one chunker: ``fn(idx)`` on padded index chunks of ``size`` (rounded up to a multiple of
    ``multiple``; the last chunk repeats its first index, so every call has the compiled shape),
    each output (a pytree with leading axis size) cut to its valid rows, passed through
    ``post(out, start, stop)`` when given, and concatenated (NumPy). progress: a tqdm label or None."""
    n = _validate.positive_int("n", n)
    size = _validate.positive_int("size", size)
    size = -(-min(size, n) // multiple) * multiple
    bar = tqdm(total=n, desc=progress, unit="trial", leave=False, delay=2.0) if progress else None
    outs = []
    try:
        for start in range(0, n, size):
            stop = min(start + size, n)
            idx = np.arange(start, start + size)
            idx = np.where(idx < stop, idx, start)
            out = jax.tree.map(lambda x: np.asarray(x)[: stop - start], fn(idx))
            outs.append(out if post is None else post(out, start, stop))
            if bar is not None:
                bar.update(stop - start)
    finally:
        if bar is not None:
            bar.close()
    if len(outs) == 1:
        return outs[0]
    return jax.tree.map(lambda *xs: np.concatenate(xs), *outs)


def run(
    loop: Loop,
    values: dict,
    keys: jax.Array,
    *,
    batch_size: int,
    soft: Soft | None = None,
    path_weight: float = 0.0,
    with_records: bool = False,
    reduce: Callable | None = None,
    samples: TaskSample | None = None,
    progress: str | None = None,
    multiple: int = 1,
) -> Any:
    """``evaluate`` in chunks of ``batch_size`` (one compilation): metrics {name: (E,)} NumPy.
    values: {name: (E,) or ()}. With with_records: (metrics, records, samples); with ``reduce``
    (records, samples, metrics of a chunk -> pytree), records are kept per chunk only and
    (metrics, reduced) is returned. multiple: chunks padded to a multiple of it (``map_chunks``;
    e.g. a few hand-made cases padded to another run's batch, to reuse its compiled loop)."""
    keys = np.asarray(keys)
    E = keys.shape[0]
    full = {k: np.asarray(v) for k, v in full_values(loop, values, E).items()}
    keep = with_records or reduce is not None

    def fn(idx):
        return evaluate(
            loop,
            {k: v[idx] for k, v in full.items()},
            keys[idx],
            soft,
            path_weight=path_weight,
            with_records=keep,
            samples=None if samples is None else jax.tree.map(lambda x: x[idx], samples),
        )

    post = None
    if reduce is not None:
        post = lambda out, start, stop: (out[0], reduce(out[1], out[2], out[0]))
    return map_chunks(fn, E, batch_size, multiple=multiple, post=post, progress=progress)


def trial_keys(key: jax.Array, start: int, n: int) -> jax.Array:
    """(n,) keys of trials start .. start + n - 1 of the stream of ``key``: trial i is
    ``fold_in(key, i)``, the same trial whatever the batch size."""
    return jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, jnp.arange(start, start + n))


# ----------------------------------------------------------------------------- front for hand-built pieces


@static_dataclass
class FromSample:
    """make_predictor of ``run_trials``: ``fn(sample) -> Predictor``, hashed by fn."""

    fn: Callable

    def __call__(self, loop, sample, values, soft):
        return self.fn(sample)


@static_dataclass
class Given:
    """make_arbiter / make_assistant of ``run_trials``: a given object, hashed by it."""

    obj: Any

    def __call__(self, *args):
        return self.obj


def _check_control(control) -> ControlParams:
    if not isinstance(control, ControlParams):
        raise ValueError(f"control: expected ControlParams, got {type(control).__name__}")
    _validate.positive_float("control.dt", control.dt)
    _validate.positive_int("control.n_substeps", control.n_substeps)
    _validate.positive_int("control.n_iter", control.n_iter)
    _validate.positive_float("control.damping", control.damping, strict=False)
    if control.rot_weight is not None:
        _validate.positive_float("control.rot_weight", control.rot_weight, strict=False)
    _validate.positive_float("control.max_step", control.max_step)
    _validate.positive_float("control.lag_time", control.lag_time)
    return control._replace(dt=float(control.dt), n_substeps=int(control.n_substeps), n_iter=int(control.n_iter))


def run_trials(
    key: jax.Array,
    task: Task,
    operator_params: ops.OperatorParams,
    predictor_fn: Callable,
    arbiter: Any,
    n_trials: int,
    *,
    device: ops.DeviceParams | None = None,
    assistant: Callable = goal_assistant,
    physics: str = "mjx",
    n_steps: int | None = None,
    batch_size: int | None = None,
    control: ControlParams | None = None,
    max_delay_steps: int = ops.MAX_DELAY_STEPS,
    return_records: bool = False,
    progress: str | None = None,
) -> dict | tuple:
    """Run ``n_trials`` closed-loop trials of ``task`` with hand-built pieces and return their metrics.

    key: PRNG key (same key, same trials: trial i uses ``trial_keys(key, 0, n)[i]``); task:
    ``jaxtele.sim.tasks.Task``; operator_params: ``OperatorParams``; predictor_fn: sample ->
    Predictor; arbiter: ``jaxtele.methods.arbitration.Arbiter``; n_trials: int; device: ``DeviceParams``
    (default ``ideal_device()``); assistant: see the module docstring; physics: a key of
    ``PLANTS``; n_steps: control steps (default round(task.timeout / dt)); batch_size: trials per
    compiled call (default all); control: ControlParams; max_delay_steps: the operator's delay
    buffer (``human(max_delay_steps)``).

    Returns metrics, a dict {name: (n_trials,) array} (see ``jaxtele.sim.metrics``); with
    return_records=True, (metrics, records, samples): the TrialRecord and the TaskSample of every
    trial, with a leading axis n_trials.

    The MJX robot starts at its home pose, or at the IK solution of ``sample.ee_start`` /
    ``sample.ee_quat`` from home when the task asks for it (``Task.start_ik_iters``), at rest,
    with the actuators holding that pose and the mocap bodies at the sample's poses.
    """
    if not isinstance(task, Task):
        raise ValueError(f"task: expected a jaxtele.sim.tasks.Task, got {type(task).__name__}")
    n_trials = _validate.positive_int("n_trials", n_trials)
    check_physics(physics)
    control = _check_control(ControlParams() if control is None else control)
    max_delay_steps = _validate.positive_int("max_delay_steps", max_delay_steps)
    device = ops.ideal_device() if device is None else device
    if not isinstance(operator_params, ops.OperatorParams):
        raise ValueError(f"operator_params: expected OperatorParams, got {type(operator_params).__name__}")
    if not isinstance(device, ops.DeviceParams):
        raise ValueError(f"device: expected DeviceParams, got {type(device).__name__}")
    ops.validate(operator_params, dt=control.dt, max_delay_steps=max_delay_steps)
    ops.validate(device)
    if not callable(predictor_fn):
        raise ValueError("predictor_fn: expected a function sample -> Predictor")
    if not (hasattr(arbiter, "init") and hasattr(arbiter, "update")):
        raise ValueError(f"arbiter: expected an Arbiter(init, update), got {type(arbiter).__name__}")
    if not callable(assistant):
        raise ValueError("assistant: expected a function (sample, operator_cmd, ee) -> (G, 3)")
    if n_steps is None:
        n_steps = max(1, int(round(task.timeout / control.dt)))
    n_steps = _validate.positive_int("n_steps", n_steps)
    batch_size = n_trials if batch_size is None else _validate.positive_int("batch_size", batch_size)
    check_physics_timestep(task, physics, control)
    loop = Loop(
        task,
        physics,
        n_steps,
        control,
        make_predictor=FromSample(predictor_fn),
        make_arbiter=Given(arbiter),
        make_assistant=Given(assistant),
        base=FrozenMap(parameter_defaults(operator_params, device)),
        operator=ops.human(max_delay_steps),
    )
    out = run(
        loop,
        {},
        trial_keys(key, 0, n_trials),
        batch_size=batch_size,
        with_records=bool(return_records),
        progress=progress,
    )
    metrics = out[0] if return_records else out
    metrics = {k: v for k, v in metrics.items() if k != "cost"}  # the experiments' cost is theirs
    return (metrics,) + tuple(out[1:]) if return_records else metrics
