"""The config schema of the EAR experiment (``jaxtele.recipes.ear``; configs/ear.toml)."""

from __future__ import annotations

from jaxtele.engine import schema
from jaxtele.methods.defaults import CLICK_SIGMA


def _splits(v):
    bad = [
        k
        for k, s in v.items()
        if not (
            isinstance(s, list)
            and len(s) == 3
            and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in s)
        )
    ]
    if bad:
        return f"expected task = [train, val, test] counts (ints >= 0), got {bad}"
    if set(v) != {"jar", "animal", "erase"}:
        return f"expected the tasks jar, animal, erase, got {sorted(v)}"
    return None


def _schema():
    """Paper 004: the perception bounds, the scripted expert's demonstrations, SAP / R+NN training,
    the tables and the closed loop (top-level n_trials: closed-loop trials per operator)."""
    ear_tables = ("iv", "v", "vi", "fig6", "closed_loop")
    pos, nonneg, F = schema.positive, schema.nonnegative, schema.Field
    return schema.Schema(
        "ear",
        {
            "task": {
                "n_points": F(int, 8192, pos, "wrist-camera point cloud size"),
                "max_planes": F(int, 16, pos, "plane slots (the dynamic domain's bound)"),
            },
            "demos": {
                "splits": F(
                    dict,
                    {"jar": [25, 5, 9], "animal": [4, 1, 2], "erase": [15, 4, 6]},
                    _splits,
                    "demonstrations per task [train, val, test] (Table III)",
                ),
                "seed": F(int, 0, nonneg, "demonstration i of task t from seed * 100000 + t * 10000 + i"),
                "p_variant": F(float, 0.1, schema.unit, "probability the expert flips one parameter"),
                "click_sigma": F(
                    float,
                    CLICK_SIGMA,
                    nonneg,
                    "m, the person's click error when selecting a plane (ear_tasks.click_plane)",
                ),
                "workers": F(int, 1, pos, "processes generating demonstrations"),
                "path": F(
                    str, "", None, "an npz cache of the demonstrations: read when it exists, else written", path=True
                ),
            },
            "model": {
                "d_feature": F(int, 16, pos, "d_f"),
                "hidden": F(int, 32, pos),
                "sap_epochs": F(int, 200, pos),
                "rnn_epochs": F(int, 500, pos),
                "batch_size": F(int, 10, pos),
                "learning_rate": F(float, 1e-3, pos),
                "n_seeds": F(int, 5, pos, "models per cell (initialisation and batch order)"),
                **schema.MODEL_PATH,
            },
            "analysis": {
                "tables": F(
                    schema.STRS,
                    list(ear_tables),
                    lambda v: None if set(v) <= set(ear_tables) else f"expected a subset of {ear_tables}",
                ),
                "few_shot": F(int, 8, nonneg, "Fig. 6: 0..few_shot jar demonstrations"),
            },
            "closed_loop": {
                "dt": F(float, 0.05, pos, "s"),
                "accept_time": F(float, 0.5, nonneg, "s, one button press (OUR VALUE)"),
                "menu_time": F(float, 4.0, nonneg, "s, an action chosen in the standard menu (OUR VALUE)"),
                "hand_speed": F(float, 0.25, pos, "m/s, controller speed (OUR VALUE)"),
                "hand_rot_speed": F(float, 1.0, pos, "rad/s (OUR VALUE)"),
                "tremor": F(float, 0.004, nonneg, "m, controller jitter per axis (OUR VALUE)"),
                "tremor_rot": F(float, 0.02, nonneg, "rad, per axis (OUR VALUE)"),
                "pos_tol": F(float, 0.005, pos, "m, the action's goal reached (OUR VALUE)"),
                "rot_tol": F(float, 0.05, pos, "rad (OUR VALUE)"),
                "action_timeout": F(float, 10.0, pos, "s, the operator gives up on a mode"),
                "snap_speed": F(float, 0.1, pos, "m/s, the arm's snap motion"),
                "snap_rot_speed": F(float, 0.5, pos, "rad/s"),
                "operator": F(
                    str,
                    "accept_sap",
                    schema.one_of("menu", "accept_sap", "accept_rnn"),
                    "the operator of sweeps and tuning (a run does every one)",
                ),
                "tasks": F(
                    schema.STRS,
                    ["jar", "animal", "erase"],
                    lambda v: (
                        None
                        if v and set(v) <= {"jar", "animal", "erase"}
                        else "expected a non-empty subset of jar, animal, erase"
                    ),
                    "the tasks whose test demonstrations the closed loop runs",
                ),
            },
            "arm": {
                "scene": F(str, "collimator", None, "physics = mjx: the scene whose robot's arm holds the tool"),
                "arm": F(int, 0, nonneg, "the arm of the robot (the others hold their home poses)"),
                "frame": F(schema.FLOATS, [-0.1, 0.0, 0.75], schema.vec3, "m, the EAR base frame's world position"),
                "n_iter": F(int, 3, pos, "IK iterations per control step"),
                "start_ik_iters": F(int, 60, nonneg, "IK iterations from home to an episode's start"),
            },
            "sweep": dict(schema.SWEEP),
            "tune": dict(schema.TUNE),
        },
    )


SCHEMA = _schema()
"""The config keys of the EAR experiment (configs/ear.toml; ``jaxtele config keys ear``)."""
