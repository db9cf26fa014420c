"""Run an experiment's jobs: in this process, or over a local process pool.

Every job seeds everything it draws from its own seed, so where it runs changes nothing:
rows come back in job order and equal jobs give equal rows under any number of workers.
`ray` (jobs as Ray tasks on a cluster) is not built yet.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from skyfleet.errors import UsageError
from skyfleet.experiments.jobs import Job, run_job

EXECUTORS = ("local", "ray")


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def run_jobs(
    jobs: Sequence[Job],
    executor: str = "local",
    workers: int | None = None,
    on_done: Callable[[Job, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """The rows of `jobs`, in job order. `workers` 1 runs them here, one after the other; more
    spreads them over a pool of worker processes (spawned, so a worker starts from a clean
    interpreter). `on_done(job, row)` runs in this process as each job finishes."""
    if executor == "ray":
        raise UsageError("--executor ray: not available yet (use --executor local)")
    if executor != "local":
        raise UsageError(f"--executor = {executor!r}: expected one of {', '.join(EXECUTORS)}")
    n = default_workers() if workers is None else workers
    rows: list[dict[str, Any] | None] = [None] * len(jobs)
    if n <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            rows[i] = run_job(job)
            if on_done is not None:
                on_done(job, rows[i])
        return rows  # type: ignore[return-value]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(n, len(jobs)), mp_context=ctx) as pool:
        futures = {pool.submit(run_job, job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            i = futures[fut]
            rows[i] = fut.result()
            if on_done is not None:
                on_done(jobs[i], rows[i])
    return rows  # type: ignore[return-value]
