"""Experiment configs: the config engine of ``jaxtele.engine.schema`` (TOML files checked against the
schema of the experiment they name; every name it exports is exported here too) and the resolution
of physics "auto", which asks JAX for its backend.

``load(path_or_name) -> Config``, ``validate``, ``describe``, ``to_toml``, ``parse_set``,
``apply_sets`` and the schema blocks (``Field``, ``Schema``, ``TOP``, ``operator_table``, ``DEMOS``,
``MODEL_PATH``, ``BUILDER``, ``SWEEP``, ``TUNE``, ...): see ``jaxtele.engine.schema``, which imports
no JAX (``jaxtele config show`` and ``config keys`` use it alone). ``resolve_physics(physics)`` and
``physics_resolved(cfg)``: "auto" -> "mjx" on an accelerator, "kinematic" on a CPU.
"""

from __future__ import annotations

import jax

from jaxtele.engine import progress, schema

__all__ = [*schema.__all__, "resolve_physics", "physics_resolved"]


def __getattr__(name: str):
    # every name of the schema engine is a name of this module too (the contract's paths)
    if name in schema.__all__:
        return getattr(schema, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def resolve_physics(physics: str, backend: str | None = None) -> str:
    """ "auto" -> "mjx" on an accelerator (jax's default backend is not the CPU), "kinematic" on a
    CPU; any other physics is returned as it is. backend: default ``jax.default_backend()``."""
    if physics != "auto":
        return physics
    backend = jax.default_backend() if backend is None else backend
    return "kinematic" if backend == "cpu" else "mjx"


def physics_resolved(cfg: schema.Config) -> schema.Config:
    """cfg with physics "auto" resolved (``resolve_physics``: MJX on an accelerator, kinematic on a
    CPU), said in one progress line (``jaxtele.engine.progress.say``); other physics unchanged."""
    if cfg.physics != "auto":
        return cfg
    physics = resolve_physics("auto")
    why = (
        "no accelerator: jax runs on the CPU; --physics mjx for the full robot"
        if physics == "kinematic"
        else f"jax backend {jax.default_backend()}: the full MJX robot"
    )
    progress.say(f"physics auto -> {physics} ({why})")
    return cfg.replace(physics=physics)
