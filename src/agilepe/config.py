"""Validated, frozen configuration dataclasses, loadable from YAML.

Every config class in AgilePE is a frozen dataclass whose fields carry a docstring (the string
literal right after the field, CleanRL style) and, where a number has limits, an allowed range
declared with :func:`bounded`. Construction validates every field, so a bad value fails at load
time with a message that names the field and its allowed range, never deep inside JAX.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import math
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

C = TypeVar("C")


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, or out of its allowed range."""


def bounded(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Any:
    """A dataclass field whose numeric value (or every element of a tuple) must lie in [lo, hi]."""
    return dataclasses.field(default=default, metadata={"range": (lo, hi, lo_open, hi_open)})


def choice(default: str, *options: str) -> Any:
    """A dataclass field whose string value must be one of `options`."""
    return dataclasses.field(default=default, metadata={"choices": options})


def nested(cls: type) -> Any:
    """A dataclass field holding a nested config, defaulting to `cls()`."""
    return dataclasses.field(default_factory=cls)


def _range_text(lo, hi, lo_open, hi_open) -> str:
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}"


def _in_range(x: float, lo, hi, lo_open, hi_open) -> bool:
    if not math.isfinite(x):
        return False
    if lo is not None and (x < lo or (lo_open and x == lo)):
        return False
    if hi is not None and (x > hi or (hi_open and x == hi)):
        return False
    return True


def _coerce(name: str, value: Any, tp: Any) -> Any:
    """Check `value` against the annotation `tp`, converting YAML-friendly forms (list→tuple)."""
    origin = typing.get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (tuple, list)):
            raise ConfigError(f"{name} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{name}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{name} must have {len(args)} entries, got {len(value)}")
        return tuple(_coerce(f"{name}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args)))
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(name, value, a)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{name}: bad value {value!r}")
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, dict):
            return from_dict(tp, value, prefix=f"{name}.")
        raise ConfigError(f"{name} must be a mapping of {tp.__name__} fields, got {value!r}")
    return value


def _check_field(name: str, value: Any, f: dataclasses.Field) -> None:
    if "range" in f.metadata:
        lo, hi, lo_open, hi_open = f.metadata["range"]
        items = value if isinstance(value, tuple) else (value,)
        for x in items:
            if not _in_range(float(x), lo, hi, lo_open, hi_open):
                raise ConfigError(
                    f"{name} = {value!r} is out of range: must be in "
                    f"{_range_text(lo, hi, lo_open, hi_open)}"
                )
    if "choices" in f.metadata and value not in f.metadata["choices"]:
        opts = ", ".join(f.metadata["choices"])
        raise ConfigError(f"{name} = {value!r} is not allowed: must be one of {opts}")


def validate(cfg: Any, prefix: str = "") -> None:
    """Check every field of a config dataclass (types, ranges, choices), recursively."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        name = prefix + f.name
        value = _coerce(name, getattr(cfg, f.name), hints[f.name])
        if value is not getattr(cfg, f.name):
            object.__setattr__(cfg, f.name, value)
        _check_field(name, value, f)
        if dataclasses.is_dataclass(value):
            validate(value, prefix=name + ".")
    check = getattr(cfg, "check", None)
    if check is not None:
        try:
            check()
        except ConfigError as e:
            raise ConfigError(f"{prefix}{e}") from None


class Validated:
    """Mixin: validate on construction. Subclasses may add `check()` for cross-field rules."""

    def __post_init__(self) -> None:
        validate(self)


def from_dict(cls: type[C], data: dict, prefix: str = "") -> C:
    """Build a config from a (possibly partial) nested mapping; unknown keys are errors."""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'} must be a mapping, got {data!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"unknown field {prefix}{unknown[0]}; allowed fields: {', '.join(sorted(names))}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(prefix + k, v, hints[k]) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as e:
        msg = str(e)
        raise ConfigError(msg if msg.startswith(prefix) else prefix + msg) from None


def to_dict(cfg: Any) -> dict:
    """Plain nested dict (tuples as lists) suitable for YAML or JSON."""

    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(cfg)


def load_yaml(cls: type[C], path: str | Path) -> C:
    """Load and validate a config of type `cls` from a YAML file (missing fields keep defaults)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    try:
        return from_dict(cls, data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def dump_yaml(cfg: Any, path: str | Path) -> None:
    """Write a config as YAML (round-trips through :func:`load_yaml`)."""
    Path(path).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))


def override(cfg: C, assignments: list[str]) -> C:
    """Apply `a.b.c=value` overrides (values parsed as YAML) and revalidate."""
    data = to_dict(cfg)
    for item in assignments:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like field.path=value")
        key, raw = item.split("=", 1)
        node = data
        parts = key.strip().split(".")
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                raise ConfigError(f"unknown field {key}")
            node = node[p]
        if parts[-1] not in node:
            raise ConfigError(f"unknown field {key}")
        node[parts[-1]] = yaml.safe_load(raw)
    return from_dict(type(cfg), data)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstring of every field of a dataclass, read from its source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = nxt.value.value.strip()
    return docs
