"""How long each mission flies from take-off to landing, against the battery (no I/O).

The missions put ``t = 0`` at the end of the take-off hover hold; what the battery must also
carry is the take-off before it and the landing after the last formation waypoint:

* take-off: the climb of the NAV_TAKEOFF at the take-off speed (half the scenario's vertical
  limit, at most 2.5 m/s: ``PILOT_SPEED_UP``, as the built-in sim climbs), then the hover hold
  (``arrival_s[0]`` is minus that hold);
* the formation legs: ``arrival_s[-1]`` of the mission's metadata;
* the landing: from the last waypoint's altitude at the landing descent speed (half the
  vertical limit, at most 1.5 m/s: ``LAND_SPEED_HIGH``) down to 10 m, then 0.5 m/s
  (``LAND_SPEED``), as ArduCopter and the built-in sim land.

ArduCopter flies the missions longer than planned: its navigator slows down at every waypoint
and brakes at the end of every formation change. On SITL (``tests/bench/bench_sitl_flyable.py``,
the flyable scenario's uav-01..03 from take-off to landing, x10) they flew 16.6-16.7 min against
14.7 planned (+13 %), without the time-keeping; with it every held segment is flown at the
schedule's time, the planned one plus the fleet's lateness budget
(:class:`~mavstealth.missions.timekeeping.NavigatorDelays`), 3.5 min (+24 %) at the last exit
there. :func:`autopilot_late_s` is that budget for ArduPilot missions (the longer of the two), and
:func:`fleet_endurance` counts it against the battery (``flight_s`` = planned + late).

The battery: :attr:`~mavstealth.model.scenario.Vehicle.endurance_s` (the scenario's
``endurance_min``, or its battery's energy over the power drawn in flight), of which
``battery_reserve_fraction`` must be left at the landing. The flight is timed at the power
drawn in hover, which is the bound a multirotor at cruise speeds below ~15 m/s stays near
(the power of forward flight falls below hover's up to the minimum-power speed).
"""

from __future__ import annotations

from dataclasses import dataclass

from mavstealth.model.mission_item import Autopilot, MavCmd, Mission
from mavstealth.model.scenario import Vehicle, battery_endurance_s

LAND_FINAL_ALT_M = 10.0
LAND_FINAL_SPEED_M_S = 0.5
TAKEOFF_SPEED_MAX_M_S = 2.5
LAND_SPEED_MAX_M_S = 1.5


def flight_time_s(mission: Mission, vehicle: Vehicle) -> float:
    """Seconds from lift-off to touch-down of ``mission`` (see the module docstring).

    A mission without the missions stage's timing (``metadata["arrival_s"]``) is timed by its
    leg times alone.
    """
    vz = vehicle.max_vertical_speed_m_s
    up = min(TAKEOFF_SPEED_MAX_M_S, 0.5 * vz)
    down = min(LAND_SPEED_MAX_M_S, 0.5 * vz)
    arrival = mission.metadata.get("arrival_s") or [0.0, sum(mission.leg_times_s)]
    takeoff = next((it for it in mission.items if int(it.command) == int(MavCmd.NAV_TAKEOFF)), None)
    climb_s = (float(takeoff.z) / up) if takeoff is not None and takeoff.z > 0 else 0.0
    hold_s = max(0.0, -float(arrival[0]))
    wps = [it for it in mission.items if int(it.command) == int(MavCmd.NAV_WAYPOINT) and int(it.frame) in (3, 6)]
    last_alt = float(wps[-1].z) if wps else 0.0
    land_s = max(0.0, last_alt - LAND_FINAL_ALT_M) / down + min(last_alt, LAND_FINAL_ALT_M) / LAND_FINAL_SPEED_M_S
    return climb_s + hold_s + float(arrival[-1]) + land_s


def autopilot_late_s(mission: Mission) -> float:
    """Seconds ``mission`` flies longer than planned on its autopilot (module docstring): for an
    ArduPilot mission with held segments the time-keeping's lateness budget at the last exit, else 0."""
    from mavstealth.missions.timekeeping import TimekeepingError, track_table

    if mission.autopilot is not Autopilot.ARDUPILOT or not mission.segments:
        return 0.0
    try:
        table = track_table(mission)
    except TimekeepingError:
        return 0.0
    last = table.tracks[-1]
    planned = next(s for s in mission.segments if s.cell == last.cell)
    return max(0.0, float(last.t_exit_s - planned.t_exit_s))


@dataclass(frozen=True)
class Endurance:
    """The fleet's longest flight against the battery.

    ``flight_s`` the longest take-off-to-landing time over the missions (``uav`` names it);
    ``endurance_s`` the flight time on a full battery and ``usable_s`` what is left before the
    reserve (None: the scenario states no endurance).
    """

    flight_s: float
    uav: str
    endurance_s: float | None
    usable_s: float | None
    reserve_fraction: float
    late_s: float = 0.0  # of flight_s: the autopilot's lateness (autopilot_late_s)

    @property
    def ok(self) -> bool | None:
        """True when the flight ends before the reserve; None when no endurance is stated."""
        return None if self.usable_s is None else self.flight_s <= self.usable_s

    def text(self) -> str:
        """One line: the duration against the endurance."""
        late = f", {self.late_s / 60:.1f} min of it ArduCopter's lateness" if self.late_s > 0 else ""
        flight = f"mission {self.flight_s / 60:.1f} min from take-off to landing ({self.uav}{late})"
        if self.usable_s is None:
            return flight + "; endurance not stated in the scenario ([vehicle] endurance_min or battery_*)"
        verdict = "fits" if self.ok else "DOES NOT FIT"
        return (f"{flight} against {self.endurance_s / 60:.1f} min of endurance, "
                f"{self.usable_s / 60:.1f} min before the {100 * self.reserve_fraction:.0f} % reserve: {verdict}"
                + ("" if self.ok else f" ({(self.flight_s - self.usable_s) / 60:.1f} min too long)"))

    def to_dict(self) -> dict:
        return {"flight_s": self.flight_s, "uav": self.uav, "endurance_s": self.endurance_s,
                "usable_s": self.usable_s, "reserve_fraction": self.reserve_fraction, "late_s": self.late_s,
                "ok": self.ok}


def fleet_endurance(missions, vehicle: Vehicle) -> Endurance:
    """The longest flight of ``missions`` against ``vehicle``'s battery."""
    times = [(flight_time_s(m, vehicle) + autopilot_late_s(m), m.name, autopilot_late_s(m)) for m in missions]
    flight, uav, late = max(times)
    return Endurance(flight, uav, vehicle.endurance_s, vehicle.usable_s, vehicle.battery_reserve_fraction, late)


def vehicle_usable_s(metadata_endurance: dict, batt_capacity_mah: float | None) -> tuple[float | None, str]:
    """Seconds before the reserve with the vehicle's own ``BATT_CAPACITY`` (mAh) where it has one.

    ``metadata_endurance`` is a mission's ``metadata["endurance"]``; the vehicle's capacity
    replaces the scenario's when the scenario states the battery's voltage and the power drawn
    (``battery_voltage_v``, ``hover_power_w``). Returns (seconds or None, where the figure came from).
    """
    reserve = float(metadata_endurance.get("reserve_fraction", 0.2))
    volts, power = metadata_endurance.get("battery_voltage_v"), metadata_endurance.get("hover_power_w")
    if batt_capacity_mah and batt_capacity_mah > 0 and volts and power:
        e = battery_endurance_s(batt_capacity_mah, volts, power)
        return e * (1 - reserve), (f"BATT_CAPACITY {batt_capacity_mah:g} mAh at {volts:g} V and {power:g} W: "
                                   f"{e / 60:.1f} min, {(1 - reserve) * e / 60:.1f} min before the "
                                   f"{100 * reserve:.0f} % reserve")
    usable = metadata_endurance.get("usable_s")
    if usable is None:
        return None, "no endurance stated"
    return float(usable), (f"the scenario's {float(metadata_endurance['endurance_s']) / 60:.1f} min of endurance, "
                           f"{float(usable) / 60:.1f} min before the {100 * reserve:.0f} % reserve")
