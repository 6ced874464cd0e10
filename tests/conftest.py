"""Test configuration: CPU only, float64 available (tests pass float32 explicitly where they check it).

The suite runs in two pytest-xdist workers (pyproject's addopts: ``-n 2 --dist loadgroup``; the groups
are files, or files that share compiled loops, see ``SHARED_GROUPS``, or fits, see ``FIT_SHARING``; a
group's tests run in one worker so that its module fixtures are built once) that share JAX's persistent
compilation cache (``.jax-cache/`` in the checkout, ignored by git): a closed loop compiled by one
worker or by a test's subprocess is read back by the others instead of compiled again.
"""

import json
import os
import pathlib
import subprocess
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The suite's time is mostly XLA compiling closed loops on a 2-core CPU; at the lowest backend
# optimization level they compile ~35 % faster and run a little slower, which tiny test sizes do not
# feel. Float64 results move by ulps, not more (tests compare with tolerances, not bitwise against
# numbers recorded at another level). Appended, so that a user's own XLA_FLAGS still apply; inherited
# by the tests' subprocesses.
# XLA:CPU's legacy elemental emitters (``--xla_cpu_use_fusion_emitters=false``) compile a closed loop in
# 0.4x the CPU time of the MLIR fusion emitters (reach, pointing and peg-in-hole trial programs: 7.6 ->
# 3.6 s, 9.8 -> 4.2 s, 12.8 -> 4.3 s at level 0). An XLA flag this jaxlib does not know aborts the
# process, so that one is asked of a child process first (once: the workers inherit XLA_FLAGS).
# The three while-loop passes of XLA's simplification fixpoint (dead loop-carried values, invariant
# code motion, constant sinking) make loops cheaper to run, not to compile: without them the suite's
# closed loops compile in ~12 % less CPU time (tests/test_sim_trial.py, test_driver.py and
# test_sim_tasks.py: 233 -> 206 CPU s, the mean of two runs each), the same tests passing.
TEST_XLA_FLAGS = (
    "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
    "--xla_disable_hlo_passes=simplify-while-loops,while-loop-invariant-code-motion,"
    "while-loop-constant-sinking"
)
OPTIONAL_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"


def xla_flag_supported(flag: str) -> bool:
    env = dict(os.environ, XLA_FLAGS=flag, JAX_PLATFORMS="cpu")
    probe = "import jax.numpy as jnp; jnp.zeros(1).block_until_ready()"
    return subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True).returncode == 0


if TEST_XLA_FLAGS not in os.environ.get("XLA_FLAGS", ""):
    flags = TEST_XLA_FLAGS + (f" {OPTIONAL_XLA_FLAG}" if xla_flag_supported(OPTIONAL_XLA_FLAG) else "")
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip()
CACHE = pathlib.Path(__file__).resolve().parent.parent / ".jax-cache"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE))  # inherited by the tests' subprocesses
# Fits are not read from or written to the user's fit cache (jaxtele.engine.cache): a test fits what it tests;
# tests/test_cache.py turns it on in a folder of its own.
os.environ.setdefault("JAXTELE_FIT_CACHE", "0")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# Files that compile the same closed loops run in one worker, so that each loop compiles once per
# session (jit's in-memory cache; the Loops are equal by value): the tiny recipes, the demo and the
# CLI's tiny run; the tiny pointing config of the driver, sweep and tuning tests. Every other file
# is a group of its own (its module fixtures are built once). The heaviest groups (by CPU seconds in
# a profiled run) start first, so that the two workers finish together: pyproject's
# --no-loadscope-reorder keeps this order (xdist would otherwise sort the groups by their number of tests).
SHARED_GROUPS = {
    "test_recipes": "recipes",
    "test_demo": "recipes",
    "test_cli": "recipes",
    "test_byo": "recipes",
    "test_readme": "recipes",
    "test_driver": "tiny_pointing",
    "test_sweep": "tiny_pointing",
    "test_tune": "tiny_pointing",
}
# Parametrisations that fit what another file fits (the same fit settings: jaxtele.engine.pipeline's
# fit, cached per process) run in that file's group, so that the model is fitted once:
# {file: {its parameter "name": group}}.
FIT_SHARING = {
    "test_sweep_tune_experiments": {
        "reach": "recipes",
        "peg_in_hole": "recipes",
        "pointing": "recipes",
        "handrail": "test_handrail",
        "ear": "test_ear",
    },
}
HEAVY_FIRST = (
    "test_hindsight",
    "test_collimator",
    "recipes",
    "tiny_pointing",
    "test_sim_control",
    "test_sim_tasks",
    "test_sim_trial",
    "test_sim_operators",
    "test_handrail",
    "test_ear_mjx",
    "test_mjx_fast",
    "test_hsmm",
    "test_ear",
    "test_predictors",
    "test_dtw",
    "test_hmm",
    "test_sap",
    "test_ioc",
    "test_goals",
    "test_manifold",
    "test_sim_robots",
    "test_tphsmm",
    "test_planes",
    "test_skeleton_params",
    "test_shared_control",
    "test_lqr",
    "test_intent",
)


def group_of(item: pytest.Item) -> str:
    stem = item.path.stem
    callspec = getattr(item, "callspec", None)
    if stem in FIT_SHARING and callspec is not None and callspec.params.get("name") in FIT_SHARING[stem]:
        return FIT_SHARING[stem][callspec.params["name"]]
    return SHARED_GROUPS.get(stem, stem)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {g: i for i, g in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda it: rank.get(group_of(it), len(rank)))  # stable: file order kept within
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group_of(item)))


# JAXTELE_TEST_PROFILE=DIR: every worker appends one JSON line per JAX compile event (the test that
# was running, fixtures included, the event, the jitted function's name, seconds) to DIR/<worker>.jsonl;
# for finding what the suite's time goes to (python tests/profile_report.py DIR sums it up).
PROFILE = os.environ.get("JAXTELE_TEST_PROFILE")
CURRENT = {"test": "<collection>"}

if PROFILE:
    pathlib.Path(PROFILE).mkdir(parents=True, exist_ok=True)
    LOG = open(pathlib.Path(PROFILE) / f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.jsonl", "a")

    def _record(event, duration, **kwargs):
        if event.startswith("/jax/core/compile") or event.startswith("/jax/compilation_cache"):
            LOG.write(
                json.dumps(
                    {
                        "test": CURRENT["test"],
                        "event": event.rsplit("/", 1)[-1],
                        "fun": kwargs.get("fun_name", ""),
                        "s": duration,
                    }
                )
                + "\n"
            )

    jax.monitoring.register_event_duration_secs_listener(_record)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        # CPU seconds of this process (all its threads) as well as wall seconds: on a shared, loaded
        # machine the CPU time of a test is what it would take on an idle one, its wall time is not
        CURRENT["test"] = item.nodeid
        cpu, wall = time.process_time(), time.perf_counter()
        yield
        LOG.write(
            json.dumps(
                {
                    "test": item.nodeid,
                    "event": "test_cpu",
                    "fun": "",
                    "s": time.process_time() - cpu,
                    "wall": time.perf_counter() - wall,
                }
            )
            + "\n"
        )
        LOG.flush()


# OUR VALUE: 6 GiB of a worker's resident memory (two workers on a 24 GiB CI machine)
RELEASE_RSS_BYTES = 6 * 2**30


def _resident_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def pytest_runtest_teardown(item, nextitem):
    # A worker that has run most of the suite holds thousands of compiled programs; two late-run
    # segfaults inside XLA's CPU compiler were seen on such workers. Between test files, a worker
    # past the bound drops its in-memory compilations (the persistent cache reloads them).
    if nextitem is not None and nextitem.module is item.module:
        return
    try:
        big = _resident_bytes() > RELEASE_RSS_BYTES
    except (OSError, ValueError, IndexError):  # no /proc (not Linux): keep them
        return
    if big:
        jax.clear_caches()
