"""Config validation helpers: every error names the offending field, so a bad config fails at start."""

from __future__ import annotations

from collections.abc import Sequence

from harvest_core.errors import ConfigError

__all__ = ["ConfigError", "require", "require_interval", "require_range"]


def require(condition: bool, field: str, message: str) -> None:
    if not condition:
        raise ConfigError(field, message)


def require_range(value: float, field: str, low: float, high: float) -> None:
    require(low <= value <= high, field, f"must be in [{low}, {high}], got {value!r}")


def require_interval(values: Sequence[float], field: str, low: float, high: float) -> None:
    """A (min, max) pair inside [low, high] with min <= max."""
    require(len(values) == 2, field, f"must be a (min, max) pair, got {values!r}")
    require(
        low <= values[0] <= values[1] <= high,
        field,
        f"must satisfy {low} <= min <= max <= {high}, got {tuple(values)!r}",
    )
