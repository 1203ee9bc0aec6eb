"""One exception root for the whole stack; each service derives its own from it."""


class HarvestError(Exception):
    """Root of every error raised on purpose by Amodal Harvest code."""


class ConfigError(HarvestError, ValueError):
    """A configuration value is missing, malformed or out of range; the message names the field. A ValueError
    too, for callers that validate user input (the simulator's scene and gripper checks)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"config field '{field}': {message}")
        self.field = field


class DecodeError(HarvestError):
    """A payload could not be decoded as the message type its key expression carries."""


class QueryRefused(HarvestError):
    """A query handler's answer "no" (e.g. nothing known under that id): an error reply, not a handler bug.
    ``reason`` is the drop reason it is counted under (``refused`` unless given)."""

    def __init__(self, message: str, reason: str = "refused") -> None:
        super().__init__(message)
        self.reason = reason
