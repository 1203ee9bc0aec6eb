"""Typed service configuration: defaults, then a TOML file, then environment, then CLI flags.

A service config is a dataclass deriving from :class:`ServiceConfig` whose ``__post_init__`` validates its
own fields and raises :class:`ConfigError` naming the field. Nested dataclasses are TOML tables; env vars are
``HARVEST_<SERVICE>__<FIELD>[__<SUBFIELD>]`` (upper case); CLI overrides are ``field.sub=value`` strings.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from .errors import ConfigError
from .keys import DEFAULT_ROBOT
from .session import ZenohSettings

C = TypeVar("C")

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


@dataclass
class ServiceConfig:
    """Fields every service has."""

    robot_id: str = DEFAULT_ROBOT
    log_level: str = "INFO"
    health_period_s: float = 1.0
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)

    def __post_init__(self) -> None:
        if not self.robot_id or "/" in self.robot_id or "*" in self.robot_id:
            raise ConfigError("robot_id", f"'{self.robot_id}' must be a non-empty key chunk (no '/' or '*')")
        if self.log_level.upper() not in LOG_LEVELS:
            raise ConfigError("log_level", f"'{self.log_level}' is not one of {', '.join(LOG_LEVELS)}")
        self.log_level = self.log_level.upper()
        if not self.health_period_s > 0:
            raise ConfigError("health_period_s", "must be > 0")


def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _coerce(value: Any, tp: Any, name: str) -> Any:
    """Turn a TOML/env/CLI value into ``tp``; strings are parsed (env and CLI give strings)."""
    origin = typing.get_origin(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(name, f"expected a table, got {value!r}")
        return _build(tp, value, name + ".")
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() in ("", "none", "null")):
            return None
        return _coerce(value, args[0], name)
    if origin in (list, tuple):
        (inner, *_) = typing.get_args(tp) or (str,)
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                try:
                    value = json.loads(text)
                except json.JSONDecodeError as exc:
                    raise ConfigError(name, f"'{value}' is not a JSON list: {exc}") from exc
            else:
                value = [v for v in (p.strip() for p in text.split(",")) if v]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(name, f"expected a list, got {value!r}")
        items = [_coerce(v, inner, f"{name}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(name, f"expected true/false, got {value!r}")
    if tp in (int, float):
        if isinstance(value, bool):
            raise ConfigError(name, f"expected a number, got {value!r}")
        try:
            out = tp(value)
        except (TypeError, ValueError):
            raise ConfigError(name, f"expected {tp.__name__}, got {value!r}") from None
        if tp is int and isinstance(value, float) and not value.is_integer():
            raise ConfigError(name, f"expected an integer, got {value!r}")
        return out
    if tp is str:
        if not isinstance(value, (str, int, float)):
            raise ConfigError(name, f"expected a string, got {value!r}")
        return str(value)
    return value


def _build(cls: type[C], values: Mapping[str, Any], prefix: str = "") -> C:
    types_ = _field_types(cls)
    unknown = set(values) - set(types_)
    if unknown:
        raise ConfigError(prefix + sorted(unknown)[0], f"unknown field; known: {', '.join(sorted(types_))}")
    kwargs = {k: _coerce(v, types_[k], prefix + k) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if prefix and not exc.field.startswith(prefix):
            raise ConfigError(prefix + exc.field, str(exc).split(": ", 1)[1]) from None
        raise


def _set_path(tree: dict[str, Any], path: list[str], value: Any) -> None:
    node = tree
    for part in path[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(".".join(path), "is not a table")
    node[path[-1]] = value


def env_prefix(service: str) -> str:
    return f"HARVEST_{service.upper()}__"


def load_config(
    cls: type[C],
    service: str,
    toml_path: str | Path | None = None,
    overrides: list[str] | None = None,
    environ: Mapping[str, str] | None = None,
) -> C:
    """Defaults < TOML file < environment < ``overrides`` (``"a.b=value"``). Raises ConfigError."""
    tree: dict[str, Any] = {}
    if toml_path:
        path = Path(toml_path)
        if not path.is_file():
            raise ConfigError("--config", f"no such file: {path}")
        try:
            tree = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("--config", f"{path}: {exc}") from exc
        tree = tree.get(service, tree) if isinstance(tree.get(service), dict) else tree
    env = os.environ if environ is None else environ
    prefix = env_prefix(service)
    for key, value in sorted(env.items()):
        if key.startswith(prefix):
            _set_path(tree, [p.lower() for p in key[len(prefix) :].split("__")], value)
    for ov in overrides or []:
        if "=" not in ov:
            raise ConfigError(ov, "override must be FIELD=VALUE")
        key, value = ov.split("=", 1)
        _set_path(tree, key.strip().split("."), value)
    return _build(cls, tree)


def to_dict(config: Any) -> dict[str, Any]:
    return dataclasses.asdict(config)


def to_json(config: Any) -> str:
    return json.dumps(to_dict(config), indent=2, sort_keys=True, default=str)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if v is None:
        return '""'
    return json.dumps(str(v))


def to_toml(config: Any, table: str) -> str:
    """The config as a TOML file with one ``[table]`` (nested dataclasses as sub-tables) that load_config reads."""
    tables: list[str] = []

    def walk(obj: Any, name: str) -> None:
        lines = [f"[{name}]"]
        subs = []
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                subs.append((v, f"{name}.{f.name}"))
            elif isinstance(v, dict):
                continue
            else:
                lines.append(f"{f.name} = {_toml_value(v)}")
        tables.append("\n".join(lines))
        for v, n in subs:
            walk(v, n)

    walk(config, table)
    return "\n\n".join(tables) + "\n"
