"""The ArduCopter parameters a set of missions needs (kept here for the SITL harness's callers).

The derivation lives in the core, :mod:`mavstealth.missions.autopilot_params`, because the
uploader needs it too (``mavstealth upload`` checks the vehicle's values against the missions
and ``--set-params`` writes them); this module re-exports it.
"""

from __future__ import annotations

from mavstealth.missions.autopilot_params import (  # noqa: F401  (re-exported)
    DEFAULT_ANGLE_MAX_DEG, DEFAULT_WP_SPD_DN_M_S, DEFAULT_WP_SPD_UP_M_S, MAX_ANGLE_MAX_DEG,
    OBSERVED_SPEED_AT_ANGLE, VERTICAL_MARGIN, SitlParam, lean_angle_for_speed_deg, mission_params,
)
