"""Save and restore learned models: orbax-checkpoint for the arrays, a small JSON for the rest.

A checkpoint is a directory::

    path/
      arrays/         orbax StandardCheckpointer tree: {field: array or nested {field: ...}}
      jaxtele.json    {"format", "format_version", "jaxtele_version", "kind", "module",
                       "fields": {name: {"shape", "dtype"} | {"static": value} | nested spec},
                       "metadata": the caller's JSON-serialisable dict}

Any ``typing.NamedTuple`` model of jaxtele can be saved once its kind (the class name) is
registered, one way for every kind: the module that defines the class calls
``register(cls, shapes=..., spd=..., probabilities=..., positive=..., check=...)`` at import time
(jaxtele.core.hmm, hsmm, tphsmm, ioc, ...). Since the JSON records the class's module, ``load`` imports
a ``jaxtele.*`` module on demand to find a kind registered there.

Atomic save: everything is written into a hidden temporary sibling directory, which replaces the
target only after it is complete (``jaxtele.json`` is written last). A save that fails or is
interrupted leaves the previous checkpoint in place and loadable. Replacing an existing
checkpoint is two renames (old aside, new in); if the process dies between them, the previous
checkpoint survives as ``.<name>.old-*`` beside the target, never half-written.

``load`` validates everything a hand-edited or damaged checkpoint could get wrong: missing
directory or files, unknown or unexpected kind, missing fields, shapes or dtypes that disagree with
the JSON or with each other, non-finite values, non-positive-definite covariances, probabilities
that do not sum to one. Each raises ``ValueError``.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from jaxtele import __version__
from jaxtele.core import _validate

__all__ = ["register", "save", "load", "read_info", "check"]

_FORMAT = "jaxtele-checkpoint"
_FORMAT_VERSION = 1
_JSON = "jaxtele.json"
_ARRAYS = "arrays"


@dataclass(frozen=True)
class _Kind:
    cls: type
    shapes: dict[str, tuple] = field(default_factory=dict)  # field -> dims (ints, names or None)
    spd: tuple[str, ...] = ()  # fields holding (..., D, D) covariances
    probabilities: tuple[str, ...] = ()  # fields whose last axis sums to one
    positive: tuple[str, ...] = ()  # fields that must be > 0
    check: Any = None  # extra check(model, name) raising ValueError


_REGISTRY: dict[str, _Kind] = {}


def _is_namedtuple(x) -> bool:
    return isinstance(x, tuple) and hasattr(type(x), "_fields")


def register(
    cls: type,
    *,
    shapes: dict[str, tuple] | None = None,
    spd: Sequence[str] = (),
    probabilities: Sequence[str] = (),
    positive: Sequence[str] = (),
    check: Callable | None = None,
) -> type:
    """Register a NamedTuple model class so that ``save`` / ``load`` accept it; returns ``cls``.

    shapes: {field: dims} where each dim is an int, None (anything) or a name that must agree
      across fields (e.g. {"means": ("K", "D"), "covs": ("K", "D", "D")}); spd / probabilities /
      positive: fields checked to be positive-definite covariances, distributions along the last
      axis, or strictly positive; check: None or a callable check(model, name) that raises
      ValueError for what the field rules cannot say (e.g. an HSMM's zero transition diagonal).
      Re-registering a name replaces it.
    """
    if not (isinstance(cls, type) and issubclass(cls, tuple) and hasattr(cls, "_fields")):
        raise ValueError(f"cls: expected a typing.NamedTuple class, got {cls!r}")
    fields = set(cls._fields)
    for group in (tuple(shapes or {}), spd, probabilities, positive):
        unknown = set(group) - fields
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {sorted(unknown)} (fields: {cls._fields})")
    if check is not None and not callable(check):
        raise ValueError(f"check: expected a callable check(model, name), got {check!r}")
    _REGISTRY[cls.__name__] = _Kind(cls, dict(shapes or {}), tuple(spd), tuple(probabilities), tuple(positive), check)
    return cls


def _kind(name: str, module: str | None = None) -> _Kind:
    if name in _REGISTRY:
        return _REGISTRY[name]
    # Only jaxtele's own modules are imported on the JSON's say-so.
    if module and (module == "jaxtele" or module.startswith("jaxtele.")):
        try:
            importlib.import_module(module)
        except ImportError:
            pass
        if name in _REGISTRY:
            return _REGISTRY[name]
    raise ValueError(
        f"kind: {name!r} is not a registered model kind (known: "
        f"{sorted(_REGISTRY)}); call jaxtele.core.checkpoint.register"
    )


# --- structure <-> (arrays tree, JSON spec) --------------------------------------------------------


def _split(model, name: str) -> tuple[dict, dict]:
    """NamedTuple model -> ({field: np array | nested}, JSON spec)."""
    if not _is_namedtuple(model):
        raise ValueError(f"{name}: expected a NamedTuple model, got {type(model).__name__}")
    kind = _kind(type(model).__name__, type(model).__module__)
    if kind.cls is not type(model) and kind.cls._fields != type(model)._fields:
        raise ValueError(f"{name}: class {type(model).__name__} differs from the registered one")
    arrays, fields = {}, {}
    for f, v in zip(model._fields, model):
        if _is_namedtuple(v):
            arrays[f], fields[f] = _split(v, f"{name}.{f}")
        elif v is None or isinstance(v, (bool, int, float, str)):
            fields[f] = {"static": v}
        else:
            a = np.asarray(v)
            if a.dtype == object or a.size == 0:
                raise ValueError(f"{name}.{f}: expected a non-empty numeric array, got {a.dtype} {a.shape}")
            arrays[f] = a
            fields[f] = {"shape": list(a.shape), "dtype": a.dtype.name}
    spec = {"kind": type(model).__name__, "module": type(model).__module__, "fields": fields}
    return arrays, spec


def _join(arrays: dict, spec: dict, name: str):
    """Inverse of ``_split``, checking the restored arrays against the JSON spec."""
    kind = _kind(spec.get("kind"), spec.get("module"))
    fields = spec.get("fields")
    if not isinstance(fields, dict):
        raise ValueError(f"{name}: checkpoint JSON has no field list")
    if set(fields) != set(kind.cls._fields):
        raise ValueError(f"{name}: fields {sorted(fields)} do not match {kind.cls.__name__}'s {list(kind.cls._fields)}")
    values = {}
    for f in kind.cls._fields:
        fs = fields[f]
        if "static" in fs:
            values[f] = fs["static"]
        elif "fields" in fs:
            if not isinstance(arrays.get(f), dict):
                raise ValueError(f"{name}.{f}: missing from the stored arrays")
            values[f] = _join(arrays[f], fs, f"{name}.{f}")
        else:
            if f not in arrays or isinstance(arrays[f], dict):
                raise ValueError(f"{name}.{f}: missing from the stored arrays")
            a = np.asarray(arrays[f])
            if list(a.shape) != list(fs.get("shape", [])) or a.dtype.name != fs.get("dtype"):
                raise ValueError(
                    f"{name}.{f}: stored array is {a.dtype.name} {a.shape}, the JSON says "
                    f"{fs.get('dtype')} {tuple(fs.get('shape', []))}"
                )
            values[f] = jnp.asarray(a)
    return kind.cls(**values)


def check(model: Any, name: str = "model") -> None:
    """Validate a registered model (recursively): shapes per its spec, finite, SPD covariances,
    distributions and positive fields. Raises ValueError naming the field."""
    kind = _kind(type(model).__name__, type(model).__module__)
    dims: dict[str, int] = {}
    # The fields with the most axes set the named dimensions, so a too-short init is blamed on
    # init, not on the transition matrix checked after it.
    order = sorted(range(len(model._fields)), key=lambda i: -len(kind.shapes.get(model._fields[i]) or ()))
    for f, v in ((model._fields[i], model[i]) for i in order):
        where = f"{name}.{f}"
        if _is_namedtuple(v):
            check(v, where)
            continue
        if v is None or isinstance(v, (bool, str)):
            continue
        a = _validate.array(where, v, kind.shapes.get(f), dims=dims)
        if f in kind.spd:
            _validate.spd(where, a)
        if f in kind.probabilities:
            _validate.probabilities(where, a)
        if f in kind.positive and not np.all(a > 0):
            raise ValueError(f"{where}: expected values > 0, smallest {a.min():.3g}")
    if kind.check is not None:
        kind.check(model, name)


# --- save / load -----------------------------------------------------------------------------------


def _write_arrays(directory: str, arrays: dict) -> None:
    with ocp.StandardCheckpointer() as ckptr:
        ckptr.save(directory, arrays)
        ckptr.wait_until_finished()


def _read_arrays(directory: str) -> dict:
    with ocp.StandardCheckpointer() as ckptr:
        return ckptr.restore(directory)


def _has_arrays(spec: dict) -> bool:
    return any("shape" in fs or ("fields" in fs and _has_arrays(fs)) for fs in spec["fields"].values())


def save(path: str | os.PathLike, model: Any, metadata: dict | None = None) -> None:
    """Save ``model`` (a registered NamedTuple) and a JSON-serialisable ``metadata`` dict at ``path``.

    An existing checkpoint at ``path`` is replaced atomically; any other existing file or
    directory there is refused (ValueError) rather than deleted.
    """
    check(model)
    arrays, spec = _split(model, "model")
    try:
        meta_json = json.loads(json.dumps({} if metadata is None else metadata, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise ValueError(f"metadata: expected a JSON-serialisable dict ({e})") from None
    if not isinstance(meta_json, dict):
        raise ValueError(f"metadata: expected a dict, got {type(metadata).__name__}")
    doc = {
        "format": _FORMAT,
        "format_version": _FORMAT_VERSION,
        "jaxtele_version": __version__,
        **spec,
        "metadata": meta_json,
    }

    target = os.path.abspath(os.fspath(path))
    if os.path.lexists(target) and not os.path.isfile(os.path.join(target, _JSON)):
        raise ValueError(f"path: {target} exists and is not a jaxtele checkpoint; refusing to replace it")
    parent, base = os.path.split(target)
    os.makedirs(parent, exist_ok=True)
    tag = uuid.uuid4().hex[:12]
    tmp = os.path.join(parent, f".{base}.tmp-{tag}")
    old = os.path.join(parent, f".{base}.old-{tag}")
    try:
        os.mkdir(tmp)
        if _has_arrays(spec):
            _write_arrays(os.path.join(tmp, _ARRAYS), arrays)
        with open(os.path.join(tmp, _JSON), "w") as fh:
            json.dump(doc, fh, indent=1)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if os.path.lexists(target):
        os.rename(target, old)
        try:
            os.rename(tmp, target)
        except BaseException:
            os.rename(old, target)
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, target)


def read_info(path: str | os.PathLike) -> dict:
    """The checkpoint's JSON document (kind, field shapes and dtypes, versions, metadata)."""
    target = os.path.abspath(os.fspath(path))
    meta_file = os.path.join(target, _JSON)
    if not os.path.isdir(target):
        raise ValueError(f"path: no checkpoint directory at {target}")
    if not os.path.isfile(meta_file):
        raise ValueError(f"path: {target} has no {_JSON}; not a (complete) jaxtele checkpoint")
    try:
        with open(meta_file) as fh:
            doc = json.load(fh)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"path: unreadable {_JSON} in {target} ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
        raise ValueError(f"path: {meta_file} is not a jaxtele checkpoint description")
    if doc.get("format_version") != _FORMAT_VERSION:
        raise ValueError(
            f"path: checkpoint format version {doc.get('format_version')!r}, this jaxtele reads {_FORMAT_VERSION}"
        )
    return doc


def load(path: str | os.PathLike, kind: Any = None) -> tuple[Any, dict]:
    """Restore ``(model, metadata)`` saved by ``save``; arrays come back as jax arrays of the
    saved dtype (float64 becomes float32 unless jax_enable_x64 is on, as jnp.asarray does).

    kind: optional expected kind, a class or its name; a checkpoint of another kind raises.
    """
    doc = read_info(path)
    name = doc.get("kind")
    if not isinstance(name, str):
        raise ValueError("path: checkpoint JSON has no model kind")
    if kind is not None:
        want = kind if isinstance(kind, str) else getattr(kind, "__name__", repr(kind))
        if want != name:
            raise ValueError(f"kind: expected a {want} checkpoint, found a {name}")
    _kind(name, doc.get("module"))
    target = os.path.abspath(os.fspath(path))
    arrays: dict = {}
    if _has_arrays(doc):
        arrays_dir = os.path.join(target, _ARRAYS)
        if not os.path.isdir(arrays_dir):
            raise ValueError(f"path: {target} has no {_ARRAYS}/ directory")
        try:
            arrays = _read_arrays(arrays_dir)
        except Exception as e:  # noqa: BLE001 - orbax raises assorted errors on damaged trees
            raise ValueError(f"path: cannot read the arrays of {target} ({type(e).__name__}: {e})") from None
    model = _join(arrays, doc, "model")
    check(model)
    return model, doc.get("metadata", {})
