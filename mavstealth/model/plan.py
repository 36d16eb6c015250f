"""The plan: the swarm's cell path with one formation per cell, and its metrics.

This is the contract between the planner and everything downstream (missions, sim, logs).
:func:`plan_to_dict` / :func:`plan_from_dict` define the versioned ``plan.json`` format
documented in the README ("Plan file"); reading and writing files lives in ``plan_file``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

PLAN_FORMAT = "mavstealth-plan"
PLAN_FORMAT_VERSION = 1


class PlanMode(enum.StrEnum):
    """Which cost a plan's path was planned with (``plan.json``'s ``mode``)."""

    STEALTH = "stealth"  # the formation map's Pd (ideal or expected: metrics["planned_with"])
    BASELINE = "baseline"  # the incoherent swarm's Pd


class PdKind(enum.StrEnum):
    """Which Pd a cell is costed with (``metrics.planned_with``, the keys of ``metrics.pd``)."""

    IDEAL = "ideal"  # the cell's formation flown perfectly
    EXPECTED = "expected"  # its expected RCS under the positioning tolerance
    BASELINE = "baseline"  # the incoherent swarm


class PathSource(enum.StrEnum):
    """Which search's path a plan flies (``metrics.flown_path``)."""

    COLONY = "colony"  # the ant colony's (the paper's planner)
    OPTIMUM = "optimum"  # Dijkstra's exact optimum of eq. (15), where the colony missed it


def _num(value: Any) -> float:
    """A figure read back from plan.json (``null`` was a non-finite float: nan)."""
    return math.nan if value is None else float(value)


@dataclass(frozen=True)
class PathPd:
    """Max, mean and cumulative ``1 - prod(1 - P_i)`` of the per-cell Pd along a path."""

    max_pd: float
    mean_pd: float
    cumulative_pd: float

    def to_dict(self) -> dict[str, Any]:
        return {"max_pd": self.max_pd, "mean_pd": self.mean_pd, "cumulative_pd": self.cumulative_pd}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PathPd":
        return cls(_num(d["max_pd"]), _num(d["mean_pd"]), _num(d["cumulative_pd"]))


@dataclass(frozen=True)
class RadarPd:
    """One radar's max and cumulative Pd along a path (the planned mode's Pd)."""

    max_pd: float
    cumulative_pd: float

    def to_dict(self) -> dict[str, Any]:
        return {"max_pd": self.max_pd, "cumulative_pd": self.cumulative_pd}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RadarPd":
        return cls(_num(d["max_pd"]), _num(d["cumulative_pd"]))


STEP_COST = "alpha * P_cell + beta * d_km / length_unit_km"


@dataclass(frozen=True)
class CostWeights:
    """The eq. (15) weights the path was costed with."""

    alpha: float
    beta: float
    length_unit_km: float
    step_cost: str = STEP_COST

    def to_dict(self) -> dict[str, Any]:
        return {"alpha": self.alpha, "beta": self.beta, "length_unit_km": self.length_unit_km,
                "step_cost": self.step_cost}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CostWeights":
        return cls(_num(d["alpha"]), _num(d["beta"]), _num(d["length_unit_km"]), str(d.get("step_cost", STEP_COST)))


@dataclass(frozen=True)
class GridShape:
    nx: int
    ny: int
    cell_size_km: float

    def to_dict(self) -> dict[str, Any]:
        return {"nx": self.nx, "ny": self.ny, "cell_size_km": self.cell_size_km}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "GridShape":
        return cls(int(d["nx"]), int(d["ny"]), _num(d["cell_size_km"]))


@dataclass(frozen=True)
class ErrorBudget:
    """The positioning error the expected figures are taken under, as line-of-sight stds (m).

    ``tolerance_los_std_m`` is the tolerance ball's (``tolerance / sqrt 5``), ``encoding_los_std_m``
    the waypoint encoding's (int32 deg*1e7 and whole-centimetre altitudes toward the horizon),
    ``total_los_std_m`` both in quadrature: what ``plan_rcs = "expected"`` plans with.
    """

    tolerance_m: float
    tolerance_los_std_m: float
    encoding_los_std_m: float
    total_los_std_m: float

    def to_dict(self) -> dict[str, Any]:
        return {"tolerance_m": self.tolerance_m, "tolerance_los_std_m": self.tolerance_los_std_m,
                "encoding_los_std_m": self.encoding_los_std_m, "total_los_std_m": self.total_los_std_m}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ErrorBudget":
        return cls(_num(d["tolerance_m"]), _num(d["tolerance_los_std_m"]), _num(d["encoding_los_std_m"]),
                   _num(d["total_los_std_m"]))


@dataclass(frozen=True)
class ModeSummary:
    """The other mode's headline figures, carried in each plan's metrics."""

    length_km: float
    max_pd: float
    mean_pd: float
    cumulative_pd: float
    cells: int
    aco_gap: float

    def to_dict(self) -> dict[str, Any]:
        return {"length_km": self.length_km, "max_pd": self.max_pd, "mean_pd": self.mean_pd,
                "cumulative_pd": self.cumulative_pd, "cells": self.cells, "aco_gap": self.aco_gap}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ModeSummary":
        return cls(_num(d["length_km"]), _num(d["max_pd"]), _num(d["mean_pd"]), _num(d["cumulative_pd"]),
                   int(d["cells"]), _num(d["aco_gap"]))


@dataclass(frozen=True)
class PlanMetrics(Mapping):
    """A plan's path metrics in every Pd model, its cost against Dijkstra's optimum, and timings.

    ``max_pd`` / ``mean_pd`` / ``cumulative_pd`` are the path's figures in ``planned_with``;
    ``pd`` has them in every :class:`PdKind`, ``pd_per_radar`` per radar name. ``cost`` is the
    colony's eq. (15) cost, ``optimum_cost`` Dijkstra's, ``aco_gap`` the fraction between;
    ``flown_path`` says whose path the plan (its cells and every path figure) is, and
    ``colony_length_km`` / ``colony_max_pd`` / ``optimum_length_km`` / ``optimum_max_pd`` give
    both paths' length and max Pd (``planned_with``) whichever flies.
    ``other`` summarizes the other mode's plan (``plan.json``: ``"<other mode>_summary"``);
    ``seconds`` times the planner's stages, ``error_budget`` the positioning error the expected
    figures are taken under. :meth:`to_dict` is the ``plan.json`` object; the metrics also read
    as that mapping (``metrics["max_pd"]``).
    """

    mode: PlanMode
    planned_with: PdKind
    length_km: float
    straight_line_km: float
    cells: int
    max_pd: float
    mean_pd: float
    cumulative_pd: float
    pd: Mapping[str, PathPd]
    pd_per_radar: Mapping[str, RadarPd]
    cost: float
    optimum_cost: float
    aco_gap: float
    optimum_length_km: float
    optimum_max_pd: float
    aco_seconds: float
    dijkstra_seconds: float
    weights: CostWeights
    grid: GridShape
    cell_status_on_path: Mapping[str, int]
    worst_peak_suppression_db: float
    tightest_required_tolerance_m: float | None  # None: baseline, or no finite requirement
    tolerance_m: float
    other: ModeSummary | None = None
    seconds: Mapping[str, float] | None = None
    error_budget: ErrorBudget | None = None  # None: a plan written before it was recorded
    flown_path: PathSource = PathSource.COLONY  # a plan written before the choice: the colony's
    colony_length_km: float | None = None  # None: a plan written before it was recorded
    colony_max_pd: float | None = None

    @property
    def flown_cost(self) -> float:
        """The eq. (15) cost of the path the plan flies."""
        return self.optimum_cost if self.flown_path is PathSource.OPTIMUM else self.cost

    def __post_init__(self):
        object.__setattr__(self, "flown_path", PathSource(self.flown_path))
        object.__setattr__(self, "mode", PlanMode(self.mode))
        object.__setattr__(self, "planned_with", PdKind(self.planned_with))

    @property
    def other_mode(self) -> PlanMode:
        return PlanMode.BASELINE if self.mode is PlanMode.STEALTH else PlanMode.STEALTH

    def summary(self) -> ModeSummary:
        """This plan's headline figures (what the other mode's plan carries as ``other``)."""
        return ModeSummary(self.length_km, self.max_pd, self.mean_pd, self.cumulative_pd, self.cells, self.aco_gap)

    def to_dict(self) -> dict[str, Any]:
        """The ``plan.json`` metrics object (keys in their documented order)."""
        d: dict[str, Any] = {
            "mode": self.mode,
            "planned_with": self.planned_with,
            "length_km": self.length_km,
            "straight_line_km": self.straight_line_km,
            "cells": self.cells,
            "max_pd": self.max_pd,
            "mean_pd": self.mean_pd,
            "cumulative_pd": self.cumulative_pd,
            "pd": {k: v.to_dict() for k, v in self.pd.items()},
            "pd_per_radar": {k: v.to_dict() for k, v in self.pd_per_radar.items()},
            "cost": self.cost,
            "optimum_cost": self.optimum_cost,
            "aco_gap": self.aco_gap,
            "optimum_length_km": self.optimum_length_km,
            "optimum_max_pd": self.optimum_max_pd,
            "flown_path": self.flown_path,
            "colony_length_km": self.colony_length_km,
            "colony_max_pd": self.colony_max_pd,
            "aco_seconds": self.aco_seconds,
            "dijkstra_seconds": self.dijkstra_seconds,
            "normalization": self.weights.to_dict(),
            "grid": self.grid.to_dict(),
            "cell_status_on_path": dict(self.cell_status_on_path),
            "worst_peak_suppression_db": self.worst_peak_suppression_db,
            "tightest_required_tolerance_m": self.tightest_required_tolerance_m,
            "tolerance_m": self.tolerance_m,
        }
        if self.other is not None:
            d[f"{self.other_mode}_summary"] = self.other.to_dict()
        if self.seconds is not None:
            d["seconds"] = dict(self.seconds)
        if self.error_budget is not None:
            d["error_budget"] = self.error_budget.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PlanMetrics":
        """Inverse of :meth:`to_dict`; raises ``KeyError``/``TypeError``/``ValueError`` on a bad object."""
        mode = PlanMode(d["mode"])
        other_mode = PlanMode.BASELINE if mode is PlanMode.STEALTH else PlanMode.STEALTH
        other = d.get(f"{other_mode}_summary")
        tightest = d.get("tightest_required_tolerance_m")
        return cls(
            mode=mode,
            planned_with=PdKind(d["planned_with"]),
            length_km=_num(d["length_km"]),
            straight_line_km=_num(d["straight_line_km"]),
            cells=int(d["cells"]),
            max_pd=_num(d["max_pd"]),
            mean_pd=_num(d["mean_pd"]),
            cumulative_pd=_num(d["cumulative_pd"]),
            pd={str(k): PathPd.from_dict(v) for k, v in d["pd"].items()},
            pd_per_radar={str(k): RadarPd.from_dict(v) for k, v in d["pd_per_radar"].items()},
            cost=_num(d["cost"]),
            optimum_cost=_num(d["optimum_cost"]),
            aco_gap=_num(d["aco_gap"]),
            optimum_length_km=_num(d["optimum_length_km"]),
            optimum_max_pd=_num(d["optimum_max_pd"]),
            aco_seconds=_num(d["aco_seconds"]),
            dijkstra_seconds=_num(d["dijkstra_seconds"]),
            weights=CostWeights.from_dict(d["normalization"]),
            grid=GridShape.from_dict(d["grid"]),
            cell_status_on_path={str(k): int(v) for k, v in d["cell_status_on_path"].items()},
            worst_peak_suppression_db=_num(d["worst_peak_suppression_db"]),
            tightest_required_tolerance_m=None if tightest is None else float(tightest),
            tolerance_m=_num(d["tolerance_m"]),
            other=None if other is None else ModeSummary.from_dict(other),
            seconds=None if d.get("seconds") is None else {str(k): _num(v) for k, v in d["seconds"].items()},
            error_budget=None if d.get("error_budget") is None else ErrorBudget.from_dict(d["error_budget"]),
            flown_path=PathSource(d.get("flown_path", PathSource.COLONY)),
            colony_length_km=None if d.get("colony_length_km") is None else float(d["colony_length_km"]),
            colony_max_pd=None if d.get("colony_max_pd") is None else float(d["colony_max_pd"]),
        )

    # The plan.json mapping, read-only (for consumers that take metrics as JSON-shaped data).
    def __getitem__(self, key: str) -> Any:
        return self.to_dict()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.to_dict())

    def __len__(self) -> int:
        return len(self.to_dict())


@dataclass(frozen=True)
class PlannedCell:
    """One grid cell the swarm crosses, with the formation it holds there.

    ``offsets_m`` (N, 3) are ENU offsets of the formation slots from the swarm reference point,
    ``phase_bits`` (N,) the paper's ``C_n`` per slot. Pd values are the cell's combined Pd over
    all radars (``1 - prod(1 - P_r)``): ``pd_stealth`` with the ideal formation,
    ``pd_stealth_expected`` with its expected RCS under the total positioning error (the
    tolerance and the waypoint encoding, ``metrics.error_budget``), ``pd_baseline`` with the
    incoherent swarm. ``required_tolerance_m`` is the total error (ball radius) the ideal
    nulls stand, ``required_flight_tolerance_m`` what it leaves for flight once the encoding
    is carried (0: the encoding alone is too much). ``margin_az_deg`` / ``margin_el_deg``: the
    largest angular margin the cell's threat sectors are padded by over the radars that see it
    (:mod:`mavstealth.physics.threat`, "Robust sectors"; nan: not recorded).
    ``peak_db_per_radar`` / ``expected_peak_db_per_radar`` (R,): the worst ``|AF|^2/N`` (dB)
    over each scenario radar's padded sector, ideal and under the total positioning error, as
    the cell's Pd per radar is taken from (nan: the radar does not see the cell; ``()``: not
    recorded, a plan written before them).
    """

    ix: int
    iy: int
    center_m: tuple[float, float]
    offsets_m: np.ndarray
    phase_bits: np.ndarray
    pd_stealth: float
    pd_stealth_expected: float
    pd_baseline: float
    pd_per_radar: tuple[float, ...] = ()  # stealth (planned mode), one per scenario radar
    suppression_db: float = 0.0  # worst sector mean |AF|^2/N over the cell's radars, dB
    expected_suppression_db: float = 0.0  # the same under the total positioning error (docs/design.md section 3)
    required_tolerance_m: float = float("inf")  # ball radius that keeps it within 1 dB
    radars: tuple[int, ...] = ()  # indices of the radars synthesized against in this cell
    peak_suppression_db: float = 0.0  # worst |AF|^2/N over every radar's whole span, dB (what the cost uses)
    expected_peak_suppression_db: float = math.nan  # the same under the total positioning error
    required_flight_tolerance_m: float = math.nan  # required_tolerance_m less the encoding (nan: not recorded)
    margin_az_deg: float = math.nan  # threat sector padding, azimuth (nan: not recorded)
    margin_el_deg: float = math.nan  # threat sector padding, elevation (nan: not recorded)
    peak_db_per_radar: tuple[float, ...] = ()  # ideal, one per scenario radar (nan: unseen; (): not recorded)
    expected_peak_db_per_radar: tuple[float, ...] = ()  # the same under the total positioning error
    # Why the cell is costed as the incoherent swarm (its formation is seen more, issue 21); "": as
    # its formation. Its Pd figures are then the incoherent swarm's, its formation the map's.
    fallback: str = ""

    def __post_init__(self):
        offsets = np.array(self.offsets_m, dtype=float)
        bits = np.array(self.phase_bits, dtype=np.int8)
        if offsets.ndim != 2 or offsets.shape[1] != 3:
            raise ValueError(f"offsets_m has shape {offsets.shape}: must be (N, 3)")
        if bits.shape != (offsets.shape[0],):
            raise ValueError(f"phase_bits has shape {bits.shape}: must be ({offsets.shape[0]},)")
        offsets.setflags(write=False)
        bits.setflags(write=False)
        object.__setattr__(self, "offsets_m", offsets)
        object.__setattr__(self, "phase_bits", bits)


@dataclass(frozen=True)
class ChangePd:
    """One formation change between two held segments as the radars see it (``missions.exposure``).

    ``from_cell`` / ``to_cell`` plan cell indices (-1: the pads: forming and landing);
    ``pd_ideal`` / ``pd_expected`` the radars' largest Pd over the change, combined;
    ``worst_radar`` the radar's name ("" when none sees the change).
    """

    from_cell: int
    to_cell: int
    duration_s: float
    pd_ideal: float
    pd_expected: float
    worst_radar: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"from_cell": self.from_cell, "to_cell": self.to_cell, "duration_s": self.duration_s,
                "pd_ideal": self.pd_ideal, "pd_expected": self.pd_expected, "worst_radar": self.worst_radar}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ChangePd":
        return cls(int(d["from_cell"]), int(d["to_cell"]), _num(d["duration_s"]), _num(d["pd_ideal"]),
                   _num(d["pd_expected"]), str(d.get("worst_radar", "")))


@dataclass(frozen=True)
class PlanChanges:
    """The formation changes of the plan's missions, priced like the held cells.

    ``changes`` in flight order (the forming over the pads first, the landing last); ``path``
    how the UAVs move in them (``missions.build.ChangePath``). In the plan's Pd kind
    (``metrics.planned_with``; ideal for a plan without metrics): ``max_pd`` the largest change
    between two cells, ``held_max_pd`` the largest held cell, :attr:`flight_max_pd` the larger
    of both (the whole flight's), ``cumulative_pd`` ``1 - prod (1 - P)`` over the held cells and
    every change; ``held_pd`` per cell the held figure counted (the larger of the cell's own and its
    held segment as the waypoints encode them; absent in older plans). ``plan.json``: the optional
    ``"changes"`` object (absent in plans written before it, which read back as ``None``).
    """

    path: str
    changes: tuple[ChangePd, ...]
    max_pd: float
    held_max_pd: float
    cumulative_pd: float
    held_pd: tuple[float, ...] = ()  # per cell, the held figure counted (as encoded; () not recorded)

    @property
    def flight_max_pd(self) -> float:
        """The largest Pd of the flight: held cells and changes between cells together."""
        return max(self.max_pd, self.held_max_pd)

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "max_pd": self.max_pd, "held_max_pd": self.held_max_pd,
                "flight_max_pd": self.flight_max_pd, "cumulative_pd": self.cumulative_pd,
                "changes": [c.to_dict() for c in self.changes]} | (
                    {"held_pd": list(self.held_pd)} if self.held_pd else {})

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PlanChanges":
        return cls(str(d["path"]), tuple(ChangePd.from_dict(c) for c in d["changes"]), _num(d["max_pd"]),
                   _num(d["held_max_pd"]), _num(d["cumulative_pd"]), tuple(_num(x) for x in d.get("held_pd", ())))


@dataclass(frozen=True)
class PlanSchedule:
    """Which formation flies in each cell, once ``missions.schedule`` has chosen them.

    ``sources`` per cell (``planner``, ``forward``, ``backward``: ``missions.schedule.SOURCES``);
    ``planner_max_pd`` the held cells' largest Pd with the planner's own formations; ``max_pd`` /
    ``cumulative_pd`` the schedule's objective (held cells and changes as it priced them), in the
    plan's Pd kind. A plan carrying it is flown as it is: its cells already hold the chosen
    formations, and scheduling them again would choose among other candidates (issue 21: a second
    ``mavstealth missions`` printed "31 of 40 cells the planner's" where the first had 23).
    ``plan.json``: the optional ``"schedule"`` object (absent: the cells hold what they were
    planned with and nothing was chosen).
    """

    sources: tuple[str, ...]
    planner_max_pd: float
    max_pd: float
    cumulative_pd: float

    @property
    def planner_cells(self) -> int:
        return sum(s == "planner" for s in self.sources)

    def to_dict(self) -> dict[str, Any]:
        return {"sources": list(self.sources), "planner_max_pd": self.planner_max_pd, "max_pd": self.max_pd,
                "cumulative_pd": self.cumulative_pd}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PlanSchedule":
        return cls(tuple(str(s) for s in d["sources"]), _num(d["planner_max_pd"]), _num(d["max_pd"]),
                   _num(d["cumulative_pd"]))


@dataclass(frozen=True)
class Plan:
    """A planned swarm trajectory.

    ``mode`` (a :class:`PlanMode`, a string is converted) says which cost the path was planned with;
    ``metrics`` (:class:`PlanMetrics`; None for a plan not made by the planner) holds the path's
    figures in every Pd model and the ant colony's optimality gap;
    ``scenario_toml`` is the scenario file verbatim, so a plan directory is self-contained.
    """

    scenario_name: str
    scenario_toml: str
    mode: PlanMode
    cells: tuple[PlannedCell, ...]
    metrics: PlanMetrics | None = None
    convergence: tuple[float, ...] = ()  # ant colony best cost per iteration
    changes: PlanChanges | None = None  # the missions' formation changes, once they are laid out
    schedule: PlanSchedule | None = None  # how the cells' formations were chosen (None: as planned)

    def __post_init__(self):
        try:
            object.__setattr__(self, "mode", PlanMode(self.mode))
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in PlanMode)
            raise ValueError(f"mode = {self.mode!r}: must be one of {allowed}") from None

    @property
    def uav_count(self) -> int:
        return self.cells[0].offsets_m.shape[0]


def _cell_to_dict(c: PlannedCell) -> dict[str, Any]:
    return {
        "ix": c.ix,
        "iy": c.iy,
        "center_m": list(c.center_m),
        "offsets_m": c.offsets_m.tolist(),  # full float64 (repr reads back exactly): the missions rebuilt
        # from the file are those built from the plan in memory (rounded to 1 um they were not)
        "phase_bits": c.phase_bits.tolist(),
        "pd_stealth": c.pd_stealth,
        "pd_stealth_expected": c.pd_stealth_expected,
        "pd_baseline": c.pd_baseline,
        "pd_per_radar": list(c.pd_per_radar),
        "suppression_db": c.suppression_db,
        "expected_suppression_db": c.expected_suppression_db,
        "required_tolerance_m": c.required_tolerance_m if np.isfinite(c.required_tolerance_m) else None,
        "radars": list(c.radars),
        "peak_suppression_db": c.peak_suppression_db,
        "expected_peak_suppression_db": _json_num(c.expected_peak_suppression_db),
    } | ({} if math.isnan(c.required_flight_tolerance_m) else {  # not recorded: left out
        "required_flight_tolerance_m": _json_num(c.required_flight_tolerance_m)}) | ({  # inf: null
        k: v for k, v in (("margin_az_deg", c.margin_az_deg), ("margin_el_deg", c.margin_el_deg))
        if not math.isnan(v)}) | {  # not recorded: left out
        k: [_json_num(x) for x in v] for k, v in (("peak_db_per_radar", c.peak_db_per_radar),
                                                 ("expected_peak_db_per_radar", c.expected_peak_db_per_radar))
        if v} | ({"fallback": c.fallback} if c.fallback else {})  # per radar, null: unseen; not recorded: left out


def _json_num(x: float) -> float | None:
    """A figure for plan.json: ``null`` for inf/nan."""
    return float(x) if math.isfinite(x) else None


def _phase_bits(value) -> np.ndarray:
    """A cell's phase bits (N,) int8; ``ValueError`` unless a list of 0 and 1 (a damaged file)."""
    bits = np.array(value, dtype=object)
    if bits.ndim != 1 or not all(b in (0, 1) and not isinstance(b, str) for b in bits.tolist()):
        raise ValueError(f"phase_bits = {str(value)[:60]}: must be a list of 0 and 1")
    return bits.astype(np.int8)


def _cell_from_dict(d: dict[str, Any]) -> PlannedCell:
    tol = d.get("required_tolerance_m")
    return PlannedCell(
        ix=int(d["ix"]),
        iy=int(d["iy"]),
        center_m=(float(d["center_m"][0]), float(d["center_m"][1])),
        offsets_m=np.array(d["offsets_m"], dtype=float),
        phase_bits=_phase_bits(d["phase_bits"]),
        pd_stealth=float(d["pd_stealth"]),
        pd_stealth_expected=float(d["pd_stealth_expected"]),
        pd_baseline=float(d["pd_baseline"]),
        pd_per_radar=tuple(float(p) for p in d.get("pd_per_radar", ())),
        suppression_db=float(d.get("suppression_db", 0.0)),
        expected_suppression_db=float(d.get("expected_suppression_db", 0.0)),
        required_tolerance_m=float("inf") if tol is None else float(tol),
        radars=tuple(int(r) for r in d.get("radars", ())),
        peak_suppression_db=float(d.get("peak_suppression_db", 0.0)),
        expected_peak_suppression_db=_num(d.get("expected_peak_suppression_db")),
        required_flight_tolerance_m=_flight_tol(d),
        margin_az_deg=_num(d.get("margin_az_deg")),
        margin_el_deg=_num(d.get("margin_el_deg")),
        peak_db_per_radar=tuple(_num(x) for x in d.get("peak_db_per_radar", ())),
        expected_peak_db_per_radar=tuple(_num(x) for x in d.get("expected_peak_db_per_radar", ())),
        fallback=str(d.get("fallback", "")),
    )


def _flight_tol(d: dict[str, Any]) -> float:
    """``required_flight_tolerance_m`` read back: null is inf (no requirement), absent nan (not recorded)."""
    if "required_flight_tolerance_m" not in d:
        return math.nan
    value = d["required_flight_tolerance_m"]
    return math.inf if value is None else float(value)


def plan_to_dict(plan: Plan) -> dict[str, Any]:
    return {
        "format": PLAN_FORMAT,
        "version": PLAN_FORMAT_VERSION,
        "scenario_name": plan.scenario_name,
        "mode": plan.mode,
        "metrics": plan.metrics.to_dict() if plan.metrics is not None else {},
        "convergence": list(plan.convergence),
        "cells": [_cell_to_dict(c) for c in plan.cells],
        "scenario_toml": plan.scenario_toml,
    } | ({} if plan.changes is None else {"changes": plan.changes.to_dict()}) | (
        {} if plan.schedule is None else {"schedule": plan.schedule.to_dict()})


def plan_from_dict(d: dict[str, Any]) -> Plan:
    """Inverse of :func:`plan_to_dict`; raises ``ValueError`` naming what is wrong."""
    if not isinstance(d, dict) or d.get("format") != PLAN_FORMAT:
        raise ValueError(f"not a mavstealth plan (format must be {PLAN_FORMAT!r})")
    if d.get("version") != PLAN_FORMAT_VERSION:
        raise ValueError(f"plan version {d.get('version')!r}: this mavstealth reads version {PLAN_FORMAT_VERSION}")
    try:
        cells = tuple(_cell_from_dict(c) for c in d["cells"])
        if not cells:
            raise ValueError("cells: a plan needs at least one cell")
        metrics = d.get("metrics") or None
        schedule = None if d.get("schedule") is None else PlanSchedule.from_dict(d["schedule"])
        if schedule is not None and len(schedule.sources) != len(cells):
            raise ValueError(f"schedule.sources: {len(schedule.sources)} entries for {len(cells)} cells (one per cell)")
        return Plan(
            scenario_name=str(d["scenario_name"]),
            scenario_toml=str(d["scenario_toml"]),
            mode=str(d["mode"]),
            cells=cells,
            metrics=None if metrics is None else PlanMetrics.from_dict(metrics),
            convergence=tuple(float(x) for x in d.get("convergence", ())),
            changes=None if d.get("changes") is None else PlanChanges.from_dict(d["changes"]),
            schedule=schedule,
        )
    except (KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"malformed plan: {exc!r}") from exc
