"""Parameter sweeps: thousands of trials at every point of a grid or a random design.

``run(cfg, out=None, ...) -> dict`` evaluates the config's ``[sweep]``: every parameter point on
the SAME ``n_trials`` trials (trial i of every point is trial i of ``jaxtele run``: common random
numbers, so points are compared paired), all as one flat list of P x N trial evaluations
(``jaxtele.engine.pipeline.evaluate``, one compilation for the whole sweep) cut into chunks of ``chunk``
evaluations. Each chunk is sharded over every device of the global mesh (``jax.sharding``: one
axis, the evaluations; each device runs its slice of the vmapped trials). Results do not depend
on the number of devices or the chunk size: an evaluation is a pure function of its trial key and
its parameter values.

The ``[sweep]`` table::

    mode = "grid"          # grid: the product of the parameters' values; random: n_points points
    n_points = 100         # random mode
    design = "sobol"       # random mode: "sobol" (scrambled), "lhs" (Latin hypercube), "uniform"
    n_trials = 256         # trials per point
    chunk = 4096           # evaluations per compiled call (rounded up to a multiple of the devices)
    metric = "cost"        # ranks the points, colours the heatmaps
    path_weight = 0.0      # cost = completion_time + path_weight * path_length

    [sweep.params]
    "arbiter.sigmoid_o" = {low = -5.0, high = 15.0, n = 10}   # grid: n values, linspace
    "arbiter.alpha_min" = {values = [0.0, 0.3, 0.6]}           # explicit values (grid and random)
    "operator.delay" = {low = 0.0, high = 0.5}                  # random: the design over [low, high]
    "arbiter.method" = {values = ["sigmoid", "step"]}           # categorical: by name, one compilation

Names are those of ``jaxtele.engine.pipeline.parameters`` (``table.key``; categorical ones such as
``arbiter.method`` take their names as values) plus the static ``physics``
(``jaxtele.engine.pipeline.STATIC``: one loop, one compilation per value).

Resuming. With ``out``, every finished chunk is saved (``<out>/<name>-sweep-chunks/``, atomically, with
a fingerprint of the sweep); a rerun of the same sweep skips them, so a killed sweep loses at most
the chunk in flight and the final table is the same as an uninterrupted run's. A folder holding a
different sweep is refused (``ValueError``), never overwritten. Once the results are written the
chunk folder is removed (``keep_state=True`` keeps it). A finished sweep is recognised by the
fingerprint its results.json records (the config, the points and the trials, not the chunk size):
with ``overwrite=False`` (the command line's default) a rerun of it computes nothing and says where
its results are (``"done": True`` in the returned dict); a sweep of other settings goes to
``<name>-sweep-2``, ...

Across hosts. Start one process per host with ``jax.distributed.initialize(...)`` before calling
``run`` (the CLI's ``--coordinator``, ``--num-processes``, ``--process-id``): the mesh then spans
every device of every process, each process feeds its devices' slices of each chunk and gathers the
results (``multihost_utils.process_allgather``); process 0 writes the files, on storage that all
processes see.

Random designs (``scipy.stats.qmc``, seeded by the config's seed): the continuous parameters
({low, high}) are the columns of one d-dimensional design in the unit cube, scaled to their
ranges: a scrambled Sobol sequence ("sobol", the default; balanced when n_points is a power of
two), a Latin hypercube ("lhs": every parameter's range cut into n_points strata, one point in
each) or independent uniform draws ("uniform"); parameters given by ``values`` are drawn
uniformly among their values.

Outputs (``<out>/<name>-sweep/``, schema ``jaxtele.engine.results.sweep/2``): results.json (the points, per-point
mean and 95 % CI of every metric (``jaxtele.engine.results.summarize``; bootstrap intervals by the percentile
method with 1,000 resamples), the best point), points.csv (one row per point, ``point`` its index),
trials.csv (one row per trial evaluation: ``point, trial``, the same ``point`` as points.csv) and
heatmaps (``heatmap_<metric>.png``: the metric over the first two swept parameters, other swept
parameters at their best values; a line plot for one parameter).
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.typing import ArrayLike
from scipy.stats import qmc

from jaxtele.core import _validate
from jaxtele.engine import config, pipeline, report, results
from jaxtele.recipes import builders
from jaxtele.sim import operators as ops
from jaxtele.sim import trial

__all__ = [
    "space",
    "points",
    "design",
    "DESIGNS",
    "run",
    "evaluate_points",
    "mesh",
    "evaluate_sharded",
    "summary_table",
    "save_chunk",
    "load_chunk",
    "finished",
]


# ----------------------------------------------------------------------------- the design


def space(cfg: config.Config, params: dict | None = None) -> dict:
    """Validated parameter specs {name: spec} of ``[sweep.params]`` (or ``params``): each spec
    {"values": [...]} or {"low", "high"[, "n"]} (floats)."""
    params = cfg.sweep.params if params is None else params
    known = pipeline.parameters(cfg)
    cats = pipeline.categorical(cfg)
    if not params:
        raise ValueError(
            '[sweep] params: expected at least one parameter, e.g. "arbiter.alpha" = {low = 0.0, high = 1.0, n = 11}'
        )
    mode = cfg.sweep.mode
    out = {}
    for name, spec in params.items():
        where = f"[sweep.params] {name}"
        if name not in known and name not in pipeline.STATIC:
            raise ValueError(f"{where}: unknown parameter (known: {', '.join(list(known) + list(pipeline.STATIC))})")
        if not isinstance(spec, Mapping):
            raise ValueError(f"{where}: expected a table {{low, high, n}} or {{values = [...]}}, got {spec!r}")
        extra = set(spec) - {"low", "high", "n", "values"}
        if extra:
            raise ValueError(f"{where}: unknown key(s) {sorted(extra)} (expected low, high, n or values)")
        if "values" in spec:
            vals = spec["values"]
            if not isinstance(vals, (list, tuple)) or not vals:
                raise ValueError(f"{where} values: expected a non-empty list")
            if name in pipeline.STATIC or name in cats:
                choices = trial.PHYSICS if name in pipeline.STATIC else cats[name]
                if not all(isinstance(v, str) and v in choices for v in vals):
                    raise ValueError(f"{where} values: expected names among {tuple(choices)}, got {list(vals)}")
            elif not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in vals):
                raise ValueError(f"{where} values: expected finite numbers")
            out[name] = {"values": list(vals)}
            continue
        if name in pipeline.STATIC or name in cats:
            raise ValueError(f"{where}: a static or categorical parameter takes {{values = [...]}}")
        for k in ("low", "high"):
            if (
                k not in spec
                or isinstance(spec[k], bool)
                or not isinstance(spec[k], (int, float))
                or not np.isfinite(spec[k])
            ):
                raise ValueError(f"{where} {k}: expected a finite number")
        if not spec["low"] <= spec["high"]:
            raise ValueError(f"{where}: expected low <= high, got {spec['low']} > {spec['high']}")
        s = {"low": float(spec["low"]), "high": float(spec["high"])}
        if mode == "grid":
            n = spec.get("n")
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ValueError(f"{where} n: expected an int >= 1 (grid mode), got {n!r}")
            s["n"] = n
        out[name] = s
    return out


DESIGNS = ("sobol", "lhs", "uniform")


def design(kind: str, n: int, d: int, seed: int) -> np.ndarray:
    """(n, d) points in the unit cube [0, 1)^d: a scrambled Sobol sequence (``qmc.Sobol``), a Latin
    hypercube (``qmc.LatinHypercube``) or uniform draws, seeded by ``seed``."""
    if kind not in DESIGNS:
        raise ValueError(f"kind: expected one of {DESIGNS}, got {kind!r}")
    n, d = _validate.positive_int("n", n), _validate.positive_int("d", d)
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        return rng.uniform(size=(n, d))
    if kind == "lhs":
        return qmc.LatinHypercube(d, rng=rng).random(n)
    sobol = qmc.Sobol(d, scramble=True, rng=rng)
    m = int(np.ceil(np.log2(n)))
    # the first n points of a balanced 2^m sequence (all of it when n is a power of two)
    return sobol.random_base2(m)[:n]


def points(cfg: config.Config, spec: dict | None = None) -> dict:
    """{name: list of P values}: the grid's product (first parameter slowest) or ``n_points``
    points of the ``[sweep] design`` (see the module docstring; seeded by the config's seed;
    explicit values drawn uniformly among them)."""
    spec = space(cfg) if spec is None else spec
    if cfg.sweep.mode == "grid":
        axes = [
            s["values"] if "values" in s else np.linspace(s["low"], s["high"], s["n"]).tolist() for s in spec.values()
        ]
        prod = list(itertools.product(*axes))
        return {name: [p[i] for p in prod] for i, name in enumerate(spec)}
    n = cfg.sweep.n_points
    kind = getattr(cfg.sweep, "design", "uniform")
    ranged = [name for name, s in spec.items() if "values" not in s]
    rng = np.random.default_rng([cfg.seed, 1])  # the explicit values' draws, apart from the design
    unit = design(kind, n, len(ranged), cfg.seed) if ranged else np.zeros((n, 0))
    out = {}
    for name, s in spec.items():
        if "values" in s:
            out[name] = [s["values"][i] for i in rng.integers(0, len(s["values"]), n)]
        else:
            u = unit[:, ranged.index(name)]
            out[name] = (s["low"] + (s["high"] - s["low"]) * u).tolist()
    return out


# ----------------------------------------------------------------------------- sharded evaluation


def mesh() -> jax.sharding.Mesh:
    """A one-axis mesh ("e", the trial evaluations) over every device of every process."""
    return jax.sharding.Mesh(np.asarray(jax.devices()), ("e",))


def _global(host: np.ndarray, sharding):
    """A global array from the full host copy that every process holds."""
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def _gather(x) -> np.ndarray:
    if jax.process_count() > 1:
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def evaluate_sharded(
    loop: trial.Loop,
    values: dict,
    keys: ArrayLike,
    *,
    path_weight: float = 0.0,
    the_mesh: jax.sharding.Mesh | None = None,
) -> dict:
    """``jaxtele.engine.pipeline.evaluate`` of E evaluations (values {name: (E,)} floats, keys (E, 2)
    uint32) with the evaluations sharded over the mesh (E must be a multiple of its size).
    Returns {metric: (E,) numpy} on every process. On a one-device mesh the arrays are not placed:
    the evaluation is the same program as ``pipeline.evaluate``'s (a placed array is another jit cache
    entry), so a sweep after a run in one process compiles no loop again."""
    the_mesh = mesh() if the_mesh is None else the_mesh
    if the_mesh.size == 1:
        out = trial.evaluate(loop, values, np.asarray(keys), path_weight=float(path_weight))
        return {k: np.asarray(v) for k, v in out.items()}
    sharding = jax.sharding.NamedSharding(the_mesh, jax.sharding.PartitionSpec("e"))
    keys = np.asarray(keys)
    n = keys.shape[0]
    if n % the_mesh.size:
        raise ValueError(f"keys: expected a multiple of the {the_mesh.size} devices, got {n} evaluations")
    full = {k: np.asarray(v) for k, v in trial.full_values(loop, values, n).items()}
    g_values = {k: _global(v, sharding) for k, v in full.items()}
    g_keys = _global(keys, jax.sharding.NamedSharding(the_mesh, jax.sharding.PartitionSpec("e", None)))
    out = trial.evaluate(loop, g_values, g_keys, path_weight=float(path_weight))
    return {k: _gather(v) for k, v in out.items()}


# ----------------------------------------------------------------------------- the run


def _fingerprint(cfg, pts, n_trials, chunk):
    # everything that can change an evaluation (not the names, nor the [tune] table)
    d = cfg.as_dict()
    d["sweep"] = {k: v for k, v in d["sweep"].items() if k != "metric"}  # ranking, not the trials
    return results.fingerprint(
        {
            "config": {k: v for k, v in d.items() if k not in ("name", "description", "tune")},
            "points": pts,
            "n_trials": n_trials,
            "chunk": chunk,
        }
    )


def save_chunk(path: Path, arrays: dict, fingerprint: str) -> None:
    """A finished chunk, atomically, with the SHA-256 of its arrays, the sweep's fingerprint and
    the chunk's file name (which names its group and index)."""
    path = Path(path)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays, checksum=np.array(results.checksum(f"{fingerprint}:{path.name}", arrays)))
    os.replace(tmp, path)


def load_chunk(path: Path, n: int, fingerprint: str) -> dict | None:
    """The arrays of a saved chunk of n evaluations, or None when the file is damaged (unreadable,
    truncated, a wrong length, or a checksum that does not match its arrays, this sweep's
    fingerprint and this file name: a chunk moved to another index or from another sweep)."""
    path = Path(path)
    try:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files if k != "checksum"}
            stored = str(z["checksum"])
    except Exception:  # noqa: BLE001 - any unreadable file is a damaged chunk
        return None
    if (
        not arrays
        or results.checksum(f"{fingerprint}:{path.name}", arrays) != stored
        or any(v.shape[:1] != (n,) for v in arrays.values())
    ):
        return None
    return arrays


def _delay_steps(cfg, pts) -> int:
    """The operator's delay buffer that every point needs (a long delay grows the buffer)."""
    op = config.operator_params(cfg)
    op = op._replace(**{k[9:]: np.asarray(v, float) for k, v in pts.items() if k.startswith("operator.")})
    try:
        return ops.delay_steps(op, trial.ControlParams().dt)
    except ValueError as e:
        raise ValueError(f"[sweep.params]: {e}") from None


def run(
    cfg: config.Config,
    out: str | os.PathLike | None = None,
    *,
    n_trials: int | None = None,
    chunk: int | None = None,
    progress: bool = False,
    print_fn: Callable[[str], Any] | None = None,
    the_mesh: jax.sharding.Mesh | None = None,
    overwrite: bool = True,
    keep_state: bool = False,
) -> dict:
    """Run the config's sweep (see the module docstring). n_trials, chunk: override ``[sweep]``'s.
    Returns the results dict (also written to ``<out>/<name>-sweep/`` when out is given; with
    overwrite=False the same sweep already finished there is not run again (the dict of its
    results.json, ``"done": True``) and another one's folder is kept: the results go to
    ``<name>-sweep-2``, ...). keep_state: keep the chunk folder after success (default: removed)."""
    with builders.progress_to(print_fn):
        return _run(
            cfg,
            out,
            n_trials=n_trials,
            chunk=chunk,
            progress=progress,
            print_fn=print_fn,
            the_mesh=the_mesh,
            overwrite=overwrite,
            keep_state=keep_state,
        )


def evaluate_points(
    cfg: config.Config,
    pts: dict,
    n_trials: int,
    *,
    chunk: int,
    chunks_dir: str | os.PathLike | None = None,
    progress: bool | None = None,
    print_fn: Callable[[str], Any] | None = None,
    the_mesh: jax.sharding.Mesh | None = None,
    check_loops: Callable | None = None,
) -> tuple:
    """Every point of ``pts`` {name: list of P values} on the same n_trials trials (trial i of every
    point is trial i of ``jaxtele run``), as one flat list of P x N evaluations in chunks of ``chunk``
    (rounded up to a multiple of the devices), sharded over the mesh, one loop per combination of
    the static parameters. With ``chunks_dir`` every finished chunk is saved there and a rerun of
    the same points skips it (a folder of other points is refused). Returns (metrics, info):
    metrics a list of P {metric: (N,)}, info {"chunk", "devices", "run", "resumed", "damaged",
    "loops"} (loops {static values: pipeline}). ``check_loops(loops)``, when given, runs after the
    loops are built and before any trial (e.g. to refuse an unknown metric). ``cfg`` has its
    physics resolved (``resolve_physics``)."""
    say = print_fn or (lambda *a: None)
    P = len(next(iter(pts.values())))
    N = int(n_trials)
    if N < 1:
        raise ValueError(f"n_trials: expected >= 1, got {N}")
    delay = _delay_steps(cfg, pts)
    the_mesh = mesh() if the_mesh is None else the_mesh
    D = the_mesh.size
    C_ = int(chunk)
    if C_ < 1:
        raise ValueError(f"chunk: expected >= 1, got {C_}")
    C_ = -(-min(C_, P * N) // D) * D  # a multiple of the devices
    static_names = [n for n in pts if n in pipeline.STATIC]
    traced = [n for n in pts if n not in pipeline.STATIC]
    cats = pipeline.categorical(cfg)
    values = pipeline.encode(cats, {n: np.asarray(pts[n]) for n in traced})
    values = {n: np.asarray(v, dtype=np.float64) for n, v in values.items()}
    # everything that can be checked is checked before the first fit or trial, and before the
    # chunk folder is claimed (a refused request leaves nothing behind: see check_loops below)
    try:
        pipeline.check_values(cfg, values, max_delay_steps=delay)
    except ValueError as e:
        raise ValueError(f"[sweep.params]: {e}") from None

    # groups of points that share the static parameters: one loop (one compilation) each
    groups: dict = {}
    for p in range(P):
        groups.setdefault(tuple(pts[n][p] for n in static_names), []).append(p)
    say(
        f"sweep: {P} points x {N} trials = {P * N} trial evaluations in chunks of {C_} on {D} device(s)"
        + (f", {len(groups)} static group(s)" if static_names else "")
    )
    trial_keys = np.asarray(pipeline.trial_keys(cfg, 0, N))
    loops = {sv: pipeline.build(cfg.replace(**dict(zip(static_names, sv))), delay_steps=delay) for sv in groups}
    if check_loops is not None:
        check_loops(loops)
    fp = _fingerprint(cfg, pts, N, C_)
    if chunks_dir is not None:  # claimed only now that every value is checked: a refused sweep leaves nothing
        chunks_dir = Path(os.fspath(chunks_dir))
        results.claim(chunks_dir, fp, "sweep chunks", {"points": P, "n_trials": N, "chunk": C_})

    metrics = [None] * P
    counts = {"run": 0, "resumed": 0, "damaged": 0}
    for gi, (static_vals, members) in enumerate(groups.items()):
        pipe = loops[static_vals]
        members = np.asarray(members)
        point_of = np.repeat(members, N)
        trial_of = np.tile(np.arange(N), members.size)

        def chunk_fn(idx, gi=gi, pipe=pipe, point_of=point_of, trial_of=trial_of):
            path = None if chunks_dir is None else chunks_dir / f"group{gi:03d}-chunk{idx[0] // C_:06d}.npz"
            valid = min(idx.size, point_of.size - idx[0])
            if path is not None and path.exists():
                saved = load_chunk(path, valid, fp)
                if saved is not None:
                    counts["resumed"] += 1
                    return saved
                say(
                    f"sweep: {path} is damaged (unreadable, or its checksum does not match this chunk of this "
                    f"sweep); recomputing it"
                )
                counts["damaged"] += 1
            res = evaluate_sharded(
                pipe,
                {n: v[point_of[idx]] for n, v in values.items()},
                trial_keys[trial_of[idx]],
                path_weight=cfg.sweep.path_weight,
                the_mesh=the_mesh,
            )
            if path is not None and jax.process_index() == 0:
                save_chunk(path, {k: v[:valid] for k, v in res.items()}, fp)
            counts["run"] += 1
            return res

        per_eval = trial.map_chunks(chunk_fn, point_of.size, C_, multiple=D, progress=progress)
        for j, p in enumerate(members):
            metrics[p] = {k: v[j * N : (j + 1) * N] for k, v in per_eval.items()}
    return metrics, {"chunk": C_, "devices": D, **counts, "loops": loops}


def finished(folder: str | os.PathLike, fingerprint: str) -> tuple[Path, dict] | None:
    """(folder, results.json document) of the finished run with this recorded ``fingerprint`` in
    ``folder`` or one of its numbered siblings ``folder-2``, ``folder-3``, ... (``R.free_name``'s
    names), else None."""
    folder = Path(os.fspath(folder))
    candidates, i = [folder], 2
    while folder.with_name(f"{folder.name}-{i}").exists():
        candidates.append(folder.with_name(f"{folder.name}-{i}"))
        i += 1
    for f in candidates:
        try:
            if json.loads((f / "results.json").read_text()).get("fingerprint") != fingerprint:
                continue
            return f, results.load(f).doc  # only a match is read whole (and its trials.csv checked)
        except (ValueError, OSError, AttributeError):
            continue
    return None


def _run(cfg, out, *, n_trials, chunk, progress, print_fn, the_mesh, overwrite, keep_state):
    t0 = time.perf_counter()
    cfg = builders.resolve_physics(cfg)
    sw = cfg.sweep
    spec = space(cfg)
    pts = points(cfg, spec)
    P = len(next(iter(pts.values())))
    N = sw.n_trials if n_trials is None else int(n_trials)
    if N < 1:
        raise ValueError(f"n_trials: expected >= 1, got {N}")
    results.check_out(out)
    metric = sw.metric
    cats = pipeline.categorical(cfg)
    folder = chunks_dir = None
    if out is not None:
        folder = Path(os.fspath(out)) / f"{cfg.name}-sweep"
        chunks_dir = Path(os.fspath(out)) / f"{cfg.name}-sweep-chunks"  # outside the atomically replaced folder

    result_fp = _fingerprint(cfg, pts, N, None)
    if folder is not None and not overwrite:
        done = finished(folder, result_fp)
        if done is not None:
            (print_fn or (lambda *a: None))(
                f"sweep {cfg.name}: done already (the same config, points and trials); "
                f"results: {done[0]} (--overwrite runs it again)"
            )
            return {**done[1], "done": True, "out": str(done[0])}

    def check_metric(loops):
        names = pipeline.metric_names(next(iter(loops.values())))
        if metric not in names:
            raise ValueError(f"[sweep] metric: {metric!r} is not a metric (known: {', '.join(names)})")

    metrics, info = evaluate_points(
        cfg,
        pts,
        N,
        chunk=sw.chunk if chunk is None else chunk,
        chunks_dir=chunks_dir,
        progress=f"sweep {cfg.name}" if progress else None,
        print_fn=print_fn,
        the_mesh=the_mesh,
        check_loops=check_metric,
    )
    loops = info["loops"]
    C_, D = info["chunk"], info["devices"]
    trial_keys = np.asarray(pipeline.trial_keys(cfg, 0, N))

    summaries = results.summarize_many(metrics, n_resamples=1000)
    score = np.array([s[metric]["mean"] for s in summaries])
    best = int(np.argmax(score)) if _higher_is_better(metric) else int(np.argmin(score))
    res = {
        "name": cfg.name,
        "experiment": cfg.experiment,
        "kind": "sweep",
        "config": cfg.as_dict(),
        "params": spec,
        "points": pts,
        "n_points": P,
        "n_trials": N,
        "chunk": C_,
        "devices": D,
        "processes": jax.process_count(),
        "evaluations": P * N,
        "chunks_run": info["run"],
        "chunks_resumed": info["resumed"],
        "chunks_damaged": info["damaged"],
        "metric": metric,
        "best": {"index": best, **{n: pts[n][best] for n in spec}, "stats": summaries[best][metric]},
        "summaries": summaries,
        "intervals": results.intervals({0: metrics[0]}, bootstrap_method="percentile"),
        "versions": results.versions(),
        "device": results.device_info(),
        "created": results.now(),
        "provenance": results.provenance(),
        "fingerprint": result_fp,
    }
    res["wall_seconds"] = time.perf_counter() - t0
    res["evaluations_per_second"] = P * N / res["wall_seconds"]
    res["table"] = summary_table(res)
    if folder is not None and jax.process_index() == 0:
        goals = pipeline.trial_goals(next(iter(loops.values())), trial_keys)  # the same trials at every point
        trials = {p: {"goal": goals, **metrics[p]} for p in range(P)}
        figures = report.sweep_heatmaps(res, metrics, pipeline.STATIC + tuple(cats))
        final = results.write_run(
            out, f"{cfg.name}-sweep", res, trials, figures, kind="sweep", key="point", overwrite=overwrite
        )
        _write_points_csv(final / "points.csv", res)
        res["out"] = str(final)
        if not keep_state:  # the results hold everything the chunks did
            shutil.rmtree(chunks_dir, ignore_errors=True)
    return res


def _higher_is_better(metric: str) -> bool:
    return metric.startswith(("success", "final_correct", "frac_correct", "reached_", "soft_success"))


def summary_table(res: dict, top: int = 10) -> str:
    """Markdown: the ``top`` best points, mean [95% CI] of the sweep's metric, success, completion."""
    spec, pts, metric = res["params"], res["points"], res["metric"]
    score = np.array([s[metric]["mean"] for s in res["summaries"]])
    order = np.argsort(score)
    if _higher_is_better(metric):
        order = order[::-1]
    cols = [metric] + [c for c in ("success", "completion_time") if c != metric]
    lines = [
        "| rank | " + " | ".join(spec) + " | " + " | ".join(cols) + " |",
        "| ---: |" + " ---: |" * (len(spec) + len(cols)),
    ]
    for r, p in enumerate(order[:top]):
        cells = [f"{pts[n][p]:.4g}" if not isinstance(pts[n][p], str) else pts[n][p] for n in spec]
        cells += [report.format_stat(res["summaries"][p][c]) for c in cols]
        lines.append(f"| {r + 1} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _write_points_csv(path, res):
    spec = list(res["params"])
    metrics = sorted(res["summaries"][0])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point"] + spec + [f"{m}_{s}" for m in metrics for s in ("mean", "ci_low", "ci_high")])
        for p, s in enumerate(res["summaries"]):
            w.writerow(
                [p]
                + [res["points"][n][p] for n in spec]
                + [f"{s[m][k]:.9g}" for m in metrics for k in ("mean", "ci_low", "ci_high")]
            )
