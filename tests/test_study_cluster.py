"""A real Dask cluster on loopback (issue 14): ``dask scheduler`` and two ``dask worker``
processes started here on free 127.0.0.1 ports, the study connected with ``--scheduler``,
gives the same table as the in-process LocalCluster; the processes are stopped by PID."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_study import TINY, same_rows, table

DASK = Path(sys.executable).with_name("dask")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening_hosts(pids) -> set[str]:
    """The addresses the processes ``pids`` listen on (TCP, from /proc)."""
    inodes = set()
    for pid in pids:
        fd_dir = Path(f"/proc/{pid}/fd")
        for fd in fd_dir.iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    hosts = set()
    for proc_table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        for line in Path(proc_table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # LISTEN
                raw = bytes.fromhex(f[1].split(":")[0])
                if width == 8:
                    hosts.add(socket.inet_ntop(socket.AF_INET, raw[::-1]))
                else:
                    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                    hosts.add(socket.inet_ntop(socket.AF_INET6, words))
    return hosts


def wait_for_workers(address: str, n: int, timeout_s: float = 40.0) -> None:
    from distributed import Client

    deadline = time.monotonic() + timeout_s
    with Client(address, timeout=timeout_s) as client:
        while len(client.scheduler_info()["workers"]) < n:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{n} workers did not join {address}")
            time.sleep(0.2)


@pytest.fixture
def loopback_cluster(cluster_processes):
    return cluster_processes[0]


@pytest.fixture
def cluster_processes(tmp_path):
    """``(tcp://127.0.0.1:PORT, [scheduler, worker w0, worker w1] Popen)``: a scheduler with two
    single-threaded workers (stopped after, by PID)."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path),
               # the worker settings the README gives dask worker users (mavstealth.cluster.engine.WORKER_CONFIG)
               DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False", DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL="1s",
               DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL="5s",
               DASK_DISTRIBUTED__WORKER__MEMORY__MONITOR_INTERVAL="1s")
    logs = tmp_path / "dask-logs"
    logs.mkdir()
    procs = []

    def start(name, *args):
        log = open(logs / f"{name}.log", "w")
        procs.append(subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT, env=env,
                                      cwd=tmp_path, start_new_session=True))

    try:
        # --dashboard-address: the HTTP server (health, metrics) runs even with --no-dashboard, on
        # 0.0.0.0:8787 by default
        start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
              "--dashboard-address", "127.0.0.1:0")
        for i in range(2):
            start(f"worker{i}", "worker", address, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                  "--no-dashboard", "--dashboard-address", "127.0.0.1:0", "--no-nanny", "--name", f"w{i}")
        wait_for_workers(address, 2)
        hosts = listening_hosts([p.pid for p in procs])
        assert hosts == {"127.0.0.1"}, hosts  # loopback only
        yield address, procs
    finally:
        for p in procs[1:] + procs[:1]:  # ours only, by PID: the workers first, then the scheduler
            if p.poll() is None:
                os.kill(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(timeout=5)


@pytest.mark.slow
def test_dask_scheduler_and_two_workers_give_the_local_table(cli, tmp_path, loopback_cluster):
    tiny = tmp_path / "tiny.toml"
    tiny.write_text(TINY)
    common = ("study", tiny, "--random-layouts", "1", "--seed", "2", "--sweep", "swarm.tolerance_m=0.005,0.1",
              "--no-png")
    remote = cli(*common, "--out", tmp_path / "remote", "--scheduler", loopback_cluster,
                 "--cache", tmp_path / "cache-{worker}")
    assert remote.returncode == 0, remote.stderr
    local = cli(*common, "--out", tmp_path / "local", "--no-cache", "--threads", "--workers", "2")
    assert local.returncode == 0, local.stderr
    rows = table(tmp_path / "remote")
    same_rows(rows, table(tmp_path / "local"))
    assert {r["worker"] for r in rows} <= {"w0", "w1"}
    # each worker kept its own formation-map cache
    caches = sorted(p.name for p in tmp_path.glob("cache-*") if any(p.glob("*.npz")))
    assert caches and set(caches) <= {"cache-w0", "cache-w1"}


@pytest.mark.slow
def test_a_lost_workers_task_is_rerun_by_dask(tmp_path, cluster_processes):
    from mavstealth.cluster.engine import study_client
    from mavstealth.cluster.results import TaskStore
    from mavstealth.cluster.runner import dask_runner
    from mavstealth.io.scenario_file import parse_scenario_toml
    from mavstealth.planning.study import run_study
    from mavstealth.planning.sweep import parse_sweep

    address, procs = cluster_processes
    killed = []

    def kill_w0_after_the_first_result(p):
        if p.done >= 1 and not killed:
            os.kill(procs[1].pid, signal.SIGKILL)  # our worker w0, by PID
            killed.append(p.done)

    scenario = parse_scenario_toml(TINY)
    sweep = parse_sweep(["swarm.tolerance_m=0.005,0.1"])
    runner = dask_runner(lambda: study_client(address), TaskStore(tmp_path / "lost"), cache_dir=None,
                         use_cache=False, progress=kill_w0_after_the_first_result)
    study = run_study(scenario, random_count=3, seed=2, sweep=sweep, run_tasks=runner)
    assert killed and procs[1].wait(timeout=10) == -signal.SIGKILL
    assert all(r.ok for r in study.results) and len(study.results) == 8
    workers = [r.worker for r in study.results]
    assert workers.count("w0") <= killed[0] + 1 and "w1" in workers  # w0 finished at most what it had
    local = run_study(scenario, random_count=3, seed=2, sweep=sweep)  # in this process
    same_rows(study.rows(), local.rows())
