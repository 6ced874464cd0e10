"""The registry of experiment recipes: each experiment of jaxtele is one ``Recipe`` plus one TOML file.

A recipe says how an experiment's closed loop is built from its config, and how its groups, tables
and figures are made:

- ``make_task(cfg) -> Task``;
- ``fit(key, cfg, task) -> (model, settings)``: record demonstrations and fit the model (settings: a
  dict of static values the builders need, e.g. max_duration);
- ``make_predictor(loop, sample, values, soft)``, ``make_arbiter(loop, values, soft)``,
  ``make_assistant(loop)``: the builders of ``jaxtele.sim.trial.Loop`` (module-level functions, so
  that loops built twice hash equal);
- ``run(cfg, n_trials, seed, out, progress, print_fn) -> results dict``: the experiment;
- ``key_split``: how many keys the seed's key is split into; the first fits the model, the last is
  the trial stream (``jaxtele.pipeline.trial_keys``);
- ``categorical``: {parameter name: choices} of parameters that take one of a few names and enter
  the loop as their index (``arbiter.method`` of pointing).

Adding an experiment: a module with its recipe (``register(Recipe(...))`` at import) and a TOML file
whose ``experiment`` names it; its config schema goes into ``jaxtele.config.SCHEMAS``.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

from jaxtele.static import FrozenMap

__all__ = ["Recipe", "RECIPES", "register", "get"]


class Recipe(NamedTuple):
    name: str
    make_task: Callable
    fit: Callable
    make_predictor: Callable
    make_arbiter: Callable
    make_assistant: Callable
    run: Callable
    key_split: int = 2
    categorical: FrozenMap = FrozenMap()


RECIPES: dict[str, Recipe] = {}


def register(recipe: Recipe) -> Recipe:
    """Add a recipe under its name (a second registration of the same name replaces the first)."""
    if not isinstance(recipe, Recipe):
        raise ValueError(f"recipe: expected a jaxtele.recipes.Recipe, got {type(recipe).__name__}")
    RECIPES[recipe.name] = recipe
    return recipe


def get(name: str) -> Recipe:
    if name not in RECIPES:
        raise ValueError(f"experiment: no recipe named {name!r} (known: {', '.join(sorted(RECIPES))})")
    return RECIPES[name]
