"""What a Dask worker runs for one study task.

:func:`run_task` evaluates the task (:func:`mavstealth.planning.study.evaluate_task`) with the
worker's own formation-map cache: ``cache_dir`` as seen by the worker, ``{worker}`` in it
replaced by the worker's name (one directory per worker; leave it out to share one, e.g. on a
shared filesystem), None for the worker's default (``~/.cache/mavstealth/cellmaps``). The rows
are stamped with the worker's name.

Formation changes are priced (when the task asks) by the missions stage: the stealth plan's
missions are built and every change evaluated (:mod:`mavstealth.missions.exposure`).
"""

from __future__ import annotations

from dataclasses import replace

from mavstealth.io.atomic import safe_file_name
from mavstealth.io.cellmap_cache import DiskCellMapCache
from mavstealth.model.plan import Plan
from mavstealth.model.scenario import Scenario
from mavstealth.planning.cost_map import SynthesisSettings
from mavstealth.planning.study import StudyTask, TaskResult, evaluate_task


def worker_name() -> str:
    """The Dask worker's name (its address when unnamed); ``"local"`` outside a worker."""
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return "local"
    return str(w.name if w.name is not None else w.address)


def cache_for(cache_dir: str | None, use_cache: bool, worker: str) -> DiskCellMapCache | None:
    if not use_cache:
        return None
    if cache_dir is None:
        return DiskCellMapCache()
    return DiskCellMapCache(cache_dir.replace("{worker}", safe_file_name(worker, "worker")))


def price_changes(plan: Plan, scenario: Scenario) -> tuple[float, float, float]:
    """Max Pd over the plan's formation changes, the cumulative Pd of its cells and changes and
    the held cells' max Pd, of the plan as its missions fly it."""
    from mavstealth.missions.build import build_missions
    from mavstealth.missions.exposure import plan_changes

    report = build_missions(plan, scenario)
    pc = plan_changes(report.plan or plan, scenario, report.changes, report.change_path, report.held_encoded_pd)  # as flown (missions.schedule)
    return float(pc.max_pd), float(pc.cumulative_pd), float(pc.held_max_pd)


def run_task(task: StudyTask, settings: SynthesisSettings, cache_dir: str | None, use_cache: bool) -> TaskResult:
    """One task on this worker (the function the study submits)."""
    name = worker_name()
    result = evaluate_task(task, settings=settings, cache=cache_for(cache_dir, use_cache, name),
                           price_changes=price_changes)
    return replace(result, worker=name, rows=tuple(r | {"worker": name} for r in result.rows))
