"""The missions stage's plan for the off-nominal: skew/lag margins and the abort plan, added to a
:class:`~mavstealth.missions.build.MissionReport` (each mission's ``metadata["margins"]``).

The abort's altitude layers lie above everything the formation flies (one layer per UAV, up to
N layer spacings above the band), so the geofence's ceiling is raised over the highest layer: a
ceiling only over the planned flight made every vehicle brake at the fence on its way to its
layer and never come home (the abort flown on sim vehicles)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mavstealth.missions.escape import plan_abort
from mavstealth.missions.fence import DEFAULT_CEILING_MARGIN_M
from mavstealth.missions.margins import mission_margins
from mavstealth.missions.planned_track import planned_track
from mavstealth.model.scenario import Scenario
from mavstealth.physics.geodesy import decode_deg_e7


def add_contingency(report, scenario: Scenario):
    """``report`` with ``margins`` and ``abort`` set and every mission's ``metadata["margins"]``."""
    o = scenario.origin
    track = planned_track(report.missions, (o.lat_deg, o.lon_deg, o.alt_m))
    margins = mission_margins(track, scenario.swarm.min_separation_m)
    pads = []
    for m in report.missions:
        takeoff = next(it for it in m.items if int(it.command) == 22)  # MAV_CMD_NAV_TAKEOFF: the launch pad
        pads.append((float(decode_deg_e7(takeoff.x)), float(decode_deg_e7(takeoff.y))))
    bounds = [margins.uav_bound_s(i) for i in range(len(report.missions))]
    abort = plan_abort(track, scenario, [m.sysid for m in report.missions], np.array(pads), bounds)
    ceiling_m = round(max(abort.layers_m) + DEFAULT_CEILING_MARGIN_M, 2)
    missions = tuple(
        replace(m, fence=_over(m.fence, ceiling_m),
                metadata={**m.metadata, "margins": margins.uav_dict(i), "escape_layer_m": abort.layers_m[i]})
        for i, m in enumerate(report.missions))
    return replace(report, missions=missions, margins=margins, abort=abort)


def _over(fence, ceiling_m: float):
    """The fence with its ceiling at least ``ceiling_m`` (None: no fence)."""
    return fence if fence is None or fence.alt_max_m >= ceiling_m else replace(fence, alt_max_m=ceiling_m)
