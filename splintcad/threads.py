"""Two independent jobs of the front end at once, in threads (the machine's second core).

The front end's heavy steps are C++ calls that release Python's lock (SciPy's
distance transform and labelling, MeshLab's filters), so two of them run side
by side in threads without the cost of forking a process. Each job computes
the same thing whether it runs in a helper thread or here, so results do not
depend on the number of threads. ``$SPLINTCAD_WORKERS`` (:data:`WORKERS_ENV`,
which also sets the B-rep's worker processes, :func:`splintcad.brep.workers.default_workers`)
set to 1 runs every job here, one after the other.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

WORKERS_ENV = "SPLINTCAD_WORKERS"
"""Environment variable: threads of the front end and worker processes of the B-rep (a batch sets it per build)."""


def threads() -> int:
    """``$SPLINTCAD_WORKERS`` if set (at least 1), else ``min(2, cores)``."""
    value = os.environ.get(WORKERS_ENV, "").strip()
    if value:
        try:
            return max(1, int(value))
        except ValueError:
            pass  # not a number: the default
    return min(2, os.cpu_count() or 1)


def run_all(jobs: Sequence[Callable[[], Any]]) -> list[Any]:
    """The results of ``jobs`` (callables without arguments), in order.

    With ``w`` = :func:`threads` (at most the number of jobs), job ``i`` runs in
    thread ``i % w``: thread 0 is this one, the others are helpers, each running
    its jobs in order; with one thread all run here in order. A job's exception
    is raised here once every job has ended (no helper thread outlives the call).
    """
    jobs = list(jobs)
    workers = min(threads(), len(jobs))
    if workers <= 1:
        return [job() for job in jobs]
    results: list[Any] = [None] * len(jobs)

    def run(lane: int) -> None:
        for i in range(lane, len(jobs), workers):
            results[i] = jobs[i]()

    with ThreadPoolExecutor(workers - 1, thread_name_prefix="splintcad") as pool:
        futures = [pool.submit(run, lane) for lane in range(1, workers)]
        try:
            run(0)
        finally:
            done = [f.exception() for f in futures]  # waits for every helper
    for exc in done:
        if exc is not None:
            raise exc
    return results
