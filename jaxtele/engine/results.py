"""Results of runs, sweeps and tuning: statistics with confidence intervals, provenance, atomic
writing to disk and reading back (``load``).

A run writes the folder ``<out>/<name>/`` with

``results.json`` (schema ``jaxtele.engine.results.run/2``; sweeps ``jaxtele.engine.results.sweep/2``, tuning
``jaxtele.engine.results.tune/2``: ``SCHEMAS``)::

    {
      "schema": str,                  # SCHEMAS[kind]
      "kind": "run" | "sweep" | "tune",
      "name": str,                    # the config's name (the folder's name)
      "experiment": str,              # "reach" | "peg_in_hole" | "pointing"
      "config": {...},                # the effective config: the file, then --set / --trials / --seed /
                                      # --physics overrides, defaults filled in (n_trials: the actual)
      "seed": int, "n_trials": int,   # the trials actually run (per group)
      "versions": {package: version}, # jaxtele, jax, jaxlib, mujoco, mujoco-mjx, numpy, scipy, optax,
                                      # orbax-checkpoint, chex, matplotlib, python (``versions``)
      "device": {"platform": str, "kind": str, "count": int},
      "provenance": {"argv": [str], "cwd": str, "git": {"commit", "dirty"} | None, "host": str,
                     "created": str},
      "shipped_config": {"name": str, "overrides": {key: value}} | None,
                                      # the shipped config the effective one departs from (the one
                                      # of its experiment) and every key where it does (``table.key``
                                      # or a top-level key): ``config_changes`` compares a results
                                      # file with the shipped config of now
      "created": str,                 # ISO 8601 UTC
      "wall_seconds": float,
      "metrics": {group: {metric: STAT}},   # group: a method / alpha / case, e.g. "assisted"
      "intervals": {metric: METHOD},  # how each metric's interval was made (``interval_method``)
      "tests": [TEST, ...],           # paired comparisons (pointing: Table I), may be empty
      "curves": {name: {...}},        # figure data (e.g. accuracy against fraction observed)
      "figures": [file names], "trials_csv": "trials.csv", "join_key": "group" | "point",
      "trials_rows": int,             # the data rows of trials.csv (``load`` checks them)
      "artefacts": [names],           # e.g. "model" (orbax checkpoint), "demos.npz" (jaxtele.demos/1)
      "physics": "mjx" | "kinematic",
      "model": {...},                 # a summary of the fitted model (sizes, demonstrations, seconds)
      "table": str,                   # the metrics as a markdown table (mean [95% CI])
      "table_i": str                  # pointing only: Table I (paired differences and p-values)
    }
    STAT = {"kind": "mean", "mean", "std", "n", "ci_low", "ci_high", "level"}   # t or bootstrap
         | {"kind": "proportion", "mean", "n", "successes", "ci_low", "ci_high", "level"}  # Wilson
         | {"kind": "variance", "mean", "n"}            # peg-in-hole: insertion_variance
    METHOD = "wilson" | "t" | "bootstrap-bca" | "bootstrap-percentile"
    TEST = {"name", "metric", "a", "b", "n", "mean_diff", "std_diff", "ci_low", "ci_high",
            "t", "p", "alternative"}     # paired t-test of d = a - b; "greater": H1 mean(d) > 0,
                                         # i.e. b improves on a (shorter time / path)

``trials.csv``: one row per trial and group, the columns ``group, trial`` (a sweep: ``point,
trial``, the point as in ``points.csv``; ``join_key`` in results.json names it), the trial's
conditions where the recipe records them (``goal``: the goal index the operator is told,
``goal_final``: the one intended at the end, ``mind_change``), then the per-trial metrics
(``jaxtele.sim.metrics``); the same trial index in two groups is the same randomized trial.

PNG figures (matplotlib; ``jaxtele.engine.report.pyplot`` leaves the user's backend alone): those the
caller draws and those of the registered writers (``add_writer``: a returned name ending in .png is
listed under ``figures``, any other under ``artefacts``), e.g. a run's ``headline.png``
(``jaxtele.engine.report.headline_writer``).

Statistics. ``mean_ci``: the Student-t interval (``scipy.stats.ttest_1samp(x).confidence_interval``);
``wilson_ci``: a proportion's Wilson score interval (``scipy.stats.binomtest(k, n).proportion_ci(
method="wilson")``); ``bootstrap_ci``: ``scipy.stats.bootstrap`` of the mean (BCa, percentile where
BCa is undefined), for metrics that are bounded or skewed (a mass at zero: time assisted toward a
wrong goal, time to a correct prediction, hold breaks, mean alpha), whose t-interval can leave the metric's range (e.g. below 0);
a bootstrap interval of the mean lies within [min x, max x], so within any range the metric has.
``interval_method(name, x)`` is the per-metric choice (``BOOTSTRAP_METRICS``), ``summarize`` applies
it to every metric, ``paired_ttest`` is ``scipy.stats.ttest_rel`` with a one-sided alternative.

Atomicity and keeping earlier runs: ``write_run`` writes everything into a temporary folder next
to the target and renames it into place only when everything was written; a run that fails leaves
the previous result as it was (a stale temporary folder of a killed run starts with ``.tmp-``).
With ``overwrite=False`` an existing folder is kept and the run goes to ``<name>-2``, ``-3``, ...
(``free_name``); the command line never replaces a run unless ``--overwrite``.

Reproducibility: a results document records the commit (``provenance.git``), the effective config
and how it departs from the shipped one (``shipped_config``). ``config_changes(doc)`` lists the
keys whose value the shipped config of now would give differently (the shipped config changed
since the results were made: the numbers are stale); ``check_reproducible(path)`` does it for a
results file or for every results file a markdown page quotes (``jaxtele reproduce --check``).

Reading back: ``load(path) -> Results`` (the document, the trials table, a sweep's points table:
pandas DataFrames when pandas is installed, else {column: NumPy array}).
"""

from __future__ import annotations

import csv
import datetime
import getpass
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.typing import ArrayLike
from scipy import stats

import jaxtele
from jaxtele.engine import schema, shipped

try:
    import pandas as pd  # optional: load() returns DataFrames where pandas is installed
except ImportError:
    pd = None

__all__ = [
    "SCHEMA",
    "SCHEMAS",
    "mean_ci",
    "wilson_ci",
    "bootstrap_ci",
    "interval_method",
    "BOOTSTRAP_METRICS",
    "summarize",
    "summarize_many",
    "intervals",
    "paired_ttest",
    "versions",
    "device_info",
    "provenance",
    "git_info",
    "write_run",
    "free_name",
    "add_writer",
    "load",
    "Results",
    "to_json",
    "fingerprint",
    "claim",
    "check_out",
    "checksum",
    "CONDITION_COLUMNS",
    "config_base",
    "config_changes",
    "check_reproducible",
    "flat_config",
]

SCHEMAS = {
    "run": "jaxtele.engine.results.run/2",
    "sweep": "jaxtele.engine.results.sweep/2",
    "tune": "jaxtele.engine.results.tune/2",
    "sensitivity": "jaxtele.engine.results.sensitivity/1",
}
SCHEMA = SCHEMAS["run"]

BOOTSTRAP_METRICS = (
    "time_wrong_assist",
    "time_assisted",
    "time_first_correct",
    "time_stable_correct",
    "hold_breaks",
    "mean_alpha",
    "frac_correct",
    "correction_effort",
)
"""Metrics with a bootstrap interval: bounded ([0, 1]: mean_alpha, frac_correct) or non-negative with a
mass at zero (seconds of wrong / any assistance, the time to a correct prediction, which is 0 when the
first prediction is right, hold breaks, correction effort), where the t-interval of a small or
zero-inflated sample leaves the range."""

CONDITION_COLUMNS = ("goal", "goal_final", "mind_change")
"""The trial-condition columns of trials.csv (first after the join key and the trial index)."""

N_RESAMPLES = 2000


def _finite(name, x) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64).ravel()
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise ValueError(
            f"{name}: expected a non-empty finite array, got {x.size} values"
            + ("" if x.size == 0 else f", {int(np.sum(~np.isfinite(x)))} not finite")
        )
    return x


def _check_level(level):
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0 < level < 1:
        raise ValueError(f"level: expected a number in (0, 1), got {level!r}")
    return float(level)


def mean_ci(x: ArrayLike, level: float = 0.95) -> dict:
    """Mean of x (N,) with the Student-t confidence interval mean +- t_{(1+level)/2, N-1} s / sqrt(N)
    (``scipy.stats.ttest_1samp(x, 0).confidence_interval(level)``). N = 1 or zero spread: the
    interval is the point. Non-finite entries are an error."""
    x = _finite("x", x)
    level = _check_level(level)
    n, mean = x.size, float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    lo = hi = mean
    if n > 1 and std > 0:
        ci = stats.ttest_1samp(x, 0.0).confidence_interval(level)
        lo, hi = float(ci.low), float(ci.high)
    return {"kind": "mean", "mean": mean, "std": std, "n": n, "ci_low": lo, "ci_high": hi, "level": level}


def wilson_ci(successes: int, n: int, level: float = 0.95) -> dict:
    """Proportion successes / n with the Wilson score interval
    (``scipy.stats.binomtest(successes, n).proportion_ci(level, method="wilson")``)."""
    if isinstance(n, bool) or isinstance(successes, bool) or n <= 0 or not 0 <= successes <= n:
        raise ValueError(f"successes, n: expected 0 <= successes <= n, n > 0, got {successes}, {n}")
    level = _check_level(level)
    ci = stats.binomtest(int(successes), int(n)).proportion_ci(level, method="wilson")
    return {
        "kind": "proportion",
        "mean": successes / n,
        "n": int(n),
        "successes": int(successes),
        "ci_low": max(0.0, float(ci.low)),
        "ci_high": min(1.0, float(ci.high)),
        "level": level,
    }


def bootstrap_ci(
    x: ArrayLike, level: float = 0.95, *, n_resamples: int = N_RESAMPLES, method: str = "BCa", seed: int = 0
) -> dict:
    """Mean of x (N,) with a bootstrap interval (``scipy.stats.bootstrap`` of ``np.mean``, the
    resampling seeded by ``seed``, so a result file is reproducible). method: "BCa" (falls back to
    "percentile" where BCa is undefined: too few distinct values) or "percentile". Constant x or
    N = 1: the point. The interval of a mean of resamples lies in [min x, max x]. Returns STAT
    (kind "mean") with "method": "bootstrap-bca" | "bootstrap-percentile"."""
    x = _finite("x", x)
    level = _check_level(level)
    if method not in ("BCa", "percentile"):
        raise ValueError(f"method: expected 'BCa' or 'percentile', got {method!r}")
    n, mean = x.size, float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    out = {
        "kind": "mean",
        "mean": mean,
        "std": std,
        "n": n,
        "ci_low": mean,
        "ci_high": mean,
        "level": level,
        "method": f"bootstrap-{method.lower()}",
    }
    if n < 2 or np.all(x == x[0]):
        return out
    for m in (method, "percentile") if method == "BCa" else (method,):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # BCa's degenerate-data warning: the fallback handles it
            ci = stats.bootstrap(
                (x,),
                np.mean,
                n_resamples=int(n_resamples),
                confidence_level=level,
                method=m,
                rng=np.random.default_rng(seed),
                vectorized=True,
            ).confidence_interval
        if np.isfinite(ci.low) and np.isfinite(ci.high):
            lo, hi = float(ci.low), float(ci.high)
            # the interval is built from resampled means, which lie in [min x, max x]; clip float noise
            out.update(
                ci_low=max(min(lo, mean), float(x.min())),
                ci_high=min(max(hi, mean), float(x.max())),
                method=f"bootstrap-{m.lower()}",
            )
            return out
    return out


def interval_method(name: str, x: ArrayLike) -> str:
    """The interval of a metric: "wilson" for booleans, "bootstrap" for ``BOOTSTRAP_METRICS``,
    else "t"."""
    if np.asarray(x).dtype == bool:
        return "wilson"
    return "bootstrap" if name in BOOTSTRAP_METRICS else "t"


def summarize(
    metrics: dict, level: float = 0.95, *, n_resamples: int = N_RESAMPLES, bootstrap_method: str = "BCa"
) -> dict:
    """{name: STAT} for a dict of per-trial arrays (N,), each metric with its interval
    (``interval_method``): booleans as Wilson proportions, ``BOOTSTRAP_METRICS`` with a bootstrap
    interval of the mean, the rest with the t-interval."""
    out = {}
    for k, v in metrics.items():
        v = np.asarray(v)
        how = interval_method(k, v)
        if how == "wilson":
            out[k] = wilson_ci(int(v.sum()), v.size, level)
        elif how == "bootstrap":
            s = bootstrap_ci(v, level, n_resamples=n_resamples, method=bootstrap_method)
            s.pop("method")
            out[k] = s
        else:
            out[k] = mean_ci(v, level)
    return out


def summarize_many(
    metrics_list: Sequence[Mapping[str, ArrayLike]], level: float = 0.95, *, n_resamples: int = 1000
) -> list:
    """``summarize`` of many groups of the same metrics and trial count (a sweep's points), the
    bootstrap intervals of each metric computed for all groups in one vectorised
    ``scipy.stats.bootstrap`` call (percentile method, resampling seeded as ``bootstrap_ci``'s)."""
    metrics_list = list(metrics_list)
    out = [summarize({k: v for k, v in m.items() if interval_method(k, v) != "bootstrap"}, level) for m in metrics_list]
    if not metrics_list:
        return out
    level = _check_level(level)
    for k, v0 in metrics_list[0].items():
        if interval_method(k, v0) != "bootstrap":
            continue
        x = np.stack([_finite(f"{k}[{i}]", m[k]) for i, m in enumerate(metrics_list)])  # (P, N)
        mean = x.mean(axis=1)
        std = x.std(axis=1, ddof=1) if x.shape[1] > 1 else np.zeros(len(x))
        lo, hi = mean.copy(), mean.copy()
        if x.shape[1] > 1:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ci = stats.bootstrap(
                    (x,),
                    np.mean,
                    n_resamples=int(n_resamples),
                    confidence_level=level,
                    method="percentile",
                    axis=-1,
                    rng=np.random.default_rng(0),
                    vectorized=True,
                ).confidence_interval
            ok = np.isfinite(ci.low) & np.isfinite(ci.high) & (std > 0)
            lo = np.where(ok, np.clip(np.minimum(ci.low, mean), x.min(1), None), mean)
            hi = np.where(ok, np.clip(np.maximum(ci.high, mean), None, x.max(1)), mean)
        for i, o in enumerate(out):
            o[k] = {
                "kind": "mean",
                "mean": float(mean[i]),
                "std": float(std[i]),
                "n": int(x.shape[1]),
                "ci_low": float(lo[i]),
                "ci_high": float(hi[i]),
                "level": level,
            }
    keys = list(metrics_list[0])
    return [{k: o[k] for k in keys} for o in out]


def intervals(trials: dict, *, bootstrap_method: str = "BCa") -> dict:
    """{metric: METHOD} of the metrics of trials {group: {metric: (N,)}} (the ``intervals`` of
    results.json)."""
    out = {}
    for group in trials.values():
        for k, v in group.items():
            if k in CONDITION_COLUMNS:
                continue
            how = interval_method(k, v)
            out[k] = f"bootstrap-{bootstrap_method.lower()}" if how == "bootstrap" else how
    return dict(sorted(out.items()))


def paired_ttest(
    a: ArrayLike,
    b: ArrayLike,
    alternative: str = "greater",
    level: float = 0.95,
    *,
    name: str = "",
    metric: str = "",
    labels: Sequence[str] | None = None,
) -> dict:
    """Paired t-test of the differences d = a - b (N,): alternative "greater" tests mean(d) > 0,
    "less" mean(d) < 0, "two-sided". Returns TEST (see the module docstring) with a two-sided
    t-interval of the mean difference. labels: the two groups' names (default: those of a name
    "A -> B", else "a", "b")."""
    if labels is None:
        first, arrow, second = name.partition(" -> ")
        labels = (first, second) if arrow and first and second else ("a", "b")
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    if a.shape != b.shape or a.size < 2:
        raise ValueError(f"a, b: expected two arrays of the same length >= 2, got {a.shape} and {b.shape}")
    d = a - b
    ci = mean_ci(d, level)
    if np.all(d == d[0]):
        # ttest_rel is undefined for zero variance; say so rather than return NaN
        t, p = (math.inf * np.sign(d[0]) if d[0] != 0 else 0.0), (0.0 if d[0] != 0 else 1.0)
        if alternative == "less":
            p = 0.0 if d[0] < 0 else 1.0
        elif alternative == "greater":
            p = 0.0 if d[0] > 0 else 1.0
    else:
        r = stats.ttest_rel(a, b, alternative=alternative)
        t, p = float(r.statistic), float(r.pvalue)
    return {
        "name": name,
        "metric": metric,
        "a": labels[0],
        "b": labels[1],
        "n": int(a.size),
        "mean_diff": ci["mean"],
        "std_diff": ci["std"],
        "ci_low": ci["ci_low"],
        "ci_high": ci["ci_high"],
        "t": float(t),
        "p": float(p),
        "alternative": alternative,
    }


PACKAGES = (
    "jax",
    "jaxlib",
    "mujoco",
    "mujoco-mjx",
    "numpy",
    "scipy",
    "optax",
    "orbax-checkpoint",
    "chex",
    "matplotlib",
)


def versions() -> dict:
    """{package: version} of jaxtele, the packages it runs on (``PACKAGES``; None where one is not
    installed) and python."""
    out = {"jaxtele": jaxtele.__version__}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    out["python"] = platform.python_version()
    return out


def device_info() -> dict:
    devs = jax.devices()
    return {"platform": devs[0].platform, "kind": getattr(devs[0], "device_kind", ""), "count": len(devs)}


def git_info(directory: str | os.PathLike | None = None) -> dict | None:
    """{"commit", "dirty"} of the git checkout holding ``directory`` (default: the jaxtele package),
    or None outside a checkout (an installed package) or without git."""
    directory = os.path.dirname(os.path.abspath(jaxtele.__file__)) if directory is None else os.fspath(directory)
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=directory, capture_output=True, text=True, timeout=10)
        if commit.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=directory,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None}


def provenance(argv: Sequence[str] | None = None) -> dict:
    """Where a result came from: the command line (``argv``, default ``sys.argv``), the working
    folder, the git commit of the jaxtele checkout (None when installed), the host and the time."""
    try:
        user = getpass.getuser()
    except Exception:  # noqa: BLE001 - no user name is no reason to fail a run
        user = None
    return {
        "argv": [str(a) for a in (sys.argv if argv is None else argv)],
        "cwd": os.getcwd(),
        "git": git_info(),
        "host": socket.gethostname(),
        "user": user,
        "created": now(),
    }


def to_json(x: Any) -> Any:
    """Plain-JSON copy of x: NumPy / JAX arrays and scalars to lists and numbers, NaN / inf to None."""
    if isinstance(x, dict):
        return {str(k): to_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_json(v) for v in x]
    if isinstance(x, (str, bool)) or x is None:
        return x
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if hasattr(x, "shape"):
        a = np.asarray(x)
        if a.dtype == bool:
            return a.tolist()
        if np.issubdtype(a.dtype, np.integer):
            return a.tolist()
        return to_json(a.astype(np.float64).tolist()) if a.ndim else to_json(float(a))
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    return str(x)


def _cell(v):
    # a float as the shortest text that reads back as the same value of its own dtype: a float32
    # 1.56 is written "1.56", not its float64 expansion 1.55999994
    return int(v) if v.dtype == bool else (str(v) if v.dtype.kind == "f" else v)


def _write_csv(path, trials: dict, key: str = "group") -> int:
    """trials: {group: {metric: (N,)}}; the condition columns (``CONDITION_COLUMNS``) first.
    Returns the number of data rows written."""
    groups = list(trials)
    names = {k for g in groups for k in trials[g]}
    conds = [c for c in CONDITION_COLUMNS if c in names]
    cols = conds + sorted(names - set(conds))
    rows = 0
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([key, "trial"] + cols)
        for g in groups:
            arrays = {k: np.asarray(trials[g][k]) for k in trials[g]}
            n = len(next(iter(arrays.values())))
            for i in range(n):
                w.writerow([g, i] + ["" if k not in arrays else _cell(arrays[k][i]) for k in cols])
            rows += n
    return rows


def free_name(out: str | os.PathLike, name: str) -> str:
    """``name`` if ``<out>/<name>`` does not exist, else the first free ``name-2``, ``name-3``, ..."""
    out = Path(os.fspath(out))
    if not (out / name).exists():
        return name
    i = 2
    while (out / f"{name}-{i}").exists():
        i += 1
    return f"{name}-{i}"


_WRITERS: list = []


def add_writer(fn: Callable) -> Callable:
    """Register ``fn(results, folder) -> [names]``, called by ``write_run`` inside the temporary
    folder before it is renamed into place (the pipeline saves the fitted model and the
    demonstrations of a run this way); returns fn. Registering the same function twice keeps one."""
    if not callable(fn):
        raise ValueError(f"fn: expected a callable fn(results, folder), got {fn!r}")
    if fn not in _WRITERS:
        _WRITERS.append(fn)
    return fn


def write_run(
    out: str | os.PathLike,
    name: str,
    results: dict,
    trials: dict,
    figures: dict[str, Callable] | None = None,
    *,
    kind: str | None = None,
    key: str = "group",
    overwrite: bool = True,
) -> Path:
    """Write ``<out>/<name>/`` atomically: results.json (``results`` plus schema, kind, provenance,
    intervals, figure, csv and artefact names), trials.csv from ``trials`` {group: {metric: (N,)}}
    with ``key`` naming the group column, each figure by calling ``figures[file_name](path)`` and
    the registered artefact writers (``add_writer``). kind: "run" | "sweep" | "tune" (default
    ``results["kind"]``, else "run"). overwrite: replace an existing ``<out>/<name>/`` (atomically),
    or False: keep it and write ``free_name(out, name)``. Returns the final folder. Any exception
    leaves an existing folder untouched."""
    kind = kind or results.get("kind", "run")
    if kind not in SCHEMAS:
        raise ValueError(f"kind: expected one of {tuple(SCHEMAS)}, got {kind!r}")
    out = Path(os.fspath(out))
    out.mkdir(parents=True, exist_ok=True)
    if not overwrite:
        name = free_name(out, name)
    final = out / name
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{name}-", dir=out))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; a results folder is an ordinary one
    try:
        figures = figures or {}
        for fname, draw in figures.items():
            draw(tmp / fname)
        n_rows = _write_csv(tmp / "trials.csv", trials, key)
        doc = {"schema": SCHEMAS[kind], "kind": kind, **results}
        doc.setdefault("provenance", provenance())
        if isinstance(doc.get("config"), Mapping):
            doc.setdefault("shipped_config", config_base(doc["config"]))
        doc.setdefault("intervals", intervals(trials))
        doc.update(figures=sorted(figures), trials_csv="trials.csv", join_key=key, trials_rows=n_rows)
        artefacts = []
        for writer in _WRITERS:
            artefacts += list(writer(doc, tmp) or [])
        # a writer's PNG is a figure of the folder (the headline figure), its other files artefacts
        doc["figures"] = sorted(set(doc["figures"]) | {a for a in artefacts if a.endswith(".png")})
        doc["artefacts"] = sorted(set(doc.get("artefacts", [])) | {a for a in artefacts if not a.endswith(".png")})
        (tmp / "results.json").write_text(json.dumps(to_json(doc), indent=2) + "\n")
        old = None
        if final.exists():
            if not overwrite:  # taken while this run was writing
                raise ValueError(f"out: {final} appeared while this run was writing; rerun")
            old = out / f".old-{name}-{os.getpid()}"
            if old.exists():
                shutil.rmtree(old)
            os.rename(final, old)
        os.rename(tmp, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


class Results(NamedTuple):
    """A results folder read back: doc (results.json), trials (trials.csv), points (a sweep's
    points.csv, else None), folder. Tables are pandas DataFrames when pandas is installed, else
    {column: NumPy array} (numbers as float64, the join key and other text as str)."""

    doc: dict
    trials: Any
    points: Any
    folder: Path


def _read_csv(path):
    if pd is not None:
        return pd.read_csv(path)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    cols = {}
    for j, name in enumerate(header):
        raw = [r[j] for r in body]
        try:
            cols[name] = np.array([float(v) if v != "" else np.nan for v in raw], dtype=np.float64)
        except ValueError:
            cols[name] = np.array(raw, dtype=str)
    return cols


def flat_config(config: Mapping) -> dict:
    """{key: JSON value} of a config dict (``Config.as_dict`` or a results file's): top-level keys as
    they are, table keys as ``table.key``."""
    out = {}
    for k, v in to_json(dict(config)).items():
        if isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            out[k] = v
    return out


def _shipped_flat(experiment):
    path = shipped.shipped().get(experiment) if isinstance(experiment, str) else None
    return None if path is None else flat_config(schema.load(path).as_dict())


def config_base(config: Mapping) -> dict | None:
    """{"name", "overrides"}: the shipped config of the effective config's experiment and the keys
    where the effective config departs from it (with the effective values); None where no config
    of that experiment is shipped (an experiment of one's own)."""
    try:
        base = _shipped_flat(config.get("experiment"))
    except ValueError:
        return None
    if base is None:
        return None
    eff = flat_config(config)
    return {"name": config["experiment"], "overrides": {k: v for k, v in eff.items() if base.get(k, _MISSING) != v}}


_MISSING = object()


def config_changes(doc: Mapping) -> list[str]:
    """The keys where a results document's effective config differs from what the shipped config of
    now, with the document's recorded overrides, gives: one line per key (empty: the results still
    match the shipped config). A document without recorded overrides (``shipped_config``) is compared
    with the shipped config as it is, each difference named as possibly an override. ValueError
    where the document records no effective config or no config of its experiment is shipped."""
    if not isinstance(doc.get("config"), Mapping):
        raise ValueError("results: records no effective config (made by a script that does not write one)")
    eff = flat_config(doc["config"])
    base = doc.get("shipped_config")
    name = base["name"] if isinstance(base, Mapping) else eff.get("experiment")
    now = _shipped_flat(name)
    if now is None:
        raise ValueError(f"results: no shipped config of experiment {name!r} to compare with")
    recorded = isinstance(base, Mapping)
    expected = {**now, **(base.get("overrides", {}) if recorded else {})}
    lines, added = [], []
    for k in sorted(set(eff) | set(expected)):
        if k not in eff:
            added.append(k)
            continue
        made, gives = eff[k], expected.get(k, "(absent)")
        if made != gives:
            lines.append(
                f"{k}: made with {made!r}, the shipped {name} config now gives {gives!r}"
                + ("" if recorded else " (no overrides recorded: an override of the run or a change)")
            )
    if added:  # keys added to the experiment since: their defaults may or may not keep what was run
        lines.append(f"keys the results do not record (added since): {', '.join(added)}")
    return lines


_RESULTS_REF = re.compile(r"[\w./-]+\.json|[\w./-]+/(?=\s|\)|`|$)")


def _quoted_results(md: Path) -> list[Path]:
    """The results files a markdown page names (``*.json`` paths, or folders holding results.json),
    relative to the page's folder or the working folder; each once, in order."""
    seen = []
    for ref in _RESULTS_REF.findall(md.read_text(encoding="utf-8")):
        for base in (md.parent, Path.cwd()):
            p = (base / ref).resolve()
            if p.is_dir():
                p = p / "results.json"
            if p.is_file() and p not in seen:
                seen.append(p)
                break
    return seen


def check_reproducible(path: str | os.PathLike) -> tuple[bool, list[str]]:
    """(ok, report lines) of a results file (results.json or its folder) or of every results file a
    markdown page (``.md``) quotes: ok when each records an effective config that the shipped config
    of now still gives (``config_changes``), with its commit."""
    p = Path(os.fspath(path))
    if p.suffix == ".md":
        files = _quoted_results(p)
        if not files:
            return False, [f"{p}: quotes no results file (a *.json path or a results folder)"]
    else:
        files = [p / "results.json" if p.is_dir() else p]
    ok, lines = True, ([f"{p}: quotes {len(files)} results file(s)"] if p.suffix == ".md" else [])
    for f in files:
        try:
            doc = json.loads(f.read_text())
            if not isinstance(doc, dict):
                raise ValueError("results: not a JSON object")
            changes = config_changes(doc)
        except (OSError, ValueError) as e:
            ok = False
            lines.append(f"{f}: cannot check: {e}")
            continue
        git = (doc.get("provenance") or {}).get("git") or {}
        made = f"made at commit {git.get('commit', 'unknown')[:12]}{' (dirty)' if git.get('dirty') else ''}"
        if changes:
            ok = False
            lines.append(f"{f}: STALE, {made}; its config no longer matches the shipped one:")
            lines += [f"  {c}" for c in changes]
        else:
            lines.append(f"{f}: matches the shipped config ({made})")
    return ok, lines


def load(path: str | os.PathLike) -> Results:
    """Read a run, sweep or tuning folder written by ``write_run`` (or its results.json)."""
    p = Path(os.fspath(path))
    folder = p.parent if p.name == "results.json" else p
    f = folder / "results.json"
    if not f.is_file():
        raise ValueError(f"path: {folder} has no results.json (not a jaxtele results folder)")
    try:
        doc = json.loads(f.read_text())
    except ValueError as e:
        raise ValueError(f"path: {f} is not valid JSON ({e})") from None
    if not isinstance(doc, dict) or not str(doc.get("schema", "")).startswith("jaxtele.engine.results"):
        raise ValueError(f"path: {f} is not a jaxtele results document (schema {doc.get('schema')!r})")
    trials = None
    if "trials_csv" in doc:
        csv_path = folder / doc["trials_csv"]
        if not csv_path.is_file():
            raise ValueError(
                f"path: {folder} has no {doc['trials_csv']} although its results.json names it "
                f"(deleted?); restore it or rerun"
            )
        _check_rows(csv_path, doc.get("trials_rows"))
        trials = _read_csv(csv_path)
    elif (folder / "trials.csv").is_file():
        trials = _read_csv(folder / "trials.csv")
    points = _read_csv(folder / "points.csv") if (folder / "points.csv").is_file() else None
    return Results(doc, trials, points, folder)


def _check_rows(path: Path, want) -> None:
    """Refuse a trials.csv that was cut short: a last row without its line end (truncated mid-row),
    a row with another number of cells than the header, or fewer or more rows than results.json
    records (``trials_rows``, when recorded)."""
    with open(path, newline="") as f:
        text = f.read()
    if text and not text.endswith("\n"):
        raise ValueError(f"path: {path} is truncated (its last row has no line end); restore it or rerun")
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise ValueError(f"path: {path} is empty; restore it or rerun")
    short = [i for i, r in enumerate(rows[1:], 2) if len(r) != len(rows[0])]
    if short:
        raise ValueError(
            f"path: {path} line {short[0]} has {len(rows[short[0] - 1])} cells, the header "
            f"{len(rows[0])}; restore it or rerun"
        )
    if want is not None and len(rows) - 1 != int(want):
        raise ValueError(
            f"path: {path} has {len(rows) - 1} trial rows, results.json records {want} "
            f"(truncated or edited); restore it or rerun"
        )


def checksum(binding: str, arrays: Mapping[str, ArrayLike] | Sequence[ArrayLike], doc: Any = None) -> str:
    """SHA-256 (hex) of a saved state: the text ``binding`` (what the state belongs to: a run's
    fingerprint, a chunk's index, a step), the arrays ({name: array}, or a sequence of arrays in
    order) with their dtypes and shapes, and a JSON-able ``doc`` (e.g. a loss history)."""
    h = hashlib.sha256(binding.encode())
    items = sorted(arrays.items()) if isinstance(arrays, Mapping) else enumerate(arrays)
    for k, a in items:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{k}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    if doc is not None:
        h.update(json.dumps(to_json(doc), sort_keys=True).encode())
    return h.hexdigest()


def fingerprint(doc: Any) -> str:
    """A short hash of a JSON-able document (a run's settings), to recognise its saved state."""
    return hashlib.sha256(json.dumps(to_json(doc), sort_keys=True).encode()).hexdigest()[:16]


def check_out(out: str | os.PathLike) -> None:
    """Refuse an output folder that cannot be one before any work is done: an existing file, a
    path under a file, or a place where this process cannot create or write files (checked on
    the nearest existing folder, with the permission bits: no file is made)."""
    if out is None:
        return
    p = Path(os.path.abspath(os.fspath(out)))
    if p.exists() and not p.is_dir():
        raise ValueError(f"out: {p} is a file; expected a folder (it is created if missing)")
    here = p
    while not here.exists():
        here = here.parent
    if not here.is_dir():
        raise ValueError(f"out: {p} lies under the file {here}; choose a folder that is not inside a file")
    if not os.access(here, os.W_OK | os.X_OK):
        raise ValueError(f"out: {here} is not writable by this user, so {p} cannot be written; choose another --out")


def claim(directory: str | os.PathLike, fingerprint_: str, what: str, info: dict | None = None) -> None:
    """Make ``directory`` the state folder of the run with this fingerprint: create it with a
    ``fingerprint.json`` (atomically), or accept it if it holds the same fingerprint; a folder of
    another run raises ValueError (its state is never mixed with or overwritten by this run's)."""
    directory = Path(os.fspath(directory))
    f = directory / "fingerprint.json"
    if f.exists():
        try:
            old = json.loads(f.read_text()).get("fingerprint")
        except (ValueError, AttributeError):
            raise ValueError(
                f"out: {f} is damaged (not the JSON of a fingerprint); remove that folder or choose another --out"
            ) from None
        if old != fingerprint_:
            raise ValueError(
                f"out: {directory} holds the {what} of a different run (fingerprint {old}, this one "
                f"{fingerprint_}); choose another --out or remove that folder"
            )
        return
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / f".tmp-{os.getpid()}-fingerprint.json"
    tmp.write_text(json.dumps(to_json({"fingerprint": fingerprint_, **(info or {})})))
    os.replace(tmp, f)


def now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
