"""The registry of experiment recipes: each experiment of jaxtele is one ``Recipe`` plus one TOML file.

A recipe says how an experiment's config looks, how its closed loop is built from it, and how its
groups, tables and figures are made:

- ``schema``: its config schema (``jaxtele.engine.config.Schema``: tables, keys, types, defaults, ranges);
  ``jaxtele.engine.config.load`` validates a config against the schema of the recipe it names;
- ``make_task(cfg) -> Task``;
- ``fit(key, cfg, task) -> (model, settings)``: record demonstrations and fit the model (settings: a
  dict of static values the builders need, e.g. max_duration);
- ``make_predictor(loop, sample, values, soft)``, ``make_arbiter(loop, values, soft)``,
  ``make_assistant(loop, values)``: the builders of ``jaxtele.sim.trial.Loop`` (module-level functions, so
  that loops built twice hash equal);
- ``run(cfg, n_trials, seed, out, progress, print_fn) -> results dict``: the experiment;
- ``key_split``: how many keys the seed's key is split into; the first fits the model, the last is
  the trial stream (``jaxtele.engine.pipeline.trial_keys``);
- ``build_loop``: the ``Loop.build`` of a closed loop of the recipe's own (``jaxtele.sim.closed_loop``;
  the predictor / arbiter / assistant builders may then be None), ``traced``: the config keys
  ``table.key`` its loop reads as traced parameters (besides every float of ``[arbiter]`` and
  ``[predictor]``), ``make_control(cfg, task) -> (ControlParams, n_steps)``: its control settings
  and number of driver steps;
- ``categorical``: {parameter name: choices} of parameters that take one of a few names and enter
  the loop as their index (``arbiter.method`` of pointing).
- ``physics``: the physics its loop runs on (None: every physics of the position loop); a config
  or ``--physics`` naming another is refused with this list (``jaxtele.engine.pipeline.check_physics``).

Finding a schema (``schema``): a built-in experiment's config schema is the ``SCHEMA`` of its module
in ``SCHEMAS`` (``jaxtele.recipes.schemas.reach`` for ``"reach"``), which imports no JAX: validating,
showing or listing the keys of a config imports no recipe; an experiment of one's own brings its
schema in its recipe.

Finding a recipe (``get``): a config's ``experiment`` is a built-in name, the module of that name in
``jaxtele.recipes`` (imported on first use; it registers its recipe under its name), or an
import path ``"package.module:RECIPE"`` of an experiment of your own (imported, checked and
registered under that path; a module next to the config file is found too). This module knows no
experiment and imports no recipe: the pipeline and the config read it, the recipes fill it, so no
import runs from the pipeline up to the recipes.

Adding an experiment: a module in ``jaxtele/recipes/`` whose ``Recipe`` is registered at import
under the module's name (``register_module(__name__, ...)``: the module's own parts by name, the
rest given), its ``SCHEMA`` in the module of that name in ``jaxtele/recipes/schemas/`` (the
recipe's ``schema``), and a TOML file whose ``experiment`` names it.

Bringing a predictor or an arbiter without touching jaxtele: ``[predictor] builder`` / ``[arbiter]
builder`` in the config name a loop builder by import path, ``"package.module:function"``, or a
built-in one by name (``PREDICTORS``, ``ARBITERS``: names for import paths); ``resolve`` finds it (a
module next to the config file is found too). The function has the builder signature above and
reads its parameters from ``values`` (the experiment's own, e.g. ``values["arbiter.alpha"]``, and
the ``params`` table of its config section, e.g. ``[arbiter] params = {gain = 0.5}`` ->
``values["arbiter.gain"]``).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import pkgutil
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

from jaxtele.core.static import FrozenMap

__all__ = [
    "Recipe",
    "RECIPES",
    "PACKAGE",
    "SCHEMAS",
    "schema",
    "register",
    "register_module",
    "get",
    "builtin",
    "resolve",
    "import_object",
    "PREDICTORS",
    "ARBITERS",
]

PACKAGE = "jaxtele.recipes"
"""The package whose modules are the built-in experiments (``experiment = "reach"``: its module ``reach``)."""

SCHEMAS = "jaxtele.recipes.schemas"
"""The package whose modules hold the built-in experiments' config schemas (``SCHEMA``; no JAX)."""

PREDICTORS = {"tphsmm": "jaxtele.recipes.builders:tphsmm_predictor", "ioc": "jaxtele.recipes.builders:ioc_predictor"}
"""Built-in predictor builders by name (paper 000's TP-HSMM predictor, paper 001's inverse LQR)."""

ARBITERS = {
    "confidence_switch": "jaxtele.recipes.builders:confidence_switch_arbiter",
    "intent": "jaxtele.recipes.builders:intent_arbiter",
}
"""Built-in arbiter builders by name (paper 000 eq 21 / 29, paper 001 eq 12-14)."""


def import_object(spec: str, *, where: str = "import path", base_dir: str = "") -> Any:
    """The object named ``"package.module:attr"`` (attr may be dotted): ``package.module``
    importable, or a module file (or package) in ``base_dir`` (a config's folder). Raises
    ValueError naming ``where``."""
    module, sep, attr = spec.partition(":") if isinstance(spec, str) else ("", "", "")
    if not sep or not module or not attr:
        raise ValueError(f"{where}: expected an import path 'package.module:name', got {spec!r}")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        top = module.split(".")[0]
        local = base_dir and (
            os.path.isfile(os.path.join(base_dir, top + ".py")) or os.path.isdir(os.path.join(base_dir, top))
        )
        if e.name != top or not local:
            raise ValueError(f"{where}: cannot import {module!r} ({e})") from None
        sys.path.insert(0, os.fspath(base_dir))
        importlib.invalidate_caches()
        try:
            mod = importlib.import_module(module)
        finally:
            sys.path.remove(os.fspath(base_dir))
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{where}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def resolve(
    spec: str, builtins: dict, *, where: str = "builder", base_dir: str = "", arguments: tuple = ()
) -> Callable:
    """The function a config names: a key of ``builtins`` or ``"package.module:function"``
    (``package.module`` importable, or a module file in ``base_dir``: the config's folder).
    arguments: the names of the positional arguments it is called with (a builder's signature),
    checked against the function's signature before any work. Raises ValueError naming ``where``
    when it cannot be found, is not callable or cannot take those arguments."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(
            f"{where}: expected a built-in name ({', '.join(builtins)}) or 'package.module:function', got {spec!r}"
        )
    path = builtins.get(spec, spec)
    if ":" not in path:
        raise ValueError(
            f"{where}: {spec!r} is neither a built-in name ({', '.join(builtins)}) nor an import path "
            f"'package.module:function'"
        )
    obj = import_object(path, where=where, base_dir=base_dir)
    if not callable(obj):
        raise ValueError(f"{where}: {spec!r} is not callable (got {type(obj).__name__})")
    if arguments:
        try:
            sig = inspect.signature(obj)
        except (TypeError, ValueError):  # some C functions have no signature: called as given
            return obj
        try:
            sig.bind(*arguments)
        except TypeError as e:
            raise ValueError(
                f"{where}: {spec!r} is not a builder: it cannot be called as "
                f"f({', '.join(arguments)}) ({e}); name a function of that signature"
            ) from None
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
    schema: Any = None  # jaxtele.engine.config.Schema: the experiment's config keys
    make_operator: Callable | None = None  # (task, max_delay_steps) -> operator; None: operators.human
    build_loop: Callable | None = None  # Loop.build (jaxtele.sim.closed_loop); None: the position loop
    our_values: FrozenMap = FrozenMap()  # {parameter: (low, high)}: its values marked OUR VALUE, with
    # the range a sensitivity analysis varies them over
    traced: tuple = ()  # config keys "table.key" traced besides [arbiter] / [predictor]'s
    make_control: Callable | None = None  # (cfg, task) -> (ControlParams, n_steps); None: defaults, timeout / dt
    physics: tuple | None = None  # the physics its loop runs on; None: the position loop's, every
    # one of jaxtele.sim.trial.PHYSICS (jaxtele.engine.pipeline.check_physics)


RECIPES: dict[str, Recipe] = {}


def register(recipe: Recipe) -> Recipe:
    """Add a recipe under its name (a second registration of the same name replaces the first)."""
    if not isinstance(recipe, Recipe):
        raise ValueError(f"recipe: expected a jaxtele.recipes.Recipe, got {type(recipe).__name__}")
    RECIPES[recipe.name] = recipe
    return recipe


LOOP_BUILDERS = ("make_predictor", "make_arbiter", "make_assistant")
"""The position loop's builders: None in a recipe whose loop is its own (``build_loop``)."""

MODULE_PARTS = {
    **{f: f for f in ("make_task", "fit", "run", *LOOP_BUILDERS, "make_operator", "make_control", "build_loop")},
    "schema": "SCHEMA",
    "our_values": "OUR_VALUES",
}
"""{``Recipe`` field: the module attribute ``register_module`` takes it from}."""


def register_module(module: str, **fields: Any) -> Recipe:
    """Register the recipe of the module named ``module`` (a recipe module's ``__name__``, during
    its import) under the module's last name: the ``Recipe`` fields it defines by the names of
    ``MODULE_PARTS`` (``make_task``, ``fit``, ``run``, ``SCHEMA``, ...), then ``fields`` (they win:
    the parts it borrows, e.g. ``fit=builders.fit_tphsmm``, and settings such as ``key_split``).
    With a ``build_loop``, loop builders it names neither way are None (``LOOP_BUILDERS``).
    Raises ValueError naming a required part that is missing."""
    mod = sys.modules.get(module)
    if mod is None:
        raise ValueError(f"module: expected the name of an imported module, got {module!r}")
    parts = {f: getattr(mod, a) for f, a in MODULE_PARTS.items() if hasattr(mod, a)}
    parts.update(fields)
    if parts.get("build_loop") is not None:
        parts = {**dict.fromkeys(LOOP_BUILDERS), **parts}
    required = [f for f in Recipe._fields if f != "name" and f not in Recipe._field_defaults]
    missing = [f for f in required if f not in parts]
    if missing:
        raise ValueError(
            f"{module}: expected the recipe's {', '.join(missing)} (a module function of that name or a keyword)"
        )
    return register(Recipe(name=module.rpartition(".")[2], **parts))


def _module_names() -> list:
    return sorted(m.name for m in pkgutil.iter_modules(importlib.import_module(PACKAGE).__path__) if not m.ispkg)


def builtin() -> tuple:
    """The names of the built-in experiments: the modules of ``PACKAGE`` that register a recipe of
    their name (imports them)."""
    names = _module_names()
    for name in names:
        importlib.import_module(f"{PACKAGE}.{name}")
    return tuple(n for n in names if n in RECIPES)


def get(name: str, *, base_dir: str = "", where: str = "experiment") -> Recipe:
    """The recipe of an experiment: a registered name, a built-in one (its module in ``PACKAGE``,
    imported on first use) or an import path ``"package.module:RECIPE"`` (imported, checked and
    registered under that path; base_dir: a folder its module may sit in, a config's)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: expected a built-in experiment or 'package.module:RECIPE', got {name!r}")
    if name in RECIPES:
        return RECIPES[name]
    if ":" in name:
        obj = import_object(name, where=where, base_dir=base_dir)
        if not isinstance(obj, Recipe):
            raise ValueError(f"{where}: {name!r} is not a jaxtele.recipes.Recipe (got {type(obj).__name__})")
        RECIPES[name] = obj
        return obj
    if name.isidentifier() and importlib.util.find_spec(f"{PACKAGE}.{name}") is not None:
        importlib.import_module(f"{PACKAGE}.{name}")
    if name not in RECIPES:
        raise ValueError(
            f"{where}: expected one of {builtin()} or an import path 'package.module:RECIPE', got {name!r}"
        )
    return RECIPES[name]


def schema(name: str, *, base_dir: str = "", where: str = "experiment") -> Any:
    """The config schema of an experiment: a registered recipe's ``schema``, a built-in one's
    ``SCHEMA`` from its module in ``SCHEMAS`` (no recipe imported, so no JAX), else the ``schema`` of
    the recipe ``get`` finds (an import path ``"package.module:RECIPE"``; base_dir: a folder its
    module may sit in)."""
    if isinstance(name, str) and name in RECIPES:
        return RECIPES[name].schema
    if isinstance(name, str) and name.isidentifier() and importlib.util.find_spec(f"{SCHEMAS}.{name}") is not None:
        return importlib.import_module(f"{SCHEMAS}.{name}").SCHEMA
    return get(name, base_dir=base_dir, where=where).schema
