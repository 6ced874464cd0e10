"""Experiment configs: TOML files (``tomllib``) checked against the schema of the experiment they name.

This module and everything it reads import no JAX, so that ``jaxtele config show`` and ``config keys``
answer at once; ``jaxtele.engine.config`` exports all of it under the same names, with the physics
resolution that asks JAX for its backend.

A config names its experiment and holds one table per stage of the pipeline. The experiment
brings its schema (``Schema``: {table: {key: Field}}, each key with a type, a default, a range
check and a help text; ``jaxtele.engine.registry.schema`` finds a built-in one by name in
``jaxtele.recipes.schemas`` without importing the recipe, one's own in its recipe); this module is
the engine that validates a config against it and knows no experiment. Every key has a type and a default (a missing key
takes the default); an unknown key, a value of the wrong type or a value out of range raises
``ValueError`` naming the file, the table and the key, e.g. ``reach.toml: [operator] speed_cv:
expected float, got str``. Integers are accepted where a float is expected; booleans are never
taken for numbers.

Top level (every experiment; ``TOP``)::

    experiment = "reach"       # a built-in experiment (a module of jaxtele.recipes), or
                               # "package.module:RECIPE" (required)
    name = "reach"             # output folder <out>/<name>/ (default: the file's stem)
    description = ""
    seed = 0                   # jax.random.PRNGKey(seed): demonstrations, fits, trials
    n_trials = 1000            # randomized trials (per alpha / per method)
    batch_size = 256           # trials per compiled call (one progress-bar update per chunk)
    physics = "auto"           # "auto" | "mjx" | "kinematic" for the trials; auto: MJX on an
                               # accelerator, kinematic on a CPU (``jaxtele.engine.config.resolve_physics``)
    n_steps = 0                # control steps per trial; 0: the task's timeout / dt

Tables: an experiment's own, in its recipe's schema (``describe(experiment)`` prints them; ``jaxtele
config keys EXPERIMENT``). The tables the machinery of jaxtele reads are built from the blocks
here, so that they mean the same in every experiment: ``[operator]`` (``operator_table``:
``OperatorParams`` fields, every float range-checked by ``jaxtele.sim.params.RANGES``, plus ``device`` =
"vr_controller" | "depth_camera" | "ideal" and the device's ``vr_mapping``, ``mapping_gamma``,
``mirror``), ``[demos]`` (``DEMOS``), ``[model] path`` (``MODEL_PATH``), ``[predictor]`` /
``[arbiter]`` builder and params (``BUILDER``), ``[sweep]`` (``SWEEP``) and ``[tune]`` (``TUNE``).

Bring your own (every experiment):

- ``experiment = "package.module:RECIPE"``: an experiment of your own, a
  ``jaxtele.recipes.Recipe`` by import path (a module next to the config file is found too) with
  its own ``schema`` (a ``Schema``; one may extend a built-in one's, e.g.
  ``jaxtele.recipes.schemas.reach.SCHEMA.extend({"arbiter": {...}}, name="mine")``).
- ``[robot] mjcf = "my_arm.xml"`` (reach): your robot's MJCF with its arm named in the table
  (``joints``, ``actuators``, ``ee_site``, ``home``, ``vel_limit``) and the box the objects are
  drawn in (``goal_low``, ``goal_high``); see ``jaxtele.recipes.reach``.
- ``[demos] path = "my_demos.npz"``: demonstrations in the ``jaxtele.demos/1`` schema
  (``jaxtele.sim.demos``; ``demos.from_arrays`` converts a plain (N, T, D) array and frames) are
  fitted instead of recorded ones; ``[model] path = "results/reach"``: a saved model (a run
  folder, or its ``model/`` checkpoint) is used instead of fitting. Relative paths (keys whose
  ``Field.path`` is set) are relative to the config file.
- ``[predictor] builder = "package.module:function"`` / ``[arbiter] builder = ...``: a loop
  builder by import path (``make_predictor(loop, sample, values, soft) -> Predictor``,
  ``make_arbiter(loop, values, soft) -> Arbiter``; ``jaxtele.engine.registry.resolve``), or a
  built-in name (``registry.PREDICTORS`` / ``registry.ARBITERS``); empty: the experiment's own.
  A module next to the config file is found too. ``[predictor] params`` / ``[arbiter] params``:
  {name = float} extra parameters of such a builder, traced as ``predictor.<name>`` /
  ``arbiter.<name>`` (sweepable and tunable like the built-in ones).

``parse_set("arbiter.alpha=0.3") -> (key, value)`` reads a command-line override (the value as a
TOML value, else a string); ``to_toml(cfg)`` writes a config back as TOML (``jaxtele config show``).

``load(path_or_name) -> Config`` returns the typed, frozen config (defaults filled in; see
``Config``); ``shipped()`` lists the configs that come with the package (``jaxtele list``). Inner
code reads attributes of the ``Config`` (``cfg.arbiter.alpha``), never a raw dict.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import tomllib
import types
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from jaxtele.core.static import FrozenMap, static_dataclass
from jaxtele.engine import registry
from jaxtele.engine.registry import import_object
from jaxtele.engine.shipped import shipped, shipped_path
from jaxtele.sim.params import (
    PHYSICS,
    DeviceParams,
    OperatorParams,
    depth_camera,
    field_error,
    ideal_device,
    vr_controller,
)

__all__ = [
    "Field",
    "Schema",
    "Config",
    "TOP",
    "FLOATS",
    "STRS",
    "positive",
    "nonnegative",
    "unit",
    "unit_list",
    "one_of",
    "vec3",
    "float_table",
    "range_check",
    "operator_table",
    "DEMOS",
    "MODEL_PATH",
    "BUILDER",
    "SWEEP",
    "TUNE",
    "DEVICES",
    "DEVICE_KEYS",
    "load",
    "loads",
    "validate",
    "schema_of",
    "shipped",
    "shipped_path",
    "describe",
    "operator_params",
    "device_params",
    "parse_set",
    "apply_sets",
    "to_toml",
    "import_object",
]


class Field(NamedTuple):
    """One config key: its type (int, float, str, bool, dict, ``FLOATS`` or ``STRS``), default, an
    optional check(value) -> error text or None, a help text, and path: a file path, relative to
    the config file's folder."""

    type: Any
    default: Any
    check: Callable | None = None
    help: str = ""
    path: bool = False


FLOATS = "list of float"
STRS = "list of str"


# ----------------------------------------------------------------------------- checks of a Field


def positive(v: float) -> str | None:
    return None if v > 0 else "expected > 0"


def nonnegative(v: float) -> str | None:
    return None if v >= 0 else "expected >= 0"


def unit(v: float) -> str | None:
    return None if 0 <= v <= 1 else "expected a value in [0, 1]"


def unit_list(v: Sequence[float]) -> str | None:
    if not v:
        return "expected a non-empty list"
    return None if all(0 <= x <= 1 for x in v) else "expected values in [0, 1]"


def one_of(*choices: Any) -> Callable[[Any], str | None]:
    """The check of a key that takes one of choices."""

    def check(v):
        return None if v in choices else f"expected one of {choices}, got {v!r}"

    return check


def vec3(v: Sequence[float]) -> str | None:
    return None if len(v) == 3 else f"expected 3 values (x, y, z), got {len(v)}"


def float_table(v: Mapping) -> str | None:
    bad = [k for k, x in v.items() if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)]
    if bad:
        return f"expected a table of finite floats, got non-numbers for {bad}"
    bad = [k for k in v if not str(k).isidentifier()]
    return f"expected identifiers as names, got {bad}" if bad else None


def range_check(params_type: type, name: str) -> Callable[[Any], str | None]:
    """The config check of an operator / device field: its one range in ``jaxtele.sim.params.RANGES``."""
    return lambda v: field_error(params_type, name, v)


# ----------------------------------------------------------------------------- the schema

TOP = {
    "experiment": Field(str, None, None, "a built-in experiment or 'package.module:RECIPE'"),
    "name": Field(str, None),
    "description": Field(str, ""),
    "seed": Field(int, 0, nonnegative),
    "n_trials": Field(int, 1000, positive),
    "batch_size": Field(int, 256, positive),
    "physics": Field(str, "auto", one_of("auto", *PHYSICS), "auto: mjx on an accelerator, kinematic on a CPU"),
    "n_steps": Field(int, 0, nonnegative),
}
"""The top-level keys of every experiment's config."""

_PY_TYPES = {float: float, int: int, str: str, bool: bool, dict: Mapping, FLOATS: tuple, STRS: tuple}


class Schema(Mapping):
    """An experiment's config schema: {table: {key: Field}} (a read-only mapping), besides the
    top-level keys (``TOP``) every config has. name: the experiment's (names the tables' types).

    ``extend({table: {key: Field}}, name=...)`` is a new schema with those keys added to (or
    replacing the same keys of) its tables, new tables added: how an experiment of one's own builds
    on a built-in one's. ``table_type(table)`` is the frozen dataclass of a table (its fields typed
    by the schema); ``path_keys``: the (table, key) of the keys holding file paths.
    """

    def __init__(self, name: str, tables: Mapping):
        if not isinstance(name, str) or not name:
            raise ValueError(f"Schema name: expected a non-empty str, got {name!r}")
        if not isinstance(tables, Mapping):
            raise ValueError(f"Schema {name!r} tables: expected {{table: {{key: Field}}}}, got {type(tables).__name__}")
        out = {}
        for table, fields in tables.items():
            if not isinstance(table, str) or not table.isidentifier() or table in TOP:
                raise ValueError(
                    f"Schema {name!r}: table {table!r}: expected an identifier that is not a "
                    f"top-level key ({', '.join(TOP)})"
                )
            if not isinstance(fields, Mapping):
                raise ValueError(f"Schema {name!r}: [{table}]: expected {{key: Field}}, got {type(fields).__name__}")
            for key, field in fields.items():
                if not isinstance(key, str) or not key.isidentifier():
                    raise ValueError(f"Schema {name!r}: [{table}] {key!r}: expected an identifier")
                if not isinstance(field, Field) or field.type not in _PY_TYPES:
                    raise ValueError(
                        f"Schema {name!r}: [{table}] {key}: expected a Field of type {tuple(_PY_TYPES)}, got {field!r}"
                    )
            out[table] = dict(fields)
        self.name = name
        self._tables = out
        self._types: dict = {}

    def __getitem__(self, table):
        return types.MappingProxyType(self._tables[table])

    def __iter__(self):
        return iter(self._tables)

    def __len__(self):
        return len(self._tables)

    # identity: the checks are functions, so two schemas are the same only when they are one
    __eq__ = object.__eq__
    __hash__ = object.__hash__

    def __repr__(self):
        return f"Schema({self.name!r}, tables {list(self._tables)})"

    def extend(self, tables: Mapping, name: str | None = None) -> Schema:
        """A new schema: this one's tables with ``tables``' keys added (or replaced), new tables added."""
        if not isinstance(tables, Mapping):
            raise ValueError(f"tables: expected {{table: {{key: Field}}}}, got {type(tables).__name__}")
        merged = {t: dict(f) for t, f in self._tables.items()}
        for t, fields in tables.items():
            if not isinstance(fields, Mapping):
                raise ValueError(f"tables[{t!r}]: expected {{key: Field}}, got {type(fields).__name__}")
            merged.setdefault(t, {}).update(fields)
        return Schema(self.name if name is None else name, merged)

    @property
    def path_keys(self) -> tuple:
        return tuple((t, k) for t, fields in self._tables.items() for k, f in fields.items() if f.path)

    def table_type(self, table: str) -> type:
        """The frozen dataclass of one table (fields typed by the schema; one class per schema)."""
        if table not in self._types:
            words = "".join(c if c.isalnum() else "_" for c in f"{self.name}_{table}").split("_")
            self._types[table] = dataclasses.make_dataclass(
                "".join(p.capitalize() for p in words) + "Table",
                [(k, _PY_TYPES[f.type]) for k, f in self._tables[table].items()],
                frozen=True,
            )
        return self._types[table]


def schema_of(experiment: str, base_dir: str = "", *, where: str = "experiment") -> Schema:
    """The config schema of an experiment (``jaxtele.engine.registry.schema``): a built-in name (its
    schema module, the recipe not imported) or an import path ``"package.module:RECIPE"`` (the
    recipe's, its module found in base_dir too)."""
    schema = registry.schema(experiment, base_dir=base_dir, where=where)
    if not isinstance(schema, Schema):
        raise ValueError(
            f"{where}: the recipe {experiment!r} brings no config schema (Recipe.schema: expected a "
            f"jaxtele.engine.config.Schema, got {type(schema).__name__})"
        )
    return schema


# ----------------------------------------------------------------------------- blocks of schemas: the tables
# the machinery of jaxtele reads (the pipeline, sweeps, tuning), the same in every experiment

DEVICE_KEYS = ("vr_mapping", "mapping_gamma", "mirror")
"""``DeviceParams`` fields set in [operator] on top of the named device (defaults: off)."""

DEVICES = {"vr_controller": vr_controller, "depth_camera": depth_camera, "ideal": ideal_device}


def operator_table(device: str = "vr_controller") -> dict:
    """The [operator] table: every ``OperatorParams`` field (its default there, its range in
    ``jaxtele.sim.params.RANGES``), the input ``device`` (default: device) and the ``DEVICE_KEYS``."""
    fields = {
        name: Field(float, float(default), range_check(OperatorParams, name))
        for name, default in zip(OperatorParams._fields, OperatorParams())
    }
    fields["device"] = Field(str, device, one_of(*DEVICES), "the input device model (jaxtele.sim.operators)")
    for name in DEVICE_KEYS:
        fields[name] = Field(
            float,
            float(getattr(DeviceParams(), name)),
            range_check(DeviceParams, name),
            f"DeviceParams.{name} of the device (jaxtele.sim.operators)",
        )
    return fields


DEMOS = {
    "n_demos": Field(int, 15, positive, "demonstrations recorded by the noise-free operator"),
    "physics": Field(str, "kinematic", one_of(*PHYSICS)),
    "path": Field(
        str, "", None, "an npz of demonstrations (jaxtele.demos/1) to fit instead of recording them", path=True
    ),
}
"""[demos] of the experiments that record demonstrations (``jaxtele.recipes.builders.record_demos``)."""

MODEL_PATH = {
    "path": Field(str, "", None, "a saved model (a run folder or its model/ checkpoint) instead of fitting", path=True)
}
"""[model] path (``jaxtele.engine.pipeline.fit``)."""

BUILDER = {
    "builder": Field(str, "", None, "'package.module:function' or a built-in name; empty: the experiment's"),
    "params": Field(dict, {}, float_table, "extra float parameters of the builder (traced, by name)"),
}
"""[predictor] / [arbiter] builder and params (``jaxtele.engine.pipeline.builders_of``, ``parameters``)."""

_SMOOTH = {
    "path_weight": Field(float, 0.0, nonnegative, "cost = completion_time + path_weight * path_length"),
}

SWEEP = {
    **_SMOOTH,
    "mode": Field(
        str,
        "grid",
        one_of("grid", "random"),
        "grid: the product of every parameter's values; random: n_points points of the design in [low, high]",
    ),
    "design": Field(
        str,
        "sobol",
        one_of("sobol", "lhs", "uniform"),
        "random mode: scrambled Sobol, Latin hypercube (scipy.stats.qmc) or independent uniform draws",
    ),
    "n_points": Field(int, 100, positive, "random mode: parameter points"),
    "n_trials": Field(int, 256, positive, "trials per point (the same trials at every point)"),
    "chunk": Field(int, 4096, positive, "trial evaluations per compiled call (a multiple of the devices)"),
    "metric": Field(str, "cost", None, "the metric that ranks the points and colours the heatmaps"),
    "params": Field(dict, {}, None, "name = {low, high, n} (grid), {low, high} (random) or {values = [...]}"),
}
"""[sweep] (``jaxtele.studies.sweep``)."""

TUNE = {
    **_SMOOTH,
    "params": Field(dict, {}, None, "name = {low, high}: tuned within these bounds from the config's value"),
    "optimizer": Field(str, "adam", one_of("adam", "sgd"), "optax optimiser"),
    "learning_rate": Field(float, 0.05, positive, "in units of each parameter's range (high - low)"),
    "steps": Field(int, 40, positive, "optimiser steps"),
    "batch": Field(int, 64, positive, "training trials per step (fresh trials each step)"),
    "n_test": Field(int, 1000, positive, "held-out trials for the hard metrics"),
    "checkpoint_every": Field(int, 5, positive, "steps between orbax checkpoints"),
    "sharpness": Field(float, 50.0, positive, "soft switches (jaxtele.methods.arbitration smooth=True)"),
    "gamma": Field(float, 1e-3, positive, "soft-DTW of the TP-HSMM predictor (m^2)"),
    "temperature": Field(float, 0.005, positive, "soft success margin (m)"),
    "belief_gradient": Field(
        bool,
        False,
        None,
        "differentiate through the belief's path dependence too "
        "(exact but explodes over long noisy loops; jaxtele.engine.pipeline)",
    ),
}
"""[tune] (``jaxtele.studies.tune``)."""


# ----------------------------------------------------------------------------- validation


def _type_name(v):
    return {bool: "bool", int: "int", float: "float", str: "str", list: "list", dict: "table"}.get(
        type(v), type(v).__name__
    )


def _coerce(where, key, field: Field, v):
    want = field.type
    if want is STRS:
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise ValueError(f"{where} {key}: expected list of str, got {_type_name(v)}")
        v = list(v)
    elif want is FLOATS:
        if not isinstance(v, list):
            raise ValueError(f"{where} {key}: expected list of float, got {_type_name(v)}")
        out = []
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ValueError(f"{where} {key}: expected list of float, got an element of type {_type_name(x)}")
            out.append(float(x))
        v = out
    elif want is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{where} {key}: expected float, got {_type_name(v)}")
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"{where} {key}: expected a finite float, got {v}")
    elif want is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{where} {key}: expected int, got {_type_name(v)}")
    elif not isinstance(v, want) or (want is not bool and isinstance(v, bool)):
        raise ValueError(f"{where} {key}: expected {want.__name__}, got {_type_name(v)}")
    if field.check is not None:
        msg = field.check(v)
        if msg:
            raise ValueError(f"{where} {key}: {msg}")
    return v


def _freeze_value(v):
    if isinstance(v, list):
        return tuple(_freeze_value(x) for x in v)
    if isinstance(v, dict):
        return FrozenMap((k, _freeze_value(x)) for k, x in v.items())
    return v


def _thaw_value(v):
    if isinstance(v, tuple):
        return [_thaw_value(x) for x in v]
    if isinstance(v, Mapping):
        return {k: _thaw_value(x) for k, x in v.items()}
    return v


@static_dataclass
class Config:
    """A validated config: frozen, typed, hashed by value (a static argument of jit).

    Top-level keys are attributes (``cfg.seed``, ``cfg.physics``); each table is a frozen
    dataclass attribute (``cfg.arbiter.alpha``, ``cfg.sweep.params``); lists are tuples and
    tables of tables ``FrozenMap``s. ``replace`` returns a new, re-validated config;
    ``as_dict`` the plain dict (results.json). ``source``: the file it came from; ``schema``: the
    ``Schema`` it was validated against (its experiment's).
    """

    experiment: str
    name: str
    description: str
    seed: int
    n_trials: int
    batch_size: int
    physics: str
    n_steps: int
    tables: FrozenMap
    source: str = dataclasses.field(default="config", compare=False)
    base_dir: str = dataclasses.field(default="", compare=False)
    schema: Any = dataclasses.field(default=None, compare=False, repr=False)

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        tables = object.__getattribute__(self, "tables")
        if name in tables:
            return tables[name]
        raise AttributeError(f"config of {self.experiment!r} has no key or table {name!r}")

    def as_dict(self) -> dict:
        """The config as plain TOML-like data: {key: value, table: {key: value}}."""
        out = {f: getattr(self, f) for f in TOP}
        for t, obj in self.tables.items():
            out[t] = {f.name: _thaw_value(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        return out

    def replace(self, **changes: Any) -> Config:
        """A new config with ``changes``: top-level keys (``physics="kinematic"``) or dotted table
        keys (``**{"arbiter.alpha": 0.3}``); validated like a file."""
        raw = self.as_dict()
        for key, value in changes.items():
            if "." in key:
                table, k = key.split(".", 1)
                if table not in raw:
                    raise ValueError(f"{self.source}: {key}: unknown table {table!r} (known: {', '.join(self.tables)})")
                raw[table][k] = _thaw_value(value)
            else:
                raw[key] = _thaw_value(value)
        return validate(raw, self.source, self.base_dir)


def validate(raw: dict, source: str = "config", base_dir: str | os.PathLike | None = None) -> Config:
    """Check a parsed config against the schema of the experiment it names (``schema_of``); returns
    the typed ``Config`` with the defaults filled in. source: the name used in error messages (the
    file name); base_dir: the folder relative paths (``Field.path``) are read from and a recipe's
    module may sit in (default: the working folder)."""
    if isinstance(raw, Config):
        raw = raw.as_dict()
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: expected a table, got {_type_name(raw)}")
    if "experiment" not in raw:
        raise ValueError(f"{source}: experiment: missing (expected a built-in experiment or 'package.module:RECIPE')")
    base_dir = os.path.abspath(os.fspath(base_dir)) if base_dir else ""
    exp = _coerce(source + ":", "experiment", TOP["experiment"], raw["experiment"])
    schema = schema_of(exp, base_dir, where=f"{source}: experiment")
    out: dict = {}
    for key, value in raw.items():
        if key in TOP:
            out[key] = _coerce(source + ":", key, TOP[key], value)
        elif key in schema:
            if not isinstance(value, dict):
                raise ValueError(f"{source}: [{key}]: expected a table, got {_type_name(value)}")
            table = {}
            for k, v in value.items():
                if k not in schema[key]:
                    raise ValueError(f"{source}: [{key}] {k}: unknown key (known: {', '.join(schema[key])})")
                table[k] = _coerce(f"{source}: [{key}]", k, schema[key][k], v)
            out[key] = table
        else:
            raise ValueError(f"{source}: {key}: unknown key (known: {', '.join(list(TOP) + list(schema))})")
    for key, field in TOP.items():
        out.setdefault(key, copy.deepcopy(field.default))
    if out["name"] is None:
        out["name"] = Path(source).stem if source != "config" else exp
    tables = {}
    for section, fields in schema.items():
        table = out.pop(section, {})
        for k, field in fields.items():
            table.setdefault(k, copy.deepcopy(field.default))
            if field.path and table[k]:
                table[k] = os.path.join(base_dir or os.getcwd(), os.path.expanduser(table[k]))
        tables[section] = schema.table_type(section)(**{k: _freeze_value(table[k]) for k in fields})
    for section in ("predictor", "arbiter"):
        if section not in tables or "params" not in schema[section]:  # no builder's params (ear)
            continue
        clash = sorted(set(tables[section].params) & set(schema[section]))
        if clash:
            raise ValueError(
                f"{source}: [{section}] params: {clash} are keys of [{section}] itself; choose other names"
            )
    return Config(**{k: out[k] for k in TOP}, tables=FrozenMap(tables), source=source, base_dir=base_dir, schema=schema)


def loads(text: str, source: str = "config", base_dir: str | os.PathLike | None = None) -> Config:
    """Parse and validate TOML text (relative paths relative to base_dir, default the working folder)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{source}: not valid TOML: {e}") from None
    return validate(raw, source, base_dir)


def load(path_or_name: str | os.PathLike) -> Config:
    """Load a config from a TOML path, or a shipped config by name ("reach", "reach.toml")."""
    p = Path(os.fspath(path_or_name))
    if not p.is_file():
        stem = p.name[:-5] if p.name.endswith(".toml") else p.name
        if p.parent != Path(".") or os.sep in os.fspath(path_or_name):
            raise ValueError(f"config: no such file {os.fspath(path_or_name)!r}")
        p = shipped_path(stem)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(
            f"config: {p} is not a text file (byte {e.start} is not UTF-8); expected a TOML config"
        ) from None
    return loads(text, p.name, base_dir=p.parent if p.is_file() else None)


def describe(experiment: str, base_dir: str = "") -> str:
    """The keys of an experiment's config (a built-in name or an import path; ``schema_of``) with
    their types and defaults, as text."""
    lines = [f"{k} ({f.type.__name__ if isinstance(f.type, type) else f.type}) = {f.default!r}" for k, f in TOP.items()]
    for section, fields in schema_of(experiment, base_dir).items():
        lines.append(f"[{section}]")
        for k, f in fields.items():
            t = f.type.__name__ if isinstance(f.type, type) else f.type
            lines.append(f"  {k} ({t}) = {f.default!r}" + (f"   # {f.help}" if f.help else ""))
    return "\n".join(lines)


def operator_params(cfg: Config) -> OperatorParams:
    """The ``OperatorParams`` of a config's [operator] table (the defaults where it has none: an
    experiment whose loop has no simulated operator of ``jaxtele.sim.operators``, ear)."""
    if "operator" not in cfg.tables:
        return OperatorParams()
    return OperatorParams(**{k: getattr(cfg.operator, k) for k in OperatorParams._fields})


def device_params(cfg: Config) -> DeviceParams:
    """The ``DeviceParams`` named by [operator] device, with [operator]'s vr_mapping, mapping_gamma
    and mirror."""
    return DEVICES[cfg.operator.device]()._replace(**{k: getattr(cfg.operator, k) for k in DEVICE_KEYS})


def parse_set(text: str) -> tuple[str, Any]:
    """A command-line override ``"table.key=value"`` (or ``"key=value"`` for a top-level key) ->
    (key, value): the value read as a TOML value (``0.3``, ``true``, ``[0.1, 0.2]``, ``"x"``), else
    taken as a string (``arbiter.method=step``)."""
    if not isinstance(text, str) or "=" not in text:
        raise ValueError(f"--set: expected KEY=VALUE (e.g. arbiter.alpha=0.3), got {text!r}")
    key, value = (t.strip() for t in text.split("=", 1))
    if not key or any(not part.isidentifier() for part in key.split(".")):
        raise ValueError(f"--set: expected a key like arbiter.alpha or seed, got {key!r}")
    try:
        return key, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value


def apply_sets(cfg: Config, sets: Iterable[str] | None) -> Config:
    """cfg with the ``--set`` overrides (strings "key=value", in order); validated like a file. A
    key into a table of tables (``sweep.params.x``, ``arbiter.params.gain``) sets that entry."""
    changes: dict = {}
    for text in sets or ():
        key, value = parse_set(text)
        parts = key.split(".")
        if len(parts) > 2:
            table, sub, rest = parts[0], parts[1], ".".join(parts[2:])
            current = changes.get(f"{table}.{sub}")
            if current is None:
                current = _thaw_value(getattr(getattr(cfg, table), sub)) if table in cfg.tables else {}
            if not isinstance(current, dict):
                raise ValueError(f"--set {key}: [{table}] {sub} is not a table")
            current[rest] = value
            changes[f"{table}.{sub}"] = current
        else:
            changes[key] = value
    return cfg.replace(**changes) if changes else cfg


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise ValueError(f"value: {v!r} has no TOML form")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "a").replace("-", "a").isalnum() else json.dumps(k)


def to_toml(cfg: Config) -> str:
    """The config as TOML text (every key, defaults filled in); ``loads(to_toml(cfg)) == cfg``."""
    d = cfg.as_dict()
    lines = [f"{k} = {_toml_value(d[k])}" for k in TOP]
    for table, values in d.items():
        if table in TOP:
            continue
        lines.append(f"\n[{table}]")
        for k, v in values.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"
