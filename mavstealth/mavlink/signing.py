"""MAVLink 2 message signing: keys, the receiving side's verdict, and its state across restarts.

A signed MAVLink 2 frame ends with a 13-byte block: ``link_id`` (1 byte), a 48-bit timestamp
in 10 microsecond units since 2015-01-01 00:00 UTC, and the first 6 bytes of
``SHA-256(secret_key + frame[:-6])``. A stream is (link id, source system, source component);
its timestamps must move forward, and a stream not seen before may lag the receiver's clock by
at most one minute (https://mavlink.io/en/guide/message_signing.html).

:func:`check_signed_frame` is the one verifier: the ground station's link
(:mod:`mavstealth.mavlink.link`, through pymavlink's ``check_signature`` hook) and the sim
vehicles (:class:`SignatureVerifier`) both call it. It checks the hash **before** the
timestamp: pymavlink's own ``MAVLink.check_signature`` records a stream's timestamp first, so
one forged frame with a large timestamp would make every later genuine frame of that stream
look replayed.

Keys: a passphrase becomes ``SHA-256(passphrase as UTF-8)``, as MAVProxy's ``signing setup``
and Mission Planner derive it; a key file holds the 32 raw bytes or 64 hex digits.

Restarts: a receiver that forgets its streams on a restart would take back, within the
new-stream minute, any frame captured before it. :class:`SigningState` keeps a verifier's
streams and clock in a small JSON file, written atomically (temporary file and rename, no
fsync: it survives a killed or restarted process, not a power cut) before the frames that
advanced a stream are obeyed, and read back at start: a frame captured before the restart is
then as replayed as it was before. The ground station's link keeps one too, for both directions
(:mod:`mavstealth.mavlink.link`): the streams it received, and a lease above every timestamp it
sent, saved before the frame that needs it, so that a restarted sender starts from
``max(wall clock, stored timestamp)`` as the spec asks and never reuses a timestamp.
"""

from __future__ import annotations

import enum
import hashlib
import json
import os
import pathlib
import time
from dataclasses import dataclass, field

from mavstealth.model.errors import LinkError

SIGNATURE_BLOCK_LEN = 13
MAVLINK_IFLAG_SIGNED = 0x01
EPOCH_2015_S = 1420070400
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us units
NEW_STREAM_WINDOW_S = 60.0  # a new stream may lag our clock by at most one minute (MAVLink spec)
NEW_STREAM_WINDOW = int(NEW_STREAM_WINDOW_S * TIMESTAMP_UNITS_PER_S)
MAV_MSG_ID_RADIO_STATUS = 109
STATE_FORMAT = "mavstealth-signing-state"

Stream = tuple[int, int, int]  # (link id, source system, source component)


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
        raise LinkError(f"{path}: cannot read the signing key file ({exc.strerror})") from None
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


@dataclass(frozen=True)
class SigningKey:
    """A 32-byte MAVLink 2 signing secret; ``origin`` says where it came from (never the key)."""

    secret: bytes
    origin: str = ""

    def __post_init__(self):
        if len(self.secret) != 32:
            raise LinkError(f"signing key has {len(self.secret)} bytes; must be 32")

    def __repr__(self) -> str:
        return f"SigningKey(origin={self.origin!r})"

    @classmethod
    def from_passphrase(cls, passphrase: str) -> "SigningKey":
        """SHA-256 of the passphrase's UTF-8 bytes."""
        return cls(key_from_passphrase(passphrase), "passphrase")

    @classmethod
    def from_file(cls, path) -> "SigningKey":
        """32 raw bytes, or 64 hex digits (surrounding whitespace ignored)."""
        return cls(key_from_file(path), str(path))

    @property
    def key_id(self) -> str:
        return key_id(self.secret)


def key_id(secret: bytes) -> str:
    """A 16-hex-digit name of a key that does not reveal it (for state files and their paths)."""
    return hashlib.sha256(b"mavstealth signing key id\0" + secret).hexdigest()[:16]


def default_state_dir(secret: bytes) -> pathlib.Path:
    """Where ``mavstealth sim serve`` keeps the signing state of a key by default:
    ``$XDG_STATE_HOME/mavstealth/signing/<key id>`` (``~/.local/state`` without XDG_STATE_HOME)."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return pathlib.Path(base) / "mavstealth" / "signing" / key_id(secret)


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


def check_signed_frame(key: bytes, frame: bytes, src_system: int, src_component: int,
                       streams: dict[Stream, int], clock: int) -> SignatureCheck:
    """The verdict on a signed frame (hash first, then its stream's timestamp).

    ``streams`` maps each stream to its last accepted timestamp and is updated on OK only;
    ``clock`` is the receiver's timestamp (new streams may lag it by a minute). The caller
    advances its clock to an accepted frame's timestamp (:func:`frame_timestamp`).
    """
    if signature_of(key, bytes(frame[:-6])) != bytes(frame[-6:]):
        return SignatureCheck.BAD_SIGNATURE
    timestamp = frame_timestamp(frame)
    stream = (frame[-13], src_system, src_component)
    last = streams.get(stream)
    if last is not None:
        if timestamp <= last:
            return SignatureCheck.REPLAYED
    elif timestamp + NEW_STREAM_WINDOW < clock:
        return SignatureCheck.STALE
    streams[stream] = timestamp
    return SignatureCheck.OK


def frame_timestamp(frame: bytes) -> int:
    """The signing timestamp of a signed frame."""
    return int.from_bytes(bytes(frame[-12:-6]), "little")


class SigningState:
    """A verifier's streams and clock in a JSON file, so that a restart forgets no replay.

    The file (``{"format": "mavstealth-signing-state", "version": 1, "key_id": ...,
    "timestamp": ..., "streams": [[link_id, system, component, timestamp], ...]}``) belongs to
    one key: :meth:`load` refuses a file written for another key (:class:`LinkError`), so a
    state is never silently mixed up. :meth:`save` writes it atomically (a temporary file next
    to it, then a rename; mode 0600).
    """

    def __init__(self, path, key: bytes):
        self.path = pathlib.Path(path)
        self.key_id = key_id(key)
        self.writes = 0

    def load(self) -> tuple[dict[Stream, int], int]:
        """The saved streams and clock; empty and 0 when the file does not exist yet."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return {}, 0
        except (OSError, UnicodeDecodeError) as exc:
            raise LinkError(f"{self.path}: cannot read the signing state ({exc})") from None
        try:
            data = json.loads(text)
            if data.get("format") != STATE_FORMAT or data.get("version") != 1:
                raise ValueError(f"not a {STATE_FORMAT} version 1 file")
            if data.get("key_id") != self.key_id:
                raise LinkError(f"{self.path}: signing state of another key (key id "
                                f"{data.get('key_id')}, this key's is {self.key_id}); give a "
                                "state path of its own to each key")
            streams = {}
            for link_id, system, component, stamp in data["streams"]:
                values = (link_id, system, component, stamp)
                if not all(type(v) is int and v >= 0 for v in values):
                    raise ValueError(f"bad stream entry {values}")
                streams[(link_id, system, component)] = stamp
            clock = data["timestamp"]
            if type(clock) is not int or clock < 0:
                raise ValueError(f"bad timestamp {clock!r}")
        except LinkError:
            raise
        except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as exc:
            raise LinkError(f"{self.path}: damaged signing state ({exc}); remove it only if no "
                            "captured frame can be replayed (or every client changed its key)") from None
        return streams, clock

    def save(self, streams: dict[Stream, int], clock: int) -> None:
        data = {"format": STATE_FORMAT, "version": 1, "key_id": self.key_id, "timestamp": int(clock),
                "streams": [[*stream, stamp] for stream, stamp in sorted(streams.items())]}
        raw = json.dumps(data, separators=(",", ":")).encode()
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, raw)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
        except OSError as exc:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise LinkError(f"{self.path}: cannot write the signing state ({exc.strerror})") from None
        self.writes += 1


@dataclass
class SignatureVerifier:
    """Accepts only frames signed with ``key`` whose timestamps move forward per stream.

    The verifier's clock is the largest of the wall-clock timestamp, every accepted timestamp
    and the saved clock of ``state``.

    Parameters
    ----------
    key : bytes
        The 32-byte secret.
    allow_unsigned_ids : frozenset of int
        Message ids accepted unsigned (RADIO_STATUS by default, as ArduPilot does).
    state : SigningState, optional
        Where the streams and the clock survive a restart: :meth:`load_state` reads them,
        :meth:`save_state` writes them when a frame advanced a stream since the last save.
    """

    key: bytes
    allow_unsigned_ids: frozenset[int] = frozenset({MAV_MSG_ID_RADIO_STATUS})
    state: SigningState | None = None
    streams: dict[Stream, int] = field(default_factory=dict)
    counts: dict[SignatureCheck, int] = field(default_factory=lambda: {c: 0 for c in SignatureCheck})
    timestamp: int = 0
    dirty: bool = False  # a stream advanced since the last save

    def __post_init__(self):
        if len(self.key) != 32:
            raise LinkError(f"signing key has {len(self.key)} bytes; must be 32")

    def clock(self) -> int:
        self.timestamp = max(self.timestamp, timestamp_now())
        return self.timestamp

    def check(self, frame: bytes, msg_id: int, src_system: int, src_component: int) -> SignatureCheck:
        """Verdict on one complete frame as received; updates the stream state on OK only."""
        if not is_signed(frame) or len(frame) < 10 + 2 + SIGNATURE_BLOCK_LEN:
            verdict = (SignatureCheck.UNSIGNED_ALLOWED if msg_id in self.allow_unsigned_ids
                       else SignatureCheck.UNSIGNED)
        else:
            verdict = check_signed_frame(self.key, frame, src_system, src_component, self.streams, self.clock())
            if verdict is SignatureCheck.OK:
                self.timestamp = max(self.timestamp, frame_timestamp(frame))
                self.dirty = True
        self.counts[verdict] += 1
        return verdict

    def load_state(self) -> None:
        """Start from the saved streams and clock (nothing without a ``state``)."""
        if self.state is None:
            return
        streams, clock = self.state.load()
        for stream, stamp in streams.items():
            self.streams[stream] = max(stamp, self.streams.get(stream, 0))
        self.timestamp = max(self.timestamp, clock)

    def save_state(self, clock: int | None = None, force: bool = False) -> None:
        """Write the streams and ``clock`` (default: ours) when a stream advanced (or ``force``)."""
        if self.state is None or not (self.dirty or force):
            return
        self.state.save(self.streams, max(self.timestamp, clock or 0))
        self.dirty = False
