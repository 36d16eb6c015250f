"""The Dask client of a study: a loopback ``LocalCluster`` by default, or an existing scheduler.

:func:`study_client` starts ``workers`` single-threaded worker processes on 127.0.0.1 (the
planner is Python and numpy: processes, not threads, use the cores), HTTP on 127.0.0.1 only; with
``scheduler`` it connects to ``tcp://HOST:PORT`` (``dask scheduler`` / ``dask worker``, a
Kubernetes or dask-jobqueue cluster) and starts nothing.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
from typing import Iterator

from mavstealth.model.errors import MavstealthError

LOOPBACK_HTTP = "127.0.0.1:0"
#: The local workers' Dask settings: a plan is one long task of many short numpy calls, and what
#: wakes a worker's other threads costs it dearly. Measured on a plan of the shipped scenario
#: (10 km grid, quiet machine): 5.9 s direct, 8.6 s on a default worker (+45 %), 11.2 against
#: 10.8 s (+4 %) with these:
#:
#: * the statistical profiler off (it samples the running task's stack every 10 ms), the
#:   event-loop tick at 1 s (20 ms), the system and memory monitors at 5 s and 1 s;
#: * no ``MALLOC_TRIM_THRESHOLD_=65536`` from the nanny: it switches off glibc's dynamic mmap
#:   threshold, so numpy's large temporaries are mapped and unmapped on every operation.
#:
#: ``dask worker`` users set the same through the environment (README): e.g.
#: ``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False``.
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}
_ADDRESS = re.compile(r"^(tcp|tls)://[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


def check_scheduler_address(address: str) -> str:
    """``tcp://HOST:PORT`` (or ``tls://``), else a :class:`MavstealthError` naming ``--scheduler``."""
    if not _ADDRESS.match(address or "") or not 0 < int(address.rsplit(":", 1)[1]) < 65536:
        raise MavstealthError(f"--scheduler {address!r}: must be tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786)")
    return address


@contextlib.contextmanager
def study_client(scheduler: str | None = None, workers: int | None = None, *, processes: bool = True,
                 timeout_s: float = 10.0) -> Iterator["distributed.Client"]:  # noqa: F821
    """A ``distributed.Client`` for the ``with`` block (the local cluster is closed after it).

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler; None: a ``LocalCluster`` on 127.0.0.1.
    workers : int, optional
        Local worker processes (default: every core); ignored with ``scheduler``.
    processes : bool
        Local workers as processes (default) or threads of this process (tests).
    timeout_s : float
        How long to wait for the scheduler.
    """
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        check_scheduler_address(scheduler)
        try:
            client = Client(scheduler, timeout=timeout_s)
        except (OSError, TimeoutError) as exc:
            raise MavstealthError(f"--scheduler {scheduler}: cannot connect ({type(exc).__name__}: {exc})") from None
        with client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    # Worker processes talk TCP on 127.0.0.1 only; threads of this process use Dask's in-process
    # transport. The scheduler and the workers always serve HTTP (health, metrics; the dashboard
    # needs bokeh): on 127.0.0.1 at a free port, never the machine's other addresses or 8787.
    where = {"host": "127.0.0.1"} if processes else {}
    with dask.config.set(WORKER_CONFIG), LocalCluster(n_workers=n, threads_per_worker=1, processes=processes, dashboard_address=LOOPBACK_HTTP,
                      worker_dashboard_address=LOOPBACK_HTTP, silence_logs=logging.ERROR, **where) as cluster, \
            Client(cluster) as client:
        yield client
