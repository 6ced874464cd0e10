"""The config schema of the collimator experiment (``jaxtele.recipes.collimator``; configs/collimator.toml)."""

from __future__ import annotations

import math

from jaxtele.engine import schema


def _schema():
    """Paper 002: the task and the operator's orientation (``jaxtele.sim.collimator.PoseParams``, the
    same defaults), the skill GMM, Sigma_H and R_H."""
    rad = "rad (jaxtele.sim.collimator.PoseParams)"
    pos, nonneg = schema.positive, schema.nonnegative
    return schema.Schema(
        "collimator",
        {
            "task": {
                "location": schema.Field(
                    str,
                    "P1",
                    schema.one_of("P0", "P1", "P2"),
                    "the collimator's location of sweeps and tuning (a run does every one of locations)",
                ),
                "locations": schema.Field(
                    schema.STRS, ["P1", "P2"], None, "the locations of a run (paper 002: P1, P2)"
                ),
                "timeout": schema.Field(float, 30.0, pos),
                "location_jitter": schema.Field(float, 0.0, nonneg, "m"),
                "zone_radius": schema.Field(float, 0.08, pos, "m, the manipulation zone (paper 002 Sec. IV-D)"),
                "tilt_std": schema.Field(
                    float, 0.03, nonneg, "rad, per-look tilt error (OUR VALUE; range 0.015-0.06: an occluded view)"
                ),
                "yaw_std": schema.Field(
                    float, 0.03, nonneg, "rad, per-look yaw error (OUR VALUE; range 0.015-0.06, as tilt_std)"
                ),
                "rot_motor_noise": schema.Field(float, 0.01, nonneg, "rad/sqrt(s)"),
                "max_rot_correction": schema.Field(float, 0.5, pos, rad),
                "rot_width": schema.Field(float, 0.1, pos, rad),
                "grasp_pos_tol": schema.Field(
                    float, 0.01, pos, "m, the hand's capture of the handle (OUR VALUE; range 0.005-0.02)"
                ),
                "grasp_rot_tol": schema.Field(float, 0.087, pos, "rad (OUR VALUE; range 0.044-0.175: 2.5-10 deg)"),
                "pin_length": schema.Field(float, 0.04, pos, "m"),
                "unlock_angle": schema.Field(float, math.radians(10.0), pos, "rad (10 deg)"),
                "pin_tilt_tol": schema.Field(
                    float, 0.07, pos, "rad, the cap's play on its pins (OUR VALUE; range 0.035-0.14: 2-8 deg)"
                ),
                "pin_xy_tol": schema.Field(
                    float, 0.006, pos, "m, the cap's offset onto the pins (OUR VALUE; range 0.003-0.012)"
                ),
                "yaw_tol": schema.Field(
                    float, 0.035, pos, "rad, the bayonet's yaw play (OUR VALUE; range 0.0175-0.07: 1-4 deg)"
                ),
                "lock_tol": schema.Field(
                    float, 0.035, pos, "rad, the lock's yaw play (OUR VALUE; range 0.0175-0.07: 1-4 deg)"
                ),
                "settle_time": schema.Field(float, 0.3, pos, "s"),
                "still_speed": schema.Field(float, 0.01, pos, "m/s"),
                "still_rate": schema.Field(float, 0.05, pos, "rad/s"),
                "park_time": schema.Field(float, 1.0, pos, "s"),
                "wrist_stiffness": schema.Field(
                    float,
                    1.0,
                    pos,
                    "N m/rad (OUR VALUE, Formica et al. 2012's order; range 0.5-2: relaxed to gripping)",
                ),
                "wrist_damping": schema.Field(
                    float, 0.05, nonneg, "N m s/rad (OUR VALUE; range 0.025-0.1: half to twice)"
                ),
                "interface_inertia": schema.Field(
                    float, 0.05, pos, "kg m^2, the master's wrist and ball (OUR VALUE; range 0.025-0.1: half to twice)"
                ),
                "interface_damping": schema.Field(
                    float, 0.5, pos, "N m s/rad (OUR VALUE; range 0.25-1: half to twice)"
                ),
                "hsc_substeps": schema.Field(int, 5, pos),
                "hsc_yield": schema.Field(
                    float,
                    0.5,
                    schema.unit,
                    "the share of the haptic deflection accepted (OUR VALUE, no data; range 0-1: all)",
                ),
                "demo_std": schema.Field(float, 0.01, nonneg, rad),
            },
            "operator": schema.operator_table(device="ideal"),
            "demos": {**schema.DEMOS, "n_demos": schema.Field(int, 10, pos)},
            "model": {
                "n_components": schema.Field(int, 1, pos, "skill Gaussians (paper 002: one) besides the variant"),
                "n_iter": schema.Field(int, 50, pos, "EM iterations"),
                "n_restarts": schema.Field(int, 2, pos),
                "reg": schema.Field(float, 1e-3, pos, "relative covariance regularisation (manifold.fit_gmm)"),
                "keep_radius": schema.Field(float, 0.15, pos, "m, demonstration poses kept around the cap"),
                "stride": schema.Field(int, 2, pos, "every stride-th demonstration step"),
                "variant_cov": schema.Field(float, 10.0, pos, "Sigma_var = variant_cov I_6 (paper 002 Sec. IV-C)"),
                "variant_weight": schema.Field(float, 0.5, schema.unit, "the variant's prior (paper: equal priors)"),
                **schema.MODEL_PATH,
            },
            "predictor": {**schema.BUILDER},
            "arbiter": {
                "method": schema.Field(
                    str, "ssc", schema.one_of("man", "hsc", "ssc"), "the condition of sweeps and tuning"
                ),
                "sigma_h_x": schema.Field(
                    float, 0.5, pos, "Sigma_H (SSC, S^3 coordinates; paper 002: 0.5, 0.5, 0.001)"
                ),
                "sigma_h_y": schema.Field(float, 0.5, pos),
                "sigma_h_z": schema.Field(float, 0.001, pos),
                "r_h_x": schema.Field(float, 75.0, pos, "R_H (HSC; paper 002: 75, 75, 150)"),
                "r_h_y": schema.Field(float, 75.0, pos),
                "r_h_z": schema.Field(float, 150.0, pos),
                **schema.BUILDER,
            },
            "sweep": dict(schema.SWEEP),
            "tune": dict(schema.TUNE),
        },
    )


SCHEMA = _schema()
"""The config keys of the collimator experiment (configs/collimator.toml; ``jaxtele config keys collimator``)."""
