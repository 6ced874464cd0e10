"""The `jaxtele` command line: run, sweep, tune and analyse the experiments of the five papers in simulation.

  jaxtele demo                      the main job: reach trials direct vs assisted, a table, figures
  jaxtele run CONFIG [--trials N] [--seed S] [--out DIR] [--set KEY=VALUE ...]
                      [--model PATH] [--demos PATH] [--overwrite]
                                    run an experiment config (a TOML path or a shipped name);
                                    the run folder keeps its fitted model and demonstrations
  jaxtele sweep CONFIG [--trials N] [--chunk C] [--out DIR]
                                    a grid / random parameter sweep ([sweep] of the config),
                                    vmapped and sharded over every device, resumable
  jaxtele tune CONFIG [--steps S] [--trials N] [--out DIR]
                                    gradient tuning of [tune] params (optax, orbax checkpoints)
  jaxtele sensitivity CONFIG [--param NAME=LO:HI ...] [--metric M] [--baseline KEY=VALUE ...]
                                    Sobol indices: which values decide an outcome (default: every
                                    value of the config marked ours, over its stated range)
  jaxtele list                      the shipped configs
  jaxtele config show CONFIG [--set KEY=VALUE ...]
                                    the effective config as TOML (defaults filled in)
  jaxtele config keys EXPERIMENT    every key of an experiment's config, its type and default
  jaxtele real-demo                 a TP-HSMM on real reach demonstrations (= jaxtele demo --real)
  jaxtele reproduce [--check] RESULTS_OR_MD ...
                                    the command and commit of a results file; --check: fail when
                                    its recorded config no longer matches the shipped config

Overrides: --set table.key=value (repeatable; the value read as TOML: 0.3, true, [0.1, 0.2],
"text"; a bare word is a string), e.g. `jaxtele run reach --set arbiter.alpha=0.3` or
`jaxtele run pointing --set arbiter.method=step`; `jaxtele config keys EXPERIMENT` lists the keys.
physics "auto" (the default): MJX on an accelerator, the kinematic plant on a CPU.
A run never replaces an earlier result folder unless --overwrite: it goes to <name>-2, -3, ...;
a sweep or tuning that finished there already is not run again. Ctrl-C stops a command with one
line: a run leaves no folder behind, a sweep or tuning its saved chunks or checkpoints (rerun the
same command to resume).

Cache: fitted models with their demonstrations, and compiled programs, are kept in the cache
folder ($JAXTELE_CACHE_DIR, else $XDG_CACHE_HOME/jaxtele, else ~/.cache/jaxtele; --cache-dir), so
a second identical run, sweep or tuning neither fits nor compiles again. --refit fits again;
--no-compilation-cache (or JAXTELE_COMPILATION_CACHE=0) keeps no compiled programs;
JAXTELE_FIT_CACHE=0 keeps no fits.
"""

from __future__ import annotations

import argparse
import collections
import functools
import importlib
import json
import os
import sys
from collections.abc import Sequence

import jaxtele
from jaxtele.engine import cache

# JAX, MuJoCo and the recipes load only for the commands that need them: --version, --help, list
# and config show / keys answer without them (an experiment's schema is read from its module in
# jaxtele.recipes.schemas, which imports no JAX). The modules the commands use are imported where
# they are used; these names stay attributes of the module (``cli.predictor_bench``) for callers
# that patch them.
_LAZY = {
    "config": "jaxtele.engine.config",
    "demo": "jaxtele.studies.demo",
    "predictor_bench": "jaxtele.studies.predictor_bench",
    "recipes": "jaxtele.recipes",
    "sensitivity": "jaxtele.studies.sensitivity",
    "sweep": "jaxtele.studies.sweep",
    "tune": "jaxtele.studies.tune",
    "results": "jaxtele.engine.results",
    "builders": "jaxtele.recipes.builders",
    "trial": "jaxtele.sim.trial",
}
COMPUTE = ("demo", "real-demo", "run", "sweep", "tune", "sensitivity", "bench-predict")
"""The commands that import JAX (and compile): the compilation cache is turned on for them."""
LIST_KEYS = ("experiment", "n_trials", "physics", "description")
say = functools.partial(print, flush=True)
# OUR VALUE: a 32-bit seed; the seeds derived from it (seed * 100000 + ..., jaxtele.engine.config) then
# stay within JAX's int64 seeds
SEED_MAX = 2**32 - 1
# what Ctrl-C leaves: a run's folder is written atomically (a temporary folder, removed on the
# interrupt, renamed into place once complete); a sweep's chunks and a tuning's checkpoints are
# saved as they finish and resumed by the same command
INTERRUPTED = {
    "run": "nothing was written (a results folder appears only once complete)",
    "demo": "a results folder appears only once complete (<out>/reach/ before <out>/reach-realistic/)",
    "sweep": "its finished chunks are kept; rerun the same command to resume",
    "sensitivity": "its finished chunks are kept; rerun the same command to resume",
    "tune": "its checkpoints are kept; rerun the same command to resume",
}


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(_LAZY[name])
    raise AttributeError(f"module 'jaxtele.cli' has no attribute {name!r}")


def _command(argv) -> str | None:
    """The command argv names (its first word that is not an option), None for none."""
    return next((a for a in argv if not a.startswith("-")), None)


def _real_demo_args(d, defaults):
    d.add_argument(
        "--holdout", type=int, default=defaults["holdout"], help="held-out demonstration, 0..8 (default: %(default)s)"
    )
    d.add_argument(
        "--states", type=int, default=defaults["n_states"], help="number of HSMM states K (default: %(default)s)"
    )
    d.add_argument(
        "--max-duration",
        type=int,
        default=defaults["max_duration"],
        help="longest state duration in steps (default: %(default)s)",
    )
    d.add_argument("--iters", type=int, default=defaults["n_iter"], help="EM iterations (default: %(default)s)")
    d.add_argument(
        "--restarts", type=int, default=defaults["n_restarts"], help="EM restarts, vmapped (default: %(default)s)"
    )


def _cache_args(p):
    p.add_argument(
        "--cache-dir",
        default=None,
        metavar="DIR",
        help=f"the cache folder of fits and compiled programs (default: ${cache.ENV_DIR}, else "
        "$XDG_CACHE_HOME/jaxtele, else ~/.cache/jaxtele)",
    )
    p.add_argument(
        "--no-compilation-cache",
        action="store_true",
        help=f"do not keep compiled programs in the cache folder (or set {cache.ENV_COMPILATION}=0)",
    )


# (one-line help, --help description) of every command, in the order ``jaxtele --help`` lists them
COMMANDS = {
    "demo": (
        "the main job: simulated reach trials, direct vs assisted",
        "Record demonstrations of a simulated reach with random object poses, learn "
        "a TP-HSMM (paper 000: K=3, P=1 object frame, beta=50), run about 1,000 "
        "randomized reach trials without and with assistance (the same trials), print "
        "success, completion time, path length and time to correct prediction with 95% "
        "confidence intervals, and write results.json, trials.csv and figures to "
        "<out>/reach/ (the realistic operator's groups to <out>/reach-realistic/). "
        "CPU: kinematic physics, about a minute. --real runs the "
        "real-data TP-HSMM demo instead (see `jaxtele real-demo --help`).",
    ),
    "real-demo": (
        "fit a TP-HSMM on real reach demonstrations and reproduce a held-out one",
        "Fit a TP-HSMM (P=2 frames: start, target) on 8 of the 9 pbdlib reach "
        "demonstrations, move it to the held-out demonstration's frames, reproduce "
        "it from its start by LQR and report the error; saves a figure.",
    ),
    "run": (
        "run an experiment config",
        "Run an experiment: CONFIG is a TOML file or the name of a shipped config "
        "(see `jaxtele list`). Writes <out>/<name>/results.json (the effective config, "
        "seed, versions, device, provenance, metrics with 95% confidence intervals, "
        "paired tests), trials.csv (one row per trial), PNG figures, the fitted model "
        "(model/) and its demonstrations (demos.npz). A failed run leaves nothing "
        "behind; an existing folder is kept (the run goes to <name>-2) unless "
        "--overwrite.",
    ),
    "sweep": (
        "a parameter sweep of a config's [sweep] table",
        "Evaluate every point of the config's [sweep] (a grid or random design "
        "over arbiter, predictor, operator and device parameters) on the same "
        "trials, vmapped and sharded over all devices (and all processes with "
        "--coordinator). Finished chunks are saved: rerunning resumes; they are removed "
        "once the results are written, and a sweep finished there already is not run "
        "again. Writes "
        "<out>/<name>-sweep/ (results.json, points.csv, trials.csv, heatmaps).",
    ),
    "tune": (
        "gradient tuning of a config's [tune] parameters",
        "Tune the config's [tune] params by an optax optimiser on the soft "
        "(differentiable) trial cost, with orbax checkpoints (rerunning resumes; removed "
        "once the results are written), then evaluate the initial and tuned parameters on "
        "held-out trials with the hard metrics, and say whether the tuned point is better, "
        "worse or not distinguishable. Writes <out>/<name>-tune/.",
    ),
    "sensitivity": (
        "global sensitivity (Sobol indices) of an outcome to the config's values",
        "First-order and total Sobol indices (Saltelli / Jansen estimators, scipy) of "
        "the mean of a metric, or of its paired gain over a baseline setting, over the "
        "ranges of the named parameters (default: every parameter of the config marked "
        "ours, over its stated range), with bootstrap intervals. Every point runs on the "
        "same trials; chunks are saved (rerunning resumes). Writes "
        "<out>/<name>-sensitivity/ (results.json, trials.csv, sensitivity.png).",
    ),
    "bench-predict": (
        "every goal predictor on the same trajectories (the predictor benchmark)",
        "Every goal predictor on the same held-out trajectories of five data sets "
        "(pbdlib reach, rotated letters, simulated VR / depth-camera operators, "
        "paper 003's handrails): accuracy and log-loss against the fraction observed, "
        "with intervals (jaxtele.studies.predictor_bench). Writes results.json and the raw beliefs to --out.",
    ),
    "reproduce": (
        "how a results file was made; --check: is it still what the code gives",
        "For each results file (results.json or its folder) or markdown page quoting "
        "results files: the command, commit and date that made it. --check: compare "
        "the effective config it records with the shipped config of now (with the "
        "run's own overrides); exit 1 when a file's config no longer matches (its "
        "numbers are stale: rerun its command) or records none.",
    ),
    "list": ("list the shipped configs", "List the configs shipped with jaxtele."),
    "config": (
        "show a config or the keys of an experiment",
        "`config show CONFIG`: the effective config as TOML (defaults filled in, "
        "--set overrides applied); `config keys EXPERIMENT`: every key with its type "
        "and default.",
    ),
}


def _repeated(p: argparse.ArgumentParser, flag: str, metavar: str, dest: str, help: str) -> None:
    """An option that may be given several times, collected in a list (empty when not given)."""
    p.add_argument(flag, action="append", default=[], metavar=metavar, dest=dest, help=help)


def _parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser. command: the command that will be parsed; the defaults and choices
    that come from the computing modules (the demo's, the physics) are read only for a command of
    ``COMPUTE``, so that --help and list import no JAX."""
    if command in COMPUTE:
        from jaxtele.sim import trial
        from jaxtele.studies import demo

        demo_defaults, main_defaults, physics = demo.DEFAULTS, demo.MAIN_DEFAULTS, tuple(trial.PHYSICS)
    else:  # parsers of commands that are not run: never read
        demo_defaults = main_defaults = collections.defaultdict(type(None))
        physics = None
    physics_choices = None if physics is None else ("auto",) + physics
    parser = argparse.ArgumentParser(
        prog="jaxtele", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"jaxtele {jaxtele.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    parsers = {name: sub.add_parser(name, help=h, description=text) for name, (h, text) in COMMANDS.items()}
    d, r, run, sw, tu, se, bp, rp, c = (
        parsers[name]
        for name in ("demo", "real-demo", "run", "sweep", "tune", "sensitivity", "bench-predict", "reproduce", "config")
    )

    d.add_argument("--out", default="jaxtele-demo", help="output directory (default: %(default)s)")
    d.add_argument(
        "--trials", type=int, default=main_defaults["n_trials"], help="trials per group (default: %(default)s)"
    )
    d.add_argument("--seed", type=int, default=main_defaults["seed"], help="random seed (default: %(default)s)")
    d.add_argument(
        "--physics",
        choices=physics_choices,
        default=main_defaults["physics"],
        help="trial physics (default: %(default)s; auto: mjx on an accelerator, kinematic on a CPU; "
        "mjx compiles for tens of seconds and is ~10x costlier per step on a CPU)",
    )
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.add_argument("--real", action="store_true", help="run the real-data demo (jaxtele real-demo) instead")
    d.add_argument("--no-figure", action="store_true", help="--real only: do not write the figure")

    r.add_argument("--out", default="jaxtele-demo", help="output directory for the figure (default: %(default)s)")
    r.add_argument("--no-figure", action="store_true", help="do not write the figure")
    r.add_argument("--seed", type=int, default=demo_defaults["seed"], help="random seed (default: %(default)s)")
    _real_demo_args(r, demo_defaults)

    run.add_argument("config", metavar="CONFIG", help="a TOML path or a shipped config name (jaxtele list)")
    run.add_argument("--trials", type=int, default=None, help="trials per group (default: the config's n_trials)")
    run.add_argument("--seed", type=int, default=None, help="random seed (default: the config's seed)")
    run.add_argument("--out", default="results", help="output directory (default: %(default)s)")
    run.add_argument("--physics", choices=physics_choices, default=None, help="override the config's physics")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument(
        "--model",
        default=None,
        metavar="PATH",
        help="use a saved model (a run folder or its model/ checkpoint) instead of fitting: "
        "the same seed gives the same trials",
    )
    run.add_argument(
        "--demos",
        default=None,
        metavar="PATH",
        help="fit on these demonstrations (an npz of the jaxtele.demos/1 schema, or a run folder "
        "holding demos.npz) instead of recording them",
    )

    for p in (d, run, sw, tu, se):
        p.add_argument(
            "--refit",
            action="store_true",
            help="record the demonstrations and fit the model again, not reading the fit cache "
            "(the new fit replaces the cached one)",
        )
    for p in (run, sw, tu, se):
        _repeated(
            p,
            "--set",
            "KEY=VALUE",
            "sets",
            "override a config key, e.g. arbiter.alpha=0.3 for reach (repeatable; "
            "`jaxtele config keys EXPERIMENT` lists the keys)",
        )
        p.add_argument(
            "--overwrite",
            action="store_true",
            help="replace an existing result folder (default: keep it, write <name>-2, ...)",
        )
    for p in (sw, tu, se):
        p.add_argument("config", metavar="CONFIG", help="a TOML path or a shipped config name")
        p.add_argument("--out", default="results", help="output directory (default: %(default)s)")
        p.add_argument(
            "--physics",
            choices=physics_choices,
            default=None,
            help="override the config's physics (tune: for the held-out evaluation)",
        )
        p.add_argument("--seed", type=int, default=None, help="override the config's seed")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--trials", type=int, default=None, help="trials per point (default: [sweep] n_trials)")
    sw.add_argument("--chunk", type=int, default=None, help="evaluations per compiled call (default: [sweep] chunk)")
    sw.add_argument(
        "--coordinator",
        default=None,
        help="multi-host: address host:port of process 0 (calls jax.distributed.initialize)",
    )
    sw.add_argument("--num-processes", type=int, default=None, help="multi-host: number of processes")
    sw.add_argument("--process-id", type=int, default=None, help="multi-host: this process's index")
    tu.add_argument("--steps", type=int, default=None, help="optimiser steps (default: [tune] steps)")
    tu.add_argument(
        "--trials",
        type=int,
        default=None,
        help="held-out trials of the final evaluation, per point (default: [tune] n_test)",
    )
    _repeated(
        se,
        "--param",
        "NAME=LO:HI",
        "params",
        "a parameter and its range, e.g. operator.correction_gain=1.5:6 (repeatable; "
        "default: the config's values marked ours)",
    )
    se.add_argument("--metric", default="cost", help="the trial metric (default: %(default)s)")
    _repeated(
        se,
        "--baseline",
        "KEY=VALUE",
        "baseline",
        "compare against this setting on the same trials, e.g. arbiter.method=none "
        "(repeatable); the output is then the paired gain",
    )
    se.add_argument(
        "--n",
        type=int,
        default=16,
        help="rows of the Saltelli design, a power of 2: n (d + 2) points (default: %(default)s)",
    )
    se.add_argument("--trials", type=int, default=None, help="trials per point (default: [sweep] n_trials)")
    se.add_argument("--chunk", type=int, default=None, help="evaluations per compiled call (default: [sweep] chunk)")

    bp.add_argument("--quick", action="store_true", help="small data sets and grids (a smoke run)")
    bp.add_argument("--only", nargs="*", default=None, metavar="NAME", help="data set names")
    bp.add_argument("--out", default="jaxtele-predict", help="output folder (default: jaxtele-predict)")
    bp.add_argument(
        "--predictors",
        nargs="*",
        default=None,
        metavar="NAME",
        help="run only these predictors (the simple rules always run)",
    )
    bp.add_argument(
        "--merge",
        default=None,
        metavar="DIR",
        help="an earlier full run's folder: its other predictors' results are kept",
    )
    for p in (d, r, run, sw, tu, se, bp):
        _cache_args(p)
    rp.add_argument("paths", nargs="+", metavar="RESULTS_OR_MD", help="results.json, a results folder or a .md page")
    rp.add_argument(
        "--check", action="store_true", help="fail when a recorded config no longer matches the shipped one"
    )
    csub = c.add_subparsers(dest="config_command", required=True)
    show = csub.add_parser("show", help="the effective config as TOML")
    show.add_argument("config", metavar="CONFIG", help="a TOML path or a shipped config name")
    _repeated(show, "--set", "KEY=VALUE", "sets", "override a config key (repeatable)")
    keys = csub.add_parser("keys", help="the keys of an experiment's config")
    keys.add_argument(
        "experiment", metavar="EXPERIMENT", help="a built-in experiment (reach, pointing, ...) or package.module:RECIPE"
    )
    return parser


def _path_arg(value: str) -> str:
    return os.path.abspath(os.path.expanduser(value))


def _load(args):
    """The effective config of a command: the file, --set overrides (path keys relative to the
    working folder), --physics and --seed."""
    from jaxtele.engine import schema

    cfg = schema.load(args.config)
    sets = []
    for text in getattr(args, "sets", []):
        key, value = schema.parse_set(text)
        if tuple(key.split(".")) in cfg.schema.path_keys and isinstance(value, str) and value:
            text = f"{key}={json.dumps(_path_arg(value))}"
        sets.append(text)
    cfg = schema.apply_sets(cfg, sets)
    if getattr(args, "physics", None):
        cfg = cfg.replace(physics=args.physics)
    if args.command in COMPUTE:
        from jaxtele.engine import pipeline

        pipeline.check_physics(cfg)
    if getattr(args, "seed", None) is not None:
        cfg = cfg.replace(seed=args.seed)
    if getattr(args, "model", None):
        cfg = cfg.replace(**{"model.path": _path_arg(args.model)})
    if getattr(args, "demos", None):
        d = _path_arg(args.demos)
        if os.path.isdir(d):
            d = os.path.join(d, "demos.npz")
        cfg = cfg.replace(**{"demos.path": d})
    return cfg


def _real_demo(args) -> int:
    from jaxtele.studies import demo

    # `jaxtele demo --real` has no model options: the defaults
    demo.run_demo(
        None if args.no_figure else args.out,
        holdout=getattr(args, "holdout", demo.DEFAULTS["holdout"]),
        n_states=getattr(args, "states", demo.DEFAULTS["n_states"]),
        max_duration=getattr(args, "max_duration", demo.DEFAULTS["max_duration"]),
        n_iter=getattr(args, "iters", demo.DEFAULTS["n_iter"]),
        n_restarts=getattr(args, "restarts", demo.DEFAULTS["n_restarts"]),
        seed=args.seed,
        figure=not args.no_figure,
    )
    return 0


def _range_arg(text: str) -> tuple:
    name, eq, rng = text.partition("=")
    low, colon, high = rng.partition(":")
    try:
        if not (eq and colon):
            raise ValueError
        return name.strip(), (float(low), float(high))
    except ValueError:
        raise ValueError(
            f"--param: expected NAME=LOW:HIGH (e.g. operator.correction_gain=1.5:6), got {text!r}"
        ) from None


def _study_options(args: argparse.Namespace) -> dict:
    """The keywords that sweep, tune and sensitivity runs take alike from their command line."""
    return dict(
        out=args.out, n_trials=args.trials, progress=not args.no_progress, print_fn=say, overwrite=args.overwrite
    )


def _sensitivity(args) -> int:
    from jaxtele.engine import schema
    from jaxtele.studies import sensitivity

    params = dict(_range_arg(t) for t in args.params) or None
    try:
        baseline = dict(schema.parse_set(t) for t in args.baseline)
    except ValueError as e:
        raise ValueError(str(e).replace("--set", "--baseline", 1)) from None
    cfg = _load(args)
    res = sensitivity.run(
        cfg, params, n=args.n, metric=args.metric, baseline=baseline, chunk=args.chunk, **_study_options(args)
    )
    print(f"{res['output']} ({res['n_points']} points): mean {res['output_mean']:.4g}, std {res['output_std']:.4g}")
    print(res["table"])
    print(
        f"{res['evaluations']} trial evaluations in {res['wall_seconds']:.1f} s "
        f"({res['evaluations_per_second']:.0f}/s; {res['chunks_resumed']} chunk(s) resumed); results: {res['out']}"
    )
    return 0


def _check_args(args) -> None:
    """The checks of the command line itself, before any work: the seed's range and an output
    folder that can be written (not a file, not under a file, writable)."""
    seed = getattr(args, "seed", None)
    if seed is not None and not 0 <= seed <= SEED_MAX:
        raise ValueError(f"--seed: expected an integer in 0..{SEED_MAX}, got {seed}")
    real = args.command == "real-demo" or getattr(args, "real", False)
    writes = args.command in ("demo", "real-demo", "run", "sweep", "tune", "sensitivity", "bench-predict")
    if writes and not (real and args.no_figure):
        from jaxtele.engine import results

        results.check_out(args.out)


def _os_message(e: OSError) -> str:
    where = e.filename if e.filename is not None else "a file"
    return f"{where}: {e.strerror or e}; check that the path exists and that this user may read or write it"


def _sweep_or_tune(args) -> int:
    from jaxtele.studies import sweep, tune

    if args.command == "sweep" and args.coordinator is not None:
        if args.num_processes is None or args.process_id is None:
            raise ValueError("--coordinator: expected --num-processes and --process-id too")
        import jax

        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    cfg = _load(args)
    if args.command == "sweep":
        res = sweep.run(cfg, chunk=args.chunk, **_study_options(args))
    else:
        res = tune.run(cfg, steps=args.steps, **_study_options(args))
    print(res["table"])
    if res.get("done"):
        return 0
    if args.command == "sweep":
        print(
            f"{res['evaluations']} trial evaluations in {res['wall_seconds']:.1f} s "
            f"({res['evaluations_per_second']:.0f}/s; {res['chunks_resumed']} chunk(s) resumed)"
            + (f"; results: {res['out']}" if "out" in res else "")
        )
    else:
        print(f"{res['wall_seconds']:.1f} s; results: {res['out']}")
    return 0


def _list() -> None:
    """The shipped configs, one line each, read from their TOML files (no JAX: the keys listed
    are top-level keys each shipped file states; a file that leaves one to its default is loaded)."""
    import tomllib

    from jaxtele.engine import shipped

    for name, path in shipped.shipped().items():
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
        if not all(k in raw for k in LIST_KEYS):
            from jaxtele.engine import schema

            raw = schema.load(path).as_dict()
        print(
            f"{name:12s} {raw['experiment']:12s} {raw['n_trials']:6d} trials  {raw['physics']:9s} {raw['description']}"
        )


def _run(args) -> int:
    from jaxtele import recipes
    from jaxtele.engine import results
    from jaxtele.recipes import builders

    cfg = _load(args)
    kept = None
    builders.run_args(cfg, args.trials, args.seed)  # refused before anything is said or done
    if not args.overwrite:
        results.check_out(args.out)
        name = results.free_name(args.out, cfg.name)
        if name != cfg.name:
            kept = os.path.join(args.out, cfg.name)
            cfg = cfg.replace(name=name)
    with builders.progress_to(say):
        res = recipes.run(
            cfg, n_trials=args.trials, seed=args.seed, out=args.out, progress=not args.no_progress, print_fn=say
        )
    if kept is not None:
        # said once the run has passed every check and written its folder, never before a refusal
        say(f"{kept} exists (an earlier run, kept): this run wrote {res['out']} (--overwrite replaces it instead)")
    print(res["table"])
    if res.get("table_i"):
        print(res["table_i"])
    print(f"{res['wall_seconds']:.1f} s; results: {res['out']}")
    return 0


def _reproduce(args) -> int:
    from jaxtele.engine import results

    ok = True
    for path in args.paths:
        if args.check:
            good, lines = results.check_reproducible(path)
            ok &= good
            print("\n".join(lines))
            continue
        doc = results.load(path).doc
        prov = doc.get("provenance") or {}
        git = prov.get("git") or {}
        print(
            f"{path}: {' '.join(prov.get('argv', [])) or '(no command recorded)'}\n  in {prov.get('cwd', '?')} at "
            f"commit {git.get('commit') or '(not a checkout)'}{' (dirty)' if git.get('dirty') else ''}, "
            f"{doc.get('created', '?')}"
        )
    return 0 if ok else 1


def _use_cache(args) -> None:
    """The cache folder and the compilation cache of a computing command (its --cache-dir and
    --no-compilation-cache, kept in the environment so that its worker processes follow them)."""
    if getattr(args, "cache_dir", None):
        os.environ[cache.ENV_DIR] = _path_arg(args.cache_dir)
    if getattr(args, "no_compilation_cache", False):
        os.environ[cache.ENV_COMPILATION] = "0"
    cache.enable_compilation_cache()


def _dispatch(args) -> int:
    if args.command in COMPUTE:
        _use_cache(args)
    if args.command == "real-demo" or (args.command == "demo" and args.real):
        return _real_demo(args)
    if args.command == "demo":
        from jaxtele.studies import demo

        demo.run_main_demo(
            args.out, n_trials=args.trials, seed=args.seed, physics=args.physics, progress=not args.no_progress
        )
        return 0
    if args.command == "config":
        from jaxtele.engine import schema

        if args.config_command == "keys":
            print(schema.describe(args.experiment, base_dir=os.getcwd()))
        else:
            print(schema.to_toml(_load(args)), end="")
        return 0
    if args.command == "bench-predict":
        from jaxtele.studies import predictor_bench

        predictor_bench.main(
            (["--quick"] if args.quick else [])
            + (["--only", *args.only] if args.only else [])
            + (["--predictors", *args.predictors] if args.predictors else [])
            + (["--merge", args.merge] if args.merge else [])
            + ["--out", args.out]
        )
        return 0
    if args.command == "list":
        _list()
        return 0
    if args.command in ("sweep", "tune"):
        return _sweep_or_tune(args)
    if args.command == "sensitivity":
        return _sensitivity(args)
    if args.command == "run":
        return _run(args)
    if args.command == "reproduce":
        return _reproduce(args)
    raise ValueError(f"command: {args.command!r} is not a jaxtele command")


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; an error it can foresee (a bad value, a file that cannot be read or
    written, a number out of range) is one line on stderr naming the input, exit code 2."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parser(_command(argv)).parse_args(argv)
    try:
        _check_args(args)
        with cache.refitting(getattr(args, "refit", False)):
            return _dispatch(args)
    except (ValueError, OverflowError) as e:
        message = str(e)
    except OSError as e:
        message = _os_message(e)
    except MemoryError:
        message = "out of memory: choose fewer trials (--trials) or a smaller chunk (--chunk)"
    except KeyboardInterrupt:
        print(
            f"jaxtele {args.command}: interrupted; {INTERRUPTED.get(args.command, INTERRUPTED['run'])}", file=sys.stderr
        )
        return 130
    print(f"jaxtele {args.command}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
