"""Compare an uploaded mission with the one read back from the vehicle, by meaning.

Two flavours of comparison (:class:`VerifyMode`):

``EXACT`` (the built-in sim, PX4): every field of every item equal, floats compared at the
float32 precision they crossed the wire with (NaN equals NaN).

``ARDUPILOT`` (what a real ArduCopter does to a mission, DESIGN.md section 4): item 0 is home
and is overwritten, so only its presence is checked; frames come back as their non-INT numbers
(6 -> 3, 11 -> 10, 5 -> 0) and non-position commands report frame 0; NAV_WAYPOINT keeps only
param1 (stored as whole seconds) and returns params 2-4 as 0; autocontinue always comes back 1;
altitudes are stored in centimetres. Latitude and longitude (deg*1e7) must match exactly.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from mavstealth.model.mission_item import MavCmd, MissionItem


class VerifyMode(enum.Enum):
    EXACT = "exact"
    ARDUPILOT = "ardupilot"


# Commands whose x/y/z are a position (ArduPilot keeps their frame and location).
POSITION_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 31, 82, 84, 85})
# ArduPilot reports the non-INT number of an INT frame.
ARDUPILOT_FRAME_ALIASES = {5: 0, 6: 3, 11: 10}
# Params ArduPilot keeps, per command; None = all four.
ARDUPILOT_KEPT_PARAMS: dict[int, tuple[int, ...]] = {
    int(MavCmd.NAV_WAYPOINT): (1,),
    int(MavCmd.NAV_TAKEOFF): (),
    int(MavCmd.NAV_LAND): (),
    int(MavCmd.NAV_RETURN_TO_LAUNCH): (),
    int(MavCmd.DO_CHANGE_SPEED): (1, 2, 3),
    int(MavCmd.NAV_DELAY): (1, 2, 3, 4),
}
ARDUPILOT_ALT_TOLERANCE_M = 0.005 + 1e-4  # stored as int32 cm
ARDUPILOT_INTEGER_PARAMS = {(int(MavCmd.NAV_WAYPOINT), 1)}  # hold time stored as uint16 s


@dataclass(frozen=True)
class Mismatch:
    """One difference: item ``seq``, the field, what was sent and what came back."""

    seq: int
    field: str
    sent: object
    received: object

    def __str__(self) -> str:
        return f"item {self.seq} {self.field}: sent {self.sent!r}, read back {self.received!r}"


def f32(value: float) -> float:
    """``value`` rounded to float32, as MAVLink carries params and z."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _same_float(a: float, b: float, tolerance: float = 0.0) -> bool:
    a, b = f32(a), f32(b)
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tolerance


def compare(sent, received, mode: VerifyMode = VerifyMode.EXACT) -> list[Mismatch]:
    """Differences between ``sent`` and ``received`` item sequences; empty when they agree.

    Parameters
    ----------
    sent, received : sequence of MissionItem
    mode : VerifyMode
    """
    sent, received = tuple(sent), tuple(received)
    out: list[Mismatch] = []
    if len(sent) != len(received):
        out.append(Mismatch(-1, "count", len(sent), len(received)))
    for a, b in zip(sent, received):
        out += (_compare_exact(a, b) if mode is VerifyMode.EXACT else _compare_ardupilot(a, b))
    return out


def _compare_exact(a: MissionItem, b: MissionItem) -> list[Mismatch]:
    out = []
    for name in ("seq", "command", "frame", "current", "autocontinue", "x", "y", "mission_type"):
        if int(getattr(a, name)) != int(getattr(b, name)):
            out.append(Mismatch(a.seq, name, getattr(a, name), getattr(b, name)))
    for name in ("param1", "param2", "param3", "param4", "z"):
        if not _same_float(getattr(a, name), getattr(b, name)):
            out.append(Mismatch(a.seq, name, getattr(a, name), getattr(b, name)))
    return out


def _compare_ardupilot(a: MissionItem, b: MissionItem) -> list[Mismatch]:
    if a.seq == 0:  # home: replaced by the vehicle's home position
        return [] if b.seq == 0 else [Mismatch(a.seq, "seq", a.seq, b.seq)]
    out = []
    for name in ("seq", "command", "mission_type"):
        if int(getattr(a, name)) != int(getattr(b, name)):
            out.append(Mismatch(a.seq, name, getattr(a, name), getattr(b, name)))
    command = int(a.command)
    if command in POSITION_COMMANDS:
        frame_a = ARDUPILOT_FRAME_ALIASES.get(int(a.frame), int(a.frame))
        frame_b = ARDUPILOT_FRAME_ALIASES.get(int(b.frame), int(b.frame))
        if frame_a != frame_b:
            out.append(Mismatch(a.seq, "frame", a.frame, b.frame))
        for name in ("x", "y"):
            if int(getattr(a, name)) != int(getattr(b, name)):
                out.append(Mismatch(a.seq, name, getattr(a, name), getattr(b, name)))
        if not _same_float(a.z, b.z, ARDUPILOT_ALT_TOLERANCE_M):
            out.append(Mismatch(a.seq, "z", a.z, b.z))
    kept = ARDUPILOT_KEPT_PARAMS.get(command, (1, 2, 3, 4))
    for k in kept:
        name = f"param{k}"
        va, vb = getattr(a, name), getattr(b, name)
        if (command, k) in ARDUPILOT_INTEGER_PARAMS and math.isfinite(va):
            va = float(max(0, min(65535, int(va))))
        if not _same_float(va, vb):
            out.append(Mismatch(a.seq, name, getattr(a, name), vb))
    return out
