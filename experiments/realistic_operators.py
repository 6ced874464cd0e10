"""The calibrated realistic operators of issue 12 as config overrides of the shipped configs.

The operator itself is ``jaxtele.sim.operators.realistic(task)`` (its values and sources:
experiments/results/operator_calibration.md); here, the task settings of the calibrated runs:
paper 001's pointing set-up with the calibrated split of the skeleton's joint variance. Used by
calibrate_operator.py, realistic_operator_runs.py and assistance_map.py.
"""
from __future__ import annotations

from jaxtele import config as C
from jaxtele.sim import operators as ops

POINTING_SKELETON = {"bias_var": 0.0392, "noise_var": 0.0008, "corr_time": 0.5}   # the calibrated split (98 % bias)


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
    return C.load("peg_in_hole").replace(physics=physics, **o, **over)


def pointing_config(bias_var=POINTING_SKELETON["bias_var"], noise_var=POINTING_SKELETON["noise_var"],
                    corr_time=POINTING_SKELETON["corr_time"], physics="kinematic", **over):
    """configs/pointing.toml with paper 001's set-up (goal layout, joint blend, skeleton) and the
    realistic facing operator; device "ideal" (the skeleton's joint error is the tracking noise)."""
    return C.load("pointing").replace(physics=physics, **operator_overrides("pointing"), **{
        "operator.device": "ideal", "task.layout": "paper001", "task.blend": "joint", "task.skeleton": True,
        "task.skeleton_bias_var": bias_var, "task.skeleton_noise_var": noise_var,
        "task.skeleton_corr_time": corr_time}, **over)
