"""Command-line options shared by several commands: registration and reading back.

``plan`` and ``study`` share :func:`add_planning_arguments` (and read the formation map cache
with :func:`cellmap_cache_from_args`); ``check`` and ``run`` share the sim disturbance options
(:func:`add_disturbance_arguments`, :func:`disturbance_from_args`).
"""

from __future__ import annotations

import argparse
import math

from mavstealth.io.atomic import check_output_dir
from mavstealth.model.errors import MissionFileError


# More worker processes than this is a typo, not a machine (each one holds a formation map).
MAX_WORKERS = 256


def add_planning_arguments(p: argparse.ArgumentParser,
                           seed_help: str = "ant colony seed (default: the scenario's planner.seed)") -> None:
    """Arguments shared by ``plan`` and ``study``."""
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file (e.g. missions/paper-six-radars.toml)")
    p.add_argument("--seed", type=int_at_least(0), help=seed_help)
    p.add_argument("--cache", metavar="DIR", help="formation map cache (default ~/.cache/mavstealth/cellmaps)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the formation map cache")
    p.add_argument("--workers", type=int_in(1, MAX_WORKERS), help=f"synthesis processes, 1-{MAX_WORKERS} (default: every core)")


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


def int_in(low: int, high: int):
    """An argparse type: an integer in ``[low, high]`` (argparse names the option in its error)."""
    def parse(text: str) -> int:
        value = int_at_least(low)(text)
        if value > high:
            raise argparse.ArgumentTypeError(f"{value} must be <= {high}")
        return value
    return parse


def finite_float(low: float | None = None, high: float | None = None, *, low_open: bool = False):
    """An argparse type: a finite float in ``[low, high]`` (``(low, high]`` with ``low_open``).

    nan and inf are refused (an infinite timeout or rate hangs); argparse names the option.
    """
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{value} must be a finite number")
        if low is not None and (value <= low if low_open else value < low):
            raise argparse.ArgumentTypeError(f"{value:g} must be {'>' if low_open else '>='} {low:g}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"{value:g} must be <= {high:g}")
        return value
    return parse


def cellmap_cache_from_args(args: argparse.Namespace):
    """The formation map cache of ``--cache DIR`` / ``--no-cache``: a
    :class:`~mavstealth.io.cellmap_cache.DiskCellMapCache`, or None (no cache). ``--cache`` naming
    a file is an error (it was silently ignored)."""
    from mavstealth.io.cellmap_cache import DiskCellMapCache

    if args.no_cache:
        return None
    if args.cache is not None:
        check_output_dir(args.cache, "--cache")
    return DiskCellMapCache(args.cache)


MAX_SIM_RATE_HZ = 1000.0  # the sim's step rate (check --rate-hz, run --sim-rate-hz): 1e9 Hz steps for ever
MAX_WIND_M_S = 100.0  # steady wind, gust and local std: beyond any flight
MAX_GNSS_STD_M = 100.0
MAX_TIME_S = 1e6  # correlation times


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

    for name, positive, high in (("gnss_noise_m", False, MAX_GNSS_STD_M), ("gnss_vertical_m", False, MAX_GNSS_STD_M),
                                 ("gnss_time_s", True, MAX_TIME_S)):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and (v > 0 if positive else v >= 0) and v <= high):
            raise MissionFileError(f"--{name.replace('_', '-')} = {v}: must be a finite number "
                                   f"{'> 0' if positive else '>= 0'} and <= {high:g}")
    base = MODERATE if args.disturbance == "moderate" else DisturbanceConfig()
    wind, sensor = base.wind, base.sensor
    try:
        if args.wind is not None:
            wind = WindConfig.parse(args.wind)
    except ValueError as exc:
        raise MissionFileError(str(exc)) from exc
    speed = math.hypot(*wind.steady_m_s)
    for what, value, high in (("speed", speed, MAX_WIND_M_S), ("gust", wind.gust_std_m_s, MAX_WIND_M_S),
                              ("local", wind.local_std_m_s, MAX_WIND_M_S), ("vertical", wind.vertical_ratio, 10.0),
                              ("gust_time", wind.gust_time_s, MAX_TIME_S), ("local_time", wind.local_time_s, MAX_TIME_S)):
        if not value <= high:  # 1e308 m/s overflows the sim into nan
            raise MissionFileError(f"--wind {args.wind!r}: {what} = {value:g} must be <= {high:g}")
    if (args.gnss_noise_m, args.gnss_vertical_m, args.gnss_time_s) != (None, None, None):
        std = args.gnss_noise_m if args.gnss_noise_m is not None else sensor.std_m
        vertical = args.gnss_vertical_m
        if vertical is None and args.gnss_noise_m is None:
            vertical = sensor.vertical_std_m
        time_s = args.gnss_time_s if args.gnss_time_s is not None else sensor.time_s
        sensor = SensorConfig(std_m=std, vertical_std_m=vertical, time_s=time_s)
    return DisturbanceConfig(wind=wind, sensor=sensor)


def add_max_items_argument(p: argparse.ArgumentParser) -> None:
    """``--max-items N``: the missions' item budget (``missions.build`` ``max_items``)."""
    p.add_argument("--max-items", type=int_in(2, 65535), default=None, metavar="N",
                   help="most mission items per UAV (default 650, what ArduCopter 4.8 SITL stores; a vehicle's "
                   "NO_SPACE refusal says its own: 'Only N items are supported')")


def max_items_option(args: argparse.Namespace) -> dict:
    """``max_items`` for build_missions from ``--max-items`` (absent: the build's default)."""
    n = getattr(args, "max_items", None)
    return {} if n is None else {"max_items": int(n)}
