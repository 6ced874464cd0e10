"""Closed-loop trials (jaxtele.sim.trial) and demonstrations (jaxtele.sim.demos).

- no assistance (alpha = 0): the blended command is the operator's command at every step, and the
  kinematic end-effector path is the first-order lag of the operator's commands (NumPy recursion);
- a noise-free operator succeeds on every task (kinematic physics on all three, MJX on reach);
- same key, same trials: repeated calls, chunked batches and a longer run agree bitwise; the MJX
  and kinematic runs of one key see the same scenes and the same first operator command;
- MJX end-effector tracking is about the kinematic lag (the default lag_time);
- with assistance toward the goal, the same pointing trials finish sooner;
- demonstrations: content, npz round trip, bad files;
- bad task / operator / control parameters raise ValueError naming them.

MJX compiles slowly on CPU: one compiled closed loop per task and physics, shared through module
fixtures (the demonstrations reuse the kinematic reach loop: same static arguments and batch)."""

import math

import jax
import numpy as np
import pytest

from jaxtele.methods import arbitration, predictors
from jaxtele.sim import demos, metrics, tasks, trial
from jaxtele.sim import operators as ops

N = 3
OP = ops.noise_free(ops.OperatorParams())
ARB = demos.NO_ASSIST
KEY = jax.random.PRNGKey(7)
TASKS = {"reach": tasks.reach(), "peg_in_hole": tasks.peg_in_hole(), "pointing": tasks.pointing()}
LAG = 1.0 - math.exp(-trial.ControlParams().dt / trial.ControlParams().lag_time)


def PRED(sample):
    return predictors.distance_predictor(sample.goals, 5.0)


def _run(name, n=N, key=KEY, **kw):
    return trial.run_trials(key, TASKS[name], OP, PRED, ARB, n, physics="kinematic", return_records=True, **kw)


@pytest.fixture(scope="module")
def kinematic():
    return {name: _run(name) for name in TASKS}


@pytest.fixture(scope="module")
def mjx_reach():
    return trial.run_trials(KEY, TASKS["reach"], OP, PRED, ARB, 2, physics="mjx", n_steps=150, return_records=True)


def _lag_path(start, cmd):
    """NumPy float64: ee_0 = start, ee_{k+1} = ee_k + g (cmd_k - ee_k)."""
    ee = [np.asarray(start, np.float64)]
    for c in np.asarray(cmd, np.float64)[:-1]:
        ee.append(ee[-1] + LAG * (c - ee[-1]))
    return np.stack(ee)


@pytest.mark.parametrize("name", list(TASKS))
def test_noise_free_operator_succeeds_kinematic(kinematic, name):
    m, rec, s = kinematic[name]
    assert np.all(np.asarray(m["success"])), {k: np.asarray(v) for k, v in m.items()}
    assert np.all(np.asarray(m["completion_time"]) < TASKS[name].timeout)
    for v in m.values():
        assert np.all(np.isfinite(np.asarray(v, float)))


@pytest.mark.parametrize("name", list(TASKS))
def test_no_assistance_reproduces_operator_command_path(kinematic, name):
    m, rec, s = kinematic[name]
    np.testing.assert_array_equal(np.asarray(rec.alpha), 0.0)
    np.testing.assert_array_equal(np.asarray(rec.command), np.asarray(rec.operator_cmd))
    for i in range(N):
        start = np.asarray(s.ee_start)[i, int(s.arm[i])]
        np.testing.assert_allclose(np.asarray(rec.ee[i]), _lag_path(start, rec.operator_cmd[i]), rtol=0, atol=1e-12)
    # the metrics of run_trials are metrics.compute of the returned records
    again = jax.vmap(lambda r: metrics.compute(r, TASKS[name].metric_spec))(rec)
    for k in m:
        np.testing.assert_array_equal(np.asarray(again[k]), np.asarray(m[k]), err_msg=k)


def test_same_key_same_trials(kinematic):
    m, rec, s = kinematic["reach"]
    m2, rec2, s2 = _run("reach")
    for a, b in zip(jax.tree.leaves((m, rec, s)), jax.tree.leaves((m2, rec2, s2))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # 6 trials in chunks of 3 (one compiled shape): the first 3 are the trials above
    m6, rec6, s6 = _run("reach", n=2 * N, batch_size=N)
    for a, b in zip(jax.tree.leaves((m, rec, s)), jax.tree.leaves((m6, rec6, s6))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:N])
    assert not np.array_equal(np.asarray(s6.goals[:N]), np.asarray(s6.goals[N:]))


def test_mjx_reach(kinematic, mjx_reach):
    m, rec, s = mjx_reach
    assert np.all(np.asarray(m["success"])), {k: np.asarray(v) for k, v in m.items()}
    np.testing.assert_array_equal(np.asarray(rec.command), np.asarray(rec.operator_cmd))
    # same key: the same scenes and first operator command as the kinematic run
    _, krec, ks = kinematic["reach"]
    for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(ks)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:2])
    np.testing.assert_allclose(np.asarray(rec.operator_cmd[:, 0]), np.asarray(krec.operator_cmd[:2, 0]), atol=1e-12)
    # the robot starts at its home pose and tracks the commands about like the kinematic lag
    np.testing.assert_allclose(np.asarray(rec.ee[:, 0]), np.asarray(s.ee_start[:, 1]), atol=1e-9)
    for i in range(2):
        lag = _lag_path(np.asarray(rec.ee[i, 0]), rec.command[i])
        assert np.max(np.linalg.norm(np.asarray(rec.ee[i]) - lag, axis=-1)) < 0.02


def ORACLE(sample):
    """A predictor that knows the goal (the operator here never changes its mind)."""
    one_hot = jax.nn.one_hot(sample.goal_index, sample.goals.shape[0], dtype=sample.goals.dtype)
    belief = predictors.Belief(one_hot, predictors.confidence(one_hot))
    return predictors.Predictor(lambda: (), lambda state, position: (state, belief))


def test_assistance_toward_the_goal_is_faster_on_the_same_trials(kinematic):
    # alpha 0.5 toward the true goal after 0.1 m of travel vs direct control, same trials
    m0, rec0, s0 = kinematic["pointing"]
    arb = arbitration.fixed(0.5, gate_distance=0.1)
    m, rec, s = trial.run_trials(KEY, TASKS["pointing"], OP, ORACLE, arb, N, physics="kinematic", return_records=True)
    np.testing.assert_array_equal(np.asarray(s.goals), np.asarray(s0.goals))
    np.testing.assert_array_equal(np.asarray(rec.operator_cmd[:, 0]), np.asarray(rec0.operator_cmd[:, 0]))
    assert np.all(np.asarray(m["success"]))
    # (a near goal is within the 0.13 m radius before the 0.1 m gate opens: no gain there)
    assert np.all(np.asarray(m["completion_time"]) <= np.asarray(m0["completion_time"]))
    assert np.sum(m["completion_time"]) < np.sum(m0["completion_time"]) - 0.05
    assert np.all(np.asarray(m["path_length"]) < np.asarray(m0["path_length"]) + 1e-3)
    np.testing.assert_array_equal(np.asarray(m["time_wrong_assist"]), 0.0)
    np.testing.assert_array_equal(np.asarray(m["frac_correct"]), 1.0)
    alpha, probs = np.asarray(rec.alpha), np.asarray(rec.probs)
    assisted = np.asarray(s.goals)[np.arange(N)[:, None], np.argmax(probs, -1)]  # (N, T, 3)
    want = (1 - alpha[..., None]) * np.asarray(rec.operator_cmd) + alpha[..., None] * assisted
    np.testing.assert_allclose(np.asarray(rec.command), want, atol=1e-12)
    assert np.all(alpha[:, 0] == 0) and np.all(alpha[:, -1] == 0.5)
    # the gate opens once the end effector has travelled 0.1 m
    steps = np.linalg.norm(np.diff(np.asarray(rec.ee), axis=1), axis=-1)
    travel = np.concatenate([np.zeros((N, 1)), np.cumsum(steps, axis=1)], axis=1)
    np.testing.assert_array_equal(alpha == 0.5, travel >= 0.1)
    np.testing.assert_allclose(
        np.asarray(m["time_assisted"]),
        0.02
        * np.sum(
            (alpha > 0) & (np.arange(alpha.shape[1]) <= np.round(np.asarray(m["completion_time"]) / 0.02)[:, None]),
            axis=1,
        ),
    )


# ----------------------------------------------------------------------------- demonstrations


@pytest.fixture(scope="module")
def reach_demos(kinematic):
    # same static arguments and batch as kinematic["reach"]: the compiled loop is reused
    return demos.record_demos(KEY, TASKS["reach"], N, predictor_fn=PRED, arbiter=ARB)


def test_demos_content(kinematic, reach_demos):
    d = reach_demos
    m, rec, s = kinematic["reach"]
    T = rec.ee.shape[1]
    assert d.positions.shape == (N, T, 3) and d.lengths.shape == (N,) and d.goals.shape == (N, 3)
    assert d.frames.A.shape == (N, 1, 3, 3) and d.frames.b.shape == (N, 1, 3)
    assert d.task == "reach" and math.isclose(d.dt, 0.02) and np.all(d.success)
    np.testing.assert_array_equal(d.lengths, np.round(np.asarray(m["completion_time"]) / 0.02).astype(int) + 1)
    for i in range(N):
        L = d.lengths[i]
        np.testing.assert_allclose(d.positions[i, :L], np.asarray(rec.ee[i, :L]))
        np.testing.assert_array_equal(d.positions[i, L:], np.broadcast_to(d.positions[i, L - 1], (T - L, 3)))
        g = int(s.goal_index[i])
        np.testing.assert_allclose(d.goals[i], np.asarray(s.goals[i, g]))
        np.testing.assert_allclose(d.frames.b[i, 0], d.goals[i])
        assert np.linalg.norm(d.positions[i, L - 1] - d.goals[i]) <= TASKS["reach"].params["success_radius"]


def test_demos_round_trip(reach_demos, tmp_path):
    path = tmp_path / "demos.npz"
    demos.save_demos(path, reach_demos)
    back = demos.load_demos(path)
    for a, b in zip(jax.tree.leaves(tuple(reach_demos)), jax.tree.leaves(tuple(back))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert back.task == reach_demos.task and back.dt == reach_demos.dt
    assert back.lengths.dtype == np.int64 and back.success.dtype == bool


def _write(path, d, **changes):
    fields = demos.npz_fields(d)
    fields.update(changes)
    np.savez(path, **{k: v for k, v in fields.items() if v is not None})


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(positions=None), "missing keys"),
        (dict(schema=np.array("jaxtele.demos/0")), "schema"),
        (dict(positions="P"), "positions"),
        (dict(lengths="L"), "lengths"),
        (dict(frames_A="A0"), "frames_A"),
        (dict(frames_b="b2"), "frames_b"),
        (dict(goals="G"), "goals"),
        (dict(dt=np.array(-0.02)), "dt"),
        (dict(success="S"), "success"),
    ],
)
def test_load_demos_rejects_bad_files(reach_demos, tmp_path, change, match):
    d = reach_demos
    N_, T = d.positions.shape[:2]
    bad = {
        "P": d.positions[..., :2],
        "L": d.lengths + T,
        "A0": np.zeros_like(d.frames.A),
        "b2": d.frames.b[:, :, :2],
        "G": np.full_like(d.goals, np.nan),
        "S": np.ones(N_, dtype=np.int64),
    }
    change = {k: bad[v] if isinstance(v, str) else v for k, v in change.items()}
    path = tmp_path / "bad.npz"
    _write(path, d, **change)
    with pytest.raises(ValueError, match=match):
        demos.load_demos(path)


def test_load_demos_rejects_non_npz(tmp_path):
    p = tmp_path / "x.npz"
    p.write_text("not an npz")
    with pytest.raises(ValueError, match="path"):
        demos.load_demos(p)
    with pytest.raises(ValueError, match="path"):
        demos.load_demos(tmp_path / "missing.npz")


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(operator_params=OP._replace(reaction_time=-0.1)), "reaction_time"),
        (dict(operator_params=OP._replace(delay=2.0)), "max_delay_steps"),
        (dict(operator_params=OP._replace(change_prob=1.5)), "change_prob"),
        (dict(operator_params=(0.3, 0.3)), "operator_params"),
        (dict(device=ops.DeviceParams(noise_std=-1.0)), "noise_std"),
        (dict(n_trials=0), "n_trials"),
        (dict(physics="euler"), "physics"),
        (dict(task="reach"), "task"),
        (dict(n_steps=0), "n_steps"),
        (dict(batch_size=-2), "batch_size"),
        (dict(control=trial.ControlParams(dt=0.01)), "control.dt"),
        (dict(control=trial.ControlParams(lag_time=0.0), physics="kinematic"), "control.lag_time"),
        (dict(max_delay_steps=0), "max_delay_steps"),
    ],
)
def test_run_trials_validates(kw, match):
    args = dict(
        key=KEY, task=TASKS["reach"], operator_params=OP, predictor_fn=PRED, arbiter=ARB, n_trials=2, physics="mjx"
    )
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        trial.run_trials(
            args.pop("key"),
            args.pop("task"),
            args.pop("operator_params"),
            args.pop("predictor_fn"),
            args.pop("arbiter"),
            args.pop("n_trials"),
            **args,
        )


def test_package_exposes_run_trials():
    import jaxtele.sim as sim

    assert sim.run_trials is trial.run_trials
    assert sim.tasks is tasks and sim.demos is demos and sim.metrics is metrics
