"""Compare an uploaded mission with the one read back from the vehicle, by meaning.

Two flavours of comparison (:class:`VerifyMode`):

``EXACT`` (the built-in sim, PX4): every field of every item equal, floats compared at the
float32 precision they crossed the wire with (NaN equals NaN).

``ARDUPILOT`` (what a real ArduCopter does to a mission, docs/design.md section 5): item 0 is home
and is overwritten, so only its presence is checked; frames come back as their non-INT numbers
(6 -> 3, 11 -> 10, 5 -> 0) and non-position commands report frame 0; NAV_WAYPOINT keeps only
param1 (stored as whole seconds) and returns params 2-4 as 0; autocontinue always comes back 1.
Latitude and longitude (deg*1e7) must match exactly. Altitudes are compared with what
ArduPilot stores, exactly: ``AP_Mission::mavlink_int_to_mission_cmd`` does
``cmd.content.location.alt = packet.z * 100.0f``, a float32 product converted to the int32
centimetres of ``Location::alt`` (truncation toward zero), and reports ``alt * 0.01f`` back
(older releases ``alt / 100.0f``); :func:`ardupilot_stored_alt_cm` computes the first, and the
read-back must name the same whole centimetre, or be the float32 sent (a vehicle with an
ArduPilot heartbeat that keeps floats, as the built-in sim does). A read-back up to 10 mm below
the sent value is therefore right when it is the truncated one, and a rounded one is wrong.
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
F32_HUNDRED = 100.0  # exactly representable: float32(100.0f)
F32_CENTI = struct.unpack("<f", struct.pack("<f", 0.01))[0]  # 0.01f
ARDUPILOT_INTEGER_PARAMS = {(int(MavCmd.NAV_WAYPOINT), 1)}  # hold time stored as uint16 s


@dataclass(frozen=True)
class Mismatch:
    """One difference: item ``seq``, the field, what was sent and what came back."""

    seq: int
    field: str
    sent: object
    received: object
    expected: str = ""  # what the vehicle should have kept, when it differs from ``sent``

    def __str__(self) -> str:
        note = f" ({self.expected})" if self.expected else ""
        return f"item {self.seq} {self.field}: sent {self.sent!r}{note}, read back {self.received!r}"


def f32(value: float) -> float:
    """``value`` rounded to float32, as MAVLink carries params and z."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def ardupilot_stored_alt_cm(z_m: float) -> int | None:
    """The int32 centimetres ArduPilot stores for a mission item's ``z`` (metres).

    ``packet.z * 100.0f``: ``z`` arrives as float32, the product is rounded to float32 (the
    product of two float32 values is exact in a double, so one rounding gives the float32
    result), and the conversion to int truncates toward zero. None for a non-finite ``z``
    (ArduPilot refuses it with INVALID_PARAM7).
    """
    z32 = f32(z_m)
    if not math.isfinite(z32):
        return None
    return math.trunc(f32(z32 * F32_HUNDRED))


def ardupilot_read_back_cm(z_m: float) -> int | None:
    """The whole centimetre a read-back ``z`` names, or None when it names none.

    ArduPilot reports ``alt * 0.01f`` (``alt / 100.0f`` before 4.1); either float32 value of a
    centimetre count is accepted, any other value is not a stored altitude.
    """
    z32 = f32(z_m)
    if not math.isfinite(z32):
        return None
    cm = round(z32 * 100.0)
    if z32 in (f32(f32(float(cm)) * F32_CENTI), f32(float(cm) / F32_HUNDRED)):
        return cm
    return None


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
        stored = ardupilot_stored_alt_cm(a.z)
        kept_float = _same_float(a.z, b.z)  # a vehicle that keeps the float32 (the built-in sim)
        if stored is None or not (kept_float or ardupilot_read_back_cm(b.z) == stored):
            out.append(Mismatch(a.seq, "z", a.z, b.z, f"ArduPilot stores {stored} cm"))
    kept = ARDUPILOT_KEPT_PARAMS.get(command, (1, 2, 3, 4))
    for k in kept:
        name = f"param{k}"
        va, vb = getattr(a, name), getattr(b, name)
        if (command, k) in ARDUPILOT_INTEGER_PARAMS and math.isfinite(va):
            va = float(max(0, min(65535, int(va))))
        if not _same_float(va, vb):
            out.append(Mismatch(a.seq, name, getattr(a, name), vb))
    return out


# Fence vertices: MAV_FRAME_GLOBAL and its _INT spelling mean the same for a vertex.
_GLOBAL_FRAMES = (0, 5)


def compare_fence(sent, received) -> list[Mismatch]:
    """Differences between fence items sent and read back (MISSION_TYPE_FENCE), by meaning.

    Whatever the autopilot: the count, each item's command, its vertex count (param1, exact:
    a small integer), its latitude and longitude exactly at deg*1e7, and a global frame (0 or
    5: ArduPilot reports a vertex in either). Altitude, current, autocontinue and params 2-4
    mean nothing for a polygon vertex and are not compared.
    """
    sent, received = tuple(sent), tuple(received)
    out: list[Mismatch] = []
    if len(sent) != len(received):
        out.append(Mismatch(-1, "count", len(sent), len(received)))
    for a, b in zip(sent, received):
        if int(a.command) != int(b.command):
            out.append(Mismatch(a.seq, "command", int(a.command), int(b.command)))
        if not _same_float(a.param1, b.param1):
            out.append(Mismatch(a.seq, "param1", a.param1, b.param1, "the polygon's vertex count"))
        for name in ("x", "y"):
            if getattr(a, name) != getattr(b, name):
                out.append(Mismatch(a.seq, name, getattr(a, name), getattr(b, name)))
        if int(b.frame) not in _GLOBAL_FRAMES:
            out.append(Mismatch(a.seq, "frame", int(a.frame), int(b.frame), "a global frame, 0 or 5"))
    return out
