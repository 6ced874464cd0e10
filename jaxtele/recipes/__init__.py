"""The experiments of jaxtele as recipes (``jaxtele.recipes.registry``), one module each:
``reach`` and ``peg_in_hole`` (paper 000), ``pointing`` (paper 001).

``run(cfg, n_trials=None, seed=None, out=None, progress=False, print_fn=None) -> results dict`` runs
the experiment a validated config names (``jaxtele.config.load``): n_trials / seed override the
config's; out: None (nothing written) or a folder: ``<out>/<name>/`` gets results.json, trials.csv
and the PNG figures (``jaxtele.results.write_run``, atomic).

Every group of an experiment runs on the SAME trials: the groups are value dicts evaluated by the
one trial driver (``jaxtele.sim.trial.run``) on the keys of ``jaxtele.pipeline.trial_keys``, so
differences are paired by construction.
"""
from __future__ import annotations

from jaxtele.recipes import ear, peg_in_hole, pointing, reach
from jaxtele.recipes import handrail  # noqa: F401  (paper 003)
from jaxtele.recipes import collimator  # noqa: F401  (paper 002)
from jaxtele.recipes.registry import RECIPES, Recipe, get, register

__all__ = ["run", "Recipe", "RECIPES", "get", "register", "reach", "peg_in_hole", "pointing"]


def run(cfg, n_trials=None, seed=None, out=None, progress=False, print_fn=None) -> dict:
    """Run the experiment a config names (see the module docstring)."""
    return get(cfg.experiment).run(cfg, n_trials, seed, out, progress, print_fn)
