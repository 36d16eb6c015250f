"""The study's tasks as Dask futures: resume from ``DIR/tasks``, record as they finish, report progress.

:func:`dask_runner` gives the :data:`~mavstealth.planning.study.TaskRunner` that
:func:`mavstealth.planning.study.run_study` calls: tasks whose result file exists are read back
(failed ones too, unless ``retry_failed``), the others are submitted (one future per task,
:func:`mavstealth.cluster.worker.run_task`); each result is written to its file the moment it
arrives, so a killed study loses only the tasks that were running. A task that raises on the
worker (not a planning error, which the task returns as its ``error``) is recorded failed with
its exception; a lost worker's tasks are rescheduled by Dask itself (its ``allowed-failures``).
:func:`local_runner` runs a single-plan study in this process instead, its map on a process pool
(one Dask worker would plan it on one core), with the same files and the same resume.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, replace
from typing import Callable, ContextManager, Iterator, Sequence

from mavstealth.cluster.results import TaskStore
from mavstealth.cluster.worker import price_changes, run_task
from mavstealth.planning.cost_map import SynthesisSettings
from mavstealth.planning.study import StudyTask, TaskResult, TaskRunner


@dataclass(frozen=True)
class Progress:
    """Tasks ``done`` (ok), ``failed``, ``running`` on a worker now, ``reused`` from DIR, of ``total``."""

    done: int
    failed: int
    running: int
    reused: int
    total: int


def _running(client, keys: set[str]) -> int:
    try:
        processing = client.processing()
    except Exception:  # noqa: BLE001 - progress only: a scheduler hiccup must not stop the study
        return 0
    return sum(1 for ks in processing.values() for k in ks if k in keys)


def _resumable(store: TaskStore, execute, retry_failed: bool, progress) -> TaskRunner:
    """Read the finished tasks back from ``store``; ``execute(todo, settings, counts, report)``
    yields the others' results, which are stored here as they arrive."""

    def run(tasks: Sequence[StudyTask], settings: SynthesisSettings) -> Iterator[TaskResult]:
        counts = {"done": 0, "failed": 0, "reused": 0}
        todo = []
        for t in tasks:
            r = store.load(t.task_id)
            if r is not None and (r.ok or not retry_failed):
                counts["reused"] += 1
                counts["done" if r.ok else "failed"] += 1
                yield r
            else:
                todo.append(t)

        def report(running: int = 0) -> None:
            if progress:
                progress(Progress(counts["done"], counts["failed"], running, counts["reused"], len(tasks)))

        report()
        if not todo:
            return
        with contextlib.closing(execute(todo, settings, report)) as results:  # closed (cluster, pool) on a crash
            for result in results:
                store.save(result)
                counts["done" if result.ok else "failed"] += 1
                report()
                yield result

    return run


def dask_runner(client_factory: Callable[[], ContextManager], store: TaskStore, *, cache_dir: str | None,
                use_cache: bool, retry_failed: bool = False, progress: Callable[[Progress], None] | None = None,
                poll_s: float = 0.2) -> TaskRunner:
    """A task runner on the client that ``client_factory()`` opens (only when a task is left to run)."""

    def execute(todo, settings, report):
        with client_factory() as client:
            yield from _submit(client, todo, settings, cache_dir, use_cache, report, poll_s)

    return _resumable(store, execute, retry_failed, progress)


def local_runner(store: TaskStore, *, parallel_map_factory: Callable[[], ContextManager], cache=None,
                 retry_failed: bool = False, progress: Callable[[Progress], None] | None = None,
                 on_outcome=None) -> TaskRunner:
    """A task runner in this process, one task after the other, each plan's formation map on the
    pool ``parallel_map_factory()`` opens (for a study of a single plan, which one Dask worker
    would run on one core); same files, same resume as :func:`dask_runner`."""
    from mavstealth.planning.study import evaluate_task

    def execute(todo, settings, report):
        with parallel_map_factory() as parallel_map:
            for t in todo:
                report(1)
                result = evaluate_task(t, settings=settings, cache=cache, parallel_map=parallel_map,
                                       price_changes=price_changes, on_outcome=on_outcome)
                yield replace(result, worker="local", rows=tuple(r | {"worker": "local"} for r in result.rows))

    return _resumable(store, execute, retry_failed, progress)


def _submit(client, todo, settings, cache_dir, use_cache, report, poll_s) -> Iterator[TaskResult]:
    from distributed import as_completed

    futures = {}
    # Dask starts tasks in submission order: the highest bands first, they take longest (more
    # wavelengths across the formation box), so the study does not end on one long task.
    for t in sorted(todo, key=lambda t: -t.scenario.swarm.freq_hz):
        fut = client.submit(run_task, t, settings, cache_dir, use_cache, key=f"mavstealth-study-{t.task_id}",
                            pure=False)
        futures[fut.key] = (fut, t)
    pending = set(futures)
    ac = as_completed([f for f, _ in futures.values()])
    last = 0.0
    try:
        while not ac.is_empty():
            batch = ac.next_batch(block=False)
            if not batch:
                now = time.monotonic()
                if now - last > 1.0:
                    report(_running(client, pending))
                    last = now
                time.sleep(poll_s)
                continue
            for fut in batch:
                _, task = futures[fut.key]
                pending.discard(fut.key)
                try:
                    # a finished task whose result sat on a worker that died since is recomputed by
                    # Dask: result() waits for it (its status is no longer "finished" meanwhile)
                    result = fut.result()
                except Exception as exc:  # the task's own error, or Dask gave up on it (KilledWorker)
                    result = TaskResult(task.task_id, (), f"{type(exc).__name__}: {exc}")
                yield result
                report(_running(client, pending))
    finally:
        with contextlib.suppress(Exception):
            client.cancel([f for f, _ in futures.values() if f.key in pending])
