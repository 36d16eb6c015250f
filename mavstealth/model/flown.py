"""A flown log: what each vehicle reported during a real (or SITL) flight, on one clock.

:class:`FlownLog` is what ``mavstealth check DIR --flown RUN.mcap`` checks
(:func:`sim.core.flown.check_flown`): per vehicle its reported positions (WGS84) at times on the
recording ground station's clock, the times its mission items were reached, what its onboard
time-keeping reported about the held segments it flew (in GUIDED, where no mission item is
reached) and its flight-mode changes. The readers (``mavstealth.runlog.flown``: the run log's
MAVLink frames; ``mavstealth.io.dataflash``: SITL's ``.BIN`` logs) build it; the check does not
know where it came from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# the time-keeping script's MSTK events (mavstealth.io.timekeeping_files), by their number
HELD_EVENTS = ("epoch", "takeover", "entry", "exit", "abort")
# ArduCopter custom_mode numbers of the modes the review names
COPTER_MODES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND",
                16: "POSHOLD", 17: "BRAKE"}


@dataclass(frozen=True)
class FlownVehicle:
    """One vehicle of a flown log.

    Attributes
    ----------
    name : str
        The mission's name (``uav-01`` ...).
    t_s : ndarray, shape (M,)
        Sample times (s, the log's clock, increasing).
    lat_deg, lon_deg, alt_m : ndarray, shape (M,)
        Reported position; ``alt_m`` is taken as the height of the sim's frame (relative errors
        do not depend on a common offset).
    reached : tuple of (t_s, seq)
        When each mission item was reached (MISSION_ITEM_REACHED), in time order.
    held : tuple of (t_s, cell, event)
        The onboard time-keeping's own events (``MSTK``: from the ``.BIN`` or forwarded as
        NAMED_VALUE_FLOAT ``MSTK<ev>``), ``event`` one of :data:`HELD_EVENTS`, in time order.
    modes : tuple of (t_s, mode)
        Flight-mode changes (ArduCopter ``custom_mode`` names such as ``AUTO``, ``GUIDED``; the
        number as text when unknown), the first entry the mode at the start of the log.
    """

    name: str
    t_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    reached: tuple[tuple[float, int], ...] = ()
    held: tuple[tuple[float, int, str], ...] = ()
    modes: tuple[tuple[float, str], ...] = ()

    def __post_init__(self):
        n = len(self.t_s)
        for field in ("lat_deg", "lon_deg", "alt_m"):
            if len(getattr(self, field)) != n:
                raise ValueError(f"{self.name}: {field} has {len(getattr(self, field))} samples, t_s {n}")
        if n > 1 and not np.all(np.diff(self.t_s) > 0):
            raise ValueError(f"{self.name}: t_s must increase")
        for _t, _cell, ev in self.held:
            if ev not in HELD_EVENTS:
                raise ValueError(f"{self.name}: held event {ev!r}: must be one of {', '.join(HELD_EVENTS)}")


@dataclass(frozen=True)
class FlownLog:
    """The vehicles of one flight and where the log came from (``source``, for reports).

    ``vehicle_s_per_s`` and ``wall_s_per_s`` turn a span of the log's clock into the vehicles'
    own time (their boot clocks, which run fast under SITL's ``--speedup`` or a sim time factor)
    and into the ground station's wall time; NaN when the log does not tell.
    """

    vehicles: tuple[FlownVehicle, ...]
    source: str = ""
    vehicle_s_per_s: float = math.nan
    wall_s_per_s: float = math.nan
    clock: str = ""  # what the common time axis is, for reports ("the vehicles' UTC (SYSTEM_TIME)" ...)

    def vehicle(self, name: str) -> FlownVehicle:
        for v in self.vehicles:
            if v.name == name:
                return v
        have = ", ".join(v.name for v in self.vehicles) or "none"
        raise KeyError(f"{self.source or 'flown log'}: no vehicle {name} (has {have})")
