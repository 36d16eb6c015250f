"""The commands' live view and flight channels: ``--live [HOST:PORT]`` and the ``/flown/*`` stream.

Shared by ``upload --start --record`` (the frames the ground station receives) and ``sim serve``
(the frames the served vehicles send): one :class:`~mavstealth.runlog.flown_track.FlownTrackStream`
of the flight, built with the plan when the directory holds one, published to a
:class:`~mavstealth.runlog.live.LiveServer` (foxglove-sdk).
"""

from __future__ import annotations

import dataclasses
import sys
import threading
from pathlib import Path

from mavstealth.model.errors import MavstealthError
from mavstealth.model.frame_record import Direction

LIVE_HELP = ("serve the flight live over the Foxglove WebSocket protocol (foxglove-sdk) on HOST:PORT (default "
             "127.0.0.1:8765; port 0: a free one, printed): each vehicle's position, the formation, the "
             "per-vehicle and per-pair formation error against the tolerance in the held windows, the "
             "separation, the vehicle furthest behind its slot, alerts as foxglove.Log (the /flown/* channels "
             "of docs/flown.md); in Foxglove: Open connection -> Foxglove WebSocket")


def add_live_argument(parser, prefix: str = "") -> None:
    parser.add_argument("--live", nargs="?", const="", default=None, metavar="HOST:PORT", help=prefix + LIVE_HELP)


def check_live_address(text: str | None) -> None:
    """A bad ``--live`` address, before any work."""
    if text is not None:
        from mavstealth.runlog.live import parse_live_address

        parse_live_address(text)


def open_live(text: str | None):
    """The ``--live`` server (None without it), its URL printed on stderr."""
    if text is None:
        return None
    from mavstealth.runlog.live import LiveServer, parse_live_address

    live = LiveServer(*parse_live_address(text))
    print(f"live: {live.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)
    return live


def plan_of(directory):
    """``(plan, scenario, missions)`` of a plan directory, or None when it holds only missions."""
    from mavstealth.io.plan_dir import read_plan_dir

    if directory is None or not (Path(directory) / "plan.json").is_file():
        return None
    try:
        return read_plan_dir(directory)
    except MavstealthError:
        return None


def flight_stream(missions, directory, scenario=None):
    """The ``/flown/*`` stream of a flight of ``missions``, with the plan of ``directory`` when it has one."""
    from mavstealth.runlog.flown_track import stream_for_missions

    plan = plan_of(directory)
    if plan is not None:
        return stream_for_missions(missions, plan[1], plan[0])
    return stream_for_missions(missions, scenario)


def live_sink(stream, live, *, vehicle_side: bool = False, then=None):
    """A thread-safe frame sink feeding ``stream`` and publishing its messages to ``live``.

    ``vehicle_side``: the frames are the vehicles' own (``sim serve``): what they send is what a
    ground station receives. ``then``: another sink the frame also goes to (the run log's)."""
    lock = threading.Lock()
    failed: list[str] = []

    def sink(rec) -> None:
        if then is not None:
            then(rec)
        if vehicle_side:
            if rec.direction is not Direction.SENT:
                return
            rec = dataclasses.replace(rec, direction=Direction.RECEIVED)
        try:
            with lock:
                messages = stream.on_frame(rec)
            if messages:
                live.publish(messages)
        except Exception as exc:  # the live view must never break a link: said once, on stderr
            if not failed:
                failed.append(repr(exc))
                print(f"live: a frame of {rec.vehicle} was not served: {exc!r}", file=sys.stderr, flush=True)

    return sink


__all__ = ["add_live_argument", "check_live_address", "flight_stream", "live_sink", "open_live", "plan_of"]
