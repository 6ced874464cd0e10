"""The config schema of the pointing experiment (``jaxtele.recipes.pointing``; configs/pointing.toml)."""

from __future__ import annotations

from jaxtele.engine import schema
from jaxtele.recipes.schemas import HINDSIGHT_ARBITER, INTENT_OR_HINDSIGHT

PREDICTORS = ("ioc", "true_goal")
"""``[predictor] method``: paper 001's inverse-LQR posterior, or the diagnostic oracle whose belief is
one-hot on the trial's true goal (``jaxtele.recipes.pointing.true_goal_belief``)."""

SCHEMA = schema.Schema(
    "pointing",
    {
        "task": {
            "goal_jitter": schema.Field(float, 0.0, schema.nonnegative),
            "radius": schema.Field(float, 0.13, schema.positive),
            "hold_time": schema.Field(float, 2.0, schema.nonnegative),
            "timeout": schema.Field(float, 15.0, schema.positive),
            "layout": schema.Field(str, "scene", schema.one_of("scene", "paper001"), "goal layout (tasks.pointing)"),
            "blend": schema.Field(
                str,
                "cartesian",
                schema.one_of("cartesian", "joint"),
                "blend end-effector targets, or IK joint commands (paper 001 eq 12)",
            ),
            "skeleton": schema.Field(
                bool, False, None, "A_tel through the skeleton regression (sim.skeleton); needs blend = 'joint'"
            ),
            "skeleton_bias_var": schema.Field(
                float, 0.02, schema.nonnegative, "rad^2, per-trial joint bias (OUR VALUE: half of paper 001's 0.04)"
            ),
            "skeleton_noise_var": schema.Field(
                float, 0.02, schema.nonnegative, "rad^2, AR(1) joint noise (OUR VALUE: half)"
            ),
            "skeleton_corr_time": schema.Field(float, 0.5, schema.nonnegative, "s, AR(1) correlation time (OUR VALUE)"),
        },
        "operator": schema.operator_table(device="depth_camera"),
        "demos": {**schema.DEMOS, "n_demos": schema.Field(int, 50, schema.positive)},
        "model": {
            "n_iter": schema.Field(int, 200, schema.positive, "Adam steps of ioc.fit"),
            "learning_rate": schema.Field(float, 0.05, schema.positive),
            "horizon": schema.Field(int, 100, schema.positive, "demonstration steps used"),
            **schema.MODEL_PATH,
        },
        "predictor": {
            "beta": schema.Field(float, 0.0, schema.nonnegative, "distance-prior weight (ioc_predictor)"),
            "distance_beta": schema.Field(float, 5.0, schema.nonnegative, "the Fig. 8 distance-prior baseline"),
            "method": schema.Field(
                str,
                "ioc",
                schema.one_of(*PREDICTORS),
                "the inverse-LQR posterior, or the diagnostic oracle 'true_goal' (belief one-hot on the trial's goal)",
            ),
            "observe_operator": schema.Field(
                float,
                0.0,
                schema.unit,
                "diagnostic: weight w of the operator's commanded path (FK of A_tel) in what the predictor sees, "
                "(1 - w) robot + w operator",
            ),
            **schema.BUILDER,
        },
        "arbiter": {
            "alpha_min": schema.Field(float, 0.0, schema.unit),
            "gate_distance": schema.Field(float, 0.6, schema.nonnegative),
            "sigmoid_a": schema.Field(float, 10.0),
            "sigmoid_o": schema.Field(float, 5.0),
            "step_threshold": schema.Field(float, 0.6, schema.unit),
            "step_c": schema.Field(float, 0.4, schema.unit),
            "method": schema.Field(
                str,
                "sigmoid",
                schema.one_of(*INTENT_OR_HINDSIGHT),
                "the arbiter of sweeps and tuning: eq 13 / 14, none, or hindsight optimisation",
            ),
            **HINDSIGHT_ARBITER,
            **schema.BUILDER,
        },
        "sweep": dict(schema.SWEEP),
        "tune": dict(schema.TUNE),
    },
)
"""The config keys of the pointing experiment (configs/pointing.toml; ``jaxtele config keys pointing``)."""
