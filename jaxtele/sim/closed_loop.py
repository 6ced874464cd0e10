"""The closed loop as a value: how one trial starts, one control step, and its metrics.

The trial driver (``jaxtele.sim.trial``: ``evaluate``, ``run``, ``map_chunks``) knows no experiment.
For every evaluation (one trial key, one set of traced parameter values) it calls the loop's
builder inside its vmap,

    loop.build(loop, sample, values, soft) -> ClosedLoop(init, step, metrics)

then runs ``carry = init(key)``, ``lax.scan(step, carry, jnp.arange(loop.n_steps))`` and
``metrics(records)``, and adds the cost. ``loop`` is the static ``jaxtele.sim.trial.Loop`` (task,
physics, n_steps, control, model, settings, ...), ``sample`` the trial's ``TaskSample``, ``values``
{name: ()} the traced parameters of this evaluation, ``soft`` a ``jaxtele.sim.trial.Soft`` or None.
The builder is a module-level function (a Loop hashes by value, so equal loops share compiled
programs). Its step is a chain of small named stages (brax's one rollout, MJX's step as stages).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

__all__ = ["ClosedLoop"]


class ClosedLoop(NamedTuple):
    """One evaluation's closed loop (see the module docstring).

    init(key) -> carry: the loop's starting state (plant, operator, predictor, arbiter, ...) from
    the operator's key; step(carry, k () int32) -> (carry, record): control step k, t_k = k dt,
    record a pytree of per-step arrays; metrics(records (T, ...)) -> {name: ()}: the trial's
    metrics. ``metrics`` returns at least ``completion_time`` and ``path_length`` (the driver's cost
    is completion_time + path_weight * path_length) and, when the loop was built with soft, also
    ``soft_completion_time`` and ``soft_path_length``.
    """
    init: Callable
    step: Callable
    metrics: Callable
