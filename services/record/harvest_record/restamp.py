"""Restamping a replay onto the current clock, so that running services take it for live data.

Live services judge stamps only against other stamps of the same robot (docs/conventions.md): the arm refuses
a joint state older than the one it holds (``out_of_order``), the localiser joins masks with the joint states
around their stamp. A recording replayed with its own stamps lands in the past of a running stack. The
:class:`Restamper` adds one offset per pass to every stamp of every message:

- the offset maps the first replayed message's stamp to ``time.time_ns()`` (UTC, the hardware robot clock)
  when the pass starts; one offset for all streams, so a mask keeps its frame's stamp exactly and a target's
  stamp + TTL keeps its meaning (``ttl_ns`` is relative and left as it is);
- each further pass of ``--loop`` starts after the newest stamp the previous pass gave out, even when the
  recording's robot clock ran faster than the wall clock (an unpaced simulator): the stamps services see never
  go backwards on a loop boundary.

Fields shifted: ``Header.stamp_ns`` anywhere in the message, and every other non-zero ``*stamp_ns`` field
(``ArmCommand.target_stamp_ns``; zero there means "none").
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message

HEADER = "harvest.v1.Header"
LOOP_GAP_NS = 1_000_000  # between the newest stamp of one pass and the oldest of the next


def _has_stamps(desc: Descriptor, seen: dict[str, bool]) -> bool:
    """Whether messages of ``desc`` hold any stamp (memoised; recursion guard for self-referencing types)."""
    name = desc.full_name
    if name not in seen:
        seen[name] = False
        seen[name] = name == HEADER or any(
            (f.type == FieldDescriptor.TYPE_MESSAGE and _has_stamps(f.message_type, seen))
            or (f.name.endswith("stamp_ns") and f.type == FieldDescriptor.TYPE_UINT64)
            for f in desc.fields
        )
    return seen[name]


def shift_stamps(msg: Message, offset_ns: int, _seen: dict[str, bool] | None = None) -> None:
    """Add ``offset_ns`` to every stamp in ``msg`` (in place), clamped at 0."""
    seen = {} if _seen is None else _seen
    desc = msg.DESCRIPTOR
    if desc.full_name == HEADER:
        msg.stamp_ns = max(0, msg.stamp_ns + offset_ns)
        return
    for f in desc.fields:
        if f.type == FieldDescriptor.TYPE_MESSAGE:
            if not _has_stamps(f.message_type, seen):
                continue
            if f.is_repeated:
                if f.message_type.GetOptions().map_entry:
                    continue  # no stamps in our maps
                for sub in getattr(msg, f.name):
                    shift_stamps(sub, offset_ns, seen)
            elif msg.HasField(f.name):
                shift_stamps(getattr(msg, f.name), offset_ns, seen)
        elif f.name.endswith("stamp_ns") and f.type == FieldDescriptor.TYPE_UINT64 and getattr(msg, f.name):
            setattr(msg, f.name, max(0, getattr(msg, f.name) + offset_ns))


def header_stamp(msg: Message) -> int | None:
    """The top-level ``header.stamp_ns`` of ``msg``, or None when it has no header."""
    if "header" not in msg.DESCRIPTOR.fields_by_name or not msg.HasField("header"):
        return None
    return int(msg.header.stamp_ns)


@dataclass
class Restamper:
    """One offset per replay pass; call :meth:`start_pass` before each pass, :meth:`apply` on each payload."""

    clock_ns: Callable[[], int] = time.time_ns
    offsets_ns: list[int] = field(default_factory=list)  # one per pass started
    _offset_ns: int | None = None
    _min_ns: int | None = None  # recorded stamps seen, over every pass (each pass plays the same messages)
    _max_out_ns: int | None = None  # newest stamp given out
    _seen: dict[str, bool] = field(default_factory=dict)

    def start_pass(self) -> None:
        self._offset_ns = None

    def apply(self, message_type: type[Message], data: bytes) -> bytes:
        msg = message_type.FromString(data)
        stamp = header_stamp(msg)
        if stamp is None:
            return data
        if self._offset_ns is None:
            offset = self.clock_ns() - stamp
            if self._max_out_ns is not None and self._min_ns is not None:
                # the oldest stamp of this pass must come after the newest of the last one
                offset = max(offset, self._max_out_ns + LOOP_GAP_NS - self._min_ns)
            self._offset_ns = offset
            self.offsets_ns.append(offset)
        self._min_ns = stamp if self._min_ns is None else min(self._min_ns, stamp)
        shift_stamps(msg, self._offset_ns, self._seen)
        out = max(0, stamp + self._offset_ns)
        self._max_out_ns = out if self._max_out_ns is None else max(self._max_out_ns, out)
        return msg.SerializeToString()
