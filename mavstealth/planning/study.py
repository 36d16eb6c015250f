"""Studies: the paper's Table 1 (the shipped layout) and Table 2 (random six-radar layouts),
over any sweep of scenario fields (:mod:`mavstealth.planning.sweep`).

A study is a list of independent :class:`StudyTask` (one per sweep point and layout), each a
pure, seeded function of its inputs (:func:`evaluate_task`: one plan of both modes -> a
:class:`TaskResult` with one row of figures per mode). Who runs the tasks is the caller's
choice (``run_tasks`` of :func:`run_study`: one after the other here, a Dask cluster in
:mod:`mavstealth.cluster`); the same tasks give the same rows wherever they run.

Table 2 of the paper averages 40 planning runs "with the radar randomly distributed over the
area", the start and the goal unchanged. :func:`random_layouts` draws such layouts: every radar
uniform over the region, at least ``clearance_km`` (50 km, at most a quarter of the start-goal
distance) from the start and the goal: the paper's non-stealth max Pd of 0.21 on average means
its take-off and landing areas were not under a radar (the incoherent swarm of the shipped
scenario is seen with Pd 0.01 at 54 km); the scenario's radars' parameters are reused in order.
With a sweep the same layouts (radar positions) are flown at every point, with the point's radars.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from mavstealth.model.errors import MavstealthError, PlanningError, ScenarioError
from mavstealth.model.plan import Plan, PlanMetrics
from mavstealth.model.scenario import Radar, Scenario
from mavstealth.physics import flight_error
from mavstealth.planning.cost_map import CellMapCache, ParallelMap, SynthesisSettings
from mavstealth.planning.planner import PlanOutcome, plan_scenario, validate
from mavstealth.planning.sweep import PowerPolicy, Sweep, SweepPoint, check_sweep

# The paper's figures.
PAPER_TABLE1 = {
    "stealth": {"length_km": 262.4, "max_pd": 0.012, "mean_pd": 0.0008},
    "baseline": {"length_km": 303.8, "max_pd": 0.23, "mean_pd": 0.0711},
}
PAPER_TABLE2 = {
    "stealth": {"length_km": 266.7, "max_pd": 0.017},
    "baseline": {"length_km": 347.2, "max_pd": 0.21},
}
PAPER_STRAIGHT_LINE_KM = 282.8

#: Per mode: the flown path's figures, then the colony's and the optimum's eq. (15) cost and the gap.
METRIC_KEYS = ("length_km", "max_pd", "mean_pd", "cumulative_pd", "cells", "cost", "optimum_cost", "aco_gap")


def random_layouts(scenario: Scenario, count: int, rng: np.random.Generator,
                   clearance_km: float = 50.0) -> list[tuple[Radar, ...]]:
    """``count`` random layouts of ``len(scenario.radars)`` radars each (see the module docstring).

    Layouts whose blocked radar cells would cut the goal off are redrawn.
    """
    reg = scenario.region
    start = np.array([scenario.start.x_km, scenario.start.y_km])
    goal = np.array([scenario.goal.x_km, scenario.goal.y_km])
    clearance_km = min(clearance_km, 0.25 * float(np.hypot(*(goal - start))))
    layouts = []
    while len(layouts) < count:
        radars = []
        for i, template in enumerate(scenario.radars):
            for _ in range(100000):
                p = rng.uniform([0.0, 0.0], [reg.width_km, reg.height_km])
                if min(np.hypot(*(p - start)), np.hypot(*(p - goal))) >= clearance_km:
                    break
            else:
                raise ScenarioError("region", (reg.width_km, reg.height_km),
                                    f"leaves no room for radars {clearance_km:g} km from start and goal")
            radars.append(replace(template, name=f"R{i + 1}", x_km=round(float(p[0]), 2), y_km=round(float(p[1]), 2)))
        candidate = scenario.with_radars(tuple(radars))
        try:
            validate(candidate)
        except (ScenarioError, PlanningError):
            continue
        layouts.append(tuple(radars))
    return layouts


MODES = ("stealth", "baseline")
#: The stealth rows' Pd under the measured flight error (``flight_error_<key>``, issue 21 part 6).
FLIGHT_ERROR_KEYS = ("path_max_median", "path_max_p95", "cumulative_median", "cumulative_p95")
PD_KINDS = ("ideal", "expected", "baseline")

#: What a task's rows say about formation changes (column ``pd_source``).
HELD_ONLY = "held"  # the held segments' figures; formation changes not priced
WITH_CHANGES = "held+changes"  # the changes priced too (``change_max_pd``, ``cumulative_pd_with_changes``,
#                                ``held_max_pd_flown``: of the plan as its missions fly it)

#: ``price_changes(plan, scenario) -> (max Pd over the changes, cumulative Pd of cells and changes,
#: max Pd of the held cells)``, all of the plan as its missions fly it (the missions stage may
#: reschedule formations): the missions stage's pricing of the stealth plan's formation changes
#: (given by the edge, which may import :mod:`mavstealth.missions`; the planning core does not).
ChangePricer = Callable[[Plan, Scenario], tuple[float, float, float]]


@dataclass(frozen=True)
class StudyTask:
    """One plan evaluation of a study: a sweep point's scenario with one radar layout.

    ``layout`` 0 is the scenario's own layout (Table 1), ``i >= 1`` random layout ``i``.
    ``task_id`` is derived from every input, so a restarted study finds its finished tasks.
    """

    task_id: str
    point_index: int
    point: SweepPoint
    layout: int
    scenario: Scenario = field(repr=False)
    colony_seed: int | None = None
    price_changes: bool = False

    @property
    def label(self) -> str:
        """The scenario's name for its own layout, ``layout i`` for random layout ``i`` (as ``study.json``)."""
        return self.scenario.name if self.layout == 0 else f"layout {self.layout}"


@dataclass(frozen=True)
class TaskResult:
    """The rows of one task (one per mode, :data:`MODES` order), or its error (rows empty)."""

    task_id: str
    rows: tuple[dict[str, Any], ...]
    error: str = ""  # "ErrorType: message"; "" when the task succeeded
    seconds: float = 0.0
    worker: str = ""

    @property
    def ok(self) -> bool:
        return not self.error

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task_id, "status": "ok" if self.ok else "failed", "error": self.error,
                "seconds": self.seconds, "worker": self.worker, "rows": [dict(r) for r in self.rows]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TaskResult":
        return cls(str(d["task"]), tuple(dict(r) for r in d["rows"]), str(d.get("error", "")),
                   float(d.get("seconds", 0.0)), str(d.get("worker", "")))


def task_id(scenario: Scenario, point_index: int, layout: int, colony_seed: int | None,
            settings: SynthesisSettings, price_changes: bool) -> str:
    """``p<point>-l<layout>-<hash>``: the hash of every input of the task (not the file name)."""
    text = repr((replace(scenario, source=None), colony_seed, settings, price_changes))
    return f"p{point_index:03d}-l{layout:03d}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def study_tasks(scenario: Scenario, *, random_count: int = 0, seed: int | None = 0, sweep: Sweep = Sweep(),
                power: PowerPolicy = PowerPolicy.SAME_RANGE, scenario_layout: bool = True,
                colony_seed: int | None = None, settings: SynthesisSettings = SynthesisSettings(),
                price_changes: bool = False) -> tuple[StudyTask, ...]:
    """Every task of a study, in table order (points, then layouts); validates the sweep first.

    Raises
    ------
    ScenarioError
        A bad ``--sweep`` field or value (:func:`~mavstealth.planning.sweep.check_sweep`), or a
        point whose scenario cannot be planned at all (:func:`~mavstealth.planning.planner.validate`).
    """
    points = sweep.points()
    scenarios = check_sweep(scenario, sweep, power)
    for point, sc in zip(points, scenarios):
        try:
            validate(sc)
        except (ScenarioError, PlanningError) as exc:
            if not point.items:
                raise
            raise ScenarioError(f"--sweep {point.label}", "", str(exc)) from None
    layouts = random_layouts(scenario, random_count, np.random.default_rng(seed)) if random_count else []
    tasks = []
    for pi, (point, sc) in enumerate(zip(points, scenarios)):
        chosen = ([(0, sc)] if scenario_layout else []) + [
            (i + 1, sc.with_radars(tuple(replace(r, name=lr.name, x_km=lr.x_km, y_km=lr.y_km)
                                         for r, lr in zip(sc.radars, radars))))
            for i, radars in enumerate(layouts)
        ]
        for layout, s in chosen:
            tasks.append(StudyTask(task_id(s, pi, layout, colony_seed, settings, price_changes), pi, point, layout, s,
                                   colony_seed, price_changes))
    return tuple(tasks)


def _mode_row(task: StudyTask, plan: Plan, mode: str, change: tuple[float, float, float] | None) -> dict[str, Any]:
    m: PlanMetrics = plan.metrics
    sc = task.scenario
    row: dict[str, Any] = {"task": task.task_id, "point": task.point_index, "point_label": task.point.label}
    row.update(task.point.as_dict())
    row.update(layout=task.layout, label=task.label, mode=mode, planned_with=str(m.planned_with),
               freq_hz=sc.swarm.freq_hz, tolerance_m=sc.swarm.tolerance_m, uav_count=sc.swarm.uav_count,
               tx_power_w=sc.radars[0].tx_power_w, detection_model=sc.detection.model.value)
    row.update({k: float(getattr(m, k)) if k != "cells" else int(m.cells) for k in METRIC_KEYS})
    row["optimum_length_km"] = float(m.optimum_length_km)
    row["flown_path"] = str(m.flown_path)
    for kind in PD_KINDS:
        p = m.pd.get(kind)
        for fig in ("max_pd", "mean_pd", "cumulative_pd"):
            row[f"{fig}_{kind}"] = float(getattr(p, fig)) if p is not None else math.nan
    # The stealth path's worst expected peak |AF|^2/N toward a radar it synthesized against, and the
    # detection range that leaves (R ~ sigma^(1/4), eq. 6) relative to the incoherent swarm's.
    if mode == "stealth":
        synth = [c.expected_peak_suppression_db for c in plan.cells if c.radars]
        worst = max(synth) if synth else math.nan
        row["worst_peak_suppression_db"] = float(m.worst_peak_suppression_db)
        row["worst_expected_peak_db"] = float(worst)
        row["range_ratio"] = float(10 ** (worst / 40)) if synth else math.nan
    else:
        row["worst_peak_suppression_db"] = 0.0
        row["worst_expected_peak_db"] = 0.0
        row["range_ratio"] = 1.0
    # the Pd under the measured flight error (mavstealth.physics.flight_error): the stealth plan's
    # formations flown with SITL's error, scanned; the baseline is priced incoherent (nan here)
    fe_pd = flight_error.path_pd_under_error(sc, plan.cells, rng=np.random.default_rng(0)) if mode == "stealth" else None
    for key in FLIGHT_ERROR_KEYS:
        row[f"flight_error_{key}"] = float(getattr(fe_pd, key)) if fe_pd is not None else math.nan
    row["pd_source"] = WITH_CHANGES if change is not None else HELD_ONLY
    row["change_max_pd"] = float(change[0]) if change is not None else math.nan
    row["cumulative_pd_with_changes"] = float(change[1]) if change is not None else math.nan
    row["held_max_pd_flown"] = float(change[2]) if change is not None else math.nan
    return row


def evaluate_task(task: StudyTask, *, settings: SynthesisSettings = SynthesisSettings(),
                  cache: CellMapCache | None = None, parallel_map: ParallelMap | None = None,
                  price_changes: ChangePricer | None = None,
                  on_outcome: Callable[[StudyTask, PlanOutcome], None] | None = None) -> TaskResult:
    """Plan the task's scenario (both modes) and return its rows; a planning or mission error
    (:class:`~mavstealth.model.errors.MavstealthError`) is returned as the task's ``error``.

    Pure and seeded: the colony seed is the task's (default the scenario's ``planner.seed``),
    the formations the scenario's ``formation.seed``; only ``seconds`` depends on the machine.
    ``price_changes`` prices the stealth plan's formation changes when the task asks for it;
    ``on_outcome(task, outcome)`` receives the plans (e.g. to draw the map of the scenario layout).
    """
    t0 = time.perf_counter()
    try:
        out = plan_scenario(task.scenario, settings=settings, cache=cache, parallel_map=parallel_map,
                            seed=task.colony_seed)
        if on_outcome is not None:
            on_outcome(task, out)
        change = None
        if task.price_changes:
            if price_changes is None:
                raise MavstealthError("the study asks for formation-change figures but no pricer was given")
            change = price_changes(out.stealth, task.scenario)
        rows = (_mode_row(task, out.stealth, "stealth", change), _mode_row(task, out.baseline, "baseline", None))
    except MavstealthError as exc:
        return TaskResult(task.task_id, (), f"{type(exc).__name__}: {exc}", time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    return TaskResult(task.task_id, tuple(r | {"seconds": seconds} for r in rows), "", seconds)


#: ``run_tasks(tasks, settings) -> results`` (any order): who evaluates a study's tasks.
TaskRunner = Callable[[Sequence[StudyTask], SynthesisSettings], Iterable[TaskResult]]


@dataclass(frozen=True)
class StudyRow:
    """One planning run: the metrics of both modes."""

    label: str
    stealth: dict[str, Any]
    baseline: dict[str, Any]
    seconds: float


def _study_row(task: StudyTask, result: TaskResult) -> StudyRow:
    def pick(row: dict[str, Any]) -> dict[str, Any]:
        return {k: row[k] for k in METRIC_KEYS} | {"flown_path": row["flown_path"]} | {"pd": {kind: {f: row[f"{f}_{kind}"] for f in
                                                                 ("max_pd", "mean_pd", "cumulative_pd")}
                                                          for kind in PD_KINDS}}

    stealth, baseline = result.rows
    return StudyRow(task.label, pick(stealth), pick(baseline), result.seconds)


@dataclass(frozen=True)
class Study:
    """A study's tasks and their results (same order). ``table1`` / ``layouts`` are the first
    sweep point's scenario layout and random layouts (the paper's tables; failed tasks left out)."""

    tasks: tuple[StudyTask, ...]
    results: tuple[TaskResult, ...]
    seed: int | None
    seconds: float
    sweep: Sweep = Sweep()
    power: PowerPolicy = PowerPolicy.SAME_RANGE
    outcome: PlanOutcome | None = None  # the scenario layout's (in-process runs of that layout only)

    def rows(self) -> list[dict[str, Any]]:
        """The tidy table: one row per (point, layout, mode), in task order; failed tasks left out."""
        return [dict(r) for res in self.results for r in res.rows]

    def failures(self) -> list[TaskResult]:
        return [r for r in self.results if not r.ok]

    def _first_point(self, layout_filter) -> list[StudyRow]:
        return [_study_row(t, r) for t, r in zip(self.tasks, self.results)
                if t.point_index == 0 and layout_filter(t.layout) and r.ok]

    @property
    def table1(self) -> StudyRow | None:
        rows = self._first_point(lambda i: i == 0)
        return rows[0] if rows else None

    @property
    def layouts(self) -> tuple[StudyRow, ...]:
        return tuple(self._first_point(lambda i: i > 0))

    def table2_means(self) -> dict[str, dict[str, float]]:
        """Means over the random layouts of every metric, per mode (empty without layouts)."""
        layouts = self.layouts
        if not layouts:
            return {}
        return {mode: {k: float(np.mean([getattr(r, mode)[k] for r in layouts])) for k in METRIC_KEYS}
                for mode in MODES}

    def table2_medians(self) -> dict[str, dict[str, float]]:
        layouts = self.layouts
        if not layouts:
            return {}
        return {mode: {k: float(np.median([getattr(r, mode)[k] for r in layouts])) for k in METRIC_KEYS}
                for mode in MODES}

    def optimum_flown_counts(self) -> dict[str, int]:
        """Per mode, in how many random layouts the plan flies the optimum (the colony missed it)."""
        return {mode: sum(getattr(r, mode)["flown_path"] == "optimum" for r in self.layouts) for mode in MODES}

    def direction_counts(self) -> dict[str, int]:
        """In how many layouts stealth was shorter, and had the lower max Pd."""
        layouts = self.layouts
        return {
            "shorter": sum(r.stealth["length_km"] < r.baseline["length_km"] - 1e-9 for r in layouts),
            "not_longer": sum(r.stealth["length_km"] <= r.baseline["length_km"] + 1e-9 for r in layouts),
            "lower_max_pd": sum(r.stealth["max_pd"] < r.baseline["max_pd"] for r in layouts),
            "layouts": len(layouts),
        }

    def to_dict(self) -> dict[str, Any]:
        """``study.json``: the first point's Tables 1 and 2 beside the paper's."""
        return {
            "table1": _row_dict(self.table1) if self.table1 else None,
            "paper_table1": PAPER_TABLE1,
            "layouts": [_row_dict(r) for r in self.layouts],
            "table2_mean": self.table2_means(),
            "table2_median": self.table2_medians(),
            "paper_table2": PAPER_TABLE2,
            "direction": self.direction_counts() if self.layouts else {},
            "optimum_flown": self.optimum_flown_counts() if self.layouts else {},
            "seed": self.seed,
            "seconds": self.seconds,
            "failed": [{"task": r.task_id, "error": r.error} for r in self.failures()],
        }


def _row_dict(r: StudyRow) -> dict[str, Any]:
    return {"label": r.label, "stealth": r.stealth, "baseline": r.baseline, "seconds": r.seconds}


def in_process_runner(*, cache: CellMapCache | None = None, parallel_map: ParallelMap | None = None,
                      price_changes: ChangePricer | None = None,
                      progress: Callable[[str, int, int], None] | None = None) -> TaskRunner:
    """Run the tasks here, one after the other (each plan's map on ``parallel_map``)."""
    def run(tasks: Sequence[StudyTask], settings: SynthesisSettings) -> Iterable[TaskResult]:
        if progress:
            progress("tasks", 0, len(tasks))
        for i, t in enumerate(tasks):
            yield evaluate_task(t, settings=settings, cache=cache, parallel_map=parallel_map,
                                price_changes=price_changes)
            if progress:
                progress("tasks", i + 1, len(tasks))

    return run


def run_study(
    scenario: Scenario,
    *,
    random_count: int = 0,
    seed: int | None = None,
    settings: SynthesisSettings = SynthesisSettings(),
    cache: CellMapCache | None = None,
    parallel_map: ParallelMap | None = None,
    colony_seed: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    sweep: Sweep = Sweep(),
    power: PowerPolicy = PowerPolicy.SAME_RANGE,
    scenario_layout: bool = True,
    price_changes: bool = False,
    run_tasks: TaskRunner | None = None,
) -> Study:
    """Table 1 on the scenario's own layout and ``random_count`` random layouts (Table 2), at
    every point of ``sweep`` (none: the scenario as it is).

    Every task is validated before any runs (:func:`study_tasks`). ``run_tasks`` evaluates them
    (default :func:`in_process_runner` with ``cache``, ``parallel_map`` and ``progress``, which
    receives ``("tasks", done, total)``); results come back in any order and are put in task order.
    """
    t0 = time.perf_counter()
    if random_count and seed is None:
        seed = 0
    tasks = study_tasks(scenario, random_count=random_count, seed=seed, sweep=sweep, power=power,
                        scenario_layout=scenario_layout, colony_seed=colony_seed, settings=settings,
                        price_changes=price_changes)
    runner = run_tasks or in_process_runner(cache=cache, parallel_map=parallel_map, progress=progress)
    by_id = {r.task_id: r for r in runner(tasks, settings)}
    missing = [t.task_id for t in tasks if t.task_id not in by_id]
    if missing:
        raise MavstealthError(f"the study's runner returned no result for {len(missing)} tasks ({missing[0]}, ...)")
    return Study(tasks=tasks, results=tuple(by_id[t.task_id] for t in tasks), seed=seed,
                 seconds=time.perf_counter() - t0, sweep=sweep, power=power)


def fmt_pd(x: float) -> str:
    return f"{x:.4f}" if x >= 1e-3 or x == 0 else f"{x:.2e}"


# ---- summaries of a study's rows (the table, read back from any source) ----------------------------

#: A stealth advantage counts while the median over layouts of ``baseline max Pd - stealth max Pd``
#: exceeds this (one percentage point of Pd).
ADVANTAGE_MARGIN_PD = 0.01


def _quartiles(values) -> tuple[float, float, float]:
    v = np.asarray([x for x in values if x == x], dtype=float)
    if not v.size:
        return (math.nan,) * 3
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return float(q1), float(med), float(q3)


def point_summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per sweep point and mode: layouts, mean length, quartiles of max Pd over the layouts."""
    groups: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((int(r["point"]), str(r["mode"])), []).append(r)
    out = []
    for (point, mode), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], MODES.index(kv[0][1]))):
        q1, med, q3 = _quartiles(r["max_pd"] for r in rs)
        out.append({"point": point, "point_label": rs[0]["point_label"], "mode": mode, "layouts": len(rs),
                    "freq_hz": rs[0]["freq_hz"], "tolerance_m": rs[0]["tolerance_m"],
                    "mean_length_km": float(np.mean([r["length_km"] for r in rs])),
                    "max_pd_q1": q1, "max_pd_median": med, "max_pd_q3": q3,
                    "range_ratio_median": _quartiles(r["range_ratio"] for r in rs)[1],
                    "aco_gap_median": _quartiles(r["aco_gap"] for r in rs)[1],
                    "flight_error_max_median": _quartiles(r.get("flight_error_path_max_median", math.nan)
                                                          for r in rs)[1],
                    "flight_error_max_p95": _quartiles(r.get("flight_error_path_max_p95", math.nan) for r in rs)[1],
                    "optimum_flown": sum(r.get("flown_path") == "optimum" for r in rs)})
    return out


def advantage_by_band(rows: Sequence[dict[str, Any]],
                      margin_pd: float = ADVANTAGE_MARGIN_PD) -> list[dict[str, Any]]:
    """Per band (``freq_hz``) and tolerance: the median over layouts (and any other swept field) of
    the paired ``baseline max Pd - stealth max Pd``, and the tolerance from which on it stays at
    or under ``margin_pd`` (None: it never does within the sweep).

    Returns one dict per band: ``freq_hz``, ``tolerances_m``, ``advantage`` (same order),
    ``disappears_at_m``.
    """
    pairs: dict[tuple[float, float], list[float]] = {}
    by_task: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        by_task.setdefault(str(r["task"]), {})[str(r["mode"])] = r
    for modes in by_task.values():
        if set(modes) != set(MODES):
            continue
        s, b = modes["stealth"], modes["baseline"]
        pairs.setdefault((float(s["freq_hz"]), float(s["tolerance_m"])), []).append(b["max_pd"] - s["max_pd"])
    out = []
    for f in sorted({f for f, _ in pairs}):
        tols = sorted(t for g, t in pairs if g == f)
        adv = [float(np.median(pairs[(f, t)])) for t in tols]
        gone = None
        for i in range(len(tols)):
            if all(a <= margin_pd for a in adv[i:]):
                gone = tols[i]
                break
        out.append({"freq_hz": f, "tolerances_m": tols, "advantage": adv, "disappears_at_m": gone})
    return out
