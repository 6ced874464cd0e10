"""The experiment configs shipped with jaxtele: where they are and their names (``jaxtele.engine.config``
loads them; ``jaxtele list`` lists them). Imports nothing of JAX, so that listing is fast."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["shipped", "shipped_dir", "shipped_path"]


def shipped_dir():
    """The folder of the configs shipped with the package: ``jaxtele.configs`` (the repository's
    configs/ folder, mapped by pyproject's package-dir), or the repository's configs/ beside the
    package (a checkout on sys.path, not installed)."""
    try:
        return resources.files("jaxtele.configs")
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "configs"  # jaxtele/engine/ -> the repository


def shipped() -> dict:
    """{name: path} of the shipped configs, sorted by name."""
    d = shipped_dir()
    return {p.name[:-5]: p for p in sorted(d.iterdir(), key=lambda p: p.name) if p.name.endswith(".toml")}


def shipped_path(name: str):
    cfgs = shipped()
    if name not in cfgs:
        raise ValueError(f"config: {name!r} is neither a file nor a shipped config ({', '.join(cfgs)})")
    return cfgs[name]
