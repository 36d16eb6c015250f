"""The live/recorded formation's held windows from MISSION_ITEM_REACHED as ArduCopter sends it.

ArduCopter keeps one "reached" index per link and sends MISSION_ITEM_REACHED deferred: a
waypoint followed by a DO item (verified at once) is reported as the DO item. On 4.8 SITL the
shipped missions' waypoints 2, 4, ..., 18 (cell 0's entry) come as 3, 5, ..., 19
(tests/data/sitl_timekeeping_3uav.mcap: 1, 3, ..., 17, then 21 after the GUIDED segment). The
``/flown/formation`` window must open on 19 as it does on 18 (the built-in sim's exact index),
and close on the exit's or any later index; a lost MISSION_ITEM_REACHED is made up by the streamed
MISSION_CURRENT. Frames are built and parsed with pymavlink.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
sys.path.insert(0, str(Path(__file__).parent))
import sim_fixtures as F  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from mavstealth.model.frame_record import Direction, FrameRecord  # noqa: E402
from mavstealth.runlog import schemas as rs  # noqa: E402
from mavstealth.runlog.flown_track import stream_for_missions  # noqa: E402


def _frame(mav, msg, name: str, t_ns: int) -> FrameRecord:
    raw = msg.pack(mav)
    parsed = mavlink.MAVLink(None).decode(bytearray(raw))
    return FrameRecord(t_ns, Direction.RECEIVED, name, parsed.get_type(), parsed.get_msgId(), parsed.get_srcSystem(),
                       parsed.get_srcComponent(), bytes(raw), parsed.to_dict())


def _flight(reported: dict[str, int], kind: str = "MISSION_ITEM_REACHED"):
    """Two vehicles at their planned slots of cell 0, then each item of ``reported`` (name -> seq of
    ``kind``) sent by both; the topics of what the stream published after each step."""
    missions, plan = F.build(n=2)
    stream = stream_for_missions(missions, F.scenario(), plan)
    macs = [mavlink.MAVLink(None, srcSystem=m.sysid, srcComponent=1) for m in missions]
    out = []
    t = 1_000_000_000
    entry = [m.items[m.segments[0].entry_seq] for m in missions]
    for step, seq in reported.items():
        for mav, m, item in zip(macs, missions, entry):
            msg = (mavlink.MAVLink_mission_item_reached_message(seq) if kind == "MISSION_ITEM_REACHED"
                   else mavlink.MAVLink_mission_current_message(seq))
            stream.on_frame(_frame(mav, msg, m.name, t))
        got = []
        for k in range(3):  # positions at the entry waypoints, 1 s apart (the scene's rate)
            t += 1_000_000_000
            for mav, m, item in zip(macs, missions, entry):
                msg = mavlink.MAVLink_global_position_int_message(1000 * k, item.x, item.y, int(1e3 * (700 + item.z)),
                                                                  int(1e3 * item.z), 0, 0, 0, 0)
                got += [x.topic for x in stream.on_frame(_frame(mav, msg, m.name, t))]
        out.append((step, got))
    return missions, out


@pytest.mark.parametrize("offset", [0, 1], ids=["exact (sim)", "the DO item after (ArduCopter)"])
def test_the_window_opens_on_the_entry_or_the_item_reported_for_it(offset):
    missions, plan = F.build(n=2)
    seg = missions[0].segments[0]
    assert all(m.segments[0].entry_seq == seg.entry_seq for m in missions)
    _missions, steps = _flight({"before": seg.entry_seq - 2, "entry": seg.entry_seq + offset,
                                "exit": seg.exit_seq + offset})
    by = dict(steps)
    assert rs.FLOWN_SEPARATION in by["before"] and rs.FLOWN_FORMATION not in by["before"]
    assert by["entry"].count(rs.FLOWN_FORMATION) >= 2
    assert rs.FLOWN_FORMATION not in by["exit"]


def test_a_lost_reached_item_is_made_up_by_the_streamed_mission_current():
    """MISSION_ITEM_REACHED is sent once; when it is lost, MISSION_CURRENT (streamed) past the entry
    opens the window, and past the exit closes it; current = the entry itself is not yet reached."""
    missions, _plan = F.build(n=2)
    seg = missions[0].segments[0]
    _missions, steps = _flight({"heading to the entry": seg.entry_seq, "past it": seg.entry_seq + 1,
                                "past the exit": seg.exit_seq + 1}, kind="MISSION_CURRENT")
    by = dict(steps)
    assert rs.FLOWN_FORMATION not in by["heading to the entry"]
    assert by["past it"].count(rs.FLOWN_FORMATION) >= 2
    assert rs.FLOWN_FORMATION not in by["past the exit"]
