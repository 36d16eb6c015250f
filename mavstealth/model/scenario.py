"""Scenarios: one TOML file describes a whole problem (region, swarm, radars, models).

``Scenario.from_dict(data)`` validates the parsed TOML tables before returning; a bad field
raises :class:`~mavstealth.model.errors.ScenarioError` naming its path, value and what is allowed,
and unknown keys are errors. Reading the file is :mod:`mavstealth.io.scenario_file`. The format
is documented in the README ("Scenario format").
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable

from mavstealth.model.errors import ScenarioError
from mavstealth.model.propagation import DEFAULT_K_FACTOR_RANGE, STANDARD_K_FACTOR, Propagation, PropagationModel

SPEED_OF_LIGHT_M_S = 299_792_458.0


class DetectionModel(enum.Enum):
    """Which Pd(SNR) law the planner uses (see ``mavstealth.physics.detection``)."""

    MARCUM = "marcum"  # exact, non-fluctuating target (Swerling 0), N pulses integrated
    SWERLING1 = "swerling1"  # exact, slowly fluctuating (Rayleigh) target
    ALBERSHEIM = "albersheim"  # the paper's eq. (7) approximation, kept for comparison


class AlbersheimLowSnr(enum.Enum):
    """What Albersheim does below its validity region (Pd < 0.1), where it is badly wrong."""

    EXACT = "exact"  # hand over to the exact Marcum model there (default)
    RAW = "raw"  # keep the formula, including its ~0.017 floor at Pfa = 1e-6 (paper fidelity)


class PlanRcs(enum.Enum):
    """Which stealth RCS the planner costs a cell with."""

    IDEAL = "ideal"  # the synthesized formation flown perfectly (as the paper does)
    EXPECTED = "expected"  # its expected RCS under the tolerance and the waypoint encoding (default)


class PathChoice(enum.Enum):
    """Which of the two searches' paths a plan flies (both are always reported)."""

    BEST = "best"  # the cheaper eq. (15) cost of the colony's and Dijkstra's (default)
    COLONY = "colony"  # the ant colony's, as the paper does (reproduction)


class FormationMethod(enum.Enum):
    LBFGS = "lbfgs"  # multistart L-BFGS-B with analytic gradient (default)
    GA = "ga"  # the paper's genetic algorithm (300 generations)


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the local ENU frame (WGS84)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class Region:
    width_km: float
    height_km: float
    cell_size_km: float


@dataclass(frozen=True)
class PointKm:
    x_km: float
    y_km: float


@dataclass(frozen=True)
class Swarm:
    uav_count: int
    uav_rcs_m2: float
    freq_hz: float
    min_separation_m: float
    box_m: tuple[float, float, float]  # formation box extent east, north, up
    altitude_m: float  # flight altitude above the origin
    cruise_speed_m_s: float
    phase_bits: bool
    tolerance_wavelengths: float = 0.1
    # Planning buffer over min_separation_m: formations and formation changes are planned at
    # min_separation_m + separation_margin_m, so tracking and encoding errors never bring two
    # UAVs under min_separation_m, which is what the sim enforces.
    separation_margin_m: float = 0.2
    # Bound on the formation's yaw about the local vertical as flown, against the planned
    # layout: pads every threat sector's azimuth span (mavstealth/physics/threat.py).
    heading_error_deg: float = 0.05

    @property
    def wavelength_m(self) -> float:
        return SPEED_OF_LIGHT_M_S / self.freq_hz

    @property
    def planning_separation_m(self) -> float:
        """The separation formations and transitions are planned with (min + margin)."""
        return self.min_separation_m + self.separation_margin_m

    @property
    def tolerance_m(self) -> float:
        """Positioning tolerance: radius of the ball each UAV must stay in (the paper's lambda/10)."""
        return self.tolerance_wavelengths * self.wavelength_m


@dataclass(frozen=True)
class Vehicle:
    """Multirotor limits shared by mission generation and the built-in sim.

    Endurance (optional, ``[vehicle]`` of the scenario file): either ``endurance_min``, the
    flight time on a full battery, or the battery (``battery_capacity_mah`` at
    ``battery_voltage_v``) and the power drawn in flight (``hover_power_w``); with neither the
    missions' duration is not checked. ``battery_reserve_fraction`` of the battery must be left
    at the landing (ArduCopter's ``BATT_LOW_MAH`` level).
    """

    max_horizontal_speed_m_s: float = 20.0
    max_vertical_speed_m_s: float = 5.0
    max_accel_m_s2: float = 3.0
    velocity_time_constant_s: float = 0.3
    acceptance_radius_m: float = 1.0
    takeoff_altitude_m: float = 20.0
    endurance_min: float | None = None
    battery_capacity_mah: float | None = None
    battery_voltage_v: float | None = None
    hover_power_w: float | None = None
    battery_reserve_fraction: float = 0.2

    @property
    def endurance_s(self) -> float | None:
        """Flight time on a full battery (s), from ``endurance_min`` or the battery; None: not stated."""
        if self.endurance_min is not None:
            return self.endurance_min * 60.0
        if self.battery_capacity_mah is None:
            return None
        return battery_endurance_s(self.battery_capacity_mah, self.battery_voltage_v, self.hover_power_w)

    @property
    def usable_s(self) -> float | None:
        """Flight time before the reserve (s): what a mission may last; None: not stated."""
        e = self.endurance_s
        return None if e is None else e * (1.0 - self.battery_reserve_fraction)


def battery_endurance_s(capacity_mah: float, voltage_v: float, power_w: float) -> float:
    """Seconds a battery of ``capacity_mah`` at ``voltage_v`` supplies ``power_w`` (energy / power)."""
    return capacity_mah * 1e-3 * voltage_v * 3600.0 / power_w


@dataclass(frozen=True)
class Radar:
    name: str
    x_km: float
    y_km: float
    alt_m: float
    tx_power_w: float
    gain_db: float
    bandwidth_hz: float
    noise_temp_k: float
    noise_figure_db: float
    losses_db: float
    pfa: float
    pulses: int
    # How well the site is known: horizontal radius and mast height bound, m (threat sectors
    # are padded for them, mavstealth/physics/threat.py).
    position_uncertainty_m: float = 50.0
    alt_uncertainty_m: float = 5.0

    @property
    def position_m(self) -> tuple[float, float, float]:
        return (self.x_km * 1e3, self.y_km * 1e3, self.alt_m)


@dataclass(frozen=True)
class Detection:
    model: DetectionModel = DetectionModel.MARCUM
    albersheim_low_snr: AlbersheimLowSnr = AlbersheimLowSnr.EXACT
    plan_rcs: PlanRcs = PlanRcs.EXPECTED


@dataclass(frozen=True)
class Planner:
    """Eq. (15): cost = alpha * sum P_i + beta * sum (d_i / length_unit_km), alpha + beta = 1."""

    alpha: float = 0.5
    beta: float = 0.5
    length_unit_km: float | None = None  # None: the cell size, so a straight step costs beta
    threat_range_km: float = 120.0  # radars farther than this from a cell are ignored there
    ants: int = 40
    iterations: int = 150
    evaporation: float = 0.1
    pheromone_weight: float = 1.0
    heuristic_weight: float = 3.0
    seed: int = 1
    path: PathChoice = PathChoice.BEST  # which search's path flies


@dataclass(frozen=True)
class FormationConfig:
    method: FormationMethod = FormationMethod.LBFGS
    starts: int = 8
    iterations: int = 200
    generations: int = 300  # GA only
    population: int = 60  # GA only
    seed: int = 0


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    origin: Origin
    region: Region
    start: PointKm
    goal: PointKm
    swarm: Swarm
    radars: tuple[Radar, ...]
    vehicle: Vehicle = field(default_factory=Vehicle)
    detection: Detection = field(default_factory=Detection)
    planner: Planner = field(default_factory=Planner)
    formation: FormationConfig = field(default_factory=FormationConfig)
    propagation: Propagation = field(default_factory=Propagation)
    source: str | None = None
    # The verbatim TOML the scenario was read from ("" when built from a dict), written into
    # plan.json; it takes no part in equality (the fields above say everything it says).
    source_text: str = field(default="", compare=False, repr=False)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str | None = None, source_text: str = "") -> "Scenario":
        """Validate parsed scenario tables; ``source`` names the file in errors."""
        scenario = _Reader(data, "", source).scenario(source_text)
        _check_cross_fields(scenario)
        return scenario

    def with_radars(self, radars: tuple[Radar, ...]) -> "Scenario":
        """The same scenario with another radar layout (validated)."""
        scenario = replace(self, radars=tuple(radars))
        _check_cross_fields(scenario)
        return scenario

    @property
    def length_unit_km(self) -> float:
        return self.planner.length_unit_km or self.region.cell_size_km


# --------------------------------------------------------------------------------------------
# Parsing: a reader that knows its field path, consumes keys and rejects the ones left over.


class _Reader:
    def __init__(self, data: Any, path: str, source: str | None):
        self.path = path
        self.source = source
        if not isinstance(data, dict):
            self.fail("", data, "must be a table")
        self.data = dict(data)

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, name: str, value: object, allowed: str):
        raise ScenarioError(self.key(name) if name else self.path, value, allowed, self.source)

    def _take(self, name: str, default: Any, required: bool) -> Any:
        if name in self.data:
            return self.data.pop(name)
        if required:
            self.fail(name, None, "is required")
        return default

    def number(
        self,
        name: str,
        default: float | None = None,
        *,
        required: bool = True,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
        lt: float | None = None,
    ) -> float:
        value = self._take(name, default, required and default is None)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(name, value, "must be a number")
        raw, value = value, float(value)
        if not math.isfinite(value):
            self.fail(name, raw, "must be finite")
        for bound, ok, text in (
            (gt, lambda b: value > b, "> "),
            (ge, lambda b: value >= b, ">= "),
            (le, lambda b: value <= b, "<= "),
            (lt, lambda b: value < b, "< "),
        ):
            if bound is not None and not ok(bound):
                self.fail(name, raw, f"must be {text}{_num(bound)}")
        return value

    def integer(self, name: str, default: int | None = None, *, ge: int | None = None, le: int | None = None) -> int:
        value = self._take(name, default, default is None)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, value, "must be an integer")
        if ge is not None and value < ge:
            self.fail(name, value, f"must be >= {ge}")
        if le is not None and value > le:
            self.fail(name, value, f"must be <= {le}")
        return value

    def boolean(self, name: str, default: bool) -> bool:
        value = self._take(name, default, False)
        if not isinstance(value, bool):
            self.fail(name, value, "must be true or false")
        return value

    def string(self, name: str, default: str | None = None) -> str:
        value = self._take(name, default, default is None)
        if not isinstance(value, str):
            self.fail(name, value, "must be a string")
        return value

    def choice(self, name: str, enum_type: type[enum.Enum], default: enum.Enum) -> Any:
        value = self._take(name, default.value, False)
        try:
            return enum_type(value)
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in enum_type)
            self.fail(name, value, f"must be one of {allowed}")

    def table(self, name: str, required: bool = True) -> "_Reader | None":
        value = self._take(name, None if required else {}, required)
        return _Reader(value, self.key(name), self.source)

    def done(self) -> None:
        if self.data:
            name = sorted(self.data)[0]
            self.fail(name, self.data[name], "unknown key")

    def build(self, cls: type, parse: Callable[["_Reader"], dict[str, Any]]) -> Any:
        values = parse(self)
        self.done()
        return cls(**values)

    # ---- sections ----------------------------------------------------------------------------

    def scenario(self, source_text: str = "") -> Scenario:
        meta = self.table("scenario")
        name = meta.string("name")
        description = meta.string("description", "")
        meta.done()
        origin = self.table("origin").build(
            Origin,
            lambda r: dict(
                lat_deg=r.number("lat_deg", ge=-89.0, le=89.0),
                lon_deg=r.number("lon_deg", ge=-180.0, le=180.0),
                alt_m=r.number("alt_m", ge=-500.0, le=9000.0),
            ),
        )
        region = self.table("region").build(
            Region,
            lambda r: dict(
                width_km=r.number("width_km", gt=0, le=2000),
                height_km=r.number("height_km", gt=0, le=2000),
                cell_size_km=r.number("cell_size_km", 5.0, gt=0),
            ),
        )
        start = self.table("start").build(PointKm, _point)
        goal = self.table("goal").build(PointKm, _point)
        swarm = self.table("swarm").build(Swarm, _swarm)
        vehicle = self.table("vehicle", required=False).build(Vehicle, _vehicle)
        radars = self.radars()
        detection = self.table("detection", required=False).build(
            Detection,
            lambda r: dict(
                model=r.choice("model", DetectionModel, DetectionModel.MARCUM),
                albersheim_low_snr=r.choice("albersheim_low_snr", AlbersheimLowSnr, AlbersheimLowSnr.EXACT),
                plan_rcs=r.choice("plan_rcs", PlanRcs, PlanRcs.EXPECTED),
            ),
        )
        planner = self.table("planner", required=False).build(Planner, _planner)
        formation = self.table("formation", required=False).build(FormationConfig, _formation)
        propagation = self.table("propagation", required=False).build(Propagation, _propagation)
        self.done()
        return Scenario(
            name=name,
            description=description,
            origin=origin,
            region=region,
            start=start,
            goal=goal,
            swarm=swarm,
            radars=radars,
            vehicle=vehicle,
            detection=detection,
            planner=planner,
            formation=formation,
            propagation=propagation,
            source=self.source,
            source_text=source_text,
        )

    def radars(self) -> tuple[Radar, ...]:
        value = self._take("radars", None, True)
        if not isinstance(value, list) or not value:
            self.fail("radars", value, "must be a non-empty array of tables ([[radars]])")
        radars = []
        for index, item in enumerate(value):
            reader = _Reader(item, f"radars[{index}]", self.source)
            radars.append(reader.build(Radar, lambda r, i=index: _radar(r, i)))
        names = [r.name for r in radars]
        for index, name in enumerate(names):
            if names.index(name) != index:
                self.fail(f"radars[{index}].name", name, "must be unique among radars")
        return tuple(radars)


def _num(value: float) -> str:
    return f"{value:g}"


def _point(r: _Reader) -> dict[str, Any]:
    return dict(x_km=r.number("x_km"), y_km=r.number("y_km"))


def _swarm(r: _Reader) -> dict[str, Any]:
    box = r._take("box_m", None, True)
    if (
        not isinstance(box, list)
        or len(box) != 3
        or any(isinstance(b, bool) or not isinstance(b, (int, float)) or not b >= 0 for b in box)
    ):
        r.fail("box_m", box, "must be [east_m, north_m, up_m], three numbers >= 0")
    values = dict(
        uav_count=r.integer("uav_count", ge=1, le=1000),
        uav_rcs_m2=r.number("uav_rcs_m2", gt=0, le=1e6),
        freq_hz=r.number("freq_hz", ge=1e6, le=1e12),
        min_separation_m=r.number("min_separation_m", gt=0, le=1000),
        box_m=tuple(float(b) for b in box),
        altitude_m=r.number("altitude_m", gt=0, le=20000),
        cruise_speed_m_s=r.number("cruise_speed_m_s", gt=0),
        phase_bits=r.boolean("phase_bits", False),
        tolerance_wavelengths=r.number("tolerance_wavelengths", 0.1, gt=0, le=10),
        separation_margin_m=r.number("separation_margin_m", 0.2, ge=0, le=100),
        heading_error_deg=r.number("heading_error_deg", 0.05, ge=0, le=10),
    )
    return values


def _vehicle(r: _Reader) -> dict[str, Any]:
    d = Vehicle()
    return dict(
        max_horizontal_speed_m_s=r.number("max_horizontal_speed_m_s", d.max_horizontal_speed_m_s, gt=0),
        max_vertical_speed_m_s=r.number("max_vertical_speed_m_s", d.max_vertical_speed_m_s, gt=0),
        max_accel_m_s2=r.number("max_accel_m_s2", d.max_accel_m_s2, gt=0),
        velocity_time_constant_s=r.number("velocity_time_constant_s", d.velocity_time_constant_s, gt=0),
        acceptance_radius_m=r.number("acceptance_radius_m", d.acceptance_radius_m, gt=0),
        takeoff_altitude_m=r.number("takeoff_altitude_m", d.takeoff_altitude_m, gt=0),
        **_endurance(r),
    )


def _endurance(r: _Reader) -> dict[str, Any]:
    """``endurance_min``, or all three of ``battery_capacity_mah``, ``battery_voltage_v``,
    ``hover_power_w``, or none; and ``battery_reserve_fraction``."""
    out: dict[str, Any] = {}
    if "endurance_min" in r.data:
        out["endurance_min"] = r.number("endurance_min", gt=0, le=24 * 60)
    battery = ("battery_capacity_mah", "battery_voltage_v", "hover_power_w")
    given = [k for k in battery if k in r.data]
    if given and "endurance_min" in out:
        r.fail(given[0], r.data[given[0]], "give endurance_min or the battery (battery_capacity_mah, "
                                           "battery_voltage_v, hover_power_w), not both")
    if given:
        missing = [k for k in battery if k not in r.data]
        if missing:
            r.fail(missing[0], None, f"is required with {given[0]} (the battery needs {', '.join(battery)})")
        out["battery_capacity_mah"] = r.number("battery_capacity_mah", gt=0)
        out["battery_voltage_v"] = r.number("battery_voltage_v", gt=0, le=100)
        out["hover_power_w"] = r.number("hover_power_w", gt=0)
    out["battery_reserve_fraction"] = r.number("battery_reserve_fraction", 0.2, ge=0, lt=1)
    return out


def _radar(r: _Reader, index: int) -> dict[str, Any]:
    return dict(
        name=r.string("name", f"R{index + 1}"),
        x_km=r.number("x_km"),
        y_km=r.number("y_km"),
        alt_m=r.number("alt_m", 10.0, ge=-500, le=9000),
        tx_power_w=r.number("tx_power_w", gt=0),
        gain_db=r.number("gain_db", ge=-30, le=80),
        bandwidth_hz=r.number("bandwidth_hz", gt=0),
        noise_temp_k=r.number("noise_temp_k", 290.0, gt=0),
        noise_figure_db=r.number("noise_figure_db", 3.0, ge=0),
        losses_db=r.number("losses_db", 0.0, ge=0),
        pfa=r.number("pfa", 1e-6, gt=0, lt=1),
        pulses=r.integer("pulses", 1, ge=1, le=8096),
        position_uncertainty_m=r.number("position_uncertainty_m", 50.0, ge=0, le=10000),
        alt_uncertainty_m=r.number("alt_uncertainty_m", 5.0, ge=0, le=1000),
    )


def _planner(r: _Reader) -> dict[str, Any]:
    d = Planner()
    unit = r._take("length_unit_km", None, False)
    values = dict(
        alpha=r.number("alpha", d.alpha, gt=0, lt=1),
        beta=r.number("beta", d.beta, gt=0, lt=1),
        threat_range_km=r.number("threat_range_km", d.threat_range_km, gt=0),
        ants=r.integer("ants", d.ants, ge=1, le=10000),
        iterations=r.integer("iterations", d.iterations, ge=1, le=100000),
        evaporation=r.number("evaporation", d.evaporation, gt=0, lt=1),
        pheromone_weight=r.number("pheromone_weight", d.pheromone_weight, ge=0),
        heuristic_weight=r.number("heuristic_weight", d.heuristic_weight, ge=0),
        seed=r.integer("seed", d.seed, ge=0),
        path=r.choice("path", PathChoice, d.path),
    )
    if unit is not None:
        r.data["length_unit_km"] = unit
        values["length_unit_km"] = r.number("length_unit_km", gt=0)
    if abs(values["alpha"] + values["beta"] - 1.0) > 1e-9:
        r.fail("beta", values["beta"], f"alpha + beta must equal 1 (eq. 15); alpha = {values['alpha']:g}")
    return values


def _propagation(r: _Reader) -> dict[str, Any]:
    k = r.number("k_factor", STANDARD_K_FACTOR, gt=0, le=100)
    k_min = r.number("k_factor_min", min(DEFAULT_K_FACTOR_RANGE[0], k), gt=0, le=100)
    k_max = r.number("k_factor_max", max(DEFAULT_K_FACTOR_RANGE[1], k), gt=0, le=100)
    if k_min > k:
        r.fail("k_factor_min", k_min, f"must be <= k_factor = {k:g} (the range must hold the nominal k)")
    if k_max < k:
        r.fail("k_factor_max", k_max, f"must be >= k_factor = {k:g} (the range must hold the nominal k)")
    return dict(
        model=r.choice("model", PropagationModel, PropagationModel.EARTH),
        k_factor=k, k_factor_min=k_min, k_factor_max=k_max,
        ground_reflection=r.boolean("ground_reflection", False),
    )


def _formation(r: _Reader) -> dict[str, Any]:
    d = FormationConfig()
    return dict(
        method=r.choice("method", FormationMethod, d.method),
        starts=r.integer("starts", d.starts, ge=1, le=1000),
        iterations=r.integer("iterations", d.iterations, ge=1, le=100000),
        generations=r.integer("generations", d.generations, ge=1, le=100000),
        population=r.integer("population", d.population, ge=4, le=100000),
        seed=r.integer("seed", d.seed, ge=0),
    )


#: Largest grid a scenario may ask for (a formation is synthesized per cell: 1e6 is far beyond
#: any practical run, and it keeps the cell arithmetic finite for absurdly small cell sizes).
MAX_GRID_CELLS = 1_000_000


def _check_cross_fields(s: Scenario) -> None:
    """Checks that need several fields: done before any long work starts."""
    src = s.source
    reg = s.region
    if reg.cell_size_km > min(reg.width_km, reg.height_km):
        raise ScenarioError(
            "region.cell_size_km", reg.cell_size_km,
            f"must not exceed the region ({reg.width_km:g} km x {reg.height_km:g} km)", src,
        )
    if (reg.width_km / reg.cell_size_km) * (reg.height_km / reg.cell_size_km) > MAX_GRID_CELLS:
        raise ScenarioError(
            "region.cell_size_km", reg.cell_size_km,
            f"too fine: the {reg.width_km:g} km x {reg.height_km:g} km region would have more than "
            f"{MAX_GRID_CELLS:,} grid cells", src,
        )
    for name, p in (("start", s.start), ("goal", s.goal)):
        if not (0 <= p.x_km <= reg.width_km):
            raise ScenarioError(f"{name}.x_km", p.x_km, f"must lie in the region [0, {reg.width_km:g}] km", src)
        if not (0 <= p.y_km <= reg.height_km):
            raise ScenarioError(f"{name}.y_km", p.y_km, f"must lie in the region [0, {reg.height_km:g}] km", src)
    cell = reg.cell_size_km
    if int(s.start.x_km // cell) == int(s.goal.x_km // cell) and int(s.start.y_km // cell) == int(s.goal.y_km // cell):
        raise ScenarioError("goal", (s.goal.x_km, s.goal.y_km), "must lie in another grid cell than start", src)
    sx, sy = _cell_index(s.start, reg)
    for i, radar in enumerate(s.radars):
        if (_cell_index(PointKm(radar.x_km, radar.y_km), reg) == (sx, sy)):
            raise ScenarioError(
                f"radars[{i}]", (radar.x_km, radar.y_km),
                "must not lie inside the start cell (the swarm would take off on top of it)", src,
            )
    sw = s.swarm
    # The box must be able to hold N points at the minimum separation (sphere packing bound,
    # density <= 0.7405 for spheres of diameter d_min in the box grown by d_min/2 on each side).
    if sw.uav_count > 1 and sw.planning_separation_m > 1e-3:
        d = sw.planning_separation_m
        capacity = 0.7405 * math.prod((b + d) / d for b in sw.box_m) / (math.pi / 6)
        if capacity < sw.uav_count:
            raise ScenarioError(
                "swarm.box_m", list(sw.box_m),
                f"is too small to hold {sw.uav_count} UAVs min_separation_m + separation_margin_m = {d:g} m apart "
                f"(at most ~{int(capacity)})", src,
            )
    v = s.vehicle
    if sw.cruise_speed_m_s > v.max_horizontal_speed_m_s:
        raise ScenarioError(
            "swarm.cruise_speed_m_s", sw.cruise_speed_m_s,
            f"must not exceed vehicle.max_horizontal_speed_m_s = {v.max_horizontal_speed_m_s:g}", src,
        )


def _cell_index(p: PointKm, reg: Region) -> tuple[int, int]:
    nx = max(1, math.ceil(reg.width_km / reg.cell_size_km - 1e-9))
    ny = max(1, math.ceil(reg.height_km / reg.cell_size_km - 1e-9))
    return (min(int(p.x_km // reg.cell_size_km), nx - 1), min(int(p.y_km // reg.cell_size_km), ny - 1))
