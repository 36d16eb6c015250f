"""Which mission goes to which vehicle: connection strings, fleet files and endpoint patterns.

A *fleet* maps each UAV (by mission name, ``uav-01`` ...) to a MAVLink connection string and
the system/component id of the vehicle behind it. Several vehicles may share one connection
(a router or a radio): the uploader then routes replies by source system and component id.

Connection strings follow MAVProxy/pymavlink: ``udpin:HOST:PORT`` (listen), ``udpout:HOST:PORT``
(send to a listening vehicle), ``udp:HOST:PORT`` (= udpin), ``tcp:HOST:PORT`` (connect),
``tcpin:HOST:PORT`` (listen), ``udpbcast:HOST:PORT`` (send to a broadcast address, then to the
vehicle that answers), ``mcast:``, ``mcast:PORT`` or ``mcast:GROUP:PORT`` (UDP multicast, default group
239.255.145.50:14550, as pymavlink), and serial devices ``/dev/ttyUSB0``,
``/dev/ttyUSB0,57600``, ``/dev/ttyUSB0:57600``, ``serial:/dev/ttyUSB0:57600`` or ``COM3``.
MAVSDK-style URLs (``udpout://127.0.0.1:14550``, ``udp://:14540`` = listen on every interface,
``serial:///dev/ttyACM0:115200``) are accepted as well and normalized. ``udpbcast`` and
``mcast`` exist only in pymavlink: the MAVSDK backend refuses them.

An endpoint *pattern* such as ``udpout:127.0.0.1:{14550+i}`` is evaluated per UAV without
``eval``: ``{...}`` holds integer arithmetic (``+ - *``, parentheses) over ``i`` (0-based UAV
index), ``uav`` (1-based UAV number) and ``sysid`` (the mission's system id).
"""

from __future__ import annotations

import enum
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Mapping

from mavstealth.model.errors import FleetError
from mavstealth.model.mission_item import Mission

DEFAULT_BAUD = 57600
DEFAULT_COMPID = 1  # MAV_COMP_ID_AUTOPILOT1


class Transport(enum.Enum):
    UDPIN = "udpin"
    UDPOUT = "udpout"
    TCP = "tcp"
    TCPIN = "tcpin"
    UDPBCAST = "udpbcast"
    MCAST = "mcast"
    SERIAL = "serial"


_NET_PREFIXES = {
    "udpin": Transport.UDPIN,
    "udp": Transport.UDPIN,  # MAVProxy / pymavlink: udp: listens
    "udpout": Transport.UDPOUT,
    "tcp": Transport.TCP,
    "tcpout": Transport.TCP,  # MAVSDK spelling
    "tcpin": Transport.TCPIN,
    "udpbcast": Transport.UDPBCAST,
}
MCAST_DEFAULT = ("239.255.145.50", 14550)  # pymavlink's mavmcast default group


_ALLOWED = ("udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
            "udpbcast:HOST:PORT, mcast:[[GROUP:]PORT], udp://[HOST]:PORT, "
            "a serial device (/dev/ttyUSB0[,BAUD], /dev/ttyUSB0[:BAUD], serial:/dev/ttyUSB0[:BAUD], COM3)")


@dataclass(frozen=True)
class ConnectionString:
    """A parsed MAVLink connection string.

    ``host``/``port`` are set for network transports, ``device``/``baud`` for serial ones.
    Equal strings (after normalization) denote the same link.
    """

    transport: Transport
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @classmethod
    def parse(cls, text: str, where: str = "connection") -> "ConnectionString":
        """Parse ``text``; ``where`` names the field in error messages."""
        if not isinstance(text, str) or not text.strip():
            raise FleetError(where, text, f"must be a connection string: {_ALLOWED}")
        s = text.strip()
        url = re.fullmatch(r"([a-z]+)://(.*)", s)
        if url:  # MAVSDK style
            scheme, rest = url.groups()
            if scheme == "udp" and rest.startswith(":"):
                s = "udpin:0.0.0.0" + rest  # udp://:14540 (PX4 SITL): listen on every interface
            else:
                s = f"{scheme}:{rest}"
        prefix, _, rest = s.partition(":")
        if prefix in _NET_PREFIXES:
            host, sep, port_text = rest.rpartition(":")
            if not sep or not host:
                raise FleetError(where, text, f"needs HOST:PORT after '{prefix}:'; allowed: {_ALLOWED}")
            return cls(_NET_PREFIXES[prefix], host=host, port=_port(port_text, text, where))
        if prefix == "mcast":
            if not rest:
                return cls(Transport.MCAST, host=MCAST_DEFAULT[0], port=MCAST_DEFAULT[1])
            host, sep, port_text = rest.rpartition(":")
            host = host if sep else MCAST_DEFAULT[0]  # mcast:PORT
            if not host:
                raise FleetError(where, text, "needs nothing, PORT or GROUP:PORT after 'mcast:'")
            return cls(Transport.MCAST, host=host, port=_port(port_text, text, where))
        if prefix == "serial":
            m = re.fullmatch(r"(.*?):(\d+)", rest)
            return cls._serial(*((m.group(1), m.group(2)) if m else (rest, "")), text, where)
        if s.startswith("/") or re.fullmatch(r"COM\d+([,:]\d+)?", s, flags=re.IGNORECASE):
            return cls._serial(*_device_baud(s), text, where)
        raise FleetError(where, text, f"unknown connection type; allowed: {_ALLOWED}")

    @classmethod
    def _serial(cls, device: str, baud_text: str, text: str, where: str) -> "ConnectionString":
        if not device:
            raise FleetError(where, text, "serial connection needs a device, e.g. /dev/ttyUSB0")
        try:
            baud = int(baud_text) if baud_text else DEFAULT_BAUD
        except ValueError:
            raise FleetError(where, text, f"baud rate {baud_text!r} must be an integer") from None
        if not (0 < baud <= 100_000_000):
            raise FleetError(where, text, f"baud rate {baud} must be in [1, 100000000]")
        return cls(Transport.SERIAL, device=device, baud=baud)

    def __str__(self) -> str:
        if self.transport is Transport.SERIAL:
            return f"{self.device},{self.baud}"
        return f"{self.transport.value}:{self.host}:{self.port}"

    @property
    def pymavlink_device(self) -> str:
        """The device string for ``pymavlink.mavutil.mavlink_connection`` (baud separately)."""
        if self.transport is Transport.SERIAL:
            return self.device
        return f"{self.transport.value}:{self.host}:{self.port}"

    @property
    def mavsdk_url(self) -> str:
        """The URL for ``Mavsdk.add_any_connection`` (MAVSDK 4.x spellings)."""
        if self.transport is Transport.SERIAL:
            return f"serial://{self.device}:{self.baud}"
        scheme = {Transport.UDPIN: "udpin", Transport.UDPOUT: "udpout",
                  Transport.TCP: "tcpout", Transport.TCPIN: "tcpin"}.get(self.transport)
        if scheme is None:
            raise FleetError("connection", str(self),
                             f"{self.transport.value}: is a pymavlink connection type; MAVSDK has no "
                             "such connection (use --backend pymavlink)")
        return f"{scheme}://{self.host}:{self.port}"


def _port(text: str, conn: str, where: str) -> int:
    if not re.fullmatch(r"\s*[+-]?\d{1,12}\s*", text):
        raise FleetError(where, conn, f"port {text[:12]!r} must be an integer in [1, 65535]")
    port = int(text)
    if not (1 <= port <= 65535):
        raise FleetError(where, conn, f"port {port} must be in [1, 65535]")
    return port


def _device_baud(text: str) -> tuple[str, str]:
    """``(device, baud text)`` of ``DEVICE``, ``DEVICE,BAUD`` or ``DEVICE:BAUD`` (digits after ':')."""
    if "," in text:
        device, _, baud = text.partition(",")
        return device, baud
    m = re.fullmatch(r"(.*?):(\d+)", text)
    return (m.group(1), m.group(2)) if m else (text, "")


# ---------------------------------------------------------------------------------------------
# Endpoint patterns: {expr} with integer + - * ( ) over named variables, parsed by hand.

_TOKEN = re.compile(r"\s*(?:(\d+)|([A-Za-z_]\w*)|(.))")
_MAX_DIGITS = 9  # a literal; values stay within +-10**_MAX_VALUE_DIGITS
_MAX_VALUE_DIGITS = 12
_MAX_DEPTH = 32  # nested parentheses and unary minus signs


class _Expr:
    """Recursive-descent evaluator of ``expr := term (('+'|'-') term)*`` etc. over ints."""

    def __init__(self, text: str, variables: Mapping[str, int], pattern: str, where: str):
        self.tokens: list[tuple[str, str | int]] = []
        self.pattern = pattern
        self.text = text if len(text) <= 60 else text[:57] + "..."
        self.where = where
        self.variables = variables
        self.depth = 0
        for number, name, other in _TOKEN.findall(text):
            if number:
                if len(number) > _MAX_DIGITS:
                    raise self.fail(f"integer of {len(number)} digits (at most {_MAX_DIGITS})")
                self.tokens.append(("int", int(number)))
            elif name:
                self.tokens.append(("name", name))
            elif other.strip():
                self.tokens.append(("op", other))
        self.pos = 0

    def fail(self, why: str) -> FleetError:
        names = ", ".join(sorted(self.variables))
        pattern = self.pattern if len(self.pattern) <= 80 else self.pattern[:77] + "..."
        return FleetError(self.where, pattern,
                          f"bad expression {{{self.text}}}: {why}; allowed: integers, {names}, + - * ( )")

    def peek(self):
        return self.tokens[self.pos] if self.pos < len(self.tokens) else ("end", "")

    def take(self):
        tok = self.peek()
        self.pos += 1
        return tok

    def value(self) -> int:
        if not self.tokens:
            raise self.fail("empty")
        v = self.expr()
        if self.peek()[0] != "end":
            raise self.fail(f"unexpected {self.peek()[1]!r}")
        return v

    def expr(self) -> int:
        v = self.term()
        while self.peek() in (("op", "+"), ("op", "-")):
            op = self.take()[1]
            rhs = self.term()
            v = self.bounded(v + rhs if op == "+" else v - rhs)
        return v

    def bounded(self, v: int) -> int:
        if abs(v) >= 10 ** _MAX_VALUE_DIGITS:
            raise self.fail(f"a value beyond +-10**{_MAX_VALUE_DIGITS}")
        return v

    def term(self) -> int:
        v = self.factor()
        while self.peek() == ("op", "*"):
            self.take()
            v = self.bounded(v * self.factor())
        return v

    def factor(self) -> int:
        kind, tok = self.take()
        if kind == "int":
            return int(tok)
        if kind == "name":
            if tok not in self.variables:
                raise self.fail(f"unknown name {tok!r}")
            return self.variables[tok]
        if (kind, tok) in (("op", "-"), ("op", "(")):
            self.depth += 1
            if self.depth > _MAX_DEPTH:
                raise self.fail(f"nested deeper than {_MAX_DEPTH}")
            try:
                if tok == "-":
                    return -self.factor()
                v = self.expr()
                if self.take() != ("op", ")"):
                    raise self.fail("missing ')'")
                return v
            finally:
                self.depth -= 1
        raise self.fail(f"unexpected {tok!r}" if kind != "end" else "ends too early")


def expand_pattern(pattern: str, variables: Mapping[str, int], where: str = "--endpoint") -> str:
    """Replace every ``{expr}`` in ``pattern`` by its integer value.

    Examples
    --------
    >>> expand_pattern("udpout:127.0.0.1:{14550+i}", {"i": 2})
    'udpout:127.0.0.1:14552'
    """
    literals: list[str] = []
    values: list[str] = []
    pos = 0
    for m in re.finditer(r"\{([^{}]*)\}", pattern):
        literals.append(pattern[pos:m.start()])
        values.append(str(_Expr(m.group(1), variables, pattern, where).value()))
        pos = m.end()
    literals.append(pattern[pos:])
    if any("{" in piece or "}" in piece for piece in literals):
        raise FleetError(where, pattern, "unbalanced '{' or '}' in the pattern")
    return "".join(lit + val for lit, val in zip(literals, values + [""]))


def pattern_variables(mission: Mission) -> dict[str, int]:
    """The names a pattern may use for ``mission``."""
    return {"i": mission.uav, "uav": mission.uav + 1, "sysid": mission.sysid}


# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FleetEntry:
    """One vehicle: the UAV whose mission it flies, its link and its MAVLink ids."""

    vehicle: str  # mission name, e.g. "uav-01"
    connection: ConnectionString
    sysid: int
    compid: int = DEFAULT_COMPID
    sysid_auto: bool = False  # sysid/compid: those of the vehicle heartbeat on its connection (sysid = "auto")

    def __post_init__(self):
        if not (1 <= self.sysid <= 255):
            raise FleetError(f"{self.vehicle}.sysid", self.sysid, "must be in [1, 255]")
        if not (0 <= self.compid <= 255):
            raise FleetError(f"{self.vehicle}.compid", self.compid, "must be in [0, 255]")


@dataclass(frozen=True)
class Fleet:
    """The vehicles to upload to, in mission order. ``source`` names the file or pattern."""

    entries: tuple[FleetEntry, ...]
    source: str = ""

    def __post_init__(self):
        seen: dict[str, int] = {}
        ids: dict[tuple[ConnectionString, int, int], str] = {}
        for k, e in enumerate(self.entries):
            if e.vehicle in seen:
                raise FleetError(f"vehicle[{k}].uav", e.vehicle,
                                 f"appears twice (also vehicle[{seen[e.vehicle]}])", self.source or None)
            seen[e.vehicle] = k
            if e.sysid_auto and sum(x.connection == e.connection for x in self.entries) > 1:
                raise FleetError(f"vehicle[{k}].sysid", "auto",
                                 f"{e.vehicle}: sysid = \"auto\" needs a connection of its own (one vehicle "
                                 f"behind {e.connection}); give the vehicles of a shared link their system ids",
                                 self.source or None)
            key = (e.connection, e.sysid, e.compid)
            if key in ids:
                raise FleetError(f"vehicle[{k}].sysid", e.sysid,
                                 f"{e.vehicle} and {ids[key]} share link {e.connection} and ids "
                                 f"{e.sysid}/{e.compid}: replies could not be told apart; give each "
                                 "vehicle on a shared link its own system id", self.source or None)
            ids[key] = e.vehicle

    @classmethod
    def from_pattern(cls, pattern: str, missions: Iterable[Mission], *, sysid_pattern: str = "{sysid}",
                     compid: int = DEFAULT_COMPID, option: str = "--endpoint") -> "Fleet":
        """One entry per mission from ``pattern`` (e.g. ``udpout:127.0.0.1:{14550+i}``).

        ``option`` is the command-line option the pattern came from, for error messages.
        """
        entries = []
        for m in missions:
            v = pattern_variables(m)
            conn = ConnectionString.parse(expand_pattern(pattern, v, where=option), where=f"{option} for {m.name}")
            sysid_text = expand_pattern(sysid_pattern, v, where="--sysid")
            try:
                sysid = int(sysid_text)
            except ValueError:
                raise FleetError("--sysid", sysid_pattern, "must evaluate to an integer") from None
            entries.append(FleetEntry(m.name, conn, sysid, compid))
        return cls(tuple(entries), source=f"{option} {pattern}")

    @classmethod
    def from_file(cls, path: str | Path, missions: Iterable[Mission] | None = None) -> "Fleet":
        """Read a fleet TOML file.

        Format::

            [defaults]            # optional
            compid = 1
            [[vehicle]]
            uav = "uav-01"        # mission name, or its 1-based number: uav = 1
            connection = "udpout:127.0.0.1:14550"   # may use {..} like --endpoint
            sysid = 1             # optional: the mission's system id, or "auto": the
                                  # vehicle's own, from the first heartbeat on the connection
            compid = 1            # optional: [defaults].compid, else 1

        ``missions`` supplies the default sysids and the pattern variables; without them
        ``sysid`` is required and ``{..}`` may use only ``i`` and ``uav``.
        """
        path = Path(path)
        src = str(path)
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise FleetError("", None, "fleet file not found", src) from None
        except OSError as exc:
            raise FleetError("", None, f"cannot read fleet file: {exc.strerror}", src) from None
        except UnicodeDecodeError:
            raise FleetError("", None, "not a fleet TOML file (not UTF-8 text)", src) from None
        except tomllib.TOMLDecodeError as exc:
            raise FleetError("", None, f"not valid TOML: {exc}", src) from None
        except RecursionError:
            raise FleetError("", None, "not a fleet file: arrays or tables nested too deeply", src) from None
        unknown = set(doc) - {"defaults", "vehicle"}
        if unknown:
            raise FleetError(sorted(unknown)[0], doc[sorted(unknown)[0]],
                             "unknown table; allowed: [defaults], [[vehicle]]", src)
        defaults = doc.get("defaults", {})
        if not isinstance(defaults, dict):
            raise FleetError("defaults", defaults, "must be a table", src)
        bad = set(defaults) - {"compid"}
        if bad:
            raise FleetError(f"defaults.{sorted(bad)[0]}", defaults[sorted(bad)[0]],
                             "unknown key; allowed: compid", src)
        default_compid = defaults.get("compid", DEFAULT_COMPID)
        vehicles = doc.get("vehicle")
        if not isinstance(vehicles, list) or not vehicles:
            raise FleetError("vehicle", vehicles, "needs at least one [[vehicle]] table", src)
        by_name = {m.name: m for m in missions} if missions is not None else None
        entries = []
        for k, table in enumerate(vehicles):
            where = f"vehicle[{k}]"
            bad = set(table) - {"uav", "connection", "sysid", "compid"}
            if bad:
                key = sorted(bad)[0]
                raise FleetError(f"{where}.{key}", table[key],
                                 "unknown key; allowed: uav, connection, sysid, compid", src)
            name = _uav_name(table.get("uav"), f"{where}.uav", src)
            mission = None
            if by_name is not None:
                mission = by_name.get(name)
                if mission is None:
                    raise FleetError(f"{where}.uav", table.get("uav"),
                                     f"no mission named {name}; missions: {_names(by_name)}", src)
            number = int(name.split("-")[1])
            variables = pattern_variables(mission) if mission else {"i": number - 1, "uav": number}
            raw = table.get("connection")
            if not isinstance(raw, str):
                raise FleetError(f"{where}.connection", raw, f"must be a string: {_ALLOWED}", src)
            try:
                conn = ConnectionString.parse(expand_pattern(raw, variables, where=f"{where}.connection"),
                                              where=f"{where}.connection")
            except FleetError as exc:
                raise FleetError(exc.path, exc.value, exc.allowed, src) from None
            sysid = table.get("sysid", mission.sysid if mission else None)
            auto = sysid == "auto"
            if auto:  # a placeholder until the heartbeat says
                sysid = mission.sysid if mission else 1
            if sysid is None:
                raise FleetError(f"{where}.sysid", None, "required (no mission to take it from)", src)
            compid = table.get("compid", default_compid)
            for key, value, lo in (("sysid", sysid, 1), ("compid", compid, 0)):
                if not isinstance(value, int) or isinstance(value, bool) or not (lo <= value <= 255):
                    raise FleetError(f"{where}.{key}", value, f"must be an integer in [{lo}, 255]", src)
            entries.append(FleetEntry(name, conn, sysid, compid, sysid_auto=auto))
        try:
            return cls(tuple(entries), source=src)
        except FleetError as exc:
            raise FleetError(exc.path, exc.value, exc.allowed, src) from None

    def with_sysid_from_heartbeat(self) -> "Fleet":
        """The same fleet with every vehicle's ids taken from its connection's heartbeat
        (``--sysid-from-heartbeat``); each vehicle then needs a connection of its own."""
        return Fleet(tuple(replace(e, sysid_auto=True) for e in self.entries), self.source)

    def entry(self, mission: Mission) -> FleetEntry:
        """The entry for ``mission``; a clear error if the fleet lacks it."""
        for e in self.entries:
            if e.vehicle == mission.name:
                return e
        raise FleetError("vehicle", mission.name,
                         f"the fleet has no vehicle for this mission; fleet vehicles: "
                         f"{_names([e.vehicle for e in self.entries])}", self.source or None)

    def links(self) -> dict[ConnectionString, tuple[FleetEntry, ...]]:
        """Entries grouped by shared connection, in first-appearance order."""
        out: dict[ConnectionString, list[FleetEntry]] = {}
        for e in self.entries:
            out.setdefault(e.connection, []).append(e)
        return {k: tuple(v) for k, v in out.items()}


def _uav_name(value, where: str, src: str) -> str:
    if isinstance(value, bool):
        value = None
    if isinstance(value, int):
        if value < 1:
            raise FleetError(where, value, "a UAV number is 1-based (uav = 1 is uav-01)", src)
        return f"uav-{value:02d}"
    if isinstance(value, str) and re.fullmatch(r"uav-\d{2,}", value):
        return value
    raise FleetError(where, value, "must be a mission name like \"uav-01\" or a 1-based number", src)


def _names(names) -> str:
    names = sorted(names)
    return ", ".join(names[:8]) + (f" ... ({len(names)} in all)" if len(names) > 8 else "")
