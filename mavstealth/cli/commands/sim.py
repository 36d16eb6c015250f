"""``mavstealth sim serve``: simulated vehicles as MAVLink 2 endpoints on loopback UDP."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from rich.console import Console
from rich.table import Table

from mavstealth.model.errors import MavstealthError
from mavstealth.model.mission_item import Autopilot
from mavstealth.cli.commands import COMMANDS
from mavstealth.cli.live_view import add_live_argument, check_live_address, flight_stream, live_sink, open_live
from mavstealth.cli.options import finite_float, int_in

MAX_TELEMETRY_HZ = 50.0  # GLOBAL_POSITION_INT per vehicle; more floods the GCS
MAX_TIME_FACTOR = 1000.0  # sim seconds per wall second: beyond it the sim cannot keep up
_LOOPBACK = ("127.", "::1", "localhost")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help=COMMANDS["sim"],
                       description="Built-in multirotor simulator.")
    simsub = p.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    s = simsub.add_parser(
        "serve", help="serve N simulated vehicles as MAVLink 2 endpoints (UDP, loopback)",
        description="Serve simulated vehicles, one UDP port each (BASE_PORT + index) with its own "
        "system id (SYSID_BASE + index, or the mission's sysid with --missions). A ground station "
        "sends to a vehicle's port; the vehicle answers every address it heard a valid (with a key: "
        "signed) frame from. Stops "
        "cleanly on Ctrl-C or SIGTERM.")
    src = s.add_mutually_exclusive_group()
    src.add_argument("--count", type=int, help="serve COUNT vehicles with empty missions (default 1)")
    src.add_argument("--missions", metavar="DIR",
                     help="serve one vehicle per mission of DIR (or DIR/missions), as written by "
                     "`mavstealth plan`, each preloaded with its mission, sysid and home")
    s.add_argument("--scenario", metavar="FILE",
                   help="scenario TOML: vehicle limits of the flight (its [vehicle] table) and the "
                   "home of vehicles without a mission (its origin)")
    s.add_argument("--base-port", type=int_in(1, 65535), default=14550, help="port of the first vehicle (default 14550)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1); an address other than loopback only "
                   "with --allow-remote")
    s.add_argument("--allow-remote", action="store_true",
                   help="allow --host to be an address other than loopback ('' or 0.0.0.0: every "
                   "interface), which serves the vehicles to the network")
    s.add_argument("--sysid-base", type=int_in(1, 255), default=1, help="system id of the first vehicle (default 1)")
    s.add_argument("--autopilot", choices=[a.value for a in Autopilot], default=None,
                   help="heartbeat/mode flavour (default: the missions' flavour, else ardupilot)")
    s.add_argument("--time-factor", type=float, default=1.0,
                   help=f"sim seconds per wall second, at most {MAX_TIME_FACTOR:g} (default 1)")
    key = s.add_mutually_exclusive_group()
    key.add_argument("--signing-key", metavar="PASS",
                     help="require MAVLink 2 signing with the key SHA-256(PASS)")
    key.add_argument("--signing-key-file", metavar="FILE",
                     help="require signing with the key in FILE (32 raw bytes or 64 hex digits)")
    s.add_argument("--signing-state", metavar="DIR",
                   help="with a key: keep each vehicle's signing streams and clock in DIR/vehicle-SYSID.json "
                   "so that a frame captured before a restart is refused after it (default "
                   "$XDG_STATE_HOME/mavstealth/signing/KEY_ID, ~/.local/state without XDG_STATE_HOME)")
    s.add_argument("--telemetry-hz", type=finite_float(0.0, MAX_TELEMETRY_HZ), default=4.0,
                   help=f"GLOBAL_POSITION_INT rate in Hz, at most {MAX_TELEMETRY_HZ:g} (default 4; 0 = off)")
    s.add_argument("--gcs", metavar="HOST:PORT", help="also push every vehicle's messages to this address "
                   "(for a GCS listening with udpin)")
    s.add_argument("--request-style", choices=["int", "legacy"], default="int",
                   help="request upload items with MISSION_REQUEST_INT (int, default) or the older "
                   "MISSION_REQUEST that ArduPilot sends (legacy)")
    s.add_argument("--emulate-ardupilot", action="store_true",
                   help="behave like a real ArduCopter's mission store: requests with MISSION_REQUEST, "
                   "NO_SPACE for 2 s after boot, item 0 replaced by home (uploads stay atomic)")
    s.add_argument("--home", metavar="LAT,LON,ALT", default=None,
                   help="home of vehicles without a mission, degrees and metres AMSL (default 0,0,0)")
    s.add_argument("--duration", type=finite_float(0.0), default=None,
                   help="stop after this many wall seconds")
    s.add_argument("--log", metavar="FILE.mcap", help="log every MAVLink frame sent or received to this MCAP file")
    add_live_argument(s, "with --missions (a plan directory gives the formation error): ")
    s.set_defaults(func=run_serve)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _parse_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise MavstealthError(f"--gcs {text!r}: must be HOST:PORT with a port in 1..65535")
    return (host or "127.0.0.1", int(port))


def _parse_home(text: str | None) -> tuple[float, float, float]:
    if text is None:
        return (0.0, 0.0, 0.0)
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise MavstealthError(f"--home {text!r}: must be LAT,LON,ALT in degrees and metres") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -1000 <= alt <= 100_000):  # nan fails too
        raise MavstealthError(f"--home {text!r}: latitude must be in [-90, 90], longitude in [-180, 180], "
                              "altitude in [-1000, 100000] m")
    return (lat, lon, alt)


def _check_ports_free(host: str, base_port: int, count: int) -> None:
    """Bind and release every vehicle's UDP port up front, so that a busy port fails before
    anything is written (``--log`` left its file behind)."""
    import socket

    if base_port + count - 1 > 65535:
        raise MavstealthError(f"--base-port {base_port}: {count} vehicles need ports up to "
                              f"{base_port + count - 1}, beyond 65535")
    for port in range(base_port, base_port + count):
        try:
            info = socket.getaddrinfo(host or None, port, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE)[0]
            with socket.socket(info[0], socket.SOCK_DGRAM) as sock:
                sock.bind(info[4])
        except OSError as exc:
            raise MavstealthError(f"--base-port {base_port}: cannot bind udp {host}:{port} "
                                  f"({exc.strerror or exc}), before anything was written") from None


def run_serve(args: argparse.Namespace) -> int:
    from sim.mavlink.serve import FleetOptions
    from mavstealth.mavlink.signing import default_state_dir, key_from_file, key_from_passphrase

    if args.count is not None and args.count < 1:
        raise MavstealthError(f"--count {args.count}: must be >= 1")
    if args.time_factor > MAX_TIME_FACTOR:  # nan, inf and <= 0: FleetOptions
        raise MavstealthError(f"--time-factor {args.time_factor:g}: must be <= {MAX_TIME_FACTOR:g}")
    if not args.allow_remote and not args.host.strip().lower().startswith(_LOOPBACK):
        raise MavstealthError(f"--host {args.host!r}: not a loopback address; binding it serves the "
                              "vehicles to the network: add --allow-remote to mean it")
    scenario = None
    if args.scenario:
        from mavstealth.io.scenario_file import read_scenario

        scenario = read_scenario(args.scenario)
    missions = None
    if args.missions:
        from mavstealth.io.mission_files import read_mission_dir

        missions = list(read_mission_dir(args.missions))
    if args.signing_state is not None and args.signing_key is None and args.signing_key_file is None:
        raise MavstealthError("--signing-state: only with --signing-key or --signing-key-file")
    key = None
    if args.signing_key is not None:
        key = key_from_passphrase(args.signing_key)
    elif args.signing_key_file is not None:
        key = key_from_file(args.signing_key_file)
    try:
        options = FleetOptions(
            count=args.count if args.count is not None else (len(missions) if missions else 1),
            base_port=args.base_port, host=args.host, sysid_base=args.sysid_base,
            autopilot=Autopilot(args.autopilot) if args.autopilot else None,
            time_factor=args.time_factor, signing_key=key, telemetry_hz=args.telemetry_hz,
            signing_state_dir=(args.signing_state or default_state_dir(key)) if key else None,
            gcs_address=_parse_address(args.gcs) if args.gcs else None,
            request_style=args.request_style,
            home=_parse_home(args.home) if args.home or scenario is None else
            (scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m),
            emulate_ardupilot=args.emulate_ardupilot)
    except ValueError as exc:
        if isinstance(exc, MavstealthError):
            raise
        raise MavstealthError(str(exc)) from exc
    _check_ports_free(options.host, options.base_port, len(missions) if missions else options.count)
    if args.live is not None and not missions:
        raise MavstealthError("--live needs --missions DIR (the vehicles of the formation)")
    check_live_address(args.live)
    live = open_live(args.live)
    try:
        return _serve_logged(args, options, missions, key, scenario, live)
    finally:
        if live is not None:
            live.close()


def _serve_logged(args, options, missions, key, scenario, live) -> int:
    """Serve, with the ``--log`` run log and the ``--live`` view (the vehicles' own frames feed both)."""
    stream = None
    if live is not None:
        stream = flight_stream(missions, args.missions, scenario)
        live.advertise(stream.topics())

    def sink(then=None):
        return then if live is None else live_sink(stream, live, vehicle_side=True, then=then)

    if args.log:
        from mavstealth.runlog.messages import mission_messages
        from mavstealth.runlog.writer import RunLog

        with RunLog(args.log) as log:
            log.write_run_metadata(command="sim serve", argv=list(sys.argv))
            log.write_messages(mission_messages(missions or (), log.now_ns()))
            status = _serve(args, options, missions, key, sink(log.frame_sink()), scenario)
            console = Console()
            console.print(f"logged {log.frame_count} MAVLink frames to {args.log}")
            return status
    return _serve(args, options, missions, key, sink(), scenario)


def _serve(args, options, missions, key, frame_sink, scenario) -> int:
    from sim.core.params import VehicleParams
    from sim.mavlink.serve import build_server

    try:
        params = VehicleParams.from_scenario(scenario) if scenario is not None else None
        server = build_server(options, missions, frame_sink=frame_sink, params=params)
    except ValueError as exc:
        raise MavstealthError(str(exc)) from exc
    console = Console()
    table = Table(title=f"{len(server.vehicles)} simulated vehicle(s), time factor {args.time_factor:g}"
                  + (", signing required" if key else ""))
    for col in ("vehicle", "sysid", "endpoint (GCS side)", "autopilot", "items"):
        table.add_column(col)
    for v in server.vehicles:
        cfg = v.config
        table.add_row(cfg.label, str(cfg.system_id), f"udpout:{cfg.host}:{cfg.port}", cfg.autopilot.value,
                      str(len(v.missions.mission)))
    console.print(table)
    console.print("Ctrl-C to stop.")

    previous = {sig: signal.signal(sig, lambda *_: server.stop()) for sig in (signal.SIGINT, signal.SIGTERM)}
    timer = None
    if args.duration is not None:
        timer = threading.Timer(args.duration, server.stop)
        timer.daemon = True
        timer.start()
    try:
        server.run()
    finally:
        if timer is not None:
            timer.cancel()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    uploads = sum(v.missions.uploads_accepted for v in server.vehicles)
    failed = sum(v.missions.uploads_failed for v in server.vehicles)
    rejected = sum(v.stats.frames_rejected for v in server.vehicles)
    console.print(f"stopped after {server.sim_time_s:.1f} s of sim time in {server.wall_time_s:.1f} s "
                  f"(x{server.sim_time_s / max(server.wall_time_s, 1e-9):.1f}): {uploads} upload(s) accepted, "
                  f"{failed} failed, {rejected} frame(s) rejected by signing")
    return 0
