"""Build frozen config dataclasses from their defaults, a YAML file and ``key=value`` overrides.

Defaults live in the dataclasses; YAML and overrides only change them. Each layer is checked
against the dataclass: an unknown key is an error that names the key and the allowed ones,
and values are coerced to the declared field types (``int``, ``float``, ``bool``, ``str``,
``Path``, ``Enum``, ``Literal``, ``X | None``, ``tuple[...]``, ``list[...]``, ``dict[...]``,
nested dataclasses).

A pipeline's config is one section per stage, keyed by stage name: the YAML file has one
top-level mapping per stage, and an override reads ``stage.field[.subfield]=value``.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

if TYPE_CHECKING:
    from .graph import Graph

__all__ = [
    "ConfigError",
    "apply_dict",
    "apply_overrides",
    "build_config",
    "default_configs",
    "load_configs",
    "load_yaml",
    "to_dict",
]

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or override does not fit the config dataclasses."""


def _field_types(cls: type) -> dict[str, Any]:
    """Resolved type of each init field (``get_type_hints`` handles string annotations)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def _allowed(cls: type) -> str:
    return ", ".join(_field_types(cls)) or "(none)"


# ---------------------------------------------------------------------------------------------
# Type coercion.


def coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` converted to type ``tp``, or ConfigError naming ``where``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any or tp is object:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return coerce(value, arg, where)
            except ConfigError:
                pass
        raise ConfigError(f"{where}: {value!r} fits none of {tp}")
    if origin is typing.Literal:
        if value in args:
            return value
        raise ConfigError(f"{where}: expected one of {list(args)}, got {value!r}")
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
            return tuple(coerce(v, a, f"{where}[{i}]") for i, (v, a) in
                         enumerate(zip(value, args, strict=True)))
        item_tp = args[0] if args else Any
        items = [coerce(v, item_tp, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        key_tp, val_tp = args if args else (Any, Any)
        return {coerce(k, key_tp, where): coerce(v, val_tp, f"{where}.{k}")
                for k, v in value.items()}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, Mapping):
            return apply_dict(tp(), value, where=f"{where}.")
        raise ConfigError(f"{where} is a config section ({tp.__name__}); give a mapping "
                          f"of its fields: {_allowed(tp)}")
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"{where}: expected an int, got {value!r}")
    if tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    if tp is Path:
        if isinstance(value, str | Path):
            return Path(value)
        raise ConfigError(f"{where}: expected a path, got {value!r}")
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        for member in tp:
            if value == member or value == member.value or value == member.name:
                return member
        raise ConfigError(f"{where}: expected one of {[m.value for m in tp]}, got {value!r}")
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise ConfigError(f"{where}: expected {tp}, got {value!r}")


# ---------------------------------------------------------------------------------------------
# Layers.


def apply_dict(cfg: T, data: Mapping[str, Any], where: str = "") -> T:
    """A copy of ``cfg`` with the (possibly nested, partial) mapping ``data`` applied."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or 'config'}: expected a mapping, got {data!r}")
    types_ = _field_types(type(cfg))
    changes = {}
    for key, value in data.items():
        if key not in types_:
            raise ConfigError(f"unknown config key '{where}{key}'; allowed keys: "
                              f"{_allowed(type(cfg))}")
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current) and isinstance(value, Mapping):
            # Partial update of a nested section keeps its other fields.
            changes[key] = apply_dict(current, value, where=f"{where}{key}.")
        else:
            changes[key] = coerce(value, types_[key], f"{where}{key}")
    return dataclasses.replace(cfg, **changes)


def _parse_raw(raw: str, tp: Any, where: str) -> Any:
    """Interpret the text of an override as a value of type ``tp``."""
    if tp is str or tp is Path:
        return coerce(raw, tp, where)  # "007" stays "007", "null" stays "null"
    try:
        parsed = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        parsed = raw
    try:
        return coerce(parsed, tp, where)
    except ConfigError:
        if parsed is not raw and isinstance(parsed, str | int | float | bool):
            try:  # e.g. "123" for an `int | str | None` field was read as int; try the text
                return coerce(raw, tp, where)
            except ConfigError:
                pass
        raise


def _set_path(cfg: T, keys: Sequence[str], raw: str, where: str) -> T:
    types_ = _field_types(type(cfg))
    key = keys[0]
    if key not in types_:
        raise ConfigError(f"unknown config key '{where}{key}'; allowed keys: "
                          f"{_allowed(type(cfg))}")
    tp = types_[key]
    current = getattr(cfg, key)
    if len(keys) == 1:
        if dataclasses.is_dataclass(current):
            raise ConfigError(f"'{where}{key}' is a config section; set one of its fields: "
                              f"{_allowed(type(current))}")
        return dataclasses.replace(cfg, **{key: _parse_raw(raw, tp, f"{where}{key}")})
    if current is None:  # an optional section that is off: start from its defaults
        sections = [a for a in typing.get_args(tp) if dataclasses.is_dataclass(a)]
        if not sections:
            raise ConfigError(f"'{where}{key}' is not a config section")
        current = sections[0]()
    if not dataclasses.is_dataclass(current):
        raise ConfigError(f"'{where}{key}' is a value, not a config section; "
                          f"use {where}{key}=VALUE")
    return dataclasses.replace(cfg, **{key: _set_path(current, keys[1:], raw, f"{where}{key}.")})


def apply_overrides(cfg: T, overrides: Sequence[str], where: str = "") -> T:
    """A copy of ``cfg`` with ``dotted.key=value`` strings applied, values typed by the fields."""
    for text in overrides:
        key, sep, raw = text.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {text!r} must look like key=value "
                              "(for example fit.iterations=50)")
        cfg = _set_path(cfg, key.strip().split("."), raw, where)
    return cfg


def build_config(cls: type[T], data: Mapping[str, Any] | None = None,
                 overrides: Sequence[str] = ()) -> T:
    """``cls()`` defaults, then the mapping ``data`` (e.g. a YAML section), then overrides."""
    cfg = cls()
    if data:
        cfg = apply_dict(cfg, data)
    return apply_overrides(cfg, overrides)


def to_dict(cfg: Any) -> Any:
    """Plain YAML/JSON data for a config (tuples -> lists, Paths -> str, enums -> value)."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, Mapping):
        return {str(k): to_dict(v) for k, v in cfg.items()}
    if isinstance(cfg, list | tuple):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, enum.Enum):
        return cfg.value
    if isinstance(cfg, Path):
        return str(cfg)
    return cfg


def load_yaml(path: Path) -> dict[str, Any]:
    """The top-level mapping of a YAML file (empty file -> {})."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping, got {type(data).__name__}")
    return data


# ---------------------------------------------------------------------------------------------
# Per-stage configs of a pipeline.


def default_configs(graph: Graph) -> dict[str, Any]:
    """``{stage name: config_cls()}`` for every stage of ``graph``."""
    return {stage.name: stage.config_cls() for stage in graph.stages}


def load_configs(graph: Graph, yaml_path: Path | None = None,
                 overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Stage configs: defaults, then the YAML file's sections, then ``stage.key=value``."""
    configs = default_configs(graph)
    if yaml_path is not None:
        for name, section in load_yaml(yaml_path).items():
            if name not in configs:
                raise ConfigError(f"unknown stage '{name}' in {yaml_path}; stages: "
                                  f"{', '.join(configs)}")
            configs[name] = apply_dict(configs[name], section or {}, where=f"{name}.")
    for text in overrides:
        name, dot, rest = text.partition(".")
        if not dot or name not in configs:
            raise ConfigError(f"override {text!r} must start with a stage name: "
                              f"{', '.join(configs)} (for example STAGE.FIELD=VALUE)")
        configs[name] = apply_overrides(configs[name], [rest], where=f"{name}.")
    return configs
