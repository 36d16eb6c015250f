"""parse_datagram against pymavlink's own stream parser (parse_buffer) on the same bytes.

Every datagram is parsed twice, by two parsers in the same state (fresh, or both signed with
the same key and clock): once with ``parse_buffer``, once with :func:`parse_datagram`. The
messages (type, fields, raw bytes, BAD_DATA reasons) and the parser counters must be equal.
Datagrams: whole MAVLink 2 frames (signed or not, good or forged signature, bad CRC), MAVLink 1
frames, garbage, truncated frames and frames with unknown incompat flags, in any order.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import hashlib  # noqa: E402
import types  # noqa: E402

import pytest  # noqa: E402

from hypothesis import given, settings, strategies as st  # noqa: E402
from pymavlink.dialects.v10 import ardupilotmega as mavlink1  # noqa: E402
from pymavlink.dialects.v20 import all as mavlink  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402

from mavstealth.mavlink.datagram import parse_datagram  # noqa: E402
from mavstealth.mavlink.link import check_signature_hash_first  # noqa: E402

KEY = hashlib.sha256(b"datagram test").digest()
OTHER_KEY = hashlib.sha256(b"someone else").digest()
T0 = 10_000_000


def _packer(key=None, sysid=3):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = T0
    return mav


def _frames(kind: str, seq: int) -> bytes:
    if kind == "item":
        msg = mavlink.MAVLink_mission_item_int_message(255, 190, seq, 0, 16, 0, 1, 0.5, 2.0, 0, float("nan"),
                                                       473_977_420 + seq, 85_455_940 - seq, 30.0 + seq, 0)
        return msg.pack(_packer())
    if kind == "request":
        return mavlink.MAVLink_mission_request_int_message(255, 190, seq, 0).pack(_packer())
    if kind == "heartbeat":
        return mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3).pack(_packer())
    if kind == "signed":
        p = _packer(KEY)
        p.signing.timestamp = T0 + 10 * seq
        return mavlink.MAVLink_mission_request_int_message(255, 190, seq, 0).pack(p)
    if kind == "forged":
        return mavlink.MAVLink_mission_ack_message(255, 190, 0, 0).pack(_packer(OTHER_KEY))
    if kind == "bad_crc":
        raw = bytearray(mavlink.MAVLink_mission_count_message(255, 190, seq, 0).pack(_packer()))
        raw[-1] ^= 0x55
        return bytes(raw)
    if kind == "v1":
        return mavlink1.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3).pack(mavlink1.MAVLink(None, 7, 1))
    if kind == "flags":
        raw = bytearray(mavlink.MAVLink_mission_request_int_message(255, 190, seq, 0).pack(_packer()))
        raw[2] = 0x02  # unknown incompat flag
        return bytes(raw)
    if kind == "truncated":
        return mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3).pack(_packer())[:-3]
    if kind == "garbage":
        return bytes([0x11, 0x22, 0xFD][: 1 + seq % 3])
    if kind == "unknown_id":
        raw = bytearray(mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3).pack(_packer()))
        raw[7:10] = (40000).to_bytes(3, "little")
        return bytes(raw)
    raise AssertionError(kind)


KINDS = ["item", "request", "heartbeat", "signed", "forged", "bad_crc", "v1", "flags", "truncated",
         "garbage", "unknown_id"]


def _parser(module, signed: bool):
    mav = module.MAVLink(None)
    mav.robust_parsing = True
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.timestamp = T0
        mav.check_signature = types.MethodType(check_signature_hash_first, mav)
    return mav


def _view(msg):
    d = msg.to_dict()
    return (msg.get_type(), repr(sorted(d.items())), bytes(msg.get_msgbuf()), getattr(msg, "reason", None),
            msg.get_srcSystem() if msg.get_type() != "BAD_DATA" else None)


def _counters(mav):
    return (mav.total_packets_received, mav.total_bytes_received, mav.total_receive_errors,
            mav.signing.goodsig_count, mav.signing.badsig_count, dict(mav.signing.stream_timestamps))


@pytest.mark.slow  # 300 examples
@settings(max_examples=300, deadline=None)
@given(datagrams=st.lists(st.lists(st.tuples(st.sampled_from(KINDS), st.integers(0, 50)), min_size=1, max_size=6),
                          min_size=1, max_size=4),
       signed=st.booleans(), module=st.sampled_from([mavlink, apm]))
def test_same_messages_and_counters_as_parse_buffer(datagrams, signed, module):
    ref, fast = _parser(module, signed), _parser(module, signed)
    for frames in datagrams:
        data = b"".join(_frames(kind, seq) for kind, seq in frames)
        want = [_view(m) for m in (ref.parse_buffer(data) or [])]
        got = [_view(m) for m in parse_datagram(fast, data)]
        assert got == want
        assert _counters(fast) == _counters(ref)
        assert fast.buf_len() == ref.buf_len()


def test_whole_frames_take_the_fast_path_and_decode():
    """A datagram of three whole frames: three messages, no bytes left in the parser."""
    data = _frames("item", 4) + _frames("request", 5) + _frames("heartbeat", 0)
    mav = _parser(mavlink, False)
    msgs = parse_datagram(mav, data)
    assert [m.get_type() for m in msgs] == ["MISSION_ITEM_INT", "MISSION_REQUEST_INT", "HEARTBEAT"]
    assert msgs[0].seq == 4 and msgs[0].x == 473_977_424 and msgs[1].seq == 5
    assert mav.buf_len() == 0 and mav.total_packets_received == 3


def test_signed_parser_refuses_forged_and_replayed_frames():
    """With a key: a good frame passes, a forged one and a replay of the good one are BAD_DATA."""
    mav = _parser(mavlink, True)
    good = _frames("signed", 3)
    msgs = parse_datagram(mav, good + _frames("forged", 0) + good)
    assert [m.get_type() for m in msgs] == ["MISSION_REQUEST_INT", "BAD_DATA", "BAD_DATA"]
    assert all("signature" in m.reason.lower() for m in msgs[1:])


def test_leftover_bytes_of_a_stream_parser_fall_back_to_parse_buffer():
    """A parser that holds a partial frame (stream use) gets pymavlink's own parsing."""
    frame = _frames("heartbeat", 0)
    ref, fast = _parser(mavlink, False), _parser(mavlink, False)
    assert ref.parse_buffer(frame[:5]) is None and parse_datagram(fast, frame[:5]) == []
    want = [_view(m) for m in ref.parse_buffer(frame[5:]) or []]
    assert [_view(m) for m in parse_datagram(fast, frame[5:])] == want
    assert [w[0] for w in want] == ["HEARTBEAT"]
