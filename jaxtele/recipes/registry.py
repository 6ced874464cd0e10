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
- ``build_loop``: the ``Loop.build`` of a closed loop of the recipe's own (``jaxtele.sim.closed_loop``;
  the predictor / arbiter / assistant builders may then be None), ``traced``: the config keys
  ``table.key`` its loop reads as traced parameters (besides every float of ``[arbiter]`` and
  ``[predictor]``), ``make_control(cfg, task) -> (ControlParams, n_steps)``: its control settings
  and number of driver steps;
- ``categorical``: {parameter name: choices} of parameters that take one of a few names and enter
  the loop as their index (``arbiter.method`` of pointing);
- ``schema``: for an experiment of your own, the built-in experiment whose config keys it takes
  (``"reach"``, ``"peg_in_hole"``, ``"pointing"``); a config names it by import path,
  ``experiment = "package.module:RECIPE"``, and ``get`` imports and registers it under that name.

Adding an experiment: a module with its recipe (``register(Recipe(...))`` at import) and a TOML file
whose ``experiment`` names it; its config schema goes into ``jaxtele.config.SCHEMAS``.

Bringing a predictor or an arbiter without touching jaxtele: ``[predictor] builder`` / ``[arbiter]
builder`` in the config name a loop builder by import path, ``"package.module:function"``, or a
built-in one by name (``PREDICTORS``, ``ARBITERS``); ``resolve`` finds it (a module next to the
config file is found too). The function has the builder signature above and reads its parameters
from ``values`` (the experiment's own, e.g. ``values["arbiter.alpha"]``, and the ``params`` table
of its config section, e.g. ``[arbiter] params = {gain = 0.5}`` -> ``values["arbiter.gain"]``).
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

from jaxtele import config as C
from jaxtele.recipes import builders as B
from jaxtele.static import FrozenMap

__all__ = ["Recipe", "RECIPES", "register", "get", "resolve", "PREDICTORS", "ARBITERS"]

PREDICTORS = {"tphsmm": B.tphsmm_predictor, "ioc": B.ioc_predictor}
"""Built-in predictor builders by name (paper 000's TP-HSMM predictor, paper 001's inverse LQR)."""

ARBITERS = {"confidence_switch": B.confidence_switch_arbiter, "paper001": B.paper001_arbiter}
"""Built-in arbiter builders by name (paper 000 eq 21 / 29, paper 001 eq 12-14)."""


def resolve(spec: str, builtins: dict, *, where: str = "builder", base_dir: str = "") -> Callable:
    """The function a config names: a key of ``builtins`` or ``"package.module:function"``
    (``package.module`` importable, or a module file in ``base_dir``: the config's folder).
    Raises ValueError naming ``where`` when it cannot be found or is not callable."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"{where}: expected a built-in name ({', '.join(builtins)}) or 'package.module:function', "
                         f"got {spec!r}")
    if spec in builtins:
        return builtins[spec]
    if ":" not in spec:
        raise ValueError(f"{where}: {spec!r} is neither a built-in name ({', '.join(builtins)}) nor an import path "
                         f"'package.module:function'")
    obj = C.import_object(spec, where=where, base_dir=base_dir)
    if not callable(obj):
        raise ValueError(f"{where}: {spec!r} is not callable (got {type(obj).__name__})")
    return obj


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
    schema: str = ""
    make_operator: Optional[Callable] = None     # (task, max_delay_steps) -> operator; None: operators.human
    build_loop: Optional[Callable] = None        # Loop.build (jaxtele.sim.closed_loop); None: the position loop
    traced: tuple = ()                           # config keys "table.key" traced besides [arbiter] / [predictor]'s
    make_control: Optional[Callable] = None      # (cfg, task) -> (ControlParams, n_steps); None: defaults, timeout / dt


RECIPES: dict[str, Recipe] = {}


def register(recipe: Recipe) -> Recipe:
    """Add a recipe under its name (a second registration of the same name replaces the first)."""
    if not isinstance(recipe, Recipe):
        raise ValueError(f"recipe: expected a jaxtele.recipes.Recipe, got {type(recipe).__name__}")
    RECIPES[recipe.name] = recipe
    return recipe


def get(name: str) -> Recipe:
    """The recipe of an experiment: a registered name, or an import path ``"package.module:RECIPE"``
    (imported, checked and registered under that path)."""
    if name not in RECIPES and isinstance(name, str) and ":" in name:
        obj = C.import_object(name, where="experiment")
        if not isinstance(obj, Recipe):
            raise ValueError(f"experiment: {name!r} is not a jaxtele.recipes.Recipe (got {type(obj).__name__})")
        RECIPES[name] = obj
    if name not in RECIPES:
        raise ValueError(f"experiment: no recipe named {name!r} (known: {', '.join(sorted(RECIPES))})")
    return RECIPES[name]
