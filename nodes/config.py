"""Typed configs: YAML or dicts loaded onto dataclass schemas (in the spirit of Drake's yaml_load_typed).

A schema is a dataclass whose fields carry type hints and defaults (units in the field names
or comments). Loading refuses unknown keys, wrong types and missing required fields with a
one-line :class:`~mmpc.errors.ConfigError` naming the source, the key and what was expected.
Layers apply in this order: the schema's defaults, then each file, then command-line
``--set key.sub=value`` items (values parsed as YAML).

    params = load(PlantParams, layers=[("plant.yaml", load_yaml("plant.yaml")),
                                       ("--set", parse_set(["physics.dt_s=0.002"]))])
"""
from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Sequence, TypeVar, get_args, get_origin, overload

import yaml

from mmpc.errors import ConfigError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")
_MISSING = dataclasses.MISSING


# --------------------------------------------------------------------------- YAML
def load_yaml(path: str | Path) -> dict:
    """The mapping at the top of a YAML file (an empty file is ``{}``)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}:{where}: invalid YAML: {problem}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top, got {type(data).__name__}")
    return data


def parse_set(items: list[str] | tuple[str, ...], source: str = "--set") -> dict:
    """``["a.b=1", "c=[1, 2]"]`` -> ``{"a": {"b": 1}, "c": [1, 2]}`` (values parsed as YAML)."""
    out: dict = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"{source} '{item}': expected key=value (e.g. period_s=0.1)")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError:
            value = text
        node = out
        parts = name.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{source} '{item}': '{part}' is set both as a value and as a mapping")
        node[parts[-1]] = value
    return out


def deep_merge(base: Mapping, override: Mapping) -> dict:
    """``base`` updated by ``override``; mappings merge key by key, anything else is replaced."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


# --------------------------------------------------------------------------- typed loading
def load(cls: type[T], layers: Sequence[tuple[str, Mapping]] = ()) -> T:
    """An instance of dataclass ``cls``: defaults, then each ``(source, mapping)`` layer on top.

    Each layer is checked on its own (unknown keys and wrong types name that layer's source);
    missing required fields are reported against the last layer.
    """
    merged: dict = {}
    for source, data in layers:
        from_dict(cls, data, source=source, partial=True)
        merged = deep_merge(merged, data)
    return from_dict(cls, merged, source=layers[-1][0] if layers else cls.__name__)


@overload
def from_dict(cls: type[T], data: Any, *, source: str, prefix: str = "", partial: Literal[False] = False) -> T: ...


@overload
def from_dict(cls: type[T], data: Any, *, source: str, prefix: str = "", partial: bool) -> T | None: ...


def from_dict(cls: type[T], data: Any, *, source: str, prefix: str = "", partial: bool = False) -> T | None:
    """Build dataclass ``cls`` from a mapping, checking every key and type.

    ``partial``: only check what is there (no missing-field errors) and return None.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: {_where(prefix)}expected a mapping ({cls.__name__}), got {_show(data)}")
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for k in data:
        if k not in fields:
            known = ", ".join(fields) or "(none)"
            raise ConfigError(f"{source}: unknown key '{prefix}{k}' (expected one of: {known})")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = convert(data[name], hints[name], source=source, key=f"{prefix}{name}", partial=partial)
        elif not partial and f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError(f"{source}: missing key '{prefix}{name}' (expected {type_name(hints[name])})")
    if partial:
        return None
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a schema's own checks (__post_init__): say where
        text = str(exc)
        raise ConfigError(text if text.startswith(source) else f"{source}: {_where(prefix)}{text}") from None


def convert(value: Any, tp: Any, *, source: str, key: str, partial: bool = False) -> Any:
    """``value`` checked against (and converted to) type hint ``tp``; ConfigError naming ``key`` if not."""

    def fail() -> typing.NoReturn:
        raise ConfigError(f"{source}: key '{key}': expected {type_name(tp)}, got {_show(value)}")

    origin, args = get_origin(tp), get_args(tp)
    if tp is Any:
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source=source, prefix=f"{key}.", partial=partial)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        members = [a for a in args if a is not type(None)]
        for member in members:
            try:
                return convert(value, member, source=source, key=key, partial=partial)
            except ConfigError:
                if len(members) == 1 and isinstance(value, (Mapping, list, tuple)):
                    raise  # the inner error (e.g. an unknown key deeper down) says more
        fail()
    if origin is Literal:
        if value in args and not (isinstance(value, bool) and not any(isinstance(a, bool) for a in args)):
            return value
        fail()
    if tp is bool:
        return value if isinstance(value, bool) else fail()
    if tp is int:
        return value if isinstance(value, int) and not isinstance(value, bool) else fail()
    if tp is float:
        if isinstance(value, bool):
            fail()
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 as a string
            try:
                return float(value)
            except ValueError:
                fail()
        fail()
    if tp is str:
        return value if isinstance(value, str) else fail()
    if tp is Path:
        return Path(value) if isinstance(value, str) else fail()
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            fail()
    if origin in (list, tuple) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            fail()
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{source}: key '{key}': expected {len(args)} items ({type_name(tp)}), got {len(value)}")
            return tuple(convert(v, a, source=source, key=f"{key}[{i}]", partial=partial)
                         for i, (v, a) in enumerate(zip(value, args)))
        item_tp = args[0] if args else Any
        items = [convert(v, item_tp, source=source, key=f"{key}[{i}]", partial=partial) for i, v in enumerate(value)]
        return tuple(items) if (origin is tuple or tp is tuple) else items
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            fail()
        ktp, vtp = args if args else (Any, Any)
        return {convert(k, ktp, source=source, key=f"{key}.{k}"): convert(v, vtp, source=source, key=f"{key}.{k}", partial=partial)
                for k, v in value.items()}
    raise TypeError(f"config schema type {tp!r} of '{key}' is not supported")


def to_dict(obj: Any) -> Any:
    """A config instance as plain YAML/JSON-ready data (tuples and Paths become lists and str)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, float) and math.isinf(obj):
        return obj
    return obj


def type_name(tp: Any) -> str:
    """A short human name for a type hint: ``float``, ``list of float``, ``one of 'a', 'b'``."""
    origin, args = get_origin(tp), get_args(tp)
    if origin in (typing.Union, types.UnionType):
        names = [type_name(a) for a in args if a is not type(None)]
        return " or ".join(names) + (" or null" if type(None) in args else "")
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (list, tuple) and args:
        if origin is tuple and args[-1] is not Ellipsis:
            return f"[{', '.join(type_name(a) for a in args)}]"
        return f"list of {type_name(args[0])}"
    if origin is dict and args:
        return f"mapping of {type_name(args[1])}"
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return f"a mapping ({tp.__name__})"
    return getattr(tp, "__name__", str(tp))


def _hints(cls: type) -> dict:
    try:
        return typing.get_type_hints(cls)
    except Exception as exc:  # a schema bug, not a user error
        raise TypeError(f"cannot resolve the type hints of {cls.__name__}: {exc}") from exc


def _where(prefix: str) -> str:
    return f"key '{prefix[:-1]}': " if prefix else ""


def _show(value: Any) -> str:
    text = repr(value).replace("\n", " ")
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"
