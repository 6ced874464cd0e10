"""Experiment configs: TOML files (``tomllib``) checked against a schema with types and defaults.

A config names its experiment and holds one table per stage of the pipeline. Every key has a type
and a default (a missing key takes the default); an unknown key, a value of the wrong type or a
value out of range raises ``ValueError`` naming the file, the table and the key, e.g.
``reach.toml: [operator] speed_cv: expected float, got str``. Integers are accepted where a float
is expected; booleans are never taken for numbers.

Top level (all experiments)::

    experiment = "reach"       # "reach" | "peg_in_hole" | "pointing", or "package.module:RECIPE" (required)
    name = "reach"             # output folder <out>/<name>/ (default: the file's stem)
    description = ""
    seed = 0                   # jax.random.PRNGKey(seed): demonstrations, fits, trials
    n_trials = 1000            # randomized trials (per alpha / per method)
    batch_size = 256           # trials per compiled call (one progress-bar update per chunk)
    physics = "auto"           # "auto" | "mjx" | "kinematic" for the trials; auto: MJX on an
                               # accelerator, kinematic on a CPU (``resolve_physics``)
    n_steps = 0                # control steps per trial; 0: the task's timeout / dt

Tables: ``[task]`` (the task's constructor arguments), ``[operator]`` (``OperatorParams`` fields,
plus ``device`` = "vr_controller" | "depth_camera" | "ideal" and the device's ``vr_mapping``,
``mapping_gamma``, ``mirror``; every float key range-checked by ``operators.RANGES``), ``[demos]`` (n_demos, physics),
``[model]`` (the fit), ``[predictor]``, ``[arbiter]``; their keys per experiment are in
``SCHEMAS`` (``jaxtele.config.describe(experiment)`` prints them).

Bring your own (every experiment):

- ``experiment = "package.module:RECIPE"``: an experiment of your own, a
  ``jaxtele.recipes.Recipe`` by import path (a module next to the config file is found too) whose
  ``schema`` names the built-in experiment whose config keys it takes (``"reach"``, ...);
  ``experiment_schema`` registers that schema under the import path.
- ``[robot] mjcf = "my_arm.xml"`` (reach): your robot's MJCF with its arm named in the table
  (``joints``, ``actuators``, ``ee_site``, ``home``, ``vel_limit``) and the box the objects are
  drawn in (``goal_low``, ``goal_high``); see ``jaxtele.recipes.reach``.
- ``[demos] path = "my_demos.npz"``: demonstrations in the ``jaxtele.demos/1`` schema
  (``jaxtele.sim.demos``; ``demos.from_arrays`` converts a plain (N, T, D) array and frames) are
  fitted instead of recorded ones; ``[model] path = "results/reach"``: a saved model (a run
  folder, or its ``model/`` checkpoint) is used instead of fitting. Relative paths are relative
  to the config file.
- ``[predictor] builder = "package.module:function"`` / ``[arbiter] builder = ...``: a loop
  builder by import path (``make_predictor(loop, sample, values, soft) -> Predictor``,
  ``make_arbiter(loop, values, soft) -> Arbiter``; ``jaxtele.recipes.registry.resolve``), or a
  built-in name (``registry.PREDICTORS`` / ``registry.ARBITERS``); empty: the experiment's own.
  A module next to the config file is found too. ``[predictor] params`` / ``[arbiter] params``:
  {name = float} extra parameters of such a builder, traced as ``predictor.<name>`` /
  ``arbiter.<name>`` (sweepable and tunable like the built-in ones).

``parse_set("arbiter.alpha=0.3") -> (key, value)`` reads a command-line override (the value as a
TOML value, else a string); ``to_toml(cfg)`` writes a config back as TOML (``jaxtele config show``).

``load(path_or_name) -> Config`` returns the typed, frozen config (defaults filled in; see
``Config``); ``shipped()`` lists the configs that come with the package (``jaxtele list``). Inner
code reads attributes of the ``Config`` (``cfg.arbiter.alpha``), never a raw dict.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
import json
import math
import os
import sys
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional

import jax

from jaxtele.sim import operators as ops
from jaxtele.sim.handrail import HandrailParams
from jaxtele.sim.trial import PHYSICS
from jaxtele.static import FrozenMap, static_dataclass

__all__ = ["Field", "Config", "SCHEMAS", "EXPERIMENTS", "DEVICES", "DEVICE_KEYS", "load", "loads", "validate", "shipped",
           "shipped_path", "describe", "operator_params", "device_params", "table_type",
           "parse_set", "apply_sets", "to_toml", "resolve_physics", "PATH_KEYS", "import_object",
           "experiment_schema"]


class Field(NamedTuple):
    """One config key: its type (int, float, str, bool or list-of-float), default and an optional
    check(value) -> error text or None."""
    type: Any
    default: Any
    check: Optional[Callable] = None
    help: str = ""


FLOATS = "list of float"
STRS = "list of str"


def _pos(v):
    return None if v > 0 else "expected > 0"


def _nonneg(v):
    return None if v >= 0 else "expected >= 0"


def _unit(v):
    return None if 0 <= v <= 1 else "expected a value in [0, 1]"


def _unit_list(v):
    if not v:
        return "expected a non-empty list"
    return None if all(0 <= x <= 1 for x in v) else "expected values in [0, 1]"


def _one_of(*choices):
    def check(v):
        return None if v in choices else f"expected one of {choices}, got {v!r}"
    return check


def _range_check(params_type, name):
    """The config check of an operator / device field: its one range in ``operators.RANGES``."""
    return lambda v: ops.field_error(params_type, name, v)


DEVICE_KEYS = ("vr_mapping", "mapping_gamma", "mirror")
"""``DeviceParams`` fields set in [operator] on top of the named device (defaults: off)."""


def _operator_fields():
    fields = {name: Field(float, float(default), _range_check(ops.OperatorParams, name)) for name, default in
              zip(ops.OperatorParams._fields, ops.OperatorParams())}
    fields["device"] = Field(str, "vr_controller", _one_of("vr_controller", "depth_camera", "ideal"),
                             "the input device model (jaxtele.sim.operators)")
    for name in DEVICE_KEYS:
        fields[name] = Field(float, float(getattr(ops.DeviceParams(), name)), _range_check(ops.DeviceParams, name),
                             f"DeviceParams.{name} of the device (jaxtele.sim.operators)")
    return fields


EXPERIMENTS = ("reach", "peg_in_hole", "pointing", "ear")

_TOP = {
    "experiment": Field(str, None, _one_of(*EXPERIMENTS)),
    "name": Field(str, None),
    "description": Field(str, ""),
    "seed": Field(int, 0, _nonneg),
    "n_trials": Field(int, 1000, _pos),
    "batch_size": Field(int, 256, _pos),
    "physics": Field(str, "auto", _one_of("auto", *PHYSICS), "auto: mjx on an accelerator, kinematic on a CPU"),
    "n_steps": Field(int, 0, _nonneg),
}

def _float_table(v):
    bad = [k for k, x in v.items() if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)]
    if bad:
        return f"expected a table of finite floats, got non-numbers for {bad}"
    bad = [k for k in v if not str(k).isidentifier()]
    return f"expected identifiers as names, got {bad}" if bad else None


_PATH = Field(str, "", None, "")
_DEMOS = {
    "n_demos": Field(int, 15, _pos, "demonstrations recorded by the noise-free operator"),
    "physics": Field(str, "kinematic", _one_of(*PHYSICS)),
    "path": _PATH._replace(help="an npz of demonstrations (jaxtele.demos/1) to fit instead of recording them"),
}
_MODEL_PATH = {"path": _PATH._replace(help="a saved model (a run folder or its model/ checkpoint) instead of fitting")}
_BUILDER = {"builder": Field(str, "", None, "'package.module:function' or a built-in name; empty: the experiment's"),
            "params": Field(dict, {}, _float_table, "extra float parameters of the builder (traced, by name)")}

PATH_KEYS = (("demos", "path"), ("model", "path"), ("robot", "mjcf"))
"""Keys holding file paths: relative ones are relative to the config file (``load``)."""

_TPHSMM = {
    "n_states": Field(int, 3, _pos, "K"),
    "max_duration": Field(int, 0, _nonneg, "longest state duration in steps; 0: 2 T / K"),
    "n_iter": Field(int, 10, _pos, "EM iterations"),
    "n_restarts": Field(int, 1, _pos),
}


_SMOOTH = {
    "path_weight": Field(float, 0.0, _nonneg, "cost = completion_time + path_weight * path_length"),
}

_SWEEP = {
    **_SMOOTH,
    "mode": Field(str, "grid", _one_of("grid", "random"), "grid: the product of every parameter's "
                  "values; random: n_points points of the design in [low, high]"),
    "design": Field(str, "sobol", _one_of("sobol", "lhs", "uniform"), "random mode: scrambled Sobol, Latin "
                    "hypercube (scipy.stats.qmc) or independent uniform draws"),
    "n_points": Field(int, 100, _pos, "random mode: parameter points"),
    "n_trials": Field(int, 256, _pos, "trials per point (the same trials at every point)"),
    "chunk": Field(int, 4096, _pos, "trial evaluations per compiled call (a multiple of the devices)"),
    "metric": Field(str, "cost", None, "the metric that ranks the points and colours the heatmaps"),
    "params": Field(dict, {}, None, 'name = {low, high, n} (grid), {low, high} (random) or {values = [...]}'),
}

_TUNE = {
    **_SMOOTH,
    "params": Field(dict, {}, None, "name = {low, high}: tuned within these bounds from the config's value"),
    "optimizer": Field(str, "adam", _one_of("adam", "sgd"), "optax optimiser"),
    "learning_rate": Field(float, 0.05, _pos, "in units of each parameter's range (high - low)"),
    "steps": Field(int, 40, _pos, "optimiser steps"),
    "batch": Field(int, 64, _pos, "training trials per step (fresh trials each step)"),
    "n_test": Field(int, 1000, _pos, "held-out trials for the hard metrics"),
    "checkpoint_every": Field(int, 5, _pos, "steps between orbax checkpoints"),
    "sharpness": Field(float, 50.0, _pos, "soft switches (jaxtele.arbitration smooth=True)"),
    "gamma": Field(float, 1e-3, _pos, "soft-DTW of the TP-HSMM predictor (m^2)"),
    "temperature": Field(float, 0.005, _pos, "soft success margin (m)"),
    "belief_gradient": Field(bool, False, None, "differentiate through the belief's path dependence too "
                             "(exact but explodes over long noisy loops; jaxtele.pipeline)"),
}


def _vec3(v):
    return None if len(v) == 3 else f"expected 3 values (x, y, z), got {len(v)}"


_ROBOT = {
    "mjcf": Field(str, "", None, "your robot's MJCF file (empty: the shipped dual UR3); relative to the config file"),
    "joints": Field(STRS, [], None, "the arm's hinge joints, base to tip (full names in the MJCF)"),
    "actuators": Field(STRS, [], None, "their position actuators (default: named as the joints)"),
    "ee_site": Field(str, "ee", None, "the end-effector site"),
    "base_site": Field(str, "", None, "the arm's base-frame site (optional)"),
    "home": Field(FLOATS, [], None, "rad, the start pose (default: 0 for every joint)"),
    "vel_limit": Field(FLOATS, [], None, "rad/s per joint (default 3.0 each)"),
    "goal_low": Field(FLOATS, [0.2, -0.2, 0.1], _vec3, "m, the corner of the box the objects are drawn in"),
    "goal_high": Field(FLOATS, [0.4, 0.2, 0.1], _vec3, "m, its opposite corner (equal z: objects at one height)"),
}


def _schemas():
    op = _operator_fields()
    reach = {
        "task": {"n_objects": Field(int, 2, _pos), "success_radius": Field(float, 0.03, _pos),
                 "near_radius": Field(float, 0.10, _pos), "hold_time": Field(float, 0.5, _nonneg),
                 "timeout": Field(float, 10.0, _pos), "min_separation": Field(float, 0.10, _pos)},
        "operator": op,
        "demos": dict(_DEMOS),
        "model": dict(_TPHSMM),
        "predictor": {"beta": Field(float, 50.0, _nonneg, "eq 18"),
                      "discount": Field(float, 1.0, lambda v: None if 0 < v <= 1 else "expected a value in (0, 1]",
                                        "forgetting DTW: a point n steps back weighs discount^n (1: paper 000)")},
        "arbiter": {"alpha": Field(float, 0.5, _unit, "eq 29 assistance level"),
                    "threshold": Field(float, 0.5, _unit, "eq 21 confidence threshold"),
                    "case_change_prob": Field(float, 1.0, _unit, "Fig. 4 mind-change case")},
        "robot": dict(_ROBOT),
        "analysis": {"fractions": Field(FLOATS, [0.1 * i for i in range(1, 11)], _unit_list,
                                        "observed fractions for the accuracy curve")},
    }
    peg = {
        "task": {"left_jitter": Field(float, 0.03, _nonneg), "start_jitter": Field(float, 0.0, _nonneg),
                 "near_radius": Field(float, 0.10, _pos), "timeout": Field(float, 15.0, _pos),
                 "lateral_tolerance": Field(float, 0.004, _pos),
                 "wrist_aim_std": Field(float, 0.0, _nonneg, "rad, per-trial orientation aiming error of the "
                                        "operator's wrist (sim.orientation; 0: off)"),
                 "wrist_tremor_std": Field(float, 0.0, _nonneg, "rad, correlated orientation noise (0: off)"),
                 "wrist_tremor_time": Field(float, 0.1, _pos, "s, its correlation time"),
                 "hand_drift_std": Field(float, 0.0, _nonneg, "m, drift of the left hand holding the slot (0: off)"),
                 "hand_drift_time": Field(float, 2.0, _pos, "s, its correlation time"),
                 "contacts": Field(bool, False, None, "MJX contacts between the peg and the slot (a misaligned "
                                   "peg jams)")},
        "operator": op,
        "demos": dict(_DEMOS),
        "model": {**_TPHSMM, "n_states": Field(int, 4, _pos, "K")},
        "predictor": {"beta": Field(float, 50.0, _nonneg)},
        "arbiter": {"alphas": Field(FLOATS, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5], _unit_list,
                                    "fixed assistance levels (Fig. 7)"),
                    "alpha": Field(float, 0.3, _unit, "assistance level of sweeps and tuning"),
                    "threshold": Field(float, 0.0, _unit, "eq 21 confidence threshold (one goal: "
                                       "confidence 1, so 0 is a fixed alpha)")},
    }
    pointing = {
        "task": {"goal_jitter": Field(float, 0.0, _nonneg), "radius": Field(float, 0.13, _pos),
                 "hold_time": Field(float, 2.0, _nonneg), "timeout": Field(float, 15.0, _pos),
                 "layout": Field(str, "scene", _one_of("scene", "paper001"), "goal layout (tasks.pointing)"),
                 "blend": Field(str, "cartesian", _one_of("cartesian", "joint"),
                                "blend end-effector targets, or IK joint commands (paper 001 eq 12)"),
                 "skeleton": Field(bool, False, None, "A_tel through the skeleton regression (sim.skeleton); "
                                   "needs blend = 'joint'"),
                 "skeleton_bias_var": Field(float, 0.02, _nonneg, "rad^2, per-trial joint bias (OUR VALUE: half "
                                            "of paper 001's 0.04)"),
                 "skeleton_noise_var": Field(float, 0.02, _nonneg, "rad^2, AR(1) joint noise (OUR VALUE: half)"),
                 "skeleton_corr_time": Field(float, 0.5, _nonneg, "s, AR(1) correlation time (OUR VALUE)")},
        "operator": {**op, "device": Field(str, "depth_camera", op["device"].check)},
        "demos": {**_DEMOS, "n_demos": Field(int, 50, _pos)},
        "model": {"n_iter": Field(int, 200, _pos, "Adam steps of ioc.fit"),
                  "learning_rate": Field(float, 0.05, _pos), "horizon": Field(int, 100, _pos,
                                                                              "demonstration steps used")},
        "predictor": {"beta": Field(float, 0.0, _nonneg, "distance-prior weight (ioc_predictor)"),
                      "distance_beta": Field(float, 5.0, _nonneg, "the Fig. 8 distance-prior baseline")},
        "arbiter": {"alpha_min": Field(float, 0.0, _unit), "gate_distance": Field(float, 0.6, _nonneg),
                    "sigmoid_a": Field(float, 10.0), "sigmoid_o": Field(float, 5.0),
                    "step_threshold": Field(float, 0.6, _unit), "step_c": Field(float, 0.4, _unit),
                    "method": Field(str, "sigmoid", _one_of("sigmoid", "step", "none"),
                                    "the arbiter of sweeps and tuning")},
    }
    for schema in (reach, peg, pointing):
        schema["demos"].update(path=_DEMOS["path"])
        schema["model"].update(_MODEL_PATH)
        schema["predictor"].update(_BUILDER)
        schema["arbiter"].update(_BUILDER)
        schema["sweep"] = dict(_SWEEP)
        schema["tune"] = dict(_TUNE)
    return {"reach": reach, "peg_in_hole": peg, "pointing": pointing, "ear": _ear_schema()}


def _splits(v):
    bad = [k for k, s in v.items() if not (isinstance(s, list) and len(s) == 3
                                           and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in s))]
    if bad:
        return f"expected task = [train, val, test] counts (ints >= 0), got {bad}"
    if set(v) != {"jar", "animal", "erase"}:
        return f"expected the tasks jar, animal, erase, got {sorted(v)}"
    return None


def _ear_schema():
    """Paper 004 (``jaxtele.recipes.ear``): the perception bounds, the scripted expert's
    demonstrations, SAP / R+NN training, the tables and the closed loop (top-level n_trials:
    closed-loop trials per operator)."""
    ear_tables = ("iv", "v", "vi", "fig6", "closed_loop")
    return {
        "task": {"n_points": Field(int, 8192, _pos, "wrist-camera point cloud size"),
                 "max_planes": Field(int, 16, _pos, "plane slots (the dynamic domain's bound)")},
        "demos": {"splits": Field(dict, {"jar": [25, 5, 9], "animal": [4, 1, 2], "erase": [15, 4, 6]}, _splits,
                                  "demonstrations per task [train, val, test] (Table III)"),
                  "seed": Field(int, 0, _nonneg, "demonstration i of task t from seed * 100000 + t * 10000 + i"),
                  "p_variant": Field(float, 0.1, _unit, "probability the expert flips one parameter"),
                  "workers": Field(int, 1, _pos, "processes generating demonstrations"),
                  "path": _PATH._replace(help="an npz cache of the demonstrations: read when it exists, else written")},
        "model": {"d_feature": Field(int, 16, _pos, "d_f"), "hidden": Field(int, 32, _pos),
                  "sap_epochs": Field(int, 200, _pos), "rnn_epochs": Field(int, 500, _pos),
                  "batch_size": Field(int, 10, _pos), "learning_rate": Field(float, 1e-3, _pos),
                  "n_seeds": Field(int, 5, _pos, "models per cell (initialisation and batch order)"),
                  **_MODEL_PATH},
        "analysis": {"tables": Field(STRS, list(ear_tables),
                                     lambda v: None if set(v) <= set(ear_tables) else f"expected a subset of {ear_tables}"),
                     "few_shot": Field(int, 8, _nonneg, "Fig. 6: 0..few_shot jar demonstrations")},
        "closed_loop": {"dt": Field(float, 0.05, _pos, "s"), "accept_time": Field(float, 0.5, _nonneg,
                                                                                 "s, one button press (OUR VALUE)"),
                        "menu_time": Field(float, 4.0, _nonneg, "s, an action chosen in the standard menu (OUR VALUE)"),
                        "hand_speed": Field(float, 0.25, _pos, "m/s, controller speed (OUR VALUE)"),
                        "hand_rot_speed": Field(float, 1.0, _pos, "rad/s (OUR VALUE)"),
                        "tremor": Field(float, 0.004, _nonneg, "m, controller jitter per axis (OUR VALUE)"),
                        "tremor_rot": Field(float, 0.02, _nonneg, "rad, per axis (OUR VALUE)"),
                        "pos_tol": Field(float, 0.005, _pos, "m, the action's goal reached (OUR VALUE)"),
                        "rot_tol": Field(float, 0.05, _pos, "rad (OUR VALUE)"),
                        "action_timeout": Field(float, 10.0, _pos, "s, the operator gives up on a mode"),
                        "snap_speed": Field(float, 0.1, _pos, "m/s, the arm's snap motion"),
                        "snap_rot_speed": Field(float, 0.5, _pos, "rad/s"),
                        "operator": Field(str, "accept_sap", _one_of("menu", "accept_sap", "accept_rnn"),
                                          "the operator of sweeps and tuning (a run does every one)"),
                        "tasks": Field(STRS, ["jar", "animal", "erase"],
                                       lambda v: None if v and set(v) <= {"jar", "animal", "erase"}
                                       else "expected a non-empty subset of jar, animal, erase",
                                       "the tasks whose test demonstrations the closed loop runs")},
        "arm": {"scene": Field(str, "collimator", None, "physics = mjx: the scene whose robot's arm holds the tool"),
                "arm": Field(int, 0, _nonneg, "the arm of the robot (the others hold their home poses)"),
                "frame": Field(FLOATS, [-0.1, 0.0, 0.75], _vec3, "m, the EAR base frame's world position"),
                "n_iter": Field(int, 3, _pos, "IK iterations per control step"),
                "start_ik_iters": Field(int, 60, _nonneg, "IK iterations from home to an episode's start")},
        "sweep": dict(_SWEEP),
        "tune": dict(_TUNE),
    }


SCHEMAS = _schemas()


def _handrail_schema():
    """Paper 003 (``jaxtele.recipes.handrail``, ``jaxtele.sim.handrail``: every default there with its
    source); top-level n_trials: reaches per Table 1 test set and trials per closed-loop group."""
    task = {k: Field(int if isinstance(v, int) else float, v, _nonneg, "jaxtele.sim.handrail.HandrailParams")
            for k, v in HandrailParams()._asdict().items()}
    task["test_days"] = Field(FLOATS, [8.0, 9.0], None, "recording days of the test sets (Table 1's 6/16, 10/7)")
    op = _operator_fields()
    op["device"] = Field(str, "ideal", op["device"].check, "the input device model (jaxtele.sim.operators)")
    op["delay"] = Field(float, 5.0, op["delay"].check, "s, round trip (paper 003: 2-10 s)")
    schema = {
        "task": task,
        "operator": op,
        "demos": {"train_days": Field(int, 8, _pos, "days 0 .. train_days-1 record the training reaches"),
                  "n_per_day": Field(int, 25, _pos, "training reaches per day"),
                  "delay": Field(float, 5.0, _nonneg, "s, the delay of the training reaches"),
                  "sample_every": Field(int, 10, _pos, "control steps per tracker sample (10: 5 Hz)"),
                  "path": _DEMOS["path"]},
        "model": {"method": Field(str, "amm", _one_of("mean", "nn", "hmm", "amm"), "the closed loop's classifier"),
                  "n_points": Field(int, 32, _pos, "template points (mean trajectory, nearest neighbour)"),
                  "n_states": Field(int, 4, _pos, "HMM states per rail"), "n_iter": Field(int, 20, _pos, "HMM EM"),
                  "n_restarts": Field(int, 2, _pos), "n_bins": Field(int, 20, _pos, "AMM distance bins"),
                  "score_threshold": Field(float, 0.01, _unit, "AMM candidate score"),
                  "stability_rate": Field(float, 0.8, _unit, "AMM moving-average rate"), **_MODEL_PATH},
        "predictor": {"threshold_scale": Field(float, 1.0, _nonneg, "factor on the zero-false-alarm thresholds"),
                      **_BUILDER},
        "arbiter": {"alpha": Field(float, 1.0, _unit, "control to the robot once classified (1: autonomous)"),
                    **_BUILDER},
        "analysis": {"delays": Field(FLOATS, [2.0, 5.0, 10.0], None, "s, the closed-loop delays")},
        "sweep": dict(_SWEEP),
        "tune": dict(_TUNE),
    }
    return schema


SCHEMAS["handrail"] = _handrail_schema()
EXPERIMENTS = EXPERIMENTS + ("handrail",)
_TOP["experiment"] = Field(str, None, _one_of(*EXPERIMENTS))


def _collimator_schema():
    """Paper 002 (``jaxtele.recipes.collimator``): the task and the operator's orientation
    (``jaxtele.sim.collimator.PoseParams``, the same defaults), the skill GMM, Sigma_H and R_H."""
    rad = "rad (jaxtele.sim.collimator.PoseParams)"
    return {
        "task": {"location": Field(str, "P1", _one_of("P0", "P1", "P2"), "the collimator's location of sweeps and "
                                   "tuning (a run does every one of locations)"),
                 "locations": Field(STRS, ["P1", "P2"], None, "the locations of a run (paper 002: P1, P2)"),
                 "timeout": Field(float, 30.0, _pos), "location_jitter": Field(float, 0.0, _nonneg, "m"),
                 "zone_radius": Field(float, 0.08, _pos, "m, the manipulation zone (paper 002 Sec. IV-D)"),
                 "tilt_std": Field(float, 0.03, _nonneg, rad), "yaw_std": Field(float, 0.03, _nonneg, rad),
                 "rot_motor_noise": Field(float, 0.01, _nonneg, "rad/sqrt(s)"),
                 "max_rot_correction": Field(float, 0.5, _pos, rad), "rot_width": Field(float, 0.1, _pos, rad),
                 "grasp_pos_tol": Field(float, 0.01, _pos, "m"), "grasp_rot_tol": Field(float, 0.087, _pos, rad),
                 "pin_length": Field(float, 0.04, _pos, "m"),
                 "unlock_angle": Field(float, math.radians(10.0), _pos, "rad (10 deg)"),
                 "pin_tilt_tol": Field(float, 0.07, _pos, rad), "pin_xy_tol": Field(float, 0.006, _pos, "m"),
                 "yaw_tol": Field(float, 0.035, _pos, rad), "lock_tol": Field(float, 0.035, _pos, rad),
                 "settle_time": Field(float, 0.3, _pos, "s"), "still_speed": Field(float, 0.01, _pos, "m/s"),
                 "still_rate": Field(float, 0.05, _pos, "rad/s"), "park_time": Field(float, 1.0, _pos, "s"),
                 "wrist_stiffness": Field(float, 1.0, _pos, "N m/rad"),
                 "wrist_damping": Field(float, 0.05, _nonneg, "N m s/rad"),
                 "interface_inertia": Field(float, 0.05, _pos, "kg m^2"),
                 "interface_damping": Field(float, 0.5, _pos, "N m s/rad"),
                 "hsc_substeps": Field(int, 5, _pos), "hsc_yield": Field(float, 0.5, _unit),
                 "demo_std": Field(float, 0.01, _nonneg, rad)},
        "operator": {**_operator_fields(), "device": Field(str, "ideal", _one_of("vr_controller", "depth_camera", "ideal"),
                                                            "the input device model (jaxtele.sim.operators)")},
        "demos": {**_DEMOS, "n_demos": Field(int, 10, _pos)},
        "model": {"n_components": Field(int, 1, _pos, "skill Gaussians (paper 002: one) besides the variant"),
                  "n_iter": Field(int, 50, _pos, "EM iterations"), "n_restarts": Field(int, 2, _pos),
                  "reg": Field(float, 1e-3, _pos, "relative covariance regularisation (manifold.fit_gmm)"),
                  "keep_radius": Field(float, 0.15, _pos, "m, demonstration poses kept around the cap"),
                  "stride": Field(int, 2, _pos, "every stride-th demonstration step"),
                  "variant_cov": Field(float, 10.0, _pos, "Sigma_var = variant_cov I_6 (paper 002 Sec. IV-C)"),
                  "variant_weight": Field(float, 0.5, _unit, "the variant's prior (paper: equal priors)"),
                  **_MODEL_PATH},
        "predictor": {**_BUILDER},
        "arbiter": {"method": Field(str, "ssc", _one_of("man", "hsc", "ssc"), "the condition of sweeps and tuning"),
                    "sigma_h_x": Field(float, 0.5, _pos, "Sigma_H (SSC, S^3 coordinates; paper 002: 0.5, 0.5, 0.001)"),
                    "sigma_h_y": Field(float, 0.5, _pos), "sigma_h_z": Field(float, 0.001, _pos),
                    "r_h_x": Field(float, 75.0, _pos, "R_H (HSC; paper 002: 75, 75, 150)"),
                    "r_h_y": Field(float, 75.0, _pos), "r_h_z": Field(float, 150.0, _pos), **_BUILDER},
        "sweep": dict(_SWEEP),
        "tune": dict(_TUNE),
    }


SCHEMAS["collimator"] = _collimator_schema()
EXPERIMENTS = EXPERIMENTS + ("collimator",)
_TOP["experiment"] = Field(str, None, _one_of(*EXPERIMENTS))


def _type_name(v):
    return {bool: "bool", int: "int", float: "float", str: "str", list: "list", dict: "table"}.get(
        type(v), type(v).__name__)


def _coerce(where, key, field: Field, v):
    want = field.type
    if want is STRS:
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise ValueError(f"{where} {key}: expected list of str, got {_type_name(v)}")
        v = list(v)
    elif want is FLOATS:
        if not isinstance(v, list):
            raise ValueError(f"{where} {key}: expected list of float, got {_type_name(v)}")
        out = []
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ValueError(f"{where} {key}: expected list of float, got an element of type {_type_name(x)}")
            out.append(float(x))
        v = out
    elif want is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{where} {key}: expected float, got {_type_name(v)}")
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"{where} {key}: expected a finite float, got {v}")
    elif want is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{where} {key}: expected int, got {_type_name(v)}")
    elif not isinstance(v, want) or (want is not bool and isinstance(v, bool)):
        raise ValueError(f"{where} {key}: expected {want.__name__}, got {_type_name(v)}")
    if field.check is not None:
        msg = field.check(v)
        if msg:
            raise ValueError(f"{where} {key}: {msg}")
    return v


def _freeze_value(v):
    if isinstance(v, list):
        return tuple(_freeze_value(x) for x in v)
    if isinstance(v, dict):
        return FrozenMap((k, _freeze_value(x)) for k, x in v.items())
    return v


def _thaw_value(v):
    if isinstance(v, tuple):
        return [_thaw_value(x) for x in v]
    if isinstance(v, Mapping):
        return {k: _thaw_value(x) for k, x in v.items()}
    return v


@functools.lru_cache(maxsize=None)
def table_type(experiment: str, table: str) -> type:
    """The frozen dataclass of one table of an experiment's config (fields typed by the schema)."""
    fields = SCHEMAS[experiment][table]
    py = {float: float, int: int, str: str, bool: bool, dict: Mapping, FLOATS: tuple, STRS: tuple}
    words = "".join(c if c.isalnum() else "_" for c in f"{experiment}_{table}").split("_")
    return dataclasses.make_dataclass(
        "".join(p.capitalize() for p in words) + "Table",
        [(k, py.get(f.type, Any)) for k, f in fields.items()], frozen=True)


@static_dataclass
class Config:
    """A validated config: frozen, typed, hashed by value (a static argument of jit).

    Top-level keys are attributes (``cfg.seed``, ``cfg.physics``); each table is a frozen
    dataclass attribute (``cfg.arbiter.alpha``, ``cfg.sweep.params``); lists are tuples and
    tables of tables ``FrozenMap``s. ``replace`` returns a new, re-validated config;
    ``as_dict`` the plain dict (results.json). ``source``: the file it came from.
    """
    experiment: str
    name: str
    description: str
    seed: int
    n_trials: int
    batch_size: int
    physics: str
    n_steps: int
    tables: FrozenMap
    source: str = dataclasses.field(default="config", compare=False)
    base_dir: str = dataclasses.field(default="", compare=False)

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        tables = object.__getattribute__(self, "tables")
        if name in tables:
            return tables[name]
        raise AttributeError(f"config of {self.experiment!r} has no key or table {name!r}")

    def as_dict(self) -> dict:
        """The config as plain TOML-like data: {key: value, table: {key: value}}."""
        out = {f: getattr(self, f) for f in _TOP}
        for t, obj in self.tables.items():
            out[t] = {k: _thaw_value(getattr(obj, k)) for k in SCHEMAS[self.experiment][t]}
        return out

    def replace(self, **changes) -> "Config":
        """A new config with ``changes``: top-level keys (``physics="kinematic"``) or dotted table
        keys (``**{"arbiter.alpha": 0.3}``); validated like a file."""
        raw = self.as_dict()
        for key, value in changes.items():
            if "." in key:
                table, k = key.split(".", 1)
                if table not in raw:
                    raise ValueError(f"{self.source}: {key}: unknown table {table!r} "
                                     f"(known: {', '.join(self.tables)})")
                raw[table][k] = _thaw_value(value)
            else:
                raw[key] = _thaw_value(value)
        return validate(raw, self.source, self.base_dir)


def validate(raw: dict, source: str = "config", base_dir=None) -> Config:
    """Check a parsed config against its experiment's schema; returns the typed ``Config`` with the
    defaults filled in. source: the name used in error messages (the file name); base_dir: the
    folder relative paths (``PATH_KEYS``) are read from (default: the working folder)."""
    if isinstance(raw, Config):
        raw = raw.as_dict()
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: expected a table, got {_type_name(raw)}")
    if "experiment" not in raw:
        raise ValueError(f"{source}: experiment: missing (expected one of {EXPERIMENTS})")
    exp = raw["experiment"]
    base_dir = os.path.abspath(os.fspath(base_dir)) if base_dir else ""
    if isinstance(exp, str) and ":" in exp:
        experiment_schema(exp, base_dir, where=f"{source}: experiment")
    else:
        exp = _coerce(source + ":", "experiment", _TOP["experiment"], exp)
    schema = SCHEMAS[exp]
    out: dict = {}
    for key, value in raw.items():
        if key == "experiment":
            out[key] = exp
        elif key in _TOP:
            out[key] = _coerce(source + ":", key, _TOP[key], value)
        elif key in schema:
            if not isinstance(value, dict):
                raise ValueError(f"{source}: [{key}]: expected a table, got {_type_name(value)}")
            table = {}
            for k, v in value.items():
                if k not in schema[key]:
                    raise ValueError(f"{source}: [{key}] {k}: unknown key (known: {', '.join(schema[key])})")
                table[k] = _coerce(f"{source}: [{key}]", k, schema[key][k], v)
            out[key] = table
        else:
            raise ValueError(f"{source}: {key}: unknown key (known: {', '.join(list(_TOP) + list(schema))})")
    for key, field in _TOP.items():
        out.setdefault(key, copy.deepcopy(field.default))
    if out["name"] is None:
        out["name"] = Path(source).stem if source != "config" else exp
    tables = {}
    for section, fields in schema.items():
        table = out.pop(section, {})
        for k, field in fields.items():
            table.setdefault(k, copy.deepcopy(field.default))
        for sec, key in PATH_KEYS:
            if sec == section and table.get(key):
                table[key] = os.path.join(base_dir or os.getcwd(), os.path.expanduser(table[key]))
        tables[section] = table_type(exp, section)(**{k: _freeze_value(table[k]) for k in fields})
    for section in ("predictor", "arbiter"):
        if section not in tables:       # an experiment without a goal-prediction loop (ear)
            continue
        clash = sorted(set(tables[section].params) & set(schema[section]))
        if clash:
            raise ValueError(f"{source}: [{section}] params: {clash} are keys of [{section}] itself; "
                             f"choose other names")
    return Config(**{k: out[k] for k in _TOP}, tables=FrozenMap(tables), source=source, base_dir=base_dir)


def loads(text: str, source: str = "config", base_dir=None) -> Config:
    """Parse and validate TOML text (relative paths relative to base_dir, default the working folder)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{source}: not valid TOML: {e}") from None
    return validate(raw, source, base_dir)


def shipped_dir():
    """The folder of the configs shipped with the package: ``jaxtele.configs`` (the repository's
    configs/ folder, mapped by pyproject's package-dir), or configs/ next to the package (an
    editable install made before that mapping existed)."""
    try:
        return resources.files("jaxtele.configs")
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "configs"


def shipped() -> dict:
    """{name: path} of the shipped configs, sorted by name."""
    d = shipped_dir()
    return {p.name[:-5]: p for p in sorted(d.iterdir(), key=lambda p: p.name) if p.name.endswith(".toml")}


def shipped_path(name: str):
    cfgs = shipped()
    if name not in cfgs:
        raise ValueError(f"config: {name!r} is neither a file nor a shipped config ({', '.join(cfgs)})")
    return cfgs[name]


def load(path_or_name) -> Config:
    """Load a config from a TOML path, or a shipped config by name ("reach", "reach.toml")."""
    p = Path(os.fspath(path_or_name))
    if not p.is_file():
        stem = p.name[:-5] if p.name.endswith(".toml") else p.name
        if p.parent != Path(".") or os.sep in os.fspath(path_or_name):
            raise ValueError(f"config: no such file {os.fspath(path_or_name)!r}")
        p = shipped_path(stem)
    return loads(p.read_text(), p.name, base_dir=p.parent if p.is_file() else None)


def describe(experiment: str) -> str:
    """The keys of an experiment's config with their types and defaults, as text."""
    lines = [f"{k} ({f.type.__name__ if isinstance(f.type, type) else f.type}) = {f.default!r}"
             for k, f in _TOP.items()]
    for section, fields in SCHEMAS[experiment].items():
        lines.append(f"[{section}]")
        for k, f in fields.items():
            t = f.type.__name__ if isinstance(f.type, type) else f.type
            lines.append(f"  {k} ({t}) = {f.default!r}" + (f"   # {f.help}" if f.help else ""))
    return "\n".join(lines)


DEVICES = {"vr_controller": ops.vr_controller, "depth_camera": ops.depth_camera, "ideal": ops.ideal_device}


def operator_params(cfg: Config) -> ops.OperatorParams:
    """The ``OperatorParams`` of a config's [operator] table (the defaults where it has none: an
    experiment whose loop has no simulated operator of ``jaxtele.sim.operators``, ear)."""
    if "operator" not in cfg.tables:
        return ops.OperatorParams()
    return ops.OperatorParams(**{k: getattr(cfg.operator, k) for k in ops.OperatorParams._fields})


def device_params(cfg: Config) -> ops.DeviceParams:
    """The ``DeviceParams`` named by [operator] device, with [operator]'s vr_mapping, mapping_gamma
    and mirror."""
    return DEVICES[cfg.operator.device]()._replace(**{k: getattr(cfg.operator, k) for k in DEVICE_KEYS})


def parse_set(text: str):
    """A command-line override ``"table.key=value"`` (or ``"key=value"`` for a top-level key) ->
    (key, value): the value read as a TOML value (``0.3``, ``true``, ``[0.1, 0.2]``, ``"x"``), else
    taken as a string (``arbiter.method=step``)."""
    if not isinstance(text, str) or "=" not in text:
        raise ValueError(f"--set: expected KEY=VALUE (e.g. arbiter.alpha=0.3), got {text!r}")
    key, value = (t.strip() for t in text.split("=", 1))
    if not key or any(not part.isidentifier() for part in key.split(".")):
        raise ValueError(f"--set: expected a key like arbiter.alpha or seed, got {key!r}")
    try:
        return key, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value


def apply_sets(cfg: Config, sets) -> Config:
    """cfg with the ``--set`` overrides (strings "key=value", in order); validated like a file. A
    key into a table of tables (``sweep.params.x``, ``arbiter.params.gain``) sets that entry."""
    changes: dict = {}
    for text in sets or ():
        key, value = parse_set(text)
        parts = key.split(".")
        if len(parts) > 2:
            table, sub, rest = parts[0], parts[1], ".".join(parts[2:])
            current = changes.get(f"{table}.{sub}")
            if current is None:
                current = _thaw_value(getattr(getattr(cfg, table), sub)) if table in cfg.tables else {}
            if not isinstance(current, dict):
                raise ValueError(f"--set {key}: [{table}] {sub} is not a table")
            current[rest] = value
            changes[f"{table}.{sub}"] = current
        else:
            changes[key] = value
    return cfg.replace(**changes) if changes else cfg


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)          # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise ValueError(f"value: {v!r} has no TOML form")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "a").replace("-", "a").isalnum() else json.dumps(k)


def to_toml(cfg: Config) -> str:
    """The config as TOML text (every key, defaults filled in); ``loads(to_toml(cfg)) == cfg``."""
    d = cfg.as_dict()
    lines = [f"{k} = {_toml_value(d[k])}" for k in _TOP]
    for table, values in d.items():
        if table in _TOP:
            continue
        lines.append(f"\n[{table}]")
        for k, v in values.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def resolve_physics(physics: str, backend=None) -> str:
    """"auto" -> "mjx" on an accelerator (jax's default backend is not the CPU), "kinematic" on a
    CPU; any other physics is returned as it is. backend: default ``jax.default_backend()``."""
    if physics != "auto":
        return physics
    backend = jax.default_backend() if backend is None else backend
    return "kinematic" if backend == "cpu" else "mjx"


def import_object(spec: str, *, where: str = "import path", base_dir: str = ""):
    """The object named ``"package.module:attr"`` (attr may be dotted): ``package.module``
    importable, or a module file (or package) in ``base_dir`` (a config's folder). Raises
    ValueError naming ``where``."""
    module, sep, attr = spec.partition(":") if isinstance(spec, str) else ("", "", "")
    if not sep or not module or not attr:
        raise ValueError(f"{where}: expected an import path 'package.module:name', got {spec!r}")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        top = module.split(".")[0]
        local = base_dir and (os.path.isfile(os.path.join(base_dir, top + ".py"))
                              or os.path.isdir(os.path.join(base_dir, top)))
        if e.name != top or not local:
            raise ValueError(f"{where}: cannot import {module!r} ({e})") from None
        sys.path.insert(0, os.fspath(base_dir))
        importlib.invalidate_caches()
        try:
            mod = importlib.import_module(module)
        finally:
            sys.path.remove(os.fspath(base_dir))
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{where}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def experiment_schema(experiment: str, base_dir: str = "", *, where: str = "experiment") -> dict:
    """The config schema of an experiment: a built-in one's, or for an import path
    ``"package.module:RECIPE"`` the schema of the built-in experiment its recipe names
    (``RECIPE.schema``), registered in ``SCHEMAS`` under the import path."""
    if experiment in SCHEMAS:
        return SCHEMAS[experiment]
    recipe = import_object(experiment, where=where, base_dir=base_dir)
    base = getattr(recipe, "schema", None)
    if base not in EXPERIMENTS:
        raise ValueError(f"{where}: {experiment!r} must be a jaxtele.recipes.Recipe whose schema names a built-in "
                         f"experiment's config keys (one of {EXPERIMENTS}), got schema {base!r}")
    SCHEMAS[experiment] = SCHEMAS[base]
    return SCHEMAS[experiment]
