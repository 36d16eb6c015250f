"""The ArduCopter parameters a set of missions needs (kept here for the SITL harness's callers).

The derivation lives in the core, :mod:`mavstealth.missions.autopilot_params`, because the
uploader needs it too (``mavstealth upload`` checks the vehicle's values against the missions
and ``--set-params`` writes them); this module re-exports it. :func:`mission_params` here is
what a SITL instance boots with: the flight parameters and the fence and failsafe parameters
(:func:`~mavstealth.missions.autopilot_params.safety_params`), as ``upload --set-params`` writes
them, so that the upload's parameter check passes on a SITL vehicle started for the missions.
"""

from __future__ import annotations

from mavstealth.missions.autopilot_params import (  # noqa: F401  (re-exported)
    DEFAULT_ANGLE_MAX_DEG, DEFAULT_WP_SPD_DN_M_S, DEFAULT_WP_SPD_UP_M_S, MAX_ANGLE_MAX_DEG,
    OBSERVED_SPEED_AT_ANGLE, VERTICAL_MARGIN, SitlParam, flight_params, lean_angle_for_speed_deg, mission_params,
    safety_params,
)
