"""What the live-view tests share: the independent Foxglove WebSocket client under node and the
checks of what it saw (tests/test_live.py, tests/test_live_fleet.py, tests/sitl/).

The client is ``@foxglove/ws-protocol``'s FoxgloveClient (tests/live_client/, npm-installed into
a session directory by the ``node_client`` fixture of conftest.py): it prints one JSON line per
server info, advertisement and message. :func:`check_live` validates every message against the
schema the server advertised, after checking that each ``foxglove.*`` schema is the official file
(vendored in mavstealth/runlog/foxglove_schemas) byte for byte.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
from pathlib import Path

import jsonschema

CLIENT = Path(__file__).parent / "live_client"


def replay_flown(flight: Path, plan_tarball: Path, workdir: Path):
    """A recorded flight's logged MAVLink frames, in log-time order, through the
    :class:`~mavstealth.runlog.flown_track.FlownTrackStream` that the recorder and every live server
    publish: ``(advertised topics, [(log ns, topic, message)...])``."""
    import base64
    import tarfile

    from mavstealth.io.plan_dir import read_plan_dir
    from mavstealth.model.frame_record import Direction, FrameRecord
    from mavstealth.runlog import schemas as rs
    from mavstealth.runlog.flown_track import stream_for_missions
    from mavstealth.runlog.review import read_run_log

    with tarfile.open(plan_tarball) as tar:
        tar.extractall(workdir, filter="data")
    plan, scenario, missions = read_plan_dir(workdir)
    contents = read_run_log(flight)
    frames = sorted(((t, m) for topic in contents.raw if topic.startswith(rs.MAVLINK_PREFIX)
                     for t, m in contents.timed(topic)), key=lambda tm: tm[0])
    flown = {m["vehicle"] for _t, m in frames} & {m.name for m in missions}
    stream = stream_for_missions([m for m in missions if m.name in flown], scenario, plan)
    out = []
    for t, m in frames:
        rec = FrameRecord(int(t), Direction(m["direction"]), m["vehicle"], m["msg_name"], m["msg_id"],
                          m["src_system"], m["src_component"], base64.b64decode(m["raw_base64"]), m["fields"])
        out.extend((msg.log_time_ns, msg.topic, msg.data) for msg in stream.on_frame(rec))
    return stream.topics(), out


def install_node_client(d: Path) -> str | None:
    """tests/live_client with its node_modules in ``d``; None, or why it cannot be had."""
    if not (shutil.which("node") and shutil.which("npm")):
        return "node and npm are needed for the independent WebSocket client"
    for f in ("client.js", "package.json"):
        shutil.copy(CLIENT / f, d / f)
    r = subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--silent"], cwd=d, capture_output=True,
                       text=True, timeout=300)
    return None if r.returncode == 0 else f"npm install of the client failed: {r.stderr[-500:]}"


def wait_line(stream, prefix: str, timeout_s: float, lines: list[str]) -> str:
    """The first line of ``stream`` starting with ``prefix`` (read in a thread; every line kept)."""
    found: list[str] = []
    done = threading.Event()

    def read():
        for line in stream:
            lines.append(line)
            if not found and line.startswith(prefix):
                found.append(line)
                done.set()
        done.set()

    threading.Thread(target=read, daemon=True).start()
    done.wait(timeout_s)
    if not found:
        raise AssertionError(f"no line starting {prefix!r} within {timeout_s} s: {''.join(lines)[-2000:]}")
    return found[0]


def start_client(node_client: Path, url: str, seconds: float, min_count: int, want: list[str]) -> subprocess.Popen:
    """The client on ``url`` until ``want`` each have ``min_count`` messages or ``seconds`` passed."""
    return subprocess.Popen(["node", str(node_client / "client.js"), url, f"{seconds:.0f}", str(min_count), *want],
                            cwd=node_client, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish_client(client: subprocess.Popen, timeout_s: float) -> tuple[str, str]:
    """The client's output: what it has when it is done, or when it is told to stop after ``timeout_s``."""
    try:
        return client.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:  # the flight is over: what the client has is all it gets
        client.terminate()
        return client.communicate(timeout=10)


def check_live(client, client_out: str, client_err: str, want: list[str], min_count: int = 2):
    """What the independent client saw: the server (foxglove-sdk), the advertised channels with the
    run log's schemas (the official Foxglove files verbatim), every message valid against them and
    at least ``min_count`` on each topic of ``want``. Returns ``(channels, messages by topic)``."""
    from mavstealth.runlog import foxglove
    from mavstealth.runlog import schemas as rs

    vendored = Path(foxglove.__file__).parent / "foxglove_schemas"
    counts = next((json.loads(line)["counts"] for line in reversed(client_out.splitlines()) if '"counts"' in line), {})
    assert client.returncode == 0, json.dumps(counts) + client_err[-2000:]
    events = [json.loads(line) for line in client_out.splitlines() if line.strip()]
    assert not [e for e in events if "error" in e], [e for e in events if "error" in e]
    info = next(e["serverInfo"] for e in events if "serverInfo" in e)
    assert info["metadata"]["fg-library"].startswith("foxglove-sdk-python")
    channels = {c["topic"]: c for e in events if "advertise" in e for c in e["advertise"]}
    assert set(want) <= set(channels), sorted(channels)
    files = {p.stem: p.read_text() for p in vendored.glob("*.json")}
    validators = {}
    for topic, c in channels.items():
        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema", c
        assert c["schemaName"] == rs.schema_for_topic(topic)
        if c["schemaName"].startswith("foxglove."):  # the official file, byte for byte
            assert c["schema"] == files[c["schemaName"].split(".", 1)[1]], topic
        validators[topic] = jsonschema.Draft7Validator(json.loads(c["schema"]))
    got: dict[str, list] = {}
    for e in events:
        if "message" in e:
            m = json.loads(e["message"]["data"])
            validators[e["message"]["topic"]].validate(m)
            got.setdefault(e["message"]["topic"], []).append(m)
    assert all(len(got.get(t, [])) >= min_count for t in want), {t: len(got.get(t, [])) for t in want}
    return channels, got
