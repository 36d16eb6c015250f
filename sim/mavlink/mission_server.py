"""The vehicle side of the MAVLink mission protocol, as a sans-IO state machine.

:class:`MissionServer` is fed decoded messages (pymavlink message objects, or anything with
``get_type()``, ``get_srcSystem()``, ``get_srcComponent()`` and the message's fields as
attributes) and the current time; it returns what to send (:class:`Send`) and what happened
(:class:`MissionCommitted`, :class:`MissionCleared`, :class:`CurrentSet`,
:class:`UploadFailed`). It never touches a socket or a clock, so it can be tested under any
loss, reordering or timing.

Behaviour (https://mavlink.io/en/services/mission.html, with one deliberate difference):

- Upload: ``MISSION_COUNT`` -> the vehicle requests every seq in order with
  ``MISSION_REQUEST_INT`` (or the older ``MISSION_REQUEST`` that ArduPilot sends, see
  :class:`RequestStyle`) -> ``MISSION_ITEM_INT`` -> ``MISSION_ACK``. Items go to a staging
  buffer; the mission is replaced only when the last item arrived and every item is valid.
  A refused, truncated, cancelled or timed-out upload leaves the previous mission untouched
  (ArduPilot writes items as they arrive, so it can be left with a mix: ardupilot#138).
- Download: ``MISSION_REQUEST_LIST`` -> ``MISSION_COUNT`` -> ``MISSION_REQUEST_INT`` or
  ``MISSION_REQUEST`` per seq -> ``MISSION_ITEM_INT`` -> the client's ``MISSION_ACK``. Each
  client downloads a snapshot taken at its ``MISSION_REQUEST_LIST``.
- ``MISSION_CLEAR_ALL``, ``MISSION_SET_CURRENT`` (answered with ``MISSION_CURRENT``).
- Only messages addressed to this vehicle (target system equal, target component equal or 0)
  are handled; an upload in progress is owned by the client that started it: its ids *and*
  its address (``handle(..., address=)``, the UDP sender), so a second client with the same
  ids on another port cannot inject items into it. Another client's ``MISSION_COUNT`` and
  ``MISSION_CLEAR_ALL`` are refused with ``MAV_MISSION_DENIED`` while it runs, and its
  ``MISSION_ACK`` cannot cancel it. Replies of a transfer name their client (``Send.to``,
  address included) so that the endpoint sends them to it alone.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from mavstealth.model.mission_item import MavCmd, MavFrame, MissionItem, MissionType

MAV_MISSION_TYPE_ALL = 255


class MissionResult(enum.IntEnum):
    """MAV_MISSION_RESULT (common.xml)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class RequestStyle(enum.Enum):
    """Which message the vehicle uses to request upload items."""

    INT = "int"  # MISSION_REQUEST_INT (MAVLink 2, PX4, the protocol's current form)
    LEGACY = "legacy"  # MISSION_REQUEST (id 40), what a real ArduCopter sends


SUPPORTED_FRAMES = frozenset(int(f) for f in MavFrame)
SUPPORTED_COMMANDS = frozenset(int(c) for c in MavCmd)
POSITION_COMMANDS = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND})


@dataclass(frozen=True)
class MissionServerConfig:
    """Timing and limits of the vehicle side of the mission protocol.

    Parameters
    ----------
    request_style : RequestStyle
        Message used to request upload items.
    retry_timeout_s : float
        Re-request the expected item when nothing arrived for this long (PX4: 250 ms).
    transfer_timeout_s : float
        Cancel an upload (and forget a download) after this long without a message from the
        client (PX4 5 s, ArduPilot 8 s).
    max_items : int
        Largest mission accepted; a larger ``MISSION_COUNT`` gets ``MAV_MISSION_NO_SPACE``.
    reply_legacy_with_float : bool
        Answer a download's ``MISSION_REQUEST`` with the float ``MISSION_ITEM`` instead of
        ``MISSION_ITEM_INT``. Off by default: float lat/lon moves waypoints (qgroundcontrol#4172).
    no_space_after_boot_s : float
        ArduPilot quirk (docs/design.md section 5): refuse uploads with ``MAV_MISSION_NO_SPACE`` for
        this long after boot. 0 (default) = off.
    replace_home_item : bool
        ArduPilot quirk: item 0 of a committed upload is replaced by the home position
        (``MAV_FRAME_GLOBAL``, altitude AMSL), as ArduPilot stores it. Off by default.
    """

    request_style: RequestStyle = RequestStyle.INT
    retry_timeout_s: float = 0.25
    transfer_timeout_s: float = 5.0
    max_items: int = 2000
    reply_legacy_with_float: bool = False
    no_space_after_boot_s: float = 0.0
    replace_home_item: bool = False

    def __post_init__(self):
        if not self.retry_timeout_s > 0:
            raise ValueError(f"retry_timeout_s = {self.retry_timeout_s}: must be > 0")
        if not self.transfer_timeout_s > self.retry_timeout_s:
            raise ValueError(f"transfer_timeout_s = {self.transfer_timeout_s}: must be > "
                             f"retry_timeout_s = {self.retry_timeout_s}")
        if not 1 <= self.max_items <= 0xFFFF:
            raise ValueError(f"max_items = {self.max_items}: must be in [1, 65535]")
        if not self.no_space_after_boot_s >= 0:
            raise ValueError(f"no_space_after_boot_s = {self.no_space_after_boot_s}: must be >= 0")


@dataclass(frozen=True)
class Peer:
    """A MAVLink client: its system and component id, and the address it sends from (None when
    the transport has none)."""

    system: int
    component: int
    address: tuple[str, int] | None = None


@dataclass(frozen=True)
class Send:
    """A message to send: ``msg_name`` is the MAVLink name (``MISSION_ACK``), ``fields`` the
    arguments of pymavlink's ``<name>_encode`` (targets included); ``to`` the client it answers."""

    msg_name: str
    fields: Mapping[str, Any]
    to: Peer | None = None


@dataclass(frozen=True)
class MissionCommitted:
    """A complete, valid upload replaced the mission."""

    items: tuple[MissionItem, ...]
    peer: Peer


@dataclass(frozen=True)
class MissionCleared:
    peer: Peer


@dataclass(frozen=True)
class FenceCommitted:
    """A complete, valid MISSION_TYPE_FENCE upload (or a clear: no items) replaced the fence."""

    items: tuple[MissionItem, ...]
    peer: Peer


@dataclass(frozen=True)
class CurrentSet:
    """A client set the current mission item (``MISSION_SET_CURRENT``)."""

    seq: int
    peer: Peer


@dataclass(frozen=True)
class UploadFailed:
    """An upload ended without replacing the mission (the previous one is kept)."""

    result: MissionResult
    reason: str
    peer: Peer


Output = Send | MissionCommitted | MissionCleared | FenceCommitted | CurrentSet | UploadFailed


class ItemRejected(Exception):
    """An uploaded item is not acceptable: carries the MAV_MISSION_RESULT to answer with."""

    def __init__(self, result: MissionResult, reason: str):
        self.result = result
        self.reason = reason
        super().__init__(f"{result.name}: {reason}")


def check_item(item: MissionItem) -> None:
    """Raise :class:`ItemRejected` when the sim vehicle cannot fly ``item``.

    Frames: the ones in :class:`MavFrame` (position commands: a global one); commands: the ones
    in :class:`MavCmd` (what the sim executor flies); parameters:
    finite where the command uses them (NaN is allowed for yaw, param4), lat/lon of position
    commands within [-90, 90] / [-180, 180] degrees.
    """
    if item.frame not in SUPPORTED_FRAMES:
        raise ItemRejected(MissionResult.UNSUPPORTED_FRAME,
                           f"item {item.seq}: frame {item.frame} not in {sorted(SUPPORTED_FRAMES)}")
    if item.command in POSITION_COMMANDS and item.frame == MavFrame.MISSION:
        raise ItemRejected(MissionResult.UNSUPPORTED_FRAME,
                           f"item {item.seq}: command {item.command} needs a global frame, not MAV_FRAME_MISSION (2)")
    if item.command not in SUPPORTED_COMMANDS:
        raise ItemRejected(MissionResult.UNSUPPORTED,
                           f"item {item.seq}: command {item.command} not in {sorted(SUPPORTED_COMMANDS)}")
    if item.autocontinue not in (0, 1):
        raise ItemRejected(MissionResult.INVALID, f"item {item.seq}: autocontinue {item.autocontinue} not 0/1")
    p1, p2, p3, _p4 = item.params
    cmd = item.command
    bad = {1: MissionResult.INVALID_PARAM1, 2: MissionResult.INVALID_PARAM2,
           3: MissionResult.INVALID_PARAM3}
    for index, value in ((1, p1), (2, p2), (3, p3)):
        if not math.isfinite(value):
            raise ItemRejected(bad[index], f"item {item.seq}: param{index} = {value} must be finite")
    if cmd == MavCmd.NAV_WAYPOINT:
        if p1 < 0:
            raise ItemRejected(MissionResult.INVALID_PARAM1, f"item {item.seq}: hold time {p1} s must be >= 0")
        if p2 < 0:
            raise ItemRejected(MissionResult.INVALID_PARAM2,
                               f"item {item.seq}: acceptance radius {p2} m must be >= 0")
    elif cmd == MavCmd.DO_CHANGE_SPEED:
        if int(p1) != p1 or not 0 <= p1 <= 3:
            raise ItemRejected(MissionResult.INVALID_PARAM1, f"item {item.seq}: speed type {p1} not in 0..3")
        if not (p2 > 0 or p2 in (-1.0, -2.0)):
            raise ItemRejected(MissionResult.INVALID_PARAM2,
                               f"item {item.seq}: speed {p2} m/s must be > 0 (or -1/-2: unchanged/default)")
    elif cmd == MavCmd.NAV_DELAY:
        if p1 < 0 and p1 != -1:
            raise ItemRejected(MissionResult.INVALID_PARAM1, f"item {item.seq}: delay {p1} s must be >= 0 or -1")
    if cmd in POSITION_COMMANDS:
        if not -900_000_000 <= item.x <= 900_000_000:
            raise ItemRejected(MissionResult.INVALID_PARAM5_X,
                               f"item {item.seq}: latitude {item.x} deg*1e7 outside [-90, 90] deg")
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            raise ItemRejected(MissionResult.INVALID_PARAM6_Y,
                               f"item {item.seq}: longitude {item.y} deg*1e7 outside [-180, 180] deg")
        if not math.isfinite(item.z):
            raise ItemRejected(MissionResult.INVALID_PARAM7, f"item {item.seq}: altitude {item.z} must be finite")


FENCE_VERTEX_COMMANDS = frozenset({5001, 5002})  # MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION


def check_fence_item(item: MissionItem) -> None:
    """Raise :class:`ItemRejected` unless ``item`` is a polygon vertex the sim stores and enforces.

    Inclusion or exclusion vertex (5001/5002) in a global frame (0 or 5), ``param1`` the
    polygon's vertex count (an integer >= 3), lat/lon within range.
    """
    if item.command not in FENCE_VERTEX_COMMANDS:
        raise ItemRejected(MissionResult.UNSUPPORTED,
                           f"fence item {item.seq}: command {item.command} not a polygon vertex (5001, 5002)")
    if item.frame not in (MavFrame.GLOBAL, MavFrame.GLOBAL_INT):
        raise ItemRejected(MissionResult.UNSUPPORTED_FRAME, f"fence item {item.seq}: frame {item.frame} not 0 or 5")
    if not (math.isfinite(item.param1) and item.param1 >= 3 and int(item.param1) == item.param1):
        raise ItemRejected(MissionResult.INVALID_PARAM1,
                           f"fence item {item.seq}: vertex count {item.param1} must be an integer >= 3")
    if not (-900_000_000 <= item.x <= 900_000_000 and -1_800_000_000 <= item.y <= 1_800_000_000):
        raise ItemRejected(MissionResult.INVALID_PARAM5_X, f"fence item {item.seq}: lat/lon out of range")


def item_to_fields(item: MissionItem, target: Peer) -> dict[str, Any]:
    """Arguments of ``mission_item_int_encode`` for ``item`` sent to ``target``."""
    return dict(target_system=target.system, target_component=target.component, seq=item.seq,
                frame=item.frame, command=item.command, current=item.current,
                autocontinue=item.autocontinue, param1=item.param1, param2=item.param2,
                param3=item.param3, param4=item.param4, x=item.x, y=item.y, z=item.z,
                mission_type=item.mission_type)


def item_from_msg(msg) -> MissionItem:
    """A :class:`MissionItem` from a decoded ``MISSION_ITEM_INT``; ItemRejected if malformed."""
    try:
        return MissionItem(seq=int(msg.seq), command=int(msg.command), frame=int(msg.frame),
                           current=int(msg.current), autocontinue=int(msg.autocontinue),
                           param1=float(msg.param1), param2=float(msg.param2),
                           param3=float(msg.param3), param4=float(msg.param4),
                           x=int(msg.x), y=int(msg.y), z=float(msg.z),
                           mission_type=int(getattr(msg, "mission_type", 0)))
    except ValueError as exc:
        raise ItemRejected(MissionResult.INVALID, f"item {getattr(msg, 'seq', '?')}: {exc}") from exc


@dataclass
class _Upload:
    peer: Peer
    count: int
    mission_type: int
    items: list[MissionItem] = field(default_factory=list)
    last_rx_s: float = 0.0
    last_tx_s: float = 0.0
    requests_sent: int = 0

    @property
    def next_seq(self) -> int:
        return len(self.items)


@dataclass
class _Download:
    items: tuple[MissionItem, ...]
    last_rx_s: float
    mission_type: int = MissionType.MISSION


@dataclass
class _Committed:
    peer: Peer
    count: int
    mission_type: int
    at_s: float


class MissionServer:
    """The mission store of one vehicle and its protocol state.

    Parameters
    ----------
    system_id, component_id : int
        Ids of the vehicle; messages to other targets are ignored.
    config : MissionServerConfig
        Timing and limits.
    items : sequence of MissionItem
        The mission the vehicle starts with (may be empty).
    boot_s : float
        Time of boot on the clock of ``handle``/``poll`` (for ``no_space_after_boot_s``).
    home : (lat deg*1e7, lon deg*1e7, alt m AMSL) or None
        Home position written into item 0 when ``replace_home_item`` is set.
    """

    def __init__(self, system_id: int, component_id: int = 1,
                 config: MissionServerConfig = MissionServerConfig(), items=(), boot_s: float = 0.0,
                 home: tuple[int, int, float] | None = None):
        self.system_id = system_id
        self.component_id = component_id
        self.config = config
        self.boot_s = boot_s
        self.home = home
        self._mission: tuple[MissionItem, ...] = tuple(items)
        self._fence: tuple[MissionItem, ...] = ()  # MISSION_TYPE_FENCE, stored and served back
        self._current_seq = 0
        self._upload: _Upload | None = None
        self._downloads: dict[Peer, _Download] = {}
        self._committed: _Committed | None = None
        self.uploads_accepted = 0
        self.uploads_failed = 0
        self.last_failure: UploadFailed | None = None

    # ------------------------------------------------------------------ state
    @property
    def mission(self) -> tuple[MissionItem, ...]:
        """The committed mission (never a partial upload)."""
        return self._mission

    @property
    def fence(self) -> tuple[MissionItem, ...]:
        """The committed fence items (MISSION_TYPE_FENCE), empty when none."""
        return self._fence

    def _stored(self, mission_type: int) -> tuple[MissionItem, ...] | None:
        return {int(MissionType.MISSION): self._mission, int(MissionType.FENCE): self._fence}.get(int(mission_type))

    @property
    def current_seq(self) -> int:
        return self._current_seq

    @current_seq.setter
    def current_seq(self, seq: int) -> None:
        self._current_seq = int(seq)

    @property
    def upload_in_progress(self) -> bool:
        return self._upload is not None

    # ------------------------------------------------------------------ input
    def handle(self, msg, now_s: float, address: tuple[str, int] | None = None) -> list[Output]:
        """Process one decoded message received at ``now_s`` from ``address``; return what to
        send and events."""
        name = msg.get_type()
        handler = self._HANDLERS.get(name)
        if handler is None:
            return []
        if not self._addressed_to_me(msg):
            return []
        peer = Peer(msg.get_srcSystem(), msg.get_srcComponent(), address)
        return handler(self, msg, peer, now_s)

    def poll(self, now_s: float) -> list[Output]:
        """Timeouts: re-request the expected item, cancel a silent upload, forget downloads."""
        out: list[Output] = []
        up = self._upload
        if up is not None:
            if now_s - up.last_rx_s >= self.config.transfer_timeout_s:
                out += self._fail(MissionResult.OPERATION_CANCELLED,
                                  f"no message for {self.config.transfer_timeout_s:g} s "
                                  f"(received {up.next_seq}/{up.count} items)")
            elif now_s - up.last_tx_s >= self.config.retry_timeout_s:
                out.append(self._request(now_s))
        for peer in [p for p, d in self._downloads.items()
                     if now_s - d.last_rx_s >= self.config.transfer_timeout_s]:
            del self._downloads[peer]
        return out

    # ------------------------------------------------------------------ helpers
    def _addressed_to_me(self, msg) -> bool:
        if msg.get_srcSystem() == self.system_id:
            return False
        target_system = getattr(msg, "target_system", None)
        if target_system != self.system_id:
            return False
        target_component = getattr(msg, "target_component", 0)
        return target_component in (0, self.component_id)

    def _ack(self, peer: Peer, result: MissionResult, mission_type: int) -> Send:
        return Send("MISSION_ACK", dict(target_system=peer.system, target_component=peer.component,
                                        type=int(result), mission_type=int(mission_type)), peer)

    def _request(self, now_s: float) -> Send:
        up = self._upload
        up.last_tx_s = now_s
        up.requests_sent += 1
        name = "MISSION_REQUEST_INT" if self.config.request_style is RequestStyle.INT else "MISSION_REQUEST"
        return Send(name, dict(target_system=up.peer.system, target_component=up.peer.component,
                               seq=up.next_seq, mission_type=up.mission_type), up.peer)

    def _fail(self, result: MissionResult, reason: str) -> list[Output]:
        up = self._upload
        self._upload = None
        self.uploads_failed += 1
        failure = UploadFailed(result, reason, up.peer)
        self.last_failure = failure
        return [self._ack(up.peer, result, up.mission_type), failure]

    def _current_msg(self) -> Send:
        return Send("MISSION_CURRENT", dict(seq=self._current_seq, total=len(self._mission)))

    # ------------------------------------------------------------------ upload
    def _on_count(self, msg, peer: Peer, now_s: float) -> list[Output]:
        count = int(msg.count)
        mission_type = int(getattr(msg, "mission_type", 0))
        up = self._upload
        if up is not None and up.peer != peer:
            return [self._ack(peer, MissionResult.DENIED, mission_type)]
        if mission_type not in (MissionType.MISSION, MissionType.FENCE):
            return [self._ack(peer, MissionResult.UNSUPPORTED, mission_type)]
        if count > self.config.max_items:
            return [self._ack(peer, MissionResult.NO_SPACE, mission_type)]
        if now_s - self.boot_s < self.config.no_space_after_boot_s:
            return [self._ack(peer, MissionResult.NO_SPACE, mission_type)]
        if up is not None and up.count == count and up.mission_type == mission_type:
            # The client repeated its MISSION_COUNT: our request was lost. Ask again.
            up.last_rx_s = now_s
            return [self._request(now_s)]
        self._committed = None
        if count == 0:
            return self._commit(_Upload(peer, 0, mission_type, last_rx_s=now_s), now_s)
        self._upload = _Upload(peer, count, mission_type, last_rx_s=now_s)
        return [self._request(now_s)]

    def _on_item_int(self, msg, peer: Peer, now_s: float) -> list[Output]:
        up = self._upload
        seq = int(msg.seq)
        if up is None:
            done = self._committed
            if (done is not None and done.peer == peer and seq == done.count - 1
                    and now_s - done.at_s < self.config.transfer_timeout_s):
                # Our MISSION_ACK was lost and the client resent its last item.
                return [self._ack(peer, MissionResult.ACCEPTED, done.mission_type)]
            return []
        if up.peer != peer:
            return []
        up.last_rx_s = now_s
        if seq != up.next_seq:
            # A duplicate or an item from the future: ask for the one we need.
            if seq >= up.count:
                return self._fail(MissionResult.INVALID_SEQUENCE,
                                  f"item seq {seq} beyond count {up.count}")
            return [self._request(now_s)]
        try:
            item = item_from_msg(msg)
            if item.mission_type != up.mission_type:
                raise ItemRejected(MissionResult.INVALID,
                                   f"item {seq}: mission_type {item.mission_type} differs from the "
                                   f"count's {up.mission_type}")
            check_fence_item(item) if up.mission_type == MissionType.FENCE else check_item(item)
        except ItemRejected as exc:
            return self._fail(exc.result, exc.reason)
        up.items.append(item)
        if up.next_seq < up.count:
            return [self._request(now_s)]
        return self._commit(up, now_s)

    def _on_item_float(self, msg, peer: Peer, now_s: float) -> list[Output]:
        up = self._upload
        if up is None or up.peer != peer:
            return []
        return self._fail(MissionResult.UNSUPPORTED,
                          f"item {msg.seq} came as float MISSION_ITEM; this vehicle takes "
                          "MISSION_ITEM_INT only (float lat/lon moves waypoints)")

    def _commit(self, up: _Upload, now_s: float) -> list[Output]:
        self._upload = None
        items = list(up.items)
        if up.mission_type == MissionType.FENCE:
            self._fence = tuple(items)
            self._committed = _Committed(up.peer, up.count, up.mission_type, now_s)
            self.uploads_accepted += 1
            return [self._ack(up.peer, MissionResult.ACCEPTED, up.mission_type), FenceCommitted(self._fence, up.peer)]
        if items and self.config.replace_home_item and self.home is not None:
            lat_e7, lon_e7, alt_m = self.home
            items[0] = MissionItem(seq=0, command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL,
                                   current=items[0].current, autocontinue=1, x=lat_e7, y=lon_e7,
                                   z=alt_m, mission_type=items[0].mission_type)
        self._mission = tuple(items)
        self._current_seq = 0
        for seq, item in enumerate(self._mission):
            if item.current == 1:
                self._current_seq = seq
                break
        self._committed = _Committed(up.peer, up.count, up.mission_type, now_s)
        self.uploads_accepted += 1
        return [self._ack(up.peer, MissionResult.ACCEPTED, up.mission_type),
                MissionCommitted(self._mission, up.peer), self._current_msg()]

    # ------------------------------------------------------------------ download
    def _on_request_list(self, msg, peer: Peer, now_s: float) -> list[Output]:
        mission_type = int(getattr(msg, "mission_type", 0))
        stored = self._stored(mission_type)
        if stored is None:
            # No rally points on this vehicle: an empty list.
            return [Send("MISSION_COUNT", dict(target_system=peer.system, target_component=peer.component,
                                               count=0, mission_type=mission_type), peer)]
        self._downloads[peer] = _Download(stored, now_s, mission_type)
        return [Send("MISSION_COUNT", dict(target_system=peer.system, target_component=peer.component,
                                           count=len(stored), mission_type=mission_type), peer)]

    def _on_request(self, msg, peer: Peer, now_s: float) -> list[Output]:
        seq = int(msg.seq)
        mission_type = int(getattr(msg, "mission_type", 0))
        down = self._downloads.get(peer)
        if down is not None and down.mission_type == mission_type:
            down.last_rx_s = now_s
            items = down.items
        else:
            items = self._stored(mission_type) or ()
        if self._stored(mission_type) is None or not 0 <= seq < len(items):
            return [self._ack(peer, MissionResult.INVALID_SEQUENCE, mission_type)]
        item = items[seq]
        fields = item_to_fields(item, peer)
        if msg.get_type() == "MISSION_REQUEST" and self.config.reply_legacy_with_float:
            fields.update(x=item.x * 1e-7, y=item.y * 1e-7)
            return [Send("MISSION_ITEM", fields, peer)]
        return [Send("MISSION_ITEM_INT", fields, peer)]

    def _on_ack(self, msg, peer: Peer, now_s: float) -> list[Output]:
        up = self._upload
        if up is not None and up.peer == peer:
            # The client gave up on its own upload.
            result = MissionResult(msg.type) if msg.type in MissionResult._value2member_map_ else MissionResult.ERROR
            self._upload = None
            self.uploads_failed += 1
            self.last_failure = UploadFailed(result, "cancelled by the client", peer)
            return [self.last_failure]
        self._downloads.pop(peer, None)
        return []

    # ------------------------------------------------------------------ other
    def _on_clear_all(self, msg, peer: Peer, now_s: float) -> list[Output]:
        mission_type = int(getattr(msg, "mission_type", 0))
        if mission_type == MissionType.FENCE and (self._upload is None or self._upload.peer == peer):
            if self._upload is not None:
                self._fail(MissionResult.OPERATION_CANCELLED, "MISSION_CLEAR_ALL during upload")
            self._fence = ()
            return [self._ack(peer, MissionResult.ACCEPTED, mission_type), FenceCommitted((), peer)]
        if mission_type not in (MissionType.MISSION, MAV_MISSION_TYPE_ALL):
            return [self._ack(peer, MissionResult.ACCEPTED, mission_type)]  # nothing stored
        if mission_type == MAV_MISSION_TYPE_ALL:
            self._fence = ()
        out: list[Output] = []
        if self._upload is not None:
            if self._upload.peer != peer:  # not another client's to cancel (or to clear under it)
                return [self._ack(peer, MissionResult.DENIED, mission_type)]
            out += self._fail(MissionResult.OPERATION_CANCELLED, "MISSION_CLEAR_ALL during upload")
        self._mission = ()
        self._current_seq = 0
        self._downloads.clear()
        self._committed = None
        out += [self._ack(peer, MissionResult.ACCEPTED, mission_type), MissionCleared(peer), self._current_msg()]
        return out

    def _on_set_current(self, msg, peer: Peer, now_s: float) -> list[Output]:
        seq = int(msg.seq)
        if 0 <= seq < len(self._mission):
            self._current_seq = seq
            return [CurrentSet(seq, peer), self._current_msg()]
        return [self._current_msg()]

    _HANDLERS = {
        "MISSION_COUNT": _on_count,
        "MISSION_ITEM_INT": _on_item_int,
        "MISSION_ITEM": _on_item_float,
        "MISSION_REQUEST_LIST": _on_request_list,
        "MISSION_REQUEST_INT": _on_request,
        "MISSION_REQUEST": _on_request,
        "MISSION_ACK": _on_ack,
        "MISSION_CLEAR_ALL": _on_clear_all,
        "MISSION_SET_CURRENT": _on_set_current,
    }
