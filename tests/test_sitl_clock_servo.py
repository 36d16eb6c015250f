"""The fleet clock (``sim.sitl.clock.FleetClock``) against fake SITL instances over real TCP and
pymavlink: each fake keeps a simulated clock that runs at its ``SIM_SPEEDUP`` (set at run time
by PARAM_SET, as SITL's ``Aircraft::update`` reads it), possibly slower than asked (a starved
instance), and answers TIMESYNC from it as ArduPilot does. The checks read the fakes' own
clocks, not the servo's estimates. The real SITL is in tests/sitl/test_sitl_clock.py."""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim.sitl.clock import AUX_TCP_OFFSET, FleetClock, SitlError  # noqa: E402
from sim.sitl.harness import BASE_PORT, PORT_STRIDE, instance_ports_free  # noqa: E402


class FakeInstance:
    """A TCP MAVLink peer on instance ``n``'s SERIAL1 port with a simulated clock."""

    def __init__(self, n: int, sim0_s: float, speedup: float, pace: float = 1.0, max_rate: float = 1e9):
        self.n, self.speedup, self.pace, self.max_rate = n, speedup, pace, max_rate
        self._sim_s, self._wall_s = sim0_s, time.monotonic()
        self._lock = threading.Lock()
        self.server = socket.create_server(("127.0.0.1", BASE_PORT + PORT_STRIDE * n + AUX_TCP_OFFSET))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def sim_s(self, wall_s: float | None = None) -> float:
        """The simulated time at ``wall_s`` (default now): advanced at speedup x pace, at most
        ``max_rate`` simulated s per wall s (the host's CPU)."""
        with self._lock:
            w = time.monotonic() if wall_s is None else wall_s
            return self._sim_s + self._rate() * (w - self._wall_s)

    def _rate(self) -> float:
        return min(self.speedup * self.pace, self.max_rate)

    def _set_speedup(self, value: float) -> None:
        with self._lock:
            now = time.monotonic()
            self._sim_s += self._rate() * (now - self._wall_s)
            self._wall_s, self.speedup = now, value

    def _serve(self) -> None:
        self.server.settimeout(0.2)
        while not self.stop.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            conn.settimeout(0.05)
            mav = mavlink.MAVLink(None, srcSystem=self.n + 1, srcComponent=1)
            last_hb = 0.0
            while not self.stop.is_set():
                if time.monotonic() - last_hb > 0.5:
                    last_hb = time.monotonic()
                    conn.sendall(mav.heartbeat_encode(2, 3, 0, 0, 0).pack(mav))
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                except OSError:
                    break
                if not data:
                    break
                for msg in mav.parse_buffer(data) or ():
                    if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                        reply = mav.timesync_encode(int(self.sim_s() * 1e9), msg.ts1)
                        conn.sendall(reply.pack(mav))
                    elif msg.get_type() == "PARAM_SET" and msg.param_id == "SIM_SPEEDUP":
                        self._set_speedup(msg.param_value)
            conn.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.server.close()


def _free_instances(count: int) -> list[int]:
    for first in range(40, 100 - count):
        if all(instance_ports_free(first + k) for k in range(count)):
            return list(range(first, first + count))
    pytest.skip("no free instance ports")


@pytest.fixture
def fakes():
    made = []

    def make(sims, speedup=5.0, paces=None, max_rates=None):
        for n, s0, pace, cap in zip(_free_instances(len(sims)), sims, paces or [1.0] * len(sims),
                                    max_rates or [1e9] * len(sims)):
            made.append(FakeInstance(n, s0, speedup, pace, cap))
        return made
    yield make
    for f in made:
        f.close()


def test_instances_seconds_apart_are_brought_to_one_simulated_time(fakes):
    """Booted 3 and 6 s of simulated time apart: within 20 ms after a few seconds, by their own
    clocks; every instance gets the fleet's speed-up back when the clock stops."""
    fs = fakes([10.0, 7.0, 4.0])
    with FleetClock([f.n for f in fs], 5.0, start_time_unix_s=1_798_000_000) as clock:
        clock.wait_aligned(0.02, timeout_s=15.0)
        spreads = []
        for _ in range(40):  # 2 s after the clock says aligned, by the fakes' own clocks
            now = time.monotonic()
            sims = [f.sim_s(now) for f in fs]
            spreads.append(max(sims) - min(sims))
            time.sleep(0.05)
        assert sorted(spreads)[20] <= 0.015 and max(spreads) <= 0.04, [round(1e3 * x, 1) for x in spreads]
        # the fleet's GPS clock is the start time plus the fleet's simulated time
        assert abs(clock.gps_unix_ms() - (1_798_000_000_000 + 1e3 * min(f.sim_s() for f in fs))) <= 40
    deadline = time.monotonic() + 2.0  # the last PARAM_SETs reach the fakes' threads
    while time.monotonic() < deadline and any(f.speedup != 5.0 for f in fs):
        time.sleep(0.05)
    assert [f.speedup for f in fs] == [5.0, 5.0, 5.0]


@pytest.mark.slow
@pytest.mark.parametrize("paces, max_rates", [
    ([1.0, 0.8, 1.0], None),               # starved by a steady share
    ([1.0, 1.0, 1.0], [1e9, 4.0, 1e9]),    # cannot run faster than 4x
])
def test_a_starved_instance_sets_the_pace_with_the_documented_standing_offset(fakes, paces, max_rates):
    """One instance, booted 2 s of simulated time behind, keeps only 4x of the asked 5x: the
    others are slowed to its pace (by the fakes' own clocks) and, the correction being
    proportional, stay ahead of it by the lead that slows them that much: (1 - 0.8) x 5 x 1 s
    = 1 s (docs/sitl.md, limits)."""
    fs = fakes([5.0, 3.0, 5.0], paces=paces, max_rates=max_rates)
    with FleetClock([f.n for f in fs], 5.0, period_s=0.1):
        time.sleep(8.0)
        t0 = time.monotonic()
        s0 = [f.sim_s(t0) for f in fs]
        time.sleep(2.0)
        now = time.monotonic()
        s1 = [f.sim_s(now) for f in fs]
    paces_now = [(b - a) / (now - t0) for a, b in zip(s0, s1)]
    assert all(3.8 <= x <= 4.2 for x in paces_now), paces_now
    leads = [x - s1[1] for x in s1]
    assert all(0.8 <= leads[k] <= 1.2 for k in (0, 2)), leads


def test_bad_settings_and_a_missing_instance_are_errors(fakes):
    with pytest.raises(SitlError, match="no instances"):
        FleetClock([], 5.0)
    with pytest.raises(SitlError, match="speedup"):
        FleetClock([20], 0.0)
    with pytest.raises(SitlError, match="min_factor"):
        FleetClock([20], 5.0, min_factor=0.0)
    n = _free_instances(1)[0]
    with pytest.raises(SitlError, match=f"instance {n}: no MAVLink"):
        FleetClock([n], 5.0, connect_timeout_s=0.3).start()
    with pytest.raises(SitlError, match="no common --start-time"):
        FleetClock([n], 5.0).gps_unix_ms()
