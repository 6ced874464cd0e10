"""Simulation benchmarks: bare MJX physics throughput per robot (the ceiling for closed-loop trials).

    python experiments/bench_sim.py [--quick] [--gpu] [--batch 64] [--steps 200] [--repeats 3]
                                    [--scenes reach,pointing] [--write]

bench_bare_physics: ``jax.jit`` of a ``lax.scan`` over ``--steps`` steps of ``jax.vmap(mjx.step)``
over ``--batch`` worlds of a scene (float32, position targets held a little away from home so that
every arm joint moves), steps/s = worlds x steps / steady-state time (best of ``--repeats``).
Compile time is reported apart (lower + compile).  Baseline in the same run: CPU MuJoCo
(``mujoco.rollout``, the C step loop) on the same worlds, single-threaded and on all cores; the
ratio column is MJX / CPU MuJoCo on all cores.

Sizes: default batch 64 on this CPU; ``--gpu`` runs batches 1,024, 4,096 and 16,384;
``--quick`` is a smoke run (batch 8, 20 steps, one repeat).  ``--write`` updates this script's
section "## Simulation (bench_sim.py)" of experiments/BENCHMARKS.md (only its own sub-block:
the closed-loop benchmark keeps its own).
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax
from mujoco import mjx, rollout

from jaxtele.sim import robots
from jaxtele.studies.benchmarks import backend, best, machine, write_section

SECTION = "bench_sim"


# ------------------------------------------------------------------------------ workload


def _worlds(mj_model, robot, batch, seed=0):
    """(qpos0 (B, nq), ctrl (B, nu)): home plus small per-world offsets; targets 0.2 rad away."""
    rng = np.random.default_rng(seed)
    qpos = np.tile(np.array(robot.home_qpos), (batch, 1))
    ctrl = np.tile(np.array(robot.home_ctrl), (batch, 1))
    for arm in robot.arms:
        q, a = list(arm.qpos_idx), list(arm.actuator_idx)
        qpos[:, q] += rng.uniform(-0.05, 0.05, (batch, len(q)))
        ctrl[:, a] = np.clip(qpos[:, q] + rng.uniform(-0.2, 0.2, (batch, len(q))), arm.lo, arm.hi)
        ctrl[:, list(arm.gripper_actuator_idx)] = arm.gripper_closed
    return qpos, ctrl


def bench_bare_physics(scene, batch, n_steps, repeats):
    """Bare MJX physics steps/s of ``scene`` for ``batch`` worlds, with CPU MuJoCo as baseline."""
    mj_model, mjx_model, robot = robots.load_scene(scene)
    qpos, ctrl = _worlds(mj_model, robot, batch)
    d0 = robots.home_data(mjx_model, robot)
    data = jax.vmap(lambda q, u: d0.replace(qpos=q, ctrl=u))(
        jnp.asarray(qpos, d0.qpos.dtype), jnp.asarray(ctrl, d0.ctrl.dtype)
    )
    data = jax.device_put(data, jax.devices()[0])

    def rollout_mjx(d):
        step = jax.vmap(lambda d: mjx.step(mjx_model, d))
        return lax.scan(lambda d, _: (step(d), None), d, None, length=n_steps)[0]

    t0 = time.perf_counter()
    compiled = jax.jit(rollout_mjx).lower(data).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(data))  # warm-up
    finite = bool(jnp.all(jnp.isfinite(out.qpos)))
    mjx_s = best(lambda: compiled(data).qpos, repeats)

    # baseline: the same worlds stepped by CPU MuJoCo's C loop
    md = mujoco.MjData(mj_model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros((batch, mujoco.mj_stateSize(mj_model, spec)))
    for b in range(batch):
        md.qpos[:] = qpos[b]
        md.qvel[:] = 0.0
        mujoco.mj_getState(mj_model, md, state0[b], spec)
    controls = np.repeat(ctrl[:, None, :], n_steps, axis=1)
    n_threads = os.cpu_count() or 1
    cpu = {}
    for threads in sorted({1, n_threads}):
        datas = [mujoco.MjData(mj_model) for _ in range(threads)]
        run = lambda: rollout.rollout(mj_model, datas if threads > 1 else datas[0], state0, controls, nstep=n_steps)
        cpu[threads] = best(run, repeats)
    total = batch * n_steps
    return {
        "scene": scene,
        "robot": robot.robot,
        "nv": mj_model.nv,
        "batch": batch,
        "steps": n_steps,
        "compile_s": compile_s,
        "mjx_sps": total / mjx_s,
        "cpu1_sps": total / cpu[1],
        "cpuN_sps": total / cpu[n_threads],
        "threads": n_threads,
        "finite": finite,
        "ratio": cpu[n_threads] / mjx_s,
    }


# ------------------------------------------------------------------------------ reporting


def _table(header, align, rows, cells):
    """A markdown table: header cells, their alignments ("---" / "---:"), one line of ``cells(r)`` per
    row r (its first cell flagged where the row's state was not finite)."""
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(align) + " |"]
    for r in rows:
        first, *rest = cells(r)
        lines.append("| " + " | ".join([first + ("" if r["finite"] else " (NaN!)"), *rest]) + " |")
    return "\n".join(lines)


def table_bare(rows):
    header = ("scene (robot, nv)", "worlds", "steps", "compile (s)", "MJX steps/s", "CPU MuJoCo 1 thread")
    header += ("CPU MuJoCo all threads", "MJX / CPU all threads")
    return _table(
        header,
        ("---",) + ("---:",) * 7,
        rows,
        lambda r: [
            f"{r['scene']} ({r['robot']}, {r['nv']})",
            f"{r['batch']:,}",
            f"{r['steps']}",
            f"{r['compile_s']:.1f}",
            f"{r['mjx_sps']:,.0f}",
            f"{r['cpu1_sps']:,.0f}",
            f"{r['cpuN_sps']:,.0f} ({r['threads']})",
            f"{r['ratio']:.2f}x",
        ],
    )


def write_block(name, body):
    write_section(
        f"{SECTION}.{name}.{backend()}",
        f"## Simulation: {name.replace('_', '-')} on {backend()} (bench_sim.py)\n\n{body}",
    )


def _batches(args, quick_batch):
    """The batch sizes of a run: --quick's one, else a --batches list, else --gpu's three, else --batch."""
    if args.quick:
        return [quick_batch]
    if getattr(args, "batches", None):
        return [int(b) for b in args.batches.split(",")]
    return [1024, 4096, 16384] if args.gpu else [args.batch]


def _publish(name, sizes, args, heading, table, note, rows, what):
    """Print a block (machine, date, sizes, the table under its heading, the note) and with --write put
    it into BENCHMARKS.md; exit status 1 where a row was not finite (what: of which run)."""
    quick = " (--quick smoke run)" if args.quick else ""
    date = datetime.date.today().isoformat()
    text = "\n".join(
        [f"Machine: {machine()}", f"Date: {date}", f"Sizes: {sizes}{quick}", "", f"### {heading}", "", table, "", note]
    )
    print(text)
    if not all(r["finite"] for r in rows):
        print(f"error: non-finite {what}", file=sys.stderr)
        return 1
    if args.write:
        write_block(name, text)
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="smoke run: batch 8, 20 steps, 1 repeat")
    p.add_argument("--gpu", action="store_true", help="batches 1,024, 4,096, 16,384")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=200, help="physics steps per timed rollout")
    p.add_argument("--repeats", type=int, default=3, help="timed repetitions (best is kept)")
    p.add_argument("--scenes", default="reach,pointing", help="comma-separated scenes (one per robot by default)")
    p.add_argument("--write", action="store_true", help="update experiments/BENCHMARKS.md")
    args = p.parse_args(argv)

    batches = _batches(args, 8)
    steps, repeats = (20, 1) if args.quick else (args.steps, args.repeats)
    scenes = [s for s in args.scenes.split(",") if s]
    rows = [bench_bare_physics(s, b, steps, repeats) for s in scenes for b in batches]
    sizes = f"worlds {', '.join(f'{b:,}' for b in batches)}; {steps} steps of 2 ms per timed rollout; float32"
    note = (
        "Contact-free, constraint-free scenes (MJX skips its solver); position actuators "
        "on every joint; compile time is lower + compile of the jitted rollout."
    )
    heading = "Bare MJX physics (ceiling for closed-loop trials)"
    return _publish("bare", sizes, args, heading, table_bare(rows), note, rows, "state in an MJX rollout")


# ------------------------------------------------------------------------------ closed loop


def _tphsmm_pipeline(key, task, n_demos=15, n_states=3):
    """Paper 000's predictor and assistance for ``task``: a TP-HSMM in the paper layout fitted on
    ``n_demos`` kinematic demonstrations. Returns (predictor_fn, assistant), or None when
    ``jaxtele.methods.goals.tphsmm_predictor`` is not available."""
    try:
        from jaxtele.methods.goals import tphsmm_predictor
    except ImportError:
        return None
    from jaxtele.core import tphsmm
    from jaxtele.methods import assistance
    from jaxtele.sim import demos as sim_demos

    d = sim_demos.record_demos(key, task, n_demos)
    T = int(d.lengths.max())
    max_duration = max(2, int(2 * T / n_states))
    x2, f2 = tphsmm.paper_layout(d.positions[:, :T], d.frames)
    model = tphsmm.fit(
        key,
        np.asarray(x2, np.float32),
        tphsmm.Frames(np.asarray(f2.A, np.float32), np.asarray(f2.b, np.float32)),
        n_states,
        max_duration,
        10,
        lengths=d.lengths,
        n_restarts=1,
    )

    def predictor_fn(sample):
        return tphsmm_predictor(
            model,
            tphsmm.paper_frames(sample.goal_frames),
            50.0,
            max_duration,
            start=sample.ee_start[sample.arm],
            n_in=3,
            dt=d.dt,
        )

    def assistant(sample, operator_cmd, ee):
        return assistance.tphsmm_assist_commands(model, tphsmm.paper_frames(sample.goal_frames), operator_cmd, 3)

    return predictor_fn, assistant


def bench_closed_loop(
    batch, seconds, repeats, predictor="distance", scene_task="pointing", physics="mjx", pipeline=None
):
    """Closed-loop trials/s of ``scene_task`` (``seconds`` per trial, 50 Hz control over 500 Hz MJX
    physics) with ``predictor`` in the loop, and physics steps/s for the ratio to bare physics.

    The loop: human operator (default OperatorParams, depth-camera device for pointing, VR
    controller otherwise) -> predictor -> confidence switch (paper 000 eq 21, alpha 0.5 at
    confidence 0.5) -> assistance (the goal for "distance", paper 000 eq 22-28 for "tphsmm") ->
    IK + MJX; metrics included. Timed: run_trials end to end (best of ``repeats`` after a
    compiling call), float32.
    """
    from jaxtele.methods import arbitration, predictors
    from jaxtele.sim import operators as ops
    from jaxtele.sim import tasks, trial

    task = {"pointing": tasks.pointing, "reach": tasks.reach, "peg_in_hole": tasks.peg_in_hole}[scene_task]()
    device = ops.depth_camera() if scene_task == "pointing" else ops.vr_controller()
    arbiter = arbitration.confidence_switch(0.5, 0.5)
    if predictor == "distance":
        predictor_fn, assistant = (lambda s: predictors.distance_predictor(s.goals, 5.0)), trial.goal_assistant
    elif predictor == "tphsmm":
        predictor_fn, assistant = pipeline
    else:
        raise ValueError(f"predictor: expected distance or tphsmm, got {predictor!r}")
    control = trial.ControlParams()
    n_steps = max(1, int(round(seconds / control.dt)))
    run = lambda: trial.run_trials(
        jax.random.PRNGKey(1),
        task,
        ops.OperatorParams(),
        predictor_fn,
        arbiter,
        batch,
        device=device,
        assistant=assistant,
        physics=physics,
        n_steps=n_steps,
        control=control,
    )
    t0 = time.perf_counter()
    first = jax.block_until_ready(run())
    compile_s = time.perf_counter() - t0
    wall = best(run, repeats)
    finite = bool(all(np.all(np.isfinite(np.asarray(v, np.float64))) for v in first.values()))
    sps = batch * n_steps * control.n_substeps / wall
    return {
        "task": scene_task,
        "predictor": predictor,
        "physics": physics,
        "batch": batch,
        "seconds": n_steps * control.dt,
        "steps": n_steps,
        "first_s": compile_s,
        "wall_s": wall,
        "trials_per_s": batch / wall,
        "physics_sps": sps,
        "finite": finite,
        "success": float(np.mean(np.asarray(first["success"]))),
    }


def table_closed(rows):
    header = ("task", "predictor", "trials x seconds", "first call (s)", "wall (s)", "trials/s", "physics steps/s")
    header += ("bare MJX steps/s", "closed loop / bare", "success")
    return _table(
        header,
        ("---", "---") + ("---:",) * 8,
        rows,
        lambda r: [
            f"{r['task']}",
            f"{r['predictor']}",
            f"{r['batch']:,} x {r['seconds']:g}",
            f"{r['first_s']:.1f}",
            f"{r['wall_s']:.2f}",
            f"{r['trials_per_s']:,.1f}",
            f"{r['physics_sps']:,.0f}",
            f"{r['bare_sps']:,.0f}",
            f"{r['ratio']:.0%}",
            f"{r['success']:.0%}",
        ],
    )


def main_closed_loop(argv=None):
    p = argparse.ArgumentParser(description="closed-loop trials per second (bench_closed_loop)")
    p.add_argument("--closed-loop", action="store_true")
    p.add_argument("--quick", action="store_true", help="smoke run: batch 4, 0.2 s trials, 1 repeat")
    p.add_argument("--gpu", action="store_true", help="batches 1,024, 4,096, 16,384")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--seconds", type=float, default=15.0, help="trial length (pointing: 15 s)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--task", default="pointing")
    p.add_argument(
        "--predictors",
        default="distance,tphsmm",
        help="comma-separated; tphsmm is skipped when jaxtele.methods.goals.tphsmm_predictor is missing",
    )
    p.add_argument("--batches", default=None, help="comma-separated batch sizes (overrides --gpu)")
    p.add_argument("--write", action="store_true", help="update experiments/BENCHMARKS.md")
    args = p.parse_args(argv)
    batches = _batches(args, 4)
    seconds, repeats = (0.2, 1) if args.quick else (args.seconds, args.repeats)
    names = [s for s in args.predictors.split(",") if s]
    pipeline = None
    if "tphsmm" in names:
        from jaxtele.sim import tasks

        task = {"pointing": tasks.pointing, "reach": tasks.reach, "peg_in_hole": tasks.peg_in_hole}[args.task]()
        pipeline = _tphsmm_pipeline(jax.random.PRNGKey(0), task)
        if pipeline is None:
            print("note: jaxtele.methods.goals.tphsmm_predictor not importable; tphsmm skipped", file=sys.stderr)
            names.remove("tphsmm")
    scene = args.task
    bare_steps = 20 if args.quick else 200
    rows = []
    for b in batches:
        bare = bench_bare_physics(scene, b, bare_steps, repeats)
        for name in names:
            r = bench_closed_loop(b, seconds, repeats, name, args.task, pipeline=pipeline)
            r["bare_sps"] = bare["mjx_sps"]
            r["ratio"] = r["physics_sps"] / bare["mjx_sps"]
            rows.append(r)
    sizes = (
        f"trials {', '.join(f'{b:,}' for b in batches)} of {seconds:g} s (50 Hz control, "
        f"10 MJX substeps of 2 ms); float32"
    )
    note = (
        "Wall: `jaxtele.sim.run_trials` end to end, best of the repeats after a first (compiling) "
        "call. Physics steps/s = trials x control steps x 10 / wall; the baseline is "
        "bench_bare_physics (a bare `vmap(mjx.step)` scan) on the same scene and batch in the "
        "same run. Target on the GPU: 4,096 pointing trials of 15 s in < 60 s wall, closed loop "
        ">= 30% of bare physics."
    )
    heading = "Closed-loop trials (operator -> predictor -> arbiter -> IK -> MJX, metrics included)"
    return _publish("closed_loop", sizes, args, heading, table_closed(rows), note, rows, "metrics in a closed-loop run")


if __name__ == "__main__":
    sys.exit(main_closed_loop() if "--closed-loop" in sys.argv[1:] else main())
