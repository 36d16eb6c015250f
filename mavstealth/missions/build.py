"""One synchronized, collision-checked MAVLink mission per UAV from a plan.

Timeline (the same for every UAV; docs/missions.md has the full description):

1. ``NAV_TAKEOFF`` from the UAV's launch pad (a square grid 2 x the minimum separation apart)
   to ``vehicle.takeoff_altitude_m``, then ``NAV_WAYPOINT`` over the pad with a hold of
   ``takeoff_hold_s``: the *synchronized start* ``t = 0`` is the end of that hold (all
   vehicles are started together by the uploader; with ``start_utc`` a ``NAV_DELAY`` to that
   UTC time follows the hold and ``t = 0`` is that time);
2. in the pad grid: climb to the swarm altitude (moving forward at pre-roll speed), hover
   ``staging_hold_s``, pre-roll at a quarter of cruise speed, run-up at cruise speed; then the
   formation change into cell 0's formation, at cruise, and a settle leg;
3. per cell: the held segment (entry -> exit, one straight leg at cruise speed), then the
   transition: straight on, the formation change (one leg, or three for an intermediate
   formation) and a settle leg in the new formation; the reference turns only at the next
   entry, where every UAV flies the same formation;
4. after the last cell: the change into the landing grid at cruise, slowing down to a hover
   over the landing pads at the swarm altitude, ``NAV_LAND`` (or ``NAV_RETURN_TO_LAUNCH``).

Which formation each cell flies is chosen first (:mod:`mavstealth.missions.schedule`, the
default for a stealth plan): the planner's, or the path's continuation where the changes between
the planner's formations would be seen; ``MissionReport.plan`` is the plan as flown.

Each phase either keeps one formation (every UAV gets the same command, so speed changes and
turns are flown identically by identical vehicles) or changes the formation at constant
cruise velocity slowly enough for the tracking to stay linear (``trajectory``), which is what
the exact separation check assumes (``separation``).

Every leg after ``t = 0`` is preceded by ``MAV_CMD_DO_CHANGE_SPEED`` (ground speed) chosen
so that the leg takes the same time ``T`` for every UAV: ``speed = horizontal distance / T``,
with the distance measured between the *decoded* (int32 deg*1e7, float32 altitude) positions,
the speed rounded to float32 as the wire carries it and aimed at the planned arrival time (so
rounding never accumulates).

The precision budget compares the worst round-trip error of the waypoints, relative to the
swarm (the common shift, which does not change the array factor, removed), plus the tracking
error the flight is expected to add in the held segments (the linear response of the position
loop to every UAV's own velocity steps, :func:`tracking_residual_m`), with the positioning
tolerance; a budget that does not fit is refused unless the caller lowers the requirement with
``allow_precision_m``.
"""

from __future__ import annotations

import datetime as dt
import enum
import math
import time
import dataclasses
from dataclasses import dataclass, replace

import numpy as np

from mavstealth.model.errors import MissionError
from mavstealth.physics.geodesy import (
    decode_deg_e7,
    encode_deg_e7,
    encoding_error_bound_m,
    local_delta_enu,
    local_enu_to_geodetic,
    quantize_altitude_cm_m,
    quantize_altitude_m,
    reference_to_geodetic,
)
from mavstealth.model.mission_item import Autopilot, HeldSegment, MavCmd, MavFrame, Mission, MissionItem
from mavstealth.model.plan import PdKind, Plan, PlanMode
from mavstealth.model.scenario import Scenario
from mavstealth.missions.autopilot_params import failsafe_table
from mavstealth.missions.endurance import Endurance, autopilot_late_s, fleet_endurance, flight_time_s
from mavstealth.missions.fence import DEFAULT_BUFFER_M, fence_for_missions
from mavstealth.missions.exposure import (ChangeExposure, Leg, balanced_configurations, change_exposure, estimate_peak,
                                          estimate_track, lifted_configurations)
from mavstealth.missions.schedule import ITERATIONS as SCHEDULE_ITERATIONS
from mavstealth.missions.schedule import Schedule, encoded_held_pd, plan_kind, schedule_formations
from mavstealth.missions.separation import (
    SEPARATION_SLACK_M,
    Resolution,
    Transition,
    closest_approach,
    pair_approaches,
    plan_transition,
)
from mavstealth.missions.trajectory import held_chords_m, leg_time_s, pad_grid_m, transition_time_s, unit

SPEED_TYPE_GROUND = 1  # MAV_CMD_DO_CHANGE_SPEED param1
MIN_LEG_S = 1.0  # shortest climb/descent leg, seconds
GENTLE_FRACTION = 0.2  # the last fifth of every formation change ...
GENTLE_SLOWDOWN = 4.0  # ... is flown this many times slower (less overshoot at its end)
PREROLL_FRACTION = 0.25  # pre-roll after the staging hover and before landing, at this x cruise
RTL_MAX_EXPANSION = 20.0  # the descent before RTL may spread the swarm out this much
MIN_GROUND_SPEED_M_S = 0.05  # below this a commanded ground speed is meaningless


class FinalAction(enum.Enum):
    """What ends every mission."""

    LAND = "land"  # NAV_LAND on the landing pad (default; descent checked for separation)
    RTL = "rtl"  # NAV_RETURN_TO_LAUNCH: flown by the autopilot, not synchronized by us


class ChangePath(enum.Enum):
    """How the UAVs move in a formation change (``missions.exposure``)."""

    LINEAR = "linear"  # all at once, straight synchronized moves (separation module)
    BALANCED = "balanced"  # where the linear change, laid out as flown, would be seen more than the held
    # cells (the plan's Pd kind): a few UAVs at a time, ordered to keep the array factor toward the radars
    # small (exposure.balanced_configurations)


class StopKind(enum.Enum):
    PAD = "pad"  # hover over the launch pad (t = 0 at the end of its hold)
    STAGING = "staging"  # over the pads at the swarm altitude after the climb, held
    ENTRY = "entry"  # entry of a held segment
    EXIT = "exit"  # exit of a held segment
    INTERMEDIATE = "intermediate"  # inside a transition (intermediate formation) or climb/descent
    MOVED = "moved"  # a transition's formation change done: settling before the next entry
    PREROLL = "preroll"  # in the pad grid, accelerating to cruise before forming cell 0
    FINISH = "finish"  # landing grid formed past the last cell's centre, at cruise
    LANDING = "landing"  # hover over the landing pads at the swarm altitude, then NAV_LAND


@dataclass(frozen=True)
class TransitionInfo:
    """How one formation change was flown (for the report)."""

    label: str
    resolution: Resolution
    expansion: float
    largest_move_m: float
    duration_s: float
    length_m: float
    closest_m: float


@dataclass(frozen=True)
class MissionReport:
    """Missions of all UAVs plus the figures the CLI prints.

    ``leg_times_s`` are the planned leg durations (same for all UAVs), ``leg_spread_s`` per leg
    the largest minus the smallest realized duration over UAVs (decoded distance / float32
    speed). Separations are the closest approach over the whole flight after the take-off
    hover, planned (exact geometry) and decoded (int32 positions). Precision: the worst
    round-trip error of any waypoint, absolute and relative to the swarm, its bound at this
    latitude (with ArduPilot's whole-centimetre altitudes), the altitude part alone, and the
    tolerance it was checked against.
    """

    missions: tuple[Mission, ...]
    item_counts: tuple[int, ...]
    leg_times_s: tuple[float, ...]
    leg_spread_s: tuple[float, ...]
    min_separation_planned_m: float
    min_separation_decoded_m: float
    closest_text: str
    encoding_error_abs_m: float
    encoding_error_rel_m: float
    encoding_bound_m: float
    tolerance_m: float
    tolerance_source: str
    transitions: tuple[TransitionInfo, ...]
    duration_s: float
    generation_s: float
    pad_spacing_m: float
    formation_min_separation_m: float = float("inf")  # closest slot pair of any held formation
    required_separation_m: float = 0.0  # swarm.min_separation_m
    altitude_error_m: float = 0.0  # worst altitude the autopilot keeps minus the planned one (ArduPilot: whole cm)
    tracking_error_m: float = 0.0  # expected tracking error in the held segments (linear loop, precision budget)
    changes: tuple[ChangeExposure, ...] = ()  # forming, every cell change, landing (missions.exposure)
    change_path: str = "linear"  # ChangePath of the changes
    change_steps: int = 0  # steps of a balanced change, after fitting max_items
    plan: Plan | None = None  # the plan as flown: the formations the schedule chose (None: the given plan)
    schedule: Schedule | None = None  # how they were chosen (None: the plan's own formations)
    margins: object | None = None  # missions.margins.Margins (missions.contingency.add_contingency)
    abort: object | None = None  # model.abort_plan.AbortPlan (missions.contingency.add_contingency)
    endurance: Endurance | None = None  # the longest take-off-to-landing flight against the battery
    held_encoded_pd: tuple[float, ...] = ()  # per cell, its held segment as the waypoints encode it (schedule.encoded_held_pd)
    speed_merge_m: float | None = None  # the bound of a left-out DO_CHANGE_SPEED (None: every leg has its own), m
    speed_merge_worst_m: float = 0.0  # the largest arrival error a left-out one causes, along the track, m
    speed_items_left_out: int = 0  # DO_CHANGE_SPEED items left out over all UAVs

    @property
    def max_leg_spread_s(self) -> float:
        return max(self.leg_spread_s) if self.leg_spread_s else 0.0

    @property
    def cell_changes(self) -> tuple[ChangeExposure, ...]:
        """The changes between two plan cells (without the forming and the landing)."""
        return tuple(c for c in self.changes if c.is_cell_change)


@dataclass
class _Stop:
    ref_en: np.ndarray  # (2,) plan plane, metres
    ref_h: float  # reference height above home, metres
    offsets: np.ndarray  # (N, 3) in UAV order, local ENU at the reference
    kind: StopKind
    cell: int  # plan cell index, -1 for pads
    hold_s: float = 0.0
    duration_s: float = 0.0  # leg arriving at this stop


def _uav(i: int) -> str:
    return f"uav-{i + 1:02d}"


def _f32(x) -> float:
    return float(np.float32(x))


def _cell_label(plan: Plan, k: int) -> str:
    c = plan.cells[k]
    return f"cell {k} ({c.ix}, {c.iy})"


def _gentle_end(configurations, vehicle, cruise_m_s: float):
    """Leg durations of a formation change, its last :data:`GENTLE_FRACTION` flown slower.

    A tracking loop with a velocity time constant ``tau`` overshoots the end of a move by about
    the relative velocity times ``tau``: pairs that approach each other at the end would dip
    below their final distance. Ending the move :data:`GENTLE_SLOWDOWN` times slower cuts
    that overshoot as much; the path (and so the exact separation check) is unchanged.

    Returns the configurations with the extra intermediate one, and the leg durations, s.
    """
    configs = list(configurations)
    if len(configs) == 1:  # the same formation in both cells: one leg of zero length
        configs.append(configs[0])
    times = [transition_time_s(b - a, cruise_m_s, vehicle) for a, b in zip(configs[:-1], configs[1:])]
    a, b = configs[-2], configs[-1]
    configs.insert(-1, a + (1.0 - GENTLE_FRACTION) * (b - a))
    last = times.pop()
    times += [(1.0 - GENTLE_FRACTION) * last, GENTLE_SLOWDOWN * GENTLE_FRACTION * last]
    return tuple(configs), times


def _check_plan(plan: Plan, scenario: Scenario) -> float:
    n = plan.uav_count
    closest = float("inf")
    if n != scenario.swarm.uav_count:
        raise MissionError(f"plan has {n} UAV slots per formation, scenario swarm.uav_count = {scenario.swarm.uav_count}")
    for k, cell in enumerate(plan.cells):
        if cell.offsets_m.shape[0] != n:
            raise MissionError(f"{_cell_label(plan, k)}: {cell.offsets_m.shape[0]} slots, cell 0 has {n}")
        if not np.all(np.isfinite(cell.offsets_m)):
            raise MissionError(f"{_cell_label(plan, k)}: offsets_m contain non-finite values")
        c = closest_approach(cell.offsets_m, cell.offsets_m)
        closest = min(closest, c.distance_m)
        if c.distance_m < scenario.swarm.min_separation_m - SEPARATION_SLACK_M:
            raise MissionError(
                f"separation: {_cell_label(plan, k)}: formation slots {c.i} and {c.j} are {c.distance_m:.4f} m apart "
                f"(swarm.min_separation_m = {scenario.swarm.min_separation_m:g})"
            )
    return closest


MAX_ITEMS_DEFAULT = 650  # mission items ArduCopter SITL 4.8 stores ("Only 650 items are supported")
SPEED_MERGE_M = 0.001  # a left-out DO_CHANGE_SPEED moves an arrival by at most this along the track, m


@dataclass(frozen=True)
class MissionOptions:
    """Options of :func:`build_missions` (all keyword arguments there too).

    Attributes
    ----------
    autopilot : Autopilot or str
        ``ardupilot`` (item 0 is a home placeholder) or ``px4``.
    sysid_base : int
        MAVLink system id of UAV 0; UAV ``i`` gets ``sysid_base + i``.
    allow_precision_m : float, optional
        Explicitly accepted encoding plus tracking error, metres; replaces the swarm tolerance
        in the precision-budget check.
    tracking_gains : (float, float)
        ``K_p`` (1/s) and ``K_i`` (1/s^2) of the position loop the expected tracking error is
        estimated for (default: the built-in sim's, ``sim.core.params.VehicleParams``); with
        the scenario's ``vehicle.velocity_time_constant_s``.
    final : FinalAction or str
        ``land`` (default) or ``rtl``.
    takeoff_hold_s, staging_hold_s : float
        Hover holds over the launch pad and at the staging waypoint, seconds.
    start_utc : datetime.time, optional
        If given, a ``NAV_DELAY`` until this UTC time follows the take-off hover.
    max_expansion : float
        Largest expansion of an intermediate formation used to resolve a conflict.
    settle_s : float
        Straight flight in the new formation after each formation change, before the reference
        turns into the next held segment: the tracking transients of the change decay there.
    preroll_s : float
        Leg from the staging hover to the entry of cell 0, at a quarter of cruise speed: the
        held window of cell 0 opens in steady flight, not right after the climb.
    separation_margin_m : float, optional
        Extra distance kept where two UAVs pass each other inside a move (default: the larger
        of twice the positioning tolerance, both UAVs at the edge of their balls, and the
        scenario's ``swarm.separation_margin_m``); held formations need only the minimum
        separation (they are synthesized with the margin already).
    evaluate_changes : bool
        Price every formation change (and the forming and landing) along the moving positions
        (``missions.exposure``; ``MissionReport.changes``).
    change_path : ChangePath or str
        ``linear`` or ``balanced`` (default): see :class:`ChangePath`.
    change_steps : int
        Steps of a balanced change (``ceil(N / change_steps)`` UAVs move in each), before
        ``max_items`` cuts them (the shipped scenario: 16 steps give 768 items per mission, so
        its missions are built with 12, 636 items).
    change_slowdown : float
        Every formation change flown this many times slower (>= 1; measured by
        ``tests/bench/bench_transitions.py``: it does not lower the peak).
    change_detours : bool
        A balanced change still seen more than the held cells (or blocked) also tries UAVs
        parked in layers above and below, and the lifted change
        (``exposure.lifted_configurations``), priced along the track; the least seen is flown.
        Off by default: on the shipped scenario it lowers two changes (7->8 from 1 to 0.95,
        23->24 from 0.99 to 0.59) but leaves 6 above the held max and 4 above 0.5, for 1373 s
        in changes instead of 901 and twice the build time (692 items per mission instead of
        768; ``tests/bench/bench_transitions.py``).
    change_lead_max_m : float
        A change may start up to this much earlier along its held segment, where the radars
        see it least (:func:`_place_changes`; 0, the default: every change half a transition
        before the boundary; measured by ``tests/bench/bench_transitions.py``).
    formation_schedule : bool
        Choose per cell the formation to fly among the planner's and the path's forward and
        backward continuations, where the held cells and the changes together are seen least
        (:mod:`mavstealth.missions.schedule`; default on, stealth plans only). The missions,
        ``MissionReport.plan`` and the plan.json written with them then carry the chosen
        formations and their figures. Measured by ``tests/bench/bench_transitions.py``.
    schedule_iterations : int
        L-BFGS iterations of each continuation cell.
    max_items : int or None
        Most mission items per UAV (:data:`MAX_ITEMS_DEFAULT`: what ArduCopter SITL 4.8 stores,
        "Only 650 items are supported"; small-FRAM boards hold about as many). Balanced changes
        cost items: while a mission is longer, the changes are rebuilt with a quarter fewer
        steps, down to one; then (``merge_speeds`` None) again from ``change_steps`` with the
        speed commands merged; a mission still longer is refused. None: no limit.
    merge_speeds : bool or None
        Leave out a UAV's ``DO_CHANGE_SPEED`` where flying the leg at the speed already in force
        moves its arrival at the leg's end by at most ``speed_merge_m`` along its track (the
        next kept command aims at the planned time again, so the error never accumulates).
        Never after a held segment's exit (the onboard time-keeping hands back to AUTO there,
        which resets the speed) nor on the first timed leg. None (default): only when the
        missions would not fit ``max_items`` otherwise; True: always; False: never.
    speed_merge_m : float
        The bound of a merged speed (m, default 1 mm): added to the precision budget (an
        along-track error of every UAV in the held segments) and to the decoded separation check.
    fence_buffer_m : float or None
        Every mission carries the fleet's geofence (:func:`mavstealth.missions.fence.fence_for_missions`):
        the hull of every planned position plus this buffer (m), at least the vehicle's stopping
        distance from its top speed plus ``FENCE_STOP_MARGIN_M`` (an overshooting vehicle stays
        inside), a ceiling 15 m above the highest planned altitude (raised over the abort's
        layers by :func:`mavstealth.missions.contingency.add_contingency`) and a floor 10 m below
        the lowest formation altitude. None: no fence.
    """

    autopilot: Autopilot | str = Autopilot.ARDUPILOT
    sysid_base: int = 1
    allow_precision_m: float | None = None
    tracking_gains: tuple[float, float] = (1.0, 0.1)
    final: FinalAction | str = FinalAction.LAND
    takeoff_hold_s: float = 5.0
    staging_hold_s: float = 5.0
    start_utc: dt.time | None = None
    max_expansion: float = 3.0
    settle_s: float = 8.0
    preroll_s: float = 20.0
    separation_margin_m: float | None = None
    evaluate_changes: bool = True
    change_path: ChangePath | str = ChangePath.BALANCED
    change_steps: int = 16
    change_slowdown: float = 1.0
    change_lead_max_m: float = 0.0
    change_detours: bool = False
    formation_schedule: bool = True
    schedule_iterations: int = SCHEDULE_ITERATIONS
    max_items: int | None = MAX_ITEMS_DEFAULT
    merge_speeds: bool | None = None
    speed_merge_m: float = SPEED_MERGE_M
    fence_buffer_m: float | None = DEFAULT_BUFFER_M

    def __post_init__(self):
        object.__setattr__(self, "autopilot", Autopilot(self.autopilot))
        object.__setattr__(self, "change_path", ChangePath(self.change_path))
        if not (self.change_slowdown >= 1.0 and math.isfinite(self.change_slowdown)):
            raise ValueError(f"change_slowdown = {self.change_slowdown!r}: must be a finite number >= 1")
        if int(self.change_steps) < 1:
            raise ValueError(f"change_steps = {self.change_steps!r}: must be >= 1")
        if self.max_items is not None and int(self.max_items) < 2:
            raise ValueError(f"max_items = {self.max_items!r}: must be >= 2 or None")
        if self.merge_speeds not in (None, True, False):
            raise ValueError(f"merge_speeds = {self.merge_speeds!r}: must be True, False or None (when needed)")
        if not (0.0 <= self.speed_merge_m < 1.0):
            raise ValueError(f"speed_merge_m = {self.speed_merge_m!r}: must be in [0, 1) m")
        object.__setattr__(self, "final", FinalAction(self.final))


def build_missions(plan: Plan, scenario: Scenario, options: MissionOptions | None = None, **keywords) -> MissionReport:
    """Build one mission per UAV from ``plan`` (see the module docstring for the timeline).

    Parameters
    ----------
    plan, scenario : Plan, Scenario
        The planned cells (centres in the plan plane, formations) and the scenario they come
        from (origin, swarm altitude and cruise speed, minimum separation, vehicle limits).
    options : MissionOptions, optional
        Default ``MissionOptions()``.
    **keywords
        Fields of :class:`MissionOptions` that replace those of ``options`` (``autopilot``,
        ``sysid_base``, ``final``, ...).

    Raises
    ------
    MissionError
        Separation cannot be kept, the precision budget does not fit, or the plan does not
        match the scenario.
    """
    t_start = time.perf_counter()
    opts = options if options is not None else MissionOptions()
    if keywords:
        opts = replace(opts, **keywords)
    schedule = _schedule(plan, scenario, opts) if opts.formation_schedule else None
    plan = plan if schedule is None else schedule.plan
    first = opts
    if opts.merge_speeds is None:  # unchanged missions wherever they fit without merging
        opts = replace(opts, merge_speeds=False)
    shorter = math.inf
    tried: list[str] = []
    while True:
        report = _build(plan, scenario, opts)
        longest = max(report.item_counts)
        if opts.max_items is None or longest <= opts.max_items:
            return replace(report, generation_s=time.perf_counter() - t_start, plan=plan, schedule=schedule)
        tried.append(f"{longest} with {report.change_steps} steps{' merged' if opts.merge_speeds else ''}")
        if opts.change_path is not ChangePath.BALANCED or opts.change_steps <= 1 or longest >= shorter:
            if first.merge_speeds is None and not opts.merge_speeds:  # again, the speed commands merged
                opts, shorter = replace(first, merge_speeds=True), math.inf
                continue
            raise MissionError(f"{longest} mission items per UAV, more than max_items = {opts.max_items} "
                               f"(the autopilot's mission storage; tried {', '.join(tried)}): fewer cells, "
                               f"a coarser grid, a larger speed_merge_m or an autopilot that stores more")
        shorter = longest  # fewer steps must shorten the missions, or no change is balanced
        opts = replace(opts, change_steps=max(1, int(opts.change_steps) * 3 // 4))


def _schedule(plan: Plan, scenario: Scenario, opts: MissionOptions) -> Schedule | None:
    """The formation schedule of a stealth plan with synthesized cells (None: nothing to choose, or
    chosen already: a plan carrying ``plan.schedule`` is flown as it is, so that its missions rebuilt
    from plan.json are those built when it was planned)."""
    if plan is None or plan.mode is not PlanMode.STEALTH or len(plan.cells) < 2 or not any(c.radars for c in plan.cells):
        return None
    if plan.schedule is not None:
        return None
    _check_inputs(plan, scenario, opts)
    return schedule_formations(plan, scenario, _change_cost(plan, scenario, opts), iterations=opts.schedule_iterations)


def _build(plan: Plan, scenario: Scenario, opts: MissionOptions) -> MissionReport:
    """The missions for ``opts`` (:func:`build_missions` without the item budget)."""
    t_start = time.perf_counter()
    formation_closest = _check_inputs(plan, scenario, opts)
    sw = scenario.swarm
    centers = np.array([c.center_m for c in plan.cells], dtype=float)
    chords = _held_chords(plan, centers)
    moves = _assign_slots(plan, scenario, opts)
    leads = _place_changes(plan, scenario, opts, centers, chords, moves) if opts.change_lead_max_m > 0 else None
    held = _held_segments(plan, scenario, centers, chords, moves.infos, leads)
    stops = _reference_stops(scenario, opts, moves, centers, held)
    enc = _encode(stops, scenario, sw.cruise_speed_m_s, opts.autopilot)
    tracking_m = tracking_residual_m(stops, *_timeline(stops, np.array([s.duration_s for s in stops[1:]])),
                                     scenario.vehicle.velocity_time_constant_s, *opts.tracking_gains)
    merge_m = float(opts.speed_merge_m) if opts.merge_speeds else None
    precision = _precision_budget(enc, sw, opts.allow_precision_m, tracking_m, merge_m or 0.0)
    leg_t, commanded, realized, speed_items, merged_m = _synchronized_speeds(stops, enc, scenario.vehicle, merge_m)
    spread = realized.max(axis=1) - realized.min(axis=1)
    planned_min, planned_where, decoded_min = _check_separation(stops, enc, sw.min_separation_m, precision.err_abs_m)
    arrival, departure = _timeline(stops, leg_t)
    decoded = _decoded_offsets(enc)  # what the vehicles are told to fly, in each stop's local frame
    changes = _change_exposures(plan, scenario, stops, moves.slots, decoded) if opts.evaluate_changes else ()
    held_encoded = (_held_encoded(plan, scenario, stops, moves.slots, decoded)
                    if opts.evaluate_changes and plan.mode is PlanMode.STEALTH else ())
    flight = _Flight(stops, enc, commanded, realized, arrival, departure, moves.slots, speed_items)
    missions = [_uav_mission(i, plan, scenario, opts, flight) for i in range(plan.uav_count)]
    fence = None if opts.fence_buffer_m is None else fence_for_missions(
        missions, buffer_m=max(opts.fence_buffer_m, _stopping_distance_m(scenario) + FENCE_STOP_MARGIN_M))
    table = failsafe_table()  # one fence for the fleet and the failsafes chosen for it, on every vehicle
    missions = [dataclasses.replace(m, fence=fence, metadata={**m.metadata, "failsafes": table}) for m in missions]
    veh = scenario.vehicle
    missions = [dataclasses.replace(m, metadata={**m.metadata, "endurance": {
        "flight_s": flight_time_s(m, veh) + autopilot_late_s(m), "planned_flight_s": flight_time_s(m, veh),
        "autopilot_late_s": autopilot_late_s(m), "endurance_s": veh.endurance_s, "usable_s": veh.usable_s,
        "reserve_fraction": veh.battery_reserve_fraction, "battery_capacity_mah": veh.battery_capacity_mah,
        "battery_voltage_v": veh.battery_voltage_v, "hover_power_w": veh.hover_power_w}}) for m in missions]
    ground_min = moves.spacing_m  # take-off and landing are vertical over pads this far apart
    return MissionReport(
        missions=tuple(missions),
        item_counts=tuple(len(m.items) for m in missions),
        leg_times_s=tuple(float(t) for t in leg_t),
        leg_spread_s=tuple(float(s_) for s_ in spread),
        min_separation_planned_m=min(planned_min, ground_min),
        min_separation_decoded_m=min(decoded_min, ground_min),
        closest_text=planned_where,
        encoding_error_abs_m=precision.err_abs_m,
        encoding_error_rel_m=precision.err_rel_m,
        altitude_error_m=precision.altitude_error_m,
        encoding_bound_m=precision.bound_m,
        tolerance_m=precision.tolerance_m,
        tolerance_source=precision.tolerance_source,
        tracking_error_m=tracking_m,
        transitions=tuple(moves.infos),
        duration_s=float(arrival[-1]),
        generation_s=time.perf_counter() - t_start,
        pad_spacing_m=moves.spacing_m,
        formation_min_separation_m=formation_closest,
        required_separation_m=sw.min_separation_m,
        changes=changes,
        held_encoded_pd=held_encoded,
        change_path=opts.change_path.value,
        change_steps=int(opts.change_steps) if opts.change_path is ChangePath.BALANCED else 0,
        endurance=fleet_endurance(missions, veh),
        speed_merge_m=merge_m,
        speed_merge_worst_m=merged_m,
        speed_items_left_out=int(speed_items.size - np.count_nonzero(speed_items)),
    )


def _check_inputs(plan: Plan, scenario: Scenario, opts: MissionOptions) -> float:
    """Refuse a plan or options that cannot give missions; the closest slot pair of any formation."""
    sw, veh = scenario.swarm, scenario.vehicle
    formation_closest = _check_plan(plan, scenario)
    n = plan.uav_count
    sysid_base = opts.sysid_base
    if not (1 <= sysid_base and sysid_base + n - 1 <= 255):
        raise MissionError(f"sysid_base = {sysid_base}: sysids {sysid_base}..{sysid_base + n - 1} must lie in [1, 255]")
    if opts.allow_precision_m is not None and not opts.allow_precision_m > 0:
        raise MissionError(f"allow_precision_m = {opts.allow_precision_m!r}: must be > 0 metres")
    if veh.takeoff_altitude_m >= sw.altitude_m:
        raise MissionError(
            f"vehicle.takeoff_altitude_m = {veh.takeoff_altitude_m:g} must be below swarm.altitude_m = {sw.altitude_m:g}"
        )
    return formation_closest


@dataclass(frozen=True)
class _Chords:
    a: np.ndarray  # (K, 2) where the path enters each cell's held chord
    b: np.ndarray  # (K, 2) where it leaves it
    dirs: np.ndarray  # (K, 2) unit directions


def _held_chords(plan: Plan, centers: np.ndarray) -> _Chords:
    chord_a, chord_b = held_chords_m(centers)
    dirs = np.array([unit(b - a) for a, b in zip(chord_a, chord_b)])
    for k, (a, b) in enumerate(zip(chord_a, chord_b)):
        if np.linalg.norm(b - a) <= 0:
            raise MissionError(
                f"{_cell_label(plan, k)}: the path enters and leaves it through the same point "
                f"(a U-turn or a repeated cell): no straight held segment fits"
            )
    return _Chords(chord_a, chord_b, dirs)


@dataclass(frozen=True)
class _Moves:
    """Slot assignments and formation changes (offsets only, before any position)."""

    grid: np.ndarray  # (N, 3) launch and landing pad grid
    spacing_m: float
    climb: Transition
    descent: Transition
    transitions: list  # per cell change: (configurations, leg durations s)
    infos: list  # TransitionInfo per cell change
    slots: list  # per cell: slots[k][i] is UAV i's slot


def _assign_slots(plan: Plan, scenario: Scenario, opts: MissionOptions) -> _Moves:
    """Assignments and transition timing: pads -> cell 0 -> ... -> last cell -> pads."""
    sw, veh = scenario.swarm, scenario.vehicle
    n = plan.uav_count
    v = sw.cruise_speed_m_s
    d_min = sw.min_separation_m
    spacing = 2.0 * max(d_min, 1.0)
    grid = pad_grid_m(n, spacing)
    margin_m = opts.separation_margin_m
    if margin_m is None:  # both UAVs at the edge of their balls, or the planning buffer
        margin_m = max(2.0 * sw.tolerance_m, sw.separation_margin_m)
    margin = float(margin_m)
    kw = dict(max_expansion=opts.max_expansion, margin_m=margin)

    infos: list[TransitionInfo] = []
    climb = plan_transition(grid, plan.cells[0].offsets_m, d_min, label=f"climb from the launch pads to {_cell_label(plan, 0)}", **kw)
    slots = [climb.perm]
    transitions = []
    current = climb.configurations[-1]
    chords = _held_chords(plan, np.array([c.center_m for c in plan.cells], dtype=float))
    kind = plan_kind(plan)
    held_max = max((c.pd_stealth_expected if kind is PdKind.EXPECTED else c.pd_stealth) for c in plan.cells)
    for k in range(len(plan.cells) - 1):
        label = f"transition {_cell_label(plan, k)} -> {_cell_label(plan, k + 1)}"
        tr = plan_transition(current, plan.cells[k + 1].offsets_m, d_min, label=label, **kw)
        path = tr.configurations
        if opts.change_path is ChangePath.BALANCED:
            bits = np.stack([np.asarray(plan.cells[k].phase_bits)[slots[-1]],
                             np.asarray(plan.cells[k + 1].phase_bits)[tr.perm]])
            path = _balanced(plan, scenario, k, path, margin, opts.change_steps, opts.change_detours,
                             price=_laid_out_price(scenario, opts, chords, k, bits, kind), held_max=held_max)
        configs, times = _gentle_end(path, veh, v)
        times = [opts.change_slowdown * t for t in times]
        total = sum(times) + opts.settle_s
        transitions.append((configs, times))
        moves = np.linalg.norm(tr.configurations[-1] - tr.configurations[0], axis=1).max()
        infos.append(TransitionInfo(label, tr.resolution, tr.expansion, float(moves), total, v * total, tr.closest.distance_m))
        slots.append(tr.perm)  # row i of the new configuration is slot perm[i]
        current = tr.configurations[-1]
    label = f"descent from {_cell_label(plan, len(plan.cells) - 1)} to the landing pads"
    descent = plan_transition(current, grid, d_min, label=label, **kw)
    if opts.final is FinalAction.RTL:
        # RTL flies every UAV from its landing pad to its launch pad (simultaneously, same speed
        # and altitude if the autopilots are configured alike): relative motion from the
        # permuted pad grid to the grid, which must keep the separation too.
        rtl = closest_approach(grid[descent.perm], grid)
        if rtl.distance_m < d_min - SEPARATION_SLACK_M:
            descent = plan_transition(current, grid, d_min, label=label + " (RTL: same pad as at launch)",
                                      perm=np.arange(n), max_expansion=max(opts.max_expansion, RTL_MAX_EXPANSION),
                                      margin_m=margin)
    return _Moves(grid, spacing, climb, descent, transitions, infos, slots)


def _laid_out_legs(scenario: Scenario, opts: "MissionOptions", chord_end_m, head, path, bits) -> list[Leg]:
    """The legs of a change along the configurations ``path`` as :func:`_reference_stops` lays
    it out without a lead: the moves (gentle end, ``change_slowdown``), then the settle leg,
    centred on the end of the held chord (the cell boundary), along ``head``; ``bits`` (2, N)."""
    sw = scenario.swarm
    v = sw.cruise_speed_m_s
    configs, times = _gentle_end(path, scenario.vehicle, v)
    times = [opts.change_slowdown * t for t in times] + [opts.settle_s]
    ref = np.asarray(chord_end_m, dtype=float) - 0.5 * v * sum(times) * np.asarray(head, dtype=float)
    legs = []
    for j, t in enumerate(times, start=1):
        nxt = ref + v * t * head
        a, b = configs[min(j - 1, len(configs) - 1)], configs[min(j, len(configs) - 1)]
        legs.append(Leg(np.array([*ref, sw.altitude_m]), np.array([*nxt, sw.altitude_m]), a, b, t, bits))
        ref = nxt
    return legs


BALANCE_SPREADS_M = (0.0, 200.0, 800.0)  # a balanced change is ordered toward the radars this far along the track
CHANGE_PRICE_STEP_RAD = 0.1  # sampling of the laid-out change when paths are compared (the flown one: the fine step)
SCREEN_STEP_RAD = 0.3  # the schedule's first look at a change (coarser: a sampled peak, so no higher than the fine one)


def _laid_out_price(scenario: Scenario, opts: "MissionOptions", chords: "_Chords", k: int, bits, kind: PdKind,
                    phase_step_rad: float = CHANGE_PRICE_STEP_RAD):
    """Pd (``kind``) of change k along a configuration path, laid out as flown (:func:`_laid_out_legs`)."""
    def price(path) -> float:
        ex = change_exposure(_laid_out_legs(scenario, opts, chords.b[k], chords.dirs[k], path, bits), scenario,
                             phase_step_rad=phase_step_rad)
        return ex.pd_expected if kind is PdKind.EXPECTED else ex.pd_ideal

    price.point = chords.b[k] - 0.5 * scenario.swarm.cruise_speed_m_s * opts.settle_s * chords.dirs[k]
    price.head = chords.dirs[k]
    return price


def _change_cost(plan: Plan, scenario: Scenario, opts: "MissionOptions"):
    """The schedule's ``change_cost`` (:func:`mavstealth.missions.schedule.schedule_formations`):
    the change from formation ``a`` in cell k to ``b`` in cell k + 1 assigned and separated as
    :func:`_assign_slots` does, balanced when asked (as the missions balance it), laid out and
    priced as flown (``fine`` False: sampled at :data:`SCREEN_STEP_RAD`); 1 where no
    separation-safe change exists."""
    sw = scenario.swarm
    margin = opts.separation_margin_m
    margin = float(max(2.0 * sw.tolerance_m, sw.separation_margin_m) if margin is None else margin)
    chords = _held_chords(plan, np.array([c.center_m for c in plan.cells], dtype=float))
    kind = plan_kind(plan)
    n = plan.uav_count

    def cost(k: int, a, a_bits, b, b_bits, balanced: bool, held_max: float, fine: bool = True) -> float:
        try:
            tr = plan_transition(a, b, sw.min_separation_m, max_expansion=opts.max_expansion, margin_m=margin)
        except MissionError:
            return 1.0
        bits = np.zeros((2, n))  # phase bits: the larger power of both counts (missions.exposure)
        bits[0], bits[1] = a_bits, np.asarray(b_bits)[tr.perm]
        price = _laid_out_price(scenario, opts, chords, k, bits, kind,
                                CHANGE_PRICE_STEP_RAD if fine else SCREEN_STEP_RAD)
        if balanced and opts.change_path is ChangePath.BALANCED:
            path = _balanced(plan, scenario, k, tr.configurations, margin, opts.change_steps, False, price=price,
                             held_max=held_max)
            return price(path)
        return price(tr.configurations)

    return cost


def _balanced(plan: Plan, scenario: Scenario, k: int, path, margin_m: float, steps: int, detours: bool = False, *,
              price=None, held_max: float | None = None):
    """Change k's path balanced leg by leg where the linear one would be seen more than the held
    cells; else unchanged.

    ``price(path)`` prices a configuration path (default: the ideal Pd flown in place at the
    boundary of the two cells, :func:`~mavstealth.missions.exposure.estimate_peak`; the missions
    pass :func:`_laid_out_price`, in the plan's Pd kind); ``held_max`` the held cells' largest Pd
    in the same kind (default: the ideal one). The balanced order is taken toward the radars
    seen where the move is flown (``price.point``, default the boundary)."""
    sw = scenario.swarm
    boundary = 0.5 * (np.asarray(plan.cells[k].center_m) + np.asarray(plan.cells[k + 1].center_m))
    if price is None:
        def price(p):
            return estimate_peak(p, boundary, scenario).pd
    if held_max is None:
        held_max = max(c.pd_stealth for c in plan.cells)
    base = price(path)
    if base <= held_max:
        return path
    point = np.asarray(getattr(price, "point", boundary), dtype=float)
    along = getattr(price, "head", None)
    best, best_pd = path, base
    # the straight change (no expanded intermediate: its scaled formations are not nulled), then leg
    # by leg; ordered toward the radars at the move (a balanced change flies for tens of seconds, so
    # also toward their directions spread along the track) and, where that brings it down to the
    # held cells, with twice the steps; until one is seen no more than the held cells (the shipped path's 13->14: 0.080 -> 0.041 expected with 32
    # steps; the 45 S copy's 9->10: 0.43 -> 0.041 with directions over +-200 m and 32 steps)
    tries = [(n_steps, spread) for n_steps in (steps, 2 * steps) for spread in BALANCE_SPREADS_M
             if along is not None or spread == 0.0]
    best_took = sum(_gentle_end(path, scenario.vehicle, sw.cruise_speed_m_s)[1])  # s
    for n_steps, spread in tries:
        if n_steps > steps and math.ceil(len(path[0]) / n_steps) == math.ceil(len(path[0]) / steps):
            continue  # as many UAVs per step as before
        points = [point] if spread == 0.0 else [point + d * along for d in np.linspace(-spread, spread, 5)]
        dirs = np.concatenate([estimate_peak((path[0], path[-1]), p, scenario).dirs for p in points])
        if not len(dirs):
            continue  # no radar sees these points (it sees the change elsewhere along the track)
        found = None
        for legs in ((path[0], path[-1]), path):
            balanced = [legs[0]]
            for a, b in zip(legs[:-1], legs[1:]):
                leg = balanced_configurations(a, b, dirs, sw.wavelength_m, sw.min_separation_m, margin_m, n_steps)
                if leg is None:
                    break
                balanced += leg[1:]
            else:
                found = tuple(balanced)
                break
        if found is None:
            continue
        took = sum(_gentle_end(found, scenario.vehicle, sw.cruise_speed_m_s)[1])
        # beyond the first order, a longer change only where that brings it down to the held cells
        if (pd := price(found)) < best_pd and ((n_steps, spread) == tries[0] or pd <= held_max
                                               or took <= best_took * (1 + 1e-9)):
            best, best_pd, best_took = found, pd, took
        if best_pd <= held_max:
            break
    if detours and best_pd > held_max:
        # blocked or still seen: parking layers and the lifted change (exposure.lifted_configurations),
        # priced along the track (a long change sees the radars move), ordered toward the radars there
        a, b = path[0], path[-1]
        head = unit(np.asarray(plan.cells[k + 1].center_m) - np.asarray(plan.cells[k].center_m))
        best_pd = estimate_track(best, boundary, head, scenario)
        dirs = np.concatenate([estimate_peak((a, b), boundary + s_m * head, scenario).dirs for s_m in TRACK_DIRS_M])
        args = (dirs, sw.wavelength_m, sw.min_separation_m, margin_m, steps)
        for other in (balanced_configurations(a, b, *args, park=True), lifted_configurations(a, b, *args, up=True),
                      lifted_configurations(a, b, *args, up=False)):
            if other is not None and (pd := estimate_track(other, boundary, head, scenario)) < best_pd:
                best, best_pd = other, pd
    return best


@dataclass(frozen=True)
class _Held:
    entries: list  # (2,) per cell: entry of its held segment
    exits: list  # (2,) per cell: exit
    heads: list  # (2,) per cell: unit direction entry -> exit
    leads_m: tuple = ()  # per change: how much earlier than half a transition before the boundary it starts


def _held_segments(plan: Plan, scenario: Scenario, centers: np.ndarray, chords: _Chords, infos,
                   leads_m=None) -> _Held:
    """Held segment k: entry_k -> exit_k (exit on the chord, half a transition before m_k, and
    ``leads_m[k]`` earlier where the change is placed where the radars see it least).

    Transition k runs straight on along the held direction (no turn while the formation
    changes), the move legs, then ``settle_s`` (plus the lead's time) in the new formation; the
    reference turns only at entry_{k+1}, where every UAV flies the same formation (identical
    commands).
    """
    cell_m = scenario.region.cell_size_km * 1e3
    n_cells = len(plan.cells)
    leads = tuple(leads_m) if leads_m is not None else (0.0,) * max(n_cells - 1, 0)
    entries, exits, heads = [centers[0]], [], []
    for k in range(n_cells):
        if k < n_cells - 1:
            exit_ = chords.b[k] - (0.5 * infos[k].length_m + leads[k]) * chords.dirs[k]
        else:
            exit_ = centers[-1]
        held = exit_ - entries[k]
        if float(np.dot(held, chords.dirs[k])) <= 0:
            raise MissionError(
                f"{_cell_label(plan, k)}: its transitions leave no held segment on its "
                f"{np.linalg.norm(chords.b[k] - chords.a[k]):.0f} m chord"
            )
        exits.append(exit_)
        heads.append(unit(held))
        if k < n_cells - 1:
            nxt = exit_ + (infos[k].length_m + leads[k]) * heads[k]
            c = np.asarray(plan.cells[k + 1].center_m)
            if np.abs(nxt - c).max() > cell_m / 2:
                raise MissionError(
                    f"{_cell_label(plan, k + 1)}: the {infos[k].length_m:.0f} m transition from "
                    f"{_cell_label(plan, k)} does not end inside it"
                )
            entries.append(nxt)
    return _Held(entries, exits, heads, leads)


TRACK_DIRS_M = (-1500.0, 0.0, 1500.0)  # a detoured change is ordered toward the radars seen this far along the track
PLACE_CANDIDATES = 5  # leads tried per change, 0 ... change_lead_max_m
PLACE_PHASE_STEP_RAD = 0.5  # sampling of the comparison (the chosen place is then priced at the fine step)
MIN_HELD_FRACTION = 0.25  # a placed change leaves at least this much of the held segment


def _place_changes(plan: Plan, scenario: Scenario, opts: "MissionOptions", centers: np.ndarray, chords: _Chords,
                   moves: "_Moves") -> tuple[float, ...]:
    """Per change, the lead (0 ... ``change_lead_max_m``, m) where the radars see it least.

    Each change whose exposure at its default place exceeds the held cells' largest Pd (in the
    plan's Pd kind) is priced (``exposure.change_exposure``, the legs as laid out: the moves,
    then the settle leg lengthened by the lead) at evenly spaced earlier starts along its held
    segment, keeping at least :data:`MIN_HELD_FRACTION` of it; the least seen wins.
    """
    sw = scenario.swarm
    n_changes = len(plan.cells) - 1
    base = _held_segments(plan, scenario, centers, chords, moves.infos)
    expected = plan.metrics is not None and plan.metrics.planned_with == "expected"
    held_max = max((c.pd_stealth_expected if expected else c.pd_stealth) for c in plan.cells)
    leads = []
    for k in range(n_changes):
        configs, times = moves.transitions[k]
        held_m = float(np.linalg.norm(base.exits[k] - base.entries[k]))
        top = min(opts.change_lead_max_m, (1.0 - MIN_HELD_FRACTION) * held_m)
        best_lead, best_pd = 0.0, None
        for lead in np.linspace(0.0, max(top, 0.0), PLACE_CANDIDATES if top > 0 else 1):
            start = base.exits[k] - lead * chords.dirs[k]
            legs, ref = [], start
            for j, t in enumerate(list(times) + [opts.settle_s + lead / sw.cruise_speed_m_s], start=1):
                nxt = ref + sw.cruise_speed_m_s * t * base.heads[k]
                a, b = configs[min(j - 1, len(configs) - 1)], configs[min(j, len(configs) - 1)]
                legs.append(Leg(np.array([*ref, sw.altitude_m]), np.array([*nxt, sw.altitude_m]), a, b, t,
                                np.zeros(len(a))))
                ref = nxt
            ex = change_exposure(legs, scenario, phase_step_rad=PLACE_PHASE_STEP_RAD)
            pd = ex.pd_expected if expected else ex.pd_ideal
            if best_pd is None or pd < best_pd - 1e-12:
                best_lead, best_pd = float(lead), pd
            if lead == 0.0 and pd <= 0.1 * held_max:  # far below the held cells: stays where it is
                break
        leads.append(best_lead)
    return tuple(leads)


class _Reference:
    """The stops of the swarm reference, appended leg by leg."""

    def __init__(self, first: _Stop, cruise_m_s: float, altitude_m: float, settle_s: float):
        self.stops: list[_Stop] = [first]
        self.v = cruise_m_s
        self.h_alt = altitude_m
        self.settle_s = settle_s

    @property
    def last(self) -> _Stop:
        return self.stops[-1]

    def leg(self, ref, h, offsets, kind, cell, duration_s, hold_s=0.0) -> None:
        """A leg to the stop ``ref`` (plan plane) at height ``h`` in formation ``offsets``."""
        self.stops.append(_Stop(np.asarray(ref, dtype=float), h, offsets, kind, cell, hold_s=hold_s, duration_s=duration_s))

    def change(self, configs, times, direction, kind_last, cell_last, cell_moving, extra_settle_s=0.0) -> None:
        """A formation change at cruise along ``direction``, then the settle leg (``extra_settle_s`` longer)."""
        ref = self.last.ref_en
        for j, t in enumerate(times, start=1):
            ref = ref + self.v * t * direction
            self.leg(ref, self.h_alt, configs[j], StopKind.MOVED if j == len(times) else StopKind.INTERMEDIATE,
                     cell_moving, t)
        settle = self.settle_s + extra_settle_s
        self.leg(ref + self.v * settle * direction, self.h_alt, configs[-1], kind_last, cell_last, settle)


def _reference_stops(scenario: Scenario, opts: MissionOptions, moves: _Moves, centers: np.ndarray,
                     held: _Held) -> list[_Stop]:
    """Every stop of the reference, take-off hover to landing hover.

    Every phase either keeps one formation (the same command for every UAV: any speed change
    or turn is flown identically) or changes the formation at constant cruise velocity in the
    linear tracking regime (trajectory.linear_step_m_s).
    """
    sw, veh = scenario.swarm, scenario.vehicle
    v = sw.cruise_speed_m_s
    h_alt, h_to = sw.altitude_m, veh.takeoff_altitude_m
    settle_s, preroll_s, grid = opts.settle_s, opts.preroll_s, moves.grid
    n_cells = len(centers)
    v_pre = PREROLL_FRACTION * v
    climb_configs, climb_times = _gentle_end(moves.climb.configurations, veh, v)
    descent_configs, descent_times = _gentle_end(moves.descent.configurations, veh, v)
    t_vert = leg_time_s(np.array([[0.0, 0.0, h_alt - h_to]]), np.zeros((1, 3)), veh, minimum_s=MIN_LEG_S)
    climb_run_m = v_pre * t_vert  # the climb over the pads also moves forward at pre-roll speed
    forming_m = v * (sum(climb_times) + settle_s)
    # run-up at cruise: the speed step from pre-roll (a common lag of ~dv^2/2a) must settle
    runup_s = settle_s + 2.0 * (v - v_pre) / veh.max_accel_m_s2
    behind_m = forming_m + v * runup_s + v_pre * preroll_s + climb_run_m
    u0, u1 = held.heads[0], held.heads[-1]
    pad_ref = centers[0] - behind_m * u0
    ref = _Reference(_Stop(pad_ref, h_to, grid, StopKind.PAD, -1, hold_s=opts.takeoff_hold_s), v, h_alt, settle_s)

    # climb over the pads in the pad grid, hover; pre-roll and run-up in the grid; form cell 0
    ref.leg(pad_ref + climb_run_m * u0, h_alt, grid, StopKind.STAGING, -1, t_vert, hold_s=opts.staging_hold_s)
    ref.leg(ref.last.ref_en + v_pre * preroll_s * u0, h_alt, grid, StopKind.PREROLL, -1, preroll_s)
    ref.leg(ref.last.ref_en + v * runup_s * u0, h_alt, grid, StopKind.PREROLL, -1, runup_s)
    ref.change(climb_configs, climb_times, u0, StopKind.ENTRY, 0, -1)
    ref.last.ref_en = centers[0].copy()
    for k in range(n_cells):
        ref.leg(held.exits[k], h_alt, ref.last.offsets, StopKind.EXIT, k, 0.0)  # duration from the ellipsoid (_encode)
        if k == n_cells - 1:
            break
        configs, times = moves.transitions[k]
        extra_s = held.leads_m[k] / v if held.leads_m else 0.0
        if opts.merge_speeds and all(np.array_equal(c, configs[0]) for c in configs[1:]):
            # no UAV moves: the change's legs and the settle leg are one straight leg at cruise, the same
            # reference in the same time (exact; two waypoints and their speed commands fewer)
            duration_s = sum(times) + settle_s + extra_s
            ref.leg(ref.last.ref_en + v * duration_s * held.heads[k], h_alt, configs[-1], StopKind.ENTRY, k + 1,
                    duration_s)
        else:
            ref.change(configs, times, held.heads[k], StopKind.ENTRY, k + 1, k, extra_settle_s=extra_s)
        ref.last.ref_en = held.entries[k + 1].copy()
    # form the landing grid at cruise, slow down in it, hover; NAV_LAND then descends
    # vertically over pads 2 x d_min apart, safe whether or not the vehicles land in step
    ref.change(descent_configs, descent_times, u1, StopKind.FINISH, -1, -1)
    ref.leg(ref.last.ref_en + v_pre * preroll_s * u1, h_alt, ref.last.offsets, StopKind.LANDING, -1, preroll_s,
            hold_s=opts.staging_hold_s)
    return ref.stops


@dataclass(frozen=True)
class _Encoded:
    """Waypoints of every stop (M) and UAV (N): planned, int32/float32-encoded and decoded."""

    offs: np.ndarray  # (M, N, 3) planned offsets, local ENU at each stop's reference
    lat: np.ndarray  # (M, N) planned latitude, deg
    x: np.ndarray  # (M, N) int32 deg*1e7 latitude
    y: np.ndarray  # (M, N) int32 deg*1e7 longitude
    z: np.ndarray  # (M, N) float32 altitude above home as sent, m
    z_kept: np.ndarray  # (M, N) altitude above home the autopilot keeps (ArduPilot: whole cm), m
    h: np.ndarray  # (M, N) planned height, m
    lat_q: np.ndarray  # decoded
    lon_q: np.ndarray
    h_q: np.ndarray
    ref_lat: np.ndarray  # (M,) reference of each stop
    ref_lon: np.ndarray
    ref_h: np.ndarray
    home_h: float
    alt_half_step_m: float  # half the altitude step the autopilot keeps (0: float32)


def _encode(stops: list[_Stop], scenario: Scenario, cruise_m_s: float, autopilot: Autopilot) -> _Encoded:
    """Geodetic positions and their int32 encoding; sets the held legs' durations on the ellipsoid."""
    origin = scenario.origin
    ref_en = np.array([s.ref_en for s in stops])
    ref_lat, ref_lon = reference_to_geodetic(ref_en[:, 0], ref_en[:, 1], origin.lat_deg, origin.lon_deg)
    home_h = origin.alt_m
    ref_h = home_h + np.array([s.ref_h for s in stops])
    # Held legs at cruise speed over the reference's length on the ellipsoid (the plan plane
    # differs from it by up to ~0.1% at 280 km from the origin).
    ref_step = local_delta_enu(ref_lat[1:], ref_lon[1:], ref_h[1:], ref_lat[:-1], ref_lon[:-1], ref_h[:-1])
    for j in range(1, len(stops)):
        if stops[j].kind is StopKind.EXIT:
            stops[j].duration_s = float(np.linalg.norm(ref_step[j - 1, :2])) / cruise_m_s
    offs = np.array([s.offsets for s in stops])  # (M, N, 3)
    lat, lon, h = local_enu_to_geodetic(offs, ref_lat[:, None], ref_lon[:, None], ref_h[:, None])
    x = encode_deg_e7(lat, "latitude")
    y = encode_deg_e7(lon, "longitude")
    if autopilot is Autopilot.ARDUPILOT:  # whole centimetres, truncated: sent with a guard, flown as kept
        z, z_kept = quantize_altitude_cm_m(h - home_h)
    else:
        z = z_kept = quantize_altitude_m(h - home_h)
    lat_q, lon_q, h_q = decode_deg_e7(x), decode_deg_e7(y), home_h + z_kept
    alt_half_step = 0.005 if autopilot is Autopilot.ARDUPILOT else 0.0
    return _Encoded(offs, lat, x, y, z, z_kept, h, lat_q, lon_q, h_q, ref_lat, ref_lon, ref_h, home_h, alt_half_step)


@dataclass(frozen=True)
class _Precision:
    err_abs_m: float
    err_rel_m: float
    altitude_error_m: float
    bound_m: float
    tolerance_m: float
    tolerance_source: str


def _precision_budget(enc: _Encoded, sw, allow_precision_m: float | None, tracking_m: float = 0.0,
                      merge_m: float = 0.0) -> _Precision:
    """Decoded positions in each stop's local frame vs the planned offsets, plus the expected
    tracking error ``tracking_m`` and the bound of merged speed commands ``merge_m`` (an along-track
    error of each UAV), against the tolerance."""
    dec_local = local_delta_enu(enc.lat_q, enc.lon_q, enc.h_q, enc.ref_lat[:, None], enc.ref_lon[:, None],
                                enc.ref_h[:, None])
    err = dec_local - enc.offs
    err_abs = float(np.linalg.norm(err, axis=-1).max())
    err_rel = float(np.linalg.norm(err - err.mean(axis=1, keepdims=True), axis=-1).max())
    alt_err = float(np.abs(enc.z_kept - (enc.h - enc.home_h)).max()) if enc.h.size else 0.0  # whole cm: <= 5 mm
    alt_half_step = enc.alt_half_step_m
    bound = 2.0 * math.hypot(encoding_error_bound_m(float(np.max(np.abs(enc.lat))) if enc.lat.size else 0.0), alt_half_step)
    if allow_precision_m is None:
        tol, tol_source = sw.tolerance_m, (
            f"swarm.tolerance_wavelengths = {sw.tolerance_wavelengths:g} x lambda {1e3 * sw.wavelength_m:.1f} mm"
        )
    else:
        tol, tol_source = float(allow_precision_m), "allow_precision_m (lowered explicitly)"
    tracking_m = tracking_m + merge_m  # both move a UAV against its neighbours in the held segments
    if err_rel + tracking_m > tol:
        holds_m = math.ceil((err_rel + tracking_m) * 1e4) / 1e4  # rounded up to 0.1 mm: a value that passes
        raise MissionError(
            f"precision budget: int32 deg*1e7{' and whole-centimetre altitudes' if alt_half_step else ''} move "
            f"waypoints by up to {1e3 * err_rel:.1f} mm relative to the "
            f"formation (worst over {err.shape[0] * err.shape[1]} waypoints; {1e3 * err_abs:.1f} mm absolute, bound "
            f"{1e3 * bound:.1f} mm at this latitude) and the flight is expected to add {1e3 * tracking_m:.1f} mm of "
            f"tracking error in the held segments (the position loop's response to the formation changes"
            f"{f', and {1e3 * merge_m:.1f} mm of merged speed commands' if merge_m else ''}): "
            f"{1e3 * (err_rel + tracking_m):.1f} mm, more than the positioning tolerance {1e3 * tol:.1f} mm "
            f"({tol_source}); the sim check would fail. The encoding can hold a tolerance of {1e3 * holds_m:.1f} mm "
            f"or more with that tracking: raise swarm.tolerance_wavelengths, settle longer after each change "
            f"(settle_s), or lower the requirement explicitly with allow_precision_m >= {holds_m:.4f} "
            f"(CLI --allow-precision-m)"
        )
    return _Precision(err_abs, err_rel, alt_err, bound, tol, tol_source)


def velocity_step_response(tau_s: float, kp_per_s: float, ki_per_s2: float):
    """Tracking error ``e(t)`` (m per m/s) after a unit step of the reference velocity at ``t = 0``.

    The position loop ``v_cmd = v_ref + K_p e + K_i int e`` on a first-order velocity response
    of time constant ``tau`` (``sim.core.controller``) gives ``tau e'' + e' + K_p e + K_i q = 0``,
    ``q' = e``, with ``e'(0+) = 1`` after the step. Returns ``g(t)`` for an array of times (0 before
    the step), from the eigenvalues of that third-order system.
    """
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-ki_per_s2 / tau_s, -kp_per_s / tau_s, -1.0 / tau_s]])
    lam, vec = np.linalg.eig(a)
    weights = vec[1] * np.linalg.solve(vec, np.array([0.0, 0.0, 1.0]))

    def g(t_s):
        t = np.asarray(t_s, dtype=float)
        out = np.real(np.exp(np.multiply.outer(np.maximum(t, 0.0), lam)) @ weights)
        return np.where(t > 0, out, 0.0)

    return g


FORGET_E_FOLDS = 40.0  # a velocity step older than this many time constants of the slowest mode is left out


def tracking_residual_m(stops: list[_Stop], arrival: np.ndarray, departure: np.ndarray, tau_s: float,
                        kp_per_s: float, ki_per_s2: float, horizon_s: float = 40.0, step_s: float = 0.05) -> float:
    """Worst formation error the tracking adds in a held segment, metres (linear loop, no disturbance).

    Every UAV's reference velocity relative to the formation's centroid steps at each departure
    and arrival (the common part is flown alike by identical vehicles and cancels); the error is
    the sum of :func:`velocity_step_response` over those steps. Evaluated every ``step_s`` over
    the first ``horizon_s`` of every held window (entry to exit), where the changes' transients
    decay.
    """
    if len(stops) < 2:
        return 0.0
    g = velocity_step_response(tau_s, kp_per_s, ki_per_s2)
    slowest = float(np.abs(np.linalg.eigvals(np.array(
        [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-ki_per_s2 / tau_s, -kp_per_s / tau_s, -1.0 / tau_s]])).real).min())
    forget_s = FORGET_E_FOLDS / slowest if slowest > 0 else math.inf  # a step's response is e^-40 of it by then
    offs = np.array([s.offsets for s in stops])  # (M, N, 3)
    rel = offs - offs.mean(axis=1, keepdims=True)
    dur = arrival[1:] - departure[:-1]
    v = (rel[1:] - rel[:-1]) / np.where(dur > 0, dur, np.inf)[:, None, None]  # (M-1, N, 3) on each leg
    moving = np.abs(v).max(axis=(1, 2)) > 0
    times = np.concatenate([departure[:-1][moving], arrival[1:][moving]])
    jumps = np.concatenate([v[moving], -v[moving]])  # (S, N, 3)
    if not times.size:
        return 0.0
    entries = {s.cell: j for j, s in enumerate(stops) if s.kind is StopKind.ENTRY}
    exits = {s.cell: j for j, s in enumerate(stops) if s.kind is StopKind.EXIT}
    worst = 0.0
    for cell, a in entries.items():
        if cell not in exits:
            continue
        t0, t1 = arrival[a], arrival[exits[cell]]
        t = np.arange(t0, min(t1, t0 + horizon_s), step_s)
        if not t.size:
            continue
        before = (times < t[-1]) & (times > t0 - forget_s)  # older steps have died out
        e = np.einsum("ts,snk->tnk", g(t[:, None] - times[before][None, :]), jumps[before])
        worst = max(worst, float(np.linalg.norm(e, axis=-1).max()))
    return worst


def _synchronized_speeds(stops: list[_Stop], enc: _Encoded, veh, merge_m: float | None = None):
    """Ground speeds from the decoded positions, aimed at the planned arrival times (so float32
    rounding never accumulates).

    With ``merge_m`` a UAV keeps the speed in force on a leg (no ``DO_CHANGE_SPEED``) where that
    moves its arrival by at most ``merge_m`` along its track: at constant speed its along-track
    error is linear in time over the leg, so it stays within the larger of the two ends' errors,
    both <= ``merge_m``; the next command aims at the planned arrival again. Every leg after an
    exit (where the time-keeping hands back to AUTO, which restarts at ``WPNAV_SPEED``) and the
    first leg keep their command.

    Returns the planned leg durations (M-1,) s, the speeds in force (M-1, N) m/s (float32), the
    realized leg durations (M-1, N) s, which legs carry a ``DO_CHANGE_SPEED`` (M-1, N) bool, and
    the largest arrival error of a merged leg, m.
    """
    d_leg = local_delta_enu(enc.lat_q[1:], enc.lon_q[1:], enc.h_q[1:], enc.lat_q[:-1], enc.lon_q[:-1],
                            enc.h_q[:-1])  # (M-1, N, 3)
    dist_h = np.linalg.norm(d_leg[..., :2], axis=-1)
    leg_t = np.array([s.duration_s for s in stops[1:]])
    arrival_plan = np.zeros(len(stops))
    for j in range(1, len(stops)):
        arrival_plan[j] = arrival_plan[j - 1] + stops[j - 1].hold_s * (j > 1) + leg_t[j - 1]
    if merge_m is not None:
        commanded, items, worst_m = _merged_speeds(stops, dist_h, arrival_plan, merge_m)
        depart = None
    else:
        items, worst_m = np.ones(dist_h.shape, dtype=bool), 0.0
        depart = np.zeros(dist_h.shape[1])
        commanded = np.zeros_like(dist_h)
        for j in range(dist_h.shape[0]):
            commanded[j] = (dist_h[j] / (arrival_plan[j + 1] - depart)).astype(np.float32).astype(float)
            depart = depart + dist_h[j] / commanded[j] + stops[j + 1].hold_s
    speed = commanded
    worst = np.unravel_index(np.argmin(speed), speed.shape)
    if speed[worst] < MIN_GROUND_SPEED_M_S:
        raise MissionError(f"leg {worst[0]} of {_uav(int(worst[1]))}: ground speed {speed[worst]:.3f} m/s is too small to command")
    if speed.max() > veh.max_horizontal_speed_m_s * (1 + 1e-6):
        w = np.unravel_index(np.argmax(speed), speed.shape)
        raise MissionError(
            f"leg {w[0]} of {_uav(int(w[1]))}: ground speed {speed[w]:.3f} m/s exceeds "
            f"vehicle.max_horizontal_speed_m_s = {veh.max_horizontal_speed_m_s:g}"
        )
    return leg_t, commanded, dist_h / commanded, items, worst_m


def _merged_speeds(stops: list[_Stop], dist_h: np.ndarray, arrival_plan: np.ndarray, merge_m: float):
    """Per UAV, runs of consecutive legs flown at one speed: speeds in force (M-1, N), which legs carry
    a ``DO_CHANGE_SPEED`` (M-1, N) and the largest arrival error, m (see :func:`_synchronized_speeds`).

    A run from leg ``j`` (departing at ``t0``) through leg ``k`` is flown at one speed ``v``; the UAV
    reaches waypoint ``m`` of the run at ``t0 + D_m / v + H_m`` (``D_m`` the decoded horizontal
    distance from the run's start, ``H_m`` the holds passed), ``|(t0 + H_m - A_m) v + D_m| <= merge_m``
    for every planned arrival ``A_m``: ``v`` in ``[(D_m - merge_m) / tau_m, (D_m + merge_m) / tau_m]``
    with ``tau_m = A_m - t0 - H_m``. A run grows greedily while these intervals intersect; its speed
    aims at the run's last arrival, clipped into the intersection, as float32.
    """
    n_legs, n_uav = dist_h.shape
    holds = np.array([s.hold_s for s in stops])
    breaks = [j == 0 or stops[j].kind is StopKind.EXIT for j in range(n_legs)]  # a fresh command here
    commanded = np.zeros_like(dist_h)
    items = np.zeros(dist_h.shape, dtype=bool)
    worst_m = 0.0
    for i in range(n_uav):
        d = dist_h[:, i].tolist()
        depart = 0.0  # departure from the run's first waypoint
        j = 0
        while j < n_legs:
            lo, hi, dist, held, k = 0.0, math.inf, 0.0, 0.0, j
            v = math.nan
            while k < n_legs and (k == j or not breaks[k]):
                dist_k = dist + d[k]
                tau = arrival_plan[k + 1] - depart - held
                lo_k, hi_k = max(lo, (dist_k - merge_m) / tau), min(hi, (dist_k + merge_m) / tau)
                aim = _f32(min(max(dist_k / tau, lo_k), hi_k))
                fits = lo_k <= hi_k and all(abs((depart + h - a) * aim + dd) <= merge_m
                                            for dd, h, a in _run_ends(d, holds, arrival_plan, j, k))
                if k > j and not fits:
                    break
                lo, hi, dist, held, v = lo_k, hi_k, dist_k, held + holds[k + 1], aim
                k += 1
            if k == j + 1:  # a run of one leg: exactly on time, as without merging
                v = _f32(d[j] / (arrival_plan[j + 1] - depart))
            items[j, i] = True
            commanded[j:k, i] = v
            for dd, h, a in _run_ends(d, holds, arrival_plan, j, k - 1):
                worst_m = max(worst_m, abs((depart + h - a) * v + dd)) if k > j + 1 else worst_m
            depart = depart + dist / v + held
            j = k
    return commanded, items, worst_m


def _run_ends(d, holds, arrival_plan, j: int, k: int):
    """(distance from the run's start, holds passed, planned arrival) at the end of legs j..k."""
    dist, held = 0.0, 0.0
    for m in range(j, k + 1):
        dist += d[m]
        yield dist, held, arrival_plan[m + 1]
        held += holds[m + 1]


def _check_separation(stops: list[_Stop], enc: _Encoded, d_min: float, err_abs_m: float):
    """Separation over the whole flight, planned geometry and decoded positions.

    Returns the planned minimum (m), where it is (text) and the decoded minimum (m).
    """
    ref_lat, ref_lon, ref_h = enc.ref_lat[:-1, None], enc.ref_lon[:-1, None], enc.ref_h[:-1, None]
    start_local = local_delta_enu(enc.lat_q[:-1], enc.lon_q[:-1], enc.h_q[:-1], ref_lat, ref_lon, ref_h)
    end_local = local_delta_enu(enc.lat_q[1:], enc.lon_q[1:], enc.h_q[1:], ref_lat, ref_lon, ref_h)
    dist_p, _s, iu, ju = pair_approaches(enc.offs[:-1], enc.offs[1:])  # all legs at once: (M-1, P)
    dist_d = pair_approaches(start_local, end_local)[0]
    leg, pair = np.unravel_index(np.argmin(dist_p), dist_p.shape)
    planned_min = float(dist_p[leg, pair])
    planned_where = (f"{_uav(int(iu[pair]))} and {_uav(int(ju[pair]))} on leg {leg} ({stops[leg].kind.value} -> "
                     f"{stops[leg + 1].kind.value}, cell {stops[leg + 1].cell})")
    decoded_min = float(dist_d.min())
    if planned_min < d_min - SEPARATION_SLACK_M or decoded_min < d_min - 2 * err_abs_m - SEPARATION_SLACK_M:
        raise MissionError(f"separation: {planned_where}: {planned_min:.3f} m planned, {decoded_min:.3f} m decoded, "
                           f"minimum {d_min:g} m")
    return planned_min, planned_where, decoded_min


def _decoded_offsets(enc: "_Encoded") -> np.ndarray:
    """(M, N, 3): every stop's decoded positions (int32 deg*1e7, the kept altitude) in the stop's local ENU."""
    return local_delta_enu(enc.lat_q, enc.lon_q, enc.h_q, enc.ref_lat[:, None], enc.ref_lon[:, None],
                           enc.ref_h[:, None])


def _held_encoded(plan: Plan, scenario: Scenario, stops: list[_Stop], slots: list, decoded: np.ndarray):
    """Per cell, the held segment's Pd with the decoded formations (entry, middle, exit)."""
    entry = {s.cell: j for j, s in enumerate(stops) if s.kind is StopKind.ENTRY}
    exit_ = {s.cell: j for j, s in enumerate(stops) if s.kind is StopKind.EXIT}
    ends = [(decoded[entry[k]], 0.5 * (decoded[entry[k]] + decoded[exit_[k]]), decoded[exit_[k]])
            for k in range(len(plan.cells))]
    bits = [np.asarray(c.phase_bits)[np.asarray(slots[k])] for k, c in enumerate(plan.cells)]
    return encoded_held_pd(plan, scenario, ends, bits)


def _change_exposures(plan: Plan, scenario: Scenario, stops: list[_Stop], slots: list,
                      decoded: np.ndarray | None = None) -> tuple[ChangeExposure, ...]:
    """Everything flown outside the held segments, as the radars see it: the forming (start to
    cell 0's entry), each change (exit of cell k to entry of cell k + 1), the landing; with the
    decoded offsets (``decoded`` (M, N, 3), :func:`_decoded_offsets`) where given, the planned ones
    otherwise (the vehicles fly the decoded ones: at 3 GHz their changes were seen 4x more)."""
    offsets = [s.offsets for s in stops] if decoded is None else list(decoded)
    n = plan.uav_count
    bits = [np.asarray(c.phase_bits)[np.asarray(slots[k])] for k, c in enumerate(plan.cells)]
    pads = np.zeros(n, dtype=np.int8)
    entry = {s.cell: j for j, s in enumerate(stops) if s.kind is StopKind.ENTRY}
    exit_ = {s.cell: j for j, s in enumerate(stops) if s.kind is StopKind.EXIT}
    last = len(plan.cells) - 1

    def legs(j0: int, j1: int, b0, b1) -> list[Leg]:
        both = np.stack([b0, b1])
        return [Leg(np.array([*stops[j - 1].ref_en, stops[j - 1].ref_h]), np.array([*stops[j].ref_en, stops[j].ref_h]),
                    offsets[j - 1], offsets[j], stops[j].duration_s, both) for j in range(j0 + 1, j1 + 1)]

    out = [change_exposure(legs(0, entry[0], pads, bits[0]), scenario, label=f"forming {_cell_label(plan, 0)}",
                           from_cell=-1, to_cell=0)]
    for k in range(last):
        out.append(change_exposure(legs(exit_[k], entry[k + 1], bits[k], bits[k + 1]), scenario,
                                   label=f"{_cell_label(plan, k)} -> {_cell_label(plan, k + 1)}", from_cell=k,
                                   to_cell=k + 1))
    out.append(change_exposure(legs(exit_[last], len(stops) - 1, bits[last], pads), scenario,
                               label=f"landing from {_cell_label(plan, last)}", from_cell=last, to_cell=-1))
    return tuple(out)


def _timeline(stops: list[_Stop], leg_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arrival and departure time of every stop, s (t = 0: end of the take-off hover hold)."""
    arrival = np.zeros(len(stops))
    departure = np.zeros(len(stops))
    departure[0] = 0.0  # t = 0: end of the take-off hover hold (the synchronized start)
    arrival[0] = -stops[0].hold_s
    for j in range(1, len(stops)):
        arrival[j] = departure[j - 1] + leg_t[j - 1]
        departure[j] = arrival[j] + stops[j].hold_s
    return arrival, departure


@dataclass(frozen=True)
class _Flight:
    """What every UAV's mission is emitted from."""

    stops: list
    enc: _Encoded
    commanded: np.ndarray  # (M-1, N) float32 ground speeds, m/s
    realized: np.ndarray  # (M-1, N) leg durations, s
    arrival: np.ndarray  # (M,) s
    departure: np.ndarray  # (M,) s
    slots: list  # per cell: slots[k][i] is UAV i's slot
    speed_items: np.ndarray  # (M-1, N) bool: the leg has its own DO_CHANGE_SPEED


def _append(items: list[MissionItem], **fields) -> None:
    items.append(MissionItem(seq=len(items), **fields))


def _uav_mission(i: int, plan: Plan, scenario: Scenario, opts: MissionOptions, flight: _Flight) -> Mission:
    """UAV ``i``'s items: take-off, the synchronized legs, land or RTL; its held segments and metadata."""
    stops, enc = flight.stops, flight.enc
    x, y, z = enc.x, enc.y, enc.z
    acc_r = _f32(scenario.vehicle.acceptance_radius_m)
    holds = [_f32(s_.hold_s) for s_ in stops]
    speed_cmd, wp_cmd = int(MavCmd.DO_CHANGE_SPEED), int(MavCmd.NAV_WAYPOINT)
    mission_frame, rel_frame = int(MavFrame.MISSION), int(MavFrame.GLOBAL_RELATIVE_ALT_INT)
    ground = float(SPEED_TYPE_GROUND)
    start_utc = opts.start_utc
    items: list[MissionItem] = []
    if opts.autopilot is Autopilot.ARDUPILOT:
        _append(items, command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_INT, x=int(x[0, i]), y=int(y[0, i]),
                z=_f32(enc.home_h))
    _append(items, command=MavCmd.NAV_TAKEOFF, current=1, x=int(x[0, i]), y=int(y[0, i]), z=float(z[0, i]))
    seqs = []
    _append(items, command=MavCmd.NAV_WAYPOINT, param1=_f32(stops[0].hold_s), param2=_f32(acc_r),
            x=int(x[0, i]), y=int(y[0, i]), z=float(z[0, i]))
    seqs.append(items[-1].seq)
    if start_utc is not None:
        _append(items, command=MavCmd.NAV_DELAY, frame=MavFrame.MISSION, param1=-1.0, param2=float(start_utc.hour),
                param3=float(start_utc.minute), param4=float(start_utc.second))
    xs, ys, zs, vs = x[:, i].tolist(), y[:, i].tolist(), z[:, i].tolist(), flight.commanded[:, i].tolist()
    own = flight.speed_items[:, i].tolist()
    seq = len(items)
    for j in range(1, len(stops)):  # positional MissionItem fields: the hot loop of generation
        if own[j - 1]:
            items.append(MissionItem(seq, speed_cmd, mission_frame, 0, 1, ground, vs[j - 1], -1.0, 0.0, 0, 0, 0.0))
            seq += 1
        items.append(MissionItem(seq, wp_cmd, rel_frame, 0, 1, holds[j], acc_r, 0.0, 0.0, xs[j], ys[j], zs[j]))
        seqs.append(seq)
        seq += 1
    if opts.final is FinalAction.LAND:
        _append(items, command=MavCmd.NAV_LAND, x=int(x[-1, i]), y=int(y[-1, i]), z=0.0)
    else:
        _append(items, command=MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION)
    entry_of = {s.cell: j for j, s in enumerate(stops) if s.kind in (StopKind.STAGING, StopKind.ENTRY)}
    exit_of = {s.cell: j for j, s in enumerate(stops) if s.kind is StopKind.EXIT}
    uav_slots = tuple(int(flight.slots[k][i]) for k in range(len(plan.cells)))
    arrival = flight.arrival
    segments = tuple(
        HeldSegment(cell=k, slot=uav_slots[k], entry_seq=seqs[entry_of[k]], exit_seq=seqs[exit_of[k]],
                    t_entry_s=float(arrival[entry_of[k]]), t_exit_s=float(arrival[exit_of[k]]))
        for k in range(len(plan.cells))
    )
    metadata = {
        "scenario": plan.scenario_name,
        "start": "t = 0 at the end of the take-off hover hold"
        + (f", NAV_DELAY until {start_utc.isoformat()} UTC" if start_utc else ", all vehicles started together"),
        "speed_type": "ground speed (horizontal), m/s",
        "waypoint_seqs": seqs,
        "waypoint_kinds": [s.kind.value for s in stops],
        "waypoint_cells": [s.cell for s in stops],
        "arrival_s": [float(t) for t in arrival],
        "departure_s": [float(t) for t in flight.departure],
        "leg_speeds_m_s": [float(s_) for s_ in flight.commanded[:, i]],
        "final": opts.final.value,
    }
    return Mission(
        uav=i, sysid=opts.sysid_base + i, autopilot=opts.autopilot, items=tuple(items),
        home_lat_deg=float(enc.lat_q[0, i]), home_lon_deg=float(enc.lon_q[0, i]), home_alt_m=_f32(enc.home_h),
        leg_times_s=tuple(float(t) for t in flight.realized[:, i]), slots=uav_slots, segments=segments,
        metadata=metadata,
    )


# The fence lies beyond where any vehicle can stop from its top speed, plus this: a vehicle that
# overshoots a waypoint (the abort's level leg to its pad, braking at 15 m/s) stays inside it.
FENCE_STOP_MARGIN_M = 10.0


def _stopping_distance_m(scenario: Scenario) -> float:
    """``v^2 / (2 a)`` at the vehicle's top horizontal speed and acceleration (m)."""
    v = scenario.vehicle
    return v.max_horizontal_speed_m_s ** 2 / (2.0 * v.max_accel_m_s2)
