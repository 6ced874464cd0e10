"""Benchmark: the command line's quick commands, and `jaxtele run reach` against its identical rerun.

    python experiments/bench_rerun.py [--trials 200] [--repeats 3] [--write]
    python experiments/bench_rerun.py --newcomer [--trials 200] [--write]

Every command runs as its own process (``python -m jaxtele.cli ...``, as a user types it), timed
by wall clock and by CPU time (user + system). First the quick commands (``--version``, ``--help``, ``list``, ``config show reach``,
``config keys reach``; the median of ``--repeats``). Then, in a fresh cache folder (``--cache-dir``):
``run reach --trials N`` (the first run: records the demonstrations, fits, compiles), the identical
rerun (the fit read from the fit cache, the compiled programs from JAX's compilation cache), and
two reruns that show each cache's share: ``--no-compilation-cache`` (fit cached, compiles again)
and ``--refit`` (fits again, compiled programs cached). The trials of every run are checked to be
identical (trials.csv). ``--write`` updates this script's section of experiments/BENCHMARKS.md.

``--newcomer``: the newcomer's path instead, as the README tells it, in a temporary folder: a fresh
virtual environment (``python -m venv``), ``pip install -e .`` of this checkout (an empty pip cache
of its own, so every dependency is downloaded as for a first install), then that environment's
``jaxtele demo --trials N``, ``jaxtele run reach --trials N`` and its identical rerun, each with an
empty cache folder of its own at the start (``JAXTELE_CACHE_DIR``); its own section of
BENCHMARKS.md. ``--installed``: the three jaxtele steps only, this checkout in the running Python.
"""

from __future__ import annotations

import argparse
import datetime
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from jaxtele.studies.benchmarks import write_section

ROOT = Path(__file__).resolve().parent.parent
SECTION = "## Command line: quick commands and an identical rerun (bench_rerun.py)"


def _cpu() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} CPU cores"
    return f"{os.cpu_count()} CPU cores"


def _timed(args, env, command=(sys.executable, "-m", "jaxtele.cli"), cwd=ROOT) -> tuple[float, float]:
    """(wall, CPU) seconds of one command (``command`` + args): CPU time (user + system of the
    process, its threads and its children) is what a busy shared machine changes least."""
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([*command, *args], cwd=cwd, env=env, capture_output=True, text=True, check=False)
    dt = time.perf_counter() - t0
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join([*command, *args])} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return dt, (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)


def _commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False)
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.strip()
    return r.stdout.strip() + (" (uncommitted changes)" if dirty else "")


NEWCOMER = "## The newcomer's path: install, demo, a run and its rerun (bench_rerun.py --newcomer)"


def newcomer(trials: int, write: bool, installed: bool = False) -> int:
    """Time the README's path in a fresh virtual environment (module docstring); installed: skip the
    environment and the install, run this checkout in the running Python instead. 0 when the
    rerun's trials equal the first run's."""
    load, commit = os.getloadavg()[0], _commit()
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX", "PYTHON", "PIP", "VIRTUAL_ENV"))}
        env.update(PIP_CACHE_DIR=f"{tmp}/pip-cache", JAXTELE_CACHE_DIR=f"{tmp}/cache")
        venv = f"{tmp}/venv"
        jaxtele_cmd = (sys.executable, "-m", "jaxtele.cli") if installed else (f"{venv}/bin/jaxtele",)
        if installed:
            env["PYTHONPATH"] = str(ROOT)
        steps = [
            ("`python3 -m venv .venv`", (sys.executable, "-m", "venv"), [venv]),
            (
                "`pip install -e .` (every dependency downloaded)",
                (f"{venv}/bin/pip", "install", "-q", "-e"),
                [str(ROOT)],
            ),
            (f"`jaxtele demo --trials {trials}`", jaxtele_cmd, ["demo", "--trials", str(trials)]),
            (f"`jaxtele run reach --trials {trials}`", jaxtele_cmd, ["run", "reach", "--trials", str(trials)]),
            ("its identical rerun", jaxtele_cmd, ["run", "reach", "--trials", str(trials)]),
        ]
        if installed:
            steps = steps[2:]
        rows = []
        for i, (label, command, args) in enumerate(steps, start=2 if installed else 0):
            out = ["--no-progress", "--out", f"{tmp}/out{i}"] if command == jaxtele_cmd else []
            t, c = _timed([*args, *out], env, command=command, cwd=tmp)
            rows.append(f"| {label} | {t:.1f} s | {c:.1f} s |")
            print(rows[-1], flush=True)
        same = (Path(tmp) / "out3/reach/trials.csv").read_bytes() == (Path(tmp) / "out4/reach/trials.csv").read_bytes()
    body = "\n".join(
        [
            NEWCOMER,
            "",
            (
                f"{_cpu()}, shared with other work (load average at the start: {load:.1f}); "
                f"{datetime.date.today()}, commit {commit}; `python experiments/bench_rerun.py --newcomer "
                f"--trials {trials}{' --installed' if installed else ''}`. Each step is its own process in a fresh folder, in order; wall clock and "
                "CPU time (user + system, children included)."
            ),
            "",
            "| step | wall | CPU |",
            "| --- | --- | --- |",
            *rows,
            "",
            f"trials.csv of the rerun identical to the first run's: {'yes' if same else 'NO'}.",
        ]
    )
    print(body)
    if write:
        write_section("bench_newcomer.cpu", body)
    return 0 if same else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="trials per group of the reach runs")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each quick command (median)")
    ap.add_argument("--newcomer", action="store_true", help="time the README's path in a fresh environment")
    ap.add_argument("--installed", action="store_true", help="--newcomer without the environment and install")
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args(argv)
    if a.newcomer:
        return newcomer(a.trials, a.write, a.installed)
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("JAX_COMPILATION_CACHE_DIR", "JAXTELE_FIT_CACHE", "JAXTELE_COMPILATION_CACHE")
    }
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    load, commit = os.getloadavg()[0], _commit()  # the code measured: the state at the start
    quick = [["--version"], ["--help"], ["list"], ["config", "show", "reach"], ["config", "keys", "reach"]]
    rows = []
    for args in quick:
        got = [_timed(args, env) for _ in range(a.repeats)]
        t, c = statistics.median(g[0] for g in got), statistics.median(g[1] for g in got)
        rows.append(f"| `jaxtele {' '.join(args)}` | {t:.2f} s | {c:.2f} s |")
        print(rows[-1], flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        base = ["run", "reach", "--trials", str(a.trials), "--no-progress", "--cache-dir", f"{tmp}/cache"]
        runs = [
            ("first run (records, fits, compiles)", []),
            ("identical rerun", []),
            ("rerun, `--no-compilation-cache` (fit cached)", ["--no-compilation-cache"]),
            ("rerun, `--refit` (compiled programs cached)", ["--refit"]),
        ]
        times, csvs = [], []
        for i, (label, extra) in enumerate(runs):
            times.append(_timed([*base, "--out", f"{tmp}/out{i}", *extra], env))
            csvs.append((Path(tmp) / f"out{i}" / "reach" / "trials.csv").read_bytes())
            print(f"{label}: {times[-1][0]:.1f} s wall, {times[-1][1]:.1f} s CPU", flush=True)
        same = all(c == csvs[0] for c in csvs)
    run_rows = [
        f"| `jaxtele run reach --trials {a.trials}`: {label} | {t:.1f} s | {t / times[0][0]:.2f}x | "
        f"{c:.1f} s | {c / times[0][1]:.2f}x |"
        for (label, _), (t, c) in zip(runs, times)
    ]
    body = "\n".join(
        [
            SECTION,
            "",
            (
                f"{_cpu()}, shared with other work (load average at the start: {load:.1f}); "
                f"{datetime.date.today()}, commit {commit}; `python experiments/bench_rerun.py --trials {a.trials} "
                f"--repeats {a.repeats}`. Each command is its own process; wall clock and CPU time (user + system)."
            ),
            "",
            f"| quick command (median of {a.repeats}) | wall | CPU |",
            "| --- | --- | --- |",
            *rows,
            "",
            "| reach run (kinematic physics, a fresh cache folder) | wall | / first run | CPU | / first run |",
            "| --- | --- | --- | --- | --- |",
            *run_rows,
            "",
            f"trials.csv identical in all four runs: {'yes' if same else 'NO'}.",
        ]
    )
    print(body)
    if a.write:
        write_section("bench_rerun.cpu", body)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
