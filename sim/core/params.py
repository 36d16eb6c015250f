"""Every parameter of the built-in multirotor sim, in one place, each with its unit.

:class:`VehicleParams` is the scenario's :class:`~mavstealth.model.scenario.Vehicle` (the airframe
limits of its ``[vehicle]`` table, same fields and defaults, inherited) plus the
autopilot's navigation defaults the mission items do not set (climb, descent and landing
speeds, as ArduCopter's ``WPNAV_SPEED_UP``/``WPNAV_SPEED_DN``/``LAND_SPEED``) and the gains of
the position controller. Build it with :meth:`VehicleParams.from_scenario`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from mavstealth.model.scenario import Vehicle

from sim.core.navigator import ArduCopterParams, Navigator


_OPTIONAL_ENDURANCE = ("endurance_min", "battery_capacity_mah", "battery_voltage_v", "hover_power_w")


@dataclass(frozen=True)
class VehicleParams(Vehicle):
    """Multirotor limits, autopilot defaults and controller gains (SI units).

    The first fields are :class:`~mavstealth.model.scenario.Vehicle`'s (the endurance ones may be
    None: the scenario states no endurance; ``battery_reserve_fraction`` in [0, 1)).

    Attributes
    ----------
    max_horizontal_speed_m_s, max_vertical_speed_m_s : float
        Airframe speed limits: the velocity command is clipped to them (horizontal norm, vertical
        magnitude).
    max_accel_m_s2 : float
        Limit of the commanded acceleration (3D norm).
    velocity_time_constant_s : float
        First-order response of the velocity loop: ``dv/dt = (v_cmd - v) / tau``.
    acceptance_radius_m : float
        Waypoint acceptance radius used when a NAV_WAYPOINT's param2 is 0.
    takeoff_altitude_m : float
        Take-off altitude used when a NAV_TAKEOFF has no altitude (z <= 0).
    cruise_speed_m_s : float
        Horizontal speed of legs before any DO_CHANGE_SPEED (ArduCopter ``WPNAV_SPEED``).
    climb_speed_m_s, descent_speed_m_s : float
        Vertical speed limit of navigation legs (``WPNAV_SPEED_UP``/``_DN``); from a scenario
        they are its ``max_vertical_speed_m_s``, which mission generation times legs with.
    takeoff_speed_m_s : float
        Climb speed of NAV_TAKEOFF (``PILOT_SPEED_UP``), below the airframe limit so that the
        take-off is tracked without saturation and ends on time.
    land_descent_speed_m_s : float
        Descent speed of NAV_LAND / RTL above ``land_final_altitude_m`` (``LAND_SPEED_HIGH``).
    land_speed_m_s : float
        Final descent speed below ``land_final_altitude_m`` (``LAND_SPEED``).
    land_final_altitude_m : float
        Height above the ground where the landing slows to ``land_speed_m_s``.
    landed_tolerance_m : float
        A landing vehicle is on the ground (disarmed, frozen) within this height of it.
    rtl_altitude_m : float
        Minimum height above home of the return leg of NAV_RETURN_TO_LAUNCH (``RTL_ALT``).
    position_gain_per_s : float
        Position error to velocity command gain ``K_p`` of the controller.
    integral_gain_per_s2 : float
        Integral gain ``K_i`` (removes the steady offset of a steady wind); >= 0.
    drag_per_s : float
        Linear drag of the airframe: the wind pushes with ``drag_per_s * wind_m_s`` (m/s^2).
    navigator : Navigator
        How mission legs become the reference: ``IDEAL`` (the planned timeline, the default) or
        ``ARDUCOPTER`` (ArduCopter's S-curve navigator, ``sim.core.navigator``; its speeds and
        limits are ``arducopter``'s, not ``cruise_speed_m_s`` / ``climb_speed_m_s`` / ...).
    arducopter : ArduCopterParams
        The autopilot parameters of the ``ARDUCOPTER`` navigator.
    """

    cruise_speed_m_s: float = 10.0
    climb_speed_m_s: float = 2.5
    descent_speed_m_s: float = 1.5
    takeoff_speed_m_s: float = 2.5
    land_descent_speed_m_s: float = 1.5
    land_speed_m_s: float = 0.5
    land_final_altitude_m: float = 10.0
    landed_tolerance_m: float = 0.05
    rtl_altitude_m: float = 15.0
    position_gain_per_s: float = 1.0
    integral_gain_per_s2: float = 0.1
    drag_per_s: float = 0.3
    navigator: Navigator = Navigator.IDEAL
    arducopter: ArduCopterParams = ArduCopterParams()

    def __post_init__(self):
        if not isinstance(self.navigator, Navigator):
            try:
                object.__setattr__(self, "navigator", Navigator(self.navigator))
            except ValueError:
                raise ValueError(f"VehicleParams.navigator = {self.navigator!r}: allowed "
                                 f"{', '.join(n.value for n in Navigator)}") from None
        if not isinstance(self.arducopter, ArduCopterParams):
            raise ValueError(f"VehicleParams.arducopter = {self.arducopter!r}: must be an ArduCopterParams")
        for f in fields(self):
            if f.name in ("navigator", "arducopter"):
                continue
            value = getattr(self, f.name)
            if f.name == "integral_gain_per_s2" and isinstance(value, (int, float)) and value == 0:
                continue
            if f.name in _OPTIONAL_ENDURANCE and value is None:
                continue  # the scenario states no endurance
            if f.name == "battery_reserve_fraction" and isinstance(value, (int, float)) and 0 <= value < 1:
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"VehicleParams.{f.name} = {value!r}: must be a finite number > 0")
        for name in ("climb_speed_m_s", "descent_speed_m_s", "takeoff_speed_m_s", "land_descent_speed_m_s",
                     "land_speed_m_s"):
            if getattr(self, name) > self.max_vertical_speed_m_s:
                raise ValueError(
                    f"VehicleParams.{name} = {getattr(self, name):g}: must not exceed "
                    f"max_vertical_speed_m_s = {self.max_vertical_speed_m_s:g}"
                )
        if self.integral_gain_per_s2 >= self.position_gain_per_s / self.velocity_time_constant_s:
            raise ValueError(
                f"VehicleParams.integral_gain_per_s2 = {self.integral_gain_per_s2:g}: must be below "
                f"position_gain_per_s / velocity_time_constant_s = "
                f"{self.position_gain_per_s / self.velocity_time_constant_s:g} (stability)"
            )
        if self.cruise_speed_m_s > self.max_horizontal_speed_m_s:
            raise ValueError(
                f"VehicleParams.cruise_speed_m_s = {self.cruise_speed_m_s:g}: must not exceed "
                f"max_horizontal_speed_m_s = {self.max_horizontal_speed_m_s:g}"
            )

    @classmethod
    def from_scenario(cls, scenario, **overrides) -> "VehicleParams":
        """Parameters from ``scenario.vehicle`` and ``scenario.swarm.cruise_speed_m_s``.

        The vertical navigation limits are the scenario's ``max_vertical_speed_m_s`` (as
        ``mavstealth.missions.build`` assumes when it times climbs); take-off climbs at half of it
        (at most 2.5 m/s) and landing descends at most at half of it; ``overrides`` replace any field.
        """
        v = scenario.vehicle
        d = cls()
        vz = v.max_vertical_speed_m_s
        values = {f.name: getattr(v, f.name) for f in fields(Vehicle)}
        values.update(
            cruise_speed_m_s=min(scenario.swarm.cruise_speed_m_s, v.max_horizontal_speed_m_s),
            climb_speed_m_s=vz,
            descent_speed_m_s=vz,
            takeoff_speed_m_s=min(d.takeoff_speed_m_s, 0.5 * vz),
            land_descent_speed_m_s=min(d.land_descent_speed_m_s, 0.5 * vz),
            land_speed_m_s=min(d.land_speed_m_s, vz),
        )
        values.update(overrides)
        return cls(**values)

    def with_(self, **changes) -> "VehicleParams":
        return replace(self, **changes)
