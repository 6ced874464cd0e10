"""The config schema of the handrail experiment (``jaxtele.recipes.handrail``; configs/handrail.toml)."""

from __future__ import annotations

from jaxtele.engine import schema
from jaxtele.sim.params import HandrailParams


def _regime_check(v):
    return None if v in REGIMES else f"expected one of {REGIMES}, got {v!r}"


REGIMES = ("continuous", "bump_and_wait")


def _schema():
    """Paper 003 (``jaxtele.sim.handrail``: every default there with its source); top-level n_trials:
    reaches per Table 1 test set and trials per closed-loop group."""
    task = {
        k: schema.Field(
            int if isinstance(v, int) else float, v, schema.nonnegative, "jaxtele.sim.handrail.HandrailParams"
        )
        for k, v in HandrailParams()._asdict().items()
    }
    task["test_days"] = schema.Field(
        schema.FLOATS, [8.0, 9.0], None, "recording days of the test sets (Table 1's 6/16, 10/7)"
    )
    op = schema.operator_table(device="ideal")
    op["delay"] = schema.Field(float, 5.0, op["delay"].check, "s, round trip (paper 003: 2-10 s)")
    return schema.Schema(
        "handrail",
        {
            "task": task,
            "operator": op,
            "demos": {
                "train_days": schema.Field(
                    int, 8, schema.positive, "days 0 .. train_days-1 record the training reaches"
                ),
                "n_per_day": schema.Field(int, 25, schema.positive, "training reaches per day"),
                "delay": schema.Field(float, 5.0, schema.nonnegative, "s, the delay of the training reaches"),
                "sample_every": schema.Field(int, 10, schema.positive, "control steps per tracker sample (10: 5 Hz)"),
                "regime": schema.Field(
                    str,
                    "continuous",
                    _regime_check,
                    "training reaches: continuous (delay-free, "
                    "paper 003's simulated environment) or bump_and_wait (at [demos] delay)",
                ),
                "path": schema.DEMOS["path"],
            },
            "model": {
                "method": schema.Field(
                    str, "amm", schema.one_of("mean", "nn", "hmm", "amm"), "the closed loop's classifier"
                ),
                "n_points": schema.Field(
                    int, 32, schema.positive, "template points (mean trajectory, nearest neighbour)"
                ),
                "n_states": schema.Field(int, 4, schema.positive, "HMM states per rail"),
                "n_iter": schema.Field(int, 20, schema.positive, "HMM EM"),
                "n_restarts": schema.Field(int, 2, schema.positive),
                "n_bins": schema.Field(int, 20, schema.positive, "AMM distance bins"),
                "score_threshold": schema.Field(float, 0.01, schema.unit, "AMM candidate score"),
                "stability_rate": schema.Field(float, 0.8, schema.unit, "AMM moving-average rate"),
                "n_mix": schema.Field(
                    int,
                    2,
                    schema.positive,
                    "Gaussians per HMM state (paper 003: mixture emissions; the number is OUR VALUE)",
                ),
                "select_features": schema.Field(
                    bool,
                    True,
                    None,
                    "choose the HMMs' features among HMM_FEATURE_SETS by "
                    "cross-validation over the training days (false: the full pose)",
                ),
                **schema.MODEL_PATH,
            },
            "predictor": {
                "threshold_scale": schema.Field(
                    float, 1.0, schema.nonnegative, "factor on the zero-false-alarm thresholds"
                ),
                **schema.BUILDER,
            },
            "arbiter": {
                "alpha": schema.Field(float, 1.0, schema.unit, "control to the robot once classified (1: autonomous)"),
                **schema.BUILDER,
            },
            "analysis": {"delays": schema.Field(schema.FLOATS, [2.0, 5.0, 10.0], None, "s, the closed-loop delays")},
            "sweep": dict(schema.SWEEP),
            "tune": dict(schema.TUNE),
        },
    )


SCHEMA = _schema()
"""The config keys of the handrail experiment (configs/handrail.toml; ``jaxtele config keys handrail``)."""
