"""Command-line options shared by several commands: registration and reading back.

``plan`` and ``study`` share :func:`add_planning_arguments` (and read the formation map cache
with :func:`cellmap_cache_from_args`); ``check`` and ``run`` share the sim disturbance options
(:func:`add_disturbance_arguments`, :func:`disturbance_from_args`).
"""

from __future__ import annotations

import argparse
import math

from mavstealth.io.cellmap_cache import DiskCellMapCache
from mavstealth.model.errors import MissionFileError


def add_planning_arguments(p: argparse.ArgumentParser,
                           seed_help: str = "ant colony seed (default: the scenario's planner.seed)") -> None:
    """Arguments shared by ``plan`` and ``study``."""
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file (e.g. missions/paper-six-radars.toml)")
    p.add_argument("--seed", type=int_at_least(0), help=seed_help)
    p.add_argument("--cache", metavar="DIR", help="formation map cache (default ~/.cache/mavstealth/cellmaps)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the formation map cache")
    p.add_argument("--workers", type=int_at_least(1), help="synthesis processes (default: every core)")


def int_at_least(low: int):
    """An argparse type: an integer >= ``low`` (argparse names the option in its error)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} must be >= {low}")
        return value
    return parse


def cellmap_cache_from_args(args: argparse.Namespace) -> DiskCellMapCache | None:
    """The formation map cache of ``--cache DIR`` / ``--no-cache`` (None: no cache)."""
    return None if args.no_cache else DiskCellMapCache(args.cache)


def add_disturbance_arguments(p: argparse.ArgumentParser) -> None:
    """The sim disturbance options (``--disturbance``, ``--wind``, ``--gnss-*``), shared by
    ``check`` and ``run``; read them back with :func:`disturbance_from_args`."""
    p.add_argument("--disturbance", choices=["off", "moderate"], default="off",
                   help="preset: off (default) or moderate (wind 3 m/s, gusts 1 m/s common and 0.1 m/s "
                        "local, RTK GNSS error 5 mm horizontal / 8 mm vertical); --wind and --gnss-* "
                        "override its parts")
    p.add_argument("--wind", metavar="SPEC",
                   help="'off' or key=value list: speed (m/s), from (deg), gust (std m/s, common), gust_time (s), "
                        "local (std m/s, per UAV), local_time (s), vertical (ratio); e.g. speed=5,gust=1.5,local=0.1")
    p.add_argument("--gnss-noise-m", type=float, metavar="STD",
                   help="positioning-sensor error std per horizontal axis, m (vertical 1.5x unless --gnss-vertical-m)")
    p.add_argument("--gnss-vertical-m", type=float, metavar="STD", help="vertical sensor error std, m")
    p.add_argument("--gnss-time-s", type=float, metavar="T",
                   help="sensor error correlation time, s (default 2, the preset's with --disturbance)")


def disturbance_from_args(args: argparse.Namespace):
    """The ``sim.core.disturbance.DisturbanceConfig`` of :func:`add_disturbance_arguments`' options.

    Raises
    ------
    MissionFileError
        An option out of range, named with its value and what is allowed.
    """
    from sim.core.disturbance import MODERATE, DisturbanceConfig, SensorConfig, WindConfig

    for name, positive in (("gnss_noise_m", False), ("gnss_vertical_m", False), ("gnss_time_s", True)):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and (v > 0 if positive else v >= 0)):
            raise MissionFileError(f"--{name.replace('_', '-')} = {v}: must be a finite number "
                                   f"{'> 0' if positive else '>= 0'}")
    base = MODERATE if args.disturbance == "moderate" else DisturbanceConfig()
    wind, sensor = base.wind, base.sensor
    try:
        if args.wind is not None:
            wind = WindConfig.parse(args.wind)
    except ValueError as exc:
        raise MissionFileError(str(exc)) from exc
    if (args.gnss_noise_m, args.gnss_vertical_m, args.gnss_time_s) != (None, None, None):
        std = args.gnss_noise_m if args.gnss_noise_m is not None else sensor.std_m
        vertical = args.gnss_vertical_m
        if vertical is None and args.gnss_noise_m is None:
            vertical = sensor.vertical_std_m
        time_s = args.gnss_time_s if args.gnss_time_s is not None else sensor.time_s
        sensor = SensorConfig(std_m=std, vertical_std_m=vertical, time_s=time_s)
    return DisturbanceConfig(wind=wind, sensor=sensor)
