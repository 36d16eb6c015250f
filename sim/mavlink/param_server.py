"""The built-in sim vehicle's parameters: PARAM_REQUEST_READ / _LIST and PARAM_SET, by ArduCopter name.

:func:`vehicle_parameters` says what a sim vehicle with :class:`~sim.core.params.VehicleParams`
answers, consistently with how it flies:

* with the ``arducopter`` navigator, the navigator's own parameters
  (:class:`~sim.core.navigator.ArduCopterParams`, by ``ArduCopterParams.NAMES``);
* with the ``ideal`` navigator, the limits the ideal executor flies with: ``WP_SPD`` =
  ``cruise_speed_m_s``, ``WP_SPD_UP`` / ``WP_SPD_DN`` = ``climb_speed_m_s`` /
  ``descent_speed_m_s``, ``WP_ACC`` = ``max_accel_m_s2``, ``WP_RADIUS_M`` =
  ``acceptance_radius_m``, ``ATC_ANGLE_MAX`` = the lean angle whose speed cap is
  ``max_horizontal_speed_m_s`` (:func:`mavstealth.missions.autopilot_params.speed_cap_m_s`
  inverted); the rest ArduCopter's defaults;
* the fence, failsafe and battery parameters with ArduCopter 4.8's defaults
  (:data:`~mavstealth.missions.autopilot_params.ARDUCOPTER_SAFETY_DEFAULTS`): FENCE_ENABLE etc. are
  what the vehicle's fence enforcement (:meth:`sim.mavlink.endpoint.MavlinkVehicle._check_fence`) reads.

:class:`ParamServer` answers as ArduPilot does: a PARAM_VALUE per known name (unknown names are
not answered; with ``param_errors``, as ArduPilot 4.7+, answered with PARAM_ERROR
DOES_NOT_EXIST), PARAM_SET of a known name stores the float32 value and answers it. A value set
is what later reads return; the flight model keeps flying with its ``VehicleParams``.
"""

from __future__ import annotations

import struct

from mavstealth.missions.autopilot_params import ARDUCOPTER_SAFETY_DEFAULTS, speed_cap_m_s
from sim.core.navigator import ArduCopterParams, Navigator
from sim.core.params import VehicleParams

MAV_PARAM_TYPE_REAL32 = 9
MAV_PARAM_ERROR_DOES_NOT_EXIST = 1


def _lean_angle_deg(speed_m_s: float) -> float:
    """The angle whose :func:`speed_cap_m_s` is ``speed_m_s`` (linear), within (0, 80) deg."""
    a0, a1 = 30.0, 45.0
    v0, v1 = speed_cap_m_s(a0), speed_cap_m_s(a1)
    return min(79.0, max(1.0, a0 + (speed_m_s - v0) * (a1 - a0) / (v1 - v0)))


def vehicle_parameters(params: VehicleParams, system_id: int | None = None) -> dict[str, float]:
    """ArduCopter parameter values (by name, the parameter's unit) of a sim vehicle."""
    nav = params.arducopter
    values = {name: float(getattr(nav, attr)) for name, attr in ArduCopterParams.NAMES.items()}
    if params.navigator is not Navigator.ARDUCOPTER:
        values.update(WP_SPD=params.cruise_speed_m_s, WP_SPD_UP=params.climb_speed_m_s,
                      WP_SPD_DN=params.descent_speed_m_s, WP_ACC=params.max_accel_m_s2,
                      WP_RADIUS_M=params.acceptance_radius_m,
                      ATC_ANGLE_MAX=_lean_angle_deg(params.max_horizontal_speed_m_s))
    values.update(ARDUCOPTER_SAFETY_DEFAULTS)  # fence, failsafes, battery: ArduCopter's defaults until set
    if system_id is not None:
        values["MAV_SYSID"] = float(system_id)
    return {k: _f32(v) for k, v in values.items()}


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", float(v)))[0]


class ParamServer:
    """One vehicle's parameter table; :meth:`handle` returns the ``(message, fields)`` to send."""

    def __init__(self, system_id: int, component_id: int, values: dict[str, float], param_errors: bool = False):
        self.system_id = system_id
        self.param_errors = param_errors  # answer PARAM_ERROR to unknown names (ArduPilot 4.7+)
        self.component_id = component_id
        self.values = {k: _f32(v) for k, v in values.items()}
        self.names = list(self.values)

    def _value(self, name: str) -> tuple[str, dict]:
        return "PARAM_VALUE", dict(param_id=name.encode("ascii"), param_value=self.values[name],
                                   param_type=MAV_PARAM_TYPE_REAL32, param_count=len(self.names),
                                   param_index=self.names.index(name))

    def _error(self, msg, name: str) -> tuple[str, dict]:
        return "PARAM_ERROR", dict(target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(),
                                   param_id=name.encode("ascii"), param_index=-1,
                                   error=MAV_PARAM_ERROR_DOES_NOT_EXIST)

    def handle(self, msg) -> list[tuple[str, dict]]:
        if msg.target_system != self.system_id or msg.target_component not in (0, self.component_id):
            return []
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self._value(n) for n in self.names]
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                return [self._value(self.names[msg.param_index])] if msg.param_index < len(self.names) else []
            if name in self.values:
                return [self._value(name)]
            return [self._error(msg, name)] if self.param_errors else []
        if kind == "PARAM_SET" and name in self.values:
            self.values[name] = _f32(msg.param_value)
            return [self._value(name)]
        return []
