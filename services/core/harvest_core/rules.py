"""What a config field allows, declared on its type and checked on construction (the config idiom; loading is
:mod:`harvest_core.config`, which re-exports these).

``rate_hz: Annotated[float, Range(gt=0)] = 10.0``: :class:`Range`, :class:`OneOf`, :class:`Vec` and
:class:`Check` are the rules; :func:`check_fields` applies them in field order (a dataclass deriving from
:class:`Checked` calls it on construction) and raises :class:`ConfigError` naming the field, the bad value and
what is allowed. Depends on nothing but the errors: the simulator's render worker and the Zenoh settings use it
without the loader.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any

from .errors import ConfigError

__all__ = [
    "FRACTION",
    "KEY_CHUNK",
    "NON_NEGATIVE",
    "POSITIVE",
    "UNIT",
    "Check",
    "Checked",
    "FieldRule",
    "Interval",
    "OneOf",
    "Range",
    "Vec",
    "check_fields",
    "field_rules",
    "vec",
]


def _num(v: float) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


@dataclass(frozen=True)
class Range:
    """A number's allowed interval; a bound left ``None`` is open (``gt``/``lt`` exclude it, ``ge``/``le`` do not).
    On a list or tuple field, every item. ``None`` (an optional field left unset) passes."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def allowed(self) -> str:
        low = f"[{_num(self.ge)}" if self.ge is not None else f"({_num(self.gt)}" if self.gt is not None else ""
        high = f"{_num(self.le)}]" if self.le is not None else f"{_num(self.lt)})" if self.lt is not None else ""
        if low and high:
            return f"in {low}, {high}"
        if low:
            return (">= " if self.ge is not None else "> ") + low[1:]
        return ("<= " if self.le is not None else "< ") + high[:-1]

    def contains(self, v: float) -> bool:
        return (
            (self.ge is None or v >= self.ge)
            and (self.gt is None or v > self.gt)
            and (self.le is None or v <= self.le)
            and (self.lt is None or v < self.lt)
        )

    def __call__(self, name: str, value: Any) -> Any:
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, numbers.Real):  # numpy's numbers are Real too
                raise ConfigError(name, f"{v!r} must be a number {self.allowed()}")
            if not self.contains(float(v)):
                raise ConfigError(name, f"{v!r} must be {self.allowed()}")
        return value


POSITIVE = Range(gt=0)
NON_NEGATIVE = Range(ge=0)
FRACTION = Range(gt=0, le=1)  # (0, 1]
UNIT = Range(ge=0, le=1)  # [0, 1]


@dataclass(frozen=True)
class OneOf:
    """A string (or every item of a list of strings) out of ``choices``; ``empty`` also allows ""; ``upper``
    compares and stores it upper-cased, ``lower`` lower-cased."""

    choices: tuple[str, ...]
    empty: bool = False
    upper: bool = False
    lower: bool = False

    def _fold(self, v: Any) -> Any:
        if isinstance(v, str):
            return v.upper() if self.upper else v.lower() if self.lower else v
        return v

    def __call__(self, name: str, value: Any) -> Any:
        many = isinstance(value, (list, tuple))
        items = [self._fold(v) for v in (value if many else [value])]
        for given, v in zip(value if many else [value], items, strict=True):
            if v not in self.choices and not (self.empty and v == ""):
                raise ConfigError(name, f"{given!r} must be one of {', '.join(map(str, self.choices))}")
        if not many:
            return items[0]
        return type(value)(items)


@dataclass(frozen=True)
class Vec:
    """``n`` finite numbers, stored as a tuple of floats; ``empty`` also allows ``()`` (e.g. "computed")."""

    n: int
    empty: bool = False

    def __call__(self, name: str, value: Any) -> tuple[float, ...]:
        return vec(name, value, self.n, self.empty)


@dataclass(frozen=True)
class Interval:
    """A (min, max) pair with ``low <= min <= max <= high``."""

    low: float
    high: float

    def __call__(self, name: str, value: Any) -> Any:
        ok = len(value) == 2 and self.low <= value[0] <= value[1] <= self.high
        if not ok:
            raise ConfigError(
                name, f"{tuple(value)!r} must be a (min, max) pair in [{_num(self.low)}, {_num(self.high)}]"
            )
        return value


@dataclass(frozen=True)
class Check:
    """Any other rule on one field's value: ``test(value)`` is true when it is allowed, ``allowed`` says what is."""

    test: Callable[[Any], bool]
    allowed: str

    def __call__(self, name: str, value: Any) -> Any:
        if not self.test(value):
            raise ConfigError(name, f"{value!r} must be {self.allowed}")
        return value


def vec(name: str, value: Any, n: int, empty: bool = False) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats, or ConfigError naming ``name``."""
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(name, f"expected {n} numbers, got {value!r}") from None
    if empty and not out:
        return out
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ConfigError(name, f"expected {n} finite numbers, got {value!r}")
    return out


def _key_chunk(v: Any) -> bool:
    return bool(v) and "/" not in v and "*" not in v


KEY_CHUNK = Check(_key_chunk, "a non-empty key chunk (no '/' or '*')")
FieldRule = Range | OneOf | Vec | Interval | Check


_RULES: dict[type, tuple[tuple[str, tuple[FieldRule, ...]], ...]] = {}


def _rules(cls: type) -> tuple[tuple[str, tuple[FieldRule, ...]], ...]:
    """(field name, its rules) of every field of ``cls`` that declares some, in field order; computed once."""
    if cls not in _RULES:
        # localns given: the names (and a lambda's globals) are the defining module's, not the class namespace's
        hints = typing.get_type_hints(cls, include_extras=True, localns={})
        out = []
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if typing.get_origin(tp) is Annotated:
                rules = tuple(m for m in tp.__metadata__ if isinstance(m, (Range, OneOf, Vec, Interval, Check)))
                if rules:
                    out.append((f.name, rules))
        _RULES[cls] = tuple(out)
    return _RULES[cls]


def check_fields(obj: Any, prefix: str = "") -> None:
    """Check (and normalise: :class:`Vec`, :class:`OneOf` folding) every field against its declared rules, in
    field order; raises ConfigError naming the first field that breaks one (``prefix`` + its name: a table
    whose owner checks it, e.g. ``check_fields(pose, f"poses[{i}].")``)."""
    for name, rules in _rules(type(obj)):
        value = getattr(obj, name)
        for rule in rules:
            value = rule(prefix + name, value)
        object.__setattr__(obj, name, value)


def field_rules(cls: type) -> dict[str, tuple[FieldRule, ...]]:
    """The declared rules of ``cls``'s own fields (not nested tables'), by field name."""
    return dict(_rules(cls))


@dataclass
class Checked:
    """Base of a config dataclass (a nested table too) whose fields declare their rules: checked on construction.
    A subclass with its own ``__post_init__`` calls ``super().__post_init__()`` first."""

    def __post_init__(self) -> None:
        check_fields(self)
