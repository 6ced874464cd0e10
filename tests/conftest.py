"""Test configuration: CPU only, float64 available (tests pass float32 explicitly where they check it).

The suite runs in two pytest-xdist workers (pyproject's addopts: ``-n 2 --dist loadfile``, a file's
tests in one worker so that its module fixtures are built once) that share JAX's persistent
compilation cache (``.jax-cache/`` in the checkout, ignored by git): a closed loop compiled by one
worker or by a test's subprocess is read back by the others instead of compiled again.
"""
import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")
CACHE = pathlib.Path(__file__).resolve().parent.parent / ".jax-cache"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(CACHE))   # inherited by the tests' subprocesses

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
