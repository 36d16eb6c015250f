"""MAVLink mission items: the contract shared by mission generation, files, the sim and upload.

A :class:`MissionItem` carries exactly the fields of ``MISSION_ITEM_INT`` (lat/lon as int32
deg*1e7 in ``x``/``y``, altitude in metres in ``z``). A :class:`Mission` is the ordered list for
one vehicle plus the metadata the files keep. Nothing here does I/O.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field


class MavCmd(enum.IntEnum):
    """The MAV_CMD values mavstealth emits or executes (common.xml)."""

    NAV_WAYPOINT = 16  # p1 hold s, p2 acceptance radius m
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    NAV_DELAY = 93  # p1 delay s (or -1), p2-p4 UTC hour/min/sec
    DO_CHANGE_SPEED = 178  # p1 speed type (1 = ground speed), p2 speed m/s, p3 throttle (-1)


class MavFrame(enum.IntEnum):
    GLOBAL = 0
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6


class MissionType(enum.IntEnum):
    MISSION = 0
    FENCE = 1
    RALLY = 2


class Autopilot(enum.Enum):
    """Autopilot flavour: decides the home item and how read-back is compared."""

    ARDUPILOT = "ardupilot"  # seq 0 is home and is overwritten by the vehicle
    PX4 = "px4"


NAV_POSITION_COMMANDS = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND})


@dataclass(frozen=True)
class MissionItem:
    """One ``MISSION_ITEM_INT``: ``x``/``y`` are lat/lon in deg*1e7 (int32), ``z`` metres."""

    seq: int
    command: int
    frame: int = MavFrame.GLOBAL_RELATIVE_ALT_INT
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MissionType.MISSION

    def __post_init__(self):
        if not (0 <= self.seq <= 0xFFFF):
            raise ValueError(f"seq = {self.seq}: must be in [0, 65535]")
        for name in ("x", "y"):
            v = getattr(self, name)
            if not isinstance(v, int) or not (-(2**31) <= v < 2**31):
                raise ValueError(f"{name} = {v!r}: must be an int32 (deg*1e7)")
        if self.current not in (0, 1):
            raise ValueError(f"current = {self.current}: must be 0 or 1")

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)


@dataclass(frozen=True)
class HeldSegment:
    """A stretch of one UAV's mission in which it holds its slot of one cell's formation.

    ``cell`` indexes ``plan.cells``; ``slot`` indexes that cell's ``offsets_m`` rows.
    ``entry_seq``/``exit_seq`` are the seq of the NAV_WAYPOINT items where the UAV enters and
    leaves the held segment (both at the cell's offsets). ``t_entry_s``/``t_exit_s`` are the
    planned times at those waypoints, measured from the synchronized start (the moment every
    UAV begins its first formation leg together, see docs/missions.md); they are equal across
    UAVs for the same cell.
    """

    cell: int
    slot: int
    entry_seq: int
    exit_seq: int
    t_entry_s: float
    t_exit_s: float

    def __post_init__(self):
        if self.exit_seq < self.entry_seq:
            raise ValueError(f"exit_seq = {self.exit_seq}: must be >= entry_seq = {self.entry_seq}")
        if not self.t_exit_s >= self.t_entry_s:
            raise ValueError(f"t_exit_s = {self.t_exit_s}: must be >= t_entry_s = {self.t_entry_s}")


@dataclass(frozen=True)
class Mission:
    """The mission of one UAV, as uploaded.

    ``leg_times_s`` are the planned durations of the legs between consecutive waypoints after
    the synchronized start; ``slots`` the formation slot the UAV flies in each planned cell
    (``slots[k]`` is the slot in ``plan.cells[k]``); ``segments`` the held segments, one per
    planned cell, with times from the synchronized start; ``fence`` the fleet's geofence
    (:class:`~mavstealth.model.geofence.Geofence`, uploaded on MISSION_TYPE_FENCE), or None.
    """

    uav: int  # 0-based UAV index
    sysid: int
    autopilot: Autopilot
    items: tuple[MissionItem, ...]
    compid: int = 1
    home_lat_deg: float = 0.0
    home_lon_deg: float = 0.0
    home_alt_m: float = 0.0
    leg_times_s: tuple[float, ...] = ()
    slots: tuple[int, ...] = ()
    segments: tuple[HeldSegment, ...] = ()
    metadata: dict = field(default_factory=dict, compare=False, hash=False)
    fence: object | None = None  # the fleet's mavstealth.model.geofence.Geofence (None: no fence)

    def __post_init__(self):
        validate_items(self.items)
        if not (1 <= self.sysid <= 255):
            raise ValueError(f"sysid = {self.sysid}: must be in [1, 255]")

    @property
    def name(self) -> str:
        return f"uav-{self.uav + 1:02d}"


def validate_items(items) -> None:
    """The rules MAVSDK and the mission protocol rely on: seq == index, one current, one type."""
    if not items:
        raise ValueError("a mission needs at least one item")
    for index, item in enumerate(items):
        if item.seq != index:
            raise ValueError(f"items[{index}].seq = {item.seq}: must equal its index {index}")
    currents = [i for i, item in enumerate(items) if item.current == 1]
    if len(currents) != 1:
        raise ValueError(f"exactly one item must have current = 1, found {len(currents)} ({currents})")
    types = {item.mission_type for item in items}
    if len(types) != 1:
        raise ValueError(f"all items must share one mission_type, found {sorted(types)}")
