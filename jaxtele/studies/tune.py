"""Gradient tuning of the arbitration and prediction parameters through simulated trials.

``run(cfg, out=None, ...) -> dict`` tunes the parameters of the config's ``[tune.params]``
(``name = {low, high}``, names of ``jaxtele.engine.pipeline.parameters``), starting from the config's
values, by an optax optimiser (Adam by default) on the mean soft cost of a fresh batch of
training trials per step (``jaxtele.engine.pipeline.cost``: the soft pipeline, its gradient by
``jax.grad``). Each parameter is optimised in units of its range, u = (x - low) / (high - low),
and projected back into [0, 1] after every step (``optax.projections.projection_box``), so one
learning rate serves parameters of any scale.

Trials. Step s trains on trials s B .. (s + 1) B - 1 of the experiment's trial stream
(``jaxtele.engine.pipeline.trial_keys``); the held-out trials are ``HELD_OUT`` .. ``HELD_OUT + n_test - 1``,
never trained on. At the end the initial and the tuned parameters are evaluated on the held-out
trials with the HARD pipeline and metrics (the experiment's own), paired.

Checkpoints. With ``out``, the parameters, the optimiser state, the step and the history are saved
with orbax every ``checkpoint_every`` steps (``<out>/<name>-tune-checkpoints/``, orbax's
CheckpointManager: a step is visible only once completely written; the last two kept). A rerun
resumes from the latest checkpoint and, the trials of a step being fixed by its index, ends where
an uninterrupted run ends; a checkpoint folder of a different tuning setup is refused. Results go
to ``<out>/<name>-tune/`` (results.json, trials.csv of the held-out trials, tune_history.png); the
checkpoint folder is then removed (``keep_state=True`` keeps it). With ``overwrite=False`` (the
command line's default) a rerun of a tuning already finished there (the fingerprint its
results.json records: the setup, the steps and the held-out trials) computes nothing and says
where its results are (``"done": True``).

The verdict. The paired test of the held-out cost (initial minus tuned) says whether the tuned
point is better, worse or not distinguishable (``verdict``, in the table, the output and
results.json): descending the soft cost does not promise a lower hard cost.
"""

from __future__ import annotations

import functools
import os
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from tqdm import tqdm

from jaxtele.core.static import static_dataclass
from jaxtele.engine import config, pipeline, report, results
from jaxtele.recipes import builders
from jaxtele.sim import operators as ops
from jaxtele.sim import trial
from jaxtele.studies.sweep import finished

__all__ = ["HELD_OUT", "space", "run", "make_step", "soft_settings", "verdict"]

HELD_OUT = 1_000_000


def space(cfg: config.Config) -> dict:
    """Validated {name: {"low", "high"}} of ``[tune.params]``."""
    params = cfg.tune.params
    known = {k: v for k, v in pipeline.parameters(cfg).items() if k not in pipeline.categorical(cfg)}
    if not params:
        raise ValueError(
            '[tune] params: expected at least one parameter, e.g. "arbiter.alpha" = {low = 0.0, high = 1.0}'
        )
    out = {}
    for name, spec in params.items():
        where = f"[tune.params] {name}"
        if name not in known:
            raise ValueError(f"{where}: unknown or non-continuous parameter (known: {', '.join(known)})")
        if not isinstance(spec, Mapping) or set(spec) != {"low", "high"}:
            raise ValueError(f"{where}: expected a table {{low, high}}, got {spec!r}")
        lo, hi = spec["low"], spec["high"]
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) for v in (lo, hi)):
            raise ValueError(f"{where}: expected finite numbers low, high")
        if not lo < hi:
            raise ValueError(f"{where}: expected low < high, got {lo}, {hi}")
        out[name] = {"low": float(lo), "high": float(hi)}
    return out


def soft_settings(cfg: config.Config) -> pipeline.Soft:
    t = cfg.tune
    return pipeline.Soft(
        sharpness=t.sharpness, gamma=t.gamma, temperature=t.temperature, belief_gradient=t.belief_gradient
    )


OPTIMIZERS = {"adam": optax.adam, "sgd": optax.sgd}


@static_dataclass
class Step:
    """One tuning step's static setup: the soft loop, the tuned names and their [low, high], the
    smoothing, the optimiser (a key of ``OPTIMIZERS``) and its learning rate, the cost's path weight.
    Hashed by value: a rerun or a resume in the same process reuses the compiled step."""

    loop: pipeline.Loop
    names: tuple
    low: tuple
    high: tuple
    soft: pipeline.Soft
    optimizer: str = "adam"
    learning_rate: float = 0.05
    path_weight: float = 0.0

    def transformation(self) -> optax.GradientTransformation:
        return OPTIMIZERS[self.optimizer](self.learning_rate)

    def __call__(self, u, opt_state, keys):
        """(u (n,), opt_state, keys (B, 2)) -> (u, opt_state, loss (), grad_x {name: ()}, x {name: ()})."""
        return _apply_step(u, opt_state, keys, step=self)


@functools.partial(jax.jit, static_argnames=("step",))
def _apply_step(u, opt_state, keys, *, step: Step):
    lo, span = jnp.asarray(step.low), jnp.asarray(step.high) - jnp.asarray(step.low)

    def loss(u):
        return pipeline.cost(
            step.loop, dict(zip(step.names, lo + span * u)), keys, step.soft, path_weight=step.path_weight
        )

    value, g = jax.value_and_grad(loss)(u)
    updates, opt_state = step.transformation().update(g, opt_state, u)
    u_new = optax.projections.projection_box(optax.apply_updates(u, updates), 0.0, 1.0)
    return u_new, opt_state, value, dict(zip(step.names, g / span)), dict(zip(step.names, lo + span * u))


def compiled_steps() -> int:
    """How many compiled tuning steps this process holds (one per Step and batch shape): a resumed
    run reuses the step that the interrupted one compiled (``trial.compiled_loops`` for the loops)."""
    return _apply_step._cache_size()


def make_step(
    loop: trial.Loop,
    spec: dict,
    soft: pipeline.Soft,
    optimizer: str = "adam",
    learning_rate: float = 0.05,
    *,
    path_weight: float = 0.0,
) -> Step:
    """The tuning step on the normalised parameters u in [0, 1]^n (names in the order of spec):
    ``step(u, opt_state, keys) -> (u, opt_state, loss, grad_x, x)``; ``step.transformation()`` is
    its optax optimiser (for ``init``)."""
    names = tuple(spec)
    return Step(
        loop,
        names,
        tuple(float(spec[n]["low"]) for n in names),
        tuple(float(spec[n]["high"]) for n in names),
        soft,
        optimizer,
        float(learning_rate),
        float(path_weight),
    )


def _fingerprint(cfg, spec):
    d = cfg.as_dict()
    t = {k: v for k, v in d["tune"].items() if k not in ("steps", "n_test", "checkpoint_every")}
    doc = {"config": {k: v for k, v in d.items() if k not in ("name", "tune", "sweep")}, "tune": t, "spec": spec}
    return results.fingerprint(doc)


def _empty_history(names) -> dict:
    return {"step": [], "loss": [], **{f"x.{n}": [] for n in names}, **{f"grad.{n}": [] for n in names}}


def _manager(directory: Path):
    return ocp.CheckpointManager(
        os.path.abspath(directory),
        options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True),
        item_names=("state", "history", "integrity"),
    )


def _checkpoint_sum(fingerprint: str, step: int, state: dict, history: dict) -> str:
    """The checksum of a whole checkpoint: the run's fingerprint, the step, every array of the
    optimiser state and the loss history (an edited history or state does not match)."""
    return results.checksum(f"{fingerprint}:{step}", [np.asarray(a) for a in jax.tree.leaves(state)], history)


def run(
    cfg: config.Config,
    out: str | os.PathLike | None = None,
    *,
    steps: int | None = None,
    n_trials: int | None = None,
    progress: bool = False,
    print_fn: Callable[[str], Any] | None = None,
    stop_after: int | None = None,
    overwrite: bool = True,
    keep_state: bool = False,
) -> dict:
    """Tune the config's ``[tune.params]`` (see the module docstring); returns the results dict.
    steps: override ``[tune] steps``; n_trials: the held-out trials of the final evaluation
    (override ``[tune] n_test``; not part of the checkpoints' fingerprint, so a resumed tuning may
    be evaluated on more trials); stop_after: end (as if killed) after this many steps of this
    call, before the evaluation (for tests of resuming); overwrite=False: the same tuning already
    finished there is not run again, another one's ``<name>-tune/`` is kept and the results go to
    ``<name>-tune-2``, ...; keep_state: keep the checkpoints after success (default: removed)."""
    with builders.progress_to(print_fn):
        return _run(
            cfg,
            out,
            steps=steps,
            n_trials=n_trials,
            progress=progress,
            print_fn=print_fn,
            stop_after=stop_after,
            overwrite=overwrite,
            keep_state=keep_state,
        )


def _run(cfg, out, *, steps, n_trials, progress, print_fn, stop_after, overwrite, keep_state):
    t0 = time.perf_counter()
    say = print_fn or (lambda *a: None)
    cfg = builders.resolve_physics(cfg)
    t = cfg.tune
    spec = space(cfg)
    names = list(spec)
    n_steps = t.steps if steps is None else int(steps)
    if n_steps < 1:
        raise ValueError(f"steps: expected >= 1, got {n_steps}")
    if n_trials is not None:
        if isinstance(n_trials, bool) or not isinstance(n_trials, (int, np.integer)) or n_trials < 2:
            raise ValueError(
                f"n_trials: expected an integer >= 2 (the held-out trials of the paired test), got {n_trials!r}"
            )
        cfg = cfg.replace(**{"tune.n_test": int(n_trials)})
        t = cfg.tune
    B = t.batch
    if n_steps * B > HELD_OUT:
        raise ValueError(f"[tune] steps x batch: expected <= {HELD_OUT} (the held-out trials start there)")
    results.check_out(out)
    # the bounds are checked against each parameter's range before any fit or trial
    bounds = {n: np.array([spec[n]["low"], spec[n]["high"]]) for n in names}
    op = config.operator_params(cfg)._replace(**{n[9:]: v for n, v in bounds.items() if n.startswith("operator.")})
    delay = ops.delay_steps(op, trial.ControlParams().dt)
    try:
        pipeline.check_values(cfg, bounds, max_delay_steps=delay)
    except ValueError as e:
        raise ValueError(f"[tune.params]: {e}") from None
    base = pipeline.parameters(cfg)
    x0 = np.array([np.clip(base[n], spec[n]["low"], spec[n]["high"]) for n in names])
    lo = np.array([spec[n]["low"] for n in names])
    span = np.array([spec[n]["high"] - spec[n]["low"] for n in names])
    dtype = jnp.result_type(float)
    u = jnp.asarray((x0 - lo) / span, dtype)

    step_fn = make_step(
        pipeline.build(cfg, physics="kinematic", delay_steps=delay),
        spec,
        soft_settings(cfg),
        t.optimizer,
        t.learning_rate,
        path_weight=t.path_weight,
    )
    opt_state = step_fn.transformation().init(u)
    history = _empty_history(names)
    start = 0

    mngr = None
    fp = _fingerprint(cfg, spec)
    result_fp = results.fingerprint({"checkpoints": fp, "steps": n_steps, "n_test": t.n_test})
    if out is not None and not overwrite:
        done = finished(Path(os.fspath(out)) / f"{cfg.name}-tune", result_fp)
        if done is not None:
            say(
                f"tune {cfg.name}: done already (the same setup, steps and held-out trials); results: {done[0]} "
                f"(--overwrite runs it again)"
            )
            return {**done[1], "done": True, "out": str(done[0])}
    if out is not None:
        ck_dir = Path(os.fspath(out)) / f"{cfg.name}-tune-checkpoints"
        results.claim(ck_dir, fp, "tuning checkpoints", {"params": spec})
        mngr = _manager(ck_dir)
        state0 = {"u": u, "opt_state": opt_state}
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, state0)
        damaged = []
        for step in sorted(mngr.all_steps(), reverse=True):  # the newest readable checkpoint
            try:
                got = mngr.restore(
                    step,
                    args=ocp.args.Composite(
                        state=ocp.args.StandardRestore(abstract),
                        history=ocp.args.JsonRestore(),
                        integrity=ocp.args.JsonRestore(),
                    ),
                )
                # as host copies: orbax returns arrays committed to a device, and a committed argument
                # is another jit cache entry of the step (a resume would compile the step again)
                u, opt_state = jax.tree.map(
                    lambda a: jnp.asarray(np.asarray(a)), (got.state["u"], got.state["opt_state"])
                )
                history = dict(got.history)
                if len(history.get("step", [])) != int(step):
                    raise ValueError(f"its history holds {len(history.get('step', []))} steps")
                if _checkpoint_sum(fp, int(step), got.state, history) != dict(got.integrity).get("checksum"):
                    raise ValueError("its checksum does not match its state and history (edited?)")
            except Exception as e:  # noqa: BLE001 - any unreadable checkpoint falls back to the previous
                say(
                    f"tune: checkpoint {step} in {ck_dir} is damaged ({type(e).__name__}: {e}); trying the previous one"
                )
                damaged.append(step)
                u, opt_state = state0["u"], state0["opt_state"]
                history = _empty_history(names)
                continue
            start = int(step)
            if start > n_steps:
                mngr.close()
                raise ValueError(
                    f"steps: {ck_dir} already holds {start} steps of this tuning, more than the "
                    f"{n_steps} asked; ask --steps {start} or more to continue it, or choose "
                    f"another --out for a {n_steps}-step run"
                )
            say(f"tune: resumed at step {start} from {ck_dir}")
            break
        for step in damaged:  # recomputed from the step resumed: their slots are written again
            mngr.delete(step)

    say(
        f"tune: {', '.join(names)} by {t.optimizer} (lr {t.learning_rate} of each range), "
        f"{n_steps} steps x {B} trials, soft pipeline on kinematic physics"
    )
    bar = None
    if progress:
        bar = tqdm(total=n_steps, initial=min(start, n_steps), desc=f"tune {cfg.name}", unit="step", delay=2.0)
    ran = 0
    try:
        for s in range(start, n_steps):
            if stop_after is not None and ran >= stop_after:
                break
            keys = pipeline.trial_keys(cfg, s * B, B)
            u, opt_state, loss, grad_x, x = step_fn(u, opt_state, keys)
            if not np.isfinite(float(loss)):
                raise ValueError(f"tune: the soft cost became non-finite at step {s}")
            history["step"].append(s)
            history["loss"].append(float(loss))
            for n in names:
                history[f"x.{n}"].append(float(x[n]))
                history[f"grad.{n}"].append(float(grad_x[n]))
            ran += 1
            if mngr is not None and ((s + 1) % t.checkpoint_every == 0 or s + 1 == n_steps):
                state = {"u": u, "opt_state": opt_state}
                mngr.save(
                    s + 1,
                    args=ocp.args.Composite(
                        state=ocp.args.StandardSave(state),
                        history=ocp.args.JsonSave(history),
                        integrity=ocp.args.JsonSave({"checksum": _checkpoint_sum(fp, s + 1, state, history)}),
                    ),
                )
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if mngr is not None:
            mngr.wait_until_finished()
            mngr.close()
    steps_done = start + ran
    x_tuned = lo + span * np.asarray(u, np.float64)
    res = {
        "name": cfg.name,
        "experiment": cfg.experiment,
        "kind": "tune",
        "config": cfg.as_dict(),
        "params": spec,
        "initial": dict(zip(names, x0.tolist())),
        "tuned": dict(zip(names, x_tuned.tolist())),
        "steps_done": steps_done,
        "steps": n_steps,
        "resumed_from": start,
        "history": history,
        "train_evaluations": steps_done * B,
        "fingerprint": result_fp,
    }
    if steps_done < n_steps:
        res["stopped"] = True
        return res

    hard = pipeline.build(cfg, delay_steps=delay)
    keys = pipeline.trial_keys(cfg, HELD_OUT, t.n_test)
    trials = {}
    for g, xv in (("initial", x0), ("tuned", x_tuned)):
        trials[g] = trial.run(hard, dict(zip(names, xv)), keys, batch_size=cfg.batch_size, path_weight=t.path_weight)
    res["metrics"] = {g: results.summarize(m) for g, m in trials.items()}
    goals = pipeline.trial_goals(hard, keys)
    trials = {g: {"goal": goals, **m} for g, m in trials.items()}
    res["tests"] = [
        results.paired_ttest(
            trials["initial"][k],
            trials["tuned"][k],
            "greater",
            name="initial -> tuned",
            labels=("initial", "tuned"),
            metric=k,
        )
        for k in ("cost", "completion_time")
    ]
    res.update(
        test_evaluations=2 * t.n_test,
        versions=results.versions(),
        device=results.device_info(),
        created=results.now(),
        provenance=results.provenance(),
    )
    res["verdict"] = verdict(res["tests"][0])
    if res["verdict"]["worse"]:
        say(f"tune: {res['verdict']['message']}")
    res["wall_seconds"] = time.perf_counter() - t0
    res["table"] = _table(res) + "\n\n" + res["verdict"]["message"]
    if out is not None:
        res["out"] = str(
            results.write_run(
                out,
                f"{cfg.name}-tune",
                res,
                trials,
                {"tune_history.png": lambda p: report.tune_history(res, p)},
                kind="tune",
                overwrite=overwrite,
            )
        )
        if not keep_state:  # the results hold the history and the tuned point
            shutil.rmtree(ck_dir, ignore_errors=True)
    return res


def verdict(test: dict) -> dict:
    """Whether the tuned point beats its start on the held-out trials, from the paired test of the
    cost (d = initial - tuned; ``jaxtele.engine.results.paired_ttest``): {"better", "worse" (the
    interval of d lies above / below 0), "mean_diff", "ci_low", "ci_high", "message"}. A tuned
    point worse than its start is said so: the soft cost it descended is not the hard cost."""
    d = report.format_stat(test, 3)
    better, worse = test["ci_low"] > 0, test["ci_high"] < 0
    if worse:
        message = (
            f"the tuned point is WORSE than its start on the held-out trials: cost initial - tuned = {d} s "
            f"(paired, n = {test['n']}); keep the initial values (the soft cost it descended does not "
            f"rank these points as the hard cost does)"
        )
    elif better:
        message = f"the tuned point improves on its start on the held-out trials: cost initial - tuned = {d} s"
    else:
        message = (
            f"the tuned point and its start do not differ on the held-out trials: cost initial - tuned = "
            f"{d} s (the interval holds 0)"
        )
    return {
        "better": bool(better),
        "worse": bool(worse),
        "mean_diff": test["mean_diff"],
        "ci_low": test["ci_low"],
        "ci_high": test["ci_high"],
        "message": message,
    }


def _table(res) -> str:
    names = list(res["params"])
    lines = [
        "| | " + " | ".join(names) + " | held-out cost [s] | success | completion time [s] |",
        "| --- |" + " ---: |" * (len(names) + 3),
    ]
    for g in ("initial", "tuned"):
        s = res["metrics"][g]
        cells = [f"{res[g][n]:.4g}" for n in names]
        cells += [report.format_stat(s[k]) for k in ("cost", "success", "completion_time")]
        lines.append(f"| {g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
