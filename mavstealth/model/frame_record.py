"""A MAVLink frame as it crossed the wire: what links hand to a log (``FrameSink``)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Callable


class Direction(enum.Enum):
    SENT = "sent"
    RECEIVED = "received"


@dataclass(frozen=True)
class FrameRecord:
    """One MAVLink frame.

    ``time_ns`` is the wall-clock time (``time.time_ns()``) the frame was sent or received;
    ``vehicle`` names the vehicle side of the link (e.g. ``uav-01`` or ``sysid 3``);
    ``fields`` are the decoded fields (``msg.to_dict()`` of pymavlink), ``raw`` the bytes.
    """

    time_ns: int
    direction: Direction
    vehicle: str
    msg_name: str
    msg_id: int
    src_system: int
    src_component: int
    raw: bytes
    fields: dict[str, Any] = field(default_factory=dict)


FrameSink = Callable[[FrameRecord], None]
