"""The process pool the formation map is synthesized on, created at the edge and passed in.

:func:`process_map` gives the planner's ``parallel_map`` (see
:data:`mavstealth.planning.cost_map.ParallelMap`): results come back as they finish, which
keeps every core busy to the end. The pool's processes start on the first job, so a map read
from the cache starts none.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Iterable, Iterator, Sequence


@contextlib.contextmanager
def process_map(workers: int | None = None) -> Iterator[Callable[[Callable, Sequence], Iterable] | None]:
    """A ``parallel_map(fn, jobs)`` over ``workers`` processes (None: every core), for the
    ``with`` block; None when that is one process (the planner then runs the jobs itself)."""
    workers = workers or os.cpu_count() or 1
    if workers <= 1:
        yield None
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        def parallel_map(fn: Callable, jobs: Sequence) -> Iterator:
            futures = [pool.submit(fn, job) for job in jobs]
            for fut in as_completed(futures):
                yield fut.result()

        yield parallel_map
