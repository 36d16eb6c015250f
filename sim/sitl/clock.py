"""One clock for a fleet of ArduCopter SITL instances (issue 19 part 2).

A SITL instance's GPS time is ``--start-time`` (whole UNIX seconds, default its launch second)
plus its own simulated time since boot (``SIM_GPS.cpp`` ``simulation_timeval``), and each
instance paces its simulated time against the wall clock by itself (``--speedup``,
``SIM_Aircraft.cpp`` ``sync_frame_time``; a debt of more than 0.1 s wall is dropped, so a
starved instance falls behind for good). Two instances launched one after the other therefore
disagree on GPS time by their launch seconds and, at any wall instant, on simulated time by
their boot offsets (seconds at x5) plus what load took from each.

The fleet clock removes both:

- every instance gets the same ``--start-time`` (:attr:`SitlFleet.start_time_unix_s
  <sim.sitl.harness.SitlFleet>`), so GPS time = that second + simulated time on every instance:
  at equal simulated instants every instance reads the same GPS time;
- :class:`FleetClock` measures every instance's simulated time against the host's monotonic
  clock (``TIMESYNC`` round trips on the instance's second MAVLink port, TCP 5762 + 10 N, so
  the ground station keeps 5760) and slows the instances that are ahead (``SIM_SPEEDUP`` at
  run time, read by ``Aircraft::update``) until every instance is at the laggard's simulated
  time; it keeps doing so while the fleet flies, so the fleet's simulated instants also agree
  in wall time (what the ground station's ``MISSION_START`` and telemetry see).

No instance can be made faster than the host lets it run, so the fleet runs at the pace of its
slowest instance. The alignment error is the TIMESYNC round trip (1-7 ms wall on a loaded
2-core host) times the speed-up, plus, while the host starves one instance by a steady share,
the lead the proportional correction needs to slow the others as much (share x speed-up x
``settle_s``); measured in flight: median 11-57 ms, see docs/sitl.md.
"""

from __future__ import annotations

import os
import statistics
import threading
import time
from dataclasses import dataclass

from sim.sitl.harness import BASE_PORT, PORT_STRIDE, SitlError

os.environ.setdefault("MAVLINK20", "1")

AUX_TCP_OFFSET = 2  # SERIAL1: TCP 5762 + 10 N, MAVLink, does not hold the vehicle's boot
SPEEDUP_PARAM = b"SIM_SPEEDUP"
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ClockSample:
    """One round of measurements: host monotonic ``wall_s``, every instance's simulated time at
    that wall instant (s, extrapolated from its TIMESYNC reply at its current speed-up) and the
    round trips (s)."""

    wall_s: float
    sim_s: tuple[float, ...]
    rtt_s: tuple[float, ...]

    @property
    def spread_s(self) -> float:
        """Largest minus smallest simulated time at the sample's wall instant (s)."""
        return max(self.sim_s) - min(self.sim_s)


def aux_endpoint(instance: int) -> str:
    """The instance's second MAVLink port (SERIAL1), used by the clock."""
    return f"tcp:127.0.0.1:{BASE_PORT + PORT_STRIDE * instance + AUX_TCP_OFFSET}"


def probe_sim_time(conn, timeout_s: float = 0.5):
    """``(wall_mid_s, sim_s, rtt_s)``: one TIMESYNC round trip to a vehicle. ArduPilot answers a
    TIMESYNC with ``tc1 = 0`` by its receive time in ns of its own (simulated) boot clock and
    echoes ``ts1``; the host's send/receive midpoint (``time.monotonic``) is taken as that
    instant. ``None`` without an answer within ``timeout_s``."""
    t0 = time.monotonic_ns()
    conn.mav.timesync_send(0, t0)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="TIMESYNC", blocking=True, timeout=max(0.01, deadline - time.monotonic()))
        if msg is not None and msg.tc1 != 0 and msg.ts1 == t0:
            t1 = time.monotonic_ns()
            return (t0 + t1) * 0.5e-9, msg.tc1 * 1e-9, (t1 - t0) * 1e-9
    return None


class FleetClock:
    """Keep N SITL instances at one simulated time (see the module docstring).

    Parameters
    ----------
    instances : sequence of int
        The instances' ``-I`` numbers (their second MAVLink port is TCP 5762 + 10 N).
    speedup : float
        The fleet's ``--speedup``: the pace of the laggard and the ceiling of every instance.
    start_time_unix_s : int, optional
        The fleet's common ``--start-time``; :meth:`gps_unix_ms` needs it.
    period_s : float
        Wall seconds between measurement rounds.
    settle_s : float
        Wall time constant of the correction: an instance ``e`` simulated seconds ahead runs at
        ``speedup * (1 - e / (speedup * settle_s))``, at least ``min_factor * speedup``.
    min_factor : float
    steer : bool
        ``False``: measure only (the drift of free-running instances).
    connect_timeout_s : float
    """

    def __init__(self, instances, speedup: float, *, start_time_unix_s: int | None = None,
                 period_s: float = 0.2, settle_s: float = 1.0, min_factor: float = 0.05, steer: bool = True,
                 connect_timeout_s: float = 20.0):
        self.instances = tuple(int(i) for i in instances)
        if not self.instances:
            raise SitlError("FleetClock: no instances")
        if not speedup > 0:
            raise SitlError(f"FleetClock: speedup {speedup!r} must be > 0")
        if not (period_s > 0 and settle_s > 0 and 0 < min_factor <= 1):
            raise SitlError(f"FleetClock: period_s {period_s!r} and settle_s {settle_s!r} must be > 0, "
                            f"min_factor {min_factor!r} in (0, 1]")
        self.speedup = float(speedup)
        self.start_time_unix_s = start_time_unix_s
        self.period_s = float(period_s)
        self.settle_s = float(settle_s)
        self.min_factor = float(min_factor)
        self.steer = steer
        self.connect_timeout_s = float(connect_timeout_s)
        self.samples: list[ClockSample] = []
        self.param_sets = 0
        self._factor = [1.0] * len(self.instances)
        self._conns = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None

    # --- life cycle ------------------------------------------------------------------------
    def __enter__(self) -> FleetClock:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        """Connect to every instance and start measuring (and steering) in a thread."""
        from pymavlink import mavutil

        for inst in self.instances:
            deadline = time.monotonic() + self.connect_timeout_s
            while True:
                try:
                    conn = mavutil.mavlink_connection(aux_endpoint(inst), source_system=253, retries=0)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        self._close()
                        raise SitlError(f"FleetClock: instance {inst}: no MAVLink on {aux_endpoint(inst)} "
                                        f"after {self.connect_timeout_s:g} s") from None
                    time.sleep(0.2)
            self._conns.append(conn)
        self._thread = threading.Thread(target=self._run, name="sitl fleet clock", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread; every instance gets the fleet's speed-up back; links closed."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self.steer:
            for k in range(len(self._conns)):
                if self._factor[k] != 1.0:
                    self._set_factor(k, 1.0)
        self._close()

    def _close(self) -> None:
        for c in self._conns:
            try:
                c.close()
            except OSError:
                pass
        self._conns = []

    # --- measuring and steering --------------------------------------------------------------
    def measure(self) -> ClockSample | None:
        """One round: every instance's simulated time at one wall instant (the round's last
        reply), from each reply extrapolated at that instance's current speed-up."""
        replies = []
        for c in self._conns:
            r = probe_sim_time(c)
            if r is None:
                return None
            replies.append(r)
        wall = max(w for w, _s, _r in replies)
        sims = tuple(s + self.speedup * f * (wall - w) for (w, s, _r), f in zip(replies, self._factor))
        return ClockSample(wall, sims, tuple(r for _w, _s, r in replies))

    def _set_factor(self, k: int, factor: float) -> None:
        c = self._conns[k]
        c.mav.param_set_send(c.target_system or 0, c.target_component or 0, SPEEDUP_PARAM,
                             self.speedup * factor, MAV_PARAM_TYPE_REAL32)
        self._factor[k] = factor
        self.param_sets += 1

    def _run(self) -> None:
        try:
            for c in self._conns:
                c.wait_heartbeat(timeout=self.connect_timeout_s)
            while not self._stop.is_set():
                t = time.monotonic()
                sample = self.measure()
                if sample is not None:
                    with self._lock:
                        self.samples.append(sample)
                    if self.steer:
                        self._steer(sample)
                for c in self._conns:  # drain what the vehicles stream on this link
                    while c.recv_match(blocking=False) is not None:
                        pass
                self._stop.wait(max(0.0, self.period_s - (time.monotonic() - t)))
        except Exception as exc:  # noqa: BLE001 - reported by wait_aligned and status
            self.error = f"{type(exc).__name__}: {exc}"

    def _steer(self, sample: ClockSample) -> None:
        laggard = min(sample.sim_s)
        for k, s in enumerate(sample.sim_s):
            ahead = s - laggard
            factor = max(self.min_factor, 1.0 - ahead / (self.speedup * self.settle_s))
            if abs(factor - self._factor[k]) > 1e-3 or (factor == 1.0 and self._factor[k] != 1.0):
                self._set_factor(k, factor)

    # --- what the harness and the benches ask ----------------------------------------------
    def latest(self) -> ClockSample | None:
        with self._lock:
            return self.samples[-1] if self.samples else None

    def wait_aligned(self, tolerance_s: float, timeout_s: float, rounds: int = 3) -> ClockSample:
        """Block until ``rounds`` consecutive rounds have every instance within ``tolerance_s``
        of simulated time of each other; :class:`SitlError` after ``timeout_s`` wall."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < deadline:
            if self.error:
                raise SitlError(f"FleetClock: {self.error}")
            with self._lock:
                tail = self.samples[-rounds:]
            if len(tail) == rounds and all(s.spread_s <= tolerance_s for s in tail) and len(self.samples) > seen:
                return tail[-1]
            time.sleep(self.period_s)
        last = self.latest()
        raise SitlError(f"FleetClock: instances {list(self.instances)} not within {1e3 * tolerance_s:g} ms of "
                        f"simulated time after {timeout_s:g} s"
                        + (f" (spread {1e3 * last.spread_s:.1f} ms)" if last else " (no TIMESYNC replies)"))

    def fleet_sim_s(self) -> float:
        """The fleet's simulated time now (the laggard's, extrapolated from the last round)."""
        last = self.latest()
        if last is None:
            raise SitlError("FleetClock: not measured yet")
        return min(last.sim_s) + self.speedup * (time.monotonic() - last.wall_s)

    def gps_unix_ms(self) -> int:
        """The fleet's GPS clock now, as UNIX ms (``--start-time`` plus the fleet's simulated
        time, as SITL computes its GPS time): what the ground side's start hold must read
        instead of the host clock, which runs at 1/speed-up of it."""
        if self.start_time_unix_s is None:
            raise SitlError("FleetClock: no common --start-time, so no fleet GPS clock")
        return int(1000 * self.start_time_unix_s + round(1000 * self.fleet_sim_s()))

    def spread_stats(self, since_wall_s: float = float("-inf")) -> dict:
        """Pairwise simulated-time spread of the rounds after ``since_wall_s``: median, p95, max
        (s), and the median round trip (s)."""
        with self._lock:
            rows = [s for s in self.samples if s.wall_s >= since_wall_s]
        if not rows:
            return dict(n=0)
        spreads = sorted(s.spread_s for s in rows)
        return dict(n=len(rows), median_s=statistics.median(spreads),
                    p95_s=spreads[min(len(spreads) - 1, int(0.95 * len(spreads)))], max_s=spreads[-1],
                    rtt_median_s=statistics.median(r for s in rows for r in s.rtt_s))


def shared_start_time_unix_s(now_s: float | None = None) -> int:
    """A common ``--start-time`` for a fleet: the host's current whole UNIX second (a real date,
    so the vehicles' GPS week and UTC look like a flight today)."""
    return int(time.time() if now_s is None else now_s)
