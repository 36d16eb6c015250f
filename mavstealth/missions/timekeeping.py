"""Time-keeping for the held segments: the time-parametrized track each UAV plays back onboard.

The waypoint mission stays the primary artefact. The track table names, per held segment,
only mission items and times: the geometry comes from the mission the vehicle holds (the entry
and exit waypoints, read onboard with ArduPilot's own conversion to the EKF origin), the times
from the plan. Onboard (``mavstealth/io/timekeeping_files.py`` writes the Lua script), each
UAV takes over in GUIDED when it starts the settle leg to the entry waypoint, blends from its
own state onto the schedule

    p(t) = p_entry + (p_exit - p_entry) * (t - t_entry) / (t_exit - t_entry)

during that leg, plays it with position and velocity targets until ``t_exit`` and hands back
to AUTO at the item after the exit. ``t`` is the fleet's shared clock: GPS time on real
vehicles, the synchronized start (each vehicle's switch to AUTO) in SITL, whose instances have
independent clocks.

Every UAV gets the same times, so the schedule must be one that every UAV can meet: the
planned times plus a fleet-wide delay for what the navigator flies more slowly than planned
(the take-off, the waypoint slow-downs of the formation changes). :class:`NavigatorDelays`
holds that budget; a vehicle that arrives early by up to a few seconds is absorbed by the blend
in the settle leg (it slows down less), one that arrives late cannot catch up at the held speed.
"""

from __future__ import annotations

from dataclasses import dataclass

from mavstealth.model.mission_item import Mission


class TimekeepingError(ValueError):
    """A mission cannot be given a time-keeping table."""


@dataclass(frozen=True)
class NavigatorDelays:
    """The fleet-wide lateness budget of the schedule (s), against the planned times.

    ``start_s`` is added to every held segment: the synchronized start to the first settle leg
    (take-off, staging, run-up, the first formation change). ``per_change_s`` is added once per
    formation change after the first segment (the vehicle leaves a held segment at 15 m/s and
    the navigator brakes to its stopping point), ``per_waypoint_s`` once per waypoint of each
    such change (the navigator slows down at every one).

    Defaults: ArduCopter 4.8.0-dev SITL with the parameters of ``sim.sitl.params`` on the
    shipped plan (docs/sitl.md, "Time-keeping").
    """

    start_s: float = 45.5
    per_change_s: float = 8.0
    per_waypoint_s: float = 3.2

    def __post_init__(self):
        for name in ("start_s", "per_change_s", "per_waypoint_s"):
            value = getattr(self, name)
            if not value == value or abs(value) > 1e5:
                raise TimekeepingError(f"{name} = {value!r}: must be a finite number of seconds")


@dataclass(frozen=True)
class HeldTrack:
    """One held segment's playback: mission items and schedule times (s, shared clock).

    ``entry_seq``/``exit_seq`` are the segment's waypoints (the vehicle is taken over while it
    flies to ``entry_seq``, the settle leg), ``resume_seq`` the item AUTO resumes at after the
    exit (the exit's next ``DO_CHANGE_SPEED``). ``t_entry_s``/``t_exit_s`` count from the epoch
    of the shared clock (the synchronized start).
    """

    cell: int
    entry_seq: int
    exit_seq: int
    resume_seq: int
    t_entry_s: float
    t_exit_s: float

    def __post_init__(self):
        if not 0 < self.entry_seq < self.exit_seq < self.resume_seq:
            raise TimekeepingError(f"cell {self.cell}: seqs entry {self.entry_seq}, "
                                   f"exit {self.exit_seq}, resume {self.resume_seq} must increase")
        if not 0 <= self.t_entry_s < self.t_exit_s:
            raise TimekeepingError(f"cell {self.cell}: t_entry_s {self.t_entry_s} and t_exit_s {self.t_exit_s} "
                                   "must satisfy 0 <= entry < exit")


@dataclass(frozen=True)
class TimekeepingTable:
    """The tracks of one UAV's mission, in flight order."""

    name: str
    sysid: int
    tracks: tuple[HeldTrack, ...]
    delays: NavigatorDelays


def _t0_from_start_s(mission: Mission) -> float:
    """Planned time (s) from the synchronized start to the plan's ``t = 0`` (the end of the
    take-off hover hold): the first waypoint's planned arrival is negative, its hold ends at 0."""
    arrival = mission.metadata.get("arrival_s") or [0.0]
    return max(0.0, -float(arrival[0]))


def track_table(mission: Mission, delays: NavigatorDelays | None = None, cells: int | None = None) -> TimekeepingTable:
    """The time-keeping table of ``mission``: one :class:`HeldTrack` per held segment.

    Parameters
    ----------
    mission : Mission
        With its held segments and ``waypoint_seqs`` metadata (``missions.build``).
    delays : NavigatorDelays, optional
        The lateness budget (default :class:`NavigatorDelays`).
    cells : int, optional
        Only the first ``cells`` held segments.

    Returns
    -------
    TimekeepingTable
    """
    delays = NavigatorDelays() if delays is None else delays
    seqs = list(mission.metadata.get("waypoint_seqs") or ())
    if not mission.segments or not seqs:
        raise TimekeepingError(f"{mission.name}: no held segments or waypoint seqs to keep time on")
    index = {s: j for j, s in enumerate(seqs)}
    t0 = _t0_from_start_s(mission)
    tracks = []
    delay = delays.start_s
    previous_exit = None
    for seg in mission.segments[:cells]:
        if seg.entry_seq not in index or seg.exit_seq not in index:
            raise TimekeepingError(f"{mission.name} cell {seg.cell}: entry {seg.entry_seq} / exit {seg.exit_seq} "
                                   "are not waypoints of the mission")
        j_entry, j_exit = index[seg.entry_seq], index[seg.exit_seq]
        if j_entry == 0 or j_exit != j_entry + 1:
            raise TimekeepingError(f"{mission.name} cell {seg.cell}: the held segment must be one leg after a settle leg")
        if previous_exit is not None:
            delay += delays.per_change_s + delays.per_waypoint_s * (j_entry - 1 - previous_exit)
        resume = seqs[j_exit + 1] - 1 if j_exit + 1 < len(seqs) else seg.exit_seq + 1
        tracks.append(HeldTrack(cell=seg.cell, entry_seq=seg.entry_seq,
                                exit_seq=seg.exit_seq, resume_seq=max(resume, seg.exit_seq + 1),
                                t_entry_s=t0 + seg.t_entry_s + delay,
                                t_exit_s=t0 + seg.t_exit_s + delay))
        previous_exit = j_exit
    return TimekeepingTable(name=mission.name, sysid=mission.sysid, tracks=tuple(tracks), delays=delays)


MS_PER_WEEK = 604_800_000


@dataclass(frozen=True)
class GpsEpoch:
    """The fleet's common epoch: the next whole ``period_s`` GPS boundary at least ``lead_s``
    after the vehicle sees the switch to AUTO, standing for schedule time ``t = lead_s +
    period_s / 2`` (the expected lead; every vehicle that picks the same boundary has the same
    schedule, off the navigator's by at most ``period_s / 2``, which the settle-leg blend takes).

    Why derived, not given: every vehicle applies the same rule to its own GPS time, so nothing
    has to be sent before ``MISSION_START`` (a ground-set epoch would need ``SCR_USERn``
    parameters written within seconds of the start, and a float32 cannot hold ms of week), and
    a vehicle without the script ignores it. The price is the boundary: two vehicles whose
    ``AUTO + lead_s`` fall on either side of one pick epochs ``period_s`` apart, so ``lead_s``
    must exceed the start spread plus the scripts' lateness in seeing AUTO (measured 1-140 ms
    and 0.3-8.8 ms; 1 s leaves a wide margin) and the ground side must send ``MISSION_START``
    so that ``AUTO + lead_s`` is away from a boundary (:func:`start_wait_ms`).
    """

    period_s: int = 2
    lead_s: int = 1

    def __post_init__(self):
        for name in ("period_s", "lead_s"):
            value = getattr(self, name)
            if not isinstance(value, int) or not 1 <= value <= 60:
                raise TimekeepingError(f"{name} = {value!r}: must be a whole number of seconds in 1..60")

    @property
    def schedule_ms(self) -> int:
        """Schedule time (ms from the nominal start) that the epoch stands for."""
        return 1000 * self.lead_s + 500 * self.period_s


def gps_epoch(week: int, ms_of_week: int, epoch: GpsEpoch | None = None) -> tuple[int, int]:
    """The epoch (GPS week, ms of week) that a script seeing AUTO at ``(week, ms_of_week)``
    takes: the first multiple of ``period_s`` at or after ``ms_of_week + lead_s`` (exact
    integers; the week rolls over at 604 800 000 ms). The same rule as the Lua script's."""
    epoch = GpsEpoch() if epoch is None else epoch
    if not (isinstance(week, int) and isinstance(ms_of_week, int) and week >= 0 and 0 <= ms_of_week < MS_PER_WEEK):
        raise TimekeepingError(f"GPS time week {week!r} ms {ms_of_week!r}: must be integers, 0 <= ms < {MS_PER_WEEK}")
    n = 1000 * epoch.period_s
    e = -(-(ms_of_week + 1000 * epoch.lead_s) // n) * n
    if e >= MS_PER_WEEK:
        return week + 1, e - MS_PER_WEEK
    return week, e


def start_wait_ms(ms_of_week: int, spread_ms: int, epoch: GpsEpoch | None = None) -> int:
    """How long (ms) the ground side waits before ``MISSION_START``, sent at GPS ``ms_of_week``,
    so that every vehicle's ``AUTO + lead_s`` within ``[0, spread_ms]`` after it falls inside
    one period, at least ``spread_ms`` clear of either boundary (0: send now). Exact integers."""
    epoch = GpsEpoch() if epoch is None else epoch
    n = 1000 * epoch.period_s
    if not (0 <= spread_ms and 3 * spread_ms < n):
        raise TimekeepingError(f"spread {spread_ms} ms: must be >= 0 and below a third of the {n} ms period")
    phase = (ms_of_week + 1000 * epoch.lead_s) % n
    if spread_ms <= phase <= n - 2 * spread_ms:
        return 0
    return (spread_ms - phase) % n


def start_aim_wait_ms(ms_of_week: int, epoch: GpsEpoch | None = None) -> int:
    """How long (ms) the ground side waits before ``MISSION_START``, sent at GPS ``ms_of_week``,
    so that ``AUTO + lead_s`` falls in the middle quarter of the period (0: it does now; else the
    wait to the middle). The time-keeping's start gate refuses a vehicle whose own ``AUTO +
    lead_s`` is outside the middle half: its start is then more than ``period_s / 8`` off the
    ground's aim, skewed against the fleet. Exact integers; the aimed phases are also clear of a
    boundary by ``period_s * 3 / 8`` (:func:`start_wait_ms`'s guarantee with that spread)."""
    epoch = GpsEpoch() if epoch is None else epoch
    if not (isinstance(ms_of_week, int) and 0 <= ms_of_week < MS_PER_WEEK):
        raise TimekeepingError(f"ms_of_week {ms_of_week!r}: must be an integer, 0 <= ms < {MS_PER_WEEK}")
    n = 1000 * epoch.period_s
    phase = (ms_of_week + 1000 * epoch.lead_s) % n
    if n // 2 - n // 8 <= phase <= n // 2 + n // 8:
        return 0
    return (n // 2 - phase) % n


GPS_UNIX_OFFSET_MS = 315_964_800_000  # 1980-01-06T00:00:00Z in UNIX ms
GPS_LEAP_S = 18  # GPS - UTC since 2017-01-01 (no leap second announced since)


def gps_time_from_unix_ms(unix_ms: int, leap_s: int = GPS_LEAP_S) -> tuple[int, int]:
    """GPS (week, ms of week) of a UTC instant given as integer UNIX milliseconds (exact)."""
    g = unix_ms - GPS_UNIX_OFFSET_MS + 1000 * leap_s
    if not isinstance(unix_ms, int) or g < 0:
        raise TimekeepingError(f"unix_ms {unix_ms!r}: must be an integer after the GPS epoch")
    return g // MS_PER_WEEK, g % MS_PER_WEEK
