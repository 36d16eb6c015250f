"""ArduPilot SITL dataflash logs (``.BIN``) as a :class:`~mavstealth.model.flown.FlownLog`: mm-level truth.

MAVLink positions carry int32 deg*1e7 (about 1.1 cm) or float32; SITL's onboard log has the
simulator's own position, ``SIM2`` PN/PE/PD (metres from the instance's home, 400 Hz). Read
with pymavlink's ``DFReader``:

* home: the first ``SIM`` record's Lat/Lng (the ``--home`` the instance was started with) and
  Alt less the ``SIM2`` PD of that moment;
* positions: home + (PN, PE, -PD) by ArduPilot's own flat-earth offset (``Location::offset``:
  1e-7 deg = 0.011131884502145034 m, longitude scaled by the cosine of the mid latitude), the
  frame in which the vehicle flew its mission items, in double precision;
* reached items: item ``s`` is reached when the next item starts (``MISE`` CNum ``s + 1``);
* held segments flown by the time-keeping: its ``MSTK`` records (cell, event), and the flight
  modes (``MODE``), so GUIDED segments are known;
* vehicle: the log's ``MAV_SYSID`` (``PARM``), matched to the missions' sysids by the caller;
* clock: each instance has its own simulated clock (they start at different wall times and run
  at ``--speedup``), so the logs are aligned at each vehicle's switch to AUTO (``MODE`` 3),
  the synchronized start: ``t = 0`` there for every vehicle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavstealth.model.errors import MissionFileError
from mavstealth.model.flown import COPTER_MODES, HELD_EVENTS, FlownLog, FlownVehicle

LATLON_TO_M = 0.011131884502145034  # ArduPilot: metres per 1e-7 degree of latitude
ARDUCOPTER_AUTO = 3
DECIMATE = 4  # 400 Hz SIM2 -> 100 Hz


def read_dataflash(path: str | Path, *, events: list | None = None):
    """``(sysid, home (lat, lon, alt), t_s, ned (M, 3), mise {CNum: first start s}, auto_s)`` of one log.

    ``events``, when given, is filled with ``("held", t_s, cell, event)`` of every ``MSTK`` record
    and ``("mode", t_s, name)`` of every ``MODE`` record, in log order."""
    from pymavlink import DFReader

    try:
        r = DFReader.DFReader_binary(str(path), zero_time_base=False)
    except (OSError, ValueError) as exc:
        raise MissionFileError(f"{path}: cannot read dataflash log: {exc}") from None
    t, ned = [], []
    mise: dict[int, float] = {}
    auto_s = sysid = home = None
    sim_first = None
    kinds = ["SIM2", "SIM", "MISE", "MODE", "PARM"] + (["MSTK"] if events is not None else [])
    while (m := r.recv_match(type=kinds)) is not None:
        kind = m.get_type()
        if kind == "SIM2":
            t.append(m.TimeUS)
            ned.append((m.PN, m.PE, m.PD))
            if home is None and sim_first is not None:
                home = (sim_first[0], sim_first[1], sim_first[2] + m.PD)
        elif kind == "SIM" and sim_first is None:
            sim_first = (float(m.Lat), float(m.Lng), float(m.Alt))
        elif kind == "MISE":
            mise.setdefault(int(m.CNum), m.TimeUS * 1e-6)
        elif kind == "MODE":
            if int(m.Mode) == ARDUCOPTER_AUTO and auto_s is None:
                auto_s = m.TimeUS * 1e-6
            if events is not None:
                events.append(("mode", m.TimeUS * 1e-6, COPTER_MODES.get(int(m.Mode), str(int(m.Mode)))))
        elif kind == "MSTK":
            if 0 <= int(m.Ev) < len(HELD_EVENTS):
                events.append(("held", m.TimeUS * 1e-6, int(m.Cell), HELD_EVENTS[int(m.Ev)]))
        elif kind == "PARM" and m.Name == "MAV_SYSID" and sysid is None:
            sysid = int(m.Value)
    if not t or home is None:
        raise MissionFileError(f"{path}: no SIM/SIM2 records: not an ArduPilot SITL dataflash log")
    return sysid, home, np.array(t) * 1e-6, np.array(ned), mise, auto_s


def ned_to_geodetic(ned_m, home):
    """ArduPilot's ``Location::offset`` (flat earth) from ``home`` (lat, lon deg, alt m), doubles."""
    lat0_e7, lon0_e7 = home[0] * 1e7, home[1] * 1e7
    dlat_e7 = ned_m[:, 0] / LATLON_TO_M
    scale = np.maximum(np.cos(np.radians((lat0_e7 + dlat_e7 / 2) * 1e-7)), 0.01)
    dlon_e7 = ned_m[:, 1] / LATLON_TO_M / scale
    return (lat0_e7 + dlat_e7) * 1e-7, (lon0_e7 + dlon_e7) * 1e-7, home[2] - ned_m[:, 2]


def find_logs(path: str | Path) -> list[Path]:
    """``path`` itself (a ``.BIN``), or the newest ``.BIN`` of every ``inst*/logs/`` under a
    ``sitl serve`` working directory (or of ``path/logs``)."""
    p = Path(path)
    if p.is_file():
        return [p]
    dirs = sorted(p.glob("inst*/logs")) or ([p / "logs"] if (p / "logs").is_dir() else [p])
    out = [sorted(d.glob("*.BIN"))[-1] for d in dirs if sorted(d.glob("*.BIN"))]
    if not out:
        raise MissionFileError(f"{path}: no dataflash logs (*.BIN, inst*/logs/*.BIN)")
    return out


def flown_from_dataflash(paths, missions) -> FlownLog:
    """The SITL logs ``paths`` (one per vehicle) as a flown log of ``missions`` (matched by MAV_SYSID)."""
    by_sysid = {}
    for m in missions:
        by_sysid.setdefault(m.sysid, []).append(m.name)
    vehicles = []
    for path in paths:
        extra: list = []
        sysid, home, t, ned, mise, auto_s = read_dataflash(path, events=extra)
        names = by_sysid.get(sysid, [])
        if len(names) != 1:
            raise MissionFileError(f"{path}: MAV_SYSID {sysid} names {len(names)} missions "
                                   f"({', '.join(names) or 'none'}): each log's vehicle is found by its sysid")
        if auto_s is None:
            raise MissionFileError(f"{path}: the vehicle never switched to AUTO (no synchronized start to align on)")
        keep = np.nonzero(np.concatenate([[True], np.diff(t) > 0]))[0][::DECIMATE]
        lat, lon, alt = ned_to_geodetic(ned[keep], home)
        reached = tuple(sorted((mise[s + 1] - auto_s, s) for s in mise if s + 1 in mise))
        held = tuple((e[1] - auto_s, e[2], e[3]) for e in extra if e[0] == "held")
        modes = tuple((e[1] - auto_s, e[2]) for e in extra if e[0] == "mode")
        vehicles.append(FlownVehicle(names[0], t[keep] - auto_s, lat, lon, alt, reached, held, modes))
    return FlownLog(tuple(vehicles), source=", ".join(str(p) for p in paths),
                    clock="each vehicle's switch to AUTO (SITL dataflash clocks are independent)")
