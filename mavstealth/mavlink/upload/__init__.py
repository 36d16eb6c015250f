"""Upload a fleet's missions: :func:`upload_fleet` with the pymavlink or the MAVSDK backend.

:mod:`.types` holds what both backends share; :mod:`.pymavlink_backend` and
:mod:`.mavsdk_backend` do the work (MAVSDK is imported only when asked for).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

from mavstealth.mavlink.fleet import Fleet
from mavstealth.model.errors import FleetError, LinkError
from mavstealth.mavlink.upload.pymavlink_backend import upload_fleet_pymavlink
from mavstealth.mavlink.upload.types import (Backend, ParamCheck, Phase, ProgressCallback, UploadOptions,
                                             UploadReport, VehicleResult, pair_missions)
from mavstealth.model.mission_item import Mission

__all__ = ["Backend", "ParamCheck", "Phase", "ProgressCallback", "UploadOptions", "UploadReport", "VehicleResult",
           "pair_missions", "upload_fleet"]


def upload_fleet(missions: Sequence[Mission], fleet: Fleet, options: UploadOptions = UploadOptions(),
                 progress: ProgressCallback | None = None) -> UploadReport:
    """Upload, verify and optionally start every mission on its vehicle, all in parallel."""
    pairs = pair_missions(missions, fleet)
    if options.backend is Backend.MAVSDK:
        auto = [e.vehicle for _, e in pairs if e.sysid_auto]
        if auto:
            raise FleetError(f"{auto[0]}.sysid", "auto", "the sysid from the heartbeat needs the pymavlink "
                             "backend (MAVSDK picks systems by sysid)", fleet.source or None)
        if options.set_params or options.record_s:
            raise LinkError("--set-params and --record need the pymavlink backend")
        from mavstealth.mavlink.upload.mavsdk_backend import upload_fleet_mavsdk
        report = upload_fleet_mavsdk(pairs, options, progress)
        if options.param_check is ParamCheck.AUTO:  # MAVSDK's raw parameter access is not used here
            note = "flight parameters not checked (MAVSDK backend; --backend pymavlink checks them)"
            report = dataclasses.replace(report, results=tuple(
                dataclasses.replace(r, notes=r.notes + (note,)) for r in report.results))
        return report
    return upload_fleet_pymavlink(pairs, options, progress)
