"""The ground-station side of the MAVLink mission protocol, as sans-IO state machines.

:class:`MissionUpload` and :class:`MissionDownload` never touch a socket or a clock: the caller
feeds them received messages (``handle(msg, now_s)``) and the time (``poll(now_s)`` once
``deadline_s`` has passed), and sends whatever messages they return. This keeps the protocol
testable with scripted message sequences, and lets one link carry several transfers.

Upload::

    GCS                              vehicle
    MISSION_COUNT(n)          ->
                              <-     MISSION_REQUEST_INT(0)   (ArduPilot: MISSION_REQUEST)
    MISSION_ITEM_INT(0)       ->
    ...                              ...
                              <-     MISSION_ACK(ACCEPTED)

Download::

    MISSION_REQUEST_LIST      ->
                              <-     MISSION_COUNT(n)
    MISSION_REQUEST_INT(0)    ->
                              <-     MISSION_ITEM_INT(0)
    ...                              ...
    MISSION_ACK(ACCEPTED)     ->

Every reply must come from the vehicle's (system, component) and be addressed to ours, with the
transfer's mission type; anything else is ignored and counted (``ignored``), so one vehicle's
mission can never be taken by another one on a shared link (MAVProxy#422).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import all as mavlink  # noqa: E402  (message classes only)

from mavstealth.model.errors import MissionRejected, MissionTimeout  # noqa: E402
from mavstealth.model.mission_item import MissionItem, MissionType  # noqa: E402

# MAV_MISSION_RESULT (common.xml): name and what it means to a user.
MISSION_RESULTS: dict[int, tuple[str, str]] = {
    0: ("ACCEPTED", "mission accepted"),
    1: ("ERROR", "generic error or not accepting mission commands at all right now"),
    2: ("UNSUPPORTED_FRAME", "a coordinate frame is not supported by this vehicle"),
    3: ("UNSUPPORTED", "a command is not supported by this vehicle"),
    4: ("NO_SPACE", "the mission does not fit the vehicle's storage (ArduPilot also answers this "
                    "for a few seconds after boot)"),
    5: ("INVALID", "one of the parameters has an invalid value"),
    6: ("INVALID_PARAM1", "param1 has an invalid value"),
    7: ("INVALID_PARAM2", "param2 has an invalid value"),
    8: ("INVALID_PARAM3", "param3 has an invalid value"),
    9: ("INVALID_PARAM4", "param4 has an invalid value"),
    10: ("INVALID_PARAM5_X", "x / latitude has an invalid value"),
    11: ("INVALID_PARAM6_Y", "y / longitude has an invalid value"),
    12: ("INVALID_PARAM7", "z / altitude has an invalid value"),
    13: ("INVALID_SEQUENCE", "an item arrived out of sequence"),
    14: ("DENIED", "the vehicle refuses mission commands from this system"),
    15: ("OPERATION_CANCELLED", "the vehicle cancelled the transfer"),
}

ACCEPTED = 0
NO_SPACE = 4
# Results worth a fresh attempt: they come from a disturbed exchange, not from the mission.
TRANSIENT_RESULTS = frozenset({1, 13, 15})


def result_name(code: int) -> tuple[str, str]:
    """(name, explanation) of a MAV_MISSION_RESULT code, also for unknown codes."""
    return MISSION_RESULTS.get(code, (f"UNKNOWN_{code}", "a result code this program does not know"))


@dataclass(frozen=True)
class ProtocolTiming:
    """Timeouts and retries (MAVLink guide and QGroundControl defaults).

    ``ack_timeout_s``: wait for a reply the vehicle drives (request after COUNT, next request
    or ACK after an item, COUNT after REQUEST_LIST). ``item_timeout_s``: wait for an item we
    requested during download. ``retries``: resends of one message without progress before the
    transfer fails. ``no_space_window_s``: NO_SPACE answers within this time after the vehicle's
    first heartbeat are retried every ``no_space_backoff_s`` (ArduPilot right after boot).
    """

    ack_timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    retries: int = 5
    no_space_window_s: float = 5.0
    no_space_backoff_s: float = 0.5

    def __post_init__(self):
        for name in ("ack_timeout_s", "item_timeout_s", "no_space_backoff_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} = {getattr(self, name)}: must be > 0")
        if self.retries < 0:
            raise ValueError(f"retries = {self.retries}: must be >= 0")
        if self.no_space_window_s < 0:
            raise ValueError(f"no_space_window_s = {self.no_space_window_s}: must be >= 0")


@dataclass(frozen=True)
class Ids:
    """The two ends: our (GCS) ids and the vehicle's."""

    own_system: int
    own_component: int
    target_system: int
    target_component: int


def item_to_message(item: MissionItem, ids: Ids) -> mavlink.MAVLink_mission_item_int_message:
    """A MISSION_ITEM_INT addressed to the vehicle."""
    return mavlink.MAVLink_mission_item_int_message(
        ids.target_system, ids.target_component, item.seq, int(item.frame), int(item.command),
        item.current, item.autocontinue, item.param1, item.param2, item.param3, item.param4,
        item.x, item.y, item.z, int(item.mission_type))


def message_to_item(msg) -> MissionItem:
    """A received MISSION_ITEM_INT (or float MISSION_ITEM, rounded to deg*1e7) as a MissionItem."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        x, y = int(round(msg.x * 1e7)), int(round(msg.y * 1e7))
    return MissionItem(seq=msg.seq, command=msg.command, frame=msg.frame, current=msg.current,
                       autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2,
                       param3=msg.param3, param4=msg.param4, x=x, y=y, z=msg.z,
                       mission_type=getattr(msg, "mission_type", 0))


class _Transfer:
    """What upload and download share: id checks, deadline, retry bookkeeping."""

    phase = "transfer"

    def __init__(self, ids: Ids, vehicle: str, timing: ProtocolTiming, mission_type: int):
        self.ids = ids
        self.vehicle = vehicle
        self.timing = timing
        self.mission_type = int(mission_type)
        self.deadline_s: float | None = None
        self.done = False
        self.error: Exception | None = None
        self.retries = 0  # resends in total
        self.ignored = 0  # replies dropped by the id / type / sequence checks
        self._tries = 0  # resends since the last progress
        self._started_s = 0.0

    @property
    def finished(self) -> bool:
        return self.done or self.error is not None

    def _is_ours(self, msg) -> bool:
        """Source is the vehicle, target is us, mission type is ours."""
        ids = self.ids
        if msg.get_srcSystem() != ids.target_system:
            return False
        if ids.target_component != 0 and msg.get_srcComponent() != ids.target_component:
            return False
        if getattr(msg, "target_system", ids.own_system) != ids.own_system:
            return False
        if getattr(msg, "target_component", 0) not in (0, ids.own_component):
            return False
        return getattr(msg, "mission_type", 0) == self.mission_type

    def _fail(self, exc: Exception) -> list:
        self.error = exc
        self.deadline_s = None
        return []

    def _reject(self, code: int) -> list:
        name, why = result_name(code)
        return self._fail(MissionRejected(self.vehicle, self.phase, code, name, why))

    def _timeout(self, now_s: float, waiting_for: str, all_items_sent: bool = False) -> list:
        return self._fail(MissionTimeout(self.vehicle, self.phase, waiting_for, self._tries,
                                         now_s - self._started_s, all_items_sent))

    def _ack(self, code: int):
        return mavlink.MAVLink_mission_ack_message(self.ids.target_system, self.ids.target_component,
                                                   code, self.mission_type)

    def poll(self, now_s: float) -> list:
        """Messages to (re)send because ``deadline_s`` has passed; may fail the transfer."""
        if self.finished or self.deadline_s is None or now_s < self.deadline_s:
            return []
        return self._on_deadline(now_s)

    def _on_deadline(self, now_s: float) -> list:
        raise AssertionError("subclasses define _on_deadline")


class MissionUpload(_Transfer):
    """Upload ``items`` to the vehicle ``ids.target_*``.

    Parameters
    ----------
    items : sequence of MissionItem
        The mission, ``seq`` equal to the index.
    ids : Ids
    vehicle : str
        Name used in errors.
    timing : ProtocolTiming
    no_space_until_s : float, optional
        Time (same clock as ``now_s``) until which a NO_SPACE answer is retried instead of
        failing: the vehicle's first heartbeat plus ``timing.no_space_window_s``.
    """

    phase = "upload"

    def __init__(self, items, ids: Ids, vehicle: str = "vehicle", timing: ProtocolTiming = ProtocolTiming(),
                 no_space_until_s: float | None = None):
        items = tuple(items)
        if not items:
            raise ValueError("an upload needs at least one item")
        super().__init__(ids, vehicle, timing, items[0].mission_type)
        self.items = items
        self.no_space_until_s = no_space_until_s
        self.highest_requested = -1
        self.last_requested = -1
        self.float_requests = 0  # MISSION_REQUEST (ArduPilot) answered with MISSION_ITEM_INT
        self.no_space_retries = 0
        self._backoff = False

    @property
    def count(self) -> int:
        return len(self.items)

    @property
    def progress(self) -> tuple[int, int]:
        """(items the vehicle has asked for, items in all)."""
        return (self.highest_requested + 1 if not self.done else self.count, self.count)

    def _count_msg(self):
        return mavlink.MAVLink_mission_count_message(self.ids.target_system, self.ids.target_component,
                                                     self.count, self.mission_type)

    def start(self, now_s: float) -> list:
        self._started_s = now_s
        self.deadline_s = now_s + self.timing.ack_timeout_s
        return [self._count_msg()]

    def handle(self, msg, now_s: float) -> list:
        if self.finished:
            return []
        kind = msg.get_type()
        if kind not in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            return []
        if not self._is_ours(msg):
            self.ignored += 1
            return []
        if kind == "MISSION_ACK":
            return self._on_ack(msg.type, now_s)
        seq = msg.seq
        if not (0 <= seq < self.count) or self._backoff:
            self.ignored += 1  # a stale request from an earlier, longer mission
            return []
        if kind == "MISSION_REQUEST":
            self.float_requests += 1
        if seq > self.highest_requested:
            self.highest_requested = seq
            self._tries = 0
        self.last_requested = seq
        self.deadline_s = now_s + self.timing.ack_timeout_s
        return [item_to_message(self.items[seq], self.ids)]

    def _on_ack(self, code: int, now_s: float) -> list:
        if code == ACCEPTED:
            if self.highest_requested == self.count - 1:
                self.done = True
                self.deadline_s = None
            else:
                self.ignored += 1  # an ACK from an earlier transfer, not this one
            return []
        if (code == NO_SPACE and self.highest_requested < 0 and self.no_space_until_s is not None
                and now_s < self.no_space_until_s):
            self.no_space_retries += 1
            self._backoff = True
            self.deadline_s = now_s + self.timing.no_space_backoff_s
            return []
        return self._reject(code)

    def _on_deadline(self, now_s: float) -> list:
        if self._backoff:
            self._backoff = False
            self.deadline_s = now_s + self.timing.ack_timeout_s
            return [self._count_msg()]
        if self._tries >= self.timing.retries:
            if self.highest_requested < 0:
                return self._timeout(now_s, "MISSION_REQUEST after MISSION_COUNT")
            if self.highest_requested == self.count - 1:
                return self._timeout(now_s, "the final MISSION_ACK", all_items_sent=True)
            return self._timeout(now_s, f"MISSION_REQUEST for item {self.highest_requested + 1}")
        self._tries += 1
        self.retries += 1
        self.deadline_s = now_s + self.timing.ack_timeout_s
        if self.highest_requested < 0:
            return [self._count_msg()]
        # The vehicle's request or our item got lost: resend the item it asked for last; a
        # vehicle waiting for it takes it, one waiting for the next re-requests that one.
        return [item_to_message(self.items[self.last_requested], self.ids)]


class MissionDownload(_Transfer):
    """Read the vehicle's mission back; ``items`` holds it once ``done``."""

    phase = "download"

    def __init__(self, ids: Ids, vehicle: str = "vehicle", timing: ProtocolTiming = ProtocolTiming(),
                 mission_type: int = MissionType.MISSION):
        super().__init__(ids, vehicle, timing, mission_type)
        self.count: int | None = None
        self.received: list[MissionItem] = []
        self.float_items = 0  # items that came as float MISSION_ITEM

    @property
    def items(self) -> tuple[MissionItem, ...]:
        return tuple(self.received)

    @property
    def progress(self) -> tuple[int, int]:
        return (len(self.received), self.count or 0)

    def _request_list(self):
        return mavlink.MAVLink_mission_request_list_message(self.ids.target_system,
                                                            self.ids.target_component, self.mission_type)

    def _request(self, seq: int):
        return mavlink.MAVLink_mission_request_int_message(self.ids.target_system,
                                                           self.ids.target_component, seq, self.mission_type)

    def start(self, now_s: float) -> list:
        self._started_s = now_s
        self.deadline_s = now_s + self.timing.ack_timeout_s
        return [self._request_list()]

    def handle(self, msg, now_s: float) -> list:
        if self.finished:
            return []
        kind = msg.get_type()
        if kind not in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"):
            return []
        if not self._is_ours(msg):
            self.ignored += 1
            return []
        if kind == "MISSION_ACK":
            if msg.type == ACCEPTED:
                self.ignored += 1  # nothing to accept during a download: stale
                return []
            return self._reject(msg.type)
        if kind == "MISSION_COUNT":
            if self.count is not None:
                self.ignored += 1  # duplicate answer to a resent REQUEST_LIST
                return []
            self.count = msg.count
            self._tries = 0
            return self._next(now_s)
        if self.count is None or msg.seq != len(self.received):
            self.ignored += 1
            return []
        if kind == "MISSION_ITEM":
            self.float_items += 1
        if not (math.isfinite(msg.x) and math.isfinite(msg.y)) and kind == "MISSION_ITEM":
            self.ignored += 1
            return []
        self.received.append(message_to_item(msg))
        self._tries = 0
        return self._next(now_s)

    def _next(self, now_s: float) -> list:
        if len(self.received) == self.count:
            self.done = True
            self.deadline_s = None
            return [self._ack(ACCEPTED)]
        self.deadline_s = now_s + self.timing.item_timeout_s
        return [self._request(len(self.received))]

    def _on_deadline(self, now_s: float) -> list:
        waiting = "MISSION_COUNT" if self.count is None else f"MISSION_ITEM_INT {len(self.received)}"
        if self._tries >= self.timing.retries:
            return self._timeout(now_s, waiting)
        self._tries += 1
        self.retries += 1
        if self.count is None:
            self.deadline_s = now_s + self.timing.ack_timeout_s
            return [self._request_list()]
        self.deadline_s = now_s + self.timing.item_timeout_s
        return [self._request(len(self.received))]


class MissionClear(_Transfer):
    """``MISSION_CLEAR_ALL`` until the vehicle's ``MISSION_ACK`` (resent on silence)."""

    phase = "clear"

    def __init__(self, ids: Ids, vehicle: str = "vehicle", timing: ProtocolTiming = ProtocolTiming(),
                 mission_type: int = MissionType.MISSION):
        super().__init__(ids, vehicle, timing, mission_type)

    @property
    def progress(self) -> tuple[int, int]:
        return (1 if self.done else 0, 1)

    def _clear(self):
        return mavlink.MAVLink_mission_clear_all_message(self.ids.target_system, self.ids.target_component,
                                                         self.mission_type)

    def start(self, now_s: float) -> list:
        self._started_s = now_s
        self.deadline_s = now_s + self.timing.ack_timeout_s
        return [self._clear()]

    def handle(self, msg, now_s: float) -> list:
        if self.finished or msg.get_type() != "MISSION_ACK":
            return []
        if not self._is_ours(msg):
            self.ignored += 1
            return []
        if msg.type != ACCEPTED:
            return self._reject(msg.type)
        self.done = True
        self.deadline_s = None
        return []

    def _on_deadline(self, now_s: float) -> list:
        if self._tries >= self.timing.retries:
            return self._timeout(now_s, "MISSION_ACK after MISSION_CLEAR_ALL")
        self._tries += 1
        self.retries += 1
        self.deadline_s = now_s + self.timing.ack_timeout_s
        return [self._clear()]
