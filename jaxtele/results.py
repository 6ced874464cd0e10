"""Results of an experiment run: statistics with confidence intervals, and atomic writing to disk.

A run writes the folder ``<out>/<name>/`` with

``results.json`` (schema ``jaxtele.results/1``)::

    {
      "schema": "jaxtele.results/1",
      "name": str,                    # the config's name (the folder's name)
      "experiment": str,              # "reach" | "peg_in_hole" | "pointing"
      "config": {...},                # the full validated config (defaults filled in)
      "seed": int, "n_trials": int,
      "versions": {"jaxtele": str, "jax": str, "mujoco": str, "python": str},
      "device": {"platform": str, "kind": str, "count": int},
      "created": str,                 # ISO 8601 UTC
      "wall_seconds": float,
      "metrics": {group: {metric: STAT}},   # group: a method / alpha / case, e.g. "assisted"
      "tests": [TEST, ...],           # paired comparisons (pointing: Table I), may be empty
      "curves": {name: {...}},        # figure data (e.g. accuracy against fraction observed)
      "figures": [file names], "trials_csv": "trials.csv",
      "physics": "mjx" | "kinematic",
      "model": {...},                 # a summary of the fitted model (sizes, demonstrations, seconds)
      "table": str,                   # the metrics as a markdown table (mean [95% CI])
      "table_i": str                  # pointing only: Table I (paired differences and p-values)
    }
    STAT = {"kind": "mean", "mean", "std", "n", "ci_low", "ci_high", "level": 0.95}   # t-interval
         | {"kind": "proportion", "mean", "n", "successes", "ci_low", "ci_high", "level"}  # Wilson
         | {"kind": "variance", "mean", "n"}            # peg-in-hole: insertion_variance
    TEST = {"name", "metric", "a", "b", "n", "mean_diff", "std_diff", "ci_low", "ci_high",
            "t", "p", "alternative"}     # paired t-test of d = a - b; "greater": H1 mean(d) > 0,
                                         # i.e. b improves on a (shorter time / path)

``trials.csv``: one row per trial and group, the columns ``group, trial`` then the per-trial
metrics (``jaxtele.sim.metrics``); the same trial index in two groups is the same randomized trial.

PNG figures (matplotlib, Agg).

Statistics: ``mean_ci`` (mean with a Student-t 95 % interval), ``wilson_ci`` (a proportion with
the Wilson score interval), ``paired_ttest`` (``scipy.stats.ttest_rel`` with a one-sided
alternative), ``summarize`` (every metric of a dict of per-trial arrays; booleans as proportions).

Atomicity: ``write_run`` writes everything into a temporary folder next to the target and renames
it into place only when everything was written; a run that fails leaves the previous result as it
was (a stale temporary folder of a killed run starts with ``.tmp-``).
"""
from __future__ import annotations

import csv
import datetime
import hashlib
import json
import math
import os
import platform
import shutil
import tempfile
from pathlib import Path
from typing import Callable

import jax
import mujoco
import numpy as np
from scipy import stats

import jaxtele

__all__ = ["SCHEMA", "mean_ci", "wilson_ci", "summarize", "paired_ttest", "versions", "device_info",
           "write_run", "to_json", "fingerprint", "claim", "check_out"]

SCHEMA = "jaxtele.results/1"


def mean_ci(x, level: float = 0.95) -> dict:
    """Mean of x (N,) with the Student-t confidence interval mean +- t_{(1+level)/2, N-1} s / sqrt(N).
    N = 1: the interval is the point. Non-finite entries are an error."""
    x = np.asarray(x, dtype=np.float64).ravel()
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise ValueError(f"x: expected a non-empty finite array, got {x.size} values")
    n = x.size
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * std / math.sqrt(n)) if n > 1 else 0.0
    return {"kind": "mean", "mean": mean, "std": std, "n": n, "ci_low": mean - half,
            "ci_high": mean + half, "level": level}


def wilson_ci(successes: int, n: int, level: float = 0.95) -> dict:
    """Proportion successes / n with the Wilson score interval."""
    if n <= 0 or not 0 <= successes <= n:
        raise ValueError(f"successes, n: expected 0 <= successes <= n, n > 0, got {successes}, {n}")
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return {"kind": "proportion", "mean": p, "n": int(n), "successes": int(successes),
            "ci_low": max(0.0, centre - half), "ci_high": min(1.0, centre + half), "level": level}


def summarize(metrics: dict, level: float = 0.95) -> dict:
    """{name: STAT} for a dict of per-trial arrays (N,): booleans as Wilson proportions, the rest as
    t-interval means."""
    out = {}
    for k, v in metrics.items():
        v = np.asarray(v)
        if v.dtype == bool:
            out[k] = wilson_ci(int(v.sum()), v.size, level)
        else:
            out[k] = mean_ci(v, level)
    return out


def paired_ttest(a, b, alternative: str = "greater", level: float = 0.95, *, name: str = "",
                 metric: str = "", labels=("a", "b")) -> dict:
    """Paired t-test of the differences d = a - b (N,): alternative "greater" tests mean(d) > 0,
    "less" mean(d) < 0, "two-sided". Returns TEST (see the module docstring) with a two-sided
    t-interval of the mean difference."""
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
    return {"name": name, "metric": metric, "a": labels[0], "b": labels[1], "n": int(a.size),
            "mean_diff": ci["mean"], "std_diff": ci["std"], "ci_low": ci["ci_low"],
            "ci_high": ci["ci_high"], "t": float(t), "p": float(p), "alternative": alternative}


def versions() -> dict:
    return {"jaxtele": jaxtele.__version__, "jax": jax.__version__, "mujoco": mujoco.__version__,
            "python": platform.python_version()}


def device_info() -> dict:
    devs = jax.devices()
    return {"platform": devs[0].platform, "kind": getattr(devs[0], "device_kind", ""), "count": len(devs)}


def to_json(x):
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


def _write_csv(path, trials: dict):
    """trials: {group: {metric: (N,)}}."""
    groups = list(trials)
    cols = sorted({k for g in groups for k in trials[g]})
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["group", "trial"] + cols)
        for g in groups:
            arrays = {k: np.asarray(trials[g][k]) for k in trials[g]}
            n = len(next(iter(arrays.values())))
            for i in range(n):
                row = [g, i]
                for k in cols:
                    if k not in arrays:
                        row.append("")
                        continue
                    v = arrays[k][i]
                    row.append(int(v) if v.dtype == bool else (f"{float(v):.9g}" if v.dtype.kind == "f" else v))
                w.writerow(row)


def write_run(out, name: str, results: dict, trials: dict, figures: dict[str, Callable] | None = None) -> Path:
    """Write ``<out>/<name>/`` atomically: results.json (``results`` plus schema, figure and csv
    names), trials.csv from ``trials`` {group: {metric: (N,)}}, and each figure by calling
    ``figures[file_name](path)``. Returns the final folder. Any exception leaves an existing
    ``<out>/<name>/`` untouched."""
    out = Path(os.fspath(out))
    out.mkdir(parents=True, exist_ok=True)
    final = out / name
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{name}-", dir=out))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; a results folder is an ordinary one
    try:
        figures = figures or {}
        for fname, draw in figures.items():
            draw(tmp / fname)
        _write_csv(tmp / "trials.csv", trials)
        doc = {"schema": SCHEMA, **results, "figures": sorted(figures), "trials_csv": "trials.csv"}
        (tmp / "results.json").write_text(json.dumps(to_json(doc), indent=2) + "\n")
        old = None
        if final.exists():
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


def fingerprint(doc) -> str:
    """A short hash of a JSON-able document (a run's settings), to recognise its saved state."""
    return hashlib.sha256(json.dumps(to_json(doc), sort_keys=True).encode()).hexdigest()[:16]


def check_out(out) -> None:
    """Refuse an output folder that cannot be one (an existing file) before any work is done."""
    if out is None:
        return
    p = Path(os.fspath(out))
    if p.exists() and not p.is_dir():
        raise ValueError(f"out: {p} is a file; expected a folder (it is created if missing)")


def claim(directory, fingerprint_: str, what: str, info: dict | None = None) -> None:
    """Make ``directory`` the state folder of the run with this fingerprint: create it with a
    ``fingerprint.json`` (atomically), or accept it if it holds the same fingerprint; a folder of
    another run raises ValueError (its state is never mixed with or overwritten by this run's)."""
    directory = Path(os.fspath(directory))
    f = directory / "fingerprint.json"
    if f.exists():
        try:
            old = json.loads(f.read_text()).get("fingerprint")
        except (ValueError, AttributeError):
            raise ValueError(f"out: {f} is damaged (not the JSON of a fingerprint); remove that folder or "
                             f"choose another --out") from None
        if old != fingerprint_:
            raise ValueError(f"out: {directory} holds the {what} of a different run (fingerprint {old}, this one "
                             f"{fingerprint_}); choose another --out or remove that folder")
        return
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / f".tmp-{os.getpid()}-fingerprint.json"
    tmp.write_text(json.dumps(to_json({"fingerprint": fingerprint_, **(info or {})})))
    os.replace(tmp, f)


def now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
