"""Variance-based global sensitivity: which inputs decide an output, alone and with the others.

For an output y = f(x) of d independent inputs, each uniform over its range, the first-order Sobol
index of input i is S_i = Var(E[y | x_i]) / Var(y) (the share of the variance that x_i explains
alone) and the total index is S_Ti = E[Var(y | x_~i)] / Var(y) (its share with every interaction
it takes part in). An input whose total index is near 0 does not matter over its range, whatever
the others do; S_Ti - S_i is what it does only through interactions.

The estimators are scipy's (``scipy.stats.sobol_indices``: Saltelli 2010 for the first-order and
Jansen 1999 for the total indices) on a Saltelli design: two independent matrices A and B of n
points of a scrambled Sobol sequence (``scipy.stats.qmc.Sobol`` over 2d dimensions, split in two)
and, for every input i, the matrix AB_i (A with its column i from B): n (d + 2) evaluations in
all. Their intervals are scipy's bootstrap (``scipy.stats.bootstrap``) over the n rows, percentile
intervals.

The design and the estimate are separate steps (``design``, ``indices``), so that the n (d + 2)
evaluations can run anywhere in between: ``sobol_indices(fn, bounds, n, key)`` calls a vectorised
function on all of them at once; the experiment-level entry ``run(cfg, ...)`` (``jaxtele
sensitivity``) runs them as the points of one sweep (``jaxtele.studies.sweep.evaluate_points``): every
point on the same trials (paired), chunked, sharded over the devices and resumable. Its output at a
point is the mean of a metric over the trials or, with a ``baseline`` (e.g. direct control,
``{"arbiter.alpha": 0.0}``), the mean paired difference metric(point) - metric(point with the
baseline's values) over the same trials: the gain of the assisted setting, as a function of the
values that are ours.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.typing import ArrayLike
from scipy import stats
from scipy.stats import qmc

from jaxtele.core import _validate
from jaxtele.engine import config, pipeline, registry, report, results
from jaxtele.recipes import builders
from jaxtele.sim import operators as ops
from jaxtele.studies import sweep

__all__ = ["SobolIndices", "design", "indices", "sobol_indices", "seed_of", "our_values", "run", "table", "summary"]


class SobolIndices(NamedTuple):
    """first (d,), total (d,): the first-order and total indices; first_interval (d, 2),
    total_interval (d, 2): their bootstrap intervals (low, high) at ``confidence_level``;
    n: the rows of the design (n (d + 2) evaluations)."""

    first: np.ndarray
    total: np.ndarray
    first_interval: np.ndarray
    total_interval: np.ndarray
    n: int
    confidence_level: float


def seed_of(key: jax.Array) -> np.random.Generator:
    """A NumPy generator seeded by a JAX PRNG key (typed or raw uint32): same key, same design."""
    if isinstance(key, (int, np.integer)):
        raise ValueError(f"key: expected a JAX PRNG key (jax.random.key or PRNGKey), got the int {key}")
    try:
        data = jax.random.key_data(key) if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) else key
        data = np.asarray(data)
    except (AttributeError, TypeError):
        raise ValueError(f"key: expected a JAX PRNG key, got {type(key).__name__}") from None
    if data.dtype != np.uint32 or data.size == 0:
        raise ValueError(f"key: expected a JAX PRNG key (uint32 data), got {data.dtype} of shape {data.shape}")
    return np.random.default_rng(data.ravel().tolist())


def _check_bounds(bounds) -> np.ndarray:
    b = _validate.array(
        "bounds", np.asarray(bounds, dtype=float) if not isinstance(bounds, np.ndarray) else bounds, (None, 2)
    )
    b = np.asarray(b, dtype=np.float64)
    if not np.all(b[:, 1] > b[:, 0]):
        bad = int(np.flatnonzero(~(b[:, 1] > b[:, 0]))[0])
        raise ValueError(f"bounds: expected low < high in every row, got row {bad} = {b[bad].tolist()}")
    return b


def _check_n(n) -> int:
    n = _validate.positive_int("n", n, minimum=2)
    if n & (n - 1):
        raise ValueError(f"n: expected a power of 2 (a balanced Sobol sequence), got {n}")
    return n


def design(bounds: ArrayLike, n: int, key: jax.Array) -> np.ndarray:
    """The Saltelli design: points (n (d + 2), d) in float64, in the order A (n rows), B (n rows),
    AB_0, ..., AB_{d-1} (n rows each; AB_i is A with column i from B), each column scaled from the
    unit interval to its row of bounds (d, 2) = (low, high). n: a power of 2; key: a JAX PRNG key."""
    b = _check_bounds(bounds)
    n = _check_n(n)
    d = b.shape[0]
    unit = qmc.Sobol(d=2 * d, scramble=True, seed=seed_of(key)).random(n)
    A, B = unit[:, :d], unit[:, d:]
    AB = np.repeat(A[None], d, axis=0)
    AB[np.arange(d), :, np.arange(d)] = B.T
    unit_points = np.concatenate([A, B, AB.reshape(d * n, d)])
    return b[:, 0] + unit_points * (b[:, 1] - b[:, 0])


def indices(
    values: ArrayLike,
    d: int,
    n: int,
    key: jax.Array | None = None,
    *,
    confidence_level: float = 0.95,
    n_resamples: int = 999,
) -> SobolIndices:
    """The indices of outputs values (n (d + 2),) at the points of ``design(bounds, n, key)``, in its
    order; intervals by scipy's bootstrap over the n rows (key seeds it: same key, same intervals)."""
    d = _validate.positive_int("d", d)
    n = _check_n(n)
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (n * (d + 2),):
        raise ValueError(f"values: expected shape ({n * (d + 2)},) = n (d + 2) for n = {n}, d = {d}, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"values: expected finite outputs, got {int(np.sum(~np.isfinite(v)))} non-finite")
    if np.var(v[: 2 * n]) == 0.0:
        raise ValueError("values: the output does not vary over the design (zero variance): no index is defined")
    level = _validate.positive_float("confidence_level", confidence_level)
    if level >= 1.0:
        raise ValueError(f"confidence_level: expected a value in (0, 1), got {confidence_level}")
    n_resamples = _validate.positive_int("n_resamples", n_resamples)
    f_A, f_B, f_AB = v[:n][None], v[n : 2 * n][None], v[2 * n :].reshape(d, 1, n)

    def estimate(rows):
        r = stats.sobol_indices(func={"f_A": f_A[:, rows], "f_B": f_B[:, rows], "f_AB": f_AB[..., rows]}, n=n)
        return np.concatenate([np.atleast_1d(r.first_order).ravel(), np.atleast_1d(r.total_order).ravel()])

    point = estimate(np.arange(n))
    # scipy's bootstrap over the n rows with a generator of the key, so that the intervals are a
    # pure function of it; percentile intervals (as jaxtele.engine.results.summarize): BCa's jackknife
    # would need n - 1 rows, which the estimator refuses (a Sobol design has a power of 2)
    boot = stats.bootstrap(
        (np.arange(n),),
        estimate,
        vectorized=False,
        method="percentile",
        n_resamples=n_resamples,
        confidence_level=level,
        rng=np.random.default_rng() if key is None else seed_of(key),
    )
    low, high = np.asarray(boot.confidence_interval.low), np.asarray(boot.confidence_interval.high)
    interval = np.stack([low, high], axis=-1)
    return SobolIndices(point[:d], point[d:], interval[:d], interval[d:], n, level)


def sobol_indices(
    fn: Callable,
    bounds: ArrayLike,
    n: int,
    key: jax.Array,
    *,
    confidence_level: float = 0.95,
    n_resamples: int = 999,
    names: tuple | None = None,
) -> SobolIndices:
    """First-order and total Sobol indices of a vectorised function with their bootstrap intervals.

    fn: points (m, d) -> values (m,) (NumPy or JAX; called once, on all m = n (d + 2) points);
    bounds: (d, 2), each input uniform over (low, high); n: a power of 2, the rows of the design
    (the estimate's error falls as 1/sqrt(n)); key: a JAX PRNG key (same key, same design and
    intervals). Returns ``SobolIndices`` (first, total (d,), their intervals (d, 2)).
    """
    if not callable(fn):
        raise ValueError(f"fn: expected a function points (m, d) -> values (m,), got {type(fn).__name__}")
    b = _check_bounds(bounds)
    if names is not None and len(names) != b.shape[0]:
        raise ValueError(f"names: expected {b.shape[0]} names (one per row of bounds), got {len(names)}")
    k_design, k_boot = jax.random.split(key) if not isinstance(key, (int, np.integer)) else (key, key)
    pts = design(b, n, k_design)
    out = np.asarray(fn(pts), dtype=np.float64)
    if out.shape != (pts.shape[0],):
        raise ValueError(f"fn: expected values of shape ({pts.shape[0]},) for points {pts.shape}, got {out.shape}")
    return indices(out, b.shape[0], n, k_boot, confidence_level=confidence_level, n_resamples=n_resamples)


# ----------------------------------------------------------------------------- an experiment's values


def our_values(cfg: config.Config) -> dict:
    """{parameter: (low, high)}: the config's traced parameters whose values are ours, each with its
    stated range: the operator's (``jaxtele.sim.operators.OUR_VALUE_RANGES``) and the recipe's own
    (``Recipe.our_values``)."""
    known = pipeline.parameters(cfg)
    out = {f"operator.{k}": v for k, v in ops.OUR_VALUE_RANGES.items() if f"operator.{k}" in known}
    out.update({k: tuple(v) for k, v in registry.get(cfg.experiment).our_values.items() if k in known})
    return out


def _check_params(cfg, params) -> dict:
    known, cats = pipeline.parameters(cfg), pipeline.categorical(cfg)
    if params is None:
        params = our_values(cfg)
        if not params:
            raise ValueError(
                f"params: the {cfg.experiment} config has no parameter marked ours with a range; "
                "name them (--param NAME=LO:HI)"
            )
    if not isinstance(params, dict) or not params:
        raise ValueError(f"params: expected {{name: (low, high)}} with at least one parameter, got {params!r}")
    out = {}
    for name, rng in params.items():
        if name not in known or name in cats:
            raise ValueError(
                f"params: {name!r} is not a continuous traced parameter of the {cfg.experiment} "
                f"config (known: {', '.join(n for n in known if n not in cats)})"
            )
        try:
            low, high = (float(x) for x in rng)
        except (TypeError, ValueError):
            raise ValueError(f"params[{name!r}]: expected (low, high), got {rng!r}") from None
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise ValueError(f"params[{name!r}]: expected finite low < high, got ({low}, {high})")
        out[name] = (low, high)
    return out


def _check_baseline(cfg, baseline, params) -> dict:
    if not baseline:
        return {}
    if not isinstance(baseline, dict):
        raise ValueError(f"baseline: expected {{name: value}}, got {baseline!r}")
    known, cats = pipeline.parameters(cfg), pipeline.categorical(cfg)
    for name, v in baseline.items():
        if name not in known:
            raise ValueError(f"baseline: {name!r} is not a traced parameter of the {cfg.experiment} config")
        if name in params:
            raise ValueError(
                f"baseline: {name!r} is also varied (params); a baseline sets what the varied "
                "values are compared against"
            )
        if name in cats and v not in cats[name]:
            raise ValueError(f"baseline[{name!r}]: expected one of {tuple(cats[name])}, got {v!r}")
        if name not in cats and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)):
            raise ValueError(f"baseline[{name!r}]: expected a finite number, got {v!r}")
    return dict(baseline)


def run(
    cfg: config.Config,
    params: dict | None = None,
    *,
    n: int = 16,
    metric: str = "cost",
    baseline: dict | None = None,
    n_trials: int | None = None,
    chunk: int | None = None,
    out: str | os.PathLike | None = None,
    progress: bool = False,
    print_fn: Callable[[str], Any] | None = None,
    the_mesh: jax.sharding.Mesh | None = None,
    overwrite: bool = True,
) -> dict:
    """Sobol indices of an experiment's outcome over the ranges of its values (module docstring).

    params: {name: (low, high)} of continuous traced parameters (default ``our_values(cfg)``); n: a
    power of 2, the design's rows (n (d + 2) points, twice that with a baseline); metric: the trial
    metric whose mean (or paired gain over ``baseline`` {name: value}) is the output; n_trials,
    chunk: default ``[sweep]``'s. The design and the intervals are seeded by the config's seed; the
    trials are those of ``jaxtele run`` (trial i of every point is trial i). With ``out`` the
    chunks are saved (``<out>/<name>-sensitivity-chunks/``, a rerun resumes) and the results written
    to ``<out>/<name>-sensitivity/`` (results.json, trials.csv: every evaluation, sensitivity.png).
    Returns the results dict: first, total (d,), their intervals, the outputs (n (d + 2),).
    """
    t0 = time.perf_counter()
    with builders.progress_to(print_fn):
        cfg = builders.resolve_physics(cfg)
        spec = _check_params(cfg, params)
        base = _check_baseline(cfg, baseline, spec)
        n = _check_n(n)
        N = cfg.sweep.n_trials if n_trials is None else _validate.positive_int("n_trials", n_trials)
        results.check_out(out)
        names = list(spec)
        d = len(names)
        root = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 0x5E7)  # apart from the trial keys
        k_design, k_boot = jax.random.split(root)
        x = design(np.array([spec[k] for k in names]), n, k_design)  # (n (d + 2), d)
        M = x.shape[0]
        cats = pipeline.categorical(cfg)
        start = pipeline.parameters(cfg)
        pts = {k: x[:, j].tolist() for j, k in enumerate(names)}
        for k, v in base.items():  # the setting under study at the first M points, the baseline at the next M
            own = cats[k][int(start[k])] if k in cats else start[k]
            pts[k] = [own] * M + [v] * M
        if base:
            pts.update({k: pts[k] * 2 for k in names})

        def check_metric(loops):
            known = pipeline.metric_names(next(iter(loops.values())))
            if metric not in known:
                raise ValueError(f"metric: {metric!r} is not a metric (known: {', '.join(known)})")

        chunks_dir = None if out is None else Path(os.fspath(out)) / f"{cfg.name}-sensitivity-chunks"
        metrics, info = sweep.evaluate_points(
            cfg,
            pts,
            N,
            chunk=cfg.sweep.chunk if chunk is None else chunk,
            chunks_dir=chunks_dir,
            progress=f"sensitivity {cfg.name}" if progress else None,
            print_fn=print_fn,
            the_mesh=the_mesh,
            check_loops=check_metric,
        )
        per_trial = np.stack([np.asarray(m[metric], np.float64) for m in metrics])  # (M or 2M, N)
        if base:
            per_trial = per_trial[:M] - per_trial[M:]
        outputs = per_trial.mean(axis=1)
        if np.var(outputs[: 2 * n]) == 0.0:
            raise ValueError(
                f"metric: {metric!r} does not vary over the ranges of {', '.join(names)} "
                "(zero variance): no index is defined; widen the ranges or choose another metric"
            )
        idx = indices(outputs, d, n, k_boot)
        wall = time.perf_counter() - t0
        res = {
            "name": cfg.name,
            "experiment": cfg.experiment,
            "kind": "sensitivity",
            "config": cfg.as_dict(),
            "params": {k: list(spec[k]) for k in names},
            "metric": metric,
            "baseline": base,
            "output": (
                f"mean paired difference of {metric} (the config's setting - the baseline's) over the same {N} trials"
            )
            if base
            else f"mean {metric} over {N} trials",
            "n": n,
            "n_trials": N,
            "n_points": len(metrics),
            "evaluations": len(metrics) * N,
            "first": idx.first.tolist(),
            "total": idx.total.tolist(),
            "first_interval": idx.first_interval.tolist(),
            "total_interval": idx.total_interval.tolist(),
            "confidence_level": idx.confidence_level,
            "outputs": outputs.tolist(),
            "output_mean": float(outputs[: 2 * n].mean()),
            "output_std": float(outputs[: 2 * n].std()),
            "points": pts,
            "chunk": info["chunk"],
            "devices": info["devices"],
            "chunks_run": info["run"],
            "chunks_resumed": info["resumed"],
            "wall_seconds": wall,
            "evaluations_per_second": len(metrics) * N / wall,
            "versions": results.versions(),
            "device": results.device_info(),
            "created": results.now(),
            "provenance": results.provenance(),
        }
        res["table"] = table(res)
        if out is not None and jax.process_index() == 0:
            trials = {p: metrics[p] for p in range(len(metrics))}
            figures = {"sensitivity.png": lambda path: report.sensitivity_bars(res, path)}
            final = results.write_run(
                out,
                f"{cfg.name}-sensitivity",
                res,
                trials,
                figures,
                kind="sensitivity",
                key="point",
                overwrite=overwrite,
            )
            res["out"] = str(final)
    return res


SUMMARY_KEYS = (
    "name",
    "experiment",
    "kind",
    "params",
    "metric",
    "baseline",
    "output",
    "n",
    "n_trials",
    "n_points",
    "evaluations",
    "first",
    "total",
    "first_interval",
    "total_interval",
    "confidence_level",
    "output_mean",
    "output_std",
    "wall_seconds",
    "evaluations_per_second",
    "versions",
    "device",
    "created",
    "provenance",
)


def summary(res: dict) -> dict:
    """The results of ``run`` without the per-point arrays (outputs, points), with the sign of the
    output over the whole design: its smallest and largest value and, with a baseline, the share of
    the points where the config's setting beats it (a negative paired difference of a cost), over
    all points and, per parameter, over the independent rows A and B (2n points) whose value lies in
    the lower and in the upper half of its range (``share_pays_by_half``: which values move the sign)."""
    out = {k: res[k] for k in SUMMARY_KEYS if k in res}
    v = np.asarray(res["outputs"], np.float64)
    out.update(outputs_min=float(v.min()), outputs_max=float(v.max()))
    if res.get("baseline"):
        out["share_of_points_where_assistance_pays"] = float(np.mean(v < 0.0))
        rows = 2 * int(res["n"])
        pays = v[:rows] < 0.0
        halves = {}
        for name, (low, high) in res["params"].items():
            upper = np.asarray(res["points"][name][:rows], np.float64) >= 0.5 * (low + high)
            halves[name] = [
                float(pays[~upper].mean()) if (~upper).any() else float("nan"),
                float(pays[upper].mean()) if upper.any() else float("nan"),
            ]
        out["share_pays_by_half"] = halves
    return out


def table(res: dict) -> str:
    """Markdown: per parameter its range, first-order and total index with their intervals, most
    total influence first."""
    names = list(res["params"])
    order = np.argsort(res["total"])[::-1]
    pct = int(round(100 * res["confidence_level"]))
    lines = [
        f"| parameter | range | first-order S [{pct} % interval] | total S_T [{pct} % interval] |",
        "| --- | --- | ---: | ---: |",
    ]
    for i in order:
        lo, hi = res["params"][names[i]]
        f, t = res["first"][i], res["total"][i]
        (fl, fh), (tl, th) = res["first_interval"][i], res["total_interval"][i]
        lines.append(
            f"| {names[i]} | {lo:.4g} to {hi:.4g} | {f:.2f} [{fl:.2f}, {fh:.2f}] | {t:.2f} [{tl:.2f}, {th:.2f}] |"
        )
    return "\n".join(lines)
