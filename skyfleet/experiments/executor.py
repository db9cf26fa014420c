"""Run an experiment's jobs: in this process, over a local process pool, or as Ray tasks.

Every job seeds everything it draws from its own seed, so where it runs changes nothing:
rows come back in job order and equal jobs give equal rows under any number of workers and
either executor. What travels is a unit of jobs (`jobs.units`): consecutive seeds of one
batchable (scheme, point, policy) run as one batched env, every other job alone; the units
depend on the jobs only. The executors are a table (`EXECUTORS`): name → function of (jobs,
workers, on_done, address).

`ray` runs each unit as a Ray task (`run_unit` as a remote function, one CPU each) on the cluster
at `address` (what `ray start --head` prints), or on a local Ray instance started for the
experiment with `workers` CPUs when no address is given. Every node of a cluster needs skyfleet
installed (the same commit as the driver); only the jobs and their rows travel. Ray is the
optional extra `pip install -e ".[ray]"`.
"""

from __future__ import annotations

import multiprocessing
import os
import socket
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from skyfleet.errors import UsageError
from skyfleet.experiments.jobs import Job, run_unit, units

OnDone = Callable[[Job, dict[str, Any]], None]


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _finished(
    rows: list[Any], unit: list[int], out: list[dict[str, Any]], jobs: Sequence[Job], on_done
) -> None:
    for i, row in zip(unit, out, strict=True):
        rows[i] = row
        if on_done is not None:
            on_done(jobs[i], row)


def run_local(
    jobs: Sequence[Job], workers: int | None, on_done: OnDone | None, address: str | None
) -> list[dict[str, Any]]:
    """`workers` 1 runs the jobs here, one after the other; more spreads them over a pool of
    worker processes (spawned, so a worker starts from a clean interpreter)."""
    n = default_workers() if workers is None else workers
    rows: list[Any] = [None] * len(jobs)
    todo = units(jobs)
    if n <= 1 or len(todo) <= 1:
        for unit in todo:
            _finished(rows, unit, run_unit([jobs[i] for i in unit]), jobs, on_done)
        return rows
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(n, len(todo)), mp_context=ctx) as pool:
        futures = {pool.submit(run_unit, [jobs[i] for i in u]): u for u in todo}
        for fut in as_completed(futures):
            _finished(rows, futures[fut], fut.result(), jobs, on_done)
    return rows


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError('--executor ray: ray is not installed (pip install -e ".[ray]")') from None
    return ray


def _ray_start(ray: Any, workers: int | None, address: str | None) -> bool:
    """Connect to the cluster at `address` or start a local instance; True if this call did
    (and so shuts it down after the jobs). An instance already running in this process (a
    caller's `ray.init`) is used as it is."""
    if ray.is_initialized():
        if address is not None or workers is not None:
            raise UsageError(
                "--executor ray: Ray is already initialised in this process; --address and "
                "--workers cannot change it"
            )
        return False
    if address is not None and workers is not None:
        raise UsageError("--workers: with --address the cluster's CPUs decide (leave it out)")
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    if address is None:  # "local": a new instance, never a cluster `ray start` left running
        kw["num_cpus"] = default_workers() if workers is None else workers
    try:
        ray.init(address=address or "local", **kw)
    except (ConnectionError, RuntimeError, ValueError) as err:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise UsageError(f"--address = {address!r}: cannot connect to Ray ({first})") from None
    return True


def run_ray(
    jobs: Sequence[Job], workers: int | None, on_done: OnDone | None, address: str | None
) -> list[dict[str, Any]]:
    """Every unit as a Ray task; rows in job order, `on_done` here as each job finishes."""
    ray = _ray()
    started = _ray_start(ray, workers, address)
    try:
        remote = ray.remote(num_cpus=1)(run_unit)
        todo = units(jobs)
        refs = [remote.remote([jobs[i] for i in unit]) for unit in todo]
        index = dict(zip(refs, todo, strict=True))
        rows: list[Any] = [None] * len(jobs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                _finished(rows, index[ref], ray.get(ref), jobs, on_done)
        return rows
    finally:
        if started:
            ray.shutdown()


EXECUTORS: dict[str, Callable[..., list[dict[str, Any]]]] = {"local": run_local, "ray": run_ray}


PROBE_TIMEOUT_S = 5.0
"""How long `check_executor` waits for a Ray head's port to accept a connection (ray.init's own
timeout on an unreachable address is minutes)."""


def _head(address: str) -> tuple[str, int] | None:
    """(host, port) of "HOST:PORT" or "ray://HOST:PORT"; None for "auto" (left to Ray)."""
    if address == "auto":
        return None
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise UsageError(f"--address = {address!r}: expected HOST:PORT, ray://HOST:PORT or auto")
    return host, int(port)


def _probe(address: str, head: tuple[str, int]) -> None:
    """One clear line if the head does not accept a TCP connection within PROBE_TIMEOUT_S."""
    try:
        socket.create_connection(head, timeout=PROBE_TIMEOUT_S).close()
    except OSError as err:
        why = err.strerror or type(err).__name__
        raise UsageError(f"--address = {address!r}: no Ray head answers there ({why})") from None


def check_executor(executor: str, address: str | None) -> None:
    """One clear line for an executor that cannot run, before any job or file: an unknown
    name, `address` without ray or not HOST:PORT, ray not installed, or no head at `address`."""
    if executor not in EXECUTORS:
        raise UsageError(f"--executor = {executor!r}: expected one of {', '.join(EXECUTORS)}")
    if address is not None and executor != "ray":
        raise UsageError("--address: only with --executor ray")
    if executor == "ray":
        head = None if address is None else _head(address)
        _ray()
        if head is not None:
            _probe(address, head)


def run_jobs(
    jobs: Sequence[Job],
    executor: str = "local",
    workers: int | None = None,
    on_done: OnDone | None = None,
    address: str | None = None,
) -> list[dict[str, Any]]:
    """The rows of `jobs`, in job order, from the named executor (`EXECUTORS`). `on_done(job,
    row)` runs in this process as each job finishes. `address`: a Ray cluster (ray only)."""
    check_executor(executor, address)
    return EXECUTORS[executor](jobs, workers, on_done, address)
