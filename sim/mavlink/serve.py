"""Serve many simulated vehicles as MAVLink endpoints from one thread.

:class:`SimServer` owns a list of :class:`sim.mavlink.endpoint.MavlinkVehicle`, waits on all
their sockets with one selector, runs their streams and protocol timeouts on the wall clock,
and advances their flights in sim time (``time_factor`` x wall time, fixed step ``step_s``).
``run()`` blocks until :meth:`SimServer.stop` (thread-safe, also from a signal handler);
``start()`` runs it in a background thread (tests); it is a context manager. A vehicle given
port 0 binds a free port the OS picks; :attr:`SimServer.ports` reads the bound ports back once
``start()`` returned (no guessed or probed ports).
"""

from __future__ import annotations

import datetime
import math
import os
import selectors
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from mavstealth.model.mission_item import Autopilot, Mission
from mavstealth.missions.autopilot_params import safety_params

from sim.mavlink.flight_link import FleetFlight, origin_of
from sim.mavlink.endpoint import MavlinkVehicle, VehicleConfig
from sim.core.params import VehicleParams
from sim.mavlink.param_server import vehicle_parameters
from sim.mavlink.mission_server import MissionServerConfig, RequestStyle


@dataclass(frozen=True)
class ServeTiming:
    """Sim clock of a server.

    Parameters
    ----------
    time_factor : float
        Sim seconds per wall second (1 = real time).
    step_s : float
        Fixed sim step of the flight models.
    max_steps_per_tick : int
        Upper bound of flight steps per loop pass, so a slow machine lags instead of freezing
        the protocol.
    wake_s : float
        Shortest wall time between two flight advances (the fleet sim integrates whole blocks
        in closed form, so fewer, longer advances cost less).
    """

    time_factor: float = 1.0
    step_s: float = 0.02
    max_steps_per_tick: int = 5000
    wake_s: float = 0.05

    def __post_init__(self):
        if not (math.isfinite(self.time_factor) and self.time_factor > 0):
            raise ValueError(f"time_factor = {self.time_factor}: must be a finite number > 0")
        if not self.step_s > 0:
            raise ValueError(f"step_s = {self.step_s}: must be > 0")
        if self.max_steps_per_tick < 1:
            raise ValueError(f"max_steps_per_tick = {self.max_steps_per_tick}: must be >= 1")
        if not self.wake_s > 0:
            raise ValueError(f"wake_s = {self.wake_s}: must be > 0")


class SimServer:
    """Runs vehicles until stopped.

    Parameters
    ----------
    vehicles : list of MavlinkVehicle
        Not yet opened; :meth:`run` opens and closes them.
    timing : ServeTiming
        Time factor and flight step.
    flight : FleetFlight or None
        The flight of all vehicles (one vectorized fleet sim), advanced here in sim time; the
        vehicles hold their views. None: vehicles stand at home.
    """

    def __init__(self, vehicles: list[MavlinkVehicle], timing: ServeTiming = ServeTiming(),
                 flight: FleetFlight | None = None):
        self.vehicles = list(vehicles)
        self.timing = timing
        self.flight = flight
        self.sim_time_s = 0.0
        self.wall_time_s = 0.0
        self._stop_r, self._stop_w = os.pipe()
        self._stopping = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._ended = False

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        """Ask :meth:`run` to return (thread- and signal-safe; a no-op once stopping or ended)."""
        if self._stopping.is_set() or self._ended:
            return  # the wake-up pipe may be closed, its descriptor reused
        self._stopping.set()
        try:
            os.write(self._stop_w, b"x")
        except OSError:
            pass

    def start(self) -> "SimServer":
        """Run in a daemon thread; returns once every socket is bound."""
        self._thread = threading.Thread(target=self._run_catching, name="sim-serve", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise self._error
        return self

    @property
    def addresses(self) -> list[tuple[str, int]]:
        """``(host, port)`` of every vehicle, in order; bound ports once :meth:`start` returned."""
        return [vehicle.address for vehicle in self.vehicles]

    @property
    def ports(self) -> list[int]:
        """UDP port of every vehicle, in order (see :attr:`addresses`)."""
        return [port for _, port in self.addresses]

    def join(self, timeout_s: float | None = 10.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)

    def __enter__(self) -> "SimServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.join()

    def _run_catching(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # reported to start() or join()
            self._error = exc
            self._ready.set()

    # ------------------------------------------------------------------ loop
    def run(self) -> None:
        """Open the vehicles, serve until :meth:`stop`, close them."""
        opened: list[MavlinkVehicle] = []
        sel = selectors.DefaultSelector()
        try:
            for vehicle in self.vehicles:
                vehicle.open()
                opened.append(vehicle)
                sel.register(vehicle.fileno(), selectors.EVENT_READ, vehicle)
            sel.register(self._stop_r, selectors.EVENT_READ, None)
            self._ready.set()
            self._loop(sel)
        finally:
            sel.close()
            for vehicle in opened:
                vehicle.close()
            self._ended = True
            os.close(self._stop_r)
            os.close(self._stop_w)

    def _loop(self, sel) -> None:
        timing = self.timing
        wall_per_step_s = timing.step_s / timing.time_factor
        last_s = start_s = time.monotonic()
        debt_s = 0.0  # wall time not yet turned into flight steps
        next_due = {id(v): 0.0 for v in self.vehicles}
        while not self._stopping.is_set():
            now_s = time.monotonic()
            self.wall_time_s = now_s - start_s
            wake_s = now_s + 0.5
            for vehicle in self.vehicles:
                if now_s >= next_due[id(vehicle)]:
                    next_due[id(vehicle)] = vehicle.tick(now_s)
                wake_s = min(wake_s, next_due[id(vehicle)])
            debt_s, last_s = self._catch_up(debt_s, last_s, now_s, wall_per_step_s)
            if self.flight is not None:
                wake_s = min(wake_s, now_s + max(timing.wake_s, wall_per_step_s - debt_s))
            ready = sel.select(max(0.0, wake_s - time.monotonic()))
            if ready:  # the flights to now first: a datagram acts at the sim time it arrived (within a step)
                debt_s, last_s = self._catch_up(debt_s, last_s, time.monotonic(), wall_per_step_s)
            for key, _ in ready:
                if key.data is None:
                    return
                if key.data.on_readable(time.monotonic()):
                    next_due[id(key.data)] = 0.0  # re-plan its deadlines (an upload may have started)

    def _catch_up(self, debt_s: float, last_s: float, now_s: float, wall_per_step_s: float) -> tuple[float, float]:
        """The flights advanced by the wall time since ``last_s`` (plus the ``debt_s`` left over)
        in whole steps, to the nearest one: the new (debt, last); the debt stays within half a
        step either way. Run before the datagrams are handled, so a command acts at the sim time it
        arrived, within half a step: otherwise a MISSION_START or GUIDED target that arrived
        ``wake_s`` after the last advance would start that much early (``wake_s * time_factor``:
        100 ms at x2, 1.5 m at 15 m/s), and the vehicles of one burst handled either side of an
        advance would be set apart by it (for a whole flight, for a start)."""
        timing = self.timing
        debt_s += now_s - last_s
        steps = min(int(math.floor(debt_s / wall_per_step_s + 0.5)), timing.max_steps_per_tick)
        if steps:
            debt_s -= steps * wall_per_step_s
            debt_s = min(debt_s, wall_per_step_s * timing.max_steps_per_tick)
            self._step_flights(steps)
        return debt_s, now_s

    def _step_flights(self, steps: int) -> None:
        dt_s = steps * self.timing.step_s
        self.sim_time_s += dt_s
        if self.flight is None:
            return
        self.flight.advance(dt_s)
        for vehicle in self.vehicles:
            vehicle.after_flight_step()


@dataclass(frozen=True)
class FleetOptions:
    """How ``mavstealth sim serve`` lays out its vehicles.

    Vehicle ``i`` (0-based) binds ``host:base_port+i``; its system id is the mission's
    ``sysid`` when missions are given, else ``sysid_base + i``.
    """

    count: int = 1
    base_port: int = 14550
    host: str = "127.0.0.1"
    sysid_base: int = 1
    autopilot: Autopilot | None = None
    time_factor: float = 1.0
    signing_key: bytes | None = None
    signing_state_dir: str | os.PathLike | None = None  # vehicle-<sysid>.json each; None: in memory
    telemetry_hz: float = 4.0
    gcs_address: tuple[str, int] | None = None
    request_style: str = "int"
    home: tuple[float, float, float] = (0.0, 0.0, 0.0)
    emulate_ardupilot: bool = False

    def __post_init__(self):
        if self.count < 1:
            raise ValueError(f"count = {self.count}: must be >= 1")
        if not 1 <= self.base_port or self.base_port + self.count - 1 > 65535:
            raise ValueError(f"base_port = {self.base_port}: ports {self.base_port}.."
                             f"{self.base_port + self.count - 1} must lie in 1..65535")
        if not 1 <= self.sysid_base or self.sysid_base + self.count - 1 > 255:
            raise ValueError(f"sysid_base = {self.sysid_base}: system ids {self.sysid_base}.."
                             f"{self.sysid_base + self.count - 1} must lie in 1..255")
        if not self.telemetry_hz >= 0:
            raise ValueError(f"telemetry_hz = {self.telemetry_hz}: must be >= 0")


def build_server(options: FleetOptions, missions: list[Mission] | None = None,
                 frame_sink=None, params: VehicleParams | None = None, fly: bool = True,
                 rate_hz: float = 50.0, epoch_utc: datetime.datetime | None = None,
                 ports: list[int] | None = None) -> SimServer:
    """The vehicles of ``options`` (with ``missions`` preloaded, one vehicle each) in a server.

    ``ports``: the UDP port of each vehicle instead of ``options.base_port + i``; 0 binds a
    free port the OS picks (read back with :attr:`SimServer.ports` after ``start()``).

    Vehicles started for ``missions`` answer the missions' fence and failsafe parameters
    (:func:`~mavstealth.missions.autopilot_params.safety_params`), the others ArduCopter's defaults.

    With ``fly`` the vehicles fly their missions in one :class:`FleetFlight` (vehicle
    parameters ``params``, the sim core's defaults when None) at ``rate_hz``. Sim time 0 is
    ``epoch_utc`` (default: now), so a ``NAV_DELAY`` to a UTC time of day waits for the wall
    clock at time factor 1.
    """
    count = len(missions) if missions else options.count
    if ports is not None and len(ports) != count:
        raise ValueError(f"ports: {len(ports)} given for {count} vehicles")
    if options.emulate_ardupilot:
        # what a real ArduCopter's mission store does (docs/design.md section 5), but still atomic
        mission_config = MissionServerConfig(request_style=RequestStyle.LEGACY, no_space_after_boot_s=2.0,
                                             replace_home_item=True)
    else:
        mission_config = MissionServerConfig(request_style=RequestStyle(options.request_style))
    configs = []
    seen_sysids: dict[int, int] = {}
    # vehicles started for missions get their fence and failsafe parameters, as `sitl serve` boots them
    safety = {p.name: p.value for p in safety_params(missions)} if missions else {}
    for i in range(count):
        mission = missions[i] if missions else None
        sysid = mission.sysid if mission else options.sysid_base + i
        if sysid in seen_sysids:
            raise ValueError(f"vehicles {seen_sysids[sysid]} and {i}: both have system id {sysid}")
        seen_sysids[sysid] = i
        autopilot = options.autopilot or (mission.autopilot if mission else Autopilot.ARDUPILOT)
        home = ((mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_m) if mission
                else options.home)
        rates = {"HEARTBEAT": 1.0, "GLOBAL_POSITION_INT": options.telemetry_hz,
                 "MISSION_CURRENT": 1.0, "EXTENDED_SYS_STATE": 1.0}
        config = VehicleConfig(
            system_id=sysid, port=options.base_port + i if ports is None else ports[i], host=options.host,
            component_id=mission.compid if mission else 1, autopilot=autopilot,
            gcs_address=options.gcs_address, rates_hz=rates, signing_key=options.signing_key,
            signing_state=(Path(options.signing_state_dir) / f"vehicle-{sysid}.json"
                           if options.signing_state_dir is not None and options.signing_key else None),
            mission=mission_config, home_lat_deg=home[0], home_lon_deg=home[1], home_alt_m=home[2],
            name=mission.name if mission else f"uav-{i + 1:02d}",
            parameters={**vehicle_parameters(params or VehicleParams(), sysid), **safety})
        configs.append(config)
    flight = None
    if fly:
        homes = [(c.home_lat_deg, c.home_lon_deg, c.home_alt_m) for c in configs]
        flight = FleetFlight(count, params or VehicleParams(), origin_of(homes), homes, rate_hz=rate_hz,
                             epoch_utc=epoch_utc or datetime.datetime.now(datetime.timezone.utc))
    vehicles = [MavlinkVehicle(c, flight=flight.views[i] if flight else None,
                               items=missions[i].items if missions else (), frame_sink=frame_sink)
                for i, c in enumerate(configs)]
    timing = ServeTiming(time_factor=options.time_factor, step_s=flight.step_s if flight else 1.0 / rate_hz)
    return SimServer(vehicles, timing, flight=flight)
