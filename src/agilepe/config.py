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


def _number(x: float) -> str:
    """A range limit as written: 1048576 and 0.5 as they are, 10**13 as 1e+13."""
    if float(x).is_integer() and abs(x) < 1e12:
        return str(int(x))
    return f"{x:g}"


def range_text(lo, hi, lo_open=False, hi_open=False) -> str:
    """An allowed range in interval notation, as every message and `agilepe config` show it."""
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    lo_s = "-inf" if lo is None else _number(lo)
    hi_s = "inf" if hi is None else _number(hi)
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
        if isinstance(value, float) and value.is_integer() and abs(value) < 2**63:
            return int(value)  # 1e6 written as a float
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
                    f"{range_text(lo, hi, lo_open, hi_open)}"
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


def _unknown(prefix: str, key: str, names: set[str]) -> ConfigError:
    """ "unknown field" with the nearest allowed name and the whole list."""
    import difflib

    near = difflib.get_close_matches(key, sorted(names), n=1)
    hint = f" (did you mean {prefix}{near[0]}?)" if near else ""
    return ConfigError(
        f"unknown field {prefix}{key}{hint}; allowed fields"
        f"{' of ' + prefix.rstrip('.') if prefix else ''}: {', '.join(sorted(names))}"
    )


def from_dict(cls: type[C], data: dict, prefix: str = "") -> C:
    """Build a config from a (possibly partial) nested mapping; unknown keys are errors."""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'} must be a mapping, got {data!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names, key=str)
    if unknown:
        raise _unknown(prefix, str(unknown[0]), names)
    added = getattr(cls, "STORED_BEFORE", {})
    if added and names - set(added) <= set(data):  # a complete mapping written before them
        data = {**added, **data}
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


SECTIONS: dict[str, tuple[str, ...]] = {
    "league": (),
    "train": ("train",),
    "env": ("train", "env"),
    "sim": ("train", "env", "sim"),
}
"""The one config tree and where each command's config sits in it.

The root is a league's config (`agilepe league`, `agilepe demo`); `train` is a training run's
(`agilepe train`; its run's config.yaml), `train.env` the environment's (`agilepe eval`,
`replay`), `train.env.sim` the simulator's (`agilepe fly`). Every field has one full path from
the root, e.g. `train.env.sim.actuator.thrust_delay`, which every command accepts; a command
refuses a path relative to its own section and names the full one to give instead
(`require_full_paths`). Python callers of `override` and `load_config` may still give paths
relative to the config object they pass.
"""


def require_full_paths(assignments: list[str], section: tuple[str, ...], cls: type) -> list[str]:
    """The command line's `--set` items, each checked to name its field by the full tree path.

    A path relative to the command's section (`actuator.thrust_delay` for fly) is refused with
    the full path to give instead: each field has one path, the same for every command.
    Malformed items pass through, for `override` to name what is wrong with them.
    """
    head = ".".join(section)
    for item in assignments:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not section or not sep or not key or any(not p for p in key.split(".")):
            continue
        if key.startswith(head + "."):
            continue
        rel = rebase(key, section, cls)  # a path outside the section is refused here
        if _resolves(cls, rel):
            raise ConfigError(
                f"--set {key}: give the field's full path, --set {full_path(rel, section)}="
                f"{raw} (each field has one path, the same in every command; "
                f"`agilepe config {section[-1]}` lists them)"
            )
        override(cls(), [f"{full_path(rel, section)}={raw}"], section)  # names what is unknown
    return assignments


def _resolves(cls: type, path: str) -> bool:
    """Whether a dotted path names a field (a value or a section) of config class `cls`."""
    for part in path.split("."):
        if not dataclasses.is_dataclass(cls) or part not in {
            f.name for f in dataclasses.fields(cls)
        }:
            return False
        cls = typing.get_type_hints(cls)[part]
    return True


def full_path(path: str, section: tuple[str, ...]) -> str:
    """The full tree path of a field given relative to `section`."""
    return ".".join([*section, path]) if path else ".".join(section)


def rebase(path: str, section: tuple[str, ...], cls: type) -> str:
    """A dotted field path as the config class of `section` sees it (see `SECTIONS`)."""
    parts = path.strip().split(".")
    names = {f.name for f in dataclasses.fields(cls)}
    if parts[0] in names or not section:
        return ".".join(parts)
    for k in range(len(section)):  # rooted at section[:k]: the path starts with section[k:]
        rest = section[k:]
        if tuple(parts[: len(rest)]) == rest and len(parts) > len(rest):
            return ".".join(parts[len(rest) :])
    if parts[0] in section:  # a path of the tree outside this command's section
        where = ".".join(section)
        raise ConfigError(
            f"field {path} is outside this command's config: it reads only {where}.* "
            f"(give fields as {where}.FIELD)"
        )
    return ".".join(parts)  # an unknown name: override says so


def read_yaml(path: str | Path) -> dict:
    """The mapping in a YAML file; every way reading it can fail is a ConfigError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path}: is a folder, not a YAML file") from None
    except UnicodeDecodeError:
        raise ConfigError(
            f"config file {path}: not a text file (not UTF-8); expected YAML"
        ) from None
    except OSError as e:
        raise ConfigError(f"config file {path}: cannot be read ({e.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file must hold a mapping of fields, got {data!r}")
    return data


def section_data(data: dict, cls: type, section: tuple[str, ...] = ()) -> dict:
    """The part of a config mapping that belongs to `cls` at `section` of the tree.

    A file written for the command's own section is used as it is; a file of a section above
    it (a run's config.yaml, a league.yaml) contributes its sub-mapping for `section`.
    """
    names = {f.name for f in dataclasses.fields(cls)}
    if set(data) <= names or not section:
        return data
    for k in range(len(section) - 1, -1, -1):
        sub: Any = data
        for part in section[k:]:
            sub = sub.get(part) if isinstance(sub, dict) else None
        if isinstance(sub, dict):
            return sub
    return data


def load_yaml(cls: type[C], path: str | Path, section: tuple[str, ...] = ()) -> C:
    """Load and validate a config of type `cls` from a YAML file (missing fields keep defaults).

    With `section`, a file of a larger config that holds this section is accepted too.
    """
    data = section_data(read_yaml(path), cls, section)
    try:
        return from_dict(cls, data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def dump_yaml(cfg: Any, path: str | Path) -> None:
    """Write a config as YAML (round-trips through :func:`load_yaml`)."""
    Path(path).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))


def _value(raw: str) -> Any:
    """A --set value: YAML, with plain numbers such as 1e6 or nan read as numbers."""
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as e:
        raise ConfigError(f"value {raw!r} is not valid YAML: {e}") from None
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def split_assignment(item: str) -> tuple[str, str]:
    """`a.b.c=value` → ("a.b.c", "value"), the path stripped; a clear error for anything else."""
    if "=" not in item:
        raise ConfigError(f"override {item!r} must look like field.path=value")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key or any(not p for p in key.split(".")):
        raise ConfigError(f"override {item!r}: the field path is empty or has an empty part")
    return key, raw


def override(cfg: C, assignments: list[str], section: tuple[str, ...] = ()) -> C:
    """Apply `a.b.c=value` overrides (values parsed as YAML) and revalidate.

    Paths are relative to `cfg`, or (with `section`, see `SECTIONS`) full tree paths.
    """
    data = to_dict(cfg)
    root = full_path("", section) + "." if section else ""  # messages name full tree paths
    for item in assignments:
        key, raw = split_assignment(item)
        key = rebase(key, section, type(cfg))
        node = data
        cls: Any = type(cfg)
        prefix = root
        parts = key.split(".")
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                names = {f.name for f in dataclasses.fields(cls)}
                if p in names:
                    raise ConfigError(f"{prefix}{p} is a value, not a section: --set {prefix}{p}=…")
                raise _unknown(prefix, p, names)
            cls = typing.get_type_hints(cls)[p]
            node = node[p]
            prefix += p + "."
        if parts[-1] not in node:
            names = {f.name for f in dataclasses.fields(cls)}
            raise _unknown(prefix, parts[-1], names)
        if isinstance(node[parts[-1]], dict):
            raise ConfigError(
                f"{root}{key} is a section, not a value: set one of its fields, e.g. "
                f"--set {root}{key}.{next(iter(node[parts[-1]]))}=…"
            )
        node[parts[-1]] = _value(raw)
    return from_dict(type(cfg), data, prefix=root)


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
