"""The experiments of jaxtele as recipes (``jaxtele.engine.registry``), one module each:
``reach`` and ``peg_in_hole`` (paper 000), ``pointing`` (paper 001), ``collimator`` (paper 002),
``handrail`` (paper 003), ``ear`` (paper 004). Each module holds its experiment whole: its config
schema, its closed loop's builders and its run.

``run(cfg, n_trials=None, seed=None, out=None, progress=False, print_fn=None) -> results dict`` runs
the experiment a validated config names (``jaxtele.engine.config.load``): n_trials / seed override the
config's; out: None (nothing written) or a folder: ``<out>/<name>/`` gets results.json, trials.csv
and the PNG figures (``jaxtele.engine.results.write_run``, atomic).

Every group of an experiment runs on the SAME trials: the groups are value dicts evaluated by the
one trial driver (``jaxtele.sim.trial.run``) on the keys of ``jaxtele.engine.pipeline.trial_keys``, so
differences are paired by construction.

Importing this package imports no recipe (the registry imports a recipe's module when a config
names it), so ``jaxtele.engine.pipeline`` and ``jaxtele.engine.config`` may read the registry without importing
the recipes, which import them.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
from collections.abc import Callable
from typing import TYPE_CHECKING

from jaxtele.engine.registry import RECIPES, Recipe, get, register, register_module

if TYPE_CHECKING:  # for the annotation only: importing this package stays as light as the registry
    from jaxtele.engine.schema import Config

__all__ = ["run", "Recipe", "RECIPES", "get", "register", "register_module"]


def run(
    cfg: Config,
    n_trials: int | None = None,
    seed: int | None = None,
    out: str | os.PathLike | None = None,
    progress: bool = False,
    print_fn: Callable[[str], None] | None = None,
) -> dict:
    """Run the experiment a config names (see the module docstring)."""
    return get(cfg.experiment, base_dir=cfg.base_dir).run(cfg, n_trials, seed, out, progress, print_fn)


def __getattr__(name):
    # `jaxtele.recipes.reach` after `import jaxtele.recipes`: the module, imported on first use
    if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
