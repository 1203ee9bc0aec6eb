"""The simulator's hand-written config rules (those between fields, or on a value no declaration says): ranges and
choices are declared on the fields (harvest_core.rules). Every error names the offending field, so a bad config
fails at start; the error is harvest_core's one ConfigError (a ValueError too, for the scene's callers)."""

from __future__ import annotations

from harvest_core.errors import ConfigError

__all__ = ["ConfigError", "require"]


def require(condition: bool, field: str, message: str) -> None:
    if not condition:
        raise ConfigError(field, message)
