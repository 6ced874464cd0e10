"""The calibrated realistic operators as config overrides of the shipped configs.

The operator itself is ``jaxtele.sim.operators.realistic(task)`` (its values and sources:
experiments/results/operator_calibration.md); here, the task settings of the calibrated runs:
paper 001's pointing set-up with the calibrated split of the skeleton's joint variance. Used by
calibrate_operator.py, realistic_operator_runs.py and assistance_map.py.
"""

from __future__ import annotations

from jaxtele.engine import config
from jaxtele.sim import operators as ops

# The skeleton residual's split, calibrated to the literature direct-mode time (calibrate_operator.py
# ``direct_mode_time``; experiments/results/operator_calibration.md): all of paper 001's 0.04 rad^2 as
# per-trial bias, the bound nearest the target (corr_time 0.5 s: OUR VALUE, inert without AR(1) noise).
POINTING_SKELETON = {"bias_var": 0.04, "noise_var": 0.0, "corr_time": 0.5}
# The operator's adaptation to the assistance when on (jaxtele.sim.operators model item 10): a 1 s
# time constant (OUR VALUE, the module's value for "on"); relaxed / stiff / deviation keep the
# module's defaults (OUR VALUES).
ADAPTATION_RATE = 1.0


def operator_overrides(task: str) -> dict:
    params, device = ops.realistic(task)
    return {**{f"operator.{k}": v for k, v in params.items()}, **{f"operator.{k}": v for k, v in device.items()}}


def peg_config(perception_lateral=None, perception_depth=None, physics="kinematic", **over):
    """configs/peg_in_hole.toml with the realistic VR-headset operator (kinematic physics by default)."""
    o = operator_overrides("peg_in_hole")
    if perception_lateral is not None:
        o["operator.perception_noise_lateral"] = perception_lateral
    if perception_depth is not None:
        o["operator.perception_noise_depth"] = perception_depth
    return config.load("peg_in_hole").replace(physics=physics, **o, **over)


def pointing_config(
    bias_var=POINTING_SKELETON["bias_var"],
    noise_var=POINTING_SKELETON["noise_var"],
    corr_time=POINTING_SKELETON["corr_time"],
    physics="kinematic",
    **over,
):
    """configs/pointing.toml with paper 001's set-up (goal layout, joint blend, skeleton) and the
    realistic facing operator; device "ideal" (the skeleton's joint error is the tracking noise)."""
    return config.load("pointing").replace(
        physics=physics,
        **operator_overrides("pointing"),
        **{
            "operator.device": "ideal",
            "task.layout": "paper001",
            "task.blend": "joint",
            "task.skeleton": True,
            "task.skeleton_bias_var": bias_var,
            "task.skeleton_noise_var": noise_var,
            "task.skeleton_corr_time": corr_time,
        },
        **over,
    )
