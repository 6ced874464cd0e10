"""The config schemas of the built-in experiments, one module per experiment (its ``SCHEMA``, a
``jaxtele.engine.schema.Schema``), importable without JAX: ``jaxtele.engine.registry.schema`` finds
an experiment's here by its name, so that validating, showing or listing the keys of a config
imports no recipe; each recipe module imports its own. Here too: the blocks the TP-HSMM experiments
(reach, peg-in-hole) share.
"""

from __future__ import annotations

from jaxtele.engine import schema
from jaxtele.methods import defaults

__all__ = ["TPHSMM_MODEL", "HINDSIGHT_ARBITER", "SWITCH_OR_HINDSIGHT", "INTENT_OR_HINDSIGHT"]

TPHSMM_MODEL = {
    "n_states": schema.Field(int, 3, schema.positive, "K"),
    "max_duration": schema.Field(int, 0, schema.nonnegative, "longest state duration in steps; 0: 2 T / K"),
    "n_iter": schema.Field(int, 10, schema.positive, "EM iterations"),
    "n_restarts": schema.Field(int, 1, schema.positive),
}
"""The [model] keys of ``jaxtele.recipes.builders.fit_tphsmm``."""

HINDSIGHT_ARBITER = {
    "hindsight_linear_multiplier": schema.Field(
        float,
        defaults.HINDSIGHT["linear_multiplier"],
        schema.nonnegative,
        "cost slope m beyond delta (ada_assistance_policy)",
    ),
    "hindsight_delta": schema.Field(
        float, defaults.HINDSIGHT["delta"], schema.positive, "m, where the cost rate turns constant (Huber switch)"
    ),
    "hindsight_constant_add": schema.Field(
        float, defaults.HINDSIGHT["constant_add"], schema.nonnegative, "c0, the cost rate at the goal"
    ),
    "hindsight_robot_cost": schema.Field(
        float, defaults.HINDSIGHT["robot_cost"], schema.positive, "k, the robot action's quadratic cost"
    ),
    "hindsight_damping_distance": schema.Field(
        float,
        defaults.HINDSIGHT["damping_distance"],
        schema.positive,
        "m, the assistance fades within it of a goal (<= delta)",
    ),
    "hindsight_max_prob": schema.Field(
        float,
        defaults.HINDSIGHT["max_prob"],
        lambda v: None if 0 < v <= 1 else "expected a value in (0, 1]",
        "the belief's cap on any goal",
    ),
}
"""The [arbiter] keys of the hindsight-optimisation arbiter: the fields of
``jaxtele.methods.hindsight.HindsightParams`` with its defaults (the authors' reference code,
``jaxtele.methods.defaults.HINDSIGHT``)."""

SWITCH_OR_HINDSIGHT = ("confidence_switch", "hindsight")
"""The ``arbiter.method`` choices of the TP-HSMM experiments (reach, peg-in-hole)."""

INTENT_OR_HINDSIGHT = (*defaults.INTENT_METHODS, "hindsight")
"""The ``arbiter.method`` choices of paper 001's pointing: its three arbiters
(``jaxtele.methods.defaults.INTENT_METHODS``), or hindsight optimisation."""
