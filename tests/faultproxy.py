"""A fault-injecting UDP proxy for tests: drops, duplicates, reorders and delays datagrams.

Loopback only, bounded (pending datagrams, delays, lifetime), seeded (one
``numpy.random.Generator`` decides every fault, in arrival order), one thread for all routes.

A :class:`Route` listens on ``127.0.0.1:listen_port`` (0: a free port the OS picks, read back
from :attr:`FaultProxy.listen_ports`) for the client (the ground station) and forwards each datagram to every target port (one target: a plain link; several: a router or
radio that every vehicle hears). Datagrams from any target go back to the client that spoke
last. Faults are drawn per direction: ``up`` (client -> vehicles) and ``down``.
"""

from __future__ import annotations

import heapq
import itertools
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

LOOPBACK = "127.0.0.1"
MAX_DELAY_S = 0.5
MAX_PENDING = 10_000


@dataclass(frozen=True)
class Faults:
    """Fault probabilities of one direction (each datagram independently).

    ``drop``: lost. ``duplicate``: sent twice. ``reorder``: held back by ``reorder_delay_s`` so
    later datagrams overtake it. ``delay_s``: every datagram delayed uniformly in this range.
    ``spare_msg_ids``: datagrams whose first MAVLink frame has one of these message ids pass
    untouched (e.g. ``{0}``: heartbeats get through while everything else is lost).
    """

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.03
    delay_s: tuple[float, float] = (0.0, 0.0)
    spare_msg_ids: frozenset[int] = frozenset()

    def __post_init__(self):
        for name in ("drop", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} = {v}: must be a probability in [0, 1]")
        lo, hi = self.delay_s
        if not (0.0 <= lo <= hi <= MAX_DELAY_S) or not 0.0 <= self.reorder_delay_s <= MAX_DELAY_S:
            raise ValueError(f"delays must lie in [0, {MAX_DELAY_S}] s")


NO_FAULTS = Faults()


def first_msg_id(datagram: bytes) -> int | None:
    """Message id of the first MAVLink 1 or 2 frame of a datagram."""
    if len(datagram) >= 10 and datagram[0] == 0xFD:
        return datagram[7] | datagram[8] << 8 | datagram[9] << 16
    if len(datagram) >= 6 and datagram[0] == 0xFE:
        return datagram[5]
    return None


@dataclass(frozen=True)
class Route:
    listen_port: int
    target_ports: tuple[int, ...]


@dataclass
class DirectionStats:
    received: int = 0
    forwarded: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0


@dataclass
class _RouteState:
    route: Route
    client_sock: socket.socket
    vehicle_sock: socket.socket
    listen_port: int
    client_addr: tuple | None = None
    captured: list[bytes] = field(default_factory=list)


class FaultProxy:
    """Run with ``with FaultProxy(routes, up=..., down=..., seed=1) as proxy: ...``.

    Parameters
    ----------
    routes : sequence of Route
    up, down : Faults
    seed : int
    capture : bool
        Keep every client datagram (before faults) per route in ``captured(route_index)``,
        for replay tests (:meth:`inject`).
    lifetime_s : float
        The proxy stops by itself after this long (a test that forgets it cannot hang).
    """

    def __init__(self, routes, up: Faults = NO_FAULTS, down: Faults = NO_FAULTS, seed: int = 0,
                 capture: bool = False, lifetime_s: float = 120.0):
        self.up = up
        self.down = down
        self.rng = np.random.default_rng(seed)
        self.capture = capture
        self.lifetime_s = lifetime_s
        self.stats = {"up": DirectionStats(), "down": DirectionStats()}
        self._routes: list[_RouteState] = []
        self._sel = selectors.DefaultSelector()
        self._heap: list = []
        self._counter = itertools.count()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        for route in routes:
            client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            client.bind((LOOPBACK, route.listen_port))
            vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            vehicle.bind((LOOPBACK, 0))
            state = _RouteState(route, client, vehicle, client.getsockname()[1])
            self._routes.append(state)
            self._sel.register(client, selectors.EVENT_READ, (state, "up"))
            self._sel.register(vehicle, selectors.EVENT_READ, (state, "down"))

    @property
    def listen_ports(self) -> list[int]:
        """The port each route listens on for the client, in route order (port 0 resolved)."""
        return [state.listen_port for state in self._routes]

    def set_faults(self, up: Faults | None = None, down: Faults | None = None) -> None:
        with self._lock:
            if up is not None:
                self.up = up
            if down is not None:
                self.down = down

    def captured(self, route_index: int = 0) -> list[bytes]:
        with self._lock:
            return list(self._routes[route_index].captured)

    def inject(self, route_index: int, datagram: bytes) -> None:
        """Send ``datagram`` to the route's vehicles as if the client had sent it (no faults)."""
        state = self._routes[route_index]
        for port in state.route.target_ports:
            state.vehicle_sock.sendto(datagram, (LOOPBACK, port))

    def start(self) -> "FaultProxy":
        self._thread = threading.Thread(target=self._loop, name="faultproxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for state in self._routes:
            self._sel.unregister(state.client_sock)
            self._sel.unregister(state.vehicle_sock)
            state.client_sock.close()
            state.vehicle_sock.close()
        self._sel.close()
        self._routes.clear()

    def __enter__(self) -> "FaultProxy":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -----------------------------------------------------------------------------------------
    def _schedule(self, at_s: float, sock: socket.socket, data: bytes, addr) -> None:
        if len(self._heap) < MAX_PENDING:
            heapq.heappush(self._heap, (at_s, next(self._counter), sock, data, addr))

    def _forward(self, state: _RouteState, direction: str, data: bytes, now_s: float) -> None:
        faults = self.up if direction == "up" else self.down
        stats = self.stats[direction]
        stats.received += 1
        if direction == "up":
            sock, addrs = state.vehicle_sock, [(LOOPBACK, p) for p in state.route.target_ports]
        else:
            if state.client_addr is None:
                return
            sock, addrs = state.client_sock, [state.client_addr]
        r = self.rng.random(4)
        if faults.spare_msg_ids and first_msg_id(data) in faults.spare_msg_ids:
            r[:] = 1.0  # untouched
        if r[0] < faults.drop:
            stats.dropped += 1
            return
        copies = 1
        if r[1] < faults.duplicate:
            copies = 2
            stats.duplicated += 1
        lo, hi = faults.delay_s
        delay = lo + (hi - lo) * r[2]
        if r[3] < faults.reorder:
            delay += faults.reorder_delay_s
            stats.reordered += 1
        for _ in range(copies):
            for addr in addrs:
                self._schedule(now_s + delay, sock, data, addr)
        stats.forwarded += 1

    def _loop(self) -> None:
        t_end = time.monotonic() + self.lifetime_s
        while not self._stop.is_set() and time.monotonic() < t_end:
            now = time.monotonic()
            while self._heap and self._heap[0][0] <= now:
                _, _, sock, data, addr = heapq.heappop(self._heap)
                try:
                    sock.sendto(data, addr)
                except OSError:
                    pass
            timeout = 0.05 if not self._heap else max(0.0, min(0.05, self._heap[0][0] - now))
            for key, _ in self._sel.select(timeout):
                state, direction = key.data
                try:
                    data, addr = key.fileobj.recvfrom(65535)
                except OSError:
                    continue
                with self._lock:
                    if direction == "up":
                        state.client_addr = addr
                        if self.capture:
                            state.captured.append(data)
                    else:
                        if addr[1] not in state.route.target_ports:
                            continue
                    self._forward(state, direction, data, time.monotonic())
