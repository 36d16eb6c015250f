"""Cut a recorded flight (``upload --start --log RUN.mcap --record S``) to a small test fixture.

Keeps every channel and metadata record as written, byte for byte (schemas, channels, message
data), except the ``/mavlink/<vehicle>`` frames: of those only the received telemetry the flown
review reads (GLOBAL_POSITION_INT, HEARTBEAT, NAMED_VALUE_FLOAT, MISSION_ITEM_REACHED,
MISSION_CURRENT, SYSTEM_TIME, STATUSTEXT), up to ``--end-s`` seconds after the first kept frame,
with only every ``--position-every``-th GLOBAL_POSITION_INT per vehicle (as a recording at a
lower ``--record-hz``) and every ``--heartbeat-every``-th HEARTBEAT (and every one that changes
the mode or the armed state). Written with the official ``mcap`` writer, zstd chunks.

    python tests/data/cut_flown_log.py job/flown.mcap tests/data/sitl_timekeeping_3uav.mcap \\
        --end-s 186 --position-every 3 --heartbeat-every 5
"""

from __future__ import annotations

import argparse
import json

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

KEEP = {"GLOBAL_POSITION_INT", "HEARTBEAT", "NAMED_VALUE_FLOAT", "MISSION_ITEM_REACHED", "MISSION_CURRENT",
        "SYSTEM_TIME", "STATUSTEXT"}


def cut(src: str, dst: str, end_s: float, position_every: int, heartbeat_every: int = 1) -> dict[str, int]:
    counts: dict[str, int] = {}
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        header = reader.get_header()
        w = Writer(fout, compression=CompressionType.ZSTD, chunk_size=1 << 20)
        w.start(profile=header.profile, library=header.library)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        seen: dict[tuple[str, str], int] = {}
        last_mode: dict[str, tuple] = {}
        t_first = None
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if t_first is None:
                t_first = message.log_time
            if channel.topic.startswith("/mavlink/"):
                d = json.loads(message.data)
                if d.get("direction") != "received" or d.get("msg_name") not in KEEP:
                    continue
                if message.log_time - t_first > end_s * 1e9:
                    continue
                every = {"GLOBAL_POSITION_INT": position_every, "HEARTBEAT": heartbeat_every}.get(d["msg_name"], 1)
                key = (channel.topic, d["msg_name"])
                seen[key] = seen.get(key, 0) + 1
                changed = False
                if d["msg_name"] == "HEARTBEAT":
                    mode = (d["fields"].get("custom_mode"), d["fields"].get("base_mode"))
                    changed = last_mode.get(channel.topic) != mode
                    last_mode[channel.topic] = mode
                if (seen[key] - 1) % every and not changed:
                    continue
            if schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                             schema_ids[schema.id], dict(channel.metadata))
            w.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time,
                          message.sequence)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        for record in reader.iter_metadata():
            w.add_metadata(record.name, dict(record.metadata))
        w.finish()
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--end-s", type=float, required=True, help="keep MAVLink frames this long after the log's start")
    ap.add_argument("--position-every", type=int, default=1, help="keep every n-th GLOBAL_POSITION_INT per vehicle")
    ap.add_argument("--heartbeat-every", type=int, default=1, help="keep every n-th HEARTBEAT per vehicle (and "
                    "every change of mode or armed state)")
    args = ap.parse_args()
    for topic, n in sorted(cut(args.src, args.dst, args.end_s, args.position_every, args.heartbeat_every).items()):
        print(f"{topic}: {n}")


if __name__ == "__main__":
    main()
