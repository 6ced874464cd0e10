"""The config schema of the reach (``jaxtele.recipes.reach``; configs/reach.toml)."""

from __future__ import annotations

from jaxtele.engine import schema
from jaxtele.recipes.schemas import HINDSIGHT_ARBITER, SWITCH_OR_HINDSIGHT, TPHSMM_MODEL

SCHEMA = schema.Schema(
    "reach",
    {
        "task": {
            "n_objects": schema.Field(int, 2, schema.positive),
            "success_radius": schema.Field(float, 0.03, schema.positive),
            "near_radius": schema.Field(float, 0.10, schema.positive),
            "hold_time": schema.Field(float, 0.5, schema.nonnegative),
            "timeout": schema.Field(float, 10.0, schema.positive),
            "min_separation": schema.Field(float, 0.10, schema.positive),
        },
        "operator": schema.operator_table(),
        "demos": dict(schema.DEMOS),
        "model": {**TPHSMM_MODEL, **schema.MODEL_PATH},
        "predictor": {
            "beta": schema.Field(float, 50.0, schema.nonnegative, "eq 18"),
            "discount": schema.Field(
                float,
                1.0,
                lambda v: None if 0 < v <= 1 else "expected a value in (0, 1]",
                "forgetting DTW: a point n steps back weighs discount^n (1: paper 000)",
            ),
            **schema.BUILDER,
        },
        "arbiter": {
            "alpha": schema.Field(float, 0.5, schema.unit, "eq 29 assistance level"),
            "threshold": schema.Field(float, 0.5, schema.unit, "eq 21 confidence threshold"),
            "case_change_prob": schema.Field(float, 1.0, schema.unit, "Fig. 4 mind-change case"),
            "method": schema.Field(
                str,
                "confidence_switch",
                schema.one_of(*SWITCH_OR_HINDSIGHT),
                "the arbiter of sweeps and tuning: eq 21 / 29, or hindsight optimisation",
            ),
            **HINDSIGHT_ARBITER,
            **schema.BUILDER,
        },
        "robot": {
            "mjcf": schema.Field(
                str,
                "",
                None,
                "your robot's MJCF file (empty: the shipped dual UR3); relative to the config file",
                path=True,
            ),
            "joints": schema.Field(
                schema.STRS, [], None, "the arm's hinge joints, base to tip (full names in the MJCF)"
            ),
            "actuators": schema.Field(schema.STRS, [], None, "their position actuators (default: named as the joints)"),
            "ee_site": schema.Field(str, "ee", None, "the end-effector site"),
            "base_site": schema.Field(str, "", None, "the arm's base-frame site (optional)"),
            "home": schema.Field(schema.FLOATS, [], None, "rad, the start pose (default: 0 for every joint)"),
            "vel_limit": schema.Field(schema.FLOATS, [], None, "rad/s per joint (default 3.0 each)"),
            "goal_low": schema.Field(
                schema.FLOATS, [0.2, -0.2, 0.1], schema.vec3, "m, the corner of the box the objects are drawn in"
            ),
            "goal_high": schema.Field(
                schema.FLOATS, [0.4, 0.2, 0.1], schema.vec3, "m, its opposite corner (equal z: objects at one height)"
            ),
        },
        "analysis": {
            "fractions": schema.Field(
                schema.FLOATS,
                [0.1 * i for i in range(1, 11)],
                schema.unit_list,
                "observed fractions for the accuracy curve",
            )
        },
        "sweep": dict(schema.SWEEP),
        "tune": dict(schema.TUNE),
    },
)
"""The config keys of the reach (configs/reach.toml; ``jaxtele config keys reach``)."""
