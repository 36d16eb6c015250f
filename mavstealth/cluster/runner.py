"""The study's tasks as Dask futures: resume from ``DIR/tasks``, record as they finish, report progress.

:func:`dask_runner` gives the :data:`~mavstealth.planning.study.TaskRunner` that
:func:`mavstealth.planning.study.run_study` calls: tasks whose result file exists are read back
(failed ones too, unless ``retry_failed``), the others are submitted (one future per task,
:func:`mavstealth.cluster.worker.run_task`); each result is written to its file the moment it
arrives, so a killed study loses only the tasks that were running. A task that raises on the
worker (not a planning error, which the task returns as its ``error``) is recorded failed with
its exception; a lost worker's tasks are rescheduled by Dask itself (its ``allowed-failures``).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from typing import Callable, ContextManager, Iterator, Sequence

from mavstealth.cluster.results import TaskStore
from mavstealth.cluster.worker import run_task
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


def dask_runner(client_factory: Callable[[], ContextManager], store: TaskStore, *, cache_dir: str | None,
                use_cache: bool, retry_failed: bool = False, progress: Callable[[Progress], None] | None = None,
                poll_s: float = 0.2) -> TaskRunner:
    """A task runner on the client that ``client_factory()`` opens (only when a task is left to run)."""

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
        with client_factory() as client:
            yield from _submit(client, todo, settings, store, cache_dir, use_cache, counts, report, poll_s)

    return run


def _submit(client, todo, settings, store, cache_dir, use_cache, counts, report, poll_s) -> Iterator[TaskResult]:
    from distributed import as_completed

    futures = {}
    for t in todo:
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
                if fut.status == "finished":
                    result = fut.result()
                else:
                    exc = fut.exception()
                    result = TaskResult(task.task_id, (), f"{type(exc).__name__}: {exc}")
                store.save(result)
                counts["done" if result.ok else "failed"] += 1
                report(_running(client, pending))
                yield result
    finally:
        with contextlib.suppress(Exception):
            client.cancel([f for f, _ in futures.values() if f.key in pending])
