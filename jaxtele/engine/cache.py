"""The user's cache folder: fitted models with their demonstrations, and JAX's compilation cache.

Folder (``folder()``): ``$JAXTELE_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxtele``, else
``~/.cache/jaxtele`` (the command line's ``--cache-dir`` sets ``JAXTELE_CACHE_DIR``)::

    <folder>/fits/<key>/      one fit: entry.json (what was fitted, the fit's settings),
                              model/ (a ``jaxtele.core.checkpoint``), demos.npz (``jaxtele.demos/1``,
                              the demonstrations it was fitted on, where the fit recorded them)
    <folder>/jax/             JAX's persistent compilation cache (``enable_compilation_cache``)

Fits are content-addressed: ``<key>`` is the SHA-256 of everything the fit reads
(``fit_key``): the experiment, the seed, every value of the task, demonstration and model
settings (the arguments of the recipe's fit, by value: ``jaxtele.core.static.by_value``), the bytes of
a demonstrations file the settings name, the versions of jaxtele and jax, JAX's x64 switch and
backend. Equal inputs give the same key, so a second identical run reads the fit instead of
recording and fitting again; any change gives a new entry. An entry is written into a hidden
temporary folder beside it and renamed into place when complete (``store``): a failed or
interrupted write leaves no entry, and ``lookup`` treats an unreadable entry as absent.

Switches: ``refitting()`` (the command line's ``--refit``) fits again and replaces the entry;
``JAXTELE_FIT_CACHE=0`` neither reads nor writes fits (the test suite sets it);
``JAXTELE_COMPILATION_CACHE=0`` (``--no-compilation-cache``) leaves JAX's compilation cache off
(JAX's own ``JAX_COMPILATION_CACHE_DIR``, where set, is the folder it uses instead).
This module imports neither JAX nor NumPy at import time (the command line's fast commands
import it).
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

__all__ = [
    "ENV_COMPILATION",
    "ENV_DIR",
    "ENV_FIT",
    "FORMAT",
    "Entry",
    "compilation_cache_on",
    "digest",
    "enable_compilation_cache",
    "file_digest",
    "fit_cache_on",
    "fit_key",
    "fits_folder",
    "folder",
    "lookup",
    "refit_requested",
    "refitting",
    "store",
]

ENV_DIR = "JAXTELE_CACHE_DIR"
ENV_FIT = "JAXTELE_FIT_CACHE"
ENV_COMPILATION = "JAXTELE_COMPILATION_CACHE"
FORMAT = "jaxtele.fit-cache/1"

_ENTRY = "entry.json"
_MODEL = "model"
_DEMOS = "demos.npz"
_OFF = ("0", "false", "no", "off")
_REFIT: contextvars.ContextVar = contextvars.ContextVar("jaxtele_refit", default=False)


def folder() -> Path:
    """The cache folder (see the module docstring); not created here."""
    given = os.environ.get(ENV_DIR, "").strip()
    if given:
        return Path(os.path.expanduser(given)).absolute()
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    base = Path(os.path.expanduser(xdg)) if xdg else Path.home() / ".cache"
    return (base / "jaxtele").absolute()


def fits_folder() -> Path:
    return folder() / "fits"


def _switch(name: str) -> bool:
    return os.environ.get(name, "1").strip().lower() not in _OFF


def fit_cache_on() -> bool:
    """Whether fits are read from and written to the cache (``JAXTELE_FIT_CACHE``, default on)."""
    return _switch(ENV_FIT)


def compilation_cache_on() -> bool:
    """Whether ``enable_compilation_cache`` turns JAX's cache on (``JAXTELE_COMPILATION_CACHE``,
    default on)."""
    return _switch(ENV_COMPILATION)


@contextlib.contextmanager
def refitting(on: bool = True) -> Iterator[None]:
    """Within the block, fits ignore cached entries (and replace them with the new fit)."""
    token = _REFIT.set(bool(on))
    try:
        yield
    finally:
        _REFIT.reset(token)


def refit_requested() -> bool:
    return bool(_REFIT.get())


# ----------------------------------------------------------------------------- keys


def _feed(h, x) -> None:
    """Feed the by-value form x (``jaxtele.core.static.by_value``) into the hash h, tagging every
    value with its type so that 1, 1.0, "1" and (1,) differ."""
    if x is None or isinstance(x, bool):
        h.update(f"<{x!r}>".encode())
    elif isinstance(x, int):
        h.update(f"i{x};".encode())
    elif isinstance(x, float):
        h.update(f"f{x.hex()};".encode())
    elif isinstance(x, str):
        b = x.encode()
        h.update(f"s{len(b)}:".encode() + b)
    elif isinstance(x, bytes):
        h.update(f"b{len(x)}:".encode() + x)
    elif isinstance(x, tuple):
        h.update(f"({len(x)}".encode())
        for v in x:
            _feed(h, v)
        h.update(b")")
    elif isinstance(x, type) or callable(x):
        # classes and functions by name: a fit's settings name their builders, never their code
        h.update(f"@{getattr(x, '__module__', '')}.{getattr(x, '__qualname__', repr(x))};".encode())
    else:
        raise ValueError(f"digest: cannot hash a {type(x).__name__} by value")


def digest(x: Any) -> str:
    """SHA-256 (hex) of x by value: numbers, strings, sequences, mappings, arrays (shape, dtype,
    bytes), dataclasses (compared fields) and NamedTuples, as ``jaxtele.core.static.by_value`` sees them."""
    from jaxtele.core.static import by_value

    h = hashlib.sha256()
    _feed(h, by_value(x))
    return h.hexdigest()


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(os.fspath(path), "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _tables_files(tables) -> dict:
    """{where: digest} of the files the tables name in a ``path`` key (demonstrations given to the fit)."""
    out = {}
    for i, t in enumerate(tables):
        p = getattr(t, "path", "")
        if isinstance(p, str) and p and os.path.isfile(p):
            out[f"{i}:{p}"] = file_digest(p)
    return out


def fit_key(experiment: str, seed: int, task: Any, demos_table: Any, model_table: Any) -> tuple[str, dict]:
    """(key, description) of a fit: the hex key of the cache entry and the JSON description it is
    computed from (the module docstring lists what it holds)."""
    import jax

    from jaxtele import __version__

    desc = {
        "format": FORMAT,
        "jaxtele": __version__,
        "jax": jax.__version__,
        "x64": bool(jax.config.jax_enable_x64),
        "backend": jax.default_backend(),
        "experiment": str(experiment),
        "seed": int(seed),
        "task": digest(task),
        "demos": digest(demos_table),
        "model": digest(model_table),
        "files": _tables_files((demos_table, model_table)),
    }
    text = json.dumps(desc, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest(), desc


# ----------------------------------------------------------------------------- entries


class Entry(NamedTuple):
    """A cached fit: model (the pytree), settings (dict), demos (``jaxtele.sim.demos.Demos`` or
    None), path (its folder)."""

    model: Any
    settings: dict
    demos: Any
    path: Path


def _thaw(x):
    # JSON has lists where the settings had tuples (the settings are static: hashable)
    if isinstance(x, list):
        return tuple(_thaw(v) for v in x)
    if isinstance(x, dict):
        return {k: _thaw(v) for k, v in x.items()}
    return x


def lookup(key: str) -> Entry | None:
    """The cached fit of key, or None (no entry, the fit cache off, or an entry that cannot be read)."""
    if not fit_cache_on():
        return None
    d = fits_folder() / key
    if not (d / _ENTRY).is_file():
        return None
    from jaxtele.core import checkpoint
    from jaxtele.sim import demos as sim_demos

    try:
        doc = json.loads((d / _ENTRY).read_text())
        if doc.get("format") != FORMAT or doc.get("key") != key:
            return None
        model, _ = checkpoint.load(d / _MODEL)
        demos = sim_demos.load_demos(d / _DEMOS) if (d / _DEMOS).is_file() else None
    except (OSError, ValueError):
        return None
    return Entry(model, _thaw(doc.get("settings", {})), demos, d)


def store(key: str, description: dict, model: Any, settings: dict, demos: Any = None) -> Path | None:
    """Write the fit of key (atomically: a hidden temporary folder renamed into place when
    complete); an existing entry is replaced. Returns its folder, or None where the fit cache is
    off or the model cannot be saved (a model kind ``jaxtele.core.checkpoint`` does not know)."""
    if not fit_cache_on():
        return None
    from jaxtele.core import checkpoint
    from jaxtele.engine import results
    from jaxtele.sim import demos as sim_demos

    root = fits_folder()
    root.mkdir(parents=True, exist_ok=True)
    final = root / key
    tag = uuid.uuid4().hex[:12]
    tmp, old = root / f".tmp-{key}-{tag}", root / f".old-{key}-{tag}"
    try:
        tmp.mkdir()
        checkpoint.save(tmp / _MODEL, model)
        if isinstance(demos, sim_demos.Demos):
            sim_demos.save_demos(tmp / _DEMOS, demos)
        doc = {"format": FORMAT, "key": key, "fit": description, "settings": results.to_json(dict(settings))}
        with open(tmp / _ENTRY, "w") as f:  # last: an entry without it is never read
            json.dump(doc, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
    except ValueError:
        shutil.rmtree(tmp, ignore_errors=True)
        return None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():
        os.rename(final, old)
    try:
        os.rename(tmp, final)
    except OSError:  # another process stored the same key meanwhile
        shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(old, ignore_errors=True)
    return final


# ----------------------------------------------------------------------------- compilation cache


def enable_compilation_cache(directory: str | os.PathLike | None = None) -> str | None:
    """Turn JAX's persistent compilation cache on in directory (default ``<folder>/jax``) unless
    ``JAXTELE_COMPILATION_CACHE=0``; returns the directory, or None when left off. Every compiled
    program is kept (no minimum compile time or size): the closed loops of a run take seconds each
    to compile on a CPU, and their reuse is what makes a rerun fast."""
    if not compilation_cache_on():
        return None
    import jax

    own = os.environ.get("JAX_COMPILATION_CACHE_DIR", "").strip()
    if directory is None and own:  # the user's own JAX setting wins, with its thresholds
        jax.config.update("jax_compilation_cache_dir", own)
        return own
    d = Path(os.fspath(directory)) if directory is not None else folder() / "jax"
    d.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return str(d)
