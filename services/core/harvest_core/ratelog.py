"""Rate-limited warnings: the first few of a kind, then one in ``every``, so a flood cannot flood the log."""

from __future__ import annotations

import logging


def log_this_one(n: int, first: int = 5, every: int = 100) -> bool:
    """Whether the ``n``-th event (from 1) of a kind is logged: the first ``first``, then every ``every``-th."""
    return n <= first or n % every == 0


class RateLimitedLog:
    """Counts its calls and logs the first few, then one in ``every``, as warnings on ``logger`` (harvest_core's
    pubsub logger unless given), each with its count: "msg (<what> N)"."""

    def __init__(
        self, first: int = 5, every: int = 100, logger: logging.Logger | None = None, what: str = "event"
    ) -> None:
        self.first, self.every, self.n = first, every, 0
        self.log = logger or logging.getLogger("harvest_core.pubsub")
        self.what = what

    def __call__(self, msg: str, *args: object) -> None:
        self.n += 1
        if log_this_one(self.n, self.first, self.every):
            self.log.warning(f"{msg} ({self.what} %d)", *args, self.n)
