"""Start and stop ArduCopter SITL instances on loopback: the real autopilot in the loop.

The binary is named by the environment variable :data:`ENV_BINARY` (or passed in); the
loopback shim ``loopback_bind.so`` and the defaults ``copter.parm`` are taken from the binary's
directory (``shared/ardupilot-sitl/``). The shim is always preloaded, so every socket SITL opens
stays on 127.0.0.1.

Instance ``N`` (``-I N``) runs in its own working directory (``eeprom.bin``, ``logs/*.BIN``,
``sitl.log``), serves MAVLink on TCP ``5760 + 10 N`` and reads ``--defaults
copter.parm,mavstealth.parm``, the second file holding its ``MAV_SYSID`` and the flight
parameters of :func:`sim.sitl.params.mission_params`. Instances start one at a time, each
after the previous one answered a heartbeat with its sysid (instances started back to back
have died silently); they stop by PID, SIGTERM then SIGKILL, on :meth:`SitlFleet.stop` or
when the ``with`` block exits, however it exits.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from mavstealth.model.errors import MavstealthError
from mavstealth.model.mission_item import MavCmd, Mission
from sim.sitl.params import SitlParam

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported (in wait_heartbeat)

ENV_BINARY = "MAVSTEALTH_ARDUCOPTER_SITL"
BASE_PORT = 5760
PORT_STRIDE = 10
PRELOAD_NAME = "loopback_bind.so"
DEFAULTS_NAME = "copter.parm"
PARAM_FILE_NAME = "mavstealth.parm"
MAV_TYPE_GCS = 6


# SITL's GPS and the EKF's use of it (issue 12 item 4, docs/sitl.md "Time-keeping"). Measured with
# the time-keeping on pairs of SITL x10 vehicles (truth SIM2 against the EKF's POS), one change
# at a time:
# - SIM_GPS1_HZ 10 made it worse: SITL's u-blox time of week is floored to 200 ms, so every
#   second fix repeats it and the driver stamps that fix with its processing time (its 50 Hz
#   task, a per-boot phase) instead of the arrival time: 23-31 ms between alternate fixes, a
#   different mean per vehicle. At the default 5 Hz every fix gets the same arrival-based stamp
#   on every vehicle (GPA.SMS 83.3 ms after the simulated sample on each, within 0.03 ms).
# - The lag the EKF assumes is the simulated one (GPS1_DELAY_MS = SIM_GPS1_LAG_MS): the u-blox
#   driver's own default (120 ms) put every vehicle 20 ms (0.3 m) behind.
# - EK3_POSNE_M_NSE 0.1 / EK3_VELNE_M_NSE 0.05 (defaults 0.5 / 0.3): SITL's GPS is exact to its
#   1e-7 deg steps (std 5 mm against the truth), and the EKF's wander against the truth fell from
#   4.5 to 1.8 cm std. These are for a GPS of that quality (RTK on a real vehicle), hence SITL only.
# - GUID_TIMEOUT 10 (default 3): GUIDED carries the last position target on at its velocity until
#   the timeout, then stops. On a loaded 2-core host at x10 the scripting thread went silent for
#   6.2 s of sim time once (0.6 s wall): the vehicle braked to 11 m/s and ran 12 m off the schedule.
# What stays: the EKF fuses each fix at its 12.5 ms prediction step, so its position is late or
# early by a constant 0-13 ms per boot (0-0.2 m at 15 m/s, different on every vehicle); the
# time-keeping script measures that against the GPS fixes (mavstealth.io.timekeeping_files).
GPS_TIMING_PARAMS = (
    SitlParam("SIM_GPS1_LAG_MS", 100.0, "the simulated GPS lag, stated (the default)"),
    SitlParam("GPS1_DELAY_MS", 100.0, "the EKF's GPS lag = the simulated one (the driver's default differs)"),
    SitlParam("SIM_GPS1_HZ", 5.0, "simulated GPS at 5 Hz (the default; 10 Hz repeats the time of week)"),
    SitlParam("GPS1_RATE_MS", 200.0, "GPS updates at 5 Hz (the default), as simulated"),
    SitlParam("EK3_POSNE_M_NSE", 0.1, "SITL's GPS position is exact to 1e-7 deg (default 0.5 m)"),
    SitlParam("EK3_VELNE_M_NSE", 0.05, "SITL's GPS velocity is exact (default 0.3 m/s)"),
    SitlParam("GUID_TIMEOUT", 10.0, "GUIDED keeps the time-keeping's last target for 10 s (default 3): "
                                    "on a loaded host SITL's scripting thread can starve for seconds of sim time"),
)

# TCP 5760/5762/5763 + 10 N and UDP 5501 + 10 N (RC input): what instance N binds on loopback
INSTANCE_TCP_OFFSETS = (0, 2, 3)
RC_UDP_BASE = 5501


class SitlError(MavstealthError):
    """SITL could not be found, started or reached."""


@dataclass(frozen=True)
class SitlVehicle:
    """One SITL instance to start: ``instance`` (``-I``), ``sysid``, home and a label.

    ``home`` is (latitude deg, longitude deg, altitude m AMSL, heading deg).
    """

    instance: int
    sysid: int
    home: tuple[float, float, float, float]
    label: str = ""

    def __post_init__(self):
        if not 0 <= self.instance <= 99:
            raise SitlError(f"instance {self.instance}: must be in [0, 99] (TCP port 5760 + 10 N)")
        if not 1 <= self.sysid <= 255:
            raise SitlError(f"sysid {self.sysid}: must be in [1, 255]")

    @property
    def port(self) -> int:
        """TCP port of SERIAL0 (MAVLink)."""
        return BASE_PORT + PORT_STRIDE * self.instance

    @property
    def endpoint(self) -> str:
        """Connection string of the vehicle for a ground station (``tcp:127.0.0.1:PORT``)."""
        return f"tcp:127.0.0.1:{self.port}"

    @property
    def home_arg(self) -> str:
        lat, lon, alt, hdg = self.home
        return f"{lat:.7f},{lon:.7f},{alt:.3f},{hdg:g}"


def takeoff_position(mission: Mission) -> tuple[float, float]:
    """Latitude and longitude (deg) of the mission's NAV_TAKEOFF item: the UAV's pad."""
    for item in mission.items:
        if int(item.command) == int(MavCmd.NAV_TAKEOFF):
            return item.x / 1e7, item.y / 1e7
    return mission.home_lat_deg, mission.home_lon_deg


def through_cells(mission: Mission, cells: int) -> Mission:
    """``mission`` cut after the exit of held segment ``cells - 1``: its items up to the item
    after that exit, then RETURN_TO_LAUNCH; segments and metadata kept for those cells.

    Missions longer than SITL's mission storage (650 items; NO_SPACE) can still be flown
    through their first cells, and shorter uploads boot faster.
    """
    import dataclasses

    from mavstealth.model.mission_item import MavFrame, MissionItem

    if not 1 <= cells <= len(mission.segments):
        raise SitlError(f"{mission.name}: cells {cells} must be in [1, {len(mission.segments)}]")
    last = mission.segments[cells - 1].exit_seq + 1
    items = mission.items[:last + 1] + (MissionItem(seq=last + 1, command=MavCmd.NAV_RETURN_TO_LAUNCH,
                                                    frame=MavFrame.MISSION),)
    md = dict(mission.metadata)
    seqs = list(md.get("waypoint_seqs") or ())
    keep = sum(1 for q in seqs if q <= last)
    for key in ("waypoint_seqs", "waypoint_kinds", "waypoint_cells", "arrival_s", "departure_s", "leg_speeds_m_s"):
        if isinstance(md.get(key), list) and len(md[key]) == len(seqs):
            md[key] = md[key][:keep]
    return dataclasses.replace(mission, items=items, segments=mission.segments[:cells],
                               leg_times_s=mission.leg_times_s[:max(0, keep - 1)], metadata=md)


def vehicles_for_missions(missions, first_instance: int = 0) -> tuple[SitlVehicle, ...]:
    """One vehicle per mission: its sysid, and its pad (the take-off position) as home."""
    out = []
    seen: dict[int, str] = {}
    for k, m in enumerate(missions):
        if m.sysid in seen:
            raise SitlError(f"{m.name} and {seen[m.sysid]} have the same sysid {m.sysid}")
        seen[m.sysid] = m.name
        lat, lon = takeoff_position(m)
        out.append(SitlVehicle(first_instance + k, m.sysid, (lat, lon, m.home_alt_m, 0.0), m.name))
    return tuple(out)


def vehicles_for_count(count: int, home: tuple[float, float, float], sysid_base: int = 1,
                       first_instance: int = 0) -> tuple[SitlVehicle, ...]:
    """``count`` vehicles without missions, all homed at ``home`` (lat deg, lon deg, alt m)."""
    if count < 1:
        raise SitlError(f"count {count}: must be >= 1")
    return tuple(SitlVehicle(first_instance + k, sysid_base + k, (*home, 0.0), f"sitl-{k}")
                 for k in range(count))


def instance_ports_free(instance: int) -> bool:
    """Whether every port instance ``instance`` would bind is free on 127.0.0.1 (TCP and UDP)."""
    import socket

    wanted = [(socket.SOCK_STREAM, BASE_PORT + PORT_STRIDE * instance + k) for k in INSTANCE_TCP_OFFSETS]
    wanted.append((socket.SOCK_DGRAM, RC_UDP_BASE + PORT_STRIDE * instance))
    for kind, port in wanted:
        with socket.socket(socket.AF_INET, kind) as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_first_instance(count: int, start: int = 0) -> int:
    """The first instance number ``N >= start`` such that instances ``N .. N + count - 1`` find
    all their ports free (another SITL, e.g. another user's, may hold 5760 + 10 k)."""
    if count < 1:
        raise SitlError(f"count {count}: must be >= 1")
    for first in range(start, 100 - count + 1):
        if all(instance_ports_free(first + k) for k in range(count)):
            return first
    raise SitlError(f"no {count} consecutive SITL instance numbers with free ports (TCP 5760 + 10 N) on 127.0.0.1")


def find_binary(path: str | os.PathLike | None = None, environ=None) -> Path:
    """The SITL binary: ``path``, else ``$MAVSTEALTH_ARDUCOPTER_SITL``; checked to be executable
    and to have ``loopback_bind.so`` and ``copter.parm`` beside it."""
    environ = os.environ if environ is None else environ
    text = os.fspath(path) if path is not None else environ.get(ENV_BINARY, "")
    what = f"{ENV_BINARY}={text}" if path is None else f"SITL binary {text}"
    if not text:
        raise SitlError(f"no ArduCopter SITL binary: set {ENV_BINARY} to its path "
                        "(e.g. shared/ardupilot-sitl/arducopter)")
    binary = Path(text).expanduser()
    if not binary.is_file():
        raise SitlError(f"{what}: no such file")
    if not os.access(binary, os.X_OK):
        raise SitlError(f"{what}: not executable")
    for name in (PRELOAD_NAME, DEFAULTS_NAME):
        if not (binary.parent / name).is_file():
            raise SitlError(f"{binary.parent / name}: missing beside the SITL binary "
                            f"({PRELOAD_NAME} keeps every socket on loopback, {DEFAULTS_NAME} holds the defaults)")
    return binary.resolve()


def wait_heartbeat(endpoint: str, sysid: int, timeout_s: float, alive=lambda: True) -> float:
    """Connect to ``endpoint``, wait for a vehicle HEARTBEAT from ``sysid``, disconnect.

    Returns the wall seconds it took. Raises :class:`SitlError` on timeout, on a heartbeat
    from another sysid, or when ``alive()`` turns false (the process died).
    """
    from pymavlink import mavutil

    t0 = time.monotonic()
    deadline = t0 + timeout_s
    conn = None
    try:
        while conn is None:
            if not alive():
                raise SitlError(f"{endpoint}: the SITL process exited before it served MAVLink")
            try:
                conn = mavutil.mavlink_connection(endpoint, source_system=255, retries=0)
            except OSError:
                if time.monotonic() > deadline:
                    raise SitlError(f"{endpoint}: no MAVLink server after {timeout_s:g} s") from None
                time.sleep(0.2)
        others = set()
        while time.monotonic() < deadline:
            if not alive():
                raise SitlError(f"{endpoint}: the SITL process exited while booting")
            msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is None or msg.type == MAV_TYPE_GCS:
                continue
            if msg.get_srcSystem() == sysid:
                return time.monotonic() - t0
            others.add(msg.get_srcSystem())
        seen = f" (heard sysid {sorted(others)}: MAV_SYSID not applied?)" if others else ""
        raise SitlError(f"{endpoint}: no HEARTBEAT from sysid {sysid} in {timeout_s:g} s{seen}")
    finally:
        if conn is not None:
            conn.close()


@dataclass
class SitlProcess:
    """A started instance: its vehicle, process, working directory and boot time."""

    vehicle: SitlVehicle
    process: subprocess.Popen
    workdir: Path
    boot_s: float = 0.0
    log: object = field(default=None, repr=False)

    @property
    def pid(self) -> int:
        return self.process.pid

    def log_tail(self, lines: int = 8) -> str:
        try:
            text = (self.workdir / "sitl.log").read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.strip().splitlines()[-lines:])


class SitlFleet:
    """N ArduCopter SITL instances, started one by one and stopped by PID.

    Parameters
    ----------
    vehicles : sequence of SitlVehicle
    workdir : path
        Parent of the instances' working directories (``inst<N>`` each), created.
    binary : path, optional
        The SITL binary (default ``$MAVSTEALTH_ARDUCOPTER_SITL``, :func:`find_binary`).
    speedup : float
        SITL's ``--speedup`` (sim seconds per wall second).
    params : sequence of SitlParam
        Written to every instance's parameter file after its ``MAV_SYSID``.
    boot_timeout_s : float
        Wall time for one instance to answer a heartbeat.
    stop_timeout_s : float
        Wall time between SIGTERM and SIGKILL.
    model : str
        SITL frame (``--model``), default ``+``.
    wipe : bool
        ``-w``: start from the defaults, not the instance's saved ``eeprom.bin``.
    scripts : mapping, optional
        Lua scripts per instance number: ``{instance: {file name: text}}``, written into the
        instance's ``scripts/`` directory before it boots, with ``SCR_ENABLE 1`` in its
        parameter file (the time-keeping of ``mavstealth.io.timekeeping_files``).
    start_time_unix_s : int, optional
        ``--start-time`` for every instance (whole UNIX seconds): SITL's GPS time is this plus
        the instance's simulated time, so the fleet shares one GPS clock (``sim.sitl.clock``,
        which also aligns the instances' simulated times). Default: each instance its own
        launch second.

    Use as a context manager: the instances run inside the ``with`` block.
    """

    def __init__(self, vehicles, workdir, *, binary=None, speedup: float = 1.0, params=(),
                 boot_timeout_s: float = 90.0, stop_timeout_s: float = 10.0, model: str = "+",
                 wipe: bool = True, scripts=None, start_time_unix_s: int | None = None):
        self.vehicles = tuple(vehicles)
        if not self.vehicles:
            raise SitlError("no vehicles to start")
        ports = [v.port for v in self.vehicles]
        if len(set(ports)) != len(ports):
            raise SitlError(f"two vehicles share an instance number: ports {ports}")
        if not speedup > 0:
            raise SitlError(f"speedup {speedup!r}: must be > 0")
        self.binary = find_binary(binary)
        self.workdir = Path(workdir)
        self.speedup = float(speedup)
        self.params: tuple[SitlParam, ...] = tuple(params)
        self.boot_timeout_s = float(boot_timeout_s)
        self.stop_timeout_s = float(stop_timeout_s)
        self.model = model
        self.wipe = wipe
        self.scripts = {int(k): dict(v) for k, v in (scripts or {}).items()}
        unknown = set(self.scripts) - {v.instance for v in self.vehicles}
        if unknown:
            raise SitlError(f"scripts for instances {sorted(unknown)}: no such vehicle")
        if start_time_unix_s is not None and not (
                isinstance(start_time_unix_s, int) and 315_964_800 <= start_time_unix_s < 2**31):
            raise SitlError(f"start_time_unix_s {start_time_unix_s!r}: must be whole UNIX seconds after the "
                            "GPS epoch (1980-01-06, 315964800) and below 2**31 (SITL reads it with atoi)")
        self.start_time_unix_s = start_time_unix_s
        self.running: list[SitlProcess] = []

    # --- life cycle ------------------------------------------------------------------------
    def __enter__(self) -> SitlFleet:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        """Start every instance, each after the previous one answered; all stopped on failure."""
        try:
            for v in self.vehicles:
                self._start_one(v)
        except BaseException:
            self.stop()
            raise

    def _param_text(self, v: SitlVehicle) -> str:
        lines = [f"# written by mavstealth for {v.label or f'instance {v.instance}'}", f"MAV_SYSID {v.sysid}"]
        for p in self.params:
            lines += [f"# {p.reason}", p.line()]
        if self.scripts.get(v.instance):
            lines += ["# Lua scripts in scripts/: " + ", ".join(sorted(self.scripts[v.instance])), "SCR_ENABLE 1"]
        return "\n".join(lines) + "\n"

    def _start_one(self, v: SitlVehicle) -> SitlProcess:
        wd = self.workdir / f"inst{v.instance}"
        wd.mkdir(parents=True, exist_ok=True)
        (wd / PARAM_FILE_NAME).write_text(self._param_text(v))
        if self.scripts.get(v.instance):
            (wd / "scripts").mkdir(exist_ok=True)
            for name, text in self.scripts[v.instance].items():
                if "/" in name or name.startswith("."):
                    raise SitlError(f"script name {name!r}: must be a plain file name")
                (wd / "scripts" / name).write_text(text)
        here = self.binary.parent
        argv = [str(self.binary), "--model", self.model, "--speedup", f"{self.speedup:g}",
                "--defaults", f"{here / DEFAULTS_NAME},{PARAM_FILE_NAME}",
                "--home", v.home_arg, "-I", str(v.instance)]
        if self.wipe:
            argv.append("-w")
        if self.start_time_unix_s is not None:
            argv += ["--start-time", str(self.start_time_unix_s)]
        env = dict(os.environ)
        env["LD_PRELOAD"] = " ".join(p for p in (str(here / PRELOAD_NAME), env.get("LD_PRELOAD", "")) if p)
        log = open(wd / "sitl.log", "wb")
        try:
            proc = subprocess.Popen(argv, cwd=wd, stdin=subprocess.DEVNULL, stdout=log,
                                    stderr=subprocess.STDOUT, env=env, start_new_session=True)
        except OSError as exc:
            log.close()
            raise SitlError(f"{self.binary}: cannot start: {exc.strerror or exc}") from exc
        sp = SitlProcess(v, proc, wd, log=log)
        self.running.append(sp)
        try:
            sp.boot_s = wait_heartbeat(v.endpoint, v.sysid, self.boot_timeout_s, lambda: proc.poll() is None)
        except SitlError as exc:
            tail = sp.log_tail()
            raise SitlError(f"instance {v.instance} ({v.label or 'sitl'}, pid {proc.pid}): {exc}"
                            + (f"; last lines of {wd / 'sitl.log'}:\n{tail}" if tail else "")) from None
        return sp

    def stop(self) -> None:
        """Stop every started instance by its PID: SIGTERM, then SIGKILL after the timeout."""
        while self.running:
            sp = self.running.pop()
            proc = sp.process
            try:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
                    try:
                        proc.wait(self.stop_timeout_s)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait(self.stop_timeout_s)
            finally:
                if sp.log is not None:
                    sp.log.close()

    # --- what a ground station needs ---------------------------------------------------------
    @property
    def endpoints(self) -> tuple[str, ...]:
        return tuple(v.endpoint for v in self.vehicles)

    def logs(self, vehicle: SitlVehicle) -> list[Path]:
        """The instance's dataflash logs (``logs/*.BIN``), oldest first."""
        return sorted((self.workdir / f"inst{vehicle.instance}" / "logs").glob("*.BIN"))
