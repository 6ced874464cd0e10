"""The expert action recommender in closed loop (paper 004): an operator who accepts the top
recommendation vs one who chooses every action in the standard menu, task completion time.

The default plant (``KINEMATIC``) is kinematic: the tool tip pose (4, 4, robot base frame)
follows its target exactly (no arm dynamics, no contacts; cheap enough for CI and the full-size
run). ``run_episode`` / ``completion_times`` / ``run_actions`` take any plant with ``build``: the
arm in the MJX arena is ``jaxtele.sim.ear_mjx.ArmPlant`` (physics "mjx" in configs/ear.toml).

The actions act as paper 004 states (``jaxtele.ear_tasks``):

- teleop(s, flags): the operator's controller pose relative to the action's start drives the tool
  through ``ear_tasks.teleop_target``: Sensitive scales the controller motion (and the hand's
  tremor) by 1/4, each active flag holds that degree of freedom at its start value (a virtual
  fixture: the tremor in it is removed too).
- snap(plane): ``ear_tasks.snap_target`` (tool axis onto the closer of +-normal, tip 3 cm from the
  plane over its projection), executed by the arm at ``snap_speed`` / ``snap_rot_speed``.

The operator (``ArenaParams``; every value OUR VALUE, paper 004 has no user study): at each step
of ``dt`` the hand moves the controller to cancel the tool's remaining error to the action's goal
(at most ``hand_speed``, ``hand_rot_speed``; the hand knows the 1/4 scale and moves 4x as far),
plus white tremor of ``tremor`` / ``tremor_rot`` per axis. An action's motion ends when the tool is
within ``pos_tol`` / ``rot_tol`` of the goal in the degrees of freedom its mode frees (roll,
pitch, yaw relative to ``ear_tasks.HOME_ROT``, as the fixtures hold them), or after
``action_timeout``.

Goals come from a recorded demonstration: the goal of action t is the expert's motion of that
action (tool[t] -> tool[t + 1], position offset and base-frame rotation) applied to the operator's
own pose at the action's start, or, for a snap, the snap to the demonstrated plane; the last action
of each demonstration has no recorded end and is left out. Recommendations are those of the
recorded contexts (the scene is not re-perceived from the operator's path, which ends within the
tolerances of the expert's).

One action, per operator:

- ``menu`` (no recommendations): ``menu_time``, then the intended (demonstrated) action; a teleop
  action in the mode of the action before it costs ``accept_time`` only (the mode stays set);
- ``accept`` (a recommender): ``accept_time``, then the top-1 recommendation. If it is not the
  intended action, it is executed all the same (a teleop mode toward the goal, or a snap), and if
  the tool is then not within the tolerances of the goal in every degree of freedom, the operator
  falls back on the menu (``menu_time``) and the intended action from where the tool is.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtele import _validate, ear_tasks, planes as pl, sap
from jaxtele import results as R

__all__ = ["ArenaParams", "params_from_config", "free_error", "within", "clip_norm", "teleop_motion", "snap_motion", "Episode",
           "episodes", "completion_times", "experiment", "GROUPS", "execute_action", "action_goal", "Kinematic",
           "KINEMATIC", "run_episode", "run_actions"]

GROUPS = ("menu", "accept_sap", "accept_rnn")


class ArenaParams(NamedTuple):
    dt: float = 0.05
    accept_time: float = 0.5
    menu_time: float = 4.0
    hand_speed: float = 0.25
    hand_rot_speed: float = 1.0
    tremor: float = 0.004
    tremor_rot: float = 0.02
    pos_tol: float = 0.005
    rot_tol: float = 0.05
    action_timeout: float = 10.0
    snap_speed: float = 0.1
    snap_rot_speed: float = 0.5


def params_from_config(cfg) -> ArenaParams:
    """The ``[closed_loop]`` table of an ear config as ``ArenaParams``."""
    return ArenaParams(*(float(getattr(cfg.closed_loop, f)) for f in ArenaParams._fields))


def _angles(R):
    return ear_tasks.rpy_from_rot(R @ jnp.asarray(ear_tasks.HOME_ROT, R.dtype).T)


def free_error(T, goal, flags):
    """(position error (3,), angle error (3,)) of pose T (4, 4) to goal (4, 4) with the components
    held by flags (6,) (1 = held: x, y, z, roll, pitch, yaw) zeroed; angles relative to HOME_ROT,
    wrapped to (-pi, pi]."""
    free = 1 - jnp.asarray(flags)
    e_p = (goal[:3, 3] - T[:3, 3]) * free[:3]
    d = _angles(goal[:3, :3]) - _angles(T[:3, :3])
    e_a = jnp.arctan2(jnp.sin(d), jnp.cos(d)) * free[3:]
    return e_p, e_a


def within(T, goal, flags, p: ArenaParams):
    """Whether pose T (4, 4) is within ``p.pos_tol`` / ``p.rot_tol`` of goal in the degrees of
    freedom that flags (6,) leave free (``free_error``)."""
    e_p, e_a = free_error(T, goal, flags)
    return (jnp.linalg.norm(e_p) < p.pos_tol) & (jnp.linalg.norm(e_a) < p.rot_tol)


def clip_norm(v, limit):
    """v (n,) shortened to norm at most ``limit``."""
    n = jnp.linalg.norm(v)
    return v * jnp.minimum(1.0, limit / jnp.maximum(n, 1e-12))


def _teleop_motion(key, start, goal, params, p: ArenaParams, n_steps: int):
    params = jnp.asarray(params)
    scale = jnp.where(params[0] == 1, 0.25, 1.0).astype(start.dtype)
    flags = params[1:]
    noise = jax.random.normal(key, (n_steps, 6), start.dtype) * jnp.concatenate(
        [jnp.full(3, p.tremor), jnp.full(3, p.tremor_rot)]).astype(start.dtype)

    def step(carry, n_k):
        c, w, T, done, k = carry
        e_p = goal[:3, 3] - T[:3, 3]
        e_r = ear_tasks.log_rot(goal[:3, :3] @ T[:3, :3].T)
        c_new = c + clip_norm(e_p / scale, p.hand_speed * p.dt)
        w_new = w + clip_norm(e_r / scale, p.hand_rot_speed * p.dt)
        T_new = ear_tasks.teleop_target(start, c_new + n_k[:3], ear_tasks.exp_rot(w_new + n_k[3:]), params)
        reached = within(T_new, goal, flags, p)
        keep = done
        c, w = jnp.where(keep, c, c_new), jnp.where(keep, w, w_new)
        T = jnp.where(keep, T, T_new)
        k = jnp.where(keep, k, k + 1)
        return (c, w, T, done | reached, k), None

    zero = jnp.zeros(3, start.dtype)
    done0 = within(start, goal, flags, p)
    (_, _, T, done, k), _ = jax.lax.scan(step, (zero, zero, start, done0, jnp.int32(0)), noise)
    return T, k.astype(start.dtype) * p.dt, done


def teleop_motion(key, start, goal, params, p: ArenaParams = ArenaParams()):
    """One teleop action: (final tool pose (4, 4), its duration (s), whether the goal was reached in
    the mode's free degrees of freedom before ``action_timeout``). start, goal: (4, 4); params (7,)
    [s, x, y, z, roll, pitch, yaw] of 0 / 1."""
    n_steps = _n_steps(p)
    if _validate.is_concrete(start, goal, params):
        _validate.array("start", start, (4, 4))
        _validate.array("goal", goal, (4, 4))
        q = _validate.array("params", params, (7,))
        if not np.all((q == 0) | (q == 1)):
            raise ValueError(f"params: expected 7 values in {{0, 1}}, got {q}")
    start = jnp.asarray(start)
    return _teleop_jit(key, start, jnp.asarray(goal, start.dtype), jnp.asarray(params, jnp.int32), p, n_steps)


def _n_steps(p: ArenaParams) -> int:
    for name in ("dt", "action_timeout", "hand_speed", "hand_rot_speed", "pos_tol", "rot_tol", "snap_speed",
                 "snap_rot_speed"):
        _validate.positive_float(name, getattr(p, name))
    return int(np.ceil(p.action_timeout / p.dt))


_teleop_jit = jax.jit(_teleop_motion, static_argnames=("p", "n_steps"))


def snap_motion(start, normal, centroid, p: ArenaParams = ArenaParams()):
    """One snap: (tool pose (4, 4) after ``ear_tasks.snap_target``, its duration (s): the longer of
    the tip's travel / snap_speed and the rotation angle / snap_rot_speed)."""
    target = ear_tasks.snap_target(start, normal, centroid)
    travel = jnp.linalg.norm(target[:3, 3] - start[:3, 3])
    angle = jnp.linalg.norm(ear_tasks.log_rot(target[:3, :3] @ start[:3, :3].T))
    return target, jnp.maximum(travel / p.snap_speed, angle / p.snap_rot_speed)


# ---------------------------------------------------------------------------------------------
# Episodes from demonstrations


class Episode(NamedTuple):
    """Demonstrations padded to T actions (E episodes): the intended flat action label (E, T), the
    expert's motion of each action (E, T, 4, 4) (tool[t]^-1-free: position offset in [:3, 3],
    base-frame rotation in [:3, :3]), each plane slot's normal and centroid (E, T, P, 3), the
    valid actions (E, T) and the tool pose at the start (E, 4, 4)."""
    label: jnp.ndarray
    motion: jnp.ndarray
    normal: jnp.ndarray
    centroid: jnp.ndarray
    valid: jnp.ndarray
    start: jnp.ndarray


def episodes(demos) -> Episode:
    """The closed-loop episodes of demonstrations (``ear_tasks.Demo`` with tool poses); plane
    normals and centroids read from the R+NN features (base frame = world, Table II)."""
    if not demos:
        raise ValueError("demos: expected at least one demonstration")
    for i, d in enumerate(demos):
        if not np.all(np.isfinite(d.tool)):
            raise ValueError(f"demos: demonstration {i} has no tool poses (a cache written without them)")
    T = max(len(d.labels) - 1 for d in demos)
    if T < 1:
        raise ValueError("demos: expected demonstrations of at least 2 actions")
    P = demos[0].plane_rnn.shape[1]
    E = len(demos)
    label = np.zeros((E, T), np.int32)
    motion = np.tile(np.eye(4, dtype=np.float32), (E, T, 1, 1))
    normal = np.zeros((E, T, P, 3), np.float32)
    normal[..., 2] = 1.0
    centroid = np.zeros((E, T, P, 3), np.float32)
    valid = np.zeros((E, T), bool)
    for e, d in enumerate(demos):
        n = len(d.labels) - 1
        label[e, :n] = d.labels[:n]
        valid[e, :n] = True
        tool = np.asarray(d.tool, np.float64)
        motion[e, :n, :3, 3] = tool[1:n + 1, :3, 3] - tool[:n, :3, 3]
        motion[e, :n, :3, :3] = np.einsum("tij,tkj->tik", tool[1:n + 1, :3, :3], tool[:n, :3, :3])
        nb = d.plane_rnn[:n, :, 3:6]
        ok = np.linalg.norm(nb, axis=-1) > 0.5
        normal[e, :n] = np.where(ok[..., None], nb, normal[e, :n])
        centroid[e, :n] = d.plane_rnn[:n, :, 6:9]
    start = np.stack([d.tool[0] for d in demos]).astype(np.float32)
    return Episode(*(jnp.asarray(a) for a in (label, motion, normal, centroid, valid, start)))


def execute_action(key, T, goal, index, normal, centroid, p: ArenaParams, n_steps: int):
    """Action ``index`` (flat, ``jaxtele.sap``) on the kinematic plant from tool pose T (4, 4)
    toward goal (4, 4); a snap to plane slot index - N_TELEOP of normal, centroid (P, 3):
    (pose (4, 4), duration (s)). Traced; n_steps = ceil(action_timeout / dt)."""
    is_snap = index >= sap.N_TELEOP
    params = jnp.asarray(sap.TELEOP_PARAMS)[jnp.minimum(index, sap.N_TELEOP - 1)]
    T_tel, t_tel, _ = _teleop_motion(key, T, goal, params, p, n_steps)
    j = jnp.clip(index - sap.N_TELEOP, 0, normal.shape[0] - 1)
    T_snap, t_snap = snap_motion(T, normal[j], centroid[j], p)
    return jnp.where(is_snap, T_snap, T_tel), jnp.where(is_snap, t_snap, t_tel)


def action_goal(T, index, motion, normal, centroid):
    """The goal (4, 4) of action ``index`` (flat) from tool pose T (4, 4): the demonstrated motion
    (4, 4; position offset, base-frame rotation) applied to T, or the snap to plane slot index -
    N_TELEOP of normal, centroid (P, 3)."""
    j = jnp.clip(index - sap.N_TELEOP, 0, normal.shape[0] - 1)
    teleop_goal = pl.pose(motion[:3, :3] @ T[:3, :3], T[:3, 3] + motion[:3, 3])
    return jnp.where(index >= sap.N_TELEOP, ear_tasks.snap_target(T, normal[j], centroid[j]), teleop_goal)


class Kinematic(NamedTuple):
    """The kinematic tool-pose plant (the module docstring) as a plant of ``run_episode``: its
    state is the tool pose (4, 4)."""

    def build(self, start, p: ArenaParams, n_steps: int):
        def execute(key, T, goal, index, normal, centroid, active):
            del active      # both motions are computed and selected (cheap here)
            T_new, duration = execute_action(key, T, goal, index, normal, centroid, p, n_steps)
            return T_new, duration, {}
        return start, (lambda T: T), execute


KINEMATIC = Kinematic()


def run_episode(key, ep_one, rec, p: ArenaParams, n_steps: int, plant=KINEMATIC):
    """One trial of one episode (``Episode`` of one demonstration): rec (T,) the accepted top-1
    flat index per action, -1: the menu operator. plant (static): ``plant.build(start (4, 4), p,
    n_steps) -> (state, pose(state) -> tool pose (4, 4), execute(key, state, goal, index, normal
    (P, 3), centroid (P, 3), active ()) -> (state, duration, info dict))`` (an inactive call, a padded action or
    an unneeded fallback, may skip the motion: its result is not used): ``KINEMATIC`` or an MJX arm
    (``jaxtele.sim.ear_mjx``). Returns (completion, selection, motion time, actions whose top-1 was
    the intended one, menu fallbacks)."""
    label, motion, normal, centroid, valid, start = ep_one
    state0, pose, execute = plant.build(start, p, n_steps)
    none = jnp.zeros((), start.dtype)

    def act(carry, inp):
        S, sel, mot, right, fall, prev = carry
        T = pose(S)
        k, lab, mo, nrm, cen, ok, r = inp
        k1, k2 = jax.random.split(k)
        is_snap = lab >= sap.N_TELEOP
        goal = action_goal(T, lab, mo, nrm, cen)
        menu_op = r < 0
        first = jnp.where(menu_op, lab, r)
        S1, t1, _ = execute(k1, S, goal, first, nrm, cen, ok)
        T1 = pose(S1)
        hit = first == lab
        fine = hit | within(T1, goal, jnp.zeros(6, jnp.int32), p)
        fallback = ~fine
        S2, t2, _ = execute(k2, S1, goal, lab, nrm, cen, ok & fallback)
        S_end = jax.tree.map(lambda a, b: jnp.where(fallback, a, b), S2, S1)
        # The menu operator keeps a configured teleop mode: repeating it is one button press.
        repeat = menu_op & (lab == prev) & ~is_snap
        s = jnp.where(menu_op & ~repeat, p.menu_time, p.accept_time) + jnp.where(fallback, p.menu_time, 0.0)
        m = t1 + jnp.where(fallback, t2, 0.0)
        upd = lambda old, new: jnp.where(ok, new, old)
        last = jnp.where(fallback | menu_op, lab, first)
        return (jax.tree.map(upd, S, S_end), sel + jnp.where(ok, s, 0.0), mot + jnp.where(ok, m, 0.0),
                right + jnp.where(ok & ~menu_op & hit, 1.0, 0.0), fall + jnp.where(ok & fallback, 1.0, 0.0),
                upd(prev, last)), None

    keys = jax.random.split(key, label.shape[0])
    (_, sel, mot, right, fall, _), _ = jax.lax.scan(act, (state0, none, none, none, none, jnp.int32(-1)),
                                                 (keys, label, motion, normal, centroid, valid, rec))
    n = jnp.maximum(jnp.sum(valid), 1)
    return sel + mot, sel, mot, right / n, fall


@functools.partial(jax.jit, static_argnames=("p", "n_steps", "plant"))
def _trials(keys, ep: Episode, which, rec, p, n_steps, plant):
    def one(k, e):
        ep_one = jax.tree.map(lambda a: a[e], ep)
        return run_episode(k, ep_one, rec[e], p, n_steps, plant)
    return jax.vmap(one)(keys, which)


@functools.partial(jax.jit, static_argnames=("p", "n_steps", "plant"))
def _actions(key, start, index, motion, normal, centroid, p, n_steps, plant):
    state0, pose, execute = plant.build(start, p, n_steps)

    def act(S, inp):
        k, i, mo, nrm, cen = inp
        T = pose(S)
        goal = action_goal(T, i, mo, nrm, cen)
        S_new, duration, info = execute(k, S, goal, i, nrm, cen, jnp.bool_(True))
        return S_new, {"start": T, "goal": goal, "pose": pose(S_new), "duration": duration, **info}

    _, out = jax.lax.scan(act, state0, (jax.random.split(key, index.shape[0]), index, motion, normal, centroid))
    return out


def run_actions(key, start, index, motion, normal, centroid, p: ArenaParams = ArenaParams(), plant=KINEMATIC) -> dict:
    """A sequence of T actions executed one after the other on ``plant`` (no operator choice):
    start (4, 4) the tool pose; index (T,) flat actions; motion (T, 4, 4) each teleop goal as in
    ``Episode``; normal, centroid (T, P, 3) the planes. Returns {"start", "goal", "pose" (T, 4, 4):
    the tool at each action's start, its goal, the tool at its end; "duration" (T,); and the
    plant's extra records (``jaxtele.sim.ear_mjx.ArmPlant``)}, NumPy."""
    n_steps = _n_steps(p)
    index = np.asarray(index)
    T = index.shape[0] if index.ndim == 1 else -1
    if T < 1 or np.any((index < 0) | (index >= sap.N_TELEOP + np.shape(normal)[-2])):
        raise ValueError(f"index: expected (T,) flat actions in 0..{sap.N_TELEOP + np.shape(normal)[-2] - 1}")
    start = _validate.array("start", start, (4, 4))
    motion = _validate.array("motion", motion, (T, 4, 4))
    normal = _validate.array("normal", normal, (T, None, 3))
    centroid = _validate.array("centroid", centroid, (T, normal.shape[1], 3))
    dt = jnp.asarray(0.0).dtype
    out = _actions(key, jnp.asarray(start, dt), jnp.asarray(index, jnp.int32), jnp.asarray(motion, dt),
                   jnp.asarray(normal, dt), jnp.asarray(centroid, dt), p, n_steps, plant)
    return {k: np.asarray(v) for k, v in out.items()}


def completion_times(keys, ep: Episode, which, rec, p: ArenaParams = ArenaParams(), plant=KINEMATIC) -> dict:
    """Trials: keys (N, 2), which (N,) the episode of each trial, rec (E, T) the accepted top-1
    flat index per action (-1 everywhere: the menu operator); plant: ``KINEMATIC`` or an MJX arm
    (``jaxtele.sim.ear_mjx.ArmPlant``), static (hashable). Returns {"completion_time",
    "selection_time", "motion_time", "top1_right", "fallbacks"}, each (N,)."""
    n_steps = _n_steps(p)
    which = np.asarray(which)
    if which.ndim != 1 or np.any((which < 0) | (which >= ep.label.shape[0])):
        raise ValueError(f"which: expected episode indices in 0..{ep.label.shape[0] - 1}")
    rec = np.asarray(rec)
    if rec.shape != tuple(ep.label.shape):
        raise ValueError(f"rec: expected shape {tuple(ep.label.shape)}, got {rec.shape}")
    out = _trials(jnp.asarray(keys), ep, jnp.asarray(which), jnp.asarray(rec, jnp.int32), p, n_steps, plant)
    names = ("completion_time", "selection_time", "motion_time", "top1_right", "fallbacks")
    return {k: np.asarray(v, np.float64) for k, v in zip(names, out)}


def _recommendations(model, demos, ep: Episode, known: bool, kind: str):
    """Top-1 of ``model`` on every recorded context of the episodes (E, T); known: the task
    one-hot appended to the context (as the Known-task models were trained)."""
    rec = np.full(ep.label.shape, -1, np.int32)
    for e, d in enumerate(demos):
        x, ps, pr, pv, _ = ear_tasks.stack([d], task_onehot=known)
        n = len(d.labels) - 1
        pf = ps if kind == "sap" else pr
        rec[e, :n] = np.asarray(sap.predict(model, x[:n], pf[:n], pv[:n]))
    return rec


def experiment(cfg, test_demos, models: dict, n_trials: int, key, say=lambda *_: None, plant=KINEMATIC):
    """The closed loop of the ear recipe: ``n_trials`` trials per operator (``GROUPS``), trial i on
    test demonstration i mod E (those of the tasks ``cfg.closed_loop.tasks``) with its own key, the
    same trials for every operator; the recommenders are seed 0 of the Known-task SAP and R+NN
    models (``models``: the recipe's ``Recommenders``, seeds stacked; Table V); plant:
    ``KINEMATIC`` or an arm (``jaxtele.sim.ear_mjx.ArmPlant``). Returns (table
    {"metrics", "tests", "n_actions", "params", "plant", "tasks"}, trials {group: metrics})."""
    p = params_from_config(cfg)
    tasks = tuple(getattr(cfg.closed_loop, "tasks", ear_tasks.TASKS))
    test_demos = [d for d in test_demos if ear_tasks.TASKS[int(d.task)] in tasks]
    if not test_demos:
        raise ValueError(f"closed_loop.tasks: no test demonstrations of the tasks {list(tasks)}")
    ep = episodes(test_demos)
    E = ep.label.shape[0]
    which = np.arange(n_trials) % E
    keys = jax.random.split(key, n_trials)
    recs = {"menu": np.full(ep.label.shape, -1, np.int32)}
    for kind in ("sap", "rnn"):
        model = jax.tree.map(lambda a: a[0], getattr(models, kind))
        recs[f"accept_{kind}"] = _recommendations(model, test_demos, ep, True, kind)
    trials, metrics = {}, {}
    for g in GROUPS:
        m = completion_times(keys, ep, which, recs[g], p, plant)
        if g == "menu":
            m.pop("top1_right")
        trials[g] = {"demo": which.astype(np.int64), **m}
        metrics[g] = {k: R.mean_ci(v) for k, v in m.items()}
        say(f"closed loop {g}: completion {metrics[g]['completion_time']['mean']:.1f} s")
    tests = [R.paired_ttest(trials["menu"]["completion_time"], trials[g]["completion_time"], "greater",
                            name=f"menu -> {g}", metric="completion_time", labels=("menu", g))
             for g in GROUPS[1:]] if n_trials >= 2 else []      # a paired test needs two trials
    for g in GROUPS:
        metrics[g].setdefault("top1_right", None)
    plant_info = {"physics": "kinematic"} if isinstance(plant, Kinematic) else {"physics": "mjx", **plant._asdict()}
    return ({"metrics": metrics, "tests": tests, "n_actions": int(np.asarray(ep.valid).sum()),
             "n_episodes": int(E), "params": p._asdict(), "plant": plant_info, "tasks": list(tasks)}, trials)
