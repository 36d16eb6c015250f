"""Every MAVLink frame of one UDP datagram, parsed as pymavlink's stream parser would, faster.

pymavlink's ``MAVLink.parse_buffer`` feeds a datagram through the byte-stream parser: two
``parse_char`` calls per frame, each re-measuring the buffer several times, and a copy of the
buffer per frame. A datagram normally holds whole MAVLink 2 frames, so :func:`parse_datagram`
cuts them out by their length byte and hands each to the parser's own ``decode`` (the same
CRC check, signature check and payload decoding; a frame it refuses becomes the same
``BAD_DATA`` message ``robust_parsing`` gives). Anything else (a parser holding bytes of an
earlier datagram, a MAVLink 1 frame, garbage, a truncated frame, unknown incompat flags, a
parser without ``robust_parsing``) goes to ``parse_buffer`` from that byte on, so the result is
the stream parser's in every case; only the per-frame overhead is gone (about a third of a
received frame's CPU).
"""

from __future__ import annotations

import sys

MARKER_V2 = 0xFD
HEADER_LEN_V2 = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01


def parse_datagram(mav, data: bytes) -> list:
    """The messages of ``data`` (one datagram) parsed by ``mav`` (a pymavlink ``MAVLink``).

    Parameters
    ----------
    mav : pymavlink MAVLink
        The parser (its signing state, counters and callback are used and updated as by
        ``parse_buffer``).
    data : bytes
        One received datagram.

    Returns
    -------
    list
        The decoded messages in order, ``BAD_DATA`` ones included (as ``parse_buffer`` returns
        them with ``robust_parsing``).
    """
    if not mav.robust_parsing or mav.buf_len() != 0:
        return mav.parse_buffer(data) or []
    dialect = sys.modules[type(mav).__module__]
    out = []
    i, n = 0, len(data)
    while i < n:
        if n - i < 3 or data[i] != MARKER_V2 or data[i + 2] & ~IFLAG_SIGNED:
            break
        length = HEADER_LEN_V2 + data[i + 1] + CRC_LEN + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
        if i + length > n:
            break
        frame = bytearray(data[i:i + length])
        i += length
        mav.total_bytes_received += length
        try:
            msg = mav.decode(frame)
        except dialect.MAVError as reason:
            msg = dialect.MAVLink_bad_data(frame, reason.message)
            mav.total_receive_errors += 1
        mav.total_packets_received += 1
        if mav.callback is not None and mav.callback_args is not None and mav.callback_kwargs is not None:
            mav.callback(msg, *mav.callback_args, **mav.callback_kwargs)
        out.append(msg)
    mav.expected_length = HEADER_LEN_V2 + CRC_LEN
    if i < n:
        out.extend(mav.parse_buffer(data[i:]) or [])
    return out
