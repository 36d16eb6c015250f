"""MAVLink 2 message signing as a receiving vehicle enforces it.

A signed MAVLink 2 frame ends with a 13-byte block: ``link_id`` (1 byte), a 48-bit timestamp
in 10 microsecond units since 2015-01-01 00:00 UTC, and the first 6 bytes of
``SHA-256(secret_key + frame[:-6])``. pymavlink's ``MAVLink.check_signature`` records a
stream's timestamp *before* it checks the hash, so one forged frame with a large timestamp
makes every later genuine frame of that stream look replayed; :class:`SignatureVerifier`
checks the hash first and only then the timestamp.

Keys: a passphrase becomes ``SHA-256(passphrase as UTF-8)``, as MAVProxy's ``signing setup``
and Mission Planner do; a key file holds the 32 raw bytes or 64 hex digits.
"""

from __future__ import annotations

import enum
import hashlib
import pathlib
import time
from dataclasses import dataclass, field

from mavstealth.model.errors import LinkError

SIGNATURE_BLOCK_LEN = 13
MAVLINK_IFLAG_SIGNED = 0x01
EPOCH_2015_S = 1420070400
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us units
NEW_STREAM_WINDOW_S = 60.0  # a new stream may lag our clock by at most one minute (MAVLink spec)
MAV_MSG_ID_RADIO_STATUS = 109


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key of ``passphrase`` (SHA-256 of its UTF-8 bytes)."""
    if not passphrase:
        raise LinkError("signing passphrase is empty: give a non-empty passphrase or a key file")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def key_from_file(path) -> bytes:
    """Read a 32-byte key from ``path``: 32 raw bytes, or 64 hex digits (whitespace ignored)."""
    path = pathlib.Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LinkError(f"{path}: cannot read the signing key file ({exc.strerror})") from exc
    if len(data) == 32:
        return data
    text = data.decode("ascii", errors="replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    raise LinkError(f"{path}: signing key file holds {len(data)} bytes; must be 32 raw bytes "
                    "or 64 hex digits")


def timestamp_now() -> int:
    """The MAVLink signing timestamp of the wall clock (10 us units since 2015-01-01)."""
    return int((time.time() - EPOCH_2015_S) * TIMESTAMP_UNITS_PER_S)


def is_signed(frame: bytes) -> bool:
    """True when ``frame`` is a MAVLink 2 frame with the signed flag set."""
    return len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & MAVLINK_IFLAG_SIGNED)


def signature_of(key: bytes, frame_without_signature: bytes) -> bytes:
    """The 6-byte signature of a frame (header..CRC + link_id + timestamp)."""
    return hashlib.sha256(key + frame_without_signature).digest()[:6]


class SignatureCheck(enum.Enum):
    """The verdict on one received frame."""

    OK = "ok"
    UNSIGNED = "unsigned"
    UNSIGNED_ALLOWED = "unsigned-allowed"
    BAD_SIGNATURE = "bad-signature"
    REPLAYED = "replayed"  # timestamp not newer than the last one of its stream
    STALE = "stale"  # a new stream whose timestamp lags our clock by more than a minute


@dataclass
class SignatureVerifier:
    """Accepts only frames signed with ``key`` whose timestamps move forward per stream.

    A stream is (link_id, source system, source component). The verifier's own clock is the
    largest of the wall-clock timestamp and every accepted timestamp.

    Parameters
    ----------
    key : bytes
        The 32-byte secret.
    allow_unsigned_ids : frozenset of int
        Message ids accepted unsigned (RADIO_STATUS by default, as ArduPilot does).
    """

    key: bytes
    allow_unsigned_ids: frozenset[int] = frozenset({MAV_MSG_ID_RADIO_STATUS})
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    counts: dict[SignatureCheck, int] = field(default_factory=lambda: {c: 0 for c in SignatureCheck})
    timestamp: int = 0

    def __post_init__(self):
        if len(self.key) != 32:
            raise LinkError(f"signing key has {len(self.key)} bytes; must be 32")

    def clock(self) -> int:
        self.timestamp = max(self.timestamp, timestamp_now())
        return self.timestamp

    def check(self, frame: bytes, msg_id: int, src_system: int, src_component: int) -> SignatureCheck:
        """Verdict on one complete frame as received; updates the stream state on OK only."""
        verdict = self._check(frame, msg_id, src_system, src_component)
        self.counts[verdict] += 1
        return verdict

    def _check(self, frame, msg_id, src_system, src_component) -> SignatureCheck:
        if not is_signed(frame) or len(frame) < 10 + 2 + SIGNATURE_BLOCK_LEN:
            if msg_id in self.allow_unsigned_ids:
                return SignatureCheck.UNSIGNED_ALLOWED
            return SignatureCheck.UNSIGNED
        if signature_of(self.key, bytes(frame[:-6])) != bytes(frame[-6:]):
            return SignatureCheck.BAD_SIGNATURE
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, src_system, src_component)
        last = self.streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return SignatureCheck.REPLAYED
        elif timestamp + int(NEW_STREAM_WINDOW_S * TIMESTAMP_UNITS_PER_S) < self.clock():
            return SignatureCheck.STALE
        self.streams[stream] = timestamp
        self.timestamp = max(self.timestamp, timestamp)
        return SignatureCheck.OK
