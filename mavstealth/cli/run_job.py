"""The main job: plan, write the missions, fly and check them in the sim, optionally upload;
everything logged to one run log (``mavstealth run``).

:class:`RunJob` wires the stages in one place, each a call into the module that owns it:

1. plan (``mavstealth.planning.planner``): the stealth plan, the baseline plan, the per-cell maps;
   written to ``OUT/plan.json``;
2. missions (``mavstealth.io.mission_files.write_missions_for_plan``): ``OUT/missions/``;
3. sim (``sim.core.checks.run_check``): every mission flown, tolerance, separation and achieved
   stealth checked; ``OUT/check.json``;
4. upload (``mavstealth.mavlink.upload.upload_fleet``), optional: to a fleet file or endpoint pattern,
   or to freshly started sim vehicles on loopback (``sim``); ``OUT/upload.json``.

The log (:class:`mavstealth.runlog.writer.RunLog`) is optional so the benchmark can time the same job
without it; the time spent inside logging calls is measured either way (``log_seconds``). Each
stage hands its typed results to one logging method here (:meth:`RunJob.log_plan` ...), which
builds the messages (:mod:`mavstealth.runlog.messages`) from them and from the figures the log
records but the stage does not return (radar ranges, sectors, per-sample separation), computed
here with the physics and sim modules that own them.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Callable, Iterable, Sequence

import numpy as np

from mavstealth.cli.process_pool import process_map
from mavstealth.io.atomic import atomic_write_text
from mavstealth.io.cellmap_cache import DiskCellMapCache
from mavstealth.io.mission_files import write_missions_for_plan
from mavstealth.io.plan_file import BASELINE_PLAN_FILE_NAME, PLAN_FILE_NAME, write_plan
from mavstealth.mavlink.fleet import Fleet
from mavstealth.mavlink.upload import Backend, UploadOptions, UploadReport, upload_fleet
from mavstealth.missions.build import MissionReport
from mavstealth.model.errors import MavstealthError, PlanningError
from mavstealth.model.mission_item import Autopilot, Mission
from mavstealth.model.plan import Plan, PlannedCell
from mavstealth.model.scenario import Scenario
from mavstealth.physics import detection
from mavstealth.physics import threat as threat_spans
from mavstealth.physics.separation import closest_pairs, min_separation_m
from mavstealth.physics.threat import ThreatMap
from mavstealth.planning import planner
from mavstealth.runlog import messages as msg
from mavstealth.runlog.foxglove import LogLevel
from mavstealth.runlog.messages import Geodetic, LogMessage, PlanFigures, RadarSpan, SimLogRates, UploadResult
from mavstealth.runlog.writer import RunLog
from sim.core.checks import CHUNK_STEPS, CheckReport, run_check
from sim.core.disturbance import DisturbanceConfig
from sim.core.params import VehicleParams
from sim.core.runner import RunResult
from sim.mavlink.endpoint import MavlinkVehicle, VehicleConfig
from sim.mavlink.param_server import vehicle_parameters
from sim.mavlink.serve import SimServer

SIM_UPLOAD = "sim"  # --upload sim: start fresh sim vehicles and upload to them


@dataclass(frozen=True)
class RunOptions:
    """What ``mavstealth run`` does besides planning.

    Parameters
    ----------
    out_dir : Path
    upload : str or None
        ``None``: no upload; ``"sim"``: fresh sim vehicles on loopback from ``sim_base_port``;
        a path to a fleet TOML file; or an endpoint pattern such as ``udpout:HOST:{14550+i}``.
    seed : int or None
        Seed of the ant colony (default: the scenario's ``planner.seed``) and of the sim
        disturbances.
    autopilot : Autopilot
    sim : bool
        Fly and check the missions in the built-in sim.
    sim_rate_hz : float
    disturbance : sim.core.disturbance.DisturbanceConfig or None
        Wind and positioning-sensor error of the sim (``mavstealth check``'s options); None: off.
    sim_base_port : int
        First UDP port of the vehicles started by ``--upload sim``.
    backend : str
        Upload backend (``pymavlink`` or ``mavsdk``).
    log_rates : SimLogRates
    """

    out_dir: Path
    upload: str | None = None
    seed: int | None = None
    autopilot: Autopilot = Autopilot.ARDUPILOT
    sim: bool = True
    allow_precision_m: float | None = None  # the missions' explicit precision override (--allow-precision-m)
    max_items: int | None = None  # most mission items per UAV (--max-items; None: the build's default)
    sim_rate_hz: float = 50.0
    disturbance: DisturbanceConfig | None = None  # None: off
    sim_base_port: int = 14550
    backend: str = "pymavlink"
    start: bool = False  # after the upload: arm and start every vehicle together
    record_s: float = 0.0  # with start: the vehicles' telemetry into the log for this long (or until landed)
    record_hz: float = 10.0
    live: str | None = None  # with record_s: serve the flight over the Foxglove WebSocket protocol here (HOST:PORT)
    upload_timeout_s: float = 120.0
    log_rates: SimLogRates = SimLogRates()


@dataclass
class StageTimes:
    plan_s: float = 0.0
    missions_s: float = 0.0
    sim_s: float = 0.0
    upload_s: float = 0.0
    log_s: float = 0.0  # inside run-log calls (already part of the stage times)


@dataclass
class RunOutcome:
    """What the closing summary and the exit status come from."""

    plan: Plan | None = None
    baseline: Plan | None = None
    planning: planner.PlanOutcome | None = None  # the planner's full result
    mission_report: MissionReport | None = None
    check: CheckReport | None = None
    upload: UploadReport | None = None
    times: StageTimes = field(default_factory=StageTimes)
    files: dict[str, str] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        """0 all passed; 1 a check or an upload failed."""
        if self.check is not None and int(self.check.status) != 0:
            return 1
        if self.upload is not None and not self.upload.ok:
            return 1
        return 0


class RunJob:
    """Runs the stages of the main job; ``progress`` is a :class:`Progress` display or None."""

    def __init__(self, scenario: Scenario, options: RunOptions, log: RunLog | None = None,
                 progress: "Progress | None" = None):
        self.scenario = scenario
        self.options = options
        self._log = log
        self.progress = progress or Progress()
        self.outcome = RunOutcome()
        self._geo = Geodetic.of(scenario)

    # ---- logging through a stopwatch ---------------------------------------------------------

    def _record(self, build: Callable[[int], Iterable[LogMessage]]) -> None:
        """Write the messages ``build(now_ns)`` returns, timed in ``times.log_s``; no log: nothing."""
        if self._log is None:
            return
        t0 = time.perf_counter()
        try:
            self._log.write_messages(build(self._log.now_ns()))
        finally:
            self.outcome.times.log_s += time.perf_counter() - t0

    def say(self, level: LogLevel, text: str) -> None:
        self._record(lambda now: [msg.log_line(level, text, now)])

    def log_plan(self, plan: Plan, baseline: Plan | None, result: planner.PlanOutcome | Plan) -> None:
        """The plan, its alternative, the planner's detection maps and the figures of :func:`plan_figures`."""
        def build(now: int) -> list[LogMessage]:
            maps, threat = _maps_of(result)
            return msg.plan_messages(plan, self.scenario, plan_figures(plan, self.scenario, threat), self._geo, now,
                                     alternatives=[baseline] if baseline is not None else [], detection_maps=maps)

        self._record(build)

    def log_missions(self, missions: Sequence[Mission]) -> None:
        self._record(lambda now: msg.mission_messages(missions, now))

    def log_sim(self, report: CheckReport, result: RunResult, epoch_ns: int, *, track: bool = True) -> None:
        """The violations, planned against achieved per cell, and the sim's verdict; with ``track``,
        first the flown track from the recorded positions (the main job streams it instead, with
        :class:`SimLogObserver`, as the sim runs)."""
        def build(now: int) -> list[LogMessage]:
            out = []
            if track:
                t_s, positions, err, cell = _track(report, result)
                sep, i, j = closest_pairs(positions)
                out += msg.sim_track_messages(
                    t_s, positions, tolerance_m=report.tolerance_m, required_separation_m=report.required_separation_m,
                    min_separation_m=sep, separation_pair=np.stack([i, j], axis=-1), epoch_ns=epoch_ns, geo=self._geo,
                    formation_error_m=err, cell=cell, rates=self.options.log_rates,
                    geodetic=result.extra["formation"].enu_to_geodetic)
            out += msg.violation_messages(report.violations, epoch_ns=epoch_ns)
            out += msg.cell_check_messages(report.cells, tolerance_m=report.tolerance_m, epoch_ns=epoch_ns)
            return out

        self._record(build)
        self._record(lambda now: [msg.sim_summary_message(msg.check_summary(report), now)])

    def log_upload(self, report: UploadReport, target: str) -> None:
        """Per-vehicle upload results and the summary (with every MAVLink frame of the upload counted)."""
        def build(now: int) -> list[LogMessage]:
            frames = self._log.write_queued_frames()
            results = [UploadResult(r.vehicle, r.connection, r.sysid, r.items, r.retries or 0, r.seconds,
                                    bool(r.verified), r.ok, r.error or "") for r in report.results]
            return msg.upload_messages(results, target=target, backend=self.options.backend, seconds=report.seconds,
                                       frames=frames, time_ns=self._log.now_ns())  # the time after the frames

        self._record(build)

    # ---- the stages ----------------------------------------------------------------------------

    def execute(self) -> RunOutcome:
        self.stage_plan()
        self.stage_missions()
        if self.options.sim:
            self.stage_sim()
        if self.options.upload:
            self.stage_upload()
        return self.outcome

    def stage_plan(self) -> None:
        out = self.outcome
        t0 = time.perf_counter()
        self.say(LogLevel.INFO, f"plan: {self.scenario.name}")
        tasks: dict[str, int] = {}

        def on_progress(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                for t in tasks.values():
                    self.progress.done(t)
                tasks[stage] = self.progress.add(f"plan: {stage}", total=total)
            self.progress.update(tasks[stage], done, total)

        with process_map() as parallel_map:
            result = planner.plan_scenario(self.scenario, seed=self.options.seed, progress=on_progress,
                                           cache=DiskCellMapCache(), parallel_map=parallel_map)
        for t in tasks.values():
            self.progress.done(t)
        plan, baseline = _plans_of(result)
        out.planning, out.plan, out.baseline = result, plan, baseline
        out.files["plan"] = str(write_plan(self.options.out_dir / PLAN_FILE_NAME, plan))
        if baseline is not None:
            out.files["baseline plan"] = str(write_plan(self.options.out_dir / BASELINE_PLAN_FILE_NAME, baseline))
        out.times.plan_s = time.perf_counter() - t0  # the plan is logged with the missions, as flown
        self.say(LogLevel.INFO, f"plan: {len(plan.cells)} cells in {out.times.plan_s:.1f} s")

    def stage_missions(self) -> None:
        out = self.outcome
        t0 = time.perf_counter()
        task = self.progress.add("missions (one per UAV, synchronized, collision-checked)", total=None)
        try:
            report = write_missions_for_plan(self.options.out_dir, out.plan, self.scenario,
                                             autopilot=self.options.autopilot,
                                             allow_precision_m=self.options.allow_precision_m,
                                             **({} if self.options.max_items is None
                                                else {"max_items": self.options.max_items}))
            if report.plan is not None:  # the formations as flown (missions.schedule): what the sim checks
                out.plan = report.plan
        finally:  # the plan as flown, or the planner's when no missions could be built
            self.log_plan(out.plan, out.baseline, out.planning)
        self.progress.done(task)
        out.mission_report = report
        out.files["missions"] = str(self.options.out_dir / "missions")
        self.log_missions(report.missions)
        self.say(LogLevel.INFO, (
            f"missions: {len(report.missions)} UAVs, {min(report.item_counts)}-{max(report.item_counts)} items, "
            f"leg spread {report.max_leg_spread_s * 1e3:.2f} ms, min separation "
            f"{report.min_separation_decoded_m:.2f} m, encoding error {report.encoding_error_rel_m * 1e3:.1f} mm "
            f"(tolerance {report.tolerance_m * 1e3:.1f} mm)"))
        if report.margins is not None:
            self.say(LogLevel.INFO, f"skew/lag margins (worst): {report.margins.worst_text()}")
        out.times.missions_s = time.perf_counter() - t0

    def stage_sim(self) -> None:
        out = self.outcome
        o = self.options
        t0 = time.perf_counter()
        disturbance = o.disturbance
        missions = out.mission_report.missions
        planned_end = max(max(m.metadata.get("arrival_s", [0.0]) or [0.0]) for m in missions) or None
        task = self.progress.add("sim (fly every mission, check tolerance and separation)",
                                 total=planned_end)
        epoch_ns = time.time_ns()
        streams: list[SimLogObserver] = []

        def observe(formation, recorder):  # the track goes into the log as the sim runs
            streams.append(SimLogObserver(self, formation, recorder.every, epoch_ns))
            return streams

        report, result = run_check(out.plan, self.scenario, missions, disturbance=disturbance,
                                   seed=0 if o.seed is None else o.seed,  # check's default: reproducible
                                   rate_hz=o.sim_rate_hz, progress=lambda t_s: self.progress.update(task, t_s, None),
                                   observe=observe if self._log is not None else None)
        for stream in streams:
            stream.finish()
        self.progress.done(task)
        out.check = report
        check_path = o.out_dir / "check.json"
        atomic_write_text(check_path, json.dumps(report.to_dict(), indent=1, allow_nan=False) + "\n")
        out.files["check"] = str(check_path)
        out.times.sim_s = time.perf_counter() - t0
        self.log_sim(report, result, epoch_ns, track=not streams)
        self.say(LogLevel.INFO if report.status == 0 else LogLevel.WARNING,
                 f"sim: {'passed' if report.status == 0 else 'FAILED'}: max formation error "
                 f"{report.max_error_m * 1e3:.2f} mm (tolerance {report.tolerance_m * 1e3:.1f} mm), min separation "
                 f"{report.min_separation_m:.2f} m, {len(report.violations)} violations, "
                 f"{report.t_end_s:.0f} s flown in {report.wall_s:.1f} s")

    def _flight_channels(self, missions):
        """The recorded flight's ``/flown/*`` channels into the run log as its frames arrive
        (``runlog.flown_track``), and to the ``--live`` server, which is returned (or None)."""
        from mavstealth.runlog.flown_track import stream_for_missions

        stream = stream_for_missions(missions, self.scenario, self.outcome.plan)
        live = None
        if self.options.live is not None:
            from mavstealth.runlog.live import LiveServer, parse_live_address

            live = LiveServer(*parse_live_address(self.options.live))
            live.advertise(stream.topics())
            self.say(LogLevel.INFO, f"live: {live.url} (Foxglove: Open connection -> Foxglove WebSocket)")
            print(f"live: {live.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)

        def observe(rec):
            messages = stream.on_frame(rec)
            if live is not None and messages:
                live.publish(messages)
            return messages

        if self._log is not None:
            self._log.add_frame_observer(observe)
        return live

    def stage_upload(self) -> None:
        out = self.outcome
        o = self.options
        t0 = time.perf_counter()
        missions = out.mission_report.missions
        server = None
        fleet, target = upload_fleet_of(o.upload, missions, o.sim_base_port)
        if o.upload == SIM_UPLOAD:
            server = start_sim_vehicles(missions, o.sim_base_port, VehicleParams.from_scenario(self.scenario))
        sink = self._log.frame_sink() if self._log is not None else None
        live = self._flight_channels(missions) if o.record_s > 0 else None
        options = UploadOptions(backend=Backend(o.backend), frame_sink=sink, start=o.start, record_s=o.record_s,
                                record_hz=o.record_hz)
        task = self.progress.add(f"upload to {target}", total=len(missions))
        finished: set[str] = set()

        def on_progress(vehicle, phase, done, total):
            if getattr(phase, "value", str(phase)) in ("done", "failed", "verified"):
                finished.add(vehicle)
                self.progress.update(task, len(finished), len(missions))

        try:
            report = upload_fleet(missions, fleet, options, progress=on_progress)
        finally:
            if server is not None:
                server.stop()
            if live is not None:
                live.close()
                server.join()
        self.progress.done(task)
        out.upload = report
        path = o.out_dir / "upload.json"
        atomic_write_text(path, json.dumps(report.to_dict(), indent=1, default=str) + "\n")
        out.files["upload"] = str(path)
        self.log_upload(report, target)
        out.times.upload_s = time.perf_counter() - t0
        ok = sum(r.ok for r in report.results)
        self.say(LogLevel.INFO if report.ok else LogLevel.ERROR,
                 f"upload: {ok}/{len(report.results)} vehicles uploaded and verified in {report.seconds:.2f} s")


def upload_fleet_of(upload: str, missions, sim_base_port: int):
    """The ``(Fleet, target label)`` of ``--upload``: ``sim``, a fleet file or an endpoint pattern.

    Only validates and resolves (no socket is opened); ``missions`` may be stand-ins with
    ``uav``, ``sysid`` and ``name`` (see :func:`check_upload_target`).
    """
    if upload == SIM_UPLOAD:
        _check_sim_ports(sim_base_port, len(missions))
        pattern = f"udpout:127.0.0.1:{{{sim_base_port}+i}}"
        return Fleet.from_pattern(pattern, missions), f"sim ({pattern})"
    if Path(upload).is_file():
        return Fleet.from_file(upload, missions), upload
    return Fleet.from_pattern(upload, missions, option="--upload"), upload


def check_upload_target(upload: str, uav_count: int, sim_base_port: int) -> None:
    """Validate ``--upload`` before any work, against stand-ins of the missions the run will
    write (names ``uav-NN``, sysids ``1 + i``, as ``missions.build_missions`` numbers them)."""
    stand_ins = [SimpleNamespace(uav=i, sysid=1 + i, name=f"uav-{i + 1:02d}") for i in range(uav_count)]
    upload_fleet_of(upload, stand_ins, sim_base_port)


def _check_sim_ports(base_port: int, count: int) -> None:
    if base_port < 1 or base_port + count - 1 > 65535:
        raise MavstealthError(f"--sim-base-port {base_port}: ports {base_port}..{base_port + count - 1} "
                              f"must lie in 1..65535")


def start_sim_vehicles(missions, base_port: int, params: VehicleParams | None = None):
    """Fresh sim vehicles (empty missions) on ``127.0.0.1:base_port + i``, one per mission, running;
    their flight parameters (PARAM_REQUEST_READ) are those of ``params`` (the scenario's vehicle),
    their fence and failsafe parameters the missions' (``safety_params``), as ``sitl serve`` boots
    its instances for the missions."""
    from mavstealth.missions.autopilot_params import safety_params

    _check_sim_ports(base_port, len(missions))
    params = params if params is not None else VehicleParams()
    safety = {p.name: p.value for p in safety_params(missions)}
    vehicles = [MavlinkVehicle(VehicleConfig(system_id=m.sysid, port=base_port + i, component_id=m.compid,
                                             autopilot=m.autopilot, home_lat_deg=m.home_lat_deg,
                                             home_lon_deg=m.home_lon_deg, home_alt_m=m.home_alt_m, name=m.name,
                                             parameters={**vehicle_parameters(params, m.sysid), **safety}))
                for i, m in enumerate(missions)]
    try:
        return SimServer(vehicles).start()
    except OSError as exc:
        raise MavstealthError(f"--sim-base-port {base_port}: cannot bind the sim vehicles' ports "
                              f"{base_port}..{base_port + len(missions) - 1}: {exc.strerror or exc}") from exc


# --------------------------------------------------------------------------------------------
# Adapters between the owners' result types and the run log's.


def _plans_of(result: planner.PlanOutcome | Plan) -> tuple[Plan, Plan | None]:
    """(the plan to fly, the baseline plan) from the planner's ``PlanOutcome``."""
    if isinstance(result, Plan):
        return result, None
    plan, baseline = getattr(result, "stealth", None), getattr(result, "baseline", None)
    if not isinstance(plan, Plan):
        raise PlanningError(f"the planner returned {type(result).__name__} without a stealth plan")
    return plan, baseline if isinstance(baseline, Plan) else None


def _maps_of(result: planner.PlanOutcome | Plan) -> tuple[dict[str, np.ndarray], ThreatMap | None]:
    """Per-cell combined Pd maps by mode (node order) and the threat map of the planner."""
    cell_map = getattr(result, "cell_map", None)
    maps: dict[str, np.ndarray] = {}
    if cell_map is not None:
        for mode, which in (("stealth", "ideal"), ("stealth_expected", "expected"), ("baseline", "baseline")):
            maps[mode] = np.asarray(cell_map.combined(which), dtype=float)
    return maps, getattr(result, "threat", None)


def plan_figures(plan: Plan, scenario: Scenario, threat: ThreatMap | None = None) -> PlanFigures:
    """What the log records about ``plan`` besides the plan: radar ranges, sectors, formation separations.

    ``threat``: the planner's spans of every grid cell (node order,
    :class:`mavstealth.physics.threat.ThreatMap`); computed for the path cells when absent.
    """
    baseline_rcs_m2 = scenario.swarm.uav_count * scenario.swarm.uav_rcs_m2
    r50: list[float | None] = []
    for r in scenario.radars:
        try:
            r50.append(float(detection.range_for_pd(r, scenario.swarm.wavelength_m, baseline_rcs_m2, 0.5,
                                                    scenario.detection.model, scenario.detection.albersheim_low_snr)))
        except ValueError:
            r50.append(None)
    seps = tuple(float(min_separation_m(c.offsets_m)) if len(c.offsets_m) > 1 else 0.0 for c in plan.cells)
    return PlanFigures(radar_range_pd50_m=tuple(r50), sectors=_sectors(list(plan.cells), scenario, threat),
                       min_separation_m=seps)


_SPAN_FIELDS = ("az_min_rad", "az_max_rad", "el_min_rad", "el_max_rad", "range_min_m", "range_max_m", "visible")


def _sectors(cells: Sequence[PlannedCell], scenario: Scenario,
             threat: ThreatMap | None) -> tuple[tuple[RadarSpan, ...], ...]:
    """Per path cell, the spans of the radars it was synthesized against (or every visible one)."""
    c = float(scenario.region.cell_size_km)
    nx = int(math.ceil(scenario.region.width_km / c - 1e-9))
    ix = np.array([cell.ix for cell in cells], dtype=float)
    iy = np.array([cell.iy for cell in cells], dtype=float)
    if threat is not None:
        nodes = (iy * nx + ix).astype(int)
        pick = {name: np.asarray(getattr(threat, name))[nodes] for name in _SPAN_FIELDS}
    else:
        tm = threat_spans.scenario_spans(scenario, ix * c, np.minimum((ix + 1) * c, scenario.region.width_km),
                                         iy * c, np.minimum((iy + 1) * c, scenario.region.height_km))
        pick = {name: getattr(tm, name) for name in _SPAN_FIELDS}
    out = []
    for k, cell in enumerate(cells):
        radar_ids = list(cell.radars) if len(cell.radars) else np.flatnonzero(pick["visible"][k]).tolist()
        out.append(tuple(RadarSpan(
            radar=int(r),
            az_min_deg=math.degrees(pick["az_min_rad"][k, r]), az_max_deg=math.degrees(pick["az_max_rad"][k, r]),
            el_min_deg=math.degrees(pick["el_min_rad"][k, r]), el_max_deg=math.degrees(pick["el_max_rad"][k, r]),
            range_min_m=float(pick["range_min_m"][k, r]), range_max_m=float(pick["range_max_m"][k, r]),
        ) for r in radar_ids))
    return tuple(out)


def _track(report: CheckReport, result: RunResult) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Recorded ``(t_s (T,), positions (T, N, 3), formation error (T, N), held cell (T,))``; the
    error is NaN and the cell -1 outside the held windows."""
    rec = result.recorder
    t = np.asarray(rec.t_s, dtype=float)
    p = np.asarray(rec.positions_m, dtype=float)  # (3, N, M)
    monitor = result.extra["formation"]
    err = np.full((t.size, p.shape[1]), np.nan)
    cell = np.full(t.size, -1, dtype=np.int64)
    for c, cc in enumerate(report.cells):
        if cc.t_open_s is None or cc.t_close_s is None:
            continue
        sel = np.nonzero((t >= cc.t_open_s) & (t < cc.t_close_s))[0]
        if sel.size == 0:
            continue
        e = monitor.errors(c, p[..., sel])
        err[sel] = np.sqrt((e * e).sum(axis=0)).T
        cell[sel] = c
    positions = np.transpose(p, (2, 1, 0))  # (M, N, 3)
    return t, positions, err, cell


class SimLogObserver:
    """Writes the sim's track into the run log as the sim runs (a ``BlockObserver`` of
    :func:`sim.core.checks.run_check`), so a killed run keeps the flight up to its last flush.

    It keeps the samples the flight's ``Recorder`` keeps (every ``record_every``-th step), gives
    each the formation error of the held window it lies in, as :func:`_track` does from the
    recorded flight (the same windows, from the flight's ``FormationMonitor``, and the same chunks
    of samples for the local frame), and feeds them to a :class:`~mavstealth.runlog.messages.SimTrackStream`:
    the log holds the messages :meth:`RunJob.log_sim` builds from the whole flight. A sample waits
    until its error is settled: at most until its chunk is full (``CHUNK_STEPS`` samples, 32 s of
    flight at 2 Hz). A window the flight never closes (a run that did not finish) keeps the errors
    already written, where the whole-flight track has none.
    """

    def __init__(self, job: "RunJob", formation, record_every: int, epoch_ns: int):
        scenario = job.scenario
        self._job = job
        self._formation = formation
        self._every = int(record_every)
        self._stream = msg.SimTrackStream(
            tolerance_m=scenario.swarm.tolerance_m, required_separation_m=scenario.swarm.min_separation_m,
            epoch_ns=epoch_ns, geo=job._geo, rates=job.options.log_rates, geodetic=formation.enu_to_geodetic)
        n_cells = formation.n_cells
        self._n = 0  # samples kept
        self._t = np.zeros(0)
        self._p = np.zeros((3, formation.n, 0))  # (3, N, capacity), as the Recorder's positions
        self._err = np.zeros((0, formation.n))
        self._cell = np.zeros(0, dtype=np.int64)
        self._first = np.full(n_cells, -1)  # first sample of each cell's held window
        self._done = np.full(n_cells, -1)  # samples up to here have their error in that cell
        self._settled = np.zeros(n_cells, dtype=bool)  # closed windows whose samples all have it
        self._written = 0  # samples handed to the stream

    def on_block(self, k_first: int, t_s: np.ndarray, p: np.ndarray, events) -> None:
        sel = ((k_first + np.arange(len(t_s))) % self._every) == 0  # the Recorder's samples
        if not sel.any():
            return
        self._keep(t_s[sel], p[..., sel])
        self._write(self._settle(final=False))

    def finish(self) -> None:
        """After the flight (its monitors finished): the remaining samples and the last one."""
        self._write(self._settle(final=True))
        self._job._record(lambda now: self._stream.finish())

    def _keep(self, t: np.ndarray, p: np.ndarray) -> None:
        n, m = self._n, len(t)
        if n + m > self._t.size:
            cap = max(2 * self._t.size, n + m, 256)
            self._t = np.concatenate([self._t[:n], np.zeros(cap - n)])
            self._p = np.concatenate([self._p[..., :n], np.zeros(self._p.shape[:2] + (cap - n,))], axis=-1)
            self._err = np.concatenate([self._err[:n], np.full((cap - n, self._err.shape[1]), np.nan)])
            self._cell = np.concatenate([self._cell[:n], np.full(cap - n, -1, dtype=np.int64)])
        self._t[n:n + m] = t
        self._p[..., n:n + m] = p
        self._n = n + m

    def _settle(self, final: bool) -> int:
        """Give the kept samples their formation error where it is settled; returns how many
        samples (from the first) are settled in every cell."""
        t = self._t[:self._n]
        ready = self._n
        for c in np.flatnonzero(~self._settled).tolist():
            t_open, t_close = self._formation.window(c)
            if math.isnan(t_open) or t_close <= t_open:
                continue  # not open yet (opens after every kept sample), or empty
            closed = math.isfinite(t_close)
            if final and not closed:
                continue  # never closed: no error logged (as _track)
            first = int(np.searchsorted(t, t_open, side="left"))
            end = int(np.searchsorted(t, t_close, side="left")) if closed else self._n
            if end <= first:
                continue
            if self._first[c] < 0:
                self._first[c] = self._done[c] = first
            # _track's chunks of CHUNK_STEPS samples from the window's first (a chunk's local frame is
            # taken at its middle sample); a chunk is settled when full or when the window closed,
            # computed on the same samples as _track computes it (so to the last bit)
            last_start = first + ((end - 1 - first) // CHUNK_STEPS) * CHUNK_STEPS
            settled = end if closed or end - last_start == CHUNK_STEPS else last_start
            if not closed:
                ready = min(ready, settled)
            done = int(self._done[c])
            self._settled[c] = closed and settled == end  # nothing more to do for this cell
            if done >= settled:
                continue
            for a in range(first + ((done - first) // CHUNK_STEPS) * CHUNK_STEPS, settled, CHUNK_STEPS):
                b = min(a + CHUNK_STEPS, end)
                # (indexed as _track indexes the recorded positions: the same memory layout, so the
                # same summation order)
                e = self._formation.errors(c, self._p[..., np.arange(a, b)])
                norm = np.sqrt((e * e).sum(axis=0)).T  # (b - a, N)
                lo = max(a, done)
                take = self._cell[lo:b] <= c  # several windows: the last cell's error (as _track)
                rows = np.arange(lo, b)[take]
                self._err[rows] = norm[rows - a]
                self._cell[rows] = c
            self._done[c] = max(done, settled)
        return self._n if final else ready

    def _write(self, ready: int) -> None:
        a = self._written
        if ready <= a:
            return
        self._written = ready
        t = self._t[a:ready].copy()
        positions = np.transpose(np.ascontiguousarray(self._p[..., a:ready]), (2, 1, 0))  # (T, N, 3), as _track
        err, cell = self._err[a:ready].copy(), self._cell[a:ready].copy()

        def build(now: int) -> list[LogMessage]:
            sep, i, j = closest_pairs(positions)
            return self._stream.add(t, positions, sep, np.stack([i, j], axis=-1), err, cell)

        self._job._record(build)


# --------------------------------------------------------------------------------------------
# Progress display.


class Progress:
    """Stage progress; the base class shows nothing (tests, benchmark); see :class:`RichProgress`."""

    def add(self, description: str, total: float | None) -> int:
        return 0

    def update(self, task: int, completed: float, total: float | None) -> None:
        return None

    def done(self, task: int) -> None:
        return None


class RichProgress(Progress):
    """A rich progress bar per stage (on stderr)."""

    def __init__(self, console):
        from rich.progress import BarColumn, Progress as _RichProgress, TaskProgressColumn, TextColumn, TimeElapsedColumn

        self._p = _RichProgress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                                TimeElapsedColumn(), console=console, transient=False)

    def __enter__(self) -> "RichProgress":
        self._p.start()
        return self

    def __exit__(self, *exc) -> None:
        self._p.stop()

    def add(self, description: str, total: float | None) -> int:
        return self._p.add_task(description, total=total)

    def update(self, task: int, completed: float, total: float | None) -> None:
        if total is not None:
            self._p.update(task, completed=completed, total=total)
        else:
            task_obj = self._p.tasks[task] if task < len(self._p.tasks) else None
            if task_obj is not None and task_obj.total is not None:
                completed = min(completed, task_obj.total)
            self._p.update(task, completed=completed)

    def done(self, task: int) -> None:
        t = self._p.tasks[task]
        total = t.total if t.total is not None else 1.0
        self._p.update(task, completed=total, total=total)
