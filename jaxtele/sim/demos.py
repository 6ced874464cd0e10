"""Demonstrations for training: recorded by a demonstrator in closed loop, saved and loaded as npz.

The demonstrator is the simulated operator of ``jaxtele.sim.operators`` without device noise:
``noise_free(OperatorParams())`` (no tremor, aiming bias, intention change or delay; speed and
via-point variability kept, the natural variation demonstrations should show) seen through
``ideal_device()``, driving the robot directly (no assistance, alpha = 0), as paper 000's users
demonstrated by direct teleoperation. ``record_demos`` runs these trials with
``jaxtele.sim.trial.run_trials`` on randomly sampled scenes (e.g. 15 reaches with random object
poses) and keeps, per demonstration, the end-effector path of the active arm from the start to
completion, the task frames of its goal and the goal.

The end-effector path comes from the simulator: ``physics="kinematic"`` (default; the first-order
lag model, cheap) or ``physics="mjx"`` (the full robot: IK, rate limits, actuators).

npz schema (version 1, ``SCHEMA``)
----------------------------------
  schema      () str   "jaxtele.demos/1"
  task        () str   the task's name (informational)
  dt          () float s, the sampling period of the positions (the control period)
  positions   (N, T, 3) float m, the active arm's end-effector position in the world frame of
              the scene (the robot base frame of the trial), sample k at time k dt; a
              demonstration of length L_i has its samples 0..L_i - 1, the rest repeats sample
              L_i - 1 (edge padding)
  lengths     (N,) int  L_i in 1..T: samples up to and including completion (T when not done)
  frames_A    (N, P, 3, 3) float, frames_b (N, P, 3) float m: the task frames of each
              demonstration's goal, frame j mapping local to world coordinates by
              x_world = A[j] x_local + b[j] (``jaxtele.core.tphsmm.Frames``; A invertible)
  goals       (N, 3) float m, the goal position of each demonstration (world frame)
  success     (N,) bool, the demonstration completed the task within its horizon

``positions`` with ``lengths`` and ``Frames(frames_A, frames_b)`` are the inputs of
``jaxtele.core.tphsmm.fit`` (demos in the base frame, one set of frames per demonstration).
``load_demos`` validates every key (presence, dtype, shape, finiteness, ranges) and raises
ValueError naming the key.

Bringing your own demonstrations: ``from_arrays(positions, frames, dt, ...)`` converts a plain
(N, T, 3) array (or a list of N arrays (T_i, 3) of different lengths) and the task frames of each
demonstration into ``Demos`` (edge padding, lengths, goals and success filled in), and
``save_demos`` writes the npz that ``[demos] path`` of a config reads.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from jax.typing import ArrayLike

from jaxtele.core import _validate
from jaxtele.core.tphsmm import Frames
from jaxtele.methods import arbitration, predictors
from jaxtele.sim import operators as ops
from jaxtele.sim import trial as _trial

if TYPE_CHECKING:  # annotations only
    import jax

    from jaxtele.sim.tasks import Task, TaskSample

__all__ = [
    "Demos",
    "SCHEMA",
    "record_demos",
    "npz_fields",
    "save_demos",
    "load_demos",
    "check_demos",
    "from_arrays",
    "NO_ASSIST",
    "uniform_predictor",
]

SCHEMA = "jaxtele.demos/1"

NO_ASSIST = arbitration.fixed(0.0)


def uniform_predictor(sample: TaskSample) -> predictors.Predictor:
    """The predictor run alongside a demonstration: a uniform belief (its output is not kept)."""
    return predictors.distance_predictor(sample.goals, 0.0)


class Demos(NamedTuple):
    """positions (N, T, 3), lengths (N,) int, frames Frames(A (N, P, 3, 3), b (N, P, 3)),
    goals (N, 3), dt (float, s), task (str), success (N,) bool. NumPy arrays; see the schema."""

    positions: np.ndarray
    lengths: np.ndarray
    frames: Frames
    goals: np.ndarray
    dt: float
    task: str
    success: np.ndarray


def record_demos(
    key: jax.Array,
    task: Task,
    n_demos: int,
    *,
    operator_params: ops.OperatorParams | None = None,
    device: ops.DeviceParams | None = None,
    predictor_fn: Callable = uniform_predictor,
    arbiter: arbitration.Arbiter = NO_ASSIST,
    **driver: Any,
) -> Demos:
    """Record ``n_demos`` demonstrations of ``task`` (see the module docstring).

    operator_params: default ``noise_free(OperatorParams())``; device: default ``ideal_device()``;
    driver: ``run_trials``'s physics (default "kinematic"), n_steps, control, batch_size. predictor_fn / arbiter: what runs
    in the loop; the defaults (a uniform belief, no assistance) leave the demonstrator alone; pass
    your own alpha = 0 arbiter and predictor to share a compiled closed loop. Returns Demos.
    """
    params = ops.noise_free(ops.OperatorParams()) if operator_params is None else operator_params
    device = ops.ideal_device() if device is None else device
    m, rec, samples = _trial.run_trials(
        key,
        task,
        params,
        predictor_fn,
        arbiter,
        n_demos,
        device=device,
        return_records=True,
        **{"physics": "kinematic", **driver},
    )
    ee = np.asarray(rec.ee, dtype=np.float64)  # (N, T, 3)
    N, T, _ = ee.shape
    dt = float(np.asarray(rec.dt)[0])
    success = np.asarray(m["success"], dtype=bool)
    k_end = np.where(success, np.round(np.asarray(m["completion_time"]) / dt).astype(np.int64), T - 1)
    lengths = np.clip(k_end + 1, 1, T)
    pad = np.arange(T)[None, :] >= lengths[:, None]
    last = ee[np.arange(N), lengths - 1]  # (N, 3)
    positions = np.where(pad[..., None], last[:, None], ee)
    gi = np.asarray(samples.goal_index)
    A = np.asarray(samples.goal_frames.A, dtype=np.float64)[np.arange(N), gi]  # (N, P, 3, 3)
    b = np.asarray(samples.goal_frames.b, dtype=np.float64)[np.arange(N), gi]  # (N, P, 3)
    goals = np.asarray(samples.goals, dtype=np.float64)[np.arange(N), gi]
    return Demos(positions, lengths.astype(np.int64), Frames(A, b), goals, dt, task.name, success)


def check_demos(demos: Demos, name: str = "demos") -> Demos:
    """Validate a Demos (shapes, finiteness, lengths, invertible frames, dt); returns it as NumPy."""
    dims = {}
    pos = _validate.array(f"{name}.positions", demos.positions, ("N", "T", 3), dims=dims).astype(np.float64)
    N, T = pos.shape[:2]
    lengths = np.asarray(demos.lengths)
    if not (np.issubdtype(lengths.dtype, np.integer)):
        raise ValueError(f"{name}.lengths: expected integers, got dtype {lengths.dtype}")
    lengths = _validate.lengths(f"{name}.lengths", lengths, N, T).astype(np.int64)
    A = _validate.array(f"{name}.frames_A", demos.frames.A, ("N", "P", 3, 3), dims=dims).astype(np.float64)
    b = _validate.array(f"{name}.frames_b", demos.frames.b, ("N", "P", 3), dims=dims).astype(np.float64)
    det = np.abs(np.linalg.det(A))
    if np.any(det < 1e-9):
        raise ValueError(f"{name}.frames_A: expected invertible matrices, smallest |det| {det.min():.3g}")
    goals = _validate.array(f"{name}.goals", demos.goals, ("N", 3), dims=dims).astype(np.float64)
    dt = _validate.positive_float(f"{name}.dt", demos.dt)
    success = np.asarray(demos.success)
    if success.dtype != bool or success.shape != (N,):
        raise ValueError(f"{name}.success: expected bool of shape ({N},), got {success.dtype} {success.shape}")
    if not isinstance(demos.task, str):
        raise ValueError(f"{name}.task: expected a str, got {type(demos.task).__name__}")
    return Demos(pos, lengths, Frames(A, b), goals, dt, demos.task, success)


def from_arrays(
    positions: ArrayLike | Sequence[ArrayLike],
    frames: Frames | tuple[ArrayLike, ArrayLike] | ArrayLike,
    dt: float,
    *,
    lengths: ArrayLike | None = None,
    goals: ArrayLike | None = None,
    success: ArrayLike | None = None,
    task: str = "user",
) -> Demos:
    """Demonstrations from plain arrays.

    positions: (N, T, 3) [m], or a list of N arrays (T_i, 3) (padded to the longest by repeating
    each one's last sample; lengths T_i); frames: ``jaxtele.core.tphsmm.Frames`` (A (N, P, 3, 3),
    b (N, P, 3)), a pair (A, b), or b alone (N, P, 3): frame origins with A = I; dt: s, the
    sampling period; lengths: (N,) int (default: all T, or the list's T_i); goals: (N, 3)
    (default: each demonstration's last valid sample); success: (N,) bool (default all True);
    task: a name. Returns validated ``Demos`` (``check_demos``)."""
    if isinstance(positions, (list, tuple)):
        seqs = [_validate.array(f"positions[{i}]", p, ("T", 3)).astype(np.float64) for i, p in enumerate(positions)]
        if not seqs:
            raise ValueError("positions: expected at least one demonstration")
        given = np.array([s.shape[0] for s in seqs])
        T = int(given.max())
        positions = np.stack([np.concatenate([s, np.repeat(s[-1:], T - s.shape[0], 0)]) for s in seqs])
        lengths = given if lengths is None else lengths
    positions = _validate.array("positions", positions, ("N", "T", 3)).astype(np.float64)
    N, T = positions.shape[:2]
    lengths = np.full(N, T, np.int64) if lengths is None else np.asarray(lengths)
    if isinstance(frames, Frames) or (isinstance(frames, (tuple, list)) and len(frames) == 2):
        A, b = frames
    else:
        b = _validate.array("frames", frames, ("N", "P", 3))
        A = np.broadcast_to(np.eye(3), b.shape[:2] + (3, 3))
    lengths_ok = _validate.lengths("lengths", np.asarray(lengths), N, T).astype(np.int64)
    pad = np.arange(T)[None, :] >= lengths_ok[:, None]
    last = positions[np.arange(N), lengths_ok - 1]
    positions = np.where(pad[..., None], last[:, None], positions)
    goals = last if goals is None else goals
    success = np.ones(N, bool) if success is None else np.asarray(success)
    return check_demos(
        Demos(
            positions,
            lengths_ok,
            Frames(np.asarray(A), np.asarray(b)),
            np.asarray(goals),
            float(_validate.positive_float("dt", dt)),
            str(task),
            success,
        )
    )


def npz_fields(demos: Demos) -> dict:
    """{key: array} of the npz file of ``demos`` (the schema of the module docstring), unvalidated."""
    d = demos
    return dict(
        schema=np.array(SCHEMA),
        task=np.array(d.task),
        dt=np.array(d.dt),
        positions=d.positions,
        lengths=d.lengths,
        frames_A=d.frames.A,
        frames_b=d.frames.b,
        goals=d.goals,
        success=d.success,
    )


def save_demos(path: str | os.PathLike, demos: Demos) -> None:
    """Write demos to ``path`` (npz, the schema of the module docstring); validates first."""
    with open(os.fspath(path), "wb") as f:
        np.savez(f, **npz_fields(check_demos(demos)))


_KEYS = ("schema", "task", "dt", "positions", "lengths", "frames_A", "frames_b", "goals", "success")


def load_demos(path: str | os.PathLike) -> Demos:
    """Read demos saved by ``save_demos``; ValueError (naming the key) on a bad file."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"path: no file {path!r}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001 - not a zip / npz, or pickled objects
        raise ValueError(f"path: {path!r} is not a demos npz file ({type(e).__name__}: {e})") from None
    missing = [k for k in _KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: missing keys {missing}; expected the keys {list(_KEYS)} of {SCHEMA}")
    schema = data["schema"]
    if schema.shape != () or str(schema) != SCHEMA:
        raise ValueError(f"schema: expected {SCHEMA!r}, got {schema!r}")
    for k in ("task", "dt"):
        if data[k].shape != ():
            raise ValueError(f"{k}: expected a scalar, got shape {data[k].shape}")
    if data["task"].dtype.kind != "U":
        raise ValueError(f"task: expected a string, got dtype {data['task'].dtype}")
    try:
        dt = float(data["dt"])
    except (TypeError, ValueError):
        raise ValueError(f"dt: expected a number, got {data['dt']!r}") from None
    demos = Demos(
        data["positions"],
        data["lengths"],
        Frames(data["frames_A"], data["frames_b"]),
        data["goals"],
        dt,
        str(data["task"]),
        data["success"],
    )
    return check_demos(demos, name="demos")
