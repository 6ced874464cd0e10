"""Values of the papers' methods that the config schemas (``jaxtele.recipes.schemas``, importable
without JAX) also read: their one home, itself free of JAX. The methods' modules take them from here.
"""

from __future__ import annotations

__all__ = ["INTENT_METHODS", "HINDSIGHT", "CLICK_SIGMA"]

INTENT_METHODS = ("none", "sigmoid", "step")
"""Paper 001's arbiters (``jaxtele.methods.arbitration.intent_arbiter``), in the order of its index."""

HINDSIGHT = {
    "linear_multiplier": 2.25,
    "delta": 0.07,
    "constant_add": 0.2,
    "robot_cost": 40.0,
    "damping_distance": 0.02,
    "max_prob": 0.99,
}
"""The defaults of ``jaxtele.methods.hindsight.HindsightParams``: the authors' reference code's constants
(its docstring names each)."""

CLICK_SIGMA = 0.01
"""m, the person's click error per axis across the view in EAR (``jaxtele.methods.ear_tasks``; OUR VALUE,
its module docstring says why)."""
