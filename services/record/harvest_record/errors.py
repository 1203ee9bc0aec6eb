"""Errors of harvest-record, all rooted in :class:`RecordError` (itself a ``HarvestError``)."""

from __future__ import annotations

from harvest_core.errors import HarvestError


class RecordError(HarvestError):
    """Root of every error raised on purpose by harvest-record."""


class RecordingFormatError(RecordError):
    """A recording cannot be read as an MCAP file; the message names the file and, where known, the byte."""

    def __init__(self, path: str, message: str, offset: int | None = None) -> None:
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"{path}{where}: {message}")
        self.path = path
        self.offset = offset


class NotMcapError(RecordingFormatError):
    """The file does not start with the MCAP magic."""


class TruncatedRecordingError(RecordingFormatError):
    """The file ends without the MCAP footer (e.g. the recorder was killed); complete chunks are still readable."""

    def __init__(self, path: str, message: str, offset: int | None = None, readable_messages: int = 0) -> None:
        super().__init__(path, message, offset)
        self.readable_messages = readable_messages


class CorruptRecordingError(RecordingFormatError):
    """A record is malformed or fails its CRC."""


class TopicError(RecordError):
    """A topic cannot be replayed: it maps to no harvest stream, or its schema is not the stream's message."""


class ReinferError(RecordError):
    """Offline re-inference cannot run (perception not installed, model unusable, no frames)."""
