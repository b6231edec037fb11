"""Two independent jobs of the front end at once, in threads (the machine's second core).

The front end's heavy steps are C++ calls that release Python's lock (SciPy's
distance transform and labelling, MeshLab's filters), so two of them run side
by side in threads without the cost of forking a process. Each job computes
the same thing whether it runs in a helper thread or here, so results do not
depend on the number of threads. ``$SPLINTCAD_WORKERS`` (the variable that also
sets the B-rep's worker processes, :data:`splintcad.brep.workers.WORKERS_ENV`)
set to 1 runs every job here, one after the other.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

WORKERS_ENV = "SPLINTCAD_WORKERS"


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

    The first job runs in this thread and the others in helper threads, at most
    :func:`threads` at once; with one thread all run here in order. A job's
    exception is raised here once every job has ended (no helper thread
    outlives the call).
    """
    jobs = list(jobs)
    workers = min(threads(), len(jobs))
    if workers <= 1:
        return [job() for job in jobs]
    with ThreadPoolExecutor(workers - 1, thread_name_prefix="splintcad") as pool:
        futures = [pool.submit(job) for job in jobs[1:]]
        try:
            first = jobs[0]()
        finally:
            done = [f.exception() for f in futures]  # waits for every helper job
    for future, exc in zip(futures, done):
        if exc is not None:
            raise exc
    return [first, *(f.result() for f in futures)]
