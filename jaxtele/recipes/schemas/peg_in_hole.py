"""The config schema of the peg-in-hole (``jaxtele.recipes.peg_in_hole``; configs/peg_in_hole.toml)."""

from __future__ import annotations

from jaxtele.engine import schema
from jaxtele.recipes.schemas import HINDSIGHT_ARBITER, SWITCH_OR_HINDSIGHT, TPHSMM_MODEL

SCHEMA = schema.Schema(
    "peg_in_hole",
    {
        "task": {
            "left_jitter": schema.Field(float, 0.03, schema.nonnegative),
            "start_jitter": schema.Field(float, 0.0, schema.nonnegative),
            "near_radius": schema.Field(float, 0.10, schema.positive),
            "timeout": schema.Field(float, 15.0, schema.positive),
            "lateral_tolerance": schema.Field(float, 0.004, schema.positive),
            "wrist_aim_std": schema.Field(
                float,
                0.0,
                schema.nonnegative,
                "rad, per-trial orientation aiming error of the operator's wrist (sim.orientation; 0: off)",
            ),
            "wrist_tremor_std": schema.Field(
                float, 0.0, schema.nonnegative, "rad, correlated orientation noise (0: off)"
            ),
            "wrist_tremor_time": schema.Field(float, 0.1, schema.positive, "s, its correlation time"),
            "hand_drift_std": schema.Field(
                float, 0.0, schema.nonnegative, "m, drift of the left hand holding the slot (0: off)"
            ),
            "hand_drift_time": schema.Field(float, 2.0, schema.positive, "s, its correlation time"),
            "contacts": schema.Field(
                bool, False, None, "MJX contacts between the peg and the slot (a misaligned peg jams)"
            ),
        },
        "operator": schema.operator_table(),
        "demos": dict(schema.DEMOS),
        "model": {**TPHSMM_MODEL, "n_states": schema.Field(int, 4, schema.positive, "K"), **schema.MODEL_PATH},
        "predictor": {"beta": schema.Field(float, 50.0, schema.nonnegative), **schema.BUILDER},
        "arbiter": {
            "alphas": schema.Field(
                schema.FLOATS, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5], schema.unit_list, "fixed assistance levels (Fig. 7)"
            ),
            "alpha": schema.Field(float, 0.3, schema.unit, "assistance level of sweeps and tuning"),
            "threshold": schema.Field(
                float, 0.0, schema.unit, "eq 21 confidence threshold (one goal: confidence 1, so 0 is a fixed alpha)"
            ),
            "method": schema.Field(
                str,
                "confidence_switch",
                schema.one_of(*SWITCH_OR_HINDSIGHT),
                "the arbiter of sweeps and tuning: eq 21 / 29, or hindsight optimisation",
            ),
            **HINDSIGHT_ARBITER,
            **schema.BUILDER,
        },
        "sweep": dict(schema.SWEEP),
        "tune": dict(schema.TUNE),
    },
)
"""The config keys of the peg-in-hole (configs/peg_in_hole.toml; ``jaxtele config keys peg_in_hole``)."""
