"""Typed service configuration: defaults, then a TOML file, then environment, then CLI flags.

A service config is a dataclass deriving from :class:`ServiceConfig`. A field's allowed values are declared on
its type, ``Annotated[float, Range(ge=0.05, le=10)]`` (also :class:`OneOf`, :class:`Vec`, :class:`Check`), and
checked on construction by :func:`check_fields` (a nested table derives from :class:`Checked`); the
:class:`ConfigError` names the field (its dotted path when loaded), the bad value and what is allowed. Only
rules between fields are written by hand in ``__post_init__``, after ``super().__post_init__()``. Nested
dataclasses are TOML tables; env vars are ``HARVEST_<SERVICE>__<FIELD>[__<SUBFIELD>]`` (upper case); CLI
overrides are ``field.sub=value`` strings.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tomllib
import types
import typing
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, TypeVar

from .errors import ConfigError
from .keys import DEFAULT_ROBOT
from .rules import (  # noqa: F401  (re-exported: the declarations are part of the config idiom)
    FRACTION,
    KEY_CHUNK,
    NON_NEGATIVE,
    POSITIVE,
    UNIT,
    Check,
    Checked,
    FieldRule,
    Interval,
    OneOf,
    Range,
    Vec,
    check_fields,
    field_rules,
    vec,
)
from .session import ZenohSettings

C = TypeVar("C")

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


@dataclass
class ServiceConfig(Checked):
    """Fields every service has."""

    robot_id: Annotated[str, KEY_CHUNK] = DEFAULT_ROBOT
    log_level: Annotated[str, OneOf(LOG_LEVELS, upper=True)] = "INFO"
    health_period_s: Annotated[float, POSITIVE] = 1.0
    # At start, wait this long for the router (it may boot later than the service); < 0: for ever, 0: fail.
    router_wait_s: float = -1.0
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)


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
    if tp is Path:
        if not isinstance(value, (str, Path)):
            raise ConfigError(name, f"expected a path, got {value!r}")
        return Path(value)
    return value


def _build(cls: type[C], values: Mapping[str, Any], prefix: str = "") -> C:
    types_ = _field_types(cls)
    unknown = set(values) - set(types_)
    if unknown:
        raise ConfigError(prefix + sorted(unknown)[0], f"unknown field; known: {', '.join(sorted(types_))}")
    kwargs = {k: _coerce(v, types_[k], prefix + k) for k, v in values.items()}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if required and f.init and f.name not in kwargs:
            raise ConfigError(prefix + f.name, "is required")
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
    base: Mapping[str, Any] | None = None,
) -> C:
    """Defaults < ``base`` (values a tool computed, e.g. from positional arguments) < TOML file < environment <
    ``overrides`` (``"a.b=value"``). Raises ConfigError."""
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
    tree = {**(base or {}), **tree}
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


# ---- CLI flags generated from the typed fields ------------------------------------------------------------
FLAG_DEST = "config_field:"  # argparse dest prefix of a generated flag: FLAG_DEST + "a.b"


def config_fields(cls: type, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted path, type, default) of every leaf field; nested dataclasses are walked, ``zenoh`` is not (its
    flags are harvest_core.session's)."""
    out: list[tuple[str, Any, Any]] = []
    types_ = _field_types(cls)
    for f in dataclasses.fields(cls):
        tp, path = types_[f.name], prefix + f.name
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            if tp is not ZenohSettings:
                out += config_fields(tp, path + ".")
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        out.append((path, tp, default))
    return out


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        return "LIST"
    if origin in (typing.Union, types.UnionType):
        return _type_name(next(a for a in typing.get_args(tp) if a is not type(None)))
    return {bool: "BOOL", int: "INT", float: "FLOAT", Path: "PATH"}.get(tp, "TEXT")


def field_help(cls: type, path: str) -> str:
    """The ``help`` metadata of a (dotted) field, or ""."""
    head, _, rest = path.partition(".")
    f = {f.name: f for f in dataclasses.fields(cls)}[head]
    if rest:
        return field_help(_field_types(cls)[head], rest)
    return str(f.metadata.get("help", ""))


def _is_required(cls: type, path: str) -> bool:
    head, _, rest = path.partition(".")
    f = {f.name: f for f in dataclasses.fields(cls)}[head]
    if rest:
        return _is_required(_field_types(cls)[head], rest)
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def add_config_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    aliases: Mapping[str, str] | None = None,
    exclude: Collection[str] = (),
    title: str = "config fields",
    description: str | None = "each overrides --config and HARVEST_<SERVICE>__<FIELD>; --set FIELD=VALUE does the same",
) -> None:
    """A flag per config field: ``--field-name`` (``--table.field-name`` when nested), plus the given
    ``aliases`` (flag name without dashes -> field path). Flags the parser has already, and the ``exclude``d
    field paths, are left to it. A field's ``help`` metadata is its flag's help. Values are parsed like
    environment values (``_coerce``): lists as ``a,b`` or JSON, booleans true/false (a bare boolean flag means
    true)."""
    by_path: dict[str, list[str]] = {}
    for alias, path in (aliases or {}).items():
        by_path.setdefault(path, []).append("--" + alias)
    known = {path for path, _, _ in config_fields(cls)}
    unknown = sorted(set(by_path) - known)
    if unknown:
        raise ConfigError(unknown[0], "flag alias for an unknown config field")
    group = parser.add_argument_group(title, description)
    taken = set(parser._option_string_actions)
    for path, tp, default in config_fields(cls):
        if path in exclude:
            continue
        names = [n for n in ["--" + path.replace("_", "-"), *by_path.get(path, [])] if n not in taken]
        if not names:
            continue
        if isinstance(default, (set, frozenset)):
            default = sorted(default)
        shown = ",".join(map(str, default)) if isinstance(default, (list, tuple)) else default
        text = field_help(cls, path)
        if _is_required(cls, path):
            text = f"{text or path} (required)"
        elif "default" not in text:
            text = f"{text or path} (default {shown!s})"
        extra: dict[str, Any] = {"nargs": "?", "const": "true"} if tp is bool else {}
        group.add_argument(
            *names,
            dest=FLAG_DEST + path,
            metavar=_type_name(tp),
            default=None,
            help=text,
            **extra,
        )


def overrides_from_flags(args: argparse.Namespace) -> list[str]:
    """``field=value`` overrides for the generated flags that were given, for :func:`load_config`."""
    return [
        f"{k[len(FLAG_DEST) :]}={v}" for k, v in sorted(vars(args).items()) if k.startswith(FLAG_DEST) and v is not None
    ]


def to_dict(config: Any) -> dict[str, Any]:
    return dataclasses.asdict(config)


def to_json(config: Any) -> str:
    return json.dumps(to_dict(config), indent=2, sort_keys=True, default=str)


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v and all(isinstance(x, str) for x in v):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_changes(config: Any) -> dict[str, Any]:
    """The fields (``zenoh.connect`` for a nested one) whose value differs from the config type's default, or
    every field where the type cannot be built with its defaults."""
    values = _flat(to_dict(config))
    try:
        defaults = _flat(to_dict(type(config)()))
    except Exception:  # a type with required fields, or defaults that do not validate here
        return values
    return {k: v for k, v in values.items() if k not in defaults or defaults[k] != v}


def config_summary(config: Any, most: int = 6) -> str:
    """One line for a start message: the config's short digest and what differs from the defaults (the full
    config is :func:`to_json`, logged at DEBUG, and ``--print-config``)."""
    import hashlib

    digest = hashlib.sha256(to_json(config).encode()).hexdigest()[:12]
    changes = config_changes(config)
    shown = ", ".join(
        f"{k}={str(v)!r}" if isinstance(v, Path) else f"{k}={v!r}" for k, v in list(changes.items())[:most]
    )
    more = f" and {len(changes) - most} more" if len(changes) > most else ""
    what = f"set: {shown}{more}" if changes else "all defaults"
    return f"config {digest} ({what})"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if dataclasses.is_dataclass(v):
        # an item of a list of tables (the harvester's scan poses): an inline table, as load_config reads it back
        return "{ " + ", ".join(f"{f.name} = {_toml_value(getattr(v, f.name))}" for f in dataclasses.fields(v)) + " }"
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
